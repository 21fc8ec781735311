//! Engine tests: exact outcomes on tiny drawn meshes, and properties on generated grids, spheres, tori
//! and seamed cubes.

use std::collections::HashMap;

use proptest::prelude::*;

use super::*;
use crate::mesh::{weld, Mesh, Topology, VertexKind};

fn mesh(p: Vec<[f32; 3]>, t: Vec<[u32; 3]>) -> Mesh {
    Mesh::new("test", p, None, None, t).unwrap()
}

/// xorshift; tests must not depend on a random crate's stream.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// An nx x ny quad grid in [0, nx] x [0, ny], split into triangles, z = amplitude * noise.
pub(crate) fn grid(nx: u32, ny: u32, amplitude: f32, seed: u64) -> Mesh {
    let mut r = Rng(seed | 1);
    let mut p = Vec::new();
    for y in 0..=ny {
        for x in 0..=nx {
            p.push([x as f32, y as f32, amplitude * r.next()]);
        }
    }
    let mut t = Vec::new();
    let w = nx + 1;
    for y in 0..ny {
        for x in 0..nx {
            let a = y * w + x;
            if (x + y) % 2 == 0 {
                t.push([a, a + 1, a + w + 1]);
                t.push([a, a + w + 1, a + w]);
            } else {
                t.push([a, a + 1, a + w]);
                t.push([a + 1, a + w + 1, a + w]);
            }
        }
    }
    mesh(p, t)
}

/// An icosahedron subdivided `levels` times, on the unit sphere (10 * 4^levels + 2 vertices).
pub(crate) fn icosphere(levels: u32, noise: f32, seed: u64) -> Mesh {
    let g = (1.0 + 5f64.sqrt()) / 2.0;
    let mut p: Vec<[f64; 3]> = vec![
        [-1.0, g, 0.0],
        [1.0, g, 0.0],
        [-1.0, -g, 0.0],
        [1.0, -g, 0.0],
        [0.0, -1.0, g],
        [0.0, 1.0, g],
        [0.0, -1.0, -g],
        [0.0, 1.0, -g],
        [g, 0.0, -1.0],
        [g, 0.0, 1.0],
        [-g, 0.0, -1.0],
        [-g, 0.0, 1.0],
    ];
    let mut t: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..levels {
        let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
        let mut nt = Vec::new();
        for tri in &t {
            let mut m = [0u32; 3];
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                let key = (a.min(b), a.max(b));
                m[k] = *mid.entry(key).or_insert_with(|| {
                    let (pa, pb) = (p[a as usize], p[b as usize]);
                    p.push([(pa[0] + pb[0]) / 2.0, (pa[1] + pb[1]) / 2.0, (pa[2] + pb[2]) / 2.0]);
                    (p.len() - 1) as u32
                });
            }
            nt.push([tri[0], m[0], m[2]]);
            nt.push([tri[1], m[1], m[0]]);
            nt.push([tri[2], m[2], m[1]]);
            nt.push([m[0], m[1], m[2]]);
        }
        t = nt;
    }
    let mut r = Rng(seed | 1);
    let p = p
        .iter()
        .map(|q| {
            let l = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
            let s = (1.0 + noise as f64 * (r.next() as f64 - 0.5)) / l;
            [(q[0] * s) as f32, (q[1] * s) as f32, (q[2] * s) as f32]
        })
        .collect();
    mesh(p, t)
}

/// A torus with `n` segments around the ring and `m` around the tube (closed, genus 1, welded).
pub(crate) fn torus(n: u32, m: u32, noise: f32, seed: u64) -> Mesh {
    let mut r = Rng(seed | 1);
    let mut p = Vec::new();
    for i in 0..n {
        for j in 0..m {
            let u = i as f32 / n as f32 * std::f32::consts::TAU;
            let v = j as f32 / m as f32 * std::f32::consts::TAU;
            let rr = 0.35 * (1.0 + noise * (r.next() - 0.5));
            p.push([
                (1.0 + rr * v.cos()) * u.cos(),
                (1.0 + rr * v.cos()) * u.sin(),
                rr * v.sin(),
            ]);
        }
    }
    let id = |i: u32, j: u32| (i % n) * m + (j % m);
    let mut t = Vec::new();
    for i in 0..n {
        for j in 0..m {
            t.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            t.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    mesh(p, t)
}

/// A cube [0,1]^3 whose six faces are separate n x n charts with their own vertices and texture
/// coordinates: every cube edge is an attribute seam, every cube corner has three wedges. Vertex
/// positions on shared edges are computed by the same expression, so they are bit-identical.
pub(crate) fn seamed_cube(n: u32, bulge: f32) -> (Mesh, Vec<u32>) {
    let mut p = Vec::new();
    let mut uv = Vec::new();
    let mut chart = Vec::new();
    let mut t = Vec::new();
    let c = |i: u32| i as f32 / n as f32;
    for face in 0..6u32 {
        let base = p.len() as u32;
        for j in 0..=n {
            for i in 0..=n {
                let (a, b) = (c(i), c(j));
                // A bump in the middle of each face so decimation has something to keep.
                let h = bulge * (a * (1.0 - a) * b * (1.0 - b)) * 16.0;
                let q = match face {
                    0 => [a, b, -h],
                    1 => [b, a, 1.0 + h],
                    2 => [-h, a, b],
                    3 => [1.0 + h, b, a],
                    4 => [b, -h, a],
                    _ => [a, 1.0 + h, b],
                };
                p.push(q);
                uv.push([face as f32 + a, b]);
                chart.push(face);
            }
        }
        let w = n + 1;
        for j in 0..n {
            for i in 0..n {
                let v = base + j * w + i;
                // Each face's (a, b) -> xyz map is chosen so that this winding faces outwards.
                t.push([v, v + w, v + w + 1]);
                t.push([v, v + w + 1, v + 1]);
            }
        }
    }
    (Mesh::new("cube", p, None, Some(uv), t).unwrap(), chart)
}

fn tetrahedron() -> Mesh {
    mesh(
        vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]],
    )
}

