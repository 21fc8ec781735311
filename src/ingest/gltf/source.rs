//! The bytes behind a glTF asset: the GLB container (glTF 2.0 spec, section 4.4 "Binary glTF Layout") or a
//! `.gltf` JSON file, and the buffers it names (section 3.6.1 "Buffers": the GLB `BIN` chunk, external files
//! by relative URI, or base64 `data:` URIs).
//!
//! Files are memory-mapped and never copied: the GLB `BIN` chunk is borrowed from the map of the whole
//! file. Every length a header or the JSON declares is checked against the bytes that exist before any
//! slice is taken, and pages already streamed can be dropped from the resident set ([`Input::release`]), so
//! importing a file of many GiB keeps memory bounded.

use std::ops::Range;
use std::path::{Path, PathBuf};

use base64::Engine as _;
use gltf::json;
use memmap2::Mmap;

use crate::error::{Error, Result};

/// `glTF` magic at the start of a GLB file.
const GLB_MAGIC: &[u8; 4] = b"glTF";
/// Chunk type of the JSON chunk (`JSON` in ASCII, little-endian).
const CHUNK_JSON: u32 = 0x4E4F_534A;
/// Chunk type of the binary chunk (`BIN\0`).
const CHUNK_BIN: u32 = 0x004E_4942;
const GLB_HEADER_LEN: usize = 12;
const CHUNK_HEADER_LEN: usize = 8;

/// The asset file, mapped, with where its JSON and (for GLB) its binary chunk are.
pub(super) struct Source {
    path: PathBuf,
    map: Mmap,
    json: Range<usize>,
    bin: Option<Range<usize>>,
    glb: bool,
}

/// Where a buffer's bytes live.
enum Backing {
    /// In the asset file's own map (the GLB `BIN` chunk).
    Main,
    /// A mapped external file.
    File(Mmap),
    /// Decoded from a `data:` URI.
    Owned(Vec<u8>),
    /// Decompressed (EXT_meshopt_compression, KHR_draco_mesh_compression): priced by the importer before
    /// it was decoded, and not part of the file's bytes for progress.
    Decoded(Vec<u8>),
}

struct Buffer {
    backing: Backing,
    /// The buffer's bytes within its backing (exactly the declared `byteLength`).
    range: Range<usize>,
}

/// The asset file and every buffer it declares, each checked to hold at least its declared length.
pub(super) struct Input {
    source: Source,
    buffers: Vec<Buffer>,
    /// Bytes released so far: what the import has read, for progress.
    read: std::cell::Cell<u64>,
    /// Per buffer view, the buffer it was decoded into (EXT_meshopt_compression).
    decoded: Vec<Option<usize>>,
    /// Per (mesh, primitive) decoded from KHR_draco_mesh_compression, its arrays' buffers.
    draco: std::collections::HashMap<(usize, usize), DracoBuffers>,
}

/// The buffers a Draco-compressed primitive was decoded into: `(buffer, element count)` of its positions
/// (f32 x 3), normals (f32 x 3), texture coordinates (f32 x 2) and indices (u32).
#[derive(Clone, Copy, Debug)]
pub(super) struct DracoBuffers {
    pub positions: (usize, usize),
    pub normals: Option<(usize, usize)>,
    pub uvs: Option<(usize, usize)>,
    pub indices: (usize, usize),
}

fn map_file(path: &Path) -> Result<Mmap> {
    let map = crate::ingest::input::map_regular(path)?;
    // Geometry is streamed front to back: let the kernel read ahead.
    let _ = map.advise(memmap2::Advice::Sequential);
    Ok(map)
}

fn le_u32(b: &[u8], at: usize) -> Option<u32> {
    let s = b.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes(s.try_into().ok()?))
}

impl Source {
    /// Map `path` and find its JSON (and binary chunk, for GLB). A file that starts with the GLB magic is
    /// read as GLB whatever its extension; a `.glb` that does not is an error.
    pub(super) fn open(path: &Path) -> Result<Source> {
        let map = map_file(path)?;
        let is_glb_name = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case("glb"));
        let glb = map.starts_with(GLB_MAGIC);
        let (json, bin) = if glb {
            parse_glb(path, &map)?
        } else if is_glb_name {
            return Err(Error::parse(
                path,
                Some(0),
                "not a GLB file: it does not start with the magic 'glTF'",
            ));
        } else {
            (0..map.len(), None)
        };
        Ok(Source {
            path: path.to_path_buf(),
            map,
            json,
            bin,
            glb,
        })
    }

    /// Whether the file is a GLB container.
    pub(super) fn is_glb(&self) -> bool {
        self.glb
    }

    /// The JSON text (for GLB, the JSON chunk without its trailing padding).
    pub(super) fn json(&self) -> &[u8] {
        let b = self.map.get(self.json.clone()).unwrap_or_default();
        // The spec forbids a byte order mark but lets readers skip one.
        let b = b.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(b);
        // The spec pads the JSON chunk with spaces; some writers pad with zeros, which a JSON parser rejects.
        let end = b.iter().rposition(|&c| c != b' ' && c != 0).map_or(0, |i| i + 1);
        &b[..end]
    }

    /// Length of the asset file in bytes.
    pub(super) fn len(&self) -> u64 {
        self.map.len() as u64
    }
}

