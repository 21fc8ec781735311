//! ply exporter (to be written).

use std::path::Path;

use super::ExportReport;
use crate::error::{Error, Result};
use crate::store::{Generation, Store};
use crate::util::Progress;

/// Write `generation` of `store` to `out`.
pub fn export(store: &Store, _generation: &Generation, out: &Path, _progress: &Progress) -> Result<ExportReport> {
    let _ = store;
    Err(Error::unsupported(out, "ply export is not implemented yet"))
}
