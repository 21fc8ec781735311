//! The container: the one file layout that every store file uses (normative spec: `format/container.md`).
//!
//! ```text
//! header (16 B) | chunk payloads (zstd frames, back to back) | TOC (32 B per chunk) | metadata | footer (40 B)
//! ```
//! Bulk data is raw little-endian POD cut into chunks of at most [`CHUNK_ELEMENTS`] elements, each compressed
//! on its own and checksummed (CRC-32 of the compressed bytes), so a reader maps the file, checks one chunk
//! and decodes it without touching the others. Small metadata is bincode (see [`super::meta`]). The fixed
//! footer at the end makes truncation visible at once: a file whose footer does not describe its own length
//! is rejected before anything else is read.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use bytemuck::{Pod, Zeroable};
use memmap2::Mmap;

use super::pack::{read_member, Finished, Located};
use crate::error::{Error, IoContext, Result};

/// Magic at the start of every store file.
pub const MAGIC: [u8; 8] = *b"MSHLIGHT";
/// Magic at the very end of every store file.
pub const FOOTER_MAGIC: [u8; 8] = *b"MLFOOTER";
/// The container layout version this build writes and reads.
pub const CONTAINER_VERSION: u16 = 1;
/// Size of the header.
pub const HEADER_LEN: usize = 16;
/// Size of one table-of-contents entry.
pub const TOC_ENTRY_LEN: usize = 32;
/// Size of the footer.
pub const FOOTER_LEN: usize = 40;
/// Elements per chunk: element `i` of a stream lives in chunk `i / CHUNK_ELEMENTS` of that stream.
pub const CHUNK_ELEMENTS: usize = 1 << 16;
/// Largest element size any stream may declare (bounds what a reader may allocate for one chunk).
pub const MAX_ELEMENT_SIZE: usize = 64;
/// zstd level for bulk chunks: level 1 keeps import close to disk speed; geometry compresses little more at
/// higher levels.
pub const ZSTD_LEVEL: i32 = 1;

/// What a file holds; stored in its header and footer.
#[repr(u16)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FileKind {
    Manifest = 1,
    Scene = 2,
    Geometry = 3,
    History = 4,
    Importance = 5,
    /// Geometry of store version 2 (sources and extra attributes).
    Geometry2 = 6,
    /// The scene's bulk data: images and the accessors of skins and animations (store version 2).
    SceneData = 7,
    /// Importance of store version 3 (`M_T` weighted, f64; `D_mean`).
    Importance2 = 8,
    /// A task's record of the meshes it finished (`format/tasks.md`).
    TaskRecord = 9,
}

impl FileKind {
    fn from_u16(v: u16) -> Option<FileKind> {
        Some(match v {
            1 => FileKind::Manifest,
            2 => FileKind::Scene,
            3 => FileKind::Geometry,
            4 => FileKind::History,
            5 => FileKind::Importance,
            6 => FileKind::Geometry2,
            7 => FileKind::SceneData,
            8 => FileKind::Importance2,
            9 => FileKind::TaskRecord,
            _ => return None,
        })
    }
}

/// The fixed header (the first [`HEADER_LEN`] bytes) as laid out on disk.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
struct Header {
    magic: [u8; 8],
    version: u16,
    kind: u16,
    /// Must be zero: a newer writer's feature this reader does not know.
    flags: [u8; 4],
}

/// The fixed footer (the last [`FOOTER_LEN`] bytes) as laid out on disk.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
struct Footer {
    toc_offset: u64,
    toc_count: u32,
    meta_len: u32,
    /// CRC-32 of the table of contents and the metadata.
    crc: u32,
    version: u16,
    kind: u16,
    file_len: u64,
    magic: [u8; 8],
}

// The on-disk layouts have no padding: the structs are exactly the documented sizes.
const _: () = assert!(std::mem::size_of::<Header>() == HEADER_LEN);
const _: () = assert!(std::mem::size_of::<Footer>() == FOOTER_LEN);
const _: () = assert!(std::mem::size_of::<TocEntry>() == TOC_ENTRY_LEN);

/// Conversion between a record in memory and its little-endian bytes on disk (field by field; the
/// identity on little-endian machines, and its own inverse).
trait LittleEndian: Pod {
    fn swap_le(self) -> Self;

    fn to_disk(self) -> Vec<u8> {
        bytemuck::bytes_of(&self.swap_le()).to_vec()
    }

    /// The record at the start of `b` (which holds at least its size).
    fn from_disk(b: &[u8]) -> Self {
        bytemuck::pod_read_unaligned::<Self>(&b[..std::mem::size_of::<Self>()]).swap_le()
    }
}

