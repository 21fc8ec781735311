//! Bounds-checked, streaming reads of glTF accessors (glTF 2.0 spec, section 3.6.2 "Accessors": buffer views,
//! `byteStride`, component types, normalized integers, and 3.6.2.3 "Sparse Accessors").
//!
//! [`Accessor::open`] checks everything an accessor declares before one byte is read: the buffer view lies in
//! its buffer, `offset + stride * (count - 1) + element size` lies in the view (checked arithmetic), sparse
//! index and value arrays lie in theirs, and the type is one the caller accepts. A [`Cursor`] then decodes
//! up to [`PIECE`] elements at a time straight from the mapped bytes into a caller's buffer, applies sparse
//! substitutions as it goes (sparse indices must strictly increase, as the spec requires), and releases the
//! mapped pages it has read.

use std::path::Path;

use gltf::json;
use json::accessor::{ComponentType, Type};
use json::validation::Checked;

use super::source::Input;
use crate::error::{Error, Result};

/// Elements decoded per piece.
pub(super) const PIECE: usize = 1 << 16;

/// A component type: the store's (`store::Component`), which keeps the glTF component type of an extra
/// attribute as it was.
pub(super) use crate::store::Component as Comp;

fn comp_of(c: ComponentType) -> Comp {
    match c {
        ComponentType::I8 => Comp::I8,
        ComponentType::U8 => Comp::U8,
        ComponentType::I16 => Comp::I16,
        ComponentType::U16 => Comp::U16,
        ComponentType::U32 => Comp::U32,
        ComponentType::F32 => Comp::F32,
    }
}

/// glTF's name of a component type, for messages.
fn comp_name(c: Comp) -> &'static str {
    match c {
        Comp::I8 => "BYTE",
        Comp::U8 => "UNSIGNED_BYTE",
        Comp::I16 => "SHORT",
        Comp::U16 => "UNSIGNED_SHORT",
        Comp::U32 => "UNSIGNED_INT",
        Comp::F32 => "FLOAT",
    }
}

fn type_name(t: Type) -> &'static str {
    match t {
        Type::Scalar => "SCALAR",
        Type::Vec2 => "VEC2",
        Type::Vec3 => "VEC3",
        Type::Vec4 => "VEC4",
        Type::Mat2 => "MAT2",
        Type::Mat3 => "MAT3",
        Type::Mat4 => "MAT4",
    }
}

/// A layout a caller accepts: accessor type, component type, `normalized`.
pub(super) type Layout = (Type, Comp, bool);

/// POSITION and NORMAL: float VEC3.
pub(super) const VEC3_F32: &[Layout] = &[(Type::Vec3, Comp::F32, false)];
/// POSITION with KHR_mesh_quantization: float, or byte or short of either sign, normalized or not.
pub(super) const POSITION_QUANTIZED: &[Layout] = &[
    (Type::Vec3, Comp::F32, false),
    (Type::Vec3, Comp::I8, false),
    (Type::Vec3, Comp::I8, true),
    (Type::Vec3, Comp::U8, false),
    (Type::Vec3, Comp::U8, true),
    (Type::Vec3, Comp::I16, false),
    (Type::Vec3, Comp::I16, true),
    (Type::Vec3, Comp::U16, false),
    (Type::Vec3, Comp::U16, true),
];
/// NORMAL with KHR_mesh_quantization: float, or normalized signed byte or short.
pub(super) const NORMAL_QUANTIZED: &[Layout] = &[
    (Type::Vec3, Comp::F32, false),
    (Type::Vec3, Comp::I8, true),
    (Type::Vec3, Comp::I16, true),
];
/// TEXCOORD_n with KHR_mesh_quantization: float, or byte or short of either sign, normalized or not.
pub(super) const UV_QUANTIZED: &[Layout] = &[
    (Type::Vec2, Comp::F32, false),
    (Type::Vec2, Comp::I8, false),
    (Type::Vec2, Comp::I8, true),
    (Type::Vec2, Comp::U8, false),
    (Type::Vec2, Comp::U8, true),
    (Type::Vec2, Comp::I16, false),
    (Type::Vec2, Comp::I16, true),
    (Type::Vec2, Comp::U16, false),
    (Type::Vec2, Comp::U16, true),
];
/// TEXCOORD_n: float VEC2, or normalized unsigned byte or short.
pub(super) const UV: &[Layout] = &[
    (Type::Vec2, Comp::F32, false),
    (Type::Vec2, Comp::U8, true),
    (Type::Vec2, Comp::U16, true),
];
/// Indices: unsigned byte, short or int scalars.
pub(super) const INDEX: &[Layout] = &[
    (Type::Scalar, Comp::U8, false),
    (Type::Scalar, Comp::U16, false),
    (Type::Scalar, Comp::U32, false),
];

