//! The QA record of a mesh, and point-to-surface distances through a uniform grid of triangles.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::cleanup::topology;
use crate::mesh::{Mesh, add, dot, norm, scale, sub};

/// What a mesh is, measured. Volumes in millilitres, areas in mm², distances in mm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshQa {
    pub vertices: usize,
    pub triangles: usize,
    /// Vertex-connected components (after cleanup).
    pub components: usize,
    /// Every edge shared by exactly two oppositely wound triangles.
    pub watertight: bool,
    /// No edge with more than two triangles, no pinched vertex, no repeated index.
    pub manifold: bool,
    /// V − E + F.
    pub euler_characteristic: i64,
    /// Total genus Σ (2 − χᵢ)/2 over components; meaningful when watertight.
    pub genus: i64,
    /// Signed enclosed volume of the final mesh, mL.
    pub volume_ml: f64,
    /// Voxel count × voxel volume of the (filtered) mask, mL.
    pub mask_volume_ml: f64,
    /// (volume_ml − mask_volume_ml) / mask_volume_ml.
    pub volume_error: f64,
    /// Enclosed volume of the raw marching-cubes surface, mL.
    pub raw_volume_ml: f64,
    /// Surface area, mm².
    pub area_mm2: f64,
    /// Mean of the point-to-surface distances between the final mesh's vertices and the raw
    /// marching-cubes surface, both directions pooled, mm.
    pub mean_distance_mm: f64,
    /// Symmetric Hausdorff distance (over vertices) between the final and the raw surface, mm.
    pub hausdorff_mm: f64,
    /// Smallest triangle radius ratio 2·r_in/r_circ (1 equilateral, 0 degenerate).
    pub min_radius_ratio: f64,
    /// Mean triangle radius ratio.
    pub mean_radius_ratio: f64,
}

/// Measures `mesh` against the raw marching-cubes surface `raw` and the mask volume (mm³).
pub fn measure(mesh: &Mesh, raw: &Mesh, mask_volume_mm3: f64) -> MeshQa {
    let top = topology(mesh);
    let volume = mesh.signed_volume_mm3();
    let (mean_d, hausdorff) = surface_distances(mesh, raw);
    let (min_q, mean_q) = radius_ratios(mesh);
    MeshQa {
        vertices: top.vertices,
        triangles: top.triangles,
        components: top.components,
        watertight: top.is_watertight() && top.triangles > 0,
        manifold: top.is_manifold(),
        euler_characteristic: top.euler_characteristic(),
        genus: top.genus(),
        volume_ml: volume / 1000.0,
        mask_volume_ml: mask_volume_mm3 / 1000.0,
        volume_error: if mask_volume_mm3 > 0.0 { (volume - mask_volume_mm3) / mask_volume_mm3 } else { 0.0 },
        raw_volume_ml: raw.signed_volume_mm3() / 1000.0,
        area_mm2: mesh.area_mm2(),
        mean_distance_mm: mean_d,
        hausdorff_mm: hausdorff,
        min_radius_ratio: min_q,
        mean_radius_ratio: mean_q,
    }
}

/// (min, mean) of the triangle radius ratio 2·r_in/r_circ = (b+c−a)(c+a−b)(a+b−c)/(abc).
pub fn radius_ratios(mesh: &Mesh) -> (f64, f64) {
    if mesh.triangles.is_empty() {
        return (0.0, 0.0);
    }
    let q: Vec<f64> = mesh
        .triangles
        .par_iter()
        .map(|t| {
            let [p0, p1, p2] = mesh.corners(t);
            let (a, b, c) = (norm(sub(p1, p2)), norm(sub(p2, p0)), norm(sub(p0, p1)));
            let d = a * b * c;
            if d <= 0.0 { 0.0 } else { ((b + c - a) * (c + a - b) * (a + b - c) / d).max(0.0) }
        })
        .collect();
    let min = q.iter().copied().fold(f64::INFINITY, f64::min);
    (min, q.iter().sum::<f64>() / q.len() as f64)
}

/// (mean, max) of the distances from `a`'s vertices to surface `b` and from `b`'s vertices to
/// surface `a`, pooled. Zero for empty meshes.
pub fn surface_distances(a: &Mesh, b: &Mesh) -> (f64, f64) {
    if a.is_empty() || b.is_empty() {
        return (0.0, 0.0);
    }
    // Both directions at once: one grid's (sequential) build overlaps the other's queries.
    let (ab, ba) =
        rayon::join(|| SurfaceGrid::new(b, a).distances(&a.vertices), || SurfaceGrid::new(a, b).distances(&b.vertices));
    let n = (ab.len() + ba.len()) as f64;
    let sum: f64 = ab.iter().chain(&ba).sum();
    let max = ab.iter().chain(&ba).copied().fold(0.0, f64::max);
    (sum / n, max)
}

