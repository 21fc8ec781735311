//! The importance stage (ALGORITHM.md section 3): load a generation as the in-memory proxy scene, gather,
//! and commit the result as an `importance` generation, a child of the one gathered on. It shares its
//! parent's geometry and histories (files are never modified, so sharing is safe) and adds one importance
//! file per traced mesh; its parameters are the gathering's options ([`StageParams::Importance`]), so a
//! gathering with other options is another generation beside it, never a replacement.
//!
//! A mesh the tracer cannot take ([`crate::trace::SkippedMesh`]: coordinates beyond its range, no triangle
//! with area, a damaged file) is left out of the proxy and listed in the report; it gets no importance
//! file, and the stage goes on with the other meshes.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use super::params::StageParams;
use crate::error::{IoContext, Result};
use crate::importance::{face_areas, gather, write_packable, GatherOptions, Importance, MeshImportance, Weights};
use crate::store::{Finished, Generation, MeshEntry, Store};
use crate::trace::{ProxyScene, SkippedMesh, TextureReport, TextureView};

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
    /// The `importance` generation written.
    pub generation: u32,
    /// The generation gathered on (its parent).
    pub on: u32,
    /// The iterations gathered (with `auto`, where the noise settled).
    pub iterations: u32,
    /// With `auto`: the noise after each round ([`crate::importance::stable`]).
    pub rounds: Vec<crate::importance::stable::Round>,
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
    /// What was assumed for what the scene lacks (no camera, no light), and what of its textures the tracer
    /// could not apply, as loud warnings.
    pub warnings: Vec<String>,
    /// The textures traced, at the levels kept.
    pub textures: TextureReport,
    /// The exposure the outshining test judged at, in stops (resolved when automatic).
    pub exposure_ev: f32,
    /// `(mesh, file name relative to the store)` of every file written.
    pub files: Vec<(u32, String)>,
    pub timings: Timings,
}

/// The generation whose geometry an importance on `id` is gathered on: `id` itself, or for an
/// `importance` generation the one it was gathered on.
pub fn geometry_of(store: &Store, id: Option<u32>) -> Result<&Generation> {
    let mut g = store.generation(id)?;
    while g.stage == "importance" {
        match g.parent {
            Some(p) => g = store.generation(Some(p))?,
            None => break,
        }
    }
    Ok(g)
}

/// Check that `generation` fits in `memory_limit` as the in-memory proxy scene: the one stage that holds a
/// whole scene in memory says so before it starts, rather than going past the limit.
pub fn check_memory(store: &Store, generation: Option<u32>, memory_limit: u64) -> Result<()> {
    let g = geometry_of(store, generation)?;
    let need = crate::budget::estimate::proxy_scene(g);
    if need > memory_limit {
        return Err(crate::error::Error::memory(
            format!("generation {} as the in-memory proxy scene", g.id),
            need,
            memory_limit,
        )
        .with_hint(crate::error::Hint::SmallerProxy));
    }
    Ok(())
}

/// Run the importance stage on `generation` (the latest when `None`) of `store`, its textures within what
/// `memory_limit` leaves beside the proxy.
pub fn run(store: &mut Store, generation: Option<u32>, opts: &GatherOptions, memory_limit: u64) -> Result<Report> {
    run_with(store, generation, opts, memory_limit, |_, _, _| Ok(()))
}

