//! Ray queries over 8-wide BVHs (`wide`): one over the triangles of every mesh placed once, in
//! world space (the flat BVH), and for the meshes placed more than once (and those whose coverage test
//! needs their mesh) one per mesh in object space under one over their instances in world space. A ray
//! is carried into each such instance's object space, with its direction left unnormalised so that the
//! ray parameter `t` is the same in both spaces and one `tmax` serves the whole traversal.
//!
//! Why meshes placed once are flattened: a ray that meets several instance boxes (a floor under
//! everything, a room around it, objects side by side) traverses a mesh BVH for each, after carrying
//! itself into each one's space, and the instance BVH above them. One tree over all their triangles,
//! as Embree's and pbrt's scenes hold geometry that is not instanced, splits the space they share and
//! needs one traversal (measured in README, "Ray queries"). It takes about the memory the meshes' own
//! trees did: the triangle blocks name each triangle's instance beside its face (16 B more a block of
//! four), and its build is one over all of them, in parallel near the root (see `binned_sah`), so its
//! scratch is the whole scene's at once (the memory model prices it so). Instanced meshes keep one tree
//! for all their placements.
//!
//! Triangles are intersected with the watertight test of Woop, Benthin, Wald, "Watertight Ray/Triangle
//! Intersection" (JCGT 2013): a ray through a shared edge hits at least one of the two faces (both when it
//! passes exactly through the edge), so closed meshes do not leak. The node test
//! (`wide::NodeTest`) widens the exit distance by `1 + 2 gamma_3` as pbrt's robust box test
//! does, so a box is never missed by rounding.
//!
//! Three queries, each in world space: the closest hit, any hit (shadow rays), and the two nearest
//! distinct faces on a segment in one traversal (the silhouette test of ALGORITHM.md section 3.4).

use super::pages::Paged;
use super::wide::{self, NodeRay, NodeTest, Wide};
use glam::{Vec3, Vec3A, Vec4};
use obvhs::aabb::Aabb;
use obvhs::bvh2::node::Bvh2Node;
use obvhs::bvh2::reinsertion::ReinsertionOptimizer;
use obvhs::bvh2::Bvh2;
use obvhs::ploc::PlocBuilder;
use obvhs::triangle::Triangle;
use obvhs::{Boundable, BvhBuildParams};
use rayon::prelude::*;

/// A ray in world space: points `origin + t * dir`. `dir` need not be unit length; `t` is in units of it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    pub origin: Vec3,
    pub dir: Vec3,
}

impl Ray {
    /// A ray from `origin` along `dir`.
    pub fn new(origin: Vec3, dir: Vec3) -> Ray {
        Ray { origin, dir }
    }

    /// The point at parameter `t`.
    pub fn at(&self, t: f32) -> Vec3 {
        self.origin + self.dir * t
    }
}

/// A ray-triangle intersection.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter of the hit.
    pub t: f32,
    /// Index into [`super::ProxyScene::instances`].
    pub instance: u32,
    /// The scene's mesh index (what the instance instances).
    pub mesh: u32,
    /// Triangle index in the mesh.
    pub face: u32,
    /// Barycentric weights of the triangle's second and third vertex (the first has `1 - u - v`).
    pub u: f32,
    pub v: f32,
}

impl Hit {
    /// The three barycentric weights, in the triangle's vertex order.
    pub fn barycentrics(&self) -> [f32; 3] {
        [1.0 - self.u - self.v, self.u, self.v]
    }

    /// The (instance, face) pair that names a face of the scene.
    pub fn key(&self) -> (u32, u32) {
        (self.instance, self.face)
    }
}

/// The two nearest distinct faces along a segment, nearest first.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TwoHits {
    pub first: Option<Hit>,
    pub second: Option<Hit>,
}

/// One triangle's vertices: the one-at-a-time form of a [`TriBlock`] lane, for tests.
#[cfg(test)]
#[derive(Clone, Copy, Debug)]
pub(crate) struct BvhTri {
    v: [[f32; 3]; 3],
}

#[cfg(test)]
impl BvhTri {
    pub(crate) fn new(v: [[f32; 3]; 3]) -> BvhTri {
        BvhTri { v }
    }
}

/// Four triangles of one BVH leaf (a leaf of up to [`wide::LEAF_MAX`] has several) in structure-of-arrays layout, so that
/// one ray meets all of them in one pass of 4-wide arithmetic: `p[3 j + axis]` holds that coordinate of
/// vertex `j` of each triangle. Unused lanes are zero and masked off by the leaf's count. Each triangle's
/// name is beside it, `(instance[lane], face[lane])`: in the flat BVH they come from many instances, and a
/// table of names beside the tree would cost a cache miss per candidate hit (measured: closest hits on the
/// dragon at 0.71-0.74x Embree with one, 0.82-0.85x without); a mesh's own BVH leaves `instance` 0 and
/// is told its instance by the traversal.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(16))]
pub(crate) struct TriBlock {
    p: [[f32; 4]; 9],
    face: [u32; 4],
    instance: [u32; 4],
}

/// The BVH of one mesh (object space); leaf `k` (its `first`) is `blocks[k]`.
pub(crate) struct Blas {
    wide: Wide,
    /// On huge pages when large ([`Paged`]).
    blocks: Paged<TriBlock>,
}

use wide::MAX_DEPTH;

/// The largest coordinate magnitude the tracer takes, in object and in world space: 2^39 (about 5.5e11).
/// A mesh with a vertex beyond it is not traced, nor an instance whose world bounds reach beyond it.
///
/// Why this bound: the watertight triangle test (`LocalRay::intersect`) is a cubic in coordinate
/// differences. With every coordinate within `B`, a ray of unit direction starting inside the bounds has
/// differences `d <= 2B`; the sheared x and y are at most `2d`, the edge functions at most `2 (2d)^2`, the
/// sheared z at most `sqrt(3) d`, so the numerator of `t` is at most `3 * 32 B^2 * 2 sqrt(3) B < 2^8.4 B^3`,
/// which is below `f32::MAX = 2^128` for `B = 2^39` (`2^125.4`). The BVH builders' surface areas (at most
/// `3 (2B)^2 = 2^81.6`), their SAH costs (areas times counts below 2^32) and every squared distance of the
/// path tracer are then finite too. Beyond it obvhs's builder gets infinite areas and NaN costs (`inf * 0`
/// for a flat mesh) and panics, or builds a tree too deep to traverse.
pub const MAX_COORDINATE: f32 = 549_755_813_888.0;

/// A group of more than this many primitives with one and the same bounding box (coincident triangles,
/// instances in one place) makes obvhs's PLOC builder pair them one by one, in a chain as deep as the
/// group and in time quadratic in it; such input gets the median split instead.
const MAX_IDENTICAL_BOXES: usize = 16;

/// Deepest binary tree handed to obvhs's reinsertion (it keeps a stack per level) and to the wide
/// conversion. A wide node holds a cut of at most 8 binary nodes, so it spans at most 7 binary levels,
/// and a binary tree deeper than this could not give a wide tree of [`MAX_DEPTH`] anyway.
const MAX_BINARY_DEPTH: u32 = 8 * MAX_DEPTH;

