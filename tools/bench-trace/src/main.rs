//! Ray throughput of meshlight's tracer ([`meshlight::trace::ProxyScene`]: an 8-wide BVH per mesh under a
//! top-level one, Woop-Benthin-Wald watertight triangle test in 4-wide leaf blocks) against Embree 3 (Wald et al., "Embree: A
//! Kernel Framework for Efficient CPU Ray Tracing", SIGGRAPH 2014; API of Embree 3.13) on exactly the same
//! rays, in one run (issue #4), and the cost of importance gathering relative to plain path tracing.
//!
//! Part 1. The rays are generated once and fed to both: primary camera rays (closest hit, first two
//! hits), incoherent rays with random origins in and around the bounds and uniform random directions
//! (closest hit, first two hits), and shadow-like segments of the same incoherent rays with a random
//! finite `tmax` (any hit). Embree has no first-two-hits query; it is emulated the fair way: a closest
//! hit, then a second closest-hit query on the same ray from just past the first hit (`tnear` one ulp
//! above the first `t`), so Embree traces twice where meshlight traverses once. Embree's scene is flat:
//! every instance's triangles in world space, one geometry each (its fastest layout; meshlight keeps
//! the two levels). Embree runs twice, with its default scene flags and with `RTC_SCENE_FLAG_ROBUST`
//! (meshlight's test is watertight, Embree's default is not).
//!
//! Agreement: a ray agrees when both find a hit or both miss, and hit parameters differ by at most 1e-4
//! relative (for two hits: both of them; for any hit: the same answer).
//!
//! Part 2. 100 importance iterations (`importance::gather`) at 800x600 against 100 samples per pixel of
//! `trace::render` on the same proxy, both with meshlight's defaults otherwise (depth 16), all threads.
//!
//! Usage: `bench-trace --store DRAGON.store [--work DIR] [--reps N] [--primary WxH] [--incoherent N]
//! [--iterations N] [--no-importance] [--incoherent-only] [--embree-config STRING]`.
//! `--incoherent-only` times just the three incoherent queries on one thread (the quick check
//! while tuning the traversal).
//! The markdown tables go to stdout, progress to stderr.

use std::path::{Path, PathBuf};
use std::time::Instant;

use embree::sys;
use glam::{Vec2, Vec3};
use meshlight::importance::{GatherOptions, Iterations};
use meshlight::store::Store;
use meshlight::trace::{ProxyScene, Ray, RenderOptions, Rng};
use rayon::prelude::*;

type Res<T> = Result<T, Box<dyn std::error::Error>>;

/// Rays per work item of the parallel loops (the same for both engines).
const CHUNK: usize = 1024;
/// Relative tolerance on hit parameters for agreement.
const T_TOL: f32 = 1e-4;

struct Args {
    store: PathBuf,
    work: PathBuf,
    reps: usize,
    width: u32,
    height: u32,
    incoherent: usize,
    iterations: u32,
    importance: bool,
    incoherent_only: bool,
    /// Embree device configuration string (e.g. `verbose=1`, `isa=avx2`).
    embree_config: String,
}

