//! Combining the raw accumulators (ALGORITHM.md section 4, paper eq. 3 with unit-free weights):
//!
//! ```text
//! n    = N P / P_ref                (N iterations, P = width x height, P_ref = 800 x 600)
//! I(T) = ( gamma V_T / n  +  lambda (E_T / M_T) / E_mean  +  delta S_T / (n L_mean) ) / area(T)
//! I(V) = mean of I(T) over the faces around V
//! I(M) = sum_T ( gamma V_T / n  +  lambda E_T / (n E_mean) )
//! B(M) = I(M) + delta ISS_M / (n D_mean)
//! ```
//! **Resolution.** `V_T`, `S_T` and `ISS_M` are sums over camera paths, `E_T / M_T` a mean: with `N` alone
//! as the divisor (ALGORITHM.md), the same scene gathered at 800x600 weighed view and silhouettes 4x more
//! against irradiance than at 400x300, and the collapse order inside a mesh changed with the image size.
//! `n` counts the paths in units of the reference image, so every term means the same at any resolution
//! and at the default one (800x600) `n = N` exactly: the weights keep the balance they were set at.
//! `B(M)`'s terms are all path sums, so the budgets never depended on the resolution but through noise.
//!
//! **Few estimates: the irradiance mean borrows from its ring.** `E_T / M_T` is a mean over the
//! estimates that reached the face. At a few paths per pixel many faces have none or one: a face the
//! paths missed had irradiance 0 (ALGORITHM.md's `E_T / max(M_T, 1)`), and one reached once by a bright
//! bounce had the whole of that bounce. Both happen at every seed alike, so at few iterations they
//! bias the reduction rather than add noise to it (the demo scene at 4 iterations: 33% more image
//! error than at 100, four seeds; README, "Converged importance"). Each face's mean is therefore shrunk
//! toward the pooled mean of the faces around its corners, in units of estimates:
//!
//! ```text
//! E~_T = (C_T E_T / M_T + k E_ring) / (C_T + k),   E_ring = sum E / sum M over the faces around T's corners
//! ```
//! `C_T` the face's estimates counted one each, `k` = [`IRRADIANCE_PRIOR_ESTIMATES`]: the posterior mean
//! of a face whose irradiance is like its neighbours' until its own estimates say otherwise (an
//! empirical-Bayes pseudo-count). It fades as the estimates grow: at 100 iterations a face keeps its own
//! mean. The count has to be `C_T`, not `M_T`: `M_T` weighs each estimate by its sharpness, about 0.01
//! after a diffuse bounce, so a pseudo-count in `M_T`'s units outweighs a bounce-lit face's own estimates
//! at any number of paths (measured: figure1-env at 100 iterations 18% worse). A face whose neighbours
//! saw nothing either stays 0; importance without counts (gathered before them) keeps `E_T / M_T`.
//!
//! **`delta` weights `S_T` too**, not only `ISS_M` in the budget: the paper's figure 13(f) raises `delta`
//! to emphasise "both locally on the shadow silhouettes and also ... a higher vertex budget".
//!
//! **`ISS_M` is divided by `D_mean`**, the scene's mean irradiance without the view factor `(1 - |cos|)`
//! that `E_T`, and so `E_mean`, carry and eq. 6 does not ([`super::gather`]).
//!
//! `I(M)` departs from ALGORITHM.md's `sum_T area(T) I(T)` in its irradiance term: there, every face
//! that any path reached counts its *mean* irradiance once, so a face hit by one stray indirect path
//! weighs as much as a face seen in a thousand pixels, and a finely tessellated mesh outweighs a coarse
//! one of the same area. Summing the estimates instead (`E_T / (n E_mean)`, like `V_T / n` a count of
//! camera paths per pixel, weighted by relative irradiance) makes the mass follow how often paths meet
//! the mesh, independent of its tessellation, which is what the paper's `I(M) = sum_T I(T)` does with
//! importance accrued per path vertex. The density `I(T)` keeps the mean, as the paper's eq. 3.
//! With [`Weights::shadows`] off, `S_T` and `ISS_M` are dropped (the `illumination` mode: RGG15 on a path
//! tracer), so `B(M) = I(M)`.
//!
//! `area(T)` is the face's object-space area: the accumulators are per mesh (every instance adds into
//! them) and the reduction works on the mesh in its own space, so the density is per unit of the mesh's
//! own surface. A face of zero area has density 0, and a scene mean of zero (no light reached any view
//! vertex) makes its term 0.

use serde::{Deserialize, Serialize};

use super::MeshImportance;
use crate::error::{Error, Result};

