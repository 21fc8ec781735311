//! Importers that stream a scene file into a new store: glTF 2.0 (`.gltf`, `.glb`), OBJ with MTL, PLY.
//!
//! An importer never holds the whole file: it reads (or maps) the file and pushes each mesh piece by piece
//! into a [`MeshWriter`] from the [`Sink`], which keeps one chunk per stream in memory. Errors that make the
//! file unreadable (truncation, syntax, unsupported required features) abort the import; errors confined
//! to one mesh (NaN positions, indices out of range) skip that mesh, which the report lists.

pub mod gltf;
pub mod obj;
pub mod ply;

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{Error, Result};
use crate::scene::{Mesh, Node, Scene};
use crate::store::{place, GenerationWriter, MeshEntry, MeshStatus, MeshWriter, Store};
use crate::util::Progress;

/// Options of an import.
#[derive(Clone, Debug)]
pub struct ImportOptions {
    /// Bound on the importer's working memory (bytes).
    pub memory_limit: u64,
    /// Replace an existing store at the destination.
    pub force: bool,
    /// No progress bar.
    pub quiet: bool,
}

impl Default for ImportOptions {
    fn default() -> Self {
        ImportOptions {
            memory_limit: crate::util::default_memory_limit(),
            force: false,
            quiet: true,
        }
    }
}

/// What an import did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ImportReport {
    pub source: PathBuf,
    pub store: PathBuf,
    pub meshes: u64,
    pub vertices: u64,
    pub triangles: u64,
    /// Triangles dropped because they repeat a vertex or have no area.
    pub degenerate_triangles: u64,
    /// Normals that were zero or not finite and were replaced.
    pub repaired_normals: u64,
    /// Point primitives skipped.
    pub skipped_points: u64,
    /// Line primitives skipped.
    pub skipped_lines: u64,
    /// Meshes skipped for bad data, with the reason.
    pub failed_meshes: Vec<(String, String)>,
    pub warnings: Vec<String>,
    pub bytes_on_disk: u64,
}

/// Where an importer puts what it reads: the scene graph and the meshes of generation 0.
pub struct Sink {
    scene: Scene,
    generation: GenerationWriter,
    report: ImportReport,
    memory_limit: u64,
    progress: Progress,
    quiet: bool,
}

impl Sink {
    /// The scene being built (materials, lights, cameras, nodes). Meshes are added by [`Sink::begin_mesh`].
    pub fn scene_mut(&mut self) -> &mut Scene {
        &mut self.scene
    }

    /// The scene being built.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Add a mesh named `name` to the scene and open a writer for its geometry.
    pub fn begin_mesh(&mut self, name: &str) -> Result<(u32, MeshWriter)> {
        let idx = self.scene.meshes.len() as u32;
        self.scene.meshes.push(Mesh { name: name.to_string() });
        let w = self.generation.mesh_writer(idx, name)?;
        Ok((idx, w))
    }

    /// Finish mesh `idx`. `outcome` is the result of filling the writer: an [`Error::Mesh`] marks the mesh
    /// as failed (the import goes on and the report lists it); any other error aborts the import.
    pub fn end_mesh(&mut self, idx: u32, writer: MeshWriter, outcome: Result<()>) -> Result<()> {
        let result = outcome.and_then(|()| self.generation.add_geometry(idx, writer));
        match result {
            Ok((meta, stats)) => {
                self.report.meshes += 1;
                self.report.vertices += meta.vertex_count;
                self.report.triangles += meta.triangle_count;
                self.report.degenerate_triangles += stats.degenerate_triangles;
                self.report.repaired_normals += stats.repaired_normals;
                Ok(())
            }
            Err(Error::Mesh { mesh, msg }) => {
                self.report.failed_meshes.push((mesh, msg.clone()));
                self.generation.add(MeshEntry {
                    mesh: idx,
                    geometry: None,
                    vertex_count: 0,
                    triangle_count: 0,
                    file_bytes: 0,
                    status: MeshStatus::Failed(msg),
                    history: None,
                    importance: None,
                });
                Ok(())
            }
            Err(e) => Err(e),
        }
    }

    /// Record a warning (also printed above the progress bar, unless quiet).
    pub fn warn(&mut self, msg: impl Into<String>) {
        let msg = msg.into();
        if !self.quiet {
            self.progress.println(&format!("warning: {msg}"));
        }
        self.report.warnings.push(msg);
    }

    /// Count skipped point primitives.
    pub fn skip_points(&mut self, n: u64) {
        self.report.skipped_points += n;
    }

    /// Count skipped line primitives.
    pub fn skip_lines(&mut self, n: u64) {
        self.report.skipped_lines += n;
    }

    /// The memory an importer may use for its own working set (bytes).
    pub fn memory_limit(&self) -> u64 {
        self.memory_limit
    }

    /// Report how many bytes of the source have been read.
    pub fn progress(&self, bytes_read: u64) {
        self.progress.set(bytes_read);
    }

    /// Set what [`Sink::progress`] counts up to (the source file's length until an importer knows
    /// better, e.g. a `.gltf` whose buffers are other files).
    pub fn set_progress_total(&self, total: u64) {
        self.progress.set_total(total);
    }
}

/// The scene formats meshlight reads and writes, by file extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Glb,
    Gltf,
    Obj,
    Ply,
}

