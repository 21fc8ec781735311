//! Round trips: import, export to every format, import again gives the same triangles with bit-identical
//! positions (and identical normals and texture coordinates where the format carries them). Texture
//! coordinates are compared in the convention of the format they went through (glTF's origin is top-left,
//! OBJ's and PLY's bottom-left): the values a format wrote must be exactly the values that come back.

use std::path::Path;

use meshlight::export::{export, ExportOptions};
use meshlight::ingest::{import, ImportOptions};
use meshlight::store::{Store, UvOrigin};

/// Every triangle corner of every mesh instance, in instance order, as bit patterns:
/// (position, normal, uv in the convention asked for), so that comparisons are exact.
pub type Corners = Vec<([u32; 3], Option<[u32; 3]>, Option<[u32; 2]>)>;

pub fn corners(store: &Store, origin: UvOrigin) -> Corners {
    let g = store.generation(None).unwrap();
    let mut out = Corners::new();
    for (_, mesh, _) in store.scene().mesh_instances() {
        let e = &g.meshes[mesh as usize];
        if e.geometry.is_none() {
            continue;
        }
        let r = store.mesh_reader(e).unwrap();
        let p = r.positions().unwrap();
        let n = r.normals().unwrap();
        let from = r.meta().uv_origin;
        let t: Vec<[f32; 2]> = r.uvs().unwrap().into_iter().map(|t| from.convert(t, origin)).collect();
        for tri in r.triangles().unwrap() {
            for v in tri {
                let v = v as usize;
                out.push((
                    p[v].map(f32::to_bits),
                    n.get(v).map(|x| x.map(f32::to_bits)),
                    t.get(v).map(|x| x.map(f32::to_bits)),
                ));
            }
        }
    }
    out
}

fn import_to(src: &Path, dir: &Path) -> Store {
    import(src, dir, &ImportOptions::default()).unwrap_or_else(|e| panic!("import {}: {e}", src.display()));
    Store::open(dir).unwrap()
}

/// Import `src`, export it as every format, re-import each, and compare.
pub fn round_trip_every_format(src: &Path) {
    let tmp = tempfile::tempdir().unwrap();
    let first = import_to(src, &tmp.path().join("first"));
    assert!(!corners(&first, UvOrigin::TopLeft).is_empty());
    for ext in ["glb", "gltf", "obj", "ply"] {
        let origin = if ext.starts_with("gl") {
            UvOrigin::TopLeft
        } else {
            UvOrigin::BottomLeft
        };
        let want = corners(&first, origin);
        let out = tmp.path().join(format!("out.{ext}"));
        export(&first, &out, &ExportOptions::default()).unwrap_or_else(|e| panic!("export {ext}: {e}"));
        let again = import_to(&out, &tmp.path().join(format!("again-{ext}")));
        let got = corners(&again, origin);
        assert_eq!(got.len(), want.len(), "{ext}: triangle count changed");
        let mismatch = got.iter().zip(&want).position(|(a, b)| a != b);
        assert!(
            mismatch.is_none(),
            "{ext}: corner {mismatch:?} differs: {:?} vs {:?}",
            got[mismatch.unwrap()],
            want[mismatch.unwrap()]
        );
        if matches!(ext, "glb" | "gltf") {
            assert_eq!(again.scene(), first.scene(), "{ext}: scene graph changed");
        }
    }
}

fn data(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

#[test]
fn spot_survives_every_format() {
    round_trip_every_format(&data("obj-spot.obj"));
}

#[test]
fn fandisk_survives_every_format() {
    round_trip_every_format(&data("fandisk.obj"));
}

/// Every triangle corner of every instance in world space, as OBJ and PLY flatten them (the same
/// transforms as the exporters: the point through the world matrix, the normal through its inverse
/// transpose, renormalised), as bit patterns.
fn world_corners(store: &Store, origin: UvOrigin) -> Corners {
    let g = store.generation(None).unwrap();
    let mut out = Corners::new();
    for (_, mesh, world) in store.scene().mesh_instances() {
        let e = &g.meshes[mesh as usize];
        let r = store.mesh_reader(e).unwrap();
        let identity = world == glam::Mat4::IDENTITY;
        let nm = glam::Mat3::from_mat4(world).inverse().transpose();
        let p: Vec<[f32; 3]> = r
            .positions()
            .unwrap()
            .into_iter()
            .map(|p| {
                if identity {
                    p
                } else {
                    world.transform_point3(p.into()).to_array()
                }
            })
            .collect();
        let n: Vec<[f32; 3]> = r
            .normals()
            .unwrap()
            .into_iter()
            .map(|n| {
                let v = glam::Vec3::from_array(n);
                if identity {
                    n
                } else {
                    (nm * v).normalize_or(v).to_array()
                }
            })
            .collect();
        let from = r.meta().uv_origin;
        let t: Vec<[f32; 2]> = r.uvs().unwrap().into_iter().map(|t| from.convert(t, origin)).collect();
        for tri in r.triangles().unwrap() {
            for v in tri.map(|v| v as usize) {
                out.push((
                    p[v].map(f32::to_bits),
                    n.get(v).map(|x| x.map(f32::to_bits)),
                    t.get(v).map(|x| x.map(f32::to_bits)),
                ));
            }
        }
    }
    out
}

fn generated_round_trip(recipe: meshlight::generate::Recipe) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("gen");
    meshlight::generate::write_scene(&recipe, &dir, &Default::default()).unwrap();
    let first = Store::open(&dir).unwrap();
    for ext in ["glb", "gltf", "obj", "ply"] {
        let out = tmp.path().join(format!("out.{ext}"));
        export(&first, &out, &ExportOptions::default()).unwrap_or_else(|e| panic!("export {ext}: {e}"));
        let again = import_to(&out, &tmp.path().join(format!("again-{ext}")));
        if ext.starts_with("gl") {
            // glTF keeps the scene graph: object-space geometry and the same nodes.
            assert_eq!(again.scene(), first.scene(), "{ext}: scene graph changed");
            assert!(
                corners(&again, UvOrigin::TopLeft) == corners(&first, UvOrigin::TopLeft),
                "{ext}: geometry changed"
            );
        } else {
            // OBJ and PLY flatten instances into world space.
            let got = world_corners(&again, UvOrigin::BottomLeft);
            let want = world_corners(&first, UvOrigin::BottomLeft);
            assert_eq!(got.len(), want.len(), "{ext}: triangle count changed");
            assert!(got == want, "{ext}: flattened geometry differs");
        }
    }
}

#[test]
fn generated_figure1_scene_survives_every_format() {
    use meshlight::generate::{Figure1Light, Recipe};
    generated_round_trip(Recipe::Figure1 {
        light: Figure1Light::Area,
        detail: 1,
    });
}

#[test]
fn generated_instanced_scene_survives_every_format() {
    generated_round_trip(meshlight::generate::Recipe::Instanced { detail: 1 });
}

#[test]
fn teapot_survives_every_format() {
    round_trip_every_format(&data("obj-teapot.obj"));
}

#[test]
fn horse_with_normals_survives_every_format() {
    round_trip_every_format(&data("ply-horse.ply"));
}

/// The rest of the real meshes, where the shared collection is beside the clone (as in CI).
#[test]
fn every_shared_real_mesh_survives_every_format() {
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/meshes");
    let Ok(entries) = std::fs::read_dir(&shared) else {
        eprintln!("{} not found: only tests/data meshes were checked", shared.display());
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if matches!(p.extension().and_then(|x| x.to_str()), Some("obj" | "ply")) {
            round_trip_every_format(&p);
        }
    }
}
