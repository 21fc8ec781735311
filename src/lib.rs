//! meshlight: out-of-core mesh reduction guided by light transport.
//!
//! meshlight implements Bethe, Jendersie and Grosch, "Preserving Shadow Silhouettes in
//! Illumination-Driven Mesh Reduction" (CGF 2020). A scene goes into a chunked on-disk store
//! ([`store`]); every later stage reads immutable store components and writes new ones, so the whole scene
//! is never in memory.
//!
//! Pipeline: `import -> predecimate -> importance -> reduce -> (refine) -> export`.
//!
//! Vocabulary: a *store* is the on-disk scene; a *generation* is the geometry of every mesh after one
//! stage (0 is the import, then the proxy, then each reduction); a *history* is the ordered list of
//! half-edge collapses that made a generation's mesh from the original; the *proxy* is the small
//! pre-decimated scene the path tracer gathers importance on.
//!
//! ```
//! use meshlight::generate::{write_scene, Figure1Light, Recipe};
//! use meshlight::job::predecimate::{self, Options, Target};
//! use meshlight::store::Store;
//!
//! let dir = tempfile::tempdir()?;
//! let store = dir.path().join("figure1.store");
//! // The paper's figure 1 situation, generated straight into a store (generation 0).
//! write_scene(&Recipe::Figure1 { light: Figure1Light::Point, detail: 1 }, &store, &Default::default())?;
//! // Quadric pre-decimation: the proxy generation with a collapse history per reduced mesh.
//! let report = predecimate::run(&mut Store::open_for_write(&store)?, &Options {
//!     target: Target::Reduction(0.9),
//!     vertex_threshold: predecimate::DEFAULT_VERTEX_THRESHOLD,
//!     memory_limit: 1 << 30,
//!     quiet: true,
//! })?;
//! assert_eq!(report.generation, 1);
//! assert!(report.totals.vertices_after * 5 < report.totals.vertices_before);
//! let s = Store::open(&store)?;
//! assert_eq!(s.manifest().generations.len(), 2);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

// Unsafe code lives in two modules and one function, each block with its SAFETY argument: `util::mmap`
// (the memory maps and their page release, and the heap trim between stages), `trace::wide` (the AVX node test, chosen at run time, and its
// traversal stack) and the CLI's `restore_sigpipe`; everywhere else it is a compile error.
#![deny(unsafe_code)]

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
pub mod report;
pub mod scene;
pub mod store;
pub mod trace;
pub mod util;

pub use error::{Error, Result};
