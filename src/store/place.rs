//! Where a store lives: what counts as a store, how an import builds one beside its destination and moves
//! it into place, and how the next command recovers from a process killed at any instant of that.
//!
//! An import of `DIR/X` builds the store in `DIR/.X.importing` (its *staging*), holding the staging's
//! `LOCK` from before anything is written in it until the store is in place, then:
//! - if `X` does not exist (or is an empty folder), renames the staging to `X`;
//! - if `X` is a store and `--force` was given, takes `X/LOCK` (so no other writer is in it) and swaps the
//!   two folders in one step (`renameat2(RENAME_EXCHANGE)`), leaving the old store at `.X.importing`,
//!   which it then removes. Where the system cannot swap, it renames `X` to `.X.replaced` and the staging
//!   to `X`, then removes `.X.replaced`.
//!
//! A process killed at any instant therefore leaves `X` as it was or as the import made it, except in the
//! fallback's gap between its two renames, where `X` is missing and the old store is whole at
//! `.X.replaced`; the next command that opens `X` (reader or writer) renames it back ([`recover`]). What
//! is left beside `X` (a staging or a `.replaced` whose lock nobody holds) is removed by the next writer.
//! An import stopped by SIGINT, SIGTERM or SIGHUP removes its staging on the way out
//! ([`crate::util::scratch`]).
//!
//! Nothing is ever removed that is not provably meshlight's: only regular files and folders with the
//! store's own names (see [`our_entries`]), never through a link, and a folder holding anything else
//! is left alone with an error naming what is in the way.

use std::ffi::{OsStr, OsString};
use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use super::manifest::Manifest;
use super::safefs::{self as sfs, Dir, LockError};
use super::{LOCK, MANIFEST, SCENE_DATA_FILE, SCENE_FILE};
use crate::error::{Error, Hint, IoContext, Result};
use crate::util::scratch;

/// Whether `name` is a generation folder's: `g` and at least four digits.
pub fn is_generation_dir(name: &str) -> bool {
    name.len() >= 5 && name.starts_with('g') && name[1..].bytes().all(|b| b.is_ascii_digit())
}

/// Whether `name` is a top-level file name a store may hold (what a writer may remove or replace).
pub fn is_store_file(name: &str) -> bool {
    name == MANIFEST
        || name == LOCK
        || name == SCENE_FILE
        || name == SCENE_DATA_FILE
        || name.starts_with("MANIFEST.tmp")
}

/// Whether `name` is a top-level name a store may hold.
pub fn is_store_name(name: &str) -> bool {
    is_store_file(name) || is_generation_dir(name)
}

/// Whether `name` is a file name a generation folder may hold: `m`, at least six digits, then
/// `.`-separated lower-case words ending in `geom`, `hist` or `imp` (`m000012.geom`, `m000012.c0003.imp`);
/// or a pack, `p` and at least six digits, `.pack` ([`super::pack`]).
pub fn is_generation_file(name: &str) -> bool {
    if super::pack::is_pack_name(name) {
        return true;
    }
    let Some(rest) = name.strip_prefix('m') else {
        return false;
    };
    let digits = rest.bytes().take_while(u8::is_ascii_digit).count();
    let tail = &rest[digits..];
    digits >= 6
        && tail.starts_with('.')
        && tail[1..]
            .split('.')
            .all(|w| !w.is_empty() && w.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit()))
        && (tail.ends_with(".geom") || tail.ends_with(".hist") || tail.ends_with(".imp"))
}

fn name_str(name: &OsStr) -> Option<&str> {
    name.to_str()
}

/// The error for an entry that is not meshlight's, in a folder meshlight would otherwise remove.
fn foreign(dir: &Path, entry: &Path, what: &str) -> Error {
    Error::usage(format!(
        "{}: holds '{}', {what}; refusing to remove or replace it",
        dir.display(),
        entry.display()
    ))
}

