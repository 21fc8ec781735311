//! The per-mesh pass that pre-decimation (ALGORITHM.md section 2) and the importance-driven reduction
//! (sections 5 to 7) share: for every mesh of the originals, in parallel within the memory limit, read
//! it, simplify it to its target with the stage's priority, write it with its history, and report it in
//! one table. The two stages differ only in what they decide per mesh (`MeshStage`): the target and the
//! priority (quadric error alone, or `sqrt(error * R(v0))` from the importance mapped to the originals).
//!
//! The pass also carries what every stage over many meshes needs: meshes committed by an interrupted run
//! are taken as they are (`batch`), finished meshes are committed in batches, a mesh that fails
//! is reported and left without geometry while the others go on.

use std::time::Instant;

use std::sync::atomic::{AtomicU64, Ordering};

use rayon::prelude::*;
use serde::Serialize;

use super::batch::Batches;
use super::write_reduced;
use crate::budget::MemoryBudget;
use crate::decimate::{simplify, ImportancePriority, QuadricPriority, Simplified, StopReason};
use crate::error::{Error, Result};
use crate::mesh::Mesh;
use crate::store::{GenerationWriter, MeshEntry, MeshStatus, Store};
use crate::util::Progress;

/// The floor of `D` as a fraction of the mesh's mean (ALGORITHM.md section 7).
pub const IMPORTANCE_FLOOR: f64 = 1e-3;

/// The stop reason of a mesh that a resumed stage found committed by the run it resumes.
pub const RESUMED: &str = "committed before the interruption";

/// What happened to one mesh in a per-mesh stage: the one row of both stages' tables.
#[derive(Clone, Debug, Serialize)]
pub struct MeshReport {
    pub mesh: u32,
    pub name: String,
    pub vertices_before: u64,
    pub vertices_after: u64,
    pub triangles_before: u64,
    pub triangles_after: u64,
    /// The vertex target `K_M` (the original count for meshes not reduced).
    pub budget: u64,
    /// `B(M)` with the mode's weights (0 in geometric mode); only a reduction has it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub budget_importance: Option<f64>,
    /// `K_M / K` for reducible meshes, 0 for the others; only a reduction has it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub budget_share: Option<f64>,
    /// Largest quadric error of a collapse made.
    pub error: f64,
    /// `target`, `no-legal-collapse`, `below-threshold`, `culled`, `failed: ...` or [`RESUMED`].
    pub stop: String,
    /// How few vertices the mesh can be reduced to ([`crate::decimate::Report::floor`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub floor: Option<u64>,
    /// Why a reduced mesh has more vertices than its budget, when it does.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub short_of_budget: Option<String>,
    /// Cells per pass, for a mesh too large for memory reduced in cells ([`super::cells`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cells: Option<Vec<usize>>,
    /// Wall time of this mesh (not part of the result: it differs between runs).
    pub seconds: f64,
}

/// The priority a mesh is simplified with.
pub(super) enum Priority {
    /// Quadric error alone.
    Quadric,
    /// Quadric error weighted by `D` per original vertex.
    Importance(Vec<f64>),
    /// `D` alone, without quadrics (RGG15, [`ImportancePriority::without_quadrics`]).
    ImportanceOnly(Vec<f64>),
}

/// What a stage's parameters record of a finished mesh, when it records anything (the pre-decimation:
/// an exact proxy, and the floor of a mesh that legal collapses cannot take down to 4 vertices).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
pub(crate) struct Mark {
    pub exact: bool,
    pub floor: Option<u64>,
}

/// What a stage decides for one mesh.
pub(super) enum Work {
    /// Simplify to `target` vertices within a working set of `memory` bytes.
    Reduce { target: u64, memory: u64 },
    /// Keep the source mesh as it is, with this stop reason.
    Keep(String),
    /// Leave the mesh without geometry.
    Drop { stop: String, status: MeshStatus },
    /// Take this entry of an earlier generation as it is (its files are shared), with the row's error,
    /// floor and stop reason: a later round of a reduction whose budget for the mesh did not change.
    Reuse {
        entry: MeshEntry,
        error: f64,
        floor: Option<u64>,
        stop: String,
    },
}