/// Bytes of one element run: where element 0 starts and the distance between elements.
struct Strided<'a> {
    bytes: &'a [u8],
    stride: usize,
    /// The buffer holding `bytes`, and the offset of `bytes[0]` in it (to release pages).
    buffer: usize,
    offset: usize,
}

struct Sparse<'a> {
    count: usize,
    index_comp: Comp,
    indices: &'a [u8],
    values: &'a [u8],
}

/// An accessor whose every byte range has been checked.
pub(super) struct Accessor<'a> {
    path: &'a Path,
    /// Index and use, for messages: "accessor 4 (NORMAL of mesh 'x' primitive 0)".
    what: String,
    count: usize,
    comp: Comp,
    /// `normalized` (integer components only).
    norm: bool,
    elem: usize,
    /// `None`: every element is zero (before sparse substitution).
    data: Option<Strided<'a>>,
    sparse: Option<Sparse<'a>>,
}

/// The bytes of buffer view `v`, the buffer they are in, their offset in it, and the view's stride.
pub(super) fn view<'a>(
    path: &Path,
    root: &json::Root,
    input: &'a Input,
    v: usize,
    from: &str,
) -> Result<(&'a [u8], usize, usize, Option<usize>)> {
    let view = root.buffer_views.get(v).ok_or_else(|| {
        Error::parse(
            path,
            None,
            format!(
                "{from} refers to buffer view {v}, but the file has {}",
                root.buffer_views.len()
            ),
        )
    })?;
    if let Some(d) = input.decoded_view(v) {
        // Decoded from EXT_meshopt_compression: the buffer is exactly the view.
        let bytes = input.buffer(d).unwrap_or_default();
        return Ok((bytes, d, 0, view.byte_stride.map(|s| s.0)));
    }
    let b = view.buffer.value();
    let buf = input.buffer(b).ok_or_else(|| {
        Error::parse(
            path,
            None,
            format!(
                "buffer view {v} refers to buffer {b}, but the file has {}",
                root.buffers.len()
            ),
        )
    })?;
    let off = view.byte_offset.map_or(0, |o| o.0);
    let len = view.byte_length.0;
    let range = off
        .checked_add(len)
        .filter(|&end| end <= buf.len() as u64)
        .and_then(|end| Some(usize::try_from(off).ok()?..usize::try_from(end).ok()?));
    let bytes = range.and_then(|r| buf.get(r)).ok_or_else(|| {
        Error::parse(
            path,
            None,
            format!(
                "buffer view {v} (byteOffset {off}, byteLength {len}) does not fit in buffer {b} ({} bytes)",
                buf.len()
            ),
        )
    })?;
    Ok((bytes, b, off as usize, view.byte_stride.map(|s| s.0)))
}

/// `offset + stride * (count - 1) + elem`, the bytes `count` elements need; `None` on overflow.
fn span(offset: u64, stride: u64, count: u64, elem: u64) -> Option<u64> {
    if count == 0 {
        return Some(offset);
    }
    stride.checked_mul(count - 1)?.checked_add(elem)?.checked_add(offset)
}

impl<'a> Accessor<'a> {
    /// An error for a read outside the ranges checked when the accessor was opened (a bug, not bad input).
    fn internal(&self) -> Error {
        Error::parse(self.path, None, format!("{}: read past its checked range", self.what))
    }

