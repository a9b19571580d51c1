//! The `expert` stage: the scene stage's directory in; when the patient asks for synthetic
//! demonstrations (`demos = { synthetic = { episodes, seed } }`), that many scripted demonstrations
//! out as rosbag2 directories under `bags/` (otherwise nothing). Its parameters: one serde struct,
//! every field defaulted (the manifest's `[stages.expert]` and what the artifact key hashes).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use surgforge_contract::{Metrics, Patient, Stage, SyntheticDemos, Upstream};
use surgforge_demos::bag::ChunkCompression;

use crate::ExpertError;

/// The stage's name in manifests and the store.
pub const NAME: &str = "expert";
/// Bump whenever the same inputs and parameters would give other bytes.
pub const VERSION: u32 = 2;
/// The stage whose scene is demonstrated.
pub const SCENE_FROM: &str = "scene";
/// Where the bags go inside the stage directory (one rosbag2 folder per episode; the demos stage
/// reads them from there).
pub const BAGS_DIR: &str = surgforge_demos::stage::EXPERT_BAGS_DIR;

/// What the key hashes: the parameters and the patient's request (none: the stage writes nothing).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExpertStageParams {
    pub expert: ExpertParams,
    pub synthetic: Option<SyntheticDemos>,
}

/// What the stage reads.
pub struct ExpertInputs {
    /// The scene stage's directory.
    pub scene_dir: PathBuf,
}

/// The stage, for the pipeline's adapter.
pub struct ExpertStage;

impl Stage for ExpertStage {
    const NAME: &'static str = NAME;
    const VERSION: u32 = VERSION;
    const DEPS: &'static [&'static str] = &[SCENE_FROM];
    type Params = ExpertStageParams;
    type Inputs = ExpertInputs;
    type Error = ExpertError;

    fn params(table: surgforge_contract::toml::Table, patient: &Patient) -> Result<ExpertStageParams, String> {
        let expert: ExpertParams =
            table.try_into().map_err(|e: surgforge_contract::toml::de::Error| e.to_string().trim().to_string())?;
        expert.validate().map_err(|e| e.to_string())?;
        Ok(ExpertStageParams { expert, synthetic: patient.synthetic })
    }

    fn inputs(
        _patient: &Patient,
        _params: &ExpertStageParams,
        upstream: &Upstream,
    ) -> Result<ExpertInputs, ExpertError> {
        let dir = upstream.dir(SCENE_FROM).map_err(ExpertError::BadScene)?;
        Ok(ExpertInputs { scene_dir: dir.to_path_buf() })
    }

    fn run(inputs: &ExpertInputs, params: &ExpertStageParams, out_dir: &Path) -> Result<Metrics, ExpertError> {
        let summary = |scene: &str, e: &crate::EpisodeSummary| {
            serde_json::json!({
                "id": e.id, "scene_id": scene, "frames": e.frames, "messages": e.messages, "bytes": e.bytes,
                "success": e.sim.success, "failure": e.sim.failure,
                "path_coverage": e.sim.path_coverage, "max_penetration_mm": e.sim.max_penetration_mm,
            })
        };
        let mut episodes = Vec::new();
        if let Some(spec) = &params.synthetic {
            let bags = out_dir.join(BAGS_DIR);
            std::fs::create_dir_all(&bags).map_err(|source| ExpertError::Io { path: bags.clone(), source })?;
            for e in crate::synth_demos(&inputs.scene_dir, spec.episodes, spec.seed, &params.expert, &bags)? {
                episodes.push(summary("base", &e));
            }
        }
        // Every variant of the scene, whatever the patient's own demonstrations are.
        let n = params.expert.variant_episodes as usize;
        if n > 0 {
            let doc = surgforge_scene::SceneJson::read(&inputs.scene_dir).map_err(|e| ExpertError::SceneJson {
                path: e.path,
                field: "variants".into(),
                why: e.problem,
            })?;
            let seed = params.synthetic.map_or(params.expert.variant_seed, |s| s.seed);
            for v in doc.variants.unwrap_or_default() {
                let dir = out_dir.join(surgforge_demos::stage::EXPERT_VARIANTS_DIR).join(&v.scene_id);
                let vseed = seed
                    ^ surgforge_contract::SplitMix64(
                        v.scene_id.bytes().fold(0u64, |h, b| h.wrapping_mul(0x100_0000_01B3) ^ u64::from(b)),
                    )
                    .next_u64();
                for e in crate::synth_demos(&inputs.scene_dir.join(&v.dir), n, vseed, &params.expert, &dir)? {
                    episodes.push(summary(&v.scene_id, &e));
                }
            }
        }
        let failed = episodes.iter().filter(|e| e["success"] != true).count();
        Ok(serde_json::json!({ "episodes": episodes, "unsuccessful": failed }))
    }
}