/// Parse the GLB header and chunk headers. Returns the byte ranges of the JSON chunk and of the first `BIN`
/// chunk; chunks of unknown type are skipped, as the spec asks.
fn parse_glb(path: &Path, b: &[u8]) -> Result<(Range<usize>, Option<Range<usize>>)> {
    let file_len = b.len();
    if file_len < GLB_HEADER_LEN {
        return Err(Error::parse(
            path,
            Some(0),
            format!("GLB header truncated: the file has {file_len} bytes, the header needs {GLB_HEADER_LEN}"),
        ));
    }
    let version = le_u32(b, 4).unwrap_or(0);
    if version != 2 {
        return Err(Error::unsupported(
            path,
            format!("GLB container version {version} (meshlight reads glTF 2.0, GLB version 2)"),
        ));
    }
    let declared = le_u32(b, 8).unwrap_or(0) as usize;
    if declared > file_len {
        return Err(Error::parse(
            path,
            Some(8),
            format!("GLB header says the file has {declared} bytes, but it has {file_len} (truncated?)"),
        ));
    }
    if declared < GLB_HEADER_LEN {
        return Err(Error::parse(
            path,
            Some(8),
            format!("GLB header declares a length of {declared} bytes, less than the header itself"),
        ));
    }
    // Bytes past the declared length are not part of the container.
    let end = declared;
    let mut at = GLB_HEADER_LEN;
    let mut json = None;
    let mut bin = None;
    while at < end {
        if end - at < CHUNK_HEADER_LEN {
            return Err(Error::parse(
                path,
                Some(at as u64),
                format!(
                    "GLB chunk header truncated: {} bytes left, a chunk header needs 8",
                    end - at
                ),
            ));
        }
        let (Some(len), Some(kind)) = (le_u32(b, at), le_u32(b, at + 4)) else {
            return Err(Error::parse(path, Some(at as u64), "GLB chunk header truncated"));
        };
        let start = at + CHUNK_HEADER_LEN;
        let chunk_end = start.checked_add(len as usize).filter(|&e| e <= end).ok_or_else(|| {
            Error::parse(
                path,
                Some(at as u64),
                format!("GLB chunk of {len} bytes at byte {start} runs past the end of the container ({end} bytes)"),
            )
        })?;
        match kind {
            _ if json.is_none() && kind != CHUNK_JSON => {
                return Err(Error::parse(
                    path,
                    Some(at as u64),
                    format!("the first GLB chunk must be JSON, found chunk type 0x{kind:08x}"),
                ));
            }
            CHUNK_JSON if json.is_some() => {
                return Err(Error::parse(path, Some(at as u64), "GLB has a second JSON chunk"));
            }
            CHUNK_JSON => json = Some(start..chunk_end),
            CHUNK_BIN if bin.is_none() => bin = Some(start..chunk_end),
            _ => {}
        }
        at = chunk_end;
    }
    let json = json.ok_or_else(|| Error::parse(path, Some(GLB_HEADER_LEN as u64), "GLB has no JSON chunk"))?;
    Ok((json, bin))
}

