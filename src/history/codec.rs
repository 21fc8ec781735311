//! History files (normative spec: `format/history.md`).
//!
//! One byte stream holds the pairs as zigzag LEB128 varints, two per pair:
//! `zigzag(removed[i] - removed[i-1])` (with `removed[-1] = 0`) and `zigzag(kept[i] - removed[i])`.
//! Kept vertices are mesh neighbours of the removed ones and usually close in id, so the second number
//! is small; the stream then goes through the container's per-chunk zstd. Decoding streams chunk by
//! chunk, rejects overlong varints and ids outside the mesh, and validates the whole history
//! ([`History::validate`]) before returning it, so a damaged file is an error and never a panic.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::History;
use crate::error::{Error, Result};
use crate::store::{meta, ContainerReader, ContainerWriter, FileKind, Finished, Located};

/// Stream id of the encoded pairs.
pub const STREAM_PAIRS: u32 = 0;

/// Longest varint of a value below 2^35 (the zigzag of a difference of two u32 fits in 33 bits).
const MAX_VARINT: u32 = 5;

/// Metadata of a history file.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct HistoryMeta {
    /// Vertices of the original mesh; every id in the file is below it.
    pub original_vertex_count: u64,
    /// Vertices of the proxy: `original_vertex_count - collapse_count`.
    pub proxy_vertex_count: u64,
    /// Number of `(removed, kept)` pairs.
    pub collapse_count: u64,
}

fn zigzag(d: i64) -> u64 {
    ((d << 1) ^ (d >> 63)) as u64
}

fn unzigzag(z: u64) -> i64 {
    ((z >> 1) as i64) ^ -((z & 1) as i64)
}

fn put_varint(out: &mut Vec<u8>, mut x: u64) {
    while x >= 0x80 {
        out.push((x as u8) | 0x80);
        x >>= 7;
    }
    out.push(x as u8);
}

/// The encoded pair stream of a history.
pub fn encode_pairs(h: &History) -> Vec<u8> {
    let mut out = Vec::with_capacity(h.len() * 5);
    let mut prev = 0i64;
    for (r, k) in h.pairs() {
        put_varint(&mut out, zigzag(r as i64 - prev));
        put_varint(&mut out, zigzag(k as i64 - r as i64));
        prev = r as i64;
    }
    out
}

/// A streaming decoder: bytes in, pairs out, any split of the stream into pieces.
struct Decoder {
    vertex_count: u64,
    acc: u64,
    shift: u32,
    have_removed: Option<u32>,
    prev: i64,
    removed: Vec<u32>,
    kept: Vec<u32>,
    limit: u64,
    /// Pairs taken out of `removed` and `kept` by a streaming reader.
    drained: u64,
}

impl Decoder {
    fn new(vertex_count: u64, pairs: u64) -> Decoder {
        // Reserve no more than the file can describe, whatever its metadata claims.
        let cap = pairs.min(1 << 20) as usize;
        Decoder {
            vertex_count,
            acc: 0,
            shift: 0,
            have_removed: None,
            prev: 0,
            removed: Vec::with_capacity(cap),
            kept: Vec::with_capacity(cap),
            limit: pairs,
            drained: 0,
        }
    }

    fn feed(&mut self, bytes: &[u8]) -> Result<(), String> {
        for &b in bytes {
            self.acc |= ((b & 0x7f) as u64) << (7 * self.shift);
            self.shift += 1;
            if b & 0x80 != 0 {
                if self.shift >= MAX_VARINT {
                    return Err(format!("varint longer than {MAX_VARINT} bytes"));
                }
                continue;
            }
            let d = unzigzag(self.acc);
            self.acc = 0;
            self.shift = 0;
            let i = self.drained + self.removed.len() as u64;
            match self.have_removed.take() {
                None => {
                    let r = self.prev + d;
                    if r < 0 || r as u64 >= self.vertex_count {
                        return Err(format!("collapse {i} removes vertex {r}, past the vertex count"));
                    }
                    self.have_removed = Some(r as u32);
                }
                Some(r) => {
                    let k = r as i64 + d;
                    if k < 0 || k as u64 >= self.vertex_count {
                        return Err(format!("collapse {i} keeps vertex {k}, past the vertex count"));
                    }
                    if i >= self.limit {
                        return Err(format!("more than the {} collapses the metadata gives", self.limit));
                    }
                    self.removed.push(r);
                    self.kept.push(k as u32);
                    self.prev = r as i64;
                }
            }
        }
        Ok(())
    }