fn parse_args() -> Res<Args> {
    let mut a = Args {
        store: PathBuf::new(),
        work: std::env::temp_dir().join("meshlight-bench"),
        reps: 5,
        width: 1024,
        height: 768,
        incoherent: 1 << 20,
        iterations: 100,
        importance: true,
        incoherent_only: false,
        embree_config: String::new(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = || it.next().ok_or_else(|| format!("{k} needs a value"));
        match k.as_str() {
            "--store" => a.store = PathBuf::from(val()?),
            "--work" => a.work = PathBuf::from(val()?),
            "--reps" => a.reps = val()?.parse()?,
            "--incoherent" => a.incoherent = val()?.parse()?,
            "--iterations" => a.iterations = val()?.parse()?,
            "--primary" => {
                let v = val()?;
                let (w, h) = v.split_once('x').ok_or("--primary takes WxH")?;
                a.width = w.parse()?;
                a.height = h.parse()?;
            }
            "--no-importance" => a.importance = false,
            "--incoherent-only" => a.incoherent_only = true,
            "--embree-config" => a.embree_config = val()?,
            _ => return Err(format!("unknown argument {k}; see the doc comment of tools/bench-trace").into()),
        }
    }
    if a.store.as_os_str().is_empty() {
        return Err("--store STORE is required".into());
    }
    a.reps = a.reps.max(1);
    Ok(a)
}

/// One ray with its segment end.
#[derive(Clone, Copy)]
struct R {
    o: Vec3,
    d: Vec3,
    tmax: f32,
}

struct RaySet {
    name: &'static str,
    rays: Vec<R>,
    coherent: bool,
}

/// A hit as both engines can name it: parameter, instance, face.
type H = Option<(f32, u32, u32)>;

#[derive(Clone, Copy, PartialEq)]
enum Query {
    Closest,
    Any,
    Two,
}

impl Query {
    fn name(self) -> &'static str {
        match self {
            Query::Closest => "closest hit",
            Query::Any => "any hit",
            Query::Two => "first two hits",
        }
    }
}

/// What one query returned for one ray.
#[derive(Clone, Copy, Default)]
struct Out {
    a: H,
    b: H,
    any: bool,
}

