//! Two-thread inflate of one gzip member (the rapidgzip / pugz approach), straight into the caller's
//! buffer.
//!
//! Thread A decodes from the start. Thread B starts near the middle of the compressed stream, tries bit
//! offsets one by one until a block header parses into valid, complete Huffman codes and 64 KiB of
//! output decode from it without error, publishes that offset, and decodes on with an unknown 32 KiB
//! window: bytes copied from that window (directly or through such bytes) are marked with the window
//! index they stand for ([`super::inflate::Unknowns`]), until 32 KiB of output pass without a mark,
//! after which it decodes at full speed. A stops when it reaches B's offset exactly at a block
//! boundary; then B's output is moved to follow A's, the marked bytes are filled from A's last 32 KiB,
//! and the CRC32 and ISIZE of the gzip trailer are checked over the whole output. A false start (A
//! passes B's offset between blocks), a guess of B's output position that does not fit, marks that
//! propagate too far, more than one member, or anything else unexpected returns
//! [`InflateError::Fallback`]: the caller then decodes sequentially (`source`'s flate2 path). A wrong
//! guess can cost time, never correctness: the trailer's CRC is always checked over the whole output.
//!
//! Memory: B's output is written where it is expected to land (from the compressed offset, plus a
//! margin), so the caller's buffer needs only a few percent of slack beyond the output, and the
//! compressed input is read in 1 MiB pieces per thread ([`Source`]), never whole.

pub use super::inflate::InflateError;
use super::inflate::{Inflater, Source, Unknowns, WINDOW};
use flate2::Crc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// How to split the work.
#[derive(Debug, Clone)]
pub struct Options {
    /// 2: two threads when the stream is long enough; 1: one thread (own decoder, for tests and as a
    /// baseline).
    pub threads: usize,
    /// Where B starts searching, as a fraction of the deflate stream.
    pub split: f64,
    /// Deflate streams shorter than this (bytes) are decoded on one thread.
    pub min_parallel: u64,
    /// Bytes of compressed data B searches for a block boundary before giving up.
    pub search_span: u64,
}

impl Default for Options {
    fn default() -> Self {
        // B also searches for its start and marks window copies: it gets a little less than half.
        Options { threads: 2, split: 0.53, min_parallel: 2 << 20, search_span: 4 << 20 }
    }
}

/// Output B must decode from a candidate offset, without error, before it counts as a block boundary.
const VERIFY_BYTES: usize = 64 * 1024;
/// Output bytes A decodes into a scratch buffer before writing into the caller's (holds the dropped
/// `skip` bytes and the first window).
const SCRATCH_MAX: usize = 4 << 20;
/// Bytes B may mark as copies of the unknown window (2 bytes each) before giving up: at most an
/// eighth of the output's size in memory. The bitmap of marked bytes adds at most a 16th of B's part,
/// and only as far as marked bytes reach.
fn max_unknown_copies(data_len: usize) -> usize {
    (data_len / 16).max(1 << 20)
}

const OTHER_FAILED: &str = "the other half failed";
const PENDING: u64 = u64::MAX;
const NOT_FOUND: u64 = u64::MAX - 1;

/// A gzip member's framing: where its deflate data starts, and its trailer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Member {
    /// Byte offset of the deflate stream.
    pub deflate_start: u64,
    /// CRC32 of the output, from the trailer (the file's last 8 bytes).
    pub crc: u32,
    /// Output length mod 2³², from the trailer.
    pub isize: u32,
}

