//! Camera-guidance evaluation: how far a model's predicted camera is from the demonstrated one, and
//! how its zoom (camera-to-tools distance) compares, the study's two figures. No I/O.

use serde_json::json;

use crate::gmr::{GmrError, Regression};
use crate::model::ModelFile;

/// The numpy-default (linear) quantile `p` of sorted values.
pub fn quantile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = p * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Per-sample measures of a set of 9-D tuples (left tool, right tool, camera; mm): camera errors
/// of the prediction and of the baseline (always the mixture's mean camera), and the camera-to-tools
/// distance (camera to the tools' midpoint) of prediction and demonstration.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Measures {
    pub error: Vec<f64>,
    pub baseline: Vec<f64>,
    pub dist_pred: Vec<f64>,
    pub dist_demo: Vec<f64>,
}

impl Measures {
    /// Predicts the camera of each tuple from the regression's inputs (`input_cols`, tuple columns
    /// in the regression's input order) and measures it; `baseline` is the constant prediction.
    pub fn of_tuples(
        regression: &Regression,
        input_cols: &[usize],
        baseline: &[f64],
        tuples: &[f64],
    ) -> Result<Measures, GmrError> {
        let x: Vec<f64> = tuples.chunks_exact(9).flat_map(|row| input_cols.iter().map(move |&c| row[c])).collect();
        let pred = regression.predict_batch(&x)?;
        let mut ms = Measures::default();
        let dist = |a: &[f64], b: &[f64]| (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt();
        for (t, p) in tuples.chunks_exact(9).zip(pred.chunks_exact(3)) {
            let cam = &t[6..9];
            let mid = [0, 1, 2].map(|a| 0.5 * (t[a] + t[3 + a]));
            ms.error.push(dist(p, cam));
            ms.baseline.push(dist(baseline, cam));
            ms.dist_pred.push(dist(p, &mid));
            ms.dist_demo.push(dist(cam, &mid));
        }
        Ok(ms)
    }

    pub fn extend(&mut self, o: &Measures) {
        self.error.extend_from_slice(&o.error);
        self.baseline.extend_from_slice(&o.baseline);
        self.dist_pred.extend_from_slice(&o.dist_pred);
        self.dist_demo.extend_from_slice(&o.dist_demo);
    }

    /// `n_samples`, `camera_error_mm` {mean, median, p95, max}, `baseline_error_mm`,
    /// `camera_to_tools_mm` {demonstration_mean, predicted_mean, mean_abs_difference}; NaN (JSON
    /// null) without samples.
    pub fn report(&self) -> serde_json::Value {
        let n = self.error.len();
        let mean = |v: &[f64]| if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 };
        let mut sorted = self.error.clone();
        sorted.sort_by(f64::total_cmp);
        let abs_diff: Vec<f64> = self.dist_pred.iter().zip(&self.dist_demo).map(|(p, d)| (p - d).abs()).collect();
        json!({
            "n_samples": n,
            "camera_error_mm": {
                "mean": mean(&self.error),
                "median": quantile(&sorted, 0.5),
                "p95": quantile(&sorted, 0.95),
                "max": sorted.last().copied().unwrap_or(f64::NAN),
            },
            "baseline_error_mm": mean(&self.baseline),
            "camera_to_tools_mm": {
                "demonstration_mean": mean(&self.dist_demo),
                "predicted_mean": mean(&self.dist_pred),
                "mean_abs_difference": mean(&abs_diff),
            },
        })
    }
}

/// The mixture's mean of some dimensions, `Σ_k w_k μ_k,d / Σ_k w_k`: the baseline prediction.
pub fn mixture_mean(model: &ModelFile, dims: &[usize]) -> Vec<f64> {
    let total: f64 = model.priors.iter().sum();
    dims.iter().map(|&d| model.priors.iter().zip(&model.means).map(|(w, m)| w * m[d]).sum::<f64>() / total).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantile_interpolates_like_numpy() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile(&v, 0.5), 2.5);
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 1.0), 4.0);
        assert!((quantile(&v, 0.95) - 3.85).abs() < 1e-12);
        assert!(quantile(&[], 0.5).is_nan());
    }
}
