//! The main job, `meshlight run SCENE OUT` (ALGORITHM.md section 1): import, predecimate, importance,
//! reduce, refine and export as one resumable job, and the optional report.
//!
//! The job is a script of named tasks ([`run`]) over one context ([`Ctx`]: the store, opened once, the
//! plan and the options). Every task's result is a generation of the store, keyed by the stage, the
//! generation it was made from and its parameters ([`super::params`]); a task is done exactly when the
//! store holds a generation with its key, so:
//! - running the same command again after a crash, a `kill -9` or a power cut resumes at the first task
//!   whose result is missing, and every task is deterministic (importance depends on the seed only,
//!   decimation on nothing but its input), so a resumed job writes the same bytes as an uninterrupted one;
//! - running it with another `--reduction`, `--mode`, `--iterations`... redoes only the tasks whose key
//!   changed, and writes the same bytes as a fresh job with those options. Results of other keys stay
//!   until `meshlight gc JOB` ([`super::gc`]).
//!
//! Only the scene itself must stay the same ([`Plan::scene_differences`]): a changed scene file is an
//! error. The export is done when `done.json` names the output, the generation and the output's size and
//! the output is there with that size; the report is written again on every run that asks for it (it is
//! cheap beside the job, and deterministic).

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::importance::{self as importance_stage, gather_with_pictures};
use super::params::{self, StageParams};
pub use super::plan::{Plan, Settings};
use super::predecimate::{self, Target};
use super::reduce::{self, Mode};
use super::refine;
use super::tasks::Scope;
use crate::budget::memory::estimate;
use crate::error::{Error, IoContext, Result, Setting};
use crate::export::{export, ExportOptions, ExportReport};
use crate::importance::GatherOptions;
use crate::ingest::{import, ImportOptions, ImportReport};
use crate::store::{Store, MANIFEST};

