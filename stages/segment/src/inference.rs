//! Sliding-window inference (nnU-Net's): overlapping patches weighted by a Gaussian importance map,
//! optional mirroring test-time augmentation, logits averaged, softmax.

use crate::cpu::{Activations, CpuUNet};
use crate::network::UNet;
use crate::preprocess::Grid;
use burn::prelude::*;

/// nnU-Net's importance map (`compute_gaussian`): a Gaussian of σ = size / 8 per axis centred on voxel
/// `size / 2` (rounded down, as nnU-Net puts its delta there), cut off beyond scipy's `gaussian_filter`
/// radius of 4σ, scaled to a maximum of 1, zeros replaced by the smallest positive value so every
/// voxel gets some weight.
pub fn gaussian_importance(patch: [usize; 3]) -> Vec<f32> {
    let g = gaussian_f64(patch);
    let min_pos = g.iter().filter(|&&v| v > 0.0).fold(f64::MAX, |m, &v| m.min(v));
    g.iter().map(|&v| if v > 0.0 { v as f32 } else { min_pos as f32 }).collect()
}

/// The Gaussian of [`gaussian_importance`] at a peak of 1, zeros beyond the cut-off kept.
fn gaussian_f64(patch: [usize; 3]) -> Vec<f64> {
    let axis = |n: usize| -> Vec<f64> {
        let c = (n / 2) as f64;
        let s = n as f64 / 8.0;
        let radius = (4.0 * s + 0.5).floor();
        (0..n)
            .map(|x| {
                let d = x as f64 - c;
                if d.abs() > radius { 0.0 } else { (-(d / s).powi(2) / 2.0).exp() }
            })
            .collect()
    };
    let (a, b, c) = (axis(patch[0]), axis(patch[1]), axis(patch[2]));
    let mut g: Vec<f64> = Vec::with_capacity(patch.iter().product());
    for x in &a {
        for y in &b {
            for z in &c {
                g.push(x * y * z);
            }
        }
    }
    let max = g.iter().cloned().fold(0.0f64, f64::max);
    g.iter_mut().for_each(|v| *v /= max);
    g
}

/// `v` rounded to the nearest float16 (ties to even, as PyTorch's `half`), as `f32`.
#[inline]
pub fn f16_round(v: f32) -> f32 {
    half::f16::from_f32(v).to_f32()
}

/// nnU-Net 2.x's importance map as its predictor holds it: [`gaussian_importance`] scaled to a peak
/// of 10 and rounded to float16, values that round to 0 replaced by the smallest that does not.
pub fn gaussian_importance_f16(patch: [usize; 3]) -> Vec<f32> {
    let g: Vec<f32> = gaussian_f64(patch).iter().map(|&v| half::f16::from_f64(v * 10.0).to_f32()).collect();
    let min = g.iter().filter(|&&v| v > 0.0).fold(f32::MAX, |m, &v| m.min(v));
    g.into_iter().map(|v| if v > 0.0 { v } else { min }).collect()
}

/// Window start positions along one axis of length `image` (≥ `patch`): nnU-Net's
/// `compute_steps_for_sliding_window` with step `patch · (1 - overlap)`, spread evenly so the last
/// window ends at the image's end.
pub fn window_starts(image: usize, patch: usize, overlap: f64) -> Vec<usize> {
    let target = (patch as f64 * (1.0 - overlap)).max(1.0);
    let n = ((image - patch) as f64 / target).ceil() as usize + 1;
    if n == 1 {
        return vec![0];
    }
    let step = (image - patch) as f64 / (n - 1) as f64;
    // numpy's round: halves to even.
    (0..n).map(|s| (step * s as f64).round_ties_even() as usize).collect()
}

/// How [`sliding_window`] runs.
#[derive(Debug, Clone)]
pub struct WindowOptions {
    pub patch: [usize; 3],
    /// Fraction of a patch that neighbouring windows share (nnU-Net: 0.5).
    pub overlap: f64,
    /// Tensor axes (0..3 of `[D, H, W]`) to mirror; every subset of them is run and averaged.
    pub mirror_axes: Vec<usize>,
    /// Windows run through the network at once.
    pub batch_size: usize,
    /// Which operators run the network.
    pub kernels: Kernels,
    /// Accumulate the weighted logits, the weights and their quotient in float16, with the importance
    /// map rounded to float16 at a peak of 10, as nnU-Net 2.x's predictor does (`predicted_logits`
    /// and `n_predictions` are `torch.half`): an imported nnU-Net model then gives its labels even
    /// where two classes nearly tie. Off: float32 throughout.
    pub half_accumulation: bool,
}

/// Which operators run the network's forward pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Kernels {
    /// [`CpuUNet`]'s on the CPU (flex) device, burn's on any other (and for a network `CpuUNet`
    /// does not cover).
    #[default]
    Auto,
    /// burn's everywhere.
    Burn,
}

