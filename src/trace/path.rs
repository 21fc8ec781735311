//! The path tracer: unidirectional path tracing with next-event estimation, multiple importance sampling
//! (power heuristic) between BSDF and light sampling for area lights (punctual lights by next-event
//! estimation only), and Russian roulette (Veach 1997; pbrt-v4, section 13.3).
//!
//! The loop reports every event to a [`PathObserver`], so that importance gathering (ALGORITHM.md section
//! 3) can watch paths without a second tracer:
//! - [`PathObserver::on_hit`] at every path vertex (the camera's first hit included), with the arriving
//!   direction, the shading normal, the throughput and the path's sharpness `s` (paper eq. 5);
//! - [`PathObserver::on_nee`] after each next-event estimate, visible or not, with the light sample (point
//!   `y`, light primitive), the differential irradiance `dE`, the radiance it sends back, the visibility,
//!   the BSDF (for further light samples) and the random stream;
//! - [`PathObserver::on_path_end`] with the whole path: per vertex what it added (emission, next-event
//!   estimate) and the sampled direction with its BSDF weight, so indirect irradiance can be found walking
//!   back ([`PathRecord::walk_back`]).
//!
//! Depth counts bounces: vertex `i` is reached after `i` bounces; at `max_depth` a vertex adds its emission
//! but neither estimates direct light nor scatters (so `max_depth = 1` is direct lighting). Russian
//! roulette starts at the vertex of depth `rr_depth`, with survival probability
//! `min(1, max component of throughput * eta_scale)` (the `eta^2` of refraction taken out, as pbrt does).

use glam::Vec3;

use super::accel::{Hit, Ray};
use super::bsdf::Bsdf;
use super::sampling::{luminance, power_heuristic, Rng};
use super::scene::{offset_origin, DirectSample, FaceMemo, ProxyScene, ShadowTest, Visibility};

/// What the path loop needs beyond the scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TraceSettings {
    pub max_depth: u32,
    pub rr_depth: u32,
    /// Radiance of rays that leave the scene (constant in every direction).
    pub background: Vec3,
}

impl Default for TraceSettings {
    fn default() -> Self {
        TraceSettings {
            max_depth: 16,
            rr_depth: 3,
            background: Vec3::ZERO,
        }
    }
}

/// The direction sampled at a vertex.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scatter {
    /// Unit direction the path left in.
    pub wi: Vec3,
    /// BSDF value times `|cos|` (for a delta lobe the branch's discrete mass).
    pub f_cos: Vec3,
    /// Density of `wi` (for a delta lobe the branch's discrete probability).
    pub pdf: f32,
    pub delta: bool,
    pub transmission: bool,
    /// `rho = lum(f_cos)` (infinite for a delta lobe): the input of the sharpness update (paper eq. 5).
    pub rho: f32,
    /// Russian roulette survival probability applied to this bounce (1 if none).
    pub survival: f32,
    /// `f_cos / (pdf * survival)`: the factor from the radiance arriving along `wi` to the radiance this
    /// vertex sends back.
    pub weight: Vec3,
}

/// One vertex of a camera path.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PathVertex {
    pub hit: Hit,
    pub position: Vec3,
    /// Unit shading normal turned towards the arriving path.
    pub normal: Vec3,
    /// Unit geometric normal turned towards the arriving path.
    pub geometric_normal: Vec3,
    /// Index into [`ProxyScene::materials`].
    pub material: u32,
    /// Unit direction the path arrived along (from the previous vertex to this one).
    pub w_in: Vec3,
    /// Throughput from the camera to this vertex: what radiance sent back from here is multiplied by.
    pub beta: Vec3,
    /// Sharpness `s(z_i)` of the path up to here (1 at the camera's hit; paper eq. 5).
    pub sharpness: f32,
    /// Emission sent back towards the previous vertex, MIS-weighted as it entered the estimate.
    pub emitted: Vec3,
    /// Radiance sent back by this vertex's visible next-event estimate (zero if occluded or none).
    pub direct: Vec3,
    /// The sampled continuation; `None` at the path's end.
    pub scatter: Option<Scatter>,
}

/// How a path ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PathEnd {
    /// The last ray left the scene (the background was added).
    Escaped,
    /// The BSDF sample was absorbed (zero weight or below the surface).
    Absorbed,
    RussianRoulette,
    MaxDepth,
}