impl LittleEndian for Header {
    fn swap_le(self) -> Self {
        Header {
            version: self.version.to_le(),
            kind: self.kind.to_le(),
            ..self
        }
    }
}

impl LittleEndian for Footer {
    fn swap_le(self) -> Self {
        Footer {
            toc_offset: self.toc_offset.to_le(),
            toc_count: self.toc_count.to_le(),
            meta_len: self.meta_len.to_le(),
            crc: self.crc.to_le(),
            version: self.version.to_le(),
            kind: self.kind.to_le(),
            file_len: self.file_len.to_le(),
            magic: self.magic,
        }
    }
}

impl LittleEndian for TocEntry {
    fn swap_le(self) -> Self {
        TocEntry {
            stream: self.stream.to_le(),
            elements: self.elements.to_le(),
            offset: self.offset.to_le(),
            comp_len: self.comp_len.to_le(),
            raw_len: self.raw_len.to_le(),
            crc: self.crc.to_le(),
            elem_size: self.elem_size.to_le(),
        }
    }
}

/// One entry of the table of contents: where a chunk is and how to check it.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
pub struct TocEntry {
    /// Stream id (per file kind; geometry: [`super::mesh::Stream`]).
    pub stream: u32,
    /// Number of elements in this chunk.
    pub elements: u32,
    /// Byte offset of the compressed payload in the file.
    pub offset: u64,
    /// Compressed length in bytes.
    pub comp_len: u32,
    /// Raw (decompressed) length in bytes: `elements * element size of the stream`.
    pub raw_len: u32,
    /// CRC-32 (IEEE) of the compressed payload.
    pub crc: u32,
    /// Size in bytes of one element of the stream.
    pub elem_size: u32,
}

/// Writes one container file. Streams are appended to chunk by chunk; `finish` writes TOC, metadata and
/// footer. The file is written under its final name but only becomes part of the store when a manifest
/// that lists it is committed; the commit fsyncs it then ([`super::Store::commit`]), which lets the kernel
/// write it back in the meantime instead of stalling the writer on every file.
///
/// After the first few megabytes, compression and writing move to a worker thread fed through a small
/// bounded queue, so that the producer (an importer parsing its input, a decimator) and zstd run on two
/// cores. Small files never start a thread. The bytes written are the same either way.
pub struct ContainerWriter {
    path: PathBuf,
    kind: FileKind,
    /// Raw bytes given so far.
    raw: u64,
    state: WriterState,
}

enum WriterState {
    Direct(Box<ChunkSink>),
    Piped {
        jobs: Option<std::sync::mpsc::SyncSender<Job>>,
        free: std::sync::mpsc::Receiver<Vec<u8>>,
        worker: Option<std::thread::JoinHandle<Result<Box<ChunkSink>>>>,
    },
    Done,
}

struct Job {
    stream: u32,
    elem_size: u32,
    elements: u32,
    raw: Vec<u8>,
}

/// Raw bytes written directly before the writer hands compression to a worker thread: two full chunks of
/// positions. A small file (an importance file of four short streams, a mesh of a few triangles) never
/// pays for a thread; 100,000 of them spawned 100,000 threads.
const DIRECT_BYTES: u64 = 2 * 12 * CHUNK_ELEMENTS as u64;
/// Raw chunks that may wait in the queue (bounds the writer's memory: 4 MiB a chunk at most).
const QUEUE_DEPTH: usize = 4;

/// Compresses chunks and appends them to the file.
struct ChunkSink {
    path: PathBuf,
    out: Out,
    pos: u64,
    toc: Vec<TocEntry>,
    zstd: zstd::bulk::Compressor<'static>,
    scratch: Vec<u8>,
}

/// Where a container's bytes go: its file, or memory until they pass a limit ([`super::pack`]).
enum Out {
    File(BufWriter<File>),
    Memory { buf: Vec<u8>, limit: usize },
}

impl Out {
    fn write_all(&mut self, path: &Path, bytes: &[u8]) -> Result<()> {
        if let Out::Memory { buf, limit } = self {
            if buf.len() + bytes.len() <= *limit {
                buf.extend_from_slice(bytes);
                return Ok(());
            }
            self.spill(path)?;
        }
        match self {
            Out::File(w) => w.write_all(bytes).at(path),
            Out::Memory { .. } => Err(Error::internal("container writer did not spill")),
        }
    }

