//! One mesh larger than memory, reduced in spatial cells (issue 15, item 4; after Lindstrom 2000,
//! "Out-of-core simplification of large polygonal models", and Cignoni et al. 2003, "External memory
//! management and simplification of huge meshes": cut the mesh into pieces that fit, simplify each with
//! its cut fixed, then simplify again across the former cuts).
//!
//! A mesh whose decimation does not fit the memory limit ([`crate::budget::memory::estimate`]) goes
//! through two passes; each streams its input twice from disk and holds only per-vertex ids in memory:
//! 1. **partition**: the vertices are binned on a grid over the mesh's bounds (128 bins a side), and an
//!    octree over the bins gives the cells: a cell is split in eight while it holds more vertices than
//!    the cell capacity (so a dense part gets small cells and the rest stays in large ones). A triangle
//!    goes to the cell where most of its corners are (the lowest cell when all three differ), a vertex to
//!    the cell of its first triangle, and a vertex whose triangles lie in several cells is on a *cut*:
//!    it is *pinned* ([`crate::decimate::Options::pinned`]) and copied into each of those cells.
//!    Triangles and vertices go to scratch files in blocks per cell.
//! 2. **reduce** each cell in memory (in parallel within the memory limit) to its share of the target,
//!    with its pinned vertices locked, so that the cells still meet along the cuts; the cell's surviving
//!    vertices, triangles and collapse pairs go to the pass's output files. Shares follow the original
//!    vertices each cell stands for (its own vertices, and in the second pass those collapsed onto
//!    them), between the pinned vertices the cell must keep and all it has.
//!
//! The first pass stops at twice the target (`FIRST_PASS_SLACK`); the second partitions its output
//! on the grid offset by half of the smallest first-pass cell, with no cell smaller than that, so that
//! every former cut lies inside a cell, at least half a cell from the new cuts (cell faces are on
//! multiples of the smallest cell, the new ones halfway between), and takes the mesh to the target
//! with the old cuts released. A mesh whose first pass has one cell needs no second.
//!
//! What comes out is what the in-memory path gives: the surviving vertices in original order (a k-way
//! merge of the cells' sorted outputs) with their exact attributes, the surviving triangles in original
//! order, and one collapse history over the original vertices (the first pass's cells in order, then the
//! second's; every vertex is removed in at most one cell, since only a cell's own unpinned vertices
//! move), which maps importance to every original vertex as before.
//!
//! Memory beside the cells: per original vertex its bin, its cell and two bits (8.25 B), and the write
//! buffers of the cells' blocks.

use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use bytemuck::{Pod, Zeroable};
use rayon::prelude::*;

use crate::budget::MemoryBudget;
use crate::decimate::{simplify_with, Options, Priority, QuadricPriority, Simplified, StopReason};
use crate::error::{Error, IoContext, Result};
use crate::mesh::Mesh;

/// The first pass reduces each cell to this many times its share of the target, and the second takes it
/// the rest of the way. Measured on a 1M-vertex noisy sphere in 172 cells (`--memory-limit 64MiB`), mean
/// Hausdorff error against the in-memory result: 3.1x when the first pass goes all the way (its cuts,
/// pinned at full density among cells already at the target, leave long triangles that no later
/// collapse undoes), 1.27x at 2, 1.24x at 4 (whose second pass could no longer reach the target in
/// every cell).
const FIRST_PASS_SLACK: u64 = 2;

/// Bins a side of the partition grid.
const BINS: u32 = 128;
/// Bins a side with room for the half-cell offset (bin numbers are packed in 8 bits an axis).
const SPAN: u32 = 2 * BINS;

/// One vertex as the scratch files hold it.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct CellVertex {
    /// The original vertex.
    pub id: u32,
    pub position: [f32; 3],
    pub normal: [f32; 3],
    pub uv: [f32; 2],
    /// Original vertices it stands for (itself and those collapsed onto it in earlier passes).
    pub weight: u32,
}

/// One triangle as the scratch files hold it: original vertex ids and the original triangle.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct CellTriangle {
    pub v: [u32; 3],
    pub source: u32,
}

/// What a pass reads: vertices and triangles in chunks, each in any order.
pub trait CellSource {
    /// Every vertex once.
    fn vertices(&self, f: &mut dyn FnMut(&[CellVertex]) -> Result<()>) -> Result<()>;
    /// Every triangle once.
    fn triangles(&self, f: &mut dyn FnMut(&[CellTriangle]) -> Result<()>) -> Result<()>;
}

/// The mesh's description.
#[derive(Clone, Debug)]
pub struct CellMesh {
    pub name: String,
    /// Vertex ids are below this.
    pub vertex_count: u32,
    pub has_normals: bool,
    pub has_uvs: bool,
    /// Whether its vertices carry attributes the decimator does not read: then no two vertices are
    /// merged as duplicates (their attributes are not in the scratch files to compare), which keeps them
    /// apart as a seam.
    pub has_extras: bool,
    pub bounds_min: [f32; 3],
    pub bounds_max: [f32; 3],
}

/// How the mesh is reduced.
pub struct CellJob<'a> {
    pub mesh: CellMesh,
    /// Vertices left in the end.
    pub target: u64,
    /// Largest cell, in vertices.
    pub cell_vertices: u64,
    /// The memory the cells take turns in.
    pub memory: &'a MemoryBudget,
    /// Where the scratch files go (a folder of ours, removed by the caller).
    pub scratch: &'a Path,
    /// `D` per original vertex for the importance priority (with quadrics or not), none for the quadric
    /// priority.
    pub importance: Option<(&'a [f32], bool)>,
    /// Where finished cells are counted (in original vertices, half in each of two passes), and the sum
    /// counted so far.
    pub progress: Option<(&'a crate::util::Progress, &'a std::sync::atomic::AtomicU64)>,
}

/// What the reduction did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CellReport {
    /// Cells per pass.
    pub cells: Vec<usize>,
    /// Pinned vertices per pass.
    pub pinned: Vec<u64>,
    pub vertices: u64,
    pub triangles: u64,
    pub max_error: f64,
    /// Whether every cell of the last pass reached its share.
    pub reached: bool,
    /// Vertices no collapse could remove in the last pass (locked, complex, unused or pinned).
    pub floor: u64,
}

