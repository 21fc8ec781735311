//! Scene generator: procedural test scenes written straight into a new store, mesh by mesh.
//!
//! Recipes ([`Recipe`]):
//! - `figure1`: the situation of Figure 1 of Bethe, Jendersie and Grosch, "Preserving Shadow Silhouettes
//!   in Illumination-Driven Mesh Reduction" (CGF 2020): a mesh in view, and a second mesh outside the
//!   camera's frustum, between a light and the floor, whose shadow falls into the view. The light is a
//!   `KHR_lights_punctual` point light or an emissive quad (glTF 2.0 §3.9.2 emissive, with
//!   `KHR_materials_emissive_strength`).
//! - `instanced`: one mesh placed by several nodes with different TRS transforms, for round trips.
//! - `many`: distinct seeded blobs on a grid, sized to a requested number of geometry bytes, for
//!   out-of-core tests; any size, since only one mesh's chunk buffers are in memory at a time.
//!
//! Every scene has a perspective camera (4:3, 45° vertical field of view) on a node with a look-at
//! transform, a floor and lights; coordinates follow glTF (+Y up, metres). The output is deterministic:
//! the same recipe gives the same store bytes.

pub mod noise;
pub mod production;
pub mod shapes;

use std::path::Path;

use glam::{Mat3, Mat4, Quat, Vec2, Vec3};
use serde::Serialize;

pub use shapes::{raw_bytes, GeomSink, MeshData, Shape};

use crate::error::{Error, Result, Setting};
use crate::scene::{Camera, Light, LightKind, Material, Mesh, Node, Projection, Scene, Transform};
use crate::store::{MeshWriter, Store};
use crate::util::Progress;

/// Vertical field of view of every generated camera.
pub const YFOV: f32 = std::f32::consts::FRAC_PI_4;
/// Aspect ratio (width / height) of every generated camera.
pub const ASPECT: f32 = 4.0 / 3.0;

/// The light of the `figure1` scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Figure1Light {
    /// A `KHR_lights_punctual` point light.
    Point,
    /// An emissive quad facing down, and no punctual light.
    Area,
}

/// A scene to generate, with its parameters.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "recipe", rename_all = "lowercase")]
pub enum Recipe {
    /// Paper Figure 1: meshes "visible", "caster", "floor" (and "area-light" for the area variant).
    /// `detail` >= 1 scales every resolution (the visible blob has about `1024 detail²` triangles).
    Figure1 { light: Figure1Light, detail: u32 },
    /// One torus (two primitives, two materials) instanced by seven nodes, two under a parent node.
    Instanced { detail: u32 },
    /// Distinct blobs totalling about `target_bytes` of raw geometry ([`raw_bytes`]), each with at most
    /// about `mesh_vertices` vertices; seeds derive from `seed`.
    Many {
        target_bytes: u64,
        seed: u64,
        mesh_vertices: u64,
    },
    /// One of the fidelity scenes of `tools/fidelity.rs` ([`FidelityScene`]).
    Fidelity { scene: FidelityScene, detail: u32 },
}

/// The scenes the budget rules and modes are compared on (issue 14), each a different situation for
/// importance: what the figure-1 scene does not show.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum FidelityScene {
    /// Several visible objects of very different complexity under a point light, nothing out of view.
    Objects,
    /// A closed room lit by a point light under its ceiling: most light is inter-reflected.
    Room,
    /// Three out-of-view casters of different shapes shadowing the visible floor.
    Casters,
    /// A glass blob in view, lit by an area light, with a torus seen through it.
    Glass,
    /// A mirror in view and a mesh behind the camera that only the mirror shows.
    Mirror,
}

impl FidelityScene {
    pub const ALL: [FidelityScene; 5] = [
        FidelityScene::Objects,
        FidelityScene::Room,
        FidelityScene::Casters,
        FidelityScene::Glass,
        FidelityScene::Mirror,
    ];

    pub fn name(self) -> &'static str {
        match self {
            FidelityScene::Objects => "objects",
            FidelityScene::Room => "room",
            FidelityScene::Casters => "casters",
            FidelityScene::Glass => "glass",
            FidelityScene::Mirror => "mirror",
        }
    }

    pub fn parse(s: &str) -> Option<FidelityScene> {
        FidelityScene::ALL.into_iter().find(|f| f.name() == s)
    }
}

impl Recipe {
    /// The recipe's name, as the CLI spells it.
    pub fn name(&self) -> &'static str {
        match self {
            Recipe::Figure1 { .. } => "figure1",
            Recipe::Instanced { .. } => "instanced",
            Recipe::Many { .. } => "many",
            Recipe::Fidelity { scene, .. } => scene.name(),
        }
    }
}

