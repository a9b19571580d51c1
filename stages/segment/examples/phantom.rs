//! Trains the phantom model and evaluates it on unseen phantoms.
//!
//!     cargo run --release -p surgforge-segment --example phantom -- train OUT [EPOCHS] [TIME_LIMIT_S]
//!     cargo run --release -p surgforge-segment --example phantom -- train-2d OUT [EPOCHS] [TIME_LIMIT_S]
//!     cargo run --release -p surgforge-segment --example phantom -- eval MODEL_DIR [FIRST_SEED] [COUNT]
//!     cargo run --release -p surgforge-segment --example phantom -- resave MODEL_DIR OUT_DIR
//!
//! Phantoms as sample-data/kits23 holds them: shape [128, 96, 40], spacing [2.8, 2.8, 5.0] mm, with a
//! cyst; training seeds 100.., evaluation seeds 1000.. (never trained on).

use std::path::Path;
use std::time::Instant;
use surgforge_ct::phantom::{PhantomParams, make_phantom};
use surgforge_segment::{
    InferenceOptions, Model, TrainConfig, TrainEvent, UNetConfig, cpu_device, dice, hd95, segment, train,
};

fn phantom(seed: u64) -> (surgforge_ct::Volume<i16>, surgforge_ct::LabelMap) {
    let p = make_phantom(&PhantomParams {
        shape: [128, 96, 40],
        spacing: [2.8, 2.8, 5.0],
        seed,
        cyst: true,
        noise_hu: 20.0,
    });
    (p.ct, p.labels)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    match args.get(1).map(String::as_str) {
        Some(mode @ ("train" | "train-2d")) => {
            let out = Path::new(&args[2]);
            let epochs = args.get(3).map_or(30, |s| s.parse().expect("EPOCHS"));
            let limit = args.get(4).map(|s| s.parse::<f64>().expect("TIME_LIMIT_S"));
            let cases: Vec<_> = (100..120).map(phantom).collect();
            let cfg = if mode == "train" {
                // phantom-v1: the 3D network.
                TrainConfig {
                    name: "phantom-v1".into(),
                    spacing_mm: Some([5.0, 2.8, 2.8]),
                    epochs,
                    time_limit_s: limit,
                    ..TrainConfig::default()
                }
            } else {
                // phantom-v2: the slice-wise network (nnU-Net's 2d configuration), ~10× the patches per
                // second of the 3D one on a CPU, half of them forced onto a random present class.
                TrainConfig {
                    name: "phantom-v2".into(),
                    architecture: UNetConfig::plain_2d(1, 4, &[16, 32, 64, 128]),
                    patch_size: [1, 80, 96],
                    spacing_mm: Some([5.0, 2.8, 2.8]),
                    mirror_axes: vec![1, 2],
                    batch_size: 16,
                    iterations_per_epoch: 100,
                    foreground_oversampling: 0.5,
                    epochs,
                    time_limit_s: limit,
                    ..TrainConfig::default()
                }
            };
            let t = Instant::now();
            let summary = train(&cases, &cfg, out, |e| match e {
                TrainEvent::Iteration { epoch, iteration, loss } if iteration % 10 == 0 => {
                    eprintln!("[{:7.1}s] epoch {epoch} it {iteration} loss {loss:.4}", t.elapsed().as_secs_f64())
                }
                TrainEvent::Iteration { .. } => {}
                other => eprintln!("[{:7.1}s] {}", t.elapsed().as_secs_f64(), serde_json::to_string(&other).unwrap()),
            })
            .expect("training");
            println!("{}", serde_json::to_string_pretty(&summary).unwrap());
        }
        Some("eval") => {
            let model = Model::load(Path::new(&args[2]), &cpu_device()).expect("model");
            let first: u64 = args.get(3).map_or(1000, |s| s.parse().expect("FIRST_SEED"));
            let count: u64 = args.get(4).map_or(10, |s| s.parse().expect("COUNT"));
            let opts = InferenceOptions { mirroring: std::env::var("MIRROR").is_ok(), ..InferenceOptions::default() };
            let mut sums = [0.0f64; 3];
            println!("seed\tkidney\ttumor\tcyst\thd95_kidney_mm\thd95_tumor_mm\tseconds");
            for seed in first..first + count {
                let (ct, truth) = phantom(seed);
                let t = Instant::now();
                let pred = segment(&ct, &model, &opts).expect("segment");
                let secs = t.elapsed().as_secs_f64();
                let d: Vec<f64> = (1..=3).map(|l| dice(&pred, &truth, l)).collect();
                let h = |l| hd95(&pred, &truth, l).map_or("-".to_string(), |v| format!("{v:.2}"));
                println!("{seed}\t{:.4}\t{:.4}\t{:.4}\t{}\t{}\t{secs:.2}", d[0], d[1], d[2], h(1), h(2));
                for (s, v) in sums.iter_mut().zip(&d) {
                    *s += v;
                }
            }
            let n = count as f64;
            println!("mean\t{:.4}\t{:.4}\t{:.4}", sums[0] / n, sums[1] / n, sums[2] / n);
        }
        Some("time") => {
            // The bench's two cases timed plainly (criterion needs 10 samples; a window pass takes minutes
            // on a shared 2-core machine): `time RUNS [window] [burn]`. The patch is timed with both
            // burn's operators and the CPU kernels; the window with the CPU kernels, or burn's with `burn`.
            use burn::prelude::*;
            use surgforge_segment::cpu::{Activations, CpuUNet};
            use surgforge_segment::inference::{Kernels, WindowOptions, sliding_window};
            use surgforge_segment::preprocess::Grid;
            let runs: usize = args.get(2).map_or(3, |s| s.parse().expect("RUNS"));
            let device = cpu_device();
            let net = surgforge_segment::UNet::new(
                &surgforge_segment::UNetConfig::plain_3d(1, 4, &[16, 32, 64, 128, 256]),
                &device,
            );
            let cpu = CpuUNet::new(&net).expect("CPU kernels cover the bench network");
            let data: Vec<f32> = (0..96 * 96 * 96u64).map(|v| ((v * 7919 % 1000) as f32) / 500.0 - 1.0).collect();
            let median = |f: &mut dyn FnMut()| {
                let mut times = Vec::new();
                for r in 0..=runs {
                    let t = Instant::now();
                    f();
                    if r > 0 {
                        times.push(t.elapsed().as_secs_f64());
                    }
                }
                times.sort_by(f64::total_cmp);
                times[times.len() / 2]
            };
            let threads = rayon::current_num_threads();
            if std::env::var_os("TIME_CPU_ONLY").is_none() {
                let t = median(&mut || {
                    let x = Tensor::<5>::from_data(TensorData::new(data.clone(), [1, 1, 96, 96, 96]), &device);
                    let _ = net.forward(x).into_data();
                });
                println!("burn flex ops: patch_1x1x96x96x96 median {t:.3} s (runs {runs}, threads {threads})");
            }
            let t = median(&mut || {
                let _ = cpu.forward(&Activations::new(data.clone(), 1, 1, [96, 96, 96]));
            });
            println!("cpu kernels:   patch_1x1x96x96x96 median {t:.3} s (runs {runs}, threads {threads})");
            if args.get(3).map(String::as_str) == Some("window") {
                let kernels =
                    if args.get(4).map(String::as_str) == Some("burn") { Kernels::Burn } else { Kernels::Auto };
                let image = Grid {
                    dims: [128, 256, 256],
                    data: (0..128 * 256 * 256u64).map(|v| ((v * 7919 % 1000) as f32) / 500.0 - 1.0).collect(),
                };
                let opts = WindowOptions {
                    patch: [96, 96, 96],
                    overlap: 0.5,
                    mirror_axes: vec![],
                    batch_size: 1,
                    kernels,
                    half_accumulation: false,
                };
                let t = Instant::now();
                let _ = sliding_window(&net, &image, 4, &opts, &device);
                println!("{kernels:?}: sliding_window_256x256x128 {:.3} s (50 windows)", t.elapsed().as_secs_f64());
            }
        }
        Some("resave") => {
            // Rewrites a model directory with this build's weight names.
            let model = Model::load(Path::new(&args[2]), &cpu_device()).expect("model");
            model.save(Path::new(&args[3])).expect("save");
        }
        _ => {
            eprintln!(
                "usage: phantom train|train-2d OUT [EPOCHS] [TIME_LIMIT_S] | phantom eval MODEL_DIR [FIRST_SEED] [COUNT]"
            )
        }
    }
}
