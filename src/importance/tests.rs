//! Tests of importance gathering on scenes whose outcome is known: the out-of-view caster of the paper's
//! figure 1 (shadow and silhouette importance, no view importance), the same shadow outshone by a brighter
//! light, a mesh no path reaches, a shadow seen directly, in a mirror and through a diffuse bounce, a
//! directional light over a plane (every estimate counted, exact irradiance), determinism across thread
//! counts, the combination, the files and the stage on a store.

use std::path::Path;

use glam::{Quat, Vec3};

use super::gather::{shares_edge, silhouette_pair, testing::gather_auto_from, testing::Probe};
use super::*;
use crate::generate::{figure1_layout as layout, plan, write_scene, Figure1Light, Recipe, Shape};
use crate::scene::{
    Camera as SceneCamera, Light as SceneLight, LightKind as SceneLightKind, Material as SceneMaterial, Mesh, Node,
    Projection, Scene, Transform,
};
use crate::store::{ContainerWriter, FileKind, Primitive, Store};
use crate::trace::{Exposure, Hit, MeshData, PathEnd, PathRecord, PathVertex, ProxyScene, Scatter};

// ---------------------------------------------------------------------------------------------------
// Scenes

fn opts(w: u32, h: u32, n: u32) -> GatherOptions {
    GatherOptions {
        iterations: Iterations::Fixed(n),
        width: w,
        height: h,
        seed: 7,
        max_depth: 4,
        masks: true,
        outshining: true,
        cameras: Vec::new(),
        exposure: Exposure::Auto,
        rules: GATHER_RULES,
        auto_rules: None,
        environment: None,
    }
}

fn to_trace(name: &str, shape: &Shape, primitives: &[(u64, Option<u32>)]) -> MeshData {
    let d = shape.to_mesh_data(primitives).unwrap();
    let n = d.triangles.len() as u64;
    let prims = d
        .primitives
        .iter()
        .enumerate()
        .map(|(i, &(first, material))| {
            let end = d.primitives.get(i + 1).map_or(n, |p| p.0);
            Primitive {
                material,
                first_triangle: first,
                triangle_count: end - first,
            }
        })
        .collect();
    MeshData {
        uvs: Vec::new(),
        uvs1: Vec::new(),
        colors: Vec::new(),
        name: name.to_string(),
        positions: d.positions,
        normals: d.normals,
        triangles: d.triangles,
        primitives: prims,
    }
}

/// The figure-1 scene in memory, to be changed before it becomes a proxy.
fn figure1(light: Figure1Light) -> (Scene, Vec<(u32, MeshData)>) {
    let p = plan(&Recipe::Figure1 { light, detail: 1 }).unwrap();
    let meshes = p
        .meshes
        .iter()
        .enumerate()
        .map(|(i, m)| (i as u32, to_trace(&m.name, &m.shape, &m.primitives)))
        .collect();
    (p.scene, meshes)
}

fn mesh_index(scene: &ProxyScene, name: &str) -> u32 {
    scene.meshes().iter().flatten().find(|m| m.name == name).unwrap().mesh
}

fn add_point_light(scene: &mut Scene, at: Vec3, intensity: f32) {
    scene.lights.push(SceneLight {
        name: Some("extra".into()),
        color: [1.0; 3],
        intensity,
        range: None,
        kind: SceneLightKind::Point,
    });
    let l = scene.lights.len() as u32 - 1;
    scene.nodes.push(Node {
        transform: Transform::Trs {
            translation: at.to_array(),
            rotation: [0.0, 0.0, 0.0, 1.0],
            scale: [1.0; 3],
        },
        light: Some(l),
        ..Default::default()
    });
    scene.roots.push(scene.nodes.len() as u32 - 1);
}

fn add_mesh(scene: &mut Scene, meshes: &mut Vec<(u32, MeshData)>, d: MeshData, at: Transform) -> u32 {
    scene.meshes.push(Mesh { name: d.name.clone() });
    let i = scene.meshes.len() as u32 - 1;
    meshes.push((i, d));
    scene.nodes.push(Node {
        transform: at,
        mesh: Some(i),
        ..Default::default()
    });
    scene.roots.push(scene.nodes.len() as u32 - 1);
    i
}

fn material(scene: &mut Scene, m: SceneMaterial) -> u32 {
    scene.materials.push(m);
    scene.materials.len() as u32 - 1
}

fn diffuse(a: f32) -> SceneMaterial {
    SceneMaterial {
        base_color: [a, a, a, 1.0],
        metallic: 0.0,
        roughness: 1.0,
        ..Default::default()
    }
}

fn whole(n: usize, material: u32) -> Vec<Primitive> {
    vec![Primitive {
        material: Some(material),
        first_triangle: 0,
        triangle_count: n as u64,
    }]
}

/// A parallelogram `c, c + u, c + u + v, c + v` cut into `k x k` quads; front normal `u x v`.
fn sheet(name: &str, c: Vec3, u: Vec3, v: Vec3, k: u32, material: u32) -> MeshData {
    let mut positions = Vec::new();
    for j in 0..=k {
        for i in 0..=k {
            positions.push((c + u * (i as f32 / k as f32) + v * (j as f32 / k as f32)).to_array());
        }
    }
    let at = |i: u32, j: u32| j * (k + 1) + i;
    let mut triangles = Vec::new();
    for j in 0..k {
        for i in 0..k {
            triangles.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
            triangles.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
        }
    }
    let n = triangles.len();
    MeshData {
        uvs: Vec::new(),
        uvs1: Vec::new(),
        colors: Vec::new(),
        name: name.into(),
        positions,
        normals: Vec::new(),
        triangles,
        primitives: whole(n, material),
    }
}

/// A closed box with outward faces and shared corner vertices.
fn cuboid(name: &str, lo: Vec3, hi: Vec3, material: u32) -> MeshData {
    let p: Vec<[f32; 3]> = (0..8)
        .map(|i| {
            [
                if i & 1 == 0 { lo.x } else { hi.x },
                if i & 2 == 0 { lo.y } else { hi.y },
                if i & 4 == 0 { lo.z } else { hi.z },
            ]
        })
        .collect();
    let quads = [
        [0, 2, 3, 1],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 6, 7, 3],
        [0, 4, 6, 2],
        [1, 3, 7, 5],
    ];
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    for q in quads {
        triangles.push([q[0], q[1], q[2]]);
        triangles.push([q[0], q[2], q[3]]);
    }
    let centre = (lo + hi) * 0.5;
    for t in &mut triangles {
        let [a, b, c] = t.map(|i| Vec3::from(p[i as usize]));
        if (b - a).cross(c - a).dot((a + b + c) / 3.0 - centre) < 0.0 {
            t.swap(1, 2);
        }
    }
    let n = triangles.len();
    MeshData {
        uvs: Vec::new(),
        uvs1: Vec::new(),
        colors: Vec::new(),
        name: name.into(),
        positions: p,
        normals: Vec::new(),
        triangles,
        primitives: whole(n, material),
    }
}

fn camera_node(scene: &mut Scene, transform: Transform, yfov_deg: f32) {
    scene.cameras.push(SceneCamera {
        name: None,
        projection: Projection::Perspective {
            yfov: yfov_deg.to_radians(),
            aspect_ratio: Some(4.0 / 3.0),
            znear: 0.01,
            zfar: None,
        },
    });
    scene.nodes.push(Node {
        transform,
        camera: Some(scene.cameras.len() as u32 - 1),
        ..Default::default()
    });
    scene.roots.push(scene.nodes.len() as u32 - 1);
}

/// A camera at `height` above the origin looking straight down.
fn camera_looking_down(scene: &mut Scene, height: f32, yfov_deg: f32) {
    let down = Transform::Trs {
        translation: [0.0, height, 0.0],
        rotation: Quat::from_rotation_x(-std::f32::consts::FRAC_PI_2).to_array(),
        scale: [1.0; 3],
    };
    camera_node(scene, down, yfov_deg);
}

/// A square floor in the plane y = 0, `2 half` wide, facing up, cut into `k x k` quads.
fn floor_sheet(half: f32, k: u32, material: u32) -> MeshData {
    sheet(
        "floor",
        Vec3::new(-half, 0.0, half),
        Vec3::new(2.0 * half, 0.0, 0.0),
        Vec3::new(0.0, 0.0, -2.0 * half),
        k,
        material,
    )
}

fn proxy(scene: &Scene, meshes: Vec<(u32, MeshData)>) -> ProxyScene {
    ProxyScene::from_meshes(scene, meshes).unwrap()
}

/// World-space normals of a mesh's faces through its first instance.
fn world_normals(scene: &ProxyScene, mesh: u32) -> (Vec<Vec3>, Vec<Vec3>) {
    let ii = scene.instances().iter().position(|i| i.mesh == mesh).unwrap() as u32;
    let m = scene.mesh(mesh).unwrap();
    (0..m.face_count() as u32)
        .map(|f| {
            let [a, b, c] = scene.face_vertices_world(ii, f);
            ((b - a).cross(c - a).normalize_or_zero(), (a + b + c) / 3.0)
        })
        .unzip()
}

/// Whether any primary ray through a pixel centre hits `mesh`.
fn seen_by_camera(scene: &ProxyScene, mesh: u32, w: u32, h: u32) -> bool {
    let cam = scene.camera(w as f32 / h as f32);
    (0..h).any(|y| {
        (0..w).any(|x| {
            let r = cam.generate_ray(w, h, x as f32 + 0.5, y as f32 + 0.5);
            scene
                .closest_hit(&r, 0.0, f32::INFINITY)
                .is_some_and(|hit| hit.mesh == mesh)
        })
    })
}

fn bits(imp: &Importance) -> Vec<u64> {
    let mut v = vec![imp.e_mean.to_bits(), imp.l_mean.to_bits(), imp.d_mean.to_bits()];
    for m in imp.meshes.iter().flatten() {
        v.push(m.shadow.to_bits());
        v.extend(m.view.iter().map(|x| x.to_bits()));
        v.extend(m.irradiance.iter().map(|x| x.to_bits()));
        v.extend(m.silhouette.iter().map(|x| x.to_bits()));
        v.extend(m.estimates.iter().map(|x| x.to_bits()));
        v.extend(&m.counts);
    }
    v
}

// ---------------------------------------------------------------------------------------------------
// Figure 1: the out-of-view caster

fn check_caster(light: Figure1Light) {
    let dir = tempfile::tempdir().unwrap();
    write_scene(&Recipe::Figure1 { light, detail: 1 }, dir.path(), &Default::default()).unwrap();
    let store = Store::open(dir.path()).unwrap();
    let scene = ProxyScene::load(&store, None).unwrap();
    let o = opts(64, 48, 6);
    let imp = gather(&scene, &o).unwrap();
    let caster = mesh_index(&scene, "caster");
    let visible = mesh_index(&scene, "visible");
    let floor = mesh_index(&scene, "floor");
    assert!(
        !seen_by_camera(&scene, caster, 64, 48),
        "the caster must be out of view"
    );
    let c = imp.mesh(caster).unwrap();
    let v = imp.mesh(visible).unwrap();
    assert!(c.shadow > 0.0, "{light:?}: the caster's shadow is seen");
    assert!(c.silhouette_sum() > 0.0, "{light:?}: silhouette found");
    // No camera ray sees the caster: what view importance it has comes from bounced paths, weighted down
    // by the sharpness of a diffuse bounce (eq. 5).
    assert!(
        c.view_sum() < 5e-3 * v.view_sum(),
        "{} vs {}",
        c.view_sum(),
        v.view_sum()
    );
    // The floor occludes nothing that is seen.
    assert_eq!(imp.mesh(floor).unwrap().shadow, 0.0);
    assert_eq!(imp.mesh(floor).unwrap().silhouette_sum(), 0.0);
    // The silhouette as seen from the light: faces whose normals are near perpendicular to it.
    let (normals, centres) = world_normals(&scene, caster);
    let grazing = |f: usize| normals[f].dot((layout::LIGHT - centres[f]).normalize()).abs() < 0.5;
    let (mut near, mut all) = (0.0, 0.0);
    for (f, s) in c.silhouette.iter().enumerate() {
        all += s;
        if grazing(f) {
            near += s;
        }
    }
    // Faces next to a silhouette edge of a 16-sided tube are within 30 degrees of perpendicular to the light
    // (the area light's extent included), and they are a minority of the faces.
    let edge_faces = (0..normals.len()).filter(|&f| grazing(f)).count();
    assert!(near > 0.95 * all, "{light:?}: {near} of {all} on silhouette faces");
    assert!(
        edge_faces < normals.len() / 2,
        "{edge_faces} of {} faces",
        normals.len()
    );
    let masks = imp.masks.as_ref().unwrap();
    assert!(masks.silhouette.iter().any(|&n| n > 0));
    assert!(masks.shadow.iter().filter(|&&n| n > 0).count() > 20);
    assert_eq!(masks.outshone.iter().sum::<u32>(), 0, "one light: nothing outshines it");
}

#[test]
fn an_out_of_view_caster_gets_shadow_and_silhouette_importance() {
    check_caster(Figure1Light::Point);
    check_caster(Figure1Light::Area);
}

