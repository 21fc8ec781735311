//! The engine's priority queues of vertices keyed by collapse cost: an indexed min-heap in exact cost
//! order, and [`Buckets`], the same order for a coarse key (the cost's high bits) as a bucket queue of
//! bitsets, which needs no sift at all; [`Queue`] is either.
//!
//! The heap:
//! Each vertex is in the heap at most once, so a changed cost is an in-place sift instead of a new entry
//! (no stale entries to skip, and the heap never grows past the vertex count). The key packs the cost's
//! f32 bits above the vertex id: for non-negative floats the bit pattern orders like the value, and the
//! id breaks ties, so the order is total and deterministic and one `u64` compare does it. Where each
//! vertex sits in the heap is kept by the caller ([`Slots`]); the engine keeps it in a dense array of its
//! own, since every sift step writes the position of another, unrelated vertex.

/// Heap position of a vertex that is not in the heap.
pub const NONE: u32 = u32::MAX;
const ARITY: usize = 4;

/// Where each vertex is in the heap ([`NONE`] when absent).
pub trait Slots {
    fn get(&self, v: u32) -> u32;
    fn put(&mut self, v: u32, at: u32);
}

impl Slots for Vec<u32> {
    #[inline]
    fn get(&self, v: u32) -> u32 {
        self[v as usize]
    }
    #[inline]
    fn put(&mut self, v: u32, at: u32) {
        self[v as usize] = at;
    }
}

/// The heap (module docs).
pub struct Heap {
    keys: Vec<u64>,
    /// Low cost bits dropped from the key (0: exact order).
    shift: u32,
}

/// The heap key of a cost: NaN and negative costs sort as +inf and 0.
#[inline]
pub fn cost_bits(cost: f64) -> u32 {
    let c = cost as f32;
    if c.is_nan() {
        f32::INFINITY.to_bits()
    } else if c <= 0.0 {
        0
    } else {
        c.to_bits()
    }
}

impl Heap {
    /// An empty heap for up to `n` vertices.
    pub fn new(n: usize) -> Heap {
        Heap {
            keys: Vec::with_capacity(n),
            shift: 0,
        }
    }

    /// Number of vertices in the heap.
    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// Insert `v` or change its cost.
    pub fn set<S: Slots>(&mut self, pos: &mut S, v: u32, cost: f64) {
        let key = (((cost_bits(cost) >> self.shift) as u64) << 32) | v as u64;
        let p = pos.get(v);
        if p == NONE {
            let i = self.keys.len();
            self.keys.push(key);
            pos.put(v, i as u32);
            self.up(pos, i);
        } else {
            let i = p as usize;
            let old = self.keys[i];
            self.keys[i] = key;
            if key < old {
                self.up(pos, i);
            } else {
                self.down(pos, i);
            }
        }
    }

    /// Change the key resolution to `shift` dropped bits (the key keeps the cost's f32 bits above it;
    /// ties within a key go by vertex id) and rebuild the heap with `cost(v)` per entry.
    #[cfg(test)]
    pub fn rekey<S: Slots>(&mut self, pos: &mut S, shift: u32, cost: impl Fn(u32) -> f64) {
        self.shift = shift;
        for k in self.keys.iter_mut() {
            let v = *k as u32;
            *k = (((cost_bits(cost(v)) >> shift) as u64) << 32) | v as u64;
        }
        let n = self.keys.len();
        for (i, &k) in self.keys.iter().enumerate() {
            pos.put(k as u32, i as u32);
        }
        if n > 1 {
            for i in (0..=(n - 2) / ARITY).rev() {
                self.down(pos, i);
            }
        }
    }

    /// Remove `v` if present.
    pub fn remove<S: Slots>(&mut self, pos: &mut S, v: u32) {
        let p = pos.get(v);
        if p == NONE {
            return;
        }
        let i = p as usize;
        pos.put(v, NONE);
        let last = self.keys.pop().unwrap_or(0);
        if i < self.keys.len() {
            let old = self.keys[i];
            self.keys[i] = last;
            pos.put(last as u32, i as u32);
            if last < old {
                self.up(pos, i);
            } else {
                self.down(pos, i);
            }
        }
    }