/// A traced camera path (scratch that the loop reuses; no allocation per path once it has grown).
#[derive(Clone, Debug, PartialEq)]
pub struct PathRecord {
    pub pixel: (u32, u32),
    pub iteration: u32,
    pub vertices: Vec<PathVertex>,
    /// Radiance arriving at the last vertex along its `scatter.wi` from outside the scene (or, with no
    /// vertices, the radiance the camera ray saw).
    pub escaped: Vec3,
    /// The sample's radiance estimate.
    pub radiance: Vec3,
    pub end: PathEnd,
    /// The face the last hit met, as [`ProxyScene::shade`] keeps it (for the next path's first hit).
    pub memo: FaceMemo,
}

impl Default for PathRecord {
    fn default() -> Self {
        PathRecord {
            pixel: (0, 0),
            iteration: 0,
            vertices: Vec::with_capacity(32),
            escaped: Vec3::ZERO,
            radiance: Vec3::ZERO,
            end: PathEnd::Absorbed,
            memo: FaceMemo::default(),
        }
    }
}

impl PathRecord {
    /// Walk back from the last vertex: `f(j, vertex j, L_in)` with `L_in` the radiance the path found
    /// arriving at vertex `j` along its sampled direction (emission, next-event estimates and further
    /// bounces behind it, through the BSDF weights). Vertices without a continuation get zero.
    /// The estimate of the sample is `emitted_0 + direct_0 + weight_0 * L_in(0)`.
    pub fn walk_back(&self, mut f: impl FnMut(usize, &PathVertex, Vec3)) {
        let n = self.vertices.len();
        let mut l_in = Vec3::ZERO;
        for j in (0..n).rev() {
            let v = &self.vertices[j];
            if j + 1 == n {
                l_in = if v.scatter.is_some() && self.end == PathEnd::Escaped {
                    self.escaped
                } else {
                    Vec3::ZERO
                };
            } else {
                let next = &self.vertices[j + 1];
                let beyond = next.scatter.map_or(Vec3::ZERO, |s| s.weight * l_in);
                l_in = next.emitted + next.direct + beyond;
            }
            f(j, v, l_in);
        }
    }
}

/// A next-event estimate as the observer sees it.
pub struct NeeEvent<'a> {
    pub scene: &'a ProxyScene,
    /// The vertex (its `direct` not yet updated with this estimate).
    pub depth: u32,
    pub vertex: &'a PathVertex,
    /// The BSDF at the vertex, for further light samples ([`ProxyScene::sample_direct`]).
    pub bsdf: &'a Bsdf,
    /// Unit direction back towards the previous vertex.
    pub wo: Vec3,
    pub sample: &'a DirectSample,
}

/// Watches the events of the path loop. Every method has a no-op default.
pub trait PathObserver {
    /// Whether the loop should fill [`PathRecord::vertices`] (off for plain rendering).
    const RECORD_PATH: bool = true;
    /// How next-event estimates trace their shadow rays: [`ShadowTest::Blockers`] to find, for
    /// [`Self::on_nee`], the shadow ray's nearest faces from the light, instead of only testing visibility.
    const SHADOW_TEST: ShadowTest = ShadowTest::Any;
    /// A new path starts.
    fn begin_path(&mut self, _pixel: (u32, u32), _iteration: u32) {}
    /// A vertex was reached (its emission known, its next-event estimate and scatter not yet).
    fn on_hit(&mut self, _depth: u32, _vertex: &PathVertex) {}
    /// A next-event estimate was made at a vertex (visible, occluded or not worth a shadow ray).
    fn on_nee(&mut self, _event: &NeeEvent<'_>, _rng: &mut Rng) {}
    /// The path ended.
    fn on_path_end(&mut self, _path: &PathRecord) {}
}

/// The observer of plain rendering.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoObserver;

impl PathObserver for NoObserver {
    const RECORD_PATH: bool = false;
}

/// What every camera sample of one image shares: the scene, the camera, the image size, the seed of the
/// random streams and the path settings.
pub struct CameraPass<'a> {
    pub scene: &'a ProxyScene,
    pub camera: &'a super::camera::Camera,
    pub width: u32,
    pub height: u32,
    pub seed: u64,
    pub settings: &'a TraceSettings,
    /// `camera`'s rays through this image.
    rays: super::camera::PixelRays,
    /// Per pixel, the triangles its camera rays can hit, when made ([`Self::with_lists`]).
    lists: Option<super::primary::PrimaryLists>,
}

