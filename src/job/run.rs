//! The main job, `meshlight run SCENE OUT` (ALGORITHM.md section 1): import, predecimate, importance,
//! reduce, refine and export as one resumable job, and the optional report.
//!
//! The job directory keeps the store and the plan (`plan.json`: every option that decides the result,
//! and the scene file's size and modification time). Every task's result is a commit of the store (or the
//! atomic rename of an output file), and a task is done exactly when its commit is in the manifest, so
//! running the same command again after a crash, a `kill -9` or a power cut resumes at the first task
//! whose commit is missing. Every task is deterministic (importance depends on the seed only, decimation
//! on nothing but its input), so a resumed job writes the same bytes as an uninterrupted one. Options that
//! would make finished work wrong are an error that names them.
//!
//! Tasks and what marks them done:
//! - import: the store's manifest exists (import builds in a staging directory and renames it);
//! - predecimate: a `predecimate` generation;
//! - importance on generation `g`: `g` lists importance files (pictures for the report are written
//!   before the importance is attached, so they exist whenever it is);
//! - reduce: a `reduce` generation; refinement pass `i`: the `i`-th `refine` generation;
//! - export: `done.json` names the output with its size, and the output is there with that size;
//! - report: written again on every run that asks for it (it is cheap beside the job, and deterministic).

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::predecimate::{self, Target};
use super::reduce::{self, Mode};
use super::refine;
use crate::error::{Error, IoContext, Result};
use crate::export::{export, ExportOptions, ExportReport};
use crate::importance::{self, GatherOptions, Weights};
use crate::ingest::{import, ImportOptions, ImportReport};
use crate::store::{Store, MANIFEST};

/// Options of the job.
#[derive(Clone, Debug)]
pub struct Options {
    pub scene: PathBuf,
    pub out: PathBuf,
    /// Job directory (default: `OUT.job` beside OUT).
    pub job: Option<PathBuf>,
    pub reduction: f64,
    pub mode: Mode,
    pub weights: Weights,
    pub iterations: u32,
    pub passes: u32,
    pub width: u32,
    pub height: u32,
    pub seed: u64,
    pub max_depth: u32,
    pub vertex_threshold: u64,
    pub cull_invisible: bool,
    /// Write the HTML report here.
    pub report: Option<PathBuf>,
    /// Samples per pixel of the report's renders.
    pub report_spp: u32,
    pub memory_limit: u64,
    pub quiet: bool,
    /// Read files the scene names outside its own folder (see [`crate::ingest::ImportOptions`]).
    pub allow_outside_paths: bool,
}

/// What decides the job's result; a job directory is only resumed with the same plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    pub meshlight: String,
    pub scene: PathBuf,
    pub scene_bytes: u64,
    pub scene_modified_ns: u128,
    pub reduction: f64,
    pub mode: Mode,
    pub gamma: f64,
    pub lambda: f64,
    pub delta: f64,
    /// Absent in plans written before it existed, whose jobs split budgets by the paper's rule.
    #[serde(default = "crate::budget::paper_exponent")]
    pub budget_exponent: f64,
    pub iterations: u32,
    pub passes: u32,
    pub width: u32,
    pub height: u32,
    pub seed: u64,
    pub max_depth: u32,
    pub vertex_threshold: u64,
    pub cull_invisible: bool,
}

/// What the job did. Stages found done are listed in `resumed` and have no report of their own here.
#[derive(Clone, Debug, Serialize)]
pub struct JobReport {
    pub job: PathBuf,
    pub store: PathBuf,
    pub out: PathBuf,
    pub resumed: Vec<String>,
    pub import: Option<ImportReport>,
    pub predecimate: Option<predecimate::Report>,
    pub importance: Vec<importance::Report>,
    pub reduce: Option<reduce::Report>,
    pub refine: Vec<reduce::Report>,
    pub export: Option<ExportReport>,
    pub report: Option<crate::report::ReportFiles>,
    /// The generation exported.
    pub generation: u32,
    pub vertices_before: u64,
    pub vertices_after: u64,
    pub triangles_before: u64,
    pub triangles_after: u64,
    pub seconds: f64,
}

