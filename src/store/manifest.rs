//! The manifest: the store's one commit point (spec: `format/manifest.md`), and the scene file.

use std::collections::HashSet;
use std::fs;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::container::{ContainerReader, ContainerWriter, FileKind};
use super::{meta, sync_dir, MANIFEST};
use crate::error::{Error, IoContext, Result};
use crate::scene::Scene;

/// Version of the store layout (manifest, scene and geometry metadata). Bumped on any change of a
/// metadata struct or of what a file holds; readers reject newer versions and read every older one
/// ([`OLDEST_STORE_VERSION`]).
///
/// Version 2: geometry files of kind `Geometry2` (sources and extra attributes), the scene's textures,
/// samplers, images and kept glTF JSON, and the scene data file.
/// Version 3: importance files of kind `Importance2` (estimates weighted by sharpness, `D_mean`).
/// Version 4: small files packed, named `gNNNN/pNNNNNN.pack#OFFSET+LEN` ([`super::pack`]); the manifest's
/// and the scene file's metadata compressed in a stream, the metadata block holding the version alone.
/// Version 5: the files of task attempts in their own folders, `gNNNN/wTOKEN/...`, and task records,
/// `gNNNN/wTOKEN.task` of kind `TaskRecord` ([`super::task`], `format/tasks.md`).
/// Version 6: importance files with the estimates counted one each, `C_T` (stream 4,
/// `format/importance.md`).
pub const STORE_VERSION: u32 = 6;

/// The oldest store version this build reads.
pub const OLDEST_STORE_VERSION: u32 = 1;

fn check_version(path: &Path, version: u32) -> Result<()> {
    if (OLDEST_STORE_VERSION..=STORE_VERSION).contains(&version) {
        Ok(())
    } else {
        Err(Error::version(path, version, STORE_VERSION))
    }
}

/// The manifest's metadata.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub store_version: u32,
    /// Incremented by every commit.
    pub commit: u64,
    /// Relative name of the scene file.
    pub scene: String,
    /// Generations in the order they were made; ids increase.
    pub generations: Vec<Generation>,
}

/// One generation: the geometry of every mesh after one stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Generation {
    pub id: u32,
    /// The stage that made it: `import`, `predecimate`, `reduce`, `refine`.
    pub stage: String,
    /// The generation it was made from.
    pub parent: Option<u32>,
    /// The stage's parameters as JSON, so a later run can tell whether finished work still fits.
    pub params: String,
    /// One entry per mesh of the scene, in mesh order.
    pub meshes: Vec<MeshEntry>,
}

/// One mesh in one generation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeshEntry {
    pub mesh: u32,
    /// Relative name of the geometry file (none if the mesh failed or was culled).
    pub geometry: Option<String>,
    pub vertex_count: u64,
    pub triangle_count: u64,
    pub file_bytes: u64,
    pub status: MeshStatus,
    /// Relative name of the collapse history that made this geometry from the original (none for the
    /// import, and for meshes that were not reduced).
    pub history: Option<String>,
    /// Relative name of the importance gathered on this geometry, if any.
    pub importance: Option<String>,
}

impl Generation {
    /// Whether a stage is still writing it (or was, when it was interrupted): it has pending meshes.
    pub fn in_progress(&self) -> bool {
        self.meshes.iter().any(|m| m.status == MeshStatus::Pending)
    }
}

impl MeshEntry {
    /// The names of the files the entry lists: geometry, collapse history, importance.
    pub fn files(&self) -> impl Iterator<Item = &String> {
        [&self.geometry, &self.history, &self.importance].into_iter().flatten()
    }

    /// The entry of a mesh that has no geometry in this generation (it failed or was culled).
    pub fn without_geometry(mesh: u32, status: MeshStatus) -> MeshEntry {
        MeshEntry {
            mesh,
            geometry: None,
            vertex_count: 0,
            triangle_count: 0,
            file_bytes: 0,
            status,
            history: None,
            importance: None,
        }
    }
}

