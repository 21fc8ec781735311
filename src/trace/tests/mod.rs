//! Tests of the tracer on scenes with known answers: ray queries against brute force, a white furnace, a
//! point, spot and directional light over a diffuse plane, a mirror and glass that create no energy, a
//! glass slab's transmittance, determinism across thread counts, and the observer's view of paths.

use std::path::Path;

use glam::{Mat4, Quat, Vec3, Vec3A};

use super::accel::{BvhTri, LocalRay};
use super::light::spot_falloff;
use super::*;
use crate::scene::{
    Camera as SceneCamera, Light as SceneLight, LightKind as SceneLightKind, Material as SceneMaterial, Mesh, Node,
    Projection, Scene, Transform,
};
use crate::store::{Primitive, Store};

// ---------------------------------------------------------------------------------------------------
// Scene building

struct TestScene {
    scene: Scene,
    meshes: Vec<MeshData>,
}

impl TestScene {
    fn new() -> TestScene {
        TestScene {
            scene: Scene::default(),
            meshes: Vec::new(),
        }
    }

    fn material(&mut self, m: SceneMaterial) -> u32 {
        self.scene.materials.push(m);
        (self.scene.materials.len() - 1) as u32
    }

    fn mesh(&mut self, d: MeshData) -> u32 {
        self.scene.meshes.push(Mesh { name: d.name.clone() });
        self.meshes.push(d);
        (self.meshes.len() - 1) as u32
    }

    fn node(&mut self, n: Node) -> u32 {
        self.scene.nodes.push(n);
        let i = (self.scene.nodes.len() - 1) as u32;
        self.scene.roots.push(i);
        i
    }

    fn instance(&mut self, mesh: u32, m: Mat4) -> u32 {
        self.node(Node {
            transform: Transform::Matrix(m.to_cols_array()),
            mesh: Some(mesh),
            ..Default::default()
        })
    }

    fn camera(&mut self, m: Mat4, yfov_deg: f32) {
        self.scene.cameras.push(SceneCamera {
            name: None,
            projection: Projection::Perspective {
                yfov: yfov_deg.to_radians(),
                aspect_ratio: None,
                znear: 0.01,
                zfar: None,
            },
        });
        let c = (self.scene.cameras.len() - 1) as u32;
        self.node(Node {
            transform: Transform::Matrix(m.to_cols_array()),
            camera: Some(c),
            ..Default::default()
        });
    }

    fn light(&mut self, kind: SceneLightKind, intensity: f32, m: Mat4) {
        self.scene.lights.push(SceneLight {
            name: None,
            color: [1.0; 3],
            intensity,
            range: None,
            kind,
        });
        let l = (self.scene.lights.len() - 1) as u32;
        self.node(Node {
            transform: Transform::Matrix(m.to_cols_array()),
            light: Some(l),
            ..Default::default()
        });
    }

    /// Through a store, as the pipeline loads it.
    fn load(self, dir: &Path) -> ProxyScene {
        let store = write_store(dir, self.scene, &self.meshes);
        ProxyScene::load(&store, None).unwrap()
    }

    fn in_memory(self) -> ProxyScene {
        let meshes = self
            .meshes
            .into_iter()
            .enumerate()
            .map(|(i, d)| (i as u32, d))
            .collect();
        ProxyScene::from_meshes(&self.scene, meshes).unwrap()
    }
}

fn write_store(dir: &Path, scene: Scene, meshes: &[MeshData]) -> Store {
    let mut s = Store::create(dir, scene, false).unwrap();
    let mut g = s.begin_generation("import", None, "{}").unwrap();
    for (i, m) in meshes.iter().enumerate() {
        let mut w = g.mesh_writer(i as u32, &m.name).unwrap();
        w.push_positions(&m.positions).unwrap();
        if !m.normals.is_empty() {
            w.push_normals(&m.normals).unwrap();
        }
        if !m.uvs.is_empty() {
            w.push_uvs(&m.uvs).unwrap();
        }
        if m.primitives.is_empty() {
            w.push_triangles(&m.triangles).unwrap();
        }
        for p in &m.primitives {
            w.begin_primitive(p.material);
            let a = p.first_triangle as usize;
            w.push_triangles(&m.triangles[a..a + p.triangle_count as usize])
                .unwrap();
        }
        g.add_geometry(i as u32, w).unwrap();
    }
    s.commit(g).unwrap();
    s
}

fn one_primitive(n: usize, material: Option<u32>) -> Vec<Primitive> {
    vec![Primitive {
        material,
        first_triangle: 0,
        triangle_count: n as u64,
    }]
}

/// Turn every triangle so that its front normal points away from (`out`) or towards `center`.
fn orient(d: &mut MeshData, center: Vec3, out: bool) {
    for t in &mut d.triangles {
        let [a, b, c] = t.map(|i| Vec3::from(d.positions[i as usize]));
        let n = (b - a).cross(c - a);
        let away = n.dot((a + b + c) / 3.0 - center) > 0.0;
        if away != out {
            t.swap(1, 2);
        }
    }
}

/// A UV sphere without vertex normals (flat facets), facing outwards or inwards.
fn sphere(radius: f32, n_lat: u32, n_lon: u32, out: bool, material: Option<u32>) -> MeshData {
    let mut p = vec![[0.0, 0.0, radius]];
    for i in 1..n_lat {
        let th = std::f32::consts::PI * i as f32 / n_lat as f32;
        for j in 0..n_lon {
            let ph = std::f32::consts::TAU * j as f32 / n_lon as f32;
            p.push([
                radius * th.sin() * ph.cos(),
                radius * th.sin() * ph.sin(),
                radius * th.cos(),
            ]);
        }
    }
    p.push([0.0, 0.0, -radius]);
    let ring = |i: u32, j: u32| 1 + (i - 1) * n_lon + j % n_lon;
    let south = p.len() as u32 - 1;
    let mut t = Vec::new();
    for j in 0..n_lon {
        t.push([0, ring(1, j), ring(1, j + 1)]);
        t.push([south, ring(n_lat - 1, j + 1), ring(n_lat - 1, j)]);
    }
    for i in 1..n_lat - 1 {
        for j in 0..n_lon {
            t.push([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)]);
            t.push([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]);
        }
    }
    let n = t.len();
    let mut d = MeshData {
        uvs: Vec::new(),
        uvs1: Vec::new(),
        colors: Vec::new(),
        name: "sphere".into(),
        positions: p,
        normals: Vec::new(),
        triangles: t,
        primitives: one_primitive(n, material),
    };
    orient(&mut d, Vec3::ZERO, out);
    d
}

/// A parallelogram `c, c + u, c + u + v, c + v`; its front normal is `u x v`.
fn quad(c: Vec3, u: Vec3, v: Vec3, material: Option<u32>) -> MeshData {
    MeshData {
        uvs: Vec::new(),
        uvs1: Vec::new(),
        colors: Vec::new(),
        name: "quad".into(),
        positions: vec![c.into(), (c + u).into(), (c + u + v).into(), (c + v).into()],
        normals: Vec::new(),
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        primitives: one_primitive(2, material),
    }
}

/// An axis-aligned box facing outwards.
fn cuboid(lo: Vec3, hi: Vec3, material: Option<u32>) -> MeshData {
    let mut p = Vec::new();
    for i in 0..8 {
        p.push([
            if i & 1 == 0 { lo.x } else { hi.x },
            if i & 2 == 0 { lo.y } else { hi.y },
            if i & 4 == 0 { lo.z } else { hi.z },
        ]);
    }
    let faces = [
        [0, 2, 6, 4],
        [1, 3, 7, 5],
        [0, 1, 5, 4],
        [2, 3, 7, 6],
        [0, 1, 3, 2],
        [4, 5, 7, 6],
    ];
    let mut t = Vec::new();
    for f in faces {
        t.push([f[0], f[1], f[2]]);
        t.push([f[0], f[2], f[3]]);
    }
    let mut d = MeshData {
        uvs: Vec::new(),
        uvs1: Vec::new(),
        colors: Vec::new(),
        name: "box".into(),
        positions: p,
        normals: Vec::new(),
        triangles: t,
        primitives: one_primitive(12, material),
    };
    orient(&mut d, 0.5 * (lo + hi), true);
    d
}

/// A flat `n x n` grid in the z = 0 plane (flat BVH boxes, shared edges).
fn grid(n: u32, size: f32) -> MeshData {
    let mut p = Vec::new();
    for i in 0..=n {
        for j in 0..=n {
            p.push([
                size * (j as f32 / n as f32 - 0.5),
                size * (i as f32 / n as f32 - 0.5),
                0.0,
            ]);
        }
    }
    let idx = |i: u32, j: u32| i * (n + 1) + j;
    let mut t = Vec::new();
    for i in 0..n {
        for j in 0..n {
            t.push([idx(i, j), idx(i, j + 1), idx(i + 1, j + 1)]);
            t.push([idx(i, j), idx(i + 1, j + 1), idx(i + 1, j)]);
        }
    }
    let k = t.len();
    MeshData {
        uvs: Vec::new(),
        uvs1: Vec::new(),
        colors: Vec::new(),
        name: "grid".into(),
        positions: p,
        normals: Vec::new(),
        triangles: t,
        primitives: one_primitive(k, None),
    }
}

fn soup(rng: &mut Rng, n: usize) -> MeshData {
    let mut p = Vec::new();
    let mut t = Vec::new();
    for i in 0..n {
        let c = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 2.0 - 1.0;
        for _ in 0..3 {
            let o = (Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) - 0.5) * 0.6;
            p.push((c + o).into());
        }
        let b = 3 * i as u32;
        t.push([b, b + 1, b + 2]);
    }
    MeshData {
        uvs: Vec::new(),
        uvs1: Vec::new(),
        colors: Vec::new(),
        name: "soup".into(),
        positions: p,
        normals: Vec::new(),
        triangles: t,
        primitives: one_primitive(n, None),
    }
}

fn diffuse(a: f32) -> SceneMaterial {
    SceneMaterial {
        base_color: [a, a, a, 1.0],
        metallic: 0.0,
        roughness: 1.0,
        ior: 1.0,
        ..Default::default()
    }
}

fn emitter(le: f32) -> SceneMaterial {
    SceneMaterial {
        base_color: [0.0, 0.0, 0.0, 1.0],
        metallic: 0.0,
        roughness: 1.0,
        ior: 1.0,
        emissive: [1.0; 3],
        emissive_strength: le,
        ..Default::default()
    }
}

fn glass(ior: f32) -> SceneMaterial {
    SceneMaterial {
        base_color: [1.0; 4],
        metallic: 0.0,
        roughness: 0.0,
        transmission: 1.0,
        ior,
        ..Default::default()
    }
}

/// The world matrix of a glTF camera at `eye` looking at `target` (the camera looks down its -Z).
fn look_at(eye: Vec3, target: Vec3, up: Vec3) -> Mat4 {
    let f = (target - eye).normalize();
    let x = f.cross(up).normalize();
    let y = x.cross(f);
    Mat4::from_cols(x.extend(0.0), y.extend(0.0), (-f).extend(0.0), eye.extend(1.0))
}

