//! The scene model: meshes, nodes (transforms and mesh instancing), materials, lights and cameras.
//!
//! It mirrors glTF 2.0, the richest of the formats meshlight reads, so that a glTF scene survives a round
//! trip; OBJ and PLY fill the parts they have. Geometry is not here: it lives in the store, per mesh and
//! per generation ([`crate::store::MeshReader`]); a [`Mesh`] here is the name and identity every
//! generation's geometry of that mesh shares. Images are not here either: their bytes are in the store's
//! scene data file, and an [`Image`] names its blob there.
//!
//! What meshlight reads is typed (materials with their textures, samplers, images, lights, cameras). What
//! it keeps without reading (extras, unknown extensions, skins, animations) is [`GltfResidue`]: the
//! source's JSON, re-emitted as it was.

use serde::{Deserialize, Serialize};

/// A whole scene without its geometry.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// Meshes, referenced by index from nodes and from the store's geometry files.
    pub meshes: Vec<Mesh>,
    /// Nodes of the scene graph; a node may instance a mesh, a camera and a light.
    pub nodes: Vec<Node>,
    /// Indices of the root nodes.
    pub roots: Vec<u32>,
    pub materials: Vec<Material>,
    pub lights: Vec<Light>,
    pub cameras: Vec<Camera>,
    pub textures: Vec<Texture>,
    pub samplers: Vec<Sampler>,
    pub images: Vec<Image>,
    /// What glTF objects carry that meshlight keeps without reading.
    pub gltf: GltfResidue,
    /// Byte length of every blob of the scene data file (images, kept accessors), by blob number.
    pub blobs: Vec<u64>,
}

/// A texture: an image and how it is sampled.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Texture {
    pub name: Option<String>,
    /// The image (none: the source named none meshlight could keep).
    pub source: Option<u32>,
    pub sampler: Option<u32>,
}

/// A texture sampler, with glTF's enum values (9728 NEAREST, 9729 LINEAR, ...; 10497 REPEAT, 33071
/// CLAMP_TO_EDGE, 33648 MIRRORED_REPEAT).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sampler {
    pub name: Option<String>,
    pub mag_filter: Option<u32>,
    pub min_filter: Option<u32>,
    pub wrap_s: u32,
    pub wrap_t: u32,
}

impl Default for Sampler {
    fn default() -> Self {
        Sampler {
            name: None,
            mag_filter: None,
            min_filter: None,
            wrap_s: REPEAT,
            wrap_t: REPEAT,
        }
    }
}

/// glTF's REPEAT wrap mode.
pub const REPEAT: u32 = 10497;

/// An image: its encoded bytes (PNG, JPEG, WebP, KTX2, ... kept byte for byte) in the scene data file.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Image {
    pub name: Option<String>,
    /// The media type, as the source gave it or as its bytes show (`image/png`, `image/jpeg`, ...).
    pub mime_type: Option<String>,
    /// The blob of the scene data file that holds the bytes.
    pub blob: Option<u32>,
    /// For an image whose bytes were not read (outside the scene's folder, missing): the URI the source
    /// gave, written back as it was.
    pub uri: Option<String>,
}

/// A material's use of a texture (glTF `textureInfo`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TextureRef {
    pub texture: u32,
    /// The texture coordinate set (`TEXCOORD_n`).
    pub tex_coord: u32,
    /// `normalTexture.scale` or `occlusionTexture.strength`; 1 for the others.
    pub scale: f32,
    /// `KHR_texture_transform`.
    pub transform: Option<TextureTransform>,
}

/// `KHR_texture_transform`: `uv' = T(offset) R(-rotation) S(scale) uv`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TextureTransform {
    pub offset: [f32; 2],
    pub rotation: f32,
    pub scale: [f32; 2],
    /// Overrides [`TextureRef::tex_coord`].
    pub tex_coord: Option<u32>,
}

/// The glTF JSON meshlight keeps without reading it, re-emitted verbatim by the glTF exporter. Per-object
/// entries are indexed like the scene's objects and hold a JSON object of the keys kept (`extras`, the
/// extensions meshlight does not read, and for nodes `skin` and `weights`, for meshes `weights`); a
/// material's entry is the whole source material, so every extension of it survives.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GltfResidue {
    pub materials: Vec<Option<String>>,
    pub nodes: Vec<Option<String>>,
    pub meshes: Vec<Option<String>>,
    pub cameras: Vec<Option<String>>,
    pub lights: Vec<Option<String>>,
    pub textures: Vec<Option<String>>,
    pub samplers: Vec<Option<String>>,
    pub images: Vec<Option<String>>,
    /// Skins, whole; `inverseBindMatrices` is an index into `accessors`.
    pub skins: Vec<String>,
    /// Animations, whole; every sampler's `input` and `output` is an index into `accessors`.
    pub animations: Vec<String>,
    /// The accessors skins and animations read, with their data.
    pub accessors: Vec<DataAccessor>,
    /// The root's and the default scene's own `extras` and `extensions`, and `asset` (copyright).
    pub root: Option<String>,
    pub scene: Option<String>,
    pub asset: Option<String>,
    /// The source's `extensionsUsed` and `extensionsRequired` that the kept JSON may rely on (those
    /// meshlight decodes on import, such as compression, are left out).
    pub extensions_used: Vec<String>,
    pub extensions_required: Vec<String>,
}

