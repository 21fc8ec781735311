//! When a gathering has converged (`--iterations auto`, [`super::Iterations::Auto`]): the noise of what
//! the reduction takes from importance, estimated from two independent halves of the image.
//!
//! The reduction uses importance twice (ALGORITHM.md sections 6 and 7): the vertex budgets `K_M`, which
//! split the scene's target by `B(M)^a V_M^(1-a)`, and inside a mesh the collapse priority `P = sqrt(Q
//! R(v0))`, which the ring importance `R` scales. Both are estimated from camera paths, and both are noisy.
//! The gathering splits its pixels into a checkerboard: every pixel has its own random streams, so the
//! two halves are independent, and neighbouring pixels see nearly the same surfaces, so they estimate the
//! same thing. If `x_0` and `x_1` are the halves' estimates, the whole one is about their mean, and its
//! error has the distribution of `(x_0 - x_1) / 2`: the difference of the halves measures the noise of the
//! sum, with no model of the estimator (Efron's split-half estimate; the half-sample method of survey
//! statistics).
//!
//! - **Budget noise**: the total variation between the halves' budget shares, `1/2 sum_M |s_0(M) -
//!   s_1(M)|` with `s(M) = B(M)^a V_M^(1-a) / sum`, the fraction of the vertex budget that noise moves
//!   between meshes. `V_M` is the proxy's vertex count, in proportion to the original's for every reduced
//!   mesh. Stable under [`BUDGET_NOISE`].
//! - **Ranking noise**: per mesh the mean absolute deviation of `(ln R_0(v) - ln R_1(v)) / 2` over its
//!   vertices, each weighted by its share of the mesh's `R` (noise where importance is small moves
//!   collapses the image does not see), around its mean (a factor common to the whole mesh changes no
//!   rank within it; the budget noise has it), then the mean over meshes weighted by their budget shares: the relative error of
//!   a kept vertex's ring importance, of which the priority takes the square root. Stable under
//!   [`RANKING_NOISE`]. `R` here is the sum over the faces around `v` of their corners' `D`, with `D`
//!   floored at 1e-3 of the mesh's mean as the reduction floors it: twice the ring sum of eq. 7 on a
//!   closed mesh, up to `v`'s own weight, and needing no adjacency.
//!
//! Both are judged with the default weights ([`Weights::default`]): the gathering does not know how it
//! will be combined, and its result must not depend on that. The rounds grow the iterations by about
//! `sqrt 2` each ([`next_round`]), so the noise falls by about `2^(1/4)` a round and the last round
//! overshoots the iterations needed by at most that factor.

use serde::Serialize;

use super::{face_areas, vertex_densities, MeshImportance, Weights};
use crate::budget::{demand_weights, MeshDemand};
use crate::trace::ProxyScene;

/// The budget noise (fraction of the vertex budget) under which the budgets are stable.
pub const BUDGET_NOISE: f64 = 0.01;

