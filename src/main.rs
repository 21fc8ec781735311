//! The meshlight command line: parse, validate, call the library, print. Nothing else lives here.
//!
//! Exit codes: 0 done, 1 done but some meshes failed (they are listed), otherwise the fatal error's kind
//! decides ([`meshlight::error::Kind::exit_code`]: 2, or 70 for a bug). Library errors name settings and
//! ways out in the library's terms; [`message`] names the flags.

// Unsafe code: only restore_sigpipe below (the library keeps its own in util::mmap).
#![deny(unsafe_code)]

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use meshlight::error::{Hint, Setting};
use meshlight::export::{self, ExportOptions};
use meshlight::ingest::{self, ImportOptions};
use meshlight::job::reduce::Mode;
use meshlight::job::{predecimate, reduce, refine};
use meshlight::store::Store;
use meshlight::util::{default_memory_limit, human_bytes, parse_size};
use meshlight::{info, Error};

#[derive(Parser)]
#[command(name = "meshlight", version, about = "Out-of-core mesh reduction guided by light transport", long_about = None)]
struct Cli {
    #[command(flatten)]
    global: Global,
    #[command(subcommand)]
    command: Command,
}

#[derive(Args, Clone)]
struct Global {
    /// Worker threads (default: all cores).
    #[arg(long, global = true, value_name = "N")]
    threads: Option<usize>,
    /// Bound on the process's working memory, e.g. 512MiB or 2GiB (default: half the physical memory).
    #[arg(long, global = true, value_name = "SIZE", value_parser = parse_size)]
    memory_limit: Option<u64>,
    /// No progress bars or warnings on stderr.
    #[arg(long, short, global = true)]
    quiet: bool,
    /// Print the result as JSON on stdout.
    #[arg(long, global = true)]
    json: bool,
}

/// What `render` and `importance` share: which generation is traced from the scene camera, and how.
#[derive(Args, Clone)]
struct CameraPass {
    /// Generation to trace: a number or `latest`.
    #[arg(long, default_value = "latest", value_name = "N|latest")]
    generation: String,
    #[arg(long, default_value_t = 800)]
    width: u32,
    #[arg(long, default_value_t = 600)]
    height: u32,
    /// Seed of the random streams (the result depends only on it, not on --threads).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Longest path, in bounces.
    #[arg(long, default_value_t = 16)]
    max_depth: u32,
}

/// How much to reduce: a fraction of the vertices, or a vertex total.
#[derive(Args, Clone)]
#[group(required = true, multiple = false)]
struct Amount {
    /// Fraction of the vertices removed from the meshes above the threshold, e.g. 0.9.
    #[arg(long, value_name = "R")]
    reduction: Option<f64>,
    /// Vertices to keep in the whole scene (over the meshes above the threshold) instead of --reduction.
    #[arg(long, value_name = "N")]
    target_vertices: Option<u64>,
}

impl Amount {
    fn target(&self) -> predecimate::Target {
        match (self.reduction, self.target_vertices) {
            (Some(r), _) => predecimate::Target::Reduction(r),
            (None, Some(n)) => predecimate::Target::SceneVertices(n),
            (None, None) => predecimate::Target::Reduction(0.0),
        }
    }
}

/// The weights of the importance combination (ALGORITHM.md section 4).
#[derive(Args, Clone)]
struct WeightArgs {
    /// Weight of view importance.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1.0)]
    gamma: f64,
    /// Weight of irradiance importance.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1.0)]
    lambda: f64,
    /// Weight of shadow importance in the budgets.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1.0)]
    delta: f64,
    /// Budgets split as K_M ~ B(M)^E V_M^(1-E): 1 is the paper's rule (in proportion to importance), 0 the
    /// same reduction for every visible mesh; 0.5 minimises image error for errors falling like 1/K.
    #[arg(
        long,
        value_name = "E",
        allow_negative_numbers = true,
        default_value_t = meshlight::budget::DEFAULT_BUDGET_EXPONENT
    )]
    budget_exponent: f64,
}

