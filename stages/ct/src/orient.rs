//! Reorientation to RAS+ by axis permutation and flips only: voxel values move, never change, and the
//! new affine is the old one composed with an exact integer transform.

use crate::volume::{Affine, Volume, matmul};
use serde::Serialize;

/// How each output axis (R, A, S) is taken from the input: `axis[n]` is the input voxel axis that
/// becomes output axis `n`, and `flip[n]` whether it runs backwards.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Reorientation {
    pub axis: [usize; 3],
    pub flip: [bool; 3],
}

impl Reorientation {
    /// Whether this leaves the volume as it is.
    pub fn is_identity(&self) -> bool {
        self.axis == [0, 1, 2] && self.flip == [false; 3]
    }
}

/// The orientation code of an affine, nibabel's `aff2axcodes` (e.g. "LPS", "RAS"): for each voxel axis,
/// the world direction it points to most.
pub fn axcodes(affine: &Affine) -> String {
    let r = reorientation_to_ras(affine);
    let mut codes = [' '; 3];
    for out in 0..3 {
        let input = r.axis[out];
        codes[input] = match (out, r.flip[out]) {
            (0, false) => 'R',
            (0, true) => 'L',
            (1, false) => 'A',
            (1, true) => 'P',
            (2, false) => 'S',
            _ => 'I',
        };
    }
    codes.iter().collect()
}

/// The permutation and flips that bring `affine`'s voxel axes closest to R, A, S, as nibabel's
/// `io_orientation` chooses them: each world axis goes to the voxel axis whose direction has the
/// largest component along it, the strongest pairing first.
pub fn reorientation_to_ras(affine: &Affine) -> Reorientation {
    // Normalised column directions.
    let mut dir = [[0.0f64; 3]; 3]; // dir[voxel axis][world axis]
    for (c, d) in dir.iter_mut().enumerate() {
        let n = (0..3).map(|r| affine[r][c] * affine[r][c]).sum::<f64>().sqrt();
        for (r, v) in d.iter_mut().enumerate() {
            *v = if n > 0.0 { affine[r][c] / n } else { 0.0 };
        }
    }
    let mut axis = [usize::MAX; 3];
    let mut flip = [false; 3];
    let mut used_voxel = [false; 3];
    let mut used_world = [false; 3];
    for _ in 0..3 {
        let mut best = (-1.0, 0, 0);
        for (v, d) in dir.iter().enumerate() {
            for (w, &x) in d.iter().enumerate() {
                if !used_voxel[v] && !used_world[w] && x.abs() > best.0 {
                    best = (x.abs(), v, w);
                }
            }
        }
        let (_, v, w) = best;
        used_voxel[v] = true;
        used_world[w] = true;
        axis[w] = v;
        flip[w] = dir[v][w] < 0.0;
    }
    Reorientation { axis, flip }
}

/// Applies `r` to `volume`: the output's voxel `(o0, o1, o2)` is the input voxel at
/// `in[axis[n]] = flip[n] ? dims_in[axis[n]] - 1 - o_n : o_n`. A copy even when `r` is the identity:
/// [`reorient_owned`] avoids it.
pub fn reorient<T: Copy + Default + Send + Sync>(volume: &Volume<T>, r: Reorientation) -> Volume<T> {
    if r.is_identity() {
        return volume.clone();
    }
    let (dims, affine) = reoriented_grid(volume, r);
    Volume { dims, affine, data: reoriented_data(volume, r, dims) }
}

/// [`reorient`] taking the volume: returned as it is when `r` is the identity (a RAS+ file), flipped in
/// place when `r` only flips axes (an LPS file, the commonest other case), copied otherwise.
pub fn reorient_owned<T: Copy + Default + Send + Sync>(mut volume: Volume<T>, r: Reorientation) -> Volume<T> {
    if r.is_identity() {
        return volume;
    }
    if r.axis != [0, 1, 2] {
        return reorient(&volume, r);
    }
    let (dims, affine) = reoriented_grid(&volume, r);
    flip_in_place(&mut volume.data, dims, r.flip);
    Volume { dims, affine, data: volume.data }
}

