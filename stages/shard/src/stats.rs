//! Per-feature statistics over every frame of the dataset: min, max, mean, std (population),
//! count, q01 and q99 (linear interpolation between order statistics, as numpy's default),
//! computed from the frames patient by patient in memory that does not grow with the dataset.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::input::EpisodeInput;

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

/// Statistics of every frame of a dataset whose frames are read patient by patient, in bounded
/// memory: one pass for counts, sums and extremes ([`Moments`]), then passes that each narrow the
/// order statistics q01/q99 need by 12 bits of their sort key ([`QuantileSearch`]), the first of which
/// also sums the squared deviations. Order statistics are exact (the values at the ranks numpy's
/// linear interpolation reads); mean and std are summed per patient and then in patient order, so
/// they do not depend on the thread count.
///
/// Columns: `observation.state` 0..16, `action` 16..32, `timestamp` (seconds from the episode's first
/// frame) 32.
pub(crate) const COLUMNS: usize = 33;
const TIMESTAMP: usize = 32;
const DIGIT_BITS: u32 = 12;

/// f32 → an unsigned key with the order of `f32::total_cmp`.
fn f32_key(v: f32) -> u64 {
    let b = v.to_bits();
    u64::from(if b & 0x8000_0000 != 0 { !b } else { b | 0x8000_0000 })
}

fn f32_of_key(k: u64) -> f64 {
    let k = k as u32;
    f64::from(f32::from_bits(if k & 0x8000_0000 != 0 { k & 0x7fff_ffff } else { !k }))
}

fn width(col: usize) -> u32 {
    if col == TIMESTAMP { 64 } else { 32 }
}

fn value_of_key(col: usize, k: u64) -> f64 {
    if col == TIMESTAMP { k as i64 as f64 * 1e-9 } else { f32_of_key(k) }
}

/// Calls `f(column, key, value)` for every frame's 33 values, episode by episode, frame by frame.
fn for_each_value<'a>(episodes: impl IntoIterator<Item = &'a EpisodeInput>, mut f: impl FnMut(usize, u64, f64)) {
    for e in episodes {
        let t0 = e.timestamps_ns.first().copied().unwrap_or(0);
        for ((s, a), t) in e.states.iter().zip(&e.actions).zip(&e.timestamps_ns) {
            for d in 0..16 {
                f(d, f32_key(s[d]), f64::from(s[d]));
                f(16 + d, f32_key(a[d]), f64::from(a[d]));
            }
            // Timestamps never go back within an episode (checked), so the delta is ≥ 0.
            let dt = (t - t0).max(0);
            f(TIMESTAMP, dt as u64, dt as f64 * 1e-9);
        }
    }
}

/// Counts, sums and extremes of one patient's (or, merged, the dataset's) frames.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Moments {
    pub n: u64,
    sum: [f64; COLUMNS],
    min_key: [u64; COLUMNS],
    max_key: [u64; COLUMNS],
}

impl Moments {
    pub fn of<'a>(episodes: impl IntoIterator<Item = &'a EpisodeInput>) -> Moments {
        let mut m = Moments { n: 0, sum: [0.0; COLUMNS], min_key: [u64::MAX; COLUMNS], max_key: [0; COLUMNS] };
        for e in episodes {
            for_each_value([e], |c, k, v| {
                m.sum[c] += v;
                m.min_key[c] = m.min_key[c].min(k);
                m.max_key[c] = m.max_key[c].max(k);
            });
            m.n += e.frames() as u64;
        }
        m
    }

    /// The dataset's moments from its patients', in patient order.
    pub fn merge<'a>(parts: impl IntoIterator<Item = &'a Moments>) -> Moments {
        let mut m = Moments { n: 0, sum: [0.0; COLUMNS], min_key: [u64::MAX; COLUMNS], max_key: [0; COLUMNS] };
        for p in parts {
            m.n += p.n;
            for c in 0..COLUMNS {
                m.sum[c] += p.sum[c];
                m.min_key[c] = m.min_key[c].min(p.min_key[c]);
                m.max_key[c] = m.max_key[c].max(p.max_key[c]);
            }
        }
        m
    }

    fn mean(&self) -> [f64; COLUMNS] {
        std::array::from_fn(|c| self.sum[c] / self.n as f64)
    }
}

