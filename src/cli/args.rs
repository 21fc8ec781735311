//! The command line's flags: one group per concern (the image, a gathering, a reduction's budget, the
//! scene input, a generation), flattened into the commands that share it.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use meshlight::job::predecimate;
use meshlight::job::reduce::Mode;
use meshlight::util::parse_size;
use meshlight::Error;

#[derive(Parser)]
#[command(name = "meshlight", version, about = "Out-of-core mesh reduction guided by light transport", long_about = None)]
pub struct Cli {
    #[command(flatten)]
    pub global: Global,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Args, Clone)]
pub struct Global {
    /// Worker threads (default: all cores).
    #[arg(long, global = true, value_name = "N")]
    pub threads: Option<usize>,
    /// Bound on the process's working memory, e.g. 512MiB or 2GiB (default: half the physical memory).
    #[arg(long, global = true, value_name = "SIZE", value_parser = parse_size)]
    pub memory_limit: Option<u64>,
    /// No progress bars or warnings on stderr.
    #[arg(long, short, global = true)]
    pub quiet: bool,
    /// Print the result as JSON on stdout.
    #[arg(long, global = true)]
    pub json: bool,
}

/// The image every traced command makes: its size, random seed and path length.
#[derive(Args, Clone)]
pub struct ImageArgs {
    /// Image width in pixels.
    #[arg(long, default_value_t = 800)]
    pub width: u32,
    /// Image height in pixels.
    #[arg(long, default_value_t = 600)]
    pub height: u32,
    /// Seed of the random streams (the result depends only on it, not on --threads).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Longest path, in bounces.
    #[arg(long, default_value_t = 16)]
    pub max_depth: u32,
    /// The camera to use, by its name (or its node's); repeat it for several, or `all`. Importance is
    /// gathered over every camera chosen, each with its share of the iterations; a render and the
    /// pictures use the first. Default: the scene's first camera, or one framing the scene.
    #[arg(long = "camera", value_name = "NAME")]
    pub cameras: Vec<String>,
    /// Light the scene with an equirectangular environment map of linear radiance (.exr or .hdr; +Y up,
    /// the image's centre looking along +Z, as Mitsuba's envmap), seen by rays that leave the scene and
    /// sampled for direct light; its shadows count like any light's.
    #[arg(long, value_name = "FILE")]
    pub environment: Option<PathBuf>,
    /// Scale of the environment map's radiance.
    #[arg(long, default_value_t = 1.0, value_name = "S")]
    pub environment_strength: f32,
}

impl ImageArgs {
    /// The environment asked for, read once for its checksum.
    pub fn environment(&self) -> Result<Option<meshlight::trace::EnvironmentSpec>, Error> {
        self.environment
            .as_deref()
            .map(|p| meshlight::trace::EnvironmentSpec::new(p, self.environment_strength))
            .transpose()
    }
}

/// An importance gathering: camera paths per pixel over an image.
#[derive(Args, Clone)]
pub struct GatherArgs {
    /// Camera paths per pixel (the paper's importance iterations), shared by the cameras; or `auto` (the
    /// default): in rounds, from 2 at 800x600 (as many paths at other sizes), until the vertex budgets
    /// and the collapse ranking are stable within their noise (at most 256).
    #[arg(long, default_value = "auto", value_name = "N|auto", value_parser = meshlight::importance::Iterations::parse)]
    pub iterations: meshlight::importance::Iterations,
    /// The display exposure the outshining test judges shadows at: `auto` (from a preview's log-average
    /// luminance, so the light's units do not change the reduction) or a value in stops.
    #[arg(long, default_value = "auto", value_parser = meshlight::trace::Exposure::parse, allow_hyphen_values = true)]
    pub exposure: meshlight::trace::Exposure,
    #[command(flatten)]
    pub image: ImageArgs,
}

impl GatherArgs {
    pub fn options(&self) -> Result<meshlight::importance::GatherOptions, Error> {
        Ok(meshlight::importance::GatherOptions {
            iterations: self.iterations,
            width: self.image.width,
            height: self.image.height,
            seed: self.image.seed,
            max_depth: self.image.max_depth,
            cameras: self.image.cameras.clone(),
            exposure: self.exposure,
            environment: self.image.environment()?,
            ..Default::default()
        })
    }
}