/// Everything in the store-shaped folder `dir` (relative names, generation files before their folder),
/// if every entry is meshlight's: a regular file with a store name, or a real generation folder holding
/// only generation files. Else an error naming the first entry that is not (a link, another name).
pub fn our_entries(dir: &Path) -> Result<Vec<(PathBuf, bool)>> {
    let mut out = Vec::new();
    let mut names: Vec<OsString> = fs::read_dir(dir)
        .at(dir)?
        .map(|e| e.map(|e| e.file_name()))
        .collect::<std::io::Result<_>>()
        .at(dir)?;
    names.sort();
    for name in names {
        let path = dir.join(&name);
        let t = sfs::kind(&path)?.ok_or_else(|| Error::usage(format!("{}: changed while read", dir.display())))?;
        let s = name_str(&name).unwrap_or("");
        if t.is_symlink() {
            return Err(foreign(dir, Path::new(&name), "a symbolic link"));
        }
        if is_store_file(s) && t.is_file() {
            out.push((PathBuf::from(&name), false));
        } else if is_generation_dir(s) && t.is_dir() {
            let mut inner: Vec<OsString> = fs::read_dir(&path)
                .at(&path)?
                .map(|e| e.map(|e| e.file_name()))
                .collect::<std::io::Result<_>>()
                .at(&path)?;
            inner.sort();
            for f in inner {
                let rel = Path::new(&name).join(&f);
                let ft = sfs::kind(&dir.join(&rel))?;
                let ok = ft.is_some_and(|t| t.is_file()) && name_str(&f).is_some_and(is_generation_file);
                if !ok {
                    let what = if ft.is_some_and(|t| t.is_symlink()) {
                        "a symbolic link"
                    } else {
                        "which is not meshlight's"
                    };
                    return Err(foreign(dir, &rel, what));
                }
                out.push((rel, false));
            }
            out.push((PathBuf::from(&name), true));
        } else {
            return Err(foreign(dir, Path::new(&name), "which is not meshlight's"));
        }
    }
    Ok(out)
}

/// Remove `entries` (from [`our_entries`]) of `dir`, except `LOCK` unless `lock` is set. Removal goes
/// through open folders, never through a link.
fn remove_entries(dir: &Path, entries: &[(PathBuf, bool)], lock: bool) -> Result<()> {
    let top = Dir::open(dir)?;
    let mut sub: Option<(PathBuf, Dir)> = None;
    for (rel, is_dir) in entries {
        let mut comps = rel.components();
        let first = comps.next().map(|c| c.as_os_str()).unwrap_or_default();
        let rest = comps.as_path();
        if rest.as_os_str().is_empty() {
            if first == OsStr::new(LOCK) && !lock {
                continue;
            }
            if *is_dir {
                sub = None;
            }
            top.remove(first, *is_dir)?;
        } else {
            if sub.as_ref().is_none_or(|(p, _)| p.as_os_str() != first) {
                sub = Some((PathBuf::from(first), Dir::open(&dir.join(first))?));
            }
            if let Some((_, d)) = &sub {
                d.remove(rest.as_os_str(), false)?;
            }
        }
    }
    top.sync()
}

/// Empty the store-shaped folder `dir` of everything that is meshlight's and keep its `LOCK`; an error
/// naming the entry, and nothing removed, if anything in it is not meshlight's.
pub fn clear(dir: &Path) -> Result<()> {
    let entries = our_entries(dir)?;
    remove_entries(dir, &entries, false)
}

/// Remove the store-shaped folder `dir` whole (its lock held by the caller), if everything in it is
/// meshlight's.
fn remove_whole(dir: &Path) -> Result<()> {
    let entries = our_entries(dir)?;
    remove_entries(dir, &entries, true)?;
    fs::remove_dir(dir).at(dir)
}

