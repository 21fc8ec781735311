//! `meshlight-gen`: writes the generator's test scenes ([`meshlight::generate`]) as a scene file (through
//! a temporary store and the exporter) or as a store.
//!
//! ```text
//! meshlight-gen figure1 OUT [--light point|area] [--detail N]
//! meshlight-gen instanced OUT [--detail N]
//! meshlight-gen fidelity objects|room|casters|glass|mirror OUT [--detail N]
//! meshlight-gen many OUT --size 2GiB [--seed S] [--mesh-vertices N]
//! meshlight-gen production OUT.glb [--detail N] [--force]
//! ```
//! OUT is a .glb/.gltf/.obj/.ply file, or a store directory with `--store`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, ValueEnum};

use meshlight::export::{export, ExportOptions, ExportReport};
use meshlight::generate::{self, Figure1Light, GenOptions, Recipe, Summary};
use meshlight::ingest::Format;
use meshlight::store::Store;
use meshlight::util::{human_bytes, parse_size};
use meshlight::{Error, Result};

#[derive(Parser)]
#[command(
    name = "meshlight-gen",
    version,
    about = "Generate meshlight's procedural test scenes",
    long_about = "Generate meshlight's procedural test scenes. The scene is streamed mesh by mesh into a store, \
                  then exported to OUT (format from its extension: .glb, .gltf, .obj, .ply); with --store, OUT \
                  is the store directory itself. Output is deterministic."
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// The paper's Figure 1: a mesh in view and a mesh outside the view whose shadow falls into it.
    Figure1 {
        #[command(flatten)]
        out: Output,
        /// The light: a point light, or an emissive quad (no punctual light).
        #[arg(long, value_enum, default_value_t = LightArg::Point)]
        light: LightArg,
        /// Resolution factor, 1 to 64 (the visible blob has about 1024 x N² triangles).
        #[arg(long, default_value_t = generate::DEFAULT_DETAIL, value_name = "N")]
        detail: u32,
    },
    /// One of the scenes tools/fidelity.rs compares modes and budget rules on: several objects of
    /// different complexity, a closed room, several out-of-view casters, a glass object, a mirror.
    Fidelity {
        /// objects, room, casters, glass or mirror.
        #[arg(value_parser = parse_fidelity)]
        scene: generate::FidelityScene,
        #[command(flatten)]
        out: Output,
        /// Resolution factor, 1 to 64.
        #[arg(long, default_value_t = generate::DEFAULT_DETAIL, value_name = "N")]
        detail: u32,
    },
    /// One torus instanced by seven nodes with different transforms (round-trip tests).
    Instanced {
        #[command(flatten)]
        out: Output,
        /// Resolution factor, 1 to 64.
        #[arg(long, default_value_t = generate::DEFAULT_DETAIL, value_name = "N")]
        detail: u32,
    },
    /// Distinct seeded blobs on a grid totalling SIZE bytes of raw geometry (out-of-core tests).
    Many {
        #[command(flatten)]
        out: Output,
        /// Raw geometry to make (32 B per vertex, 12 B per triangle), e.g. 2GiB, 2.2GB.
        #[arg(long, value_parser = parse_size, value_name = "SIZE")]
        size: u64,
        /// Seed of the blobs' shapes and placement.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Most vertices per mesh; the number of meshes follows from SIZE.
        #[arg(long, default_value_t = generate::DEFAULT_MESH_VERTICES, value_name = "N")]
        mesh_vertices: u64,
    },
    /// A GLB with what production scenes carry: textures with a REPEAT sampler and a normal map, vertex
    /// colours, a second UV set, tangents, a morph target, alpha-masked foliage casting the shadow from out
    /// of view, a flat-shaded box, a skinned and animated mesh, an unknown material extension, extras.
    Production {
        /// The .glb to write.
        #[arg(value_name = "OUT")]
        out: PathBuf,
        /// Resolution factor, 1 to 16 (images are 64 x N pixels square).
        #[arg(long, default_value_t = 2, value_name = "N")]
        detail: u32,
        /// Replace OUT if it exists.
        #[arg(long)]
        force: bool,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum LightArg {
    Point,
    Area,
}

#[derive(Args)]
struct Output {
    /// Scene file to write (.glb, .gltf, .obj, .ply), or with --store the store directory.
    #[arg(value_name = "OUT")]
    out: PathBuf,
    /// Write a store at OUT instead of a scene file.
    #[arg(long)]
    store: bool,
    /// Generate into the store DIR and keep it (instead of a temporary store next to OUT).
    #[arg(long, value_name = "DIR", conflicts_with = "store")]
    keep_store: Option<PathBuf>,
    /// Replace OUT (and the --keep-store store) if it exists.
    #[arg(long)]
    force: bool,
    /// No progress bar and no summary.
    #[arg(long, short)]
    quiet: bool,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    json: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let (recipe, out) = match cli.cmd {
        Cmd::Figure1 { out, light, detail } => {
            let light = match light {
                LightArg::Point => Figure1Light::Point,
                LightArg::Area => Figure1Light::Area,
            };
            (Recipe::Figure1 { light, detail }, out)
        }
        Cmd::Instanced { out, detail } => (Recipe::Instanced { detail }, out),
        Cmd::Fidelity { scene, out, detail } => (Recipe::Fidelity { scene, detail }, out),
        Cmd::Production { out, detail, force } => {
            return match production(&out, detail, force) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("meshlight-gen: error: {e}");
                    ExitCode::from(2)
                }
            };
        }
        Cmd::Many {
            out,
            size,
            seed,
            mesh_vertices,
        } => (
            Recipe::Many {
                target_bytes: size,
                seed,
                mesh_vertices,
            },
            out,
        ),
    };
    match run(&recipe, &out) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("meshlight-gen: error: {e}");
            ExitCode::from(2)
        }
    }
}

