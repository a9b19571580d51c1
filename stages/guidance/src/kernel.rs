//! The hot loop of EM: samples laid out in blocks of [`LANES`] (dimension-major inside a block, so
//! every per-sample operation is a loop over lanes that the compiler vectorises), and one fused pass
//! that evaluates every component's log-density, normalises by log-sum-exp, and accumulates the
//! M-step's sufficient statistics (Σr, Σr·x, Σr·x·xᵀ).
//!
//! Determinism: the pass splits the blocks into fixed chunks of [`CHUNK_BLOCKS`], each chunk is
//! computed sequentially on one thread, and the chunks' results are added in chunk order, so the
//! result is the same bit for bit for any number of threads. Only IEEE-exact element-wise
//! operations are used (no fused multiply-add, no reassociation), so vectorisation width does not
//! change results either.

use rayon::prelude::*;

/// Samples per block (vector lanes).
pub const LANES: usize = 8;
/// Blocks per parallel chunk (2,048 samples).
pub const CHUNK_BLOCKS: usize = 256;
/// Largest dimension the blocked kernels take.
pub const MAX_DIM: usize = 32;

/// Samples in blocks: block `b`, dimension `i`, lane `s` at `data[(b·d + i)·LANES + s]`; the last
/// block is padded with zeros (and masked out of every sum).
#[derive(Debug, Clone)]
pub struct Blocked {
    pub n: usize,
    pub d: usize,
    pub data: Vec<f64>,
}

impl Blocked {
    /// Blocks the row-major `n × d` samples, minus `shift` (one value per dimension).
    pub fn new(samples: &[f64], d: usize, shift: &[f64]) -> Blocked {
        let n = samples.len() / d;
        let nb = n.div_ceil(LANES);
        let mut data = vec![0.0; nb * d * LANES];
        data.par_chunks_mut(d * LANES).enumerate().for_each(|(b, block)| {
            for s in 0..LANES {
                let row = b * LANES + s;
                if row >= n {
                    break;
                }
                for i in 0..d {
                    block[i * LANES + s] = samples[row * d + i] - shift[i];
                }
            }
        });
        Blocked { n, d, data }
    }

    pub fn n_blocks(&self) -> usize {
        self.n.div_ceil(LANES)
    }

    /// How many lanes of block `b` hold samples.
    pub fn valid(&self, b: usize) -> usize {
        (self.n - b * LANES).min(LANES)
    }
}

/// The mixture in the form the kernel evaluates: per component `k`, the precision Cholesky factor
/// `U_k` (upper, `Σ_k⁻¹ = U_k U_kᵀ`, row-major `d × d`), `b_k = μ_kᵀ U_k`, and
/// `c_k = ln w_k + ln |U_k| − d/2 · ln 2π`, so `ln (w_k N(x | k)) = c_k − ½ ‖xᵀU_k − b_k‖²`.
#[derive(Debug, Clone)]
pub struct Prepared {
    pub d: usize,
    pub k: usize,
    pub u: Vec<f64>,
    pub b: Vec<f64>,
    pub c: Vec<f64>,
}

/// Per-component sufficient statistics, `1 + d + d(d+1)/2` numbers each: Σr, Σr·xᵢ, then Σr·xᵢ·xⱼ
/// for i ≤ j in row order.
pub fn stats_len(d: usize) -> usize {
    1 + d + d * (d + 1) / 2
}

/// What one pass gives: the sum over samples of `ln p(x)`, and (when asked) the statistics,
/// `k × stats_len(d)`.
pub struct PassResult {
    pub log_likelihood_sum: f64,
    pub stats: Vec<f64>,
}

/// `e^x` for `x ≤ 0` (0 below −708), within a few ulp: Cody–Waite reduction and a degree-13
/// Taylor polynomial, written with plain arithmetic so that a loop over lanes vectorises (the
/// library `exp` is a call per element). Non-positive arguments only: callers subtract the maximum.
#[inline(always)]
pub fn exp_nonpositive(x: f64) -> f64 {
    const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5 · 2⁵²: adding it rounds to an integer
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    let xc = if x < -708.0 { -708.0 } else { x };
    let t = xc * LOG2E + MAGIC;
    let kf = t - MAGIC;
    let ki = (t.to_bits() as i64).wrapping_sub(MAGIC.to_bits() as i64);
    let r = (xc - kf * LN2_HI) - kf * LN2_LO;
    let mut p = 1.0 / 6_227_020_800.0;
    p = p * r + 1.0 / 479_001_600.0;
    p = p * r + 1.0 / 39_916_800.0;
    p = p * r + 1.0 / 3_628_800.0;
    p = p * r + 1.0 / 362_880.0;
    p = p * r + 1.0 / 40_320.0;
    p = p * r + 1.0 / 5_040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    let scale = f64::from_bits(((ki + 1023) as u64) << 52);
    if x < -708.0 { 0.0 } else { p * scale }
}