impl WeightArgs {
    fn weights(&self) -> Result<meshlight::importance::Weights, Error> {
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
        })
    }
}

#[derive(Subcommand)]
enum Command {
    /// The main job: import SCENE, pre-decimate, gather importance, reduce (and refine), export to OUT.
    /// Resumable: run the same command again after an interruption and it goes on where it stopped.
    Run {
        /// The scene file (.glb, .gltf, .obj, .ply).
        scene: PathBuf,
        /// The reduced scene to write; the format follows the extension.
        out: PathBuf,
        /// Fraction of the vertices removed from the meshes above the threshold.
        #[arg(long, default_value_t = 0.9, value_name = "R")]
        reduction: f64,
        /// Reduction of the proxy the importance is gathered on (default: --reduction, the paper's
        /// choice). Fix it to try other --reduction values on one job without gathering again.
        #[arg(long, value_name = "R")]
        proxy_reduction: Option<f64>,
        /// Job directory holding the store and the plan (default: OUT.job beside OUT).
        #[arg(long, value_name = "DIR")]
        job: Option<PathBuf>,
        /// Camera paths per pixel of each importance gathering.
        #[arg(long, default_value_t = 100)]
        iterations: u32,
        /// Refinement passes after the first reduction.
        #[arg(long, default_value_t = 0)]
        passes: u32,
        /// full (the paper), illumination (no shadow terms) or geometric (quadric error alone).
        #[arg(long, value_enum, default_value_t = Mode::Full)]
        mode: Mode,
        #[command(flatten)]
        weights: WeightArgs,
        /// Image size of the importance gathering and of the report's renders.
        #[arg(long, default_value_t = 800)]
        width: u32,
        #[arg(long, default_value_t = 600)]
        height: u32,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 16)]
        max_depth: u32,
        #[arg(long, value_name = "N", default_value_t = predecimate::DEFAULT_VERTEX_THRESHOLD)]
        vertex_threshold: u64,
        /// Drop meshes that no importance reached instead of keeping them at the floor.
        #[arg(long)]
        cull_invisible: bool,
        /// Write an HTML report (renders before and after, difference, importance pictures, table) here.
        #[arg(long, value_name = "DIR")]
        report: Option<PathBuf>,
        /// Samples per pixel of the report's renders.
        #[arg(long, default_value_t = 64)]
        report_spp: u32,
        /// Read files the scene names outside its own folder (buffers, material libraries); refused by
        /// default.
        #[arg(long)]
        allow_outside_paths: bool,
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
        /// Read files the scene names outside its own folder (buffers, material libraries); refused by
        /// default.
        #[arg(long)]
        allow_outside_paths: bool,
    },
    /// Export a generation of a store to a scene file; the format follows OUT's extension.
    Export {
        /// The store directory.
        store: PathBuf,
        /// The file to write (.glb, .gltf + .bin, .obj + .mtl, .ply).
        out: PathBuf,
        /// Generation to export: a number or `latest`.
        #[arg(long, default_value = "latest", value_name = "N|latest")]
        generation: String,
        /// Replace a .bin or .mtl beside OUT that an export of meshlight did not write.
        #[arg(long)]
        force: bool,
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
        /// full (the paper), illumination (no shadow terms) or geometric (quadric error alone).
        #[arg(long, value_enum, default_value_t = Mode::Full)]
        mode: Mode,
        #[command(flatten)]
        weights: WeightArgs,
        /// Generation whose importance drives the reduction: a number or `latest` (with importance).
        #[arg(long, default_value = "latest", value_name = "N|latest")]
        from: String,
        /// Meshes with at most this many vertices are not reduced.
        #[arg(long, value_name = "N", default_value_t = predecimate::DEFAULT_VERTEX_THRESHOLD)]
        vertex_threshold: u64,
        /// No reduced mesh gets fewer vertices than this.
        #[arg(long, value_name = "N", default_value_t = 4)]
        min_vertices: u64,
        /// Drop meshes that no importance reached instead of keeping them at the floor.
        #[arg(long)]
        cull_invisible: bool,
    },
    /// Refinement passes: gather importance on the latest reduced generation and reduce from the
    /// originals again with it, with the parameters of that reduction.
    Refine {
        /// The store directory.
        store: PathBuf,
        #[arg(long, default_value_t = 1)]
        passes: u32,
        /// Camera paths per pixel of each gathering.
        #[arg(long, default_value_t = 100)]
        iterations: u32,
        #[command(flatten)]
        pass: CameraPass,
    },
    /// Path-trace a generation of a store from the scene camera: PNG (tone-mapped) or EXR (linear).
    Render {
        /// The store directory.
        store: PathBuf,
        /// The image to write (.png or .exr).
        #[arg(long, short)]
        out: PathBuf,
        /// Samples per pixel.
        #[arg(long, default_value_t = 64)]
        spp: u32,
        #[command(flatten)]
        pass: CameraPass,
        /// Constant background radiance (grey).
        #[arg(long, default_value_t = 0.0)]
        background: f32,
    },
    /// Gather importance on a generation (usually the proxy) by path tracing from the scene camera, and
    /// store it as a new generation that shares that one's geometry.
    Importance {
        /// The store directory.
        store: PathBuf,
        /// Camera paths per pixel (the paper's importance iterations).
        #[arg(long, default_value_t = 100)]
        iterations: u32,
        #[command(flatten)]
        pass: CameraPass,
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

/// More worker threads than this many per core only add memory and start-up time.
const THREADS_PER_CORE_MAX: usize = 4;

fn main() -> ExitCode {
    restore_sigpipe();
    let json = std::env::args_os().any(|a| a == "--json");
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let usage = e.use_stderr();
            if usage && json {
                let text = e.to_string();
                let first = text.lines().next().unwrap_or_default();
                print_json_error("usage", first.trim_start_matches("error: "), None);
            }
            // Help and version go to stdout with exit 0, usage errors to stderr with exit 2.
            let _ = e.print();
            return ExitCode::from(if usage { 2 } else { 0 });
        }
    };
    if let Err(e) = meshlight::util::scratch::install_signal_handlers() {
        eprintln!(
            "meshlight: warning: cannot watch for Ctrl-C ({e}); an interrupted command may leave temporary files"
        );
    }
    if let Err(e) = start_threads(&cli.global) {
        return fail(&cli.global, &e);
    }
    match run(&cli) {
        Ok(code) => ExitCode::from(code),
        Err(e) => fail(&cli.global, &e),
    }
}

