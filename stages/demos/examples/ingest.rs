//! Ingest one recording and write its episodes (`ingest_to_dir`: PNG encoding overlaps the reading):
//!
//!     ingest BAG OUTDIR [--params PARAMS.json]   episodes to OUTDIR/<id>/, a JSON summary on stdout
//!     ingest --inspect BAG                       the bag's BagSummary as JSON
//!
//! Exit 1 with one line on stderr when the recording cannot be ingested.

use std::path::PathBuf;
use std::process::ExitCode;

use surgforge_demos::{DemoParams, ingest_to_dir, inspect_bag};

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("--inspect") {
        let path = args.get(1).ok_or("usage: ingest --inspect BAG")?;
        let s = inspect_bag(&PathBuf::from(path)).map_err(|e| e.to_string())?;
        println!("{}", serde_json::to_string_pretty(&s).map_err(|e| e.to_string())?);
        return Ok(());
    }
    let mut positional = Vec::new();
    let mut params = DemoParams::default();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if a == "--params" {
            let p = it.next().ok_or("--params needs a file")?;
            let text = std::fs::read_to_string(p).map_err(|e| format!("{p}: {e}"))?;
            params = serde_json::from_str(&text).map_err(|e| format!("{p}: {e}"))?;
        } else {
            positional.push(PathBuf::from(a));
        }
    }
    let [bag, out] = positional.as_slice() else {
        return Err("usage: ingest BAG OUTDIR [--params PARAMS.json]".into());
    };
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let episodes = ingest_to_dir(bag, &params, out).map_err(|e| e.to_string())?;
    let mut summary = Vec::new();
    for ep in &episodes {
        summary.push(serde_json::json!({
            "id": ep.id,
            "dir": ep.dir,
            "frames": ep.timestamps_ns.len(),
            "timestamps_ns": ep.timestamps_ns,
            "findings": ep.report.findings,
            "drops": ep.report.drops,
        }));
    }
    println!("{}", serde_json::json!({ "episodes": summary }));
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ingest: {e}");
            ExitCode::FAILURE
        }
    }
}
