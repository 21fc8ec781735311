//! The job's report (`meshlight run --report DIR`): the original and the reduced scene rendered from the
//! scene camera with the same seed, the importance pictures of the gathering that drove the final
//! reduction, and the per-mesh table, handed to [`crate::report::write`].
//!
//! Everything here is read back from the store and the job's pictures, so a resumed job writes the same
//! report as an uninterrupted one.

use std::path::Path;

use super::importance::{geometry_of, mask_path};
use super::params::StageParams;
use super::plan::Plan;
use crate::budget::memory::estimate;
use crate::error::{Error, Result};
use crate::importance::MeshImportance;
use crate::report::{MeshRow, ReportFiles, ReportInput};
use crate::store::{MeshStatus, Store};
use crate::trace::{render, Image, ProxyScene, RenderOptions};

/// What the report shows besides the store: the job's plan and where its files are.
pub struct ReportOptions<'a> {
    pub plan: &'a Plan,
    /// The scene and the output as the user named them (the page shows their file names).
    pub scene: &'a Path,
    pub out: &'a Path,
    /// Samples per pixel of the renders.
    pub spp: u32,
    pub memory_limit: u64,
    /// The job's pictures folder (the importance's shadow masks).
    pub pictures: &'a Path,
    /// The original's render, when jobs share it ([`crate::job::run::Options::report_original`]).
    pub original: Option<&'a std::sync::OnceLock<Image>>,
}

/// A display PNG read back as an image in [0, 1].
fn read_png(path: &Path) -> Option<Image> {
    let img = image::open(path).ok()?.to_rgb8();
    Some(Image {
        width: img.width(),
        height: img.height(),
        pixels: img.pixels().map(|p| p.0.map(|c| c as f32 / 255.0)).collect(),
    })
}

/// Generation `g` of `store` as the tracer sees it, with its textures at the report's resolution.
fn load_textured(store: &Store, g: u32, opts: &ReportOptions) -> Result<ProxyScene> {
    let mut scene = ProxyScene::load(store, Some(g))?;
    if let Some(env) = &opts.plan.settings.environment {
        scene.set_environment(env.load()?);
    }
    scene.load_textures(
        store,
        crate::trace::TextureView {
            height: opts.plan.settings.height,
            budget: opts.memory_limit.saturating_sub(scene.memory_bytes()),
        },
    )?;
    scene.set_scratch_budget(opts.memory_limit.saturating_sub(scene.memory_bytes()));
    Ok(scene)
}

/// Render generation `g` of `store` for the report.
fn render_generation(store: &Store, g: u32, opts: &ReportOptions) -> Result<Image> {
    let scene = load_textured(store, g, opts)?;
    Ok(render(
        &scene,
        &RenderOptions {
            width: opts.plan.settings.width,
            height: opts.plan.settings.height,
            spp: opts.spp,
            seed: opts.plan.settings.seed,
            max_depth: opts.plan.settings.max_depth,
            ..Default::default()
        },
    ))
}