/// Default resolution of `figure1` and `instanced`.
pub const DEFAULT_DETAIL: u32 = 8;
/// Default vertices per mesh of `many` (about 28 MB of raw geometry each).
pub const DEFAULT_MESH_VERTICES: u64 = 500_000;
/// Most meshes `many` makes: the scene graph (one node per mesh) is held in memory.
pub const MAX_MANY_MESHES: u64 = 1_000_000;

/// One mesh of a plan: its name, its shape and its primitives (`(first triangle, material)`).
#[derive(Clone, Debug, PartialEq)]
pub struct MeshSpec {
    pub name: String,
    pub shape: Shape,
    pub primitives: Vec<(u64, Option<u32>)>,
}

/// What a recipe will generate: the scene without geometry, and how to make each mesh's geometry
/// (`meshes[i]` is `scene.meshes[i]`). Cheap to build for any size.
#[derive(Clone, Debug)]
pub struct Plan {
    pub scene: Scene,
    pub meshes: Vec<MeshSpec>,
}

impl Plan {
    /// Raw geometry bytes the plan will generate.
    pub fn raw_bytes(&self) -> u64 {
        self.meshes.iter().map(|m| m.shape.raw_bytes()).sum()
    }
}

/// What [`write_scene`] made.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Summary {
    pub recipe: String,
    pub meshes: u64,
    /// Nodes that instance a mesh.
    pub instances: u64,
    pub vertices: u64,
    pub triangles: u64,
    /// Raw geometry bytes ([`raw_bytes`]): about what a GLB of the scene holds.
    pub bytes: u64,
    /// Bytes of the store's geometry files (compressed).
    pub store_bytes: u64,
    /// Vertices of the largest mesh.
    pub largest_mesh_vertices: u64,
}

/// Options of [`write_scene`].
#[derive(Clone, Debug, Default)]
pub struct GenOptions {
    /// Replace a store that already exists at the destination.
    pub overwrite: bool,
    /// No progress bar.
    pub quiet: bool,
}

/// Generate `recipe` into a new store at `store_dir` (generation 0, stage "import").
pub fn write_scene(recipe: &Recipe, store_dir: &Path, opts: &GenOptions) -> Result<Summary> {
    let params = serde_json::to_string(&serde_json::json!({ "generator": recipe }))
        .map_err(|e| Error::internal(format!("cannot encode generator parameters: {e}")))?;
    write_plan(&plan(recipe)?, recipe.name(), &params, store_dir, opts)
}

/// Generate a plan (a recipe's, perhaps changed) into a new store at `store_dir`, its import generation
/// recording `params`.
pub fn write_plan(plan: &Plan, name: &str, params: &str, store_dir: &Path, opts: &GenOptions) -> Result<Summary> {
    let mut store = Store::create(store_dir, plan.scene.clone(), opts.overwrite)?;
    let mut gw = store.begin_generation("import", None, params)?;
    let progress = Progress::new("generate", plan.raw_bytes(), true, opts.quiet);
    let mut summary = Summary {
        recipe: name.to_string(),
        instances: plan.scene.nodes.iter().filter(|n| n.mesh.is_some()).count() as u64,
        ..Default::default()
    };
    for (i, spec) in plan.meshes.iter().enumerate() {
        let idx = i as u32;
        let mut sink = Counted {
            writer: gw.mesh_writer(idx, &spec.name)?,
            progress: &progress,
        };
        spec.shape.generate(&mut sink, &spec.primitives)?;
        let (meta, _) = gw.add_geometry(idx, sink.writer)?;
        summary.meshes += 1;
        summary.vertices += meta.vertex_count;
        summary.triangles += meta.triangle_count;
        summary.largest_mesh_vertices = summary.largest_mesh_vertices.max(meta.vertex_count);
    }
    let id = store.commit(gw)?;
    progress.finish();
    summary.bytes = raw_bytes(summary.vertices, summary.triangles);
    summary.store_bytes = store.generation_bytes(store.generation(Some(id))?);
    Ok(summary)
}

/// A mesh writer that advances the progress bar by the raw bytes it is given.
struct Counted<'a> {
    writer: MeshWriter,
    progress: &'a Progress,
}

impl GeomSink for Counted<'_> {
    fn vertices(&mut self, p: &[[f32; 3]], n: &[[f32; 3]], uv: &[[f32; 2]]) -> Result<()> {
        self.progress.inc(raw_bytes(p.len() as u64, 0));
        self.writer.vertices(p, n, uv)
    }

    fn triangles(&mut self, t: &[[u32; 3]]) -> Result<()> {
        self.progress.inc(raw_bytes(0, t.len() as u64));
        GeomSink::triangles(&mut self.writer, t)
    }

    fn begin_primitive(&mut self, material: Option<u32>) -> Result<()> {
        GeomSink::begin_primitive(&mut self.writer, material)
    }
}

