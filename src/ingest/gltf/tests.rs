//! Tests of the glTF importer on tiny hand-made files with exact expected results.

use std::path::Path;

use serde_json::json;

use super::testutil::{f32_bytes, sample_scene, Builder, F32, U16, U8};
use crate::error::{Error, Result};
use crate::ingest::{import, ImportOptions, ImportReport};
use crate::scene::{AlphaMode, Camera, Light, LightKind, Material, Mesh, Node, Projection, Scene, Transform};
use crate::store::{Primitive, Store};

/// The geometry of one mesh, read back whole.
#[derive(Debug, PartialEq)]
pub(crate) struct Geometry {
    pub positions: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    pub uvs: Vec<[f32; 2]>,
    pub triangles: Vec<[u32; 3]>,
    pub primitives: Vec<Primitive>,
}

pub(crate) fn geometry(store: &Store, mesh: usize) -> Option<Geometry> {
    let g = store.generation(None).unwrap();
    let entry = &g.meshes[mesh];
    entry.geometry.as_ref()?;
    let r = store.mesh_reader(entry).unwrap();
    Some(Geometry {
        positions: r.positions().unwrap(),
        normals: r.normals().unwrap(),
        uvs: r.uvs().unwrap(),
        triangles: r.triangles().unwrap(),
        primitives: r.meta().primitives.clone(),
    })
}

/// Write `bytes` to `dir/name`, import it into `dir/name.store`.
pub(crate) fn import_bytes(dir: &Path, name: &str, bytes: &[u8]) -> Result<(ImportReport, Store)> {
    let src = dir.join(name);
    std::fs::write(&src, bytes).unwrap();
    let store_dir = dir.join(format!("{name}.store"));
    let opts = ImportOptions {
        force: true,
        ..Default::default()
    };
    let report = import(&src, &store_dir, &opts)?;
    Ok((report, Store::open(&store_dir)?))
}

fn prim(material: Option<u32>, first: u64, count: u64) -> Primitive {
    Primitive {
        material,
        first_triangle: first,
        triangle_count: count,
    }
}

fn trs(translation: [f32; 3], rotation: [f32; 4], scale: [f32; 3]) -> Transform {
    Transform::Trs {
        translation,
        rotation,
        scale,
    }
}

/// The scene graph that [`sample_scene`] describes.
pub(crate) fn expected_sample_scene() -> Scene {
    let node = |name: Option<&str>, transform| Node {
        name: name.map(String::from),
        transform,
        ..Default::default()
    };
    let mut nodes = vec![
        node(Some("root"), trs([1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0], [1.0; 3])),
        node(
            Some("quad A"),
            Transform::Matrix([
                1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 5.0, 0.0, 0.0, 1.0,
            ]),
        ),
        node(None, trs([0.0; 3], [0.0, 0.70710677, 0.0, 0.70710677], [2.0; 3])),
        node(Some("cam"), trs([0.0, 0.0, 10.0], [0.0, 0.0, 0.0, 1.0], [1.0; 3])),
        node(Some("lamp"), Transform::IDENTITY),
        node(Some("sun"), Transform::IDENTITY),
    ];
    nodes[0].children = vec![1, 2, 3, 4];
    nodes[1].mesh = Some(0);
    nodes[2].mesh = Some(0);
    nodes[3].camera = Some(0);
    nodes[4].mesh = Some(1);
    nodes[4].light = Some(0);
    nodes[4].children = vec![5];
    nodes[5].camera = Some(1);
    nodes[5].light = Some(1);
    Scene {
        meshes: vec![Mesh { name: "quad".into() }, Mesh { name: "mesh1".into() }],
        nodes,
        roots: vec![0],
        materials: vec![
            Material {
                name: Some("red".into()),
                base_color: [0.8, 0.1, 0.1, 1.0],
                metallic: 0.0,
                roughness: 0.5,
                double_sided: true,
                ..Default::default()
            },
            Material {
                name: Some("glass".into()),
                emissive: [1.0, 0.5, 0.25],
                emissive_strength: 4.0,
                transmission: 0.9,
                ior: 1.45,
                alpha_mode: AlphaMode::Mask,
                alpha_cutoff: Some(0.3),
                ..Default::default()
            },
        ],
        lights: vec![
            Light {
                name: Some("spot".into()),
                color: [1.0, 0.9, 0.8],
                intensity: 50.0,
                range: Some(20.0),
                kind: LightKind::Spot {
                    inner_cone_angle: 0.2,
                    outer_cone_angle: 0.6,
                },
            },
            Light {
                name: None,
                color: [1.0; 3],
                intensity: 3.0,
                range: None,
                kind: LightKind::Directional,
            },
        ],
        cameras: vec![
            Camera {
                name: Some("persp".into()),
                projection: Projection::Perspective {
                    yfov: 0.8,
                    aspect_ratio: Some(1.5),
                    znear: 0.1,
                    zfar: Some(100.0),
                },
            },
            Camera {
                name: None,
                projection: Projection::Orthographic {
                    xmag: 2.0,
                    ymag: 1.0,
                    znear: 0.01,
                    zfar: 50.0,
                },
            },
        ],
        ..Default::default()
    }
}

