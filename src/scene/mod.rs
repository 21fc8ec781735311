//! The scene model: meshes, nodes (transforms and mesh instancing), materials, lights and cameras.
//!
//! It mirrors glTF 2.0, the richest of the formats meshlight reads, so that a glTF scene survives a round
//! trip; OBJ and PLY fill the parts they have. Geometry is not here: it lives in the store, per mesh and
//! per generation ([`crate::store::MeshReader`]); a [`Mesh`] here is the name and identity every
//! generation's geometry of that mesh shares.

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
        self.parents().map(drop)
    }
}