/// Parses the gzip header at the start of `src` and reads the trailer from its last 8 bytes (which
/// belong to this member only if it is the only one; the decoder checks that).
pub(crate) fn gzip_member<S: Source + ?Sized>(src: &S) -> Result<Member, InflateError> {
    let size = src.size();
    let mut head = vec![0u8; 64 * 1024];
    let n = src.read_at(0, &mut head).map_err(|e| InflateError::Io(e.kind()))?;
    head.truncate(n);
    let bad = InflateError::Corrupt;
    if size < 18 || head.len() < 10 {
        return Err(InflateError::Truncated);
    }
    if head[..3] != [0x1f, 0x8b, 8] {
        return Err(bad("not a gzip deflate member"));
    }
    let flags = head[3];
    if flags & 0xe0 != 0 {
        return Err(bad("reserved gzip flags set"));
    }
    let mut at = 10usize;
    let cut = InflateError::Fallback("gzip header longer than 64 KiB");
    if flags & 4 != 0 {
        let xlen = head.get(at..at + 2).ok_or(cut.clone())?;
        at += 2 + u16::from_le_bytes([xlen[0], xlen[1]]) as usize;
    }
    for flag in [8u8, 16] {
        if flags & flag != 0 {
            let zero = head.get(at..).and_then(|r| r.iter().position(|&b| b == 0)).ok_or(cut.clone())?;
            at += zero + 1;
        }
    }
    if flags & 2 != 0 {
        at += 2;
    }
    if at as u64 + 8 > size || at > head.len() {
        return Err(InflateError::Truncated);
    }
    let mut trailer = [0u8; 8];
    let got = src.read_at(size - 8, &mut trailer).map_err(|e| InflateError::Io(e.kind()))?;
    if got != 8 {
        return Err(InflateError::Truncated);
    }
    Ok(Member {
        deflate_start: at as u64,
        crc: u32::from_le_bytes([trailer[0], trailer[1], trailer[2], trailer[3]]),
        isize: u32::from_le_bytes([trailer[4], trailer[5], trailer[6], trailer[7]]),
    })
}

/// Which path produced the output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Path {
    OneThread,
    TwoThreads,
}

/// Inflates the single-member gzip `src` into `out`, dropping its first `skip` output bytes: on
/// success `out[..n]` holds output bytes `skip..skip + n`, `n = ISIZE - skip`, and the CRC and ISIZE
/// of the trailer have been checked over all of it. `out` needs room for `n` bytes plus a few percent
/// (see [`slack_for`]) for the two-thread path. Bytes of `out` past `n` are left unspecified.
pub(crate) fn inflate_gzip<S: Source + ?Sized>(
    src: &S,
    skip: usize,
    out: &mut [u8],
    opts: &Options,
) -> Result<(usize, Path), InflateError> {
    let member = gzip_member(src)?;
    let total = member.isize as usize;
    let data_len = total.checked_sub(skip).ok_or(InflateError::Fallback("output shorter than the bytes to skip"))?;
    if out.len() < data_len {
        return Err(InflateError::Fallback("output buffer smaller than ISIZE"));
    }
    let size = src.size();
    let mut a = Inflater::new(src, size, member.deflate_start * 8);
    let mut crc = Crc::new();

    // Phase 1: past the dropped bytes and one window, in a scratch buffer.
    let mut scratch = vec![0u8; total.min(skip + WINDOW + SCRATCH_MAX)];
    let mut op = 0;
    while op < skip + WINDOW {
        op = a.next_block(&mut scratch, op).map_err(full_is_fallback)?;
        if a.last {
            break;
        }
    }
    crc.update(&scratch[..op]);
    if op < skip {
        return finish_check(&a, &member, &crc, size).and(Err(InflateError::Fallback("output shorter than skip")));
    }
    out.get_mut(..op - skip)
        .ok_or(InflateError::Corrupt("output longer than ISIZE"))?
        .copy_from_slice(&scratch[skip..op]);
    drop(scratch);
    let mut op = op - skip;

    let deflate_len = size.saturating_sub(member.deflate_start + 8);
    let split = member.deflate_start + (deflate_len as f64 * opts.split.clamp(0.05, 0.95)) as u64;
    let parallel = opts.threads >= 2 && !a.last && deflate_len >= opts.min_parallel && split * 8 > a.bit_position();
    if !parallel {
        while !a.last {
            let start = op;
            op = a.next_block(out, op).map_err(full_is_fallback)?;
            crc.update(&out[start..op]);
        }
        finish_check(&a, &member, &crc, size)?;
        if op != data_len {
            return Err(InflateError::Corrupt("output length differs from the gzip trailer's ISIZE"));
        }
        return Ok((op, Path::OneThread));
    }

    // Where B's output is expected to start in `out`: the same fraction of the output as of the
    // compressed stream, moved up by half the slack so that an error either way fits.
    let expected = (total as f64 * (split - member.deflate_start) as f64 / deflate_len.max(1) as f64) as usize;
    let margin = (out.len() - data_len) / 2;
    let b_at = (expected.saturating_sub(skip) + margin).max(op + WINDOW).min(out.len());
    let shared = Shared { found: AtomicU64::new(PENDING), abort: AtomicBool::new(false) };
    let (a_out, b_out) = out.split_at_mut(b_at);
    let (a_result, b_result) = std::thread::scope(|s| {
        let b = s.spawn(|| {
            let r = second_half(src, size, split, opts.search_span, max_unknown_copies(data_len), b_out, &shared);
            if r.is_err() {
                shared.abort.store(true, Ordering::SeqCst);
            }
            r
        });
        let a_result = first_half(&mut a, a_out, op, crc, split, &shared);
        if a_result.is_err() {
            shared.abort.store(true, Ordering::SeqCst);
        }
        let b_result = match b.join() {
            Ok(r) => r,
            Err(panic) => std::panic::resume_unwind(panic),
        };
        (a_result, b_result)
    });
    // The first failure is the one to report, not the other thread's OTHER_FAILED.
    let (a_len, mut crc, b) = match (a_result, b_result) {
        (Ok((a_len, crc)), Ok(b)) => (a_len, crc, b),
        (Err(InflateError::Fallback(OTHER_FAILED)), Err(e)) | (Err(e), _) | (_, Err(e)) => return Err(e),
    };
    if a_len < WINDOW || a_len + b.len != data_len {
        return Err(InflateError::Fallback("the two halves do not add up to the trailer's ISIZE"));
    }
    // B's output follows A's, and the copies B could not do are redone with the real window.
    move_down(out, b_at, a_len, b.len);
    let window = out[a_len - WINDOW..a_len].to_vec();
    b.unknown.resolve(&mut out[a_len..a_len + b.known_from], &window);
    drop(b.unknown);
    let mut head_crc = Crc::new();
    head_crc.update(&out[a_len..a_len + b.known_from]);
    crc.combine(&head_crc);
    crc.combine(&b.tail_crc);
    if crc.sum() != member.crc || crc.amount() != member.isize {
        return Err(InflateError::Corrupt("CRC32 or ISIZE differs from the gzip trailer"));
    }
    Ok((data_len, Path::TwoThreads))
}