/// A fatal error: text on stderr, and with `--json` also `{"error": {...}}` on stdout for scripts. The exit
/// code follows the error's kind (2, or 70 for a bug).
fn fail(g: &Global, e: &Error) -> ExitCode {
    let text = message(e);
    eprintln!("meshlight: error: {text}");
    if g.json {
        print_json_error(e.kind().name(), &text, e.path());
    }
    ExitCode::from(e.kind().exit_code())
}

/// The error in the command line's words: the library names a setting or a way out, this names the flag.
fn message(e: &Error) -> String {
    use meshlight::error::{MemoryError, UsageError};
    let mut s = match e {
        Error::Usage(UsageError {
            setting: Some(setting),
            msg,
            ..
        }) => format!("{}: {msg}", flag(*setting)),
        Error::Memory(MemoryError {
            what, needed, limit, ..
        }) => {
            format!("{what} needs {needed} bytes of memory, more than --memory-limit {limit} bytes")
        }
        e => e.to_string(),
    };
    if let Some(h) = e.hint() {
        s.push_str(&format!(" ({})", hint(h)));
    }
    s
}

fn flag(s: Setting) -> &'static str {
    match s {
        Setting::Reduction => "--reduction",
        Setting::ProxyReduction => "--proxy-reduction",
        Setting::Iterations => "--iterations",
        Setting::Width => "--width",
        Setting::Height => "--height",
        Setting::ReportSamples => "--report-spp",
        Setting::Passes => "--passes",
        Setting::Threads => "--threads",
        Setting::Generation => "--generation",
        Setting::Detail => "--detail",
        Setting::Size => "--size",
        Setting::MeshVertices => "--mesh-vertices",
    }
}

