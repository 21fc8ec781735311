//! The proxy scene in memory: per mesh its geometry and object-space BVH, the instances with their
//! transforms over a top-level BVH, materials, lights and the camera (ARCHITECTURE.md, "Memory": the proxy
//! is the one whole scene ever in memory).
//!
//! Front faces are counter-clockwise in object space; the world front normal is `M^-T n`, which keeps the
//! glTF rule that a node with a negative determinant flips the winding (glTF 2.0, section 3.7.4).
//! Ray origins leaving a surface are offset with Wächter and Binder, "A Fast and Robust Method for Avoiding
//! Self-Intersection" (Ray Tracing Gems, 2019, ch. 6), so rays start at `t = 0` without an epsilon.

use std::collections::HashMap;

use glam::{Affine3A, Mat3A, Vec2, Vec3, Vec3A};
use rayon::prelude::*;

use super::accel::{
    traverse_blas, traverse_tlas, AnyHit, Blas, Closest, Collector, Hit, LocalRay, Nearest, Ray, Tlas, TwoHits,
    MAX_COORDINATE,
};
use super::bsdf::{Bsdf, Material};
use super::camera::Camera;
use super::light::{patch_covariance, power_of, Light, LightKind, LightPatch, LightSample, LightSampler, LightShape};
use super::maps::{coverage_hash, perturb, uv_tangents, Coverage, MaterialMaps, TexMap};
use super::sampling::{power_heuristic, Rng};
use super::texture::{Encoding, Texture};
use super::wide::{self, NodeTest};
use crate::error::{Error, Result, Setting};
use crate::scene::{LightKind as SceneLightKind, Scene};
use crate::store::{Primitive, Store};

/// One mesh's geometry as it goes into the proxy.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MeshData {
    pub name: String,
    pub positions: Vec<[f32; 3]>,
    /// Empty, or one per position.
    pub normals: Vec<[f32; 3]>,
    /// Texture coordinates (`TEXCOORD_0`, glTF's convention: v down); empty, or one per position.
    pub uvs: Vec<[f32; 2]>,
    /// The second set (`TEXCOORD_1`), the same way.
    pub uvs1: Vec<[f32; 2]>,
    /// Linear RGB vertex colours (`COLOR_0`, which glTF multiplies into the base colour); empty, or one
    /// per position.
    pub colors: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
    /// Triangle ranges and their materials; empty means one range without material.
    pub primitives: Vec<Primitive>,
}

/// One mesh of the proxy scene.
pub struct ProxyMesh {
    /// The scene's mesh index.
    pub mesh: u32,
    pub name: String,
    pub positions: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    /// Texture coordinates, kept only when a material of the mesh reads a texture (else empty).
    pub uvs: Vec<[f32; 2]>,
    /// The second set, kept only when a map reads it.
    pub uvs1: Vec<[f32; 2]>,
    /// Vertex colours (`COLOR_0`), linear RGB; empty without.
    pub colors: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
    /// Material index (into [`ProxyScene::materials`]) of every triangle's primitive, by range.
    pub primitives: Vec<Primitive>,
    /// Whether a material of the mesh lets rays through (alpha MASK or BLEND): only such meshes pay for
    /// the coverage test in ray queries.
    cutout: bool,
    /// Object-space bounds.
    pub bounds: (Vec3, Vec3),
    /// Its BVH in object space; `None` for a mesh the scene places once, whose triangles are in the
    /// scene's flat BVH instead (see [`super::accel`]).
    blas: Option<Blas>,
    /// Per face, its index among the mesh's emissive faces (`u32::MAX` if it does not emit); empty when
    /// no face emits.
    emissive_local: Vec<u32>,
    emissive_count: u32,
    /// The end (in the local numbering of `emissive_local`) of each area light of the mesh: its emissive
    /// faces are numbered patch by patch ([`emissive_patches`]).
    patch_ends: Vec<u32>,
}

/// The emissive faces of a mesh numbered patch by patch: the connected parts (faces sharing a corner, by
/// index or by bit-identical position, as across a seam) of each emissive primitive. Returns the local
/// index of every face (`u32::MAX` for faces that do not emit) and the end of each patch.
fn emissive_patches(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    emissive: &[(usize, usize)],
) -> (Vec<u32>, Vec<u32>) {
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            let p = parent[parent[x as usize] as usize];
            parent[x as usize] = p;
            x = p;
        }
        x
    }
    let mut local = vec![u32::MAX; triangles.len()];
    let mut ends = Vec::new();
    let mut next = 0u32;
    for &(a, b) in emissive {
        let n = b - a;
        let mut parent: Vec<u32> = (0..n as u32).collect();
        // The first face seen at each corner position.
        let mut at: HashMap<[u32; 3], u32> = HashMap::new();
        for (k, t) in triangles[a..b].iter().enumerate() {
            for &i in t {
                let Some(p) = positions.get(i as usize) else { continue };
                let first = *at.entry(p.map(f32::to_bits)).or_insert(k as u32);
                let (x, y) = (find(&mut parent, first), find(&mut parent, k as u32));
                if x != y {
                    parent[x.max(y) as usize] = x.min(y);
                }
            }
        }
        // Patches in order of their first face, faces in order within each.
        let roots: Vec<u32> = (0..n as u32).map(|k| find(&mut parent, k)).collect();
        let mut order: Vec<u32> = (0..n as u32).collect();
        order.sort_by_key(|&k| (roots[k as usize], k));
        for (j, &k) in order.iter().enumerate() {
            local[a + k as usize] = next;
            next += 1;
            if j + 1 == order.len() || roots[order[j + 1] as usize] != roots[k as usize] {
                ends.push(next);
            }
        }
    }
    (local, ends)
}

impl ProxyMesh {
    /// Number of triangles.
    pub fn face_count(&self) -> usize {
        self.triangles.len()
    }

    /// The material index of a face (the scene's; `None` for a primitive without one).
    pub fn face_material(&self, face: u32) -> Option<u32> {
        let f = face as u64;
        let i = self
            .primitives
            .partition_point(|p| p.first_triangle + p.triangle_count <= f);
        self.primitives.get(i).and_then(|p| p.material)
    }

    /// Object-space vertices of a face.
    pub fn face_vertices(&self, face: u32) -> [Vec3; 3] {
        match self.triangles.get(face as usize) {
            Some(t) => t.map(|i| Vec3::from(self.positions[i as usize])),
            None => [Vec3::ZERO; 3],
        }
    }

    fn memory_bytes(&self) -> u64 {
        let b = self.positions.capacity() * 12
            + self.normals.capacity() * 12
            + self.uvs.capacity() * 8
            + self.uvs1.capacity() * 8
            + self.colors.capacity() * 12
            + self.triangles.capacity() * 12
            + self.primitives.capacity() * std::mem::size_of::<Primitive>()
            + self.emissive_local.capacity() * 4
            + self.patch_ends.capacity() * 4
            + self.name.capacity();
        b as u64 + self.blas.as_ref().map_or(0, Blas::memory_bytes)
    }
}

/// One placed mesh.
#[derive(Clone, Debug)]
pub struct Instance {
    /// The node that instances the mesh.
    pub node: u32,
    pub mesh: u32,
    pub to_world: Affine3A,
    pub to_object: Affine3A,
    /// Inverse transpose of the linear part: object normals to world normals (not normalised).
    pub normal_to_world: Mat3A,
    /// World-space bounds.
    pub bounds: (Vec3, Vec3),
    /// Index of the instance's first emissive triangle among [`ProxyScene::lights`].
    emitter_base: u32,
    /// Whether `to_world` is the identity (a mesh in world space, as after a flattening export): its
    /// rays need no transform, and the world ray's node test serves its mesh too.
    identity: bool,
}

/// What a hit looks like: position and normals in world space, and the material.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceHit {
    pub hit: Hit,
    pub position: Vec3,
    /// Unit geometric front normal (the counter-clockwise side).
    pub ng: Vec3,
    /// Unit shading normal (interpolated vertex normals, or `ng`); not turned to any side.
    pub ns: Vec3,
    /// Index into [`ProxyScene::materials`].
    pub material: u32,
}

/// Whether the shadow ray of a light sample was traced, and what it found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Visibility {
    Visible,
    Occluded,
    /// The sample could contribute nothing (back of a one-sided emitter, outside a spot cone, below the
    /// surface), so no shadow ray was traced.
    NotTested,
}

/// One next-event estimate at a surface point. `irradiance` and `radiance` carry the MIS weight, as they
/// enter the renderer's estimate; dividing by `mis` gives the light-sampling estimate alone (for an
/// estimate of the direct light that does not rely on BSDF sampling, such as the outshining test's
/// `L_rest`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DirectSample {
    pub light: LightSample,
    /// `|cos|` between the shading normal and `light.wi`.
    pub cos: f32,
    /// MIS weight against BSDF sampling (power heuristic; 1 for punctual lights).
    pub mis: f32,
    /// The differential irradiance `dE = Le G / pdf * mis` (without visibility or path throughput).
    pub irradiance: Vec3,
    /// BSDF value for `(wo, light.wi)`.
    pub f: Vec3,
    /// `f * irradiance`: the radiance this estimate sends back towards `wo` if the light is visible.
    pub radiance: Vec3,
    pub visibility: Visibility,
    /// With [`ShadowTest::Blockers`], the three nearest faces from the light sample towards the point
    /// (none: visible), found by the ray that tested visibility.
    pub blockers: Option<[Option<Hit>; 3]>,
}

/// How a next-event estimate traces its shadow ray.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ShadowTest {
    /// From the point, stopping at any hit: all the estimate needs.
    Any,
    /// From the light sample, keeping the three nearest faces ([`DirectSample::blockers`]): importance
    /// gathering judges an occluded estimate by its occluder's front and back and by what lies behind
    /// them (ALGORITHM.md section 3.4), and one traversal finds those and the visibility together instead
    /// of three rays after one another.
    Blockers,
}

/// What textures the tracer may hold: the image height their footprint is judged at, and the bytes they
/// may take.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TextureView {
    pub height: u32,
    pub budget: u64,
}

/// One image as the tracer keeps it.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct TextureLevel {
    pub image: u32,
    pub full: (u32, u32),
    pub kept: (u32, u32),
    pub bytes: u64,
}

/// The textures the tracer decoded, and what it could not.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct TextureReport {
    pub images: Vec<TextureLevel>,
    pub bytes: u64,
    pub notes: Vec<String>,
}

