//! A spatially coherent numbering of a mesh for decimation: vertices in Morton (Z-curve) order of
//! their positions, triangles grouped by their lowest-numbered corner in that order. Marching cubes
//! numbers vertices in scan order, so a vertex's neighbours sit one row and one slab away (three
//! distant places in every per-vertex array); along a Z-curve they are mostly a few cache lines
//! apart, which is what the collapse loop's cold accesses pay for. The numbering is a pure
//! function of the input (keys are unique: ties broken by the old index), so decimation stays
//! deterministic.

/// A mesh renumbered, with the way back (vertex `i`'s position is the old `old_vertex[i]`'s).
pub(crate) struct SpatialOrder {
    /// Triangles in the new order, corners in new vertex numbers (winding kept).
    pub triangles: Vec<[u32; 3]>,
    /// New vertex number → old.
    pub old_vertex: Vec<u32>,
    /// New triangle number → old.
    pub old_triangle: Vec<u32>,
}

/// Bits per axis of the Morton code: 3 × 10 bits fit beside a 32-bit index in one `u64` key.
const BITS: u32 = 10;

/// Spreads the low 10 bits of `x` to every third bit.
fn spread3(x: u32) -> u32 {
    let mut x = x & 0x3ff;
    x = (x | x << 16) & 0x0300_00ff;
    x = (x | x << 8) & 0x0300_f00f;
    x = (x | x << 4) & 0x030c_30c3;
    (x | x << 2) & 0x0924_9249
}

/// The Morton code of each position on a cubic grid of 2^10 cells over the bounding box.
fn morton_codes(vertices: &[[f64; 3]]) -> impl Iterator<Item = u32> + '_ {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in vertices {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let extent = (0..3).map(|a| hi[a] - lo[a]).fold(0.0f64, f64::max);
    let cells = ((1u32 << BITS) - 1) as f64;
    let scale = if extent > 0.0 && extent.is_finite() { cells / extent } else { 0.0 };
    vertices.iter().map(move |p| {
        // `as` saturates (NaN → 0), so any input gives some cell.
        let q = |a: usize| spread3(((p[a] - lo[a]) * scale).clamp(0.0, cells) as u32);
        q(0) | q(1) << 1 | q(2) << 2
    })
}

