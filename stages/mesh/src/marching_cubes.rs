//! Marching cubes on a binary mask, with a case table that is consistent across cube faces.
//!
//! The table is not Lorensen's: it is derived, for each of the 256 corner patterns and each choice
//! of how the ambiguous faces are resolved, from the face segments themselves. Each cube face gets
//! the segments that its four corners imply (an ambiguous face, two diagonal corners inside, gets
//! the pair that separates or joins the inside corners as the face decision says); the segments are
//! oriented so that the inside lies on a fixed side; they chain into closed loops inside the cube,
//! and each loop becomes a triangle fan. Because a face's segments depend only on that face's four
//! values, the two cubes sharing a face agree on them, every crossed grid edge carries exactly one
//! vertex, and the result is a closed, consistently oriented 2-manifold for any mask.
//!
//! A binary mask resolves every ambiguous face as *separated*: foreground voxels are 6-connected, so
//! voxels that touch only along an edge or at a corner give separate sheets, never a pinch. A
//! Gaussian-smoothed mask uses the asymptotic decider (the bilinear saddle value) per face.
//!
//! Work is parallel over z-slabs; vertex numbers come from a prefix sum over per-layer counts, so the
//! output is the same bytes for any number of threads.

use std::sync::OnceLock;

use rayon::prelude::*;
use surgforge_ct::Volume;
use surgforge_ct::volume::{Affine, apply, det3};

use crate::mesh::Mesh;

/// The iso-level of extraction on a 0/1 mask (smoothed or not).
pub const LEVEL: f32 = 0.5;

/// Cube layers per rayon task; any value gives the same output.
const SLAB_LAYERS: usize = 4;

/// Keeps interpolated vertices off grid points so that no two vertices coincide.
const T_CLAMP: f64 = 0.01;

// ---------------------------------------------------------------------------------------------
// The case table
// ---------------------------------------------------------------------------------------------

/// Corner `c` of a cube sits at `(c & 1, c >> 1 & 1, c >> 2 & 1)`.
#[inline]
fn corner_pos(c: u8) -> [i32; 3] {
    [(c & 1) as i32, ((c >> 1) & 1) as i32, ((c >> 2) & 1) as i32]
}

/// The two axes other than `axis`, ascending.
#[inline]
fn other_axes(axis: usize) -> (usize, usize) {
    match axis {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    }
}

/// Edge index of the cube edge between corners `a` and `b` (which differ in one bit):
/// `axis * 4 + r`, where `r` holds the two other coordinates, lower axis in bit 0.
fn edge_between(a: u8, b: u8) -> u8 {
    let axis = (a ^ b).trailing_zeros() as usize;
    let lo = corner_pos(a.min(b));
    let (u, v) = other_axes(axis);
    (axis as u8) * 4 + (lo[u] as u8) + 2 * (lo[v] as u8)
}

/// Grid offset `(dx, dy, dz)` of the grid point where cube edge `e` starts, and its axis.
#[inline]
fn edge_origin(e: u8) -> ([usize; 3], usize) {
    let axis = (e / 4) as usize;
    let r = (e % 4) as usize;
    let (u, v) = other_axes(axis);
    let mut o = [0usize; 3];
    o[u] = r & 1;
    o[v] = r >> 1;
    (o, axis)
}

/// The four corners of face `f` (axis `f / 2`, side `f % 2`) in cyclic order.
fn face_corners(f: usize) -> [u8; 4] {
    let axis = f / 2;
    let side = (f % 2) as u8;
    let (u, v) = other_axes(axis);
    let c = |du: u8, dv: u8| (side << axis) | (du << u) | (dv << v);
    [c(0, 0), c(1, 0), c(1, 1), c(0, 1)]
}

/// Twice the midpoint of edge `e`, in cube coordinates.
fn edge_mid2(e: u8) -> [i32; 3] {
    let (o, axis) = edge_origin(e);
    let mut m = [2 * o[0] as i32, 2 * o[1] as i32, 2 * o[2] as i32];
    m[axis] += 1;
    m
}