/// Evaluates `ln(w_k N(x | k))` for every component on one block into `lp` (`k × LANES`).
#[inline(always)]
fn block_log_densities(m: &Prepared, x: &[f64], lp: &mut [f64]) {
    let d = m.d;
    for k in 0..m.k {
        let u = &m.u[k * d * d..(k + 1) * d * d];
        let mut q = [0.0f64; LANES];
        for j in 0..d {
            let mut y = [-m.b[k * d + j]; LANES];
            for i in 0..=j {
                let uij = u[i * d + j];
                let xi = &x[i * LANES..(i + 1) * LANES];
                for s in 0..LANES {
                    y[s] += xi[s] * uij;
                }
            }
            for s in 0..LANES {
                q[s] += y[s] * y[s];
            }
        }
        let ck = m.c[k];
        let out = &mut lp[k * LANES..(k + 1) * LANES];
        for s in 0..LANES {
            out[s] = ck - 0.5 * q[s];
        }
    }
}

/// Turns `lp` into responsibilities in place; returns `ln p(x)` per lane.
#[inline(always)]
fn block_normalise(k: usize, lp: &mut [f64]) -> [f64; LANES] {
    let mut mx = [f64::NEG_INFINITY; LANES];
    for c in 0..k {
        for s in 0..LANES {
            let v = lp[c * LANES + s];
            mx[s] = if v > mx[s] { v } else { mx[s] };
        }
    }
    let mut sum = [0.0f64; LANES];
    for c in 0..k {
        for s in 0..LANES {
            let e = exp_nonpositive(lp[c * LANES + s] - mx[s]);
            lp[c * LANES + s] = e;
            sum[s] += e;
        }
    }
    let mut inv = [0.0f64; LANES];
    let mut ll = [0.0f64; LANES];
    for s in 0..LANES {
        inv[s] = 1.0 / sum[s];
        ll[s] = mx[s] + sum[s].ln();
    }
    for c in 0..k {
        for s in 0..LANES {
            lp[c * LANES + s] *= inv[s];
        }
    }
    ll
}

/// One chunk of blocks, sequentially: compiled for AVX2 as well where the CPU has it (256-bit lanes;
/// the same IEEE operations in the same order, so the same bits: no FMA is enabled, and Rust never
/// contracts `a * b + c` on its own).
fn chunk_pass(m: &Prepared, data: &Blocked, blocks: std::ops::Range<usize>, with_stats: bool) -> PassResult {
    #[cfg(target_arch = "x86_64")]
    if use_avx2() {
        // SAFETY: the CPU supports AVX2 (checked at run time just above).
        return unsafe { chunk_pass_avx2(m, data, blocks, with_stats) };
    }
    chunk_pass_generic(m, data, blocks, with_stats)
}

