//! Every limit of the environment, with its default (the README's table says the same).

use serde::{Deserialize, Serialize};

use crate::SimError;
use crate::tools::ToolGeometry;

/// The environment's parameters: camera, control rate, tool limits, task physics, success.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SimParams {
    /// Rate of [`crate::Env::step`], Hz: one step per camera frame of the dataset.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub control_hz: f64,
    /// Image size, pixels (square pixels, the scene camera's vertical field of view unless
    /// `fov_y_deg`, principal point at the centre), as the expert records.
    #[schemars(range(min = 1, max = 8192))]
    pub width: u32,
    #[schemars(range(min = 1, max = 8192))]
    pub height: u32,
    /// Vertical field of view, degrees; the scene camera's when absent.
    pub fov_y_deg: Option<f64>,
    /// Render clip depths along the optical axis, mm.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub z_near_mm: f64,
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub z_far_mm: f64,
    /// The tools' dimensions, mm.
    pub tools: ToolGeometry,
    /// Fastest tool-tip motion an action may ask for, mm/s (each step is clamped to this × dt).
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub max_speed_mm_s: f64,
    /// Fastest tool rotation, degrees/s.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub max_rotation_deg_s: f64,
    /// Fastest jaw motion, rad/s.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub max_jaw_rad_s: f64,
    /// Jaw opening range, rad.
    #[schemars(range(min = 0))]
    pub jaw_max_rad: f64,
    /// The workspace: the box around the kidney, the tools' start poses and the camera's target,
    /// grown by this, mm. Actions outside it are clamped to it.
    #[schemars(range(min = 0))]
    pub workspace_margin_mm: f64,
    /// How long actions may keep asking to leave the workspace before the episode fails, s.
    #[schemars(range(min = 0))]
    pub workspace_patience_s: f64,
    /// The cutting path is cut where the cauter tip passes within this of it with the cutting
    /// flag on, mm (about a cautery tip's width).
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub cut_tolerance_mm: f64,
    /// A cutting tip this close to the kidney's surface (or inside it) burns tissue, mm; farther
    /// than `cut_tolerance_mm` from the path that is healthy tissue cut.
    #[schemars(range(min = 0))]
    pub contact_mm: f64,
    /// The tumour comes free once this fraction of the path is cut (also the success threshold).
    #[schemars(range(min = 0, max = 1))]
    pub required_coverage: f64,
    /// Jaws at or below this opening hold what is between them, rad.
    #[schemars(range(min = 0))]
    pub grasp_jaw_rad: f64,
    /// Closing the jaws with the grasper tip this close to the tumour's surface grasps it, mm.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub grasp_distance_mm: f64,
    /// Success needs the tumour this far clear of the kidney (its nearest point), mm.
    #[schemars(range(min = 0))]
    pub lift_clear_mm: f64,
    /// Failure when a tool tip goes deeper than this into the kidney, mm.
    #[schemars(range(min = 0))]
    pub penetration_limit_mm: f64,
    /// Failure when more than this length of healthy kidney has been cut, mm.
    #[schemars(range(min = 0))]
    pub healthy_cut_limit_mm: f64,
    /// Failure when the task is not done by then, s.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub time_limit_s: f64,
    /// Width of the burnt line drawn along the cut part of the path, mm.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub burn_width_mm: f64,
    /// Seeded domain randomisation at `reset` (all zero: none).
    pub randomise: Randomisation,
}

/// How much `reset(seed)` varies what the camera sees; zero turns each off.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Randomisation {
    /// A distant light up to this far off the optical axis, degrees (0: the endoscope's headlight).
    #[schemars(range(min = 0, max = 80))]
    pub light_angle_deg: f64,
    /// Light colour: each channel × a factor in [1 − x, 1 + x].
    #[schemars(range(min = 0, max = 0.5))]
    pub light_colour: f64,
    /// Tissue tint: each tissue channel × a factor in [1 − x, 1 + x].
    #[schemars(range(min = 0, max = 0.5))]
    pub tissue_tint: f64,
    /// Camera jitter: translation up to this per axis, mm.
    #[schemars(range(min = 0))]
    pub camera_mm: f64,
    /// Camera jitter: rotation up to this about each axis, degrees.
    #[schemars(range(min = 0, max = 20))]
    pub camera_deg: f64,
}

