//! Small fixed-size geometry: vectors, 4×4 transforms, solid centroids, symmetric 3×3 eigenvectors,
//! rotations and quaternions (stored x, y, z, w).

use surgforge_mesh::Mesh;

/// A 3-vector (millimetres or unit directions, as the caller says).
pub type V3 = [f64; 3];
/// A row-major 3×3 matrix.
pub type M3 = [[f64; 3]; 3];
/// A row-major 4×4 homogeneous transform: `y = T · [x, 1]`.
pub type M4 = [[f64; 4]; 4];

#[inline]
pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
pub fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline]
pub fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
pub fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
#[inline]
pub fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}
/// `a / |a|`, or `None` for a (near-)zero vector.
pub fn normalize(a: V3) -> Option<V3> {
    let n = norm(a);
    (n > 1e-12 && n.is_finite()).then(|| scale(a, 1.0 / n))
}
pub fn dist(a: V3, b: V3) -> f64 {
    norm(sub(a, b))
}

/// `T · [p, 1]`, first three components.
pub fn apply(t: &M4, p: V3) -> V3 {
    std::array::from_fn(|r| t[r][0] * p[0] + t[r][1] * p[1] + t[r][2] * p[2] + t[r][3])
}

/// `R · v` for a 3×3 matrix.
pub fn mat_vec(m: &M3, v: V3) -> V3 {
    std::array::from_fn(|r| dot(m[r], v))
}

pub fn mat_mul(a: &M3, b: &M3) -> M3 {
    std::array::from_fn(|r| std::array::from_fn(|c| (0..3).map(|k| a[r][k] * b[k][c]).sum()))
}

pub fn transpose(m: &M3) -> M3 {
    std::array::from_fn(|r| std::array::from_fn(|c| m[c][r]))
}

/// The inverse of a 3×3 matrix, `None` when singular.
pub fn inverse3(m: &M3) -> Option<M3> {
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if det.abs() < 1e-300 || !det.is_finite() {
        return None;
    }
    let c = |r0: usize, c0: usize, r1: usize, c1: usize| m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0];
    Some([
        [c(1, 1, 2, 2) / det, -c(0, 1, 2, 2) / det, c(0, 1, 1, 2) / det],
        [-c(1, 0, 2, 2) / det, c(0, 0, 2, 2) / det, -c(0, 0, 1, 2) / det],
        [c(1, 0, 2, 1) / det, -c(0, 0, 2, 1) / det, c(0, 0, 1, 1) / det],
    ])
}

/// The mesh with every vertex mapped through `t`.
pub fn transform_mesh(mesh: &Mesh, t: &M4) -> Mesh {
    Mesh { vertices: mesh.vertices.iter().map(|&p| apply(t, p)).collect(), triangles: mesh.triangles.clone() }
}

/// The enclosed volume (mm³ of the mesh's units cubed) and the solid centroid of a closed,
/// outward-wound mesh (divergence theorem over tetrahedra to a reference vertex, which keeps the
/// sums small far from the origin). `None` for a mesh enclosing no volume.
pub fn solid_centroid(mesh: &Mesh) -> Option<(f64, V3)> {
    let r = *mesh.vertices.first()?;
    let mut vol = 0.0;
    let mut acc = [0.0; 3];
    for t in &mesh.triangles {
        let [a, b, c] = mesh.corners(t).map(|p| sub(p, r));
        let v = dot(a, cross(b, c)) / 6.0;
        vol += v;
        for k in 0..3 {
            acc[k] += v * (a[k] + b[k] + c[k]) / 4.0;
        }
    }
    (vol.abs() > 1e-12).then(|| (vol, add(r, scale(acc, 1.0 / vol))))
}

/// Outward unit normal and area of a triangle.
pub fn triangle_normal_area(p: [V3; 3]) -> (V3, f64) {
    let c = cross(sub(p[1], p[0]), sub(p[2], p[0]));
    let n = norm(c);
    if n > 0.0 { (scale(c, 1.0 / n), n / 2.0) } else { ([0.0; 3], 0.0) }
}

