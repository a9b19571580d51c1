//! Fit on study-size synthetic demonstrations (327,043 × 9, N = 20; `GUIDANCE_BENCH_N` overrides the
//! size), GMR batch (one thread, 100,000 queries) and one query. Python peers:
//! `benches/guidance_peer.py` (see the crate README for same-session ratios).

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use surgforge_guidance::synthetic::{GuidanceRule, guided_demonstration};
use surgforge_guidance::{FitParams, Regression, fit};

fn benches(c: &mut Criterion) {
    let n: usize = std::env::var("GUIDANCE_BENCH_N").ok().and_then(|s| s.parse().ok()).unwrap_or(327_043);
    let x = guided_demonstration(n, &GuidanceRule::default(), 1);
    let p = FitParams::default();
    let mut g = c.benchmark_group("guidance");
    g.sample_size(10);
    g.bench_function(format!("fit_n{n}_k20"), |b| b.iter(|| fit(black_box(&x), 9, &p).expect("fit")));
    let small = guided_demonstration(20_000, &GuidanceRule::default(), 2);
    let model = fit(&small, 9, &p).expect("fit").gmm;
    let r = Regression::new(&model, &[0, 1, 2, 3, 4, 5], &[6, 7, 8]).expect("gmr");
    let queries: Vec<f64> = guided_demonstration(100_000, &GuidanceRule::default(), 3)
        .chunks_exact(9)
        .flat_map(|row| row[..6].to_vec())
        .collect();
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    g.sample_size(20);
    g.bench_function("gmr_batch_100k_one_thread", |b| {
        b.iter(|| one.install(|| r.predict_batch(black_box(&queries)).expect("batch")))
    });
    g.bench_function("gmr_one_query", |b| b.iter(|| r.predict(black_box(&queries[..6])).expect("one")));
    g.finish();
}

criterion_group!(guidance, benches);
criterion_main!(guidance);
