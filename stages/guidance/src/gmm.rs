//! A Gaussian mixture with full covariances, fitted by expectation–maximisation.
//!
//! [`fit`] follows scikit-learn's `GaussianMixture(covariance_type='full')`: k-means initialisation
//! (here k-means++ seeding and at most [`FitParams::kmeans_iterations`] Lloyd steps), `reg_covar`
//! added to each covariance's diagonal, stop when the mean log-likelihood per sample changes by less
//! than `tol` or after `max_iter` iterations, `n_init` restarts keeping the best. Each iteration is
//! one fused parallel pass over the samples ([`crate::kernel`]): densities through precomputed
//! precision Cholesky factors, log-sum-exp, and the next M-step's sufficient statistics. Samples are
//! centred on their mean internally so that the second moments lose no precision.
//!
//! Guarantees: the same samples and [`FitParams`] give the same mixture bit for bit, whatever the
//! number of threads; bad input (too few samples, non-finite values, a covariance that is not
//! positive definite even after regularisation) is a [`GmmError`], never a panic.

use serde::{Deserialize, Serialize};
use surgforge_contract::SplitMix64;

use crate::cholesky::{cholesky_lower, precision_cholesky};
use crate::kernel::{self, Blocked, MAX_DIM, Prepared, stats_len};
use crate::kmeans;

/// `[stages.guidance.fit]`: how the mixture is fitted. Defaults are scikit-learn's, except
/// `n_components` (the study's choice) and the bounded k-means.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FitParams {
    /// Number of mixture components (20, the study's BIC choice).
    pub n_components: usize,
    /// Stop when the mean log-likelihood per sample (nats) changes by less than this (1e-3).
    pub tol: f64,
    /// Added to every covariance's diagonal (data units², mm² for the study's tuples) so that none
    /// is singular (1e-6).
    pub reg_covar: f64,
    /// Iteration cap of each restart (100).
    pub max_iter: usize,
    /// Restarts from different seeds; the fit with the highest final log-likelihood is kept (1).
    pub n_init: usize,
    /// Lloyd iterations after the k-means++ seeding of each restart (10).
    pub kmeans_iterations: usize,
    /// Seed of restart 0; restart `r` uses the `r`-th draw of a [`SplitMix64`] seeded with it (0).
    pub seed: u64,
}

impl Default for FitParams {
    fn default() -> Self {
        FitParams {
            n_components: 20,
            tol: 1e-3,
            reg_covar: 1e-6,
            max_iter: 100,
            n_init: 1,
            kmeans_iterations: 10,
            seed: 0,
        }
    }
}

/// Why a mixture could not be fitted or built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GmmError {
    #[error("{samples} samples cannot fit {components} components (need at least one sample per component)")]
    TooFewSamples { samples: usize, components: usize },
    #[error("{len} values are not whole samples of dimension {dim} (dimension 1..={MAX_DIM})")]
    Shape { len: usize, dim: usize },
    #[error("sample {sample}, dimension {dim} is not finite")]
    NonFinite { sample: usize, dim: usize },
    #[error("component {component}'s covariance is not positive definite (restart {restart}, iteration {iteration})")]
    SingularCovariance { component: usize, restart: usize, iteration: usize },
    #[error("bad parameter: {0}")]
    Params(String),
}

/// A fitted (or loaded) mixture: `k` components over `d` dimensions. Means `k × d`, covariances
/// `k × d × d`, both row-major, in the samples' units.
#[derive(Debug, Clone, PartialEq)]
pub struct Gmm {
    pub dim: usize,
    pub weights: Vec<f64>,
    pub means: Vec<f64>,
    pub covariances: Vec<f64>,
}

/// How a fit went.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitStats {
    /// Samples fitted.
    pub n_samples: usize,
    /// Mean log-likelihood per sample of the returned mixture (nats), as scikit-learn's `score`.
    pub log_likelihood: f64,
    /// The last iteration's mean log-likelihood before its M-step (scikit-learn's `lower_bound_`).
    pub lower_bound: f64,
    /// Iterations of the kept restart.
    pub iterations: usize,
    /// Whether the kept restart met `tol` before `max_iter`.
    pub converged: bool,
    /// Which restart was kept.
    pub restart: usize,
    /// Bayesian information criterion, `−2·n·LL + p·ln n` (lower is better).
    pub bic: f64,
    /// Akaike information criterion, `−2·n·LL + 2p`.
    pub aic: f64,
}

/// A fitted mixture and how the fit went.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    pub gmm: Gmm,
    pub stats: FitStats,
}

/// Free parameters of a full-covariance mixture: `(k − 1) + k·d + k·d(d+1)/2`.
pub fn n_parameters(k: usize, d: usize) -> usize {
    (k - 1) + k * d + k * d * (d + 1) / 2
}

