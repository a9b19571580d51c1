//! Quadric-error decimation (Garland and Heckbert, 1997) that keeps a closed manifold closed and
//! manifold: an edge collapses only when it passes the link condition (the two vertices share
//! exactly the two neighbours opposite the edge, and no triangle of the link), and when no
//! surrounding triangle would flip or degenerate. Candidates sit in a binary heap ordered by
//! (cost, edge), and are invalidated lazily through per-vertex version stamps; the run is
//! sequential, so the result is the same bytes every time.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use serde::{Deserialize, Serialize};

use crate::cleanup::remove_unused_vertices;
use crate::mesh::{Mesh, cross, dot, norm, sub};

/// The outcome of a decimation run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DecimationReport {
    pub triangles_before: usize,
    pub triangles_after: usize,
    pub collapses: usize,
    /// Square root of the largest quadric error (sum of squared distances to the original planes
    /// around the merged vertices) of any collapse done, mm.
    pub max_error_mm: f64,
}

/// A symmetric 4×4 quadric: a00 a01 a02 a03 a11 a12 a13 a22 a23 a33.
#[derive(Debug, Clone, Copy, Default)]
struct Quadric([f64; 10]);

impl Quadric {
    fn plane(n: [f64; 3], d: f64) -> Self {
        let [a, b, c] = n;
        Quadric([a * a, a * b, a * c, a * d, b * b, b * c, b * d, c * c, c * d, d * d])
    }

    fn add(&mut self, o: &Quadric) {
        for i in 0..10 {
            self.0[i] += o.0[i];
        }
    }

    fn sum(a: &Quadric, b: &Quadric) -> Quadric {
        let mut q = *a;
        q.add(b);
        q
    }

    fn error(&self, p: [f64; 3]) -> f64 {
        let q = &self.0;
        let [x, y, z] = p;
        let e = q[0] * x * x
            + 2.0 * q[1] * x * y
            + 2.0 * q[2] * x * z
            + 2.0 * q[3] * x
            + q[4] * y * y
            + 2.0 * q[5] * y * z
            + 2.0 * q[6] * y
            + q[7] * z * z
            + 2.0 * q[8] * z
            + q[9];
        e.max(0.0)
    }

    /// The minimiser of the quadric, if its 3×3 part is well conditioned.
    fn minimiser(&self) -> Option<[f64; 3]> {
        let q = &self.0;
        let (a, b, c, d, e, f) = (q[0], q[1], q[2], q[4], q[5], q[7]);
        let det = a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c);
        let scale = (a * a + d * d + f * f + 2.0 * (b * b + c * c + e * e)).sqrt();
        if scale <= 0.0 || det.abs() <= 1e-9 * scale * scale * scale {
            return None;
        }
        let r = [-q[3], -q[6], -q[8]];
        // Cramer's rule on the symmetric system.
        let x = (r[0] * (d * f - e * e) - b * (r[1] * f - e * r[2]) + c * (r[1] * e - d * r[2])) / det;
        let y = (a * (r[1] * f - e * r[2]) - r[0] * (b * f - e * c) + c * (b * r[2] - r[1] * c)) / det;
        let z = (a * (d * r[2] - r[1] * e) - b * (b * r[2] - r[1] * c) + r[0] * (b * e - d * c)) / det;
        Some([x, y, z])
    }
}

#[derive(Debug, Clone, Copy)]
struct Candidate {
    key: f64,
    u: u32,
    v: u32,
    stamp_u: u32,
    stamp_v: u32,
}

