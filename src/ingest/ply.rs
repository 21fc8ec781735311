//! PLY importer: ASCII, `binary_little_endian` and `binary_big_endian` (the Stanford polygon file format
//! as specified by Greg Turk, "The PLY Polygon File Format", 1994; the text most tools follow is at
//! paulbourke.net/dataformats/ply).
//!
//! One PLY file is one mesh, named after the file stem. From the `vertex` element it reads `x y z` (any
//! scalar type, converted to `f32`), the normal `nx ny nz` and texture coordinates under any of the
//! usual names (`u v`, `s t`, `texture_u texture_v`, `texture_s texture_t`); from the `face` element the
//! list `vertex_indices` (or `vertex_index`), fan-triangulated. Vertex colours (`red green blue [alpha]`,
//! `r g b [a]` or `diffuse_red ...`, of one type: uchar or ushort, normalized, or float) are kept as the
//! `COLOR_0` attribute, and every other scalar vertex property as an attribute of its own name (int,
//! uint and double ones as float, which glTF's attributes allow), so scans keep their confidence, intensity
//! or labels. Other elements and list properties are skipped. Triangle strips (`tristrips`) are refused
//! with a message saying so.
//!
//! Binary files are memory-mapped and streamed in pieces of [`CHUNK_ELEMENTS`] records; the pages of each
//! processed region are dropped from the resident set, so memory stays bounded on files of any size.
//! ASCII files are streamed token by token from a buffered reader. Before anything is read, the element
//! counts the header declares are checked against what the rest of the file can hold. The `face` element
//! may come before the `vertex` element: the store's mesh writer takes triangles and vertices in any
//! order and checks the indices at the end.

use std::io::{BufRead, BufReader, Read};
use std::path::Path;

use memmap2::Mmap;

use super::Sink;
use crate::error::{Error, IoContext, Result};
use crate::store::{Attribute, Component, MeshWriter, CHUNK_ELEMENTS};

/// Longest header line (and ASCII data line) accepted; longer ones mean the file is not a PLY file.
const MAX_LINE: u64 = 16 << 20;
/// Largest header accepted.
const MAX_HEADER: u64 = 64 << 20;

/// A PLY scalar type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_int(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }
}

/// Fixed-size read: `N` bytes at `at`, zeros if the slice is short (callers check lengths beforehand; this
/// only keeps a logic error from becoming a panic).
#[inline(always)]
fn bytes<const N: usize>(b: &[u8], at: usize) -> [u8; N] {
    let mut a = [0u8; N];
    if let Some(s) = b.get(at..at + N) {
        a.copy_from_slice(s);
    }
    a
}

/// The scalar of type `$t` at `$b[$at..]` ([`bytes`]; big-endian if `$be`), converted `as $out`: one
/// body for the float and the integer reader.
macro_rules! read_as {
    ($b:expr, $at:expr, $t:expr, $be:expr, $out:ty) => {{
        macro_rules! rd {
            ($ty:ty, $n:literal) => {{
                let a = bytes::<$n>($b, $at);
                if $be {
                    <$ty>::from_be_bytes(a)
                } else {
                    <$ty>::from_le_bytes(a)
                }
            }};
        }
        match $t {
            Scalar::F32 => rd!(f32, 4) as $out,
            Scalar::F64 => rd!(f64, 8) as $out,
            Scalar::I8 => rd!(i8, 1) as $out,
            Scalar::U8 => rd!(u8, 1) as $out,
            Scalar::I16 => rd!(i16, 2) as $out,
            Scalar::U16 => rd!(u16, 2) as $out,
            Scalar::I32 => rd!(i32, 4) as $out,
            Scalar::U32 => rd!(u32, 4) as $out,
        }
    }};
}

/// Read a scalar of type `t` at `b[at..]` as `f32` (floats exactly, doubles rounded, integers converted).
#[inline(always)]
fn read_f32(b: &[u8], at: usize, t: Scalar, be: bool) -> f32 {
    read_as!(b, at, t, be, f32)
}

/// Read an integer scalar at `b[at..]`. Float types (refused by the header checks for counts and
/// indices) read as their truncated value.
#[inline(always)]
fn read_int(b: &[u8], at: usize, t: Scalar, be: bool) -> i64 {
    read_as!(b, at, t, be, i64)
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Clone, Debug)]
struct Property {
    name: String,
    kind: Kind,
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: u64,
    props: Vec<Property>,
    /// Header line that declared it.
    line: u64,
}

impl Element {
    /// Size of one record in bytes when no property is a list.
    fn fixed_size(&self) -> Option<usize> {
        self.props.iter().try_fold(0usize, |acc, p| match p.kind {
            Kind::Scalar(s) => Some(acc + s.size()),
            Kind::List { .. } => None,
        })
    }

    /// Smallest possible binary record (lists empty).
    fn min_size(&self) -> u64 {
        self.props
            .iter()
            .map(|p| match p.kind {
                Kind::Scalar(s) => s.size() as u64,
                Kind::List { count, .. } => count.size() as u64,
            })
            .sum()
    }

    fn prop(&self, names: &[&str]) -> Option<usize> {
        names.iter().find_map(|n| self.props.iter().position(|p| p.name == *n))
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Encoding {
    Ascii,
    BinaryLe,
    BinaryBe,
}

#[derive(Debug)]
struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    /// Bytes up to and including the `end_header` line.
    len: u64,
    /// Number of header lines.
    lines: u64,
}

/// Read one line (up to `\n`) into `buf`, at most [`MAX_LINE`] bytes. Returns false at end of file.
fn read_line(r: &mut impl BufRead, buf: &mut Vec<u8>, path: &Path, line: u64) -> Result<bool> {
    buf.clear();
    let n = r.by_ref().take(MAX_LINE + 1).read_until(b'\n', buf).at(path)?;
    if n as u64 > MAX_LINE {
        return Err(Error::parse_line(
            path,
            line,
            format!("line longer than {MAX_LINE} bytes (not a PLY file?)"),
        ));
    }
    Ok(n > 0)
}

fn parse_header(path: &Path, r: &mut impl BufRead) -> Result<Header> {
    let mut buf = Vec::new();
    let mut line = 0u64;
    let mut len = 0u64;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        line += 1;
        if !read_line(r, &mut buf, path, line)? {
            let msg = if line == 1 {
                "empty file (not a PLY file)"
            } else {
                "file ends inside the header (no end_header line)"
            };
            return Err(Error::parse_line(path, line, msg));
        }
        len += buf.len() as u64;
        if len > MAX_HEADER {
            return Err(Error::parse_line(path, line, "header longer than 64 MiB"));
        }
        let text = trim_eol(&buf);
        if line == 1 {
            if text != b"ply" {
                return Err(Error::parse_line(path, 1, "not a PLY file (first line is not 'ply')"));
            }
            continue;
        }
        let mut words = text.split(|c| c.is_ascii_whitespace()).filter(|w| !w.is_empty());
        let Some(key) = words.next() else { continue };
        if key == b"comment" || key == b"obj_info" {
            continue;
        }
        let text =
            std::str::from_utf8(text).map_err(|_| Error::parse_line(path, line, "header line is not ASCII text"))?;
        let w: Vec<&str> = text.split_ascii_whitespace().collect();
        let bad = |msg: String| Error::parse_line(path, line, msg);
        match w[0] {
            "format" => {
                if w.len() != 3 {
                    return Err(bad(format!("expected 'format <encoding> 1.0', found '{text}'")));
                }
                encoding = Some(match w[1] {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::BinaryLe,
                    "binary_big_endian" => Encoding::BinaryBe,
                    e => return Err(bad(format!("unknown format '{e}'"))),
                });
                if w[2] != "1.0" && w[2] != "1" {
                    return Err(Error::unsupported(
                        path,
                        format!("PLY version {} (line {line}; only 1.0 is known)", w[2]),
                    ));
                }
            }
            "element" => {
                if w.len() != 3 {
                    return Err(bad(format!("expected 'element <name> <count>', found '{text}'")));
                }
                let count: u64 = w[2]
                    .parse()
                    .map_err(|_| bad(format!("element '{}' has a bad count '{}'", w[1], w[2])))?;
                elements.push(Element {
                    name: w[1].to_string(),
                    count,
                    props: Vec::new(),
                    line,
                });
            }
            "property" => {
                let Some(el) = elements.last_mut() else {
                    return Err(bad("property before any element".into()));
                };
                let ty = |s: &str| Scalar::parse(s).ok_or_else(|| bad(format!("unknown property type '{s}'")));
                let (kind, name) = match w.as_slice() {
                    [_, "list", c, i, name] => {
                        let count = ty(c)?;
                        if !count.is_int() {
                            return Err(bad(format!("list '{name}' has a non-integer count type '{c}'")));
                        }
                        (Kind::List { count, item: ty(i)? }, *name)
                    }
                    [_, t, name] if *t != "list" => (Kind::Scalar(ty(t)?), *name),
                    _ => {
                        return Err(bad(format!(
                            "expected 'property <type> <name>' or 'property list <type> <type> <name>', found '{text}'"
                        )))
                    }
                };
                el.props.push(Property {
                    name: name.to_string(),
                    kind,
                });
            }
            "end_header" => break,
            k => return Err(bad(format!("unknown header keyword '{k}'"))),
        }
    }
    let encoding = encoding.ok_or_else(|| Error::parse_line(path, line, "header has no 'format' line"))?;
    Ok(Header {
        encoding,
        elements,
        len,
        lines: line,
    })
}

