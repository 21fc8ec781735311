//! The predecimate stage on real meshes: targets reached, histories that replay to the proxy exactly,
//! small meshes left alone, and the CLI report.

use std::path::Path;

use meshlight::history;
use meshlight::ingest::{import, ImportOptions};
use meshlight::job::predecimate::{self, Options, Target};
use meshlight::mesh::Mesh;
use meshlight::store::Store;

fn data(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

fn opts(target: Target) -> Options {
    Options {
        target,
        vertex_threshold: predecimate::DEFAULT_VERTEX_THRESHOLD,
        memory_limit: 1 << 30,
        quiet: true,
    }
}

#[test]
fn spot_goes_to_a_tenth_and_its_history_replays_to_the_proxy() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("s");
    import(&data("obj-spot.obj"), &dir, &ImportOptions::default()).unwrap();
    let r = predecimate::run(&mut Store::open_for_write(&dir).unwrap(), &opts(Target::Reduction(0.9))).unwrap();
    assert_eq!(r.generation, 1);
    assert_eq!(r.totals.failed, 0);
    let m = &r.meshes[0];
    // Target (1 - 0.9) * 3225 rounded up, unless the seams stop it first.
    assert!(m.stop == "target" || m.stop == "no-legal-collapse", "{}", m.stop);
    if m.stop == "target" {
        // A seam collapse removes a wedge on each side at once, so the count may land one or two below.
        assert!((320..=323).contains(&m.vertices_after), "{m:?}");
    }
    assert!(m.vertices_after <= 400, "{m:?}");

    let s = Store::open(&dir).unwrap();
    let g0 = s.generation(Some(0)).unwrap();
    let g1 = s.generation(Some(1)).unwrap();
    assert_eq!((g1.stage.as_str(), g1.parent), ("predecimate", Some(0)));
    let original = Mesh::read(&s.mesh_reader(&g0.meshes[0]).unwrap()).unwrap();
    let proxy = Mesh::read(&s.mesh_reader(&g1.meshes[0]).unwrap()).unwrap();
    let h = history::read_located(&s.locate(g1.meshes[0].history.as_ref().unwrap()).unwrap()).unwrap();
    let (replayed, _) = h.replay(&original).unwrap();
    assert!(replayed.positions() == proxy.positions(), "replayed positions differ");
    assert!(replayed.triangles() == proxy.triangles(), "replayed triangles differ");
    assert_eq!(replayed.uvs(), proxy.uvs());
    // Every original vertex maps to a proxy vertex; proxy values come back to the originals.
    let values: Vec<f32> = (0..proxy.vertex_count()).map(|i| i as f32).collect();
    let mapped = h.map_to_original(&values).unwrap();
    assert_eq!(mapped.len(), original.vertex_count());
    let survivors = h.survivors();
    for (i, &orig) in survivors.iter().enumerate() {
        assert_eq!(
            mapped[orig as usize], i as f32,
            "a surviving vertex must take its own value"
        );
    }
    // Every proxy vertex is an original vertex with its exact attributes.
    for (i, &orig) in survivors.iter().enumerate() {
        assert_eq!(proxy.positions()[i], original.positions()[orig as usize]);
    }
}

#[test]
fn small_meshes_are_shared_and_a_scene_target_splits_evenly() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("s");
    meshlight::generate::write_scene(
        &meshlight::generate::Recipe::Figure1 {
            light: meshlight::generate::Figure1Light::Area,
            detail: 2,
        },
        &dir,
        &Default::default(),
    )
    .unwrap();
    let s = Store::open(&dir).unwrap();
    let g0 = s.generation(Some(0)).unwrap().clone();
    drop(s);
    let reducible: u64 = g0
        .meshes
        .iter()
        .filter(|e| e.vertex_count > 100)
        .map(|e| e.vertex_count)
        .sum();
    let r = predecimate::run(
        &mut Store::open_for_write(&dir).unwrap(),
        &opts(Target::SceneVertices(reducible / 5)),
    )
    .unwrap();
    assert!((r.reduction - 0.8).abs() < 0.01, "{}", r.reduction);
    let s = Store::open(&dir).unwrap();
    let g1 = s.generation(None).unwrap();
    for (a, b) in g0.meshes.iter().zip(&g1.meshes) {
        if a.vertex_count <= 100 {
            // The area light quad: not reduced, the original file is shared.
            assert_eq!(a.geometry, b.geometry);
            assert!(b.history.is_none());
        } else {
            assert_ne!(a.geometry, b.geometry);
            assert!(
                b.vertex_count * 4 < a.vertex_count,
                "{} -> {}",
                a.vertex_count,
                b.vertex_count
            );
        }
    }
    for e in &g1.meshes {
        s.mesh_reader(e).unwrap().verify().unwrap();
    }
}

#[test]
fn the_cli_reports_per_mesh_and_refuses_a_bad_reduction() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("s");
    import(&data("fandisk.obj"), &dir, &ImportOptions::default()).unwrap();
    let out = crate::cli::meshlight()
        .args(["predecimate", "--json", "--reduction", "0.75"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["meshes"][0]["name"], "fandisk");
    assert_eq!(v["meshes"][0]["vertices_before"], 6475);
    let out = crate::cli::meshlight()
        .args(["predecimate", "--reduction", "1.5"])
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--reduction"));
    // The proxy generation exports like any other.
    let glb = tmp.path().join("proxy.glb");
    let out = crate::cli::meshlight()
        .args(["export", "--generation", "1"])
        .arg(&dir)
        .arg(&glb)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}