/// [`run`], calling `gathered` with the proxy scene, what was gathered (with the masks when `opts.masks`)
/// and the id of the generation being written, after the importance files are written and before they
/// are committed: what it writes (pictures, say) exists whenever the store lists the importance.
pub fn run_with(
    store: &mut Store,
    generation: Option<u32>,
    opts: &GatherOptions,
    memory_limit: u64,
    gathered: impl FnOnce(&ProxyScene, &Importance, u32) -> Result<()>,
) -> Result<Report> {
    let t0 = Instant::now();
    let on = geometry_of(store, generation)?.clone();
    let mut scene = ProxyScene::load(store, Some(on.id))?;
    if let Some(env) = &opts.environment {
        scene.set_environment(env.load()?);
    }
    // The proxy as the memory model prices it, the gathering's accumulators included.
    let proxy = crate::budget::estimate::proxy_scene(&on);
    let textures = scene.load_textures(
        store,
        TextureView {
            height: opts.height,
            budget: memory_limit.saturating_sub(proxy),
        },
    )?;
    // What only speeds the tracer up takes what the proxy and its textures leave of the limit.
    scene.set_scratch_budget(memory_limit.saturating_sub(proxy + scene.texture_bytes()));
    let load = t0.elapsed().as_secs_f64();

    let t1 = Instant::now();
    let imp = gather(&scene, opts)?;
    let gather_s = t1.elapsed().as_secs_f64();

    let t2 = Instant::now();
    let mut gw = store.begin_generation("importance", Some(on.id), &StageParams::Importance(opts.keyed()).json())?;
    let id = gw.id();
    let jobs: Vec<&MeshImportance> = imp.meshes.iter().flatten().collect();
    let written: Vec<(MeshReport, Finished)> = jobs
        .par_iter()
        .map(|m| -> Result<(MeshReport, Finished)> {
            let pm = scene.mesh(m.mesh);
            let finished = write_packable(&gw.file(m.mesh, "imp").0, m)?;
            let areas = pm.map_or_else(Vec::new, |pm| face_areas(&pm.positions, &pm.triangles));
            let w = Weights::default();
            let report = MeshReport {
                mesh: m.mesh,
                name: pm.map_or_else(String::new, |pm| pm.name.clone()),
                faces: m.face_count() as u64,
                view: m.view_sum(),
                irradiance: m.irradiance_sum(),
                silhouette: m.silhouette_sum(),
                shadow: m.shadow,
                mass: m.mass(&areas, &w)?,
                budget: m.budget(&areas, &w)?,
            };
            Ok((report, finished))
        })
        .collect::<Result<_>>()?;
    // Compressed in parallel, packed in mesh order: the same gathering makes the same store bytes.
    let mut reports = Vec::with_capacity(written.len());
    let mut files: Vec<(u32, String)> = Vec::with_capacity(written.len());
    for (report, finished) in written {
        let (rel, _) = gw.place(report.mesh, "imp", finished)?;
        files.push((report.mesh, rel));
        reports.push(report);
    }
    // The parent's meshes with the new importance: only meshes the tracer took have a file.
    let mut listed = files.iter().peekable();
    for e in &on.meshes {
        let importance = match listed.peek() {
            Some((m, rel)) if *m == e.mesh => {
                let rel = rel.clone();
                listed.next();
                Some(rel)
            }
            _ => None,
        };
        gw.add(MeshEntry {
            importance,
            ..e.clone()
        });
    }
    gathered(&scene, &imp, id)?;
    store.commit(gw)?;
    let write_s = t2.elapsed().as_secs_f64();
    Ok(Report {
        generation: id,
        on: on.id,
        iterations: imp.iterations,
        rounds: imp.rounds.clone(),
        width: imp.width,
        height: imp.height,
        seed: imp.seed,
        e_mean: imp.e_mean,
        l_mean: imp.l_mean,
        meshes: reports,
        skipped: scene.skipped().to_vec(),
        warnings: scene.defaults_used(),
        textures,
        exposure_ev: imp.exposure.log2(),
        files,
        timings: Timings {
            load,
            gather: gather_s,
            write: write_s,
        },
    })
}

/// Pictures of a gathering to draw as PNGs: the proxy coloured by importance density with the default
/// weights, and the shadow mask ([`crate::importance::ShadowMasks`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct Pictures<'a> {
    pub heatmap: Option<&'a Path>,
    pub shadow_mask: Option<&'a Path>,
}