impl<'a> CameraPass<'a> {
    /// The pass of an image rendered with `opts` (its size and seed) through `camera` with `settings`.
    pub fn new(
        scene: &'a ProxyScene,
        camera: &'a super::camera::Camera,
        opts: &super::render::RenderOptions,
        settings: &'a TraceSettings,
    ) -> CameraPass<'a> {
        CameraPass {
            scene,
            camera,
            width: opts.width,
            height: opts.height,
            seed: opts.seed,
            settings,
            rays: camera.pixel_rays(opts.width, opts.height),
            lists: None,
        }
    }

    /// The pass with its pixels' lists of the triangles their camera rays can hit
    /// (`trace::primary`), within `budget` bytes: the camera rays then test those lists instead of
    /// traversing the flat BVH, and find the same hits. Making them projects every flat triangle and
    /// rasters each into its pixels (the demo's: 25M instructions, about 50 a pixel, where a camera ray's
    /// traversal took about 450 more than its list's test), so they pay when every pixel is traced a
    /// few times.
    pub fn with_lists(mut self, budget: u64) -> CameraPass<'a> {
        self.lists = super::primary::PrimaryLists::build(self.scene, &self.rays, budget);
        self
    }
}

/// Trace one camera sample of pixel `(x, y)` for `iteration`: jitter inside the pixel, trace, and return
/// the radiance estimate (non-finite estimates are dropped to zero).
pub fn trace_pixel_sample<O: PathObserver>(
    pass: &CameraPass,
    (x, y): (u32, u32),
    iteration: u32,
    record: &mut PathRecord,
    observer: &mut O,
) -> Vec3 {
    let &CameraPass {
        scene,
        width,
        seed,
        settings,
        ref rays,
        ..
    } = pass;
    let mut rng = Rng::for_sample(seed, iteration, y as u64 * width as u64 + x as u64);
    let j = rng.next_2d();
    let ray = rays.ray(x as f32 + j.x, y as f32 + j.y);
    record.pixel = (x, y);
    record.iteration = iteration;
    // The sample is in the pixel's square, so the pixel's list holds every flat triangle it can hit.
    let lanes = pass.lists.as_ref().and_then(|l| l.of(x, y));
    trace_from(scene, ray, lanes, settings, &mut rng, record, observer)
}

/// Trace one path from `ray` (unit direction) and return its radiance estimate.
pub fn trace_path<O: PathObserver>(
    scene: &ProxyScene,
    ray: Ray,
    settings: &TraceSettings,
    rng: &mut Rng,
    record: &mut PathRecord,
    observer: &mut O,
) -> Vec3 {
    trace_from(scene, ray, None, settings, rng, record, observer)
}