impl Format {
    /// The format of `path`, from its extension.
    pub fn of(path: &Path) -> Result<Format> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .unwrap_or_default();
        match ext.as_str() {
            "glb" => Ok(Format::Glb),
            "gltf" => Ok(Format::Gltf),
            "obj" => Ok(Format::Obj),
            "ply" => Ok(Format::Ply),
            _ => Err(Error::usage(format!(
                "{}: unknown scene format '.{ext}' (meshlight reads and writes .glb, .gltf, .obj, .ply)",
                path.display()
            ))),
        }
    }
}

/// Import the scene file `src` into a new store at `dst`.
///
/// The store is built in a sibling staging folder, locked while it is written, and moved into place when
/// complete ([`crate::store::place`]), so a failed or killed import leaves `dst` as it was. `dst` may be
/// missing or an empty folder; with `force` it may be a store (nothing in it but meshlight's files, and
/// not holding `src`), which is replaced. A scene with no geometry is an error.
pub fn import(src: &Path, dst: &Path, opts: &ImportOptions) -> Result<ImportReport> {
    place::recover(dst, true)?;
    place::check_destination(src, dst, opts.force)?;
    let staging = place::Staging::acquire(dst)?;
    let mut report = match import_into(src, &staging, opts) {
        Ok(r) => r,
        Err(e) => {
            staging.discard();
            return Err(e);
        }
    };
    staging.commit(src, dst, opts.force)?;
    report.store = dst.to_path_buf();
    Ok(report)
}

fn import_into(src: &Path, staging: &place::Staging, opts: &ImportOptions) -> Result<ImportReport> {
    let format = Format::of(src)?;
    let len = std::fs::metadata(src).map_err(|e| Error::io(src, e))?.len();
    let mut store = Store::create_staged(staging, Scene::default())?;
    let generation = store.begin_generation(
        "import",
        None,
        &format!("{{\"source\":{:?}}}", src.display().to_string()),
    )?;
    let mut sink = Sink {
        scene: Scene::default(),
        generation,
        report: ImportReport {
            source: src.to_path_buf(),
            store: staging.path().to_path_buf(),
            ..Default::default()
        },
        memory_limit: opts.memory_limit,
        progress: Progress::new("import", len, true, opts.quiet),
        quiet: opts.quiet,
    };
    match format {
        Format::Glb | Format::Gltf => gltf::import(src, &mut sink)?,
        Format::Obj => obj::import(src, &mut sink)?,
        Format::Ply => ply::import(src, &mut sink)?,
    }
    sink.progress.finish();
    let Sink {
        mut scene,
        generation,
        mut report,
        ..
    } = sink;
    if report.triangles == 0 {
        return Err(no_geometry(src, &scene, &report));
    }
    add_root_nodes_for_unplaced_meshes(&mut scene);
    scene
        .validate()
        .map_err(|m| Error::parse(src, None, format!("scene graph is inconsistent: {m}")))?;
    *store.scene_mut() = scene;
    store.commit(generation)?;
    report.bytes_on_disk = store.generation_bytes(store.generation(Some(0))?);
    Ok(report)
}

/// The error for a scene that yields no triangle: an empty file, a file that is not a scene, a scene of
/// only points, lines or failed meshes. A store of nothing would only fail later, in every stage.
fn no_geometry(src: &Path, scene: &Scene, r: &ImportReport) -> Error {
    let mut why = vec![format!("{} meshes read", scene.meshes.len())];
    if !r.failed_meshes.is_empty() {
        let list: Vec<String> = r
            .failed_meshes
            .iter()
            .take(3)
            .map(|(m, e)| format!("'{m}': {e}"))
            .collect();
        let more = r.failed_meshes.len().saturating_sub(3);
        why.push(format!(
            "{} failed ({}{})",
            r.failed_meshes.len(),
            list.join("; "),
            if more > 0 {
                format!("; and {more} more")
            } else {
                String::new()
            }
        ));
    }
    if r.skipped_points + r.skipped_lines > 0 {
        why.push(format!(
            "{} point and {} line primitives skipped",
            r.skipped_points, r.skipped_lines
        ));
    }
    if r.degenerate_triangles > 0 {
        why.push(format!("{} degenerate triangles dropped", r.degenerate_triangles));
    }
    Error::parse(
        src,
        None,
        format!(
            "holds no geometry to import: no triangles ({}); nothing was written",
            why.join(", ")
        ),
    )
}

/// OBJ and PLY have no scene graph: every mesh that no node instances gets a root node of its own with the
/// identity transform, so that every mesh is in the scene exactly as the file placed it.
fn add_root_nodes_for_unplaced_meshes(scene: &mut Scene) {
    let mut placed = vec![false; scene.meshes.len()];
    for n in &scene.nodes {
        if let Some(m) = n.mesh {
            if let Some(p) = placed.get_mut(m as usize) {
                *p = true;
            }
        }
    }
    for (m, placed) in placed.into_iter().enumerate() {
        if !placed {
            let idx = scene.nodes.len() as u32;
            scene.nodes.push(Node {
                name: Some(scene.meshes[m].name.clone()),
                mesh: Some(m as u32),
                ..Default::default()
            });
            scene.roots.push(idx);
        }
    }
}