/// `DIR/.X.<what>` for the store `DIR/X`.
fn sibling(dst: &Path, what: &str) -> Result<PathBuf> {
    let name = dst
        .file_name()
        .ok_or_else(|| Error::usage(format!("{}: a store path must end in a folder name", dst.display())))?;
    let mut n = OsString::from(".");
    n.push(name);
    n.push(".");
    n.push(what);
    Ok(dst.with_file_name(n))
}

/// The staging folder of an import into `dst`.
pub fn staging_path(dst: &Path) -> Result<PathBuf> {
    sibling(dst, "importing")
}

/// Where the fallback replacement keeps the old store of `dst` for an instant.
pub fn replaced_path(dst: &Path) -> Result<PathBuf> {
    sibling(dst, "replaced")
}

fn parent_of(p: &Path) -> &Path {
    match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

fn sync_parent(p: &Path) -> Result<()> {
    super::sync_dir(parent_of(p))
}

fn busy(dst: &Path, why: &str) -> Error {
    Error::busy(dst, format!("{why}; try again when it has finished"))
}

/// Take the lock of the store-shaped folder `dir`, as a writer.
pub fn lock(dir: &Path, busy_why: &str) -> Result<File> {
    match sfs::lock_file(&dir.join(LOCK)) {
        Ok(f) => Ok(f),
        Err(LockError::Busy) => Err(busy(dir, busy_why)),
        Err(LockError::Other(e)) => Err(e),
    }
}

/// Whether `dir` holds a store: a regular `MANIFEST` with meshlight's magic that parses. (What else the
/// folder holds is checked by [`our_entries`] before anything is removed.)
pub fn is_store(dir: &Path) -> bool {
    let m = dir.join(MANIFEST);
    sfs::expect_file(&m).is_ok() && Manifest::read(&m).is_ok()
}

/// How long a reader waits for a replacement in progress (its two renames are an instant apart).
const SWAP_PATIENCE: Duration = Duration::from_secs(5);

/// Recover `dst` from a replacement that was interrupted (module docs). When `dst` is missing and the old
/// store is whole at `.X.replaced`, with no process holding its lock, rename it back; a reader does this
/// too, so that the next command of any kind finds the old store. With `writer`, also remove a
/// `.X.replaced` left beside an existing `dst` (the replacement finished but not its clean-up) when it
/// holds only meshlight's files.
pub fn recover(dst: &Path, writer: bool) -> Result<()> {
    let Ok(replaced) = replaced_path(dst) else {
        return Ok(());
    };
    if !sfs::kind(&replaced)?.is_some_and(|t| t.is_dir()) {
        return Ok(());
    }
    let start = Instant::now();
    loop {
        let dst_there = sfs::kind(dst)?.is_some();
        if dst_there && !writer {
            return Ok(());
        }
        match sfs::lock_file(&replaced.join(LOCK)) {
            Ok(_lock) => {
                // Look again: the holder may have finished while the lock was awaited.
                let dst_there = sfs::kind(dst)?.is_some();
                if dst_there && !writer {
                    return Ok(());
                }
                if !dst_there {
                    if !is_store(&replaced) {
                        return Ok(());
                    }
                    fs::rename(&replaced, dst).at(dst)?;
                    return sync_parent(dst);
                }
                // The lock is held (by `_lock`) while the old store is removed.
                if our_entries(&replaced).is_ok() {
                    remove_whole(&replaced)?;
                    sync_parent(dst)?;
                }
                return Ok(());
            }
            Err(LockError::Busy) if dst_there => return Ok(()),
            Err(LockError::Busy) if start.elapsed() < SWAP_PATIENCE => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(LockError::Busy) => {
                return Err(busy(dst, "another meshlight process is replacing this store"));
            }
            // Not ours to recover (e.g. a link named LOCK): leave it.
            Err(LockError::Other(_)) => return Ok(()),
        }
    }
}

/// What an import finds at its destination.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Destination {
    /// Nothing there.
    Missing,
    /// An empty folder.
    Empty,
    /// A store (replaced only with `--force`).
    Store,
}