/// The plan of a recipe.
pub fn plan(recipe: &Recipe) -> Result<Plan> {
    let plan = match *recipe {
        Recipe::Figure1 { light, detail } => figure1(light, check_detail(detail)?),
        Recipe::Instanced { detail } => instanced(check_detail(detail)?),
        Recipe::Many {
            target_bytes,
            seed,
            mesh_vertices,
        } => many(target_bytes, seed, mesh_vertices)?,
        Recipe::Fidelity { scene, detail } => fidelity(scene, check_detail(detail)?),
    };
    for m in &plan.meshes {
        m.shape.check()?;
    }
    plan.scene.validate().map_err(Error::usage)?;
    Ok(plan)
}

fn check_detail(detail: u32) -> Result<u32> {
    // 64 keeps the largest mesh (the caster torus at 3072 x 1024 segments, 3.1 M vertices) well inside
    // u32 indices and a few hundred MB.
    if !(1..=64).contains(&detail) {
        return Err(Error::invalid(
            Setting::Detail,
            format!("must be between 1 and 64, not {detail}"),
        ));
    }
    Ok(detail)
}

/// A node transform that puts a camera (looking down its -Z, +Y up) at `eye` looking at `target`.
pub fn look_at(eye: Vec3, target: Vec3) -> Transform {
    let f = (target - eye).normalize();
    let r = f.cross(Vec3::Y).normalize();
    let u = r.cross(f);
    let q = Quat::from_mat3(&Mat3::from_cols(r, u, -f)).normalize();
    Transform::Trs {
        translation: eye.to_array(),
        rotation: q.to_array(),
        scale: [1.0; 3],
    }
}

fn translate(t: Vec3) -> Transform {
    Transform::Trs {
        translation: t.to_array(),
        rotation: [0.0, 0.0, 0.0, 1.0],
        scale: [1.0; 3],
    }
}

fn trs(t: Vec3, r: Quat, s: Vec3) -> Transform {
    Transform::Trs {
        translation: t.to_array(),
        rotation: r.normalize().to_array(),
        scale: s.to_array(),
    }
}

fn diffuse(name: &str, rgb: [f32; 3], roughness: f32) -> Material {
    Material {
        name: Some(name.to_string()),
        base_color: [rgb[0], rgb[1], rgb[2], 1.0],
        metallic: 0.0,
        roughness,
        ..Default::default()
    }
}

fn camera() -> Camera {
    Camera {
        name: Some("camera".to_string()),
        projection: Projection::Perspective {
            yfov: YFOV,
            aspect_ratio: Some(ASPECT),
            znear: 0.05,
            zfar: Some(1000.0),
        },
    }
}

/// Builds a scene: meshes with their specs, nodes as roots unless parented.
/// The figure-1 scene's area light: an emissive quad facing down where its point light is.
fn figure1_area_light(b: &mut Builder) {
    use figure1_layout as l;
    let emitter = b.material(Material {
        name: Some("area-light".to_string()),
        base_color: [0.0, 0.0, 0.0, 1.0],
        metallic: 0.0,
        roughness: 1.0,
        emissive: [1.0; 3],
        emissive_strength: l::AREA_STRENGTH,
        ..Default::default()
    });
    let quad = b.mesh(
        "area-light",
        Shape::Quad {
            size: [l::AREA_LIGHT_SIZE; 2],
        },
        emitter,
    );
    b.mesh_node("area-light", quad, translate(l::LIGHT));
}

#[derive(Default)]
struct Builder {
    scene: Scene,
    meshes: Vec<MeshSpec>,
}

impl Builder {
    fn material(&mut self, m: Material) -> u32 {
        self.scene.materials.push(m);
        self.scene.materials.len() as u32 - 1
    }

    fn mesh(&mut self, name: &str, shape: Shape, material: u32) -> u32 {
        self.mesh_with(name, shape, vec![(0, Some(material))])
    }

    fn mesh_with(&mut self, name: &str, shape: Shape, primitives: Vec<(u64, Option<u32>)>) -> u32 {
        self.scene.meshes.push(Mesh { name: name.to_string() });
        self.meshes.push(MeshSpec {
            name: name.to_string(),
            shape,
            primitives,
        });
        self.scene.meshes.len() as u32 - 1
    }

    /// Add a root node.
    fn node(&mut self, node: Node) -> u32 {
        let i = self.child(node);
        self.scene.roots.push(i);
        i
    }

    /// Add a node without making it a root (the caller lists it as a child).
    fn child(&mut self, node: Node) -> u32 {
        self.scene.nodes.push(node);
        self.scene.nodes.len() as u32 - 1
    }