/// Options of the job.
#[derive(Clone, Debug)]
pub struct Options {
    pub scene: PathBuf,
    pub out: PathBuf,
    /// Job directory (default: `OUT.job` beside OUT).
    pub job: Option<PathBuf>,
    /// What the results depend on; `proxy_reduction` is the pre-decimation's reduction `r_init`
    /// (ALGORITHM.md section 2), or `None` for the final `reduction` (the paper's choice): fixing it makes
    /// the proxy and its importance independent of the reduction, so a run again with another reduction
    /// reuses them.
    pub settings: Settings,
    /// Write the HTML report here.
    pub report: Option<PathBuf>,
    /// Samples per pixel of the report's renders.
    pub report_spp: u32,
    /// The report's render of the original scene, shared by jobs that render the same one (the same scene
    /// file imported alike, the same image settings and seed; the demo's four modes): the first report
    /// renders it into the slot and the others take it from there. `None`: every report renders its own.
    pub report_original: Option<std::sync::Arc<std::sync::OnceLock<crate::trace::Image>>>,
    pub memory_limit: u64,
    pub quiet: bool,
    /// Read files the scene names outside its own folder (see [`crate::ingest::ImportOptions`]).
    pub allow_outside_paths: bool,
    /// Write the output with quantized attributes ([`crate::export::ExportOptions::quantize`]).
    pub quantize: bool,
    /// Compress the output's mesh data ([`crate::export::ExportOptions::compress`]).
    pub compress: crate::export::Compression,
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
    pub importance: Vec<importance_stage::Report>,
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
            iterations: self.settings.iterations,
            width: self.settings.width,
            height: self.settings.height,
            seed: self.settings.seed,
            max_depth: self.settings.max_depth,
            masks,
            cameras: self.settings.cameras.clone(),
            exposure: self.settings.exposure,
            environment: self.settings.environment.clone(),
            ..Default::default()
        }
    }

    fn plan(&self) -> Result<Plan> {
        let (scene, scene_bytes, scene_modified_ns) = Plan::scene_identity(&self.scene)?;
        Ok(Plan {
            meshlight: env!("CARGO_PKG_VERSION").to_string(),
            scene,
            scene_bytes,
            scene_modified_ns,
            settings: self.settings.clone(),
            output: Some(super::plan::Output {
                out: std::path::absolute(&self.out).at(&self.out)?,
                report: match &self.report {
                    Some(r) => Some(std::path::absolute(r).at(r)?),
                    None => None,
                },
                report_spp: self.report_spp,
                quantize: self.quantize,
                compress: self.compress,
                allow_outside_paths: self.allow_outside_paths,
                memory_limit: Some(self.memory_limit),
            }),
        })
    }

    /// The options of the job in `job` as its plan has them, for one of its tasks: the plan must have
    /// been written by `meshlight run --executor ...` (or any run of this meshlight).
    ///
    /// The memory limit is `memory_limit` if given, else the plan's: the tasks of one job share it (the
    /// proxy and the cells of a mesh too large for memory follow it), so inside a Slurm allocation that
    /// grants less ([`crate::util::slurm_memory`]) the task is refused rather than run with another.
    pub fn of_job(job: &Path, memory_limit: Option<u64>, quiet: bool) -> Result<Options> {
        let path = job.join("plan.json");
        if std::fs::symlink_metadata(&path).is_err() {
            return Err(Error::usage(format!(
                "{}: not a meshlight job (it has no plan.json); start one with `meshlight run SCENE OUT --job \
                 {} --executor external`",
                job.display(),
                job.display()
            )));
        }
        let plan = Plan::read(&path)?;
        let Some(o) = plan.output else {
            return Err(Error::usage(format!(
                "{}: the job's plan names no output (written by an older meshlight); run `meshlight run` \
                 on it again",
                path.display()
            )));
        };
        let memory_limit = memory_limit
            .or(o.memory_limit)
            .unwrap_or_else(crate::util::default_memory_limit);
        if let Some(granted) = crate::util::slurm_memory(|k| std::env::var(k).ok()) {
            if granted < memory_limit {
                return Err(Error::usage(format!(
                    "the Slurm allocation grants {} of memory to meshlight (15/16 of --mem), less than the job's \
                     --memory-limit {}: ask for --mem={}M or more",
                    crate::util::human_bytes(granted),
                    crate::util::human_bytes(memory_limit),
                    crate::util::slurm_mem_mib(memory_limit)
                )));
            }
        }
        Ok(Options {
            scene: plan.scene,
            out: o.out,
            job: Some(job.to_path_buf()),
            settings: plan.settings,
            report: o.report,
            report_spp: o.report_spp,
            report_original: None,
            memory_limit,
            quiet,
            allow_outside_paths: o.allow_outside_paths,
            quantize: o.quantize,
            compress: o.compress,
        })
    }

    fn check(&self) -> Result<()> {
        if !(0.0..1.0).contains(&self.settings.reduction) {
            return Err(Error::invalid(
                Setting::Reduction,
                format!("must be in [0, 1), not {}", self.settings.reduction),
            ));
        }
        if let Some(r) = self.settings.proxy_reduction.filter(|r| !(0.0..1.0).contains(r)) {
            return Err(Error::invalid(
                Setting::ProxyReduction,
                format!("must be in [0, 1), not {r}"),
            ));
        }
        for (setting, value) in [
            (Setting::Iterations, self.settings.iterations.fixed().unwrap_or(1)),
            (Setting::Width, self.settings.width),
            (Setting::Height, self.settings.height),
            (Setting::ReportSamples, self.report_spp),
        ] {
            if value == 0 {
                return Err(Error::invalid(setting, "must be at least 1"));
            }
        }
        if self.settings.mode == Mode::Geometric && self.settings.passes > 0 {
            return Err(Error::invalid(
                Setting::Passes,
                "the geometric mode gathers no importance, so refinement has nothing to refine",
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

pub use super::{checkpoint, PAUSE_AT};

use crate::export::write_atomic;

/// Marks the export done: the output and its size.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(super) struct Done {
    pub out: PathBuf,
    pub generation: u32,
    pub bytes: u64,
    /// The generations the exported one was made through, oldest first: what `gc` keeps.
    #[serde(default)]
    pub chain: Vec<u32>,
    /// Whether it was written quantized or compressed: the same generation written otherwise is another
    /// output.
    #[serde(default)]
    pub quantize: bool,
    #[serde(default)]
    pub compress: crate::export::Compression,
}

impl Done {
    /// Where the job in `job` keeps it.
    pub fn path(job: &Path) -> PathBuf {
        job.join("done.json")
    }

    /// The job's record of its last export, if it finished one.
    pub fn read(job: &Path) -> Option<Done> {
        serde_json::from_str(&std::fs::read_to_string(Done::path(job)).ok()?).ok()
    }
}

/// The context every task of a job works in, opened once per process: the options, the plan, the store
/// (opened for writing: it holds the store's lock), the job's folders, and the report being built.
pub struct Ctx<'a> {
    pub opts: &'a Options,
    pub plan: Plan,
    pub store: Store,
    pub job: PathBuf,
    pub pictures: PathBuf,
    pub report: JobReport,
    /// How the script is driven, and whether the one task it was asked for is behind it.
    drive: Drive,
    past: bool,
}

/// How the job's script of tasks is driven ([`drive`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Drive {
    /// Every task here, in order: the local job.
    Local,
    /// The committer of a job run by an engine ([`super::tasks`]): commit what the tasks recorded, do
    /// what needs no decimation, prepare the next stage, and say which task is next.
    Next,
    /// The one task of this name here; every task before it must be done.
    Task(String),
    /// Shard K of N of the per-mesh task of this name (its stage prepared by [`Drive::Next`]).
    Shard(String, super::tasks::Shard),
}

/// The job's next task, as [`Drive::Next`] finds it: its name, and whether its meshes are for shards
/// (`meshlight task JOB NAME --shard K/N` for every K) or it is one task (`meshlight task JOB NAME`).
/// None: the job is done.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct NextTask {
    pub task: Option<String>,
    pub sharded: bool,
    /// Meshes left for the shards.
    pub pending: u64,
    /// The generation in progress the shards write (a reduction's next round is another).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub generation: Option<u32>,
}

