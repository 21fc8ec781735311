//! The gathering pass (ALGORITHM.md section 3): camera paths of the path tracer, one per pixel and
//! iteration with a jittered pixel position ([`crate::trace::trace_pixel_sample`]), watched by a
//! [`PathObserver`] that adds each event to the raw accumulators.
//!
//! Events, for a view vertex `z_i` on face `T` with shading normal `n`, throughput `beta` and sharpness `s`:
//! 1. every hit: `V_T += s (1 - |<n, w_in>|)`;
//! 2. every next-event estimate: `J = s lum(beta dE) (1 - |<n, w_light>|)` enters `E_T` when the light is
//!    visible (an occluded estimate is an estimate of zero);
//! 3. the path's end: walking back, the radiance `L_in` that arrived along each sampled direction `w` gives
//!    `dE = L_in |<n, w>| / (pdf survival)`, and `J = s lum(beta dE) (1 - |<n, w>|)` enters `E_T`; every
//!    vertex that gathers light (all but one ended by the depth limit) is one estimate, whether its light
//!    was visible or not, and a path ended by Russian roulette keeps what it gathered (the weights carry
//!    the survival probability);
//! 4. an occluded estimate: the first two faces `h1`, `h2` from the light sample `y` towards `z_i` (one
//!    traversal), the third check (`h2 -> z_i` free, else nothing), the penumbra weight
//!    `W = (1 / (1 + d_pen))^2` with `d_pen = a |h1 - z_i| / |y - h1|`, the outshining test (when the
//!    pixel's paths are done), then `ISS_M(h1) += s lum(beta dE) W` and, when `h1` and `h2` are
//!    faces of one instance that share a corner or an edge and fold ([`silhouette_pair`]: not a face and
//!    its coplanar double, as in a double-sided sheet, nor coplanar neighbours; the paper asks for an
//!    edge, and a corner finds the same silhouettes more often), `S_T += s lum(beta L_NEE) W` on both;
//!    here `dE` and `L_NEE` are without the estimate's MIS weight.
//!
//! **Every estimate weighs its path's sharpness `s`, in the sums and in the counts.** `E_T / M_T` is the
//! mean of `J` over the face's estimates, each weighted by `s`: `E_T += s J`, `M_T += s`. Counting every
//! estimate as one (as before, and as ALGORITHM.md has it) let the many near-zero estimates of paths that
//! reached a face after a diffuse bounce dilute the mean of the few that saw it directly: a face in a closed
//! room, where every surface is reached by bounced paths, lost irradiance density against the same face
//! in an open scene. `V_T` (a sum of `s`-weighted hits) and the scene means are over the same weights:
//! `E_mean = sum E_T / sum M_T`, `L_mean = sum s lum(beta L_NEE) / sum M_T`, `D_mean = sum s lum(beta dE)
//! / sum M_T`.
//!
//! **Deviation: the sharpness `s` weights the irradiance `J` itself too.** ALGORITHM.md applies `s` to view
//! and shadow importance only, so a surface reached only after a diffuse bounce (the underside of an
//! out-of-view caster, lit by the floor below it) collected its full mean irradiance, `beta` being near
//! the albedo after a diffuse bounce: on the figure-1 scene that gave the caster's dark underside 3022 of
//! its 6322 faces and its shadow silhouette 511. Its detail does not show: diffuse interreflection blurs
//! it away, which is what `s` measures (paper eq. 5, and figure 3: view-path vertices add importance
//! directly *unless they bounced off a diffuse surface*; the light they pass back still counts, as the
//! indirect estimate `J(dE_trace)` of the vertices before the bounce, whose `s` is unchanged). A surface
//! seen in a mirror keeps its `s` and its importance. With the weighted mean above, a face seen only
//! after a diffuse bounce has the mean `s x`, a face seen directly the mean `x` however many bounced paths
//! also reach it. Measured in README (figure-1 table).
//!
//! Choices ALGORITHM.md leaves to the implementation, fixed here:
//! - In `E_T` (and `D_mean`), `dE_NEE` is the estimate's value as it enters the renderer's estimate
//!   (MIS-weighted) times the throughput `beta`: what the estimate added to the pixel, the BSDF-sampled
//!   hits of lights adding the rest through the walk back. The shadow terms (and `L_mean`, their
//!   divisor) take `dE` and `L_NEE` without the MIS weight: a shadow blocks the whole light, and no
//!   BSDF-sampled ray counts shadows, so MIS-weighted they missed the part of a large light that BSDF
//!   sampling would have found. The same `beta` weights every term, as section 3.2 says.
//! - **Area lights are patches**, not triangles ([`crate::trace::LightPatch`]): the connected parts of
//!   each emissive primitive instance. The penumbra of a patch of several triangles is sized by its
//!   whole surface ([`crate::trace::LightShape::extent`]), so a panel tessellated into 512 triangles casts
//!   the soft shadow of a panel (the paper's figure 8), not the sharp one of a 512th of it; the
//!   outshining test leaves the whole patch out of "the other light"; and an emitter that hides part of
//!   itself (the far side of a two-sided lamp) casts no shadow.
//! - **The outshining test** (paper section 3.3: the ratio of `L_NEE(z)` to `L(z)` through the
//!   display, under [`OUTSHINE_RATIO`]) compares what the vertex shows without the shadowed light with what
//!   that light adds, and `L(z)` is the radiance the paths found, not one more light sample: a shadow
//!   filled in by inter-reflection, or by another light, is outshone alike. An occluded estimate waits for
//!   the end of its pixel (its paths are traced one after another). A vertex the pixel's paths reached
//!   through mirrors only (the camera's hit above all) is about one point, so without light `g` it shows
//!   the mean over those paths of their whole estimate there (emission, next-event estimate, and what the
//!   continuation found, through the BSDF weight), less their visible estimates of `g`: since each
//!   estimate stands for all lights, that is every other light, the emission and the reflected light.
//!   Light `g` adds the mean of its occluded estimates, each taken as an estimate of `g` alone (times
//!   the probability that `g` was the light picked) and without the MIS weight. This measures the
//!   shadow's depth, not how much of the pixel it covers (a pixel at a shadow's edge, mostly lit, would
//!   otherwise call the edge outshone), and the mean over the pixel's paths keeps one path's bright
//!   bounce from deciding. A vertex after a rough bounce is a point of its own, judged by its own path's
//!   estimate. The previous test (rules 2) used one more light sample of the other lights, which never
//!   saw reflected light and drew numbers from the path's random stream; the gathering's paths are now
//!   the renderer's exactly. A ratio that is not a number (nothing displayed at all) counts as outshone.
//! - `E_mean`, `L_mean` and `D_mean` are over the whole scene, with `L_NEE` taken for every next-event
//!   estimate, visible or not. `D_mean` divides `ISS_M`, which (paper eq. 6) has no view factor
//!   `(1 - |<n, w>|)`: dividing it by `E_mean`, which has, overweighted shadows by the inverse of the
//!   scene's mean view factor (2x for light at 60 degrees off the receivers' normal).
//!
//! Memory: per band the accumulators are sparse (only the faces its paths touched), and at most a few
//! bands per thread are alive at a time, merged into the dense totals in band order as they finish. This
//! is why the loop is here rather than [`crate::trace::render_observed`], which keeps every band's
//! observer until the image is done (a dense copy of the accumulators per band would be bands x faces);
//! the bands, the pixel order and the random streams are the same as the renderer's.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};
use std::sync::atomic::{AtomicU64, Ordering};

