//! The whole inference path: CT in, label map on the CT's grid out.

use crate::error::SegmentError;
use crate::inference::{Kernels, WindowOptions, f16_round, sliding_window_logits, softmax};
use crate::model::{Model, Preparation};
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
    /// Which operators run the network (our CPU kernels on the CPU by default).
    pub kernels: Kernels,
}

impl Default for InferenceOptions {
    fn default() -> Self {
        InferenceOptions {
            overlap: 0.5,
            mirroring: false,
            batch_size: 1,
            postprocess: PostProcess::default(),
            require_kidney: true,
            kernels: Kernels::Auto,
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
/// resamples to the model's spacing, normalises, runs the sliding window (every network of the
/// model's ensemble, logits averaged), maps the class probabilities back onto the CT grid (trilinear,
/// then argmax), post-processes, and reorients back. The label map has `ct`'s dims and affine, and the
/// model's label values.
///
/// A model prepared as nnU-Net's ([`Preparation::Nnunet`]) keeps the CT's voxel order, crops to the
/// nonzero voxels, interpolates the averaged logits (not probabilities) back, takes their argmax — or,
/// for regions, writes each region's value where its logit is above 0 (sigmoid > 0.5), in order — and
/// applies no post-processing, as nnU-Net's predictor does.
pub fn segment(ct: &Volume<i16>, model: &Model, opts: &InferenceOptions) -> Result<LabelMap, SegmentError> {
    if !(0.0..1.0).contains(&opts.overlap) {
        return Err(SegmentError::invalid("overlap", format!("{} is not in [0, 1)", opts.overlap)));
    }
    if ct.is_empty() {
        return Err(SegmentError::EmptyVolume { threshold_hu: BODY_THRESHOLD_HU });
    }
    let desc = &model.description;
    let nnunet = desc.preparation == Preparation::Nnunet;
    let r = preprocess::ras_reorientation(ct);
    let ras_owned;
    let oriented = if nnunet {
        ct
    } else {
        ras_owned = preprocess::to_ras(ct);
        &ras_owned
    };
    let crop =
        if nnunet { preprocess::nonzero_box(oriented) } else { preprocess::body_box(oriented, BODY_THRESHOLD_HU, 2) }
            .ok_or(SegmentError::EmptyVolume { threshold_hu: BODY_THRESHOLD_HU })?;
    let body = preprocess::crop(oriented, crop);
    let from = body.spacing();
    let to = kji(desc.spacing_mm);
    let image = preprocess::resample_normalise(&body, from, to, &desc.normalization);
    let window = WindowOptions {
        patch: desc.patch_size,
        overlap: opts.overlap,
        mirror_axes: if opts.mirroring { desc.mirror_axes.clone() } else { Vec::new() },
        batch_size: opts.batch_size,
        kernels: opts.kernels,
        half_accumulation: nnunet,
    };
    let c = desc.architecture.num_classes;
    // The folds' logits summed in order and divided by their number (in float16 where nnU-Net does).
    let round = |v: f32| if nnunet { f16_round(v) } else { v };
    let mut scores = vec![0.0f32; c * image.data.len()];
    let mut nets = 0usize;
    for net in model.nets() {
        let l = sliding_window_logits(net, &image, c, &window, &model.device);
        scores.par_iter_mut().zip(&l).for_each(|(s, v)| *s = round(*s + v));
        nets += 1;
    }
    if nets > 1 {
        let n = nets as f32;
        scores.par_iter_mut().for_each(|s| *s = round(*s / n));
    }
    let values: Vec<u8> = desc.labels.iter().map(|l| l.value).collect();
    let region_values: Vec<u8> = desc.regions.iter().map(|r| r.value).collect();
    let mut labels = if !desc.regions.is_empty() {
        // Logits > 0 ⇔ sigmoid > 0.5; probabilities would be interpolated the same where spacings agree.
        if !nnunet {
            scores.iter_mut().for_each(|s| *s = 1.0 / (1.0 + (-*s).exp()) - 0.5);
        }
        back_to_grid_with(&scores, image.dims, c, body.dims, from, to, |v| {
            let mut label = 0u8;
            for (r, &x) in v.iter().enumerate() {
                // nnU-Net: sigmoid in float32, then > 0.5.
                if (!nnunet && x > 0.0) || (nnunet && 1.0 / (1.0 + (-x).exp()) > 0.5) {
                    label = region_values[r];
                }
            }
            label
        })
    } else {
        if !nnunet {
            softmax(&mut scores, c);
        }
        back_to_grid(&scores, image.dims, c, &values, body.dims, from, to)
    };
    if let Some(kidney) = desc.label_value("kidney") {
        if !nnunet {
            postprocess(&mut labels, body.dims, kidney, &opts.postprocess);
        }
        if opts.require_kidney && !labels.contains(&kidney) {
            return Err(SegmentError::NothingFound { label: "kidney".into(), value: kidney });
        }
    }
    let mut full = Volume::filled(oriented.dims, oriented.affine, 0u8);
    preprocess::paste(&mut full, &Volume { dims: body.dims, affine: body.affine, data: labels }, crop);
    if nnunet {
        return Ok(full);
    }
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
    back_to_grid_with(probs, grid, classes, dims, from, to, |v| {
        let mut best = (f32::MIN, 0usize);
        for (c, &x) in v.iter().enumerate() {
            if x > best.0 {
                best = (x, c);
            }
        }
        values[best.1]
    })
}

/// Trilinear interpolation of `classes` score maps (as [`back_to_grid`]), `decide` turning each
/// voxel's interpolated scores into its label.
pub fn back_to_grid_with(
    scores: &[f32],
    grid: [usize; 3],
    classes: usize,
    dims: [usize; 3],
    from: [f64; 3],
    to: [f64; 3],
    decide: impl Fn(&[f32]) -> u8 + Sync,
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
        let mut v = vec![0.0f32; classes];
        for (j, &(j0, j1, wj)) in tj.iter().enumerate() {
            for (i, &(i0, i1, wi)) in ti.iter().enumerate() {
                for (c, x) in v.iter_mut().enumerate() {
                    let p = &scores[c * per_class..(c + 1) * per_class];
                    let at = |i: usize, j: usize, k: usize| p[i + g[0] * j + plane * k];
                    let lerp = |a: f32, b: f32, w: f32| a + (b - a) * w;
                    let pl =
                        |k| lerp(lerp(at(i0, j0, k), at(i1, j0, k), wi), lerp(at(i0, j1, k), at(i1, j1, k), wi), wj);
                    *x = lerp(pl(k0), pl(k1), wk);
                }
                chunk[i + dims[0] * j] = decide(&v);
            }
        }
    });
    out
}