/// Build a wide BVH over primitives whose boxes are finite and within [`MAX_COORDINATE`]: a binned SAH
/// build ([`binned_sah`]; on the dragon it gives 10-15% more rays per second than obvhs's PLOC with
/// reinsertion, whose bottom-up subtrees leave leaves a quarter empty); when that tree comes out too
/// deep, obvhs's PLOC build with reinsertion (the medium preset) when the input is one it handles;
/// else a median split (depth `log2 n + 1`). `pad` widens the boxes (see
/// [`Wide::from_bvh2`]). `None` when even that is too deep to traverse (more than 2^30 primitives) or
/// there are more than [`wide::MAX_PRIMITIVES`].
fn build_wide(prims: &[Aabb], pad: f32) -> Option<Wide> {
    if prims.is_empty() {
        return Some(Wide::default());
    }
    if prims.len() > wide::MAX_PRIMITIVES {
        return None;
    }
    let sah = binned_sah(prims);
    if binary_depth(&sah) <= MAX_BINARY_DEPTH {
        if let Some(w) = Wide::from_bvh2(&sah, pad) {
            return Some(w);
        }
    }
    drop(sah);
    let params = BvhBuildParams::medium_build();
    if largest_identical_group(prims) <= MAX_IDENTICAL_BOXES {
        let mut bvh2 = PlocBuilder::with_capacity(prims.len()).build(
            params.ploc_search_distance,
            prims,
            (0..prims.len() as u32).collect(),
            params.sort_precision,
            params.search_depth_threshold,
        );
        let depth = binary_depth(&bvh2);
        if depth <= MAX_BINARY_DEPTH {
            // Reinsertion's search stack is sized by `max_depth`.
            bvh2.max_depth = bvh2.max_depth.max(depth as usize + 1);
            ReinsertionOptimizer::default().run(&mut bvh2, params.reinsertion_batch_ratio, None);
            if binary_depth(&bvh2) <= MAX_BINARY_DEPTH {
                if let Some(w) = Wide::from_bvh2(&bvh2, pad) {
                    return Some(w);
                }
            }
        }
    }
    Wide::from_bvh2(&median_split(prims), pad)
}

/// Bins per axis of the binned SAH build.
const SAH_BINS: usize = 32;

/// Primitives in a leaf block, and the most in a leaf of the binary build: larger leaves (of up to
/// [`wide::LEAF_MAX`], in several blocks) are the wide collapse's choice, which weighs them against the
/// nodes they save.
const BLOCK: usize = 4;

/// A binary BVH built top down by binned SAH (Wald, "On fast Construction of SAH-based Bounding Volume
/// Hierarchies", 2007), with leaves of up to [`BLOCK`] primitives and the cost of a side
/// counted in leaf blocks (`ceil(n / 4)`), as Embree's builders count it: leaves come out full. Centroids
/// that coincide along every axis are split in halves by index.
///
/// The nodes are laid out depth first, each inner node's two children side by side. Near the root,
/// where both sides of a split hold at least [`PAR_MIN`] primitives, the two subtrees are built on
/// different threads and then joined into that same layout, so the tree and its layout do not depend on
/// the number of threads (the flat BVH is one build over the whole scene; see the module docs).
fn binned_sah(boxes: &[Aabb]) -> Bvh2 {
    let centers: Vec<Vec3A> = boxes.par_iter().map(Aabb::center).collect();
    let mut order: Vec<u32> = (0..boxes.len() as u32).collect();
    let nodes = sah_subtree(boxes, &centers, &mut order, 0, 0, PAR_MIN);
    Bvh2 {
        nodes,
        primitive_indices: order,
        ..Default::default()
    }
}

/// Both sides of a split at least this large are built in parallel ([`binned_sah`]).
const PAR_MIN: usize = 1 << 15;

/// Levels of the tree that may split in parallel: enough for any number of threads, and a bound on the
/// recursion (below them, and for a side under [`PAR_MIN`], the build loops over a stack of its own).
const PAR_DEPTH: u32 = 16;

/// What a node's primitives span: the union of their boxes and the bounds of their centres.
#[derive(Clone, Copy)]
struct Span {
    bounds: Aabb,
    centers: Aabb,
}

impl Span {
    const EMPTY: Span = Span {
        bounds: Aabb::INVALID,
        centers: Aabb::INVALID,
    };

    fn of(boxes: &[Aabb], centers: &[Vec3A], items: &[u32]) -> Span {
        items
            .iter()
            .fold(Span::EMPTY, |s, &i| s.with(&boxes[i as usize], centers[i as usize]))
    }

    #[inline(always)]
    fn with(self, b: &Aabb, c: Vec3A) -> Span {
        Span {
            bounds: self.bounds.union(b),
            centers: Aabb::new(self.centers.min.min(c), self.centers.max.max(c)),
        }
    }
}

/// The subtree over `items` (the part of the order at `lo`), whose span is `span`: its nodes, root first,
/// with child indices into them and leaves addressing the order. Sides of at least `par_min` are built in
/// parallel.
fn sah_subtree(
    boxes: &[Aabb],
    centers: &[Vec3A],
    items: &mut [u32],
    lo: usize,
    depth: u32,
    par_min: usize,
) -> Vec<Bvh2Node> {
    let span = Span::of(boxes, centers, items);
    sah_subtree_of(boxes, centers, items, span, lo, depth, par_min)
}

fn sah_subtree_of(
    boxes: &[Aabb],
    centers: &[Vec3A],
    items: &mut [u32],
    span: Span,
    lo: usize,
    depth: u32,
    par_min: usize,
) -> Vec<Bvh2Node> {
    if items.len() <= BLOCK {
        return vec![Bvh2Node::new(span.bounds, items.len() as u32, lo as u32)];
    }
    let mut scratch: Vec<u32> = Vec::new();
    let n = items.len();
    let (mid, ls, rs) = sah_split(boxes, centers, items, &span, &mut scratch, par_min);
    if depth < PAR_DEPTH && mid >= par_min && n - mid >= par_min {
        let (l_items, r_items) = items.split_at_mut(mid);
        let (left, right) = rayon::join(
            || sah_subtree_of(boxes, centers, l_items, ls, lo, depth + 1, par_min),
            || sah_subtree_of(boxes, centers, r_items, rs, lo + mid, depth + 1, par_min),
        );
        // The layout one loop over the whole would give: the root, its two children, the left child's
        // descendants, the right child's. A child index `k >= 1` of a side moves to `k + 2` (left) or
        // `k + 1 + left.len()` (right); leaves address the order, which is shared.
        let mut nodes = Vec::with_capacity(1 + left.len() + right.len());
        nodes.push(Bvh2Node::new(span.bounds, 0, 1));
        let moved = |node: &Bvh2Node, by: usize| {
            let mut m = *node;
            if !m.is_leaf() {
                m.first_index += by as u32;
            }
            m
        };
        let (lb, rb) = (2, 1 + left.len());
        nodes.push(moved(&left[0], lb));
        nodes.push(moved(&right[0], rb));
        nodes.extend(left[1..].iter().map(|x| moved(x, lb)));
        nodes.extend(right[1..].iter().map(|x| moved(x, rb)));
        return nodes;
    }
    let mut nodes: Vec<Bvh2Node> = Vec::with_capacity(2 * n.div_ceil(2));
    nodes.push(Bvh2Node::new(span.bounds, 0, 1));
    nodes.push(Bvh2Node::default());
    nodes.push(Bvh2Node::default());
    // (node index, start, end) within `items`, and the span of those
    let mut todo = vec![(2usize, mid, n, rs), (1usize, 0usize, mid, ls)];
    while let Some((ni, a, e, sp)) = todo.pop() {
        let part = &mut items[a..e];
        if part.len() <= BLOCK {
            nodes[ni] = Bvh2Node::new(sp.bounds, part.len() as u32, (lo + a) as u32);
            continue;
        }
        let (m, ls, rs) = sah_split(boxes, centers, part, &sp, &mut scratch, usize::MAX);
        let c = nodes.len();
        nodes.push(Bvh2Node::default());
        nodes.push(Bvh2Node::default());
        nodes[ni] = Bvh2Node::new(sp.bounds, 0, c as u32);
        todo.push((c + 1, a + m, e, rs));
        todo.push((c, a, a + m, ls));
    }
    nodes
}