impl TextureReport {
    /// One line for a report, or none without textures.
    pub fn line(&self) -> Option<String> {
        if self.images.is_empty() {
            return None;
        }
        let full: u64 = self.images.iter().map(|i| i.full.0 as u64 * i.full.1 as u64 * 4).sum();
        Some(format!(
            "textures: {} images traced in {} ({} at full resolution)",
            self.images.len(),
            crate::util::human_bytes(self.bytes),
            crate::util::human_bytes(full)
        ))
    }
}

/// A mesh the tracer left out, or some of whose instances it left out, and why. A mesh left out has no
/// geometry in the proxy ([`ProxyScene::mesh`] is `None`), so the importance stage writes nothing for it;
/// the rest of the scene is traced without it.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct SkippedMesh {
    /// The scene's mesh index.
    pub mesh: u32,
    pub name: String,
    /// `true` when the mesh is not traced at all; `false` when only some of its instances are left out.
    pub whole: bool,
    pub reason: String,
}

/// The proxy scene.
pub struct ProxyScene {
    meshes: Vec<Option<ProxyMesh>>,
    instances: Vec<Instance>,
    /// The flat BVH: the triangles of every instance of a mesh placed once, in world space (see
    /// [`super::accel`]).
    flat: Blas,
    /// The BVH over the other instances, whose leaves name them through `tlas_instances`.
    tlas: Tlas,
    tlas_instances: Vec<u32>,
    /// The scene's materials, then the default for primitives without one.
    materials: Vec<Material>,
    /// Their texture maps and coverage, in the same order.
    maps: Vec<MaterialMaps>,
    /// Decoded images, by the scene's image index (`None`: not read, or not decodable).
    textures: Vec<Option<Texture>>,
    /// What the tracer could not apply of the materials' textures.
    texture_notes: Vec<String>,
    /// Whether any material has an emissive texture (next-event estimation then reads it).
    emissive_maps: bool,
    lights: Vec<Light>,
    light_sampler: LightSampler,
    /// The area lights: runs of `lights`, one per connected patch of an emissive primitive instance.
    patches: Vec<LightPatch>,
    /// The environment map, and the index in `lights` of its first cluster (the clusters are the last
    /// lights).
    environment: Option<(std::sync::Arc<super::Environment>, u32)>,
    /// Every camera of the scene graph, in node order, with its name (the camera's, else its node's).
    cameras: Vec<(String, Camera)>,
    bounds: (Vec3, Vec3),
    skipped: Vec<SkippedMesh>,
    /// Bytes the tracer may take beyond the scene for what speeds it up and changes no result (the camera
    /// passes' lists, [`super::primary`]).
    scratch_budget: u64,
    /// This scene's own number among those made by the process ([`FaceMemo`] holds it).
    id: u64,
}

/// The next [`ProxyScene::id`]; 0 is no scene's.
static SCENE_IDS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);

/// What [`ProxyScene::shade`] finds of a face that does not depend on where in it a ray hits, kept from one
/// hit to the next: a pixel's paths, and its neighbours', mostly meet the same face first. Valid for the
/// scene that filled it (its faces, normals and materials do not change once it is made).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FaceMemo {
    /// The scene's id (0: empty) and the face, `instance << 32 | face`.
    scene: u64,
    key: u64,
    /// Object-space corners and vertex normals (`None`: the mesh has none).
    corners: [Vec3; 3],
    normals: Option<[Vec3; 3]>,
    /// The world-space unit geometric normal.
    ng: Vec3,
    material: u32,
    /// Whether [`ProxyScene::material_at`] gives the material itself (no textures, no vertex colours).
    plain: bool,
    /// Whether the face's material has a normal map (then [`ProxyScene::surface`] shades it).
    normal_map: bool,
}

/// [`ProxyScene::scratch_budget`] unless set: room for the lists of a 1600x1200 image at a few triangles a
/// pixel (the demo's 800x600 take 3.6 MB).
pub const DEFAULT_SCRATCH_BUDGET: u64 = 64 << 20;

/// Offset a point leaving a surface so that a ray from it does not hit that surface again (Wächter and
/// Binder 2019). `n` is the geometric normal; the offset goes to the side of `dir`.
pub fn offset_origin(p: Vec3, n: Vec3, dir: Vec3) -> Vec3 {
    const ORIGIN: f32 = 1.0 / 32.0;
    const FLOAT_SCALE: f32 = 1.0 / 65536.0;
    const INT_SCALE: f32 = 256.0;
    let n = if n.dot(dir) < 0.0 { -n } else { n };
    let of = |p: f32, n: f32| -> f32 {
        if p.abs() < ORIGIN {
            return p + FLOAT_SCALE * n;
        }
        let oi = (INT_SCALE * n) as i32;
        let bits = p.to_bits() as i32;
        let moved = if p < 0.0 {
            bits.wrapping_sub(oi)
        } else {
            bits.wrapping_add(oi)
        };
        let q = f32::from_bits(moved as u32);
        if q.is_finite() {
            q
        } else {
            p
        }
    };
    Vec3::new(of(p.x, n.x), of(p.y, n.y), of(p.z, n.z))
}

/// What an instance left out does, for messages.
const BEYOND: &str = "overflows f32 in its transform or reaches beyond ±";

/// Why [`MAX_COORDINATE`] is a limit, for messages.
const RANGE: &str = ", the largest coordinate the tracer's f32 arithmetic takes";

fn check_mesh(name: &str, d: &MeshData, n_materials: usize) -> Result<()> {
    let nv = d.positions.len();
    if !d.normals.is_empty() && d.normals.len() != nv {
        return Err(Error::mesh(
            name,
            format!("{} normals for {nv} vertices", d.normals.len()),
        ));
    }
    if !d.uvs.is_empty() && d.uvs.len() != nv {
        return Err(Error::mesh(
            name,
            format!("{} texture coordinates for {nv} vertices", d.uvs.len()),
        ));
    }
    if !d.uvs1.is_empty() && d.uvs1.len() != nv {
        return Err(Error::mesh(
            name,
            format!("{} second texture coordinates for {nv} vertices", d.uvs1.len()),
        ));
    }
    if !d.colors.is_empty() && d.colors.len() != nv {
        return Err(Error::mesh(
            name,
            format!("{} vertex colours for {nv} vertices", d.colors.len()),
        ));
    }
    if let Some(p) = d.positions.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(Error::mesh(name, format!("vertex {p} has a non-finite position")));
    }
    if let Some(i) = d
        .positions
        .iter()
        .position(|p| !p.iter().all(|c| c.abs() <= MAX_COORDINATE))
    {
        let [x, y, z] = d.positions[i];
        return Err(Error::mesh(
            name,
            format!("vertex {i} at ({x:e}, {y:e}, {z:e}) lies beyond ±{MAX_COORDINATE:e}{RANGE}"),
        ));
    }
    if let Some(t) = d.triangles.iter().position(|t| t.iter().any(|&i| i as usize >= nv)) {
        return Err(Error::mesh(name, format!("triangle {t} names a vertex past {nv}")));
    }
    let mut end = 0u64;
    for p in &d.primitives {
        if p.first_triangle != end {
            return Err(Error::mesh(name, "primitive ranges do not tile the triangles"));
        }
        if p.material.is_some_and(|m| m as usize >= n_materials) {
            return Err(Error::mesh(name, format!("material {:?} does not exist", p.material)));
        }
        end = p.first_triangle.saturating_add(p.triangle_count);
    }
    if !d.primitives.is_empty() && end != d.triangles.len() as u64 {
        return Err(Error::mesh(name, "primitive ranges do not cover the triangles"));
    }
    Ok(())
}

/// Prepare a mesh for tracing; `placed_once` when the scene has one instance of it, whose triangles then go
/// into the flat BVH (unless a coverage test needs the mesh: see [`super::accel`]).
fn build_mesh(
    mesh: u32,
    mut d: MeshData,
    materials: &[Material],
    maps: &[MaterialMaps],
    placed_once: bool,
) -> Result<ProxyMesh> {
    let name = std::mem::take(&mut d.name);
    check_mesh(&name, &d, materials.len() - 1)?;
    if d.primitives.is_empty() {
        d.primitives.push(Primitive {
            material: None,
            first_triangle: 0,
            triangle_count: d.triangles.len() as u64,
        });
    }
    let default = materials.len() - 1;
    let maps_of = |p: &Primitive| maps.get(p.material.map_or(default, |m| m as usize));
    if !d.primitives.iter().any(|p| maps_of(p).is_some_and(|m| m.uses_set(0))) {
        d.uvs = Vec::new();
    }
    if !d.primitives.iter().any(|p| maps_of(p).is_some_and(|m| m.uses_set(1))) {
        d.uvs1 = Vec::new();
    }
    let cutout = d.primitives.iter().any(|p| maps_of(p).is_some_and(|m| m.is_cutout()));
    let mut lo = Vec3::splat(f32::INFINITY);
    let mut hi = Vec3::splat(f32::NEG_INFINITY);
    for p in &d.positions {
        lo = lo.min(Vec3::from(*p));
        hi = hi.max(Vec3::from(*p));
    }
    let blas = if placed_once && !cutout {
        Blas::check(&d.positions, &d.triangles).map_err(|msg| Error::mesh(&name, msg))?;
        None
    } else {
        Some(Blas::build(&d.positions, &d.triangles).map_err(|msg| Error::mesh(&name, msg))?)
    };
    let default = (materials.len() - 1) as u32;
    let mut emissive_local = Vec::new();
    let mut patch_ends = Vec::new();
    let emissive: Vec<(usize, usize)> = d
        .primitives
        .iter()
        .filter(|p| materials[p.material.unwrap_or(default) as usize].is_emissive())
        .map(|p| {
            let a = (p.first_triangle as usize).min(d.triangles.len());
            (
                a,
                ((p.first_triangle + p.triangle_count) as usize).clamp(a, d.triangles.len()),
            )
        })
        .collect();
    if !emissive.is_empty() {
        (emissive_local, patch_ends) = emissive_patches(&d.positions, &d.triangles, &emissive);
    }
    let emissive_count = patch_ends.last().copied().unwrap_or(0);
    Ok(ProxyMesh {
        mesh,
        name,
        positions: d.positions,
        normals: d.normals,
        uvs: d.uvs,
        uvs1: d.uvs1,
        colors: d.colors,
        triangles: d.triangles,
        primitives: d.primitives,
        cutout,
        bounds: if lo.cmple(hi).all() {
            (lo, hi)
        } else {
            (Vec3::ZERO, Vec3::ZERO)
        },
        blas,
        emissive_local,
        emissive_count,
        patch_ends,
    })
}