/// Triangles of one mesh binned into a uniform grid of cubic cells, for nearest-triangle queries.
pub struct SurfaceGrid<'m> {
    mesh: &'m Mesh,
    lo: [f64; 3],
    cell: f64,
    dims: [usize; 3],
    /// CSR: triangles of cell c are `items[starts[c]..starts[c + 1]]`.
    starts: Vec<u32>,
    items: Vec<u32>,
    /// Each triangle's bounding box.
    boxes: Vec<([f64; 3], [f64; 3])>,
}

impl<'m> SurfaceGrid<'m> {
    /// A grid over `mesh`'s triangles whose box also covers the vertices of `queries`.
    pub fn new(mesh: &'m Mesh, queries: &Mesh) -> Self {
        let (mut lo, mut hi) = mesh.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
        if let Some((qlo, qhi)) = queries.bounds() {
            for a in 0..3 {
                lo[a] = lo[a].min(qlo[a]);
                hi[a] = hi[a].max(qhi[a]);
            }
        }
        // About two triangles' size per cell.
        let area = mesh.area_mm2().max(1e-12);
        let mean_edge = (4.0 * area / (3f64.sqrt() * mesh.triangles.len() as f64)).sqrt();
        let ext: [f64; 3] = std::array::from_fn(|a| hi[a] - lo[a]);
        let mut cell = (2.0 * mean_edge).max(1e-9);
        // Cap the cell count.
        while ext.iter().map(|e| (e / cell).floor() + 1.0).product::<f64>() > 8.0e6 {
            cell *= 1.5;
        }
        let dims: [usize; 3] = std::array::from_fn(|a| (ext[a] / cell).floor() as usize + 1);
        let cell_of = |p: [f64; 3]| -> [usize; 3] {
            std::array::from_fn(|a| (((p[a] - lo[a]) / cell).floor().max(0.0) as usize).min(dims[a] - 1))
        };
        let ncell = dims[0] * dims[1] * dims[2];
        let boxes: Vec<([f64; 3], [f64; 3])> = mesh
            .triangles
            .iter()
            .map(|t| {
                let [p0, p1, p2] = mesh.corners(t);
                let tlo = std::array::from_fn(|a| p0[a].min(p1[a]).min(p2[a]));
                let thi = std::array::from_fn(|a| p0[a].max(p1[a]).max(p2[a]));
                (tlo, thi)
            })
            .collect();
        let ranges: Vec<([usize; 3], [usize; 3])> = boxes.iter().map(|(lo, hi)| (cell_of(*lo), cell_of(*hi))).collect();
        let mut counts = vec![0u32; ncell + 1];
        let index = |c: [usize; 3]| c[0] + dims[0] * (c[1] + dims[1] * c[2]);
        for (clo, chi) in &ranges {
            for k in clo[2]..=chi[2] {
                for j in clo[1]..=chi[1] {
                    for i in clo[0]..=chi[0] {
                        counts[index([i, j, k]) + 1] += 1;
                    }
                }
            }
        }
        for c in 0..ncell {
            counts[c + 1] += counts[c];
        }
        let mut fill = counts.clone();
        let mut items = vec![0u32; counts[ncell] as usize];
        for (ti, (clo, chi)) in ranges.iter().enumerate() {
            for k in clo[2]..=chi[2] {
                for j in clo[1]..=chi[1] {
                    for i in clo[0]..=chi[0] {
                        let c = index([i, j, k]);
                        items[fill[c] as usize] = ti as u32;
                        fill[c] += 1;
                    }
                }
            }
        }
        SurfaceGrid { mesh, lo, cell, dims, starts: counts, items, boxes }
    }

    /// Distance from `p` to the nearest triangle (see [`SurfaceGrid::nearest`]).
    pub fn distance(&self, p: [f64; 3]) -> f64 {
        self.nearest(p, None).0.sqrt()
    }

