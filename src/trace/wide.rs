//! The 8-wide BVH the CPU traverses: eight child boxes per node in structure-of-arrays layout, tested
//! against one ray in a few vector instructions (AVX where the CPU has it, two SSE halves elsewhere),
//! with the hit children visited nearest first and popped entries culled by the current hit distance.
//! This is the layout of Embree's BVH8 (Wald, Woop, Benthin, Johnson, Ernst, "Embree: A Kernel Framework
//! for Efficient CPU Ray Tracing", SIGGRAPH 2014) and of tinybvh's `BVH8_CPU`; the tree is the
//! SAH-optimal collapse of a binary BVH ([`Collapse`], after Ylitie, Karras and Laine 2017), with leaves
//! of up to [`LEAF_MAX`] primitives in blocks of four. The children a ray will visit later are
//! prefetched when they are pushed ([`prefetch`]), and a large tree's nodes are on huge pages
//! ([`super::pages`]), as are a mesh BVH's triangle blocks.
//!
//! Why not obvhs's CWBVH (Ylitie, Karras, Laine 2017), which the tracer used before: its child boxes are
//! quantised to bytes (each node test decodes 48 of them) and its traversal, made for GPUs, orders
//! children by ray octant and never culls a popped group by the distance of a hit found since: on this
//! CPU it ran at 0.36-0.50x Embree (tools/bench_trace.sh).
//!
//! Every path computes each lane with the same IEEE operations in the same order (no fused multiply-add),
//! so the AVX and the baseline traversal visit the same nodes in the same order and return the same hits.

use glam::Vec4;
use obvhs::aabb::Aabb;
use obvhs::bvh2::Bvh2;
use std::mem::MaybeUninit;

use super::pages::Paged;

/// Most primitives in a leaf.
pub(crate) const LEAF_MAX: u32 = 8;

/// SAH costs of a node test and of a leaf block's test (four primitives at once, one 4-wide pass), which
/// the collapse ([`Collapse`]) weighs. Measured on the dragon (tools/bench_trace.sh, incoherent rays
/// against Embree in the same runs): a block at 0.5 of a node gave 0.73-0.80x Embree on closest hits and
/// 0.74-0.75x on any hit, at 1.0 0.69-0.73x and 0.70-0.73x (33,189 nodes of 7.1 children and leaves of
/// 4.3 triangles, against 43,404 of 6.4 and 3.8); the node test loads 224 bytes, the block test 160.
const NODE_COST: f32 = 1.0;
const BLOCK_COST: f32 = 0.5;

/// Deepest wide tree (root = 1) the traversal stack holds: each level pushes at most seven entries.
pub(crate) const MAX_DEPTH: u32 = 30;
const STACK: usize = 7 * MAX_DEPTH as usize + 1;

/// A child reference: a node index, or with [`LEAF`] set a leaf of `count - 1` in bits 28-30 and its first
/// primitive in bits 0-27.
const LEAF: u32 = 1 << 31;
const FIRST_BITS: u32 = 28;
/// Primitives a wide BVH can hold (leaf references address them in 28 bits).
pub(crate) const MAX_PRIMITIVES: usize = 1 << FIRST_BITS;

#[inline(always)]
fn leaf_ref(first: u32, count: u32) -> u32 {
    LEAF | ((count - 1) << FIRST_BITS) | first
}

/// One node: `b[0..3]` are the children's lower x, y, z bounds, `b[3..6]` the upper ones, one lane per
/// child. An empty slot has lower bounds `+inf` and upper bounds `-inf`, which no ray enters.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(32))]
pub(crate) struct Node8 {
    b: [[f32; 8]; 6],
    child: [u32; 8],
}

impl Node8 {
    const EMPTY: Node8 = Node8 {
        b: [
            [f32::INFINITY; 8],
            [f32::INFINITY; 8],
            [f32::INFINITY; 8],
            [f32::NEG_INFINITY; 8],
            [f32::NEG_INFINITY; 8],
            [f32::NEG_INFINITY; 8],
        ],
        child: [0; 8],
    };

    fn set(&mut self, slot: usize, lo: [f32; 3], hi: [f32; 3], child: u32) {
        for a in 0..3 {
            self.b[a][slot] = lo[a];
            self.b[3 + a][slot] = hi[a];
        }
        self.child[slot] = child;
    }
}

/// A wide BVH: its nodes and the order of the primitives its leaves address.
#[derive(Debug, Default)]
pub(crate) struct Wide {
    /// On huge pages when large ([`Paged`]).
    pub nodes: Paged<Node8>,
    /// The root's reference (a leaf when the tree has at most [`LEAF_MAX`] primitives); unused when
    /// `order` is empty.
    pub root: u32,
    /// Leaf slot -> primitive index given to the builder (a caller that lays its primitives out in this
    /// order may drop it).
    pub order: Vec<u32>,
    /// Primitives in the leaves.
    pub count: u32,
}

