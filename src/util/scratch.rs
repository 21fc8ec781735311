//! Scratch files and folders: what a command writes under a temporary name before it renames the result
//! into place (an export's `.out.ply.tmpPID`, an import's `.STORE.importing`).
//!
//! Three promises, so that no interruption leaves our litter behind and no cleanup ever touches a file
//! that is not ours:
//! - a [`Guard`] removes its path when dropped (an error unwinds), unless it was [`Guard::disarm`]ed after
//!   the rename that published the result;
//! - on SIGINT, SIGTERM or SIGHUP, [`install_signal_handlers`] removes every live guard's path before the
//!   process exits with `128 + signal`, as shells expect;
//! - a scratch file is created exclusively (`O_CREAT | O_EXCL`: never a user's file, never through a
//!   link) and locked for as long as it is written, so the next run can tell a stale one (its lock is
//!   free and the process its name carries is gone) from one a live process is writing, and
//!   [`remove_stale_files`] removes only the former.

use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use crate::error::{IoContext, Result};

/// Paths of the live guards, for the signal handler. A handful at a time: a list is enough.
static LIVE: Mutex<Vec<(u64, PathBuf, bool)>> = Mutex::new(Vec::new());
static NEXT_ID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// A scratch path that is removed unless disarmed: a file, or a folder of ours (removed whole).
#[must_use = "the scratch path is removed when the guard is dropped"]
pub struct Guard {
    id: u64,
    path: PathBuf,
    dir: bool,
    armed: bool,
}

impl Guard {
    /// Guard a scratch file we created.
    pub fn file(path: &Path) -> Guard {
        Guard::new(path, false)
    }

    /// Guard a scratch folder we created; removing it removes what is inside (never following links).
    pub fn dir(path: &Path) -> Guard {
        Guard::new(path, true)
    }

    fn new(path: &Path, dir: bool) -> Guard {
        let id = NEXT_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        live().push((id, path.to_path_buf(), dir));
        Guard {
            id,
            path: path.to_path_buf(),
            dir,
            armed: true,
        }
    }

    /// The guarded path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The path was renamed into place (or handed on): nothing to remove any more.
    pub fn disarm(mut self) {
        self.armed = false;
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        live().retain(|(id, ..)| *id != self.id);
        if self.armed {
            remove(&self.path, self.dir);
        }
    }
}

fn live() -> std::sync::MutexGuard<'static, Vec<(u64, PathBuf, bool)>> {
    // A panic while the list was held cannot leave it inconsistent (push and retain are whole).
    LIVE.lock().unwrap_or_else(|e| e.into_inner())
}

fn remove(path: &Path, dir: bool) {
    // `remove_dir_all` does not follow symlinks inside the folder; a path that is itself a link (it was
    // swapped behind our back) is unlinked, never followed.
    let is_dir = dir && std::fs::symlink_metadata(path).is_ok_and(|m| m.is_dir());
    let _ = if is_dir {
        std::fs::remove_dir_all(path)
    } else {
        std::fs::remove_file(path)
    };
}

/// The scratch name of a file written for `dst`: a hidden sibling `.NAME.tmpPID`, so that the rename that
/// publishes it stays within one directory (atomic) and nothing goes to the working directory.
pub fn temp_name(dst: &Path) -> PathBuf {
    dst.with_file_name(format!("{}{}", temp_prefix(dst), std::process::id()))
}

fn temp_prefix(dst: &Path) -> String {
    let name = dst
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    format!(".{name}.tmp")
}

/// Create the scratch file for `dst` (see [`temp_name`]), exclusively and locked, first removing stale
/// scratch files of earlier runs for the same `dst`. Returns the guard and the open file.
pub fn create_file(dst: &Path) -> Result<(Guard, File)> {
    remove_stale_files(dst);
    let tmp = temp_name(dst);
    // Our own pid's name can only be left by this process; an earlier guard of ours for the same
    // destination was dropped (and removed it) before this one is made, so a file there is stale.
    if std::fs::symlink_metadata(&tmp).is_ok_and(|m| m.is_file()) {
        let _ = std::fs::remove_file(&tmp);
    }
    let f = OpenOptions::new().write(true).create_new(true).open(&tmp).at(&tmp)?;
    let guard = Guard::file(&tmp);
    // Advisory: held by this open file description until it is closed after the rename.
    let _ = f.try_lock();
    Ok((guard, f))
}

/// Remove the stale scratch files of `dst` (`.NAME.tmpPID` beside it): regular files whose writer is gone,
/// known by a free lock and a pid that no longer runs. Anything else is left alone.
pub fn remove_stale_files(dst: &Path) {
    for path in stale(dst) {
        if !std::fs::symlink_metadata(&path).is_ok_and(|m| m.is_file()) {
            continue;
        }
        let free = OpenOptions::new()
            .read(true)
            .open(&path)
            .is_ok_and(|f| f.try_lock().is_ok());
        if free {
            let _ = std::fs::remove_file(&path);
        }
    }
}

/// Remove the stale scratch folders of `dst` (`.NAME.tmpPID` beside it, made by [`create_dir`]): folders
/// (not links) whose pid no longer runs, with what is inside. Anything else is left alone.
pub fn remove_stale_dirs(dst: &Path) {
    for path in stale(dst) {
        if std::fs::symlink_metadata(&path).is_ok_and(|m| m.is_dir()) {
            let _ = std::fs::remove_dir_all(&path);
        }
    }
}