fn random_transform(r: &mut Rng) -> Mat4 {
    let q = Quat::from_xyzw(
        r.next_f32() - 0.5,
        r.next_f32() - 0.5,
        r.next_f32() - 0.5,
        r.next_f32() - 0.5,
    )
    .normalize();
    let mut s = Vec3::new(
        0.3 + 1.7 * r.next_f32(),
        0.3 + 1.7 * r.next_f32(),
        0.3 + 1.7 * r.next_f32(),
    );
    if r.next_f32() < 0.3 {
        s.x = -s.x;
    }
    let t = (Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5) * 6.0;
    Mat4::from_scale_rotation_translation(s, q, t)
}

// ---------------------------------------------------------------------------------------------------
// Ray queries

/// Every hit on the segment, by intersecting every triangle of every instance (same triangle test in the
/// same space, so the traversal is what is being checked: world space for a mesh in the flat BVH, object
/// space for the others), sorted by distance.
fn brute_force(s: &ProxyScene, ray: &Ray, tmin: f32, tmax: f32) -> Vec<Hit> {
    let mut out = Vec::new();
    let o = Vec3A::from(ray.origin);
    let d = Vec3A::from(ray.dir);
    if LocalRay::new(o, d, tmin).is_none() {
        return out;
    }
    for (ii, inst) in s.instances().iter().enumerate() {
        let m = s.mesh(inst.mesh).unwrap();
        let flat = s.in_flat_bvh(ii as u32);
        let lr = if flat {
            LocalRay::new(o, d, tmin)
        } else {
            LocalRay::new(
                inst.to_object.transform_point3a(o),
                inst.to_object.transform_vector3a(d),
                tmin,
            )
        };
        let Some(lr) = lr else {
            continue;
        };
        for (f, t) in m.triangles.iter().enumerate() {
            let tri = BvhTri::new(if flat {
                super::scene::world_corners(inst, m, f as u32)
            } else {
                t.map(|i| m.positions[i as usize])
            });
            if let Some((t, u, v)) = lr.intersect(&tri, tmax) {
                out.push(Hit {
                    t,
                    instance: ii as u32,
                    mesh: inst.mesh,
                    face: f as u32,
                    u,
                    v,
                });
            }
        }
    }
    out.sort_by(|a, b| a.t.total_cmp(&b.t));
    out
}

/// A uniform random point of the box from `lo` of extent `size` (x, y, z drawn in that order).
fn in_box(r: &mut Rng, lo: Vec3, size: Vec3) -> Vec3 {
    let (x, y, z) = (r.next_f32(), r.next_f32(), r.next_f32());
    lo + size * Vec3::new(x, y, z)
}

fn same_t(a: f32, b: f32) -> bool {
    (a - b).abs() <= 1e-4 * a.abs().max(b.abs()).max(1e-6)
}

/// `got` is the hit `want` or one at the same distance (a tie the traversal may break either way).
fn agrees(got: &Hit, want: &Hit, all: &[Hit]) -> bool {
    if got.key() == want.key() {
        return same_t(got.t, want.t);
    }
    got.t == want.t && all.iter().any(|h| h.key() == got.key() && h.t == got.t)
}

#[test]
fn ray_queries_agree_with_brute_force_on_random_scenes() {
    for seed in 0..4u64 {
        let mut r = Rng::new(100 + seed);
        let mut ts = TestScene::new();
        let m_soup = ts.mesh(soup(&mut r, 300));
        let m_sphere = ts.mesh(sphere(0.8, 10, 20, true, None));
        let m_grid = ts.mesh(grid(12, 2.0));
        let m_box = ts.mesh(cuboid(Vec3::splat(-0.5), Vec3::new(0.5, 0.2, 0.5), None));
        let _unused = ts.mesh(soup(&mut r, 5));
        let m_single = ts.mesh(soup(&mut r, 1));
        for m in [m_soup, m_sphere, m_grid, m_box, m_soup, m_sphere, m_grid, m_single] {
            let t = random_transform(&mut r);
            ts.instance(m, t);
        }
        // One axis-aligned instance, so that axis-parallel rays meet flat boxes.
        ts.instance(m_grid, Mat4::IDENTITY);
        let s = ts.in_memory();
        assert_eq!(s.instances().len(), 9);
        // The box and the single triangle are placed once: their triangles are in the flat BVH, in world
        // space; the others under the instance BVH. Both kinds of traversal are checked.
        let flat: Vec<bool> = (0..9).map(|i| s.in_flat_bvh(i)).collect();
        assert_eq!(flat, [false, false, false, true, false, false, false, true, false]);
        let (lo, hi) = s.bounds();
        let pick = |r: &mut Rng| lo + (hi - lo) * Vec3::new(r.next_f32(), r.next_f32(), r.next_f32());
        let (mut n_hit, mut n_two, mut n_three) = (0, 0, 0);
        let n_rays = if cfg!(debug_assertions) { 700 } else { 1500 };
        for k in 0..n_rays {
            let o = (pick(&mut r) - 0.5 * (lo + hi)) * 1.4 + 0.5 * (lo + hi);
            // Aim at a random point of a random face of a random instance, or anywhere in the bounds.
            let ii = (r.next_u64() % s.instances().len() as u64) as u32;
            let nf = s.mesh(s.instances()[ii as usize].mesh).unwrap().face_count() as u64;
            let [a, b, c] = s.face_vertices_world(ii, (r.next_u64() % nf) as u32);
            let (u, v) = super::sampling::uniform_triangle(r.next_2d());
            let target = if k % 4 == 3 {
                pick(&mut r)
            } else {
                a + (b - a) * u + (c - a) * v
            };
            let mut d = target - o;
            match k % 7 {
                0 => d = Vec3::new(0.0, 0.0, if d.z < 0.0 { -1.0 } else { 1.0 }),
                1 => d.x = 0.0,
                2 => d = Vec3::new(r.next_f32() - 0.5, r.next_f32() - 0.5, r.next_f32() - 0.5),
                _ => {}
            }
            if d == Vec3::ZERO {
                continue;
            }
            if k % 5 == 0 {
                d = d.normalize();
            }
            let ray = Ray::new(o, d);
            let tmin = if k % 3 == 0 { r.next_f32() * 0.5 } else { 0.0 };
            let tmax = if k % 4 == 0 { 0.2 + r.next_f32() } else { f32::INFINITY };
            let all = brute_force(&s, &ray, tmin, tmax);
            let closest = s.closest_hit(&ray, tmin, tmax);
            match (closest, all.first()) {
                (Some(g), Some(w)) => {
                    n_hit += 1;
                    assert!(
                        agrees(&g, w, &all),
                        "seed {seed} ray {k}: closest {g:?}, brute force {w:?}"
                    );
                    assert_eq!(g.mesh, s.instances()[g.instance as usize].mesh);
                }
                (None, None) => {}
                (g, w) => panic!("seed {seed} ray {k}: closest {g:?}, brute force {w:?}"),
            }
            assert_eq!(s.any_hit(&ray, tmin, tmax), !all.is_empty(), "seed {seed} ray {k}");
            let two = s.first_two_hits(&ray, tmin, tmax);
            let mut distinct: Vec<Hit> = Vec::new();
            for h in &all {
                if !distinct.iter().any(|x| x.key() == h.key()) {
                    distinct.push(*h);
                }
            }
            match (two.first, distinct.first()) {
                (Some(g), Some(w)) => assert!(agrees(&g, w, &all), "seed {seed} ray {k}: first {g:?} vs {w:?}"),
                (None, None) => {}
                (g, w) => panic!("seed {seed} ray {k}: first {g:?}, brute force {w:?}"),
            }
            match (two.second, distinct.get(1)) {
                (Some(g), Some(w)) => {
                    n_two += 1;
                    assert!(agrees(&g, w, &all), "seed {seed} ray {k}: second {g:?} vs {w:?}");
                    assert_ne!(two.first.unwrap().key(), g.key());
                    assert!(two.first.unwrap().t <= g.t);
                }
                (None, None) => {}
                (g, w) => panic!("seed {seed} ray {k}: second {g:?}, brute force {w:?}"),
            }
            // Three nearest: the first two as above, then the third distinct face.
            let three = s.first_hits::<3>(&ray, tmin, tmax);
            assert_eq!([three[0], three[1]], [two.first, two.second], "seed {seed} ray {k}");
            match (three[2], distinct.get(2)) {
                (Some(g), Some(w)) => {
                    n_three += 1;
                    assert!(agrees(&g, w, &all), "seed {seed} ray {k}: third {g:?} vs {w:?}");
                    assert!(three[..2]
                        .iter()
                        .all(|h| h.unwrap().key() != g.key() && h.unwrap().t <= g.t));
                }
                (None, None) => {}
                (g, w) => panic!("seed {seed} ray {k}: third {g:?}, brute force {w:?}"),
            }
        }
        assert!(
            n_hit > n_rays / 3 && n_two > n_rays / 5 && n_three > n_rays / 10,
            "too few hits to test anything: {n_hit} {n_two} {n_three}"
        );
    }
}