    /// The vertex of least cost and that cost's f32 value, without removing it.
    #[inline]
    pub fn peek(&self) -> Option<(u32, f32)> {
        self.keys.first().map(|&k| (k as u32, f32::from_bits((k >> 32) as u32)))
    }

    fn up<S: Slots>(&mut self, pos: &mut S, mut i: usize) {
        let key = self.keys[i];
        while i > 0 {
            let parent = (i - 1) / ARITY;
            let pk = self.keys[parent];
            if pk <= key {
                break;
            }
            self.keys[i] = pk;
            pos.put(pk as u32, i as u32);
            i = parent;
        }
        self.keys[i] = key;
        pos.put(key as u32, i as u32);
    }

    fn down<S: Slots>(&mut self, pos: &mut S, mut i: usize) {
        let n = self.keys.len();
        let key = self.keys[i];
        loop {
            let first = i * ARITY + 1;
            if first >= n {
                break;
            }
            let end = (first + ARITY).min(n);
            let mut best = first;
            let mut bk = self.keys[first];
            for c in first + 1..end {
                let ck = self.keys[c];
                if ck < bk {
                    best = c;
                    bk = ck;
                }
            }
            if bk >= key {
                break;
            }
            self.keys[i] = bk;
            pos.put(bk as u32, i as u32);
            i = best;
        }
        self.keys[i] = key;
        pos.put(key as u32, i as u32);
    }
}

/// Bucket of a vertex that is in no bucket.
const NO_BUCKET: u16 = u16::MAX;

/// The order of [`Heap`] with `shift > 0`, as a bucket queue: one bucket per key value (the cost's f32
/// bits above `shift`), holding its vertices as a bitset over ids, so the least key is the lowest
/// non-empty bucket's lowest set bit. Insertion and removal are one bit each instead of a sift through
/// the heap's random positions; finding the least id scans a summary level (one bit per 64 ids) from a
/// hint that only inserts lower. Same order, ties included, as a heap with the same shift.
pub struct Buckets {
    shift: u32,
    words: usize,
    buckets: Vec<Bucket>,
    /// Lowest bucket that may be non-empty.
    low: usize,
    /// Bucket of each vertex ([`NO_BUCKET`] when absent).
    of: Vec<u16>,
}

#[derive(Default)]
struct Bucket {
    bits: Vec<u64>,
    /// Bit `w` set when `bits[w]` is non-zero.
    summary: Vec<u64>,
    count: usize,
    /// Lowest summary word that may be non-zero.
    low: usize,
}

impl Buckets {
    /// An empty queue for vertex ids below `n`, with keys of `32 - shift` bits (`shift` at least 17, so
    /// there are at most 2^15 buckets).
    pub fn new(n: usize, shift: u32) -> Buckets {
        Buckets {
            shift: shift.max(17),
            words: n.div_ceil(64),
            buckets: Vec::new(),
            low: 0,
            of: vec![NO_BUCKET; n],
        }
    }

    #[inline]
    pub fn contains(&self, v: u32) -> bool {
        self.of[v as usize] != NO_BUCKET
    }

    /// Insert `v` or change its cost.
    #[inline]
    pub fn set(&mut self, v: u32, cost: f64) {
        let b = (cost_bits(cost) >> self.shift) as usize;
        let old = self.of[v as usize];
        if old as usize == b {
            return;
        }
        if old != NO_BUCKET {
            self.clear(v, old as usize);
        }
        if b >= self.buckets.len() {
            self.buckets.resize_with(b + 1, Bucket::default);
        }
        let words = self.words;
        let k = &mut self.buckets[b];
        if k.bits.is_empty() {
            k.bits = vec![0; words];
            k.summary = vec![0; words.div_ceil(64)];
        }
        let w = v as usize / 64;
        k.bits[w] |= 1 << (v % 64);
        k.summary[w / 64] |= 1 << (w % 64);
        k.count += 1;
        k.low = k.low.min(w / 64);
        self.low = self.low.min(b);
        self.of[v as usize] = b as u16;
    }