/// The meshes built, and those that could not be.
fn split_skipped(all: Vec<std::result::Result<ProxyMesh, SkippedMesh>>) -> (Vec<ProxyMesh>, Vec<SkippedMesh>) {
    let mut built = Vec::with_capacity(all.len());
    let mut skipped = Vec::new();
    for r in all {
        match r {
            Ok(m) => built.push(m),
            Err(s) => skipped.push(s),
        }
    }
    (built, skipped)
}

fn transform_bounds(m: &Affine3A, (lo, hi): (Vec3, Vec3)) -> (Vec3, Vec3) {
    let mut a = Vec3::splat(f32::INFINITY);
    let mut b = Vec3::splat(f32::NEG_INFINITY);
    for i in 0..8 {
        let c = Vec3::new(
            if i & 1 == 0 { lo.x } else { hi.x },
            if i & 2 == 0 { lo.y } else { hi.y },
            if i & 4 == 0 { lo.z } else { hi.z },
        );
        let w = m.transform_point3(c);
        a = a.min(w);
        b = b.max(w);
    }
    (a, b)
}

impl ProxyScene {
    /// Load the proxy from a store generation (the latest when `None`): every mesh with geometry in that
    /// generation, read and given its BVH in parallel.
    pub fn load(store: &Store, generation: Option<u32>) -> Result<ProxyScene> {
        let g = store.generation(generation)?;
        let scene = store.scene();
        let (materials, maps, notes) = Self::materials_of(scene);
        let once = placed_once(scene);
        let loaded: Vec<std::result::Result<ProxyMesh, SkippedMesh>> = g
            .meshes
            .par_iter()
            .filter(|e| e.geometry.is_some() && (e.mesh as usize) < scene.meshes.len())
            .map(|e| {
                let skip = |reason: String| SkippedMesh {
                    mesh: e.mesh,
                    name: scene.meshes[e.mesh as usize].name.clone(),
                    whole: true,
                    reason,
                };
                let read = || -> Result<(MeshData, std::path::PathBuf)> {
                    let r = store.mesh_reader(e)?;
                    let default = maps.len() - 1;
                    let reads = |set: u8| {
                        r.meta().primitives.iter().any(|p| {
                            maps.get(p.material.map_or(default, |m| m as usize))
                                .is_some_and(|m| m.uses_set(set))
                        })
                    };
                    let mut uvs = Vec::new();
                    if reads(0) {
                        r.for_each_uv_chunk_as(crate::store::UvOrigin::TopLeft, |_, c| {
                            uvs.extend_from_slice(c);
                            Ok(())
                        })?;
                    }
                    // COLOR_0 and TEXCOORD_1 live with the originals; gathered through the proxy's sources.
                    let colors = crate::export::colours(store, e.mesh, &r)?.unwrap_or_default();
                    let uvs1 = if reads(1) {
                        crate::export::attribute_floats::<2>(store, e.mesh, &r, "TEXCOORD_1", false)?
                            .unwrap_or_default()
                    } else {
                        Vec::new()
                    };
                    let d = MeshData {
                        uvs,
                        uvs1,
                        colors,
                        name: r.meta().name.clone(),
                        positions: r.positions()?,
                        normals: r.normals()?,
                        triangles: r.triangles()?,
                        primitives: r.meta().primitives.clone(),
                    };
                    Ok((d, r.path().to_path_buf()))
                };
                let (d, path) = read().map_err(|err| skip(err.to_string()))?;
                build_mesh(e.mesh, d, &materials, &maps, once[e.mesh as usize]).map_err(|err| {
                    skip(match err {
                        Error::Input(crate::error::InputError::Mesh { msg, .. }) => {
                            format!("{msg} ({})", path.display())
                        }
                        other => other.to_string(),
                    })
                })
            })
            .collect();
        let (built, skipped) = split_skipped(loaded);
        Self::assemble(scene, (materials, maps, notes), built, skipped)
    }

    /// Build the proxy from geometry in memory: `(scene mesh index, data)` pairs; meshes not given have no
    /// geometry (their instances are left out).
    pub fn from_meshes(scene: &Scene, meshes: Vec<(u32, MeshData)>) -> Result<ProxyScene> {
        scene.validate().map_err(Error::state)?;
        let (materials, maps, notes) = Self::materials_of(scene);
        if let Some((i, d)) = meshes.iter().find(|(i, _)| *i as usize >= scene.meshes.len()) {
            return Err(Error::mesh(&d.name, format!("mesh index {i} is not in the scene")));
        }
        let once = placed_once(scene);
        let built: Vec<std::result::Result<ProxyMesh, SkippedMesh>> = meshes
            .into_par_iter()
            .map(|(i, d)| {
                let name = d.name.clone();
                build_mesh(i, d, &materials, &maps, once[i as usize]).map_err(|err| SkippedMesh {
                    mesh: i,
                    name,
                    whole: true,
                    reason: match err {
                        Error::Input(crate::error::InputError::Mesh { msg, .. }) => msg,
                        other => other.to_string(),
                    },
                })
            })
            .collect();
        let (built, skipped) = split_skipped(built);
        Self::assemble(scene, (materials, maps, notes), built, skipped)
    }

    /// The materials for shading, their maps (each list ending with the default material's) and what of the
    /// maps the tracer cannot apply.
    fn materials_of(scene: &Scene) -> (Vec<Material>, Vec<MaterialMaps>, Vec<String>) {
        let mut m: Vec<Material> = scene.materials.iter().map(Material::from_scene).collect();
        m.push(Material::default_diffuse());
        let mut notes = Vec::new();
        let mut maps: Vec<MaterialMaps> = scene
            .materials
            .iter()
            .enumerate()
            .map(|(i, mat)| MaterialMaps::from_scene(scene, i, mat, &mut notes))
            .collect();
        maps.push(MaterialMaps::default());
        (m, maps, notes)
    }

    fn assemble(
        scene: &Scene,
        (materials, maps, texture_notes): (Vec<Material>, Vec<MaterialMaps>, Vec<String>),
        built: Vec<ProxyMesh>,
        mut skipped: Vec<SkippedMesh>,
    ) -> Result<ProxyScene> {
        let mut meshes: Vec<Option<ProxyMesh>> = (0..scene.meshes.len()).map(|_| None).collect();
        let mut given = vec![false; scene.meshes.len()];
        for i in built.iter().map(|m| m.mesh).chain(skipped.iter().map(|s| s.mesh)) {
            if std::mem::replace(&mut given[i as usize], true) {
                let name = scene.meshes[i as usize].name.as_str();
                return Err(Error::mesh(name, format!("mesh index {i} given twice")));
            }
        }
        for m in built {
            let i = m.mesh as usize;
            meshes[i] = Some(m);
        }
        // Per mesh: instances placed, and those left out for a transform that overflows or for lying beyond
        // the tracer's range.
        let mut placed = vec![0u32; meshes.len()];
        let mut too_far = vec![0u32; meshes.len()];
        let mut instances = Vec::new();
        for (node, mesh, world) in scene.mesh_instances() {
            let Some(Some(pm)) = meshes.get(mesh as usize) else {
                continue;
            };
            if pm.triangles.is_empty() {
                continue;
            }
            let to_world = Affine3A::from_mat4(world);
            let det = to_world.matrix3.determinant();
            if !det.is_finite() || !to_world.translation.is_finite() || !to_world.matrix3.is_finite() {
                too_far[mesh as usize] += 1;
                continue;
            }
            if det.abs() < 1e-30 {
                // Collapsed to a plane or less: nothing to trace.
                continue;
            }
            let to_object = to_world.inverse();
            let normal_to_world = to_world.matrix3.inverse().transpose();
            let bounds = transform_bounds(&to_world, pm.bounds);
            if !to_object.matrix3.is_finite() {
                too_far[mesh as usize] += 1;
                continue;
            }
            let within = |v: Vec3| v.abs().cmple(Vec3::splat(MAX_COORDINATE)).all();
            if !within(bounds.0) || !within(bounds.1) {
                too_far[mesh as usize] += 1;
                continue;
            }
            placed[mesh as usize] += 1;
            instances.push(Instance {
                node,
                mesh,
                to_world,
                to_object,
                normal_to_world,
                bounds,
                emitter_base: 0,
                identity: to_world == Affine3A::IDENTITY,
            });
        }
        for (i, (&n, &far)) in placed.iter().zip(&too_far).enumerate() {
            if far == 0 {
                continue;
            }
            let whole = n == 0;
            let Some(pm) = meshes[i].as_ref() else {
                continue;
            };
            skipped.push(SkippedMesh {
                mesh: i as u32,
                name: pm.name.clone(),
                whole,
                reason: match (whole, far) {
                    (true, 1) => format!("its instance {BEYOND}{MAX_COORDINATE:e} in world space{RANGE}"),
                    (true, _) => format!("all {far} of its instances {BEYOND}{MAX_COORDINATE:e} in world space{RANGE}"),
                    (false, _) => format!(
                        "{far} of its {} instances {BEYOND}{MAX_COORDINATE:e} in world space{RANGE}; those are \
                         not traced",
                        far + n
                    ),
                },
            });
            if whole {
                // Not traced at all: no importance either.
                meshes[i] = None;
            }
        }
        skipped.sort_by_key(|s| s.mesh);
        let flat = flat_bvh(&meshes, &instances)?;
        let tlas_instances: Vec<u32> = (0..instances.len() as u32)
            .filter(|&ii| {
                let inst = &instances[ii as usize];
                meshes[inst.mesh as usize].as_ref().is_some_and(|m| m.blas.is_some())
            })
            .collect();
        let tlas = Tlas::build(
            &tlas_instances
                .iter()
                .map(|&ii| instances[ii as usize].bounds)
                .collect::<Vec<_>>(),
        )
        .ok_or_else(|| {
            Error::internal(format!(
                "the BVH over {} instances is too deep to traverse",
                tlas_instances.len()
            ))
        })?;
        let mut bounds = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
        for i in &instances {
            bounds.0 = bounds.0.min(i.bounds.0);
            bounds.1 = bounds.1.max(i.bounds.1);
        }
        if instances.is_empty() {
            bounds = (Vec3::ZERO, Vec3::ZERO);
        }
        let radius = (0.5 * (bounds.1 - bounds.0).length()).max(1e-6);

        let mut lights = Vec::new();
        let mut patches = Vec::new();
        let mut cameras = Vec::new();
        scene.walk(|n, world| {
            let node = &scene.nodes[n as usize];
            if let Some(l) = node.light.and_then(|l| scene.lights.get(l as usize)) {
                if let Some(kind) = punctual(l, world) {
                    let power = power_of(&kind, radius);
                    lights.push(Light {
                        kind,
                        node: Some(n),
                        power,
                    });
                }
            }
            if let Some(c) = node.camera.and_then(|c| scene.cameras.get(c as usize)) {
                if let Some(cam) = Camera::from_node(world, &c.projection, Some(n)) {
                    let name = c
                        .name
                        .clone()
                        .or_else(|| node.name.clone())
                        .unwrap_or_else(|| format!("node {n}"));
                    cameras.push((name, cam));
                }
            }
        });
        let default = (materials.len() - 1) as u32;
        for (ii, inst) in instances.iter_mut().enumerate() {
            let Some(Some(pm)) = meshes.get(inst.mesh as usize) else {
                continue;
            };
            inst.emitter_base = lights.len() as u32;
            if pm.emissive_count == 0 {
                continue;
            }
            let flip = inst.to_world.matrix3.determinant() < 0.0;
            // The faces in their local order (patch by patch), so that each patch is a run of lights.
            let mut faces = vec![u32::MAX; pm.emissive_count as usize];
            for (f, &local) in pm.emissive_local.iter().enumerate() {
                if let Some(slot) = faces.get_mut(local as usize) {
                    *slot = f as u32;
                }
            }
            let mut start = 0u32;
            for &end in &pm.patch_ends {
                let first = lights.len() as u32;
                let patch = patches.len() as u32;
                let world = |f: u32| pm.face_vertices(f).map(|p| inst.to_world.transform_point3(p));
                let members = &faces[start as usize..end as usize];
                for &f in members {
                    let m = &materials[pm.face_material(f).unwrap_or(default) as usize];
                    let v = world(f);
                    let c = (v[1] - v[0]).cross(v[2] - v[0]);
                    let len = c.length();
                    let area = 0.5 * len;
                    let normal = if len > 0.0 && len.is_finite() {
                        if flip {
                            -c / len
                        } else {
                            c / len
                        }
                    } else {
                        Vec3::Z
                    };
                    let kind = LightKind::Triangle {
                        instance: ii as u32,
                        face: f,
                        patch,
                        vertices: v,
                        normal,
                        area: if area.is_finite() { area } else { 0.0 },
                        radiance: m.emission,
                        two_sided: m.double_sided,
                    };
                    let power = power_of(&kind, radius);
                    lights.push(Light {
                        kind,
                        node: None,
                        power,
                    });
                }
                let (area, covariance) = patch_covariance(members.iter().map(|&f| world(f)));
                patches.push(LightPatch {
                    instance: ii as u32,
                    first,
                    end: lights.len() as u32,
                    area,
                    covariance,
                });
                start = end;
            }
        }
        let light_sampler = LightSampler::new(&lights);
        let emissive_maps = maps.iter().any(|m| m.emissive.is_some());
        Ok(ProxyScene {
            id: SCENE_IDS.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
            meshes,
            instances,
            flat,
            tlas,
            tlas_instances,
            materials,
            maps,
            emissive_maps,
            textures: vec![None; scene.images.len()],
            texture_notes,
            lights,
            light_sampler,
            patches,
            environment: None,
            cameras,
            bounds,
            skipped,
            scratch_budget: DEFAULT_SCRATCH_BUDGET,
        })
    }