/// The result: sorted outputs to stream into the store, the history's pairs in order, and the report.
pub struct CellOutput {
    vertices: Spill<CellVertex>,
    triangles: Spill<CellTriangle>,
    pairs: Vec<Spill<[u32; 2]>>,
    pub report: CellReport,
}

/// Records in a scratch file, in blocks that each belong to one cell.
struct Spill<T: Pod> {
    file: File,
    path: PathBuf,
    /// Records written.
    len: u64,
    /// Per cell its blocks: first record and count.
    blocks: Vec<Vec<(u64, u32)>>,
    /// Per cell the records not yet written (buffered writing).
    pending: Vec<Vec<T>>,
    buffer: usize,
}

impl<T: Pod> Spill<T> {
    fn create(dir: &Path, name: &str, cells: usize, buffer: usize) -> Result<Spill<T>> {
        let path = dir.join(name);
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create_new(true)
            .open(&path)
            .at(&path)?;
        Ok(Spill {
            file,
            path,
            len: 0,
            blocks: vec![Vec::new(); cells],
            pending: (0..cells).map(|_| Vec::new()).collect(),
            buffer: buffer.max(1),
        })
    }

    fn push(&mut self, cell: usize, x: T) -> Result<()> {
        self.pending[cell].push(x);
        if self.pending[cell].len() >= self.buffer {
            let block = std::mem::take(&mut self.pending[cell]);
            self.append(cell, &block)?;
            self.pending[cell] = block;
            self.pending[cell].clear();
        }
        Ok(())
    }

    fn append(&mut self, cell: usize, xs: &[T]) -> Result<()> {
        if xs.is_empty() {
            return Ok(());
        }
        let at = self.len * std::mem::size_of::<T>() as u64;
        self.file.write_all_at(bytemuck::cast_slice(xs), at).at(&self.path)?;
        self.blocks[cell].push((self.len, xs.len() as u32));
        self.len += xs.len() as u64;
        Ok(())
    }

    fn flush(&mut self) -> Result<()> {
        for cell in 0..self.pending.len() {
            let block = std::mem::take(&mut self.pending[cell]);
            self.append(cell, &block)?;
        }
        Ok(())
    }

    fn count(&self, cell: usize) -> u64 {
        self.blocks[cell].iter().map(|b| b.1 as u64).sum()
    }

    fn read_block(&self, (first, count): (u64, u32), out: &mut Vec<T>) -> Result<()> {
        let size = std::mem::size_of::<T>();
        let start = out.len();
        out.resize(start + count as usize, T::zeroed());
        self.file
            .read_exact_at(bytemuck::cast_slice_mut(&mut out[start..]), first * size as u64)
            .at(&self.path)
    }

    fn read_cell(&self, cell: usize) -> Result<Vec<T>> {
        let mut out = Vec::with_capacity(self.count(cell) as usize);
        for &b in &self.blocks[cell] {
            self.read_block(b, &mut out)?;
        }
        Ok(out)
    }

    /// Every record, block after block, in chunks.
    fn for_each(&self, f: &mut dyn FnMut(&[T]) -> Result<()>) -> Result<()> {
        let mut buf = Vec::new();
        for cell in &self.blocks {
            for &(first, count) in cell {
                // Large blocks in pieces, so that a pass over a spill holds little.
                let mut done = 0u32;
                while done < count {
                    let n = (count - done).min(1 << 16);
                    buf.clear();
                    self.read_block((first + done as u64, n), &mut buf)?;
                    f(&buf)?;
                    done += n;
                }
            }
        }
        Ok(())
    }

    fn remove(self) {
        let Spill { file, path, .. } = self;
        drop(file);
        let _ = std::fs::remove_file(path);
    }
}

/// A pass's output as the next pass's source.
struct SpillSource<'a> {
    vertices: &'a Spill<CellVertex>,
    triangles: &'a Spill<CellTriangle>,
    /// Weight that cells collapsed onto pinned copies of other cells' vertices, to add to the vertex.
    extra: &'a std::collections::HashMap<u32, u32>,
}

impl CellSource for SpillSource<'_> {
    fn vertices(&self, f: &mut dyn FnMut(&[CellVertex]) -> Result<()>) -> Result<()> {
        let mut buf = Vec::new();
        self.vertices.for_each(&mut |vs| {
            if self.extra.is_empty() {
                return f(vs);
            }
            buf.clear();
            buf.extend(vs.iter().map(|v| CellVertex {
                weight: v.weight.saturating_add(self.extra.get(&v.id).copied().unwrap_or(0)),
                ..*v
            }));
            f(&buf)
        })
    }
    fn triangles(&self, f: &mut dyn FnMut(&[CellTriangle]) -> Result<()>) -> Result<()> {
        self.triangles.for_each(f)
    }
}

/// The mesh of a store's geometry file (an original: its vertex ids are its indices).
pub struct StoreSource<'a> {
    pub reader: &'a crate::store::MeshReader,
}

impl CellSource for StoreSource<'_> {
    fn vertices(&self, f: &mut dyn FnMut(&[CellVertex]) -> Result<()>) -> Result<()> {
        let mut buf = Vec::new();
        let origin = self.reader.meta().uv_origin;
        self.reader.for_each_vertex_chunk(origin, |first, p, n, t| {
            buf.clear();
            buf.extend(p.iter().enumerate().map(|(i, &position)| CellVertex {
                id: (first as usize + i) as u32,
                position,
                normal: n.get(i).copied().unwrap_or_default(),
                uv: t.get(i).copied().unwrap_or_default(),
                weight: 1,
            }));
            f(&buf)
        })
    }

    fn triangles(&self, f: &mut dyn FnMut(&[CellTriangle]) -> Result<()>) -> Result<()> {
        let mut buf = Vec::new();
        self.reader.for_each_triangle_chunk(|first, ts| {
            buf.clear();
            buf.extend(ts.iter().enumerate().map(|(i, &v)| CellTriangle {
                v,
                source: (first as usize + i) as u32,
            }));
            f(&buf)
        })
    }
}