impl PartialEq for Candidate {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}
impl Eq for Candidate {}
impl PartialOrd for Candidate {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Candidate {
    /// Reversed, so that the max-heap pops the cheapest edge; ties go to the smaller edge.
    fn cmp(&self, o: &Self) -> Ordering {
        o.key.total_cmp(&self.key).then_with(|| (o.u, o.v).cmp(&(self.u, self.v)))
    }
}

struct Decimator {
    pos: Vec<[f64; 3]>,
    quadric: Vec<Quadric>,
    tris: Vec<[u32; 3]>,
    tri_alive: Vec<bool>,
    vtris: Vec<Vec<u32>>,
    stamp: Vec<u32>,
    alive: Vec<bool>,
    heap: BinaryHeap<Candidate>,
    /// Scratch.
    nu: Vec<u32>,
    nv: Vec<u32>,
}

/// Cost regulariser: among equal quadric errors (flat regions) short edges go first, which keeps
/// triangles rounder. Relative to the squared edge length; negligible against real errors.
const LENGTH_WEIGHT: f64 = 1e-4;

/// Smallest accepted cosine between a triangle's normal before and after a collapse.
const MIN_NORMAL_COS: f64 = 0.2;

impl Decimator {
    fn new(mesh: &Mesh) -> Self {
        let nv = mesh.vertices.len();
        let mut quadric = vec![Quadric::default(); nv];
        let mut vtris = vec![Vec::with_capacity(6); nv];
        for (ti, t) in mesh.triangles.iter().enumerate() {
            let p = mesh.corners(t);
            let n = cross(sub(p[1], p[0]), sub(p[2], p[0]));
            let l = norm(n);
            if l > 0.0 {
                let n = n.map(|x| x / l);
                let q = Quadric::plane(n, -dot(n, p[0]));
                for &v in t {
                    quadric[v as usize].add(&q);
                }
            }
            for &v in t {
                vtris[v as usize].push(ti as u32);
            }
        }
        Decimator {
            pos: mesh.vertices.clone(),
            quadric,
            tris: mesh.triangles.clone(),
            tri_alive: vec![true; mesh.triangles.len()],
            vtris,
            stamp: vec![0; nv],
            alive: vec![true; nv],
            heap: BinaryHeap::new(),
            nu: Vec::new(),
            nv: Vec::new(),
        }
    }

    /// Where the merged vertex goes and its quadric error.
    fn placement(&self, u: u32, v: u32) -> ([f64; 3], f64) {
        let q = Quadric::sum(&self.quadric[u as usize], &self.quadric[v as usize]);
        let (pu, pv) = (self.pos[u as usize], self.pos[v as usize]);
        let mid = std::array::from_fn(|a| 0.5 * (pu[a] + pv[a]));
        let len = norm(sub(pu, pv));
        let mut best = (mid, q.error(mid));
        for p in [pu, pv] {
            let e = q.error(p);
            if e < best.1 {
                best = (p, e);
            }
        }
        if let Some(x) = q.minimiser() {
            // Trust the optimum only near the edge (staircase surfaces make it run away).
            if norm(sub(x, mid)) <= len {
                let e = q.error(x);
                if e <= best.1 {
                    best = (x, e);
                }
            }
        }
        best
    }

    fn push(&mut self, a: u32, b: u32) {
        let (u, v) = (a.min(b), a.max(b));
        let (_, e) = self.placement(u, v);
        let len2 = {
            let d = sub(self.pos[u as usize], self.pos[v as usize]);
            dot(d, d)
        };
        self.heap.push(Candidate {
            key: e + LENGTH_WEIGHT * len2,
            u,
            v,
            stamp_u: self.stamp[u as usize],
            stamp_v: self.stamp[v as usize],
        });
    }

    fn neighbours(&self, v: u32, out: &mut Vec<u32>) {
        out.clear();
        for &t in &self.vtris[v as usize] {
            for &w in &self.tris[t as usize] {
                if w != v {
                    out.push(w);
                }
            }
        }
        out.sort_unstable();
        out.dedup();
    }

