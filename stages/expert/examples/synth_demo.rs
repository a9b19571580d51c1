//! Writes scripted-expert demonstrations as ROS 2 bags, plus what they should contain.
//!
//! ```text
//! synth_demo OUT [--scene DIR] [--phantom-seed N] [--episodes N] [--seed S] [--preset sample|default]
//! ```
//!
//! Without `--scene`, a scene is made from a phantom in `OUT/scene`. Bags go to `OUT/bags/`;
//! `OUT/expected.json` lists, per episode, the summary, every tool sample as written (metres,
//! quaternion x y z w, jaw radians, cutting) and per camera frame its stamp and pixel checksums
//! (sum of RGB bytes, sum of depth mm, count of non-zero depth, the centre pixel), as the
//! environment produced them (a second run of it, not the bags read back).

use std::path::PathBuf;

use serde_json::json;
use surgforge_expert::bag::ros_pose;
use surgforge_expert::fixture::phantom_scene;
use surgforge_expert::{Env, Event, ExpertParams, ExpertScene, Script, drive, episode_seed, sim_params, synth_demos};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let mut out: Option<PathBuf> = None;
    let (mut scene_dir, mut phantom, mut episodes, mut seed, mut preset) =
        (None, 3u64, 1usize, 0u64, "sample".to_string());
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or(format!("{a} needs a value"));
        match a.as_str() {
            "--scene" => scene_dir = Some(PathBuf::from(value()?)),
            "--phantom-seed" => phantom = value()?.parse()?,
            "--episodes" => episodes = value()?.parse()?,
            "--seed" => seed = value()?.parse()?,
            "--preset" => preset = value()?,
            _ if out.is_none() && !a.starts_with("--") => out = Some(PathBuf::from(a)),
            _ => return Err(format!("unknown argument {a}").into()),
        }
    }
    let out = out.ok_or("usage: synth_demo OUT [--scene DIR] [--episodes N] [--seed S] [--preset sample|default]")?;
    let params = match preset.as_str() {
        "sample" => ExpertParams::sample(),
        "default" => ExpertParams::default(),
        p => return Err(format!("unknown preset {p}").into()),
    };
    let scene_dir = match scene_dir {
        Some(d) => d,
        None => {
            let d = out.join("scene");
            phantom_scene(phantom, &d)?;
            d
        }
    };
    let summaries = synth_demos(&scene_dir, episodes, seed, &params, &out.join("bags"))?;
    let scene = ExpertScene::load(&scene_dir)?;
    let camera = scene.recording_camera(params.width, params.height, params.fov_y_deg);
    // What the bags should hold: the environment driven again by the same script, its events
    // recorded here instead of by the bag writer.
    let mut env = Env::new(scene.clone(), sim_params(&params))?;
    let mut expected = Vec::new();
    for (i, s) in summaries.iter().enumerate() {
        let eseed = episode_seed(seed, i);
        let script = Script::plan(&scene, &params, eseed)?;
        let (mut tools, mut frames) = (Vec::new(), Vec::new());
        let flat = |p: &surgforge_expert::pose::Rigid| {
            let q = ros_pose(p);
            [q.position.to_vec(), q.orientation.to_vec()].concat()
        };
        drive(&mut env, &script, &params, eseed, |e| {
            match e {
                Event::Tools(t, x) => tools.push(
                    json!({"t_ns": t, "cauter": flat(&x.cauter), "grasper": flat(&x.grasper), "jaw": x.jaw_rad, "cutting": x.cutting}),
                ),
                Event::Frame(t, f, _) => {
                    let c = (f.height / 2 * f.width + f.width / 2) as usize;
                    frames.push(json!({
                        "t_ns": t,
                        "rgb_sum": f.rgb.iter().map(|&v| u64::from(v)).sum::<u64>(),
                        "depth_sum": f.depth_mm.iter().map(|&v| u64::from(v)).sum::<u64>(),
                        "depth_nonzero": f.depth_mm.iter().filter(|&&v| v > 0).count(),
                        "center_rgb": f.rgb[3 * c..3 * c + 3].to_vec(),
                        "center_depth": f.depth_mm[c],
                    }))
                }
            }
            Ok(())
        })?;
        expected.push(json!({"summary": s, "tools": tools, "frames": frames, "camera_k": [camera.fx, camera.fy, camera.cx, camera.cy]}));
        println!(
            "{}: {} frames, {} tool samples, {} bytes, {:.2} s",
            s.id,
            s.frames,
            s.tool_samples,
            s.bytes,
            (s.end_ns - s.start_ns) as f64 * 1e-9
        );
    }
    std::fs::write(
        out.join("expected.json"),
        serde_json::to_string(&json!({"episodes": expected, "params": params}))?,
    )?;
    Ok(())
}
