//! The path tracer on the in-memory proxy scene: the stage that importance gathering runs on
//! (ALGORITHM.md section 3; Bethe, Jendersie, Grosch 2020, section 3.1).
//!
//! - [`ProxyScene`]: the proxy loaded from a store generation (or built from meshes in memory), with one
//!   BVH per mesh and a top-level BVH over instances ([`accel`]); ray queries [`ProxyScene::closest_hit`],
//!   [`ProxyScene::any_hit`] and [`ProxyScene::first_two_hits`] in world space.
//! - Materials ([`bsdf`]), lights ([`light`]) and the camera ([`camera`]) as the scene defines them.
//! - The path loop ([`path`]) with next-event estimation, MIS and Russian roulette, reporting every event
//!   to a [`PathObserver`]; plain rendering uses [`NoObserver`].
//! - [`render()`]: a parallel, deterministic image render, the display [`tone_map`], PNG and EXR output.
//!
//! Random streams are keyed by `(seed, iteration, pixel)` ([`sampling::Rng::for_sample`]), so nothing
//! depends on the thread count.

pub mod accel;
pub mod bsdf;
pub mod camera;
pub mod environment;
pub mod light;
pub mod maps;
// A mapping of its own for huge pages needs `unsafe` (the typed view of the mapping).
#[allow(unsafe_code)]
mod pages;
pub mod path;
pub(crate) mod primary;
pub mod render;
pub mod sampling;
pub mod scene;
pub mod texture;
// The AVX node test needs `unsafe` (target features, intrinsics, the uninitialised stack).
#[allow(unsafe_code)]
pub(crate) mod wide;

#[cfg(test)]
mod tests;

pub use accel::{Hit, Ray, TwoHits, MAX_COORDINATE};
pub use bsdf::{Bsdf, BsdfSample, Material};
pub use camera::{Camera, CameraProjection, PixelRays};
pub use environment::{Environment, EnvironmentSpec};
pub use light::{Light, LightKind, LightPatch, LightSample, LightShape};
pub use path::{
    trace_path, trace_pixel_sample, CameraPass, NeeEvent, NoObserver, PathEnd, PathObserver, PathRecord, PathVertex,
    Scatter, TraceSettings,
};
pub use render::{
    render, render_observed, render_with_progress, srgb8, srgb_oetf, tone_map, tone_map_exposure, write_rgb8_png,
    Exposure, Image, RenderOptions,
};
pub use sampling::Rng;
pub use scene::{
    offset_origin, segment_ray, DirectSample, FaceMemo, Instance, MeshData, ProxyMesh, ProxyScene, ShadowTest,
    SkippedMesh, SurfaceHit, TextureLevel, TextureReport, TextureView, Visibility,
};