use glam::Vec3;

use super::{Importance, MeshImportance, ShadowMasks};
use crate::error::{Error, Result, Setting};
use crate::trace::render::BAND_ROWS;
use crate::trace::sampling::{luminance, mix64};
use crate::trace::{
    segment_ray, tone_map, trace_pixel_sample, CameraPass, Hit, LightShape, NeeEvent, PathEnd, PathObserver,
    PathRecord, ProxyScene, RenderOptions, Rng, ShadowTest, Visibility,
};

/// Weber-Fechner threshold of the outshining test (paper section 3.3): a shadow whose tone-mapped
/// contrast `(T(L_lit) - T(L_rest)) / T(L_lit)` is below this is invisible.
pub const OUTSHINE_RATIO: f32 = 0.02;

/// How many camera paths per pixel a gathering takes (`--iterations auto|N`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Iterations {
    /// Exactly `N`, shared by the cameras (the first ones taking one more where `N` does not divide).
    Fixed(u32),
    /// In rounds, until the vertex budgets and the per-vertex ranking are stable within their noise
    /// ([`super::stable`]), at most [`AUTO_MAX_ITERATIONS`]: every camera takes the same count.
    Auto,
}

/// The most iterations [`Iterations::Auto`] takes, when the noise never settles under its bounds.
pub const AUTO_MAX_ITERATIONS: u32 = 256;

/// The camera paths (per camera) of [`Iterations::Auto`]'s first round: 2 iterations at the default
/// 800x600, and as many paths at any other image size, but never fewer than [`AUTO_MIN_ITERATIONS`]
/// ([`auto_first_round`]). It was 4 until the silhouettes were found at a shared corner (session 34):
/// with them the demo's ranking noise after 2 iterations is under the bound, and its image error at 2
/// iterations within the spread of 100 (README, "Silhouettes at a shared corner"). What importance gives the
/// reduction changes with the paths beyond its noise: a bias both halves share, which their difference
/// cannot see (a face's irradiance mean from few estimates, shrunk toward its ring). Starting from 1
/// iteration at 800x600, the mirror and panel-lit scenes stopped after 1 and 2 with 8% and 18% more
/// image error than 100 iterations give, their noise under its bounds (two importance seeds; README,
/// "Converged importance"). The minimum is in paths, not iterations, because that bias is: gathered at
/// 200x150 with a first round of 4 iterations, the environment-lit scene's noise stayed near 0.5 from 4
/// to 27 iterations instead of falling with the paths, and auto stopped at 13-39 iterations with 17% more
/// RMSE and 6% more FLIP than 100 iterations there give; from 64 iterations (this minimum until session
/// 34, 32 now) its noise is 0.20-0.27 and its error that of 100 (session 27, four seeds;
/// [`super::stable::RANKING_NOISE`]).
pub const AUTO_MIN_PATHS: u64 = 2 * 800 * 600;

/// The least iterations of [`Iterations::Auto`]'s first round, however large the image. Importance
/// depends on the paths per pixel and not only on the paths (the outshining test, for one, judges a
/// shadow against the radiance of its own pixel's paths): gathered at 1600x1200, the demo's first round
/// of 1 iteration ([`AUTO_MIN_PATHS`] paths, ranking noise 0.31-0.38) stopped with RMSE 0.00186 (spread
/// 0.00117) and FLIP 0.00163 against 0.00140 and 0.00154 for 100 iterations at 800x600, where 2
/// iterations there gave 0.00142 and 0.00157 and 4 gave 0.00125 and 0.00153 (session 27, four
/// importance seeds).
pub const AUTO_MIN_ITERATIONS: u32 = 2;

/// The iterations (per camera) of [`Iterations::Auto`]'s first round for a `width x height` image: at
/// least [`AUTO_MIN_PATHS`] paths and [`AUTO_MIN_ITERATIONS`], at most `most`.
pub fn auto_first_round(width: u32, height: u32, most: u32) -> u32 {
    let pixels = (width as u64 * height as u64).max(1);
    AUTO_MIN_PATHS
        .div_ceil(pixels)
        .max(AUTO_MIN_ITERATIONS as u64)
        .clamp(1, most.max(1) as u64) as u32
}

impl Iterations {
    /// `auto` or a count of at least 1 (`--iterations`).
    pub fn parse(s: &str) -> std::result::Result<Iterations, String> {
        if s.eq_ignore_ascii_case("auto") {
            return Ok(Iterations::Auto);
        }
        match s.parse::<u32>() {
            Ok(0) => Err("must be at least 1, or auto".into()),
            Ok(n) => Ok(Iterations::Fixed(n)),
            Err(_) => Err(format!("`{s}` is neither a count nor auto")),
        }
    }

    /// The fixed count, if it is one.
    pub fn fixed(self) -> Option<u32> {
        match self {
            Iterations::Fixed(n) => Some(n),
            Iterations::Auto => None,
        }
    }
}

impl std::fmt::Display for Iterations {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Iterations::Fixed(n) => write!(f, "{n}"),
            Iterations::Auto => f.write_str("auto"),
        }
    }
}

/// A count is written as a number (as records from before `auto` have it), `auto` as the string.
impl serde::Serialize for Iterations {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            Iterations::Fixed(n) => s.serialize_u32(*n),
            Iterations::Auto => s.serialize_str("auto"),
        }
    }
}

impl<'de> serde::Deserialize<'de> for Iterations {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Iterations, D::Error> {
        #[derive(serde::Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Count(u32),
            Word(String),
        }
        match Raw::deserialize(d)? {
            Raw::Count(n) => Ok(Iterations::Fixed(n)),
            Raw::Word(w) if w == "auto" => Ok(Iterations::Auto),
            Raw::Word(w) => Err(serde::de::Error::custom(format!(
                "iterations `{w}`: a count or \"auto\""
            ))),
        }
    }
}

/// What to gather.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GatherOptions {
    /// `N`: camera paths per pixel, or `auto`.
    pub iterations: Iterations,
    pub width: u32,
    pub height: u32,
    pub seed: u64,
    /// Bounces of a path (see [`crate::trace::path`]).
    pub max_depth: u32,
    /// Record the per-pixel [`ShadowMasks`].
    pub masks: bool,
    /// The outshining test (on by default; off only to measure what it removes).
    pub outshining: bool,
    /// The cameras to gather from (`--camera`, [`ProxyScene::pick_cameras`]): none is the scene's
    /// first. Several share the iterations (paths per pixel), the first ones taking one more where the
    /// count does not divide, so that `V_T / N` and the other means are over all of them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cameras: Vec<String>,
    /// The display exposure the outshining test judges shadows at (`--exposure`): automatic by default,
    /// from the log-average luminance of a small preview render (`preview_exposure`), so the same scene
    /// lit in other units (Blender's watts as candela) is reduced the same way. Records written before
    /// this setting existed judged at EV 0.
    #[serde(default = "crate::trace::Exposure::legacy")]
    pub exposure: crate::trace::Exposure,
    /// Which estimators the gathering used ([`GATHER_RULES`]): what a job records, so that a gathering
    /// made by an earlier build (recorded without it, read as 1) is not taken for one of today's.
    #[serde(default = "legacy_rules")]
    pub rules: u32,
    /// With `iterations: auto`, which stop rule decided the count ([`AUTO_RULES`]): what a job records
    /// ([`GatherOptions::keyed`]), so that an automatic gathering of an earlier build, which would stop
    /// elsewhere today, is not taken for one of today's. None with a fixed count, and in records of
    /// `auto` from before session 27.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub auto_rules: Option<u32>,
    /// The environment map lighting the scene (`--environment`), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub environment: Option<crate::trace::EnvironmentSpec>,
}