    /// Move the bytes held in memory to the container's own file, which takes the rest.
    fn spill(&mut self, path: &Path) -> Result<()> {
        if let Out::Memory { buf, .. } = self {
            let mut w = BufWriter::with_capacity(1 << 20, super::safefs::create_write(path)?);
            w.write_all(buf).at(path)?;
            *self = Out::File(w);
        }
        Ok(())
    }
}

impl ChunkSink {
    fn put(&mut self, stream: u32, elem_size: u32, elements: u32, raw: &[u8]) -> Result<()> {
        let bound = zstd::zstd_safe::compress_bound(raw.len());
        self.scratch.resize(bound, 0);
        let n = self
            .zstd
            .compress_to_buffer(raw, &mut self.scratch[..])
            .at(&self.path)?;
        let comp = &self.scratch[..n];
        self.out.write_all(&self.path, comp)?;
        self.toc.push(TocEntry {
            stream,
            elements,
            offset: self.pos,
            comp_len: n as u32,
            raw_len: raw.len() as u32,
            crc: crc32fast::hash(comp),
            elem_size,
        });
        self.pos += n as u64;
        Ok(())
    }
}

impl ContainerWriter {
    /// Create `path` (truncating any leftover of an earlier, uncommitted attempt).
    pub fn create(path: &Path, kind: FileKind) -> Result<ContainerWriter> {
        let file = super::safefs::create_write(path)?;
        Self::start(path, kind, Out::File(BufWriter::with_capacity(1 << 20, file)))
    }

    /// A writer for a container that may be packed ([`super::pack`]): held in memory while it stays within
    /// [`super::pack::MEMBER_LIMIT`] bytes, moved to `path` (created then) once it grows past them.
    /// [`Self::finish_packed`] says which it became.
    pub fn create_packable(path: &Path, kind: FileKind) -> Result<ContainerWriter> {
        let out = Out::Memory {
            buf: Vec::new(),
            limit: super::pack::MEMBER_LIMIT,
        };
        Self::start(path, kind, out)
    }

    fn start(path: &Path, kind: FileKind, mut out: Out) -> Result<ContainerWriter> {
        let header = Header {
            magic: MAGIC,
            version: CONTAINER_VERSION,
            kind: kind as u16,
            flags: [0; 4],
        };
        out.write_all(path, &header.to_disk())?;
        let zstd = compressor(path)?;
        Ok(ContainerWriter {
            path: path.to_path_buf(),
            kind,
            raw: 0,
            state: WriterState::Direct(Box::new(ChunkSink {
                path: path.to_path_buf(),
                out,
                pos: HEADER_LEN as u64,
                toc: Vec::new(),
                zstd,
                scratch: Vec::new(),
            })),
        })
    }

    /// Append one chunk of `stream` holding `data` (at most [`CHUNK_ELEMENTS`] elements).
    pub fn write_chunk<T: Pod>(&mut self, stream: u32, data: &[T]) -> Result<()> {
        debug_assert!(data.len() <= CHUNK_ELEMENTS);
        let raw: &[u8] = bytemuck::cast_slice(data);
        self.write_raw_chunk(stream, std::mem::size_of::<T>() as u32, data.len() as u32, raw)
    }

    /// Append one chunk of raw bytes: `elements` elements of `elem_size` bytes.
    pub fn write_raw_chunk(&mut self, stream: u32, elem_size: u32, elements: u32, raw: &[u8]) -> Result<()> {
        debug_assert_eq!(raw.len(), elem_size as usize * elements as usize);
        if self.raw > DIRECT_BYTES {
            self.start_worker();
        }
        self.raw += raw.len() as u64;
        match &mut self.state {
            WriterState::Direct(sink) => sink.put(stream, elem_size, elements, raw),
            WriterState::Piped { jobs, free, worker } => {
                let mut buf = free.try_recv().unwrap_or_default();
                buf.clear();
                buf.extend_from_slice(raw);
                let job = Job {
                    stream,
                    elem_size,
                    elements,
                    raw: buf,
                };
                if jobs.as_ref().is_some_and(|j| j.send(job).is_ok()) {
                    return Ok(());
                }
                // The worker stopped: it failed, and its error says why.
                jobs.take();
                match worker.take().map(|w| w.join()) {
                    Some(Ok(Err(e))) => Err(e),
                    _ => Err(Error::io(
                        &self.path,
                        std::io::Error::other("chunk writer thread stopped"),
                    )),
                }
            }
            WriterState::Done => Err(Error::io(&self.path, std::io::Error::other("writer already failed"))),
        }
    }

