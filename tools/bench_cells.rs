//! Benchmark of a mesh reduced in cells (issue 15, item 4) against the same mesh reduced in memory:
//! meshoptimizer's `simplify` (the `meshopt` crate) asked for the triangle count of the first result,
//! and with `--in-memory` meshlight's own engine at its vertex count (it needs about 560 B a vertex).
//!
//! Usage: `cargo run --release --example bench_cells -- SCENE MESH REDUCED... [--samples N] [--in-memory]`
//! SCENE is the original scene file, MESH the name of its mesh to compare, each REDUCED a scene file
//! holding that mesh reduced (meshlight's output). For each it prints the symmetric Hausdorff distance
//! to the original (mean and max over points sampled on both surfaces, relative to the bounding box
//! diagonal, as `bench_decimate`) and its ratio to meshopt's. `tools/bench_cells.sh` makes the 40M
//! triangle mesh, runs `meshlight run` on it within 512 MiB and calls this.

use std::path::{Path, PathBuf};
use std::time::Instant;

use meshlight::decimate::{self, QuadricPriority};
use meshlight::ingest::{self, ImportOptions};
use meshlight::mesh::Mesh;
use meshlight::store::Store;

#[path = "hausdorff.rs"]
mod hausdorff;
use hausdorff::hausdorff;

fn main() {
    let mut files: Vec<PathBuf> = Vec::new();
    let mut samples = 1_000_000usize;
    let mut in_memory = false;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--samples" => samples = args.next().and_then(|x| x.parse().ok()).expect("--samples N"),
            "--in-memory" => in_memory = true,
            _ => files.push(a.into()),
        }
    }
    if files.len() < 3 {
        eprintln!("usage: bench_cells SCENE MESH REDUCED... [--samples N] [--in-memory]");
        std::process::exit(2);
    }
    let scene = files.remove(0);
    let name = files.remove(0).to_string_lossy().into_owned();
    let t = Instant::now();
    let original = load(&scene, &name).unwrap_or_else(|e| panic!("{}: {e}", scene.display()));
    eprintln!(
        "original: {} vertices, {} triangles ({:.1} s)",
        original.vertex_count(),
        original.triangle_count(),
        t.elapsed().as_secs_f64()
    );
    let (lo, hi) = original.bounds();
    let diag = (0..3).map(|k| ((hi[k] - lo[k]) as f64).powi(2)).sum::<f64>().sqrt();

    let mut rows: Vec<(String, usize, usize, f64, f64)> = Vec::new();
    for f in &files {
        let m = load(f, &name).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        let (mean, max) = hausdorff(&original, m.positions(), m.triangles(), samples);
        rows.push((
            f.display().to_string(),
            m.vertex_count(),
            m.triangle_count(),
            mean / diag,
            max / diag,
        ));
        eprintln!("{}: done", f.display());
    }
    let (vertices, triangles) = (rows[0].1, rows[0].2);

    let t = Instant::now();
    let flat: Vec<u32> = original.triangles().iter().flatten().copied().collect();
    let adapter = meshopt::VertexDataAdapter::new(bytemuck::cast_slice(original.positions()), 12, 0).expect("adapter");
    let mut err = 0.0f32;
    let mo = meshopt::simplify(
        &flat,
        &adapter,
        triangles * 3,
        1.0,
        meshopt::SimplifyOptions::None,
        Some(&mut err),
    );
    drop(flat);
    let mo_seconds = t.elapsed().as_secs_f64();
    let mo_tris: Vec<[u32; 3]> = mo.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    drop(mo);
    let mut seen = vec![false; original.vertex_count()];
    mo_tris.iter().flatten().for_each(|&i| seen[i as usize] = true);
    let mo_vertices = seen.iter().filter(|&&x| x).count();
    drop(seen);
    let (mo_mean, mo_max) = hausdorff(&original, original.positions(), &mo_tris, samples);
    rows.push((
        format!("meshopt in memory ({mo_seconds:.1} s)"),
        mo_vertices,
        mo_tris.len(),
        mo_mean / diag,
        mo_max / diag,
    ));
    drop(mo_tris);

    if in_memory {
        let t = Instant::now();
        let out = decimate::simplify(&original, vertices, &mut QuadricPriority);
        let seconds = t.elapsed().as_secs_f64();
        let (mean, max) = hausdorff(&original, out.mesh.positions(), out.mesh.triangles(), samples);
        rows.push((
            format!("meshlight in memory ({seconds:.1} s)"),
            out.mesh.vertex_count(),
            out.mesh.triangle_count(),
            mean / diag,
            max / diag,
        ));
    }

    println!("| result | vertices | triangles | mean Hausdorff / diagonal | max / diagonal | mean / meshopt's |");
    println!("|---|---|---|---|---|---|");
    for (what, v, t, mean, max) in &rows {
        println!(
            "| {what} | {v} | {t} | {mean:.3e} | {max:.3e} | {:.2}x |",
            mean / (mo_mean / diag)
        );
    }
}

/// The mesh called `name` of a scene file, read through meshlight's importer (a temporary store).
fn load(path: &Path, name: &str) -> Result<Mesh, String> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let store_dir = dir.path().join("store");
    ingest::import(path, &store_dir, &ImportOptions::default()).map_err(|e| e.to_string())?;
    let store = Store::open(&store_dir).map_err(|e| e.to_string())?;
    let i = store
        .scene()
        .meshes
        .iter()
        .position(|m| m.name == name)
        .ok_or_else(|| format!("no mesh '{name}'"))?;
    let g = store.generation(Some(0)).map_err(|e| e.to_string())?;
    let e = g
        .meshes
        .iter()
        .find(|e| e.mesh as usize == i)
        .ok_or_else(|| format!("mesh '{name}' has no entry"))?;
    let r = store.mesh_reader(e).map_err(|e| e.to_string())?;
    let p = r.positions().map_err(|e| e.to_string())?;
    let t = r.triangles().map_err(|e| e.to_string())?;
    Mesh::new(name, p, None, None, t).map_err(|e| e.to_string())
}