/// Write the report of the job whose final generation is `latest` into `dir`.
pub(crate) fn write_job_report(dir: &Path, store: &Store, latest: u32, opts: &ReportOptions) -> Result<ReportFiles> {
    let g0 = store.generation(Some(0))?;
    let gl = store.generation(Some(latest))?;
    let need = estimate::proxy_scene(g0);
    if need > opts.memory_limit {
        return Err(Error::memory(
            "rendering the original scene for the report",
            need,
            opts.memory_limit,
        ));
    }
    let original = match opts.original {
        Some(slot) => match slot.get() {
            Some(img) => img.clone(),
            None => {
                let img = render_generation(store, 0, opts)?;
                slot.get_or_init(|| img).clone()
            }
        },
        None => render_generation(store, 0, opts)?,
    };
    let reduced = render_generation(store, latest, opts)?;

    // The importance that drove the final reduction, and its pictures.
    let params = StageParams::reduction(gl).ok();
    let source = params.as_ref().and_then(|p| p.source);
    let sums: Vec<Option<MeshImportance>> = match source.and_then(|s| store.generation(Some(s)).ok()) {
        Some(gs) => gs
            .meshes
            .iter()
            .map(|m| {
                m.importance
                    .as_ref()
                    .and_then(|f| store.locate(f).and_then(|l| crate::importance::read_located(&l)).ok())
            })
            .collect(),
        None => Vec::new(),
    };
    // The heatmap with the weights of the reduction, drawn on the geometry the importance was gathered on.
    let heat = match (source, &params) {
        (Some(s), Some(p)) => {
            let on = geometry_of(store, Some(s))?;
            let proxy = load_textured(store, on.id, opts)?;
            Some(crate::importance::heatmap_of(
                &proxy,
                &sums,
                &p.weights,
                opts.plan.settings.width,
                opts.plan.settings.height,
            ))
        }
        _ => None,
    };
    let mask = source.and_then(|s| read_png(&mask_path(opts.pictures, s)));

    let target = params.as_ref().map_or(0, |p| p.target);
    let threshold = params.as_ref().map_or(0, |p| p.vertex_threshold);
    let kept_whole = params.as_ref().and_then(|p| p.kept_whole.clone()).unwrap_or_default();
    let scene = store.scene();
    let meshes: Vec<MeshRow> = g0
        .meshes
        .iter()
        .zip(&gl.meshes)
        .map(|(a, b)| {
            let imp = sums.get(a.mesh as usize).and_then(|m| m.as_ref());
            let reducible = super::predecimate::is_reducible(a, threshold, &kept_whole);
            MeshRow {
                name: scene
                    .meshes
                    .get(a.mesh as usize)
                    .map_or_else(String::new, |m| m.name.clone()),
                vertices_before: a.vertex_count,
                vertices_after: b.vertex_count,
                triangles_before: a.triangle_count,
                triangles_after: b.triangle_count,
                budget_share: if reducible && target > 0 {
                    b.vertex_count as f64 / target as f64
                } else {
                    0.0
                },
                view: imp.map_or(0.0, |m| m.view_sum()),
                irradiance: imp.map_or(0.0, |m| m.irradiance_sum()),
                silhouette: imp.map_or(0.0, |m| m.silhouette_sum()),
                shadow: imp.map_or(0.0, |m| m.shadow),
                status: match &b.status {
                    MeshStatus::Ok if !reducible => "kept (below the vertex threshold)".into(),
                    MeshStatus::Ok => "reduced".into(),
                    MeshStatus::Culled => "culled (no importance)".into(),
                    MeshStatus::Failed(why) => format!("failed: {why}"),
                    MeshStatus::Pending => "not written (its stage was interrupted)".into(),
                },
            }
        })
        .collect();
    let count = |g: &crate::store::Generation| -> (u64, u64) {
        (
            g.meshes.iter().map(|m| m.vertex_count).sum(),
            g.meshes.iter().map(|m| m.triangle_count).sum(),
        )
    };
    let (v0, t0) = count(g0);
    let (v1, t1) = count(gl);
    let plan = opts.plan;
    let scene_name = opts
        .scene
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    // File names only: the page is the same wherever the job ran.
    let file_name = |p: &Path| {
        p.file_name()
            .map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into_owned())
    };
    let summary = vec![
        ("scene".to_string(), file_name(opts.scene)),
        ("output".to_string(), file_name(opts.out)),
        ("mode".to_string(), plan.settings.mode.name().to_string()),
        ("reduction".to_string(), format!("{}", plan.settings.reduction)),
        (
            "importance".to_string(),
            format!(
                "{} at {}x{}, seed {}, {} refinement passes",
                match (plan.settings.iterations, sums.iter().flatten().next()) {
                    (crate::importance::Iterations::Auto, Some(m)) => format!("{} iterations (auto)", m.iterations),
                    (n, _) => format!("{n} iterations"),
                },
                plan.settings.width,
                plan.settings.height,
                plan.settings.seed,
                plan.settings.passes
            ),
        ),
        ("vertices".to_string(), format!("{v0} -> {v1}")),
        ("triangles".to_string(), format!("{t0} -> {t1}")),
        (
            "renders".to_string(),
            format!(
                "{} samples per pixel, seed {}, the original and the reduced scene",
                opts.spp, plan.settings.seed
            ),
        ),
    ];
    // The pictures and their error at the original render's automatic exposure, the same for both, so a
    // scene lit in any units shows as `meshlight render` shows it.
    let exposure = crate::trace::Exposure::Auto.of(&original);
    let mut summary = summary;
    summary.push((
        "exposure".to_string(),
        format!("auto ({:+.2} EV, from the original render)", exposure.log2()),
    ));
    crate::report::write(
        dir,
        &ReportInput {
            title: format!(
                "meshlight: {scene_name} reduced by {}%",
                plan.settings.reduction * 100.0
            ),
            original: &original,
            reduced: &reduced,
            heatmap: heat.as_ref(),
            shadow_mask: mask.as_ref(),
            meshes,
            summary,
            exposure,
        },
    )
}