/// An accessor kept for a skin or animation: its JSON (`type`, `componentType`, `count`, `normalized`,
/// `min`, `max`, `name`) and the blob with its elements, tightly packed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DataAccessor {
    pub json: String,
    pub blob: u32,
}

/// A mesh: what every generation's geometry of it shares. Materials are per primitive, in the geometry.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Mesh {
    pub name: String,
}

/// A node of the scene graph.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Node {
    pub name: Option<String>,
    pub transform: Transform,
    pub mesh: Option<u32>,
    pub camera: Option<u32>,
    pub light: Option<u32>,
    pub children: Vec<u32>,
}

impl Default for Node {
    fn default() -> Self {
        Node {
            name: None,
            transform: Transform::IDENTITY,
            mesh: None,
            camera: None,
            light: None,
            children: Vec::new(),
        }
    }
}

/// A node's local transform, kept in the form the file gave it so that it round-trips exactly.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Transform {
    /// Column-major 4x4 matrix.
    Matrix([f32; 16]),
    /// Translation, rotation (quaternion x, y, z, w), scale; applied as T * R * S.
    Trs {
        translation: [f32; 3],
        rotation: [f32; 4],
        scale: [f32; 3],
    },
}

impl Transform {
    /// The identity.
    pub const IDENTITY: Transform = Transform::Trs {
        translation: [0.0; 3],
        rotation: [0.0, 0.0, 0.0, 1.0],
        scale: [1.0; 3],
    };

    /// The transform as a matrix.
    pub fn matrix(&self) -> glam::Mat4 {
        match *self {
            Transform::Matrix(m) => glam::Mat4::from_cols_array(&m),
            Transform::Trs {
                translation,
                rotation,
                scale,
            } => glam::Mat4::from_scale_rotation_translation(
                scale.into(),
                glam::Quat::from_array(rotation),
                translation.into(),
            ),
        }
    }

    /// Whether this is the identity.
    pub fn is_identity(&self) -> bool {
        self.matrix() == glam::Mat4::IDENTITY
    }
}

/// A physically based material (glTF metallic-roughness with the extensions meshlight reads).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Material {
    pub name: Option<String>,
    /// Linear RGBA base colour.
    pub base_color: [f32; 4],
    pub metallic: f32,
    pub roughness: f32,
    /// Linear RGB emissive factor.
    pub emissive: [f32; 3],
    /// `KHR_materials_emissive_strength`.
    pub emissive_strength: f32,
    /// `KHR_materials_transmission`.
    pub transmission: f32,
    /// `KHR_materials_ior`.
    pub ior: f32,
    pub double_sided: bool,
    pub alpha_mode: AlphaMode,
    pub alpha_cutoff: Option<f32>,
    pub base_color_texture: Option<TextureRef>,
    pub metallic_roughness_texture: Option<TextureRef>,
    pub normal_texture: Option<TextureRef>,
    pub occlusion_texture: Option<TextureRef>,
    pub emissive_texture: Option<TextureRef>,
}

impl Default for Material {
    fn default() -> Self {
        Material {
            name: None,
            base_color: [1.0; 4],
            metallic: 1.0,
            roughness: 1.0,
            emissive: [0.0; 3],
            emissive_strength: 1.0,
            transmission: 0.0,
            ior: 1.5,
            double_sided: false,
            alpha_mode: AlphaMode::Opaque,
            alpha_cutoff: None,
            base_color_texture: None,
            metallic_roughness_texture: None,
            normal_texture: None,
            occlusion_texture: None,
            emissive_texture: None,
        }
    }
}

/// glTF alpha mode.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum AlphaMode {
    #[default]
    Opaque,
    Mask,
    Blend,
}

/// A punctual light (`KHR_lights_punctual`); placed by the node that instances it, shining down its -Z.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Light {
    pub name: Option<String>,
    /// Linear RGB colour.
    pub color: [f32; 3],
    /// Candela for point and spot lights, lux for directional lights.
    pub intensity: f32,
    pub range: Option<f32>,
    pub kind: LightKind,
}

