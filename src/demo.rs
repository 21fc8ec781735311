//! The built-in demo: the paper's figure 1 situation (a visible mesh, and a mesh outside the camera's view
//! whose shadow falls into it) generated as a GLB scene, then run through the main job as far as it is
//! built: import into a store, describe it, export it.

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
    pub info: InfoReport,
}

impl DemoReport {
    /// The report as text.
    pub fn text(&self) -> String {
        let g = self.info.generations.last();
        format!(
            "demo in {dir}\n  scene   {scene} (figure 1: a visible mesh, a caster outside the view, a floor, a point light)\n  \
             store   {store}: {m} meshes, {v} vertices, {t} triangles\n  output  {out}\n",
            dir = self.dir.display(),
            scene = self.scene.display(),
            store = self.store.display(),
            out = self.output.display(),
            m = self.info.meshes,
            v = g.map_or(0, |g| g.vertices),
            t = g.map_or(0, |g| g.triangles),
        )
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
    let s = Store::open(&store)?;
    let info = info(&s, true, quiet)?;
    let output = dir.join("exported.glb");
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
        info,
    })
}
