//! Importers that stream a scene file into a new store: glTF 2.0 (`.gltf`, `.glb`), OBJ with MTL, PLY.
//!
//! An importer never holds the whole file: it reads (or maps) the file and pushes each mesh piece by piece
//! into a [`MeshWriter`] from the [`Sink`], which keeps one chunk per stream in memory. Errors that make the
//! file unreadable (truncation, syntax, unsupported required features) abort the import; errors confined
//! to one mesh (NaN positions, indices out of range) skip that mesh, which the report lists.

pub mod gltf;
pub mod input;
pub mod obj;
pub mod ply;

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{Error, Result};
use crate::scene::{Mesh, Node, Scene};
use crate::store::{place, DataWriter, GenerationWriter, GeometryMeta, MeshEntry, MeshStatus, MeshWriter, Store};
use crate::util::Progress;

pub use input::resolve_uri;

/// Options of an import.
#[derive(Clone, Debug)]
pub struct ImportOptions {
    /// Bound on the importer's working memory (bytes).
    pub memory_limit: u64,
    /// Replace an existing store at the destination.
    pub force: bool,
    /// No progress bar.
    pub quiet: bool,
    /// Read files the scene names outside its own folder (`--allow-outside-paths`); by default a URI that
    /// leaves the folder is an error ([`resolve_uri`]).
    pub allow_outside_paths: bool,
}