/// [`trace_path`], with the flat BVH's triangles that `ray` can hit listed in `lanes` when `Some`
/// ([`ProxyScene::closest_hit_among`]).
fn trace_from<O: PathObserver>(
    scene: &ProxyScene,
    mut ray: Ray,
    mut lanes: Option<&[u32]>,
    settings: &TraceSettings,
    rng: &mut Rng,
    record: &mut PathRecord,
    observer: &mut O,
) -> Vec3 {
    record.vertices.clear();
    record.escaped = Vec3::ZERO;
    observer.begin_path(record.pixel, record.iteration);
    let mut radiance = Vec3::ZERO;
    let mut beta = Vec3::ONE;
    let mut eta_scale = 1.0f32;
    let mut sharpness = 1.0f32;
    // `rho` of the bounce that produced `ray`: the sharpness update waits for the vertex it is for, since
    // most bounces leave the scene (and its `exp` is then not needed).
    let mut rho_before: Option<f32> = None;
    // Density and delta-ness of the bounce that produced `ray` (None: the camera).
    let mut prev: Option<(f32, bool)> = None;
    let mut prev_pos = ray.origin;
    let has_lights = !scene.light_sampler().is_empty();
    let mut depth = 0u32;
    let end = loop {
        let Some(hit) = scene.closest_hit_among(&ray, 0.0, f32::INFINITY, lanes.take()) else {
            // The environment map, MIS-weighted against its next-event estimate after a rough bounce.
            let (le, pl) = scene.environment_radiance(ray.dir.normalize_or_zero());
            let w = match prev {
                Some((pdf, false)) if pl > 0.0 => power_heuristic(pdf, pl),
                _ => 1.0,
            };
            let arriving = settings.background + le * w;
            radiance += beta * arriving;
            record.escaped = arriving;
            break PathEnd::Escaped;
        };
        if let Some(rho) = rho_before.take() {
            sharpness *= 2.0 / (1.0 + (-0.1 * rho).exp()) - 1.0;
        }
        let (sh, material) = scene.shade(&hit, &mut record.memo);
        let material = &*material;
        let wo = -ray.dir.normalize();
        let mut emitted = Vec3::ZERO;
        if material.is_emissive() {
            let le = material.emitted(sh.ng, wo);
            if le.max_element() > 0.0 {
                let w = match prev {
                    Some((pdf, false)) => {
                        let pl = scene.light_pdf(&hit, prev_pos, sh.position);
                        power_heuristic(pdf, pl)
                    }
                    _ => 1.0,
                };
                emitted = le * w;
                radiance += beta * emitted;
            }
        }
        let bsdf = Bsdf::new(material, sh.ng, sh.ns, wo, rng.next_f32());
        let reached = PathVertex {
            hit,
            position: sh.position,
            normal: bsdf.normal(),
            geometric_normal: bsdf.geometric_normal(),
            material: sh.material,
            w_in: -wo,
            beta,
            sharpness,
            emitted,
            direct: Vec3::ZERO,
            scatter: None,
        };
        // The vertex goes into the record now and is completed there: a path's vertices are not copied
        // again (a plain render keeps its one vertex on the stack).
        let mut unrecorded;
        let vertex: &mut PathVertex = if O::RECORD_PATH {
            let i = record.vertices.len();
            record.vertices.push(reached);
            &mut record.vertices[i]
        } else {
            unrecorded = reached;
            &mut unrecorded
        };
        observer.on_hit(depth, vertex);
        if depth >= settings.max_depth {
            break PathEnd::MaxDepth;
        }
        if has_lights && !bsdf.is_delta() {
            if let Some(ds) = scene.sample_direct(sh.position, &bsdf, rng, None, O::SHADOW_TEST) {
                let event = NeeEvent {
                    scene,
                    depth,
                    vertex,
                    bsdf: &bsdf,
                    wo,
                    sample: &ds,
                };
                observer.on_nee(&event, rng);
                if ds.visibility == Visibility::Visible {
                    vertex.direct = ds.radiance;
                    radiance += beta * ds.radiance;
                }
            }
        }
        let Some(bs) = bsdf.sample(rng.next_2d()) else {
            break PathEnd::Absorbed;
        };
        let rho = if bs.delta { f32::INFINITY } else { luminance(bs.f_cos) };
        let mut weight = bs.weight;
        let mut survival = 1.0;
        let mut next_beta = beta * weight;
        let next_eta = if bs.transmission {
            eta_scale * bs.eta * bs.eta
        } else {
            eta_scale
        };
        if depth >= settings.rr_depth {
            let q = (next_beta * next_eta).max_element().min(1.0);
            if q.is_nan() || q <= 0.0 || rng.next_f32() >= q {
                break PathEnd::RussianRoulette;
            }
            survival = q;
            weight /= q;
            next_beta /= q;
        }
        vertex.scatter = Some(Scatter {
            wi: bs.wi,
            f_cos: bs.f_cos,
            pdf: bs.pdf,
            delta: bs.delta,
            transmission: bs.transmission,
            rho,
            survival,
            weight,
        });
        beta = next_beta;
        eta_scale = next_eta;
        rho_before = Some(rho);
        prev = Some((bs.pdf, bs.delta));
        prev_pos = sh.position;
        ray = Ray::new(offset_origin(sh.position, bsdf.geometric_normal(), bs.wi), bs.wi);
        depth += 1;
    };
    record.end = end;
    if !radiance.is_finite() {
        radiance = Vec3::ZERO;
    }
    record.radiance = radiance;
    observer.on_path_end(record);
    radiance
}
