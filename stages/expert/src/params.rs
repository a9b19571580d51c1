//! The expert stage's parameters: one serde struct, every field defaulted (the manifest's
//! `[stages.expert]` and what the artifact key hashes).

use serde::{Deserialize, Serialize};
use surgforge_demos::bag::ChunkCompression;

use crate::ExpertError;

/// How the scripted expert moves, what the camera records and how bags are written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExpertParams {
    /// Cauter speed along the cutting path, mm/s (reached after `speed_ramp_s`).
    pub cut_speed_mm_s: f64,
    /// Peak speed of the free moves (approach, retreat, lift), mm/s; each is a minimum-jerk
    /// segment whose peak speed is this.
    pub move_speed_mm_s: f64,
    /// Time to reach (and leave) the cutting speed, s.
    pub speed_ramp_s: f64,
    /// Camera rate, Hz.
    pub camera_hz: f64,
    /// Tool pose, jaw and cutting flag rate, Hz.
    pub tool_hz: f64,
    /// Image size, pixels. K keeps the scene camera's vertical field of view (or `fov_y_deg`)
    /// with square pixels and the principal point at the image centre.
    pub width: u32,
    pub height: u32,
    /// Vertical field of view, degrees; the scene camera's when absent.
    pub fov_y_deg: Option<f64>,
    /// Human-like tremor: RMS of the smooth positional noise per axis, mm (0 = none).
    pub noise_mm: f64,
    /// RMS of the smooth orientation noise, degrees.
    pub noise_deg: f64,
    /// Each episode's speeds are scaled by a seeded factor in [1 − j, 1 + j].
    pub speed_jitter: f64,
    /// The grasper starts its approach when the cauter has covered this fraction of the path
    /// (and has passed the path's rightmost image point); must be in (0.5, 0.95].
    pub grasper_start_fraction: f64,
    /// Jaw opening while approaching, radians.
    pub jaw_open_rad: f64,
    /// Jaw opening when gripping the tumour, radians.
    pub jaw_closed_rad: f64,
    /// Duration of the jaw closing, s.
    pub jaw_close_s: f64,
    /// How far the grasper lifts the tumour along the kidney's outward normal, mm.
    pub lift_height_mm: f64,
    /// Still time at the start and at the end, s.
    pub hold_s: f64,
    /// Tool geometry, mm.
    pub shaft_radius_mm: f64,
    pub shaft_length_mm: f64,
    pub tip_length_mm: f64,
    pub jaw_length_mm: f64,
    /// Render clip depths along the optical axis, mm.
    pub z_near_mm: f64,
    pub z_far_mm: f64,
    /// MCAP chunk compression.
    pub compression: ChunkCompression,
}

impl Default for ExpertParams {
    fn default() -> Self {
        Self {
            cut_speed_mm_s: 10.0,
            move_speed_mm_s: 30.0,
            speed_ramp_s: 0.3,
            camera_hz: 30.0,
            tool_hz: 125.0,
            width: 224,
            height: 224,
            fov_y_deg: None,
            noise_mm: 0.3,
            noise_deg: 0.5,
            speed_jitter: 0.1,
            grasper_start_fraction: 0.6,
            jaw_open_rad: 0.7,
            jaw_closed_rad: 0.12,
            jaw_close_s: 0.5,
            lift_height_mm: 30.0,
            hold_s: 0.3,
            shaft_radius_mm: 2.5,
            shaft_length_mm: 70.0,
            tip_length_mm: 6.0,
            jaw_length_mm: 9.0,
            z_near_mm: 5.0,
            z_far_mm: 2000.0,
            compression: ChunkCompression::Zstd,
        }
    }
}

impl ExpertParams {
    /// Small bags for sample-data: 96 × 96 images, a fast expert (≈ 4–5 s per episode on the
    /// sample scenes), a narrower view so the tumour fills the frame.
    pub fn sample() -> Self {
        Self {
            cut_speed_mm_s: 40.0,
            move_speed_mm_s: 80.0,
            width: 96,
            height: 96,
            fov_y_deg: Some(40.0),
            hold_s: 0.2,
            ..Self::default()
        }
    }

    /// Checks ranges; the error names the field.
    pub fn validate(&self) -> Result<(), ExpertError> {
        let bad = |name: &'static str, value: f64, why: &'static str| {
            Err(ExpertError::InvalidParameter { name, value: value.to_string(), why })
        };
        let positive = [
            ("cut_speed_mm_s", self.cut_speed_mm_s),
            ("move_speed_mm_s", self.move_speed_mm_s),
            ("camera_hz", self.camera_hz),
            ("tool_hz", self.tool_hz),
            ("jaw_close_s", self.jaw_close_s),
            ("shaft_radius_mm", self.shaft_radius_mm),
            ("shaft_length_mm", self.shaft_length_mm),
            ("tip_length_mm", self.tip_length_mm),
            ("jaw_length_mm", self.jaw_length_mm),
            ("z_near_mm", self.z_near_mm),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, v, "must be a positive number");
            }
        }
        let non_negative = [
            ("speed_ramp_s", self.speed_ramp_s),
            ("noise_mm", self.noise_mm),
            ("noise_deg", self.noise_deg),
            ("lift_height_mm", self.lift_height_mm),
            ("hold_s", self.hold_s),
            ("jaw_closed_rad", self.jaw_closed_rad),
        ];
        for (name, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return bad(name, v, "must be a finite number ≥ 0");
            }
        }
        if !(self.speed_jitter >= 0.0 && self.speed_jitter < 0.5) {
            return bad("speed_jitter", self.speed_jitter, "must be in [0, 0.5)");
        }
        if !(self.grasper_start_fraction > 0.5 && self.grasper_start_fraction <= 0.95) {
            return bad("grasper_start_fraction", self.grasper_start_fraction, "must be in (0.5, 0.95]");
        }
        if !(self.jaw_open_rad > self.jaw_closed_rad && self.jaw_open_rad < std::f64::consts::PI) {
            return bad("jaw_open_rad", self.jaw_open_rad, "must exceed jaw_closed_rad and be below π");
        }
        if !(self.z_far_mm > self.z_near_mm && self.z_far_mm <= 65_535.0) {
            return bad("z_far_mm", self.z_far_mm, "must exceed z_near_mm and fit u16 millimetres");
        }
        if self.width == 0 || self.height == 0 || self.width > 8192 || self.height > 8192 {
            return bad("width", f64::from(self.width.min(self.height)), "image sides must be 1..=8192");
        }
        if let Some(f) = self.fov_y_deg
            && !(f > 1.0 && f < 170.0)
        {
            return bad("fov_y_deg", f, "must be in (1, 170) degrees");
        }
        if self.tool_hz < self.camera_hz {
            return bad("tool_hz", self.tool_hz, "must be at least camera_hz");
        }
        Ok(())
    }
}
