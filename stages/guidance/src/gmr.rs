//! Gaussian mixture regression (Calinon; Sung 2004): the distribution of some dimensions (outputs,
//! the camera) given the others (inputs, the instruments) under a fitted [`Gmm`].
//!
//! For each component `k`, with inputs `I` and outputs `O`, [`Regression::new`] precomputes the
//! regression coefficients `A_k = Σ_OI Σ_II⁻¹`, the conditional covariance `Σ_OO − A_k Σ_IO`, and
//! the precision Cholesky factor of `Σ_II`, which gives the input responsibilities
//! `h_k(x) ∝ w_k N(x | μ_I, Σ_II)` (normalised in log space). The prediction is
//! `E[y | x] = Σ_k h_k (μ_O + A_k (x − μ_I))`, and its covariance the mixture's:
//! `Σ_k h_k (C_k + m_k m_kᵀ) − m mᵀ`. This is what the Python `gmr` package's
//! `GMM.predict(indices, X)` and `condition(indices, x).to_mvn()` compute (tested to 1e-9).
//!
//! Queries are evaluated in blocks of 8 lanes ([`crate::kernel::LANES`]); one query and a batch go
//! through the same kernel, so a batch's rows equal single predictions bit for bit.

use rayon::prelude::*;

use crate::cholesky::{cholesky_lower, inverse_from_lower, precision_cholesky};
use crate::gmm::Gmm;
use crate::kernel::{LANES, MAX_DIM, exp_nonpositive};

/// Why a regression could not be built or evaluated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GmrError {
    #[error("bad dimension indices: {0}")]
    Indices(String),
    #[error("component {0}'s input covariance is not positive definite")]
    Singular(usize),
    #[error("{len} values are not whole queries of {inputs} inputs")]
    Shape { len: usize, inputs: usize },
    #[error("query {query}, input {input} is not finite")]
    NonFinite { query: usize, input: usize },
}

/// A mixture conditioned for regression (see the module documentation).
#[derive(Debug, Clone)]
pub struct Regression {
    inputs: Vec<usize>,
    outputs: Vec<usize>,
    k: usize,
    /// `k × di × di`, upper: precision Cholesky of `Σ_II`.
    u: Vec<f64>,
    /// `ln w_k + ln |U_k| − di/2 · ln 2π`.
    c: Vec<f64>,
    mu_in: Vec<f64>,
    mu_out: Vec<f64>,
    /// `k × do × di`: `Σ_OI Σ_II⁻¹`.
    coef: Vec<f64>,
    /// `k × do × do`: `Σ_OO − A Σ_IO`.
    cond_cov: Vec<f64>,
}