fn cross_i(a: [i32; 3], b: [i32; 3]) -> [i32; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn dot_i(a: [i32; 3], b: [i32; 3]) -> i32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Triangles (as cube edge indices, counter-clockwise seen from outside) for corner pattern `mask`
/// (bit c set: corner c inside) and face decisions `faces` (bit f set: the inside corners of face f
/// are joined through the face; only read for ambiguous faces).
///
/// A loop that cannot be triangulated within the chord rule of [`triangulate_loop`] (54 of the
/// 16384 cases, none of them binary) gets a vertex at its centroid instead: index `12 + n` for the
/// n-th such loop, whose cube edges are returned in the second list.
fn build_case(mask: u8, faces: u8) -> (Vec<[u8; 3]>, Vec<Vec<u8>>) {
    let inside = |c: u8| (mask >> c) & 1 == 1;
    let mut succ = [u8::MAX; 12];
    for f in 0..6 {
        let cs = face_corners(f);
        let edges: [u8; 4] = std::array::from_fn(|n| edge_between(cs[n], cs[(n + 1) % 4]));
        let crossing: [bool; 4] = std::array::from_fn(|n| inside(cs[n]) != inside(cs[(n + 1) % 4]));
        let count = crossing.iter().filter(|&&x| x).count();
        // (edge p, edge q, reference corner)
        let mut segments: Vec<(u8, u8, u8)> = Vec::new();
        if count == 2 {
            let mut it = (0..4).filter(|&n| crossing[n]).map(|n| edges[n]);
            let (p, q) = (it.next().unwrap_or(0), it.next().unwrap_or(0));
            segments.push((p, q, cs[0]));
        } else if count == 4 {
            let joined = (faces >> f) & 1 == 1;
            for n in 0..4 {
                // Cut off the corners that are not joined: inside ones when separated,
                // outside ones when the inside corners are joined.
                if inside(cs[n]) != joined {
                    segments.push((edges[(n + 3) % 4], edges[n], cs[n]));
                }
            }
        }
        let axis = f / 2;
        let mut normal = [0i32; 3];
        normal[axis] = if f % 2 == 1 { 1 } else { -1 };
        for (p, q, c) in segments {
            let (mp, mq) = (edge_mid2(p), edge_mid2(q));
            let d = [mq[0] - mp[0], mq[1] - mp[1], mq[2] - mp[2]];
            let w = cross_i(normal, d);
            let cp = corner_pos(c);
            // 4 × (corner − segment midpoint)
            let rel = [4 * cp[0] - mp[0] - mq[0], 4 * cp[1] - mp[1] - mq[1], 4 * cp[2] - mp[2] - mq[2]];
            let s = dot_i(w, rel);
            // normal × direction points from the inside towards the outside.
            let forward = if inside(c) { s < 0 } else { s > 0 };
            let (a, b) = if forward { (p, q) } else { (q, p) };
            succ[a as usize] = b;
        }
    }
    let mut tris = Vec::new();
    let mut centres = Vec::new();
    let mut seen = [false; 12];
    for start in 0..12u8 {
        if succ[start as usize] == u8::MAX || seen[start as usize] {
            continue;
        }
        let mut lp = Vec::with_capacity(12);
        let mut e = start;
        while !seen[e as usize] {
            seen[e as usize] = true;
            lp.push(e);
            e = succ[e as usize];
            if e == u8::MAX {
                break;
            }
        }
        if !triangulate_loop(&lp, &mut tris) {
            let c = 12 + centres.len() as u8;
            for n in 0..lp.len() {
                tris.push([c, lp[n], lp[(n + 1) % lp.len()]]);
            }
            centres.push(lp);
        }
    }
    (tris, centres)
}

/// The two cube faces (as `axis * 2 + side`) that edge `e` lies on.
fn edge_faces(e: u8) -> [usize; 2] {
    let (o, axis) = edge_origin(e);
    let (u, v) = other_axes(axis);
    [u * 2 + o[u], v * 2 + o[v]]
}

/// Triangulates a closed loop of edge vertices, keeping its orientation. A chord between two
/// vertices on a common cube face could also be chosen by the cube on the other side of that face,
/// giving the edge four triangles; so such chords are allowed only on a cube's upper faces (side
/// 1), never on its lower ones, and at most one of two neighbours can use one. No triangle may lie
/// within a face unless nothing else works. Among the allowed triangulations the one with the best summed radius ratio (on
/// edge midpoints) wins; the choice is fixed per case, so deterministic. Returns false, having
/// written nothing, when no such triangulation exists.
fn triangulate_loop(lp: &[u8], out: &mut Vec<[u8; 3]>) -> bool {
    let n = lp.len();
    if n < 3 {
        return true;
    }
    let allowed = |i: usize, j: usize| {
        let d = i.abs_diff(j);
        if d == 1 || d == n - 1 {
            return true;
        }
        let (a, b) = (edge_faces(lp[i]), edge_faces(lp[j]));
        !a.iter().any(|f| f % 2 == 0 && b.contains(f))
    };
    let flat = |i: usize, j: usize, k: usize| {
        let (a, b, c) = (edge_faces(lp[i]), edge_faces(lp[j]), edge_faces(lp[k]));
        a.iter().any(|f| b.contains(f) && c.contains(f))
    };
    let pos = |i: usize| edge_mid2(lp[i]).map(|x| x as f64);
    let quality = |a: usize, b: usize, c: usize| {
        let (p, q, r) = (pos(a), pos(b), pos(c));
        let d =
            |x: [f64; 3], y: [f64; 3]| ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) + (x[2] - y[2]).powi(2)).sqrt();
        let (la, lb, lc) = (d(q, r), d(r, p), d(p, q));
        ((lb + lc - la) * (lc + la - lb) * (la + lb - lc) / (la * lb * lc)).max(0.0)
    };
    // cost[i][j]: best cost of triangulating the sub-polygon i..=j, and the apex chosen.
    let mut cost = vec![vec![f64::INFINITY; n]; n];
    let mut apex = vec![vec![usize::MAX; n]; n];
    for i in 0..n - 1 {
        cost[i][i + 1] = 0.0;
    }
    for len in 2..n {
        for i in 0..n - len {
            let j = i + len;
            if !allowed(i, j) {
                continue;
            }
            for k in i + 1..j {
                if !(allowed(i, k) && allowed(k, j)) {
                    continue;
                }
                let penalty = if flat(i, k, j) { 10.0 } else { 0.0 };
                let c = cost[i][k] + cost[k][j] + (1.0 - quality(i, k, j)) + penalty;
                if c < cost[i][j] {
                    cost[i][j] = c;
                    apex[i][j] = k;
                }
            }
        }
    }
    let mut stack = vec![(0, n - 1)];
    if apex[0][n - 1] == usize::MAX {
        return false;
    }
    while let Some((i, j)) = stack.pop() {
        if j <= i + 1 {
            continue;
        }
        let k = apex[i][j];
        out.push([lp[i], lp[k], lp[j]]);
        stack.push((i, k));
        stack.push((k, j));
    }
    true
}