/// The kind of a punctual light.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum LightKind {
    Point,
    Directional,
    Spot {
        inner_cone_angle: f32,
        outer_cone_angle: f32,
    },
}

/// A camera; placed by the node that instances it, looking down its -Z with +Y up.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub name: Option<String>,
    pub projection: Projection,
}

/// A camera projection, as glTF defines it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Projection {
    Perspective {
        /// Vertical field of view in radians.
        yfov: f32,
        aspect_ratio: Option<f32>,
        znear: f32,
        zfar: Option<f32>,
    },
    Orthographic {
        xmag: f32,
        ymag: f32,
        znear: f32,
        zfar: f32,
    },
}

impl Scene {
    /// World transforms of every node that instances a mesh: `(node, mesh, world matrix)`, in node order.
    /// Cycles in a malformed graph are cut (each node is visited once).
    pub fn mesh_instances(&self) -> Vec<(u32, u32, glam::Mat4)> {
        let mut out = Vec::new();
        self.walk(|node, world| {
            if let Some(m) = self.nodes[node as usize].mesh {
                out.push((node, m, world));
            }
        });
        out.sort_by_key(|x| x.0);
        out
    }

    /// Call `f(node, world matrix)` for every node reachable from the roots, each node once.
    pub fn walk(&self, mut f: impl FnMut(u32, glam::Mat4)) {
        let mut seen = vec![false; self.nodes.len()];
        let mut stack: Vec<(u32, glam::Mat4)> = self.roots.iter().rev().map(|&r| (r, glam::Mat4::IDENTITY)).collect();
        while let Some((n, parent)) = stack.pop() {
            let Some(node) = self.nodes.get(n as usize) else {
                continue;
            };
            if std::mem::replace(&mut seen[n as usize], true) {
                continue;
            }
            let world = parent * node.transform.matrix();
            f(n, world);
            for &c in node.children.iter().rev() {
                stack.push((c, world));
            }
        }
    }

    /// `node 3 'arm'` (or `node 3` for a node without a name), for messages.
    pub fn node_label(&self, i: u32) -> String {
        match self.nodes.get(i as usize).and_then(|n| n.name.as_deref()) {
            Some(name) => format!("node {i} '{name}'"),
            None => format!("node {i}"),
        }
    }

    /// The parent of every node (`None` for a node that is nobody's child), checking that the graph is a
    /// forest as glTF 2.0 requires (section 3.5.2, "the node hierarchy must be a set of disjoint strict
    /// trees"): no node is its own child or its own ancestor, no node has two parents or is listed twice
    /// as a child, and the roots are distinct nodes that have no parent. Indices must exist (see
    /// [`Scene::validate`]).
    pub fn parents(&self) -> Result<Vec<Option<u32>>, String> {
        let n = self.nodes.len();
        let mut parent: Vec<Option<u32>> = vec![None; n];
        for (i, node) in self.nodes.iter().enumerate() {
            let i = i as u32;
            for &c in &node.children {
                let slot = parent
                    .get_mut(c as usize)
                    .ok_or_else(|| format!("{} has child {c}, which does not exist", self.node_label(i)))?;
                if c == i {
                    return Err(format!("{} is its own child", self.node_label(i)));
                }
                match *slot {
                    Some(p) if p == i => {
                        return Err(format!(
                            "{} lists {} twice as a child",
                            self.node_label(i),
                            self.node_label(c)
                        ))
                    }
                    Some(p) => {
                        return Err(format!(
                            "{} is a child of both {} and {} (a node has at most one parent)",
                            self.node_label(c),
                            self.node_label(p),
                            self.node_label(i)
                        ))
                    }
                    None => *slot = Some(i),
                }
            }
        }
        // With at most one parent each, a cycle is a chain of parents that comes back to where it began.
        // 0: not seen, 1: on the chain being followed, 2: known to reach a node without a parent.
        let mut state = vec![0u8; n];
        let mut chain = Vec::new();
        for start in 0..n {
            let mut at = start;
            chain.clear();
            while state[at] == 0 {
                state[at] = 1;
                chain.push(at as u32);
                match parent[at] {
                    Some(p) => at = p as usize,
                    None => break,
                }
            }
            if state[at] == 1 && parent[at].is_some() {
                // `at` is on the current chain: the nodes from it on form the cycle, listed parent first.
                let from = chain.iter().position(|&c| c as usize == at).unwrap_or(0);
                let mut cycle: Vec<String> = chain[from..].iter().rev().map(|&c| self.node_label(c)).collect();
                cycle.push(cycle[0].clone());
                return Err(format!(
                    "the nodes form a cycle, {} (a node cannot be its own ancestor)",
                    cycle.join(" -> ")
                ));
            }
            for &c in &chain {
                state[c as usize] = 2;
            }
        }
        let mut is_root = vec![false; n];
        for &r in &self.roots {
            let slot = is_root
                .get_mut(r as usize)
                .ok_or_else(|| format!("root node {r} does not exist"))?;
            if std::mem::replace(slot, true) {
                return Err(format!("root {} is listed twice", self.node_label(r)));
            }
            if let Some(p) = parent[r as usize] {
                return Err(format!(
                    "root {} is a child of {} (a root has no parent)",
                    self.node_label(r),
                    self.node_label(p)
                ));
            }
        }
        Ok(parent)
    }

