//! The inverse of [`crate::wire::WireReader`]: serializes primitives in CDR (little endian,
//! XCDR1 alignment) or ROS 1 layout. Used to write bags (scripted expert, benchmarks) and tests.

use crate::wire::WireFormat;

#[derive(Debug, Clone)]
pub struct WireWriter {
    buf: Vec<u8>,
    origin: usize,
    format: WireFormat,
}

impl WireWriter {
    /// A little-endian CDR writer (encapsulation `00 01 00 00`).
    pub fn cdr() -> Self {
        Self { buf: vec![0, 1, 0, 0], origin: 4, format: WireFormat::Cdr }
    }

    pub fn ros1() -> Self {
        Self { buf: Vec::new(), origin: 0, format: WireFormat::Ros1 }
    }

    pub fn new(format: WireFormat) -> Self {
        match format {
            WireFormat::Cdr => Self::cdr(),
            WireFormat::Ros1 => Self::ros1(),
        }
    }

    pub fn format(&self) -> WireFormat {
        self.format
    }

    pub fn into_bytes(self) -> Vec<u8> {
        self.buf
    }

    fn align(&mut self, n: usize) {
        if self.format == WireFormat::Cdr {
            let rel = self.buf.len() - self.origin;
            let pad = (n - rel % n) % n;
            self.buf.extend(std::iter::repeat_n(0u8, pad));
        }
    }

    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }

    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }

    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }

    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }

    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend(v.to_le_bytes());
    }

    fn len(&mut self, n: usize) {
        // Message fields in this crate never approach 4 GiB; saturate rather than wrap.
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }

    pub fn string(&mut self, s: &str) {
        match self.format {
            WireFormat::Cdr => {
                self.len(s.len() + 1);
                self.buf.extend(s.as_bytes());
                self.buf.push(0);
            }
            WireFormat::Ros1 => {
                self.len(s.len());
                self.buf.extend(s.as_bytes());
            }
        }
    }

    pub fn bytes(&mut self, b: &[u8]) {
        self.len(b.len());
        self.buf.extend(b);
    }

    pub fn f64_seq(&mut self, v: &[f64]) {
        self.len(v.len());
        v.iter().for_each(|x| self.f64(*x));
    }

    pub fn f32_seq(&mut self, v: &[f32]) {
        self.len(v.len());
        v.iter().for_each(|x| self.f32(*x));
    }

    pub fn i32_seq(&mut self, v: &[i32]) {
        self.len(v.len());
        v.iter().for_each(|x| self.i32(*x));
    }

    pub fn string_seq(&mut self, v: &[String]) {
        self.len(v.len());
        v.iter().for_each(|x| self.string(x));
    }

    pub fn f64_array(&mut self, v: &[f64]) {
        v.iter().for_each(|x| self.f64(*x));
    }

    /// Nanoseconds as `builtin_interfaces/Time` or ROS 1 `time` (negative times clamp to 0 in ROS 1).
    pub fn time_ns(&mut self, t: i64) {
        let t = if self.format == WireFormat::Ros1 { t.max(0) } else { t };
        let sec = t.div_euclid(1_000_000_000);
        let nsec = t.rem_euclid(1_000_000_000) as u32;
        match self.format {
            WireFormat::Cdr => self.i32(sec as i32),
            WireFormat::Ros1 => self.u32(sec.max(0) as u32),
        }
        self.u32(nsec);
    }
}