/// All 256 × 64 cases, flattened: case `mask | faces << 8` has triangles
/// `tris[offsets[case]..offsets[case + 1]]`.
struct CaseTable {
    offsets: Vec<u32>,
    tris: Vec<[u8; 3]>,
    /// Loops that get a centroid vertex, per case (almost always empty).
    centres: Vec<Vec<Vec<u8>>>,
}

fn case_table() -> &'static CaseTable {
    static TABLE: OnceLock<CaseTable> = OnceLock::new();
    TABLE.get_or_init(|| {
        let mut offsets = Vec::with_capacity(1 << 14 | 1);
        let mut tris = Vec::new();
        let mut centres = Vec::with_capacity(1 << 14);
        offsets.push(0);
        for case in 0..(1u32 << 14) {
            let (t, c) = build_case((case & 0xff) as u8, (case >> 8) as u8);
            tris.extend(t);
            centres.push(c);
            offsets.push(tris.len() as u32);
        }
        CaseTable { offsets, tris, centres }
    })
}

// ---------------------------------------------------------------------------------------------
// Fields
// ---------------------------------------------------------------------------------------------

/// A padded grid around the mask's bounding box: `inside` bits, and for a smoothed mask its values.
struct Grid {
    dims: [usize; 3],
    /// Voxel-index coordinates (in the source volume) of grid point (0, 0, 0).
    origin: [f64; 3],
    inside: Vec<u8>,
    /// Smoothed mask values; `None` for a binary mask (crossings at edge midpoints).
    values: Option<Vec<f32>>,
}

