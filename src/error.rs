//! Typed errors: one crate [`Error`] whose variants are the kinds of failure, each its own type.
//!
//! | kind | type | what it means | exit |
//! |---|---|---|---|
//! | `input` | [`InputError`] | a scene file cannot be used: it does not parse, uses what meshlight does not read, holds a bad mesh, or names a file meshlight will not open | 2 |
//! | `store` | [`StoreError`] | a store or job is damaged, of another version, busy, or in the wrong state for the request | 2 |
//! | `memory` | [`MemoryError`] | work that cannot fit in the memory limit | 2 |
//! | `usage` | [`UsageError`] | a request that cannot be done as asked: a setting out of range, a path meshlight will not write | 2 |
//! | `io` | [`Error::Io`] | the operating system refused (permissions, a full disk, a missing file) | 2 |
//! | `internal` | [`Error::Internal`] | a bug or a limit of this build | 70 |
//!
//! A failure of one mesh in a batch is not an `Error` of the command: the mesh is skipped and reported,
//! and the command exits 1 ([`EXIT_PARTIAL`]).
//!
//! Every error that comes from a file names the file, and where known the chunk, line or byte offset.
//! Library messages say what is wrong in the library's terms: a setting is a [`Setting`], a way out is a
//! [`Hint`]. The command line names its flags for both; nothing below `main.rs` knows a flag's spelling.

use std::path::{Path, PathBuf};

/// The crate's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// The exit code of a command that finished but skipped some meshes (a per-mesh failure).
pub const EXIT_PARTIAL: u8 = 1;

/// Everything that can go wrong in meshlight.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Input(#[from] InputError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Memory(#[from] MemoryError),
    #[error(transparent)]
    Usage(#[from] UsageError),
    /// An operating-system error on a file or directory.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A bug, or a limit of this build no input should reach.
    #[error("internal error: {0}")]
    Internal(String),
}

/// A scene file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// The file does not parse: the file, the line (text formats) or byte offset, and what is wrong.
    #[error("{}{}: {msg}", path.display(), line_or_offset(line, offset))]
    Parse {
        path: PathBuf,
        line: Option<u64>,
        offset: Option<u64>,
        msg: String,
    },
    /// A valid file using a feature meshlight does not support (named in the message).
    #[error("{}: unsupported: {msg}", path.display())]
    Unsupported { path: PathBuf, msg: String },
    /// A mesh whose data is invalid (NaN positions, indices out of range, ...).
    #[error("mesh '{mesh}': {msg}")]
    Mesh { mesh: String, msg: String },
    /// A file the scene names that meshlight will not open (outside the scene's folder, not a regular file).
    #[error("{}{}: {msg}", path.display(), line_or_offset(line, &None))]
    Refused {
        path: PathBuf,
        line: Option<u64>,
        msg: String,
        hint: Option<Hint>,
    },
}

/// A store or job that cannot serve the request.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// A store file is damaged: truncated, a flipped bit, a wrong magic, inconsistent tables.
    #[error("{}: corrupt{}: {msg}", path.display(), where_(chunk, offset))]
    Corrupt {
        path: PathBuf,
        chunk: Option<u64>,
        offset: Option<u64>,
        msg: String,
    },
    /// A store file written by a format version this build does not read.
    #[error("{}: unsupported format version {found} (this build reads version {supported})", path.display())]
    Version { path: PathBuf, found: u32, supported: u32 },
    /// Another process holds the store or job.
    #[error("{}: busy: {why}", path.display())]
    Busy { path: PathBuf, why: String },
    /// The store holds what the request cannot use: no such generation, no importance yet, results of
    /// generations that do not match.
    #[error("{msg}")]
    State { msg: String, hint: Option<Hint> },
}