fn uniform_sphere(u: Vec2) -> Vec3 {
    let z = 1.0 - 2.0 * u.x;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = std::f32::consts::TAU * u.y;
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

fn make_rays(s: &ProxyScene, a: &Args) -> Vec<RaySet> {
    let cam = s.camera(a.width as f32 / a.height as f32);
    let primary = (0..a.width * a.height)
        .map(|i| {
            let r = cam.generate_ray(
                a.width,
                a.height,
                (i % a.width) as f32 + 0.5,
                (i / a.width) as f32 + 0.5,
            );
            R {
                o: r.origin,
                d: r.dir,
                tmax: f32::INFINITY,
            }
        })
        .collect();
    let (lo, hi) = s.bounds();
    let ext = hi - lo;
    let (lo, ext) = (lo - 0.1 * ext, 1.2 * ext);
    let diag = ext.length();
    let mut rng = Rng::new(0x5eed);
    let incoherent: Vec<R> = (0..a.incoherent)
        .map(|_| {
            let o = lo + ext * Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
            R {
                o,
                d: uniform_sphere(rng.next_2d()),
                tmax: f32::INFINITY,
            }
        })
        .collect();
    let segments = incoherent
        .iter()
        .map(|r| R {
            tmax: (0.02 + 0.48 * rng.next_f32()) * diag,
            ..*r
        })
        .collect();
    vec![
        RaySet {
            name: "primary",
            rays: primary,
            coherent: true,
        },
        RaySet {
            name: "incoherent",
            rays: incoherent,
            coherent: false,
        },
        RaySet {
            name: "incoherent segments",
            rays: segments,
            coherent: false,
        },
    ]
}

/// Embree 3 scene: every instance's triangles in world space as one triangle geometry.
struct Embree {
    device: sys::RTCDevice,
    scene: sys::RTCScene,
    /// Instance index of each geometry id.
    instance_of: Vec<u32>,
}

// SAFETY: Embree's committed scenes are safe to query from any number of threads (Embree 3 API,
// rtcIntersect1: "thread-safe").
unsafe impl Sync for Embree {}

impl Embree {
    fn build(s: &ProxyScene, flags: sys::RTCSceneFlags, config: &str) -> Res<Embree> {
        let config = std::ffi::CString::new(config)?;
        // SAFETY: plain Embree 3 API use; buffers are written within the item counts they were made with.
        unsafe {
            let device = sys::rtcNewDevice(config.as_ptr());
            if device.is_null() {
                return Err("rtcNewDevice failed".into());
            }
            let scene = sys::rtcNewScene(device);
            sys::rtcSetSceneFlags(scene, flags);
            sys::rtcSetSceneBuildQuality(scene, sys::RTCBuildQuality::MEDIUM);
            let mut instance_of = Vec::new();
            for (ii, inst) in s.instances().iter().enumerate() {
                let Some(m) = s.mesh(inst.mesh) else { continue };
                let g = sys::rtcNewGeometry(device, sys::RTCGeometryType::TRIANGLE);
                let nv = m.positions.len();
                let nt = m.triangles.len();
                let vb = sys::rtcSetNewGeometryBuffer(g, sys::RTCBufferType::VERTEX, 0, sys::RTCFormat::FLOAT3, 12, nv)
                    as *mut [f32; 3];
                let ib = sys::rtcSetNewGeometryBuffer(g, sys::RTCBufferType::INDEX, 0, sys::RTCFormat::UINT3, 12, nt)
                    as *mut [u32; 3];
                if vb.is_null() || ib.is_null() {
                    return Err("rtcSetNewGeometryBuffer failed".into());
                }
                let vs = std::slice::from_raw_parts_mut(vb, nv);
                for (dst, p) in vs.iter_mut().zip(&m.positions) {
                    *dst = inst.to_world.transform_point3(Vec3::from(*p)).into();
                }
                std::slice::from_raw_parts_mut(ib, nt).copy_from_slice(&m.triangles);
                sys::rtcCommitGeometry(g);
                let id = sys::rtcAttachGeometry(scene, g) as usize;
                sys::rtcReleaseGeometry(g);
                instance_of.resize(instance_of.len().max(id + 1), u32::MAX);
                instance_of[id] = ii as u32;
            }
            sys::rtcCommitScene(scene);
            let err = sys::rtcGetDeviceError(device);
            if err != sys::RTCError::NONE {
                return Err(format!("Embree error {err:?}").into());
            }
            Ok(Embree {
                device,
                scene,
                instance_of,
            })
        }
    }

    fn closest(&self, ctx: &mut sys::RTCIntersectContext, r: &R, tnear: f32) -> H {
        let mut rh = sys::RTCRayHit {
            ray: ray(r, tnear),
            hit: embree::Hit::new(),
        };
        // SAFETY: a committed scene, a valid context and ray.
        unsafe { sys::rtcIntersect1(self.scene, ctx, &mut rh) };
        rh.hit.hit().then(|| {
            let inst = self
                .instance_of
                .get(rh.hit.geomID as usize)
                .copied()
                .unwrap_or(u32::MAX);
            (rh.ray.tfar, inst, rh.hit.primID)
        })
    }

    fn occluded(&self, ctx: &mut sys::RTCIntersectContext, r: &R) -> bool {
        let mut ry = ray(r, 0.0);
        // SAFETY: as above.
        unsafe { sys::rtcOccluded1(self.scene, ctx, &mut ry) };
        ry.tfar == f32::NEG_INFINITY
    }

    fn query(&self, q: Query, coherent: bool, r: &R) -> Out {
        let mut ctx = if coherent {
            embree::IntersectContext::coherent()
        } else {
            embree::IntersectContext::incoherent()
        };
        match q {
            Query::Closest => Out {
                a: self.closest(&mut ctx, r, 0.0),
                ..Out::default()
            },
            Query::Any => Out {
                any: self.occluded(&mut ctx, r),
                ..Out::default()
            },
            Query::Two => {
                let a = self.closest(&mut ctx, r, 0.0);
                // The re-trace: the same ray from just past the first hit.
                let b = a.and_then(|h| self.closest(&mut ctx, r, h.0.next_up()));
                Out { a, b, any: false }
            }
        }
    }
}

impl Drop for Embree {
    fn drop(&mut self) {
        // SAFETY: handles made in build, released once.
        unsafe {
            sys::rtcReleaseScene(self.scene);
            sys::rtcReleaseDevice(self.device);
        }
    }
}

fn ray(r: &R, tnear: f32) -> sys::RTCRay {
    sys::RTCRay {
        org_x: r.o.x,
        org_y: r.o.y,
        org_z: r.o.z,
        tnear,
        dir_x: r.d.x,
        dir_y: r.d.y,
        dir_z: r.d.z,
        time: 0.0,
        tfar: r.tmax,
        mask: u32::MAX,
        id: 0,
        flags: 0,
    }
}

fn ours(s: &ProxyScene, q: Query, r: &R) -> Out {
    let ray = Ray::new(r.o, r.d);
    let h = |h: Option<meshlight::trace::Hit>| h.map(|h| (h.t, h.instance, h.face));
    match q {
        Query::Closest => Out {
            a: h(s.closest_hit(&ray, 0.0, r.tmax)),
            ..Out::default()
        },
        Query::Any => Out {
            any: s.any_hit(&ray, 0.0, r.tmax),
            ..Out::default()
        },
        Query::Two => {
            let t = s.first_two_hits(&ray, 0.0, r.tmax);
            Out {
                a: h(t.first),
                b: h(t.second),
                any: false,
            }
        }
    }
}

/// One pass of `f` over every ray in the current rayon pool into `out`; rays per second.
fn pass(rays: &[R], out: &mut [Out], f: &(dyn Fn(&R) -> Out + Sync)) -> f64 {
    let t = Instant::now();
    out.par_chunks_mut(CHUNK)
        .zip(rays.par_chunks(CHUNK))
        .for_each(|(o, r)| {
            for (o, r) in o.iter_mut().zip(r) {
                *o = f(r);
            }
        });
    rays.len() as f64 / t.elapsed().as_secs_f64()
}

/// Each engine's rays per second in each of `reps` passes, the engines taking turns within each
/// repetition so that a change of machine load hits all of them alike; and each engine's answers.
fn time(rays: &[R], reps: usize, engines: &[&(dyn Fn(&R) -> Out + Sync)]) -> Vec<(Vec<f64>, Vec<Out>)> {
    let mut res: Vec<(Vec<f64>, Vec<Out>)> = engines
        .iter()
        .map(|_| (Vec::with_capacity(reps), vec![Out::default(); rays.len()]))
        .collect();
    for _ in 0..reps {
        for (f, (rates, out)) in engines.iter().zip(res.iter_mut()) {
            rates.push(pass(rays, out, *f));
        }
    }
    res
}

fn best(rates: &[f64]) -> f64 {
    rates.iter().copied().fold(0.0, f64::max)
}

/// The median over the repetitions of `a / b` within each: on a shared machine whose speed drifts
/// between passes, the ratio of passes run one after the other moves less than that of two bests taken
/// at different moments.
fn paired_ratio(a: &[f64], b: &[f64]) -> f64 {
    let mut r: Vec<f64> = a.iter().zip(b).map(|(x, y)| x / y).collect();
    r.sort_by(f64::total_cmp);
    let n = r.len();
    if n % 2 == 1 {
        r[n / 2]
    } else {
        0.5 * (r[n / 2 - 1] + r[n / 2])
    }
}

fn same_hit(a: H, b: H) -> bool {
    match (a, b) {
        (None, None) => true,
        (Some(x), Some(y)) => (x.0 - y.0).abs() <= T_TOL * x.0.abs().max(y.0.abs()),
        _ => false,
    }
}

/// Fraction of rays on which two engines agree, and of those with a hit where they name the same face.
fn agreement(q: Query, x: &[Out], y: &[Out]) -> (f64, f64) {
    let mut agree = 0usize;
    let (mut faces, mut hits) = (0usize, 0usize);
    for (a, b) in x.iter().zip(y) {
        let ok = match q {
            Query::Any => a.any == b.any,
            Query::Closest => same_hit(a.a, b.a),
            Query::Two => same_hit(a.a, b.a) && same_hit(a.b, b.b),
        };
        agree += ok as usize;
        if let (Some(p), Some(q)) = (a.a, b.a) {
            hits += 1;
            faces += ((p.1, p.2) == (q.1, q.2)) as usize;
        }
    }
    let n = x.len().max(1) as f64;
    (
        agree as f64 / n,
        if hits == 0 { 1.0 } else { faces as f64 / hits as f64 },
    )
}

/// The 1-minute load average (other processes share the cores; Linux only, else "?").
fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|l| l.split_whitespace().next().map(str::to_string))
        .unwrap_or_else(|| "?".into())
}