    fn mesh_node(&mut self, name: &str, mesh: u32, transform: Transform) -> u32 {
        self.node(Node {
            name: Some(name.to_string()),
            transform,
            mesh: Some(mesh),
            ..Default::default()
        })
    }

    fn camera(&mut self, eye: Vec3, target: Vec3) {
        self.scene.cameras.push(camera());
        let c = self.scene.cameras.len() as u32 - 1;
        self.node(Node {
            name: Some("camera".to_string()),
            transform: look_at(eye, target),
            camera: Some(c),
            ..Default::default()
        });
    }

    fn point_light(&mut self, name: &str, at: Vec3, intensity: f32) {
        self.scene.lights.push(Light {
            name: Some(name.to_string()),
            color: [1.0; 3],
            intensity,
            range: None,
            kind: LightKind::Point,
        });
        let l = self.scene.lights.len() as u32 - 1;
        self.node(Node {
            name: Some(name.to_string()),
            transform: translate(at),
            light: Some(l),
            ..Default::default()
        });
    }

    fn finish(self) -> Plan {
        Plan {
            scene: self.scene,
            meshes: self.meshes,
        }
    }
}

/// Layout of `figure1`, public so tests (here and elsewhere) can reason about it.
pub mod figure1_layout {
    use glam::Vec3;

    /// Camera position.
    pub const EYE: Vec3 = Vec3::new(0.0, 2.4, 7.5);
    /// Where the camera looks.
    pub const TARGET: Vec3 = Vec3::new(0.0, 0.6, 0.0);
    /// Centre of the visible blob (radius 1, resting on the floor).
    pub const VISIBLE: Vec3 = Vec3::new(1.4, 1.0, -0.4);
    /// The light: the point light's position, or the centre of the emissive quad.
    pub const LIGHT: Vec3 = Vec3::new(-2.5, 8.5, 2.5);
    /// Where the line from the light through the caster's centre meets the floor.
    pub const SHADOW: Vec3 = Vec3::new(-1.5, 0.0, 1.0);
    /// Fraction of the way from the light to the shadow point at which the caster's centre sits: high
    /// enough above the frustum's top plane that the whole torus is out of view.
    pub const CASTER_T: f32 = 0.4;
    /// Centre of the caster.
    pub fn caster() -> Vec3 {
        LIGHT + (SHADOW - LIGHT) * CASTER_T
    }
    /// Side of the floor square.
    pub const FLOOR: f32 = 16.0;
    /// Side of the emissive quad.
    pub const AREA_LIGHT_SIZE: f32 = 1.2;
    /// Point light intensity (candela): 38,400 cd, what Blender's photometric glTF import makes a 706 W
    /// point light (W = cd 4 pi / 683), so the scene opens lit in Blender as in meshlight. A power of two
    /// times the 300 cd of earlier versions: with automatic exposure the point-light scene's budgets, and
    /// so its reduction, are bit for bit the same.
    pub const POINT_INTENSITY: f32 = 300.0 * 128.0;
    /// Emissive strength of the quad: radiance times area matches the point light's intensity.
    pub const AREA_STRENGTH: f32 = POINT_INTENSITY / (AREA_LIGHT_SIZE * AREA_LIGHT_SIZE);
}

fn figure1(light: Figure1Light, detail: u32) -> Plan {
    use figure1_layout as l;
    let mut b = Builder::default();
    let floor_m = b.material(diffuse("floor", [0.8, 0.8, 0.8], 0.9));
    let visible_m = b.material(diffuse("visible", [0.8, 0.35, 0.1], 0.5));
    let caster_m = b.material(diffuse("caster", [0.15, 0.3, 0.8], 0.5));
    let floor = b.mesh(
        "floor",
        Shape::Plane {
            size: [l::FLOOR; 2],
            subdivisions: 4 * detail,
        },
        floor_m,
    );
    let visible = b.mesh(
        "visible",
        Shape::Blob {
            radius: 0.9,
            segments: 32 * detail,
            rings: 16 * detail,
            seed: 1,
            amplitude: 0.1,
        },
        visible_m,
    );
    // A torus: its hole makes a silhouette that a careless reduction visibly destroys.
    let caster = b.mesh(
        "caster",
        Shape::Torus {
            major_radius: 0.55,
            minor_radius: 0.2,
            major_segments: 48 * detail,
            minor_segments: 16 * detail,
        },
        caster_m,
    );
    b.mesh_node("floor", floor, Transform::IDENTITY);
    b.mesh_node("visible", visible, translate(l::VISIBLE));
    // Tilt the torus so its hole faces the light and shows in the shadow.
    let towards_light = (l::LIGHT - l::caster()).normalize();
    let tilt = Quat::from_rotation_arc(Vec3::Y, towards_light);
    b.mesh_node("caster", caster, trs(l::caster(), tilt, Vec3::ONE));
    b.camera(l::EYE, l::TARGET);
    match light {
        Figure1Light::Point => b.point_light("light", l::LIGHT, l::POINT_INTENSITY),
        Figure1Light::Area => figure1_area_light(&mut b),
    }
    b.finish()
}

