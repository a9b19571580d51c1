//! `pipeline init --kits DIR`: a manifest over a folder of KiTS-style cases
//! (`case_NNNNN/imaging.nii.gz` with `segmentation.nii.gz` beside it when labelled), in the KiTS23
//! layout (`DIR/dataset/case_*`), the KiTS19 layout (`DIR/data/case_*`) or flat (`DIR/case_*`, as
//! `pipeline synth-ct` writes). One `[[patient_sets]]` entry carries the glob, the labels, what to do
//! with unlabelled cases and the synthetic demonstrations of every case.

use crate::manifest::Manifest;
use std::path::{Component, Path, PathBuf};
use std::process::ExitCode;

/// What `init` is asked for.
pub struct InitOptions {
    pub kits: PathBuf,
    pub out: PathBuf,
    pub name: Option<String>,
    pub version: String,
    /// `skip` or `unet`.
    pub without_labels: String,
    pub model: Option<PathBuf>,
    pub episodes: usize,
    pub seed: u64,
    pub force: bool,
}

/// The layouts `init` recognises: (folder under DIR holding the cases, layout name).
const LAYOUTS: [(&str, &str); 3] = [("dataset", "KiTS23"), ("data", "KiTS19"), ("", "flat")];

/// `to` relative to the directory `from` (both absolute), with `..` where needed.
fn relative(to: &Path, from: &Path) -> PathBuf {
    let to: Vec<Component> = to.components().collect();
    let from: Vec<Component> = from.components().collect();
    let common = to.iter().zip(&from).take_while(|(a, b)| a == b).count();
    if common == 0 {
        return to.iter().collect();
    }
    let mut out = PathBuf::new();
    for _ in common..from.len() {
        out.push("..");
    }
    for c in &to[common..] {
        out.push(c);
    }
    if out.as_os_str().is_empty() { PathBuf::from(".") } else { out }
}

fn toml_str(s: &str) -> String {
    toml::Value::String(s.to_string()).to_string()
}

/// Cases under `dir` (sorted folder names) and how many of them have labels.
fn cases(dir: &Path) -> (Vec<String>, usize) {
    let mut found = Vec::new();
    let mut labelled = 0;
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with("case_") && e.path().join("imaging.nii.gz").is_file() {
                labelled += usize::from(e.path().join("segmentation.nii.gz").is_file());
                found.push(name);
            }
        }
    }
    found.sort();
    (found, labelled)
}

