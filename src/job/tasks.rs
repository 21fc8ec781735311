//! The per-mesh stages of a job as tasks that any engine can run (Slurm, Ray, a Kubernetes indexed
//! job): shard `K` of `N` of a stage does the meshes assigned to it, writing through the many-writers
//! protocol of [`crate::store::task`], and one committer folds what the tasks finished into the manifest.
//!
//! A stage over many meshes runs in three scopes ([`Scope`]): the whole stage in one process (the local
//! job); the committer ([`Scope::Prepare`]), which folds the tasks' records into the stage's generation
//! in progress, does the meshes that need no decimation (kept, dropped, or taken from the round before)
//! and commits, leaving the rest pending for the tasks, or finishes the stage when nothing is left; and
//! one shard ([`Scope::Shard`]), which reads the manifest, writes its meshes into its own attempt folder
//! and records them, and never writes the manifest. Decimation depends on nothing but its input, so a
//! mesh is the same bytes whichever task, attempt or process made it, and the job's output is the same
//! as a local run's.

use std::str::FromStr;

use crate::error::{Error, Result};
use crate::store::task::TaskRecord;
use crate::store::{GenerationWriter, MeshEntry, Store};

/// Shard `index` of `count` (`K/N` on the command line, `K` from 0).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: u32,
    pub count: u32,
}

impl FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Shard, String> {
        let (k, n) = s
            .split_once('/')
            .ok_or_else(|| format!("'{s}' is not K/N (shard K of N, K from 0)"))?;
        let k: u32 = k.trim().parse().map_err(|_| format!("'{k}' is not a shard number"))?;
        let n: u32 = n.trim().parse().map_err(|_| format!("'{n}' is not a shard count"))?;
        if n == 0 || k >= n {
            return Err(format!("shard {k} of {n}: K must be below N, and N at least 1"));
        }
        Ok(Shard { index: k, count: n })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// Where a per-mesh stage runs.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum Scope {
    /// The whole stage, in this process.
    #[default]
    All,
    /// The committer: fold the tasks' records, do the meshes that need no decimation, commit; the stage
    /// is finished when no mesh is left pending.
    Prepare,
    /// One shard's meshes, recorded for the committer.
    Shard(Shard),
}

/// The shard of each mesh: meshes by vertex count, largest first (ties by index), each to the shard with
/// the fewest vertices so far (ties to the lowest): the greedy longest-processing-time rule, within 4/3
/// of the best balance. Every mesh counts at least one vertex, so meshes without geometry spread too.
pub fn assign(vertices: &[u64], shards: u32) -> Vec<u32> {
    let n = shards.max(1) as usize;
    let mut order: Vec<usize> = (0..vertices.len()).collect();
    order.sort_by(|&a, &b| vertices[b].cmp(&vertices[a]).then(a.cmp(&b)));
    let mut load = std::collections::BinaryHeap::new();
    for s in 0..n {
        load.push(std::cmp::Reverse((0u64, s)));
    }
    let mut out = vec![0u32; vertices.len()];
    for i in order {
        let Some(std::cmp::Reverse((l, s))) = load.pop() else {
            break;
        };
        out[i] = s as u32;
        load.push(std::cmp::Reverse((l + vertices[i].max(1), s)));
    }
    out
}

/// Which meshes of `entries` shard `shard` does.
pub fn selected(entries: &[MeshEntry], shard: Shard) -> Vec<bool> {
    let v: Vec<u64> = entries.iter().map(|e| e.vertex_count).collect();
    assign(&v, shard.count).into_iter().map(|s| s == shard.index).collect()
}

/// The error of a shard whose stage has no generation in progress to write into.
pub fn not_prepared(stage: &str) -> Error {
    Error::state(format!(
        "the {stage} stage is not prepared for tasks: run `meshlight task JOB next` first (it commits what \
         the tasks finished and prepares the next stage)"
    ))
}

