//! Refinement passes (ALGORITHM.md section 8; Bethe, Jendersie, Grosch 2020, section 4, "iterative
//! refinement"): a pass gathers importance on the latest reduced generation (it is the proxy now), maps it
//! through that generation's collapse histories to the originals, and reduces from the originals again,
//! with the parameters of the reduction it refines. Each pass is a new generation; earlier ones stay.
//!
//! A pass is two generations (the importance gathered on the latest reduction, then the new reduction),
//! so a pass cut short resumes at the half it had not finished: importance already gathered on the
//! generation with the same options is not gathered again.

use serde::Serialize;

use super::params::{self, ReduceParams, StageParams};
use super::predecimate::Target;
use super::reduce::{self, Mode};
use crate::error::{Error, Hint, Result};
use crate::importance::GatherOptions;
use crate::store::{Generation, Store};

/// Options of [`run`].
#[derive(Clone, Debug)]
pub struct Options {
    pub passes: u32,
    pub gather: GatherOptions,
    pub memory_limit: u64,
    pub quiet: bool,
}

/// One pass: the importance gathered (none when it was already there) and the reduction.
#[derive(Clone, Debug, Serialize)]
pub struct Pass {
    pub importance: Option<super::importance::Report>,
    pub reduce: reduce::Report,
}

/// The reduction parameters of a `reduce` or `refine` generation.
pub fn reduce_params(g: &Generation) -> Result<ReduceParams> {
    if g.stage != "reduce" && g.stage != "refine" {
        return Err(Error::state(format!(
            "generation {} was made by '{}', not by a reduction",
            g.id, g.stage
        ))
        .with_hint(Hint::Reduce));
    }
    StageParams::reduction(g)
}

/// The reduction options that repeat `p` from the importance of generation `source`.
pub fn options_like(p: &ReduceParams, source: u32, memory_limit: u64, quiet: bool) -> reduce::Options {
    reduce::Options {
        target: Target::SceneVertices(p.target),
        mode: p.mode,
        weights: p.weights,
        source: Some(source),
        vertex_threshold: p.vertex_threshold,
        min_vertices: p.min_vertices,
        cull_invisible: p.cull_invisible,
        memory_limit,
        quiet,
        stage: "refine".into(),
        allow_untraced: false,
        known_floors: p.known_floors.clone().unwrap_or_default(),
        // A scene without emitters records none either way.
        reduce_emitters: p.kept_whole.is_none(),
    }
}

/// One refinement pass on the latest reduction of `store` (the latest complete generation, or the one an
/// `importance` generation on top of it was gathered on). Importance already gathered on it with these
/// options is used, not gathered again.
pub fn pass(store: &mut Store, opts: &Options) -> Result<Pass> {
    opts.gather.check()?;
    let latest = super::importance::geometry_of(store, None)?.clone();
    let p = reduce_params(&latest)?;
    if p.mode == Mode::Geometric {
        return Err(Error::state(format!(
            "generation {} was reduced in geometric mode, which uses no importance: nothing to refine",
            latest.id
        )));
    }
    let wanted = StageParams::Importance(opts.gather.keyed());
    let (source, imp) = match params::find(store, Some(latest.id), &wanted, params::same_key) {
        Some(id) => (id, None),
        None => {
            super::importance::check_memory(store, Some(latest.id), opts.memory_limit)?;
            let r = super::importance::run(store, Some(latest.id), &opts.gather, opts.memory_limit)?;
            (r.generation, Some(r))
        }
    };
    let reduce = reduce::run(store, &options_like(&p, source, opts.memory_limit, opts.quiet))?;
    Ok(Pass {
        importance: imp,
        reduce,
    })
}

/// `passes` refinement passes, one after the other.
pub fn run(store: &mut Store, opts: &Options) -> Result<Vec<Pass>> {
    (0..opts.passes).map(|_| pass(store, opts)).collect()
}
