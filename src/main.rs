//! The meshlight command line: parse, validate, call the library, print. Nothing else lives here.
//!
//! Exit codes: 0 done, 1 done but some meshes failed (they are listed), 2 fatal error or bad usage.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use meshlight::export::{self, ExportOptions};
use meshlight::ingest::{self, ImportOptions};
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
            let generation = match generation.as_str() {
                "latest" => None,
                n => Some(
                    n.parse::<u32>()
                        .map_err(|_| Error::usage(format!("--generation takes a number or 'latest', not '{n}'")))?,
                ),
            };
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
