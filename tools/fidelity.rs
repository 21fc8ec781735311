//! Fidelity of every mode and budget rule on scenes of different kinds (issue 14): the five generated
//! fidelity scenes (`meshlight-gen fidelity ...`: several objects of different complexity, a closed room,
//! several out-of-view casters, a glass object, a mesh seen only in a mirror) and the figure-1 scene under
//! a point light, a large tessellated area light (a 3 m panel of 512 triangles) and an environment map
//! (a sun near the zenith over a dim sky, written as an EXR).
//!
//! Per scene: the store is generated, pre-decimated to the proxy (the final reduction, the paper's
//! choice), importance gathered on it once, and the store reduced in every variant asked for (each a new
//! generation from the same importance, all at the same vertex total). The original and every reduction
//! are path-traced from the scene camera at `--spp` samples, once per seed; every render of a reduction is
//! compared with the original's of the same seed (correlated samples), and the table gives per variant the
//! mean over the seeds of the RMSE (display values) and of the mean FLIP, with the spread (max - min),
//! and each gather seed's RMSE at the first render seed: a reduction's image error moves by 20-30%
//! between importance seeds even at 100 iterations, and two seeds can agree by chance (README,
//! "Converged importance"), so compare settings over four seeds or more.
//!
//! Usage: `cargo run --release --example fidelity -- [--dir DIR] [--spp 512] [--seeds 0,1] [--depth 16]
//! [--width 400] [--height 300] [--iterations 32[,auto,4,...]] [--gather-seeds 0[,1,...]] [--gather-size WxH]
//! [--outshining on|off] [--reduction 0.95] [--detail 8]
//! [--scenes objects,room,casters,glass,mirror,figure1-point,figure1-panel,figure1-env]
//! [--variants full,full@0,full@0.5,full@1,full@fraction,rgg15,illumination,geometric]`.
//! Several `--iterations` (counts or `auto`) and `--gather-seeds` gather importance once each and reduce
//! every variant from each; a row is then a variant at one setting, its errors over the gather seeds and
//! the render seeds, and a table gives each gathering's iterations and time (the curve of error and time
//! against iterations, issue 15 item 3). `--gather-size` gathers at another image size than the renders'.
//! A variant is a mode with an optional budget rule: `@a` the blend exponent `a`, `@fraction` the
//! authors' rule (`K_M ∝ B(M) V_M`); a mode alone uses the default (`a = 0.25`).

use std::path::{Path, PathBuf};

use meshlight::budget::BudgetRule;
use meshlight::generate::{plan, write_plan, write_scene, FidelityScene, Figure1Light, GenOptions, Recipe};
use meshlight::importance::{GatherOptions, Iterations, Weights};
use meshlight::job::predecimate::{self, Target, DEFAULT_VERTEX_THRESHOLD};
use meshlight::job::reduce::{self, Mode};
use meshlight::report::image_error_at;
use meshlight::store::Store;
use meshlight::trace::{render, EnvironmentSpec, ProxyScene, RenderOptions};

#[derive(Clone, Copy)]
enum SceneKind {
    Fidelity(FidelityScene),
    Figure1Point,
    Figure1Panel,
    Figure1Env,
}

impl SceneKind {
    fn parse(s: &str) -> Option<SceneKind> {
        match s {
            "figure1-point" => Some(SceneKind::Figure1Point),
            "figure1-panel" => Some(SceneKind::Figure1Panel),
            "figure1-env" => Some(SceneKind::Figure1Env),
            _ => FidelityScene::parse(s).map(SceneKind::Fidelity),
        }
    }

    fn name(self) -> String {
        match self {
            SceneKind::Fidelity(f) => f.name().to_string(),
            SceneKind::Figure1Point => "figure1-point".into(),
            SceneKind::Figure1Panel => "figure1-panel".into(),
            SceneKind::Figure1Env => "figure1-env".into(),
        }
    }
}

struct Variant {
    label: String,
    mode: Mode,
    weights: Weights,
}

fn parse_variant(spec: &str) -> Option<Variant> {
    let (name, rule) = match spec.split_once('@') {
        Some((n, r)) => (n, Some(r)),
        None => (spec, None),
    };
    let mode = Mode::parse(name)?;
    let mut weights = Weights::default();
    match rule {
        None => {}
        Some("fraction") => weights.budget_rule = BudgetRule::Fraction,
        Some(a) => weights.budget_exponent = a.parse().ok()?,
    }
    let label = match (mode, rule) {
        (Mode::Geometric, _) => "geometric".to_string(),
        (Mode::Rgg15, _) => "rgg15 (K_M ∝ I(M))".to_string(),
        (m, Some("fraction")) => format!("{} (fraction: K_M ∝ B V)", m.name()),
        (m, _) => format!("{} (a = {})", m.name(), weights.budget_exponent),
    };
    Some(Variant { label, mode, weights })
}

