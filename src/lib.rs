//! meshlight: out-of-core mesh reduction guided by light transport.
//!
//! meshlight implements Bethe, Jendersie and Grosch, "Preserving Shadow Silhouettes in
//! Illumination-Driven Mesh Reduction" (CGF 2020). A scene goes into a chunked on-disk store
//! ([`store`]); every later stage reads immutable store components and writes new ones, so the whole scene
//! is never in memory.
//!
//! Pipeline: `import -> predecimate -> importance -> reduce -> (refine) -> export`.

pub mod budget;
pub mod decimate;
pub mod demo;
pub mod error;
pub mod export;
pub mod generate;
pub mod history;
pub mod importance;
pub mod info;
pub mod ingest;
pub mod job;
pub mod mesh;
pub mod scene;
pub mod store;
pub mod trace;
pub mod util;

pub use error::{Error, Result};
