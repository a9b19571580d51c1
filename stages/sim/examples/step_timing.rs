//! Steps per second of the environment on the phantom scene, with and without rendering: the
//! cauter follows the cutting path round and round (cutting, so every step runs the cut, contact
//! and penetration queries), the grasper hovers. Prints wall-clock and process CPU time.
//!
//! `RAYON_NUM_THREADS=2 step_timing [STEPS] [WIDTH] [SCENE_DIR]` (WIDTH × WIDTH images, 224 by
//! default; the phantom scene unless SCENE_DIR)

use std::time::Instant;

use surgforge_contract::{Pose, ToolState};
use surgforge_sim::fixture::cpu_seconds;
use surgforge_sim::{Env, SimParams};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let steps: usize = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(3000);
    let side: u32 = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(224);
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = match args.get(3) {
        Some(d) => std::path::PathBuf::from(d),
        None => {
            surgforge_sim::fixture::phantom_scene(3, tmp.path()).expect("phantom scene");
            tmp.path().to_path_buf()
        }
    };
    let params = SimParams { width: side, height: side, time_limit_s: 1e9, ..SimParams::default() };
    let mut env = Env::load(&dir, params).expect("scene");
    let scene = env.scene().clone();
    let path = scene.cutting_path.clone();
    let g = scene.grasper_start;
    let pose = |p: [f64; 3], q: [f64; 4]| Pose { translation: p, rotation: q };
    let actions: Vec<ToolState> = (0..steps)
        .map(|k| {
            let p = path[k % path.len()];
            ToolState::from_parts(
                &pose(p, scene.cauter_start.quaternion()),
                &pose(g.translation, g.quaternion()),
                true,
                0.7,
            )
        })
        .collect();
    let start = ToolState::from_parts(
        &pose(path[0], scene.cauter_start.quaternion()),
        &pose(g.translation, g.quaternion()),
        true,
        0.7,
    );
    println!(
        "scene {}: kidney {} triangles, tumour {}, path {} points; {side} x {side}, {} threads",
        scene.scene_id,
        scene.kidney.triangles.len(),
        scene.tumour.triangles.len(),
        path.len(),
        rayon::current_num_threads()
    );
    for render in [false, true] {
        env.reset_to(0, &start);
        let (t0, c0) = (Instant::now(), cpu_seconds());
        let dt = 1.0 / env.params().control_hz;
        for a in &actions {
            env.step_for(a, dt);
            if render {
                env.render();
            }
        }
        let (wall, cpu) = (t0.elapsed().as_secs_f64(), cpu_seconds() - c0);
        println!(
            "{:<16} {steps} steps: {:>9.0} steps/s wall, {:.1} µs/step wall, {:.1} µs/step CPU (done: {})",
            if render { "with rendering" } else { "without" },
            steps as f64 / wall,
            1e6 * wall / steps as f64,
            1e6 * cpu / steps as f64,
            env.done()
        );
    }
}