    /// Link condition and the flip test; `x` is the merged position.
    fn can_collapse(&mut self, u: u32, v: u32, x: [f64; 3]) -> bool {
        // The two triangles on edge uv and their opposite vertices.
        let mut opposite = [u32::MAX; 2];
        let mut n_edge = 0;
        for &t in &self.vtris[u as usize] {
            let tri = self.tris[t as usize];
            if tri.contains(&v) {
                if n_edge == 2 {
                    return false;
                }
                opposite[n_edge] = tri.iter().copied().find(|&w| w != u && w != v).unwrap_or(u32::MAX);
                n_edge += 1;
            }
        }
        if n_edge != 2 || opposite[0] == opposite[1] {
            return false;
        }
        let mut nu = std::mem::take(&mut self.nu);
        let mut nv = std::mem::take(&mut self.nv);
        self.neighbours(u, &mut nu);
        self.neighbours(v, &mut nv);
        let mut common = 0;
        let (mut i, mut j) = (0, 0);
        let mut ok = true;
        while i < nu.len() && j < nv.len() {
            match nu[i].cmp(&nv[j]) {
                Ordering::Less => i += 1,
                Ordering::Greater => j += 1,
                Ordering::Equal => {
                    if nu[i] != opposite[0] && nu[i] != opposite[1] {
                        ok = false;
                    }
                    common += 1;
                    i += 1;
                    j += 1;
                }
            }
        }
        // A component with only the two wings (a tetrahedron) must not fold flat.
        if ok && common == 2 && nu.len() == 3 && nv.len() == 3 {
            ok = false;
        }
        self.nu = nu;
        self.nv = nv;
        if !ok || common != 2 {
            return false;
        }
        // Edge-link: the opposite vertices must not form a triangle with u and with v both.
        let has_tri = |s: &Self, a: u32| {
            s.vtris[a as usize].iter().any(|&t| {
                let tri = s.tris[t as usize];
                tri.contains(&opposite[0]) && tri.contains(&opposite[1])
            })
        };
        if has_tri(self, u) && has_tri(self, v) {
            return false;
        }
        // No triangle around u or v may flip or collapse.
        for &a in &[u, v] {
            for &t in &self.vtris[a as usize] {
                let tri = self.tris[t as usize];
                if tri.contains(&u) && tri.contains(&v) {
                    continue;
                }
                let old = tri.map(|w| self.pos[w as usize]);
                let new = tri.map(|w| if w == a { x } else { self.pos[w as usize] });
                let n0 = cross(sub(old[1], old[0]), sub(old[2], old[0]));
                let n1 = cross(sub(new[1], new[0]), sub(new[2], new[0]));
                let (l0, l1) = (norm(n0), norm(n1));
                if l1 <= 1e-12 * (dot(sub(new[1], new[0]), sub(new[1], new[0])) + 1e-300) {
                    return false;
                }
                if dot(n0, n1) < MIN_NORMAL_COS * l0 * l1 {
                    return false;
                }
            }
        }
        true
    }

