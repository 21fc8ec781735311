//! The collapse engine behind [`super::simplify`]; the phases and rules are in the parent module's docs.
//!
//! Working state is flat arrays indexed by vertex or face id. Each topological vertex owns a range of
//! `adj`: one incidence record per live face around it, holding the face and the two other corners in
//! fan order (as meshoptimizer's edge adjacency does), so walking a fan never touches the face array.
//! A collapse writes the kept vertex's merged range at the end of `adj` (compacted when dead ranges make
//! up half of it, so there is no allocation per collapse) and rewrites the records that name the
//! removed vertex, which are all in the ranges of its old neighbours: every record names live vertices,
//! so a fan walk reads records and nothing else. (Forward links resolved on reading, as before, cost
//! a load and a data-dependent branch per corner read, every time; the rewrite is one branch-free pass
//! over a few records per collapse.) Wedges have forward links (`wfwd`): the face array keeps its
//! input wedge ids, is read only for vertices with several wedges, and the output's corners are
//! resolved at the end. Neighbour sets are gathered with a stamp (a vertex is "in the set" when its
//! stamp equals the current epoch), so no set is ever cleared. The per-vertex words touched for every
//! neighbour (position, stamp, slot, wedge link, kind, target) share one 64-byte record.
//!
//! Speed (issue #3), beyond the layout:
//! - the queue ([`super::heap::Queue`]) keys the quadric priority by a coarse cost bucket and then the
//!   vertex id ([`EARLY_SHIFT`]) for the first 80% of the collapses, so they sweep the mesh in memory
//!   order within a bucket and the working set stays in cache, and in exact order (a heap) for the rest;
//!   a priority that reads the ring switches at a fixed fraction of the mesh instead
//!   ([`RING_EXACT_BELOW`]), so that its order does not depend on the target (the reduction's second
//!   round relies on it: a mesh stuck above its target is what a reduction to its floor makes);
//! - a priority that reads the ring but whose costs scale with its ring term ([`Priority::rescale`],
//!   the importance priority) has the kept vertex's neighbours' best costs rescaled after a collapse
//!   instead of every candidate ranked again ([`Engine::rerank_ring`]): the same collapses (tested
//!   against ranking again), and the importance-driven engine went from 3x to 1.4-1.8x the quadric
//!   one on the horse, fandisk and bunny (issue 15), 1.27-1.5x with the coarse buckets above;
//! - quadrics are stored in f32 relative to their own vertex ([`LocalQuadric`]): half the bytes of the
//!   f64 global form, and more precise than a global f32 form;
//! - a Manifold vertex's candidates are the next corners of its records (one closed fan: each
//!   neighbour once, every edge interior), so ranking it, or looking for its cheapest legal
//!   candidate, needs no neighbour set;
//! - a vertex whose cheapest candidate was illegal has its other candidates screened by the
//!   orientation rule, in a form linear in the candidate, before the full check (vertices at sharp
//!   creases often have no legal collapse at all, and refusing each candidate by a full check was
//!   most of the checks);
//! - branch-free where the outcome is data: the records' rewrite, the link condition's count, the
//!   copy of the merged fan (callgrind's branch model counted 400k mispredictions in one 6 ms fandisk
//!   run before, roughly a third of its time);
//! - setup skips the second weld when the mesh has no attributes (merging duplicates is then the
//!   weld), and the topology's fan records, allocated with room for the merged fans, are the engine's
//!   fans.

use super::heap::Queue;
use super::quadric::{cross, dot, f64x3, sub, LocalQuadric, Quadric, Wide};
use super::{Options, Priority, Report, Simplified, StopReason};
use crate::history::History;
use crate::mesh::{weld, FanFace, Mesh, Topology, VertexKind};

const NEXT: [usize; 3] = [1, 2, 0];
const PREV: [usize; 3] = [2, 0, 1];

/// Heap key resolution for the quadric priority: the key keeps the cost's f32 bits above `shift`
/// (sign, exponent and `23 - shift` mantissa bits), so costs within one bucket (a factor of 2^(2^(shift -
/// 23)) wide: 16 for 25, 2 for 23) are taken in vertex-id order. Inputs number their vertices coherently,
/// so within a bucket the engine sweeps the mesh in memory order instead of jumping to a random place
/// for every collapse, and its working set stays in cache (the dragon's collapse loop runs about 1.9x
/// faster). Order within a bucket does not matter much while the errors are far below the final ones,
/// so the first [`EARLY_FRACTION`] of the collapses use wide buckets (measured: mean Hausdorff error
/// within 5% of the exact order, sometimes below it, on bunny, horse, fandisk and dragon at 90% and 99%;
/// 27 bits, a factor of 256, costs 2-5x the error) and the rest the exact order ([`LATE_SHIFT`] 0: the
/// queue becomes the heap). Buckets in the late phase, even a factor of 1.19 narrow, swept a regular
/// tessellation row by row where its costs are near-equal: on the figure-1 scene plain quadric
/// decimation at 95% nearly doubled its image error (RMSE 0.0035 -> 0.0065), with the same mean
/// Hausdorff error on the bench meshes; the exact late phase brings it back (0.0035) for about 5-10%
/// of the time on the large meshes.
const EARLY_SHIFT: u32 = 25;
const LATE_SHIFT: u32 = 0;
const EARLY_FRACTION: f64 = 0.8;
/// A priority that reads the ring (importance) takes coarse buckets until this fraction of the vertices
/// the mesh started with is left, and the exact order below it: a switch that does not depend on the
/// target, so that a reduction to a lower target goes through the same collapses first (the reduction's
/// second round reuses a mesh stuck above its budget as the reduction to its floor). At the default 90%
/// reduction it is 89% of the collapses. The importance engine went from 1.4-1.8x the quadric one's time
/// to 1.27-1.29x on the horse and bunny (1.5x on the small fandisk), and from 1.9-2.2x to 1.04-1.11x on
/// the dragon (issue 15, item 1); at 0.3 it was 1.3-1.5x and 1.16-1.18x. The image error of full mode
/// on the figure-1 and fidelity scenes is lower than with the exact order or within the spread of seeds
/// (docs/fidelity.md); the environment-lit figure-1 scene's 10% higher RMSE with one importance seed was
/// that seed's: over four importance seeds and two render seeds the two orders give 0.00138 each.
const RING_EXACT_BELOW: f64 = 0.2;

/// A moved face must keep `|n|^2 > DEGENERATE * |e1|^2 |e2|^2`, i.e. the sine of its angle at the moved
/// corner above 1e-6: zero-area faces and numerically zero slivers are both refused.
const DEGENERATE: f64 = 1e-12;

