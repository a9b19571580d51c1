//! The SOFA scene (.scn XML), written by hand: an element tree with escaped attributes, serialised
//! in a fixed order so that the same scene gives the same bytes.
//!
//! Units: lengths in the scene unit, masses in kg, time in s; stiffness is therefore written in
//! kg/(unit·s²): Pa when the unit is m, kPa when it is mm (E_Pa / 1000).

use crate::camera::{Camera, ToolPose};
use crate::geometry::V3;
use crate::stage::Material;

/// One XML element.
#[derive(Debug, Clone, PartialEq)]
pub struct Element {
    pub name: String,
    pub attrs: Vec<(String, String)>,
    pub children: Vec<Element>,
}

impl Element {
    pub fn new(name: &str) -> Self {
        Element { name: name.into(), attrs: Vec::new(), children: Vec::new() }
    }
    pub fn attr(mut self, k: &str, v: impl Into<String>) -> Self {
        self.attrs.push((k.into(), v.into()));
        self
    }
    pub fn child(mut self, c: Element) -> Self {
        self.children.push(c);
        self
    }
    /// Every element name in the tree, depth first.
    pub fn names(&self) -> Vec<&str> {
        let mut out = vec![self.name.as_str()];
        for c in &self.children {
            out.extend(c.names());
        }
        out
    }
    fn write(&self, depth: usize, out: &mut String) {
        let pad = "    ".repeat(depth);
        out.push_str(&pad);
        out.push('<');
        out.push_str(&self.name);
        for (k, v) in &self.attrs {
            out.push(' ');
            out.push_str(k);
            out.push_str("=\"");
            out.push_str(&escape(v));
            out.push('"');
        }
        if self.children.is_empty() {
            out.push_str("/>\n");
        } else {
            out.push_str(">\n");
            for c in &self.children {
                c.write(depth + 1, out);
            }
            out.push_str(&pad);
            out.push_str("</");
            out.push_str(&self.name);
            out.push_str(">\n");
        }
    }
}

/// XML attribute escaping: & < > " ' and control characters as character references.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c if (c as u32) < 0x20 => out.push_str(&format!("&#{};", c as u32)),
            c => out.push(c),
        }
    }
    out
}

/// Numbers as SOFA reads them: shortest round-trip text, space separated.
pub fn nums(xs: &[f64]) -> String {
    xs.iter().map(|x| format!("{}", if *x == 0.0 { 0.0 } else { *x })).collect::<Vec<_>>().join(" ")
}

/// The document: XML declaration and the root node.
pub fn document(root: &Element) -> String {
    let mut s = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    s.push_str("<!-- surgforge-scene: deformable kidney and tumour, camera, cauter and grasper -->\n");
    root.write(0, &mut s);
    s
}

/// The SOFA plugins whose components the scene uses (SOFA ≥ 23.06 module names).
pub const PLUGINS: [&str; 18] = [
    "Sofa.Component.Collision.Detection.Algorithm",
    "Sofa.Component.Collision.Detection.Intersection",
    "Sofa.Component.Collision.Geometry",
    "Sofa.Component.Collision.Response.Contact",
    "Sofa.Component.Constraint.Projective",
    "Sofa.Component.Engine.Select",
    "Sofa.Component.IO.Mesh",
    "Sofa.Component.LinearSolver.Iterative",
    "Sofa.Component.Mapping.Linear",
    "Sofa.Component.Mapping.NonLinear",
    "Sofa.Component.Mass",
    "Sofa.Component.ODESolver.Backward",
    "Sofa.Component.SolidMechanics.FEM.Elastic",
    "Sofa.Component.StateContainer",
    "Sofa.Component.Topology.Container.Constant",
    "Sofa.Component.Topology.Container.Grid",
    "Sofa.Component.Visual",
    "Sofa.GL.Component.Rendering3D",
];

/// One deformable organ of the scene.
pub struct Body<'a> {
    /// Node name.
    pub name: &'a str,
    /// OBJ file (visual model and sparse-grid source), relative to the .scn.
    pub obj: &'a str,
    /// STL file (collision surface), relative to the .scn.
    pub stl: &'a str,
    pub material: &'a Material,
    /// Enclosed volume in m³ (for the total mass).
    pub volume_m3: f64,
    /// Optional box (scene units, xmin ymin zmin xmax ymax zmax) whose grid nodes are fixed.
    pub fixed_box: Option<[f64; 6]>,
}

/// The scene's global settings.
pub struct SceneSettings {
    /// Scene units per metre (1 for m, 1000 for mm).
    pub units_per_m: f64,
    pub dt_s: f64,
    pub gravity_m_s2: [f64; 3],
    pub grid: [u32; 3],
    pub tip_radius: f64,
    pub z_near: f64,
    pub z_far: f64,
}

