//! obj importer (to be written).

use std::path::Path;

use super::Sink;
use crate::error::{Error, Result};

/// Import `path` into `sink`.
pub fn import(path: &Path, _sink: &mut Sink) -> Result<()> {
    Err(Error::unsupported(path, "obj import is not implemented yet"))
}
