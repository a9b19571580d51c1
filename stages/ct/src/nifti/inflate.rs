//! A deflate (RFC 1951) decoder that starts and stops at any bit offset, for
//! [`super::parallel_inflate`]: table-driven Huffman decoding (11-bit primary tables with subtables, as
//! libdeflate), a 64-bit bit buffer refilled a word at a time, and copy loops that move 8 bytes per
//! step. Input is read on demand from a [`Source`] through a bounded buffer, so a thread never holds
//! more than [`INPUT_BUFFER`] bytes of the compressed file.
//!
//! Two ways to decode a block: [`Inflater::block`] writes real bytes and fails on a back-reference
//! before the start of its output; [`Inflater::block_marked`] is for a decoder started mid-stream with
//! an unknown 32 KiB window: each output byte copied from that window (directly or through earlier such
//! bytes) is marked, with the index of the window byte it equals ([`Unknowns`]), and filled in once the
//! window is known ([`Unknowns::resolve`]).
//!
//! Nothing here panics on any input: every failure is an [`InflateError`].

use std::io;

/// The deflate window: the farthest a back-reference reaches, in bytes.
pub(crate) const WINDOW: usize = 32 * 1024;
/// Bytes of compressed input held per decoder.
pub(crate) const INPUT_BUFFER: usize = 1 << 20;
/// Bytes kept before the read position when the input buffer slides, so that whole bytes already in
/// the bit buffer can be given back (stored blocks).
const KEEP_BEHIND: usize = 16;
/// Input bytes the fast loop needs buffered ahead of its position (one 8-byte refill, with room).
const FAST_INPUT_MARGIN: usize = 16;
/// Output bytes the fast loop needs left: three literals, or the longest match and a copy's overshoot.
const FAST_OUTPUT_MARGIN: usize = 258 + 16;

/// Random access to the compressed bytes: a slice in memory, or a file read with `pread`.
pub(crate) trait Source: Sync {
    fn size(&self) -> u64;
    /// Reads up to `buf.len()` bytes at `offset`; 0 only at the end.
    fn read_at(&self, offset: u64, buf: &mut [u8]) -> io::Result<usize>;
}

impl Source for [u8] {
    fn size(&self) -> u64 {
        self.len() as u64
    }
    fn read_at(&self, offset: u64, buf: &mut [u8]) -> io::Result<usize> {
        let start = usize::try_from(offset).unwrap_or(usize::MAX).min(self.len());
        let n = buf.len().min(self.len() - start);
        buf[..n].copy_from_slice(&self[start..start + n]);
        Ok(n)
    }
}

impl Source for std::fs::File {
    fn size(&self) -> u64 {
        self.metadata().map(|m| m.len()).unwrap_or(0)
    }
    fn read_at(&self, offset: u64, buf: &mut [u8]) -> io::Result<usize> {
        loop {
            match std::os::unix::fs::FileExt::read_at(self, buf, offset) {
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                r => return r,
            }
        }
    }
}

/// Why decoding stopped.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum InflateError {
    /// The bits are not valid deflate data (or the gzip framing around them is wrong).
    Corrupt(&'static str),
    /// The data ends before the stream does.
    Truncated,
    /// The output slice is full before the block ends.
    OutputFull,
    /// Reading the compressed file failed.
    Io(io::ErrorKind),
    /// Valid or not, this input is not for this decoder (several gzip members, a guess that did not
    /// fit): decode it sequentially instead.
    Fallback(&'static str),
}

impl std::fmt::Display for InflateError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            InflateError::Corrupt(what) => write!(f, "invalid deflate data: {what}"),
            InflateError::Truncated => f.write_str("compressed data ends inside the stream"),
            InflateError::OutputFull => f.write_str("output buffer full"),
            InflateError::Io(kind) => write!(f, "read failed: {kind}"),
            InflateError::Fallback(why) => write!(f, "not decoded in parallel: {why}"),
        }
    }
}

type Result<T> = std::result::Result<T, InflateError>;

// A decode table entry (u32): bits 0..5 the codeword length, 5..10 the extra bits (lengths and
// distances) or the subtable's index bits, 10..13 the kind, 16..32 the value (literal byte, length or
// distance base, subtable offset).
const KIND_LITERAL: u32 = 0;
const KIND_LENGTH: u32 = 1;
const KIND_END: u32 = 2;
const KIND_SUBTABLE: u32 = 3;
const KIND_INVALID: u32 = 4;
const KIND_DISTANCE: u32 = 5;

const fn entry(kind: u32, len: u32, extra: u32, value: u32) -> u32 {
    len | (extra << 5) | (kind << 10) | (value << 16)
}
#[inline(always)]
fn e_len(e: u32) -> u32 {
    e & 31
}
#[inline(always)]
fn e_extra(e: u32) -> u32 {
    (e >> 5) & 31
}
#[inline(always)]
fn e_kind(e: u32) -> u32 {
    (e >> 10) & 7
}
#[inline(always)]
fn e_value(e: u32) -> u32 {
    e >> 16
}

