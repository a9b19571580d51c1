//! Stored voxel bytes → values: any datatype, either byte order, with scl_slope/scl_inter, to f64 or to
//! i16 Hounsfield units (appended, in pieces, or in place).

use super::header::{DataType, NiftiHeader};

/// Converts stored bytes, arriving in pieces that need not end on a voxel boundary, to HU.
pub(super) struct HuConverter {
    datatype: DataType,
    big: bool,
    scaling: Option<(f64, f64)>,
    carry: Vec<u8>,
}

impl HuConverter {
    pub(super) fn new(h: &NiftiHeader) -> Self {
        HuConverter { datatype: h.datatype, big: h.big_endian, scaling: h.scaling(), carry: Vec::new() }
    }

    pub(super) fn push(&mut self, mut bytes: &[u8], out: &mut Vec<i16>) {
        let size = self.datatype.size();
        if !self.carry.is_empty() {
            let take = (size - self.carry.len()).min(bytes.len());
            self.carry.extend_from_slice(&bytes[..take]);
            bytes = &bytes[take..];
            if self.carry.len() < size {
                return;
            }
            let whole = std::mem::take(&mut self.carry);
            self.convert(&whole, out);
        }
        let whole = bytes.len() / size * size;
        self.convert(&bytes[..whole], out);
        self.carry.extend_from_slice(&bytes[whole..]);
    }

    fn convert(&self, bytes: &[u8], out: &mut Vec<i16>) {
        push_hu(self.datatype, self.big, self.scaling, bytes, out);
    }
}

/// Converts the stored voxels at the start of `buf` (viewed as bytes) to HU in place, as [`push_hu`]
/// does: `buf` holds at least `voxels` i16s and the stored bytes. Values of 2 bytes convert where they
/// are (in parallel); wider ones front to back (each HU value lands at or before its source), 1-byte
/// ones back to front.
pub(super) fn hu_in_place(h: &NiftiHeader, buf: &mut [i16], voxels: usize) {
    use rayon::prelude::*;
    let (dt, big, scaling) = (h.datatype, h.big_endian, h.scaling());
    let size = dt.size();
    if dt == DataType::I16 && scaling.is_none() {
        if big != cfg!(target_endian = "big") {
            buf[..voxels].par_iter_mut().for_each(|v| *v = v.swap_bytes());
        }
        return;
    }
    let hu = move |c: &[u8]| {
        let v = raw_value(dt, big, c);
        hu_of(match scaling {
            None => v,
            Some((slope, inter)) => v * slope + inter,
        })
    };
    if size == 2 {
        buf[..voxels].par_iter_mut().for_each(|v| *v = hu(&v.to_ne_bytes()));
        return;
    }
    let bytes: &mut [u8] = bytemuck::cast_slice_mut(buf);
    if size > 2 {
        let mut c = [0u8; 8];
        for k in 0..voxels {
            c[..size].copy_from_slice(&bytes[k * size..(k + 1) * size]);
            bytes[2 * k..2 * k + 2].copy_from_slice(&hu(&c[..size]).to_ne_bytes());
        }
    } else {
        for k in (0..voxels).rev() {
            let v = hu(&bytes[k..k + 1]);
            bytes[2 * k..2 * k + 2].copy_from_slice(&v.to_ne_bytes());
        }
    }
}

/// A scaled value as HU: rounded to the nearest integer and clamped to i16; NaN becomes -1024 (air).
#[inline]
fn hu_of(v: f64) -> i16 {
    if v.is_nan() { -1024 } else { v.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16 }
}

/// Appends the HU values of whole stored voxels `bytes`.
pub(super) fn push_hu(dt: DataType, big: bool, scaling: Option<(f64, f64)>, bytes: &[u8], out: &mut Vec<i16>) {
    match (dt, scaling) {
        (DataType::I16, None) if !big => out.extend(bytes.chunks_exact(2).map(|c| i16::from_le_bytes([c[0], c[1]]))),
        (DataType::I16, None) => out.extend(bytes.chunks_exact(2).map(|c| i16::from_be_bytes([c[0], c[1]]))),
        (_, None) => out.extend(bytes.chunks_exact(dt.size()).map(|c| hu_of(raw_value(dt, big, c)))),
        (_, Some((slope, inter))) => {
            out.extend(bytes.chunks_exact(dt.size()).map(|c| hu_of(raw_value(dt, big, c) * slope + inter)))
        }
    }
}

pub(super) fn raw_value(dt: DataType, big: bool, c: &[u8]) -> f64 {
    macro_rules! num {
        ($t:ty) => {{
            let b = c.try_into().expect("chunk of the type's size");
            (if big { <$t>::from_be_bytes(b) } else { <$t>::from_le_bytes(b) }) as f64
        }};
    }
    match dt {
        DataType::U8 => c[0] as f64,
        DataType::I8 => c[0] as i8 as f64,
        DataType::I16 => num!(i16),
        DataType::U16 => num!(u16),
        DataType::I32 => num!(i32),
        DataType::U32 => num!(u32),
        DataType::I64 => num!(i64),
        DataType::U64 => num!(u64),
        DataType::F32 => num!(f32),
        DataType::F64 => num!(f64),
    }
}
