//! Whole-volume passes over stored voxel bytes, typed per datatype and run in parallel blocks: the
//! statistics of `pipeline inspect` ([`value_stats`]) and the label-map conversion ([`labels`]).
//!
//! The generic path ([`super::convert::raw_value`] per voxel, an f64 for every one, then a sequential
//! sum) cost more than inflating a highly compressible label map; these loops read each stored type as
//! itself. Results do not depend on the number of threads: blocks have a fixed size and are combined in
//! order, and integer sums are exact.

use super::convert::raw_value;
use super::header::DataType;
use crate::value_stats::ValueStats;
use rayon::prelude::*;

/// Voxels per parallel block.
const BLOCK: usize = 1 << 20;

/// A stored integer type read from its bytes in either byte order.
trait StoredInt: Copy + Send + Sync {
    const SIZE: usize;
    fn get(c: &[u8], big: bool) -> Self;
    fn wide(self) -> i128;
    /// `self as i64`: exact for the types of 32 bits or less, which are the only ones it is used for.
    fn narrow(self) -> i64;
    /// `self as i32`: exact for the types of 16 bits or less, which are the only ones it is used for.
    fn small(self) -> i32;
    const MIN: Self;
    const MAX: Self;
}

macro_rules! stored_int {
    ($($t:ty),*) => {$(
        impl StoredInt for $t {
            const SIZE: usize = std::mem::size_of::<$t>();
            #[inline(always)]
            fn get(c: &[u8], big: bool) -> Self {
                let b = c.try_into().expect("chunk of the type's size");
                if big { <$t>::from_be_bytes(b) } else { <$t>::from_le_bytes(b) }
            }
            #[inline(always)]
            fn wide(self) -> i128 {
                self as i128
            }
            #[inline(always)]
            fn narrow(self) -> i64 {
                self as i64
            }
            #[inline(always)]
            fn small(self) -> i32 {
                self as i32
            }
            const MIN: Self = <$t>::MIN;
            const MAX: Self = <$t>::MAX;
        }
    )*};
}
stored_int!(u8, i8, i16, u16, i32, u32, i64, u64);

/// Min, max and exact sum of the stored integers `bytes` (whole voxels of `T`); `None` when empty.
fn int_extent<T: StoredInt + Ord + bytemuck::Pod>(bytes: &[u8], big: bool) -> Option<(i128, i128, i128)> {
    if big == cfg!(target_endian = "big") && bytemuck::try_cast_slice::<u8, T>(bytes).is_ok() {
        // Native order, aligned: whole blocks as typed slices, one vectorized pass per figure.
        return bytes
            .par_chunks(BLOCK * T::SIZE)
            .map(|block| slice_extent(bytemuck::cast_slice::<u8, T>(block)))
            .collect::<Vec<_>>()
            .into_iter()
            .flatten()
            .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1), a.2 + b.2));
    }
    if big {
        int_extent_with::<T>(bytes, |c| T::get(c, true))
    } else {
        int_extent_with::<T>(bytes, |c| T::get(c, false))
    }
}

/// Min, max and exact sum of a block of at most [`BLOCK`] values.
/// (`fold`s rather than `Iterator::min`, and sums in the narrowest exact integer: these vectorize.)
fn slice_extent<T: StoredInt + Ord>(s: &[T]) -> Option<(i128, i128, i128)> {
    if s.is_empty() {
        return None;
    }
    let (mut lo, mut hi, mut sum) = (T::MAX, T::MIN, 0i128);
    // Three passes per 4096 values, which stay in L1 between them.
    for c in s.chunks(4096) {
        lo = c.iter().fold(lo, |a, &b| a.min(b));
        hi = c.iter().fold(hi, |a, &b| a.max(b));
        sum += match T::SIZE {
            // 4096 values of 16 bits or less sum exactly in i32.
            1 | 2 => c.iter().map(|v| v.small()).sum::<i32>() as i128,
            4 => c.iter().map(|v| v.narrow()).sum::<i64>() as i128,
            _ => c.iter().map(|v| v.wide()).sum::<i128>(),
        };
    }
    Some((lo.wide(), hi.wide(), sum))
}

/// [`int_extent`] with the byte order fixed at compile time, for data in the other order or unaligned.
#[inline(always)]
fn int_extent_with<T: StoredInt + Ord>(bytes: &[u8], get: impl Fn(&[u8]) -> T + Sync) -> Option<(i128, i128, i128)> {
    bytes
        .par_chunks(BLOCK * T::SIZE)
        .map(|block| {
            let mut it = block.chunks_exact(T::SIZE).map(&get);
            let first = it.next()?;
            let (mut lo, mut hi) = (first, first);
            // Types of 32 bits or less sum a block exactly in i64 (2^20 values of under 2^32 each).
            let mut sum64: i64 = first.narrow();
            let mut sum128: i128 = 0;
            let narrow = T::SIZE <= 4;
            for v in it {
                lo = lo.min(v);
                hi = hi.max(v);
                if narrow {
                    sum64 += v.narrow();
                } else {
                    sum128 += v.wide();
                }
            }
            let sum = if narrow { sum64 as i128 } else { sum128 + first.wide() };
            Some((lo.wide(), hi.wide(), sum))
        })
        .collect::<Vec<_>>()
        .into_iter()
        .flatten()
        .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1), a.2 + b.2))
}

