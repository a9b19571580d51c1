//! What a manifest of many patients costs outside the stages themselves, as a function of the
//! patient count (100 to 2,000 tiny phantom patients of 48 × 40 × 16 voxels, one small synthetic demonstration each):
//!
//! - `submit --dry-run` on a store where nothing is built yet: planning every patient and writing
//!   the job array's scripts (what `pipeline submit` does before `sbatch`);
//! - `submit` for real, when a Slurm controller answers `sinfo` (the jobs are cancelled at once);
//! - `status` when everything is up to date;
//! - the peak memory (max RSS, from `/usr/bin/time`) of `pipeline dataset --force`, which should not
//!   grow with the patient count: shards are written one at a time.
//!
//! Medians of 5 runs, process start included.
//!
//!     cargo bench -p pipeline --bench scale            # SCALE_SIZES=100,500 to choose the sizes

use std::path::Path;
use std::process::Command;
use std::time::Instant;

fn make_patients(dir: &Path, n: usize) {
    let params = surgforge_ct::phantom::PhantomParams {
        shape: [48, 40, 16],
        spacing: [4.0, 4.0, 6.0],
        seed: 0,
        cyst: false,
        noise_hu: 20.0,
    };
    pipeline::cli::synth::synth_ct(&dir.join("data"), n, 0, &params).expect("write phantoms");
    for (file, out) in [("m.toml", "out"), ("fresh.toml", "out-fresh")] {
        let manifest = format!(
            "[dataset]\nname = \"bench\"\nversion = \"0.1.0\"\nout = \"{out}\"\n[labels]\nkidney = 1\ntumor = 2\n\
             [stages.expert]\nwidth = 16\nheight = 16\ncut_speed_mm_s = 400.0\nmove_speed_mm_s = 800.0\nhold_s = 0.05\n\
             [[patient_sets]]\nglob = \"data/case_*/imaging.nii.gz\"\nlabels = \"{{dir}}/segmentation.nii.gz\"\n\
             demos = {{ synthetic = {{ episodes = 1, seed = 0 }} }}\n"
        );
        std::fs::write(dir.join(file), manifest).expect("write manifest");
    }
}

fn pipeline(args: &[&str], manifest: &Path) -> (f64, String) {
    let t = Instant::now();
    let out =
        Command::new(env!("CARGO_BIN_EXE_pipeline")).args(args).arg("--manifest").arg(manifest).output().expect("run");
    // `status` exits 1 when a patient failed (the few phantoms the scene stage rejects).
    assert!(out.status.code().is_some_and(|c| c <= 1), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    (t.elapsed().as_secs_f64(), String::from_utf8_lossy(&out.stdout).into_owned())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Max RSS in MiB of `pipeline dataset --force`, by /usr/bin/time.
fn dataset_rss(manifest: &Path) -> Option<f64> {
    let out = Command::new("/usr/bin/time")
        .args(["-f", "maxrss_kb=%M", env!("CARGO_BIN_EXE_pipeline"), "dataset", "--force", "--manifest"])
        .arg(manifest)
        .output()
        .ok()?;
    assert!(out.status.code().is_some_and(|c| c <= 1), "{}", String::from_utf8_lossy(&out.stderr));
    let err = String::from_utf8_lossy(&out.stderr);
    let kb: f64 = err.lines().find_map(|l| l.strip_prefix("maxrss_kb="))?.trim().parse().ok()?;
    Some(kb / 1024.0)
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return; // `cargo bench -- --list` and `cargo test --benches` probe this
    }
    let sizes: Vec<usize> = std::env::var("SCALE_SIZES")
        .unwrap_or_else(|_| "100,500,1000,2000".into())
        .split(',')
        .map(|s| s.trim().parse().expect("SCALE_SIZES: numbers"))
        .collect();
    let slurm = Command::new("sinfo").arg("-h").output().is_ok_and(|o| o.status.success());
    println!(
        "{:>8} {:>10} {:>14} {:>12} {:>12} {:>14} {:>10}",
        "patients", "build s", "submit-dry s", "submit s", "status s", "dataset RSS MiB", "episodes"
    );
    for n in sizes {
        let dir = tempfile::tempdir().expect("temp dir");
        make_patients(dir.path(), n);
        let m = dir.path().join("m.toml");
        let fresh = dir.path().join("fresh.toml");
        // A few coarse phantoms have a tumour that does not touch the kidney: their scene stage fails
        // and the dataset leaves them out.
        let t = Instant::now();
        let built = Command::new(env!("CARGO_BIN_EXE_pipeline"))
            .args(["run", "--keep-going", "--manifest"])
            .arg(&m)
            .output()
            .expect("run");
        assert!(built.status.code().is_some_and(|c| c <= 1), "{}", String::from_utf8_lossy(&built.stderr));
        let build = t.elapsed().as_secs_f64();
        let dry = median((0..5).map(|_| pipeline(&["submit", "--dry-run"], &fresh).0).collect());
        let submit = if slurm {
            let (t, out) = pipeline(&["submit", "--json"], &fresh);
            let v: serde_json::Value = serde_json::from_str(&out).expect("submit --json");
            for key in ["array_job", "dataset_job"] {
                if let Some(id) = v["submission"][key].as_str() {
                    let _ = Command::new("scancel").arg(id).status();
                }
            }
            let _ = std::fs::remove_dir_all(dir.path().join("out-fresh/slurm"));
            format!("{t:.3}")
        } else {
            "(no slurm)".to_string()
        };
        let status = median((0..5).map(|_| pipeline(&["status"], &m).0).collect());
        let rss = dataset_rss(&m).map_or("(no time)".to_string(), |r| format!("{r:.1}"));
        let ds: serde_json::Value = serde_json::from_slice(
            &std::fs::read(dir.path().join("out/dataset/0.1.0/dataset.json")).expect("dataset.json"),
        )
        .expect("dataset.json");
        let episodes = ds["episodes"].as_array().map_or(0, Vec::len);
        println!("{n:>8} {build:>10.2} {dry:>14.3} {submit:>12} {status:>12.3} {rss:>14} {episodes:>10}");
    }
}
