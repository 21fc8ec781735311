//! Topology of a mesh: position welding, vertex-to-face adjacency (CSR) and the vertex-kind table.
//!
//! The kinds are decided once, from the welded (position-level) topology, and say how a vertex may move
//! during decimation (ALGORITHM.md section 7):
//!
//! | kind | what it is | may collapse onto |
//! |---|---|---|
//! | Manifold | one closed fan of faces, one wedge | any neighbour |
//! | Border | one open fan (two open edges), one wedge | a border neighbour, along a border edge |
//! | Seam | one closed fan split into two attribute sectors (two wedges, two seam edges) | a neighbour along a seam edge |
//! | Complex | non-manifold: an edge with more than two faces, faces of opposite orientation on one edge, several fans | never moves |
//! | Locked | none of the above: seams meeting borders, three or more wedges, degenerate faces, unreferenced vertices | never moves |
//!
//! The reasoning follows meshoptimizer's classification: anything whose movement would need more than
//! "slide along one line" bookkeeping is locked rather than handled approximately. Other vertices may
//! still collapse onto Complex and Locked vertices.
//!
//! A mesh with inconsistently oriented faces therefore has Complex vertices along the flipped edges, and a
//! double-sided sheet (each face repeated with opposite winding) is entirely Complex: neither is a
//! 2-manifold, and a link-condition-based decimator has no safe move there.

use super::weld;
use super::Mesh;

/// How a vertex may move during decimation (module docs).
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum VertexKind {
    Manifold = 0,
    Border = 1,
    Seam = 2,
    Complex = 3,
    Locked = 4,
}

impl VertexKind {
    /// Whether a vertex of this kind may be the removed vertex of a collapse.
    pub fn can_move(self) -> bool {
        matches!(self, VertexKind::Manifold | VertexKind::Border | VertexKind::Seam)
    }

    /// Whether a vertex of kind `self` may collapse onto a vertex of kind `to` (kinds only; the edge and
    /// the neighbourhood are checked by the decimator). Collapsing A onto B must leave B of its kind.
    pub fn can_collapse_onto(self, to: VertexKind) -> bool {
        use VertexKind::*;
        match self {
            Manifold => true,
            Border => matches!(to, Border | Complex | Locked),
            Seam => matches!(to, Seam | Complex | Locked),
            Complex | Locked => false,
        }
    }
}

/// One face around a topological vertex `v`: the face and its corners after `v` in winding order,
/// as representatives (`x` the next, `y` the previous; the face is `v x y`). This is what both the
/// classification and the decimator's fan walks read, so neither looks up the face.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FanFace {
    pub f: u32,
    pub x: u32,
    pub y: u32,
}

impl FanFace {
    /// Whether the face has three distinct positions (`v` is the record's own vertex).
    #[inline]
    fn proper(&self, v: u32) -> bool {
        self.x != v && self.y != v && self.x != self.y
    }
}

/// The topology of one mesh (module docs). Topological vertices are named by their representative, the
/// first referenced vertex of their position (`remap[v] == v`).
#[derive(Clone, Debug)]
pub struct Topology {
    /// Representative of each vertex's position.
    pub remap: Vec<u32>,
    /// Next wedge of the same position, cyclically.
    pub wedge: Vec<u32>,
    /// CSR offsets into `fans`, one range per vertex; only representatives have faces.
    pub offsets: Vec<u32>,
    /// The faces incident to each topological vertex with their two other corners, faces increasing
    /// within each range. A face is listed once per distinct position among its corners.
    pub fans: Vec<FanFace>,
    /// Kind of each vertex (a wedge has the kind of its representative).
    pub kind: Vec<VertexKind>,
    /// Open edges as `(face, corner)`: the edge from corner `corner` to corner `corner + 1 (mod 3)` of
    /// `face` has no face on its other side. Each open edge is listed once.
    pub border_edges: Vec<(u32, u8)>,
    /// Faces whose corners do not lie at three distinct positions (their vertices are Locked).
    pub degenerate_faces: u64,
}

