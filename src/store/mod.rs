//! The chunked on-disk scene store (spec: `format/`).
//!
//! A store is a directory:
//! ```text
//! STORE/MANIFEST            the one commit point: generations, their files, the scene file
//! STORE/LOCK                held (advisory lock) by the one process that writes
//! STORE/scene.mls           the scene graph, materials, textures, lights, cameras
//! STORE/scene-data.mls      images and the accessors of skins and animations (when the scene has any)
//! STORE/g0000/m000000.geom  geometry of mesh 0 in generation 0, and so on
//! STORE/g0000/p000000.pack  small files of generation 0, back to back ([`pack`])
//! ```
//! Files are written once and never changed. A stage writes its new files, fsyncs them and their
//! directory, then commits by replacing the manifest (write a temporary file, fsync, rename, fsync the
//! directory). A crash therefore leaves at most files that the manifest does not list; the next writer
//! removes them when it opens the store: only files with the store's own names, never a user's file, and
//! never through a symbolic link. A store entry that is a link is refused by readers and writers alike
//! ([`safefs`]). How an import builds a store beside its place and moves it in, safely at every instant,
//! is [`place`].

pub mod container;
pub mod data;
pub mod manifest;
pub mod mesh;
pub mod meta;
pub mod pack;
pub mod place;
pub mod safefs;
pub mod task;

use std::fs::{self, File};
use std::path::{Path, PathBuf};

use rayon::prelude::*;

pub use container::{ContainerReader, ContainerWriter, FileKind, CHUNK_ELEMENTS};
pub use data::{DataReader, DataWriter};
pub use manifest::{Generation, Manifest, MeshEntry, MeshStatus, STORE_VERSION};
pub use mesh::{Attribute, Component, GeometryMeta, MeshReader, MeshWriter, Primitive, UvOrigin, WriteStats};
pub use pack::{Finished, Located};

use crate::error::{Error, Hint, IoContext, Result};
use crate::scene::Scene;

/// Name of the manifest file.
pub const MANIFEST: &str = "MANIFEST";
/// Name of the lock file.
pub const LOCK: &str = "LOCK";
/// Name of the scene file.
pub const SCENE_FILE: &str = "scene.mls";
/// The scene data file: images and kept accessors, one blob per stream (kind `SceneData`).
pub const SCENE_DATA_FILE: &str = "scene-data.mls";

/// An open store.
pub struct Store {
    dir: PathBuf,
    manifest: Manifest,
    scene: Scene,
    lock: Option<File>,
    /// The packs opened for reading.
    packs: pack::Packs,
}

impl Store {
    /// Open an existing store for reading. Nothing in the directory is changed, except that a store left
    /// beside its place by an interrupted `import --force` is put back first ([`place::recover`]). The
    /// store's entries (manifest, scene file, generation folders, and each file as it is read) must not
    /// be symbolic links.
    pub fn open(dir: &Path) -> Result<Store> {
        place::recover(dir, false)?;
        let mpath = dir.join(MANIFEST);
        if safefs::kind(&mpath)?.is_none() {
            return Err(not_a_store(dir));
        }
        safefs::expect_file(&mpath)?;
        let manifest = Manifest::read(&mpath)?;
        manifest.check_names(&mpath)?;
        let spath = dir.join(&manifest.scene);
        if let Some((folder, _)) = manifest.scene.rsplit_once('/') {
            check_folders(dir, folder)?;
        }
        safefs::expect_file(&spath)?;
        let scene = manifest::read_scene(&spath)?;
        manifest.check_against(&scene, &mpath)?;
        let mut folders: Vec<&str> = manifest
            .generations
            .iter()
            .flat_map(|g| g.meshes.iter())
            .flat_map(MeshEntry::files)
            .filter_map(|f| f.rsplit_once('/').map(|(d, _)| d))
            .collect();
        folders.sort_unstable();
        folders.dedup();
        for f in folders {
            check_folders(dir, f)?;
        }
        Ok(Store {
            dir: dir.to_path_buf(),
            manifest,
            scene,
            lock: None,
            packs: Default::default(),
        })
    }

