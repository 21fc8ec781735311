//! An indexed min-heap of vertices keyed by collapse cost.
//!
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
        }
    }

    /// Number of vertices in the heap.
    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// Insert `v` or change its cost.
    pub fn set<S: Slots>(&mut self, pos: &mut S, v: u32, cost: f64) {
        let key = ((cost_bits(cost) as u64) << 32) | v as u64;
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

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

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
    }
}