/// Reverses the axes `flip` of `data` (dims `d`, x fastest) in place: rows and row order within each
/// slice in parallel, then slices pairwise.
fn flip_in_place<T: Copy + Send + Sync>(data: &mut [T], d: [usize; 3], flip: [bool; 3]) {
    use rayon::prelude::*;
    let (nx, ny) = (d[0], d[1]);
    let plane = nx * ny;
    if plane == 0 || data.is_empty() {
        return;
    }
    if flip[0] || flip[1] {
        data.par_chunks_mut(plane).for_each(|slice| {
            if flip[0] {
                slice.chunks_exact_mut(nx).for_each(|row| row.reverse());
            }
            if flip[1] {
                for j in 0..ny / 2 {
                    let (front, back) = slice.split_at_mut((ny - 1 - j) * nx);
                    front[j * nx..(j + 1) * nx].swap_with_slice(&mut back[..nx]);
                }
            }
        });
    }
    if flip[2] {
        let nz = d[2];
        let (front, back) = data.split_at_mut(nz / 2 * plane);
        // Slice k of the front half trades with slice nz - 1 - k: the back half's slices reversed.
        let back_start = back.len() - nz / 2 * plane;
        front
            .par_chunks_mut(plane)
            .zip(back[back_start..].par_chunks_mut(plane).rev())
            .for_each(|(a, b)| a.swap_with_slice(b));
    }
}

/// The output's dims and affine.
fn reoriented_grid<T>(volume: &Volume<T>, r: Reorientation) -> ([usize; 3], Affine) {
    let din = volume.dims;
    let dout = [din[r.axis[0]], din[r.axis[1]], din[r.axis[2]]];
    // Index transform: input index = M · [output index, 1].
    let mut m: Affine = [[0.0; 4]; 4];
    m[3][3] = 1.0;
    for n in 0..3 {
        let a = r.axis[n];
        if r.flip[n] {
            m[a][n] = -1.0;
            m[a][3] = (din[a] - 1) as f64;
        } else {
            m[a][n] = 1.0;
        }
    }
    (dout, matmul(&volume.affine, &m))
}