    /// Light the scene with an environment map (replacing any before): each of its clusters becomes a
    /// light, picked for next-event estimation by its power `pi R^2 sum lum(L) dw` like a directional
    /// light's, and rays that leave the scene see the map.
    pub fn set_environment(&mut self, env: super::Environment) {
        if let Some((_, first)) = self.environment.take() {
            self.lights.truncate(first as usize);
        }
        let first = self.lights.len() as u32;
        let radius = 0.5 * (self.bounds.1 - self.bounds.0).length().max(1e-3);
        for (k, c) in env.clusters.iter().enumerate() {
            let kind = LightKind::Environment {
                cluster: k as u32,
                power: c.power as f32,
            };
            let power = power_of(&kind, radius);
            self.lights.push(Light {
                kind,
                node: None,
                power,
            });
        }
        self.light_sampler = LightSampler::new(&self.lights);
        self.environment = Some((std::sync::Arc::new(env), first));
    }

    /// The environment map, if the scene has one.
    pub fn environment(&self) -> Option<&super::Environment> {
        self.environment.as_ref().map(|(e, _)| &**e)
    }

    /// The radiance a ray leaving the scene along unit `d` sees, and the density with which next-event
    /// estimation samples that direction (both zero without a map).
    pub fn environment_radiance(&self, d: Vec3) -> (Vec3, f32) {
        let Some((env, first)) = &self.environment else {
            return (Vec3::ZERO, 0.0);
        };
        let pmf = self.light_sampler.pmf(first + env.cluster_of(d), None);
        (env.eval(d), pmf * env.pdf_in_cluster(d))
    }

    /// Decode the images the materials' maps read from the store's scene data, each at the level its
    /// screen footprint at `view.height` pixels needs ([`super::texture::level_for`]), keeping all of them
    /// within `view.budget` bytes (coarser levels for the largest first) and decoding one at a time. An
    /// image that cannot be decoded is traced with its material's factors and said so
    /// ([`ProxyScene::defaults_used`]).
    pub fn load_textures(&mut self, store: &Store, view: TextureView) -> Result<TextureReport> {
        let used = self.images_used();
        if used.is_empty() {
            return Ok(TextureReport::default());
        }
        let scene = store.scene();
        /// An image to decode: its level and what decoding it costs.
        struct Planned {
            image: u32,
            enc: Encoding,
            full: (u32, u32),
            level: u32,
            blob: u32,
            cost: u64,
        }
        impl Planned {
            fn size(&self) -> (u32, u32) {
                super::texture::level_size(self.full, self.level)
            }
            fn kept_bytes(&self) -> u64 {
                let (w, h) = self.size();
                w as u64 * h as u64 * 4
            }
        }
        let mut plan: Vec<Planned> = Vec::new();
        let mut notes = Vec::new();
        let image_name = |i: u32| {
            let im = scene.images.get(i as usize);
            match im.and_then(|im| im.name.clone().or_else(|| im.uri.clone())) {
                Some(n) => format!("image {i} ({n})"),
                None => format!("image {i}"),
            }
        };
        let pixel_area = self.pixel_area(view.height);
        let data = store.data()?;
        for (image, enc, footprint) in used {
            let blob = scene.images.get(image as usize).and_then(|im| im.blob);
            let (Some(blob), Some(data)) = (blob, data.as_ref()) else {
                notes.push(format!(
                    "{}: its bytes are not in the store, so importance sees the material's factors alone",
                    image_name(image)
                ));
                continue;
            };
            // The header only: an image is read whole when it is decoded, one at a time.
            let head = data.read_prefix(blob, 1 << 20)?;
            let Some((full, cost)) = super::texture::header(&head) else {
                notes.push(format!(
                    "{}: not a PNG, JPEG or WebP image the tracer decodes, so importance sees the material's \
                     factors alone",
                    image_name(image)
                ));
                continue;
            };
            let texels_per_pixel = footprint * full.0 as f64 * full.1 as f64 * pixel_area;
            plan.push(Planned {
                image,
                enc,
                full,
                level: super::texture::level_for(full, texels_per_pixel),
                blob,
                cost,
            });
        }
        let Some(data) = data else {
            // Without a scene data file nothing was planned, and every image has its note.
            self.texture_notes.extend(notes.iter().cloned());
            return Ok(TextureReport {
                notes,
                ..Default::default()
            });
        };
        // Keep the kept levels within half the budget (the other half is for decoding one image).
        let kept = |plan: &[Planned]| -> u64 { plan.iter().map(Planned::kept_bytes).sum() };
        while kept(&plan) > view.budget / 2 {
            let Some(big) = plan
                .iter_mut()
                .filter(|p| p.size().0.max(p.size().1) > 1)
                .max_by_key(|p| p.kept_bytes())
            else {
                break;
            };
            big.level += 1;
        }
        let mut report = TextureReport::default();
        // Decoding one image at a time may use what the kept levels leave.
        let limit = view.budget.saturating_sub(kept(&plan)).max(1 << 20);
        for p in plan {
            let need = data.len(p.blob).saturating_add(p.cost);
            let decoded = if need > limit {
                Err(format!(
                    "decoding it takes about {}, more than the {} the memory limit leaves for textures",
                    crate::util::human_bytes(need),
                    crate::util::human_bytes(limit)
                ))
            } else {
                let bytes = data.read(p.blob)?;
                let full = super::texture::decode_full(&bytes, limit.saturating_sub(bytes.len() as u64));
                // The file's bytes go before the pyramid is built.
                drop(bytes);
                full.map(|t| t.reduce_to(p.level, p.enc))
            };
            match decoded {
                Ok(t) => {
                    report.images.push(TextureLevel {
                        image: p.image,
                        full: p.full,
                        kept: (t.width(), t.height()),
                        bytes: t.memory_bytes(),
                    });
                    report.bytes += t.memory_bytes();
                    if let Some(slot) = self.textures.get_mut(p.image as usize) {
                        *slot = Some(t);
                    }
                }
                Err(e) => notes.push(format!(
                    "{} ({} x {}): {e}; importance sees the material's factors alone",
                    image_name(p.image),
                    p.full.0,
                    p.full.1
                )),
            }
        }
        report.notes = notes.clone();
        self.texture_notes.extend(notes);
        Ok(report)
    }

    /// Give image `image` its decoded texture (for scenes built in memory).
    pub fn set_texture(&mut self, image: u32, texture: Texture) {
        if let Some(slot) = self.textures.get_mut(image as usize) {
            *slot = Some(texture);
        }
    }

    /// Bytes the decoded textures hold.
    pub fn texture_bytes(&self) -> u64 {
        self.textures.iter().flatten().map(|t| t.memory_bytes()).sum()
    }

    /// The cameras a texture's footprint is judged from: the scene's, or the framing one without any.
    fn footprint_cameras(&self) -> Vec<Camera> {
        if self.cameras.is_empty() {
            vec![self.camera(4.0 / 3.0)]
        } else {
            self.cameras.iter().map(|c| c.1).collect()
        }
    }

