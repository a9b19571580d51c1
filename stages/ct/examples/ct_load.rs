//! Loads a NIfTI file with `nifti::read_hu` (or `nifti::read` with `--raw`; `read_hu` forced to the
//! streaming path with `--streaming`, to the two-thread inflate with `--two-threads`) N times and prints the median wall time and the process's peak
//! resident memory, as JSON: the memory half of the load benchmark. The inflate-only modes hold the
//! whole compressed file in memory and only inflate it: `--inflate-only` with flate2/zlib-rs on one
//! thread, `--own-inflate-1t` / `--own-inflate-2t` with our decoder on one or two threads. The other
//! read paths: `--labels` reads a label map as the mesh, scene and segment stages do
//! (`stage::read_label_map`), `--labels-ras` also reorients it to RAS+ as `pipeline mesh` does before
//! meshing (the read it times), `--inspect` builds `pipeline inspect`'s report (the header and the
//! statistics of every voxel).
//!
//!     cargo run -q --release -p surgforge-ct --example ct_load -- FILE [RUNS] [--raw | --streaming | --two-threads |
//!         --inflate-only | --own-inflate-1t | --own-inflate-2t | --labels | --labels-ras | --inspect]

use std::path::Path;
use std::time::Instant;

fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// This process's user + system CPU seconds so far (all threads), from /proc/self/stat.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let after = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0) // USER_HZ is 100 on Linux
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(path) = args.first() else {
        eprintln!("usage: ct_load FILE [RUNS] [--raw]");
        std::process::exit(2);
    };
    let runs: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(5);
    let raw = args.iter().any(|a| a == "--raw");
    // The floor: the whole compressed file already in memory, inflated on one thread, nothing else.
    let inflate_only = args.iter().any(|a| a == "--inflate-only");
    let streaming = args.iter().any(|a| a == "--streaming");
    let two_threads = args.iter().any(|a| a == "--two-threads");
    let labels = args.iter().any(|a| a == "--labels");
    let labels_ras = args.iter().any(|a| a == "--labels-ras");
    let inspect = args.iter().any(|a| a == "--inspect");
    let own_threads = if args.iter().any(|a| a == "--own-inflate-1t") {
        Some(1)
    } else if args.iter().any(|a| a == "--own-inflate-2t") {
        Some(2)
    } else {
        None
    };
    let blob = if inflate_only || own_threads.is_some() { std::fs::read(path).unwrap_or_default() } else { Vec::new() };
    let baseline = peak_rss_bytes();
    let mut times = Vec::new();
    let cpu_before = cpu_seconds();
    let mut bytes = 0usize;
    for _ in 0..runs {
        let t = Instant::now();
        bytes = if let Some(threads) = own_threads {
            surgforge_ct::nifti::parallel_inflate::inflate_gzip_bytes(&blob, threads)
                .map(|out| out.len())
                .map_err(|e| e.to_string())
        } else if inflate_only {
            use std::io::Read;
            let mut out = Vec::with_capacity(blob.len() * 2);
            flate2::read::MultiGzDecoder::new(&blob[..])
                .read_to_end(&mut out)
                .map(|_| out.len())
                .map_err(|e| e.to_string())
        } else if labels_ras {
            use surgforge_ct::orient::{reorient_owned, reorientation_to_ras};
            surgforge_ct::stage::read_label_map(Path::new(path))
                .map(|v| {
                    let r = reorientation_to_ras(&v.affine);
                    reorient_owned(v, r).data.len()
                })
                .map_err(|e| e.to_string())
        } else if labels {
            surgforge_ct::stage::read_label_map(Path::new(path)).map(|v| v.data.len()).map_err(|e| e.to_string())
        } else if inspect {
            surgforge_ct::inspect::inspect_nifti(Path::new(path))
                .map(|r| std::hint::black_box(r).values.finite as usize)
                .map_err(|e| e.to_string())
        } else if streaming || two_threads {
            use surgforge_ct::nifti::Inflate;
            let how = if streaming { Inflate::Streaming } else { Inflate::TwoThreads };
            surgforge_ct::nifti::read_hu_with(Path::new(path), how).map(|v| v.data.len() * 2).map_err(|e| e.to_string())
        } else if raw {
            surgforge_ct::nifti::read(Path::new(path)).map(|i| i.data.len()).map_err(|e| e.to_string())
        } else {
            surgforge_ct::nifti::read_hu(Path::new(path)).map(|v| v.data.len() * 2).map_err(|e| e.to_string())
        }
        .unwrap_or_else(|e| {
            eprintln!("{e}");
            std::process::exit(1);
        });
        times.push(t.elapsed().as_secs_f64());
    }
    let cpu = cpu_seconds().zip(cpu_before).map(|(a, b)| (a - b) / runs as f64);
    times.sort_by(f64::total_cmp);
    let peak = peak_rss_bytes();
    println!(
        "{}",
        serde_json::json!({
            "file": path, "raw": raw, "streaming": streaming, "two_threads": two_threads, "labels": labels, "labels_ras": labels_ras, "inspect": inspect, "runs": runs,
            "median_s": times[times.len() / 2], "min_s": times[0], "max_s": times[times.len() - 1],
            "decoded_bytes": bytes, "peak_rss_bytes": peak, "rss_before_bytes": baseline,
            "peak_over_decoded": peak.map(|p| p as f64 / bytes as f64),
            "cpu_s_per_run": cpu,
        })
    );
}
