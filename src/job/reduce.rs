//! The importance-driven reduction (ALGORITHM.md sections 5 to 7; Bethe, Jendersie, Grosch 2020,
//! sections 3.3 and 3.4; Reich, Günther, Grosch 2015, section 4).
//!
//! From a generation `G` with importance attached (the proxy, or a reduced generation in a refinement
//! pass), every original mesh is reduced again, one mesh at a time:
//!
//! 1. **map** (section 5): the per-face accumulators of `G`'s mesh are combined into the density `I(T)`
//!    and the per-vertex `I(V)` on `G`'s geometry, and every original vertex takes `I(V)` of the vertex of
//!    `G` at the end of its collapse chain (`G`'s history maps the originals to `G`);
//! 2. **budget** (section 6): the scene target `K = (1 - r) sum V_M` over reducible meshes is split in
//!    proportion to `B(M)` ([`crate::budget::split`]); instances already added into one mesh's
//!    accumulators, so a mesh is budgeted once with the importance of all its instances;
//! 3. **reduce** (section 7): the original is streamed from the store and decimated to `K_M` with
//!    [`ImportancePriority`] (`sqrt(error * R(v0))`, the importance floor, mass kept), and written with its
//!    history (relative to the original) into the new generation.
//!
//! `mode = illumination` drops the shadow terms from the combination (RGG15 on a path tracer);
//! `mode = geometric` is quadric error alone with the same reduction for every mesh (no importance read).
//! Meshes run in parallel only while their estimated working sets fit the memory limit.

use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::batch::{committed_before, Batches};
use super::params::{ReduceParams, StageParams};
use super::pass::{collect, table, MeshPass, MeshReport, MeshStage, Priority, Totals, Work};
use super::predecimate::{is_reducible, reducible_vertices, Target};
use crate::budget::memory::estimate;
use crate::budget::{split, BudgetOptions, MemoryBudget, MeshDemand};
use crate::error::{Error, Hint, Result};
use crate::history::{self, History};
use crate::importance::{face_areas, vertex_densities, MeshImportance, Weights};
use crate::store::{Generation, MeshEntry, MeshStatus, Store};
use crate::util::Progress;

pub use super::pass::IMPORTANCE_FLOOR;

/// Which priority and budgets the reduction uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// View, irradiance and shadow importance (the paper).
    Full,
    /// View and irradiance importance only (RGG15 on a path tracer).
    Illumination,
    /// Quadric error alone, the same reduction for every mesh.
    Geometric,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Full => "full",
            Mode::Illumination => "illumination",
            Mode::Geometric => "geometric",
        }
    }
}

/// Options of the stage.
#[derive(Clone, Debug)]
pub struct Options {
    pub target: Target,
    pub mode: Mode,
    /// `gamma`, `lambda`, `delta`; `shadows` is set from the mode.
    pub weights: Weights,
    /// The generation whose importance drives the reduction (default: the latest with importance).
    pub source: Option<u32>,
    pub vertex_threshold: u64,
    pub min_vertices: u64,
    pub cull_invisible: bool,
    pub memory_limit: u64,
    pub quiet: bool,
    /// Name of the stage in the manifest: `reduce`, or `refine` for a refinement pass.
    pub stage: String,
    /// Accept a source in which no mesh has importance, keeping every mesh as it is: the job sets this
    /// after gathering on the source itself, when the tracer could take none of its meshes (it skipped and
    /// listed them). Otherwise such a source is refused, as one on which importance was never gathered.
    pub allow_untraced: bool,
}

impl Options {
    /// The weights the mode combines with.
    pub fn effective_weights(&self) -> Weights {
        match self.mode {
            Mode::Full => Weights {
                shadows: true,
                ..self.weights
            },
            Mode::Illumination | Mode::Geometric => self.weights.without_shadows(),
        }
    }
}

/// What the stage did.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub generation: u32,
    /// `reduce`, or `refine` for a refinement pass.
    pub stage: String,
    /// The generation whose importance was used (none in geometric mode).
    pub source: Option<u32>,
    pub mode: Mode,
    pub reduction: f64,
    /// `K` and what the budgets add up to, and why they differ when they do.
    pub target: u64,
    pub budget_total: u64,
    pub budget_note: Option<String>,
    /// `a` of `K_M ∝ B(M)^a V_M^(1-a)` ([`crate::budget`]); none in geometric mode (uniform reduction).
    pub budget_exponent: Option<f64>,
    #[serde(flatten)]
    pub totals: Totals,
    pub meshes: Vec<MeshReport>,
    pub seconds: f64,
}