/// One per-mesh stage: what it does with each mesh.
pub(super) trait MeshStage: Sync {
    /// The work for mesh `i` (`e` its source entry), with the report's budget columns filled in.
    fn work(&self, i: usize, e: &MeshEntry, report: &mut MeshReport) -> Work;
    /// The priority of mesh `i` (`e` its source entry), made after its memory is granted and before the
    /// mesh is read.
    fn priority(&self, i: usize, e: &MeshEntry) -> Result<Priority>;
    /// The importance of mesh `i` reduced in cells ([`super::cells`]): `D` per original vertex and
    /// whether quadrics weigh in, or none for the quadric priority. By default from
    /// [`MeshStage::priority`]; a stage whose `D` is large overrides it to build less.
    fn cell_importance(&self, i: usize, e: &MeshEntry) -> Result<Option<(Vec<f32>, bool)>> {
        Ok(match self.priority(i, e)? {
            Priority::Quadric => None,
            Priority::Importance(d) => Some((d.iter().map(|&x| x as f32).collect(), true)),
            Priority::ImportanceOnly(d) => Some((d.iter().map(|&x| x as f32).collect(), false)),
        })
    }

    /// What the stage's parameters record of a finished mesh, if anything.
    fn mark(&self, _entry: &MeshEntry, _report: &MeshReport) -> Option<Mark> {
        None
    }
}

/// Where a pass reads and writes, the memory it runs in, and how it commits and reports progress.
pub(super) struct MeshPass<'a> {
    pub store: &'a Store,
    pub gw: &'a GenerationWriter,
    pub memory: &'a MemoryBudget,
    pub batches: &'a Batches<'a>,
    /// The entries an interrupted run committed, by mesh.
    pub before: &'a [Option<MeshEntry>],
    pub progress: &'a Progress,
    /// The meshes this pass does ([`super::tasks`]); the others are left out of its outcomes.
    pub select: Select<'a>,
}

/// Which meshes a pass does.
#[derive(Clone, Copy)]
pub(super) enum Select<'a> {
    All,
    /// Only those that need no decimation, and those done before (the committer, [`super::tasks::Scope`]).
    Cheap,
    /// Only those marked (one task's shard).
    Only(&'a [bool]),
}

impl Select<'_> {
    /// What a pass selecting by `scope` does, where `shard` marks the shard's meshes.
    pub fn of<'a>(scope: &super::tasks::Scope, shard: &'a [bool]) -> Select<'a> {
        match scope {
            super::tasks::Scope::All => Select::All,
            super::tasks::Scope::Prepare => Select::Cheap,
            super::tasks::Scope::Shard(_) => Select::Only(shard),
        }
    }
}

/// The outcome of one mesh: its entry, its row, and the bytes of the history written.
pub(super) type Outcome = (MeshEntry, MeshReport, u64);

