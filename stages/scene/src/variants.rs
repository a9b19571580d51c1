//! Tumour placement variants: the tumour moved along the kidney surface, in the label map, then
//! re-meshed and placed like the original.
//!
//! For variant `i` a SplitMix64 stream seeded from (`variant_seed`, `i`) picks a vertex of the
//! chosen kidney's surface between `variant_min_shift_mm` and `variant_max_shift_mm` from the
//! original site, on the same side of the kidney (its normal within 90° of the original), and a spin
//! about the new normal. The rigid motion maps the original site (the contact line's centroid) to
//! the new vertex and the original outward normal to the new one, so the tumour sits as deep in the
//! surface as before. In a copy of the label map the tumour's old voxels below the contact line's
//! plane become kidney and those above it background; the moved tumour is stamped by inverse
//! mapping (every voxel whose preimage is a tumour voxel). Kidney and tumour are re-meshed with
//! `variant_mesh` and the scene is placed again; a placement that loses contact is retried with
//! the next draw of the stream (at most [`MAX_TRIES`]).

use std::collections::BTreeMap;

use surgforge_ct::LabelMap;
use surgforge_mesh::cleanup::vertex_normals;
use surgforge_mesh::{Mesh, mesh_organ};

use crate::geometry::{
    M3, V3, add, apply, axis_angle, dist, dot, mat_mul, mat_vec, rotation_between, scale, sub, transpose,
};
use crate::scene_json::{LobeJson, VariantJson};
use crate::{SceneError, SceneParams, ScenePlacement, inverse_affine, place, voxel_of};

/// Draws per variant before giving up.
pub const MAX_TRIES: u32 = 24;

pub use surgforge_contract::SplitMix64 as SplitMix;

/// A placed variant and what it was made from.
pub struct Variant {
    pub placement: ScenePlacement,
    /// The organ meshes of the variant, CT world mm (kidney and tumour re-meshed, others as given).
    pub meshes: BTreeMap<String, Mesh>,
    /// scene.json's `variant` object.
    pub info: VariantJson,
}

/// Back to CT world mm from the base scene frame.
fn to_world(base: &ScenePlacement, p: V3, per_mm: f64) -> V3 {
    add(scale(p, 1.0 / per_mm), base.kidney_centroid_world_mm)
}

/// A rigid motion of the tumour, CT world mm: `x ↦ rotation (x − from) + to`.
pub struct Motion {
    /// The original site (contact line centroid).
    pub from: V3,
    /// The outward normal at the original site (unit).
    pub normal: V3,
    pub rotation: M3,
    /// The new site on the kidney surface.
    pub to: V3,
}

/// A change of the tumour's size and shape about its centre (CT world mm): a uniform scale, a
/// volume-preserving stretch by `elongation` along `axis`, then radial lobes — the surface pushed
/// out by `amplitude · max(0, u·direction)^4` along each lobe's direction. Invertible in closed
/// form (the lobes scale radially), so the label map is stamped by inverse mapping.
#[derive(Debug, Clone, PartialEq)]
pub struct Deform {
    pub centre: V3,
    pub scale: f64,
    pub axis: V3,
    pub elongation: f64,
    /// (unit direction, amplitude)
    pub lobes: Vec<(V3, f64)>,
}

impl Deform {
    pub fn identity(centre: V3) -> Self {
        Deform { centre, scale: 1.0, axis: [0.0, 0.0, 1.0], elongation: 1.0, lobes: Vec::new() }
    }

    fn lobe_factor(&self, u: V3) -> f64 {
        1.0 + self.lobes.iter().map(|(d, a)| a * dot(u, *d).max(0.0).powi(4)).sum::<f64>()
    }

    /// The deformed position of `x`.
    pub fn forward(&self, x: V3) -> V3 {
        let y = sub(x, self.centre);
        let along = dot(y, self.axis);
        let perp = sub(y, scale(self.axis, along));
        let lin = scale(
            add(scale(self.axis, along * self.elongation), scale(perp, 1.0 / self.elongation.sqrt())),
            self.scale,
        );
        let r = dot(lin, lin).sqrt();
        if r == 0.0 {
            return self.centre;
        }
        add(self.centre, scale(lin, self.lobe_factor(scale(lin, 1.0 / r))))
    }