/// The estimators of [`gather`]: 6 finds a silhouette where the first two faces a shadow ray meets share
/// a corner and fold (`silhouette_pair`; session 34), not only an edge; 5 takes the automatic exposure
/// from an eighth-resolution preview (`preview_exposure`) and traces each shadow ray once, from the light
/// ([`crate::trace::ShadowTest::Blockers`]), so that a record of an earlier build is gathered again
/// rather than taken for today's (session 28); 4 counts each face's estimates one each beside their
/// weights (`C_T`, which the irradiance means are shrunk in; store version 6); 3 judges outshining
/// against the radiance the pixel's paths found and takes the shadow terms without MIS weights; 2 weighs
/// every estimate by its path's sharpness in `M_T` and the scene means and records `D_mean` (store
/// version 3); 1 was before.
pub const GATHER_RULES: u32 = 6;

fn legacy_rules() -> u32 {
    1
}

/// The stop rule of [`Iterations::Auto`]: 3 starts from [`AUTO_MIN_PATHS`] paths, 2 iterations at
/// 800x600 (session 34, with the silhouettes of [`GATHER_RULES`] 6); 2 started from 4 iterations' paths
/// and at least [`AUTO_MIN_ITERATIONS`], and stopped at [`super::stable::RANKING_NOISE`] 0.45 (session
/// 27), as 3 does; 1 (recorded as none) started from 4 iterations and stopped at 0.2.
pub const AUTO_RULES: u32 = 3;

impl Default for GatherOptions {
    fn default() -> Self {
        GatherOptions {
            iterations: Iterations::Fixed(100),
            width: 800,
            height: 600,
            seed: 0,
            max_depth: 16,
            masks: false,
            outshining: true,
            cameras: Vec::new(),
            exposure: crate::trace::Exposure::Auto,
            rules: GATHER_RULES,
            auto_rules: None,
            environment: None,
        }
    }
}

impl GatherOptions {
    /// These options as a job keys and records them: this build's estimators ([`GATHER_RULES`]) and,
    /// with [`Iterations::Auto`], its stop rule ([`AUTO_RULES`]).
    pub fn keyed(&self) -> GatherOptions {
        GatherOptions {
            rules: GATHER_RULES,
            auto_rules: (self.iterations == Iterations::Auto).then_some(AUTO_RULES),
            ..self.clone()
        }
    }

    pub(crate) fn check(&self) -> Result<()> {
        if self.iterations == Iterations::Fixed(0) {
            return Err(Error::invalid(Setting::Iterations, "must be at least 1"));
        }
        if self.width == 0 {
            return Err(Error::invalid(Setting::Width, "must be at least 1"));
        }
        if self.height == 0 {
            return Err(Error::invalid(Setting::Height, "must be at least 1"));
        }
        Ok(())
    }

    fn render_options(&self) -> RenderOptions {
        RenderOptions {
            width: self.width,
            height: self.height,
            spp: self.iterations.fixed().unwrap_or(1),
            seed: self.seed,
            max_depth: self.max_depth,
            ..Default::default()
        }
    }
}

/// Gather importance on the proxy.
pub fn gather(scene: &ProxyScene, opts: &GatherOptions) -> Result<Importance> {
    gather_with_progress(scene, opts, None)
}

/// [`gather`] with a callback `progress(rows done, rows total)`, called from worker threads.
pub fn gather_with_progress(
    scene: &ProxyScene,
    opts: &GatherOptions,
    progress: Option<&(dyn Fn(u64, u64) + Sync)>,
) -> Result<Importance> {
    gather_from(scene, opts, progress, None)
}

/// [`gather_with_progress`], with `auto`'s first round of `first` iterations instead of
/// [`auto_first_round`]'s (tests of the rounds on small images).
fn gather_from(
    scene: &ProxyScene,
    opts: &GatherOptions,
    progress: Option<&(dyn Fn(u64, u64) + Sync)>,
    first: Option<u32>,
) -> Result<Importance> {
    opts.check()?;
    let ro = opts.render_options();
    let settings = ro.settings();
    let (w, h) = (opts.width, opts.height);
    let cameras = scene.pick_cameras(&opts.cameras, w.max(1) as f32 / h.max(1) as f32)?;
    let k = cameras.len() as u32;
    if let Iterations::Fixed(n) = opts.iterations {
        if n < k {
            return Err(Error::invalid(
                Setting::Iterations,
                format!("must be at least the number of cameras chosen ({k}), not {n}"),
            ));
        }
    }
    let exposure = match cameras.first() {
        Some(c) => preview_exposure(scene, opts, c),
        None => 1.0,
    };
    // The scratch budget, shared by the cameras.
    let lists_budget = scene.scratch_budget() / k.max(1) as u64;
    let passes: Vec<CameraPass> = cameras
        .iter()
        .map(|c| CameraPass::new(scene, c, &ro, &settings).with_lists(lists_budget))
        .collect();
    let tracer = Tracer {
        opts,
        exposure,
        done: AtomicU64::new(0),
        planned: AtomicU64::new(0),
        progress,
    };
    let n = match opts.iterations {
        Iterations::Fixed(n) => n,
        Iterations::Auto => {
            let most = (AUTO_MAX_ITERATIONS / k.max(1)).max(1);
            let first = first.unwrap_or_else(|| auto_first_round(w, h, most)).clamp(1, most);
            return Ok(gather_until_stable(scene, &tracer, &passes, first, most));
        }
    };
    tracer.plan(h as u64 * n as u64);
    let mut totals = [Totals::new(scene, opts)];
    // Camera c takes the iterations `first..first + n_c`: each sample's random stream stays a function
    // of (seed, iteration, pixel), and one camera gathers exactly as before. The shadow masks (a
    // picture) are the first camera's.
    let mut first = 0;
    for (c, pass) in passes.iter().enumerate() {
        let n_c = n / k + u32::from((c as u32) < n % k);
        let iterations: Vec<u32> = (first..first + n_c).collect();
        tracer.camera(pass, &iterations, c == 0, &mut totals);
        first += n_c;
    }
    let [totals] = totals;
    Ok(totals.finish(opts, n, exposure, Vec::new()))
}