const LITLEN_BITS: u32 = 11;
const DIST_BITS: u32 = 8;
const CODELEN_BITS: u32 = 7;

const LENGTH_BASE: [u16; 29] =
    [3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19, 23, 27, 31, 35, 43, 51, 59, 67, 83, 99, 115, 131, 163, 195, 227, 258];
const LENGTH_EXTRA: [u8; 29] = [0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0];
const DIST_BASE: [u16; 30] = [
    1, 2, 3, 4, 5, 7, 9, 13, 17, 25, 33, 49, 65, 97, 129, 193, 257, 385, 513, 769, 1025, 1537, 2049, 3073, 4097, 6145,
    8193, 12289, 16385, 24577,
];
const DIST_EXTRA: [u8; 30] =
    [0, 0, 0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7, 8, 8, 9, 9, 10, 10, 11, 11, 12, 12, 13, 13];
const CODELEN_ORDER: [usize; 19] = [16, 17, 18, 0, 8, 7, 9, 6, 10, 5, 11, 4, 12, 3, 13, 2, 14, 1, 15];

/// Which alphabet a table decodes.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Alphabet {
    LitLen,
    Dist,
    CodeLen,
}

/// Builds a canonical Huffman decode table into `table` from code lengths (0: unused symbol).
/// Over-subscribed codes are errors; incomplete ones too, except a single one-bit code (zlib's rule)
/// and, for distances, no code at all.
fn build_table(lengths: &[u8], alphabet: Alphabet, table: &mut Vec<u32>) -> Result<()> {
    let primary = match alphabet {
        Alphabet::LitLen => LITLEN_BITS,
        Alphabet::Dist => DIST_BITS,
        Alphabet::CodeLen => CODELEN_BITS,
    };
    let mut count = [0u16; 16];
    for &l in lengths {
        count[l as usize & 15] += 1;
    }
    count[0] = 0;
    let max = (1..16).rev().find(|&l| count[l] > 0).unwrap_or(0);
    let mut left: i32 = 1;
    for &c in &count[1..] {
        left = left * 2 - c as i32;
        if left < 0 {
            return Err(InflateError::Corrupt("over-subscribed Huffman code"));
        }
    }
    if left > 0 {
        let allowed = match alphabet {
            Alphabet::CodeLen => false,
            Alphabet::LitLen => max == 1,
            Alphabet::Dist => max <= 1,
        };
        if !allowed {
            return Err(InflateError::Corrupt("incomplete Huffman code"));
        }
    }
    table.clear();
    table.resize(1 << primary, entry(KIND_INVALID, 1, 0, 0));
    let mut next = [0u32; 16];
    let mut code = 0u32;
    for len in 1..16 {
        code = (code + count[len - 1] as u32) << 1;
        next[len] = code;
    }
    // Subtables: one per primary prefix of the codes longer than `primary`, sized by the longest.
    // Fixed-size scratch on the stack: this runs once per block.
    let mut sub_bits = [0u8; 1 << LITLEN_BITS];
    let mut codes = [(0u32, 0u32, 0usize); 288]; // (reversed code, len, symbol)
    let mut n_codes = 0;
    for (sym, &len) in lengths.iter().enumerate().take(288) {
        let len = len as u32;
        if len == 0 {
            continue;
        }
        let c = next[len as usize];
        next[len as usize] += 1;
        let rev = c.reverse_bits() >> (32 - len);
        if len > primary {
            let prefix = (rev & ((1 << primary) - 1)) as usize;
            sub_bits[prefix] = sub_bits[prefix].max((len - primary) as u8);
        }
        codes[n_codes] = (rev, len, sym);
        n_codes += 1;
    }
    let mut sub_start = [0u32; 1 << LITLEN_BITS];
    if max as u32 > primary {
        for prefix in 0..1usize << primary {
            let bits = sub_bits[prefix];
            if bits > 0 {
                let start = table.len() as u32;
                sub_start[prefix] = start;
                table.resize(table.len() + (1 << bits), entry(KIND_INVALID, primary + bits as u32, 0, 0));
                table[prefix] = entry(KIND_SUBTABLE, primary, bits as u32, start);
            }
        }
    }
    for &(rev, len, sym) in &codes[..n_codes] {
        let e = symbol_entry(alphabet, sym, len)?;
        if len <= primary {
            let mut i = rev as usize;
            while i < 1 << primary {
                table[i] = e;
                i += 1 << len;
            }
        } else {
            let prefix = (rev & ((1 << primary) - 1)) as usize;
            let bits = sub_bits[prefix] as u32;
            let start = sub_start[prefix] as usize;
            let mut i = (rev >> primary) as usize;
            while i < 1 << bits {
                table[start + i] = e;
                i += 1 << (len - primary);
            }
        }
    }
    Ok(())
}