fn pool(threads: usize) -> Res<rayon::ThreadPool> {
    Ok(rayon::ThreadPoolBuilder::new().num_threads(threads).build()?)
}

fn rays_part(a: &Args) -> Res<()> {
    let store = Store::open(&a.store)?;
    let t = Instant::now();
    let s = ProxyScene::load(&store, None)?;
    let ours_build = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let em = Embree::build(&s, sys::RTCSceneFlags::NONE, &a.embree_config)?;
    let em_build = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let emr = Embree::build(&s, sys::RTCSceneFlags::ROBUST, &a.embree_config)?;
    let emr_build = t.elapsed().as_secs_f64();
    let sets = make_rays(&s, a);
    let load0 = load();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut threads = vec![1];
    if cores > 1 && !a.incoherent_only {
        threads.push(cores);
    }

    println!(
        "## Rays per second: {} ({} triangles), meshlight vs Embree 3\n",
        a.store.display(),
        s.triangle_count()
    );
    println!(
        "Build (all threads): meshlight load + BVH {ours_build:.2} s (includes reading the store), Embree \
         {em_build:.2} s, Embree robust {emr_build:.2} s. Best of {} runs; Mrays/s counts queries (a \
         first-two-hits query is one ray for both; Embree traces it twice). Ratio = meshlight / Embree, of the \
         bests; paired = the median over the runs of that ratio within each run.\n",
        a.reps
    );
    println!(
        "| rays | query | threads | meshlight Mrays/s | Embree Mrays/s | ratio | paired | Embree robust Mrays/s \
         | ratio | paired | agree (Embree) | agree (robust) | same face | hit rate |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    let cases = [
        (0usize, Query::Closest),
        (1, Query::Closest),
        (2, Query::Any),
        (0, Query::Two),
        (1, Query::Two),
    ];
    for (si, q) in cases {
        if a.incoherent_only && si == 0 {
            continue;
        }
        let set = &sets[si];
        for &th in &threads {
            eprintln!("{} {} on {th} thread(s) ...", set.name, q.name());
            let p = pool(th)?;
            let f_ours = |r: &R| ours(&s, q, r);
            let f_em = |r: &R| em.query(q, set.coherent, r);
            let f_emr = |r: &R| emr.query(q, set.coherent, r);
            let res = p.install(|| time(&set.rays, a.reps, &[&f_ours, &f_em, &f_emr]));
            let [(k_ours, o_ours), (k_em, o_em), (k_emr, o_emr)] = <[_; 3]>::try_from(res).map_err(|_| "engines")?;
            let (r_ours, r_em, r_emr) = (best(&k_ours), best(&k_em), best(&k_emr));
            let (p_em, p_emr) = (paired_ratio(&k_ours, &k_em), paired_ratio(&k_ours, &k_emr));
            let (ag, face) = agreement(q, &o_ours, &o_em);
            let (agr, _) = agreement(q, &o_ours, &o_emr);
            let hit = o_ours.iter().filter(|o| o.a.is_some() || o.any).count() as f64 / set.rays.len() as f64;
            println!(
                "| {} ({}) | {} | {th} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.4}% | {:.4}% | {} \
                 | {:.1}% |",
                set.name,
                set.rays.len(),
                q.name(),
                r_ours / 1e6,
                r_em / 1e6,
                r_ours / r_em,
                p_em,
                r_emr / 1e6,
                r_ours / r_emr,
                p_emr,
                100.0 * ag,
                100.0 * agr,
                if q == Query::Any {
                    "-".to_string()
                } else {
                    format!("{:.4}%", 100.0 * face)
                },
                100.0 * hit
            );
        }
    }
    println!("\nLoad average (1 min) before the table: {load0}, after: {}.\n", load());
    Ok(())
}

