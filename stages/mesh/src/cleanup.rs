//! Cleanup and topology: connected components (of masks and of meshes), speck removal, degenerate
//! triangles, duplicate vertices, the closed-2-manifold check and vertex normals.

use rayon::prelude::*;
use surgforge_ct::Volume;

use crate::mesh::{Mesh, norm, triangle_normal};

/// Edge and vertex topology of a triangle mesh.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Topology {
    /// Vertices used by at least one triangle.
    pub vertices: usize,
    /// Distinct undirected edges.
    pub edges: usize,
    pub triangles: usize,
    /// Edges with one triangle.
    pub boundary_edges: usize,
    /// Edges with more than two triangles.
    pub nonmanifold_edges: usize,
    /// Two-triangle edges used twice in the same direction (inconsistent winding).
    pub misoriented_edges: usize,
    /// Vertices whose triangles form more than one fan (pinch points).
    pub nonmanifold_vertices: usize,
    /// Triangles with a repeated vertex index.
    pub degenerate_triangles: usize,
    /// Edge-connected components of triangles.
    pub components: usize,
}

impl Topology {
    /// Closed (no boundary), 2-manifold (edges and vertices) and consistently oriented.
    pub fn is_closed_manifold(&self) -> bool {
        self.triangles > 0 && self.is_watertight() && self.is_manifold()
    }

    /// Every edge has exactly two triangles, wound in opposite directions.
    pub fn is_watertight(&self) -> bool {
        self.boundary_edges == 0 && self.nonmanifold_edges == 0 && self.misoriented_edges == 0
    }

    /// No edge with more than two triangles, no pinched vertex, no degenerate triangle.
    pub fn is_manifold(&self) -> bool {
        self.nonmanifold_edges == 0 && self.nonmanifold_vertices == 0 && self.degenerate_triangles == 0
    }

    /// V − E + F.
    pub fn euler_characteristic(&self) -> i64 {
        self.vertices as i64 - self.edges as i64 + self.triangles as i64
    }

    /// Total genus of a closed orientable surface: Σ over components of (2 − χᵢ)/2.
    pub fn genus(&self) -> i64 {
        (2 * self.components as i64 - self.euler_characteristic()) / 2
    }
}

/// Union-find with path halving; `union` keeps the smaller root so labels are deterministic.
pub(crate) struct DisjointSets(Vec<u32>);

impl DisjointSets {
    pub(crate) fn new(n: usize) -> Self {
        DisjointSets((0..n as u32).collect())
    }

    pub(crate) fn find(&mut self, mut x: u32) -> u32 {
        while self.0[x as usize] != x {
            let p = self.0[x as usize];
            self.0[x as usize] = self.0[p as usize];
            x = p;
        }
        x
    }

    pub(crate) fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            let (lo, hi) = (ra.min(rb), ra.max(rb));
            self.0[hi as usize] = lo;
        }
    }
}