impl Topology {
    /// The topology of a mesh.
    pub fn of(mesh: &Mesh) -> Topology {
        Topology::new(mesh.positions(), mesh.triangles())
    }

    /// The topology of `triangles` over `positions` (indices must be in range, as in a [`Mesh`]).
    pub fn new(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Topology {
        let remap = weld::position_remap(positions, triangles);
        Topology::with_remap(positions, triangles, remap)
    }

    /// [`Topology::new`] with the weld already done: `remap` must equal
    /// [`weld::position_remap`]`(positions, triangles)` (e.g. the identity when every position is
    /// referenced by at most one vertex, as after merging position-only duplicates).
    pub fn with_remap(positions: &[[f32; 3]], triangles: &[[u32; 3]], remap: Vec<u32>) -> Topology {
        Topology::build(positions, triangles, remap, |_| 0)
    }

    /// [`Topology::with_remap`] with room in `fans` for `spare(records)` more records (the decimator
    /// appends merged fans to it), so taking it over does not reallocate and copy it.
    pub(crate) fn build(
        positions: &[[f32; 3]],
        triangles: &[[u32; 3]],
        remap: Vec<u32>,
        spare: impl Fn(usize) -> usize,
    ) -> Topology {
        let n = positions.len();
        let wedge = weld::wedge_ring(&remap);

        // Phase: adjacency. Count, prefix-sum, fill; a face is listed once per distinct position.
        let mut offsets = vec![0u32; n + 1];
        let mut kind = vec![VertexKind::Manifold; n];
        let used = weld::referenced(n, triangles);
        for (v, u) in used.iter().enumerate() {
            if !u {
                kind[v] = VertexKind::Locked;
            }
        }
        let mut degenerate_faces = 0u64;
        let reps = |t: &[u32; 3]| [remap[t[0] as usize], remap[t[1] as usize], remap[t[2] as usize]];
        for t in triangles {
            let r = reps(t);
            offsets[r[0] as usize + 1] += 1;
            if r[1] != r[0] {
                offsets[r[1] as usize + 1] += 1;
            }
            if r[2] != r[0] && r[2] != r[1] {
                offsets[r[2] as usize + 1] += 1;
            }
            if r[0] == r[1] || r[1] == r[2] || r[0] == r[2] {
                degenerate_faces += 1;
                for &x in &r {
                    kind[x as usize] = VertexKind::Locked;
                }
            }
        }
        for i in 0..n {
            offsets[i + 1] += offsets[i];
        }
        let mut fill = offsets.clone();
        let records = offsets[n] as usize;
        let mut fans = Vec::with_capacity(records + spare(records));
        fans.resize(records, FanFace { f: 0, x: 0, y: 0 });
        for (f, t) in triangles.iter().enumerate() {
            let r = reps(t);
            for k in 0..3 {
                if (k == 1 && r[1] == r[0]) || (k == 2 && (r[2] == r[0] || r[2] == r[1])) {
                    continue;
                }
                let slot = &mut fill[r[k] as usize];
                fans[*slot as usize] = FanFace {
                    f: f as u32,
                    x: r[(k + 1) % 3],
                    y: r[(k + 2) % 3],
                };
                *slot += 1;
            }
        }
        drop(fill);

        // Phase: classify, one topological vertex at a time, with scratch arrays reused across vertices.
        let mut c: Option<Classifier> = None;
        let mut border_edges = Vec::new();
        for p in 0..n as u32 {
            if remap[p as usize] != p || !used[p as usize] {
                continue;
            }
            let fs = &fans[offsets[p as usize] as usize..offsets[p as usize + 1] as usize];
            let at = Corners {
                p,
                tris: triangles,
                remap: &remap,
                multi: wedge[p as usize] != p,
            };
            let k = if fs.len() <= SMALL {
                classify_small(&at, fs, &mut border_edges)
            } else {
                c.get_or_insert_with(|| Classifier::new(n))
                    .classify(&at, fs, &mut border_edges)
            };
            if kind[p as usize] != VertexKind::Locked {
                kind[p as usize] = k;
            }
        }
        for v in 0..n {
            let r = remap[v] as usize;
            if r != v {
                kind[v] = kind[r];
            }
        }
        Topology {
            remap,
            wedge,
            offsets,
            fans,
            kind,
            border_edges,
            degenerate_faces,
        }
    }

    /// The fan records of topological vertex `v` (empty unless `v` is a representative).
    pub fn fan_of(&self, v: u32) -> &[FanFace] {
        &self.fans[self.offsets[v as usize] as usize..self.offsets[v as usize + 1] as usize]
    }

    /// The faces incident to topological vertex `v`, increasing (empty unless `v` is a representative).
    pub fn faces_of(&self, v: u32) -> impl Iterator<Item = u32> + '_ {
        self.fan_of(v).iter().map(|r| r.f)
    }