impl NextTask {
    /// The next task is `task` (none: the job is done), one task, not for shards.
    fn one(task: Option<String>) -> NextTask {
        NextTask {
            task,
            sharded: false,
            pending: 0,
            generation: None,
        }
    }
}

/// How a driven script ended.
#[derive(Debug)]
pub enum Driven {
    /// It ran what it was asked to (or found it done): the job's report so far.
    Ran(Box<JobReport>),
    /// [`Drive::Next`]: the task to run next.
    Next(NextTask),
}

/// A script stopped before its end: by the drive, or by an error.
enum Halt {
    Stop(Driven),
    Failed(Error),
}

impl From<Error> for Halt {
    fn from(e: Error) -> Halt {
        Halt::Failed(e)
    }
}

type Flow<T> = std::result::Result<T, Halt>;

/// A task of the job: a step whose result is one generation of the store (or, for the export and the
/// report, made from one).
trait Task {
    /// The task's name: in the report's `resumed` list, and the boundary [`PAUSE_AT`] names.
    fn name(&self) -> String;
    /// The generation holding the task's result, if the job has it with the task's key.
    fn done(&self, ctx: &Ctx) -> Option<u32>;
    /// Do the task: commit its generation, record its report, return the generation.
    fn run(&self, ctx: &mut Ctx) -> Result<u32>;
    /// A per-mesh task ([`super::tasks`]): do it in `scope`, returning its generation and the meshes it
    /// left pending (none unless the scope is the committer's).
    fn run_in(&self, ctx: &mut Ctx, _scope: &Scope) -> Result<(u32, u64)> {
        self.run(ctx).map(|id| (id, 0))
    }
    /// Whether its meshes can go to shards.
    fn sharded(&self) -> bool {
        false
    }
}

