//! Large voxel buffers on transparent huge pages where the kernel offers them on request.
//!
//! A freshly allocated 67 MB buffer costs 16,384 page faults on first write (4 KiB pages): 36-80 ms on
//! these VMs, as much as inflating a label map. With `MADV_HUGEPAGE` on the buffer, before it is
//! touched, the kernel maps it in 2 MiB pages (32 faults): 6-19 ms for the same buffer (measured in
//! fresh processes, same session). Linux with THP in `madvise` or `always` mode; elsewhere, or when
//! the advice is refused, nothing changes. The advice changes neither the contents nor the layout.
//! `SURGFORGE_NO_HUGEPAGES` (set to anything) turns it off, for comparisons.

/// Buffers smaller than this are left alone (a huge page or two would not pay).
const MIN_BYTES: usize = 8 << 20;
const HUGE: usize = 2 << 20;

/// Asks for huge pages over the 2 MiB-aligned part of `v`'s allocated capacity. Call it right after
/// allocating, before the buffer is written.
pub(crate) fn advise<T>(v: &mut Vec<T>) {
    let bytes = v.capacity() * std::mem::size_of::<T>();
    if bytes < MIN_BYTES || std::env::var_os("SURGFORGE_NO_HUGEPAGES").is_some() {
        return;
    }
    let p = v.as_mut_ptr() as usize;
    let start = p.next_multiple_of(HUGE);
    let end = (p + bytes) / HUGE * HUGE;
    if end > start {
        advise_range(start, end - start);
    }
}

#[cfg(target_os = "linux")]
fn advise_range(start: usize, len: usize) {
    // SAFETY: [start, start + len) lies inside one live allocation we hold mutably; MADV_HUGEPAGE only
    // changes how the kernel backs those pages, never their contents, and the call fails harmlessly.
    let _ = unsafe { libc::madvise(start as *mut libc::c_void, len, libc::MADV_HUGEPAGE) };
}

#[cfg(not(target_os = "linux"))]
fn advise_range(_start: usize, _len: usize) {}

/// `vec![0; len]` advised for huge pages: the zeroed allocation stays unmapped until written.
pub(crate) fn zeroed<T: Clone + Default>(len: usize) -> Vec<T> {
    let mut v = vec![T::default(); len];
    advise(&mut v);
    v
}

/// `Vec::with_capacity(cap)` advised for huge pages.
pub(crate) fn with_capacity<T>(cap: usize) -> Vec<T> {
    let mut v = Vec::with_capacity(cap);
    advise(&mut v);
    v
}

#[cfg(test)]
mod tests {
    #[test]
    fn advised_buffers_hold_what_is_written() {
        let mut v: Vec<u8> = super::zeroed(20 << 20);
        assert!(v.iter().all(|&b| b == 0));
        v[(20 << 20) - 1] = 7;
        assert_eq!(v[(20 << 20) - 1], 7);
        let mut w: Vec<i16> = super::with_capacity(9 << 20);
        w.extend((0..1000).map(|k| k as i16));
        assert_eq!(w[999], 999);
    }
}
