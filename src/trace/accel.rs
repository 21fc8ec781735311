//! Two-level ray queries: one compressed wide BVH (obvhs CWBVH, Ylitie, Karras, Laine, "Efficient
//! Incoherent Ray Traversal on GPUs Using Compressed Wide BVHs", HPG 2017) per mesh in object space, and one
//! over the instances in world space. Instanced geometry is not flattened: a ray is carried into each
//! instance's object space, with its direction left unnormalised so that the ray parameter `t` is the
//! same in both spaces and one `tmax` serves the whole traversal.
//!
//! Triangles are intersected with the watertight test of Woop, Benthin, Wald, "Watertight Ray/Triangle
//! Intersection" (JCGT 2013): a ray through a shared edge hits at least one of the two faces (both when it
//! passes exactly through the edge), so closed meshes do not leak. The node test is our own (obvhs's
//! clamps the entry distance to 1e-4 and ignores `tmin`); it widens the exit distance by `1 + 2 gamma_3`
//! as pbrt's robust box test does, so a box is never missed by rounding.
//!
//! Three queries, each in world space: the closest hit, any hit (shadow rays), and the two nearest
//! distinct faces on a segment in one traversal (the silhouette test of ALGORITHM.md section 3.4).

use glam::{Mat3A, UVec2, Vec3, Vec3A, Vec4};
use obvhs::aabb::Aabb;
use obvhs::bvh2::node::Bvh2Node;
use obvhs::bvh2::reinsertion::ReinsertionOptimizer;
use obvhs::bvh2::Bvh2;
use obvhs::cwbvh::bvh2_to_cwbvh::bvh2_to_cwbvh;
use obvhs::cwbvh::node::CwBvhNode;
use obvhs::cwbvh::CwBvh;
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

/// One triangle as the traversal reads it, in BVH leaf order: its vertices and its face index.
#[derive(Clone, Copy, Debug)]
#[repr(C)]
pub(crate) struct BvhTri {
    v: [[f32; 3]; 3],
    face: u32,
}

impl BvhTri {
    #[cfg(test)]
    pub(crate) fn new(v: [[f32; 3]; 3], face: u32) -> BvhTri {
        BvhTri { v, face }
    }
}

/// The BVH of one mesh (object space).
pub(crate) struct Blas {
    nodes: Vec<CwBvhNode>,
    tris: Vec<BvhTri>,
}

/// CWBVH traversal keeps one stack entry per level in a fixed-size stack of 32 (obvhs).
const MAX_DEPTH: u32 = 30;

/// The largest coordinate magnitude the tracer takes, in object and in world space: 2^39 (about 5.5e11).
/// A mesh with a vertex beyond it is not traced, nor an instance whose world bounds reach beyond it.
///
/// Why this bound: the watertight triangle test ([`LocalRay::intersect`]) is a cubic in coordinate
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

/// Deepest binary tree handed to obvhs's CWBVH conversion and reinsertion (both recurse or keep a stack per
/// level). A wide node holds a cut of at most 8 binary nodes, so it spans at most 7 binary levels, and a
/// binary tree deeper than this could not give a wide tree of [`MAX_DEPTH`] anyway.
const MAX_BINARY_DEPTH: u32 = 8 * MAX_DEPTH;

