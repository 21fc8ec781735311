//! The built-in demo: the paper's figure 1 situation (a visible mesh, and a mesh outside the camera's view
//! whose shadow falls into it), generated, stored and exported.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::Result;

/// What the demo made.
#[derive(Clone, Debug, Serialize)]
pub struct DemoReport {
    pub dir: PathBuf,
    pub files: Vec<PathBuf>,
}

impl DemoReport {
    /// The report as text.
    pub fn text(&self) -> String {
        let mut s = format!("demo in {}\n", self.dir.display());
        for f in &self.files {
            s += &format!("  wrote {}\n", f.display());
        }
        s
    }
}

/// Run the demo into `dir`.
pub fn run(dir: &Path, _memory_limit: u64, _quiet: bool) -> Result<DemoReport> {
    Err(crate::Error::usage(format!(
        "{}: the demo is not built yet",
        dir.display()
    )))
}
