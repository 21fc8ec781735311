//! Exporters that stream a generation out of the store: GLB, `.gltf` + `.bin` (for scenes over the 4 GiB
//! GLB limit), OBJ + MTL, binary PLY.
//!
//! Exporters read one mesh at a time, chunk by chunk, and write it out; sizes that a format needs up front
//! (glTF buffer views) come from the geometry metadata, so nothing is buffered whole. Output is written
//! under a temporary name and renamed into place when complete, so a failed export never leaves a
//! half-written file under the name the user asked for.

pub mod gltf;
pub mod obj;
pub mod ply;

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{Error, IoContext, Result};
use crate::ingest::Format;
use crate::store::Store;
use crate::util::{scratch, Progress};

/// Options of an export.
#[derive(Clone, Debug, Default)]
pub struct ExportOptions {
    /// Generation to write; the latest when `None`.
    pub generation: Option<u32>,
    /// No progress bar.
    pub quiet: bool,
    /// Replace a `.bin` or `.mtl` beside the output that meshlight did not write.
    pub force: bool,
}

/// What an export wrote.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ExportReport {
    /// The files written (the scene file first).
    pub files: Vec<PathBuf>,
    pub generation: u32,
    pub meshes: u64,
    pub instances: u64,
    pub vertices: u64,
    pub triangles: u64,
    pub bytes: u64,
    pub warnings: Vec<String>,
}

impl ExportReport {
    /// The report as one line.
    pub fn text(&self) -> String {
        format!(
            "exported generation {} to {}: {} meshes, {} instances, {} vertices, {} triangles, {}\n",
            self.generation,
            self.files.first().map_or(String::new(), |f| f.display().to_string()),
            self.meshes,
            self.instances,
            self.vertices,
            self.triangles,
            crate::util::human_bytes(self.bytes)
        )
    }
}

/// Export a generation of `store` to `out`; the format follows the extension of `out`.
pub fn export(store: &Store, out: &Path, opts: &ExportOptions) -> Result<ExportReport> {
    let format = Format::of(out)?;
    if crate::util::is_within(out, store.dir()) {
        return Err(Error::usage(format!(
            "{}: lies inside the store {}; export somewhere else",
            out.display(),
            store.dir().display()
        )));
    }
    check_sidecar(out, opts.force)?;
    let generation = store.generation(opts.generation)?;
    let missing = store.missing_meshes(generation);
    if let Some((mesh, why)) = missing.first() {
        let name = store.scene().meshes.get(*mesh as usize).map_or("", |m| m.name.as_str());
        return Err(Error::state(format!(
            "{}: generation {} is incomplete: {} mesh(es) failed in it (mesh {mesh} '{name}': {why}); export \
             an earlier generation or run its stage again",
            store.dir().display(),
            generation.id,
            missing.len()
        )));
    }
    let total: u64 = generation.meshes.iter().map(|m| m.file_bytes).sum();
    let progress = Progress::new("export", total, true, opts.quiet);
    let mut report = match format {
        Format::Glb => gltf::export(store, generation, out, true, &progress)?,
        Format::Gltf => gltf::export(store, generation, out, false, &progress)?,
        Format::Obj => obj::export(store, generation, out, &progress)?,
        Format::Ply => ply::export(store, generation, out, &progress)?,
    };
    progress.finish();
    report.generation = generation.id;
    report.bytes = report
        .files
        .iter()
        .map(|f| std::fs::metadata(f).map(|m| m.len()).at(f))
        .sum::<Result<u64>>()?;
    Ok(report)
}

/// The file an export to `out` writes beside it: the `.bin` of a `.gltf`, the `.mtl` of an `.obj`.
pub fn sidecar(out: &Path) -> Option<PathBuf> {
    match Format::of(out).ok()? {
        Format::Gltf => Some(out.with_extension("bin")),
        Format::Obj => Some(out.with_extension("mtl")),
        Format::Glb | Format::Ply => None,
    }
}

/// Refuse to replace a sidecar file that an earlier export of meshlight did not write: the user named
/// `out`, not the file beside it. Ours is an `.mtl` that starts with our header, or a `.bin` that the
/// `.gltf` at `out`, written by meshlight, names as its buffer.
fn check_sidecar(out: &Path, force: bool) -> Result<()> {
    let Some(side) = sidecar(out) else {
        return Ok(());
    };
    if force || std::fs::symlink_metadata(&side).is_err() {
        return Ok(());
    }
    let ours = match side.extension().and_then(|e| e.to_str()) {
        Some("mtl") => {
            let mut head = [0u8; 64];
            let n = std::fs::File::open(&side)
                .and_then(|mut f| std::io::Read::read(&mut f, &mut head))
                .unwrap_or(0);
            head[..n].starts_with(obj::HEADER.as_bytes())
        }
        _ => gltf::names_as_buffer(out, &side),
    };
    if ours {
        return Ok(());
    }
    Err(Error::usage(format!(
        "{}: exists and was not written by an export of meshlight to {}; writing {} would replace it \
         (move it away or choose another output name)",
        side.display(),
        out.display(),
        out.display()
    ))
    .with_hint(crate::error::Hint::Force))
}

/// Refuse an export that the disk cannot hold: `needed` bytes (an estimate) against the space free
/// beside `out`, before anything is written.
pub(crate) fn check_disk(out: &Path, needed: u64) -> Result<()> {
    match crate::util::free_disk_bytes(out) {
        Some(free) if needed > free => Err(Error::io(
            out,
            std::io::Error::new(
                std::io::ErrorKind::StorageFull,
                format!(
                    "the export needs about {} and the disk holding it has {} free",
                    crate::util::human_bytes(needed),
                    crate::util::human_bytes(free)
                ),
            ),
        )),
        _ => Ok(()),
    }
}

/// A file written under a temporary name in the same directory and renamed into place by `commit`.
/// Dropped without `commit`, or on SIGINT/SIGTERM, the temporary file is removed ([`scratch`]).
pub struct OutFile {
    guard: Option<scratch::Guard>,
    dst: PathBuf,
    file: Option<std::io::BufWriter<std::fs::File>>,
}

impl OutFile {
    /// Create the temporary file for `dst` (removing stale ones that earlier runs left beside it).
    pub fn create(dst: &Path) -> Result<OutFile> {
        let (guard, f) = scratch::create_file(dst)?;
        Ok(OutFile {
            guard: Some(guard),
            dst: dst.to_path_buf(),
            file: Some(std::io::BufWriter::with_capacity(1 << 20, f)),
        })
    }

    /// The writer.
    pub fn writer(&mut self) -> &mut std::io::BufWriter<std::fs::File> {
        self.file.as_mut().expect("OutFile used after commit")
    }

    /// The final path.
    pub fn path(&self) -> &Path {
        &self.dst
    }

    /// Flush, fsync and rename into place.
    pub fn commit(mut self) -> Result<PathBuf> {
        let w = self.file.take().expect("OutFile committed twice");
        let guard = self.guard.take().expect("OutFile committed twice");
        let tmp = guard.path().to_path_buf();
        let f = w.into_inner().map_err(|e| crate::Error::io(&tmp, e.into_error()))?;
        f.sync_all().at(&tmp)?;
        std::fs::rename(&tmp, &self.dst).at(&self.dst)?;
        guard.disarm();
        Ok(self.dst.clone())
    }
}
