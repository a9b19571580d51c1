//! The scripted expert: the task protocol as smooth tool trajectories over time.
//!
//! Phases (times in seconds from the episode start):
//!
//! 1. hold still for `hold_s`;
//! 2. the cauter moves from its start pose (left of the tumour) to the path's first point (its
//!    leftmost in the image) along a minimum-jerk segment;
//! 3. it follows the closed cutting path clockwise in the image, once round, along a closed
//!    Catmull-Rom spline through the path points, at `cut_speed_mm_s` reached and left with
//!    raised-cosine speed ramps; cutting = 1 exactly over this phase;
//! 4. when the cauter has covered more than `grasper_start_fraction` (> ½) of the path and has
//!    passed the path's rightmost image point (the grasper's side), the grasper moves from its
//!    start pose (right of the tumour) to the top of the tumour (its surface point furthest
//!    along the kidney's outward normal), jaws open, then closes them to `jaw_closed_rad`;
//! 5. after the cut completes (and the jaws have closed) the grasper lifts the tumour's height
//!    plus `lift_height_mm` along the outward normal, moving aside toward its own side by 0.6 of
//!    that (so the wound bed shows); the tumour moves rigidly with it from then on; the cauter
//!    retreats to its start pose after the cut;
//! 6. hold still for `hold_s`.
//!
//! Orientations are the tools' start orientations; optional seeded human-like noise (a few slow
//! sinusoids per axis, 0.2–1.5 Hz) perturbs positions and orientations smoothly.

use surgforge_scene::geometry::{V3, add, dist, dot, scale, sub};

use crate::ExpertScene;
use crate::pose::{Rigid, rotation_vector};
use crate::stage::ExpertParams;
use crate::{ExpertError, SplitMix64};

/// The tools and the tumour at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolSample {
    /// Seconds from the episode start.
    pub t_s: f64,
    /// Tool frames (tip at the origin, +z toward the tumour), scene frame, mm.
    pub cauter: Rigid,
    pub grasper: Rigid,
    pub cutting: bool,
    /// Grasper opening angle, radians.
    pub jaw_rad: f64,
    /// Fraction of the cutting path the cauter has covered, 0..=1.
    pub path_fraction: f64,
    /// The tumour mesh's displacement (identity until it is lifted).
    pub tumour: Rigid,
}

impl ToolSample {
    /// The 16-value state (the environment's action).
    pub fn state(&self) -> surgforge_contract::ToolState {
        let pose = |r: &Rigid| surgforge_contract::Pose { translation: r.translation, rotation: r.quaternion() };
        surgforge_contract::ToolState::from_parts(&pose(&self.cauter), &pose(&self.grasper), self.cutting, self.jaw_rad)
    }

    /// What the renderer places: the tools, the jaws and the tumour.
    pub fn placement(&self) -> surgforge_sim::Placement {
        surgforge_sim::Placement {
            cauter: self.cauter,
            grasper: self.grasper,
            jaw_rad: self.jaw_rad,
            tumour: self.tumour,
        }
    }
}

/// When each phase starts and ends, seconds.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Timeline {
    pub approach_start: f64,
    pub cut_start: f64,
    pub cut_end: f64,
    pub retreat_end: f64,
    pub grasp_start: f64,
    pub grasp_arrive: f64,
    pub close_end: f64,
    pub lift_start: f64,
    pub lift_end: f64,
    pub end: f64,
    /// The path fraction at which the grasper starts.
    pub grasp_start_fraction: f64,
}

/// Smooth tremor: three sinusoids per axis.
#[derive(Debug, Clone, PartialEq)]
struct Tremor {
    terms: [[(f64, f64, f64); 3]; 3],
}

impl Tremor {
    fn new(rng: &mut SplitMix64, rms: f64) -> Self {
        let mut terms = [[(0.0, 0.0, 0.0); 3]; 3];
        for axis in &mut terms {
            let weights: [f64; 3] = std::array::from_fn(|_| 0.3 + rng.uniform());
            // A sum of sinusoids with amplitudes a_k has RMS sqrt(Σ a_k² / 2).
            let norm = (weights.iter().map(|w| w * w).sum::<f64>() / 2.0).sqrt();
            for (term, w) in axis.iter_mut().zip(weights) {
                let freq = 0.2 + 1.3 * rng.uniform();
                let phase = std::f64::consts::TAU * rng.uniform();
                *term = (rms * w / norm, freq, phase);
            }
        }
        Tremor { terms }
    }