/// The ranks numpy's linear interpolation reads for quantile `q` of `n` values, and the weight.
fn ranks(n: u64, q: f64) -> (u64, u64, f64) {
    let pos = q * (n - 1) as f64;
    let lo = pos.floor() as u64;
    (lo, (lo + 1).min(n - 1), pos - lo as f64)
}

/// How many bits the next pass settles of a column whose top `known` bits are settled.
fn digit_bits(col: usize, known: u32) -> u32 {
    DIGIT_BITS.min(width(col) - known)
}

/// The key of the value at one rank of one column, found digit by digit: `prefix` holds its top
/// `known` bits, `rank` is its rank among the values that share them.
#[derive(Debug, Clone)]
struct Target {
    col: usize,
    rank: u64,
    known: u32,
    prefix: u64,
}

impl Target {
    fn done(&self) -> bool {
        self.known == width(self.col)
    }
}

/// One pass's tallies: per probe (an open prefix of one column, shared by the targets that have it)
/// a histogram of the next digit; per patient its squared deviations from the dataset mean (the
/// first pass only), summed later in patient order.
pub(crate) struct Tally {
    hist: Vec<Vec<u64>>,
    m2: Vec<(usize, [f64; COLUMNS])>,
}

/// An open prefix of one column whose next digit a pass counts.
#[derive(Debug, Clone, PartialEq)]
struct Probe {
    col: usize,
    known: u32,
    prefix: u64,
}

/// Exact q01/q99 (and std) over the dataset's frames in bounded memory; see the notes above
/// [`COLUMNS`].
pub(crate) struct QuantileSearch {
    moments: Moments,
    mean: [f64; COLUMNS],
    targets: Vec<Target>,
    /// Per column, the indices of its targets.
    by_col: Vec<Vec<usize>>,
    /// This pass's probes, the probe of each open target, and each column's probes.
    probes: Vec<Probe>,
    probe_of: Vec<Option<usize>>,
    probes_by_col: Vec<Vec<usize>>,
    m2: Option<[f64; COLUMNS]>,
}

impl QuantileSearch {
    pub fn new(moments: Moments) -> QuantileSearch {
        let mut targets = Vec::new();
        let mut by_col = vec![Vec::new(); COLUMNS];
        if moments.n > 0 {
            for (c, col_targets) in by_col.iter_mut().enumerate() {
                let (lo_k, hi_k, w) = (moments.min_key[c], moments.max_key[c], width(c));
                // Every value shares the common prefix of the smallest and the largest key.
                let common = if lo_k == hi_k { w } else { (lo_k ^ hi_k).leading_zeros() - (64 - w) };
                let prefix = if common == 0 { 0 } else { lo_k >> (w - common) };
                for q in [0.01, 0.99] {
                    let (lo, hi, _) = ranks(moments.n, q);
                    for rank in [lo, hi] {
                        col_targets.push(targets.len());
                        targets.push(Target { col: c, rank, known: common, prefix });
                    }
                }
            }
        }
        let mean = moments.mean();
        let mut search = QuantileSearch {
            moments,
            mean,
            targets,
            by_col,
            probes: vec![],
            probe_of: vec![],
            probes_by_col: vec![],
            m2: None,
        };
        search.plan_probes();
        search
    }

    /// The distinct open prefixes of the targets (lo and hi ranks of a quantile usually share one).
    fn plan_probes(&mut self) {
        self.probes.clear();
        self.probes_by_col = vec![Vec::new(); COLUMNS];
        self.probe_of = self
            .targets
            .iter()
            .map(|t| {
                if t.done() {
                    return None;
                }
                let probe = Probe { col: t.col, known: t.known, prefix: t.prefix };
                Some(self.probes.iter().position(|p| *p == probe).unwrap_or_else(|| {
                    self.probes_by_col[t.col].push(self.probes.len());
                    self.probes.push(probe);
                    self.probes.len() - 1
                }))
            })
            .collect();
    }

    /// Whether another pass over the frames is needed.
    pub fn wants_pass(&self) -> bool {
        self.moments.n > 0 && (self.m2.is_none() || !self.probes.is_empty())
    }

    pub fn empty_tally(&self) -> Tally {
        let hist = self.probes.iter().map(|p| vec![0; 1 << digit_bits(p.col, p.known)]).collect();
        Tally { hist, m2: Vec::new() }
    }