/// Statistics of a block of values, combined block by block in storage order.
fn float_block(values: impl Iterator<Item = f64>) -> ValueStats {
    ValueStats::of(values)
}

fn combine(blocks: Vec<ValueStats>) -> ValueStats {
    let mut out = ValueStats::of(std::iter::empty());
    let (mut min, mut max) = (f64::INFINITY, f64::NEG_INFINITY);
    for b in blocks {
        if let (Some(lo), Some(hi)) = (b.min, b.max) {
            min = min.min(lo);
            max = max.max(hi);
        }
        out.sum += b.sum;
        out.finite += b.finite;
        out.nan += b.nan;
        out.infinite += b.infinite;
    }
    let some = out.finite > 0;
    out.min = some.then_some(min);
    out.max = some.then_some(max);
    out.mean = some.then(|| out.sum / out.finite as f64);
    out
}

/// The statistics of every voxel's scaled value (slope and intercept applied) over the stored bytes
/// `bytes` (whole voxels), as [`ValueStats::of`] defines them.
///
/// Integer types: min and max are the scaled extremes (scaling is monotonic), and the sum is
/// `slope × Σ raw + finite × inter` from the exact integer sum, so it is the exact sum correctly rounded
/// when there is no scaling. Floating types, and scalings that make a value non-finite: per-voxel values
/// summed in fixed blocks of 2^20 voxels, blocks added in order.
pub(super) fn value_stats(dt: DataType, big: bool, scaling: Option<(f64, f64)>, bytes: &[u8]) -> ValueStats {
    let ints = match dt {
        DataType::U8 => Some(int_extent::<u8>(bytes, big)),
        DataType::I8 => Some(int_extent::<i8>(bytes, big)),
        DataType::I16 => Some(int_extent::<i16>(bytes, big)),
        DataType::U16 => Some(int_extent::<u16>(bytes, big)),
        DataType::I32 => Some(int_extent::<i32>(bytes, big)),
        DataType::U32 => Some(int_extent::<u32>(bytes, big)),
        DataType::I64 => Some(int_extent::<i64>(bytes, big)),
        DataType::U64 => Some(int_extent::<u64>(bytes, big)),
        DataType::F32 | DataType::F64 => None,
    };
    let n = (bytes.len() / dt.size()) as u64;
    if let Some(extent) = ints {
        let Some((lo, hi, sum)) = extent else { return ValueStats::of(std::iter::empty()) };
        let (slope, inter) = scaling.unwrap_or((1.0, 0.0));
        let (a, b) = (lo as f64 * slope + inter, hi as f64 * slope + inter);
        // Scaled extremes that are finite bound every scaled value, so all are finite.
        if a.is_finite() && b.is_finite() {
            let sum = match scaling {
                None => sum as f64,
                Some(_) => sum as f64 * slope + n as f64 * inter,
            };
            return ValueStats {
                min: Some(a.min(b)),
                max: Some(a.max(b)),
                sum,
                mean: Some(sum / n as f64),
                finite: n,
                nan: 0,
                infinite: 0,
            };
        }
    }
    let size = dt.size();
    let (slope, inter) = scaling.unwrap_or((1.0, 0.0));
    let blocks = bytes
        .par_chunks(BLOCK * size)
        .map(|block| float_block(block.chunks_exact(size).map(|c| raw_value(dt, big, c) * slope + inter)))
        .collect();
    combine(blocks)
}

/// The first voxel (index) of a block of stored integers outside 0..=255, if any.
fn first_out_of_byte<T: StoredInt>(block: &[u8], big: bool) -> Option<usize> {
    block.chunks_exact(T::SIZE).position(|c| !(0..=255).contains(&T::get(c, big).wide()))
}

fn int_labels<T: StoredInt>(bytes: &[u8], big: bool) -> Result<Vec<u8>, (usize, i128)> {
    let bad = bytes
        .par_chunks(BLOCK * T::SIZE)
        .enumerate()
        .filter_map(|(k, block)| first_out_of_byte::<T>(block, big).map(|i| k * BLOCK + i))
        .min();
    if let Some(at) = bad {
        return Err((at, T::get(&bytes[at * T::SIZE..(at + 1) * T::SIZE], big).wide()));
    }
    let mut out: Vec<u8> = super::huge::zeroed(bytes.len() / T::SIZE);
    out.par_chunks_mut(BLOCK).zip(bytes.par_chunks(BLOCK * T::SIZE)).for_each(|(o, block)| {
        for (d, c) in o.iter_mut().zip(block.chunks_exact(T::SIZE)) {
            *d = T::get(c, big).wide() as u8;
        }
    });
    Ok(out)
}