    fn at(&self, t: f64) -> V3 {
        self.terms.map(|axis| axis.iter().map(|&(a, f, p)| a * (std::f64::consts::TAU * f * t + p).sin()).sum())
    }
}

/// The minimum-jerk profile 10τ³ − 15τ⁴ + 6τ⁵ on [0, 1].
pub fn minimum_jerk(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    t * t * t * (10.0 + t * (-15.0 + 6.0 * t))
}

fn lerp(a: V3, b: V3, s: f64) -> V3 {
    add(a, scale(sub(b, a), s))
}

/// Duration of a minimum-jerk move over `d` mm whose peak speed is `v` mm/s (peak = 1.875 d/T).
fn move_time(d: f64, v: f64) -> f64 {
    (1.875 * d / v).max(0.2)
}

/// A planned demonstration.
#[derive(Debug, Clone)]
pub struct Script {
    path: Vec<V3>,
    length: f64,
    cut_speed: f64,
    ramp: f64,
    cauter_start: Rigid,
    grasper_start: Rigid,
    grasp_point: V3,
    lift: V3,
    jaw_open: f64,
    jaw_closed: f64,
    timeline: Timeline,
    cauter_tremor: (Tremor, Tremor),
    /// Drifts off the path and back during the cut: (start s, duration s, peak offset mm).
    deviations: Vec<(f64, f64, f64)>,
    tumour_centre: V3,
    normal: V3,
    grasper_tremor: (Tremor, Tremor),
}