fn symbol_entry(alphabet: Alphabet, sym: usize, len: u32) -> Result<u32> {
    Ok(match alphabet {
        Alphabet::CodeLen => entry(KIND_LITERAL, len, 0, sym as u32),
        Alphabet::LitLen => match sym {
            0..=255 => entry(KIND_LITERAL, len, 0, sym as u32),
            256 => entry(KIND_END, len, 0, 0),
            257..=285 => entry(KIND_LENGTH, len, LENGTH_EXTRA[sym - 257] as u32, LENGTH_BASE[sym - 257] as u32),
            _ => entry(KIND_INVALID, len, 0, 0),
        },
        Alphabet::Dist => match sym {
            0..=29 => entry(KIND_DISTANCE, len, DIST_EXTRA[sym] as u32, DIST_BASE[sym] as u32),
            _ => entry(KIND_INVALID, len, 0, 0),
        },
    })
}

/// What a block header said.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum BlockKind {
    Stored(u16),
    Huffman,
}

/// A deflate decoder over a [`Source`]: bit reader, current tables, and where it is.
pub(crate) struct Inflater<'a, S: Source + ?Sized> {
    src: &'a S,
    /// Compressed bytes `[buf_start, buf_start + filled)` of `src`.
    buf: Vec<u8>,
    filled: usize,
    /// Next byte of `buf` to load into the bit buffer.
    pos: usize,
    buf_start: u64,
    /// The offset where the source's readable bytes end.
    end: u64,
    bitbuf: u64,
    /// Valid bits in `bitbuf` (bits above may hold the next bytes, or zeros).
    bitcount: u32,
    /// Zero bytes fed past `end`.
    overrun: u32,
    io_error: Option<io::ErrorKind>,
    litlen: Vec<u32>,
    dist: Vec<u32>,
    codelen: Vec<u32>,
    fixed: Option<(Vec<u32>, Vec<u32>)>,
    /// The header just read said this is the last block.
    pub last: bool,
}

impl<'a, S: Source + ?Sized> Inflater<'a, S> {
    /// A decoder reading `src` up to `end`, starting at bit `bit` (counted from the source's start).
    pub fn new(src: &'a S, end: u64, bit: u64) -> Self {
        let mut me = Inflater {
            src,
            buf: vec![0u8; INPUT_BUFFER],
            filled: 0,
            pos: 0,
            buf_start: 0,
            end: end.min(src.size()),
            bitbuf: 0,
            bitcount: 0,
            overrun: 0,
            io_error: None,
            litlen: Vec::new(),
            dist: Vec::new(),
            codelen: Vec::new(),
            fixed: None,
            last: false,
        };
        me.seek(bit);
        me
    }

    /// The bit offset of the next unread bit (zero bytes fed past the end count as input).
    #[inline]
    pub fn bit_position(&self) -> u64 {
        (self.buf_start + self.pos as u64 + self.overrun as u64) * 8 - self.bitcount as u64
    }

    /// Bits consumed past the end of the readable data (then the data was truncated).
    fn past_end(&self) -> bool {
        self.bit_position() > self.end * 8
    }

    /// Moves to bit `bit`, reusing the buffered bytes when they cover it.
    pub fn seek(&mut self, bit: u64) {
        let byte = bit / 8;
        if byte >= self.buf_start && byte <= self.buf_start + self.filled as u64 && self.filled > 0 {
            self.pos = (byte - self.buf_start) as usize;
        } else {
            self.buf_start = byte;
            self.pos = 0;
            self.filled = 0;
        }
        self.bitbuf = 0;
        self.bitcount = 0;
        self.overrun = 0;
        self.refill();
        let skip = (bit % 8) as u32;
        self.bitbuf >>= skip;
        self.bitcount -= skip;
    }

    /// Loads more of the source into the buffer, keeping the few bytes behind `pos`.
    fn load(&mut self) -> bool {
        let keep_from = self.pos.saturating_sub(KEEP_BEHIND);
        self.buf.copy_within(keep_from..self.filled, 0);
        self.filled -= keep_from;
        self.pos -= keep_from;
        self.buf_start += keep_from as u64;
        let at = self.buf_start + self.filled as u64;
        if at >= self.end {
            return false;
        }
        let room = ((self.end - at).min((self.buf.len() - self.filled) as u64)) as usize;
        match self.src.read_at(at, &mut self.buf[self.filled..self.filled + room]) {
            Ok(0) => false,
            Ok(n) => {
                self.filled += n;
                true
            }
            Err(e) => {
                self.io_error = Some(e.kind());
                false
            }
        }
    }

    /// Tops the bit buffer up to at least 56 valid bits (zeros past the end of the data).
    #[inline(always)]
    fn refill(&mut self) {
        if self.pos + 8 <= self.filled {
            let mut w = [0u8; 8];
            w.copy_from_slice(&self.buf[self.pos..self.pos + 8]);
            self.bitbuf |= u64::from_le_bytes(w) << self.bitcount;
            self.pos += ((63 - self.bitcount) / 8) as usize;
            self.bitcount |= 56;
        } else {
            self.refill_slow();
        }
    }

