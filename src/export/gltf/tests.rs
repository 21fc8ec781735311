//! Round trips import -> export -> import, and the layout of what the exporter writes.

use std::path::Path;

use crate::export::{export, ExportOptions, ExportReport};
use crate::ingest::gltf::tests::{geometry, import_bytes, Geometry};
use crate::ingest::gltf::testutil::sample_scene;
use crate::ingest::{import, ImportOptions};
use crate::scene::{Material, Mesh, Node, Scene, Transform};
use crate::store::{MeshEntry, MeshStatus, Store};

/// Geometry with every float as its bit pattern, so that comparisons are bit for bit.
#[derive(Debug, PartialEq)]
struct Bits {
    positions: Vec<u32>,
    normals: Vec<u32>,
    uvs: Vec<u32>,
    triangles: Vec<[u32; 3]>,
    primitives: Vec<crate::store::Primitive>,
}

fn bits(g: &Geometry) -> Bits {
    let f = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    Bits {
        positions: f(bytemuck::cast_slice(&g.positions)),
        normals: f(bytemuck::cast_slice(&g.normals)),
        uvs: f(bytemuck::cast_slice(&g.uvs)),
        triangles: g.triangles.clone(),
        primitives: g.primitives.clone(),
    }
}

fn export_to(store: &Store, out: &Path) -> ExportReport {
    export(store, out, &ExportOptions::default()).unwrap()
}

fn reimport(out: &Path) -> Store {
    let name = out.file_name().unwrap().to_string_lossy();
    let dst = out.with_file_name(format!("{name}.reimported"));
    import(out, &dst, &ImportOptions::default()).unwrap();
    Store::open(&dst).unwrap()
}

/// Every mesh's geometry is bit-identical in `a` and `b`.
fn assert_same_geometry(a: &Store, b: &Store) {
    assert_eq!(a.scene().meshes.len(), b.scene().meshes.len());
    for m in 0..a.scene().meshes.len() {
        let (ga, gb) = (geometry(a, m).unwrap(), geometry(b, m).unwrap());
        assert_eq!(bits(&ga), bits(&gb), "mesh {m}");
    }
}

#[test]
fn import_export_import_keeps_the_scene_and_the_geometry_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let (b, rest) = sample_scene();
    let (_, store) = import_bytes(dir.path(), "s.gltf", b.gltf(rest).as_bytes()).unwrap();
    for name in ["out.glb", "out.gltf"] {
        let out = dir.path().join(name);
        let report = export_to(&store, &out);
        assert_eq!(
            (report.meshes, report.instances, report.vertices, report.triangles),
            (2, 3, 7, 3)
        );
        assert!(report.warnings.is_empty(), "{:?}", report.warnings);
        let back = reimport(&out);
        assert_eq!(back.scene(), store.scene(), "{name}");
        assert_same_geometry(&store, &back);
    }
    // The .gltf names its .bin by a relative URI, and both exist.
    assert!(dir.path().join("out.bin").is_file());
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("out.gltf")).unwrap()).unwrap();
    assert_eq!(doc["buffers"][0]["uri"], "out.bin");
    assert_eq!(
        doc["asset"]["generator"],
        format!("meshlight {}", env!("CARGO_PKG_VERSION"))
    );
    let mut used: Vec<&str> = doc["extensionsUsed"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    used.sort();
    assert_eq!(
        used,
        [
            "KHR_lights_punctual",
            "KHR_materials_emissive_strength",
            "KHR_materials_ior",
            "KHR_materials_transmission"
        ]
    );
    // Identity parts of a TRS are left out; the red material has no extensions.
    assert_eq!(doc["nodes"][0].get("rotation"), None);
    assert_eq!(doc["nodes"][0]["translation"], serde_json::json!([1.0, 2.0, 3.0]));
    assert_eq!(doc["materials"][0].get("extensions"), None);
    assert_eq!(doc["accessors"][0]["min"], serde_json::json!([0.0, 0.0, 0.0]));
    assert_eq!(doc["accessors"][0]["max"], serde_json::json!([1.0, 1.0, 0.0]));
}