/// Check the destination `dst` of an import of `scene`: missing, an empty folder, or (with `force`) a
/// store holding nothing but meshlight's files and not holding the scene. Else an error saying why.
pub fn check_destination(scene: &Path, dst: &Path, force: bool) -> Result<Destination> {
    // The scene must not be inside the destination, nor inside the staging and `.replaced` folders that
    // an import clears (compared after resolving links, `.` and `..`).
    if let Ok(sc) = fs::canonicalize(scene) {
        for d in [Some(dst.to_path_buf()), staging_path(dst).ok(), replaced_path(dst).ok()]
            .into_iter()
            .flatten()
        {
            if let Ok(dc) = fs::canonicalize(&d) {
                if sc.starts_with(&dc) {
                    return Err(Error::usage(format!(
                        "{}: the scene is inside {}, which the import would replace; import it into another folder",
                        scene.display(),
                        d.display()
                    )));
                }
            }
        }
    }
    let Some(t) = sfs::kind(dst)? else {
        return Ok(Destination::Missing);
    };
    if t.is_symlink() {
        return Err(Error::usage(format!(
            "{}: is a symbolic link; give the folder's real path (meshlight never replaces a link)",
            dst.display()
        )));
    }
    if !t.is_dir() {
        return Err(Error::usage(format!(
            "{}: exists and is not a directory",
            dst.display()
        )));
    }
    if fs::read_dir(dst).at(dst)?.next().is_none() {
        return Ok(Destination::Empty);
    }
    if !is_store(dst) {
        return Err(Error::usage(format!(
            "{}: exists and is not a meshlight store (no valid meshlight MANIFEST); refusing to write into it",
            dst.display()
        )));
    }
    if !force {
        return Err(Error::usage(format!("{}: already holds a store", dst.display())).with_hint(Hint::Force));
    }
    our_entries(dst)?;
    Ok(Destination::Store)
}

/// The staging folder of an import, with its lock held. While this lives, no other process writes in it
/// or removes it.
pub struct Staging {
    path: PathBuf,
    lock: File,
    /// Removes the staging on SIGINT/SIGTERM/SIGHUP or if it is dropped unfinished (an unwinding panic);
    /// disarmed once the staging is moved into place or discarded.
    guard: Option<scratch::Guard>,
}

impl Staging {
    /// Create the staging of an import into `dst`, or take over a stale one (its lock free): what it
    /// holds of meshlight's is removed. A staging whose lock another process holds is "busy"; one that
    /// holds anything that is not meshlight's, or is a link, is left alone with an error.
    pub fn acquire(dst: &Path) -> Result<Staging> {
        let path = staging_path(dst)?;
        // The store's parent folders are made as needed, as for any output.
        let parent = parent_of(dst);
        fs::create_dir_all(parent).at(parent)?;
        for _ in 0..5 {
            match sfs::kind(&path)? {
                None => match fs::create_dir(&path) {
                    Ok(()) => {}
                    Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                    Err(e) => return Err(Error::io(&path, e)),
                },
                Some(t) if t.is_dir() && !t.is_symlink() => {}
                Some(_) => {
                    return Err(Error::usage(format!(
                        "{}: is in the way of the import (meshlight's staging folder has this name, and this is \
                         not one); move it away",
                        path.display()
                    )))
                }
            }
            // Whoever holds the lock owns the staging; nothing is written in it without the lock.
            let lock = match sfs::lock_file(&path.join(LOCK)) {
                Ok(f) => f,
                Err(LockError::Busy) => {
                    return Err(busy(
                        dst,
                        &format!(
                            "another meshlight import is writing it (its staging {} is locked)",
                            path.display()
                        ),
                    ))
                }
                // The staging went away between the two steps (another import finished): start again.
                Err(LockError::Other(Error::Io { source, .. })) if source.kind() == std::io::ErrorKind::NotFound => {
                    continue
                }
                Err(LockError::Other(e)) => return Err(e),
            };
            sfs::expect_dir(&path)?;
            clear(&path).map_err(|e| match e {
                Error::Usage(mut u) => {
                    u.msg = format!(
                        "{} (it is the staging folder of an import into {}; move it away)",
                        u.msg,
                        dst.display()
                    );
                    Error::Usage(u)
                }
                e => e,
            })?;
            let guard = Some(scratch::Guard::dir(&path));
            return Ok(Staging { path, lock, guard });
        }
        Err(busy(dst, "other imports keep replacing its staging"))
    }