/// Bytes a cell takes per vertex: its decimation ([`crate::budget::memory::estimate::decimation`], with
/// the two triangles a vertex has) and its records read from the scratch files (and sorted).
pub const CELL_VERTEX_BYTES: u64 = 320 + 2 * 120 + 48 + 2 * 20;

/// Bytes held beside the cells while a mesh of `vertices` is reduced in them: per vertex its bin, its
/// owner and two bits, the histogram of the occupied bins (at most 128^2 x 6 for a surface, 16 B each
/// in a hash map), and the write buffers of two scratch files.
pub fn held_bytes(vertices: u64) -> u64 {
    vertices * 9 + (BINS as u64).pow(2) * 6 * 16 + 2 * buffer_bytes(vertices) as u64 + (1 << 20)
}

/// The least memory a mesh of `vertices` can be reduced in, in cells: what is held beside the cells
/// ([`held_bytes`]; with importance, `D` per original vertex as f32 and, while it is mapped from the
/// proxy, the history's parent of each vertex) and two cells of 4,096 vertices.
pub fn least_bytes(vertices: u64, importance: bool) -> u64 {
    held_bytes(vertices) + if importance { 8 * vertices } else { 0 } + 2 * 4096 * CELL_VERTEX_BYTES
}

/// A bit per original vertex.
#[derive(Clone)]
pub struct Bits(Vec<u64>);

impl Bits {
    /// All clear, for `n` vertices.
    pub fn new(n: u32) -> Bits {
        Bits(vec![0; (n as usize).div_ceil(64)])
    }
    /// Set bit `i` (ignored past the end).
    pub fn set(&mut self, i: u32) {
        if let Some(w) = self.0.get_mut((i >> 6) as usize) {
            *w |= 1 << (i & 63);
        }
    }
    fn get(&self, i: u32) -> bool {
        self.0.get((i >> 6) as usize).is_some_and(|w| w >> (i & 63) & 1 == 1)
    }
}

/// The grid of one pass: bins of `bin` a side from `origin`, shifted by `offset` bins, cells of
/// `2^shift` bins a side.
#[derive(Clone, Copy, Debug)]
struct Grid {
    origin: [f64; 3],
    bin: f64,
    offset: f64,
    shift: u32,
}

impl Grid {
    fn of(m: &CellMesh) -> Grid {
        let lo = m.bounds_min.map(f64::from);
        let extent = (0..3)
            .map(|a| f64::from(m.bounds_max[a]) - lo[a])
            .fold(0.0f64, f64::max);
        // Slightly over a 128th, so that the largest coordinate is still in bin 127.
        let bin = if extent > 0.0 && extent.is_finite() {
            extent * (1.0 + 1.0 / (1u64 << 20) as f64) / BINS as f64
        } else {
            1.0
        };
        Grid {
            origin: lo,
            bin,
            offset: 0.0,
            shift: 0,
        }
    }

    /// The bin of a position, as one number.
    fn bin_of(&self, p: [f32; 3]) -> u32 {
        let b = |a: usize| {
            let x = ((f64::from(p[a]) - self.origin[a]) / self.bin + self.offset).floor();
            if x.is_nan() {
                0
            } else {
                x.clamp(0.0, (SPAN - 1) as f64) as u32
            }
        };
        b(0) + SPAN * (b(1) + SPAN * b(2))
    }

    /// The cell of a bin at `shift`, as one number.
    fn cell_of(bin: u32, shift: u32) -> u32 {
        let (x, y, z) = (bin % SPAN, (bin / SPAN) % SPAN, bin / (SPAN * SPAN));
        (x >> shift) + SPAN * ((y >> shift) + SPAN * (z >> shift))
    }
}

/// One pass's partition.
struct Partition {
    /// The cells (grid cell numbers), ascending; a cell's index is its place here.
    cells: Vec<u32>,
    /// Per original vertex: its cell's index, `u32::MAX` when absent.
    owner: Vec<u32>,
    pinned: Bits,
    /// Vertices per cell (its own and the pinned copies of others').
    vertices: Spill<CellVertex>,
    triangles: Spill<CellTriangle>,
    /// Per cell: the original vertices its own vertices stand for, its pinned copies of others', and its
    /// own pinned vertices.
    owned: Vec<u64>,
    guests: Vec<u64>,
    pinned_owned: Vec<u64>,
    pinned_count: u64,
}

/// Bytes of write buffers a partition gives its cells in all, for each of its two scratch files: 16 B a
/// vertex, from 1 to 32 MiB.
fn buffer_bytes(vertices: u64) -> usize {
    (vertices * 16).clamp(1 << 20, 32 << 20) as usize
}

