//! The symmetric Hausdorff distance between two triangle meshes, estimated from points sampled uniformly
//! by area on both surfaces (plus the first mesh's vertices), with nearest-point queries through a uniform
//! grid of triangles. Shared by the benchmarks (`#[path]` module of `bench_decimate` and `bench_cells`).

use glam::DVec3;
use meshlight::mesh::{closest_point_on_triangle, Mesh};

type V3 = [f64; 3];

fn v(p: [f32; 3]) -> V3 {
    [p[0] as f64, p[1] as f64, p[2] as f64]
}
fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn madd(a: V3, b: V3, s: f64) -> V3 {
    [a[0] + b[0] * s, a[1] + b[1] * s, a[2] + b[2] * s]
}

/// Squared distance from p to triangle abc.
fn dist2_triangle(p: V3, a: V3, b: V3, c: V3) -> f64 {
    let d = DVec3::from(p) - closest_point_on_triangle(DVec3::from(p), [a, b, c].map(DVec3::from));
    d.dot(d)
}

/// A uniform grid of triangles for nearest-triangle queries.
struct Grid<'a> {
    pos: &'a [[f32; 3]],
    tris: &'a [[u32; 3]],
    lo: V3,
    cell: f64,
    dims: [i64; 3],
    start: Vec<u32>,
    items: Vec<u32>,
    stamp: Vec<u32>,
    epoch: u32,
}

impl<'a> Grid<'a> {
    fn new(pos: &'a [[f32; 3]], tris: &'a [[u32; 3]], lo: V3, hi: V3) -> Grid<'a> {
        let area: f64 = tris
            .iter()
            .map(|t| {
                let n = cross(
                    sub(v(pos[t[1] as usize]), v(pos[t[0] as usize])),
                    sub(v(pos[t[2] as usize]), v(pos[t[0] as usize])),
                );
                dot(n, n).sqrt() / 2.0
            })
            .sum();
        let ext = sub(hi, lo);
        let mut cell = (area / tris.len().max(1) as f64).sqrt() * 1.5;
        let max_ext = ext[0].max(ext[1]).max(ext[2]).max(1e-30);
        cell = cell.max(max_ext / 400.0).max(1e-30);
        let dims = [
            ((ext[0] / cell) as i64 + 1).max(1),
            ((ext[1] / cell) as i64 + 1).max(1),
            ((ext[2] / cell) as i64 + 1).max(1),
        ];
        let ncell = (dims[0] * dims[1] * dims[2]) as usize;
        let mut g = Grid {
            pos,
            tris,
            lo,
            cell,
            dims,
            start: vec![0; ncell + 1],
            items: Vec::new(),
            stamp: vec![0; tris.len()],
            epoch: 0,
        };
        for pass in 0..2 {
            if pass == 1 {
                for i in 0..ncell {
                    g.start[i + 1] += g.start[i];
                }
                g.items = vec![0; g.start[ncell] as usize];
            }
            let mut fill = g.start.clone();
            for (ti, t) in tris.iter().enumerate() {
                let (a, b) = g.tri_cells(t);
                for x in a[0]..=b[0] {
                    for y in a[1]..=b[1] {
                        for z in a[2]..=b[2] {
                            let c = g.index([x, y, z]);
                            if pass == 0 {
                                g.start[c + 1] += 1;
                            } else {
                                g.items[fill[c] as usize] = ti as u32;
                                fill[c] += 1;
                            }
                        }
                    }
                }
            }
        }
        g
    }

    fn cell_of(&self, p: V3) -> [i64; 3] {
        let mut c = [0i64; 3];
        for k in 0..3 {
            c[k] = (((p[k] - self.lo[k]) / self.cell) as i64).clamp(0, self.dims[k] - 1);
        }
        c
    }

    fn tri_cells(&self, t: &[u32; 3]) -> ([i64; 3], [i64; 3]) {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for &i in t {
            let p = v(self.pos[i as usize]);
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        (self.cell_of(lo), self.cell_of(hi))
    }

    fn index(&self, c: [i64; 3]) -> usize {
        ((c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0]) as usize
    }

    /// Distance from p (inside the grid's box) to the nearest triangle.
    fn nearest(&mut self, p: V3) -> f64 {
        self.epoch += 1;
        let c = self.cell_of(p);
        let mut best = f64::INFINITY;
        let max_r = self.dims[0].max(self.dims[1]).max(self.dims[2]);
        for r in 0..=max_r {
            for x in (c[0] - r).max(0)..=(c[0] + r).min(self.dims[0] - 1) {
                for y in (c[1] - r).max(0)..=(c[1] + r).min(self.dims[1] - 1) {
                    for z in (c[2] - r).max(0)..=(c[2] + r).min(self.dims[2] - 1) {
                        let shell = (x - c[0]).abs().max((y - c[1]).abs()).max((z - c[2]).abs());
                        if shell != r {
                            continue;
                        }
                        let ci = self.index([x, y, z]);
                        for k in self.start[ci] as usize..self.start[ci + 1] as usize {
                            let ti = self.items[k] as usize;
                            if self.stamp[ti] == self.epoch {
                                continue;
                            }
                            self.stamp[ti] = self.epoch;
                            let t = self.tris[ti];
                            let d = dist2_triangle(
                                p,
                                v(self.pos[t[0] as usize]),
                                v(self.pos[t[1] as usize]),
                                v(self.pos[t[2] as usize]),
                            );
                            best = best.min(d);
                        }
                    }
                }
            }
            // Every cell of a later shell is at least r cells away from p's cell.
            if best.is_finite() && best.sqrt() <= r as f64 * self.cell {
                break;
            }
        }
        best.sqrt()
    }
}