    /// Number of vertices of each kind, indexed by `VertexKind as usize` (representatives only).
    pub fn kind_counts(&self) -> [usize; 5] {
        let mut c = [0; 5];
        for (v, k) in self.kind.iter().enumerate() {
            if self.remap[v] == v as u32 {
                c[*k as usize] += 1;
            }
        }
        c
    }
}

/// Most faces around one vertex that [`classify_small`] takes.
const SMALL: usize = 24;

/// What a classifier needs beyond a vertex's fan records: the vertex, and the faces and weld to find
/// its wedge in a face (only read when the position has several wedges; otherwise the wedge is `p`)
/// and the corner an open edge starts at (only read for open edges).
struct Corners<'a> {
    p: u32,
    tris: &'a [[u32; 3]],
    remap: &'a [u32],
    multi: bool,
}

impl Corners<'_> {
    /// The first corner of face `f` at `p`'s position.
    fn corner(&self, f: u32) -> u8 {
        let t = &self.tris[f as usize];
        (0..3).find(|&c| self.remap[t[c] as usize] == self.p).unwrap_or(0) as u8
    }

    /// `p`'s wedge in face `f`.
    #[inline]
    fn wedge(&self, f: u32) -> u32 {
        if self.multi {
            self.tris[f as usize][self.corner(f) as usize]
        } else {
            self.p
        }
    }
}

/// [`Classifier::classify`] for a vertex of at most [`SMALL`] faces, with the same result and the same
/// open edges in the same order: the neighbour matching is done by comparisons within stack arrays
/// (a handful of faces), without the stamped scratch arrays and their random accesses.
fn classify_small(at: &Corners, fs: &[FanFace], border_edges: &mut Vec<(u32, u8)>) -> VertexKind {
    let mut out_ = [0u32; SMALL];
    let mut in_ = [0u32; SMALL];
    let mut wedge_ = [0u32; SMALL];
    let mut face_ = [0u32; SMALL];
    let mut k = 0;
    for r in fs.iter().take(SMALL) {
        if !r.proper(at.p) {
            continue;
        }
        out_[k] = r.x;
        in_[k] = r.y;
        wedge_[k] = at.wedge(r.f);
        face_[k] = r.f;
        k += 1;
    }
    let closed = match k {
        1..=8 => classify_closed::<8>(&out_, &in_, &wedge_, k),
        9..=16 => classify_closed::<16>(&out_, &in_, &wedge_, k),
        _ => None,
    };
    if let Some(kind) = closed {
        return kind;
    }
    let (out_, in_, wedge_) = (&out_[..k], &in_[..k], &wedge_[..k]);
    // The last face whose next corner is u (as the stamped version keeps it).
    let face_out = |u: u32| out_.iter().rposition(|&x| x == u);
    // The common case first: the next corners are distinct, the previous corners are distinct and each
    // is also a next corner, i.e. every neighbour is the next corner of one face and the previous corner
    // of one face (a closed fan, or several): every edge is manifold and no edge is open.
    let distinct = |a: &[u32]| (1..a.len()).all(|i| !a[..i].contains(&a[i]));
    let simple = in_.iter().all(|y| out_.contains(y)) && distinct(out_) && distinct(in_);
    let mut nb = [0u32; 2 * SMALL];
    let mut m = 0;
    if !simple {
        for i in 0..k {
            for u in [out_[i], in_[i]] {
                if !nb[..m].contains(&u) {
                    nb[m] = u;
                    m += 1;
                }
            }
        }
    }
    let nb = &nb[..m];
    let counts = nb.iter().map(|&u| {
        let n_out = out_.iter().filter(|&&x| x == u).count();
        (n_out, in_.iter().filter(|&&y| y == u).count())
    });
    let closed = match fan_edges(k, counts, |j| face_out(nb[j]), &face_, at, border_edges) {
        Ok(closed) => closed,
        Err(kind) => return kind,
    };
    let start = if closed {
        0
    } else {
        match (0..k).find(|&i| !in_.contains(&out_[i])) {
            Some(i) => i,
            None => return VertexKind::Complex,
        }
    };
    match walk_fan(k, start, |i| face_out(in_[i]), wedge_) {
        Some(wedge_changes) => fan_kind(wedge_, wedge_changes, closed),
        None => VertexKind::Complex,
    }
}

