//! Pre-decimation (ALGORITHM.md section 2): every mesh of the imported scene above the vertex threshold is
//! reduced by quadric-error half-edge collapses to `(1 - r) V` vertices, giving the small proxy that the
//! importance is gathered on, and the collapse history that maps its values back to the originals.
//!
//! Meshes are streamed from and to the store one at a time per worker, and run in parallel only while
//! their estimated working sets fit the memory limit ([`MemoryBudget`]). A mesh that fails is reported and
//! skipped; the others go on. Meshes that are not reduced share the original's geometry file (files are
//! never modified, so sharing is safe), which costs no space.

use std::time::Instant;

use serde::Serialize;

use super::batch::Batches;
use super::params::{PredecimateParams, StageParams};
use super::pass::{collect, table, Mark, MeshPass, MeshStage, Priority, Select, Work};
pub use super::pass::{MeshReport, Totals, RESUMED};
use super::tasks::{fold, not_prepared, scoped, scoped_vertices, shard_work, Scope};
use crate::budget::MemoryBudget;
use crate::decimate::StopReason;
use crate::error::{Error, Result, Setting};
use crate::store::{Generation, MeshEntry, Store};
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

/// `(mesh, vertices)` for the meshes of predecimate generation `g` that cannot be reduced below
/// `vertices` (more than 4; [`PredecimateParams::floors`]), in mesh order.
pub fn floors(g: &crate::store::Generation) -> Vec<(u32, u64)> {
    match StageParams::of(g) {
        Ok(StageParams::Predecimate(p)) => p
            .floors
            .unwrap_or_default()
            .iter()
            .filter_map(|&[m, v]| Some((u32::try_from(m).ok()?, v)))
            .collect(),
        _ => Vec::new(),
    }
}

/// The stop reason of an emitter kept whole ([`emitters`]).
pub const EMITTER: &str = "emitter: kept whole (--reduce-emitters reduces it)";

/// Floors at or below this are not recorded: a closed genus-0 mesh goes down to a tetrahedron, and
/// the budgets never go below `min_vertices` (4) anyway.
const FLOOR_RECORDED_ABOVE: u64 = 4;

/// What the pre-decimation's parameters record of a finished mesh.
fn mark_of(entry: &MeshEntry, m: &MeshReport) -> Option<Mark> {
    let mark = Mark {
        exact: is_exact(entry, m),
        floor: m.floor.filter(|&f| f > FLOOR_RECORDED_ABOVE),
    };
    (mark != Mark::default()).then_some(mark)
}

/// The marks recorded in the parameters of a pre-decimation in progress.
fn marks_of(g: &crate::store::Generation) -> Vec<(u32, Mark)> {
    let mut marks: std::collections::BTreeMap<u32, Mark> = std::collections::BTreeMap::new();
    for m in exact_proxies(g) {
        marks.entry(m).or_default().exact = true;
    }
    for (m, f) in floors(g) {
        marks.entry(m).or_default().floor = Some(f);
    }
    marks.into_iter().collect()
}

/// The parameters `key` with the outcome `marks` (in mesh order).
fn with_marks(key: &PredecimateParams, marks: &[(u32, Mark)]) -> String {
    let exact: Vec<u32> = marks.iter().filter(|(_, m)| m.exact).map(|(i, _)| *i).collect();
    let floors: Vec<[u64; 2]> = marks
        .iter()
        .filter_map(|(i, m)| m.floor.map(|f| [*i as u64, f]))
        .collect();
    StageParams::Predecimate(PredecimateParams {
        exact: Some(exact),
        floors: (!floors.is_empty()).then_some(floors),
        ..key.clone()
    })
    .json()
}