impl Ctx<'_> {
    /// The task's result: found in the store, or made now (as the drive says).
    fn step(&mut self, task: &dyn Task) -> Flow<u32> {
        let name = task.name();
        // The report belongs to the export's task.
        let asked = match &self.drive {
            Drive::Task(t) | Drive::Shard(t, _) => *t == name || (t == "export" && name == "report"),
            _ => false,
        };
        if self.past && !asked {
            // The task asked for is done.
            return Err(Halt::Stop(Driven::Ran(Box::new(self.report.clone()))));
        }
        let id = match task.done(self) {
            Some(id) => {
                self.report.resumed.push(name.clone());
                self.past |= asked;
                id
            }
            None => match self.drive.clone() {
                Drive::Local => task.run(self)?,
                Drive::Next if task.sharded() => match task.run_in(self, &Scope::Prepare)? {
                    (id, 0) => id,
                    (id, pending) => {
                        return Err(Halt::Stop(Driven::Next(NextTask {
                            task: Some(name),
                            sharded: true,
                            pending,
                            generation: Some(id),
                        })))
                    }
                },
                Drive::Next => return Err(Halt::Stop(Driven::Next(NextTask::one(Some(name))))),
                Drive::Task(_) if asked => {
                    self.past = true;
                    task.run(self)?
                }
                Drive::Shard(_, k) if asked && task.sharded() => {
                    task.run_in(self, &Scope::Shard(k))?;
                    return Err(Halt::Stop(Driven::Ran(Box::new(self.report.clone()))));
                }
                Drive::Shard(t, _) if asked => {
                    return Err(Error::usage(format!("task '{t}' is one task: run it without --shard")).into())
                }
                Drive::Task(t) | Drive::Shard(t, _) => {
                    return Err(Error::state(format!(
                        "task '{t}' cannot run yet: task '{name}' before it is not done (run `meshlight task \
                         JOB next`, which says what to run)"
                    ))
                    .into())
                }
            },
        };
        // What the task freed is not left resident under the next one.
        crate::util::mmap::trim_heap();
        checkpoint(&name);
        Ok(id)
    }
}

/// Pre-decimate the import into the proxy (ALGORITHM.md section 2).
struct Predecimate(predecimate::Options);

impl Task for Predecimate {
    fn name(&self) -> String {
        "predecimate".into()
    }
    fn done(&self, ctx: &Ctx) -> Option<u32> {
        let store = &ctx.store;
        let key = StageParams::Predecimate(predecimate::params(store, &self.0).ok()?);
        params::find(store, Some(0), &key, params::same_key)
    }
    fn run(&self, ctx: &mut Ctx) -> Result<u32> {
        self.run_in(ctx, &Scope::All).map(|(id, _)| id)
    }
    fn run_in(&self, ctx: &mut Ctx, scope: &Scope) -> Result<(u32, u64)> {
        let r = predecimate::run_in(&mut ctx.store, &self.0, scope)?;
        let done = (r.generation, r.pending);
        ctx.report.predecimate = Some(r);
        Ok(done)
    }
    fn sharded(&self) -> bool {
        true
    }
}

/// Gather importance on a generation (section 3), with its shadow-mask picture.
struct Importance {
    on: u32,
    gather: GatherOptions,
}

impl Task for Importance {
    fn name(&self) -> String {
        format!("importance-g{}", self.on)
    }
    fn done(&self, ctx: &Ctx) -> Option<u32> {
        params::find(
            &ctx.store,
            Some(self.on),
            &StageParams::Importance(self.gather.keyed()),
            params::same_key,
        )
    }
    fn run(&self, ctx: &mut Ctx) -> Result<u32> {
        let limit = ctx.opts.memory_limit;
        let r = gather_with_pictures(&mut ctx.store, self.on, &self.gather, limit, &ctx.pictures)?;
        let id = r.generation;
        ctx.report.importance.push(r);
        Ok(id)
    }
}

/// Reduce the originals (sections 5 to 7): pass 0 is the reduction, each later pass a refinement.
struct Reduce {
    pass: u32,
    opts: reduce::Options,
}

impl Task for Reduce {
    fn name(&self) -> String {
        match self.pass {
            0 => "reduce".into(),
            n => format!("refine-{n}"),
        }
    }
    fn done(&self, ctx: &Ctx) -> Option<u32> {
        reduce::finished(&ctx.store, &self.opts)
    }
    fn run(&self, ctx: &mut Ctx) -> Result<u32> {
        self.run_in(ctx, &Scope::All).map(|(id, _)| id)
    }
    fn run_in(&self, ctx: &mut Ctx, scope: &Scope) -> Result<(u32, u64)> {
        let r = reduce::run_in(&mut ctx.store, &self.opts, scope)?;
        let done = (r.generation, r.pending);
        match self.pass {
            0 => ctx.report.reduce = Some(r),
            _ => ctx.report.refine.push(r),
        }
        Ok(done)
    }
    fn sharded(&self) -> bool {
        true
    }
}