#[test]
fn a_shadow_outshone_by_a_brighter_light_gives_no_shadow_importance() {
    let (mut sc, meshes) = figure1(Figure1Light::Point);
    // 1000 times the figure's light, near the shadow, where the caster blocks none of it: the dim light's
    // shadow is a 0.1% change of the radiance there, far under the 2% threshold at any exposure (at a
    // fixed EV 0 a far weaker light did it by saturating the display).
    add_point_light(
        &mut sc,
        layout::SHADOW + Vec3::new(0.0, 2.0, 2.5),
        1000.0 * layout::POINT_INTENSITY,
    );
    let scene = proxy(&sc, meshes);
    let caster = mesh_index(&scene, "caster");
    let o = opts(64, 48, 8);
    let control = gather(
        &scene,
        &GatherOptions {
            outshining: false,
            ..o.clone()
        },
    )
    .unwrap();
    let imp = gather(&scene, &o).unwrap();
    let before = control.mesh(caster).unwrap();
    let after = imp.mesh(caster).unwrap();
    // (The dim light is picked for 1 in 1001 estimates, so the control finds few silhouettes.)
    assert!(before.shadow > 0.0, "the control sees the shadow");
    assert!(
        after.shadow <= 1e-3 * before.shadow,
        "{} vs {}",
        after.shadow,
        before.shadow
    );
    assert_eq!(after.silhouette_sum(), 0.0);
    let masks = imp.masks.as_ref().unwrap();
    assert!(masks.outshone.iter().any(|&n| n > 0));
}

#[test]
fn a_mesh_no_path_reaches_gets_nothing() {
    let (mut sc, mut meshes) = figure1(Figure1Light::Point);
    let m = material(&mut sc, diffuse(0.7));
    let ball = Shape::UvSphere {
        radius: 0.5,
        segments: 12,
        rings: 6,
    };
    // Behind the camera and far below the floor: every line from above the floor to it crosses the
    // floor, so no path can reach it, and it shadows nothing.
    let at = Transform::Trs {
        translation: [0.0, -200.0, 40.0],
        rotation: [0.0, 0.0, 0.0, 1.0],
        scale: [1.0; 3],
    };
    let i = add_mesh(&mut sc, &mut meshes, to_trace("ball", &ball, &[(0, Some(m))]), at);
    let scene = proxy(&sc, meshes);
    let imp = gather(&scene, &opts(48, 36, 4)).unwrap();
    let b = imp.mesh(i).unwrap();
    assert_eq!(b.face_count(), scene.mesh(i).unwrap().face_count());
    assert!(b.view.iter().all(|&x| x == 0.0));
    assert!(b.irradiance.iter().all(|&x| x == 0.0));
    assert!(b.estimates.iter().all(|&x| x == 0.0));
    assert!(b.silhouette.iter().all(|&x| x == 0.0));
    assert_eq!(b.shadow, 0.0);
    let areas = face_areas(&scene.mesh(i).unwrap().positions, &scene.mesh(i).unwrap().triangles);
    assert_eq!(b.budget(&areas, &Weights::default()).unwrap(), 0.0);
    // The rest of the scene did get importance.
    let floor = mesh_index(&scene, "floor");
    assert!(imp.mesh(floor).unwrap().view_sum() > 0.0);
}

// ---------------------------------------------------------------------------------------------------
// Sharpness: a shadow seen directly, in a mirror, through a diffuse bounce

/// A box casting a shadow on the floor under a point light, and a wall at z = -6 that is a mirror or
/// diffuse. With `direct` the camera looks at the shadow; otherwise it looks at the wall with the shadow
/// behind it, so it sees the shadow only in the wall.
fn shadow_scene(wall_mirror: bool, direct: bool) -> (ProxyScene, u32) {
    let mut sc = Scene::default();
    let grey = material(&mut sc, diffuse(0.8));
    let wall_m = if wall_mirror {
        material(
            &mut sc,
            SceneMaterial {
                base_color: [0.9, 0.9, 0.9, 1.0],
                metallic: 1.0,
                roughness: 0.0,
                ..Default::default()
            },
        )
    } else {
        grey
    };
    let mut meshes = Vec::new();
    add_mesh(&mut sc, &mut meshes, floor_sheet(10.0, 4, grey), Transform::IDENTITY);
    let b = cuboid("box", Vec3::new(-0.5, 2.5, -0.5), Vec3::new(0.5, 3.5, 0.5), grey);
    let occluder = add_mesh(&mut sc, &mut meshes, b, Transform::IDENTITY);
    let wall = sheet(
        "wall",
        Vec3::new(-4.0, 0.0, -6.0),
        Vec3::new(8.0, 0.0, 0.0),
        Vec3::new(0.0, 4.0, 0.0),
        2,
        wall_m,
    );
    add_mesh(&mut sc, &mut meshes, wall, Transform::IDENTITY);
    add_point_light(&mut sc, Vec3::new(0.0, 6.0, 0.0), 60.0);
    let (eye, target) = if direct {
        (Vec3::new(0.0, 4.0, 5.0), Vec3::new(0.0, 0.0, 0.0))
    } else {
        (Vec3::new(0.0, 2.5, -3.0), Vec3::new(0.0, 1.3, -6.0))
    };
    camera_node(&mut sc, crate::generate::look_at(eye, target), 50.0);
    (proxy(&sc, meshes), occluder)
}

#[test]
fn a_shadow_seen_through_a_diffuse_bounce_counts_far_less_than_one_seen_directly_or_in_a_mirror() {
    let o = GatherOptions {
        max_depth: 3,
        ..opts(64, 48, 6)
    };
    let run = |mirror: bool, direct: bool| {
        let (s, occ) = shadow_scene(mirror, direct);
        let imp = gather(&s, &o).unwrap();
        let m = imp.mesh(occ).unwrap().clone();
        (m.shadow, m.silhouette_sum(), m.irradiance.iter().sum::<f64>())
    };
    let (iss_direct, sil_direct, e_direct) = run(false, true);
    let (iss_mirror, sil_mirror, e_mirror) = run(true, false);
    let (iss_diffuse, sil_diffuse, e_diffuse) = run(false, false);
    assert!(iss_direct > 0.0 && iss_mirror > 0.0 && iss_diffuse > 0.0);
    assert!(sil_direct > 0.0 && sil_mirror > 0.0);
    assert!(iss_diffuse < 0.05 * iss_mirror, "{iss_diffuse} vs mirror {iss_mirror}");
    assert!(iss_diffuse < 0.05 * iss_direct, "{iss_diffuse} vs direct {iss_direct}");
    assert!(sil_diffuse < 0.05 * sil_mirror, "{sil_diffuse} vs mirror {sil_mirror}");
    // The box's own irradiance importance too (sharpness weights it, gather.rs): its lit top, seen in the
    // mirror, counts; reached only off the diffuse wall, it counts far less.
    assert!(e_mirror > 0.0 && e_diffuse > 0.0, "{e_mirror} {e_diffuse}");
    assert!(e_diffuse < 0.05 * e_mirror, "{e_diffuse} vs mirror {e_mirror}");
    assert!(e_direct > 0.0);
}

/// A box under a point light with, when `second`, a smaller one in its shadow between it and the floor;
/// the camera looks low over the floor at the shadows and sees neither box.
fn stacked_scene(second: bool) -> (ProxyScene, u32, Option<u32>) {
    let mut sc = Scene::default();
    let grey = material(&mut sc, diffuse(0.8));
    let mut meshes = Vec::new();
    add_mesh(&mut sc, &mut meshes, floor_sheet(10.0, 4, grey), Transform::IDENTITY);
    let upper = cuboid("upper", Vec3::new(-0.5, 2.5, -0.5), Vec3::new(0.5, 3.5, 0.5), grey);
    let upper = add_mesh(&mut sc, &mut meshes, upper, Transform::IDENTITY);
    let lower = second.then(|| {
        let b = cuboid("lower", Vec3::new(-0.3, 1.3, -0.3), Vec3::new(0.3, 1.8, 0.3), grey);
        add_mesh(&mut sc, &mut meshes, b, Transform::IDENTITY)
    });
    add_point_light(&mut sc, Vec3::new(0.0, 6.0, 0.0), 60.0);
    camera_node(
        &mut sc,
        crate::generate::look_at(Vec3::new(0.0, 0.6, 6.0), Vec3::ZERO),
        20.0,
    );
    (proxy(&sc, meshes), upper, lower)
}

#[test]
fn an_occluder_with_another_behind_it_casts_no_shadow_importance_there() {
    // The third check (ALGORITHM.md section 3.4): a shadow ray that leaves the upper box's back and meets
    // the lower box before the floor is no shadow of the upper box's silhouette alone, so it counts for
    // neither. Direct light only (depth 1), so that the two scenes trace the same camera paths and
    // differ only in what the shadow rays meet (their bounces end where they land); neither box is in
    // view.
    let o = GatherOptions {
        max_depth: 1,
        ..opts(64, 48, 4)
    };
    let (alone, upper, _) = stacked_scene(false);
    let (stacked, upper2, lower) = stacked_scene(true);
    assert_eq!(upper, upper2);
    let lower = lower.unwrap();
    let a = gather(&alone, &o).unwrap();
    let b = gather(&stacked, &o).unwrap();
    let (ua, ub, lb) = (a.mesh(upper).unwrap(), b.mesh(upper).unwrap(), b.mesh(lower).unwrap());
    // Every shadow ray through the lower box crosses the upper one first.
    assert_eq!((lb.shadow, lb.silhouette_sum()), (0.0, 0.0));
    // The upper box keeps the shadow where nothing lies behind it and loses the part behind which the
    // lower box lies (without the check it would keep it all: the camera paths are the same). Its
    // silhouette, at its rim, is outside the lower box's shadow and so exactly as before.
    assert!(
        ub.shadow > 0.5 * ua.shadow && ub.shadow < 0.95 * ua.shadow,
        "{} of {}",
        ub.shadow,
        ua.shadow
    );
    assert_eq!(ub.silhouette_sum(), ua.silhouette_sum());
}

// ---------------------------------------------------------------------------------------------------
// A directional light over a plane: exact irradiance, every estimate counted

fn directional_scene(with_box: bool) -> (ProxyScene, u32, Option<u32>) {
    let mut sc = Scene::default();
    let grey = material(&mut sc, diffuse(0.5));
    let mut meshes = Vec::new();
    let plane = sheet(
        "plane",
        Vec3::new(-4.0, 0.0, 4.0),
        Vec3::new(8.0, 0.0, 0.0),
        Vec3::new(0.0, 0.0, -8.0),
        4,
        grey,
    );
    let p = add_mesh(&mut sc, &mut meshes, plane, Transform::IDENTITY);
    let b = with_box.then(|| {
        let b = cuboid("box", Vec3::new(-0.3, 0.5, -0.3), Vec3::new(0.3, 1.1, 0.3), grey);
        add_mesh(&mut sc, &mut meshes, b, Transform::IDENTITY)
    });
    // Light travelling 60 degrees off the plane's normal: cos = 1/2, so J = E0 cos (1 - cos) = E0 / 4.
    let travel = Vec3::new(60f32.to_radians().sin(), -0.5, 0.0);
    sc.lights.push(SceneLight {
        name: None,
        color: [1.0; 3],
        intensity: 2.0,
        range: None,
        kind: SceneLightKind::Directional,
    });
    sc.nodes.push(Node {
        transform: Transform::Trs {
            translation: [0.0, 5.0, 0.0],
            rotation: Quat::from_rotation_arc(Vec3::NEG_Z, travel.normalize()).to_array(),
            scale: [1.0; 3],
        },
        light: Some(0),
        ..Default::default()
    });
    sc.roots.push(sc.nodes.len() as u32 - 1);
    // Straight down from 3 m: every camera ray hits the plane (or the box).
    camera_looking_down(&mut sc, 3.0, 60.0);
    (proxy(&sc, meshes), p, b)
}

#[test]
fn a_directional_light_counts_every_estimate_and_shadows_only_where_occluded() {
    let o = GatherOptions {
        max_depth: 1,
        ..opts(32, 24, 3)
    };
    let (s, plane, _) = directional_scene(false);
    let imp = gather(&s, &o).unwrap();
    let p = imp.mesh(plane).unwrap();
    assert_eq!(p.estimate_count(), (32 * 24 * 3) as f64, "one estimate per camera hit");
    assert_eq!(p.shadow, 0.0, "an unoccluded directional light shadows nothing");
    for f in 0..p.face_count() {
        if p.estimates[f] > 0.0 {
            let mean = p.irradiance[f] / p.estimates[f];
            assert!((mean - 0.5).abs() < 1e-5, "face {f}: {mean}");
        }
    }
    assert!((imp.e_mean - 0.5).abs() < 1e-5);
    // D_mean, which ISS_M is divided by, is the irradiance without the view factor: E0 cos = 1.
    assert!((imp.d_mean - 1.0).abs() < 1e-5, "{}", imp.d_mean);
    // The camera looks straight down at the plane: the view angle term is small for every hit (at most
    // 1 - cos of the image corner's angle, about 37 degrees).
    let per_hit = p.view_sum() / (32 * 24 * 3) as f64;
    assert!(per_hit > 0.0 && per_hit < 0.2, "{per_hit}");

    let (s, plane, b) = directional_scene(true);
    let imp = gather(&s, &o).unwrap();
    let b = imp.mesh(b.unwrap()).unwrap();
    let p = imp.mesh(plane).unwrap();
    // Shadowed estimates are counted too: still one per camera hit.
    assert_eq!(p.estimate_count() + b.estimate_count(), (32 * 24 * 3) as f64);
    assert!(b.shadow > 0.0 && b.silhouette_sum() > 0.0);
    assert_eq!(p.shadow, 0.0);
    // Every occluded estimate that counted adds dE = E0 cos = 1 (a directional light: no penumbra), and the
    // budget's shadow term divides by D_mean.
    let counted: u32 = imp.masks.as_ref().unwrap().shadow.iter().sum();
    assert!(
        (b.shadow - counted as f64).abs() < 1e-3 * b.shadow,
        "{} vs {counted}",
        b.shadow
    );
    let areas = vec![1.0; b.face_count()];
    let w = Weights::default();
    let term = b.budget(&areas, &w).unwrap() - b.mass(&areas, &w).unwrap();
    let want = b.shadow / (b.paths() * imp.d_mean);
    assert!((term - want).abs() < 1e-9 * want, "{term} vs {want}");
    // Shadowed faces of the plane average below the unshadowed irradiance.
    let lowest = (0..p.face_count())
        .filter(|&f| p.estimates[f] > 0.0)
        .map(|f| p.irradiance[f] / p.estimates[f])
        .fold(f64::INFINITY, f64::min);
    assert!(lowest < 0.45, "{lowest}");
}