/// The fidelity scenes ([`FidelityScene`]), at the figure-1 scene's scale and, but for the room, its
/// camera and light.
fn fidelity(scene: FidelityScene, detail: u32) -> Plan {
    use figure1_layout as l;
    use std::f32::consts::FRAC_PI_2;
    let mut b = Builder::default();
    let grey = b.material(diffuse("grey", [0.8, 0.8, 0.8], 0.9));
    let orange = b.material(diffuse("orange", [0.8, 0.35, 0.1], 0.5));
    let blue = b.material(diffuse("blue", [0.15, 0.3, 0.8], 0.5));
    let green = b.material(diffuse("green", [0.2, 0.6, 0.2], 0.6));
    let blob = |radius: f32, segments: u32, seed: u64| Shape::Blob {
        radius,
        segments: segments * detail,
        rings: segments / 2 * detail,
        seed,
        amplitude: 0.1,
    };
    let torus = |segments: u32| Shape::Torus {
        major_radius: 0.55,
        minor_radius: 0.2,
        major_segments: 3 * segments * detail,
        minor_segments: segments * detail,
    };
    let floor_of = |b: &mut Builder, side: f32| {
        let f = b.mesh(
            "floor",
            Shape::Plane {
                size: [side; 2],
                subdivisions: 4 * detail,
            },
            grey,
        );
        b.mesh_node("floor", f, Transform::IDENTITY);
    };
    match scene {
        FidelityScene::Objects => {
            floor_of(&mut b, l::FLOOR);
            let fine = b.mesh("fine-blob", blob(0.9, 48, 1), orange);
            b.mesh_node("fine-blob", fine, translate(Vec3::new(1.4, 1.0, -0.4)));
            let coarse = b.mesh("coarse-blob", blob(0.6, 12, 2), green);
            b.mesh_node("coarse-blob", coarse, translate(Vec3::new(-1.6, 0.65, 0.3)));
            let t = b.mesh("torus", torus(16), blue);
            b.mesh_node("torus", t, trs(Vec3::new(-0.2, 0.2, 1.6), Quat::IDENTITY, Vec3::ONE));
            let far = b.mesh("far-blob", blob(0.8, 32, 3), orange);
            b.mesh_node("far-blob", far, translate(Vec3::new(3.5, 0.85, -6.0)));
            b.camera(l::EYE, l::TARGET);
            b.point_light("light", l::LIGHT, l::POINT_INTENSITY);
        }
        FidelityScene::Room => {
            // A room 8 m square and 4 m high; every wall faces in.
            let (half, high) = (4.0f32, 4.0f32);
            let wall = |b: &mut Builder, name: &str, size: [f32; 2], at: Vec3, r: Quat| {
                let m = b.mesh(
                    name,
                    Shape::Plane {
                        size,
                        subdivisions: 2 * detail,
                    },
                    grey,
                );
                b.mesh_node(name, m, trs(at, r, Vec3::ONE));
            };
            wall(&mut b, "floor", [2.0 * half; 2], Vec3::ZERO, Quat::IDENTITY);
            wall(
                &mut b,
                "ceiling",
                [2.0 * half; 2],
                Vec3::new(0.0, high, 0.0),
                Quat::from_rotation_x(std::f32::consts::PI),
            );
            let (wx, wz) = ([2.0 * half, high], [high, 2.0 * half]);
            wall(
                &mut b,
                "back",
                wx,
                Vec3::new(0.0, high / 2.0, -half),
                Quat::from_rotation_x(FRAC_PI_2),
            );
            wall(
                &mut b,
                "front",
                wx,
                Vec3::new(0.0, high / 2.0, half),
                Quat::from_rotation_x(-FRAC_PI_2),
            );
            wall(
                &mut b,
                "left",
                wz,
                Vec3::new(-half, high / 2.0, 0.0),
                Quat::from_rotation_z(-FRAC_PI_2),
            );
            wall(
                &mut b,
                "right",
                wz,
                Vec3::new(half, high / 2.0, 0.0),
                Quat::from_rotation_z(FRAC_PI_2),
            );
            let bl = b.mesh("blob", blob(0.7, 32, 4), orange);
            b.mesh_node("blob", bl, translate(Vec3::new(-1.0, 0.75, -1.0)));
            let t = b.mesh("torus", torus(16), blue);
            b.mesh_node(
                "torus",
                t,
                trs(Vec3::new(1.2, 0.8, -0.5), Quat::from_rotation_x(FRAC_PI_2), Vec3::ONE),
            );
            let bx = b.mesh(
                "box",
                Shape::Box {
                    size: [0.8, 0.8, 0.8],
                    subdivisions: 4 * detail,
                },
                green,
            );
            b.mesh_node("box", bx, translate(Vec3::new(0.2, 0.4, 1.0)));
            b.camera(Vec3::new(0.0, 2.0, 3.6), Vec3::new(0.0, 0.8, -0.5));
            // The figure's light as bright at the floor from under this ceiling.
            b.point_light("light", Vec3::new(0.5, 3.6, 0.5), l::POINT_INTENSITY / 8.0);
        }
        FidelityScene::Casters => {
            floor_of(&mut b, l::FLOOR);
            let v = b.mesh("visible", blob(0.9, 32, 1), orange);
            b.mesh_node("visible", v, translate(l::VISIBLE));
            // Out of view between the light and three points of the visible floor.
            let shapes = [
                ("torus-caster", torus(16), Vec3::new(-1.5, 0.0, 1.0)),
                ("blob-caster", blob(0.45, 32, 5), Vec3::new(0.3, 0.0, 2.2)),
                (
                    "box-caster",
                    Shape::Box {
                        size: [0.7, 0.25, 0.7],
                        subdivisions: 6 * detail,
                    },
                    Vec3::new(-2.8, 0.0, -0.8),
                ),
            ];
            for (name, shape, shadow) in shapes {
                let m = b.mesh(name, shape, blue);
                let at = l::LIGHT + (shadow - l::LIGHT) * l::CASTER_T;
                let tilt = Quat::from_rotation_arc(Vec3::Y, (l::LIGHT - at).normalize());
                b.mesh_node(name, m, trs(at, tilt, Vec3::ONE));
            }
            b.camera(l::EYE, l::TARGET);
            b.point_light("light", l::LIGHT, l::POINT_INTENSITY);
        }
        FidelityScene::Glass => {
            floor_of(&mut b, l::FLOOR);
            let glass = b.material(Material {
                name: Some("glass".to_string()),
                base_color: [1.0; 4],
                metallic: 0.0,
                roughness: 0.0,
                transmission: 1.0,
                ior: 1.5,
                ..Default::default()
            });
            let g = b.mesh("glass-blob", blob(0.9, 32, 6), glass);
            b.mesh_node("glass-blob", g, translate(Vec3::new(0.4, 1.0, 0.6)));
            let t = b.mesh("torus", torus(16), blue);
            b.mesh_node(
                "torus",
                t,
                trs(Vec3::new(0.2, 0.8, -1.6), Quat::from_rotation_x(FRAC_PI_2), Vec3::ONE),
            );
            figure1_area_light(&mut b);
            b.camera(l::EYE, l::TARGET);
        }
        FidelityScene::Mirror => {
            floor_of(&mut b, 32.0);
            let mirror_m = b.material(Material {
                name: Some("mirror".to_string()),
                base_color: [0.9, 0.9, 0.9, 1.0],
                metallic: 1.0,
                roughness: 0.0,
                ..Default::default()
            });
            // A vertical mirror 6 m wide and 3 m high at z = -3, facing the camera.
            let m = b.mesh(
                "mirror",
                Shape::Plane {
                    size: [6.0, 3.0],
                    subdivisions: 1,
                },
                mirror_m,
            );
            b.mesh_node(
                "mirror",
                m,
                trs(Vec3::new(0.0, 1.5, -3.0), Quat::from_rotation_x(FRAC_PI_2), Vec3::ONE),
            );
            let v = b.mesh("visible", blob(0.6, 32, 1), orange);
            b.mesh_node("visible", v, translate(Vec3::new(1.6, 0.65, 0.5)));
            // Behind the camera, where the camera's rays reflected off the mirror's lower half arrive.
            let r = b.mesh("reflected", blob(0.7, 32, 7), green);
            b.mesh_node("reflected", r, translate(Vec3::new(-0.3, 0.75, 11.0)));
            b.camera(l::EYE, l::TARGET);
            b.point_light("light", Vec3::new(-2.5, 8.5, 6.0), l::POINT_INTENSITY);
        }
    }
    b.finish()
}

