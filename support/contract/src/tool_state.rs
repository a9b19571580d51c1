//! The 16-value tool state of the source study, in its order (DESIGN.md, Conventions): the cauter's
//! position and orientation, the grasper's position and orientation, the cauter's cutting flag and the
//! grasper's opening angle. Positions are millimetres in the scene frame; quaternions x, y, z, w.
//! An episode's action at frame t is its state at frame t + 1.

use crate::Pose;

/// The state vector's column names, in order (the dataset's `observation.state` names).
pub const STATE_NAMES: [&str; 16] = [
    "cauter_x",
    "cauter_y",
    "cauter_z",
    "cauter_qx",
    "cauter_qy",
    "cauter_qz",
    "cauter_qw",
    "grasper_x",
    "grasper_y",
    "grasper_z",
    "grasper_qx",
    "grasper_qy",
    "grasper_qz",
    "grasper_qw",
    "cauter_cutting",
    "grasper_jaw_rad",
];

/// The unit of each column of [`STATE_NAMES`], as the dataset's feature list writes them.
pub const STATE_UNITS: [&str; 16] = [
    "mm",
    "mm",
    "mm",
    "quaternion",
    "quaternion",
    "quaternion",
    "quaternion",
    "mm",
    "mm",
    "mm",
    "quaternion",
    "quaternion",
    "quaternion",
    "quaternion",
    "0/1",
    "rad",
];

/// One frame's tool state (or action): 16 `f32` in the order of [`STATE_NAMES`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(transparent)]
pub struct ToolState(pub [f32; 16]);

impl ToolState {
    /// Builds the vector from the two tool poses (scene frame, mm), the cutting flag and the jaw angle.
    pub fn from_parts(cauter: &Pose, grasper: &Pose, cutting: bool, jaw_rad: f64) -> ToolState {
        let mut s = [0f32; 16];
        for (i, v) in cauter.translation.iter().chain(&cauter.rotation).enumerate() {
            s[i] = *v as f32;
        }
        for (i, v) in grasper.translation.iter().chain(&grasper.rotation).enumerate() {
            s[7 + i] = *v as f32;
        }
        s[14] = if cutting { 1.0 } else { 0.0 };
        s[15] = jaw_rad as f32;
        ToolState(s)
    }

    /// The cauter's pose (position mm, unit quaternion x, y, z, w).
    pub fn cauter(&self) -> Pose {
        self.pose_at(0)
    }

    /// The grasper's pose.
    pub fn grasper(&self) -> Pose {
        self.pose_at(7)
    }

    /// Whether the cauter cuts (the flag is stored as 0 or 1; anything above 0.5 counts).
    pub fn cutting(&self) -> bool {
        self.0[14] > 0.5
    }

    /// The grasper's opening angle, radians.
    pub fn jaw_rad(&self) -> f32 {
        self.0[15]
    }

    fn pose_at(&self, at: usize) -> Pose {
        let v = |i: usize| f64::from(self.0[at + i]);
        Pose { translation: [v(0), v(1), v(2)], rotation: [v(3), v(4), v(5), v(6)] }
    }

    /// The actions of a state sequence: the next state, the last one held (so every frame has one).
    pub fn actions_of(states: &[ToolState]) -> Vec<ToolState> {
        (0..states.len()).map(|i| states[(i + 1).min(states.len() - 1)]).collect()
    }
}

impl std::ops::Deref for ToolState {
    type Target = [f32; 16];
    fn deref(&self) -> &[f32; 16] {
        &self.0
    }
}

impl std::ops::DerefMut for ToolState {
    fn deref_mut(&mut self) -> &mut [f32; 16] {
        &mut self.0
    }
}

impl IntoIterator for ToolState {
    type Item = f32;
    type IntoIter = std::array::IntoIter<f32, 16>;
    fn into_iter(self) -> Self::IntoIter {
        self.0.into_iter()
    }
}

impl<'a> IntoIterator for &'a ToolState {
    type Item = &'a f32;
    type IntoIter = std::slice::Iter<'a, f32>;
    fn into_iter(self) -> Self::IntoIter {
        self.0.iter()
    }
}

impl From<[f32; 16]> for ToolState {
    fn from(v: [f32; 16]) -> Self {
        ToolState(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_round_trip() {
        let c = Pose { translation: [1.0, 2.0, 3.0], rotation: [0.0, 0.0, 0.0, 1.0] };
        let g = Pose { translation: [-4.0, 5.0, 6.5], rotation: [0.0, 1.0, 0.0, 0.0] };
        let s = ToolState::from_parts(&c, &g, true, 0.25);
        assert_eq!(s.cauter(), c);
        assert_eq!(s.grasper(), g);
        assert!(s.cutting());
        assert_eq!(s.jaw_rad(), 0.25);
        assert_eq!(STATE_NAMES.len(), STATE_UNITS.len());
        assert_eq!(STATE_NAMES[14], "cauter_cutting");
    }

    #[test]
    fn actions_are_the_next_state() {
        let s: Vec<ToolState> = (0..3).map(|i| ToolState([i as f32; 16])).collect();
        let a = ToolState::actions_of(&s);
        assert_eq!(a, vec![s[1], s[2], s[2]]);
        assert!(ToolState::actions_of(&[]).is_empty());
    }
}
