//! The fuzz entry points, shared by the libFuzzer targets (`fuzz/fuzz_targets/*.rs`) and by the corpus
//! replay test (`tests/it/fuzz_corpus.rs`), so that a file of the corpus is fed to exactly the code the
//! fuzzer ran it through.
//!
//! Each entry point takes the fuzzer's bytes, writes them to a scratch folder of this thread (under
//! `/dev/shm` where there is one, so that the store's fsyncs cost nothing) and runs meshlight's public
//! readers on them. Whatever the bytes, a reader must return `Ok` or `Err`: a panic, a hang or an
//! unbounded allocation is a finding. The result is returned so that a test can look at it.
//!
//! - `glb`, `gltf`: the bytes are `in.glb` / `in.gltf`, imported with [`meshlight::ingest::import`]. Beside
//!   them lies `b.bin` ([`companion_bin`]), a small buffer a `.gltf` may name by its URI.
//! - `obj`: the bytes up to the first [`MTL_SPLIT`] are `in.obj`, the rest (if any) is `m.mtl`, which
//!   `mtllib m.mtl` loads.
//! - `ply`: the bytes are `in.ply`.
//! - `container`: byte 0 picks the reader ([`CONTAINER_READERS`]), bit 0 of byte 1 asks to recompute the
//!   checksums (and the footer's length) of the file before reading it, so that the fuzzer gets past them
//!   to the tables and the metadata behind them; the rest is the file. The last reader opens a whole
//!   store and runs `info --verify` on it; the rest of the input is then its files ([`store_files`]).
#![allow(dead_code)]

use std::cell::RefCell;
use std::path::{Path, PathBuf};

use meshlight::ingest::{self, ImportOptions};
use meshlight::store::container::{FOOTER_LEN, HEADER_LEN, TOC_ENTRY_LEN};
use meshlight::store::{Manifest, MeshReader, Store, UvOrigin};

/// A fuzz entry point.
pub type Entry = fn(&[u8]) -> meshlight::Result<()>;

/// The fuzz targets, by name (the names of `fuzz/fuzz_targets/*.rs` and of `fuzz/corpus/*`).
pub const TARGETS: &[(&str, Entry)] = &[
    ("glb", glb),
    ("gltf", gltf),
    ("obj", obj),
    ("ply", ply),
    ("container", container),
];

/// Separates the OBJ from its MTL in an `obj` input.
pub const MTL_SPLIT: &[u8] = b"\n#%%MTL%%\n";

/// The readers of the `container` target, picked by the input's first byte (modulo their number).
pub const CONTAINER_READERS: &[&str] = &["manifest", "scene", "geometry", "history", "importance", "store"];

/// Memory limit of the importers under the fuzzer: far below libFuzzer's `-rss_limit_mb=2048`, so an
/// importer that honours it can never reach the RSS limit.
const MEMORY_LIMIT: u64 = 256 << 20;

/// Import the bytes as a `.glb`.
pub fn glb(data: &[u8]) -> meshlight::Result<()> {
    import(data, "in.glb", &[])
}

/// Import the bytes as a `.gltf` (a GLB's bytes are read as GLB whatever the name).
pub fn gltf(data: &[u8]) -> meshlight::Result<()> {
    import(data, "in.gltf", &[])
}

/// Import the bytes as an `.obj`, with what follows [`MTL_SPLIT`] as `m.mtl`.
pub fn obj(data: &[u8]) -> meshlight::Result<()> {
    match find(data, MTL_SPLIT) {
        Some(i) => import(&data[..i], "in.obj", &[("m.mtl", &data[i + MTL_SPLIT.len()..])]),
        None => import(data, "in.obj", &[]),
    }
}

/// Import the bytes as a `.ply`.
pub fn ply(data: &[u8]) -> meshlight::Result<()> {
    import(data, "in.ply", &[])
}