/// Moves `buf[from..from + len]` down to `buf[to..]` (`to <= from`), on two threads when it is long:
/// the second half moves at the same time as the first, after saving the first half's last `from -
/// to` source bytes, which the second half's destination covers.
fn move_down(buf: &mut [u8], from: usize, to: usize, len: usize) {
    let shift = from - to;
    let half = len / 2;
    if shift == 0 {
        return;
    }
    if half <= shift || len < (4 << 20) {
        buf.copy_within(from..from + len, to);
        return;
    }
    let saved = buf[from + half - shift..from + half].to_vec();
    let (left, right) = buf.split_at_mut(from + half - shift);
    std::thread::scope(|s| {
        s.spawn(|| right.copy_within(shift..shift + (len - half), 0));
        left.copy_within(from..from + half - shift, to);
        left[to + half - shift..to + half].copy_from_slice(&saved);
    });
}

/// Slack to give [`inflate_gzip`]'s buffer beyond the output: room for B's guessed position to be off
/// by 0.8 % of the output either way.
pub(crate) fn slack_for(len: usize) -> usize {
    len / 64 + (1 << 20)
}

/// A full output buffer means a guess did not fit, not that the data is bad.
fn full_is_fallback(e: InflateError) -> InflateError {
    match e {
        InflateError::OutputFull => InflateError::Fallback("output does not fit the buffer"),
        e => e,
    }
}

/// After the last block: the trailer must be the file's last 8 bytes, and the CRC and length must match.
fn finish_check<S: Source + ?Sized>(
    a: &Inflater<'_, S>,
    member: &Member,
    crc: &Crc,
    size: u64,
) -> Result<(), InflateError> {
    if a.byte_end() + 8 != size {
        return Err(InflateError::Fallback("data after the first gzip member"));
    }
    if crc.sum() != member.crc || crc.amount() != member.isize {
        return Err(InflateError::Corrupt("CRC32 or ISIZE differs from the gzip trailer"));
    }
    Ok(())
}

struct Shared {
    /// B's confirmed start bit, or [`PENDING`] / [`NOT_FOUND`].
    found: AtomicU64,
    /// Either thread failed: the other stops at its next block.
    abort: AtomicBool,
}