    fn start_worker(&mut self) {
        if !matches!(self.state, WriterState::Direct(_)) {
            return;
        }
        let WriterState::Direct(mut sink) = std::mem::replace(&mut self.state, WriterState::Done) else {
            return;
        };
        let (jobs, rx) = std::sync::mpsc::sync_channel::<Job>(QUEUE_DEPTH);
        let (free_tx, free) = std::sync::mpsc::channel::<Vec<u8>>();
        let worker = std::thread::Builder::new()
            .name("meshlight-chunks".into())
            .spawn(move || {
                for job in rx {
                    sink.put(job.stream, job.elem_size, job.elements, &job.raw)?;
                    let _ = free_tx.send(job.raw);
                }
                Ok(sink)
            });
        match worker {
            Ok(w) => {
                self.state = WriterState::Piped {
                    jobs: Some(jobs),
                    free,
                    worker: Some(w),
                }
            }
            // No thread to be had: the sink went with the failed closure, so the writer fails cleanly.
            Err(_) => self.state = WriterState::Done,
        }
    }

    /// Append a whole stream, cutting it into chunks.
    pub fn write_stream<T: Pod>(&mut self, stream: u32, data: &[T]) -> Result<()> {
        for c in data.chunks(CHUNK_ELEMENTS) {
            self.write_chunk(stream, c)?;
        }
        Ok(())
    }

    /// Write TOC, metadata and footer and flush (no fsync: the commit does it). Returns the file's length.
    /// A packable writer still in memory writes its file now.
    pub fn finish(self, meta: &[u8]) -> Result<u64> {
        self.finish_inner(meta, false, false).map(|f| f.len())
    }

    /// As [`Self::finish`], and fsync the file.
    pub fn finish_synced(self, meta: &[u8]) -> Result<u64> {
        self.finish_inner(meta, true, false).map(|f| f.len())
    }

    /// As [`Self::finish`], but a packable writer still in memory hands back its bytes for a pack.
    pub fn finish_packed(self, meta: &[u8]) -> Result<Finished> {
        self.finish_inner(meta, false, true)
    }

    fn finish_inner(mut self, meta: &[u8], sync: bool, packed: bool) -> Result<Finished> {
        let mut sink = match std::mem::replace(&mut self.state, WriterState::Done) {
            WriterState::Direct(sink) => sink,
            WriterState::Piped { jobs, worker, .. } => {
                drop(jobs);
                match worker.map(|w| w.join()) {
                    Some(Ok(r)) => r?,
                    _ => {
                        return Err(Error::io(
                            &self.path,
                            std::io::Error::other("chunk writer thread stopped"),
                        ))
                    }
                }
            }
            WriterState::Done => {
                return Err(Error::io(&self.path, std::io::Error::other("writer already failed")));
            }
        };
        // Chunks of one stream are listed together and in order, whatever order they were written in.
        sink.toc.sort_by_key(|e| e.stream);
        let toc_offset = sink.pos;
        let mut tail = Vec::with_capacity(sink.toc.len() * TOC_ENTRY_LEN + meta.len() + FOOTER_LEN);
        for e in &sink.toc {
            tail.extend_from_slice(&e.to_disk());
        }
        tail.extend_from_slice(meta);
        let crc = crc32fast::hash(&tail);
        let file_len = toc_offset + tail.len() as u64 + FOOTER_LEN as u64;
        let meta_len = u32::try_from(meta.len()).map_err(|_| Error::corrupt(&self.path, "metadata over 4 GiB"))?;
        let footer = Footer {
            toc_offset,
            toc_count: sink.toc.len() as u32,
            meta_len,
            crc,
            version: CONTAINER_VERSION,
            kind: self.kind as u16,
            file_len,
            magic: FOOTER_MAGIC,
        };
        tail.extend_from_slice(&footer.to_disk());
        sink.out.write_all(&self.path, &tail)?;
        if !packed {
            sink.out.spill(&self.path)?;
        }
        let ChunkSink { out, zstd, .. } = *sink;
        recycle(zstd);
        match out {
            Out::Memory { buf, .. } => Ok(Finished::Member(buf)),
            Out::File(w) => {
                let file = w.into_inner().map_err(|e| Error::io(&self.path, e.into_error()))?;
                if sync {
                    file.sync_all().at(&self.path)?;
                }
                Ok(Finished::File(file_len))
            }
        }
    }
}

/// A container file opened for reading through a memory map. Opening checks the header, the footer, the
/// table of contents and the metadata checksum; chunks are checked one by one as they are read.
pub struct ContainerReader {
    path: PathBuf,
    map: Bytes,
    kind: FileKind,
    toc: Vec<TocEntry>,
    meta: std::ops::Range<usize>,
}

