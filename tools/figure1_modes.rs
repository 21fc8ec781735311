//! The figure-1 comparison of issue #5 at sample counts where noise does not decide it.
//!
//! Runs the built-in demo (`meshlight::demo`: the figure-1 scene reduced by 95% in full, illumination and
//! geometric mode), then reduces the demo's store again in every mode asked for (each a new generation,
//! all from the same gathered importance, all at the same vertex total) and renders the original and
//! every reduction from the scene camera at `--spp` samples, once per seed and per path depth: depth 16
//! (the renderer's default: global illumination) and depth 1 (direct light only: a point light and
//! diffuse surfaces leave only the pixel jitter as noise, so what remains is the geometry). Every render
//! of a reduction is compared with the original's render of the same seed and depth (correlated samples:
//! where the geometry is unchanged the paths are the same), and the table gives the mean over the
//! seeds of the RMSE (display values) and the mean FLIP, with the spread (max - min) over the seeds.
//!
//! Usage: `cargo run --release --example figure1_modes -- [--dir DIR] [--spp 512] [--seeds 0,1]
//! [--depths 16,1] [--width 400] [--height 300] [--modes full,illumination,geometric] [--store STORE]
//! [--light point|area]`
//! (`tools/README.md`). A mode may carry a budget exponent: `full@0.5`. `--store` reuses the store of an
//! earlier run (its generation 0 and the importance of its proxy) instead of running the demo.

use std::path::PathBuf;

use meshlight::budget::DEFAULT_BUDGET_EXPONENT;
use meshlight::generate::Figure1Light;
use meshlight::importance::Weights;
use meshlight::job::predecimate::Target;
use meshlight::job::reduce::{self, Mode};
use meshlight::report::image_error;
use meshlight::store::Store;
use meshlight::trace::{render, ProxyScene, RenderOptions};

struct Variant {
    mode: Mode,
    exponent: Option<f64>,
    generation: u32,
    vertices: Vec<(String, u64)>,
    total: u64,
    /// Per depth, per seed: (rmse, flip mean).
    errors: Vec<Vec<(f64, f64)>>,
}

fn list<T: std::str::FromStr>(s: &str) -> Vec<T> {
    s.split(',').filter_map(|x| x.trim().parse().ok()).collect()
}

fn main() {
    let mut dir = std::env::temp_dir().join("meshlight-bench").join("figure1");
    let mut spp = 512u32;
    let mut seeds: Vec<u64> = vec![0, 1];
    let mut depths: Vec<u32> = vec![16, 1];
    let (mut width, mut height) = (400u32, 300u32);
    let mut modes = "full,illumination,geometric".to_string();
    let mut store: Option<PathBuf> = None;
    let mut light = Figure1Light::Point;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let v = args.next().unwrap_or_default();
        match a.as_str() {
            "--dir" => dir = PathBuf::from(v),
            "--spp" => spp = v.parse().unwrap_or(spp),
            "--seeds" => seeds = list(&v),
            "--depths" => depths = list(&v),
            "--width" => width = v.parse().unwrap_or(width),
            "--height" => height = v.parse().unwrap_or(height),
            "--modes" => modes = v,
            "--store" => store = Some(PathBuf::from(v)),
            "--light" => {
                light = match v.as_str() {
                    "point" => Figure1Light::Point,
                    "area" => Figure1Light::Area,
                    _ => {
                        eprintln!("--light is point or area, not {v}");
                        std::process::exit(2);
                    }
                }
            }
            _ => {
                eprintln!("unknown argument {a}");
                std::process::exit(2);
            }
        }
    }
    if let Err(e) = run(&dir, store, light, spp, &seeds, &depths, width, height, &modes) {
        eprintln!("figure1_modes: {e}");
        std::process::exit(1);
    }
}

