//! nnU-Net's CT preprocessing: orientation, crop to the body, resampling to the model's spacing, clip
//! and z-normalisation; and the way back onto the CT's grid.
//!
//! An image here is a [`Grid`]: `f32` voxels in a volume's memory order (i fastest), which is exactly a
//! C-order tensor of shape `[D, H, W]` = `[k, j, i]`.

use crate::model::Normalization;
use surgforge_ct::Volume;
use surgforge_ct::orient::{Reorientation, reorient, reorientation_to_ras};

/// Voxels above this are body (air is about -1000 HU, lung about -850, fat about -100).
pub const BODY_THRESHOLD_HU: f32 = -500.0;

/// A 3D `f32` image, tensor layout `[D, H, W]` (W fastest).
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    pub dims: [usize; 3],
    pub data: Vec<f32>,
}

impl Grid {
    pub fn zeros(dims: [usize; 3]) -> Self {
        Grid { dims, data: vec![0.0; dims[0] * dims[1] * dims[2]] }
    }
    #[inline]
    pub fn index(&self, d: usize, h: usize, w: usize) -> usize {
        (d * self.dims[1] + h) * self.dims[2] + w
    }
}

/// `[i, j, k]` → `[D, H, W]` (and back: the map is its own inverse).
#[inline]
pub fn kji<T: Copy>(a: [T; 3]) -> [T; 3] {
    [a[2], a[1], a[0]]
}

/// A box of voxels: `lo` inclusive, `hi` exclusive, `[i, j, k]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VoxelBox {
    pub lo: [usize; 3],
    pub hi: [usize; 3],
}

impl VoxelBox {
    pub fn dims(&self) -> [usize; 3] {
        [self.hi[0] - self.lo[0], self.hi[1] - self.lo[1], self.hi[2] - self.lo[2]]
    }
}

/// The bounding box of the voxels above `threshold_hu`, grown by `margin` voxels; `None` if there are
/// none (an empty or all-air volume).
pub fn body_box(ct: &Volume<i16>, threshold_hu: f32, margin: usize) -> Option<VoxelBox> {
    let [nx, ny, nz] = ct.dims;
    let mut lo = [usize::MAX; 3];
    let mut hi = [0usize; 3];
    let t = threshold_hu.ceil() as i32;
    for k in 0..nz {
        for j in 0..ny {
            let row = &ct.data[nx * (j + ny * k)..nx * (j + ny * k) + nx];
            let first = row.iter().position(|&v| v as i32 > t);
            if let Some(f) = first {
                let last = row.iter().rposition(|&v| v as i32 > t).unwrap_or(f);
                lo = [lo[0].min(f), lo[1].min(j), lo[2].min(k)];
                hi = [hi[0].max(last + 1), hi[1].max(j + 1), hi[2].max(k + 1)];
            }
        }
    }
    if lo[0] == usize::MAX {
        return None;
    }
    for a in 0..3 {
        lo[a] = lo[a].saturating_sub(margin);
        hi[a] = (hi[a] + margin).min(ct.dims[a]);
    }
    Some(VoxelBox { lo, hi })
}

/// The bounding box of the nonzero voxels (nnU-Net's `crop_to_nonzero`: filling the mask's holes, as
/// it does, leaves the box as it is); `None` if every voxel is 0.
pub fn nonzero_box(ct: &Volume<i16>) -> Option<VoxelBox> {
    let [nx, ny, nz] = ct.dims;
    let mut lo = [usize::MAX; 3];
    let mut hi = [0usize; 3];
    for k in 0..nz {
        for j in 0..ny {
            let row = &ct.data[nx * (j + ny * k)..nx * (j + ny * k) + nx];
            if let Some(f) = row.iter().position(|&v| v != 0) {
                let last = row.iter().rposition(|&v| v != 0).unwrap_or(f);
                lo = [lo[0].min(f), lo[1].min(j), lo[2].min(k)];
                hi = [hi[0].max(last + 1), hi[1].max(j + 1), hi[2].max(k + 1)];
            }
        }
    }
    (lo[0] != usize::MAX).then_some(VoxelBox { lo, hi })
}

/// The voxels of `v` inside `b`, with the affine moved so world positions stay the same.
pub fn crop<T: Copy>(v: &Volume<T>, b: VoxelBox) -> Volume<T> {
    let d = b.dims();
    let mut data = Vec::with_capacity(d[0] * d[1] * d[2]);
    for k in b.lo[2]..b.hi[2] {
        for j in b.lo[1]..b.hi[1] {
            let start = v.index(b.lo[0], j, k);
            data.extend_from_slice(&v.data[start..start + d[0]]);
        }
    }
    let mut affine = v.affine;
    let origin = v.world([b.lo[0] as f64, b.lo[1] as f64, b.lo[2] as f64]);
    for (r, o) in origin.iter().enumerate() {
        affine[r][3] = *o;
    }
    Volume { dims: d, affine, data }
}