fn instanced(detail: u32) -> Plan {
    let mut b = Builder::default();
    let floor_m = b.material(diffuse("floor", [0.8, 0.8, 0.8], 0.9));
    let red = b.material(diffuse("red", [0.8, 0.1, 0.1], 0.4));
    let gold = b.material(Material {
        name: Some("gold".to_string()),
        base_color: [1.0, 0.77, 0.34, 1.0],
        metallic: 1.0,
        roughness: 0.3,
        ..Default::default()
    });
    let floor = b.mesh(
        "floor",
        Shape::Plane {
            size: [20.0, 20.0],
            subdivisions: 2 * detail,
        },
        floor_m,
    );
    let torus_shape = Shape::Torus {
        major_radius: 0.8,
        minor_radius: 0.3,
        major_segments: 24 * detail,
        minor_segments: 8 * detail,
    };
    let half = torus_shape.triangle_count() / 2;
    let torus = b.mesh_with("torus", torus_shape, vec![(0, Some(red)), (half, Some(gold))]);
    b.mesh_node("floor", floor, Transform::IDENTITY);
    let placements = [
        (Vec3::new(-4.0, 0.3, 0.0), Quat::IDENTITY, Vec3::ONE),
        (
            Vec3::new(-2.0, 1.2, 0.5),
            Quat::from_rotation_x(std::f32::consts::FRAC_PI_2),
            Vec3::splat(1.1),
        ),
        (
            Vec3::new(0.0, 0.6, -1.0),
            Quat::from_euler(glam::EulerRot::YXZ, 0.7, 0.4, -0.2),
            Vec3::new(1.5, 0.5, 1.0),
        ),
        (Vec3::new(2.0, 0.5, 0.8), Quat::from_rotation_z(0.6), Vec3::splat(0.6)),
        (
            Vec3::new(4.0, 1.0, 0.0),
            Quat::from_axis_angle(Vec3::new(1.0, 1.0, 0.0).normalize(), 2.0),
            Vec3::new(0.8, 1.2, 0.8),
        ),
    ];
    for (i, (t, r, s)) in placements.into_iter().enumerate() {
        b.mesh_node(&format!("torus-{i}"), torus, trs(t, r, s));
    }
    // Two instances under a parent, so world transforms compose.
    let kids = [
        (Vec3::new(-1.0, 0.0, 0.0), Quat::from_rotation_y(0.3)),
        (Vec3::new(1.0, 0.0, 0.0), Quat::from_rotation_x(1.2)),
    ];
    let mut children = Vec::new();
    for (k, (t, r)) in kids.into_iter().enumerate() {
        children.push(b.child(Node {
            name: Some(format!("group-torus-{k}")),
            transform: trs(t, r, Vec3::ONE),
            mesh: Some(torus),
            ..Default::default()
        }));
    }
    b.node(Node {
        name: Some("group".to_string()),
        transform: trs(Vec3::new(0.0, 0.8, 3.0), Quat::from_rotation_y(-0.5), Vec3::splat(0.7)),
        children,
        ..Default::default()
    });
    b.camera(Vec3::new(0.0, 4.0, 11.0), Vec3::new(0.0, 0.5, 0.0));
    b.point_light("light", Vec3::new(2.0, 8.0, 4.0), 500.0);
    b.finish()
}

