//! Tests of the recipes and of writing them into a store.

use std::collections::BTreeMap;
use std::path::Path;

use glam::{Mat4, Vec3};

use super::*;
use crate::store::Store;

fn mesh_index(plan: &Plan, name: &str) -> usize {
    plan.scene
        .meshes
        .iter()
        .position(|m| m.name == name)
        .unwrap_or_else(|| panic!("no mesh {name}"))
}

/// World matrices of the nodes instancing the mesh named `name`.
fn instances_of(plan: &Plan, name: &str) -> Vec<Mat4> {
    let m = mesh_index(plan, name) as u32;
    plan.scene
        .mesh_instances()
        .into_iter()
        .filter(|x| x.1 == m)
        .map(|x| x.2)
        .collect()
}

fn world_vertices(plan: &Plan, name: &str) -> Vec<Vec3> {
    let spec = &plan.meshes[mesh_index(plan, name)];
    let data = spec.shape.to_mesh_data(&spec.primitives).unwrap();
    let world = instances_of(plan, name);
    assert_eq!(world.len(), 1);
    data.positions
        .iter()
        .map(|&p| world[0].transform_point3(Vec3::from_array(p)))
        .collect()
}

/// The light's world position: the point light's node, or the emissive quad's centre.
fn light_position(plan: &Plan) -> Vec3 {
    let mut at = None;
    plan.scene.walk(|n, world| {
        if plan.scene.nodes[n as usize].light.is_some() {
            at = Some(world.transform_point3(Vec3::ZERO));
        }
    });
    at.unwrap_or_else(|| instances_of(plan, "area-light")[0].transform_point3(Vec3::ZERO))
}

#[test]
fn camera_looks_at_its_target() {
    let mut scene = Scene::default();
    scene.cameras.push(camera());
    scene.nodes.push(Node {
        transform: look_at(Vec3::new(1.0, 2.0, 3.0), Vec3::new(-1.0, 0.0, 0.5)),
        camera: Some(0),
        ..Default::default()
    });
    scene.roots.push(0);
    let view = CameraView::of_scene(&scene).unwrap();
    let c = view.ndc(Vec3::new(-1.0, 0.0, 0.5)).unwrap();
    assert!(c.length() < 1e-5, "{c}");
    assert!(
        view.ndc(Vec3::new(3.0, 4.0, 5.5)).is_none(),
        "a point behind the camera"
    );
    // The corner of the image at depth 1 along the view direction is exactly on the border.
    let half_h = (YFOV / 2.0).tan();
    let corner = view
        .view
        .inverse()
        .transform_point3(Vec3::new(half_h * ASPECT, half_h, -1.0));
    let c = view.ndc(corner).unwrap();
    assert!((c - glam::Vec2::ONE).length() < 1e-4, "{c}");
}

#[test]
fn figure1_caster_is_out_of_view_and_its_shadow_is_in_view() {
    for light in [Figure1Light::Point, Figure1Light::Area] {
        let plan = plan(&Recipe::Figure1 { light, detail: 1 }).unwrap();
        let view = CameraView::of_scene(&plan.scene).unwrap();
        let caster = world_vertices(&plan, "caster");
        assert!(!caster.is_empty());
        for p in &caster {
            assert!(!view.sees(*p), "{light:?}: caster vertex {p} projects into the image");
        }
        for p in world_vertices(&plan, "visible") {
            assert!(view.sees(p), "{light:?}: visible vertex {p} is out of view");
        }
        let l = light_position(&plan);
        let c = instances_of(&plan, "caster")[0].transform_point3(Vec3::ZERO);
        assert!(l.y > c.y && c.y > 0.0, "the caster is between the light and the floor");
        let shadow = l + (c - l) * (l.y / (l.y - c.y));
        assert!(shadow.y.abs() < 1e-5);
        assert!((shadow - figure1_layout::SHADOW).length() < 1e-4, "{shadow}");
        assert!(view.sees(shadow), "{light:?}: shadow point {shadow} is out of view");
        let half = figure1_layout::FLOOR / 2.0;
        assert!(
            shadow.x.abs() < half && shadow.z.abs() < half,
            "the shadow falls on the floor"
        );
        // Nothing else is in the way of the light towards the shadow point.
        let seg = shadow - l;
        let v = figure1_layout::VISIBLE;
        let t = ((v - l).dot(seg) / seg.length_squared()).clamp(0.0, 1.0);
        let r = plan.meshes[mesh_index(&plan, "visible")].shape.bounding_radius();
        assert!((l + seg * t - v).length() > r);
        // The light is not in view either: the image shows only the shadow.
        assert!(!view.sees(l));
        assert_eq!(view.aspect, ASPECT);
        assert_eq!(view.tan_half_yfov, (YFOV / 2.0).tan());
    }
}