/// Every plane the initial quadrics are made of, with the topological vertices it goes to: per
/// non-degenerate face its unit normal through its first corner, weighted by its area (to its three
/// corners); per open edge the constraint plane that contains the edge and is perpendicular to its face,
/// through the edge's first end, weighted `border_weight |e|^2` (to both ends). Planes of zero or
/// non-finite size are left out.
fn for_each_plane(
    pos: &[[f32; 3]],
    tris: &[[u32; 3]],
    topo: &Topology,
    border_weight: f64,
    mut add: impl FnMut(&[u32], [f64; 3], [f64; 3], f64),
) {
    let reps = |t: &[u32; 3]| {
        [
            topo.remap[t[0] as usize],
            topo.remap[t[1] as usize],
            topo.remap[t[2] as usize],
        ]
    };
    let unit = |n: [f64; 3]| {
        let len = dot(n, n).sqrt();
        (len != 0.0 && len.is_finite()).then(|| ([n[0] / len, n[1] / len, n[2] / len], len))
    };
    for t in tris {
        let r = reps(t);
        if r[0] == r[1] || r[1] == r[2] || r[0] == r[2] {
            continue;
        }
        let p0 = f64x3(pos[r[0] as usize]);
        let n = cross(sub(f64x3(pos[r[1] as usize]), p0), sub(f64x3(pos[r[2] as usize]), p0));
        if let Some((n, len)) = unit(n) {
            add(&r, n, p0, 0.5 * len);
        }
    }
    for &(f, c) in &topo.border_edges {
        let r = reps(&tris[f as usize]);
        let c = c as usize;
        let (i0, i1, i2) = (r[c], r[NEXT[c]], r[PREV[c]]);
        let (p0, p1, p2) = (
            f64x3(pos[i0 as usize]),
            f64x3(pos[i1 as usize]),
            f64x3(pos[i2 as usize]),
        );
        let e = sub(p1, p0);
        if let Some((m, _)) = unit(cross(e, cross(e, sub(p2, p0)))) {
            add(&[i0, i1], m, p0, border_weight * dot(e, e));
        }
    }
}

/// Face planes (area-weighted) and open-edge planes ([`for_each_plane`]), accumulated per topological
/// vertex in the global f64 form.
pub(super) fn initial_quadrics(
    pos: &[[f32; 3]],
    tris: &[[u32; 3]],
    topo: &Topology,
    border_weight: f64,
) -> Vec<Quadric> {
    let mut q = vec![Quadric::default(); pos.len()];
    for_each_plane(pos, tris, topo, border_weight, |vs, n, p, w| {
        let pq = Quadric::from_plane(n, -dot(n, p), w);
        for &v in vs {
            q[v as usize].add(&pq);
        }
    });
    q
}

/// [`initial_quadrics`] in the engine's local form: per topological vertex, based at its position,
/// where its face and open-edge planes pass, so only `A` and `w` are non-zero. Into a compact array of
/// its own (copied into the vertex records in order afterwards): the face pass reads and writes
/// per-vertex data at random nearby ids, and 44-byte entries keep far more of it in cache than the
/// 128-byte records.
fn local_quadrics(pos: &[[f32; 3]], tris: &[[u32; 3]], topo: &Topology, border_weight: f64) -> Vec<LocalQuadric> {
    let mut q = vec![LocalQuadric::default(); pos.len()];
    for_each_plane(pos, tris, topo, border_weight, |vs, n, _, w| {
        let pq = LocalQuadric::plane(n, w);
        for &v in vs {
            q[v as usize].add_a(&pq);
        }
    });
    q
}

/// Everything the engine keeps per vertex id that is read whenever the vertex is visited, in one
/// 64-byte record (one cache line): the decimator jumps around the mesh, so each line it touches may be
/// a miss, and one line per vertex instead of one per array is what makes it fast. (The quadric, read
/// for the vertex itself and for the removed vertex's neighbours, is a separate 44-byte array: in a
/// 128-byte record with it the collapse loop was 5-15% slower, more lines per neighbour visited.) The same id space serves topological vertices (`pos` .. `kind`) and wedges (`wfwd`, `uses`).
#[derive(Clone, Copy, Debug)]
#[repr(C, align(64))]
struct Vert {
    pos: [f32; 3],
    stamp: u32,
    slot: u32,
    /// The wedge this wedge was mapped onto (itself while alive).
    wfwd: u32,
    /// Cheapest known collapse target, and its cost.
    target: u32,
    best_cost: f64,
    /// The ring term `best_cost` was computed with (a priority that reads the ring).
    term: f64,
    /// This vertex's range of `adj`.
    start: u32,
    len: u32,
    /// Corners referencing this wedge; a surviving wedge must keep at least one.
    uses: u32,
    kind: VertexKind,
    /// Whether the position has several wedges.
    multi: bool,
    in_stuck: bool,
    /// Whether `best_cost` is of the cheapest *legal* candidate ([`Engine::evaluate_full`]), cheaper
    /// ones having been refused: a collapse nearby can make them legal, so it is ranked again.
    refused: bool,
}

/// One face around a vertex v: the face and its corners after v, in order (`x` = next, `y` = previous);
/// the topology's fan records, taken over as they are.
type Inc = FanFace;

/// One neighbour of a gathered vertex v.
#[derive(Clone, Copy)]
struct RingEntry {
    v: u32,
    /// Faces shared with v.
    faces: u32,
    /// Wedge of v in the first shared face, and whether v's wedge differs between the shared faces.
    wedge: u32,
    wedge_differs: bool,
}

/// What a legality check found out about a collapse `a -> b`, for applying it.
#[derive(Clone, Copy, Default)]
struct Plan {
    /// Faces on the edge (1 on a border, 2 inside).
    ne: usize,
    edge_faces: [u32; 2],
    /// Opposite vertex of each edge face.
    opp: [u32; 2],
    /// Wedge of `a` and of `b` in each edge face: `wa[j]` maps onto `wb[j]`.
    wa: [u32; 2],
    wb: [u32; 2],
}

