//! Sliding-window inference (nnU-Net's): overlapping patches weighted by a Gaussian importance map,
//! optional mirroring test-time augmentation, logits averaged, softmax.

use crate::cpu::{Activations, CpuUNet};
use crate::network::UNet;
use crate::preprocess::Grid;
use burn::prelude::*;

/// nnU-Net's importance map: a Gaussian centred on the patch with σ = size / 8 per axis, scaled to a
/// maximum of 1, zeros replaced by the smallest positive value so every voxel gets some weight.
pub fn gaussian_importance(patch: [usize; 3]) -> Vec<f32> {
    let axis = |n: usize| -> Vec<f64> {
        let c = (n as f64 - 1.0) / 2.0;
        let s = n as f64 / 8.0;
        (0..n).map(|x| (-((x as f64 - c) / s).powi(2) / 2.0).exp()).collect()
    };
    let (a, b, c) = (axis(patch[0]), axis(patch[1]), axis(patch[2]));
    let mut g: Vec<f32> = Vec::with_capacity(patch.iter().product());
    for x in &a {
        for y in &b {
            for z in &c {
                g.push((x * y * z) as f32);
            }
        }
    }
    let max = g.iter().cloned().fold(0.0f32, f32::max);
    let mut min_pos = f32::MAX;
    for v in g.iter_mut() {
        *v /= max;
        if *v > 0.0 {
            min_pos = min_pos.min(*v);
        }
    }
    for v in g.iter_mut() {
        if *v == 0.0 {
            *v = min_pos;
        }
    }
    g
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
    (0..n).map(|s| (step * s as f64).round() as usize).collect()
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

/// Class probabilities `[C][D·H·W]` (flattened, class-major) of `image` under `net`.
pub fn sliding_window(net: &UNet, image: &Grid, num_classes: usize, opts: &WindowOptions, device: &Device) -> Vec<f32> {
    let patch = opts.patch;
    // Images smaller than a patch are padded with 0 (nnU-Net pads the normalised image with 0).
    let padded_dims = [image.dims[0].max(patch[0]), image.dims[1].max(patch[1]), image.dims[2].max(patch[2])];
    let padded = if padded_dims == image.dims {
        None
    } else {
        let mut g = Grid::zeros(padded_dims);
        for d in 0..image.dims[0] {
            for h in 0..image.dims[1] {
                let src = image.index(d, h, 0);
                let dst = g.index(d, h, 0);
                g.data[dst..dst + image.dims[2]].copy_from_slice(&image.data[src..src + image.dims[2]]);
            }
        }
        Some(g)
    };
    let img = padded.as_ref().unwrap_or(image);
    let dims = img.dims;
    let voxels = dims[0] * dims[1] * dims[2];
    let weight = gaussian_importance(patch);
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
    let mirrors: Vec<Vec<usize>> = {
        let axes = &opts.mirror_axes;
        (0..1usize << axes.len())
            .map(|m| axes.iter().enumerate().filter(|(b, _)| m & (1 << b) != 0).map(|(_, &a)| a).collect())
            .collect()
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
                            logits[dst + w] += out[base + p] * weight[p];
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
                        weights[dst + w] += weight[p];
                        p += 1;
                    }
                }
            }
        }
    }
    // Averaged logits → softmax, cropped back to the unpadded image.
    let out_voxels = image.dims[0] * image.dims[1] * image.dims[2];
    let mut probs = vec![0.0f32; num_classes * out_voxels];
    let mut l = vec![0.0f32; num_classes];
    for d in 0..image.dims[0] {
        for h in 0..image.dims[1] {
            for w in 0..image.dims[2] {
                let n = (d * dims[1] + h) * dims[2] + w;
                let o = (d * image.dims[1] + h) * image.dims[2] + w;
                let mut max = f32::MIN;
                for c in 0..num_classes {
                    l[c] = logits[c * voxels + n] / weights[n];
                    max = max.max(l[c]);
                }
                let mut z = 0.0;
                for v in l.iter_mut() {
                    *v = (*v - max).exp();
                    z += *v;
                }
                for c in 0..num_classes {
                    probs[c * out_voxels + o] = l[c] / z;
                }
            }
        }
    }
    probs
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
            let opts = WindowOptions { patch: [4, 16, 16], overlap: 0.5, mirror_axes, batch_size: 3, kernels };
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
        let centre = g[(8 + 4) * 8 + 4];
        let corner = g[0];
        assert!(centre > 0.8 && corner < 0.01, "{centre} {corner}");
    }
}
