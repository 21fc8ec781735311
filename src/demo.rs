//! The built-in demo: the paper's figure 1 situation (a visible mesh, and a mesh outside the camera's view
//! whose shadow falls into it) generated as a GLB scene, then reduced by 95% with the main job
//! ([`crate::job::run`]: import, predecimate, importance, reduce, export) and its report, and, for
//! comparison, by the paper's two baselines (`rgg15`: Reich et al. 2015, importance alone without
//! quadrics or shadow terms; `geometric`: quadric error alone) and the ablation between (`illumination`:
//! the paper's priority without shadow terms) at the same vertex total, with the image error of each
//! against the original render.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{IoContext, Result};
use crate::export::{export, ExportOptions};
use crate::generate::{write_scene, Figure1Light, GenOptions, Recipe, DEFAULT_DETAIL};
use crate::importance::Weights;
use crate::job::reduce::Mode;
use crate::job::run::{JobReport, Options, Settings};
use crate::store::Store;

/// The demo's reduction.
pub const DEMO_REDUCTION: f64 = 0.95;

/// One mode's result.
#[derive(Clone, Debug, Serialize)]
pub struct ModeResult {
    pub mode: Mode,
    pub output: PathBuf,
    pub report: PathBuf,
    /// Vertices of the out-of-view caster, and of the whole scene, after the reduction.
    pub caster_vertices: u64,
    pub vertices: u64,
    pub rmse: f64,
    pub flip_mean: f64,
}

/// What the demo made.
#[derive(Clone, Debug, Serialize)]
pub struct DemoReport {
    pub dir: PathBuf,
    /// The generated input scene.
    pub scene: PathBuf,
    /// The main job (mode full) with its report.
    pub job: JobReport,
    /// Full, rgg15, illumination and geometric, in that order.
    pub modes: Vec<ModeResult>,
}

impl DemoReport {
    /// The report as text.
    pub fn text(&self) -> String {
        let mut s = format!(
            "demo in {dir}: the figure-1 scene ({scene}: a visible mesh, a caster outside the view whose shadow \
             is seen, a floor, a point light) reduced by {r}%\n",
            dir = self.dir.display(),
            scene = self.scene.display(),
            r = DEMO_REDUCTION * 100.0,
        );
        s += &self.job.text();
        s += "  mode           caster vertices   scene vertices     RMSE  mean FLIP  report\n";
        for m in &self.modes {
            s += &format!(
                "  {:<14} {:>15} {:>16} {:>8.4} {:>10.4}  {}\n",
                m.mode.name(),
                m.caster_vertices,
                m.vertices,
                m.rmse,
                m.flip_mean,
                m.report.display()
            );
        }
        s
    }
}

/// The file that marks a folder as the demo's output: only such a folder (or a new or empty one) is
/// written into, since the demo replaces its files there.
pub const MARKER: &str = ".meshlight-demo";

/// Make `dir` the demo's: create it, or take an empty one, or one an earlier demo marked; refuse any
/// other folder, whose files are not ours to replace.
fn claim_dir(dir: &Path) -> Result<()> {
    let marker = dir.join(MARKER);
    match std::fs::symlink_metadata(dir) {
        Err(_) => std::fs::create_dir_all(dir).at(dir)?,
        Ok(m) if !m.is_dir() => {
            return Err(crate::Error::usage(format!(
                "{}: exists and is not a folder; give the demo a new or empty folder",
                dir.display()
            )))
        }
        Ok(_) => {
            let empty = std::fs::read_dir(dir).at(dir)?.next().is_none();
            let marked = std::fs::symlink_metadata(&marker).is_ok_and(|m| m.is_file());
            if !empty && !marked {
                return Err(crate::Error::usage(format!(
                    "{}: is not empty and not an earlier demo's output (no {MARKER}); give the demo a new or \
                     empty folder",
                    dir.display()
                )));
            }
        }
    }
    if std::fs::symlink_metadata(&marker).is_err() {
        std::fs::write(
            &marker,
            b"meshlight demo output: `meshlight demo` replaces the files in this folder\n",
        )
        .at(&marker)?;
    }
    Ok(())
}