/// Points uniformly distributed by area on a mesh (deterministic).
fn sample(pos: &[[f32; 3]], tris: &[[u32; 3]], n: usize, seed: u64) -> Vec<V3> {
    let mut cum = Vec::with_capacity(tris.len());
    let mut total = 0.0;
    for t in tris {
        let n = cross(
            sub(v(pos[t[1] as usize]), v(pos[t[0] as usize])),
            sub(v(pos[t[2] as usize]), v(pos[t[0] as usize])),
        );
        total += dot(n, n).sqrt();
        cum.push(total);
    }
    let mut s = seed | 1;
    let mut rnd = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut out = Vec::with_capacity(n);
    if tris.is_empty() {
        return out;
    }
    for _ in 0..n {
        let x = rnd() * total;
        let i = cum.partition_point(|&c| c < x).min(tris.len() - 1);
        let t = tris[i];
        let (a, b, c) = (v(pos[t[0] as usize]), v(pos[t[1] as usize]), v(pos[t[2] as usize]));
        let (r1, r2) = (rnd().sqrt(), rnd());
        let p = madd(madd(a, sub(b, a), r1 * (1.0 - r2)), sub(c, a), r1 * r2);
        out.push(p);
    }
    out
}

/// Symmetric Hausdorff distance between `orig` and the mesh (pos, tris): (mean, max) over both directions.
pub fn hausdorff(orig: &Mesh, pos: &[[f32; 3]], tris: &[[u32; 3]], n: usize) -> (f64, f64) {
    let (lo, hi) = orig.bounds();
    let (mut lo, mut hi) = (v(lo), v(hi));
    for t in tris {
        for &i in t {
            let p = v(pos[i as usize]);
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
    }
    // Original -> result: area samples plus (up to a million of) the original's vertices.
    let mut a = sample(orig.positions(), orig.triangles(), n, 1);
    let step = (orig.vertex_count() / 1_000_000).max(1);
    a.extend(orig.positions().iter().step_by(step).map(|&p| v(p)));
    let mut g = Grid::new(pos, tris, lo, hi);
    let (mut sum_a, mut max_a) = (0.0, 0.0f64);
    let worst = std::env::var_os("BENCH_WORST").is_some();
    for &p in &a {
        let d = g.nearest(p);
        sum_a += d;
        if worst && d > max_a {
            eprintln!("  original -> result: {d:.3e} at {p:?}");
        }
        max_a = max_a.max(d);
    }
    let b = sample(pos, tris, n, 2);
    let mut g = Grid::new(orig.positions(), orig.triangles(), lo, hi);
    let (mut sum_b, mut max_b) = (0.0, 0.0f64);
    for &p in &b {
        let d = g.nearest(p);
        sum_b += d;
        if worst && d > max_b {
            eprintln!("  result -> original: {d:.3e} at {p:?}");
        }
        max_b = max_b.max(d);
    }
    let mean = 0.5 * (sum_a / a.len().max(1) as f64 + sum_b / b.len().max(1) as f64);
    (mean, max_a.max(max_b))
}