/// Pastes `part` into `whole` at `b.lo`.
pub fn paste<T: Copy>(whole: &mut Volume<T>, part: &Volume<T>, b: VoxelBox) {
    let d = b.dims();
    for k in 0..d[2] {
        for j in 0..d[1] {
            let dst = whole.index(b.lo[0], b.lo[1] + j, b.lo[2] + k);
            let src = part.index(0, j, k);
            whole.data[dst..dst + d[0]].copy_from_slice(&part.data[src..src + d[0]]);
        }
    }
}

/// The RAS+ view of a volume and how to get back: [`to_ras`] and [`from_ras`].
pub fn ras_reorientation<T>(v: &Volume<T>) -> Reorientation {
    reorientation_to_ras(&v.affine)
}

pub fn to_ras<T: Copy + Default + Send + Sync>(v: &Volume<T>) -> Volume<T> {
    reorient(v, ras_reorientation(v))
}

/// Undoes `r` (as [`to_ras`] applied it to a volume with dims `dims_in` and affine `affine_in`) on `ras`.
pub fn from_ras<T: Copy>(
    ras: &Volume<T>,
    r: Reorientation,
    dims_in: [usize; 3],
    affine_in: surgforge_ct::Affine,
) -> Volume<T> {
    if r.is_identity() {
        return Volume { dims: dims_in, affine: affine_in, data: ras.data.clone() };
    }
    let mut data = Vec::with_capacity(ras.data.len());
    let mut o = [0usize; 3];
    for k in 0..dims_in[2] {
        for j in 0..dims_in[1] {
            for i in 0..dims_in[0] {
                let input = [i, j, k];
                for (n, on) in o.iter_mut().enumerate() {
                    let a = r.axis[n];
                    *on = if r.flip[n] { dims_in[a] - 1 - input[a] } else { input[a] };
                }
                data.push(ras.data[ras.index(o[0], o[1], o[2])]);
            }
        }
    }
    Volume { dims: dims_in, affine: affine_in, data }
}

/// The grid size `dims` (`[i, j, k]`, spacing `from`) takes at spacing `to`, as `surgforge_ct::resample`
/// rounds it: the extent divided by the new spacing, at least 1.
pub fn resampled_dims(dims: [usize; 3], from: [f64; 3], to: [f64; 3]) -> [usize; 3] {
    let mut out = [1; 3];
    for a in 0..3 {
        out[a] = ((dims[a] as f64 * from[a] / to[a]).round() as usize).max(1);
    }
    out
}

/// Linear interpolation taps along one axis: output index `n` samples input position `n · ratio`
/// (clamped to the last voxel), as `surgforge_ct::resample` does.
fn taps(n_out: usize, n_in: usize, ratio: f64) -> Vec<(usize, usize, f32)> {
    let last = n_in - 1;
    (0..n_out)
        .map(|n| {
            let x = (n as f64 * ratio).min(last as f64);
            let lo = x.floor() as usize;
            (lo, (lo + 1).min(last), (x - lo as f64) as f32)
        })
        .collect()
}

/// Resamples the CT (`[i, j, k]` spacing `from`) trilinearly onto `dims_out` voxels at `to` and
/// normalises it: the network's input as a [`Grid`].
pub fn resample_normalise(ct: &Volume<i16>, from: [f64; 3], to: [f64; 3], norm: &Normalization) -> Grid {
    let dims_out = resampled_dims(ct.dims, from, to);
    let [nx, ny, _] = ct.dims;
    let t: Vec<Vec<(usize, usize, f32)>> = (0..3).map(|a| taps(dims_out[a], ct.dims[a], to[a] / from[a])).collect();
    let at = |i: usize, j: usize, k: usize| ct.data[i + nx * (j + ny * k)] as f32;
    let mut data = Vec::with_capacity(dims_out.iter().product());
    for &(k0, k1, wk) in &t[2] {
        for &(j0, j1, wj) in &t[1] {
            for &(i0, i1, wi) in &t[0] {
                let lerp = |a: f32, b: f32, w: f32| a + (b - a) * w;
                let plane =
                    |k| lerp(lerp(at(i0, j0, k), at(i1, j0, k), wi), lerp(at(i0, j1, k), at(i1, j1, k), wi), wj);
                data.push(norm.apply(lerp(plane(k0), plane(k1), wk)));
            }
        }
    }
    Grid { dims: kji(dims_out), data }
}

