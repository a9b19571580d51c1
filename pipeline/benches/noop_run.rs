//! A no-op `pipeline run` (everything up to date) over manifests of 50 to 500 tiny phantom patients:
//! what a user pays to learn that nothing changed. Prints the median of 7 runs per size.
//!
//!     cargo bench -p pipeline --bench noop_run

use std::path::Path;
use std::process::Command;
use std::time::Instant;

fn make_patients(dir: &Path, n: usize) {
    let params = surgforge_ct::phantom::PhantomParams {
        shape: [8, 8, 4],
        spacing: [40.0, 40.0, 60.0],
        seed: 0,
        cyst: false,
        noise_hu: 20.0,
    };
    pipeline::cli::synth::synth_ct(&dir.join("data"), n, 0, &params).expect("write phantoms");
    let manifest = "[dataset]\nname = \"bench\"\nversion = \"0.1.0\"\nout = \"out\"\n[labels]\nkidney = 1\ntumor = 2\n\
                    [[patient_sets]]\nglob = \"data/case_*/imaging.nii.gz\"\nlabels = \"{dir}/segmentation.nii.gz\"\n";
    std::fs::write(dir.join("m.toml"), manifest).expect("write manifest");
}

fn run(dir: &Path) -> f64 {
    let t = Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_pipeline"))
        .args(["run", "--manifest"])
        .arg(dir.join("m.toml"))
        .output()
        .expect("run pipeline");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    t.elapsed().as_secs_f64()
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return; // `cargo bench -- --list` and `cargo test --benches` probe this
    }
    println!("{:>9} {:>12} {:>12} {:>14}", "patients", "first run s", "no-op med s", "no-op ms/pt");
    for n in [50, 100, 250, 500] {
        let dir = tempfile::tempdir().expect("temp dir");
        make_patients(dir.path(), n);
        let first = run(dir.path());
        let mut times: Vec<f64> = (0..7).map(|_| run(dir.path())).collect();
        times.sort_by(f64::total_cmp);
        let median = times[times.len() / 2];
        println!("{n:>9} {first:>12.3} {median:>12.4} {:>14.3}", median * 1000.0 / n as f64);
    }
}
