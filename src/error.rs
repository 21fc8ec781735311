//! Typed errors for every subsystem, gathered in one crate [`Error`].
//!
//! Every error that comes from a file names the file, and where known the chunk, line or byte offset,
//! so that a user can find what is wrong without a debugger. The binary maps errors to exit codes.

use std::path::{Path, PathBuf};

/// The crate's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong in meshlight.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An operating-system error on a file or directory.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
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
    /// A scene file that cannot be parsed: the file, the line (text formats) or byte offset, and what is wrong.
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
    /// Work that cannot fit in the memory limit.
    #[error("{what} needs {needed} bytes of memory, more than --memory-limit {limit} bytes")]
    Memory { what: String, needed: u64, limit: u64 },
    /// A bad request from the user: options, arguments, a store in the wrong state.
    #[error("{0}")]
    Usage(String),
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
        Error::Corrupt {
            path: path.as_ref().to_path_buf(),
            chunk: None,
            offset: None,
            msg: msg.into(),
        }
    }

    /// A corrupt chunk of a store file.
    pub fn corrupt_chunk(path: impl AsRef<Path>, chunk: u64, offset: u64, msg: impl Into<String>) -> Self {
        Error::Corrupt {
            path: path.as_ref().to_path_buf(),
            chunk: Some(chunk),
            offset: Some(offset),
            msg: msg.into(),
        }
    }

    /// A parse error in a scene file, at a line of a text format.
    pub fn parse_line(path: impl AsRef<Path>, line: u64, msg: impl Into<String>) -> Self {
        Error::Parse {
            path: path.as_ref().to_path_buf(),
            line: Some(line),
            offset: None,
            msg: msg.into(),
        }
    }

    /// A parse error in a scene file, at a byte offset of a binary format (or nowhere in particular).
    pub fn parse(path: impl AsRef<Path>, offset: Option<u64>, msg: impl Into<String>) -> Self {
        Error::Parse {
            path: path.as_ref().to_path_buf(),
            line: None,
            offset,
            msg: msg.into(),
        }
    }

    /// An unsupported feature of a scene file.
    pub fn unsupported(path: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        Error::Unsupported {
            path: path.as_ref().to_path_buf(),
            msg: msg.into(),
        }
    }

    /// Invalid mesh data.
    pub fn mesh(mesh: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Mesh {
            mesh: mesh.into(),
            msg: msg.into(),
        }
    }

    /// A usage error.
    pub fn usage(msg: impl Into<String>) -> Self {
        Error::Usage(msg.into())
    }

    /// The kind of error as one word, for machine-readable reports (`--json`).
    pub fn kind(&self) -> &'static str {
        match self {
            Error::Io { .. } => "io",
            Error::Corrupt { .. } => "corrupt",
            Error::Version { .. } => "version",
            Error::Parse { .. } => "parse",
            Error::Unsupported { .. } => "unsupported",
            Error::Mesh { .. } => "mesh",
            Error::Memory { .. } => "memory",
            Error::Usage(_) => "usage",
        }
    }

    /// The file the error is about, where it names one.
    pub fn path(&self) -> Option<&Path> {
        match self {
            Error::Io { path, .. }
            | Error::Corrupt { path, .. }
            | Error::Version { path, .. }
            | Error::Parse { path, .. }
            | Error::Unsupported { path, .. } => Some(path),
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