/// A camera ray's closest hit from its pixel's list of the flat BVH's triangles (`primary`) is the
/// traversal's, bit for bit: on a soup of overlapping triangles, a grid, a quad through one camera's eye
/// and a mesh placed twice (in the instance BVH, traversed after the list), seen from outside, from
/// inside (triangles behind, beside and through the eye), orthographically from far off the origin, and
/// straight down the grid with the pixels' corners on its vertices (jitter 0 goes through a vertex, 0.5
/// along an edge). Most pixels have a list, so the lists are what is checked.
#[test]
fn camera_rays_find_the_traversals_hits_in_their_pixels_lists() {
    let mut r = Rng::new(31);
    let mut ts = TestScene::new();
    let soup = ts.mesh(soup(&mut r, 150));
    let grid = ts.mesh(grid(16, 4.0));
    let through = ts.mesh(quad(Vec3::new(-0.7, -0.7, 0.0), Vec3::X * 1.4, Vec3::Y * 1.4, None));
    let twice = ts.mesh(sphere(0.3, 6, 8, true, None));
    ts.instance(soup, Mat4::IDENTITY);
    ts.instance(grid, Mat4::from_translation(Vec3::new(0.0, 0.0, -1.2)));
    ts.instance(through, Mat4::IDENTITY);
    ts.instance(twice, Mat4::from_translation(Vec3::new(1.5, 0.0, 0.0)));
    ts.instance(twice, Mat4::from_translation(Vec3::new(-1.5, 0.5, 0.3)));
    let scene = ts.in_memory();
    let perspective = |eye: Vec3, target: Vec3, yfov: f32| {
        let p = Projection::Perspective {
            yfov: yfov.to_radians(),
            aspect_ratio: None,
            znear: 0.01,
            zfar: None,
        };
        Camera::from_node(look_at(eye, target, Vec3::Z), &p, None).unwrap()
    };
    let orthographic = |eye: Vec3, target: Vec3, up: Vec3, mag: f32| {
        let p = Projection::Orthographic {
            xmag: mag,
            ymag: mag,
            znear: 0.01,
            zfar: 100.0,
        };
        Camera::from_node(look_at(eye, target, up), &p, None).unwrap()
    };
    let cameras = [
        (perspective(Vec3::new(0.3, -5.0, 1.5), Vec3::ZERO, 50.0), 40, 30),
        (perspective(Vec3::ZERO, Vec3::new(1.0, 0.3, 0.2), 100.0), 40, 30),
        (
            perspective(Vec3::new(0.2, 0.1, 0.4), Vec3::new(-1.0, 0.2, -0.9), 70.0),
            33,
            47,
        ),
        (
            orthographic(Vec3::new(3.0, -1000.0, 0.5), Vec3::new(3.0, 0.0, 0.5), Vec3::Z, 4.0),
            40,
            40,
        ),
        (
            orthographic(Vec3::new(0.0, 0.0, 5.0), Vec3::new(0.0, 0.0, 0.0), Vec3::Y, 2.0),
            16,
            16,
        ),
    ];
    let mut jitters = vec![[0.0, 0.0], [0.5, 0.0], [0.0, 0.5], [0.5, 0.5], [0.99999994, 0.99999994]];
    jitters.extend((0..6).map(|_| [r.next_f32(), r.next_f32()]));
    let bits = |h: Option<Hit>| h.map(|h| (h.t.to_bits(), h.instance, h.face, h.u.to_bits(), h.v.to_bits()));
    for (k, (camera, w, h)) in cameras.iter().enumerate() {
        let rays = camera.pixel_rays(*w, *h);
        let lists = super::primary::PrimaryLists::build(&scene, &rays, 1 << 24).unwrap();
        let (listed, _) = lists.counts();
        assert!(
            listed * 2 > (w * h) as usize,
            "camera {k}: {listed} of {} pixels listed",
            w * h
        );
        let mut hits = 0;
        for y in 0..*h {
            for x in 0..*w {
                let Some(lanes) = lists.of(x, y) else {
                    continue;
                };
                for j in &jitters {
                    let ray = rays.ray(x as f32 + j[0], y as f32 + j[1]);
                    let traversed = scene.closest_hit(&ray, 0.0, f32::INFINITY);
                    let among = scene.closest_hit_among(&ray, 0.0, f32::INFINITY, Some(lanes));
                    assert_eq!(
                        bits(among),
                        bits(traversed),
                        "camera {k}, pixel ({x}, {y}), jitter {j:?}"
                    );
                    hits += usize::from(traversed.is_some());
                }
            }
        }
        assert!(hits > 0, "camera {k} sees nothing");
    }
}

#[test]
fn rays_along_an_axis_through_vertices_are_not_lost() {
    // A ray with zero direction components lying on a box face was culled: obvhs's quantized boxes can
    // fall short of their triangles by an ulp, and the ray through the sphere's vertex at (~0, -1, ~0)
    // went through the near side to hit the far one (t = 5 instead of 3).
    let mut ts = TestScene::new();
    let m = ts.mesh(sphere(1.0, 8, 12, true, None));
    ts.instance(m, Mat4::IDENTITY);
    let mut r = Rng::new(2);
    let g = ts.mesh(soup(&mut r, 300));
    ts.instance(g, Mat4::from_translation(Vec3::new(0.0, 0.0, 5.0)));
    let s = ts.in_memory();
    let h = s
        .closest_hit(&Ray::new(Vec3::new(0.0, -4.0, 0.0), Vec3::Y), 0.0, f32::INFINITY)
        .unwrap();
    assert_eq!(h.t, 3.0, "{h:?}");
    // Along every axis, through every vertex of both meshes: the same nearest hit as brute force.
    let mut checked = 0;
    for (ii, inst) in s.instances().iter().enumerate() {
        let pm = s.mesh(inst.mesh).unwrap();
        for p in &pm.positions {
            let p = inst.to_world.transform_point3(Vec3::from(*p));
            for axis in [Vec3::X, Vec3::Y, Vec3::Z, -Vec3::X, -Vec3::Y, -Vec3::Z] {
                let ray = Ray::new(p - axis * 10.0, axis);
                let want = brute_force(&s, &ray, 0.0, f32::INFINITY);
                let got = s.closest_hit(&ray, 0.0, f32::INFINITY);
                match (got, want.first()) {
                    (Some(h), Some(w)) => assert!(agrees(&h, w, &want), "instance {ii} {p} {axis}: {h:?} {w:?}"),
                    (None, None) => {}
                    (h, w) => panic!("instance {ii} {p} {axis}: {h:?} against {w:?}"),
                }
                checked += 1;
            }
        }
    }
    assert!(checked > 5000);
}

#[test]
fn first_two_hits_find_both_sides_of_an_occluder() {
    let mut ts = TestScene::new();
    let b = ts.mesh(cuboid(Vec3::splat(-0.5), Vec3::splat(0.5), None));
    let floor = ts.mesh(quad(Vec3::new(-5.0, -5.0, -2.0), Vec3::X * 10.0, Vec3::Y * 10.0, None));
    ts.instance(b, Mat4::IDENTITY);
    ts.instance(floor, Mat4::IDENTITY);
    let s = ts.in_memory();
    let two = s.first_two_hits(&Ray::new(Vec3::new(0.1, 0.2, 3.0), -Vec3::Z), 0.0, f32::INFINITY);
    let (h1, h2) = (two.first.unwrap(), two.second.unwrap());
    assert_eq!((h1.instance, h2.instance), (0, 0));
    assert!((h1.t - 2.5).abs() < 1e-6 && (h2.t - 3.5).abs() < 1e-6);
    let s1 = s.surface(&h1);
    let s2 = s.surface(&h2);
    assert!((s1.ng - Vec3::Z).length() < 1e-6 && (s2.ng + Vec3::Z).length() < 1e-6);
    // Through the box's top diagonal: both faces of the top are hit at the same distance, the two hits are
    // those two distinct faces.
    let two = s.first_two_hits(&Ray::new(Vec3::new(0.0, 0.0, 3.0), -Vec3::Z), 0.0, f32::INFINITY);
    let (h1, h2) = (two.first.unwrap(), two.second.unwrap());
    assert_ne!(h1.face, h2.face);
    assert_eq!(h1.t, h2.t);
    // A segment that ends inside the box sees one face only.
    let two = s.first_two_hits(&Ray::new(Vec3::new(0.1, 0.2, 3.0), -Vec3::Z), 0.0, 3.0);
    assert!(two.first.is_some() && two.second.is_none());
    assert!(s.any_hit(&Ray::new(Vec3::new(0.1, 0.2, 3.0), -Vec3::Z), 0.0, 2.6));
    assert!(!s.any_hit(&Ray::new(Vec3::new(0.1, 0.2, 3.0), -Vec3::Z), 0.0, 2.4));
}

// ---------------------------------------------------------------------------------------------------
// Loading

#[test]
fn a_store_loads_into_a_proxy_with_instances_materials_lights_and_camera() {
    let dir = tempfile::tempdir().unwrap();
    let mut ts = TestScene::new();
    let red = ts.material(diffuse(0.5));
    let glow = ts.material(emitter(3.0));
    let mut q = quad(Vec3::ZERO, Vec3::X, Vec3::Y, None);
    q.triangles.push([0, 1, 3]);
    q.primitives = vec![
        Primitive {
            material: Some(red),
            first_triangle: 0,
            triangle_count: 2,
        },
        Primitive {
            material: Some(glow),
            first_triangle: 2,
            triangle_count: 1,
        },
    ];
    q.normals = vec![[0.0, 0.0, 1.0]; 4];
    let m = ts.mesh(q);
    let culled = ts.mesh(quad(Vec3::ZERO, Vec3::X, Vec3::Y, None));
    ts.instance(m, Mat4::from_translation(Vec3::new(0.0, 0.0, 1.0)));
    ts.instance(m, Mat4::from_scale(Vec3::new(-2.0, 1.0, 1.0)));
    ts.instance(culled, Mat4::ZERO);
    ts.camera(Mat4::from_translation(Vec3::new(0.0, 0.0, 5.0)), 40.0);
    ts.light(
        SceneLightKind::Point,
        7.0,
        Mat4::from_translation(Vec3::new(1.0, 2.0, 3.0)),
    );
    ts.light(
        SceneLightKind::Spot {
            inner_cone_angle: 0.1,
            outer_cone_angle: 0.3,
        },
        5.0,
        Mat4::from_rotation_x(std::f32::consts::FRAC_PI_2),
    );
    ts.light(SceneLightKind::Directional, 2.0, Mat4::IDENTITY);
    let s = ts.load(dir.path());

    // The zero-scale instance is left out; the others keep their own transforms (not flattened).
    assert_eq!(s.instances().len(), 2);
    assert_eq!(s.triangle_count(), 3 + 2);
    assert!(s.memory_bytes() > 0);
    let pm = s.mesh(m).unwrap();
    assert_eq!(pm.face_material(0), Some(red));
    assert_eq!(pm.face_material(2), Some(glow));
    assert_eq!(s.materials().len(), 3);

    // Lights: three punctual, then one emissive triangle per instance.
    assert_eq!(s.lights().len(), 5);
    match &s.lights()[0].kind {
        LightKind::Point {
            position, intensity, ..
        } => {
            assert_eq!(*position, Vec3::new(1.0, 2.0, 3.0));
            assert_eq!(*intensity, Vec3::splat(7.0));
        }
        k => panic!("{k:?}"),
    }
    match &s.lights()[1].kind {
        LightKind::Spot {
            direction,
            cos_inner,
            cos_outer,
            ..
        } => {
            // -Z rotated by +90 degrees about X points along +Y.
            assert!((*direction - Vec3::Y).length() < 1e-6, "{direction}");
            assert!((*cos_inner - 0.1f32.cos()).abs() < 1e-6 && (*cos_outer - 0.3f32.cos()).abs() < 1e-6);
        }
        k => panic!("{k:?}"),
    }
    assert!(matches!(s.lights()[2].kind, LightKind::Directional { direction, .. } if direction == -Vec3::Z));
    for (k, inst) in [(3usize, 0u32), (4, 1)] {
        match &s.lights()[k].kind {
            LightKind::Triangle {
                instance,
                face,
                normal,
                area,
                radiance,
                ..
            } => {
                assert_eq!((*instance, *face), (inst, 2));
                assert_eq!(s.emitter_of(inst, 2), Some(k as u32));
                assert_eq!(*radiance, Vec3::splat(3.0));
                // The mirrored instance keeps its front side (glTF: a negative determinant flips winding).
                assert!((*normal - Vec3::Z).length() < 1e-6, "{normal}");
                assert!((*area - if inst == 0 { 0.5 } else { 1.0 }).abs() < 1e-6);
            }
            k => panic!("{k:?}"),
        }
    }
    assert_eq!(s.emitter_of(0, 0), None);

    // The camera comes from its node.
    let c = s.camera(1.0);
    assert_eq!(c.position, Vec3::new(0.0, 0.0, 5.0));
    assert!(matches!(c.projection, CameraProjection::Perspective { yfov } if (yfov - 40f32.to_radians()).abs() < 1e-6));

    // A ray down onto the first instance hits the red face at z = 1, with the stored shading normal.
    let h = s
        .closest_hit(&Ray::new(Vec3::new(0.7, 0.2, 3.0), -Vec3::Z), 0.0, f32::INFINITY)
        .unwrap();
    assert_eq!((h.instance, h.mesh), (0, m));
    assert!((h.t - 2.0).abs() < 1e-6);
    let sh = s.surface(&h);
    assert!((sh.position - Vec3::new(0.7, 0.2, 1.0)).length() < 1e-6);
    assert_eq!(sh.material, red);
    assert!((sh.ns - Vec3::Z).length() < 1e-6);
    // The mirrored instance spans x in [-2, 0].
    let h = s
        .closest_hit(&Ray::new(Vec3::new(-1.5, 0.9, -3.0), Vec3::Z), 0.0, f32::INFINITY)
        .unwrap();
    assert_eq!(h.instance, 1);
    let sh = s.surface(&h);
    assert!((sh.position - Vec3::new(-1.5, 0.9, 0.0)).length() < 1e-6);
    assert!((sh.ng - Vec3::Z).length() < 1e-6);
}