pub(crate) fn expected_sample_geometry() -> [Geometry; 2] {
    [
        Geometry {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
            normals: vec![[0.0, 0.0, 1.0]; 4],
            uvs: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            primitives: vec![prim(Some(0), 0, 1), prim(Some(1), 1, 1)],
        },
        Geometry {
            positions: vec![[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [0.0, 3.0, 1.5]],
            normals: vec![],
            uvs: vec![],
            triangles: vec![[2, 1, 0]],
            primitives: vec![prim(None, 0, 1)],
        },
    ]
}

#[test]
fn imports_scene_graph_materials_lights_cameras_and_geometry() {
    let dir = tempfile::tempdir().unwrap();
    let (b, rest) = sample_scene();
    let (report, store) = import_bytes(dir.path(), "s.gltf", b.gltf(rest).as_bytes()).unwrap();
    assert_eq!(store.scene(), &expected_sample_scene());
    let [g0, g1] = expected_sample_geometry();
    assert_eq!(geometry(&store, 0).unwrap(), g0);
    assert_eq!(geometry(&store, 1).unwrap(), g1);
    assert_eq!((report.meshes, report.vertices, report.triangles), (2, 7, 3));
    assert!(report.warnings.is_empty(), "{:?}", report.warnings);
    assert!(report.failed_meshes.is_empty());
    // The quad is instanced twice, under the root's translation.
    let inst = store.scene().mesh_instances();
    assert_eq!(inst.iter().filter(|i| i.1 == 0).count(), 2);
    assert_eq!(inst[0].2.w_axis.truncate(), glam::Vec3::new(6.0, 2.0, 3.0));
}

#[test]
fn the_fixture_in_tests_data_is_the_sample_scene() {
    // tests/data/gltf-instanced.gltf is `sample_scene` written out, for tests outside this module.
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/gltf-instanced.gltf");
    let dir = tempfile::tempdir().unwrap();
    let (_, store) = import_bytes(dir.path(), "fixture.gltf", &std::fs::read(src).unwrap()).unwrap();
    assert_eq!(store.scene(), &expected_sample_scene());
    let [g0, g1] = expected_sample_geometry();
    assert_eq!(geometry(&store, 0).unwrap(), g0);
    assert_eq!(geometry(&store, 1).unwrap(), g1);
}

#[test]
fn glb_imports_the_same_as_gltf() {
    let dir = tempfile::tempdir().unwrap();
    let (b, rest) = sample_scene();
    let (_, store) = import_bytes(dir.path(), "s.glb", &b.glb(rest)).unwrap();
    assert_eq!(store.scene(), &expected_sample_scene());
    let [g0, g1] = expected_sample_geometry();
    assert_eq!(geometry(&store, 0).unwrap(), g0);
    assert_eq!(geometry(&store, 1).unwrap(), g1);
}

fn one_mesh(b: &Builder, prims: serde_json::Value) -> String {
    b.gltf(json!({"nodes": [{"mesh": 0}], "meshes": [{"name": "m", "primitives": prims}]}))
}

#[test]
fn strips_and_fans_are_triangulated_as_the_spec_says() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = Builder::new();
    let p: Vec<[f32; 3]> = (0..5).map(|i| [i as f32, (i % 2) as f32, 0.0]).collect();
    let pos = b.positions(&p);
    let fan = b.indices_u16(&[4, 0, 1, 2]);
    let text = one_mesh(
        &b,
        json!([
            {"attributes": {"POSITION": pos}, "mode": 5},
            {"attributes": {"POSITION": pos}, "mode": 6, "indices": fan}
        ]),
    );
    let (_, store) = import_bytes(dir.path(), "strip.gltf", text.as_bytes()).unwrap();
    let g = geometry(&store, 0).unwrap();
    assert_eq!(g.positions, p, "a shared POSITION accessor is written once");
    assert_eq!(g.triangles, vec![[0, 1, 2], [1, 3, 2], [2, 3, 4], [0, 1, 4], [1, 2, 4]]);
    assert_eq!(g.primitives, vec![prim(None, 0, 3), prim(None, 3, 2)]);
}