    #[cold]
    fn refill_slow(&mut self) {
        if self.filled - self.pos < 8 && self.buf_start + (self.filled as u64) < self.end {
            self.load();
            if self.pos + 8 <= self.filled {
                return self.refill();
            }
        }
        while self.bitcount <= 56 {
            if self.pos < self.filled {
                self.bitbuf |= (self.buf[self.pos] as u64) << self.bitcount;
                self.pos += 1;
            } else {
                self.overrun += 1;
            }
            self.bitcount += 8;
        }
    }

    #[inline(always)]
    fn consume(&mut self, n: u32) {
        self.bitbuf >>= n;
        self.bitcount -= n;
    }

    /// The next `n` (≤ 32) bits.
    fn bits(&mut self, n: u32) -> u32 {
        if self.bitcount < n {
            self.refill();
        }
        let v = (self.bitbuf & ((1u64 << n) - 1)) as u32;
        self.consume(n);
        v
    }

    fn check_input(&self) -> Result<()> {
        if let Some(kind) = self.io_error {
            return Err(InflateError::Io(kind));
        }
        if self.overrun > 0 && self.past_end() {
            return Err(InflateError::Truncated);
        }
        Ok(())
    }

    /// Reads a block header and builds its tables. For a stored block, the decoder is left at its
    /// first byte.
    pub fn header(&mut self) -> Result<BlockKind> {
        self.refill();
        self.last = self.bits(1) == 1;
        let kind = match self.bits(2) {
            0 => {
                let align = self.bitcount & 7;
                self.consume(align);
                let len = self.bits(16);
                let nlen = self.bits(16);
                if len != !nlen & 0xffff {
                    return Err(InflateError::Corrupt("stored block length check failed"));
                }
                BlockKind::Stored(len as u16)
            }
            1 => {
                if self.fixed.is_none() {
                    let mut l = [0u8; 288];
                    l[..144].fill(8);
                    l[144..256].fill(9);
                    l[256..280].fill(7);
                    l[280..].fill(8);
                    let (mut lt, mut dt) = (Vec::new(), Vec::new());
                    build_table(&l, Alphabet::LitLen, &mut lt)?;
                    build_table(&[5u8; 32], Alphabet::Dist, &mut dt)?;
                    self.fixed = Some((lt, dt));
                }
                if let Some((lt, dt)) = &self.fixed {
                    self.litlen.clone_from(lt);
                    self.dist.clone_from(dt);
                }
                BlockKind::Huffman
            }
            2 => {
                self.dynamic_header()?;
                BlockKind::Huffman
            }
            _ => return Err(InflateError::Corrupt("invalid block type")),
        };
        self.check_input()?;
        Ok(kind)
    }

    fn dynamic_header(&mut self) -> Result<()> {
        self.refill();
        let hlit = self.bits(5) as usize + 257;
        let hdist = self.bits(5) as usize + 1;
        let hclen = self.bits(4) as usize + 4;
        if hlit > 286 || hdist > 30 {
            return Err(InflateError::Corrupt("too many length or distance symbols"));
        }
        let mut cl = [0u8; 19];
        for &i in &CODELEN_ORDER[..hclen] {
            if self.bitcount < 3 {
                self.refill();
            }
            cl[i] = self.bits(3) as u8;
        }
        let mut table = std::mem::take(&mut self.codelen);
        let built = build_table(&cl, Alphabet::CodeLen, &mut table);
        self.codelen = table;
        built?;
        let mut lengths = [0u8; 286 + 30];
        let total = hlit + hdist;
        let mut n = 0;
        while n < total {
            self.refill();
            let e = self.codelen[(self.bitbuf & ((1 << CODELEN_BITS) - 1)) as usize];
            if e_kind(e) != KIND_LITERAL {
                return Err(InflateError::Corrupt("invalid code length code"));
            }
            self.consume(e_len(e));
            let sym = e_value(e);
            let (value, repeat) = match sym {
                0..=15 => (sym as u8, 1),
                16 => {
                    if n == 0 {
                        return Err(InflateError::Corrupt("repeat with no previous length"));
                    }
                    (lengths[n - 1], 3 + self.bits(2) as usize)
                }
                17 => (0, 3 + self.bits(3) as usize),
                _ => (0, 11 + self.bits(7) as usize),
            };
            if n + repeat > total {
                return Err(InflateError::Corrupt("code lengths overflow the alphabet"));
            }
            lengths[n..n + repeat].fill(value);
            n += repeat;
        }
        if lengths[256] == 0 {
            return Err(InflateError::Corrupt("no end-of-block code"));
        }
        let mut lt = std::mem::take(&mut self.litlen);
        let r = build_table(&lengths[..hlit], Alphabet::LitLen, &mut lt);
        self.litlen = lt;
        r?;
        let mut dt = std::mem::take(&mut self.dist);
        let r = build_table(&lengths[hlit..total], Alphabet::Dist, &mut dt);
        self.dist = dt;
        r
    }

