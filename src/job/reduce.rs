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
//!    [`crate::decimate::ImportancePriority`] (`sqrt(error * R(v0))`, the importance floor, mass kept), and written with its
//!    history (relative to the original) into the new generation;
//! 4. **rounds**: a mesh that no legal collapse takes down to its budget is budgeted at the count it kept
//!    in a second round, which takes the rest from the others ([`run`]).
//!
//! `mode = illumination` drops the shadow terms from the combination (RGG15 on a path tracer);
//! `mode = geometric` is quadric error alone with the same reduction for every mesh (no importance read).
//! Meshes run in parallel only while their estimated working sets fit the memory limit.

use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::batch::Batches;
use super::params::{same_key, ReduceParams, StageParams};
use super::pass::{collect, table, MeshPass, MeshReport, MeshStage, Priority, Select, Totals, Work};
use super::predecimate::{is_reducible, reducible_vertices, Target};
use super::tasks::{fold, not_prepared, scoped, scoped_vertices, shard_work, Scope};
use crate::budget::memory::estimate;
use crate::budget::{split, BudgetOptions, MemoryBudget, MeshDemand};
use crate::decimate::StopReason;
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
    /// View and irradiance importance only, with the quadric-weighted priority (the ablation between
    /// rgg15 and full).
    Illumination,
    /// Quadric error alone, the same reduction for every mesh.
    Geometric,
    /// Reich et al. 2015 as published: view and irradiance importance, collapses ordered by importance
    /// alone (no quadrics), budgets in proportion to `I(M)` (budget exponent 1).
    Rgg15,
}

impl Mode {
    pub const ALL: [Mode; 4] = [Mode::Full, Mode::Illumination, Mode::Geometric, Mode::Rgg15];

    /// The mode of this [`Mode::name`].
    pub fn parse(name: &str) -> Option<Mode> {
        Mode::ALL.into_iter().find(|m| m.name() == name)
    }

    pub fn name(self) -> &'static str {
        match self {
            Mode::Full => "full",
            Mode::Illumination => "illumination",
            Mode::Geometric => "geometric",
            Mode::Rgg15 => "rgg15",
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
    /// `[mesh, vertices]`: floors known before the first round, which it budgets as a later round would
    /// ([`run`]): a refinement starts from those the reduction it refines found.
    pub known_floors: Vec<[u64; 2]>,
    /// Reduce the meshes that emit light like any other (they are kept whole otherwise:
    /// [`super::predecimate::emitters`]).
    pub reduce_emitters: bool,
}

impl Options {
    /// A reduction of every mesh to `target` in `mode` with `weights`, from the latest importance, with
    /// the CLI's defaults for the rest and no output on stderr (for tools and tests).
    pub fn new(target: Target, mode: Mode, weights: Weights, memory_limit: u64) -> Options {
        Options {
            target,
            mode,
            weights,
            source: None,
            vertex_threshold: super::predecimate::DEFAULT_VERTEX_THRESHOLD,
            min_vertices: 4,
            cull_invisible: false,
            memory_limit,
            quiet: true,
            stage: "reduce".into(),
            allow_untraced: false,
            known_floors: Vec::new(),
            reduce_emitters: false,
        }
    }

