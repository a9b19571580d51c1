//! Same-run throughput of ingestion against its peer, PNG encoding alone, on a 30 Hz 640×480
//! RGB-D ROS 2 bag (zstd chunks, 60 frames, tools at 125 Hz), in wall time and in CPU time
//! (user + system of this process, which a loaded machine distorts less):
//!
//!     ingest_throughput [ROUNDS] [--texture]
//!
//! `--texture`: frames with sensor-like noise (PNG encoding then costs what it costs on camera
//! frames; the default frames are smooth gradients, cheap to encode).
//!
//! Each round runs, in turn: `write_png` (write_episode_dir of frames decoded beforehand: the
//! peer), `end_to_end` (ingest_to_dir), `two_pass` (ingest_path then write_episode_dir) and
//! `read` (ingest_path); median wall times are printed with frames per second, mean CPU times
//! (the clock ticks at 10 ms) and the load average.

use std::time::Instant;

use surgforge_demos::bag::ChunkCompression;
use surgforge_demos::synthetic::{SyntheticSpec, write_synthetic_bag};
use surgforge_demos::{DemoParams, ingest_path, ingest_to_dir, write_episode_dir};

const FRAMES: usize = 60;

/// User + system CPU seconds of this process (Linux); 0 elsewhere.
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // Fields after the command name (which may hold spaces) start at the state, field 3.
    let rest = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let texture = args.iter().any(|a| a == "--texture");
    let rounds: usize = args.iter().find(|a| !a.starts_with("--")).map(|a| a.parse()).transpose()?.unwrap_or(15);
    let dir = tempfile::tempdir()?;
    let bag = dir.path().join("bench.mcap");
    let spec = SyntheticSpec { frames: FRAMES, compression: ChunkCompression::Zstd, texture, ..Default::default() };
    write_synthetic_bag(&bag, &spec)?;
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out)?;
    let params = DemoParams::default();
    let decoded = ingest_path(&bag, &params)?;
    type Step<'a> = (&'static str, Box<dyn Fn() -> Result<(), Box<dyn std::error::Error>> + 'a>);
    let steps: Vec<Step<'_>> = vec![
        ("write_png", Box::new(|| write_episode_dir(&decoded[0], &out).map(drop).map_err(Into::into))),
        ("end_to_end", Box::new(|| ingest_to_dir(&bag, &params, &out).map(drop).map_err(Into::into))),
        (
            "two_pass",
            Box::new(|| {
                let eps = ingest_path(&bag, &params)?;
                write_episode_dir(&eps[0], &out)?;
                Ok(())
            }),
        ),
        ("read", Box::new(|| ingest_path(&bag, &params).map(drop).map_err(Into::into))),
    ];
    let mut wall = vec![Vec::new(); steps.len()];
    let mut cpu = vec![Vec::new(); steps.len()];
    for _ in 0..rounds {
        for (k, (_, step)) in steps.iter().enumerate() {
            let (c0, t0) = (cpu_seconds(), Instant::now());
            step()?;
            wall[k].push(t0.elapsed().as_secs_f64());
            cpu[k].push(cpu_seconds() - c0);
        }
    }
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "{rounds} rounds of {FRAMES} {} frames, bag {:.1} MB, {} threads; load average {}",
        if texture { "textured" } else { "smooth" },
        std::fs::metadata(&bag)?.len() as f64 / 1e6,
        rayon::current_num_threads(),
        load.trim()
    );
    println!("{:<12} {:>10} {:>8} {:>10}", "step", "wall ms", "fps", "cpu ms");
    let peer = median(&mut wall[0].clone());
    for (k, (name, _)) in steps.iter().enumerate() {
        let w = median(&mut wall[k]);
        let c = cpu[k].iter().sum::<f64>() / cpu[k].len() as f64;
        println!(
            "{name:<12} {:>10.1} {:>8.0} {:>10.1}   wall / write_png {:.2}",
            w * 1e3,
            FRAMES as f64 / w,
            c * 1e3,
            w / peer
        );
    }
    Ok(())
}