/// Directed position-level edges of a mesh and how often each occurs.
fn directed_edges(m: &Mesh) -> HashMap<(u32, u32), u32> {
    let remap = weld::position_remap(m.positions(), m.triangles());
    let mut e = HashMap::new();
    for t in m.triangles() {
        for k in 0..3 {
            let a = remap[t[k] as usize];
            let b = remap[t[(k + 1) % 3] as usize];
            *e.entry((a, b)).or_insert(0) += 1;
        }
    }
    e
}

fn is_closed_manifold(m: &Mesh) -> bool {
    let e = directed_edges(m);
    e.iter().all(|(&(a, b), &n)| n == 1 && e.get(&(b, a)) == Some(&1))
}

fn area2(m: &Mesh, t: &[u32; 3]) -> f64 {
    let p = |i: u32| quadric::f64x3(m.positions()[i as usize]);
    let n = quadric::cross(quadric::sub(p(t[1]), p(t[0])), quadric::sub(p(t[2]), p(t[0])));
    quadric::dot(n, n).sqrt()
}

/// Everything that must hold for any result.
fn check_result(orig: &Mesh, s: &Simplified, target: usize) {
    let out = &s.mesh;
    // Valid indices, distinct corners (Mesh::new checks both).
    let (p, n, uv, t) = out.clone().into_parts();
    Mesh::new("check", p, n, uv, t).unwrap();
    assert_eq!(s.report.vertices, out.vertex_count());
    assert_eq!(s.report.triangles, out.triangle_count());
    for t in out.triangles() {
        assert!(area2(out, t) > 0.0, "degenerate triangle {t:?}");
    }
    // Manifold stays manifold; closed stays closed.
    let orig_edges = directed_edges(orig);
    if orig_edges.values().all(|&c| c == 1) {
        let e = directed_edges(out);
        assert!(e.values().all(|&c| c == 1), "a directed edge occurs twice");
        for (&(a, b), _) in e.iter() {
            let undirected = 1 + e.contains_key(&(b, a)) as u32;
            assert!(undirected <= 2);
        }
    }
    if is_closed_manifold(orig) {
        assert!(is_closed_manifold(out), "closed mesh opened");
    }
    // Target reached, or a reason why not.
    match s.report.stop {
        StopReason::TargetReached => assert!(out.vertex_count() <= target),
        StopReason::NoLegalCollapse => assert!(out.vertex_count() > target),
    }
    // History: replay gives the proxy, chains end at proxy vertices, values map back.
    let h = &s.history;
    h.validate().unwrap();
    assert_eq!(h.original_vertex_count(), orig.vertex_count());
    assert_eq!(h.proxy_vertex_count(), out.vertex_count());
    let (replayed, src) = h.replay(orig).unwrap();
    assert_eq!(&replayed, out);
    assert_eq!(src, s.triangle_source);
    let survivors = h.survivors();
    let reps = h.representatives();
    let pmap = h.proxy_map();
    for v in 0..orig.vertex_count() {
        let pv = pmap[v] as usize;
        assert_eq!(survivors[pv], reps[v]);
        assert_eq!(out.positions()[pv], orig.positions()[reps[v] as usize]);
    }
    let values: Vec<f32> = (0..out.vertex_count()).map(|i| i as f32).collect();
    let mapped = h.map_to_original(&values).unwrap();
    for (v, &m) in mapped.iter().enumerate() {
        assert_eq!(m, pmap[v] as f32);
    }
    for (i, &s) in survivors.iter().enumerate() {
        assert_eq!(pmap[s as usize], i as u32, "a survivor maps to itself");
    }
}

#[test]
fn a_flipping_collapse_is_refused() {
    // Centre 0 with a closed fan 1..5; moving 0 onto 1 would turn face (0, 2, 3) over.
    let m = mesh(
        vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.5, 0.1, 0.0],
            [0.0, 1.0, 0.0],
            [-1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0],
        ],
        vec![[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5], [0, 5, 1]],
    );
    assert_eq!(Topology::of(&m).kind[0], VertexKind::Manifold);
    assert!(!engine::legal(&m, 0, 1));
    assert!(engine::legal(&m, 0, 4));
    // Border vertices only slide along the border: 1 -> 0 crosses the inside.
    assert!(!engine::legal(&m, 1, 0));
    // Sliding 4 along the border onto 5 would make face (0, 3, 4) a zero-area sliver.
    assert!(!engine::legal(&m, 4, 5));
}