#[test]
fn a_damaged_store_file_skips_its_mesh_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut ts = TestScene::new();
    let m = ts.mesh(sphere(1.0, 6, 8, true, None));
    ts.instance(m, Mat4::IDENTITY);
    let store = write_store(dir.path(), ts.scene, &ts.meshes);
    let entry = store.generation(None).unwrap().meshes[0].clone();
    let (path, range) = crate::store::testing::bytes_of(dir.path(), entry.geometry.as_ref().unwrap());
    let shown = crate::store::testing::shown_geometry(&store, 0);
    let good = std::fs::read(&path).unwrap();
    for i in range.clone().step_by(7) {
        let mut bad = good.clone();
        bad[i] ^= 0x55;
        std::fs::write(&path, &bad).unwrap();
        match ProxyScene::load(&store, None) {
            Err(e) => assert!(e.to_string().contains(&shown), "{e}"),
            Ok(s) => {
                for m in s.skipped() {
                    assert!(m.whole && m.reason.contains(&shown), "{m:?}");
                }
            }
        }
    }
    std::fs::write(&path, &good[..(range.start + range.end) / 2]).unwrap();
    let s = ProxyScene::load(&store, None).unwrap();
    assert_eq!(s.skipped().len(), 1);
    assert!(s.skipped()[0].reason.contains(&shown), "{:?}", s.skipped());
    assert!(s.mesh(0).is_none() && s.instances().is_empty());
    std::fs::write(&path, &good).unwrap();
    assert_eq!(
        ProxyScene::load(&store, None).unwrap().triangle_count(),
        2 * 8 + 2 * 8 * 4
    );
    assert!(ProxyScene::load(&store, Some(9)).is_err());
}

#[test]
fn bad_mesh_data_skips_the_mesh_not_a_panic() {
    let mut ts = TestScene::new();
    let mut q = quad(Vec3::ZERO, Vec3::X, Vec3::Y, Some(5));
    let m = ts.mesh(q.clone());
    ts.instance(m, Mat4::IDENTITY);
    let scene = ts.scene.clone();
    let reason = |q: &MeshData| {
        let s = ProxyScene::from_meshes(&scene, vec![(0, q.clone())]).unwrap();
        assert!(s.mesh(0).is_none() && s.instances().is_empty());
        assert_eq!(s.skipped().len(), 1);
        s.skipped()[0].reason.clone()
    };
    let e = reason(&q);
    assert!(e.contains("material"), "{e}");
    q.primitives[0].material = None;
    q.triangles.push([0, 1, 9]);
    let e = reason(&q);
    assert!(e.contains("past 4"), "{e}");
    q.triangles.pop();
    q.normals = vec![[0.0; 3]];
    assert!(reason(&q).contains("normals"));
    q.normals.clear();
    q.positions[0][1] = f32::NAN;
    assert!(reason(&q).contains("non-finite"));
    q.positions[0][1] = 0.0;
    q.primitives[0].triangle_count = 1;
    assert!(reason(&q).contains("primitive ranges"));
    // The caller's mistakes are errors.
    assert!(ProxyScene::from_meshes(&scene, vec![(3, quad(Vec3::ZERO, Vec3::X, Vec3::Y, None))]).is_err());
    let q = quad(Vec3::ZERO, Vec3::X, Vec3::Y, None);
    assert!(ProxyScene::from_meshes(&scene, vec![(0, q.clone()), (0, q)]).is_err());
    // An empty scene is fine and renders the background.
    let s = ProxyScene::from_meshes(&Scene::default(), Vec::new()).unwrap();
    let img = render(
        &s,
        &RenderOptions {
            width: 4,
            height: 3,
            spp: 2,
            background: [0.5, 0.25, 1.0],
            ..Default::default()
        },
    );
    assert!(img.pixels.iter().all(|p| *p == [0.5, 0.25, 1.0]));
}

// ---------------------------------------------------------------------------------------------------
// Analytic renders

fn opts(w: u32, h: u32, spp: u32, max_depth: u32) -> RenderOptions {
    RenderOptions {
        width: w,
        height: h,
        spp,
        seed: 7,
        max_depth,
        ..Default::default()
    }
}

#[test]
fn white_furnace_converges_to_emission_over_one_minus_albedo() {
    // A closed diffuse sphere of albedo a emitting Le inwards: the radiance everywhere inside is
    // Le / (1 - a), whatever the tessellation (with flat facets the BSDF is exactly Lambertian).
    let dir = tempfile::tempdir().unwrap();
    for &(a, le, tol) in &[(0.5f32, 1.0f32, 0.06f32), (0.8, 0.5, 0.12)] {
        let mut ts = TestScene::new();
        let mut m = diffuse(a);
        m.emissive = [1.0; 3];
        m.emissive_strength = le;
        let mat = ts.material(m);
        let sph = ts.mesh(sphere(1.0, 10, 20, false, Some(mat)));
        ts.instance(sph, Mat4::IDENTITY);
        ts.camera(Mat4::from_translation(Vec3::new(0.1, -0.2, 0.3)), 90.0);
        let s = ts.load(&dir.path().join(format!("f{a}")));
        let img = render(&s, &opts(8, 8, 384, 1000));
        let want = le / (1.0 - a);
        let mean = img.mean();
        for k in 0..3 {
            assert!(
                (mean[k] as f32 - want).abs() < 0.01 * want,
                "albedo {a}: mean {mean:?}, want {want}"
            );
        }
        // Each pixel alone, within its noise (longer paths at higher albedo are noisier).
        for p in &img.pixels {
            assert!((p[1] - want).abs() < tol * want, "albedo {a}: pixel {p:?}, want {want}");
        }
    }
}

/// The expected radiance of a pixel and its spread over the pixel: the mean and standard deviation of `f`
/// over a 16 x 16 grid of rays through the pixel.
fn pixel_stats(c: &Camera, w: u32, h: u32, x: u32, y: u32, f: impl Fn(Ray) -> f32) -> (f32, f32) {
    let (mut s, mut s2) = (0.0f64, 0.0f64);
    for i in 0..16 {
        for j in 0..16 {
            let r = c.generate_ray(
                w,
                h,
                x as f32 + (i as f32 + 0.5) / 16.0,
                y as f32 + (j as f32 + 0.5) / 16.0,
            );
            let v = f(r) as f64;
            s += v;
            s2 += v * v;
        }
    }
    let m = s / 256.0;
    (m as f32, (s2 / 256.0 - m * m).max(0.0).sqrt() as f32)
}

fn plane_under_light(kind: SceneLightKind, intensity: f32, light: Mat4, albedo: f32) -> ProxyScene {
    let mut ts = TestScene::new();
    let m = ts.material(diffuse(albedo));
    let plane = ts.mesh(quad(
        Vec3::new(-100.0, -100.0, 0.0),
        Vec3::X * 200.0,
        Vec3::Y * 200.0,
        Some(m),
    ));
    ts.instance(plane, Mat4::IDENTITY);
    ts.camera(Mat4::from_translation(Vec3::new(0.0, 0.0, 3.0)), 60.0);
    ts.light(kind, intensity, light);
    ts.in_memory()
}

#[test]
fn point_and_spot_lights_over_a_diffuse_plane_match_the_inverse_square_law() {
    let (a, i, h) = (0.5f32, 10.0f32, 1.0f32);
    let light_pos = Vec3::new(0.2, -0.1, h);
    let (inner, outer) = (15f32.to_radians(), 40f32.to_radians());
    for spot in [false, true] {
        let kind = if spot {
            SceneLightKind::Spot {
                inner_cone_angle: inner,
                outer_cone_angle: outer,
            }
        } else {
            SceneLightKind::Point
        };
        let s = plane_under_light(kind, i, Mat4::from_translation(light_pos), a);
        let (n, spp) = (24, 256);
        let img = render(&s, &opts(n, n, spp, 4));
        let cam = s.camera(1.0);
        let analytic = |r: Ray| {
            let t = -r.origin.z / r.dir.z;
            let q = r.at(t);
            let d = light_pos - q;
            let r2 = d.length_squared();
            let cos = h / r2.sqrt();
            let cone = if spot {
                spot_falloff((-d.normalize()).dot(-Vec3::Z), inner.cos(), outer.cos())
            } else {
                1.0
            };
            a / std::f32::consts::PI * i * cos / r2 * cone
        };
        let peak = a / std::f32::consts::PI * i / (h * h);
        let mut worst = 0.0f32;
        let mut bias = 0.0f64;
        for y in 0..n {
            for x in 0..n {
                let (want, spread) = pixel_stats(&cam, n, n, x, y, analytic);
                let got = img.get(x, y)[0];
                let err = (got - want).abs();
                worst = worst.max(err / want.max(1e-6));
                bias += ((got - want) / want.max(1e-6)) as f64;
                // Jittered samples of the pixel: the error is noise of standard deviation spread / sqrt(spp).
                assert!(
                    err <= 5.0 * spread / (spp as f32).sqrt() + 2e-3 * want + 1e-5 * peak,
                    "spot {spot} pixel ({x}, {y}): got {got}, want {want}"
                );
            }
        }
        // No bias: the per-pixel errors are jitter noise around the footprint average.
        let bias = bias / (n * n) as f64;
        assert!(bias.abs() < 3e-3, "spot {spot}: mean relative error {bias}");
        assert!(spot || worst < 0.02, "worst relative error {worst}");
    }
}

#[test]
fn a_directional_light_lights_a_plane_uniformly() {
    let (a, e) = (0.7f32, 3.0f32);
    let tilt = 30f32.to_radians();
    let s = plane_under_light(SceneLightKind::Directional, e, Mat4::from_rotation_x(tilt), a);
    let img = render(&s, &opts(8, 8, 2, 3));
    let want = a / std::f32::consts::PI * e * tilt.cos();
    for p in &img.pixels {
        assert!((p[0] - want).abs() < 1e-4 * want, "{p:?} vs {want}");
    }
}