impl Regression {
    /// Conditions `gmm` on the dimensions `inputs` to predict `outputs` (indices into the model's
    /// dimensions; disjoint, each listed once, in the order the queries and predictions use).
    pub fn new(gmm: &Gmm, inputs: &[usize], outputs: &[usize]) -> Result<Regression, GmrError> {
        let d = gmm.dim;
        let mut seen = vec![false; d];
        for &i in inputs.iter().chain(outputs) {
            if i >= d {
                return Err(GmrError::Indices(format!("index {i} is past the model's {d} dimensions")));
            }
            if seen[i] {
                return Err(GmrError::Indices(format!("index {i} is listed twice")));
            }
            seen[i] = true;
        }
        if inputs.is_empty() || outputs.is_empty() || inputs.len() > MAX_DIM {
            return Err(GmrError::Indices(format!("need 1..={MAX_DIM} inputs and at least one output")));
        }
        let (di, dout, k) = (inputs.len(), outputs.len(), gmm.n_components());
        let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
        let mut r = Regression {
            inputs: inputs.to_vec(),
            outputs: outputs.to_vec(),
            k,
            u: Vec::with_capacity(k * di * di),
            c: Vec::with_capacity(k),
            mu_in: Vec::with_capacity(k * di),
            mu_out: Vec::with_capacity(k * dout),
            coef: Vec::with_capacity(k * dout * di),
            cond_cov: Vec::with_capacity(k * dout * dout),
        };
        for comp in 0..k {
            let cov = |a: usize, b: usize| gmm.covariances[comp * d * d + a * d + b];
            let s_ii: Vec<f64> = inputs.iter().flat_map(|&a| inputs.iter().map(move |&b| cov(a, b))).collect();
            let l = cholesky_lower(&s_ii, di).ok_or(GmrError::Singular(comp))?;
            let u = precision_cholesky(&l, di);
            let prec = inverse_from_lower(&l, di);
            let log_det_u: f64 = (0..di).map(|j| u[j * di + j].ln()).sum();
            r.c.push(gmm.weights[comp].ln() + log_det_u - di as f64 * half_log_2pi);
            r.u.extend_from_slice(&u);
            r.mu_in.extend(inputs.iter().map(|&a| gmm.means[comp * d + a]));
            r.mu_out.extend(outputs.iter().map(|&a| gmm.means[comp * d + a]));
            let mut a = vec![0.0; dout * di];
            for (o, &oo) in outputs.iter().enumerate() {
                for j in 0..di {
                    a[o * di + j] = (0..di).map(|m| cov(oo, inputs[m]) * prec[m * di + j]).sum();
                }
            }
            for (o, &oo) in outputs.iter().enumerate() {
                for &pp in outputs {
                    let ax: f64 = (0..di).map(|m| a[o * di + m] * cov(inputs[m], pp)).sum();
                    r.cond_cov.push(cov(oo, pp) - ax);
                }
            }
            r.coef.extend_from_slice(&a);
        }
        Ok(r)
    }

    pub fn inputs(&self) -> &[usize] {
        &self.inputs
    }

    pub fn outputs(&self) -> &[usize] {
        &self.outputs
    }

    /// Responsibilities `h` (`k × LANES`) and per-component conditional means `m` (`k × do × LANES`)
    /// of one block of queries (`x`: input `i`, lane `s` at `x[i·LANES + s]`).
    #[inline(always)]
    fn block(&self, x: &[f64], h: &mut [f64], m: &mut [f64]) {
        let (di, dout) = (self.inputs.len(), self.outputs.len());
        let mut diff = [[0.0f64; LANES]; MAX_DIM];
        for k in 0..self.k {
            for i in 0..di {
                let mu = self.mu_in[k * di + i];
                for s in 0..LANES {
                    diff[i][s] = x[i * LANES + s] - mu;
                }
            }
            let u = &self.u[k * di * di..(k + 1) * di * di];
            let mut q = [0.0f64; LANES];
            for j in 0..di {
                let mut y = [0.0f64; LANES];
                for i in 0..=j {
                    let uij = u[i * di + j];
                    for s in 0..LANES {
                        y[s] += diff[i][s] * uij;
                    }
                }
                for s in 0..LANES {
                    q[s] += y[s] * y[s];
                }
            }
            for s in 0..LANES {
                h[k * LANES + s] = self.c[k] - 0.5 * q[s];
            }
            let a = &self.coef[k * dout * di..(k + 1) * dout * di];
            for o in 0..dout {
                let mut acc = [self.mu_out[k * dout + o]; LANES];
                for i in 0..di {
                    let aoi = a[o * di + i];
                    for s in 0..LANES {
                        acc[s] += aoi * diff[i][s];
                    }
                }
                m[(k * dout + o) * LANES..(k * dout + o + 1) * LANES].copy_from_slice(&acc);
            }
        }
        let mut mx = [f64::NEG_INFINITY; LANES];
        for k in 0..self.k {
            for s in 0..LANES {
                let v = h[k * LANES + s];
                mx[s] = if v > mx[s] { v } else { mx[s] };
            }
        }
        let mut sum = [0.0f64; LANES];
        for k in 0..self.k {
            for s in 0..LANES {
                let e = exp_nonpositive(h[k * LANES + s] - mx[s]);
                h[k * LANES + s] = e;
                sum[s] += e;
            }
        }
        let mut inv = [0.0f64; LANES];
        for s in 0..LANES {
            inv[s] = 1.0 / sum[s];
        }
        for k in 0..self.k {
            for s in 0..LANES {
                h[k * LANES + s] *= inv[s];
            }
        }
    }

