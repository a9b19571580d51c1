//! Quadric-error decimation (Garland and Heckbert, 1997) that keeps a closed manifold closed and
//! manifold: an edge collapses only when it passes the link condition (the two vertices share
//! exactly the two neighbours opposite the edge, and no triangle of the link), and when no
//! surrounding triangle would flip or degenerate. Candidates sit in a binary heap ordered by
//! (cost, edge), and are invalidated lazily through per-vertex version stamps; the run is
//! sequential, so the result is the same bytes every time.
//!
//! The run works on a spatially renumbered copy of the mesh ([`spatial_order`]) and maps the result
//! back to the input's numbering; each vertex's state is one 128-byte block ([`Vertex`]), and the
//! next candidate's blocks are prefetched while the current one is checked. The loop is bound by
//! cache misses (the greedy order jumps across the mesh), so these three are most of its speed.

mod queue;
mod spatial_order;

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use crate::cleanup::remove_unused_vertices;
use crate::mesh::{Mesh, cross, dot, norm, sub};

/// The outcome of a decimation run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DecimationReport {
    pub triangles_before: usize,
    pub triangles_after: usize,
    pub collapses: usize,
    /// Square root of the largest quadric error (sum of squared distances to the original planes
    /// around the merged vertices) of any collapse done, mm.
    pub max_error_mm: f64,
}

use queue::Queue;
use spatial_order::spatial_order;

/// A symmetric 4×4 quadric: a00 a01 a02 a03 a11 a12 a13 a22 a23 a33.
#[derive(Debug, Clone, Copy, Default)]
struct Quadric([f64; 10]);

impl Quadric {
    fn plane(n: [f64; 3], d: f64) -> Self {
        let [a, b, c] = n;
        Quadric([a * a, a * b, a * c, a * d, b * b, b * c, b * d, c * c, c * d, d * d])
    }

    fn add(&mut self, o: &Quadric) {
        for i in 0..10 {
            self.0[i] += o.0[i];
        }
    }

    fn sum(a: &Quadric, b: &Quadric) -> Quadric {
        let mut q = *a;
        q.add(b);
        q
    }

    fn error(&self, p: [f64; 3]) -> f64 {
        let q = &self.0;
        let [x, y, z] = p;
        let e = q[0] * x * x
            + 2.0 * q[1] * x * y
            + 2.0 * q[2] * x * z
            + 2.0 * q[3] * x
            + q[4] * y * y
            + 2.0 * q[5] * y * z
            + 2.0 * q[6] * y
            + q[7] * z * z
            + 2.0 * q[8] * z
            + q[9];
        e.max(0.0)
    }

    /// The minimiser of the quadric and the error there, if its 3×3 part is well conditioned.
    fn minimiser(&self) -> Option<([f64; 3], f64)> {
        let q = &self.0;
        let (a, b, c, d, e, f) = (q[0], q[1], q[2], q[4], q[5], q[7]);
        // The adjugate (symmetric, six cofactors): x = adj · r / det, one division.
        let (c00, c01, c02) = (d * f - e * e, c * e - b * f, b * e - c * d);
        let (c11, c12, c22) = (a * f - c * c, b * c - a * e, a * d - b * b);
        let det = a * c00 + b * c01 + c * c02;
        // |det| ≤ 1e-9 ‖A‖³ (Frobenius norm), squared: no square root.
        let scale2 = a * a + d * d + f * f + 2.0 * (b * b + c * c + e * e);
        if scale2 <= 0.0 || det * det <= 1e-18 * scale2 * scale2 * scale2 {
            return None;
        }
        let r = [-q[3], -q[6], -q[8]];
        let inv = 1.0 / det;
        let x = [
            (c00 * r[0] + c01 * r[1] + c02 * r[2]) * inv,
            (c01 * r[0] + c11 * r[1] + c12 * r[2]) * inv,
            (c02 * r[0] + c12 * r[1] + c22 * r[2]) * inv,
        ];
        // At the minimiser A x = -b, so xᵀAx + 2bᵀx + c = c + bᵀx.
        let err = q[9] + q[3] * x[0] + q[6] * x[1] + q[8] * x[2];
        Some((x, err.max(0.0)))
    }
}

