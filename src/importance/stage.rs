//! The importance stage on a store: load a generation's proxy, gather, write one importance file per mesh
//! with geometry into that generation's directory, and attach them to the generation
//! ([`Store::attach_importance`], one manifest commit).
//!
//! A mesh the tracer cannot take ([`crate::trace::SkippedMesh`]: coordinates beyond its range, no triangle
//! with area, a damaged file) is left out of the proxy and listed in the report; it gets no importance
//! file, and the stage goes on with the other meshes.
//!
//! Files are named `gNNNN/mMMMMMM.imp`; when the generation already lists importance under that name (a
//! second gathering on the same generation), `gNNNN/mMMMMMM.cCCCC.imp` with `CCCC` the commit that
//! attaches it, so no listed file is ever overwritten. The replaced file becomes unlisted and the next
//! writer removes it.

use std::path::Path;
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use super::{combine::face_areas, gather, write, GatherOptions, Weights};
use crate::error::{IoContext, Result};
use crate::store::Store;
use crate::trace::{ProxyScene, SkippedMesh};

/// Importance of one mesh as the stage reports it (sums of the raw accumulators, and the combination
/// with equal weights).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MeshReport {
    pub mesh: u32,
    pub name: String,
    pub faces: u64,
    /// `sum V_T`.
    pub view: f64,
    /// `sum E_T`.
    pub irradiance: f64,
    /// `sum S_T`.
    pub silhouette: f64,
    /// `ISS_M`.
    pub shadow: f64,
    /// `I(M)` with [`Weights::default`].
    pub mass: f64,
    /// `B(M)` with [`Weights::default`].
    pub budget: f64,
}

/// Wall-clock seconds of the stage's steps.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Timings {
    pub load: f64,
    pub gather: f64,
    pub write: f64,
}

/// What [`run`] did. Everything but `files` and `timings` is a function of the store and the options.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Report {
    pub generation: u32,
    pub iterations: u32,
    pub width: u32,
    pub height: u32,
    pub seed: u64,
    pub e_mean: f64,
    pub l_mean: f64,
    pub meshes: Vec<MeshReport>,
    /// Meshes the tracer could not take (or some of whose instances it could not place), with why. A mesh
    /// listed with `whole` was not traced and has no importance file; the others were gathered on without
    /// it.
    pub skipped: Vec<SkippedMesh>,
    /// `(mesh, file name relative to the store)` of every file written.
    pub files: Vec<(u32, String)>,
    pub timings: Timings,
}

/// Peak memory of loading a generation as the in-memory proxy scene and gathering on it, per triangle
/// and per vertex of its meshes (measured: 109 bytes a triangle all told on a 7.5M-triangle proxy).
const PROXY_BYTES_PER_TRIANGLE: u64 = 96;
const PROXY_BYTES_PER_VERTEX: u64 = 32;

/// Check that `generation` fits in `memory_limit` as the in-memory proxy scene: the one stage that holds a
/// whole scene in memory says so before it starts, rather than going past the limit.
pub fn check_memory(store_dir: &Path, generation: Option<u32>, memory_limit: u64) -> Result<()> {
    let store = Store::open(store_dir)?;
    let g = store.generation(generation)?;
    let need: u64 = g
        .meshes
        .iter()
        .map(|m| m.triangle_count * PROXY_BYTES_PER_TRIANGLE + m.vertex_count * PROXY_BYTES_PER_VERTEX)
        .sum();
    if need > memory_limit {
        return Err(crate::error::Error::Memory {
            what: format!(
                "generation {} as the in-memory proxy scene (pre-decimate further, or raise --memory-limit)",
                g.id
            ),
            needed: need,
            limit: memory_limit,
        });
    }
    Ok(())
}

/// Run the importance stage on `generation` (the latest when `None`) of the store at `store_dir`.
pub fn run(store_dir: &Path, generation: Option<u32>, opts: &GatherOptions) -> Result<Report> {
    run_with(store_dir, generation, opts, |_, _| Ok(()))
}

/// [`run`], calling `gathered` with the proxy scene and what was gathered (with the masks when
/// `opts.masks`) after the importance files are written and before they are attached: what it writes
/// (pictures, say) exists whenever the store lists the importance.
pub fn run_with(
    store_dir: &Path,
    generation: Option<u32>,
    opts: &GatherOptions,
    gathered: impl FnOnce(&ProxyScene, &super::Importance) -> Result<()>,
) -> Result<Report> {
    let t0 = Instant::now();
    let mut store = Store::open_for_write(store_dir)?;
    let g = store.generation(generation)?;
    let id = g.id;
    let old: Vec<Option<String>> = g.meshes.iter().map(|m| m.importance.clone()).collect();
    let scene = ProxyScene::load(&store, Some(id))?;
    let load = t0.elapsed().as_secs_f64();

    let t1 = Instant::now();
    let imp = gather(&scene, opts)?;
    let gather_s = t1.elapsed().as_secs_f64();

    let t2 = Instant::now();
    let commit = store.manifest().commit + 1;
    let jobs: Vec<(&super::MeshImportance, String)> = imp
        .meshes
        .iter()
        .flatten()
        .map(|m| {
            let base = format!("g{id:04}/m{:06}.imp", m.mesh);
            let taken = old
                .get(m.mesh as usize)
                .is_some_and(|o| o.as_deref() == Some(base.as_str()));
            let name = if taken {
                format!("g{id:04}/m{:06}.c{commit:04}.imp", m.mesh)
            } else {
                base
            };
            (m, name)
        })
        .collect();
    // A generation whose meshes were all too small to reduce lists the files of its parent and has no
    // folder of its own: its importance files still go under its own name.
    let gen_dir = store.dir().join(format!("g{id:04}"));
    std::fs::create_dir_all(&gen_dir).at(&gen_dir)?;
    let reports: Vec<MeshReport> = jobs
        .par_iter()
        .map(|&(m, ref name)| -> Result<MeshReport> {
            let pm = scene.mesh(m.mesh);
            write(&store.dir().join(name), m)?;
            let areas = pm.map_or_else(Vec::new, |pm| face_areas(&pm.positions, &pm.triangles));
            let w = Weights::default();
            Ok(MeshReport {
                mesh: m.mesh,
                name: pm.map_or_else(String::new, |pm| pm.name.clone()),
                faces: m.face_count() as u64,
                view: m.view_sum(),
                irradiance: m.irradiance_sum(),
                silhouette: m.silhouette_sum(),
                shadow: m.shadow,
                mass: m.mass(&areas, &w)?,
                budget: m.budget(&areas, &w)?,
            })
        })
        .collect::<Result<_>>()?;
    let files: Vec<(u32, String)> = jobs.into_iter().map(|(m, name)| (m.mesh, name)).collect();
    gathered(&scene, &imp)?;
    store.attach_importance(id, files.clone())?;
    let write_s = t2.elapsed().as_secs_f64();
    Ok(Report {
        generation: id,
        iterations: imp.iterations,
        width: imp.width,
        height: imp.height,
        seed: imp.seed,
        e_mean: imp.e_mean,
        l_mean: imp.l_mean,
        meshes: reports,
        skipped: scene.skipped().to_vec(),
        files,
        timings: Timings {
            load,
            gather: gather_s,
            write: write_s,
        },
    })
}
