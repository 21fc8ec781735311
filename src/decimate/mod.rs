//! Quadric-error half-edge decimation with a pluggable priority (ALGORITHM.md sections 2 and 7;
//! quadrics after Garland & Heckbert 1997).
//!
//! A collapse `v0 -> v1` removes topological vertex `v0` and moves its faces onto its neighbour `v1`;
//! no position is ever created, so every vertex of the result is an original vertex with its exact
//! attributes. The engine ([`simplify`]) runs in named phases over flat arrays:
//!
//! 1. **merge duplicates**: vertices whose position, normal and uv are all bit-identical become one
//!    (recorded as the first pairs of the history), so that such splits are not mistaken for seams; in a
//!    flat-shaded mesh ([`crate::mesh::Mesh::flat_shaded`]) the normals are left out of the comparison
//!    (they are the faces' own, recomputed by whoever renders the result), so that its vertices, split
//!    once per face, weld into a mesh that can be reduced;
//! 2. **topology** ([`crate::mesh::Topology`]): position welding, vertex-to-face lists, vertex kinds;
//! 3. **quadrics**: area-weighted face planes per topological vertex plus constraint planes along open
//!    edges;
//! 4. **rank**: every movable vertex offers its cheapest outgoing collapse (so both directions of every
//!    edge are candidates) to a priority queue ordered by [`Priority::cost`]: an indexed min-heap in
//!    exact cost order for a priority that reads the ring ([`Priority::uses_ring`], e.g. the importance
//!    priority); for one that does not (the plain quadric error), for the first 80% of the collapses a
//!    bucket queue keyed by the cost's high bits (buckets a factor of 16 wide) with ties in vertex-id
//!    order, so that collapses sweep the mesh in memory order and stay in cache (the mesh's own vertex
//!    order is spatially coherent), and exact order for the rest (where the order shows in the result);
//! 5. **collapse**: the cheapest candidate is checked for legality; a legal one is applied and the
//!    neighbourhood of the kept vertex re-ranked, an illegal one makes its vertex look for its cheapest
//!    legal collapse instead (legality is only ever checked for candidates that reach the top);
//! 6. **compact**: surviving vertices in original order, surviving triangles in original order.
//!
//! Legality (all must hold): the removed vertex is Manifold, Border or Seam and may move onto the kept
//! vertex's kind ([`crate::mesh::VertexKind::can_collapse_onto`]); a Border vertex moves along an open
//! edge, a Seam vertex along a seam edge, with each of its wedges mapped to the wedge of the kept vertex
//! on the same side of the edge (consistent and one-to-one, so seams slide but never tear or close);
//! the link condition holds (the common neighbours of the two vertices are exactly the opposite vertices
//! of the edge's faces, and the edge's link is not closed, which stops a tetrahedron and a lone
//! triangle); no wedge of a surviving vertex loses all its faces; no moved face gets zero area or turns
//! its normal by more than 90 degrees ([`Options::min_normal_cos`]).

mod engine;
mod heap;
mod quadric;
#[cfg(test)]
mod tests;

pub use quadric::Quadric;

use crate::history::History;
use crate::mesh::Mesh;

/// The order in which collapses are made: lower cost first.
///
/// Vertex ids are topological vertices, named by their representative original vertex (the first
/// referenced vertex of each position, [`crate::mesh::Topology::remap`]); when `v0` goes, all its wedges go.
pub trait Priority {
    /// What the cost of every collapse of `v0` needs of its neighbourhood, e.g. a ring importance:
    /// `ring` lists `v0`'s current neighbours. The engine asks once per ranking of `v0` and passes the
    /// value to [`Priority::cost`] for each candidate (a term that does not depend on the candidate
    /// would otherwise be summed again for each). Called often: it should not allocate.
    fn ring_term(&self, _v0: u32, _ring: &[u32]) -> f64 {
        0.0
    }