impl Script {
    /// Plans one demonstration of `scene`; `episode_seed` drives the speed jitter and the tremor.
    pub fn plan(scene: &ExpertScene, params: &ExpertParams, episode_seed: u64) -> Result<Script, ExpertError> {
        params.validate()?;
        let path = scene.cutting_path.clone();
        let n = path.len();
        let length: f64 = (0..n).map(|i| dist(path[i], path[(i + 1) % n])).sum();
        if n < 3 || length.is_nan() || length <= 0.0 {
            return Err(ExpertError::BadScene(format!("a cutting path of {n} points and length {length} mm")));
        }
        let mut rng = SplitMix64(episode_seed);
        let jitter = 1.0 + params.speed_jitter * (2.0 * rng.uniform() - 1.0);
        let cut_speed = params.cut_speed_mm_s * jitter;
        let move_speed = params.move_speed_mm_s * jitter;
        let ramp = params.speed_ramp_s.min(length / cut_speed);
        let pos_rms = params.noise_mm;
        let rot_rms = params.noise_deg.to_radians();
        let cauter_tremor = (Tremor::new(&mut rng, pos_rms), Tremor::new(&mut rng, rot_rms));
        let grasper_tremor = (Tremor::new(&mut rng, pos_rms), Tremor::new(&mut rng, rot_rms));

        // The grasper's side: the path's rightmost image point.
        let cam = &scene.camera;
        let rightmost = (0..n)
            .filter_map(|i| cam.project(path[i]).map(|px| (i, px[0])))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i as f64 / n as f64)
            .unwrap_or(0.5);
        let grasp_start_fraction = params.grasper_start_fraction.max(rightmost + 0.02).min(0.95);
        let normal = scene.surface_normal;
        let tc = scene.tumour_centroid;
        let top = scene
            .tumour
            .vertices
            .iter()
            .copied()
            .max_by(|a, b| dot(sub(*a, tc), normal).total_cmp(&dot(sub(*b, tc), normal)))
            .ok_or_else(|| ExpertError::BadScene("the tumour mesh has no vertices".into()))?;
        let grasp_point = add(top, scale(normal, 0.5));
        // Lift the tumour's whole height along the normal and `lift_height_mm` more, so that its
        // lowest point ends that far above where its top was.
        let (lo, hi) = scene.tumour.vertices.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            let h = dot(sub(*v, tc), normal);
            (lo.min(h), hi.max(h))
        });
        let lift_mm = params.lift_height_mm + (hi - lo);
        // Up along the normal by that, and aside toward the grasper's side by 0.6 of it, as a
        // surgeon retracts: the wound bed is then in view of the camera.
        let side = sub(scene.grasper_start.translation, tc);
        let side = sub(side, scale(normal, dot(side, normal)));
        let side_len = dot(side, side).sqrt();
        let aside = if side_len > 1e-9 { scale(side, 0.6 / side_len) } else { [0.0; 3] };
        let lift = scale(add(normal, aside), lift_mm);

        let approach_start = params.hold_s;
        let cut_start = approach_start + move_time(dist(scene.cauter_start.translation, path[0]), move_speed);
        let cut_duration = length / cut_speed + ramp;
        let cut_end = cut_start + cut_duration;
        let retreat_end = cut_end + move_time(dist(path[0], scene.cauter_start.translation), move_speed);
        let mut script = Script {
            path,
            length,
            cut_speed,
            ramp,
            cauter_start: scene.cauter_start,
            grasper_start: scene.grasper_start,
            grasp_point,
            lift,
            jaw_open: params.jaw_open_rad,
            jaw_closed: params.jaw_closed_rad,
            timeline: Timeline {
                approach_start,
                cut_start,
                cut_end,
                retreat_end,
                grasp_start: 0.0,
                grasp_arrive: 0.0,
                close_end: 0.0,
                lift_start: 0.0,
                lift_end: 0.0,
                end: 0.0,
                grasp_start_fraction,
            },
            cauter_tremor,
            deviations: Vec::new(),
            tumour_centre: [0.0; 3],
            normal: [0.0; 3],
            grasper_tremor,
        };
        // The first instant the cauter has covered the start fraction (arc length is monotone).
        let target = grasp_start_fraction * length;
        let (mut lo, mut hi) = (0.0, cut_duration);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if script.arc_length(mid) < target { lo = mid } else { hi = mid }
        }
        let grasp_start = cut_start + hi;
        let grasp_arrive = grasp_start + move_time(dist(scene.grasper_start.translation, grasp_point), move_speed);
        let close_end = grasp_arrive + params.jaw_close_s;
        let lift_start = cut_end.max(close_end) + 0.2;
        let lift_end = lift_start + move_time(dot(lift, lift).sqrt(), move_speed);
        let end = lift_end.max(retreat_end) + params.hold_s;
        let tl = &mut script.timeline;
        (tl.grasp_start, tl.grasp_arrive, tl.close_end, tl.lift_start, tl.lift_end, tl.end) =
            (grasp_start, grasp_arrive, close_end, lift_start, lift_end, end);
        // Deviations and corrections (a stream of their own, so that the rest of the episode is drawn
        // as without them): 0..=deviations of them, each drifting outward from the tumour by up to
        // deviation_mm over 0.4–0.8 s and coming back, starting somewhere in the cut.
        let mut drng = SplitMix64(episode_seed ^ 0xDE71_A710_0000_0001);
        let count = if params.deviations == 0 { 0 } else { drng.below(params.deviations as usize + 1) };
        for _ in 0..count {
            let duration = drng.range(0.4, 0.8).min(0.5 * cut_duration);
            let start = cut_start + drng.uniform() * (cut_duration - duration).max(0.0);
            let peak = params.deviation_mm * drng.range(0.5, 1.0);
            script.deviations.push((start, duration, peak));
        }
        script.tumour_centre = tc;
        script.normal = normal;
        Ok(script)
    }

    pub fn timeline(&self) -> &Timeline {
        &self.timeline
    }

    pub fn duration_s(&self) -> f64 {
        self.timeline.end
    }

    /// The path length, mm.
    pub fn path_length_mm(&self) -> f64 {
        self.length
    }

    /// Arc length covered `t` seconds into the cut: raised-cosine speed ramps of `ramp` s at
    /// both ends, constant speed between.
    fn arc_length(&self, t: f64) -> f64 {
        let (v, r) = (self.cut_speed, self.ramp);
        let total = self.length / v + r;
        let ramp_dist = |t: f64| {
            if r <= 0.0 {
                0.0
            } else {
                v * (t / 2.0 - r / (2.0 * std::f64::consts::PI) * (std::f64::consts::PI * t / r).sin())
            }
        };
        let s = if t <= 0.0 {
            0.0
        } else if t < r {
            ramp_dist(t)
        } else if t <= total - r {
            v * r / 2.0 + v * (t - r)
        } else if t < total {
            self.length - ramp_dist(total - t)
        } else {
            self.length
        };
        s.clamp(0.0, self.length)
    }

    /// The point at arc length `s` on the closed Catmull-Rom spline through the path points.
    fn path_point(&self, s: f64) -> V3 {
        let n = self.path.len();
        let u = (s / self.length * n as f64).clamp(0.0, n as f64);
        let i = (u.floor() as usize).min(n - 1);
        let f = u - i as f64;
        let p = |k: isize| self.path[(i as isize + k).rem_euclid(n as isize) as usize];
        let (p0, p1, p2, p3) = (p(-1), p(0), p(1), p(2));
        let (f2, f3) = (f * f, f * f * f);
        std::array::from_fn(|k| {
            0.5 * (2.0 * p1[k]
                + (-p0[k] + p2[k]) * f
                + (2.0 * p0[k] - 5.0 * p1[k] + 4.0 * p2[k] - p3[k]) * f2
                + (-p0[k] + 3.0 * p1[k] - 3.0 * p2[k] + p3[k]) * f3)
        })
    }

    /// The noise-free cauter tip position and the path fraction at `t`.
    fn cauter_base(&self, t: f64) -> (V3, f64) {
        let tl = &self.timeline;
        let start = self.cauter_start.translation;
        if t < tl.cut_start {
            let s = minimum_jerk((t - tl.approach_start) / (tl.cut_start - tl.approach_start));
            (lerp(start, self.path[0], s), 0.0)
        } else if t <= tl.cut_end {
            let s = self.arc_length(t - tl.cut_start);
            (self.path_point(s), s / self.length)
        } else {
            let s = minimum_jerk((t - tl.cut_end) / (tl.retreat_end - tl.cut_end));
            (lerp(self.path[0], start, s), 1.0)
        }
    }

    /// The off-path drift at `t` of a tip at `p`: a raised-cosine bump (out and back) outward from
    /// the tumour, in the plane across the kidney's normal.
    fn deviation(&self, p: V3, t: f64) -> V3 {
        let mut out = [0.0; 3];
        for &(start, duration, peak) in &self.deviations {
            let u = (t - start) / duration;
            if !(0.0..=1.0).contains(&u) {
                continue;
            }
            let r = sub(p, self.tumour_centre);
            let r = sub(r, scale(self.normal, dot(r, self.normal)));
            let l = dot(r, r).sqrt();
            if l > 1e-9 {
                let bump = (std::f64::consts::PI * u).sin().powi(2);
                out = add(out, scale(r, peak * bump / l));
            }
        }
        out
    }

    /// The episode's deviations from the path: (start s, duration s, peak offset mm).
    pub fn deviations(&self) -> &[(f64, f64, f64)] {
        &self.deviations
    }

    fn grasper_base(&self, t: f64) -> V3 {
        let tl = &self.timeline;
        if t < tl.lift_start {
            let s = minimum_jerk((t - tl.grasp_start) / (tl.grasp_arrive - tl.grasp_start));
            lerp(self.grasper_start.translation, self.grasp_point, s)
        } else {
            let s = minimum_jerk((t - tl.lift_start) / (tl.lift_end - tl.lift_start));
            add(self.grasp_point, scale(self.lift, s))
        }
    }

    fn with_tremor(base: &Rigid, position: V3, tremor: &(Tremor, Tremor), t: f64) -> Rigid {
        let r = rotation_vector(tremor.1.at(t));
        Rigid::new(surgforge_scene::geometry::mat_mul(&r, &base.rotation), add(position, tremor.0.at(t)))
    }

    fn grasper_pose(&self, t: f64) -> Rigid {
        Self::with_tremor(&self.grasper_start, self.grasper_base(t), &self.grasper_tremor, t)
    }

    /// The state of everything at `t` seconds (clamped to the episode).
    pub fn sample(&self, t: f64) -> ToolSample {
        let tl = &self.timeline;
        let t = t.clamp(0.0, tl.end);
        let (cpos, path_fraction) = self.cauter_base(t);
        let cpos = add(cpos, self.deviation(cpos, t));
        let cauter = Self::with_tremor(&self.cauter_start, cpos, &self.cauter_tremor, t);
        let grasper = self.grasper_pose(t);
        let jaw_rad = self.jaw_open
            - (self.jaw_open - self.jaw_closed)
                * minimum_jerk((t - tl.grasp_arrive) / (tl.close_end - tl.grasp_arrive));
        let tumour = if t > tl.lift_start {
            grasper.compose(&self.grasper_pose(tl.lift_start).inverse())
        } else {
            Rigid::IDENTITY
        };
        ToolSample {
            t_s: t,
            cauter,
            grasper,
            cutting: t >= tl.cut_start && t <= tl.cut_end,
            jaw_rad,
            path_fraction,
            tumour,
        }
    }
}