// ---------------------------------------------------------------------------------------------------
// The observer on hand-made paths

fn vertex(face: u32, beta: f32, scatter: Option<Scatter>) -> PathVertex {
    PathVertex {
        hit: Hit {
            t: 1.0,
            instance: 0,
            mesh: 0,
            face,
            u: 0.2,
            v: 0.3,
        },
        position: Vec3::ZERO,
        normal: Vec3::Z,
        geometric_normal: Vec3::Z,
        material: 0,
        w_in: -Vec3::Z,
        beta: Vec3::splat(beta),
        sharpness: 1.0,
        emitted: Vec3::ZERO,
        direct: Vec3::ZERO,
        scatter,
    }
}

fn scatter(wi: Vec3, pdf: f32, survival: f32, weight: f32) -> Scatter {
    Scatter {
        wi,
        f_cos: Vec3::splat(weight * pdf * survival),
        pdf,
        delta: false,
        transmission: false,
        rho: 0.1,
        survival,
        weight: Vec3::splat(weight),
    }
}

#[test]
fn walking_back_finds_the_indirect_irradiance_and_roulette_loses_nothing() {
    let w0 = Vec3::new(0.6, 0.0, 0.8);
    let w1 = Vec3::new(0.0, 0.8, 0.6);
    let mut v0 = vertex(0, 1.0, Some(scatter(w0, 0.5, 1.0, 0.7)));
    let mut v1 = vertex(1, 0.7, Some(scatter(w1, 0.25, 0.5, 0.9)));
    // After a bounce the path's sharpness is lower; it scales the vertex's irradiance importance.
    v1.sharpness = 0.25;
    let mut v2 = vertex(2, 0.63, None);
    v0.direct = Vec3::splat(0.1);
    v1.emitted = Vec3::splat(0.2);
    v1.direct = Vec3::splat(0.3);
    v2.direct = Vec3::splat(0.4);
    let mut path = PathRecord {
        vertices: vec![v0, v1, v2],
        end: PathEnd::RussianRoulette,
        ..Default::default()
    };
    let mut p = Probe::new();
    p.end_path(&path);
    // Arriving at v1 along w1: what v2 sent back (its direct light); at v0 along w0: v1's emission, direct
    // light and what it passed on from v2.
    let l1 = 0.4f64;
    let l0 = 0.2 + 0.3 + 0.9 * l1;
    let j1 = 0.25 * 0.7 * l1 * (0.6 / (0.25 * 0.5)) * (1.0 - 0.6);
    let j0 = 1.0 * l0 * (0.8 / 0.5) * (1.0 - 0.8);
    let (_, e0, m0) = p.face(0, 0).unwrap();
    let (_, e1, m1) = p.face(0, 1).unwrap();
    assert!((e0 - j0).abs() < 1e-6 * j0, "{e0} vs {j0}");
    // Each estimate weighs its sharpness in the sum and in the count: E_T / M_T stays j1.
    assert!((e1 - 0.25 * j1).abs() < 1e-6 * j1, "{e1} vs {j1}");
    // The vertex where roulette ended the path made an estimate (its direct light; zero indirect).
    assert_eq!((m0, m1, p.face(0, 2).unwrap().2), (1.0, 0.25, 1.0));
    // C_T counts each estimate one, whatever its sharpness.
    assert_eq!([0, 1, 2].map(|f| p.count(0, f)), [Some(1); 3]);
    // A vertex at the depth limit gathers nothing and counts no estimate.
    path.end = PathEnd::MaxDepth;
    let mut q = Probe::new();
    q.end_path(&path);
    assert!(q.face(0, 2).is_none());
    assert_eq!(q.face(0, 1).unwrap().2, 0.25);
    assert_eq!(q.count(0, 1), Some(1));
}

/// A proxy of one mesh of these faces (one grey material), and a hit on its face `f`.
fn hand_made_faces(positions: Vec<[f32; 3]>, triangles: Vec<[u32; 3]>) -> (ProxyScene, impl Fn(u32) -> Hit) {
    let mut sc = Scene::default();
    let grey = material(&mut sc, diffuse(0.5));
    let n = triangles.len();
    let d = MeshData {
        uvs: Vec::new(),
        uvs1: Vec::new(),
        colors: Vec::new(),
        name: "m".into(),
        positions,
        normals: Vec::new(),
        triangles,
        primitives: whole(n, grey),
    };
    let mut meshes = Vec::new();
    add_mesh(&mut sc, &mut meshes, d, Transform::IDENTITY);
    let hit = |face| Hit {
        t: 1.0,
        instance: 0,
        mesh: 0,
        face,
        u: 0.3,
        v: 0.3,
    };
    (proxy(&sc, meshes), hit)
}

#[test]
fn faces_share_an_edge_by_index_or_by_position() {
    // Faces 0 and 1 share the edge 1-2 by index; face 2 shares an edge with face 1 only through split
    // vertices 4, 5 (copies of 2 and 3); face 3 touches face 0 at one corner.
    let (s, hit) = hand_made_faces(
        vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.5, 2.0, 0.0],
            [-1.0, -1.0, 0.0],
            [-1.0, 0.0, 0.0],
        ],
        vec![[0, 1, 2], [1, 3, 2], [4, 5, 6], [0, 7, 8]],
    );
    assert!(shares_edge(&s, &hit(0), &hit(1)));
    assert!(shares_edge(&s, &hit(1), &hit(2)));
    assert!(!shares_edge(&s, &hit(0), &hit(3)));
    assert!(
        !shares_edge(&s, &hit(0), &hit(2)),
        "one shared corner (2 = 4) is no edge"
    );
    assert!(!shares_edge(&s, &hit(0), &hit(9)), "a face that does not exist");
    // Every pair above is coplanar: none is a silhouette.
    for (a, b) in [(0, 1), (1, 2), (0, 3), (0, 2)] {
        assert!(!silhouette_pair(&s, &hit(a), &hit(b)), "{a} {b}");
    }
}

/// The first two faces a shadow ray meets are a silhouette only where they fold: a face's coplanar
/// double (a double-sided sheet) and coplanar neighbours are not (issue 14: every ray through such a
/// sheet counted as one); a fold is, and so is a fold across split vertices.
#[test]
fn a_silhouette_needs_a_fold_not_a_double_sided_sheet() {
    // 0 and its reversed double 1; 2 folds up from 0 along 1-2; 3 the same fold through copies.
    let (s, hit) = hand_made_faces(
        vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 1.0, 1.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
        ],
        vec![[0, 1, 2], [0, 2, 1], [1, 3, 2], [4, 3, 5]],
    );
    assert!(shares_edge(&s, &hit(0), &hit(1)));
    assert!(!silhouette_pair(&s, &hit(0), &hit(1)), "a double-sided face");
    assert!(!silhouette_pair(&s, &hit(0), &hit(0)), "one face");
    assert!(silhouette_pair(&s, &hit(0), &hit(2)));
    assert!(silhouette_pair(&s, &hit(1), &hit(3)));
}

/// The silhouette test takes faces that share one corner or an edge, by index or by position, and fold
/// (GATHER_RULES 6; the paper asks for an edge): a ray that enters and leaves through faces around one
/// corner grazes the surface as closely. Faces apart, coplanar ones and a face's double are not.
#[test]
fn a_silhouette_is_found_at_a_shared_corner_where_the_faces_fold() {
    // 0 lies in z = 0; 1 folds up from it at corner 0 alone; 2 the same fold through a copy (5) of
    // corner 0; 3 shares corner 0 and lies in z = 0 too; 4 is apart; 5 is 0's reversed double.
    let (s, hit) = hand_made_faces(
        vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [-1.0, 0.0, 1.0],
            [0.0, -1.0, 1.0],
            [0.0, 0.0, 0.0],
            [-1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0],
            [5.0, 5.0, 0.0],
            [6.0, 5.0, 1.0],
            [5.0, 6.0, 0.0],
        ],
        vec![[0, 1, 2], [0, 3, 4], [5, 3, 4], [0, 6, 7], [8, 9, 10], [0, 2, 1]],
    );
    assert!(!shares_edge(&s, &hit(0), &hit(1)), "one corner");
    assert!(silhouette_pair(&s, &hit(0), &hit(1)), "a fold at one corner");
    assert!(silhouette_pair(&s, &hit(1), &hit(0)), "either order");
    assert!(silhouette_pair(&s, &hit(0), &hit(2)), "a fold at a corner's copy");
    assert!(!silhouette_pair(&s, &hit(0), &hit(3)), "coplanar at one corner");
    assert!(!silhouette_pair(&s, &hit(0), &hit(4)), "apart");
    assert!(!silhouette_pair(&s, &hit(0), &hit(5)), "a face's double");
    assert!(!silhouette_pair(&s, &hit(0), &hit(9)), "a face that does not exist");
}

/// End to end: a double-sided sheet between a point light and the floor the camera sees casts a shadow
/// (shadow importance) but has no silhouette faces, where a closed box in its place has.
#[test]
fn a_double_sided_sheet_casts_a_shadow_without_silhouettes() {
    let build = |double_sided: bool| {
        let mut sc = Scene::default();
        let grey = material(&mut sc, diffuse(0.8));
        let mut meshes = Vec::new();
        let floor = sheet(
            "floor",
            Vec3::new(-10.0, 0.0, 10.0),
            Vec3::new(20.0, 0.0, 0.0),
            Vec3::new(0.0, 0.0, -20.0),
            4,
            grey,
        );
        add_mesh(&mut sc, &mut meshes, floor, Transform::IDENTITY);
        let occluder = if double_sided {
            let mut d = sheet(
                "card",
                Vec3::new(-0.5, 3.0, 0.5),
                Vec3::new(1.0, 0.0, 0.0),
                Vec3::new(0.0, 0.0, -1.0),
                4,
                grey,
            );
            let back: Vec<[u32; 3]> = d.triangles.iter().map(|t| [t[0], t[2], t[1]]).collect();
            d.triangles.extend(back);
            d.primitives = whole(d.triangles.len(), grey);
            d
        } else {
            cuboid("card", Vec3::new(-0.5, 2.9, -0.5), Vec3::new(0.5, 3.1, 0.5), grey)
        };
        let o = add_mesh(&mut sc, &mut meshes, occluder, Transform::IDENTITY);
        add_point_light(&mut sc, Vec3::new(0.0, 6.0, 0.0), 60.0);
        camera_node(
            &mut sc,
            crate::generate::look_at(Vec3::new(0.0, 4.0, 5.0), Vec3::ZERO),
            50.0,
        );
        (proxy(&sc, meshes), o)
    };
    for double_sided in [true, false] {
        let (scene, o) = build(double_sided);
        let imp = gather(&scene, &opts(64, 48, 8)).unwrap();
        let m = imp.mesh(o).unwrap();
        assert!(m.shadow > 0.0, "double-sided {double_sided}: the shadow is seen");
        if double_sided {
            assert_eq!(m.silhouette_sum(), 0.0);
        } else {
            assert!(m.silhouette_sum() > 0.0, "the box's rim is a silhouette");
        }
    }
}

#[test]
fn the_penumbra_projects_the_lights_edges() {
    use crate::trace::LightShape;
    // A right triangle with legs 2 and 1 in the XY plane.
    let tri = LightShape::Triangle([Vec3::ZERO, Vec3::new(2.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0)]);
    // Looking down its normal every edge keeps its length: the shortest is 1.
    assert!((light_extent(&tri, Vec3::Z) - 1.0).abs() < 1e-6);
    // Along the long leg that leg vanishes (an edge, not a point: the projection is e - r (r.e)).
    assert!(light_extent(&tri, Vec3::X).abs() < 1e-6);
    // Along Y the short leg vanishes, the long one keeps 2.
    assert!(light_extent(&tri, Vec3::Y).abs() < 1e-6);
    assert_eq!(light_extent(&LightShape::Point, Vec3::Z), 0.0);
    assert_eq!(light_extent(&LightShape::Directional, Vec3::Z), 0.0);
    // Intercept theorem: occluder 1 from the light, receiver 3 beyond it: d = a * 3 / 1.
    let (y, h1, z) = (Vec3::ZERO, Vec3::new(0.0, 0.0, -1.0), Vec3::new(0.0, 0.0, -4.0));
    assert!((penumbra_weight(0.5, y, h1, z) - 1.0 / (2.5 * 2.5)).abs() < 1e-6);
    assert_eq!(penumbra_weight(0.0, y, h1, z), 1.0);
    assert_eq!(penumbra_weight(0.5, y, y, z), 0.0, "occluder on the light");
}

// ---------------------------------------------------------------------------------------------------
// Determinism

#[test]
fn a_seed_gives_bit_identical_importance_for_any_thread_count() {
    let (sc, meshes) = figure1(Figure1Light::Area);
    let scene = proxy(&sc, meshes);
    let o = opts(40, 30, 3);
    let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
    let one = pool(1).install(|| gather(&scene, &o).unwrap());
    let two = pool(2).install(|| gather(&scene, &o).unwrap());
    assert_eq!(bits(&one), bits(&two));
    assert_eq!(one.masks, two.masks);
    assert_eq!(one, two);
    let other = gather(&scene, &GatherOptions { seed: 8, ..o }).unwrap();
    assert_ne!(bits(&one), bits(&other));
}