/// Whether the proxy of a mesh just reduced is exact: it reached its target and every collapse had zero
/// quadric error.
fn is_exact(entry: &MeshEntry, m: &MeshReport) -> bool {
    entry.history.is_some() && m.stop == StopReason::TargetReached.as_str() && m.error <= EXACT_ERROR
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
/// others are kept whole, here and in every later reduction), and is not in `kept_whole` ([`emitters`]).
pub fn is_reducible(e: &MeshEntry, vertex_threshold: u64, kept_whole: &[u32]) -> bool {
    e.geometry.is_some() && e.vertex_count > vertex_threshold && kept_whole.binary_search(&e.mesh).is_err()
}

/// Vertices of the reducible meshes of `g`.
pub fn reducible_vertices(g: &Generation, vertex_threshold: u64, kept_whole: &[u32]) -> u64 {
    g.meshes
        .iter()
        .filter(|e| is_reducible(e, vertex_threshold, kept_whole))
        .map(|e| e.vertex_count)
        .sum()
}

/// The meshes of the import that emit light (a primitive whose material's emissive factor and strength
/// are not zero), in mesh order. Their shape is the scene's lighting: the proxy keeps them whole, so
/// that importance is gathered under the original's light, and so does a reduction unless it is asked
/// to reduce them (`--reduce-emitters`). A mesh's file is opened only when some material emits.
pub fn emitters(store: &Store) -> Result<Vec<u32>> {
    let scene = store.scene();
    let emits = |m: &Option<u32>| {
        m.and_then(|m| scene.materials.get(m as usize))
            .is_some_and(|m| m.emissive_strength > 0.0 && m.emissive.iter().any(|&c| c > 0.0))
    };
    if !scene
        .materials
        .iter()
        .any(|m| m.emissive_strength > 0.0 && m.emissive.iter().any(|&c| c > 0.0))
    {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    for e in &store.generation(Some(0))?.meshes {
        if e.geometry.is_some()
            && store
                .mesh_reader(e)?
                .meta()
                .primitives
                .iter()
                .any(|p| emits(&p.material))
        {
            out.push(e.mesh);
        }
    }
    Ok(out)
}

/// Options of the stage.
#[derive(Clone, Debug)]
pub struct Options {
    pub target: Target,
    pub vertex_threshold: u64,
    pub memory_limit: u64,
    pub quiet: bool,
}

/// What the stage did.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub generation: u32,
    pub parent: u32,
    /// The reduction applied to every reducible mesh.
    pub reduction: f64,
    #[serde(flatten)]
    pub totals: Totals,
    pub meshes: Vec<MeshReport>,
    /// Meshes left to the tasks ([`super::tasks::Scope::Prepare`]); the stage is finished when none are.
    #[serde(skip_serializing_if = "is_zero")]
    pub pending: u64,
    pub seconds: f64,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

/// The record of the proxy `opts` asks for (its key: the outcome is not known yet).
pub fn params(store: &Store, opts: &Options) -> Result<PredecimateParams> {
    let g0 = store.generation(Some(0))?;
    let kept = emitters(store)?;
    Ok(PredecimateParams {
        reduction: opts
            .target
            .reduction(reducible_vertices(g0, opts.vertex_threshold, &kept))?,
        vertex_threshold: opts.vertex_threshold,
        exact: None,
        floors: None,
        kept_whole: (!kept.is_empty()).then_some(kept),
    })
}

/// Pre-decimate generation 0 of `store` into a new generation.
pub fn run(store: &mut Store, opts: &Options) -> Result<Report> {
    run_in(store, opts, &Scope::All)
}

/// [`run`] in `scope` ([`super::tasks`]): the whole stage, its committer, or one shard. The report of a
/// stage left unfinished counts its `pending` meshes.
pub fn run_in(store: &mut Store, opts: &Options, scope: &Scope) -> Result<Report> {
    let started = Instant::now();
    let key = params(store, opts)?;
    let source = store.generation(Some(0))?.clone();
    let reduction = key.reduction;
    // A pre-decimation with this key that was interrupted goes on with the meshes it had not committed.
    let same = |g: &Generation| matches!(StageParams::of(g), Ok(StageParams::Predecimate(p)) if p.same_key(&key));
    let (mut gw, mut marks_before, recorded) = match scope {
        Scope::Shard(_) => {
            let g = store
                .in_progress("predecimate", Some(source.id), same)
                .ok_or_else(|| not_prepared("predecimate"))?;
            (store.attempt_writer(g)?, Vec::new(), super::tasks::recorded(store, g)?)
        }
        _ => match store.resume_generation("predecimate", Some(source.id), same)? {
            Some(gw) => {
                let marks = marks_of(gw.generation());
                (gw, marks, Vec::new())
            }
            None => (
                store.begin_generation(
                    "predecimate",
                    Some(source.id),
                    &StageParams::Predecimate(key.clone()).json(),
                )?,
                Vec::new(),
                Vec::new(),
            ),
        },
    };
    // The committer (and a local run after tasks) folds what the tasks recorded.
    if !matches!(scope, Scope::Shard(_)) {
        for (mesh, note) in fold(store, &mut gw, opts.quiet)? {
            if let Ok(m) = serde_json::from_str::<Mark>(&note) {
                marks_before.push((mesh, m));
            }
        }
        marks_before.sort_unstable_by_key(|m| m.0);
    }
    let (before, shard) = scoped(&gw, &source.meshes, recorded, scope);
    let budget = MemoryBudget::new(opts.memory_limit);
    let total = scoped_vertices(&source.meshes, &shard, scope);
    let title = match scope {
        Scope::Shard(k) => format!("predecimate {k}"),
        _ => "predecimate".into(),
    };
    let progress = Progress::new(&title, total, false, opts.quiet);

    let shared: &Store = store;
    let record = |marks: &[(u32, Mark)]| with_marks(&key, marks);
    let batches = match scope {
        Scope::Shard(k) => Batches::for_task(shared, &gw, "predecimate", *k, shard_work(&shard, &before)),
        _ => Batches::new(shared, &gw, "predecimate", marks_before.clone(), record),
    };
    let pass = MeshPass {
        store: shared,
        gw: &gw,
        memory: &budget,
        batches: &batches,
        before: &before,
        progress: &progress,
        select: Select::of(scope, &shard),
    };
    let results = pass.run(
        &source.meshes,
        &Proxy {
            reduction,
            vertex_threshold: opts.vertex_threshold,
            kept_whole: key.kept_whole.clone().unwrap_or_default(),
        },
    )?;
    progress.finish();
    batches.write_record(true)?;
    let commits = batches.commits();
    drop(batches);

    let mut gw = gw;
    gw.set_progress_commits(commits);
    // Proxies as exact as their originals (every collapse had zero quadric error: flat or straight parts
    // only) bound what their meshes need, which the reduction's budgets use as caps; floors bound how
    // few they can have.
    let mut marks: Vec<(u32, Mark)> = results
        .iter()
        .filter_map(|(entry, m, _)| {
            let mark = if m.stop == RESUMED {
                marks_before.iter().find(|x| x.0 == entry.mesh).map(|x| x.1)
            } else {
                mark_of(entry, m)
            };
            mark.map(|x| (entry.mesh, x))
        })
        .collect();
    marks.sort_unstable_by_key(|m| m.0);
    let pending = (source.meshes.len() - results.len()) as u64;
    let generation = gw.id();
    let (totals, meshes) = if matches!(scope, Scope::Shard(_)) {
        collect(&mut gw, results)
    } else if pending > 0 {
        // The committer leaves the meshes that need decimation to the tasks.
        let done: Vec<MeshEntry> = results.iter().map(|(e, _, _)| e.clone()).collect();
        store.commit_progress(&gw, with_marks(&key, &marks), &done, &[], commits)?;
        collect(&mut gw, results)
    } else {
        gw.set_params(&with_marks(&key, &marks));
        let c = collect(&mut gw, results);
        store.commit(gw)?;
        c
    };
    Ok(Report {
        generation,
        parent: source.id,
        reduction,
        totals,
        meshes,
        pending,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// The pre-decimation's decision per mesh: `(1 - r) V` vertices by quadric error alone.
struct Proxy {
    reduction: f64,
    vertex_threshold: u64,
    /// The emitters ([`emitters`]).
    kept_whole: Vec<u32>,
}

impl MeshStage for Proxy {
    fn work(&self, _: usize, e: &MeshEntry, report: &mut MeshReport) -> Work {
        if self.kept_whole.binary_search(&e.mesh).is_ok() {
            return Work::Keep(EMITTER.into());
        }
        if !is_reducible(e, self.vertex_threshold, &[]) {
            // Not reduced: the proxy is the original itself.
            return Work::Keep("below-threshold".into());
        }
        let target = (((1.0 - self.reduction) * e.vertex_count as f64).ceil() as u64).max(4);
        report.budget = target;
        Work::Reduce {
            target,
            memory: crate::budget::memory::estimate::decimation(e.vertex_count, e.triangle_count),
        }
    }

    fn priority(&self, _: usize, _: &MeshEntry) -> Result<Priority> {
        Ok(Priority::Quadric)
    }

    fn mark(&self, entry: &MeshEntry, report: &MeshReport) -> Option<Mark> {
        mark_of(entry, report)
    }
}

impl Report {
    /// The report as text: a line per mesh and the totals.
    pub fn text(&self) -> String {
        format!(
            "generation {} (predecimate from {}): reduction {:.3}\n{}",
            self.generation,
            self.parent,
            self.reduction,
            table(&self.meshes, &self.totals, self.seconds)
        )
    }
}
