//! Training patches: foreground oversampling and nnU-Net-style augmentation (flips, small rotations
//! about the slice axis and scaling, intensity jitter), on preprocessed cases.

use crate::preprocess::Grid;
use serde::{Deserialize, Serialize};

/// The augmentations' generator (its whole state is one `u64`, so a resumed run continues the stream).
pub use surgforge_contract::SplitMix64 as Rng;

/// Augmentation settings; probabilities per patch. Defaults follow nnU-Net's, with rotation restricted
/// to the axial plane (about D) as nnU-Net does for anisotropic data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Augmentation {
    /// Mirror each of the model's mirror axes with probability 0.5.
    pub flips: bool,
    /// Probability of a rotation about D.
    pub p_rotation: f64,
    /// Largest rotation, degrees.
    pub max_rotation_deg: f64,
    /// Probability of isotropic scaling.
    pub p_scale: f64,
    /// Scale factor range (>1 zooms in).
    pub scale: [f64; 2],
    /// Probability of multiplicative brightness.
    pub p_brightness: f64,
    pub brightness: [f64; 2],
    /// Probability of contrast change about the patch mean.
    pub p_contrast: f64,
    pub contrast: [f64; 2],
    /// Probability of Gaussian noise, σ drawn from `[0, noise_std]` (normalised units).
    pub p_noise: f64,
    pub noise_std: f64,
}

impl Default for Augmentation {
    fn default() -> Self {
        Augmentation {
            flips: true,
            p_rotation: 0.2,
            max_rotation_deg: 15.0,
            p_scale: 0.2,
            scale: [0.85, 1.25],
            p_brightness: 0.15,
            brightness: [0.75, 1.25],
            p_contrast: 0.15,
            contrast: [0.75, 1.25],
            p_noise: 0.1,
            noise_std: 0.1,
        }
    }
}

impl Augmentation {
    /// No augmentation at all.
    pub fn none() -> Self {
        Augmentation {
            flips: false,
            p_rotation: 0.0,
            p_scale: 0.0,
            p_brightness: 0.0,
            p_contrast: 0.0,
            p_noise: 0.0,
            ..Augmentation::default()
        }
    }
}

/// A preprocessed training case: normalised image and class indices on the model grid.
#[derive(Debug, Clone)]
pub struct TrainingCase {
    pub image: Grid,
    /// Class index per voxel (not label value), same layout as `image`.
    pub classes: Vec<u8>,
    /// For each class ≥ 1, the voxels holding it (for foreground oversampling).
    pub foreground: Vec<Vec<u32>>,
}

impl TrainingCase {
    pub fn new(image: Grid, classes: Vec<u8>, num_classes: usize) -> Self {
        let mut foreground = vec![Vec::new(); num_classes];
        for (n, &c) in classes.iter().enumerate() {
            if c > 0 {
                foreground[c as usize].push(n as u32);
            }
        }
        TrainingCase { image, classes, foreground }
    }
}