/// [`Iterations::Auto`]: rounds of iterations, the first of [`AUTO_MIN_PATHS`] paths, every camera taking
/// the same count (camera `c`'s `j`-th iteration is `c + k j`, so the random streams stay distinct),
/// until [`super::stable`] finds the budgets and the ranking stable. The noise is estimated from two independent halves of the pixels, a
/// checkerboard (every pixel has its own random streams, and neighbouring pixels see nearly the same
/// surfaces, so the halves are two samples of one distribution), and the result is their sum.
fn gather_until_stable(
    scene: &ProxyScene,
    tracer: &Tracer<'_>,
    passes: &[CameraPass<'_>],
    first: u32,
    most: u32,
) -> Importance {
    let opts = tracer.opts;
    let k = passes.len().max(1) as u32;
    let mut halves = [Totals::new(scene, opts), Totals::new(scene, opts)];
    let pixels = checkerboard_pixels(opts.width, opts.height);
    let areas = super::stable::Areas::of(scene);
    let mut rounds = Vec::new();
    let (mut done, mut next) = (0u32, first);
    loop {
        tracer.plan(opts.height as u64 * (next - done) as u64 * k as u64);
        for (c, pass) in passes.iter().enumerate() {
            let iterations: Vec<u32> = (done..next).map(|j| c as u32 + k * j).collect();
            tracer.camera(pass, &iterations, c == 0, &mut halves);
        }
        done = next;
        let [a, b] = &mut halves;
        let noise = super::stable::noise(scene, &areas, a.view(k * done, pixels[0]), b.view(k * done, pixels[1]));
        rounds.push(super::stable::Round {
            iterations: k * done,
            noise,
        });
        if noise.is_stable() || done >= most {
            break;
        }
        next = super::stable::next_round(done).min(most);
    }
    let [mut sum, other] = halves;
    sum.add(other);
    sum.finish(opts, k * done, tracer.exposure, rounds)
}

/// Pixels of the two checkerboard halves of a `w x h` image: `(x + y)` even, and odd.
fn checkerboard_pixels(w: u32, h: u32) -> [u64; 2] {
    let even_rows = h.div_ceil(2) as u64;
    let odd_rows = (h / 2) as u64;
    let (wide, narrow) = (w.div_ceil(2) as u64, (w / 2) as u64);
    [
        even_rows * wide + odd_rows * narrow,
        even_rows * narrow + odd_rows * wide,
    ]
}

/// Traces the camera passes of a gathering into totals, and reports progress.
struct Tracer<'a> {
    opts: &'a GatherOptions,
    exposure: f32,
    /// Rows traced and rows planned, each row counted once per iteration of its pass.
    done: AtomicU64,
    planned: AtomicU64,
    progress: Option<&'a (dyn Fn(u64, u64) + Sync)>,
}

impl Tracer<'_> {
    /// Plan `rows` more row-iterations.
    fn plan(&self, rows: u64) {
        self.planned.fetch_add(rows, Ordering::Relaxed);
    }

    /// Every pixel of `pass` at `iterations`, in bands merged into `totals` in band order: into one, or
    /// into two by the pixel's checkerboard half ([`gather_until_stable`]). `first_camera` records the
    /// shadow masks (a picture of the first camera).
    fn camera(&self, pass: &CameraPass<'_>, iterations: &[u32], first_camera: bool, totals: &mut [Totals]) {
        let opts = self.opts;
        let (w, h) = (opts.width, opts.height);
        let bands = h.div_ceil(BAND_ROWS);
        let halves = totals.len();
        let split = halves > 1;
        let band_opts = GatherOptions {
            masks: opts.masks && first_camera,
            ..opts.clone()
        };
        let trace_band = |b: u32| -> Vec<BandObserver> {
            let mut obs: Vec<BandObserver> = (0..halves)
                .map(|_| BandObserver::new(b, &band_opts, self.exposure))
                .collect();
            let mut record = PathRecord::default();
            let y0 = b * BAND_ROWS;
            for y in y0..(y0 + BAND_ROWS).min(h) {
                for x in 0..w {
                    let o = &mut obs[if split { ((x + y) & 1) as usize } else { 0 }];
                    for &it in iterations {
                        trace_pixel_sample(pass, (x, y), it, &mut record, o);
                    }
                }
                let d = self.done.fetch_add(iterations.len() as u64, Ordering::Relaxed);
                if let Some(p) = self.progress {
                    p(d + iterations.len() as u64, self.planned.load(Ordering::Relaxed));
                }
            }
            obs.into_iter().map(BandObserver::finish).collect()
        };
        // Every thread takes the next band, traces it and hands it in; whoever hands in the band the
        // merge waits for merges it and every later one already in, in band order, so the totals are the
        // same on any thread count. No thread waits for the others at batch ends: a batch of bands traced
        // in parallel and then merged on one thread left the other threads idle while its last band
        // finished and while it was merged (the demo's gathering at 4 iterations took about 5% longer). A
        // thread runs at most `window` bands ahead of the merge, which bounds the bands alive at once.
        let threads = rayon::current_num_threads().max(1);
        let window = (4 * threads).clamp(1, 1 << 16) as u32;
        let next = std::sync::atomic::AtomicU32::new(0);
        let merge = std::sync::Mutex::new(BandMerge {
            next: 0,
            ready: std::collections::BTreeMap::new(),
            merging: false,
            failed: false,
        });
        let merged = std::sync::Condvar::new();
        let totals = std::sync::Mutex::new(totals);
        rayon::scope(|s| {
            for _ in 0..threads {
                s.spawn(|_| {
                    let _failing = FailOnUnwind {
                        merge: &merge,
                        merged: &merged,
                    };
                    loop {
                        let b = next.fetch_add(1, Ordering::Relaxed);
                        if b >= bands {
                            break;
                        }
                        // The band the merge waits for is never behind this wait: it was taken first. After
                        // a thread's panic (a bug) its band never comes, so the others stop.
                        let mut m = merged
                            .wait_while(lock(&merge), |m| !m.failed && b >= m.next.saturating_add(window))
                            .unwrap_or_else(std::sync::PoisonError::into_inner);
                        if m.failed {
                            break;
                        }
                        drop(m);
                        let r = trace_band(b);
                        m = lock(&merge);
                        m.ready.insert(b, r);
                        if m.merging {
                            continue;
                        }
                        m.merging = true;
                        loop {
                            let n = m.next;
                            let Some(r) = m.ready.remove(&n) else {
                                m.merging = false;
                                break;
                            };
                            drop(m);
                            for (t, o) in lock(&totals).iter_mut().zip(r) {
                                t.merge(o);
                            }
                            m = lock(&merge);
                            m.next = n + 1;
                            merged.notify_all();
                        }
                    }
                });
            }
        });
    }
}

/// The bands traced and not yet merged, and the next band the merge takes.
struct BandMerge {
    next: u32,
    ready: std::collections::BTreeMap<u32, Vec<BandObserver>>,
    /// A thread is merging: the others hand their bands in and go on.
    merging: bool,
    /// A thread panicked tracing its band: the scope ends and re-raises the panic.
    failed: bool,
}

/// Marks the merge failed if a thread unwinds (a panic tracing or merging a band), so that no thread waits
/// for a band that will not come.
struct FailOnUnwind<'a> {
    merge: &'a std::sync::Mutex<BandMerge>,
    merged: &'a std::sync::Condvar,
}

impl Drop for FailOnUnwind<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            lock(self.merge).failed = true;
            self.merged.notify_all();
        }
    }
}

/// A mutex's guard, also after a thread panicked holding it (the gathering's panics are bugs, which
/// propagate out of the scope anyway).
fn lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The light's width `a` seen along the unit ray direction `r` ([`LightShape::extent`]): the shortest edge
/// of a one-triangle light projected onto the plane perpendicular to `r`, `min |e - r (r . e)|`
/// (ALGORITHM.md section 3.4), the minor axis of a larger light's projected extent. Zero for punctual
/// lights.
pub fn light_extent(shape: &LightShape, r: Vec3) -> f32 {
    shape.extent(r)
}

