//! Resampling to a target voxel spacing on the same axes: trilinear for CT, nearest for labels.
//!
//! The new grid keeps the first voxel's centre and the axis directions; voxel counts are the old
//! extent divided by the new spacing, rounded (at least 1). Output voxel `n` along an axis samples the
//! input at index `n · new / old`; positions past the last input voxel clamp to it.

use crate::volume::{Volume, spacing_of};
use rayon::prelude::*;

/// How voxel values are interpolated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interpolation {
    /// For intensities.
    Trilinear,
    /// For labels: values are never mixed.
    Nearest,
}

/// The grid `volume` would be resampled onto: its dims and affine.
pub fn target_grid<T>(volume: &Volume<T>, spacing: [f64; 3]) -> ([usize; 3], crate::volume::Affine) {
    let old = spacing_of(&volume.affine);
    let mut affine = volume.affine;
    let mut dims = [1usize; 3];
    for c in 0..3 {
        let scale = spacing[c] / old[c];
        for row in affine.iter_mut().take(3) {
            row[c] *= scale;
        }
        dims[c] = ((volume.dims[c] as f64 * old[c] / spacing[c]).round() as usize).max(1);
    }
    (dims, affine)
}

/// Resamples an intensity or label volume to `spacing` (mm per voxel along i, j, k).
pub fn resample<T>(volume: &Volume<T>, spacing: [f64; 3], how: Interpolation) -> Volume<T>
where
    T: Copy + Send + Sync + Into<f32> + FromF32,
{
    let old = spacing_of(&volume.affine);
    let (dims, affine) = target_grid(volume, spacing);
    let ratio = [spacing[0] / old[0], spacing[1] / old[1], spacing[2] / old[2]];
    // Per axis, per output index: (lower input index, upper input index, weight of the upper).
    let taps = |axis: usize| -> Vec<(usize, usize, f32)> {
        let last = volume.dims[axis] - 1;
        (0..dims[axis])
            .map(|n| {
                let x = (n as f64 * ratio[axis]).min(last as f64);
                match how {
                    Interpolation::Nearest => {
                        let r = (x.round() as usize).min(last);
                        (r, r, 0.0)
                    }
                    Interpolation::Trilinear => {
                        let lo = x.floor() as usize;
                        let hi = (lo + 1).min(last);
                        (lo, hi, (x - lo as f64) as f32)
                    }
                }
            })
            .collect()
    };
    let (ti, tj, tk) = (taps(0), taps(1), taps(2));
    let [nx, ny, _] = volume.dims;
    let at = |i: usize, j: usize, k: usize| -> f32 { volume.data[i + nx * (j + ny * k)].into() };
    let slice_len = dims[0] * dims[1];
    let mut data: Vec<T> = Vec::with_capacity(slice_len * dims[2]);
    data.par_extend((0..dims[2]).into_par_iter().flat_map_iter(|k| {
        let (k0, k1, wk) = tk[k];
        let (ti, tj) = (&ti, &tj);
        (0..dims[1]).flat_map(move |j| {
            let (j0, j1, wj) = tj[j];
            ti.iter().map(move |&(i0, i1, wi)| {
                if how == Interpolation::Nearest {
                    return volume.data[i0 + nx * (j0 + ny * k0)];
                }
                let lerp = |a: f32, b: f32, w: f32| a + (b - a) * w;
                let plane =
                    |k: usize| lerp(lerp(at(i0, j0, k), at(i1, j0, k), wi), lerp(at(i0, j1, k), at(i1, j1, k), wi), wj);
                T::from_f32(lerp(plane(k0), plane(k1), wk))
            })
        })
    }));
    Volume { dims, affine, data }
}

/// Conversion back from an interpolated value: rounded to nearest, saturating.
pub trait FromF32 {
    fn from_f32(v: f32) -> Self;
}

impl FromF32 for i16 {
    fn from_f32(v: f32) -> Self {
        v.round() as i16
    }
}

impl FromF32 for u8 {
    fn from_f32(v: f32) -> Self {
        v.round() as u8
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::IDENTITY;

    #[test]
    fn linear_ramp_is_reproduced_by_trilinear() {
        let mut v = Volume::filled([9, 2, 2], IDENTITY, 0i16);
        for k in 0..2 {
            for j in 0..2 {
                for i in 0..9 {
                    let n = v.index(i, j, k);
                    v.data[n] = (i * 10) as i16;
                }
            }
        }
        let out = resample(&v, [0.5, 1.0, 1.0], Interpolation::Trilinear);
        assert_eq!(out.dims, [18, 2, 2]);
        assert_eq!(out.spacing(), [0.5, 1.0, 1.0]);
        assert_eq!(&out.data[..5], &[0, 5, 10, 15, 20]);
        assert_eq!(out.affine[0][3], v.affine[0][3]);
    }

    #[test]
    fn nearest_never_invents_labels() {
        let mut v = Volume::filled([4, 4, 4], IDENTITY, 0u8);
        for (n, x) in v.data.iter_mut().enumerate() {
            *x = [0, 1, 2][n % 3];
        }
        let out = resample(&v, [0.7, 1.3, 0.4], Interpolation::Nearest);
        assert!(out.data.iter().all(|&x| x <= 2));
        assert_eq!(out.dims, [6, 3, 10]);
    }
}