#[test]
fn a_mirror_creates_no_energy() {
    // A mirror ball inside a black sphere that emits Le: every pixel sees Le, directly or in the mirror.
    let mut ts = TestScene::new();
    let em = ts.material(emitter(1.0));
    let mirror = ts.material(SceneMaterial {
        base_color: [1.0; 4],
        metallic: 1.0,
        roughness: 0.0,
        ..Default::default()
    });
    let enclosure = ts.mesh(sphere(5.0, 12, 24, false, Some(em)));
    let ball = ts.mesh(sphere(1.0, 12, 24, true, Some(mirror)));
    ts.instance(enclosure, Mat4::IDENTITY);
    ts.instance(ball, Mat4::IDENTITY);
    ts.camera(Mat4::from_translation(Vec3::new(0.0, 0.0, 3.0)), 50.0);
    let s = ts.in_memory();
    let img = render(&s, &opts(16, 16, 8, 16));
    for p in &img.pixels {
        assert!(p[0] <= 1.0 + 1e-5 && p[0] >= 1.0 - 1e-3, "{p:?}");
    }
    // The centre pixel really is the mirror.
    let c = s.camera(1.0);
    let h = s
        .closest_hit(&c.generate_ray(16, 16, 8.0, 8.0), 0.0, f32::INFINITY)
        .unwrap();
    assert_eq!(h.instance, 1);
}

#[test]
fn glass_creates_no_energy_and_a_slab_transmits_what_fresnel_leaves() {
    // A glass ball in a uniform environment: a lossless dielectric returns the environment everywhere.
    let mut ts = TestScene::new();
    let g = ts.material(glass(1.5));
    let ball = ts.mesh(sphere(1.0, 10, 20, true, Some(g)));
    ts.instance(ball, Mat4::IDENTITY);
    ts.camera(Mat4::from_translation(Vec3::new(0.0, 0.0, 3.0)), 45.0);
    let s = ts.in_memory();
    let mut o = opts(12, 12, 16, 64);
    o.background = [1.0; 3];
    let img = render(&s, &o);
    for p in &img.pixels {
        assert!(p[0] <= 1.0 + 1e-4, "{p:?}");
    }
    // Only a path trapped by total internal reflection between the facets until `max_depth` loses light.
    assert!(img.mean()[0] > 0.99, "{:?}", img.mean());

    // A slab in front of an emitter, seen at normal incidence: T = (1 - R) / (1 + R) with the multiple
    // reflections inside the slab, R = ((n - 1) / (n + 1))^2.
    for ior in [1.5f32, 2.4] {
        let mut ts = TestScene::new();
        let g = ts.material(glass(ior));
        let em = ts.material(emitter(1.0));
        let slab = ts.mesh(cuboid(
            Vec3::new(-50.0, -50.0, -0.1),
            Vec3::new(50.0, 50.0, 0.1),
            Some(g),
        ));
        let wall = ts.mesh(quad(
            Vec3::new(-100.0, -100.0, -1.0),
            Vec3::X * 200.0,
            Vec3::Y * 200.0,
            Some(em),
        ));
        ts.instance(slab, Mat4::IDENTITY);
        ts.instance(wall, Mat4::IDENTITY);
        ts.camera(Mat4::from_translation(Vec3::new(0.0, 0.0, 2.0)), 5.0);
        let s = ts.in_memory();
        let img = render(&s, &opts(16, 16, 64, 64));
        let r = ((ior - 1.0) / (ior + 1.0)).powi(2);
        let want = (1.0 - r) / (1.0 + r);
        let mean = img.mean()[0] as f32;
        assert!(
            (mean - want).abs() < 0.01 * want,
            "ior {ior}: transmitted {mean}, want {want}"
        );
        assert!(img.pixels.iter().all(|p| p[0] <= 1.0 + 1e-5));
    }
}

fn mixed_scene() -> ProxyScene {
    let mut ts = TestScene::new();
    let white = ts.material(diffuse(0.7));
    let glossy = ts.material(SceneMaterial {
        base_color: [0.9, 0.6, 0.3, 1.0],
        metallic: 0.6,
        roughness: 0.3,
        ..Default::default()
    });
    let g = ts.material(glass(1.5));
    let em = ts.material(emitter(4.0));
    let floor = ts.mesh(quad(
        Vec3::new(-3.0, -3.0, 0.0),
        Vec3::X * 6.0,
        Vec3::Y * 6.0,
        Some(white),
    ));
    let back = ts.mesh(quad(
        Vec3::new(-3.0, 3.0, 0.0),
        Vec3::X * 6.0,
        Vec3::Z * 4.0,
        Some(white),
    ));
    let lamp = ts.mesh(quad(Vec3::new(-0.5, -0.5, 3.0), Vec3::Y, Vec3::X, Some(em)));
    let ball = ts.mesh(sphere(0.6, 8, 16, true, Some(glossy)));
    let gball = ts.mesh(sphere(0.5, 8, 16, true, Some(g)));
    for m in [floor, back, lamp] {
        ts.instance(m, Mat4::IDENTITY);
    }
    ts.instance(ball, Mat4::from_translation(Vec3::new(-0.8, 0.5, 0.6)));
    ts.instance(gball, Mat4::from_translation(Vec3::new(0.9, -0.2, 0.5)));
    ts.light(
        SceneLightKind::Point,
        3.0,
        Mat4::from_translation(Vec3::new(2.0, -1.0, 2.5)),
    );
    ts.camera(
        look_at(Vec3::new(0.0, -5.0, 2.0), Vec3::new(0.0, 0.0, 0.7), Vec3::Z),
        50.0,
    );
    ts.in_memory()
}

#[test]
fn renders_are_bit_identical_across_thread_counts() {
    let s = mixed_scene();
    let o = opts(24, 17, 4, 8);
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| render(&s, &o));
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap()
        .install(|| render(&s, &o));
    let bits = |i: &Image| i.pixels.iter().flat_map(|p| p.map(f32::to_bits)).collect::<Vec<_>>();
    assert_eq!(bits(&one), bits(&two));
    assert!(one.mean()[0] > 0.0);
    let mut o2 = o.clone();
    o2.seed += 1;
    assert_ne!(bits(&render(&s, &o2)), bits(&one));
    // From 8 samples a pixel the camera rays test per-pixel lists of triangles: the same image as with
    // no budget for them.
    let mut s = s;
    let o8 = opts(24, 17, 8, 8);
    let listed = render(&s, &o8);
    s.set_scratch_budget(0);
    assert_eq!(bits(&listed), bits(&render(&s, &o8)));
}

/// Checks, at every event, what the importance gathering relies on.
#[derive(Default)]
struct Checker {
    hits: u64,
    nee: u64,
    occluded: u64,
    paths: u64,
    pending: Vec<(u32, Vec3)>,
}

impl PathObserver for Checker {
    fn on_hit(&mut self, depth: u32, v: &PathVertex) {
        self.hits += 1;
        assert!(v.sharpness > 0.0 && v.sharpness <= 1.0);
        assert!(v.w_in.dot(v.normal) <= 1e-5, "shading normal faces the arriving path");
        if depth == 0 {
            assert_eq!(v.sharpness, 1.0);
            assert_eq!(v.beta, Vec3::ONE);
        }
    }

    fn on_nee(&mut self, e: &NeeEvent<'_>, rng: &mut Rng) {
        self.nee += 1;
        let d = e.sample;
        assert!((d.radiance - d.f * d.irradiance).abs().max_element() <= 1e-6 * d.radiance.max_element().max(1.0));
        if d.visibility == Visibility::Occluded {
            self.occluded += 1;
            // The occluder is on the segment from the light sample to the vertex.
            let (ray, tmax) = segment_ray(
                d.light.point,
                d.light.normal,
                e.vertex.position,
                e.vertex.geometric_normal,
            );
            assert!(e.scene.first_two_hits(&ray, 0.0, tmax).first.is_some());
        }
        if d.visibility == Visibility::Visible {
            self.pending.push((e.depth, d.radiance));
        }
        // Another light sample at the same vertex, leaving the sampled light out, is possible.
        if let Some(other) = e.scene.sample_direct(
            e.vertex.position,
            e.bsdf,
            rng,
            Some((d.light.light, d.light.light + 1)),
            ShadowTest::Any,
        ) {
            assert_ne!(other.light.light, d.light.light);
        }
        if let Some(edges) = d.light.shape.edges() {
            assert!(edges.iter().all(|x| x.length() > 0.0));
        }
    }

    fn on_path_end(&mut self, p: &PathRecord) {
        self.paths += 1;
        for (depth, r) in self.pending.drain(..) {
            assert_eq!(p.vertices[depth as usize].direct, r);
        }
        let mut s = 1.0f32;
        for (j, v) in p.vertices.iter().enumerate() {
            assert!((v.sharpness - s).abs() < 1e-6, "vertex {j}");
            if let Some(sc) = v.scatter {
                s *= 2.0 / (1.0 + (-0.1 * sc.rho).exp()) - 1.0;
                if j + 1 < p.vertices.len() {
                    let b = v.beta * sc.weight;
                    let nb = p.vertices[j + 1].beta;
                    assert!((b - nb).abs().max_element() <= 1e-5 * nb.max_element().max(1.0));
                }
            }
        }
        let mut first = None;
        p.walk_back(|j, v, l_in| {
            if j == 0 {
                first = Some(v.emitted + v.direct + v.scatter.map_or(Vec3::ZERO, |s| s.weight * l_in));
            }
        });
        let est = first.unwrap_or(p.escaped);
        let tol = 1e-4 * p.radiance.max_element().max(1.0);
        assert!((est - p.radiance).abs().max_element() <= tol, "{est} vs {}", p.radiance);
    }
}

struct Counter(u64);

impl PathObserver for Counter {
    fn on_hit(&mut self, _depth: u32, _v: &PathVertex) {
        self.0 += 1;
    }
}

/// Asks for the shadow rays' blockers and checks them against rays of its own.
#[derive(Default)]
struct BlockerChecker {
    tested: u64,
    occluded: u64,
    /// Estimates where the ray from the point (a render's test) disagrees with the one from the light.
    disagree: u64,
}

impl PathObserver for BlockerChecker {
    const SHADOW_TEST: ShadowTest = ShadowTest::Blockers;
    fn on_nee(&mut self, e: &NeeEvent<'_>, _rng: &mut Rng) {
        let d = e.sample;
        let v = e.vertex;
        if d.visibility == Visibility::NotTested {
            assert_eq!(d.blockers, None);
            return;
        }
        self.tested += 1;
        let b = d.blockers.expect("a tested estimate keeps its blockers");
        let (ray, tmax) = segment_ray(d.light.point, d.light.normal, v.position, v.geometric_normal);
        let bits =
            |h: &Option<Hit>| h.map(|h| (h.t.to_bits(), h.instance, h.mesh, h.face, h.u.to_bits(), h.v.to_bits()));
        assert_eq!(
            b.map(|h| bits(&h)),
            e.scene.first_hits::<3>(&ray, 0.0, tmax).map(|h| bits(&h))
        );
        assert_eq!(d.visibility == Visibility::Visible, b[0].is_none());
        self.occluded += b[0].is_some() as u64;
        let clear = if d.light.dist.is_infinite() {
            let o = offset_origin(v.position, v.geometric_normal, d.light.wi);
            !e.scene.any_hit(&Ray::new(o, d.light.wi), 0.0, f32::INFINITY)
        } else {
            e.scene
                .segment_clear(v.position, v.geometric_normal, d.light.point, d.light.normal)
        };
        self.disagree += (clear != b[0].is_none()) as u64;
    }
}