impl Grid {
    #[inline]
    fn crossing(&self, a: usize, b: usize) -> f64 {
        match &self.values {
            None => 0.5,
            Some(v) => {
                let (va, vb) = (v[a] as f64, v[b] as f64);
                let t = (LEVEL as f64 - va) / (vb - va);
                t.clamp(T_CLAMP, 1.0 - T_CLAMP)
            }
        }
    }
}

/// The bounding box `[lo, hi)` of the nonzero voxels of `mask`, or `None` if there are none.
pub fn bounding_box(mask: &Volume<u8>) -> Option<([usize; 3], [usize; 3])> {
    let [nx, ny, nz] = mask.dims;
    let per_slice: Vec<Option<([usize; 3], [usize; 3])>> = (0..nz)
        .into_par_iter()
        .map(|k| {
            let mut lo = [usize::MAX; 3];
            let mut hi = [0usize; 3];
            let slice = &mask.data[k * nx * ny..(k + 1) * nx * ny];
            for j in 0..ny {
                let row = &slice[j * nx..(j + 1) * nx];
                let Some(first) = row.iter().position(|&v| v != 0) else { continue };
                let last = row.iter().rposition(|&v| v != 0).unwrap_or(first);
                lo[0] = lo[0].min(first);
                hi[0] = hi[0].max(last + 1);
                lo[1] = lo[1].min(j);
                hi[1] = hi[1].max(j + 1);
            }
            (lo[0] != usize::MAX).then(|| {
                lo[2] = k;
                hi[2] = k + 1;
                (lo, hi)
            })
        })
        .collect();
    per_slice.into_iter().flatten().reduce(|(alo, ahi), (blo, bhi)| {
        (std::array::from_fn(|a| alo[a].min(blo[a])), std::array::from_fn(|a| ahi[a].max(bhi[a])))
    })
}

/// Copies the bounding box of `mask` (nonzero = inside) with `pad` voxels of outside around it.
fn padded_crop(mask: &Volume<u8>, lo: [usize; 3], hi: [usize; 3], pad: [usize; 3]) -> (Vec<u8>, [usize; 3]) {
    let dims: [usize; 3] = std::array::from_fn(|a| hi[a] - lo[a] + 2 * pad[a]);
    let [gx, gy, gz] = dims;
    let mut out = vec![0u8; gx * gy * gz];
    out.par_chunks_mut(gx * gy).enumerate().for_each(|(gk, slice)| {
        let k = gk as isize - pad[2] as isize + lo[2] as isize;
        if k < lo[2] as isize || k >= hi[2] as isize {
            return;
        }
        for gj in pad[1]..pad[1] + hi[1] - lo[1] {
            let j = gj - pad[1] + lo[1];
            let src = &mask.data[mask.index(lo[0], j, k as usize)..mask.index(hi[0], j, k as usize)];
            let dst = &mut slice[gj * gx + pad[0]..gj * gx + pad[0] + (hi[0] - lo[0])];
            for (d, &s) in dst.iter_mut().zip(src) {
                *d = (s != 0) as u8;
            }
        }
    });
    (out, dims)
}

/// Normalised 1D Gaussian weights for σ in voxels, truncated at 3σ.
fn gaussian_kernel(sigma_vox: f64) -> Vec<f32> {
    let r = (3.0 * sigma_vox).ceil() as isize;
    let w: Vec<f64> = (-r..=r).map(|x| (-(x as f64).powi(2) / (2.0 * sigma_vox * sigma_vox)).exp()).collect();
    let s: f64 = w.iter().sum();
    w.iter().map(|v| (v / s) as f32).collect()
}