#[test]
fn a_flat_grid_keeps_its_outline() {
    let g = grid(8, 8, 0.0, 1);
    let s = simplify(&g, 4, &mut QuadricPriority);
    check_result(&g, &s, 4);
    let out = &s.mesh;
    for corner in [[0.0, 0.0, 0.0], [8.0, 0.0, 0.0], [0.0, 8.0, 0.0], [8.0, 8.0, 0.0]] {
        assert!(out.positions().contains(&corner), "corner {corner:?} lost");
    }
    let area: f64 = out.triangles().iter().map(|t| area2(out, t) / 2.0).sum();
    assert!((area - 64.0).abs() < 1e-9, "area {area}");
    // The open edges still make up the square's perimeter.
    let e = directed_edges(out);
    let perimeter: f64 = e
        .keys()
        .filter(|&&(a, b)| !e.contains_key(&(b, a)))
        .map(|&(a, b)| {
            let (p, q) = (out.positions()[a as usize], out.positions()[b as usize]);
            (((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)) as f64).sqrt()
        })
        .sum();
    assert!((perimeter - 32.0).abs() < 1e-9, "perimeter {perimeter}");
    assert_eq!(out.vertex_count(), 4, "{:?}", s.report);
    assert_eq!(out.triangle_count(), 2);
}

#[test]
fn seams_move_together_and_the_cube_stays_watertight() {
    let (cube, chart) = seamed_cube(6, 0.3);
    let topo = Topology::of(&cube);
    let counts = topo.kind_counts();
    assert_eq!(counts[VertexKind::Locked as usize], 8, "cube corners have three wedges");
    assert_eq!(counts[VertexKind::Seam as usize], 12 * 5);
    for target in [200, 60, 20, 0] {
        let s = simplify(&cube, target, &mut QuadricPriority);
        check_result(&cube, &s, target);
        assert!(is_closed_manifold(&s.mesh), "cracked at target {target}");
        // Every triangle stays inside one chart: the wedges of a seam vertex moved together.
        let survivors = s.history.survivors();
        for t in s.mesh.triangles() {
            let c: Vec<u32> = t.iter().map(|&v| chart[survivors[v as usize] as usize]).collect();
            assert!(c[0] == c[1] && c[1] == c[2], "triangle {t:?} spans charts {c:?}");
        }
        if target == 0 {
            assert_eq!(s.report.stop, StopReason::NoLegalCollapse);
            // The eight corners are locked and all 24 of their wedges survive.
            assert!(s.mesh.vertex_count() >= 24);
        }
    }
}

#[test]
fn a_tetrahedron_is_stuck() {
    let t = tetrahedron();
    let s = simplify(&t, 0, &mut QuadricPriority);
    assert_eq!(s.report.stop, StopReason::NoLegalCollapse);
    assert_eq!(s.mesh.vertex_count(), 4);
    assert_eq!(s.mesh.triangle_count(), 4);
    assert!(s.history.is_empty());
    assert_eq!(s.report.collapses, 0);
}

#[test]
fn an_icosphere_goes_down_to_a_tetrahedron() {
    let ico = icosphere(3, 0.0, 1);
    assert_eq!(ico.vertex_count(), 642);
    let s = simplify(&ico, 4, &mut QuadricPriority);
    check_result(&ico, &s, 4);
    assert_eq!(s.report.stop, StopReason::TargetReached);
    assert_eq!(s.mesh.vertex_count(), 4);
    assert_eq!(s.mesh.triangle_count(), 4);
    let s0 = simplify(&ico, 0, &mut QuadricPriority);
    assert_eq!(s0.report.stop, StopReason::NoLegalCollapse);
    assert_eq!(s0.mesh.vertex_count(), 4);
}

#[test]
fn a_lone_triangle_and_a_quad_keep_a_face() {
    let tri = mesh(vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], vec![[0, 1, 2]]);
    let s = simplify(&tri, 0, &mut QuadricPriority);
    assert_eq!((s.mesh.vertex_count(), s.mesh.triangle_count()), (3, 1));
    let quad = mesh(
        vec![[0.0; 3], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
        vec![[0, 1, 2], [0, 2, 3]],
    );
    let s = simplify(&quad, 0, &mut QuadricPriority);
    check_result(&quad, &s, 0);
    assert_eq!((s.mesh.vertex_count(), s.mesh.triangle_count()), (3, 1));
}

#[test]
fn exact_duplicates_merge_first_and_unreferenced_vertices_stay() {
    // Two triangles of a quad that use separate but identical copies of the diagonal's vertices,
    // plus an unreferenced vertex 6.
    let m = mesh(
        vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
            [5.0, 5.0, 5.0],
        ],
        vec![[0, 1, 2], [3, 4, 5]],
    );
    let s = simplify(&m, 100, &mut QuadricPriority);
    assert_eq!(s.report.merged_duplicates, 2);
    assert_eq!(s.history.pairs().collect::<Vec<_>>(), vec![(3, 0), (4, 2)]);
    assert_eq!(s.mesh.vertex_count(), 5);
    assert_eq!(s.mesh.triangles(), &[[0, 1, 2], [0, 2, 3]]);
    check_result(&m, &s, 100);
    let s = simplify(&m, 0, &mut QuadricPriority);
    check_result(&m, &s, 0);
    assert!(s.mesh.positions().contains(&[5.0, 5.0, 5.0]));
}

