//! Pre-decimation (ALGORITHM.md section 2): every mesh of the imported scene above the vertex threshold is
//! reduced by quadric-error half-edge collapses to `(1 - r) V` vertices, giving the small proxy that the
//! importance is gathered on, and the collapse history that maps its values back to the originals.
//!
//! Meshes are streamed from and to the store one at a time per worker, and run in parallel only while
//! their estimated working sets fit the memory limit ([`MemoryBudget`]). A mesh that fails is reported and
//! skipped; the others go on. Meshes that are not reduced share the original's geometry file (files are
//! never modified, so sharing is safe), which costs no space.

use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use super::batch::{committed_before, Batches};
use super::params::{PredecimateParams, StageParams};
use crate::budget::MemoryBudget;
use crate::decimate::{simplify, QuadricPriority, StopReason};
use crate::error::{Error, Result, Setting};
use crate::mesh::Mesh;
use crate::store::{Generation, GenerationWriter, MeshEntry, MeshStatus, Store};
use crate::util::Progress;

/// Default `--vertex-threshold`: meshes with at most this many vertices are never reduced.
pub const DEFAULT_VERTEX_THRESHOLD: u64 = 100;

/// Largest quadric error of a collapse that still counts as exact (rounding of a plane through the
/// vertices; real surface error is many orders above).
pub const EXACT_ERROR: f64 = 1e-20;

/// The meshes whose proxy in predecimate generation `g` is exact (see [`run`]).
pub fn exact_proxies(g: &crate::store::Generation) -> Vec<u32> {
    match StageParams::of(g) {
        Ok(StageParams::Predecimate(p)) => p.exact.unwrap_or_default(),
        _ => Vec::new(),
    }
}

/// The stop reason of a mesh that a resumed stage found committed by the run it resumes.
pub const RESUMED: &str = "committed before the interruption";

/// Whether the proxy of a mesh just reduced is exact: it reached its target and every collapse had zero
/// quadric error.
fn is_exact(entry: &MeshEntry, m: &MeshReport) -> bool {
    entry.history.is_some() && m.stop == "target" && m.error <= EXACT_ERROR
}

/// How much to reduce.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum Target {
    /// Fraction of the vertices removed from every reducible mesh, in [0, 1).
    Reduction(f64),
    /// Vertices left in the whole scene's reducible meshes.
    SceneVertices(u64),
}

impl Target {
    /// The fraction of the vertices this target removes from reducible meshes holding `reducible_vertices`
    /// in all; a reduction outside [0, 1) is a usage error.
    pub fn reduction(self, reducible_vertices: u64) -> Result<f64> {
        match self {
            Target::Reduction(r) if (0.0..1.0).contains(&r) => Ok(r),
            Target::Reduction(r) => Err(Error::invalid(
                Setting::Reduction,
                format!("must be in [0, 1), not {r}"),
            )),
            Target::SceneVertices(_) if reducible_vertices == 0 => Ok(0.0),
            Target::SceneVertices(n) => Ok((1.0 - n as f64 / reducible_vertices as f64).clamp(0.0, 1.0)),
        }
    }
}

/// Whether a mesh takes part in reductions: it has geometry and more vertices than the threshold (the
/// others are kept whole, here and in every later reduction).
pub fn is_reducible(e: &MeshEntry, vertex_threshold: u64) -> bool {
    e.geometry.is_some() && e.vertex_count > vertex_threshold
}

/// Vertices of the reducible meshes of `g`.
pub fn reducible_vertices(g: &Generation, vertex_threshold: u64) -> u64 {
    g.meshes
        .iter()
        .filter(|e| is_reducible(e, vertex_threshold))
        .map(|e| e.vertex_count)
        .sum()
}

/// Options of the stage.
#[derive(Clone, Debug)]
pub struct Options {
    pub target: Target,
    pub vertex_threshold: u64,
    pub memory_limit: u64,
    pub quiet: bool,
}

/// What happened to one mesh.
#[derive(Clone, Debug, Serialize)]
pub struct MeshReport {
    pub mesh: u32,
    pub name: String,
    pub vertices_before: u64,
    pub vertices_after: u64,
    pub triangles_before: u64,
    pub triangles_after: u64,
    /// Largest quadric error of a collapse made.
    pub error: f64,
    /// `target`, `no-legal-collapse`, `below-threshold` or `failed: ...`.
    pub stop: String,
    /// Wall time of this mesh (not part of the result: it differs between runs).
    pub seconds: f64,
}