/// A grid of `n` x `n` vertices in the z = 0 plane with normals and uvs (no primitives).
fn grid(n: u32) -> Geometry {
    let mut positions = Vec::new();
    let mut uvs = Vec::new();
    for y in 0..n {
        for x in 0..n {
            positions.push([x as f32 * 0.1, y as f32 * 0.1, ((x * 7 + y * 3) % 5) as f32 * 0.01]);
            uvs.push([x as f32 / (n - 1) as f32, y as f32 / (n - 1) as f32]);
        }
    }
    let mut triangles = Vec::new();
    for y in 0..n - 1 {
        for x in 0..n - 1 {
            let i = y * n + x;
            triangles.push([i, i + 1, i + n]);
            triangles.push([i + 1, i + n + 1, i + n]);
        }
    }
    Geometry {
        normals: vec![[0.0, 0.0, 1.0]; positions.len()],
        positions,
        uvs,
        triangles,
        primitives: Vec::new(),
    }
}

/// A store made through the store API: a grid of 90000 vertices (u32 indices, several chunks per stream)
/// in three primitives whose boundaries fall inside chunks, a small mesh without normals (u16 indices, odd
/// index count so padding is needed), and a mesh that failed.
fn api_store(dir: &Path) -> Store {
    let scene = Scene {
        meshes: vec![
            Mesh { name: "grid".into() },
            Mesh { name: "small".into() },
            Mesh { name: "failed".into() },
        ],
        nodes: vec![
            Node {
                name: Some("g".into()),
                mesh: Some(0),
                children: vec![1, 2],
                ..Default::default()
            },
            Node {
                mesh: Some(1),
                transform: Transform::Trs {
                    translation: [0.0, -0.0, 1.0],
                    rotation: [0.0, 0.0, 0.0, 1.0],
                    scale: [1.0, 1.0, -1.0],
                },
                ..Default::default()
            },
            Node {
                name: Some("f".into()),
                mesh: Some(2),
                ..Default::default()
            },
        ],
        roots: vec![0],
        materials: vec![
            Material::default(),
            Material {
                name: Some("m1".into()),
                ..Default::default()
            },
        ],
        lights: vec![],
        cameras: vec![],
        ..Default::default()
    };
    let mut store = Store::create(dir, scene, false).unwrap();
    let mut g = store.begin_generation("import", None, "{}").unwrap();
    let grid = grid(300);
    let t = &grid.triangles;
    let mut w = g.mesh_writer(0, "grid").unwrap();
    w.push_positions(&grid.positions).unwrap();
    w.push_normals(&grid.normals).unwrap();
    w.push_uvs(&grid.uvs).unwrap();
    w.begin_primitive(Some(1));
    w.push_triangles(&t[..50_001]).unwrap();
    w.begin_primitive(None);
    w.push_triangles(&t[50_001..120_000]).unwrap();
    w.begin_primitive(Some(0));
    w.push_triangles(&t[120_000..]).unwrap();
    g.add_geometry(0, w).unwrap();
    let mut w = g.mesh_writer(1, "small").unwrap();
    w.push_positions(&[[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]])
        .unwrap();
    w.push_triangles(&[[0, 1, 2]]).unwrap();
    w.begin_primitive(Some(1));
    w.push_triangles(&[[1, 3, 2]]).unwrap();
    g.add_geometry(1, w).unwrap();
    g.add(MeshEntry {
        mesh: 2,
        geometry: None,
        vertex_count: 0,
        triangle_count: 0,
        file_bytes: 0,
        status: MeshStatus::Failed("broken".into()),
        history: None,
        importance: None,
    });
    store.commit(g).unwrap();
    store
}

