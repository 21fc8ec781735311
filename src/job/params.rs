//! The parameters a stage records with the generation it makes, as typed records.
//!
//! A generation's result is a function of its parent and these parameters (every stage is
//! deterministic), so `(stage, parent, params)` is the generation's key: a task is done exactly when the
//! store holds a generation with the key it would make ([`find`]). Generations of other keys are kept
//! until `meshlight gc`, so going back to an earlier option finds its work done.
//!
//! On disk the parameters are a JSON object in the manifest ([`Generation::params`]), beside the stage
//! name; [`StageParams::of`] reads it by the stage, [`StageParams::json`] writes it. The JSON of the
//! `predecimate`, `reduce` and `refine` records is the one earlier versions wrote, so their stores read
//! the same.

use serde::{Deserialize, Serialize};

use super::reduce::Mode;
use crate::error::{Error, Result};
use crate::importance::{GatherOptions, Weights};
use crate::store::{Generation, Store};

/// What the pre-decimation of generation 0 into a proxy was asked for (ALGORITHM.md section 2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PredecimateParams {
    /// The fraction of the vertices removed from every reducible mesh.
    pub reduction: f64,
    pub vertex_threshold: u64,
    /// The meshes whose proxy is exact (every collapse had zero quadric error): an outcome, not part of
    /// the key; the reduction uses them as caps of the budgets.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exact: Option<Vec<u32>>,
    /// `[mesh, vertices]` for the meshes that cannot be reduced below `vertices` (more than the 4 of a
    /// tetrahedron: where the pre-decimation ran out of legal collapses, or the vertices that may never
    /// move, [`crate::decimate::Report::floor`]): an outcome, not part of the key; the reduction's
    /// budgets give such a mesh no fewer, and the others what it cannot give up.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub floors: Option<Vec<[u64; 2]>>,
    /// The meshes kept whole for emitting light ([`super::predecimate::emitters`]); none when no mesh
    /// emits (and in records from before emitters were kept, which reduced them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kept_whole: Option<Vec<u32>>,
}

impl PredecimateParams {
    /// Whether a proxy made with `self` is the one `wanted` asks for (the outcome aside).
    pub fn same_key(&self, wanted: &PredecimateParams) -> bool {
        self.reduction == wanted.reduction
            && self.vertex_threshold == wanted.vertex_threshold
            && self.kept_whole == wanted.kept_whole
    }
}

/// What the reduction was asked for (`reduce`, and each `refine` pass, which repeats it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReduceParams {
    pub mode: Mode,
    pub reduction: f64,
    /// `K`: vertices of the reducible meshes after the reduction.
    pub target: u64,
    /// The `importance` generation that drove it (none in geometric mode).
    pub source: Option<u32>,
    pub weights: Weights,
    pub vertex_threshold: u64,
    pub min_vertices: u64,
    pub cull_invisible: bool,
    /// Geometric mode: the pre-decimation whose floors the budgets honour (with importance, the one the
    /// source's importance was gathered on).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub floors_from: Option<u32>,
    /// With `cull_invisible`: the fraction of the scene's budget importance at or below which a mesh is
    /// culled ([`crate::budget::CULL_BELOW`]); reductions recorded before it culled only exact zeros.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cull_below: Option<f64>,
    /// The emitters kept whole (none when no mesh emits, with `--reduce-emitters`, and in records from
    /// before emitters were kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kept_whole: Option<Vec<u32>>,
    /// `[mesh, vertices]`: the floors the earlier rounds of this reduction found, meshes that no legal
    /// collapse took down to their budget. This round budgets each at that count, so that the others
    /// give up what it could not (the second water-filling round, [`super::reduce`]). Part of the key.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub known_floors: Option<Vec<[u64; 2]>>,
    /// `[mesh, vertices]`: the meshes this round left above their budget, when a further round is to
    /// take what they could not give up from the others (its `known_floors` add these). An outcome, not
    /// part of the key; none on the last round.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rebalance: Option<Vec<[u64; 2]>>,
}