    /// Copies a stored block's `len` bytes to `out[op..]`; returns the new output position.
    pub fn stored(&mut self, len: u16, out: &mut [u8], op: usize) -> Result<usize> {
        let len = len as usize;
        let end = op.checked_add(len).filter(|&e| e <= out.len()).ok_or(InflateError::OutputFull)?;
        // Give back the whole bytes in the bit buffer (the block starts byte-aligned).
        if self.overrun > 0 {
            return Err(InflateError::Truncated);
        }
        self.pos -= (self.bitcount / 8) as usize;
        self.bitbuf = 0;
        self.bitcount = 0;
        let mut o = op;
        while o < end {
            if self.pos >= self.filled && !self.load() {
                self.check_input()?;
                return Err(InflateError::Truncated);
            }
            let n = (end - o).min(self.filled - self.pos);
            out[o..o + n].copy_from_slice(&self.buf[self.pos..self.pos + n]);
            self.pos += n;
            o += n;
        }
        Ok(end)
    }

    /// Decodes the symbols of a Huffman block into `out[op..]`, every back-reference landing at or
    /// after `out[0]`; returns the output position after the end-of-block code.
    pub fn block(&mut self, out: &mut [u8], op: usize) -> Result<usize> {
        let mut op = op;
        self.block_with::<false>(out, &mut op, &mut Unknowns::default())?;
        Ok(op)
    }

    /// As [`Self::block`], for a decoder whose output `out[..]` follows an unknown 32 KiB window:
    /// bytes that equal a window byte are marked in `unknown` (their placeholder in `out` is 0 until
    /// [`Unknowns::resolve`]). `op` is advanced even on failure, so that the caller can undo a failed
    /// attempt.
    pub fn block_marked(&mut self, out: &mut [u8], op: &mut usize, unknown: &mut Unknowns) -> Result<()> {
        self.block_with::<true>(out, op, unknown)
    }

    fn block_with<const MARKED: bool>(&mut self, out: &mut [u8], op: &mut usize, unknown: &mut Unknowns) -> Result<()> {
        let litlen = std::mem::take(&mut self.litlen);
        let dist = std::mem::take(&mut self.dist);
        let r = self.block_loop::<MARKED>(&litlen, &dist, out, op, unknown);
        self.litlen = litlen;
        self.dist = dist;
        r?;
        self.check_input()
    }

    #[inline(always)]
    fn block_loop<const MARKED: bool>(
        &mut self,
        litlen: &[u32],
        dist: &[u32],
        out: &mut [u8],
        op: &mut usize,
        unknown: &mut Unknowns,
    ) -> Result<()> {
        const LMASK: u64 = (1 << LITLEN_BITS) - 1;
        const DMASK: u64 = (1 << DIST_BITS) - 1;
        // Fixed-size views of the primary tables, so that masked lookups need no bounds checks.
        let (Some(lprimary), Some(dprimary)) =
            (litlen.first_chunk::<{ 1 << LITLEN_BITS }>(), dist.first_chunk::<{ 1 << DIST_BITS }>())
        else {
            return Err(InflateError::Corrupt("Huffman block without tables"));
        };
        let mut o = *op;
        let result = loop {
            // Far from both buffers' ends, the fast loop decodes without their checks; it hands back
            // (at a symbol boundary) near an end or at anything unusual, which this loop then decodes
            // with every check, one symbol at a time.
            if !MARKED {
                if let Some(r) = self.fast_loop(lprimary, litlen, dprimary, dist, out, &mut o) {
                    break r;
                }
            }
            self.refill();
            let mut e = lprimary[(self.bitbuf & LMASK) as usize];
            if e_kind(e) == KIND_SUBTABLE {
                let i = e_value(e) as usize + ((self.bitbuf >> LITLEN_BITS) & ((1 << e_extra(e)) - 1)) as usize;
                e = litlen.get(i).copied().unwrap_or(entry(KIND_INVALID, 1, 0, 0));
            }
            match e_kind(e) {
                KIND_LITERAL => {
                    self.consume(e_len(e));
                    let Some(slot) = out.get_mut(o) else { break Err(InflateError::OutputFull) };
                    *slot = e_value(e) as u8;
                    o += 1;
                    // A second literal without refilling: 56 - 15 bits are still there.
                    let e2 = lprimary[(self.bitbuf & LMASK) as usize];
                    if e_kind(e2) == KIND_LITERAL {
                        self.consume(e_len(e2));
                        let Some(slot) = out.get_mut(o) else { break Err(InflateError::OutputFull) };
                        *slot = e_value(e2) as u8;
                        o += 1;
                    }
                }
                KIND_LENGTH => {
                    self.consume(e_len(e));
                    let extra = e_extra(e);
                    let len = e_value(e) as usize + (self.bitbuf & ((1 << extra) - 1)) as usize;
                    self.consume(extra);
                    let mut d = dprimary[(self.bitbuf & DMASK) as usize];
                    if e_kind(d) == KIND_SUBTABLE {
                        let i = e_value(d) as usize + ((self.bitbuf >> DIST_BITS) & ((1 << e_extra(d)) - 1)) as usize;
                        d = dist.get(i).copied().unwrap_or(entry(KIND_INVALID, 1, 0, 0));
                    }
                    if e_kind(d) != KIND_DISTANCE {
                        break Err(InflateError::Corrupt("invalid distance code"));
                    }
                    self.consume(e_len(d));
                    let dextra = e_extra(d);
                    let distance = e_value(d) as usize + (self.bitbuf & ((1 << dextra) - 1)) as usize;
                    self.consume(dextra);
                    if MARKED && (distance > o || unknown.any(o - distance, (o - distance + len).min(o))) {
                        if o + len > out.len() {
                            break Err(InflateError::OutputFull);
                        }
                        if let Err(e) = unknown.copy(out, o, distance, len) {
                            break Err(e);
                        }
                        o += len;
                        continue;
                    }
                    if distance > o {
                        break Err(InflateError::Corrupt("distance too far back"));
                    }
                    if let Err(e) = copy_match(out, o, distance, len) {
                        break Err(e);
                    }
                    o += len;
                }
                KIND_END => {
                    self.consume(e_len(e));
                    break Ok(());
                }
                _ => break Err(InflateError::Corrupt("invalid literal/length code")),
            }
            if self.overrun > 4 && self.past_end() {
                break Err(InflateError::Truncated);
            }
        };
        *op = o;
        result
    }