/// The voxels in the output's order: output slices (along axis 2) in parallel, each row a contiguous
/// copy (forwards or backwards) when the output's fastest axis is the input's.
fn reoriented_data<T: Copy + Default + Send + Sync>(volume: &Volume<T>, r: Reorientation, dout: [usize; 3]) -> Vec<T> {
    use rayon::prelude::*;
    let din = volume.dims;
    // Strides of the input along each output axis.
    let stride_in = [1isize, din[0] as isize, (din[0] * din[1]) as isize];
    let mut step = [0isize; 3];
    let mut start = 0isize;
    for (n, s) in step.iter_mut().enumerate() {
        let a = r.axis[n];
        if r.flip[n] {
            *s = -stride_in[a];
            start += (din[a] as isize - 1) * stride_in[a];
        } else {
            *s = stride_in[a];
        }
    }
    let src = &volume.data;
    let (nx, ny) = (dout[0], dout[1]);
    // Zeroed (calloc: untouched pages stay unmapped) and advised for huge pages, as the readers' buffers.
    let mut data: Vec<T> = crate::nifti::huge::zeroed(volume.data.len());
    data.par_chunks_mut(nx * ny).enumerate().for_each(|(k, slice)| {
        for (j, row) in slice.chunks_exact_mut(nx).enumerate() {
            let base = start + k as isize * step[2] + j as isize * step[1];
            match step[0] {
                1 => row.copy_from_slice(&src[base as usize..base as usize + nx]),
                -1 => {
                    let from = &src[base as usize + 1 - nx..=base as usize];
                    for (d, &v) in row.iter_mut().zip(from.iter().rev()) {
                        *d = v;
                    }
                }
                s => {
                    for (i, d) in row.iter_mut().enumerate() {
                        *d = src[(base + i as isize * s) as usize];
                    }
                }
            }
        }
    });
    data
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::IDENTITY;

    fn numbered(dims: [usize; 3], affine: Affine) -> Volume<u32> {
        let mut v = Volume::filled(dims, affine, 0u32);
        for (n, x) in v.data.iter_mut().enumerate() {
            *x = n as u32;
        }
        v
    }

    /// Every voxel keeps its world position: the same value sits at the same world point.
    fn assert_world_preserved(before: &Volume<u32>, after: &Volume<u32>) {
        for k in 0..after.dims[2] {
            for j in 0..after.dims[1] {
                for i in 0..after.dims[0] {
                    let w = after.world([i as f64, j as f64, k as f64]);
                    let n = after.get(i, j, k) as usize;
                    let (ii, jj, kk) = (
                        n % before.dims[0],
                        (n / before.dims[0]) % before.dims[1],
                        n / (before.dims[0] * before.dims[1]),
                    );
                    let w0 = before.world([ii as f64, jj as f64, kk as f64]);
                    for d in 0..3 {
                        assert!((w[d] - w0[d]).abs() < 1e-9, "{w:?} vs {w0:?}");
                    }
                }
            }
        }
    }

    /// Every one of the 48 axis permutations and flips against the definition, voxel by voxel.
    #[test]
    fn every_orientation_matches_the_definition() {
        // Odd and even sizes along every axis (the in-place flips pair rows and slices).
        for dims in [[5, 3, 4], [4, 2, 3]] {
            every_orientation_of(numbered(dims, IDENTITY));
        }
    }

    fn every_orientation_of(v: Volume<u32>) {
        let perms = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
        for axis in perms {
            for f in 0..8 {
                let r = Reorientation { axis, flip: [f & 1 != 0, f & 2 != 0, f & 4 != 0] };
                let out = reorient(&v, r);
                let d = out.dims;
                assert_eq!(d, [v.dims[axis[0]], v.dims[axis[1]], v.dims[axis[2]]]);
                for o2 in 0..d[2] {
                    for o1 in 0..d[1] {
                        for o0 in 0..d[0] {
                            let o = [o0, o1, o2];
                            let mut i = [0usize; 3];
                            for n in 0..3 {
                                i[axis[n]] = if r.flip[n] { v.dims[axis[n]] - 1 - o[n] } else { o[n] };
                            }
                            let want = v.data[i[0] + v.dims[0] * (i[1] + v.dims[1] * i[2])];
                            assert_eq!(out.data[o0 + d[0] * (o1 + d[1] * o2)], want, "{r:?}");
                        }
                    }
                }
                assert_eq!(reorient_owned(v.clone(), r), out);
            }
        }
        let id = Reorientation { axis: [0, 1, 2], flip: [false; 3] };
        assert_eq!(reorient_owned(v.clone(), id), v);
    }

    #[test]
    fn lps_is_flipped_in_x_and_y() {
        let a: Affine = [[-0.8, 0.0, 0.0, 10.0], [0.0, -0.8, 0.0, 20.0], [0.0, 0.0, 2.5, 30.0], [0.0, 0.0, 0.0, 1.0]];
        assert_eq!(axcodes(&a), "LPS");
        let v = numbered([3, 4, 5], a);
        let r = reorientation_to_ras(&a);
        assert_eq!(r, Reorientation { axis: [0, 1, 2], flip: [true, true, false] });
        let out = reorient(&v, r);
        assert_eq!(axcodes(&out.affine), "RAS");
        assert_eq!(out.affine[0][0], 0.8);
        assert_eq!(out.affine[0][3], 10.0 - 0.8 * 2.0);
        assert_world_preserved(&v, &out);
    }

    #[test]
    fn kits19_axial_first_layout_is_permuted() {
        // KiTS19: voxel axis 0 is axial (S→I), axes 1 and 2 in-plane.
        let a: Affine = [[0.0, 0.0, -0.78, 0.0], [0.0, -0.78, 0.0, 0.0], [-5.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        assert_eq!(axcodes(&a), "IPL");
        let v = numbered([6, 4, 3], a);
        let out = reorient(&v, reorientation_to_ras(&a));
        assert_eq!(out.dims, [3, 4, 6]);
        assert_eq!(axcodes(&out.affine), "RAS");
        assert_world_preserved(&v, &out);
    }

    #[test]
    fn ras_is_untouched() {
        let v = numbered([2, 3, 4], IDENTITY);
        let r = reorientation_to_ras(&IDENTITY);
        assert!(r.is_identity());
        assert_eq!(reorient(&v, r), v);
    }

    #[test]
    fn oblique_axes_pick_the_dominant_direction() {
        let (s, c) = (0.4f64.sin(), 0.4f64.cos());
        let a: Affine = [[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        assert_eq!(axcodes(&a), "RAI");
        let v = numbered([3, 3, 3], a);
        assert_world_preserved(&v, &reorient(&v, reorientation_to_ras(&a)));
    }
}