/// How the scripted expert moves, what the camera records and how bags are written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ExpertParams {
    /// Cauter speed along the cutting path, mm/s (reached after `speed_ramp_s`).
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub cut_speed_mm_s: f64,
    /// Peak speed of the free moves (approach, retreat, lift), mm/s; each is a minimum-jerk
    /// segment whose peak speed is this.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub move_speed_mm_s: f64,
    /// Time to reach (and leave) the cutting speed, s.
    #[schemars(range(min = 0))]
    pub speed_ramp_s: f64,
    /// Camera rate, Hz.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub camera_hz: f64,
    /// Tool pose, jaw and cutting flag rate, Hz.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub tool_hz: f64,
    /// Image size, pixels. K keeps the scene camera's vertical field of view (or `fov_y_deg`)
    /// with square pixels and the principal point at the image centre.
    #[schemars(range(min = 1, max = 8192))]
    pub width: u32,
    #[schemars(range(min = 1, max = 8192))]
    pub height: u32,
    /// Vertical field of view, degrees; the scene camera's when absent.
    #[schemars(extend("exclusiveMinimum" = 1, "exclusiveMaximum" = 170))]
    pub fov_y_deg: Option<f64>,
    /// Human-like tremor: RMS of the smooth positional noise per axis, mm (0 = none).
    #[schemars(range(min = 0))]
    pub noise_mm: f64,
    /// RMS of the smooth orientation noise, degrees.
    #[schemars(range(min = 0))]
    pub noise_deg: f64,
    /// Seeded deviations and corrections during the cut: each episode has 0..=this many drifts
    /// off the path (outward, a smooth bump out and back over 0.4–0.8 s) as a human's hand makes.
    pub deviations: u32,
    /// Peak offset of a deviation, mm (each draws 0.5–1 × this); keep it under the environment's
    /// 2 mm cut tolerance so that the expert still cuts the whole path.
    #[schemars(range(min = 0))]
    pub deviation_mm: f64,
    /// Each episode's speeds are scaled by a seeded factor in [1 − j, 1 + j].
    #[schemars(range(min = 0), extend("exclusiveMaximum" = 0.5))]
    pub speed_jitter: f64,
    /// The grasper starts its approach when the cauter has covered this fraction of the path
    /// (and has passed the path's rightmost image point); must be in (0.5, 0.95].
    #[schemars(range(max = 0.95), extend("exclusiveMinimum" = 0.5))]
    pub grasper_start_fraction: f64,
    /// Jaw opening while approaching, radians.
    #[schemars(extend("exclusiveMinimum" = 0, "exclusiveMaximum" = std::f64::consts::PI))]
    pub jaw_open_rad: f64,
    /// Jaw opening when gripping the tumour, radians.
    #[schemars(range(min = 0))]
    pub jaw_closed_rad: f64,
    /// Duration of the jaw closing, s.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub jaw_close_s: f64,
    /// How far the grasper lifts the tumour along the kidney's outward normal, mm.
    #[schemars(range(min = 0))]
    pub lift_height_mm: f64,
    /// Still time at the start and at the end, s.
    #[schemars(range(min = 0))]
    pub hold_s: f64,
    /// Tool geometry, mm.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub shaft_radius_mm: f64,
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub shaft_length_mm: f64,
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub tip_length_mm: f64,
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub jaw_length_mm: f64,
    /// Render clip depths along the optical axis, mm.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub z_near_mm: f64,
    #[schemars(range(max = 65535), extend("exclusiveMinimum" = 0))]
    pub z_far_mm: f64,
    /// MCAP chunk compression.
    pub compression: ChunkCompression,
    /// Expert demonstrations of each tumour variant of the scene (position, size, shape), for every
    /// patient, besides its own demonstrations (0: variants are not demonstrated).
    pub variant_episodes: u32,
    /// Seed of the variants' demonstrations for patients without synthetic demonstrations (those
    /// with `demos = { synthetic = … }` use its seed); each variant's is drawn from it and its id.
    pub variant_seed: u64,
    /// Seeded domain randomisation of what the camera records (light, tissue tint, camera
    /// jitter); each episode draws its own from its seed. All zero (the default): none.
    pub randomise: surgforge_sim::Randomisation,
}

impl Default for ExpertParams {
    fn default() -> Self {
        // The tools are the environment's.
        let tools = surgforge_sim::ToolGeometry::default();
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
            deviations: 2,
            deviation_mm: 1.0,
            grasper_start_fraction: 0.6,
            jaw_open_rad: 0.7,
            jaw_closed_rad: 0.12,
            jaw_close_s: 0.5,
            lift_height_mm: 30.0,
            hold_s: 0.3,
            shaft_radius_mm: tools.shaft_radius_mm,
            shaft_length_mm: tools.shaft_length_mm,
            tip_length_mm: tools.tip_length_mm,
            jaw_length_mm: tools.jaw_length_mm,
            z_near_mm: 5.0,
            z_far_mm: 2000.0,
            compression: ChunkCompression::Zstd,
            variant_episodes: 1,
            variant_seed: 0,
            randomise: surgforge_sim::Randomisation::default(),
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

    /// The tools' dimensions.
    pub fn tool_geometry(&self) -> surgforge_sim::ToolGeometry {
        surgforge_sim::ToolGeometry {
            shaft_radius_mm: self.shaft_radius_mm,
            shaft_length_mm: self.shaft_length_mm,
            tip_length_mm: self.tip_length_mm,
            jaw_length_mm: self.jaw_length_mm,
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
            ("deviation_mm", self.deviation_mm),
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
        crate::sim_params(self).validate()?;
        Ok(())
    }
}