/// Per axis and bin: primitives, and the union of their boxes.
type Bins = [[(u32, Aabb); SAH_BINS]; 3];

/// Nodes of at most this many primitives choose their split by sorting them by bin instead of filling
/// the bins: the same candidates and costs, without the fixed cost of 96 bins, which was most of a
/// build (half the nodes of a tree hold at most 8).
const SORTED_SPLIT_MAX: usize = 48;

/// Split `items` (more than [`BLOCK`], spanning `span`) where the binned SAH says, partitioning them in
/// place (stably, so the tree depends on the input alone): the size of the first side and the span of
/// each side. A node of at least `par_min` primitives bins them in parallel, in chunks merged in order
/// (counts and unions are exact, so the bins are the serial ones).
fn sah_split(
    boxes: &[Aabb],
    centers: &[Vec3A],
    items: &mut [u32],
    span: &Span,
    scratch: &mut Vec<u32>,
    par_min: usize,
) -> (usize, Span, Span) {
    let (cl, ext) = (span.centers.min, span.centers.max - span.centers.min);
    let scale = Vec3A::select(ext.cmpgt(Vec3A::ZERO), Vec3A::splat(SAH_BINS as f32) / ext, Vec3A::ZERO);
    let bin_of = |c: Vec3A, axis: usize| (((c[axis] - cl[axis]) * scale[axis]) as usize).min(SAH_BINS - 1);
    let best = if items.len() <= SORTED_SPLIT_MAX {
        sorted_split(boxes, centers, items, ext, &bin_of)
    } else {
        binned_split(boxes, centers, items, ext, &bin_of, par_min)
    };
    match best {
        Some((axis, k)) => {
            // Stable partition by bin through one reused buffer, with each side's span on the way.
            scratch.clear();
            let side = |left: bool, scratch: &mut Vec<u32>| {
                let mut span = Span::EMPTY;
                for &i in items.iter() {
                    let c = centers[i as usize];
                    if (bin_of(c, axis) < k) == left {
                        scratch.push(i);
                        span = span.with(&boxes[i as usize], c);
                    }
                }
                span
            };
            let ls = side(true, scratch);
            let m = scratch.len();
            let rs = side(false, scratch);
            items.copy_from_slice(scratch);
            (m, ls, rs)
        }
        None => {
            let m = items.len() / 2;
            (
                m,
                Span::of(boxes, centers, &items[..m]),
                Span::of(boxes, centers, &items[m..]),
            )
        }
    }
}

/// The SAH cost of a split: each side's half area times its leaf blocks.
#[inline(always)]
fn split_cost(left: &Aabb, left_n: usize, right: &Aabb, right_n: usize) -> f32 {
    let blocks = |k: usize| k.div_ceil(4) as f32;
    left.half_area() * blocks(left_n) + right.half_area() * blocks(right_n)
}

/// The cheapest split `(axis, first bin of the right side)` over every axis and bin boundary with
/// primitives on both sides, the first of equal costs (axes in order, bins in order); `None` when the
/// centres coincide. From the bins.
fn binned_split(
    boxes: &[Aabb],
    centers: &[Vec3A],
    items: &[u32],
    ext: Vec3A,
    bin_of: &(impl Fn(Vec3A, usize) -> usize + Sync),
    par_min: usize,
) -> Option<(usize, usize)> {
    let bin_all = |items: &[u32]| {
        let mut bins: Bins = [[(0, Aabb::INVALID); SAH_BINS]; 3];
        for &i in items {
            let (b, c) = (&boxes[i as usize], centers[i as usize]);
            for (axis, axis_bins) in bins.iter_mut().enumerate() {
                let slot = &mut axis_bins[bin_of(c, axis)];
                slot.0 += 1;
                slot.1 = slot.1.union(b);
            }
        }
        bins
    };
    let bins = if items.len() >= par_min {
        let merge = |mut a: Bins, b: Bins| {
            for (x, y) in a.iter_mut().flatten().zip(b.iter().flatten()) {
                x.0 += y.0;
                x.1 = x.1.union(&y.1);
            }
            a
        };
        items
            .par_chunks(par_min.div_ceil(4).max(1024))
            .map(bin_all)
            .reduce(|| [[(0, Aabb::INVALID); SAH_BINS]; 3], merge)
    } else {
        bin_all(items)
    };
    let mut best: Option<(f32, usize, usize)> = None;
    for (axis, axis_bins) in bins.iter().enumerate() {
        if ext[axis] <= 0.0 {
            continue;
        }
        let mut right = [Aabb::INVALID; SAH_BINS];
        let mut right_n = [0usize; SAH_BINS];
        let (mut acc, mut acc_n) = (Aabb::INVALID, 0);
        for k in (1..SAH_BINS).rev() {
            acc = acc.union(&axis_bins[k].1);
            acc_n += axis_bins[k].0 as usize;
            right[k] = acc;
            right_n[k] = acc_n;
        }
        let (mut left, mut left_n) = (Aabb::INVALID, 0);
        for k in 1..SAH_BINS {
            left = left.union(&axis_bins[k - 1].1);
            left_n += axis_bins[k - 1].0 as usize;
            if left_n == 0 || right_n[k] == 0 {
                continue;
            }
            let cost = split_cost(&left, left_n, &right[k], right_n[k]);
            if best.is_none_or(|b| cost < b.0) {
                best = Some((cost, axis, k));
            }
        }
    }
    best.map(|(_, axis, k)| (axis, k))
}