    /// Call `f(node, world transform)` for every node (a node that is nobody's child is placed by its own
    /// transform), checking that each transform is finite: one whose values, or whose product with its
    /// ancestors', overflow `f32` is an error naming the node, as is a graph that is not a forest
    /// ([`Scene::parents`]). Memory: the parents, and a stack as deep as the deepest node.
    pub fn for_each_world(&self, mut f: impl FnMut(u32, glam::Mat4)) -> Result<(), String> {
        let parent = self.parents()?;
        // (node, its world transform, how many of its children are done)
        let mut stack: Vec<(u32, glam::Mat4, usize)> = Vec::new();
        for top in (0..self.nodes.len() as u32).filter(|&i| parent[i as usize].is_none()) {
            let mut up = glam::Mat4::IDENTITY;
            let mut next = Some(top);
            loop {
                if let Some(i) = next.take() {
                    let node = &self.nodes[i as usize];
                    let local = node.transform.matrix();
                    if !local.is_finite() {
                        return Err(format!(
                            "{} has a transform that is not finite: {:?}",
                            self.node_label(i),
                            node.transform
                        ));
                    }
                    let w = up * local;
                    if !w.is_finite() {
                        return Err(format!(
                            "the world transform of {} is not finite: its transform times its ancestors' \
                             overflows f32",
                            self.node_label(i)
                        ));
                    }
                    f(i, w);
                    stack.push((i, w, 0));
                }
                let Some(top) = stack.last_mut() else { break };
                let children = &self.nodes[top.0 as usize].children;
                match children.get(top.2) {
                    Some(&c) => {
                        top.2 += 1;
                        up = top.1;
                        next = Some(c);
                    }
                    None => {
                        stack.pop();
                    }
                }
            }
        }
        Ok(())
    }

    /// Check that every index in the scene graph points at something that exists, and that the graph is
    /// a forest ([`Scene::parents`]).
    pub fn validate(&self) -> Result<(), String> {
        let n = self.nodes.len();
        for (i, node) in self.nodes.iter().enumerate() {
            if node.mesh.is_some_and(|m| m as usize >= self.meshes.len()) {
                return Err(format!("node {i} instances mesh {:?}, which does not exist", node.mesh));
            }
            if node.camera.is_some_and(|c| c as usize >= self.cameras.len()) {
                return Err(format!("node {i} has camera {:?}, which does not exist", node.camera));
            }
            if node.light.is_some_and(|l| l as usize >= self.lights.len()) {
                return Err(format!("node {i} has light {:?}, which does not exist", node.light));
            }
            if let Some(c) = node.children.iter().find(|&&c| c as usize >= n) {
                return Err(format!("node {i} has child {c}, which does not exist"));
            }
        }
        if let Some(r) = self.roots.iter().find(|&&r| r as usize >= n) {
            return Err(format!("root node {r} does not exist"));
        }
        for (i, m) in self.materials.iter().enumerate() {
            let refs = [
                &m.base_color_texture,
                &m.metallic_roughness_texture,
                &m.normal_texture,
                &m.occlusion_texture,
                &m.emissive_texture,
            ];
            if let Some(t) = refs
                .into_iter()
                .flatten()
                .find(|t| t.texture as usize >= self.textures.len())
            {
                return Err(format!("material {i} uses texture {}, which does not exist", t.texture));
            }
        }
        for (i, t) in self.textures.iter().enumerate() {
            if t.source.is_some_and(|s| s as usize >= self.images.len()) {
                return Err(format!("texture {i} shows image {:?}, which does not exist", t.source));
            }
            if t.sampler.is_some_and(|s| s as usize >= self.samplers.len()) {
                return Err(format!("texture {i} has sampler {:?}, which does not exist", t.sampler));
            }
        }
        let blobs = self.blobs.len();
        let image_blobs = self.images.iter().filter_map(|i| i.blob);
        let data_blobs = self.gltf.accessors.iter().map(|a| a.blob);
        if let Some(b) = image_blobs.chain(data_blobs).find(|&b| b as usize >= blobs) {
            return Err(format!("blob {b} does not exist (the scene has {blobs})"));
        }
        self.parents().map(drop)
    }
}