    /// Squared distance from `p` to the nearest triangle, and that triangle. Cells are searched in
    /// growing Chebyshev rings until nothing outside the searched box can be nearer; a cell, and a
    /// triangle, whose box is already farther than the nearest hit is skipped. `hint` (a triangle
    /// near `p`, such as the previous query's nearest) starts the search with its distance as the
    /// bound. The result is the exact minimum whatever the hint: pruning only skips what cannot be
    /// nearer, so the value is the same bits as a search of every triangle.
    pub fn nearest(&self, p: [f64; 3], hint: Option<u32>) -> (f64, u32) {
        let c: [isize; 3] = std::array::from_fn(|a| {
            (((p[a] - self.lo[a]) / self.cell).floor() as isize).clamp(0, self.dims[a] as isize - 1)
        });
        let (mut best, mut best_t) = (f64::INFINITY, u32::MAX);
        if let Some(t) = hint.filter(|&t| (t as usize) < self.mesh.triangles.len()) {
            best = point_triangle_distance2(p, self.mesh.corners(&self.mesh.triangles[t as usize]));
            best_t = t;
        }
        // Squared distance from p to the box [lo, hi].
        let box_d2 = |lo: [f64; 3], hi: [f64; 3]| -> f64 {
            (0..3).map(|a| (lo[a] - p[a]).max(0.0).max(p[a] - hi[a])).map(|d| d * d).sum()
        };
        let max_r = *self.dims.iter().max().unwrap_or(&1) as isize;
        for r in 0..=max_r {
            for k in (c[2] - r).max(0)..=(c[2] + r).min(self.dims[2] as isize - 1) {
                for j in (c[1] - r).max(0)..=(c[1] + r).min(self.dims[1] as isize - 1) {
                    let inner_jk = (j - c[1]).abs() < r && (k - c[2]).abs() < r;
                    let mut i = (c[0] - r).max(0);
                    let i_end = (c[0] + r).min(self.dims[0] as isize - 1);
                    while i <= i_end {
                        // On the shell: every i where j and k are on it, else only i = c ± r.
                        if inner_jk && (i - c[0]).abs() < r {
                            i = c[0] + r;
                            continue;
                        }
                        let (iu, ju, ku) = (i as usize, j as usize, k as usize);
                        let clo = [iu, ju, ku].map(|x| x as f64);
                        let clo: [f64; 3] = std::array::from_fn(|a| self.lo[a] + clo[a] * self.cell);
                        let chi: [f64; 3] = std::array::from_fn(|a| clo[a] + self.cell);
                        if box_d2(clo, chi) <= best {
                            let cell = iu + self.dims[0] * (ju + self.dims[1] * ku);
                            for &t in &self.items[self.starts[cell] as usize..self.starts[cell + 1] as usize] {
                                let (tlo, thi) = &self.boxes[t as usize];
                                if box_d2(*tlo, *thi) > best {
                                    continue;
                                }
                                let d =
                                    point_triangle_distance2(p, self.mesh.corners(&self.mesh.triangles[t as usize]));
                                if d < best {
                                    best = d;
                                    best_t = t;
                                }
                            }
                        }
                        i += 1;
                    }
                }
            }
            // Nothing outside the searched box of cells is nearer than its nearest face to p.
            let margin = (0..3)
                .map(|a| {
                    let lo = self.lo[a] + (c[a] - r) as f64 * self.cell;
                    let hi = self.lo[a] + (c[a] + r + 1) as f64 * self.cell;
                    (p[a] - lo).min(hi - p[a])
                })
                .fold(f64::INFINITY, f64::min);
            if best.is_finite() && best <= margin * margin {
                break;
            }
        }
        (best, best_t)
    }

    /// Distances of many points, in input order: in blocks of consecutive points (mesh vertices
    /// come in surface order, so each block's queries are near one another), each query starting
    /// from the previous one's nearest triangle.
    pub fn distances(&self, points: &[[f64; 3]]) -> Vec<f64> {
        points
            .par_chunks(1024)
            .flat_map_iter(|block| {
                let mut hint = None;
                block.iter().map(move |&p| {
                    let (d2, t) = self.nearest(p, hint);
                    hint = Some(t);
                    d2.sqrt()
                })
            })
            .collect()
    }
}

