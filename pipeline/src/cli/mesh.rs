//! `pipeline mesh`: the mesh stage on one label map, one organ, one file.

use std::process::ExitCode;

/// `KEY=VALUE` pairs (values in TOML syntax; a bare word counts as a string) as a table.
pub fn parse_sets(sets: &[String]) -> anyhow::Result<toml::Table> {
    let mut table = toml::Table::new();
    for kv in sets {
        let (k, v) = kv.split_once('=').ok_or_else(|| anyhow::anyhow!("--set {kv:?}: expected KEY=VALUE"))?;
        let doc: toml::Table = toml::from_str(&format!("v = {v}"))
            .or_else(|_| toml::from_str(&format!("v = {}", toml::Value::String(v.to_string()))))
            .map_err(|e| anyhow::anyhow!("--set {kv:?}: {e}"))?;
        table.insert(k.trim().to_string(), doc["v"].clone());
    }
    Ok(table)
}

pub fn mesh_one(
    labels: &std::path::Path,
    label: u8,
    out: &std::path::Path,
    set: &[String],
    json: bool,
) -> anyhow::Result<ExitCode> {
    let params: surgforge_mesh::MeshParams =
        parse_sets(set)?.try_into().map_err(|e| anyhow::anyhow!("[stages.mesh] parameters: {e}"))?;
    params.validate()?;
    let format = surgforge_mesh::MeshFormat::from_path(out)
        .ok_or_else(|| anyhow::anyhow!("{}: the extension must be .ply, .obj, .stl or .glb", out.display()))?;
    let read = std::time::Instant::now();
    let map = match surgforge_ct::nifti::read(labels).and_then(|img| {
        img.into_labels().map_err(|problem| surgforge_ct::nifti::NiftiError { path: labels.to_path_buf(), problem })
    }) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(1));
        }
    };
    let r = surgforge_ct::orient::reorientation_to_ras(&map.affine);
    let map = surgforge_ct::orient::reorient_owned(map, r);
    let read_s = read.elapsed().as_secs_f64();
    let organ = match surgforge_mesh::mesh_organ(&map, label, &params) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("error: {}: {e}", labels.display());
            return Ok(ExitCode::from(1));
        }
    };
    let write = std::time::Instant::now();
    surgforge_mesh::write_mesh(out, &organ.mesh, format)?;
    let mut report = serde_json::to_value(&organ.report)?;
    report["seconds"]["read"] = serde_json::json!(read_s);
    report["seconds"]["write"] = serde_json::json!(write.elapsed().as_secs_f64());
    report["file"] = serde_json::json!(out);
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let qa = &organ.report.qa;
        println!(
            "{}: {} vertices, {} triangles, watertight {}, genus {}, {:.2} mL (mask {:.2} mL), mean distance {:.3} mm, {:.3} s",
            out.display(),
            qa.vertices,
            qa.triangles,
            qa.watertight,
            qa.genus,
            qa.volume_ml,
            qa.mask_volume_ml,
            qa.mean_distance_mm,
            organ.report.seconds.total
        );
    }
    Ok(ExitCode::SUCCESS)
}
