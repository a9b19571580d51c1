//! Choosing the number of components: fit every `N` in a range (in parallel), score each by BIC
//! and AIC, choose the lowest BIC, and draw the curve as an SVG.
//!
//! On large data the sweep fits a seeded random subsample ([`SelectParams::subsample`], 50,000 samples
//! by default): the BIC's shape over `N` settles long before the study's 327,043 samples, and the
//! sweep costs ~Σ N fits' worth of passes. Fit the chosen `N` on all samples afterwards
//! ([`crate::fit`]). The criteria are computed on the samples the sweep used.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use surgforge_contract::SplitMix64;

use crate::gmm::{FitParams, GmmError, fit};

/// `[stages.guidance.select]`: the sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SelectParams {
    /// Smallest `N` tried (1).
    pub min_components: usize,
    /// Largest `N` tried (30, the study's range).
    pub max_components: usize,
    /// Fit at most this many samples, drawn without replacement with `fit.seed` (50,000); `None`
    /// fits them all.
    pub subsample: Option<usize>,
    /// Every fit's parameters (`n_components` is set by the sweep).
    pub fit: FitParams,
}

impl Default for SelectParams {
    fn default() -> Self {
        SelectParams { min_components: 1, max_components: 30, subsample: Some(50_000), fit: FitParams::default() }
    }
}

/// One fit of the sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub n_components: usize,
    pub bic: f64,
    pub aic: f64,
    /// Mean log-likelihood per sample (nats).
    pub log_likelihood: f64,
    pub iterations: usize,
    pub converged: bool,
}

/// The sweep's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Selection {
    pub curve: Vec<CurvePoint>,
    /// `N` with the lowest BIC (the smallest such `N` on a tie).
    pub chosen: usize,
    /// `N` with the lowest AIC.
    pub best_aic: usize,
    /// Samples each fit used.
    pub n_samples: usize,
}

/// A seeded subsample of `m` rows (sorted, so the data keep their order).
fn subsample(samples: &[f64], dim: usize, m: usize, seed: u64) -> Vec<f64> {
    let n = samples.len() / dim;
    let mut idx: Vec<usize> = (0..n).collect();
    let mut rng = SplitMix64(seed ^ 0x5e1e_c7ed);
    for i in 0..m {
        let j = i + rng.below(n - i);
        idx.swap(i, j);
    }
    let mut chosen = idx[..m].to_vec();
    chosen.sort_unstable();
    chosen.iter().flat_map(|&r| samples[r * dim..(r + 1) * dim].iter().copied()).collect()
}

/// Fits every `N` in `min_components..=max_components` and chooses by BIC.
pub fn select(samples: &[f64], dim: usize, params: &SelectParams) -> Result<Selection, GmmError> {
    let (lo, hi) = (params.min_components, params.max_components);
    if lo == 0 || hi < lo {
        return Err(GmmError::Params(format!("component range {lo}..={hi} is empty or starts at 0")));
    }
    if dim == 0 || !samples.len().is_multiple_of(dim) {
        return Err(GmmError::Shape { len: samples.len(), dim });
    }
    let n = samples.len() / dim;
    let owned;
    let data = match params.subsample {
        Some(m) if m < n => {
            owned = subsample(samples, dim, m, params.fit.seed);
            &owned[..]
        }
        _ => samples,
    };
    // Largest N first: the longest fits start early and the small ones fill in.
    let mut curve: Vec<CurvePoint> = (lo..=hi)
        .rev()
        .collect::<Vec<_>>()
        .into_par_iter()
        .map(|k| {
            let f = fit(data, dim, &FitParams { n_components: k, ..params.fit.clone() })?;
            Ok(CurvePoint {
                n_components: k,
                bic: f.stats.bic,
                aic: f.stats.aic,
                log_likelihood: f.stats.log_likelihood,
                iterations: f.stats.iterations,
                converged: f.stats.converged,
            })
        })
        .collect::<Result<_, GmmError>>()?;
    curve.reverse();
    let argmin =
        |f: fn(&CurvePoint) -> f64| curve.iter().fold(&curve[0], |b, p| if f(p) < f(b) { p } else { b }).n_components;
    let chosen = argmin(|p| p.bic);
    let best_aic = argmin(|p| p.aic);
    Ok(Selection { curve, chosen, best_aic, n_samples: data.len() / dim })
}

/// A round tick step of about `span / 5`.
fn tick_step(span: f64) -> f64 {
    let raw = (span / 5.0).max(f64::MIN_POSITIVE);
    let mag = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag)
}