/// The ranking noise (relative error of the ring importance) under which the ranking is stable. Chosen
/// on the curve of image error against paths (tools/fidelity.rs, session 27, four importance seeds,
/// renders at 320x240 and 256 spp). The demo (figure1-point at 0.9, gathered at 800x600) reaches the
/// error of 100 iterations (RMSE 0.00140, spread 0.00045; FLIP 0.00154) between 3 and 4 iterations:
/// RMSE 0.00310, 0.00209, 0.00158, 0.00129 and FLIP 0.00213, 0.00181, 0.00163, 0.00157 at 1 to 4. Its
/// noise is about 0.6 at 2 iterations' paths, 0.42-0.48 at 3 and 0.36-0.42 at 4, so 0.45 stops it at 4.
/// Where 4 iterations fall short, the same scenes gathered at 200x150 (a sixteenth of the paths per
/// iteration; the first round is in paths, [`super::gather::AUTO_MIN_PATHS`]), it stops the demo at
/// 64-91 iterations (RMSE 0.00149, FLIP 0.00159) and the environment-lit scene at 64 (RMSE 0.00168
/// against 0.00157 for 100 at 800x600, 0.00170 for 100 at 200x150; FLIP 0.00157, 0.00155, 0.00158); at
/// 4 iterations there the latter's RMSE is 0.00241. At 800x600 it stops the environment-lit scene at 4
/// (RMSE 0.00160 against 100's 0.00157, FLIP 0.00156 against 0.00155) and the casters at 4-6 (0.00304
/// against 0.00289, spread 0.00072; FLIP 0.00277 against 0.00280), and the other fidelity scenes, whose
/// error at 4 iterations is within the spread of 100 (README, "Converged importance"), at 4. The bound
/// before, 0.2, was chosen before the irradiance means were shrunk in units of estimates (store version
/// 6): it held the demo to 13 iterations and the casters to 6-27, where 4 give the error of 100.
///
/// Since silhouettes are found at a shared corner (session 34, [`super::GATHER_RULES`] 6) and the first
/// round is 2 iterations at 800x600, the demo's noise is 0.449-0.480 after 2 iterations and 0.32-0.39
/// after 3 over four seeds, so seed 0 stops at 2 and the others at 3; its image error is within the
/// spread of 100 iterations with the edge at both (RMSE 0.00143 and 0.00138, FLIP 0.00158 and 0.00153,
/// against 0.00140 and 0.00154). The casters, objects and mirror scenes stop at 2 (README, "Silhouettes
/// at a shared corner").
pub const RANKING_NOISE: f64 = 0.45;

/// The noise after one round of an automatic gathering.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Round {
    /// Iterations gathered so far (every camera's).
    pub iterations: u32,
    #[serde(flatten)]
    pub noise: Noise,
}

/// The estimated noise of a gathering (module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Noise {
    pub budget: f64,
    pub ranking: f64,
}

impl Noise {
    /// Whether both are under their bounds.
    pub fn is_stable(&self) -> bool {
        self.budget <= BUDGET_NOISE && self.ranking <= RANKING_NOISE
    }
}

/// The iterations (per camera) after the round that follows `done`: about `sqrt 2` times as many.
pub fn next_round(done: u32) -> u32 {
    let grown = (done as f64 * std::f64::consts::SQRT_2).ceil() as u32;
    grown.max(done.saturating_add(1))
}

/// The object-space face areas of every mesh of the proxy, computed once for every round.
pub struct Areas(Vec<Vec<f64>>);

impl Areas {
    pub fn of(scene: &ProxyScene) -> Areas {
        Areas(
            scene
                .meshes()
                .iter()
                .map(|m| {
                    m.as_ref()
                        .map_or_else(Vec::new, |m| face_areas(&m.positions, &m.triangles))
                })
                .collect(),
        )
    }
}

/// The noise of the sum of two independent halves `a` and `b` of one gathering on `scene`, each indexed
/// by the scene's mesh index and normalised by its own paths.
pub fn noise(scene: &ProxyScene, areas: &Areas, a: &[Option<MeshImportance>], b: &[Option<MeshImportance>]) -> Noise {
    let w = Weights::default();
    // Per mesh with importance in both halves: its index, proxy vertex count and `B(M)` of each half.
    let mut meshes = Vec::new();
    for (i, m) in scene.meshes().iter().enumerate() {
        let (Some(m), Some(Some(ia)), Some(Some(ib)), Some(ar)) = (m, a.get(i), b.get(i), areas.0.get(i)) else {
            continue;
        };
        let (Ok(ba), Ok(bb)) = (ia.budget(ar, &w), ib.budget(ar, &w)) else {
            continue;
        };
        meshes.push((i, m.positions.len() as u64, ba, bb));
    }
    // What the budget split is in proportion to, from each half.
    let split_weights = |half: fn(&(usize, u64, f64, f64)) -> f64| {
        let demand: Vec<MeshDemand> = meshes
            .iter()
            .map(|m| MeshDemand {
                vertices: m.1,
                importance: half(m),
                floor: 0,
            })
            .collect();
        demand_weights(&demand, w.budget_exponent, w.budget_rule)
    };
    let (wa, wb) = (split_weights(|m| m.2), split_weights(|m| m.3));
    let (sa, sb): (f64, f64) = (wa.iter().sum(), wb.iter().sum());
    if !(sa > 0.0 && sb > 0.0) {
        // Nothing the image needs in one half at least: no budget to split, nothing to rank.
        let empty = sa == 0.0 && sb == 0.0;
        return Noise {
            budget: if empty { 0.0 } else { 1.0 },
            ranking: if empty { 0.0 } else { f64::INFINITY },
        };
    }
    let mut budget = 0.0;
    let mut ranking = 0.0;
    for ((&(i, ..), da), db) in meshes.iter().zip(&wa).zip(&wb) {
        let (s0, s1) = (da / sa, db / sb);
        budget += 0.5 * (s0 - s1).abs();
        let share = 0.5 * (s0 + s1);
        if share > 0.0 {
            if let (Some(Some(m)), Some(Some(ia)), Some(Some(ib))) = (scene.meshes().get(i), a.get(i), b.get(i)) {
                ranking += share * ring_noise(&m.triangles, m.positions.len(), &areas.0[i], ia, ib, &w);
            }
        }
    }
    Noise { budget, ranking }
}