/// Build a CWBVH over primitives whose boxes are finite and within [`MAX_COORDINATE`]: obvhs's PLOC build
/// with reinsertion (its `build_cwbvh` with the medium preset) when the input is one it handles, else, or
/// when its tree comes out too deep, a median split (depth `log2 n + 1`). `None` when even that is too
/// deep to traverse (more than 2^30 primitives).
fn build_cwbvh<T: Boundable>(prims: &[T]) -> Option<CwBvh> {
    if prims.is_empty() {
        return Some(CwBvh::default());
    }
    let params = BvhBuildParams::medium_build();
    let leaf = params.max_prims_per_leaf.clamp(1, 3);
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
                let cw = bvh2_to_cwbvh(&bvh2, leaf, true, false);
                if tree_depth(&cw) <= MAX_DEPTH {
                    return Some(cw);
                }
            }
        }
    }
    let cw = bvh2_to_cwbvh(&median_split(prims), leaf, true, false);
    (tree_depth(&cw) <= MAX_DEPTH).then_some(cw)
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
fn median_split<T: Boundable>(prims: &[T]) -> Bvh2 {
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

impl Blas {
    /// Build over a mesh's triangles (indices already checked against `positions`, positions finite and
    /// within [`MAX_COORDINATE`]). Triangles the tracer cannot hit (see [`traceable`]) are left out. The
    /// error says why the mesh cannot be traced: no triangle it could hit, or a tree too deep.
    pub(crate) fn build(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Result<Blas, String> {
        if triangles.is_empty() {
            return Ok(Blas {
                nodes: Vec::new(),
                tris: Vec::new(),
            });
        }
        let corners = |t: &[u32; 3]| t.map(|i| positions[i as usize]);
        let faces: Vec<u32> = (0..triangles.len() as u32)
            .into_par_iter()
            .filter(|&f| {
                let [a, b, c] = corners(&triangles[f as usize]);
                traceable(a, b, c)
            })
            .collect();
        if faces.is_empty() {
            return Err(format!(
                "none of its {} triangles can be traced: all have zero area (or an extent too small for \
                 f32 arithmetic)",
                triangles.len()
            ));
        }
        let tris: Vec<Triangle> = faces
            .iter()
            .map(|&f| {
                let [a, b, c] = corners(&triangles[f as usize]);
                Triangle {
                    v0: a.into(),
                    v1: b.into(),
                    v2: c.into(),
                }
            })
            .collect();
        let Some(bvh) = build_cwbvh(&tris) else {
            return Err(format!("its BVH over {} triangles is too deep to traverse", tris.len()));
        };
        drop(tris);
        let tris = bvh
            .primitive_indices
            .iter()
            .map(|&i| {
                let face = faces[i as usize];
                BvhTri {
                    v: corners(&triangles[face as usize]),
                    face,
                }
            })
            .collect();
        // The converter reserves one node per primitive; a CWBVH needs far fewer.
        let mut nodes = bvh.nodes;
        nodes.shrink_to_fit();
        Ok(Blas { nodes, tris })
    }

    pub(crate) fn memory_bytes(&self) -> u64 {
        (self.nodes.capacity() * std::mem::size_of::<CwBvhNode>()
            + self.tris.capacity() * std::mem::size_of::<BvhTri>()) as u64
    }

    /// Depth of the tree (root = 1; 0 when empty).
    #[cfg(test)]
    pub(crate) fn depth(&self) -> u32 {
        tree_depth_of(&self.nodes)
    }
}

/// Depth of a CWBVH (root = 1).
fn tree_depth(bvh: &CwBvh) -> u32 {
    tree_depth_of(&bvh.nodes)
}

fn tree_depth_of(nodes: &[CwBvhNode]) -> u32 {
    if nodes.is_empty() {
        return 0;
    }
    let mut max = 0;
    let mut stack = vec![(0usize, 1u32)];
    while let Some((i, d)) = stack.pop() {
        max = max.max(d);
        let Some(node) = nodes.get(i) else {
            continue;
        };
        for ch in 0..8 {
            if !node.is_child_empty(ch) && !node.is_leaf(ch) {
                stack.push((node.child_node_index(ch) as usize, d + 1));
            }
        }
    }
    max
}

/// The BVH over instances (world space); leaves are instance indices.
pub(crate) struct Tlas {
    bvh: CwBvh,
}

impl Tlas {
    /// Build over world bounds `(min, max)` of the instances (finite, within [`MAX_COORDINATE`]); `None`
    /// when the tree is too deep to traverse (more than 2^30 instances).
    pub(crate) fn build(bounds: &[(Vec3, Vec3)]) -> Option<Tlas> {
        let aabbs: Vec<Aabb> = bounds.iter().map(|&(lo, hi)| Aabb::new(lo.into(), hi.into())).collect();
        let mut bvh = build_cwbvh(&aabbs)?;
        bvh.nodes.shrink_to_fit();
        bvh.primitive_indices.shrink_to_fit();
        Some(Tlas { bvh })
    }

    pub(crate) fn memory_bytes(&self) -> u64 {
        (self.bvh.nodes.capacity() * std::mem::size_of::<CwBvhNode>() + self.bvh.primitive_indices.capacity() * 4)
            as u64
    }
}

/// A ray prepared for traversal in one space: reciprocal direction for the box test, and the shear of the
/// watertight triangle test (which maps `p - origin` so that the ray runs along +z with `z = t`).
pub(crate) struct LocalRay {
    org: Vec3A,
    dir: Vec3A,
    inv: Vec3A,
    /// `|inv| 2^-20`: the box test's padding per unit of distance.
    pad_inv: Vec3A,
    neg: [bool; 3],
    shear: Mat3A,
    tmin: f32,
}

impl LocalRay {
    /// `None` for a zero or non-finite direction or origin.
    #[inline]
    pub(crate) fn new(org: Vec3A, dir: Vec3A, tmin: f32) -> Option<LocalRay> {
        if !org.is_finite() || !dir.is_finite() {
            return None;
        }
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
        let sx = dir[kx] / dz;
        let sy = dir[ky] / dz;
        let sz = 1.0 / dz;
        let e = [Vec3A::X, Vec3A::Y, Vec3A::Z];
        let rows = [e[kx] - sx * e[kz], e[ky] - sy * e[kz], sz * e[kz]];
        let shear = Mat3A::from_cols(rows[0], rows[1], rows[2]).transpose();
        // A zero component would give 0 * inf = NaN in the box test; a huge finite reciprocal cannot.
        let inv = Vec3A::new(safe_rcp(dir.x), safe_rcp(dir.y), safe_rcp(dir.z));
        Some(LocalRay {
            org,
            dir,
            inv,
            pad_inv: inv.abs() * BOX_PAD,
            neg: [inv.x < 0.0, inv.y < 0.0, inv.z < 0.0],
            shear,
            tmin,
        })
    }

    /// Watertight ray-triangle test: `(t, u, v)` with `u`, `v` the weights of the second and third vertex.
    #[inline(always)]
    pub(crate) fn intersect(&self, tri: &BvhTri, tmax: f32) -> Option<(f32, f32, f32)> {
        let a = self.shear * (Vec3A::from(tri.v[0]) - self.org);
        let b = self.shear * (Vec3A::from(tri.v[1]) - self.org);
        let c = self.shear * (Vec3A::from(tri.v[2]) - self.org);
        let u = c.x * b.y - c.y * b.x;
        let v = a.x * c.y - a.y * c.x;
        let w = b.x * a.y - b.y * a.x;
        if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
            return None;
        }
        let det = u + v + w;
        if det == 0.0 {
            return None;
        }
        let inv_det = 1.0 / det;
        let t = (u * a.z + v * b.z + w * c.z) * inv_det;
        if t >= self.tmin && t <= tmax {
            Some((t, v * inv_det, w * inv_det))
        } else {
            None
        }
    }

    /// Which of a node's children the ray enters within `[tmin, tmax]`, as obvhs's traversal expects.
    #[inline(always)]
    fn intersect_node(&self, node: &CwBvhNode, oct_inv4: u32, tmax: f32) -> u32 {
        let e = node.compute_extent();
        let adj_inv = e * self.inv;
        let rel = Vec3A::from(node.p) - self.org;
        let adj_org = rel * self.inv;
        // obvhs quantizes a child's box from f32 differences to the node's origin, so a decoded box can
        // fall short of its primitives by an ulp of the node's size; and this sum rounds by an ulp of the
        // distance to the origin. Every slab is widened by 2^-20 of both, so that a ray along a box face
        // (a direction component of zero, the origin on the face) is not lost.
        let pad = (rel.abs() + e * 255.0) * self.pad_inv;
        let (org0, org1) = (adj_org - pad, adj_org + pad);
        let (child_bits8, bit_index8) = node.get_child_and_index_bits(oct_inv4);
        let lo_t = Vec4::splat(self.tmin);
        let hi_t = Vec4::splat(tmax * ROBUST_BOX);
        let mut hit_mask = 0u32;
        for i in 0..2 {
            let q = |v: &[u8; 8]| {
                Vec4::new(
                    v[i * 4] as f32,
                    v[i * 4 + 1] as f32,
                    v[i * 4 + 2] as f32,
                    v[i * 4 + 3] as f32,
                )
            };
            let (lx, hx) = (q(&node.child_min_x), q(&node.child_max_x));
            let (lx, hx) = if self.neg[0] { (hx, lx) } else { (lx, hx) };
            let (ly, hy) = (q(&node.child_min_y), q(&node.child_max_y));
            let (ly, hy) = if self.neg[1] { (hy, ly) } else { (ly, hy) };
            let (lz, hz) = (q(&node.child_min_z), q(&node.child_max_z));
            let (lz, hz) = if self.neg[2] { (hz, lz) } else { (lz, hz) };
            let t0x = lx * adj_inv.x + org0.x;
            let t1x = hx * adj_inv.x + org1.x;
            let t0y = ly * adj_inv.y + org0.y;
            let t1y = hy * adj_inv.y + org1.y;
            let t0z = lz * adj_inv.z + org0.z;
            let t1z = hz * adj_inv.z + org1.z;
            let t0 = t0x.max(t0y).max(t0z).max(lo_t);
            let t1 = t1x.min(t1y).min(t1z).min(hi_t);
            let mask = t0.cmple(t1).bitmask();
            for j in 0..4 {
                if mask & (1 << j) != 0 {
                    let off = i * 4 + j;
                    let child_bits = ((child_bits8 >> (off * 8)) as u32) & 0xff;
                    let bit_index = ((bit_index8 >> (off * 8)) as u32) & 0xff;
                    hit_mask |= child_bits << bit_index;
                }
            }
        }
        hit_mask
    }

    #[inline(always)]
    fn octant(&self) -> Vec3A {
        self.dir
    }
}

/// `1 + 2 gamma_3` (pbrt-v4, section 6.8.2): widens a box's exit distance past its rounding error.
const ROBUST_BOX: f32 = 1.0 + 2.0 * (3.0 * f32::EPSILON * 0.5) / (1.0 - 3.0 * f32::EPSILON * 0.5);

/// Relative widening of every box slab (see [`LocalRay::intersect_node`]).
const BOX_PAD: f32 = 1.0 / (1u32 << 20) as f32;

#[inline(always)]
fn safe_rcp(x: f32) -> f32 {
    if x.abs() < f32::MIN_POSITIVE {
        (1.0 / f32::MIN_POSITIVE).copysign(x)
    } else {
        1.0 / x
    }
}

/// What a traversal collects; monomorphised per query so the closest-hit loop stays tight.
pub(crate) trait Collector {
    /// The current end of the segment.
    fn tmax(&self) -> f32;
    /// Offer a hit; return `true` to stop the traversal.
    fn add(&mut self, t: f32, instance: u32, face: u32, u: f32, v: f32) -> bool;
}

/// Traverse one mesh; returns `true` when the collector asked to stop.
#[inline]
pub(crate) fn traverse_blas<C: Collector>(blas: &Blas, ray: &LocalRay, instance: u32, c: &mut C) -> bool {
    if blas.nodes.is_empty() {
        return false;
    }
    let mut state = obvhs::cwbvh::Traversal::default();
    state.reinit(ray.octant());
    let mut node: &CwBvhNode;
    let mut stop = false;
    'outer: {
        obvhs::traverse!(blas, node, state, ray.intersect_node(node, state.oct_inv4, c.tmax()), {
            let tri = &blas.tris[state.primitive_id as usize];
            if let Some((t, u, v)) = ray.intersect(tri, c.tmax()) {
                if c.add(t, instance, tri.face, u, v) {
                    stop = true;
                    break 'outer;
                }
            }
        });
    }
    stop
}

