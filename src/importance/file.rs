//! Importance files: the raw accumulators of one mesh as a container of kind
//! [`FileKind::Importance2`] (normative spec: `format/importance.md`); files of store versions 1 and 2
//! (kind [`FileKind::Importance`]: `M_T` counted in u64, no `D_mean`) are still read.

use std::path::Path;

use bytemuck::Pod;
use serde::{Deserialize, Serialize};

use super::MeshImportance;
use crate::error::{Error, Result};
use crate::store::{meta, ContainerReader, ContainerWriter, FileKind, Finished, Located};

/// Stream of `V_T` (f64 per face).
pub const STREAM_VIEW: u32 = 0;
/// Stream of `E_T` (f64 per face).
pub const STREAM_IRRADIANCE: u32 = 1;
/// Stream of `M_T` (f64 per face; u64 in kind [`FileKind::Importance`]).
pub const STREAM_ESTIMATES: u32 = 2;
/// Stream of `S_T` (f64 per face).
pub const STREAM_SILHOUETTE: u32 = 3;
/// Stream of `C_T` (u64 per face), from store version 6; absent in files of earlier versions.
pub const STREAM_COUNTS: u32 = 4;

/// The metadata of an importance file (field order is the on-disk order).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImportanceMeta {
    pub mesh: u32,
    pub face_count: u64,
    pub iterations: u32,
    pub seed: u64,
    pub width: u32,
    pub height: u32,
    pub max_depth: u32,
    pub e_mean: f64,
    pub l_mean: f64,
    /// `ISS_M`.
    pub shadow: f64,
    /// `D_mean`.
    pub d_mean: f64,
}

/// The metadata of kind [`FileKind::Importance`] (store versions 1 and 2), still read.
#[derive(Deserialize)]
struct ImportanceMetaV1 {
    mesh: u32,
    face_count: u64,
    iterations: u32,
    seed: u64,
    width: u32,
    height: u32,
    max_depth: u32,
    e_mean: f64,
    l_mean: f64,
    shadow: f64,
}

impl From<ImportanceMetaV1> for ImportanceMeta {
    /// `D_mean` is `E_mean`: what those files' `ISS_M` was divided by.
    fn from(m: ImportanceMetaV1) -> ImportanceMeta {
        ImportanceMeta {
            mesh: m.mesh,
            face_count: m.face_count,
            iterations: m.iterations,
            seed: m.seed,
            width: m.width,
            height: m.height,
            max_depth: m.max_depth,
            e_mean: m.e_mean,
            l_mean: m.l_mean,
            shadow: m.shadow,
            d_mean: m.e_mean,
        }
    }
}

/// Write `m` to `path` (not fsynced: the commit that lists it does that). Returns the file's length.
pub fn write(path: &Path, m: &MeshImportance) -> Result<u64> {
    write_to(path, m, false).map(|f| f.len())
}

/// [`write()`], in memory while the container is small ([`crate::store::pack`]): it becomes `path`, or
/// bytes for a pack.
pub fn write_packable(path: &Path, m: &MeshImportance) -> Result<Finished> {
    write_to(path, m, true)
}

fn write_to(path: &Path, m: &MeshImportance, packable: bool) -> Result<Finished> {
    m.check().map_err(|e| {
        Error::internal(format!(
            "{}: cannot write importance of mesh {}: {e}",
            path.display(),
            m.mesh
        ))
    })?;
    let mut w = if packable {
        ContainerWriter::create_packable(path, FileKind::Importance2)?
    } else {
        ContainerWriter::create(path, FileKind::Importance2)?
    };
    w.write_stream(STREAM_VIEW, &m.view)?;
    w.write_stream(STREAM_IRRADIANCE, &m.irradiance)?;
    w.write_stream(STREAM_ESTIMATES, &m.estimates)?;
    w.write_stream(STREAM_SILHOUETTE, &m.silhouette)?;
    w.write_stream(STREAM_COUNTS, &m.counts)?;
    let md = ImportanceMeta {
        mesh: m.mesh,
        face_count: m.face_count() as u64,
        iterations: m.iterations,
        seed: m.seed,
        width: m.width,
        height: m.height,
        max_depth: m.max_depth,
        e_mean: m.e_mean,
        l_mean: m.l_mean,
        shadow: m.shadow,
        d_mean: m.d_mean,
    };
    w.finish_packed(&meta::encode(&md))
}

/// Read and check an importance file: the container, the metadata, exactly the four streams with
/// `face_count` elements each and the counts with as many or none (files of store version 5 and
/// earlier), every value finite and not negative, at least one iteration.
pub fn read(path: &Path) -> Result<MeshImportance> {
    read_located(&Located::file(path))
}

/// [`read`] of a file or a pack member.
pub fn read_located(loc: &Located) -> Result<MeshImportance> {
    let file = ContainerReader::open_located(loc, &[FileKind::Importance2, FileKind::Importance])?;
    let shown = file.path().to_path_buf();
    let path = shown.as_path();
    let legacy = file.kind() == FileKind::Importance;
    let md: ImportanceMeta = if legacy {
        meta::decode::<ImportanceMetaV1>(path, file.meta())?.into()
    } else {
        meta::decode(path, file.meta())?
    };
    let last = if legacy { STREAM_SILHOUETTE } else { STREAM_COUNTS };
    if let Some(e) = file.toc().iter().find(|e| e.stream > last) {
        return Err(Error::corrupt(path, format!("unknown stream {}", e.stream)));
    }
    let has_counts = file.toc().iter().any(|e| e.stream == STREAM_COUNTS);
    for s in [STREAM_VIEW, STREAM_IRRADIANCE, STREAM_ESTIMATES, STREAM_SILHOUETTE]
        .into_iter()
        .chain(has_counts.then_some(STREAM_COUNTS))
    {
        let n = file.stream_len(s);
        if n != md.face_count {
            return Err(Error::corrupt(
                path,
                format!("stream {s} has {n} elements for {} faces", md.face_count),
            ));
        }
    }
    fn stream<T: Pod>(f: &ContainerReader, s: u32) -> Result<Vec<T>> {
        f.read_stream(s)
    }
    let m = MeshImportance {
        mesh: md.mesh,
        iterations: md.iterations,
        seed: md.seed,
        width: md.width,
        height: md.height,
        max_depth: md.max_depth,
        e_mean: md.e_mean,
        l_mean: md.l_mean,
        d_mean: md.d_mean,
        shadow: md.shadow,
        view: stream(&file, STREAM_VIEW)?,
        irradiance: stream(&file, STREAM_IRRADIANCE)?,
        estimates: if legacy {
            let counts: Vec<u64> = stream(&file, STREAM_ESTIMATES)?;
            counts.into_iter().map(|c| c as f64).collect()
        } else {
            stream(&file, STREAM_ESTIMATES)?
        },
        silhouette: stream(&file, STREAM_SILHOUETTE)?,
        counts: if has_counts {
            stream(&file, STREAM_COUNTS)?
        } else {
            Vec::new()
        },
    };
    m.check().map_err(|e| Error::corrupt(path, e))?;
    Ok(m)
}
