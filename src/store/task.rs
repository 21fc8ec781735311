//! Many writers on one store: the tasks of one stage, spread over processes and machines, each writing
//! the meshes of its shard (spec: `format/tasks.md`).
//!
//! The manifest stays the one commit point and has one writer at a time. A task never writes it: it reads
//! the manifest (the stage's generation is in progress there, prepared by the one committer), writes its
//! meshes' files under names no other task uses (its own attempt folder, `gNNNN/wTOKEN/`), and then
//! publishes what it finished in a small record, `gNNNN/wTOKEN.task`, written whole and renamed into
//! place: a record is either absent or complete. The committer later folds the records into the
//! manifest, checking every file a record names. This is the scheme of Hadoop's file output committer
//! (task attempts write into private folders; a commit step publishes them), with the manifest in the
//! role of the job's output listing. It needs of the file system only what NFS gives: `rename` atomic
//! within a folder, exclusive names by construction (random attempt tokens, no two writers share a
//! name), and close-to-open consistency (a record is read only after its writer closed and renamed it).
//! No lock is held across machines.

use std::fs;
use std::hash::{BuildHasher, Hasher};

use serde::{Deserialize, Serialize};

use super::container::{ContainerReader, ContainerWriter, FileKind};
use super::{meta, pack, place, safefs, sync_dir, Generation, GenerationWriter, MeshEntry, MeshStatus, Store};
use crate::error::{Error, IoContext, Result};

/// Layout version of a task record.
pub const RECORD_VERSION: u32 = 1;

/// What one task attempt finished of a generation in progress: the entries of its meshes (their files
/// in the attempt's folder, or files the manifest already lists), and the stage's note on each mesh.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskRecord {
    pub version: u32,
    /// The generation in progress the task wrote for, and its stage and parent: a record found in another
    /// generation's folder, or from a generation since replaced, is not folded.
    pub generation: u32,
    pub stage: String,
    pub parent: Option<u32>,
    /// Shard `shard` of `shards` ([`crate::job::tasks::Shard`]).
    pub shard: u32,
    pub shards: u32,
    /// Whether the task finished its shard (records are also written as batches finish).
    pub complete: bool,
    pub entries: Vec<MeshEntry>,
    /// The stage's note on a mesh (JSON), for what its parameters record of it.
    pub notes: Vec<(u32, String)>,
}

/// A fresh attempt name: `w` and 16 lowercase hexadecimal digits. The digits come from the standard
/// library's randomly keyed hasher over the host, process and time, so two attempts (on any machines)
/// share a name with probability 2^-64.
pub fn new_attempt() -> String {
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u32(std::process::id());
    if let Ok(host) = fs::read_to_string("/proc/sys/kernel/hostname") {
        h.write(host.as_bytes());
    }
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    h.write_u128(now);
    format!("w{:016x}", h.finish())
}

/// Whether `name` is an attempt folder's name (`w` and 16 lowercase hexadecimal digits).
pub fn is_attempt_name(name: &str) -> bool {
    name.strip_prefix('w')
        .is_some_and(|d| d.len() == 16 && d.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)))
}

/// Whether `name` is a task record's name, or the temporary name it is written under.
pub fn is_record_name(name: &str) -> bool {
    let base = name.strip_suffix(".task.tmp").or_else(|| name.strip_suffix(".task"));
    base.is_some_and(is_attempt_name)
}

/// A record the committer could not fold, and why (it is left in place, and goes with its generation).
#[derive(Clone, Debug)]
pub struct Refused {
    pub record: String,
    pub reason: String,
}

impl Store {
    /// The generation in progress of `stage` from `parent` that `same` accepts, if the manifest has one.
    pub fn in_progress(
        &self,
        stage: &str,
        parent: Option<u32>,
        same: impl Fn(&Generation) -> bool,
    ) -> Option<&Generation> {
        self.manifest
            .generations
            .iter()
            .find(|g| g.stage == stage && g.parent == parent && g.in_progress() && same(g))
    }

