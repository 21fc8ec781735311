//! Resuming a stage at mesh granularity: a stage over many meshes (pre-decimation, reduction) commits
//! the meshes it has finished as it goes, in batches, as a generation in progress (the others
//! [`MeshStatus::Pending`](crate::store::MeshStatus::Pending)). A stage run again with the same key finds
//! it ([`crate::store::Store::resume_generation`]) and redoes only the pending meshes; what a killed
//! worker had written but not committed is unlisted, and the next writer removes it.
//!
//! A batch is a sixteenth of the stage's meshes, so a stage makes at most sixteen progress commits (each
//! a manifest write and the fsync of the batch's files) and a resumed one redoes at most a sixteenth of
//! the work beside the meshes in flight at the kill.
//!
//! A task of many ([`super::tasks`]) commits nothing: its batches replace its task record instead, which
//! lists every mesh the attempt has finished, and the last one says it finished its shard.

use std::sync::Mutex;

use super::pass::Mark;
use crate::error::Result;
use crate::store::{GenerationWriter, MeshEntry, Store};

/// Progress commits of a stage: at most this many.
const BATCHES: usize = 16;

/// The parameters a progress commit records, from the meshes marked so far (in mesh order).
type Record<'a> = Box<dyn Fn(&[(u32, Mark)]) -> String + Sync + 'a>;

/// The batches of one generation being written.
pub(crate) struct Batches<'a> {
    store: &'a Store,
    gw: &'a GenerationWriter,
    /// The stage's name, for the test boundary `STAGE-batch` ([`super::checkpoint`]).
    stage: &'a str,
    per_batch: usize,
    /// The parameters to record with the meshes marked so far (a proxy's exact meshes and floors).
    params: Record<'a>,
    /// A task attempt's batches: its record, not the manifest.
    task: Option<super::tasks::Shard>,
    state: Mutex<State>,
}

struct State {
    done: Vec<MeshEntry>,
    marked: Vec<(u32, Mark)>,
    /// Files of this generation listed by no commit yet.
    unsynced: Vec<String>,
    since: usize,
    commits: u64,
    /// What this task attempt finished (in a task's batches).
    mine: Vec<MeshEntry>,
    mine_files: Vec<String>,
}

impl<'a> Batches<'a> {
    /// Batches for the meshes still to do in `gw` (whose entries are the meshes done before), with
    /// `marked` the meshes marked before.
    pub fn new(
        store: &'a Store,
        gw: &'a GenerationWriter,
        stage: &'a str,
        marked: Vec<(u32, Mark)>,
        params: impl Fn(&[(u32, Mark)]) -> String + Sync + 'a,
    ) -> Batches<'a> {
        let work = store.scene().meshes.len().saturating_sub(gw.generation().meshes.len());
        Batches {
            store,
            gw,
            stage,
            per_batch: work.div_ceil(BATCHES).max(1),
            params: Box::new(params),
            task: None,
            state: Mutex::new(State {
                done: gw.generation().meshes.clone(),
                marked,
                unsynced: Vec::new(),
                since: 0,
                commits: 0,
                mine: Vec::new(),
                mine_files: Vec::new(),
            }),
        }
    }

    /// Batches of shard `shard`, whose attempt `gw` ([`Store::attempt_writer`]) has `work` meshes to do:
    /// each batch replaces the attempt's task record.
    pub fn for_task(
        store: &'a Store,
        gw: &'a GenerationWriter,
        stage: &'a str,
        shard: super::tasks::Shard,
        work: usize,
    ) -> Batches<'a> {
        let mut b = Batches::new(store, gw, stage, Vec::new(), |_| String::new());
        b.per_batch = work.div_ceil(BATCHES).max(1);
        b.task = Some(shard);
        b
    }

    /// Write the task's record with everything it finished; `complete` when its shard is done.
    pub fn write_record(&self, complete: bool) -> Result<()> {
        let mut s = self.state.lock().unwrap_or_else(|p| p.into_inner());
        self.record(&mut s, complete)
    }

    fn record(&self, s: &mut State, complete: bool) -> Result<()> {
        let Some(shard) = self.task else {
            return Ok(());
        };
        if s.mine.is_empty() {
            // Nothing finished (its meshes were done by earlier attempts): nothing to publish.
            return Ok(());
        }
        let g = self.gw.generation();
        s.mine.sort_unstable_by_key(|e| e.mesh);
        // A task's batches start with no marks: every mark is of a mesh this attempt finished.
        let notes = s
            .marked
            .iter()
            .map(|(m, mark)| (*m, serde_json::to_string(mark).unwrap_or_default()))
            .collect();
        let record = crate::store::task::TaskRecord {
            version: crate::store::task::RECORD_VERSION,
            generation: g.id,
            stage: g.stage.clone(),
            parent: g.parent,
            shard: shard.index,
            shards: shard.count,
            complete,
            entries: s.mine.clone(),
            notes,
        };
        self.store.write_record(self.gw, &record, &s.mine_files)?;
        s.mine_files.clear();
        Ok(())
    }

    /// Record a finished mesh (with what the parameters list of it, if anything), and commit the batch
    /// when it is full. The last, partial batch is left to the stage's own commit.
    pub fn finished(&self, entry: &MeshEntry, mark: Option<Mark>) -> Result<()> {
        let mut s = self.state.lock().unwrap_or_else(|p| p.into_inner());
        let own = format!("g{:04}/", self.gw.id());
        s.unsynced
            .extend(entry.files().filter(|f| f.starts_with(&own)).cloned());
        s.done.push(entry.clone());
        if let Some(m) = mark {
            s.marked.push((entry.mesh, m));
        }
        s.since += 1;
        if self.task.is_some() {
            s.mine.push(entry.clone());
            let own = format!("{}/", self.gw.rel());
            let files: Vec<String> = entry.files().filter(|f| f.starts_with(&own)).cloned().collect();
            s.mine_files.extend(files);
        }
        if s.since < self.per_batch {
            return Ok(());
        }
        if self.task.is_some() {
            s.since = 0;
            s.commits += 1;
            self.record(&mut s, false)?;
            super::checkpoint(&format!("{}-batch", self.stage));
            return Ok(());
        }
        s.marked.sort_unstable_by_key(|m| m.0);
        let params = (self.params)(&s.marked);
        self.store
            .commit_progress(self.gw, params, &s.done, &s.unsynced, s.commits)?;
        s.unsynced.clear();
        s.since = 0;
        s.commits += 1;
        super::checkpoint(&format!("{}-batch", self.stage));
        Ok(())
    }

    /// Progress commits made.
    pub fn commits(&self) -> u64 {
        self.state.lock().unwrap_or_else(|p| p.into_inner()).commits
    }
}

/// The entries of `gw` by mesh, for a scene of `meshes` meshes: the meshes a resumed stage finds done.
pub(crate) fn committed_before(gw: &GenerationWriter, meshes: usize) -> Vec<Option<MeshEntry>> {
    let mut before = vec![None; meshes];
    for e in &gw.generation().meshes {
        if let Some(b) = before.get_mut(e.mesh as usize) {
            *b = Some(e.clone());
        }
    }
    before
}