    fn finish(self) -> Result<(Vec<u32>, Vec<u32>), String> {
        if self.shift != 0 || self.have_removed.is_some() {
            return Err("pair stream ends inside a pair".into());
        }
        if self.drained + self.removed.len() as u64 != self.limit {
            return Err(format!(
                "{} collapses in the stream, the metadata gives {}",
                self.drained + self.removed.len() as u64,
                self.limit
            ));
        }
        Ok((self.removed, self.kept))
    }
}

/// Decode a pair stream for a mesh of `vertex_count` vertices holding `pairs` pairs, and validate it.
pub fn decode_pairs(bytes: &[u8], vertex_count: u64, pairs: u64) -> Result<History, String> {
    let mut d = Decoder::new(vertex_count, pairs);
    d.feed(bytes)?;
    let (removed, kept) = d.finish()?;
    History::from_pairs(vertex_count as usize, removed, kept)
}

/// Write `h` to `path` as a history container (not fsynced: the commit that lists it does that). Returns
/// the file's length.
pub fn write(path: &Path, h: &History) -> Result<u64> {
    write_to(ContainerWriter::create(path, FileKind::History)?, h).map(|f| f.len())
}

/// [`write()`], in memory while the container is small ([`crate::store::pack`]): it becomes `path`, or
/// bytes for a pack.
pub fn write_packable(path: &Path, h: &History) -> Result<Finished> {
    write_to(ContainerWriter::create_packable(path, FileKind::History)?, h)
}

fn write_to(mut w: ContainerWriter, h: &History) -> Result<Finished> {
    w.write_stream(STREAM_PAIRS, &encode_pairs(h))?;
    let m = HistoryMeta {
        original_vertex_count: h.original_vertex_count() as u64,
        proxy_vertex_count: h.proxy_vertex_count() as u64,
        collapse_count: h.len() as u64,
    };
    w.finish_packed(&meta::encode(&m))
}

/// A history written pair by pair, for one too large to hold ([`crate::job::cells`]): the same bytes as
/// [`write()`] of the same pairs, one chunk of the pair stream in memory at a time. The pairs are not
/// validated here; reading the file back does that.
pub struct PairWriter {
    w: ContainerWriter,
    buf: Vec<u8>,
    prev: i64,
    pairs: u64,
}

impl PairWriter {
    /// Start the history file `path` (packed while small, as [`write_packable`]).
    pub fn create_packable(path: &Path) -> Result<PairWriter> {
        Ok(PairWriter {
            w: ContainerWriter::create_packable(path, FileKind::History)?,
            buf: Vec::with_capacity(2 * crate::store::CHUNK_ELEMENTS),
            prev: 0,
            pairs: 0,
        })
    }

    /// Append the pair `(removed, kept)`.
    pub fn push(&mut self, removed: u32, kept: u32) -> Result<()> {
        put_varint(&mut self.buf, zigzag(removed as i64 - self.prev));
        put_varint(&mut self.buf, zigzag(kept as i64 - removed as i64));
        self.prev = removed as i64;
        self.pairs += 1;
        let chunk = crate::store::CHUNK_ELEMENTS;
        if self.buf.len() >= chunk {
            self.w.write_chunk(STREAM_PAIRS, &self.buf[..chunk])?;
            self.buf.drain(..chunk);
        }
        Ok(())
    }

    /// Finish the file of a history over `original_vertex_count` vertices.
    pub fn finish(mut self, original_vertex_count: u64) -> Result<Finished> {
        self.w.write_stream(STREAM_PAIRS, &self.buf)?;
        let m = HistoryMeta {
            original_vertex_count,
            proxy_vertex_count: original_vertex_count.saturating_sub(self.pairs),
            collapse_count: self.pairs,
        };
        self.w.finish_packed(&meta::encode(&m))
    }
}

/// Read and validate a history file.
pub fn read(path: &Path) -> Result<History> {
    read_located(&Located::file(path))
}