fn partition(
    job: &CellJob,
    source: &dyn CellSource,
    grid: &mut Grid,
    min_shift: u32,
    pass: usize,
) -> Result<Partition> {
    let n = job.mesh.vertex_count;
    // Bins and the histogram.
    let mut bin = vec![u32::MAX; n as usize];
    let mut hist: std::collections::HashMap<u32, u32> = std::collections::HashMap::new();
    let bad = |what: &str| Error::mesh(&job.mesh.name, format!("cell pass {pass}: {what}"));
    source.vertices(&mut |vs| {
        for v in vs {
            let b = grid.bin_of(v.position);
            let slot = bin
                .get_mut(v.id as usize)
                .ok_or_else(|| bad("a vertex id is out of range"))?;
            *slot = b;
            *hist.entry(b).or_insert(0) += 1;
        }
        Ok(())
    })?;
    // Cells: an octree over the bins, each cell split in eight while it holds more vertices than fit
    // (but none below `min_shift`, so that no cut of this pass falls on one of the pass before).
    let mut level: Vec<std::collections::HashMap<u32, u64>> = vec![std::collections::HashMap::new(); 8];
    for (&b, &c) in &hist {
        for (s, l) in level.iter_mut().enumerate() {
            *l.entry(Grid::cell_of(b, s as u32)).or_insert(0) += c as u64;
        }
    }
    let pack = |s: u32, cell: u32| cell | s << 24;
    let mut cells: Vec<u32> = Vec::new();
    let mut open: Vec<(u32, u32)> = level[7].keys().map(|&c| (7, c)).collect();
    while let Some((s, c)) = open.pop() {
        if s > min_shift && level[s as usize].get(&c).is_some_and(|&n| n > job.cell_vertices) {
            let (x, y, z) = (c % SPAN, (c / SPAN) % SPAN, c / (SPAN * SPAN));
            for k in 0..8 {
                let child = (2 * x + (k & 1)) + SPAN * ((2 * y + (k >> 1 & 1)) + SPAN * (2 * z + (k >> 2)));
                if level[s as usize - 1].contains_key(&child) {
                    open.push((s - 1, child));
                }
            }
        } else {
            cells.push(pack(s, c));
        }
    }
    cells.sort_unstable();
    drop(level);
    grid.shift = cells.iter().map(|&c| c >> 24).min().unwrap_or(min_shift);
    // Each occupied bin's cell, then each vertex's (in place of its bin).
    let leaf: std::collections::HashMap<u32, u32> = hist
        .keys()
        .map(|&b| {
            let at = (min_shift..=7)
                .find_map(|s| cells.binary_search(&pack(s, Grid::cell_of(b, s))).ok())
                .map_or(u32::MAX, |i| i as u32);
            (b, at)
        })
        .collect();
    drop(hist);
    for b in bin.iter_mut() {
        if *b != u32::MAX {
            *b = leaf.get(b).copied().unwrap_or(u32::MAX);
        }
    }
    drop(leaf);
    let k = cells.len();
    let buffer = (buffer_bytes(n as u64) / k.max(1) / std::mem::size_of::<CellVertex>()).clamp(64, 1 << 16);
    let mut triangles: Spill<CellTriangle> = Spill::create(job.scratch, &format!("pass{pass}-triangles"), k, buffer)?;
    // Triangles to the cell of most of their corners; vertices to the cell of their first triangle.
    let mut owner = vec![u32::MAX; n as usize];
    let mut pinned = Bits::new(n);
    let mut copies: Vec<(u32, u32)> = Vec::new();
    source.triangles(&mut |ts| {
        for t in ts {
            let c = t.v.map(|v| bin.get(v as usize).copied().unwrap_or(u32::MAX));
            if c.contains(&u32::MAX) {
                return Err(bad("a triangle names a vertex that is not there"));
            }
            let cell = if c[0] == c[1] || c[0] == c[2] {
                c[0]
            } else if c[1] == c[2] {
                c[1]
            } else {
                c[0].min(c[1]).min(c[2])
            };
            for &v in &t.v {
                let o = &mut owner[v as usize];
                if *o == u32::MAX {
                    *o = cell;
                } else if *o != cell {
                    pinned.set(v);
                    copies.push((v, cell));
                }
            }
            triangles.push(cell as usize, *t)?;
        }
        Ok(())
    })?;
    triangles.flush()?;
    copies.sort_unstable();
    copies.dedup();
    // Vertices to their cell and to the cells that hold a copy.
    let mut vertices: Spill<CellVertex> = Spill::create(job.scratch, &format!("pass{pass}-vertices"), k, buffer)?;
    let (mut owned, mut guests, mut pinned_owned) = (vec![0u64; k], vec![0u64; k], vec![0u64; k]);
    source.vertices(&mut |vs| {
        for v in vs {
            let o = &mut owner[v.id as usize];
            if *o == u32::MAX {
                // No triangle uses it: it stays where it is, in its bin's cell (which exists: it counted).
                *o = bin[v.id as usize];
            }
            let c = *o as usize;
            if c >= k {
                return Err(bad("a vertex fell in no cell"));
            }
            vertices.push(c, *v)?;
            owned[c] += u64::from(v.weight.max(1));
            pinned_owned[c] += u64::from(pinned.get(v.id));
            let from = copies.partition_point(|x| x.0 < v.id);
            for &(_, cell) in copies[from..].iter().take_while(|x| x.0 == v.id) {
                vertices.push(cell as usize, *v)?;
                guests[cell as usize] += 1;
            }
        }
        Ok(())
    })?;
    vertices.flush()?;
    let pinned_count = pinned.0.iter().map(|w| w.count_ones() as u64).sum();
    Ok(Partition {
        cells,
        owner,
        pinned,
        vertices,
        triangles,
        owned,
        guests,
        pinned_owned,
        pinned_count,
    })
}

/// `total` split in proportion to `weights`, each part between its `lo` and `hi` (the parts held at a
/// bound drop out and the rest is shared again among the others, in proportion), with the largest
/// remainders rounded up so that the parts add up to `total`, or to the bounds' sum when `total` is
/// outside them.
fn shares(total: u64, weights: &[u64], lo: &[u64], hi: &[u64]) -> Vec<u64> {
    let n = weights.len();
    let hi: Vec<u64> = (0..n).map(|i| hi[i].max(lo[i])).collect();
    let (sum_lo, sum_hi) = (lo.iter().sum::<u64>(), hi.iter().sum::<u64>());
    if total <= sum_lo {
        return lo.to_vec();
    }
    if total >= sum_hi {
        return hi;
    }
    // The proportion `x` with `sum of clamp(x w, lo, hi) = total`, by bisection (the sum grows with x).
    let part = |x: f64, i: usize| (x * weights[i].max(1) as f64).clamp(lo[i] as f64, hi[i] as f64);
    let sum = |x: f64| (0..n).map(|i| part(x, i)).sum::<f64>();
    let (mut a, mut b) = (0.0f64, 1.0f64);
    while sum(b) < total as f64 {
        b *= 2.0;
    }
    for _ in 0..200 {
        let m = 0.5 * (a + b);
        if sum(m) < total as f64 {
            a = m;
        } else {
            b = m;
        }
    }
    let x: Vec<f64> = (0..n).map(|i| part(b, i)).collect();
    let mut out: Vec<u64> = (0..n).map(|i| (x[i].floor() as u64).clamp(lo[i], hi[i])).collect();
    // Round up the largest remainders (or down the smallest, if rounding gave too much), within bounds.
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_unstable_by(|&p, &q| (x[q] - x[q].floor()).total_cmp(&(x[p] - x[p].floor())).then(p.cmp(&q)));
    let mut given: u64 = out.iter().sum();
    while given < total {
        let Some(&i) = order.iter().find(|&&i| out[i] < hi[i]) else {
            break;
        };
        out[i] += 1;
        given += 1;
        order.retain(|&j| j != i);
        if order.is_empty() {
            order = (0..n).collect();
        }
    }
    while given > total {
        let Some(&i) = order.iter().rev().find(|&&i| out[i] > lo[i]) else {
            break;
        };
        out[i] -= 1;
        given -= 1;
        order.retain(|&j| j != i);
        if order.is_empty() {
            order = (0..n).collect();
        }
    }
    out
}