    /// Conditional means of a run of queries (row-major, `inputs.len()` each) into `out`
    /// (`outputs.len()` each), sequentially.
    fn predict_rows(&self, x: &[f64], out: &mut [f64]) {
        let (di, dout) = (self.inputs.len(), self.outputs.len());
        let n = x.len() / di;
        let mut h = vec![0.0; self.k * LANES];
        let mut m = vec![0.0; self.k * dout * LANES];
        let mut xb = vec![0.0; di * LANES];
        for b in 0..n.div_ceil(LANES) {
            let valid = (n - b * LANES).min(LANES);
            for s in 0..LANES {
                let row = if s < valid { b * LANES + s } else { b * LANES };
                for i in 0..di {
                    xb[i * LANES + s] = x[row * di + i];
                }
            }
            self.block(&xb, &mut h, &mut m);
            let mut mean = [[0.0f64; LANES]; MAX_DIM];
            for k in 0..self.k {
                for (o, mo) in mean.iter_mut().enumerate().take(dout) {
                    let mk = &m[(k * dout + o) * LANES..(k * dout + o + 1) * LANES];
                    for s in 0..LANES {
                        mo[s] += h[k * LANES + s] * mk[s];
                    }
                }
            }
            for s in 0..valid {
                for o in 0..dout {
                    out[(b * LANES + s) * dout + o] = mean[o][s];
                }
            }
        }
    }