/// Where a vertex's incident triangles lie in the [`Incidence`] arena: `start`, `len`, `cap`. Kept
/// in the vertex's block, next to its position, so the runs of a ring's vertices are found without
/// another miss.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Span([u32; 3]);

/// Vertex → triangles incidence in one flat arena: each vertex owns a run `[start, start + cap)`
/// of which the first `len` slots are used. A run that fills up moves to the arena's end with
/// twice the room, so pushes are amortised O(1) and nothing is allocated per collapse. Runs of
/// nearby vertices sit side by side (vertices are in Z-curve order), which keeps the link and flip
/// tests in cache; per-vertex `Vec`s cost a pointer chase and a miss each.
struct Incidence {
    arena: Vec<u32>,
}

impl Incidence {
    /// The arena and each vertex's span.
    fn new(nv: usize, triangles: &[[u32; 3]]) -> (Self, Vec<Span>) {
        let mut degree = vec![0u32; nv];
        for t in triangles {
            for &v in t {
                degree[v as usize] += 1;
            }
        }
        let mut span = Vec::with_capacity(nv);
        let mut start = 0u32;
        for &d in &degree {
            // Room to grow: a surviving vertex gains about two triangles per collapse into it.
            let cap = d + d / 2 + 2;
            span.push(Span([start, 0, cap]));
            start += cap;
        }
        // Room for runs that move (pages not touched cost nothing): no reallocation midway.
        let mut arena = Vec::with_capacity(2 * start as usize);
        arena.resize(start as usize, u32::MAX);
        let mut inc = Incidence { arena };
        for (ti, t) in triangles.iter().enumerate() {
            for &v in t {
                inc.push(&mut span[v as usize], ti as u32);
            }
        }
        (inc, span)
    }

    /// The triangles of the run `s`.
    #[inline]
    fn of(&self, s: Span) -> &[u32] {
        let [start, len, _] = s.0;
        &self.arena[start as usize..(start + len) as usize]
    }

    fn push(&mut self, s: &mut Span, t: u32) {
        let [start, len, cap] = s.0;
        if len == cap {
            let new_start = self.arena.len() as u32;
            self.arena.extend_from_within(start as usize..(start + len) as usize);
            self.arena.resize(self.arena.len() + len as usize, u32::MAX);
            s.0 = [new_start, len, 2 * cap];
            self.arena[(new_start + len) as usize] = t;
        } else {
            self.arena[(start + len) as usize] = t;
        }
        s.0[1] += 1;
    }

    /// Removes `t` from the run (order not kept).
    fn remove(&mut self, s: &mut Span, t: u32) {
        let [start, len, _] = s.0;
        let run = &mut self.arena[start as usize..(start + len) as usize];
        if let Some(i) = run.iter().position(|&x| x == t) {
            run.swap(i, len as usize - 1);
            s.0[1] -= 1;
        }
    }
}

/// One vertex's state, in two cache lines: the first holds what a ring vertex is read for (its
/// position, mark and triangles) and what a popped edge is checked for first (alive, stamp), the
/// second the rest of the quadric. A popped edge's placement and checks read its two ends' blocks and
/// nothing else per vertex (separate arrays cost five or six misses per vertex).
#[repr(C, align(64))]
#[derive(Clone, Copy)]
struct Vertex {
    pos: [f64; 3],
    /// Link-condition mark (see [`Decimator::can_collapse`]).
    mark: u32,
    /// Bumped whenever the vertex moves or its quadric grows: queue entries carry the sum of
    /// their ends' stamps.
    stamp: u32,
    /// This vertex's triangles in `Decimator::vtris`.
    span: Span,
    alive: bool,
    /// Whether `Decimator::refused` lists partners for this vertex (rare: looked up only when set).
    refused: bool,
    quadric: Quadric,
}

