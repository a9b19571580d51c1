//! A stage added the way docs/architecture.md ("Adding a stage") says: one `stage.rs` (the module
//! below) and one adapter line. It runs, is keyed, cached, and shown by status like the built-in ones.

use pipeline::manifest::Manifest;
use pipeline::progress::Reporter;
use pipeline::runner::{RunOptions, run};
use pipeline::stages::{Adapter, PatientStage};

/// The whole of the toy crate's `src/stage.rs`.
mod stage {
    use serde::{Deserialize, Serialize};
    use std::path::{Path, PathBuf};
    use surgforge_contract::{FileError, Metrics, Patient, Stage, Upstream};

    pub const NAME: &str = "bytecount";
    pub const VERSION: u32 = 1;

    /// `[stages.bytecount]`.
    #[derive(Debug, Clone, Serialize, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    pub struct Params {
        /// What the byte count is multiplied by (a dimensionless factor).
        pub factor: u64,
    }

    impl Default for Params {
        fn default() -> Self {
            Params { factor: 1 }
        }
    }

    pub struct ByteCount;

    impl Stage for ByteCount {
        const NAME: &'static str = NAME;
        const VERSION: u32 = VERSION;
        const DEPS: &'static [&'static str] = &[];
        type Params = Params;
        type Inputs = PathBuf;
        type Error = FileError;

        fn check(params: &Params) -> Result<(), String> {
            if params.factor == 0 { Err("factor must be at least 1".into()) } else { Ok(()) }
        }

        fn input_files(patient: &Patient, _params: &Params) -> Vec<(String, PathBuf)> {
            vec![("ct".into(), patient.ct.to_path_buf())]
        }

        fn inputs(patient: &Patient, _params: &Params, _upstream: &Upstream) -> Result<PathBuf, FileError> {
            Ok(patient.ct.to_path_buf())
        }

        fn run(ct: &PathBuf, params: &Params, out_dir: &Path) -> Result<Metrics, FileError> {
            let bytes = std::fs::metadata(ct).map_err(|e| FileError::new(ct, e))?.len();
            let out = out_dir.join("count.txt");
            std::fs::write(&out, (bytes * params.factor).to_string()).map_err(|e| FileError::new(&out, e))?;
            Ok(serde_json::json!({ "bytes": bytes }))
        }
    }
}

fn manifest(dir: &std::path::Path, factor: u64) -> Manifest {
    let ct =
        std::fs::canonicalize(concat!(env!("CARGO_MANIFEST_DIR"), "/../sample-data/kits23/case_00000/imaging.nii.gz"))
            .unwrap();
    let text = format!(
        "[dataset]\nname = \"toy\"\nversion = \"0.1.0\"\nout = \"out\"\n\n[labels]\nkidney = 1\n\n\
         [[patients]]\nid = \"p1\"\nct = {ct:?}\n"
    );
    let path = dir.join("manifest.toml");
    std::fs::write(&path, text).unwrap();
    let mut m = Manifest::load(&path).unwrap();
    // What `[stages.bytecount]` would hold once the manifest's list of stage tables names it.
    let mut table = toml::Table::new();
    table.insert("factor".into(), toml::Value::Integer(factor as i64));
    m.stages.insert(stage::NAME.into(), table);
    m
}

#[test]
fn a_toy_stage_runs_through_the_one_adapter() {
    // The one adapter line.
    let stages: Vec<&'static dyn PatientStage> = vec![&Adapter::<stage::ByteCount>::STAGE];
    let dir = tempfile::tempdir().unwrap();
    let m = manifest(dir.path(), 3);
    let patients: Vec<_> = m.patients.iter().collect();
    let opts = RunOptions { stages: stages.clone(), jobs: 1, force: false, keep_going: false, wait: false };
    let quiet = || Reporter::new(true, 1);
    let first = run(&m, &patients, &opts, &quiet());
    assert!(first.failures.is_empty(), "{:?}", first.failures);
    assert_eq!((first.ran, first.cached), (1, 0));
    let result = m.out.join("work/p1/bytecount");
    let size = std::fs::metadata(&m.patients[0].ct).unwrap().len();
    assert_eq!(std::fs::read_to_string(result.join("count.txt")).unwrap(), (3 * size).to_string());
    let record: serde_json::Value =
        serde_json::from_slice(&std::fs::read(result.join("record.json")).unwrap()).unwrap();
    assert_eq!(record["metrics"]["bytes"], size);
    assert_eq!(record["params"]["factor"], 3);

    // Unchanged: cached. Status says fresh.
    let again = run(&m, &patients, &opts, &quiet());
    assert_eq!((again.ran, again.cached), (0, 1));
    let (rows, _) = pipeline::cli::status::status(&m, &patients, &stages);
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0].state, "fresh");

    // A parameter change makes it stale, naming the parameter, and reruns it.
    let m = manifest(dir.path(), 5);
    let patients: Vec<_> = m.patients.iter().collect();
    let (rows, _) = pipeline::cli::status::status(&m, &patients, &stages);
    assert_eq!(rows[0].state, "stale");
    assert!(rows[0].reasons[0].contains("parameter factor"), "{:?}", rows[0].reasons);
    let third = run(&m, &patients, &opts, &quiet());
    assert_eq!((third.ran, third.cached), (1, 0));

    // Its check is the manifest's check.
    let bad = manifest(dir.path(), 0);
    let e = stages[0].params(&bad, &bad.patients[0]).unwrap_err();
    assert!(e.contains("factor must be at least 1"), "{e}");
}