/// The topology of `mesh`: edge counts by sorting directed edges, vertex fans by union-find over
/// triangle corners joined across shared edges.
pub fn topology(mesh: &Mesh) -> Topology {
    let nt = mesh.triangles.len();
    let mut top = Topology { triangles: nt, ..Topology::default() };
    // (undirected key, direction bit, corner index) for each triangle edge.
    let mut half: Vec<(u64, u32)> = Vec::with_capacity(3 * nt);
    for (ti, t) in mesh.triangles.iter().enumerate() {
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            top.degenerate_triangles += 1;
        }
        for c in 0..3 {
            let (a, b) = (t[c], t[(c + 1) % 3]);
            let dir = (a > b) as u64;
            let key = ((a.min(b) as u64) << 33) | ((a.max(b) as u64) << 1) | dir;
            half.push((key, (3 * ti + c) as u32));
        }
    }
    half.par_sort_unstable();
    let mut corners = DisjointSets::new(3 * nt);
    let mut tris = DisjointSets::new(nt);
    let mut i = 0;
    while i < half.len() {
        let edge = half[i].0 >> 1;
        let mut j = i;
        while j < half.len() && half[j].0 >> 1 == edge {
            j += 1;
        }
        top.edges += 1;
        match j - i {
            1 => top.boundary_edges += 1,
            2 => {
                if half[i].0 & 1 == half[i + 1].0 & 1 {
                    top.misoriented_edges += 1;
                }
                // Corner c of a triangle starts its edge c. Join the corners at both edge ends.
                let (c1, c2) = (half[i].1, half[i + 1].1);
                let (t1, t2) = (c1 / 3, c2 / 3);
                let next = |c: u32| 3 * (c / 3) + (c % 3 + 1) % 3;
                let v = |c: u32| mesh.triangles[(c / 3) as usize][(c % 3) as usize];
                for a in [c1, next(c1)] {
                    for b in [c2, next(c2)] {
                        if v(a) == v(b) {
                            corners.union(a, b);
                        }
                    }
                }
                tris.union(t1, t2);
            }
            _ => {
                top.nonmanifold_edges += 1;
                for w in i + 1..j {
                    tris.union(half[i].1 / 3, half[w].1 / 3);
                }
            }
        }
        i = j;
    }
    // Fans per vertex: distinct corner roots per vertex.
    let nv = mesh.vertices.len();
    let mut fan_root = vec![u32::MAX; nv];
    let mut fans = vec![0u32; nv];
    for (ti, t) in mesh.triangles.iter().enumerate() {
        for (c, &v) in t.iter().enumerate() {
            let r = corners.find((3 * ti + c) as u32);
            let v = v as usize;
            if fan_root[v] == u32::MAX {
                fan_root[v] = r;
                fans[v] = 1;
            } else if fan_root[v] != r && fans[v] == 1 {
                // A second root: count the vertex once as non-manifold.
                fans[v] = 2;
            }
        }
    }
    // A vertex with roots r1, r2, r1 … is caught above only if a later corner differs from the
    // first root; that suffices: any second fan has a root ≠ the first.
    top.vertices = fans.iter().filter(|&&f| f > 0).count();
    top.nonmanifold_vertices = fans.iter().filter(|&&f| f > 1).count();
    let mut roots: Vec<u32> = (0..nt as u32).map(|t| tris.find(t)).collect();
    roots.sort_unstable();
    roots.dedup();
    top.components = roots.len();
    top
}

/// Edge-connected components of triangles: a component label per triangle, numbered 0.. in order
/// of each component's first triangle.
pub fn triangle_components(mesh: &Mesh) -> (Vec<u32>, usize) {
    let mut sets = DisjointSets::new(mesh.vertices.len());
    for t in &mesh.triangles {
        sets.union(t[0], t[1]);
        sets.union(t[1], t[2]);
    }
    let mut label_of_root = vec![u32::MAX; mesh.vertices.len()];
    let mut n = 0;
    let labels = mesh
        .triangles
        .iter()
        .map(|t| {
            let r = sets.find(t[0]) as usize;
            if label_of_root[r] == u32::MAX {
                label_of_root[r] = n;
                n += 1;
            }
            label_of_root[r]
        })
        .collect();
    (labels, n as usize)
}

/// The mesh split into its vertex-connected components, each with only its own vertices, in order
/// of first triangle.
pub fn split_components(mesh: &Mesh) -> Vec<Mesh> {
    let (labels, n) = triangle_components(mesh);
    let mut parts = vec![Mesh::default(); n];
    let mut remap = vec![u32::MAX; mesh.vertices.len()];
    for (t, &l) in mesh.triangles.iter().zip(&labels) {
        let part = &mut parts[l as usize];
        let mut nt = [0u32; 3];
        for (slot, &v) in nt.iter_mut().zip(t) {
            if remap[v as usize] == u32::MAX {
                remap[v as usize] = part.vertices.len() as u32;
                part.vertices.push(mesh.vertices[v as usize]);
            }
            *slot = remap[v as usize];
        }
        part.triangles.push(nt);
    }
    parts
}

/// Joins meshes into one (vertex indices offset).
pub fn concatenate(parts: &[Mesh]) -> Mesh {
    let mut out = Mesh::default();
    for p in parts {
        let off = out.vertices.len() as u32;
        out.vertices.extend_from_slice(&p.vertices);
        out.triangles.extend(p.triangles.iter().map(|t| t.map(|v| v + off)));
    }
    out
}

/// Drops vertex-connected components whose enclosed volume is below `min_volume_mm3` (absolute
/// value, so inner cavity shells count by their size) and keeps the `keep_largest` largest by
/// volume (0 keeps all). Returns the mesh and the number of components removed.
pub fn filter_mesh_components(mesh: &Mesh, min_volume_mm3: f64, keep_largest: usize) -> (Mesh, usize) {
    let parts = split_components(mesh);
    let n = parts.len();
    let mut order: Vec<(f64, usize)> =
        parts.iter().enumerate().map(|(i, p)| (p.signed_volume_mm3().abs(), i)).collect();
    order.retain(|&(v, _)| v >= min_volume_mm3);
    order.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    if keep_largest > 0 {
        order.truncate(keep_largest);
    }
    let mut keep: Vec<usize> = order.into_iter().map(|(_, i)| i).collect();
    keep.sort_unstable();
    let kept: Vec<Mesh> = keep.iter().map(|&i| parts[i].clone()).collect();
    (concatenate(&kept), n - kept.len())
}