/// Fold the task records of `gw`'s generation into it (the committer's part of [`Scope::Prepare`]):
/// every record's entry of a mesh `gw` does not have yet is added. Returns the notes of the meshes
/// added, and warns of each record refused (it stays until its generation is finished).
pub fn fold(store: &Store, gw: &mut GenerationWriter, quiet: bool) -> Result<Vec<(u32, String)>> {
    let (records, refused) = store.task_records(gw.generation())?;
    for r in &refused {
        if !quiet {
            eprintln!("meshlight: warning: task record {} not folded: {}", r.record, r.reason);
        }
    }
    let mut have: std::collections::HashSet<u32> = gw.generation().meshes.iter().map(|m| m.mesh).collect();
    let mut notes = Vec::new();
    for TaskRecord { entries, notes: n, .. } in records {
        for e in entries {
            if have.insert(e.mesh) {
                if let Some((_, note)) = n.iter().find(|(m, _)| *m == e.mesh) {
                    notes.push((e.mesh, note.clone()));
                }
                gw.add(e);
            }
        }
    }
    Ok(notes)
}

/// What a per-mesh stage in `scope` takes as done and which meshes it does: the entries of `gw` by mesh,
/// with those earlier attempts `recorded` (a retried task takes them as done), and for a shard the
/// meshes of `entries` assigned to it (empty otherwise).
pub(super) fn scoped(
    gw: &GenerationWriter,
    entries: &[MeshEntry],
    recorded: Vec<MeshEntry>,
    scope: &Scope,
) -> (Vec<Option<MeshEntry>>, Vec<bool>) {
    let mut before = super::batch::committed_before(gw, entries.len());
    for e in recorded {
        if let Some(b) = before.get_mut(e.mesh as usize) {
            b.get_or_insert(e);
        }
    }
    let shard = match scope {
        Scope::Shard(k) => selected(entries, *k),
        _ => Vec::new(),
    };
    (before, shard)
}

/// The vertices a stage in `scope` goes through (its progress bar's total): a shard's, or all.
pub(super) fn scoped_vertices(entries: &[MeshEntry], shard: &[bool], scope: &Scope) -> u64 {
    let mine = |i: usize| !matches!(scope, Scope::Shard(_)) || shard.get(i).copied().unwrap_or(false);
    entries
        .iter()
        .enumerate()
        .filter(|(i, _)| mine(*i))
        .map(|(_, e)| e.vertex_count)
        .sum()
}

/// The meshes shard `shard` has to do: its own, less those done `before`.
pub(super) fn shard_work(shard: &[bool], before: &[Option<MeshEntry>]) -> usize {
    shard.iter().zip(before).filter(|(s, b)| **s && b.is_none()).count()
}

/// The meshes an earlier attempt of any shard recorded for the generation in progress `g`, by mesh: a
/// retried task takes them as done.
pub fn recorded(store: &Store, g: &crate::store::Generation) -> Result<Vec<MeshEntry>> {
    let (records, _) = store.task_records(g)?;
    let mut out: Vec<MeshEntry> = Vec::new();
    let mut have = std::collections::HashSet::new();
    for r in records {
        for e in r.entries {
            if have.insert(e.mesh) {
                out.push(e);
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_as_k_of_n_from_zero() {
        assert_eq!("3/8".parse::<Shard>(), Ok(Shard { index: 3, count: 8 }));
        for bad in ["8/8", "1/0", "x/2", "2", "-1/3", ""] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }

    #[test]
    fn meshes_go_largest_first_to_the_least_loaded_shard() {
        // 10, 7, 5, 4, 3, 1 over two shards: 10 -> 0, 7 -> 1, 5 -> 1 (7 < 10), 4 -> 0 (10 < 12),
        // 3 -> 1 (12 < 14), 1 -> 0 (14 < 15): 15 each.
        let v = [3, 10, 1, 7, 5, 4];
        let a = assign(&v, 2);
        let load = |s: u32| -> u64 { v.iter().zip(&a).filter(|(_, &x)| x == s).map(|(w, _)| *w).sum() };
        assert_eq!(a, vec![1, 0, 0, 1, 1, 0]);
        assert_eq!((load(0), load(1)), (15, 15));
        // Deterministic, one shard takes everything, and more shards than meshes leave some empty.
        assert_eq!(assign(&v, 2), a);
        assert!(assign(&v, 1).iter().all(|&s| s == 0));
        let many = assign(&v, 9);
        let mut used: Vec<u32> = many.clone();
        used.sort_unstable();
        used.dedup();
        assert_eq!(used.len(), 6);
    }
}