impl Options {
    /// The job directory.
    pub fn job_dir(&self) -> PathBuf {
        self.job.clone().unwrap_or_else(|| {
            let name = self
                .out
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| "out".into());
            self.out.with_file_name(format!("{name}.job"))
        })
    }

    fn gather(&self, masks: bool) -> GatherOptions {
        GatherOptions {
            iterations: self.iterations,
            width: self.width,
            height: self.height,
            seed: self.seed,
            max_depth: self.max_depth,
            masks,
            ..Default::default()
        }
    }

    fn plan(&self) -> Result<Plan> {
        let meta = std::fs::metadata(&self.scene).at(&self.scene)?;
        let scene = std::fs::canonicalize(&self.scene).at(&self.scene)?;
        let modified = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos());
        Ok(Plan {
            meshlight: env!("CARGO_PKG_VERSION").to_string(),
            scene,
            scene_bytes: meta.len(),
            scene_modified_ns: modified,
            reduction: self.reduction,
            mode: self.mode,
            gamma: self.weights.gamma,
            lambda: self.weights.lambda,
            delta: self.weights.delta,
            budget_exponent: self.weights.budget_exponent,
            iterations: self.iterations,
            passes: self.passes,
            width: self.width,
            height: self.height,
            seed: self.seed,
            max_depth: self.max_depth,
            vertex_threshold: self.vertex_threshold,
            cull_invisible: self.cull_invisible,
        })
    }

    fn check(&self) -> Result<()> {
        if !(0.0..1.0).contains(&self.reduction) {
            return Err(Error::usage(format!(
                "--reduction must be in [0, 1), not {}",
                self.reduction
            )));
        }
        if self.iterations == 0 || self.width == 0 || self.height == 0 || self.report_spp == 0 {
            return Err(Error::usage(
                "--iterations, --width, --height and --report-spp must be at least 1",
            ));
        }
        if self.mode == Mode::Geometric && self.passes > 0 {
            return Err(Error::usage(
                "--mode geometric uses no importance, so --passes has nothing to refine",
            ));
        }
        crate::ingest::Format::of(&self.scene)?;
        crate::ingest::Format::of(&self.out)?;
        self.check_paths()
    }

    /// meshlight never writes over its input: no output file (nor the `.bin` or `.mtl` beside it), job
    /// directory or report directory may be the scene or contain it, and no output may go into the store.
    fn check_paths(&self) -> Result<()> {
        use crate::util::{is_within, resolved};
        let scene = std::fs::canonicalize(&self.scene).at(&self.scene)?;
        let job = self.job_dir();
        let store = job.join("store");
        let refuse = |what: &str, p: &Path, why: &str| {
            Err(Error::usage(format!(
                "{}: the {what} {why}; meshlight never writes over its input or into its store",
                p.display()
            )))
        };
        for out in std::iter::once(self.out.clone()).chain(crate::export::sidecar(&self.out)) {
            if resolved(&out) == scene {
                return refuse("output", &out, &format!("is the scene {}", self.scene.display()));
            }
            if is_within(&out, &store) || is_within(&store, &out) {
                return refuse(
                    "output",
                    &out,
                    &format!("lies inside the job's store {}", store.display()),
                );
            }
        }
        let dirs = std::iter::once(("job directory", &job)).chain(self.report.iter().map(|r| ("report directory", r)));
        for (what, dir) in dirs {
            if is_within(&scene, dir) {
                return refuse(what, dir, &format!("is or contains the scene {}", self.scene.display()));
            }
        }
        if let Some(r) = &self.report {
            if is_within(r, &store) || is_within(&store, r) {
                return refuse(
                    "report directory",
                    r,
                    &format!("overlaps the job's store {}", store.display()),
                );
            }
        }
        Ok(())
    }
}

/// Name of the environment variable that makes the job stop at a task boundary and wait there, so that
/// the crash tests can kill it at exactly that moment. Boundaries are named after the task just finished:
/// `import`, `predecimate`, `importance-gN`, `reduce`, `refine-N`, `export`, `report`.
pub const PAUSE_AT: &str = "MESHLIGHT_TEST_PAUSE_AT";

/// A task boundary: with [`PAUSE_AT`] naming it, say so on stderr and wait to be killed.
fn checkpoint(name: &str) {
    if std::env::var(PAUSE_AT).is_ok_and(|v| v == name) {
        eprintln!("meshlight: paused at {name}");
        loop {
            std::thread::sleep(std::time::Duration::from_secs(3600));
        }
    }
}

/// Write `bytes` to `path` atomically (temporary file, fsync, rename, fsync of the directory).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let mut f = crate::export::OutFile::create(path)?;
    f.writer().write_all(bytes).at(path)?;
    f.commit()?;
    if let Some(dir) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        crate::store::sync_dir(dir)?;
    }
    Ok(())
}

