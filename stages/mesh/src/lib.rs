//! `mesh`: a label map → one closed, smooth, light surface per organ, in world millimetres.
//!
//! Takes a [`LabelMap`] (the ct stage's canonical grid, affine voxel → world mm) and a label.
//! Gives an [`OrganMesh`]: the final [`Mesh`], its vertex normals and a [`MeshReport`] (the QA record
//! and the seconds of each step). The steps, each in its own module:
//!
//! 1. mask: the label's voxels, cropped to their bounding box; 6-connected components below
//!    `min_component_ml` dropped, optionally only the `keep_largest` largest kept ([`cleanup`]);
//! 2. [`marching_cubes`]: a face-consistent table, optionally on a Gaussian-smoothed mask;
//! 3. cleanup: duplicate vertices merged, degenerate triangles removed, topology checked;
//! 4. [`smooth`]: windowed sinc (VTK's algorithm) or Taubin, volume change reported;
//! 5. [`decimate`]: topology-preserving quadric-error decimation;
//! 6. [`quality`]: the QA record against the raw marching-cubes surface;
//! 7. [`export`]: PLY, OBJ, STL, GLB, written by [`write_mesh`] through a temporary file and a rename.
//!
//! [`stage`] is the mesh stage's contract: the segment stage's label map in, one surface per organ of
//! the manifest's `[labels]` out.
//!
//! Guarantees: every mesh this crate returns is a closed, consistently outward-wound 2-manifold
//! (positive volume, whatever the affine's handedness), or the call fails with a [`MeshError`]
//! that says why; the same inputs and parameters give the same bytes for any thread count; no
//! empty file is ever written. [`VERSION`] changes whenever the same inputs would give other bytes.

pub mod cleanup;
pub mod decimate;
pub mod export;
pub mod import;
pub mod marching_cubes;
pub mod mesh;
pub mod phantom;
pub mod quality;
pub mod smooth;
pub mod stage;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use surgforge_ct::volume::det3;
use surgforge_ct::{LabelMap, Volume};

pub use decimate::DecimationReport;
pub use export::MeshFormat;
pub use import::{MeshInspect, inspect_mesh, read_mesh};
pub use mesh::Mesh;
pub use quality::MeshQa;
pub use stage::{MeshParams, MeshStage, NAME, SmoothingMethod, VERSION, mesh_labels};

/// What went wrong, with what it was about.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    #[error("label {label} is absent from the label map (0 voxels)")]
    LabelAbsent { label: u8 },
    #[error(
        "label {label}: all {components} component(s) ({voxels} voxels, largest {largest_ml:.4} mL) are below \
         min_component_ml = {min_ml} mL; lower min_component_ml to mesh them"
    )]
    OnlySpecks { label: u8, components: usize, voxels: usize, largest_ml: f64, min_ml: f64 },
    #[error(
        "label {label}: Gaussian smoothing with sigma {sigma_mm} mm leaves no value above 0.5; lower gaussian_sigma_mm"
    )]
    SmoothedAway { label: u8, sigma_mm: f64 },
    #[error("label map: {0}")]
    BadLabelMap(String),
    #[error("parameter {name} = {value}: {why}")]
    InvalidParameter { name: &'static str, value: String, why: &'static str },
    #[error("label {label}: the mesh is not a closed manifold after {step} ({topology:?}); this is a bug")]
    NotManifold { label: u8, step: &'static str, topology: cleanup::Topology },
    #[error("{path}: refusing to write a mesh without triangles")]
    EmptyMesh { path: PathBuf },
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: not a mesh file this crate reads (no PLY or glTF magic; extension not ply, obj, stl or glb)")]
    UnknownFormat { path: PathBuf },
    #[error("{path}: {} file is {source}", format.extension().to_uppercase())]
    Decode { path: PathBuf, format: MeshFormat, source: import::DecodeError },
}