    /// The position whose deformed position is `z`.
    pub fn inverse(&self, z: V3) -> V3 {
        let w = sub(z, self.centre);
        let r = dot(w, w).sqrt();
        if r == 0.0 {
            return self.centre;
        }
        let lin = scale(w, 1.0 / self.lobe_factor(scale(w, 1.0 / r)));
        let along = dot(lin, self.axis);
        let perp = sub(lin, scale(self.axis, along));
        let y = scale(
            add(scale(self.axis, along / self.elongation), scale(perp, self.elongation.sqrt())),
            1.0 / self.scale,
        );
        add(self.centre, y)
    }
}

/// The label map with the tumour moved by `motion`; `None` when it would leave the grid.
pub fn move_tumour(
    labels: &LabelMap,
    base: &ScenePlacement,
    kidney_value: u8,
    tumour_value: u8,
    motion: &Motion,
) -> Option<LabelMap> {
    reshape_tumour(labels, base, kidney_value, tumour_value, motion, None)
}

/// [`move_tumour`] with the tumour also reshaped by `deform` (applied before the motion).
pub fn reshape_tumour(
    labels: &LabelMap,
    base: &ScenePlacement,
    kidney_value: u8,
    tumour_value: u8,
    motion: &Motion,
    deform: Option<&Deform>,
) -> Option<LabelMap> {
    let Motion { from, normal, rotation: ref r, to } = *motion;
    let fwd = |w: V3| deform.map_or(w, |d| d.forward(w));
    let back = |w: V3| deform.map_or(w, |d| d.inverse(w));
    let sel = &base.selection;
    let inv = inverse_affine(labels);
    let [nx, ny, nz] = labels.dims;
    let mut out = labels.clone();
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for (q, &t) in sel.tumour_ids.iter().enumerate() {
        if t != sel.tumour {
            continue;
        }
        let w = labels.world([(q % nx) as f64, ((q / nx) % ny) as f64, (q / (nx * ny)) as f64]);
        // Heal the old site: below the contact line's plane it was kidney, above it outside.
        out.data[q] = if dot(sub(w, from), normal) < 0.0 { kidney_value } else { 0 };
        // Each voxel's corners, so that a growing tumour's box covers it.
        let mut grow = |p: V3| {
            let m = add(mat_vec(r, sub(fwd(p), from)), to);
            for a in 0..3 {
                lo[a] = lo[a].min(m[a]);
                hi[a] = hi[a].max(m[a]);
            }
        };
        grow(w);
        if deform.is_some() {
            for c in 0..8 {
                let f = |bit: usize| if c & bit == 0 { -0.5 } else { 0.5 };
                grow(labels.world([
                    (q % nx) as f64 + f(1),
                    ((q / nx) % ny) as f64 + f(2),
                    (q / (nx * ny)) as f64 + f(4),
                ]));
            }
        }
    }
    // Voxel range of the moved tumour's box (the 8 corners through the inverse affine), padded.
    let origin = [labels.affine[0][3], labels.affine[1][3], labels.affine[2][3]];
    let (mut ilo, mut ihi) = ([isize::MAX; 3], [isize::MIN; 3]);
    for c in 0..8 {
        let corner = [
            if c & 1 == 0 { lo[0] } else { hi[0] },
            if c & 2 == 0 { lo[1] } else { hi[1] },
            if c & 4 == 0 { lo[2] } else { hi[2] },
        ];
        let ijk = mat_vec(&inv, sub(corner, origin));
        for a in 0..3 {
            ilo[a] = ilo[a].min(ijk[a].floor() as isize - 1);
            ihi[a] = ihi[a].max(ijk[a].ceil() as isize + 1);
        }
    }
    let dims = [nx as isize, ny as isize, nz as isize];
    if (0..3).any(|a| ilo[a] < 0 || ihi[a] >= dims[a]) {
        return None; // the moved tumour would leave the grid
    }
    let rt = transpose(r);
    let mut stamped = 0usize;
    for k in ilo[2]..=ihi[2] {
        for j in ilo[1]..=ihi[1] {
            for i in ilo[0]..=ihi[0] {
                let w = labels.world([i as f64, j as f64, k as f64]);
                let pre = back(add(mat_vec(&rt, sub(w, to)), from));
                if let Some(q) = voxel_of(labels, &inv, pre)
                    && sel.tumour_ids[q] == sel.tumour
                {
                    let n = labels.index(i as usize, j as usize, k as usize);
                    out.data[n] = tumour_value;
                    stamped += 1;
                }
            }
        }
    }
    (stamped > 0).then_some(out)
}