    /// Open an existing store for writing: take the lock and remove what an interrupted writer left behind
    /// (only meshlight's own files; a store entry that is a symbolic link is an error naming it).
    pub fn open_for_write(dir: &Path) -> Result<Store> {
        place::recover(dir, true)?;
        if safefs::kind(&dir.join(MANIFEST))?.is_none() {
            // No LOCK is created in a folder that is not a store.
            return Err(not_a_store(dir));
        }
        let lock = place::lock(dir, "another meshlight process is writing this store")?;
        let mut s = Store::open(dir)?;
        s.lock = Some(lock);
        s.remove_unlisted()?;
        Ok(s)
    }

    /// Create a new, empty store at `dir`. The directory may not exist yet, or be empty, or hold an
    /// earlier store when `overwrite` is set (a valid manifest, and nothing that is not meshlight's), or an
    /// import that never committed. Nothing is visible as a store until the first generation is committed.
    pub fn create(dir: &Path, scene: Scene, overwrite: bool) -> Result<Store> {
        if dir.exists() && !dir.is_dir() {
            return Err(Error::usage(format!(
                "{}: exists and is not a directory",
                dir.display()
            )));
        }
        fs::create_dir_all(dir).at(dir)?;
        let lock = place::lock(dir, "another meshlight process is writing this store")?;
        Store::create_locked(dir, scene, overwrite, lock)
    }

    /// [`Store::create`] in an import's staging folder, under the staging's lock.
    pub fn create_staged(staging: &place::Staging, scene: Scene) -> Result<Store> {
        Store::create_locked(staging.path(), scene, false, staging.lock_handle()?)
    }