const _: () = assert!(std::mem::size_of::<Vertex>() == 128);

struct Decimator {
    vert: Vec<Vertex>,
    tris: Vec<[u32; 3]>,
    tri_alive: Vec<bool>,
    vtris: Incidence,
    queue: Queue,
    /// Per vertex, the partners of its edges whose collapse was refused: retried (queued again)
    /// when the vertex changes, since the refusal depended on its neighbourhood.
    /// Few vertices have any, hence a map (a `Vec` per vertex cost megabytes of fresh pages).
    refused: HashMap<u32, Vec<u32>>,
    /// The current link-condition mark value.
    epoch: u32,
    /// `Vertex::alive` again, packed: a queue refill reads it for every entry, and 128-byte
    /// blocks would miss the cache for each.
    alive: Vec<bool>,
    /// Scratch.
    fresh: Vec<u32>,
}

/// Cost regulariser: among equal quadric errors (flat regions) short edges go first, which keeps
/// triangles rounder. Relative to the squared edge length; negligible against real errors.
const LENGTH_WEIGHT: f64 = 1e-4;

/// Smallest accepted cosine between a triangle's normal before and after a collapse.
const MIN_NORMAL_COS: f64 = 0.2;

impl Decimator {
    /// The state for renumbered `triangles` and `vertices`. Each vertex's quadric is the sum of
    /// its triangles' planes in triangle order: one plane per triangle, added to its three
    /// corners in one sequential pass (local in the Z-curve order; a parallel pass per vertex
    /// computed each plane three times and cost more CPU than it saved).
    fn new(vertices: &[[f64; 3]], triangles: Vec<[u32; 3]>) -> Self {
        let nv = vertices.len();
        let (vtris, spans) = Incidence::new(nv, &triangles);
        let mut vert: Vec<Vertex> = (vertices.iter().zip(spans))
            .map(|(&pos, span)| Vertex {
                pos,
                mark: 0,
                stamp: 0,
                span,
                alive: true,
                refused: false,
                quadric: Quadric::default(),
            })
            .collect();
        for t in &triangles {
            let p = t.map(|v| vertices[v as usize]);
            let n = cross(sub(p[1], p[0]), sub(p[2], p[0]));
            let l = norm(n);
            if l > 0.0 {
                let n = n.map(|x| x * (1.0 / l));
                let q = Quadric::plane(n, -dot(n, p[0]));
                for &v in t {
                    vert[v as usize].quadric.add(&q);
                }
            }
        }
        Decimator {
            vert,
            tri_alive: vec![true; triangles.len()],
            tris: triangles,
            vtris,
            queue: Queue::default(),
            refused: HashMap::new(),
            epoch: 0,
            alive: vec![true; nv],
            fresh: Vec::new(),
        }
    }

    #[inline]
    fn pos(&self, v: u32) -> [f64; 3] {
        self.vert[v as usize].pos
    }

    #[inline]
    fn alive(&self, v: u32) -> bool {
        self.vert[v as usize].alive
    }

    /// v's incident triangles.
    #[inline]
    fn tris_of(&self, v: u32) -> &[u32] {
        self.vtris.of(self.vert[v as usize].span)
    }

    /// The number of v's triangles (its degree, on a closed manifold).
    #[inline]
    fn degree(&self, v: u32) -> usize {
        self.vert[v as usize].span.0[1] as usize
    }

    /// Asks for v's block ahead of use.
    #[inline]
    fn prefetch(&self, v: u32) {
        let block = self.vert.as_ptr().wrapping_add(v as usize) as *const u8;
        prefetch(block);
        prefetch(block.wrapping_add(64));
    }