/// Raw bytes of a `many` blob with `rings` rings (and twice as many segments).
fn blob_bytes(rings: u64) -> u64 {
    raw_bytes(2 + (2 * rings + 1) * (rings - 1), 4 * rings * (rings - 1))
}

/// The most rings whose blob fits `budget` bytes (at least 2).
fn rings_for_bytes(budget: u64) -> u64 {
    // blob_bytes(R) = 112 R² - 80 R + 32: start from the root of the quadratic, then step exactly.
    let mut r = ((budget as f64 / 112.0).sqrt() as u64).max(2);
    while r > 2 && blob_bytes(r) > budget {
        r -= 1;
    }
    while blob_bytes(r + 1) <= budget {
        r += 1;
    }
    r
}

/// The smallest blob `many` makes: 4 rings, 8 segments.
const MIN_RINGS: u64 = 4;

fn many(target_bytes: u64, seed: u64, mesh_vertices: u64) -> Result<Plan> {
    if target_bytes == 0 {
        return Err(Error::invalid(Setting::Size, "must be positive"));
    }
    // 2R² + 3R + 1 vertices for R rings: the most rings within the requested vertices.
    let mut max_rings = MIN_RINGS;
    while (2 * (max_rings + 1) + 1) * (max_rings + 2) <= mesh_vertices && max_rings < 32_768 {
        max_rings += 1;
    }
    if (2 * MIN_RINGS + 1) * (MIN_RINGS + 1) > mesh_vertices {
        return Err(Error::invalid(
            Setting::MeshVertices,
            format!(
                "must be at least {}, not {mesh_vertices}",
                (2 * MIN_RINGS + 1) * (MIN_RINGS + 1)
            ),
        ));
    }
    let count = target_bytes.div_ceil(blob_bytes(max_rings)).max(1);
    if count > MAX_MANY_MESHES {
        return Err(Error::invalid(
            Setting::MeshVertices,
            format!(
                "{target_bytes} bytes of meshes of {mesh_vertices} vertices are {count} meshes, more than \
             {MAX_MANY_MESHES}; ask for more vertices per mesh"
            ),
        ));
    }
    let cols = (count as f64).sqrt().ceil() as u64;
    let rows = count.div_ceil(cols);
    let spacing = 3.0f32;
    let extent = Vec2::new(cols as f32, rows as f32) * spacing;
    let mut b = Builder::default();
    let floor_m = b.material(diffuse("floor", [0.8, 0.8, 0.8], 0.9));
    let blob_m = b.material(diffuse("blob", [0.7, 0.6, 0.5], 0.6));
    let floor = b.mesh(
        "floor",
        Shape::Plane {
            size: [extent.x + 2.0 * spacing, extent.y + 2.0 * spacing],
            subdivisions: 8,
        },
        floor_m,
    );
    b.mesh_node("floor", floor, Transform::IDENTITY);
    // Each blob gets the remaining budget divided by the blobs still to come, so rounding errors of
    // early blobs are absorbed by later ones and the total lands within one ring step of the target.
    let mut remaining = target_bytes.saturating_sub(b.meshes[0].shape.raw_bytes());
    let mut rng = noise::SplitMix64::new(noise::mix(seed));
    for i in 0..count {
        let budget = remaining / (count - i);
        let rings = rings_for_bytes(budget).clamp(MIN_RINGS, max_rings);
        remaining = remaining.saturating_sub(blob_bytes(rings));
        let shape = Shape::Blob {
            radius: 1.0,
            segments: 2 * rings as u32,
            rings: rings as u32,
            seed: noise::mix(seed ^ noise::mix(i + 1)),
            amplitude: rng.range(0.1, 0.25),
        };
        let name = format!("blob-{i:06}");
        let mesh = b.mesh(&name, shape, blob_m);
        let (col, row) = (i % cols, i / cols);
        let at = Vec3::new(
            (col as f32 + 0.5) * spacing - extent.x / 2.0,
            1.0,
            (row as f32 + 0.5) * spacing - extent.y / 2.0,
        );
        let spin = Quat::from_rotation_y(rng.range(0.0, std::f32::consts::TAU));
        b.mesh_node(&name, mesh, trs(at, spin, Vec3::splat(rng.range(0.7, 1.0))));
    }
    let size = extent.max_element();
    b.camera(Vec3::new(0.0, 0.6 * size + 3.0, 0.9 * size + 5.0), Vec3::ZERO);
    b.point_light("light", Vec3::new(0.0, size + 5.0, 0.0), 30.0 * (size + 5.0).powi(2));
    Ok(b.finish())
}