/// Merges vertices with bit-identical positions (the first index wins), drops triangles that then
/// repeat a vertex, and removes vertices no triangle uses. Returns the number of merged vertices and
/// of dropped triangles. Watertightness is not guaranteed to survive a merge: check [`topology`].
pub fn merge_duplicate_vertices(mesh: &mut Mesh) -> (usize, usize) {
    let mut order: Vec<u32> = (0..mesh.vertices.len() as u32).collect();
    let key = |v: &[f64; 3]| v.map(f64::to_bits);
    order.par_sort_unstable_by_key(|&i| (key(&mesh.vertices[i as usize]), i));
    let mut target: Vec<u32> = (0..mesh.vertices.len() as u32).collect();
    let mut merged = 0;
    for w in order.windows(2) {
        if key(&mesh.vertices[w[0] as usize]) == key(&mesh.vertices[w[1] as usize]) {
            target[w[1] as usize] = target[w[0] as usize];
            merged += 1;
        }
    }
    for t in &mut mesh.triangles {
        *t = t.map(|v| target[v as usize]);
    }
    let dropped = remove_degenerate_triangles(mesh);
    remove_unused_vertices(mesh);
    (merged, dropped)
}

/// Removes triangles with a repeated vertex index; returns how many.
pub fn remove_degenerate_triangles(mesh: &mut Mesh) -> usize {
    let before = mesh.triangles.len();
    mesh.triangles.retain(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2]);
    before - mesh.triangles.len()
}

/// Removes vertices that no triangle uses, keeping the order of the rest; returns how many.
pub fn remove_unused_vertices(mesh: &mut Mesh) -> usize {
    let mut remap = vec![u32::MAX; mesh.vertices.len()];
    for t in &mesh.triangles {
        for &v in t {
            remap[v as usize] = 0;
        }
    }
    let mut n = 0u32;
    let mut vertices = Vec::with_capacity(mesh.vertices.len());
    for (i, r) in remap.iter_mut().enumerate() {
        if *r == 0 {
            *r = n;
            n += 1;
            vertices.push(mesh.vertices[i]);
        }
    }
    let removed = mesh.vertices.len() - vertices.len();
    mesh.vertices = vertices;
    for t in &mut mesh.triangles {
        *t = t.map(|v| remap[v as usize]);
    }
    removed
}

/// Area-weighted vertex normals, unit length (zero for unused vertices).
pub fn vertex_normals(mesh: &Mesh) -> Vec<[f32; 3]> {
    let mut acc = vec![[0f64; 3]; mesh.vertices.len()];
    for t in &mesh.triangles {
        let n = triangle_normal(mesh.corners(t));
        for &v in t {
            let a = &mut acc[v as usize];
            for c in 0..3 {
                a[c] += n[c];
            }
        }
    }
    acc.iter()
        .map(|n| {
            let l = norm(*n);
            if l > 0.0 { n.map(|x| (x / l) as f32) } else { [0.0; 3] }
        })
        .collect()
}

/// 6-connected components of the nonzero voxels of `mask`: a label per voxel (0 = background,
/// components numbered 1.. in scan order) and each component's voxel count (index 0 unused).
pub fn mask_components(mask: &Volume<u8>) -> (Vec<u32>, Vec<usize>) {
    let [nx, ny, nz] = mask.dims;
    let mut labels = vec![0u32; mask.data.len()];
    let mut counts = vec![0usize];
    let mut stack = Vec::new();
    for start in 0..mask.data.len() {
        if mask.data[start] == 0 || labels[start] != 0 {
            continue;
        }
        let id = counts.len() as u32;
        let mut count = 0;
        labels[start] = id;
        stack.push(start);
        while let Some(p) = stack.pop() {
            count += 1;
            let i = p % nx;
            let j = (p / nx) % ny;
            let k = p / (nx * ny);
            let mut visit = |q: usize| {
                if mask.data[q] != 0 && labels[q] == 0 {
                    labels[q] = id;
                    stack.push(q);
                }
            };
            if i > 0 {
                visit(p - 1);
            }
            if i + 1 < nx {
                visit(p + 1);
            }
            if j > 0 {
                visit(p - nx);
            }
            if j + 1 < ny {
                visit(p + nx);
            }
            if k > 0 {
                visit(p - nx * ny);
            }
            if k + 1 < nz {
                visit(p + nx * ny);
            }
        }
        counts.push(count);
    }
    (labels, counts)
}