/// The BIC and AIC curves as a standalone SVG (BIC blue, AIC orange, the chosen `N` marked).
pub fn curve_svg(sel: &Selection) -> String {
    use std::fmt::Write;
    let (w, h, ml, mr, mt, mb) = (720.0, 420.0, 90.0, 20.0, 30.0, 50.0);
    let (pw, ph) = (w - ml - mr, h - mt - mb);
    let xs: Vec<f64> = sel.curve.iter().map(|p| p.n_components as f64).collect();
    let (x0, x1) = (xs[0], xs[xs.len() - 1].max(xs[0] + 1.0));
    let vals = sel.curve.iter().flat_map(|p| [p.bic, p.aic]).filter(|v| v.is_finite());
    let (mut y0, mut y1) = vals.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if y1.partial_cmp(&y0) != Some(std::cmp::Ordering::Greater) {
        (y0, y1) = (y0 - 1.0, y0 + 1.0);
    }
    let step = tick_step(y1 - y0);
    let (y0, y1) = ((y0 / step).floor() * step, (y1 / step).ceil() * step);
    let px = |x: f64| ml + (x - x0) / (x1 - x0) * pw;
    let py = |y: f64| mt + (y1 - y) / (y1 - y0) * ph;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="18" text-anchor="middle">BIC and AIC over the number of components ({} samples)</text>"#,
        w / 2.0,
        sel.n_samples
    );
    let _ = writeln!(s, r#"<path d="M{ml},{mt} V{} H{}" stroke="black" fill="none"/>"#, mt + ph, ml + pw);
    let xstep = if x1 - x0 > 15.0 { 5.0 } else { 1.0 };
    let mut x = (x0 / xstep).ceil() * xstep;
    while x <= x1 + 1e-9 {
        let _ = writeln!(
            s,
            r#"<path d="M{0:.1},{1} v5" stroke="black"/><text x="{0:.1}" y="{2}" text-anchor="middle">{3}</text>"#,
            px(x),
            mt + ph,
            mt + ph + 18.0,
            x
        );
        x += xstep;
    }
    let mut y = y0;
    while y <= y1 + step * 1e-9 {
        let _ = writeln!(
            s,
            r#"<path d="M{0},{1:.1} h-5" stroke="black"/><text x="{2}" y="{3:.1}" text-anchor="end">{4:.4e}</text>"#,
            ml,
            py(y),
            ml - 8.0,
            py(y) + 4.0,
            y
        );
        y += step;
    }
    let _ = writeln!(s, r#"<text x="{}" y="{}" text-anchor="middle">components N</text>"#, ml + pw / 2.0, h - 12.0);
    for (name, colour, f) in
        [("BIC", "steelblue", (|p: &CurvePoint| p.bic) as fn(&CurvePoint) -> f64), ("AIC", "darkorange", |p| p.aic)]
    {
        let pts: Vec<String> = sel
            .curve
            .iter()
            .filter(|p| f(p).is_finite())
            .map(|p| format!("{:.1},{:.1}", px(p.n_components as f64), py(f(p))))
            .collect();
        let _ = writeln!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{colour}" stroke-width="2"><title>{name}</title></polyline>"#,
            pts.join(" ")
        );
    }
    let ly = mt + 10.0;
    let _ = writeln!(
        s,
        r#"<path d="M{0},{1} h20" stroke="steelblue" stroke-width="2"/><text x="{2}" y="{3}">BIC</text>"#,
        ml + pw - 90.0,
        ly,
        ml + pw - 65.0,
        ly + 4.0
    );
    let _ = writeln!(
        s,
        r#"<path d="M{0},{1} h20" stroke="darkorange" stroke-width="2"/><text x="{2}" y="{3}">AIC</text>"#,
        ml + pw - 90.0,
        ly + 18.0,
        ml + pw - 65.0,
        ly + 22.0
    );
    if let Some(p) = sel.curve.iter().find(|p| p.n_components == sel.chosen) {
        let (cx, cy) = (px(p.n_components as f64), py(p.bic));
        let _ = writeln!(
            s,
            r#"<path d="M{cx:.1},{mt} V{}" stroke="gray" stroke-dasharray="4 3"/><circle cx="{cx:.1}" cy="{cy:.1}" r="5" fill="none" stroke="crimson" stroke-width="2"/><text x="{:.1}" y="{}" fill="crimson">N = {} (min BIC)</text>"#,
            mt + ph,
            cx + 6.0,
            mt + 14.0,
            p.n_components
        );
    }
    s.push_str("</svg>\n");
    s
}

/// Writes [`curve_svg`] to a file.
pub fn write_curve_svg(path: &std::path::Path, sel: &Selection) -> std::io::Result<()> {
    std::fs::write(path, curve_svg(sel))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gmm::Gmm;
    use crate::synthetic::sample_mixture;

    #[test]
    fn bic_picks_the_true_number_on_clear_data() {
        let g = Gmm::new(
            2,
            vec![0.3, 0.3, 0.4],
            vec![0.0, 0.0, 20.0, 0.0, 10.0, 20.0],
            vec![1.0, 0.3, 0.3, 1.0, 1.0, -0.2, -0.2, 1.0, 2.0, 0.0, 0.0, 1.0],
        )
        .expect("gmm");
        let (x, _) = sample_mixture(&g, 1500, 11);
        let p = SelectParams { min_components: 1, max_components: 6, subsample: Some(1200), ..SelectParams::default() };
        let sel = select(&x, 2, &p).expect("select");
        assert_eq!(sel.chosen, 3, "{:#?}", sel.curve);
        assert_eq!(sel.n_samples, 1200);
        assert_eq!(sel.curve.len(), 6);
        let svg = curve_svg(&sel);
        assert!(svg.starts_with("<svg") && svg.contains("N = 3") && svg.matches("<polyline").count() == 2);
        assert_eq!(select(&x, 2, &p).expect("again"), sel);
    }

    #[test]
    fn refuses_empty_range() {
        let p = SelectParams { min_components: 3, max_components: 2, ..SelectParams::default() };
        assert!(matches!(select(&[0.0; 10], 2, &p), Err(GmmError::Params(_))));
    }
}
