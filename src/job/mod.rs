//! Pipeline stages over the store, each reading one generation and writing the next, mesh by mesh, and
//! the resumable main job that chains them ([`run`]).

mod batch;
pub mod cells;
pub mod gc;
pub mod importance;
pub mod params;
pub mod pass;
pub mod plan;
pub mod predecimate;
pub mod reduce;
pub mod refine;
mod report;
pub mod run;
pub mod slurm;
pub mod tasks;

/// Name of the environment variable that makes the job stop at a task boundary and wait there, so that
/// the crash tests can kill it at exactly that moment. Boundaries are named after the task just finished:
/// `import`, `predecimate`, `importance-gN`, `reduce`, `refine-N`, `export`, `report`; inside a stage
/// over many meshes, `STAGE-batch` after each of its progress commits (`batch`); and inside a
/// reduction of several rounds, `STAGE-round-K` after round K ([`reduce::run`]).
pub const PAUSE_AT: &str = "MESHLIGHT_TEST_PAUSE_AT";

/// With [`PAUSE_AT`], only the first process to create the file this variable names pauses: one task of
/// many that an engine runs, for the tests that kill one.
pub const PAUSE_ONCE: &str = "MESHLIGHT_TEST_PAUSE_ONCE";

/// A task boundary: with [`PAUSE_AT`] naming it, say so on stderr and wait to be killed.
pub fn checkpoint(name: &str) {
    if std::env::var(PAUSE_AT).is_ok_and(|v| v == name) {
        if let Some(marker) = std::env::var_os(PAUSE_ONCE) {
            let first = std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(marker)
                .is_ok();
            if !first {
                return;
            }
        }
        eprintln!("meshlight: paused at {name} (pid {})", std::process::id());
        loop {
            std::thread::sleep(std::time::Duration::from_secs(3600));
        }
    }
}

use crate::decimate::Simplified;
use crate::error::Result;
use crate::history;
use crate::mesh::surviving_primitives;
use crate::store::{GenerationWriter, GeometryMeta, MeshEntry};

/// Write a decimated mesh (its geometry with the original's primitives and uv convention, and its
/// collapse history) into the generation being written, as the entry of original mesh `e`; returns the
/// entry and the history's size in bytes.
pub(crate) fn write_reduced(
    gw: &GenerationWriter,
    e: &MeshEntry,
    meta: &GeometryMeta,
    base_sources: &[u32],
    out: &Simplified,
) -> Result<(MeshEntry, u64)> {
    let primitives = surviving_primitives(&meta.primitives, &out.triangle_source);
    // Every output vertex is an input one (half-edge collapses): its original, for the attributes the
    // decimator does not read ([`crate::store::mesh`]).
    let mut sources = out.history.survivors();
    if !base_sources.is_empty() {
        for s in &mut sources {
            *s = *base_sources
                .get(*s as usize)
                .ok_or_else(|| crate::error::Error::mesh(&meta.name, "sources do not cover the vertices"))?;
        }
    }
    let finished = history::write_packable(&gw.file(e.mesh, "hist").0, &out.history)?;
    let (hrel, history_bytes) = gw.place(e.mesh, "hist", finished)?;
    let mut w = gw.mesh_writer(e.mesh, &meta.name)?;
    w.set_uv_origin(meta.uv_origin);
    w.push_positions(out.mesh.positions())?;
    if let Some(n) = out.mesh.normals() {
        w.push_normals(n)?;
    }
    if let Some(t) = out.mesh.uvs() {
        w.push_uvs(t)?;
    }
    w.push_sources(&sources)?;
    let tris = out.mesh.triangles();
    for p in &primitives {
        w.begin_primitive(p.material);
        w.push_triangles(&tris[p.first_triangle as usize..(p.first_triangle + p.triangle_count) as usize])?;
    }
    let (entry, _, _) = gw.finish_geometry(e.mesh, w, Some(hrel))?;
    Ok((entry, history_bytes))
}
