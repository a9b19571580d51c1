//! Loading the peers' 512×512×256 int16 CT (`bench_01_nifti_load.py` makes it under `$PEERS_DIR`,
//! default `/tmp/peers`) as .nii.gz and .nii: [`nifti::read_hu`] (two-thread inflate into the volume),
//! [`nifti::read_hu_streaming`] (inflate on one thread, convert on the other), [`nifti::read`] (the
//! stored bytes), and inflate alone of the file held in memory: flate2's zlib-rs backend on one
//! thread, our decoder on one and two threads. Compare with nibabel in the same session with
//! `benches/compare_nibabel.py` (see stages/ct/README.md).

use criterion::{Criterion, criterion_group, criterion_main};
use std::io::Read;
use std::path::PathBuf;
use std::time::Duration;
use surgforge_ct::nifti;

fn peers_file(rel: &str) -> Option<PathBuf> {
    let dir = std::env::var_os("PEERS_DIR").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("/tmp/peers"));
    let p = dir.join("data").join(rel);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("skipping: {} is missing (run bench_01_nifti_load.py or common.py from the peers)", p.display());
        None
    }
}

fn load(c: &mut Criterion) {
    let mut g = c.benchmark_group("nifti_load_512x512x256_i16");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(6));
    if let Some(gz) = peers_file("gz/ct.nii.gz") {
        g.bench_function("read_hu nii.gz", |b| b.iter(|| nifti::read_hu(&gz).unwrap()));
        g.bench_function("read_hu_streaming nii.gz", |b| b.iter(|| nifti::read_hu_streaming(&gz).unwrap()));
        g.bench_function("read nii.gz", |b| b.iter(|| nifti::read(&gz).unwrap()));
        let blob = std::fs::read(&gz).unwrap();
        g.bench_function("zlib-rs inflate only (in memory, 1 thread)", |b| {
            b.iter(|| {
                let mut out = Vec::with_capacity(blob.len() * 2);
                flate2::read::MultiGzDecoder::new(&blob[..]).read_to_end(&mut out).unwrap();
                out
            })
        });
        for threads in [1, 2] {
            g.bench_function(format!("own inflate only (in memory, {threads} thread)"), |b| {
                b.iter(|| nifti::parallel_inflate::inflate_gzip_bytes(&blob, threads).unwrap())
            });
        }
    }
    if let Some(nii) = peers_file("nii/ct.nii") {
        g.bench_function("read_hu nii", |b| b.iter(|| nifti::read_hu(&nii).unwrap()));
        g.bench_function("read nii", |b| b.iter(|| nifti::read(&nii).unwrap()));
    }
    g.finish();
}

criterion_group!(benches, load);
criterion_main!(benches);
