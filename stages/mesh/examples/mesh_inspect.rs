//! Prints `inspect_mesh` of each file given, as one JSON object keyed by the path (what
//! `pipeline inspect FILE --json` prints for a mesh); exits 1 with the error on the first bad file.
//!
//!     cargo run -q -p surgforge-mesh --example mesh_inspect -- FILE...

use std::collections::BTreeMap;
use std::path::PathBuf;

use surgforge_mesh::inspect_mesh;

fn main() {
    let mut out = BTreeMap::new();
    for arg in std::env::args_os().skip(1) {
        let path = PathBuf::from(arg);
        match inspect_mesh(&path) {
            Ok(info) => {
                out.insert(path.display().to_string(), info);
            }
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(1);
            }
        }
    }
    match serde_json::to_string_pretty(&out) {
        Ok(s) => println!("{s}"),
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    }
}
