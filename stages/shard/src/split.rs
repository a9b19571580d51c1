//! Patient-level splits: every episode of a patient lands in the same split, so that no patient's
//! anatomy is seen in training and in test.
//!
//! Patients are ordered by sha256(`<seed>:<patient_id>`) and cut into test, validation, train by
//! the fractions (largest-remainder rounding; a split whose fraction is > 0 gets at least one
//! patient while train keeps at least one). The order depends only on the ids and the seed, so a
//! patient's split does not change when its data change.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::input::sha256_hex;
use crate::params::ShardParams;

pub const SPLIT_NAMES: [&str; 3] = ["train", "validation", "test"];

/// `split name → sorted patient ids`, plus how they were made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Splits {
    pub method: String,
    pub seed: u64,
    #[schemars(extend("additionalProperties" = {"type": "number", "minimum": 0, "maximum": 1}))]
    pub fractions: BTreeMap<String, f64>,
    #[schemars(extend("propertyNames" = {"enum": SPLIT_NAMES}))]
    pub patients: BTreeMap<String, Vec<String>>,
}

impl Splits {
    pub fn split_of(&self, patient: &str) -> Option<&str> {
        self.patients.iter().find(|(_, ps)| ps.iter().any(|p| p == patient)).map(|(s, _)| s.as_str())
    }
}

/// Assigns sorted, deduplicated `patients` to splits.
pub fn assign_splits(patients: &[String], params: &ShardParams) -> Splits {
    let mut ids: Vec<&String> = patients.iter().collect();
    ids.sort();
    ids.dedup();
    let n = ids.len();
    let mut order: Vec<(String, &String)> =
        ids.iter().map(|p| (sha256_hex(format!("{}:{}", params.split_seed, p).as_bytes()), *p)).collect();
    order.sort();
    let fr = [params.test_fraction, params.validation_fraction];
    // Largest remainder over (test, validation, train).
    let exact = [fr[0] * n as f64, fr[1] * n as f64, params.train_fraction * n as f64];
    let mut counts: Vec<usize> = exact.iter().map(|x| x.floor() as usize).collect();
    let mut rem: Vec<(usize, f64)> = exact.iter().enumerate().map(|(i, x)| (i, x - x.floor())).collect();
    rem.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    let mut left = n - counts.iter().sum::<usize>();
    for (i, _) in rem {
        if left == 0 {
            break;
        }
        counts[i] += 1;
        left -= 1;
    }
    // Non-empty splits where asked for, while train keeps one.
    for k in 0..2 {
        if fr[k] > 0.0 && counts[k] == 0 && counts[2] > 1 {
            counts[k] += 1;
            counts[2] -= 1;
        }
    }
    let mut out: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let names = ["test", "validation", "train"];
    let mut it = order.into_iter().map(|(_, p)| p.clone());
    for (k, name) in names.iter().enumerate() {
        let mut ps: Vec<String> = it.by_ref().take(counts[k]).collect();
        ps.sort();
        if !ps.is_empty() || (k != 1 || params.validation_fraction > 0.0) {
            out.insert(name.to_string(), ps);
        }
    }
    let mut fractions = BTreeMap::new();
    fractions.insert("train".into(), params.train_fraction);
    fractions.insert("test".into(), params.test_fraction);
    if params.validation_fraction > 0.0 {
        fractions.insert("validation".into(), params.validation_fraction);
    }
    Splits {
        method: "patient-level, sha256(seed:patient_id) order".into(),
        seed: params.split_seed,
        fractions,
        patients: out,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ids(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("case_{i:05}")).collect()
    }

    #[test]
    fn splits_are_patient_level_deterministic_and_sized() {
        let p = ShardParams::default();
        let s = assign_splits(&ids(20), &p);
        assert_eq!(s.patients["train"].len(), 17);
        assert_eq!(s.patients["test"].len(), 3);
        assert!(!s.patients.contains_key("validation"));
        assert_eq!(s, assign_splits(&ids(20).into_iter().rev().collect::<Vec<_>>(), &p));
        // Tiny datasets still get a test patient.
        let s = assign_splits(&ids(3), &p);
        assert_eq!((s.patients["train"].len(), s.patients["test"].len()), (2, 1));
        let one = assign_splits(&ids(1), &p);
        assert_eq!(one.patients["train"].len(), 1);
        // Validation when asked; the seed changes membership.
        let pv = ShardParams { train_fraction: 0.7, validation_fraction: 0.15, ..Default::default() };
        let s = assign_splits(&ids(20), &pv);
        assert_eq!(s.patients["validation"].len(), 3);
        let other = assign_splits(&ids(20), &ShardParams { split_seed: 7, ..Default::default() });
        assert_ne!(other.patients["test"], assign_splits(&ids(20), &p).patients["test"]);
        let all: usize = s.patients.values().map(Vec::len).sum();
        assert_eq!(all, 20);
        assert!(s.split_of("case_00000").is_some());
    }
}
