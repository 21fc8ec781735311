//! The meshlight command line: parse, validate, call the library, print. Nothing else lives here.
//!
//! Exit codes: 0 done, 1 done but some meshes failed (they are listed), 2 fatal error or bad usage.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use meshlight::export::{self, ExportOptions};
use meshlight::ingest::{self, ImportOptions};
use meshlight::job::predecimate;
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

#[derive(Subcommand)]
enum Command {
    /// Import a scene file (.glb, .gltf, .obj, .ply) into a new store.
    Import {
        /// The scene file.
        scene: PathBuf,
        /// The store directory to create.
        store: PathBuf,
        /// Replace a store that already exists there.
        #[arg(long)]
        force: bool,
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
    },
    /// Reduce every mesh of the imported scene by quadric decimation into the proxy generation, with the
    /// collapse histories that map it back to the originals.
    Predecimate {
        /// The store directory.
        store: PathBuf,
        /// Fraction of the vertices removed from every mesh above the threshold, e.g. 0.9.
        #[arg(
            long,
            value_name = "R",
            conflicts_with = "target_vertices",
            required_unless_present = "target_vertices"
        )]
        reduction: Option<f64>,
        /// Vertices to keep in the whole scene (over the meshes above the threshold) instead of --reduction.
        #[arg(long, value_name = "N")]
        target_vertices: Option<u64>,
        /// Meshes with at most this many vertices are not reduced.
        #[arg(long, value_name = "N", default_value_t = predecimate::DEFAULT_VERTEX_THRESHOLD)]
        vertex_threshold: u64,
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
    /// store it with that generation.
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Some(n) = cli.global.threads {
        if n == 0 {
            eprintln!("meshlight: --threads must be at least 1");
            return ExitCode::from(2);
        }
        if let Err(e) = rayon::ThreadPoolBuilder::new().num_threads(n).build_global() {
            eprintln!("meshlight: cannot start {n} threads: {e}");
            return ExitCode::from(2);
        }
    }
    match run(&cli) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("meshlight: error: {e}");
            ExitCode::from(2)
        }
    }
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

fn run(cli: &Cli) -> Result<u8, Error> {
    let g = &cli.global;
    let memory_limit = g.memory_limit.unwrap_or_else(default_memory_limit);
    match &cli.command {
        Command::Import { scene, store, force } => {
            let opts = ImportOptions {
                memory_limit,
                force: *force,
                quiet: g.quiet,
            };
            let r = ingest::import(scene, store, &opts)?;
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
        Command::Export { store, out, generation } => {
            let generation = parse_generation(generation)?;
            let s = Store::open(store)?;
            let r = export::export(
                &s,
                out,
                &ExportOptions {
                    generation,
                    quiet: g.quiet,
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
            reduction,
            target_vertices,
            vertex_threshold,
        } => {
            let target = match (reduction, target_vertices) {
                (Some(r), _) => predecimate::Target::Reduction(*r),
                (None, Some(n)) => predecimate::Target::SceneVertices(*n),
                (None, None) => return Err(Error::usage("give --reduction R or --target-vertices N")),
            };
            let r = predecimate::run(
                store,
                &predecimate::Options {
                    target,
                    vertex_threshold: *vertex_threshold,
                    memory_limit,
                    quiet: g.quiet,
                },
            )?;
            if g.json {
                print_json(&r)?;
            } else {
                print!("{}", r.text());
            }
            Ok(if r.failed == 0 { 0 } else { 1 })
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
            Ok(0)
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
            let r = meshlight::importance::run(store, generation, &opts)?;
            if heatmap.is_some() || shadow_mask.is_some() {
                // The same seed gathers the same importance again, this time keeping the per-pixel masks.
                let s = Store::open(store)?;
                let proxy = meshlight::trace::ProxyScene::load(&s, Some(r.generation))?;
                let imp = meshlight::importance::gather(
                    &proxy,
                    &meshlight::importance::GatherOptions { masks: true, ..opts },
                )?;
                if let Some(p) = heatmap {
                    let w = meshlight::importance::Weights::default();
                    let img = meshlight::importance::heatmap(&proxy, &imp, &w, *width, *height);
                    meshlight::importance::write_display_png(&img, p)?;
                }
                if let (Some(p), Some(m)) = (shadow_mask, &imp.masks) {
                    meshlight::importance::write_display_png(&m.image(), p)?;
                }
            }
            if g.json {
                print_json(&r)?;
            } else {
                println!(
                    "importance on generation {} ({} iterations at {}x{}, seed {}): E_mean {:.4e}, L_mean {:.4e}",
                    r.generation, r.iterations, r.width, r.height, r.seed, r.e_mean, r.l_mean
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
            Ok(0)
        }
        Command::Info { store, verify } => {
            let s = Store::open(store)?;
            let r = info::info(&s, *verify, g.quiet)?;
            if g.json {
                print_json(&r)?;
            } else {
                print!("{}", r.text());
            }
            Ok(if r.verify_errors.is_empty() { 0 } else { 1 })
        }
        Command::Demo { dir } => {
            let r = meshlight::demo::run(dir, memory_limit, g.quiet)?;
            if g.json {
                print_json(&r)?;
            } else {
                print!("{}", r.text());
            }
            Ok(0)
        }
    }
}