/// [`binned_split`] for a few primitives (at most [`SORTED_SPLIT_MAX`]): per axis they are sorted by bin,
/// and the boundaries between occupied bins are the candidates. Between two occupied bins every boundary
/// has the same sides, so the same cost, and the bins' first such boundary (the occupied bin after the
/// left one's next) is the one they would choose: the result is theirs.
fn sorted_split(
    boxes: &[Aabb],
    centers: &[Vec3A],
    items: &[u32],
    ext: Vec3A,
    bin_of: &impl Fn(Vec3A, usize) -> usize,
) -> Option<(usize, usize)> {
    let n = items.len();
    let mut keyed = [(0u8, 0u32); SORTED_SPLIT_MAX];
    let mut suffix = [Aabb::INVALID; SORTED_SPLIT_MAX];
    let mut best: Option<(f32, usize, usize)> = None;
    for axis in 0..3 {
        if ext[axis] <= 0.0 {
            continue;
        }
        let keyed = &mut keyed[..n];
        for (slot, &i) in keyed.iter_mut().zip(items) {
            *slot = (bin_of(centers[i as usize], axis) as u8, i);
        }
        // Unions do not depend on the order within a bin.
        keyed.sort_unstable_by_key(|x| x.0);
        let mut acc = Aabb::INVALID;
        for j in (0..n).rev() {
            acc = acc.union(&boxes[keyed[j].1 as usize]);
            suffix[j] = acc;
        }
        let mut left = Aabb::INVALID;
        for j in 0..n - 1 {
            left = left.union(&boxes[keyed[j].1 as usize]);
            if keyed[j].0 == keyed[j + 1].0 {
                continue;
            }
            let cost = split_cost(&left, j + 1, &suffix[j + 1], n - j - 1);
            if best.is_none_or(|b| cost < b.0) {
                best = Some((cost, axis, keyed[j].0 as usize + 1));
            }
        }
    }
    best.map(|(_, axis, k)| (axis, k))
}

/// The size of the largest group of primitives with bit-identical boxes (by a 64-bit hash of the box, so
/// a collision can only overstate it).
fn largest_identical_group<T: Boundable>(prims: &[T]) -> usize {
    let key = |p: &T| {
        let b = p.aabb();
        // `+ 0.0` makes -0 and +0 one key.
        [b.min.x, b.min.y, b.min.z, b.max.x, b.max.y, b.max.z]
            .iter()
            .fold(0x9e37_79b9_7f4a_7c15u64, |h, &c| {
                crate::trace::sampling::mix64(h ^ u64::from((c + 0.0).to_bits()))
            })
    };
    let mut keys: Vec<u64> = prims.par_iter().map(key).collect();
    keys.par_sort_unstable();
    keys.chunk_by(|a, b| a == b).map(<[u64]>::len).max().unwrap_or(0)
}

/// Depth of a binary BVH (root = 1), without recursion.
fn binary_depth(bvh: &Bvh2) -> u32 {
    if bvh.nodes.is_empty() {
        return 0;
    }
    let mut max = 0;
    let mut stack = vec![(0usize, 1u32)];
    while let Some((i, d)) = stack.pop() {
        max = max.max(d);
        let Some(node) = bvh.nodes.get(i) else {
            continue;
        };
        if !node.is_leaf() {
            let c = node.first_index as usize;
            stack.push((c, d + 1));
            stack.push((c + 1, d + 1));
        }
    }
    max
}

/// Subtrees of more primitives than this are built on two threads.
const PARALLEL_SPLIT: usize = 1 << 12;

/// A binary BVH of one primitive per leaf, split at the median centroid along the longest axis of the
/// centroids' bounds, or in two halves in order when the centroids coincide: balanced whatever the
/// geometry, so its depth is `ceil(log2 n) + 1`. Ties are broken by primitive index, so the tree depends
/// on the input alone.
pub(crate) fn median_split<T: Boundable>(prims: &[T]) -> Bvh2 {
    let boxes: Vec<Aabb> = prims.par_iter().map(Boundable::aabb).collect();
    let n = boxes.len();
    let mut order: Vec<u32> = (0..n as u32).collect();
    let mut nodes = vec![Bvh2Node::default(); 2 * n - 1];
    let (root, rest) = nodes.split_first_mut().expect("at least one primitive");
    *root = median_node(&boxes, &mut order, 0, rest, 1);
    Bvh2 {
        nodes,
        primitive_indices: order,
        ..Default::default()
    }
}

/// The node over `items` (the primitives at `item_base..` of the final order), with its `2m - 2`
/// descendants written to `region`, which starts at node index `region_base`: the two children first
/// (obvhs keeps siblings side by side), then the left child's descendants, then the right child's.
fn median_node(
    boxes: &[Aabb],
    items: &mut [u32],
    item_base: u32,
    region: &mut [Bvh2Node],
    region_base: u32,
) -> Bvh2Node {
    let m = items.len();
    if m == 1 {
        return Bvh2Node::new(boxes[items[0] as usize], 1, item_base);
    }
    let mut lo = Vec3A::splat(f32::INFINITY);
    let mut hi = Vec3A::splat(f32::NEG_INFINITY);
    for &i in items.iter() {
        let c = boxes[i as usize].center();
        lo = lo.min(c);
        hi = hi.max(c);
    }
    let ext = hi - lo;
    let mid = m / 2;
    if ext.max_element() > 0.0 {
        let axis = if ext.x >= ext.y && ext.x >= ext.z {
            0
        } else if ext.y >= ext.z {
            1
        } else {
            2
        };
        let key = |i: &u32| boxes[*i as usize].center_axis(axis);
        items.select_nth_unstable_by(mid, |a, b| key(a).total_cmp(&key(b)).then(a.cmp(b)));
    }
    let (left_items, right_items) = items.split_at_mut(mid);
    let (pair, rest) = region.split_at_mut(2);
    let (left_region, right_region) = rest.split_at_mut(2 * mid - 2);
    let left_base = region_base + 2;
    let right_base = left_base + left_region.len() as u32;
    let right_item_base = item_base + mid as u32;
    let (l, r) = if m > PARALLEL_SPLIT {
        rayon::join(
            || median_node(boxes, left_items, item_base, left_region, left_base),
            || median_node(boxes, right_items, right_item_base, right_region, right_base),
        )
    } else {
        (
            median_node(boxes, left_items, item_base, left_region, left_base),
            median_node(boxes, right_items, right_item_base, right_region, right_base),
        )
    };
    pair[0] = l;
    pair[1] = r;
    Bvh2Node::new(l.aabb().union(r.aabb()), 0, region_base)
}