    fn check(&self, x: &[f64]) -> Result<usize, GmrError> {
        let di = self.inputs.len();
        if !x.len().is_multiple_of(di) {
            return Err(GmrError::Shape { len: x.len(), inputs: di });
        }
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(GmrError::NonFinite { query: i / di, input: i % di });
        }
        Ok(x.len() / di)
    }

    /// The conditional mean for one query (its input values, in `inputs` order).
    pub fn predict(&self, x: &[f64]) -> Result<Vec<f64>, GmrError> {
        if x.len() != self.inputs.len() {
            return Err(GmrError::Shape { len: x.len(), inputs: self.inputs.len() });
        }
        self.check(x)?;
        let mut out = vec![0.0; self.outputs.len()];
        self.predict_rows(x, &mut out);
        Ok(out)
    }

    /// Conditional means of row-major queries (`n × inputs.len()` → `n × outputs.len()`), in
    /// parallel over chunks of 4,096 queries (same bits as one at a time).
    pub fn predict_batch(&self, x: &[f64]) -> Result<Vec<f64>, GmrError> {
        let n = self.check(x)?;
        let (di, dout) = (self.inputs.len(), self.outputs.len());
        let mut out = vec![0.0; n * dout];
        const CHUNK: usize = 4096;
        out.par_chunks_mut(CHUNK * dout).zip(x.par_chunks(CHUNK * di)).for_each(|(o, xi)| self.predict_rows(xi, o));
        Ok(out)
    }

    /// The conditional mean and covariance (`do × do`, row-major) for one query: the mixture of
    /// the components' conditionals, spread of their means included.
    pub fn predict_with_covariance(&self, x: &[f64]) -> Result<(Vec<f64>, Vec<f64>), GmrError> {
        let (di, dout) = (self.inputs.len(), self.outputs.len());
        if x.len() != di {
            return Err(GmrError::Shape { len: x.len(), inputs: di });
        }
        self.check(x)?;
        let mut xb = vec![0.0; di * LANES];
        for i in 0..di {
            xb[i * LANES..(i + 1) * LANES].fill(x[i]);
        }
        let mut h = vec![0.0; self.k * LANES];
        let mut m = vec![0.0; self.k * dout * LANES];
        self.block(&xb, &mut h, &mut m);
        let mut mean = vec![0.0; dout];
        let mut cov = vec![0.0; dout * dout];
        for k in 0..self.k {
            let hk = h[k * LANES];
            let mk = |o: usize| m[(k * dout + o) * LANES];
            for o in 0..dout {
                mean[o] += hk * mk(o);
                for p in 0..dout {
                    cov[o * dout + p] += hk * (self.cond_cov[k * dout * dout + o * dout + p] + mk(o) * mk(p));
                }
            }
        }
        for o in 0..dout {
            for p in 0..dout {
                cov[o * dout + p] -= mean[o] * mean[p];
            }
        }
        Ok((mean, cov))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One 3-D Gaussian: GMR is the closed-form conditional.
    #[test]
    fn single_gaussian_is_the_closed_form_conditional() {
        let cov = vec![4.0, 1.2, 0.8, 1.2, 2.0, -0.3, 0.8, -0.3, 1.5];
        let g = Gmm::new(3, vec![1.0], vec![1.0, -2.0, 3.0], cov.clone()).expect("gmm");
        let r = Regression::new(&g, &[0, 1], &[2]).expect("regression");
        let x = [2.5, -1.0];
        // Σ_II⁻¹ for [[4, 1.2], [1.2, 2]]
        let det = 4.0 * 2.0 - 1.2 * 1.2;
        let inv = [2.0 / det, -1.2 / det, -1.2 / det, 4.0 / det];
        let a = [0.8 * inv[0] + -0.3 * inv[2], 0.8 * inv[1] + -0.3 * inv[3]];
        let expect = 3.0 + a[0] * (x[0] - 1.0) + a[1] * (x[1] + 2.0);
        let cond = 1.5 - (a[0] * 0.8 + a[1] * -0.3);
        let (m, c) = r.predict_with_covariance(&x).expect("predict");
        assert!((m[0] - expect).abs() < 1e-12, "{} vs {expect}", m[0]);
        assert!((c[0] - cond).abs() < 1e-12);
        assert_eq!(r.predict(&x).expect("predict"), m);
    }

    #[test]
    fn batch_rows_equal_single_predictions() {
        let g = Gmm::new(
            3,
            vec![0.4, 0.6],
            vec![0.0, 0.0, 0.0, 5.0, 5.0, 8.0],
            vec![1.0, 0.5, 0.2, 0.5, 1.0, 0.1, 0.2, 0.1, 1.0, 2.0, 0.0, 0.3, 0.0, 2.0, 0.0, 0.3, 0.0, 2.0],
        )
        .expect("gmm");
        let r = Regression::new(&g, &[0, 1], &[2]).expect("regression");
        let xs: Vec<f64> = (0..2 * 21).map(|i| (i as f64 * 0.37).sin() * 6.0).collect();
        let batch = r.predict_batch(&xs).expect("batch");
        for (q, row) in xs.chunks_exact(2).enumerate() {
            assert_eq!(r.predict(row).expect("one")[0].to_bits(), batch[q].to_bits());
        }
        // Far from both components: the nearer one's conditional, no NaN.
        let far = r.predict(&[500.0, 500.0]).expect("far");
        assert!(far[0].is_finite());
    }

    #[test]
    fn refuses_bad_indices_and_queries() {
        let g = Gmm::new(2, vec![1.0], vec![0.0, 0.0], vec![1.0, 0.0, 0.0, 1.0]).expect("gmm");
        assert!(matches!(Regression::new(&g, &[0], &[0]), Err(GmrError::Indices(_))));
        assert!(matches!(Regression::new(&g, &[0], &[2]), Err(GmrError::Indices(_))));
        assert!(matches!(Regression::new(&g, &[], &[1]), Err(GmrError::Indices(_))));
        let r = Regression::new(&g, &[0], &[1]).expect("regression");
        assert!(matches!(r.predict(&[1.0, 2.0]), Err(GmrError::Shape { .. })));
        assert_eq!(r.predict_batch(&[1.0, f64::NAN]), Err(GmrError::NonFinite { query: 1, input: 0 }));
    }
}