#[test]
fn a_store_built_through_the_api_round_trips_through_glb_and_gltf() {
    let dir = tempfile::tempdir().unwrap();
    let store = api_store(&dir.path().join("api.store"));
    for name in ["big.glb", "big.gltf"] {
        let out = dir.path().join(name);
        let report = export_to(&store, &out);
        assert_eq!((report.meshes, report.instances), (2, 2));
        assert_eq!(report.warnings.len(), 1, "{:?}", report.warnings);
        assert!(report.warnings[0].contains("no geometry"), "{:?}", report.warnings);
        let back = reimport(&out);
        // The failed mesh is not written; its node stays, without the mesh.
        let mut want = store.scene().clone();
        want.meshes.pop();
        want.nodes[2].mesh = None;
        assert_eq!(back.scene(), &want, "{name}");
        for m in 0..2 {
            let (a, b) = (geometry(&store, m).unwrap(), geometry(&back, m).unwrap());
            assert_eq!(bits(&a), bits(&b), "{name} mesh {m}");
        }
        assert_eq!(geometry(&back, 0).unwrap().primitives.len(), 3);
    }
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("big.gltf")).unwrap()).unwrap();
    let comp = |mesh: usize, prim: usize| {
        let a = doc["meshes"][mesh]["primitives"][prim]["indices"].as_u64().unwrap() as usize;
        doc["accessors"][a]["componentType"].as_u64().unwrap()
    };
    assert_eq!(comp(0, 0), 5125, "grid has over 65535 vertices: u32 indices");
    assert_eq!(comp(1, 1), 5123, "small mesh: u16 indices");
    // -0.0 in a translation is not the identity bit for bit, so it is written.
    assert_eq!(doc["nodes"][1]["translation"], serde_json::json!([0.0, -0.0, 1.0]));
    for v in doc["bufferViews"].as_array().unwrap() {
        assert_eq!(v["byteOffset"].as_u64().unwrap() % 4, 0);
    }
}

#[test]
fn glb_layout_follows_the_spec() {
    let dir = tempfile::tempdir().unwrap();
    let store = api_store(&dir.path().join("api.store"));
    let out = dir.path().join("x.glb");
    export_to(&store, &out);
    let b = std::fs::read(&out).unwrap();
    let u32_at = |i: usize| u32::from_le_bytes(b[i..i + 4].try_into().unwrap()) as usize;
    assert_eq!(&b[0..4], b"glTF");
    assert_eq!(u32_at(4), 2);
    assert_eq!(u32_at(8), b.len());
    let json_len = u32_at(12);
    assert_eq!(&b[16..20], b"JSON");
    assert_eq!(json_len % 4, 0);
    let bin_at = 20 + json_len;
    assert_eq!(&b[bin_at + 4..bin_at + 8], b"BIN\0");
    assert_eq!(bin_at + 8 + u32_at(bin_at), b.len());
    let doc: serde_json::Value = serde_json::from_slice(&b[20..bin_at]).unwrap();
    assert_eq!(
        doc["buffers"][0]["byteLength"].as_u64().unwrap() as usize,
        u32_at(bin_at)
    );
    assert_eq!(doc["buffers"][0].get("uri"), None);
}

#[test]
fn a_glb_over_4_gib_is_refused_with_advice() {
    let e = super::glb_length(Path::new("huge.glb"), 1000, 5 << 30).unwrap_err();
    assert!(matches!(e, crate::Error::Usage(_)), "{e}");
    assert!(e.to_string().contains(".gltf"), "{e}");
    assert_eq!(
        super::glb_length(Path::new("ok.glb"), 100, 40).unwrap(),
        12 + 8 + 100 + 8 + 40
    );
    assert_eq!(super::glb_length(Path::new("ok.glb"), 100, 0).unwrap(), 120);
}