/// Work that cannot fit in the memory limit.
#[derive(Debug, thiserror::Error)]
#[error("{what} needs {needed} bytes of memory, more than the memory limit of {limit} bytes")]
pub struct MemoryError {
    pub what: String,
    pub needed: u64,
    pub limit: u64,
    pub hint: Option<Hint>,
}

/// A request that cannot be done as asked.
#[derive(Debug, thiserror::Error)]
#[error("{}{msg}", setting.map(|s| format!("{}: ", s.name())).unwrap_or_default())]
pub struct UsageError {
    /// The setting that is wrong, where one is.
    pub setting: Option<Setting>,
    pub msg: String,
    pub hint: Option<Hint>,
}

/// A setting of a library call, which a front end maps to its own spelling (a flag, a field).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Setting {
    Reduction,
    ProxyReduction,
    Iterations,
    Width,
    Height,
    ReportSamples,
    Samples,
    Passes,
    Threads,
    Generation,
    Detail,
    Size,
    MeshVertices,
    Camera,
}

impl Setting {
    /// The setting in words.
    pub fn name(self) -> &'static str {
        match self {
            Setting::Reduction => "reduction",
            Setting::ProxyReduction => "proxy reduction",
            Setting::Iterations => "iterations",
            Setting::Width => "width",
            Setting::Height => "height",
            Setting::ReportSamples => "report samples per pixel",
            Setting::Samples => "samples per pixel",
            Setting::Passes => "refinement passes",
            Setting::Threads => "threads",
            Setting::Generation => "generation",
            Setting::Detail => "detail",
            Setting::Size => "size",
            Setting::MeshVertices => "vertices per mesh",
            Setting::Camera => "camera",
        }
    }
}

/// A way out of an error that a front end can offer in its own terms.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hint {
    /// Replacing what is there must be asked for.
    Force,
    /// Reading files outside the scene's folder must be asked for.
    AllowOutsidePaths,
    /// Gather importance first, on the given generation or the latest.
    GatherImportance(Option<u32>),
    /// Reduce first.
    Reduce,
    /// Pre-decimate further, or allow more memory.
    SmallerProxy,
}

impl std::fmt::Display for Hint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Hint::Force => f.write_str("replacing it must be asked for"),
            Hint::AllowOutsidePaths => f.write_str("reading it must be allowed"),
            Hint::GatherImportance(Some(g)) => write!(f, "gather importance on generation {g} first"),
            Hint::GatherImportance(None) => f.write_str("gather importance first"),
            Hint::Reduce => f.write_str("reduce first"),
            Hint::SmallerProxy => f.write_str("pre-decimate further, or allow more memory"),
        }
    }
}

/// The kind of an error: what a script branches on, and the exit code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Input,
    Store,
    Memory,
    Usage,
    Io,
    Internal,
}

impl Kind {
    /// The kind as one word, for machine-readable reports (`--json`).
    pub fn name(self) -> &'static str {
        match self {
            Kind::Input => "input",
            Kind::Store => "store",
            Kind::Memory => "memory",
            Kind::Usage => "usage",
            Kind::Io => "io",
            Kind::Internal => "internal",
        }
    }

    /// The exit code of a command that fails with this kind of error: 2 (as for a usage error) for what
    /// the user can act on, 70 (`EX_SOFTWARE` of sysexits.h) for a bug.
    pub fn exit_code(self) -> u8 {
        match self {
            Kind::Internal => 70,
            _ => 2,
        }
    }
}

fn where_(chunk: &Option<u64>, offset: &Option<u64>) -> String {
    match (chunk, offset) {
        (Some(c), Some(o)) => format!(" (chunk {c}, byte offset {o})"),
        (Some(c), None) => format!(" (chunk {c})"),
        (None, Some(o)) => format!(" (byte offset {o})"),
        (None, None) => String::new(),
    }
}