fn trim_eol(b: &[u8]) -> &[u8] {
    let mut e = b.len();
    while e > 0 && (b[e - 1] == b'\n' || b[e - 1] == b'\r') {
        e -= 1;
    }
    &b[..e]
}

/// What each vertex property feeds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Slot {
    Skip,
    Pos(usize),
    Normal(usize),
    Uv(usize),
    /// Component `j` of the extra attributes, flattened ([`Plan::extras`]).
    Extra(usize),
}

/// What the importer takes from the header: the roles of the properties.
struct Plan {
    vertex: usize,
    /// One slot per property of the vertex element.
    slots: Vec<Slot>,
    has_normals: bool,
    has_uvs: bool,
    /// Extra attributes, their components flattened in order into [`Slot::Extra`] numbers.
    extras: Vec<Attribute>,
    /// Face element and the index of its vertex-index list.
    face: Option<(usize, usize)>,
}

impl Plan {
    fn extra_components(&self) -> usize {
        self.extras.iter().map(|a| a.components as usize).sum()
    }
}

/// The store component a PLY scalar property is kept as (int, uint and double as float).
fn component(s: Scalar) -> Component {
    match s {
        Scalar::I8 => Component::I8,
        Scalar::U8 => Component::U8,
        Scalar::I16 => Component::I16,
        Scalar::U16 => Component::U16,
        Scalar::I32 | Scalar::U32 | Scalar::F32 | Scalar::F64 => Component::F32,
    }
}

fn plan(path: &Path, h: &Header, sink: &mut Sink) -> Result<Option<Plan>> {
    for e in &h.elements {
        if e.name.eq_ignore_ascii_case("tristrips") {
            return Err(Error::unsupported(
                path,
                format!(
                    "element 'tristrips' (triangle strips, header line {}): only 'face' polygon lists are read",
                    e.line
                ),
            ));
        }
    }
    let find = |name: &str| -> Result<Option<usize>> {
        let mut it = h
            .elements
            .iter()
            .enumerate()
            .filter(|(_, e)| e.name.eq_ignore_ascii_case(name));
        let first = it.next().map(|x| x.0);
        if let Some((_, e)) = it.next() {
            return Err(Error::unsupported(
                path,
                format!("a second '{name}' element (header line {})", e.line),
            ));
        }
        Ok(first)
    };
    let vertex = find("vertex")?;
    let face = find("face")?;
    let Some(vi) = vertex else {
        if let Some(fi) = face {
            return Err(Error::parse_line(
                path,
                h.elements[fi].line,
                "file has faces but no 'vertex' element",
            ));
        }
        sink.warn(format!("{}: no 'vertex' element, nothing imported", path.display()));
        return Ok(None);
    };
    let v = &h.elements[vi];
    if v.count > u32::MAX as u64 {
        return Err(Error::unsupported(
            path,
            format!("{} vertices in one mesh (at most {} are supported)", v.count, u32::MAX),
        ));
    }
    let mut slots = vec![Slot::Skip; v.props.len()];
    let mut assign = |names: &[&str], slot: Slot| -> Result<bool> {
        let Some(p) = v.prop(names) else { return Ok(false) };
        if matches!(v.props[p].kind, Kind::List { .. }) {
            return Err(Error::unsupported(
                path,
                format!(
                    "vertex property '{}' is a list (header line {})",
                    v.props[p].name, v.line
                ),
            ));
        }
        slots[p] = slot;
        Ok(true)
    };
    for (k, n) in ["x", "y", "z"].iter().enumerate() {
        if !assign(&[n], Slot::Pos(k))? {
            return Err(Error::parse_line(
                path,
                v.line,
                format!("the 'vertex' element has no '{n}' property"),
            ));
        }
    }
    let normal_names = [["nx"], ["ny"], ["nz"]];
    let has_normals = normal_names.iter().all(|n| v.prop(n).is_some());
    if has_normals {
        for (k, n) in normal_names.iter().enumerate() {
            assign(n, Slot::Normal(k))?;
        }
    }
    let uv_names: [&[&str]; 2] = [
        &["u", "s", "texture_u", "texture_s"],
        &["v", "t", "texture_v", "texture_t"],
    ];
    let has_uvs = uv_names.iter().all(|n| v.prop(n).is_some());
    if has_uvs {
        for (k, n) in uv_names.iter().enumerate() {
            assign(n, Slot::Uv(k))?;
        }
    }
    // Vertex colours: three (or four) properties of one type under one of the usual sets of names.
    let mut extras: Vec<Attribute> = Vec::new();
    let mut next = 0usize;
    let colour_names: [[&str; 4]; 3] = [
        ["red", "green", "blue", "alpha"],
        ["r", "g", "b", "a"],
        ["diffuse_red", "diffuse_green", "diffuse_blue", "diffuse_alpha"],
    ];
    for names in colour_names {
        let found: Vec<Option<usize>> = names.iter().map(|n| v.prop(&[n])).collect();
        let [Some(r), Some(g), Some(b), a] = [found[0], found[1], found[2], found[3]] else {
            continue;
        };
        let scalar = |p: usize| match v.props[p].kind {
            Kind::Scalar(t) => Some(t),
            Kind::List { .. } => None,
        };
        let t = scalar(r);
        let same = [g, b].iter().all(|&p| scalar(p) == t) && slots[r] == Slot::Skip;
        let Some(t) = t.filter(|t| same && matches!(t, Scalar::U8 | Scalar::U16 | Scalar::F32)) else {
            continue;
        };
        let mut props = vec![r, g, b];
        props.extend(a.filter(|&a| scalar(a) == Some(t)));
        for (c, &p) in props.iter().enumerate() {
            slots[p] = Slot::Extra(next + c);
        }
        next += props.len();
        extras.push(Attribute {
            name: "COLOR_0".into(),
            target: None,
            component: component(t),
            components: props.len() as u8,
            normalized: t != Scalar::F32,
        });
        break;
    }
    for (p, prop) in v.props.iter().enumerate() {
        if let (Kind::Scalar(t), Slot::Skip) = (prop.kind, slots[p]) {
            if extras.iter().any(|a| a.name == prop.name) {
                continue;
            }
            slots[p] = Slot::Extra(next);
            next += 1;
            extras.push(Attribute {
                name: prop.name.clone(),
                target: None,
                component: component(t),
                components: 1,
                normalized: false,
            });
        }
    }
    let face = match face {
        None => {
            sink.skip_points(v.count);
            sink.warn(format!(
                "{}: no 'face' element: a point cloud of {} points, skipped",
                path.display(),
                v.count
            ));
            return Ok(None);
        }
        Some(fi) => {
            let f = &h.elements[fi];
            let p = f.prop(&["vertex_indices", "vertex_index"]);
            match p.map(|p| f.props[p].kind) {
                Some(Kind::List { item, .. }) if item.is_int() => (fi, p.unwrap_or(0)),
                Some(Kind::List { .. }) => {
                    return Err(Error::unsupported(
                        path,
                        format!("face vertex indices of a floating-point type (header line {})", f.line),
                    ))
                }
                _ => {
                    return Err(Error::unsupported(
                        path,
                        format!(
                            "the 'face' element (header line {}) has no 'vertex_indices' list",
                            f.line
                        ),
                    ))
                }
            }
        }
    };
    Ok(Some(Plan {
        vertex: vi,
        slots,
        has_normals,
        has_uvs,
        extras,
        face: Some(face),
    }))
}

