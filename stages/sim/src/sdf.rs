//! Signed distance to a closed triangle mesh: the nearest point by a bounding-volume hierarchy,
//! the sign from the angle-weighted pseudo-normal of the nearest feature (face, edge or vertex;
//! Bærentzen & Aanæs 2005), which is exact for closed, consistently oriented meshes — the mesh
//! stage's output. Negative inside.

use std::collections::HashMap;

use surgforge_mesh::Mesh;
use surgforge_scene::geometry::{V3, add, cross, dot, norm, scale, sub};

/// Triangles per leaf.
const LEAF: usize = 4;

#[derive(Debug, Clone, Copy)]
struct Node {
    lo: V3,
    hi: V3,
    /// Leaf: `first..first + count` in `order`; inner: children `first` and `first + 1`, count 0.
    first: u32,
    count: u32,
}

/// Where on a triangle the nearest point lies.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Feature {
    Face,
    /// Edge k: from corner k to corner (k + 1) % 3.
    Edge(u8),
    Vertex(u8),
}

/// A mesh prepared for distance queries.
#[derive(Debug, Clone)]
pub struct MeshDistance {
    vertices: Vec<V3>,
    triangles: Vec<[u32; 3]>,
    face_normals: Vec<V3>,
    /// Per triangle, the pseudo-normal of each edge k (sum of the adjacent face normals).
    edge_normals: Vec<[V3; 3]>,
    /// Angle-weighted vertex pseudo-normals.
    vertex_normals: Vec<V3>,
    nodes: Vec<Node>,
    order: Vec<u32>,
}

/// The result of a query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nearest {
    /// Signed distance, mm (negative inside).
    pub distance: f64,
    /// The nearest surface point.
    pub point: V3,
}

fn unit(v: V3) -> V3 {
    let l = norm(v);
    if l > 0.0 { scale(v, 1.0 / l) } else { [0.0; 3] }
}

fn box_distance2(p: V3, lo: V3, hi: V3) -> f64 {
    (0..3)
        .map(|k| {
            let d = (lo[k] - p[k]).max(p[k] - hi[k]).max(0.0);
            d * d
        })
        .sum()
}

/// The nearest point of triangle abc to p, and its feature (Ericson, Real-Time Collision
/// Detection, 5.1.5).
fn closest_on_triangle(p: V3, a: V3, b: V3, c: V3) -> (V3, Feature) {
    let ab = sub(b, a);
    let ac = sub(c, a);
    let ap = sub(p, a);
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, Feature::Vertex(0));
    }
    let bp = sub(p, b);
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (b, Feature::Vertex(1));
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (add(a, scale(ab, v)), Feature::Edge(0));
    }
    let cp = sub(p, c);
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (c, Feature::Vertex(2));
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (add(a, scale(ac, w)), Feature::Edge(2));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (add(b, scale(sub(c, b), w)), Feature::Edge(1));
    }
    let denom = 1.0 / (va + vb + vc);
    let v = vb * denom;
    let w = vc * denom;
    (add(a, add(scale(ab, v), scale(ac, w))), Feature::Face)
}