    /// The world area of one pixel at unit distance (perspective) or everywhere (orthographic), for the
    /// scene's cameras at `height` pixels: the smallest of them.
    fn pixel_area(&self, height: u32) -> f64 {
        let h = height.max(1) as f64;
        let cams = self.footprint_cameras();
        cams.iter()
            .map(|c| match c.projection {
                super::camera::CameraProjection::Perspective { yfov } => {
                    let s = 2.0 * (0.5 * yfov as f64).tan() / h;
                    s * s
                }
                super::camera::CameraProjection::Orthographic { ymag, .. } => {
                    let s = 2.0 * ymag as f64 / h;
                    s * s
                }
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// Every image a map reads, with how it is read (sRGB if any map reads it as colour) and its smallest
    /// footprint: (texture-coordinate area) / (world area) times the squared distance to the nearest
    /// camera, over every instance that uses it. Times the image's texel count and the pixel area at unit
    /// distance this is texels per pixel where the image is magnified most. The area ratio is the mesh's
    /// mean (total texture area over total world area), so a sliver in texture space does not decide it;
    /// the distance is to the instance's bounds, so a camera inside them keeps the image whole.
    /// Orthographic cameras count as distance 1. Images only on meshes the proxy does not place, or
    /// without texture coordinates, are not listed: nothing samples them.
    fn images_used(&self) -> Vec<(u32, Encoding, f64)> {
        let mut used: std::collections::BTreeMap<u32, (Encoding, f64)> = Default::default();
        let cams = self.footprint_cameras();
        // Per mesh and image, (uv area x transform) / object area over its triangles.
        let default = self.maps.len() - 1;
        let mut per_mesh: Vec<Vec<(u32, Encoding, f64)>> = Vec::with_capacity(self.meshes.len());
        for m in &self.meshes {
            let mut v: Vec<(u32, Encoding, f64)> = Vec::new();
            if let Some(m) = m.as_ref() {
                for p in &m.primitives {
                    let maps = &self.maps[p.material.map_or(default, |x| (x as usize).min(default))];
                    for (map, enc) in maps.images() {
                        let (mut uv_sum, mut area_sum) = (0.0f64, 0.0f64);
                        let (a, b) = (
                            p.first_triangle as usize,
                            (p.first_triangle + p.triangle_count) as usize,
                        );
                        for f in a..b.min(m.triangles.len()) {
                            let [p0, p1, p2] = m.face_vertices(f as u32);
                            let area = (p1 - p0).cross(p2 - p0).length() as f64;
                            let Some([t0, t1, t2]) = tri_uvs(m, map.set, f as u32) else {
                                continue;
                            };
                            let uv_area = (t1 - t0).perp_dot(t2 - t0).abs() as f64 * map.transform.area_scale() as f64;
                            if area.is_finite() && uv_area.is_finite() {
                                uv_sum += uv_area;
                                area_sum += area;
                            }
                        }
                        if area_sum > 0.0 {
                            v.push((map.image, enc, uv_sum / area_sum));
                        }
                    }
                }
            }
            per_mesh.push(v);
        }
        for inst in &self.instances {
            let Some(v) = per_mesh.get(inst.mesh as usize) else {
                continue;
            };
            if v.is_empty() {
                continue;
            }
            let scale = (inst.to_world.matrix3.determinant().abs() as f64)
                .powf(2.0 / 3.0)
                .max(1e-30);
            let d2 = cams
                .iter()
                .map(|c| match c.projection {
                    super::camera::CameraProjection::Perspective { .. } => {
                        let q = c.position.clamp(inst.bounds.0, inst.bounds.1);
                        (q - c.position).length_squared() as f64
                    }
                    super::camera::CameraProjection::Orthographic { .. } => 1.0,
                })
                .fold(f64::INFINITY, f64::min);
            for &(image, enc, dens) in v {
                let footprint = dens / scale * d2;
                let e = used.entry(image).or_insert((enc, f64::INFINITY));
                if enc == Encoding::Srgb {
                    e.0 = Encoding::Srgb;
                }
                e.1 = e.1.min(footprint);
            }
        }
        used.into_iter().map(|(i, (e, d))| (i, e, d)).collect()
    }

    /// The meshes the tracer left out (or some of whose instances it left out), by mesh index, with why.
    pub fn skipped(&self) -> &[SkippedMesh] {
        &self.skipped
    }

    /// A mesh by the scene's mesh index (`None` if it has no geometry in the proxy).
    pub fn mesh(&self, mesh: u32) -> Option<&ProxyMesh> {
        self.meshes.get(mesh as usize).and_then(|m| m.as_ref())
    }

    /// All meshes, indexed by the scene's mesh index.
    pub fn meshes(&self) -> &[Option<ProxyMesh>] {
        &self.meshes
    }

    /// The instances; [`Hit::instance`] indexes this.
    pub fn instances(&self) -> &[Instance] {
        &self.instances
    }

    /// Materials: the scene's, then the default one.
    pub fn materials(&self) -> &[Material] {
        &self.materials
    }

    /// Every light: punctual lights first, then each instance's emissive triangles.
    pub fn lights(&self) -> &[Light] {
        &self.lights
    }

    /// The area lights (connected patches of emissive triangles).
    pub fn light_patches(&self) -> &[LightPatch] {
        &self.patches
    }

    /// The lights one light belongs with, `(first, end)`: its patch's triangles for an emissive
    /// triangle, itself for a punctual light.
    pub fn light_group(&self, light: u32) -> (u32, u32) {
        match self.lights.get(light as usize).map(|l| &l.kind) {
            Some(LightKind::Triangle { patch, .. }) => self
                .patches
                .get(*patch as usize)
                .map_or((light, light + 1), |p| (p.first, p.end)),
            _ => (light, light + 1),
        }
    }

    /// The instance an emissive light is on (`None` for punctual lights).
    pub fn light_instance(&self, light: u32) -> Option<u32> {
        match self.lights.get(light as usize).map(|l| &l.kind) {
            Some(LightKind::Triangle { instance, .. }) => Some(*instance),
            _ => None,
        }
    }

    /// The light selection distribution.
    pub fn light_sampler(&self) -> &LightSampler {
        &self.light_sampler
    }

    /// World bounds of all instances.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        self.bounds
    }

    /// The scene's first camera, if it has one.
    pub fn scene_camera(&self) -> Option<Camera> {
        self.cameras.first().map(|c| c.1)
    }

    /// Every camera of the scene, in node order, with its name.
    pub fn cameras(&self) -> &[(String, Camera)] {
        &self.cameras
    }

    /// The scene's camera, or one framing the bounds for an image of `aspect` (width / height).
    pub fn camera(&self, aspect: f32) -> Camera {
        self.scene_camera()
            .unwrap_or_else(|| Camera::framing(self.bounds.0, self.bounds.1, aspect))
    }

    /// The cameras `names` pick (`--camera`): each a camera's name (or its node's), or `all` for every
    /// camera; none picks the scene's first camera, or one framing the scene if it has none
    /// ([`ProxyScene::camera`]). A name the scene does not have is an error listing those it has.
    pub fn pick_cameras(&self, names: &[String], aspect: f32) -> Result<Vec<Camera>> {
        if names.is_empty() {
            return Ok(vec![self.camera(aspect)]);
        }
        let mut out: Vec<Camera> = Vec::new();
        for name in names {
            let found: Vec<Camera> = if name == "all" {
                self.cameras.iter().map(|c| c.1).collect()
            } else {
                self.cameras.iter().filter(|c| &c.0 == name).map(|c| c.1).collect()
            };
            if found.is_empty() {
                let have: Vec<&str> = self.cameras.iter().map(|c| c.0.as_str()).collect();
                let have = if have.is_empty() {
                    "the scene has no camera".to_string()
                } else {
                    format!("the scene's cameras: {}", have.join(", "))
                };
                return Err(Error::invalid(Setting::Camera, format!("no camera '{name}' ({have})")));
            }
            for c in found {
                if !out.iter().any(|o| o.node == c.node) {
                    out.push(c);
                }
            }
        }
        Ok(out)
    }

    /// What the tracer assumed for what the scene lacks: a loud warning each for a scene without a
    /// camera (a framing one is used) and one without any light (nothing is lit).
    pub fn defaults_used(&self) -> Vec<String> {
        let mut w = Vec::new();
        if self.cameras.is_empty() {
            w.push(
                "the scene has no camera: importance and pictures use one framing the whole scene from +Z \
                 (45 degrees, looking at the centre of its bounds); add a camera to the scene to choose the view"
                    .to_string(),
            );
        }
        if self.lights.is_empty() {
            w.push(
                "the scene has no light (no KHR_lights_punctual light and no emissive material): nothing is \
                 lit, so only visibility drives the budgets and renders are black; add a light to the scene"
                    .to_string(),
            );
        }
        w.extend(self.texture_notes.iter().cloned());
        w
    }

    /// Total number of triangles over all meshes (each mesh once).
    pub fn triangle_count(&self) -> u64 {
        self.meshes.iter().flatten().map(|m| m.triangles.len() as u64).sum()
    }

    /// Bytes held by the proxy: geometry, BVHs, instances, lights, textures.
    pub fn memory_bytes(&self) -> u64 {
        let meshes: u64 = self.meshes.iter().flatten().map(|m| m.memory_bytes()).sum();
        meshes
            + self.texture_bytes()
            + (self.meshes.capacity() * std::mem::size_of::<Option<ProxyMesh>>()) as u64
            + (self.instances.capacity() * std::mem::size_of::<Instance>()) as u64
            + self.tlas.memory_bytes()
            + self.flat.memory_bytes()
            + (self.tlas_instances.capacity() * 4) as u64
            + (self.materials.capacity() * std::mem::size_of::<Material>()) as u64
            + (self.lights.capacity() * std::mem::size_of::<Light>()) as u64
            + ((self.lights.len() + 1) * 8) as u64
    }

    /// Whether the instance's triangles are in the flat BVH, intersected in world space (see
    /// [`super::accel`]).
    #[cfg(test)]
    pub(crate) fn in_flat_bvh(&self, instance: u32) -> bool {
        self.instances
            .get(instance as usize)
            .and_then(|i| self.mesh(i.mesh))
            .is_some_and(|m| m.blas.is_none())
    }

    /// World-space vertices of a face of an instance.
    pub fn face_vertices_world(&self, instance: u32, face: u32) -> [Vec3; 3] {
        let Some(inst) = self.instances.get(instance as usize) else {
            return [Vec3::ZERO; 3];
        };
        match self.mesh(inst.mesh) {
            Some(m) => m.face_vertices(face).map(|p| inst.to_world.transform_point3(p)),
            None => [Vec3::ZERO; 3],
        }
    }

    /// One query, with the widest node test this CPU has (the same hits whichever runs).
    #[inline]
    fn query<C: Collector>(&self, ray: &Ray, tmin: f32, c: &mut C) {
        self.query_among(ray, tmin, None, c)
    }

    /// [`Self::query`]; with `flat_lanes`, the flat BVH's triangles are not traversed but tested from that
    /// list (see [`super::accel::intersect_lanes`]), which must hold every one of them the ray can hit.
    #[inline]
    fn query_among<C: Collector>(&self, ray: &Ray, tmin: f32, flat_lanes: Option<&[u32]>, c: &mut C) {
        struct Query<'a, C> {
            scene: &'a ProxyScene,
            ray: &'a Ray,
            tmin: f32,
            flat_lanes: Option<&'a [u32]>,
            c: &'a mut C,
        }
        impl<C: Collector> wide::WithNodeTest for Query<'_, C> {
            #[inline(always)]
            fn run<N: NodeTest>(self) {
                self.scene
                    .query_with::<N, C>(self.ray, self.tmin, self.flat_lanes, self.c)
            }
        }
        wide::with_node_test(Query {
            scene: self,
            ray,
            tmin,
            flat_lanes,
            c,
        });
    }