#[test]
fn a_shadow_ray_from_the_light_keeps_its_three_nearest_blockers() {
    // The gathering's shadow test: one traversal from the light sample gives the visibility and the
    // faces its importance judges, the same as the ray from the point would have found.
    let s = mixed_scene();
    let (img, obs) = render_observed(&s, &opts(32, 24, 4, 8), |_| BlockerChecker::default(), None);
    let sum = |f: fn(&BlockerChecker) -> u64| obs.iter().map(f).sum::<u64>();
    let (tested, occluded, disagree) = (sum(|o| o.tested), sum(|o| o.occluded), sum(|o| o.disagree));
    assert!(tested > 2000 && occluded > 100, "{tested} {occluded}");
    // Either direction decides a segment; only a ray through an edge or a vertex may be judged apart.
    assert!(disagree * 1000 <= tested, "{disagree} of {tested}");
    if disagree == 0 {
        assert_eq!(img, render(&s, &opts(32, 24, 4, 8)));
    }
}

#[test]
fn the_observer_sees_every_event_and_paths_add_up() {
    let s = mixed_scene();
    let (img, obs) = render_observed(&s, &opts(16, 12, 4, 8), |_| Checker::default(), None);
    assert_eq!(obs.len(), 3);
    let hits: u64 = obs.iter().map(|o| o.hits).sum();
    let nee: u64 = obs.iter().map(|o| o.nee).sum();
    let occ: u64 = obs.iter().map(|o| o.occluded).sum();
    let paths: u64 = obs.iter().map(|o| o.paths).sum();
    assert_eq!(paths, 16 * 12 * 4);
    assert!(hits > paths && nee > paths / 2 && occ > 0, "{hits} {nee} {occ}");
    // The extra light samples drew from the paths' streams; an observer that draws nothing sees the
    // plain render.
    assert_ne!(img, render(&s, &opts(16, 12, 4, 8)));
    let (quiet, _) = render_observed(&s, &opts(16, 12, 4, 8), |_| Counter(0), None);
    assert_eq!(quiet, render(&s, &opts(16, 12, 4, 8)));
    // Progress reaches every row.
    let done = std::sync::atomic::AtomicU64::new(0);
    render_with_progress(&s, &opts(8, 6, 1, 2), &|d, t| {
        assert_eq!(t, 6);
        done.fetch_max(d, std::sync::atomic::Ordering::Relaxed);
    });
    assert_eq!(done.into_inner(), 6);
}

#[test]
fn light_sampling_and_bsdf_sampling_agree_on_an_area_light() {
    // Direct light from an emitter over a diffuse plane with MIS equals a brute-force estimate: below a
    // square emitter of radiance Le and half size b at height h, the irradiance at the centre is
    // 4 Le * F(b, h) with the form factor of a rectangle; compare with the renderer's pixel at the centre.
    let (le, h, b, a) = (2.0f32, 1.0f32, 0.5f32, 0.6f32);
    let mut ts = TestScene::new();
    let white = ts.material(diffuse(a));
    let em = ts.material(emitter(le));
    let plane = ts.mesh(quad(
        Vec3::new(-50.0, -50.0, 0.0),
        Vec3::X * 100.0,
        Vec3::Y * 100.0,
        Some(white),
    ));
    let lamp = ts.mesh(quad(
        Vec3::new(-b, -b, h),
        Vec3::Y * (2.0 * b),
        Vec3::X * (2.0 * b),
        Some(em),
    ));
    ts.instance(plane, Mat4::IDENTITY);
    ts.instance(lamp, Mat4::IDENTITY);
    ts.camera(Mat4::from_translation(Vec3::new(0.0, 0.0, 0.5)), 0.5);
    let s = ts.in_memory();
    // Emitter faces down.
    let ls = s.sample_light_point(Vec3::ZERO, 0.5, glam::Vec2::splat(0.5)).unwrap();
    assert!(ls.normal.z < 0.0 && ls.incident.x > 0.0);
    let img = render(&s, &opts(2, 2, 4000, 1));
    // Irradiance under the centre of a square of side 2b at height h: pi Le times four corner form factors
    // of a b x b rectangle, F = (1 / pi) s atan(s) with s = x / sqrt(1 + x^2), x = b / h.
    let x = b / h;
    let sx = x / (1.0 + x * x).sqrt();
    let e = 4.0 * le * sx * sx.atan();
    let want = a / std::f32::consts::PI * e;
    let got = img.mean()[0] as f32;
    assert!((got - want).abs() < 0.02 * want, "got {got}, want {want}");
}

/// A closed, bumpy sphere of about `2 n^2` triangles with smooth normals.
fn bumpy_sphere(n: u32) -> MeshData {
    let mut d = sphere(1.0, n, n, true, None);
    for p in &mut d.positions {
        let v = Vec3::from(*p);
        let th = v.z.clamp(-1.0, 1.0).acos();
        let ph = v.y.atan2(v.x);
        let r = 1.0 + 0.05 * (13.0 * th).sin() * (17.0 * ph).sin();
        *p = (v * r).into();
    }
    d.normals = d.positions.iter().map(|p| Vec3::from(*p).normalize().into()).collect();
    d
}

/// Ray throughput on a ~1M-triangle mesh (run with `cargo test --release -- --ignored --nocapture
/// trace::tests::bench`). Not a test: timings belong in benchmarks; this only prints.
#[test]
#[ignore]
fn bench_ray_queries_on_a_million_triangles() {
    use rayon::prelude::*;
    use std::time::Instant;
    let mut ts = TestScene::new();
    let m = ts.mesh(bumpy_sphere(708));
    ts.instance(m, Mat4::IDENTITY);
    let t0 = Instant::now();
    let s = ts.in_memory();
    eprintln!(
        "build: {} triangles in {:.2} s, proxy memory {:.1} MiB",
        s.triangle_count(),
        t0.elapsed().as_secs_f64(),
        s.memory_bytes() as f64 / (1 << 20) as f64
    );
    let n = 1 << 19;
    let cam = Camera::framing(Vec3::splat(-0.75), Vec3::splat(0.75), 1.0);
    let side = (n as f32).sqrt() as u32;
    let primary: Vec<Ray> = (0..side * side)
        .map(|i| cam.generate_ray(side, side, (i % side) as f32 + 0.5, (i / side) as f32 + 0.5))
        .collect();
    let mut r = Rng::new(5);
    let random: Vec<Ray> = (0..n)
        .map(|_| {
            let o = (Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5) * 2.4;
            let d = super::sampling::cosine_hemisphere(r.next_2d());
            let f = super::sampling::Frame::from_normal(
                (Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5).normalize_or(Vec3::Z),
            );
            Ray::new(o, f.to_world(d))
        })
        .collect();
    {
        // Baseline: obvhs's own traversal and Möller-Trumbore test on the same mesh (one thread).
        let d = bumpy_sphere(708);
        let tris: Vec<obvhs::triangle::Triangle> = d
            .triangles
            .iter()
            .map(|t| obvhs::triangle::Triangle {
                v0: d.positions[t[0] as usize].into(),
                v1: d.positions[t[1] as usize].into(),
                v2: d.positions[t[2] as usize].into(),
            })
            .collect();
        let bvh = obvhs::cwbvh::builder::build_cwbvh_from_tris(
            &tris,
            obvhs::BvhBuildParams::medium_build(),
            &mut std::time::Duration::default(),
        );
        let bt: Vec<_> = bvh.primitive_indices.iter().map(|&i| tris[i as usize]).collect();
        let t = Instant::now();
        let mut hits = 0;
        for ray in &random {
            let r = obvhs::ray::Ray::new_inf(ray.origin.into(), ray.dir.into());
            let mut h = obvhs::ray::RayHit::none();
            if bvh.ray_traverse(r, &mut h, |r, id| bt[id].intersect(r)) {
                hits += 1;
            }
        }
        eprintln!(
            "obvhs baseline closest random: {:.2} Mrays/s ({hits})",
            random.len() as f64 / t.elapsed().as_secs_f64() / 1e6
        );
    }
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let run = |name: &str, rays: &[Ray], any: bool| {
                let t = Instant::now();
                let hits: usize = rays
                    .par_chunks(4096)
                    .map(|c| {
                        c.iter()
                            .filter(|ray| {
                                if any {
                                    s.any_hit(ray, 0.0, f32::INFINITY)
                                } else {
                                    s.closest_hit(ray, 0.0, f32::INFINITY).is_some()
                                }
                            })
                            .count()
                    })
                    .sum();
                let secs = t.elapsed().as_secs_f64();
                eprintln!(
                    "{threads} thread(s) {name}: {:.2} Mrays/s ({hits} of {} hit)",
                    rays.len() as f64 / secs / 1e6,
                    rays.len()
                );
            };
            let t = Instant::now();
            let o = RenderOptions {
                width: 128,
                height: 128,
                spp: 4,
                max_depth: 8,
                background: [1.0; 3],
                camera: Some(cam),
                ..Default::default()
            };
            let img = render(&s, &o);
            eprintln!(
                "{threads} thread(s) render 128x128x4 (sky light, no NEE lights): {:.3} s, mean {:?}",
                t.elapsed().as_secs_f64(),
                img.mean()
            );
            run("closest_hit primary", &primary, false);
            run("any_hit primary", &primary, true);
            run("closest_hit random", &random, false);
            run("any_hit random", &random, true);
        });
    }
}

// ---------------------------------------------------------------------------------------------------
// Input the tracer cannot take: skipped and listed, never a panic, never the whole scene

/// `d` moved by `offset` and scaled by `scale` about the origin.
fn placed(mut d: MeshData, name: &str, scale: f32, offset: f32) -> MeshData {
    for p in &mut d.positions {
        *p = p.map(|c| c * scale + offset);
    }
    d.name = name.into();
    d
}

/// A scene of one good sphere (mesh 0) at the origin with a point light and a camera, and `others` after
/// it, each instanced once with the identity.
fn good_and(others: Vec<MeshData>) -> TestScene {
    let mut ts = TestScene::new();
    let m = ts.mesh(sphere(1.0, 8, 12, true, None));
    ts.instance(m, Mat4::IDENTITY);
    for d in others {
        let m = ts.mesh(d);
        ts.instance(m, Mat4::IDENTITY);
    }
    ts.light(
        SceneLightKind::Point,
        50.0,
        Mat4::from_translation(Vec3::new(0.0, 0.0, 4.0)),
    );
    ts.camera(look_at(Vec3::new(0.0, -4.0, 0.5), Vec3::ZERO, Vec3::Z), 40.0);
    ts
}

fn in_memory_with_skips(ts: TestScene) -> ProxyScene {
    let meshes = ts.meshes.into_iter().enumerate().map(|(i, d)| (i as u32, d)).collect();
    ProxyScene::from_meshes(&ts.scene, meshes).unwrap()
}

/// The good sphere is still there and traced: a ray from the camera side hits it.
fn assert_sphere_traced(s: &ProxyScene) {
    let h = s
        .closest_hit(&Ray::new(Vec3::new(0.0, -4.0, 0.0), Vec3::Y), 0.0, f32::INFINITY)
        .expect("the good sphere is hit");
    assert_eq!(h.mesh, 0);
    assert!((h.t - 3.0).abs() < 0.05, "{h:?}");
    let img = render(s, &opts(8, 6, 2, 4));
    assert!(img.pixels.iter().all(|p| p.iter().all(|c| c.is_finite())));
    assert!(img.pixels.iter().any(|p| p[0] > 0.0), "the lit sphere shows");
}