/// Nearest-neighbour label resampling with the same taps as [`resample_normalise`].
pub fn resample_labels(labels: &Volume<u8>, from: [f64; 3], to: [f64; 3]) -> Vec<u8> {
    let dims_out = resampled_dims(labels.dims, from, to);
    let t: Vec<Vec<usize>> = (0..3)
        .map(|a| {
            let last = labels.dims[a] - 1;
            (0..dims_out[a]).map(|n| ((n as f64 * to[a] / from[a]).round() as usize).min(last)).collect()
        })
        .collect();
    let mut out = Vec::with_capacity(dims_out.iter().product());
    for &k in &t[2] {
        for &j in &t[1] {
            for &i in &t[0] {
                out.push(labels.get(i, j, k));
            }
        }
    }
    out
}

/// Foreground intensity statistics as nnU-Net collects them for CT: the `percentiles` of the HU of
/// every labelled voxel (label > 0) of every case, their mean and standard deviation.
pub fn foreground_normalization<'a>(
    cases: impl IntoIterator<Item = (&'a Volume<i16>, &'a Volume<u8>)>,
    percentiles: [f32; 2],
) -> Option<Normalization> {
    let mut values: Vec<f32> = Vec::new();
    for (ct, labels) in cases {
        values.extend(ct.data.iter().zip(&labels.data).filter(|(_, l)| **l > 0).map(|(v, _)| *v as f32));
    }
    if values.is_empty() {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = values.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
    values.sort_unstable_by(f32::total_cmp);
    let pick = |p: f32| values[(((p as f64 / 100.0) * (n - 1.0)).round() as usize).min(values.len() - 1)];
    Some(Normalization {
        clip_hu: [pick(percentiles[0]), pick(percentiles[1])],
        percentiles,
        mean: mean as f32,
        std: var.sqrt().max(1e-3) as f32,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use surgforge_ct::volume::IDENTITY;

    #[test]
    fn body_box_finds_the_body_and_none_for_air() {
        let mut v = Volume::filled([10, 8, 6], IDENTITY, -1000i16);
        assert_eq!(body_box(&v, BODY_THRESHOLD_HU, 1), None);
        let n = v.index(3, 2, 4);
        v.data[n] = 40;
        let n = v.index(5, 6, 1);
        v.data[n] = 40;
        assert_eq!(body_box(&v, BODY_THRESHOLD_HU, 0), Some(VoxelBox { lo: [3, 2, 1], hi: [6, 7, 5] }));
        assert_eq!(body_box(&v, BODY_THRESHOLD_HU, 1), Some(VoxelBox { lo: [2, 1, 0], hi: [7, 8, 6] }));
    }

    #[test]
    fn crop_and_paste_round_trip_and_keep_world_positions() {
        let mut v = Volume::filled([5, 4, 3], IDENTITY, 0u8);
        for (n, x) in v.data.iter_mut().enumerate() {
            *x = n as u8;
        }
        let b = VoxelBox { lo: [1, 1, 1], hi: [4, 3, 3] };
        let c = crop(&v, b);
        assert_eq!(c.dims, [3, 2, 2]);
        assert_eq!(c.get(0, 0, 0), v.get(1, 1, 1));
        assert_eq!(c.world([0.0, 0.0, 0.0]), v.world([1.0, 1.0, 1.0]));
        let mut w = Volume::filled([5, 4, 3], IDENTITY, 0u8);
        paste(&mut w, &c, b);
        assert_eq!(w.get(3, 2, 2), v.get(3, 2, 2));
        assert_eq!(w.get(0, 0, 0), 0);
    }

    #[test]
    fn ras_round_trip_restores_the_grid() {
        let mut a = IDENTITY;
        a[0][0] = -1.0;
        a[1][1] = 0.0;
        a[1][2] = 2.0;
        a[2][2] = 0.0;
        a[2][1] = -1.5;
        let mut v = Volume::filled([4, 3, 2], a, 0i16);
        for (n, x) in v.data.iter_mut().enumerate() {
            *x = n as i16;
        }
        let r = ras_reorientation(&v);
        let ras = to_ras(&v);
        let back = from_ras(&ras, r, v.dims, v.affine);
        assert_eq!(back, v);
    }

    #[test]
    fn resampling_at_the_same_spacing_is_the_identity() {
        let mut v = Volume::filled([4, 3, 2], IDENTITY, 0i16);
        for (n, x) in v.data.iter_mut().enumerate() {
            *x = n as i16 * 10;
        }
        let norm = Normalization { clip_hu: [-1000.0, 1000.0], percentiles: [0.5, 99.5], mean: 0.0, std: 10.0 };
        let g = resample_normalise(&v, [1.0; 3], [1.0; 3], &norm);
        assert_eq!(g.dims, [2, 3, 4]);
        assert_eq!(g.data[g.index(1, 2, 3)], v.get(3, 2, 1) as f32 / 10.0);
        let half = resample_normalise(&v, [1.0; 3], [0.5, 1.0, 1.0], &norm);
        assert_eq!(half.dims, [2, 3, 8]);
        assert_eq!(half.data[1], 0.5);
    }
}