/// The camera passes' lists of triangles per pixel (`trace::primary`) change no bit of the importance:
/// gathered with them and without (no scratch budget for them), on the point-lit figure-1 scene and on it
/// seen from inside a box (triangles behind and beside the eye), the result is the same.
#[test]
fn per_pixel_lists_of_camera_triangles_change_no_bit() {
    let (sc, meshes) = figure1(Figure1Light::Point);
    let mut inside = sc.clone();
    let mut inside_meshes = meshes.clone();
    let white = material(&mut inside, diffuse(0.6));
    let room = cuboid("room", Vec3::splat(-40.0), Vec3::splat(40.0), white);
    add_mesh(&mut inside, &mut inside_meshes, room, Transform::IDENTITY);
    for (sc, meshes) in [(sc, meshes), (inside, inside_meshes)] {
        let mut scene = proxy(&sc, meshes);
        let o = opts(48, 36, 3);
        let rays = scene.camera(48.0 / 36.0).pixel_rays(48, 36);
        assert!(crate::trace::primary::PrimaryLists::build(&scene, &rays, scene.scratch_budget()).is_some());
        let listed = gather(&scene, &o).unwrap();
        scene.set_scratch_budget(0);
        let traversed = gather(&scene, &o).unwrap();
        assert_eq!(bits(&listed), bits(&traversed));
        assert_eq!(listed, traversed);
    }
}

/// Threads hand their bands in as they finish them, and whoever hands in the band the merge waits for
/// merges: on an image of many more bands than run ahead of the merge, every thread count still sums the
/// bands in band order (floating-point sums in another order would differ in their last bits).
#[test]
fn bands_finished_out_of_order_are_merged_in_band_order() {
    let (sc, meshes) = figure1(Figure1Light::Area);
    let scene = proxy(&sc, meshes);
    // 60 bands of 4 rows: more than the 4 per thread a thread may run ahead.
    let o = opts(16, 240, 2);
    let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
    let one = pool(1).install(|| gather(&scene, &o).unwrap());
    for n in [2, 3, 5] {
        let many = pool(n).install(|| gather(&scene, &o).unwrap());
        assert_eq!(bits(&one), bits(&many), "{n} threads");
        assert_eq!(one, many, "{n} threads");
    }
}

/// Every estimate `M_T` weighs is counted once in `C_T`: a face has counts exactly where it has
/// estimate weight, and at least as many as that weight (a sharpness is at most 1).
#[test]
fn every_estimate_is_counted_once() {
    let (sc, meshes) = figure1(Figure1Light::Area);
    let scene = proxy(&sc, meshes);
    let imp = gather(&scene, &opts(40, 30, 3)).unwrap();
    let mut counted = 0;
    for m in imp.meshes.iter().flatten() {
        assert_eq!(m.counts.len(), m.face_count());
        for (i, (&c, &w)) in m.counts.iter().zip(&m.estimates).enumerate() {
            assert_eq!(c > 0, w > 0.0, "mesh {} face {i}: {c} estimates of weight {w}", m.mesh);
            assert!(
                w <= c as f64 * (1.0 + 1e-9),
                "mesh {} face {i}: {c} estimates of weight {w}",
                m.mesh
            );
            counted += c;
        }
    }
    assert!(counted > 0);
}

// ---------------------------------------------------------------------------------------------------
// Combination

fn hand_made() -> MeshImportance {
    MeshImportance {
        iterations: 4,
        e_mean: 2.0,
        l_mean: 0.5,
        d_mean: 1.5,
        shadow: 3.0,
        view: vec![8.0, 0.0, 2.0],
        irradiance: vec![6.0, 0.0, 1.0],
        estimates: vec![3.0, 0.0, 2.0],
        silhouette: vec![1.0, 0.0, 4.0],
        ..MeshImportance::zeroed(0, 3)
    }
}

/// A face's irradiance mean is shrunk toward the pooled mean of the faces around its corners by one
/// estimate against its own count `C_T`: a face no path reached between lit faces gets their mean (not
/// 0), one of many estimates keeps nearly its own, and importance without counts keeps `E_T / M_T`.
#[test]
fn irradiance_means_borrow_from_the_ring_by_one_estimate() {
    let strip = [[0, 1, 2], [1, 2, 3], [2, 3, 4]];
    let m = MeshImportance {
        irradiance: vec![4.0, 0.0, 8.0],
        estimates: vec![2.0, 0.0, 2.0],
        counts: vec![1, 0, 4],
        ..MeshImportance::zeroed(0, 3)
    };
    // Per vertex (sum E, sum M): v0 (4, 2), v1 (4, 2), v2 (12, 4), v3 (8, 2), v4 (8, 2). Rings: face 0
    // v0 + v1 + v2 = 20 / 8, face 1 24 / 8, face 2 28 / 8. Face 0 (1 * 4/2 + 2.5) / 2; face 1, no
    // estimate of its own, its ring; face 2 (4 * 8/2 + 3.5) / 5.
    assert_eq!(m.irradiance_means(&strip), vec![2.25, 3.0, 19.5 / 5.0]);
    // A thousand times the estimates: the faces keep their own means (2 and 4) within 1e-3.
    let many = MeshImportance {
        counts: vec![1000, 0, 4000],
        ..m.clone()
    };
    let e = many.irradiance_means(&strip);
    assert!((e[0] - 2.0).abs() < 1e-3 && (e[2] - 4.0).abs() < 1e-3, "{e:?}");
    assert_eq!(e[1], 3.0);
    // Importance gathered without counts: the plain means, a missed face 0.
    let old = MeshImportance {
        counts: Vec::new(),
        ..m.clone()
    };
    assert_eq!(old.irradiance_means(&strip), vec![2.0, 0.0, 4.0]);
    // No estimate anywhere around: nothing to borrow.
    assert_eq!(MeshImportance::zeroed(0, 3).irradiance_means(&strip), vec![0.0; 3]);
    // The density takes the shrunk mean: with no view or silhouette terms, `lambda E~_T / E_mean` per
    // unit area, so faces 1 and 0 are as 3 to 2.25; without counts face 1 has none.
    let lit = MeshImportance {
        iterations: 1,
        e_mean: 2.0,
        ..m.clone()
    };
    let d = lit.densities(&strip, &[1.0; 3], &Weights::default()).unwrap();
    let plain = MeshImportance {
        counts: Vec::new(),
        ..lit.clone()
    };
    let dp = plain.densities(&strip, &[1.0; 3], &Weights::default()).unwrap();
    assert_eq!(dp[1], 0.0);
    assert!(d[1] > 0.0 && (d[1] / d[0] - 3.0 / 2.25).abs() < 1e-12, "{d:?}");
    assert!(lit.densities(&strip[..2], &[1.0; 3], &Weights::default()).is_err());
}

#[test]
fn the_combination_with_equal_weights_and_without_shadow_terms() {
    let m = hand_made();
    let areas = [2.0, 1.0, 0.5];
    let w = Weights::default();
    // Face 0: (8/4 + (6/3)/2 + 1/(4 * 0.5)) / 2 = (2 + 1 + 0.5) / 2.
    // Face 1: nothing; face 2: (2/4 + (1/2)/2 + 4/(4 * 0.5)) / 0.5 = (0.5 + 0.25 + 2) / 0.5.
    // Faces that share no vertex: each face's ring is itself, and its irradiance mean its own.
    let apart = [[0, 1, 2], [3, 4, 5], [6, 7, 8]];
    let d = m.densities(&apart, &areas, &w).unwrap();
    assert_eq!(d, vec![1.75, 0.0, 5.5]);
    // I(M) sums view and irradiance estimates, V_T / N + E_T / (N E_mean): (2 + 6/8) + (0.5 + 1/8), and
    // leaves out the silhouette term; B(M) adds delta ISS / (N D_mean) = 3 / 6 (D_mean: no view factor).
    assert_eq!(m.mass(&areas, &w).unwrap(), 2.75 + 0.625);
    assert_eq!(m.budget(&areas, &w).unwrap(), 3.375 + 0.5);
    // Without shadow terms: no S_T in I(T), and B(M) = I(M).
    let ns = w.without_shadows();
    assert_eq!(m.densities(&apart, &areas, &ns).unwrap(), vec![1.5, 0.0, 1.5]);
    assert_eq!(m.budget(&areas, &ns).unwrap(), m.mass(&areas, &ns).unwrap());
    assert_eq!(m.mass(&areas, &ns).unwrap(), m.mass(&areas, &w).unwrap());
    // The weights scale their terms.
    let g = Weights {
        gamma: 2.0,
        lambda: 0.0,
        delta: 4.0,
        shadows: true,
        ..Default::default()
    };
    assert_eq!(m.mass(&areas, &g).unwrap(), 2.0 * (2.0 + 0.5));
    assert_eq!(m.budget(&areas, &g).unwrap(), 5.0 + 4.0 * 0.5);
    // delta weights the silhouettes inside the mesh too (paper figure 13(f)): face 0 (2 * 2 + 4 * 0.5) / 2,
    // face 2 (2 * 0.5 + 4 * 2) / 0.5.
    assert_eq!(m.densities(&apart, &areas, &g).unwrap(), vec![3.0, 0.0, 18.0]);
    // The view and silhouette sums count camera paths, so they are divided by the paths per pixel of the
    // 800x600 reference image: at 400x300, 4 iterations are 1. The irradiance mean is not rescaled.
    let small = MeshImportance {
        width: 400,
        height: 300,
        ..hand_made()
    };
    assert_eq!(small.paths(), 1.0);
    assert_eq!(
        MeshImportance {
            width: 800,
            height: 600,
            ..hand_made()
        }
        .paths(),
        4.0
    );
    // Face 0: (8 + 1 + 1 / 0.5) / 2; face 2: (2 + 0.25 + 4 / 0.5) / 0.5.
    assert_eq!(small.densities(&apart, &areas, &w).unwrap(), vec![5.5, 0.0, 20.5]);
    assert_eq!(small.budget(&areas, &w).unwrap(), 4.0 * (3.375 + 0.5));
    // Per vertex: the mean over the faces around it.
    let tris = [[0, 1, 2], [1, 2, 3], [3, 4, 5]];
    assert_eq!(
        vertex_densities(&d, &tris, 7),
        vec![1.75, 0.875, 0.875, 2.75, 5.5, 5.5, 0.0]
    );
    // Faces of zero area and scenes without light do not divide by zero.
    assert_eq!(m.densities(&apart, &[0.0, 1.0, 1.0], &w).unwrap()[0], 0.0);
    let dark = MeshImportance {
        e_mean: 0.0,
        l_mean: 0.0,
        d_mean: 0.0,
        ..hand_made()
    };
    assert_eq!(dark.densities(&apart, &areas, &w).unwrap(), vec![1.0, 0.0, 1.0]);
    assert_eq!(dark.budget(&areas, &w).unwrap(), 2.5);
    assert!(m.densities(&apart, &[1.0], &w).is_err(), "areas of another mesh");
    let sq = face_areas(
        &[[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 3.0, 0.0]],
        &[[0, 1, 2], [0, 1, 7]],
    );
    assert_eq!(sq, vec![3.0, 0.0]);
}

// ---------------------------------------------------------------------------------------------------
// Files

#[test]
fn importance_files_round_trip_and_reject_bad_values() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.imp");
    let m = MeshImportance {
        mesh: 3,
        seed: 99,
        width: 8,
        height: 6,
        max_depth: 5,
        counts: vec![5, 0, 2],
        ..hand_made()
    };
    let len = write(&p, &m).unwrap();
    assert_eq!(len, std::fs::metadata(&p).unwrap().len());
    assert_eq!(read(&p).unwrap(), m);
    // Large enough for several chunks per stream.
    let mut big = MeshImportance::zeroed(1, 70_000);
    big.iterations = 1;
    big.view[69_999] = 1.5;
    big.estimates[65_536] = 1e300;
    write(&p, &big).unwrap();
    assert_eq!(read(&p).unwrap(), big);
    let empty = MeshImportance {
        iterations: 2,
        ..MeshImportance::zeroed(0, 0)
    };
    write(&p, &empty).unwrap();
    assert_eq!(read(&p).unwrap(), empty);
    // The writer refuses what the reader would refuse.
    let mut bad = m.clone();
    bad.view[1] = f64::NAN;
    assert!(write(&p, &bad).is_err());
    bad = m.clone();
    bad.silhouette.pop();
    assert!(write(&p, &bad).is_err());
    // A file written around the checks: a negative value, a short stream, an unknown stream.
    let forge = |f: &dyn Fn(&mut ContainerWriter), md: &ImportanceMeta| {
        let mut w = ContainerWriter::create(&p, FileKind::Importance2).unwrap();
        f(&mut w);
        w.finish(&crate::store::meta::encode(md)).unwrap();
        read(&p).unwrap_err().to_string()
    };
    let md = ImportanceMeta {
        mesh: 0,
        face_count: 2,
        iterations: 1,
        seed: 0,
        width: 1,
        height: 1,
        max_depth: 1,
        e_mean: 1.0,
        l_mean: 1.0,
        shadow: 0.0,
        d_mean: 1.0,
    };
    let streams = |view: [f64; 2], n_est: usize, extra: bool| {
        move |w: &mut ContainerWriter| {
            w.write_stream(STREAM_VIEW, &view).unwrap();
            w.write_stream(STREAM_IRRADIANCE, &[0.0f64; 2]).unwrap();
            w.write_stream(STREAM_ESTIMATES, &vec![0f64; n_est]).unwrap();
            w.write_stream(STREAM_SILHOUETTE, &[0.0f64; 2]).unwrap();
            if extra {
                w.write_stream(9, &[0u8]).unwrap();
            }
        }
    };
    assert!(forge(&streams([1.0, -1.0], 2, false), &md).contains("view importance of face 1"));
    assert!(forge(&streams([1.0, 1.0], 1, false), &md).contains("stream 2 has 1 elements"));
    assert!(forge(&streams([1.0, 1.0], 2, true), &md).contains("unknown stream 9"));
    let md0 = ImportanceMeta {
        iterations: 0,
        ..md.clone()
    };
    assert!(forge(&streams([1.0, 1.0], 2, false), &md0).contains("no iterations"));
    let mdn = ImportanceMeta {
        e_mean: f64::INFINITY,
        ..md.clone()
    };
    assert!(forge(&streams([1.0, 1.0], 2, false), &mdn).contains("E_mean"));
    // Every message names the file.
    assert!(forge(&streams([1.0, 1.0], 2, true), &md).contains("m.imp"));
    // Elements of the wrong size.
    let wrong = |w: &mut ContainerWriter| {
        w.write_stream(STREAM_VIEW, &[0.0f32; 2]).unwrap();
        w.write_stream(STREAM_IRRADIANCE, &[0.0f64; 2]).unwrap();
        w.write_stream(STREAM_ESTIMATES, &[0f64; 2]).unwrap();
        w.write_stream(STREAM_SILHOUETTE, &[0.0f64; 2]).unwrap();
    };
    assert!(forge(&wrong, &md).contains("elements"));
    // The counts: absent (a file of store version 5 or earlier) reads as none; present, they have a
    // face's worth of u64 each.
    let with_counts = |counts: &'static [u64]| {
        move |w: &mut ContainerWriter| {
            streams([1.0, 1.0], 2, false)(w);
            w.write_stream(STREAM_COUNTS, counts).unwrap();
        }
    };
    let mut w = ContainerWriter::create(&p, FileKind::Importance2).unwrap();
    streams([1.0, 1.0], 2, false)(&mut w);
    w.finish(&crate::store::meta::encode(&md)).unwrap();
    let old = read(&p).unwrap();
    assert!(old.counts.is_empty() && old.view == vec![1.0, 1.0], "{old:?}");
    let mut w = ContainerWriter::create(&p, FileKind::Importance2).unwrap();
    with_counts(&[3, 0])(&mut w);
    w.finish(&crate::store::meta::encode(&md)).unwrap();
    assert_eq!(read(&p).unwrap().counts, vec![3, 0]);
    assert!(forge(&with_counts(&[3]), &md).contains("stream 4 has 1 elements"));
    let narrow = |w: &mut ContainerWriter| {
        streams([1.0, 1.0], 2, false)(w);
        w.write_stream(STREAM_COUNTS, &[1u32, 2]).unwrap();
    };
    assert!(forge(&narrow, &md).contains("elements"));
    let negative = |w: &mut ContainerWriter| {
        w.write_stream(STREAM_VIEW, &[0.0f64; 2]).unwrap();
        w.write_stream(STREAM_IRRADIANCE, &[0.0f64; 2]).unwrap();
        w.write_stream(STREAM_ESTIMATES, &[0.0f64, -1.0]).unwrap();
        w.write_stream(STREAM_SILHOUETTE, &[0.0f64; 2]).unwrap();
    };
    assert!(forge(&negative, &md).contains("estimate weight of face 1"));
    let mdd = ImportanceMeta {
        d_mean: -1.0,
        ..md.clone()
    };
    assert!(forge(&streams([1.0, 1.0], 2, false), &mdd).contains("D_mean"));
}