    fn create_locked(dir: &Path, scene: Scene, overwrite: bool, lock: File) -> Result<Store> {
        let mpath = dir.join(MANIFEST);
        if safefs::kind(&mpath)?.is_some() {
            if !overwrite {
                return Err(Error::usage(format!("{}: already holds a store", dir.display())).with_hint(Hint::Force));
            }
            if !place::is_store(dir) {
                return Err(Error::usage(format!(
                    "{}: is not empty and not a store (its MANIFEST is not meshlight's); refusing to write into it",
                    dir.display()
                )));
            }
        }
        // Everything in the folder must be meshlight's (else nothing is removed). It is all removed but
        // the lock, `MANIFEST` first (it sorts before every other name), so an interrupted clear-up
        // leaves no store that lists missing files.
        place::clear(dir)?;
        Ok(Store {
            dir: dir.to_path_buf(),
            manifest: Manifest::new(SCENE_FILE),
            scene,
            lock: Some(lock),
            packs: Default::default(),
        })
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

    /// The scene data file (images, kept accessors), checked against the scene's blob lengths; none when
    /// the scene has no blobs.
    pub fn data(&self) -> Result<Option<DataReader>> {
        if self.scene.blobs.is_empty() {
            return Ok(None);
        }
        DataReader::open(&self.dir.join(SCENE_DATA_FILE), &self.scene.blobs).map(Some)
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
                .ok_or_else(|| Error::state(format!("{}: store has no complete generation", self.dir.display()))),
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
                MeshStatus::Pending => Some((e.mesh, "not written yet: its stage was interrupted".to_string())),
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
            .ok_or_else(|| Error::state(format!("mesh {} has no geometry in this generation", entry.mesh)))?;
        MeshReader::open_located(&self.locate(name)?)
    }

    /// Where the file of a manifest name is: a file of the store or a member of one of its packs.
    pub fn locate(&self, rel: &str) -> Result<Located> {
        self.packs.attach(Located::in_store(&self.dir, rel)?)
    }

    /// Start a new generation; its files go into their own directory.
    pub fn begin_generation(&self, stage: &str, parent: Option<u32>, params: &str) -> Result<GenerationWriter> {
        self.writable()?;
        self.packs.forget();
        let id = self.manifest.generations.last().map_or(0, |g| g.id + 1);
        let rel = format!("g{id:04}");
        let dir = self.generation_dir(&rel)?;
        Ok(GenerationWriter {
            packs: pack::Packer::new(&dir, &rel, []),
            generation: Generation {
                id,
                stage: stage.to_string(),
                parent,
                params: params.to_string(),
                meshes: Vec::new(),
            },
            rel,
            dir,
            commits: 0,
            at: Default::default(),
            attempt: None,
        })
    }

    /// The generation in progress (with [`MeshStatus::Pending`] meshes) that a stage of `stage` from
    /// `parent` left, whose parameters `same` accepts: a writer that goes on with it. Its finished meshes
    /// are its entries; the pending ones are left to the caller.
    pub fn resume_generation(
        &self,
        stage: &str,
        parent: Option<u32>,
        same: impl Fn(&Generation) -> bool,
    ) -> Result<Option<GenerationWriter>> {
        self.writable()?;
        self.packs.forget();
        let Some(g) = self
            .manifest
            .generations
            .iter()
            .find(|g| g.stage == stage && g.parent == parent && g.in_progress() && same(g))
        else {
            return Ok(None);
        };
        let rel = format!("g{:04}", g.id);
        let dir = self.dir.join(&rel);
        fs::create_dir_all(&dir).at(&dir)?;
        safefs::expect_dir(&dir)?;
        let mut generation = g.clone();
        generation.meshes.retain(|m| m.status != MeshStatus::Pending);
        let at = generation.meshes.iter().enumerate().map(|(i, m)| (m.mesh, i)).collect();
        let listed = generation.meshes.iter().flat_map(MeshEntry::files).map(String::as_str);
        let packs = pack::Packer::new(&dir, &rel, listed);
        Ok(Some(GenerationWriter {
            packs,
            generation,
            rel,
            dir,
            commits: 0,
            at,
            attempt: None,
        }))
    }

    /// Commit the meshes of `g` finished so far (`done`), and the others as [`MeshStatus::Pending`], with
    /// `params` (the stage's outcome so far): a stage interrupted after this keeps them. The files listed
    /// here for the first time (`new_files`), and their folder, are made durable first; `seq` counts the
    /// progress commits of `g` made before this one. Takes `&self` so that workers can call it while they
    /// share the store; the final [`Store::commit`] brings the store's own manifest up to date.
    pub fn commit_progress(
        &self,
        g: &GenerationWriter,
        params: String,
        done: &[MeshEntry],
        new_files: &[String],
        seq: u64,
    ) -> Result<()> {
        self.writable()?;
        self.sync_files(new_files, &g.dir)?;
        let mut meshes: Vec<MeshEntry> = (0..self.scene.meshes.len() as u32)
            .map(|i| MeshEntry::without_geometry(i, MeshStatus::Pending))
            .collect();
        for e in done {
            if let Some(m) = meshes.get_mut(e.mesh as usize) {
                *m = e.clone();
            }
        }
        let generation = Generation {
            id: g.generation.id,
            stage: g.generation.stage.clone(),
            parent: g.generation.parent,
            params,
            meshes,
        };
        self.next_manifest(generation, seq).map(drop)
    }

    /// Make `files` (relative names) and their generation folder `dir` durable. Writers do not fsync
    /// their files one by one (that would stall every file on the disk); the commit that lists them does.
    fn sync_files<'a>(&self, files: impl IntoIterator<Item = &'a String>, dir: &Path) -> Result<()> {
        // Members of one pack are synced with it, once.
        let mut files: Vec<&str> = files.into_iter().map(|f| pack::file_of(f)).collect();
        files.sort_unstable();
        files.dedup();
        files.par_iter().try_for_each(|f| {
            let p = self.dir.join(f);
            safefs::open_read(&p)?.sync_all().at(&p)
        })?;
        sync_dir(dir)
    }

    /// Write the manifest with `generation` added (replacing one in progress of its id), `progress`
    /// progress commits of it after the current one; returns it.
    fn next_manifest(&self, generation: Generation, progress: u64) -> Result<Manifest> {
        let mut next = self.manifest.clone();
        next.generations.retain(|x| x.id != generation.id);
        next.generations.push(generation);
        next.generations.sort_by_key(|x| x.id);
        next.commit += 1 + progress;
        next.check_against(&self.scene, &self.dir.join(MANIFEST))?;
        next.write_atomic(&self.dir)?;
        Ok(next)
    }