/// Seconds spent in each step (wall clock; for run records, never inside data files).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StepSeconds {
    pub mask: f64,
    pub marching_cubes: f64,
    pub cleanup: f64,
    pub smoothing: f64,
    pub decimation: f64,
    pub normals: f64,
    pub quality: f64,
    pub total: f64,
}

/// The small JSON record of one organ mesh: QA, what cleanup did, and timings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeshReport {
    pub label: u8,
    pub qa: MeshQa,
    /// Mask components kept and dropped (below `min_component_ml` or beyond `keep_largest`).
    pub components_kept: usize,
    pub components_dropped: usize,
    pub voxels_dropped: usize,
    /// Triangles of the raw marching-cubes surface.
    pub raw_triangles: usize,
    /// Relative volume change of the smoothing step.
    pub smoothing_volume_change: f64,
    pub decimation: DecimationReport,
    /// Things worth a look that are not errors (specks dropped, …).
    pub warnings: Vec<String>,
    pub seconds: StepSeconds,
}

/// One organ's final surface.
#[derive(Debug, Clone, PartialEq)]
pub struct OrganMesh {
    pub mesh: Mesh,
    /// Unit, area-weighted vertex normals.
    pub normals: Vec<[f32; 3]>,
    pub report: MeshReport,
}

fn check_labels(labels: &LabelMap) -> Result<(), MeshError> {
    let need = labels.dims.iter().product::<usize>();
    if labels.data.len() != need {
        return Err(MeshError::BadLabelMap(format!(
            "{} voxels stored but dims {:?} need {need}",
            labels.data.len(),
            labels.dims
        )));
    }
    if labels.affine.iter().flatten().any(|x| !x.is_finite()) {
        return Err(MeshError::BadLabelMap("affine has a non-finite entry".into()));
    }
    if det3(&labels.affine) == 0.0 {
        return Err(MeshError::BadLabelMap("affine is singular (determinant 0)".into()));
    }
    Ok(())
}

/// A mask (0/1) of the voxels equal to `label`, cropped to their bounding box, with the affine
/// moved so that world positions are unchanged; `None` when the label is absent.
pub fn crop_label(labels: &LabelMap, label: u8) -> Option<Volume<u8>> {
    use rayon::prelude::*;
    let [nx, ny, _] = labels.dims;
    let (lo, hi) = labels
        .data
        .par_chunks(nx * ny)
        .enumerate()
        .filter_map(|(k, slice)| {
            let mut lo = [usize::MAX, usize::MAX, k];
            let mut hi = [0, 0, k + 1];
            for (j, row) in slice.chunks_exact(nx).enumerate() {
                // `contains` on bytes is memchr: most rows hold no voxel of the label.
                if !row.contains(&label) {
                    continue;
                }
                let Some(first) = row.iter().position(|&v| v == label) else { continue };
                let last = row.iter().rposition(|&v| v == label).unwrap_or(first);
                lo = [lo[0].min(first), lo[1].min(j), k];
                hi = [hi[0].max(last + 1), hi[1].max(j + 1), k + 1];
            }
            (lo[0] != usize::MAX).then_some((lo, hi))
        })
        .reduce_with(|(alo, ahi), (blo, bhi)| {
            (std::array::from_fn(|a| alo[a].min(blo[a])), std::array::from_fn(|a| ahi[a].max(bhi[a])))
        })?;
    let dims = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let mut affine = labels.affine;
    for (r, row) in affine.iter_mut().enumerate().take(3) {
        row[3] = labels.affine[r][3] + (0..3).map(|c| labels.affine[r][c] * lo[c] as f64).sum::<f64>();
    }
    let mut data = Vec::with_capacity(dims.iter().product());
    for k in lo[2]..hi[2] {
        for j in lo[1]..hi[1] {
            let start = labels.index(lo[0], j, k);
            data.extend(labels.data[start..start + dims[0]].iter().map(|&v| (v == label) as u8));
        }
    }
    Some(Volume { dims, affine, data })
}