impl ContainerReader {
    /// Open and check `path`, which must hold a file of `kind`.
    pub fn open(path: &Path, kind: FileKind) -> Result<ContainerReader> {
        Self::open_either(path, &[kind])
    }

    /// Open and check `path`, which must hold a file of one of `kinds` ([`ContainerReader::kind`] says
    /// which): a reader of a file whose layout changed with the store version accepts both.
    pub fn open_either(path: &Path, kinds: &[FileKind]) -> Result<ContainerReader> {
        Self::open_located(&Located::file(path), kinds)
    }

    /// Open and check a file or a pack's member ([`super::pack`]). A member is read whole (it is small);
    /// messages name it `PACK#OFFSET+LEN`.
    pub fn open_located(loc: &Located, kinds: &[FileKind]) -> Result<ContainerReader> {
        match loc.member {
            None => {
                // Store files are opened without following a link (and must be regular files).
                let file = super::safefs::open_read(&loc.path)?;
                let map = crate::util::mmap::map_open(&file, &loc.path)?;
                Self::from_map(&loc.path, Bytes::Map(map), kinds)
            }
            Some(m) => Self::from_map(&loc.display_path(), Bytes::Owned(read_member(loc, m)?), kinds),
        }
    }

    fn from_map(path: &Path, map: Bytes, kinds: &[FileKind]) -> Result<ContainerReader> {
        let b: &[u8] = &map;
        let len = b.len();
        if len < HEADER_LEN + FOOTER_LEN {
            return Err(Error::corrupt(
                path,
                format!("file is {len} bytes, too short for a store file (truncated?)"),
            ));
        }
        let h = Header::from_disk(b);
        if h.magic != MAGIC {
            return Err(Error::corrupt(path, "not a meshlight store file (bad magic)"));
        }
        let f = Footer::from_disk(&b[len - FOOTER_LEN..]);
        if f.magic != FOOTER_MAGIC {
            return Err(Error::corrupt(path, "footer magic missing (file truncated or damaged)"));
        }
        if h.version != CONTAINER_VERSION || f.version != h.version {
            return Err(Error::version(
                path,
                h.version.max(f.version) as u32,
                CONTAINER_VERSION as u32,
            ));
        }
        if h.flags != [0; 4] {
            return Err(Error::corrupt(
                path,
                "unknown header flags (written by a newer meshlight?)",
            ));
        }
        let hkind = h.kind;
        if hkind != f.kind {
            return Err(Error::corrupt(path, "header and footer disagree on the file kind"));
        }
        let kind = match FileKind::from_u16(hkind) {
            Some(k) if kinds.contains(&k) => k,
            Some(k) => {
                let want: Vec<String> = kinds.iter().map(|k| format!("{k:?}")).collect();
                return Err(Error::corrupt(
                    path,
                    format!("holds {k:?}, expected {}", want.join(" or ")),
                ));
            }
            None => return Err(Error::corrupt(path, format!("unknown file kind {hkind}"))),
        };
        let file_len = f.file_len;
        if file_len != len as u64 {
            return Err(Error::corrupt(
                path,
                format!("footer says {file_len} bytes, file has {len} (truncated or extended)"),
            ));
        }
        let toc_offset = f.toc_offset;
        let toc_count = f.toc_count as u64;
        let meta_len = f.meta_len as u64;
        let tail_end = (len - FOOTER_LEN) as u64;
        let toc_bytes = toc_count * TOC_ENTRY_LEN as u64;
        if toc_offset < HEADER_LEN as u64 || toc_offset.checked_add(toc_bytes + meta_len) != Some(tail_end) {
            return Err(Error::corrupt(path, "table of contents does not fit the file"));
        }
        let tail = &b[toc_offset as usize..tail_end as usize];
        if crc32fast::hash(tail) != f.crc {
            return Err(crate::error::StoreError::Corrupt {
                path: path.to_path_buf(),
                chunk: None,
                offset: Some(toc_offset),
                msg: "table of contents or metadata checksum mismatch".into(),
            }
            .into());
        }
        let mut toc = Vec::with_capacity(toc_count as usize);
        let mut prev_stream = 0u32;
        for i in 0..toc_count as usize {
            let e = TocEntry::from_disk(&tail[i * TOC_ENTRY_LEN..(i + 1) * TOC_ENTRY_LEN]);
            let ok_range = e.offset >= HEADER_LEN as u64
                && e.offset
                    .checked_add(e.comp_len as u64)
                    .is_some_and(|end| end <= toc_offset);
            let ok_size = e.elem_size >= 1
                && e.elem_size as usize <= MAX_ELEMENT_SIZE
                && e.elements as usize <= CHUNK_ELEMENTS
                && e.raw_len as u64 == e.elements as u64 * e.elem_size as u64;
            if !ok_range || !ok_size || e.stream < prev_stream {
                return Err(Error::corrupt_chunk(
                    path,
                    i as u64,
                    e.offset,
                    "table-of-contents entry is inconsistent",
                ));
            }
            prev_stream = e.stream;
            toc.push(e);
        }
        let meta_start = (toc_offset + toc_bytes) as usize;
        let meta = meta_start..meta_start + meta_len as usize;
        Ok(ContainerReader {
            path: path.to_path_buf(),
            map,
            kind,
            toc,
            meta,
        })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file kind.
    pub fn kind(&self) -> FileKind {
        self.kind
    }

    /// The metadata bytes (already checksummed).
    pub fn meta(&self) -> &[u8] {
        &self.map[self.meta.clone()]
    }

    /// The table of contents.
    pub fn toc(&self) -> &[TocEntry] {
        &self.toc
    }

    /// The file's length.
    pub fn len(&self) -> u64 {
        self.map.len() as u64
    }

    /// Whether the file is empty (never true for a valid container).
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }

    /// Indices into the TOC of the chunks of `stream`, in order.
    pub fn stream_chunks(&self, stream: u32) -> std::ops::Range<usize> {
        let start = self.toc.partition_point(|e| e.stream < stream);
        let end = self.toc.partition_point(|e| e.stream <= stream);
        start..end
    }

    /// Number of elements in `stream`.
    pub fn stream_len(&self, stream: u32) -> u64 {
        self.toc[self.stream_chunks(stream)]
            .iter()
            .map(|e| e.elements as u64)
            .sum()
    }

    /// Check and decode chunk `index` (of the TOC) into `out` (resized to the raw length).
    pub fn read_chunk_into(&self, index: usize, out: &mut Vec<u8>) -> Result<()> {
        let e = self.toc[index];
        let start = e.offset as usize;
        let comp = &self.map[start..start + e.comp_len as usize];
        if crc32fast::hash(comp) != e.crc {
            return Err(Error::corrupt_chunk(
                &self.path,
                index as u64,
                e.offset,
                "chunk checksum mismatch",
            ));
        }
        out.clear();
        out.resize(e.raw_len as usize, 0);
        let n = decompress(comp, &mut out[..]).map_err(|err| {
            Error::corrupt_chunk(
                &self.path,
                index as u64,
                e.offset,
                format!("chunk does not decode: {err}"),
            )
        })?;
        if n != e.raw_len as usize {
            return Err(Error::corrupt_chunk(
                &self.path,
                index as u64,
                e.offset,
                format!("chunk decodes to {n} bytes, expected {}", e.raw_len),
            ));
        }
        self.release(start, e.comp_len as usize);
        Ok(())
    }

    /// Read the whole of `stream` as elements of `T`, checking every chunk.
    pub fn read_stream<T: Pod>(&self, stream: u32) -> Result<Vec<T>> {
        let mut out: Vec<T> = Vec::new();
        self.for_each_chunk(stream, |_, chunk: &[T]| {
            out.extend_from_slice(chunk);
            Ok(())
        })?;
        Ok(out)
    }

    /// Call `f(first_element, chunk)` for every chunk of `stream` in order; only one decoded chunk is in
    /// memory at a time.
    pub fn for_each_chunk<T: Pod>(&self, stream: u32, mut f: impl FnMut(u64, &[T]) -> Result<()>) -> Result<()> {
        let size = std::mem::size_of::<T>() as u32;
        let mut buf: Vec<u8> = Vec::new();
        let mut typed: Vec<T> = Vec::new();
        let mut first = 0u64;
        for i in self.stream_chunks(stream) {
            let e = self.toc[i];
            if e.elem_size != size {
                return Err(Error::corrupt_chunk(
                    &self.path,
                    i as u64,
                    e.offset,
                    format!("stream {stream} has {}-byte elements, expected {size}", e.elem_size),
                ));
            }
            self.read_chunk_into(i, &mut buf)?;
            // The decoded bytes are not necessarily aligned for T: copy into a typed buffer.
            typed.clear();
            typed.resize(e.elements as usize, T::zeroed());
            bytemuck::cast_slice_mut::<T, u8>(&mut typed).copy_from_slice(&buf);
            f(first, &typed)?;
            first += e.elements as u64;
        }
        Ok(())
    }