/// [`read`] of a file or a pack member.
pub fn read_located(loc: &Located) -> Result<History> {
    let file = ContainerReader::open_located(loc, &[FileKind::History])?;
    let shown = file.path().to_path_buf();
    let path = shown.as_path();
    let m: HistoryMeta = meta::decode(path, file.meta())?;
    if m.original_vertex_count > u32::MAX as u64 {
        return Err(Error::corrupt(
            path,
            format!("{} original vertices is past 32-bit ids", m.original_vertex_count),
        ));
    }
    if m.collapse_count > m.original_vertex_count || m.proxy_vertex_count != m.original_vertex_count - m.collapse_count
    {
        return Err(Error::corrupt(
            path,
            format!(
                "metadata does not add up: {} original vertices, {} collapses, {} proxy vertices",
                m.original_vertex_count, m.collapse_count, m.proxy_vertex_count
            ),
        ));
    }
    if let Some(e) = file.toc().iter().find(|e| e.stream != STREAM_PAIRS) {
        return Err(Error::corrupt(path, format!("unknown stream {}", e.stream)));
    }
    let bytes = file.stream_len(STREAM_PAIRS);
    let min = m.collapse_count.saturating_mul(2);
    let max = m.collapse_count.saturating_mul(2 * MAX_VARINT as u64);
    if bytes < min || bytes > max {
        return Err(Error::corrupt(
            path,
            format!("{bytes} bytes of pairs cannot hold {} collapses", m.collapse_count),
        ));
    }
    let mut d = Decoder::new(m.original_vertex_count, m.collapse_count);
    file.for_each_chunk(STREAM_PAIRS, |first, chunk: &[u8]| {
        d.feed(chunk)
            .map_err(|e| Error::corrupt(path, format!("pair stream near byte {first}: {e}")))
    })?;
    let (removed, kept) = d.finish().map_err(|e| Error::corrupt(path, e))?;
    History::from_pairs(m.original_vertex_count as usize, removed, kept).map_err(|e| Error::corrupt(path, e))
}