/// A file of store versions 1 and 2 (kind 5: counts in u64, no `D_mean`) reads as the importance it was:
/// its counts as weights, its `ISS_M` divided by `E_mean` as it was combined then.
#[test]
fn an_importance_file_of_an_earlier_store_version_reads_with_its_rules() {
    #[derive(serde::Serialize)]
    struct V1 {
        mesh: u32,
        face_count: u64,
        iterations: u32,
        seed: u64,
        width: u32,
        height: u32,
        max_depth: u32,
        e_mean: f64,
        l_mean: f64,
        shadow: f64,
    }
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.imp");
    let mut w = ContainerWriter::create(&p, FileKind::Importance).unwrap();
    w.write_stream(STREAM_VIEW, &[8.0f64, 0.0, 2.0]).unwrap();
    w.write_stream(STREAM_IRRADIANCE, &[6.0f64, 0.0, 1.0]).unwrap();
    w.write_stream(STREAM_ESTIMATES, &[3u64, 0, 2]).unwrap();
    w.write_stream(STREAM_SILHOUETTE, &[1.0f64, 0.0, 4.0]).unwrap();
    let md = V1 {
        mesh: 0,
        face_count: 3,
        iterations: 4,
        seed: 0,
        width: 0,
        height: 0,
        max_depth: 0,
        e_mean: 2.0,
        l_mean: 0.5,
        shadow: 3.0,
    };
    w.finish(&crate::store::meta::encode(&md)).unwrap();
    let m = read(&p).unwrap();
    assert_eq!(
        m,
        MeshImportance {
            d_mean: 2.0,
            counts: Vec::new(),
            ..hand_made()
        }
    );
    // Kind 5 never had counts: a stream 4 in one is not read as them.
    let mut w = ContainerWriter::create(&p, FileKind::Importance).unwrap();
    w.write_stream(STREAM_VIEW, &[8.0f64, 0.0, 2.0]).unwrap();
    w.write_stream(STREAM_IRRADIANCE, &[6.0f64, 0.0, 1.0]).unwrap();
    w.write_stream(STREAM_ESTIMATES, &[3u64, 0, 2]).unwrap();
    w.write_stream(STREAM_SILHOUETTE, &[1.0f64, 0.0, 4.0]).unwrap();
    w.write_stream(STREAM_COUNTS, &[1u64, 0, 1]).unwrap();
    w.finish(&crate::store::meta::encode(&md)).unwrap();
    assert!(read(&p).unwrap_err().to_string().contains("unknown stream 4"));
    // A kind-5 file with today's metadata is damaged, not read.
    let mut w = ContainerWriter::create(&p, FileKind::Importance).unwrap();
    w.write_stream(STREAM_VIEW, &[0.0f64]).unwrap();
    w.finish(&crate::store::meta::encode(&ImportanceMeta {
        mesh: 0,
        face_count: 1,
        iterations: 1,
        seed: 0,
        width: 1,
        height: 1,
        max_depth: 1,
        e_mean: 1.0,
        l_mean: 1.0,
        shadow: 0.0,
        d_mean: 1.0,
    }))
    .unwrap();
    assert!(read(&p).unwrap_err().to_string().contains("trailing"));
}

#[test]
fn every_truncated_prefix_and_flipped_byte_of_an_importance_file_is_an_error_or_valid() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.imp");
    write(&p, &hand_made()).unwrap();
    let good = std::fs::read(&p).unwrap();
    let q = dir.path().join("bad.imp");
    let check = |bytes: &[u8]| {
        std::fs::write(&q, bytes).unwrap();
        if let Ok(m) = read(&q) {
            // Whatever is accepted satisfies the reader's checks.
            m.check().unwrap();
        }
    };
    for n in 0..good.len() {
        std::fs::write(&q, &good[..n]).unwrap();
        assert!(read(&q).is_err(), "prefix of {n} bytes accepted");
    }
    for i in 0..good.len() {
        for bit in [0x01u8, 0x10, 0x80] {
            let mut b = good.clone();
            b[i] ^= bit;
            check(&b);
        }
    }
}

// ---------------------------------------------------------------------------------------------------
// The stage on a store, and the pictures

use crate::job::importance::{run, Report, Timings};

fn same_importance(a: &Report, b: &Report) -> bool {
    let strip = |r: &Report| Report {
        files: Vec::new(),
        generation: 0,
        timings: Timings::default(),
        ..r.clone()
    };
    strip(a) == strip(b)
}

#[test]
fn the_stage_commits_importance_as_a_generation_beside_the_one_gathered_on() {
    let dir = tempfile::tempdir().unwrap();
    write_scene(
        &Recipe::Figure1 {
            light: Figure1Light::Point,
            detail: 1,
        },
        dir.path(),
        &Default::default(),
    )
    .unwrap();
    let o = GatherOptions {
        masks: false,
        ..opts(32, 24, 2)
    };
    let mut store = Store::open_for_write(dir.path()).unwrap();
    let r1 = run(&mut store, None, &o, u64::MAX).unwrap();
    assert_eq!((r1.on, r1.generation), (0, 1));
    assert_eq!(r1.meshes.len(), 3);
    // Small importance files are packed, the first at the start of the generation's first pack.
    assert_eq!(r1.files[0].0, 0);
    assert!(r1.files[0].1.starts_with("g0001/p000000.pack#0+"), "{:?}", r1.files[0]);
    let caster = r1.meshes.iter().find(|m| m.name == "caster").unwrap();
    assert!(caster.shadow > 0.0 && caster.budget > caster.mass);
    let scene = ProxyScene::load(&store, Some(0)).unwrap();
    let want = gather(&scene, &o).unwrap();
    let (g0, g1) = (store.generation(Some(0)).unwrap(), store.generation(Some(1)).unwrap());
    assert_eq!((g1.stage.as_str(), g1.parent), ("importance", Some(0)));
    assert!(g0.meshes.iter().all(|e| e.importance.is_none()));
    for (e, e0) in g1.meshes.iter().zip(&g0.meshes) {
        // The geometry is the parent's own file.
        assert_eq!(e.geometry, e0.geometry);
        let got = read_located(&store.locate(e.importance.as_ref().unwrap()).unwrap()).unwrap();
        assert_eq!(&got, want.mesh(e.mesh).unwrap());
        assert_eq!(got.face_count() as u64, e.triangle_count);
    }
    // A second gathering with the same options (on the importance generation: on its geometry) is the
    // same importance in another generation; neither replaces the other.
    let r2 = run(&mut store, Some(1), &o, u64::MAX).unwrap();
    assert_eq!((r2.on, r2.generation), (0, 2));
    assert!(same_importance(&r1, &r2));
    // Packed in mesh order: the same gathering lays out its pack as the first did.
    assert_eq!(r2.files[0].1, r1.files[0].1.replace("g0001/", "g0002/"));
    drop(store);
    let mut store = Store::open_for_write(dir.path()).unwrap();
    for f in [&r1.files[0].1, &r2.files[0].1] {
        assert!(
            crate::importance::read_located(&store.locate(f).unwrap()).is_ok(),
            "{f}"
        );
    }
    // A different seed changes the importance.
    let r3 = run(&mut store, None, &GatherOptions { seed: 1, ..o.clone() }, u64::MAX).unwrap();
    assert!(!same_importance(&r1, &r3));
    assert!(run(&mut store, Some(5), &o, u64::MAX)
        .unwrap_err()
        .to_string()
        .contains("no generation 5"));
    assert!(run(
        &mut store,
        None,
        &GatherOptions {
            iterations: crate::importance::Iterations::Fixed(0),
            ..o
        },
        u64::MAX
    )
    .is_err());
}

#[test]
fn pictures_of_importance_and_of_the_shadow_masks() {
    let (sc, meshes) = figure1(Figure1Light::Point);
    let scene = proxy(&sc, meshes);
    let imp = gather(&scene, &opts(48, 36, 3)).unwrap();
    let img = heatmap(&scene, &imp, &Weights::default(), 48, 36);
    assert_eq!((img.width, img.height, img.pixels.len()), (48, 36, 48 * 36));
    // The top rows look at the sky (black); every other pixel is on the ramp, some of it high (red).
    assert!(img.pixels[..48].iter().all(|p| *p == [0.0; 3]));
    let lit = img.pixels.iter().filter(|p| p.iter().any(|&c| c > 0.0)).count();
    assert!(lit > 48 * 36 / 3, "{lit}");
    assert!(img.pixels.iter().any(|p| p[0] > 0.6 && p[2] < 0.1));
    assert!(img.pixels.iter().all(|p| p.iter().all(|&c| (0.0..=1.0).contains(&c))));
    let mask = imp.masks.as_ref().unwrap().image();
    assert!(mask.pixels.contains(&[1.0, 1.0, 1.0]), "silhouette pixels");
    // The PNG holds the display colours.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("heat.png");
    write_display_png(&img, &path).unwrap();
    let back = image::open(&path).unwrap().to_rgb8();
    for (p, q) in img.pixels.iter().zip(back.pixels()) {
        for k in 0..3 {
            assert!((p[k] * 255.0 - q.0[k] as f32).abs() <= 1.0, "{p:?} vs {:?}", q.0);
        }
    }
    write_display_png(&mask, &dir.path().join("mask.png")).unwrap();
    assert!(write_display_png(&mask, Path::new("/nonexistent/dir/mask.png")).is_err());
    // The bytes, converted once per run of equal pixels, are each pixel's own round trip through the
    // radiance and the tone map, in the mask's runs as in the heat map's changing colours.
    for picture in [&img, &mask] {
        let each: Vec<u8> = picture
            .pixels
            .iter()
            .flat_map(|p| crate::trace::srgb8(p.map(to_display_radiance), 1.0))
            .collect();
        assert_eq!(display_bytes(picture), each);
    }
    assert!(mask.pixels.windows(2).any(|w| w[0] == w[1]) && mask.pixels.windows(2).any(|w| w[0] != w[1]));
}

#[test]
fn the_inverse_display_mapping_round_trips_every_8_bit_value() {
    for i in 0..=255u32 {
        let c = i as f32 / 255.0;
        let t = crate::trace::tone_map([to_display_radiance(c); 3])[0];
        assert!((t * 255.0 + 0.5).floor() as u32 == i, "{i}: {t}");
    }
}

/// Gathering vs rendering the figure-1 scene, 100 iterations at 200x150 (run with `cargo test --release
/// --lib importance::tests::bench -- --ignored --nocapture`).
#[test]
#[ignore]
fn bench_gather_vs_render() {
    for light in [Figure1Light::Point, Figure1Light::Area] {
        let (sc, meshes) = figure1(light);
        let scene = proxy(&sc, meshes);
        let o = GatherOptions {
            iterations: crate::importance::Iterations::Fixed(100),
            width: 200,
            height: 150,
            masks: false,
            ..Default::default()
        };
        // Warm up (thread pool, page faults), then time each once.
        gather(
            &scene,
            &GatherOptions {
                iterations: crate::importance::Iterations::Fixed(2),
                ..o.clone()
            },
        )
        .unwrap();
        let t = std::time::Instant::now();
        let imp = gather(&scene, &o).unwrap();
        let g = t.elapsed().as_secs_f64();
        let ro = crate::trace::RenderOptions {
            width: 200,
            height: 150,
            spp: 100,
            max_depth: 16,
            ..Default::default()
        };
        let t = std::time::Instant::now();
        let img = crate::trace::render(&scene, &ro);
        let r = t.elapsed().as_secs_f64();
        println!(
            "{light:?}: gather {g:.3} s, render {r:.3} s, ratio {:.2} ({} threads; E_mean {:.4}, mean {:?})",
            g / r,
            rayon::current_num_threads(),
            imp.e_mean,
            img.mean()
        );
    }
}