/// Whether the tracer can hit a triangle at all: it has area (in f64, where the cross product of f32
/// differences is nearly exact), and its box has an f32 surface area that is a normal number. A triangle
/// of zero area is never hit by the watertight test (its edge functions sum to zero), and boxes of zero
/// area tie every cost of the BVH builder.
fn traceable(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> bool {
    let d = |p: [f32; 3], q: [f32; 3]| {
        [
            p[0] as f64 - q[0] as f64,
            p[1] as f64 - q[1] as f64,
            p[2] as f64 - q[2] as f64,
        ]
    };
    let (e1, e2) = (d(b, a), d(c, a));
    let n = [
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    ];
    let tri = Triangle {
        v0: a.into(),
        v1: b.into(),
        v2: c.into(),
    };
    n.iter().any(|&x| x != 0.0) && tri.aabb().half_area() >= f32::MIN_POSITIVE
}

fn no_traceable(n: usize) -> String {
    format!(
        "none of its {n} triangles can be traced: all have zero area (or an extent too small for f32 \
         arithmetic)"
    )
}

impl Blas {
    /// A BVH of no triangles.
    pub(crate) fn empty() -> Blas {
        Blas {
            wide: Wide::default(),
            blocks: Paged::default(),
        }
    }

    /// Whether it holds no triangle.
    pub(crate) fn is_empty(&self) -> bool {
        self.blocks.is_empty()
    }

    /// Build over a mesh's triangles (indices already checked against `positions`, positions finite and
    /// within [`MAX_COORDINATE`]). Triangles the tracer cannot hit (see [`traceable`]) are left out. The
    /// error says why the mesh cannot be traced: no triangle it could hit, or a tree too deep.
    pub(crate) fn build(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Result<Blas, String> {
        let blas = Blas::build_with(
            triangles.len(),
            |f| triangles[f as usize].map(|i| positions[i as usize]),
            |f| (0, f),
        )?;
        if blas.is_empty() && !triangles.is_empty() {
            return Err(no_traceable(triangles.len()));
        }
        Ok(blas)
    }

    /// Whether [`Self::build`] would find a triangle to trace: the error it would give, without building.
    pub(crate) fn check(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Result<(), String> {
        let any = triangles.par_iter().any(|t| {
            let [a, b, c] = t.map(|i| positions[i as usize]);
            traceable(a, b, c)
        });
        if triangles.is_empty() || any {
            Ok(())
        } else {
            Err(no_traceable(triangles.len()))
        }
    }

    /// Build over `n` triangles whose corners are `corners(k)` for `k` in `0..n` (finite, within
    /// [`MAX_COORDINATE`]); the blocks name each triangle `name(k)`, `(instance, face)`. Triangles the
    /// tracer cannot hit are left out, and with none left the tree is empty; the error is a tree too deep.
    pub(crate) fn build_with(
        n: usize,
        corners: impl Fn(u32) -> [[f32; 3]; 3] + Sync,
        name: impl Fn(u32) -> (u32, u32),
    ) -> Result<Blas, String> {
        if n == 0 {
            return Ok(Blas::empty());
        }
        let faces: Vec<u32> = (0..n as u32)
            .into_par_iter()
            .filter(|&f| {
                let [a, b, c] = corners(f);
                traceable(a, b, c)
            })
            .collect();
        if faces.is_empty() {
            return Ok(Blas::empty());
        }
        // The builders need only each triangle's box (32 B, where the triangle would be 48).
        let tris: Vec<Aabb> = faces
            .par_iter()
            .map(|&f| {
                let [a, b, c] = corners(f);
                Aabb::from_points(&[a.into(), b.into(), c.into()])
            })
            .collect();
        let Some(mut wide) = build_wide(&tris, 0.0) else {
            return Err(format!("its BVH over {} triangles is too deep to traverse", tris.len()));
        };
        drop(tris);
        // One block per leaf, and the leaves renumbered to address blocks.
        let mut blocks = Vec::new();
        let order = std::mem::take(&mut wide.order);
        wide.relabel_leaves(|first, count| {
            let start = blocks.len() as u32;
            for k in 0..count as usize {
                let (block, lane) = (k / 4, k % 4);
                if lane == 0 {
                    blocks.push(TriBlock::default());
                }
                let b = &mut blocks[start as usize + block];
                let face = faces[order[first as usize + k] as usize];
                let v = corners(face);
                for (j, p) in v.iter().enumerate() {
                    for (axis, &x) in p.iter().enumerate() {
                        b.p[3 * j + axis][lane] = x;
                    }
                }
                (b.instance[lane], b.face[lane]) = name(face);
            }
            start
        });
        Ok(Blas {
            wide,
            blocks: Paged::from_vec(blocks),
        })
    }

    pub(crate) fn memory_bytes(&self) -> u64 {
        self.wide.memory_bytes() + self.blocks.memory_bytes()
    }

    /// Every triangle the tree holds, as `(lane, corners)` in lane order: `lane` is `4 * block + lane of the
    /// block`, what [`intersect_lanes`] takes. Lanes no triangle fills (a leaf's last block is padded
    /// with zeros) are left out.
    pub(crate) fn for_each_lane(&self, mut f: impl FnMut(u32, [[f32; 3]; 3])) {
        for (k, b) in self.blocks.iter().enumerate() {
            for lane in 0..4 {
                let v = [0, 1, 2].map(|j| [0, 1, 2].map(|axis| b.p[3 * j + axis][lane]));
                if traceable(v[0], v[1], v[2]) {
                    f((4 * k + lane) as u32, v);
                }
            }
        }
    }

    /// Slots of [`Self::for_each_lane`]'s numbering: four a block.
    pub(crate) fn lane_slots(&self) -> usize {
        4 * self.blocks.len()
    }

    /// Depth of the tree (root = 1; 0 when empty).
    #[cfg(test)]
    pub(crate) fn depth(&self) -> u32 {
        self.wide.depth()
    }

    /// Whether its triangle blocks are in a mapping advised for huge pages ([`Paged`]).
    #[cfg(test)]
    pub(crate) fn blocks_mapped(&self) -> bool {
        self.blocks.is_mapped()
    }
}

/// The BVH over instances (world space); its leaves address instance indices through `wide.order`.
pub(crate) struct Tlas {
    wide: Wide,
}

/// The instances' world boxes are the transformed corners of their object boxes, rounded; they are
/// widened by this fraction of their magnitude so that no rounding puts a surface outside its box.
const INSTANCE_BOX_PAD: f32 = 1.0 / (1u32 << 20) as f32;

impl Tlas {
    /// Build over world bounds `(min, max)` of the instances (finite, within [`MAX_COORDINATE`]); `None`
    /// when the tree is too deep to traverse (more than 2^30 instances).
    pub(crate) fn build(bounds: &[(Vec3, Vec3)]) -> Option<Tlas> {
        let aabbs: Vec<Aabb> = bounds.iter().map(|&(lo, hi)| Aabb::new(lo.into(), hi.into())).collect();
        let mut wide = build_wide(&aabbs, INSTANCE_BOX_PAD)?;
        wide.order.shrink_to_fit();
        Some(Tlas { wide })
    }

    pub(crate) fn memory_bytes(&self) -> u64 {
        self.wide.memory_bytes()
    }
}

/// A ray prepared for traversal in one space: its node test ([`NodeRay`]), and the shear of the
/// watertight triangle test, which maps `p - origin` so that the ray runs along +z with `z = t`: axes
/// `k = (kx, ky, kz)` with `kz` the direction's largest, then `x' = p[kx] - sx p[kz]`,
/// `y' = p[ky] - sy p[kz]`, `z' = sz p[kz]`.
pub(crate) struct LocalRay {
    org: [f32; 3],
    node: NodeRay,
    k: [usize; 3],
    s: [f32; 3],
}

impl LocalRay {
    /// `None` for a zero or non-finite direction or origin.
    #[inline]
    pub(crate) fn new(org: Vec3A, dir: Vec3A, tmin: f32) -> Option<LocalRay> {
        if !org.is_finite() || !dir.is_finite() {
            return None;
        }
        LocalRay::with_node(org, dir, NodeRay::new(org.into(), dir.into(), tmin))
    }

    /// [`Self::new`] with the node test's form of the same ray already made (`node` of `org`, `dir`).
    #[inline]
    pub(crate) fn with_node(org: Vec3A, dir: Vec3A, node: NodeRay) -> Option<LocalRay> {
        let a = dir.abs();
        let kz = if a.x >= a.y && a.x >= a.z {
            0
        } else if a.y >= a.z {
            1
        } else {
            2
        };
        let dz = dir[kz];
        if dz == 0.0 {
            return None;
        }
        let mut kx = (kz + 1) % 3;
        let mut ky = (kx + 1) % 3;
        if dz < 0.0 {
            std::mem::swap(&mut kx, &mut ky);
        }
        // One reciprocal serves both tests: `sz = 1 / dz` is the node test's reciprocal along `kz`.
        let sz = node.inv()[kz];
        Some(LocalRay {
            org: org.into(),
            node,
            k: [kx, ky, kz],
            s: [dir[kx] * sz, dir[ky] * sz, sz],
        })
    }

    /// Watertight ray-triangle test: `(t, u, v)` with `u`, `v` the weights of the second and third vertex.
    /// The one-triangle form of [`Self::intersect4`], with the same operations.
    #[cfg(test)]
    pub(crate) fn intersect(&self, tri: &BvhTri, tmax: f32) -> Option<(f32, f32, f32)> {
        let [kx, ky, kz] = self.k;
        let [sx, sy, sz] = self.s;
        let shear = |p: [f32; 3]| {
            let d = [p[0] - self.org[0], p[1] - self.org[1], p[2] - self.org[2]];
            (d[kx] - sx * d[kz], d[ky] - sy * d[kz], sz * d[kz])
        };
        let (a, b, c) = (shear(tri.v[0]), shear(tri.v[1]), shear(tri.v[2]));
        let u = c.0 * b.1 - c.1 * b.0;
        let v = a.0 * c.1 - a.1 * c.0;
        let w = b.0 * a.1 - b.1 * a.0;
        if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
            return None;
        }
        let det = u + v + w;
        if det == 0.0 {
            return None;
        }
        let inv_det = 1.0 / det;
        let t = (u * a.2 + v * b.2 + w * c.2) * inv_det;
        if t >= self.node.tmin && t <= tmax {
            Some((t, v * inv_det, w * inv_det))
        } else {
            None
        }
    }

    /// The watertight test against the first `count` triangles of a block at once: the lanes hit within
    /// `[tmin, tmax]` (bit per lane) and each lane's `t`, `u`, `v`. Each lane computes what
    /// [`Self::intersect`] does, operation for operation.
    #[inline(always)]
    fn intersect4(&self, b: &TriBlock, count: u32, tmax: f32) -> (u32, Vec4, Vec4, Vec4) {
        let [kx, ky, kz] = self.k;
        let [sx, sy, sz] = self.s.map(Vec4::splat);
        let o = self.org.map(Vec4::splat);
        let shear = |j: usize| {
            let d = |axis: usize| Vec4::from_array(b.p[3 * j + axis]) - o[axis];
            let dz = d(kz);
            (d(kx) - sx * dz, d(ky) - sy * dz, sz * dz)
        };
        let (a, bb, c) = (shear(0), shear(1), shear(2));
        let u = c.0 * bb.1 - c.1 * bb.0;
        let v = a.0 * c.1 - a.1 * c.0;
        let w = bb.0 * a.1 - bb.1 * a.0;
        let zero = Vec4::ZERO;
        let neg = u.cmplt(zero) | v.cmplt(zero) | w.cmplt(zero);
        let pos = u.cmpgt(zero) | v.cmpgt(zero) | w.cmpgt(zero);
        let det = u + v + w;
        let inside = !(neg & pos) & det.cmpne(zero);
        let lanes = (1 << count) - 1;
        // Most rays that enter a leaf's box pass by all of its triangles: they need no division.
        if inside.bitmask() & lanes == 0 {
            return (0, zero, zero, zero);
        }
        let inv_det = Vec4::ONE / det;
        let t = (u * a.2 + v * bb.2 + w * c.2) * inv_det;
        let ok = inside & t.cmpge(Vec4::splat(self.node.tmin)) & t.cmple(Vec4::splat(tmax));
        (ok.bitmask() & lanes, t, v * inv_det, w * inv_det)
    }
}

/// What a traversal collects; monomorphised per query so the closest-hit loop stays tight.
pub(crate) trait Collector {
    /// Whether the traversal should visit the nearest children first (not for a query that stops at any
    /// hit).
    const NEAREST_FIRST: bool = true;
    /// The current end of the segment.
    fn tmax(&self) -> f32;
    /// Offer a hit; return `true` to stop the traversal.
    fn add(&mut self, t: f32, instance: u32, face: u32, u: f32, v: f32) -> bool;
}

/// Traverse one BVH of triangles with node test `N`: a mesh's as `instance` (`Some`), or the flat BVH,
/// whose blocks name their triangles' instances (`None`); returns `true` when the collector asked to stop.
#[inline(always)]
pub(crate) fn traverse_blas<N: NodeTest, C: Collector>(
    blas: &Blas,
    ray: &LocalRay,
    instance: Option<u32>,
    c: &mut C,
) -> bool {
    // The block slice once per query, not through `Paged`'s deref at every leaf.
    let blocks: &[TriBlock] = &blas.blocks;
    wide::traverse::<N, C>(
        &blas.wide,
        &ray.node,
        C::NEAREST_FIRST,
        c,
        #[inline(always)]
        |c| c.tmax(),
        #[inline(always)]
        |c, first, count| {
            let mut left = count;
            for b in &blocks[first as usize..(first + count.div_ceil(4)) as usize] {
                if offer_block(ray, b, left.min(4), instance, c) {
                    return true;
                }
                left = left.saturating_sub(4);
            }
            false
        },
        #[inline(always)]
        |first| blocks.as_ptr().wrapping_add(first as usize).cast::<u8>(),
    )
}

/// Offer `c` the hits of `ray` on the triangles named by `lanes` (as [`Blas::for_each_lane`] numbers
/// them; each at most once): four at a time in a block of their own, with the leaf test of
/// [`traverse_blas`] and in the same lane-by-lane way, so each hit found is the traversal's bit for bit.
/// A collector that decides by `(t, instance, face)` alone, as [`Closest`] and [`Nearest`] do, then ends
/// with what a traversal of the whole tree gives whenever `lanes` holds every triangle the ray hits.
/// Returns `true` when the collector asked to stop.
#[inline(always)]
pub(crate) fn intersect_lanes<C: Collector>(blas: &Blas, ray: &LocalRay, lanes: &[u32], c: &mut C) -> bool {
    let blocks: &[TriBlock] = &blas.blocks;
    for run in lanes.chunks(4) {
        let mut b = TriBlock::default();
        for (lane, &id) in run.iter().enumerate() {
            let Some(from) = blocks.get((id / 4) as usize) else {
                continue;
            };
            let at = (id % 4) as usize;
            for k in 0..9 {
                b.p[k][lane] = from.p[k][at];
            }
            (b.instance[lane], b.face[lane]) = (from.instance[at], from.face[at]);
        }
        if offer_block(ray, &b, run.len() as u32, None, c) {
            return true;
        }
    }
    false
}

/// The leaf test of one block: intersect its first `count` triangles and offer `c` each hit, named
/// `instance` (a mesh's own BVH) or by the block's lanes (`None`). Returns `true` when the collector asked
/// to stop.
#[inline(always)]
fn offer_block<C: Collector>(ray: &LocalRay, b: &TriBlock, count: u32, instance: Option<u32>, c: &mut C) -> bool {
    let (mut mask, t, u, v) = ray.intersect4(b, count, c.tmax());
    // Arrays, not `Vec4` indexing (a jump table per lane).
    let (t, u, v) = (t.to_array(), u.to_array(), v.to_array());
    // In lane order, each against the segment as the hits before it left it, as one at a time would.
    while mask != 0 {
        let lane = mask.trailing_zeros() as usize;
        mask &= mask - 1;
        if t[lane] <= c.tmax() {
            let instance = instance.unwrap_or(b.instance[lane]);
            if c.add(t[lane], instance, b.face[lane], u[lane], v[lane]) {
                return true;
            }
        }
    }
    false
}

/// Traverse the instances with node test `N`: `visit(instance index, collector)` is called for every
/// instance whose box the ray enters; it returns `true` to stop.
#[inline(always)]
pub(crate) fn traverse_tlas<N: NodeTest, C: Collector>(
    tlas: &Tlas,
    ray: &NodeRay,
    c: &mut C,
    mut visit: impl FnMut(u32, &mut C) -> bool,
) {
    let w = &tlas.wide;
    wide::traverse::<N, C>(
        w,
        ray,
        C::NEAREST_FIRST,
        c,
        #[inline(always)]
        |c| c.tmax(),
        #[inline(always)]
        |c, first, count| {
            for &inst in &w.order[first as usize..(first + count) as usize] {
                if visit(inst, c) {
                    return true;
                }
            }
            false
        },
        #[inline(always)]
        |_| std::ptr::null(),
    );
}

/// A hit before it is named: `(t, instance, face, u, v)`.
pub(crate) type RawHit = (f32, u32, u32, f32, f32);

/// Whether a hit at `t` on `(instance, face)` comes before `h`: nearer, or as near on a lower
/// `(instance, face)`. Ties (coincident faces, a ray through a shared edge) are so decided by the scene
/// alone, not by the order in which the BVH offers the faces.
#[inline(always)]
fn nearer(t: f32, instance: u32, face: u32, h: &RawHit) -> bool {
    t < h.0 || (t == h.0 && (instance, face) < (h.1, h.2))
}

/// Closest hit.
pub(crate) struct Closest {
    pub tmax: f32,
    pub hit: Option<RawHit>,
}

impl Collector for Closest {
    #[inline(always)]
    fn tmax(&self) -> f32 {
        self.tmax
    }
    #[inline(always)]
    fn add(&mut self, t: f32, instance: u32, face: u32, u: f32, v: f32) -> bool {
        if self.hit.is_none_or(|h| nearer(t, instance, face, &h)) {
            self.tmax = t;
            self.hit = Some((t, instance, face, u, v));
        }
        false
    }
}

/// Any hit.
pub(crate) struct AnyHit {
    pub tmax: f32,
    pub found: bool,
}

impl Collector for AnyHit {
    const NEAREST_FIRST: bool = false;
    #[inline(always)]
    fn tmax(&self) -> f32 {
        self.tmax
    }
    #[inline(always)]
    fn add(&mut self, _t: f32, _instance: u32, _face: u32, _u: f32, _v: f32) -> bool {
        self.found = true;
        true
    }
}

/// The `K` nearest distinct (instance, face) hits, nearest first; the segment shrinks to the `K`-th once
/// there are `K`. They are the same in any visiting order (`nearer` decides ties); `SORTED` visits the
/// nearest children first, which shrinks the segment sooner where most rays meet several faces, and
/// unsorted suits segments that mostly meet nothing (shadow rays: the demo's gathering takes 2% less
/// time; incoherent first-two-hits rays on the dragon 6% more).
pub(crate) struct Nearest<const K: usize, const SORTED: bool = true> {
    pub tmax: f32,
    pub hits: [Option<RawHit>; K],
}

impl<const K: usize, const SORTED: bool> Collector for Nearest<K, SORTED> {
    const NEAREST_FIRST: bool = SORTED;
    #[inline(always)]
    fn tmax(&self) -> f32 {
        match self.hits[K - 1] {
            Some(h) => h.0.min(self.tmax),
            None => self.tmax,
        }
    }
    #[inline(always)]
    fn add(&mut self, t: f32, instance: u32, face: u32, u: f32, v: f32) -> bool {
        if self
            .hits
            .iter()
            .any(|h| h.is_some_and(|h| h.1 == instance && h.2 == face))
        {
            return false;
        }
        let Some(at) = self
            .hits
            .iter()
            .position(|h| h.is_none_or(|h| nearer(t, instance, face, &h)))
        else {
            return false;
        };
        self.hits.copy_within(at..K - 1, at + 1);
        self.hits[at] = Some((t, instance, face, u, v));
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trace::sampling::Rng;

    fn tri(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> BvhTri {
        BvhTri { v: [a, b, c] }
    }

    #[test]
    fn a_small_node_sorted_by_bin_splits_where_the_bins_would() {
        let mut r = Rng::new(11);
        let mut differ = 0;
        for case in 0..3000 {
            let n = 5 + case % (SORTED_SPLIT_MAX - 4);
            // Few distinct positions in some cases, so that bins are shared and costs tie.
            let grid = [0.0, 0.25, 1.0][case % 3];
            let q = |x: f32| if grid > 0.0 { (x / grid).round() * grid } else { x };
            let boxes: Vec<Aabb> = (0..n)
                .map(|_| {
                    let p = Vec3A::new(q(4.0 * r.next_f32()), q(r.next_f32()), q(2.0 * r.next_f32()));
                    Aabb::new(p, p + Vec3A::splat(0.1 * r.next_f32()))
                })
                .collect();
            let centers: Vec<Vec3A> = boxes.iter().map(Aabb::center).collect();
            let items: Vec<u32> = (0..n as u32).collect();
            let span = Span::of(&boxes, &centers, &items);
            let (cl, ext) = (span.centers.min, span.centers.max - span.centers.min);
            let scale = Vec3A::select(ext.cmpgt(Vec3A::ZERO), Vec3A::splat(SAH_BINS as f32) / ext, Vec3A::ZERO);
            let bin_of = |c: Vec3A, axis: usize| (((c[axis] - cl[axis]) * scale[axis]) as usize).min(SAH_BINS - 1);
            let sorted = sorted_split(&boxes, &centers, &items, ext, &bin_of);
            let binned = binned_split(&boxes, &centers, &items, ext, &bin_of, usize::MAX);
            assert_eq!(sorted, binned, "case {case}, {n} boxes");
            differ += usize::from(sorted.is_some_and(|(a, _)| a != 0));
        }
        // Not every split is along the first axis.
        assert!(differ > 100);
    }

    #[test]
    fn the_parallel_sah_build_gives_the_serial_tree_and_layout() {
        // Clustered boxes (three blobs, so that splits near the root are uneven) over enough primitives
        // that several levels split in parallel with a small `par_min`.
        let mut r = Rng::new(5);
        let n = 20_000;
        let boxes: Vec<Aabb> = (0..n)
            .map(|i| {
                let c = [[0.0, 0.0, 0.0], [5.0, 1.0, 0.0], [0.0, 9.0, 3.0]][i % 3];
                let p = Vec3A::new(
                    c[0] + 2.0 * r.next_f32(),
                    c[1] + r.next_f32() * r.next_f32(),
                    c[2] + r.next_f32(),
                );
                Aabb::new(p, p + Vec3A::splat(0.01 + 0.05 * r.next_f32()))
            })
            .collect();
        let centers: Vec<Vec3A> = boxes.iter().map(Aabb::center).collect();
        let build = |par_min: usize| {
            let mut order: Vec<u32> = (0..n as u32).collect();
            let nodes = sah_subtree(&boxes, &centers, &mut order, 0, 0, par_min);
            let key: Vec<_> = nodes
                .iter()
                .map(|x| {
                    (
                        x.aabb.min.to_array(),
                        x.aabb.max.to_array(),
                        x.prim_count,
                        x.first_index,
                    )
                })
                .collect();
            (key, order)
        };
        let serial = build(usize::MAX);
        for (threads, par_min) in [(1, 64), (2, 64), (2, 1000), (3, 5)] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            assert!(
                pool.install(|| build(par_min)) == serial,
                "{threads} threads, par_min {par_min}"
            );
        }
        // Depth first, children side by side: every inner node's children come after it, and every node
        // but the root is some node's child exactly once.
        let mut parents = vec![0u32; serial.0.len()];
        for (i, &(_, _, count, first)) in serial.0.iter().enumerate() {
            if count == 0 {
                assert!(first as usize > i);
                parents[first as usize] += 1;
                parents[first as usize + 1] += 1;
            }
        }
        assert_eq!(parents[0], 0);
        assert!(parents[1..].iter().all(|&p| p == 1));
    }

    /// f64 Möller-Trumbore reference.
    fn reference(o: [f64; 3], d: [f64; 3], t: &BvhTri) -> Option<(f64, f64, f64)> {
        let v = |i: usize| [t.v[i][0] as f64, t.v[i][1] as f64, t.v[i][2] as f64];
        let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
        let cross = |a: [f64; 3], b: [f64; 3]| {
            [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ]
        };
        let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let (v0, v1, v2) = (v(0), v(1), v(2));
        let e1 = sub(v1, v0);
        let e2 = sub(v2, v0);
        let p = cross(d, e2);
        let det = dot(e1, p);
        if det.abs() < 1e-300 {
            return None;
        }
        let s = sub(o, v0);
        let u = dot(s, p) / det;
        let q = cross(s, e1);
        let w = dot(d, q) / det;
        let t = dot(e2, q) / det;
        if u < 0.0 || w < 0.0 || u + w > 1.0 {
            return None;
        }
        Some((t, u, w))
    }

    #[test]
    fn watertight_test_matches_a_reference_away_from_edges() {
        let mut r = Rng::new(11);
        let mut rnd = |s: f32| (r.next_f32() * 2.0 - 1.0) * s;
        let mut hits = 0;
        for _ in 0..20_000 {
            let t = tri(
                [rnd(1.0), rnd(1.0), rnd(1.0)],
                [rnd(1.0), rnd(1.0), rnd(1.0)],
                [rnd(1.0), rnd(1.0), rnd(1.0)],
            );
            let o = Vec3A::new(rnd(3.0), rnd(3.0), rnd(3.0));
            // Aim most rays at a point near the triangle so that many hit.
            let (b1, b2) = (rnd(0.7) + 0.35, rnd(0.7) + 0.35);
            let target = Vec3A::from(t.v[0]) * (1.0 - b1 - b2) + Vec3A::from(t.v[1]) * b1 + Vec3A::from(t.v[2]) * b2;
            let d = if rnd(1.0) < 0.0 {
                Vec3A::new(rnd(1.0), rnd(1.0), rnd(1.0))
            } else {
                target - o
            };
            let ray = LocalRay::new(o, d, 0.0).unwrap();
            let got = ray.intersect(&t, f32::INFINITY);
            let want = reference(
                [o.x as f64, o.y as f64, o.z as f64],
                [d.x as f64, d.y as f64, d.z as f64],
                &t,
            )
            .filter(|h| h.0 >= 0.0);
            match (got, want) {
                (Some(g), Some(w)) => {
                    hits += 1;
                    assert!((g.0 as f64 - w.0).abs() <= 1e-4 * w.0.abs().max(1e-3), "{g:?} {w:?}");
                    assert!(
                        (g.1 as f64 - w.1).abs() < 1e-3 && (g.2 as f64 - w.2).abs() < 1e-3,
                        "{g:?} {w:?}"
                    );
                }
                (None, None) => {}
                (g, w) => {
                    // Only a ray within rounding of an edge may disagree.
                    let w = w.or_else(|| g.map(|g| (g.0 as f64, g.1 as f64, g.2 as f64))).unwrap();
                    let m = w.1.min(w.2).min(1.0 - w.1 - w.2).abs();
                    assert!(m < 1e-5, "disagreement away from an edge: {g:?} {w:?}");
                }
            }
        }
        assert!(hits > 1000);
    }

    #[test]
    fn a_ray_through_a_shared_edge_or_vertex_hits() {
        // A fan of triangles around the origin in the z = 0 plane; rays through the shared edges and the
        // shared vertex must hit at least one face.
        let n = 7;
        let ring: Vec<[f32; 3]> = (0..n)
            .map(|i| {
                let a = i as f32 / n as f32 * std::f32::consts::TAU;
                [a.cos(), a.sin(), 0.0]
            })
            .collect();
        let fan: Vec<BvhTri> = (0..n).map(|i| tri([0.0; 3], ring[i], ring[(i + 1) % n])).collect();
        let mut r = Rng::new(5);
        for k in 0..2000 {
            let e = k % n;
            let s = if k % 3 == 0 { 0.0 } else { r.next_f32() };
            let target = Vec3A::from(ring[e]) * s;
            let o = Vec3A::new(r.next_f32() - 0.5, r.next_f32() - 0.5, 1.0 + r.next_f32());
            let ray = LocalRay::new(o, target - o, 0.0).unwrap();
            let any = fan.iter().any(|t| ray.intersect(t, f32::INFINITY).is_some());
            assert!(any, "ray through edge {e} at {s} leaked");
        }
    }

    #[test]
    fn degenerate_rays_are_refused() {
        assert!(LocalRay::new(Vec3A::ZERO, Vec3A::ZERO, 0.0).is_none());
        assert!(LocalRay::new(Vec3A::ZERO, Vec3A::new(f32::NAN, 0.0, 1.0), 0.0).is_none());
        assert!(LocalRay::new(Vec3A::splat(f32::INFINITY), Vec3A::Z, 0.0).is_none());
    }
}