impl MeshDistance {
    /// Prepares `mesh` (triangles with an index out of range and degenerate ones are left out).
    /// `None` when no triangle remains.
    pub fn new(mesh: &Mesh) -> Option<Self> {
        let vertices = mesh.vertices.clone();
        let nv = vertices.len();
        let mut triangles = Vec::new();
        let mut face_normals = Vec::new();
        for t in &mesh.triangles {
            if t.iter().any(|&i| i as usize >= nv) {
                continue;
            }
            let [a, b, c] = t.map(|i| vertices[i as usize]);
            let n = cross(sub(b, a), sub(c, a));
            if norm(n) <= 1e-12 {
                continue;
            }
            triangles.push(*t);
            face_normals.push(unit(n));
        }
        if triangles.is_empty() {
            return None;
        }
        let mut vertex_normals = vec![[0.0; 3]; nv];
        let mut edges: HashMap<(u32, u32), V3> = HashMap::new();
        for (t, n) in triangles.iter().zip(&face_normals) {
            for k in 0..3 {
                let (i, j, l) = (t[k], t[(k + 1) % 3], t[(k + 2) % 3]);
                let (p, q, r) = (vertices[i as usize], vertices[j as usize], vertices[l as usize]);
                let angle = dot(unit(sub(q, p)), unit(sub(r, p))).clamp(-1.0, 1.0).acos();
                vertex_normals[i as usize] = add(vertex_normals[i as usize], scale(*n, angle));
                let e = edges.entry((i.min(j), i.max(j))).or_insert([0.0; 3]);
                *e = add(*e, *n);
            }
        }
        let edge_normals = triangles
            .iter()
            .map(|t| {
                std::array::from_fn(|k| {
                    let (i, j) = (t[k], t[(k + 1) % 3]);
                    edges[&(i.min(j), i.max(j))]
                })
            })
            .collect();
        let mut out = MeshDistance {
            vertices,
            triangles,
            face_normals,
            edge_normals,
            vertex_normals,
            nodes: Vec::new(),
            order: Vec::new(),
        };
        out.build();
        Some(out)
    }

    fn corners(&self, t: usize) -> [V3; 3] {
        self.triangles[t].map(|i| self.vertices[i as usize])
    }

    fn build(&mut self) {
        let n = self.triangles.len();
        let centroids: Vec<V3> = (0..n)
            .map(|t| {
                let [a, b, c] = self.corners(t);
                scale(add(add(a, b), c), 1.0 / 3.0)
            })
            .collect();
        self.order = (0..n as u32).collect();
        self.nodes.push(Node { lo: [0.0; 3], hi: [0.0; 3], first: 0, count: 0 });
        let mut stack = vec![(0usize, 0usize, n)];
        while let Some((node, start, end)) = stack.pop() {
            let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
            for &t in &self.order[start..end] {
                for p in self.corners(t as usize) {
                    for k in 0..3 {
                        lo[k] = lo[k].min(p[k]);
                        hi[k] = hi[k].max(p[k]);
                    }
                }
            }
            if end - start <= LEAF {
                self.nodes[node] = Node { lo, hi, first: start as u32, count: (end - start) as u32 };
                continue;
            }
            let ext: V3 = std::array::from_fn(|k| hi[k] - lo[k]);
            let axis = (0..3).max_by(|&a, &b| ext[a].total_cmp(&ext[b])).unwrap_or(0);
            let mid = (start + end) / 2;
            self.order[start..end].select_nth_unstable_by(mid - start, |&a, &b| {
                centroids[a as usize][axis].total_cmp(&centroids[b as usize][axis])
            });
            let left = self.nodes.len();
            self.nodes.push(Node { lo: [0.0; 3], hi: [0.0; 3], first: 0, count: 0 });
            self.nodes.push(Node { lo: [0.0; 3], hi: [0.0; 3], first: 0, count: 0 });
            self.nodes[node] = Node { lo, hi, first: left as u32, count: 0 };
            stack.push((left, start, mid));
            stack.push((left + 1, mid, end));
        }
    }