/// The differences between the plan a job was started with and the one asked for now.
fn plan_differences(old: &Plan, new: &Plan) -> Vec<String> {
    let (a, b) = (serde_json::to_value(old), serde_json::to_value(new));
    let (Ok(serde_json::Value::Object(a)), Ok(serde_json::Value::Object(b))) = (a, b) else {
        return vec!["the plan".into()];
    };
    a.iter()
        .filter(|(k, v)| b.get(*k) != Some(v))
        .map(|(k, v)| format!("{k}: {v} then, {} now", b.get(k).cloned().unwrap_or_default()))
        .collect()
}

/// Marks the export done: the output and its size.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Done {
    out: PathBuf,
    generation: u32,
    bytes: u64,
}

/// Run (or resume) the job.
pub fn run(opts: &Options) -> Result<JobReport> {
    let started = Instant::now();
    opts.check()?;
    let job = opts.job_dir();
    let plan_path = job.join("plan.json");
    if std::fs::symlink_metadata(&job).is_ok()
        && std::fs::symlink_metadata(&plan_path).is_err()
        && !is_unstarted_job(&job)?
    {
        return Err(Error::usage(format!(
            "{}: exists and is not a meshlight job (it has no plan.json); give a new or empty --job directory",
            job.display()
        )));
    }
    std::fs::create_dir_all(&job).at(&job)?;
    // One process at a time runs a job: a second one would remove the first one's scratch files.
    let _lock = take_job_lock(&job)?;
    let plan = opts.plan()?;
    if plan_path.exists() {
        let text = std::fs::read_to_string(&plan_path).at(&plan_path)?;
        let old: Plan =
            serde_json::from_str(&text).map_err(|e| Error::corrupt(&plan_path, format!("not a job plan: {e}")))?;
        let diff = plan_differences(&old, &plan);
        if !diff.is_empty() {
            return Err(Error::usage(format!(
                "job {} was started with other options, and its finished work would not fit these: {}. \
                 Run with the same options, give another --job directory, or remove {} to start over",
                job.display(),
                diff.join("; "),
                job.display()
            )));
        }
    } else {
        let text = serde_json::to_string_pretty(&plan).map_err(|e| Error::usage(e.to_string()))?;
        write_atomic(&plan_path, text.as_bytes())?;
    }
    let store_dir = job.join("store");
    let pictures = job.join("pictures");
    std::fs::create_dir_all(&pictures).at(&pictures)?;
    crate::util::scratch::remove_stale_files(&plan_path);
    crate::util::scratch::remove_stale_files(&job.join("done.json"));
    crate::util::scratch::remove_stale_files(&opts.out);
    if let Some(dir) = &opts.report {
        for name in crate::report::FILES {
            crate::util::scratch::remove_stale_files(&dir.join(name));
        }
    }

    let mut report = JobReport {
        job: job.clone(),
        store: store_dir.clone(),
        out: opts.out.clone(),
        resumed: Vec::new(),
        import: None,
        predecimate: None,
        importance: Vec::new(),
        reduce: None,
        refine: Vec::new(),
        export: None,
        report: None,
        generation: 0,
        vertices_before: 0,
        vertices_after: 0,
        triangles_before: 0,
        triangles_after: 0,
        seconds: 0.0,
    };

    // Import. A store that an interrupted replacement left aside is put back first, so that the job's
    // progress is found.
    crate::store::place::recover(&store_dir, true)?;
    if store_dir.join(MANIFEST).exists() {
        report.resumed.push("import".into());
        // Opening for write removes what an interrupted stage left that the manifest does not list.
        drop(Store::open_for_write(&store_dir)?);
    } else {
        let r = import(
            &opts.scene,
            &store_dir,
            &ImportOptions {
                memory_limit: opts.memory_limit,
                force: true,
                quiet: opts.quiet,
                allow_outside_paths: opts.allow_outside_paths,
            },
        )?;
        report.import = Some(r);
    }
    checkpoint("import");

    // Every mesh must fit the memory limit in every stage before any is run: a stage that failed a mesh
    // for memory would leave a generation the job cannot build on, and the limit would decide results.
    if find_stage(&store_dir, "reduce")?.is_empty() {
        check_meshes_fit(&store_dir, opts)?;
    }

    // Predecimate.
    let find = |stage: &str| find_stage(&store_dir, stage);
    let proxy = match find("predecimate")?.first() {
        Some(&id) => {
            // The proxy's size follows the memory limit when the final reduction would not fit it, and
            // the limit is not part of the plan: a proxy made under another limit is refused, not mixed in.
            let s = Store::open(&store_dir)?;
            let made = serde_json::from_str::<serde_json::Value>(&s.generation(Some(id))?.params)
                .ok()
                .and_then(|v| v.get("reduction")?.as_f64());
            let reducible = predecimate::reducible_vertices(s.generation(Some(0))?, opts.vertex_threshold);
            let wanted = proxy_target(&store_dir, opts)?.reduction(reducible)?;
            if made.is_some_and(|m| (m - wanted).abs() > 1e-9) {
                return Err(Error::usage(format!(
                    "job {}: its proxy was pre-decimated by {:.6} under another --memory-limit, this limit \
                     asks for {wanted:.6}; run with the earlier limit or remove the job directory",
                    job.display(),
                    made.unwrap_or_default()
                )));
            }
            report.resumed.push("predecimate".into());
            id
        }
        None => {
            let r = predecimate::run(
                &store_dir,
                &predecimate::Options {
                    target: proxy_target(&store_dir, opts)?,
                    vertex_threshold: opts.vertex_threshold,
                    memory_limit: opts.memory_limit,
                    quiet: opts.quiet,
                },
            )?;
            let id = r.generation;
            report.predecimate = Some(r);
            id
        }
    };
    checkpoint("predecimate");

    // Importance on the proxy, then reduce; each refinement pass gathers on the latest and reduces again.
    let needs_importance = opts.mode != Mode::Geometric;
    let reduce_opts = |source: Option<u32>, stage: &str| reduce::Options {
        target: Target::Reduction(opts.reduction),
        mode: opts.mode,
        weights: opts.weights,
        source,
        vertex_threshold: opts.vertex_threshold,
        min_vertices: 4,
        cull_invisible: opts.cull_invisible,
        memory_limit: opts.memory_limit,
        quiet: opts.quiet,
        stage: stage.into(),
        allow_untraced: true,
    };
    let mut latest = proxy;
    for pass in 0..=opts.passes {
        let (stage, done) = if pass == 0 {
            ("reduce", find("reduce")?.first().copied())
        } else {
            ("refine", find("refine")?.get(pass as usize - 1).copied())
        };
        if let Some(id) = done {
            report.resumed.push(if pass == 0 {
                "importance and reduce".into()
            } else {
                format!("refinement pass {pass}")
            });
            latest = id;
            continue;
        }
        if needs_importance {
            if has_importance(&store_dir, latest)? {
                report.resumed.push(format!("importance on generation {latest}"));
            } else {
                report
                    .importance
                    .push(gather_with_pictures(&store_dir, latest, opts, &pictures)?);
            }
            checkpoint(&format!("importance-g{latest}"));
        }
        let source = needs_importance.then_some(latest);
        let r = if pass == 0 {
            reduce::run(&store_dir, &reduce_opts(source, stage))?
        } else {
            // A pass repeats the reduction it refines, from the latest importance.
            let s = Store::open(&store_dir)?;
            let p = refine::reduce_params(s.generation(Some(latest))?)?;
            drop(s);
            let o = reduce::Options {
                allow_untraced: true,
                ..refine::options_like(&p, latest, opts.memory_limit, opts.quiet)
            };
            reduce::run(&store_dir, &o)?
        };
        latest = r.generation;
        if pass == 0 {
            report.reduce = Some(r);
            checkpoint("reduce");
        } else {
            report.refine.push(r);
            checkpoint(&format!("refine-{pass}"));
        }
    }
    report.generation = latest;

    // Export.
    let done_path = job.join("done.json");
    let done = Done {
        out: opts.out.clone(),
        generation: latest,
        bytes: 0,
    };
    let finished: Option<Done> = std::fs::read_to_string(&done_path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let out_bytes = std::fs::metadata(&opts.out).map(|m| m.len()).ok();
    let store = Store::open(&store_dir)?;
    if finished
        .as_ref()
        .is_some_and(|d| d.out == done.out && d.generation == latest && Some(d.bytes) == out_bytes)
    {
        report.resumed.push("export".into());
    } else {
        let r = export(
            &store,
            &opts.out,
            &ExportOptions {
                generation: Some(latest),
                quiet: opts.quiet,
                force: false,
            },
        )?;
        let bytes = std::fs::metadata(&opts.out).at(&opts.out)?.len();
        let text = serde_json::to_string_pretty(&Done { bytes, ..done }).map_err(|e| Error::usage(e.to_string()))?;
        write_atomic(&done_path, text.as_bytes())?;
        report.export = Some(r);
    }
    checkpoint("export");
    let g0 = store.generation(Some(0))?;
    let gl = store.generation(Some(latest))?;
    report.vertices_before = g0.meshes.iter().map(|m| m.vertex_count).sum();
    report.triangles_before = g0.meshes.iter().map(|m| m.triangle_count).sum();
    report.vertices_after = gl.meshes.iter().map(|m| m.vertex_count).sum();
    report.triangles_after = gl.meshes.iter().map(|m| m.triangle_count).sum();

    if let Some(dir) = &opts.report {
        report.report = Some(super::report::write_job_report(dir, &store, latest, opts, &pictures)?);
        checkpoint("report");
    }
    report.seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

/// Name of the job's lock file, held (advisory lock) by the one process that runs the job.
pub const JOB_LOCK: &str = "LOCK";

/// Whether `job`, a folder without a plan, holds nothing but what a job killed before writing its plan
/// leaves: its empty `LOCK` and scratch files of the plan. Only such a folder (or an empty one) is taken
/// as a job to start; any other content is a user's.
fn is_unstarted_job(job: &Path) -> Result<bool> {
    for e in std::fs::read_dir(job).at(job)? {
        let e = e.at(job)?;
        let name = e.file_name();
        let name = name.to_string_lossy();
        let regular = e.file_type().at(job)?.is_file();
        let ours = regular
            && if name == JOB_LOCK {
                e.metadata().at(job)?.len() == 0
            } else {
                name.starts_with(".plan.json.tmp")
            };
        if !ours {
            return Ok(false);
        }
    }
    Ok(true)
}

fn take_job_lock(job: &Path) -> Result<std::fs::File> {
    let p = job.join(JOB_LOCK);
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&p)
        .at(&p)?;
    match f.try_lock() {
        Ok(()) => Ok(f),
        Err(std::fs::TryLockError::WouldBlock) => Err(Error::usage(format!(
            "{}: busy: another meshlight process is running this job",
            job.display()
        ))),
        Err(std::fs::TryLockError::Error(e)) => Err(Error::io(&p, e)),
    }
}

/// Ids of the generations a stage made, oldest first.
fn find_stage(store_dir: &Path, stage: &str) -> Result<Vec<u32>> {
    let s = Store::open(store_dir)?;
    Ok(s.manifest()
        .generations
        .iter()
        .filter(|g| g.stage == stage)
        .map(|g| g.id)
        .collect())
}

/// Refuse, before any stage runs, a scene whose meshes do not each fit the memory limit in the
/// pre-decimation and in the reduction (with the proxy's importance), naming the mesh that needs the
/// most. Nothing is committed, so a rerun with a larger limit goes on from the import.
fn check_meshes_fit(store_dir: &Path, opts: &Options) -> Result<()> {
    let s = Store::open(store_dir)?;
    let g0 = s.generation(Some(0))?;
    let proxy_reduction =
        proxy_target(store_dir, opts)?.reduction(predecimate::reducible_vertices(g0, opts.vertex_threshold))?;
    let keep = 1.0 - proxy_reduction;
    let mut over: Vec<(u64, u32)> = Vec::new();
    for e in g0
        .meshes
        .iter()
        .filter(|e| predecimate::is_reducible(e, opts.vertex_threshold))
    {
        let source = (opts.mode != Mode::Geometric).then(|| {
            let v = (e.vertex_count as f64 * keep).ceil() as u64;
            (v, (e.triangle_count as f64 * keep).ceil() as u64)
        });
        let need = predecimate::working_set(e.vertex_count, e.triangle_count).max(reduce::mesh_working_set(e, source));
        if need > opts.memory_limit {
            over.push((need, e.mesh));
        }
    }
    over.sort_unstable_by(|a, b| b.cmp(a));
    let Some(&(needed, mesh)) = over.first() else {
        return Ok(());
    };
    let name = s.scene().meshes.get(mesh as usize).map_or("", |m| m.name.as_str());
    let more = match over.len() {
        1 => String::new(),
        n => format!(" (the largest of {n} meshes over the limit)"),
    };
    Err(Error::Memory {
        what: format!("mesh {mesh} '{name}'{more}"),
        needed,
        limit: opts.memory_limit,
    })
}

/// The pre-decimation's target: the final reduction (ALGORITHM.md section 2), or more where the proxy at
/// that reduction would not fit in memory, since importance is gathered on the whole proxy at once (half
/// the limit, by the proxy's measured bytes per vertex: two triangles and one vertex each).
fn proxy_target(store_dir: &Path, opts: &Options) -> Result<Target> {
    let s = Store::open(store_dir)?;
    let g = s.generation(Some(0))?;
    let reducible = predecimate::reducible_vertices(g, opts.vertex_threshold);
    let fits = opts.memory_limit / 2 / (2 * 96 + 32);
    let wanted = ((1.0 - opts.reduction) * reducible as f64).ceil() as u64;
    Ok(if wanted > fits {
        Target::SceneVertices(fits)
    } else {
        Target::Reduction(opts.reduction)
    })
}

fn has_importance(store_dir: &Path, generation: u32) -> Result<bool> {
    let s = Store::open(store_dir)?;
    Ok(s.generation(Some(generation))?
        .meshes
        .iter()
        .any(|m| m.importance.is_some()))
}

/// The heatmap and shadow-mask pictures of the importance gathered on `generation`.
pub(crate) fn picture_paths(pictures: &Path, generation: u32) -> (PathBuf, PathBuf) {
    (
        pictures.join(format!("g{generation:04}-heatmap.png")),
        pictures.join(format!("g{generation:04}-shadow-mask.png")),
    )
}

/// Gather importance on `generation` and draw its pictures before the importance is attached.
fn gather_with_pictures(
    store_dir: &Path,
    generation: u32,
    opts: &Options,
    pictures: &Path,
) -> Result<importance::Report> {
    importance::check_memory(store_dir, Some(generation), opts.memory_limit)?;
    let (heat, mask) = picture_paths(pictures, generation);
    let weights = Weights {
        shadows: opts.mode == Mode::Full,
        ..opts.weights
    };
    importance::run_with(store_dir, Some(generation), &opts.gather(true), |proxy, imp| {
        let img = importance::heatmap(proxy, imp, &weights, opts.width, opts.height);
        importance::write_display_png(&img, &heat)?;
        if let Some(m) = &imp.masks {
            importance::write_display_png(&m.image(), &mask)?;
        }
        // Durable before the importance is attached: the store lists it only if the pictures exist.
        for p in [&heat, &mask] {
            if p.exists() {
                std::fs::File::open(p).and_then(|f| f.sync_all()).at(p)?;
            }
        }
        crate::store::sync_dir(pictures)
    })
}

impl JobReport {
    /// The report as text.
    pub fn text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        if let Some(r) = &self.import {
            let _ = writeln!(
                s,
                "import: {} meshes, {} vertices, {} triangles",
                r.meshes, r.vertices, r.triangles
            );
        }
        if let Some(r) = &self.predecimate {
            let _ = writeln!(
                s,
                "predecimate: {} -> {} vertices (proxy, generation {}), {:.2} s",
                r.vertices_before, r.vertices_after, r.generation, r.seconds
            );
        }
        for r in &self.importance {
            let _ = writeln!(
                s,
                "importance on generation {}: {} iterations at {}x{}, {:.2} s",
                r.generation, r.iterations, r.width, r.height, r.timings.gather
            );
            for m in &r.skipped {
                let what = if m.whole { "not traced" } else { "partly traced" };
                let _ = writeln!(s, "  mesh '{}' {what}: {}", m.name, m.reason);
            }
        }
        if let Some(r) = &self.reduce {
            s += &r.text();
        }
        for r in &self.refine {
            s += &r.text();
        }
        if !self.resumed.is_empty() {
            let _ = writeln!(s, "already done: {}", self.resumed.join(", "));
        }
        let _ = writeln!(
            s,
            "wrote {} (generation {}): {} -> {} vertices, {} -> {} triangles, in {:.2} s; job in {}",
            self.out.display(),
            self.generation,
            self.vertices_before,
            self.vertices_after,
            self.triangles_before,
            self.triangles_after,
            self.seconds,
            self.job.display()
        );
        if let Some(r) = &self.report {
            let _ = writeln!(
                s,
                "report {}: RMSE {:.4}, mean FLIP {:.4}",
                r.index.display(),
                r.error.rmse,
                r.error.flip_mean
            );
        }
        s
    }
}