/// Eigen-decomposition of a symmetric 3×3 matrix by cyclic Jacobi: eigenvalues in descending order
/// and the matching unit eigenvectors, each signed so that its largest-magnitude component is
/// positive (a deterministic choice).
#[allow(clippy::needless_range_loop)] // the rotation pairs rows p and q of one matrix
pub fn symmetric_eigen(m: &M3) -> ([f64; 3], [V3; 3]) {
    let mut a = *m;
    let mut v: M3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..64 {
        let off = a[0][1].powi(2) + a[0][2].powi(2) + a[1][2].powi(2);
        if off < 1e-30 * (a[0][0].powi(2) + a[1][1].powi(2) + a[2][2].powi(2)).max(1e-300) {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-300 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // A ← Jᵀ A J with J the rotation in the (p, q) plane.
            for k in 0..3 {
                let (akp, akq) = (a[k][p], a[k][q]);
                a[k][p] = c * akp - s * akq;
                a[k][q] = s * akp + c * akq;
            }
            for k in 0..3 {
                let (apk, aqk) = (a[p][k], a[q][k]);
                a[p][k] = c * apk - s * aqk;
                a[q][k] = s * apk + c * aqk;
            }
            for row in v.iter_mut() {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| a[j][j].total_cmp(&a[i][i]));
    let vals = order.map(|i| a[i][i]);
    let vecs = order.map(|i| {
        let e = [v[0][i], v[1][i], v[2][i]];
        let big = (0..3).max_by(|&x, &y| e[x].abs().total_cmp(&e[y].abs())).unwrap_or(0);
        if e[big] < 0.0 { scale(e, -1.0) } else { e }
    });
    (vals, vecs)
}

/// The rotation about unit `axis` by `angle` radians (Rodrigues).
pub fn axis_angle(axis: V3, angle: f64) -> M3 {
    let (s, c) = angle.sin_cos();
    let [x, y, z] = axis;
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

/// The smallest rotation taking unit `from` to unit `to`.
pub fn rotation_between(from: V3, to: V3) -> M3 {
    let c = dot(from, to).clamp(-1.0, 1.0);
    match normalize(cross(from, to)) {
        Some(axis) => axis_angle(axis, c.acos()),
        None if c > 0.0 => axis_angle([1.0, 0.0, 0.0], 0.0),
        None => {
            // Opposite: turn half way round any axis perpendicular to `from`.
            let helper = if from[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
            let axis = normalize(cross(from, helper)).unwrap_or([0.0, 0.0, 1.0]);
            axis_angle(axis, std::f64::consts::PI)
        }
    }
}

/// The unit quaternion (x, y, z, w), w ≥ 0, of a rotation matrix whose columns are the rotated
/// frame's axes expressed in the parent frame (Shepperd's method).
pub fn quaternion_xyzw(r: &M3) -> [f64; 4] {
    let tr = r[0][0] + r[1][1] + r[2][2];
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [(r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s, 0.25 * s]
    } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
        let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt() * 2.0;
        [0.25 * s, (r[0][1] + r[1][0]) / s, (r[0][2] + r[2][0]) / s, (r[2][1] - r[1][2]) / s]
    } else if r[1][1] > r[2][2] {
        let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt() * 2.0;
        [(r[0][1] + r[1][0]) / s, 0.25 * s, (r[1][2] + r[2][1]) / s, (r[0][2] - r[2][0]) / s]
    } else {
        let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt() * 2.0;
        [(r[0][2] + r[2][0]) / s, (r[1][2] + r[2][1]) / s, 0.25 * s, (r[1][0] - r[0][1]) / s]
    };
    let n = (q.iter().map(|x| x * x).sum::<f64>()).sqrt();
    let sign = if q[3] < 0.0 { -1.0 } else { 1.0 };
    q.map(|x| sign * x / n)
}

/// The matrix whose columns are `x`, `y`, `z`.
pub fn from_columns(x: V3, y: V3, z: V3) -> M3 {
    [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]]
}

/// Rotates `v` by the unit quaternion `q` (x, y, z, w): the contract's rotation.
pub fn quat_rotate(q: [f64; 4], v: V3) -> V3 {
    surgforge_contract::pose::rotate(&q, &v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eigen_of_a_rotated_diagonal() {
        let r = axis_angle(normalize([1.0, 2.0, 3.0]).unwrap(), 0.7);
        let d = [[9.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 1.0]];
        let m = mat_mul(&mat_mul(&r, &d), &transpose(&r));
        let (vals, vecs) = symmetric_eigen(&m);
        for (v, want) in vals.iter().zip([9.0, 4.0, 1.0]) {
            assert!((v - want).abs() < 1e-9, "{vals:?}");
        }
        for (k, e) in vecs.iter().enumerate() {
            let col = [r[0][k], r[1][k], r[2][k]];
            assert!((dot(*e, col).abs() - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn quaternion_round_trip() {
        for (axis, angle) in [([0.0, 0.0, 1.0], 0.3), ([1.0, 1.0, 0.0], 3.0), ([0.2, -1.0, 0.5], -2.5)] {
            let r = axis_angle(normalize(axis).unwrap(), angle);
            let q = quaternion_xyzw(&r);
            assert!((q.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-12 && q[3] >= 0.0);
            for v in [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.3, 0.4, 0.5]] {
                let a = mat_vec(&r, v);
                let b = quat_rotate(q, v);
                assert!(dist(a, b) < 1e-12, "{a:?} {b:?}");
            }
        }
    }

    #[test]
    fn rotation_between_maps_from_to_to() {
        for (a, b) in [
            ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
            ([0.0, 0.0, 1.0], [0.0, 0.0, -1.0]),
            ([1.0, 0.0, 0.0], [1.0, 0.0, 0.0]),
        ] {
            let r = rotation_between(a, b);
            assert!(dist(mat_vec(&r, a), b) < 1e-12);
        }
    }

    #[test]
    fn inverse_and_centroid() {
        let m = [[2.0, 0.0, 1.0], [0.0, -3.0, 0.0], [0.5, 0.0, 4.0]];
        let i = inverse3(&m).unwrap();
        let p = mat_mul(&m, &i);
        for (r, row) in p.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                assert!((v - if r == c { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        // A unit cube at (10, 20, 30).
        let mut cube = Mesh::default();
        for k in 0..8 {
            cube.vertices.push([10.0 + (k & 1) as f64, 20.0 + ((k >> 1) & 1) as f64, 30.0 + ((k >> 2) & 1) as f64]);
        }
        cube.triangles = vec![
            [0, 2, 3],
            [0, 3, 1],
            [4, 5, 7],
            [4, 7, 6],
            [0, 1, 5],
            [0, 5, 4],
            [2, 6, 7],
            [2, 7, 3],
            [0, 4, 6],
            [0, 6, 2],
            [1, 3, 7],
            [1, 7, 5],
        ];
        let (v, c) = solid_centroid(&cube).unwrap();
        assert!((v - 1.0).abs() < 1e-12, "{v}");
        assert!(dist(c, [10.5, 20.5, 30.5]) < 1e-12);
    }
}
