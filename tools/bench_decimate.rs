//! Benchmark of meshlight's decimation engine against meshoptimizer's `simplify` (the `meshopt` crate).
//!
//! For every mesh and reduction (fraction of vertices removed) it reports, on one thread:
//! - CPU time (best of 3, `--repeat`) of `meshlight::decimate::simplify` plus writing the history file, and of
//!   `meshopt::simplify` asked for the same number of triangles as ours produced (meshopt targets
//!   indices, not vertices);
//! - the symmetric Hausdorff distance between original and result, mean and max, relative to the
//!   bounding-box diagonal, estimated from points sampled uniformly by area on both surfaces (plus the
//!   original's vertices), with nearest-point queries through a uniform grid of triangles;
//! - the peak resident memory our run added (Linux: VmHWM after resetting it through
//!   /proc/self/clear_refs, minus VmRSS before);
//!
//! and then, in a second table, the wall time of all those jobs as one batch on 1 thread and on all
//! threads (a rayon pool; each job is single-threaded, the jobs run concurrently), per engine.
//!
//! Usage: `cargo run --release --example bench_decimate -- [--sphere] [--ours-only] [--importance] [--samples N] [--repeat N] [--reductions 0.9,0.99]
//! [--min-cos C] [--border-weight W] MESH.obj|ply ...`
//! Meshes are read with meshlight's own importer into a temporary store. `--sphere` adds a generated
//! noisy sphere of about two million triangles. `--importance` adds per row the engine time with
//! `ImportancePriority` over a smooth importance (the ring path) next to the quadric time. `tools/bench_decimate.sh` fetches the Stanford dragon
//! and runs the whole table.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use meshlight::decimate::{self, ImportancePriority, QuadricPriority};
use meshlight::history;
use meshlight::ingest::{self, ImportOptions};
use meshlight::mesh::Mesh;
use meshlight::store::Store;

#[path = "hausdorff.rs"]
mod hausdorff;
use hausdorff::hausdorff;