impl Wide {
    /// Collapse a binary BVH (any leaf sizes up to [`LEAF_MAX`]; obvhs's layout, siblings side by side).
    /// `pad` widens every child box by that fraction of its largest coordinate magnitude plus its extent
    /// (0 for boxes that contain their primitives exactly). `None` when the wide tree would be deeper
    /// than [`MAX_DEPTH`] or hold more than [`MAX_PRIMITIVES`].
    pub(crate) fn from_bvh2(bvh: &Bvh2, pad: f32) -> Option<Wide> {
        let nodes2 = &bvh.nodes;
        if nodes2.is_empty() || bvh.primitive_indices.is_empty() {
            return Some(Wide::default());
        }
        if bvh.primitive_indices.len() > MAX_PRIMITIVES {
            return None;
        }
        let plan = Collapse::of(bvh)?;
        let mut nodes = Vec::new();
        let mut w = Wide {
            nodes: Paged::default(),
            root: 0,
            order: Vec::with_capacity(bvh.primitive_indices.len()),
            count: bvh.primitive_indices.len() as u32,
        };
        let mut collect = Vec::new();
        let mut emit_leaf = |w: &mut Wide, i: usize| -> Option<u32> {
            let first = w.order.len() as u32;
            collect.clear();
            collect.push(i);
            while let Some(j) = collect.pop() {
                let n = nodes2.get(j)?;
                if n.is_leaf() {
                    let s = n.first_index as usize;
                    w.order
                        .extend_from_slice(bvh.primitive_indices.get(s..s + n.prim_count as usize)?);
                } else {
                    let c = n.first_index as usize;
                    collect.push(c + 1);
                    collect.push(c);
                }
            }
            let count = w.order.len() as u32 - first;
            (1..=LEAF_MAX).contains(&count).then(|| leaf_ref(first, count))
        };
        if plan.is_leaf(0) {
            w.root = emit_leaf(&mut w, 0)?;
            return Some(w);
        }
        nodes.push(Node8::EMPTY);
        // (binary node, its wide node, depth of that wide node)
        let mut todo = vec![(0usize, 0usize, 1u32)];
        let mut open: Vec<usize> = Vec::with_capacity(WIDTH);
        let mut scratch = Vec::with_capacity(2 * WIDTH);
        while let Some((bi, wi, depth)) = todo.pop() {
            if depth > MAX_DEPTH {
                return None;
            }
            plan.children(bvh, bi, &mut open, &mut scratch);
            for (slot, &j) in open.iter().enumerate() {
                let n = nodes2.get(j)?;
                let child = if plan.is_leaf(j) {
                    emit_leaf(&mut w, j)?
                } else {
                    let k = nodes.len();
                    nodes.push(Node8::EMPTY);
                    todo.push((j, k, depth + 1));
                    k as u32
                };
                let (lo, hi) = padded(n.aabb(), pad);
                nodes[wi].set(slot, lo, hi, child);
            }
        }
        w.nodes = Paged::from_vec(nodes);
        Some(w)
    }

    /// Give every leaf a new `first`: `f(first, count)` for each leaf, root first, then node by node and
    /// slot by slot. (The BVH of a mesh numbers its leaves by their triangle blocks.)
    pub(crate) fn relabel_leaves(&mut self, mut f: impl FnMut(u32, u32) -> u32) {
        let mask = (1 << FIRST_BITS) - 1;
        let mut relabel = |r: u32| {
            let count = ((r >> FIRST_BITS) & 7) + 1;
            leaf_ref(f(r & mask, count) & mask, count)
        };
        if self.count == 0 {
            return;
        }
        if self.root & LEAF != 0 {
            self.root = relabel(self.root);
            return;
        }
        for n in self.nodes.iter_mut() {
            for slot in 0..8 {
                // Empty slots hold 0, which is not a leaf.
                if n.child[slot] & LEAF != 0 {
                    n.child[slot] = relabel(n.child[slot]);
                }
            }
        }
    }

    pub(crate) fn memory_bytes(&self) -> u64 {
        self.nodes.memory_bytes() + (self.order.capacity() * 4) as u64
    }

    /// Depth (root = 1; 0 when empty).
    #[cfg(test)]
    pub(crate) fn depth(&self) -> u32 {
        if self.count == 0 {
            return 0;
        }
        if self.root & LEAF != 0 {
            return 1;
        }
        let mut max = 0;
        let mut stack = vec![(0usize, 1u32)];
        while let Some((i, d)) = stack.pop() {
            max = max.max(d);
            for (slot, &c) in self.nodes[i].child.iter().enumerate() {
                if c & LEAF == 0 && self.nodes[i].b[0][slot] != f32::INFINITY {
                    stack.push((c as usize, d + 1));
                }
            }
        }
        max
    }
}

/// `lo - p`, `hi + p` with `p = pad (max |coordinate| + extent)` per axis.
fn padded(b: &Aabb, pad: f32) -> ([f32; 3], [f32; 3]) {
    let (lo, hi) = (b.min, b.max);
    let p = (lo.abs().max(hi.abs()) + (hi - lo)) * pad;
    ((lo - p).into(), (hi + p).into())
}