/// Whether [`labels`] converts this kind of stored voxel: integers stored without scaling (floats and
/// scaled values take the per-value path, which checks each value is whole).
pub(super) fn typed_labels_apply(dt: DataType, scaling: Option<(f64, f64)>) -> bool {
    scaling.is_none() && !matches!(dt, DataType::F32 | DataType::F64)
}

/// The stored integers `data` (no scaling: see [`typed_labels_apply`]) as u8 labels, `data` itself for
/// u8; `Err((voxel, value))` names the first voxel outside 0..=255.
pub(super) fn labels(dt: DataType, big: bool, data: Vec<u8>) -> Result<Vec<u8>, (usize, i128)> {
    match dt {
        DataType::U8 => Ok(data),
        DataType::I8 => int_labels::<i8>(&data, big),
        DataType::I16 => int_labels::<i16>(&data, big),
        DataType::U16 => int_labels::<u16>(&data, big),
        DataType::I32 => int_labels::<i32>(&data, big),
        DataType::U32 => int_labels::<u32>(&data, big),
        DataType::I64 => int_labels::<i64>(&data, big),
        DataType::U64 => int_labels::<u64>(&data, big),
        DataType::F32 | DataType::F64 => unreachable!("typed_labels_apply excludes floats"),
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{ALL, stored};
    use super::*;

    /// Against the per-value definition, for every type, both byte orders, with and without scaling,
    /// over more than one block.
    #[test]
    fn typed_stats_agree_with_the_per_value_definition() {
        let n = BLOCK * 2 + 17;
        let values: Vec<f64> = (0..n).map(|k| ((k * 7919) % 251) as f64).collect();
        for dt in ALL {
            for big in [false, true] {
                for scaling in [None, Some((0.5, -3.0)), Some((-2.0, 10.0))] {
                    let bytes = stored(dt, big, &values);
                    let (s, i) = scaling.unwrap_or((1.0, 0.0));
                    let want = ValueStats::of(bytes.chunks_exact(dt.size()).map(|c| raw_value(dt, big, c) * s + i));
                    let got = value_stats(dt, big, scaling, &bytes);
                    assert_eq!((got.min, got.max, got.finite, got.nan), (want.min, want.max, want.finite, want.nan));
                    // These sums are exact in f64 both ways.
                    assert_eq!(got.sum, want.sum, "{dt:?} big {big} scaling {scaling:?}");
                    // Unaligned for every type wider than a byte: the per-voxel path, same figures.
                    let mut shifted = vec![0u8];
                    shifted.extend_from_slice(&bytes);
                    assert_eq!(value_stats(dt, big, scaling, &shifted[1..]), got, "{dt:?} unaligned");
                }
            }
        }
    }

    #[test]
    fn non_finite_floats_and_overflowing_scalings_are_counted() {
        let mut values = vec![1.0, f64::NAN, f64::INFINITY, -2.0];
        values.extend(std::iter::repeat_n(0.25, BLOCK));
        let bytes = stored(DataType::F32, false, &values);
        let got = value_stats(DataType::F32, false, None, &bytes);
        assert_eq!((got.finite, got.nan, got.infinite), (BLOCK as u64 + 2, 1, 1));
        assert_eq!((got.min, got.max), (Some(-2.0), Some(1.0)));
        assert_eq!(got.sum, -1.0 + 0.25 * BLOCK as f64);
        // A slope that overflows the largest value: that value is infinite, the others finite.
        let bytes = stored(DataType::U8, false, &[0.0, 1.0, 255.0]);
        let got = value_stats(DataType::U8, false, Some((1e307, 0.0)), &bytes);
        assert_eq!((got.finite, got.infinite, got.max), (2, 1, Some(1e307)));
        assert_eq!(value_stats(DataType::I16, false, None, &[]).min, None);
    }

    #[test]
    fn labels_are_checked_and_converted_per_type() {
        let n = BLOCK + 5;
        // i8 holds labels up to 127 only.
        let top = |dt| if dt == DataType::I8 { 128 } else { 256 };
        for dt in ALL {
            let values: Vec<f64> = (0..n).map(|k| (k % top(dt)) as f64).collect();
            for big in [false, true] {
                if !typed_labels_apply(dt, None) {
                    assert!(matches!(dt, DataType::F32 | DataType::F64));
                    continue;
                }
                let got = labels(dt, big, stored(dt, big, &values)).unwrap();
                assert_eq!(got, values.iter().map(|&v| v as u8).collect::<Vec<_>>(), "{dt:?} big {big}");
            }
        }
        let mut bad: Vec<f64> = (0..n).map(|k| (k % 256) as f64).collect();
        bad[BLOCK + 3] = 256.0;
        bad[BLOCK + 4] = -1.0;
        assert_eq!(labels(DataType::I16, true, stored(DataType::I16, true, &bad)), Err((BLOCK + 3, 256)));
        assert!(!typed_labels_apply(DataType::U8, Some((2.0, 0.0))));
    }
}
