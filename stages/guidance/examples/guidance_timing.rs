//! Same-session timing against the Python peers (`bench/peers/guidance_peer.py`).
//!
//!     guidance_timing write-samples OUT.npy N SEED       synthetic guided demonstrations, n × 9 float64
//!     guidance_timing fit SAMPLES.npy K [N_INIT]          fit, print JSON (seconds, iterations, mean LL)
//!     guidance_timing select SAMPLES.npy LO HI SUBSAMPLE  BIC sweep, print JSON
//!     guidance_timing gmr MODEL.json QUERIES.npy OUT.npy  batch GMR (inputs 0..6 → 6..9), print JSON
//!
//! `.npy` files: version 1.0, little-endian float64, C order, 2-D.

use std::time::Instant;

fn read_npy(path: &str) -> (Vec<f64>, usize, usize) {
    let b = std::fs::read(path).expect("read npy");
    assert!(b.starts_with(b"\x93NUMPY"), "not npy");
    let hl = u16::from_le_bytes([b[8], b[9]]) as usize;
    let header = std::str::from_utf8(&b[10..10 + hl]).expect("header");
    assert!(header.contains("'<f8'") && header.contains("'fortran_order': False"), "need <f8 C order: {header}");
    let shape = &header[header.find("'shape': (").expect("shape") + 10..];
    let shape = &shape[..shape.find(')').expect("shape end")];
    let dims: Vec<usize> =
        shape.split(',').filter(|s| !s.trim().is_empty()).map(|s| s.trim().parse().expect("dim")).collect();
    let data: Vec<f64> = b[10 + hl..].chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8"))).collect();
    (data, dims[0], dims.get(1).copied().unwrap_or(1))
}

fn write_npy(path: &str, data: &[f64], rows: usize, cols: usize) {
    let mut h = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(' ');
    }
    h.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    out.extend_from_slice(h.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    std::fs::write(path, out).expect("write npy");
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    match a.get(1).map(String::as_str) {
        Some("write-samples") => {
            let n: usize = a[3].parse().expect("n");
            let seed: u64 = a[4].parse().expect("seed");
            let x = surgforge_guidance::synthetic::guided_demonstration(n, &Default::default(), seed);
            write_npy(&a[2], &x, n, 9);
        }
        Some("fit") => {
            let (x, n, d) = read_npy(&a[2]);
            let k: usize = a[3].parse().expect("k");
            let n_init: usize = a.get(4).map_or(1, |s| s.parse().expect("n_init"));
            let p = surgforge_guidance::FitParams { n_components: k, n_init, ..Default::default() };
            let t = Instant::now();
            let f = surgforge_guidance::fit(&x, d, &p).expect("fit");
            let s = t.elapsed().as_secs_f64();
            println!(
                "{}",
                serde_json::json!({"impl": "surgforge", "n": n, "d": d, "k": k, "seconds": s,
                    "iterations": f.stats.iterations, "converged": f.stats.converged,
                    "mean_log_likelihood": f.stats.log_likelihood, "bic": f.stats.bic,
                    "threads": rayon::current_num_threads()})
            );
        }
        Some("select") => {
            let (x, n, d) = read_npy(&a[2]);
            let p = surgforge_guidance::SelectParams {
                min_components: a[3].parse().expect("lo"),
                max_components: a[4].parse().expect("hi"),
                subsample: Some(a[5].parse().expect("subsample")),
                ..Default::default()
            };
            let t = Instant::now();
            let sel = surgforge_guidance::select(&x, d, &p).expect("select");
            let s = t.elapsed().as_secs_f64();
            if let Some(svg) = a.get(6) {
                surgforge_guidance::select::write_curve_svg(std::path::Path::new(svg), &sel).expect("svg");
            }
            println!(
                "{}",
                serde_json::json!({"impl": "surgforge-select", "n": n, "subsample": sel.n_samples, "seconds": s,
                    "chosen": sel.chosen, "best_aic": sel.best_aic,
                    "iterations": sel.curve.iter().map(|c| c.iterations).collect::<Vec<_>>()})
            );
        }
        Some("fit-model") => {
            // fit-model SAMPLES.npy K OUT.json: fit and write the model file
            let (x, _, d) = read_npy(&a[2]);
            let p = surgforge_guidance::FitParams { n_components: a[3].parse().expect("k"), ..Default::default() };
            let f = surgforge_guidance::fit(&x, d, &p).expect("fit");
            let m = surgforge_guidance::ModelFile::from_fit(&f, &p, &surgforge_guidance::TUPLE_NAMES, "mm");
            surgforge_guidance::write_model(std::path::Path::new(&a[4]), &m).expect("write");
        }
        Some("gmr") => {
            let m = surgforge_guidance::read_model(std::path::Path::new(&a[2])).expect("model");
            let r = surgforge_guidance::Regression::new(&m.gmm().expect("gmm"), &[0, 1, 2, 3, 4, 5], &[6, 7, 8])
                .expect("gmr");
            let (q, n, _) = read_npy(&a[3]);
            let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
            let mut batch = Vec::new();
            let mut y = Vec::new();
            for _ in 0..5 {
                let t = Instant::now();
                y = one.install(|| r.predict_batch(&q)).expect("batch");
                batch.push(t.elapsed().as_secs_f64());
            }
            let t = Instant::now();
            let yp = r.predict_batch(&q).expect("batch");
            let parallel = t.elapsed().as_secs_f64();
            assert_eq!(y, yp);
            let mut single = Vec::new();
            for row in q.chunks_exact(6).take(20_000) {
                let t = Instant::now();
                std::hint::black_box(r.predict(std::hint::black_box(row)).expect("one"));
                single.push(t.elapsed().as_secs_f64());
            }
            let med = |v: &mut Vec<f64>| {
                v.sort_by(f64::total_cmp);
                v[v.len() / 2]
            };
            write_npy(&a[4], &y, n, 3);
            let b = med(&mut batch);
            println!(
                "{}",
                serde_json::json!({"impl": "surgforge-gmr", "queries": n, "batch_seconds_median_one_thread": b,
                    "predictions_per_second_one_thread": n as f64 / b, "batch_seconds_all_threads": parallel,
                    "single_query_seconds_median": med(&mut single)})
            );
        }
        _ => eprintln!("usage: see the file's documentation"),
    }
}