/// What the pass keeps of a cell's reduction: its report, whether it reached its share, and the weight
/// it collapsed onto pinned copies ([`CellResult::guest_weight`]).
type CellOutcome = (crate::decimate::Report, bool, Vec<(u32, u32)>);

/// A cell's reduction.
struct CellResult {
    vertices: Vec<CellVertex>,
    /// Weight collapsed onto the pinned copies of other cells' vertices: `(vertex, weight)`.
    guest_weight: Vec<(u32, u32)>,
    triangles: Vec<CellTriangle>,
    pairs: Vec<[u32; 2]>,
    report: crate::decimate::Report,
    reached: bool,
}

/// The floor of `D` over the whole mesh, as [`crate::decimate::ImportancePriority::new`] takes it over a
/// mesh in memory: a cell's own mean would give each cell another floor.
fn importance_floor(d: &[f32]) -> f64 {
    let (sum, n) = d.iter().fold((0.0f64, 0usize), |(s, n), &x| {
        let x = f64::from(x);
        (if x.is_finite() && x > 0.0 { s + x } else { s }, n + 1)
    });
    if n == 0 {
        0.0
    } else {
        super::pass::IMPORTANCE_FLOOR * sum / n as f64
    }
}

fn reduce_cell(job: &CellJob, p: &Partition, cell: usize, target: u64, floor: f64) -> Result<CellResult> {
    let mut vs = p.vertices.read_cell(cell)?;
    vs.sort_unstable_by_key(|v| v.id);
    let mut ts = p.triangles.read_cell(cell)?;
    ts.sort_unstable_by_key(|t| t.source);
    let ids: Vec<u32> = vs.iter().map(|v| v.id).collect();
    let local = |g: u32| ids.binary_search(&g).map(|i| i as u32);
    let mut tris = Vec::with_capacity(ts.len());
    for t in &ts {
        match (local(t.v[0]), local(t.v[1]), local(t.v[2])) {
            (Ok(a), Ok(b), Ok(c)) => tris.push([a, b, c]),
            _ => return Err(Error::mesh(&job.mesh.name, "a cell lost a vertex of its triangles")),
        }
    }
    let positions = vs.iter().map(|v| v.position).collect();
    let normals = job.mesh.has_normals.then(|| vs.iter().map(|v| v.normal).collect());
    let uvs = job.mesh.has_uvs.then(|| vs.iter().map(|v| v.uv).collect());
    let mut mesh = Mesh::new(&job.mesh.name, positions, normals, uvs, tris)?;
    if job.mesh.has_extras {
        mesh = mesh.with_extras_key(ids.iter().map(|&i| i as u64).collect());
    }
    let pinned: Vec<u32> = (0..ids.len() as u32)
        .filter(|&i| p.pinned.get(ids[i as usize]))
        .collect();
    let opts = Options {
        pinned,
        ..Options::default()
    };
    let out: Simplified = match job.importance {
        None => simplify_with(&mesh, target as usize, &mut QuadricPriority, &opts),
        Some((d, quadrics)) => {
            // Floored here with the whole mesh's floor, so the priority's own floor (of the cell) is 0.
            let local_d: Vec<f64> = ids
                .iter()
                .map(|&g| {
                    let x = d.get(g as usize).map_or(0.0, |&x| f64::from(x));
                    if x.is_finite() {
                        x.max(floor)
                    } else {
                        floor
                    }
                })
                .collect();
            let mut priority: Box<dyn Priority> = if quadrics {
                Box::new(crate::decimate::ImportancePriority::new(local_d, &[], 0.0))
            } else {
                Box::new(crate::decimate::ImportancePriority::without_quadrics(local_d, &[], 0.0))
            };
            simplify_with(&mesh, target as usize, &mut *priority, &opts)
        }
    };
    drop(mesh);
    let survivors = out.history.survivors();
    // What each survivor stands for: its own and its removed vertices' weights.
    let start: Vec<u32> = vs.iter().map(|v| v.weight).collect();
    for (r, k) in out.history.pairs() {
        let w = vs[r as usize].weight;
        vs[k as usize].weight = vs[k as usize].weight.saturating_add(w);
    }
    // A pinned copy of another cell's vertex is not output here: what it gained goes to its owner.
    let guest_weight = survivors
        .iter()
        .filter(|&&s| p.owner[ids[s as usize] as usize] != cell as u32 && vs[s as usize].weight > start[s as usize])
        .map(|&s| (ids[s as usize], vs[s as usize].weight - start[s as usize]))
        .collect();
    // Only the vertices this cell owns go out: a pinned copy is another cell's.
    let vertices = survivors
        .iter()
        .filter(|&&s| p.owner[ids[s as usize] as usize] == cell as u32)
        .map(|&s| vs[s as usize])
        .collect();
    let triangles = out
        .mesh
        .triangles()
        .iter()
        .zip(&out.triangle_source)
        .map(|(t, &src)| CellTriangle {
            v: t.map(|x| ids[survivors[x as usize] as usize]),
            source: ts[src as usize].source,
        })
        .collect();
    let pairs = out
        .history
        .pairs()
        .map(|(r, k)| [ids[r as usize], ids[k as usize]])
        .collect();
    Ok(CellResult {
        vertices,
        guest_weight,
        triangles,
        pairs,
        reached: out.report.stop == StopReason::TargetReached,
        report: out.report,
    })
}