/// [`History::proxy_map`] of the history file at `loc` without holding its pairs: the proxy vertex of
/// every original vertex, and the proxy's vertex count. 4 B an original vertex and one chunk of the
/// pair stream are held, so the histories of meshes too large for memory can be mapped
/// ([`crate::job::cells`]). The history is validated as [`read`] does.
pub fn proxy_map_located(loc: &Located) -> Result<(Vec<u32>, u32)> {
    let file = ContainerReader::open_located(loc, &[FileKind::History])?;
    let shown = file.path().to_path_buf();
    let path = shown.as_path();
    let m: HistoryMeta = meta::decode(path, file.meta())?;
    let n = u32::try_from(m.original_vertex_count).map_err(|_| {
        Error::corrupt(
            path,
            format!("{} original vertices is past 32-bit ids", m.original_vertex_count),
        )
    })?;
    if m.collapse_count > m.original_vertex_count {
        return Err(Error::corrupt(path, "more collapses than vertices"));
    }
    // parent[v] = the vertex v was collapsed onto (v itself while it survives).
    let mut parent: Vec<u32> = (0..n).collect();
    let mut d = Decoder::new(m.original_vertex_count, m.collapse_count);
    file.for_each_chunk(STREAM_PAIRS, |first, chunk: &[u8]| {
        d.feed(chunk)
            .map_err(|e| Error::corrupt(path, format!("pair stream near byte {first}: {e}")))?;
        for (j, (&r, &k)) in d.removed.iter().zip(&d.kept).enumerate() {
            let i = d.drained + j as u64;
            // The invariants of [`History::validate`]: a vertex goes once, onto one that is still there.
            if r == k {
                return Err(Error::corrupt(
                    path,
                    format!("collapse {i} removes vertex {r} onto itself"),
                ));
            }
            if parent[r as usize] != r {
                return Err(Error::corrupt(
                    path,
                    format!("vertex {r} is removed twice (collapse {i})"),
                ));
            }
            if parent[k as usize] != k {
                return Err(Error::corrupt(
                    path,
                    format!("collapse {i} keeps vertex {k}, removed earlier"),
                ));
            }
            parent[r as usize] = k;
        }
        d.drained += d.removed.len() as u64;
        d.removed.clear();
        d.kept.clear();
        Ok(())
    })?;
    d.finish().map_err(|e| Error::corrupt(path, e))?;
    // Each chain ends at a survivor (kept vertices still existed, so a chain only goes forward in the
    // history); halve the paths as they are walked.
    for v in 0..n as usize {
        let mut x = v;
        while parent[x] as usize != x {
            let up = parent[x] as usize;
            parent[x] = parent[up];
            x = up;
        }
        parent[v] = x as u32;
    }
    // Survivors get their proxy index in original order: a bit per survivor and a count per 64.
    let mut bits = vec![0u64; (n as usize).div_ceil(64)];
    for (v, &p) in parent.iter().enumerate() {
        if p as usize == v {
            bits[v >> 6] |= 1 << (v & 63);
        }
    }
    let mut before = Vec::with_capacity(bits.len());
    let mut next = 0u32;
    for w in &bits {
        before.push(next);
        next += w.count_ones();
    }
    for p in parent.iter_mut() {
        let x = *p as usize;
        *p = before[x >> 6] + (bits[x >> 6] & ((1u64 << (x & 63)) - 1)).count_ones();
    }
    Ok((parent, next))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn varints_and_zigzag() {
        for d in [0i64, 1, -1, 63, -64, 64, 1 << 32, -(1 << 32)] {
            assert_eq!(unzigzag(zigzag(d)), d);
        }
        let mut v = Vec::new();
        put_varint(&mut v, 300);
        assert_eq!(v, vec![0xAC, 0x02]);
        let h = History::from_pairs(10, vec![3, 1], vec![4, 0]).unwrap();
        // 3-0=3 -> 6; 4-3=1 -> 2; 1-3=-2 -> 3; 0-1=-1 -> 1
        assert_eq!(encode_pairs(&h), vec![6, 2, 3, 1]);
        assert_eq!(decode_pairs(&[6, 2, 3, 1], 10, 2).unwrap(), h);
        assert!(decode_pairs(&[6, 2, 3], 10, 2).is_err());
        assert!(decode_pairs(&[6, 2, 3, 1], 10, 1).is_err());
        assert!(decode_pairs(&[6, 2, 3, 1], 4, 2).is_err());
        assert!(decode_pairs(&[0x80, 0x80, 0x80, 0x80, 0x80, 0x01], 10, 1).is_err());
        assert!(decode_pairs(&[6, 2, 0, 2], 10, 2).is_err()); // removes 3 twice
    }

    #[test]
    fn the_streamed_proxy_map_refuses_what_validation_refuses() {
        let dir = tempfile::tempdir().unwrap();
        // Pairs the checked constructor would refuse, written raw.
        for (removed, kept, why) in [
            (vec![3u32, 3], vec![4u32, 5], "removed twice"),
            (vec![3, 1], vec![4, 3], "removed earlier"),
        ] {
            let h = History {
                vertex_count: 10,
                removed,
                kept,
            };
            let p = dir.path().join(format!("{}.hist", why.replace(' ', "-")));
            write(&p, &h).unwrap();
            let e = proxy_map_located(&Located::file(&p)).unwrap_err().to_string();
            assert!(e.contains(why), "{e}");
            assert!(read(&p).is_err());
        }
    }

    #[test]
    fn metadata_layout_matches_the_spec() {
        // format/history.md: three u64, little-endian, in field order.
        let m = HistoryMeta {
            original_vertex_count: 1,
            proxy_vertex_count: 2,
            collapse_count: 3,
        };
        let mut want = Vec::new();
        for x in [1u64, 2, 3] {
            want.extend_from_slice(&x.to_le_bytes());
        }
        assert_eq!(meta::encode(&m), want);
        // The example of the spec.
        let h = History::from_pairs(5, vec![3, 1], vec![4, 0]).unwrap();
        assert_eq!(encode_pairs(&h), vec![0x06, 0x02, 0x03, 0x01]);
    }

    fn sample(n: u32) -> History {
        // Vertex i is removed onto i + 1 in a scrambled order; every kept vertex is removed later or never.
        let mut h = History::new(n as usize);
        let mut order: Vec<u32> = (0..n - 1).collect();
        order.sort_by_key(|&i| (i.wrapping_mul(2654435761) >> 7, i));
        let mut gone = vec![false; n as usize];
        for &i in &order {
            let mut k = i + 1;
            while gone[k as usize] {
                k += 1;
            }
            if k < n {
                gone[i as usize] = true;
                h.push(i, k);
            }
        }
        h
    }

    #[test]
    fn file_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("h.hist");
        let h = sample(200_000);
        h.validate().unwrap();
        let len = write(&p, &h).unwrap();
        assert_eq!(len, std::fs::metadata(&p).unwrap().len());
        assert_eq!(read(&p).unwrap(), h);
        let empty = History::new(7);
        write(&p, &empty).unwrap();
        assert_eq!(read(&p).unwrap(), empty);
    }

    #[test]
    fn every_truncation_and_flipped_byte_is_an_error_or_valid() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("h.hist");
        let h = History::from_pairs(9, vec![3, 1, 8, 0], vec![4, 0, 4, 2]).unwrap();
        write(&p, &h).unwrap();
        let good = std::fs::read(&p).unwrap();
        let q = dir.path().join("bad.hist");
        for n in 0..good.len() {
            std::fs::write(&q, &good[..n]).unwrap();
            assert!(read(&q).is_err(), "prefix of {n} bytes accepted");
        }
        for i in 0..good.len() {
            for bit in 0..8 {
                let mut b = good.clone();
                b[i] ^= 1 << bit;
                std::fs::write(&q, &b).unwrap();
                if let Ok(back) = read(&q) {
                    back.validate().unwrap();
                }
            }
        }
    }

    proptest! {
        #[test]
        fn encoding_round_trips(n in 2u32..2000, seed in any::<u64>()) {
            let mut h = History::new(n as usize);
            let mut alive: Vec<u32> = (0..n).collect();
            let mut s = seed | 1;
            while alive.len() > 1 && s % 7 != 0 {
                s ^= s << 13; s ^= s >> 7; s ^= s << 17;
                let i = (s % alive.len() as u64) as usize;
                let r = alive.swap_remove(i);
                let k = alive[(s >> 32) as usize % alive.len()];
                h.push(r, k);
            }
            let bytes = encode_pairs(&h);
            prop_assert_eq!(decode_pairs(&bytes, n as u64, h.len() as u64).unwrap(), h);
        }

        #[test]
        fn the_streamed_proxy_map_and_pair_writer_equal_the_in_memory_ones(n in 2u32..3000, seed in any::<u64>()) {
            // Long chains too: each collapse keeps a vertex of the last few.
            let mut h = History::new(n as usize);
            let mut alive: Vec<u32> = (0..n).collect();
            let mut s = seed | 1;
            while alive.len() > 1 && s % 11 != 0 {
                s ^= s << 13; s ^= s >> 7; s ^= s << 17;
                let i = (s % alive.len() as u64) as usize;
                let r = alive.remove(i);
                let k = alive[((s >> 32) as usize % 3).min(alive.len() - 1)];
                h.push(r, k);
            }
            let dir = tempfile::tempdir().unwrap();
            let (a, b) = (dir.path().join("a.hist"), dir.path().join("b.hist"));
            write(&a, &h).unwrap();
            let (map, proxy) = proxy_map_located(&Located::file(&a)).unwrap();
            prop_assert_eq!(map, h.proxy_map());
            prop_assert_eq!(proxy as usize, h.proxy_vertex_count());
            let mut w = PairWriter::create_packable(&b).unwrap();
            for (r, k) in h.pairs() {
                w.push(r, k).unwrap();
            }
            let bytes = match w.finish(n as u64).unwrap() {
                Finished::Member(bytes) => bytes,
                Finished::File(_) => std::fs::read(&b).unwrap(),
            };
            prop_assert_eq!(bytes, std::fs::read(&a).unwrap());
        }

        #[test]
        fn decoding_garbage_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..64), n in 0u64..50, pairs in 0u64..20) {
            if let Ok(h) = decode_pairs(&bytes, n, pairs) {
                prop_assert!(h.validate().is_ok());
            }
        }
    }
}
