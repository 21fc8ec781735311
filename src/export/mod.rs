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
mod quantize;
pub mod resume;

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{Error, IoContext, Result};
use crate::ingest::Format;
use crate::store::MeshReader;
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
    /// Make the export resumable, keeping its progress record in this folder (the job's): the file is
    /// streamed under `.NAME.partial` beside the output, which an interruption leaves, and an export of
    /// the same generation to the same output goes on after the meshes it had committed
    /// ([`resume`]). Without it, an interrupted export leaves nothing.
    pub resume: Option<PathBuf>,
    /// The up axis of an OBJ or PLY file (they do not say): the scene's own +Y (glTF's, and what Blender's
    /// OBJ importer expects), or +Z (what Blender's PLY importer and most scanning tools expect; the
    /// scene is turned by +90 degrees about X). glTF is +Y by definition.
    pub up: Up,
    /// glTF only: write positions, normals and texture coordinates as integers (`KHR_mesh_quantization`,
    /// `quantize`) for delivery; floats otherwise.
    pub quantize: bool,
    /// glTF only: compress the mesh data (`EXT_meshopt_compression`) for delivery.
    pub compress: Compression,
}

/// How an exported glTF's mesh data is compressed ([`ExportOptions::compress`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
pub enum Compression {
    #[default]
    None,
    /// `EXT_meshopt_compression` (meshoptimizer's vertex and index codecs, as gltfpack `-c` writes),
    /// required by the file.
    Meshopt,
}

/// The up axis of an exported OBJ or PLY ([`ExportOptions::up`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Up {
    #[default]
    Y,
    Z,
}

impl Up {
    /// The turn from the scene's +Y-up world to this axis.
    pub fn turn(self) -> glam::Mat4 {
        match self {
            Up::Y => glam::Mat4::IDENTITY,
            // (x, y, z) -> (x, -z, y): +Y becomes +Z, and the scene's front (+Z) becomes -Y, as Blender's
            // Y-forward, Z-up import expects.
            // Written out rather than `from_rotation_x(pi / 2)`, whose cos is not exactly 0.
            Up::Z => glam::Mat4::from_cols(glam::Vec4::X, glam::Vec4::Z, -glam::Vec4::Y, glam::Vec4::W),
        }
    }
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
    /// Steps (mesh instances; PLY: passes over one) an interrupted export had committed, which this one
    /// found written and did not write again.
    pub resumed_units: u64,
}