    /// Commit a generation: fsync its directory, write the scene file if this is the first commit, and
    /// replace the manifest. A generation in progress of the same id is replaced.
    pub fn commit(&mut self, mut g: GenerationWriter) -> Result<u32> {
        self.writable()?;
        g.generation.meshes.sort_by_key(|m| m.mesh);
        // All of the generation's files are made durable here, before the manifest that lists them.
        let files = g.generation.meshes.iter().flat_map(MeshEntry::files);
        self.sync_files(files, &g.dir)?;
        if self.manifest.generations.is_empty() {
            manifest::write_scene(&self.dir.join(&self.manifest.scene), &self.scene)?;
        }
        let id = g.generation.id;
        self.manifest = self.next_manifest(g.generation, g.commits)?;
        Ok(id)
    }

    /// Keep only the generations in `keep` (and generation 0, the import every other one is made from),
    /// commit, and remove the files no kept generation lists (files are shared between generations: a
    /// file goes only with the last generation listing it). Returns the bytes of the files removed.
    pub fn retain_generations(&mut self, keep: &[u32]) -> Result<u64> {
        self.writable()?;
        let mut next = self.manifest.clone();
        next.generations.retain(|g| g.id == 0 || keep.contains(&g.id));
        if let Some(g) = next
            .generations
            .iter()
            .find(|g| g.parent.is_some_and(|p| !next.generations.iter().any(|k| k.id == p)))
        {
            return Err(Error::state(format!(
                "{}: generation {} is kept but not generation {} it was made from",
                self.dir.display(),
                g.id,
                g.parent.unwrap_or_default()
            )));
        }
        let kept = next.listed_files();
        let freed: u64 = self
            .manifest
            .listed_files()
            .difference(&kept)
            .filter_map(|f| fs::symlink_metadata(self.dir.join(f)).ok())
            .map(|m| m.len())
            .sum();
        next.commit += 1;
        next.check_against(&self.scene, &self.dir.join(MANIFEST))?;
        next.write_atomic(&self.dir)?;
        self.manifest = next;
        self.remove_unlisted()?;
        Ok(freed)
    }

    /// Total bytes of the files a generation lists.
    pub fn generation_bytes(&self, g: &Generation) -> u64 {
        g.meshes.iter().map(|m| m.file_bytes).sum()
    }

    fn writable(&self) -> Result<()> {
        if self.lock.is_none() {
            return Err(Error::internal(format!(
                "{}: store was opened read-only",
                self.dir.display()
            )));
        }
        Ok(())
    }