/// Import `path` into `sink`.
pub fn import(path: &Path, sink: &mut Sink) -> Result<()> {
    let file = super::input::open_regular(path)?;
    let file_len = file.metadata().at(path)?.len();
    let mut r = BufReader::with_capacity(1 << 16, file);
    let header = parse_header(path, &mut r)?;
    let remaining = file_len.saturating_sub(header.len);
    check_sizes(path, &header, remaining)?;
    let Some(plan) = plan(path, &header, sink)? else {
        return Ok(());
    };
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "mesh".to_string());
    let (idx, mut w) = sink.begin_mesh(&name)?;
    w.set_uv_origin(crate::store::UvOrigin::BottomLeft);
    for a in &plan.extras {
        // A fresh writer numbers them in this order: attribute k is `plan.extras[k]`.
        w.add_attribute(a.clone())?;
    }
    let faces_first = plan.face.is_some_and(|(f, _)| f < plan.vertex);
    let outcome = match header.encoding {
        Encoding::Ascii => {
            let mut t = Tokens {
                r,
                line: Vec::new(),
                pos: 0,
                line_no: header.lines,
                bytes: header.len,
            };
            let mut dg = Degenerate::new(sink, true, faces_first)?;
            read_ascii(path, &header, &plan, &mut t, &mut w, &mut dg, sink).and_then(|()| dg.finish(&mut w))
        }
        Encoding::BinaryLe | Encoding::BinaryBe => {
            drop(r);
            let map = super::input::map_regular(path)?;
            let be = header.encoding == Encoding::BinaryBe;
            let start = usize::try_from(header.len).unwrap_or(usize::MAX);
            let data = map.get(start..).unwrap_or(&[]);
            let mut b = Binary {
                map: &map,
                base: start,
                data,
                be,
            };
            // Fixed-size vertex records are read in place by the zero-area check; others are copied.
            let copy = faces_first || header.elements[plan.vertex].fixed_size().is_none();
            let mut dg = Degenerate::new(sink, copy, faces_first)?;
            b.read(path, &header, &plan, &mut w, &mut dg, sink)
                .and_then(|()| dg.finish(&mut w))
        }
    };
    sink.end_mesh(idx, w, outcome)
}

/// Drops zero-area triangles ([`super::zero_area`]), which needs the positions of each face's corners:
/// read in place from fixed-size binary vertex records, or from a scratch copy (12 bytes per vertex)
/// written as the vertex element is read. Faces that come before the vertex element are spilled to a
/// scratch file (12 bytes per triangle) and checked once the positions are known. The scratch files are
/// beside the store being built ([`Sink::scratch_dir`]) and removed when the filter is dropped.
struct Degenerate<'a> {
    dir: Option<super::ScratchDir>,
    copy: Option<Spill>,
    spill: Option<Spill>,
    positions: Option<Positions<'a>>,
}

/// A scratch file being written.
struct Spill {
    path: std::path::PathBuf,
    w: std::io::BufWriter<std::fs::File>,
}

impl Spill {
    fn create(path: std::path::PathBuf) -> Result<Spill> {
        let f = std::fs::File::create_new(&path).at(&path)?;
        Ok(Spill {
            w: std::io::BufWriter::with_capacity(1 << 20, f),
            path,
        })
    }

    fn put<T: bytemuck::Pod>(&mut self, xs: &[T]) -> Result<()> {
        use std::io::Write;
        self.w.write_all(bytemuck::cast_slice(xs)).at(&self.path)
    }

    /// Close the file and map it (`None` when empty).
    fn finish(self) -> Result<Option<(std::path::PathBuf, Mmap)>> {
        let f = self.w.into_inner().map_err(|e| Error::io(&self.path, e.into_error()))?;
        let len = f.metadata().at(&self.path)?.len();
        drop(f);
        if len == 0 {
            return Ok(None);
        }
        Ok(Some((self.path.clone(), map_file(&self.path)?)))
    }
}

/// The smallest and the largest vertex the triangles use (`(u32::MAX, 0)` for none).
fn span(ts: &[[u32; 3]]) -> (u32, u32) {
    let (mut lo, mut hi) = (u32::MAX, 0);
    for t in ts {
        lo = lo.min(t[0]).min(t[1]).min(t[2]);
        hi = hi.max(t[0]).max(t[1]).max(t[2]);
    }
    (lo, hi)
}

/// Where the zero-area check reads a vertex's position.
enum Positions<'a> {
    /// Binary fixed-size records: record `i` at `data[i * size..]`, with x, y, z at these offsets;
    /// `data` starts at `at` in `map`.
    Records {
        map: &'a Mmap,
        at: usize,
        data: &'a [u8],
        count: usize,
        size: usize,
        xyz: [(usize, Scalar); 3],
        be: bool,
        /// Offset of x when x, y, z are consecutive little-endian floats (the fast path).
        packed: Option<usize>,
    },
    /// The scratch copy of the positions.
    Copy(Mmap),
    /// The mesh has no vertices.
    None,
}

impl Positions<'_> {
    #[inline]
    fn get(&self, i: u32) -> Option<[f32; 3]> {
        let i = i as usize;
        match self {
            Positions::Records {
                data,
                count,
                size,
                xyz,
                be,
                packed,
                ..
            } => {
                if i >= *count {
                    return None;
                }
                let rec = data.get(i * size..)?;
                if let Some(x) = *packed {
                    let b: &[u8; 12] = rec.get(x..x + 12)?.try_into().ok()?;
                    let f = |k: usize| f32::from_le_bytes([b[k], b[k + 1], b[k + 2], b[k + 3]]);
                    return Some([f(0), f(4), f(8)]);
                }
                Some(xyz.map(|(off, s)| read_f32(rec, off, s, *be)))
            }
            Positions::Copy(map) => {
                let b = map.get(i.checked_mul(12)?..i.checked_mul(12)? + 12)?;
                let f = |k: usize| f32::from_ne_bytes([b[k], b[k + 1], b[k + 2], b[k + 3]]);
                Some([f(0), f(4), f(8)])
            }
            Positions::None => None,
        }
    }

    /// Drop the pages of vertices `first..=last` from the resident set once read again.
    fn release(&self, first: u32, last: u32) {
        let (first, last) = (first as usize, last as usize + 1);
        match self {
            Positions::Records { map, at, size, .. } => {
                release(map, at + first.saturating_mul(*size), at + last.saturating_mul(*size))
            }
            Positions::Copy(map) => release(map, first.saturating_mul(12), last.saturating_mul(12)),
            Positions::None => {}
        }
    }

    /// Whether the triangle has zero area; a corner past the vertices is left for the writer to report.
    #[inline]
    fn zero_area(&self, t: &[u32; 3]) -> bool {
        match (self.get(t[0]), self.get(t[1]), self.get(t[2])) {
            (Some(a), Some(b), Some(c)) => super::zero_area(a, b, c),
            _ => false,
        }
    }
}