struct Engine<'a, P: Priority + ?Sized> {
    priority: &'a mut P,
    min_cos: f64,
    vs: Vec<Vert>,
    /// Faces in input wedge ids; current wedges are these resolved through `wfwd`.
    tris: Vec<[u32; 3]>,
    face_alive: Vec<bool>,
    remap: Vec<u32>,
    adj: Vec<Inc>,
    live_refs: usize,
    /// Accumulated quadric per vertex, based at its position.
    q: Vec<LocalQuadric>,
    queue: Queue,
    epoch: u32,
    /// Neighbours of the last gathered vertex, and `ring_ids` the same ids alone (what a priority sees).
    ring: Vec<RingEntry>,
    ring_ids: Vec<u32>,
    /// Whether the priority ignores the ring, so re-ranking can be narrow ([`Engine::rerank_fast`]).
    fast: bool,
    /// Whether its costs scale with its ring term, so a neighbour's best can be rescaled
    /// ([`Priority::rescale`], [`Engine::rerank_ring`]).
    rescales: bool,
    mean_error: bool,
    cands: Vec<(f64, u32)>,
    /// Scratch of [`Engine::evaluate_full`], per face `v x y` of the vertex: `x`, `y`, and the fold
    /// screen's `(x - y) × n` and `|n|^2` (relative to `v`).
    geo: Vec<(u32, u32, [f64; 3], f64)>,
    touched: Vec<u32>,
    /// Scratch of [`Engine::rerank_ring`]: the kept vertex's new neighbours.
    kept_ring: Vec<u32>,
    stuck: Vec<u32>,
    plan: Plan,
    /// `(a, b, collapses)` of the last legal check: the plan is valid while no collapse happened since.
    plan_for: (u32, u32, usize),
    /// Scratch of [`Engine::check`]: the faces of the removed vertex off the edge.
    around: Vec<[u32; 3]>,
    history: History,
    vertices: usize,
    collapses: usize,
    max_error: f64,
    last_error: f64,
    last_cost: f64,
}

/// Phases merge, topology and quadrics: the engine ready to rank, the source face of each working face,
/// the number of merged duplicates, the kind counts, and whether the mesh is flat-shaded.
fn setup<'a, P: Priority + ?Sized>(
    mesh: &'a Mesh,
    priority: &'a mut P,
    opts: &Options,
) -> (Engine<'a, P>, Vec<u32>, usize, [usize; 5], bool) {
    let pos = mesh.positions();
    let n = pos.len();
    let mut history = History::new(n);
    let mut vertices = n;

    // Phase: merge exact duplicates (recorded as the first pairs).
    let mut work: Vec<[u32; 3]> = Vec::with_capacity(mesh.triangle_count());
    let mut face_src: Vec<u32> = Vec::with_capacity(mesh.triangle_count());
    let mut merged = 0usize;
    // Without attributes a duplicate is a vertex at the same position: the merge is the weld, and
    // the merged mesh has one vertex per position, so its weld is the identity. A flat-shaded mesh's
    // normals are the geometry's ([`Mesh::flat_shaded`]): they do not split its vertices.
    let faces_flat = mesh.faces_flat();
    let normals = if faces_flat { None } else { mesh.normals() };
    let position_only = normals.is_none() && mesh.uvs().is_none() && mesh.extras_key().is_none();
    let mut welded = false;
    let mut flat = false;
    if opts.merge_duplicates {
        let mut dup = if position_only {
            welded = true;
            weld::position_remap(pos, mesh.triangles())
        } else {
            weld::duplicate_remap(pos, normals, mesh.uvs(), mesh.extras_key(), mesh.triangles())
        };
        for &v in &opts.pinned {
            if let Some(d) = dup.get_mut(v as usize) {
                // A pinned duplicate stays: its position is then welded as a seam.
                welded &= *d == v;
                *d = v;
            }
        }
        for (v, &d) in dup.iter().enumerate() {
            if d != v as u32 {
                // Merged without their normals: the mesh is flat-shaded ([`Mesh::flat_shaded`]).
                flat |= faces_flat && mesh.normals_differ(v as u32, d);
                history.push(v as u32, d);
                merged += 1;
            }
        }
        vertices -= merged;
        for (i, t) in mesh.triangles().iter().enumerate() {
            let m = [dup[t[0] as usize], dup[t[1] as usize], dup[t[2] as usize]];
            if m[0] != m[1] && m[1] != m[2] && m[0] != m[2] {
                work.push(m);
                face_src.push(i as u32);
            }
        }
    } else {
        flat = mesh.flat_shaded();
        work.extend_from_slice(mesh.triangles());
        face_src.extend(0..mesh.triangle_count() as u32);
    }

    // Phase: topology and quadrics.
    // Room for the merged fans collapses append until the first compaction ([`Engine::compact_lists`]).
    let spare = |records: usize| records + 8192;
    let remap = if welded {
        (0..n as u32).collect()
    } else {
        weld::position_remap(pos, &work)
    };
    let mut topo = Topology::build(pos, &work, remap, spare);
    // A pinned vertex locks its position: no wedge of it moves.
    for &v in &opts.pinned {
        if let Some(&r) = topo.remap.get(v as usize) {
            let mut w = r;
            loop {
                topo.kind[w as usize] = VertexKind::Locked;
                w = topo.wedge[w as usize];
                if w == r {
                    break;
                }
            }
        }
    }
    let q = local_quadrics(pos, &work, &topo, opts.border_weight);
    let kinds = topo.kind_counts();
    // The engine's fans are the topology's records (faces increasing within each vertex's range).
    let mut uses = vec![0u32; n];
    for &w in work.iter().flatten() {
        uses[w as usize] += 1;
    }
    let vs: Vec<Vert> = (0..n)
        .map(|v| Vert {
            pos: pos[v],
            stamp: 0,
            slot: 0,
            wfwd: v as u32,
            target: u32::MAX,
            best_cost: 0.0,
            term: 0.0,
            start: topo.offsets[v],
            len: topo.offsets[v + 1] - topo.offsets[v],
            uses: uses[v],
            kind: topo.kind[v],
            multi: topo.wedge[v] != v as u32,
            in_stuck: false,
            refused: false,
        })
        .collect();
    let Topology { remap, fans: adj, .. } = topo;
    let live_refs = adj.len();
    let fast = !priority.uses_ring();
    let rescales = priority.rescale(1.0, 1.0, 1.0).is_some();
    let coarse = priority.coarse_order();
    let e = Engine {
        priority,
        min_cos: opts.min_normal_cos,
        vs,
        face_alive: vec![true; work.len()],
        tris: work,
        remap,
        adj,
        live_refs,
        q,
        queue: Queue::new(n, if coarse { EARLY_SHIFT } else { 0 }),
        epoch: 0,
        ring: Vec::new(),
        ring_ids: Vec::new(),
        fast,
        rescales,
        mean_error: opts.mean_error,
        cands: Vec::new(),
        geo: Vec::new(),
        touched: Vec::new(),
        kept_ring: Vec::new(),
        stuck: Vec::new(),
        plan: Plan::default(),
        plan_for: (u32::MAX, u32::MAX, usize::MAX),
        around: Vec::new(),
        history,
        vertices,
        collapses: 0,
        max_error: 0.0,
        last_error: 0.0,
        last_cost: 0.0,
    };
    (e, face_src, merged, kinds, flat)
}