/// Run (or resume) the job: the script of its tasks, all here.
pub fn run(opts: &Options) -> Result<JobReport> {
    match drive(opts, Drive::Local)? {
        Driven::Ran(r) => Ok(*r),
        Driven::Next(_) => Err(Error::internal("the local job stopped before its end")),
    }
}

/// Drive the job's script as `how` says ([`Drive`]).
pub fn drive(opts: &Options, how: Drive) -> Result<Driven> {
    let started = Instant::now();
    // The job folder, its lock and plan, and the import: the store every later task works on.
    let (ctx, _lock) = match open_driven(opts, &how)? {
        Ok(x) => x,
        Err(stop) => return Ok(stop),
    };
    let mut ctx = ctx;
    ctx.drive = how.clone();
    match script(&mut ctx, started) {
        Ok(()) => {}
        Err(Halt::Failed(e)) => return Err(e),
        Err(Halt::Stop(Driven::Ran(mut r))) => {
            r.seconds = started.elapsed().as_secs_f64();
            return Ok(Driven::Ran(r));
        }
        Err(Halt::Stop(d)) => return Ok(d),
    }
    Ok(match how {
        Drive::Next => Driven::Next(NextTask::one(None)),
        Drive::Task(t) | Drive::Shard(t, _) if !ctx.past => {
            return Err(Error::usage(format!(
                "this job has no task '{t}' (`meshlight task JOB next` names the next one)"
            )))
        }
        _ => Driven::Ran(Box::new(ctx.report)),
    })
}

/// The tasks of the job, in order, each found done or run as the context's drive says.
fn script(ctx: &mut Ctx, started: Instant) -> Flow<()> {
    let opts = ctx.opts;
    // Every mesh must fit the memory limit in every stage before any is run: a stage that failed a mesh
    // for memory would leave a generation the job cannot build on, and the limit would decide results.
    check_meshes_fit(ctx)?;
    // The proxy: the scene reduced by quadric error alone, small enough to path trace in memory.
    let proxy = ctx.step(&Predecimate(predecimate::Options {
        target: proxy_target(&ctx.store, opts, &predecimate::emitters(&ctx.store)?)?,
        vertex_threshold: opts.settings.vertex_threshold,
        memory_limit: opts.memory_limit,
        quiet: opts.quiet,
    }))?;
    // Importance on the proxy, then the reduction it drives; each refinement pass gathers on the latest
    // reduction (it is the better proxy now) and reduces the originals again with the same parameters.
    let needs_importance = opts.settings.mode != Mode::Geometric;
    let mut latest = proxy;
    for pass in 0..=opts.settings.passes {
        let source = if needs_importance {
            Some(ctx.step(&Importance {
                on: latest,
                gather: opts.gather(true),
            })?)
        } else {
            None
        };
        let reduce_opts = if pass == 0 {
            reduce::Options {
                target: Target::Reduction(opts.settings.reduction),
                mode: opts.settings.mode,
                weights: opts.settings.weights(),
                source,
                vertex_threshold: opts.settings.vertex_threshold,
                min_vertices: 4,
                cull_invisible: opts.settings.cull_invisible,
                memory_limit: opts.memory_limit,
                quiet: opts.quiet,
                stage: "reduce".into(),
                allow_untraced: true,
                known_floors: Vec::new(),
                reduce_emitters: opts.settings.reduce_emitters,
            }
        } else {
            let p = refine::reduce_params(ctx.store.generation(Some(latest))?)?;
            // `source` is there: geometric mode has no passes (Options::check).
            let source = source.unwrap_or(latest);
            reduce::Options {
                allow_untraced: true,
                ..refine::options_like(&p, source, opts.memory_limit, opts.quiet)
            }
        };
        latest = ctx.step(&Reduce {
            pass,
            opts: reduce_opts,
        })?;
    }
    // The output, and the report's pictures of what was kept and why.
    ctx.step(&Export(latest))?;
    if let Some(dir) = &opts.report {
        // Drawn by the export's task; the committer does not wait for it.
        if ctx.drive != Drive::Next {
            ctx.step(&Report { shows: latest, dir })?;
        }
    }
    let count = |g: &crate::store::Generation| {
        (
            g.meshes.iter().map(|m| m.vertex_count).sum(),
            g.meshes.iter().map(|m| m.triangle_count).sum(),
        )
    };
    let before = count(ctx.store.generation(Some(0))?);
    let after = count(ctx.store.generation(Some(latest))?);
    let report = &mut ctx.report;
    report.generation = latest;
    (report.vertices_before, report.triangles_before) = before;
    (report.vertices_after, report.triangles_after) = after;
    report.seconds = started.elapsed().as_secs_f64();
    Ok(())
}