impl<'a> Degenerate<'a> {
    /// `copy`: the positions are copied to scratch as they are read (else the reader hands over fixed-size
    /// records); `spill`: the faces come before the vertices.
    fn new(sink: &Sink, copy: bool, spill: bool) -> Result<Degenerate<'a>> {
        let dir = if copy || spill {
            Some(sink.scratch_dir("ply")?)
        } else {
            None
        };
        let file = |name: &str, on: bool| -> Result<Option<Spill>> {
            match (&dir, on) {
                (Some(d), true) => Spill::create(d.path().join(name)).map(Some),
                _ => Ok(None),
            }
        };
        Ok(Degenerate {
            copy: file("v", copy)?,
            spill: file("f", spill)?,
            dir,
            positions: None,
        })
    }

    /// A piece of vertices was read.
    fn vertices(&mut self, ps: &[[f32; 3]]) -> Result<()> {
        match &mut self.copy {
            Some(c) => c.put(ps),
            None => Ok(()),
        }
    }

    /// The vertex element is read: `records` are its fixed-size binary records, when not copied.
    fn vertices_done(&mut self, records: Option<Positions<'a>>) -> Result<()> {
        self.positions = Some(match self.copy.take() {
            Some(c) => c.finish()?.map_or(Positions::None, |(_, m)| Positions::Copy(m)),
            None => records.unwrap_or(Positions::None),
        });
        Ok(())
    }

    /// A piece of triangles was read: push those with an area, or keep them all for later when the
    /// positions are not known yet.
    fn triangles(&mut self, ts: &mut Vec<[u32; 3]>, w: &mut MeshWriter) -> Result<()> {
        match &self.positions {
            Some(p) => {
                let (lo, hi) = span(ts);
                let before = ts.len();
                ts.retain(|t| !p.zero_area(t));
                w.count_degenerate((before - ts.len()) as u64);
                w.push_triangles(ts)?;
                if lo <= hi {
                    p.release(lo, hi);
                }
            }
            None => match &mut self.spill {
                Some(s) => s.put(ts)?,
                // The faces came first, but no spill was planned: keep the earlier behaviour.
                None => w.push_triangles(ts)?,
            },
        }
        ts.clear();
        Ok(())
    }

    /// Push the spilled faces, checked against the positions now known.
    fn finish(&mut self, w: &mut MeshWriter) -> Result<()> {
        let Some(spill) = self.spill.take() else {
            return Ok(());
        };
        let Some((path, map)) = spill.finish()? else {
            return Ok(());
        };
        let all: &[[u32; 3]] = bytemuck::try_cast_slice(&map[..])
            .map_err(|e| Error::corrupt(&path, format!("scratch file does not hold whole triangles: {e}")))?;
        let p = self.positions.get_or_insert(Positions::None);
        let mut piece = Vec::with_capacity(CHUNK_ELEMENTS.min(all.len()));
        for (k, chunk) in all.chunks(CHUNK_ELEMENTS).enumerate() {
            piece.clear();
            piece.extend(chunk.iter().filter(|t| !p.zero_area(t)));
            let (lo, hi) = span(chunk);
            if lo <= hi {
                p.release(lo, hi);
            }
            w.count_degenerate((chunk.len() - piece.len()) as u64);
            w.push_triangles(&piece)?;
            release(&map, k * CHUNK_ELEMENTS * 12, (k + 1) * CHUNK_ELEMENTS * 12);
        }
        drop(map);
        match self.dir.take() {
            Some(d) => d.close(),
            None => Ok(()),
        }
    }
}

/// Check the declared element counts against the bytes after the header, before anything is allocated.
fn check_sizes(path: &Path, h: &Header, remaining: u64) -> Result<()> {
    let mut need = 0u64;
    for e in &h.elements {
        // An ASCII record is at least one character and one separator per value (lists: their count).
        let per = match h.encoding {
            Encoding::Ascii => 2 * e.props.len() as u64,
            _ => e.min_size(),
        };
        need = e
            .count
            .checked_mul(per)
            .and_then(|n| n.checked_add(need))
            .unwrap_or(u64::MAX);
        // The last ASCII value of the file needs no separator.
        let slack = u64::from(h.encoding == Encoding::Ascii);
        if need > remaining.saturating_add(slack) {
            return Err(Error::parse(
                path,
                Some(h.len),
                format!(
                    "header (line {}) declares {} '{}' records, which need at least {} bytes, but only {} bytes \
                     follow the header (truncated file or bad count)",
                    e.line, e.count, e.name, need, remaining
                ),
            ));
        }
    }
    Ok(())
}

pub(super) use crate::util::mmap::{map_file, release};

/// Buffers one piece of vertices for the mesh writer.
struct VertexBuf {
    pos: Vec<[f32; 3]>,
    nrm: Vec<[f32; 3]>,
    uv: Vec<[f32; 2]>,
    has_normals: bool,
    has_uvs: bool,
    /// Per extra attribute: its component type, its first flattened component, its count, and the raw
    /// elements of this piece.
    extras: Vec<(Component, usize, usize, Vec<u8>)>,
}

impl VertexBuf {
    fn new(plan: &Plan, count: u64) -> VertexBuf {
        let cap = (count.min(CHUNK_ELEMENTS as u64)) as usize;
        let mut first = 0;
        let extras = plan
            .extras
            .iter()
            .map(|a| {
                let f = first;
                first += a.components as usize;
                (
                    a.component,
                    f,
                    a.components as usize,
                    Vec::with_capacity(cap * a.elem_size()),
                )
            })
            .collect();
        VertexBuf {
            pos: Vec::with_capacity(cap),
            nrm: Vec::with_capacity(if plan.has_normals { cap } else { 0 }),
            uv: Vec::with_capacity(if plan.has_uvs { cap } else { 0 }),
            has_normals: plan.has_normals,
            has_uvs: plan.has_uvs,
            extras,
        }
    }

    /// Append one vertex; `ev` holds the values of the extra attributes' components, flattened.
    #[inline(always)]
    fn push(&mut self, p: [f32; 3], n: [f32; 3], t: [f32; 2], ev: &[f32]) {
        self.pos.push(p);
        if self.has_normals {
            self.nrm.push(n);
        }
        if self.has_uvs {
            self.uv.push(t);
        }
        for (c, first, count, out) in &mut self.extras {
            // Integer properties were read as their exact values.
            for &x in &ev[*first..*first + *count] {
                match c {
                    Component::I8 => out.push(x as i8 as u8),
                    Component::U8 => out.push(x as u8),
                    Component::I16 => out.extend_from_slice(&(x as i16).to_le_bytes()),
                    Component::U16 => out.extend_from_slice(&(x as u16).to_le_bytes()),
                    Component::U32 => out.extend_from_slice(&(x as u32).to_le_bytes()),
                    Component::F32 => out.extend_from_slice(&x.to_le_bytes()),
                }
            }
        }
    }

    fn flush(&mut self, w: &mut MeshWriter, dg: &mut Degenerate) -> Result<()> {
        dg.vertices(&self.pos)?;
        w.push_positions(&self.pos)?;
        if self.has_normals {
            w.push_normals(&self.nrm)?;
        }
        if self.has_uvs {
            w.push_uvs(&self.uv)?;
        }
        for (k, (.., out)) in self.extras.iter_mut().enumerate() {
            w.push_attribute(k, out)?;
            out.clear();
        }
        self.pos.clear();
        self.nrm.clear();
        self.uv.clear();
        Ok(())
    }
}

/// Fan-triangulates faces into pieces for the mesh writer.
struct FaceBuf {
    tris: Vec<[u32; 3]>,
}

impl FaceBuf {
    fn new(count: u64) -> FaceBuf {
        FaceBuf {
            tris: Vec::with_capacity(count.min(CHUNK_ELEMENTS as u64) as usize),
        }
    }

    fn flush(&mut self, w: &mut MeshWriter, dg: &mut Degenerate) -> Result<()> {
        dg.triangles(&mut self.tris, w)
    }
}

/// Checks one face index and converts it.
#[inline(always)]
fn index(v: i64, face: u64, w: &MeshWriter) -> Result<u32> {
    u32::try_from(v).map_err(|_| Error::mesh(w.name(), format!("face {face} has vertex index {v}")))
}

/// Fan-triangulation state of one polygon.
struct Fan {
    first: u32,
    prev: u32,
    corners: u64,
}

impl Fan {
    #[inline(always)]
    fn add(&mut self, v: u32, out: &mut Vec<[u32; 3]>) {
        match self.corners {
            0 => self.first = v,
            1 => {}
            _ => out.push([self.first, self.prev, v]),
        }
        self.prev = v;
        self.corners += 1;
    }
}