/// Reduce the mesh of `source` in cells (module docs).
pub fn reduce(job: &CellJob, source: &dyn CellSource) -> Result<CellOutput> {
    let mut grid = Grid::of(&job.mesh);
    let mut report = CellReport::default();
    let mut pairs: Vec<Spill<[u32; 2]>> = Vec::new();
    let mut input: Option<(Spill<CellVertex>, Spill<CellTriangle>)> = None;
    let mut extra: std::collections::HashMap<u32, u32> = std::collections::HashMap::new();
    let mut min_shift = 0;
    let floor = job.importance.map_or(0.0, |(d, _)| importance_floor(d));
    for pass in 0..2 {
        let part = {
            let src: &dyn CellSource = match &input {
                Some((v, t)) => &SpillSource {
                    vertices: v,
                    triangles: t,
                    extra: &extra,
                },
                None => source,
            };
            partition(job, src, &mut grid, min_shift, pass)?
        };
        if let Some((v, t)) = input.take() {
            v.remove();
            t.remove();
        }
        let k = part.cells.len();
        report.cells.push(k);
        report.pinned.push(part.pinned_count);
        // Shares of the target by the original vertices each cell stands for, none over what it has
        // (module docs); the pinned copies come on top.
        let has: Vec<u64> = (0..k).map(|c| part.vertices.count(c) - part.guests[c]).collect();
        // A cell keeps at least its pinned vertices (no cell may move them).
        let must: Vec<u64> = part.pinned_owned.clone();
        // The first of two passes stops at twice the target (module docs).
        let pass_target = match pass == 0 && k > 1 {
            true => job
                .target
                .saturating_mul(FIRST_PASS_SLACK)
                .min(job.mesh.vertex_count as u64),
            false => job.target,
        };
        let targets: Vec<u64> = shares(pass_target, &part.owned, &must, &has)
            .iter()
            .zip(&part.guests)
            .map(|(s, g)| s + g)
            .collect();
        let out_v = Mutex::new(Spill::create(job.scratch, &format!("pass{pass}-out-vertices"), k, 1)?);
        let out_t = Mutex::new(Spill::create(job.scratch, &format!("pass{pass}-out-triangles"), k, 1)?);
        let out_p = Mutex::new(Spill::create(job.scratch, &format!("pass{pass}-pairs"), k, 1)?);
        let outcome: Vec<Result<CellOutcome>> = (0..k)
            .into_par_iter()
            .map(|c| {
                let (nv, nt) = (part.vertices.count(c), part.triangles.count(c));
                let bytes = crate::budget::memory::estimate::decimation(nv, nt) + nv * 48 + nt * 20;
                let _grant = job
                    .memory
                    .acquire(&format!("mesh '{}', cell {c} of pass {pass}", job.mesh.name), bytes)?;
                let r = reduce_cell(job, &part, c, targets[c], floor)?;
                if let Some((bar, shown)) = job.progress {
                    // The original vertices the cell stands for, half of them in each of two passes.
                    let n = if k > 1 || pass > 0 {
                        part.owned[c] / 2
                    } else {
                        part.owned[c]
                    };
                    bar.inc(n);
                    shown.fetch_add(n, std::sync::atomic::Ordering::Relaxed);
                }
                append(&out_v, c, &r.vertices)?;
                append(&out_t, c, &r.triangles)?;
                append(&out_p, c, &r.pairs)?;
                Ok((r.report, r.reached, r.guest_weight))
            })
            .collect();
        let last = pass == 1 || k == 1;
        if last {
            report.reached = true;
            report.floor = 0;
        }
        let mut gained: std::collections::HashMap<u32, u32> = std::collections::HashMap::new();
        for o in outcome {
            let (r, reached, guest_weight) = o?;
            for (v, w) in guest_weight {
                let x = gained.entry(v).or_insert(0);
                *x = x.saturating_add(w);
            }
            report.max_error = report.max_error.max(r.max_error);
            if last {
                report.reached &= reached;
                report.floor += r.floor as u64;
            }
        }
        let Partition {
            vertices, triangles, ..
        } = part;
        vertices.remove();
        triangles.remove();
        pairs.push(into(out_p));
        input = Some((into(out_v), into(out_t)));
        extra = gained;
        min_shift = grid.shift;
        // The second pass is offset by half a first-pass cell.
        grid.offset = f64::from(1u32 << grid.shift) / 2.0;
        if last {
            break;
        }
    }
    let Some((vertices, triangles)) = input else {
        return Err(Error::mesh(&job.mesh.name, "no cell pass ran"));
    };
    report.vertices = vertices.len;
    report.triangles = triangles.len;
    Ok(CellOutput {
        vertices,
        triangles,
        pairs,
        report,
    })
}

/// Append one cell's records to a shared spill.
fn append<T: Pod>(spill: &Mutex<Spill<T>>, cell: usize, xs: &[T]) -> Result<()> {
    // A panic while it was held cannot leave it inconsistent for a reader: blocks are listed after
    // they are written.
    spill.lock().unwrap_or_else(|e| e.into_inner()).append(cell, xs)
}

fn into<T: Pod>(spill: Mutex<Spill<T>>) -> Spill<T> {
    spill.into_inner().unwrap_or_else(|e| e.into_inner())
}

