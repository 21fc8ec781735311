//! Packs: many small store files in one file (spec: `format/container.md`, "Packs").
//!
//! A scene of a city block or an interior has tens of thousands of meshes of a few triangles each. One
//! file per mesh and stage costs an open, a close, an inode and an fsync at the commit for every few
//! hundred bytes: 100,000 one-triangle meshes took 17 s and 407 MB of disk to import, nearly all of it
//! in the kernel. So a container that stays under [`MEMBER_LIMIT`] bytes is written in memory and
//! appended to its generation's current pack (`gNNNN/pNNNNNN.pack`), byte for byte the file it would
//! otherwise be; the manifest names it `gNNNN/pNNNNNN.pack#OFFSET+LEN`. A larger container spills to
//! its own file as it grows, under the name it always had.
//!
//! Packs keep the store's rules: a member is never changed once a manifest lists it; a pack only grows
//! while the stage that opened it runs, and a later stage (or a resumed one) starts a new pack, so a tail
//! left by a crash is never written after; a pack that no manifest lists is removed like any unlisted
//! file. Each member checks itself (its footer states its length, its TOC and chunks are checksummed),
//! so a truncated or damaged pack is rejected member by member.

use std::collections::HashMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use crate::error::{Error, IoContext, Result};

/// Containers up to this size are packed; larger ones spill to their own file while they are written.
/// Above it the per-file cost (a few hundred microseconds of open, close and fsync) is under a fifth of
/// writing the bytes, and a writer holds no more than its file buffer would.
pub const MEMBER_LIMIT: usize = 1 << 20;
/// Largest member a reader accepts: a damaged manifest cannot make it allocate more.
pub const MAX_MEMBER_LEN: u64 = 16 * MEMBER_LIMIT as u64;
/// A pack is closed once it passes this size and the next member starts a new one.
pub const PACK_BYTES: u64 = 64 << 20;

/// A member of a pack: where its bytes are.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Member {
    pub offset: u64,
    pub len: u64,
}

/// Where a store file's bytes are: a whole file, or a member of a pack.
#[derive(Clone, Debug)]
pub struct Located {
    pub path: PathBuf,
    pub member: Option<Member>,
    /// The pack, already open ([`Packs`]): reading a member costs one `pread`, not an open and a close.
    pub(crate) pack: Option<Arc<File>>,
}

impl Located {
    /// A whole file.
    pub fn file(path: &Path) -> Located {
        Located {
            path: path.to_path_buf(),
            member: None,
            pack: None,
        }
    }

    /// The file a manifest name `rel` (already checked by [`parse`]) names in the store at `dir`.
    pub fn in_store(dir: &Path, rel: &str) -> Result<Located> {
        let (file, member) =
            parse(rel).ok_or_else(|| Error::corrupt(dir.join(rel), "not a store file name (a damaged manifest?)"))?;
        Ok(Located {
            path: dir.join(file),
            member,
            pack: None,
        })
    }

    /// The bytes of the file that are this one's: all of a file, a member's range of its pack.
    pub fn range_in_file(&self) -> Result<std::ops::Range<u64>> {
        match self.member {
            Some(m) => Ok(m.offset..m.offset.saturating_add(m.len)),
            None => Ok(0..std::fs::metadata(&self.path).at(&self.path)?.len()),
        }
    }

    /// The path to name in messages: a member is `PACK#OFFSET+LEN`.
    pub fn display_path(&self) -> PathBuf {
        match self.member {
            None => self.path.clone(),
            Some(m) => PathBuf::from(format!("{}#{}+{}", self.path.display(), m.offset, m.len)),
        }
    }
}

/// The file part of a manifest name (`g0001/p000000.pack` of `g0001/p000000.pack#96+812`).
pub fn file_of(rel: &str) -> &str {
    rel.split_once('#').map_or(rel, |(f, _)| f)
}