/// Separable convolution of `src` along `axis` with `kernel` (zero outside the grid).
fn convolve_axis(src: &[f32], dims: [usize; 3], axis: usize, kernel: &[f32]) -> Vec<f32> {
    let [nx, ny, nz] = dims;
    let r = (kernel.len() / 2) as isize;
    let stride = [1, nx, nx * ny][axis] as isize;
    let n_axis = dims[axis] as isize;
    let mut out = vec![0f32; src.len()];
    out.par_chunks_mut(nx * ny).enumerate().for_each(|(k, slice)| {
        for j in 0..ny {
            for i in 0..nx {
                let pos = [i, j, k][axis] as isize;
                let idx = (i + nx * (j + ny * k)) as isize;
                let mut acc = 0f32;
                let t0 = (-r).max(-pos);
                let t1 = r.min(n_axis - 1 - pos);
                for t in t0..=t1 {
                    acc += kernel[(t + r) as usize] * src[(idx + t * stride) as usize];
                }
                slice[i + nx * j] = acc;
            }
        }
    });
    let _ = nz;
    out
}

/// Builds the extraction grid: the bounding box padded by one voxel of outside (binary), or by the
/// Gaussian's reach plus one (smoothed, σ in mm converted per axis with the voxel spacing).
fn build_grid(mask: &Volume<u8>, sigma_mm: f64) -> Option<Grid> {
    let (lo, hi) = bounding_box(mask)?;
    let spacing = mask.spacing();
    if sigma_mm <= 0.0 {
        let (inside, dims) = padded_crop(mask, lo, hi, [1; 3]);
        let origin = std::array::from_fn(|a| lo[a] as f64 - 1.0);
        return Some(Grid { dims, origin, inside, values: None });
    }
    let sigma_vox: [f64; 3] = std::array::from_fn(|a| sigma_mm / spacing[a].max(f64::MIN_POSITIVE));
    let pad: [usize; 3] = std::array::from_fn(|a| (3.0 * sigma_vox[a]).ceil() as usize + 1);
    let (bits, dims) = padded_crop(mask, lo, hi, pad);
    let mut values: Vec<f32> = bits.iter().map(|&b| b as f32).collect();
    for (axis, &s) in sigma_vox.iter().enumerate() {
        if s > 1e-3 {
            values = convolve_axis(&values, dims, axis, &gaussian_kernel(s));
        }
    }
    // The outermost grid layer is forced outside so that the surface always closes.
    let [gx, gy, gz] = dims;
    for k in 0..gz {
        for j in 0..gy {
            for i in 0..gx {
                if i == 0 || j == 0 || k == 0 || i == gx - 1 || j == gy - 1 || k == gz - 1 {
                    values[i + gx * (j + gy * k)] = 0.0;
                }
            }
        }
    }
    let inside = values.iter().map(|&v| (v > LEVEL) as u8).collect();
    let origin = std::array::from_fn(|a| lo[a] as f64 - pad[a] as f64);
    Some(Grid { dims, origin, inside, values: Some(values) })
}

// ---------------------------------------------------------------------------------------------
// Extraction
// ---------------------------------------------------------------------------------------------

/// The surface of the nonzero voxels of `mask`, in world millimetres through `mask.affine`,
/// outward-wound (positive volume) whatever the sign of the affine's determinant.
///
/// With `sigma_mm > 0` the 0/1 mask is first smoothed with a Gaussian of that σ (mm, converted to
/// voxels per axis with the spacing) and extracted at level 0.5. An all-zero mask gives an empty
/// mesh (the caller decides whether that is an error).
pub fn marching_cubes(mask: &Volume<u8>, sigma_mm: f64) -> Mesh {
    let Some(grid) = build_grid(mask, sigma_mm) else { return Mesh::default() };
    let mut mesh = extract(&grid, &mask.affine);
    if det3(&mask.affine) < 0.0 {
        mesh.flip_winding();
    }
    mesh
}