fn list<T: std::str::FromStr>(s: &str) -> Vec<T> {
    s.split(',').filter_map(|x| x.trim().parse().ok()).collect()
}

struct Args {
    dir: PathBuf,
    spp: u32,
    seeds: Vec<u64>,
    depth: u32,
    width: u32,
    height: u32,
    /// Gatherings: each `--iterations` setting at each of `--gather-seeds`, every variant reduced from each.
    iterations: Vec<Iterations>,
    gather_seeds: Vec<u64>,
    /// The gathering's image (default: the render's).
    gather_size: Option<(u32, u32)>,
    /// `--outshining off`: gather without the outshining test (to measure what it does).
    outshining: bool,
    reduction: f64,
    /// The generated scenes' resolution factor (`meshlight-gen ... --detail`; the generator refuses one
    /// outside 1 to 64).
    detail: u32,
    scenes: Vec<SceneKind>,
    variants: Vec<String>,
}

fn main() {
    let mut a = Args {
        dir: std::env::temp_dir().join("meshlight-bench").join("fidelity"),
        spp: 512,
        seeds: vec![0, 1],
        depth: 16,
        width: 400,
        height: 300,
        iterations: vec![Iterations::Fixed(32)],
        gather_seeds: vec![0],
        gather_size: None,
        outshining: true,
        reduction: meshlight::demo::DEMO_REDUCTION,
        detail: meshlight::generate::DEFAULT_DETAIL,
        scenes: Vec::new(),
        variants: "full,full@0,full@0.5,full@1,full@fraction,rgg15,illumination,geometric"
            .split(',')
            .map(String::from)
            .collect(),
    };
    let mut scenes = "objects,room,casters,glass,mirror,figure1-point,figure1-panel,figure1-env".to_string();
    let mut args = std::env::args().skip(1);
    while let Some(k) = args.next() {
        let v = args.next().unwrap_or_default();
        match k.as_str() {
            "--dir" => a.dir = PathBuf::from(v),
            "--spp" => a.spp = v.parse().unwrap_or(a.spp),
            "--seeds" => a.seeds = list(&v),
            "--depth" => a.depth = v.parse().unwrap_or(a.depth),
            "--width" => a.width = v.parse().unwrap_or(a.width),
            "--height" => a.height = v.parse().unwrap_or(a.height),
            "--iterations" => a.iterations = v.split(',').filter_map(|x| Iterations::parse(x).ok()).collect(),
            "--gather-seeds" => a.gather_seeds = list(&v),
            "--outshining" => a.outshining = v != "off",
            "--gather-size" => {
                a.gather_size = v
                    .split_once('x')
                    .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
            }
            "--reduction" => a.reduction = v.parse().unwrap_or(a.reduction),
            "--detail" => a.detail = v.parse().unwrap_or(a.detail),
            "--scenes" => scenes = v,
            "--variants" => a.variants = v.split(',').map(String::from).collect(),
            _ => {
                eprintln!("unknown argument {k}");
                std::process::exit(2);
            }
        }
    }
    for s in scenes.split(',') {
        match SceneKind::parse(s) {
            Some(k) => a.scenes.push(k),
            None => {
                eprintln!("unknown scene {s}");
                std::process::exit(2);
            }
        }
    }
    if a.variants.iter().any(|v| parse_variant(v).is_none()) {
        eprintln!("a variant is a mode (full, rgg15, illumination, geometric) with @a or @fraction");
        std::process::exit(2);
    }
    println!(
        "{} reduction, detail {}, {}x{}, {} spp, depth {}, importance {:?} paths per pixel at {:?} (seeds {:?}), \
         render seeds {:?}; mean over seeds (spread)\n",
        a.reduction,
        a.detail,
        a.width,
        a.height,
        a.spp,
        a.depth,
        a.iterations.iter().map(|i| i.to_string()).collect::<Vec<_>>(),
        a.gather_size.unwrap_or((a.width, a.height)),
        a.gather_seeds,
        a.seeds
    );
    for &kind in &a.scenes {
        if let Err(e) = scene(&a, kind) {
            eprintln!("fidelity: {}: {e}", kind.name());
            std::process::exit(1);
        }
    }
}

