//! Wavefront OBJ importer, with MTL material libraries (the format as documented in the Wavefront
//! "Advanced Visualizer" manual, Appendix B1 "Object Files (.obj)" and B2 "Material Library Files (.mtl)";
//! copies at paulbourke.net/dataformats/obj and /mtl).
//!
//! Read: `v` (x y z, then optionally r g b: the vertex colour extension Blender, MeshLab and scanners
//! write, kept as the `COLOR_0` attribute, white for vertices without one; a lone w is ignored), `vt` (u, optional v; w ignored), `vn`,
//! `f` with corners `v`, `v/vt`, `v//vn`, `v/vt/vn`, positive or negative (relative) indices; polygons are
//! fan-triangulated, faces with fewer than three corners are counted as degenerate. `o` and `g` name
//! meshes: a new mesh starts at each `o` or `g` line that is followed by faces, named by that line (names
//! repeated in the file get `.1`, `.2`, ... appended); faces before any `o`/`g` go to a mesh named after
//! the file stem. `usemtl` starts a new primitive with that material; `mtllib` loads MTL files relative to
//! the OBJ's directory (a missing one is a warning). `p` and `l` are skipped and counted, with one warning
//! per file. Lines ending in a backslash continue on the next line. Other statements (`s`, `vp`, free-form
//! geometry, ...) are ignored. A `usemtl` of a material no library defines is a warning and gives no
//! material, except the names `(null)`, the empty name and `meshlight_default`, which mean "no material"
//! (the exporter writes `usemtl meshlight_default`, a grey diffuse material of its MTL, to return to no
//! material, since an OBJ reader keeps the last material otherwise).
//!
//! OBJ indices are global to the file, so the import takes two passes and holds neither the file nor its
//! arrays in memory. Pass 1 streams the file line by line and writes every `v`/`vt`/`vn` value, and every
//! face with its indices resolved to absolute ones, into scratch files in a folder beside the store being
//! built ([`Sink::scratch_dir`]); it keeps only a small record per mesh. Pass 2 memory-maps the scratch
//! files and builds each mesh in turn: a map
//! from the corner `(v, vt, vn)` to the mesh's own vertex index assigns vertices in first-use order, so the
//! working set is bounded by the mesh, not the file; after each mesh its mapped pages are dropped. Where a
//! mesh's faces mix corners with and without `vt` (or `vn`), the missing texture coordinates are `[0, 0]`
//! and the missing normals are repaired by the mesh writer, with one warning for the mesh.
//!
//! Errors: an index of 0 or past the arrays fails that mesh ([`crate::error::InputError::Mesh`], the import goes on); a
//! malformed statement (a bad number) is [`Error::parse_line`] with its line.
//!
//! MTL to the scene's metallic-roughness material (MTL has no physically based model; this is the mapping
//! most converters use):
//! - `Kd r g b` -> base colour RGB (taken as linear); `d` -> alpha, or `Tr` -> alpha = 1 - Tr; alpha below
//!   1 makes the material blended.
//! - `Ns` -> roughness = (2 / (Ns + 2))^(1/4), clamped to [0, 1]: the Blinn-Phong exponent matches a
//!   microfacet width alpha = sqrt(2 / (Ns + 2)), and glTF's roughness is perceptual, alpha = roughness^2.
//!   A black `Ks` (no specular at all) gives roughness 1. Metallic is 0: MTL does not say.
//! - `Pr` -> roughness and `Pm` -> metallic (the PBR extension of MTL that Blender and others read and
//!   write), taken over `Ns` when present; `Tf` -> transmission (the mean of its three values, as Blender
//!   reads it).
//! - `Ni` -> index of refraction (when at least 1).
//! - `Ke r g b` -> emissive colour with emissive strength 1; components above 1 are divided by the largest
//!   and that becomes the strength, since glTF keeps the emissive factor in [0, 1].
//! - Texture maps: `map_Kd` -> base colour texture, `map_Bump` / `bump` / `norm` -> normal texture (its
//!   `-bm` the normal scale; Blender writes normal maps so), `map_Ke` -> emissive texture, each with
//!   `-o` and `-s` as a `KHR_texture_transform` offset and scale. The image file is resolved against the
//!   MTL's folder like `mtllib` (never outside the scene's folder unless allowed) and kept byte for byte
//!   in the store; one image and texture (REPEAT sampler) per file. A missing image is a warning. Maps
//!   glTF's material has no slot for (`map_Ks`, `map_Ns`, `map_Pr`, `map_Pm`, a `map_d` that is not the
//!   `map_Kd` image, `refl`, ...) are a warning naming them.
//! - `illum` and the rest are not read.

use std::collections::HashMap;
use std::fs::File;
use std::hash::{BuildHasherDefault, Hash, Hasher};
use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use memmap2::Mmap;

use super::ply::{map_file, release};
use super::{zero_area, Sink};
use crate::error::{Error, IoContext, Result};
use crate::scene::{AlphaMode, Material};
use crate::store::{MeshWriter, CHUNK_ELEMENTS};

/// Longest (joined) statement accepted.
const MAX_LINE: u64 = 64 << 20;
/// Marks a missing `vt` or `vn` in a corner, and starts a material marker in the face stream.
const NONE: u32 = u32::MAX;

/// Per-mesh record of pass 1.
#[derive(Debug)]
struct MeshRec {
    name: String,
    /// Range of 32-bit words in the face scratch file.
    start: u64,
    end: u64,
    /// Smallest and largest index used of each array (v, vt, vn), for the page release and range checks.
    min: [u32; 3],
    max: [u32; 3],
    any: [bool; 3],
    missing: [bool; 3],
    degenerate: u64,
    /// Line where a face first used an unresolvable index.
    error: Option<String>,
}

impl MeshRec {
    fn new(name: String, start: u64) -> MeshRec {
        MeshRec {
            name,
            start,
            end: start,
            min: [u32::MAX; 3],
            max: [0; 3],
            any: [false; 3],
            missing: [false; 3],
            degenerate: 0,
            error: None,
        }
    }
}

/// Names in use, and the next suffix to try for a repeated name.
#[derive(Default)]
struct Names {
    used: std::collections::HashSet<String>,
    next: HashMap<String, u64>,
}

impl Names {
    fn unique(&mut self, base: &str) -> String {
        if self.used.insert(base.to_string()) {
            return base.to_string();
        }
        let k = self.next.entry(base.to_string()).or_insert(1);
        loop {
            let cand = format!("{base}.{k}");
            *k += 1;
            if self.used.insert(cand.clone()) {
                return cand;
            }
        }
    }
}

/// A scratch file being written.
struct Scratch {
    path: PathBuf,
    w: BufWriter<File>,
}

impl Scratch {
    fn create(path: PathBuf) -> Result<Scratch> {
        let f = File::create(&path).at(&path)?;
        Ok(Scratch {
            w: BufWriter::with_capacity(1 << 20, f),
            path,
        })
    }

    #[inline]
    fn put(&mut self, b: &[u8]) -> Result<()> {
        self.w.write_all(b).at(&self.path)
    }

    fn finish(self) -> Result<Option<Mmap>> {
        let f = self.w.into_inner().map_err(|e| Error::io(&self.path, e.into_error()))?;
        let len = f.metadata().at(&self.path)?.len();
        drop(f);
        if len == 0 {
            return Ok(None);
        }
        map_file(&self.path).map(Some)
    }
}