/// The figure-1 demo scene's proxy, made as `meshlight demo` makes it (generated, pre-decimated by 0.9).
fn figure1_store(work: &Path) -> Res<PathBuf> {
    use meshlight::generate::{write_scene, Figure1Light, GenOptions, Recipe, DEFAULT_DETAIL};
    use meshlight::job::predecimate;
    let dir = work.join("figure1.store");
    let recipe = Recipe::Figure1 {
        light: Figure1Light::Point,
        detail: DEFAULT_DETAIL,
    };
    write_scene(
        &recipe,
        &dir,
        &GenOptions {
            overwrite: true,
            quiet: true,
        },
    )?;
    predecimate::run(
        &mut Store::open_for_write(&dir)?,
        &predecimate::Options {
            target: predecimate::Target::Reduction(0.9),
            vertex_threshold: predecimate::DEFAULT_VERTEX_THRESHOLD,
            memory_limit: 1 << 30,
            quiet: true,
        },
    )?;
    Ok(dir)
}

fn importance_part(a: &Args) -> Res<()> {
    let (w, h, n) = (800, 600, a.iterations);
    println!("## Importance gathering vs plain path tracing, {w}x{h}, {n} iterations / samples per pixel\n");
    println!(
        "All {} threads; depth 16 for both; the time of `importance::gather` (no masks) over that of \
         `trace::render` on the same proxy.\n",
        rayon::current_num_threads()
    );
    println!("| scene | triangles | lights | render s | importance s | ratio |");
    println!("|---|---:|---:|---:|---:|---:|");
    let mut scenes = vec![("figure 1 (demo proxy)".to_string(), figure1_store(&a.work)?)];
    scenes.push((a.store.display().to_string(), a.store.clone()));
    for (name, dir) in scenes {
        let store = Store::open(&dir)?;
        let s = ProxyScene::load(&store, None)?;
        if s.lights().is_empty() {
            // Without lights next-event estimation has nothing to sample, the render is black and the
            // gathering records no irradiance or shadow: nothing comparable to measure.
            println!("| {name} | {} | 0 | - | - | no lights: skipped |", s.triangle_count());
            continue;
        }
        eprintln!("render {name} ...");
        let t = Instant::now();
        let img = meshlight::trace::render(
            &s,
            &RenderOptions {
                width: w,
                height: h,
                spp: n,
                max_depth: 16,
                ..Default::default()
            },
        );
        let render_s = t.elapsed().as_secs_f64();
        std::hint::black_box(img);
        eprintln!("gather {name} ...");
        let t = Instant::now();
        let imp = meshlight::importance::gather(
            &s,
            &GatherOptions {
                iterations: Iterations::Fixed(n),
                width: w,
                height: h,
                max_depth: 16,
                ..Default::default()
            },
        )?;
        let gather_s = t.elapsed().as_secs_f64();
        std::hint::black_box(imp);
        println!(
            "| {name} | {} | {} | {render_s:.1} | {gather_s:.1} | {:.2} |",
            s.triangle_count(),
            s.lights().len(),
            gather_s / render_s
        );
    }
    println!();
    Ok(())
}

fn main() {
    let run = || -> Res<()> {
        let a = parse_args()?;
        std::fs::create_dir_all(&a.work)?;
        rays_part(&a)?;
        if a.importance {
            importance_part(&a)?;
        }
        Ok(())
    };
    if let Err(e) = run() {
        eprintln!("bench-trace: {e}");
        std::process::exit(1);
    }
}
