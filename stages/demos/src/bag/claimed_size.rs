//! Chunk headers claim how many bytes their records decompress to (MCAP's `uncompressed_size`, a
//! ROS 1 chunk's `size`). A claim sizes a buffer before any output arrives only as far as the
//! compressed bytes could make it; past that the buffer grows with the output itself, and never
//! past the claim, so a lying header costs an error, not its size in memory.

use std::io::Read;

/// Output bytes per compressed byte that zstd cannot exceed: an RLE block turns 4 bytes (a 3-byte
/// block header and the byte) into at most 128 KiB.
pub(super) const ZSTD_MAX_RATIO: usize = 32 * 1024;

/// Output bytes per compressed byte reserved up front for the streaming codecs: about what LZ4
/// cannot exceed (a match grows by 255 bytes per length byte); bz2 can, and grows past it.
pub(super) const RESERVE_RATIO: usize = 256;

/// The bytes to reserve for a chunk of `compressed` bytes whose header claims `claimed`, at most
/// `ratio` output bytes per compressed byte.
pub(super) fn reservation(claimed: usize, compressed: usize, ratio: usize) -> usize {
    claimed.min(compressed.saturating_mul(ratio))
}

/// An error unless `out` holds exactly the `claimed` bytes (`codec` names the compression).
pub(super) fn check_len(out: &[u8], claimed: usize, codec: &str) -> Result<(), String> {
    if out.len() > claimed {
        return Err(format!("{codec} chunk decompresses past the {claimed} bytes its header says"));
    }
    if out.len() < claimed {
        return Err(format!("{codec} chunk decompressed to {} bytes, header says {claimed}", out.len()));
    }
    Ok(())
}

/// Reads `decoder`, the decompressor of a chunk of `compressed` bytes whose header claims
/// `claimed`, to its end: [`reservation`] with [`RESERVE_RATIO`] up front, the rest as it arrives,
/// and one byte past the claim at most (enough to tell that the claim is short).
pub(super) fn read_claimed(
    decoder: impl Read,
    claimed: usize,
    compressed: usize,
    codec: &str,
) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    let reserve = reservation(claimed, compressed, RESERVE_RATIO);
    out.try_reserve_exact(reserve).map_err(|e| format!("{codec} chunk of {claimed} bytes: {e}"))?;
    let limit = u64::try_from(claimed).unwrap_or(u64::MAX).saturating_add(1);
    decoder.take(limit).read_to_end(&mut out).map_err(|e| format!("{codec} chunk: {e}"))?;
    check_len(&out, claimed, codec)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lying_claim_reserves_what_the_bytes_could_make_and_is_an_error() {
        assert_eq!(reservation(u32::MAX as usize, 120, RESERVE_RATIO), 120 * RESERVE_RATIO);
        assert_eq!(reservation(1000, 120, RESERVE_RATIO), 1000);
        assert_eq!(reservation(usize::MAX, usize::MAX, ZSTD_MAX_RATIO), usize::MAX);
        let e = read_claimed(&[7u8; 120][..], u32::MAX as usize, 120, "none").unwrap_err();
        assert_eq!(e, "none chunk decompressed to 120 bytes, header says 4294967295");
        let e = read_claimed(&[7u8; 120][..], usize::MAX, 120, "none").unwrap_err();
        assert!(e.contains("header says 18446744073709551615"), "{e}");
        let e = read_claimed(&[7u8; 120][..], 100, 120, "none").unwrap_err();
        assert_eq!(e, "none chunk decompresses past the 100 bytes its header says");
        assert_eq!(read_claimed(&[7u8; 120][..], 120, 120, "none").unwrap(), vec![7u8; 120]);
    }
}