/// The figure-1 scene lit by `light` at `detail`, generated and written as `dir/scene.glb` (through a
/// store in `dir` that is removed).
fn figure1_glb(dir: &Path, light: Figure1Light, detail: u32, quiet: bool) -> Result<PathBuf> {
    let scene = dir.join("scene.glb");
    let staging = dir.join("generated.store");
    write_scene(
        &Recipe::Figure1 { light, detail },
        &staging,
        &GenOptions { overwrite: true, quiet },
    )?;
    export(
        &Store::open(&staging)?,
        &scene,
        &ExportOptions {
            generation: None,
            quiet,
            force: false,
            resume: None,
            up: Default::default(),
            quantize: false,
            compress: Default::default(),
        },
    )?;
    std::fs::remove_dir_all(&staging).at(&staging)?;
    Ok(scene)
}

/// What differs between the demo's jobs (and the tests' smaller ones). Job `name` writes
/// `dir/reduced-NAME.glb`, with its job in `dir/job-NAME` and its report in `dir/report-NAME`.
struct ModeJob<'a> {
    scene: &'a Path,
    dir: &'a Path,
    name: &'a str,
    mode: Mode,
    size: (u32, u32),
    report_spp: u32,
    original: Option<std::sync::Arc<std::sync::OnceLock<crate::trace::Image>>>,
}

/// The options of one of the demo's jobs: the main job's defaults at [`DEMO_REDUCTION`], with a report.
fn mode_job(j: ModeJob<'_>, memory_limit: u64, quiet: bool) -> Options {
    let w = Weights::default();
    let name = j.name;
    Options {
        scene: j.scene.to_path_buf(),
        out: j.dir.join(format!("reduced-{name}.glb")),
        job: Some(j.dir.join(format!("job-{name}"))),
        settings: Settings {
            reduction: DEMO_REDUCTION,
            proxy_reduction: None,
            mode: j.mode,
            gamma: w.gamma,
            lambda: w.lambda,
            delta: w.delta,
            budget_exponent: w.budget_exponent,
            budget_rule: w.budget_rule,
            iterations: crate::importance::Iterations::Auto,
            passes: 0,
            width: j.size.0,
            height: j.size.1,
            seed: 0,
            max_depth: 16,
            vertex_threshold: crate::job::predecimate::DEFAULT_VERTEX_THRESHOLD,
            cull_invisible: false,
            reduce_emitters: false,
            cameras: Vec::new(),
            exposure: crate::trace::Exposure::Auto,
            environment: None,
        },
        report: Some(j.dir.join(format!("report-{name}"))),
        report_spp: j.report_spp,
        report_original: j.original,
        memory_limit,
        quiet,
        allow_outside_paths: false,
        quantize: false,
        compress: Default::default(),
    }
}

/// Run the demo into `dir` (created if needed; earlier demo files in it are replaced).
pub fn run(dir: &Path, memory_limit: u64, quiet: bool) -> Result<DemoReport> {
    run_with(dir, Figure1Light::Point, memory_limit, quiet)
}