    /// The symbols of a Huffman block while at least [`FAST_INPUT_MARGIN`] input bytes are buffered
    /// ahead and [`FAST_OUTPUT_MARGIN`] bytes of `out` are left: the bit buffer in registers, refilled
    /// once per symbol (56 bits cover a length, its distance and their extra bits, or three literals),
    /// without the end-of-input and end-of-output checks, since neither end can be reached.
    /// `Some` at the end-of-block code; `None`, with the decoder at the symbol it stopped before, near
    /// either end or at a symbol the checked loop must decode (a long code's subtable entry that is
    /// invalid, an invalid code or distance): that loop then names the error.
    #[inline(always)]
    fn fast_loop(
        &mut self,
        lprimary: &[u32; 1 << LITLEN_BITS],
        litlen: &[u32],
        dprimary: &[u32; 1 << DIST_BITS],
        dist: &[u32],
        out: &mut [u8],
        op: &mut usize,
    ) -> Option<Result<()>> {
        const LMASK: u64 = (1 << LITLEN_BITS) - 1;
        const DMASK: u64 = (1 << DIST_BITS) - 1;
        let buf = &self.buf[..self.filled];
        let in_limit = buf.len().checked_sub(FAST_INPUT_MARGIN)?;
        let out_limit = out.len().checked_sub(FAST_OUTPUT_MARGIN)?;
        let (mut pos, mut bitbuf, mut bitcount, mut o) = (self.pos, self.bitbuf, self.bitcount, *op);
        let result = loop {
            if pos > in_limit || o > out_limit {
                break None;
            }
            let mut w = [0u8; 8];
            w.copy_from_slice(&buf[pos..pos + 8]);
            bitbuf |= u64::from_le_bytes(w) << bitcount;
            pos += ((63 - bitcount) / 8) as usize;
            bitcount |= 56;
            // Where this symbol starts: handed back if the checked loop must decode it.
            let at = (pos, bitbuf, bitcount);
            let mut e = lprimary[(bitbuf & LMASK) as usize];
            if e_kind(e) == KIND_SUBTABLE {
                let i = e_value(e) as usize + ((bitbuf >> LITLEN_BITS) & ((1 << e_extra(e)) - 1)) as usize;
                e = litlen.get(i).copied().unwrap_or(entry(KIND_INVALID, 1, 0, 0));
            }
            match e_kind(e) {
                KIND_LITERAL => {
                    bitbuf >>= e_len(e);
                    bitcount -= e_len(e);
                    out[o] = e_value(e) as u8;
                    o += 1;
                    // Two more literals from the same refill (≥ 56 - 15 bits left, 15 per code).
                    let e2 = lprimary[(bitbuf & LMASK) as usize];
                    if e_kind(e2) == KIND_LITERAL {
                        bitbuf >>= e_len(e2);
                        bitcount -= e_len(e2);
                        out[o] = e_value(e2) as u8;
                        o += 1;
                        let e3 = lprimary[(bitbuf & LMASK) as usize];
                        if e_kind(e3) == KIND_LITERAL {
                            bitbuf >>= e_len(e3);
                            bitcount -= e_len(e3);
                            out[o] = e_value(e3) as u8;
                            o += 1;
                        }
                    }
                }
                KIND_LENGTH => {
                    bitbuf >>= e_len(e);
                    bitcount -= e_len(e);
                    let extra = e_extra(e);
                    let len = e_value(e) as usize + (bitbuf & ((1 << extra) - 1)) as usize;
                    bitbuf >>= extra;
                    bitcount -= extra;
                    let mut d = dprimary[(bitbuf & DMASK) as usize];
                    if e_kind(d) == KIND_SUBTABLE {
                        let i = e_value(d) as usize + ((bitbuf >> DIST_BITS) & ((1 << e_extra(d)) - 1)) as usize;
                        d = dist.get(i).copied().unwrap_or(entry(KIND_INVALID, 1, 0, 0));
                    }
                    let dextra = e_extra(d);
                    let distance = e_value(d) as usize + ((bitbuf >> e_len(d)) & ((1 << dextra) - 1)) as usize;
                    if e_kind(d) != KIND_DISTANCE || distance > o {
                        (pos, bitbuf, bitcount) = at;
                        break None;
                    }
                    bitbuf >>= e_len(d) + dextra;
                    bitcount -= e_len(d) + dextra;
                    copy_match_unchecked_end(out, o, distance, len);
                    o += len;
                }
                KIND_END => {
                    bitbuf >>= e_len(e);
                    bitcount -= e_len(e);
                    break Some(Ok(()));
                }
                _ => {
                    (pos, bitbuf, bitcount) = at;
                    break None;
                }
            }
        };
        (self.pos, self.bitbuf, self.bitcount, *op) = (pos, bitbuf, bitcount, o);
        result
    }