    /// Cost of collapsing `v0` onto its neighbour `v1`. `quadric_error` is `Q(v0)` evaluated at `v1`'s
    /// position (the accumulated quadric of `v0`), and `ring_term` is [`Priority::ring_term`] of `v0`
    /// and its current ring. Called often: it should not allocate.
    fn cost(&self, v0: u32, v1: u32, quadric_error: f64, ring_term: f64) -> f64;

    /// Called after `v0` was collapsed onto `v1` (before any cost of the new neighbourhood is asked).
    fn on_collapse(&mut self, _v0: u32, _v1: u32) {}

    /// Whether the cost reads the ring or other state that a collapse elsewhere in the neighbourhood
    /// changes. Return false only if `cost(v0, v1, e, ring_term(v0, &[]))` depends on nothing but its
    /// arguments and state that [`Priority::on_collapse`] changes for `v1` alone: the engine then
    /// re-ranks only the vertices whose candidates a collapse can change (much faster) and passes an
    /// empty `ring`.
    fn uses_ring(&self) -> bool {
        true
    }

    /// Whether collapses far from the end may be taken in coarse cost buckets rather than in exact cost
    /// order (the engine's `EARLY_SHIFT`): true when the costs are geometric errors, whose order matters
    /// little while they are far below the final ones. The importance-only baseline says no: its costs
    /// are importance alone, and a bucket 16x wide would mix regions of different importance.
    fn coarse_order(&self) -> bool {
        true
    }

    /// For a cost of the form `f(quadric_error) g(ring_term)` (or `g(ring_term)` alone): `cost`, computed
    /// with ring term `old`, as it is with ring term `new`. A collapse changes the ring terms of the kept
    /// vertex's neighbours but not the order among each one's candidates, so the engine rescales their
    /// best costs instead of ranking every candidate again. `None` (the default): not of that form, the
    /// engine ranks again.
    fn rescale(&self, _cost: f64, _old: f64, _new: f64) -> Option<f64> {
        None
    }

    /// The ring term of a vertex whose ring held `v0` (`held_v0`) and/or `v1` (`held_v1`), after `v0`
    /// was collapsed onto `v1` ([`Priority::on_collapse`] called), from its term before (its ring now
    /// holds `v1` and not `v0`); `None` if it must be gathered again.
    fn ring_term_after(&self, _term: f64, _v0: u32, _v1: u32, _held_v0: bool, _held_v1: bool) -> Option<f64> {
        None
    }
}

/// Plain quadric error metric: the cost is the quadric error.
#[derive(Clone, Copy, Debug, Default)]
pub struct QuadricPriority;

impl Priority for QuadricPriority {
    #[inline]
    fn cost(&self, _v0: u32, _v1: u32, quadric_error: f64, _ring_term: f64) -> f64 {
        quadric_error
    }

    fn uses_ring(&self) -> bool {
        false
    }
}

/// The importance-driven priority of ALGORITHM.md section 7:
/// `P = sqrt(quadric_error * R(v0))` with ring importance `R(v0) = D(v0) + sum over neighbours of D`,
/// and mass kept, `D(v1) += D(v0)`, after each collapse.
///
/// Without quadrics ([`ImportancePriority::without_quadrics`]) the cost is `R(v0)` alone: Reich et al.
/// 2015 as published, the baseline the paper improves on (its figure 13(d)), which orders collapses by
/// importance and uses geometry only to refuse illegal ones; among `v0`'s legal targets it takes the
/// first in the engine's order, since RGG15 ranks vertices, not edges.
#[derive(Clone, Debug)]
pub struct ImportancePriority {
    d: Vec<f64>,
    quadrics: bool,
}