fn main() {
    let mut files: Vec<PathBuf> = Vec::new();
    let mut sphere = false;
    let mut ours_only = false;
    let mut importance = false;
    let mut samples = 200_000usize;
    let mut repeat = 3usize;
    let mut reductions = vec![0.9, 0.99];
    let mut opts = decimate::Options::default();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--sphere" => sphere = true,
            "--ours-only" => ours_only = true,
            "--importance" => importance = true,
            "--min-cos" => {
                opts.min_normal_cos = args.next().and_then(|s| s.parse().ok()).unwrap_or(opts.min_normal_cos)
            }
            "--mean-error" => opts.mean_error = true,
            "--border-weight" => {
                opts.border_weight = args.next().and_then(|s| s.parse().ok()).unwrap_or(opts.border_weight)
            }
            "--repeat" => repeat = args.next().and_then(|s| s.parse().ok()).unwrap_or(repeat).max(1),
            "--samples" => samples = args.next().and_then(|s| s.parse().ok()).unwrap_or(samples),
            "--reductions" => {
                reductions = args
                    .next()
                    .map(|s| s.split(',').filter_map(|x| x.parse().ok()).collect())
                    .unwrap_or(reductions)
            }
            _ => files.push(PathBuf::from(a)),
        }
    }
    let mut meshes: Vec<(String, Mesh)> = Vec::new();
    for f in &files {
        match load(f) {
            Ok(m) => meshes.push((f.file_name().unwrap_or_default().to_string_lossy().into_owned(), m)),
            Err(e) => eprintln!("skipping {}: {e}", f.display()),
        }
    }
    if sphere {
        meshes.push(("noisy-sphere (generated)".into(), noisy_sphere(408)));
    }
    println!(
        "| mesh | V | T | reduction | ours ms | meshopt ms | speed ours/meshopt | ours V / T | meshopt V / T | \
         Hausdorff mean ours | meshopt | Hausdorff max ours | meshopt | our peak MiB |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let tmp = std::env::temp_dir().join(format!("bench_decimate_{}", std::process::id()));
    let _ = std::fs::create_dir_all(&tmp);
    for (name, m) in &meshes {
        let (lo, hi) = m.bounds();
        let diag = ((hi[0] - lo[0]).powi(2) + (hi[1] - lo[1]).powi(2) + (hi[2] - lo[2]).powi(2)).sqrt() as f64;
        for &r in &reductions {
            let target = ((1.0 - r) * m.vertex_count() as f64).round() as usize;
            // Best of `REPEAT` runs of CPU time (the machine may be shared; CPU time of this thread is
            // what a single-threaded comparison needs).
            let (mut ours, mut engine, mut wall, mut peak) = (f64::INFINITY, f64::INFINITY, f64::INFINITY, 0.0f64);
            let mut s = None;
            let mut hist_bytes = 0;
            for rep in 0..repeat {
                drop(s.take());
                // Each history goes to a new file, as in the store (rewriting one path made every
                // repetition pay the file system's truncation of the last one, 0.2-0.5 ms here).
                let hist = tmp.join(format!("h{rep}.hist"));
                let rss0 = status_kib("VmRSS");
                reset_peak();
                let (w0, c0) = (Instant::now(), cpu_s());
                let out = decimate::simplify_with(m, target, &mut QuadricPriority, &opts);
                let c1 = cpu_s();
                hist_bytes = history::write(&hist, &out.history).expect("history write");
                let c2 = cpu_s();
                let _ = std::fs::remove_file(&hist);
                wall = wall.min(w0.elapsed().as_secs_f64());
                engine = engine.min(c1 - c0);
                ours = ours.min(c2 - c0);
                peak = peak.max(status_kib("VmHWM").saturating_sub(rss0) as f64 / 1024.0);
                s = Some(out);
            }
            let Some(s) = s else { continue };
            if importance {
                let (imp, imp_digest) = importance_ms(m, target, &opts);
                println!(
                    "| {name} | {:.0}% | importance (D = 1 + x^2) engine {:.1} ms vs quadric {:.1} ms: {:.2}x | digest {imp_digest:016x} |",
                    r * 100.0,
                    imp,
                    engine * 1e3,
                    imp / (engine * 1e3)
                );
            }
            if ours_only {
                println!(
                    "| {name} | {:.0}% | ours {:.1} ms (engine {:.1}) | {} V / {} T | digest {:016x} |",
                    r * 100.0,
                    ours * 1e3,
                    engine * 1e3,
                    s.mesh.vertex_count(),
                    s.mesh.triangle_count(),
                    digest(&s)
                );
                continue;
            }

            let flat: Vec<u32> = m.triangles().iter().flatten().copied().collect();
            let bytes: &[u8] = bytemuck::cast_slice(m.positions());
            let adapter = meshopt::VertexDataAdapter::new(bytes, 12, 0).expect("adapter");
            let mut err = 0.0f32;
            let mut theirs = f64::INFINITY;
            let mut mo = Vec::new();
            for _ in 0..repeat {
                let c0 = cpu_s();
                mo = meshopt::simplify(
                    &flat,
                    &adapter,
                    s.mesh.triangle_count() * 3,
                    1.0,
                    meshopt::SimplifyOptions::None,
                    Some(&mut err),
                );
                theirs = theirs.min(cpu_s() - c0);
            }
            let mo_tris: Vec<[u32; 3]> = mo.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
            let mo_verts = {
                let mut seen = vec![false; m.vertex_count()];
                mo.iter().for_each(|&i| seen[i as usize] = true);
                seen.iter().filter(|&&x| x).count()
            };

            let (ours_mean, ours_max) = hausdorff(m, s.mesh.positions(), s.mesh.triangles(), samples);
            let (mo_mean, mo_max) = hausdorff(m, m.positions(), &mo_tris, samples);
            println!(
                "| {name} | {} | {} | {:.0}% | {:.1} | {:.1} | {:.2}x | {} / {} | {} / {} | {:.2e} | {:.2e} | {:.2e} | {:.2e} | {:.1} |",
                m.vertex_count(),
                m.triangle_count(),
                r * 100.0,
                ours * 1e3,
                theirs * 1e3,
                theirs / ours,
                s.mesh.vertex_count(),
                s.mesh.triangle_count(),
                mo_verts,
                mo_tris.len(),
                ours_mean / diag,
                mo_mean / diag,
                ours_max / diag,
                mo_max / diag,
                peak,
            );
            eprintln!(
                "  {name} {:.0}%: engine {:.1} ms, history write {:.1} ms (CPU), ours wall {:.1} ms; {:?}, history {} bytes ({:.2} B/pair), meshopt error {err:.2e}",
                r * 100.0,
                engine * 1e3,
                (ours - engine) * 1e3,
                wall * 1e3,
                s.report.stop,
                hist_bytes,
                hist_bytes as f64 / s.history.len().max(1) as f64
            );
        }
    }
    let _ = std::fs::remove_dir_all(&tmp);
    if !ours_only {
        threads_table(&meshes, &reductions, &opts, repeat);
    }
}