#[test]
fn topology_state_carries_across_pieces() {
    // Long enough that the index stream is read in several pieces (65536 each), which split triangles.
    let dir = tempfile::tempdir().unwrap();
    let mut b = Builder::new();
    let n = 70_001u32;
    let p: Vec<[f32; 3]> = (0..n).map(|i| [i as f32, (i % 2) as f32, (i % 3) as f32]).collect();
    let pos = b.positions(&p);
    let list: Vec<u32> = (0..n - 2).flat_map(|i| [i, i + 1, i + 2]).collect();
    let li = b.indices_u32(&list);
    let fan: Vec<u32> = (0..n).collect();
    let fi = b.indices_u32(&fan);
    let text = one_mesh(
        &b,
        json!([
            {"attributes": {"POSITION": pos}, "mode": 5},
            {"attributes": {"POSITION": pos}, "mode": 6, "indices": fi},
            {"attributes": {"POSITION": pos}, "indices": li}
        ]),
    );
    let (_, store) = import_bytes(dir.path(), "long.gltf", text.as_bytes()).unwrap();
    let g = geometry(&store, 0).unwrap();
    let t = (n - 2) as usize;
    assert_eq!(g.triangles.len(), 3 * t);
    for i in 0..t as u32 {
        let strip = if i % 2 == 0 {
            [i, i + 1, i + 2]
        } else {
            [i, i + 2, i + 1]
        };
        assert_eq!(g.triangles[i as usize], strip, "strip triangle {i}");
        assert_eq!(g.triangles[t + i as usize], [i + 1, i + 2, 0], "fan triangle {i}");
        assert_eq!(g.triangles[2 * t + i as usize], [i, i + 1, i + 2], "list triangle {i}");
    }
    assert_eq!(g.positions.len(), n as usize);
}

#[test]
fn points_and_lines_are_skipped_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = Builder::new();
    let pos = b.positions(&[[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]);
    let text = one_mesh(
        &b,
        json!([
            {"attributes": {"POSITION": pos}, "mode": 0},
            {"attributes": {"POSITION": pos}, "mode": 1},
            {"attributes": {"POSITION": pos}, "mode": 3},
            {"attributes": {"POSITION": pos}}
        ]),
    );
    let (report, store) = import_bytes(dir.path(), "pts.gltf", text.as_bytes()).unwrap();
    assert_eq!((report.skipped_points, report.skipped_lines), (1, 2));
    assert_eq!(report.warnings.len(), 1, "{:?}", report.warnings);
    assert!(
        report.warnings[0].contains("1 point and 2 line"),
        "{:?}",
        report.warnings
    );
    assert_eq!(geometry(&store, 0).unwrap().triangles, vec![[0, 1, 2]]);
}

#[test]
fn interleaved_attributes_honour_byte_stride() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = Builder::new();
    // Per vertex: position (12), normal (12), uv as two normalized u16 (4), 4 bytes padding: stride 32.
    let verts: [([f32; 3], [f32; 3], [u16; 2]); 3] = [
        ([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0, 0]),
        ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [65535, 0]),
        ([0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0, 65535]),
    ];
    let mut bytes = Vec::new();
    for (p, n, t) in verts {
        bytes.extend(f32_bytes(&[p]));
        bytes.extend(f32_bytes(&[n]));
        bytes.extend(t.iter().flat_map(|x| x.to_le_bytes()));
        bytes.extend([0xAA; 4]);
    }
    let v = b.view(&bytes, Some(32));
    let pos = b.accessor(Some(v), 0, F32, "VEC3", 3, json!({"min": [0, 0, 0], "max": [1, 1, 0]}));
    let nrm = b.accessor(Some(v), 12, F32, "VEC3", 3, json!({}));
    let uv = b.accessor(Some(v), 24, U16, "VEC2", 3, json!({"normalized": true}));
    let idx = b.indices_u8(&[0, 1, 2]);
    let text = one_mesh(
        &b,
        json!([{"attributes": {"POSITION": pos, "NORMAL": nrm, "TEXCOORD_0": uv}, "indices": idx}]),
    );
    let (_, store) = import_bytes(dir.path(), "stride.gltf", text.as_bytes()).unwrap();
    let g = geometry(&store, 0).unwrap();
    assert_eq!(g.positions, verts.map(|v| v.0).to_vec());
    assert_eq!(g.normals, verts.map(|v| v.1).to_vec());
    assert_eq!(g.uvs, vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]);
    assert_eq!(g.triangles, vec![[0, 1, 2]]);
}