pub(super) fn run<P: Priority + ?Sized>(mesh: &Mesh, target: usize, priority: &mut P, opts: &Options) -> Simplified {
    let n = mesh.vertex_count();
    let (mut e, face_src, merged, kinds, flat) = setup(mesh, priority, opts);
    // No collapse removes a vertex that may not move (Complex, Locked) or that no face uses: a lower
    // bound of what the mesh can be reduced to.
    let movable = e.vs.iter().filter(|v| v.uses > 0 && v.kind.can_move()).count();
    let immovable = e.vertices - movable;

    // Phase: rank.
    for v in 0..n as u32 {
        if e.vs[v as usize].kind.can_move() && e.vs[v as usize].len > 0 {
            e.evaluate(v);
        }
    }

    // Phase: collapse.
    // Key resolution (see [`EARLY_SHIFT`]): coarse for the first collapses, exact for the last ones.
    // The quadric priority switches at a fraction of the collapses to go; a priority that reads the ring
    // at a fraction of the mesh ([`RING_EXACT_BELOW`]), so that its order does not depend on the target.
    let switch_at = if e.fast {
        let to_go = e.vertices.saturating_sub(target);
        e.vertices - (to_go as f64 * EARLY_FRACTION) as usize
    } else {
        (e.vertices as f64 * RING_EXACT_BELOW) as usize
    };
    let early = if e.priority.coarse_order() {
        EARLY_SHIFT
    } else {
        LATE_SHIFT
    };
    let stop = e.collapse_to(target, early, LATE_SHIFT, switch_at);

    // Phase: compact.
    let survivors = e.history.survivors();
    let mut out_tris = Vec::with_capacity(e.live_faces());
    let mut triangle_source = Vec::with_capacity(out_tris.capacity());
    for (f, &src) in face_src.iter().enumerate() {
        if e.face_alive[f] {
            let t = e.tris[f];
            out_tris.push([e.resolve_wedge(t[0]), e.resolve_wedge(t[1]), e.resolve_wedge(t[2])]);
            triangle_source.push(src);
        }
    }
    let out = mesh.compact_with(&survivors, &out_tris, flat);
    let report = Report {
        vertices: out.vertex_count(),
        triangles: out.triangle_count(),
        collapses: e.collapses,
        merged_duplicates: merged,
        max_error: e.max_error,
        last_error: e.last_error,
        last_cost: e.last_cost,
        stop,
        kinds,
        floor: match stop {
            StopReason::NoLegalCollapse => out.vertex_count(),
            StopReason::TargetReached => immovable.min(out.vertex_count()),
        },
    };
    Simplified {
        mesh: out,
        history: e.history,
        triangle_source,
        report,
    }
}

/// Whether the collapse `a -> b` of topological vertices is legal on the unreduced mesh (for tests).
#[cfg(test)]
pub(super) fn legal(mesh: &Mesh, a: u32, b: u32) -> bool {
    let mut p = super::QuadricPriority;
    let (mut e, ..) = setup(mesh, &mut p, &Options::default());
    e.check(a, b)
}