#[test]
fn figure1_lights() {
    let point = plan(&Recipe::Figure1 {
        light: Figure1Light::Point,
        detail: 1,
    })
    .unwrap();
    let names: Vec<_> = point.scene.meshes.iter().map(|m| m.name.as_str()).collect();
    assert_eq!(names, ["floor", "visible", "caster"]);
    assert_eq!(point.scene.lights.len(), 1);
    assert_eq!(point.scene.lights[0].kind, LightKind::Point);
    assert!(point.scene.materials.iter().all(|m| m.emissive == [0.0; 3]));

    let area = plan(&Recipe::Figure1 {
        light: Figure1Light::Area,
        detail: 1,
    })
    .unwrap();
    let names: Vec<_> = area.scene.meshes.iter().map(|m| m.name.as_str()).collect();
    assert_eq!(names, ["floor", "visible", "caster", "area-light"]);
    assert!(area.scene.lights.is_empty(), "no punctual light with the area light");
    let spec = &area.meshes[3];
    let material = spec.primitives[0].1.unwrap() as usize;
    let m = &area.scene.materials[material];
    assert_eq!(m.emissive, [1.0; 3]);
    assert!(m.emissive_strength >= 100.0);
    // The quad faces down, towards the caster and the floor.
    let world = instances_of(&area, "area-light")[0];
    for n in spec.shape.to_mesh_data(&[]).unwrap().normals {
        let n = world.transform_vector3(Vec3::from_array(n));
        assert!((n - Vec3::NEG_Y).length() < 1e-6);
    }
}

#[test]
fn figure1_detail_scales_resolution() {
    let p1 = plan(&Recipe::Figure1 {
        light: Figure1Light::Point,
        detail: 1,
    })
    .unwrap();
    let p2 = plan(&Recipe::Figure1 {
        light: Figure1Light::Point,
        detail: 2,
    })
    .unwrap();
    let v = |p: &Plan| p.meshes[1].shape.triangle_count();
    assert_eq!(v(&p1), 2 * 32 * 15);
    assert_eq!(v(&p2), 2 * 64 * 31);
    assert!(plan(&Recipe::Figure1 {
        light: Figure1Light::Point,
        detail: 0
    })
    .is_err());
}

#[test]
fn writes_figure1_into_a_store() {
    let dir = tempfile::tempdir().unwrap();
    let recipe = Recipe::Figure1 {
        light: Figure1Light::Area,
        detail: 1,
    };
    let s = write_scene(&recipe, dir.path(), &GenOptions::default()).unwrap();
    let plan = plan(&recipe).unwrap();
    let v: u64 = plan.meshes.iter().map(|m| m.shape.vertex_count()).sum();
    let t: u64 = plan.meshes.iter().map(|m| m.shape.triangle_count()).sum();
    assert_eq!((s.meshes, s.instances, s.vertices, s.triangles), (4, 4, v, t));
    assert_eq!(s.bytes, raw_bytes(v, t));
    assert_eq!(s.bytes, plan.raw_bytes());
    assert_eq!(s.largest_mesh_vertices, 49 * 17);
    let store = Store::open(dir.path()).unwrap();
    assert_eq!(store.scene(), &plan.scene);
    let g = store.generation(None).unwrap();
    assert_eq!((g.id, g.stage.as_str()), (0, "import"));
    assert!(g.params.contains("figure1"), "{}", g.params);
    assert_eq!(s.store_bytes, store.generation_bytes(g));
    for (entry, spec) in g.meshes.iter().zip(&plan.meshes) {
        let r = store.mesh_reader(entry).unwrap();
        let want = spec.shape.to_mesh_data(&spec.primitives).unwrap();
        assert_eq!(r.meta().name, spec.name);
        assert!(r.meta().has_normals && r.meta().has_uvs);
        assert_eq!(r.positions().unwrap(), want.positions);
        assert_eq!(r.normals().unwrap(), want.normals);
        assert_eq!(r.uvs().unwrap(), want.uvs);
        assert_eq!(r.triangles().unwrap(), want.triangles);
        assert_eq!(r.meta().primitives.len(), 1);
        assert_eq!(r.meta().primitives[0].material, spec.primitives[0].1);
    }
    // A second run into the same directory needs overwrite.
    assert!(write_scene(&recipe, dir.path(), &GenOptions::default()).is_err());
    let opts = GenOptions {
        overwrite: true,
        quiet: true,
    };
    assert_eq!(write_scene(&recipe, dir.path(), &opts).unwrap(), s);
}