/// Which generation a command reads.
#[derive(Args, Clone)]
pub struct GenerationArg {
    /// Generation: a number or `latest`.
    #[arg(long, default_value = "latest", value_name = "N|latest")]
    pub generation: String,
}

impl GenerationArg {
    pub fn get(&self) -> Result<Option<u32>, Error> {
        parse_generation(&self.generation)
    }
}

/// How a reduction spends its budget: the mode, the importance weights, which meshes take part.
#[derive(Args, Clone)]
pub struct ReduceArgs {
    /// full (the paper), illumination (no shadow terms), geometric (quadric error alone) or rgg15 (Reich et
    /// al. 2015: importance alone orders the collapses, no quadrics, no shadow terms, budgets by I(M)).
    #[arg(long, value_enum, default_value_t = Mode::Full)]
    pub mode: Mode,
    #[command(flatten)]
    pub weights: WeightArgs,
    /// Meshes with at most this many vertices are not reduced.
    #[arg(long, value_name = "N", default_value_t = predecimate::DEFAULT_VERTEX_THRESHOLD)]
    pub vertex_threshold: u64,
    /// Drop the meshes the image does not need (budget importance at most 1e-4 of the scene's, so that
    /// the choice does not depend on the seed) instead of keeping them at the floor.
    #[arg(long)]
    pub cull_invisible: bool,
    /// Reduce the meshes that emit light like any other; they are kept whole otherwise, since their
    /// shape is the scene's lighting.
    #[arg(long)]
    pub reduce_emitters: bool,
}

/// Reading the scene file.
#[derive(Args, Clone)]
pub struct InputArgs {
    /// Read files the scene names outside its own folder (buffers, material libraries); refused by
    /// default.
    #[arg(long)]
    pub allow_outside_paths: bool,
}

/// `--keep F`: a fraction of the vertices kept, in (0, 1].
fn fraction_kept(s: &str) -> Result<f64, String> {
    let f: f64 = s.parse().map_err(|_| format!("not a number: {s}"))?;
    if f > 0.0 && f <= 1.0 {
        Ok(f)
    } else {
        Err(format!("the fraction of vertices kept must be in (0, 1], not {s}"))
    }
}

/// The reduction that keeps the fraction `keep`, rounded to 12 digits so that `--keep 0.7` is the same
/// job key as `--reduction 0.3` (1 - 0.7 is 0.30000000000000004 in binary).
pub fn reduction_keeping(keep: f64) -> f64 {
    ((1.0 - keep) * 1e12).round() / 1e12
}

/// How much to reduce: a fraction of the vertices, or a vertex total.
#[derive(Args, Clone)]
#[group(required = true, multiple = false)]
pub struct Amount {
    /// Fraction of the vertices removed from the meshes above the threshold, e.g. 0.9.
    #[arg(long, value_name = "R")]
    pub reduction: Option<f64>,
    /// Fraction of the vertices kept, instead of --reduction (gltfpack's -si): --keep 0.1 is
    /// --reduction 0.9.
    #[arg(long, value_name = "F", value_parser = fraction_kept)]
    pub keep: Option<f64>,
    /// Vertices to keep in the whole scene (over the meshes above the threshold) instead of --reduction.
    #[arg(long, value_name = "N")]
    pub target_vertices: Option<u64>,
}

impl Amount {
    pub fn target(&self) -> predecimate::Target {
        match (self.reduction, self.keep, self.target_vertices) {
            (Some(r), _, _) => predecimate::Target::Reduction(r),
            (None, Some(k), _) => predecimate::Target::Reduction(reduction_keeping(k)),
            (None, None, Some(n)) => predecimate::Target::SceneVertices(n),
            (None, None, None) => predecimate::Target::Reduction(0.0),
        }
    }
}