impl ReduceParams {
    /// Whether a reduction made with `self` is the one `wanted` asks for (the outcome aside).
    pub fn same_key(&self, wanted: &ReduceParams) -> bool {
        let key = |p: &ReduceParams| ReduceParams {
            rebalance: None,
            ..p.clone()
        };
        key(self) == key(wanted)
    }
}

/// A generation's parameters, by the stage that made it.
#[derive(Clone, Debug, PartialEq)]
pub enum StageParams {
    /// The import's own record (the source file, or the recipe of a generated scene): not a key, since
    /// a store holds one import.
    Import(serde_json::Value),
    Predecimate(PredecimateParams),
    /// Importance gathered on the parent generation, whose geometry the generation shares.
    Importance(GatherOptions),
    Reduce(ReduceParams),
    Refine(ReduceParams),
}

impl StageParams {
    /// The stage name recorded in the manifest.
    pub fn stage(&self) -> &'static str {
        match self {
            StageParams::Import(_) => "import",
            StageParams::Predecimate(_) => "predecimate",
            StageParams::Importance(_) => "importance",
            StageParams::Reduce(_) => "reduce",
            StageParams::Refine(_) => "refine",
        }
    }

    /// The parameters of `g`, read by its stage.
    pub fn of(g: &Generation) -> Result<StageParams> {
        fn parse<T: serde::de::DeserializeOwned>(g: &Generation) -> Result<T> {
            serde_json::from_str(&g.params).map_err(|e| {
                Error::state(format!(
                    "generation {} ({}): cannot read its parameters: {e}",
                    g.id, g.stage
                ))
            })
        }
        Ok(match g.stage.as_str() {
            "import" => StageParams::Import(parse(g)?),
            "predecimate" => StageParams::Predecimate(parse(g)?),
            "importance" => StageParams::Importance(parse(g)?),
            "reduce" => StageParams::Reduce(parse(g)?),
            "refine" => StageParams::Refine(parse(g)?),
            other => {
                return Err(Error::state(format!(
                    "generation {} was made by a stage this build does not know: '{other}'",
                    g.id
                )))
            }
        })
    }

    /// The parameters as the manifest records them.
    pub fn json(&self) -> String {
        // Plain records of numbers, strings and booleans: serialising them cannot fail. The proxy's record
        // goes through a JSON map (sorted keys) and the reduction's straight from the struct (field
        // order), which is how earlier versions wrote them.
        let text = match self {
            StageParams::Import(v) => Ok(v.to_string()),
            StageParams::Predecimate(p) => serde_json::to_value(p).map(|v| v.to_string()),
            StageParams::Importance(p) => serde_json::to_string(p),
            StageParams::Reduce(p) | StageParams::Refine(p) => serde_json::to_string(p),
        };
        text.unwrap_or_default()
    }

    /// The reduction parameters of a `reduce` or `refine` generation.
    pub fn reduction(g: &Generation) -> Result<ReduceParams> {
        match StageParams::of(g)? {
            StageParams::Reduce(p) | StageParams::Refine(p) => Ok(p),
            _ => Err(Error::state(format!(
                "generation {} was made by '{}', not by a reduction",
                g.id, g.stage
            ))),
        }
    }
}

/// The oldest generation of `store` made by the stage of `wanted` from `parent` whose parameters `same`
/// says are `wanted`'s: the finished result of that task, if there is one. A generation in progress (a
/// stage interrupted while writing it) is not: running the task goes on with it.
pub fn find(
    store: &Store,
    parent: Option<u32>,
    wanted: &StageParams,
    same: impl Fn(&StageParams, &StageParams) -> bool,
) -> Option<u32> {
    store
        .manifest()
        .generations
        .iter()
        .filter(|g| g.stage == wanted.stage() && g.parent == parent && !g.in_progress())
        .find(|g| StageParams::of(g).is_ok_and(|p| same(&p, wanted)))
        .map(|g| g.id)
}