    /// The staging folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A second handle on the staging's lock (the same lock: it is released when both are closed).
    pub fn lock_handle(&self) -> Result<File> {
        self.lock.try_clone().at(self.path.join(LOCK))
    }

    /// Remove the staging (after a failed import). Best effort: what is left is stale, and the next
    /// import of the same store removes it.
    pub fn discard(mut self) {
        self.disarm();
        let _ = remove_whole(&self.path);
        let _ = sync_parent(&self.path);
    }

    fn disarm(&mut self) {
        if let Some(g) = self.guard.take() {
            g.disarm();
        }
    }

    /// Move the finished store into place at `dst` (module docs), checking the destination again (it may
    /// have changed during the import). On error the destination is as it was.
    pub fn commit(mut self, scene: &Path, dst: &Path, force: bool) -> Result<()> {
        match self.commit_inner(scene, dst, force) {
            Ok(()) => Ok(()),
            Err(e) => {
                self.discard();
                Err(e)
            }
        }
    }

    fn commit_inner(&mut self, scene: &Path, dst: &Path, force: bool) -> Result<()> {
        match check_destination(scene, dst, force)? {
            Destination::Missing | Destination::Empty => {
                // rename(2) replaces an empty folder and fails on a non-empty one: a store that appeared
                // meanwhile is never replaced without the checks above.
                fs::rename(&self.path, dst).at(dst)?;
                // The staging's name is free now (another import may take it): nothing to remove there.
                self.disarm();
                sync_parent(dst)
            }
            Destination::Store => self.replace(dst, true),
        }
    }

    /// Replace the store at `dst` by the staging: by one swap if `swap`, else by two renames.
    fn replace(&mut self, dst: &Path, swap: bool) -> Result<()> {
        // No other writer is in the old store while it is replaced; its lock moves with it.
        let old_lock = lock(dst, "another meshlight process is writing this store")?;
        our_entries(dst)?;
        if swap && sfs::exchange(&self.path, dst)? {
            sync_parent(dst)?;
            // The old store is now at the staging path, its lock still held by `old_lock` (a signal
            // meanwhile removes it through the guard: it is the replaced store).
            let _ = remove_whole(&self.path);
            self.disarm();
            drop(old_lock);
            return sync_parent(dst);
        }
        let replaced = replaced_path(dst)?;
        if sfs::kind(&replaced)?.is_some() {
            // A stale one (recover() removes those with a live store beside them); remove it if it is ours.
            let _l = lock(&replaced, "another meshlight process is replacing this store")?;
            remove_whole(&replaced)?;
        }
        fs::rename(dst, &replaced).at(dst)?;
        if let Err(e) = fs::rename(&self.path, dst) {
            // Put the old store back.
            let back = fs::rename(&replaced, dst);
            sync_parent(dst)?;
            back.at(dst)?;
            return Err(Error::io(dst, e));
        }
        self.disarm();
        sync_parent(dst)?;
        let _ = remove_whole(&replaced);
        drop(old_lock);
        sync_parent(dst)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Mesh, Node, Scene};
    use crate::store::Store;

    fn scene(name: &str) -> Scene {
        Scene {
            meshes: vec![Mesh { name: name.into() }],
            nodes: vec![Node {
                mesh: Some(0),
                ..Default::default()
            }],
            roots: vec![0],
            ..Default::default()
        }
    }