/// Makes variant `index` (1-based) of `base`.
pub fn make_variant(
    labels: &LabelMap,
    meshes: &BTreeMap<String, Mesh>,
    label_values: &BTreeMap<String, u8>,
    params: &SceneParams,
    base: &ScenePlacement,
    index: u32,
) -> Result<Variant, SceneError> {
    let s = params.units.per_mm();
    let kv = label_values[&params.kidney_organ];
    let tv = label_values[&params.tumour_organ];
    let from = to_world(base, base.site, s);
    let n0 = base.normal;
    // Candidate sites: the chosen kidney's vertices (world mm), on the tumour's side of the kidney.
    let kidney_world = crate::geometry::transform_mesh(
        &base.kidney,
        &[
            [1.0 / s, 0.0, 0.0, base.kidney_centroid_world_mm[0]],
            [0.0, 1.0 / s, 0.0, base.kidney_centroid_world_mm[1]],
            [0.0, 0.0, 1.0 / s, base.kidney_centroid_world_mm[2]],
            [0.0, 0.0, 0.0, 1.0],
        ],
    );
    let normals = vertex_normals(&kidney_world);
    let candidates: Vec<usize> = (0..kidney_world.vertices.len())
        .filter(|&v| {
            let d = dist(kidney_world.vertices[v], from);
            let n = normals[v].map(f64::from);
            d >= params.variant_min_shift_mm && d <= params.variant_max_shift_mm && dot(n, n0) > 0.0
        })
        .collect();
    let scene_id = format!("variant-{index:02}");
    let mut rng =
        SplitMix(params.variant_seed ^ (u64::from(index)).wrapping_mul(0xA076_1D64_78BD_642F) ^ 0x5CE7_E5EE_D000_0001);
    let mut last = String::from("no kidney vertex lies within the allowed shift on the tumour's side");
    for attempt in 0..MAX_TRIES {
        if candidates.is_empty() {
            break;
        }
        let v = candidates[(rng.next_u64() % candidates.len() as u64) as usize];
        let spin = if params.variant_spin { rng.uniform() * std::f64::consts::TAU } else { 0.0 };
        let to = kidney_world.vertices[v];
        let n1 = normals[v].map(f64::from);
        let r = mat_mul(&axis_angle(n1, spin), &rotation_between(n0, n1));
        let motion = Motion { from, normal: n0, rotation: r, to };
        let Some(moved) = move_tumour(labels, base, kv, tv, &motion) else {
            last = "the moved tumour would leave the grid".into();
            continue;
        };
        let mut vm = meshes.clone();
        let remesh = |value: u8| mesh_organ(&moved, value, &params.variant_mesh).map(|m| m.mesh);
        match (remesh(kv), remesh(tv)) {
            (Ok(k), Ok(t)) => {
                vm.insert(params.kidney_organ.clone(), k);
                vm.insert(params.tumour_organ.clone(), t);
            }
            (Err(e), _) | (_, Err(e)) => {
                last = e.to_string();
                continue;
            }
        }
        match place(&moved, &vm, label_values, params, &scene_id) {
            Ok(placement) => {
                let quat = crate::geometry::quaternion_xyzw(&r);
                let t_world = apply(
                    &[
                        [r[0][0], r[0][1], r[0][2], to[0] - dot(r[0], from)],
                        [r[1][0], r[1][1], r[1][2], to[1] - dot(r[1], from)],
                        [r[2][0], r[2][1], r[2][2], to[2] - dot(r[2], from)],
                        [0.0, 0.0, 0.0, 1.0],
                    ],
                    from,
                );
                let info = VariantJson {
                    index,
                    seed: params.variant_seed,
                    attempt,
                    from_site_ct_mm: from,
                    to_site_ct_mm: t_world,
                    shift_mm: dist(from, to),
                    spin_deg: spin.to_degrees(),
                    rotation_xyzw: quat,
                    base_scene_id: base.scene_id.clone(),
                    kind: Some("position".into()),
                    scale: None,
                    elongation: None,
                    elongation_axis: None,
                    lobes: None,
                };
                return Ok(Variant { placement, meshes: vm, info });
            }
            Err(e) => last = e.to_string(),
        }
    }
    Err(SceneError::VariantFailed { index, tries: MAX_TRIES, last })
}

