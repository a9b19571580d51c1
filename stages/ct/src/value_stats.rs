//! [`ValueStats`]: min, max, sum and counts of a volume's voxel values, as the NIfTI and DICOM
//! inspect reports give them. A leaf module: [`crate::inspect`] and [`crate::dicom`] both use it.

use serde::Serialize;

/// Statistics of voxel values (the scaled values of a NIfTI file, the HU of a DICOM series).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ValueStats {
    /// Over finite values only; `None` when there are none.
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub sum: f64,
    pub mean: Option<f64>,
    pub finite: u64,
    pub nan: u64,
    /// ±infinity.
    pub infinite: u64,
}

impl ValueStats {
    /// Accumulates `values` in order (so the sum is reproducible).
    pub fn of(values: impl Iterator<Item = f64>) -> Self {
        let (mut min, mut max, mut sum) = (f64::INFINITY, f64::NEG_INFINITY, 0.0);
        let (mut finite, mut nan, mut infinite) = (0u64, 0u64, 0u64);
        for v in values {
            if v.is_finite() {
                min = min.min(v);
                max = max.max(v);
                sum += v;
                finite += 1;
            } else if v.is_nan() {
                nan += 1;
            } else {
                infinite += 1;
            }
        }
        let some = finite > 0;
        ValueStats {
            min: some.then_some(min),
            max: some.then_some(max),
            sum,
            mean: some.then(|| sum / finite as f64),
            finite,
            nan,
            infinite,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nan_and_infinity_are_counted_apart() {
        let s = ValueStats::of([1.0, f64::NAN, f64::INFINITY, 3.0].into_iter());
        assert_eq!((s.finite, s.nan, s.infinite, s.sum, s.mean), (2, 1, 1, 4.0, Some(2.0)));
        assert_eq!(ValueStats::of(std::iter::empty()).min, None);
    }
}