fn line_or_offset(line: &Option<u64>, offset: &Option<u64>) -> String {
    match (line, offset) {
        (Some(l), _) => format!(":{l}"),
        (None, Some(o)) => format!(" (byte offset {o})"),
        (None, None) => String::new(),
    }
}

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.as_ref().to_path_buf(),
            source,
        }
    }

    /// A corrupt store file.
    pub fn corrupt(path: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        StoreError::Corrupt {
            path: path.as_ref().to_path_buf(),
            chunk: None,
            offset: None,
            msg: msg.into(),
        }
        .into()
    }

    /// A corrupt chunk of a store file.
    pub fn corrupt_chunk(path: impl AsRef<Path>, chunk: u64, offset: u64, msg: impl Into<String>) -> Self {
        StoreError::Corrupt {
            path: path.as_ref().to_path_buf(),
            chunk: Some(chunk),
            offset: Some(offset),
            msg: msg.into(),
        }
        .into()
    }

    /// A store file of another format version.
    pub fn version(path: impl AsRef<Path>, found: u32, supported: u32) -> Self {
        StoreError::Version {
            path: path.as_ref().to_path_buf(),
            found,
            supported,
        }
        .into()
    }

    /// A store or job another process holds.
    pub fn busy(path: impl AsRef<Path>, why: impl Into<String>) -> Self {
        StoreError::Busy {
            path: path.as_ref().to_path_buf(),
            why: why.into(),
        }
        .into()
    }

    /// A store in the wrong state for the request.
    pub fn state(msg: impl Into<String>) -> Self {
        StoreError::State {
            msg: msg.into(),
            hint: None,
        }
        .into()
    }

    /// A parse error in a scene file, at a line of a text format.
    pub fn parse_line(path: impl AsRef<Path>, line: u64, msg: impl Into<String>) -> Self {
        InputError::Parse {
            path: path.as_ref().to_path_buf(),
            line: Some(line),
            offset: None,
            msg: msg.into(),
        }
        .into()
    }

    /// A parse error in a scene file, at a byte offset of a binary format (or nowhere in particular).
    pub fn parse(path: impl AsRef<Path>, offset: Option<u64>, msg: impl Into<String>) -> Self {
        InputError::Parse {
            path: path.as_ref().to_path_buf(),
            line: None,
            offset,
            msg: msg.into(),
        }
        .into()
    }

    /// An unsupported feature of a scene file.
    pub fn unsupported(path: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        InputError::Unsupported {
            path: path.as_ref().to_path_buf(),
            msg: msg.into(),
        }
        .into()
    }

    /// A file named by the scene file `path` (at `line` of a text format) that meshlight will not open.
    pub fn refused(path: impl AsRef<Path>, line: Option<u64>, msg: impl Into<String>) -> Self {
        InputError::Refused {
            path: path.as_ref().to_path_buf(),
            line,
            msg: msg.into(),
            hint: None,
        }
        .into()
    }

    /// Invalid mesh data.
    pub fn mesh(mesh: impl Into<String>, msg: impl Into<String>) -> Self {
        InputError::Mesh {
            mesh: mesh.into(),
            msg: msg.into(),
        }
        .into()
    }

    /// Work named `what` that needs `needed` bytes where the limit is `limit`.
    pub fn memory(what: impl Into<String>, needed: u64, limit: u64) -> Self {
        MemoryError {
            what: what.into(),
            needed,
            limit,
            hint: None,
        }
        .into()
    }

    /// A request that cannot be done as asked.
    pub fn usage(msg: impl Into<String>) -> Self {
        UsageError {
            setting: None,
            msg: msg.into(),
            hint: None,
        }
        .into()
    }

    /// A setting out of its range: `msg` says what it must be.
    pub fn invalid(setting: Setting, msg: impl Into<String>) -> Self {
        UsageError {
            setting: Some(setting),
            msg: msg.into(),
            hint: None,
        }
        .into()
    }

    /// A bug or a limit of this build.
    pub fn internal(msg: impl Into<String>) -> Self {
        Error::Internal(msg.into())
    }

    /// The same error with a way out, where its kind carries one.
    pub fn with_hint(mut self, h: Hint) -> Self {
        match &mut self {
            Error::Usage(UsageError { hint, .. })
            | Error::Memory(MemoryError { hint, .. })
            | Error::Input(InputError::Refused { hint, .. })
            | Error::Store(StoreError::State { hint, .. }) => *hint = Some(h),
            _ => {}
        }
        self
    }

    /// The way out, if the error offers one.
    pub fn hint(&self) -> Option<Hint> {
        match self {
            Error::Usage(UsageError { hint, .. })
            | Error::Memory(MemoryError { hint, .. })
            | Error::Input(InputError::Refused { hint, .. })
            | Error::Store(StoreError::State { hint, .. }) => *hint,
            _ => None,
        }
    }

    /// The kind of error.
    pub fn kind(&self) -> Kind {
        match self {
            Error::Input(_) => Kind::Input,
            Error::Store(_) => Kind::Store,
            Error::Memory(_) => Kind::Memory,
            Error::Usage(_) => Kind::Usage,
            Error::Io { .. } => Kind::Io,
            Error::Internal(_) => Kind::Internal,
        }
    }

    /// The file the error is about, where it names one.
    pub fn path(&self) -> Option<&Path> {
        match self {
            Error::Io { path, .. }
            | Error::Store(StoreError::Corrupt { path, .. })
            | Error::Store(StoreError::Version { path, .. })
            | Error::Store(StoreError::Busy { path, .. })
            | Error::Input(InputError::Parse { path, .. })
            | Error::Input(InputError::Unsupported { path, .. })
            | Error::Input(InputError::Refused { path, .. }) => Some(path),
            _ => None,
        }
    }
}

