//! The environment: `reset` → observation, `step(action)` → observation, done, info.
//!
//! State: the two tools (tip frames, scene mm), the jaw opening, the cutting flag, the tumour's
//! displacement, which path points are cut, whether the grasper holds the tumour. An action is
//! the next 16-value state (the dataset's `action`); it is clamped to the workspace and to the tool
//! speed limits of one step, and every clamp is counted by reason. Then, kinematically:
//!
//! - **Cutting.** With the cutting flag on, every path point within `cut_tolerance_mm` of the
//!   segment the cauter tip moved along this step is cut. A cutting tip within `contact_mm` of the
//!   kidney's surface (or inside it) farther than `cut_tolerance_mm` from the path cuts healthy
//!   tissue: the distance it moves counts. Path deviation is the tip's distance from the path
//!   polyline while cutting in contact with tissue.
//! - **Penetration.** The depth of each tool tip inside the kidney (signed distance to its mesh).
//! - **Freeing and grasping.** The tumour comes free once `required_coverage` of the path is cut.
//!   Closing the jaws (opening falling through `grasp_jaw_rad`) with the grasper tip within
//!   `grasp_distance_mm` of the tumour's surface grasps it; once free and grasped it moves rigidly
//!   with the grasper. Opening the jaws releases it: a moved tumour released is dropped.
//! - **Done.** Success: free, held, and its nearest point `lift_clear_mm` clear of the kidney.
//!   Failures, in the order checked: penetration beyond `penetration_limit_mm`, healthy tissue cut
//!   beyond `healthy_cut_limit_mm`, tumour dropped, actions asking to leave the workspace for longer
//!   than `workspace_patience_s`, and the time limit.

use serde::Serialize;
use surgforge_contract::pose::{quat_angle, slerp};
use surgforge_contract::{Pose, SplitMix64, ToolState};
use surgforge_scene::camera::Camera;
use surgforge_scene::geometry::{V3, add, dist, dot, norm, scale, sub};

use crate::SimError;
use crate::params::SimParams;
use crate::pose::{Rigid, rotation_vector};
use crate::raster::{Lighting, Rasteriser, RgbdFrame, View};
use crate::scene::SimScene;
use crate::sdf::MeshDistance;
use crate::tools::{Placement, SceneMeshes};

/// Burnt tissue's albedo (the incision).
const BURNT: [f32; 3] = [0.16, 0.09, 0.07];
/// The wound bed's albedo (the cavity the tumour leaves).
const BED: [f32; 3] = [0.42, 0.04, 0.06];
/// The burnt line is drawn on tissue up to this far behind the path, mm (and in front of it as
/// far as the tumour is high, where its bulge hides the path from the camera).
const BURN_BEHIND_MM: f64 = 4.0;
/// At most this many tumour vertices are checked for clearance.
const CLEARANCE_SAMPLES: usize = 256;

/// Why an episode failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Failure {
    /// The task was not done within `time_limit_s`.
    Timeout,
    /// A tool tip went deeper into the kidney than `penetration_limit_mm`.
    Penetration,
    /// More than `healthy_cut_limit_mm` of healthy kidney was cut (margins too wide).
    HealthyTissueCut,
    /// The jaws opened with the tumour moved from its bed before it was clear.
    TumourDropped,
    /// Actions kept asking to leave the workspace for longer than `workspace_patience_s`.
    LeftWorkspace,
}

impl Failure {
    pub fn as_str(&self) -> &'static str {
        match self {
            Failure::Timeout => "timeout",
            Failure::Penetration => "penetration",
            Failure::HealthyTissueCut => "healthy_tissue_cut",
            Failure::TumourDropped => "tumour_dropped",
            Failure::LeftWorkspace => "left_workspace",
        }
    }
}