    /// Asks for v's run of triangles ahead of use (v's block should be in cache by now).
    #[inline]
    fn prefetch_run(&self, v: u32) {
        let [start, len, _] = self.vert[v as usize].span.0;
        let first = self.vtris.arena.as_ptr().wrapping_add(start as usize) as *const u8;
        prefetch(first);
        prefetch(first.wrapping_add(4 * len.saturating_sub(1) as usize));
    }

    /// Asks for v's triangles (v's run should be in cache by now).
    #[inline]
    fn prefetch_triangles(&self, v: u32) {
        for &t in self.tris_of(v) {
            prefetch(self.tris.as_ptr().wrapping_add(t as usize) as *const u8);
        }
    }

    /// Asks for the runs of the top entry's ends, after a long iteration (their blocks, asked for
    /// at its start, should be in cache by now).
    #[inline]
    fn prefetch_top_runs(&self) {
        if let Some(top) = self.queue.first() {
            let (a, b, _) = queue::edge(top);
            self.prefetch_run(a);
            self.prefetch_run(b);
        }
    }

    /// Prefetches the ends of the queue's top entry and of the runner-up (the top after the
    /// next pop, unless something cheaper is pushed): the next iterations look at them.
    #[inline]
    fn prefetch_top(&self) {
        for e in [self.queue.first(), self.queue.runner_up()].into_iter().flatten() {
            let (a, b, _) = queue::edge(e);
            self.prefetch(a);
            self.prefetch(b);
        }
    }

    /// Where the merged vertex goes and its quadric error.
    fn placement(&self, u: u32, v: u32) -> ([f64; 3], f64) {
        let (a, b) = (&self.vert[u as usize], &self.vert[v as usize]);
        let q = Quadric::sum(&a.quadric, &b.quadric);
        let (pu, pv) = (a.pos, b.pos);
        let mid = std::array::from_fn(|a| 0.5 * (pu[a] + pv[a]));
        let d = sub(pu, pv);
        // The optimum, where it exists and lies near the edge (on staircase surfaces it runs
        // away), is the least error of all points: no other candidate can beat it.
        if let Some((x, e)) = q.minimiser() {
            let o = sub(x, mid);
            if dot(o, o) <= dot(d, d) {
                return (x, e);
            }
        }
        // Otherwise the best of the midpoint and the two ends (ties: midpoint, then u).
        let mut best = (mid, q.error(mid));
        for p in [pu, pv] {
            let e = q.error(p);
            if e < best.1 {
                best = (p, e);
            }
        }
        best
    }

    /// The queue cost of collapsing edge uv: its quadric error plus the length regulariser.
    fn cost(&self, u: u32, v: u32) -> f64 {
        self.regularised(u, v, self.placement(u, v).1)
    }

    /// Quadric error `e` of edge uv plus the length regulariser.
    fn regularised(&self, u: u32, v: u32, e: f64) -> f64 {
        let d = sub(self.pos(u), self.pos(v));
        e + LENGTH_WEIGHT * dot(d, d)
    }

    fn stamps(&self, u: u32, v: u32) -> u32 {
        self.vert[u as usize].stamp.wrapping_add(self.vert[v as usize].stamp)
    }

    fn push(&mut self, a: u32, b: u32) {
        let (u, v) = (a.min(b), a.max(b));
        self.queue.push(queue::entry(self.cost(u, v), u, v, self.stamps(u, v)));
    }

    /// Queues every edge of the initial mesh once, costs computed in parallel (same values, so
    /// the same order, for any thread count).
    fn queue_all_edges(&mut self) {
        use rayon::prelude::*;
        // Each edge of a closed mesh is used once in each direction: take it once. Costed in
        // place (one 16-byte entry per edge, no second list).
        let mut keys: Vec<u128> = (self.tris.iter())
            .flat_map(|t| (0..3).map(move |c| (t[c], t[(c + 1) % 3])))
            .filter(|(a, b)| a < b)
            .map(|(a, b)| queue::entry(0.0, a, b, 0))
            .collect();
        let this = &*self;
        keys.par_iter_mut().for_each(|k| {
            let (u, v, _) = queue::edge(*k);
            *k = queue::entry(this.cost(u, v), u, v, 0);
        });
        self.queue = Queue::new(keys);
    }