/// The edge part of both classifiers, from each neighbour's `(n_out, n_in)`: how many of the vertex's
/// `k` proper faces it is the next corner of, and the previous corner of. Every edge manifold and
/// either no open edge (`Ok(true)`, closed) or one at each end (`Ok(false)`); otherwise the kind
/// (`Err`: Locked without faces, Complex). Each outgoing open edge is recorded, from the face
/// `open_face(j)` (an index into `face_`) whose next corner is neighbour `j`.
fn fan_edges(
    k: usize,
    counts: impl Iterator<Item = (usize, usize)>,
    open_face: impl Fn(usize) -> Option<usize>,
    face_: &[u32],
    at: &Corners,
    border_edges: &mut Vec<(u32, u8)>,
) -> Result<bool, VertexKind> {
    let mut manifold_edges = true;
    let (mut open_out, mut open_in) = (0, 0);
    for (j, c) in counts.enumerate() {
        match c {
            (1, 1) => {}
            (1, 0) => {
                open_out += 1;
                if let Some(i) = open_face(j) {
                    border_edges.push((face_[i], at.corner(face_[i])));
                }
            }
            (0, 1) => open_in += 1,
            _ => manifold_edges = false,
        }
    }
    if k == 0 {
        return Err(VertexKind::Locked);
    }
    if !manifold_edges {
        return Err(VertexKind::Complex);
    }
    match (open_out, open_in) {
        (0, 0) => Ok(true),
        (1, 1) => Ok(false),
        _ => Err(VertexKind::Complex),
    }
}

/// Walk a vertex's `k` faces from face `start`, `next(i)` being the face after face `i` around the
/// vertex (`None` past an open end): the number of wedge changes on the way, or `None` when the walk
/// does not visit exactly the `k` faces (several fans share the vertex: a bowtie).
#[inline]
fn walk_fan(k: usize, start: usize, next: impl Fn(usize) -> Option<usize>, wedge_: &[u32]) -> Option<usize> {
    let mut i = start;
    let mut visited = 0usize;
    let mut wedge_changes = 0usize;
    loop {
        visited += 1;
        let Some(j) = next(i) else { break };
        if visited > k {
            break;
        }
        wedge_changes += (wedge_[j] != wedge_[i]) as usize;
        if j == start {
            break;
        }
        i = j;
    }
    (visited == k).then_some(wedge_changes)
}

/// The kind of a vertex whose faces form one fan (closed or open), from the wedges of its faces in any
/// order and the number of wedge changes walking around the fan: one wedge is Manifold (closed) or
/// Border (open); two, changing twice around a closed fan, a Seam; anything else is Locked.
fn fan_kind(wedge_: &[u32], wedge_changes: usize, closed: bool) -> VertexKind {
    let w0 = wedge_[0];
    let mut wedges = 1;
    let mut w1 = w0;
    for &w in wedge_ {
        if w != w0 && w != w1 {
            if w1 != w0 {
                wedges = 3;
                break;
            }
            w1 = w;
            wedges = 2;
        }
    }
    match (wedges, closed) {
        (1, true) => VertexKind::Manifold,
        (1, false) => VertexKind::Border,
        (2, true) if wedge_changes == 2 => VertexKind::Seam,
        _ => VertexKind::Locked,
    }
}