/// The job opened as `how` drives it: the context and the job's lock (a shard takes none: many run at
/// once), or where the drive stops at once (the import is the next task, or it was the one asked for).
#[allow(clippy::type_complexity)]
fn open_driven<'a>(
    opts: &'a Options,
    how: &Drive,
) -> Result<std::result::Result<(Ctx<'a>, Option<std::fs::File>), Driven>> {
    let store_dir = opts.job_dir().join("store");
    let imported = || {
        crate::store::place::recover(&store_dir, false)?;
        Ok::<bool, Error>(store_dir.join(MANIFEST).exists())
    };
    match how {
        Drive::Local => {}
        Drive::Task(t) if t == "import" => {
            let (ctx, _lock) = open(opts)?;
            return Ok(Err(Driven::Ran(Box::new(ctx.report))));
        }
        Drive::Next if !imported()? => return Ok(Err(Driven::Next(NextTask::one(Some("import".into()))))),
        Drive::Next => {}
        Drive::Task(t) | Drive::Shard(t, _) if !imported()? => {
            return Err(Error::state(format!(
                "task '{t}' cannot run yet: the scene is not imported (run `meshlight task JOB import`)"
            )))
        }
        Drive::Task(_) => {}
        Drive::Shard(..) => return open_shard(opts).map(|ctx| Ok((ctx, None))),
    }
    let (ctx, lock) = open(opts)?;
    Ok(Ok((ctx, Some(lock))))
}

/// The job as one shard of a per-mesh task sees it: its plan as it is, and the store read-only (shards
/// write only their own attempts' files, [`crate::store::task`]).
fn open_shard(opts: &Options) -> Result<Ctx<'_>> {
    opts.check()?;
    let job = opts.job_dir();
    let plan = Plan::read(&job.join("plan.json"))?;
    let store = Store::open(&job.join("store"))?;
    Ok(Ctx {
        opts,
        plan,
        store,
        pictures: job.join("pictures"),
        report: JobReport::empty(&job, opts),
        job,
        drive: Drive::Local,
        past: false,
    })
}

/// Plan the job without running anything: check the options, take the job's lock, and check or write
/// the plan. Returns the job folder, its lock and the plan. `meshlight run --executor external` stops
/// here; an engine then drives the job with `meshlight task` ([`drive`]).
pub fn plan_job(opts: &Options) -> Result<(PathBuf, std::fs::File, Plan)> {
    opts.check()?;
    let job = opts.job_dir();
    let plan_path = job.join("plan.json");
    if std::fs::symlink_metadata(&job).is_ok()
        && std::fs::symlink_metadata(&plan_path).is_err()
        && !is_unstarted_job(&job)?
    {
        return Err(Error::usage(format!(
            "{}: exists and is not a meshlight job (it has no plan.json); give a new or empty job folder",
            job.display()
        )));
    }
    std::fs::create_dir_all(&job).at(&job)?;
    // One process at a time runs a job: a second one would remove the first one's scratch files.
    let lock = take_job_lock(&job)?;
    let plan = opts.plan()?;
    if plan_path.exists() {
        let old = Plan::read(&plan_path)?;
        let diff = old.scene_differences(&plan);
        if !diff.is_empty() {
            return Err(Error::usage(format!(
                "job {} was started on another scene (or another meshlight), whose import every result \
                 builds on: {}. Give another job folder, or remove {} to start over",
                job.display(),
                diff.join("; "),
                job.display()
            )));
        }
    }
    crate::util::scratch::remove_stale_files(&plan_path);
    if !plan_path.exists() || Plan::read(&plan_path).ok().as_ref() != Some(&plan) {
        write_atomic(&plan_path, plan.json().as_bytes())?;
    }
    Ok((job, lock, plan))
}