/// The weights of the importance combination (ALGORITHM.md section 4).
#[derive(Args, Clone)]
pub struct WeightArgs {
    /// Weight of view importance.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1.0)]
    pub gamma: f64,
    /// Weight of irradiance importance.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1.0)]
    pub lambda: f64,
    /// Weight of shadow importance in the budgets.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1.0)]
    pub delta: f64,
    /// Budgets split as K_M ~ B(M)^E V_M^(1-E): 1 is the paper's rule (in proportion to importance), 0 the
    /// same reduction for every visible mesh; 0.5 minimises image error for errors falling like 1/K, and
    /// 0.25 had the lowest image error over eight test scenes (README).
    #[arg(
        long,
        value_name = "E",
        allow_negative_numbers = true,
        default_value_t = meshlight::budget::DEFAULT_BUDGET_EXPONENT
    )]
    pub budget_exponent: f64,
    /// How budgets follow importance: `blend` (K_M ~ B(M)^E V_M^(1-E), with --budget-exponent) or
    /// `fraction` (the authors' code: the fraction a mesh keeps in proportion to B(M), K_M ~ B(M) V_M).
    #[arg(long, value_name = "RULE", default_value = "blend", value_parser = parse_budget_rule)]
    pub budget_rule: meshlight::budget::BudgetRule,
}

fn parse_budget_rule(s: &str) -> Result<meshlight::budget::BudgetRule, String> {
    match s {
        "blend" => Ok(meshlight::budget::BudgetRule::Blend),
        "fraction" => Ok(meshlight::budget::BudgetRule::Fraction),
        _ => Err(format!("'{s}' is not a budget rule: blend or fraction")),
    }
}

impl WeightArgs {
    pub fn weights(&self) -> Result<meshlight::importance::Weights, Error> {
        for (n, x) in [
            ("--gamma", self.gamma),
            ("--lambda", self.lambda),
            ("--delta", self.delta),
        ] {
            if !(x.is_finite() && x >= 0.0) {
                return Err(Error::usage(format!("{n} must be a finite number >= 0, not {x}")));
            }
        }
        if !(0.0..=1.0).contains(&self.budget_exponent) {
            return Err(Error::usage(format!(
                "--budget-exponent must be in [0, 1], not {}",
                self.budget_exponent
            )));
        }
        Ok(meshlight::importance::Weights {
            gamma: self.gamma,
            lambda: self.lambda,
            delta: self.delta,
            shadows: true,
            budget_exponent: self.budget_exponent,
            budget_rule: self.budget_rule,
        })
    }
}

/// Where a job's tasks run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Executor {
    Local,
    Slurm,
    External,
}