    #[inline(always)]
    pub(crate) fn query_with<N: NodeTest, C: Collector>(
        &self,
        ray: &Ray,
        tmin: f32,
        flat_lanes: Option<&[u32]>,
        c: &mut C,
    ) {
        let o = Vec3A::from(ray.origin);
        let d = Vec3A::from(ray.dir);
        // The instances need only the node test's form of the ray (no shear).
        if !o.is_finite() || !d.is_finite() || d == Vec3A::ZERO {
            return;
        }
        let world = wide::NodeRay::new(o.into(), d.into(), tmin);
        if !self.flat.is_empty() {
            if let Some(local) = LocalRay::with_node(o, d, world) {
                let stop = match flat_lanes {
                    Some(lanes) => super::accel::intersect_lanes(&self.flat, &local, lanes, c),
                    None => traverse_blas::<N, C>(&self.flat, &local, None, c),
                };
                if stop {
                    return;
                }
            }
        }
        if self.tlas_instances.is_empty() {
            return;
        }
        // Every closure of the traversal is inlined by force: one left a function of its own is compiled
        // without the AVX of `wide::run_avx`, and the node and leaf tests inside it call their
        // intrinsics one by one (LLVM decides by size, so growing the leaf test was enough to lose it).
        traverse_tlas::<N, C>(
            &self.tlas,
            &world,
            c,
            #[inline(always)]
            |k, c| {
                let Some(&ii) = self.tlas_instances.get(k as usize) else {
                    return false;
                };
                let Some(inst) = self.instances.get(ii as usize) else {
                    return false;
                };
                let Some(Some(mesh)) = self.meshes.get(inst.mesh as usize) else {
                    return false;
                };
                let Some(blas) = mesh.blas.as_ref() else {
                    return false;
                };
                let local = if inst.identity {
                    LocalRay::with_node(o, d, world)
                } else {
                    LocalRay::new(
                        inst.to_object.transform_point3a(o),
                        inst.to_object.transform_vector3a(d),
                        tmin,
                    )
                };
                let Some(local) = local else {
                    return false;
                };
                let name = Some(ii);
                if mesh.cutout {
                    let mut covered = Covered {
                        inner: c,
                        scene: self,
                        mesh,
                        ray,
                    };
                    traverse_blas::<N, _>(blas, &local, name, &mut covered)
                } else {
                    traverse_blas::<N, C>(blas, &local, name, c)
                }
            },
        );
    }

    /// The maps of a face's material.
    fn maps_of(&self, mesh: &ProxyMesh, face: u32) -> &MaterialMaps {
        self.maps_of_material(mesh.face_material(face))
    }

    /// The maps of a face's material, `face_material` ([`ProxyMesh::face_material`]).
    fn maps_of_material(&self, face_material: Option<u32>) -> &MaterialMaps {
        self.material_and_maps(self.hit_material(face_material)).1
    }

    /// A map's value at barycentrics `w` of a face, or `None` when its image is not loaded or the mesh has
    /// no texture coordinates.
    fn sample_map(&self, map: &TexMap, mesh: &ProxyMesh, face: u32, w: [f32; 3], enc: Encoding) -> Option<glam::Vec4> {
        let tex = self.textures.get(map.image as usize)?.as_ref()?;
        let uv = face_uv(mesh, map.set, face, w)?;
        Some(tex.sample(map.transform.apply(uv), &map.sampler, enc))
    }

    /// Whether a ray stops at `(face, u, v)` of a cut-out mesh (see [`super::maps`]).
    fn covers(&self, mesh: &ProxyMesh, instance: u32, face: u32, u: f32, v: f32, ray: &Ray) -> bool {
        let maps = self.maps_of(mesh, face);
        if maps.coverage == Coverage::Opaque {
            return true;
        }
        let w = [1.0 - u - v, u, v];
        let alpha = maps.alpha
            * maps
                .base_color
                .and_then(|m| self.sample_map(&m, mesh, face, w, Encoding::Linear))
                .map_or(1.0, |t| t.w);
        match maps.coverage {
            Coverage::Mask(cutoff) => alpha >= cutoff,
            Coverage::Blend => alpha > coverage_hash(ray.origin, ray.dir, instance, face),
            Coverage::Opaque => true,
        }
    }