    /// An accessor over a whole decoded buffer of `count` tightly packed elements of `components`
    /// components of type `comp` (a KHR_draco_mesh_compression primitive's arrays).
    pub(super) fn decoded(
        path: &'a Path,
        input: &'a Input,
        what: String,
        (buffer, count): (usize, usize),
        comp: Comp,
        components: usize,
    ) -> Accessor<'a> {
        let bytes = input.buffer(buffer).unwrap_or_default();
        let elem = components * comp.size();
        Accessor {
            path,
            what,
            count: count.min(bytes.len() / elem.max(1)),
            comp,
            norm: false,
            elem,
            data: Some(Strided {
                bytes,
                stride: elem,
                buffer,
                offset: 0,
            }),
            sparse: None,
        }
    }

    /// Open accessor `index`, used as `what`, accepting only the `allowed` layouts (`expect` names them).
    pub(super) fn open(
        path: &'a Path,
        root: &json::Root,
        input: &'a Input,
        index: usize,
        what: &str,
        allowed: &[Layout],
        expect: &str,
    ) -> Result<Accessor<'a>> {
        let a = root.accessors.get(index).ok_or_else(|| {
            Error::parse(
                path,
                None,
                format!(
                    "{what} refers to accessor {index}, but the file has {}",
                    root.accessors.len()
                ),
            )
        })?;
        let what = format!("accessor {index} ({what})");
        let bad = |msg: String| Error::parse(path, None, format!("{what}: {msg}"));
        let (Checked::Valid(ty), Checked::Valid(ct)) = (&a.type_, &a.component_type) else {
            return Err(bad("unknown type or componentType".into()));
        };
        let comp = comp_of(ct.0);
        let any = allowed.is_empty();
        if !any
            && !allowed
                .iter()
                .any(|&(t, c, n)| t == *ty && c == comp && n == a.normalized)
        {
            return Err(bad(format!(
                "is {} {}{}, expected {expect}",
                type_name(*ty),
                if a.normalized { "normalized " } else { "" },
                comp_name(comp)
            )));
        }
        let elem = ty.multiplicity() * comp.size();
        let count = usize::try_from(a.count.0).map_err(|_| bad(format!("count {} is too large", a.count.0)))?;
        let data = match a.buffer_view {
            // Zeros of any declared count: bounded by the input, so that a few bytes of JSON cannot make
            // an import write without end.
            None if (count as u64).saturating_mul(elem as u64)
                > input.progress_total().saturating_mul(64).saturating_add(1 << 20) =>
            {
                return Err(bad(format!(
                    "{count} elements of {elem} bytes without a buffer view, more than 64 times the input's {} \
                     bytes",
                    input.progress_total()
                )));
            }
            None => None,
            Some(v) => {
                let (bytes, buffer, view_off, stride) = view(path, root, input, v.value(), &what)?;
                let stride = stride.unwrap_or(elem);
                if stride < elem {
                    return Err(bad(format!(
                        "byteStride {stride} of buffer view {} is less than the element size {elem}",
                        v.value()
                    )));
                }
                let off = a.byte_offset.map_or(0, |o| o.0);
                let need = span(off, stride as u64, count as u64, elem as u64);
                if need.is_none_or(|n| n > bytes.len() as u64) {
                    return Err(bad(format!(
                        "{count} elements of {elem} bytes at stride {stride} from byteOffset {off} do not fit in \
                         buffer view {} ({} bytes)",
                        v.value(),
                        bytes.len()
                    )));
                }
                let off = off as usize;
                Some(Strided {
                    bytes: bytes.get(off..).unwrap_or_default(),
                    stride,
                    buffer,
                    offset: view_off + off,
                })
            }
        };
        let sparse = match &a.sparse {
            None => None,
            Some(s) => {
                let n = s.count.0;
                if n > count as u64 {
                    return Err(bad(format!("sparse count {n} exceeds the accessor's count {count}")));
                }
                let index_comp = match s.indices.component_type {
                    Checked::Valid(c) => comp_of(c.0),
                    Checked::Invalid => return Err(bad("unknown sparse indices componentType".into())),
                };
                if !matches!(index_comp, Comp::U8 | Comp::U16 | Comp::U32) {
                    return Err(bad(format!("sparse indices are {}", comp_name(index_comp))));
                }
                let part = |v: usize, off: u64, size: usize, label: &str| -> Result<&'a [u8]> {
                    let (bytes, ..) = view(path, root, input, v, &what)?;
                    let len = (size as u64).checked_mul(n);
                    let range = len
                        .and_then(|l| l.checked_add(off))
                        .filter(|&end| end <= bytes.len() as u64)
                        .map(|end| off as usize..end as usize);
                    range.and_then(|r| bytes.get(r)).ok_or_else(|| {
                        bad(format!(
                            "{n} sparse {label} of {size} bytes from byteOffset {off} do not fit in buffer view {v} \
                             ({} bytes)",
                            bytes.len()
                        ))
                    })
                };
                Some(Sparse {
                    count: n as usize,
                    index_comp,
                    indices: part(
                        s.indices.buffer_view.value(),
                        s.indices.byte_offset.0,
                        index_comp.size(),
                        "indices",
                    )?,
                    values: part(s.values.buffer_view.value(), s.values.byte_offset.0, elem, "values")?,
                })
            }
        };
        Ok(Accessor {
            path,
            what,
            count,
            comp,
            norm: a.normalized,
            elem,
            data,
            sparse,
        })
    }

    /// Number of elements.
    pub(super) fn count(&self) -> usize {
        self.count
    }

    /// Component type, `normalized`, and bytes per element.
    pub(super) fn format(&self) -> (Comp, bool, usize) {
        (self.comp, self.norm, self.elem)
    }

    /// The description used in messages.
    pub(super) fn what(&self) -> &str {
        &self.what
    }

    /// Element `i` with its sparse substitution, or zero past the end: random access, for the few
    /// elements a check needs (a triangle's positions). The sparse entries are found by binary search;
    /// that they strictly increase is checked where the accessor is streamed ([`Cursor::next`]).
    #[inline]
    pub(super) fn get<T: Element>(&self, i: usize) -> T {
        match (&self.sparse, &self.data) {
            (None, Some(d)) if i < self.count => match d.bytes.get(i * d.stride..) {
                Some(b) => T::decode(self.comp, self.norm, b),
                None => T::ZERO,
            },
            (None, _) => T::ZERO,
            (Some(_), _) => self.get_sparse(i),
        }
    }

    fn get_sparse<T: Element>(&self, i: usize) -> T {
        if let Some(s) = &self.sparse {
            let isize = s.index_comp.size();
            let index_at = |k: usize| {
                s.indices
                    .get(k * isize..)
                    .map(|b| u32::decode(s.index_comp, false, b) as usize)
            };
            let (mut lo, mut hi) = (0, s.count);
            while lo < hi {
                let mid = lo + (hi - lo) / 2;
                match index_at(mid) {
                    Some(x) if x < i => lo = mid + 1,
                    Some(x) if x == i => {
                        let v = mid.checked_mul(self.elem).and_then(|at| s.values.get(at..));
                        return v.map_or(T::ZERO, |v| T::decode(self.comp, self.norm, v));
                    }
                    _ => hi = mid,
                }
            }
        }
        match &self.data {
            Some(d) if i < self.count => {
                let b = i.checked_mul(d.stride).and_then(|at| d.bytes.get(at..));
                b.map_or(T::ZERO, |b| T::decode(self.comp, self.norm, b))
            }
            _ => T::ZERO,
        }
    }

    /// Drop the pages of elements `first..=last` from the resident set, after [`Self::get`] read them
    /// again.
    pub(super) fn drop_elements(&self, input: &Input, first: usize, last: usize) {
        if let Some(d) = &self.data {
            let (Some(a), Some(z)) = (
                first.checked_mul(d.stride),
                last.checked_mul(d.stride).and_then(|z| z.checked_add(self.elem)),
            ) else {
                return;
            };
            input.drop_pages(d.buffer, d.offset + a..d.offset + z);
        }
    }

    /// A cursor at element 0.
    pub(super) fn cursor(&self) -> Cursor<'_, 'a> {
        Cursor {
            acc: self,
            next: 0,
            sparse_next: 0,
            last_sparse: None,
        }
    }
}