/// Open the job: check the options, take the job's lock, check or write the plan, and import the scene
/// (or find it imported). Returns the context and the lock, held until the job ends.
fn open(opts: &Options) -> Result<(Ctx<'_>, std::fs::File)> {
    let (job, lock, plan) = plan_job(opts)?;
    let store_dir = job.join("store");
    let pictures = job.join("pictures");
    std::fs::create_dir_all(&pictures).at(&pictures)?;
    crate::util::scratch::remove_stale_files(&Done::path(&job));
    crate::util::scratch::remove_stale_files(&opts.out);
    if let Some(dir) = &opts.report {
        for name in crate::report::FILES {
            crate::util::scratch::remove_stale_files(&dir.join(name));
        }
    }
    let mut report = JobReport::empty(&job, opts);
    // A store that an interrupted replacement left aside is put back first, so that the job's progress
    // is found.
    crate::store::place::recover(&store_dir, true)?;
    if store_dir.join(MANIFEST).exists() {
        report.resumed.push("import".into());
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
    // Opening for write removes what an interrupted task left that the manifest does not list.
    let store = Store::open_for_write(&store_dir)?;
    // The textures an OBJ output writes beside it are known now: a file of the user's where one goes is
    // refused before the long stages, not at the export.
    if crate::ingest::Format::of(&opts.out).is_ok_and(|f| f == crate::ingest::Format::Obj) {
        crate::export::obj::check_images(store.scene(), &opts.out, false)?;
    }
    let ctx = Ctx {
        opts,
        plan,
        store,
        job,
        pictures,
        report,
        drive: Drive::Local,
        past: false,
    };
    Ok((ctx, lock))
}

/// Write generation `.0` to the output; `done.json` marks it written.
struct Export(u32);

impl Task for Export {
    fn name(&self) -> String {
        "export".into()
    }
    fn done(&self, ctx: &Ctx) -> Option<u32> {
        let opts = ctx.opts;
        let finished = Done::read(&ctx.job)?;
        let out_bytes = std::fs::metadata(&opts.out).map(|m| m.len()).ok();
        // The output as an absolute path: the tasks of an engine name it so (the plan's), a local run as
        // given.
        let same_out = |a: &Path, b: &Path| a == b || std::path::absolute(a).ok() == std::path::absolute(b).ok();
        (same_out(&finished.out, &opts.out)
            && finished.generation == self.0
            && finished.quantize == opts.quantize
            && finished.compress == opts.compress
            && Some(finished.bytes) == out_bytes)
            .then_some(self.0)
    }
    fn run(&self, ctx: &mut Ctx) -> Result<u32> {
        let opts = ctx.opts;
        let r = export(
            &ctx.store,
            &opts.out,
            &ExportOptions {
                generation: Some(self.0),
                quiet: opts.quiet,
                force: false,
                // Resumable at mesh granularity: its progress is kept in the job.
                resume: Some(ctx.job.clone()),
                up: Default::default(),
                quantize: opts.quantize,
                compress: opts.compress,
            },
        )?;
        let bytes = std::fs::metadata(&opts.out).at(&opts.out)?.len();
        let done = Done {
            out: opts.out.clone(),
            generation: self.0,
            bytes,
            chain: super::gc::chain(&ctx.store, self.0),
            quantize: opts.quantize,
            compress: opts.compress,
        };
        let text = serde_json::to_string_pretty(&done).map_err(|e| Error::internal(e.to_string()))?;
        write_atomic(&Done::path(&ctx.job), text.as_bytes())?;
        ctx.report.export = Some(r);
        Ok(self.0)
    }
}

/// The HTML report on generation `shows`: renders before and after, their difference, the importance
/// pictures. Drawn on every run that asks for it (it is the run's account, not a result to reuse).
struct Report<'a> {
    shows: u32,
    dir: &'a Path,
}