/// The weighted mean absolute deviation of `(ln R_a - ln R_b) / 2` over a mesh's vertices (module docs).
fn ring_noise(
    triangles: &[[u32; 3]],
    vertices: usize,
    areas: &[f64],
    a: &MeshImportance,
    b: &MeshImportance,
    w: &Weights,
) -> f64 {
    let (ra, rb) = match (
        ring(triangles, vertices, areas, a, w),
        ring(triangles, vertices, areas, b, w),
    ) {
        (Some(ra), Some(rb)) => (ra, rb),
        // Neither half has importance on the faces (a caster seen only through `ISS_M`): the geometry
        // alone orders its collapses, noise-free.
        (None, None) => return 0.0,
        // One half saw nothing of what the other ranks: as noisy as it gets.
        _ => return 1.0,
    };
    // The weighted mean absolute deviation of the log ratio around its weighted mean: a factor common
    // to the whole mesh (one half saw it brighter) changes no collapse's rank within it, and the mean
    // deviation, unlike the root mean square, is not held up for many rounds by the few vertices that
    // paths reach rarely (their share of `R` is small, their log ratio large).
    let pairs = || {
        ra.iter()
            .zip(&rb)
            .filter(|(x, y)| **x > 0.0 && **y > 0.0)
            .map(|(x, y)| (x + y, 0.5 * (x.ln() - y.ln())))
    };
    let (sw, sd) = pairs().fold((0.0, 0.0), |(sw, sd), (w, d)| (sw + w, sd + w * d));
    if sw <= 0.0 || sw.is_nan() {
        return 0.0;
    }
    let mean = sd / sw;
    pairs().map(|(w, d)| w * (d - mean).abs()).sum::<f64>() / sw
}

/// `R` of every vertex from one half (module docs), or `None` when the half gives the mesh no importance.
fn ring(triangles: &[[u32; 3]], vertices: usize, areas: &[f64], m: &MeshImportance, w: &Weights) -> Option<Vec<f64>> {
    let densities = m.densities(triangles, areas, w).ok()?;
    let mut d = vertex_densities(&densities, triangles, vertices);
    let mean = d.iter().sum::<f64>() / d.len().max(1) as f64;
    if !(mean > 0.0 && mean.is_finite()) {
        return None;
    }
    let floor = 1e-3 * mean;
    for x in &mut d {
        *x = x.max(floor);
    }
    let mut r = vec![0.0; vertices];
    for t in triangles {
        let (Some(x), Some(y), Some(z)) = (d.get(t[0] as usize), d.get(t[1] as usize), d.get(t[2] as usize)) else {
            continue;
        };
        let s = x + y + z;
        for &i in t {
            r[i as usize] += s;
        }
    }
    Some(r)
}