#[test]
fn importance_priority_orders_and_keeps_mass() {
    let g = grid(6, 6, 0.3, 7);
    let reps: Vec<u32> = (0..g.vertex_count() as u32).collect();
    let mut d = vec![1.0; g.vertex_count()];
    d[0] = 0.0;
    let mut pr = ImportancePriority::new(d, &reps, 1e-3);
    assert!(pr.importance()[0] > 0.0, "floored");
    let total: f64 = pr.importance().iter().sum();
    let s = simplify(&g, 10, &mut pr);
    check_result(&g, &s, 10);
    let survivors = s.history.survivors();
    let kept: f64 = survivors.iter().map(|&v| pr.importance()[v as usize]).sum();
    assert!((kept - total).abs() < 1e-9, "mass {kept} of {total}");
}

/// RGG15's priority orders collapses by importance alone: on a grid whose important half is flat and
/// whose unimportant half is rough, it removes the rough half first, where the quadric-weighted priority
/// (paper eq. 7) removes the flat half first, whose collapses cost no geometric error.
#[test]
fn the_importance_only_priority_ignores_the_geometry() {
    let mut g = grid(10, 10, 0.0, 1);
    let rough = grid(10, 10, 0.4, 9);
    // Left half (x < 5) rough, right half flat.
    let positions: Vec<[f32; 3]> = g
        .positions()
        .iter()
        .zip(rough.positions())
        .map(|(p, r)| if p[0] < 5.0 { *r } else { *p })
        .collect();
    g = mesh(positions, g.triangles().to_vec());
    let reps: Vec<u32> = (0..g.vertex_count() as u32).collect();
    let right = |v: u32| g.positions()[v as usize][0] > 5.0;
    let d: Vec<f64> = reps.iter().map(|&v| if right(v) { 100.0 } else { 1.0 }).collect();
    let n_right = reps.iter().filter(|&&v| right(v)).count();
    let kept_right = |pr: &mut ImportancePriority| {
        let s = simplify(&g, 60, pr);
        check_result(&g, &s, 60);
        s.history.survivors().iter().filter(|&&v| right(v)).count()
    };
    let only = kept_right(&mut ImportancePriority::without_quadrics(d.clone(), &reps, 1e-3));
    let weighted = kept_right(&mut ImportancePriority::new(d, &reps, 1e-3));
    assert!(only * 10 >= n_right * 9, "importance alone kept {only} of {n_right}");
    assert!(weighted * 2 < n_right, "quadric-weighted kept {weighted} of {n_right}");
}

#[test]
fn history_file_of_a_real_run_round_trips() {
    let ico = icosphere(3, 0.2, 3);
    let s = simplify(&ico, 50, &mut QuadricPriority);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("h.hist");
    let len = crate::history::write(&path, &s.history).unwrap();
    assert!(len > 0);
    let back = crate::history::read(&path).unwrap();
    assert_eq!(back, s.history);
    assert_eq!(back.replay(&ico).unwrap().0, s.mesh);
}

#[test]
fn mean_error_and_wide_normal_limits_keep_the_rules() {
    let opts = Options {
        mean_error: true,
        min_normal_cos: 0.5,
        ..Options::default()
    };
    for m in [icosphere(2, 0.3, 5), torus(12, 8, 0.3, 5), seamed_cube(4, 0.3).0] {
        for target in [m.vertex_count() / 2, 10, 0] {
            let s = simplify_with(&m, target, &mut QuadricPriority, &opts);
            check_result(&m, &s, target);
        }
    }
    let q = Quadric::from_plane([0.0, 0.0, 1.0], 0.0, 4.0);
    assert_eq!(q.mean([0.0, 0.0, 3.0]), 9.0);
    assert_eq!(Quadric::default().mean([1.0; 3]), 0.0);
}

#[test]
fn quadrics_are_exposed() {
    let g = grid(2, 2, 0.0, 1);
    let q = vertex_quadrics(&g, &Options::default());
    // Flat: the centre's quadric vanishes on the plane and grows off it.
    assert!(q[4].eval([0.3, 0.7, 0.0]).abs() < 1e-12);
    assert!(q[4].eval([1.0, 1.0, 1.0]) > 0.0);
}

