//! Seeded synthetic data: demonstrations in the study's layout (two instruments moving smoothly, a
//! camera that follows a guidance rule), and samples from a known mixture for recovery tests.
//! Everything draws from [`SplitMix64`], so a seed gives the same numbers on every platform.

use serde::{Deserialize, Serialize};
use surgforge_contract::SplitMix64;

use crate::cholesky::cholesky_lower;
use crate::gmm::Gmm;

/// The study's recording rate (Hz).
pub const RATE_HZ: f64 = 125.0;

/// A standard normal draw (Box–Muller, one of the pair).
pub fn normal(rng: &mut SplitMix64) -> f64 {
    let u1 = 1.0 - rng.uniform(); // (0, 1]
    let u2 = rng.uniform();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// `n` samples (row-major `n × dim`) from `gmm`, and the component each came from.
pub fn sample_mixture(gmm: &Gmm, n: usize, seed: u64) -> (Vec<f64>, Vec<usize>) {
    let (d, k) = (gmm.dim, gmm.n_components());
    let factors: Vec<Vec<f64>> = (0..k)
        .map(|c| cholesky_lower(&gmm.covariances[c * d * d..(c + 1) * d * d], d).unwrap_or_else(|| vec![0.0; d * d]))
        .collect();
    let total: f64 = gmm.weights.iter().sum();
    let mut rng = SplitMix64(seed);
    let mut out = Vec::with_capacity(n * d);
    let mut labels = Vec::with_capacity(n);
    let mut z = vec![0.0; d];
    for _ in 0..n {
        let mut u = rng.uniform() * total;
        let mut c = k - 1;
        for (j, w) in gmm.weights.iter().enumerate() {
            if u < *w {
                c = j;
                break;
            }
            u -= w;
        }
        for v in z.iter_mut() {
            *v = normal(&mut rng);
        }
        let l = &factors[c];
        for i in 0..d {
            let s: f64 = (0..=i).map(|j| l[i * d + j] * z[j]).sum();
            out.push(gmm.means[c * d + i] + s);
        }
        labels.push(c);
    }
    (out, labels)
}

/// The camera's guidance rule and the instruments' motion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuidanceRule {
    /// Camera height above the instruments' midpoint with the instruments together (mm).
    pub base_distance_mm: f64,
    /// Extra height per millimetre of distance between the instruments (zoom out as they spread).
    pub zoom_per_mm: f64,
    /// Time constant of the camera's first-order lag (s).
    pub lag_s: f64,
    /// Standard deviation of the camera's position noise, per axis (mm).
    pub noise_mm: f64,
    /// Amplitude of the instruments' motion around their rest points (mm).
    pub motion_mm: f64,
}

impl Default for GuidanceRule {
    fn default() -> Self {
        GuidanceRule { base_distance_mm: 80.0, zoom_per_mm: 0.6, lag_s: 0.4, noise_mm: 0.5, motion_mm: 30.0 }
    }
}

/// A synthetic demonstration: `n × 9` tuples (left xyz, right xyz, camera xyz; mm, task frame), at
/// [`RATE_HZ`]. Each instrument moves along a sum of three seeded sinusoids per axis (periods 2–20 s)
/// around its rest point (left at x = −40 mm, right at x = +40 mm); the camera tracks the midpoint,
/// raised by `base_distance_mm + zoom_per_mm · spread`, through a first-order lag, plus noise.
pub fn guided_demonstration(n: usize, rule: &GuidanceRule, seed: u64) -> Vec<f64> {
    let mut rng = SplitMix64(seed);
    // [tool][axis][term] = (amplitude, angular frequency rad/s, phase)
    let mut terms = [[[(0.0, 0.0, 0.0); 3]; 3]; 2];
    for tool in terms.iter_mut() {
        for axis in tool.iter_mut() {
            for term in axis.iter_mut() {
                let period = rng.range(2.0, 20.0);
                *term =
                    (rule.motion_mm * rng.range(0.2, 0.6), 2.0 * std::f64::consts::PI / period, rng.range(0.0, 6.3));
            }
        }
    }
    let rest = [[-40.0, 0.0, 0.0], [40.0, 0.0, 0.0]];
    let dt = 1.0 / RATE_HZ;
    let alpha = if rule.lag_s > 0.0 { 1.0 - (-dt / rule.lag_s).exp() } else { 1.0 };
    let mut out = Vec::with_capacity(n * 9);
    let mut cam: Option<[f64; 3]> = None;
    for i in 0..n {
        let t = i as f64 * dt;
        let mut tools = [[0.0; 3]; 2];
        for (tl, pos) in tools.iter_mut().enumerate() {
            for (a, p) in pos.iter_mut().enumerate() {
                *p = rest[tl][a] + terms[tl][a].iter().map(|&(amp, w, ph)| amp * (w * t + ph).sin()).sum::<f64>();
            }
        }
        let spread = (0..3).map(|a| (tools[0][a] - tools[1][a]).powi(2)).sum::<f64>().sqrt();
        let target = [
            0.5 * (tools[0][0] + tools[1][0]),
            0.5 * (tools[0][1] + tools[1][1]),
            0.5 * (tools[0][2] + tools[1][2]) + rule.base_distance_mm + rule.zoom_per_mm * spread,
        ];
        let c = match cam {
            None => target,
            Some(c) => [0, 1, 2].map(|a| c[a] + alpha * (target[a] - c[a])),
        };
        cam = Some(c);
        out.extend_from_slice(&tools[0]);
        out.extend_from_slice(&tools[1]);
        for v in c {
            out.push(v + rule.noise_mm * normal(&mut rng));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn demonstration_is_seeded_and_follows_the_rule() {
        let rule = GuidanceRule::default();
        let a = guided_demonstration(2000, &rule, 5);
        assert_eq!(a, guided_demonstration(2000, &rule, 5));
        assert_ne!(a, guided_demonstration(2000, &rule, 6));
        // Camera above the midpoint on average, higher than the base distance.
        let n = 2000.0;
        let mean_dx: f64 = a.chunks_exact(9).map(|r| r[6] - 0.5 * (r[0] + r[3])).sum::<f64>() / n;
        let mean_dz: f64 = a.chunks_exact(9).map(|r| r[8] - 0.5 * (r[2] + r[5])).sum::<f64>() / n;
        assert!(mean_dx.abs() < 5.0, "{mean_dx}");
        assert!(mean_dz > rule.base_distance_mm, "{mean_dz}");
    }
}
