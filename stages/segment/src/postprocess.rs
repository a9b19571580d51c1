//! Post-processing of a predicted label map, as nnU-Net's KiTS configuration does it: keep the largest
//! kidney components (at most two), drop lesions that touch no kidney, fill enclosed holes.

use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// What [`postprocess`] does. Defaults: at most two kidneys, each at least a tenth of the largest;
/// lesions must touch a kidney; holes filled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct PostProcess {
    /// Kidney components kept, largest first (0 keeps all).
    pub max_kidneys: usize,
    /// A kidney component smaller than this fraction of the largest one is dropped.
    #[schemars(range(min = 0))]
    pub min_kidney_fraction: f64,
    /// Drop tumour / cyst components that share no face with a kept kidney.
    pub lesions_touch_kidney: bool,
    /// Give background pockets enclosed by labels the label around them.
    pub fill_holes: bool,
}

impl Default for PostProcess {
    fn default() -> Self {
        PostProcess { max_kidneys: 2, min_kidney_fraction: 0.1, lesions_touch_kidney: true, fill_holes: true }
    }
}

/// The 6-neighbours of voxel `n` in a grid `[nx, ny, nz]` (i fastest).
#[inline]
fn neighbours(n: usize, dims: [usize; 3], out: &mut [usize; 6]) -> usize {
    let [nx, ny, nz] = dims;
    let (i, j, k) = (n % nx, (n / nx) % ny, n / (nx * ny));
    let mut c = 0;
    if i > 0 {
        out[c] = n - 1;
        c += 1;
    }
    if i + 1 < nx {
        out[c] = n + 1;
        c += 1;
    }
    if j > 0 {
        out[c] = n - nx;
        c += 1;
    }
    if j + 1 < ny {
        out[c] = n + nx;
        c += 1;
    }
    if k > 0 {
        out[c] = n - nx * ny;
        c += 1;
    }
    if k + 1 < nz {
        out[c] = n + nx * ny;
        c += 1;
    }
    c
}

/// 6-connected components of the voxels where `inside` holds: a component id per voxel
/// (`u32::MAX` outside) and each component's voxel count.
pub fn components(dims: [usize; 3], inside: impl Fn(usize) -> bool) -> (Vec<u32>, Vec<usize>) {
    let len = dims[0] * dims[1] * dims[2];
    let mut id = vec![u32::MAX; len];
    let mut sizes = Vec::new();
    let mut queue = VecDeque::new();
    let mut nb = [0usize; 6];
    for seed in 0..len {
        if id[seed] != u32::MAX || !inside(seed) {
            continue;
        }
        let c = sizes.len() as u32;
        id[seed] = c;
        queue.push_back(seed);
        let mut size = 0;
        while let Some(n) = queue.pop_front() {
            size += 1;
            let m = neighbours(n, dims, &mut nb);
            for &q in &nb[..m] {
                if id[q] == u32::MAX && inside(q) {
                    id[q] = c;
                    queue.push_back(q);
                }
            }
        }
        sizes.push(size);
    }
    (id, sizes)
}

