//! The built-in demo: the paper's figure 1 situation (a visible mesh, and a mesh outside the camera's view
//! whose shadow falls into it) generated as a GLB scene, then run through the main job as far as it is
//! built: import into a store, pre-decimate it into the proxy, gather importance on the proxy, draw the
//! importance heatmap and the shadow mask, and export the proxy.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{Error, IoContext, Result};
use crate::export::{export, ExportOptions};
use crate::generate::{write_scene, Figure1Light, GenOptions, Recipe, DEFAULT_DETAIL};
use crate::info::{info, InfoReport};
use crate::ingest::{import, ImportOptions, ImportReport};
use crate::store::Store;

/// What the demo made.
#[derive(Clone, Debug, Serialize)]
pub struct DemoReport {
    pub dir: PathBuf,
    /// The generated input scene.
    pub scene: PathBuf,
    /// The store it was imported into.
    pub store: PathBuf,
    /// The exported result.
    pub output: PathBuf,
    pub import: ImportReport,
    pub predecimate: crate::job::predecimate::Report,
    pub importance: crate::importance::Report,
    /// The importance heatmap (red high, blue low) and the shadow mask (white: silhouette importance
    /// recorded; red: suppressed by outshining; blue: shadow without silhouette).
    pub heatmap: PathBuf,
    pub shadow_mask: PathBuf,
    pub info: InfoReport,
}

impl DemoReport {
    /// The report as text.
    pub fn text(&self) -> String {
        let mut s = format!(
            "demo in {dir}\n  scene       {scene} (figure 1: a visible mesh, a caster outside the view, a floor, a point light)\n  \
             store       {store}: {m} meshes, {v0} vertices imported, {v1} in the proxy\n  \
             importance  {heat} (heatmap), {mask} (shadow mask)\n  output      {out} (the proxy)\n",
            dir = self.dir.display(),
            scene = self.scene.display(),
            store = self.store.display(),
            heat = self.heatmap.display(),
            mask = self.shadow_mask.display(),
            out = self.output.display(),
            m = self.info.meshes,
            v0 = self.predecimate.vertices_before,
            v1 = self.predecimate.vertices_after,
        );
        s += "  mesh                 view   irradiance   silhouette       shadow\n";
        for m in &self.importance.meshes {
            s += &format!(
                "  {:<12} {:>12.3e} {:>12.3e} {:>12.3e} {:>12.3e}\n",
                m.name, m.view, m.irradiance, m.silhouette, m.shadow
            );
        }
        s
    }
}

/// Run the demo into `dir` (created if needed; earlier demo files in it are replaced).
pub fn run(dir: &Path, memory_limit: u64, quiet: bool) -> Result<DemoReport> {
    std::fs::create_dir_all(dir).at(dir)?;
    let scene = dir.join("scene.glb");
    let staging = dir.join("generated.store");
    let recipe = Recipe::Figure1 {
        light: Figure1Light::Point,
        detail: DEFAULT_DETAIL,
    };
    write_scene(&recipe, &staging, &GenOptions { overwrite: true, quiet })?;
    export(
        &Store::open(&staging)?,
        &scene,
        &ExportOptions {
            generation: None,
            quiet,
        },
    )?;
    std::fs::remove_dir_all(&staging).at(&staging)?;

    let store = dir.join("store");
    let import = import(
        &scene,
        &store,
        &ImportOptions {
            memory_limit,
            force: true,
            quiet,
        },
    )?;
    if !import.failed_meshes.is_empty() {
        return Err(Error::usage(format!(
            "demo scene has failed meshes: {:?}",
            import.failed_meshes
        )));
    }
    let predecimate = crate::job::predecimate::run(
        &store,
        &crate::job::predecimate::Options {
            target: crate::job::predecimate::Target::Reduction(0.9),
            vertex_threshold: crate::job::predecimate::DEFAULT_VERTEX_THRESHOLD,
            memory_limit,
            quiet,
        },
    )?;
    let gather = crate::importance::GatherOptions {
        iterations: 32,
        width: 400,
        height: 300,
        ..Default::default()
    };
    let importance = crate::importance::run(&store, None, &gather)?;
    // The pictures come from the same gathering (same seed, so the same importance) with masks kept.
    let s = Store::open(&store)?;
    let proxy = crate::trace::ProxyScene::load(&s, None)?;
    let imp = crate::importance::gather(&proxy, &crate::importance::GatherOptions { masks: true, ..gather })?;
    let heatmap = dir.join("importance.png");
    let shadow_mask = dir.join("shadow-mask.png");
    let weights = crate::importance::Weights::default();
    crate::importance::write_display_png(
        &crate::importance::heatmap(&proxy, &imp, &weights, gather.width, gather.height),
        &heatmap,
    )?;
    if let Some(m) = &imp.masks {
        crate::importance::write_display_png(&m.image(), &shadow_mask)?;
    }
    let info = info(&s, true, quiet)?;
    let output = dir.join("proxy.glb");
    export(
        &s,
        &output,
        &ExportOptions {
            generation: None,
            quiet,
        },
    )?;
    Ok(DemoReport {
        dir: dir.to_path_buf(),
        scene,
        store,
        output,
        import,
        predecimate,
        importance,
        heatmap,
        shadow_mask,
        info,
    })
}