impl Input {
    /// Resolve every buffer of `root` and check that it holds its declared `byteLength`. A `data:` URI is
    /// decoded into memory, so its size is checked against `memory_limit` first. A URI is a file inside
    /// the asset's folder unless `allow_outside` ([`crate::ingest::resolve_uri`]).
    /// With `meshopt` (EXT_meshopt_compression, [`super::meshopt`]), fallback buffers are left empty and
    /// every compressed view is decoded here into a buffer of its own ([`Self::decoded_view`]).
    pub(super) fn new(
        source: Source,
        root: &json::Root,
        memory_limit: u64,
        allow_outside: bool,
        meshopt: Option<&super::meshopt::Plan>,
    ) -> Result<Input> {
        let path = source.path.clone();
        let dir = crate::ingest::input::scene_dir(&path);
        let mut buffers = Vec::with_capacity(root.buffers.len());
        for (i, b) in root.buffers.iter().enumerate() {
            let declared = b.byte_length.0;
            if meshopt.is_some_and(|m| m.fallback.get(i).copied().unwrap_or(false)) {
                buffers.push(Buffer {
                    backing: Backing::Owned(Vec::new()),
                    range: 0..0,
                });
                continue;
            }
            let (backing, have, what): (Backing, usize, String) = match &b.uri {
                None => match &source.bin {
                    Some(r) => (Backing::Main, r.len(), "the GLB BIN chunk".into()),
                    None => {
                        return Err(Error::parse(
                            &path,
                            None,
                            format!("buffer {i} has no uri, and the file has no GLB BIN chunk for it"),
                        ))
                    }
                },
                Some(uri) if uri.starts_with("data:") => {
                    let bytes = decode_data_uri(&path, &format!("buffer {i}"), uri, memory_limit)?;
                    let n = bytes.len();
                    (Backing::Owned(bytes), n, "its data URI".into())
                }
                Some(uri) => {
                    let file = crate::ingest::resolve_uri(&dir, uri, allow_outside)
                        .map_err(|e| e.at(&path, &format!("buffer {i}")))?;
                    let map = map_file(&file)?;
                    let n = map.len();
                    (Backing::File(map), n, format!("'{}'", file.display()))
                }
            };
            if declared > have as u64 {
                return Err(Error::parse(
                    &path,
                    None,
                    format!("buffer {i} declares {declared} bytes, but {what} holds only {have}"),
                ));
            }
            let base = match backing {
                Backing::Main => source.bin.as_ref().map_or(0, |r| r.start),
                _ => 0,
            };
            buffers.push(Buffer {
                backing,
                range: base..base + declared as usize,
            });
        }
        let mut input = Input {
            source,
            buffers,
            read: std::cell::Cell::new(0),
            decoded: Vec::new(),
            draco: Default::default(),
        };
        if let Some(plan) = meshopt {
            input.decoded = vec![None; plan.views.len()];
            for (v, c) in plan.views.iter().enumerate() {
                let Some(c) = c else { continue };
                let src = input.buffer(c.buffer).ok_or_else(|| {
                    Error::parse(
                        &path,
                        None,
                        format!(
                            "buffer view {v}: {} names buffer {}, which does not exist or is a fallback",
                            super::meshopt::EXT,
                            c.buffer
                        ),
                    )
                })?;
                let bytes = super::meshopt::decode(&path, v, c, src)?;
                input.decoded[v] = Some(input.buffers.len());
                let n = bytes.len();
                input.buffers.push(Buffer {
                    backing: Backing::Decoded(bytes),
                    range: 0..n,
                });
            }
        }
        Ok(input)
    }

    /// Decode the KHR_draco_mesh_compression primitives `prims` ([`super::draco`]) into buffers of their
    /// own ([`Self::draco`]).
    pub(super) fn decode_draco(
        &mut self,
        root: &json::Root,
        prims: &[super::draco::Compressed],
        memory_limit: u64,
    ) -> Result<()> {
        let path = self.source.path.clone();
        for c in prims {
            let faces = root
                .meshes
                .get(c.mesh)
                .and_then(|m| m.primitives.get(c.primitive))
                .and_then(|p| p.indices)
                .and_then(|i| root.accessors.get(i.value()))
                .map_or(0, |a| a.count.0.div_ceil(3));
            let stream = self.view_bytes(root, c.view).ok_or_else(|| {
                Error::parse(
                    &path,
                    None,
                    format!(
                        "mesh {} primitive {}: {}: buffer view {} does not exist or does not fit its buffer",
                        c.mesh,
                        c.primitive,
                        super::draco::EXT,
                        c.view
                    ),
                )
            })?;
            let d = super::draco::decode(&path, c, stream, faces, memory_limit)?;
            let mut push = |bytes: Vec<u8>, count: usize| {
                let n = bytes.len();
                self.buffers.push(Buffer {
                    backing: Backing::Decoded(bytes),
                    range: 0..n,
                });
                (self.buffers.len() - 1, count)
            };
            let flat3 = |v: &[[f32; 3]]| v.iter().flatten().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
            let positions = push(flat3(&d.positions), d.positions.len());
            let normals = d.normals.as_ref().map(|n| push(flat3(n), n.len()));
            let uvs = d
                .uvs
                .as_ref()
                .map(|t| push(t.iter().flatten().flat_map(|x| x.to_le_bytes()).collect(), t.len()));
            let indices = push(
                d.indices.iter().flat_map(|i| i.to_le_bytes()).collect(),
                d.indices.len(),
            );
            self.draco.insert(
                (c.mesh, c.primitive),
                DracoBuffers {
                    positions,
                    normals,
                    uvs,
                    indices,
                },
            );
        }
        Ok(())
    }