impl Default for ImportOptions {
    fn default() -> Self {
        ImportOptions {
            memory_limit: crate::util::default_memory_limit(),
            force: false,
            quiet: true,
            allow_outside_paths: false,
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

impl ImportReport {
    /// The report as text: the totals, what was dropped or repaired, and the meshes that failed.
    pub fn text(&self) -> String {
        use std::fmt::Write;
        let mut s = format!(
            "imported {}: {} meshes, {} vertices, {} triangles, {} on disk\n",
            self.source.display(),
            self.meshes,
            self.vertices,
            self.triangles,
            crate::util::human_bytes(self.bytes_on_disk)
        );
        if self.degenerate_triangles > 0 {
            let _ = writeln!(s, "  dropped {} degenerate triangles", self.degenerate_triangles);
        }
        if self.skipped_points + self.skipped_lines > 0 {
            let _ = writeln!(
                s,
                "  skipped {} points and {} lines",
                self.skipped_points, self.skipped_lines
            );
        }
        if self.repaired_normals > 0 {
            let _ = writeln!(s, "  replaced {} zero or invalid normals", self.repaired_normals);
        }
        for (m, why) in &self.failed_meshes {
            let _ = writeln!(s, "  FAILED mesh '{m}': {why}");
        }
        s
    }
}

/// The largest magnitude a world-space coordinate, or extent, of an imported mesh may have: `f32::MAX`.
/// A mesh that a node's transform (or its own positions) takes beyond is skipped and listed, since its
/// world-space geometry (a flattened export, the tracer's instances) would be infinite. Large but finite
/// coordinates are imported; the tracer skips and lists meshes too far out for its arithmetic.
pub const MAX_COORDINATE: f64 = f32::MAX as f64;

/// A node that instances a mesh: `(mesh, node, world transform as an affine 3x4, column-major)`.
type Instance = (u32, u32, [f32; 12]);

/// Every node that instances a mesh, sorted by mesh; an error for a scene graph that is not a forest or
/// whose transforms overflow.
fn instances(src: &Path, scene: &Scene) -> Result<Vec<Instance>> {
    let mut out = Vec::new();
    scene
        .for_each_world(|i, w| {
            if let Some(m) = scene.nodes[i as usize].mesh {
                let a = glam::Affine3A::from_mat4(w);
                let mut cols = [0f32; 12];
                cols.copy_from_slice(&a.to_cols_array());
                out.push((m, i, cols));
            }
        })
        .map_err(|m| Error::parse(src, None, format!("scene graph: {m}")))?;
    out.sort_by_key(|x| (x.0, x.1));
    Ok(out)
}

/// An importer's scratch folder ([`Sink::scratch_dir`]): removed when dropped, on SIGINT/SIGTERM/SIGHUP
/// (a [`crate::util::scratch::Guard`]), and if left by a killed import, by the next import of the store.
pub struct ScratchDir {
    guard: crate::util::scratch::Guard,
}

impl ScratchDir {
    /// The folder.
    pub fn path(&self) -> &Path {
        self.guard.path()
    }

    /// Remove the folder now, with an error if that fails.
    pub fn close(self) -> Result<()> {
        std::fs::remove_dir_all(self.path()).map_err(|e| Error::io(self.path(), e))?;
        self.guard.disarm();
        Ok(())
    }
}

/// Where an importer puts what it reads: the scene graph and the meshes of generation 0.
pub struct Sink {
    scene: Scene,
    generation: GenerationWriter,
    report: ImportReport,
    memory_limit: u64,
    progress: Progress,
    quiet: bool,
    allow_outside_paths: bool,
    /// Built from the scene graph at the first [`Sink::end_mesh`] (importers set the graph first).
    instances: Option<Vec<Instance>>,
    /// Bytes counted by [`Sink::charge`].
    held: u64,
    /// The scene data file (images, kept accessors), opened at the first blob.
    data: Option<DataWriter>,
    data_path: PathBuf,
}

impl Sink {
    /// The store's scene data file, for an importer's images and kept accessors (blobs numbered from 0).
    pub fn data(&mut self) -> Result<&mut DataWriter> {
        if self.data.is_none() {
            self.data = Some(DataWriter::create(&self.data_path)?);
        }
        // Just set when it was none.
        self.data.as_mut().ok_or_else(|| Error::internal("scene data writer"))
    }

    /// The scene being built (materials, lights, cameras, nodes). Meshes are added by [`Sink::begin_mesh`].
    pub fn scene_mut(&mut self) -> &mut Scene {
        &mut self.scene
    }

    /// The scene being built.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Add a mesh named `name` to the scene and open a writer for its geometry. What the mesh adds to the
    /// scene graph (its name, entry, root node and instance record) is counted against the memory limit.
    pub fn begin_mesh(&mut self, name: &str) -> Result<(u32, MeshWriter)> {
        use std::mem::size_of;
        let bytes =
            size_of::<Mesh>() + size_of::<MeshEntry>() + size_of::<Node>() + size_of::<Instance>() + 2 * name.len();
        let count = self.scene.meshes.len() + 1;
        self.charge(bytes as u64, |src| {
            format!("{src}: the scene graph with {count} meshes")
        })?;
        let idx = self.scene.meshes.len() as u32;
        self.scene.meshes.push(Mesh { name: name.to_string() });
        let w = self.generation.mesh_writer(idx, name)?;
        Ok((idx, w))
    }

    /// Finish mesh `idx`. `outcome` is the result of filling the writer: an [`crate::error::InputError::Mesh`] marks the mesh
    /// as failed (the import goes on and the report lists it); any other error aborts the import. A mesh
    /// is failed too when every triangle it had was degenerate, or when a node places it beyond
    /// [`MAX_COORDINATE`] (`Sink::check_placement`).
    pub fn end_mesh(&mut self, idx: u32, writer: MeshWriter, outcome: Result<()>) -> Result<()> {
        let finished = outcome.and_then(|()| writer.finish_packed());
        let mut dropped = 0;
        let checked = finished.and_then(|(meta, stats, finished)| {
            dropped = stats.degenerate_triangles;
            let check = if meta.triangle_count == 0 && stats.degenerate_triangles > 0 {
                Err(Error::mesh(
                    &meta.name,
                    format!(
                        "all of its {} triangles are degenerate (zero area or a repeated vertex) and were \
                         dropped; nothing is left to import",
                        stats.degenerate_triangles
                    ),
                ))
            } else {
                self.check_placement(idx, &meta)
            };
            if check.is_err() {
                // A file was written but is not listed: remove it now rather than leave it to a cleanup
                // (a small one is in memory and goes with it).
                if let crate::store::Finished::File(_) = finished {
                    let _ = std::fs::remove_file(self.generation.file(idx, "geom").0);
                }
            }
            check?;
            let entry = self.generation.geometry_entry(idx, &meta, finished, None)?;
            Ok((entry, meta, stats))
        });
        self.report.degenerate_triangles += dropped;
        match checked {
            Ok((entry, meta, stats)) => {
                self.generation.add(entry);
                self.report.meshes += 1;
                self.report.vertices += meta.vertex_count;
                self.report.triangles += meta.triangle_count;
                self.report.repaired_normals += stats.repaired_normals;
                Ok(())
            }
            Err(Error::Input(crate::error::InputError::Mesh { mesh, msg })) => {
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

    /// Check where the scene places mesh `idx`: under the world transform of every node that instances
    /// it (or as it is, when no node does yet: OBJ and PLY place their meshes at the origin), its bounds,
    /// and their extent, must stay within [`MAX_COORDINATE`]. A mesh beyond is an [`crate::error::InputError::Mesh`] naming
    /// the node.
    fn check_placement(&mut self, idx: u32, meta: &GeometryMeta) -> Result<()> {
        if meta.vertex_count == 0 {
            return Ok(());
        }
        if self.instances.is_none() {
            self.instances = Some(instances(&self.report.source, &self.scene)?);
        }
        let all = self.instances.as_deref().unwrap_or_default();
        let from = all.partition_point(|x| x.0 < idx);
        let to = all.partition_point(|x| x.0 <= idx);
        let (lo, hi) = (glam::Vec3::from(meta.bounds_min), glam::Vec3::from(meta.bounds_max));
        // What is wrong with the world-space box of the mesh under `m` (computed in f64), if anything.
        let beyond = |m: glam::DMat4| -> Option<String> {
            let (mut wlo, mut whi) = (glam::DVec3::splat(f64::INFINITY), glam::DVec3::splat(f64::NEG_INFINITY));
            for k in 0..8 {
                let c = glam::DVec3::new(
                    if k & 1 == 0 { lo.x } else { hi.x } as f64,
                    if k & 2 == 0 { lo.y } else { hi.y } as f64,
                    if k & 4 == 0 { lo.z } else { hi.z } as f64,
                );
                let w = m.transform_point3(c);
                (wlo, whi) = (wlo.min(w), whi.max(w));
            }
            let reach = wlo.abs().max(whi.abs()).max_element();
            let extent = (whi - wlo).max_element();
            if reach.is_nan() || reach > MAX_COORDINATE {
                Some(format!("its vertices reach {reach:.3e} in world space"))
            } else if extent.is_nan() || extent > MAX_COORDINATE {
                Some(format!("its extent in world space is {extent:.3e}"))
            } else {
                None
            }
        };
        let (placed, why) = if from == to {
            (String::new(), beyond(glam::DMat4::IDENTITY))
        } else {
            let world = |c: &[f32; 12]| glam::Mat4::from(glam::Affine3A::from_cols_array(c)).as_dmat4();
            match all[from..to].iter().find_map(|x| Some((x.1, beyond(world(&x.2))?))) {
                Some((node, why)) => (format!("placed by {}, ", self.scene.node_label(node)), Some(why)),
                None => (String::new(), None),
            }
        };
        match why {
            None => Ok(()),
            Some(why) => Err(Error::mesh(
                &meta.name,
                format!("{placed}{why}, beyond the range of f32 (±{MAX_COORDINATE:.2e}): it would be infinite"),
            )),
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

    /// The memory an importer may use for its own working set (bytes): the limit less what the scene
    /// graph takes ([`Sink::charge`]).
    pub fn memory_limit(&self) -> u64 {
        self.memory_limit.saturating_sub(self.held)
    }

    /// Count `bytes` more that the import holds until it ends (the scene graph: nodes, meshes, materials,
    /// names; decoded buffers) against the memory limit. Past the limit, an [`Error::Memory`] for
    /// `what(source file)`, with everything counted so far as the need.
    pub fn charge(&mut self, bytes: u64, what: impl FnOnce(&str) -> String) -> Result<()> {
        let held = self.held.saturating_add(bytes);
        if held > self.memory_limit {
            return Err(Error::memory(
                what(&self.report.source.display().to_string()),
                held,
                self.memory_limit,
            ));
        }
        self.held = held;
        Ok(())
    }

    /// Whether files the scene names may lie outside its folder ([`ImportOptions::allow_outside_paths`]).
    pub fn allow_outside_paths(&self) -> bool {
        self.allow_outside_paths
    }

    /// The scratch folder of importer `kind` (`obj`, `ply`) for its temporary files: beside the store
    /// being built (`.STORE.importing.KIND-scratch`), so on the disk meant to hold data of this size and
    /// never in the working directory unless the store is there. It belongs to the import that holds
    /// the staging's lock, as this one does, so one left by an import that was killed is removed first.
    /// It is removed when dropped (success or error) and on SIGINT/SIGTERM/SIGHUP.
    pub fn scratch_dir(&self, kind: &str) -> Result<ScratchDir> {
        // The sink writes to STAGING/gNNNN/m....geom.
        let (geom, _) = self.generation.file(0, "geom");
        let staging = geom
            .parent()
            .and_then(Path::parent)
            .and_then(|s| Some((s, s.file_name()?)));
        let Some((staging, name)) = staging else {
            return Err(Error::usage(format!(
                "cannot tell the store's folder from '{}' for the importer's scratch files",
                geom.display()
            )));
        };
        let path = staging.with_file_name(format!("{}.{kind}-scratch", name.to_string_lossy()));
        match std::fs::symlink_metadata(&path) {
            Ok(m) if m.is_dir() => std::fs::remove_dir_all(&path).map_err(|e| Error::io(&path, e))?,
            Ok(_) => {
                return Err(Error::usage(format!(
                    "{}: is in the way of the import's scratch folder (meshlight's has this name, and this is \
                     not a folder); move it away",
                    path.display()
                )))
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(Error::io(&path, e)),
        }
        std::fs::create_dir(&path).map_err(|e| Error::io(&path, e))?;
        Ok(ScratchDir {
            guard: crate::util::scratch::Guard::dir(&path),
        })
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

/// Whether the triangle `a b c` has zero area in `f32`: the cross product of two of its edges has length
/// zero, because its corners coincide or are collinear, or because it is so small that the product
/// underflows. Such a triangle has no normal, and every importer drops it (counted as degenerate).
pub fn zero_area(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> bool {
    let (a, b, c) = (glam::Vec3::from(a), glam::Vec3::from(b), glam::Vec3::from(c));
    (b - a).cross(c - a).length_squared() == 0.0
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
        allow_outside_paths: opts.allow_outside_paths,
        instances: None,
        held: 0,
        data: None,
        data_path: staging.path().join(crate::store::SCENE_DATA_FILE),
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
        data,
        ..
    } = sink;
    if let Some(d) = data {
        scene.blobs = d.finish()?;
    }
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