#[allow(clippy::too_many_arguments)]
fn run(
    dir: &std::path::Path,
    store: Option<PathBuf>,
    light: Figure1Light,
    spp: u32,
    seeds: &[u64],
    depths: &[u32],
    width: u32,
    height: u32,
    modes: &str,
) -> meshlight::Result<()> {
    let memory_limit = meshlight::util::default_memory_limit();
    let store_dir = match store {
        Some(s) => s,
        None => {
            let t = std::time::Instant::now();
            let demo = meshlight::demo::run_with(dir, light, memory_limit, true)?;
            eprintln!(
                "demo in {:.1} s; store {}",
                t.elapsed().as_secs_f64(),
                demo.job.store.display()
            );
            demo.job.store
        }
    };

    let mut variants = Vec::new();
    for spec in modes.split(',') {
        let (name, exponent) = match spec.split_once('@') {
            Some((n, e)) => (n, e.parse::<f64>().ok()),
            None => (spec, None),
        };
        let mode = Mode::parse(name).ok_or_else(|| meshlight::Error::usage(format!("unknown mode {name}")))?;
        let r = reduce::run(
            &mut Store::open_for_write(&store_dir)?,
            &reduce::Options::new(
                Target::Reduction(meshlight::demo::DEMO_REDUCTION),
                mode,
                Weights {
                    budget_exponent: exponent.unwrap_or(DEFAULT_BUDGET_EXPONENT),
                    ..Default::default()
                },
                memory_limit,
            ),
        )?;
        variants.push(Variant {
            mode,
            exponent,
            generation: r.generation,
            vertices: r.meshes.iter().map(|m| (m.name.clone(), m.vertices_after)).collect(),
            total: r.totals.vertices_after,
            errors: vec![Vec::new(); depths.len()],
        });
    }

    let store = Store::open(&store_dir)?;
    let original = ProxyScene::load(&store, Some(0))?;
    for (di, &depth) in depths.iter().enumerate() {
        for &seed in seeds {
            let opts = RenderOptions {
                width,
                height,
                spp,
                seed,
                max_depth: depth,
                ..Default::default()
            };
            let t = std::time::Instant::now();
            let reference = render(&original, &opts);
            for v in variants.iter_mut() {
                let scene = ProxyScene::load(&store, Some(v.generation))?;
                let e = image_error(&reference, &render(&scene, &opts))?;
                v.errors[di].push((e.rmse, e.flip_mean));
            }
            eprintln!("depth {depth} seed {seed}: {:.1} s", t.elapsed().as_secs_f64());
        }
    }

    println!(
        "figure-1 scene ({light:?} light), {} reduction, {width}x{height}, {spp} spp, seeds {seeds:?}; mean over \
         seeds (spread)\n",
        meshlight::demo::DEMO_REDUCTION
    );
    let mut head = "| mode | vertices per mesh | total |".to_string();
    let mut rule = "|---|---|---|".to_string();
    for d in depths {
        head += &format!(" RMSE depth {d} | FLIP depth {d} |");
        rule += "---|---|";
    }
    println!("{head}\n{rule}");
    for v in &variants {
        let per_mesh: Vec<String> = v.vertices.iter().map(|(n, k)| format!("{n} {k}")).collect();
        let mut row = format!(
            "| {}{} | {} | {} |",
            v.mode.name(),
            match (v.mode, v.exponent) {
                (Mode::Geometric, _) => String::new(),
                (Mode::Rgg15, _) => " (budgets by I(M))".into(),
                (_, e) => format!(" (exponent {})", e.unwrap_or(DEFAULT_BUDGET_EXPONENT)),
            },
            per_mesh.join(", "),
            v.total
        );
        for e in &v.errors {
            let stat = |f: fn(&(f64, f64)) -> f64| {
                let xs: Vec<f64> = e.iter().map(f).collect();
                let mean = xs.iter().sum::<f64>() / xs.len().max(1) as f64;
                let lo = xs.iter().cloned().fold(f64::INFINITY, f64::min);
                let hi = xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                format!("{mean:.5} ({:.5})", hi - lo)
            };
            row += &format!(" {} | {} |", stat(|x| x.0), stat(|x| x.1));
        }
        println!("{row}");
    }
    Ok(())
}