/// How often each limit changed an action, over the episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Clamps {
    /// A tool tip asked to move faster than `max_speed_mm_s`.
    pub speed: u64,
    /// A tool asked to turn faster than `max_rotation_deg_s`.
    pub rotation: u64,
    /// The jaws asked to move faster than `max_jaw_rad_s` or beyond [0, `jaw_max_rad`].
    pub jaw: u64,
    /// A tool tip asked to leave the workspace.
    pub workspace: u64,
    /// A value was not finite or a quaternion was zero: that part of the state was held.
    pub invalid: u64,
}

/// An episode's metrics so far (final once `done`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeMetrics {
    pub done: bool,
    pub success: bool,
    /// Why it failed; none while running or on success.
    pub failure: Option<Failure>,
    /// Fraction of the cutting path cut.
    pub path_coverage: f64,
    /// Largest distance of the cutting tip (in contact with tissue) from the path, mm.
    pub max_path_deviation_mm: f64,
    /// Length of healthy kidney cut, mm.
    pub healthy_cut_mm: f64,
    /// Deepest tool-tip penetration into the kidney, mm.
    pub max_penetration_mm: f64,
    pub tumour_free: bool,
    pub tumour_grasped: bool,
    /// The tumour's nearest point's distance from the kidney once it moved, mm (0 in its bed).
    pub tumour_clearance_mm: f64,
    /// Simulated seconds.
    pub duration_s: f64,
    pub steps: u64,
    pub clamps: Clamps,
}

/// What one step reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepInfo {
    pub done: bool,
    /// Path points newly cut by this step.
    pub newly_cut: usize,
    /// The clamps applied to this step's action.
    pub clamps: Clamps,
    pub metrics: EpisodeMetrics,
}

/// One observation: the rendered frame and the state after the step.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation<'a> {
    pub frame: &'a RgbdFrame,
    pub state: ToolState,
}

#[derive(Debug, Clone)]
struct EpisodeState {
    t_s: f64,
    steps: u64,
    cauter: Rigid,
    grasper: Rigid,
    jaw: f64,
    cutting: bool,
    tumour: Rigid,
    held: bool,
    /// The tumour in the grasper's frame, while carried.
    carry: Option<Rigid>,
    cut: Vec<bool>,
    cut_count: usize,
    max_deviation: f64,
    healthy_mm: f64,
    max_penetration: f64,
    clearance: f64,
    /// Per clearance sample, bounds on its signed distance to the kidney at `tumour`
    /// (none until the tumour first moves).
    clearance_bounds: Option<(Rigid, Vec<(f64, f64)>)>,
    outside_s: f64,
    clamps: Clamps,
    failure: Option<Failure>,
    success: bool,
    bed_painted: bool,
    /// The metrics when the episode ended (later steps still move things, but decide nothing).
    ended: Option<EpisodeMetrics>,
}

impl EpisodeState {
    /// The state at the start of an episode: the tools at `cauter` and `grasper`, nothing cut.
    fn start(cauter: Rigid, grasper: Rigid, jaw: f64, cutting: bool, path_points: usize) -> Self {
        EpisodeState {
            t_s: 0.0,
            steps: 0,
            cauter,
            grasper,
            jaw,
            cutting,
            tumour: Rigid::IDENTITY,
            held: false,
            carry: None,
            cut: vec![false; path_points],
            cut_count: 0,
            max_deviation: 0.0,
            healthy_mm: 0.0,
            max_penetration: 0.0,
            clearance: 0.0,
            clearance_bounds: None,
            outside_s: 0.0,
            clamps: Clamps::default(),
            failure: None,
            success: false,
            bed_painted: false,
            ended: None,
        }
    }
}

/// The environment of one scene.
pub struct Env {
    scene: SimScene,
    params: SimParams,
    meshes: SceneMeshes,
    kidney_sdf: MeshDistance,
    tumour_sdf: MeshDistance,
    base_camera: Camera,
    camera: Camera,
    view: View,
    lighting: Lighting,
    rasteriser: Rasteriser,
    frame: RgbdFrame,
    /// Path segment lengths (closed: segment i from point i to i + 1 mod n).
    workspace: (V3, V3),
    clearance_samples: Vec<V3>,
    /// Scratch for the burnt line: per pixel, the strongest burn this frame (and which pixels).
    burn_weight: Vec<f32>,
    burn_touched: Vec<u32>,
    /// The tumour's extent along the outward normal, mm.
    tumour_height: f64,
    /// Kidney vertices of the tumour's bed, with strengths.
    bed: Vec<(u32, f32)>,
    kidney_albedo: Vec<[f32; 3]>,
    st: EpisodeState,
}