    fn fill(mut s: Store) {
        let mut g = s.begin_generation("import", None, "{}").unwrap();
        let mut w = g.mesh_writer(0, "m").unwrap();
        w.push_positions(&[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
            .unwrap();
        w.push_triangles(&[[0, 1, 2]]).unwrap();
        g.add_geometry(0, w).unwrap();
        s.commit(g).unwrap();
    }

    fn name_of(dir: &Path) -> String {
        Store::open(dir).unwrap().scene().meshes[0].name.clone()
    }

    fn listing(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_store_is_replaced_by_a_swap_or_by_two_renames_and_nothing_is_left_beside_it() {
        for swap in [true, false] {
            let tmp = tempfile::tempdir().unwrap();
            let dst = tmp.path().join("st");
            fill(Store::create(&dst, scene("old"), false).unwrap());
            let mut staging = Staging::acquire(&dst).unwrap();
            fill(Store::create_staged(&staging, scene("new")).unwrap());
            staging.replace(&dst, swap).unwrap();
            drop(staging);
            assert_eq!(name_of(&dst), "new", "swap {swap}");
            assert_eq!(listing(tmp.path()), ["st"], "swap {swap}");
        }
    }

    #[test]
    fn a_reader_waits_for_a_replacement_in_progress_and_leaves_it_alone() {
        let tmp = tempfile::tempdir().unwrap();
        let dst = tmp.path().join("st");
        let replaced = replaced_path(&dst).unwrap();
        fill(Store::create(&replaced, scene("old"), false).unwrap());
        let new = tmp.path().join("new");
        fill(Store::create(&new, scene("new"), false).unwrap());
        // An import between its two renames: it holds the old store's lock, then moves the new one in.
        let held = lock(&replaced, "test").unwrap();
        let (d, n) = (dst.clone(), new.clone());
        let t = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(300));
            fs::rename(&n, &d).unwrap();
            drop(held);
        });
        recover(&dst, false).unwrap();
        t.join().unwrap();
        assert_eq!(name_of(&dst), "new");
        assert!(replaced.exists(), "a reader removes nothing");
        // A writer removes it once nobody holds it.
        recover(&dst, true).unwrap();
        assert_eq!(listing(tmp.path()), ["st"]);
    }

    #[test]
    fn an_old_store_whole_at_replaced_is_put_back_when_nobody_holds_it() {
        let tmp = tempfile::tempdir().unwrap();
        let dst = tmp.path().join("st");
        let replaced = replaced_path(&dst).unwrap();
        fill(Store::create(&replaced, scene("old"), false).unwrap());
        assert_eq!(name_of(&dst), "old");
        assert_eq!(listing(tmp.path()), ["st"]);
        // Not a store (a clean-up that was interrupted, and then `st` went away): left as it is.
        let tmp = tempfile::tempdir().unwrap();
        let dst = tmp.path().join("st");
        let replaced = replaced_path(&dst).unwrap();
        fill(Store::create(&replaced, scene("old"), false).unwrap());
        fs::remove_file(replaced.join(MANIFEST)).unwrap();
        recover(&dst, true).unwrap();
        assert!(!dst.exists() && replaced.exists());
    }

    #[test]
    fn store_names() {
        for n in ["m000000.geom", "m000012.hist", "m000003.imp", "m1234567.c0003.imp"] {
            assert!(is_generation_file(n), "{n}");
        }
        for n in [
            "m00000.geom",
            "m000000",
            "m000000.",
            "x000000.geom",
            "m000000.geom.bak~",
            "m000000..imp",
            "m000000.txt",
        ] {
            assert!(!is_generation_file(n), "{n}");
        }
        assert!(is_generation_dir("g0000") && is_generation_dir("g12345"));
        assert!(!is_generation_dir("g000") && !is_generation_dir("gabcd"));
    }
}