impl<P: Priority + ?Sized> Engine<'_, P> {
    /// The quadric error of moving `v` onto `b`: plain, or the weighted mean ([`Options::mean_error`]).
    #[inline(always)]
    /// Collapse the cheapest legal candidates until at most `target` vertices are left or no legal
    /// collapse is, with bucket keys of `early` bits while more than `switch_at` vertices are left and
    /// `late` bits from then on.
    fn collapse_to(&mut self, target: usize, early: u32, late: u32, switch_at: usize) -> StopReason {
        let mut late_keys = early == late;
        {
            let vs = &self.vs;
            self.queue.rekey(early, |v| vs[v as usize].best_cost);
        }
        loop {
            if !late_keys && self.vertices <= switch_at {
                late_keys = true;
                let vs = &self.vs;
                self.queue.rekey(late, |v| vs[v as usize].best_cost);
            }
            if self.vertices <= target {
                return StopReason::TargetReached;
            }
            let Some(a) = self.queue.peek() else {
                if self.rescan() {
                    continue;
                }
                return StopReason::NoLegalCollapse;
            };
            // The collapse reads both quadrics; fetch them while the check walks the fans.
            let b = self.vs[a as usize].target;
            if self.plan_for == (a, b, self.collapses) || self.check(a, b) {
                self.collapse(a, b);
            } else {
                self.evaluate_full(a);
            }
        }
    }

    fn error(&self, v: u32, b: u32) -> f64 {
        self.error_with(&self.q[v as usize].widen(), self.p(v), b)
    }

    /// [`Self::error`] with `v`'s quadric widened once for all its candidates (`q`, and `pv` its
    /// position).
    #[inline(always)]
    fn error_with(&self, q: &Wide, pv: [f64; 3], b: u32) -> f64 {
        let d = sub(self.p(b), pv);
        if self.mean_error {
            q.mean(d)
        } else {
            q.eval(d)
        }
    }

    #[inline]
    fn in_heap(&self, v: u32) -> bool {
        self.queue.contains(v)
    }

    #[inline]
    fn p(&self, v: u32) -> [f64; 3] {
        f64x3(self.vs[v as usize].pos)
    }

    fn live_faces(&self) -> usize {
        self.face_alive.iter().filter(|&&a| a).count()
    }

    /// A fresh stamp epoch; `epoch + 1` is free for a second mark within the same query.
    fn bump(&mut self) -> u32 {
        if self.epoch >= u32::MAX - 4 {
            self.vs.iter_mut().for_each(|h| h.stamp = 0);
            self.epoch = 0;
        }
        self.epoch += 2;
        self.epoch
    }

    /// The live wedge wedge `w` was mapped onto.
    #[inline]
    fn resolve_wedge(&mut self, mut w: u32) -> u32 {
        loop {
            let f = self.vs[w as usize].wfwd;
            if f == w {
                return w;
            }
            let ff = self.vs[f as usize].wfwd;
            self.vs[w as usize].wfwd = ff;
            w = ff;
        }
    }

    /// The wedge of topological vertex `v` in face `f` (v itself when it has one wedge).
    #[inline]
    fn wedge_of(&mut self, v: u32, f: u32) -> u32 {
        if !self.vs[v as usize].multi {
            return v;
        }
        let t = self.tris[f as usize];
        for w in t {
            let w = self.resolve_wedge(w);
            if self.remap[w as usize] == v {
                return w;
            }
        }
        v
    }

    /// The ring a priority sees: empty for a priority that does not read it.
    #[inline]
    fn ring_arg(&self) -> &[u32] {
        if self.fast {
            &[]
        } else {
            &self.ring_ids
        }
    }

    #[inline]
    fn range(&self, v: u32) -> std::ops::Range<usize> {
        let s = self.vs[v as usize].start as usize;
        s..s + self.vs[v as usize].len as usize
    }

    /// The distinct neighbours of `v` into `ring`, with per neighbour the number of shared faces, the
    /// wedge of `v` in the first of them, and whether `v`'s wedge differs between them.
    fn gather(&mut self, v: u32) {
        let e = self.bump();
        self.ring.clear();
        self.ring_ids.clear();
        let multi = self.vs[v as usize].multi;
        for i in self.range(v) {
            let inc = self.adj[i];
            let w = if multi { self.wedge_of(v, inc.f) } else { v };
            for u in [inc.x, inc.y] {
                let ui = u as usize;
                if self.vs[ui].stamp != e {
                    self.vs[ui].stamp = e;
                    self.vs[ui].slot = self.ring.len() as u32;
                    self.ring.push(RingEntry {
                        v: u,
                        faces: 1,
                        wedge: w,
                        wedge_differs: false,
                    });
                    self.ring_ids.push(u);
                } else if let Some(r) = self.ring.get_mut(self.vs[ui].slot as usize) {
                    r.faces += 1;
                    r.wedge_differs |= r.wedge != w;
                }
            }
        }
    }

    /// Whether ring entry `s` of `v` (after [`Self::gather`]) passes the cheap topological filter: kinds,
    /// and the edge being interior (Manifold), open (Border) or a seam edge (Seam).
    #[inline]
    fn candidate_ok(&self, v: u32, s: usize) -> bool {
        let r = self.ring[s];
        let kv = self.vs[v as usize].kind;
        if !kv.can_collapse_onto(self.vs[r.v as usize].kind) {
            return false;
        }
        match kv {
            VertexKind::Manifold => r.faces == 2,
            VertexKind::Border => r.faces == 1,
            VertexKind::Seam => r.faces == 2 && r.wedge_differs,
            _ => false,
        }
    }

    /// Offer `v`'s cheapest candidate to the heap, legality unchecked (it is checked when it reaches the top).
    fn evaluate(&mut self, v: u32) {
        let kv = self.vs[v as usize].kind;
        if !kv.can_move() {
            return;
        }
        let mut best = (f64::INFINITY, u32::MAX);
        if kv == VertexKind::Manifold {
            // One closed fan: every neighbour is the next corner of exactly one face, every edge is
            // interior and a Manifold vertex may collapse onto any kind, so each record's `x` is a
            // candidate and no neighbour set is needed (the ring is the records' `x`).
            let (q, pv) = (self.q[v as usize].widen(), self.p(v));
            let t = self.fan_term(v);
            self.vs[v as usize].term = t;
            for i in self.range(v) {
                let b = self.adj[i].x;
                let err = self.error_with(&q, pv, b);
                let cost = self.priority.cost(v, b, err, t);
                if cost < best.0 || best.1 == u32::MAX {
                    best = (cost, b);
                }
            }
            self.offer(v, best);
            return;
        }
        self.gather(v);
        let (q, pv) = (self.q[v as usize].widen(), self.p(v));
        let t = self.priority.ring_term(v, self.ring_arg());
        self.vs[v as usize].term = t;
        for s in 0..self.ring.len() {
            if !self.candidate_ok(v, s) {
                continue;
            }
            let b = self.ring[s].v;
            let err = self.error_with(&q, pv, b);
            let cost = self.priority.cost(v, b, err, t);
            if cost < best.0 || best.1 == u32::MAX {
                best = (cost, b);
            }
        }
        self.offer(v, best);
    }

    /// The ring term of a Manifold vertex `v`, its ring read from its records (no neighbour set).
    #[inline]
    fn fan_term(&mut self, v: u32) -> f64 {
        if self.fast {
            return self.priority.ring_term(v, &[]);
        }
        let mut ids = std::mem::take(&mut self.ring_ids);
        ids.clear();
        ids.extend(self.adj[self.range(v)].iter().map(|g| g.x));
        let t = self.priority.ring_term(v, &ids);
        self.ring_ids = ids;
        t
    }

    /// Put `v` into the heap with its best candidate `(cost, target)`, or take it out without one.
    #[inline]
    fn offer(&mut self, v: u32, best: (f64, u32)) {
        if best.1 == u32::MAX {
            self.queue.remove(v);
        } else {
            self.queue.set(v, best.0);
            self.vs[v as usize].target = best.1;
            self.vs[v as usize].best_cost = best.0;
            self.vs[v as usize].refused = false;
        }
    }

    /// Find `v`'s cheapest legal candidate; without one, `v` leaves the heap until its neighbourhood
    /// changes (or the final rescan).
    fn evaluate_full(&mut self, v: u32) {
        // A Manifold vertex's candidates are its records' next corners (as in [`Self::evaluate`]), and
        // a priority that ignores the ring needs no neighbour set; otherwise the ring is gathered.
        let manifold = self.fast && self.vs[v as usize].kind == VertexKind::Manifold;
        if !manifold {
            self.gather(v);
        }
        // The orientation rule alone first, in a form linear in the candidate: a vertex that gets here
        // often has no legal candidate at all (every collapse folds a face), and this refuses those
        // candidates without a full check, an error or a sort each. Relative to `a = v`, a face
        // `a x y` has normal `n = x × y` and moved to `b` it has `(x - b) × (y - b) = n + b × (x - y)`,
        // so `n · n_new = |n|^2 + b · ((x - y) × n)`: three products per candidate and face once
        // `(x - y) × n` is known (the face-by-face test was a tenth of the engine's instructions on
        // fandisk, whose fans have up to 70 faces). It only screens: the survivors, cheapest first,
        // get the full check, whose exact test decides.
        let mut geo = std::mem::take(&mut self.geo);
        geo.clear();
        let pa = self.p(v);
        let screen = self.min_cos >= 0.0;
        for i in self.range(v) {
            let Inc { x, y, .. } = self.adj[i];
            let (px, py) = (sub(self.p(x), pa), sub(self.p(y), pa));
            let n = cross(px, py);
            let nn = dot(n, n);
            // A degenerate face (no normal) and a limit beyond 90 degrees screen nothing.
            let g = if nn > 0.0 && screen {
                cross(sub(px, py), n)
            } else {
                [0.0; 3]
            };
            geo.push((x, y, g, if nn > 0.0 && screen { nn } else { f64::INFINITY }));
        }
        let mut cands = std::mem::take(&mut self.cands);
        cands.clear();
        let q = self.q[v as usize].widen();
        let t = self.priority.ring_term(v, self.ring_arg());
        let count = if manifold { geo.len() } else { self.ring.len() };
        // Whether a candidate was refused (screened or illegal) that may be cheaper than the one found.
        let mut screened = false;
        for s in 0..count {
            let b = if manifold {
                geo[s].0
            } else if self.candidate_ok(v, s) {
                self.ring[s].v
            } else {
                continue;
            };
            let pb = sub(self.p(b), pa);
            let folds = geo
                .iter()
                .any(|&(x, y, g, nn)| x != b && y != b && nn + dot(pb, g) <= 0.0);
            if !folds {
                let err = self.error_with(&q, pa, b);
                cands.push((self.priority.cost(v, b, err, t), b));
            } else {
                screened = true;
            }
        }
        cands.sort_unstable_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
        let mut found = None;
        for (i, &(cost, b)) in cands.iter().enumerate() {
            if self.check(v, b) {
                found = Some((cost, b));
                screened |= i > 0;
                break;
            }
        }
        self.cands = cands;
        self.geo = geo;
        match found {
            Some((cost, b)) => {
                self.queue.set(v, cost);
                self.vs[v as usize].target = b;
                self.vs[v as usize].best_cost = cost;
                self.vs[v as usize].term = t;
                self.vs[v as usize].refused = screened;
            }
            None => {
                self.queue.remove(v);
                if !self.vs[v as usize].in_stuck {
                    self.vs[v as usize].in_stuck = true;
                    self.stuck.push(v);
                }
            }
        }
    }

    /// Give every vertex that had no legal collapse another look; true if one now has.
    fn rescan(&mut self) -> bool {
        let list = std::mem::take(&mut self.stuck);
        for &v in &list {
            self.vs[v as usize].in_stuck = false;
        }
        let mut any = false;
        for &v in &list {
            if self.vs[v as usize].kind.can_move() && self.vs[v as usize].len > 0 && !self.in_heap(v) {
                self.evaluate_full(v);
                any |= self.in_heap(v);
            }
        }
        any
    }

    /// All legality rules for `a -> b` (module docs of [`super`]); fills `self.plan` when legal.
    /// One pass over a's faces (edge faces, neighbour marks, geometry of the moved faces), one over b's
    /// (link condition), then the edge link and wedge counts from what the passes kept.
    fn check(&mut self, a: u32, b: u32) -> bool {
        self.plan_for = (u32::MAX, u32::MAX, usize::MAX);
        let ka = self.vs[a as usize].kind;
        if !ka.can_move() || !ka.can_collapse_onto(self.vs[b as usize].kind) || a == b {
            return false;
        }
        let e = self.bump();
        let multi_a = self.vs[a as usize].multi;
        let multi_b = self.vs[b as usize].multi;
        let pa = self.p(a);
        let pb = self.p(b);
        let mut plan = Plan::default();
        let mut around = std::mem::take(&mut self.around);
        around.clear();
        // In a closed fan (Manifold, Seam) every neighbour is the next corner of a record, so marking
        // the next corners marks them all; an open fan's last neighbour is only a previous corner.
        let open = ka == VertexKind::Border;
        for i in self.range(a) {
            let Inc { f, x, y } = self.adj[i];
            self.vs[x as usize].stamp = e;
            if open {
                self.vs[y as usize].stamp = e;
            }
            let w = if multi_a { self.wedge_of(a, f) } else { a };
            if x == b || y == b {
                if plan.ne == 2 {
                    self.around = around;
                    return false;
                }
                let j = plan.ne;
                plan.edge_faces[j] = f;
                plan.opp[j] = if x == b { y } else { x };
                plan.wa[j] = w;
                plan.wb[j] = if multi_b { self.wedge_of(b, f) } else { b };
                plan.ne += 1;
                continue;
            }
            around.push([x, y, w]);
            if !self.moved_face_ok(pa, pb, self.p(x), self.p(y)) {
                self.around = around;
                return false;
            }
        }
        let ok = self.check_rest(a, b, ka, &mut plan, &around);
        self.around = around;
        if ok {
            self.plan = plan;
            self.plan_for = (a, b, self.collapses);
        }
        ok
    }

    /// The geometric rule for a face `a x y` moved to `b x y`: not (nearly) degenerate, normal turned by
    /// less than the limit.
    #[inline(always)]
    fn moved_face_ok(&self, pa: [f64; 3], pb: [f64; 3], px: [f64; 3], py: [f64; 3]) -> bool {
        let (ex, ey) = (sub(px, pb), sub(py, pb));
        let n_new = cross(ex, ey);
        let nn = dot(n_new, n_new);
        if nn <= DEGENERATE * dot(ex, ex) * dot(ey, ey) {
            return false;
        }
        let n_old = cross(sub(px, pa), sub(py, pa));
        let no = dot(n_old, n_old);
        if no <= 0.0 {
            return true;
        }
        let c = dot(n_old, n_new);
        // The default 90-degree limit needs no square root.
        if self.min_cos == 0.0 {
            c > 0.0
        } else {
            c > self.min_cos * (no * nn).sqrt()
        }
    }

    /// The part of [`Self::check`] after the pass over a's faces; `around` holds `[x, y, wedge of a]` of
    /// every face of a off the edge.
    fn check_rest(&mut self, a: u32, b: u32, ka: VertexKind, plan: &mut Plan, around: &[[u32; 3]]) -> bool {
        let e = self.epoch;
        let ne = plan.ne;
        let edge_ok = match ka {
            VertexKind::Border => ne == 1,
            _ => ne == 2,
        };
        if !edge_ok || (ne == 2 && plan.opp[0] == plan.opp[1]) {
            return false;
        }
        // Wedges: consistent (a wedge goes to one wedge) and one-to-one (two go to two).
        if ne == 2 {
            let seam_edge = plan.wa[0] != plan.wa[1];
            if seam_edge != (ka == VertexKind::Seam) || seam_edge == (plan.wb[0] == plan.wb[1]) {
                return false;
            }
        }
        // Link condition: common neighbours are exactly the opposite vertices.
        let (c, d) = (plan.opp[0], if ne == 2 { plan.opp[1] } else { u32::MAX });
        let mut common = 0;
        let mut b_has_cd = false;
        let mut b_c_faces = 0;
        for i in self.range(b) {
            let Inc { x, y, .. } = self.adj[i];
            for u in [x, y] {
                // Branch-free (a neighbour of b is a neighbour of a about twice in ten): counted once,
                // its stamp moves on to `e + 1`.
                let stamp = &mut self.vs[u as usize].stamp;
                let hit = (u != a) & (*stamp == e);
                *stamp += hit as u32;
                common += hit as usize;
            }
            if ne == 2 {
                b_has_cd |= (x == c && y == d) || (x == d && y == c);
            } else if x == c || y == c {
                b_c_faces += 1;
            }
        }
        if common != ne {
            return false;
        }
        // Edge link: a face (a, c, d) and a face (b, c, d) would fold onto each other; on a border,
        // open edges a-c and b-c would leave c hanging.
        if ne == 2 {
            if b_has_cd
                && around
                    .iter()
                    .any(|r| (r[0] == c && r[1] == d) || (r[0] == d && r[1] == c))
            {
                return false;
            }
        } else if b_c_faces == 1 && !around.iter().any(|r| r[0] == c || r[1] == c) {
            return false;
        }
        // No surviving wedge may lose its last corner.
        for j in 0..ne {
            let wc = self.wedge_of(plan.opp[j], plan.edge_faces[j]);
            if self.vs[wc as usize].uses <= 1 {
                return false;
            }
            let (wa, wb) = (plan.wa[j], plan.wb[j]);
            let lost = (0..ne).filter(|&i| plan.wb[i] == wb).count() as u32;
            let gained = around.iter().filter(|r| r[2] == wa).count() as u32;
            if self.vs[wb as usize].uses + gained <= lost {
                return false;
            }
        }
        true
    }

    /// Apply the collapse `a -> b` checked by the last [`Self::check`], then re-rank b's neighbourhood.
    fn collapse(&mut self, a: u32, b: u32) {
        let plan = self.plan;
        // The old neighbours of a but b: the vertices whose records name a, and those that gain a
        // candidate or lose their target; the check left them in `around` and `plan.opp`.
        let mut touched = std::mem::take(&mut self.touched);
        touched.clear();
        if matches!(self.vs[a as usize].kind, VertexKind::Manifold | VertexKind::Seam) {
            // One closed fan: every neighbour is the next corner of exactly one record.
            let r = self.range(a);
            touched.extend(self.adj[r].iter().map(|g| g.x));
            if let Some(i) = touched.iter().position(|&u| u == b) {
                touched.swap_remove(i);
            }
        } else {
            let e = self.bump();
            self.vs[b as usize].stamp = e;
            let opp = &plan.opp[..plan.ne];
            for &u in self.around.iter().flat_map(|r| &r[..2]).chain(opp) {
                if self.vs[u as usize].stamp != e {
                    self.vs[u as usize].stamp = e;
                    touched.push(u);
                }
            }
        }
        let err = self.error(a, b);
        let qa = self.q[a as usize];
        let d = sub(self.p(b), self.p(a));
        self.q[b as usize].add_moved(&qa, d);
        let cost = self.vs[a as usize].best_cost;
        self.priority.on_collapse(a, b);
        self.collapses += 1;
        self.max_error = self.max_error.max(err);
        self.last_error = err;
        self.last_cost = cost;

        self.history.push(plan.wa[0], plan.wb[0]);
        self.vertices -= 1;
        if plan.ne == 2 && plan.wa[1] != plan.wa[0] {
            self.history.push(plan.wa[1], plan.wb[1]);
            self.vertices -= 1;
        }

        for j in 0..plan.ne {
            let f = plan.edge_faces[j];
            self.face_alive[f as usize] = false;
            // The face's current wedges: a's and b's are in the plan, and the opposite vertex's is
            // itself unless it has several (only then is the face array read).
            let c = plan.opp[j];
            let wc = self.wedge_of(c, f);
            for w in [plan.wa[j], plan.wb[j], wc] {
                self.vs[w as usize].uses -= 1;
            }
            let r = self.range(c);
            if let Some(i) = self.adj[r.clone()].iter().position(|g| g.f == f) {
                self.adj.swap(r.start + i, r.end - 1);
                self.vs[c as usize].len -= 1;
                self.live_refs -= 1;
            }
        }

        // The records that name a are those of a's faces in its neighbours' ranges; they now name b
        // (b's own faces with a are the edge faces, just removed). Branch-free: most records do not
        // name a, and which do is unpredictable.
        for &u in &touched {
            let r = self.range(u);
            for g in &mut self.adj[r] {
                g.x = if g.x == a { b } else { g.x };
                g.y = if g.y == a { b } else { g.y };
            }
        }
        self.touched = touched;

        // b's new fan: its own records and a's, in order, less the edge faces; copied, then compacted
        // without a branch per record (a filter mispredicted on every edge face, and memmove calls
        // for a handful of records cost more than the records).
        let (e0, e1) = (plan.edge_faces[0], plan.edge_faces[plan.ne - 1]);
        let start = self.adj.len();
        let mut from_a = start;
        for v in [b, a] {
            let r = self.range(v);
            let at = self.adj.len();
            for i in r {
                let g = self.adj[i];
                self.adj.push(g);
            }
            let mut k = at;
            for i in at..self.adj.len() {
                let g = self.adj[i];
                self.adj[k] = g;
                k += (g.f != e0 && g.f != e1) as usize;
            }
            self.adj.truncate(k);
            if v == b {
                from_a = k;
            }
        }
        // The moved faces' corners at a now use b's wedge on the same side.
        if self.vs[a as usize].multi {
            for i in from_a..self.adj.len() {
                let w = self.wedge_of(a, self.adj[i].f);
                let nw = if w == plan.wa[0] { plan.wb[0] } else { plan.wb[1] };
                self.vs[w as usize].uses -= 1;
                self.vs[nw as usize].uses += 1;
            }
        } else {
            let moved = (self.adj.len() - from_a) as u32;
            self.vs[a as usize].uses -= moved;
            self.vs[plan.wb[0] as usize].uses += moved;
        }
        // Faces that name a's wedges now resolve to b's.
        for j in 0..plan.ne {
            self.vs[plan.wa[j] as usize].wfwd = plan.wb[j];
        }
        let new_len = self.adj.len() - start;
        self.live_refs = self.live_refs + new_len - self.vs[a as usize].len as usize - self.vs[b as usize].len as usize;
        self.vs[b as usize].start = start as u32;
        self.vs[b as usize].len = new_len as u32;
        self.vs[a as usize].len = 0;
        self.vs[a as usize].kind = VertexKind::Locked;
        self.queue.remove(a);

        if self.fast {
            self.rerank_fast(a, b);
        } else {
            self.rerank_ring(a, b, &plan.opp[..plan.ne]);
        }

        if self.adj.len() > 2 * self.live_refs + 4096 {
            self.compact_lists();
        }
    }

    /// Re-rank after `a -> b` for a priority whose costs do not read the ring ([`Priority::uses_ring`]):
    /// b is evaluated again (its quadric and fan changed); an old neighbour u of a whose target was a
    /// is evaluated again; any other gains one candidate, u -> b, which replaces its target if cheaper.
    /// Nothing else can change: other costs depend only on their own quadric and target position.
    fn rerank_fast(&mut self, a: u32, b: u32) {
        let touched = std::mem::take(&mut self.touched);
        // b: its quadric grew and it gained a's neighbours, so it is evaluated again, now: its fan was
        // just walked by the check and merged, so it is in cache, while a key kept as a lower bound
        // (evaluated when it reaches the top) nearly always is evaluated anyway, from a cold cache
        // and with an extra heap pop.
        let kb = self.vs[b as usize].kind;
        if kb.can_move() {
            self.evaluate(b);
        }
        // a's other old neighbours: their costs are unchanged; they gain the candidate u -> b, which is
        // their best if it beats their key, and those whose target was a are evaluated again (now,
        // while their neighbourhood is in cache, for the same reason as b).
        for &u in &touched {
            let ku = self.vs[u as usize].kind;
            if !ku.can_move() {
                continue;
            }
            if !self.in_heap(u) {
                self.evaluate(u);
                continue;
            }
            let cost = if ku.can_collapse_onto(kb) && self.edge_ok(u, b) {
                self.priority
                    .cost(u, b, self.error(u, b), self.priority.ring_term(u, &[]))
            } else {
                f64::INFINITY
            };
            let vu = &mut self.vs[u as usize];
            if cost < vu.best_cost {
                vu.target = b;
                vu.best_cost = cost;
                self.queue.set(u, cost);
            } else if vu.target == a {
                self.evaluate(u);
            }
        }
        self.touched = touched;
    }

    /// Re-rank after `a -> b` for a priority that reads the ring: b and every neighbour of b are ranked
    /// again, unless the costs scale with the ring term ([`Priority::rescale`]; issue 15: ranking every
    /// neighbour again made the importance-driven reduction 3x the quadric one). Then b is evaluated again. A neighbour of b that was not a's keeps its
    /// faces and candidates (b did not move): only b's importance in its ring grew
    /// ([`Priority::ring_term_after`]), which scales all its costs alike, so its best is rescaled. An
    /// old neighbour of a whose target was a is evaluated again; any other has its ring term gathered
    /// again (it lost a and gained b), its best rescaled, and gains the candidate u -> b. Legality is
    /// checked when a vertex reaches the top, as always.
    fn rerank_ring(&mut self, a: u32, b: u32, opposite: &[u32]) {
        let touched = std::mem::take(&mut self.touched);
        let mut kept_ring = std::mem::take(&mut self.kept_ring);
        kept_ring.clear();
        if self.vs[b as usize].kind == VertexKind::Manifold {
            kept_ring.extend(self.adj[self.range(b)].iter().map(|g| g.x));
        } else {
            self.gather(b);
            kept_ring.extend(self.ring.iter().map(|r| r.v));
        }
        if self.vs[b as usize].kind.can_move() {
            self.evaluate(b);
        }
        for &u in &kept_ring {
            let ku = self.vs[u as usize].kind;
            if !ku.can_move() {
                continue;
            }
            if !self.rescales || !self.in_heap(u) || self.vs[u as usize].refused {
                self.evaluate(u);
                continue;
            }
            let (old, best) = (self.vs[u as usize].term, self.vs[u as usize].best_cost);
            let target = self.vs[u as usize].target;
            // The new ring term, and whether u gained the candidate u -> b.
            let term = if !touched.contains(&u) {
                self.priority
                    .ring_term_after(old, a, b, false, true)
                    .map(|t| (t, false))
            } else if target == a {
                None
            } else if ku == VertexKind::Manifold {
                // The link condition: a's and b's common neighbours are the edge's opposite vertices.
                // Those had b as a candidate already and keep their term; the others lost a, gained b
                // (and the candidate u -> b: a closed fan's every neighbour is a legal kind and edge).
                let opposite = opposite.contains(&u);
                self.priority
                    .ring_term_after(old, a, b, true, opposite)
                    .map(|t| (t, !opposite))
            } else {
                self.gather(u);
                let t = self.priority.ring_term(u, &self.ring_ids);
                let s = self.ring.iter().position(|r| r.v == b);
                Some((t, s.is_some_and(|s| self.candidate_ok(u, s))))
            };
            let rescaled = term.and_then(|(t, gained)| {
                let c = self.priority.rescale(best, old, t)?;
                let cb = if gained {
                    self.priority.cost(u, b, self.error(u, b), t)
                } else {
                    f64::INFINITY
                };
                Some(if cb < c { (t, cb, b) } else { (t, c, target) })
            });
            match rescaled {
                Some((t, c, target)) => {
                    let vu = &mut self.vs[u as usize];
                    vu.term = t;
                    vu.best_cost = c;
                    vu.target = target;
                    self.queue.set(u, c);
                }
                None => self.evaluate(u),
            }
        }
        self.kept_ring = kept_ring;
        self.touched = touched;
    }

    /// The cheap edge filter of [`Self::candidate_ok`] for one edge `u - b`, without gathering u's ring.
    fn edge_ok(&mut self, u: u32, b: u32) -> bool {
        let ku = self.vs[u as usize].kind;
        if ku == VertexKind::Manifold {
            return true;
        }
        let mut n = 0;
        let mut w = [u32::MAX; 2];
        for i in self.range(u) {
            let inc = self.adj[i];
            if inc.x == b || inc.y == b {
                if n < 2 {
                    w[n] = self.wedge_of(u, inc.f);
                }
                n += 1;
            }
        }
        match ku {
            VertexKind::Border => n == 1,
            VertexKind::Seam => n == 2 && w[0] != w[1],
            _ => false,
        }
    }

    /// Rewrite `adj` with only the live ranges.
    fn compact_lists(&mut self) {
        // Room for the ranges collapses append until the next compaction, so `adj` never reallocates.
        let mut out = Vec::with_capacity(2 * self.live_refs + 8192);
        for v in 0..self.vs.len() {
            let r = self.range(v as u32);
            self.vs[v].start = out.len() as u32;
            out.extend_from_slice(&self.adj[r]);
        }
        self.adj = out;
    }
}