#[test]
fn an_empty_store_exports_and_an_empty_scene_is_refused_on_import() {
    let dir = tempfile::tempdir().unwrap();
    let text = serde_json::json!({"asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}],
                                  "nodes": [{"name": "alone"}]});
    let e = import_bytes(dir.path(), "e.gltf", text.to_string().as_bytes())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("e.gltf") && e.contains("no geometry"), "{e}");
    // A store without geometry (only the library makes one) still exports, without a .bin.
    let scene = Scene {
        nodes: vec![Node {
            name: Some("alone".into()),
            ..Default::default()
        }],
        roots: vec![0],
        ..Default::default()
    };
    let mut store = Store::create(&dir.path().join("empty"), scene, false).unwrap();
    let g = store.begin_generation("import", None, "{}").unwrap();
    store.commit(g).unwrap();
    for name in ["e_out.glb", "e_out.gltf"] {
        let report = export_to(&store, &dir.path().join(name));
        assert_eq!(report.files.len(), 1, "no .bin without geometry");
    }
}

/// Throughput of GLB import against reading the file, on a generated grid. Run with
/// `cargo test --release --lib export::gltf::tests::bench -- --ignored --nocapture`; MESHLIGHT_BENCH_GRID sets
/// the grid side (default 3000: 9M vertices, 18M triangles, ~430 MB).
#[test]
#[ignore]
fn bench_import_throughput() {
    use std::time::Instant;
    let n: u32 = std::env::var("MESHLIGHT_BENCH_GRID")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3000);
    let base = std::env::var("MESHLIGHT_BENCH_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|_| std::env::temp_dir());
    let dir = tempfile::tempdir_in(base).unwrap();
    let src = dir.path().join("grid.store");
    {
        let scene = Scene {
            meshes: vec![Mesh { name: "grid".into() }],
            nodes: vec![Node {
                mesh: Some(0),
                ..Default::default()
            }],
            roots: vec![0],
            ..Default::default()
        };
        let mut store = Store::create(&src, scene, false).unwrap();
        let mut g = store.begin_generation("import", None, "{}").unwrap();
        let mut w = g.mesh_writer(0, "grid").unwrap();
        // Written row by row so the generator itself stays small.
        for y in 0..n {
            let row: Vec<[f32; 3]> = (0..n).map(|x| [x as f32, y as f32, ((x ^ y) % 7) as f32]).collect();
            w.push_positions(&row).unwrap();
            w.push_normals(&vec![[0.0, 0.0, 1.0]; n as usize]).unwrap();
        }
        for y in 0..n - 1 {
            let mut t = Vec::with_capacity(2 * n as usize);
            for x in 0..n - 1 {
                let i = y * n + x;
                t.push([i, i + 1, i + n]);
                t.push([i + 1, i + n + 1, i + n]);
            }
            w.push_triangles(&t).unwrap();
        }
        g.add_geometry(0, w).unwrap();
        store.commit(g).unwrap();
    }
    let store = Store::open(&src).unwrap();
    let out = dir.path().join("grid.glb");
    let t = Instant::now();
    export_to(&store, &out);
    let export_s = t.elapsed().as_secs_f64();
    let len = std::fs::metadata(&out).unwrap().len() as f64 / 1e6;
    let t = Instant::now();
    let status = std::process::Command::new("sh")
        .arg("-c")
        .arg(format!("cat '{}' > /dev/null", out.display()))
        .status()
        .unwrap();
    assert!(status.success());
    let cat_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let report = import(&out, &dir.path().join("back.store"), &ImportOptions::default()).unwrap();
    let import_s = t.elapsed().as_secs_f64();
    println!(
        "GLB {len:.0} MB ({} vertices, {} triangles): export {export_s:.2} s ({:.0} MB/s), cat {cat_s:.2} s \
         ({:.0} MB/s), import {import_s:.2} s ({:.0} MB/s)",
        report.vertices,
        report.triangles,
        len / export_s,
        len / cat_s,
        len / import_s
    );
}