/// Which components of [`mask_components`] to keep: at least `min_voxels`, then the `keep_largest`
/// largest (0 keeps all; ties go to the earlier component). `keep[id]` for each label id.
pub fn select_components(counts: &[usize], min_voxels: usize, keep_largest: usize) -> Vec<bool> {
    let mut order: Vec<usize> = (1..counts.len()).filter(|&c| counts[c] >= min_voxels).collect();
    order.sort_by(|&a, &b| counts[b].cmp(&counts[a]).then(a.cmp(&b)));
    if keep_largest > 0 {
        order.truncate(keep_largest);
    }
    let mut keep = vec![false; counts.len()];
    for c in order {
        keep[c] = true;
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::tests::unit_cube;
    use surgforge_ct::volume::IDENTITY;

    #[test]
    fn cube_is_a_closed_genus_zero_manifold() {
        let t = topology(&unit_cube());
        assert!(t.is_closed_manifold(), "{t:?}");
        assert_eq!((t.vertices, t.edges, t.triangles), (8, 18, 12));
        assert_eq!(t.euler_characteristic(), 2);
        assert_eq!(t.genus(), 0);
    }

    #[test]
    fn open_and_flipped_meshes_are_caught() {
        let mut m = unit_cube();
        m.triangles.pop();
        let t = topology(&m);
        assert_eq!(t.boundary_edges, 3);
        assert!(!t.is_watertight());
        let mut m = unit_cube();
        m.triangles[0].swap(1, 2);
        assert!(topology(&m).misoriented_edges > 0);
    }

    #[test]
    fn two_cubes_sharing_a_vertex_pinch() {
        let a = unit_cube();
        let mut b = unit_cube();
        for v in &mut b.vertices {
            *v = [v[0] + 1.0, v[1] + 1.0, v[2] + 1.0];
        }
        let mut m = concatenate(&[a, b]);
        let (merged, dropped) = merge_duplicate_vertices(&mut m);
        assert_eq!((merged, dropped), (1, 0));
        let t = topology(&m);
        assert!(t.is_watertight());
        assert_eq!(t.nonmanifold_vertices, 1);
        assert_eq!(t.components, 2);
    }

    #[test]
    fn components_split_and_filter() {
        let a = unit_cube();
        let mut b = unit_cube();
        for v in &mut b.vertices {
            *v = [v[0] * 2.0 + 5.0, v[1] * 2.0, v[2] * 2.0];
        }
        let m = concatenate(&[a, b.clone()]);
        assert_eq!(split_components(&m).len(), 2);
        let (kept, removed) = filter_mesh_components(&m, 2.0, 0);
        assert_eq!(removed, 1);
        assert_eq!(kept.triangles.len(), 12);
        assert!((kept.signed_volume_mm3() - 8.0).abs() < 1e-12);
        let (kept, _) = filter_mesh_components(&m, 0.0, 1);
        assert!((kept.signed_volume_mm3() - 8.0).abs() < 1e-12);
    }

    #[test]
    fn mask_components_are_six_connected() {
        let mut m = Volume::filled([4, 4, 4], IDENTITY, 0u8);
        for (i, j, k) in [(0, 0, 0), (1, 0, 0), (2, 1, 0), (3, 3, 3)] {
            let idx = m.index(i, j, k);
            m.data[idx] = 1;
        }
        let (labels, counts) = mask_components(&m);
        assert_eq!(counts, vec![0, 2, 1, 1]);
        assert_eq!(labels[m.index(1, 0, 0)], 1);
        assert_eq!(select_components(&counts, 2, 0), vec![false, true, false, false]);
        assert_eq!(select_components(&counts, 1, 2), vec![false, true, true, false]);
    }

    #[test]
    fn normals_point_outward() {
        let m = unit_cube();
        let n = vertex_normals(&m);
        let s = 1.0 / 3f32.sqrt();
        assert!((n[7][0] - s).abs() < 1e-6 && (n[7][1] - s).abs() < 1e-6);
        assert!((n[0][2] + s).abs() < 1e-6);
    }
}