    /// Link condition and the flip test; `x` is the merged position.
    fn can_collapse(&mut self, u: u32, v: u32, x: [f64; 3]) -> bool {
        // The two triangles on edge uv and their opposite vertices.
        let mut opposite = [u32::MAX; 2];
        let mut n_edge = 0;
        for &t in self.vtris.of(self.vert[u as usize].span) {
            let tri = self.tris[t as usize];
            if tri.contains(&v) {
                if n_edge == 2 {
                    return false;
                }
                opposite[n_edge] = tri.iter().copied().find(|&w| w != u && w != v).unwrap_or(u32::MAX);
                n_edge += 1;
            }
        }
        if n_edge != 2 || opposite[0] == opposite[1] {
            return false;
        }
        // Link condition by marks, without building or sorting the rings: u's ring (u included)
        // gets `epoch`; a vertex of v's ring so marked is common to both and must be one of the
        // two opposite vertices. Common vertices are re-marked `epoch + 1` (counted once);
        // [`Self::collapse`] reads these marks right after.
        if self.epoch >= u32::MAX - 2 {
            for w in &mut self.vert {
                w.mark = 0;
            }
            self.epoch = 0;
        }
        self.epoch += 2;
        let (ring_u, common_mark) = (self.epoch, self.epoch + 1);
        for &t in self.vtris.of(self.vert[u as usize].span) {
            for &w in &self.tris[t as usize] {
                self.vert[w as usize].mark = ring_u;
            }
        }
        let mut common = 0;
        for &t in self.vtris.of(self.vert[v as usize].span) {
            for &w in &self.tris[t as usize] {
                if w != u && w != v && self.vert[w as usize].mark == ring_u {
                    if w != opposite[0] && w != opposite[1] {
                        return false;
                    }
                    common += 1;
                    self.vert[w as usize].mark = common_mark;
                }
            }
        }
        // A component with only the two wings (a tetrahedron: on a closed manifold a vertex has
        // as many neighbours as triangles) must not fold flat.
        if common != 2 || (self.degree(u) == 3 && self.degree(v) == 3) {
            return false;
        }
        // A collapse drops the two wings from the opposite vertices' runs: ask for those now
        // (their blocks were just read for the marks).
        self.prefetch_run(opposite[0]);
        self.prefetch_run(opposite[1]);
        // Edge-link: the opposite vertices must not form a triangle with u and with v both.
        let has_tri = |s: &Self, a: u32| {
            s.tris_of(a).iter().any(|&t| {
                let tri = s.tris[t as usize];
                tri.contains(&opposite[0]) && tri.contains(&opposite[1])
            })
        };
        if has_tri(self, u) && has_tri(self, v) {
            return false;
        }
        // No triangle around u or v may flip or collapse.
        // Squared forms, no square roots: |n1| ≤ 1e-12 |e|² is degenerate, and
        // n0·n1 ≥ c |n0| |n1| ⇔ n0·n1 ≥ 0 and (n0·n1)² ≥ c² |n0|² |n1|².
        for &a in &[u, v] {
            if x == self.pos(a) {
                // a does not move: its triangles (but the two that vanish) stay as they are.
                continue;
            }
            for &t in self.tris_of(a) {
                let tri = self.tris[t as usize];
                if tri.contains(&u) && tri.contains(&v) {
                    continue;
                }
                let old = tri.map(|w| self.pos(w));
                let new = tri.map(|w| if w == a { x } else { self.pos(w) });
                let n0 = cross(sub(old[1], old[0]), sub(old[2], old[0]));
                let e = sub(new[1], new[0]);
                let n1 = cross(e, sub(new[2], new[0]));
                let (l0, l1) = (dot(n0, n0), dot(n1, n1));
                let s = 1e-12 * (dot(e, e) + 1e-300);
                if l1 <= s * s {
                    return false;
                }
                let c = dot(n0, n1);
                if c < 0.0 || c * c < MIN_NORMAL_COS * MIN_NORMAL_COS * l0 * l1 {
                    return false;
                }
            }
        }
        true
    }