/// `W(d_pen) = (1 / (1 + d_pen))^2` with `d_pen = a |h1 - z| / |y - h1|` (intercept theorem, paper
/// figure 6): `y` the light sample, `h1` the first occluder hit, `z` the receiver, `a` the
/// [`light_extent`]. A penumbra that cannot be measured (occluder on the light) weighs nothing.
pub fn penumbra_weight(a: f32, y: Vec3, h1: Vec3, z: Vec3) -> f32 {
    if a <= 0.0 {
        return 1.0;
    }
    let d = a * (h1 - z).length() / (y - h1).length();
    if d.is_finite() {
        1.0 / ((1.0 + d) * (1.0 + d))
    } else {
        0.0
    }
}

/// Luminance of the display colour of a radiance at exposure `scale`.
fn display_luminance(l: Vec3, scale: f32) -> f32 {
    luminance(Vec3::from(tone_map((l * scale).to_array())))
}

/// The exposure scale of a gathering: `2^EV`, or automatic from a preview of the first camera at an
/// eighth of the resolution (at least 16 x 12), 4 paths per pixel, the gathering's seed and depth: the
/// log-average luminance of the pixels that show anything maps to middle grey, as `meshlight render`
/// exposes. Deterministic, and 1/64 of the paths of one iteration: at 4 iterations (auto's first round)
/// the quarter-resolution preview used before session 28 was 6% of the gathering, and on the demo and
/// the five fidelity scenes it gave the same value to the 1/16 stop but for one (the casters, 1/16 stop
/// apart), while a quarter resolution at 1 path per pixel moved it by up to 0.3 stop. The automatic value
/// is rounded to 1/16 stop, so that lights scaled by a power of two (any unit change by one) are judged
/// bit for bit alike, and the preview's noise does not move it.
pub fn preview_exposure(scene: &ProxyScene, opts: &GatherOptions, camera: &crate::trace::Camera) -> f32 {
    use crate::trace::Exposure;
    match opts.exposure {
        Exposure::Ev(ev) => 2f32.powf(ev),
        Exposure::Auto => {
            let (w, h) = ((opts.width / 8).max(16), (opts.height / 8).max(12));
            let img = crate::trace::render(
                scene,
                &crate::trace::RenderOptions {
                    width: w,
                    height: h,
                    spp: 4,
                    seed: opts.seed,
                    max_depth: opts.max_depth,
                    camera: Some(*camera),
                    ..Default::default()
                },
            );
            let ev = Exposure::Auto.of(&img).log2();
            if ev.is_finite() {
                ((ev * 16.0).round() / 16.0).exp2()
            } else {
                1.0
            }
        }
    }
}

/// Hashes the packed `(mesh, face)` keys (the SplitMix64 finaliser spreads them over all bits).
#[derive(Default)]
struct KeyHasher(u64);

impl Hasher for KeyHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = mix64(self.0 ^ b as u64);
        }
    }
    fn write_u32(&mut self, x: u32) {
        self.0 = mix64(self.0 ^ x as u64);
    }
    fn write_u64(&mut self, x: u64) {
        self.0 = mix64(self.0 ^ x);
    }
}

type KeyMap<K> = HashMap<K, u32, BuildHasherDefault<KeyHasher>>;

/// One face's accumulators within a band.
#[derive(Clone, Copy, Debug, Default)]
struct FaceAcc {
    mesh: u32,
    face: u32,
    view: f64,
    irradiance: f64,
    silhouette: f64,
    estimates: f64,
    /// `C_T`: the estimates counted one each.
    count: u64,
}

/// What the path observer of one band gathered: sparse face accumulators in order of first touch, the
/// shadow importance of the meshes it touched, the `L_NEE` sum and its part of the masks.
struct BandObserver {
    index: KeyMap<u64>,
    faces: Vec<FaceAcc>,
    /// The face last looked up: its key and its index in `faces` (no key is `u64::MAX`).
    last: (u64, u32),
    shadow_index: KeyMap<u32>,
    shadow: Vec<(u32, f64)>,
    /// `sum s lum(beta L_NEE)` and `sum s lum(beta dE)` (the scene means' numerators).
    l_sum: f64,
    d_sum: f64,
    outshining: bool,
    /// The display exposure of the outshining test.
    exposure: f32,
    y0: u32,
    width: u32,
    pixel: usize,
    /// Per pixel of the band: (shadow, silhouette, outshone) counts.
    masks: Option<Vec<[u32; 3]>>,
    /// The current pixel's occluded estimates, settled when its last path is done, and per depth the sum
    /// and count of the radiance its paths' vertices showed (both reused from pixel to pixel).
    pending: Vec<PendingShadow>,
    at_depth: Vec<(Vec3, u32)>,
    /// Where the current path's estimates start in `pending`, and scratch for what its vertices showed.
    path_pending: usize,
    shown: Vec<Vec3>,
    /// The outshining test's view of the pixel's vertices reached through mirrors: per (depth, light
    /// group) the sum of their visible estimates of that light, and (scratch) the count and sum of its
    /// occluded ones and the verdict; the verdict of each pending estimate; the light group each vertex
    /// of the current path estimated visibly.
    lights_at: Vec<(u32, u32, Vec3, u32, Vec3, bool)>,
    verdicts: Vec<bool>,
    visible_group: Vec<Option<u32>>,
}

impl BandObserver {
    fn new(band: u32, opts: &GatherOptions, exposure: f32) -> BandObserver {
        let y0 = band * BAND_ROWS;
        let rows = BAND_ROWS.min(opts.height - y0);
        BandObserver {
            index: KeyMap::default(),
            faces: Vec::new(),
            last: (u64::MAX, 0),
            shadow_index: KeyMap::default(),
            shadow: Vec::new(),
            l_sum: 0.0,
            d_sum: 0.0,
            outshining: opts.outshining,
            exposure,
            y0,
            width: opts.width,
            pixel: 0,
            masks: opts.masks.then(|| vec![[0u32; 3]; rows as usize * opts.width as usize]),
            pending: Vec::new(),
            at_depth: Vec::new(),
            path_pending: 0,
            shown: Vec::new(),
            lights_at: Vec::new(),
            verdicts: Vec::new(),
            visible_group: Vec::new(),
        }
    }

    fn face(&mut self, hit: &Hit) -> &mut FaceAcc {
        let key = (hit.mesh as u64) << 32 | hit.face as u64;
        // A path's vertex is looked up on its hit, its estimate and its walk back, and the next path of
        // the pixel mostly meets the same face first: one remembered face spares most of the hashing.
        let i = if self.last.0 == key {
            self.last.1
        } else {
            let next = self.faces.len() as u32;
            let i = *self.index.entry(key).or_insert(next);
            if i == next {
                self.faces.push(FaceAcc {
                    mesh: hit.mesh,
                    face: hit.face,
                    ..Default::default()
                });
            }
            self.last = (key, i);
            i
        };
        &mut self.faces[i as usize]
    }

    fn add_shadow(&mut self, mesh: u32, x: f64) {
        let next = self.shadow.len() as u32;
        let i = *self.shadow_index.entry(mesh).or_insert(next);
        if i == next {
            self.shadow.push((mesh, 0.0));
        }
        self.shadow[i as usize].1 += x;
    }

    fn mark(&mut self, what: usize) {
        if let Some(m) = self.masks.as_mut() {
            if let Some(p) = m.get_mut(self.pixel) {
                p[what] = p[what].saturating_add(1);
            }
        }
    }

