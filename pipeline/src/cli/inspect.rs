//! `pipeline inspect FILE`: what a file holds, as the tools users know would report it.

use std::path::Path;

/// The kinds of file `inspect` understands, told apart by name and content.
fn kind(path: &Path) -> &'static str {
    let name = path.file_name().map(|n| n.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
    if path.is_dir() {
        return if path.join("metadata.yaml").exists() { "bag" } else { "dicom" };
    }
    if name.ends_with(".mcap") || name.ends_with(".bag") || name.ends_with(".db3") {
        return "bag";
    }
    if [".ply", ".obj", ".stl", ".glb"].iter().any(|e| name.ends_with(e)) {
        return "mesh";
    }
    if name == "dataset.json" {
        return "dataset";
    }
    if name.ends_with(".nii")
        || name.ends_with(".nii.gz")
        || name.ends_with(".hdr")
        || name.ends_with(".img")
        || name.ends_with(".img.gz")
        || name.ends_with(".hdr.gz")
    {
        return "nifti";
    }
    "unknown"
}

/// Describes `path` as JSON, or says in one line why it cannot.
pub fn inspect(path: &Path) -> Result<serde_json::Value, String> {
    if !path.exists() {
        return Err(format!("{}: no such file or directory", path.display()));
    }
    match kind(path) {
        "nifti" => {
            let report = surgforge_ct::inspect::inspect_nifti(path).map_err(|e| e.to_string())?;
            let mut v = serde_json::to_value(report).map_err(|e| e.to_string())?;
            v["kind"] = "nifti".into();
            Ok(v)
        }
        "dicom" => {
            let report = surgforge_ct::dicom::inspect_dicom(path).map_err(|e| e.to_string())?;
            let mut v = serde_json::to_value(report).map_err(|e| e.to_string())?;
            v["kind"] = "dicom".into();
            Ok(v)
        }
        "mesh" => {
            let report = surgforge_mesh::import::inspect_mesh(path).map_err(|e| e.to_string())?;
            let mut v = serde_json::to_value(report).map_err(|e| e.to_string())?;
            v["kind"] = "mesh".into();
            Ok(v)
        }
        "dataset" => {
            let text = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
            let m: serde_json::Value =
                serde_json::from_slice(&text).map_err(|e| format!("{}: not JSON: {e}", path.display()))?;
            Ok(serde_json::json!({
                "kind": "dataset",
                "name": m["name"], "version": m["version"], "schema_version": m["schema_version"],
                "totals": m["totals"], "splits": m["splits"],
                "files": m["files"].as_array().map_or(0, |f| f.len()),
                "episodes": m["episodes"].as_array().map_or(0, |e| e.len()),
            }))
        }
        "bag" => {
            let summary = surgforge_demos::inspect_bag(path).map_err(|e| e.to_string())?;
            let mut v = serde_json::to_value(summary).map_err(|e| e.to_string())?;
            v["kind"] = "bag".into();
            Ok(v)
        }
        _ => Err(format!(
            "{}: not a file inspect knows (NIfTI .nii/.nii.gz/.hdr/.img, a DICOM series folder, a ROS bag: .mcap, \
             .bag or a rosbag2 folder, a mesh: .ply/.obj/.stl/.glb, or a dataset.json)",
            path.display()
        )),
    }
}