#[test]
fn coordinates_beyond_the_tracers_range_skip_that_mesh_and_keep_the_others() {
    // 1e25 made obvhs's builder panic (index out of bounds), 1e20 gave "BVH is too deep" for the whole
    // scene; f32::MAX / 2 and a mesh just past the bound fare the same.
    let dir = tempfile::tempdir().unwrap();
    let others: Vec<MeshData> = [1e25f32, 1e20, f32::MAX / 2.0, 2.0 * MAX_COORDINATE]
        .iter()
        .enumerate()
        .map(|(i, &x)| placed(grid(6, 1.0), &format!("far{i}"), x, x * 0.5))
        .collect();
    for s in [
        in_memory_with_skips(good_and(others.clone())),
        good_and(others).load(dir.path()),
    ] {
        let skipped = s.skipped();
        assert_eq!(
            skipped.iter().map(|m| m.mesh).collect::<Vec<_>>(),
            [1, 2, 3, 4],
            "{skipped:?}"
        );
        for m in skipped {
            assert!(m.whole, "{m:?}");
            assert!(m.reason.contains("lies beyond") && m.reason.contains("f32"), "{m:?}");
            assert!(s.mesh(m.mesh).is_none());
            assert_eq!(m.name, format!("far{}", m.mesh - 1));
        }
        assert_eq!(s.instances().len(), 1);
        assert_sphere_traced(&s);
    }
    // A store's reason names the file.
    let s = good_and(vec![placed(grid(2, 1.0), "far", 1e25, 0.0)]).load(&dir.path().join("b"));
    let shown = crate::store::testing::shown_geometry(&Store::open(&dir.path().join("b")).unwrap(), 1);
    assert!(s.skipped()[0].reason.contains(&shown), "{:?}", s.skipped());
}

#[test]
fn a_mesh_at_the_edge_of_the_range_is_traced() {
    // Within the bound every product of the triangle test is finite: a grid at 2^38 of size 2^37 is hit
    // where brute force says.
    let x = MAX_COORDINATE / 2.0;
    let mut ts = TestScene::new();
    let m = ts.mesh(placed(grid(8, 1.0), "edge", x / 2.0, x));
    ts.instance(m, Mat4::IDENTITY);
    let s = in_memory_with_skips(ts);
    assert!(s.skipped().is_empty(), "{:?}", s.skipped());
    let ray = Ray::new(Vec3::new(x + 1.0, x - 3.0, -x), Vec3::Z);
    let h = s.closest_hit(&ray, 0.0, f32::INFINITY).expect("hit");
    assert!(same_t(h.t, 2.0 * x), "{h:?}");
    let want = brute_force(&s, &ray, 0.0, f32::INFINITY);
    assert!(agrees(&h, &want[0], &want));
}

#[test]
fn a_mesh_of_one_point_or_of_zero_area_triangles_is_skipped() {
    let mut point = grid(6, 1.0);
    point.name = "point".into();
    point.positions.iter_mut().for_each(|p| *p = [3.0, 1.0, 2.0]);
    let mut line = grid(6, 1.0);
    line.name = "line".into();
    line.positions
        .iter_mut()
        .enumerate()
        .for_each(|(i, p)| *p = [i as f32, 2.0 * i as f32, 0.0]);
    // Triangles too small for f32: their boxes' areas underflow.
    let tiny = placed(grid(6, 1.0), "tiny", 1e-25, 0.0);
    let s = in_memory_with_skips(good_and(vec![point, line, tiny]));
    let skipped = s.skipped();
    assert_eq!(
        skipped.iter().map(|m| m.name.as_str()).collect::<Vec<_>>(),
        ["point", "line", "tiny"]
    );
    for m in skipped {
        assert!(m.reason.contains("none of its 72 triangles can be traced"), "{m:?}");
    }
    assert_sphere_traced(&s);
}

#[test]
fn zero_area_triangles_of_a_good_mesh_are_left_out_of_its_bvh() {
    let mut d = grid(4, 2.0);
    let n = d.triangles.len() as u32;
    // Degenerate faces first, so the good ones keep their face numbers shifted: hits must still name them.
    let extra: Vec<[u32; 3]> = (0..200).map(|i| [i % 25, i % 25, (i + 1) % 25]).collect();
    d.triangles.splice(0..0, extra);
    d.primitives = one_primitive(d.triangles.len(), None);
    let mut ts = TestScene::new();
    let m = ts.mesh(d);
    ts.instance(m, Mat4::IDENTITY);
    let s = in_memory_with_skips(ts);
    assert!(s.skipped().is_empty());
    let mut r = Rng::new(3);
    for _ in 0..200 {
        let o = Vec3::new(r.next_f32() * 2.0 - 1.0, r.next_f32() * 2.0 - 1.0, 1.0);
        let ray = Ray::new(o, -Vec3::Z);
        let h = s.closest_hit(&ray, 0.0, f32::INFINITY).expect("the grid is hit");
        assert!(h.face >= 200 && h.face < 200 + n, "{h:?}");
        let want = brute_force(&s, &ray, 0.0, f32::INFINITY);
        assert!(agrees(&h, &want[0], &want), "{h:?} {:?}", want[0]);
    }
}

#[test]
fn coincident_triangles_get_a_bvh_shallow_enough_to_traverse() {
    // Thousands of copies of one triangle made a chain as deep as their number ("BVH is too deep"), in
    // time quadratic in it. Now they get the median split, and every query still agrees with brute force.
    for copies in [17usize, 1000, 40_000] {
        let mut r = Rng::new(copies as u64);
        let mut d = soup(&mut r, 64);
        let n = d.positions.len() as u32;
        d.positions
            .extend([[-0.5, -0.5, 0.25], [0.5, -0.5, 0.25], [0.0, 0.5, 0.25]]);
        d.triangles.extend(std::iter::repeat_n([n, n + 1, n + 2], copies));
        d.primitives = one_primitive(d.triangles.len(), None);
        let blas = super::accel::Blas::build(&d.positions, &d.triangles).unwrap();
        assert!(blas.depth() <= 30, "{copies}: depth {}", blas.depth());
        let mut ts = TestScene::new();
        let m = ts.mesh(d);
        ts.instance(m, Mat4::IDENTITY);
        let s = in_memory_with_skips(ts);
        assert!(s.skipped().is_empty());
        for _ in 0..300 {
            let o = Vec3::new(r.next_f32() - 0.5, r.next_f32() - 0.5, 2.0) * 2.0;
            let ray = Ray::new(o, Vec3::new(r.next_f32() - 0.5, r.next_f32() - 0.5, -1.0));
            let want = brute_force(&s, &ray, 0.0, f32::INFINITY);
            match (s.closest_hit(&ray, 0.0, f32::INFINITY), want.first()) {
                (Some(h), Some(w)) => assert!(agrees(&h, w, &want), "{h:?} {w:?}"),
                (None, None) => {}
                (h, w) => panic!("{copies}: {h:?} against {w:?}"),
            }
            let two = s.first_two_hits(&ray, 0.0, f32::INFINITY);
            assert_eq!(two.first.is_some(), !want.is_empty());
            assert_eq!(s.any_hit(&ray, 0.0, f32::INFINITY), !want.is_empty());
        }
    }
}

#[test]
fn a_bvh_on_huge_pages_answers_as_brute_force_does() {
    // A sphere of 80,000 triangles: its triangle blocks (about 3.5 MB) are past one huge page, so on
    // Linux they are read from the advised mapping (`trace::pages`), at its 2 MiB aligned offset.
    let d = sphere(1.0, 200, 200, true, None);
    assert_eq!(d.triangles.len(), 79_600);
    let blas = super::accel::Blas::build(&d.positions, &d.triangles).unwrap();
    assert_eq!(blas.blocks_mapped(), cfg!(target_os = "linux"));
    let mut ts = TestScene::new();
    let m = ts.mesh(d);
    ts.instance(m, Mat4::IDENTITY);
    ts.instance(
        m,
        Mat4::from_scale_rotation_translation(Vec3::splat(0.5), Quat::from_rotation_z(0.3), Vec3::X * 1.2),
    );
    let s = ts.in_memory();
    let mut r = Rng::new(25);
    let mut hits = 0;
    for _ in 0..200 {
        let o = in_box(&mut r, Vec3::splat(-3.0), Vec3::splat(6.0));
        // Aimed at a point among the spheres, so that most rays hit.
        let target = in_box(&mut r, Vec3::splat(-1.0), Vec3::new(2.5, 2.0, 2.0));
        let ray = Ray::new(o, target - o);
        let want = brute_force(&s, &ray, 0.0, f32::INFINITY);
        match (s.closest_hit(&ray, 0.0, f32::INFINITY), want.first()) {
            (Some(h), Some(w)) => {
                hits += 1;
                assert!(agrees(&h, w, &want), "{h:?} {w:?}");
            }
            (None, None) => {}
            (h, w) => panic!("{h:?} against {w:?}"),
        }
        let two = s.first_two_hits(&ray, 0.0, f32::INFINITY);
        assert_eq!(two.second.is_some(), want.len() >= 2);
        assert_eq!(s.any_hit(&ray, 0.0, f32::INFINITY), !want.is_empty());
    }
    assert!(hits > 100, "too few hits to test anything: {hits}");
}

#[test]
fn many_instances_in_one_place_get_an_instance_bvh_shallow_enough_to_traverse() {
    // The instance BVH had the same chain: "the instance BVH is too deep" ended the whole load.
    let mut ts = TestScene::new();
    let m = ts.mesh(sphere(1.0, 6, 8, true, None));
    for _ in 0..3000 {
        ts.instance(m, Mat4::IDENTITY);
    }
    ts.instance(m, Mat4::from_translation(Vec3::new(5.0, 0.0, 0.0)));
    let s = in_memory_with_skips(ts);
    assert!(s.skipped().is_empty());
    assert_eq!(s.instances().len(), 3001);
    let h = s
        .closest_hit(&Ray::new(Vec3::new(0.0, -4.0, 0.0), Vec3::Y), 0.0, f32::INFINITY)
        .unwrap();
    assert!((h.t - 3.0).abs() < 0.05);
    let h = s
        .closest_hit(&Ray::new(Vec3::new(5.0, -4.0, 0.0), Vec3::Y), 0.0, f32::INFINITY)
        .unwrap();
    assert_eq!(h.instance, 3000);
}

#[test]
fn instances_placed_beyond_the_range_are_left_out_and_listed() {
    let mut ts = TestScene::new();
    let good = ts.mesh(sphere(1.0, 6, 8, true, None));
    ts.instance(good, Mat4::IDENTITY);
    let far = Mat4::from_translation(Vec3::splat(1e25));
    ts.instance(good, far);
    let lost = ts.mesh(sphere(1.0, 6, 8, true, None));
    ts.instance(lost, far);
    ts.instance(lost, Mat4::from_scale(Vec3::splat(1e30)));
    let s = in_memory_with_skips(ts);
    let skipped = s.skipped();
    assert_eq!(skipped.len(), 2, "{skipped:?}");
    assert!(
        !skipped[0].whole && skipped[0].reason.starts_with("1 of its 2 instances"),
        "{skipped:?}"
    );
    assert!(
        skipped[1].whole && skipped[1].reason.starts_with("all 2 of its instances"),
        "{skipped:?}"
    );
    assert!(s.mesh(good).is_some() && s.mesh(lost).is_none());
    assert_eq!(s.instances().len(), 1);
    assert!(s.bounds().1.max_element() < 2.0);
}

