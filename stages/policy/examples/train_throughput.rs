//! Training throughput of the policy network on random inputs of a config's shapes: forward,
//! temporal loss, backward and Adam, `steps` times after `warmup` steps; prints JSON with samples/s
//! (a sample is one window). The PyTorch side is benches/torch_vit_lstm.py with the same arguments.
//!
//!     cargo run --release -p surgforge-policy --example train_throughput -- CONFIG.toml [steps] [warmup]

use std::time::Instant;

use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use surgforge_policy::data::{Batch, INPUT_LEN, STATE_LEN};
use surgforge_policy::{Policy, PolicyConfig, data::Rng};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(path) = args.first() else {
        eprintln!("usage: train_throughput CONFIG.toml [steps] [warmup]");
        std::process::exit(2);
    };
    let steps: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(20);
    let warmup: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(3);
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| {
        eprintln!("{path}: {e}");
        std::process::exit(1);
    });
    let cfg = PolicyConfig::from_toml(&text).unwrap_or_else(|e| {
        eprintln!("{path}: {e}");
        std::process::exit(1);
    });
    let device = Device::flex().autodiff();
    device.seed(0);
    let mut net = Policy::new(&cfg, &device);
    let mut optim = AdamConfig::new().init();
    let (b, w, s, c) = (cfg.train.batch_size, cfg.network.window, cfg.network.image_size, cfg.channels());
    let mut rng = Rng(1);
    let mut uniform =
        |n: usize| -> Vec<f32> { (0..n).map(|_| (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32 - 0.5).collect() };
    let weights = cfg.temporal_weights();
    let mut times = Vec::new();
    for step in 0..warmup + steps {
        let batch = Batch {
            size: b,
            images: uniform(b * w * c * s * s),
            prev_actions: uniform(b * w * INPUT_LEN),
            targets: uniform(b * w * STATE_LEN),
            last_prev: vec![[0.0; STATE_LEN]; b],
        };
        let t = Instant::now();
        let (_, loss) = surgforge_policy::eval::forward_batch(&net, &batch, w, &weights, &device);
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        net = optim.step(cfg.train.learning_rate, net, grads);
        if step >= warmup {
            times.push(t.elapsed().as_secs_f64());
        }
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    println!(
        "{}",
        serde_json::json!({
            "impl": "burn (flex, CPU)",
            "batch": b, "window": w, "image_size": s, "channels": c,
            "parameters": net.parameter_count(),
            "steps": steps, "median_step_s": median, "samples_per_s": b as f64 / median,
            "threads": std::env::var("RAYON_NUM_THREADS").unwrap_or_default(),
        })
    );
}