    /// Event 4: an occluded next-event estimate with the unweighted `de = lum(beta dE)` and `l_nee =
    /// lum(beta L_NEE)`. The geometric tests are made now; the outshining test needs the radiance the
    /// path found beyond the vertex, so the estimate waits in `pending` for the path's end.
    fn occluded(&mut self, e: &NeeEvent<'_>, de: f64, l_nee: f64) {
        let scene = e.scene;
        let d = e.sample;
        let v = e.vertex;
        let (y, z) = (d.light.point, v.position);
        // The shadow ray's own traversal found them (`SHADOW_TEST`); an event from elsewhere traces them.
        let [first, second, third] = d.blockers.unwrap_or_else(|| {
            let (ray, tmax) = segment_ray(y, d.light.normal, z, v.geometric_normal);
            scene.first_hits(&ray, 0.0, tmax)
        });
        let Some(h1) = first else {
            return;
        };
        // An emitter that hides part of itself (the far side of a lamp) casts no shadow: the estimate is
        // zero, but no geometry between the light and the receiver decides it.
        if scene.light_instance(d.light.light) == Some(h1.instance) {
            return;
        }
        // The third check: nothing between the back of the occluder and the receiver.
        if second.is_some() && third.is_some() {
            return;
        }
        let p1 = scene.hit_position(&h1);
        // A light at infinity seen as a cone (an environment map's cluster) is `2 tan(alpha)` wide per
        // unit of distance.
        let a = match d.light.shape {
            LightShape::Cone(alpha) => 2.0 * alpha.min(1.5).tan() * (y - p1).length(),
            ref shape => light_extent(shape, (z - y).normalize_or_zero()),
        };
        let w = penumbra_weight(a, y, p1, z) as f64;
        let s = v.sharpness as f64;
        let silhouette = second.filter(|h2| h1.instance == h2.instance && silhouette_pair(scene, &h1, h2));
        self.pending.push(PendingShadow {
            depth: e.depth,
            h1,
            h2: silhouette,
            iss: s * de * w,
            sil: s * l_nee * w,
            group: scene.light_group(d.light.light).0,
            lit: shadowed_light(e),
            own: None,
        });
    }

    /// The pixel's end for its occluded estimates (the outshining test, module docs): what is not
    /// outshone enters `ISS_M` and `S_T`.
    fn settle_pixel(&mut self) {
        let pending = std::mem::take(&mut self.pending);
        if self.outshining {
            self.judge_pixel(&pending);
        }
        for (k, p) in pending.iter().enumerate() {
            if self.outshining && self.verdicts[k] {
                self.mark(2);
                continue;
            }
            if p.iss.is_finite() && p.iss > 0.0 {
                self.add_shadow(p.h1.mesh, p.iss);
            }
            self.mark(0);
            if let Some(h2) = &p.h2 {
                if p.sil.is_finite() && p.sil > 0.0 {
                    self.face(&p.h1).silhouette += p.sil;
                    self.face(h2).silhouette += p.sil;
                }
                self.mark(1);
            }
        }
        self.pending = pending;
        self.pending.clear();
        self.at_depth.clear();
        self.lights_at.clear();
    }

    /// Whether each of the pixel's shadows is outshone (`verdicts`), comparing what the vertex shows
    /// without the shadowed light with what the light would add (paper section 3.3: `L_NEE` against
    /// `L(z)`, through the display). A vertex the pixel's paths reached through mirrors only (the
    /// camera's hit among them) is about one point: without light `g` it shows the mean of what its
    /// paths showed there less their visible estimates of `g` (each estimate standing for all lights, so
    /// this mean is that of every other light, the emission and the light its paths found beyond,
    /// inter-reflection in shadows included), and `g` adds the mean of its occluded estimates taken as
    /// estimates of `g` alone. That is the shadow's depth, not how much of the pixel it covers. A vertex
    /// after a rough bounce is a point of its own, judged by its path alone.
    fn judge_pixel(&mut self, pending: &[PendingShadow]) {
        for k in &mut self.lights_at {
            k.3 = 0;
            k.4 = Vec3::ZERO;
        }
        for p in pending.iter().filter(|p| p.own.is_none()) {
            match self.lights_at.iter_mut().find(|k| k.0 == p.depth && k.1 == p.group) {
                Some(k) => {
                    k.3 += 1;
                    k.4 += p.lit;
                }
                None => self.lights_at.push((p.depth, p.group, Vec3::ZERO, 1, p.lit, false)),
            }
        }
        for k in &mut self.lights_at {
            if k.3 == 0 {
                continue;
            }
            let (sum, n) = self.at_depth.get(k.0 as usize).copied().unwrap_or((Vec3::ZERO, 0));
            let rest = (sum - k.2) / n.max(1) as f32;
            k.5 = outshone(rest, rest + k.4 / k.3 as f32, self.exposure);
        }
        self.verdicts.clear();
        for p in pending {
            let out = match p.own {
                Some(own) => outshone(own, own + p.lit, self.exposure),
                None => self
                    .lights_at
                    .iter()
                    .find(|k| k.0 == p.depth && k.1 == p.group)
                    .is_some_and(|k| k.5),
            };
            self.verdicts.push(out);
        }
    }

    /// The band is done: settle its last pixel.
    fn finish(mut self) -> BandObserver {
        self.settle_pixel();
        self
    }
}

/// An occluded estimate waiting for its path's end (the outshining test).
#[derive(Clone, Copy, Debug)]
struct PendingShadow {
    /// The vertex (its index in the path).
    depth: u32,
    /// The occluder's face, and its silhouette partner when the two fold ([`silhouette_pair`]).
    h1: Hit,
    h2: Option<Hit>,
    /// `s lum(beta dE) W` and `s lum(beta L_NEE) W`, unweighted.
    iss: f64,
    sil: f64,
    /// The shadowed light (the first of its group of lights, [`ProxyScene::light_group`]).
    group: u32,
    /// `beta L_shadowed`: the same as an estimate of the shadowed light alone.
    lit: Vec3,
    /// What the vertex showed by its own path, for a vertex after a rough bounce (else the pixel's mean
    /// at its depth).
    own: Option<Vec3>,
}

/// How many corners two faces of one mesh share, equal by index or by bit-identical object-space position
/// (split vertices of a seam); none when either face does not exist.
fn shared_corners(scene: &ProxyScene, h1: &Hit, h2: &Hit) -> usize {
    let Some(m) = scene.mesh(h1.mesh) else {
        return 0;
    };
    let (Some(a), Some(b)) = (m.triangles.get(h1.face as usize), m.triangles.get(h2.face as usize)) else {
        return 0;
    };
    let bits = |i: u32| m.positions.get(i as usize).map(|p| p.map(f32::to_bits));
    a.iter()
        .filter(|&&i| b.iter().any(|&j| i == j || (bits(i).is_some() && bits(i) == bits(j))))
        .count()
}

/// Whether two faces of one mesh share an edge (two corners or more, [`shared_corners`]).
#[cfg(test)]
pub(super) fn shares_edge(scene: &ProxyScene, h1: &Hit, h2: &Hit) -> bool {
    shared_corners(scene, h1, h2) >= 2
}

