//! A resumable export: the streamed file of an export run by a job (the GLB, the `.bin` of a `.gltf`, the
//! OBJ, the PLY) commits its progress as it goes, so a job killed in the middle of its export writes only
//! the meshes it had not committed when it runs again, and the same bytes as an uninterrupted export.
//!
//! The file is written under `.NAME.partial` beside the output (where the final rename stays within one
//! directory) and is left there by an interruption. Every sixteenth of the exporter's steps (a mesh
//! instance, or a PLY pass over one), the file is flushed and synced, and then a record in the job's
//! folder (`export.progress.json`) says how many steps and bytes it holds, with the exporter's state after
//! them. Bytes past the record are the unsynced tail of a killed run: the next run cuts them off and goes
//! on from the record. The record's key names the store, the generation (its geometry files) and the
//! output; an export with another key starts the file again. A `.NAME.partial` that no record of the job
//! names is not ours, and is never touched: the export is refused instead.

use std::fs::{File, OpenOptions};
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, IoContext, Result};
use crate::store::{Generation, Store};

/// File name of the progress record in the job's folder.
pub const RECORD: &str = "export.progress.json";

/// Progress commits of an export: at most this many.
const COMMITS: u64 = 16;

/// Where an export keeps its progress, and the key its partial file belongs to.
#[derive(Clone, Debug)]
pub struct Resume {
    record: PathBuf,
    key: String,
}

impl Resume {
    /// The progress of exporting `generation` of `store` to `out`, recorded in the folder `dir`.
    pub fn new(
        dir: &Path,
        store: &Store,
        generation: &Generation,
        out: &Path,
        quantize: bool,
        compress: super::Compression,
    ) -> Resume {
        // FNV-1a over what decides the bytes: the geometry files (never modified once written) and sizes.
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for e in &generation.meshes {
            let name = e.geometry.as_deref().unwrap_or("-");
            for b in name.bytes().chain(e.file_bytes.to_le_bytes()) {
                h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
            }
        }
        Resume {
            record: dir.join(RECORD),
            key: format!(
                "meshlight {} store {} generation {} ({h:016x}) to {}{}{}",
                env!("CARGO_PKG_VERSION"),
                store.dir().display(),
                generation.id,
                out.display(),
                // Another layout of the same output is another file.
                if quantize { " quantized" } else { "" },
                if compress == super::Compression::Meshopt {
                    " meshopt"
                } else {
                    ""
                }
            ),
        }
    }
}

/// How far a partial file goes: steps written, bytes they take, and the exporter's state after them.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    pub units: u64,
    pub bytes: u64,
    pub state: serde_json::Value,
}

#[derive(Serialize, Deserialize)]
struct Record {
    key: String,
    file: PathBuf,
    units_total: u64,
    checkpoint: Checkpoint,
}

/// The partial file of one resumable export.
#[derive(Debug)]
pub(crate) struct Partial {
    record: PathBuf,
    key: String,
    tmp: PathBuf,
    units_total: u64,
    every: u64,
    last: u64,
    /// Where this run starts.
    pub start: Checkpoint,
}

/// The partial file's name for `dst`.
pub fn partial_name(dst: &Path) -> PathBuf {
    let name = dst
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    dst.with_file_name(format!(".{name}.partial"))
}

fn read_record(path: &Path) -> Option<Record> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

