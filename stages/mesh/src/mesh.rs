//! `Mesh`: an indexed triangle mesh in world millimetres, and the measures every later step needs.

/// An indexed triangle mesh. Vertices are world positions in millimetres (RAS+ for CT-derived
/// meshes); each triangle lists three vertex indices counter-clockwise seen from outside, so that a
/// closed mesh encloses a positive signed volume.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Mesh {
    /// World positions, millimetres.
    pub vertices: Vec<[f64; 3]>,
    /// Vertex indices, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Whether the mesh has no triangles.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// The signed enclosed volume in mm³ (divergence theorem); positive for outward winding.
    pub fn signed_volume_mm3(&self) -> f64 {
        // Summed per triangle in index order: deterministic regardless of threads.
        let mut v = 0.0;
        for t in &self.triangles {
            let [a, b, c] = self.corners(t);
            v += dot(a, cross(b, c));
        }
        v / 6.0
    }

    /// The surface area in mm².
    pub fn area_mm2(&self) -> f64 {
        self.triangles.iter().map(|t| triangle_area(self.corners(t))).sum()
    }

    /// The three corner positions of a triangle.
    #[inline]
    pub fn corners(&self, t: &[u32; 3]) -> [[f64; 3]; 3] {
        [self.vertices[t[0] as usize], self.vertices[t[1] as usize], self.vertices[t[2] as usize]]
    }

    /// The axis-aligned bounds (min, max) in mm, or `None` for a mesh without vertices.
    pub fn bounds(&self) -> Option<([f64; 3], [f64; 3])> {
        let first = *self.vertices.first()?;
        let (mut lo, mut hi) = (first, first);
        for p in &self.vertices {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        Some((lo, hi))
    }

    /// Reverses every triangle's winding (turns normals around).
    pub fn flip_winding(&mut self) {
        for t in &mut self.triangles {
            t.swap(1, 2);
        }
    }
}

#[inline]
pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
pub(crate) fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

#[inline]
pub(crate) fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

#[inline]
pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

#[inline]
pub(crate) fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// Twice-area normal of a triangle (not normalised).
#[inline]
pub(crate) fn triangle_normal(p: [[f64; 3]; 3]) -> [f64; 3] {
    cross(sub(p[1], p[0]), sub(p[2], p[0]))
}

#[inline]
pub(crate) fn triangle_area(p: [[f64; 3]; 3]) -> f64 {
    0.5 * norm(triangle_normal(p))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A unit cube [0,1]³ as 12 outward triangles.
    pub(crate) fn unit_cube() -> Mesh {
        let vertices = (0..8).map(|c| [(c & 1) as f64, ((c >> 1) & 1) as f64, ((c >> 2) & 1) as f64]).collect();
        let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        let mut triangles = Vec::new();
        for q in quads {
            triangles.push([q[0], q[1], q[2]]);
            triangles.push([q[0], q[2], q[3]]);
        }
        Mesh { vertices, triangles }
    }

    #[test]
    fn unit_cube_measures() {
        let m = unit_cube();
        assert!((m.signed_volume_mm3() - 1.0).abs() < 1e-12);
        assert!((m.area_mm2() - 6.0).abs() < 1e-12);
        let mut f = m.clone();
        f.flip_winding();
        assert!((f.signed_volume_mm3() + 1.0).abs() < 1e-12);
        assert_eq!(m.bounds(), Some(([0.0; 3], [1.0; 3])));
    }
}