/// Whether the first two faces a shadow ray meets are a silhouette (paper section 3.2, figure 4): two
/// distinct faces that share a corner or an edge (one or two corners) and fold. A face and its coplanar
/// double (a double-sided sheet: both hit at the same distance, all three corners shared) and two coplanar
/// neighbours (a ray through their common edge) are not: every ray through such a sheet would count.
///
/// The paper asks for a shared edge. A ray that enters and leaves a mesh through faces around one corner
/// grazes it as closely, within a face of where its surface turns away from the light, so the corner
/// finds the same silhouettes, and more of the shadow rays near them (session 34, the demo's first round
/// of 4 iterations: the caster's `S_T` 2.4 times as large, the ranking noise 0.26-0.28 instead of
/// 0.39-0.42 over three seeds, for nothing more traced). The image error at 2 iterations is then that of
/// 100 with the edge (RMSE 0.00143, FLIP 0.00158 against 0.00140 and 0.00154, spread 0.00046 and
/// 0.00010; four importance seeds), and at 100 iterations its FLIP is lower (0.00147).
pub(super) fn silhouette_pair(scene: &ProxyScene, h1: &Hit, h2: &Hit) -> bool {
    if h1.face == h2.face || !matches!(shared_corners(scene, h1, h2), 1 | 2) {
        return false;
    }
    let Some(m) = scene.mesh(h1.mesh) else {
        return false;
    };
    let normal = |f: u32| {
        let t = m.triangles[f as usize];
        let p = |i: u32| Vec3::from(m.positions.get(i as usize).copied().unwrap_or_default());
        (p(t[1]) - p(t[0])).cross(p(t[2]) - p(t[0])).normalize_or_zero()
    };
    // Faces within about half a degree of coplanar do not fold.
    normal(h1.face).dot(normal(h2.face)).abs() < 0.99995
}

/// What the shadowed light would add at the vertex if nothing were in the way, `beta L_shadowed`: the
/// occluded estimate without its MIS weight (the whole light is blocked), as an estimate of that light
/// alone (times the probability that it was the light picked), not of all lights.
fn shadowed_light(e: &NeeEvent<'_>) -> Vec3 {
    let d = e.sample;
    let picked = e.scene.light_sampler().range_pmf(e.scene.light_group(d.light.light));
    e.vertex.beta * (d.f * d.light.incident * (d.cos * picked))
}

/// The outshining test: whether a shadow is invisible, the vertex showing `rest` with it and `lit`
/// without it, through the display at `exposure`. A contrast that is not a number (nothing displayed at
/// all) counts as outshone.
fn outshone(rest: Vec3, lit: Vec3, exposure: f32) -> bool {
    let (t_rest, t_lit) = (display_luminance(rest, exposure), display_luminance(lit, exposure));
    let contrast = (t_lit - t_rest) / t_lit;
    contrast.is_nan() || contrast < OUTSHINE_RATIO
}

/// The value if it is a finite positive number, else 0 (a degenerate sample adds nothing, and the
/// accumulators stay what the files accept).
fn finite_or_zero(x: f64) -> f64 {
    if x.is_finite() && x > 0.0 {
        x
    } else {
        0.0
    }
}

impl PathObserver for BandObserver {
    const SHADOW_TEST: ShadowTest = ShadowTest::Blockers;

    fn begin_path(&mut self, (x, y): (u32, u32), _iteration: u32) {
        let pixel = (y.saturating_sub(self.y0)) as usize * self.width as usize + x as usize;
        if pixel != self.pixel {
            self.settle_pixel();
            self.pixel = pixel;
        }
        self.path_pending = self.pending.len();
        self.visible_group.clear();
    }

    fn on_hit(&mut self, _depth: u32, v: &crate::trace::PathVertex) {
        let angle = (1.0 - v.normal.dot(v.w_in).abs()).max(0.0);
        let x = finite_or_zero((v.sharpness * angle) as f64);
        self.face(&v.hit).view += x;
    }

    fn on_nee(&mut self, e: &NeeEvent<'_>, _rng: &mut Rng) {
        let d = e.sample;
        let v = e.vertex;
        let de = finite_or_zero(luminance(v.beta * d.irradiance) as f64);
        // The shadow terms and `L_mean` take the estimate without its MIS weight: a shadow blocks the
        // whole light, and the BSDF-sampled half of the estimator never sees it.
        let unweight = if d.mis > 0.0 { 1.0 / d.mis as f64 } else { 0.0 };
        let l_nee = finite_or_zero(luminance(v.beta * d.radiance) as f64 * unweight);
        let s = v.sharpness as f64;
        self.l_sum += s * l_nee;
        match d.visibility {
            Visibility::Visible => {
                let j = e.depth as usize;
                if self.visible_group.len() <= j {
                    self.visible_group.resize(j + 1, None);
                }
                self.visible_group[j] = Some(e.scene.light_group(d.light.light).0);
                let angle = (1.0 - v.normal.dot(d.light.wi).abs()).max(0.0) as f64;
                self.d_sum += s * de;
                self.face(&v.hit).irradiance += s * (s * de * angle);
            }
            Visibility::Occluded => self.occluded(e, finite_or_zero(de * unweight), l_nee),
            Visibility::NotTested => {}
        }
    }

    fn on_path_end(&mut self, path: &PathRecord) {
        let n = path.vertices.len();
        if self.at_depth.len() < n {
            self.at_depth.resize(n, (Vec3::ZERO, 0));
        }
        let mut shown = std::mem::take(&mut self.shown);
        shown.clear();
        shown.resize(n, Vec3::ZERO);
        path.walk_back(|j, v, l_in| {
            let beyond = v.scatter.map_or(Vec3::ZERO, |sc| sc.weight * l_in);
            shown[j] = v.beta * (v.emitted + v.direct + beyond);
            let gathers = !(j + 1 == n && path.end == PathEnd::MaxDepth);
            let s = finite_or_zero(v.sharpness as f64);
            let mut j_ind = 0.0;
            if let Some(sc) = v.scatter {
                let c = v.normal.dot(sc.wi).abs();
                let density = sc.pdf * sc.survival;
                if density > 0.0 {
                    let de = finite_or_zero(luminance(v.beta * (l_in * (c / density))) as f64);
                    self.d_sum += s * de;
                    j_ind = finite_or_zero(s * de * (1.0 - c).max(0.0) as f64);
                }
            }
            let weight = if gathers { s } else { 0.0 };
            if weight > 0.0 || j_ind > 0.0 {
                let f = self.face(&v.hit);
                f.irradiance += s * j_ind;
                f.estimates += weight;
                f.count += u64::from(weight > 0.0);
            }
        });
        // What each vertex showed: the pixel's vertices reached through mirrors only (the camera's hit
        // among them) are about one point, and their mean judges its shadows; a vertex after a rough
        // bounce is a point of its own, judged by its path alone.
        let mut through_mirrors = true;
        for (j, v) in path.vertices.iter().enumerate() {
            let x = if shown[j].is_finite() { shown[j] } else { Vec3::ZERO };
            if through_mirrors {
                let acc = &mut self.at_depth[j];
                acc.0 += x;
                acc.1 += 1;
                if let Some(g) = self.visible_group.get(j).copied().flatten() {
                    let direct = v.beta * v.direct;
                    let direct = if direct.is_finite() { direct } else { Vec3::ZERO };
                    match self.lights_at.iter_mut().find(|k| k.0 == j as u32 && k.1 == g) {
                        Some(k) => k.2 += direct,
                        None => self.lights_at.push((j as u32, g, direct, 0, Vec3::ZERO, false)),
                    }
                }
            } else {
                for p in &mut self.pending[self.path_pending..] {
                    if p.depth as usize == j {
                        p.own = Some(x);
                    }
                }
            }
            through_mirrors &= v.scatter.is_some_and(|sc| sc.delta);
        }
        self.shown = shown;
    }
}

