//! The decimation's priority queue of candidate collapses.
//!
//! Entries are `u128`s: the cost as `f32` bits (non-negative floats order like their bits), the
//! edge's two vertices (u < v) and stamp[u] + stamp[v] when queued (stamps only grow, so an equal
//! sum means neither end changed since). One integer compare orders by (cost, u, v),
//! deterministically, and the entry holds all a pop needs.
//!
//! Only the cheapest entries are kept in order: a 4-ary heap (four children fill one cache line)
//! holds every entry below a bound, an unordered list the rest. Most edges of the input are never
//! collapsed (a 10 % target ends with a quarter of them still queued), and most re-queued costs
//! are high, so the heap stays small enough for the core's L2 cache, a push above the bound is an
//! append, and the list is only looked at when the heap runs dry: then its dead entries are
//! dropped and the next cheapest slice is heaped. The order of pops is exactly that of one heap
//! over all entries. (One heap over all entries spent a fifth of the run in cache misses.)

/// Entries moved into the heap when it runs dry (16 bytes each: 512 KiB).
const REFILL: usize = 1 << 15;

/// Children per heap node.
const ARITY: usize = 4;

#[derive(Default)]
pub(super) struct Queue {
    /// Every queued entry below `bound`, as a heap.
    heap: Vec<u128>,
    /// Every queued entry at or above `bound`, unordered.
    rest: Vec<u128>,
    bound: u128,
}

/// A queue entry: cost (mm², as `f32`), edge uv, stamps.
pub(super) fn entry(cost: f64, u: u32, v: u32, stamps: u32) -> u128 {
    ((cost as f32).to_bits() as u128) << 96 | (u as u128) << 64 | (v as u128) << 32 | stamps as u128
}

/// (u, v, stamps) of an entry.
pub(super) fn edge(e: u128) -> (u32, u32, u32) {
    ((e >> 64) as u32, (e >> 32) as u32, e as u32)
}

impl Queue {
    /// A queue of unordered entries (ordered on the first [`Self::peek`]).
    pub(super) fn new(entries: Vec<u128>) -> Self {
        Queue { heap: Vec::new(), rest: entries, bound: 0 }
    }

    /// The number of entries, dead ones included.
    #[cfg(test)]
    fn len(&self) -> usize {
        self.heap.len() + self.rest.len()
    }

    pub(super) fn push(&mut self, x: u128) {
        if x >= self.bound {
            self.rest.push(x);
            return;
        }
        let h = &mut self.heap;
        let mut i = h.len();
        h.push(x);
        while i > 0 {
            let p = (i - 1) / ARITY;
            if h[p] <= x {
                break;
            }
            h[i] = h[p];
            i = p;
        }
        h[i] = x;
    }

    /// The least entry, without taking it. When the heap is empty the list's entries for which
    /// `live` is false are dropped first (they can never be collapsed) and the next slice heaped.
    pub(super) fn peek(&mut self, live: impl Fn(u128) -> bool) -> Option<u128> {
        if self.heap.is_empty() {
            self.refill(live);
        }
        self.heap.first().copied()
    }

    /// The least entry as the heap has it now, if any (no refill): for prefetching.
    pub(super) fn first(&self) -> Option<u128> {
        self.heap.first().copied()
    }

    /// The least entry after the top (the least of its children), if in the heap: for
    /// prefetching.
    pub(super) fn runner_up(&self) -> Option<u128> {
        self.heap.get(1..self.heap.len().min(ARITY + 1))?.iter().copied().min()
    }

    /// Takes the least entry (the one [`Self::peek`] returned).
    pub(super) fn pop(&mut self) {
        let Some(last) = self.heap.pop() else { return };
        if !self.heap.is_empty() {
            self.heap[0] = last;
            self.sift_down(0);
        }
    }

    /// Whether `x` would be the least entry if it replaced the top.
    pub(super) fn would_lead(&self, x: u128) -> bool {
        let children = &self.heap[1.min(self.heap.len())..self.heap.len().min(ARITY + 1)];
        x < self.bound && children.iter().all(|&c| c > x)
    }

    /// Replaces the least entry with `x`. In the heap that is one sift down: a re-costed entry is
    /// usually only a little dearer, so it sinks a few levels, where a pop sinks the last entry
    /// all the way and a push climbs again.
    pub(super) fn replace_top(&mut self, x: u128) {
        if x < self.bound && !self.heap.is_empty() {
            self.heap[0] = x;
            self.sift_down(0);
        } else {
            self.pop();
            self.push(x);
        }
    }