struct Binary<'a> {
    map: &'a Mmap,
    /// Offset of `data` in the map.
    base: usize,
    data: &'a [u8],
    be: bool,
}

impl<'a> Binary<'a> {
    fn read(
        &mut self,
        path: &Path,
        h: &Header,
        plan: &Plan,
        w: &mut MeshWriter,
        dg: &mut Degenerate<'a>,
        sink: &mut Sink,
    ) -> Result<()> {
        let mut pos = 0usize;
        for (ei, e) in h.elements.iter().enumerate() {
            pos = if ei == plan.vertex {
                self.vertices(path, e, plan, pos, w, dg, sink)?
            } else if plan.face.is_some_and(|f| f.0 == ei) {
                self.faces(path, e, plan, pos, w, dg, sink)?
            } else {
                self.skip(path, e, pos, sink)?
            };
        }
        Ok(())
    }

    fn truncated(&self, path: &Path, e: &Element, rec: u64, pos: usize) -> Error {
        Error::parse(
            path,
            Some((self.base + pos) as u64),
            format!("file ends inside '{}' record {rec} of {}", e.name, e.count),
        )
    }

    fn done_region(&self, sink: &Sink, start: usize, end: usize) {
        release(self.map, self.base + start, self.base + end);
        sink.progress((self.base + end) as u64);
    }

    /// Byte length of the list or scalar at `pos`, or `None` past the end.
    #[inline(always)]
    fn prop_len(&self, k: Kind, pos: usize) -> Option<usize> {
        match k {
            Kind::Scalar(s) => Some(s.size()),
            Kind::List { count, item } => {
                self.data.get(pos..pos + count.size())?;
                let n = read_int(self.data, pos, count, self.be);
                let n = usize::try_from(n).ok()?;
                n.checked_mul(item.size())?.checked_add(count.size())
            }
        }
    }

    fn skip(&self, path: &Path, e: &Element, mut pos: usize, sink: &Sink) -> Result<usize> {
        if let Some(size) = e.fixed_size() {
            let len = usize::try_from(e.count)
                .ok()
                .and_then(|c| c.checked_mul(size))
                .and_then(|l| l.checked_add(pos))
                .filter(|&end| end <= self.data.len());
            return len.ok_or_else(|| self.truncated(path, e, 0, pos));
        }
        let start = pos;
        for r in 0..e.count {
            for p in &e.props {
                pos = self
                    .prop_len(p.kind, pos)
                    .and_then(|l| pos.checked_add(l))
                    .filter(|&end| end <= self.data.len())
                    .ok_or_else(|| self.truncated(path, e, r, pos))?;
            }
            if r % CHUNK_ELEMENTS as u64 == 0 {
                sink.progress((self.base + pos) as u64);
            }
        }
        self.done_region(sink, start, pos);
        Ok(pos)
    }

    #[allow(clippy::too_many_arguments)]
    fn vertices(
        &self,
        path: &Path,
        e: &Element,
        plan: &Plan,
        mut pos: usize,
        w: &mut MeshWriter,
        dg: &mut Degenerate<'a>,
        sink: &Sink,
    ) -> Result<usize> {
        let be = self.be;
        let mut buf = VertexBuf::new(plan, e.count);
        let mut ev = vec![0f32; plan.extra_components()];
        // Byte offset within the record and type of each wanted value; fixed-size records take the fast path.
        let mut fields: Vec<(usize, Scalar, Slot)> = Vec::new();
        let fixed = e.fixed_size();
        if let Some(size) = fixed {
            let first = pos;
            let mut off = 0;
            for (p, slot) in e.props.iter().zip(&plan.slots) {
                if let Kind::Scalar(s) = p.kind {
                    if *slot != Slot::Skip {
                        fields.push((off, s, *slot));
                    }
                    off += s.size();
                }
            }
            let mut left = e.count;
            let mut r = 0u64;
            while left > 0 {
                let n = left.min(CHUNK_ELEMENTS as u64) as usize;
                let end = n
                    .checked_mul(size)
                    .and_then(|l| l.checked_add(pos))
                    .filter(|&end| end <= self.data.len())
                    .ok_or_else(|| self.truncated(path, e, r, pos))?;
                for rec in self.data[pos..end].chunks_exact(size.max(1)) {
                    let mut v = [[0f32; 3]; 3];
                    for &(off, s, slot) in &fields {
                        let x = read_f32(rec, off, s, be);
                        match slot {
                            Slot::Pos(k) => v[0][k] = x,
                            Slot::Normal(k) => v[1][k] = x,
                            Slot::Uv(k) => v[2][k] = x,
                            Slot::Extra(j) => ev[j] = x,
                            Slot::Skip => {}
                        }
                    }
                    buf.push(v[0], v[1], [v[2][0], v[2][1]], &ev);
                }
                buf.flush(w, dg)?;
                self.done_region(sink, pos, end);
                pos = end;
                left -= n as u64;
                r += n as u64;
            }
            let xyz = [0, 1, 2].map(|k| {
                fields
                    .iter()
                    .find(|f| f.2 == Slot::Pos(k))
                    .map_or((0, Scalar::F32), |f| (f.0, f.1))
            });
            let packed = (!be && xyz.iter().all(|f| f.1 == Scalar::F32))
                .then_some(xyz[0].0)
                .filter(|&x| xyz[1].0 == x + 4 && xyz[2].0 == x + 8 && x + 12 <= size);
            dg.vertices_done(Some(Positions::Records {
                packed,
                map: self.map,
                at: self.base + first,
                data: self.data.get(first..).unwrap_or_default(),
                count: e.count as usize,
                size,
                xyz,
                be,
            }))?;
            return Ok(pos);
        }
        let mut start = pos;
        for r in 0..e.count {
            let mut v = [[0f32; 3]; 3];
            for (p, slot) in e.props.iter().zip(&plan.slots) {
                let at = pos;
                pos = self
                    .prop_len(p.kind, pos)
                    .and_then(|l| pos.checked_add(l))
                    .filter(|&end| end <= self.data.len())
                    .ok_or_else(|| self.truncated(path, e, r, pos))?;
                if let (Kind::Scalar(s), false) = (p.kind, *slot == Slot::Skip) {
                    let x = read_f32(self.data, at, s, be);
                    match *slot {
                        Slot::Pos(k) => v[0][k] = x,
                        Slot::Normal(k) => v[1][k] = x,
                        Slot::Uv(k) => v[2][k] = x,
                        Slot::Extra(j) => ev[j] = x,
                        Slot::Skip => {}
                    }
                }
            }
            buf.push(v[0], v[1], [v[2][0], v[2][1]], &ev);
            if buf.pos.len() == CHUNK_ELEMENTS {
                buf.flush(w, dg)?;
                self.done_region(sink, start, pos);
                start = pos;
            }
        }
        buf.flush(w, dg)?;
        self.done_region(sink, start, pos);
        dg.vertices_done(None)?;
        Ok(pos)
    }