/// One thread and all threads in one run: every (mesh, reduction) job of the table as one batch on a
/// rayon pool of 1 and of all cores, for each engine; wall time of the whole batch (best of `repeat`,
/// the engines taking turns), and the ratio. Each job is one single-threaded call of either engine
/// (neither parallelises one mesh), so the all-threads rows measure throughput when a machine reduces
/// many meshes at once, memory bandwidth and shared caches included. meshopt is asked for the triangle
/// count our run produced, as in the main table; our time includes the history write.
fn threads_table(meshes: &[(String, Mesh)], reductions: &[f64], opts: &decimate::Options, repeat: usize) {
    use rayon::prelude::*;
    struct Job<'a> {
        mesh: &'a Mesh,
        target: usize,
        flat: Vec<u32>,
        index_target: usize,
    }
    let tmp = std::env::temp_dir().join(format!("bench_decimate_mt_{}", std::process::id()));
    let _ = std::fs::create_dir_all(&tmp);
    let mut jobs = Vec::new();
    for (_, m) in meshes {
        for &r in reductions {
            let target = ((1.0 - r) * m.vertex_count() as f64).round() as usize;
            let tris = decimate::simplify_with(m, target, &mut QuadricPriority, opts)
                .mesh
                .triangle_count();
            jobs.push(Job {
                mesh: m,
                target,
                flat: m.triangles().iter().flatten().copied().collect(),
                index_target: tris * 3,
            });
        }
    }
    // New files each round (as in the store), removed between rounds.
    let round = std::sync::atomic::AtomicUsize::new(0);
    let ours = |(i, j): (usize, &Job)| {
        let out = decimate::simplify_with(j.mesh, j.target, &mut QuadricPriority, opts);
        let r = round.load(std::sync::atomic::Ordering::Relaxed);
        history::write(&tmp.join(format!("r{r}-h{i}.hist")), &out.history).expect("history write");
    };
    let theirs = |(_, j): (usize, &Job)| {
        let bytes: &[u8] = bytemuck::cast_slice(j.mesh.positions());
        let adapter = meshopt::VertexDataAdapter::new(bytes, 12, 0).expect("adapter");
        let out = meshopt::simplify(
            &j.flat,
            &adapter,
            j.index_target,
            1.0,
            meshopt::SimplifyOptions::None,
            None,
        );
        std::hint::black_box(out);
    };
    let all = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!();
    println!("| threads | jobs | ours batch wall ms | meshopt batch wall ms | speed ours/meshopt |");
    println!("|---|---|---|---|---|");
    let mut counts = vec![1];
    if all > 1 {
        counts.push(all);
    }
    for &n in &counts {
        let Ok(pool) = rayon::ThreadPoolBuilder::new().num_threads(n).build() else {
            continue;
        };
        let (mut best_ours, mut best_theirs) = (f64::INFINITY, f64::INFINITY);
        for _ in 0..repeat {
            let t = Instant::now();
            pool.install(|| jobs.par_iter().enumerate().for_each(ours));
            best_ours = best_ours.min(t.elapsed().as_secs_f64());
            let r = round.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            for i in 0..jobs.len() {
                let _ = std::fs::remove_file(tmp.join(format!("r{r}-h{i}.hist")));
            }
            let t = Instant::now();
            pool.install(|| jobs.par_iter().enumerate().for_each(theirs));
            best_theirs = best_theirs.min(t.elapsed().as_secs_f64());
        }
        println!(
            "| {n} | {} | {:.1} | {:.1} | {:.2}x |",
            jobs.len(),
            best_ours * 1e3,
            best_theirs * 1e3,
            best_theirs / best_ours
        );
    }
    let _ = std::fs::remove_dir_all(&tmp);
}

/// Best-of-`REPEAT` CPU time (ms) and result digest of the engine with [`ImportancePriority`] over a smooth importance,
/// `D = 1 + x^2` with `x` the position across the bounding box scaled to [-1, 1] (the ring path of the
/// engine, [`decimate::Priority::uses_ring`]).
fn importance_ms(m: &Mesh, target: usize, opts: &decimate::Options) -> (f64, u64) {
    let (lo, hi) = m.bounds();
    let (c, h) = (0.5 * (lo[0] + hi[0]) as f64, (0.5 * (hi[0] - lo[0]) as f64).max(1e-30));
    let d: Vec<f64> = m
        .positions()
        .iter()
        .map(|p| 1.0 + ((p[0] as f64 - c) / h).powi(2))
        .collect();
    let topo = meshlight::mesh::Topology::of(m);
    let reps: Vec<u32> = (0..m.vertex_count() as u32)
        .filter(|&v| topo.remap[v as usize] == v)
        .collect();
    let (mut best, mut h) = (f64::INFINITY, 0);
    for _ in 0..REPEAT {
        let mut p = ImportancePriority::new(d.clone(), &reps, 1e-3);
        let c0 = cpu_s();
        let out = decimate::simplify_with(m, target, &mut p, opts);
        best = best.min(cpu_s() - c0);
        h = digest(&out);
    }
    (best * 1e3, h)
}