/// The figure-1 scene without its point light, and with a 3 m panel of 512 emissive triangles of the same
/// power in its place when `panel`.
fn figure1_without_light(panel: bool, detail: u32) -> meshlight::Result<meshlight::generate::Plan> {
    use meshlight::generate::{figure1_layout as l, MeshSpec, Shape};
    use meshlight::scene::{Material, Mesh, Node, Transform};
    let mut p = plan(&Recipe::Figure1 {
        light: Figure1Light::Point,
        detail,
    })?;
    p.scene.lights.clear();
    for n in &mut p.scene.nodes {
        n.light = None;
    }
    if panel {
        let size = 3.0;
        p.scene.materials.push(Material {
            name: Some("panel".into()),
            base_color: [0.0, 0.0, 0.0, 1.0],
            roughness: 1.0,
            emissive: [1.0; 3],
            emissive_strength: l::POINT_INTENSITY / (size * size),
            ..Default::default()
        });
        let material = p.scene.materials.len() as u32 - 1;
        p.scene.meshes.push(Mesh { name: "panel".into() });
        p.meshes.push(MeshSpec {
            name: "panel".into(),
            shape: Shape::Plane {
                size: [size; 2],
                subdivisions: 16,
            },
            primitives: vec![(0, Some(material))],
        });
        // A floor-like plane faces up; turned over, it shines down.
        p.scene.nodes.push(Node {
            name: Some("panel".into()),
            transform: Transform::Trs {
                translation: l::LIGHT.to_array(),
                rotation: glam::Quat::from_rotation_x(std::f32::consts::PI).to_array(),
                scale: [1.0; 3],
            },
            mesh: Some(p.scene.meshes.len() as u32 - 1),
            ..Default::default()
        });
        p.scene.roots.push(p.scene.nodes.len() as u32 - 1);
    }
    Ok(p)
}

/// A sun near the zenith (one texel of row 0 of a 256 x 128 map, a hundredth of the map's power in the
/// sky around it) as an EXR.
fn write_sun_map(path: &Path) -> meshlight::Result<()> {
    let (w, h) = (256usize, 128usize);
    exr::prelude::write_rgb_file(path, w, h, |x, y| {
        if (x, y) == (40, 1) {
            (4.0e6, 3.8e6, 3.4e6)
        } else {
            (0.2, 0.3, 0.5)
        }
    })
    .map_err(|e| meshlight::Error::internal(format!("{}: {e}", path.display())))
}

/// One variant reduced from one gathering setting: its generations (one per gather seed), the vertices
/// per mesh of the first, and the errors of every render.
struct Row {
    label: String,
    generations: Vec<u32>,
    per_mesh: String,
    total: u64,
    errors: Vec<(f64, f64)>,
    file: String,
}