/// The latest generation that has importance attached.
pub fn latest_with_importance(store: &Store) -> Option<&Generation> {
    store
        .manifest()
        .generations
        .iter()
        .rev()
        .find(|g| g.meshes.iter().any(|m| m.importance.is_some()))
}

/// Importance of one mesh of `G` as the reduction needs it.
struct Mapped {
    /// `D` per original vertex.
    d: Vec<f64>,
}

/// Load `G`'s importance and geometry of one mesh: `B(M)`, and with `map`, `D` on the originals.
fn load_importance(
    store: &Store,
    g: &MeshEntry,
    original_vertices: u64,
    w: &Weights,
    map: bool,
) -> Result<(f64, Option<Mapped>)> {
    let (Some(imp_rel), Some(_)) = (&g.importance, &g.geometry) else {
        return Err(Error::state(format!(
            "no importance was gathered on mesh {} of the source generation",
            g.mesh
        )));
    };
    let imp: MeshImportance = crate::importance::read(&store.dir().join(imp_rel))?;
    let reader = store.mesh_reader(g)?;
    let positions = reader.positions()?;
    let triangles = reader.triangles()?;
    drop(reader);
    let areas = face_areas(&positions, &triangles);
    let budget = imp.budget(&areas, w)?;
    if !map {
        return Ok((budget, None));
    }
    let densities = imp.densities(&areas, w)?;
    let i_v = vertex_densities(&densities, &triangles, positions.len());
    drop((positions, triangles, densities, areas));
    let d = match &g.history {
        None => {
            if i_v.len() as u64 != original_vertices {
                return Err(Error::state(format!(
                    "mesh {} of the source generation has {} vertices and no history, the original {}",
                    g.mesh,
                    i_v.len(),
                    original_vertices
                )));
            }
            i_v
        }
        Some(h) => {
            let path = store.dir().join(h);
            let hist: History = history::read(&path)?;
            if hist.original_vertex_count() as u64 != original_vertices || hist.proxy_vertex_count() != i_v.len() {
                return Err(Error::corrupt(
                    &path,
                    format!(
                        "history maps {} to {} vertices, but the original has {} and the source generation {}",
                        hist.original_vertex_count(),
                        hist.proxy_vertex_count(),
                        original_vertices,
                        i_v.len()
                    ),
                ));
            }
            hist.proxy_map().iter().map(|&p| i_v[p as usize]).collect()
        }
    };
    Ok((budget, Some(Mapped { d })))
}

/// The proxy generation whose exact meshes cap the budgets of a reduction driven by `source`: the
/// `predecimate` generation its importance was gathered on, directly or through the reductions it refines.
fn proxy_of<'a>(store: &'a Store, source: &'a Generation) -> Option<&'a Generation> {
    let mut g = source;
    for _ in 0..store.manifest().generations.len() {
        g = match g.stage.as_str() {
            "predecimate" => return Some(g),
            "importance" => store.generation(Some(g.parent?)).ok()?,
            "reduce" | "refine" => store.generation(Some(StageParams::reduction(g).ok()?.source?)).ok()?,
            _ => return None,
        };
    }
    None
}

/// The latest pre-decimation of the originals (what a geometric reduction, which reads no importance,
/// takes its meshes' floors from).
fn latest_proxy(store: &Store) -> Option<&Generation> {
    store
        .manifest()
        .generations
        .iter()
        .rev()
        .find(|g| g.stage == "predecimate" && g.parent == Some(0) && !g.in_progress())
}

/// The generation whose importance drives the reduction `opts` asks for: `opts.source` (or, when that is
/// geometry without importance, the latest importance gathered on it), or the latest with importance;
/// none in geometric mode.
fn source_generation<'a>(store: &'a Store, opts: &Options) -> Result<Option<&'a Generation>> {
    Ok(match (opts.mode, opts.source) {
        (Mode::Geometric, _) => None,
        (_, Some(id)) => {
            let g = store.generation(Some(id))?;
            let gathered_on = |x: &&Generation| x.stage == "importance" && x.parent == Some(id);
            match store.manifest().generations.iter().rev().find(gathered_on) {
                Some(imp) if g.meshes.iter().all(|m| m.importance.is_none()) => Some(imp),
                _ => Some(g),
            }
        }
        (_, None) => Some(latest_with_importance(store).ok_or_else(|| {
            Error::state(format!("{}: no generation has importance", store.dir().display()))
                .with_hint(Hint::GatherImportance(None))
        })?),
    })
}