/// Slots of a wide node.
const WIDTH: usize = 8;

/// The SAH-optimal collapse of a binary BVH into the wide tree (Ylitie, Karras, Laine, "Efficient
/// Incoherent Ray Traversal on GPUs Through Compressed Wide BVHs", HPG 2017, section 4.1), by dynamic
/// programming bottom up: `cost[n][i - 1]` is the least SAH cost of the subtree of binary node `n`
/// standing in at most `i` slots of a wide node, as one leaf (at most [`LEAF_MAX`] primitives, area
/// times blocks), as one wide node (area times [`NODE_COST`] plus its children in eight slots), or for
/// `i > 1` as its two children sharing the `i` slots. Opening the child of largest area until a node has
/// eight (what the greedy collapse did, and Embree's wide builders do) fills the nodes near the leaves
/// poorly: on the dragon its nodes had 4.4 children of 8 against Embree's 5.1, and incoherent rays wait on
/// the memory of each node they enter.
struct Collapse {
    cost: Vec<[f32; WIDTH]>,
    /// Per node and slot count `i`: [`Self::LEAF`] (for `i = 1`: a leaf), `0` (for `i > 1`: as in `i - 1`
    /// slots), or `k` in `1..8`: the left child takes `k` slots and the right the rest (of eight for `i
    /// = 1`, a wide node; of `i` otherwise).
    split: Vec<[u8; WIDTH]>,
}

impl Collapse {
    const LEAF: u8 = u8::MAX;

    /// `None` for a malformed tree (a child index out of range, a binary leaf of more than [`LEAF_MAX`]
    /// primitives, or a cycle: more visits than nodes).
    fn of(bvh: &Bvh2) -> Option<Collapse> {
        let n = bvh.nodes.len();
        let mut count = vec![0u32; n];
        let mut c = Collapse {
            cost: vec![[0.0; WIDTH]; n],
            split: vec![[0; WIDTH]; n],
        };
        let blocks = |k: u32| k.div_ceil(4) as f32;
        // Post order without recursion: (node, children done).
        let mut stack = vec![(0usize, false)];
        let mut visits = 0usize;
        while let Some((i, done)) = stack.pop() {
            visits += 1;
            if visits > 2 * n {
                return None;
            }
            let node = bvh.nodes.get(i)?;
            let area = node.aabb().half_area();
            if node.is_leaf() {
                if node.prim_count > LEAF_MAX {
                    return None;
                }
                count[i] = node.prim_count;
                c.cost[i] = [area * BLOCK_COST * blocks(node.prim_count); WIDTH];
                c.split[i][0] = Self::LEAF;
                continue;
            }
            let (l, r) = (node.first_index as usize, node.first_index as usize + 1);
            if r >= n {
                return None;
            }
            if !done {
                stack.push((i, true));
                stack.push((l, false));
                stack.push((r, false));
                continue;
            }
            count[i] = count[l] + count[r];
            // The two children in `slots` slots: the best share of them, and its cost.
            let (cl, cr) = (c.cost[l], c.cost[r]);
            // (Starting from `k = 1`, so that a share is named even if every cost overflowed.)
            let share = |slots: usize| {
                (2..slots)
                    .map(|k| (cl[k - 1] + cr[slots - k - 1], k))
                    .fold((cl[0] + cr[slots - 2], 1), |b, x| if x.0 < b.0 { x } else { b })
            };
            let (inner, k8) = share(WIDTH);
            let as_node = area * NODE_COST + inner;
            let as_leaf = if count[i] <= LEAF_MAX {
                area * BLOCK_COST * blocks(count[i])
            } else {
                f32::INFINITY
            };
            let (cost, split) = (&mut c.cost[i], &mut c.split[i]);
            if count[i] <= LEAF_MAX && as_leaf <= as_node {
                (cost[0], split[0]) = (as_leaf, Self::LEAF);
            } else {
                (cost[0], split[0]) = (as_node, k8 as u8);
            }
            for slots in 2..=WIDTH {
                let (d, k) = share(slots);
                if d < cost[slots - 2] {
                    (cost[slots - 1], split[slots - 1]) = (d, k as u8);
                } else {
                    (cost[slots - 1], split[slots - 1]) = (cost[slots - 2], 0);
                }
            }
        }
        Some(c)
    }

    fn is_leaf(&self, i: usize) -> bool {
        self.split[i][0] == Self::LEAF
    }