/// The kept mask components of a cropped mask, each as its own 0/1 volume on the same grid, and
/// what was dropped.
struct Components {
    kept: Vec<(u32, usize)>,
    labels: Vec<u32>,
    dropped: usize,
    voxels_dropped: usize,
}

fn select_mask_components(mask: &Volume<u8>, label: u8, params: &MeshParams) -> Result<Components, MeshError> {
    let (labels, counts) = cleanup::mask_components(mask);
    let voxel_ml = mask.voxel_volume_mm3() / 1000.0;
    let min_voxels = (params.min_component_ml / voxel_ml).ceil() as usize;
    let keep = cleanup::select_components(&counts, min_voxels.max(1), params.keep_largest);
    let kept: Vec<(u32, usize)> = (1..counts.len()).filter(|&c| keep[c]).map(|c| (c as u32, counts[c])).collect();
    let total: usize = counts.iter().sum();
    let kept_voxels: usize = kept.iter().map(|k| k.1).sum();
    if kept.is_empty() {
        return Err(MeshError::OnlySpecks {
            label,
            components: counts.len() - 1,
            voxels: total,
            largest_ml: counts.iter().copied().max().unwrap_or(0) as f64 * voxel_ml,
            min_ml: params.min_component_ml,
        });
    }
    Ok(Components { dropped: counts.len() - 1 - kept.len(), voxels_dropped: total - kept_voxels, kept, labels })
}

/// One organ's mesh: all kept components of `label` in one mesh.
pub fn mesh_organ(labels: &LabelMap, label: u8, params: &MeshParams) -> Result<OrganMesh, MeshError> {
    let t0 = Instant::now();
    params.validate()?;
    check_labels(labels)?;
    let mut mask = crop_label(labels, label).ok_or(MeshError::LabelAbsent { label })?;
    let comps = select_mask_components(&mask, label, params)?;
    let keep: Vec<bool> = {
        let mut k = vec![false; comps.kept.iter().map(|c| c.0 as usize).max().unwrap_or(0) + 1];
        for c in &comps.kept {
            k[c.0 as usize] = true;
        }
        k
    };
    for (m, &l) in mask.data.iter_mut().zip(&comps.labels) {
        *m = (l != 0 && keep.get(l as usize).copied().unwrap_or(false)) as u8;
    }
    let voxels: usize = comps.kept.iter().map(|c| c.1).sum();
    let mask_s = t0.elapsed().as_secs_f64();
    let mut out = mesh_mask(&mask, voxels, label, params)?;
    out.report.components_kept = comps.kept.len();
    out.report.components_dropped = comps.dropped;
    out.report.voxels_dropped = comps.voxels_dropped;
    if comps.dropped > 0 {
        out.report.warnings.push(format!(
            "dropped {} component(s), {} voxels, below {} mL or beyond keep_largest = {}",
            comps.dropped, comps.voxels_dropped, params.min_component_ml, params.keep_largest
        ));
    }
    out.report.seconds.mask = mask_s;
    out.report.seconds.total = t0.elapsed().as_secs_f64();
    Ok(out)
}

/// One mesh per kept connected component of `label`, largest first (ties: scan order).
pub fn mesh_organ_components(labels: &LabelMap, label: u8, params: &MeshParams) -> Result<Vec<OrganMesh>, MeshError> {
    let t0 = Instant::now();
    params.validate()?;
    check_labels(labels)?;
    let mask = crop_label(labels, label).ok_or(MeshError::LabelAbsent { label })?;
    let comps = select_mask_components(&mask, label, params)?;
    let mut kept = comps.kept.clone();
    kept.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let mask_s = t0.elapsed().as_secs_f64();
    kept.iter()
        .map(|&(id, voxels)| {
            let t = Instant::now();
            let one = Volume {
                dims: mask.dims,
                affine: mask.affine,
                data: comps.labels.iter().map(|&l| (l == id) as u8).collect(),
            };
            let mut m = mesh_mask(&one, voxels, label, params)?;
            m.report.components_kept = 1;
            m.report.seconds.mask = mask_s;
            m.report.seconds.total = t.elapsed().as_secs_f64() + mask_s;
            Ok(m)
        })
        .collect()
}