fn body(b: &Body, s: &SceneSettings) -> Element {
    // Stiffness in kg/(unit·s²).
    let e = b.material.youngs_modulus_pa / s.units_per_m;
    let mass = b.material.density_kg_m3 * b.volume_m3;
    let [r, g, bl, a] = b.material.colour_rgba;
    let mut node = Element::new("Node")
        .attr("name", b.name)
        .child(
            Element::new("EulerImplicitSolver")
                .attr("name", "ode")
                .attr("rayleighStiffness", "0.1")
                .attr("rayleighMass", "0.1"),
        )
        .child(
            Element::new("CGLinearSolver")
                .attr("name", "linear")
                .attr("iterations", "25")
                .attr("tolerance", "1e-9")
                .attr("threshold", "1e-9"),
        )
        .child(Element::new("MeshOBJLoader").attr("name", "loader").attr("filename", b.obj))
        .child(
            Element::new("SparseGridTopology")
                .attr("name", "grid")
                .attr("n", s.grid.map(|x| x.to_string()).join(" "))
                .attr("fileTopology", b.obj),
        )
        .child(Element::new("MechanicalObject").attr("name", "dofs").attr("template", "Vec3d"))
        .child(Element::new("UniformMass").attr("name", "mass").attr("totalMass", nums(&[mass])))
        .child(
            Element::new("HexahedronFEMForceField")
                .attr("name", "fem")
                .attr("youngModulus", nums(&[e]))
                .attr("poissonRatio", nums(&[b.material.poisson_ratio]))
                .attr("method", "large"),
        );
    if let Some(bx) = b.fixed_box {
        node = node
            .child(Element::new("BoxROI").attr("name", "fixed_region").attr("box", nums(&bx)).attr("drawBoxes", "0"))
            .child(
                Element::new("FixedProjectiveConstraint")
                    .attr("name", "fixed")
                    .attr("indices", "@fixed_region.indices"),
            );
    }
    node.child(
        Element::new("Node")
            .attr("name", "visual")
            .child(
                Element::new("OglModel")
                    .attr("name", "visual")
                    .attr("src", "@../loader")
                    .attr("color", nums(&[r, g, bl, a])),
            )
            .child(
                Element::new("BarycentricMapping")
                    .attr("name", "visual_mapping")
                    .attr("input", "@..")
                    .attr("output", "@visual"),
            ),
    )
    .child(
        Element::new("Node")
            .attr("name", "collision")
            .child(Element::new("MeshSTLLoader").attr("name", "loader").attr("filename", b.stl))
            .child(Element::new("MeshTopology").attr("name", "topology").attr("src", "@loader"))
            .child(
                Element::new("MechanicalObject")
                    .attr("name", "surface")
                    .attr("template", "Vec3d")
                    .attr("src", "@loader"),
            )
            .child(Element::new("TriangleCollisionModel").attr("name", "triangles"))
            .child(Element::new("LineCollisionModel").attr("name", "lines"))
            .child(Element::new("PointCollisionModel").attr("name", "points"))
            .child(
                Element::new("BarycentricMapping")
                    .attr("name", "collision_mapping")
                    .attr("input", "@..")
                    .attr("output", "@surface"),
            ),
    )
}

fn tool(name: &str, pose: &ToolPose, s: &SceneSettings) -> Element {
    let q = pose.quaternion();
    let p = pose.position;
    Element::new("Node")
        .attr("name", name)
        .child(
            Element::new("MechanicalObject")
                .attr("name", "pose")
                .attr("template", "Rigid3d")
                .attr("position", nums(&[p[0], p[1], p[2], q[0], q[1], q[2], q[3]])),
        )
        .child(
            Element::new("Node")
                .attr("name", "tip")
                .child(
                    Element::new("MechanicalObject")
                        .attr("name", "tip")
                        .attr("template", "Vec3d")
                        .attr("position", "0 0 0"),
                )
                .child(
                    Element::new("SphereCollisionModel")
                        .attr("name", "tip_sphere")
                        .attr("radius", nums(&[s.tip_radius])),
                )
                .child(
                    Element::new("RigidMapping")
                        .attr("name", "tip_mapping")
                        .attr("input", "@../pose")
                        .attr("output", "@tip"),
                ),
        )
}

/// The whole scene tree.
pub fn scene(bodies: &[Body], camera: &Camera, cauter: &ToolPose, grasper: &ToolPose, s: &SceneSettings) -> Element {
    let g: V3 = s.gravity_m_s2.map(|x| x * s.units_per_m);
    let mut root = Element::new("Node").attr("name", "root").attr("dt", nums(&[s.dt_s])).attr("gravity", nums(&g));
    for p in PLUGINS {
        root = root.child(Element::new("RequiredPlugin").attr("name", p));
    }
    root = root
        .child(Element::new("DefaultAnimationLoop"))
        .child(Element::new("CollisionPipeline").attr("name", "pipeline").attr("depth", "6"))
        .child(Element::new("BruteForceBroadPhase").attr("name", "broad_phase"))
        .child(Element::new("BVHNarrowPhase").attr("name", "narrow_phase"))
        .child(
            Element::new("MinProximityIntersection")
                .attr("name", "proximity")
                .attr("alarmDistance", nums(&[0.002 * s.units_per_m]))
                .attr("contactDistance", nums(&[0.001 * s.units_per_m])),
        )
        .child(Element::new("CollisionResponse").attr("name", "response").attr("response", "PenalityContactForceField"))
        .child(
            Element::new("InteractiveCamera")
                .attr("name", "camera")
                .attr("position", nums(&camera.position))
                .attr("lookAt", nums(&camera.look_at))
                .attr("fieldOfView", nums(&[camera.fov_y_deg]))
                .attr("widthViewport", camera.width.to_string())
                .attr("heightViewport", camera.height.to_string())
                .attr("zNear", nums(&[s.z_near]))
                .attr("zFar", nums(&[s.z_far]))
                .attr("computeZClip", "0"),
        );
    for b in bodies {
        root = root.child(body(b, s));
    }
    root.child(tool("cauter", cauter, s)).child(tool("grasper", grasper, s))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escaping_and_layout() {
        assert_eq!(escape(r#"a&b<c>"d'"#), "a&amp;b&lt;c&gt;&quot;d&apos;");
        let e = Element::new("Node").attr("name", "x\"y").child(Element::new("A"));
        let doc = document(&e);
        assert!(doc.starts_with("<?xml version=\"1.0\""));
        assert!(doc.contains("<Node name=\"x&quot;y\">\n    <A/>\n</Node>\n"));
        assert_eq!(nums(&[1.0, -0.0, 0.25]), "1 0 0.25");
    }
}