fn pose_of(r: &Rigid) -> Pose {
    Pose { translation: r.translation, rotation: r.quaternion() }
}

/// Distance from `p` to segment ab.
fn segment_distance(p: V3, a: V3, b: V3) -> f64 {
    let ab = sub(b, a);
    let l2 = dot(ab, ab);
    let t = if l2 > 0.0 { (dot(sub(p, a), ab) / l2).clamp(0.0, 1.0) } else { 0.0 };
    dist(p, add(a, scale(ab, t)))
}

impl Env {
    /// An environment on `scene` (validated parameters; the meshes prepared for distance queries
    /// and painting). Call [`Env::reset`] before stepping.
    pub fn new(scene: SimScene, params: SimParams) -> Result<Env, SimError> {
        params.validate()?;
        let kidney_sdf = MeshDistance::new(&scene.kidney)
            .ok_or_else(|| SimError::BadScene(format!("{}: the kidney mesh has no triangles", scene.scene_id)))?;
        let tumour_sdf = MeshDistance::new(&scene.tumour)
            .ok_or_else(|| SimError::BadScene(format!("{}: the tumour mesh has no triangles", scene.scene_id)))?;
        let meshes = SceneMeshes::new(&scene, &params.tools);
        let base_camera = scene.recording_camera(params.width, params.height, params.fov_y_deg);
        let path = &scene.cutting_path;
        // The bed: kidney vertices that touch the tumour at rest.
        let bed_reach = 1.5 * params.cut_tolerance_mm;
        let bed = scene
            .kidney
            .vertices
            .iter()
            .enumerate()
            .filter_map(|(v, &p)| {
                let d = tumour_sdf.signed_distance(p);
                (d <= bed_reach).then(|| (v as u32, (1.0 - (d.max(0.0) / bed_reach) * 0.5) as f32))
            })
            .collect();
        let nt = scene.tumour.vertices.len();
        let stride = nt.div_ceil(CLEARANCE_SAMPLES).max(1);
        let clearance_samples = scene.tumour.vertices.iter().step_by(stride).copied().collect();
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        let extra = [scene.cauter_start.translation, scene.grasper_start.translation, base_camera.position];
        for p in scene.kidney.vertices.iter().chain(&scene.tumour.vertices).chain(&extra) {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let m = params.workspace_margin_mm;
        let workspace = (lo.map(|x| x - m), hi.map(|x| x + m));
        let n = path.len();
        let tumour_height = {
            let (lo, hi) = scene.tumour.vertices.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                let h = dot(sub(*v, scene.tumour_centroid), scene.surface_normal);
                (lo.min(h), hi.max(h))
            });
            (hi - lo).max(BURN_BEHIND_MM)
        };
        let view = View::of_camera(&base_camera, params.z_near_mm, params.z_far_mm);
        let st = EpisodeState::start(scene.cauter_start, scene.grasper_start, 0.0, false, n);
        Ok(Env {
            kidney_albedo: vec![meshes.kidney_albedo(); scene.kidney.vertices.len()],
            scene,
            params,
            meshes,
            kidney_sdf,
            tumour_sdf,
            camera: base_camera.clone(),
            base_camera,
            view,
            lighting: Lighting::default(),
            rasteriser: Rasteriser::new(),
            frame: RgbdFrame::default(),
            workspace,
            clearance_samples,
            burn_weight: Vec::new(),
            burn_touched: Vec::new(),
            tumour_height,
            bed,
            st,
        })
    }

    /// Loads the scene in `dir` (a scene stage directory or one of its `variants/variant-NN`).
    pub fn load(dir: &std::path::Path, params: SimParams) -> Result<Env, SimError> {
        Env::new(SimScene::load(dir)?, params)
    }

    pub fn scene(&self) -> &SimScene {
        &self.scene
    }

    pub fn params(&self) -> &SimParams {
        &self.params
    }

    /// The camera that renders (after this episode's jitter).
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The workspace box, scene mm.
    pub fn workspace(&self) -> (V3, V3) {
        self.workspace
    }

    /// The state at the tools' start poses, jaws open, not cutting.
    pub fn start_state(&self) -> ToolState {
        ToolState::from_parts(&pose_of(&self.scene.cauter_start), &pose_of(&self.scene.grasper_start), false, 0.7)
    }

    /// Starts an episode at the start poses; `seed` drives the domain randomisation.
    pub fn reset(&mut self, seed: u64) -> ToolState {
        let start = self.start_state();
        self.reset_to(seed, &start)
    }

    /// Starts an episode at `state` (the expert starts where its script does).
    pub fn reset_to(&mut self, seed: u64, state: &ToolState) -> ToolState {
        let p = self.params.clone();
        let n = self.scene.cutting_path.len();
        let (cauter, grasper) = (state.cauter(), state.grasper());
        let finite = state.iter().all(|v| v.is_finite());
        let (c, g) = if finite {
            (
                Rigid::from_quaternion(cauter.rotation, cauter.translation),
                Rigid::from_quaternion(grasper.rotation, grasper.translation),
            )
        } else {
            (self.scene.cauter_start, self.scene.grasper_start)
        };
        let jaw = if finite { f64::from(state.jaw_rad()).clamp(0.0, p.jaw_max_rad) } else { 0.7 };
        self.st = EpisodeState::start(c, g, jaw, finite && state.cutting(), n);
        // Domain randomisation: tint and light colour from one stream, light direction and camera
        // jitter from another.
        let r = p.randomise;
        let mut rng = SplitMix64(seed ^ 0x0005_EED0_FE17);
        let mut factor =
            |x: f64| -> [f32; 3] { std::array::from_fn(|_| (1.0 + x * (2.0 * rng.uniform() - 1.0)) as f32) };
        let tint = factor(r.tissue_tint);
        let light_colour = factor(r.light_colour);
        let mut rng = SplitMix64(seed ^ 0xC0FF_EE00);
        self.lighting = Lighting::default();
        if r.light_angle_deg > 0.0 {
            let theta = r.light_angle_deg.to_radians() * rng.uniform().sqrt();
            let phi = std::f64::consts::TAU * rng.uniform();
            // Toward the light: back toward the camera, tilted by theta.
            let d = [theta.sin() * phi.cos(), theta.sin() * phi.sin(), -theta.cos()];
            self.lighting.direction = Some(d.map(|x| x as f32));
        }
        self.lighting.colour = light_colour;
        let mut camera = self.base_camera.clone();
        if r.camera_mm > 0.0 || r.camera_deg > 0.0 {
            let t: V3 = std::array::from_fn(|_| r.camera_mm * (2.0 * rng.uniform() - 1.0));
            let w: V3 = std::array::from_fn(|_| r.camera_deg.to_radians() * (2.0 * rng.uniform() - 1.0));
            camera.position = add(camera.position, t);
            camera.rotation = surgforge_scene::geometry::mat_mul(&camera.rotation, &rotation_vector(w));
        }
        self.view = View::of_camera(&camera, p.z_near_mm, p.z_far_mm);
        self.camera = camera;
        self.meshes.set_tint(tint);
        let kb = self.meshes.kidney_albedo();
        self.kidney_albedo.iter_mut().for_each(|a| *a = kb);
        self.state()
    }

    /// The current 16-value state.
    pub fn state(&self) -> ToolState {
        ToolState::from_parts(&pose_of(&self.st.cauter), &pose_of(&self.st.grasper), self.st.cutting, self.st.jaw)
    }

    /// Where everything is (for the renderer).
    pub fn placement(&self) -> Placement {
        Placement { cauter: self.st.cauter, grasper: self.st.grasper, jaw_rad: self.st.jaw, tumour: self.st.tumour }
    }

    /// Which path points are cut.
    pub fn cut_points(&self) -> &[bool] {
        &self.st.cut
    }

    pub fn time_s(&self) -> f64 {
        self.st.t_s
    }

    /// The episode's metrics so far; once it is done, as they were when it ended.
    pub fn metrics(&self) -> EpisodeMetrics {
        if let Some(m) = &self.st.ended {
            return m.clone();
        }
        self.live_metrics()
    }

    fn live_metrics(&self) -> EpisodeMetrics {
        let st = &self.st;
        let n = st.cut.len().max(1);
        EpisodeMetrics {
            done: st.success || st.failure.is_some(),
            success: st.success,
            failure: st.failure,
            path_coverage: st.cut_count as f64 / n as f64,
            max_path_deviation_mm: st.max_deviation,
            healthy_cut_mm: st.healthy_mm,
            max_penetration_mm: st.max_penetration,
            tumour_free: self.free(),
            tumour_grasped: st.held,
            tumour_clearance_mm: st.clearance,
            duration_s: st.t_s,
            steps: st.steps,
            clamps: st.clamps,
        }
    }

    pub fn done(&self) -> bool {
        self.st.success || self.st.failure.is_some()
    }

    fn free(&self) -> bool {
        let n = self.st.cut.len().max(1);
        self.st.cut_count as f64 / n as f64 >= self.params.required_coverage
    }

    /// One control step of `1 / control_hz` seconds, rendered.
    pub fn step(&mut self, action: &ToolState) -> (Observation<'_>, StepInfo) {
        let info = self.step_for(action, 1.0 / self.params.control_hz);
        (self.observe(), info)
    }

    /// One step of `dt` seconds without rendering (render with [`Env::observe`] when needed).
    /// After the episode is done, steps still move the tools (and a carried tumour), but the
    /// metrics and the outcome stay as they were when it ended.
    pub fn step_for(&mut self, action: &ToolState, dt: f64) -> StepInfo {
        let mut clamps = Clamps::default();
        let mut newly_cut = 0;
        if dt > 0.0 {
            newly_cut = self.advance(action, dt, &mut clamps);
        }
        let c = &mut self.st.clamps;
        c.speed += clamps.speed;
        c.rotation += clamps.rotation;
        c.jaw += clamps.jaw;
        c.workspace += clamps.workspace;
        c.invalid += clamps.invalid;
        if self.st.ended.is_none() && (self.st.success || self.st.failure.is_some()) {
            self.st.ended = Some(self.live_metrics());
        }
        let metrics = self.metrics();
        StepInfo { done: metrics.done, newly_cut, clamps, metrics }
    }

    /// A tool's next pose: the action's, held where invalid, clamped to the workspace and the
    /// speed limits. Returns whether it asked to leave the workspace.
    fn next_pose(&self, current: &Rigid, target: &Pose, dt: f64, clamps: &mut Clamps) -> (Rigid, bool) {
        let p = &self.params;
        let mut pos = target.translation;
        if !pos.iter().all(|v| v.is_finite()) {
            clamps.invalid += 1;
            pos = current.translation;
        }
        let (lo, hi) = self.workspace;
        let clamped: V3 = std::array::from_fn(|k| pos[k].clamp(lo[k], hi[k]));
        let outside = clamped != pos;
        if outside {
            clamps.workspace += 1;
            pos = clamped;
        }
        let step = sub(pos, current.translation);
        let len = norm(step);
        let max = p.max_speed_mm_s * dt;
        if len > max {
            clamps.speed += 1;
            pos = add(current.translation, scale(step, max / len));
        }
        let q = target.rotation;
        let qn = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        let now = current.quaternion();
        let mut rot = if q.iter().all(|v| v.is_finite()) && qn > 1e-9 {
            q.map(|v| v / qn)
        } else {
            clamps.invalid += 1;
            now
        };
        let angle = quat_angle(&now, &rot);
        let max_angle = p.max_rotation_deg_s.to_radians() * dt;
        if angle > max_angle {
            clamps.rotation += 1;
            rot = slerp(&now, &rot, max_angle / angle);
        }
        (Rigid::from_quaternion(rot, pos), outside)
    }

    fn advance(&mut self, action: &ToolState, dt: f64, clamps: &mut Clamps) -> usize {
        let p = self.params.clone();
        let (cauter, out_c) = self.next_pose(&self.st.cauter, &action.cauter(), dt, clamps);
        let (grasper, out_g) = self.next_pose(&self.st.grasper, &action.grasper(), dt, clamps);
        let mut jaw = f64::from(action.jaw_rad());
        if !jaw.is_finite() {
            clamps.invalid += 1;
            jaw = self.st.jaw;
        }
        let wanted = jaw;
        let max_jaw = p.max_jaw_rad_s * dt;
        jaw = jaw.clamp(0.0, p.jaw_max_rad).clamp(self.st.jaw - max_jaw, self.st.jaw + max_jaw);
        if jaw != wanted {
            clamps.jaw += 1;
        }
        let cut_flag = action[14];
        let cutting = if cut_flag.is_finite() {
            cut_flag > 0.5
        } else {
            clamps.invalid += 1;
            self.st.cutting
        };

        // Cutting along the tip's motion.
        let (a, b) = (self.st.cauter.translation, cauter.translation);
        let mut newly = 0;
        if cutting {
            let tol = p.cut_tolerance_mm;
            for (i, q) in self.scene.cutting_path.iter().enumerate() {
                if !self.st.cut[i] && segment_distance(*q, a, b) <= tol {
                    self.st.cut[i] = true;
                    newly += 1;
                }
            }
            self.st.cut_count += newly;
            let kidney_d = self.kidney_sdf.signed_distance(b);
            let tumour_d = self.tumour_sdf.signed_distance(self.st.tumour.inverse().apply(b));
            if kidney_d <= p.contact_mm || tumour_d <= p.contact_mm {
                let path = &self.scene.cutting_path;
                let n = path.len();
                let dev = (0..n).map(|i| segment_distance(b, path[i], path[(i + 1) % n])).fold(f64::INFINITY, f64::min);
                self.st.max_deviation = self.st.max_deviation.max(dev);
                if kidney_d <= p.contact_mm && dev > tol {
                    self.st.healthy_mm += dist(a, b);
                }
            }
        }
        // Penetration of either tip.
        for tip in [b, grasper.translation] {
            let d = self.kidney_sdf.signed_distance(tip);
            self.st.max_penetration = self.st.max_penetration.max(-d);
        }

        // Grasping.
        let closing = self.st.jaw > p.grasp_jaw_rad && jaw <= p.grasp_jaw_rad;
        let mut dropped = false;
        if self.st.held && jaw > p.grasp_jaw_rad {
            self.st.held = false;
            self.st.carry = None;
            dropped = norm(self.st.tumour.translation) > 0.5 || self.st.clearance > 0.0;
        } else if !self.st.held && closing && self.tip_to_tumour(&grasper) <= p.grasp_distance_mm {
            self.st.held = true;
        } else if self.st.held && self.st.carry.is_none() && self.tip_to_tumour(&grasper) > 2.0 * p.grasp_distance_mm {
            // Pulled away from a tumour that is not free yet: the grip slips.
            self.st.held = false;
        }
        let free = self.free();
        if self.st.held && free && self.st.carry.is_none() {
            self.st.carry = Some(grasper.inverse().compose(&self.st.tumour));
        }
        if let Some(carry) = self.st.carry {
            self.st.tumour = grasper.compose(&carry);
        }
        self.st.cauter = cauter;
        self.st.grasper = grasper;
        self.st.jaw = jaw;
        self.st.cutting = cutting;
        self.st.t_s += dt;
        self.st.steps += 1;
        self.st.outside_s = if out_c || out_g { self.st.outside_s + dt } else { 0.0 };

        // The tumour's clearance once it has moved.
        let moved = norm(self.st.tumour.translation) > 0.5;
        if moved && !self.st.bed_painted {
            self.paint_bed();
        }
        if moved {
            self.update_clearance();
        }
        if self.st.success || self.st.failure.is_some() {
            // Decided already.
        } else if self.st.held && free && self.st.clearance >= p.lift_clear_mm {
            self.st.success = true;
        } else if self.st.max_penetration > p.penetration_limit_mm {
            self.st.failure = Some(Failure::Penetration);
        } else if self.st.healthy_mm > p.healthy_cut_limit_mm {
            self.st.failure = Some(Failure::HealthyTissueCut);
        } else if dropped {
            self.st.failure = Some(Failure::TumourDropped);
        } else if self.st.outside_s > p.workspace_patience_s {
            self.st.failure = Some(Failure::LeftWorkspace);
        } else if self.st.t_s >= p.time_limit_s - 1e-9 {
            self.st.failure = Some(Failure::Timeout);
        }
        newly
    }

    /// The signed distance from the grasper's tip to the tumour where it is now.
    fn tip_to_tumour(&self, grasper: &Rigid) -> f64 {
        self.tumour_sdf.signed_distance(self.st.tumour.inverse().apply(grasper.translation))
    }

    /// The tumour's clearance: the least signed distance of its samples to the kidney (≥ 0).
    /// Exact, but without querying every sample every step: a sample moves by δ between steps,
    /// so its distance (1-Lipschitz) moves by at most δ; only samples whose lower bound is under
    /// the least upper bound can be the nearest, and only they are queried.
    fn update_clearance(&mut self) {
        let t = self.st.tumour;
        let samples = &self.clearance_samples;
        let mut bounds = match self.st.clearance_bounds.take() {
            Some((at, mut b)) => {
                for ((lo, hi), &v) in b.iter_mut().zip(samples) {
                    let d = dist(t.apply(v), at.apply(v)) + 1e-9;
                    *lo -= d;
                    *hi += d;
                }
                b
            }
            None => vec![(f64::NEG_INFINITY, f64::INFINITY); samples.len()],
        };
        let upper = bounds.iter().map(|b| b.1).fold(f64::INFINITY, f64::min);
        let mut least = f64::INFINITY;
        for (b, &v) in bounds.iter_mut().zip(samples) {
            if b.0 <= upper {
                let d = self.kidney_sdf.signed_distance(t.apply(v));
                *b = (d, d);
                least = least.min(d);
            }
        }
        self.st.clearance = least.max(0.0);
        self.st.clearance_bounds = Some((t, bounds));
    }

    fn paint_bed(&mut self) {
        self.st.bed_painted = true;
        let tint = self.meshes.tint();
        let base = self.meshes.kidney_albedo();
        for &(v, w) in &self.bed {
            let a = &mut self.kidney_albedo[v as usize];
            let bed: [f32; 3] = std::array::from_fn(|k| base[k] * (1.0 - w) + BED[k] * tint[k] * w);
            *a = std::array::from_fn(|k| a[k].min(bed[k]));
        }
    }

    /// Renders the current state from the episode's camera.
    pub fn render(&mut self) -> &RgbdFrame {
        let placement = self.placement();
        let items = self.meshes.painted_items(&placement, Some(&self.kidney_albedo));
        self.rasteriser.render(&self.view, &items, &self.lighting, &mut self.frame);
        self.draw_incision();
        &self.frame
    }

    /// The burnt line: every cut path segment (both ends cut) drawn as a band `burn_width_mm` wide
    /// on whatever surface the camera sees within `BURN_DEPTH_MM` of it (so tools in front and
    /// surfaces behind stay as they are), once on the kidney and once on the tumour's rim as it
    /// moves. Drawn in the image after rasterising, so the line is as fine as the pixels, not as
    /// coarse as the meshes.
    fn draw_incision(&mut self) {
        let path = &self.scene.cutting_path;
        let n = path.len();
        if self.st.cut_count == 0 || n < 2 {
            return;
        }
        let (w, h) = (self.frame.width as usize, self.frame.height as usize);
        self.burn_weight.clear();
        self.burn_weight.resize(w * h, 0.0);
        self.burn_touched.clear();
        let v = self.view;
        let half = self.params.burn_width_mm / 2.0;
        let tumour = self.st.tumour;
        let moved = tumour != Rigid::IDENTITY;
        let ids = self.rasteriser.item_ids();
        let reach_front = self.tumour_height;
        for i in 0..n {
            let j = (i + 1) % n;
            if !(self.st.cut[i] && self.st.cut[j]) {
                continue;
            }
            let copies: &[Rigid] = if moved { &[Rigid::IDENTITY, tumour] } else { &[Rigid::IDENTITY] };
            for pose in copies {
                let a = v.scene_to_camera.apply(pose.apply(path[i]));
                let b = v.scene_to_camera.apply(pose.apply(path[j]));
                if a[2] < v.z_near || b[2] < v.z_near {
                    continue;
                }
                let px = |c: V3| [v.fx * c[0] / c[2] + v.cx, v.fy * c[1] / c[2] + v.cy];
                let (pa, pb) = (px(a), px(b));
                let len_px = ((pa[0] - pb[0]).powi(2) + (pa[1] - pb[1]).powi(2)).sqrt();
                let samples = (len_px / 0.5).ceil() as usize + 1;
                for k in 0..=samples {
                    let f = k as f64 / samples as f64;
                    let c = add(a, scale(sub(b, a), f));
                    let [u, vv] = px(c);
                    let r = (half * v.fx / c[2]).max(0.6);
                    let (x0, x1) = ((u - r).floor().max(0.0) as usize, ((u + r).ceil() as usize).min(w));
                    let (y0, y1) = ((vv - r).floor().max(0.0) as usize, ((vv + r).ceil() as usize).min(h));
                    for y in y0..y1 {
                        for x in x0..x1 {
                            let d = ((x as f64 + 0.5 - u).powi(2) + (y as f64 + 0.5 - vv).powi(2)).sqrt();
                            if d > r {
                                continue;
                            }
                            let pix = y * w + x;
                            // Tissue only (the kidney and the tumour are items 0 and 1), from just
                            // behind the path to where the tumour's bulge hides it from the camera.
                            let z = f64::from(self.frame.depth_mm[pix]);
                            if ids[pix] > 1 || z == 0.0 || z > c[2] + BURN_BEHIND_MM || z < c[2] - reach_front {
                                continue;
                            }
                            let wt = (1.0 - 0.5 * d / r) as f32;
                            let slot = &mut self.burn_weight[pix];
                            if *slot == 0.0 {
                                self.burn_touched.push(pix as u32);
                            }
                            *slot = slot.max(wt);
                        }
                    }
                }
            }
        }
        let tint = self.meshes.tint();
        let burnt: [f32; 3] = std::array::from_fn(|k| BURNT[k] * tint[k] * 255.0);
        for &pix in &self.burn_touched {
            let wt = self.burn_weight[pix as usize];
            let rgb = &mut self.frame.rgb[3 * pix as usize..3 * pix as usize + 3];
            for k in 0..3 {
                rgb[k] = (f32::from(rgb[k]) * (1.0 - wt) + burnt[k] * wt).round().clamp(0.0, 255.0) as u8;
            }
        }
    }

    /// Renders and returns the observation.
    pub fn observe(&mut self) -> Observation<'_> {
        let state = self.state();
        Observation { frame: self.render(), state }
    }

    /// The last rendered frame.
    pub fn frame(&self) -> &RgbdFrame {
        &self.frame
    }
}
