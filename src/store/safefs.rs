//! The file-system operations a store is written and read with: none of them follows a symbolic link
//! inside a store, removal works only on regular files and empty folders, and locks are advisory file
//! locks (`flock`), held by an open file.
//!
//! Links are refused rather than followed because a store's entries are meshlight's own files: a link
//! where one is expected (`g0007 -> ~/docs`) was put there by someone else, and following it would make a
//! writer clean up, or write into, a folder that is not the store's.

use std::ffi::OsStr;
use std::fs::{self, File, OpenOptions};
use std::io;
use std::path::Path;
use std::time::{Duration, Instant};

use crate::error::{Error, IoContext, Result};

/// The error for a link where a store entry is expected.
pub fn link_error(path: &Path) -> Error {
    Error::io(
        path,
        io::Error::other("is a symbolic link; meshlight never follows links inside a store (replace it with the real file or folder)"),
    )
}

fn not_regular(path: &Path) -> Error {
    Error::io(path, io::Error::other("is not a regular file"))
}

#[cfg(unix)]
fn nofollow(o: &mut OpenOptions, extra: i32) {
    use std::os::unix::fs::OpenOptionsExt;
    o.custom_flags(libc::O_NOFOLLOW | extra);
}

#[cfg(not(unix))]
fn nofollow(_: &mut OpenOptions, _: i32) {}

#[cfg(unix)]
const NONBLOCK: i32 = libc::O_NONBLOCK;
#[cfg(not(unix))]
const NONBLOCK: i32 = 0;

/// Map an open error: a link (ELOOP under `O_NOFOLLOW`) becomes [`link_error`].
fn open_error(path: &Path, e: io::Error) -> Error {
    #[cfg(unix)]
    if e.raw_os_error() == Some(libc::ELOOP) {
        return link_error(path);
    }
    Error::io(path, e)
}

/// Open a store file for reading. A link is refused, and so is anything that is not a regular file (a
/// FIFO would block the open, a device or folder would not map).
pub fn open_read(path: &Path) -> Result<File> {
    let mut o = OpenOptions::new();
    o.read(true);
    nofollow(&mut o, NONBLOCK);
    let f = o.open(path).map_err(|e| open_error(path, e))?;
    if !f.metadata().at(path)?.is_file() {
        return Err(not_regular(path));
    }
    Ok(f)
}

/// Create (or truncate) a store file for writing, refusing a link in its place.
pub fn create_write(path: &Path) -> Result<File> {
    let mut o = OpenOptions::new();
    o.write(true).create(true).truncate(true);
    nofollow(&mut o, 0);
    let f = o.open(path).map_err(|e| open_error(path, e))?;
    if !f.metadata().at(path)?.is_file() {
        return Err(not_regular(path));
    }
    Ok(f)
}

/// What a store entry is, without following a link. `None` if it does not exist.
pub fn kind(path: &Path) -> Result<Option<fs::FileType>> {
    match fs::symlink_metadata(path) {
        Ok(m) => Ok(Some(m.file_type())),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(Error::io(path, e)),
    }
}

/// Check that `path` is a regular file (not a link), for an entry a reader is about to use.
pub fn expect_file(path: &Path) -> Result<()> {
    match kind(path)? {
        Some(t) if t.is_symlink() => Err(link_error(path)),
        Some(t) if t.is_file() => Ok(()),
        Some(_) => Err(not_regular(path)),
        None => Err(Error::io(path, io::Error::from(io::ErrorKind::NotFound))),
    }
}

/// Check that `path` is a real folder (not a link to one).
pub fn expect_dir(path: &Path) -> Result<()> {
    match kind(path)? {
        Some(t) if t.is_symlink() => Err(link_error(path)),
        Some(t) if t.is_dir() => Ok(()),
        Some(_) => Err(Error::io(path, io::Error::other("is not a folder"))),
        None => Err(Error::io(path, io::Error::from(io::ErrorKind::NotFound))),
    }
}