/// What a reshaped variant changes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reshape {
    /// The tumour scaled by this about its centre, at its site.
    Size(f64),
    /// The `n`-th seeded shape (1-based): elongated and lobulated, at its site, the same volume
    /// roughly.
    Shape(u32),
}

/// The tumour's centre in CT world mm (the base scene's solid centroid, back from the scene frame).
fn centre_world(base: &ScenePlacement, per_mm: f64) -> V3 {
    to_world(base, base.tumour_centroid, per_mm)
}

/// The deformation of a [`Reshape`]: sizes exact, shapes drawn from (`variant_seed`, n).
pub fn deform_of(reshape: Reshape, centre: V3, seed: u64) -> Deform {
    match reshape {
        Reshape::Size(f) => Deform { scale: f, ..Deform::identity(centre) },
        Reshape::Shape(n) => {
            let mut rng = SplitMix(seed ^ u64::from(n).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x05A7_E5EE_D000_0002);
            let unit = |rng: &mut SplitMix| loop {
                let v = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
                let l = dot(v, v).sqrt();
                if l > 0.2 && l <= 1.0 {
                    break scale(v, 1.0 / l);
                }
            };
            let axis = unit(&mut rng);
            let elongation = rng.range(1.25, 1.6);
            let lobes = (0..3 + rng.below(3)).map(|_| (unit(&mut rng), rng.range(0.15, 0.35))).collect();
            Deform { centre, scale: 1.0, axis, elongation, lobes }
        }
    }
}

/// Makes a reshaped variant of `base` with scene id `scene_id`: the tumour deformed in the label map
/// at its own site (old voxels healed as a moved tumour's are), re-meshed and placed again.
#[allow(clippy::too_many_arguments)] // the same inputs as make_variant, plus what to change and the id
pub fn make_reshaped(
    labels: &LabelMap,
    meshes: &BTreeMap<String, Mesh>,
    label_values: &BTreeMap<String, u8>,
    params: &SceneParams,
    base: &ScenePlacement,
    reshape: Reshape,
    index: u32,
    scene_id: &str,
) -> Result<Variant, SceneError> {
    let s = params.units.per_mm();
    let kv = label_values[&params.kidney_organ];
    let tv = label_values[&params.tumour_organ];
    let site = to_world(base, base.site, s);
    let deform = deform_of(reshape, centre_world(base, s), params.variant_seed);
    let motion = Motion { from: site, normal: base.normal, rotation: Rigid3::IDENTITY, to: site };
    let fail = |last: String| SceneError::VariantFailed { index, tries: 1, last };
    let moved = reshape_tumour(labels, base, kv, tv, &motion, Some(&deform))
        .ok_or_else(|| fail("the reshaped tumour would leave the grid".into()))?;
    let mut vm = meshes.clone();
    let remesh = |value: u8| mesh_organ(&moved, value, &params.variant_mesh).map(|m| m.mesh);
    vm.insert(params.kidney_organ.clone(), remesh(kv).map_err(|e| fail(e.to_string()))?);
    vm.insert(params.tumour_organ.clone(), remesh(tv).map_err(|e| fail(e.to_string()))?);
    let placement = place(&moved, &vm, label_values, params, scene_id).map_err(|e| fail(e.to_string()))?;
    let info = VariantJson {
        index,
        seed: params.variant_seed,
        attempt: 0,
        from_site_ct_mm: site,
        to_site_ct_mm: site,
        shift_mm: 0.0,
        spin_deg: 0.0,
        rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
        base_scene_id: base.scene_id.clone(),
        kind: Some(match reshape {
            Reshape::Size(_) => "size".into(),
            Reshape::Shape(_) => "shape".into(),
        }),
        scale: Some(deform.scale),
        elongation: Some(deform.elongation),
        elongation_axis: Some(deform.axis),
        lobes: Some(deform.lobes.iter().map(|(d, a)| LobeJson { direction: *d, amplitude: *a }).collect()),
    };
    Ok(Variant { placement, meshes: vm, info })
}

/// The identity rotation.
struct Rigid3;
impl Rigid3 {
    const IDENTITY: M3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
}