    /// Collapses v into u at `x`, right after [`Self::can_collapse`] accepted it (its marks tell
    /// u's ring apart). Queues the edges that are new to u (v's edges to vertices
    /// not adjacent to u) and the refused edges of u and v; u's other edges keep their queue
    /// entries, which are now stale and get their cost recomputed when popped (lazy update: a
    /// merged quadric only grows, so the stale cost is a lower bound).
    fn collapse(&mut self, u: u32, v: u32, x: [f64; 3]) {
        let mut fresh = std::mem::take(&mut self.fresh);
        fresh.clear();
        let (ring_u, seen) = (self.epoch, self.epoch + 1);
        for &t in self.vtris.of(self.vert[v as usize].span) {
            for &w in &self.tris[t as usize] {
                let m = &mut self.vert[w as usize].mark;
                if w != v && *m != ring_u && *m != seen {
                    *m = seen;
                    fresh.push(w);
                    // Its quadric's second line, for the push below (the first is in cache).
                    prefetch((self.vert.as_ptr().wrapping_add(w as usize) as *const u8).wrapping_add(64));
                }
            }
        }
        for a in [u, v] {
            if std::mem::take(&mut self.vert[a as usize].refused) {
                let r = self.refused.remove(&a).unwrap_or_default();
                fresh.extend(r.into_iter().filter(|&w| w != u && w != v && self.alive(w)));
            }
        }
        fresh.sort_unstable();
        fresh.dedup();
        let qv = self.vert[v as usize].quadric;
        let vu = &mut self.vert[u as usize];
        vu.pos = x;
        vu.quadric.add(&qv);
        vu.stamp += 1;
        let vv = &mut self.vert[v as usize];
        vv.alive = false;
        vv.stamp += 1;
        self.alive[v as usize] = false;
        let span_v = self.vert[v as usize].span;
        for i in 0..span_v.0[1] as usize {
            let t = self.vtris.of(span_v)[i];
            let tri = self.tris[t as usize];
            if tri.contains(&u) {
                self.tri_alive[t as usize] = false;
                for &w in &tri {
                    if w != v {
                        self.vtris.remove(&mut self.vert[w as usize].span, t);
                    }
                }
            } else {
                self.tris[t as usize] = tri.map(|w| if w == v { u } else { w });
                self.vtris.push(&mut self.vert[u as usize].span, t);
            }
        }
        self.vert[v as usize].span.0[1] = 0;
        for &w in &fresh {
            self.push(u, w);
        }
        self.fresh = fresh;
    }
}