    /// Remove what a crash left behind: every file of the store's own names that the manifest does not
    /// list, and generation folders left empty. Nothing else is touched (a user's file in the store stays),
    /// no link is followed, and an entry with a store name that is a link is an error naming it.
    fn remove_unlisted(&mut self) -> Result<()> {
        self.packs.forget();
        let listed = self.manifest.listed_files();
        let top = safefs::Dir::open_following(&self.dir)?;
        let mut names: Vec<_> = fs::read_dir(&self.dir)
            .at(&self.dir)?
            .map(|e| e.map(|e| e.file_name()))
            .collect::<std::io::Result<_>>()
            .at(&self.dir)?;
        names.sort();
        for os in names {
            let Some(name) = os.to_str() else { continue };
            if !place::is_store_name(name) && !listed.contains(name) {
                continue;
            }
            let path = self.dir.join(name);
            let Some(t) = safefs::kind(&path)? else { continue };
            if t.is_symlink() {
                return Err(safefs::link_error(&path));
            }
            if name == MANIFEST || name == LOCK || listed.contains(name) {
                continue;
            }
            if place::is_generation_dir(name) && t.is_dir() {
                let d = safefs::Dir::open(&path)?;
                let mut keep = false;
                let mut inner: Vec<_> = fs::read_dir(&path)
                    .at(&path)?
                    .map(|e| e.map(|e| e.file_name()))
                    .collect::<std::io::Result<_>>()
                    .at(&path)?;
                inner.sort();
                // Task attempts and their records stay while their generation is in progress: the tasks
                // may still be writing, and the committer folds the records ([`task`]).
                let tasks_open = name[1..]
                    .parse::<u32>()
                    .is_ok_and(|id| self.manifest.generations.iter().any(|g| g.id == id && g.in_progress()));
                for f in inner {
                    let fp = path.join(&f);
                    let ft = safefs::kind(&fp)?;
                    if ft.is_some_and(|t| t.is_symlink()) {
                        return Err(safefs::link_error(&fp));
                    }
                    let fname = f.to_str().unwrap_or("");
                    let is_file = ft.is_some_and(|t| t.is_file());
                    if task::is_attempt_name(fname) && ft.is_some_and(|t| t.is_dir()) {
                        if tasks_open || !self.remove_unlisted_in(&listed, &format!("{name}/{fname}"))? {
                            keep = true;
                        } else {
                            d.remove(&f, true)?;
                        }
                        continue;
                    }
                    let ours = is_file && (place::is_generation_file(fname) || task::is_record_name(fname));
                    let open_record = tasks_open && task::is_record_name(fname);
                    if ours && !open_record && !listed.contains(&format!("{name}/{fname}")) {
                        d.remove(&f, false)?;
                    } else {
                        keep = true;
                    }
                }
                if !keep {
                    top.remove(&os, true)?;
                }
            } else if name.starts_with("MANIFEST.tmp") && t.is_file() {
                top.remove(&os, false)?;
            }
        }
        Ok(())
    }
}

impl Store {
    /// The generation folder `rel` (`gNNNN`), made if it is not there, and never a link.
    fn generation_dir(&self, rel: &str) -> Result<PathBuf> {
        let dir = self.dir.join(rel);
        match fs::create_dir(&dir) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(Error::io(&dir, e)),
        }
        // Never write through a link (remove_unlisted refuses one at open; this closes the gap after it).
        safefs::expect_dir(&dir)?;
        Ok(dir)
    }

    /// Remove the unlisted store files in the folder `rel` (an attempt's folder in a generation folder,
    /// [`task`]); returns whether it is empty now. A link in it is an error; anything else stays.
    fn remove_unlisted_in(&self, listed: &std::collections::HashSet<String>, rel: &str) -> Result<bool> {
        let path = self.dir.join(rel);
        let d = safefs::Dir::open(&path)?;
        let mut empty = true;
        for e in fs::read_dir(&path).at(&path)? {
            let f = e.at(&path)?.file_name();
            let fp = path.join(&f);
            let ft = safefs::kind(&fp)?;
            if ft.is_some_and(|t| t.is_symlink()) {
                return Err(safefs::link_error(&fp));
            }
            let fname = f.to_str().unwrap_or("");
            let ours = ft.is_some_and(|t| t.is_file()) && place::is_generation_file(fname);
            if ours && !listed.contains(&format!("{rel}/{fname}")) {
                d.remove(&f, false)?;
            } else {
                empty = false;
            }
        }
        Ok(empty)
    }
}

/// A generation being written: its files go to `dir`, its entries are added as meshes finish.
pub struct GenerationWriter {
    generation: Generation,
    rel: String,
    dir: PathBuf,
    /// Progress commits made of it so far ([`Store::commit_progress`]), so that commit numbers increase.
    commits: u64,
    /// Where each mesh's entry is in `generation.meshes`: [`Self::add`] replaces an entry in constant time
    /// (a scene of 100,000 small meshes made a linear search per mesh the import's largest cost).
    at: std::collections::HashMap<u32, usize>,
    /// The generation's packs of small files.
    packs: pack::Packer,
    /// The task attempt writing (its folder is `dir`), for a writer of one task of many ([`task`]).
    attempt: Option<String>,
}

impl GenerationWriter {
    /// The meshes finished (in a generation resumed by [`Store::resume_generation`], those committed
    /// before), and the parameters.
    pub fn generation(&self) -> &Generation {
        &self.generation
    }

    /// Record that `n` progress commits were made of this generation.
    pub fn set_progress_commits(&mut self, n: u64) {
        self.commits = n;
    }