impl Gmm {
    /// Checks shapes and that every covariance is positive definite.
    pub fn new(dim: usize, weights: Vec<f64>, means: Vec<f64>, covariances: Vec<f64>) -> Result<Gmm, GmmError> {
        let k = weights.len();
        if dim == 0 || dim > MAX_DIM || k == 0 || means.len() != k * dim || covariances.len() != k * dim * dim {
            return Err(GmmError::Shape { len: means.len(), dim });
        }
        if weights.iter().chain(&means).chain(&covariances).any(|v| !v.is_finite()) || weights.iter().any(|&w| w < 0.0)
        {
            return Err(GmmError::Params("weights, means and covariances must be finite, weights ≥ 0".into()));
        }
        let g = Gmm { dim, weights, means, covariances };
        g.prepared(&vec![0.0; dim]).map_err(|component| GmmError::SingularCovariance {
            component,
            restart: 0,
            iteration: 0,
        })?;
        Ok(g)
    }

    pub fn n_components(&self) -> usize {
        self.weights.len()
    }

    /// The kernel's form with means shifted by `-shift`; `Err(component)` for a covariance that is
    /// not positive definite.
    pub(crate) fn prepared(&self, shift: &[f64]) -> Result<Prepared, usize> {
        let (d, k) = (self.dim, self.n_components());
        let mut p =
            Prepared { d, k, u: Vec::with_capacity(k * d * d), b: Vec::with_capacity(k * d), c: Vec::with_capacity(k) };
        let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
        for c in 0..k {
            let l = cholesky_lower(&self.covariances[c * d * d..(c + 1) * d * d], d).ok_or(c)?;
            let u = precision_cholesky(&l, d);
            let mu: Vec<f64> = (0..d).map(|i| self.means[c * d + i] - shift[i]).collect();
            for j in 0..d {
                p.b.push((0..=j).map(|i| mu[i] * u[i * d + j]).sum());
            }
            let log_det_u: f64 = (0..d).map(|j| u[j * d + j].ln()).sum();
            p.c.push(self.weights[c].ln() + log_det_u - d as f64 * half_log_2pi);
            p.u.extend_from_slice(&u);
        }
        Ok(p)
    }

    /// Mean log-likelihood per sample (nats) of row-major `n × dim` samples (parallel).
    pub fn score(&self, samples: &[f64]) -> Result<f64, GmmError> {
        check_samples(samples, self.dim)?;
        let n = samples.len() / self.dim;
        if n == 0 {
            return Err(GmmError::TooFewSamples { samples: 0, components: self.n_components() });
        }
        let shift = vec![0.0; self.dim];
        let p = self.prepared(&shift).map_err(|component| GmmError::SingularCovariance {
            component,
            restart: 0,
            iteration: 0,
        })?;
        let blocked = Blocked::new(samples, self.dim, &shift);
        Ok(kernel::pass(&p, &blocked, false).log_likelihood_sum / n as f64)
    }
}

fn check_samples(samples: &[f64], dim: usize) -> Result<(), GmmError> {
    if dim == 0 || dim > MAX_DIM || !samples.len().is_multiple_of(dim) {
        return Err(GmmError::Shape { len: samples.len(), dim });
    }
    if let Some(i) = samples.iter().position(|v| !v.is_finite()) {
        return Err(GmmError::NonFinite { sample: i / dim, dim: i % dim });
    }
    Ok(())
}

fn check_params(p: &FitParams) -> Result<(), GmmError> {
    let bad = |m: &str| Err(GmmError::Params(m.to_string()));
    if p.n_components == 0 {
        return bad("n_components must be ≥ 1");
    }
    if !(p.tol.is_finite() && p.tol >= 0.0) {
        return bad("tol must be finite and ≥ 0");
    }
    if !(p.reg_covar.is_finite() && p.reg_covar >= 0.0) {
        return bad("reg_covar must be finite and ≥ 0");
    }
    if p.max_iter == 0 || p.n_init == 0 {
        return bad("max_iter and n_init must be ≥ 1");
    }
    Ok(())
}

/// The M-step: weights, means and covariances (centred frame) from the sufficient statistics.
fn m_step(stats: &[f64], d: usize, k: usize, reg: f64) -> Gmm {
    let sl = stats_len(d);
    let mut nk: Vec<f64> = (0..k).map(|c| stats[c * sl] + 10.0 * f64::EPSILON).collect();
    let total: f64 = nk.iter().sum();
    let mut means = vec![0.0; k * d];
    let mut covs = vec![0.0; k * d * d];
    for c in 0..k {
        let s = &stats[c * sl..(c + 1) * sl];
        for i in 0..d {
            means[c * d + i] = s[1 + i] / nk[c];
        }
        let mut p = 1 + d;
        for i in 0..d {
            for j in i..d {
                let v = s[p] / nk[c] - means[c * d + i] * means[c * d + j];
                covs[c * d * d + i * d + j] = v;
                covs[c * d * d + j * d + i] = v;
                p += 1;
            }
            covs[c * d * d + i * d + i] += reg;
        }
    }
    for w in &mut nk {
        *w /= total;
    }
    Gmm { dim: d, weights: nk, means, covariances: covs }
}

