//! LeRobot's statistics (min, max, mean, std, count, q01/q10/q50/q90/q99), exact.
//!
//! LeRobot estimates quantiles from 5,000-bin histograms and computes image statistics on a subsample
//! of frames, downsampled; here every value counts. Numeric features keep their values (f64 per
//! channel) and sort them: quantiles are numpy's `quantile(method="linear")`, bit for bit (the same
//! two-sided lerp). Images are tallied into one histogram per channel (256 bins for 8-bit colour,
//! 65,536 for 16-bit depth), from which min, max, mean, std and the quantiles follow exactly; the
//! histograms of episodes add up to the dataset's.

use serde_json::{Value, json};

pub const QUANTILES: [(&str, f64); 5] = [("q01", 0.01), ("q10", 0.10), ("q50", 0.50), ("q90", 0.90), ("q99", 0.99)];

/// One feature's statistics, per channel.
#[derive(Debug, Clone, PartialEq)]
pub struct Stats {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub count: u64,
    /// In [`QUANTILES`] order.
    pub quantiles: [Vec<f64>; 5],
    /// min and max are integers (the int64 features), written as such.
    pub integer: bool,
    /// An image feature: every value is written as `[[v]]` per channel (shape `[c, 1, 1]`).
    pub image: bool,
}

/// numpy's `_lerp`: `a + (b - a) t`, computed from `b`'s side when `t >= 0.5`.
fn lerp(a: f64, b: f64, t: f64) -> f64 {
    let d = b - a;
    if t >= 0.5 { b - d * (1.0 - t) } else { a + d * t }
}

/// numpy's `quantile(sorted, q, method="linear")`.
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    let n = sorted.len();
    if n == 0 {
        return f64::NAN;
    }
    let pos = q * (n - 1) as f64;
    let lo = (pos.floor() as usize).min(n - 1);
    let hi = (lo + 1).min(n - 1);
    lerp(sorted[lo], sorted[hi], pos - lo as f64)
}

/// Statistics of numeric channels: `columns[c]` holds every value of channel `c`.
pub fn numeric(columns: &[Vec<f64>], integer: bool) -> Stats {
    let mut s = Stats {
        min: vec![],
        max: vec![],
        mean: vec![],
        std: vec![],
        count: columns.first().map_or(0, |c| c.len() as u64),
        quantiles: Default::default(),
        integer,
        image: false,
    };
    for c in columns {
        let n = c.len() as f64;
        let mean = c.iter().sum::<f64>() / n;
        let var = c.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
        let mut sorted = c.clone();
        sorted.sort_by(f64::total_cmp);
        s.min.push(*sorted.first().unwrap_or(&f64::NAN));
        s.max.push(*sorted.last().unwrap_or(&f64::NAN));
        s.mean.push(mean);
        s.std.push(var.sqrt());
        for (k, (_, q)) in QUANTILES.iter().enumerate() {
            s.quantiles[k].push(quantile_sorted(&sorted, *q));
        }
    }
    s
}

/// Per-channel pixel histograms of an image feature; a pixel's value is `bin / divisor` (255 for
/// colour, as LeRobot scales images into [0, 1]; 1 for depth in mm).
#[derive(Debug, Clone, PartialEq)]
pub struct Histogram {
    pub bins: Vec<Vec<u64>>,
    pub divisor: f64,
    /// Frames tallied (LeRobot's `count` for images).
    pub frames: u64,
}

impl Histogram {
    pub fn new(channels: usize, levels: usize, divisor: f64) -> Histogram {
        Histogram { bins: vec![vec![0; levels]; channels], divisor, frames: 0 }
    }

    /// Tallies one frame of interleaved 8-bit samples (`channels` per pixel): into fixed u32 tables
    /// (no bounds checks), four interleaved copies per channel so that runs of equal values do not
    /// wait on one counter, then added to the bins.
    pub fn add_u8(&mut self, samples: &[u8]) {
        let c = self.bins.len();
        let mut t = vec![[[0u32; 256]; 4]; c];
        let mut lane = 0;
        for px in samples.chunks_exact(c) {
            for (k, &v) in px.iter().enumerate() {
                t[k][lane][v as usize] += 1;
            }
            lane = (lane + 1) & 3;
        }
        for (bins, lanes) in self.bins.iter_mut().zip(&t) {
            for l in lanes {
                for (b, &n) in bins.iter_mut().zip(l) {
                    *b += n as u64;
                }
            }
        }
        self.frames += 1;
    }

    /// Tallies one frame of interleaved 16-bit samples.
    pub fn add_u16(&mut self, samples: &[u16]) {
        let c = self.bins.len();
        for px in samples.chunks_exact(c) {
            for (bins, &v) in self.bins.iter_mut().zip(px) {
                bins[v as usize] += 1;
            }
        }
        self.frames += 1;
    }

    pub fn merge(&mut self, other: &Histogram) {
        for (a, b) in self.bins.iter_mut().zip(&other.bins) {
            for (x, y) in a.iter_mut().zip(b) {
                *x += y;
            }
        }
        self.frames += other.frames;
    }