fn ensure_manifold(mesh: &Mesh, label: u8, step: &'static str) -> Result<(), MeshError> {
    let topology = cleanup::topology(mesh);
    if topology.is_closed_manifold() { Ok(()) } else { Err(MeshError::NotManifold { label, step, topology }) }
}

/// Steps 2–6 on a 0/1 mask that holds only the components to mesh.
fn mesh_mask(mask: &Volume<u8>, voxels: usize, label: u8, params: &MeshParams) -> Result<OrganMesh, MeshError> {
    let mut seconds = StepSeconds::default();
    let mut warnings = Vec::new();
    let t = Instant::now();
    let raw = marching_cubes::marching_cubes(mask, params.gaussian_sigma_mm);
    seconds.marching_cubes = t.elapsed().as_secs_f64();
    if raw.is_empty() {
        return Err(MeshError::SmoothedAway { label, sigma_mm: params.gaussian_sigma_mm });
    }

    let t = Instant::now();
    let mut mesh = raw.clone();
    let (merged, dropped) = cleanup::merge_duplicate_vertices(&mut mesh);
    if merged > 0 || dropped > 0 {
        warnings.push(format!("merged {merged} duplicate vertices, removed {dropped} degenerate triangles"));
    }
    ensure_manifold(&mesh, label, "marching cubes")?;
    seconds.cleanup = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let smoothing_volume_change = match params.smoothing {
        SmoothingMethod::None => 0.0,
        SmoothingMethod::Taubin => {
            smooth::taubin(&mut mesh, params.taubin_lambda, params.taubin_mu, params.smoothing_iterations)
        }
        SmoothingMethod::WindowedSinc => smooth::windowed_sinc(
            &mut mesh,
            params.smoothing_iterations,
            params.pass_band,
            params.normalize_coordinates,
        ),
    };
    seconds.smoothing = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let decimation = decimate::decimate(&mut mesh, params.decimate_ratio, params.decimate_max_error_mm);
    ensure_manifold(&mesh, label, "decimation")?;
    seconds.decimation = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let normals = cleanup::vertex_normals(&mesh);
    seconds.normals = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let mask_mm3 = voxels as f64 * mask.voxel_volume_mm3();
    let qa = quality::measure(&mesh, &raw, mask_mm3);
    seconds.quality = t.elapsed().as_secs_f64();
    if qa.min_radius_ratio < 0.01 {
        warnings.push(format!("worst triangle radius ratio {:.4}", qa.min_radius_ratio));
    }
    seconds.total = seconds.marching_cubes
        + seconds.cleanup
        + seconds.smoothing
        + seconds.decimation
        + seconds.normals
        + seconds.quality;
    let report = MeshReport {
        label,
        qa,
        components_kept: 1,
        components_dropped: 0,
        voxels_dropped: 0,
        raw_triangles: raw.triangles.len(),
        smoothing_volume_change,
        decimation,
        warnings,
        seconds,
    };
    Ok(OrganMesh { mesh, normals, report })
}

/// Writes `mesh` to `path` in `format` (with area-weighted vertex normals where the format holds
/// them), through a temporary file in the same directory and a rename, so that `path` is either
/// absent, its old content, or the whole new file. A mesh without triangles is refused.
pub fn write_mesh(path: &Path, mesh: &Mesh, format: MeshFormat) -> Result<(), MeshError> {
    if mesh.is_empty() {
        return Err(MeshError::EmptyMesh { path: path.to_path_buf() });
    }
    let normals = cleanup::vertex_normals(mesh);
    let bytes = export::encode(mesh, Some(&normals), format);
    write_atomically(path, &bytes)
}

fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), MeshError> {
    let io = |source| MeshError::Io { path: path.to_path_buf(), source };
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "mesh".into());
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io)
}

#[cfg(test)]
mod tests;