    /// The binary nodes that become the children of the wide node made of binary node `i` (not a leaf),
    /// left to right.
    fn children(&self, bvh: &Bvh2, i: usize, out: &mut Vec<usize>, stack: &mut Vec<(usize, usize)>) {
        out.clear();
        stack.clear();
        let (l, k) = (bvh.nodes[i].first_index as usize, self.split[i][0] as usize);
        stack.push((l + 1, WIDTH - k));
        stack.push((l, k));
        while let Some((m, slots)) = stack.pop() {
            if slots == 1 {
                out.push(m);
                continue;
            }
            match self.split[m][slots - 1] as usize {
                0 => stack.push((m, slots - 1)),
                k => {
                    let l = bvh.nodes[m].first_index as usize;
                    stack.push((l + 1, slots - k));
                    stack.push((l, k));
                }
            }
        }
    }
}

/// A ray as the node test reads it.
#[derive(Clone, Copy, Debug)]
pub(crate) struct NodeRay {
    org: [f32; 3],
    /// `1 / dir` per axis: infinite for a zero component (see [`node_hits_baseline`] for why that is safe).
    inv: [f32; 3],
    /// Rows of [`Node8::b`] holding each axis's near and far bounds for this ray's direction.
    near: [usize; 3],
    far: [usize; 3],
    pub tmin: f32,
}

impl NodeRay {
    /// `1 / dir` per axis.
    pub(crate) fn inv(&self) -> [f32; 3] {
        self.inv
    }

    pub(crate) fn new(org: [f32; 3], dir: [f32; 3], tmin: f32) -> NodeRay {
        let inv = dir.map(|d| 1.0 / d);
        let neg = inv.map(|i| i.is_sign_negative());
        NodeRay {
            org,
            inv,
            near: [0, 1, 2].map(|a| a + 3 * neg[a] as usize),
            far: [0, 1, 2].map(|a| a + 3 * !neg[a] as usize),
            tmin,
        }
    }
}

/// `1 + 2 gamma_3` (pbrt-v4, section 6.8.2): widens a box's exit distance past its rounding error.
const ROBUST_BOX: f32 = 1.0 + 2.0 * (3.0 * f32::EPSILON * 0.5) / (1.0 - 3.0 * f32::EPSILON * 0.5);

/// The children a ray enters within `[tmin, tmax]` (bit per slot) and their entry distances.
///
/// A zero direction component has an infinite reciprocal, so a slab the origin lies outside gives
/// `+-inf` (entered never or always, as it should), and one whose bound equals the origin's coordinate
/// gives `0 * inf = NaN`. Each distance is folded in as the first operand of `max`/`min`, which return
/// the second operand when the first is NaN (SSE and AVX semantics, and `f32::max`'s), so a NaN leaves
/// that slab unconstrained: conservative, and never a NaN in the result.
#[inline(always)]
fn node_hits_baseline(node: &Node8, r: &NodeRay, tmax: f32) -> (u32, [f32; 8]) {
    let mut mask = 0;
    let mut tn_out = [0.0; 8];
    for h in 0..2 {
        let row = |i: usize| Vec4::from_slice(&node.b[i][4 * h..4 * h + 4]);
        let mut tn = Vec4::splat(r.tmin);
        let mut tf = Vec4::splat(tmax);
        for a in 0..3 {
            let (o, i) = (Vec4::splat(r.org[a]), Vec4::splat(r.inv[a]));
            tn = ((row(r.near[a]) - o) * i).max(tn);
            tf = ((row(r.far[a]) - o) * i).min(tf);
        }
        tf *= ROBUST_BOX;
        mask |= tn.cmple(tf).bitmask() << (4 * h);
        tn.write_to_slice(&mut tn_out[4 * h..4 * h + 4]);
    }
    (mask, tn_out)
}

/// [`node_hits_baseline`] in one AVX register: the same operations per lane in the same order.
///
/// Not itself compiled for AVX but always inlined, so that inside [`run_avx`] (which is) its intrinsics
/// inline too: a `#[target_feature]` function can only be an inlining hint, and one not inlined costs a
/// call per node.
///
/// # Safety
/// The CPU must have AVX.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn node_hits_avx(node: &Node8, r: &NodeRay, tmax: f32) -> (u32, [f32; 8]) {
    use std::arch::x86_64::*;
    // SAFETY (loads): `Node8` is 32-byte aligned and each row is 32 bytes at a multiple of 32.
    let row = |i: usize| _mm256_load_ps(node.b[i].as_ptr());
    let mut tn = _mm256_set1_ps(r.tmin);
    let mut tf = _mm256_set1_ps(tmax);
    for a in 0..3 {
        let (o, i) = (_mm256_set1_ps(r.org[a]), _mm256_set1_ps(r.inv[a]));
        tn = _mm256_max_ps(_mm256_mul_ps(_mm256_sub_ps(row(r.near[a]), o), i), tn);
        tf = _mm256_min_ps(_mm256_mul_ps(_mm256_sub_ps(row(r.far[a]), o), i), tf);
    }
    tf = _mm256_mul_ps(tf, _mm256_set1_ps(ROBUST_BOX));
    let mask = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(tn, tf)) as u32;
    let mut out = [0.0f32; 8];
    _mm256_storeu_ps(out.as_mut_ptr(), tn);
    (mask, out)
}

