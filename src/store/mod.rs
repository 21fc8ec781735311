//! The chunked on-disk scene store (spec: `format/`).
//!
//! A store is a directory:
//! ```text
//! STORE/MANIFEST            the one commit point: generations, their files, the scene file
//! STORE/LOCK                held (advisory lock) by the one process that writes
//! STORE/scene.mls           the scene graph, materials, lights, cameras
//! STORE/g0000/m000000.geom  geometry of mesh 0 in generation 0, and so on
//! ```
//! Files are written once and never changed. A stage writes its new files, fsyncs them and their
//! directory, then commits by replacing the manifest (write a temporary file, fsync, rename, fsync the
//! directory). A crash therefore leaves at most files that the manifest does not list; the next writer
//! removes them when it opens the store.

pub mod container;
pub mod manifest;
pub mod mesh;
pub mod meta;

use std::fs::{self, File};
use std::path::{Path, PathBuf};

use rayon::prelude::*;

pub use container::{ContainerReader, ContainerWriter, FileKind, CHUNK_ELEMENTS};
pub use manifest::{Generation, Manifest, MeshEntry, MeshStatus, STORE_VERSION};
pub use mesh::{GeometryMeta, MeshReader, MeshWriter, Primitive, UvOrigin, WriteStats};

use crate::error::{Error, IoContext, Result};
use crate::scene::Scene;

/// Name of the manifest file.
pub const MANIFEST: &str = "MANIFEST";
/// Name of the lock file.
pub const LOCK: &str = "LOCK";
/// Name of the scene file.
pub const SCENE_FILE: &str = "scene.mls";

/// An open store.
pub struct Store {
    dir: PathBuf,
    manifest: Manifest,
    scene: Scene,
    lock: Option<File>,
}

impl Store {
    /// Open an existing store for reading. Nothing in the directory is changed.
    pub fn open(dir: &Path) -> Result<Store> {
        let mpath = dir.join(MANIFEST);
        if !mpath.exists() {
            let what = if dir.is_dir() {
                "has no MANIFEST"
            } else {
                "does not exist"
            };
            return Err(Error::usage(format!(
                "{}: not a meshlight store ({what})",
                dir.display()
            )));
        }
        let manifest = Manifest::read(&mpath)?;
        let scene = manifest::read_scene(&dir.join(&manifest.scene))?;
        manifest.check_against(&scene, &mpath)?;
        Ok(Store {
            dir: dir.to_path_buf(),
            manifest,
            scene,
            lock: None,
        })
    }

    /// Open an existing store for writing: take the lock and remove what an interrupted writer left behind.
    pub fn open_for_write(dir: &Path) -> Result<Store> {
        let lock = take_lock(dir)?;
        let mut s = Store::open(dir)?;
        s.lock = Some(lock);
        s.remove_unlisted()?;
        Ok(s)
    }