/// Read a mesh file through meshlight's importer (a temporary store); all meshes of the file are
/// concatenated into one.
fn load(path: &Path) -> Result<Mesh, String> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let store_dir = dir.path().join("store");
    ingest::import(path, &store_dir, &ImportOptions::default()).map_err(|e| e.to_string())?;
    let store = Store::open(&store_dir).map_err(|e| e.to_string())?;
    let g = store.generation(Some(0)).map_err(|e| e.to_string())?;
    let (mut p, mut t) = (Vec::new(), Vec::new());
    for entry in &g.meshes {
        if entry.geometry.is_none() {
            continue;
        }
        let r = store.mesh_reader(entry).map_err(|e| e.to_string())?;
        let base = p.len() as u32;
        p.extend(r.positions().map_err(|e| e.to_string())?);
        t.extend(
            r.triangles()
                .map_err(|e| e.to_string())?
                .into_iter()
                .map(|x| [x[0] + base, x[1] + base, x[2] + base]),
        );
    }
    let name = path.display().to_string();
    Mesh::new(&name, p, None, None, t).map_err(|e| e.to_string())
}

/// A cube subdivided `n` x `n` per face, welded, projected to a sphere with a bumpy, noisy radius:
/// 6 n^2 + 2 vertices and 12 n^2 triangles (n = 408: 2.0 M triangles).
fn noisy_sphere(n: i32) -> Mesh {
    let mut index: HashMap<(i32, i32, i32), u32> = HashMap::new();
    let mut p: Vec<[f32; 3]> = Vec::new();
    let mut t: Vec<[u32; 3]> = Vec::new();
    let mut rng = 0x9E37_79B9_7F4A_7C15u64;
    let mut id = |c: (i32, i32, i32), p: &mut Vec<[f32; 3]>| -> u32 {
        *index.entry(c).or_insert_with(|| {
            let v = [
                c.0 as f64 / n as f64 * 2.0 - 1.0,
                c.1 as f64 / n as f64 * 2.0 - 1.0,
                c.2 as f64 / n as f64 * 2.0 - 1.0,
            ];
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            let u = [v[0] / l, v[1] / l, v[2] / l];
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            let jitter = ((rng >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.002;
            let bumps = 0.05 * (7.0 * u[0]).sin() * (5.0 * u[1]).cos() * (3.0 * u[2] + 1.0).sin()
                + 0.02 * (23.0 * u[0] + 11.0 * u[2]).sin();
            let r = 1.0 + bumps + jitter;
            p.push([(u[0] * r) as f32, (u[1] * r) as f32, (u[2] * r) as f32]);
            (p.len() - 1) as u32
        })
    };
    // Each face: axis `a` fixed at 0 or n, the other two (u, v) run over the grid; the orientation is
    // fixed per face so normals point outwards.
    for axis in 0..3 {
        for side in [0, n] {
            for i in 0..n {
                for j in 0..n {
                    let c = |di: i32, dj: i32| -> (i32, i32, i32) {
                        let (u, v) = (i + di, j + dj);
                        match axis {
                            0 => (side, u, v),
                            1 => (v, side, u),
                            _ => (u, v, side),
                        }
                    };
                    let q = [
                        id(c(0, 0), &mut p),
                        id(c(1, 0), &mut p),
                        id(c(1, 1), &mut p),
                        id(c(0, 1), &mut p),
                    ];
                    if side == n {
                        t.push([q[0], q[1], q[2]]);
                        t.push([q[0], q[2], q[3]]);
                    } else {
                        t.push([q[0], q[2], q[1]]);
                        t.push([q[0], q[3], q[2]]);
                    }
                }
            }
        }
    }
    Mesh::new("noisy-sphere", p, None, None, t).expect("generated sphere is valid")
}

const REPEAT: usize = 3;

/// FNV-1a over the result's triangles and history pairs: equal digests mean the same collapses (for
/// checking that a speed change kept the result).
fn digest(s: &decimate::Simplified) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut eat = |x: u32| {
        for b in x.to_le_bytes() {
            h = (h ^ b as u64).wrapping_mul(0x100_0000_01b3);
        }
    };
    s.mesh.triangles().iter().flatten().for_each(|&i| eat(i));
    s.history.pairs().for_each(|(a, b)| {
        eat(a);
        eat(b)
    });
    h
}

/// CPU time of this thread in seconds.
fn cpu_s() -> f64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec through a valid pointer; no other memory is touched.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    if rc != 0 {
        return 0.0;
    }
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

fn status_kib(field: &str) -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(field))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|x| x.parse().ok()))
        })
        .unwrap_or(0)
}

fn reset_peak() {
    // "5" resets the peak resident set size (VmHWM) to the current one (Linux 4.0+).
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}