/// Which node test a traversal uses; chosen once per query.
pub(crate) trait NodeTest {
    fn hits(node: &Node8, r: &NodeRay, tmax: f32) -> (u32, [f32; 8]);
}

/// SSE halves (x86-64's baseline), or glam's scalar or NEON code elsewhere.
pub(crate) struct Baseline;

impl NodeTest for Baseline {
    #[inline(always)]
    fn hits(node: &Node8, r: &NodeRay, tmax: f32) -> (u32, [f32; 8]) {
        node_hits_baseline(node, r, tmax)
    }
}

/// AVX; only used inside [`run_avx`] (compiled for AVX, called when the CPU has it).
#[cfg(target_arch = "x86_64")]
pub(crate) struct Avx;

#[cfg(target_arch = "x86_64")]
impl NodeTest for Avx {
    #[inline(always)]
    fn hits(node: &Node8, r: &NodeRay, tmax: f32) -> (u32, [f32; 8]) {
        // SAFETY: `Avx` is only used by `run_avx`, which `with_node_test` calls when the CPU has AVX.
        unsafe { node_hits_avx(node, r, tmax) }
    }
}

/// Whether this CPU has AVX (and the OS saves its registers); detected once.
#[cfg(target_arch = "x86_64")]
pub(crate) fn has_avx() -> bool {
    std::arch::is_x86_feature_detected!("avx")
}

/// The node tests a CPU can run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Isa {
    Baseline,
    Avx,
}

/// The node test queries use: AVX when the CPU has it, unless `MESHLIGHT_TRACE_ISA=baseline` asks for
/// the baseline (to compare; the hits are the same). Read once.
pub(crate) fn isa() -> Isa {
    static ISA: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
    *ISA.get_or_init(|| {
        let forced = std::env::var("MESHLIGHT_TRACE_ISA").is_ok_and(|v| v == "baseline");
        #[cfg(target_arch = "x86_64")]
        if !forced && has_avx() {
            return Isa::Avx;
        }
        let _ = forced;
        Isa::Baseline
    })
}

/// Work to run with a node test: [`with_node_test`] calls `run` with the widest one the CPU has.
pub(crate) trait WithNodeTest {
    fn run<N: NodeTest>(self);
}

/// Run `work` with the AVX node test, compiled for AVX, when [`isa`] says so; else with the baseline.
#[inline]
pub(crate) fn with_node_test<W: WithNodeTest>(work: W) {
    #[cfg(target_arch = "x86_64")]
    if isa() == Isa::Avx {
        // SAFETY: `isa` returns `Avx` only when the CPU has AVX.
        unsafe { run_avx(work) };
        return;
    }
    work.run::<Baseline>();
}

/// `work` compiled for AVX, so that the node test's intrinsics inline into the whole traversal.
///
/// # Safety
/// The CPU must have AVX.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn run_avx<W: WithNodeTest>(work: W) {
    work.run::<Avx>();
}

/// Ask for the memory of a pushed child ahead of its visit: a node's four cache lines, or for a leaf what
/// `leaf_lines` says. Incoherent rays wait on memory for much of their time, the first load of each node
/// above all; a pushed child is visited only after the nearer subtree, so its lines arrive meanwhile.
#[inline(always)]
fn prefetch(nodes: &[Node8], child: u32, leaf_lines: &impl Fn(u32) -> *const u8) {
    let p = if child & LEAF == 0 {
        match nodes.get(child as usize) {
            Some(n) => (n as *const Node8).cast::<u8>(),
            None => return,
        }
    } else {
        leaf_lines(child & ((1 << FIRST_BITS) - 1))
    };
    prefetch_lines(p);
}

/// Prefetch the four cache lines from `p` (null: none).
#[inline(always)]
fn prefetch_lines(p: *const u8) {
    #[cfg(target_arch = "x86_64")]
    if !p.is_null() {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        for line in 0..4 {
            // SAFETY: a prefetch is a hint that never faults, whatever the address; `wrapping_add`
            // computes it without asserting it is in bounds.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(64 * line).cast::<i8>()) };
        }
    }
    let _ = p;
}

#[derive(Clone, Copy)]
struct Entry {
    node: u32,
    t: f32,
}