    /// Create a new, empty store at `dir` for an import. The directory may not exist yet, or be empty, or
    /// hold an earlier store when `overwrite` is set, or an import that never committed. Nothing is visible
    /// as a store until the first generation is committed.
    pub fn create(dir: &Path, scene: Scene, overwrite: bool) -> Result<Store> {
        if dir.exists() && !dir.is_dir() {
            return Err(Error::usage(format!(
                "{}: exists and is not a directory",
                dir.display()
            )));
        }
        fs::create_dir_all(dir).at(dir)?;
        let lock = take_lock(dir)?;
        let has_manifest = dir.join(MANIFEST).exists();
        if has_manifest && !overwrite {
            return Err(Error::usage(format!(
                "{}: already holds a store (use --force to replace it)",
                dir.display()
            )));
        }
        let foreign: Vec<_> = fs::read_dir(dir)
            .at(dir)?
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| !is_store_name(n))
            .collect();
        if !foreign.is_empty() {
            return Err(Error::usage(format!(
                "{}: is not empty and not a store (found '{}'); refusing to write into it",
                dir.display(),
                foreign[0]
            )));
        }
        if has_manifest {
            fs::remove_file(dir.join(MANIFEST)).at(dir.join(MANIFEST))?;
            sync_dir(dir)?;
        }
        let mut s = Store {
            dir: dir.to_path_buf(),
            manifest: Manifest::new(SCENE_FILE),
            scene,
            lock: Some(lock),
        };
        s.remove_unlisted()?;
        Ok(s)
    }

    /// The store's directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The scene graph.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Replace the scene graph (only before the first commit, by the importer).
    pub fn scene_mut(&mut self) -> &mut Scene {
        &mut self.scene
    }

    /// A generation by id, or the latest complete one when `None`: a generation in which a mesh failed
    /// ([`Store::missing_meshes`]) is never `latest`, so that nothing builds on or exports it by default.
    pub fn generation(&self, id: Option<u32>) -> Result<&Generation> {
        let gens = &self.manifest.generations;
        match id {
            None => gens
                .iter()
                .rev()
                .find(|g| self.missing_meshes(g).is_empty())
                .ok_or_else(|| Error::usage(format!("{}: store has no complete generation", self.dir.display()))),
            Some(g) => gens.iter().find(|x| x.id == g).ok_or_else(|| {
                Error::usage(format!(
                    "{}: no generation {g} (the store has {})",
                    self.dir.display(),
                    gens.iter().map(|x| x.id.to_string()).collect::<Vec<_>>().join(", ")
                ))
            }),
        }
    }

    /// The meshes that failed in `g` although the import had them (the import's own failures are bad
    /// data of the scene and missing from every generation): `(mesh, why)`. A generation with any is
    /// incomplete.
    pub fn missing_meshes(&self, g: &Generation) -> Vec<(u32, String)> {
        let imported = self.manifest.generations.first();
        g.meshes
            .iter()
            .filter_map(|e| match &e.status {
                MeshStatus::Failed(why) => {
                    let had = imported
                        .and_then(|g0| g0.meshes.iter().find(|m| m.mesh == e.mesh))
                        .is_some_and(|m| m.status == MeshStatus::Ok);
                    had.then(|| (e.mesh, why.clone()))
                }
                _ => None,
            })
            .collect()
    }

    /// Open the geometry of one mesh entry.
    pub fn mesh_reader(&self, entry: &MeshEntry) -> Result<MeshReader> {
        let name = entry
            .geometry
            .as_ref()
            .ok_or_else(|| Error::usage(format!("mesh {} has no geometry in this generation", entry.mesh)))?;
        MeshReader::open(&self.dir.join(name))
    }

    /// Start a new generation; its files go into their own directory.
    pub fn begin_generation(&self, stage: &str, parent: Option<u32>, params: &str) -> Result<GenerationWriter> {
        self.writable()?;
        let id = self.manifest.generations.last().map_or(0, |g| g.id + 1);
        let rel = format!("g{id:04}");
        let dir = self.dir.join(&rel);
        fs::create_dir_all(&dir).at(&dir)?;
        Ok(GenerationWriter {
            generation: Generation {
                id,
                stage: stage.to_string(),
                parent,
                params: params.to_string(),
                meshes: Vec::new(),
            },
            rel,
            dir,
        })
    }

    /// Commit a generation: fsync its directory, write the scene file if this is the first commit, and
    /// replace the manifest.
    pub fn commit(&mut self, mut g: GenerationWriter) -> Result<u32> {
        self.writable()?;
        g.generation.meshes.sort_by_key(|m| m.mesh);
        // Writers do not fsync their files one by one (that would stall every file on the disk); all of
        // the generation's files are made durable here, before the manifest that lists them.
        let files: Vec<&String> = g
            .generation
            .meshes
            .iter()
            .flat_map(|m| [&m.geometry, &m.history, &m.importance])
            .flatten()
            .collect();
        files.par_iter().try_for_each(|f| {
            let p = self.dir.join(f);
            File::open(&p).and_then(|f| f.sync_all()).at(&p)
        })?;
        sync_dir(&g.dir)?;
        if self.manifest.generations.is_empty() {
            manifest::write_scene(&self.dir.join(&self.manifest.scene), &self.scene)?;
        }
        let id = g.generation.id;
        let mut next = self.manifest.clone();
        next.generations.push(g.generation);
        next.commit += 1;
        next.check_against(&self.scene, &self.dir.join(MANIFEST))?;
        next.write_atomic(&self.dir)?;
        self.manifest = next;
        Ok(id)
    }

    /// Attach importance files to an existing generation: `(mesh, relative name)` of files already
    /// written (by [`crate::importance::write`]) into the generation's directory. They are fsynced with
    /// their directories, their names go into the generation's [`MeshEntry::importance`], and the manifest
    /// is committed. A name that replaces an earlier one leaves the old file unlisted (the next writer
    /// removes it); files are never overwritten once listed, so callers pick new names for a new gathering.
    pub fn attach_importance(&mut self, generation: u32, files: Vec<(u32, String)>) -> Result<()> {
        self.writable()?;
        let mpath = self.dir.join(MANIFEST);
        let mut next = self.manifest.clone();
        let g = next
            .generations
            .iter_mut()
            .find(|g| g.id == generation)
            .ok_or_else(|| Error::usage(format!("{}: no generation {generation}", self.dir.display())))?;
        for (mesh, name) in &files {
            let e = g
                .meshes
                .iter_mut()
                .find(|e| e.mesh == *mesh)
                .ok_or_else(|| Error::usage(format!("generation {generation} has no mesh {mesh}")))?;
            if e.geometry.is_none() {
                return Err(Error::usage(format!(
                    "mesh {mesh} has no geometry in generation {generation}; it can have no importance"
                )));
            }
            e.importance = Some(name.clone());
        }
        // Names are checked (inside the store) before anything is opened by them.
        next.check_against(&self.scene, &mpath)?;
        files.par_iter().try_for_each(|(_, f)| {
            let p = self.dir.join(f);
            File::open(&p).and_then(|f| f.sync_all()).at(&p)
        })?;
        let mut dirs: Vec<PathBuf> = files
            .iter()
            .filter_map(|(_, f)| self.dir.join(f).parent().map(Path::to_path_buf))
            .collect();
        dirs.sort();
        dirs.dedup();
        for d in &dirs {
            sync_dir(d)?;
        }
        next.commit += 1;
        next.write_atomic(&self.dir)?;
        self.manifest = next;
        Ok(())
    }

    /// Total bytes of the files a generation lists.
    pub fn generation_bytes(&self, g: &Generation) -> u64 {
        g.meshes.iter().map(|m| m.file_bytes).sum()
    }

    fn writable(&self) -> Result<()> {
        if self.lock.is_none() {
            return Err(Error::usage(format!(
                "{}: store was opened read-only",
                self.dir.display()
            )));
        }
        Ok(())
    }

    /// Remove every file and generation directory the manifest does not list (what a crash left behind).
    fn remove_unlisted(&mut self) -> Result<()> {
        let listed = self.manifest.listed_files();
        for e in fs::read_dir(&self.dir).at(&self.dir)? {
            let e = e.at(&self.dir)?;
            let name = e.file_name().to_string_lossy().into_owned();
            let path = e.path();
            if name == MANIFEST || name == LOCK || listed.contains(&name) {
                continue;
            }
            if path.is_dir() && is_generation_dir(&name) {
                let mut any = false;
                for f in fs::read_dir(&path).at(&path)? {
                    let f = f.at(&path)?;
                    let rel = format!("{name}/{}", f.file_name().to_string_lossy());
                    if listed.contains(&rel) {
                        any = true;
                    } else {
                        fs::remove_file(f.path()).at(f.path())?;
                    }
                }
                if !any {
                    fs::remove_dir(&path).at(&path)?;
                }
            } else if is_store_name(&name) && path.is_file() {
                fs::remove_file(&path).at(&path)?;
            }
        }
        Ok(())
    }
}