    /// The nearest surface point to `p` and the signed distance (negative inside).
    pub fn nearest(&self, p: V3) -> Nearest {
        let mut best = (f64::INFINITY, [0.0; 3], 0usize, Feature::Face);
        let mut stack: Vec<u32> = Vec::with_capacity(64);
        stack.push(0);
        while let Some(i) = stack.pop() {
            let node = self.nodes[i as usize];
            if box_distance2(p, node.lo, node.hi) >= best.0 {
                continue;
            }
            if node.count > 0 {
                for &t in &self.order[node.first as usize..(node.first + node.count) as usize] {
                    let [a, b, c] = self.corners(t as usize);
                    let (q, f) = closest_on_triangle(p, a, b, c);
                    let d = sub(p, q);
                    let d2 = dot(d, d);
                    if d2 < best.0 {
                        best = (d2, q, t as usize, f);
                    }
                }
            } else {
                // Nearer child last, so that it is searched first.
                let (l, r) = (node.first, node.first + 1);
                let dl = box_distance2(p, self.nodes[l as usize].lo, self.nodes[l as usize].hi);
                let dr = box_distance2(p, self.nodes[r as usize].lo, self.nodes[r as usize].hi);
                if dl < dr {
                    stack.push(r);
                    stack.push(l);
                } else {
                    stack.push(l);
                    stack.push(r);
                }
            }
        }
        let (d2, q, t, f) = best;
        let normal = match f {
            Feature::Face => self.face_normals[t],
            Feature::Edge(k) => self.edge_normals[t][k as usize],
            Feature::Vertex(k) => self.vertex_normals[self.triangles[t][k as usize] as usize],
        };
        let d = d2.sqrt();
        let sign = if dot(sub(p, q), normal) < 0.0 { -1.0 } else { 1.0 };
        Nearest { distance: sign * d, point: q }
    }

    /// The signed distance to the surface, mm (negative inside).
    pub fn signed_distance(&self, p: V3) -> f64 {
        self.nearest(p).distance
    }

    /// The mesh's vertices.
    pub fn vertices(&self) -> &[V3] {
        &self.vertices
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes::{cuboid, icosphere};

    #[test]
    fn sphere_distances_match_the_analytic_ones_inside_and_out() {
        let r = 20.0;
        let mesh = icosphere(r, 4);
        let sdf = MeshDistance::new(&mesh).unwrap();
        let mut rng = surgforge_contract::SplitMix64(7);
        // The tessellation's sagitta bounds the error: r (1 − cos θ) for its edge half-angle.
        for _ in 0..2000 {
            let p = [rng.range(-40.0, 40.0), rng.range(-40.0, 40.0), rng.range(-40.0, 40.0)];
            let exact = norm(p) - r;
            let got = sdf.signed_distance(p);
            assert!((got - exact).abs() < 0.1, "{p:?}: {got} vs {exact}");
        }
    }

    #[test]
    fn box_signs_are_right_at_edges_and_corners() {
        let sdf = MeshDistance::new(&cuboid([0.0; 3], [10.0, 20.0, 30.0])).unwrap();
        // Just outside every edge and corner (where face normals alone give the wrong sign).
        for p in [[-0.5, -0.5, 15.0], [10.5, 20.5, 31.0], [-1.0, 10.0, -1.0], [11.0, -1.0, 31.0]] {
            assert!(sdf.signed_distance(p) > 0.0, "{p:?}");
        }
        for (p, d) in [([5.0, 10.0, 15.0], -5.0), ([1.0, 10.0, 15.0], -1.0), ([5.0, 10.0, 29.5], -0.5)] {
            assert!((sdf.signed_distance(p) - d).abs() < 1e-9, "{p:?}");
        }
        assert!((sdf.signed_distance([13.0, 24.0, 30.0]) - 5.0).abs() < 1e-9);
    }

    #[test]
    fn brute_force_agrees_with_the_hierarchy() {
        let mesh = icosphere(15.0, 3);
        let sdf = MeshDistance::new(&mesh).unwrap();
        let mut rng = surgforge_contract::SplitMix64(3);
        for _ in 0..300 {
            let p = [rng.range(-30.0, 30.0), rng.range(-30.0, 30.0), rng.range(-30.0, 30.0)];
            let brute = (0..sdf.triangles.len())
                .map(|t| {
                    let [a, b, c] = sdf.corners(t);
                    norm(sub(p, closest_on_triangle(p, a, b, c).0))
                })
                .fold(f64::INFINITY, f64::min);
            assert!((sdf.signed_distance(p).abs() - brute).abs() < 1e-9);
        }
    }
}