#[test]
fn separate_vertex_ranges_are_appended_and_missing_attributes_filled() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = Builder::new();
    let p0 = b.positions(&[[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]);
    let n0 = b.vec3(&[[0.0, 0.0, 1.0]; 3]);
    let uv0 = b.accessor(Some(b.views.len()), 0, U8, "VEC2", 3, json!({"normalized": true}));
    b.view(&[0, 0, 255, 0, 0, 255], None);
    let p1 = b.positions(&[[5.0, 0.0, 0.0], [6.0, 0.0, 0.0], [5.0, 1.0, 0.0], [6.0, 1.0, 0.0]]);
    let i1 = b.indices_u16(&[0, 1, 2, 2, 1, 3]);
    let text = b.gltf(json!({
        "nodes": [{"mesh": 0}],
        "materials": [{}, {}],
        "meshes": [{"primitives": [
            {"attributes": {"POSITION": p0, "NORMAL": n0, "TEXCOORD_0": uv0}, "material": 1},
            {"attributes": {"POSITION": p1}, "indices": i1, "material": 0}
        ]}]
    }));
    let (report, store) = import_bytes(dir.path(), "ranges.gltf", text.as_bytes()).unwrap();
    let g = geometry(&store, 0).unwrap();
    assert_eq!(g.positions.len(), 7);
    assert_eq!(g.positions[3], [5.0, 0.0, 0.0]);
    assert_eq!(g.triangles, vec![[0, 1, 2], [3, 4, 5], [5, 4, 6]]);
    assert_eq!(g.normals, vec![[0.0, 0.0, 1.0]; 7]);
    assert_eq!(
        g.uvs,
        vec![
            [0.0, 0.0],
            [1.0, 0.0],
            [0.0, 1.0],
            [0.0, 0.0],
            [0.0, 0.0],
            [0.0, 0.0],
            [0.0, 0.0]
        ]
    );
    assert_eq!(g.primitives, vec![prim(Some(1), 0, 1), prim(Some(0), 1, 2)]);
    assert_eq!(report.warnings.len(), 1, "{:?}", report.warnings);
    assert!(report.warnings[0].contains("filled"), "{:?}", report.warnings);
}

#[test]
fn sparse_accessors_substitute_values() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = Builder::new();
    let base = b.view(
        &f32_bytes(&[[0.0f32; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [9.0, 9.0, 9.0]]),
        None,
    );
    let si = b.view(&[1, 3], None);
    let sv = b.view(&f32_bytes(&[[2.0f32, 0.0, 0.0], [1.0, 1.0, 0.0]]), None);
    let sparse = json!({"count": 2, "indices": {"bufferView": si, "componentType": U8},
                        "values": {"bufferView": sv}});
    let pos = b.accessor(
        Some(base),
        0,
        F32,
        "VEC3",
        4,
        json!({"min": [0, 0, 0], "max": [2, 1, 0], "sparse": sparse}),
    );
    // A sparse accessor without a buffer view starts from zeros.
    let sv2 = b.view(&f32_bytes(&[[0.0f32, 0.0, -1.0]]), None);
    let si2 = b.view(&[2], None);
    let sparse2 = json!({"count": 1, "indices": {"bufferView": si2, "componentType": U8},
                         "values": {"bufferView": sv2}});
    let nrm = b.accessor(None, 0, F32, "VEC3", 4, json!({"sparse": sparse2}));
    let idx = b.indices_u8(&[0, 1, 3, 0, 3, 2]);
    let text = one_mesh(
        &b,
        json!([{"attributes": {"POSITION": pos, "NORMAL": nrm}, "indices": idx}]),
    );
    let (report, store) = import_bytes(dir.path(), "sparse.gltf", text.as_bytes()).unwrap();
    let g = geometry(&store, 0).unwrap();
    assert_eq!(
        g.positions,
        vec![[0.0; 3], [2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]]
    );
    // Zero normals are repaired to +Z by the writer; the sparse one is kept.
    assert_eq!(g.normals[2], [0.0, 0.0, -1.0]);
    assert_eq!(report.repaired_normals, 3);
}

#[test]
fn non_increasing_sparse_indices_are_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = Builder::new();
    let base = b.view(&f32_bytes(&[[0.0f32; 3]; 3]), None);
    let si = b.view(&[2, 1], None);
    let sv = b.view(&f32_bytes(&[[1.0f32; 3]; 2]), None);
    let sparse = json!({"count": 2, "indices": {"bufferView": si, "componentType": U8},
                        "values": {"bufferView": sv}});
    let pos = b.accessor(Some(base), 0, F32, "VEC3", 3, json!({"sparse": sparse}));
    let text = one_mesh(&b, json!([{"attributes": {"POSITION": pos}}]));
    let e = import_bytes(dir.path(), "bad.gltf", text.as_bytes()).err().unwrap();
    assert!(matches!(e, Error::Input(crate::error::InputError::Parse { .. })), "{e}");
    assert!(e.to_string().contains("strictly increase"), "{e}");
}