/// Traverse the instances: `visit(instance index, collector)` is called for every instance whose box the
/// ray enters; it returns `true` to stop.
#[inline]
pub(crate) fn traverse_tlas<C: Collector>(
    tlas: &Tlas,
    ray: &LocalRay,
    c: &mut C,
    mut visit: impl FnMut(u32, &mut C) -> bool,
) {
    let bvh = &tlas.bvh;
    if bvh.nodes.is_empty() {
        return;
    }
    let mut state = obvhs::cwbvh::Traversal::default();
    state.reinit(ray.octant());
    let mut node: &CwBvhNode;
    'outer: {
        obvhs::traverse!(bvh, node, state, ray.intersect_node(node, state.oct_inv4, c.tmax()), {
            let inst = bvh.primitive_indices[state.primitive_id as usize];
            if visit(inst, c) {
                break 'outer;
            }
        });
    }
}

/// A hit before it is named: `(t, instance, face, u, v)`.
pub(crate) type RawHit = (f32, u32, u32, f32, f32);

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
        if t < self.tmax || self.hit.is_none() {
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

/// The two nearest distinct (instance, face) hits; the segment shrinks to the second once there are two.
pub(crate) struct TwoNearest {
    pub tmax: f32,
    pub hits: [Option<RawHit>; 2],
}

impl Collector for TwoNearest {
    #[inline(always)]
    fn tmax(&self) -> f32 {
        match self.hits[1] {
            Some(h) => h.0.min(self.tmax),
            None => self.tmax,
        }
    }
    #[inline(always)]
    fn add(&mut self, t: f32, instance: u32, face: u32, u: f32, v: f32) -> bool {
        let same = |h: &Option<RawHit>| h.is_some_and(|h| h.1 == instance && h.2 == face);
        if same(&self.hits[0]) || same(&self.hits[1]) {
            return false;
        }
        let cand = Some((t, instance, face, u, v));
        match self.hits[0] {
            None => self.hits[0] = cand,
            Some(h0) if t < h0.0 => {
                self.hits[1] = self.hits[0];
                self.hits[0] = cand;
            }
            _ => match self.hits[1] {
                Some(h1) if t >= h1.0 => {}
                _ => self.hits[1] = cand,
            },
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trace::sampling::Rng;

    fn tri(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> BvhTri {
        BvhTri { v: [a, b, c], face: 0 }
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