/// Attach a path to an `std::io::Result`.
pub trait IoContext<T> {
    /// Turn an I/O error into [`Error::Io`] naming `path`.
    fn at(self, path: impl AsRef<Path>) -> Result<T>;
}

impl<T> IoContext<T> for std::io::Result<T> {
    fn at(self, path: impl AsRef<Path>) -> Result<T> {
        self.map_err(|e| Error::io(path, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_has_its_exit_code_and_name() {
        let cases = [
            (Error::parse("a.obj", Some(3), "x"), Kind::Input, "input", 2),
            (Error::corrupt("s/MANIFEST", "x"), Kind::Store, "store", 2),
            (Error::state("no importance"), Kind::Store, "store", 2),
            (Error::memory("mesh 0", 10, 5), Kind::Memory, "memory", 2),
            (
                Error::invalid(Setting::Reduction, "must be in [0, 1)"),
                Kind::Usage,
                "usage",
                2,
            ),
            (Error::io("f", std::io::Error::other("x")), Kind::Io, "io", 2),
            (Error::internal("bvh too deep"), Kind::Internal, "internal", 70),
        ];
        for (e, kind, name, code) in cases {
            assert_eq!(e.kind(), kind, "{e}");
            assert_eq!(kind.name(), name);
            assert_eq!(kind.exit_code(), code, "{e}");
        }
    }

    #[test]
    fn library_messages_name_settings_not_flags() {
        let e = Error::invalid(Setting::ProxyReduction, "must be in [0, 1), not 1.5");
        assert_eq!(e.to_string(), "proxy reduction: must be in [0, 1), not 1.5");
        let e = Error::memory("mesh 0 'a'", 10, 5);
        assert_eq!(
            e.to_string(),
            "mesh 0 'a' needs 10 bytes of memory, more than the memory limit of 5 bytes"
        );
        let e = Error::usage("x: already holds a store").with_hint(Hint::Force);
        assert_eq!(e.to_string(), "x: already holds a store");
        assert_eq!(e.hint(), Some(Hint::Force));
        // A kind without a hint keeps none.
        assert_eq!(Error::internal("x").with_hint(Hint::Force).hint(), None);
    }
}