    /// The weights the mode combines with.
    pub fn effective_weights(&self) -> Weights {
        match self.mode {
            Mode::Full => Weights {
                shadows: true,
                ..self.weights
            },
            Mode::Illumination | Mode::Geometric => self.weights.without_shadows(),
            Mode::Rgg15 => Weights {
                budget_exponent: crate::budget::PAPER_BUDGET_EXPONENT,
                budget_rule: crate::budget::BudgetRule::Blend,
                ..self.weights.without_shadows()
            },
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
    /// The meshes this generation reduced; in a later round, the others are the round before's.
    pub reduced: u64,
    /// Meshes left to the tasks ([`super::tasks::Scope::Prepare`]); the reduction is finished when none are.
    #[serde(skip_serializing_if = "is_zero")]
    pub pending: u64,
    /// Every round, when there were more than one ([`run`]): the last is this generation.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub rounds: Vec<Round>,
    pub seconds: f64,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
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

/// `D` on the originals as [`load_importance`] maps it, in f32 and with the history streamed
/// ([`history::proxy_map_located`]): for a mesh too large for memory ([`super::cells`]), 4 B an original
/// vertex.
fn load_importance_streamed(store: &Store, g: &MeshEntry, original_vertices: u64, w: &Weights) -> Result<Vec<f32>> {
    let (_, i_v) = proxy_densities(store, g, w, true)?;
    let i_v = i_v.unwrap_or_default();
    match &g.history {
        None if i_v.len() as u64 == original_vertices => Ok(i_v.iter().map(|&x| x as f32).collect()),
        None => Err(no_history_mismatch(g, i_v.len(), original_vertices)),
        Some(h) => {
            let loc = store.locate(h)?;
            let (mut map, proxy) = history::proxy_map_located(&loc)?;
            if map.len() as u64 != original_vertices || proxy as usize != i_v.len() {
                return Err(history_mismatch(
                    &loc.display_path(),
                    (map.len() as u64, proxy as usize),
                    original_vertices,
                    i_v.len(),
                ));
            }
            // In place: each vertex's proxy index becomes its `D`.
            for x in map.iter_mut() {
                *x = (i_v[*x as usize] as f32).to_bits();
            }
            Ok(bytemuck::cast_vec(map))
        }
    }
}

/// A source mesh without a history whose vertices are not the original's.
fn no_history_mismatch(g: &MeshEntry, source_vertices: usize, original_vertices: u64) -> Error {
    Error::state(format!(
        "mesh {} of the source generation has {source_vertices} vertices and no history, the original \
         {original_vertices}",
        g.mesh
    ))
}

/// A history (at `path`) that maps `(from, to)` vertices where the original has `original_vertices`
/// and the source generation `source_vertices`.
fn history_mismatch(
    path: &std::path::Path,
    (from, to): (u64, usize),
    original_vertices: u64,
    source_vertices: usize,
) -> Error {
    Error::corrupt(
        path,
        format!(
            "history maps {from} to {to} vertices, but the original has {original_vertices} and the source \
             generation {source_vertices}"
        ),
    )
}

/// `B(M)` of one mesh of `G` from its importance and geometry, and with `densities` its `I(V)` per
/// vertex of `G`.
fn proxy_densities(store: &Store, g: &MeshEntry, w: &Weights, densities: bool) -> Result<(f64, Option<Vec<f64>>)> {
    let (Some(imp_rel), Some(_)) = (&g.importance, &g.geometry) else {
        return Err(Error::state(format!(
            "no importance was gathered on mesh {} of the source generation",
            g.mesh
        )));
    };
    let imp: MeshImportance = crate::importance::read_located(&store.locate(imp_rel)?)?;
    let reader = store.mesh_reader(g)?;
    let positions = reader.positions()?;
    let triangles = reader.triangles()?;
    drop(reader);
    let areas = face_areas(&positions, &triangles);
    let budget = imp.budget(&areas, w)?;
    if !densities {
        return Ok((budget, None));
    }
    let densities = imp.densities(&triangles, &areas, w)?;
    Ok((budget, Some(vertex_densities(&densities, &triangles, positions.len()))))
}

/// Load `G`'s importance and geometry of one mesh: `B(M)`, and with `map`, `D` on the originals.
fn load_importance(
    store: &Store,
    g: &MeshEntry,
    original_vertices: u64,
    w: &Weights,
    map: bool,
) -> Result<(f64, Option<Mapped>)> {
    let (budget, i_v) = proxy_densities(store, g, w, map)?;
    let Some(i_v) = i_v else {
        return Ok((budget, None));
    };
    let d = match &g.history {
        None => {
            if i_v.len() as u64 != original_vertices {
                return Err(no_history_mismatch(g, i_v.len(), original_vertices));
            }
            i_v
        }
        Some(h) => {
            let loc = store.locate(h)?;
            let hist: History = history::read_located(&loc)?;
            let path = loc.display_path();
            if hist.original_vertex_count() as u64 != original_vertices || hist.proxy_vertex_count() != i_v.len() {
                return Err(history_mismatch(
                    &path,
                    (hist.original_vertex_count() as u64, hist.proxy_vertex_count()),
                    original_vertices,
                    i_v.len(),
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
    let kept = match opts.reduce_emitters {
        true => Vec::new(),
        false => super::predecimate::emitters(store)?,
    };
    let reducible_vertices = reducible_vertices(originals, opts.vertex_threshold, &kept);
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
        cull_below: opts.cull_invisible.then_some(crate::budget::CULL_BELOW),
        kept_whole: (!kept.is_empty()).then_some(kept),
        known_floors: (!opts.known_floors.is_empty()).then(|| merge_floors(&opts.known_floors, &[])),
        rebalance: None,
    })
}

/// Most rounds one reduction makes ([`run`]): the second takes what the first round's stuck meshes could
/// not give up out of the others, and a third or fourth is needed only when those in turn get stuck.
pub const MAX_ROUNDS: usize = 4;

/// `[mesh, vertices]` floors as the budgets read them: the larger count where a mesh appears twice.
fn merge_floors(a: &[[u64; 2]], b: &[[u64; 2]]) -> Vec<[u64; 2]> {
    let mut m = std::collections::BTreeMap::new();
    for &[mesh, v] in a.iter().chain(b) {
        let f = m.entry(mesh).or_insert(0);
        *f = v.max(*f);
    }
    m.into_iter().map(|(mesh, v)| [mesh, v]).collect()
}

/// The key of the round after the one made with `key`, whose outcome was `rebalance`.
fn next_round(key: &ReduceParams, rebalance: &[[u64; 2]]) -> ReduceParams {
    ReduceParams {
        known_floors: Some(merge_floors(key.known_floors.as_deref().unwrap_or_default(), rebalance)),
        rebalance: None,
        ..key.clone()
    }
}

/// The generation holding the finished reduction `opts` asks for: its last round ([`run`]). That is a
/// finished generation of the same key but for the floors the rounds found (which must include those
/// `opts` starts from) that records no further round; the earlier rounds need not be there (`gc` removes
/// them, keeping the files the last round shares).
pub fn finished(store: &Store, opts: &Options) -> Option<u32> {
    let key = key(store, opts).ok()?;
    let base = |p: &ReduceParams| ReduceParams {
        known_floors: None,
        rebalance: None,
        ..p.clone()
    };
    let covers = |found: &Option<Vec<[u64; 2]>>| {
        let found = found.as_deref().unwrap_or_default();
        key.known_floors
            .as_deref()
            .unwrap_or_default()
            .iter()
            .all(|&[m, v]| found.iter().any(|&[fm, fv]| fm == m && fv >= v))
    };
    let stage = record(opts, key.clone()).stage();
    store
        .manifest()
        .generations
        .iter()
        .filter(|g| g.stage == stage && g.parent == Some(0) && !g.in_progress())
        .find(|g| {
            StageParams::reduction(g)
                .is_ok_and(|p| p.rebalance.is_none() && base(&p) == base(&key) && covers(&p.known_floors))
        })
        .map(|g| g.id)
}

/// What every round of a reduction reads once: the originals, the source, `B(M)` and the floors and caps
/// the budgets honour.
struct Inputs {
    originals: Generation,
    source: Option<Generation>,
    /// The meshes the budgets cover: reducible, and traced when there is a source.
    reducible_ids: Vec<usize>,
    /// `B(M)` by mesh: none outside the budgets, or when it could not be read ([`Inputs::load_errors`]).
    importance_of: Vec<Option<f64>>,
    load_errors: Vec<Option<String>>,
    /// The fewest vertices each mesh can have, as its pre-decimation found (0: not known, or 4 or fewer).
    floor: Vec<u64>,
    /// The most vertices each mesh's budget may have: its count, or its exact proxy's.
    cap: Vec<u64>,
    /// Meshes the tracer could not take: kept as they are, outside the budgets.
    untraced: Vec<bool>,
    /// Meshes culled in the source's geometry: culled again, outside the budgets.
    culled: Vec<bool>,
    /// The emitters kept whole, outside the budgets (sorted mesh ids).
    kept_whole: Vec<u32>,
}

/// One round's budgets.
struct Split {
    /// `K_M` of every mesh the budgets cover.
    budget_of: Vec<Option<u64>>,
    /// Whether `K_M` is the mesh's floor (it could not give up what its share would have taken).
    at_floor: Vec<bool>,
    total: u64,
    note: Option<String>,
}

impl Inputs {
    /// Read `B(M)` of every reducible mesh (none in geometric mode), and the floors and caps of the proxy.
    fn read(store: &Store, opts: &Options, key: &ReduceParams, memory: &MemoryBudget) -> Result<Inputs> {
        let originals = store.generation(Some(0))?.clone();
        let scene = store.scene();
        let n = originals.meshes.len();
        let kept_whole = key.kept_whole.clone().unwrap_or_default();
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
            if g.meshes.len() != n {
                return Err(Error::state(format!(
                    "generation {} lists {} meshes, the scene {}",
                    g.id,
                    g.meshes.len(),
                    n
                )));
            }
        }
        // A mesh the tracer could not take has geometry but no importance in the source generation (the
        // importance stage listed it as skipped): it is kept as it is, outside the budgets.
        let untraced: Vec<bool> = (0..n)
            .map(|i| {
                source
                    .as_ref()
                    .and_then(|g| g.meshes.get(i))
                    .is_some_and(|m| m.geometry.is_some() && m.importance.is_none())
            })
            .collect();
        // A mesh culled in the generation the source's importance was gathered on (a refinement of a
        // reduction that culled it) has neither geometry nor importance there: it stays culled, so that
        // a refinement pass culls what the reduction culled.
        let culled: Vec<bool> = (0..n)
            .map(|i| {
                source
                    .as_ref()
                    .and_then(|g| g.meshes.get(i))
                    .is_some_and(|m| m.status == MeshStatus::Culled)
            })
            .collect();
        let reducible_ids: Vec<usize> = (0..n)
            .filter(|&i| {
                is_reducible(&originals.meshes[i], opts.vertex_threshold, &kept_whole) && !untraced[i] && !culled[i]
            })
            .collect();
        // Each mesh's importance and proxy geometry are read here and again when the mesh is reduced:
        // keeping `D` of every original vertex between the two would hold a value per vertex of the whole
        // scene in memory.
        let importance: Vec<Result<f64>> = match &source {
            None => reducible_ids.iter().map(|_| Ok(0.0)).collect(),
            Some(g) => reducible_ids
                .par_iter()
                .map(|&i| {
                    let ge = &g.meshes[i];
                    let _grant = memory.acquire(
                        &format!("importance of mesh '{}'", scene.meshes[i].name),
                        estimate::importance_reading(ge.vertex_count, ge.triangle_count),
                    )?;
                    load_importance(store, ge, originals.meshes[i].vertex_count, &key.weights, false).map(|(b, _)| b)
                })
                .collect(),
        };
        let mut importance_of = vec![None; n];
        let mut load_errors = vec![None; n];
        for (&i, b) in reducible_ids.iter().zip(importance) {
            match b {
                Ok(b) => importance_of[i] = Some(b),
                Err(e) => load_errors[i] = Some(e.to_string()),
            }
        }
        let proxy = match (&source, key.floors_from) {
            (Some(g), _) => proxy_of(store, g),
            (None, Some(id)) => Some(store.generation(Some(id))?),
            (None, None) => None,
        };
        let mut floor = vec![0u64; n];
        let mut cap: Vec<u64> = originals.meshes.iter().map(|e| e.vertex_count).collect();
        if let Some(p) = proxy {
            for (m, f) in super::predecimate::floors(p) {
                if let Some(x) = floor.get_mut(m as usize) {
                    *x = f;
                }
            }
            // A mesh whose proxy is exact needs no more vertices than the proxy has (ALGORITHM.md
            // deviation: importance alone would give a finely tessellated flat floor its whole vertex
            // count). Geometric mode reduces every mesh alike and has no such cap.
            if source.is_some() {
                for m in super::predecimate::exact_proxies(p) {
                    if let (Some(c), Some(pe)) = (cap.get_mut(m as usize), p.meshes.get(m as usize)) {
                        *c = (*c).min(pe.vertex_count.max(opts.min_vertices));
                    }
                }
            }
        }
        Ok(Inputs {
            originals,
            source,
            reducible_ids,
            importance_of,
            load_errors,
            floor,
            cap,
            untraced,
            culled,
            kept_whole,
        })
    }

    /// The budgets of the round with `key`: the pre-decimation's floors raised to the `known_floors` the
    /// earlier rounds found.
    fn split(&self, key: &ReduceParams, opts: &Options) -> Split {
        let n = self.originals.meshes.len();
        let mut floor = self.floor.clone();
        for &[m, v] in key.known_floors.as_deref().unwrap_or_default() {
            if let Some(f) = usize::try_from(m).ok().and_then(|m| floor.get_mut(m)) {
                *f = (*f).max(v);
            }
        }
        let budget_options = BudgetOptions {
            min_vertices: opts.min_vertices,
            cull_invisible: opts.cull_invisible,
            exponent: key.weights.budget_exponent,
            rule: key.weights.budget_rule,
        };
        let mut out = Split {
            budget_of: vec![None; n],
            at_floor: vec![false; n],
            total: 0,
            note: None,
        };
        let vertices = |i: usize| self.originals.meshes[i].vertex_count;
        if self.source.is_none() {
            // The same reduction for every mesh, `(1 - r) V_M`; where a mesh cannot go that low, the
            // others are reduced further in proportion to their vertex counts (the split with `a = 0`).
            let uniform = |v: u64| (((1.0 - key.reduction) * v as f64).ceil() as u64).max(opts.min_vertices.min(v));
            if !self.reducible_ids.iter().any(|&i| floor[i] > uniform(vertices(i))) {
                for &i in &self.reducible_ids {
                    let k = uniform(vertices(i));
                    out.budget_of[i] = Some(k);
                    out.total += k;
                }
                return out;
            }
        }
        // A mesh whose importance cannot be read is reported as failed, and the others share the target.
        let demands: Vec<(usize, MeshDemand)> = self
            .reducible_ids
            .iter()
            .filter_map(|&i| {
                let (importance, vertices) = match &self.source {
                    None => (1.0, vertices(i)),
                    Some(_) => (self.importance_of[i]?, self.cap[i]),
                };
                Some((
                    i,
                    MeshDemand {
                        vertices,
                        importance,
                        floor: floor[i],
                    },
                ))
            })
            .collect();
        let d: Vec<MeshDemand> = demands.iter().map(|(_, d)| *d).collect();
        let options = match &self.source {
            None => BudgetOptions {
                exponent: 0.0,
                cull_invisible: false,
                ..budget_options
            },
            Some(_) => budget_options,
        };
        let b = split(&d, key.target, &options);
        for (((i, _), &k), &f) in demands.iter().zip(&b.targets).zip(&b.at_floor) {
            out.budget_of[*i] = Some(k);
            out.at_floor[*i] = f;
        }
        out.total = b.total;
        out.note = b.note;
        out
    }
}

/// What a round made of a mesh, for the next round to reuse where its budget does not change.
struct Previous {
    generation: u32,
    entries: Vec<Option<MeshEntry>>,
    budget_of: Vec<Option<u64>>,
    /// The rows of the round, when it ran in this process (a round found finished has none).
    rows: Option<Vec<MeshReport>>,
    /// Whether the priority's collapse order does not depend on the target (the importance priority's
    /// exact heap order; the quadric priority sweeps in coarse buckets for the first 80% of the collapses
    /// to go, so its order does).
    exact_order: bool,
}

impl Previous {
    /// The mesh the previous round made of mesh `i`, if a reduction to `budget` would make the same:
    /// the budget did not change, or, with a collapse order that does not depend on the target, the mesh
    /// stopped above its old budget (no legal collapse was left) and the new one lies between the two.
    fn reusable(&self, i: usize, budget: Option<u64>) -> Option<&MeshEntry> {
        let e = self.entries.get(i)?.as_ref()?;
        let same = match (self.budget_of.get(i).copied().flatten(), budget) {
            (old, new) if old == new => true,
            (Some(old), Some(new)) => {
                self.exact_order
                    && e.geometry.is_some()
                    && old < e.vertex_count
                    && (old..=e.vertex_count).contains(&new)
            }
            _ => false,
        };
        same.then_some(e)
    }
}

/// One round of a reduction, as it went.
#[derive(Clone, Debug, Serialize)]
pub struct Round {
    pub generation: u32,
    /// What its budgets added up to, and the vertices of the reducible meshes it ended with.
    pub budget_total: u64,
    pub vertices_after: u64,
    /// The meshes it reduced (the others it took from the round before).
    pub reduced: u64,
    /// The meshes it left above their budget for the next round to budget at their count (none on the
    /// last round).
    pub rebalanced: u64,
    /// Wall time of the round in this run (0 for a round an earlier run finished).
    pub seconds: f64,
}

/// Run the reduction on `store`, from generation 0 with the importance of `opts.source`.
///
/// **Rounds** (the second water-filling round). The budgets honour the floors the pre-decimation
/// found, but where it reached its own target it knows only a lower bound of a mesh's floor (the
/// vertices that may never move), and a mesh that runs out of legal collapses above a smaller budget
/// (e.g. many small closed parts, each of which stops at a tetrahedron) would leave the scene above its
/// target. Such a mesh's count is then its floor: a further round splits the target again with those
/// floors, each mesh whose budget changed is reduced again from the original, and the others are taken
/// from the round before (a reduction to the same budget makes the same mesh, so no file is written
/// twice). The result is what one round would have made had the floors been known. Each round is a
/// generation whose key adds the floors found so far, so an interrupted job resumes in the round it was
/// in; the last round is the reduction.
pub fn run(store: &mut Store, opts: &Options) -> Result<Report> {
    run_in(store, opts, &Scope::All)
}

/// [`run`] in `scope` ([`super::tasks`]): the whole reduction, its committer, or one shard of the round
/// in progress. A committer's report of a round left to the tasks counts its `pending` meshes; a round
/// it finishes that calls for another is followed by the next round, prepared for the tasks.
pub fn run_in(store: &mut Store, opts: &Options, scope: &Scope) -> Result<Report> {
    let started = Instant::now();
    let mut key = key(store, opts)?;
    let memory = MemoryBudget::new(opts.memory_limit);
    let inputs = Inputs::read(store, opts, &key, &memory)?;
    let mut rounds = Vec::new();
    let mut previous: Option<Previous> = None;
    loop {
        let split = inputs.split(&key, opts);
        let last = rounds.len() + 1 == MAX_ROUNDS;
        // A round an earlier run finished is taken as it is, when it is not the last.
        let done = super::params::find(store, Some(0), &record(opts, key.clone()), same_key)
            .and_then(|id| store.generation(Some(id)).ok())
            .and_then(|g| Some((g.clone(), StageParams::reduction(g).ok()?.rebalance?)));
        if let (Some((g, rebalance)), false) = (done, last) {
            rounds.push(Round {
                generation: g.id,
                budget_total: split.total,
                vertices_after: reducible_after(&inputs, &g.meshes),
                reduced: written_by(g.id, &g.meshes),
                rebalanced: rebalance.len() as u64,
                seconds: 0.0,
            });
            previous = Some(Previous {
                generation: g.id,
                entries: by_mesh(&g.meshes, inputs.originals.meshes.len()),
                budget_of: split.budget_of,
                rows: None,
                exact_order: inputs.source.is_some(),
            });
            key = next_round(&key, &rebalance);
            continue;
        }
        let mut report = one_round(
            store,
            opts,
            &inputs,
            &key,
            &split,
            previous.as_ref(),
            &memory,
            last,
            scope,
        )?;
        if report.pending > 0 || matches!(scope, Scope::Shard(_)) {
            report.seconds = started.elapsed().as_secs_f64();
            return Ok(report);
        }
        let params = StageParams::reduction(store.generation(Some(report.generation))?)?;
        rounds.push(Round {
            generation: report.generation,
            budget_total: split.total,
            vertices_after: report
                .meshes
                .iter()
                .filter(|m| inputs.budgeted(m.mesh))
                .map(|m| m.vertices_after)
                .sum(),
            reduced: report.reduced,
            rebalanced: params.rebalance.as_ref().map_or(0, |r| r.len() as u64),
            seconds: report.seconds,
        });
        match params.rebalance {
            Some(r) => {
                previous = Some(Previous {
                    generation: report.generation,
                    entries: by_mesh(
                        &store.generation(Some(report.generation))?.meshes,
                        inputs.originals.meshes.len(),
                    ),
                    budget_of: split.budget_of,
                    rows: Some(report.meshes),
                    exact_order: inputs.source.is_some(),
                });
                super::checkpoint(&format!("{}-round-{}", opts.stage, rounds.len()));
                key = next_round(&key, &r);
            }
            None => {
                report.rounds = if rounds.len() > 1 { rounds } else { Vec::new() };
                report.seconds = started.elapsed().as_secs_f64();
                return Ok(report);
            }
        }
    }
}

/// How many of `entries` generation `id` wrote itself (the others are shared with earlier generations).
fn written_by<'a>(id: u32, entries: impl IntoIterator<Item = &'a MeshEntry>) -> u64 {
    let own = format!("g{id:04}/");
    entries
        .into_iter()
        .filter(|e| e.geometry.as_ref().is_some_and(|f| f.starts_with(&own)))
        .count() as u64
}

/// `entries` by mesh, for a scene of `n` meshes.
fn by_mesh(entries: &[MeshEntry], n: usize) -> Vec<Option<MeshEntry>> {
    let mut out = vec![None; n];
    for e in entries {
        if let Some(x) = out.get_mut(e.mesh as usize) {
            *x = Some(e.clone());
        }
    }
    out
}

/// Vertices of the meshes the budgets cover, in `entries`.
fn reducible_after(inputs: &Inputs, entries: &[MeshEntry]) -> u64 {
    entries
        .iter()
        .filter(|e| inputs.budgeted(e.mesh))
        .map(|e| e.vertex_count)
        .sum()
}

impl Inputs {
    /// Whether mesh `m` is one the budgets cover.
    fn budgeted(&self, m: u32) -> bool {
        self.reducible_ids.binary_search(&(m as usize)).is_ok()
    }
}

/// One round of the reduction with `key` and its budgets `split`: a generation, committed with the
/// floors it found when a further round is to use them (never on the `last` round).
#[allow(clippy::too_many_arguments)]
fn one_round(
    store: &mut Store,
    opts: &Options,
    inputs: &Inputs,
    key: &ReduceParams,
    split: &Split,
    previous: Option<&Previous>,
    memory: &MemoryBudget,
    last: bool,
    scope: &Scope,
) -> Result<Report> {
    let started = Instant::now();
    let params = record(opts, key.clone());
    let originals = &inputs.originals;
    // A reduction with this key that was interrupted goes on with the meshes it had not committed.
    let same = |g: &Generation| StageParams::of(g).is_ok_and(|p| same_key(&p, &params));
    let (mut gw, recorded) = match scope {
        Scope::Shard(_) => {
            let g = store
                .in_progress(params.stage(), Some(0), same)
                .ok_or_else(|| not_prepared(&opts.stage))?;
            (store.attempt_writer(g)?, super::tasks::recorded(store, g)?)
        }
        _ => match store.resume_generation(params.stage(), Some(0), same)? {
            Some(gw) => (gw, Vec::new()),
            None => (
                store.begin_generation(params.stage(), Some(0), &params.json())?,
                Vec::new(),
            ),
        },
    };
    // The committer (and a local run after tasks) folds what the tasks recorded.
    if !matches!(scope, Scope::Shard(_)) {
        fold(store, &mut gw, opts.quiet)?;
    }
    let (before, shard) = scoped(&gw, &originals.meshes, recorded, scope);
    let stage = Budgeted {
        store,
        inputs,
        target: key.target,
        mode: key.mode,
        weights: &key.weights,
        split,
        previous,
    };
    // Every mesh advances the bar, those taken from the round before at once.
    let total = scoped_vertices(&originals.meshes, &shard, scope);
    let mut title = match previous {
        None => opts.stage.clone(),
        Some(p) => format!("{} (round after generation {})", opts.stage, p.generation),
    };
    if let Scope::Shard(k) = scope {
        title = format!("{title} {k}");
    }
    let progress = Progress::new(&title, total, false, opts.quiet);
    let shared: &Store = store;
    let record = params.json();
    let batches = match scope {
        Scope::Shard(k) => Batches::for_task(shared, &gw, &opts.stage, *k, shard_work(&shard, &before)),
        _ => Batches::new(shared, &gw, &opts.stage, Vec::new(), |_| record.clone()),
    };
    let pass = MeshPass {
        store: shared,
        gw: &gw,
        memory,
        batches: &batches,
        before: &before,
        progress: &progress,
        select: Select::of(scope, &shard),
    };
    let results = pass.run(&originals.meshes, &stage)?;
    progress.finish();
    batches.write_record(true)?;
    let commits = batches.commits();
    drop(batches);
    let pending = (originals.meshes.len() - results.len()) as u64;
    // Unfinished: a shard's part, or the committer's with meshes left to the tasks.
    let unfinished = pending > 0 || matches!(scope, Scope::Shard(_));
    if pending > 0 && *scope == Scope::Prepare {
        // The committer leaves the meshes that need decimation to the tasks.
        let done: Vec<MeshEntry> = results.iter().map(|(e, _, _)| e.clone()).collect();
        store.commit_progress(&gw, params.json(), &done, &[], commits)?;
    }

    // The meshes left above their budget: their counts are their floors. Another round is made only when
    // it would change some other mesh's budget (there is somewhere else to take the vertices from).
    let short: Vec<[u64; 2]> = results
        .iter()
        .filter(|(e, _, _)| {
            let i = e.mesh as usize;
            e.geometry.is_some() && split.budget_of[i].is_some_and(|b| b > 0 && e.vertex_count > b)
        })
        .map(|(e, _, _)| [e.mesh as u64, e.vertex_count])
        .collect();
    let rebalance = (!unfinished && !last && !short.is_empty())
        .then(|| {
            let next = inputs.split(&next_round(key, &short), opts);
            let this = Previous {
                generation: gw.id(),
                entries: results.iter().map(|(e, _, _)| Some(e.clone())).collect(),
                budget_of: split.budget_of.clone(),
                rows: None,
                exact_order: inputs.source.is_some(),
            };
            (0..originals.meshes.len()).any(|i| this.reusable(i, next.budget_of[i]).is_none())
        })
        .filter(|&again| again)
        .map(|_| short);
    let mut gw = gw;
    gw.set_progress_commits(commits);
    if rebalance.is_some() {
        let p = ReduceParams {
            rebalance,
            ..key.clone()
        };
        gw.set_params(&record_of(&params, p).json());
    }
    let reduced = written_by(gw.id(), results.iter().map(|(e, _, _)| e));
    let (totals, meshes) = collect(&mut gw, results);
    let generation = gw.id();
    if !unfinished {
        store.commit(gw)?;
    }
    Ok(Report {
        generation,
        stage: opts.stage.clone(),
        source: inputs.source.as_ref().map(|g| g.id),
        mode: opts.mode,
        reduction: key.reduction,
        target: key.target,
        budget_total: split.total,
        budget_note: split.note.clone(),
        budget_exponent: inputs.source.as_ref().map(|_| key.weights.budget_exponent),
        totals,
        meshes,
        reduced,
        pending: if *scope == Scope::Prepare { pending } else { 0 },
        rounds: Vec::new(),
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// `p` as a record of the stage of `like`.
fn record_of(like: &StageParams, p: ReduceParams) -> StageParams {
    match like {
        StageParams::Refine(_) => StageParams::Refine(p),
        _ => StageParams::Reduce(p),
    }
}

/// The reduction's decision per mesh: its budget `K_M` and, with a source, the priority from `G`'s
/// importance mapped to the originals; in a later round, the mesh of the round before where its budget
/// did not change.
struct Budgeted<'a> {
    store: &'a Store,
    inputs: &'a Inputs,
    mode: Mode,
    weights: &'a Weights,
    /// `K`.
    target: u64,
    split: &'a Split,
    previous: Option<&'a Previous>,
}

impl MeshStage for Budgeted<'_> {
    fn work(&self, i: usize, e: &MeshEntry, report: &mut MeshReport) -> Work {
        let budget_of = self.split.budget_of[i];
        let budget = budget_of.unwrap_or(e.vertex_count);
        report.budget = budget;
        report.budget_importance = Some(self.inputs.importance_of[i].unwrap_or(0.0));
        report.budget_share = Some(if budget_of.is_some() && self.target > 0 {
            budget as f64 / self.target as f64
        } else {
            0.0
        });
        if self.split.at_floor[i] {
            report.short_of_budget = Some(format!(
                "{budget} vertices, more than its share of the target: no legal collapse takes it lower \
                 (a closed part stops at a tetrahedron; non-manifold parts, and corners of seams and creases, \
                 may not move); the other meshes' budgets took what it could not give up"
            ));
        }
        if let Some(err) = &self.inputs.load_errors[i] {
            return Work::Drop {
                stop: format!("failed: {err}"),
                status: MeshStatus::Failed(err.clone()),
            };
        }
        if self.inputs.culled[i] {
            report.budget = 0;
            return Work::Drop {
                stop: "culled (in the generation refined)".into(),
                status: MeshStatus::Culled,
            };
        }
        if let Some(p) = self.previous {
            if let Some(entry) = p.reusable(i, budget_of) {
                let row = p.rows.as_ref().and_then(|r| r.get(i));
                let stop = match row {
                    // The same mesh as the round before made, now at (not above) its budget.
                    Some(r) if entry.vertex_count <= budget && r.stop == StopReason::NoLegalCollapse.as_str() => {
                        StopReason::TargetReached.as_str().into()
                    }
                    Some(r) => r.stop.clone(),
                    None => match &entry.status {
                        MeshStatus::Failed(why) => format!("failed: {why}"),
                        _ => format!("as generation {} made it (the round before)", p.generation),
                    },
                };
                return Work::Reuse {
                    entry: entry.clone(),
                    error: row.map_or(0.0, |r| r.error),
                    floor: row.and_then(|r| r.floor),
                    stop,
                };
            }
        }
        match budget_of {
            // Culled for having no importance.
            Some(0) => Work::Drop {
                stop: "culled".into(),
                status: MeshStatus::Culled,
            },
            Some(_) => Work::Reduce {
                target: budget,
                memory: estimate::reduction(
                    e,
                    self.inputs
                        .source
                        .as_ref()
                        .map(|g| (g.meshes[i].vertex_count, g.meshes[i].triangle_count)),
                ),
            },
            None if e.geometry.is_some() && self.inputs.kept_whole.binary_search(&e.mesh).is_ok() => {
                Work::Keep(super::predecimate::EMITTER.into())
            }
            None if e.geometry.is_some() && self.inputs.untraced[i] => {
                Work::Keep("not traced (no importance): kept as it is".into())
            }
            // Not reduced: the original itself, shared with generation 0.
            None => Work::Keep("below-threshold".into()),
        }
    }

    fn cell_importance(&self, i: usize, e: &MeshEntry) -> Result<Option<(Vec<f32>, bool)>> {
        let Some(g) = &self.inputs.source else {
            return Ok(None);
        };
        let d = load_importance_streamed(self.store, &g.meshes[i], e.vertex_count, self.weights)?;
        Ok(Some((d, self.mode != Mode::Rgg15)))
    }

    fn priority(&self, i: usize, e: &MeshEntry) -> Result<Priority> {
        let Some(g) = &self.inputs.source else {
            return Ok(Priority::Quadric);
        };
        Ok(
            match load_importance(self.store, &g.meshes[i], e.vertex_count, self.weights, true)?.1 {
                Some(Mapped { d }) if self.mode == Mode::Rgg15 => Priority::ImportanceOnly(d),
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
        let plural = |n: u64| if n == 1 { "" } else { "es" };
        for (k, r) in self.rounds.iter().enumerate() {
            let _ = match r.rebalanced {
                0 => writeln!(
                    s,
                    "  round {} (generation {}, {:.2} s): reduced {} mesh{} again, took the others from the round \
                     before",
                    k + 1,
                    r.generation,
                    r.seconds,
                    r.reduced,
                    plural(r.reduced)
                ),
                n => writeln!(
                    s,
                    "  round {} (generation {}, {:.2} s): {} vertices for budgets of {}; {n} mesh{} could not \
                     reach its budget, so the next round budgets it at its count and takes the rest from the others",
                    k + 1,
                    r.generation,
                    r.seconds,
                    r.vertices_after,
                    r.budget_total,
                    plural(n)
                ),
            };
        }
        s.push_str(&table(&self.meshes, &self.totals, self.seconds));
        s
    }
}