/// [`run`] with the figure-1 scene lit by `light` (the demo's is a point light; the area light gives the
/// caster a penumbra).
pub fn run_with(dir: &Path, light: Figure1Light, memory_limit: u64, quiet: bool) -> Result<DemoReport> {
    claim_dir(dir)?;
    let scene = figure1_glb(dir, light, DEFAULT_DETAIL, quiet)?;

    let mut job = None;
    let mut modes = Vec::new();
    // Every mode's report shows the same original render: made once, by the first.
    let original = std::sync::Arc::new(std::sync::OnceLock::new());
    for mode in [Mode::Full, Mode::Rgg15, Mode::Illumination, Mode::Geometric] {
        let opts = mode_job(
            ModeJob {
                scene: &scene,
                dir,
                name: mode.name(),
                mode,
                size: (400, 300),
                report_spp: 64,
                original: Some(original.clone()),
            },
            memory_limit,
            quiet,
        );
        // A new scene file: the old job's plan would not fit it.
        let job_dir = opts.job_dir();
        if job_dir.exists() {
            std::fs::remove_dir_all(&job_dir).at(&job_dir)?;
        }
        let r = crate::job::run::run(&opts)?;
        let store = Store::open(&r.store)?;
        let caster = store.scene().meshes.iter().position(|m| m.name == "caster");
        let g = store.generation(Some(r.generation))?;
        let caster_vertices = caster.and_then(|i| g.meshes.get(i)).map_or(0, |m| m.vertex_count);
        let error = r.report.as_ref().map(|f| f.error).unwrap_or_default();
        let report = opts.report.unwrap_or_default().join(crate::report::INDEX_FILE);
        modes.push(ModeResult {
            mode,
            output: opts.out,
            report,
            caster_vertices,
            vertices: r.vertices_after,
            rmse: error.rmse,
            flip_mean: error.flip_mean,
        });
        if job.is_none() {
            job = Some(r);
        }
    }
    let job = job.ok_or_else(|| crate::Error::internal("the demo ran no job"))?;
    Ok(DemoReport {
        dir: dir.to_path_buf(),
        scene,
        job,
        modes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Jobs sharing the report's original render report what each would alone, and the shared render is
    /// what the report compares with (a wrong one in the slot changes the report).
    #[test]
    fn jobs_sharing_the_original_render_report_what_each_would_alone() {
        use std::sync::{Arc, OnceLock};
        let d = tempfile::tempdir().unwrap();
        let scene = figure1_glb(d.path(), Figure1Light::Point, 8, true).unwrap();
        let job = |name: &str, mode: Mode, original: Option<Arc<OnceLock<crate::trace::Image>>>| {
            let j = ModeJob {
                scene: &scene,
                dir: d.path(),
                name,
                mode,
                size: (48, 36),
                report_spp: 4,
                original,
            };
            let r = crate::job::run::run(&mode_job(j, 1 << 30, true)).unwrap();
            r.report.unwrap().error
        };
        let slot = Arc::new(OnceLock::new());
        let full = job("full", Mode::Full, Some(slot.clone()));
        let shared = job("shared", Mode::Geometric, Some(slot.clone()));
        let alone = job("alone", Mode::Geometric, None);
        let first = slot.get().unwrap();
        assert_eq!((first.width, first.height), (48, 36));
        assert_eq!((shared.rmse, shared.flip_mean), (alone.rmse, alone.flip_mean));
        assert!(full.rmse > 0.0 && alone.rmse > 0.0);
        let black = crate::trace::Image {
            width: 48,
            height: 36,
            pixels: vec![[0.0; 3]; 48 * 36],
        };
        let wrong = job("wrong", Mode::Geometric, Some(Arc::new(OnceLock::from(black))));
        assert_ne!(wrong.rmse, alone.rmse);
    }

    #[test]
    fn the_demo_claims_new_empty_and_its_own_folders_only() {
        let d = tempfile::tempdir().unwrap();
        let new = d.path().join("new");
        claim_dir(&new).unwrap();
        assert!(new.join(MARKER).is_file());
        // Its own, with earlier outputs in it.
        std::fs::write(new.join("scene.glb"), b"earlier demo").unwrap();
        claim_dir(&new).unwrap();
        let empty = d.path().join("empty");
        std::fs::create_dir(&empty).unwrap();
        claim_dir(&empty).unwrap();
        let users = d.path().join("users");
        std::fs::create_dir(&users).unwrap();
        std::fs::write(users.join("scene.glb"), b"mine").unwrap();
        assert!(claim_dir(&users).is_err());
        assert!(!users.join(MARKER).exists());
        let file = d.path().join("file");
        std::fs::write(&file, b"x").unwrap();
        assert!(claim_dir(&file).is_err());
        // A marker that is a link is not a marker.
        let linked = d.path().join("linked");
        std::fs::create_dir(&linked).unwrap();
        std::fs::write(linked.join("notes"), b"mine").unwrap();
        std::os::unix::fs::symlink(new.join(MARKER), linked.join(MARKER)).unwrap();
        assert!(claim_dir(&linked).is_err());
    }
}