    /// Heaps the cheapest [`REFILL`] live entries of the list (about: the bound is a sampled
    /// quantile; ties by the whole entry, so the split is a pure function of the list).
    fn refill(&mut self, live: impl Fn(u128) -> bool) {
        // The bound from every step-th entry's live ones (each stands for `step` live entries),
        // then one pass that drops the dead and moves the cheap.
        let step = (self.rest.len() / 4096).max(1);
        let mut sample: Vec<u128> = self.rest.iter().step_by(step).copied().filter(|&e| live(e)).collect();
        let k = REFILL / step;
        self.bound = if k >= sample.len() { u128::MAX } else { *sample.select_nth_unstable(k).1 };
        let bound = self.bound;
        let (heap, rest) = (&mut self.heap, &mut self.rest);
        rest.retain(|&e| {
            if !live(e) {
                return false;
            }
            let low = e < bound;
            if low {
                heap.push(e);
            }
            !low
        });
        for i in (0..self.heap.len().div_ceil(ARITY)).rev() {
            self.sift_down(i);
        }
    }

    fn sift_down(&mut self, mut i: usize) {
        let h = &mut self.heap[..];
        let n = h.len();
        let x = h[i];
        loop {
            let c = ARITY * i + 1;
            // The least child; with all four present, two rounds of branch-free picks (the
            // comparisons are coin flips, so branches would mispredict half the time).
            let m = if let Some(kids) = h.get(c..c + ARITY) {
                let a = (kids[1] < kids[0]) as usize;
                let b = 2 + (kids[3] < kids[2]) as usize;
                c + if kids[b] < kids[a] { b } else { a }
            } else if c < n {
                (c + 1..n).fold(c, |m, k| if h[k] < h[m] { k } else { m })
            } else {
                break;
            };
            if h[m] >= x {
                break;
            }
            h[i] = h[m];
            i = m;
        }
        h[i] = x;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fixed pseudo-random sequence (xorshift).
    fn xorshift(mut x: u64) -> impl FnMut() -> u64 {
        move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        }
    }

    #[test]
    fn pops_in_order_with_pushes_and_replacements_between() {
        use std::cmp::Reverse;
        use std::collections::BinaryHeap;
        let mut next = xorshift(0x2545_f491_4f6c_dd1d);
        // More than two refills' worth, with duplicate costs and entries.
        let mut entries: Vec<u128> =
            (0..3 * REFILL).map(|i| entry((next() % 997) as f64 * 0.25, i as u32 % 50, 60, 0)).collect();
        entries.extend((0..500).map(|_| entry(1.0, (next() % 50) as u32, 60, 1)));
        let mut q = Queue::new(entries.clone());
        let mut model: BinaryHeap<Reverse<u128>> = entries.into_iter().map(Reverse).collect();
        let mut step = 0u32;
        while let Some(top) = q.peek(|_| true) {
            assert_eq!(model.pop(), Some(Reverse(top)), "step {step}");
            step += 1;
            match next() % 8 {
                // A dearer re-costing of the top, in place.
                0 => {
                    let x = top + (((next() % 4000) as u128) << 96);
                    let least = model.peek().is_none_or(|&Reverse(m)| x < m);
                    assert_eq!(q.would_lead(x), least && x < q.bound);
                    q.replace_top(x);
                    model.push(Reverse(x));
                }
                // A push of something cheap or dear.
                1 if step < 20_000 => {
                    q.pop();
                    let x = entry((next() % 997) as f64 * 0.25, 7, 8, step);
                    q.push(x);
                    model.push(Reverse(x));
                }
                _ => q.pop(),
            }
        }
        assert!(model.is_empty() && q.len() == 0);
        assert_eq!(edge(entry(2.5, 11, 12, 13)), (11, 12, 13));
    }

    #[test]
    fn refill_drops_dead_entries() {
        let entries: Vec<u128> = (0..3 * REFILL as u32).map(|i| entry(i as f64, i, i + 1, 0)).collect();
        let mut q = Queue::new(entries);
        let live = |e: u128| !edge(e).0.is_multiple_of(3);
        let mut n = 0;
        let mut last = 0;
        while let Some(top) = q.peek(live) {
            assert!(live(top), "dead entry {:?} popped", edge(top));
            assert!(top > last);
            last = top;
            q.pop();
            n += 1;
        }
        assert_eq!(n, 2 * REFILL);
    }
}
