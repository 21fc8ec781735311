//! `meshlight info`: what a store holds, and with `--verify` whether every chunk of every file the
//! manifest lists (geometry, collapse histories, importance) still checks.
//!
//! For a generation with importance attached (the manifest's `MeshEntry::importance`, written by
//! [`crate::job::importance::run`]; `format/importance.md`), each mesh's importance sums are read back from its
//! importance file: the same sums, under the same names, as `meshlight importance` reports
//! ([`crate::job::importance::MeshReport`]), apart from `mass` and `budget`, which need the geometry.

use std::fmt::Write;

use rayon::prelude::*;
use serde::Serialize;

use crate::error::Result;
use crate::importance::MeshImportance;
use crate::store::{ContainerReader, FileKind, MeshReader, MeshStatus, Store};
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
    pub textures: u64,
    pub images: u64,
    /// Bytes of the scene data file's blobs (images, skin and animation accessors).
    pub image_bytes: u64,
    pub skins: u64,
    pub animations: u64,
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
    /// The sums of the importance attached to this mesh's geometry; `None` if there is none (or its file
    /// could not be read, see `importance_error`).
    pub importance: Option<ImportanceSums>,
    /// Why the attached importance file could not be read.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub importance_error: Option<String>,
}

/// The importance of one mesh: the sums of its raw accumulators (ALGORITHM.md section 3), named as in
/// [`crate::job::importance::MeshReport`], with the gathering's parameters.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ImportanceSums {
    /// The importance file, relative to the store.
    pub file: String,
    pub faces: u64,
    /// Camera paths per pixel, and the image size, of the gathering.
    pub iterations: u32,
    pub width: u32,
    pub height: u32,
    /// `sum V_T`.
    pub view: f64,
    /// `sum E_T`.
    pub irradiance: f64,
    /// `sum S_T`.
    pub silhouette: f64,
    /// `ISS_M`.
    pub shadow: f64,
}