/// A finite f32 from any bit pattern (non-finite patterns fold onto a finite one).
fn finite(bits: u32) -> f32 {
    let x = f32::from_bits(bits);
    if x.is_finite() {
        x
    } else {
        f32::from_bits(bits & 0xbf7f_ffff)
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig {
        cases: std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(48),
        ..Default::default()
    })]

    /// Any finite coordinates and transforms: the proxy loads (skipping what it must), and rendering and
    /// every query run without a panic.
    #[test]
    fn any_finite_input_traces_without_a_panic(
        coords in proptest::collection::vec(proptest::prelude::any::<u32>(), 9..60),
        scale in proptest::prelude::any::<u32>(),
        shift in proptest::prelude::any::<u32>(),
        light_at in proptest::prelude::any::<u32>(),
        eye_at in proptest::prelude::any::<u32>(),
        copies in 1usize..40,
    ) {
        let positions: Vec<[f32; 3]> = coords.chunks_exact(3).map(|c| [finite(c[0]), finite(c[1]), finite(c[2])]).collect();
        let n = positions.len() as u32;
        let mut triangles: Vec<[u32; 3]> = (0..n).map(|i| [i, (i * 7 + 1) % n, (i * 13 + 2) % n]).collect();
        for _ in 0..copies {
            triangles.push(triangles[0]);
        }
        let k = triangles.len();
        let mut ts = good_and(Vec::new());
        let emissive = ts.material(emitter(2.0));
        let m = ts.mesh(MeshData {
        uvs: Vec::new(),
        uvs1: Vec::new(),
        colors: Vec::new(),
            name: "wild".into(),
            positions: positions.clone(),
            normals: Vec::new(),
            triangles: triangles.clone(),
            primitives: one_primitive(k, Some(emissive)),
        });
        ts.instance(m, Mat4::IDENTITY);
        let world = Mat4::from_scale_rotation_translation(
            Vec3::splat(finite(scale)),
            Quat::from_rotation_z(0.3),
            Vec3::splat(finite(shift)),
        );
        ts.instance(m, world);
        let tiny = ts.mesh(MeshData {
        uvs: Vec::new(),
        uvs1: Vec::new(),
        colors: Vec::new(),
            name: "scaled".into(),
            positions,
            normals: Vec::new(),
            triangles,
            primitives: one_primitive(k, None),
        });
        ts.instance(tiny, world);
        // A light and a camera anywhere too (the scene's first camera is the one used: put this one first).
        ts.light(SceneLightKind::Point, 10.0, Mat4::from_translation(Vec3::new(1.0, -1.0, 0.5) * finite(light_at)));
        let eye = Vec3::new(0.5, -1.0, 0.25) * finite(eye_at);
        if eye.is_finite() && eye != Vec3::ZERO {
            ts.scene.cameras.clear();
            ts.scene.nodes.retain(|n| n.camera.is_none());
            ts.scene.roots = (0..ts.scene.nodes.len() as u32).collect();
            ts.camera(look_at(eye, Vec3::ZERO, Vec3::Z), 40.0);
        }
        let s = in_memory_with_skips(ts);
        let img = render(&s, &opts(6, 4, 2, 4));
        proptest::prop_assert_eq!(img.pixels.len(), 24);
        let imp = crate::importance::gather(
            &s,
            &crate::importance::GatherOptions { iterations: crate::importance::Iterations::Fixed(2), width: 6, height: 4, masks: true, ..Default::default() },
        )
        .unwrap();
        for m in imp.meshes.iter().flatten() {
            proptest::prop_assert!(m.check().is_ok() || m.iterations == 0, "{:?}", m.check());
        }
        let mut r = Rng::new(scale as u64);
        for _ in 0..50 {
            let o = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 8.0 - 4.0;
            let ray = Ray::new(o, Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5);
            if let Some(h) = s.closest_hit(&ray, 0.0, f32::INFINITY) {
                let _ = s.surface(&h);
            }
            let _ = s.first_two_hits(&ray, 0.0, 10.0);
            let _ = s.any_hit(&ray, 0.0, 10.0);
        }
    }
}

mod textures;

/// An environment map over a diffuse plane facing +Z, direct light only: the plane shows
/// `a / pi * integral of L cos over the hemisphere above it`. A uniform map of radiance L gives `a L`; a
/// map bright above the horizon (+Y up, Mitsuba's convention) and black below lights half of the plane's
/// hemisphere, `a L / 2` (light sampling and BSDF sampling, MIS-weighted, add up).
#[test]
fn an_environment_map_lights_a_plane_as_its_integral_says() {
    let a = 0.5f32;
    let (w, h) = (64u32, 32u32);
    for (upper_only, want) in [(false, a * 2.0), (true, a * 2.0 / 2.0)] {
        let px = (0..w * h)
            .map(|i| {
                if !upper_only || i / w < h / 2 {
                    Vec3::splat(2.0)
                } else {
                    Vec3::ZERO
                }
            })
            .collect();
        let mut s = plane_under_light(SceneLightKind::Directional, 0.0, Mat4::IDENTITY, a);
        s.set_environment(crate::trace::Environment::new(w, h, px).unwrap());
        let img = render(&s, &opts(8, 8, 512, 1));
        let mean = img.mean();
        assert!(
            (mean[1] as f32 - want).abs() < 0.01 * want,
            "upper only {upper_only}: {mean:?} vs {want}"
        );
    }
}

// ---------------------------------------------------------------------------------------------------
// The wide BVH's node tests

/// Every query through the AVX node test and through the baseline one: the same answers, bit for bit.
#[test]
fn the_avx_and_the_baseline_traversal_return_the_same_hits() {
    use super::accel::{AnyHit, Closest, Nearest, RawHit};
    #[cfg(target_arch = "x86_64")]
    use super::wide::Avx as Wide;
    #[cfg(not(target_arch = "x86_64"))]
    use super::wide::Baseline as Wide;
    use super::wide::{Baseline, NodeTest};
    #[cfg(target_arch = "x86_64")]
    if !super::wide::has_avx() {
        return;
    }
    let mut ts = TestScene::new();
    let mut r = Rng::new(21);
    let s1 = ts.mesh(sphere(1.0, 24, 48, true, None));
    let g = ts.mesh(soup(&mut r, 3000));
    ts.instance(s1, Mat4::IDENTITY);
    ts.instance(g, Mat4::from_translation(Vec3::new(0.5, 0.0, 0.3)));
    ts.instance(
        g,
        Mat4::from_scale_rotation_translation(Vec3::splat(0.7), Quat::from_rotation_y(0.6), Vec3::X * 2.0),
    );
    let s = ts.in_memory();
    let bits = |h: Option<RawHit>| h.map(|h| (h.0.to_bits(), h.1, h.2, h.3.to_bits(), h.4.to_bits()));
    fn all<N: NodeTest>(s: &ProxyScene, ray: &Ray, tmax: f32) -> (Option<RawHit>, bool, [Option<RawHit>; 2]) {
        let mut c = Closest { tmax, hit: None };
        s.query_with::<N, _>(ray, 0.0, None, &mut c);
        let mut a = AnyHit { tmax, found: false };
        s.query_with::<N, _>(ray, 0.0, None, &mut a);
        let mut t = Nearest::<2> { tmax, hits: [None; 2] };
        s.query_with::<N, _>(ray, 0.0, None, &mut t);
        (c.hit, a.found, t.hits)
    }
    let (mut hits, mut twos) = (0, 0);
    for k in 0..20_000 {
        let o = in_box(&mut r, Vec3::splat(-4.0), Vec3::splat(8.0));
        // Most rays aimed at a point among the meshes, so that many hit.
        let target = in_box(&mut r, Vec3::splat(-1.0), Vec3::new(3.0, 2.0, 2.0));
        let mut d = if k % 4 == 0 {
            Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 2.0 - 1.0
        } else {
            target - o
        };
        if k % 10 == 0 {
            // Axis-aligned: zero direction components.
            d = [Vec3::X, -Vec3::Y, Vec3::Z][k % 3];
        }
        let tmax = if k % 2 == 0 { f32::INFINITY } else { r.next_f32() * 1.5 };
        let ray = Ray::new(o, d);
        let (ca, aa, ta) = all::<Wide>(&s, &ray, tmax);
        let (cb, ab, tb) = all::<Baseline>(&s, &ray, tmax);
        assert_eq!(bits(ca), bits(cb), "ray {k}: closest");
        assert_eq!(aa, ab, "ray {k}: any");
        assert_eq!(ta.map(bits), tb.map(bits), "ray {k}: first two");
        assert_eq!(aa, ca.is_some(), "ray {k}: any hit and closest hit disagree");
        hits += ca.is_some() as u32;
        twos += ta[1].is_some() as u32;
    }
    assert!(
        hits > 5000 && twos > 3000,
        "too few hits to test anything: {hits} {twos}"
    );
}

#[test]
fn coincident_faces_are_decided_by_instance_then_face_whatever_the_order_built() {
    // Two instances of one quad in the same place, and the quad holding a copy of one of its triangles
    // as face 2: of hits at the same distance the lower (instance, face) comes first, however the BVHs
    // order them. Face 0 is below the diagonal (x > y), face 1 above it; a ray on the diagonal hits both.
    for flip in [false, true] {
        let mut ts = TestScene::new();
        let mut q = quad(Vec3::ZERO, Vec3::X, Vec3::Y, None);
        q.triangles.push(q.triangles[flip as usize]);
        q.primitives = one_primitive(3, None);
        let m = ts.mesh(q);
        ts.instance(m, Mat4::IDENTITY);
        ts.instance(m, Mat4::IDENTITY);
        let s = ts.in_memory();
        // (x, y): the closest face, then the second of the first two hits.
        let cases = [
            ((0.7, 0.2), 0, if flip { (1, 0) } else { (0, 2) }),
            ((0.2, 0.7), 1, if flip { (0, 2) } else { (1, 1) }),
            ((0.4, 0.4), 0, (0, 1)),
        ];
        for ((x, y), face, second) in cases {
            let ray = Ray::new(Vec3::new(x, y, 1.0), -Vec3::Z);
            let h = s.closest_hit(&ray, 0.0, f32::INFINITY).unwrap();
            assert_eq!((h.instance, h.face), (0, face), "flip {flip}, ({x}, {y})");
            let two = s.first_two_hits(&ray, 0.0, f32::INFINITY);
            let (a, b) = (two.first.unwrap(), two.second.unwrap());
            assert_eq!((a.instance, a.face), (0, face), "flip {flip}, ({x}, {y})");
            assert_eq!((b.instance, b.face), second, "flip {flip}, ({x}, {y})");
            assert_eq!(a.t, b.t);
        }
    }
}