/// A generation being written: its files go to `dir`, its entries are added as meshes finish.
pub struct GenerationWriter {
    generation: Generation,
    rel: String,
    dir: PathBuf,
}

impl GenerationWriter {
    /// The generation's id.
    pub fn id(&self) -> u32 {
        self.generation.id
    }

    /// Path (absolute, relative to the store) of a new file for `mesh` with extension `ext`.
    pub fn file(&self, mesh: u32, ext: &str) -> (PathBuf, String) {
        let name = format!("m{mesh:06}.{ext}");
        (self.dir.join(&name), format!("{}/{name}", self.rel))
    }

    /// Replace the stage's parameters (for what is known only once the meshes are done).
    pub fn set_params(&mut self, params: &str) {
        self.generation.params = params.to_string();
    }

    /// Add a finished mesh.
    pub fn add(&mut self, entry: MeshEntry) {
        self.generation.meshes.push(entry);
    }

    /// Create a geometry writer for `mesh`, and remember its relative name for [`Self::add_geometry`].
    pub fn mesh_writer(&self, mesh: u32, name: &str) -> Result<MeshWriter> {
        MeshWriter::create(&self.file(mesh, "geom").0, name)
    }

    /// Finish a geometry writer and add its entry. Returns the metadata and stats.
    pub fn add_geometry(&mut self, mesh: u32, w: MeshWriter) -> Result<(GeometryMeta, WriteStats)> {
        let (entry, meta, stats) = self.finish_geometry(mesh, w, None)?;
        self.add(entry);
        Ok((meta, stats))
    }

    /// Finish a geometry writer made by [`Self::mesh_writer`] and make its entry (with the relative name
    /// of its collapse history, if any) without adding it, so that parallel tasks can finish meshes and
    /// the entries be added afterwards.
    pub fn finish_geometry(
        &self,
        mesh: u32,
        w: MeshWriter,
        history: Option<String>,
    ) -> Result<(MeshEntry, GeometryMeta, WriteStats)> {
        let (meta, stats, bytes) = w.finish()?;
        let entry = MeshEntry {
            mesh,
            geometry: Some(self.file(mesh, "geom").1),
            vertex_count: meta.vertex_count,
            triangle_count: meta.triangle_count,
            file_bytes: bytes,
            status: MeshStatus::Ok,
            history,
            importance: None,
        };
        Ok((entry, meta, stats))
    }
}

fn is_generation_dir(name: &str) -> bool {
    name.len() == 5 && name.starts_with('g') && name[1..].bytes().all(|b| b.is_ascii_digit())
}

/// Names a store may hold: what a writer is allowed to remove or replace.
fn is_store_name(name: &str) -> bool {
    name == MANIFEST
        || name == LOCK
        || name == SCENE_FILE
        || name.starts_with("MANIFEST.tmp")
        || is_generation_dir(name)
}

fn take_lock(dir: &Path) -> Result<File> {
    let p = dir.join(LOCK);
    let f = fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&p)
        .at(&p)?;
    match f.try_lock() {
        Ok(()) => Ok(f),
        Err(fs::TryLockError::WouldBlock) => Err(Error::usage(format!(
            "{}: another meshlight process is writing this store",
            dir.display()
        ))),
        Err(fs::TryLockError::Error(e)) => Err(Error::io(&p, e)),
    }
}

/// fsync a directory so that the names created in it are durable.
pub fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir).and_then(|d| d.sync_all()).at(dir)
}