    pub fn stats(&self) -> Stats {
        let mut s = Stats {
            min: vec![],
            max: vec![],
            mean: vec![],
            std: vec![],
            count: self.frames,
            quantiles: Default::default(),
            integer: false,
            image: true,
        };
        for bins in &self.bins {
            let n: u64 = bins.iter().sum();
            let value = |b: usize| b as f64 / self.divisor;
            let first = bins.iter().position(|&c| c > 0).unwrap_or(0);
            let last = bins.iter().rposition(|&c| c > 0).unwrap_or(0);
            let mean = bins.iter().enumerate().map(|(b, &c)| value(b) * c as f64).sum::<f64>() / n as f64;
            let var =
                bins.iter().enumerate().map(|(b, &c)| (value(b) - mean).powi(2) * c as f64).sum::<f64>() / n as f64;
            // The k-th smallest value (0-based).
            let kth = |k: u64| {
                let mut seen = 0;
                for (b, &c) in bins.iter().enumerate() {
                    seen += c;
                    if seen > k {
                        return value(b);
                    }
                }
                value(last)
            };
            s.min.push(value(first));
            s.max.push(value(last));
            s.mean.push(mean);
            s.std.push(var.sqrt());
            for (k, (_, q)) in QUANTILES.iter().enumerate() {
                let pos = q * (n.saturating_sub(1)) as f64;
                let lo = pos.floor() as u64;
                let hi = (lo + 1).min(n.saturating_sub(1));
                s.quantiles[k].push(lerp(kth(lo), kth(hi), pos - lo as f64));
            }
        }
        s
    }
}

impl Stats {
    /// `(name, values per channel, integer)` in LeRobot's order: min, max, mean, std, count, q01 …
    /// q99 — the one list that stats.json and the episodes table are both written from. `count` is
    /// an integer, and so are min and max of an integer feature.
    pub fn entries(&self) -> Vec<(&'static str, Vec<f64>, bool)> {
        let mut v = vec![
            ("min", self.min.clone(), self.integer),
            ("max", self.max.clone(), self.integer),
            ("mean", self.mean.clone(), false),
            ("std", self.std.clone(), false),
            ("count", vec![self.count as f64], true),
        ];
        for (k, (name, _)) in QUANTILES.iter().enumerate() {
            v.push((name, self.quantiles[k].clone(), false));
        }
        v
    }

    /// As stats.json holds it: image values per channel as `[[v]]` (shape `[c, 1, 1]`), `count` as
    /// `[n]`.
    pub fn to_json(&self) -> Value {
        let value = |name: &str, v: &[f64], integer: bool| -> Value {
            if integer {
                Value::Array(v.iter().map(|x| json!(*x as i64)).collect())
            } else if self.image && name != "count" {
                Value::Array(v.iter().map(|x| json!([[x]])).collect())
            } else {
                json!(v)
            }
        };
        Value::Object(self.entries().into_iter().map(|(k, v, int)| (k.to_string(), value(k, &v, int))).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn quantiles_follow_numpy_linear() {
        // numpy.quantile([1, 2, 3, 4], [0.01, 0.1, 0.5, 0.9, 0.99])
        let s = numeric(&[vec![4.0, 1.0, 3.0, 2.0]], false);
        let want = [1.03, 1.3, 2.5, 3.7, 3.97];
        for (k, w) in want.iter().enumerate() {
            assert!((s.quantiles[k][0] - w).abs() < 1e-12, "{k}: {} vs {w}", s.quantiles[k][0]);
        }
        assert_eq!((s.min[0], s.max[0], s.mean[0], s.count), (1.0, 4.0, 2.5, 4));
        assert!((s.std[0] - 1.25f64.sqrt()).abs() < 1e-15);
    }

    proptest! {
        #[test]
        fn histogram_stats_equal_sorted_values(px in proptest::collection::vec(0u8..=255, 3..300)) {
            let px: Vec<u8> = px.iter().copied().take(px.len() / 3 * 3).collect();
            let mut h = Histogram::new(3, 256, 255.0);
            h.add_u8(&px);
            let hs = h.stats();
            let cols: Vec<Vec<f64>> =
                (0..3).map(|c| px.iter().skip(c).step_by(3).map(|&v| v as f64 / 255.0).collect()).collect();
            let ns = numeric(&cols, false);
            for c in 0..3 {
                prop_assert_eq!(hs.min[c], ns.min[c]);
                prop_assert_eq!(hs.max[c], ns.max[c]);
                prop_assert!((hs.mean[c] - ns.mean[c]).abs() < 1e-12);
                prop_assert!((hs.std[c] - ns.std[c]).abs() < 1e-12);
                for k in 0..5 {
                    prop_assert!((hs.quantiles[k][c] - ns.quantiles[k][c]).abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn image_stats_are_channel_nested() {
        let mut h = Histogram::new(1, 65536, 1.0);
        h.add_u16(&[0, 100, 200]);
        let j = h.stats().to_json();
        assert_eq!(j["max"], json!([[[200.0]]]));
        assert_eq!(j["count"], json!([1]));
        let n = numeric(&[vec![0.0, 5.0]], true).to_json();
        assert_eq!(n["max"], json!([5]));
    }
}