/// Asks the CPU to bring the cache line at `p` in (a hint: nothing is read, no address faults).
#[inline]
fn prefetch(p: *const u8) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch has no effect on memory and never faults, whatever the address, and SSE,
    // which it needs, is part of every x86_64 CPU.
    unsafe {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        _mm_prefetch::<_MM_HINT_T0>(p as *const i8);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// Decimates a closed manifold `mesh` in place until at most `target_ratio` of its triangles remain
/// (1 or more: no size target) or the next collapse would exceed `max_error_mm` (quadric error,
/// mm; `None`: unbounded), whichever comes first. Stops early when no edge may collapse without
/// breaking topology.
pub fn decimate(mesh: &mut Mesh, target_ratio: f64, max_error_mm: Option<f64>) -> DecimationReport {
    let before = mesh.triangles.len();
    let target = if target_ratio >= 1.0 || !target_ratio.is_finite() {
        if max_error_mm.is_none() {
            return DecimationReport {
                triangles_before: before,
                triangles_after: before,
                collapses: 0,
                max_error_mm: 0.0,
            };
        }
        0
    } else {
        (target_ratio.max(0.0) * before as f64).round() as usize
    };
    let max_err2 = max_error_mm.map(|e| e * e).unwrap_or(f64::INFINITY);
    let order = spatial_order(&mesh.vertices, &mesh.triangles);
    // Positions in the new order too: the quadrics' set-up reads each one six times.
    let positions: Vec<[f64; 3]> = order.old_vertex.iter().map(|&o| mesh.vertices[o as usize]).collect();
    let mut d = Decimator::new(&positions, order.triangles);
    d.queue_all_edges();
    let mut live = before;
    let mut collapses = 0;
    let mut worst = 0.0f64;
    while live > target.max(4) {
        // The top is looked at in place; whatever it turns out to be, the next top's blocks are
        // prefetched as soon as it is known (the next look is most likely at it).
        let alive = &d.alive;
        let Some(key) = d.queue.peek(|e| {
            let (u, v, _) = queue::edge(e);
            alive[u as usize] && alive[v as usize]
        }) else {
            break;
        };
        let (u, v, stamps) = queue::edge(key);
        if !d.alive(u) || !d.alive(v) {
            d.queue.pop();
            d.prefetch_top();
            continue;
        }
        let (x, e) = d.placement(u, v);
        if d.stamps(u, v) != stamps {
            // Stale: re-queue at today's cost (in place of the top), unless that is still the
            // cheapest entry (the queue would hand it straight back).
            let entry = queue::entry(d.regularised(u, v, e), u, v, d.stamps(u, v));
            if !d.queue.would_lead(entry) {
                d.queue.replace_top(entry);
                d.prefetch_top();
                continue;
            }
        }
        // The link and flip tests walk u's and v's runs: ask for them before the pop's sift.
        d.prefetch_run(u);
        d.prefetch_run(v);
        d.queue.pop();
        d.prefetch_top();
        d.prefetch_triangles(u);
        d.prefetch_triangles(v);
        if e > max_err2 {
            break;
        }
        if !d.can_collapse(u, v, x) {
            for (a, b) in [(u, v), (v, u)] {
                d.refused.entry(a).or_default().push(b);
                d.vert[a as usize].refused = true;
            }
            d.prefetch_top_runs();
            continue;
        }
        d.collapse(u, v, x);
        d.prefetch_top_runs();
        worst = worst.max(e);
        collapses += 1;
        live -= 2;
    }
    // Back to the input's numbering: survivors in their input order, moved vertices in place.
    let mut triangles: Vec<(u32, [u32; 3])> = (d.tris.iter().zip(&d.tri_alive).enumerate())
        .filter(|(_, (_, a))| **a)
        .map(|(t, (tri, _))| (order.old_triangle[t], tri.map(|w| order.old_vertex[w as usize])))
        .collect();
    triangles.sort_unstable_by_key(|&(old, _)| old);
    for (new, w) in d.vert.iter().enumerate() {
        mesh.vertices[order.old_vertex[new] as usize] = w.pos;
    }
    mesh.triangles = triangles.into_iter().map(|(_, t)| t).collect();
    remove_unused_vertices(mesh);
    DecimationReport {
        triangles_before: before,
        triangles_after: mesh.triangles.len(),
        collapses,
        max_error_mm: worst.sqrt(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cleanup::topology;
    use crate::marching_cubes::marching_cubes;
    use crate::mesh::tests::unit_cube;
    use surgforge_ct::Volume;
    use surgforge_ct::volume::IDENTITY;

    fn blob() -> Mesh {
        let n = 24;
        let mut m = Volume::filled([n, n, n], IDENTITY, 0u8);
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let (x, y, z) = (i as f64 - 11.5, j as f64 - 11.5, k as f64 - 11.5);
                    let r = (x * x + y * y + z * z).sqrt();
                    let idx = m.index(i, j, k);
                    m.data[idx] = (r < 9.0 + 1.5 * (x * 0.7).sin()) as u8;
                }
            }
        }
        marching_cubes(&m, 0.0)
    }

    #[test]
    fn decimation_keeps_a_closed_manifold() {
        let mut m = blob();
        let v0 = m.signed_volume_mm3();
        let before = m.triangles.len();
        let r = decimate(&mut m, 0.1, None);
        let t = topology(&m);
        assert!(t.is_closed_manifold(), "{t:?}");
        assert_eq!(t.genus(), topology(&blob()).genus());
        assert!(m.triangles.len() as f64 <= 0.1 * before as f64 + 2.0, "{r:?}");
        assert!((m.signed_volume_mm3() / v0 - 1.0).abs() < 0.03);
    }

    #[test]
    fn deterministic_and_error_bounded() {
        let mut a = blob();
        let mut b = blob();
        decimate(&mut a, 0.2, None);
        decimate(&mut b, 0.2, None);
        assert_eq!(a, b);
        let mut c = blob();
        let r = decimate(&mut c, 0.0, Some(0.05));
        assert!(r.max_error_mm <= 0.05 && r.collapses > 0);
        assert!(topology(&c).is_closed_manifold());
    }

    #[test]
    fn incidence_grows_and_shrinks() {
        let (mut inc, mut span) = Incidence::new(3, &[[0, 1, 2]]);
        for t in 1..40 {
            inc.push(&mut span[0], t);
        }
        inc.remove(&mut span[0], 5);
        inc.remove(&mut span[2], 0);
        let mut run = inc.of(span[0]).to_vec();
        run.sort_unstable();
        assert_eq!(run, (0..40).filter(|&t| t != 5).collect::<Vec<u32>>());
        assert_eq!((inc.of(span[1]), span[2].0[1]), (&[0u32][..], 0));
    }

    /// The triangles as corner positions, in order.
    fn geometry(m: &Mesh) -> Vec<[[f64; 3]; 3]> {
        m.triangles.iter().map(|t| m.corners(t)).collect()
    }

    #[test]
    fn numbering_of_the_input_does_not_matter() {
        // The run happens in Z-curve order, so renumbering the input's vertices (triangles kept in
        // place) gives the same surface, mapped back to each input's own numbering.
        let m = blob();
        let n = m.vertices.len();
        let perm: Vec<u32> = (0..n as u32).map(|i| (i * 7919 + 13) % n as u32).collect();
        assert!(!n.is_multiple_of(7919)); // 7919 is prime: a bijection
        let mut renumbered = Mesh { vertices: vec![[0.0; 3]; n], triangles: Vec::new() };
        for (old, &new) in perm.iter().enumerate() {
            renumbered.vertices[new as usize] = m.vertices[old];
        }
        renumbered.triangles = m.triangles.iter().map(|t| t.map(|v| perm[v as usize])).collect();
        let (mut a, mut b) = (m.clone(), renumbered);
        let (ra, rb) = (decimate(&mut a, 0.15, None), decimate(&mut b, 0.15, None));
        assert_eq!(ra, rb);
        assert_eq!(geometry(&a), geometry(&b));
        assert!(topology(&a).is_closed_manifold());
        // Without collapses the round trip through the renumbering gives the input back.
        let mut same = m.clone();
        decimate(&mut same, 0.999_999, None);
        assert_eq!(same, m);
    }

    #[test]
    fn cube_stops_before_folding() {
        let mut m = unit_cube();
        decimate(&mut m, 0.0, None);
        let t = topology(&m);
        assert!(t.is_closed_manifold(), "{t:?}");
        assert!(m.triangles.len() >= 4);
    }
}