fn scene(a: &Args, kind: SceneKind) -> meshlight::Result<()> {
    let memory_limit = meshlight::util::default_memory_limit();
    let dir = a.dir.join(kind.name());
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).map_err(|e| meshlight::Error::io(&dir, e))?;
    let store_dir = dir.join("store");
    let gen = GenOptions {
        overwrite: true,
        quiet: true,
    };
    let mut environment = None;
    match kind {
        SceneKind::Fidelity(f) => {
            write_scene(
                &Recipe::Fidelity {
                    scene: f,
                    detail: a.detail,
                },
                &store_dir,
                &gen,
            )?;
        }
        SceneKind::Figure1Point => {
            write_scene(
                &Recipe::Figure1 {
                    light: Figure1Light::Point,
                    detail: a.detail,
                },
                &store_dir,
                &gen,
            )?;
        }
        SceneKind::Figure1Panel => {
            write_plan(
                &figure1_without_light(true, a.detail)?,
                "figure1-panel",
                "{}",
                &store_dir,
                &gen,
            )?;
        }
        SceneKind::Figure1Env => {
            write_plan(
                &figure1_without_light(false, a.detail)?,
                "figure1-env",
                "{}",
                &store_dir,
                &gen,
            )?;
            let map = dir.join("sun.exr");
            write_sun_map(&map)?;
            environment = Some(EnvironmentSpec::new(&map, 1.0)?);
        }
    }
    let t = std::time::Instant::now();
    let mut store = Store::open_for_write(&store_dir)?;
    let proxy = predecimate::run(
        &mut store,
        &predecimate::Options {
            target: Target::Reduction(a.reduction),
            vertex_threshold: DEFAULT_VERTEX_THRESHOLD,
            memory_limit,
            quiet: true,
        },
    )?;
    let (gw, gh) = a.gather_size.unwrap_or((a.width, a.height));
    // Per variant and gathering setting: (label, generations (one per gather seed), per-mesh vertices of
    // the first, total, errors, file name).
    let mut variants: Vec<Row> = Vec::new();
    let mut gathers = Vec::new();
    for iterations in &a.iterations {
        let mut generations = Vec::new();
        for &seed in &a.gather_seeds {
            let gather = GatherOptions {
                iterations: *iterations,
                width: gw,
                height: gh,
                seed,
                environment: environment.clone(),
                outshining: a.outshining,
                ..Default::default()
            };
            let t = std::time::Instant::now();
            let r = meshlight::job::importance::run(&mut store, Some(proxy.generation), &gather, memory_limit)?;
            gathers.push((iterations.to_string(), seed, r.iterations, t.elapsed().as_secs_f64()));
            if let Some(line) = r.rounds_line() {
                println!("{} gather seed {seed}: {line}\n", kind.name());
            }
            generations.push(r.generation);
        }
        for spec in &a.variants {
            let v = parse_variant(spec).expect("checked");
            let several = a.iterations.len() > 1;
            let mut gens = Vec::new();
            let (mut per_mesh, mut total) = (String::new(), 0);
            for &source in &generations {
                let r = reduce::run(
                    &mut store,
                    &reduce::Options {
                        source: Some(source),
                        ..reduce::Options::new(Target::Reduction(a.reduction), v.mode, v.weights, memory_limit)
                    },
                )?;
                if gens.is_empty() {
                    per_mesh = r
                        .meshes
                        .iter()
                        .map(|m| format!("{} {}", m.name, m.vertices_after))
                        .collect::<Vec<_>>()
                        .join(", ");
                    total = r.totals.vertices_after;
                }
                gens.push(r.generation);
            }
            let (label, file) = if several {
                (
                    format!("{} @{iterations}", v.label),
                    format!("{}-{iterations}", spec.replace('@', "-")),
                )
            } else {
                (v.label.clone(), spec.replace('@', "-"))
            };
            variants.push(Row {
                label,
                generations: gens,
                per_mesh,
                total,
                errors: Vec::new(),
                file,
            });
        }
    }
    drop(store);
    eprintln!(
        "{}: store, importance and reductions in {:.1} s",
        kind.name(),
        t.elapsed().as_secs_f64()
    );
    let store = Store::open(&store_dir)?;
    let load = |g: u32| -> meshlight::Result<ProxyScene> {
        let mut s = ProxyScene::load(&store, Some(g))?;
        if let Some(env) = &environment {
            s.set_environment(env.load()?);
        }
        Ok(s)
    };
    let original = load(0)?;
    for &seed in &a.seeds {
        let opts = RenderOptions {
            width: a.width,
            height: a.height,
            spp: a.spp,
            seed,
            max_depth: a.depth,
            ..Default::default()
        };
        let t = std::time::Instant::now();
        let reference = render(&original, &opts);
        // Every scene is compared as it is seen: at the original's automatic exposure, not in its units.
        let exposure = meshlight::trace::Exposure::Auto.of(&reference);
        if seed == a.seeds[0] {
            reference.write_png(&dir.join("original.png"), exposure)?;
        }
        for v in variants.iter_mut() {
            for (j, &g) in v.generations.iter().enumerate() {
                let image = render(&load(g)?, &opts);
                if seed == a.seeds[0] && j == 0 {
                    image.write_png(&dir.join(format!("{}.png", v.file)), exposure)?;
                }
                let e = image_error_at(&reference, &image, exposure)?;
                v.errors.push((e.rmse, e.flip_mean));
            }
        }
        eprintln!("{} seed {seed}: {:.1} s", kind.name(), t.elapsed().as_secs_f64());
    }
    println!("### {}\n", kind.name());
    if gathers.len() > 1 || a.iterations != [Iterations::Fixed(32)] {
        println!("| iterations | gather seed | iterations gathered | gather s |\n|---|---|---|---|");
        for (it, seed, n, secs) in &gathers {
            println!("| {it} | {seed} | {n} | {secs:.2} |");
        }
        println!();
    }
    println!("| variant | vertices per mesh | total | RMSE | mean FLIP | RMSE per gather seed (first render seed) |");
    println!("|---|---|---|---|---|---|");
    for Row {
        label,
        per_mesh,
        total,
        errors,
        generations,
        ..
    } in &variants
    {
        let stat = |f: fn(&(f64, f64)) -> f64| {
            let xs: Vec<f64> = errors.iter().map(f).collect();
            let mean = xs.iter().sum::<f64>() / xs.len().max(1) as f64;
            let lo = xs.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            format!("{mean:.5} ({:.5})", hi - lo)
        };
        let per_seed: Vec<String> = errors
            .iter()
            .take(generations.len())
            .map(|e| format!("{:.5}", e.0))
            .collect();
        println!(
            "| {label} | {per_mesh} | {total} | {} | {} | {} |",
            stat(|x| x.0),
            stat(|x| x.1),
            per_seed.join(", ")
        );
    }
    println!();
    Ok(())
}