/// A value decoded from one accessor element.
pub(super) trait Element: bytemuck::Pod {
    /// The value of an element that has no buffer view: zero.
    const ZERO: Self;
    /// The component type whose tightly packed little-endian bytes are this type's memory layout, so a
    /// piece can be copied instead of decoded.
    const NATIVE: Comp;
    /// Decode from `b`, which holds at least one element of component type `c` (checked at open),
    /// `normalized` or not.
    fn decode(c: Comp, normalized: bool, b: &[u8]) -> Self;
}

fn bytes2(b: &[u8], at: usize) -> [u8; 2] {
    b.get(at..at + 2).and_then(|s| s.try_into().ok()).unwrap_or_default()
}

fn bytes4(b: &[u8], at: usize) -> [u8; 4] {
    b.get(at..at + 4).and_then(|s| s.try_into().ok()).unwrap_or_default()
}

#[inline]
fn decode_floats<const N: usize>(c: Comp, normalized: bool, b: &[u8]) -> [f32; N] {
    // Normalized integer components convert as the spec's table of normalized integers says: c / 255,
    // c / 65535, max(c / 127, -1), max(c / 32767, -1); plain ones (KHR_mesh_quantization) are their value.
    // A plain loop rather than `array::from_fn`, which is not always inlined into the per-element paths.
    let mut out = [0.0; N];
    let scale = |max: f32| if normalized { 1.0 / max } else { 1.0 };
    let signed = |x: f32, max: f32| if normalized { (x / max).max(-1.0) } else { x };
    for (k, x) in out.iter_mut().enumerate() {
        *x = match c {
            Comp::F32 => f32::from_le_bytes(bytes4(b, 4 * k)),
            Comp::U8 => b.get(k).map_or(0.0, |&v| v as f32 * scale(255.0)),
            Comp::U16 => u16::from_le_bytes(bytes2(b, 2 * k)) as f32 * scale(65535.0),
            Comp::I8 => b.get(k).map_or(0.0, |&v| signed(v as i8 as f32, 127.0)),
            Comp::I16 => signed(i16::from_le_bytes(bytes2(b, 2 * k)) as f32, 32767.0),
            Comp::U32 => u32::from_le_bytes(bytes4(b, 4 * k)) as f32,
        };
    }
    out
}