/// A k-way merge of a spill's blocks, each sorted by `key`: records in increasing key order.
fn merge_sorted<T: Pod, K: Ord + Copy>(
    spill: &Spill<T>,
    key: impl Fn(&T) -> K,
    f: &mut dyn FnMut(&[T]) -> Result<()>,
) -> Result<()> {
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;
    const READ: u32 = 4096;
    // Per block: the records read and not yet merged, where it is in the file and what is left.
    struct Run<T> {
        buf: Vec<T>,
        at: usize,
        next: u64,
        left: u32,
    }
    let mut runs: Vec<Run<T>> = Vec::new();
    let mut heap = BinaryHeap::new();
    let refill = |r: &mut Run<T>| -> Result<()> {
        r.buf.clear();
        r.at = 0;
        let n = r.left.min(READ);
        if n > 0 {
            spill.read_block((r.next, n), &mut r.buf)?;
            r.next += n as u64;
            r.left -= n;
        }
        Ok(())
    };
    for &(first, count) in spill.blocks.iter().flatten() {
        let mut r = Run {
            buf: Vec::new(),
            at: 0,
            next: first,
            left: count,
        };
        refill(&mut r)?;
        if let Some(x) = r.buf.first() {
            heap.push(Reverse((key(x), runs.len())));
        }
        runs.push(r);
    }
    let mut out = Vec::with_capacity(1 << 16);
    while let Some(Reverse((_, i))) = heap.pop() {
        let r = &mut runs[i];
        out.push(r.buf[r.at]);
        r.at += 1;
        if r.at == r.buf.len() {
            refill(r)?;
        }
        if let Some(x) = r.buf.get(r.at) {
            heap.push(Reverse((key(x), i)));
        }
        if out.len() == out.capacity() {
            f(&out)?;
            out.clear();
        }
    }
    if !out.is_empty() {
        f(&out)?;
    }
    Ok(())
}

impl CellOutput {
    /// The surviving vertices in increasing original id, in chunks.
    pub fn vertices(&self, f: &mut dyn FnMut(&[CellVertex]) -> Result<()>) -> Result<()> {
        merge_sorted(&self.vertices, |v| v.id, f)
    }

    /// The surviving triangles in increasing original triangle, in chunks, in original vertex ids.
    pub fn triangles(&self, f: &mut dyn FnMut(&[CellTriangle]) -> Result<()>) -> Result<()> {
        merge_sorted(&self.triangles, |t| t.source, f)
    }

    /// The collapse pairs `(removed, kept)` in history order, in chunks.
    pub fn pairs(&self, f: &mut dyn FnMut(&[[u32; 2]]) -> Result<()>) -> Result<()> {
        for p in &self.pairs {
            p.for_each(f)?;
        }
        Ok(())
    }

    /// Remove the scratch files.
    pub fn remove(self) {
        self.vertices.remove();
        self.triangles.remove();
        for p in self.pairs {
            p.remove();
        }
    }
}

/// Output vertex index of an original vertex: the rank of its id among the survivors (a bit per
/// original vertex and a count per 64).
pub struct Rank {
    bits: Bits,
    before: Vec<u32>,
}

impl Rank {
    /// From a bit per survivor.
    pub fn new(bits: Bits) -> Rank {
        let mut before = Vec::with_capacity(bits.0.len());
        let mut sum = 0u32;
        for w in &bits.0 {
            before.push(sum);
            sum += w.count_ones();
        }
        Rank { bits, before }
    }

    /// The output index of survivor `id`.
    pub fn of(&self, id: u32) -> Option<u32> {
        let w = *self.bits.0.get((id >> 6) as usize)?;
        let below = w & ((1u64 << (id & 63)) - 1);
        (w >> (id & 63) & 1 == 1).then(|| self.before[(id >> 6) as usize] + below.count_ones())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::history::History;

    /// A closed sphere from a cube of `n x n` quads a side, with a little deterministic noise.
    fn sphere(n: i32) -> Mesh {
        let mut index = std::collections::HashMap::new();
        let mut p: Vec<[f32; 3]> = Vec::new();
        let mut id = |c: [i32; 3], p: &mut Vec<[f32; 3]>| -> u32 {
            *index.entry(c).or_insert_with(|| {
                let v = c.map(|x| 2.0 * x as f64 / n as f64 - 1.0);
                let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                let h = ((c[0] * 73856093) ^ (c[1] * 19349663) ^ (c[2] * 83492791)) as u32 % 1000;
                let r = 1.0 + 0.002 * (h as f64 / 1000.0 - 0.5);
                p.push(v.map(|x| (x / len * r) as f32));
                (p.len() - 1) as u32
            })
        };
        let mut t = Vec::new();
        for axis in 0..3 {
            for side in [0, n] {
                for i in 0..n {
                    for j in 0..n {
                        let at = |a: i32, b: i32| {
                            let mut c = [0; 3];
                            c[axis] = side;
                            c[(axis + 1) % 3] = a;
                            c[(axis + 2) % 3] = b;
                            c
                        };
                        let q = [at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)].map(|c| id(c, &mut p));
                        if side == 0 {
                            t.push([q[0], q[2], q[1]]);
                            t.push([q[0], q[3], q[2]]);
                        } else {
                            t.push([q[0], q[1], q[2]]);
                            t.push([q[0], q[2], q[3]]);
                        }
                    }
                }
            }
        }
        Mesh::new("sphere", p, None, None, t).unwrap()
    }

