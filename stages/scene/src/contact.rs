//! Where the tumour meets the kidney: per-vertex contact field on the tumour surface, exposed
//! fraction, the contact line (the field's zero iso-line), and the kidney's outward normal there.

use std::collections::BTreeMap;

use surgforge_mesh::Mesh;
use surgforge_mesh::quality::SurfaceGrid;

use crate::geometry::{V3, add, dist, normalize, scale, sub, triangle_normal_area};

/// The contact between a tumour surface and a kidney surface, both in one frame.
#[derive(Debug, Clone)]
pub struct Contact {
    /// Per tumour vertex: distance to the kidney surface minus the tolerance, negated (≤ −tol)
    /// where the vertex lies inside the kidney. Negative = contact, positive = exposed.
    pub field: Vec<f64>,
    /// Exposed share of the tumour's area: each triangle counts by the share of its corners with
    /// a positive field.
    pub exposed_fraction: f64,
    /// Closed zero iso-lines of `field` on the tumour surface, longest first.
    pub loops: Vec<Vec<V3>>,
    /// Area-weighted outward normal of the kidney triangles within the tolerance of the tumour
    /// surface (the contact patch), unit; `None` without such triangles.
    pub patch_normal: Option<V3>,
    /// Area of that patch (scene units²).
    pub patch_area: f64,
}

fn points_mesh(points: &[V3]) -> Mesh {
    Mesh { vertices: points.to_vec(), triangles: Vec::new() }
}

/// Analyses the contact. `inside_kidney(p)` says whether a point lies in the kidney's voxels.
pub fn analyse(tumour: &Mesh, kidney: &Mesh, tol: f64, inside_kidney: impl Fn(V3) -> bool) -> Contact {
    let grid = SurfaceGrid::new(kidney, tumour);
    let d = grid.distances(&tumour.vertices);
    let field: Vec<f64> = tumour
        .vertices
        .iter()
        .zip(&d)
        .map(|(&p, &d)| {
            if d <= tol {
                d - tol
            } else if inside_kidney(p) {
                -d - tol
            } else {
                d - tol
            }
        })
        .collect();
    let (mut total, mut exposed) = (0.0, 0.0);
    for t in &tumour.triangles {
        let (_, a) = triangle_normal_area(tumour.corners(t));
        total += a;
        exposed += a * t.iter().filter(|&&v| field[v as usize] > 0.0).count() as f64 / 3.0;
    }
    let exposed_fraction = if total > 0.0 { exposed / total } else { 0.0 };

    let centres: Vec<V3> = kidney.triangles.iter().map(|t| scale(mesh_sum(kidney.corners(t)), 1.0 / 3.0)).collect();
    let tgrid = SurfaceGrid::new(tumour, &points_mesh(&centres));
    let dk = tgrid.distances(&centres);
    let mut acc = [0.0; 3];
    let mut patch_area = 0.0;
    for (t, &dd) in kidney.triangles.iter().zip(&dk) {
        if dd <= tol {
            let (n, a) = triangle_normal_area(kidney.corners(t));
            acc = add(acc, scale(n, a));
            patch_area += a;
        }
    }
    let mut loops = iso_loops(tumour, &field);
    loops.sort_by(|a, b| loop_length(b).total_cmp(&loop_length(a)));
    Contact { field, exposed_fraction, loops, patch_normal: normalize(acc), patch_area }
}

fn mesh_sum(p: [V3; 3]) -> V3 {
    add(add(p[0], p[1]), p[2])
}

/// The length of a closed polyline.
pub fn loop_length(points: &[V3]) -> f64 {
    (0..points.len()).map(|i| dist(points[i], points[(i + 1) % points.len()])).sum()
}