/// Samples one augmented patch `[D, H, W]` from `case` into `image` / `classes` (both `patch` long).
/// With `force_foreground`, the patch is placed around a random voxel of a random present class.
/// `spacing` (`[D, H, W]` mm) makes rotations physical on anisotropic grids.
#[allow(clippy::too_many_arguments)]
pub fn sample_patch(
    case: &TrainingCase,
    patch: [usize; 3],
    spacing: [f64; 3],
    mirror_axes: &[usize],
    force_foreground: bool,
    aug: &Augmentation,
    rng: &mut Rng,
    image: &mut [f32],
    classes: &mut [u8],
) {
    let dims = case.image.dims;
    let present: Vec<usize> = (1..case.foreground.len()).filter(|&c| !case.foreground[c].is_empty()).collect();
    let centre: [f64; 3] = if force_foreground && !present.is_empty() {
        let c = present[rng.below(present.len())];
        let v = case.foreground[c][rng.below(case.foreground[c].len())] as usize;
        let at = [v / (dims[1] * dims[2]), (v / dims[2]) % dims[1], v % dims[2]];
        // The chosen voxel lands anywhere in the middle two thirds of the patch.
        let mut c = [0.0; 3];
        for a in 0..3 {
            c[a] = at[a] as f64 + rng.range(-1.0, 1.0) * patch[a] as f64 / 3.0;
        }
        c
    } else {
        // Anywhere with the patch inside the image (centred on an axis where the image is smaller).
        let mut c = [0.0; 3];
        for a in 0..3 {
            let (lo, hi) = if dims[a] > patch[a] {
                (patch[a] as f64 / 2.0 - 0.5, dims[a] as f64 - patch[a] as f64 / 2.0 - 0.5)
            } else {
                (dims[a] as f64 / 2.0 - 0.5, dims[a] as f64 / 2.0 - 0.5)
            };
            c[a] = rng.range(lo, hi.max(lo));
        }
        c
    };
    let angle = if rng.chance(aug.p_rotation) { rng.range(-1.0, 1.0) * aug.max_rotation_deg.to_radians() } else { 0.0 };
    let scale = if rng.chance(aug.p_scale) { rng.range(aug.scale[0], aug.scale[1]) } else { 1.0 };
    let mut flip = [false; 3];
    if aug.flips {
        for &a in mirror_axes {
            flip[a] = rng.chance(0.5);
        }
    }
    let (sin, cos) = angle.sin_cos();
    let identity = angle == 0.0 && scale == 1.0;
    let half = [(patch[0] as f64 - 1.0) / 2.0, (patch[1] as f64 - 1.0) / 2.0, (patch[2] as f64 - 1.0) / 2.0];
    let at = |d: isize, h: isize, w: isize| -> Option<usize> {
        (d >= 0 && h >= 0 && w >= 0 && (d as usize) < dims[0] && (h as usize) < dims[1] && (w as usize) < dims[2])
            .then(|| (d as usize * dims[1] + h as usize) * dims[2] + w as usize)
    };
    let mut p = 0;
    for d in 0..patch[0] {
        for h in 0..patch[1] {
            for w in 0..patch[2] {
                let mut r = [d as f64 - half[0], h as f64 - half[1], w as f64 - half[2]];
                for a in 0..3 {
                    if flip[a] {
                        r[a] = -r[a];
                    }
                }
                let src = if identity {
                    [centre[0] + r[0], centre[1] + r[1], centre[2] + r[2]]
                } else {
                    // Rotate in millimetres in the H-W plane, then scale.
                    let (y, x) = (r[1] * spacing[1], r[2] * spacing[2]);
                    let (y2, x2) = (cos * y - sin * x, sin * y + cos * x);
                    [centre[0] + r[0] / scale, centre[1] + y2 / spacing[1] / scale, centre[2] + x2 / spacing[2] / scale]
                };
                // Labels: nearest; image: trilinear; outside: 0 (the normalised mean) and background.
                let near = at(src[0].round() as isize, src[1].round() as isize, src[2].round() as isize);
                classes[p] = near.map_or(0, |n| case.classes[n]);
                image[p] = if identity {
                    near.map_or(0.0, |n| case.image.data[n])
                } else {
                    let f = [src[0].floor(), src[1].floor(), src[2].floor()];
                    let t = [(src[0] - f[0]) as f32, (src[1] - f[1]) as f32, (src[2] - f[2]) as f32];
                    let (d0, h0, w0) = (f[0] as isize, f[1] as isize, f[2] as isize);
                    let mut acc = 0.0f32;
                    for (dd, wd) in [(0, 1.0 - t[0]), (1, t[0])] {
                        for (hh, wh) in [(0, 1.0 - t[1]), (1, t[1])] {
                            for (ww, wwt) in [(0, 1.0 - t[2]), (1, t[2])] {
                                let v = at(d0 + dd, h0 + hh, w0 + ww).map_or(0.0, |n| case.image.data[n]);
                                acc += v * wd * wh * wwt;
                            }
                        }
                    }
                    acc
                };
                p += 1;
            }
        }
    }
    // Intensity jitter.
    if rng.chance(aug.p_brightness) {
        let m = rng.range(aug.brightness[0], aug.brightness[1]) as f32;
        image.iter_mut().for_each(|v| *v *= m);
    }
    if rng.chance(aug.p_contrast) {
        let c = rng.range(aug.contrast[0], aug.contrast[1]) as f32;
        let mean = image.iter().sum::<f32>() / image.len() as f32;
        image.iter_mut().for_each(|v| *v = (*v - mean) * c + mean);
    }
    if rng.chance(aug.p_noise) {
        let s = rng.range(0.0, aug.noise_std);
        image.iter_mut().for_each(|v| *v += (s * rng.gaussian()) as f32);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn case() -> TrainingCase {
        let dims = [6, 10, 12];
        let mut g = Grid::zeros(dims);
        let mut classes = vec![0u8; 720];
        for d in 0..6 {
            for h in 0..10 {
                for w in 0..12 {
                    let n = g.index(d, h, w);
                    g.data[n] = w as f32;
                    if (4..6).contains(&h) && (8..10).contains(&w) {
                        classes[n] = 2;
                    }
                }
            }
        }
        TrainingCase::new(g, classes, 3)
    }

    #[test]
    fn foreground_oversampling_finds_the_lesion() {
        let c = case();
        let mut rng = Rng(7);
        let (mut img, mut cls) = (vec![0.0; 4 * 4 * 4], vec![0u8; 64]);
        for _ in 0..20 {
            sample_patch(&c, [4, 4, 4], [1.0; 3], &[], true, &Augmentation::none(), &mut rng, &mut img, &mut cls);
            assert!(cls.contains(&2));
        }
    }

    #[test]
    fn unaugmented_patch_is_a_plain_crop_and_flips_mirror_it() {
        let c = case();
        let mut rng = Rng(1);
        let (mut img, mut cls) = (vec![0.0; 6 * 10 * 12], vec![0u8; 720]);
        sample_patch(&c, [6, 10, 12], [1.0; 3], &[], false, &Augmentation::none(), &mut rng, &mut img, &mut cls);
        assert_eq!(img, c.image.data);
        assert_eq!(cls, c.classes);
        let aug = Augmentation { flips: true, ..Augmentation::none() };
        let mut seen_flip = false;
        for _ in 0..8 {
            sample_patch(&c, [6, 10, 12], [1.0; 3], &[2], false, &aug, &mut rng, &mut img, &mut cls);
            if img[0] == 11.0 {
                seen_flip = true;
                assert_eq!(cls[4 * 12 + 2], 2);
            }
        }
        assert!(seen_flip);
    }
}