/// Calls `f(point index, axis, lower point, upper point)` for every crossed grid edge owned by point
/// layer `k` (x and y edges in the layer, z edges up to layer `k + 1`), in the one scan order that
/// numbers vertices.
#[inline]
fn for_each_crossing(grid: &Grid, k: usize, mut f: impl FnMut(usize, usize, usize, usize)) {
    let [nx, ny, nz] = grid.dims;
    let inside = &grid.inside;
    let plane = nx * ny;
    for j in 0..ny {
        for i in 0..nx {
            let p = i + nx * (j + ny * k);
            let s = inside[p];
            if i + 1 < nx && inside[p + 1] != s {
                f(i + nx * j, 0, p, p + 1);
            }
            if j + 1 < ny && inside[p + nx] != s {
                f(i + nx * j, 1, p, p + nx);
            }
            if k + 1 < nz && inside[p + plane] != s {
                f(i + nx * j, 2, p, p + plane);
            }
        }
    }
}

fn extract(grid: &Grid, affine: &Affine) -> Mesh {
    let [nx, ny, nz] = grid.dims;
    let plane = nx * ny;
    // Pass 1: vertices per point layer, in scan order.
    let layers: Vec<Vec<[f64; 3]>> = (0..nz)
        .into_par_iter()
        .map(|k| {
            let mut verts = Vec::new();
            for_each_crossing(grid, k, |q, axis, a, b| {
                let t = grid.crossing(a, b);
                let mut ijk = [(q % nx) as f64, (q / nx) as f64, k as f64];
                ijk[axis] += t;
                verts.push(apply(affine, std::array::from_fn(|c| ijk[c] + grid.origin[c])));
            });
            verts
        })
        .collect();
    let mut base = Vec::with_capacity(nz + 1);
    base.push(0u32);
    for l in &layers {
        base.push(base[base.len() - 1] + l.len() as u32);
    }
    let vertices: Vec<[f64; 3]> = layers.into_iter().flatten().collect();

    // Pass 2: triangles per slab of cube layers, with rolling per-layer edge → vertex maps.
    let table = case_table();
    let n_cube_layers = nz.saturating_sub(1);
    let slabs: Vec<SlabOutput> = (0..n_cube_layers.div_ceil(SLAB_LAYERS))
        .into_par_iter()
        .map(|s| {
            let k0 = s * SLAB_LAYERS;
            let k1 = (k0 + SLAB_LAYERS).min(n_cube_layers);
            let mut tris = Vec::new();
            let mut extra = Vec::new();
            let fill = |k: usize, ids: &mut Vec<u32>| {
                ids.clear();
                ids.resize(3 * plane, u32::MAX);
                let mut next = base[k];
                for_each_crossing(grid, k, |q, axis, _, _| {
                    ids[3 * q + axis] = next;
                    next += 1;
                });
            };
            let mut lower = Vec::new();
            let mut upper = Vec::new();
            fill(k0, &mut lower);
            for k in k0..k1 {
                fill(k + 1, &mut upper);
                cube_layer(grid, table, k, [&lower, &upper], &vertices, &mut tris, &mut extra);
                std::mem::swap(&mut lower, &mut upper);
            }
            (tris, extra)
        })
        .collect();
    // Centroid vertices (rare, smoothed masks only) go after the edge vertices, slab by slab.
    let mut vertices = vertices;
    let mut triangles = Vec::with_capacity(slabs.iter().map(|s| s.0.len()).sum());
    for (tris, extra) in slabs {
        let off = vertices.len() as u32;
        triangles
            .extend(tris.into_iter().map(|t| t.map(|v| if v & CENTRE_BIT != 0 { off + (v & !CENTRE_BIT) } else { v })));
        vertices.extend(extra);
    }
    Mesh { vertices, triangles }
}

/// A slab's triangles and its centroid vertices.
type SlabOutput = (Vec<[u32; 3]>, Vec<[f64; 3]>);

/// Marks a slab-local centroid vertex index until the slabs are joined.
const CENTRE_BIT: u32 = 1 << 31;