proptest! {
    // 24 cases by default keeps the suite quick; PROPTEST_CASES=1000 for a deeper run.
    #![proptest_config(ProptestConfig {
        cases: std::env::var("PROPTEST_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(24),
        ..ProptestConfig::default()
    })]

    #[test]
    fn random_grids(nx in 1u32..12, ny in 1u32..12, amp in 0.0f32..2.0, seed in any::<u64>(), frac in 0.0f64..1.0) {
        let g = grid(nx, ny, amp, seed);
        let target = (g.vertex_count() as f64 * frac) as usize;
        let s = simplify(&g, target, &mut QuadricPriority);
        check_result(&g, &s, target);
    }

    #[test]
    fn random_spheres(levels in 0u32..3, noise in 0.0f32..0.5, seed in any::<u64>(), frac in 0.0f64..1.0) {
        let m = icosphere(levels, noise, seed);
        let target = (m.vertex_count() as f64 * frac) as usize;
        let s = simplify(&m, target, &mut QuadricPriority);
        check_result(&m, &s, target);
        if target <= 4 {
            prop_assert_eq!(s.mesh.vertex_count(), 4);
        }
    }

    #[test]
    fn random_tori(n in 3u32..14, m in 3u32..10, noise in 0.0f32..0.5, seed in any::<u64>(), frac in 0.0f64..1.0) {
        let t = torus(n, m, noise, seed);
        let target = (t.vertex_count() as f64 * frac) as usize;
        let s = simplify(&t, target, &mut QuadricPriority);
        check_result(&t, &s, target);
        // A torus cannot have fewer than 7 vertices.
        prop_assert!(s.mesh.vertex_count() >= 7.min(t.vertex_count()));
    }

    #[test]
    fn random_seamed_cubes(n in 1u32..6, bulge in 0.0f32..0.5, frac in 0.0f64..1.0) {
        let (c, _) = seamed_cube(n, bulge);
        let target = (c.vertex_count() as f64 * frac) as usize;
        let s = simplify(&c, target, &mut QuadricPriority);
        check_result(&c, &s, target);
        prop_assert!(is_closed_manifold(&s.mesh));
    }

    #[test]
    fn random_importance(levels in 1u32..3, seed in any::<u64>(), frac in 0.0f64..1.0) {
        let m = icosphere(levels, 0.3, seed);
        let mut r = Rng(seed | 1);
        let d: Vec<f64> = (0..m.vertex_count()).map(|_| (r.next() as f64).powi(4)).collect();
        let reps: Vec<u32> = (0..m.vertex_count() as u32).collect();
        let mut pr = ImportancePriority::new(d, &reps, 1e-3);
        let target = (m.vertex_count() as f64 * frac) as usize;
        let s = simplify(&m, target, &mut pr);
        check_result(&m, &s, target);
    }
}

/// `m` split at every corner, each corner with its face's normal: flat shading as Blender's default
/// primitives and many CAD exports write it.
fn flat_shaded(m: &Mesh) -> Mesh {
    let (mut p, mut n, mut t) = (Vec::new(), Vec::new(), Vec::new());
    for tri in m.triangles() {
        let c = tri.map(|v| glam::Vec3::from(m.positions()[v as usize]));
        let fnormal = (c[1] - c[0]).cross(c[2] - c[0]).normalize_or_zero().to_array();
        let base = p.len() as u32;
        for q in c {
            p.push(q.to_array());
            n.push(fnormal);
        }
        t.push([base, base + 1, base + 2]);
    }
    Mesh::new(m.name(), p, Some(n), None, t).unwrap()
}

/// `m` with area-weighted vertex normals, one vertex per position.
fn smooth_shaded(m: &Mesh) -> Mesh {
    let mut n = vec![glam::Vec3::ZERO; m.vertex_count()];
    for tri in m.triangles() {
        let c = tri.map(|v| glam::Vec3::from(m.positions()[v as usize]));
        let a = (c[1] - c[0]).cross(c[2] - c[0]);
        for &v in tri {
            n[v as usize] += a;
        }
    }
    let n = n.iter().map(|x| x.normalize_or_zero().to_array()).collect();
    Mesh::new(m.name(), m.positions().to_vec(), Some(n), None, m.triangles().to_vec()).unwrap()
}

/// `m` (welded, one vertex per position) with its normals split along creases, the edges whose faces
/// meet at more than `angle_deg`: hard edges as CAD and Blender's auto smooth write them. The corners
/// of a position that are joined through smooth edges share one vertex with their faces' mean normal.
fn crease_shaded(m: &Mesh, angle_deg: f32) -> Mesh {
    let tris = m.triangles();
    let face_n: Vec<glam::Vec3> = tris
        .iter()
        .map(|t| {
            let c = t.map(|v| glam::Vec3::from(m.positions()[v as usize]));
            (c[1] - c[0]).cross(c[2] - c[0])
        })
        .collect();
    // Union-find over corners (3f + k).
    let mut parent: Vec<usize> = (0..3 * tris.len()).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    let mut edges: HashMap<(u32, u32), (usize, usize)> = HashMap::new();
    for (f, t) in tris.iter().enumerate() {
        for k in 0..3 {
            edges.insert((t[k], t[(k + 1) % 3]), (f, k));
        }
    }
    let cos_limit = angle_deg.to_radians().cos();
    for (f, t) in tris.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let Some(&(g, j)) = edges.get(&(b, a)) else { continue };
            if face_n[f].normalize_or_zero().dot(face_n[g].normalize_or_zero()) < cos_limit {
                continue;
            }
            // Corner a of f is corner (j + 1) of g; corner b of f is corner j of g.
            for (x, y) in [(3 * f + k, 3 * g + (j + 1) % 3), (3 * f + (k + 1) % 3, 3 * g + j)] {
                let (rx, ry) = (find(&mut parent, x), find(&mut parent, y));
                parent[rx.max(ry)] = rx.min(ry);
            }
        }
    }
    let mut id: HashMap<usize, u32> = HashMap::new();
    let (mut p, mut n, mut out) = (Vec::new(), Vec::<glam::Vec3>::new(), Vec::new());
    for (f, t) in tris.iter().enumerate() {
        let mut o = [0u32; 3];
        for k in 0..3 {
            let r = find(&mut parent, 3 * f + k);
            let v = *id.entry(r).or_insert_with(|| {
                p.push(m.positions()[t[k] as usize]);
                n.push(glam::Vec3::ZERO);
                (p.len() - 1) as u32
            });
            n[v as usize] += face_n[f];
            o[k] = v;
        }
        out.push(o);
    }
    let n = n.iter().map(|x| x.normalize_or_zero().to_array()).collect();
    Mesh::new(m.name(), p, Some(n), None, out).unwrap()
}