    /// Check every chunk's checksum and that it decodes to its declared length.
    pub fn verify(&self) -> Result<()> {
        let mut buf = Vec::new();
        for i in 0..self.toc.len() {
            self.read_chunk_into(i, &mut buf)?;
        }
        Ok(())
    }

    /// Drop the mapped pages of a chunk already read, so that streaming a large file does not grow the
    /// resident set.
    fn release(&self, start: usize, len: usize) {
        if let Bytes::Map(m) = &self.map {
            crate::util::mmap::release(m, start, start + len);
        }
    }
}

thread_local! {
    /// Each thread's decompression context: making one per chunk cost more than decoding a small chunk.
    static DECOMPRESSOR: std::cell::RefCell<Option<zstd::bulk::Decompressor<'static>>> =
        const { std::cell::RefCell::new(None) };
    /// Compression contexts finished writers left on this thread, for the next writer.
    static COMPRESSORS: std::cell::RefCell<Vec<zstd::bulk::Compressor<'static>>> =
        const { std::cell::RefCell::new(Vec::new()) };
}

fn decompress(comp: &[u8], out: &mut [u8]) -> std::io::Result<usize> {
    DECOMPRESSOR.with(|d| {
        let mut d = d.borrow_mut();
        if d.is_none() {
            *d = Some(zstd::bulk::Decompressor::new()?);
        }
        match d.as_mut() {
            Some(d) => d.decompress_to_buffer(comp, out),
            None => Err(std::io::Error::other("no zstd decompressor")),
        }
    })
}

/// A compression context at [`ZSTD_LEVEL`]: one a finished writer left on this thread, or a new one.
fn compressor(path: &Path) -> Result<zstd::bulk::Compressor<'static>> {
    match COMPRESSORS.with(|c| c.borrow_mut().pop()) {
        Some(c) => Ok(c),
        None => zstd::bulk::Compressor::new(ZSTD_LEVEL).at(path),
    }
}

/// Keep a finished writer's context for the next writer on this thread (a few per thread at most).
fn recycle(c: zstd::bulk::Compressor<'static>) {
    COMPRESSORS.with(|v| {
        let mut v = v.borrow_mut();
        if v.len() < 2 {
            v.push(c);
        }
    });
}

/// A container's bytes: its file mapped, or a pack member read into memory.
enum Bytes {
    Map(Mmap),
    Owned(Vec<u8>),
}

impl std::ops::Deref for Bytes {
    type Target = [u8];

