//! Importance gathering on the in-memory proxy (ALGORITHM.md sections 3 and 4; Bethe, Jendersie, Grosch
//! 2020, section 3; Reich, Günther, Grosch 2015, section 4) and the importance files of the store
//! (`format/importance.md`).
//!
//! - [`gather()`]: camera paths through the path tracer ([`crate::trace`]), watched by an observer that
//!   fills the raw accumulators of ALGORITHM.md section 3: per proxy face the view importance `V_T`, the
//!   irradiance sum `E_T` with its estimate count `M_T`, the silhouette importance `S_T`; per mesh the
//!   shadow importance `ISS_M`. Instances of a mesh add into the same accumulators.
//! - [`Weights`] and the methods of [`MeshImportance`] combine the raw accumulators (section 4): the face
//!   density `I(T)`, the per-vertex `I(V)`, the mesh mass `I(M)` and the budget importance `B(M)`. The
//!   weights, and whether the shadow terms count, enter only there.
//! - [`write()`] / [`read()`]: one importance file per mesh (container kind
//!   [`crate::store::FileKind::Importance`]); [`crate::job::importance::run()`]: the whole stage on a store generation.
//! - [`heatmap()`] and [`ShadowMasks::image`]: pictures of the importance (paper figures 5 and 10).
//!
//! Determinism: the random stream of a camera sample depends only on `(seed, iteration, pixel)`, every
//! band of [`crate::trace::render::BAND_ROWS`] rows accumulates in its own (f64) accumulators in pixel and
//! iteration order, and bands are merged into the totals strictly in band order, so a seed gives
//! bit-identical importance for any thread count. [`Iterations::Auto`] gathers in rounds into two
//! checkerboard halves and stops where [`stable`] finds their difference under its bounds: a function of
//! the seed too.

mod combine;
mod file;
mod gather;
mod picture;
pub mod stable;

#[cfg(test)]
mod tests;

pub use combine::{face_areas, vertex_densities, Weights, IRRADIANCE_PRIOR_ESTIMATES};
pub use file::{
    read, read_located, write, write_packable, ImportanceMeta, STREAM_COUNTS, STREAM_ESTIMATES, STREAM_IRRADIANCE,
    STREAM_SILHOUETTE, STREAM_VIEW,
};
pub use gather::{
    auto_first_round, gather, gather_with_progress, light_extent, penumbra_weight, GatherOptions, Iterations,
    AUTO_MAX_ITERATIONS, AUTO_MIN_ITERATIONS, AUTO_MIN_PATHS, AUTO_RULES, GATHER_RULES, OUTSHINE_RATIO,
};
pub use picture::{display_bytes, heatmap, heatmap_of, to_display_radiance, write_display_png, HEATMAP_DECADES};

/// The raw accumulators of one mesh (ALGORITHM.md section 3), with the gathering's parameters and the
/// scene means that the combination (section 4) divides by. This is what an importance file holds.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshImportance {
    /// The scene's mesh index.
    pub mesh: u32,
    /// `N`: iterations (camera paths per pixel) of the gathering.
    pub iterations: u32,
    pub seed: u64,
    /// Image size and path depth of the gathering.
    pub width: u32,
    pub height: u32,
    pub max_depth: u32,
    /// `E_mean`: the scene's mean irradiance estimate, `sum E_T / sum M_T` over every face of the scene.
    pub e_mean: f64,
    /// `L_mean`: the mean next-event radiance over all view vertices, `sum s L_NEE / sum M_T`.
    pub l_mean: f64,
    /// `D_mean`: the scene's mean differential irradiance without the view factor, `sum s lum(beta dE) /
    /// sum M_T` over the estimates `E_T` sums: what `ISS_M` (which has no view factor) is divided by.
    /// Importance gathered before it existed reads it as `E_mean`, the rule it was combined with.
    pub d_mean: f64,
    /// `ISS_M`: the shadow importance of the mesh (paper eq. 6 without `delta`).
    pub shadow: f64,
    /// Per face `V_T`: view importance (paper eq. 1 with the sharpness of eq. 5).
    pub view: Vec<f64>,
    /// Per face `E_T`: sum of the angle-weighted irradiance estimates `J` (direct and indirect).
    pub irradiance: Vec<f64>,
    /// Per face `M_T`: the irradiance estimates (one per view vertex that gathers light), each counted
    /// with the weight it has in `E_T`, its path's sharpness `s`. Importance gathered before the weights
    /// counted them one each.
    pub estimates: Vec<f64>,
    /// Per face `S_T`: silhouette importance (paper eq. 4).
    pub silhouette: Vec<f64>,
    /// Per face `C_T`: the same estimates as `M_T`, each counted one. It says how many estimates the
    /// mean `E_T / M_T` rests on, which the sharpness-weighted `M_T` cannot, and so how far the mean is
    /// shrunk toward its neighbours' ([`MeshImportance::irradiance_means`]). Empty in importance gathered
    /// before it was recorded (store versions 1 to 5, [`GATHER_RULES`] 3 and less), whose means are not
    /// shrunk.
    pub counts: Vec<u64>,
}