/// Pictures of the figure-1 scene for a look (run with `cargo test --release --lib
/// importance::tests::pictures_for_a_look -- --ignored`; written to `target/importance-pictures/`).
#[test]
#[ignore]
fn pictures_for_a_look() {
    let out = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/importance-pictures");
    std::fs::create_dir_all(&out).unwrap();
    for (name, light, extra) in [
        ("point", Figure1Light::Point, false),
        ("area", Figure1Light::Area, false),
        ("outshone", Figure1Light::Point, true),
    ] {
        let (mut sc, meshes) = figure1(light);
        if extra {
            add_point_light(
                &mut sc,
                layout::SHADOW + Vec3::new(0.0, 2.0, 2.5),
                100.0 * layout::POINT_INTENSITY,
            );
        }
        let scene = proxy(&sc, meshes);
        let o = GatherOptions {
            iterations: crate::importance::Iterations::Fixed(16),
            width: 320,
            height: 240,
            masks: true,
            ..Default::default()
        };
        let imp = gather(&scene, &o).unwrap();
        let heat = heatmap(&scene, &imp, &Weights::default(), 320, 240);
        write_display_png(&heat, &out.join(format!("{name}-heat.png"))).unwrap();
        write_display_png(
            &imp.masks.as_ref().unwrap().image(),
            &out.join(format!("{name}-mask.png")),
        )
        .unwrap();
        let ro = crate::trace::RenderOptions {
            width: 320,
            height: 240,
            spp: 16,
            ..Default::default()
        };
        crate::trace::render(&scene, &ro)
            .write_png(&out.join(format!("{name}-render.png")), 1.0)
            .unwrap();
    }
}

/// Figure 1 with one more mesh, "far", at coordinates of 1e25 (the tracer cannot take it), in a store.
fn figure1_with_a_far_mesh(dir: &Path) -> u32 {
    let (mut scene, mut meshes) = figure1(Figure1Light::Point);
    let far = scene.meshes.len() as u32;
    let mut d = meshes[0].1.clone();
    d.name = "far".into();
    d.positions.iter_mut().for_each(|p| *p = p.map(|c| c * 1e25));
    scene.meshes.push(Mesh { name: "far".into() });
    scene.nodes.push(Node {
        mesh: Some(far),
        ..Default::default()
    });
    scene.roots.push(scene.nodes.len() as u32 - 1);
    meshes.push((far, d));
    let mut s = Store::create(dir, scene, false).unwrap();
    let mut g = s.begin_generation("import", None, "{}").unwrap();
    for (i, m) in &meshes {
        let mut w = g.mesh_writer(*i, &m.name).unwrap();
        w.push_positions(&m.positions).unwrap();
        if !m.normals.is_empty() {
            w.push_normals(&m.normals).unwrap();
        }
        for p in &m.primitives {
            w.begin_primitive(p.material);
            let a = p.first_triangle as usize;
            w.push_triangles(&m.triangles[a..a + p.triangle_count as usize])
                .unwrap();
        }
        g.add_geometry(*i, w).unwrap();
    }
    s.commit(g).unwrap();
    far
}

#[test]
fn the_stage_skips_a_mesh_the_tracer_cannot_take_and_gathers_on_the_others() {
    // A mesh of 1e25 coordinates made the stage panic in the BVH builder; now it is listed, gets no
    // importance file, and the others get theirs as if it were not there.
    let dir = tempfile::tempdir().unwrap();
    let far = figure1_with_a_far_mesh(dir.path());
    let o = GatherOptions {
        masks: false,
        ..opts(24, 18, 2)
    };
    let mut store = Store::open_for_write(dir.path()).unwrap();
    let r = run(&mut store, None, &o, u64::MAX).unwrap();
    assert_eq!(r.skipped.len(), 1, "{:?}", r.skipped);
    let s = &r.skipped[0];
    assert!(s.mesh == far && s.name == "far" && s.whole, "{s:?}");
    assert!(
        s.reason.contains("lies beyond") && s.reason.contains(&crate::store::testing::shown_geometry(&store, far)),
        "{s:?}"
    );
    assert!(r.files.iter().all(|(m, _)| *m != far));
    assert!(r.meshes.iter().all(|m| m.mesh != far));
    assert_eq!(r.files.len(), 3);
    let g = store.generation(Some(r.generation)).unwrap();
    assert!(g.meshes[far as usize].importance.is_none());
    assert!(g.meshes[..far as usize].iter().all(|m| m.importance.is_some()));
    let caster = r.meshes.iter().find(|m| m.name == "caster").unwrap();
    assert!(caster.shadow > 0.0);
    // The same importance as the scene without the far mesh.
    let (scene, meshes) = figure1(Figure1Light::Point);
    let want = gather(&proxy(&scene, meshes), &o).unwrap();
    for m in &r.files {
        let got = read_located(&store.locate(&m.1).unwrap()).unwrap();
        let w = want.mesh(m.0).unwrap();
        assert_eq!((got.view.clone(), got.shadow), (w.view.clone(), w.shadow));
    }
    // The reduction that follows runs (the mesh without importance is its business, not a fatal error).
    let red = crate::job::reduce::run(
        &mut store,
        &crate::job::reduce::Options {
            target: crate::job::predecimate::Target::Reduction(0.5),
            mode: crate::job::reduce::Mode::Full,
            weights: Weights::default(),
            source: None,
            vertex_threshold: 100,
            min_vertices: 4,
            cull_invisible: false,
            memory_limit: 1 << 30,
            quiet: true,
            stage: "reduce".into(),
            allow_untraced: false,
            known_floors: Vec::new(),
            reduce_emitters: false,
        },
    );
    assert!(red.is_ok(), "{:?}", red.err());
}

/// Issue 13: `--camera` picks the cameras importance is gathered from; several share the iterations.
/// Two boxes, each seen by one of two narrow cameras.
#[test]
fn importance_follows_the_cameras_chosen_and_several_share_the_iterations() {
    let mut sc = Scene::default();
    let mut meshes = Vec::new();
    let grey = material(&mut sc, diffuse(0.5));
    let a = add_mesh(
        &mut sc,
        &mut meshes,
        cuboid("a", Vec3::new(-6.0, -1.0, -1.0), Vec3::new(-4.0, 1.0, 1.0), grey),
        Transform::IDENTITY,
    );
    let b = add_mesh(
        &mut sc,
        &mut meshes,
        cuboid("b", Vec3::new(4.0, -1.0, -1.0), Vec3::new(6.0, 1.0, 1.0), grey),
        Transform::IDENTITY,
    );
    add_point_light(&mut sc, Vec3::new(0.0, 3.0, 8.0), 100.0);
    for (name, x) in [("left", -5.0), ("right", 5.0)] {
        camera_node(
            &mut sc,
            crate::generate::look_at(Vec3::new(x, 0.0, 6.0), Vec3::new(x, 0.0, 0.0)),
            30.0,
        );
        sc.cameras.last_mut().unwrap().name = Some(name.into());
    }
    let scene = proxy(&sc, meshes);
    let cams = |names: &[&str]| GatherOptions {
        cameras: names.iter().map(|s| s.to_string()).collect(),
        ..opts(32, 24, 4)
    };
    let view =
        |imp: &Importance, m: u32| -> f64 { imp.meshes[m as usize].as_ref().map_or(0.0, |x| x.view.iter().sum()) };
    let default = gather(&scene, &cams(&[])).unwrap();
    let left = gather(&scene, &cams(&["left"])).unwrap();
    let right = gather(&scene, &cams(&["right"])).unwrap();
    let all = gather(&scene, &cams(&["all"])).unwrap();
    // No choice is the scene's first camera, exactly.
    assert_eq!(bits(&default), bits(&left));
    assert!(view(&left, a) > 0.0 && view(&left, b) == 0.0);
    assert!(view(&right, b) > 0.0 && view(&right, a) == 0.0);
    // Both, each with half of the 4 paths per pixel: half of what each camera alone gives.
    for (m, alone) in [(a, &left), (b, &right)] {
        let ratio = view(&all, m) / view(alone, m);
        assert!((0.45..0.55).contains(&ratio), "mesh {m}: {ratio}");
    }
    assert_eq!(bits(&all), bits(&gather(&scene, &cams(&["left", "right"])).unwrap()));
    // A name the scene does not have lists the ones it has; more cameras than iterations is refused.
    let e = gather(&scene, &cams(&["front"])).unwrap_err().to_string();
    assert!(e.contains("no camera 'front'") && e.contains("left, right"), "{e}");
    assert!(gather(
        &scene,
        &GatherOptions {
            iterations: Iterations::Fixed(1),
            ..cams(&["all"])
        }
    )
    .is_err());
    assert!(scene.defaults_used().is_empty());
}

/// Issue 13, item 5: the outshining test judges at the automatic exposure, so the scene lit 1024 times
/// brighter (a unit change) gets the same shadow masks and exactly 1024 times the shadow and silhouette
/// importance (the same budgets, which divide by E_mean); judged at a fixed EV 0 it does not (the brighter scene saturates the display and
/// more shadows are outshone).
#[test]
fn the_outshining_test_does_not_depend_on_the_lights_units() {
    let scene_at = |scale: f32| {
        let (mut sc, meshes) = figure1(Figure1Light::Point);
        add_point_light(
            &mut sc,
            layout::SHADOW + Vec3::new(0.0, 2.0, 2.5),
            2.0 * layout::POINT_INTENSITY,
        );
        for l in &mut sc.lights {
            l.intensity *= scale;
        }
        proxy(&sc, meshes)
    };
    let (dim, bright) = (scene_at(1.0), scene_at(1024.0));
    let caster = mesh_index(&dim, "caster");
    let run = |scene: &ProxyScene, exposure| {
        gather(
            scene,
            &GatherOptions {
                exposure,
                ..opts(64, 48, 8)
            },
        )
        .unwrap()
    };
    let (a, b) = (run(&dim, Exposure::Auto), run(&bright, Exposure::Auto));
    assert_eq!(b.exposure * 1024.0, a.exposure, "the exposure follows the light");
    let (ma, mb) = (a.masks.as_ref().unwrap(), b.masks.as_ref().unwrap());
    assert!(ma.outshone.iter().any(|&n| n > 0) && ma.shadow.iter().any(|&n| n > 0));
    assert_eq!(
        (&ma.shadow, &ma.silhouette, &ma.outshone),
        (&mb.shadow, &mb.silhouette, &mb.outshone)
    );
    let (ca, cb) = (a.mesh(caster).unwrap(), b.mesh(caster).unwrap());
    assert!(ca.shadow > 0.0);
    assert_eq!(ca.shadow * 1024.0, cb.shadow);
    // Silhouette importance is weighted by the estimate's irradiance too.
    assert!(ca.silhouette.iter().zip(&cb.silhouette).all(|(x, y)| x * 1024.0 == *y));
    assert!(ca.silhouette.iter().any(|&x| x > 0.0));
    // At a fixed exposure the unit decides what is outshone.
    let (fa, fb) = (run(&dim, Exposure::Ev(0.0)), run(&bright, Exposure::Ev(0.0)));
    assert_ne!(fa.masks.as_ref().unwrap().outshone, fb.masks.as_ref().unwrap().outshone);
}

/// `--cull-invisible` is stable across seeds (issue 14): a box behind the camera catches a few paths
/// bounced off the floor, so its budget importance is zero with some seeds and not with others, and
/// culling only exact zeros culled it with one seed and kept it with another. At or below
/// [`crate::budget::CULL_BELOW`] of the scene's importance it is culled with every seed.
#[test]
fn a_mesh_behind_the_camera_is_culled_with_every_seed() {
    let mut sc = Scene::default();
    let grey = material(&mut sc, diffuse(0.8));
    let mut meshes = Vec::new();
    add_mesh(&mut sc, &mut meshes, floor_sheet(10.0, 4, grey), Transform::IDENTITY);
    let b = cuboid("box", Vec3::new(-0.5, 0.0, -0.5), Vec3::new(0.5, 1.0, 0.5), grey);
    add_mesh(&mut sc, &mut meshes, b, Transform::IDENTITY);
    let behind = cuboid("behind", Vec3::new(-0.3, 0.2, 7.0), Vec3::new(0.3, 0.8, 7.6), grey);
    let behind = add_mesh(&mut sc, &mut meshes, behind, Transform::IDENTITY);
    add_point_light(&mut sc, Vec3::new(0.0, 6.0, 0.0), 60.0);
    camera_node(
        &mut sc,
        crate::generate::look_at(Vec3::new(0.0, 3.0, 5.0), Vec3::ZERO),
        40.0,
    );
    let scene = proxy(&sc, meshes);
    let w = Weights::default();
    let mut zero = 0;
    for seed in 0..6 {
        let imp = gather(
            &scene,
            &GatherOptions {
                seed,
                ..opts(32, 24, 2)
            },
        )
        .unwrap();
        let b = |m: u32| {
            let pm = scene.mesh(m).unwrap();
            let areas = face_areas(&pm.positions, &pm.triangles);
            imp.mesh(m).unwrap().budget(&areas, &w).unwrap()
        };
        let total: f64 = (0..3).map(b).sum();
        let mine = b(behind);
        zero += usize::from(mine == 0.0);
        assert!(
            mine <= crate::budget::CULL_BELOW * total,
            "seed {seed}: {mine} of {total}"
        );
    }
    assert!(
        (1..6).contains(&zero),
        "some seeds reach the box and some do not: {zero} of 6 zero"
    );
}