    #[allow(clippy::too_many_arguments)]
    fn faces(
        &self,
        path: &Path,
        e: &Element,
        plan: &Plan,
        mut pos: usize,
        w: &mut MeshWriter,
        dg: &mut Degenerate<'a>,
        sink: &Sink,
    ) -> Result<usize> {
        let be = self.be;
        let list = plan.face.map_or(0, |f| f.1);
        let mut buf = FaceBuf::new(e.count);
        let mut start = pos;
        let data = self.data;
        for r in 0..e.count {
            for (pi, p) in e.props.iter().enumerate() {
                match (pi == list, p.kind) {
                    (true, Kind::List { count, item }) => {
                        let n = data
                            .get(pos..pos + count.size())
                            .map(|_| read_int(data, pos, count, be))
                            .ok_or_else(|| self.truncated(path, e, r, pos))?;
                        let n = u64::try_from(n).map_err(|_| {
                            Error::parse(
                                path,
                                Some((self.base + pos) as u64),
                                format!("face {r} has a negative corner count {n}"),
                            )
                        })?;
                        pos += count.size();
                        let isz = item.size();
                        let end = usize::try_from(n)
                            .ok()
                            .and_then(|n| n.checked_mul(isz))
                            .and_then(|l| l.checked_add(pos))
                            .filter(|&end| end <= data.len())
                            .ok_or_else(|| self.truncated(path, e, r, pos))?;
                        if n < 3 {
                            w.count_degenerate(1);
                        } else {
                            let mut fan = Fan {
                                first: 0,
                                prev: 0,
                                corners: 0,
                            };
                            let mut at = pos;
                            while at < end {
                                let v = index(read_int(data, at, item, be), r, w)?;
                                fan.add(v, &mut buf.tris);
                                at += isz;
                            }
                        }
                        pos = end;
                    }
                    _ => {
                        pos = self
                            .prop_len(p.kind, pos)
                            .and_then(|l| pos.checked_add(l))
                            .filter(|&end| end <= data.len())
                            .ok_or_else(|| self.truncated(path, e, r, pos))?;
                    }
                }
            }
            if buf.tris.len() >= CHUNK_ELEMENTS {
                buf.flush(w, dg)?;
                self.done_region(sink, start, pos);
                start = pos;
            }
        }
        buf.flush(w, dg)?;
        self.done_region(sink, start, pos);
        Ok(pos)
    }
}

/// Whitespace-separated tokens of an ASCII PLY body, read line by line into a reused buffer.
struct Tokens<R> {
    r: R,
    line: Vec<u8>,
    pos: usize,
    /// Line number (in the file) of the current line.
    line_no: u64,
    /// Bytes consumed so far (for progress).
    bytes: u64,
}

impl<R: BufRead> Tokens<R> {
    /// The next token, or `None` at the end of the file.
    fn next(&mut self, path: &Path) -> Result<Option<&[u8]>> {
        loop {
            let l = &self.line;
            while self.pos < l.len() && l[self.pos].is_ascii_whitespace() {
                self.pos += 1;
            }
            if self.pos < l.len() {
                let s = self.pos;
                while self.pos < l.len() && !l[self.pos].is_ascii_whitespace() {
                    self.pos += 1;
                }
                return Ok(Some(&self.line[s..self.pos]));
            }
            self.line_no += 1;
            self.pos = 0;
            if !read_line(&mut self.r, &mut self.line, path, self.line_no)? {
                return Ok(None);
            }
            self.bytes += self.line.len() as u64;
        }
    }
}

fn parse_f32(tok: &[u8], t: Scalar) -> Option<f32> {
    let s = std::str::from_utf8(tok).ok()?;
    match t {
        Scalar::F32 => s.parse::<f32>().ok(),
        Scalar::F64 => s.parse::<f64>().ok().map(|x| x as f32),
        _ => parse_int(tok).map(|x| x as f32),
    }
}

fn parse_int(tok: &[u8]) -> Option<i64> {
    let s = std::str::from_utf8(tok).ok()?;
    if let Ok(v) = s.parse::<i64>() {
        return Some(v);
    }
    // Some writers print integral values of integer properties with a decimal point.
    let f = s.parse::<f64>().ok()?;
    (f.fract() == 0.0 && f.abs() < 9.0e15).then_some(f as i64)
}

