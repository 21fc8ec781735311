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

/// Write the task record file `path` (`gNNNN/wTOKEN.task`) whole: under the temporary name
/// `wTOKEN.task.tmp` beside it, fsynced, then renamed into place and the folder fsynced, so that a
/// reader finds the old record, the new one, or none, never part of one.
pub fn write_record_file(path: &std::path::Path, record: &TaskRecord) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    let w = ContainerWriter::create(&tmp, FileKind::TaskRecord)?;
    w.finish_synced(&meta::encode(record))?;
    fs::rename(&tmp, path).at(path)?;
    sync_dir(path.parent().unwrap_or(std::path::Path::new(".")))
}

/// Read and check a task record file (container kind 9, its metadata the record).
pub fn read_record_file(path: &std::path::Path) -> Result<TaskRecord> {
    let r = ContainerReader::open(path, FileKind::TaskRecord)?;
    meta::decode::<TaskRecord>(path, r.meta())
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
        // A generation prepared with no files yet may have had its empty folder removed by a writer.
        self.generation_dir(&gen_rel)?;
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
        write_record_file(&gen_dir.join(format!("{attempt}.task")), record)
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
            let checked = read_record_file(&path).and_then(|rec| {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Mesh, Scene};
    use std::path::Path;

    /// A store of two one-triangle meshes and a pre-decimation in progress (both meshes pending).
    fn store_in_progress(dir: &Path) -> u32 {
        let scene = Scene {
            meshes: vec![Mesh { name: "a".into() }, Mesh { name: "b".into() }],
            ..Default::default()
        };
        let mut s = Store::create(dir, scene, false).unwrap();
        let mut g = s.begin_generation("import", None, "{}").unwrap();
        for i in 0..2 {
            let mut w = g.mesh_writer(i, "m").unwrap();
            w.push_positions(&[[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]).unwrap();
            w.push_triangles(&[[0, 1, 2]]).unwrap();
            g.add_geometry(i, w).unwrap();
        }
        s.commit(g).unwrap();
        let g = s.begin_generation("predecimate", Some(0), "{}").unwrap();
        s.commit_progress(&g, "{}".into(), &[], &[], 0).unwrap();
        g.id()
    }

    /// One attempt of a task that writes mesh `mesh` and records it; returns the attempt's folder name.
    fn attempt(dir: &Path, id: u32, mesh: u32, tweak: impl Fn(&mut TaskRecord)) -> String {
        let s = Store::open(dir).unwrap();
        let g = s.generation(Some(id)).unwrap().clone();
        let gw = s.attempt_writer(&g).unwrap();
        let mut w = gw.mesh_writer(mesh, "m").unwrap();
        w.push_positions(&[[0.0; 3], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]]).unwrap();
        w.push_triangles(&[[0, 1, 2]]).unwrap();
        let (entry, _, _) = gw.finish_geometry(mesh, w, None).unwrap();
        let mut rec = TaskRecord {
            version: RECORD_VERSION,
            generation: id,
            stage: "predecimate".into(),
            parent: Some(0),
            shard: mesh,
            shards: 2,
            complete: true,
            entries: vec![entry.clone()],
            notes: Vec::new(),
        };
        tweak(&mut rec);
        let files: Vec<String> = entry.files().cloned().collect();
        s.write_record(&gw, &rec, &files).unwrap();
        gw.attempt.clone().unwrap()
    }

    fn refused(dir: &Path, id: u32) -> Vec<String> {
        let s = Store::open(dir).unwrap();
        let (_, refused) = s.task_records(s.generation(Some(id)).unwrap()).unwrap();
        refused.into_iter().map(|r| r.reason).collect()
    }

    #[test]
    fn a_record_is_folded_only_whole_for_its_generation_and_naming_its_own_files() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let id = store_in_progress(dir);
        let good = attempt(dir, id, 0, |_| {});
        let s = Store::open(dir).unwrap();
        let (ok, no) = s.task_records(s.generation(Some(id)).unwrap()).unwrap();
        assert_eq!((ok.len(), no.len()), (1, 0));
        assert!(ok[0].entries[0]
            .geometry
            .as_ref()
            .unwrap()
            .starts_with(&format!("g{id:04}/{good}/p")));

        // Truncated, or a byte flipped: the container's checks refuse it.
        let gdir = dir.join(format!("g{id:04}"));
        let bytes = fs::read(gdir.join(format!("{good}.task"))).unwrap();
        fs::write(gdir.join("w00000000000000a1.task"), &bytes[..bytes.len() - 3]).unwrap();
        let mut flipped = bytes.clone();
        flipped[bytes.len() / 2] ^= 0x40;
        fs::write(gdir.join("w00000000000000a2.task"), &flipped).unwrap();
        let why = refused(dir, id);
        assert_eq!(why.len(), 2, "{why:?}");
        fs::remove_file(gdir.join("w00000000000000a1.task")).unwrap();
        fs::remove_file(gdir.join("w00000000000000a2.task")).unwrap();

        // Written for another generation or stage.
        attempt(dir, id, 1, |r| r.generation = id + 1);
        attempt(dir, id, 1, |r| r.stage = "reduce".into());
        // Naming a file outside its attempt: unlisted, another attempt's, or leaving the folder.
        attempt(dir, id, 1, |r| {
            r.entries[0].geometry = Some(format!("g{id:04}/m000001.geom"))
        });
        let other = good.clone();
        attempt(dir, id, 1, move |r| {
            let g = r.entries[0].geometry.clone().unwrap();
            let name = g.rsplit('/').next().unwrap().to_string();
            r.entries[0].geometry = Some(format!("g{id:04}/{other}/{name}"));
        });
        attempt(dir, id, 1, |r| {
            r.entries[0].geometry = Some(format!("g{id:04}/../g0000/m000000.geom"))
        });
        // A file it does not have, or shorter than it says, or a mesh of no scene, or pending.
        attempt(dir, id, 1, |r| {
            let g = r.entries[0].geometry.clone().unwrap();
            let (file, _) = g.split_once('#').unwrap();
            r.entries[0].geometry = Some(format!("{}#0+100000", file));
        });
        attempt(dir, id, 1, |r| r.entries[0].mesh = 9);
        attempt(dir, id, 1, |r| r.entries[0].status = MeshStatus::Pending);
        let why = refused(dir, id);
        assert_eq!(why.len(), 8, "{why:#?}");
        for (says, n) in [
            ("written for generation", 2),
            ("neither listed nor a file of this attempt", 3),
            ("shorter than the record says", 1),
            ("not a finished mesh of the scene", 2),
        ] {
            assert_eq!(why.iter().filter(|w| w.contains(says)).count(), n, "{says}: {why:#?}");
        }
    }

    #[test]
    fn attempts_stay_while_their_generation_is_in_progress_and_only_what_no_one_lists_goes_after() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let id = store_in_progress(dir);
        let folded = attempt(dir, id, 0, |_| {});
        let orphan = attempt(dir, id, 1, |_| {});
        let gdir = dir.join(format!("g{id:04}"));
        // A killed attempt: its record never written.
        fs::remove_file(gdir.join(format!("{orphan}.task"))).unwrap();
        fs::write(gdir.join(&folded).join("notes.txt"), "a user's").unwrap();
        let listing = |d: &Path| {
            let mut v: Vec<String> = fs::read_dir(d)
                .unwrap()
                .map(|e| e.unwrap().file_name().into_string().unwrap())
                .collect();
            v.sort();
            v
        };
        let before = listing(&gdir);
        // A writer opening the store leaves a generation in progress's attempts and records alone.
        drop(Store::open_for_write(dir).unwrap());
        assert_eq!(listing(&gdir), before);

        // The committer folds the record and finishes the generation.
        let mut s = Store::open_for_write(dir).unwrap();
        let mut gw = s.resume_generation("predecimate", Some(0), |_| true).unwrap().unwrap();
        crate::job::tasks::fold(&s, &mut gw, true).unwrap();
        let e0 = gw.generation().meshes.clone();
        assert_eq!(e0.len(), 1);
        let keep = s.generation(Some(0)).unwrap().meshes[1].clone();
        gw.add(keep);
        s.commit(gw).unwrap();
        drop(s);
        drop(Store::open_for_write(dir).unwrap());
        // The record and the orphan attempt went; the folded attempt keeps its listed file and the
        // user's file.
        assert_eq!(listing(&gdir), vec![folded.clone()]);
        let inside = listing(&gdir.join(&folded));
        assert_eq!(inside.len(), 2, "{inside:?}");
        assert!(inside.contains(&"notes.txt".to_string()));
        let s = Store::open(dir).unwrap();
        let g = s.generation(Some(id)).unwrap();
        assert_eq!(g.meshes[0], e0[0]);
        assert!(!g.in_progress());
        drop(s);

        // A link in an attempt folder is an error naming it, and nothing is removed.
        fs::remove_file(gdir.join(&folded).join("notes.txt")).unwrap();
        std::os::unix::fs::symlink("/etc/hostname", gdir.join(&folded).join("m000005.geom")).unwrap();
        let err = Store::open_for_write(dir).err().unwrap().to_string();
        assert!(err.contains("m000005.geom"), "{err}");
    }
}