/// What happened to a mesh in a generation.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum MeshStatus {
    Ok,
    /// Dropped on purpose (e.g. `--cull-invisible`).
    Culled,
    /// Failed; the message says why. The batch went on without it.
    Failed(String),
    /// Not written yet: the generation is one a stage is still writing (or was writing when it was
    /// interrupted), committed in batches so that a resumed stage redoes only these meshes. A generation
    /// with a pending mesh is in progress: never `latest`, never exported, never built on.
    Pending,
}

impl Manifest {
    /// An empty manifest.
    pub fn new(scene: &str) -> Manifest {
        Manifest {
            store_version: STORE_VERSION,
            commit: 0,
            scene: scene.to_string(),
            generations: Vec::new(),
        }
    }

    /// Read and check a manifest file.
    pub fn read(path: &Path) -> Result<Manifest> {
        let r = ContainerReader::open(path, FileKind::Manifest)?;
        let version = read_version(path, r.meta())?;
        check_version(path, version)?;
        let m: Manifest = meta::decode(path, &metadata_of(path, &r, version)?)?;
        Ok(m)
    }

    /// Every file name (relative to the store) the manifest lists.
    pub fn listed_files(&self) -> HashSet<String> {
        let mut s: HashSet<String> = self
            .generations
            .iter()
            .flat_map(|g| g.meshes.iter())
            .flat_map(MeshEntry::files)
            .map(|f| super::pack::file_of(f).to_string())
            .collect();
        s.insert(self.scene.clone());
        // The scene data file, whether or not the scene has one (listing a name protects it).
        s.insert(super::SCENE_DATA_FILE.to_string());
        s
    }

    /// Check that the manifest is consistent with itself and the scene (ids increase, one entry per mesh,
    /// file names stay inside the store).
    pub fn check_against(&self, scene: &Scene, path: &Path) -> Result<()> {
        let bad = |msg: String| Err(Error::corrupt(path, msg));
        let mut last = None;
        for g in &self.generations {
            if last.is_some_and(|l| g.id <= l) {
                return bad(format!("generation ids do not increase at {}", g.id));
            }
            last = Some(g.id);
            if g.meshes.len() != scene.meshes.len() || g.meshes.iter().enumerate().any(|(i, m)| m.mesh as usize != i) {
                return bad(format!(
                    "generation {} does not list each of the {} meshes once",
                    g.id,
                    scene.meshes.len()
                ));
            }
        }
        self.check_names(path)
    }

    /// Check that every file name the manifest holds stays inside the store (before any is opened).
    pub fn check_names(&self, path: &Path) -> Result<()> {
        let names = self
            .generations
            .iter()
            .flat_map(|g| g.meshes.iter())
            .flat_map(MeshEntry::files)
            .chain(std::iter::once(&self.scene));
        for f in names {
            let Some((file, _)) = super::pack::parse(f) else {
                return Err(Error::corrupt(
                    path,
                    format!("'{f}' is not a file or a pack member's name"),
                ));
            };
            if !safe_name(file) {
                return Err(Error::corrupt(path, format!("file name '{f}' leaves the store")));
            }
        }
        Ok(())
    }

    /// Write the manifest atomically: temporary file, fsync, rename over the old one, fsync the directory.
    pub fn write_atomic(&self, dir: &Path) -> Result<()> {
        let tmp = dir.join(format!("{MANIFEST}.tmp"));
        let mut w = ContainerWriter::create(&tmp, FileKind::Manifest)?;
        // A store of an older version that is written to becomes this version's: every file it lists
        // says its own layout through its kind, and the new ones are this version's.
        let current = Manifest {
            store_version: STORE_VERSION,
            ..self.clone()
        };
        w.write_stream(STREAM_METADATA, &meta::encode(&current))?;
        w.finish_synced(&STORE_VERSION.to_le_bytes())?;
        let dst = dir.join(MANIFEST);
        fs::rename(&tmp, &dst).at(&dst)?;
        sync_dir(dir)
    }
}

/// The stream that holds the metadata of the manifest and the scene file from store version 4 on,
/// compressed like bulk data: a scene of 100,000 meshes has a manifest of 7 MB and a scene of 8 MB as
/// raw bincode, and the manifest is written again by every commit. The metadata block holds only the
/// store version then.
const STREAM_METADATA: u32 = 0;

