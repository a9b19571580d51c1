//! Primitive readers for the two ROS wire formats, over a byte slice (sans-io).
//!
//! - **CDR** (ROS 2, XCDR1 as rmw/Fast-CDR writes it): a 4-byte encapsulation header
//!   (`00 00` big endian, `00 01` little endian, then 2 option bytes); every primitive aligned to
//!   its own size (8 for `float64`) counted from the end of that header; strings are a `u32` length
//!   that includes a terminating NUL; sequences a `u32` count.
//! - **ROS 1**: little endian, no alignment, strings a `u32` length without NUL, `time` as
//!   `u32 secs, u32 nsecs`, and `std_msgs/Header` begins with a `u32 seq`.
//!
//! Both are read through one [`WireReader`], so each message decoder is written once.

use crate::error::DecodeError;

/// Which wire format a [`WireReader`] reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WireFormat {
    Cdr,
    Ros1,
}

/// A cursor over one serialized message.
#[derive(Debug, Clone)]
pub struct WireReader<'a> {
    buf: &'a [u8],
    pos: usize,
    /// Alignment origin (CDR: just after the encapsulation header).
    origin: usize,
    big_endian: bool,
    format: WireFormat,
}

type R<T> = Result<T, DecodeError>;

impl<'a> WireReader<'a> {
    /// A CDR reader; checks and skips the 4-byte encapsulation header.
    pub fn cdr(buf: &'a [u8]) -> R<Self> {
        if buf.len() < 4 {
            return Err(DecodeError::Truncated {
                field: "CDR encapsulation header",
                offset: 0,
                needed: 4,
                available: buf.len(),
            });
        }
        let id = u16::from_be_bytes([buf[0], buf[1]]);
        let big_endian = match id {
            0x0000 => true,
            0x0001 => false,
            other => return Err(DecodeError::Encapsulation(other)),
        };
        Ok(Self { buf, pos: 4, origin: 4, big_endian, format: WireFormat::Cdr })
    }