impl ImportancePriority {
    /// From `D` per topological vertex (indexed by vertex id; only representatives are read), floored at
    /// `floor_fraction` (ALGORITHM.md: `1e-3`) times the mean `D` over `representatives` so zero-importance
    /// regions are still ordered by geometric error.
    pub fn new(mut d: Vec<f64>, representatives: &[u32], floor_fraction: f64) -> ImportancePriority {
        let (mut sum, mut n) = (0.0, 0usize);
        for &v in representatives {
            if let Some(x) = d.get(v as usize) {
                if x.is_finite() && *x > 0.0 {
                    sum += x;
                }
                n += 1;
            }
        }
        let floor = if n > 0 { floor_fraction * sum / n as f64 } else { 0.0 };
        for x in d.iter_mut() {
            if !x.is_finite() || *x < floor {
                *x = floor;
            }
        }
        ImportancePriority { d, quadrics: true }
    }

    /// The priority `R(v0)` alone (RGG15), with `D` floored as [`ImportancePriority::new`] does.
    pub fn without_quadrics(d: Vec<f64>, representatives: &[u32], floor_fraction: f64) -> ImportancePriority {
        ImportancePriority {
            quadrics: false,
            ..ImportancePriority::new(d, representatives, floor_fraction)
        }
    }

    /// Current `D` per vertex.
    pub fn importance(&self) -> &[f64] {
        &self.d
    }
}

impl Priority for ImportancePriority {
    fn coarse_order(&self) -> bool {
        self.quadrics
    }

    /// `R(v0)`.
    #[inline]
    fn ring_term(&self, v0: u32, ring: &[u32]) -> f64 {
        let d = |v: u32| self.d.get(v as usize).copied().unwrap_or(0.0);
        d(v0) + ring.iter().map(|&u| d(u)).sum::<f64>()
    }

    #[inline]
    fn cost(&self, _v0: u32, _v1: u32, quadric_error: f64, ring_term: f64) -> f64 {
        if self.quadrics {
            (quadric_error * ring_term).sqrt()
        } else {
            ring_term
        }
    }

    /// `sqrt(e R)` scales as `sqrt(R)`; `R` alone is the new `R`.
    #[inline]
    fn rescale(&self, cost: f64, old: f64, new: f64) -> Option<f64> {
        if !self.quadrics {
            Some(new)
        } else if old > 0.0 && new.is_finite() {
            Some(cost * (new / old).sqrt())
        } else {
            None
        }
    }

    /// `D(v1)` grew by `D(v0)` (mass kept): a ring that held `v1` alone gains `D(v0)`, one that held
    /// `v0` alone loses it and gains the new `D(v1)`, one that held both is as it was.
    #[inline]
    fn ring_term_after(&self, term: f64, v0: u32, v1: u32, held_v0: bool, held_v1: bool) -> Option<f64> {
        let (d0, d1) = (*self.d.get(v0 as usize)?, *self.d.get(v1 as usize)?);
        Some(match (held_v0, held_v1) {
            (false, true) => term + d0,
            (true, false) => term - d0 + d1,
            _ => term,
        })
    }

    fn on_collapse(&mut self, v0: u32, v1: u32) {
        let m = self.d.get(v0 as usize).copied().unwrap_or(0.0);
        if let Some(x) = self.d.get_mut(v1 as usize) {
            *x += m;
        }
    }
}

/// Tuning of the engine; the defaults are what ALGORITHM.md prescribes.
#[derive(Clone, Debug)]
pub struct Options {
    /// Weight of the open-edge constraint planes relative to the face planes (per squared edge length).
    pub border_weight: f64,
    /// A moved face must keep `cos(angle between old and new normal) > min_normal_cos`; 0 = 90 degrees.
    pub min_normal_cos: f64,
    /// Merge vertices whose position, normal and uv are all bit-identical before anything else.
    pub merge_duplicates: bool,
    /// Rank by the weighted mean squared distance `Q(p) / sum of weights` instead of the plain sum
    /// `Q(p)`. The plain sum makes finely tessellated thin parts cheap (small faces, small weights).
    pub mean_error: bool,
    /// Vertices that must survive unmoved (ascending ids): the cut of a mesh reduced in spatial cells
    /// ([`crate::job::cells`]), which the cells on both sides must leave as it is so that they still
    /// meet. They are Locked (other vertices may collapse onto them) and never merged away as
    /// duplicates.
    pub pinned: Vec<u32>,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            border_weight: 10.0,
            min_normal_cos: 0.0,
            merge_duplicates: true,
            mean_error: false,
            pinned: Vec::new(),
        }
    }
}

