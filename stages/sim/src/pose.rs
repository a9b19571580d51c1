//! Rigid poses and unit quaternions (x, y, z, w), scene frame, millimetres.

use surgforge_scene::geometry::{M3, V3, add, mat_mul, mat_vec, quaternion_xyzw, transpose};

/// A rigid transform `p ↦ rotation · p + translation` (millimetres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    /// Columns: the moved frame's axes in the parent frame.
    pub rotation: M3,
    pub translation: V3,
}

impl Rigid {
    pub const IDENTITY: Rigid =
        Rigid { rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], translation: [0.0; 3] };

    pub fn new(rotation: M3, translation: V3) -> Self {
        Self { rotation, translation }
    }

    /// The pose of a frame at `position` with orientation `q` (x, y, z, w).
    pub fn from_quaternion(q: [f64; 4], position: V3) -> Self {
        Self { rotation: quat_to_matrix(q), translation: position }
    }

    pub fn apply(&self, p: V3) -> V3 {
        add(mat_vec(&self.rotation, p), self.translation)
    }

    /// `self ∘ other`: first `other`, then `self`.
    pub fn compose(&self, other: &Rigid) -> Rigid {
        Rigid { rotation: mat_mul(&self.rotation, &other.rotation), translation: self.apply(other.translation) }
    }

    pub fn inverse(&self) -> Rigid {
        let rt = transpose(&self.rotation);
        let t = mat_vec(&rt, self.translation);
        Rigid { rotation: rt, translation: [-t[0], -t[1], -t[2]] }
    }

    /// The orientation as a unit quaternion (x, y, z, w) with w ≥ 0.
    pub fn quaternion(&self) -> [f64; 4] {
        quaternion_xyzw(&self.rotation)
    }
}

/// The rotation matrix of a quaternion (x, y, z, w); `q` is normalised first.
pub fn quat_to_matrix(q: [f64; 4]) -> M3 {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let [x, y, z, w] = if n > 0.0 { q.map(|v| v / n) } else { [0.0, 0.0, 0.0, 1.0] };
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

/// The rotation by the rotation vector `v` (axis × angle, radians), as a matrix.
pub fn rotation_vector(v: V3) -> M3 {
    let angle = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if angle < 1e-15 {
        return Rigid::IDENTITY.rotation;
    }
    surgforge_scene::geometry::axis_angle([v[0] / angle, v[1] / angle, v[2] / angle], angle)
}

#[cfg(test)]
mod tests {
    use super::*;
    use surgforge_scene::geometry::quat_rotate;

    #[test]
    fn quaternion_round_trip_and_inverse() {
        let q = {
            let q = [0.1, -0.4, 0.3, 0.8];
            let n = q.iter().map(|v: &f64| v * v).sum::<f64>().sqrt();
            q.map(|v| v / n)
        };
        let r = Rigid::from_quaternion(q, [1.0, 2.0, 3.0]);
        let back = r.quaternion();
        for k in 0..4 {
            assert!((back[k] - q[k]).abs() < 1e-12);
        }
        let p = [0.3, -2.0, 5.0];
        let a = r.apply(p);
        let b = quat_rotate(q, p);
        for k in 0..3 {
            assert!((a[k] - b[k] - [1.0, 2.0, 3.0][k]).abs() < 1e-12);
        }
        let id = r.compose(&r.inverse());
        for k in 0..3 {
            assert!((id.apply(p)[k] - p[k]).abs() < 1e-12);
        }
    }
}