/// Squared distance from `p` to triangle `t` (Ericson, Real-Time Collision Detection, 5.1.5).
pub fn point_triangle_distance2(p: [f64; 3], t: [[f64; 3]; 3]) -> f64 {
    let [a, b, c] = t;
    let ab = sub(b, a);
    let ac = sub(c, a);
    let ap = sub(p, a);
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    let q = if d1 <= 0.0 && d2 <= 0.0 {
        a
    } else {
        let bp = sub(p, b);
        let d3 = dot(ab, bp);
        let d4 = dot(ac, bp);
        if d3 >= 0.0 && d4 <= d3 {
            b
        } else {
            let vc = d1 * d4 - d3 * d2;
            if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
                add(a, scale(ab, d1 / (d1 - d3)))
            } else {
                let cp = sub(p, c);
                let d5 = dot(ab, cp);
                let d6 = dot(ac, cp);
                if d6 >= 0.0 && d5 <= d6 {
                    c
                } else {
                    let vb = d5 * d2 - d1 * d6;
                    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
                        add(a, scale(ac, d2 / (d2 - d6)))
                    } else {
                        let va = d3 * d6 - d5 * d4;
                        if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
                            add(b, scale(sub(c, b), (d4 - d3) / ((d4 - d3) + (d5 - d6))))
                        } else {
                            let denom = va + vb + vc;
                            if denom.abs() < f64::MIN_POSITIVE {
                                // Degenerate triangle: nearest of its corners.
                                let da = dot(ap, ap);
                                let db = dot(sub(p, b), sub(p, b));
                                let dc = dot(cp, cp);
                                return da.min(db).min(dc);
                            }
                            let v = vb / denom;
                            let w = vc / denom;
                            add(a, add(scale(ab, v), scale(ac, w)))
                        }
                    }
                }
            }
        }
    };
    let d = sub(p, q);
    dot(d, d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::tests::unit_cube;

    #[test]
    fn point_triangle_regions() {
        let t = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        assert!((point_triangle_distance2([0.2, 0.2, 2.0], t) - 4.0).abs() < 1e-12);
        assert!((point_triangle_distance2([-1.0, -1.0, 0.0], t) - 2.0).abs() < 1e-12);
        assert!((point_triangle_distance2([1.0, 1.0, 0.0], t) - 0.5).abs() < 1e-12);
        assert!((point_triangle_distance2([0.5, -2.0, 0.0], t) - 4.0).abs() < 1e-12);
    }

    #[test]
    fn grid_distance_matches_brute_force() {
        let cube = unit_cube();
        let g = SurfaceGrid::new(&cube, &cube);
        for p in [[0.5, 0.5, 0.5], [0.1, 0.2, 0.3], [0.9, 0.5, 0.5], [0.0, 0.0, 0.0]] {
            let brute = cube
                .triangles
                .iter()
                .map(|t| point_triangle_distance2(p, cube.corners(t)))
                .fold(f64::INFINITY, f64::min)
                .sqrt();
            assert!((g.distance(p) - brute).abs() < 1e-12, "{p:?}");
        }
    }

    #[test]
    fn pruned_and_hinted_distances_are_the_exact_minimum_bit_for_bit() {
        // A bumpy closed surface (a phantom kidney meshed) and points around, on and far from it.
        let mut affine = surgforge_ct::volume::IDENTITY;
        for (a, s) in [0.8, 1.0, 1.25].into_iter().enumerate() {
            affine[a][a] = s;
        }
        let mut labels = surgforge_ct::Volume::filled([28, 24, 20], affine, 0u8);
        for k in 0..20 {
            for j in 0..24 {
                for i in 0..28 {
                    let w = labels.world([i as f64, j as f64, k as f64]);
                    let q = [w[0] - 11.0, w[1] - 12.0, w[2] - 12.0];
                    let r = 7.0 + 1.5 * (q[0] * 0.7).sin() * (q[2] * 0.5).cos();
                    let idx = labels.index(i, j, k);
                    labels.data[idx] = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] <= r * r) as u8;
                }
            }
        }
        let mesh = crate::marching_cubes::marching_cubes(&crate::crop_label(&labels, 1).expect("a blob"), 0.0);
        assert!(mesh.triangles.len() > 500, "{}", mesh.triangles.len());
        let mut rng = surgforge_contract::SplitMix64(11);
        let (lo, hi) = mesh.bounds().expect("bounds");
        let mut points: Vec<[f64; 3]> =
            (0..400).map(|_| std::array::from_fn(|a| rng.range(lo[a] - 6.0, hi[a] + 6.0))).collect();
        points.extend(mesh.vertices.iter().step_by(7).copied());
        points.push([lo[0] - 100.0, hi[1] + 50.0, 0.0]);
        let queries = Mesh { vertices: points.clone(), triangles: Vec::new() };
        let grid = SurfaceGrid::new(&mesh, &queries);
        let got = grid.distances(&points);
        for (p, d) in points.iter().zip(&got) {
            let brute = mesh
                .triangles
                .iter()
                .map(|t| point_triangle_distance2(*p, mesh.corners(t)))
                .fold(f64::INFINITY, f64::min)
                .sqrt();
            assert_eq!(d.to_bits(), brute.to_bits(), "{p:?}: {d} vs {brute}");
            assert_eq!(grid.distance(*p).to_bits(), brute.to_bits());
        }
    }

    #[test]
    fn shifted_copy_is_at_its_shift() {
        let a = unit_cube();
        let mut b = unit_cube();
        for v in &mut b.vertices {
            *v = v.map(|x| (x - 0.5) * 1.2 + 0.5);
        }
        let (mean, max) = surface_distances(&a, &b);
        let corner = 0.1 * 3f64.sqrt();
        assert!((max - corner).abs() < 1e-9 && (mean - (0.1 + corner) / 2.0).abs() < 1e-9, "{mean} {max}");
        let qa = measure(&a, &a, 1000.0);
        assert!(qa.watertight && qa.manifold && qa.genus == 0);
        assert!((qa.volume_ml - 0.001).abs() < 1e-12 && qa.mean_distance_mm == 0.0);
        assert!(qa.min_radius_ratio > 0.8);
    }
}