/// Why the engine stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum StopReason {
    /// The vertex count reached the target.
    TargetReached,
    /// No legal collapse is left (the mesh is as small as its topology and the rules allow).
    NoLegalCollapse,
}

impl StopReason {
    /// The name a report gives it (`stop` in the tables and in `--json`).
    pub fn as_str(self) -> &'static str {
        match self {
            StopReason::TargetReached => "target",
            StopReason::NoLegalCollapse => "no-legal-collapse",
        }
    }
}

/// What a decimation did.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Report {
    /// Vertices of the result (wedge level: what the output mesh has).
    pub vertices: usize,
    /// Triangles of the result.
    pub triangles: usize,
    /// Topological collapses made (a seam collapse removes two vertices in one).
    pub collapses: usize,
    /// Vertices merged as exact duplicates before decimating.
    pub merged_duplicates: usize,
    /// Largest quadric error of any collapse made.
    pub max_error: f64,
    /// Quadric error of the last collapse.
    pub last_error: f64,
    /// Priority cost of the last collapse.
    pub last_cost: f64,
    pub stop: StopReason,
    /// Topological vertices per kind at the start: Manifold, Border, Seam, Complex, Locked.
    pub kinds: [usize; 5],
    /// How few vertices the mesh can be reduced to, as far as this run knows: the result's count when
    /// the engine stopped for want of a legal collapse, else a lower bound, the vertices that may never
    /// move (non-manifold or locked, and those no face uses), which is most of what a mesh that a deeper
    /// reduction cannot take to its target keeps (a double-sided sheet keeps all). Measured: going on to
    /// the true floor instead cost 1.2x the pre-decimation at 95% and 2.2x at 50%.
    #[serde(default)]
    pub floor: usize,
}

/// The result of [`simplify`].
#[derive(Clone, Debug)]
pub struct Simplified {
    /// The reduced mesh: surviving vertices in original order with exact attributes, surviving
    /// triangles in original order.
    pub mesh: Mesh,
    /// The collapses, in original vertex ids; `history.replay(original)` gives `mesh` again.
    pub history: History,
    /// Per output triangle, its index in the input (increasing), e.g. for
    /// [`crate::mesh::surviving_primitives`].
    pub triangle_source: Vec<u32>,
    pub report: Report,
}

/// Reduce `mesh` to at most `target_vertices` vertices (or as far as legal collapses go) with the
/// default [`Options`]. Vertices are counted as the output has them: every wedge of a seam, and
/// vertices no triangle uses (they never move), count. A seam collapse removes two vertices at once, so
/// the result may be one below the target. A closed genus-0 mesh goes down to a tetrahedron; an open
/// one keeps at least one triangle.
pub fn simplify<P: Priority + ?Sized>(mesh: &Mesh, target_vertices: usize, priority: &mut P) -> Simplified {
    simplify_with(mesh, target_vertices, priority, &Options::default())
}

/// [`simplify`] with explicit options.
pub fn simplify_with<P: Priority + ?Sized>(
    mesh: &Mesh,
    target_vertices: usize,
    priority: &mut P,
    options: &Options,
) -> Simplified {
    engine::run(mesh, target_vertices, priority, options)
}

/// The accumulated quadric of every topological vertex of `mesh` before any collapse (face planes and
/// open-edge planes, as the engine builds them), indexed by vertex id; non-representatives hold zero.
pub fn vertex_quadrics(mesh: &Mesh, options: &Options) -> Vec<Quadric> {
    let topo = crate::mesh::Topology::of(mesh);
    engine::initial_quadrics(mesh.positions(), mesh.triangles(), &topo, options.border_weight)
}