fn read_ascii<R: BufRead>(
    path: &Path,
    h: &Header,
    plan: &Plan,
    t: &mut Tokens<R>,
    w: &mut MeshWriter,
    dg: &mut Degenerate,
    sink: &mut Sink,
) -> Result<()> {
    let eof = |t: &Tokens<R>, e: &Element, r: u64| {
        Error::parse_line(
            path,
            t.line_no,
            format!("file ends inside '{}' record {r} of {}", e.name, e.count),
        )
    };
    let bad = |t: &Tokens<R>, e: &Element, r: u64, p: &str, tok: &[u8]| {
        Error::parse_line(
            path,
            t.line_no,
            format!(
                "'{}' record {r}: '{}' is not a valid value for property '{p}'",
                e.name,
                String::from_utf8_lossy(tok)
            ),
        )
    };
    for (ei, e) in h.elements.iter().enumerate() {
        let is_vertex = ei == plan.vertex;
        let face_list = plan.face.filter(|f| f.0 == ei).map(|f| f.1);
        let mut vb = is_vertex.then(|| VertexBuf::new(plan, e.count));
        let mut ev = vec![0f32; plan.extra_components()];
        let mut fb = face_list.map(|_| FaceBuf::new(e.count));
        for r in 0..e.count {
            let mut v = [[0f32; 3]; 3];
            for (pi, p) in e.props.iter().enumerate() {
                match p.kind {
                    Kind::Scalar(s) => {
                        let Some(tok) = t.next(path)? else {
                            return Err(eof(t, e, r));
                        };
                        if is_vertex {
                            let slot = plan.slots.get(pi).copied().unwrap_or(Slot::Skip);
                            if slot != Slot::Skip {
                                let Some(x) = parse_f32(tok, s) else {
                                    let tok = tok.to_vec();
                                    return Err(bad(t, e, r, &p.name, &tok));
                                };
                                match slot {
                                    Slot::Pos(k) => v[0][k] = x,
                                    Slot::Normal(k) => v[1][k] = x,
                                    Slot::Uv(k) => v[2][k] = x,
                                    Slot::Extra(j) => ev[j] = x,
                                    Slot::Skip => {}
                                }
                            }
                        }
                    }
                    Kind::List { .. } => {
                        let Some(tok) = t.next(path)? else {
                            return Err(eof(t, e, r));
                        };
                        let n = match parse_int(tok).map(u64::try_from) {
                            Some(Ok(n)) => n,
                            _ => {
                                let tok = tok.to_vec();
                                return Err(bad(t, e, r, &p.name, &tok));
                            }
                        };
                        let triangulate = face_list == Some(pi);
                        if triangulate && n < 3 {
                            w.count_degenerate(1);
                        }
                        let mut fan = Fan {
                            first: 0,
                            prev: 0,
                            corners: 0,
                        };
                        for _ in 0..n {
                            let Some(tok) = t.next(path)? else {
                                return Err(eof(t, e, r));
                            };
                            if triangulate && n >= 3 {
                                let Some(x) = parse_int(tok) else {
                                    let tok = tok.to_vec();
                                    return Err(bad(t, e, r, &p.name, &tok));
                                };
                                let x = index(x, r, w)?;
                                if let Some(fb) = fb.as_mut() {
                                    fan.add(x, &mut fb.tris);
                                }
                            }
                        }
                    }
                }
            }
            if let Some(vb) = vb.as_mut() {
                vb.push(v[0], v[1], [v[2][0], v[2][1]], &ev);
                if vb.pos.len() == CHUNK_ELEMENTS {
                    vb.flush(w, dg)?;
                    sink.progress(t.bytes);
                }
            }
            if let Some(fb) = fb.as_mut() {
                if fb.tris.len() >= CHUNK_ELEMENTS {
                    fb.flush(w, dg)?;
                    sink.progress(t.bytes);
                }
            }
        }
        if let Some(vb) = vb.as_mut() {
            vb.flush(w, dg)?;
            dg.vertices_done(None)?;
        }
        if let Some(fb) = fb.as_mut() {
            fb.flush(w, dg)?;
        }
    }
    sink.progress(t.bytes);
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use std::path::{Path, PathBuf};

    use crate::export::ExportOptions;
    use crate::ingest::{ImportOptions, ImportReport};
    use crate::store::Store;

    /// A test mesh as read back from a store: per mesh, its name and its triangles as corner triples of
    /// (position, normal, uv) bit patterns (absent streams read as empty).
    pub(crate) type Corner = ([u32; 3], Option<[u32; 3]>, Option<[u32; 2]>);
    pub(crate) type Meshes = Vec<(String, Vec<[Corner; 3]>)>;

    pub(crate) fn read_store(dir: &Path) -> Meshes {
        let s = Store::open(dir).unwrap();
        let g = s.generation(None).unwrap();
        let mut out = Vec::new();
        for e in &g.meshes {
            if e.geometry.is_none() {
                continue;
            }
            let r = s.mesh_reader(e).unwrap();
            let p = r.positions().unwrap();
            let n = r.normals().unwrap();
            let t = r.uvs().unwrap();
            let c = |i: u32| -> Corner {
                let i = i as usize;
                (
                    p[i].map(f32::to_bits),
                    n.get(i).map(|x| x.map(f32::to_bits)),
                    t.get(i).map(|x| x.map(f32::to_bits)),
                )
            };
            let tris = r
                .triangles()
                .unwrap()
                .iter()
                .map(|t| [c(t[0]), c(t[1]), c(t[2])])
                .collect();
            out.push((s.scene().meshes[e.mesh as usize].name.clone(), tris));
        }
        out
    }

    /// Import `src` into a fresh store under `dir`; returns the store path and the report.
    pub(crate) fn import(src: &Path, dir: &Path) -> crate::Result<(PathBuf, ImportReport)> {
        let store = dir.join(format!("store-{}", src.file_name().unwrap().to_string_lossy()));
        let opts = ImportOptions {
            force: true,
            ..Default::default()
        };
        let r = crate::ingest::import(src, &store, &opts)?;
        Ok((store, r))
    }

    pub(crate) fn export(store: &Path, out: &Path) -> crate::export::ExportReport {
        crate::export::export(&Store::open(store).unwrap(), out, &ExportOptions::default()).unwrap()
    }

    fn write(dir: &Path, name: &str, data: &[u8]) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, data).unwrap();
        p
    }

    /// Positions of the triangles of mesh `m`, as floats.
    fn tri_positions(m: &Meshes, k: usize) -> Vec<[[f32; 3]; 3]> {
        m[k].1.iter().map(|t| t.map(|c| c.0.map(f32::from_bits))).collect()
    }

    const ASCII: &str = "ply\r\nformat ascii 1.0\ncomment a quad, a triangle, a two-corner face\n\
element vertex 5\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\n\
property list uchar int junk\nproperty float nx\nproperty float ny\nproperty float nz\n\
property float s\nproperty float t\n\
element edge 2\nproperty int vertex1\nproperty int vertex2\n\
element face 3\nproperty uchar flags\nproperty list uchar int vertex_indices\nproperty list uchar float texcoord\n\
end_header\n\
0 0 0 255 2 7 8 0 0 1 0 0\n\
1 0 0 255 0 0 0 1 1 0\n\
1 1 0 255 1 9 0 0 2 1 1\n\
0 1 0.5 0 0 0 0 1 0 1\n\
2 2 2 0 0 0 0 1 0.5 0.5\n\
0 1\n1 2\n\
0 4 0 1 2 3 0\n\
1 3 1 4 2 2 0.5 0.5\n\
0 2 0 1 0\n";

    fn check_basic(m: &Meshes, r: &ImportReport) {
        assert_eq!(m.len(), 1);
        assert_eq!(
            tri_positions(m, 0),
            vec![
                [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]],
                [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.5]],
                [[1.0, 0.0, 0.0], [2.0, 2.0, 2.0], [1.0, 1.0, 0.0]],
            ]
        );
        let c = m[0].1[0][2];
        assert_eq!(c.1, Some([0.0f32, 0.0, 1.0].map(f32::to_bits)));
        assert_eq!(c.2, Some([1.0f32, 1.0].map(f32::to_bits)));
        assert_eq!(r.vertices, 5);
        assert_eq!(r.triangles, 3);
        assert_eq!(r.degenerate_triangles, 1);
    }

    /// Binary form of [`ASCII`] (positions as `ptype`).
    fn binary(be: bool, double: bool) -> Vec<u8> {
        let ptype = if double { "double" } else { "float" };
        let enc = if be {
            "binary_big_endian"
        } else {
            "binary_little_endian"
        };
        let mut b = format!(
            "ply\nformat {enc} 1.0\nelement vertex 5\nproperty {ptype} x\nproperty {ptype} y\nproperty {ptype} z\n\
property uchar red\nproperty list uchar int junk\nproperty float nx\nproperty float ny\nproperty float nz\n\
property float s\nproperty float t\nelement edge 2\nproperty int vertex1\nproperty int vertex2\n\
element face 3\nproperty uchar flags\nproperty list uchar int vertex_indices\nproperty list uchar float texcoord\n\
end_header\n"
        )
        .into_bytes();
        let f = |b: &mut Vec<u8>, x: f32| b.extend(if be { x.to_be_bytes() } else { x.to_le_bytes() });
        let d = |b: &mut Vec<u8>, x: f64| b.extend(if be { x.to_be_bytes() } else { x.to_le_bytes() });
        let i = |b: &mut Vec<u8>, x: i32| b.extend(if be { x.to_be_bytes() } else { x.to_le_bytes() });
        let verts: [([f32; 3], &[i32], [f32; 5]); 5] = [
            ([0.0, 0.0, 0.0], &[7, 8], [0.0, 0.0, 1.0, 0.0, 0.0]),
            ([1.0, 0.0, 0.0], &[], [0.0, 0.0, 1.0, 1.0, 0.0]),
            ([1.0, 1.0, 0.0], &[9], [0.0, 0.0, 2.0, 1.0, 1.0]),
            ([0.0, 1.0, 0.5], &[], [0.0, 0.0, 1.0, 0.0, 1.0]),
            ([2.0, 2.0, 2.0], &[], [0.0, 0.0, 1.0, 0.5, 0.5]),
        ];
        for (p, junk, rest) in verts {
            for x in p {
                if double {
                    d(&mut b, x as f64)
                } else {
                    f(&mut b, x)
                }
            }
            b.push(255);
            b.push(junk.len() as u8);
            for &j in junk {
                i(&mut b, j);
            }
            for x in rest {
                f(&mut b, x);
            }
        }
        for e in [[0, 1], [1, 2]] {
            i(&mut b, e[0]);
            i(&mut b, e[1]);
        }
        let faces: [(&[i32], &[f32]); 3] = [(&[0, 1, 2, 3], &[]), (&[1, 4, 2], &[0.5, 0.5]), (&[0, 1], &[])];
        for (idx, tc) in faces {
            b.push(0);
            b.push(idx.len() as u8);
            for &x in idx {
                i(&mut b, x);
            }
            b.push(tc.len() as u8);
            for &x in tc {
                f(&mut b, x);
            }
        }
        b
    }

    #[test]
    fn ascii_with_extra_properties_elements_and_a_quad() {
        let dir = tempfile::tempdir().unwrap();
        let src = write(dir.path(), "quad.ply", ASCII.as_bytes());
        let (store, r) = import(&src, dir.path()).unwrap();
        let m = read_store(&store);
        assert_eq!(m[0].0, "quad");
        check_basic(&m, &r);
    }

    use crate::store::Component;

    /// The extra attributes of the one mesh of `store`: name, component, components, raw bytes.
    fn extras(store: &Path) -> Vec<(String, Component, u8, Vec<u8>)> {
        let s = crate::store::Store::open(store).unwrap();
        let r = s.mesh_reader(&s.generation(Some(0)).unwrap().meshes[0]).unwrap();
        let attrs = r.meta().attributes.clone();
        attrs
            .iter()
            .enumerate()
            .map(|(k, a)| {
                let mut raw = Vec::new();
                r.for_each_attribute_chunk(k, |_, c| {
                    raw.extend_from_slice(c);
                    Ok(())
                })
                .unwrap();
                (a.name.clone(), a.component, a.components, raw)
            })
            .collect()
    }

    #[test]
    fn vertex_colours_and_custom_properties_are_kept_in_every_encoding() {
        let dir = tempfile::tempdir().unwrap();
        let text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
property uchar red\nproperty uchar green\nproperty uchar blue\nproperty float quality\nproperty int label\n\
element face 1\nproperty list uchar int vertex_indices\nend_header\n\
0 0 0 255 0 10 0.5 -3\n1 0 0 0 255 20 0.25 7\n0 1 0 1 2 3 1 100000\n3 0 1 2\n";
        let src = write(dir.path(), "c.ply", text.as_bytes());
        let (store, r) = import(&src, dir.path()).unwrap();
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
        let f = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let want = vec![
            (
                "COLOR_0".to_string(),
                Component::U8,
                3,
                vec![255, 0, 10, 0, 255, 20, 1, 2, 3],
            ),
            ("quality".to_string(), Component::F32, 1, f(&[0.5, 0.25, 1.0])),
            ("label".to_string(), Component::F32, 1, f(&[-3.0, 7.0, 100000.0])),
        ];
        assert_eq!(extras(&store), want);
        // The lone `red` of the sample files, in ASCII and in both binary byte orders, through both the
        // fixed-record and the variable-record paths.
        let red = vec![("red".to_string(), Component::U8, 1, vec![255, 255, 255, 0, 0])];
        let src = write(dir.path(), "quad.ply", ASCII.as_bytes());
        assert_eq!(extras(&import(&src, &dir.path().join("a")).unwrap().0), red);
        // The binary sample's reds are all 255.
        let red = vec![("red".to_string(), Component::U8, 1, vec![255; 5])];
        for be in [false, true] {
            let src = write(dir.path(), &format!("b{be}.ply"), &binary(be, false));
            assert_eq!(
                extras(&import(&src, &dir.path().join(format!("s{be}"))).unwrap().0),
                red
            );
        }
    }

    #[test]
    fn binary_le_be_and_double() {
        let dir = tempfile::tempdir().unwrap();
        for (be, double) in [(false, false), (true, false), (false, true), (true, true)] {
            let src = write(dir.path(), &format!("b{be}{double}.ply"), &binary(be, double));
            let (store, r) = import(&src, dir.path()).unwrap();
            check_basic(&read_store(&store), &r);
        }
    }

    #[test]
    fn integer_coordinates_and_short_index_types() {
        let dir = tempfile::tempdir().unwrap();
        let text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty int16 x\nproperty char y\n\
property uint z\nelement face 1\nproperty list uint8 uint16 vertex_index\nend_header\n\
-3 4 5\n1 -128 0\n0 0 4000000000\n3 2 1 0\n";
        let src = write(dir.path(), "ints.ply", text.as_bytes());
        let (store, _) = import(&src, dir.path()).unwrap();
        assert_eq!(
            tri_positions(&read_store(&store), 0),
            vec![[[0.0, 0.0, 4.0e9], [1.0, -128.0, 0.0], [-3.0, 4.0, 5.0]]]
        );
    }

    #[test]
    fn faces_before_vertices() {
        let dir = tempfile::tempdir().unwrap();
        let mut b = b"ply\nformat binary_little_endian 1.0\nelement face 1\nproperty list uchar uint vertex_indices\n\
element vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
            .to_vec();
        b.push(3);
        for i in [0u32, 1, 2] {
            b.extend(i.to_le_bytes());
        }
        for p in [[0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
            for x in p {
                b.extend(x.to_le_bytes());
            }
        }
        let src = write(dir.path(), "ff.ply", &b);
        let (store, _) = import(&src, dir.path()).unwrap();
        assert_eq!(
            tri_positions(&read_store(&store), 0),
            vec![[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]]
        );
    }

    #[test]
    fn tristrips_and_faces_without_indices_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let strips = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
property float z\nelement tristrips 1\nproperty list int int vertex_indices\nend_header\n\
0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
        let src = write(dir.path(), "strips.ply", strips.as_bytes());
        let e = import(&src, dir.path()).unwrap_err().to_string();
        assert!(e.contains("unsupported") && e.contains("tristrips"), "{e}");
        let noidx = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
property float z\nelement face 1\nproperty list uchar int corners\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
        let src = write(dir.path(), "noidx.ply", noidx.as_bytes());
        let e = import(&src, dir.path()).unwrap_err().to_string();
        assert!(e.contains("unsupported") && e.contains("vertex_indices"), "{e}");
    }

    #[test]
    fn bad_indices_fail_the_mesh_and_bad_syntax_names_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let head = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n";
        for (face, what) in [("3 0 -1 2\n", "-1"), ("3 0 1 3\n", "vertex 3")] {
            let src = write(dir.path(), "idx.ply", format!("{head}{face}").as_bytes());
            // The one mesh fails, so the scene has no geometry: an error that says why.
            let e = import(&src, dir.path()).unwrap_err().to_string();
            assert!(
                e.contains("no geometry") && e.contains("1 failed") && e.contains(what),
                "{e}"
            );
        }
        let src = write(dir.path(), "syn.ply", format!("{head}3 0 x 2\n").as_bytes());
        let e = import(&src, dir.path()).unwrap_err().to_string();
        assert!(e.contains("syn.ply:13") && e.contains("'x'"), "{e}");
        let src = write(
            dir.path(),
            "hdr.ply",
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty flot x\n",
        );
        let e = import(&src, dir.path()).unwrap_err().to_string();
        assert!(e.contains("hdr.ply:4") && e.contains("flot"), "{e}");
        let src = write(
            dir.path(),
            "big.ply",
            head.replace("vertex 3", "vertex 3000").as_bytes(),
        );
        let e = import(&src, dir.path()).unwrap_err().to_string();
        assert!(e.contains("3000 'vertex' records"), "{e}");
    }

    #[test]
    fn a_point_cloud_is_refused_as_a_scene_without_geometry() {
        let dir = tempfile::tempdir().unwrap();
        let text = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n\
property float z\nend_header\n0 0 0\n1 1 1\n";
        let src = write(dir.path(), "pts.ply", text.as_bytes());
        let e = import(&src, dir.path()).unwrap_err().to_string();
        assert!(e.contains("pts.ply") && e.contains("2 point"), "{e}");
    }

    #[test]
    fn every_prefix_and_flipped_byte_of_a_binary_file_is_handled() {
        let dir = tempfile::tempdir().unwrap();
        let good = binary(false, false);
        for n in 0..good.len() {
            let src = write(dir.path(), "cut.ply", &good[..n]);
            let r = import(&src, dir.path());
            assert!(r.is_err(), "prefix of {n} bytes accepted");
        }
        for i in 0..good.len() {
            for bit in [0x01u8, 0x80] {
                let mut b = good.clone();
                b[i] ^= bit;
                let src = write(dir.path(), "flip.ply", &b);
                if let Ok((store, _)) = import(&src, dir.path()) {
                    read_store(&store);
                }
            }
        }
        let ascii = ASCII.as_bytes();
        for n in 0..ascii.len() {
            let src = write(dir.path(), "cut.ply", &ascii[..n]);
            if let Ok((store, _)) = import(&src, dir.path()) {
                read_store(&store);
            }
        }
    }

    #[test]
    fn round_trip_through_the_ply_exporter_is_bit_exact() {
        let dir = tempfile::tempdir().unwrap();
        let src = write(dir.path(), "q.ply", &binary(false, false));
        let (store, _) = import(&src, dir.path()).unwrap();
        let a = read_store(&store);
        let out = dir.path().join("out.ply");
        let rep = export(&store, &out);
        assert_eq!((rep.meshes, rep.instances, rep.vertices, rep.triangles), (1, 1, 5, 3));
        let (store2, _) = import(&out, dir.path()).unwrap();
        let b = read_store(&store2);
        assert_eq!(a[0].1, b[0].1);
        // Exporting the re-import gives the same bytes.
        let out2 = dir.path().join("out2.ply");
        export(&store2, &out2);
        assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&out2).unwrap());
    }

    #[test]
    fn real_mesh_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let spot = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/obj-spot.obj");
        let (s0, _) = import(&spot, dir.path()).unwrap();
        let ply = dir.path().join("spot.ply");
        let rep = export(&s0, &ply);
        assert_eq!((rep.vertices, rep.triangles), (3225, 5856));
        let (s1, r1) = import(&ply, dir.path()).unwrap();
        assert_eq!(r1.triangles, 5856);
        let (a, b) = (read_store(&s0), read_store(&s1));
        assert_eq!(a[0].1, b[0].1);
        let ply2 = dir.path().join("spot2.ply");
        export(&s1, &ply2);
        let (s2, _) = import(&ply2, dir.path()).unwrap();
        assert_eq!(read_store(&s2)[0].1, b[0].1);
    }
}