/// Closed zero iso-lines of a per-vertex field on a closed triangle mesh (marching triangles:
/// one segment per triangle whose corners change sign, chained through shared edges), in
/// triangle order. Open chains (a non-manifold edge) are dropped.
pub fn iso_loops(mesh: &Mesh, f: &[f64]) -> Vec<Vec<V3>> {
    let pos = |v: u32| f[v as usize] > 0.0;
    let mut ids: BTreeMap<(u32, u32), usize> = BTreeMap::new();
    let mut points: Vec<V3> = Vec::new();
    let mut adj: Vec<Vec<usize>> = Vec::new();
    let mut id_of = |a: u32, b: u32, points: &mut Vec<V3>, adj: &mut Vec<Vec<usize>>| -> usize {
        let key = (a.min(b), a.max(b));
        *ids.entry(key).or_insert_with(|| {
            let (fa, fb) = (f[key.0 as usize], f[key.1 as usize]);
            let t = (fa / (fa - fb)).clamp(0.0, 1.0);
            let (pa, pb) = (mesh.vertices[key.0 as usize], mesh.vertices[key.1 as usize]);
            points.push(add(pa, scale(sub(pb, pa), t)));
            adj.push(Vec::new());
            points.len() - 1
        })
    };
    for t in &mesh.triangles {
        let edges = [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])];
        let crossing: Vec<(u32, u32)> = edges.into_iter().filter(|&(a, b)| pos(a) != pos(b)).collect();
        if crossing.len() == 2 {
            let i = id_of(crossing[0].0, crossing[0].1, &mut points, &mut adj);
            let j = id_of(crossing[1].0, crossing[1].1, &mut points, &mut adj);
            adj[i].push(j);
            adj[j].push(i);
        }
    }
    let mut seen = vec![false; points.len()];
    let mut loops = Vec::new();
    for start in 0..points.len() {
        if seen[start] || adj[start].len() != 2 {
            continue;
        }
        let mut chain = vec![start];
        seen[start] = true;
        let (mut prev, mut cur) = (start, adj[start][0]);
        let closed = loop {
            if cur == start {
                break true;
            }
            if seen[cur] || adj[cur].len() != 2 {
                break false;
            }
            seen[cur] = true;
            chain.push(cur);
            let next = if adj[cur][0] == prev { adj[cur][1] } else { adj[cur][0] };
            prev = cur;
            cur = next;
        };
        if closed && chain.len() >= 3 {
            loops.push(chain.into_iter().map(|i| points[i]).collect());
        }
    }
    loops
}

/// Points every `step` of arc length around a closed polyline, starting at its first point;
/// `step` is shrunk or stretched (by less than half) so that a whole number of samples closes it.
/// Returns the samples and the step used.
pub fn resample_closed(points: &[V3], step: f64) -> (Vec<V3>, f64) {
    let total = loop_length(points);
    let n = ((total / step).round() as usize).max(3);
    let step = total / n as f64;
    let mut out = Vec::with_capacity(n);
    let (mut seg, mut seg_start) = (0usize, 0.0f64);
    for k in 0..n {
        let s = k as f64 * step;
        loop {
            let a = points[seg];
            let b = points[(seg + 1) % points.len()];
            let len = dist(a, b);
            if s <= seg_start + len || seg + 1 == points.len() {
                let t = if len > 0.0 { ((s - seg_start) / len).clamp(0.0, 1.0) } else { 0.0 };
                out.push(add(a, scale(sub(b, a), t)));
                break;
            }
            seg_start += len;
            seg += 1;
        }
    }
    (out, step)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An octahedron with its top vertex exposed: the iso-line goes round its equator.
    #[test]
    fn iso_line_round_an_octahedron() {
        let m = Mesh {
            vertices: vec![
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [-1.0, 0.0, 0.0],
                [0.0, -1.0, 0.0],
                [0.0, 0.0, 1.0],
                [0.0, 0.0, -1.0],
            ],
            triangles: vec![[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4], [1, 0, 5], [2, 1, 5], [3, 2, 5], [0, 3, 5]],
        };
        let f = [-1.0, -1.0, -1.0, -1.0, 1.0, -1.0];
        let loops = iso_loops(&m, &f);
        assert_eq!(loops.len(), 1);
        assert_eq!(loops[0].len(), 4);
        for p in &loops[0] {
            assert!((p[2] - 0.5).abs() < 1e-12);
        }
        let (r, step) = resample_closed(&loops[0], 0.1);
        assert!((step * r.len() as f64 - loop_length(&loops[0])).abs() < 1e-9);
        assert!(dist(r[0], loops[0][0]) < 1e-12);
        for w in r.windows(2) {
            assert!(dist(w[0], w[1]) <= step + 1e-9);
        }
    }
}