/// The record of the reduction `opts` asks for, which is its key ([`super::params`]), with its stage.
pub fn params(store: &Store, opts: &Options) -> Result<StageParams> {
    Ok(record(opts, key(store, opts)?))
}

/// `p` as the record of `opts`'s stage.
fn record(opts: &Options, p: ReduceParams) -> StageParams {
    match opts.stage.as_str() {
        "refine" => StageParams::Refine(p),
        _ => StageParams::Reduce(p),
    }
}

/// The parameters of the reduction `opts` asks for: the reduction and the vertex target `K` it comes to
/// on this scene, the source, and the weights of the mode.
fn key(store: &Store, opts: &Options) -> Result<ReduceParams> {
    let originals = store.generation(Some(0))?;
    let reducible_vertices = reducible_vertices(originals, opts.vertex_threshold);
    let reduction = opts.target.reduction(reducible_vertices)?;
    let target = match opts.target {
        Target::SceneVertices(n) => n.min(reducible_vertices),
        Target::Reduction(_) => ((1.0 - reduction) * reducible_vertices as f64).ceil() as u64,
    };
    Ok(ReduceParams {
        mode: opts.mode,
        reduction,
        target,
        source: source_generation(store, opts)?.map(|g| g.id),
        weights: opts.effective_weights(),
        vertex_threshold: opts.vertex_threshold,
        min_vertices: opts.min_vertices,
        cull_invisible: opts.cull_invisible,
        floors_from: match opts.mode {
            Mode::Geometric => latest_proxy(store).map(|g| g.id),
            _ => None,
        },
    })
}