/// Read the bytes as a store file (see the module comment for the layout of the input).
pub fn container(data: &[u8]) -> meshlight::Result<()> {
    let (Some(&mode), Some(&flags)) = (data.first(), data.get(1)) else {
        return Ok(());
    };
    let fix = flags & 1 != 0;
    let body = &data[2..];
    let reader = CONTAINER_READERS[mode as usize % CONTAINER_READERS.len()];
    with_scratch(|dir| {
        let file = |name: &str, bytes: &[u8]| -> PathBuf {
            let p = dir.join(name);
            let mut b = bytes.to_vec();
            if fix {
                fix_checksums(&mut b);
            }
            std::fs::write(&p, b).expect("scratch file");
            p
        };
        match reader {
            "manifest" => Manifest::read(&file("MANIFEST", body)).map(drop),
            "scene" => meshlight::store::manifest::read_scene(&file("scene.mls", body)).map(drop),
            "geometry" => read_geometry(&file("m.geom", body)),
            "history" => meshlight::history::read(&file("m.hist", body)).map(drop),
            "importance" => meshlight::importance::read(&file("m.imp", body)).map(drop),
            _ => {
                let store = dir.join("st");
                std::fs::create_dir_all(&store).expect("scratch store");
                // A record may clash with an earlier one (a file where a folder is, or the other way
                // round): the store then lacks that entry, as a damaged one might.
                for (name, bytes) in store_files(body) {
                    let p = store.join(&name);
                    let _ = match name.strip_suffix('/') {
                        Some(_) => std::fs::create_dir_all(&p),
                        None => p.parent().map_or(Ok(()), std::fs::create_dir_all).and_then(|()| {
                            let mut b = bytes.to_vec();
                            if fix {
                                fix_checksums(&mut b);
                            }
                            std::fs::write(&p, b)
                        }),
                    };
                }
                let s = Store::open(&store)?;
                meshlight::info::info(&s, true, true).map(drop)
            }
        }
    })
}

/// The files of a whole-store input: records `NAME \0 LEN(u32 LE) BYTES` one after another, at most 64.
/// A name ending in `/` is a folder (no length, no bytes). Names must stay inside the store (relative,
/// no `.` or `..` components; letters, digits and `._-/` only): a record with another name is skipped,
/// and a truncated last one is cut short.
pub fn store_files(mut b: &[u8]) -> Vec<(String, &[u8])> {
    let mut out = Vec::new();
    while out.len() < 64 {
        let Some(z) = b.iter().position(|&c| c == 0) else {
            break;
        };
        let name = String::from_utf8_lossy(&b[..z]).into_owned();
        b = &b[z + 1..];
        let safe = name
            .trim_end_matches('/')
            .split('/')
            .all(|c| !c.is_empty() && c != "." && c != "..")
            && name.bytes().all(|c| c.is_ascii_alphanumeric() || b"._-/".contains(&c));
        if name.ends_with('/') {
            if safe {
                out.push((name, &b[..0]));
            }
            continue;
        }
        let Some(len) = b.get(..4).map(|l| u32::from_le_bytes(l.try_into().unwrap()) as usize) else {
            break;
        };
        let bytes = &b[4..][..len.min(b.len() - 4)];
        b = &b[4 + bytes.len()..];
        if safe {
            out.push((name, bytes));
        }
    }
    out
}

/// Open a geometry file and read every stream the ways the stages do.
fn read_geometry(p: &Path) -> meshlight::Result<()> {
    let r = MeshReader::open(p)?;
    r.verify()?;
    r.positions()?;
    r.normals()?;
    r.uvs()?;
    r.triangles()?;
    r.for_each_vertex_chunk(UvOrigin::BottomLeft, |_, _, _, _| Ok(()))?;
    r.for_each_uv_chunk_as(UvOrigin::BottomLeft, |_, _| Ok(()))
}

/// Recompute what a container's checksums and footer length cover, where the tables let us find it: the
/// footer's file length, the CRC of the TOC and metadata, and the CRC of every chunk whose range fits.
pub fn fix_checksums(b: &mut [u8]) {
    let len = b.len();
    if len < HEADER_LEN + FOOTER_LEN {
        return;
    }
    let f = len - FOOTER_LEN;
    b[f + 24..f + 32].copy_from_slice(&(len as u64).to_le_bytes());
    let u64_at = |b: &[u8], at: usize| u64::from_le_bytes(b[at..at + 8].try_into().unwrap());
    let u32_at = |b: &[u8], at: usize| u32::from_le_bytes(b[at..at + 4].try_into().unwrap());
    let toc_offset = u64_at(b, f);
    let toc_count = u32_at(b, f + 8) as u64;
    if toc_offset < HEADER_LEN as u64 || toc_offset > f as u64 {
        return;
    }
    let toc_offset = toc_offset as usize;
    let fits = (toc_count * TOC_ENTRY_LEN as u64) <= (f - toc_offset) as u64;
    for i in 0..if fits { toc_count as usize } else { 0 } {
        let e = toc_offset + i * TOC_ENTRY_LEN;
        let off = u64_at(b, e + 8);
        let comp_len = u32_at(b, e + 16) as u64;
        if let Some(end) = off.checked_add(comp_len).filter(|&end| end <= toc_offset as u64) {
            let crc = crc32(&b[off as usize..end as usize]);
            b[e + 24..e + 28].copy_from_slice(&crc.to_le_bytes());
        }
    }
    let crc = crc32(&b[toc_offset..f]);
    b[f + 16..f + 20].copy_from_slice(&crc.to_le_bytes());
}