/// Split a manifest name into its file and member; `None` if the member part is malformed or names no
/// pack. Digits only, no sign, no leading zeros but for `0`, so that one member has one name.
pub fn parse(rel: &str) -> Option<(&str, Option<Member>)> {
    let Some((file, at)) = rel.split_once('#') else {
        return Some((rel, None));
    };
    let (offset, len) = at.split_once('+')?;
    let number = |s: &str| -> Option<u64> {
        let canonical = !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()) && (s == "0" || !s.starts_with('0'));
        canonical.then(|| s.parse().ok()).flatten()
    };
    let member = Member {
        offset: number(offset)?,
        len: number(len)?,
    };
    let name = file.rsplit('/').next().unwrap_or(file);
    is_pack_name(name).then_some((file, Some(member)))
}

/// Whether `name` (one path component) is a pack's name: `p` and at least six digits, `.pack`.
pub fn is_pack_name(name: &str) -> bool {
    name.strip_prefix('p')
        .and_then(|r| r.strip_suffix(".pack"))
        .is_some_and(|d| d.len() >= 6 && d.bytes().all(|b| b.is_ascii_digit()))
}

/// The index of a pack named by a manifest name, if it names one.
fn pack_index(rel: &str) -> Option<u32> {
    let (file, member) = parse(rel)?;
    member?;
    let name = file.rsplit('/').next()?;
    name.strip_prefix('p')?.strip_suffix(".pack")?.parse().ok()
}

/// How a container writer finished: its own file of this many bytes, or bytes to place in a pack.
#[derive(Debug)]
pub enum Finished {
    File(u64),
    Member(Vec<u8>),
}

impl Finished {
    /// The container's length.
    pub fn len(&self) -> u64 {
        match self {
            Finished::File(n) => *n,
            Finished::Member(b) => b.len() as u64,
        }
    }

    /// Whether it is empty (never, for a container).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The packs of one generation being written: members are appended to the open pack under a lock, so
/// that the parallel tasks of a stage share it.
pub struct Packer {
    /// The generation's folder, and its name relative to the store.
    dir: PathBuf,
    rel: String,
    state: Mutex<State>,
}

struct State {
    open: Option<(File, PathBuf, u32, u64)>,
    next: u32,
}

impl Packer {
    /// Packs for the generation folder `dir` (`rel` in the store), after the packs that `listed` (the
    /// names the generation already has, for a resumed stage) use: a pack that a committed manifest lists
    /// is never appended to.
    pub fn new<'a>(dir: &Path, rel: &str, listed: impl IntoIterator<Item = &'a str>) -> Packer {
        let next = listed
            .into_iter()
            .filter_map(pack_index)
            .map(|i| i + 1)
            .max()
            .unwrap_or(0);
        Packer {
            dir: dir.to_path_buf(),
            rel: rel.to_string(),
            state: Mutex::new(State { open: None, next }),
        }
    }

    /// Append `bytes` (a whole container) to the open pack, opening a new one when there is none or it is
    /// full. Returns the member's manifest name. Not synced: the commit that lists it syncs the pack.
    pub fn append(&self, bytes: &[u8]) -> Result<String> {
        let mut s = self.state.lock().unwrap_or_else(|e| e.into_inner());
        if s.open.as_ref().is_some_and(|o| o.3 >= PACK_BYTES) {
            s.open = None;
        }
        if s.open.is_none() {
            let index = s.next;
            s.next += 1;
            let path = self.dir.join(format!("p{index:06}.pack"));
            // A pack of this index is listed by no manifest (indices follow the listed ones, and what a
            // crash left unlisted was removed when the store was opened): truncating it loses nothing.
            let file = super::safefs::create_write(&path)?;
            s.open = Some((file, path, index, 0));
        }
        let Some((file, path, index, len)) = s.open.as_mut() else {
            return Err(Error::internal("no open pack"));
        };
        let offset = *len;
        if let Err(e) = file.write_all(bytes) {
            // The pack's tail is in an unknown state: never append to it again.
            let err = Error::io(&*path, e);
            s.open = None;
            return Err(err);
        }
        *len += bytes.len() as u64;
        Ok(format!("{}/p{:06}.pack#{offset}+{}", self.rel, *index, bytes.len()))
    }
}

/// The packs a store has opened for reading, each once. The store forgets them whenever it removes files
/// or starts a generation (whose folder may have held removed ones), so a handle is always the file its
/// name means.
#[derive(Default)]
pub struct Packs {
    open: Mutex<HashMap<PathBuf, Arc<File>>>,
}