impl MeshPass<'_> {
    /// Run `stage` over `source` (the entries of the originals, or of the generation the stage reads).
    pub fn run(&self, source: &[MeshEntry], stage: &impl MeshStage) -> Result<Vec<Outcome>> {
        let names = &self.store.scene().meshes;
        let outcomes: Vec<Option<Outcome>> = source
            .par_iter()
            .enumerate()
            .map(|(i, e)| {
                if let Select::Only(only) = self.select {
                    if !only.get(i).copied().unwrap_or(false) {
                        return Ok(None);
                    }
                }
                let t0 = Instant::now();
                let name = names.get(e.mesh as usize).map_or("", |m| m.name.as_str());
                let mut report = MeshReport {
                    mesh: e.mesh,
                    name: name.to_string(),
                    vertices_before: e.vertex_count,
                    vertices_after: e.vertex_count,
                    triangles_before: e.triangle_count,
                    triangles_after: e.triangle_count,
                    budget: e.vertex_count,
                    budget_importance: None,
                    budget_share: None,
                    error: 0.0,
                    stop: "below-threshold".into(),
                    floor: None,
                    short_of_budget: None,
                    cells: None,
                    seconds: 0.0,
                };
                let work = stage.work(i, e, &mut report);
                if let Some(done) = self.before.get(i).and_then(Option::as_ref) {
                    report.vertices_after = done.vertex_count;
                    report.triangles_after = done.triangle_count;
                    report.stop = RESUMED.into();
                    self.progress.inc(e.vertex_count);
                    return Ok(Some((done.clone(), report, 0)));
                }
                if matches!((self.select, &work), (Select::Cheap, Work::Reduce { .. })) {
                    return Ok(None);
                }
                let drop = |stop: String, status: MeshStatus, report: &mut MeshReport| {
                    report.stop = stop;
                    report.vertices_after = 0;
                    report.triangles_after = 0;
                    (MeshEntry::without_geometry(e.mesh, status), 0)
                };
                // Vertices a mesh reduced in cells has already counted in the progress, cell by cell.
                let shown = AtomicU64::new(0);
                let (entry, history_bytes) = match work {
                    Work::Reduce { target, memory } => {
                        match self.reduce((i, e), (target, memory), stage, &mut report, &shown) {
                            Ok(x) => x,
                            Err(err) => drop(
                                format!("failed: {err}"),
                                MeshStatus::Failed(err.to_string()),
                                &mut report,
                            ),
                        }
                    }
                    Work::Drop { stop, status } => drop(stop, status, &mut report),
                    Work::Reuse {
                        entry,
                        error,
                        floor,
                        stop,
                    } => {
                        report.vertices_after = entry.vertex_count;
                        report.triangles_after = entry.triangle_count;
                        report.error = error;
                        report.floor = floor;
                        report.stop = stop;
                        (entry, 0)
                    }
                    Work::Keep(stop) => {
                        report.stop = if e.geometry.is_none() {
                            "failed in an earlier stage".into()
                        } else {
                            stop
                        };
                        // The source mesh itself: its files are shared, never modified.
                        let keep = MeshEntry {
                            history: None,
                            importance: None,
                            ..e.clone()
                        };
                        (keep, 0)
                    }
                };
                self.progress
                    .inc(e.vertex_count.saturating_sub(shown.load(Ordering::Relaxed)));
                report.seconds = t0.elapsed().as_secs_f64();
                self.batches.finished(&entry, stage.mark(&entry, &report))?;
                Ok(Some((entry, report, history_bytes)))
            })
            .collect::<Result<_>>()?;
        Ok(outcomes.into_iter().flatten().collect())
    }

    /// Simplify mesh `i` to `target` vertices within `memory` bytes and write it with its history.
    fn reduce(
        &self,
        (i, e): (usize, &MeshEntry),
        (target, memory): (u64, u64),
        stage: &impl MeshStage,
        report: &mut MeshReport,
        shown: &AtomicU64,
    ) -> Result<(MeshEntry, u64)> {
        if memory > self.memory.limit() {
            // It does not fit whole: in cells ([`super::cells`]).
            return self.reduce_in_cells(i, e, target, stage, report, shown);
        }
        let _grant = self.memory.acquire(&format!("mesh '{}'", report.name), memory)?;
        let priority = stage.priority(i, e)?;
        let reader = self.store.mesh_reader(e)?;
        let meta = reader.meta().clone();
        let mesh = Mesh::read(&reader)?;
        // The originals have no sources; a mesh made from a derived one names the originals through it.
        let base_sources = reader.sources()?;
        drop(reader);
        let out: Simplified = match priority {
            Priority::Quadric => simplify(&mesh, target as usize, &mut QuadricPriority),
            Priority::Importance(d) => simplify_by_importance(&mesh, target, d, true),
            Priority::ImportanceOnly(d) => simplify_by_importance(&mesh, target, d, false),
        };
        drop(mesh);
        let (entry, history_bytes) = write_reduced(self.gw, e, &meta, &base_sources, &out)?;
        report.vertices_after = entry.vertex_count;
        report.triangles_after = entry.triangle_count;
        report.error = out.report.max_error;
        report.floor = Some(out.report.floor as u64);
        if out.report.stop == StopReason::NoLegalCollapse && entry.vertex_count > target {
            let [_, _, _, complex, locked] = out.report.kinds;
            report.short_of_budget = Some(format!(
                "{} vertices for a budget of {target}: no legal collapse is left (a closed part stops at a \
                 tetrahedron; {complex} non-manifold and {locked} locked vertices may not move: corners of seams \
                 or creases, degenerate faces)",
                entry.vertex_count
            ));
        }
        report.stop = out.report.stop.as_str().into();
        Ok((entry, history_bytes))
    }
}