/// Traverse: `leaf(first, count)` is called for every leaf whose box the ray enters within
/// `[tmin, tmax()]`, nearest entry first; it returns `true` to stop, and then so does this.
/// `state` is what both read (the collector of hits). With `nearest_first` false (a query that stops at
/// any hit) the children are visited in slot order instead.
#[inline(always)]
pub(crate) fn traverse<N: NodeTest, S>(
    w: &Wide,
    r: &NodeRay,
    nearest_first: bool,
    state: &mut S,
    tmax: impl Fn(&S) -> f32,
    mut leaf: impl FnMut(&mut S, u32, u32) -> bool,
    leaf_lines: impl Fn(u32) -> *const u8,
) -> bool {
    if w.count == 0 {
        return false;
    }
    // The node slice once per query, not through `Paged`'s deref at every visit.
    let nodes: &[Node8] = &w.nodes;
    let mut stack = [MaybeUninit::<Entry>::uninit(); STACK];
    let mut sp = 0usize;
    let mut cur = w.root;
    loop {
        if cur & LEAF != 0 {
            if leaf(state, cur & ((1 << FIRST_BITS) - 1), ((cur >> FIRST_BITS) & 7) + 1) {
                return true;
            }
        } else {
            let node = &nodes[cur as usize];
            let (mut mask, tn) = N::hits(node, r, tmax(state));
            if mask != 0 {
                let first = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                if mask == 0 {
                    cur = node.child[first];
                    continue;
                }
                if !nearest_first {
                    // Any hit will do: no order to keep, so no sorting.
                    while mask != 0 {
                        let s = mask.trailing_zeros() as usize;
                        mask &= mask - 1;
                        prefetch(nodes, node.child[s], &leaf_lines);
                        stack[sp] = MaybeUninit::new(Entry {
                            node: node.child[s],
                            t: tn[s],
                        });
                        sp += 1;
                    }
                    cur = node.child[first];
                    continue;
                }
                let second = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                if mask == 0 {
                    // Two (the common case): push the farther, go on with the nearer.
                    let (near, far) = if tn[second] < tn[first] {
                        (second, first)
                    } else {
                        (first, second)
                    };
                    prefetch(nodes, node.child[far], &leaf_lines);
                    stack[sp] = MaybeUninit::new(Entry {
                        node: node.child[far],
                        t: tn[far],
                    });
                    sp += 1;
                    cur = node.child[near];
                    continue;
                }
                mask |= 1 << second;
                // More: sort them by entry distance (insertion sort of at most eight), push all but the
                // nearest, farthest first, and go on with the nearest.
                let mut hit = [(0.0f32, 0u32); 8];
                hit[0] = (tn[first], node.child[first]);
                let mut n = 1;
                while mask != 0 {
                    let s = mask.trailing_zeros() as usize;
                    mask &= mask - 1;
                    let e = (tn[s], node.child[s]);
                    let mut k = n;
                    while k > 0 && hit[k - 1].0 > e.0 {
                        hit[k] = hit[k - 1];
                        k -= 1;
                    }
                    hit[k] = e;
                    n += 1;
                }
                for &(t, c) in hit[1..n].iter().rev() {
                    // The depth bound keeps the stack within STACK (checked when the tree is built).
                    prefetch(nodes, c, &leaf_lines);
                    stack[sp] = MaybeUninit::new(Entry { node: c, t });
                    sp += 1;
                }
                cur = hit[0].1;
                continue;
            }
        }
        // Pop the nearest entry still within the segment.
        loop {
            if sp == 0 {
                return false;
            }
            sp -= 1;
            // SAFETY: entries below `sp` were all written above.
            let e = unsafe { stack[sp].assume_init() };
            if e.t <= tmax(state) {
                cur = e.node;
                break;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wide_of(boxes: &[([f32; 3], [f32; 3])]) -> Wide {
        let aabbs: Vec<Aabb> = boxes.iter().map(|b| Aabb::new(b.0.into(), b.1.into())).collect();
        Wide::from_bvh2(&super::super::accel::median_split(&aabbs), 0.0).unwrap()
    }

    /// The leaves a ray meets, in the order met, each as its primitives.
    fn leaves(w: &Wide, r: &NodeRay) -> Vec<Vec<u32>> {
        let mut seen = Vec::new();
        traverse::<Baseline, _>(
            w,
            r,
            true,
            &mut seen,
            |_| f32::INFINITY,
            |seen, first, count| {
                seen.push(w.order[first as usize..(first + count) as usize].to_vec());
                false
            },
            |_| std::ptr::null(),
        );
        seen
    }

    #[test]
    fn every_primitive_is_in_one_leaf_and_rays_meet_leaves_nearest_first() {
        // A hundred unit boxes along x; a ray along +x from the left meets them all, nearest first.
        let boxes: Vec<_> = (0..100)
            .map(|i| ([i as f32 * 2.0, 0.0, 0.0], [i as f32 * 2.0 + 1.0, 1.0, 1.0]))
            .collect();
        let w = wide_of(&boxes);
        let mut order = w.order.clone();
        order.sort_unstable();
        assert_eq!(order, (0..100).collect::<Vec<_>>());
        assert!(w.depth() >= 2);
        let fwd = leaves(&w, &NodeRay::new([-1.0, 0.5, 0.5], [1.0, 0.0, 0.0], 0.0));
        let back = leaves(&w, &NodeRay::new([250.0, 0.5, 0.5], [-1.0, 0.0, 0.0], 0.0));
        let mut all = fwd.concat();
        all.sort_unstable();
        assert_eq!(all, (0..100).collect::<Vec<_>>());
        // The boxes are disjoint along the ray, so nearest first means leaf after leaf in x.
        let span = |l: &Vec<u32>| (*l.iter().min().unwrap(), *l.iter().max().unwrap());
        assert!(fwd.windows(2).all(|p| span(&p[0]).1 < span(&p[1]).0), "{fwd:?}");
        assert!(back.windows(2).all(|p| span(&p[0]).0 > span(&p[1]).1), "{back:?}");
        assert_eq!(back.len(), fwd.len());
        // A ray above them all meets none; one down through the box at x = 10 only that box's leaf.
        assert!(leaves(&w, &NodeRay::new([-1.0, 2.0, 0.5], [1.0, 0.0, 0.0], 0.0)).is_empty());
        let down = leaves(&w, &NodeRay::new([10.5, 5.0, 0.5], [0.0, -1.0, 0.0], 0.0));
        assert_eq!(down.len(), 1, "{down:?}");
        assert!(down[0].contains(&5), "{down:?}");
    }

    /// The SAH cost of a wide tree as the collapse counts it: every node's area (its box in its parent;
    /// the root's the union of its children) times [`NODE_COST`], every leaf's area times its blocks
    /// times [`BLOCK_COST`].
    fn wide_cost(w: &Wide) -> f64 {
        let area = |lo: [f32; 3], hi: [f32; 3]| {
            let d = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
            (d[0] * d[1] + d[1] * d[2] + d[2] * d[0]) as f64
        };
        let mut cost = 0.0;
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            let n = &w.nodes[i];
            for slot in 0..8 {
                if n.b[0][slot] == f32::INFINITY {
                    continue;
                }
                let (l, h) = ([0, 1, 2].map(|a| n.b[a][slot]), [3, 4, 5].map(|a| n.b[a][slot]));
                if i == 0 {
                    lo = [0, 1, 2].map(|a| lo[a].min(l[a]));
                    hi = [0, 1, 2].map(|a| hi[a].max(h[a]));
                }
                let c = n.child[slot];
                if c & LEAF != 0 {
                    cost += area(l, h) * (BLOCK_COST * (((c >> FIRST_BITS) & 7) + 1).div_ceil(4) as f32) as f64;
                } else {
                    cost += area(l, h) * NODE_COST as f64;
                    stack.push(c as usize);
                }
            }
        }
        cost + area(lo, hi) * NODE_COST as f64
    }

    /// The least SAH cost over every way to collapse `bvh` into a wide tree, by enumerating each wide
    /// node's cuts of the binary subtree below it (not the slot recursion the collapse uses).
    fn brute_force_cost(bvh: &Bvh2) -> f64 {
        fn count(bvh: &Bvh2, n: usize) -> u32 {
            let b = &bvh.nodes[n];
            if b.is_leaf() {
                b.prim_count
            } else {
                count(bvh, b.first_index as usize) + count(bvh, b.first_index as usize + 1)
            }
        }
        // Every set of at most 8 disjoint subtrees covering `n`'s primitives.
        fn cuts(bvh: &Bvh2, n: usize) -> Vec<Vec<usize>> {
            let b = &bvh.nodes[n];
            let mut out = vec![vec![n]];
            if !b.is_leaf() {
                let (l, r) = (cuts(bvh, b.first_index as usize), cuts(bvh, b.first_index as usize + 1));
                for a in &l {
                    for c in r.iter().filter(|c| a.len() + c.len() <= 8) {
                        out.push([a.clone(), c.clone()].concat());
                    }
                }
            }
            out
        }
        fn best(bvh: &Bvh2, n: usize) -> f64 {
            let b = &bvh.nodes[n];
            let area = b.aabb().half_area() as f64;
            let k = count(bvh, n);
            let leaf = if k <= LEAF_MAX {
                area * (BLOCK_COST * k.div_ceil(4) as f32) as f64
            } else {
                f64::INFINITY
            };
            if b.is_leaf() {
                return leaf;
            }
            let node = cuts(bvh, n)
                .into_iter()
                .filter(|c| c.len() >= 2)
                .map(|c| area * NODE_COST as f64 + c.iter().map(|&m| best(bvh, m)).sum::<f64>())
                .fold(f64::INFINITY, f64::min);
            leaf.min(node)
        }
        best(bvh, 0)
    }

    #[test]
    fn the_collapse_is_sah_optimal_and_fills_the_nodes() {
        use crate::trace::sampling::Rng;
        // Random boxes, some clustered and some apart, so that leaves, full nodes and partly filled ones
        // all are best somewhere; checked against the enumeration of every collapse.
        for seed in 0..40u64 {
            let mut rng = Rng::new(seed);
            let n = 9 + (seed % 12) as usize;
            let boxes: Vec<Aabb> = (0..n)
                .map(|i| {
                    let c = (i % 3) as f32 * 40.0 * (seed % 2) as f32;
                    let p = [0, 1, 2].map(|_| c + rng.next_f32() * 10.0);
                    let e = [0, 1, 2].map(|_| 0.1 + rng.next_f32() * 2.0);
                    Aabb::new(p.into(), [p[0] + e[0], p[1] + e[1], p[2] + e[2]].into())
                })
                .collect();
            let bvh = super::super::accel::median_split(&boxes);
            let w = Wide::from_bvh2(&bvh, 0.0).unwrap();
            let mut order = w.order.clone();
            order.sort_unstable();
            assert_eq!(order, (0..n as u32).collect::<Vec<_>>(), "seed {seed}");
            if w.root & LEAF != 0 {
                assert!(n as u32 <= LEAF_MAX);
                continue;
            }
            let (got, best) = (wide_cost(&w), brute_force_cost(&bvh));
            assert!(
                (got - best).abs() <= 1e-4 * best,
                "seed {seed}: {got} against the optimum {best}"
            );
        }
        // Sixty-four tiny boxes far apart in groups of eight: every node full.
        let boxes: Vec<Aabb> = (0..64)
            .map(|i| {
                let p = [
                    (i % 4) as f32 * 100.0,
                    (i / 4 % 4) as f32 * 100.0,
                    (i / 16) as f32 * 100.0,
                ];
                Aabb::new(p.into(), [p[0] + 0.01, p[1] + 0.01, p[2] + 0.01].into())
            })
            .collect();
        let w = Wide::from_bvh2(&super::super::accel::median_split(&boxes), 0.0).unwrap();
        assert!(w.nodes.iter().all(|n| n.b[0].iter().all(|&x| x != f32::INFINITY)));
    }

    #[test]
    fn a_ray_in_the_plane_of_a_box_face_enters_it() {
        // Zero direction components with the origin on a bound (0 * inf = NaN in the slab test).
        let mut node = Node8::EMPTY;
        node.set(0, [0.0, 0.0, 0.0], [1.0, 1.0, 1.0], 0);
        node.set(3, [5.0, 5.0, 5.0], [6.0, 6.0, 6.0], 0);
        for o in [[0.0, 0.5, -3.0], [1.0, 0.5, -3.0], [0.0, 0.0, -3.0], [1.0, 1.0, -3.0]] {
            for d in [[0.0, 0.0, 1.0], [-0.0, 0.0, 1.0], [0.0, -0.0, 1.0], [0.0, 0.0, -1.0]] {
                let (mask, tn) = node_hits_baseline(&node, &NodeRay::new(o, d, 0.0), f32::INFINITY);
                let toward = d[2] > 0.0;
                assert_eq!(mask, toward as u32, "{o:?} {d:?}");
                if toward {
                    assert_eq!(tn[0], 3.0, "{o:?} {d:?}");
                }
            }
        }
        // Just outside a face, or beyond the segment: missed. Empty slots are never entered.
        let miss = |o: [f32; 3], tmax: f32| node_hits_baseline(&node, &NodeRay::new(o, [0.0, 0.0, 1.0], 0.0), tmax).0;
        assert_eq!(miss([1.0001, 0.5, -3.0], f32::INFINITY), 0);
        assert_eq!(miss([0.5, -0.0001, -3.0], f32::INFINITY), 0);
        assert_eq!(miss([0.5, 0.5, -3.0], 2.9), 0);
        assert_eq!(miss([0.5, 0.5, -3.0], 3.0), 1);
        assert_eq!(miss([5.5, 5.5, -3.0], f32::INFINITY), 1 << 3);
    }

    #[test]
    fn the_avx_node_test_equals_the_baseline_bit_for_bit() {
        #[cfg(target_arch = "x86_64")]
        {
            if !has_avx() {
                return;
            }
            let mut rng = crate::trace::sampling::Rng::new(3);
            let mut f = |s: f32| (rng.next_f32() * 2.0 - 1.0) * s;
            for k in 0..20_000 {
                let mut node = Node8::EMPTY;
                for slot in 0..(k % 8 + 1) {
                    let lo = [f(4.0), f(4.0), f(4.0)];
                    let hi = [lo[0] + f(2.0).abs(), lo[1] + f(2.0).abs(), lo[2] + f(2.0).abs()];
                    node.set(slot, lo, hi, slot as u32);
                }
                let mut d = [f(1.0), f(1.0), f(1.0)];
                if k % 5 == 0 {
                    d[k % 3] = 0.0;
                }
                let o = if k % 7 == 0 {
                    [node.b[0][0], f(5.0), f(5.0)]
                } else {
                    [f(6.0), f(6.0), f(6.0)]
                };
                let r = NodeRay::new(o, d, 0.0);
                let tmax = if k % 2 == 0 { f32::INFINITY } else { f(8.0).abs() };
                let (ma, ta) = unsafe { node_hits_avx(&node, &r, tmax) };
                let (mb, tb) = node_hits_baseline(&node, &r, tmax);
                assert_eq!(ma, mb, "{k}");
                for s in 0..8 {
                    if ma & (1 << s) != 0 {
                        assert_eq!(ta[s].to_bits(), tb[s].to_bits(), "{k} {s}");
                    }
                }
            }
        }
    }
}