macro_rules! float_element {
    ($n:literal) => {
        impl Element for [f32; $n] {
            const ZERO: Self = [0.0; $n];
            const NATIVE: Comp = Comp::F32;
            #[inline]
            fn decode(c: Comp, normalized: bool, b: &[u8]) -> Self {
                decode_floats(c, normalized, b)
            }
        }
    };
}
float_element!(2);
float_element!(3);

impl Element for u32 {
    const ZERO: Self = 0;
    const NATIVE: Comp = Comp::U32;
    #[inline]
    fn decode(c: Comp, _normalized: bool, b: &[u8]) -> Self {
        match c {
            Comp::U8 | Comp::I8 => b.first().map_or(0, |&v| v as u32),
            Comp::U16 | Comp::I16 => u16::from_le_bytes(bytes2(b, 0)) as u32,
            Comp::U32 | Comp::F32 => u32::from_le_bytes(bytes4(b, 0)),
        }
    }
}

/// Any layout: for accessors kept as they are (extra vertex attributes, skins, animations).
pub(super) const ANY: &[Layout] = &[];

/// Reads an accessor front to back in pieces.
pub(super) struct Cursor<'c, 'a> {
    acc: &'c Accessor<'a>,
    next: usize,
    sparse_next: usize,
    last_sparse: Option<usize>,
}

impl Cursor<'_, '_> {
    /// Hand the source bytes of the next `n` elements to `f` as `Some((bytes, stride))`, or `None` for an
    /// accessor without a buffer view (zeros), then release them from the input.
    fn read_piece(&self, input: &Input, n: usize, f: impl FnOnce(Option<(&[u8], usize)>) -> Result<()>) -> Result<()> {
        let acc = self.acc;
        let Some(d) = &acc.data else { return f(None) };
        let start = self.next * d.stride;
        let len = (n - 1) * d.stride + acc.elem;
        let piece = d.bytes.get(start..start + len).ok_or_else(|| self.acc.internal())?;
        f(Some((piece, d.stride)))?;
        input.release(d.buffer, d.offset + start..d.offset + start + len);
        Ok(())
    }