    struct MeshSource<'a>(&'a Mesh);

    impl CellSource for MeshSource<'_> {
        fn vertices(&self, f: &mut dyn FnMut(&[CellVertex]) -> Result<()>) -> Result<()> {
            let vs: Vec<CellVertex> = self
                .0
                .positions()
                .iter()
                .enumerate()
                .map(|(i, &position)| CellVertex {
                    id: i as u32,
                    position,
                    weight: 1,
                    ..CellVertex::default()
                })
                .collect();
            vs.chunks(1000).try_for_each(f)
        }
        fn triangles(&self, f: &mut dyn FnMut(&[CellTriangle]) -> Result<()>) -> Result<()> {
            let ts: Vec<CellTriangle> = self
                .0
                .triangles()
                .iter()
                .enumerate()
                .map(|(i, &v)| CellTriangle { v, source: i as u32 })
                .collect();
            ts.chunks(777).try_for_each(f)
        }
    }

    fn job<'a>(m: &Mesh, target: u64, cell_vertices: u64, memory: &'a MemoryBudget, dir: &'a Path) -> CellJob<'a> {
        let (lo, hi) = m.bounds();
        CellJob {
            mesh: CellMesh {
                name: "sphere".into(),
                vertex_count: m.vertex_count() as u32,
                has_normals: false,
                has_uvs: false,
                has_extras: false,
                bounds_min: lo,
                bounds_max: hi,
            },
            target,
            cell_vertices,
            memory,
            scratch: dir,
            importance: None,
            progress: None,
        }
    }

    /// Every undirected edge of `tris` with the number of faces on it.
    fn edge_uses(tris: &[[u32; 3]]) -> std::collections::HashMap<(u32, u32), u32> {
        let mut e = std::collections::HashMap::new();
        for t in tris {
            for c in 0..3 {
                let (a, b) = (t[c], t[(c + 1) % 3]);
                *e.entry((a.min(b), a.max(b))).or_insert(0) += 1;
            }
        }
        e
    }

    #[test]
    fn a_closed_mesh_reduced_in_cells_is_closed_at_its_target_and_its_history_replays_it() {
        let m = sphere(40); // 9,602 vertices
        let dir = tempfile::tempdir().unwrap();
        let memory = MemoryBudget::new(1 << 30);
        let target = 1000;
        let (bar, shown) = (crate::util::Progress::hidden(), std::sync::atomic::AtomicU64::new(0));
        let j = CellJob {
            progress: Some((&bar, &shown)),
            ..job(&m, target, 1500, &memory, dir.path())
        };
        let out = reduce(&j, &MeshSource(&m)).unwrap();
        let r = out.report.clone();
        // Progress: the original vertices, cell by cell, half in each pass (less the halves rounded down).
        let shown = shown.into_inner();
        let cells: usize = r.cells.iter().sum();
        assert!(
            shown <= m.vertex_count() as u64 && shown + cells as u64 >= m.vertex_count() as u64,
            "{shown}"
        );
        assert!(r.cells[0] >= 8 && r.cells.len() == 2, "{r:?}");
        assert!(r.pinned[0] > 0 && r.reached, "{r:?}");
        assert_eq!(r.vertices, target);

        let mut ids = Vec::new();
        out.vertices(&mut |vs| {
            ids.extend(vs.iter().map(|v| v.id));
            Ok(())
        })
        .unwrap();
        assert!(ids.windows(2).all(|w| w[0] < w[1]));
        let mut bits = Bits::new(m.vertex_count() as u32);
        ids.iter().for_each(|&id| bits.set(id));
        let rank = Rank::new(bits);
        let mut tris = Vec::new();
        let mut sources = Vec::new();
        out.triangles(&mut |ts| {
            for t in ts {
                tris.push(t.v.map(|g| rank.of(g).unwrap()));
                sources.push(t.source);
            }
            Ok(())
        })
        .unwrap();
        assert!(sources.windows(2).all(|w| w[0] < w[1]));
        // Closed: no crack along any cut.
        assert!(edge_uses(&tris).values().all(|&n| n == 2));
        assert_eq!(tris.len() as u64, 2 * target - 4);

        let (mut removed, mut kept) = (Vec::new(), Vec::new());
        out.pairs(&mut |ps| {
            removed.extend(ps.iter().map(|p| p[0]));
            kept.extend(ps.iter().map(|p| p[1]));
            Ok(())
        })
        .unwrap();
        let h = History::from_pairs(m.vertex_count(), removed, kept).unwrap();
        assert_eq!(h.survivors(), ids);
        let (replayed, _) = h.replay(&m).unwrap();
        assert_eq!(replayed.triangles(), &tris[..]);
        out.remove();
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "scratch files left");
    }

    #[test]
    fn a_mesh_that_fits_one_cell_is_reduced_as_in_memory() {
        let m = sphere(12);
        let dir = tempfile::tempdir().unwrap();
        let memory = MemoryBudget::new(1 << 30);
        let out = reduce(&job(&m, 200, 1 << 20, &memory, dir.path()), &MeshSource(&m)).unwrap();
        assert_eq!(out.report.cells, vec![1]);
        let whole = crate::decimate::simplify(&m, 200, &mut QuadricPriority);
        let mut pairs = Vec::new();
        out.pairs(&mut |ps| {
            pairs.extend_from_slice(ps);
            Ok(())
        })
        .unwrap();
        let expect: Vec<[u32; 2]> = whole.history.pairs().map(|(r, k)| [r, k]).collect();
        assert_eq!(pairs, expect);
        out.remove();
    }

    #[test]
    fn shares_add_up_and_follow_the_weights() {
        let (zero, big) = ([0u64; 4], [u64::MAX / 8; 4]);
        assert_eq!(shares(10, &[1, 1, 1], &zero[..3], &big[..3]), vec![4, 3, 3]);
        assert_eq!(shares(14, &[0, 10, 4], &zero[..3], &big[..3]), vec![1, 9, 4]);
        let s = shares(1000, &[3, 7, 11, 13], &zero, &big);
        assert_eq!(s.iter().sum::<u64>(), 1000);
        // What a part cannot take goes to the others, and what one must have comes from them.
        assert_eq!(shares(100, &[50, 50], &[0, 0], &[10, 1000]), vec![10, 90]);
        assert_eq!(shares(100, &[1, 1, 1], &[0, 0, 0], &[5, 5, 5]), vec![5, 5, 5]);
        assert_eq!(shares(9, &[2, 1, 1], &[0, 0, 0], &[2, 100, 100]), vec![2, 4, 3]);
        assert_eq!(shares(100, &[1, 1], &[70, 0], &[1000, 1000]), vec![70, 30]);
        assert_eq!(shares(10, &[1, 1], &[7, 7], &[9, 9]), vec![7, 7]);
        for total in 0..200 {
            let (lo, hi) = ([3u64, 0, 10, 1], [40u64, 5, 60, 90]);
            let s = shares(total, &[5, 1, 0, 9], &lo, &hi);
            assert!((0..4).all(|i| lo[i] <= s[i] && s[i] <= hi[i]), "{total}: {s:?}");
            assert_eq!(s.iter().sum::<u64>(), total.clamp(14, 195), "{total}: {s:?}");
        }
    }
}
