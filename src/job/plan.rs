//! The job's plan (`plan.json` in the job folder): the scene the job was started on, and the options of
//! its latest run.
//!
//! The scene's identity (its path, size and modification time, and the meshlight version) decides the
//! import, which every later task builds on: a job is only resumed on the same scene. Every other option
//! is part of the key of the tasks it affects ([`super::params`]), so a run with another `--reduction`,
//! `--mode` or `--iterations` redoes only what those change and finds the rest done.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::reduce::Mode;
use crate::error::{Error, IoContext, Result};
use crate::importance::Weights;

/// What decides the job's result: the scene's identity and the settings of the latest run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    pub meshlight: String,
    pub scene: PathBuf,
    pub scene_bytes: u64,
    pub scene_modified_ns: u128,
    #[serde(flatten)]
    pub settings: Settings,
    /// What the job writes, for the tasks an engine runs ([`super::tasks`]): not part of any key.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub output: Option<Output>,
}

/// The options of a run beyond its settings: where its output and report go and how they are written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Output {
    pub out: PathBuf,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub report: Option<PathBuf>,
    pub report_spp: u32,
    #[serde(default)]
    pub quantize: bool,
    #[serde(default)]
    pub compress: crate::export::Compression,
    #[serde(default)]
    pub allow_outside_paths: bool,
    /// `--memory-limit` of the run that planned the job: every task of the job uses it, since the proxy's
    /// size and the cells of a mesh too large for memory follow it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub memory_limit: Option<u64>,
}

/// The options of a run that its results depend on: every task's key is made from them
/// ([`super::params`]). The job's options hold them, and its plan records them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    pub reduction: f64,
    /// `--proxy-reduction`; absent in plans written before it existed (the proxy followed `reduction`).
    #[serde(default)]
    pub proxy_reduction: Option<f64>,
    pub mode: Mode,
    pub gamma: f64,
    pub lambda: f64,
    pub delta: f64,
    /// Absent in plans written before it existed, whose jobs split budgets by the paper's rule.
    #[serde(default = "crate::budget::paper_exponent")]
    pub budget_exponent: f64,
    /// `--budget-rule` (plans leave out the default).
    #[serde(default, skip_serializing_if = "crate::budget::BudgetRule::is_blend")]
    pub budget_rule: crate::budget::BudgetRule,
    /// `--iterations`: a count, or `auto` (a number in plans from before `auto`).
    pub iterations: crate::importance::Iterations,
    pub passes: u32,
    pub width: u32,
    pub height: u32,
    pub seed: u64,
    pub max_depth: u32,
    pub vertex_threshold: u64,
    pub cull_invisible: bool,
    /// `--reduce-emitters`: reduce the meshes that emit light like any other.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub reduce_emitters: bool,
    /// `--camera`: the cameras importance is gathered from (none: the scene's first).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cameras: Vec<String>,
    /// `--exposure` of the outshining test (jobs from before it judged at EV 0).
    #[serde(default = "crate::trace::Exposure::legacy")]
    pub exposure: crate::trace::Exposure,
    /// `--environment`: the map lighting the scene, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub environment: Option<crate::trace::EnvironmentSpec>,
}

impl Settings {
    /// `w` as the settings record it (the mode, not `w.shadows`, decides the shadow terms).
    pub fn set_weights(&mut self, w: Weights) {
        (self.gamma, self.lambda, self.delta) = (w.gamma, w.lambda, w.delta);
        self.budget_exponent = w.budget_exponent;
        self.budget_rule = w.budget_rule;
    }

    /// The weights of the importance combination (the mode decides the shadow terms).
    pub fn weights(&self) -> Weights {
        Weights {
            gamma: self.gamma,
            lambda: self.lambda,
            delta: self.delta,
            shadows: true,
            budget_exponent: self.budget_exponent,
            budget_rule: self.budget_rule,
        }
    }
}

/// The fields of the plan that the import depends on.
const IDENTITY: [&str; 4] = ["meshlight", "scene", "scene_bytes", "scene_modified_ns"];

impl Plan {
    /// The scene's identity as found on disk now.
    pub fn scene_identity(scene: &Path) -> Result<(PathBuf, u64, u128)> {
        let meta = std::fs::metadata(scene).at(scene)?;
        let path = std::fs::canonicalize(scene).at(scene)?;
        let modified = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos());
        Ok((path, meta.len(), modified))
    }

    /// Read the plan at `path`.
    pub fn read(path: &Path) -> Result<Plan> {
        let text = std::fs::read_to_string(path).at(path)?;
        serde_json::from_str(&text).map_err(|e| Error::corrupt(path, format!("not a job plan: {e}")))
    }

    /// The plan as written to `plan.json`.
    pub fn json(&self) -> String {
        // A record of numbers, strings and a path: serialising it cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// How the scene `self` was made from differs from `now`'s: empty when the job's import still holds.
    pub fn scene_differences(&self, now: &Plan) -> Vec<String> {
        let (a, b) = (serde_json::to_value(self), serde_json::to_value(now));
        let (Ok(serde_json::Value::Object(a)), Ok(serde_json::Value::Object(b))) = (a, b) else {
            return vec!["the plan".into()];
        };
        IDENTITY
            .iter()
            .filter(|k| a.get(**k) != b.get(**k))
            .map(|k| {
                format!(
                    "{k}: {} then, {} now",
                    a.get(*k).cloned().unwrap_or_default(),
                    b.get(*k).cloned().unwrap_or_default()
                )
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_keeps_its_flat_layout_and_reads_plans_from_before_the_later_fields() {
        // A plan written before `proxy_reduction` and `budget_exponent` existed.
        let old = r#"{"meshlight":"0.1.0","scene":"/s.glb","scene_bytes":7,"scene_modified_ns":9,
            "reduction":0.9,"mode":"full","gamma":1.0,"lambda":2.0,"delta":3.0,"iterations":100,"passes":0,
            "width":800,"height":600,"seed":0,"max_depth":16,"vertex_threshold":100,"cull_invisible":false}"#;
        let p: Plan = serde_json::from_str(old).unwrap();
        assert_eq!(p.settings.proxy_reduction, None);
        assert_eq!(p.settings.budget_exponent, crate::budget::paper_exponent());
        assert_eq!((p.settings.weights().lambda, p.settings.weights().delta), (2.0, 3.0));
        // Written back, the settings sit flat beside the scene's identity, as before.
        let v: serde_json::Value = serde_json::from_str(&p.json()).unwrap();
        assert_eq!(v["reduction"], 0.9);
        assert_eq!(v["scene_bytes"], 7);
        assert!(v.get("settings").is_none());
    }
}