impl Default for SimParams {
    fn default() -> Self {
        Self {
            control_hz: 30.0,
            width: 224,
            height: 224,
            fov_y_deg: None,
            z_near_mm: 5.0,
            z_far_mm: 2000.0,
            tools: ToolGeometry::default(),
            max_speed_mm_s: 200.0,
            max_rotation_deg_s: 360.0,
            max_jaw_rad_s: 6.0,
            jaw_max_rad: 1.2,
            workspace_margin_mm: 60.0,
            workspace_patience_s: 1.0,
            cut_tolerance_mm: 2.0,
            contact_mm: 1.0,
            required_coverage: 0.95,
            grasp_jaw_rad: 0.3,
            grasp_distance_mm: 3.0,
            lift_clear_mm: 20.0,
            penetration_limit_mm: 4.0,
            healthy_cut_limit_mm: 10.0,
            time_limit_s: 60.0,
            burn_width_mm: 2.5,
            randomise: Randomisation::default(),
        }
    }
}

impl SimParams {
    /// Checks ranges; the error names the field.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |name: &'static str, value: f64, why: &str| {
            Err(SimError::InvalidParameter { name, value: value.to_string(), why: why.to_string() })
        };
        for (name, v) in [
            ("control_hz", self.control_hz),
            ("z_near_mm", self.z_near_mm),
            ("max_speed_mm_s", self.max_speed_mm_s),
            ("max_rotation_deg_s", self.max_rotation_deg_s),
            ("max_jaw_rad_s", self.max_jaw_rad_s),
            ("cut_tolerance_mm", self.cut_tolerance_mm),
            ("grasp_distance_mm", self.grasp_distance_mm),
            ("time_limit_s", self.time_limit_s),
            ("burn_width_mm", self.burn_width_mm),
            ("tools.shaft_radius_mm", self.tools.shaft_radius_mm),
            ("tools.shaft_length_mm", self.tools.shaft_length_mm),
            ("tools.tip_length_mm", self.tools.tip_length_mm),
            ("tools.jaw_length_mm", self.tools.jaw_length_mm),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, v, "must be a positive number");
            }
        }
        for (name, v) in [
            ("jaw_max_rad", self.jaw_max_rad),
            ("workspace_margin_mm", self.workspace_margin_mm),
            ("workspace_patience_s", self.workspace_patience_s),
            ("contact_mm", self.contact_mm),
            ("grasp_jaw_rad", self.grasp_jaw_rad),
            ("lift_clear_mm", self.lift_clear_mm),
            ("penetration_limit_mm", self.penetration_limit_mm),
            ("healthy_cut_limit_mm", self.healthy_cut_limit_mm),
            ("randomise.light_angle_deg", self.randomise.light_angle_deg),
            ("randomise.light_colour", self.randomise.light_colour),
            ("randomise.tissue_tint", self.randomise.tissue_tint),
            ("randomise.camera_mm", self.randomise.camera_mm),
            ("randomise.camera_deg", self.randomise.camera_deg),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(name, v, "must be a number ≥ 0");
            }
        }
        if !(0.0..=1.0).contains(&self.required_coverage) {
            return bad("required_coverage", self.required_coverage, "must be in [0, 1]");
        }
        if self.z_far_mm <= self.z_near_mm || self.z_far_mm > 65535.0 {
            return bad("z_far_mm", self.z_far_mm, "must be above z_near_mm and at most 65535 (u16 depth)");
        }
        if self.width == 0 || self.height == 0 || self.width > 8192 || self.height > 8192 {
            return bad("width", f64::from(self.width.min(self.height)), "image sides must be 1..=8192");
        }
        if let Some(f) = self.fov_y_deg
            && !(f > 1.0 && f < 170.0)
        {
            return bad("fov_y_deg", f, "must be in (1, 170)");
        }
        if self.grasp_jaw_rad >= self.jaw_max_rad {
            return bad("grasp_jaw_rad", self.grasp_jaw_rad, "must be below jaw_max_rad");
        }
        if self.randomise.light_angle_deg > 80.0 {
            return bad("randomise.light_angle_deg", self.randomise.light_angle_deg, "must be at most 80");
        }
        if self.randomise.light_colour > 0.5 || self.randomise.tissue_tint > 0.5 {
            return bad(
                "randomise.light_colour",
                self.randomise.light_colour.max(self.randomise.tissue_tint),
                "colour factors must be at most 0.5",
            );
        }
        Ok(())
    }
}
