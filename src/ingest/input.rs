//! How importers reach the files of a scene: the scene file itself and the files it names (glTF buffer
//! URIs, OBJ `mtllib`).
//!
//! Two rules, for every importer:
//! - A name read from a scene file is resolved by [`resolve_uri`] against the scene's folder and must not
//!   leave it: `../x`, `/etc/passwd`, their percent-encoded forms (`%2e%2e/`, `%2F`) and symbolic links
//!   that point outside are refused with an error naming the URI, unless the user opts in
//!   ([`super::ImportOptions::allow_outside_paths`], `--allow-outside-paths`).
//! - Only regular files are opened ([`open_regular`]): a FIFO would block the import forever and a device
//!   or a folder gives no scene, so these are refused by name before they are opened. The file is
//!   opened without blocking and checked again once open, so a file swapped for a FIFO in between is
//!   refused too.

use std::fs::File;
use std::path::{Component, Path, PathBuf};

use memmap2::Mmap;

use crate::error::{Error, IoContext, Result};

/// Why a name read from a scene file is not read: a sentence about the name, for the caller to prefix
/// with the file and what refers to it ([`UriError::at`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UriError {
    pub msg: String,
    /// The name is well-formed but of a kind meshlight does not read (a URI scheme).
    pub unsupported: bool,
    /// The name leads outside the scene's folder, which only an explicit request allows.
    pub outside: bool,
}

impl UriError {
    fn new(msg: String) -> UriError {
        UriError {
            msg,
            unsupported: false,
            outside: false,
        }
    }

    /// The error for `file`, where `what` (e.g. "buffer 2") names the reference.
    pub fn at(self, file: &Path, what: &str) -> Error {
        self.at_line(file, None, what)
    }

    /// The error for `file` at `line` of a text format.
    pub fn at_line(self, file: &Path, line: Option<u64>, what: &str) -> Error {
        let msg = format!("{what}: {}", self.msg);
        if self.unsupported {
            Error::unsupported(file, msg)
        } else if self.outside {
            Error::refused(file, line, msg).with_hint(crate::error::Hint::AllowOutsidePaths)
        } else if let Some(l) = line {
            Error::parse_line(file, l, msg)
        } else {
            Error::parse(file, None, msg)
        }
    }
}

impl std::fmt::Display for UriError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.msg)
    }
}

/// The folder a scene's relative names are resolved against: the folder of the scene file as given.
pub fn scene_dir(scene: &Path) -> PathBuf {
    match scene.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Resolve `uri`, a reference read from a scene file in `scene_dir` (a relative path, percent-encoded as
/// RFC 3986 says), to the file it names.
///
/// Unless `allow_outside` is set, the file must lie inside `scene_dir`: absolute paths and `..` that leave
/// it are refused, and where the file exists its canonical path (symbolic links followed) must lie
/// inside the canonical `scene_dir` too. URIs with a scheme (`http:`, `file:`, ...) are refused always;
/// `data:` URIs are the caller's to decode. The error is a sentence about the URI, for the caller to
/// prefix with the file and what refers to it.
pub fn resolve_uri(scene_dir: &Path, uri: &str, allow_outside: bool) -> std::result::Result<PathBuf, UriError> {
    // A scheme is letters, digits, '+', '-', '.' before the first ':', and comes before any '/'.
    let scheme = uri.split_once(':').map(|(s, _)| s).filter(|s| {
        !s.is_empty()
            && !s.contains('/')
            && s.starts_with(|c: char| c.is_ascii_alphabetic())
            && s.chars().all(|c| c.is_ascii_alphanumeric() || "+-.".contains(c))
    });
    if let Some(s) = scheme {
        return Err(UriError {
            msg: format!("URI '{uri}' has scheme '{s}:'; meshlight reads relative file paths and data URIs"),
            unsupported: true,
            outside: false,
        });
    }
    let bytes = percent_decode(uri);
    if bytes.is_empty() || bytes.contains(&0) {
        return Err(UriError::new(format!(
            "URI '{uri}' does not decode to a valid file name"
        )));
    }
    let rel = bytes_to_path(bytes)
        .ok_or_else(|| UriError::new(format!("URI '{uri}' does not decode to a valid file name")))?;
    resolve_name(scene_dir, &rel, &format!("URI '{uri}'"), allow_outside)
}

/// Resolve `name`, a plain file name read from a scene file in `scene_dir` (OBJ's `mtllib`: no scheme, no
/// percent-encoding), as [`resolve_uri`] does.
pub fn resolve_path(scene_dir: &Path, name: &str, allow_outside: bool) -> std::result::Result<PathBuf, UriError> {
    if name.is_empty() || name.contains('\0') {
        return Err(UriError::new(format!("'{name}' is not a valid file name")));
    }
    resolve_name(scene_dir, Path::new(name), &format!("'{name}'"), allow_outside)
}

/// `rel` (shown as `shown` in messages) against `scene_dir`, kept inside it unless `allow_outside`.
fn resolve_name(
    scene_dir: &Path,
    rel: &Path,
    shown: &str,
    allow_outside: bool,
) -> std::result::Result<PathBuf, UriError> {
    let joined = scene_dir.join(rel);
    if allow_outside {
        return Ok(joined);
    }
    let outside = |to: &Path| UriError {
        outside: true,
        ..UriError::new(format!(
            "{shown} names '{}', outside the scene's folder '{}'; meshlight reads only files inside it",
            to.display(),
            scene_dir.display()
        ))
    };
    let root = scene_dir.canonicalize().map_err(|e| {
        UriError::new(format!(
            "cannot resolve the scene's folder '{}': {e}",
            scene_dir.display()
        ))
    })?;
    // First by the name alone, so that a file outside is refused whether or not it exists.
    let lexical = normalize(&root.join(rel));
    if !lexical.starts_with(&root) {
        return Err(outside(&lexical));
    }
    // Then by what the name leads to, symbolic links followed (a missing file is the opener's to report).
    match joined.canonicalize() {
        Ok(real) if real.starts_with(&root) => Ok(real),
        Ok(real) => Err(outside(&real)),
        Err(_) => Ok(joined),
    }
}

/// `path` with `.` and `..` components removed lexically (a `..` at the root stays at the root).
fn normalize(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            c => out.push(c),
        }
    }
    out
}

