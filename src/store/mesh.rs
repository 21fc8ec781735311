//! Mesh geometry files (kind [`FileKind::Geometry2`], spec `format/geometry.md`; store version 1's kind
//! [`FileKind::Geometry`] is still read): one mesh of one generation. Streams: positions `[f32; 3]`,
//! normals `[f32; 3]`, first texture coordinates `[f32; 2]`, triangles `[u32; 3]`, the original vertex each
//! vertex is (`sources`, in every generation but the import's), and the import's every other vertex
//! attribute as raw elements ([`Attribute`]); the metadata lists the primitives (a triangle range and its
//! material).
//!
//! Why `sources` and not the attributes themselves in every generation: half-edge collapses keep every
//! output vertex an original one, so an attribute the decimator does not read (colours, second UV sets,
//! tangents, skin weights, morph targets, a PLY's custom properties) survives exactly by index. It is
//! stored once, with the originals, and gathered through `sources` on export.
//!
//! [`MeshWriter`] is fed in pieces of any size and keeps one chunk per stream in memory, so an importer can
//! stream a mesh of any size into the store. It checks what it is given: non-finite positions are an
//! error, triangles that repeat a vertex are dropped and counted, and at the end every index must name a
//! vertex that exists.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::container::{ContainerReader, ContainerWriter, FileKind, CHUNK_ELEMENTS};
use super::meta;
use super::pack::{Finished, Located};
use crate::error::{Error, Result};

/// Stream ids of a geometry file.
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stream {
    Positions = 0,
    Normals = 1,
    Uvs = 2,
    Triangles = 3,
    Sources = 4,
}

/// Stream id of the first extra attribute ([`GeometryMeta::attributes`]); attribute `k` is stream
/// `ATTRIBUTE_STREAMS + k`.
pub const ATTRIBUTE_STREAMS: u32 = 16;

/// The component type of an extra attribute, as glTF names them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Component {
    I8,
    U8,
    I16,
    U16,
    U32,
    F32,
}

impl Component {
    /// Bytes per component.
    pub fn size(self) -> usize {
        match self {
            Component::I8 | Component::U8 => 1,
            Component::I16 | Component::U16 => 2,
            Component::U32 | Component::F32 => 4,
        }
    }
}

/// A vertex attribute meshlight keeps but does not read: raw little-endian elements, one per vertex.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Attribute {
    /// The glTF semantic (`COLOR_0`, `TEXCOORD_1`, `TANGENT`, `JOINTS_0`, `WEIGHTS_0`, `_CUSTOM`; for a
    /// morph target `POSITION`, `NORMAL`, ...), or a PLY vertex property's name.
    pub name: String,
    /// The morph target whose displacement this is (none for a base attribute).
    pub target: Option<u32>,
    pub component: Component,
    /// Components per element, 1 to 4.
    pub components: u8,
    /// Whether integer components stand for [0, 1] (or [-1, 1]) values.
    pub normalized: bool,
}

impl Attribute {
    /// Bytes per element.
    pub fn elem_size(&self) -> usize {
        self.component.size() * self.components as usize
    }
}

/// A run of triangles sharing one material.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Primitive {
    /// Material index into the scene's materials.
    pub material: Option<u32>,
    pub first_triangle: u64,
    pub triangle_count: u64,
}

/// Metadata of a geometry file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GeometryMeta {
    /// The mesh's name (also in the scene; repeated so a file explains itself).
    pub name: String,
    pub vertex_count: u64,
    pub triangle_count: u64,
    pub has_normals: bool,
    pub has_uvs: bool,
    pub primitives: Vec<Primitive>,
    /// Exact component-wise bounds of the positions (zero for an empty mesh).
    pub bounds_min: [f32; 3],
    pub bounds_max: [f32; 3],
    /// Where the texture coordinates have their origin, as the source file gave them.
    pub uv_origin: UvOrigin,
    /// Whether the file has the `sources` stream: the original vertex each vertex is, strictly increasing
    /// (every generation but the import's; the import's vertices are the originals).
    pub has_sources: bool,
    /// The extra attributes (streams `ATTRIBUTE_STREAMS + k`); only the import's files have them.
    pub attributes: Vec<Attribute>,
}

/// Store version 1's geometry metadata (file kind [`FileKind::Geometry`]), still read.
#[derive(Deserialize)]
struct GeometryMetaV1 {
    name: String,
    vertex_count: u64,
    triangle_count: u64,
    has_normals: bool,
    has_uvs: bool,
    primitives: Vec<Primitive>,
    bounds_min: [f32; 3],
    bounds_max: [f32; 3],
    uv_origin: UvOrigin,
}

