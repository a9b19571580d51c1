//! `pipeline synth-ct`: phantom patients in the KiTS23 case layout.

use std::path::Path;
use surgforge_ct::nifti;
use surgforge_ct::phantom::{PhantomParams, make_phantom};

/// Writes `cases` phantoms as `<out>/case_NNNNN/{imaging,segmentation}.nii.gz` plus `phantom.json`
/// (where the tumour was put), seeds `seed`, `seed + 1`, …. Returns the case directories.
pub fn synth_ct(out: &Path, cases: usize, first: usize, base: &PhantomParams) -> anyhow::Result<Vec<String>> {
    std::fs::create_dir_all(out)?;
    let mut made = Vec::new();
    for n in 0..cases {
        let case = format!("case_{:05}", first + n);
        let dir = out.join(&case);
        std::fs::create_dir_all(&dir)?;
        let params = PhantomParams { seed: base.seed + n as u64, ..base.clone() };
        let ph = make_phantom(&params);
        nifti::write(&dir.join("imaging.nii.gz"), &ph.ct)?;
        nifti::write(&dir.join("segmentation.nii.gz"), &ph.labels)?;
        let truth = serde_json::json!({ "params": params, "truth": ph.truth });
        crate::store::write_atomic(&dir.join("phantom.json"), serde_json::to_string_pretty(&truth)?.as_bytes())?;
        made.push(case);
    }
    Ok(made)
}