fn hint(h: Hint) -> String {
    match h {
        Hint::Force => "use --force to replace it".into(),
        Hint::AllowOutsidePaths => "--allow-outside-paths reads it anyway".into(),
        Hint::GatherImportance(Some(g)) => format!("run `meshlight importance --generation {g}` first"),
        Hint::GatherImportance(None) => "run `meshlight importance` first".into(),
        Hint::Reduce => "run `meshlight reduce` first".into(),
        Hint::SmallerProxy => "pre-decimate further, or raise --memory-limit".into(),
    }
}

fn print_json_error(kind: &str, message: &str, path: Option<&std::path::Path>) {
    let v = serde_json::json!({ "error": { "kind": kind, "message": message, "path": path } });
    println!("{v}");
}

/// The global thread pool, with `--threads` capped at a few per core.
fn start_threads(g: &Global) -> Result<(), Error> {
    let Some(mut n) = g.threads else {
        return Ok(());
    };
    if n == 0 {
        return Err(Error::invalid(Setting::Threads, "must be at least 1"));
    }
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    let max = cores * THREADS_PER_CORE_MAX;
    if n > max {
        if !g.quiet {
            eprintln!(
                "meshlight: warning: --threads {n} is more than {THREADS_PER_CORE_MAX} per core; using {max} ({cores} cores)"
            );
        }
        n = max;
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build_global()
        .map_err(|e| Error::usage(format!("cannot start {n} threads: {e}")))
}

/// Rust ignores SIGPIPE, so a write to a closed pipe (`meshlight info --json | head`) is an error that
/// `println!` turns into a panic. Restore the default action: the process ends quietly with status 141,
/// as `cat` and every other Unix filter does.
#[allow(unsafe_code)]
fn restore_sigpipe() {
    // SAFETY: setting a signal's disposition to its default at the start of main, before any thread
    // exists, has no memory-safety conditions.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// A batch goes on without a mesh that failed, and says so on stderr as well as in its report (which a
/// script may send elsewhere): `(name, stop reason)` of each mesh, those that failed printed.
fn list_failed<'a>(meshes: impl Iterator<Item = (&'a str, &'a str)>) {
    for (name, stop) in meshes {
        if let Some(why) = stop.strip_prefix("failed: ") {
            eprintln!("meshlight: mesh '{name}' failed: {why}");
        }
    }
}

/// List the meshes the tracer left out on stderr; the exit code: 1 if there are any.
fn list_skipped(skipped: &[meshlight::trace::SkippedMesh]) -> u8 {
    for m in skipped {
        let what = if m.whole { "not traced" } else { "partly traced" };
        eprintln!("meshlight: mesh '{}' {what}: {}", m.name, m.reason);
    }
    u8::from(!skipped.is_empty())
}

fn parse_generation(s: &str) -> Result<Option<u32>, Error> {
    match s {
        "latest" => Ok(None),
        n => n
            .parse::<u32>()
            .map(Some)
            .map_err(|_| Error::usage(format!("--generation takes a number or 'latest', not '{n}'"))),
    }
}

fn print_json(v: &impl serde::Serialize) -> Result<(), Error> {
    let s = serde_json::to_string_pretty(v).map_err(|e| Error::usage(format!("cannot print JSON: {e}")))?;
    println!("{s}");
    Ok(())
}

/// Print a command's result: as JSON with `--json`, else as its text.
fn print_report<R: serde::Serialize>(json: bool, r: &R, text: impl FnOnce() -> String) -> Result<(), Error> {
    if json {
        print_json(r)
    } else {
        print!("{}", text());
        Ok(())
    }
}

fn run(cli: &Cli) -> Result<u8, Error> {
    let g = &cli.global;
    let memory_limit = g.memory_limit.unwrap_or_else(default_memory_limit);
    match &cli.command {
        Command::Import {
            scene,
            store,
            force,
            allow_outside_paths,
        } => {
            let opts = ImportOptions {
                memory_limit,
                force: *force,
                quiet: g.quiet,
                allow_outside_paths: *allow_outside_paths,
            };
            let r = ingest::import(scene, store, &opts)?;
            // Failed meshes go to stderr too (whatever --quiet and --json say), so that a script reading
            // stdout, or a user watching the terminal, cannot miss them.
            for (m, why) in &r.failed_meshes {
                eprintln!("meshlight: mesh '{m}' failed: {why}");
            }
            if g.json {
                print_json(&r)?;
            } else {
                println!(
                    "imported {}: {} meshes, {} vertices, {} triangles, {} on disk",
                    scene.display(),
                    r.meshes,
                    r.vertices,
                    r.triangles,
                    human_bytes(r.bytes_on_disk)
                );
                if r.degenerate_triangles > 0 {
                    println!("  dropped {} degenerate triangles", r.degenerate_triangles);
                }
                if r.skipped_points + r.skipped_lines > 0 {
                    println!("  skipped {} points and {} lines", r.skipped_points, r.skipped_lines);
                }
                if r.repaired_normals > 0 {
                    println!("  replaced {} zero or invalid normals", r.repaired_normals);
                }
                for (m, why) in &r.failed_meshes {
                    println!("  FAILED mesh '{m}': {why}");
                }
            }
            Ok(if r.failed_meshes.is_empty() { 0 } else { 1 })
        }
        Command::Export {
            store,
            out,
            generation,
            force,
        } => {
            let generation = parse_generation(generation)?;
            let s = Store::open(store)?;
            let r = export::export(
                &s,
                out,
                &ExportOptions {
                    generation,
                    quiet: g.quiet,
                    force: *force,
                },
            )?;
            if g.json {
                print_json(&r)?;
            } else {
                println!(
                    "exported generation {} to {}: {} meshes, {} instances, {} vertices, {} triangles, {}",
                    r.generation,
                    out.display(),
                    r.meshes,
                    r.instances,
                    r.vertices,
                    r.triangles,
                    human_bytes(r.bytes)
                );
                for w in &r.warnings {
                    eprintln!("warning: {w}");
                }
            }
            Ok(0)
        }
        Command::Predecimate {
            store,
            amount,
            vertex_threshold,
        } => {
            let target = amount.target();
            let r = predecimate::run(
                &mut Store::open_for_write(store)?,
                &predecimate::Options {
                    target,
                    vertex_threshold: *vertex_threshold,
                    memory_limit,
                    quiet: g.quiet,
                },
            )?;
            print_report(g.json, &r, || r.text())?;
            list_failed(r.meshes.iter().map(|m| (m.name.as_str(), m.stop.as_str())));
            Ok(if r.totals.failed == 0 { 0 } else { 1 })
        }
        Command::Render {
            store,
            out,
            spp,
            pass:
                CameraPass {
                    generation,
                    width,
                    height,
                    seed,
                    max_depth,
                },
            background,
        } => {
            let ext = out
                .extension()
                .and_then(|e| e.to_str())
                .unwrap_or("")
                .to_ascii_lowercase();
            if ext != "png" && ext != "exr" {
                return Err(Error::usage(format!("{}: write .png or .exr", out.display())));
            }
            if *width == 0 || *height == 0 || *spp == 0 {
                return Err(Error::usage("--width, --height and --spp must be at least 1"));
            }
            let s = Store::open(store)?;
            let generation = parse_generation(generation)?;
            let t0 = std::time::Instant::now();
            let scene = meshlight::trace::ProxyScene::load(&s, generation)?;
            let load_s = t0.elapsed().as_secs_f64();
            let opts = meshlight::trace::RenderOptions {
                width: *width,
                height: *height,
                spp: *spp,
                seed: *seed,
                max_depth: *max_depth,
                background: [*background; 3],
                ..Default::default()
            };
            let progress = meshlight::util::Progress::new("render", (*width as u64) * (*height as u64), false, g.quiet);
            let image = meshlight::trace::render_with_progress(&scene, &opts, &|done, _| progress.set(done));
            progress.finish();
            let render_s = t0.elapsed().as_secs_f64() - load_s;
            if ext == "png" {
                image.write_png(out, 1.0)?;
            } else {
                image.write_exr(out)?;
            }
            let report = serde_json::json!({
                "image": out,
                "width": width, "height": height, "spp": spp, "seed": seed,
                "proxy_memory_bytes": scene.memory_bytes(),
                "skipped": scene.skipped(),
                "timings": { "load_seconds": load_s, "render_seconds": render_s },
            });
            if g.json {
                print_json(&report)?;
            } else {
                println!(
                    "rendered {} ({width}x{height}, {spp} spp) in {render_s:.2} s; proxy scene {} in memory",
                    out.display(),
                    human_bytes(scene.memory_bytes())
                );
            }
            Ok(list_skipped(scene.skipped()))
        }
        Command::Importance {
            store,
            iterations,
            pass:
                CameraPass {
                    generation,
                    width,
                    height,
                    seed,
                    max_depth,
                },
            heatmap,
            shadow_mask,
        } => {
            if *width == 0 || *height == 0 || *iterations == 0 {
                return Err(Error::usage("--width, --height and --iterations must be at least 1"));
            }
            let opts = meshlight::importance::GatherOptions {
                iterations: *iterations,
                width: *width,
                height: *height,
                seed: *seed,
                max_depth: *max_depth,
                ..Default::default()
            };
            let generation = parse_generation(generation)?;
            let mut store = Store::open_for_write(store)?;
            meshlight::job::importance::check_memory(&store, generation, memory_limit)?;
            let pictures = heatmap.is_some() || shadow_mask.is_some();
            let opts = meshlight::importance::GatherOptions {
                masks: pictures,
                ..opts
            };
            let r = meshlight::job::importance::run_with(&mut store, generation, &opts, |proxy, imp, _| {
                if let Some(p) = heatmap {
                    let w = meshlight::importance::Weights::default();
                    let img = meshlight::importance::heatmap(proxy, imp, &w, *width, *height);
                    meshlight::importance::write_display_png(&img, p)?;
                }
                if let (Some(p), Some(m)) = (shadow_mask, &imp.masks) {
                    meshlight::importance::write_display_png(&m.image(), p)?;
                }
                Ok(())
            })?;
            if g.json {
                print_json(&r)?;
            } else {
                println!(
                    "importance on generation {} as generation {} ({} iterations at {}x{}, seed {}): E_mean {:.4e}, L_mean {:.4e}",
                    r.on, r.generation, r.iterations, r.width, r.height, r.seed, r.e_mean, r.l_mean
                );
                println!(
                    "  {:<24} {:>12} {:>12} {:>12} {:>12}",
                    "mesh", "view", "irradiance", "silhouette", "shadow"
                );
                for m in &r.meshes {
                    println!(
                        "  {:<24} {:>12.4e} {:>12.4e} {:>12.4e} {:>12.4e}",
                        m.name.chars().take(24).collect::<String>(),
                        m.view,
                        m.irradiance,
                        m.silhouette,
                        m.shadow
                    );
                }
                println!(
                    "  load {:.2} s, gather {:.2} s, write {:.2} s",
                    r.timings.load, r.timings.gather, r.timings.write
                );
            }
            Ok(list_skipped(&r.skipped))
        }
        Command::Reduce {
            store,
            amount,
            mode,
            weights,
            from,
            vertex_threshold,
            min_vertices,
            cull_invisible,
        } => {
            // Options are checked before the store is opened.
            let opts = reduce::Options {
                target: amount.target(),
                mode: *mode,
                weights: weights.weights()?,
                source: parse_generation(from)?,
                vertex_threshold: *vertex_threshold,
                min_vertices: *min_vertices,
                cull_invisible: *cull_invisible,
                memory_limit,
                quiet: g.quiet,
                stage: "reduce".into(),
                allow_untraced: false,
            };
            let r = reduce::run(&mut Store::open_for_write(store)?, &opts)?;
            print_report(g.json, &r, || r.text())?;
            list_failed(r.meshes.iter().map(|m| (m.name.as_str(), m.stop.as_str())));
            Ok(if r.totals.failed == 0 { 0 } else { 1 })
        }
        Command::Refine {
            store,
            passes,
            iterations,
            pass,
        } => {
            if pass.generation != "latest" {
                return Err(Error::usage(
                    "refine always works on the latest generation; leave out --generation",
                ));
            }
            if pass.width == 0 || pass.height == 0 || *iterations == 0 {
                return Err(Error::usage("--width, --height and --iterations must be at least 1"));
            }
            let r = refine::run(
                &mut Store::open_for_write(store)?,
                &refine::Options {
                    passes: *passes,
                    gather: meshlight::importance::GatherOptions {
                        iterations: *iterations,
                        width: pass.width,
                        height: pass.height,
                        seed: pass.seed,
                        max_depth: pass.max_depth,
                        ..Default::default()
                    },
                    memory_limit,
                    quiet: g.quiet,
                },
            )?;
            if g.json {
                print_json(&r)?;
            } else {
                for p in &r {
                    print!("{}", p.reduce.text());
                }
            }
            for p in &r {
                list_failed(p.reduce.meshes.iter().map(|m| (m.name.as_str(), m.stop.as_str())));
            }
            let skipped = r
                .iter()
                .filter_map(|p| p.importance.as_ref())
                .map(|i| list_skipped(&i.skipped))
                .max();
            Ok(if r.iter().all(|p| p.reduce.totals.failed == 0) {
                skipped.unwrap_or(0)
            } else {
                1
            })
        }
        Command::Run {
            scene,
            out,
            reduction,
            proxy_reduction,
            job,
            iterations,
            passes,
            mode,
            weights,
            width,
            height,
            seed,
            max_depth,
            vertex_threshold,
            cull_invisible,
            report,
            report_spp,
            allow_outside_paths,
        } => {
            let r = meshlight::job::run::run(&meshlight::job::run::Options {
                scene: scene.clone(),
                out: out.clone(),
                job: job.clone(),
                reduction: *reduction,
                proxy_reduction: *proxy_reduction,
                mode: *mode,
                weights: weights.weights()?,
                iterations: *iterations,
                passes: *passes,
                width: *width,
                height: *height,
                seed: *seed,
                max_depth: *max_depth,
                vertex_threshold: *vertex_threshold,
                cull_invisible: *cull_invisible,
                report: report.clone(),
                report_spp: *report_spp,
                memory_limit,
                quiet: g.quiet,
                allow_outside_paths: *allow_outside_paths,
            })?;
            let failed = r.reduce.iter().chain(&r.refine).map(|x| x.totals.failed).sum::<u64>();
            print_report(g.json, &r, || r.text())?;
            let skipped = r.importance.iter().map(|i| list_skipped(&i.skipped)).max().unwrap_or(0);
            for x in r.reduce.iter().chain(&r.refine) {
                list_failed(x.meshes.iter().map(|m| (m.name.as_str(), m.stop.as_str())));
            }
            Ok(if failed == 0 { skipped } else { 1 })
        }
        Command::Gc { job } => {
            let r = meshlight::job::gc::gc(job)?;
            print_report(g.json, &r, || {
                format!(
                    "kept generations {:?}, removed {:?}, freed {}\n",
                    r.kept,
                    r.removed,
                    human_bytes(r.bytes_freed)
                )
            })?;
            Ok(0)
        }
        Command::Info { store, verify } => {
            let s = Store::open(store)?;
            let r = info::info(&s, *verify, g.quiet)?;
            print_report(g.json, &r, || r.text())?;
            Ok(if r.verify_errors.is_empty() { 0 } else { 1 })
        }
        Command::Demo { dir } => {
            let r = meshlight::demo::run(dir, memory_limit, g.quiet)?;
            print_report(g.json, &r, || r.text())?;
            Ok(0)
        }
    }
}