    /// Decodes one whole block (header included) into `out[op..]`.
    pub fn next_block(&mut self, out: &mut [u8], op: usize) -> Result<usize> {
        match self.header()? {
            BlockKind::Stored(len) => self.stored(len, out, op),
            BlockKind::Huffman => self.block(out, op),
        }
    }

    /// As [`Self::next_block`], recording copies of unknown bytes (see [`Self::block_marked`]).
    pub fn next_block_marked(&mut self, out: &mut [u8], op: &mut usize, unknown: &mut Unknowns) -> Result<()> {
        match self.header()? {
            BlockKind::Stored(len) => {
                *op = self.stored(len, out, *op)?;
                Ok(())
            }
            BlockKind::Huffman => self.block_marked(out, op, unknown),
        }
    }

    /// The size of the source.
    pub fn source_size(&self) -> u64 {
        self.src.size()
    }

    /// The byte offset just after the stream's last bit (the gzip trailer starts there).
    pub fn byte_end(&self) -> u64 {
        self.bit_position().div_ceil(8)
    }
}

/// The output bytes of a decoder started mid-stream that equal bytes of the unknown window before it:
/// a bit per output byte (zero-initialised, so untouched pages cost nothing), the window index of each
/// marked byte in output order, and the marks of the last 32 KiB by position, which is all a copy can
/// read.
#[derive(Default)]
pub(crate) struct Unknowns {
    bits: Vec<u64>,
    /// Window index + 1 of each marked byte, in output order.
    marks: Vec<u16>,
    /// `recent[p % WINDOW]`: the mark of output byte `p`, valid while `p` is marked and in the window.
    recent: Vec<u16>,
    max_marks: usize,
    /// One past the last marked byte.
    pub end: usize,
}

impl Unknowns {
    /// Room for `len` output bytes and at most `max_marks` marked ones.
    pub fn new(len: usize, max_marks: usize) -> Self {
        Unknowns { bits: vec![0; len.div_ceil(64)], marks: Vec::new(), recent: vec![0; WINDOW], max_marks, end: 0 }
    }

    /// Whether any byte in `start..end` is marked.
    #[inline]
    fn any(&self, start: usize, end: usize) -> bool {
        if start >= end || start >= self.end {
            return false;
        }
        let (first, last) = (start / 64, (end - 1) / 64);
        let lo = !0u64 << (start % 64);
        let hi = !0u64 >> (63 - (end - 1) % 64);
        let Some(words) = self.bits.get(first..=last) else { return true };
        match words {
            [w] => w & lo & hi != 0,
            [a, mid @ .., b] => a & lo != 0 || b & hi != 0 || mid.iter().any(|&w| w != 0),
            [] => false,
        }
    }

    #[inline]
    fn is_marked(&self, p: usize) -> bool {
        self.bits.get(p / 64).is_some_and(|w| w >> (p % 64) & 1 != 0)
    }

