//! `meshlight info`: what a store holds, and with `--verify` whether every chunk still checks.

use std::fmt::Write;

use rayon::prelude::*;
use serde::Serialize;

use crate::error::Result;
use crate::store::{MeshReader, MeshStatus, Store};
use crate::util::{human_bytes, Progress};

/// The description of a store.
#[derive(Clone, Debug, Serialize)]
pub struct InfoReport {
    pub store: String,
    pub store_version: u32,
    pub commit: u64,
    pub meshes: u64,
    pub instances: u64,
    pub nodes: u64,
    pub materials: u64,
    pub lights: u64,
    pub cameras: u64,
    pub generations: Vec<GenerationInfo>,
    /// Whether `--verify` ran.
    pub verified: bool,
    /// Files that failed verification, with the error.
    pub verify_errors: Vec<String>,
}

/// One generation.
#[derive(Clone, Debug, Serialize)]
pub struct GenerationInfo {
    pub id: u32,
    pub stage: String,
    pub parent: Option<u32>,
    pub meshes: u64,
    pub failed_meshes: u64,
    pub culled_meshes: u64,
    /// Vertices and triangles summed over meshes (each mesh once, however often it is instanced).
    pub vertices: u64,
    pub triangles: u64,
    /// Vertices and triangles summed over instances: what a renderer draws.
    pub instanced_vertices: u64,
    pub instanced_triangles: u64,
    pub bytes_on_disk: u64,
    /// Bytes the geometry takes in memory uncompressed (positions, normals, uvs, indices).
    pub bytes_in_memory: u64,
    pub per_mesh: Vec<MeshInfo>,
}

/// One mesh in one generation.
#[derive(Clone, Debug, Serialize)]
pub struct MeshInfo {
    pub mesh: u32,
    pub name: String,
    pub instances: u64,
    pub vertices: u64,
    pub triangles: u64,
    pub bytes_on_disk: u64,
    pub status: String,
}

/// Describe `store`; with `verify`, read and check every chunk of every file (in parallel).
pub fn info(store: &Store, verify: bool, quiet: bool) -> Result<InfoReport> {
    let scene = store.scene();
    let m = store.manifest();
    let mut instances = vec![0u64; scene.meshes.len()];
    for (_, mesh, _) in scene.mesh_instances() {
        instances[mesh as usize] += 1;
    }
    let mut generations = Vec::new();
    let mut verify_errors = Vec::new();
    for g in &m.generations {
        let mut gi = GenerationInfo {
            id: g.id,
            stage: g.stage.clone(),
            parent: g.parent,
            meshes: g.meshes.len() as u64,
            failed_meshes: 0,
            culled_meshes: 0,
            vertices: 0,
            triangles: 0,
            instanced_vertices: 0,
            instanced_triangles: 0,
            bytes_on_disk: 0,
            bytes_in_memory: 0,
            per_mesh: Vec::new(),
        };
        for e in &g.meshes {
            let inst = instances[e.mesh as usize];
            gi.vertices += e.vertex_count;
            gi.triangles += e.triangle_count;
            gi.instanced_vertices += inst * e.vertex_count;
            gi.instanced_triangles += inst * e.triangle_count;
            gi.bytes_on_disk += e.file_bytes;
            // Upper bound: positions + normals + uvs at 32 bytes a vertex, 12 bytes a triangle.
            gi.bytes_in_memory += e.vertex_count * 32 + e.triangle_count * 12;
            let status = match &e.status {
                MeshStatus::Ok => "ok".to_string(),
                MeshStatus::Culled => {
                    gi.culled_meshes += 1;
                    "culled".to_string()
                }
                MeshStatus::Failed(why) => {
                    gi.failed_meshes += 1;
                    format!("failed: {why}")
                }
            };
            gi.per_mesh.push(MeshInfo {
                mesh: e.mesh,
                name: scene.meshes[e.mesh as usize].name.clone(),
                instances: inst,
                vertices: e.vertex_count,
                triangles: e.triangle_count,
                bytes_on_disk: e.file_bytes,
                status,
            });
        }
        if verify {
            let files: Vec<_> = g.meshes.iter().filter_map(|e| e.geometry.clone()).collect();
            let progress = Progress::new(&format!("verify g{}", g.id), files.len() as u64, false, quiet);
            let mut errs: Vec<(usize, String)> = files
                .par_iter()
                .enumerate()
                .filter_map(|(i, f)| {
                    let r = MeshReader::open(&store.dir().join(f)).and_then(|r| r.verify());
                    progress.inc(1);
                    r.err().map(|e| (i, e.to_string()))
                })
                .collect();
            progress.finish();
            errs.sort();
            verify_errors.extend(errs.into_iter().map(|(_, e)| e));
        }
        generations.push(gi);
    }
    Ok(InfoReport {
        store: store.dir().display().to_string(),
        store_version: m.store_version,
        commit: m.commit,
        meshes: scene.meshes.len() as u64,
        instances: instances.iter().sum(),
        nodes: scene.nodes.len() as u64,
        materials: scene.materials.len() as u64,
        lights: scene.lights.len() as u64,
        cameras: scene.cameras.len() as u64,
        generations,
        verified: verify,
        verify_errors,
    })
}

