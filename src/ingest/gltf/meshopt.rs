//! EXT_meshopt_compression (Khronos extension repository, `extensions/2.0/Vendor/EXT_meshopt_compression`):
//! buffer views whose bytes are meshoptimizer's vertex or index codec output, with a filter
//! (octahedral normals, quaternions, exponent/mantissa floats) applied after decoding. gltfpack `-c`/`-cc`
//! and `gltf-transform meshopt` write them.
//!
//! A compressed view names its compressed bytes in its extension (`buffer`, `byteOffset`, `byteLength`)
//! and the decoded layout (`count`, `byteStride`, `mode`, `filter`); the view's own `buffer` is usually a
//! *fallback* buffer that holds nothing (its extension says `"fallback": true`, and it has no data in the
//! file). Such views are decoded once, when the asset is opened, into memory that the import charges
//! against `--memory-limit`, and accessors then read them as any other view. The compressed form is
//! always the one read; a buffer marked as a fallback is never resolved or read (gltfpack leaves it
//! without data), and one not marked so is resolved as usual.
//!
//! The decoders are meshoptimizer-rs's checked EXT helper, which validates the stream against the
//! declared layout (a corrupt or truncated stream is an error naming the view, never a panic).

use std::path::Path;

use meshoptimizer_rs::codec::{BufferView, Filter, Mode};
use serde_json::Value;

use crate::error::{Error, Result};

/// The extension's name.
pub(super) const EXT: &str = "EXT_meshopt_compression";

/// One compressed buffer view.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct Compressed {
    /// Where the compressed bytes are: buffer, offset, length.
    pub buffer: usize,
    pub offset: usize,
    pub length: usize,
    /// The decoded layout.
    pub count: usize,
    pub stride: usize,
    pub mode: Mode,
    pub filter: Filter,
}

/// What the file's JSON says about the extension: per buffer view its compressed form, and per buffer
/// whether it is a fallback (never read).
#[derive(Clone, Debug, Default)]
pub(super) struct Plan {
    pub views: Vec<Option<Compressed>>,
    pub fallback: Vec<bool>,
}

impl Plan {
    /// Read the extension's objects from the asset's JSON (`None` if no view uses it). Each field is
    /// checked for type and range here; the bytes are checked when decoded.
    pub(super) fn of(path: &Path, doc: &Value) -> Result<Option<Plan>> {
        let ext = |o: &Value| o.get("extensions").and_then(|e| e.get(EXT)).cloned();
        let arr = |k: &str| doc.get(k).and_then(Value::as_array).cloned().unwrap_or_default();
        let fallback: Vec<bool> = arr("buffers")
            .iter()
            .map(|b| {
                ext(b)
                    .and_then(|e| e.get("fallback").and_then(Value::as_bool))
                    .unwrap_or(false)
            })
            .collect();
        let mut any = false;
        let mut views = Vec::new();
        for (i, v) in arr("bufferViews").iter().enumerate() {
            let Some(e) = ext(v) else {
                views.push(None);
                continue;
            };
            any = true;
            let bad = |what: &str| Error::parse(path, None, format!("buffer view {i}: {EXT} {what}"));
            let int = |k: &str, required: bool| -> Result<usize> {
                match e.get(k) {
                    None if !required => Ok(0),
                    None => Err(bad(&format!("has no '{k}'"))),
                    Some(x) => x
                        .as_u64()
                        .and_then(|x| usize::try_from(x).ok())
                        .ok_or_else(|| bad(&format!("'{k}' is not a non-negative integer: {x}"))),
                }
            };
            let name = |k: &str, default: &str| -> Result<String> {
                match e.get(k) {
                    None => Ok(default.to_string()),
                    Some(Value::String(s)) => Ok(s.clone()),
                    Some(x) => Err(bad(&format!("'{k}' is not a string: {x}"))),
                }
            };
            let mode_name = name("mode", "")?;
            let mode = Mode::parse(&mode_name).map_err(|_| bad(&format!("has an unknown mode '{mode_name}'")))?;
            let filter_name = name("filter", "NONE")?;
            let filter =
                Filter::parse(&filter_name).map_err(|_| bad(&format!("has an unknown filter '{filter_name}'")))?;
            views.push(Some(Compressed {
                buffer: int("buffer", true)?,
                offset: int("byteOffset", false)?,
                length: int("byteLength", true)?,
                count: int("count", true)?,
                stride: int("byteStride", true)?,
                mode,
                filter,
            }));
        }
        Ok(any.then_some(Plan { views, fallback }))
    }

    /// Bytes the decoded views take in memory.
    pub(super) fn decoded_bytes(&self) -> u64 {
        self.views
            .iter()
            .flatten()
            .map(|c| c.count as u64 * c.stride as u64)
            .sum()
    }
}

/// Decode view `view` (described by `c`) from `source`, the bytes of its compressed buffer.
pub(super) fn decode(path: &Path, view: usize, c: &Compressed, source: &[u8]) -> Result<Vec<u8>> {
    let bad = |what: String| Error::parse(path, None, format!("buffer view {view}: {EXT}: {what}"));
    let bytes = c
        .offset
        .checked_add(c.length)
        .and_then(|end| source.get(c.offset..end))
        .ok_or_else(|| {
            bad(format!(
                "{} compressed bytes at byteOffset {} do not fit in buffer {} ({} bytes)",
                c.length,
                c.offset,
                c.buffer,
                source.len()
            ))
        })?;
    let layout = BufferView::new(c.mode, c.filter, c.count, c.stride).map_err(|e| {
        bad(format!(
            "{:?} of {} elements of {} bytes: {e:?}",
            c.mode, c.count, c.stride
        ))
    })?;
    let mut workspace = meshoptimizer_rs::Workspace::new(meshoptimizer_rs::Limits {
        max_bytes: usize::MAX,
        max_work: u64::MAX,
    });
    layout
        .decode(bytes, &mut workspace)
        .map_err(|e| bad(format!("the compressed stream does not decode ({e:?})")))
}