/// The usual vertex, branch-light: at most `N` (8 or 16) faces, each previous corner the next corner of exactly
/// one face and no two previous corners equal (then every neighbour is the next corner of one face and
/// the previous corner of one, so every edge is manifold and none is open). `None` when that does not
/// hold (the general path decides). Same result as [`classify_small`].
fn classify_closed<const N: usize>(out_: &[u32], in_: &[u32], wedge_: &[u32], k: usize) -> Option<VertexKind> {
    let mut o = [u32::MAX; N];
    let mut n = [u32::MAX - 1; N];
    o[..k].copy_from_slice(&out_[..k]);
    n[..k].copy_from_slice(&in_[..k]);
    let mut next = [0u8; N];
    let mut ok = true;
    for i in 0..k {
        let y = n[i];
        let mut mo = 0u32;
        let mut mi = 0u32;
        for j in 0..N {
            mo |= ((o[j] == y) as u32) << j;
            mi |= ((n[j] == y) as u32) << j;
        }
        // Exactly one bit each (no popcnt instruction on baseline x86-64).
        ok &= mo.is_power_of_two() & mi.is_power_of_two();
        next[i] = (mo.trailing_zeros() as usize % N) as u8;
    }
    if !ok {
        return None;
    }
    // One closed fan (or several, a bowtie); from face 0 around.
    Some(match walk_fan(k, 0, |i| Some(next[i] as usize), wedge_) {
        Some(wedge_changes) => fan_kind(&wedge_[..k], wedge_changes, true),
        None => VertexKind::Complex,
    })
}

/// Scratch state for classifying one vertex: its neighbours, found through a stamp array so each
/// vertex costs time linear in its face count.
struct Classifier {
    stamp: Vec<u32>,
    slot: Vec<u32>,
    epoch: u32,
    nb: Vec<u32>,
    n_out: Vec<u32>,
    n_in: Vec<u32>,
    face_out: Vec<u32>,
    out_: Vec<u32>,
    in_: Vec<u32>,
    wedge_: Vec<u32>,
    face_: Vec<u32>,
}

impl Classifier {
    fn new(n: usize) -> Classifier {
        Classifier {
            stamp: vec![0; n],
            slot: vec![0; n],
            epoch: 0,
            nb: Vec::new(),
            n_out: Vec::new(),
            n_in: Vec::new(),
            face_out: Vec::new(),
            out_: Vec::new(),
            in_: Vec::new(),
            wedge_: Vec::new(),
            face_: Vec::new(),
        }
    }

    fn slot_of(&mut self, x: u32) -> usize {
        let xi = x as usize;
        if self.stamp[xi] != self.epoch {
            self.stamp[xi] = self.epoch;
            self.slot[xi] = self.nb.len() as u32;
            self.nb.push(x);
            self.n_out.push(0);
            self.n_in.push(0);
            self.face_out.push(u32::MAX);
        }
        self.slot[xi] as usize
    }

