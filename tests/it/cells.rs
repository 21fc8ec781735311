//! A mesh larger than the memory limit goes through `run` in spatial cells (issue 15, item 4): it was
//! refused before ("needs N bytes"). Its results are whole (no crack along a cut), at their budgets, and
//! their histories replay them from the originals, as a mesh reduced in memory.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use meshlight::generate::{write_scene, GenOptions, Recipe};
use meshlight::mesh::Mesh;
use meshlight::store::Store;

use super::cli::meshlight;

/// A scene of one noisy sphere of about `vertices` vertices (a uv sphere: one seam, one vertex a pole)
/// and a floor, as GLB in `dir`.
fn blob_scene(dir: &Path, vertices: u64) -> PathBuf {
    let staging = dir.join("gen.store");
    write_scene(
        &Recipe::Many {
            target_bytes: vertices * 50,
            seed: 3,
            mesh_vertices: vertices,
        },
        &staging,
        &GenOptions {
            overwrite: true,
            quiet: true,
        },
    )
    .unwrap();
    super::job::glb_of(&staging, dir)
}

/// Faces per edge of `m` with its vertices welded by position.
fn edge_faces(m: &Mesh) -> HashMap<(u32, u32), u32> {
    let mut first: HashMap<[u32; 3], u32> = HashMap::new();
    let weld: Vec<u32> = m
        .positions()
        .iter()
        .enumerate()
        .map(|(i, p)| *first.entry(p.map(f32::to_bits)).or_insert(i as u32))
        .collect();
    let mut e = HashMap::new();
    for t in m.triangles() {
        for c in 0..3 {
            let (a, b) = (weld[t[c] as usize], weld[t[(c + 1) % 3] as usize]);
            *e.entry((a.min(b), a.max(b))).or_insert(0) += 1;
        }
    }
    e
}

fn run(scene: &Path, dir: &Path, name: &str, limit: &str, threads: &str) -> (serde_json::Value, PathBuf) {
    let job = dir.join(format!("job-{name}"));
    let o = meshlight()
        .args(["--json", "--threads", threads, "--memory-limit", limit, "run"])
        .arg(scene)
        .arg(dir.join(format!("{name}.glb")))
        .arg("--job")
        .arg(&job)
        .args(["--iterations", "2", "--width", "32", "--height", "24", "--quiet"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    (serde_json::from_slice(&o.stdout).unwrap(), job.join("store"))
}

/// The mesh `name` of generation `g` (the latest when none), and its history's replay from the original.
fn mesh_and_replay(store: &Path, g: Option<u32>, name: &str) -> (Mesh, Mesh) {
    let s = Store::open(store).unwrap();
    let i = s.scene().meshes.iter().position(|m| m.name == name).unwrap();
    let gen = s.generation(g).unwrap();
    let e = gen.meshes.iter().find(|e| e.mesh as usize == i).unwrap();
    let m = Mesh::read(&s.mesh_reader(e).unwrap()).unwrap();
    let original = s
        .generation(Some(0))
        .unwrap()
        .meshes
        .iter()
        .find(|e| e.mesh as usize == i)
        .unwrap();
    let original = Mesh::read(&s.mesh_reader(original).unwrap()).unwrap();
    let h = meshlight::history::read_located(&s.locate(e.history.as_ref().unwrap()).unwrap()).unwrap();
    (m, h.replay(&original).unwrap().0)
}

#[test]
fn a_mesh_over_the_memory_limit_is_reduced_in_cells_whole_at_its_budget() {
    let _serial = super::job::serial();
    let d = tempfile::tempdir().unwrap();
    let scene = blob_scene(d.path(), 60_000);
    // 60k vertices need about 34 MB to be decimated whole; in cells they fit 20 MiB.
    let (cells, store) = run(&scene, d.path(), "cells", "20MiB", "2");
    let (whole, whole_store) = run(&scene, d.path(), "whole", "1GiB", "2");
    // The cells do not depend on the thread count: the same bytes out.
    run(&scene, d.path(), "cells-1", "20MiB", "1");
    assert!(std::fs::read(d.path().join("cells.glb")).unwrap() == std::fs::read(d.path().join("cells-1.glb")).unwrap());
    let blob = |r: &serde_json::Value, stage: &str| {
        r[stage]["meshes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|m| m["name"] == "blob-000000")
            .unwrap()
            .clone()
    };
    for stage in ["predecimate", "reduce"] {
        let (c, w) = (blob(&cells, stage), blob(&whole, stage));
        let passes = c["cells"]
            .as_array()
            .unwrap_or_else(|| panic!("{stage}: not in cells: {c}"));
        assert!(passes.len() == 2 && passes[0].as_u64().unwrap() >= 4, "{stage}: {c}");
        assert!(w.get("cells").is_none(), "{stage}: {w}");
        // At the budget the mesh got (the budgets depend on the importance, which the proxies decide).
        assert_eq!(c["vertices_after"], c["budget"], "{stage}: {c}");
        assert_eq!(c["stop"], "target", "{stage}: {c}");
    }
    // The proxies are the same size, so the importance and the budgets are alike.
    assert_eq!(
        blob(&cells, "predecimate")["vertices_after"],
        blob(&whole, "predecimate")["vertices_after"]
    );

    for (store, g) in [(&store, Some(1)), (&store, None), (&whole_store, None)] {
        let (m, replayed) = mesh_and_replay(store, g, "blob-000000");
        assert_eq!(m.positions(), replayed.positions(), "{g:?}");
        assert_eq!(m.triangles(), replayed.triangles(), "{g:?}");
        let edges = edge_faces(&m);
        let open = edges.values().filter(|&&n| n != 2).count();
        assert_eq!(
            open,
            0,
            "{g:?}: {open} of {} edges are not between two faces",
            edges.len()
        );
    }
    let o = meshlight().arg("info").arg(&store).arg("--verify").output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // No scratch folder stays behind.
    let stray: Vec<_> = walk(&store)
        .into_iter()
        .filter(|p| p.to_string_lossy().contains(".cells"))
        .collect();
    assert!(stray.is_empty(), "{stray:?}");
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        }
        out.push(p);
    }
    out
}