/// Emits the triangles of cube layer `k` (between point layers `k` and `k + 1`), and any centroid
/// vertices into `extra`.
fn cube_layer(
    grid: &Grid,
    table: &CaseTable,
    k: usize,
    ids: [&Vec<u32>; 2],
    vertices: &[[f64; 3]],
    out: &mut Vec<[u32; 3]>,
    extra: &mut Vec<[f64; 3]>,
) {
    let [nx, ny, _] = grid.dims;
    let plane = nx * ny;
    let inside = &grid.inside;
    let corner_offsets: [usize; 8] = std::array::from_fn(|c| (c & 1) + nx * ((c >> 1) & 1) + plane * (c >> 2));
    for j in 0..ny - 1 {
        for i in 0..nx - 1 {
            let p = i + nx * (j + ny * k);
            let mut mask = 0usize;
            for (c, off) in corner_offsets.iter().enumerate() {
                mask |= (inside[p + off] as usize) << c;
            }
            if mask == 0 || mask == 255 {
                continue;
            }
            let faces = match &grid.values {
                None => 0,
                Some(v) => face_decisions(mask, |c| v[p + corner_offsets[c as usize]]),
            };
            let case = mask | faces << 8;
            let (a, b) = (table.offsets[case] as usize, table.offsets[case + 1] as usize);
            let vertex_of = |e: u8| {
                let (o, axis) = edge_origin(e);
                let q = (i + o[0]) + nx * (j + o[1]);
                ids[o[2]][3 * q + axis]
            };
            let centre_base = extra.len() as u32;
            for lp in &table.centres[case] {
                let mut c = [0.0; 3];
                for &e in lp {
                    let p = vertices[vertex_of(e) as usize];
                    for d in 0..3 {
                        c[d] += p[d] / lp.len() as f64;
                    }
                }
                extra.push(c);
            }
            for tri in &table.tris[a..b] {
                out.push(
                    tri.map(|e| if e >= 12 { CENTRE_BIT | (centre_base + (e - 12) as u32) } else { vertex_of(e) }),
                );
            }
        }
    }
}