fn parse_fidelity(s: &str) -> std::result::Result<generate::FidelityScene, String> {
    generate::FidelityScene::parse(s)
        .ok_or_else(|| format!("'{s}' is not a fidelity scene: objects, room, casters, glass, mirror"))
}

fn run(recipe: &Recipe, o: &Output) -> Result<()> {
    // Check everything cheap before generating for minutes.
    generate::plan(recipe)?;
    if o.store {
        let opts = GenOptions {
            overwrite: o.force,
            quiet: o.quiet,
        };
        let summary = generate::write_scene(recipe, &o.out, &opts)?;
        return print(o, &summary, None);
    }
    Format::of(&o.out)?;
    if o.out.exists() && !o.force {
        return Err(Error::usage(format!(
            "{}: already exists (use --force to replace it)",
            o.out.display()
        )));
    }
    let (dir, _guard) = match &o.keep_store {
        Some(d) => (d.clone(), None),
        None => {
            let d = temp_store_path(&o.out);
            (d.clone(), Some(RemoveOnDrop(d)))
        }
    };
    let opts = GenOptions {
        overwrite: o.force || o.keep_store.is_none(),
        quiet: o.quiet,
    };
    let summary = generate::write_scene(recipe, &dir, &opts)?;
    let store = Store::open(&dir)?;
    let report = export(
        &store,
        &o.out,
        &ExportOptions {
            generation: None,
            quiet: o.quiet,
            force: false,
            resume: None,
            up: Default::default(),
            quantize: false,
            compress: Default::default(),
        },
    )?;
    print(o, &summary, Some(&report))
}

fn production(out: &Path, detail: u32, force: bool) -> Result<()> {
    if !matches!(Format::of(out)?, Format::Glb) {
        return Err(Error::usage(format!(
            "{}: the production scene is written as .glb",
            out.display()
        )));
    }
    if out.exists() && !force {
        return Err(Error::usage(format!(
            "{}: already exists (use --force to replace it)",
            out.display()
        )));
    }
    let bytes = generate::production::production_glb(detail)?;
    std::fs::write(out, &bytes).map_err(|e| Error::io(out, e))?;
    println!("wrote {} ({})", out.display(), human_bytes(bytes.len() as u64));
    Ok(())
}

/// A hidden directory next to `out`, unique to this process.
fn temp_store_path(out: &Path) -> PathBuf {
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    out.with_file_name(format!(".{name}.gen-store.{}", std::process::id()))
}

/// Removes the temporary store however `run` ends.
struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        if self.0.exists() {
            if let Err(e) = std::fs::remove_dir_all(&self.0) {
                eprintln!(
                    "meshlight-gen: warning: cannot remove temporary store {}: {e}",
                    self.0.display()
                );
            }
        }
    }
}

fn print(o: &Output, s: &Summary, report: Option<&ExportReport>) -> Result<()> {
    if o.json {
        let v = serde_json::json!({ "summary": s, "export": report });
        println!("{v}");
        return Ok(());
    }
    if o.quiet {
        return Ok(());
    }
    println!(
        "{}: {} meshes, {} instances, {} vertices, {} triangles, {} of geometry (largest mesh {} vertices)",
        s.recipe,
        s.meshes,
        s.instances,
        s.vertices,
        s.triangles,
        human_bytes(s.bytes),
        s.largest_mesh_vertices
    );
    match report {
        None => println!("store {} ({})", o.out.display(), human_bytes(s.store_bytes)),
        Some(r) => {
            if let Some(d) = &o.keep_store {
                println!("store {} ({})", d.display(), human_bytes(s.store_bytes));
            }
            for w in &r.warnings {
                eprintln!("meshlight-gen: warning: {w}");
            }
            let files: Vec<String> = r.files.iter().map(|f| f.display().to_string()).collect();
            println!("wrote {} ({})", files.join(", "), human_bytes(r.bytes));
        }
    }
    Ok(())
}