impl MeshPass<'_> {
    /// [`Self::reduce`] of a mesh too large for memory, in spatial cells ([`super::cells`]): the same
    /// outputs (geometry in original order, one history over the original vertices), streamed.
    fn reduce_in_cells(
        &self,
        i: usize,
        e: &MeshEntry,
        target: u64,
        stage: &impl MeshStage,
        report: &mut MeshReport,
        shown: &AtomicU64,
    ) -> Result<(MeshEntry, u64)> {
        use super::cells::{self, CellJob, CellMesh, CellTriangle, CellVertex};
        let reader = self.store.mesh_reader(e)?;
        let meta = reader.meta().clone();
        if meta.has_sources {
            return Err(Error::mesh(
                &meta.name,
                "is too large for memory and not an original: only originals are reduced in cells",
            ));
        }
        let n = u32::try_from(meta.vertex_count)
            .map_err(|_| Error::mesh(&meta.name, "has more vertices than 32-bit indices name"))?;
        let held = cells::held_bytes(meta.vertex_count);
        let _grant = self.memory.acquire(&format!("mesh '{}'", report.name), held)?;
        let priority = stage.cell_importance(i, e)?;
        let d_bytes = priority.as_ref().map_or(0, |(d, _)| 4 * d.len() as u64);
        let _d_grant = self.memory.acquire(&format!("mesh '{}'", report.name), d_bytes)?;
        let held = held + d_bytes;
        let importance = priority.as_ref().map(|(d, q)| (d.as_slice(), *q));
        // Mapping `D` freed the proxy's geometry and densities: give them back before the cells start.
        crate::util::mmap::trim_heap();
        // Room for two cells at once whatever the thread count, so that the cells (and the output) are
        // the same on any number of threads; more threads wait for memory.
        let cell_vertices = (self.memory.limit().saturating_sub(held) / 2 / cells::CELL_VERTEX_BYTES).max(256);
        // A folder of ours; one a killed run left for this mesh goes first.
        let scratch = crate::util::scratch::create_dir(&self.gw.file(e.mesh, "cells").0)?;
        let job = CellJob {
            mesh: CellMesh {
                name: meta.name.clone(),
                vertex_count: n,
                has_normals: meta.has_normals,
                has_uvs: meta.has_uvs,
                has_extras: !meta.attributes.is_empty(),
                bounds_min: meta.bounds_min,
                bounds_max: meta.bounds_max,
            },
            target,
            cell_vertices,
            memory: self.memory,
            scratch: scratch.path(),
            importance,
            progress: Some((self.progress, shown)),
        };
        let out = cells::reduce(&job, &cells::StoreSource { reader: &reader })?;
        drop(priority);

        // The geometry, in original order.
        let mut w = self.gw.mesh_writer(e.mesh, &meta.name)?;
        w.set_uv_origin(meta.uv_origin);
        let (mut p, mut nr, mut t, mut ids) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        // The survivors' output indices for the triangles, marked as they stream past (a bit each).
        let mut survivors = cells::Bits::new(n);
        out.vertices(&mut |vs: &[CellVertex]| {
            p.clear();
            p.extend(vs.iter().map(|v| v.position));
            w.push_positions(&p)?;
            if meta.has_normals {
                nr.clear();
                nr.extend(vs.iter().map(|v| v.normal));
                w.push_normals(&nr)?;
            }
            if meta.has_uvs {
                t.clear();
                t.extend(vs.iter().map(|v| v.uv));
                w.push_uvs(&t)?;
            }
            ids.clear();
            ids.extend(vs.iter().map(|v| v.id));
            ids.iter().for_each(|&id| survivors.set(id));
            w.push_sources(&ids)
        })?;
        let rank = cells::Rank::new(survivors);
        let prims = &meta.primitives;
        let mut at = 0usize;
        let mut begun = false;
        let mut tris: Vec<[u32; 3]> = Vec::new();
        out.triangles(&mut |ts: &[CellTriangle]| {
            for tri in ts {
                let src = tri.source as u64;
                let mut moved = !begun;
                while at + 1 < prims.len() && src >= prims[at].first_triangle + prims[at].triangle_count {
                    at += 1;
                    moved = true;
                }
                if moved {
                    w.push_triangles(&tris)?;
                    tris.clear();
                    w.begin_primitive(prims.get(at).and_then(|p| p.material));
                    begun = true;
                }
                let mut v = [0u32; 3];
                for (o, &g) in v.iter_mut().zip(&tri.v) {
                    *o = rank
                        .of(g)
                        .ok_or_else(|| Error::mesh(&meta.name, "a triangle names a vertex that did not survive"))?;
                }
                tris.push(v);
            }
            w.push_triangles(&tris)?;
            tris.clear();
            Ok(())
        })?;
        drop(rank);
        let mut h = crate::history::PairWriter::create_packable(&self.gw.file(e.mesh, "hist").0)?;
        out.pairs(&mut |ps: &[[u32; 2]]| ps.iter().try_for_each(|&[r, k]| h.push(r, k)))?;
        let (hrel, history_bytes) = self.gw.place(e.mesh, "hist", h.finish(meta.vertex_count)?)?;
        let (entry, _, _) = self.gw.finish_geometry(e.mesh, w, Some(hrel))?;
        let r = out.report.clone();
        out.remove();
        drop(scratch);
        report.vertices_after = entry.vertex_count;
        report.triangles_after = entry.triangle_count;
        report.error = r.max_error;
        report.floor = Some(r.floor);
        report.stop = if r.reached {
            StopReason::TargetReached
        } else {
            StopReason::NoLegalCollapse
        }
        .as_str()
        .into();
        report.cells = Some(r.cells.clone());
        if !r.reached && entry.vertex_count > target {
            report.short_of_budget = Some(format!(
                "{} vertices for a budget of {target}: some of its {} cells had no legal collapse left",
                entry.vertex_count,
                r.cells.last().copied().unwrap_or(0)
            ));
        }
        Ok((entry, history_bytes))
    }
}