impl ExportReport {
    /// The report as one line.
    pub fn text(&self) -> String {
        let resumed = match self.resumed_units {
            0 => String::new(),
            n => format!(" (resumed: {n} steps were written before the interruption)"),
        };
        format!(
            "exported generation {} to {}: {} meshes, {} instances, {} vertices, {} triangles, {}{resumed}\n",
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
/// Export a generation as GLB to `to` (standard output, for `OUT` given as `-`): written to a scratch
/// file first (the exporters seek back to fill in sizes), then streamed, so memory stays what an export
/// to a file takes. The scratch file is removed whatever happens.
pub fn export_glb_to(store: &Store, opts: &ExportOptions, to: &mut dyn std::io::Write) -> Result<ExportReport> {
    let tmp = tempfile::Builder::new()
        .prefix(".meshlight-stdout")
        .tempdir()
        .map_err(|e| Error::io(std::env::temp_dir(), e))?;
    let file = tmp.path().join("out.glb");
    let mut report = export(
        store,
        &file,
        &ExportOptions {
            resume: None,
            ..opts.clone()
        },
    )?;
    let mut f = std::fs::File::open(&file).at(&file)?;
    std::io::copy(&mut f, to).map_err(|e| Error::io(Path::new("-"), e))?;
    to.flush().map_err(|e| Error::io(Path::new("-"), e))?;
    report.files = vec![PathBuf::from("-")];
    Ok(report)
}

pub fn export(store: &Store, out: &Path, opts: &ExportOptions) -> Result<ExportReport> {
    let format = Format::of(out)?;
    if opts.up == Up::Z && matches!(format, Format::Glb | Format::Gltf) {
        return Err(Error::usage(format!(
            "{}: glTF is +Y up by definition; the up axis is an option of OBJ and PLY only",
            out.display()
        )));
    }
    if opts.compress != Compression::None && !matches!(format, Format::Glb | Format::Gltf) {
        return Err(Error::usage(format!(
            "{}: compressed mesh data (EXT_meshopt_compression) is glTF's; OBJ and PLY are written plain",
            out.display()
        )));
    }
    if opts.quantize && !matches!(format, Format::Glb | Format::Gltf) {
        return Err(Error::usage(format!(
            "{}: quantized attributes (KHR_mesh_quantization) are glTF's; OBJ and PLY are written in floats",
            out.display()
        )));
    }
    if crate::util::is_within(out, store.dir()) {
        return Err(Error::usage(format!(
            "{}: lies inside the store {}; export somewhere else",
            out.display(),
            store.dir().display()
        )));
    }
    check_sidecar(out, opts.force)?;
    if format == Format::Obj {
        obj::check_images(store.scene(), out, opts.force)?;
    }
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
    let resume = opts
        .resume
        .as_deref()
        .map(|dir| resume::Resume::new(dir, store, generation, out, opts.quantize, opts.compress));
    let to = Target {
        store,
        generation,
        out,
        progress: &progress,
        resume: resume.as_ref(),
        up: opts.up,
        quantize: opts.quantize,
        compress: opts.compress,
    };
    let mut report = match format {
        Format::Glb => gltf::export(&to, true)?,
        Format::Gltf => gltf::export(&to, false)?,
        Format::Obj => obj::export(&to)?,
        Format::Ply => ply::export(&to)?,
    };
    if let Some(w) = unwritable(store, format, out)? {
        report.warnings.push(w);
    }
    progress.finish();
    report.generation = generation.id;
    report.bytes = report
        .files
        .iter()
        .map(|f| std::fs::metadata(f).map(|m| m.len()).at(f))
        .sum::<Result<u64>>()?;
    Ok(report)
}

/// What the scene holds that `format` cannot (OBJ, PLY: skins, animations, morph targets, vertex
/// attributes but colours, extras; PLY also textures), as one warning naming it all; none for glTF.
fn unwritable(store: &Store, format: Format, out: &Path) -> Result<Option<String>> {
    let name = match format {
        Format::Obj => "OBJ",
        Format::Ply => "PLY",
        Format::Glb | Format::Gltf => return Ok(None),
    };
    let scene = store.scene();
    let r = &scene.gltf;
    let mut lost = Vec::new();
    let count = |lost: &mut Vec<String>, n: usize, what: &str| {
        if n > 0 {
            lost.push(format!("{n} {what}"));
        }
    };
    count(&mut lost, r.skins.len(), "skin(s)");
    count(&mut lost, r.animations.len(), "animation(s)");
    let mut attributes = std::collections::BTreeSet::new();
    let mut targets = 0;
    for e in &store.generation(Some(0))?.meshes {
        if e.geometry.is_none() {
            continue;
        }
        for a in &store.mesh_reader(e)?.meta().attributes {
            match a.target {
                Some(_) => targets += 1,
                None if a.name == "COLOR_0" && a.components >= 3 => {}
                None => {
                    attributes.insert(a.name.clone());
                }
            }
        }
    }
    count(&mut lost, targets, "morph target attribute(s)");
    if !attributes.is_empty() {
        let names: Vec<String> = attributes.into_iter().collect();
        lost.push(format!("vertex attributes {}", names.join(", ")));
    }
    let extras = [&r.nodes, &r.meshes, &r.materials, &r.cameras, &r.lights]
        .iter()
        .flat_map(|l| l.iter())
        .filter(|x| x.is_some())
        .count();
    count(&mut lost, extras, "object(s) with extras or extensions");
    if format == Format::Ply {
        count(&mut lost, scene.images.len(), "image(s)");
    } else {
        let unmapped = scene
            .materials
            .iter()
            .filter(|m| m.metallic_roughness_texture.is_some() || m.occlusion_texture.is_some())
            .count();
        count(
            &mut lost,
            unmapped,
            "material(s) with a metallic-roughness or occlusion texture (MTL has no slot)",
        );
    }
    if lost.is_empty() {
        return Ok(None);
    }
    Ok(Some(format!(
        "{}: {name} cannot hold {}; not written (a .glb or .gltf keeps them)",
        out.display(),
        lost.join(", ")
    )))
}

/// What an exporter writes, where to, and how it reports progress.
pub(crate) struct Target<'a> {
    pub store: &'a Store,
    pub generation: &'a crate::store::Generation,
    pub out: &'a Path,
    pub progress: &'a Progress,
    /// Where the streamed file keeps its progress, when the export is resumable.
    pub resume: Option<&'a resume::Resume>,
    /// The up axis of OBJ and PLY.
    pub up: Up,
    /// glTF: `KHR_mesh_quantization`.
    pub quantize: bool,
    /// glTF: `EXT_meshopt_compression`.
    pub compress: Compression,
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

/// Stream extra attribute `k` of `from` as whole elements of `size` bytes: all of them, or with `sources`
/// (strictly increasing) only those, in order. One chunk of the originals is decoded at a time.
pub(crate) fn gather(
    from: &MeshReader,
    k: usize,
    sources: Option<&[u32]>,
    size: usize,
    mut f: impl FnMut(&[u8]) -> Result<()>,
) -> Result<()> {
    let mut at = 0usize;
    let mut buf = Vec::new();
    from.for_each_attribute_chunk(k, |first, raw| {
        let Some(s) = sources else { return f(raw) };
        let end = first + (raw.len() / size) as u64;
        buf.clear();
        while let Some(&v) = s.get(at).filter(|&&v| (v as u64) < end) {
            let i = (v as u64 - first) as usize * size;
            buf.extend_from_slice(&raw[i..i + size]);
            at += 1;
        }
        f(&buf)
    })?;
    if sources.is_some_and(|s| at != s.len()) {
        return Err(Error::corrupt(
            from.path(),
            "a reduced mesh names vertices past the original's",
        ));
    }
    Ok(())
}

/// The COLOR_0 of the mesh whose geometry `r` holds, as linear RGB floats, one per vertex of `r` (none
/// when the mesh has none): gathered from the originals (`mesh`'s import geometry) through `r`'s sources.
/// Normalized integers convert as glTF says (c / 255, c / 65535); an alpha component is left out.
pub(crate) fn colours(store: &Store, mesh: u32, r: &MeshReader) -> Result<Option<Vec<[f32; 3]>>> {
    attribute_floats::<3>(store, mesh, r, "COLOR_0", true)
}

/// The first `N` components of the base attribute `name` of the mesh whose geometry `r` holds, as floats,
/// one per vertex of `r` (none when the mesh has no such attribute with at least `N` components),
/// gathered from the originals through `r`'s sources. Integers convert as glTF says for normalized ones
/// (c / 255, c / 65535, max(c / 127, -1), ...) when the attribute is normalized or `normalized` says
/// so, and to their value otherwise.
pub(crate) fn attribute_floats<const N: usize>(
    store: &Store,
    mesh: u32,
    r: &MeshReader,
    name: &str,
    normalized: bool,
) -> Result<Option<Vec<[f32; N]>>> {
    use crate::store::Component;
    let origin = if r.meta().has_sources {
        let originals = store.generation(Some(0))?;
        match originals.meshes.get(mesh as usize).filter(|e| e.geometry.is_some()) {
            Some(e) => Some(store.mesh_reader(e)?),
            None => return Ok(None),
        }
    } else {
        None
    };
    let from = origin.as_ref().unwrap_or(r);
    let Some((k, a)) = from
        .meta()
        .attributes
        .iter()
        .enumerate()
        .find(|(_, a)| a.name == name && a.target.is_none() && a.components as usize >= N)
    else {
        return Ok(None);
    };
    let sources = if origin.is_some() { Some(r.sources()?) } else { None };
    let (size, comp) = (a.elem_size(), a.component.size());
    let norm = normalized || a.normalized;
    let value = |b: &[u8]| -> f32 {
        let scale = |x: f32, max: f32| if norm { (x / max).max(-1.0) } else { x };
        match a.component {
            Component::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            Component::U8 => scale(b[0] as f32, 255.0),
            Component::U16 => scale(u16::from_le_bytes([b[0], b[1]]) as f32, 65535.0),
            Component::I8 => scale(b[0] as i8 as f32, 127.0),
            Component::I16 => scale(i16::from_le_bytes([b[0], b[1]]) as f32, 32767.0),
            Component::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f32,
        }
    };
    let mut out = Vec::with_capacity(r.meta().vertex_count.min(1 << 28) as usize);
    gather(from, k, sources.as_deref(), size, |bytes| {
        for e in bytes.chunks_exact(size) {
            out.push(std::array::from_fn(|c| value(&e[c * comp..(c + 1) * comp])));
        }
        Ok(())
    })?;
    Ok(Some(out))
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

/// Write `bytes` to `path` atomically (temporary file, fsync, rename, fsync of the directory).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let mut f = OutFile::create(path)?;
    f.writer().write_all(bytes).at(path)?;
    f.commit()?;
    if let Some(dir) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        crate::store::sync_dir(dir)?;
    }
    Ok(())
}

/// A file written under a temporary name in the same directory and renamed into place by `commit`.
/// Dropped without `commit`, or on SIGINT/SIGTERM, the temporary file is removed ([`scratch`]); a
/// resumable one (`OutFile::resumable`) is kept, with its progress, for the next export to go on.
pub struct OutFile {
    guard: Option<scratch::Guard>,
    dst: PathBuf,
    file: Option<std::io::BufWriter<std::fs::File>>,
    partial: Option<resume::Partial>,
}

impl OutFile {
    /// Create the temporary file for `dst` (removing stale ones that earlier runs left beside it).
    pub fn create(dst: &Path) -> Result<OutFile> {
        let (guard, f) = scratch::create_file(dst)?;
        Ok(OutFile {
            guard: Some(guard),
            dst: dst.to_path_buf(),
            file: Some(std::io::BufWriter::with_capacity(1 << 20, f)),
            partial: None,
        })
    }

    /// The file for `dst`, resumable when `resume` is given: of `units` steps in all, those a killed
    /// export committed are in the file already ([`OutFile::start`]), and the writer goes on after them.
    pub(crate) fn resumable(dst: &Path, resume: Option<&resume::Resume>, units: u64) -> Result<OutFile> {
        let Some(r) = resume else {
            return OutFile::create(dst);
        };
        let (partial, f) = resume::Partial::open(r, dst, units)?;
        Ok(OutFile {
            guard: None,
            dst: dst.to_path_buf(),
            file: Some(std::io::BufWriter::with_capacity(1 << 20, f)),
            partial: Some(partial),
        })
    }

    /// Where the writer starts: the steps already in the file and the exporter's state after them (the
    /// default for a new file).
    pub(crate) fn start(&self) -> resume::Checkpoint {
        self.partial.as_ref().map(|p| p.start.clone()).unwrap_or_default()
    }

    /// Step `units` is written, with the exporter's state after it: a resumable file commits its progress
    /// every sixteenth of the steps (flushed and synced first, so the record never runs ahead of the bytes).
    pub(crate) fn done(&mut self, units: u64, state: serde_json::Value) -> Result<()> {
        let (Some(p), Some(w)) = (self.partial.as_mut(), self.file.as_mut()) else {
            return Ok(());
        };
        p.done(w, units, state)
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
        if let Some(p) = self.partial.take() {
            p.commit(w, &self.dst)?;
            return Ok(self.dst.clone());
        }
        let guard = self.guard.take().expect("OutFile committed twice");
        let tmp = guard.path().to_path_buf();
        let f = w.into_inner().map_err(|e| crate::Error::io(&tmp, e.into_error()))?;
        f.sync_all().at(&tmp)?;
        std::fs::rename(&tmp, &self.dst).at(&self.dst)?;
        guard.disarm();
        Ok(self.dst.clone())
    }
}