    fn classify(&mut self, at: &Corners, fs: &[FanFace], border_edges: &mut Vec<(u32, u8)>) -> VertexKind {
        self.epoch = self.epoch.wrapping_add(1);
        if self.epoch == 0 {
            self.stamp.iter_mut().for_each(|s| *s = u32::MAX);
            self.epoch = 1;
        }
        self.nb.clear();
        self.n_out.clear();
        self.n_in.clear();
        self.face_out.clear();
        self.out_.clear();
        self.in_.clear();
        self.wedge_.clear();
        self.face_.clear();
        for r in fs {
            if !r.proper(at.p) {
                continue;
            }
            let (x, y) = (r.x, r.y);
            let i = self.out_.len() as u32;
            self.out_.push(x);
            self.in_.push(y);
            self.wedge_.push(at.wedge(r.f));
            self.face_.push(r.f);
            let sx = self.slot_of(x);
            self.n_out[sx] += 1;
            self.face_out[sx] = i;
            let sy = self.slot_of(y);
            self.n_in[sy] += 1;
        }
        let k = self.out_.len();
        let counts = (0..self.nb.len()).map(|s| (self.n_out[s] as usize, self.n_in[s] as usize));
        let open_face = |s: usize| Some(self.face_out[s] as usize);
        let closed = match fan_edges(k, counts, open_face, &self.face_, at, border_edges) {
            Ok(closed) => closed,
            Err(kind) => return kind,
        };
        // Walk the fan: from face i (p -> out_i ... in_i -> p) the next face around p is the one whose
        // outgoing edge is p -> in_i.
        let start = if closed {
            0
        } else {
            match (0..k).find(|&i| self.n_in[self.slot[self.out_[i] as usize] as usize] == 0) {
                Some(i) => i,
                None => return VertexKind::Complex,
            }
        };
        let next = |i: usize| {
            let j = self.face_out[self.slot[self.in_[i] as usize] as usize];
            (j != u32::MAX).then_some(j as usize)
        };
        match walk_fan(k, start, next, &self.wedge_) {
            Some(wedge_changes) => fan_kind(&self.wedge_, wedge_changes, closed),
            None => VertexKind::Complex,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use VertexKind::*;

    /// Both classifiers agree (kinds and open edges, in order) on every vertex of `t`.
    fn classifiers_agree(p: &[[f32; 3]], t: &[[u32; 3]]) {
        let topo = Topology::new(p, t);
        let mut c = Classifier::new(p.len());
        for v in 0..p.len() as u32 {
            if topo.remap[v as usize] != v || topo.fan_of(v).is_empty() {
                continue;
            }
            let at = Corners {
                p: v,
                tris: t,
                remap: &topo.remap,
                multi: topo.wedge[v as usize] != v,
            };
            let (mut e1, mut e2) = (Vec::new(), Vec::new());
            let k1 = c.classify(&at, topo.fan_of(v), &mut e1);
            let k2 = classify_small(&at, topo.fan_of(v), &mut e2);
            assert_eq!((k1, &e1), (k2, &e2), "vertex {v}");
        }
    }

    #[test]
    fn small_classifier_matches_the_general_one() {
        let (p, t) = grid3();
        classifiers_agree(&p, &t);
        // Bowtie, non-manifold edge, flipped face, duplicated face.
        let p = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [-1.0, 0.0, 0.0],
            [-1.0, -1.0, 0.0],
            [0.0, 0.0, 1.0],
        ];
        classifiers_agree(&p, &[[0, 1, 2], [0, 3, 4]]);
        classifiers_agree(&p, &[[0, 1, 2], [1, 0, 3], [0, 1, 4]]);
        classifiers_agree(&p, &[[0, 1, 2], [0, 2, 3], [0, 4, 3], [0, 4, 1]]);
        classifiers_agree(&p, &[[0, 1, 2], [0, 2, 1], [0, 1, 5]]);
        // A closed octahedron-like fan and two closed fans through one vertex.
        let mut p = vec![[0.0f32; 3]; 9];
        for (i, q) in p.iter_mut().enumerate() {
            *q = [i as f32, (i * i) as f32, 0.5 * i as f32];
        }
        let fan =
            |c: u32, r: &[u32]| -> Vec<[u32; 3]> { (0..r.len()).map(|i| [c, r[i], r[(i + 1) % r.len()]]).collect() };
        classifiers_agree(&p, &fan(0, &[1, 2, 3, 4, 5]));
        let mut two = fan(0, &[1, 2, 3]);
        two.extend(fan(0, &[4, 5, 6, 7]));
        classifiers_agree(&p, &two);
    }

    /// A 3x3-vertex grid in the plane z = 0 (4 quads, 8 triangles); vertex 4 is the centre.
    pub(crate) fn grid3() -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let mut p = Vec::new();
        for y in 0..3 {
            for x in 0..3 {
                p.push([x as f32, y as f32, 0.0]);
            }
        }
        let mut t = Vec::new();
        for y in 0..2u32 {
            for x in 0..2u32 {
                let a = y * 3 + x;
                t.push([a, a + 1, a + 4]);
                t.push([a, a + 4, a + 3]);
            }
        }
        (p, t)
    }

