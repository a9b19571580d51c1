//! Quaternions (x, y, z, w), slerp and rigid transforms, in f64: the contract's, named as the demos
//! crate has always used them. A recording's transform to the scene frame is a [`surgforge_contract::Pose`].

pub use surgforge_contract::Pose as RigidTransform;
pub use surgforge_contract::pose::{Quat, quat_angle, quat_mul, quat_norm, rotate, slerp};