    /// Remove `v` if present.
    #[inline]
    pub fn remove(&mut self, v: u32) {
        let old = self.of[v as usize];
        if old != NO_BUCKET {
            self.clear(v, old as usize);
            self.of[v as usize] = NO_BUCKET;
        }
    }

    #[inline]
    fn clear(&mut self, v: u32, b: usize) {
        let k = &mut self.buckets[b];
        let w = v as usize / 64;
        k.bits[w] &= !(1 << (v % 64));
        if k.bits[w] == 0 {
            k.summary[w / 64] &= !(1 << (w % 64));
        }
        k.count -= 1;
    }

    /// The vertex of least key (lowest bucket, then lowest id), without removing it.
    #[inline]
    pub fn peek(&mut self) -> Option<u32> {
        while self.low < self.buckets.len() && self.buckets[self.low].count == 0 {
            self.low += 1;
        }
        let k = self.buckets.get_mut(self.low)?;
        while k.low < k.summary.len() {
            let s = k.summary[k.low];
            if s != 0 {
                let w = k.low * 64 + s.trailing_zeros() as usize;
                return Some((w * 64) as u32 + k.bits[w].trailing_zeros());
            }
            k.low += 1;
        }
        None
    }

    /// Change the key resolution and re-file every vertex by `cost(v)`.
    pub fn rekey(&mut self, shift: u32, cost: impl Fn(u32) -> f64) {
        if shift.max(17) == self.shift {
            return;
        }
        let members: Vec<u32> = (0..self.of.len() as u32).filter(|&v| self.contains(v)).collect();
        self.buckets.clear();
        self.low = 0;
        self.of.iter_mut().for_each(|b| *b = NO_BUCKET);
        self.shift = shift.max(17);
        for v in members {
            self.set(v, cost(v));
        }
    }
}

/// The engine's queue: an indexed heap in exact cost order, or buckets for a coarse key.
pub enum Queue {
    Exact { heap: Heap, pos: Vec<u32> },
    Buckets(Buckets),
}

impl Queue {
    /// A queue for `n` vertices whose keys drop `shift` low cost bits (0: exact, a heap).
    pub fn new(n: usize, shift: u32) -> Queue {
        if shift == 0 {
            Queue::Exact {
                heap: Heap::new(n),
                pos: vec![NONE; n],
            }
        } else {
            Queue::Buckets(Buckets::new(n, shift))
        }
    }

    #[inline]
    pub fn contains(&self, v: u32) -> bool {
        match self {
            Queue::Exact { pos, .. } => pos[v as usize] != NONE,
            Queue::Buckets(b) => b.contains(v),
        }
    }

    #[inline]
    pub fn set(&mut self, v: u32, cost: f64) {
        match self {
            Queue::Exact { heap, pos } => heap.set(pos, v, cost),
            Queue::Buckets(b) => b.set(v, cost),
        }
    }

    #[inline]
    pub fn remove(&mut self, v: u32) {
        match self {
            Queue::Exact { heap, pos } => heap.remove(pos, v),
            Queue::Buckets(b) => b.remove(v),
        }
    }

    #[inline]
    pub fn peek(&mut self) -> Option<u32> {
        match self {
            Queue::Exact { heap, .. } => heap.peek().map(|x| x.0),
            Queue::Buckets(b) => b.peek(),
        }
    }