/// A's half: decode blocks until a block boundary equals B's start bit; returns A's output length and
/// the CRC of everything up to there.
fn first_half<S: Source + ?Sized>(
    a: &mut Inflater<'_, S>,
    out: &mut [u8],
    mut op: usize,
    mut crc: Crc,
    split: u64,
    shared: &Shared,
) -> Result<(usize, Crc), InflateError> {
    // Block boundaries at or past `split` (bit, output position), and the CRC of the block after each.
    let mut boundaries: Vec<(u64, usize)> = Vec::new();
    let mut block_crcs: Vec<Crc> = Vec::new();
    loop {
        if shared.abort.load(Ordering::Relaxed) {
            return Err(InflateError::Fallback(OTHER_FAILED));
        }
        let bit = a.bit_position();
        let recording = bit >= split * 8;
        if recording {
            boundaries.push((bit, op));
        }
        let mut found = shared.found.load(Ordering::Acquire);
        // Past the split with B still searching: wait rather than run into B's part of the buffer.
        while recording && found == PENDING {
            if shared.abort.load(Ordering::Relaxed) {
                return Err(InflateError::Fallback(OTHER_FAILED));
            }
            std::thread::sleep(std::time::Duration::from_micros(20));
            found = shared.found.load(Ordering::Acquire);
        }
        match found {
            PENDING => {}
            NOT_FOUND => return Err(InflateError::Fallback("no block boundary found in the second half")),
            found => {
                if let Some(k) = boundaries.iter().position(|b| b.0 == found) {
                    for c in &block_crcs[..k] {
                        crc.combine(c);
                    }
                    return Ok((boundaries[k].1, crc));
                }
                if bit > found {
                    return Err(InflateError::Fallback("the second half started between blocks"));
                }
            }
        }
        if a.last {
            return Err(InflateError::Fallback("the stream ended before the second half's start"));
        }
        let start = op;
        op = a.next_block(out, op).map_err(full_is_fallback)?;
        if recording {
            let mut c = Crc::new();
            c.update(&out[start..op]);
            block_crcs.push(c);
        } else {
            crc.update(&out[start..op]);
        }
    }
}

/// B's output: its length, its bytes that are copies of the unknown window (all before `known_from`),
/// and the CRC of the bytes from `known_from` on.
struct SecondHalf {
    len: usize,
    unknown: Unknowns,
    known_from: usize,
    tail_crc: Crc,
}

fn second_half<S: Source + ?Sized>(
    src: &S,
    size: u64,
    split: u64,
    search_span: u64,
    max_copies: usize,
    out: &mut [u8],
    shared: &Shared,
) -> Result<SecondHalf, InflateError> {
    let mut b = Inflater::new(src, size, split * 8);
    let mut unknown = Unknowns::new(out.len(), max_copies);
    let mut op = 0;
    let mut start = None;
    // Candidates are screened on the raw bits first (cheap), and only plausible ones decoded.
    let stop = (split + search_span).min(size.saturating_sub(8));
    let mut chunk = vec![0u8; SEARCH_CHUNK + 16];
    let mut at = split;
    'search: while at < stop {
        if shared.abort.load(Ordering::Relaxed) {
            break;
        }
        let n = src.read_at(at, &mut chunk).map_err(|e| InflateError::Io(e.kind()))?;
        if n < 17 {
            break;
        }
        let usable = (n - 16).min(SEARCH_CHUNK).min((stop - at) as usize);
        for i in 0..usable {
            let mut w = [0u8; 16];
            w.copy_from_slice(&chunk[i..i + 16]);
            let w = u128::from_le_bytes(w);
            for bit in 0..8 {
                if !plausible_header(w >> bit, bit) {
                    continue;
                }
                let candidate = (at + i as u64) * 8 + bit as u64;
                b.seek(candidate);
                let mut end = 0;
                if verify(&mut b, out, &mut end, &mut unknown).is_ok() {
                    op = end;
                    start = Some(candidate);
                    break 'search;
                }
                unknown.clear();
            }
        }
        at += usable as u64;
    }
    let Some(start) = start else {
        shared.found.store(NOT_FOUND, Ordering::Release);
        return Err(InflateError::Fallback("no block boundary found in the second half"));
    };
    shared.found.store(start, Ordering::Release);
    // Marking copies of the window until a window's worth of output has none.
    while !b.last && (op < WINDOW || op - unknown.end <= WINDOW) {
        if shared.abort.load(Ordering::Relaxed) {
            return Err(InflateError::Fallback(OTHER_FAILED));
        }
        b.next_block_marked(out, &mut op, &mut unknown).map_err(full_is_fallback)?;
    }
    let known_from = op;
    let mut tail_crc = Crc::new();
    while !b.last {
        if shared.abort.load(Ordering::Relaxed) {
            return Err(InflateError::Fallback(OTHER_FAILED));
        }
        let block_start = op;
        op = b.next_block(out, op).map_err(full_is_fallback)?;
        tail_crc.update(&out[block_start..op]);
    }
    if b.byte_end() + 8 != size {
        return Err(InflateError::Fallback("data after the first gzip member"));
    }
    Ok(SecondHalf { len: op, unknown, known_from, tail_crc })
}