// ---------------------------------------------------------------------------------------------------
// Issue 14: a balance that means the same on every scene

/// A camera path that sees `face` directly (sharpness 1) and gathers `x` of light from the vertex after it,
/// and one that reaches `face` after a diffuse bounce (sharpness `s`) with the same light behind it.
fn direct_and_bounced(face: u32, s: f32) -> (PathRecord, PathRecord) {
    let w = Vec3::new(0.6, 0.0, 0.8);
    let mut lamp = vertex(7, 1.0, None);
    lamp.direct = Vec3::splat(1.0);
    let direct = PathRecord {
        vertices: vec![vertex(face, 1.0, Some(scatter(w, 0.5, 1.0, 1.0))), lamp],
        end: PathEnd::RussianRoulette,
        ..Default::default()
    };
    let mut bounced_at = vertex(face, 1.0, Some(scatter(w, 0.5, 1.0, 1.0)));
    bounced_at.sharpness = s;
    let bounced = PathRecord {
        vertices: vec![vertex(9, 1.0, Some(scatter(w, 0.5, 1.0, 1.0))), bounced_at, lamp],
        end: PathEnd::RussianRoulette,
        ..Default::default()
    };
    (direct, bounced)
}

/// `M_T` counts every estimate with its sharpness, as `E_T` weighs it: a face seen directly keeps the mean
/// irradiance of what saw it when diffusely bounced paths also reach it (10 of them, with the sharpness of
/// a diffuse bounce, 0.01, dilute it by 9%; they diluted it 11 times when every estimate counted one, so a
/// closed room lost irradiance density against an open scene), and a face
/// reached only after a diffuse bounce keeps its mean scaled down by the sharpness (the deviation of
/// `gather`'s docs).
#[test]
fn diffusely_bounced_paths_do_not_dilute_the_irradiance_of_a_face_seen_directly() {
    let s = 0.01f32;
    let (direct, bounced) = direct_and_bounced(0, s);
    let mean = |p: &Probe| {
        let (_, e, m) = p.face(0, 0).unwrap();
        e / m
    };
    let mut alone = Probe::new();
    alone.end_path(&direct);
    let seen = mean(&alone);
    assert!(seen > 0.0);
    let mut crowded = Probe::new();
    crowded.end_path(&direct);
    for _ in 0..10 {
        crowded.end_path(&bounced);
    }
    let with_bounces = mean(&crowded);
    // (1 + 10 s^2) / (1 + 10 s) of it.
    let expected = seen * (1.0 + 10.0 * (s * s) as f64) / (1.0 + 10.0 * s as f64);
    assert!(
        (with_bounces / expected - 1.0).abs() < 1e-6,
        "seen directly {seen}, with 10 bounced paths {with_bounces}, not {expected}"
    );
    let mut only_bounced = Probe::new();
    for _ in 0..50 {
        only_bounced.end_path(&bounced);
    }
    let ratio = mean(&only_bounced) / seen;
    assert!((ratio - s as f64).abs() < 1e-6, "{ratio}");
}

/// The same scene gathered at 320x240 and at 160x120 with the same number of camera paths splits the budget
/// the same way (within 5%), and weighs view and silhouettes against irradiance the same way inside each
/// mesh: the view and silhouette sums grow with the pixel count, the irradiance mean does not, so with
/// `N` alone as the divisor the 320x240 gathering weighed them 4 times more.
#[test]
fn the_balance_and_the_budgets_do_not_depend_on_the_resolution() {
    let (sc, meshes) = figure1(Figure1Light::Area);
    let scene = proxy(&sc, meshes);
    let fine = gather(&scene, &opts(320, 240, 4)).unwrap();
    let coarse = gather(&scene, &opts(160, 120, 16)).unwrap();
    let ids: Vec<u32> = (0..scene.meshes().len() as u32)
        .filter(|&m| fine.mesh(m).is_some())
        .collect();
    let areas = |m: u32| {
        let d = scene.mesh(m).unwrap();
        face_areas(&d.positions, &d.triangles)
    };
    let w = Weights::default();
    let budgets = |imp: &Importance| {
        let demand: Vec<crate::budget::MeshDemand> = ids
            .iter()
            .map(|&m| crate::budget::MeshDemand {
                vertices: scene.mesh(m).unwrap().positions.len() as u64,
                importance: imp.mesh(m).unwrap().budget(&areas(m), &w).unwrap(),
                floor: 0,
            })
            .collect();
        let total: u64 = demand.iter().map(|d| d.vertices).sum();
        crate::budget::split(&demand, total / 4, &Default::default()).targets
    };
    let (bf, bc) = (budgets(&fine), budgets(&coarse));
    for (i, &m) in ids.iter().enumerate() {
        let r = bf[i] as f64 / bc[i] as f64;
        assert!((r - 1.0).abs() < 0.05, "mesh {m}: {} vs {} vertices", bf[i], bc[i]);
    }
    // Inside a mesh: the share of its density mass that view and silhouettes make, against irradiance.
    let share = |imp: &Importance, m: u32| {
        let a = areas(m);
        let part = |w: &Weights| -> f64 {
            let d = imp
                .mesh(m)
                .unwrap()
                .densities(&scene.mesh(m).unwrap().triangles, &a, w)
                .unwrap();
            d.iter().zip(&a).map(|(d, a)| d * a).sum()
        };
        let irradiance = part(&Weights {
            gamma: 0.0,
            delta: 0.0,
            ..w
        });
        part(&w) / irradiance - 1.0
    };
    // The out-of-view caster's irradiance comes from bounced paths only, which makes its share the
    // noisiest: it varies by up to 17% between seeds at this count (measured on seeds 7 to 9), against
    // the 4x that N alone as the divisor made.
    for (name, within) in [("visible", 0.1), ("caster", 0.25), ("floor", 0.1)] {
        let m = mesh_index(&scene, name);
        let (f, c) = (share(&fine, m), share(&coarse, m));
        assert!(f > 0.0 && (f / c - 1.0).abs() < within, "{name}: {f} vs {c}");
    }
}

/// Per mesh of the proxy, its vertex budget when a quarter of the scene's vertices is split by `B(M)`.
fn quarter_budgets(scene: &ProxyScene, imp: &Importance) -> Vec<(u32, u64)> {
    let w = Weights::default();
    let ids: Vec<u32> = (0..scene.meshes().len() as u32)
        .filter(|&m| imp.mesh(m).is_some())
        .collect();
    let demand: Vec<crate::budget::MeshDemand> = ids
        .iter()
        .map(|&m| {
            let d = scene.mesh(m).unwrap();
            crate::budget::MeshDemand {
                vertices: d.positions.len() as u64,
                importance: imp
                    .mesh(m)
                    .unwrap()
                    .budget(&face_areas(&d.positions, &d.triangles), &w)
                    .unwrap(),
                floor: 0,
            }
        })
        .collect();
    let total: u64 = demand.iter().map(|d| d.vertices).sum();
    // `a = 0.5`, the exponent these tests' margins were set with: they show what importance does to the
    // budgets, not which exponent is the default.
    let rule = crate::budget::BudgetOptions {
        exponent: 0.5,
        ..Default::default()
    };
    let b = crate::budget::split(&demand, total / 4, &rule);
    ids.into_iter().zip(b.targets).collect()
}

/// Issue 14: an area light tessellated into many triangles is one light. Its penumbra is sized by the
/// whole panel, so the out-of-view caster of figure 1, whose shadow under a 3 m panel is soft, keeps far
/// fewer vertices than under a point light of the same power (the paper's figure 8); sized by each small
/// triangle, the panel weighed like a point light. The panel's own triangles are one patch.
#[test]
fn a_large_tessellated_panel_needs_fewer_caster_vertices_than_a_point_light() {
    let (point_scene, meshes) = figure1(Figure1Light::Point);
    let point = proxy(&point_scene, meshes.clone());
    let caster = mesh_index(&point, "caster");
    let mut sc = point_scene.clone();
    for n in &mut sc.nodes {
        n.light = None;
    }
    sc.lights.clear();
    let size = 3.0;
    let glow = material(
        &mut sc,
        SceneMaterial {
            emissive: [1.0; 3],
            emissive_strength: layout::POINT_INTENSITY / (size * size),
            ..diffuse(0.0)
        },
    );
    let mut meshes = meshes;
    let half = Vec3::new(size / 2.0, 0.0, size / 2.0);
    let panel = sheet("panel", layout::LIGHT - half, Vec3::X * size, Vec3::Z * size, 16, glow);
    add_mesh(&mut sc, &mut meshes, panel, Transform::IDENTITY);
    let area = proxy(&sc, meshes);
    assert_eq!(area.light_patches().len(), 1, "one panel, one light");
    assert_eq!(area.light_patches()[0].end - area.light_patches()[0].first, 512);
    let o = opts(160, 120, 8);
    let share = |scene: &ProxyScene, imp: &Importance| {
        let b = quarter_budgets(scene, imp);
        let total: u64 = b.iter().map(|x| x.1).sum();
        b.iter().find(|x| x.0 == caster).unwrap().1 as f64 / total as f64
    };
    let panel_imp = gather(&area, &o).unwrap();
    let (under_point, under_panel) = (share(&point, &gather(&point, &o).unwrap()), share(&area, &panel_imp));
    // The outshining test takes the whole light out of what surrounds its shadow: the panel's other
    // triangles do not outshine it, only the light it reflects could (a few paths' bounces).
    let masks = panel_imp.masks.as_ref().unwrap();
    let (shadows, outshone) = (masks.shadow.iter().sum::<u32>(), masks.outshone.iter().sum::<u32>());
    assert!(shadows > 100);
    assert!(
        100 * outshone <= shadows,
        "one light: {outshone} outshone, {shadows} kept"
    );
    assert!(
        under_panel < 0.6 * under_point,
        "caster's share under the panel {under_panel}, under the point light {under_point}"
    );
}

/// A closed box that emits from both sides of its faces lights the floor; the points sampled on its far
/// faces are hidden by its near ones, which is no shadow: the lamp gets no shadow importance, while a box beside it that hides part of
/// the lamp from the floor does.
#[test]
fn an_emitter_hiding_part_of_itself_casts_no_shadow() {
    let mut sc = Scene::default();
    let grey = material(&mut sc, diffuse(0.5));
    let glow = material(
        &mut sc,
        SceneMaterial {
            emissive: [1.0; 3],
            emissive_strength: 20.0,
            double_sided: true,
            ..diffuse(0.0)
        },
    );
    let mut meshes = Vec::new();
    add_mesh(&mut sc, &mut meshes, floor_sheet(4.0, 8, grey), Transform::IDENTITY);
    let lamp = cuboid("lamp", Vec3::new(-0.5, 2.0, -0.5), Vec3::new(0.5, 3.0, 0.5), glow);
    let lamp = add_mesh(&mut sc, &mut meshes, lamp, Transform::IDENTITY);
    let blocker = cuboid("blocker", Vec3::new(1.0, 1.0, -0.3), Vec3::new(1.6, 1.6, 0.3), grey);
    let blocker = add_mesh(&mut sc, &mut meshes, blocker, Transform::IDENTITY);
    camera_looking_down(&mut sc, 1.5, 100.0);
    let scene = proxy(&sc, meshes);
    assert_eq!(scene.light_patches().len(), 1, "a closed box is one light");
    let imp = gather(&scene, &opts(48, 36, 4)).unwrap();
    assert_eq!(imp.mesh(lamp).unwrap().shadow, 0.0);
    assert_eq!(imp.mesh(lamp).unwrap().silhouette_sum(), 0.0);
    assert!(imp.mesh(blocker).unwrap().shadow > 0.0);
}

/// A box's shadow on the floor under a point light, beside a white wall that a strong spot lights from
/// below the box; the spot's cone reaches neither the floor nor the box, so the shadow is filled only by
/// light the wall reflects. Returns the scene and the box.
fn shadow_filled_by_a_lit_wall(spot: f32) -> (ProxyScene, u32) {
    let mut sc = Scene::default();
    let white = material(&mut sc, diffuse(0.8));
    let mut meshes = Vec::new();
    add_mesh(&mut sc, &mut meshes, floor_sheet(10.0, 4, white), Transform::IDENTITY);
    let b = cuboid("box", Vec3::new(-0.5, 2.5, -0.5), Vec3::new(0.5, 3.5, 0.5), white);
    let occluder = add_mesh(&mut sc, &mut meshes, b, Transform::IDENTITY);
    // The plane x = 2, facing -x, 10 wide and 6 high.
    let wall = sheet(
        "wall",
        Vec3::new(2.0, 0.0, 5.0),
        Vec3::new(0.0, 0.0, -10.0),
        Vec3::new(0.0, 6.0, 0.0),
        4,
        white,
    );
    add_mesh(&mut sc, &mut meshes, wall, Transform::IDENTITY);
    add_point_light(&mut sc, Vec3::new(0.0, 6.0, 0.0), 60.0);
    sc.lights.push(SceneLight {
        name: Some("spot".into()),
        color: [1.0; 3],
        intensity: spot,
        range: None,
        kind: SceneLightKind::Spot {
            inner_cone_angle: 1.1,
            outer_cone_angle: 1.2,
        },
    });
    // At (0.5, 1.5, 0) shining along +x (a node's -z turned by -90 degrees about y): the floor under
    // the box is 108 degrees off its axis, the box 90 degrees and more, outside the 69-degree cone.
    sc.nodes.push(Node {
        transform: Transform::Trs {
            translation: [0.5, 1.5, 0.0],
            rotation: Quat::from_rotation_y(-std::f32::consts::FRAC_PI_2).to_array(),
            scale: [1.0; 3],
        },
        light: Some(sc.lights.len() as u32 - 1),
        ..Default::default()
    });
    sc.roots.push(sc.nodes.len() as u32 - 1);
    camera_node(
        &mut sc,
        crate::generate::look_at(Vec3::new(-1.0, 4.0, 5.0), Vec3::ZERO),
        50.0,
    );
    (proxy(&sc, meshes), occluder)
}