    /// The decoded buffers of a KHR_draco_mesh_compression primitive.
    pub(super) fn draco(&self, mesh: usize, primitive: usize) -> Option<DracoBuffers> {
        self.draco.get(&(mesh, primitive)).copied()
    }

    /// The bytes of buffer view `v` as its buffer holds them (no decoding), if they fit.
    fn view_bytes(&self, root: &json::Root, v: usize) -> Option<&[u8]> {
        let view = root.buffer_views.get(v)?;
        let buf = self.buffer(view.buffer.value())?;
        let off = usize::try_from(view.byte_offset.map_or(0, |o| o.0)).ok()?;
        let len = usize::try_from(view.byte_length.0).ok()?;
        buf.get(off..off.checked_add(len)?)
    }

    /// The buffer holding buffer view `v` decoded, if it is compressed (EXT_meshopt_compression): the
    /// whole buffer is the view.
    pub(super) fn decoded_view(&self, v: usize) -> Option<usize> {
        self.decoded.get(v).copied().flatten()
    }

    /// What the import's progress counts up to: the asset file, plus the buffers outside it (external
    /// files and data URIs), whose bytes [`Self::bytes_read`] counts as they are read.
    pub(super) fn progress_total(&self) -> u64 {
        let outside: usize = self
            .buffers
            .iter()
            .filter(|b| !matches!(b.backing, Backing::Main | Backing::Decoded(_)))
            .map(|b| b.range.len())
            .sum();
        self.source.len() + outside as u64
    }

    /// Bytes of the buffers decoded into memory (data URIs).
    pub(super) fn owned_bytes(&self) -> u64 {
        let owned = |b: &Buffer| match &b.backing {
            Backing::Owned(v) => v.capacity() as u64,
            _ => 0,
        };
        self.buffers.iter().map(owned).sum()
    }

    /// Bytes of buffer data read so far.
    pub(super) fn bytes_read(&self) -> u64 {
        self.read.get()
    }

    /// The bytes of buffer `i` (its declared length), or `None` if there is no such buffer.
    pub(super) fn buffer(&self, i: usize) -> Option<&[u8]> {
        let b = self.buffers.get(i)?;
        let all: &[u8] = match &b.backing {
            Backing::Main => &self.source.map,
            Backing::File(m) => m,
            Backing::Owned(v) | Backing::Decoded(v) => v,
        };
        all.get(b.range.clone())
    }

    /// Tell the kernel that `range` of buffer `i` has been read, so its mapped pages can leave the resident
    /// set. Only whole pages inside the range are dropped.
    pub(super) fn release(&self, i: usize, range: Range<usize>) {
        if self
            .buffers
            .get(i)
            .is_some_and(|b| matches!(b.backing, Backing::Decoded(_)))
        {
            return;
        }
        self.read.set(self.read.get() + range.len() as u64);
        self.drop_pages(i, range);
    }

    /// Drop the whole pages of `range` of buffer `i` from the resident set, as [`Self::release`] does,
    /// for bytes read again (not counted as read).
    pub(super) fn drop_pages(&self, i: usize, range: Range<usize>) {
        let Some(b) = self.buffers.get(i) else { return };
        let map = match &b.backing {
            Backing::Main => &self.source.map,
            Backing::File(m) => m,
            Backing::Owned(_) | Backing::Decoded(_) => return,
        };
        let (Some(start), Some(end)) = (
            b.range.start.checked_add(range.start),
            b.range.start.checked_add(range.end),
        ) else {
            return;
        };
        crate::util::mmap::release(map, start, end);
    }
}

/// Decode a base64 `data:` URI (RFC 2397) of `what` (e.g. "buffer 2").
pub(super) fn decode_data_uri(path: &Path, what: &str, uri: &str, memory_limit: u64) -> Result<Vec<u8>> {
    let Some((header, payload)) = uri.split_once(',') else {
        return Err(Error::parse(path, None, format!("{what}: data URI has no ','")));
    };
    if !header.ends_with(";base64") {
        return Err(Error::unsupported(
            path,
            format!("{what}: data URI '{header},...' is not base64-encoded"),
        ));
    }
    let needed = payload.len() as u64 / 4 * 3 + 3;
    if needed > memory_limit {
        return Err(Error::memory(
            format!("{}: {what} (data URI)", path.display()),
            needed,
            memory_limit,
        ));
    }
    let engine = base64::engine::GeneralPurpose::new(
        &base64::alphabet::STANDARD,
        base64::engine::GeneralPurposeConfig::new()
            .with_decode_padding_mode(base64::engine::DecodePaddingMode::Indifferent),
    );
    engine
        .decode(payload.trim_end())
        .map_err(|e| Error::parse(path, None, format!("{what}: data URI is not valid base64: {e}")))
}