impl From<GeometryMetaV1> for GeometryMeta {
    fn from(m: GeometryMetaV1) -> GeometryMeta {
        GeometryMeta {
            name: m.name,
            vertex_count: m.vertex_count,
            triangle_count: m.triangle_count,
            has_normals: m.has_normals,
            has_uvs: m.has_uvs,
            primitives: m.primitives,
            bounds_min: m.bounds_min,
            bounds_max: m.bounds_max,
            uv_origin: m.uv_origin,
            has_sources: false,
            attributes: Vec::new(),
        }
    }
}

/// The convention of texture coordinates. The store keeps them exactly as the source gave them, with its
/// convention; readers ask for the convention they write ([`MeshReader::for_each_uv_chunk_as`]), and
/// `v' = 1 - v` converts between the two. Keeping the source's values rather than converting on import
/// means a round trip through formats of the same convention is exact, and one through the other
/// convention writes exactly the values that come back.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum UvOrigin {
    /// glTF: (0, 0) is the top-left corner of the image, v grows downwards.
    #[default]
    TopLeft,
    /// OBJ, PLY: (0, 0) is the bottom-left corner, v grows upwards.
    BottomLeft,
}

impl UvOrigin {
    /// Texture coordinates `uv` given in `self`'s convention, in `to`'s.
    pub fn convert(self, uv: [f32; 2], to: UvOrigin) -> [f32; 2] {
        if self == to {
            uv
        } else {
            [uv[0], 1.0 - uv[1]]
        }
    }
}

/// What a writer dropped or repaired, for the import report.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct WriteStats {
    /// Triangles dropped because they repeat a vertex.
    pub degenerate_triangles: u64,
    /// Normals that were zero or not finite, replaced by +Z.
    pub repaired_normals: u64,
}

/// Streams one mesh into a geometry file.
pub struct MeshWriter {
    name: String,
    file: ContainerWriter,
    positions: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    uvs: Vec<[f32; 2]>,
    triangles: Vec<[u32; 3]>,
    sources: Vec<u32>,
    last_source: Option<u32>,
    counts: [u64; 5],
    /// Extra attributes: each with its pending chunk and the elements written.
    attributes: Vec<(Attribute, Vec<u8>, u64)>,
    max_index: Option<u32>,
    primitives: Vec<Primitive>,
    bounds_min: [f32; 3],
    bounds_max: [f32; 3],
    uv_origin: UvOrigin,
    stats: WriteStats,
}

impl MeshWriter {
    /// Start writing mesh `name` to `path`.
    pub fn create(path: &Path, name: &str) -> Result<MeshWriter> {
        Self::with(ContainerWriter::create(path, FileKind::Geometry2)?, name)
    }

    /// Start writing mesh `name`, in memory while it is small and to `path` once it is not
    /// ([`ContainerWriter::create_packable`]); [`Self::finish_packed`] says which.
    pub fn create_packable(path: &Path, name: &str) -> Result<MeshWriter> {
        Self::with(ContainerWriter::create_packable(path, FileKind::Geometry2)?, name)
    }

    fn with(file: ContainerWriter, name: &str) -> Result<MeshWriter> {
        Ok(MeshWriter {
            name: name.to_string(),
            file,
            positions: Vec::with_capacity(CHUNK_ELEMENTS),
            normals: Vec::new(),
            uvs: Vec::new(),
            triangles: Vec::with_capacity(CHUNK_ELEMENTS),
            sources: Vec::new(),
            last_source: None,
            counts: [0; 5],
            attributes: Vec::new(),
            max_index: None,
            primitives: Vec::new(),
            bounds_min: [f32::INFINITY; 3],
            bounds_max: [f32::NEG_INFINITY; 3],
            uv_origin: UvOrigin::TopLeft,
            stats: WriteStats::default(),
        })
    }

    /// Declare the convention of the texture coordinates pushed (glTF's top-left unless told).
    pub fn set_uv_origin(&mut self, origin: UvOrigin) {
        self.uv_origin = origin;
    }

    /// The mesh's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Vertices pushed so far.
    pub fn vertex_count(&self) -> u64 {
        self.counts[Stream::Positions as usize] + self.positions.len() as u64
    }