/// Issue 14: the outshining test judges a shadow against the radiance the path found at its receiver
/// (paper section 3.3, `L(z)`), the light reflected into the shadow included. A shadow filled in by the
/// wall's inter-reflection was never judged outshone when only a sample of the other lights' direct
/// light counted (the spot does not reach the shadow); now where the path's bounce found the wall's
/// light, and with the spot off nowhere.
#[test]
fn a_shadow_filled_in_by_inter_reflection_is_outshone() {
    let o = GatherOptions {
        max_depth: 3,
        ..opts(64, 48, 16)
    };
    let run = |spot: f32, outshining: bool| {
        let (scene, occ) = shadow_filled_by_a_lit_wall(spot);
        let imp = gather(
            &scene,
            &GatherOptions {
                outshining,
                ..o.clone()
            },
        )
        .unwrap();
        let masks = imp.masks.clone().unwrap();
        let count = |v: &[u32]| v.iter().map(|&n| n as u64).sum::<u64>();
        (
            imp.mesh(occ).unwrap().shadow,
            count(&masks.shadow),
            count(&masks.outshone),
        )
    };
    let (control, _, _) = run(2000.0, false);
    let (filled, shadows, outshone) = run(2000.0, true);
    assert!(control > 0.0);
    // More than half of the estimates (none before), and their importance.
    assert!(outshone > shadows, "outshone {outshone}, kept {shadows}");
    assert!(filled < 0.5 * control, "{filled} vs {control} without the test");
    // The spot off: the wall reflects the dim light only, and next to nothing is outshone (a few
    // bounced paths, judged by their own estimate).
    let (_, shadows, outshone) = run(0.0, true);
    assert!(
        shadows > 100 && 20 * outshone < shadows,
        "{outshone} outshone, {shadows} kept"
    );
}

/// The figure-1 scene lit by an environment map instead of its light: a sun (one bright texel near the
/// zenith, +Y up) gets a small cluster of its own and the out-of-view caster's shadow silhouettes count,
/// while an overcast sky of the same power casts soft shadows and the caster gets a far smaller share.
#[test]
fn an_environment_map_sun_casts_silhouettes_and_an_overcast_sky_does_not() {
    let (mut sc, meshes) = figure1(Figure1Light::Point);
    for n in &mut sc.nodes {
        n.light = None;
    }
    sc.lights.clear();
    let caster = mesh_index(&proxy(&sc, meshes.clone()), "caster");
    let (w, h) = (64u32, 32u32);
    let sky = vec![Vec3::splat(0.01); (w * h) as usize];
    let mut sun = sky.clone();
    // Row 0, the texels nearest the zenith.
    sun[10] = Vec3::splat(2.0e5);
    let sun_env = crate::trace::Environment::new(w, h, sun).unwrap();
    let power = sun_env.power();
    let overcast = crate::trace::Environment::new(w, h, sky.clone()).unwrap();
    let overcast_power = overcast.power();
    let overcast =
        crate::trace::Environment::new(w, h, sky.iter().map(|l| *l * (power / overcast_power) as f32).collect())
            .unwrap();
    let o = GatherOptions {
        max_depth: 1,
        ..opts(160, 120, 8)
    };
    let run = |env: crate::trace::Environment| {
        let mut s = proxy(&sc, meshes.clone());
        s.set_environment(env);
        let imp = gather(&s, &o).unwrap();
        let b = quarter_budgets(&s, &imp);
        let total: u64 = b.iter().map(|x| x.1).sum();
        let share = b.iter().find(|x| x.0 == caster).unwrap().1 as f64 / total as f64;
        (share, imp.mesh(caster).unwrap().silhouette_sum())
    };
    let (sun_share, sun_sil) = run(sun_env);
    let (sky_share, _) = run(overcast);
    assert!(sun_sil > 0.0, "the sun's shadow has silhouettes");
    assert!(
        sky_share < 0.5 * sun_share,
        "caster's share: sun {sun_share}, overcast {sky_share}"
    );
}

// ---------------------------------------------------------------------------------------------------
// Converged importance (`--iterations auto`, issue 15 item 3)

#[test]
fn iterations_read_and_write_as_a_count_or_auto() {
    assert_eq!(Iterations::parse("auto"), Ok(Iterations::Auto));
    assert_eq!(Iterations::parse("AUTO"), Ok(Iterations::Auto));
    assert_eq!(Iterations::parse("12"), Ok(Iterations::Fixed(12)));
    for bad in ["0", "-3", "many", "", "1.5"] {
        assert!(Iterations::parse(bad).is_err(), "{bad}");
    }
    assert_eq!(serde_json::to_string(&Iterations::Fixed(7)).unwrap(), "7");
    assert_eq!(serde_json::to_string(&Iterations::Auto).unwrap(), "\"auto\"");
    // Records from before `auto` hold a number.
    assert_eq!(
        serde_json::from_str::<Iterations>("100").unwrap(),
        Iterations::Fixed(100)
    );
    assert_eq!(
        serde_json::from_str::<Iterations>("\"auto\"").unwrap(),
        Iterations::Auto
    );
    for bad in ["\"most\"", "-1", "2.5", "null"] {
        assert!(serde_json::from_str::<Iterations>(bad).is_err(), "{bad}");
    }
    let o = GatherOptions {
        iterations: Iterations::Auto,
        ..Default::default()
    };
    let back: GatherOptions = serde_json::from_str(&serde_json::to_string(&o).unwrap()).unwrap();
    assert_eq!(back, o);
}

#[test]
fn the_rounds_grow_by_about_the_square_root_of_two() {
    let mut n = 1;
    let mut seen = vec![n];
    while n < 40 {
        n = stable::next_round(n);
        seen.push(n);
    }
    assert_eq!(seen, [1, 2, 3, 5, 8, 12, 17, 25, 36, 51]);
    assert_eq!(stable::next_round(u32::MAX), u32::MAX);
}

/// Auto's first round gathers as many paths as 2 iterations at 800x600, whatever the image size, and at
/// least 2 iterations, within the most iterations.
#[test]
fn the_first_round_gathers_the_paths_of_two_iterations_at_800_by_600() {
    assert_eq!(auto_first_round(800, 600, 256), 2);
    assert_eq!(auto_first_round(400, 300, 256), 8);
    assert_eq!(auto_first_round(200, 150, 256), 32);
    // Rounded up: 960,000 / 640 x 360 pixels.
    assert_eq!(auto_first_round(640, 360, 256), 5);
    // At least 2 paths per pixel.
    assert_eq!(auto_first_round(1000, 1000, 256), 2);
    assert_eq!(auto_first_round(1600, 1200, 256), 2);
    assert_eq!(auto_first_round(3840, 2160, 256), 2);
    assert_eq!(auto_first_round(3840, 2160, 1), 1);
    assert_eq!(auto_first_round(40, 30, 256), 256);
    assert_eq!(auto_first_round(40, 30, 85), 85);
    assert_eq!(auto_first_round(0, 0, 0), 1);
    let o = GatherOptions {
        iterations: Iterations::Auto,
        ..opts(40, 30, 1)
    };
    let (sc, meshes) = figure1(Figure1Light::Point);
    let g = gather(&proxy(&sc, meshes), &o).unwrap();
    assert_eq!(g.rounds[0].iterations, AUTO_MAX_ITERATIONS, "{:?}", g.rounds);
}

/// With one camera, auto's `n` iterations are `0..n` at every pixel, as a fixed count of `n`: the same
/// paths, summed as two checkerboard halves and then added, so equal to rounding (and the masks, counts,
/// exactly). Auto stops where its noise is under the bounds, or at the most iterations; a seed gives
/// bit-identical results on any thread count.
#[test]
fn auto_gathers_what_a_fixed_count_of_its_iterations_gathers() {
    let (sc, meshes) = figure1(Figure1Light::Area);
    let scene = proxy(&sc, meshes);
    let o = GatherOptions {
        iterations: Iterations::Auto,
        ..opts(40, 30, 1)
    };
    let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
    // The first round as at 800x600 (4 iterations), so that this small image takes several rounds.
    let auto = pool(2).install(|| gather_auto_from(&scene, &o, 4).unwrap());
    let one = pool(1).install(|| gather_auto_from(&scene, &o, 4).unwrap());
    assert!(auto.rounds.len() >= 3, "{:?}", auto.rounds);
    assert_eq!(bits(&auto), bits(&one));
    assert_eq!(auto, one);
    let n = auto.iterations;
    let last = *auto.rounds.last().unwrap();
    assert_eq!(last.iterations, n);
    let stable = last.noise.is_stable();
    assert!(stable || n == AUTO_MAX_ITERATIONS, "{:?}", auto.rounds);
    // The first round takes the least, every round before the last was not yet stable, and the rounds
    // follow `next_round`.
    assert_eq!(auto.rounds[0].iterations, 4);
    for w in auto.rounds.windows(2) {
        assert_eq!(
            w[1].iterations,
            stable::next_round(w[0].iterations).min(AUTO_MAX_ITERATIONS)
        );
        assert!(!w[0].noise.is_stable());
    }
    let fixed = gather(&scene, &opts(40, 30, n)).unwrap();
    assert!(fixed.rounds.is_empty());
    assert_eq!(auto.masks, fixed.masks);
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * (a.abs() + b.abs()) + 1e-300;
    for (what, a, b) in [
        ("E_mean", auto.e_mean, fixed.e_mean),
        ("L_mean", auto.l_mean, fixed.l_mean),
        ("D_mean", auto.d_mean, fixed.d_mean),
    ] {
        assert!(close(a, b), "{what}: {a} against {b}");
    }
    let mut compared = 0;
    for (a, f) in auto.meshes.iter().flatten().zip(fixed.meshes.iter().flatten()) {
        assert_eq!((a.iterations, a.width, a.height), (f.iterations, f.width, f.height));
        assert!(
            close(a.shadow, f.shadow),
            "ISS_M of mesh {}: {} against {}",
            a.mesh,
            a.shadow,
            f.shadow
        );
        for (x, y) in [
            (&a.view, &f.view),
            (&a.irradiance, &f.irradiance),
            (&a.estimates, &f.estimates),
            (&a.silhouette, &f.silhouette),
        ] {
            for (x, y) in x.iter().zip(y) {
                assert!(close(*x, *y), "mesh {}: {x} against {y}", a.mesh);
                compared += usize::from(*x > 0.0);
            }
        }
        // The counts add up exactly across the halves.
        assert_eq!(a.counts, f.counts, "C_T of mesh {}", a.mesh);
    }
    assert!(compared > 100, "{compared}");
}

/// Two sheets with view importance alone, given by hand: identical halves have no noise; one half
/// seeing the second sheet 16 times brighter moves a sixth of the budget (shares 1/2, 1/2 against 1/3,
/// 2/3 with `K ~ B^(1/4)`), but no rank within the sheet; a local change moves ranks, the more the
/// larger it is, whichever half it is in.
#[test]
fn the_noise_of_two_halves_is_what_they_differ_in() {
    let mut sc = Scene::default();
    let mut meshes = Vec::new();
    let grey = material(&mut sc, diffuse(0.5));
    for (name, x) in [("a", -2.0), ("b", 2.0)] {
        let d = sheet(name, Vec3::new(x, 0.0, 0.0), Vec3::X, Vec3::Z, 4, grey);
        add_mesh(&mut sc, &mut meshes, d, Transform::IDENTITY);
    }
    let scene = proxy(&sc, meshes);
    let areas = stable::Areas::of(&scene);
    let half = |scale: [f64; 2], bump: f64| -> Vec<Option<MeshImportance>> {
        scene
            .meshes()
            .iter()
            .enumerate()
            .map(|(i, m)| {
                let faces = m.as_ref().unwrap().face_count();
                let mut view: Vec<f64> = (0..faces).map(|f| scale[i] * (1.0 + f as f64)).collect();
                if i == 0 {
                    view[0] *= bump;
                }
                Some(MeshImportance {
                    iterations: 1,
                    width: 800,
                    height: 600,
                    e_mean: 1.0,
                    l_mean: 1.0,
                    d_mean: 1.0,
                    view,
                    ..MeshImportance::zeroed(i as u32, faces)
                })
            })
            .collect()
    };
    let a = half([1.0, 1.0], 1.0);
    let n = stable::noise(&scene, &areas, &a, &a);
    assert_eq!((n.budget, n.ranking), (0.0, 0.0));
    assert!(n.is_stable());
    let n = stable::noise(&scene, &areas, &a, &half([1.0, 16.0], 1.0));
    assert!((n.budget - 1.0 / 6.0).abs() < 1e-12, "{n:?}");
    assert!(n.ranking.abs() < 1e-12, "{n:?}");
    assert!(!n.is_stable());
    let small = stable::noise(&scene, &areas, &a, &half([1.0, 1.0], 2.0));
    let large = stable::noise(&scene, &areas, &a, &half([1.0, 1.0], 8.0));
    let swapped = stable::noise(&scene, &areas, &half([1.0, 1.0], 8.0), &a);
    assert!(
        small.ranking > 0.0 && large.ranking > small.ranking,
        "{small:?} {large:?}"
    );
    assert!((swapped.ranking - large.ranking).abs() < 1e-12 && (swapped.budget - large.budget).abs() < 1e-12);
    // A half that saw nothing at all is as unstable as it gets; nothing in either half is stable.
    let dark = half([0.0, 0.0], 1.0);
    assert!(!stable::noise(&scene, &areas, &a, &dark).is_stable());
    assert!(stable::noise(&scene, &areas, &dark, &dark).is_stable());
}