/// Renumbers `vertices` and `triangles` (indices into `vertices`) spatially.
pub(crate) fn spatial_order(vertices: &[[f64; 3]], triangles: &[[u32; 3]]) -> SpatialOrder {
    let nv = vertices.len();
    let mut keys: Vec<u64> = morton_codes(vertices).enumerate().map(|(i, c)| (c as u64) << 32 | i as u64).collect();
    keys.sort_unstable();
    let old_vertex: Vec<u32> = keys.iter().map(|&k| k as u32).collect();
    let mut new_vertex = keys; // reused: same length, no fresh pages
    for (new, &old) in old_vertex.iter().enumerate() {
        new_vertex[old as usize] = new as u64;
    }
    let lowest = |t: &[u32; 3]| t.iter().map(|&v| new_vertex[v as usize]).min().unwrap_or(0) as usize;
    // Triangles by lowest new corner: a stable counting sort, so equal keys keep the old order.
    let mut start = vec![0u32; nv + 1];
    for t in triangles {
        start[lowest(t) + 1] += 1;
    }
    for i in 0..nv {
        start[i + 1] += start[i];
    }
    let mut old_triangle = vec![0u32; triangles.len()];
    for (old, t) in triangles.iter().enumerate() {
        let slot = &mut start[lowest(t)];
        old_triangle[*slot as usize] = old as u32;
        *slot += 1;
    }
    let triangles_new =
        old_triangle.iter().map(|&o| triangles[o as usize].map(|v| new_vertex[v as usize] as u32)).collect();
    SpatialOrder { triangles: triangles_new, old_vertex, old_triangle }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cleanup::topology;
    use crate::mesh::Mesh;
    use crate::mesh::tests::unit_cube;
    use proptest::prelude::*;

    fn is_permutation(p: &[u32]) -> bool {
        let mut seen = vec![false; p.len()];
        p.iter().all(|&i| (i as usize) < p.len() && !std::mem::replace(&mut seen[i as usize], true))
    }

    #[test]
    fn spread_interleaves() {
        assert_eq!(spread3(0b1011), 0b001_000_001_001);
        assert_eq!(spread3(0x3ff), 0x0924_9249);
        // The curve visits the eight octants of a cube in Z order.
        let corners: Vec<[f64; 3]> = (0..8).map(|i| [(i & 1) as f64, (i >> 1 & 1) as f64, (i >> 2) as f64]).collect();
        let codes: Vec<u32> = morton_codes(&corners).collect();
        assert!(codes.windows(2).all(|w| w[0] < w[1]), "{codes:?}");
    }

    #[test]
    fn renumbering_is_a_bijection_that_keeps_the_surface() {
        let cube = unit_cube();
        let o = spatial_order(&cube.vertices, &cube.triangles);
        assert!(is_permutation(&o.old_vertex) && is_permutation(&o.old_triangle));
        let mut back = vec![[0; 3]; cube.triangles.len()];
        for (new, &old) in o.old_triangle.iter().enumerate() {
            back[old as usize] = o.triangles[new].map(|v| o.old_vertex[v as usize]);
        }
        assert_eq!(back, cube.triangles);
        let vertices = o.old_vertex.iter().map(|&old| cube.vertices[old as usize]).collect();
        let renamed = Mesh { vertices, triangles: o.triangles };
        assert!(topology(&renamed).is_closed_manifold());
        assert_eq!(renamed.signed_volume_mm3(), cube.signed_volume_mm3());
    }

    #[test]
    fn degenerate_inputs() {
        let o = spatial_order(&[], &[]);
        assert!(o.old_vertex.is_empty() && o.old_triangle.is_empty());
        let same = [[1.0, 2.0, 3.0]; 5];
        let o = spatial_order(&same, &[[0, 1, 2], [4, 3, 2]]);
        assert_eq!(o.old_vertex, vec![0, 1, 2, 3, 4]);
        assert_eq!(o.triangles, vec![[0, 1, 2], [4, 3, 2]]);
        let nan = [[f64::NAN, 0.0, 0.0], [0.0, f64::INFINITY, 1.0], [0.0, 0.0, 0.0]];
        assert!(is_permutation(&spatial_order(&nan, &[[0, 1, 2]]).old_vertex));
    }

    proptest! {
        #[test]
        fn random_renumberings_are_bijections(
            pts in proptest::collection::vec((-50.0f64..50.0, -50.0f64..50.0, -50.0f64..50.0), 1..200),
            tris in proptest::collection::vec((0u32..1000, 0u32..1000, 0u32..1000), 0..300),
        ) {
            let vertices: Vec<[f64; 3]> = pts.iter().map(|&(x, y, z)| [x, y, z]).collect();
            let n = vertices.len() as u32;
            let triangles: Vec<[u32; 3]> = tris.iter().map(|&(a, b, c)| [a % n, b % n, c % n]).collect();
            let o = spatial_order(&vertices, &triangles);
            prop_assert!(is_permutation(&o.old_vertex));
            prop_assert!(is_permutation(&o.old_triangle));
            for (new, &old) in o.old_triangle.iter().enumerate() {
                let back = o.triangles[new].map(|v| o.old_vertex[v as usize]);
                prop_assert_eq!(back, triangles[old as usize]);
            }
            // Triangles come grouped by lowest corner.
            let mins: Vec<u32> = o.triangles.iter().map(|t| *t.iter().min().unwrap_or(&0)).collect();
            prop_assert!(mins.windows(2).all(|w| w[0] <= w[1]));
        }
    }
}