/// Asymptotic decider: bit f set when face f is ambiguous and the bilinear interpolant's saddle
/// lies inside, so that the inside corners are joined across the face. The corner order is the
/// same from both cubes sharing the face, so both compute the same bit.
fn face_decisions(mask: usize, value: impl Fn(u8) -> f32) -> usize {
    let mut bits = 0;
    for f in 0..6 {
        let cs = face_corners(f);
        let ins = |n: usize| (mask >> cs[n]) & 1 == 1;
        if ins(0) == ins(2) && ins(1) == ins(3) && ins(0) != ins(1) {
            let [a, b, c, d] = cs.map(|c| value(c) as f64);
            let saddle = (a * c - b * d) / (a + c - b - d);
            if saddle > LEVEL as f64 {
                bits |= 1 << f;
            }
        }
    }
    bits
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cleanup::topology;
    use surgforge_ct::volume::IDENTITY;

    fn mask_from(dims: [usize; 3], f: impl Fn(usize, usize, usize) -> bool) -> Volume<u8> {
        let mut m = Volume::filled(dims, IDENTITY, 0u8);
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let idx = m.index(i, j, k);
                    m.data[idx] = f(i, j, k) as u8;
                }
            }
        }
        m
    }

    #[test]
    fn every_case_chains_into_closed_loops() {
        for case in 0..(1u32 << 14) {
            let mask = (case & 0xff) as u8;
            let (tris, centres) = build_case(mask, (case >> 8) as u8);
            if case >> 8 == 0 {
                assert!(centres.is_empty(), "binary case {case} needs a centroid");
            }
            let crossing = (0..12u8)
                .filter(|&e| {
                    let (o, axis) = edge_origin(e);
                    let a = (o[0] | o[1] << 1 | o[2] << 2) as u8;
                    let b = a | (1 << axis);
                    ((mask >> a) & 1) != ((mask >> b) & 1)
                })
                .count();
            let used: std::collections::BTreeSet<u8> = tris.iter().flatten().copied().collect();
            assert_eq!(used.len(), crossing + centres.len(), "case {case}");
            // Every triangle edge is either used twice inside the cube (a chord) or once (a face
            // segment, shared with the neighbour), and no chord joins two vertices of one face.
            let mut uses = std::collections::BTreeMap::new();
            for t in &tris {
                for c in 0..3 {
                    let (a, b) = (t[c].min(t[(c + 1) % 3]), t[c].max(t[(c + 1) % 3]));
                    *uses.entry((a, b)).or_insert(0) += 1;
                }
            }
            for ((a, b), n) in uses {
                if b >= 12 {
                    assert_eq!(n, 2, "case {case}: centroid spoke {a}-{b}");
                    continue;
                }
                let common = edge_faces(a).iter().any(|f| edge_faces(b).contains(f));
                let lower = edge_faces(a).iter().any(|f| f % 2 == 0 && edge_faces(b).contains(f));
                assert!(n == 1 && common || n == 2 && !lower, "case {case}: edge {a}-{b} used {n}×");
            }
        }
    }

    #[test]
    fn single_voxel_is_an_octahedron() {
        let m = mask_from([3, 3, 3], |i, j, k| (i, j, k) == (1, 1, 1));
        let mesh = marching_cubes(&m, 0.0);
        assert_eq!(mesh.vertices.len(), 6);
        assert_eq!(mesh.triangles.len(), 8);
        // Octahedron with half-diagonal 0.5: volume 4/3 · 0.5³.
        assert!((mesh.signed_volume_mm3() - 4.0 / 3.0 * 0.125).abs() < 1e-12);
        assert!(topology(&mesh).is_closed_manifold());
    }

    #[test]
    fn voxel_on_the_volume_border_still_closes() {
        let m = mask_from([2, 2, 2], |i, j, k| (i, j, k) == (0, 0, 0));
        let mesh = marching_cubes(&m, 0.0);
        assert!(topology(&mesh).is_closed_manifold());
        assert!(mesh.signed_volume_mm3() > 0.0);
    }

    #[test]
    fn diagonal_contacts_stay_manifold() {
        // Edge contact, corner contact, and a 3D checkerboard.
        type Shape = Box<dyn Fn(usize, usize, usize) -> bool>;
        let cases: Vec<Shape> = vec![
            Box::new(|i, j, k| k == 2 && ((i, j) == (2, 2) || (i, j) == (3, 3))),
            Box::new(|i, j, k| (i, j, k) == (2, 2, 2) || (i, j, k) == (3, 3, 3)),
            Box::new(|i, j, k| {
                (1..5).contains(&i) && (1..5).contains(&j) && (1..5).contains(&k) && (i + j + k) % 2 == 0
            }),
        ];
        for f in cases {
            let m = mask_from([6, 6, 6], f);
            let mesh = marching_cubes(&m, 0.0);
            let t = topology(&mesh);
            assert!(t.is_closed_manifold(), "{t:?}");
            assert!(mesh.signed_volume_mm3() > 0.0);
        }
    }

    #[test]
    fn smoothed_mask_is_closed() {
        let m = mask_from([20, 20, 20], |i, j, k| {
            let d = [i as f64 - 9.5, j as f64 - 9.5, k as f64 - 9.5];
            (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() < 6.0 || (i + j + k) % 7 == 0 && i > 3 && i < 16
        });
        let mesh = marching_cubes(&m, 1.0);
        let t = topology(&mesh);
        assert!(t.is_closed_manifold(), "{t:?}");
        assert!(mesh.signed_volume_mm3() > 0.0);
    }

    #[test]
    fn output_does_not_depend_on_thread_count() {
        let m = mask_from([30, 25, 40], |i, j, k| ((i * 7 + j * 3 + k * 5) % 11) < 5 && i > 0 && k > 1);
        let a = marching_cubes(&m, 0.0);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("a one-thread pool");
        let b = pool.install(|| marching_cubes(&m, 0.0));
        assert_eq!(a, b);
        let c = marching_cubes(&m, 0.7);
        let d = pool.install(|| marching_cubes(&m, 0.7));
        assert_eq!(c, d);
    }
}