/// The metadata of a manifest or scene file of `version`: the compressed stream from version 4 on, the
/// metadata block before.
fn metadata_of(path: &Path, r: &ContainerReader, version: u32) -> Result<Vec<u8>> {
    if version < 4 {
        return Ok(r.meta().to_vec());
    }
    if r.meta().len() != 4 || r.toc().iter().any(|e| e.stream != STREAM_METADATA) {
        return Err(Error::corrupt(path, "metadata is not one stream after the version"));
    }
    r.read_stream::<u8>(STREAM_METADATA)
}

/// The version is the first field of every metadata struct that carries one: read it alone first, so an
/// unknown version is reported as such instead of as a decoding failure.
fn read_version(path: &Path, meta_bytes: &[u8]) -> Result<u32> {
    if meta_bytes.len() < 4 {
        return Err(Error::corrupt(path, "metadata too short"));
    }
    Ok(u32::from_le_bytes(meta_bytes[..4].try_into().expect("4 bytes")))
}

fn safe_name(name: &str) -> bool {
    !name.is_empty()
        && !name.starts_with('/')
        && name.split('/').all(|c| !c.is_empty() && c != "." && c != "..")
        && !name.contains('\\')
}

#[derive(Serialize, Deserialize)]
struct SceneFile {
    store_version: u32,
    scene: Scene,
}

/// Write the scene file.
pub fn write_scene(path: &Path, scene: &Scene) -> Result<()> {
    let mut w = ContainerWriter::create(path, FileKind::Scene)?;
    let bytes = meta::encode(&SceneFile {
        store_version: STORE_VERSION,
        scene: scene.clone(),
    });
    w.write_stream(STREAM_METADATA, &bytes)?;
    w.finish_synced(&STORE_VERSION.to_le_bytes())?;
    Ok(())
}

/// Read and check the scene file.
pub fn read_scene(path: &Path) -> Result<Scene> {
    let r = ContainerReader::open(path, FileKind::Scene)?;
    let version = read_version(path, r.meta())?;
    check_version(path, version)?;
    let bytes = metadata_of(path, &r, version)?;
    let scene = if version == 1 {
        meta::decode::<v1::SceneFile>(path, &bytes)?.scene.into()
    } else {
        meta::decode::<SceneFile>(path, &bytes)?.scene
    };
    scene.validate().map_err(|m| Error::corrupt(path, m))?;
    Ok(scene)
}

/// Store version 1's scene, still read: it had no textures, samplers, images or kept glTF JSON.
mod v1 {
    use serde::Deserialize;

    use crate::scene::{self, AlphaMode, Camera, Light, Mesh, Node};

    #[derive(Deserialize)]
    pub(super) struct SceneFile {
        #[allow(dead_code)] // read first, on its own
        store_version: u32,
        pub(super) scene: Scene,
    }

    #[derive(Deserialize)]
    pub(super) struct Scene {
        meshes: Vec<Mesh>,
        nodes: Vec<Node>,
        roots: Vec<u32>,
        materials: Vec<Material>,
        lights: Vec<Light>,
        cameras: Vec<Camera>,
    }

    #[derive(Deserialize)]
    struct Material {
        name: Option<String>,
        base_color: [f32; 4],
        metallic: f32,
        roughness: f32,
        emissive: [f32; 3],
        emissive_strength: f32,
        transmission: f32,
        ior: f32,
        double_sided: bool,
        alpha_mode: AlphaMode,
        alpha_cutoff: Option<f32>,
    }

    impl From<Scene> for scene::Scene {
        fn from(s: Scene) -> scene::Scene {
            let materials = s.materials.into_iter().map(|m| scene::Material {
                name: m.name,
                base_color: m.base_color,
                metallic: m.metallic,
                roughness: m.roughness,
                emissive: m.emissive,
                emissive_strength: m.emissive_strength,
                transmission: m.transmission,
                ior: m.ior,
                double_sided: m.double_sided,
                alpha_mode: m.alpha_mode,
                alpha_cutoff: m.alpha_cutoff,
                ..Default::default()
            });
            scene::Scene {
                meshes: s.meshes,
                nodes: s.nodes,
                roots: s.roots,
                materials: materials.collect(),
                lights: s.lights,
                cameras: s.cameras,
                ..Default::default()
            }
        }
    }
}