    /// Adds patient `index`'s frames to a pass's tally.
    pub fn tally(&self, tally: &mut Tally, index: usize, episodes: &[EpisodeInput]) {
        let mut m2 = [0.0; COLUMNS];
        let first = self.m2.is_none();
        for_each_value(episodes, |c, k, v| {
            if first {
                m2[c] += (v - self.mean[c]) * (v - self.mean[c]);
            }
            for &i in &self.probes_by_col[c] {
                let p = &self.probes[i];
                let w = width(c);
                let top = if p.known == 0 { 0 } else { k >> (w - p.known) };
                if top == p.prefix {
                    let d = digit_bits(c, p.known);
                    tally.hist[i][((k >> (w - p.known - d)) & ((1 << d) - 1)) as usize] += 1;
                }
            }
        });
        if first {
            tally.m2.push((index, m2));
        }
    }

    pub fn merge_tallies(mut a: Tally, b: Tally) -> Tally {
        for (x, y) in a.hist.iter_mut().zip(b.hist) {
            for (p, q) in x.iter_mut().zip(y) {
                *p += q;
            }
        }
        a.m2.extend(b.m2);
        a
    }

    /// Narrows every open target by the pass's digit histograms.
    pub fn finish_pass(&mut self, mut tally: Tally) {
        if self.m2.is_none() {
            tally.m2.sort_by_key(|(i, _)| *i);
            let mut m2 = [0.0; COLUMNS];
            for (_, part) in &tally.m2 {
                for c in 0..COLUMNS {
                    m2[c] += part[c];
                }
            }
            self.m2 = Some(m2);
        }
        for (t, probe) in self.targets.iter_mut().zip(&self.probe_of) {
            let Some(probe) = probe else { continue };
            let hist = &tally.hist[*probe];
            let d = digit_bits(t.col, t.known);
            let mut below = 0u64;
            // The counts sum to the values that share the prefix, of which the target is one.
            let digit = hist.iter().position(|&h| {
                let hit = below + h > t.rank;
                if !hit {
                    below += h;
                }
                hit
            });
            t.rank -= below;
            t.prefix = (t.prefix << d) | digit.unwrap_or(0) as u64;
            t.known += d;
        }
        self.plan_probes();
    }