/// CRC-32 (IEEE), as the container uses (bitwise: the harness has no dependencies of its own).
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { (c >> 1) ^ 0xEDB8_8320 } else { c >> 1 };
        }
    }
    !c
}

/// A small buffer beside every glTF input, which a `.gltf` may name as `"uri": "b.bin"`: the 8 corners of
/// a unit cube (`[f32; 3]`, bytes 0..96), 36 `u16` indices of its 12 triangles (96..168), 8 normals
/// (168..264) and 8 texture coordinates `[f32; 2]` (264..328).
pub fn companion_bin() -> Vec<u8> {
    let mut b = Vec::new();
    for i in 0..8u32 {
        for axis in 0..3 {
            b.extend_from_slice(&(((i >> axis) & 1) as f32).to_le_bytes());
        }
    }
    let quads: [[u16; 4]; 6] = [
        [0, 1, 3, 2],
        [4, 6, 7, 5],
        [0, 4, 5, 1],
        [2, 3, 7, 6],
        [0, 2, 6, 4],
        [1, 5, 7, 3],
    ];
    for q in quads {
        for i in [q[0], q[1], q[2], q[0], q[2], q[3]] {
            b.extend_from_slice(&i.to_le_bytes());
        }
    }
    for i in 0..8u32 {
        for axis in 0..3 {
            let c = ((i >> axis) & 1) as f32 * 2.0 - 1.0;
            b.extend_from_slice(&(c / 3f32.sqrt()).to_le_bytes());
        }
    }
    for i in 0..8u32 {
        b.extend_from_slice(&((i & 1) as f32).to_le_bytes());
        b.extend_from_slice(&(((i >> 1) & 1) as f32).to_le_bytes());
    }
    b
}

/// Write `data` as `name` (and `extra` files beside it) into this thread's scratch folder and import it
/// into a new store there.
fn import(data: &[u8], name: &str, extra: &[(&str, &[u8])]) -> meshlight::Result<()> {
    with_scratch(|dir| {
        let src = dir.join(name);
        std::fs::write(&src, data).expect("scratch file");
        std::fs::write(dir.join("b.bin"), companion_bin()).expect("scratch file");
        for (n, bytes) in extra {
            std::fs::write(dir.join(n), bytes).expect("scratch file");
        }
        let opts = ImportOptions {
            memory_limit: MEMORY_LIMIT,
            quiet: true,
            ..Default::default()
        };
        ingest::import(&src, &dir.join("store"), &opts).map(drop)
    })
}

thread_local! {
    static SCRATCH: RefCell<Option<Scratch>> = const { RefCell::new(None) };
}

/// This thread's scratch folder, removed when the thread ends (libFuzzer's process exits without
/// running destructors; the next run removes what a dead process left, see [`Scratch::new`]).
struct Scratch(PathBuf);

impl Scratch {
    fn new() -> Scratch {
        use std::sync::atomic::{AtomicU64, Ordering};
        static NEXT: AtomicU64 = AtomicU64::new(0);
        let shm = Path::new("/dev/shm");
        let base = if shm.is_dir() {
            shm.to_path_buf()
        } else {
            std::env::temp_dir()
        };
        // Folders of ours whose process is gone.
        if let Ok(entries) = std::fs::read_dir(&base) {
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                let pid = name.strip_prefix("meshlight-fuzz-").and_then(|r| r.split('-').next());
                if let Some(pid) = pid.and_then(|p| p.parse::<u32>().ok()) {
                    if !Path::new(&format!("/proc/{pid}")).exists() {
                        let _ = std::fs::remove_dir_all(e.path());
                    }
                }
            }
        }
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let dir = base.join(format!("meshlight-fuzz-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch folder");
        Scratch(dir)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Run `f` in an empty scratch folder of this thread.
fn with_scratch<T>(f: impl FnOnce(&Path) -> T) -> T {
    SCRATCH.with(|s| {
        let mut s = s.borrow_mut();
        let dir = s.get_or_insert_with(Scratch::new).0.clone();
        drop(s);
        // Start empty: what the last input left (a store, the files) must not change this one's outcome.
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch folder");
        f(&dir)
    })
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}
