//! Helpers for the end-to-end tests of the `pipeline` binary (the tests are in `tests/`).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ sits in the repository").to_path_buf()
}

/// The `pipeline` binary of this build profile, made sure of once per test process with
/// `cargo test --workspace --no-run`: the same build `cargo test --workspace` makes (it builds the
/// binary for pipeline's own integration tests), so under it this is a no-op, where a
/// `cargo build -p pipeline` would rebuild dependencies under other unified features.
pub fn pipeline_bin() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        let exe = std::env::current_exe().expect("test executable path");
        // target/<profile>/deps/<test> → target/<profile>
        let profile_dir = exe.parent().and_then(Path::parent).expect("target/<profile>/deps").to_path_buf();
        let release = profile_dir.file_name().is_some_and(|n| n == "release");
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.args(["test", "-q", "--workspace", "--no-run"]).current_dir(repo());
        if release {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("run cargo test --no-run");
        assert!(status.success(), "cargo test --workspace --no-run failed");
        let bin = profile_dir.join("pipeline");
        assert!(bin.exists(), "{} was not built", bin.display());
        bin
    })
}

/// Runs `pipeline` with `args`.
pub fn pipeline(args: &[&str]) -> Output {
    Command::new(pipeline_bin()).args(args).output().expect("run pipeline")
}

/// The names in `dir` that a commit leaves behind when it is interrupted (`.tmp-`, `.old-`).
pub fn leftovers(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-") || n.contains(".old-"))
        .collect()
}

pub fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// The JSON events a `--json` run printed.
pub fn events(o: &Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&o.stdout).lines().filter_map(|l| serde_json::from_str(l).ok()).collect()
}

/// (patient, stage) of every event of `kind`, sorted.
pub fn of_kind(events: &[serde_json::Value], kind: &str) -> Vec<(String, String)> {
    let mut v: Vec<_> = events
        .iter()
        .filter(|e| e["event"] == kind && e["patient"].is_string())
        .map(|e| (e["patient"].as_str().unwrap_or("").to_string(), e["stage"].as_str().unwrap_or("").to_string()))
        .collect();
    v.sort();
    v
}

/// A scratch copy of the sample patients and a manifest over them, in a temporary directory.
pub struct Sandbox {
    pub dir: tempfile::TempDir,
}

impl Sandbox {
    /// Copies sample-data/kits23 and writes `manifest.toml` with `stage_ct` as its `[stages.ct]` body.
    pub fn new(stage_ct: &str) -> Sandbox {
        let dir = tempfile::tempdir().expect("temp dir");
        let data = dir.path().join("data");
        for entry in std::fs::read_dir(repo().join("sample-data/kits23")).expect("sample-data") {
            let case = entry.expect("entry").path();
            let to = data.join(case.file_name().expect("name"));
            std::fs::create_dir_all(&to).expect("mkdir");
            for f in ["imaging.nii.gz", "segmentation.nii.gz"] {
                std::fs::copy(case.join(f), to.join(f)).expect("copy sample case");
            }
        }
        let sb = Sandbox { dir };
        sb.write_manifest(stage_ct);
        sb
    }

    pub fn write_manifest(&self, stage_ct: &str) {
        self.write_manifest_with(stage_ct, "");
    }

    /// Writes the manifest with `stage_ct` and `stage_mesh` as the bodies of `[stages.ct]` and `[stages.mesh]`.
    pub fn write_manifest_with(&self, stage_ct: &str, stage_mesh: &str) {
        let m = format!(
            "[dataset]\nname = \"t\"\nversion = \"0.1.0\"\nout = \"out\"\n\n[labels]\nkidney = 1\ntumor = 2\ncyst = 3\n\n\
             [stages.ct]\n{stage_ct}\n\n[stages.mesh]\n{stage_mesh}\n\n[[patient_sets]]\nglob = \"data/case_*/imaging.nii.gz\"\nid_from = \"{{parent}}\"\n\
             labels = \"{{dir}}/segmentation.nii.gz\"\n"
        );
        std::fs::write(self.manifest(), m).expect("write manifest");
    }

    pub fn manifest(&self) -> PathBuf {
        self.dir.path().join("manifest.toml")
    }

    pub fn m(&self) -> String {
        self.manifest().to_string_lossy().into_owned()
    }

    pub fn case(&self, id: &str) -> PathBuf {
        self.dir.path().join("data").join(id)
    }

    pub fn work(&self, patient: &str, stage: &str) -> PathBuf {
        self.dir.path().join("out/work").join(patient).join(stage)
    }
}