impl Packs {
    /// Close every pack: before anything is removed from the store, or a generation's folder is (re)made,
    /// so that no handle outlives the file its name meant.
    pub fn forget(&self) {
        self.open.lock().unwrap_or_else(|e| e.into_inner()).clear();
    }

    /// `loc` with its pack opened (or taken from those already open); a whole file is left as it is.
    pub fn attach(&self, mut loc: Located) -> Result<Located> {
        if loc.member.is_none() {
            return Ok(loc);
        }
        let mut open = self.open.lock().unwrap_or_else(|e| e.into_inner());
        let file = match open.get(&loc.path) {
            Some(f) => f.clone(),
            None => {
                let f = Arc::new(super::safefs::open_read(&loc.path)?);
                open.insert(loc.path.clone(), f.clone());
                f
            }
        };
        loc.pack = Some(file);
        Ok(loc)
    }
}

/// Read a member's bytes (whole, at most [`MAX_MEMBER_LEN`]); a pack that ends before the member is
/// truncated.
pub fn read_member(loc: &Located, m: Member) -> Result<Vec<u8>> {
    use std::os::unix::fs::FileExt;
    let shown = loc.display_path();
    if m.len > MAX_MEMBER_LEN || m.offset.checked_add(m.len).is_none() {
        return Err(Error::corrupt(
            shown,
            format!("a pack member of {} bytes is past the largest one written", m.len),
        ));
    }
    let opened;
    let file = match &loc.pack {
        Some(f) => f.as_ref(),
        None => {
            opened = super::safefs::open_read(&loc.path)?;
            &opened
        }
    };
    let mut buf = vec![0u8; m.len as usize];
    match file.read_exact_at(&mut buf, m.offset) {
        Ok(()) => Ok(buf),
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => Err(Error::corrupt(
            shown,
            "the pack ends before the member does (truncated?)",
        )),
        Err(e) => Err(Error::io(&loc.path, e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn member_names_parse_only_in_their_one_spelling() {
        assert_eq!(parse("g0001/m000003.geom"), Some(("g0001/m000003.geom", None)));
        assert_eq!(
            parse("g0001/p000002.pack#96+812"),
            Some(("g0001/p000002.pack", Some(Member { offset: 96, len: 812 })))
        );
        assert_eq!(
            parse("g0001/p000002.pack#0+5"),
            Some(("g0001/p000002.pack", Some(Member { offset: 0, len: 5 })))
        );
        for bad in [
            "g0001/p000002.pack#096+812",
            "g0001/p000002.pack#96+",
            "g0001/p000002.pack#+5",
            "g0001/p000002.pack#-1+5",
            "g0001/p000002.pack#1+5+6",
            "g0001/p000002.pack#18446744073709551616+1",
            "g0001/m000002.geom#0+5",
            "g0001/p02.pack#0+5",
        ] {
            assert_eq!(parse(bad), None, "{bad}");
        }
        assert_eq!(file_of("g0001/p000002.pack#96+812"), "g0001/p000002.pack");
        assert_eq!(pack_index("g0001/p000012.pack#96+812"), Some(12));
        assert_eq!(pack_index("g0001/m000012.geom"), None);
    }

    #[test]
    fn members_are_appended_after_the_listed_packs_and_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let p = Packer::new(dir.path(), "g0002", ["g0002/p000004.pack#0+3", "g0002/m000001.geom"]);
        let a = p.append(b"abc").unwrap();
        let b = p.append(b"defgh").unwrap();
        assert_eq!(a, "g0002/p000005.pack#0+3");
        assert_eq!(b, "g0002/p000005.pack#3+5");
        let at = |rel: &str| {
            let (_, m) = parse(rel).unwrap();
            let loc = Located {
                path: dir.path().join("p000005.pack"),
                member: m,
                pack: None,
            };
            read_member(&loc, m.unwrap())
        };
        assert_eq!(at(&b).unwrap(), b"defgh");
        let past = at("g0002/p000005.pack#6+3").unwrap_err().to_string();
        assert!(
            past.contains("p000005.pack#6+3") && past.contains("truncated"),
            "{past}"
        );
    }
}