/// Distance from `q` to triangle `abc`.
fn point_triangle(q: glam::DVec3, a: glam::DVec3, b: glam::DVec3, c: glam::DVec3) -> f64 {
    let n = (b - a).cross(c - a);
    let inside = [(a, b), (b, c), (c, a)]
        .iter()
        .all(|&(u, v)| (v - u).cross(q - u).dot(n) >= 0.0);
    if inside && n.length_squared() > 0.0 {
        return ((q - a).dot(n) / n.length()).abs();
    }
    [(a, b), (b, c), (c, a)]
        .iter()
        .map(|&(u, v)| {
            let e = v - u;
            let s = if e.length_squared() > 0.0 {
                ((q - u).dot(e) / e.length_squared()).clamp(0.0, 1.0)
            } else {
                0.0
            };
            (q - (u + s * e)).length()
        })
        .fold(f64::INFINITY, f64::min)
}

/// Mean symmetric surface distance between `a` and `b`, sampled at vertices and face centroids,
/// relative to `a`'s bounding-box diagonal (brute force: for test meshes only).
fn surface_error(a: &Mesh, b: &Mesh) -> f64 {
    let pts = |m: &Mesh| -> Vec<glam::DVec3> {
        let p = |v: u32| glam::Vec3::from(m.positions()[v as usize]).as_dvec3();
        let mut s: Vec<glam::DVec3> = (0..m.vertex_count() as u32).map(p).collect();
        s.extend(m.triangles().iter().map(|t| (p(t[0]) + p(t[1]) + p(t[2])) / 3.0));
        s
    };
    let one_way = |from: &Mesh, to: &Mesh| -> f64 {
        let tp = |v: u32| glam::Vec3::from(to.positions()[v as usize]).as_dvec3();
        let samples = pts(from);
        let sum: f64 = samples
            .iter()
            .map(|&q| {
                to.triangles()
                    .iter()
                    .map(|t| point_triangle(q, tp(t[0]), tp(t[1]), tp(t[2])))
                    .fold(f64::INFINITY, f64::min)
            })
            .sum();
        sum / samples.len() as f64
    };
    let (lo, hi) = a.bounds();
    let diag = (glam::Vec3::from(hi) - glam::Vec3::from(lo)).length() as f64;
    (one_way(a, b) + one_way(b, a)) / 2.0 / diag
}

/// The fandisk of tests/data (Hoppe et al.'s CAD part: flat patches and sharp creases).
fn fandisk() -> Mesh {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/fandisk.obj")).unwrap();
    let (mut p, mut t) = (Vec::new(), Vec::new());
    for line in text.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        match w.first() {
            Some(&"v") => p.push([w[1].parse().unwrap(), w[2].parse().unwrap(), w[3].parse().unwrap()]),
            Some(&"f") => t.push([1, 2, 3].map(|k| w[k].parse::<u32>().unwrap() - 1)),
            _ => {}
        }
    }
    mesh(p, t)
}

#[test]
fn flat_shading_is_recognised_only_where_normals_are_the_faces() {
    let ico = icosphere(2, 0.0, 1);
    assert!(flat_shaded(&ico).flat_shaded());
    let mut tilted = flat_shaded(&ico).into_parts();
    tilted.1.as_mut().unwrap()[5] = [0.0, 0.0, 1.0];
    assert!(!Mesh::new("t", tilted.0, tilted.1, None, tilted.3)
        .unwrap()
        .flat_shaded());
    assert!(!smooth_shaded(&ico).flat_shaded());
    assert!(!ico.flat_shaded(), "no normals");
    // Auto smooth at 30 degrees smooths an icosphere (its faces meet at about 14 degrees).
    assert!(!crease_shaded(&ico, 30.0).flat_shaded());
    // ... and at 5 degrees splits every edge, which is flat shading again.
    assert!(crease_shaded(&ico, 5.0).flat_shaded());
}