/// State of pass 1.
struct Pass1<'a> {
    path: &'a Path,
    stem: String,
    pos: Scratch,
    uv: Scratch,
    nrm: Scratch,
    faces: Scratch,
    /// Vertex colours, one per `v` from the first coloured one on (the earlier ones white).
    col: Option<Scratch>,
    scratch: PathBuf,
    /// Values written: v, vt, vn.
    counts: [u64; 3],
    face_words: u64,
    meshes: Vec<MeshRec>,
    /// Name of an `o`/`g` line not yet followed by faces.
    pending: Option<String>,
    names: Names,
    /// Material names given to `usemtl`, by id, and the id of each.
    usemtl: Vec<String>,
    usemtl_ids: HashMap<String, u32>,
    current_mtl: Option<u32>,
    /// Materials the MTL files define: name -> index into the scene's materials.
    materials: HashMap<String, u32>,
    /// Image files the MTL files name: resolved path -> texture.
    textures: HashMap<PathBuf, u32>,
    points: u64,
    lines: u64,
    corner: Vec<u32>,
    warned_freeform: bool,
}

/// Split off the first whitespace-separated token.
fn token(s: &[u8]) -> (&[u8], &[u8]) {
    let s = trim_start(s);
    let e = s.iter().position(|c| c.is_ascii_whitespace()).unwrap_or(s.len());
    (&s[..e], &s[e..])
}

fn trim_start(s: &[u8]) -> &[u8] {
    let b = s.iter().position(|c| !c.is_ascii_whitespace()).unwrap_or(s.len());
    &s[b..]
}

fn trim(s: &[u8]) -> &[u8] {
    let s = trim_start(s);
    let e = s.iter().rposition(|c| !c.is_ascii_whitespace()).map_or(0, |e| e + 1);
    &s[..e]
}

fn words(s: &[u8]) -> impl Iterator<Item = &[u8]> {
    s.split(|c| c.is_ascii_whitespace()).filter(|w| !w.is_empty())
}

fn parse_f32(tok: &[u8]) -> Option<f32> {
    std::str::from_utf8(tok).ok()?.parse().ok()
}

/// Parse a decimal integer (optional sign), `None` on anything else or overflow.
#[inline]
fn parse_i64(tok: &[u8]) -> Option<i64> {
    let (neg, digits) = match tok.first()? {
        b'-' => (true, &tok[1..]),
        b'+' => (false, &tok[1..]),
        _ => (false, tok),
    };
    if digits.is_empty() {
        return None;
    }
    let mut v: i64 = 0;
    for &c in digits {
        if !c.is_ascii_digit() {
            return None;
        }
        v = v.checked_mul(10)?.checked_add((c - b'0') as i64)?;
    }
    Some(if neg { -v } else { v })
}

/// Resolve an OBJ index (1-based, or negative: relative to the `count` values defined so far).
fn resolve(idx: i64, count: u64, what: &str) -> std::result::Result<u32, String> {
    let abs = if idx > 0 {
        idx - 1
    } else if idx < 0 {
        let a = count as i64 + idx;
        if a < 0 {
            return Err(format!(
                "relative {what} index {idx} refers before the first of the {count} defined so far"
            ));
        }
        a
    } else {
        return Err(format!("{what} index 0 (OBJ indices start at 1)"));
    };
    u32::try_from(abs)
        .ok()
        .filter(|&a| a != NONE)
        .ok_or_else(|| format!("{what} index {idx} is too large"))
}

/// Read one line into `buf` (without limit beyond [`MAX_LINE`]); false at end of file.
fn read_line(r: &mut impl BufRead, buf: &mut Vec<u8>, path: &Path, line: u64) -> Result<bool> {
    let n = r.by_ref().take(MAX_LINE + 1).read_until(b'\n', buf).at(path)?;
    if buf.len() as u64 > MAX_LINE {
        return Err(Error::parse_line(
            path,
            line,
            format!("line longer than {MAX_LINE} bytes"),
        ));
    }
    Ok(n > 0)
}

fn trim_eol(b: &[u8]) -> &[u8] {
    let mut e = b.len();
    while e > 0 && (b[e - 1] == b'\n' || b[e - 1] == b'\r') {
        e -= 1;
    }
    &b[..e]
}

/// Stream the logical lines (continuations joined) of a text file: `f(line number, statement, bytes read)`.
fn for_each_statement(path: &Path, file: File, mut f: impl FnMut(u64, &[u8], u64) -> Result<()>) -> Result<()> {
    let mut r = BufReader::with_capacity(1 << 20, file);
    let mut buf = Vec::new();
    let mut joined: Vec<u8> = Vec::new();
    let mut line = 0u64;
    let mut start = 0u64;
    let mut bytes = 0u64;
    loop {
        line += 1;
        buf.clear();
        if !read_line(&mut r, &mut buf, path, line)? {
            break;
        }
        bytes += buf.len() as u64;
        let text = trim_eol(&buf);
        let cont = trim(text).last() == Some(&b'\\');
        if cont || !joined.is_empty() {
            if joined.is_empty() {
                start = line;
            }
            let t = trim(text);
            let t = if cont { &t[..t.len() - 1] } else { t };
            joined.extend_from_slice(t);
            joined.push(b' ');
            if joined.len() as u64 > MAX_LINE {
                return Err(Error::parse_line(path, start, "continued line too long"));
            }
            if !cont {
                f(start, &joined, bytes)?;
                joined.clear();
            }
            continue;
        }
        f(line, text, bytes)?;
    }
    if !joined.is_empty() {
        f(start, &joined, bytes)?;
    }
    Ok(())
}