/// Compressed bytes screened per read while searching.
const SEARCH_CHUNK: usize = 256 * 1024;

/// Whether the bits `v` (at least 120, starting `bit` bits into a byte) could start a dynamic block
/// (symbol counts in range, a complete code-length code) or a stored one (LEN = !NLEN). Fixed-Huffman
/// blocks are not looked for: almost any bits decode as one for a while, and encoders write them
/// only for small blocks.
fn plausible_header(v: u128, bit: u32) -> bool {
    match (v >> 1) & 3 {
        2 => {
            let hlit = (v >> 3) & 31;
            let hdist = (v >> 8) & 31;
            if hlit > 29 || hdist > 29 {
                return false;
            }
            let hclen = ((v >> 13) & 15) as u32 + 4;
            let mut kraft = 0u32;
            for k in 0..hclen {
                let l = ((v >> (17 + 3 * k)) & 7) as u32;
                if l > 0 {
                    kraft += 128 >> l;
                }
            }
            kraft == 128
        }
        0 => {
            let p = (bit + 3).div_ceil(8) * 8 - bit;
            let len = (v >> p) & 0xffff;
            let nlen = (v >> (p + 16)) & 0xffff;
            len == !nlen & 0xffff
        }
        _ => false,
    }
}

/// Decodes from the decoder's position, marking window copies, until [`VERIFY_BYTES`] of output or the
/// last block (which must then end where the trailer starts): a start offset is believed only when
/// this succeeds.
fn verify<S: Source + ?Sized>(
    b: &mut Inflater<'_, S>,
    out: &mut [u8],
    op: &mut usize,
    unknown: &mut Unknowns,
) -> Result<(), InflateError> {
    loop {
        b.next_block_marked(out, op, unknown)?;
        if b.last {
            return if b.byte_end() + 8 == b.source_size() { Ok(()) } else { Err(InflateError::Corrupt("ends early")) };
        }
        if *op >= VERIFY_BYTES {
            return Ok(());
        }
    }
}

/// Inflates a whole single-member gzip file held in memory (for benchmarks and tests).
pub fn inflate_gzip_bytes(data: &[u8], threads: usize) -> Result<Vec<u8>, InflateError> {
    let member = gzip_member(data)?;
    let len = member.isize as usize;
    if len > data.len().saturating_mul(1032) {
        return Err(InflateError::Corrupt("ISIZE beyond what deflate can produce"));
    }
    let mut out: Vec<u8> = super::huge::zeroed(len + slack_for(len));
    let opts = Options { threads, ..Options::default() };
    let (n, _) = inflate_gzip(data, 0, &mut out, &opts)?;
    out.truncate(n);
    Ok(out)
}