/// Issue 13: a flat-shaded mesh (every position split once per face) had no vertex the decimator could
/// move, and stayed as it was (`no-legal-collapse`); one with hard edges must also reach its target.
#[test]
fn flat_shaded_and_hard_edged_meshes_reduce_to_their_target_with_the_smooth_error() {
    for (name, m) in [("icosphere", icosphere(3, 0.05, 7)), ("fandisk", fandisk())] {
        let smooth = smooth_shaded(&m);
        for target in [m.vertex_count() / 10, m.vertex_count() / 40] {
            let s = simplify(&smooth, target, &mut QuadricPriority);
            assert_eq!(s.report.stop, StopReason::TargetReached, "{name} smooth");
            let smooth_error = surface_error(&m, &s.mesh);
            // The noisy icosphere has random creases at 30 degrees whose corners must stay; the fandisk's
            // are its real ones.
            let mut inputs = vec![("flat", flat_shaded(&m))];
            if name == "fandisk" {
                inputs.push(("creased", crease_shaded(&m, 30.0)));
            }
            for (shading, input) in inputs {
                let r = simplify(&input, target, &mut QuadricPriority);
                check_result(&input, &r, target);
                let v = r.mesh.vertex_count();
                assert!(
                    v <= target * 11 / 10,
                    "{name} {shading}: {v} vertices for a target of {target} ({:?})",
                    r.report.stop
                );
                let error = surface_error(&m, &r.mesh);
                eprintln!("{name} {shading} at {target}: {v} vertices, error {error:.3e}, smooth {smooth_error:.3e}");
                // Creases are kept (their vertices slide only along them), which may cost error.
                assert!(
                    shading == "creased" || error <= 1.5 * smooth_error,
                    "{name} {shading} at {target}: error {error:.3e}, smooth {smooth_error:.3e}"
                );
                // Flat in, flat out: the normals are left for the renderer to compute from the faces.
                assert_eq!(r.mesh.normals().is_none(), shading == "flat", "{name} {shading}");
            }
        }
    }
}

#[test]
fn a_planar_mesh_keeps_its_normals() {
    let g = grid(6, 6, 0.0, 1);
    let (p, _, _, t) = g.clone().into_parts();
    let up = Mesh::new("floor", p, Some(vec![[0.0, 0.0, 1.0]; 49]), None, t).unwrap();
    assert!(!up.flat_shaded(), "its normals split no position");
    let s = simplify(&up, 10, &mut QuadricPriority);
    assert_eq!(s.mesh.normals().map(|n| n.len()), Some(s.mesh.vertex_count()));
}

/// Vertices that differ only in an attribute the decimator does not read (a colour, a skin weight: its
/// hash, `Mesh::extras_key`) are not merged: a colour seam stays a seam. Before, the merge phase welded
/// them, and triangles of one side came out using the other side's vertices.
#[test]
fn a_seam_of_an_unread_attribute_is_kept() {
    let g = grid(16, 16, 0.2, 5);
    let (mut p, _, _, mut t) = g.into_parts();
    // Split the grid along x = 8: the right half's triangles get their own copies of that column.
    let mut copy = std::collections::HashMap::new();
    for tri in &mut t {
        if tri.iter().all(|&v| p[v as usize][0] >= 8.0) {
            for v in tri.iter_mut() {
                if p[*v as usize][0] == 8.0 {
                    let n = p.len() as u32;
                    let c = *copy.entry(*v).or_insert(n);
                    if c == n {
                        let q = p[*v as usize];
                        p.push(q);
                    }
                    *v = c;
                }
            }
        }
    }
    // Key 1 on the left (with the original column), 2 on the right (with the copies).
    let originals = (17 * 17) as usize;
    let keys: Vec<u64> = (0..p.len())
        .map(|v| if v >= originals || p[v][0] > 8.0 { 2 } else { 1 })
        .collect();
    let m = mesh(p, t).with_extras_key(keys);
    let out = simplify(&m, 60, &mut QuadricPriority);
    let k = out.mesh.extras_key().unwrap();
    assert!(out.mesh.vertex_count() <= 62, "{}", out.mesh.vertex_count());
    for tri in out.mesh.triangles() {
        let keys = tri.map(|v| k[v as usize]);
        assert!(
            keys[0] == keys[1] && keys[1] == keys[2],
            "a triangle across the seam: {keys:?}"
        );
    }
}

/// What the reduction's second round relies on ([`crate::job::reduce::run`]): with the importance
/// priority (exact heap order), a mesh that runs out of legal collapses above a target is the mesh a
/// reduction to the count it stopped at makes, collapse for collapse, so a later round reuses it.
#[test]
fn with_the_importance_priority_a_stuck_mesh_is_what_a_reduction_to_its_floor_makes() {
    // Three closed parts: each stops at a tetrahedron, so the mesh cannot go below 12 vertices.
    let (mut p, mut t) = (Vec::new(), Vec::new());
    for k in 0..3u32 {
        let ico = icosphere(2, 0.05, 11 + u64::from(k));
        let base = p.len() as u32;
        p.extend(ico.positions().iter().map(|v| [v[0] + 3.0 * k as f32, v[1], v[2]]));
        t.extend(ico.triangles().iter().map(|f| f.map(|i| i + base)));
    }
    let m = mesh(p, t);
    let reps: Vec<u32> = (0..m.vertex_count() as u32).collect();
    let d: Vec<f64> = (0..m.vertex_count()).map(|i| 1.0 + (i * 7919 % 101) as f64).collect();
    let run = |target: usize| simplify(&m, target, &mut ImportancePriority::new(d.clone(), &reps, 1e-3));
    let stuck = run(5);
    assert_eq!(stuck.report.stop, StopReason::NoLegalCollapse);
    assert_eq!(stuck.mesh.vertex_count(), 12);
    let at_floor = run(12);
    assert_eq!(at_floor.report.stop, StopReason::TargetReached);
    assert_eq!(at_floor.mesh.positions(), stuck.mesh.positions());
    assert_eq!(at_floor.mesh.triangles(), stuck.mesh.triangles());
    assert_eq!(
        at_floor.history.pairs().collect::<Vec<_>>(),
        stuck.history.pairs().collect::<Vec<_>>()
    );
}