    /// The generation's id.
    pub fn id(&self) -> u32 {
        self.generation.id
    }

    /// The folder its files go to, relative to the store (`gNNNN`, or a task attempt's `gNNNN/wTOKEN`).
    pub fn rel(&self) -> &str {
        &self.rel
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

    /// Add a finished mesh (replacing its entry, in a resumed generation that has one).
    pub fn add(&mut self, entry: MeshEntry) {
        match self.at.get(&entry.mesh) {
            Some(&i) => self.generation.meshes[i] = entry,
            None => {
                self.at.insert(entry.mesh, self.generation.meshes.len());
                self.generation.meshes.push(entry);
            }
        }
    }

    /// Create a geometry writer for `mesh` (packed when it stays small), for [`Self::add_geometry`].
    pub fn mesh_writer(&self, mesh: u32, name: &str) -> Result<MeshWriter> {
        MeshWriter::create_packable(&self.file(mesh, "geom").0, name)
    }

    /// Give a finished file of `mesh` (`ext` its kind) its place: its own file is already where
    /// [`Self::file`] says, a small one is appended to the generation's pack. Returns its manifest name
    /// and length. Safe to call from parallel tasks.
    pub fn place(&self, mesh: u32, ext: &str, f: Finished) -> Result<(String, u64)> {
        match f {
            Finished::File(len) => Ok((self.file(mesh, ext).1, len)),
            Finished::Member(bytes) => Ok((self.packs.append(&bytes)?, bytes.len() as u64)),
        }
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
        let (meta, stats, finished) = w.finish_packed()?;
        let entry = self.geometry_entry(mesh, &meta, finished, history)?;
        Ok((entry, meta, stats))
    }

    /// The entry of `mesh` whose geometry `meta` was finished as `finished` (placed now, [`Self::place`]),
    /// with the name of its collapse history, if any; not added.
    pub fn geometry_entry(
        &self,
        mesh: u32,
        meta: &GeometryMeta,
        finished: Finished,
        history: Option<String>,
    ) -> Result<MeshEntry> {
        let (geometry, bytes) = self.place(mesh, "geom", finished)?;
        Ok(MeshEntry {
            mesh,
            geometry: Some(geometry),
            vertex_count: meta.vertex_count,
            triangle_count: meta.triangle_count,
            file_bytes: bytes,
            status: MeshStatus::Ok,
            history,
            importance: None,
        })
    }
}

/// The error for a path that holds no store.
fn not_a_store(dir: &Path) -> Error {
    let what = if dir.is_dir() {
        "has no MANIFEST"
    } else {
        "does not exist"
    };
    Error::usage(format!("{}: not a meshlight store ({what})", dir.display()))
}

/// Check that each component of the relative folder `rel` under `dir` is a real folder, not a link.
fn check_folders(dir: &Path, rel: &str) -> Result<()> {
    let mut p = dir.to_path_buf();
    for c in rel.split('/') {
        p.push(c);
        safefs::expect_dir(&p)?;
    }
    Ok(())
}

/// fsync a directory so that the names created in it are durable.
pub fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir).and_then(|d| d.sync_all()).at(dir)
}

/// Helpers for tests that damage store files.
#[cfg(test)]
pub(crate) mod testing {
    use super::*;

    /// How messages name the geometry of `mesh` in the latest generation (a file, or a pack member).
    pub(crate) fn shown_geometry(store: &Store, mesh: u32) -> String {
        let g = store.generation(None).unwrap();
        let rel = g.meshes[mesh as usize].geometry.as_deref().unwrap();
        let shown = store.locate(rel).unwrap().display_path();
        shown.file_name().unwrap().to_string_lossy().into_owned()
    }

    /// The file holding `rel`, and the range of its bytes that are `rel`'s.
    pub(crate) fn bytes_of(store_dir: &Path, rel: &str) -> (PathBuf, std::ops::Range<usize>) {
        let loc = Located::in_store(store_dir, rel).unwrap();
        let r = loc.range_in_file().unwrap();
        (loc.path, r.start as usize..r.end as usize)
    }
}