    /// Triangles pushed so far (after dropping degenerate ones).
    pub fn triangle_count(&self) -> u64 {
        self.counts[Stream::Triangles as usize] + self.triangles.len() as u64
    }

    /// Append positions. A position that is NaN or infinite is an error naming the vertex.
    pub fn push_positions(&mut self, ps: &[[f32; 3]]) -> Result<()> {
        for (i, p) in ps.iter().enumerate() {
            if !p.iter().all(|c| c.is_finite()) {
                let v = self.vertex_count() + i as u64;
                return Err(Error::mesh(
                    &self.name,
                    format!("vertex {v} has a non-finite position {p:?}"),
                ));
            }
            for ((lo, hi), &c) in self.bounds_min.iter_mut().zip(&mut self.bounds_max).zip(p) {
                *lo = lo.min(c);
                *hi = hi.max(c);
            }
        }
        push(
            &mut self.file,
            &mut self.counts,
            Stream::Positions,
            &mut self.positions,
            ps,
        )
    }

    /// Append normals. They are stored unit length: zero or non-finite ones become +Z (counted), others are
    /// normalised unless they already are to within rounding, so a round trip keeps them bit-identical.
    pub fn push_normals(&mut self, ns: &[[f32; 3]]) -> Result<()> {
        for n in ns {
            let v = glam::Vec3::from_array(*n);
            let len = v.length();
            let fixed = if !len.is_finite() || len < 1e-20 {
                self.stats.repaired_normals += 1;
                [0.0, 0.0, 1.0]
            } else if (len - 1.0).abs() > 1e-6 {
                (v / len).to_array()
            } else {
                *n
            };
            self.normals.push(fixed);
            if self.normals.len() == CHUNK_ELEMENTS {
                flush(&mut self.file, &mut self.counts, Stream::Normals, &mut self.normals)?;
            }
        }
        Ok(())
    }

    /// Append texture coordinates. Non-finite ones are an error.
    pub fn push_uvs(&mut self, uvs: &[[f32; 2]]) -> Result<()> {
        if let Some(i) = uvs.iter().position(|t| !t.iter().all(|c| c.is_finite())) {
            let v = self.counts[Stream::Uvs as usize] + self.uvs.len() as u64 + i as u64;
            return Err(Error::mesh(
                &self.name,
                format!("vertex {v} has non-finite texture coordinates"),
            ));
        }
        push(&mut self.file, &mut self.counts, Stream::Uvs, &mut self.uvs, uvs)
    }

    /// Append sources: the original vertex of each vertex, strictly increasing.
    pub fn push_sources(&mut self, src: &[u32]) -> Result<()> {
        for &v in src {
            if self.last_source.is_some_and(|l| v <= l) {
                return Err(Error::mesh(&self.name, format!("source vertex {v} does not increase")));
            }
            self.last_source = Some(v);
        }
        push(
            &mut self.file,
            &mut self.counts,
            Stream::Sources,
            &mut self.sources,
            src,
        )
    }

    /// Declare an extra attribute; returns its number for [`MeshWriter::push_attribute`]. An attribute
    /// of 0 or more than 4 components, or a second one of the same name and target, is an error.
    pub fn add_attribute(&mut self, a: Attribute) -> Result<usize> {
        if !(1..=4).contains(&a.components) {
            return Err(Error::mesh(
                &self.name,
                format!("attribute {} has {} components (1 to 4 are kept)", a.name, a.components),
            ));
        }
        if self
            .attributes
            .iter()
            .any(|(b, ..)| b.name == a.name && b.target == a.target)
        {
            return Err(Error::mesh(&self.name, format!("attribute {} is given twice", a.name)));
        }
        self.attributes.push((a, Vec::new(), 0));
        Ok(self.attributes.len() - 1)
    }

    /// The extra attributes declared so far.
    pub fn attributes(&self) -> impl Iterator<Item = &Attribute> {
        self.attributes.iter().map(|(a, ..)| a)
    }