/// Simplify `mesh` to `target` vertices by the importance `D` per vertex, with or without quadrics.
fn simplify_by_importance(mesh: &Mesh, target: u64, d: Vec<f64>, quadrics: bool) -> Simplified {
    let all: Vec<u32> = (0..mesh.vertex_count() as u32).collect();
    let mut priority = match quadrics {
        true => ImportancePriority::new(d, &all, IMPORTANCE_FLOOR),
        false => ImportancePriority::without_quadrics(d, &all, IMPORTANCE_FLOOR),
    };
    drop(all);
    simplify(mesh, target as usize, &mut priority)
}

/// What a per-mesh stage adds up to.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Totals {
    pub vertices_before: u64,
    pub vertices_after: u64,
    pub triangles_before: u64,
    pub triangles_after: u64,
    pub history_bytes: u64,
    pub failed: u64,
    pub culled: u64,
    /// Meshes left above their budget (no legal collapse was left).
    pub short_of_budget: u64,
}

/// Add the outcomes into `gw` in mesh order, with their totals and rows.
pub(super) fn collect(gw: &mut GenerationWriter, results: Vec<Outcome>) -> (Totals, Vec<MeshReport>) {
    let mut t = Totals::default();
    let mut rows = Vec::with_capacity(results.len());
    for (entry, m, history_bytes) in results {
        t.vertices_before += m.vertices_before;
        t.vertices_after += entry.vertex_count;
        t.triangles_before += m.triangles_before;
        t.triangles_after += entry.triangle_count;
        t.history_bytes += history_bytes;
        t.failed += u64::from(matches!(entry.status, MeshStatus::Failed(_)));
        t.culled += u64::from(matches!(entry.status, MeshStatus::Culled));
        t.short_of_budget += u64::from(m.short_of_budget.is_some());
        gw.add(entry);
        rows.push(m);
    }
    (t, rows)
}

/// The rows shown in text; the rest are in `--json`.
const ROWS_SHOWN: usize = 50;

/// The one table of both stages: a line per mesh (budget share and `B(M)` where the stage has them) and
/// the totals.
pub fn table(rows: &[MeshReport], t: &Totals, seconds: f64) -> String {
    use std::fmt::Write;
    let budgets = rows.iter().any(|m| m.budget_share.is_some());
    let mut s = String::new();
    let columns = if budgets {
        format!("{:>8}{:>11}", "share", "B(M)")
    } else {
        String::new()
    };
    let _ = writeln!(
        s,
        "  {:<24} {:>10} {:>10} {:>10} {:>10} {:>10}{columns} {:>10} {:>8}  stop",
        "mesh", "verts", "budget", "-> verts", "tris", "-> tris", "error", "seconds"
    );
    for m in rows.iter().take(ROWS_SHOWN) {
        let columns = match (m.budget_share, m.budget_importance) {
            (Some(share), Some(b)) => format!(" {:>6.1}% {b:>10.3e}", 100.0 * share),
            _ if budgets => format!("{:>8}{:>11}", "", ""),
            _ => String::new(),
        };
        let _ = writeln!(
            s,
            "  {:<24} {:>10} {:>10} {:>10} {:>10} {:>10}{columns} {:>10.3e} {:>8.3}  {}",
            m.name.chars().take(24).collect::<String>(),
            m.vertices_before,
            m.budget,
            m.vertices_after,
            m.triangles_before,
            m.triangles_after,
            m.error,
            m.seconds,
            m.stop
        );
    }
    if rows.len() > ROWS_SHOWN {
        let _ = writeln!(s, "  ... and {} more (see --json)", rows.len() - ROWS_SHOWN);
    }
    let short = match t.short_of_budget {
        0 => String::new(),
        n => format!(", {n} above budget"),
    };
    let _ = writeln!(
        s,
        "total: {} -> {} vertices, {} -> {} triangles, histories {} bytes, {} culled, {} failed{short}, {seconds:.2} s",
        t.vertices_before, t.vertices_after, t.triangles_before, t.triangles_after, t.history_bytes, t.culled, t.failed
    );
    s
}