/// Whether two records are the same key: equal, but for a proxy's or a reduction's outcome.
pub fn same_key(a: &StageParams, b: &StageParams) -> bool {
    match (a, b) {
        (StageParams::Predecimate(a), StageParams::Predecimate(b)) => a.same_key(b),
        (StageParams::Reduce(a), StageParams::Reduce(b)) | (StageParams::Refine(a), StageParams::Refine(b)) => {
            a.same_key(b)
        }
        (a, b) => a == b,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn generation(stage: &str, params: &str) -> Generation {
        Generation {
            id: 3,
            stage: stage.into(),
            parent: Some(1),
            params: params.into(),
            meshes: Vec::new(),
        }
    }

    #[test]
    fn records_read_back_as_written_and_keep_the_earlier_json() {
        let p = StageParams::Predecimate(PredecimateParams {
            reduction: 0.9,
            vertex_threshold: 100,
            exact: Some(vec![2, 5]),
            floors: None,
            kept_whole: None,
        });
        assert_eq!(p.json(), r#"{"exact":[2,5],"reduction":0.9,"vertex_threshold":100}"#);
        assert_eq!(StageParams::of(&generation("predecimate", &p.json())).unwrap(), p);
        // A record from before `exact` existed reads, and is the same key as one with it.
        let old = StageParams::of(&generation(
            "predecimate",
            r#"{"reduction":0.9,"vertex_threshold":100}"#,
        ))
        .unwrap();
        assert!(same_key(&old, &p));
        assert_ne!(old, p);
        let g = StageParams::Importance(GatherOptions {
            iterations: crate::importance::Iterations::Fixed(7),
            ..Default::default()
        });
        assert_eq!(StageParams::of(&generation("importance", &g.json())).unwrap(), g);
        assert!(!same_key(
            &g,
            &StageParams::Importance(GatherOptions {
                iterations: crate::importance::Iterations::Fixed(8),
                ..Default::default()
            })
        ));
        // A gathering recorded by an earlier build (no `rules`: its estimates counted one each) is not
        // the one today's options ask for.
        let mut json: serde_json::Value = serde_json::from_str(&g.json()).unwrap();
        assert_eq!(json["rules"], crate::importance::GATHER_RULES);
        json.as_object_mut().unwrap().remove("rules");
        let earlier = StageParams::of(&generation("importance", &json.to_string())).unwrap();
        let StageParams::Importance(o) = &earlier else {
            panic!("{earlier:?}")
        };
        assert_eq!(o.rules, 1);
        assert!(!same_key(&earlier, &g));
        // A fixed count records no stop rule, so its key is what earlier builds wrote; `auto` records
        // this build's, and an automatic gathering of a build before the rule was recorded, which
        // would stop elsewhere today, is not the one today's `auto` asks for.
        assert_eq!(
            g.json(),
            StageParams::Importance(match &g {
                StageParams::Importance(o) => o.keyed(),
                _ => unreachable!(),
            })
            .json()
        );
        assert!(!g.json().contains("auto_rules"), "{}", g.json());
        let auto = GatherOptions {
            iterations: crate::importance::Iterations::Auto,
            ..Default::default()
        }
        .keyed();
        assert_eq!(auto.auto_rules, Some(crate::importance::AUTO_RULES));
        let auto = StageParams::Importance(auto);
        assert_eq!(StageParams::of(&generation("importance", &auto.json())).unwrap(), auto);
        let mut json: serde_json::Value = serde_json::from_str(&auto.json()).unwrap();
        assert_eq!(json["auto_rules"], crate::importance::AUTO_RULES);
        json.as_object_mut().unwrap().remove("auto_rules");
        let earlier = StageParams::of(&generation("importance", &json.to_string())).unwrap();
        assert!(!same_key(&earlier, &auto));
    }

    #[test]
    fn unknown_stages_and_bad_records_are_errors_naming_the_generation() {
        let e = StageParams::of(&generation("sharpen", "{}")).unwrap_err().to_string();
        assert!(e.contains("generation 3") && e.contains("sharpen"), "{e}");
        let e = StageParams::of(&generation("reduce", "{}")).unwrap_err().to_string();
        assert!(e.contains("generation 3") && e.contains("reduce"), "{e}");
        assert!(StageParams::reduction(&generation(
            "importance",
            &StageParams::Importance(Default::default()).json()
        ))
        .is_err());
    }
}