/// Decode `%XX` escapes; a `%` not followed by two hex digits is kept as it is.
pub fn percent_decode(s: &str) -> Vec<u8> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = b.get(i + 1..i + 3).and_then(|h| std::str::from_utf8(h).ok());
            if let Some(v) = hex.and_then(|h| u8::from_str_radix(h, 16).ok()) {
                out.push(v);
                i += 3;
                continue;
            }
        }
        out.push(b[i]);
        i += 1;
    }
    out
}

#[cfg(unix)]
fn bytes_to_path(b: Vec<u8>) -> Option<PathBuf> {
    use std::os::unix::ffi::OsStringExt;
    Some(PathBuf::from(std::ffi::OsString::from_vec(b)))
}

#[cfg(not(unix))]
fn bytes_to_path(b: Vec<u8>) -> Option<PathBuf> {
    String::from_utf8(b).ok().map(PathBuf::from)
}

/// What kind of file `m` describes, for "is not a regular file (it is a FIFO)".
fn kind(m: &std::fs::Metadata) -> &'static str {
    let t = m.file_type();
    if t.is_dir() {
        return "a folder";
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_char_device() || t.is_block_device() {
            return "a device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    "not a file"
}

fn not_regular(path: &Path, m: &std::fs::Metadata) -> Error {
    Error::refused(
        path,
        None,
        format!(
            "is not a regular file (it is {}); meshlight reads only regular files",
            kind(m)
        ),
    )
}

/// Open `path` for reading if it is a regular file (symbolic links followed); a FIFO, a device, a socket
/// or a folder is an error saying so, and is never opened in a way that could block.
pub fn open_regular(path: &Path) -> Result<File> {
    let m = std::fs::metadata(path).at(path)?;
    if !m.is_file() {
        return Err(not_regular(path, &m));
    }
    let mut o = std::fs::OpenOptions::new();
    o.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        // Should the file have been replaced by a FIFO since the check, opening it does not wait for a
        // writer; on a regular file the flag changes nothing.
        o.custom_flags(libc::O_NONBLOCK);
    }
    let f = o.open(path).at(path)?;
    let m = f.metadata().at(path)?;
    if !m.is_file() {
        return Err(not_regular(path, &m));
    }
    Ok(f)
}

/// Map `path` for reading if it is a regular file ([`open_regular`]).
pub fn map_regular(path: &Path) -> Result<Mmap> {
    // Every read checks against the lengths taken at open time, so a file another program changes while
    // it is mapped gives at worst wrong geometry or an error (see util::mmap for truncation).
    crate::util::mmap::map_open(&open_regular(path)?, path)
}