/// `k` of the irradiance means' shrinkage (module docs, "Few estimates"): the ring's pooled mean weighs as
/// much as this many of the face's own estimates.
pub const IRRADIANCE_PRIOR_ESTIMATES: f64 = 1.0;

/// Pixels of the reference image, at which `n = N` ([`MeshImportance::paths`]).
pub const REFERENCE_PIXELS: f64 = 800.0 * 600.0;

/// The weights of the combination.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Weights {
    /// `gamma`: view importance.
    pub gamma: f64,
    /// `lambda`: irradiance.
    pub lambda: f64,
    /// `delta`: shadow importance, in the budget (`ISS_M`) and in the face density (`S_T`).
    pub delta: f64,
    /// Whether the shadow terms (`S_T`, `ISS_M`) count.
    pub shadows: bool,
    /// `a` of the budget split `K_M ∝ B(M)^a V_M^(1-a)` ([`crate::budget`]: 1 is the paper's rule). Recorded
    /// reductions from before it existed were made with 1, which is what reading them gives.
    #[serde(default = "crate::budget::paper_exponent")]
    pub budget_exponent: f64,
    /// The budget rule ([`crate::budget::BudgetRule`]; records leave out the default).
    #[serde(default, skip_serializing_if = "crate::budget::BudgetRule::is_blend")]
    pub budget_rule: crate::budget::BudgetRule,
}

impl Default for Weights {
    /// Equal weights (balanced by the scene means) with shadows, and the default budget exponent.
    fn default() -> Self {
        Weights {
            gamma: 1.0,
            lambda: 1.0,
            delta: 1.0,
            shadows: true,
            budget_exponent: crate::budget::DEFAULT_BUDGET_EXPONENT,
            budget_rule: crate::budget::BudgetRule::Blend,
        }
    }
}

impl Weights {
    /// The same weights without the shadow terms.
    pub fn without_shadows(self) -> Weights {
        Weights { shadows: false, ..self }
    }
}

