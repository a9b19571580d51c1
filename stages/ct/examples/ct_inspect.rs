//! Prints the inspect report of a NIfTI file or a DICOM series folder as JSON.
//!
//!     cargo run -q --release -p surgforge-ct --example ct_inspect -- FILE_OR_DIR [--hu-nifti OUT.nii]
//!
//! `--hu-nifti OUT` also writes the HU volume the reader makes (before any reorientation) as NIfTI, so
//! tests can compare voxels with other tools. Exits 1 with one line on stderr naming the file and the
//! problem when it cannot be read.

use std::path::Path;
use surgforge_ct::{dicom, inspect, nifti};

fn run(path: &Path, hu_out: Option<&Path>) -> Result<String, String> {
    let json = |v: Result<String, serde_json::Error>| v.map_err(|e| format!("cannot serialize the report: {e}"));
    if path.is_dir() {
        let series = dicom::read_series(path).map_err(|e| e.to_string())?;
        if let Some(out) = hu_out {
            nifti::write(out, &series.volume).map_err(|e| e.to_string())?;
        }
        json(serde_json::to_string_pretty(&series.report))
    } else {
        let report = inspect::inspect_nifti(path).map_err(|e| e.to_string())?;
        if let Some(out) = hu_out {
            let volume = nifti::read_hu(path).map_err(|e| e.to_string())?;
            nifti::write(out, &volume).map_err(|e| e.to_string())?;
        }
        json(serde_json::to_string_pretty(&report))
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (path, hu_out) = match args.as_slice() {
        [p] => (p, None),
        [p, flag, out] if flag == "--hu-nifti" => (p, Some(Path::new(out))),
        _ => {
            eprintln!("usage: ct_inspect FILE.nii[.gz] | FILE.hdr | DICOM_DIR [--hu-nifti OUT.nii]");
            std::process::exit(2);
        }
    };
    match run(Path::new(path), hu_out) {
        Ok(text) => println!("{text}"),
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    }
}