    /// The material at a surface point: the face's material with its base colour times the vertex colour
    /// and its texture there, and its emission times its texture (the material itself when it has none of
    /// these).
    pub fn material_at(&self, sh: &SurfaceHit) -> std::borrow::Cow<'_, Material> {
        let (m, maps) = self.material_and_maps(sh.material);
        let Some(mesh) = self
            .instances
            .get(sh.hit.instance as usize)
            .and_then(|i| self.mesh(i.mesh))
        else {
            return std::borrow::Cow::Borrowed(m);
        };
        if is_plain(maps, mesh) {
            return std::borrow::Cow::Borrowed(m);
        }
        let w = sh.hit.barycentrics();
        let mut out = m.clone();
        if let Some(tri) = mesh
            .triangles
            .get(sh.hit.face as usize)
            .filter(|_| !mesh.colors.is_empty())
        {
            let [a, b, c] = tri.map(|i| Vec3::from(mesh.colors[i as usize]));
            out.base *= (a * w[0] + b * w[1] + c * w[2]).clamp(Vec3::ZERO, Vec3::ONE);
        }
        if let Some(t) = maps
            .base_color
            .and_then(|b| self.sample_map(&b, mesh, sh.hit.face, w, Encoding::Srgb))
        {
            out.base *= t.truncate();
        }
        if let Some(t) = maps
            .metallic_roughness
            .and_then(|e| self.sample_map(&e, mesh, sh.hit.face, w, Encoding::Linear))
        {
            out.roughness = (out.roughness * t.y).clamp(0.0, 1.0);
            out.metallic = (out.metallic * t.z).clamp(0.0, 1.0);
        }
        if let Some(t) = maps
            .emissive
            .and_then(|e| self.sample_map(&e, mesh, sh.hit.face, w, Encoding::Srgb))
        {
            out.emission *= t.truncate();
        }
        std::borrow::Cow::Owned(out)
    }

    /// The emissive texture's value at the point `y` of an emissive face (1 without one).
    fn emission_texel(&self, instance: u32, face: u32, vertices: &[Vec3; 3], y: Vec3) -> Vec3 {
        let Some(mesh) = self.instances.get(instance as usize).and_then(|i| self.mesh(i.mesh)) else {
            return Vec3::ONE;
        };
        let Some(map) = self.maps_of(mesh, face).emissive else {
            return Vec3::ONE;
        };
        let w = barycentric_of(vertices, y);
        self.sample_map(&map, mesh, face, w, Encoding::Srgb)
            .map_or(Vec3::ONE, |t| t.truncate())
    }

    fn make_hit(&self, (t, instance, face, u, v): super::accel::RawHit) -> Hit {
        let mesh = self.instances.get(instance as usize).map_or(u32::MAX, |i| i.mesh);
        Hit {
            t,
            instance,
            mesh,
            face,
            u,
            v,
        }
    }

    /// The nearest hit with `t` in `[tmin, tmax]`.
    pub fn closest_hit(&self, ray: &Ray, tmin: f32, tmax: f32) -> Option<Hit> {
        let mut c = Closest { tmax, hit: None };
        self.query(ray, tmin, &mut c);
        c.hit.map(|h| self.make_hit(h))
    }

    /// [`Self::closest_hit`]; with `lanes`, of a ray whose every hit among the flat BVH's triangles is
    /// named there (a camera ray and its pixel's list, [`super::primary`]): the same hit, bit for bit.
    #[inline]
    pub(crate) fn closest_hit_among(&self, ray: &Ray, tmin: f32, tmax: f32, lanes: Option<&[u32]>) -> Option<Hit> {
        // An empty list (a pixel of sky) and no instances: nothing to test, and no ray to set up.
        if lanes.is_some_and(|l| l.is_empty()) && self.tlas_instances.is_empty() {
            return None;
        }
        let mut c = Closest { tmax, hit: None };
        self.query_among(ray, tmin, lanes, &mut c);
        c.hit.map(|h| self.make_hit(h))
    }

    /// Bytes the tracer may take beyond the scene for what only speeds it up (see [`Self::set_scratch_budget`]).
    pub fn scratch_budget(&self) -> u64 {
        self.scratch_budget
    }

    /// Bound what the tracer takes beyond the scene for what only speeds it up to `bytes` (what the
    /// memory limit leaves), at most [`DEFAULT_SCRATCH_BUDGET`]: the lists of a camera pass
    /// ([`super::CameraPass::with_lists`]) are made only within it. No result depends on it.
    pub fn set_scratch_budget(&mut self, bytes: u64) {
        self.scratch_budget = bytes.min(DEFAULT_SCRATCH_BUDGET);
    }

    /// The flat BVH (for [`super::primary`]'s lists of its triangles).
    pub(crate) fn flat(&self) -> &Blas {
        &self.flat
    }

    /// Whether anything is hit with `t` in `[tmin, tmax]` (stops at the first hit found).
    pub fn any_hit(&self, ray: &Ray, tmin: f32, tmax: f32) -> bool {
        let mut c = AnyHit { tmax, found: false };
        self.query(ray, tmin, &mut c);
        c.found
    }

    /// The two nearest distinct faces (by instance and face) with `t` in `[tmin, tmax]`, nearest first, in
    /// one traversal: once two are known the segment ends at the second.
    pub fn first_two_hits(&self, ray: &Ray, tmin: f32, tmax: f32) -> TwoHits {
        let [first, second] = self.first_hits(ray, tmin, tmax);
        TwoHits { first, second }
    }

    /// The `K` nearest distinct faces (by instance and face) with `t` in `[tmin, tmax]`, nearest first, in
    /// one traversal: once `K` are known the segment ends at the `K`-th.
    pub fn first_hits<const K: usize>(&self, ray: &Ray, tmin: f32, tmax: f32) -> [Option<Hit>; K] {
        self.nearest::<K, true>(ray, tmin, tmax)
    }

    /// [`Self::first_hits`], visiting the children nearest first when `SORTED` (for segments that mostly
    /// meet nothing, such as shadow rays, unsorted is faster and finds the same faces; [`Nearest`]).
    fn nearest<const K: usize, const SORTED: bool>(&self, ray: &Ray, tmin: f32, tmax: f32) -> [Option<Hit>; K] {
        let mut c = Nearest::<K, SORTED> { tmax, hits: [None; K] };
        self.query(ray, tmin, &mut c);
        c.hits.map(|h| h.map(|h| self.make_hit(h)))
    }

    /// The instance, mesh and face a hit names, with the face's object-space corners; `None` when it
    /// names nothing.
    fn hit_face(&self, hit: &Hit) -> Option<(&Instance, &ProxyMesh, [u32; 3], [Vec3; 3])> {
        let inst = self.instances.get(hit.instance as usize)?;
        let mesh = self.mesh(inst.mesh)?;
        let tri = *mesh.triangles.get(hit.face as usize)?;
        Some((inst, mesh, tri, tri.map(|i| Vec3::from(mesh.positions[i as usize]))))
    }

    /// The world-space point of a hit, as [`Self::surface`] computes it (bit for bit), without its
    /// normals and maps: what the gathering needs of an occluder. The origin when the hit names nothing.
    pub fn hit_position(&self, hit: &Hit) -> Vec3 {
        self.hit_face(hit).map_or(Vec3::ZERO, |(inst, _, _, corners)| {
            world_point(inst, corners, hit.barycentrics())
        })
    }

    /// A [`SurfaceHit::material`] and its maps (the default material's for an index beyond them).
    fn material_and_maps(&self, material: u32) -> (&Material, &MaterialMaps) {
        (
            &self.materials[(material as usize).min(self.materials.len() - 1)],
            &self.maps[(material as usize).min(self.maps.len() - 1)],
        )
    }

    /// The [`SurfaceHit::material`] of a face whose primitive has material `face_material`
    /// ([`ProxyMesh::face_material`]): the default material when it has none.
    fn hit_material(&self, face_material: Option<u32>) -> u32 {
        face_material.unwrap_or((self.materials.len() - 1) as u32)
    }

    /// Position, normals and material at a hit.
    pub fn surface(&self, hit: &Hit) -> SurfaceHit {
        let none = SurfaceHit {
            hit: *hit,
            position: Vec3::ZERO,
            ng: Vec3::Z,
            ns: Vec3::Z,
            material: self.hit_material(None),
        };
        let Some((inst, mesh, tri, [a, b, c])) = self.hit_face(hit) else {
            return none;
        };
        let [w0, w1, w2] = hit.barycentrics();
        let position = world_point(inst, [a, b, c], [w0, w1, w2]);
        let ng = face_normal(inst, [a, b, c]);
        let mut ns = shading_normal(inst, vertex_normals(mesh, tri), [w0, w1, w2], ng);
        // The face's material once, for its maps and for the hit (a search of the mesh's primitives).
        let face_material = mesh.face_material(hit.face);
        if let Some(map) = self.maps_of_material(face_material).normal {
            if let (Some(t), Some(uvs)) = (
                self.sample_map(&map, mesh, hit.face, [w0, w1, w2], Encoding::Linear),
                tri_uvs(mesh, map.set, hit.face),
            ) {
                let (du, dv) = uv_tangents([a, b, c], uvs);
                let to_world = |v: Vec3| Vec3::from(inst.to_world.matrix3 * Vec3A::from(v));
                ns = perturb(ns, to_world(du), to_world(dv), t, map.scale);
            }
        }
        SurfaceHit {
            hit: *hit,
            position,
            ng,
            ns,
            material: self.hit_material(face_material),
        }
    }

    /// [`Self::surface`] and [`Self::material_at`] of a hit, bit for bit, with what depends on its face
    /// alone read from `memo` when it holds that face, and put there when not (a face with a normal map is
    /// shaded by those two: the memo only remembers that it has one).
    pub fn shade(&self, hit: &Hit, memo: &mut FaceMemo) -> (SurfaceHit, std::borrow::Cow<'_, Material>) {
        let key = (hit.instance as u64) << 32 | hit.face as u64;
        let inst = match self.instances.get(hit.instance as usize) {
            Some(inst) if memo.scene == self.id && memo.key == key => Some(inst),
            _ => self.memoize(hit, key, memo),
        };
        let Some(inst) = inst.filter(|_| !memo.normal_map) else {
            let sh = self.surface(hit);
            let material = self.material_at(&sh);
            return (sh, material);
        };
        // The arithmetic of `surface`, on the remembered corners and normals.
        let w = hit.barycentrics();
        let sh = SurfaceHit {
            hit: *hit,
            position: world_point(inst, memo.corners, w),
            ng: memo.ng,
            ns: shading_normal(inst, memo.normals, w, memo.ng),
            material: memo.material,
        };
        let material = if memo.plain {
            std::borrow::Cow::Borrowed(self.material_and_maps(memo.material).0)
        } else {
            self.material_at(&sh)
        };
        (sh, material)
    }

    /// Fill `memo` with the face of `hit` (`key`), as [`Self::surface`] and [`Self::material_at`] find
    /// it; `None` (and `memo` left empty) for a hit that names no face.
    fn memoize(&self, hit: &Hit, key: u64, memo: &mut FaceMemo) -> Option<&Instance> {
        memo.scene = 0;
        let (inst, mesh, tri, [a, b, c]) = self.hit_face(hit)?;
        let face_material = mesh.face_material(hit.face);
        let material = self.hit_material(face_material);
        let maps = self.material_and_maps(material).1;
        *memo = FaceMemo {
            scene: self.id,
            key,
            corners: [a, b, c],
            normals: vertex_normals(mesh, tri),
            ng: face_normal(inst, [a, b, c]),
            material,
            // `material_at`'s test, on the maps it reads.
            plain: is_plain(maps, mesh),
            normal_map: maps.normal.is_some(),
        };
        Some(inst)
    }

    /// The light index of an emissive face of an instance.
    pub fn emitter_of(&self, instance: u32, face: u32) -> Option<u32> {
        let inst = self.instances.get(instance as usize)?;
        let mesh = self.mesh(inst.mesh)?;
        let local = *mesh.emissive_local.get(face as usize)?;
        (local != u32::MAX).then(|| inst.emitter_base.saturating_add(local))
    }

    /// Solid-angle density with which next-event estimation would have sampled the emitter point `y` of
    /// the face in `hit`, seen from `p` (selection probability included). Zero if the face is no light.
    pub fn light_pdf(&self, hit: &Hit, p: Vec3, y: Vec3) -> f32 {
        let Some(l) = self.emitter_of(hit.instance, hit.face) else {
            return 0.0;
        };
        let pmf = self.light_sampler.pmf(l, None);
        match self.lights.get(l as usize) {
            Some(light) if pmf > 0.0 => pmf * light.pdf_area_point(p, y),
            _ => 0.0,
        }
    }

    /// A distance beyond which no geometry lies, from any point inside the bounds.
    fn far(&self, p: Vec3) -> f32 {
        let c = 0.5 * (self.bounds.0 + self.bounds.1);
        let r = 0.5 * (self.bounds.1 - self.bounds.0).length();
        (2.0 * r + (p - c).length()).max(1.0) * 2.0
    }

    /// Whether the segment between two surface points is free. Each end is offset off its surface along its
    /// geometric normal (`n_from`, `n_to`; zero for a point with no surface, such as a punctual light).
    pub fn segment_clear(&self, from: Vec3, n_from: Vec3, to: Vec3, n_to: Vec3) -> bool {
        let (ray, tmax) = segment_ray(from, n_from, to, n_to);
        !self.any_hit(&ray, 0.0, tmax)
    }

    /// One next-event estimate at `p` (a point on a surface whose BSDF, for the direction it is seen from,
    /// is `bsdf`): pick a light (leaving out the lights `exclude`, `(first, end)`), sample a point on it,
    /// weight it against BSDF sampling with the power heuristic (area lights), and trace the shadow ray as
    /// `test` says when the estimate could be non-zero. `None` when the scene has no lights (other than
    /// `exclude`) or the chosen light gave no sample.
    pub fn sample_direct(
        &self,
        p: Vec3,
        bsdf: &Bsdf,
        rng: &mut Rng,
        exclude: Option<(u32, u32)>,
        test: ShadowTest,
    ) -> Option<DirectSample> {
        let u_sel = rng.next_f32();
        let u = rng.next_2d();
        let (li, pmf) = self.light_sampler.sample(u_sel, exclude)?;
        let light = self.lights.get(li as usize)?;
        if let (LightKind::Environment { cluster, .. }, Some((env, _))) = (&light.kind, &self.environment) {
            let es = env.sample(*cluster, u)?;
            let pdf = pmf * es.pdf;
            if !(pdf.is_finite() && pdf > 0.0) {
                return None;
            }
            let ls = LightSample {
                light: li,
                point: p + es.wi * self.far(p),
                normal: Vec3::ZERO,
                wi: es.wi,
                dist: f32::INFINITY,
                incident: es.radiance / pdf,
                pdf,
                delta: false,
                shape: LightShape::Cone(env.clusters[*cluster as usize].half_angle),
            };
            return Some(self.direct_from(p, bsdf, ls, test));
        }
        let mut ls = light.sample(li, p, u, pmf, || self.far(p))?;
        // A triangle of a larger light is sized as that light.
        if let LightKind::Triangle { patch, .. } = light.kind {
            if let Some(lp) = self.patches.get(patch as usize).filter(|lp| lp.end - lp.first > 1) {
                ls.shape = LightShape::Patch(lp.covariance);
            }
        }
        if self.emissive_maps {
            if let LightKind::Triangle {
                instance,
                face,
                vertices,
                ..
            } = &light.kind
            {
                ls.incident *= self.emission_texel(*instance, *face, vertices, ls.point);
            }
        }
        Some(self.direct_from(p, bsdf, ls, test))
    }

    /// Evaluate a light sample at `p` (MIS weight, BSDF, shadow ray).
    fn direct_from(&self, p: Vec3, bsdf: &Bsdf, ls: LightSample, test: ShadowTest) -> DirectSample {
        let (f, pdf_bsdf) = bsdf.eval(ls.wi);
        let cos = bsdf.normal().dot(ls.wi).abs();
        let mis = if ls.delta {
            1.0
        } else {
            power_heuristic(ls.pdf, pdf_bsdf)
        };
        let irradiance = ls.incident * (cos * mis);
        let radiance = f * irradiance;
        let mut blockers = None;
        let visibility = if radiance.max_element() > 0.0 && radiance.is_finite() {
            let clear = if test == ShadowTest::Blockers {
                // A light at infinity is sampled at a point beyond the scene, so one segment serves both.
                let (ray, tmax) = segment_ray(ls.point, ls.normal, p, bsdf.geometric_normal());
                let b = self.nearest::<3, false>(&ray, 0.0, tmax);
                blockers = Some(b);
                b[0].is_none()
            } else if ls.dist.is_infinite() {
                let o = offset_origin(p, bsdf.geometric_normal(), ls.wi);
                !self.any_hit(&Ray::new(o, ls.wi), 0.0, f32::INFINITY)
            } else {
                self.segment_clear(p, bsdf.geometric_normal(), ls.point, ls.normal)
            };
            if clear {
                Visibility::Visible
            } else {
                Visibility::Occluded
            }
        } else {
            Visibility::NotTested
        };
        DirectSample {
            light: ls,
            cos,
            mis,
            irradiance,
            f,
            radiance,
            visibility,
            blockers,
        }
    }

    /// Draw two numbers for an emitter point (for tests of the light sampling).
    #[cfg(test)]
    pub(crate) fn sample_light_point(&self, p: Vec3, u_sel: f32, u: glam::Vec2) -> Option<LightSample> {
        let (li, pmf) = self.light_sampler.sample(u_sel, None)?;
        self.lights.get(li as usize)?.sample(li, p, u, pmf, || self.far(p))
    }
}