    /// A copy that reads the window or marked bytes, byte by byte (`o + len <= out.len()`).
    fn copy(&mut self, out: &mut [u8], o: usize, distance: usize, len: usize) -> Result<()> {
        if o + len > self.bits.len() * 64 {
            return Err(InflateError::OutputFull);
        }
        if distance <= o && distance >= len {
            // Source and destination apart and inside our output: copy the bytes (placeholders too),
            // then mark the destination of each marked source byte, in order.
            copy_match(out, o, distance, len)?;
            let src = o - distance;
            for k in src / 64..=(src + len - 1) / 64 {
                let mut w = self.bits[k];
                while w != 0 {
                    let q = k * 64 + w.trailing_zeros() as usize;
                    w &= w - 1;
                    if q < src || q >= src + len {
                        continue;
                    }
                    if self.marks.len() >= self.max_marks {
                        return Err(InflateError::Fallback("the unknown window's bytes propagate too far"));
                    }
                    let p = q + distance;
                    let mark = self.recent[q % WINDOW];
                    self.bits[p / 64] |= 1 << (p % 64);
                    self.recent[p % WINDOW] = mark;
                    self.marks.push(mark);
                    self.end = p + 1;
                }
            }
            return Ok(());
        }
        for p in o..o + len {
            let mark = if distance > p {
                // The window's byte WINDOW - (distance - p); distance ≤ 32768, so no underflow.
                (WINDOW + p - distance) as u16 + 1
            } else if self.is_marked(p - distance) {
                self.recent[(p - distance) % WINDOW]
            } else {
                0
            };
            if mark == 0 {
                out[p] = out[p - distance];
                continue;
            }
            if self.marks.len() >= self.max_marks {
                return Err(InflateError::Fallback("the unknown window's bytes propagate too far"));
            }
            out[p] = 0;
            self.bits[p / 64] |= 1 << (p % 64);
            self.recent[p % WINDOW] = mark;
            self.marks.push(mark);
            self.end = p + 1;
        }
        Ok(())
    }

    /// Forgets everything (a failed start): clears the bits that were set.
    pub fn clear(&mut self) {
        let words = self.end.div_ceil(64).min(self.bits.len());
        self.bits[..words].fill(0);
        self.marks.clear();
        self.end = 0;
    }

    /// Fills the marked bytes of `out` (the output, starting at its first byte) from `window`, the 32 KiB
    /// that precede it.
    pub fn resolve(&self, out: &mut [u8], window: &[u8]) {
        let mut marks = self.marks.iter();
        for (k, &word) in self.bits[..self.end.div_ceil(64).min(self.bits.len())].iter().enumerate() {
            let mut w = word;
            while w != 0 {
                let p = k * 64 + w.trailing_zeros() as usize;
                w &= w - 1;
                if let (Some(&m), Some(byte)) = (marks.next(), out.get_mut(p)) {
                    *byte = window[(m as usize - 1) % window.len().max(1)];
                }
            }
        }
    }
}

/// [`copy_match`] where `o + len + 8 ≤ out.len()` is known: each step may write up to 7 bytes past
/// `o + len`, which later output overwrites.
#[inline(always)]
fn copy_match_unchecked_end(out: &mut [u8], o: usize, distance: usize, len: usize) {
    let end = o + len;
    if distance >= 8 {
        // Word steps.
        let mut i = o;
        while i < end {
            let mut w = [0u8; 8];
            w.copy_from_slice(&out[i - distance..i - distance + 8]);
            out[i..i + 8].copy_from_slice(&w);
            i += 8;
        }
    } else if distance == 1 {
        let b = out[o - 1];
        out[o..end].fill(b);
    } else {
        // A period under 8: write the first whole periods byte by byte, then words from a distance that
        // is a multiple of the period and at least 8.
        let step = distance * 8usize.div_ceil(distance);
        let head = step.min(len);
        for i in o..o + head {
            out[i] = out[i - distance];
        }
        let mut i = o + head;
        while i < end {
            let mut w = [0u8; 8];
            w.copy_from_slice(&out[i - step..i - step + 8]);
            out[i..i + 8].copy_from_slice(&w);
            i += 8;
        }
    }
}

/// Copies `len` bytes from `distance` back to `out[o..]` (`1 ≤ distance ≤ o`), overlapping allowed.
#[inline(always)]
fn copy_match(out: &mut [u8], o: usize, distance: usize, len: usize) -> Result<()> {
    let end = o + len;
    if end + 8 > out.len() {
        if end > out.len() {
            return Err(InflateError::OutputFull);
        }
        for i in o..end {
            out[i] = out[i - distance];
        }
        return Ok(());
    }
    copy_match_unchecked_end(out, o, distance, len);
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests_support {
    /// The length symbol (0-based, from 257), extra-bit value and count for a match length.
    pub fn length_symbol(len: usize) -> (u32, u32, u32) {
        let i = super::LENGTH_BASE.iter().rposition(|&b| b as usize <= len).unwrap_or(0);
        let i = if len == 258 { 28 } else { i.min(27) };
        (i as u32, (len - super::LENGTH_BASE[i] as usize) as u32, super::LENGTH_EXTRA[i] as u32)
    }
}
