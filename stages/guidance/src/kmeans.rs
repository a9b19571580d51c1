//! The EM initialisation: k-means++ seeding (Arthur and Vassilvitskii 2007) from a seeded
//! [`SplitMix64`], a few Lloyd iterations, and the hard assignment's sufficient statistics, which the
//! first M-step turns into weights, means and covariances (as scikit-learn's `init_params='kmeans'`,
//! with a bounded number of Lloyd iterations). Parallel over chunks, reduced in chunk order:
//! deterministic for any number of threads.

use rayon::prelude::*;
use surgforge_contract::SplitMix64;

use crate::kernel::{Blocked, CHUNK_BLOCKS, LANES, accumulate, reduce_lanes, stats_len};

fn sample(data: &Blocked, row: usize, out: &mut [f64]) {
    let (b, s) = (row / LANES, row % LANES);
    for (i, o) in out.iter_mut().enumerate() {
        *o = data.data[(b * data.d + i) * LANES + s];
    }
}

/// Index of the nearest center (ties to the lower index) and the squared distance.
#[inline(always)]
fn nearest(x: &[f64], centers: &[f64], d: usize) -> (usize, f64) {
    let mut best = (0, f64::INFINITY);
    for (k, c) in centers.chunks_exact(d).enumerate() {
        let mut s = 0.0;
        for i in 0..d {
            let t = x[i] - c[i];
            s += t * t;
        }
        if s < best.1 {
            best = (k, s);
        }
    }
    best
}

fn chunk_rows(data: &Blocked, c: usize) -> std::ops::Range<usize> {
    let lo = c * CHUNK_BLOCKS * LANES;
    lo..(lo + CHUNK_BLOCKS * LANES).min(data.n)
}

fn n_chunks(data: &Blocked) -> usize {
    data.n_blocks().div_ceil(CHUNK_BLOCKS)
}

/// k-means++ seeding: `k` centers (`k × d`), each a sample, the first uniform and each next one drawn
/// with probability proportional to its squared distance to the nearest center so far.
pub fn plus_plus(data: &Blocked, k: usize, rng: &mut SplitMix64) -> Vec<f64> {
    let d = data.d;
    let mut centers = vec![0.0; k * d];
    sample(data, rng.below(data.n), &mut centers[..d]);
    let mut d2 = vec![f64::INFINITY; data.n];
    for c in 1..k {
        let last = centers[(c - 1) * d..c * d].to_vec();
        d2.par_chunks_mut(CHUNK_BLOCKS * LANES).enumerate().for_each(|(ci, part)| {
            let mut x = [0.0; crate::kernel::MAX_DIM];
            for (j, v) in part.iter_mut().enumerate() {
                sample(data, ci * CHUNK_BLOCKS * LANES + j, &mut x[..d]);
                let (_, s) = nearest(&x[..d], &last, d);
                if s < *v {
                    *v = s;
                }
            }
        });
        let total: f64 = d2.iter().sum();
        let pick = if total > 0.0 && total.is_finite() {
            let target = rng.uniform() * total;
            let mut acc = 0.0;
            let mut pick = data.n - 1;
            for (i, v) in d2.iter().enumerate() {
                acc += v;
                if acc > target {
                    pick = i;
                    break;
                }
            }
            pick
        } else {
            rng.below(data.n)
        };
        sample(data, pick, &mut centers[c * d..(c + 1) * d]);
    }
    centers
}

/// Lloyd iterations (at most `iterations`, fewer when the centers stop moving); an empty cluster
/// keeps its center.
pub fn lloyd(data: &Blocked, mut centers: Vec<f64>, iterations: usize) -> Vec<f64> {
    let d = data.d;
    let k = centers.len() / d;
    for _ in 0..iterations {
        let parts: Vec<Vec<f64>> = (0..n_chunks(data))
            .into_par_iter()
            .map(|c| {
                let mut acc = vec![0.0; k * (1 + d)];
                let mut x = [0.0; crate::kernel::MAX_DIM];
                for row in chunk_rows(data, c) {
                    sample(data, row, &mut x[..d]);
                    let (j, _) = nearest(&x[..d], &centers, d);
                    let a = &mut acc[j * (1 + d)..(j + 1) * (1 + d)];
                    a[0] += 1.0;
                    for i in 0..d {
                        a[1 + i] += x[i];
                    }
                }
                acc
            })
            .collect();
        let mut acc = vec![0.0; k * (1 + d)];
        for p in parts {
            for (a, v) in acc.iter_mut().zip(p) {
                *a += v;
            }
        }
        let mut moved = false;
        for j in 0..k {
            let a = &acc[j * (1 + d)..(j + 1) * (1 + d)];
            if a[0] > 0.0 {
                for i in 0..d {
                    let v = a[1 + i] / a[0];
                    moved |= v != centers[j * d + i];
                    centers[j * d + i] = v;
                }
            }
        }
        if !moved {
            break;
        }
    }
    centers
}

/// The sufficient statistics (`k × stats_len(d)`, as [`crate::kernel::pass`] gives) of the hard
/// assignment of every sample to its nearest center.
pub fn hard_stats(data: &Blocked, centers: &[f64]) -> Vec<f64> {
    let d = data.d;
    let k = centers.len() / d;
    let sl = stats_len(d);
    let nb = data.n_blocks();
    let parts: Vec<Vec<f64>> = (0..nb.div_ceil(CHUNK_BLOCKS))
        .into_par_iter()
        .map(|c| {
            let mut acc = vec![0.0; k * sl * LANES];
            let mut x = [0.0; crate::kernel::MAX_DIM];
            for b in c * CHUNK_BLOCKS..((c + 1) * CHUNK_BLOCKS).min(nb) {
                let mut owner = [usize::MAX; LANES];
                for (s, o) in owner.iter_mut().enumerate().take(data.valid(b)) {
                    sample(data, b * LANES + s, &mut x[..d]);
                    *o = nearest(&x[..d], centers, d).0;
                }
                let block = &data.data[b * d * LANES..(b + 1) * d * LANES];
                for j in 0..k {
                    if !owner.contains(&j) {
                        continue;
                    }
                    let mut r = [0.0; LANES];
                    for s in 0..LANES {
                        r[s] = if owner[s] == j { 1.0 } else { 0.0 };
                    }
                    accumulate(d, block, &r, &mut acc[j * sl * LANES..(j + 1) * sl * LANES]);
                }
            }
            reduce_lanes(&acc)
        })
        .collect();
    let mut out = vec![0.0; k * sl];
    for p in parts {
        for (a, v) in out.iter_mut().zip(p) {
            *a += v;
        }
    }
    out
}