#[derive(Subcommand)]
pub enum Command {
    /// The main job: import SCENE, pre-decimate, gather importance, reduce (and refine), export to OUT.
    /// Resumable: run the same command again after an interruption and it goes on where it stopped.
    Run {
        /// The scene file (.glb, .gltf, .obj, .ply).
        scene: PathBuf,
        /// The reduced scene to write; the format follows the extension. `-` writes GLB to standard
        /// output (then --job is needed, and the report goes to stderr).
        out: PathBuf,
        /// Fraction of the vertices removed from the meshes above the threshold.
        #[arg(long, default_value_t = 0.9, value_name = "R")]
        reduction: f64,
        /// Fraction of the vertices kept, instead of --reduction (gltfpack's -si): --keep 0.1 is
        /// --reduction 0.9.
        #[arg(long, value_name = "F", conflicts_with = "reduction", value_parser = fraction_kept)]
        keep: Option<f64>,
        /// Reduction of the proxy the importance is gathered on (default: --reduction, the paper's
        /// choice). Fix it to try other --reduction values on one job without gathering again.
        #[arg(long, value_name = "R")]
        proxy_reduction: Option<f64>,
        /// Job directory holding the store and the plan (default: OUT.job beside OUT).
        #[arg(long, value_name = "DIR")]
        job: Option<PathBuf>,
        /// Refinement passes after the first reduction.
        #[arg(long, default_value_t = 0)]
        passes: u32,
        #[command(flatten)]
        gather: GatherArgs,
        #[command(flatten)]
        reduce: ReduceArgs,
        /// Write an HTML report (renders before and after, difference, importance pictures, table) here.
        #[arg(long, value_name = "DIR")]
        report: Option<PathBuf>,
        /// Samples per pixel of the report's renders.
        #[arg(long, default_value_t = 64)]
        report_spp: u32,
        /// glTF: write positions, normals and texture coordinates in [0, 1] as 16- and 8-bit integers
        /// (KHR_mesh_quantization, as gltfpack does by default) for delivery; floats otherwise.
        #[arg(long)]
        quantize: bool,
        /// glTF: compress the mesh data for delivery: `meshopt` writes EXT_meshopt_compression
        /// (meshoptimizer's codecs, as gltfpack -c does), required by the file.
        #[arg(long, value_enum, default_value = "none")]
        compress: meshlight::export::Compression,
        /// Where the job's tasks run: `local` (in this process); `slurm` (Slurm jobs and job arrays
        /// submitted with sbatch, the job folder on storage every node sees); or `external`: write the
        /// job's plan and stop, for an engine (Ray, a Kubernetes indexed job, a render-farm manager) to
        /// run its tasks with `meshlight task JOB ...` (README, "Running a job on many machines").
        #[arg(long, value_enum, default_value = "local")]
        executor: Executor,
        /// Shards of each per-mesh stage with --executor slurm (the elements of its job arrays).
        #[arg(long, value_name = "N", default_value_t = 8)]
        tasks: u32,
        /// Slurm partition to submit to (default: the cluster's default).
        #[arg(long, value_name = "P")]
        slurm_partition: Option<String>,
        /// More sbatch options for every task, as one string: --slurm-args "--time=2:00:00 --qos=low".
        #[arg(long, value_name = "ARGS", allow_hyphen_values = true, default_value = "")]
        slurm_args: String,
        #[command(flatten)]
        input: InputArgs,
    },
    /// One task of a job an engine drives (after `meshlight run ... --job JOB --executor external`):
    /// `next` commits what the tasks finished and prints the task to run next (`NAME`, `NAME shards`
    /// for a per-mesh task to run as `--shard K/N` for every K, or `done`); any other name runs that
    /// task (`import`, `predecimate`, `importance-gN`, `reduce`, `refine-N`, `export`). Idempotent: a
    /// task whose results are committed or recorded does nothing.
    Task {
        /// The job folder.
        job: PathBuf,
        /// `next`, or the task to run.
        task: String,
        /// Do shard K of N of a per-mesh task (K from 0): the meshes assigned to K, balanced by vertex
        /// count, the same for every K of one N.
        #[arg(long, value_name = "K/N")]
        shard: Option<meshlight::job::tasks::Shard>,
    },
    /// Import a scene file (.glb, .gltf, .obj, .ply) into a new store.
    Import {
        /// The scene file.
        scene: PathBuf,
        /// The store directory to create.
        store: PathBuf,
        /// Replace a store that already exists there.
        #[arg(long)]
        force: bool,
        #[command(flatten)]
        input: InputArgs,
    },
    /// Export a generation of a store to a scene file; the format follows OUT's extension.
    Export {
        /// The store directory.
        store: PathBuf,
        /// The file to write (.glb, .gltf + .bin, .obj + .mtl, .ply).
        out: PathBuf,
        #[command(flatten)]
        generation: GenerationArg,
        /// Replace a .bin or .mtl beside OUT that an export of meshlight did not write.
        #[arg(long)]
        force: bool,
        /// Up axis of an OBJ or PLY: the scene's +Y (glTF's; Blender's OBJ import expects it) or +Z
        /// (Blender's PLY import and most scanning tools expect it).
        #[arg(long, value_enum, default_value = "y")]
        up: meshlight::export::Up,
        /// glTF: write positions, normals and texture coordinates in [0, 1] as 16- and 8-bit integers
        /// (KHR_mesh_quantization, as gltfpack does by default) for delivery; floats otherwise.
        #[arg(long)]
        quantize: bool,
        /// glTF: compress the mesh data for delivery: `meshopt` writes EXT_meshopt_compression
        /// (meshoptimizer's codecs, as gltfpack -c does), required by the file.
        #[arg(long, value_enum, default_value = "none")]
        compress: meshlight::export::Compression,
    },
    /// Reduce every mesh of the imported scene by quadric decimation into the proxy generation, with the
    /// collapse histories that map it back to the originals.
    Predecimate {
        /// The store directory.
        store: PathBuf,
        #[command(flatten)]
        amount: Amount,
        /// Meshes with at most this many vertices are not reduced.
        #[arg(long, value_name = "N", default_value_t = predecimate::DEFAULT_VERTEX_THRESHOLD)]
        vertex_threshold: u64,
    },
    /// Reduce every original mesh again, with vertex budgets and collapse priorities from the importance
    /// gathered on the proxy (or on a later generation), into a new generation.
    Reduce {
        /// The store directory.
        store: PathBuf,
        #[command(flatten)]
        amount: Amount,
        #[command(flatten)]
        reduce: ReduceArgs,
        /// Generation whose importance drives the reduction: a number (an importance generation, or the
        /// geometry one it was gathered on) or `latest` (with importance).
        #[arg(long, default_value = "latest", value_name = "N|latest")]
        from: String,
        /// No reduced mesh gets fewer vertices than this.
        #[arg(long, value_name = "N", default_value_t = 4)]
        min_vertices: u64,
    },
    /// Refinement passes: gather importance on the latest reduced generation and reduce from the
    /// originals again with it, with the parameters of that reduction.
    Refine {
        /// The store directory.
        store: PathBuf,
        #[arg(long, default_value_t = 1)]
        passes: u32,
        #[command(flatten)]
        gather: GatherArgs,
    },
    /// Path-trace a generation of a store from the scene camera: PNG (tone-mapped) or EXR (linear).
    Render {
        /// The store directory.
        store: PathBuf,
        /// The image to write (.png or .exr).
        #[arg(long, short)]
        out: PathBuf,
        #[command(flatten)]
        generation: GenerationArg,
        /// Samples per pixel.
        #[arg(long, default_value_t = 64)]
        spp: u32,
        #[command(flatten)]
        image: ImageArgs,
        /// Constant background radiance (grey).
        #[arg(long, default_value_t = 0.0)]
        background: f32,
        /// Exposure of the PNG: `auto` (from the image's log-average luminance, so that the light's units
        /// do not matter) or a value in stops (0 is the radiance as it is). EXR is always linear.
        #[arg(long, default_value = "auto", value_parser = meshlight::trace::Exposure::parse, allow_hyphen_values = true)]
        exposure: meshlight::trace::Exposure,
    },
    /// Gather importance on a generation (usually the proxy) by path tracing from the scene camera, and
    /// store it as a new generation that shares that one's geometry.
    Importance {
        /// The store directory.
        store: PathBuf,
        #[command(flatten)]
        generation: GenerationArg,
        #[command(flatten)]
        gather: GatherArgs,
        /// Also draw the proxy coloured by importance density (red high, blue low) to this PNG.
        #[arg(long, value_name = "PNG")]
        heatmap: Option<PathBuf>,
        /// Also draw where silhouette importance was recorded (white), shadow without silhouette (blue),
        /// and where outshining suppressed it (red), to this PNG.
        #[arg(long, value_name = "PNG")]
        shadow_mask: Option<PathBuf>,
    },
    /// Remove from a job the results of options its last finished run did not use (a job keeps them, so
    /// that going back to an earlier --reduction or --mode finds its work done).
    Gc {
        /// The job directory (OUT.job, or the --job of `meshlight run`).
        job: PathBuf,
    },
    /// Describe a store: meshes, instances, vertices, triangles, bytes, generations.
    Info {
        /// The store directory.
        store: PathBuf,
        /// Read every chunk of every file and check its checksum.
        #[arg(long)]
        verify: bool,
    },
    /// Run the main job on the built-in demo scene (the paper's figure 1 situation) into DIR.
    Demo {
        /// Output directory.
        #[arg(default_value = "meshlight-demo")]
        dir: PathBuf,
    },
}

/// `--generation`: a number or `latest` (`None`).
pub fn parse_generation(s: &str) -> Result<Option<u32>, Error> {
    match s {
        "latest" => Ok(None),
        n => n
            .parse::<u32>()
            .map(Some)
            .map_err(|_| Error::usage(format!("--generation takes a number or 'latest', not '{n}'"))),
    }
}