    /// Collapses v into u at `x`.
    fn collapse(&mut self, u: u32, v: u32, x: [f64; 3]) {
        self.pos[u as usize] = x;
        let qv = self.quadric[v as usize];
        self.quadric[u as usize].add(&qv);
        self.alive[v as usize] = false;
        self.stamp[u as usize] += 1;
        self.stamp[v as usize] += 1;
        let vt = std::mem::take(&mut self.vtris[v as usize]);
        for t in vt {
            let tri = self.tris[t as usize];
            if tri.contains(&u) {
                self.tri_alive[t as usize] = false;
                for &w in &tri {
                    if w != v {
                        self.vtris[w as usize].retain(|&s| s != t);
                    }
                }
            } else {
                self.tris[t as usize] = tri.map(|w| if w == v { u } else { w });
                self.vtris[u as usize].push(t);
            }
        }
        let mut nu = std::mem::take(&mut self.nu);
        self.neighbours(u, &mut nu);
        for &w in &nu {
            self.push(u, w);
        }
        self.nu = nu;
    }
}

/// Decimates a closed manifold `mesh` in place until at most `target_ratio` of its triangles remain
/// (1 or more: no size target) or the next collapse would exceed `max_error_mm` (quadric error,
/// mm; `None`: unbounded), whichever comes first. Stops early when no edge may collapse without
/// breaking topology.
pub fn decimate(mesh: &mut Mesh, target_ratio: f64, max_error_mm: Option<f64>) -> DecimationReport {
    let before = mesh.triangles.len();
    let target = if target_ratio >= 1.0 || !target_ratio.is_finite() {
        if max_error_mm.is_none() {
            return DecimationReport {
                triangles_before: before,
                triangles_after: before,
                collapses: 0,
                max_error_mm: 0.0,
            };
        }
        0
    } else {
        (target_ratio.max(0.0) * before as f64).round() as usize
    };
    let max_err2 = max_error_mm.map(|e| e * e).unwrap_or(f64::INFINITY);
    let mut d = Decimator::new(mesh);
    for t in &mesh.triangles {
        for c in 0..3 {
            let (a, b) = (t[c], t[(c + 1) % 3]);
            // Each edge of a closed mesh is used once in each direction: push it once.
            if a < b {
                d.push(a, b);
            }
        }
    }
    let mut live = before;
    let mut collapses = 0;
    let mut worst = 0.0f64;
    while live > target.max(4) {
        let Some(c) = d.heap.pop() else { break };
        let (u, v) = (c.u as usize, c.v as usize);
        if !d.alive[u] || !d.alive[v] || d.stamp[u] != c.stamp_u || d.stamp[v] != c.stamp_v {
            continue;
        }
        let (x, e) = d.placement(c.u, c.v);
        if e > max_err2 {
            break;
        }
        if !d.can_collapse(c.u, c.v, x) {
            continue;
        }
        d.collapse(c.u, c.v, x);
        worst = worst.max(e);
        collapses += 1;
        live -= 2;
    }
    let triangles: Vec<[u32; 3]> = d.tris.iter().zip(&d.tri_alive).filter(|(_, a)| **a).map(|(t, _)| *t).collect();
    mesh.vertices = d.pos;
    mesh.triangles = triangles;
    remove_unused_vertices(mesh);
    DecimationReport {
        triangles_before: before,
        triangles_after: mesh.triangles.len(),
        collapses,
        max_error_mm: worst.sqrt(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cleanup::topology;
    use crate::marching_cubes::marching_cubes;
    use crate::mesh::tests::unit_cube;
    use surgforge_ct::Volume;
    use surgforge_ct::volume::IDENTITY;

    fn blob() -> Mesh {
        let n = 24;
        let mut m = Volume::filled([n, n, n], IDENTITY, 0u8);
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let (x, y, z) = (i as f64 - 11.5, j as f64 - 11.5, k as f64 - 11.5);
                    let r = (x * x + y * y + z * z).sqrt();
                    let idx = m.index(i, j, k);
                    m.data[idx] = (r < 9.0 + 1.5 * (x * 0.7).sin()) as u8;
                }
            }
        }
        marching_cubes(&m, 0.0)
    }

    #[test]
    fn decimation_keeps_a_closed_manifold() {
        let mut m = blob();
        let v0 = m.signed_volume_mm3();
        let before = m.triangles.len();
        let r = decimate(&mut m, 0.1, None);
        let t = topology(&m);
        assert!(t.is_closed_manifold(), "{t:?}");
        assert_eq!(t.genus(), topology(&blob()).genus());
        assert!(m.triangles.len() as f64 <= 0.1 * before as f64 + 2.0, "{r:?}");
        assert!((m.signed_volume_mm3() / v0 - 1.0).abs() < 0.03);
    }

    #[test]
    fn deterministic_and_error_bounded() {
        let mut a = blob();
        let mut b = blob();
        decimate(&mut a, 0.2, None);
        decimate(&mut b, 0.2, None);
        assert_eq!(a, b);
        let mut c = blob();
        let r = decimate(&mut c, 0.0, Some(0.05));
        assert!(r.max_error_mm <= 0.05 && r.collapses > 0);
        assert!(topology(&c).is_closed_manifold());
    }

    #[test]
    fn cube_stops_before_folding() {
        let mut m = unit_cube();
        decimate(&mut m, 0.0, None);
        let t = topology(&m);
        assert!(t.is_closed_manifold(), "{t:?}");
        assert!(m.triangles.len() >= 4);
    }
}
