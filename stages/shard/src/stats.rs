//! Per-feature statistics over every frame of the dataset: min, max, mean, std (population),
//! count, q01 and q99 (linear interpolation between order statistics, as numpy's default).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Statistics of a vector feature, one value per element.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FeatureStats {
    #[schemars(range(min = 1))]
    pub count: u64,
    #[schemars(length(min = 1))]
    pub min: Vec<f64>,
    #[schemars(length(min = 1))]
    pub max: Vec<f64>,
    #[schemars(length(min = 1))]
    pub mean: Vec<f64>,
    #[schemars(length(min = 1))]
    pub std: Vec<f64>,
    #[schemars(length(min = 1))]
    pub q01: Vec<f64>,
    #[schemars(length(min = 1))]
    pub q99: Vec<f64>,
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Statistics of a `dims`-wide feature whose element `d` over every frame, in frame order, is
/// `column(d)`. Only one column is in memory at a time (a dataset's frames × 8 bytes), not the
/// whole table.
pub fn column_stats(dims: usize, column: impl Fn(usize) -> Vec<f64>) -> Option<FeatureStats> {
    let mut s =
        FeatureStats { count: 0, min: vec![], max: vec![], mean: vec![], std: vec![], q01: vec![], q99: vec![] };
    for d in 0..dims {
        let mut c = column(d);
        let n = c.len();
        if n == 0 {
            return None;
        }
        s.count = n as u64;
        // Kahan-free two-pass mean/variance in f64 is exact enough for f32 inputs.
        let mean = c.iter().sum::<f64>() / n as f64;
        let var = c.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n as f64;
        c.sort_by(f64::total_cmp);
        s.min.push(c[0]);
        s.max.push(c[n - 1]);
        s.mean.push(mean);
        s.std.push(var.sqrt());
        s.q01.push(quantile(&c, 0.01));
        s.q99.push(quantile(&c, 0.99));
    }
    (dims > 0).then_some(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_numpy_conventions() {
        let rows: Vec<[f64; 2]> = (0..101).map(|i| [i as f64, 1.0]).collect();
        let s = column_stats(2, |d| rows.iter().map(|r| r[d]).collect()).unwrap();
        assert_eq!(s.count, 101);
        assert_eq!((s.min[0], s.max[0], s.mean[0]), (0.0, 100.0, 50.0));
        assert!((s.q01[0] - 1.0).abs() < 1e-12 && (s.q99[0] - 99.0).abs() < 1e-12);
        assert!((s.std[0] - 29.154759474226502).abs() < 1e-9); // np.std(np.arange(101))
        assert_eq!(s.std[1], 0.0);
        assert!(column_stats(2, |_| Vec::new()).is_none());
    }
}