/// Class probabilities `[C][D·H·W]` (flattened, class-major) of `image` under `net`: the softmax of
/// [`sliding_window_logits`].
pub fn sliding_window(net: &UNet, image: &Grid, num_classes: usize, opts: &WindowOptions, device: &Device) -> Vec<f32> {
    let mut logits = sliding_window_logits(net, image, num_classes, opts, device);
    softmax(&mut logits, num_classes);
    logits
}

/// Softmax over the classes of `[C][N]` values, in place.
pub fn softmax(values: &mut [f32], num_classes: usize) {
    let n = values.len() / num_classes;
    let mut l = vec![0.0f32; num_classes];
    for v in 0..n {
        let mut max = f32::MIN;
        for c in 0..num_classes {
            l[c] = values[c * n + v];
            max = max.max(l[c]);
        }
        let mut z = 0.0;
        for x in l.iter_mut() {
            *x = (*x - max).exp();
            z += *x;
        }
        for c in 0..num_classes {
            values[c * n + v] = l[c] / z;
        }
    }
}

/// The logits `[C][D·H·W]` of `image` under `net`, as nnU-Net's `predict_sliding_window_return_logits`
/// gives them: an image smaller than a patch padded with 0 on both sides (the rest of an odd
/// difference after it), windows weighted by [`gaussian_importance`], mirrored passes averaged, the
/// weighted sum divided by the summed weights, the padding cut off again.
pub fn sliding_window_logits(
    net: &UNet,
    image: &Grid,
    num_classes: usize,
    opts: &WindowOptions,
    device: &Device,
) -> Vec<f32> {
    let patch = opts.patch;
    // Images smaller than a patch are padded with 0 (nnU-Net's `pad_nd_image`: half before).
    let padded_dims = [image.dims[0].max(patch[0]), image.dims[1].max(patch[1]), image.dims[2].max(patch[2])];
    let before: [usize; 3] = std::array::from_fn(|a| (padded_dims[a] - image.dims[a]) / 2);
    let padded = if padded_dims == image.dims {
        None
    } else {
        let mut g = Grid::zeros(padded_dims);
        for d in 0..image.dims[0] {
            for h in 0..image.dims[1] {
                let src = image.index(d, h, 0);
                let dst = g.index(d + before[0], h + before[1], before[2]);
                g.data[dst..dst + image.dims[2]].copy_from_slice(&image.data[src..src + image.dims[2]]);
            }
        }
        Some(g)
    };
    let img = padded.as_ref().unwrap_or(image);
    let dims = img.dims;
    let voxels = dims[0] * dims[1] * dims[2];
    let weight = if opts.half_accumulation { gaussian_importance_f16(patch) } else { gaussian_importance(patch) };
    let half = opts.half_accumulation;
    let acc = |a: &mut f32, v: f32| *a = if half { f16_round(*a + v) } else { *a + v };
    let plen = patch[0] * patch[1] * patch[2];
    let starts: Vec<[usize; 3]> = {
        let s: Vec<Vec<usize>> = (0..3).map(|a| window_starts(dims[a], patch[a], opts.overlap)).collect();
        let mut v = Vec::new();
        for &d in &s[0] {
            for &h in &s[1] {
                for &w in &s[2] {
                    v.push([d, h, w]);
                }
            }
        }
        v
    };
    let mut logits = vec![0.0f32; num_classes * voxels];
    let mut weights = vec![0.0f32; voxels];
    // Every subset of the mirror axes (spatial axes 0..3).
    // In nnU-Net's order: unmirrored, then `itertools.combinations` by size (the float sums agree).
    let mirrors: Vec<Vec<usize>> = {
        let axes = &opts.mirror_axes;
        let mut m: Vec<Vec<usize>> = (0..1usize << axes.len())
            .map(|m| axes.iter().enumerate().filter(|(b, _)| m & (1 << b) != 0).map(|(_, &a)| a).collect())
            .collect();
        m.sort_by(|a, b| a.len().cmp(&b.len()).then_with(|| a.cmp(b)));
        m
    };
    let cpu = match opts.kernels {
        Kernels::Auto if *device == Device::flex() => CpuUNet::new(net).ok(),
        _ => None,
    };
    for chunk in starts.chunks(opts.batch_size.max(1)) {
        let mut input = Vec::with_capacity(chunk.len() * plen);
        for s in chunk {
            for d in 0..patch[0] {
                for h in 0..patch[1] {
                    let src = img.index(s[0] + d, s[1] + h, s[2]);
                    input.extend_from_slice(&img.data[src..src + patch[2]]);
                }
            }
        }
        let out = match &cpu {
            Some(cpu) => {
                let x = Activations::new(input, chunk.len(), 1, patch);
                let mut sum = vec![0.0f32; chunk.len() * num_classes * plen];
                for axes in &mirrors {
                    let y = cpu.forward(&x.flipped(axes)).flipped(axes);
                    sum.iter_mut().zip(&y.data).for_each(|(s, v)| *s += v);
                }
                let n = mirrors.len() as f32;
                sum.iter_mut().for_each(|s| *s /= n);
                sum
            }
            None => {
                let x = Tensor::<5>::from_data(
                    TensorData::new(input, [chunk.len(), 1, patch[0], patch[1], patch[2]]),
                    device,
                );
                let mut sum: Option<Tensor<5>> = None;
                for axes in &mirrors {
                    let flip = |mut t: Tensor<5>| {
                        for &a in axes {
                            t = t.flip([a + 2]);
                        }
                        t
                    };
                    let y = flip(net.forward(flip(x.clone())));
                    sum = Some(match sum {
                        None => y,
                        Some(s) => s + y,
                    });
                }
                let out = sum.expect("at least the unmirrored pass") / mirrors.len() as f64;
                out.into_data().try_into_vec::<f32>().expect("f32 logits")
            }
        };
        for (b, s) in chunk.iter().enumerate() {
            for c in 0..num_classes {
                let base = (b * num_classes + c) * plen;
                let mut p = 0;
                for d in 0..patch[0] {
                    for h in 0..patch[1] {
                        let dst = (c * dims[0] + s[0] + d) * dims[1] * dims[2] + (s[1] + h) * dims[2] + s[2];
                        for w in 0..patch[2] {
                            acc(&mut logits[dst + w], out[base + p] * weight[p]);
                            p += 1;
                        }
                    }
                }
            }
            let mut p = 0;
            for d in 0..patch[0] {
                for h in 0..patch[1] {
                    let dst = ((s[0] + d) * dims[1] + s[1] + h) * dims[2] + s[2];
                    for w in 0..patch[2] {
                        acc(&mut weights[dst + w], weight[p]);
                        p += 1;
                    }
                }
            }
        }
    }
    // Averaged logits, cropped back to the unpadded image.
    let out_voxels = image.dims[0] * image.dims[1] * image.dims[2];
    let mut out = vec![0.0f32; num_classes * out_voxels];
    for d in 0..image.dims[0] {
        for h in 0..image.dims[1] {
            for w in 0..image.dims[2] {
                let n = ((d + before[0]) * dims[1] + h + before[1]) * dims[2] + w + before[2];
                let o = (d * image.dims[1] + h) * image.dims[2] + w;
                for c in 0..num_classes {
                    let q = logits[c * voxels + n] / weights[n];
                    out[c * out_voxels + o] = if half { f16_round(q) } else { q };
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_cover_the_image_with_the_asked_overlap() {
        assert_eq!(window_starts(64, 64, 0.5), vec![0]);
        assert_eq!(window_starts(128, 64, 0.5), vec![0, 32, 64]);
        assert_eq!(window_starts(100, 64, 0.5), vec![0, 18, 36]);
        assert_eq!(window_starts(100, 64, 0.0), vec![0, 36]);
        // numpy rounds halves to even: a step of 2.5 (windows of 6 in 11) starts the second at 2.
        assert_eq!(window_starts(11, 6, 0.5), vec![0, 2, 5]);
    }

    #[test]
    fn cpu_kernels_and_burn_give_the_same_probabilities_with_mirroring_and_batches() {
        use crate::architecture::UNetConfig;
        let device = Device::flex();
        let net = UNet::new(&UNetConfig::plain_3d(1, 3, &[4, 8]), &device);
        let dims = [6, 20, 18];
        let mut rng = crate::augment::Rng(5);
        let data = (0..dims.iter().product::<usize>()).map(|_| rng.range(-1.0, 1.0) as f32).collect();
        let image = Grid { dims, data };
        let run = |kernels, mirror_axes| {
            let opts = WindowOptions {
                patch: [4, 16, 16],
                overlap: 0.5,
                mirror_axes,
                batch_size: 3,
                kernels,
                half_accumulation: false,
            };
            sliding_window(&net, &image, 3, &opts, &device)
        };
        let (cpu, burn) = (run(Kernels::Auto, vec![0, 2]), run(Kernels::Burn, vec![0, 2]));
        assert_eq!(cpu.len(), 3 * 6 * 20 * 18);
        let worst = cpu.iter().zip(&burn).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "largest probability difference {worst}");
        // The mirrored passes matter: without them the probabilities change.
        let plain = run(Kernels::Auto, vec![]);
        assert!(plain.iter().zip(&cpu).any(|(a, b)| (a - b).abs() > 1e-4));
    }

    #[test]
    fn gaussian_peaks_at_the_centre_and_is_positive() {
        let g = gaussian_importance([4, 8, 8]);
        assert_eq!(g.len(), 256);
        assert!(g.iter().all(|&v| v > 0.0 && v <= 1.0));
        // nnU-Net's centre is voxel size / 2: (2, 4, 4) here.
        assert_eq!(g[(2 * 8 + 4) * 8 + 4], 1.0);
        let corner = g[0];
        assert!(corner < 0.01, "{corner}");
        // Symmetric about the centre voxel: one step either way weighs the same.
        assert_eq!(g[(2 * 8 + 3) * 8 + 4], g[(2 * 8 + 5) * 8 + 4]);
    }
}