/// The world-space point of barycentric weights `w` on a face of `inst` with object-space `corners`.
#[inline]
fn world_point(inst: &Instance, [a, b, c]: [Vec3; 3], [w0, w1, w2]: [f32; 3]) -> Vec3 {
    inst.to_world.transform_point3(a * w0 + b * w1 + c * w2)
}

/// The world-space unit geometric normal of a face of `inst` with object-space `corners` (the
/// counter-clockwise side).
#[inline]
fn face_normal(inst: &Instance, [a, b, c]: [Vec3; 3]) -> Vec3 {
    let n_obj = (b - a).cross(c - a);
    Vec3::from(inst.normal_to_world * Vec3A::from(n_obj)).normalize_or(Vec3::Z)
}

/// The object-space vertex normals of triangle `tri` of `mesh`; `None` when it has none.
#[inline]
fn vertex_normals(mesh: &ProxyMesh, tri: [u32; 3]) -> Option<[Vec3; 3]> {
    (!mesh.normals.is_empty()).then(|| tri.map(|i| Vec3::from(mesh.normals[i as usize])))
}

/// The unit shading normal at barycentric weights `w`, interpolated from the vertex `normals` (the face's
/// geometric normal `ng` without them), before any normal map.
#[inline]
fn shading_normal(inst: &Instance, normals: Option<[Vec3; 3]>, [w0, w1, w2]: [f32; 3], ng: Vec3) -> Vec3 {
    match normals {
        None => ng,
        Some([n0, n1, n2]) => {
            let n = n0 * w0 + n1 * w1 + n2 * w2;
            Vec3::from(inst.normal_to_world * Vec3A::from(n)).normalize_or(ng)
        }
    }
}

/// Whether a face of `mesh` with material maps `maps` shades with its material as it is: no texture
/// changes it, and no vertex colour.
#[inline]
fn is_plain(maps: &MaterialMaps, mesh: &ProxyMesh) -> bool {
    maps.base_color.is_none() && maps.emissive.is_none() && maps.metallic_roughness.is_none() && mesh.colors.is_empty()
}

/// Per scene mesh, whether the scene places it exactly once (its triangles then go into the flat BVH).
fn placed_once(scene: &Scene) -> Vec<bool> {
    let mut n = vec![0u32; scene.meshes.len()];
    for (_, mesh, _) in scene.mesh_instances() {
        if let Some(k) = n.get_mut(mesh as usize) {
            *k = k.saturating_add(1);
        }
    }
    n.into_iter().map(|k| k == 1).collect()
}

/// The world-space corners of a face of an instance, as the flat BVH holds them.
pub(crate) fn world_corners(inst: &Instance, mesh: &ProxyMesh, face: u32) -> [[f32; 3]; 3] {
    mesh.triangles[face as usize].map(|i| {
        inst.to_world
            .transform_point3(Vec3::from(mesh.positions[i as usize]))
            .to_array()
    })
}

/// The flat BVH over the instances of meshes without a BVH of their own.
fn flat_bvh(meshes: &[Option<ProxyMesh>], instances: &[Instance]) -> Result<Blas> {
    // Every triangle `k` of those, by instance then face: `(instance, face)`.
    let mut ids = Vec::new();
    for (ii, inst) in instances.iter().enumerate() {
        if let Some(Some(m)) = meshes.get(inst.mesh as usize) {
            if m.blas.is_none() {
                ids.extend((0..m.triangles.len() as u32).map(|f| (ii as u32, f)));
            }
        }
    }
    let corners = |k: u32| {
        let (ii, f) = ids[k as usize];
        let inst = &instances[ii as usize];
        match &meshes[inst.mesh as usize] {
            Some(m) => world_corners(inst, m, f),
            None => [[0.0; 3]; 3],
        }
    };
    // A triangle degenerate in world space (traceable in its own) is left out, as the build leaves out any.
    Blas::build_with(ids.len(), corners, |k| ids[k as usize])
        .map_err(|msg| Error::internal(format!("the flat BVH: {msg}")))
}

/// The texture coordinates (set `set`, 0 or 1) of a face's corners.
fn tri_uvs(mesh: &ProxyMesh, set: u8, face: u32) -> Option<[Vec2; 3]> {
    let tri = mesh.triangles.get(face as usize)?;
    let uvs = if set == 0 { &mesh.uvs } else { &mesh.uvs1 };
    if uvs.is_empty() {
        return None;
    }
    Some(tri.map(|i| Vec2::from(uvs[i as usize])))
}

/// Texture coordinates (set `set`) at barycentrics `w` of a face.
fn face_uv(mesh: &ProxyMesh, set: u8, face: u32, w: [f32; 3]) -> Option<Vec2> {
    let [a, b, c] = tri_uvs(mesh, set, face)?;
    Some(a * w[0] + b * w[1] + c * w[2])
}

/// Barycentrics of the point `y` on the triangle `v` (the nearest point of its plane).
fn barycentric_of(v: &[Vec3; 3], y: Vec3) -> [f32; 3] {
    let (e1, e2, d) = (v[1] - v[0], v[2] - v[0], y - v[0]);
    let (d11, d12, d22) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
    let (d1, d2) = (d.dot(e1), d.dot(e2));
    let den = d11 * d22 - d12 * d12;
    if den == 0.0 || !den.is_finite() {
        return [1.0 / 3.0; 3];
    }
    let b1 = (d22 * d1 - d12 * d2) / den;
    let b2 = (d11 * d2 - d12 * d1) / den;
    [1.0 - b1 - b2, b1, b2]
}

/// A collector that offers only the hits a cut-out's coverage stops (glTF alpha MASK and BLEND).
struct Covered<'a, C> {
    inner: &'a mut C,
    scene: &'a ProxyScene,
    mesh: &'a ProxyMesh,
    ray: &'a Ray,
}

impl<C: Collector> Collector for Covered<'_, C> {
    const NEAREST_FIRST: bool = C::NEAREST_FIRST;
    #[inline(always)]
    fn tmax(&self) -> f32 {
        self.inner.tmax()
    }
    #[inline]
    fn add(&mut self, t: f32, instance: u32, face: u32, u: f32, v: f32) -> bool {
        if !self.scene.covers(self.mesh, instance, face, u, v, self.ray) {
            return false;
        }
        self.inner.add(t, instance, face, u, v)
    }
}

/// The ray of a segment between two points, each end offset off its surface (normal zero: not offset), and
/// the ray's `tmax` (the segment ends at `t = 1`, the direction is not normalised).
pub fn segment_ray(from: Vec3, n_from: Vec3, to: Vec3, n_to: Vec3) -> (Ray, f32) {
    let d = to - from;
    let o = if n_from == Vec3::ZERO {
        from
    } else {
        offset_origin(from, n_from, d)
    };
    let e = if n_to == Vec3::ZERO {
        to
    } else {
        offset_origin(to, n_to, -d)
    };
    (Ray::new(o, e - o), 1.0)
}

/// A punctual light placed by its node's world matrix.
fn punctual(l: &crate::scene::Light, world: glam::Mat4) -> Option<LightKind> {
    let position = world.transform_point3(Vec3::ZERO);
    let direction = (-world.transform_vector3(Vec3::Z)).normalize_or_zero();
    let ok = |x: f32| if x.is_finite() { x.max(0.0) } else { 0.0 };
    let color = Vec3::new(ok(l.color[0]), ok(l.color[1]), ok(l.color[2])) * ok(l.intensity);
    let range = l.range.filter(|r| r.is_finite() && *r > 0.0);
    if !position.is_finite() {
        return None;
    }
    match l.kind {
        SceneLightKind::Point => Some(LightKind::Point {
            position,
            intensity: color,
            range,
        }),
        SceneLightKind::Spot {
            inner_cone_angle,
            outer_cone_angle,
        } => {
            if direction == Vec3::ZERO {
                return None;
            }
            let half_pi = std::f32::consts::FRAC_PI_2;
            let outer = if outer_cone_angle.is_finite() {
                outer_cone_angle.clamp(1e-4, half_pi)
            } else {
                std::f32::consts::FRAC_PI_4
            };
            let inner = if inner_cone_angle.is_finite() {
                inner_cone_angle.clamp(0.0, outer)
            } else {
                0.0
            };
            Some(LightKind::Spot {
                position,
                direction,
                intensity: color,
                range,
                cos_inner: inner.cos(),
                cos_outer: outer.cos(),
            })
        }
        SceneLightKind::Directional => {
            if direction == Vec3::ZERO {
                return None;
            }
            Some(LightKind::Directional {
                direction,
                irradiance: color,
            })
        }
    }
}