impl InfoReport {
    /// The report as text.
    pub fn text(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "store {} (format version {}, commit {})",
            self.store, self.store_version, self.commit
        );
        let _ = writeln!(
            s,
            "scene: {} meshes, {} instances, {} nodes, {} materials, {} lights, {} cameras",
            self.meshes, self.instances, self.nodes, self.materials, self.lights, self.cameras
        );
        for g in &self.generations {
            let parent = g.parent.map(|p| format!(" from {p}")).unwrap_or_default();
            let _ = writeln!(
                s,
                "generation {} ({}{parent}): {} vertices, {} triangles ({} / {} instanced), {} on disk, {} in memory",
                g.id,
                g.stage,
                g.vertices,
                g.triangles,
                g.instanced_vertices,
                g.instanced_triangles,
                human_bytes(g.bytes_on_disk),
                human_bytes(g.bytes_in_memory)
            );
            if g.failed_meshes + g.culled_meshes > 0 {
                let _ = writeln!(s, "  {} failed, {} culled", g.failed_meshes, g.culled_meshes);
            }
        }
        if let Some(g) = self.generations.last() {
            let _ = writeln!(s, "meshes of generation {}:", g.id);
            let _ = writeln!(
                s,
                "  {:>6}  {:<24} {:>9} {:>12} {:>12} {:>10}  status",
                "id", "name", "instances", "vertices", "triangles", "disk"
            );
            let shown = 50;
            for m in g.per_mesh.iter().take(shown) {
                let _ = writeln!(
                    s,
                    "  {:>6}  {:<24} {:>9} {:>12} {:>12} {:>10}  {}",
                    m.mesh,
                    truncate(&m.name, 24),
                    m.instances,
                    m.vertices,
                    m.triangles,
                    human_bytes(m.bytes_on_disk),
                    m.status
                );
            }
            if g.per_mesh.len() > shown {
                let _ = writeln!(s, "  ... and {} more (see --json)", g.per_mesh.len() - shown);
            }
        }
        if self.verified {
            if self.verify_errors.is_empty() {
                let _ = writeln!(s, "verify: every chunk checks");
            } else {
                let _ = writeln!(s, "verify: {} files FAILED", self.verify_errors.len());
                for e in &self.verify_errors {
                    let _ = writeln!(s, "  {e}");
                }
            }
        }
        s
    }
}

fn truncate(s: &str, n: usize) -> String {
    if s.chars().count() <= n {
        s.to_string()
    } else {
        let mut t: String = s.chars().take(n - 1).collect();
        t.push('~');
        t
    }
}