impl Task for Report<'_> {
    fn name(&self) -> String {
        "report".into()
    }
    fn done(&self, _: &Ctx) -> Option<u32> {
        None
    }
    fn run(&self, ctx: &mut Ctx) -> Result<u32> {
        let opts = ctx.opts;
        let files = super::report::write_job_report(
            self.dir,
            &ctx.store,
            self.shows,
            &super::report::ReportOptions {
                plan: &ctx.plan,
                scene: &opts.scene,
                out: &opts.out,
                spp: opts.report_spp,
                memory_limit: opts.memory_limit,
                pictures: &ctx.pictures,
                original: opts.report_original.as_deref(),
            },
        )?;
        ctx.report.report = Some(files);
        Ok(self.shows)
    }
}

/// The pre-decimation's target: `r_init`, the final reduction unless `--proxy-reduction` fixes it
/// (ALGORITHM.md section 2), or more where the proxy at that reduction would not fit in memory, since
/// importance is gathered on the whole proxy at once.
fn proxy_target(store: &Store, opts: &Options, emitters: &[u32]) -> Result<Target> {
    let g = store.generation(Some(0))?;
    // The proxy keeps every emitter whole.
    let reducible = predecimate::reducible_vertices(g, opts.settings.vertex_threshold, emitters);
    let fits = estimate::proxy_vertices_fitting(opts.memory_limit);
    let r_init = opts.settings.proxy_reduction.unwrap_or(opts.settings.reduction);
    let wanted = ((1.0 - r_init) * reducible as f64).ceil() as u64;
    Ok(if wanted > fits {
        Target::SceneVertices(fits)
    } else {
        Target::Reduction(r_init)
    })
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

pub(super) fn take_job_lock(job: &Path) -> Result<std::fs::File> {
    let p = job.join(JOB_LOCK);
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&p)
        .at(&p)?;
    match f.try_lock() {
        Ok(()) => Ok(f),
        Err(std::fs::TryLockError::WouldBlock) => {
            Err(Error::busy(job, "another meshlight process is running this job"))
        }
        Err(std::fs::TryLockError::Error(e)) => Err(Error::io(&p, e)),
    }
}

/// Refuse, before any stage runs, a scene whose meshes do not each fit the memory limit in the
/// pre-decimation and in the reduction (with the proxy's importance), naming the mesh that needs the
/// most. Nothing is committed, so a rerun with a larger limit goes on from the import.
fn check_meshes_fit(ctx: &Ctx) -> Result<()> {
    let (s, opts) = (&ctx.store, ctx.opts);
    let g0 = s.generation(Some(0))?;
    let emitters = predecimate::emitters(s)?;
    let proxy_reduction = proxy_target(s, opts, &emitters)?.reduction(predecimate::reducible_vertices(
        g0,
        opts.settings.vertex_threshold,
        &emitters,
    ))?;
    let keep = 1.0 - proxy_reduction;
    let mut over: Vec<(u64, u32)> = Vec::new();
    for e in g0
        .meshes
        .iter()
        .filter(|e| predecimate::is_reducible(e, opts.settings.vertex_threshold, &emitters))
    {
        let source = (opts.settings.mode != Mode::Geometric).then(|| {
            let v = (e.vertex_count as f64 * keep).ceil() as u64;
            (v, (e.triangle_count as f64 * keep).ceil() as u64)
        });
        let need = estimate::decimation(e.vertex_count, e.triangle_count).max(estimate::reduction(e, source));
        // A mesh that does not fit whole is reduced in cells ([`super::cells`]), which need far less.
        let need = match need > opts.memory_limit {
            true => super::cells::least_bytes(e.vertex_count, source.is_some()),
            false => need,
        };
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
    Err(Error::memory(
        format!("mesh {mesh} '{name}'{more}"),
        needed,
        opts.memory_limit,
    ))
}

impl JobReport {
    /// The report of a job in `job` before any task.
    fn empty(job: &Path, opts: &Options) -> JobReport {
        JobReport {
            job: job.to_path_buf(),
            store: job.join("store"),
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
        }
    }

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
                r.totals.vertices_before, r.totals.vertices_after, r.generation, r.seconds
            );
        }
        for r in &self.importance {
            let _ = writeln!(
                s,
                "importance on generation {}: {} iterations at {}x{}, {:.2} s",
                r.generation, r.iterations, r.width, r.height, r.timings.gather
            );
            if let Some(line) = r.rounds_line() {
                let _ = writeln!(s, "  {line}");
            }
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