#[test]
fn unsupported_required_extensions_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let text = json!({
        "asset": {"version": "2.0"},
        "extensionsUsed": ["EXT_texture_webp", "KHR_materials_ior", "EXT_mesh_gpu_instancing"],
        "extensionsRequired": ["EXT_texture_webp", "KHR_materials_ior", "EXT_mesh_gpu_instancing"]
    })
    .to_string();
    let e = import_bytes(dir.path(), "draco.gltf", text.as_bytes()).err().unwrap();
    assert!(
        matches!(e, Error::Input(crate::error::InputError::Unsupported { .. })),
        "{e}"
    );
    let msg = e.to_string();
    assert!(
        msg.contains("EXT_texture_webp, EXT_mesh_gpu_instancing") && msg.contains("draco.gltf"),
        "{msg}"
    );
    assert!(!msg.contains("extensions KHR_materials_ior"), "{msg}");
}

#[test]
fn external_buffers_are_mapped_and_a_missing_one_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let (b, rest) = sample_scene();
    std::fs::write(dir.path().join("my data.bin"), &b.bin).unwrap();
    let text = b.gltf_external(rest.clone(), "my%20data.bin");
    let (_, store) = import_bytes(dir.path(), "ext.gltf", text.as_bytes()).unwrap();
    assert_eq!(store.scene(), &expected_sample_scene());
    assert_eq!(geometry(&store, 0).unwrap(), expected_sample_geometry()[0]);

    let text = b.gltf_external(rest.clone(), "missing.bin");
    let e = import_bytes(dir.path(), "gone.gltf", text.as_bytes()).err().unwrap();
    assert!(matches!(e, Error::Io { .. }), "{e}");
    assert!(e.to_string().contains("missing.bin"), "{e}");

    let text = b.gltf_external(rest.clone(), "https://example.invalid/x.bin");
    let e = import_bytes(dir.path(), "web.gltf", text.as_bytes()).err().unwrap();
    assert!(
        matches!(e, Error::Input(crate::error::InputError::Unsupported { .. })),
        "{e}"
    );

    // A buffer file shorter than its declared byteLength.
    std::fs::write(dir.path().join("short.bin"), &b.bin[..b.bin.len() - 4]).unwrap();
    let text = b.gltf_external(rest, "short.bin");
    let e = import_bytes(dir.path(), "short.gltf", text.as_bytes()).err().unwrap();
    assert!(e.to_string().contains("declares"), "{e}");
}

#[test]
fn mesh_data_errors_skip_the_mesh_and_the_import_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = Builder::new();
    let good = b.positions(&[[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]);
    let nan = b.vec3(&[[0.0; 3], [f32::NAN, 0.0, 0.0], [0.0, 1.0, 0.0]]);
    let far = b.indices_u16(&[0, 1, 3]);
    let text = b.gltf(json!({
        "nodes": [{"mesh": 0}, {"mesh": 1}, {"mesh": 2}],
        "meshes": [
            {"name": "nan", "primitives": [{"attributes": {"POSITION": nan}}]},
            {"name": "far", "primitives": [{"attributes": {"POSITION": good}, "indices": far}]},
            {"name": "ok", "primitives": [{"attributes": {"POSITION": good}}]}
        ]
    }));
    let (report, store) = import_bytes(dir.path(), "bad.gltf", text.as_bytes()).unwrap();
    assert_eq!(report.failed_meshes.len(), 2, "{:?}", report.failed_meshes);
    assert_eq!(report.failed_meshes[0].0, "nan");
    assert!(
        report.failed_meshes[0].1.contains("non-finite"),
        "{:?}",
        report.failed_meshes
    );
    assert_eq!(report.failed_meshes[1].0, "far");
    assert!(
        report.failed_meshes[1].1.contains("index 3"),
        "{:?}",
        report.failed_meshes
    );
    assert!(geometry(&store, 0).is_none() && geometry(&store, 1).is_none());
    assert_eq!(geometry(&store, 2).unwrap().triangles, vec![[0, 1, 2]]);
}