/// Inflates the single-member gzip file at `path` into `out`, dropping its first `skip` bytes (see
/// [`inflate_gzip`]): B reads its half from the file itself, so the compressed file is never held.
pub(crate) fn inflate_gzip_file(
    path: &std::path::Path,
    skip: usize,
    out: &mut [u8],
    threads: usize,
) -> Result<usize, InflateError> {
    let file = std::fs::File::open(path).map_err(|e| InflateError::Io(e.kind()))?;
    inflate_gzip(&file, skip, out, &Options { threads, ..Options::default() }).map(|(n, _)| n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::io::{Read, Write};

    fn gzip(data: &[u8], level: u32) -> Vec<u8> {
        let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::new(level));
        e.write_all(data).unwrap();
        e.finish().unwrap()
    }

    fn flate2_inflate(gz: &[u8]) -> std::io::Result<Vec<u8>> {
        let mut out = Vec::new();
        flate2::read::MultiGzDecoder::new(gz).read_to_end(&mut out).map(|_| out)
    }

    fn forced(threads: usize, split: f64) -> Options {
        Options { threads, split, min_parallel: 0, search_span: 1 << 20 }
    }

    /// Inflates `gz` (dropping `skip` bytes) with `opts`; the output, or the error.
    fn ours(gz: &[u8], skip: usize, opts: &Options) -> Result<(Vec<u8>, Path), InflateError> {
        let member = gzip_member(gz)?;
        if member.isize as usize > gz.len() * 1032 {
            return Err(InflateError::Corrupt("ISIZE beyond what deflate can produce"));
        }
        let len = (member.isize as usize).saturating_sub(skip);
        let mut out = vec![0u8; len + slack_for(len)];
        let (n, path) = inflate_gzip(gz, skip, &mut out, opts)?;
        out.truncate(n);
        Ok((out, path))
    }

    /// Both paths give flate2's bytes (the two-thread one may decline, never differ); returns the path
    /// the two-thread call took.
    fn agrees(gz: &[u8], skip: usize, split: f64) -> Option<Path> {
        let want = flate2_inflate(gz).unwrap();
        let want = &want[skip.min(want.len())..];
        let (one, path) = ours(gz, skip, &forced(1, split)).unwrap();
        assert_eq!(path, Path::OneThread);
        assert!(one == want, "one thread differs ({} vs {} bytes)", one.len(), want.len());
        match ours(gz, skip, &forced(2, split)) {
            Ok((two, path)) => {
                assert!(two == want, "two threads differ ({} vs {} bytes)", two.len(), want.len());
                Some(path)
            }
            Err(InflateError::Fallback(why)) => {
                eprintln!("declined: {why}");
                None
            }
            Err(e) => panic!("two threads failed on valid data: {e}"),
        }
    }

    /// CT-like int16 data: smooth structure plus noise.
    fn ct_like(voxels: usize, seed: u32) -> Vec<u8> {
        let mut x = seed;
        let mut out = Vec::with_capacity(voxels * 2);
        for n in 0..voxels {
            x = x.wrapping_mul(1664525).wrapping_add(1013904223);
            let base = if (n / 300) % 5 == 0 { -1024 } else { 40 + ((n / 7) % 200) as i32 };
            let v = (base + ((x >> 24) as i32 % 24)) as i16;
            out.extend_from_slice(&v.to_le_bytes());
        }
        out
    }

    fn random(len: usize, seed: u64) -> Vec<u8> {
        let mut x = seed | 1;
        (0..len)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x as u8
            })
            .collect()
    }

    #[test]
    fn ct_like_data_goes_parallel() {
        let data = ct_like(600_000, 7);
        // zlib-rs's level 1 (zlib-ng's deflate_quick) writes blocks of megabytes: nothing to split at.
        assert_ne!(agrees(&gzip(&data, 1), 0, 0.5), Some(Path::TwoThreads));
        for level in [2, 6, 9] {
            let gz = gzip(&data, level);
            for split in [0.3, 0.5, 0.7] {
                assert_eq!(agrees(&gz, 0, split), Some(Path::TwoThreads), "level {level} split {split}");
                assert_eq!(agrees(&gz, 352, split), Some(Path::TwoThreads), "level {level} split {split}");
            }
        }
    }

    #[test]
    fn stored_random_compressible_and_tiny_inputs_agree() {
        let mut mixed = random(200_000, 3);
        mixed.extend(std::iter::repeat_n(0u8, 300_000));
        mixed.extend(random(200_000, 4));
        mixed.extend(b"abcabcabd".repeat(30_000));
        for data in [random(900_000, 1), vec![0u8; 1_000_000], mixed, ct_like(300_000, 9)] {
            for level in [0, 1, 6, 9] {
                agrees(&gzip(&data, level), 0, 0.5);
            }
        }
        for len in [0usize, 1, 2, 100, 1000, 40_000] {
            let data = random(len, len as u64 + 5);
            for level in [0, 1, 9] {
                let gz = gzip(&data, level);
                assert_eq!(ours(&gz, 0, &forced(2, 0.5)).unwrap().0, data, "{len} bytes, level {level}");
            }
        }
    }

    /// The split lands in a long run of copies of the unknown window: every byte B writes there is a
    /// mark until A's window arrives.
    #[test]
    fn split_inside_long_back_references_resolves() {
        let unit = random(30_000, 11);
        let mut data = random(200_000, 12);
        for _ in 0..40 {
            data.extend_from_slice(&unit);
        }
        data.extend(random(100_000, 13));
        for level in [1, 9] {
            let gz = gzip(&data, level);
            for split in [0.4, 0.5, 0.6] {
                agrees(&gz, 0, split);
            }
        }
    }

    /// A minimal fixed-Huffman encoder: literals and runs (distance 1 or 2), several blocks.
    fn fixed_huffman_gzip(data: &[u8]) -> Vec<u8> {
        struct Bits(Vec<u8>, u64, u32);
        impl Bits {
            fn put(&mut self, v: u32, n: u32) {
                self.1 |= (v as u64) << self.2;
                self.2 += n;
                while self.2 >= 8 {
                    self.0.push(self.1 as u8);
                    self.1 >>= 8;
                    self.2 -= 8;
                }
            }
            fn code(&mut self, code: u32, n: u32) {
                self.put(code.reverse_bits() >> (32 - n), n);
            }
            fn sym(&mut self, s: u32) {
                match s {
                    0..=143 => self.code(0x30 + s, 8),
                    144..=255 => self.code(0x190 + s - 144, 9),
                    256..=279 => self.code(s - 256, 7),
                    _ => self.code(0xc0 + s - 280, 8),
                }
            }
        }
        let mut w = Bits(vec![0x1f, 0x8b, 8, 0, 0, 0, 0, 0, 0, 255], 0, 0);
        let blocks: Vec<&[u8]> = data.chunks(5000).collect();
        let mut done = 0;
        for (k, block) in blocks.iter().enumerate() {
            w.put(u32::from(k + 1 == blocks.len()), 1);
            w.put(1, 2);
            let mut i = 0;
            while i < block.len() {
                let o = done + i;
                let run = |d: usize| {
                    if o < d {
                        return 0;
                    }
                    (0..258.min(block.len() - i)).take_while(|&j| data[o + j] == data[o + j - d]).count()
                };
                let (d, len) = [1usize, 2].iter().map(|&d| (d, run(d))).max_by_key(|x| x.1).unwrap();
                if len >= 3 {
                    let li = super::super::inflate::tests_support::length_symbol(len);
                    w.sym(257 + li.0);
                    w.put(li.1, li.2);
                    w.code(d as u32 - 1, 5);
                    i += len;
                } else {
                    w.sym(block[i] as u32);
                    i += 1;
                }
            }
            w.sym(256);
            done += block.len();
        }
        if blocks.is_empty() {
            w.put(1, 1);
            w.put(1, 2);
            w.sym(256);
        }
        w.put(0, 7);
        let mut out = w.0;
        let mut crc = Crc::new();
        crc.update(data);
        out.extend_from_slice(&crc.sum().to_le_bytes());
        out.extend_from_slice(&(data.len() as u32).to_le_bytes());
        out
    }

    #[test]
    fn fixed_huffman_blocks_agree() {
        let mut data = ct_like(200_000, 21);
        data.extend(vec![7u8; 5000]);
        data.extend(random(50_000, 22));
        let gz = fixed_huffman_gzip(&data);
        assert_eq!(flate2_inflate(&gz).unwrap(), data);
        for split in [0.3, 0.5, 0.8] {
            agrees(&gz, 0, split);
        }
    }

    #[test]
    fn corrupt_streams_fail_and_never_give_wrong_bytes() {
        let data = ct_like(400_000, 31);
        let gz = gzip(&data, 1);
        let mut failures = 0;
        for k in 0..40usize {
            let mut bad = gz.clone();
            let at = 20 + (k * 7919) % (bad.len() - 28);
            bad[at] ^= 1 << (k % 8);
            for threads in [1, 2] {
                match ours(&bad, 0, &forced(threads, 0.5)) {
                    Ok((out, _)) => assert_eq!(out, data, "flipped byte {at} gave different data"),
                    Err(_) => failures += 1,
                }
            }
        }
        assert!(failures >= 70, "{failures}");
        // Truncated, and a damaged trailer.
        for cut in [gz.len() - 1, gz.len() - 8, gz.len() / 2, 11] {
            for threads in [1, 2] {
                assert!(ours(&gz[..cut], 0, &forced(threads, 0.5)).is_err(), "cut at {cut}");
            }
        }
        let mut bad = gz.clone();
        let n = bad.len();
        bad[n - 6] ^= 0x10;
        assert!(matches!(ours(&bad, 0, &forced(2, 0.5)), Err(InflateError::Corrupt(_))));
    }

    #[test]
    fn several_members_are_declined() {
        let data = ct_like(300_000, 41);
        let mut gz = gzip(&data[..250_000], 1);
        gz.extend(gzip(&data[250_000..], 6));
        for threads in [1, 2] {
            assert!(matches!(ours(&gz, 0, &forced(threads, 0.5)), Err(InflateError::Fallback(_))));
        }
    }

    #[test]
    fn moving_down_on_two_threads_is_a_memmove() {
        for (from, to, len) in [(5_000_000usize, 4_000_000, 9_000_000), (3_000_000, 2_999_999, 8_000_000), (100, 0, 50)]
        {
            let mut buf = random(from + len + 10, from as u64);
            let mut want = buf.clone();
            want.copy_within(from..from + len, to);
            move_down(&mut buf, from, to, len);
            assert!(buf[..to + len] == want[..to + len], "{from} {to} {len}");
        }
    }

    #[test]
    fn a_buffer_without_slack_is_declined_not_a_panic() {
        let data = ct_like(400_000, 51);
        let gz = gzip(&data, 6);
        let mut out = vec![0u8; data.len()];
        match inflate_gzip(&gz[..], 0, &mut out, &forced(2, 0.5)) {
            Ok((n, _)) => assert_eq!(out[..n], data[..]),
            Err(e) => assert!(matches!(e, InflateError::Fallback(_)), "{e}"),
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, .. ProptestConfig::default() })]
        /// Garbage after a gzip header, and damaged real streams: an error or flate2's bytes, never a
        /// panic and never other bytes.
        #[test]
        fn damaged_input_never_panics(
            garbage in proptest::collection::vec(any::<u8>(), 0..20_000),
            flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6),
            cut in any::<usize>(),
            split in 0.1f64..0.9,
        ) {
            let mut g = vec![0x1f, 0x8b, 8, 0, 0, 0, 0, 0, 0, 255];
            g.extend(&garbage);
            let mut real = gzip(&ct_like(60_000, garbage.len() as u32), 6);
            for (at, x) in flips {
                let n = real.len();
                real[at % n] ^= x;
            }
            let keep = real.len() - cut % 16;
            real.truncate(keep);
            for input in [g, real] {
                for threads in [1, 2] {
                    if let Ok((out, _)) = ours(&input, 0, &forced(threads, split)) {
                        prop_assert_eq!(Some(out), flate2_inflate(&input).ok());
                    }
                }
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]
        #[test]
        fn agrees_with_flate2(
            pieces in proptest::collection::vec((0u8..4, 1usize..60_000, any::<u64>()), 1..12),
            level in prop_oneof![Just(0u32), Just(1), Just(6), Just(9)],
            split in 0.1f64..0.9,
            skip in 0usize..1000,
        ) {
            let mut data = Vec::new();
            for (kind, len, seed) in pieces {
                match kind {
                    0 => data.extend(random(len, seed)),
                    1 => data.extend(std::iter::repeat_n(seed as u8, len)),
                    2 => data.extend(ct_like(len / 2, seed as u32)),
                    _ => {
                        let back = (seed as usize % 30_000).min(data.len());
                        for _ in 0..len {
                            let b = if back == 0 { seed as u8 } else { data[data.len() - back] };
                            data.push(b);
                        }
                    }
                }
            }
            agrees(&gzip(&data, level), skip.min(data.len()), split);
        }
    }
}
