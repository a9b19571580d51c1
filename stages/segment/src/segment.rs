//! The whole inference path: CT in, label map on the CT's grid out.

use crate::error::SegmentError;
use crate::inference::{Kernels, WindowOptions, sliding_window};
use crate::model::Model;
use crate::postprocess::{PostProcess, postprocess};
use crate::preprocess::{self, BODY_THRESHOLD_HU, kji};
use rayon::prelude::*;
use surgforge_ct::{LabelMap, Volume};

/// How a CT is segmented at inference.
#[derive(Debug, Clone, PartialEq)]
pub struct InferenceOptions {
    /// Fraction of a patch neighbouring windows share (nnU-Net: 0.5).
    pub overlap: f64,
    /// Mirroring test-time augmentation over the model's `mirror_axes` (2³ = 8 passes in 3D).
    pub mirroring: bool,
    /// Windows per network call.
    pub batch_size: usize,
    pub postprocess: PostProcess,
    /// Fail with [`SegmentError::NothingFound`] when no voxel of the model's `kidney` label remains.
    pub require_kidney: bool,
}

impl Default for InferenceOptions {
    fn default() -> Self {
        InferenceOptions {
            overlap: 0.5,
            mirroring: false,
            batch_size: 1,
            postprocess: PostProcess::default(),
            require_kidney: true,
        }
    }
}

/// Class probabilities of a CT on the model's grid: what [`segment`] computes before it goes back to
/// the CT's grid. Holds the crop it came from so it can be mapped back.
pub struct Prediction {
    /// `[C][D·H·W]` on the model grid.
    pub probabilities: Vec<f32>,
    /// The model grid `[D, H, W]`.
    pub grid_dims: [usize; 3],
    /// The body crop in the RAS+ view of the CT (`[i, j, k]`).
    pub crop: preprocess::VoxelBox,
}

/// Segments `ct` with `model`: reorients to RAS+ (axis permutations and flips only), crops to the body,
/// resamples to the model's spacing, normalises, runs the sliding window, maps the class probabilities
/// back onto the CT grid (trilinear, then argmax), post-processes, and reorients back. The label map
/// has `ct`'s dims and affine, and the model's label values.
pub fn segment(ct: &Volume<i16>, model: &Model, opts: &InferenceOptions) -> Result<LabelMap, SegmentError> {
    if !(0.0..1.0).contains(&opts.overlap) {
        return Err(SegmentError::invalid("overlap", format!("{} is not in [0, 1)", opts.overlap)));
    }
    if ct.is_empty() {
        return Err(SegmentError::EmptyVolume { threshold_hu: BODY_THRESHOLD_HU });
    }
    let desc = &model.description;
    let r = preprocess::ras_reorientation(ct);
    let ras = preprocess::to_ras(ct);
    let crop = preprocess::body_box(&ras, BODY_THRESHOLD_HU, 2)
        .ok_or(SegmentError::EmptyVolume { threshold_hu: BODY_THRESHOLD_HU })?;
    let body = preprocess::crop(&ras, crop);
    let from = body.spacing();
    let to = kji(desc.spacing_mm);
    let image = preprocess::resample_normalise(&body, from, to, &desc.normalization);
    let window = WindowOptions {
        patch: desc.patch_size,
        overlap: opts.overlap,
        mirror_axes: if opts.mirroring { desc.mirror_axes.clone() } else { Vec::new() },
        batch_size: opts.batch_size,
        kernels: Kernels::Auto,
    };
    let c = desc.architecture.num_classes;
    let probabilities = sliding_window(&model.net, &image, c, &window, &model.device);
    let values: Vec<u8> = desc.labels.iter().map(|l| l.value).collect();
    let mut labels = back_to_grid(&probabilities, image.dims, c, &values, body.dims, from, to);
    if let Some(kidney) = desc.label_value("kidney") {
        postprocess(&mut labels, body.dims, kidney, &opts.postprocess);
        if opts.require_kidney && !labels.contains(&kidney) {
            return Err(SegmentError::NothingFound { label: "kidney".into(), value: kidney });
        }
    }
    let mut full = Volume::filled(ras.dims, ras.affine, 0u8);
    preprocess::paste(&mut full, &Volume { dims: body.dims, affine: body.affine, data: labels }, crop);
    Ok(preprocess::from_ras(&full, r, ct.dims, ct.affine))
}

/// Trilinear interpolation of the class probabilities (model grid `grid` = `[D, H, W]` at spacing `to`)
/// at every voxel of a grid `dims` (`[i, j, k]`, spacing `from`), then argmax → label value.
pub fn back_to_grid(
    probs: &[f32],
    grid: [usize; 3],
    classes: usize,
    values: &[u8],
    dims: [usize; 3],
    from: [f64; 3],
    to: [f64; 3],
) -> Vec<u8> {
    let g = kji(grid); // [i, j, k] sizes of the model grid
    let taps = |a: usize| -> Vec<(usize, usize, f32)> {
        let last = g[a] - 1;
        (0..dims[a])
            .map(|n| {
                let x = (n as f64 * from[a] / to[a]).min(last as f64);
                let lo = x.floor() as usize;
                (lo, (lo + 1).min(last), (x - lo as f64) as f32)
            })
            .collect()
    };
    let (ti, tj, tk) = (taps(0), taps(1), taps(2));
    let plane = g[0] * g[1];
    let per_class = plane * g[2];
    let slice = dims[0] * dims[1];
    let mut out = vec![0u8; slice * dims[2]];
    out.par_chunks_mut(slice).enumerate().for_each(|(k, chunk)| {
        let (k0, k1, wk) = tk[k];
        for (j, &(j0, j1, wj)) in tj.iter().enumerate() {
            for (i, &(i0, i1, wi)) in ti.iter().enumerate() {
                let mut best = (f32::MIN, 0usize);
                for c in 0..classes {
                    let p = &probs[c * per_class..(c + 1) * per_class];
                    let at = |i: usize, j: usize, k: usize| p[i + g[0] * j + plane * k];
                    let lerp = |a: f32, b: f32, w: f32| a + (b - a) * w;
                    let pl =
                        |k| lerp(lerp(at(i0, j0, k), at(i1, j0, k), wi), lerp(at(i0, j1, k), at(i1, j1, k), wi), wj);
                    let v = lerp(pl(k0), pl(k1), wk);
                    if v > best.0 {
                        best = (v, c);
                    }
                }
                chunk[i + dims[0] * j] = values[best.1];
            }
        }
    });
    out
}