    #[test]
    fn grid_kinds_and_border_edges() {
        let (p, t) = grid3();
        let topo = Topology::new(&p, &t);
        assert_eq!(topo.kind[4], Manifold);
        for v in [0, 1, 2, 3, 5, 6, 7, 8] {
            assert_eq!(topo.kind[v], Border, "vertex {v}");
        }
        assert_eq!(topo.border_edges.len(), 8);
        assert_eq!(topo.faces_of(4).count(), 6);
        assert_eq!(topo.faces_of(0).collect::<Vec<_>>(), [0, 1]);
        // Vertex 0's faces are 0 1 4 and 0 4 3: corners after it in winding order.
        assert_eq!(
            topo.fan_of(0),
            &[FanFace { f: 0, x: 1, y: 4 }, FanFace { f: 1, x: 4, y: 3 }]
        );
    }

    #[test]
    fn tetrahedron_is_manifold() {
        let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let t = vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]];
        let topo = Topology::new(&p, &t);
        assert!(topo.kind.iter().all(|&k| k == Manifold));
        assert!(topo.border_edges.is_empty());
    }

    #[test]
    fn bowtie_and_non_manifold_edges_are_complex() {
        // Two triangles sharing only vertex 0.
        let p = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [-1.0, 0.0, 0.0],
            [-1.0, -1.0, 0.0],
        ];
        let topo = Topology::new(&p, &[[0, 1, 2], [0, 3, 4]]);
        assert_eq!(topo.kind[0], Complex);
        assert_eq!(topo.kind[1], Border);
        // Three faces on edge 0-1.
        let p = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, -1.0, 0.0],
            [0.0, 0.0, 1.0],
        ];
        let topo = Topology::new(&p, &[[0, 1, 2], [1, 0, 3], [0, 1, 4]]);
        assert_eq!(topo.kind[0], Complex);
        assert_eq!(topo.kind[1], Complex);
        assert_eq!(topo.kind[2], Border);
    }

    #[test]
    fn seams_wedges_and_locks() {
        // The 3x3 grid with its middle column of vertices (1, 4, 7) split into two wedges each: the left
        // faces use 1, 4, 7 and the right faces use copies 9, 10, 11. Vertex 4 is a seam vertex; 1 and 7
        // are on the border as well, so they are locked.
        let (mut p, t) = grid3();
        p.push(p[1]);
        p.push(p[4]);
        p.push(p[7]);
        let copy = |v: u32| match v {
            1 => 9,
            4 => 10,
            7 => 11,
            v => v,
        };
        let t: Vec<[u32; 3]> = t
            .iter()
            .map(|tri| {
                let right = tri.iter().any(|&v| v % 3 == 2);
                if right {
                    [copy(tri[0]), copy(tri[1]), copy(tri[2])]
                } else {
                    *tri
                }
            })
            .collect();
        let topo = Topology::new(&p, &t);
        assert_eq!(topo.remap[10], 4);
        assert_eq!(topo.wedge[4], 10);
        assert_eq!(topo.kind[4], Seam);
        assert_eq!(topo.kind[10], Seam);
        assert_eq!(topo.kind[1], Locked);
        assert_eq!(topo.kind[0], Border);
        assert_eq!(topo.kind_counts()[Seam as usize], 1);
    }

    #[test]
    fn degenerate_faces_lock_their_vertices() {
        let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]];
        let topo = Topology::new(&p, &[[0, 1, 2], [3, 1, 0]]);
        assert_eq!(topo.degenerate_faces, 1);
        assert_eq!(topo.kind[0], Locked);
        assert_eq!(topo.kind[1], Locked);
        assert_eq!(topo.kind[2], Border);
        assert_eq!(topo.faces_of(0).collect::<Vec<_>>(), [0, 1]);
    }
}
