//! `meshlight gc JOB`: a job keeps the results of every set of options it ran with, so that going back
//! to one finds its work done ([`super::run`]); gc removes the generations its last finished run did not
//! use (the `chain` that `done.json` records), with the files only they listed and their pictures.

use std::path::Path;

use serde::Serialize;

use super::params::StageParams;
use super::run::{take_job_lock, Done};
use crate::error::{Error, IoContext, Result};
use crate::store::Store;

/// What [`gc`] did.
#[derive(Clone, Debug, Serialize)]
pub struct GcReport {
    /// The generations kept: those the last export was made through.
    pub kept: Vec<u32>,
    /// The generations removed, with the files only they listed.
    pub removed: Vec<u32>,
    pub bytes_freed: u64,
}

impl GcReport {
    /// The report as one line.
    pub fn text(&self) -> String {
        format!(
            "kept generations {:?}, removed {:?}, freed {}\n",
            self.kept,
            self.removed,
            crate::util::human_bytes(self.bytes_freed)
        )
    }
}

/// Remove from the job at `job` every generation the last finished run did not use (results of other
/// options, kept so that going back to them finds them done), and their files and pictures.
pub fn gc(job: &Path) -> Result<GcReport> {
    let plan_path = job.join("plan.json");
    if !plan_path.is_file() {
        return Err(Error::usage(format!(
            "{}: not a meshlight job (it has no plan.json)",
            job.display()
        )));
    }
    let _lock = take_job_lock(job)?;
    let done = Done::read(job).ok_or_else(|| {
        Error::state(format!(
            "{}: the job has not finished a run, so nothing tells which results to keep; run it first",
            job.display()
        ))
    })?;
    let mut store = Store::open_for_write(&job.join("store"))?;
    // A `done.json` from before chains were recorded: the chain is found from the exported generation.
    let kept = match done.chain.is_empty() {
        true => chain(&store, done.generation),
        false => done.chain.clone(),
    };
    let removed: Vec<u32> = store
        .manifest()
        .generations
        .iter()
        .map(|g| g.id)
        .filter(|id| !kept.contains(id))
        .collect();
    // An export interrupted and not resumed since (the last run finished another one) left its partial file.
    let bytes_freed = store.retain_generations(&kept)? + crate::export::resume::discard(job)?;
    let pictures = job.join("pictures");
    for id in &removed {
        let mask = super::importance::mask_path(&pictures, *id);
        if mask.is_file() {
            std::fs::remove_file(&mask).at(&mask)?;
        }
    }
    Ok(GcReport {
        kept,
        removed,
        bytes_freed,
    })
}

/// The generations `g` was made through, oldest first: its parents, and the importance each reduction
/// was driven by with that importance's own chain.
pub(super) fn chain(store: &Store, g: u32) -> Vec<u32> {
    let mut out = Vec::new();
    let mut todo = vec![g];
    while let Some(id) = todo.pop() {
        if out.contains(&id) {
            continue;
        }
        let Ok(gen) = store.generation(Some(id)) else {
            continue;
        };
        out.push(id);
        todo.extend(gen.parent);
        if let Ok(p) = StageParams::reduction(gen) {
            todo.extend(p.source);
        }
    }
    out.sort_unstable();
    out
}