/// Object-space area of every face (f64; 0 for a face naming a vertex that does not exist).
pub fn face_areas(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Vec<f64> {
    triangles
        .iter()
        .map(|t| {
            let p = |i: u32| positions.get(i as usize).map(|p| p.map(|c| c as f64));
            let (Some(a), Some(b), Some(c)) = (p(t[0]), p(t[1]), p(t[2])) else {
                return 0.0;
            };
            let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            let x = [
                u[1] * v[2] - u[2] * v[1],
                u[2] * v[0] - u[0] * v[2],
                u[0] * v[1] - u[1] * v[0],
            ];
            0.5 * (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt()
        })
        .collect()
}

/// `I(V)`: per vertex the mean density of the faces around it (0 for a vertex on no face).
pub fn vertex_densities(densities: &[f64], triangles: &[[u32; 3]], vertex_count: usize) -> Vec<f64> {
    let mut sum = vec![0.0f64; vertex_count];
    let mut count = vec![0u32; vertex_count];
    for (t, d) in triangles.iter().zip(densities) {
        for &i in t {
            if let (Some(s), Some(c)) = (sum.get_mut(i as usize), count.get_mut(i as usize)) {
                *s += d;
                *c += 1;
            }
        }
    }
    sum.iter()
        .zip(&count)
        .map(|(s, &c)| if c > 0 { s / c as f64 } else { 0.0 })
        .collect()
}

impl MeshImportance {
    /// `x / y`, or 0 when `y` is not positive.
    fn per(x: f64, y: f64) -> f64 {
        if y > 0.0 {
            x / y
        } else {
            0.0
        }
    }

    /// `n = N P / P_ref`: the gathering's camera paths per pixel of the reference image (module docs;
    /// `N` when the image size is not known).
    pub fn paths(&self) -> f64 {
        let n = self.iterations.max(1) as f64;
        let p = self.width as f64 * self.height as f64;
        if p > 0.0 {
            n * p / REFERENCE_PIXELS
        } else {
            n
        }
    }

    /// Face `i`'s share of the mass `I(M)`: `gamma V_T / n + lambda E_T / (n E_mean)`.
    fn face_mass_term(&self, i: usize, w: &Weights) -> f64 {
        let n = self.paths();
        let v = self.view.get(i).copied().unwrap_or(0.0);
        let e = self.irradiance.get(i).copied().unwrap_or(0.0);
        w.gamma * v / n + w.lambda * Self::per(e / n, self.e_mean)
    }

    /// `area(T) I(T)` of face `i`, split into the view-and-irradiance part and the silhouette part;
    /// `irradiance` is the face's mean irradiance ([`MeshImportance::irradiance_means`]).
    fn face_mass(&self, i: usize, irradiance: f64, w: &Weights) -> (f64, f64) {
        let n = self.paths();
        let v = self.view.get(i).copied().unwrap_or(0.0);
        let s = self.silhouette.get(i).copied().unwrap_or(0.0);
        let base = w.gamma * v / n + w.lambda * Self::per(irradiance, self.e_mean);
        let sil = if w.shadows {
            w.delta * Self::per(s / n, self.l_mean)
        } else {
            0.0
        };
        (base, sil)
    }

    /// Per face the mean irradiance `E~_T` of the density (module docs, "Few estimates"): `E_T / M_T`
    /// shrunk toward `E_ring`, the pooled `sum E / sum M` of the faces around each of the face's three
    /// corners, by `k` estimates against the face's own `C_T`. `triangles` are the mesh's (face `i` is
    /// triangle `i`). Without counts (importance gathered before them) it is `E_T / M_T`.
    pub fn irradiance_means(&self, triangles: &[[u32; 3]]) -> Vec<f64> {
        let own = |i: usize| {
            let e = self.irradiance.get(i).copied().unwrap_or(0.0);
            let m = self.estimates.get(i).copied().unwrap_or(0.0);
            (e, m)
        };
        if self.counts.len() != self.face_count() {
            return (0..self.face_count())
                .map(|i| {
                    let (e, m) = own(i);
                    Self::per(e, m)
                })
                .collect();
        }
        // Per vertex `(sum E, sum M)` over the faces around it; a face's ring is the sum over its corners
        // (the face itself in it three times, a neighbour once per corner it shares).
        let vertices = triangles.iter().flatten().map(|&v| v as usize + 1).max().unwrap_or(0);
        let mut at = vec![(0.0f64, 0.0f64); vertices];
        for (i, t) in triangles.iter().enumerate().take(self.face_count()) {
            let (e, m) = own(i);
            for &v in t {
                let a = &mut at[v as usize];
                a.0 += e;
                a.1 += m;
            }
        }
        let k = IRRADIANCE_PRIOR_ESTIMATES;
        (0..self.face_count())
            .map(|i| {
                let (e, m) = own(i);
                let Some(t) = triangles.get(i) else {
                    return Self::per(e, m);
                };
                let (re, rm) = t.iter().fold((0.0, 0.0), |(se, sm), &v| {
                    let a = at[v as usize];
                    (se + a.0, sm + a.1)
                });
                let c = self.counts[i] as f64;
                (c * Self::per(e, m) + k * Self::per(re, rm)) / (c + k)
            })
            .collect()
    }

    fn check_areas(&self, areas: &[f64]) -> Result<()> {
        self.check_faces(areas.len(), "")
    }

    /// That the geometry the importance is combined with has its `faces` (`what` names them).
    fn check_faces(&self, faces: usize, what: &str) -> Result<()> {
        if faces != self.face_count() {
            return Err(Error::state(format!(
                "importance of mesh {} has {} faces, its geometry {faces}{what}",
                self.mesh,
                self.face_count(),
            )));
        }
        Ok(())
    }

    /// `I(T)` of every face, given the mesh's triangles (for the irradiance means,
    /// [`MeshImportance::irradiance_means`]) and the faces' object-space areas ([`face_areas`]). A face
    /// of zero area has density 0.
    pub fn densities(&self, triangles: &[[u32; 3]], areas: &[f64], w: &Weights) -> Result<Vec<f64>> {
        self.check_areas(areas)?;
        self.check_faces(triangles.len(), " triangles")?;
        let irradiance = self.irradiance_means(triangles);
        Ok(areas
            .iter()
            .zip(&irradiance)
            .enumerate()
            .map(|(i, (&a, &e))| {
                if !(a > 0.0 && a.is_finite()) {
                    return 0.0;
                }
                let (base, sil) = self.face_mass(i, e, w);
                (base + sil) / a
            })
            .collect())
    }

    /// `I(M) = sum_T (gamma V_T / n + lambda E_T / (n E_mean))` (faces of zero area count nothing).
    pub fn mass(&self, areas: &[f64], w: &Weights) -> Result<f64> {
        self.check_areas(areas)?;
        Ok(areas
            .iter()
            .enumerate()
            .filter(|(_, &a)| a > 0.0 && a.is_finite())
            .map(|(i, _)| self.face_mass_term(i, w))
            .sum())
    }

    /// The budget importance `B(M) = I(M) + delta ISS_M / (n D_mean)` (just `I(M)` without shadows).
    pub fn budget(&self, areas: &[f64], w: &Weights) -> Result<f64> {
        let i_m = self.mass(areas, w)?;
        if !w.shadows {
            return Ok(i_m);
        }
        Ok(i_m + w.delta * Self::per(self.shadow / self.paths(), self.d_mean))
    }
}