/// The dense totals every band is merged into, in band order.
struct Totals {
    meshes: Vec<Option<MeshImportance>>,
    l_sum: f64,
    d_sum: f64,
    masks: Option<ShadowMasks>,
}

impl Totals {
    fn new(scene: &ProxyScene, opts: &GatherOptions) -> Totals {
        let meshes = scene
            .meshes()
            .iter()
            .enumerate()
            .map(|(i, m)| {
                m.as_ref().map(|m| MeshImportance {
                    seed: opts.seed,
                    width: opts.width,
                    height: opts.height,
                    max_depth: opts.max_depth,
                    ..MeshImportance::zeroed(i as u32, m.face_count())
                })
            })
            .collect();
        let px = opts.width as usize * opts.height as usize;
        Totals {
            meshes,
            l_sum: 0.0,
            d_sum: 0.0,
            masks: opts.masks.then(|| ShadowMasks {
                width: opts.width,
                height: opts.height,
                shadow: vec![0; px],
                silhouette: vec![0; px],
                outshone: vec![0; px],
            }),
        }
    }

    fn merge(&mut self, band: BandObserver) {
        for f in &band.faces {
            let Some(Some(m)) = self.meshes.get_mut(f.mesh as usize) else {
                continue;
            };
            let i = f.face as usize;
            if i >= m.view.len() {
                continue;
            }
            m.view[i] += f.view;
            m.irradiance[i] += f.irradiance;
            m.silhouette[i] += f.silhouette;
            m.estimates[i] += f.estimates;
            if let Some(c) = m.counts.get_mut(i) {
                *c += f.count;
            }
        }
        for &(mesh, x) in &band.shadow {
            if let Some(Some(m)) = self.meshes.get_mut(mesh as usize) {
                m.shadow += x;
            }
        }
        self.l_sum += band.l_sum;
        self.d_sum += band.d_sum;
        if let (Some(total), Some(px)) = (self.masks.as_mut(), band.masks) {
            let first = band.y0 as usize * band.width as usize;
            for (i, p) in px.iter().enumerate() {
                let at = first + i;
                if let (Some(a), Some(b), Some(c)) = (
                    total.shadow.get_mut(at),
                    total.silhouette.get_mut(at),
                    total.outshone.get_mut(at),
                ) {
                    *a = a.saturating_add(p[0]);
                    *b = b.saturating_add(p[1]);
                    *c = c.saturating_add(p[2]);
                }
            }
        }
    }

    /// Add `other`'s accumulators (the other checkerboard half) into these.
    fn add(&mut self, other: Totals) {
        for (m, o) in self.meshes.iter_mut().zip(other.meshes) {
            let (Some(m), Some(o)) = (m.as_mut(), o) else {
                continue;
            };
            for (a, b) in [
                (&mut m.view, &o.view),
                (&mut m.irradiance, &o.irradiance),
                (&mut m.estimates, &o.estimates),
                (&mut m.silhouette, &o.silhouette),
            ] {
                for (x, y) in a.iter_mut().zip(b) {
                    *x += y;
                }
            }
            for (x, y) in m.counts.iter_mut().zip(&o.counts) {
                *x += y;
            }
            m.shadow += o.shadow;
        }
        self.l_sum += other.l_sum;
        self.d_sum += other.d_sum;
        if let (Some(a), Some(b)) = (self.masks.as_mut(), other.masks) {
            for (x, y) in [
                (&mut a.shadow, &b.shadow),
                (&mut a.silhouette, &b.silhouette),
                (&mut a.outshone, &b.outshone),
            ] {
                for (p, q) in x.iter_mut().zip(y) {
                    *p = p.saturating_add(*q);
                }
            }
        }
    }

    /// The scene means `(E_mean, L_mean, D_mean)` of the totals so far.
    fn means(&self) -> (f64, f64, f64) {
        let mut e_sum = 0.0f64;
        let mut m_sum = 0.0f64;
        for m in self.meshes.iter().flatten() {
            e_sum += m.irradiance_sum();
            m_sum += m.estimate_count();
        }
        let mean = |x: f64| if m_sum > 0.0 { finite_or_zero(x / m_sum) } else { 0.0 };
        (mean(e_sum), mean(self.l_sum), mean(self.d_sum))
    }

    /// The meshes' importance so far, as `iterations` over `pixels` pixels (a checkerboard half: its
    /// image is recorded as `pixels x 1`, so that [`MeshImportance::paths`] counts its paths).
    fn view(&mut self, iterations: u32, pixels: u64) -> &[Option<MeshImportance>] {
        let (e_mean, l_mean, d_mean) = self.means();
        for m in self.meshes.iter_mut().flatten() {
            m.iterations = iterations;
            (m.width, m.height) = (pixels.min(u32::MAX as u64) as u32, 1);
            (m.e_mean, m.l_mean, m.d_mean) = (e_mean, l_mean, d_mean);
        }
        &self.meshes
    }

    fn finish(
        mut self,
        opts: &GatherOptions,
        iterations: u32,
        exposure: f32,
        rounds: Vec<super::stable::Round>,
    ) -> Importance {
        let (e_mean, l_mean, d_mean) = self.means();
        for m in self.meshes.iter_mut().flatten() {
            m.iterations = iterations;
            (m.width, m.height) = (opts.width, opts.height);
            (m.e_mean, m.l_mean, m.d_mean) = (e_mean, l_mean, d_mean);
        }
        Importance {
            iterations,
            seed: opts.seed,
            width: opts.width,
            height: opts.height,
            max_depth: opts.max_depth,
            e_mean,
            l_mean,
            d_mean,
            meshes: self.meshes,
            masks: self.masks,
            exposure,
            rounds,
        }
    }
}

#[cfg(test)]
pub(super) mod testing {
    //! Access to the observer for tests that feed it hand-made events.
    use super::*;

    /// [`gather`] with `auto`'s first round of `first` iterations.
    pub fn gather_auto_from(scene: &ProxyScene, opts: &GatherOptions, first: u32) -> Result<Importance> {
        gather_from(scene, opts, None, Some(first))
    }

    pub struct Probe(BandObserver);

    impl Probe {
        pub fn new() -> Probe {
            let opts = GatherOptions {
                width: 1,
                height: 1,
                ..Default::default()
            };
            Probe(BandObserver::new(0, &opts, 1.0))
        }

        pub fn end_path(&mut self, p: &PathRecord) {
            self.0.on_path_end(p);
        }

        fn acc(&self, mesh: u32, face: u32) -> Option<&FaceAcc> {
            self.0.faces.iter().find(|f| f.mesh == mesh && f.face == face)
        }

        /// `(view, irradiance, estimates)` of a face.
        pub fn face(&self, mesh: u32, face: u32) -> Option<(f64, f64, f64)> {
            self.acc(mesh, face).map(|f| (f.view, f.irradiance, f.estimates))
        }

        /// `C_T` of a face.
        pub fn count(&self, mesh: u32, face: u32) -> Option<u64> {
            self.acc(mesh, face).map(|f| f.count)
        }
    }
}