/// What the stage did.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub generation: u32,
    pub parent: u32,
    /// The reduction applied to every reducible mesh.
    pub reduction: f64,
    pub vertices_before: u64,
    pub vertices_after: u64,
    pub triangles_before: u64,
    pub triangles_after: u64,
    pub history_bytes: u64,
    pub failed: u64,
    pub meshes: Vec<MeshReport>,
    pub seconds: f64,
}

/// The record of the proxy `opts` asks for (its key: the outcome is not known yet).
pub fn params(store: &Store, opts: &Options) -> Result<PredecimateParams> {
    let g0 = store.generation(Some(0))?;
    Ok(PredecimateParams {
        reduction: opts.target.reduction(reducible_vertices(g0, opts.vertex_threshold))?,
        vertex_threshold: opts.vertex_threshold,
        exact: None,
    })
}

/// Pre-decimate generation 0 of `store` into a new generation.
pub fn run(store: &mut Store, opts: &Options) -> Result<Report> {
    let started = Instant::now();
    let key = params(store, opts)?;
    let source = store.generation(Some(0))?.clone();
    let scene = store.scene().clone();
    let reducible = |e: &MeshEntry| is_reducible(e, opts.vertex_threshold);
    let reduction = key.reduction;
    // A pre-decimation with this key that was interrupted goes on with the meshes it had not committed.
    let same = |g: &Generation| matches!(StageParams::of(g), Ok(StageParams::Predecimate(p)) if p.same_key(&key));
    let (gw, exact_before) = match store.resume_generation("predecimate", Some(source.id), same)? {
        Some(gw) => {
            let exact = exact_proxies(gw.generation());
            (gw, exact)
        }
        None => (
            store.begin_generation(
                "predecimate",
                Some(source.id),
                &StageParams::Predecimate(key.clone()).json(),
            )?,
            Vec::new(),
        ),
    };
    let before = committed_before(&gw, source.meshes.len());
    let budget = MemoryBudget::new(opts.memory_limit);
    let total: u64 = source.meshes.iter().map(|e| e.vertex_count).sum();
    let progress = Progress::new("predecimate", total, false, opts.quiet);

    let shared: &Store = store;
    let record = |exact: &[u32]| {
        StageParams::Predecimate(PredecimateParams {
            exact: Some(exact.to_vec()),
            ..key.clone()
        })
        .json()
    };
    let batches = Batches::new(shared, &gw, "predecimate", exact_before.clone(), record);
    let results: Vec<(MeshEntry, MeshReport, u64)> = source
        .meshes
        .par_iter()
        .map(|e| -> Result<(MeshEntry, MeshReport, u64)> {
            let t0 = Instant::now();
            let name = scene.meshes[e.mesh as usize].name.clone();
            let mut report = MeshReport {
                mesh: e.mesh,
                name: name.clone(),
                vertices_before: e.vertex_count,
                vertices_after: e.vertex_count,
                triangles_before: e.triangle_count,
                triangles_after: e.triangle_count,
                error: 0.0,
                stop: "below-threshold".into(),
                seconds: 0.0,
            };
            if let Some(done) = &before[e.mesh as usize] {
                // Committed by the run this one resumes.
                report.vertices_after = done.vertex_count;
                report.triangles_after = done.triangle_count;
                report.stop = RESUMED.into();
                progress.inc(e.vertex_count);
                return Ok((done.clone(), report, 0));
            }
            let outcome = if reducible(e) {
                let target = ((1.0 - reduction) * e.vertex_count as f64).ceil() as u64;
                reduce_one(shared, &gw, e, target.max(4), &budget, &mut report)
            } else {
                if e.geometry.is_none() {
                    report.stop = "failed in an earlier stage".into();
                }
                // Not reduced: the proxy is the original itself.
                Ok((
                    MeshEntry {
                        history: None,
                        ..e.clone()
                    },
                    0,
                ))
            };
            progress.inc(e.vertex_count);
            report.seconds = t0.elapsed().as_secs_f64();
            let (entry, hbytes) = match outcome {
                Ok(x) => x,
                Err(err) => {
                    report.stop = format!("failed: {err}");
                    (
                        MeshEntry::without_geometry(e.mesh, MeshStatus::Failed(err.to_string())),
                        0,
                    )
                }
            };
            batches.finished(&entry, is_exact(&entry, &report))?;
            Ok((entry, report, hbytes))
        })
        .collect::<Result<_>>()?;
    progress.finish();
    let commits = batches.commits();
    drop(batches);

    let mut gw = gw;
    gw.set_progress_commits(commits);
    // Proxies as exact as their originals (every collapse had zero quadric error: flat or straight parts
    // only) bound what their meshes need, which the reduction's budgets use as caps.
    let mut exact: Vec<u32> = results
        .iter()
        .filter(|(entry, m, _)| is_exact(entry, m) || (m.stop == RESUMED && exact_before.contains(&entry.mesh)))
        .map(|(entry, _, _)| entry.mesh)
        .collect();
    exact.sort_unstable();
    gw.set_params(
        &StageParams::Predecimate(PredecimateParams {
            exact: Some(exact),
            ..key
        })
        .json(),
    );
    let mut report = Report {
        generation: gw.id(),
        parent: source.id,
        reduction,
        vertices_before: 0,
        vertices_after: 0,
        triangles_before: 0,
        triangles_after: 0,
        history_bytes: 0,
        failed: 0,
        meshes: Vec::with_capacity(results.len()),
        seconds: 0.0,
    };
    for (entry, m, hbytes) in results {
        report.vertices_before += m.vertices_before;
        report.vertices_after += entry.vertex_count;
        report.triangles_before += m.triangles_before;
        report.triangles_after += entry.triangle_count;
        report.history_bytes += hbytes;
        report.failed += u64::from(matches!(entry.status, MeshStatus::Failed(_)));
        gw.add(entry);
        report.meshes.push(m);
    }
    store.commit(gw)?;
    report.seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

/// Reduce one mesh to `target` vertices and write its proxy geometry and history.
fn reduce_one(
    store: &Store,
    gw: &GenerationWriter,
    e: &MeshEntry,
    target: u64,
    budget: &MemoryBudget,
    report: &mut MeshReport,
) -> Result<(MeshEntry, u64)> {
    let _grant = budget.acquire(
        &format!("mesh '{}'", report.name),
        crate::budget::memory::estimate::decimation(e.vertex_count, e.triangle_count),
    )?;
    let reader = store.mesh_reader(e)?;
    let meta = reader.meta().clone();
    let mesh = Mesh::read(&reader)?;
    drop(reader);
    let out = simplify(&mesh, target as usize, &mut QuadricPriority);
    drop(mesh);
    let (entry, hbytes) = super::write_reduced(gw, e, &meta, &out)?;
    report.vertices_after = entry.vertex_count;
    report.triangles_after = entry.triangle_count;
    report.error = out.report.max_error;
    report.stop = match out.report.stop {
        StopReason::TargetReached => "target".into(),
        StopReason::NoLegalCollapse => "no-legal-collapse".into(),
    };
    Ok((entry, hbytes))
}

impl Report {
    /// The report as text: a line per mesh and the totals.
    pub fn text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "generation {} (predecimate from {}): reduction {:.3}",
            self.generation, self.parent, self.reduction
        );
        let _ = writeln!(
            s,
            "  {:<24} {:>10} {:>10} {:>10} {:>10} {:>10} {:>8}  stop",
            "mesh", "verts", "-> verts", "tris", "-> tris", "error", "seconds"
        );
        for m in self.meshes.iter().take(50) {
            let _ = writeln!(
                s,
                "  {:<24} {:>10} {:>10} {:>10} {:>10} {:>10.3e} {:>8.3}  {}",
                m.name.chars().take(24).collect::<String>(),
                m.vertices_before,
                m.vertices_after,
                m.triangles_before,
                m.triangles_after,
                m.error,
                m.seconds,
                m.stop
            );
        }
        if self.meshes.len() > 50 {
            let _ = writeln!(s, "  ... and {} more (see --json)", self.meshes.len() - 50);
        }
        let _ = writeln!(
            s,
            "total: {} -> {} vertices, {} -> {} triangles, histories {} bytes, {} failed, {:.2} s",
            self.vertices_before,
            self.vertices_after,
            self.triangles_before,
            self.triangles_after,
            self.history_bytes,
            self.failed,
            self.seconds
        );
        s
    }
}