    /// A writer of one task attempt for generation `g` (in progress): its files go into a new attempt
    /// folder, `gNNNN/wTOKEN/`. Needs no lock: no other writer uses the folder's names.
    pub fn attempt_writer(&self, g: &Generation) -> Result<GenerationWriter> {
        let gen_rel = format!("g{:04}", g.id);
        let gen_dir = self.dir.join(&gen_rel);
        // A generation prepared with no files yet may have had its empty folder removed by a writer.
        match fs::create_dir(&gen_dir) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(Error::io(&gen_dir, e)),
        }
        safefs::expect_dir(&gen_dir)?;
        let attempt = new_attempt();
        let rel = format!("{gen_rel}/{attempt}");
        let dir = self.dir.join(&rel);
        // A name of our own: it never exists before (2^-64), and an existing one is never written into.
        fs::create_dir(&dir).at(&dir)?;
        let mut generation = g.clone();
        generation.meshes.retain(|m| m.status != MeshStatus::Pending);
        Ok(GenerationWriter {
            packs: pack::Packer::new(&dir, &rel, []),
            generation,
            rel,
            dir,
            commits: 0,
            at: Default::default(),
            attempt: Some(attempt),
        })
    }

    /// Publish `record` of the attempt `gw` ([`Self::attempt_writer`]): make `new_files` (the files it
    /// lists for the first time) and the attempt folder durable, write the record under a temporary name,
    /// fsync it, and rename it into place (replacing the attempt's earlier record).
    pub fn write_record(&self, gw: &GenerationWriter, record: &TaskRecord, new_files: &[String]) -> Result<()> {
        let Some(attempt) = &gw.attempt else {
            return Err(Error::internal("a task record is written only by a task attempt"));
        };
        self.sync_files(new_files, &gw.dir)?;
        let gen_dir = self.dir.join(format!("g{:04}", gw.generation.id));
        let tmp = gen_dir.join(format!("{attempt}.task.tmp"));
        let w = ContainerWriter::create(&tmp, FileKind::TaskRecord)?;
        w.finish_synced(&meta::encode(record))?;
        let dst = gen_dir.join(format!("{attempt}.task"));
        fs::rename(&tmp, &dst).at(&dst)?;
        sync_dir(&gen_dir)
    }

    /// The task records of generation `g` that may be folded into it, in name order, and those refused:
    /// unreadable, or for another generation, or naming a file that is neither listed by the manifest nor
    /// a whole file of the record's own attempt.
    pub fn task_records(&self, g: &Generation) -> Result<(Vec<TaskRecord>, Vec<Refused>)> {
        let gen_rel = format!("g{:04}", g.id);
        let gen_dir = self.dir.join(&gen_rel);
        let mut names: Vec<String> = match fs::read_dir(&gen_dir) {
            Ok(rd) => rd
                .filter_map(|e| e.ok()?.file_name().into_string().ok())
                .filter(|n| n.ends_with(".task") && is_record_name(n))
                .collect(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => return Err(Error::io(&gen_dir, e)),
        };
        names.sort_unstable();
        let listed = self.manifest.listed_files();
        let (mut ok, mut refused) = (Vec::new(), Vec::new());
        for name in names {
            let path = gen_dir.join(&name);
            let attempt = name.trim_end_matches(".task");
            let checked = ContainerReader::open(&path, FileKind::TaskRecord)
                .and_then(|r| meta::decode::<TaskRecord>(&path, r.meta()))
                .and_then(|rec| {
                    self.check_record(g, &rec, &format!("{gen_rel}/{attempt}/"), &listed)
                        .map_err(|why| Error::corrupt(&path, why))?;
                    Ok(rec)
                });
            match checked {
                Ok(rec) => ok.push(rec),
                Err(e) => refused.push(Refused {
                    record: format!("{gen_rel}/{name}"),
                    reason: e.to_string(),
                }),
            }
        }
        Ok((ok, refused))
    }

    /// Check a record against generation `g` before folding it: `own` is the prefix of its attempt's
    /// files, `listed` what the manifest lists.
    fn check_record(
        &self,
        g: &Generation,
        rec: &TaskRecord,
        own: &str,
        listed: &std::collections::HashSet<String>,
    ) -> std::result::Result<(), String> {
        if rec.version != RECORD_VERSION {
            return Err(format!(
                "record version {} (this meshlight reads {RECORD_VERSION})",
                rec.version
            ));
        }
        if rec.generation != g.id || rec.stage != g.stage || rec.parent != g.parent {
            return Err(format!(
                "written for generation {} ({}), not for generation {} ({})",
                rec.generation, rec.stage, g.id, g.stage
            ));
        }
        for e in &rec.entries {
            if e.mesh as usize >= self.scene.meshes.len() || e.status == MeshStatus::Pending {
                return Err(format!("mesh {} is not a finished mesh of the scene", e.mesh));
            }
            for f in e.files() {
                let Some((file, member)) = pack::parse(f) else {
                    return Err(format!("'{f}' is not a file or a pack member's name"));
                };
                if listed.contains(file) {
                    continue;
                }
                let rest = file.strip_prefix(own).unwrap_or("");
                if rest.contains('/') || !place::is_generation_file(rest) {
                    return Err(format!("'{f}' is neither listed nor a file of this attempt"));
                }
                let p = self.dir.join(file);
                let len = match safefs::kind(&p) {
                    Ok(Some(t)) if t.is_file() => fs::metadata(&p).map_err(|e| format!("{f}: {e}"))?.len(),
                    _ => return Err(format!("'{f}' is missing")),
                };
                let short = match member {
                    Some(m) => m.offset.checked_add(m.len).is_none_or(|end| end > len),
                    None => Some(f) == e.geometry.as_ref() && len != e.file_bytes,
                };
                if short {
                    return Err(format!("'{f}' is shorter than the record says"));
                }
            }
        }
        Ok(())
    }
}