/// [`run`] within `memory_limit` (checked before anything is loaded), drawing `pictures` before the
/// generation is committed.
pub fn run_drawing(
    store: &mut Store,
    generation: Option<u32>,
    opts: &GatherOptions,
    memory_limit: u64,
    pictures: Pictures,
) -> Result<Report> {
    opts.check()?;
    check_memory(store, generation, memory_limit)?;
    let opts = GatherOptions {
        masks: opts.masks || pictures.heatmap.is_some() || pictures.shadow_mask.is_some(),
        ..opts.clone()
    };
    run_with(store, generation, &opts, memory_limit, |proxy, imp, _| {
        if let Some(p) = pictures.heatmap {
            let img = crate::importance::heatmap(proxy, imp, &Weights::default(), opts.width, opts.height);
            crate::importance::write_display_png(&img, p)?;
        }
        if let (Some(p), Some(m)) = (pictures.shadow_mask, &imp.masks) {
            crate::importance::write_display_png(&m.image(), p)?;
        }
        Ok(())
    })
}

impl Report {
    /// `auto`'s rounds in one line: iterations, budget noise and ranking noise after each.
    pub fn rounds_line(&self) -> Option<String> {
        let last = self.rounds.last()?;
        let rounds: Vec<String> = self
            .rounds
            .iter()
            .map(|r| format!("{} ({:.3}, {:.3})", r.iterations, r.noise.budget, r.noise.ranking))
            .collect();
        Some(format!(
            "auto: {} after rounds {} (iterations (budget noise, ranking noise); bounds {}, {})",
            if last.noise.is_stable() {
                "stable"
            } else {
                "at the most iterations, not yet stable"
            },
            rounds.join(", "),
            crate::importance::stable::BUDGET_NOISE,
            crate::importance::stable::RANKING_NOISE
        ))
    }

    /// The report as text: the gathering, a line of sums per mesh, and the timings.
    pub fn text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "importance on generation {} as generation {} ({} iterations at {}x{}, seed {}): E_mean {:.4e}, L_mean {:.4e}",
            self.on, self.generation, self.iterations, self.width, self.height, self.seed, self.e_mean, self.l_mean
        );
        let _ = writeln!(
            s,
            "  {:<24} {:>12} {:>12} {:>12} {:>12}",
            "mesh", "view", "irradiance", "silhouette", "shadow"
        );
        for m in &self.meshes {
            let _ = writeln!(
                s,
                "  {:<24} {:>12.4e} {:>12.4e} {:>12.4e} {:>12.4e}",
                m.name.chars().take(24).collect::<String>(),
                m.view,
                m.irradiance,
                m.silhouette,
                m.shadow
            );
        }
        if let Some(line) = self.rounds_line() {
            let _ = writeln!(s, "  {line}");
        }
        let _ = writeln!(s, "  outshining judged at exposure {:+.2} EV", self.exposure_ev);
        if let Some(t) = self.textures.line() {
            let _ = writeln!(s, "  {t}");
        }
        let _ = writeln!(
            s,
            "  load {:.2} s, gather {:.2} s, write {:.2} s",
            self.timings.load, self.timings.gather, self.timings.write
        );
        s
    }
}

/// The shadow mask picture of the importance in `importance` generation `id` (the heatmap depends on the
/// weights, so the report draws it from the store when it needs it).
pub fn mask_path(pictures: &Path, id: u32) -> PathBuf {
    pictures.join(format!("g{id:04}-shadow-mask.png"))
}

/// Gather importance on `on` and draw its shadow mask into `pictures` before the generation is
/// committed, so that the mask exists whenever the store lists the importance.
pub fn gather_with_pictures(
    store: &mut Store,
    on: u32,
    gather: &GatherOptions,
    memory_limit: u64,
    pictures: &Path,
) -> Result<Report> {
    check_memory(store, Some(on), memory_limit)?;
    run_with(store, Some(on), gather, memory_limit, |_, imp, id| {
        if let Some(m) = &imp.masks {
            let mask = mask_path(pictures, id);
            crate::importance::write_display_png(&m.image(), &mask)?;
            std::fs::File::open(&mask).and_then(|f| f.sync_all()).at(&mask)?;
        }
        crate::store::sync_dir(pictures)
    })
}
