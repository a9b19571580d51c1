//! The two tools as meshes in their own frames (tip at the origin, +z toward the tumour, the
//! shaft along −z), and the frame's draw list.

use crate::pose::Rigid;
use crate::raster::{DrawItem, RenderMesh, Shading};
use crate::scene::SimScene;
use crate::shapes::{cuboid, frustum, merge};

/// The tools' dimensions, mm.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ToolGeometry {
    /// Shaft radius of both tools, mm.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub shaft_radius_mm: f64,
    /// Shaft length, mm.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub shaft_length_mm: f64,
    /// The cauter's conical tip, mm.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub tip_length_mm: f64,
    /// The grasper's jaws, mm.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub jaw_length_mm: f64,
}

impl Default for ToolGeometry {
    fn default() -> Self {
        Self { shaft_radius_mm: 2.5, shaft_length_mm: 70.0, tip_length_mm: 6.0, jaw_length_mm: 9.0 }
    }
}

/// Where everything that moves is at one instant: the tool frames (tip at the origin, +z toward
/// the tumour), the jaw opening and the tumour's displacement from its rest pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    pub cauter: Rigid,
    pub grasper: Rigid,
    pub jaw_rad: f64,
    pub tumour: Rigid,
}

const SEGMENTS: u32 = 16;

/// Render meshes of the scene and the tools, built once per episode.
#[derive(Debug, Clone)]
pub struct SceneMeshes {
    pub kidney: RenderMesh,
    pub tumour: RenderMesh,
    pub others: Vec<(String, RenderMesh)>,
    /// Cauter shaft and conical tip.
    pub cauter: RenderMesh,
    pub cauter_tip: RenderMesh,
    /// Grasper shaft (ending at the jaw pivot) and one jaw (pivot at the origin, along +z).
    pub grasper: RenderMesh,
    pub jaw: RenderMesh,
    jaw_length: f64,
    jaw_offset: f64,
    colours: (Shading, Shading, Vec<Shading>),
    base_colours: (Shading, Shading, Vec<Shading>),
    tint: [f32; 3],
}

impl SceneMeshes {
    /// The kidney's albedo, tint included.
    pub fn kidney_albedo(&self) -> [f32; 3] {
        self.colours.0.albedo
    }

    /// Every tissue albedo (kidney, tumour, other organs) is its scene colour × `tint` (domain
    /// randomisation; [1, 1, 1] = none).
    pub fn set_tint(&mut self, tint: [f32; 3]) {
        let apply = |s: &Shading| Shading { albedo: std::array::from_fn(|k| (s.albedo[k] * tint[k]).min(1.0)), ..*s };
        self.colours =
            (apply(&self.base_colours.0), apply(&self.base_colours.1), self.base_colours.2.iter().map(apply).collect());
        self.tint = tint;
    }

    /// The tint in force.
    pub fn tint(&self) -> [f32; 3] {
        self.tint
    }
}

const STEEL: Shading = Shading { albedo: [0.72, 0.73, 0.76], specular: 0.35, shininess: 24.0 };
const DARK_STEEL: Shading = Shading { albedo: [0.35, 0.36, 0.40], specular: 0.3, shininess: 16.0 };
const TIP: Shading = Shading { albedo: [0.25, 0.22, 0.2], specular: 0.2, shininess: 8.0 };

fn tissue(albedo: [f32; 3]) -> Shading {
    Shading { albedo, specular: 0.12, shininess: 12.0 }
}

impl SceneMeshes {
    pub fn new(scene: &SimScene, geometry: &ToolGeometry) -> Self {
        let (r, tip, shaft, jaw) =
            (geometry.shaft_radius_mm, geometry.tip_length_mm, geometry.shaft_length_mm, geometry.jaw_length_mm);
        let cauter = frustum(r, r, -tip - shaft, -tip, SEGMENTS);
        let cauter_tip = frustum(r, 0.25, -tip, 0.0, SEGMENTS);
        let mut grasper = frustum(r, r, -jaw - shaft, -jaw - 0.6 * r, SEGMENTS);
        merge(&mut grasper, &frustum(r, 0.6 * r, -jaw - 0.6 * r, -jaw, SEGMENTS));
        let half = 0.45 * r;
        let jaw_mesh = cuboid([-half / 2.0, -0.7 * r, 0.0], [half / 2.0, 0.7 * r, jaw]);
        let others: Vec<(String, RenderMesh)> =
            scene.others.iter().map(|(k, m)| (k.clone(), RenderMesh::smooth(m))).collect();
        let colours = (
            tissue(scene.colour(&scene.kidney_organ)),
            tissue(scene.colour(&scene.tumour_organ)),
            others.iter().map(|(k, _)| tissue(scene.colour(k))).collect(),
        );
        SceneMeshes {
            kidney: RenderMesh::smooth(&scene.kidney),
            tumour: RenderMesh::smooth(&scene.tumour),
            others,
            cauter: RenderMesh::smooth(&cauter),
            cauter_tip: RenderMesh::smooth(&cauter_tip),
            grasper: RenderMesh::smooth(&grasper),
            jaw: RenderMesh::flat(&jaw_mesh),
            jaw_length: jaw,
            jaw_offset: half / 2.0,
            base_colours: colours.clone(),
            colours,
            tint: [1.0; 3],
        }
    }

    /// The draw list at one instant: organs, the tumour where the grasper has moved it, the tools.
    pub fn draw_items(&self, s: &Placement) -> Vec<DrawItem<'_>> {
        self.painted_items(s, None)
    }

    /// [`Self::draw_items`] with the kidney painted per vertex (the wound bed) when `kidney` is given.
    pub fn painted_items<'a>(&'a self, s: &Placement, kidney: Option<&'a [[f32; 3]]>) -> Vec<DrawItem<'a>> {
        let item = DrawItem::new;
        let mut items = vec![
            DrawItem { albedo: kidney, ..item(&self.kidney, Rigid::IDENTITY, self.colours.0) },
            item(&self.tumour, s.tumour, self.colours.1),
        ];
        for ((_, m), c) in self.others.iter().zip(&self.colours.2) {
            items.push(item(m, Rigid::IDENTITY, *c));
        }
        items.push(item(&self.cauter, s.cauter, STEEL));
        items.push(item(&self.cauter_tip, s.cauter, TIP));
        items.push(item(&self.grasper, s.grasper, STEEL));
        // Each jaw turns by half the opening about the tool's y axis at the pivot.
        for side in [-1.0f64, 1.0] {
            let a = side * s.jaw_rad / 2.0;
            let (sn, cs) = a.sin_cos();
            let rot = [[cs, 0.0, sn], [0.0, 1.0, 0.0], [-sn, 0.0, cs]];
            let local = Rigid::new(rot, [side * self.jaw_offset, 0.0, -self.jaw_length]);
            items.push(item(&self.jaw, s.grasper.compose(&local), DARK_STEEL));
        }
        items
    }

    pub fn triangle_count(&self) -> usize {
        self.kidney.triangle_count()
            + self.tumour.triangle_count()
            + self.others.iter().map(|(_, m)| m.triangle_count()).sum::<usize>()
            + self.cauter.triangle_count()
            + self.cauter_tip.triangle_count()
            + self.grasper.triangle_count()
            + 2 * self.jaw.triangle_count()
    }
}