/// Run the reduction on `store`, from generation 0 with the importance of `opts.source`.
pub fn run(store: &mut Store, opts: &Options) -> Result<Report> {
    let started = Instant::now();
    let originals = store.generation(Some(0))?.clone();
    let scene = store.scene().clone();
    let key = key(store, opts)?;
    let params = record(opts, key.clone());
    let w = key.weights;
    let source: Option<Generation> = match key.source {
        Some(id) => Some(store.generation(Some(id))?.clone()),
        None => None,
    };
    if let Some(g) = &source {
        if !opts.allow_untraced && g.meshes.iter().all(|m| m.importance.is_none()) {
            return Err(Error::state(format!(
                "generation {} has no importance (if it was gathered, the tracer could take none of the \
                 meshes: it listed them as skipped)",
                g.id
            ))
            .with_hint(Hint::GatherImportance(Some(g.id))));
        }
        if g.meshes.len() != originals.meshes.len() {
            return Err(Error::state(format!(
                "generation {} lists {} meshes, the scene {}",
                g.id,
                g.meshes.len(),
                originals.meshes.len()
            )));
        }
    }
    let reducible = |e: &MeshEntry| is_reducible(e, opts.vertex_threshold);
    let (reduction, target) = (key.reduction, key.target);

    // Budgets: B(M) of every reducible mesh (geometric: the same reduction for all). Each mesh's
    // importance and proxy geometry are read here and again when the mesh is reduced: keeping `D` of every
    // original vertex between the two would hold a value per vertex of the whole scene in memory.
    let budget_memory = MemoryBudget::new(opts.memory_limit);
    // A mesh the tracer could not take has geometry but no importance in the source generation (the
    // importance stage listed it as skipped): it is kept as it is, outside the budgets.
    let untraced = |i: usize| {
        source
            .as_ref()
            .and_then(|g| g.meshes.get(i))
            .is_some_and(|m| m.geometry.is_some() && m.importance.is_none())
    };
    let reducible_ids: Vec<usize> = (0..originals.meshes.len())
        .filter(|&i| reducible(&originals.meshes[i]) && !untraced(i))
        .collect();
    let importance: Vec<Result<f64>> = match &source {
        None => reducible_ids.iter().map(|_| Ok(0.0)).collect(),
        Some(g) => reducible_ids
            .par_iter()
            .map(|&i| {
                let ge = &g.meshes[i];
                let _grant = budget_memory.acquire(
                    &format!("importance of mesh '{}'", scene.meshes[i].name),
                    estimate::importance_reading(ge.vertex_count, ge.triangle_count),
                )?;
                load_importance(store, ge, originals.meshes[i].vertex_count, &w, false).map(|(b, _)| b)
            })
            .collect(),
    };
    let mut budget_of = vec![None::<u64>; originals.meshes.len()];
    let mut importance_of = vec![0.0f64; originals.meshes.len()];
    // The fewest vertices each mesh can have, as its pre-decimation found (0: not known, or 4 or
    // fewer): no budget goes below it, and what such a mesh cannot give up comes out of the others'.
    let proxy = match (&source, key.floors_from) {
        (Some(g), _) => proxy_of(store, g),
        (None, Some(id)) => Some(store.generation(Some(id))?),
        (None, None) => None,
    };
    let mut floor = vec![0u64; originals.meshes.len()];
    if let Some(p) = proxy {
        for (m, f) in super::predecimate::floors(p) {
            if let Some(x) = floor.get_mut(m as usize) {
                *x = f;
            }
        }
    }
    let mut at_floor = vec![false; originals.meshes.len()];
    let budget_options = BudgetOptions {
        min_vertices: opts.min_vertices,
        cull_invisible: opts.cull_invisible,
        exponent: w.budget_exponent,
    };
    let (budget_total, budget_note) = if source.is_none() {
        // The same reduction for every mesh, `(1 - r) V_M`; where a mesh cannot go that low, the others
        // are reduced further in proportion to their vertex counts (the split with `a = 0`).
        let uniform = |v: u64| (((1.0 - reduction) * v as f64).ceil() as u64).max(opts.min_vertices.min(v));
        let stuck = reducible_ids
            .iter()
            .any(|&i| floor[i] > uniform(originals.meshes[i].vertex_count));
        if !stuck {
            let mut total = 0;
            for &i in &reducible_ids {
                let k = uniform(originals.meshes[i].vertex_count);
                budget_of[i] = Some(k);
                total += k;
            }
            (total, None)
        } else {
            let d: Vec<MeshDemand> = reducible_ids
                .iter()
                .map(|&i| MeshDemand {
                    vertices: originals.meshes[i].vertex_count,
                    importance: 1.0,
                    floor: floor[i],
                })
                .collect();
            let b = split(
                &d,
                target,
                &BudgetOptions {
                    exponent: 0.0,
                    cull_invisible: false,
                    ..budget_options
                },
            );
            for ((&i, &k), &f) in reducible_ids.iter().zip(&b.targets).zip(&b.at_floor) {
                budget_of[i] = Some(k);
                at_floor[i] = f;
            }
            (b.total, b.note)
        }
    } else {
        // A mesh whose importance cannot be read is reported as failed, and the others share the target.
        // A mesh whose proxy is exact needs no more vertices than the proxy has (ALGORITHM.md deviation:
        // importance alone would give a finely tessellated flat floor its whole vertex count).
        let mut cap: Vec<u64> = originals.meshes.iter().map(|e| e.vertex_count).collect();
        if let Some(p) = proxy {
            for m in super::predecimate::exact_proxies(p) {
                if let (Some(c), Some(pe)) = (cap.get_mut(m as usize), p.meshes.get(m as usize)) {
                    *c = (*c).min(pe.vertex_count.max(opts.min_vertices));
                }
            }
        }
        let demands: Vec<(usize, MeshDemand)> = reducible_ids
            .iter()
            .zip(&importance)
            .filter_map(|(&i, b)| {
                b.as_ref().ok().map(|&b| {
                    importance_of[i] = b;
                    (
                        i,
                        MeshDemand {
                            vertices: cap[i],
                            importance: b,
                            floor: floor[i],
                        },
                    )
                })
            })
            .collect();
        let d: Vec<MeshDemand> = demands.iter().map(|(_, d)| *d).collect();
        let b = split(&d, target, &budget_options);
        for (((i, _), &k), &f) in demands.iter().zip(&b.targets).zip(&b.at_floor) {
            budget_of[*i] = Some(k);
            at_floor[*i] = f;
        }
        (b.total, b.note)
    };
    let load_errors: Vec<Option<String>> = {
        let mut v = vec![None; originals.meshes.len()];
        for (&i, b) in reducible_ids.iter().zip(&importance) {
            if let Err(e) = b {
                v[i] = Some(e.to_string());
            }
        }
        v
    };

    // A reduction with this key that was interrupted goes on with the meshes it had not committed.
    let same = |g: &Generation| StageParams::of(g).is_ok_and(|p| p == params);
    let gw = match store.resume_generation(params.stage(), Some(0), same)? {
        Some(gw) => gw,
        None => store.begin_generation(params.stage(), Some(0), &params.json())?,
    };
    let before = committed_before(&gw, originals.meshes.len());
    let total: u64 = originals.meshes.iter().map(|e| e.vertex_count).sum();
    let progress = Progress::new(&opts.stage, total, false, opts.quiet);

    let shared: &Store = store;
    let record = params.json();
    let batches = Batches::new(shared, &gw, &opts.stage, Vec::new(), |_| record.clone());
    let pass = MeshPass {
        store: shared,
        gw: &gw,
        memory: &budget_memory,
        batches: &batches,
        before: &before,
        progress: &progress,
    };
    let stage = Budgeted {
        store: shared,
        source: source.as_ref(),
        weights: &w,
        target,
        budget_of: &budget_of,
        at_floor: &at_floor,
        importance_of: &importance_of,
        load_errors: &load_errors,
        untraced: &untraced,
    };
    let results = pass.run(&originals.meshes, &stage)?;
    progress.finish();
    let commits = batches.commits();
    drop(batches);

    let mut gw = gw;
    gw.set_progress_commits(commits);
    let (totals, meshes) = collect(&mut gw, results);
    let generation = gw.id();
    store.commit(gw)?;
    Ok(Report {
        generation,
        stage: opts.stage.clone(),
        source: source.as_ref().map(|g| g.id),
        mode: opts.mode,
        reduction,
        target,
        budget_total,
        budget_note,
        budget_exponent: source.as_ref().map(|_| w.budget_exponent),
        totals,
        meshes,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// The reduction's decision per mesh: its budget `K_M` and, with a source, the priority from `G`'s
/// importance mapped to the originals.
struct Budgeted<'a, U> {
    store: &'a Store,
    source: Option<&'a Generation>,
    weights: &'a Weights,
    /// `K`.
    target: u64,
    /// `K_M` of every mesh the budgets cover.
    budget_of: &'a [Option<u64>],
    /// Whether `K_M` is the mesh's floor (it could not give up what its share would have taken).
    at_floor: &'a [bool],
    importance_of: &'a [f64],
    load_errors: &'a [Option<String>],
    untraced: &'a U,
}

impl<U: Fn(usize) -> bool + Sync> MeshStage for Budgeted<'_, U> {
    fn work(&self, i: usize, e: &MeshEntry, report: &mut MeshReport) -> Work {
        let budget = self.budget_of[i].unwrap_or(e.vertex_count);
        report.budget = budget;
        report.budget_importance = Some(self.importance_of[i]);
        report.budget_share = Some(if self.budget_of[i].is_some() && self.target > 0 {
            budget as f64 / self.target as f64
        } else {
            0.0
        });
        if self.at_floor[i] {
            report.short_of_budget = Some(format!(
                "{budget} vertices, more than its share of the target: no legal collapse takes it lower \
                 (non-manifold parts, or corners of seams and creases, may not move); the other meshes' \
                 budgets took what it could not give up"
            ));
        }
        if let Some(err) = &self.load_errors[i] {
            return Work::Drop {
                stop: format!("failed: {err}"),
                status: MeshStatus::Failed(err.clone()),
            };
        }
        match self.budget_of[i] {
            // Culled for having no importance.
            Some(0) => Work::Drop {
                stop: "culled".into(),
                status: MeshStatus::Culled,
            },
            Some(_) => Work::Reduce {
                target: budget,
                memory: estimate::reduction(
                    e,
                    self.source
                        .map(|g| (g.meshes[i].vertex_count, g.meshes[i].triangle_count)),
                ),
            },
            None if e.geometry.is_some() && (self.untraced)(i) => {
                Work::Keep("not traced (no importance): kept as it is".into())
            }
            // Not reduced: the original itself, shared with generation 0.
            None => Work::Keep("below-threshold".into()),
        }
    }

    fn priority(&self, i: usize, e: &MeshEntry) -> Result<Priority> {
        let Some(g) = self.source else {
            return Ok(Priority::Quadric);
        };
        Ok(
            match load_importance(self.store, &g.meshes[i], e.vertex_count, self.weights, true)?.1 {
                Some(Mapped { d }) => Priority::Importance(d),
                None => Priority::Quadric,
            },
        )
    }
}

impl Report {
    /// The report as text: a line per mesh and the totals.
    pub fn text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let from = self.source.map_or("quadric error alone".to_string(), |g| {
            format!("importance of generation {g}")
        });
        let _ = writeln!(
            s,
            "generation {} ({}, mode {}, {from}): reduction {:.3}, target {} vertices, budgets {}{}",
            self.generation,
            self.stage,
            self.mode.name(),
            self.reduction,
            self.target,
            self.budget_total,
            self.budget_exponent
                .map(|a| format!(" (K_M ~ B(M)^{a} V_M^{})", 1.0 - a))
                .unwrap_or_default()
        );
        if let Some(n) = &self.budget_note {
            let _ = writeln!(s, "  note: {n}");
        }
        s.push_str(&table(&self.meshes, &self.totals, self.seconds));
        s
    }
}