impl MeshImportance {
    /// Empty accumulators for a mesh of `faces` faces.
    pub fn zeroed(mesh: u32, faces: usize) -> MeshImportance {
        MeshImportance {
            mesh,
            iterations: 0,
            seed: 0,
            width: 0,
            height: 0,
            max_depth: 0,
            e_mean: 0.0,
            l_mean: 0.0,
            d_mean: 0.0,
            shadow: 0.0,
            view: vec![0.0; faces],
            irradiance: vec![0.0; faces],
            estimates: vec![0.0; faces],
            silhouette: vec![0.0; faces],
            counts: vec![0; faces],
        }
    }

    /// Number of faces.
    pub fn face_count(&self) -> usize {
        self.view.len()
    }

    /// `sum V_T`.
    pub fn view_sum(&self) -> f64 {
        self.view.iter().sum()
    }

    /// `sum E_T`.
    pub fn irradiance_sum(&self) -> f64 {
        self.irradiance.iter().sum()
    }

    /// `sum S_T`.
    pub fn silhouette_sum(&self) -> f64 {
        self.silhouette.iter().sum()
    }

    /// `sum M_T`.
    pub fn estimate_count(&self) -> f64 {
        self.estimates.iter().sum()
    }

    /// Check what a reader or a writer relies on: four streams of one length (and the counts of that
    /// length or none), every value finite and not negative, at least one iteration. The message says
    /// what is wrong.
    pub fn check(&self) -> std::result::Result<(), String> {
        let n = self.view.len();
        if self.irradiance.len() != n
            || self.estimates.len() != n
            || self.silhouette.len() != n
            || !(self.counts.is_empty() || self.counts.len() == n)
        {
            return Err(format!(
                "per-face streams differ in length: {} view, {} irradiance, {} estimates, {} silhouette, {} counts",
                n,
                self.irradiance.len(),
                self.estimates.len(),
                self.silhouette.len(),
                self.counts.len()
            ));
        }
        if self.iterations == 0 {
            return Err("no iterations".into());
        }
        for (what, x) in [
            ("E_mean", self.e_mean),
            ("L_mean", self.l_mean),
            ("D_mean", self.d_mean),
            ("ISS_M", self.shadow),
        ] {
            if !(x.is_finite() && x >= 0.0) {
                return Err(format!("{what} is {x}, not a finite non-negative number"));
            }
        }
        for (what, v) in [
            ("view importance", &self.view),
            ("irradiance importance", &self.irradiance),
            ("estimate weight", &self.estimates),
            ("silhouette importance", &self.silhouette),
        ] {
            if let Some(i) = v.iter().position(|x| !(x.is_finite() && *x >= 0.0)) {
                return Err(format!("{what} of face {i} is {}", v[i]));
            }
        }
        Ok(())
    }
}

/// Per pixel, what the shadow tests found over all iterations (paper figure 10): occluded next-event
/// estimates that recorded shadow importance, those that also found a silhouette, and those whose shadow
/// was outshone by other light (so recorded nothing).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ShadowMasks {
    pub width: u32,
    pub height: u32,
    /// Row-major from the top left, one count per pixel.
    pub shadow: Vec<u32>,
    pub silhouette: Vec<u32>,
    pub outshone: Vec<u32>,
}

/// What [`gather()`] found: the accumulators of every mesh of the proxy and the optional masks.
#[derive(Clone, Debug, PartialEq)]
pub struct Importance {
    pub iterations: u32,
    pub seed: u64,
    pub width: u32,
    pub height: u32,
    pub max_depth: u32,
    pub e_mean: f64,
    pub l_mean: f64,
    pub d_mean: f64,
    /// Indexed by the scene's mesh index; `None` for meshes without geometry in the proxy.
    pub meshes: Vec<Option<MeshImportance>>,
    pub masks: Option<ShadowMasks>,
    /// The exposure scale the outshining test judged at ([`GatherOptions::exposure`] resolved).
    pub exposure: f32,
    /// With [`Iterations::Auto`], the noise after each round ([`stable`]); empty for a fixed count.
    pub rounds: Vec<stable::Round>,
}

impl Importance {
    /// The accumulators of one mesh.
    pub fn mesh(&self, mesh: u32) -> Option<&MeshImportance> {
        self.meshes.get(mesh as usize).and_then(|m| m.as_ref())
    }
}