struct Restart {
    gmm: Gmm,
    log_likelihood: f64,
    lower_bound: f64,
    iterations: usize,
    converged: bool,
}

fn run_restart(data: &Blocked, params: &FitParams, seed: u64, restart: usize) -> Result<Restart, GmmError> {
    let (d, k) = (data.d, params.n_components);
    let singular = |component, iteration| GmmError::SingularCovariance { component, restart, iteration };
    let mut rng = SplitMix64(seed);
    let centers = kmeans::plus_plus(data, k, &mut rng);
    let centers = kmeans::lloyd(data, centers, params.kmeans_iterations);
    let mut gmm = m_step(&kmeans::hard_stats(data, &centers), d, k, params.reg_covar);
    let zero = vec![0.0; d];
    let n = data.n as f64;
    let mut lower_bound = f64::NEG_INFINITY;
    let mut converged = false;
    let mut iterations = 0;
    for it in 1..=params.max_iter {
        iterations = it;
        let prepared = gmm.prepared(&zero).map_err(|c| singular(c, it))?;
        let prev = lower_bound;
        let r = kernel::pass(&prepared, data, true);
        lower_bound = r.log_likelihood_sum / n;
        gmm = m_step(&r.stats, d, k, params.reg_covar);
        if (lower_bound - prev).abs() < params.tol {
            converged = true;
            break;
        }
    }
    let prepared = gmm.prepared(&zero).map_err(|c| singular(c, iterations + 1))?;
    let log_likelihood = kernel::pass(&prepared, data, false).log_likelihood_sum / n;
    Ok(Restart { gmm, log_likelihood, lower_bound, iterations, converged })
}

