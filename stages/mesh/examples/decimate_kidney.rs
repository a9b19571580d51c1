//! Same-session decimation timing against the peers (see `benches/peers_same_session.py`).
//!
//!     decimate_kidney prepare DIR      # the phantom's raw kidney MC mesh → DIR/raw.ply
//!     decimate_kidney time FILE RUNS   # decimate FILE to 10 % RUNS times; prints the wall ms of
//!                                      # each run as JSON and writes FILE's stem + `_dec.ply`
//!
//! Run in release (`cargo run --release --example decimate_kidney`); the dev profile does not
//! optimise this crate.

use std::path::{Path, PathBuf};
use std::time::Instant;

#[path = "support/cpu_time.rs"]
mod cpu_time;
use cpu_time::process_cpu_ns;

use surgforge_mesh::cleanup::topology;
use surgforge_mesh::{MeshFormat, crop_label, decimate, marching_cubes, phantom, read_mesh, write_mesh};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.as_slice() {
        [cmd, dir] if cmd == "prepare" => {
            let labels = phantom::kidney_phantom();
            let mask = crop_label(&labels, 1).ok_or("no kidney in the phantom")?;
            let raw = marching_cubes::marching_cubes(&mask, 0.0);
            std::fs::create_dir_all(dir)?;
            write_mesh(&Path::new(dir).join("raw.ply"), &raw, MeshFormat::Ply)?;
            eprintln!("{} triangles", raw.triangles.len());
        }
        [cmd, file, runs] if cmd == "time" => {
            let raw = read_mesh(Path::new(file))?;
            let runs: usize = runs.parse()?;
            let mut ms = Vec::new();
            let mut cpu_ms = Vec::new();
            let mut out = raw.clone();
            for _ in 0..runs {
                let mut m = raw.clone();
                let (t, c) = (Instant::now(), process_cpu_ns());
                decimate::decimate(&mut m, 0.1, None);
                ms.push(t.elapsed().as_secs_f64() * 1e3);
                cpu_ms.push((process_cpu_ns() - c) as f64 / 1e6);
                out = m;
            }
            let t = topology(&out);
            let path = PathBuf::from(file).with_file_name(format!(
                "{}_dec.ply",
                Path::new(file).file_stem().and_then(|s| s.to_str()).unwrap_or("mesh")
            ));
            write_mesh(&path, &out, MeshFormat::Ply)?;
            println!(
                "{{\"ms\": {ms:?}, \"cpu_ms\": {cpu_ms:?}, \"triangles\": {}, \"closed_manifold\": {}, \"genus\": {}}}",
                out.triangles.len(),
                t.is_closed_manifold(),
                t.genus()
            );
        }
        _ => return Err("usage: decimate_kidney prepare DIR | time FILE RUNS".into()),
    }
    Ok(())
}