/// A scene's camera as a projection, for checking what it sees.
#[derive(Clone, Copy, Debug)]
pub struct CameraView {
    /// World to camera space (the inverse of the camera node's world matrix).
    pub view: Mat4,
    pub tan_half_yfov: f32,
    pub aspect: f32,
    pub znear: f32,
}

impl CameraView {
    /// The first perspective camera reachable from the scene's roots. A camera without an aspect ratio
    /// gets [`ASPECT`].
    pub fn of_scene(scene: &Scene) -> Option<CameraView> {
        let mut found = None;
        scene.walk(|n, world| {
            if found.is_some() {
                return;
            }
            let Some(c) = scene.nodes[n as usize]
                .camera
                .and_then(|c| scene.cameras.get(c as usize))
            else {
                return;
            };
            if let Projection::Perspective {
                yfov,
                aspect_ratio,
                znear,
                ..
            } = c.projection
            {
                found = Some(CameraView {
                    view: world.inverse(),
                    tan_half_yfov: (yfov / 2.0).tan(),
                    aspect: aspect_ratio.unwrap_or(ASPECT),
                    znear,
                });
            }
        });
        found
    }

    /// Normalised image coordinates of `p` ([-1, 1]² is the image; +Y up), or `None` when `p` is not in
    /// front of the near plane.
    pub fn ndc(&self, p: Vec3) -> Option<Vec2> {
        let q = self.view.transform_point3(p);
        let depth = -q.z;
        if depth <= self.znear {
            return None;
        }
        Some(Vec2::new(
            q.x / (depth * self.tan_half_yfov * self.aspect),
            q.y / (depth * self.tan_half_yfov),
        ))
    }

    /// Whether `p` projects inside the image.
    pub fn sees(&self, p: Vec3) -> bool {
        self.ndc(p).is_some_and(|v| v.x.abs() <= 1.0 && v.y.abs() <= 1.0)
    }
}

#[cfg(test)]
mod tests;
