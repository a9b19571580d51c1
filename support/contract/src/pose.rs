//! A rigid pose: translation in millimetres and a unit quaternion stored (x, y, z, w), as ROS and
//! Foxglove store them. `p' = R p + t`, `q' = r q`. The quaternion arithmetic every crate uses
//! (product, rotation, slerp, angle) lives here, once.

/// A quaternion stored (x, y, z, w).
pub type Quat = [f64; 4];

/// A rigid transform (or the pose of a frame): `p ↦ rotation · p + translation`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// Millimetres.
    pub translation: [f64; 3],
    /// Unit quaternion x, y, z, w.
    pub rotation: Quat,
}

impl Default for Pose {
    fn default() -> Self {
        Pose::IDENTITY
    }
}

impl Pose {
    pub const IDENTITY: Pose = Pose { translation: [0.0; 3], rotation: [0.0, 0.0, 0.0, 1.0] };

    /// Maps a point and an orientation through this transform.
    pub fn apply(&self, p: &[f64; 3], q: &Quat) -> ([f64; 3], Quat) {
        let r = rotate(&self.rotation, p);
        (
            [r[0] + self.translation[0], r[1] + self.translation[1], r[2] + self.translation[2]],
            quat_mul(&self.rotation, q),
        )
    }

    /// Maps a point.
    pub fn apply_point(&self, p: &[f64; 3]) -> [f64; 3] {
        let r = rotate(&self.rotation, p);
        [r[0] + self.translation[0], r[1] + self.translation[1], r[2] + self.translation[2]]
    }

    /// The rotation as a row-major 3×3 matrix (the quaternion normalised first; identity if zero).
    pub fn rotation_matrix(&self) -> [[f64; 3]; 3] {
        let q = self.rotation;
        let n = quat_norm(&q);
        let [x, y, z, w] = if n > 0.0 { q.map(|v| v / n) } else { [0.0, 0.0, 0.0, 1.0] };
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
            [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
            [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
        ]
    }
}

/// The quaternion's length.
pub fn quat_norm(q: &Quat) -> f64 {
    q.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// The Hamilton product `a b` (first `b`, then `a`).
pub fn quat_mul(a: &Quat, b: &Quat) -> Quat {
    let [ax, ay, az, aw] = *a;
    let [bx, by, bz, bw] = *b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

/// Rotates `v` by the unit quaternion `q`.
pub fn rotate(q: &Quat, v: &[f64; 3]) -> [f64; 3] {
    let [x, y, z, w] = *q;
    // v + 2w (u × v) + 2 u × (u × v), u = (x, y, z)
    let u = [x, y, z];
    let cross =
        |a: &[f64; 3], b: &[f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let t = cross(&u, v).map(|c| 2.0 * c);
    let ut = cross(&u, &t);
    [v[0] + w * t[0] + ut[0], v[1] + w * t[1] + ut[1], v[2] + w * t[2] + ut[2]]
}

/// Spherical linear interpolation along the shorter arc; returns `a` at `t = 0` and `b` (or
/// `-b`, the same rotation, when that is nearer to `a`) at `t = 1` exactly; unit inputs assumed.
pub fn slerp(a: &Quat, b: &Quat, t: f64) -> Quat {
    if t == 0.0 {
        return *a;
    }
    let mut dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let mut b = *b;
    if dot < 0.0 {
        dot = -dot;
        b = b.map(|v| -v);
    }
    if t == 1.0 {
        return b;
    }
    let (wa, wb) = if dot > 1.0 - 1e-12 {
        // Angle under ~1.4e-6 rad: linear then normalise deviates from slerp by ~angle³.
        (1.0 - t, t)
    } else {
        let theta = dot.min(1.0).acos();
        let s = theta.sin();
        (((1.0 - t) * theta).sin() / s, (t * theta).sin() / s)
    };
    let q = [0, 1, 2, 3].map(|i| wa * a[i] + wb * b[i]);
    let n = quat_norm(&q);
    q.map(|v| v / n)
}

/// Angle (radians) of the rotation between two unit quaternions (precise near 0, unlike acos).
pub fn quat_angle(a: &Quat, b: &Quat) -> f64 {
    let r = quat_mul(&[-a[0], -a[1], -a[2], a[3]], b);
    let v = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    2.0 * v.atan2(r[3].abs())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn about_z(angle: f64) -> Quat {
        [0.0, 0.0, (angle / 2.0).sin(), (angle / 2.0).cos()]
    }

    #[test]
    fn slerp_is_exact_at_the_ends_and_constant_rate() {
        let a = about_z(0.2);
        let b = about_z(1.4);
        assert_eq!(slerp(&a, &b, 0.0), a);
        assert_eq!(slerp(&a, &b, 1.0), b);
        for i in 0..=20 {
            let t = f64::from(i) / 20.0;
            let q = slerp(&a, &b, t);
            assert!((quat_norm(&q) - 1.0).abs() < 1e-12);
            assert!((quat_angle(&a, &q) - 1.2 * t).abs() < 1e-9, "t={t}");
            assert!((quat_angle(&q, &about_z(0.2 + 1.2 * t))).abs() < 1e-7);
        }
    }

    #[test]
    fn slerp_takes_the_short_arc() {
        let a = about_z(0.1);
        let b = about_z(0.3).map(|v| -v);
        let mid = slerp(&a, &b, 0.5);
        assert!(quat_angle(&mid, &about_z(0.2)) < 1e-9);
    }

    #[test]
    fn pose_applies_and_matches_its_matrix() {
        let t = Pose { translation: [10.0, 0.0, 0.0], rotation: about_z(std::f64::consts::FRAC_PI_2) };
        let (p, q) = t.apply(&[1.0, 0.0, 0.0], &[0.0, 0.0, 0.0, 1.0]);
        assert!((p[0] - 10.0).abs() < 1e-12 && (p[1] - 1.0).abs() < 1e-12 && p[2].abs() < 1e-12);
        assert!(quat_angle(&q, &t.rotation) < 1e-12);
        let m = t.rotation_matrix();
        let v = [0.3, -2.0, 5.0];
        let r = rotate(&t.rotation, &v);
        for i in 0..3 {
            let mv: f64 = (0..3).map(|j| m[i][j] * v[j]).sum();
            assert!((mv - r[i]).abs() < 1e-12);
        }
        assert_eq!(Pose::default(), Pose::IDENTITY);
    }
}