#[test]
fn file_level_errors_name_the_file_and_what() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let e = import_bytes(d, "broken.gltf", b"{\"asset\": {\"version\": \"2.0\"},\n \"nodes\": [")
        .err()
        .unwrap();
    assert!(
        matches!(e, Error::Input(crate::error::InputError::Parse { line: Some(2), .. })),
        "{e:?}"
    );
    assert!(e.to_string().contains("broken.gltf"), "{e}");

    let mut b = Builder::new();
    let pos = b.positions(&[[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]);
    b.accessors[pos]["count"] = json!(4);
    let text = one_mesh(&b, json!([{"attributes": {"POSITION": pos}}]));
    let e = import_bytes(d, "oob.gltf", text.as_bytes()).err().unwrap();
    assert!(matches!(e, Error::Input(crate::error::InputError::Parse { .. })), "{e}");
    assert!(e.to_string().contains("accessor 0 (POSITION of mesh 0"), "{e}");

    b.accessors[pos]["count"] = json!(3);
    b.views[0]["byteLength"] = json!(1000);
    let text = one_mesh(&b, json!([{"attributes": {"POSITION": pos}}]));
    let e = import_bytes(d, "view.gltf", text.as_bytes()).err().unwrap();
    assert!(e.to_string().contains("buffer view 0"), "{e}");

    b.views[0]["byteLength"] = json!(36);
    let text = one_mesh(&b, json!([{"attributes": {"POSITION": 7}}]));
    let e = import_bytes(d, "idx.gltf", text.as_bytes()).err().unwrap();
    assert!(e.to_string().contains("accessor 7, but the file has 1"), "{e}");

    let text = b.gltf(json!({"nodes": [{"mesh": 3}]}));
    let e = import_bytes(d, "node.gltf", text.as_bytes()).err().unwrap();
    assert!(e.to_string().contains("node 0 refers to mesh 3"), "{e}");

    let e = import_bytes(d, "v1.gltf", br#"{"asset": {"version": "1.0"}}"#)
        .err()
        .unwrap();
    assert!(
        matches!(e, Error::Input(crate::error::InputError::Unsupported { .. })),
        "{e}"
    );
    let e = import_bytes(d, "nope.glb", b"PK\x03\x04....").err().unwrap();
    assert!(e.to_string().contains("not a GLB"), "{e}");
}

#[test]
fn without_scenes_the_roots_are_the_nodes_nobody_parents() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = Builder::new();
    let pos = b.positions(&[[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]);
    let text = b.gltf(json!({
        "nodes": [{"children": [2]}, {"name": "b", "mesh": 0}, {"name": "c"}, {"children": [1]}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": pos}}]}]
    }));
    // With a byte order mark, which readers may skip.
    let bytes = [&b"\xEF\xBB\xBF"[..], text.as_bytes()].concat();
    let (_, store) = import_bytes(dir.path(), "noscene.gltf", &bytes).unwrap();
    assert_eq!(store.scene().roots, vec![0, 3]);
    assert_eq!(store.scene().meshes.len(), 1);
}

#[test]
fn unused_buffer_data_and_odd_inputs_are_fine() {
    // A GLB with zero padding after the JSON and an unknown chunk type before BIN.
    let dir = tempfile::tempdir().unwrap();
    let (b, rest) = sample_scene();
    let glb = b.glb(rest);
    let json_len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    let mut out = glb[..20 + json_len].to_vec();
    out.extend_from_slice(&8u32.to_le_bytes());
    out.extend_from_slice(b"XTRA");
    out.extend_from_slice(&[7; 8]);
    out.extend_from_slice(&glb[20 + json_len..]);
    let total = out.len() as u32;
    out[8..12].copy_from_slice(&total.to_le_bytes());
    let (_, store) = import_bytes(dir.path(), "x.glb", &out).unwrap();
    assert_eq!(store.scene(), &expected_sample_scene());
}

/// A scratch directory for tests that import many times: in memory where the machine has /dev/shm, since
/// each committed import fsyncs several files.
pub(crate) fn scratch_dir() -> tempfile::TempDir {
    let shm = Path::new("/dev/shm");
    if shm.is_dir() {
        if let Ok(d) = tempfile::tempdir_in(shm) {
            return d;
        }
    }
    tempfile::tempdir().unwrap()
}

/// Import `bytes` as `name`; any outcome but a panic is fine.
fn must_not_panic(dir: &Path, name: &str, bytes: &[u8]) -> bool {
    let src = dir.join(name);
    std::fs::write(&src, bytes).unwrap();
    let store = dir.join("fuzz.store");
    let opts = ImportOptions {
        force: true,
        ..Default::default()
    };
    import(&src, &store, &opts).is_ok()
}

#[test]
fn every_truncated_prefix_and_flipped_byte_of_a_glb_is_an_error_or_an_import() {
    let dir = scratch_dir();
    let (b, rest) = sample_scene();
    let glb = b.glb(rest);
    assert!(must_not_panic(dir.path(), "f.glb", &glb));
    for n in 0..glb.len() {
        assert!(!must_not_panic(dir.path(), "f.glb", &glb[..n]), "prefix {n} accepted");
    }
    for i in 0..glb.len() {
        for bit in [0x01u8, 0x80] {
            let mut m = glb.clone();
            m[i] ^= bit;
            must_not_panic(dir.path(), "f.glb", &m);
        }
    }
}

#[test]
fn every_truncated_prefix_and_flipped_byte_of_a_gltf_is_an_error_or_an_import() {
    let dir = scratch_dir();
    let (b, rest) = sample_scene();
    let text = b.gltf(rest).into_bytes();
    for n in (0..text.len()).step_by(7) {
        must_not_panic(dir.path(), "f.gltf", &text[..n]);
    }
    for i in (0..text.len()).step_by(3) {
        let mut m = text.clone();
        m[i] ^= 0x04;
        must_not_panic(dir.path(), "f.gltf", &m);
    }
}

#[test]
fn progress_counts_the_buffers_outside_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let (b, rest) = sample_scene();
    let open = |name: &str, bytes: &[u8]| {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let source = super::source::Source::open(&path).unwrap();
        let root: gltf::json::Root = serde_json::from_slice(source.json()).unwrap();
        super::source::Input::new(source, &root, 1 << 30, false, None).unwrap()
    };
    // A .gltf: its own bytes and the external buffer's.
    std::fs::write(dir.path().join("data.bin"), &b.bin).unwrap();
    let text = b.gltf_external(rest.clone(), "data.bin");
    let input = open("ext.gltf", text.as_bytes());
    assert_eq!(input.progress_total(), (text.len() + b.bin.len()) as u64);
    // A .glb: its BIN chunk is inside the file.
    let glb = b.glb(rest);
    assert_eq!(open("in.glb", &glb).progress_total(), glb.len() as u64);
}

/// KHR_mesh_quantization (issue 13: gltfpack's default output and gltf-transform `quantize`): integer
/// positions are their values (the node's scale dequantizes them, kept as it is), normalized byte
/// normals and short texture coordinates decode by the spec's table; without the extension declared
/// the same accessors are refused, naming it.
#[test]
fn quantized_attributes_decode_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let mut b = Builder::new();
    let strided = |rows: &[Vec<u8>], stride: usize| -> Vec<u8> {
        rows.iter()
            .flat_map(|r| {
                let mut r = r.clone();
                r.resize(stride, 0);
                r
            })
            .collect()
    };
    let u16s = |v: &[u16]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let pos = strided(&[u16s(&[0, 0, 0]), u16s(&[100, 0, 0]), u16s(&[0, 200, 3])], 8);
    let pv = b.view(&pos, Some(8));
    let pa = b.accessor(
        Some(pv),
        0,
        U16,
        "VEC3",
        3,
        json!({"min": [0, 0, 0], "max": [100, 200, 3]}),
    );
    let nrm = strided(&[vec![0, 0, 127], vec![129, 0, 0], vec![0, 127, 0]], 4);
    let nv = b.view(&nrm, Some(4));
    let na = b.accessor(Some(nv), 0, 5120, "VEC3", 3, json!({"normalized": true}));
    let uv = u16s(&[0, 65535, 65535, 0, 32768, 32768]);
    let uvv = b.view(&uv, Some(4));
    let ua = b.accessor(Some(uvv), 0, U16, "VEC2", 3, json!({"normalized": true}));
    let ia = b.indices_u8(&[0, 1, 2]);
    let doc = |ext: bool| {
        let mut d = json!({
            "asset": {"version": "2.0"},
            "scenes": [{"nodes": [0]}],
            "nodes": [{"mesh": 0, "scale": [0.01, 0.01, 0.01]}],
            "meshes": [{"name": "q", "primitives": [{"attributes": {"POSITION": pa, "NORMAL": na, "TEXCOORD_0": ua}, "indices": ia}]}]
        });
        if ext {
            d["extensionsUsed"] = json!(["KHR_mesh_quantization"]);
            d["extensionsRequired"] = json!(["KHR_mesh_quantization"]);
        }
        d
    };
    let (_, store) = import_bytes(tmp.path(), "q.glb", &b.glb(doc(true))).unwrap();
    let g = geometry(&store, 0).unwrap();
    assert_eq!(g.positions, vec![[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [0.0, 200.0, 3.0]]);
    assert_eq!(g.normals, vec![[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]);
    assert_eq!(g.uvs[0], [0.0, 1.0]);
    assert_eq!(g.uvs[2], [32768.0 / 65535.0; 2]);
    assert_eq!(
        store.scene().nodes[0].transform.matrix(),
        glam::Mat4::from_scale(glam::Vec3::splat(0.01))
    );
    let e = import_bytes(tmp.path(), "plain.glb", &b.glb(doc(false)))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("KHR_mesh_quantization") && e.contains("POSITION"), "{e}");
}

/// EXT_meshopt_compression (issue 13: gltfpack `-cc`, `gltf-transform meshopt`): views decode to the
/// exact bytes that were encoded, the fallback buffer (no data at all) is never read, and a corrupt or
/// cut stream is an error naming the view.
#[test]
fn meshopt_compressed_views_decode_and_corrupt_ones_are_refused() {
    use meshoptimizer_rs::codec::{encode_index_buffer, encode_vertex_buffer, IndexEncoding, VertexEncoding};
    let tmp = tempfile::tempdir().unwrap();
    let positions: Vec<[f32; 3]> = (0..16)
        .map(|i| [i as f32, (i * i) as f32 * 0.25, -(i as f32)])
        .collect();
    let triangles: Vec<u32> = (0..14).flat_map(|i| [i, i + 1, i + 2]).collect();
    let mut ws = meshoptimizer_rs::Workspace::default();
    let vbytes = f32_bytes(&positions);
    let venc = encode_vertex_buffer(&vbytes, 16, 12, VertexEncoding::new(0, 0).unwrap(), &mut ws).unwrap();
    let ienc = encode_index_buffer(&triangles, IndexEncoding::new(1).unwrap(), &mut ws).unwrap();
    let mut bin = venc.clone();
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let ioff = bin.len();
    bin.extend_from_slice(&ienc);
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let doc = |vlen: usize, ilen: usize| {
        json!({
            "asset": {"version": "2.0"},
            "extensionsUsed": ["EXT_meshopt_compression"],
            "extensionsRequired": ["EXT_meshopt_compression"],
            "buffers": [
                {"byteLength": bin.len()},
                {"byteLength": 16 * 12 + 42 * 4, "extensions": {"EXT_meshopt_compression": {"fallback": true}}}
            ],
            "bufferViews": [
                {"buffer": 1, "byteOffset": 0, "byteLength": 192, "byteStride": 12,
                 "extensions": {"EXT_meshopt_compression": {"buffer": 0, "byteOffset": 0, "byteLength": vlen,
                    "byteStride": 12, "count": 16, "mode": "ATTRIBUTES"}}},
                {"buffer": 1, "byteOffset": 192, "byteLength": 168,
                 "extensions": {"EXT_meshopt_compression": {"buffer": 0, "byteOffset": ioff, "byteLength": ilen,
                    "byteStride": 4, "count": 42, "mode": "TRIANGLES"}}}
            ],
            "accessors": [
                {"bufferView": 0, "componentType": F32, "type": "VEC3", "count": 16,
                 "min": [0.0, 0.0, -15.0], "max": [15.0, 56.25, 0.0]},
                {"bufferView": 1, "componentType": 5125, "type": "SCALAR", "count": 42}
            ],
            "scenes": [{"nodes": [0]}],
            "nodes": [{"mesh": 0}],
            "meshes": [{"name": "m", "primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}]
        })
    };
    let glb = |d: serde_json::Value, bin: &[u8]| {
        let mut b = Builder::new();
        b.bin = bin.to_vec();
        b.glb(d)
    };
    let (_, store) = import_bytes(tmp.path(), "c.glb", &glb(doc(venc.len(), ienc.len()), &bin)).unwrap();
    let g = geometry(&store, 0).unwrap();
    assert_eq!(g.positions, positions);
    // The index codec may rotate a triangle's corners (the winding stays).
    let canonical = |t: [u32; 3]| {
        let k = (0..3).min_by_key(|&k| t[k]).unwrap();
        [t[k], t[(k + 1) % 3], t[(k + 2) % 3]]
    };
    let want: Vec<[u32; 3]> = triangles.chunks(3).map(|t| canonical([t[0], t[1], t[2]])).collect();
    assert_eq!(g.triangles.iter().map(|&t| canonical(t)).collect::<Vec<_>>(), want);
    // A stream cut short, and one with its bytes scrambled: errors naming the view, never a panic.
    let e = import_bytes(tmp.path(), "cut.glb", &glb(doc(venc.len() - 7, ienc.len()), &bin))
        .err()
        .unwrap();
    assert!(
        e.to_string().contains("buffer view 0") && e.to_string().contains("EXT_meshopt_compression"),
        "{e}"
    );
    let mut scrambled = bin.clone();
    for x in &mut scrambled[1..venc.len() - 12] {
        *x ^= 0x5a;
    }
    let r = import_bytes(tmp.path(), "bad.glb", &glb(doc(venc.len(), ienc.len()), &scrambled));
    if let Ok((_, s)) = &r {
        // A scrambled stream may still decode (to other bytes); it must never be the original.
        assert_ne!(geometry(s, 0).map(|g| g.positions), Some(positions.clone()));
    }
}

/// An accessor without a buffer view (zeros) may not declare more than the input could back: a few bytes
/// of JSON asking for a billion vertices are refused at once, naming the accessor (it used to write
/// them all, 12 GB of zeros, before failing).
#[test]
fn zeros_beyond_what_the_input_backs_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let doc = r#"{"asset":{"version":"2.0"},"scenes":[{"nodes":[0]}],"nodes":[{"mesh":0}],
        "meshes":[{"primitives":[{"attributes":{"POSITION":0}}]}],
        "accessors":[{"componentType":5126,"type":"VEC3","count":1000000000}]}"#;
    let e = import_bytes(dir.path(), "zeros.gltf", doc.as_bytes())
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("zeros.gltf") && e.contains("accessor 0") && e.contains("without a buffer view"),
        "{e}"
    );
}