impl ImportanceSums {
    fn of(file: &str, m: &MeshImportance) -> ImportanceSums {
        ImportanceSums {
            file: file.to_string(),
            faces: m.face_count() as u64,
            iterations: m.iterations,
            width: m.width,
            height: m.height,
            view: m.view_sum(),
            irradiance: m.irradiance_sum(),
            silhouette: m.silhouette_sum(),
            shadow: m.shadow,
        }
    }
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
    if verify {
        if let Err(e) = store.data().and_then(|d| d.map_or(Ok(()), |d| d.verify())) {
            verify_errors.push(e.to_string());
        }
    }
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
            // Saturating: the counts are the manifest's, which a damaged store may give as anything.
            let add = |sum: &mut u64, n: u64| *sum = sum.saturating_add(n);
            add(&mut gi.vertices, e.vertex_count);
            add(&mut gi.triangles, e.triangle_count);
            add(&mut gi.instanced_vertices, inst.saturating_mul(e.vertex_count));
            add(&mut gi.instanced_triangles, inst.saturating_mul(e.triangle_count));
            add(&mut gi.bytes_on_disk, e.file_bytes);
            // Upper bound: positions + normals + uvs at 32 bytes a vertex, 12 bytes a triangle.
            add(&mut gi.bytes_in_memory, e.vertex_count.saturating_mul(32));
            add(&mut gi.bytes_in_memory, e.triangle_count.saturating_mul(12));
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
                MeshStatus::Pending => "pending (its stage was interrupted)".to_string(),
            };
            gi.per_mesh.push(MeshInfo {
                mesh: e.mesh,
                name: scene.meshes[e.mesh as usize].name.clone(),
                instances: inst,
                vertices: e.vertex_count,
                triangles: e.triangle_count,
                bytes_on_disk: e.file_bytes,
                status,
                importance: None,
                importance_error: None,
            });
        }
        // Importance files are small (the proxy's faces), but one per mesh: read them in parallel.
        let sums: Vec<(usize, std::result::Result<ImportanceSums, String>)> = g
            .meshes
            .par_iter()
            .enumerate()
            .filter_map(|(i, e)| {
                let f = e.importance.as_deref()?;
                let r = store
                    .locate(f)
                    .and_then(|l| crate::importance::read_located(&l))
                    .map(|m| ImportanceSums::of(f, &m))
                    .map_err(|err| err.to_string());
                Some((i, r))
            })
            .collect();
        for (i, r) in sums {
            let Some(mi) = gi.per_mesh.get_mut(i) else {
                continue;
            };
            match r {
                Ok(sums) => mi.importance = Some(sums),
                Err(why) => {
                    if verify {
                        verify_errors.push(why.clone());
                    }
                    mi.importance_error = Some(why);
                }
            }
        }
        if verify {
            // Every file the generation lists: geometry (every chunk, and its metadata), collapse
            // histories and importance (every chunk and the footer; an importance file that did not read
            // above is already counted).
            let unreadable: std::collections::HashSet<&str> = g
                .meshes
                .iter()
                .zip(&gi.per_mesh)
                .filter(|(_, mi)| mi.importance_error.is_some())
                .filter_map(|(e, _)| e.importance.as_deref())
                .collect();
            let files: Vec<(&str, FileKind)> = g
                .meshes
                .iter()
                .flat_map(|e| {
                    [
                        e.geometry.as_deref().map(|f| (f, FileKind::Geometry)),
                        e.history.as_deref().map(|f| (f, FileKind::History)),
                        e.importance
                            .as_deref()
                            .filter(|f| !unreadable.contains(f))
                            .map(|f| (f, FileKind::Importance2)),
                    ]
                })
                .flatten()
                .collect();
            let progress = Progress::new(&format!("verify g{}", g.id), files.len() as u64, false, quiet);
            let mut errs: Vec<(usize, String)> = files
                .par_iter()
                .enumerate()
                .filter_map(|(i, &(f, kind))| {
                    let r = store.locate(f).and_then(|p| match kind {
                        FileKind::Geometry => MeshReader::open_located(&p).and_then(|r| r.verify()),
                        FileKind::Importance2 => {
                            ContainerReader::open_located(&p, &[FileKind::Importance2, FileKind::Importance])
                                .and_then(|r| r.verify())
                        }
                        _ => ContainerReader::open_located(&p, &[kind]).and_then(|r| r.verify()),
                    });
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
        textures: scene.textures.len() as u64,
        images: scene.images.len() as u64,
        image_bytes: scene.blobs.iter().sum(),
        skins: scene.gltf.skins.len() as u64,
        animations: scene.gltf.animations.len() as u64,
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
        if self.images + self.textures + self.skins + self.animations > 0 {
            let _ = writeln!(
                s,
                "       {} textures, {} images ({} of scene data), {} skins, {} animations",
                self.textures,
                self.images,
                human_bytes(self.image_bytes),
                self.skins,
                self.animations
            );
        }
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
        for g in &self.generations {
            importance_text(&mut s, g);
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

/// The importance table of a generation, if any of its meshes has importance attached.
fn importance_text(s: &mut String, g: &GenerationInfo) {
    let with: Vec<&MeshInfo> = g
        .per_mesh
        .iter()
        .filter(|m| m.importance.is_some() || m.importance_error.is_some())
        .collect();
    let Some(first) = with.iter().find_map(|m| m.importance.as_ref()) else {
        for m in &with {
            let _ = writeln!(
                s,
                "importance of mesh {} of generation {}: {}",
                m.mesh,
                g.id,
                m.importance_error.as_deref().unwrap_or("")
            );
        }
        return;
    };
    let _ = writeln!(
        s,
        "importance of generation {} ({} meshes; {} iterations at {}x{}):",
        g.id,
        with.len(),
        first.iterations,
        first.width,
        first.height
    );
    let _ = writeln!(
        s,
        "  {:>6}  {:<24} {:>10} {:>12} {:>12} {:>12} {:>12}",
        "id", "name", "faces", "view", "irradiance", "silhouette", "shadow"
    );
    let shown = 50;
    for m in with.iter().take(shown) {
        match (&m.importance, &m.importance_error) {
            (Some(i), _) => {
                let _ = writeln!(
                    s,
                    "  {:>6}  {:<24} {:>10} {:>12.4e} {:>12.4e} {:>12.4e} {:>12.4e}",
                    m.mesh,
                    truncate(&m.name, 24),
                    i.faces,
                    i.view,
                    i.irradiance,
                    i.silhouette,
                    i.shadow
                );
            }
            (None, why) => {
                let _ = writeln!(
                    s,
                    "  {:>6}  {:<24} unreadable: {}",
                    m.mesh,
                    truncate(&m.name, 24),
                    why.as_deref().unwrap_or("")
                );
            }
        }
    }
    if with.len() > shown {
        let _ = writeln!(s, "  ... and {} more (see --json)", with.len() - shown);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generate::{write_scene, Figure1Light, Recipe};
    use crate::importance::GatherOptions;

    fn figure1(dir: &std::path::Path) -> std::path::PathBuf {
        let store = dir.join("f1.store");
        let recipe = Recipe::Figure1 {
            light: Figure1Light::Point,
            detail: 1,
        };
        write_scene(&recipe, &store, &Default::default()).unwrap();
        store
    }

    fn gather(store: &std::path::Path) -> crate::job::importance::Report {
        let opts = GatherOptions {
            iterations: crate::importance::Iterations::Fixed(2),
            width: 24,
            height: 18,
            ..Default::default()
        };
        crate::job::importance::run(&mut Store::open_for_write(store).unwrap(), None, &opts, u64::MAX).unwrap()
    }

    #[test]
    fn info_reports_the_importance_sums_that_the_stage_reported() {
        let dir = tempfile::tempdir().unwrap();
        let store = figure1(dir.path());
        let before = info(&Store::open(&store).unwrap(), false, true).unwrap();
        assert!(before.generations[0].per_mesh.iter().all(|m| m.importance.is_none()));
        assert!(!before.text().contains("importance of generation"));

        let rep = gather(&store);
        assert!(rep.meshes.iter().any(|m| m.view > 0.0 && m.irradiance > 0.0));
        let r = info(&Store::open(&store).unwrap(), true, true).unwrap();
        assert!(r.verify_errors.is_empty(), "{:?}", r.verify_errors);
        let g = &r.generations[rep.generation as usize];
        let with: Vec<&MeshInfo> = g.per_mesh.iter().filter(|m| m.importance.is_some()).collect();
        assert_eq!(with.len(), rep.meshes.len());
        for m in &rep.meshes {
            let mi = g.per_mesh.iter().find(|x| x.mesh == m.mesh).unwrap();
            let i = mi.importance.as_ref().unwrap();
            assert_eq!(mi.name, m.name);
            // The same f64 values summed in the same order: equal, not merely close.
            assert_eq!(
                (i.faces, i.view, i.irradiance, i.silhouette, i.shadow),
                (m.faces, m.view, m.irradiance, m.silhouette, m.shadow),
                "mesh {}",
                m.name
            );
            assert_eq!((i.iterations, i.width, i.height), (2, 24, 18));
            let file = &rep.files.iter().find(|f| f.0 == m.mesh).unwrap().1;
            assert_eq!(&i.file, file);
        }

        let text = r.text();
        assert!(text.contains(&format!(
            "importance of generation {} ({} meshes; 2 iterations at 24x18):",
            rep.generation,
            rep.meshes.len()
        )));
        let table = &text[text.find("importance of generation").unwrap()..];
        for m in &rep.meshes {
            let line = table.lines().find(|l| l.contains(&m.name)).unwrap();
            assert!(line.contains(&format!("{:.4e}", m.view)), "{line}");
            assert!(line.contains(&format!("{:.4e}", m.shadow)), "{line}");
        }

        let json = serde_json::to_value(&r).unwrap();
        let pm = &json["generations"][rep.generation as usize]["per_mesh"];
        for m in &rep.meshes {
            let j = pm.as_array().unwrap().iter().find(|x| x["mesh"] == m.mesh).unwrap();
            assert_eq!(j["importance"]["view"].as_f64(), Some(m.view));
            assert_eq!(j["importance"]["irradiance"].as_f64(), Some(m.irradiance));
            assert_eq!(j["importance"]["silhouette"].as_f64(), Some(m.silhouette));
            assert_eq!(j["importance"]["shadow"].as_f64(), Some(m.shadow));
            assert!(j.get("importance_error").is_none());
        }
    }

    #[test]
    fn a_damaged_importance_file_is_reported_not_fatal() {
        let dir = tempfile::tempdir().unwrap();
        let store = figure1(dir.path());
        let rep = gather(&store);
        let (mesh, file) = rep.files[0].clone();
        let (path, range) = crate::store::testing::bytes_of(&store, &file);
        let mut bytes = std::fs::read(&path).unwrap();
        let k = (range.start + range.end) / 2;
        bytes[k] ^= 0x5a;
        std::fs::write(&path, &bytes).unwrap();

        let s = Store::open(&store).unwrap();
        let r = info(&s, false, true).unwrap();
        let g = &r.generations[rep.generation as usize];
        let mi = g.per_mesh.iter().find(|m| m.mesh == mesh).unwrap();
        assert!(mi.importance.is_none());
        let why = mi.importance_error.as_deref().unwrap();
        assert!(why.contains(&file), "{why}");
        assert!(r.text().contains("unreadable"));
        // The others still report; --verify counts the damaged file as failed.
        assert_eq!(
            g.per_mesh.iter().filter(|m| m.importance.is_some()).count(),
            rep.files.len() - 1
        );
        assert!(r.verify_errors.is_empty());
        let v = info(&s, true, true).unwrap();
        assert_eq!(v.verify_errors.len(), 1);
        assert!(v.verify_errors[0].contains(&file));
    }
}