/// The manifest text for `opts`, with what it found.
pub fn manifest_text(opts: &InitOptions) -> anyhow::Result<(String, serde_json::Value)> {
    let kits = std::path::absolute(&opts.kits)?;
    let (sub, layout, found, labelled) = LAYOUTS
        .iter()
        .find_map(|(sub, layout)| {
            let (found, labelled) = cases(&kits.join(sub));
            (!found.is_empty()).then_some((*sub, *layout, found, labelled))
        })
        .ok_or_else(|| {
            anyhow::anyhow!(
                "{}: no case_*/imaging.nii.gz under dataset/ (KiTS23), data/ (KiTS19) or the folder itself",
                kits.display()
            )
        })?;
    let unlabelled = found.len() - labelled;
    let without = match opts.without_labels.as_str() {
        "skip" | "unet" => opts.without_labels.as_str(),
        other => anyhow::bail!("--without-labels {other:?}: expected skip or unet"),
    };
    if without == "unet" && opts.model.is_none() {
        anyhow::bail!("--without-labels unet needs --model (the U-Net that segments the unlabelled cases)");
    }
    let out_abs = std::path::absolute(&opts.out)?;
    let base = out_abs.parent().unwrap_or(Path::new("/"));
    let cases_dir = if sub.is_empty() { kits.clone() } else { kits.join(sub) };
    let glob = relative(&cases_dir, base).join("case_*").join("imaging.nii.gz");
    let name = match &opts.name {
        Some(n) => n.clone(),
        None => {
            let stem = kits.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            let clean: String =
                stem.chars().map(|c| if c.is_ascii_alphanumeric() || "._-".contains(c) { c } else { '-' }).collect();
            if clean.is_empty() || clean.starts_with('.') { "kits".to_string() } else { clean }
        }
    };
    // Only paths relative to the manifest go into it, so that it (and its hash in the dataset) is the
    // same wherever the data sit.
    let kits_rel = relative(&kits, base);
    let mut t = format!(
        "# Written by `pipeline init --kits {}`: {} cases in the {layout} layout, {labelled} with labels.\n\
         # Check it with `pipeline validate --manifest <this file>`; run it with `pipeline run` or `pipeline submit`.\n\n",
        kits_rel.display(),
        found.len()
    );
    t += &format!(
        "[dataset]\nname = {}\nversion = {}\ndescription = {}\n\n",
        toml_str(&name),
        toml_str(&opts.version),
        toml_str(&format!("Kidney-tumour environments from the {layout}-layout cases in {}", kits_rel.display()))
    );
    t += "[labels]\nkidney = 1\ntumor = 2\ncyst = 3\n\n";
    t += "[stages.ct]\n# Clip to the range CT scanners store. KiTS slices are 0.5-5 mm thick: `spacing = [1.0, 1.0, 1.0]`\n\
          # resamples every patient to one grid.\nhu_clip = [-1024, 3071]\n\n";
    if let Some(model) = &opts.model {
        let model = relative(&std::path::absolute(model)?, base);
        t += &format!(
            "[stages.segment]\n# The U-Net segments the cases without labels (and is scored against the labelled ones).\nmodel = {}\n\n",
            toml_str(&model.to_string_lossy())
        );
    }
    t += &format!(
        "[[patient_sets]]\nglob = {}\nid_from = \"{{parent}}\"\nlabels = \"{{dir}}/segmentation.nii.gz\"\n\
         # Cases without segmentation.nii.gz: skip (leave out) or unet (segment them).\nwithout_labels = {}\n\
         # The scripted expert's demonstrations of every case; recorded ones would be e.g.\n\
         # demos = [\"recordings/{{id}}/*\"].\ndemos = {{ synthetic = {{ episodes = {}, seed = {} }} }}\n\
         # Leave cases out by id:\nexclude = []\n",
        toml_str(&glob.to_string_lossy()),
        toml_str(without),
        opts.episodes,
        opts.seed
    );
    let report = serde_json::json!({
        "manifest": out_abs,
        "layout": layout,
        "cases": found.len(),
        "labelled": labelled,
        "unlabelled": unlabelled,
        "without_labels": without,
    });
    Ok((t, report))
}

/// `pipeline init`.
pub fn command(opts: &InitOptions, json: bool) -> anyhow::Result<ExitCode> {
    if opts.out.exists() && !opts.force {
        anyhow::bail!("{} exists (--force replaces it)", opts.out.display());
    }
    let (text, mut report) = manifest_text(opts)?;
    // Written beside its final name and loaded there (relative paths resolve the same), then renamed.
    let tmp = opts.out.with_extension("toml.tmp");
    std::fs::write(&tmp, &text)?;
    let loaded = Manifest::load(&tmp);
    let manifest = match loaded {
        Ok(m) => m,
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            anyhow::bail!("the manifest written for {} does not load: {e}", opts.kits.display());
        }
    };
    std::fs::rename(&tmp, &opts.out)?;
    report["patients"] = manifest.patients.len().into();
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{}: {} patients from {} {} cases ({} labelled, unlabelled: {})",
            opts.out.display(),
            manifest.patients.len(),
            report["cases"],
            report["layout"].as_str().unwrap_or(""),
            report["labelled"],
            report["without_labels"].as_str().unwrap_or(""),
        );
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::relative;
    use std::path::{Path, PathBuf};

    #[test]
    fn relative_paths() {
        assert_eq!(relative(Path::new("/a/b/c"), Path::new("/a/d")), PathBuf::from("../b/c"));
        assert_eq!(relative(Path::new("/a/b"), Path::new("/a/b")), PathBuf::from("."));
        assert_eq!(relative(Path::new("/a/b/c"), Path::new("/a")), PathBuf::from("b/c"));
    }
}