    /// The statistics, once no pass is wanted; empty when there are no frames.
    pub fn stats(&self) -> BTreeMap<String, FeatureStats> {
        let mut out = BTreeMap::new();
        let n = self.moments.n;
        let Some(m2) = self.m2.filter(|_| n > 0) else {
            return out;
        };
        let value = |i: usize| value_of_key(self.targets[i].col, self.targets[i].prefix);
        let column = |c: usize| {
            let ts = &self.by_col[c];
            let q = |k: usize, q: f64| {
                let (_, _, frac) = ranks(n, q);
                let (lo, hi) = (value(ts[2 * k]), value(ts[2 * k + 1]));
                lo + (hi - lo) * frac
            };
            (
                value_of_key(c, self.moments.min_key[c]),
                value_of_key(c, self.moments.max_key[c]),
                self.mean[c],
                (m2[c] / n as f64).sqrt(),
                q(0, 0.01),
                q(1, 0.99),
            )
        };
        for (name, cols) in [("observation.state", 0..16), ("action", 16..32), ("timestamp", 32..33)] {
            let mut s = FeatureStats {
                count: n,
                min: vec![],
                max: vec![],
                mean: vec![],
                std: vec![],
                q01: vec![],
                q99: vec![],
            };
            for c in cols {
                let (min, max, mean, std, q01, q99) = column(c);
                s.min.push(min);
                s.max.push(max);
                s.mean.push(mean);
                s.std.push(std);
                s.q01.push(q01);
                s.q99.push(q99);
            }
            out.insert(name.to_string(), s);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use surgforge_contract::ToolState;

    fn quantile(sorted: &[f64], q: f64) -> f64 {
        let pos = q * (sorted.len() - 1) as f64;
        let lo = pos.floor() as usize;
        let hi = (lo + 1).min(sorted.len() - 1);
        sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
    }

    /// The in-memory form (every value of a column, sorted) that the streamed statistics are checked
    /// against: element `d` over every frame is `column(d)`.
    fn column_stats(dims: usize, column: impl Fn(usize) -> Vec<f64>) -> Option<FeatureStats> {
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

    fn episode(id: &str, rows: &[(i64, f32, f32)]) -> EpisodeInput {
        let mut states = Vec::new();
        let mut actions = Vec::new();
        for (i, (_, s, a)) in rows.iter().enumerate() {
            let mut st = [0.0f32; 16];
            let mut ac = [0.0f32; 16];
            for d in 0..16 {
                st[d] = if d % 3 == 0 { *s * (d as f32 + 1.0) } else { (i % 7) as f32 - 3.0 };
                ac[d] = if d % 2 == 0 { *a } else { -0.0 };
            }
            states.push(ToolState(st));
            actions.push(ToolState(ac));
        }
        EpisodeInput {
            patient_id: "p".into(),
            scene_id: "p".into(),
            episode_id: id.into(),
            timestamps_ns: rows.iter().map(|r| r.0).collect(),
            states,
            actions,
            camera_info: None,
            images: crate::FrameImages::Memory { color_png: Default::default(), depth_png: None },
            camera_poses: None,
            scene: None,
        }
    }

    fn streamed(patients: &[Vec<EpisodeInput>]) -> BTreeMap<String, FeatureStats> {
        let parts: Vec<Moments> = patients.iter().map(|p| Moments::of(p.iter())).collect();
        let mut search = QuantileSearch::new(Moments::merge(&parts));
        let mut passes = 0;
        while search.wants_pass() {
            // Patients tallied out of order and in two halves, as threads would.
            let (mut a, mut b) = (search.empty_tally(), search.empty_tally());
            for (i, p) in patients.iter().enumerate().rev() {
                search.tally(if i % 2 == 0 { &mut a } else { &mut b }, i, p);
            }
            search.finish_pass(QuantileSearch::merge_tallies(b, a));
            passes += 1;
            assert!(passes <= 6, "no more than ⌈64 / 12⌉ passes");
        }
        search.stats()
    }

    fn in_memory(patients: &[Vec<EpisodeInput>]) -> BTreeMap<String, FeatureStats> {
        let eps: Vec<&EpisodeInput> = patients.iter().flatten().collect();
        let mut out = BTreeMap::new();
        type Pick = fn(&EpisodeInput) -> &Vec<ToolState>;
        for (name, pick) in [("observation.state", (|e| &e.states) as Pick), ("action", |e| &e.actions)] {
            let column = |d: usize| eps.iter().flat_map(|e| pick(e).iter().map(move |r| f64::from(r[d]))).collect();
            if let Some(s) = column_stats(16, column) {
                out.insert(name.to_string(), s);
            }
        }
        let ts = |_: usize| {
            eps.iter().flat_map(|e| e.timestamps_ns.iter().map(|t| (t - e.timestamps_ns[0]) as f64 * 1e-9)).collect()
        };
        if let Some(s) = column_stats(1, ts) {
            out.insert("timestamp".to_string(), s);
        }
        out
    }

    fn close(a: &[f64], b: &[f64]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-9 * (1.0 + x.abs().max(y.abs())))
    }

    proptest! {
        #[test]
        fn streamed_statistics_equal_the_sorted_ones(
            patients in prop::collection::vec(
                prop::collection::vec(
                    prop::collection::vec((0i64..5_000_000_000, -1e6f32..1e6, prop::sample::select(vec![0.0f32, -0.0, 1.5, -7.25, 3e-38])), 1..40),
                    0..3),
                1..5),
        ) {
            let patients: Vec<Vec<EpisodeInput>> = patients
                .into_iter()
                .map(|eps| eps.into_iter().enumerate().map(|(i, mut rows)| {
                    rows.sort_by_key(|r| r.0);
                    episode(&format!("e{i}"), &rows)
                }).collect())
                .collect();
            let (s, m) = (streamed(&patients), in_memory(&patients));
            prop_assert_eq!(s.keys().collect::<Vec<_>>(), m.keys().collect::<Vec<_>>());
            for (name, a) in &s {
                let b = &m[name];
                prop_assert_eq!(a.count, b.count);
                // Order statistics exactly; sums up to their order of addition.
                prop_assert_eq!(&a.min, &b.min, "{} min", name);
                prop_assert_eq!(&a.max, &b.max, "{} max", name);
                prop_assert_eq!(&a.q01, &b.q01, "{} q01", name);
                prop_assert_eq!(&a.q99, &b.q99, "{} q99", name);
                prop_assert!(close(&a.mean, &b.mean) && close(&a.std, &b.std), "{} mean/std", name);
            }
        }
    }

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
