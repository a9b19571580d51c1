//! Prints a MAT v5 file as parsed by `surgforge_guidance::mat` (JSON), or with `--study` the study
//! recording made from it.
//!
//!     cargo run -p surgforge-guidance --example mat_dump -- FILE.mat [--study]

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(path) = args.first() else {
        eprintln!("usage: mat_dump FILE.mat [--study]");
        return std::process::ExitCode::from(2);
    };
    let path = std::path::Path::new(path);
    let json = if args.iter().any(|a| a == "--study") {
        surgforge_guidance::read_study(path)
            .map_err(|e| e.to_string())
            .and_then(|r| serde_json::to_string_pretty(&r).map_err(|e| e.to_string()))
    } else {
        surgforge_guidance::mat::read_mat(path)
            .map_err(|e| e.to_string())
            .and_then(|m| serde_json::to_string_pretty(&m).map_err(|e| e.to_string()))
    };
    match json {
        Ok(j) => {
            println!("{j}");
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