    /// Copy the next piece of at most [`PIECE`] elements into `out` (cleared first) as raw tightly packed
    /// little-endian elements, sparse substitutions applied. Returns the number of elements copied.
    pub(super) fn next_raw(&mut self, input: &Input, out: &mut Vec<u8>) -> Result<usize> {
        let acc = self.acc;
        out.clear();
        let n = PIECE.min(acc.count - self.next);
        if n == 0 {
            return Ok(0);
        }
        self.read_piece(input, n, |piece| {
            match piece {
                None => out.resize(n * acc.elem, 0),
                Some((piece, stride)) if stride == acc.elem => out.extend_from_slice(piece),
                Some((piece, stride)) => {
                    for e in piece.chunks(stride) {
                        out.extend_from_slice(e.get(..acc.elem).ok_or_else(|| self.acc.internal())?);
                    }
                }
            }
            Ok(())
        })?;
        let end = self.next + n;
        let elem = acc.elem;
        self.substitute(end, |o, value| out[o * elem..(o + 1) * elem].copy_from_slice(value))?;
        self.next = end;
        Ok(n)
    }

    /// Apply the sparse substitutions of the elements from `self.next` to `end` (the piece just read):
    /// `put(offset in the piece, value bytes)` for each, checking that the indices strictly increase and
    /// that none is past the accessor's end.
    fn substitute(&mut self, end: usize, mut put: impl FnMut(usize, &[u8])) -> Result<()> {
        let acc = self.acc;
        let Some(s) = &acc.sparse else { return Ok(()) };
        let internal = || acc.internal();
        let isize = s.index_comp.size();
        while self.sparse_next < s.count {
            let k = self.sparse_next;
            let at = s.indices.get(k * isize..).ok_or_else(internal)?;
            let idx = u32::decode(s.index_comp, false, at) as usize;
            if self.last_sparse.is_some_and(|l| idx <= l) {
                return Err(Error::parse(
                    acc.path,
                    None,
                    format!(
                        "{}: sparse indices do not strictly increase (entry {k} is {idx})",
                        acc.what
                    ),
                ));
            }
            if idx >= end {
                break;
            }
            let value = s
                .values
                .get(k * acc.elem..k * acc.elem + acc.elem)
                .ok_or_else(internal)?;
            if let Some(o) = idx.checked_sub(self.next) {
                put(o, value);
            }
            self.last_sparse = Some(idx);
            self.sparse_next += 1;
        }
        if end == acc.count && self.sparse_next < s.count {
            return Err(Error::parse(
                acc.path,
                None,
                format!(
                    "{}: sparse entry {} names element past the accessor's {} elements",
                    acc.what, self.sparse_next, acc.count
                ),
            ));
        }
        Ok(())
    }

    /// Decode the next piece of at most [`PIECE`] elements into `out` (cleared first). Returns the number of
    /// elements decoded: 0 once the accessor is exhausted.
    pub(super) fn next<T: Element>(&mut self, input: &Input, out: &mut Vec<T>) -> Result<usize> {
        let acc = self.acc;
        out.clear();
        let n = PIECE.min(acc.count - self.next);
        if n == 0 {
            return Ok(0);
        }
        self.read_piece(input, n, |piece| {
            let Some((piece, stride)) = piece else {
                out.resize(n, T::ZERO);
                return Ok(());
            };
            let native = cfg!(target_endian = "little") && stride == acc.elem && acc.comp == T::NATIVE;
            // A tightly packed, aligned run of the native type is copied as it is.
            match native.then(|| bytemuck::try_cast_slice::<u8, T>(piece).ok()).flatten() {
                Some(same) => out.extend_from_slice(same),
                None => out.extend(piece.chunks(stride).map(|e| T::decode(acc.comp, acc.norm, e))),
            }
            Ok(())
        })?;
        let end = self.next + n;
        let (comp, norm) = (acc.comp, acc.norm);
        self.substitute(end, |o, value| {
            if let Some(slot) = out.get_mut(o) {
                *slot = T::decode(comp, norm, value);
            }
        })?;
        self.next = end;
        Ok(n)
    }
}