    /// Change the key resolution of a bucket queue; shift 0 turns it into the exact heap, with the same
    /// vertices (an exact queue stays exact and as it is).
    pub fn rekey(&mut self, shift: u32, cost: impl Fn(u32) -> f64) {
        match self {
            Queue::Buckets(b) if shift == 0 => {
                let n = b.of.len();
                let mut heap = Heap::new(n);
                let mut pos = vec![NONE; n];
                for v in 0..n as u32 {
                    if b.contains(v) {
                        heap.set(&mut pos, v, cost(v));
                    }
                }
                *self = Queue::Exact { heap, pos };
            }
            Queue::Buckets(b) => b.rekey(shift, cost),
            Queue::Exact { .. } => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_bucket_queue_rekeyed_to_shift_0_is_the_exact_heap_with_the_same_vertices() {
        let cost = |v: u32| [3.0, 1.0, 2.0, 1.5, 0.25, 9.0][v as usize];
        let mut q = Queue::new(6, 25);
        for v in [0, 1, 2, 3, 5] {
            q.set(v, cost(v));
        }
        q.remove(5);
        q.rekey(0, cost);
        assert!(matches!(q, Queue::Exact { .. }));
        assert!(!q.contains(4) && !q.contains(5) && q.contains(3));
        q.set(4, cost(4));
        let mut order = vec![];
        while let Some(v) = q.peek() {
            order.push(v);
            q.remove(v);
        }
        // Exact cost order now: 1.0 and 1.5 are one bucket of the coarse key, yet 1 comes before 3.
        assert_eq!(order, vec![4, 1, 3, 2, 0]);
    }

    #[test]
    fn orders_by_cost_then_id() {
        let mut h = Heap::new(6);
        let mut p = vec![NONE; 6];
        h.set(&mut p, 3, 2.0);
        h.set(&mut p, 1, 1.0);
        h.set(&mut p, 5, 1.0);
        h.set(&mut p, 0, f64::NAN);
        h.set(&mut p, 2, -1.0);
        h.set(&mut p, 4, 0.5);
        h.set(&mut p, 4, 7.0);
        let mut order = vec![];
        while let Some((v, _)) = h.peek() {
            order.push(v);
            h.remove(&mut p, v);
        }
        assert_eq!(order, vec![2, 1, 5, 3, 4, 0]);
    }

    proptest! {
        #[test]
        fn matches_a_sorted_model(ops in proptest::collection::vec((0u32..40, 0u32..1000, any::<bool>()), 0..300)) {
            let mut h = Heap::new(40);
            let mut p = vec![NONE; 40];
            let mut model: Vec<Option<u32>> = vec![None; 40];
            for (v, c, del) in ops {
                if del {
                    h.remove(&mut p, v);
                    model[v as usize] = None;
                } else {
                    h.set(&mut p, v, c as f64);
                    model[v as usize] = Some(c);
                }
                let best = model
                    .iter()
                    .enumerate()
                    .filter_map(|(i, c)| c.map(|c| (c, i as u32)))
                    .min();
                prop_assert_eq!(h.peek().map(|(v, _)| v), best.map(|b| b.1));
                prop_assert_eq!(h.len(), model.iter().filter(|c| c.is_some()).count());
            }
        }

        #[test]
        fn buckets_order_as_a_shifted_heap(
            ops in proptest::collection::vec((0u32..300, 0u32..64, any::<bool>()), 0..400),
            shift in 17u32..26,
        ) {
            let mut h = Heap::new(300);
            let mut p = vec![NONE; 300];
            let mut q = Queue::new(300, shift);
            let mut costs = vec![0.0f64; 300];
            h.rekey(&mut p, shift, |_| 0.0);
            for (v, c, del) in ops {
                // Costs over many binades, so that buckets differ.
                let cost = 1e-9 * 1.7f64.powi(c as i32);
                if del {
                    h.remove(&mut p, v);
                    q.remove(v);
                } else {
                    h.set(&mut p, v, cost);
                    q.set(v, cost);
                    costs[v as usize] = cost;
                }
                prop_assert_eq!(h.peek().map(|(v, _)| v), q.peek());
                prop_assert_eq!(p[v as usize] != NONE, q.contains(v));
            }
            h.rekey(&mut p, 23, |v| costs[v as usize]);
            q.rekey(23, |v| costs[v as usize]);
            while let Some((v, _)) = h.peek() {
                prop_assert_eq!(Some(v), q.peek());
                h.remove(&mut p, v);
                q.remove(v);
            }
            prop_assert_eq!(q.peek(), None);
        }
    }
}