impl Pass1<'_> {
    fn bad(&self, line: u64, msg: impl Into<String>) -> Error {
        Error::parse_line(self.path, line, msg)
    }

    fn statement(&mut self, line: u64, s: &[u8], sink: &mut Sink) -> Result<()> {
        let (key, rest) = token(s);
        match key {
            b"v" | b"vn" => {
                let mut it = words(rest);
                let mut v = [0f32; 3];
                for (k, x) in v.iter_mut().enumerate() {
                    let Some(tok) = it.next() else {
                        return Err(self.bad(
                            line,
                            format!("'{}' needs 3 numbers, has {k}", String::from_utf8_lossy(key)),
                        ));
                    };
                    *x = parse_f32(tok).ok_or_else(|| self.bad_number(line, key, tok))?;
                }
                if key == b"v" {
                    // x y z r g b: a vertex colour (x y z w, a weight, is not one).
                    let rest: Vec<&[u8]> = it.take_while(|w| w[0] != b'#').collect();
                    let colour = if rest.len() >= 3 {
                        let mut c = [0f32; 3];
                        for (x, tok) in c.iter_mut().zip(&rest[rest.len() - 3..]) {
                            *x = parse_f32(tok).ok_or_else(|| self.bad_number(line, key, tok))?;
                        }
                        Some(c)
                    } else {
                        None
                    };
                    if colour.is_some() && self.col.is_none() {
                        let mut c = Scratch::create(self.scratch.join("vc"))?;
                        for _ in 0..self.counts[0] {
                            c.put(bytemuck::bytes_of(&[1f32; 3]))?;
                        }
                        self.col = Some(c);
                    }
                    if let Some(c) = &mut self.col {
                        c.put(bytemuck::bytes_of(&colour.unwrap_or([1.0; 3])))?;
                    }
                    self.pos.put(bytemuck::bytes_of(&v))?;
                    self.counts[0] += 1;
                } else {
                    self.nrm.put(bytemuck::bytes_of(&v))?;
                    self.counts[2] += 1;
                }
            }
            b"vt" => {
                let mut it = words(rest);
                let mut t = [0f32; 2];
                let Some(u) = it.next() else {
                    return Err(self.bad(line, "'vt' needs at least one number"));
                };
                t[0] = parse_f32(u).ok_or_else(|| self.bad_number(line, key, u))?;
                if let Some(v) = it.next() {
                    t[1] = parse_f32(v).ok_or_else(|| self.bad_number(line, key, v))?;
                }
                self.uv.put(bytemuck::bytes_of(&t))?;
                self.counts[1] += 1;
            }
            b"f" => {
                let before = self.meshes.len();
                self.face(line, rest)?;
                if let Some(m) = self.meshes.get(before) {
                    // The record, its name, and the name's entries in `Names`.
                    let bytes = std::mem::size_of::<MeshRec>() + 3 * (m.name.len() + 32);
                    let n = self.meshes.len();
                    sink.charge(bytes as u64, |src| format!("{src}: the records of its {n} meshes"))?;
                }
            }
            b"o" | b"g" => {
                let name = String::from_utf8_lossy(trim(rest)).into_owned();
                self.pending = Some(if name.is_empty() { self.stem.clone() } else { name });
            }
            b"usemtl" => {
                let name = String::from_utf8_lossy(trim(rest)).into_owned();
                let next = self.usemtl.len() as u32;
                let id = *self.usemtl_ids.entry(name.clone()).or_insert(next);
                if id == next {
                    let bytes = 2 * (name.len() + 32) + 8;
                    sink.charge(bytes as u64, |src| {
                        format!("{src}: the names of its {} materials", next + 1)
                    })?;
                    self.usemtl.push(name);
                }
                self.current_mtl = Some(id);
                if self.pending.is_none() && !self.meshes.is_empty() {
                    self.marker(id)?;
                }
            }
            b"mtllib" => self.mtllib(line, trim(rest), sink)?,
            b"p" => self.points += words(rest).take_while(|w| w[0] != b'#').count() as u64,
            b"l" => {
                let n = words(rest).take_while(|w| w[0] != b'#').count() as u64;
                self.lines += n.saturating_sub(1);
            }
            b"curv" | b"curv2" | b"surf" if !self.warned_freeform => {
                self.warned_freeform = true;
                sink.warn(format!(
                    "{}:{line}: free-form curves and surfaces are not supported; skipped",
                    self.path.display()
                ));
            }
            _ => {}
        }
        Ok(())
    }

    fn bad_number(&self, line: u64, key: &[u8], tok: &[u8]) -> Error {
        self.bad(
            line,
            format!(
                "'{}' is not a number (in a '{}' statement)",
                String::from_utf8_lossy(tok),
                String::from_utf8_lossy(key)
            ),
        )
    }

    fn marker(&mut self, id: u32) -> Result<()> {
        self.faces.put(bytemuck::bytes_of(&[NONE, id]))?;
        self.face_words += 2;
        Ok(())
    }

    fn face(&mut self, line: u64, rest: &[u8]) -> Result<()> {
        if let Some(name) = self.pending.take() {
            let name = self.names.unique(&name);
            self.close_mesh();
            self.meshes.push(MeshRec::new(name, self.face_words));
            if let Some(id) = self.current_mtl {
                self.marker(id)?;
            }
        } else if self.meshes.is_empty() {
            let name = self.names.unique(&self.stem.clone());
            self.meshes.push(MeshRec::new(name, self.face_words));
            if let Some(id) = self.current_mtl {
                self.marker(id)?;
            }
        }
        self.corner.clear();
        self.corner.push(0);
        let mut err: Option<String> = None;
        let mut n = 0u32;
        for w in words(rest) {
            if w[0] == b'#' {
                break;
            }
            let mut parts = w.split(|&c| c == b'/');
            let mut c = [NONE; 3];
            for (k, what) in ["vertex", "texture coordinate", "normal"].iter().enumerate() {
                let Some(p) = parts.next() else { break };
                if p.is_empty() && k > 0 {
                    continue;
                }
                let idx = parse_i64(p).ok_or_else(|| {
                    self.bad(
                        line,
                        format!(
                            "face corner '{}' is not of the form v, v/vt, v//vn or v/vt/vn",
                            String::from_utf8_lossy(w)
                        ),
                    )
                })?;
                match resolve(idx, self.counts[k], what) {
                    Ok(i) => c[k] = i,
                    Err(e) => {
                        err.get_or_insert(e);
                    }
                }
            }
            if parts.next().is_some() {
                return Err(self.bad(
                    line,
                    format!("face corner '{}' has more than three parts", String::from_utf8_lossy(w)),
                ));
            }
            self.corner.extend_from_slice(&c);
            n += 1;
        }
        let Some(m) = self.meshes.last_mut() else { return Ok(()) };
        if m.error.is_some() {
            return Ok(());
        }
        if let Some(e) = err {
            m.error = Some(format!("line {line}: {e}"));
            return Ok(());
        }
        if n < 3 {
            m.degenerate += 1;
            return Ok(());
        }
        for c in self.corner[1..].chunks_exact(3) {
            for (k, &x) in c.iter().enumerate() {
                if x == NONE {
                    m.missing[k] = true;
                } else {
                    m.any[k] = true;
                    m.min[k] = m.min[k].min(x);
                    m.max[k] = m.max[k].max(x);
                }
            }
        }
        self.corner[0] = n;
        self.faces.put(bytemuck::cast_slice(&self.corner))?;
        self.face_words += self.corner.len() as u64;
        Ok(())
    }

    fn close_mesh(&mut self) {
        if let Some(m) = self.meshes.last_mut() {
            m.end = self.face_words;
        }
    }

    fn mtllib(&mut self, line: u64, rest: &[u8], sink: &mut Sink) -> Result<()> {
        let dir = super::input::scene_dir(self.path);
        let allow = sink.allow_outside_paths();
        let obj = self.path;
        let resolve = |name: &str| {
            super::input::resolve_path(&dir, name, allow).map_err(|m| m.at_line(obj, Some(line), "material library"))
        };
        let whole = String::from_utf8_lossy(rest).into_owned();
        // A library name may contain spaces; otherwise the line lists several libraries.
        let files: Vec<String> = if resolve(&whole).is_ok_and(|p| p.is_file()) {
            vec![whole]
        } else {
            words(rest).map(|w| String::from_utf8_lossy(w).into_owned()).collect()
        };
        for f in files {
            let p = resolve(&f)?;
            match super::input::open_regular(&p) {
                Ok(file) => load_mtl(&p, file, sink, &mut self.materials, &mut self.textures)?,
                Err(Error::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => sink.warn(format!(
                    "{}:{line}: material library '{f}' not found ({}: {source}); its materials are missing",
                    self.path.display(),
                    p.display()
                )),
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }
}

/// MTL values of one material, collected before mapping (statements may come in any order).
struct MtlDraft {
    name: String,
    kd: Option<[f32; 3]>,
    alpha: Option<f32>,
    ns: Option<f32>,
    ks_black: bool,
    ni: Option<f32>,
    ke: Option<[f32; 3]>,
    /// The PBR extension's `Pr` (roughness) and `Pm` (metallic), and `Tf` (transmission filter, read as
    /// the transmission, as Blender does).
    pr: Option<f32>,
    pm: Option<f32>,
    tf: Option<[f32; 3]>,
    /// Texture maps: statement, file name, options (`-bm`, `-o`, `-s`), line.
    maps: Vec<MapStatement>,
}

/// One `map_*` statement of an MTL file.
struct MapStatement {
    key: String,
    file: String,
    bump: Option<f32>,
    offset: Option<[f32; 2]>,
    scale: Option<[f32; 2]>,
    line: u64,
}

/// Parse the rest of a `map_*` statement: options, then the file name (which may hold spaces).
fn map_statement(key: &[u8], rest: &[u8], line: u64) -> Option<MapStatement> {
    let toks: Vec<&[u8]> = words(rest).collect();
    let mut m = MapStatement {
        key: String::from_utf8_lossy(key).into_owned(),
        file: String::new(),
        bump: None,
        offset: None,
        scale: None,
        line,
    };
    let mut i = 0;
    while i < toks.len() && toks[i].first() == Some(&b'-') && parse_f32(toks[i]).is_none() {
        let opt = toks[i];
        i += 1;
        // The option's arguments: numbers, or on/off, or one channel name for -imfchan.
        let mut args = Vec::new();
        while i < toks.len() && args.len() < 3 {
            match parse_f32(toks[i]) {
                Some(x) => args.push(x),
                None if matches!(toks[i], b"on" | b"off") || (opt == b"-imfchan" && args.is_empty()) => {
                    i += 1;
                    break;
                }
                None => break,
            }
            i += 1;
        }
        let pair = |a: &[f32], d: f32| [a.first().copied().unwrap_or(d), a.get(1).copied().unwrap_or(d)];
        match opt {
            b"-bm" => m.bump = args.first().copied(),
            b"-o" => m.offset = Some(pair(&args, 0.0)),
            b"-s" => m.scale = Some(pair(&args, 1.0)),
            _ => {}
        }
    }
    let name: Vec<&[u8]> = toks[i..].to_vec();
    m.file = String::from_utf8_lossy(&name.join(&b' ')).into_owned();
    (!m.file.is_empty()).then_some(m)
}

impl MtlDraft {
    fn material(&self) -> Material {
        let mut m = Material {
            name: Some(self.name.clone()),
            metallic: 0.0,
            ..Material::default()
        };
        if let Some(kd) = self.kd {
            m.base_color[..3].copy_from_slice(&kd.map(|c| c.clamp(0.0, 1.0)));
        }
        if let Some(a) = self.alpha {
            let a = a.clamp(0.0, 1.0);
            m.base_color[3] = a;
            if a < 1.0 {
                m.alpha_mode = AlphaMode::Blend;
            }
        }
        if let Some(ns) = self.ns {
            m.roughness = (2.0 / (ns.max(0.0) + 2.0)).sqrt().sqrt().clamp(0.0, 1.0);
        }
        if self.ks_black {
            m.roughness = 1.0;
        }
        // The PBR extension says it directly, and wins over the Blinn-Phong guess.
        if let Some(pr) = self.pr {
            m.roughness = pr.clamp(0.0, 1.0);
        }
        if let Some(pm) = self.pm {
            m.metallic = pm.clamp(0.0, 1.0);
        }
        if let Some(tf) = self.tf {
            m.transmission = ((tf[0] + tf[1] + tf[2]) / 3.0).clamp(0.0, 1.0);
        }
        if let Some(ni) = self.ni.filter(|&n| n >= 1.0) {
            m.ior = ni;
        }
        if let Some(ke) = self.ke {
            let ke = ke.map(|c| c.max(0.0));
            let top = ke[0].max(ke[1]).max(ke[2]);
            if top > 1.0 {
                m.emissive = ke.map(|c| c / top);
                m.emissive_strength = top;
            } else {
                m.emissive = ke;
            }
        }
        m
    }
}

/// Parse an MTL file and add its materials to the scene. Bad values are warnings (the geometry does not
/// depend on them): one per file, naming the first.
fn load_mtl(
    path: &Path,
    file: File,
    sink: &mut Sink,
    table: &mut HashMap<String, u32>,
    textures: &mut HashMap<PathBuf, u32>,
) -> Result<()> {
    let mut drafts: Vec<MtlDraft> = Vec::new();
    let mut bad: Option<(u64, String)> = None;
    let mut bad_count = 0u64;
    for_each_statement(path, file, |line, s, _| {
        let (key, rest) = token(s);
        if key == b"newmtl" {
            drafts.push(MtlDraft {
                name: String::from_utf8_lossy(trim(rest)).into_owned(),
                kd: None,
                alpha: None,
                ns: None,
                ks_black: false,
                ni: None,
                ke: None,
                pr: None,
                pm: None,
                tf: None,
                maps: Vec::new(),
            });
            return Ok(());
        }
        let Some(d) = drafts.last_mut() else { return Ok(()) };
        if key.starts_with(b"map_") || matches!(key, b"bump" | b"norm" | b"disp" | b"decal" | b"refl") {
            match map_statement(key, rest, line) {
                Some(m) => d.maps.push(m),
                None => {
                    bad_count += 1;
                    bad.get_or_insert((line, String::from_utf8_lossy(trim(s)).into_owned()));
                }
            }
            return Ok(());
        }
        let nums: Option<Vec<f32>> = match key {
            b"Kd" | b"Ks" | b"Ke" | b"d" | b"Tr" | b"Ns" | b"Ni" | b"Pr" | b"Pm" | b"Tf" => {
                // `d -halo 0.5`: the value is the last word.
                let ws: Vec<&[u8]> = words(rest).filter(|w| w[0] != b'-' || parse_f32(w).is_some()).collect();
                ws.iter().map(|w| parse_f32(w).filter(|x| x.is_finite())).collect()
            }
            _ => return Ok(()),
        };
        let rgb = |v: &[f32]| match v {
            [r] => Some([*r; 3]),
            [r, g, b, ..] => Some([*r, *g, *b]),
            _ => None,
        };
        let ok = match (key, nums.as_deref()) {
            (_, None) => false,
            (b"Kd", Some(v)) => rgb(v).map(|c| d.kd = Some(c)).is_some(),
            (b"Ks", Some(v)) => rgb(v).map(|c| d.ks_black = c == [0.0; 3]).is_some(),
            (b"Ke", Some(v)) => rgb(v).map(|c| d.ke = Some(c)).is_some(),
            (b"d", Some(v)) => v.last().map(|&a| d.alpha = Some(a)).is_some(),
            (b"Tr", Some(v)) => v.last().map(|&t| d.alpha = Some(1.0 - t)).is_some(),
            (b"Ns", Some(v)) => v.first().map(|&n| d.ns = Some(n)).is_some(),
            (b"Ni", Some(v)) => v.first().map(|&n| d.ni = Some(n)).is_some(),
            (b"Pr", Some(v)) => v.first().map(|&r| d.pr = Some(r)).is_some(),
            (b"Pm", Some(v)) => v.first().map(|&x| d.pm = Some(x)).is_some(),
            (b"Tf", Some(v)) => rgb(v).map(|c| d.tf = Some(c)).is_some(),
            _ => true,
        };
        if !ok {
            bad_count += 1;
            bad.get_or_insert((line, String::from_utf8_lossy(trim(s)).into_owned()));
        }
        Ok(())
    })?;
    if let Some((line, s)) = bad {
        sink.warn(format!(
            "{}:{line}: cannot read '{s}'; ignored ({bad_count} such statements in the file)",
            path.display()
        ));
    }
    for d in drafts {
        // meshlight's exporter's stand-in for "no material" stays none.
        if table.contains_key(&d.name) || d.name == crate::export::obj::NO_MATERIAL {
            continue;
        }
        let bytes = std::mem::size_of::<Material>() + 2 * (d.name.len() + 32);
        let n = table.len() + 1;
        sink.charge(bytes as u64, |_| {
            format!("{}: the scene's {n} materials", path.display())
        })?;
        let mut material = d.material();
        let kd_file = d.maps.iter().find(|m| m.key == "map_Kd").map(|m| m.file.clone());
        let mut unused: Vec<String> = Vec::new();
        for m in &d.maps {
            let slot = match m.key.as_str() {
                "map_Kd" => &mut material.base_color_texture,
                "map_Bump" | "map_bump" | "bump" | "norm" => &mut material.normal_texture,
                "map_Ke" => &mut material.emissive_texture,
                // Blender writes the base colour image again as `map_d` when it has alpha.
                "map_d" if kd_file.as_deref() == Some(m.file.as_str()) => continue,
                other => {
                    unused.push(format!("{other} {}", m.file));
                    continue;
                }
            };
            let Some(texture) = mtl_texture(path, m, sink, textures)? else {
                continue;
            };
            let transform = (m.offset.is_some() || m.scale.is_some()).then(|| crate::scene::TextureTransform {
                offset: m.offset.unwrap_or([0.0; 2]),
                rotation: 0.0,
                scale: m.scale.unwrap_or([1.0; 2]),
                tex_coord: None,
            });
            *slot = Some(crate::scene::TextureRef {
                texture,
                tex_coord: 0,
                scale: m.bump.unwrap_or(1.0),
                transform,
            });
        }
        if !unused.is_empty() {
            sink.warn(format!(
                "{}: material '{}': {} not kept (glTF's material has no slot for {})",
                path.display(),
                d.name,
                unused.join(", "),
                if unused.len() == 1 { "it" } else { "them" }
            ));
        }
        let mats = &mut sink.scene_mut().materials;
        table.insert(d.name.clone(), mats.len() as u32);
        mats.push(material);
    }
    Ok(())
}

/// The texture of the image a `map_*` statement of the MTL at `mtl` names: read into the store's scene
/// data file once per file (with an image, a texture and the REPEAT sampler OBJ textures assume); none,
/// with a warning, when the file cannot be read.
fn mtl_texture(
    mtl: &Path,
    m: &MapStatement,
    sink: &mut Sink,
    textures: &mut HashMap<PathBuf, u32>,
) -> Result<Option<u32>> {
    let dir = super::input::scene_dir(mtl);
    let opened = super::input::resolve_path(&dir, &m.file, sink.allow_outside_paths())
        .map_err(|e| e.to_string())
        .and_then(|p| {
            super::input::map_regular(&p)
                .map(|map| (p, map))
                .map_err(|e| e.to_string())
        });
    let (p, map) = match opened {
        Ok(x) => x,
        Err(e) => {
            sink.warn(format!(
                "{}:{}: {} image not read: {e}; the material is kept without it",
                mtl.display(),
                m.line,
                m.key
            ));
            return Ok(None);
        }
    };
    if let Some(&t) = textures.get(&p) {
        return Ok(Some(t));
    }
    let data = sink.data()?;
    let blob = data.begin()?;
    for (k, piece) in map.chunks(CHUNK_ELEMENTS).enumerate() {
        data.push(piece)?;
        let at = k * CHUNK_ELEMENTS;
        crate::util::mmap::release(&map, at, at + piece.len());
    }
    let mime = super::input::sniff_mime(&map[..map.len().min(16)]).map(str::to_string);
    let scene = sink.scene_mut();
    if scene.samplers.is_empty() {
        scene.samplers.push(crate::scene::Sampler::default());
    }
    scene.images.push(crate::scene::Image {
        name: p.file_stem().map(|s| s.to_string_lossy().into_owned()),
        mime_type: mime,
        blob: Some(blob),
        uri: None,
    });
    scene.textures.push(crate::scene::Texture {
        name: None,
        source: Some(scene.images.len() as u32 - 1),
        sampler: Some(0),
    });
    let t = scene.textures.len() as u32 - 1;
    textures.insert(p, t);
    Ok(Some(t))
}

/// A mapped scratch array.
struct Mapped {
    map: Option<Mmap>,
}

impl Mapped {
    fn bytes(&self) -> &[u8] {
        self.map.as_deref().unwrap_or(&[])
    }

    fn typed<T: bytemuck::Pod>(&self, path: &Path) -> Result<&[T]> {
        if self.map.is_none() {
            return Ok(&[]);
        }
        bytemuck::try_cast_slice(self.bytes())
            .map_err(|e| Error::corrupt(path, format!("scratch file does not hold whole records: {e}")))
    }

    /// Drop the pages holding elements `min..=max` of `size` bytes.
    fn release(&self, min: u32, max: u32, size: usize) {
        if let Some(m) = &self.map {
            if min <= max {
                release(m, min as usize * size, (max as usize + 1) * size);
            }
        }
    }
}

/// A corner key for the hash map.
#[derive(Clone, Copy, PartialEq, Eq)]
struct Corner([u32; 3]);

impl Hash for Corner {
    fn hash<H: Hasher>(&self, h: &mut H) {
        h.write_u64(((self.0[0] as u64) << 32) | self.0[1] as u64);
        h.write_u32(self.0[2]);
    }
}

/// A fast multiplicative hasher for corner keys (the keys are not attacker-chosen in a way that matters:
/// a bad file can at worst slow its own import).
#[derive(Default)]
struct CornerHasher(u64);

impl Hasher for CornerHasher {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(b as u64);
        }
    }
    #[inline]
    fn write_u64(&mut self, x: u64) {
        self.0 = (self.0.rotate_left(5) ^ x).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
    #[inline]
    fn write_u32(&mut self, x: u32) {
        self.write_u64(x as u64);
    }
    #[inline]
    fn finish(&self) -> u64 {
        // Fold the well-mixed high bits into the low ones the table indexes with.
        self.0 ^ (self.0 >> 29)
    }
}

type CornerMap = HashMap<Corner, u32, BuildHasherDefault<CornerHasher>>;

/// Bytes one corner-map entry takes, with the table's load factor (for the memory check).
const MAP_ENTRY_BYTES: u64 = 24;

/// Import `path` into `sink`.
pub fn import(path: &Path, sink: &mut Sink) -> Result<()> {
    let file = super::input::open_regular(path)?;
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "mesh".to_string());
    let tmp = sink.scratch_dir("obj")?;
    let t = tmp.path();
    let mut p = Pass1 {
        path,
        stem,
        pos: Scratch::create(t.join("v"))?,
        uv: Scratch::create(t.join("vt"))?,
        nrm: Scratch::create(t.join("vn"))?,
        faces: Scratch::create(t.join("f"))?,
        col: None,
        scratch: t.to_path_buf(),
        counts: [0; 3],
        face_words: 0,
        meshes: Vec::new(),
        pending: None,
        names: Names::default(),
        usemtl: Vec::new(),
        usemtl_ids: HashMap::new(),
        current_mtl: None,
        materials: HashMap::new(),
        textures: HashMap::new(),
        points: 0,
        lines: 0,
        corner: Vec::new(),
        warned_freeform: false,
    };
    {
        let mut reported = 0u64;
        for_each_statement(path, file, |line, s, bytes| {
            if bytes - reported >= 1 << 20 {
                sink.progress(bytes);
                reported = bytes;
            }
            p.statement(line, s, sink)
        })?;
    }
    p.close_mesh();
    if p.points > 0 || p.lines > 0 {
        sink.skip_points(p.points);
        sink.skip_lines(p.lines);
        sink.warn(format!(
            "{}: skipped {} points and {} line segments ('p' and 'l' statements)",
            path.display(),
            p.points,
            p.lines
        ));
    }
    // Resolve `usemtl` names now that every library is loaded.
    let mut mtl: Vec<Option<u32>> = Vec::with_capacity(p.usemtl.len());
    for name in &p.usemtl {
        let m = p.materials.get(name).copied();
        if m.is_none() && !name.is_empty() && name != "(null)" && name != crate::export::obj::NO_MATERIAL {
            sink.warn(format!(
                "{}: 'usemtl {name}' names a material no material library defines; using none",
                path.display()
            ));
        }
        mtl.push(m);
    }
    let counts = p.counts;
    let arrays = Arrays {
        pos: Mapped { map: p.pos.finish()? },
        uv: Mapped { map: p.uv.finish()? },
        nrm: Mapped { map: p.nrm.finish()? },
        faces: Mapped { map: p.faces.finish()? },
        col: match p.col {
            Some(c) => Some(Mapped { map: c.finish()? }),
            None => None,
        },
        dir: t.to_path_buf(),
    };
    let limit = sink.memory_limit();
    for m in &p.meshes {
        let (idx, mut w) = sink.begin_mesh(&m.name)?;
        w.set_uv_origin(crate::store::UvOrigin::BottomLeft);
        let outcome = match mesh_error(m, &counts) {
            Some(e) => Err(Error::mesh(&m.name, e)),
            None => build(m, &arrays, &mtl, limit, &mut w, sink),
        };
        sink.end_mesh(idx, w, outcome)?;
        for (k, (a, size)) in [(&arrays.pos, 12), (&arrays.uv, 8), (&arrays.nrm, 12)]
            .into_iter()
            .enumerate()
        {
            a.release(m.min[k], m.max[k], size);
        }
        if let Some(c) = &arrays.col {
            c.release(m.min[0], m.max[0], 12);
        }
    }
    drop(arrays);
    tmp.close()
}