    /// Append raw elements of attribute `k` (a whole number of its elements, little-endian).
    pub fn push_attribute(&mut self, k: usize, mut raw: &[u8]) -> Result<()> {
        let name = &self.name;
        let Some((a, buf, written)) = self.attributes.get_mut(k) else {
            return Err(Error::mesh(name, format!("attribute {k} was not declared")));
        };
        let size = a.elem_size();
        if !raw.len().is_multiple_of(size) {
            return Err(Error::mesh(name, format!("attribute {}: a partial element", a.name)));
        }
        let chunk = CHUNK_ELEMENTS * size;
        while !raw.is_empty() {
            let take = (chunk - buf.len()).min(raw.len());
            buf.extend_from_slice(&raw[..take]);
            raw = &raw[take..];
            if buf.len() == chunk {
                let stream = ATTRIBUTE_STREAMS + k as u32;
                self.file
                    .write_raw_chunk(stream, size as u32, CHUNK_ELEMENTS as u32, buf)?;
                *written += CHUNK_ELEMENTS as u64;
                buf.clear();
            }
        }
        Ok(())
    }

    /// Elements of attribute `k` pushed so far.
    pub fn attribute_count(&self, k: usize) -> u64 {
        self.attributes
            .get(k)
            .map_or(0, |(a, buf, n)| n + (buf.len() / a.elem_size()) as u64)
    }

    /// Start a new primitive with `material`; the triangles pushed from now on belong to it. Triangles
    /// pushed before any call belong to an implicit first primitive without material.
    pub fn begin_primitive(&mut self, material: Option<u32>) {
        let first = self.triangle_count();
        self.close_primitive(first);
        self.primitives.push(Primitive {
            material,
            first_triangle: first,
            triangle_count: 0,
        });
    }

    fn close_primitive(&mut self, end: u64) {
        if let Some(p) = self.primitives.last_mut() {
            p.triangle_count = end - p.first_triangle;
        }
    }

    /// Append triangles (vertex indices into this mesh). Triangles repeating a vertex are dropped and counted.
    pub fn push_triangles(&mut self, ts: &[[u32; 3]]) -> Result<()> {
        if self.primitives.is_empty() {
            self.begin_primitive(None);
        }
        for t in ts {
            if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
                self.stats.degenerate_triangles += 1;
                continue;
            }
            let m = t[0].max(t[1]).max(t[2]);
            self.max_index = Some(self.max_index.map_or(m, |x| x.max(m)));
            self.triangles.push(*t);
            if self.triangles.len() == CHUNK_ELEMENTS {
                flush(&mut self.file, &mut self.counts, Stream::Triangles, &mut self.triangles)?;
            }
        }
        Ok(())
    }

    /// Record that a triangle was dropped by the importer as degenerate (e.g. zero area).
    pub fn count_degenerate(&mut self, n: u64) {
        self.stats.degenerate_triangles += n;
    }

    /// Finish the file: check counts and indices, write the metadata. Returns the metadata, the stats and
    /// the file's length.
    pub fn finish(self) -> Result<(GeometryMeta, WriteStats, u64)> {
        self.finish_as(false).map(|(meta, stats, f)| (meta, stats, f.len()))
    }

    /// [`Self::finish`] of a writer made by [`Self::create_packable`]: the container is its own file, or
    /// bytes to place in a pack.
    pub fn finish_packed(self) -> Result<(GeometryMeta, WriteStats, Finished)> {
        self.finish_as(true)
    }

    fn finish_as(mut self, packed: bool) -> Result<(GeometryMeta, WriteStats, Finished)> {
        flush(&mut self.file, &mut self.counts, Stream::Positions, &mut self.positions)?;
        flush(&mut self.file, &mut self.counts, Stream::Normals, &mut self.normals)?;
        flush(&mut self.file, &mut self.counts, Stream::Uvs, &mut self.uvs)?;
        flush(&mut self.file, &mut self.counts, Stream::Triangles, &mut self.triangles)?;
        flush(&mut self.file, &mut self.counts, Stream::Sources, &mut self.sources)?;
        for (k, (a, buf, written)) in self.attributes.iter_mut().enumerate() {
            if !buf.is_empty() {
                let size = a.elem_size();
                let n = buf.len() / size;
                self.file
                    .write_raw_chunk(ATTRIBUTE_STREAMS + k as u32, size as u32, n as u32, buf)?;
                *written += n as u64;
            }
        }
        let v = self.counts[Stream::Positions as usize];
        let s = self.counts[Stream::Sources as usize];
        if s != 0 && s != v {
            return Err(Error::mesh(&self.name, format!("{s} source vertices for {v} vertices")));
        }
        if let Some((a, _, n)) = self.attributes.iter().find(|(_, _, n)| *n != v) {
            return Err(Error::mesh(
                &self.name,
                format!("{n} elements of attribute {} for {v} vertices", a.name),
            ));
        }
        for (s, label) in [(Stream::Normals, "normals"), (Stream::Uvs, "texture coordinates")] {
            let n = self.counts[s as usize];
            if n != 0 && n != v {
                return Err(Error::mesh(&self.name, format!("{n} {label} for {v} vertices")));
            }
        }
        if let Some(m) = self.max_index {
            if m as u64 >= v {
                return Err(Error::mesh(
                    &self.name,
                    format!("a triangle uses vertex {m}, but the mesh has {v} vertices"),
                ));
            }
        }
        let t = self.counts[Stream::Triangles as usize];
        self.close_primitive(t);
        self.primitives.retain(|p| p.triangle_count > 0);
        if v == 0 {
            self.bounds_min = [0.0; 3];
            self.bounds_max = [0.0; 3];
        }
        let meta = GeometryMeta {
            name: self.name.clone(),
            vertex_count: v,
            triangle_count: t,
            has_normals: self.counts[Stream::Normals as usize] == v && v > 0,
            has_uvs: self.counts[Stream::Uvs as usize] == v && v > 0,
            primitives: self.primitives,
            bounds_min: self.bounds_min,
            bounds_max: self.bounds_max,
            uv_origin: self.uv_origin,
            has_sources: s == v && v > 0,
            attributes: self.attributes.into_iter().map(|(a, ..)| a).collect(),
        };
        let bytes = meta::encode(&meta);
        let f = if packed {
            self.file.finish_packed(&bytes)?
        } else {
            Finished::File(self.file.finish(&bytes)?)
        };
        Ok((meta, self.stats, f))
    }
}