/// How long a writer waits for a lock before it reports the store busy. A lock is held for a whole
/// stage, so this is not a queue; it covers locks held for an instant (a child process that another
/// thread is starting shares open files until it runs its program).
const LOCK_PATIENCE: Duration = Duration::from_millis(500);

/// Why a lock could not be taken.
pub enum LockError {
    /// Another process holds it.
    Busy,
    /// Something else went wrong (named).
    Other(Error),
}

/// Open (creating it) the lock file `path`, refusing a link, and take its exclusive lock, waiting a
/// moment for a holder to let go.
pub fn lock_file(path: &Path) -> std::result::Result<File, LockError> {
    let mut o = OpenOptions::new();
    o.write(true).create(true).truncate(false);
    nofollow(&mut o, NONBLOCK);
    let f = o.open(path).map_err(|e| LockError::Other(open_error(path, e)))?;
    match f.metadata() {
        Ok(m) if m.is_file() => {}
        Ok(_) => return Err(LockError::Other(not_regular(path))),
        Err(e) => return Err(LockError::Other(Error::io(path, e))),
    }
    let start = Instant::now();
    loop {
        match f.try_lock() {
            Ok(()) => return Ok(f),
            Err(fs::TryLockError::WouldBlock) if start.elapsed() < LOCK_PATIENCE => {
                std::thread::sleep(Duration::from_millis(10))
            }
            Err(fs::TryLockError::WouldBlock) => return Err(LockError::Busy),
            Err(fs::TryLockError::Error(e)) => return Err(LockError::Other(Error::io(path, e))),
        }
    }
}

/// An open folder, for removing entries in it by name without resolving its path again (so a folder
/// replaced by a link after it was opened is not followed).
pub struct Dir {
    file: File,
    path: std::path::PathBuf,
}

impl Dir {
    /// Open the folder `path`; its last component must not be a link.
    pub fn open(path: &Path) -> Result<Dir> {
        let mut o = OpenOptions::new();
        o.read(true);
        #[cfg(unix)]
        nofollow(&mut o, libc::O_DIRECTORY);
        let file = o.open(path).map_err(|e| open_error(path, e))?;
        Ok(Dir {
            file,
            path: path.to_path_buf(),
        })
    }

    /// Open a folder that may be reached through links (a store's own path, given by the user).
    pub fn open_following(path: &Path) -> Result<Dir> {
        let file = File::open(path).at(path)?;
        Ok(Dir {
            file,
            path: path.to_path_buf(),
        })
    }

    /// Remove the entry `name`: a file (or a link itself, never what it points to) when `dir` is false,
    /// an empty folder when it is true.
    pub fn remove(&self, name: &OsStr, dir: bool) -> Result<()> {
        let p = self.path.join(name);
        #[cfg(unix)]
        {
            use rustix::fs::AtFlags;
            let flags = if dir { AtFlags::REMOVEDIR } else { AtFlags::empty() };
            rustix::fs::unlinkat(&self.file, name, flags).map_err(|e| Error::io(&p, e.into()))
        }
        #[cfg(not(unix))]
        {
            if dir {
                fs::remove_dir(&p).at(&p)
            } else {
                fs::remove_file(&p).at(&p)
            }
        }
    }

    /// fsync the folder.
    pub fn sync(&self) -> Result<()> {
        self.file.sync_all().at(&self.path)
    }
}

/// Swap two folders atomically (`renameat2(RENAME_EXCHANGE)`). `Ok(false)` when the system or the file
/// system cannot (the caller falls back to two renames).
pub fn exchange(a: &Path, b: &Path) -> Result<bool> {
    #[cfg(target_os = "linux")]
    {
        use rustix::fs::{RenameFlags, CWD};
        match rustix::fs::renameat_with(CWD, a, CWD, b, RenameFlags::EXCHANGE) {
            Ok(()) => Ok(true),
            Err(rustix::io::Errno::INVAL | rustix::io::Errno::NOSYS | rustix::io::Errno::OPNOTSUPP) => Ok(false),
            Err(e) => Err(Error::io(b, e.into())),
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = (a, b);
        Ok(false)
    }
}