/// The scratch arrays of pass 2.
struct Arrays {
    pos: Mapped,
    uv: Mapped,
    nrm: Mapped,
    faces: Mapped,
    /// Vertex colours, when any `v` has one.
    col: Option<Mapped>,
    dir: PathBuf,
}

/// Why mesh `m` cannot be built, from pass 1's records.
fn mesh_error(m: &MeshRec, counts: &[u64; 3]) -> Option<String> {
    if let Some(e) = &m.error {
        return Some(e.clone());
    }
    for (k, what) in ["vertex", "texture coordinate", "normal"].iter().enumerate() {
        if m.any[k] && m.max[k] as u64 >= counts[k] {
            return Some(format!(
                "a face uses {what} {} but the file defines {}",
                m.max[k] as u64 + 1,
                counts[k]
            ));
        }
    }
    None
}

/// How pass 2 maps a corner to the mesh's vertex index.
enum Remap {
    /// Position-only corners: a table over the range of positions the mesh uses.
    Dense {
        base: u32,
        table: Vec<u32>,
    },
    Hash(CornerMap),
}

/// Pass 2 for one mesh.
fn build(m: &MeshRec, a: &Arrays, mtl: &[Option<u32>], limit: u64, w: &mut MeshWriter, sink: &mut Sink) -> Result<()> {
    w.count_degenerate(m.degenerate);
    let faces: &[u32] = a.faces.typed(&a.dir.join("f"))?;
    let pos: &[[f32; 3]] = a.pos.typed(&a.dir.join("v"))?;
    let uvs: &[[f32; 2]] = a.uv.typed(&a.dir.join("vt"))?;
    let nrms: &[[f32; 3]] = a.nrm.typed(&a.dir.join("vn"))?;
    let cols: Option<&[[f32; 3]]> = a.col.as_ref().map(|c| c.typed(&a.dir.join("vc"))).transpose()?;
    let colour = match cols {
        Some(_) => Some(w.add_attribute(crate::store::Attribute {
            name: "COLOR_0".into(),
            target: None,
            component: crate::store::Component::F32,
            components: 3,
            normalized: false,
        })?),
        None => None,
    };
    let mut vc: Vec<[f32; 3]> = Vec::new();
    let words = usize::try_from(m.start)
        .ok()
        .zip(usize::try_from(m.end).ok())
        .and_then(|(s, e)| faces.get(s..e))
        .ok_or_else(|| Error::corrupt(a.dir.join("f"), "face range outside the scratch file"))?;
    let [_, has_uv, has_n] = m.any;
    if (m.any[1] && m.missing[1]) || (m.any[2] && m.missing[2]) {
        sink.warn(format!(
            "mesh '{}': some faces have texture coordinates or normals and others do not; \
             the missing ones are set to [0, 0] and repaired normals",
            m.name
        ));
    }
    let mut remap = if !has_uv && !has_n {
        let n = if m.any[0] { (m.max[0] - m.min[0]) as u64 + 1 } else { 0 };
        if n * 4 > limit {
            return Err(Error::mesh(
                &m.name,
                format!(
                    "needs {} bytes of memory, more than the memory limit of {limit} bytes",
                    n * 4
                ),
            ));
        }
        Remap::Dense {
            base: m.min[0],
            table: vec![NONE; n as usize],
        }
    } else {
        // Most meshes have about one vertex per position they use: reserving that many avoids rehashing,
        // as far as the memory limit allows.
        let range = if m.any[0] { (m.max[0] - m.min[0]) as u64 + 1 } else { 0 };
        let cap = range.min(limit / MAP_ENTRY_BYTES / 2);
        let mut h = CornerMap::default();
        h.reserve(cap as usize);
        Remap::Hash(h)
    };
    let mut vp: Vec<[f32; 3]> = Vec::with_capacity(CHUNK_ELEMENTS);
    let mut vt: Vec<[f32; 2]> = Vec::new();
    let mut vn: Vec<[f32; 3]> = Vec::new();
    let mut tris: Vec<[u32; 3]> = Vec::with_capacity(CHUNK_ELEMENTS);
    let mut next = 0u32;
    let flush_v = |w: &mut MeshWriter,
                   vp: &mut Vec<[f32; 3]>,
                   vt: &mut Vec<[f32; 2]>,
                   vn: &mut Vec<[f32; 3]>,
                   vc: &mut Vec<[f32; 3]>| {
        w.push_positions(vp)?;
        if let Some(k) = colour {
            w.push_attribute(k, bytemuck::cast_slice(vc))?;
            vc.clear();
        }
        if has_uv {
            w.push_uvs(vt)?;
        }
        if has_n {
            w.push_normals(vn)?;
        }
        vp.clear();
        vt.clear();
        vn.clear();
        Ok::<(), Error>(())
    };
    let damaged = || Error::corrupt(a.dir.join("f"), "face scratch file damaged");
    let mut i = 0usize;
    let mut region = 0usize;
    while i < words.len() {
        let n = words[i];
        if n == NONE {
            let id = *words.get(i + 1).ok_or_else(damaged)?;
            w.push_triangles(&tris)?;
            tris.clear();
            w.begin_primitive(mtl.get(id as usize).copied().flatten());
            i += 2;
            continue;
        }
        let corners = words.get(i + 1..i + 1 + 3 * n as usize).ok_or_else(damaged)?;
        i += 1 + 3 * n as usize;
        let (mut first, mut prev) = (0u32, 0u32);
        let (mut first_p, mut prev_p) = ([0f32; 3], [0f32; 3]);
        for (k, c) in corners.chunks_exact(3).enumerate() {
            let key = [c[0], c[1], c[2]];
            let p = *pos.get(key[0] as usize).ok_or_else(damaged)?;
            let (v, new) = match &mut remap {
                Remap::Dense { base, table } => {
                    let s = table.get_mut(key[0].wrapping_sub(*base) as usize).ok_or_else(damaged)?;
                    if *s == NONE {
                        *s = next;
                        (next, true)
                    } else {
                        (*s, false)
                    }
                }
                Remap::Hash(h) => match h.entry(Corner(key)) {
                    std::collections::hash_map::Entry::Occupied(o) => (*o.get(), false),
                    std::collections::hash_map::Entry::Vacant(e) => {
                        e.insert(next);
                        (next, true)
                    }
                },
            };
            if new {
                next = next
                    .checked_add(1)
                    .filter(|&x| x != NONE)
                    .ok_or_else(|| Error::mesh(&m.name, "more than 2^32 - 1 vertices"))?;
                vp.push(p);
                if let Some(c) = cols {
                    vc.push(*c.get(key[0] as usize).ok_or_else(damaged)?);
                }
                if has_uv {
                    vt.push(if key[1] == NONE {
                        [0.0; 2]
                    } else {
                        *uvs.get(key[1] as usize).ok_or_else(damaged)?
                    });
                }
                if has_n {
                    vn.push(if key[2] == NONE {
                        [0.0; 3]
                    } else {
                        *nrms.get(key[2] as usize).ok_or_else(damaged)?
                    });
                }
                if vp.len() == CHUNK_ELEMENTS {
                    flush_v(w, &mut vp, &mut vt, &mut vn, &mut vc)?;
                    if let Remap::Hash(h) = &remap {
                        let need = h.capacity() as u64 * MAP_ENTRY_BYTES;
                        if need > limit {
                            return Err(Error::mesh(
                                &m.name,
                                format!(
                                    "needs more than {need} bytes of memory, more than the memory limit of {limit} bytes"
                                ),
                            ));
                        }
                    }
                }
            }
            match k {
                0 => (first, first_p) = (v, p),
                1 => {}
                _ if zero_area(first_p, prev_p, p) => w.count_degenerate(1),
                _ => tris.push([first, prev, v]),
            }
            (prev, prev_p) = (v, p);
        }
        if tris.len() >= CHUNK_ELEMENTS {
            w.push_triangles(&tris)?;
            tris.clear();
            if let Some(map) = &a.faces.map {
                let at = m.start as usize * 4;
                release(map, at + region * 4, at + i * 4);
                region = i;
            }
        }
    }
    flush_v(w, &mut vp, &mut vt, &mut vn, &mut vc)?;
    w.push_triangles(&tris)?;
    if let Some(map) = &a.faces.map {
        release(map, (m.start as usize + region) * 4, m.end as usize * 4);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::path::{Path, PathBuf};

    use crate::ingest::ply::tests::{export, import, read_store, Meshes};
    use crate::scene::AlphaMode;
    use crate::store::Store;

    fn write(dir: &Path, name: &str, data: &[u8]) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, data).unwrap();
        p
    }

    fn positions(m: &Meshes, k: usize) -> Vec<[[f32; 3]; 3]> {
        m[k].1.iter().map(|t| t.map(|c| c.0.map(f32::from_bits))).collect()
    }

    const SMALL: &str = "# a test\nmtllib missing.mtl\nv 0 0 0\nv 1 0 0 1.0 0.5 0.5 0.5\nv 1 1 0\nv 0 1 0\n\
vn 0 0 1\nvt 0 0\nvt 1 0\nvt 1 1 0\ns off\nf 1 2 3\no first\nf -4//1 -3//1 -2//1 -1//1\np 1 2\nl 1 2 3\n\
g second\nusemtl red\nf 1/1 2/2 3/3 # trailing comment\ng first\nf 1 2 \\\n 3\n";

    #[test]
    fn groups_negative_indices_polygons_points_lines_and_missing_mtl() {
        let dir = tempfile::tempdir().unwrap();
        let src = write(dir.path(), "small.obj", SMALL.as_bytes());
        let (store, r) = import(&src, dir.path()).unwrap();
        let m = read_store(&store);
        let names: Vec<&str> = m.iter().map(|x| x.0.as_str()).collect();
        assert_eq!(names, ["small", "first", "second", "first.1"]);
        let (o, x, y) = ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]);
        assert_eq!(positions(&m, 0), vec![[o, x, y]]);
        assert_eq!(positions(&m, 1), vec![[o, x, y], [o, y, [0.0, 1.0, 0.0]]]);
        assert_eq!(positions(&m, 3), vec![[o, x, y]]);
        assert_eq!(m[1].1[0][0].1, Some([0.0f32, 0.0, 1.0].map(f32::to_bits)));
        assert_eq!(m[0].1[0][0].1, None);
        assert_eq!(m[2].1[0][2].2, Some([1.0f32, 1.0].map(f32::to_bits)));
        assert_eq!((r.skipped_points, r.skipped_lines), (2, 2));
        assert_eq!(r.warnings.len(), 3, "{:?}", r.warnings);
        assert!(r.warnings[0].contains("missing.mtl"), "{:?}", r.warnings);
        assert!(r.warnings.iter().any(|w| w.contains("usemtl red")), "{:?}", r.warnings);
        assert!(
            r.warnings.iter().any(|w| w.contains("2 points and 2 line")),
            "{:?}",
            r.warnings
        );
        // The mesh with usemtl of an unknown material has no material.
        let s = Store::open(&store).unwrap();
        let e = &s.generation(None).unwrap().meshes[2];
        assert!(s
            .mesh_reader(e)
            .unwrap()
            .meta()
            .primitives
            .iter()
            .all(|p| p.material.is_none()));
        assert!(s.scene().materials.is_empty());
    }

    #[test]
    fn vertex_colours_are_kept_as_color_0_and_white_where_a_vertex_has_none() {
        let dir = tempfile::tempdir().unwrap();
        let obj = "v 0 0 0\nv 1 0 0 1\nv 1 1 0 0.5 0.25 0\nv 0 1 0 0 0 1\nf 1 2 3\nf 1 3 4\n";
        let src = write(dir.path(), "c.obj", obj.as_bytes());
        let (store, r) = import(&src, dir.path()).unwrap();
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
        let s = Store::open(&store).unwrap();
        let rd = s.mesh_reader(&s.generation(Some(0)).unwrap().meshes[0]).unwrap();
        assert_eq!(rd.meta().attributes.len(), 1);
        assert_eq!(rd.meta().attributes[0].name, "COLOR_0");
        let mut raw = Vec::new();
        rd.for_each_attribute_chunk(0, |_, c| {
            raw.extend_from_slice(c);
            Ok(())
        })
        .unwrap();
        let c: Vec<[f32; 3]> = raw
            .chunks_exact(12)
            .map(|b| *bytemuck::from_bytes::<[f32; 3]>(b))
            .collect();
        assert_eq!(c, vec![[1.0; 3], [1.0; 3], [0.5, 0.25, 0.0], [0.0, 0.0, 1.0]]);
    }

    #[test]
    fn materials_and_primitives() {
        let dir = tempfile::tempdir().unwrap();
        write(
            dir.path(),
            "m.mtl",
            b"newmtl red\nKd 1 0 0\nd 0.5\nNs 98\nNi 1.45\nKe 2 1 0\nmap_Kd -s 2 2 1 red tex.png\nmap_Bump -bm 0.5 red tex.png\n\
newmtl black\nKs 0 0 0\nNs 50\nmap_Ks spec.png\n\
newmtl white\nKd 1\nTr 0.25\nNs bad\n",
        );
        let png = b"\x89PNG\r\n\x1a\n and the rest of an image";
        write(dir.path(), "red tex.png", png);
        let obj = "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nusemtl red\nf 1 2 3\nusemtl black\nf 1 3 4\n\
usemtl red\nf 2 3 4\nusemtl (null)\nf 1 2 4\n";
        let src = write(dir.path(), "mat.obj", obj.as_bytes());
        let (store, r) = import(&src, dir.path()).unwrap();
        assert_eq!(r.warnings.len(), 2, "{:?}", r.warnings);
        assert!(r.warnings.iter().any(|w| w.contains("m.mtl:16")), "{:?}", r.warnings);
        assert!(
            r.warnings
                .iter()
                .any(|w| w.contains("'black'") && w.contains("map_Ks spec.png not kept")),
            "{:?}",
            r.warnings
        );
        let s = Store::open(&store).unwrap();
        let mats = &s.scene().materials;
        assert_eq!(mats.len(), 3);
        // Texture maps: one image and texture for the one file, kept byte for byte; options read.
        assert_eq!((s.scene().images.len(), s.scene().textures.len()), (1, 1));
        assert_eq!(s.scene().images[0].mime_type.as_deref(), Some("image/png"));
        let blob = s.scene().images[0].blob.unwrap();
        assert_eq!(s.data().unwrap().unwrap().read(blob).unwrap(), png);
        let base = mats[0].base_color_texture.as_ref().unwrap();
        assert_eq!((base.texture, base.transform.as_ref().unwrap().scale), (0, [2.0, 2.0]));
        assert_eq!(
            mats[0].normal_texture.as_ref().map(|t| (t.texture, t.scale)),
            Some((0, 0.5))
        );
        let red = &mats[0];
        assert_eq!(red.name.as_deref(), Some("red"));
        assert_eq!(red.base_color, [1.0, 0.0, 0.0, 0.5]);
        assert_eq!(red.alpha_mode, AlphaMode::Blend);
        assert_eq!(red.roughness, (0.02f32).sqrt().sqrt());
        assert_eq!(red.metallic, 0.0);
        assert_eq!(red.ior, 1.45);
        assert_eq!((red.emissive, red.emissive_strength), ([1.0, 0.5, 0.0], 2.0));
        assert_eq!(mats[1].roughness, 1.0);
        assert_eq!(mats[2].base_color, [1.0, 1.0, 1.0, 0.75]);
        let e = &s.generation(None).unwrap().meshes[0];
        let prims = s.mesh_reader(e).unwrap().meta().primitives.clone();
        let got: Vec<(Option<u32>, u64)> = prims.iter().map(|p| (p.material, p.triangle_count)).collect();
        assert_eq!(got, vec![(Some(0), 1), (Some(1), 1), (Some(0), 1), (None, 1)]);
    }

    #[test]
    fn index_errors_fail_the_mesh_and_syntax_errors_name_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let obj = "v 0 0 0\nv 1 0 0\nv 1 1 0\no zero\nf 0 1 2\no past\nf 1 2 9\no rel\nf -1 -2 -4\no ok\nf 1 2 3\n";
        let src = write(dir.path(), "bad.obj", obj.as_bytes());
        let (store, r) = import(&src, dir.path()).unwrap();
        assert_eq!(r.meshes, 1);
        let failed: Vec<&str> = r.failed_meshes.iter().map(|f| f.0.as_str()).collect();
        assert_eq!(failed, ["zero", "past", "rel"]);
        assert!(r.failed_meshes[0].1.contains("line 5") && r.failed_meshes[0].1.contains("index 0"));
        assert!(r.failed_meshes[1].1.contains("vertex 9"), "{:?}", r.failed_meshes);
        assert_eq!(read_store(&store)[0].0, "ok");
        for (text, line) in [
            ("v 0 0 0\nv 1 x 0\n", 2),
            ("v 0 0\n", 1),
            ("v 0 0 0\nf 1 2 a\n", 2),
            ("v 0 0 0\nf 1/2/3/4 1 1\n", 2),
            ("vt\n", 1),
        ] {
            let src = write(dir.path(), "syn.obj", text.as_bytes());
            let e = import(&src, dir.path()).unwrap_err().to_string();
            assert!(e.contains(&format!("syn.obj:{line}")), "{e}");
        }
    }

    #[test]
    fn mixed_corners_are_filled_with_one_warning() {
        let dir = tempfile::tempdir().unwrap();
        let obj = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0.5 0.5\nvn 1 0 0\nf 1/1/1 2/1/1 3/1/1\nf 1 3 4\n";
        let src = write(dir.path(), "mix.obj", obj.as_bytes());
        let (store, r) = import(&src, dir.path()).unwrap();
        assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
        let m = read_store(&store);
        let c = m[0].1[1][2];
        assert_eq!(c.2, Some([0, 0]));
        assert_eq!(c.1, Some([0.0f32, 0.0, 1.0].map(f32::to_bits)));
        // A corner without vt/vn is a vertex of its own, apart from the same position with them.
        assert_eq!(r.repaired_normals, 3);
        assert_eq!(r.vertices, 6);
    }

    #[test]
    fn round_trip_tiny_with_materials() {
        let dir = tempfile::tempdir().unwrap();
        write(
            dir.path(),
            "t.mtl",
            b"newmtl a\nKd 0.1 0.2 0.3\nNs 10\nnewmtl b\nKd 1 1 1\n",
        );
        let obj = "mtllib t.mtl\nv 0.1 0.2 0.3\nv 1e-7 -0 3.4028235e38\nv 1 1 0\nv 0 1 0\nvt 0.25 0.75\nvt 1 0\n\
vn 0 0 1\nvn 0 0.6 0.8\no A\nusemtl a\nf 1/1/1 2/2/2 3/1/1\nusemtl b\nf 1/1/1 3/1/1 4/2/2\no B\nf 4 3 2 1\n";
        let src = write(dir.path(), "t.obj", obj.as_bytes());
        let (s0, _) = import(&src, dir.path()).unwrap();
        let out = dir.path().join("out.obj");
        let rep = export(&s0, &out);
        assert_eq!(rep.files, vec![out.clone(), dir.path().join("out.mtl")]);
        assert_eq!((rep.meshes, rep.instances, rep.triangles), (2, 2, 4));
        let (s1, r1) = import(&out, dir.path()).unwrap();
        assert!(r1.warnings.is_empty(), "{:?}", r1.warnings);
        assert_eq!(read_store(&s0), read_store(&s1));
        let (a, b) = (Store::open(&s0).unwrap(), Store::open(&s1).unwrap());
        let names = |s: &Store| s.scene().materials.iter().map(|m| m.name.clone()).collect::<Vec<_>>();
        assert_eq!(names(&a), names(&b));
        assert_eq!(a.scene().materials[0].base_color, b.scene().materials[0].base_color);
        assert!((a.scene().materials[0].roughness - b.scene().materials[0].roughness).abs() < 1e-6);
        let prims = |s: &Store| {
            let e = &s.generation(None).unwrap().meshes[0];
            s.mesh_reader(e).unwrap().meta().primitives.clone()
        };
        assert_eq!(prims(&a), prims(&b));
        // And once more: the exporter's output is stable.
        let out2 = dir.path().join("out2.obj");
        export(&s1, &out2);
        let text = |p: &Path| std::fs::read_to_string(p).unwrap().replace("out2.mtl", "out.mtl");
        assert_eq!(text(&out), text(&out2));
    }

    #[test]
    fn real_mesh_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let spot = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/obj-spot.obj");
        let (s0, r0) = import(&spot, dir.path()).unwrap();
        assert_eq!((r0.meshes, r0.triangles), (1, 5856));
        let out = dir.path().join("spot.obj");
        export(&s0, &out);
        let (s1, _) = import(&out, dir.path()).unwrap();
        assert_eq!(read_store(&s0), read_store(&s1));
    }

    #[test]
    fn every_prefix_and_flipped_byte_is_handled() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "m.mtl", b"newmtl red\nKd 1 0 0\nd 0.5\nNs 98\n");
        let good = format!("mtllib m.mtl\n{SMALL}").into_bytes();
        for n in 0..good.len() {
            let src = write(dir.path(), "cut.obj", &good[..n]);
            if let Ok((store, _)) = import(&src, dir.path()) {
                read_store(&store);
            }
        }
        for i in 0..good.len() {
            for bit in [0x01u8, 0x80] {
                let mut b = good.clone();
                b[i] ^= bit;
                let src = write(dir.path(), "flip.obj", &b);
                if let Ok((store, _)) = import(&src, dir.path()) {
                    read_store(&store);
                }
            }
        }
    }
}