/// Fits a mixture to row-major `n × dim` samples (see the module documentation).
pub fn fit(samples: &[f64], dim: usize, params: &FitParams) -> Result<Fit, GmmError> {
    check_params(params)?;
    check_samples(samples, dim)?;
    let n = samples.len() / dim;
    if n < params.n_components || n < 2 {
        return Err(GmmError::TooFewSamples { samples: n, components: params.n_components });
    }
    // Centre on the mean (summed in fixed chunk order: deterministic).
    let mut center = vec![0.0; dim];
    for row in samples.chunks_exact(dim) {
        for (c, v) in center.iter_mut().zip(row) {
            *c += v;
        }
    }
    for c in &mut center {
        *c /= n as f64;
    }
    let data = Blocked::new(samples, dim, &center);
    let mut seeds = SplitMix64(params.seed);
    let mut best: Option<(usize, Restart)> = None;
    for restart in 0..params.n_init {
        let seed = if restart == 0 { params.seed } else { seeds.next_u64() };
        let r = run_restart(&data, params, seed, restart)?;
        if best.as_ref().is_none_or(|(_, b)| r.log_likelihood > b.log_likelihood) {
            best = Some((restart, r));
        }
    }
    let Some((restart, mut r)) = best else {
        return Err(GmmError::Params("n_init must be ≥ 1".into()));
    };
    for mean in r.gmm.means.chunks_exact_mut(dim) {
        for (m, c) in mean.iter_mut().zip(&center) {
            *m += c;
        }
    }
    let p = n_parameters(params.n_components, dim) as f64;
    let nf = n as f64;
    let stats = FitStats {
        n_samples: n,
        log_likelihood: r.log_likelihood,
        lower_bound: r.lower_bound,
        iterations: r.iterations,
        converged: r.converged,
        restart,
        bic: -2.0 * nf * r.log_likelihood + p * nf.ln(),
        aic: -2.0 * nf * r.log_likelihood + 2.0 * p,
    };
    Ok(Fit { gmm: r.gmm, stats })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::sample_mixture;

    fn truth() -> Gmm {
        // Three well separated components in 3-D (mm).
        let means = vec![0.0, 0.0, 0.0, 30.0, 0.0, 5.0, 0.0, 40.0, -10.0];
        let mut covs = Vec::new();
        for (s, r) in [(2.0, 0.5), (1.0, -0.3), (3.0, 0.2)] {
            covs.extend_from_slice(&[s * s, r * s, 0.0, r * s, 1.5, 0.1, 0.0, 0.1, 1.0]);
        }
        Gmm::new(3, vec![0.5, 0.3, 0.2], means, covs).expect("valid")
    }

    /// Component `c` of `fit` nearest to each true mean, as a permutation (panics if not one).
    fn matching(truth: &Gmm, fit: &Gmm) -> Vec<usize> {
        let d = truth.dim;
        let m: Vec<usize> = (0..truth.n_components())
            .map(|t| {
                (0..fit.n_components())
                    .min_by(|&a, &b| {
                        let da: f64 = (0..d).map(|i| (fit.means[a * d + i] - truth.means[t * d + i]).powi(2)).sum();
                        let db: f64 = (0..d).map(|i| (fit.means[b * d + i] - truth.means[t * d + i]).powi(2)).sum();
                        da.total_cmp(&db)
                    })
                    .expect("components")
            })
            .collect();
        let mut sorted = m.clone();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), m.len(), "not a one-to-one matching: {m:?}");
        m
    }

    #[test]
    fn recovers_the_generating_mixture() {
        let t = truth();
        let (x, _) = sample_mixture(&t, 6000, 7);
        let f = fit(&x, 3, &FitParams { n_components: 3, ..FitParams::default() }).expect("fit");
        assert!(f.stats.converged);
        let m = matching(&t, &f.gmm);
        for (ti, &fi) in m.iter().enumerate() {
            for i in 0..3 {
                let e = (f.gmm.means[fi * 3 + i] - t.means[ti * 3 + i]).abs();
                assert!(e < 0.15, "component {ti} mean {i} off by {e}");
            }
            assert!((f.gmm.weights[fi] - t.weights[ti]).abs() < 0.03);
            // Sampling error of a covariance entry is about sqrt(Σii·Σjj / n_k): allow ~3.5 of them.
            let tc = &t.covariances[ti * 9..ti * 9 + 9];
            for j in 0..9 {
                let e = (f.gmm.covariances[fi * 9 + j] - tc[j]).abs();
                let scale = (tc[(j / 3) * 4] * tc[(j % 3) * 4]).sqrt();
                assert!(e < 0.1 * scale, "component {ti} covariance {j} off by {e}");
            }
        }
        // The truth's own likelihood bounds what EM can reach from above, up to sampling noise.
        let ll_truth = t.score(&x).expect("score");
        assert!(f.stats.log_likelihood >= ll_truth - 1e-3, "{} < {}", f.stats.log_likelihood, ll_truth);
    }

    #[test]
    fn same_input_same_bits_whatever_the_threads() {
        let (x, _) = sample_mixture(&truth(), 3000, 3);
        let p = FitParams { n_components: 4, n_init: 2, ..FitParams::default() };
        let a = fit(&x, 3, &p).expect("fit");
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
        let b = pool.install(|| fit(&x, 3, &p)).expect("fit");
        assert_eq!(a, b);
        let bits = |g: &Gmm| g.means.iter().chain(&g.covariances).map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.gmm), bits(&b.gmm));
    }

    #[test]
    fn refuses_bad_input_without_panicking() {
        let p = FitParams { n_components: 3, ..FitParams::default() };
        assert!(matches!(fit(&[1.0, 2.0, 3.0, 4.0], 3, &p), Err(GmmError::Shape { .. })));
        assert!(matches!(fit(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 3, &p), Err(GmmError::TooFewSamples { .. })));
        let mut x = vec![0.0; 30];
        x[17] = f64::NAN;
        assert_eq!(fit(&x, 3, &p), Err(GmmError::NonFinite { sample: 5, dim: 2 }));
        // All samples identical and no regularisation: singular.
        let same = vec![1.0; 30];
        let r = fit(&same, 3, &FitParams { n_components: 1, reg_covar: 0.0, ..FitParams::default() });
        assert!(matches!(r, Err(GmmError::SingularCovariance { component: 0, .. })), "{r:?}");
        assert!(matches!(fit(&x, 3, &FitParams { n_components: 0, ..p }), Err(GmmError::Params(_))));
    }

    #[test]
    fn one_component_is_the_sample_mean_and_covariance() {
        let (x, _) = sample_mixture(&truth(), 500, 1);
        let f = fit(&x, 3, &FitParams { n_components: 1, reg_covar: 0.0, ..FitParams::default() }).expect("fit");
        let n = 500.0;
        for i in 0..3 {
            let m: f64 = x.chunks_exact(3).map(|r| r[i]).sum::<f64>() / n;
            assert!((f.gmm.means[i] - m).abs() < 1e-9);
            for j in 0..3 {
                let mj: f64 = x.chunks_exact(3).map(|r| r[j]).sum::<f64>() / n;
                let c: f64 = x.chunks_exact(3).map(|r| (r[i] - m) * (r[j] - mj)).sum::<f64>() / n;
                assert!((f.gmm.covariances[i * 3 + j] - c).abs() < 1e-9 * c.abs().max(1.0));
            }
        }
    }
}
