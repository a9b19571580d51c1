//! Primitive meshes (millimetres, counter-clockwise seen from outside): the tools' parts and the
//! test targets of the renderer.

use surgforge_mesh::Mesh;

/// An icosphere of `radius` centred at the origin, the icosahedron subdivided `levels` times
/// (20 · 4^levels triangles).
pub fn icosphere(radius: f64, levels: u32) -> Mesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v: Vec<[f64; 3]> = vec![
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ];
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    let unit = |p: [f64; 3]| {
        let l = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        p.map(|x| x / l)
    };
    v = v.into_iter().map(unit).collect();
    for _ in 0..levels {
        let mut mid = std::collections::HashMap::new();
        let mut next = Vec::with_capacity(f.len() * 4);
        let mut midpoint = |a: u32, b: u32, v: &mut Vec<[f64; 3]>| -> u32 {
            let key = (a.min(b), a.max(b));
            *mid.entry(key).or_insert_with(|| {
                let (p, q) = (v[a as usize], v[b as usize]);
                v.push(unit([p[0] + q[0], p[1] + q[1], p[2] + q[2]]));
                (v.len() - 1) as u32
            })
        };
        for [a, b, c] in f {
            let ab = midpoint(a, b, &mut v);
            let bc = midpoint(b, c, &mut v);
            let ca = midpoint(c, a, &mut v);
            next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        f = next;
    }
    Mesh { vertices: v.into_iter().map(|p| p.map(|x| x * radius)).collect(), triangles: f }
}

/// A frustum of a cone along +z from `z0` (radius `r0`) to `z1` (radius `r1`), `segments` round,
/// open at both ends; `r1 = 0` gives a cone with its apex at `z1`.
pub fn frustum(r0: f64, r1: f64, z0: f64, z1: f64, segments: u32) -> Mesh {
    let n = segments.max(3);
    let mut m = Mesh::default();
    for (r, z) in [(r0, z0), (r1, z1)] {
        for k in 0..n {
            let a = std::f64::consts::TAU * f64::from(k) / f64::from(n);
            m.vertices.push([r * a.cos(), r * a.sin(), z]);
        }
    }
    // Outward for z1 > z0: (bottom k, bottom k+1, top k+1) runs counter-clockwise seen from outside.
    let flip = z1 < z0;
    for k in 0..n {
        let (b0, b1, t0, t1) = (k, (k + 1) % n, n + k, n + (k + 1) % n);
        let (p, q) = ([b0, b1, t1], [b0, t1, t0]);
        for tri in [p, q] {
            m.triangles.push(if flip { [tri[0], tri[2], tri[1]] } else { tri });
        }
    }
    m
}

/// An axis-aligned box from `lo` to `hi`.
pub fn cuboid(lo: [f64; 3], hi: [f64; 3]) -> Mesh {
    let v: Vec<[f64; 3]> = (0..8)
        .map(|i| {
            [
                if i & 1 == 0 { lo[0] } else { hi[0] },
                if i & 2 == 0 { lo[1] } else { hi[1] },
                if i & 4 == 0 { lo[2] } else { hi[2] },
            ]
        })
        .collect();
    let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    let mut triangles = Vec::new();
    for [a, b, c, d] in quads {
        triangles.push([a, b, c]);
        triangles.push([a, c, d]);
    }
    Mesh { vertices: v, triangles }
}

/// A square of side `size` in the plane z = 0 facing −z (toward a camera on the −z side), split
/// into `n × n` cells.
pub fn square_facing_minus_z(size: f64, n: u32) -> Mesh {
    let n = n.max(1);
    let mut m = Mesh::default();
    for j in 0..=n {
        for i in 0..=n {
            let s = |k: u32| size * (f64::from(k) / f64::from(n) - 0.5);
            m.vertices.push([s(i), s(j), 0.0]);
        }
    }
    let id = |i: u32, j: u32| j * (n + 1) + i;
    for j in 0..n {
        for i in 0..n {
            // (i,j) → (i,j+1) → (i+1,j+1) is clockwise in x-y seen from +z: normal −z.
            m.triangles.push([id(i, j), id(i, j + 1), id(i + 1, j + 1)]);
            m.triangles.push([id(i, j), id(i + 1, j + 1), id(i + 1, j)]);
        }
    }
    m
}

/// Appends `b` to `a`.
pub fn merge(a: &mut Mesh, b: &Mesh) {
    let base = a.vertices.len() as u32;
    a.vertices.extend_from_slice(&b.vertices);
    a.triangles.extend(b.triangles.iter().map(|t| t.map(|i| i + base)));
}

#[cfg(test)]
mod tests {
    use super::*;
    use surgforge_scene::geometry::solid_centroid;

    #[test]
    fn closed_shapes_are_outward() {
        let s = icosphere(10.0, 3);
        assert_eq!(s.triangles.len(), 20 * 64);
        let (vol, _) = solid_centroid(&s).unwrap();
        let exact = 4.0 / 3.0 * std::f64::consts::PI * 1000.0;
        assert!(vol > 0.98 * exact && vol < exact, "{vol}");
        let (vol, _) = solid_centroid(&cuboid([0.0; 3], [1.0, 2.0, 3.0])).unwrap();
        assert!((vol - 6.0).abs() < 1e-12);
    }

    #[test]
    fn frustum_normals_point_out() {
        let m = frustum(2.0, 2.0, 0.0, 10.0, 8);
        for t in &m.triangles {
            let p = t.map(|i| m.vertices[i as usize]);
            let u = [p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]];
            let v = [p[2][0] - p[0][0], p[2][1] - p[0][1], p[2][2] - p[0][2]];
            let n = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2]];
            let c = [(p[0][0] + p[1][0] + p[2][0]) / 3.0, (p[0][1] + p[1][1] + p[2][1]) / 3.0];
            assert!(n[0] * c[0] + n[1] * c[1] > 0.0);
        }
    }
}