fn push<T: bytemuck::Pod>(
    file: &mut ContainerWriter,
    counts: &mut [u64; 5],
    s: Stream,
    buf: &mut Vec<T>,
    mut data: &[T],
) -> Result<()> {
    while !data.is_empty() {
        let take = (CHUNK_ELEMENTS - buf.len()).min(data.len());
        buf.extend_from_slice(&data[..take]);
        data = &data[take..];
        if buf.len() == CHUNK_ELEMENTS {
            flush(file, counts, s, buf)?;
        }
    }
    Ok(())
}

fn flush<T: bytemuck::Pod>(
    file: &mut ContainerWriter,
    counts: &mut [u64; 5],
    s: Stream,
    buf: &mut Vec<T>,
) -> Result<()> {
    if !buf.is_empty() {
        file.write_chunk(s as u32, buf)?;
        counts[s as usize] += buf.len() as u64;
        buf.clear();
    }
    Ok(())
}

fn f32_at(b: &[u8], at: usize) -> f32 {
    f32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn f32x3(b: &[u8]) -> [f32; 3] {
    [f32_at(b, 0), f32_at(b, 4), f32_at(b, 8)]
}

/// A geometry file opened for reading.
pub struct MeshReader {
    file: ContainerReader,
    meta: GeometryMeta,
    loc: Located,
}

impl MeshReader {
    /// Open and check a geometry file (header, footer, table, metadata; chunks are checked when read).
    pub fn open(path: &Path) -> Result<MeshReader> {
        Self::open_located(&Located::file(path))
    }

    /// [`Self::open`] of a file or a pack member.
    pub fn open_located(loc: &Located) -> Result<MeshReader> {
        let file = ContainerReader::open_located(loc, &[FileKind::Geometry2, FileKind::Geometry])?;
        let shown = file.path().to_path_buf();
        let path = shown.as_path();
        let meta: GeometryMeta = match file.kind() {
            FileKind::Geometry => meta::decode::<GeometryMetaV1>(path, file.meta())?.into(),
            _ => meta::decode(path, file.meta())?,
        };
        let v = meta.vertex_count;
        let checks = [
            (Stream::Positions as u32, v, 12),
            (Stream::Normals as u32, if meta.has_normals { v } else { 0 }, 12),
            (Stream::Uvs as u32, if meta.has_uvs { v } else { 0 }, 8),
            (Stream::Triangles as u32, meta.triangle_count, 12),
            (Stream::Sources as u32, if meta.has_sources { v } else { 0 }, 4),
        ];
        let attributes = meta.attributes.iter().enumerate();
        let attributes = attributes.map(|(k, a)| (ATTRIBUTE_STREAMS + k as u32, v, a.elem_size() as u32));
        for (s, want, size) in checks.into_iter().chain(attributes) {
            let have = file.stream_len(s);
            if have != want {
                return Err(Error::corrupt(
                    path,
                    format!("stream {s} has {have} elements, metadata says {want}"),
                ));
            }
            if let Some(e) = file.toc()[file.stream_chunks(s)].iter().find(|e| e.elem_size != size) {
                return Err(Error::corrupt(
                    path,
                    format!("stream {s} has {}-byte elements, expected {size}", e.elem_size),
                ));
            }
        }
        if let Some(a) = meta.attributes.iter().find(|a| !(1..=4).contains(&a.components)) {
            return Err(Error::corrupt(
                path,
                format!("attribute {} has {} components", a.name, a.components),
            ));
        }
        let listed = file.toc().last().map_or(0, |e| e.stream);
        if listed >= ATTRIBUTE_STREAMS + meta.attributes.len() as u32 && !file.toc().is_empty() {
            return Err(Error::corrupt(path, format!("stream {listed} is not in the metadata")));
        }
        let mut end = 0u64;
        for p in &meta.primitives {
            if p.first_triangle != end {
                return Err(Error::corrupt(path, "primitive ranges do not tile the triangles"));
            }
            end = p.first_triangle.saturating_add(p.triangle_count);
        }
        if end != meta.triangle_count {
            return Err(Error::corrupt(path, "primitive ranges do not cover the triangles"));
        }
        Ok(MeshReader {
            file,
            meta,
            loc: loc.clone(),
        })
    }

    /// Where the geometry is, to open it again.
    pub fn located(&self) -> &Located {
        &self.loc
    }

    /// The metadata.
    pub fn meta(&self) -> &GeometryMeta {
        &self.meta
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        self.file.path()
    }

    /// The file's length in bytes.
    pub fn file_len(&self) -> u64 {
        self.file.len()
    }

    /// All positions.
    pub fn positions(&self) -> Result<Vec<[f32; 3]>> {
        self.file.read_stream(Stream::Positions as u32)
    }

    /// All normals (empty if the mesh has none).
    pub fn normals(&self) -> Result<Vec<[f32; 3]>> {
        self.file.read_stream(Stream::Normals as u32)
    }

    /// All texture coordinates (empty if the mesh has none).
    pub fn uvs(&self) -> Result<Vec<[f32; 2]>> {
        self.file.read_stream(Stream::Uvs as u32)
    }

    /// All triangles. Every index is checked against the vertex count, so a caller may index with them.
    pub fn triangles(&self) -> Result<Vec<[u32; 3]>> {
        let mut out = Vec::with_capacity(self.meta.triangle_count.min(1 << 28) as usize);
        self.for_each_triangle_chunk(|_, ts| {
            out.extend_from_slice(ts);
            Ok(())
        })?;
        Ok(out)
    }

    /// Stream the positions chunk by chunk: `f(first vertex, chunk)`.
    pub fn for_each_position_chunk(&self, f: impl FnMut(u64, &[[f32; 3]]) -> Result<()>) -> Result<()> {
        self.file.for_each_chunk(Stream::Positions as u32, f)
    }

    /// Stream the normals chunk by chunk.
    pub fn for_each_normal_chunk(&self, f: impl FnMut(u64, &[[f32; 3]]) -> Result<()>) -> Result<()> {
        self.file.for_each_chunk(Stream::Normals as u32, f)
    }

    /// Stream the texture coordinates chunk by chunk.
    pub fn for_each_uv_chunk(&self, f: impl FnMut(u64, &[[f32; 2]]) -> Result<()>) -> Result<()> {
        self.file.for_each_chunk(Stream::Uvs as u32, f)
    }

    /// Stream the texture coordinates chunk by chunk in the convention `origin`.
    pub fn for_each_uv_chunk_as(
        &self,
        origin: UvOrigin,
        mut f: impl FnMut(u64, &[[f32; 2]]) -> Result<()>,
    ) -> Result<()> {
        let from = self.meta.uv_origin;
        if from == origin {
            return self.for_each_uv_chunk(f);
        }
        let mut buf = Vec::new();
        self.for_each_uv_chunk(|first, ts| {
            buf.clear();
            buf.extend(ts.iter().map(|&t| from.convert(t, origin)));
            f(first, &buf)
        })
    }

    /// Stream the vertices chunk by chunk with their attributes in step: `f(first vertex, positions,
    /// normals, uvs)`, where normals and uvs are empty when the mesh has none and uvs are in the convention
    /// `origin`. Only one chunk of each stream is decoded at a time.
    pub fn for_each_vertex_chunk(
        &self,
        origin: UvOrigin,
        mut f: impl FnMut(u64, &[[f32; 3]], &[[f32; 3]], &[[f32; 2]]) -> Result<()>,
    ) -> Result<()> {
        let pc = self.file.stream_chunks(Stream::Positions as u32);
        let nc = self.file.stream_chunks(Stream::Normals as u32);
        let uc = self.file.stream_chunks(Stream::Uvs as u32);
        let (mut raw, mut p, mut n, mut t) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let from = self.meta.uv_origin;
        let mut first = 0u64;
        for (k, ci) in pc.clone().enumerate() {
            let elements = self.file.toc()[ci].elements as usize;
            let read = |range: &std::ops::Range<usize>, size: usize, raw: &mut Vec<u8>| -> Result<bool> {
                if range.is_empty() {
                    return Ok(false);
                }
                let idx = range.start + k;
                match (idx < range.end).then(|| self.file.toc()[idx]) {
                    Some(e) if e.elements as usize == elements && e.elem_size as usize == size => {
                        self.file.read_chunk_into(idx, raw)?;
                        Ok(true)
                    }
                    _ => Err(Error::corrupt(self.path(), "vertex streams are not chunked alike")),
                }
            };
            read(&pc, 12, &mut raw)?;
            p.clear();
            p.extend(raw.chunks_exact(12).map(f32x3));
            n.clear();
            if read(&nc, 12, &mut raw)? {
                n.extend(raw.chunks_exact(12).map(f32x3));
            }
            t.clear();
            if read(&uc, 8, &mut raw)? {
                t.extend(
                    raw.chunks_exact(8)
                        .map(|b| from.convert([f32_at(b, 0), f32_at(b, 4)], origin)),
                );
            }
            f(first, &p, &n, &t)?;
            first += elements as u64;
        }
        Ok(())
    }

    /// The original vertex of every vertex (empty when the file has no `sources`: its vertices are the
    /// originals). Checked to increase strictly, so a caller may merge with a stream of the originals.
    pub fn sources(&self) -> Result<Vec<u32>> {
        let s: Vec<u32> = self.file.read_stream(Stream::Sources as u32)?;
        if s.windows(2).any(|w| w[0] >= w[1]) {
            return Err(Error::corrupt(self.path(), "source vertices do not increase"));
        }
        Ok(s)
    }

    /// Stream extra attribute `k` chunk by chunk as raw elements: `f(first vertex, bytes)`.
    pub fn for_each_attribute_chunk(&self, k: usize, mut f: impl FnMut(u64, &[u8]) -> Result<()>) -> Result<()> {
        let mut raw = Vec::new();
        let mut first = 0u64;
        for i in self.file.stream_chunks(ATTRIBUTE_STREAMS + k as u32) {
            self.file.read_chunk_into(i, &mut raw)?;
            f(first, &raw)?;
            first += self.file.toc()[i].elements as u64;
        }
        Ok(())
    }

    /// Stream the triangles chunk by chunk; indices are checked against the vertex count.
    pub fn for_each_triangle_chunk(&self, mut f: impl FnMut(u64, &[[u32; 3]]) -> Result<()>) -> Result<()> {
        let v = self.meta.vertex_count;
        let path: PathBuf = self.path().to_path_buf();
        self.file
            .for_each_chunk(Stream::Triangles as u32, |first, ts: &[[u32; 3]]| {
                if let Some(i) = ts.iter().position(|t| t.iter().any(|&x| x as u64 >= v)) {
                    return Err(Error::corrupt(
                        path.clone(),
                        format!("triangle {} names a vertex past {v}", first + i as u64),
                    ));
                }
                f(first, ts)
            })
    }

    /// Check every chunk.
    pub fn verify(&self) -> Result<()> {
        self.file.verify()?;
        self.for_each_triangle_chunk(|_, _| Ok(()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_and_reads_a_mesh_in_pieces() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.geom");
        let mut w = MeshWriter::create(&p, "quad").unwrap();
        w.push_positions(&[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]).unwrap();
        w.push_positions(&[[1.0, 1.0, 0.0], [0.0, 1.0, -2.0]]).unwrap();
        w.push_normals(&[[0.0, 0.0, 2.0], [0.0, 0.0, 1.0], [0.0; 3], [0.0, 0.0, 1.0]])
            .unwrap();
        w.begin_primitive(Some(3));
        w.push_triangles(&[[0, 1, 2], [1, 1, 2]]).unwrap();
        w.begin_primitive(None);
        w.push_triangles(&[[0, 2, 3]]).unwrap();
        let (meta, stats, _) = w.finish().unwrap();
        assert_eq!(stats.degenerate_triangles, 1);
        assert_eq!(stats.repaired_normals, 1);
        assert_eq!(meta.bounds_min, [0.0, 0.0, -2.0]);
        assert_eq!(meta.bounds_max, [1.0, 1.0, 0.0]);
        assert_eq!(
            meta.primitives,
            vec![
                Primitive {
                    material: Some(3),
                    first_triangle: 0,
                    triangle_count: 1
                },
                Primitive {
                    material: None,
                    first_triangle: 1,
                    triangle_count: 1
                }
            ]
        );
        let r = MeshReader::open(&p).unwrap();
        assert_eq!(r.triangles().unwrap(), vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(r.normals().unwrap()[0], [0.0, 0.0, 1.0]);
        assert!(!r.meta().has_uvs);
        r.verify().unwrap();
    }

    #[test]
    fn sources_and_extra_attributes_round_trip_and_bad_ones_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.geom");
        let n = CHUNK_ELEMENTS + 5;
        let mut w = MeshWriter::create(&p, "attrs").unwrap();
        let pos: Vec<[f32; 3]> = (0..n).map(|i| [i as f32, 0.0, 0.0]).collect();
        w.push_positions(&pos).unwrap();
        let color = Attribute {
            name: "COLOR_0".into(),
            target: None,
            component: Component::U8,
            components: 3,
            normalized: true,
        };
        let k = w.add_attribute(color.clone()).unwrap();
        assert!(w.add_attribute(color.clone()).is_err(), "the same attribute twice");
        let bytes: Vec<u8> = (0..n * 3).map(|i| (i % 251) as u8).collect();
        for piece in bytes.chunks(3 * 1000) {
            w.push_attribute(k, piece).unwrap();
        }
        assert!(w.push_attribute(k, &[1, 2]).is_err(), "a partial element");
        let sources: Vec<u32> = (0..n as u32).map(|i| 2 * i + 1).collect();
        w.push_sources(&sources).unwrap();
        w.push_triangles(&[[0, 1, 2]]).unwrap();
        let (meta, ..) = w.finish().unwrap();
        assert!(meta.has_sources);
        assert_eq!(meta.attributes, vec![color.clone()]);
        let r = MeshReader::open(&p).unwrap();
        assert_eq!(r.sources().unwrap(), sources);
        let mut back = Vec::new();
        r.for_each_attribute_chunk(0, |first, c| {
            assert_eq!(first as usize * 3, back.len());
            back.extend_from_slice(c);
            Ok(())
        })
        .unwrap();
        assert_eq!(back, bytes);
        r.verify().unwrap();

        // Sources must increase; attributes and sources must cover every vertex.
        let mut w = MeshWriter::create(&p, "bad").unwrap();
        w.push_positions(&[[0.0; 3], [1.0; 3]]).unwrap();
        assert!(w.push_sources(&[3, 3]).is_err());
        let mut w = MeshWriter::create(&p, "bad").unwrap();
        w.push_positions(&[[0.0; 3], [1.0; 3]]).unwrap();
        let k = w.add_attribute(color).unwrap();
        w.push_attribute(k, &[1, 2, 3]).unwrap();
        let e = w.finish().unwrap_err().to_string();
        assert!(e.contains("COLOR_0") && e.contains("2 vertices"), "{e}");
        let mut w = MeshWriter::create(&p, "bad").unwrap();
        w.push_positions(&[[0.0; 3], [1.0; 3]]).unwrap();
        w.push_sources(&[4]).unwrap();
        assert!(w.finish().is_err());
    }

    #[test]
    fn rejects_bad_data() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.geom");
        let mut w = MeshWriter::create(&p, "bad").unwrap();
        assert!(w.push_positions(&[[f32::NAN, 0.0, 0.0]]).is_err());
        let mut w = MeshWriter::create(&p, "bad").unwrap();
        w.push_positions(&[[0.0; 3], [1.0; 3], [2.0, 0.0, 0.0]]).unwrap();
        w.push_triangles(&[[0, 1, 3]]).unwrap();
        let e = w.finish().unwrap_err().to_string();
        assert!(e.contains("'bad'") && e.contains("vertex 3"), "{e}");
    }
}