    fn deref(&self) -> &[u8] {
        match self {
            Bytes::Map(m) => m,
            Bytes::Owned(v) => v,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(dir: &Path) -> PathBuf {
        let p = dir.join("x.bin");
        let mut w = ContainerWriter::create(&p, FileKind::Geometry).unwrap();
        let data: Vec<[f32; 3]> = (0..100_000).map(|i| [i as f32, 0.5, -(i as f32)]).collect();
        w.write_stream(0, &data).unwrap();
        w.write_stream(3, &[[1u32, 2, 3]]).unwrap();
        w.finish(b"hello").unwrap();
        p
    }

    #[test]
    fn layout_sizes_match_the_spec() {
        let e = TocEntry {
            stream: 1,
            elements: 2,
            offset: 3,
            comp_len: 4,
            raw_len: 5,
            crc: 6,
            elem_size: 7,
        };
        let v = e.to_disk();
        assert_eq!(v.len(), TOC_ENTRY_LEN);
        assert_eq!(TocEntry::from_disk(&v), e);
        // format/container.md: stream@0 elements@4 offset@8 comp_len@16 raw_len@20 crc@24 elem_size@28.
        assert_eq!(&v[0..4], &1u32.to_le_bytes());
        assert_eq!(&v[8..16], &3u64.to_le_bytes());
        assert_eq!(&v[16..20], &4u32.to_le_bytes());
        assert_eq!(&v[28..32], &7u32.to_le_bytes());
    }

    #[test]
    fn a_packable_container_is_the_bytes_of_its_file_and_spills_to_it_when_large() {
        let dir = tempfile::tempdir().unwrap();
        let write = |path: &Path, packable: bool, n: usize| {
            let mut w = if packable {
                ContainerWriter::create_packable(path, FileKind::Geometry).unwrap()
            } else {
                ContainerWriter::create(path, FileKind::Geometry).unwrap()
            };
            // Incompressible, so that the size passes the limit with the element count.
            let data: Vec<u32> = (0..n as u32)
                .map(|i| i.wrapping_mul(2_654_435_761).rotate_left(7))
                .collect();
            w.write_stream(0, &data).unwrap();
            w.finish_packed(b"meta").unwrap()
        };
        // Small: in memory, byte for byte the file, and no file made.
        let (small, file) = (dir.path().join("small"), dir.path().join("file"));
        let Finished::Member(bytes) = write(&small, true, 1000) else {
            panic!("a small container was not kept for a pack")
        };
        assert!(!small.exists());
        assert!(matches!(write(&file, false, 1000), Finished::File(n) if n == bytes.len() as u64));
        assert_eq!(std::fs::read(&file).unwrap(), bytes);
        // Past the limit (and past the writer's direct chunks, so through its worker thread): its own file.
        let (big, big_file) = (dir.path().join("big"), dir.path().join("big-file"));
        let n = 8 * CHUNK_ELEMENTS;
        assert!(n as u64 * 4 > DIRECT_BYTES);
        assert!(n * 4 > super::super::pack::MEMBER_LIMIT);
        let Finished::File(len) = write(&big, true, n) else {
            panic!("a large container was kept in memory")
        };
        write(&big_file, false, n);
        assert_eq!(std::fs::read(&big).unwrap(), std::fs::read(&big_file).unwrap());
        assert_eq!(len, std::fs::metadata(&big).unwrap().len());
        let r = ContainerReader::open(&big, FileKind::Geometry).unwrap();
        assert_eq!(r.stream_len(0), n as u64);
        // A member reads back as the file does.
        std::fs::write(dir.path().join("pack"), [&b"xyz"[..], &bytes].concat()).unwrap();
        let loc = Located {
            path: dir.path().join("pack"),
            member: Some(super::super::pack::Member {
                offset: 3,
                len: bytes.len() as u64,
            }),
            pack: None,
        };
        let m = ContainerReader::open_located(&loc, &[FileKind::Geometry]).unwrap();
        let whole = ContainerReader::open(&file, FileKind::Geometry).unwrap();
        assert_eq!(m.read_stream::<u32>(0).unwrap(), whole.read_stream::<u32>(0).unwrap());
        assert_eq!(m.meta(), b"meta");
    }

    #[test]
    fn round_trip_and_footer_layout() {
        let dir = tempfile::tempdir().unwrap();
        let p = sample(dir.path());
        let r = ContainerReader::open(&p, FileKind::Geometry).unwrap();
        assert_eq!(r.meta(), b"hello");
        assert_eq!(r.stream_len(0), 100_000);
        assert_eq!(r.stream_chunks(0).len(), 2);
        let back: Vec<[f32; 3]> = r.read_stream(0).unwrap();
        assert_eq!(back[99_999], [99_999.0, 0.5, -99_999.0]);
        assert_eq!(r.read_stream::<[u32; 3]>(3).unwrap(), vec![[1, 2, 3]]);
        assert!(r.read_stream::<[u32; 3]>(1).unwrap().is_empty());
        let bytes = std::fs::read(&p).unwrap();
        let f = &bytes[bytes.len() - FOOTER_LEN..];
        assert_eq!(&f[32..], b"MLFOOTER");
        assert_eq!(u64::from_le_bytes(f[24..32].try_into().unwrap()), bytes.len() as u64);
        assert_eq!(Footer::from_disk(f).file_len, bytes.len() as u64);
        assert_eq!(&bytes[..8], b"MSHLIGHT");
        assert!(ContainerReader::open(&p, FileKind::Scene).is_err());
    }

    #[test]
    fn every_truncation_and_every_flipped_byte_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("small.bin");
        let mut w = ContainerWriter::create(&p, FileKind::History).unwrap();
        w.write_stream(0, &[1u32, 2, 3, 4, 5, 6, 7]).unwrap();
        w.write_stream(2, &[[0.25f32, 9.0]]).unwrap();
        w.finish(b"meta").unwrap();
        let good = std::fs::read(&p).unwrap();
        let q = dir.path().join("bad.bin");
        let check = |bytes: &[u8]| -> bool {
            std::fs::write(&q, bytes).unwrap();
            match ContainerReader::open(&q, FileKind::History) {
                Err(_) => true,
                Ok(r) => r.verify().is_err(),
            }
        };
        for n in 0..good.len() {
            assert!(check(&good[..n]), "prefix of {n} bytes accepted");
        }
        for i in 0..good.len() {
            for bit in [0x01u8, 0x80] {
                let mut b = good.clone();
                b[i] ^= bit;
                assert!(check(&b), "flip of byte {i} accepted");
            }
        }
    }
}
