//! The training curves as a standalone SVG (`OUT/curves.svg`, rewritten after every epoch): the
//! temporal loss of training and validation on a log scale, and the validation position MAE per tool
//! beside holding the last action (dashed: what copying the input scores), over the epochs.

use std::fmt::Write;

use crate::eval::OfflineMetrics;
use crate::train::EpochRecord;

/// A round step of about a fifth of `span`.
fn tick_step(span: f64) -> f64 {
    let raw = (span / 5.0).max(1e-12);
    let mag = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag)
}

struct Panel {
    top: f64,
    height: f64,
    y0: f64,
    y1: f64,
}

const W: f64 = 720.0;
const ML: f64 = 80.0;
const MR: f64 = 150.0;

impl Panel {
    fn y(&self, v: f64) -> f64 {
        self.top + (self.y1 - v) / (self.y1 - self.y0).max(1e-12) * self.height
    }
}

/// Draws `series` (name, colour, dashed, points) into `p`, with its axes and y ticks (`log`: the
/// values are log10s, labelled as powers).
fn panel(
    s: &mut String,
    p: &Panel,
    x: &dyn Fn(f64) -> f64,
    epochs: usize,
    series: &[(String, &str, bool, Vec<(f64, f64)>)],
    log: bool,
    label: &str,
) {
    let pw = W - ML - MR;
    let _ = writeln!(s, r#"<path d="M{ML},{} V{} H{}" stroke="black" fill="none"/>"#, p.top, p.top + p.height, ML + pw);
    let step = if log { 1.0 } else { tick_step(p.y1 - p.y0) };
    let mut v = (p.y0 / step).ceil() * step;
    while v <= p.y1 + step * 1e-9 {
        let text = if log { format!("1e{v:.0}") } else { format!("{v:.3}") };
        let _ = writeln!(
            s,
            r#"<path d="M{ML},{0:.1} h-5" stroke="black"/><text x="{1}" y="{2:.1}" text-anchor="end">{text}</text>"#,
            p.y(v),
            ML - 8.0,
            p.y(v) + 4.0
        );
        v += step;
    }
    let xstep = tick_step(epochs.max(1) as f64).max(1.0);
    let mut e = 0.0;
    while e <= (epochs.max(1) - 1) as f64 + 1e-9 {
        let _ = writeln!(
            s,
            r#"<path d="M{0:.1},{1} v5" stroke="black"/><text x="{0:.1}" y="{2}" text-anchor="middle">{e}</text>"#,
            x(e),
            p.top + p.height,
            p.top + p.height + 16.0
        );
        e += xstep;
    }
    let _ = writeln!(
        s,
        r#"<text x="16" y="{:.1}" transform="rotate(-90 16 {:.1})" text-anchor="middle">{label}</text>"#,
        p.top + p.height / 2.0,
        p.top + p.height / 2.0
    );
    for (i, (name, colour, dashed, pts)) in series.iter().enumerate() {
        let dash = if *dashed { r#" stroke-dasharray="6 4""# } else { "" };
        let d: Vec<String> = pts.iter().map(|(e, v)| format!("{:.1},{:.1}", x(*e), p.y(*v))).collect();
        let _ = writeln!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{colour}" stroke-width="2"{dash}><title>{name}</title></polyline>"#,
            d.join(" ")
        );
        let ly = p.top + 10.0 + 18.0 * i as f64;
        let _ = writeln!(
            s,
            r#"<path d="M{0},{1} h20" stroke="{colour}" stroke-width="2"{dash}/><text x="{2}" y="{3}">{name}</text>"#,
            ML + pw + 10.0,
            ly,
            ML + pw + 35.0,
            ly + 4.0
        );
    }
}

fn range(values: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (lo, hi) =
        values.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 { (lo - 0.5, hi + 0.5) } else { (lo - pad * (hi - lo), hi + pad * (hi - lo)) }
}

/// The curves of `history`; `hold` is holding the last action on the validation split (absent
/// without one).
pub fn curves_svg(history: &[EpochRecord], hold: Option<&OfflineMetrics>) -> String {
    let (h, mt, gap) = (560.0, 34.0, 50.0);
    let ph = (h - mt - 2.0 * gap) / 2.0;
    let pw = W - ML - MR;
    let n = history.len();
    let x = |e: f64| ML + if n > 1 { e / (n - 1) as f64 * pw } else { pw / 2.0 };
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="{W}" height="{h}" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="20" text-anchor="middle">Training: temporal loss and validation position MAE over {n} epochs</text>"#,
        W / 2.0
    );

    let log_pts = |f: &dyn Fn(&EpochRecord) -> Option<f64>| -> Vec<(f64, f64)> {
        history.iter().filter_map(|r| f(r).filter(|v| *v > 0.0).map(|v| (r.epoch as f64, v.log10()))).collect()
    };
    let losses = vec![
        ("training loss".to_string(), "steelblue", false, log_pts(&|r| Some(r.train_loss))),
        ("validation loss".to_string(), "darkorange", false, log_pts(&|r| r.validation_loss)),
    ];
    let (lo, hi) = range(losses.iter().flat_map(|l| l.3.iter().map(|p| p.1)), 0.05);
    let top = Panel { top: mt, height: ph, y0: lo.floor(), y1: hi.ceil() };
    panel(&mut s, &top, &x, n, &losses, true, "loss");

    let mae = |f: fn(&OfflineMetrics) -> f64| -> Vec<(f64, f64)> {
        history.iter().filter_map(|r| r.validation.as_ref().map(|m| (r.epoch as f64, f(m)))).collect()
    };
    let mut maes = vec![
        ("cauter".to_string(), "crimson", false, mae(|m| m.cauter_position_mae_cm)),
        ("grasper".to_string(), "seagreen", false, mae(|m| m.grasper_position_mae_cm)),
    ];
    if let Some(hold) = hold {
        let flat = |v: f64| vec![(0.0, v), ((n.max(1) - 1) as f64, v)];
        maes.push(("cauter, hold".to_string(), "crimson", true, flat(hold.cauter_position_mae_cm)));
        maes.push(("grasper, hold".to_string(), "seagreen", true, flat(hold.grasper_position_mae_cm)));
    }
    let (lo, hi) = range(maes.iter().flat_map(|l| l.3.iter().map(|p| p.1)), 0.05);
    let bottom = Panel { top: mt + ph + gap, height: ph, y0: lo.min(0.0).max(0.0), y1: hi };
    panel(&mut s, &bottom, &x, n, &maes, false, "validation MAE, cm");
    let _ = writeln!(s, r#"<text x="{}" y="{}" text-anchor="middle">epoch</text>"#, ML + pw / 2.0, h - 10.0);
    s.push_str("</svg>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(epoch: usize, loss: f64, mae: f64) -> EpochRecord {
        let m = OfflineMetrics {
            frames: 10,
            episodes: 1,
            cauter_position_mae_cm: mae,
            grasper_position_mae_cm: mae / 2.0,
            cauter_position_error_cm: 0.0,
            grasper_position_error_cm: 0.0,
            cauter_orientation_error_deg: 0.0,
            grasper_orientation_error_deg: 0.0,
            grasper_jaw_error_deg: 0.0,
            cutting_accuracy: 1.0,
        };
        EpochRecord {
            epoch,
            train_loss: loss,
            validation_loss: Some(loss * 1.1),
            validation: Some(m),
            learning_rate: 1e-3,
            windows: 10,
            seconds: 1.0,
            samples_per_s: 10.0,
        }
    }

    #[test]
    fn curves_have_every_series_and_epoch() {
        let h: Vec<EpochRecord> = (0..4).map(|e| record(e, 0.5 / (e + 1) as f64, 0.02 / (e + 1) as f64)).collect();
        let hold = h[0].validation.clone().unwrap();
        let svg = curves_svg(&h, Some(&hold));
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<polyline").count(), 6);
        for name in ["training loss", "validation loss", "cauter", "grasper, hold"] {
            assert!(svg.contains(&format!("<title>{name}</title>")), "{name}");
        }
        // Each loss series has a point per epoch.
        let first = svg.lines().find(|l| l.contains("<title>training loss</title>")).unwrap();
        assert_eq!(first.split("points=\"").nth(1).unwrap().split('"').next().unwrap().split(' ').count(), 4);
        assert!(!svg.contains("NaN") && !svg.contains("inf"));
        // No validation split: the loss panel alone has lines, and nothing breaks on one epoch.
        let mut one = vec![record(0, 0.3, 0.01)];
        one[0].validation = None;
        one[0].validation_loss = None;
        let svg = curves_svg(&one, None);
        assert!(!svg.contains("NaN") && svg.contains("<title>training loss</title>"));
    }
}