/// Create the scratch folder for `dst` ([`temp_name`]), exclusively, first removing stale ones of earlier
/// runs ([`remove_stale_dirs`]: a run killed with SIGKILL cannot remove its own). Returns its guard.
pub fn create_dir(dst: &Path) -> Result<Guard> {
    remove_stale_dirs(dst);
    let tmp = temp_name(dst);
    std::fs::create_dir(&tmp).at(&tmp)?;
    Ok(Guard::dir(&tmp))
}

/// The paths `.NAME.tmpPID` beside `dst` whose pid is not this process and no longer runs.
fn stale(dst: &Path) -> Vec<PathBuf> {
    let dir = match dst.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let prefix = temp_prefix(dst);
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Vec::new();
    };
    entries
        .flatten()
        .filter(|e| {
            let name = e.file_name();
            let pid = name.to_str().and_then(|n| n.strip_prefix(prefix.as_str()));
            pid.and_then(|p| p.parse::<u32>().ok())
                .is_some_and(|pid| pid != std::process::id() && !process_alive(pid))
        })
        .map(|e| e.path())
        .collect()
}

/// Whether a process with this id exists (Linux `/proc`; elsewhere assume it does, so nothing is removed).
pub fn process_alive(pid: u32) -> bool {
    if cfg!(target_os = "linux") {
        Path::new("/proc").join(pid.to_string()).exists()
    } else {
        true
    }
}

/// Remove every live guard's path now (the signal handler's work).
pub fn remove_all_live() {
    let list = std::mem::take(&mut *live());
    for (_, path, dir) in list {
        remove(&path, dir);
    }
}

/// On SIGINT, SIGTERM and SIGHUP: remove every live scratch path, then exit with `128 + signal`. Store
/// writes need no more than that: their commit point is the manifest's rename, so an interrupted stage
/// leaves files that the next writer of the store removes. Call once, at the start of the program.
pub fn install_signal_handlers() -> std::io::Result<()> {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM, SIGHUP])?;
    std::thread::Builder::new()
        .name("meshlight-signals".into())
        .spawn(move || {
            if let Some(sig) = signals.forever().next() {
                remove_all_live();
                std::process::exit(128 + sig);
            }
        })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dropped_guard_removes_its_file_and_a_disarmed_one_keeps_it() {
        let d = tempfile::tempdir().unwrap();
        let dst = d.path().join("out.ply");
        let (g, _f) = create_file(&dst).unwrap();
        let tmp = g.path().to_path_buf();
        assert!(tmp.is_file());
        assert_eq!(
            tmp.file_name().unwrap().to_str().unwrap(),
            format!(".out.ply.tmp{}", std::process::id())
        );
        drop(g);
        assert!(!tmp.exists());
        let (g, _f) = create_file(&dst).unwrap();
        std::fs::rename(g.path(), &dst).unwrap();
        g.disarm();
        assert!(dst.is_file());
    }

    #[test]
    fn stale_scratch_files_go_and_nothing_else_does() {
        let d = tempfile::tempdir().unwrap();
        let dst = d.path().join("scene.glb");
        // pid 4194304 is above Linux's pid_max: never a running process.
        let stale = d.path().join(".scene.glb.tmp4194304");
        let users = [
            d.path().join(".scene.glb.tmpnotes"),
            d.path().join(".scene.glb.tmp"),
            d.path().join("scene.glb"),
            d.path().join(".other.glb.tmp4194304"),
        ];
        std::fs::write(&stale, b"old").unwrap();
        for u in &users {
            std::fs::write(u, b"user").unwrap();
        }
        // A live process's scratch file (our parent's pid: it runs) stays too.
        let live = d
            .path()
            .join(format!(".scene.glb.tmp{}", std::os::unix::process::parent_id()));
        std::fs::write(&live, b"live").unwrap();
        remove_stale_files(&dst);
        assert!(!stale.exists());
        assert!(live.exists());
        for u in &users {
            assert_eq!(std::fs::read(u).unwrap(), b"user");
        }
    }

    #[test]
    fn stale_scratch_folders_go_and_nothing_else_does() {
        let d = tempfile::tempdir().unwrap();
        let dst = d.path().join("m000001.cells");
        // A dead pid's folder (with files inside) goes; a live pid's, another name's, a file and a
        // folder whose name only looks alike stay.
        let dead = d.path().join(".m000001.cells.tmp4000000000");
        std::fs::create_dir(&dead).unwrap();
        std::fs::write(dead.join("pass0-vertices"), b"x").unwrap();
        let live = d.path().join(format!(".m000001.cells.tmp{}", std::process::id()));
        let parent = d
            .path()
            .join(format!(".m000001.cells.tmp{}", std::os::unix::process::parent_id()));
        std::fs::create_dir(&parent).unwrap();
        let other = d.path().join(".m000002.cells.tmp4000000000");
        std::fs::create_dir(&other).unwrap();
        let user = d.path().join(".m000001.cells.tmpx");
        std::fs::create_dir(&user).unwrap();
        let guard = create_dir(&dst).unwrap();
        assert_eq!(guard.path(), live);
        assert!(!dead.exists() && live.is_dir() && parent.is_dir() && other.is_dir() && user.is_dir());
        drop(guard);
        assert!(!live.exists());
    }

    #[test]
    fn a_stale_scratch_folder_link_is_unlinked_not_followed() {
        let d = tempfile::tempdir().unwrap();
        let target = d.path().join("docs");
        std::fs::create_dir(&target).unwrap();
        std::fs::write(target.join("thesis.txt"), b"mine").unwrap();
        let link = d.path().join(".s.importing");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        drop(Guard::dir(&link));
        assert!(!link.exists());
        assert_eq!(std::fs::read(target.join("thesis.txt")).unwrap(), b"mine");
    }
}