#[test]
fn with_the_importance_priority_a_lower_target_goes_through_the_same_collapses_first() {
    // The ring priorities take coarse cost buckets until 20% of the mesh is left and the exact order
    // below: a switch that does not depend on the target (with the quadric priority's switch at 80% of
    // the collapses to go, the reductions to 40% and to 10% parted where the first switched).
    let m = icosphere(4, 0.1, 5);
    let reps: Vec<u32> = (0..m.vertex_count() as u32).collect();
    let d: Vec<f64> = (0..m.vertex_count()).map(|i| 1.0 + (i * 7919 % 101) as f64).collect();
    let run = |target: usize| simplify(&m, target, &mut ImportancePriority::new(d.clone(), &reps, 1e-3));
    let n = m.vertex_count();
    let (mild, deep) = (run(n * 4 / 10), run(n / 10));
    assert_eq!(deep.report.stop, StopReason::TargetReached);
    let (a, b): (Vec<_>, Vec<_>) = (mild.history.pairs().collect(), deep.history.pairs().collect());
    assert!(a.len() > n / 2 && b.len() > a.len());
    let parted = a.iter().zip(&b).position(|(x, y)| x != y);
    assert_eq!(
        parted,
        None,
        "the reductions part at collapse {parted:?} of {}",
        a.len()
    );
}

/// The importance priority without [`Priority::rescale`]: every neighbour of a collapse ranked again.
struct RankedAgain(ImportancePriority);

impl Priority for RankedAgain {
    fn ring_term(&self, v0: u32, ring: &[u32]) -> f64 {
        self.0.ring_term(v0, ring)
    }
    fn cost(&self, v0: u32, v1: u32, quadric_error: f64, ring_term: f64) -> f64 {
        self.0.cost(v0, v1, quadric_error, ring_term)
    }
    fn on_collapse(&mut self, v0: u32, v1: u32) {
        self.0.on_collapse(v0, v1)
    }
}

/// Issue 15: rescaling the best costs of the kept vertex's neighbours by their new ring terms makes the
/// collapses that ranking every neighbour again makes, on a closed mesh and on one with a border and a
/// seam (kinds whose rings are gathered, not read from the fan), at two targets. (Without quadrics, RGG15,
/// all of a vertex's candidates cost the same and either way takes one of them: a rescaled vertex keeps
/// its target where ranking again takes the first in the fan's order, so the runs differ there.)
#[test]
fn rescaled_ring_costs_make_the_collapses_of_ranking_again() {
    let closed = icosphere(4, 0.05, 3);
    // The upper part of a sphere: a border; its vertices with x > 0 get other uvs, a seam.
    let open = {
        let s = icosphere(4, 0.02, 5);
        let p = s.positions().to_vec();
        let t: Vec<[u32; 3]> = s
            .triangles()
            .iter()
            .copied()
            .filter(|t| t.iter().all(|&v| p[v as usize][1] > -0.1))
            .collect();
        let keys: Vec<u64> = p.iter().map(|q| u64::from(q[0] > 0.0)).collect();
        mesh(p, t).with_extras_key(keys)
    };
    for m in [&closed, &open] {
        let reps: Vec<u32> = (0..m.vertex_count() as u32).collect();
        let d: Vec<f64> = (0..m.vertex_count())
            .map(|i| 1.0 + (i * 7919 % 101) as f64 + 50.0 * m.positions()[i][0].abs() as f64)
            .collect();
        for target in [m.vertex_count() / 2, m.vertex_count() / 20] {
            let fast = simplify(m, target, &mut ImportancePriority::new(d.clone(), &reps, 1e-3));
            let again = simplify(
                m,
                target,
                &mut RankedAgain(ImportancePriority::new(d.clone(), &reps, 1e-3)),
            );
            let (x, y): (Vec<_>, Vec<_>) = (fast.history.pairs().collect(), again.history.pairs().collect());
            assert!(x.len() > m.vertex_count() / 3);
            let first = x.iter().zip(&y).position(|(p, q)| p != q);
            assert_eq!(
                first,
                None,
                "target {target}: first difference at {first:?} of {}",
                x.len()
            );
            assert_eq!(x, y);
            assert_eq!(fast.mesh.triangles(), again.mesh.triangles());
        }
    }
}