/// Applies `p` in place to `labels` (a grid `[nx, ny, nz]`, i fastest) whose kidney label is `kidney`.
pub fn postprocess(labels: &mut [u8], dims: [usize; 3], kidney: u8, p: &PostProcess) {
    let mut nb = [0usize; 6];
    if p.max_kidneys > 0 {
        let (id, sizes) = components(dims, |n| labels[n] == kidney);
        let mut order: Vec<usize> = (0..sizes.len()).collect();
        order.sort_by(|&a, &b| sizes[b].cmp(&sizes[a]).then(a.cmp(&b)));
        let largest = order.first().map_or(0, |&c| sizes[c]) as f64;
        let mut keep = vec![false; sizes.len()];
        for &c in order.iter().take(p.max_kidneys) {
            keep[c] = sizes[c] as f64 >= p.min_kidney_fraction * largest;
        }
        for (l, &c) in labels.iter_mut().zip(&id) {
            if c != u32::MAX && !keep[c as usize] {
                *l = 0;
            }
        }
    }
    if p.lesions_touch_kidney {
        let (id, sizes) = components(dims, |n| labels[n] != 0 && labels[n] != kidney);
        let mut touches = vec![false; sizes.len()];
        for n in 0..labels.len() {
            if id[n] != u32::MAX && !touches[id[n] as usize] {
                let m = neighbours(n, dims, &mut nb);
                touches[id[n] as usize] = nb[..m].iter().any(|&q| labels[q] == kidney);
            }
        }
        for (l, &c) in labels.iter_mut().zip(&id) {
            if c != u32::MAX && !touches[c as usize] {
                *l = 0;
            }
        }
    }
    if p.fill_holes {
        let (id, sizes) = components(dims, |n| labels[n] == 0);
        // A background component touching the grid's border is outside, not a hole.
        let [nx, ny, nz] = dims;
        let mut enclosed = vec![true; sizes.len()];
        for (n, &c) in id.iter().enumerate() {
            if c == u32::MAX {
                continue;
            }
            let (i, j, k) = (n % nx, (n / nx) % ny, n / (nx * ny));
            if i == 0 || j == 0 || k == 0 || i + 1 == nx || j + 1 == ny || k + 1 == nz {
                enclosed[c as usize] = false;
            }
        }
        if enclosed.iter().any(|&e| e) {
            // The label each hole borders most.
            let mut votes: Vec<[usize; 256]> = vec![[0; 256]; sizes.len()];
            for (n, &c) in id.iter().enumerate() {
                if c != u32::MAX && enclosed[c as usize] {
                    let m = neighbours(n, dims, &mut nb);
                    for &q in &nb[..m] {
                        if labels[q] != 0 {
                            votes[c as usize][labels[q] as usize] += 1;
                        }
                    }
                }
            }
            let fill: Vec<u8> = votes
                .iter()
                .map(|v| {
                    v.iter().enumerate().max_by_key(|&(l, &c)| (c, std::cmp::Reverse(l))).map_or(0, |(l, _)| l as u8)
                })
                .collect();
            for (l, &c) in labels.iter_mut().zip(&id) {
                if c != u32::MAX && enclosed[c as usize] {
                    *l = fill[c as usize];
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube(labels: &mut [u8], dims: [usize; 3], lo: [usize; 3], hi: [usize; 3], v: u8) {
        for k in lo[2]..hi[2] {
            for j in lo[1]..hi[1] {
                for i in lo[0]..hi[0] {
                    labels[i + dims[0] * (j + dims[1] * k)] = v;
                }
            }
        }
    }

    #[test]
    fn keeps_two_kidneys_drops_specks_and_floating_tumours_fills_holes() {
        let dims = [30, 12, 12];
        let mut l = vec![0u8; 30 * 12 * 12];
        cube(&mut l, dims, [1, 1, 1], [8, 8, 8], 1); // kidney A, 343 voxels
        cube(&mut l, dims, [3, 3, 3], [5, 5, 5], 0); // a hole in it
        cube(&mut l, dims, [10, 1, 1], [16, 7, 7], 1); // kidney B, 216
        cube(&mut l, dims, [18, 1, 1], [22, 5, 5], 1); // third kidney component, 64: dropped
        cube(&mut l, dims, [25, 2, 2], [26, 3, 3], 1); // speck: dropped
        cube(&mut l, dims, [8, 2, 2], [10, 4, 4], 2); // tumour touching A and B: kept
        cube(&mut l, dims, [24, 8, 8], [28, 11, 11], 2); // floating tumour: dropped
        postprocess(&mut l, dims, 1, &PostProcess::default());
        let count = |v: u8| l.iter().filter(|&&x| x == v).count();
        assert_eq!(count(1), 343 + 216);
        assert_eq!(count(2), 8);
        let (_, sizes) = components(dims, |n| l[n] == 1);
        assert_eq!(sizes.len(), 2);
    }

    #[test]
    fn small_second_component_is_dropped_by_fraction() {
        let dims = [20, 10, 10];
        let mut l = vec![0u8; 2000];
        cube(&mut l, dims, [1, 1, 1], [9, 9, 9], 1);
        cube(&mut l, dims, [12, 1, 1], [14, 3, 3], 1);
        postprocess(&mut l, dims, 1, &PostProcess::default());
        assert_eq!(l.iter().filter(|&&x| x == 1).count(), 512);
    }
}