/// Whether the AVX2 build of the pass runs: the CPU has AVX2 and `SURGFORGE_NO_AVX2` is unset (for
/// comparing the two).
#[cfg(target_arch = "x86_64")]
fn use_avx2() -> bool {
    static USE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *USE.get_or_init(|| std::is_x86_feature_detected!("avx2") && std::env::var_os("SURGFORGE_NO_AVX2").is_none())
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn chunk_pass_avx2(
    m: &Prepared,
    data: &Blocked,
    blocks: std::ops::Range<usize>,
    with_stats: bool,
) -> PassResult {
    chunk_pass_generic(m, data, blocks, with_stats)
}

#[inline(always)]
fn chunk_pass_generic(m: &Prepared, data: &Blocked, blocks: std::ops::Range<usize>, with_stats: bool) -> PassResult {
    let d = m.d;
    let sl = stats_len(d);
    let mut lp = vec![0.0; m.k * LANES];
    let mut acc = if with_stats { vec![0.0; m.k * sl * LANES] } else { Vec::new() };
    let mut ll_sum = 0.0;
    for b in blocks {
        let x = &data.data[b * d * LANES..(b + 1) * d * LANES];
        let valid = data.valid(b);
        block_log_densities(m, x, &mut lp);
        let ll = block_normalise(m.k, &mut lp);
        for &v in &ll[..valid] {
            ll_sum += v;
        }
        if !with_stats {
            continue;
        }
        let mut mask = [0.0f64; LANES];
        for v in mask.iter_mut().take(valid) {
            *v = 1.0;
        }
        for k in 0..m.k {
            let mut r = [0.0f64; LANES];
            for s in 0..LANES {
                r[s] = lp[k * LANES + s] * mask[s];
            }
            let a = &mut acc[k * sl * LANES..(k + 1) * sl * LANES];
            accumulate(d, x, &r, a);
        }
    }
    let stats = if with_stats { reduce_lanes(&acc) } else { Vec::new() };
    PassResult { log_likelihood_sum: ll_sum, stats }
}

#[allow(clippy::needless_range_loop)] // w, x and a are indexed by the same dimension
/// Adds one block's weighted moments (weights `r`) to the lane accumulators `a` (`stats_len × LANES`).
#[inline(always)]
pub fn accumulate(d: usize, x: &[f64], r: &[f64; LANES], a: &mut [f64]) {
    for s in 0..LANES {
        a[s] += r[s];
    }
    let mut w = [[0.0f64; LANES]; MAX_DIM];
    for i in 0..d {
        let xi = &x[i * LANES..(i + 1) * LANES];
        let ai = &mut a[(1 + i) * LANES..(2 + i) * LANES];
        for s in 0..LANES {
            w[i][s] = r[s] * xi[s];
            ai[s] += w[i][s];
        }
    }
    let mut p = 1 + d;
    for i in 0..d {
        for j in i..d {
            let xj = &x[j * LANES..(j + 1) * LANES];
            let aij = &mut a[p * LANES..(p + 1) * LANES];
            for s in 0..LANES {
                aij[s] += w[i][s] * xj[s];
            }
            p += 1;
        }
    }
}

/// Sums each accumulator's lanes (fixed order).
pub fn reduce_lanes(acc: &[f64]) -> Vec<f64> {
    acc.chunks_exact(LANES).map(|l| l.iter().fold(0.0, |s, v| s + v)).collect()
}

/// The fused pass over all samples (parallel over chunks, deterministic; see the module docs).
pub fn pass(m: &Prepared, data: &Blocked, with_stats: bool) -> PassResult {
    let nb = data.n_blocks();
    let chunks: Vec<PassResult> = (0..nb.div_ceil(CHUNK_BLOCKS))
        .into_par_iter()
        .map(|c| chunk_pass(m, data, c * CHUNK_BLOCKS..((c + 1) * CHUNK_BLOCKS).min(nb), with_stats))
        .collect();
    let mut out = PassResult {
        log_likelihood_sum: 0.0,
        stats: if with_stats { vec![0.0; m.k * stats_len(m.d)] } else { Vec::new() },
    };
    for c in chunks {
        out.log_likelihood_sum += c.log_likelihood_sum;
        for (o, v) in out.stats.iter_mut().zip(&c.stats) {
            *o += v;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_matches_std() {
        let mut worst: f64 = 0.0;
        let mut x = 0.0;
        while x > -708.0 {
            let rel = (exp_nonpositive(x) - x.exp()).abs() / x.exp();
            worst = worst.max(rel);
            x -= 0.0137;
        }
        assert!(worst < 4e-16, "worst relative error {worst}");
        assert_eq!(exp_nonpositive(-800.0), 0.0);
        assert_eq!(exp_nonpositive(0.0), 1.0);
    }

    /// The AVX2 build of the pass gives the generic build's bits (where the CPU has AVX2).
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn avx2_pass_is_bit_identical_to_the_generic_one() {
        if !std::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 here: nothing to compare");
            return;
        }
        let (d, k, n) = (9, 5, 3 * CHUNK_BLOCKS * LANES / 2 + 5);
        let mut rng = surgforge_contract::SplitMix64(7);
        let samples: Vec<f64> = (0..n * d).map(|_| rng.uniform() * 200.0 - 100.0).collect();
        let data = Blocked::new(&samples, d, &[0.0; 9]);
        // A valid precision factor: upper triangular with a positive diagonal.
        let mut u = vec![0.0; k * d * d];
        for c in 0..k {
            for i in 0..d {
                for j in i..d {
                    u[c * d * d + i * d + j] =
                        if i == j { 0.02 + 0.01 * rng.uniform() } else { 0.004 * (rng.uniform() - 0.5) };
                }
            }
        }
        let b: Vec<f64> = (0..k * d).map(|_| rng.uniform() - 0.5).collect();
        let c: Vec<f64> = (0..k).map(|_| -20.0 - rng.uniform()).collect();
        let m = Prepared { d, k, u, b, c };
        let blocks = 0..data.n_blocks().min(CHUNK_BLOCKS);
        let generic = chunk_pass_generic(&m, &data, blocks.clone(), true);
        // SAFETY: AVX2 is there (checked above).
        let avx2 = unsafe { chunk_pass_avx2(&m, &data, blocks, true) };
        assert_eq!(generic.log_likelihood_sum.to_bits(), avx2.log_likelihood_sum.to_bits());
        assert_eq!(
            generic.stats.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            avx2.stats.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
    }

    #[test]
    fn blocks_pad_and_shift() {
        let s: Vec<f64> = (0..10 * 2).map(|v| v as f64).collect();
        let b = Blocked::new(&s, 2, &[1.0, 2.0]);
        assert_eq!(b.n_blocks(), 2);
        assert_eq!(b.valid(1), 2);
        // sample 9 = (18, 19) → block 1, lane 1
        assert_eq!(b.data[2 * LANES + 1], 17.0);
        assert_eq!(b.data[(2 + 1) * LANES + 1], 17.0);
        assert_eq!(b.data[(2 + 1) * LANES + 2], 0.0);
    }
}