#[test]
fn instanced_places_one_mesh_seven_times() {
    let dir = tempfile::tempdir().unwrap();
    let recipe = Recipe::Instanced { detail: 1 };
    let s = write_scene(&recipe, dir.path(), &GenOptions::default()).unwrap();
    assert_eq!((s.meshes, s.instances), (2, 8));
    let plan = plan(&recipe).unwrap();
    let worlds = instances_of(&plan, "torus");
    assert_eq!(worlds.len(), 7);
    for (i, a) in worlds.iter().enumerate() {
        for b in &worlds[i + 1..] {
            assert!(!a.abs_diff_eq(*b, 1e-3), "two instances share a transform");
        }
    }
    assert!(plan.scene.nodes.iter().any(|n| n.children.len() == 2));
    let store = Store::open(dir.path()).unwrap();
    let g = store.generation(None).unwrap();
    let r = store.mesh_reader(&g.meshes[1]).unwrap();
    let prims = &r.meta().primitives;
    assert_eq!(prims.len(), 2);
    assert_eq!(prims[0].triangle_count, prims[1].triangle_count);
    assert_ne!(prims[0].material, prims[1].material);
}

#[test]
fn many_reaches_the_requested_size() {
    let dir = tempfile::tempdir().unwrap();
    let target = 3_000_000;
    let recipe = Recipe::Many {
        target_bytes: target,
        seed: 4,
        mesh_vertices: 5_000,
    };
    let s = write_scene(&recipe, dir.path(), &GenOptions::default()).unwrap();
    assert!(s.bytes.abs_diff(target) <= target / 10, "{s:?}");
    assert!(s.largest_mesh_vertices <= 5_000);
    // 5000 vertices make at most 271 kB per blob: twelve of them, and the floor.
    assert_eq!(s.meshes, 13);
    let store = Store::open(dir.path()).unwrap();
    let g = store.generation(None).unwrap();
    let mut seen = Vec::new();
    for e in &g.meshes[1..] {
        let p = store.mesh_reader(e).unwrap().positions().unwrap();
        assert!(!seen.contains(&p), "two blobs are the same mesh");
        seen.push(p);
    }
    let view = CameraView::of_scene(store.scene()).unwrap();
    for (_, _, world) in store.scene().mesh_instances().iter().skip(1) {
        assert!(view.sees(world.transform_point3(Vec3::ZERO)), "a blob is out of view");
    }
}

#[test]
fn many_plans_large_scenes_within_ten_percent() {
    for (target, per_mesh) in [
        (2_200_000_000u64, DEFAULT_MESH_VERTICES),
        (8u64 << 30, DEFAULT_MESH_VERTICES),
        (9_000_000_000, 3_000_000),
        (50_000, DEFAULT_MESH_VERTICES),
        (100_000_000, 100_000),
    ] {
        let p = plan(&Recipe::Many {
            target_bytes: target,
            seed: 1,
            mesh_vertices: per_mesh,
        })
        .unwrap();
        let bytes = p.raw_bytes();
        assert!(bytes.abs_diff(target) <= target / 10, "{target}: planned {bytes}");
        assert!(p.meshes.iter().all(|m| m.shape.vertex_count() <= per_mesh));
        assert_eq!(p.scene.meshes.len(), p.meshes.len());
    }
    let p = plan(&Recipe::Many {
        target_bytes: 8 << 30,
        seed: 1,
        mesh_vertices: DEFAULT_MESH_VERTICES,
    })
    .unwrap();
    assert_eq!(p.meshes.len(), 310, "309 blobs and the floor");
    // Asking for fewer vertices than the smallest blob, or for millions of meshes, is an error.
    for (t, v) in [(1_000_000, 10), (1 << 40, 100), (0, 1000)] {
        let r = plan(&Recipe::Many {
            target_bytes: t,
            seed: 1,
            mesh_vertices: v,
        });
        assert!(r.is_err(), "{t} {v}");
    }
}

#[test]
fn ring_budget_is_exact() {
    for budget in [0, 1000, 2016, 50_000, 28_000_000, 10_000_000_000] {
        let r = rings_for_bytes(budget);
        assert!(r == 2 || blob_bytes(r) <= budget);
        assert!(blob_bytes(r + 1) > budget);
    }
    let shape = Shape::Blob {
        radius: 1.0,
        segments: 2 * 37,
        rings: 37,
        seed: 0,
        amplitude: 0.1,
    };
    assert_eq!(shape.raw_bytes(), blob_bytes(37));
}

fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().unwrap() != "LOCK" {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn same_recipe_same_bytes() {
    let recipes = [
        Recipe::Figure1 {
            light: Figure1Light::Point,
            detail: 1,
        },
        Recipe::Many {
            target_bytes: 500_000,
            seed: 9,
            mesh_vertices: 2_000,
        },
    ];
    for recipe in recipes {
        let a = tempfile::tempdir().unwrap();
        let b = tempfile::tempdir().unwrap();
        write_scene(&recipe, a.path(), &GenOptions::default()).unwrap();
        write_scene(&recipe, b.path(), &GenOptions::default()).unwrap();
        let fa = files(a.path());
        assert!(
            fa.keys().any(|f| f.ends_with(".pack") || f.ends_with(".geom")),
            "{:?}",
            fa.keys()
        );
        assert_eq!(fa, files(b.path()), "{recipe:?}");
    }
    let c = tempfile::tempdir().unwrap();
    let d = tempfile::tempdir().unwrap();
    let many = |seed| Recipe::Many {
        target_bytes: 500_000,
        seed,
        mesh_vertices: 2_000,
    };
    write_scene(&many(9), c.path(), &GenOptions::default()).unwrap();
    write_scene(&many(10), d.path(), &GenOptions::default()).unwrap();
    let (fc, fd) = (files(c.path()), files(d.path()));
    assert_eq!(fc.len(), fd.len());
    assert_ne!(fc.get("g0000/p000000.pack"), fd.get("g0000/p000000.pack"));
    assert!(fc.contains_key("g0000/p000000.pack"));
}

/// The fidelity scenes are what they are for: each writes into a store and loads into the tracer; the
/// casters are out of view and their shadows in it; the mirror scene's "reflected" mesh is hit by no
/// camera ray but by camera rays that bounce off the mirror; the room is closed (no camera ray leaves).
#[test]
fn the_fidelity_scenes_show_what_they_are_for() {
    use crate::trace::{ProxyScene, Ray};
    let dir = tempfile::tempdir().unwrap();
    for f in FidelityScene::ALL {
        assert_eq!(FidelityScene::parse(f.name()), Some(f));
        let path = dir.path().join(f.name());
        write_scene(&Recipe::Fidelity { scene: f, detail: 1 }, &path, &GenOptions::default()).unwrap();
        let scene = ProxyScene::load(&Store::open(&path).unwrap(), None).unwrap();
        let named = |name: &str| scene.meshes().iter().flatten().find(|m| m.name == name).unwrap().mesh;
        let (w, h) = (64u32, 48u32);
        let cam = scene.camera(w as f32 / h as f32);
        let mut first = Vec::new();
        let mut second = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let r = cam.generate_ray(w, h, x as f32 + 0.5, y as f32 + 0.5);
                let hit = scene.closest_hit(&r, 0.0, f32::INFINITY);
                first.push(hit.map(|h| h.mesh));
                // One mirror bounce.
                if let Some(hit) = hit {
                    let s = scene.surface(&hit);
                    let d = r.dir.normalize();
                    let n = s.ng.normalize();
                    let out = d - 2.0 * d.dot(n) * n;
                    let o = crate::trace::offset_origin(s.position, n * -d.dot(n).signum(), out);
                    second.push((
                        hit.mesh,
                        scene.closest_hit(&Ray::new(o, out), 0.0, f32::INFINITY).map(|h| h.mesh),
                    ));
                }
            }
        }
        let seen = |m: u32| first.contains(&Some(m));
        match f {
            FidelityScene::Casters => {
                for c in ["torus-caster", "blob-caster", "box-caster"] {
                    assert!(!seen(named(c)), "{c} is out of view");
                }
                assert!(seen(named("visible")));
            }
            FidelityScene::Mirror => {
                let (mirror, reflected) = (named("mirror"), named("reflected"));
                assert!(seen(mirror) && !seen(reflected));
                assert!(second.iter().any(|&(a, b)| a == mirror && b == Some(reflected)));
            }
            FidelityScene::Room => assert!(first.iter().all(|m| m.is_some()), "the room is closed"),
            FidelityScene::Glass => assert!(seen(named("glass-blob"))),
            FidelityScene::Objects => {
                for m in ["fine-blob", "coarse-blob", "torus", "far-blob"] {
                    assert!(seen(named(m)), "{m} is in view");
                }
            }
        }
    }
}