impl Partial {
    /// Open the partial file of `dst` for an export of `units` steps: go on after the record's checkpoint
    /// when it is of this key, or start it anew.
    pub fn open(r: &Resume, dst: &Path, units: u64) -> Result<(Partial, File)> {
        let tmp = partial_name(dst);
        let record = read_record(&r.record);
        let named = record.as_ref().is_some_and(|x| x.file == tmp);
        let regular = std::fs::symlink_metadata(&tmp).ok().map(|m| (m.is_file(), m.len()));
        let mut partial = Partial {
            record: r.record.clone(),
            key: r.key.clone(),
            tmp: tmp.clone(),
            units_total: units,
            every: units.div_ceil(COMMITS).max(1),
            last: 0,
            start: Checkpoint::default(),
        };
        if let (Some(x), Some((true, len))) = (&record, regular) {
            let c = &x.checkpoint;
            if named && x.key == r.key && x.units_total == units && c.units > 0 && c.units < units && len >= c.bytes {
                let mut f = OpenOptions::new().write(true).open(&tmp).at(&tmp)?;
                // What is past the checkpoint was never synced: cut it off and go on from there.
                f.set_len(c.bytes).at(&tmp)?;
                f.seek(SeekFrom::End(0)).at(&tmp)?;
                partial.start = c.clone();
                partial.last = c.units;
                return Ok((partial, f));
            }
        }
        if regular.is_some() {
            if !named {
                return Err(Error::usage(format!(
                    "{}: exists and is not an export of this job in progress; move it away",
                    tmp.display()
                )));
            }
            std::fs::remove_file(&tmp).at(&tmp)?;
        }
        // The record names the partial file before the file exists, so that a run killed before its first
        // commit leaves a file the next run knows as its own (and starts again) rather than refuses.
        partial.write_record(Checkpoint::default())?;
        let f = OpenOptions::new().write(true).create_new(true).open(&tmp).at(&tmp)?;
        crate::job::checkpoint("export-partial");
        Ok((partial, f))
    }

    /// Step `units` is in the writer: commit the progress when a sixteenth of the steps has passed since
    /// the last commit (never at the last step, which the final rename commits).
    pub fn done(&mut self, w: &mut std::io::BufWriter<File>, units: u64, state: serde_json::Value) -> Result<()> {
        if units - self.last < self.every || units >= self.units_total {
            return Ok(());
        }
        w.flush().at(&self.tmp)?;
        let f = w.get_ref();
        f.sync_data().at(&self.tmp)?;
        let bytes = f.metadata().at(&self.tmp)?.len();
        self.write_record(Checkpoint { units, bytes, state })?;
        self.last = units;
        crate::job::checkpoint("export-batch");
        Ok(())
    }

    /// Record that the partial file holds `checkpoint` (nothing yet, at its creation).
    fn write_record(&self, checkpoint: Checkpoint) -> Result<()> {
        let record = Record {
            key: self.key.clone(),
            file: self.tmp.clone(),
            units_total: self.units_total,
            checkpoint,
        };
        let text = serde_json::to_vec_pretty(&record).map_err(|e| Error::internal(e.to_string()))?;
        super::write_atomic(&self.record, &text)
    }

    /// Flush, sync, rename the file into place, and drop the record.
    pub fn commit(self, w: std::io::BufWriter<File>, dst: &Path) -> Result<()> {
        let f = w.into_inner().map_err(|e| Error::io(&self.tmp, e.into_error()))?;
        f.sync_all().at(&self.tmp)?;
        std::fs::rename(&self.tmp, dst).at(dst)?;
        remove_record(&self.record)
    }
}

fn remove_record(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::io(path, e)),
        _ => Ok(()),
    }
}

/// Remove what an abandoned resumable export left for the job whose folder is `dir`: the partial file its
/// record names (only that one) and the record. Returns the bytes freed.
pub fn discard(dir: &Path) -> Result<u64> {
    let path = dir.join(RECORD);
    let Some(r) = read_record(&path) else {
        remove_record(&path)?;
        return Ok(0);
    };
    let mut freed = 0;
    // Only a partial file of ours by its name: a record is data, and data never names what to remove.
    let ours = r
        .file
        .file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.starts_with('.') && n.ends_with(".partial"));
    if let Some(m) = std::fs::symlink_metadata(&r.file).ok().filter(|_| ours) {
        if m.is_file() {
            freed = m.len();
            std::fs::remove_file(&r.file).at(&r.file)?;
        }
    }
    remove_record(&path)?;
    Ok(freed)
}