    /// A ROS 1 reader over the whole buffer.
    pub fn ros1(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0, origin: 0, big_endian: false, format: WireFormat::Ros1 }
    }

    /// A reader of `format` over `buf`.
    pub fn new(format: WireFormat, buf: &'a [u8]) -> R<Self> {
        match format {
            WireFormat::Cdr => Self::cdr(buf),
            WireFormat::Ros1 => Ok(Self::ros1(buf)),
        }
    }

    pub fn format(&self) -> WireFormat {
        self.format
    }

    /// Bytes not read yet.
    pub fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }

    fn align(&mut self, n: usize) -> R<()> {
        if self.format == WireFormat::Cdr {
            let rel = self.pos - self.origin;
            let pad = (n - rel % n) % n;
            // Trailing padding may be cut off only if nothing follows; we need the bytes anyway.
            self.take(pad, "alignment padding")?;
        }
        Ok(())
    }

    fn take(&mut self, n: usize, field: &'static str) -> R<&'a [u8]> {
        if self.remaining() < n {
            return Err(DecodeError::Truncated { field, offset: self.pos, needed: n, available: self.remaining() });
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, field: &'static str) -> R<[u8; N]> {
        self.align(N)?;
        let s = self.take(N, field)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        if self.big_endian {
            a.reverse();
        }
        // `a` is now little endian.
        Ok(a)
    }

    pub fn u8(&mut self, field: &'static str) -> R<u8> {
        Ok(self.take(1, field)?[0])
    }

    pub fn bool(&mut self, field: &'static str) -> R<bool> {
        Ok(self.u8(field)? != 0)
    }

    pub fn u32(&mut self, field: &'static str) -> R<u32> {
        Ok(u32::from_le_bytes(self.array(field)?))
    }

    pub fn i32(&mut self, field: &'static str) -> R<i32> {
        Ok(i32::from_le_bytes(self.array(field)?))
    }

    pub fn f32(&mut self, field: &'static str) -> R<f32> {
        Ok(f32::from_le_bytes(self.array(field)?))
    }

    pub fn f64(&mut self, field: &'static str) -> R<f64> {
        Ok(f64::from_le_bytes(self.array(field)?))
    }

    /// Length of a sequence whose elements take at least `min_elem` bytes each; refuses a count
    /// that the rest of the buffer cannot hold (so corrupt data never drives a huge allocation).
    pub fn seq_len(&mut self, field: &'static str, min_elem: usize) -> R<usize> {
        let at = self.pos;
        let n = self.u32(field)? as usize;
        let need = n.saturating_mul(min_elem);
        if need > self.remaining() {
            return Err(DecodeError::Truncated { field, offset: at, needed: need, available: self.remaining() });
        }
        Ok(n)
    }

    pub fn string(&mut self, field: &'static str) -> R<String> {
        self.str_ref(field).map(str::to_string)
    }

    /// A string borrowed from the buffer.
    pub fn str_ref(&mut self, field: &'static str) -> R<&'a str> {
        let n = self.seq_len(field, 1)?;
        let raw = self.take(n, field)?;
        let raw = match self.format {
            // The length counts the NUL; tolerate writers that write 0 for "".
            WireFormat::Cdr => raw.strip_suffix(&[0]).unwrap_or(raw),
            WireFormat::Ros1 => raw,
        };
        std::str::from_utf8(raw).map_err(|e| DecodeError::Invalid { field, reason: format!("not UTF-8: {e}") })
    }

    /// `uint8[]`: borrowed from the buffer, no copy.
    pub fn bytes(&mut self, field: &'static str) -> R<&'a [u8]> {
        let n = self.seq_len(field, 1)?;
        self.take(n, field)
    }

    pub fn f64_seq(&mut self, field: &'static str) -> R<Vec<f64>> {
        let n = self.seq_len(field, 8)?;
        (0..n).map(|_| self.f64(field)).collect()
    }

    pub fn f32_seq(&mut self, field: &'static str) -> R<Vec<f32>> {
        let n = self.seq_len(field, 4)?;
        (0..n).map(|_| self.f32(field)).collect()
    }

    pub fn i32_seq(&mut self, field: &'static str) -> R<Vec<i32>> {
        let n = self.seq_len(field, 4)?;
        (0..n).map(|_| self.i32(field)).collect()
    }

    pub fn string_seq(&mut self, field: &'static str) -> R<Vec<String>> {
        let n = self.seq_len(field, 4)?;
        (0..n).map(|_| self.string(field)).collect()
    }

    pub fn f64_array<const N: usize>(&mut self, field: &'static str) -> R<[f64; N]> {
        let mut a = [0.0; N];
        for v in &mut a {
            *v = self.f64(field)?;
        }
        Ok(a)
    }

    /// `builtin_interfaces/Time` (int32 sec, uint32 nanosec) or ROS 1 `time` (uint32, uint32),
    /// as nanoseconds.
    pub fn time_ns(&mut self, field: &'static str) -> R<i64> {
        let sec = match self.format {
            WireFormat::Cdr => i64::from(self.i32(field)?),
            WireFormat::Ros1 => i64::from(self.u32(field)?),
        };
        let nsec = i64::from(self.u32(field)?);
        // ROS times keep nanoseconds below one second; a larger value is a corrupt or foreign
        // stamp (and would not survive re-encoding; found by `fuzz/` target `cdr`).
        if nsec >= 1_000_000_000 {
            return Err(DecodeError::Invalid { field, reason: format!("{nsec} nanoseconds (at most 999999999)") });
        }
        Ok(sec * 1_000_000_000 + nsec)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn nanoseconds_of_a_second_or_more_are_invalid() {
        for format in [WireFormat::Ros1, WireFormat::Cdr] {
            let mut bytes = if format == WireFormat::Cdr { vec![0, 1, 0, 0] } else { Vec::new() };
            bytes.extend(7u32.to_le_bytes());
            bytes.extend(999_999_999u32.to_le_bytes());
            let mut r = WireReader::new(format, &bytes).expect("reader");
            assert_eq!(r.time_ns("stamp").expect("a valid time"), 7_999_999_999);
            let n = bytes.len();
            bytes[n - 4..].copy_from_slice(&1_000_000_000u32.to_le_bytes());
            let mut r = WireReader::new(format, &bytes).expect("reader");
            let e = r.time_ns("stamp").expect_err("a second of nanoseconds").to_string();
            assert!(e.contains("invalid stamp: 1000000000 nanoseconds"), "{e}");
        }
    }

    use super::*;

    #[test]
    fn cdr_aligns_from_after_the_header() {
        // LE: u8 at rel 0, pad 7, f64 at rel 8.
        let mut b = vec![0, 1, 0, 0, 7];
        b.extend([0; 7]);
        b.extend(1.5f64.to_le_bytes());
        let mut r = WireReader::cdr(&b).unwrap();
        assert_eq!(r.u8("a").unwrap(), 7);
        assert_eq!(r.f64("b").unwrap(), 1.5);
        assert_eq!(r.remaining(), 0);
    }

    #[test]
    fn cdr_big_endian() {
        let mut b = vec![0, 0, 0, 0];
        b.extend(0x01020304u32.to_be_bytes());
        b.extend([0u8; 4]); // align the double to 8
        b.extend((-2.25f64).to_be_bytes());
        let mut r = WireReader::cdr(&b).unwrap();
        assert_eq!(r.u32("a").unwrap(), 0x01020304);
        assert_eq!(r.f64("b").unwrap(), -2.25);
    }

    #[test]
    fn cdr_strings_carry_a_nul() {
        let mut b = vec![0, 1, 0, 0];
        b.extend(4u32.to_le_bytes());
        b.extend(b"abc\0");
        b.extend(0u32.to_le_bytes()); // a writer that writes 0 for ""
        let mut r = WireReader::cdr(&b).unwrap();
        assert_eq!(r.string("s").unwrap(), "abc");
        assert_eq!(r.string("t").unwrap(), "");
    }

    #[test]
    fn ros1_has_no_alignment_and_no_nul() {
        let mut b = vec![9u8];
        b.extend(2u32.to_le_bytes());
        b.extend(b"hi");
        b.extend(3.0f64.to_le_bytes());
        b.extend(5u32.to_le_bytes());
        b.extend(7u32.to_le_bytes());
        let mut r = WireReader::ros1(&b);
        assert_eq!(r.u8("a").unwrap(), 9);
        assert_eq!(r.string("s").unwrap(), "hi");
        assert_eq!(r.f64("f").unwrap(), 3.0);
        assert_eq!(r.time_ns("t").unwrap(), 5_000_000_007);
    }

    #[test]
    fn truncation_names_the_field() {
        let b = [0u8, 1, 0, 0, 1, 2];
        let mut r = WireReader::cdr(&b).unwrap();
        let e = r.u32("height").unwrap_err();
        assert!(matches!(e, DecodeError::Truncated { field: "height", offset: 4, needed: 4, available: 2 }));
        assert!(WireReader::cdr(&[0, 1]).is_err());
    }

    #[test]
    fn absurd_sequence_lengths_are_refused_before_allocating() {
        let mut b = vec![0, 1, 0, 0];
        b.extend(u32::MAX.to_le_bytes());
        let mut r = WireReader::cdr(&b).unwrap();
        assert!(matches!(r.f64_seq("d"), Err(DecodeError::Truncated { .. })));
    }

    #[test]
    fn lying_lengths_of_strings_bytes_and_sequences_are_refused() {
        type ReadLen = fn(&mut WireReader<'_>) -> R<usize>;
        let reads: [(ReadLen, usize); 7] = [
            (|r| r.string("s").map(|v| v.len()), 1),
            (|r| r.str_ref("s").map(str::len), 1),
            (|r| r.bytes("b").map(<[u8]>::len), 1),
            (|r| r.string_seq("n").map(|v| v.len()), 4),
            (|r| r.i32_seq("i").map(|v| v.len()), 4),
            (|r| r.f32_seq("f").map(|v| v.len()), 4),
            (|r| r.f64_seq("d").map(|v| v.len()), 8),
        ];
        for format in [WireFormat::Cdr, WireFormat::Ros1] {
            let mut b = if format == WireFormat::Cdr { vec![0, 1, 0, 0] } else { vec![] };
            let at = b.len();
            b.extend(u32::MAX.to_le_bytes());
            b.extend([0u8; 120]);
            for (read, min_elem) in reads {
                let mut r = WireReader::new(format, &b).unwrap();
                let want = DecodeError::Truncated {
                    field: "",
                    offset: at,
                    needed: u32::MAX as usize * min_elem,
                    available: 120,
                };
                match read(&mut r) {
                    Err(DecodeError::Truncated { field, offset, needed, available }) => {
                        assert_eq!(DecodeError::Truncated { field: "", offset, needed, available }, want, "{field}")
                    }
                    other => panic!("{format:?} {min_elem}: {other:?}"),
                }
            }
        }
    }

    #[test]
    fn other_encapsulations_are_refused() {
        assert_eq!(WireReader::cdr(&[0, 3, 0, 0]).unwrap_err(), DecodeError::Encapsulation(3));
    }
}