/// The media type an image's bytes show, from their signature.
pub fn sniff_mime(head: &[u8]) -> Option<&'static str> {
    Some(match head {
        [0x89, b'P', b'N', b'G', ..] => "image/png",
        [0xFF, 0xD8, 0xFF, ..] => "image/jpeg",
        [b'R', b'I', b'F', b'F', _, _, _, _, b'W', b'E', b'B', b'P', ..] => "image/webp",
        [0xAB, b'K', b'T', b'X', b' ', b'2', b'0', ..] => "image/ktx2",
        [b'D', b'D', b'S', b' ', ..] => "image/vnd-ms.dds",
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_inside_the_folder_resolve_and_names_outside_are_refused() {
        let d = tempfile::tempdir().unwrap();
        let scene = d.path().join("scene");
        std::fs::create_dir_all(scene.join("sub")).unwrap();
        std::fs::write(scene.join("a b.bin"), b"x").unwrap();
        std::fs::write(scene.join("sub/c.bin"), b"x").unwrap();
        std::fs::write(d.path().join("secret.bin"), b"x").unwrap();
        std::os::unix::fs::symlink(d.path().join("secret.bin"), scene.join("link.bin")).unwrap();
        std::os::unix::fs::symlink(d.path(), scene.join("up")).unwrap();
        let root = scene.canonicalize().unwrap();
        assert_eq!(resolve_uri(&scene, "a%20b.bin", false).unwrap(), root.join("a b.bin"));
        assert_eq!(
            resolve_uri(&scene, "sub/../sub/c.bin", false).unwrap(),
            root.join("sub/c.bin")
        );
        assert_eq!(
            resolve_uri(&scene, "./missing.bin", false).unwrap(),
            scene.join("./missing.bin")
        );
        for bad in [
            "../secret.bin",
            "%2e%2e/secret.bin",
            "..%2Fsecret.bin",
            "sub/../../secret.bin",
            "link.bin",
            "up/secret.bin",
            "up/scene/../secret.bin",
            "../missing.bin",
            "/etc/passwd",
            "%2Fetc%2Fpasswd",
            "..",
        ] {
            let e = resolve_uri(&scene, bad, false).unwrap_err().msg;
            assert!(
                e.contains(&format!("URI '{bad}'")) && e.contains("outside"),
                "{bad}: {e}"
            );
        }
        for bad in ["file:///etc/passwd", "http://example.com/x.bin", "FILE:x"] {
            let e = resolve_uri(&scene, bad, false).unwrap_err();
            assert!(e.unsupported && e.msg.contains("scheme"), "{bad}");
        }
        for bad in ["", "a%00b"] {
            assert!(
                resolve_uri(&scene, bad, false)
                    .unwrap_err()
                    .msg
                    .contains("valid file name"),
                "{bad}"
            );
        }
        // OBJ names are plain paths: no decoding, no scheme.
        assert_eq!(resolve_path(&scene, "a b.bin", false).unwrap(), root.join("a b.bin"));
        assert!(resolve_path(&scene, "%2e%2e/secret.bin", false).is_ok());
        assert!(resolve_path(&scene, "../secret.bin", false)
            .unwrap_err()
            .msg
            .contains("'../secret.bin' names"));
        assert!(resolve_path(&scene, "/etc/passwd", false)
            .unwrap_err()
            .msg
            .contains("outside"));
        // Opting in reads what the name says.
        assert_eq!(
            resolve_uri(&scene, "../secret.bin", true).unwrap(),
            scene.join("../secret.bin")
        );
        assert_eq!(
            resolve_uri(&scene, "/etc/passwd", true).unwrap(),
            PathBuf::from("/etc/passwd")
        );
    }

    #[test]
    fn only_regular_files_are_opened() {
        let d = tempfile::tempdir().unwrap();
        let fifo = d.path().join("fifo");
        assert!(std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success());
        for (p, what) in [
            (fifo.as_path(), "a FIFO"),
            (d.path(), "a folder"),
            (Path::new("/dev/null"), "a device"),
        ] {
            let e = open_regular(p).unwrap_err().to_string();
            assert!(e.contains("is not a regular file") && e.contains(what), "{e}");
            assert!(e.starts_with(&p.display().to_string()), "{e}");
        }
        std::fs::write(d.path().join("f"), b"x").unwrap();
        assert!(open_regular(&d.path().join("f")).is_ok());
        assert!(map_regular(&d.path().join("f")).is_ok());
    }
}
