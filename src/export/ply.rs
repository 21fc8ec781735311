//! PLY exporter: one `binary_little_endian` PLY file (format: Greg Turk, "The PLY Polygon File Format";
//! paulbourke.net/dataformats/ply) holding every mesh instance of a generation, flattened into world space.
//!
//! Layout: `element vertex` with `float x y z`, then `float nx ny nz` and `float s t` when every exported
//! mesh has normals (texture coordinates); `element face` with `list uchar uint vertex_indices`, three per
//! face. Instances are written in node order; the vertex indices of each are offset by the vertices
//! written before it. Where an instance's world matrix is the identity, positions and normals are copied
//! bit for bit; otherwise positions are transformed by the matrix and normals by its inverse transpose and
//! renormalised. PLY has no materials, so primitives' materials are dropped (with a warning).
//!
//! The header's counts come from the geometry metadata, so the file is streamed: header, then each
//! instance's vertices chunk by chunk, then each instance's faces chunk by chunk.

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

use glam::{Mat3, Mat4, Vec3};

use super::{ExportReport, OutFile};
use crate::error::{Error, IoContext, Result};
use crate::store::{Generation, GeometryMeta, Located, MeshReader, Store, UvOrigin};

/// One mesh instance to write.
pub(super) struct Instance {
    pub mesh: u32,
    pub world: Mat4,
    pub path: Located,
    pub meta: GeometryMeta,
    /// Bytes of the mesh's geometry file, for progress (zero for repeated instances of a mesh).
    pub progress_bytes: u64,
}

/// The instances of `generation` that have geometry, in node order, with their metadata.
pub(super) fn instances(store: &Store, generation: &Generation, up: super::Up) -> Result<Vec<Instance>> {
    let turn = up.turn();
    let mut metas: HashMap<u32, Option<(Located, GeometryMeta, u64)>> = HashMap::new();
    let mut out = Vec::new();
    for (_, mesh, world) in store.scene().mesh_instances() {
        let first = !metas.contains_key(&mesh);
        if first {
            let entry = generation
                .meshes
                .get(mesh as usize)
                .filter(|e| e.mesh == mesh)
                .or_else(|| generation.meshes.iter().find(|e| e.mesh == mesh));
            let found = match entry {
                Some(e) if e.geometry.is_some() => {
                    let r = store.mesh_reader(e)?;
                    Some((r.located().clone(), r.meta().clone(), e.file_bytes))
                }
                _ => None,
            };
            metas.insert(mesh, found);
        }
        if let Some(Some((path, meta, bytes))) = metas.get(&mesh) {
            out.push(Instance {
                mesh,
                world: turn * world,
                path: path.clone(),
                meta: meta.clone(),
                progress_bytes: if first { *bytes } else { 0 },
            });
        }
    }
    Ok(out)
}

/// The matrix for normals (inverse transpose of the upper 3x3), or `None` for the identity.
pub(super) fn normal_matrix(world: &Mat4) -> Option<Mat3> {
    (*world != Mat4::IDENTITY).then(|| Mat3::from_mat4(*world).inverse().transpose())
}

/// Transform a normal and renormalise it; a degenerate matrix keeps the normal as it was.
#[inline]
pub(super) fn transform_normal(m: &Mat3, n: [f32; 3]) -> [f32; 3] {
    let v = Vec3::from_array(n);
    let t = (*m * v).normalize_or(v);
    t.to_array()
}

/// Write `generation` of `store` to `out`.
pub(crate) fn export(to: &super::Target) -> Result<ExportReport> {
    let (store, generation, out, progress) = (to.store, to.generation, to.out, to.progress);
    let items = instances(store, generation, to.up)?;
    let mut report = ExportReport::default();
    let nonempty = || items.iter().filter(|i| i.meta.vertex_count > 0);
    let any = nonempty().next().is_some();
    let normals = any && nonempty().all(|i| i.meta.has_normals);
    let uvs = any && nonempty().all(|i| i.meta.has_uvs);
    let vertices: u64 = items.iter().map(|i| i.meta.vertex_count).sum();
    let triangles: u64 = items.iter().map(|i| i.meta.triangle_count).sum();
    if vertices > u32::MAX as u64 + 1 {
        return Err(Error::unsupported(
            out,
            format!("{vertices} vertices: a PLY file with 32-bit indices holds at most 2^32"),
        ));
    }
    let with_material = items
        .iter()
        .filter(|i| i.meta.primitives.iter().any(|p| p.material.is_some()))
        .count();
    if with_material > 0 {
        report.warnings.push(format!(
            "{}: PLY has no materials; the materials of {with_material} mesh instances are not written",
            out.display()
        ));
    }

    // Vertex colours (COLOR_0 of the originals), as PLY's uchar red green blue; white where an instance's
    // mesh has none.
    let g0 = store.generation(Some(0))?;
    let coloured = items.iter().any(|i| {
        g0.meshes
            .get(i.mesh as usize)
            .and_then(|e| store.mesh_reader(e).ok())
            .is_some_and(|r| {
                r.meta()
                    .attributes
                    .iter()
                    .any(|a| a.name == "COLOR_0" && a.components >= 3)
            })
    });
    let stride = 12 + if normals { 12 } else { 0 } + if uvs { 8 } else { 0 } + if coloured { 3 } else { 0 };
    super::check_disk(out, vertices * stride + triangles * 13)?;
    // Steps: the vertices of each instance, then the faces of each.
    let n = items.len() as u64;
    let mut f = OutFile::resumable(out, to.resume, 2 * n)?;
    let start = f.start().units;
    report.resumed_units = start;
    let mut header = String::new();
    header.push_str("ply\nformat binary_little_endian 1.0\ncomment written by meshlight\n");
    header.push_str(&format!("element vertex {vertices}\n"));
    header.push_str("property float x\nproperty float y\nproperty float z\n");
    if normals {
        header.push_str("property float nx\nproperty float ny\nproperty float nz\n");
    }
    if uvs {
        header.push_str("property float s\nproperty float t\n");
    }
    if coloured {
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    header.push_str(&format!("element face {triangles}\n"));
    header.push_str("property list uchar uint vertex_indices\nend_header\n");
    if start == 0 {
        f.writer().write_all(header.as_bytes()).at(out)?;
    }

    let mut buf: Vec<u8> = Vec::new();
    for (k, it) in (0u64..).zip(&items) {
        if k >= start {
            let colours = if coloured {
                let r = MeshReader::open_located(&it.path)?;
                Some(super::colours(store, it.mesh, &r)?.unwrap_or_default())
            } else {
                None
            };
            write_vertices(it, normals, uvs, colours.as_deref(), &mut buf, &mut f, out)?;
            f.done(k + 1, serde_json::Value::Null)?;
        }
        progress.inc(it.progress_bytes / 2);
    }
    let mut base = 0u32;
    let mut meshes = std::collections::HashSet::new();
    for (k, it) in (n..).zip(&items) {
        meshes.insert(it.mesh);
        if k < start {
            // In the file already.
            base = base.wrapping_add(it.meta.vertex_count as u32);
            progress.inc(it.progress_bytes - it.progress_bytes / 2);
            continue;
        }
        let r = MeshReader::open_located(&it.path)?;
        r.for_each_triangle_chunk(|_, ts| {
            buf.clear();
            for t in ts {
                buf.push(3);
                for &i in t {
                    buf.extend_from_slice(&i.wrapping_add(base).to_le_bytes());
                }
            }
            f.writer().write_all(&buf).at(out)
        })?;
        // Checked above: the total vertex count fits the index type.
        base = base.wrapping_add(it.meta.vertex_count as u32);
        progress.inc(it.progress_bytes - it.progress_bytes / 2);
        f.done(k + 1, serde_json::Value::Null)?;
    }
    report.files.push(f.commit()?);
    report.meshes = meshes.len() as u64;
    report.instances = items.len() as u64;
    report.vertices = vertices;
    report.triangles = triangles;
    Ok(report)
}

/// Write one instance's vertices: positions, then (per vertex) normals, texture coordinates (PLY's
/// bottom-left convention) and colours, read chunk by chunk in step from the geometry file's streams.
fn write_vertices(
    it: &Instance,
    normals: bool,
    uvs: bool,
    colours: Option<&[[f32; 3]]>,
    buf: &mut Vec<u8>,
    f: &mut OutFile,
    out: &Path,
) -> Result<()> {
    let r = MeshReader::open_located(&it.path)?;
    let identity = it.world == Mat4::IDENTITY;
    let nm = normal_matrix(&it.world);
    let mut seen = 0u64;
    r.for_each_vertex_chunk(UvOrigin::BottomLeft, |first, ps, ns, ts| {
        buf.clear();
        for (v, p) in ps.iter().enumerate() {
            let p = if identity {
                *p
            } else {
                it.world.transform_point3(Vec3::from_array(*p)).to_array()
            };
            p.iter().for_each(|x| buf.extend_from_slice(&x.to_le_bytes()));
            if normals {
                let n = match &nm {
                    None => ns[v],
                    Some(m) => transform_normal(m, ns[v]),
                };
                n.iter().for_each(|x| buf.extend_from_slice(&x.to_le_bytes()));
            }
            if uvs {
                ts[v].iter().for_each(|x| buf.extend_from_slice(&x.to_le_bytes()));
            }
            if let Some(c) = colours {
                let c = c.get(first as usize + v).copied().unwrap_or([1.0; 3]);
                buf.extend(c.map(|x| (x.clamp(0.0, 1.0) * 255.0).round() as u8));
            }
        }
        seen += ps.len() as u64;
        f.writer().write_all(buf).at(out)
    })?;
    if seen != it.meta.vertex_count {
        return Err(Error::corrupt(
            it.path.display_path(),
            format!("{seen} positions, metadata says {}", it.meta.vertex_count),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use glam::{Mat4, Quat, Vec3};

    use super::{normal_matrix, transform_normal};
    use crate::ingest::ply::tests::{export, import, read_store};
    use crate::scene::{Material, Mesh, Node, Scene, Transform};
    use crate::store::Store;

    const P: [[f32; 3]; 3] = [[0.1, 0.2, 0.3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    const N: [[f32; 3]; 3] = [[0.0, 0.0, 1.0], [0.6, 0.8, 0.0], [0.0, 0.6, 0.8]];

    /// A store with one triangle instanced twice: as is, and moved, rotated and stretched; and an empty mesh
    /// whose instance is skipped.
    fn instanced_store(dir: &std::path::Path) -> (std::path::PathBuf, Mat4) {
        let trs = Transform::Trs {
            translation: [1.0, 2.0, 3.0],
            rotation: Quat::from_rotation_z(0.5).to_array(),
            scale: [2.0, 1.0, 0.5],
        };
        let scene = Scene {
            meshes: vec![Mesh { name: "tri".into() }, Mesh { name: "gone".into() }],
            nodes: vec![
                Node {
                    mesh: Some(0),
                    ..Default::default()
                },
                Node {
                    mesh: Some(0),
                    transform: trs,
                    ..Default::default()
                },
                Node {
                    mesh: Some(1),
                    ..Default::default()
                },
            ],
            roots: vec![0, 1, 2],
            materials: vec![Material {
                name: Some("m".into()),
                ..Default::default()
            }],
            ..Default::default()
        };
        let sd = dir.join("store");
        let mut store = Store::create(&sd, scene, false).unwrap();
        let mut g = store.begin_generation("import", None, "{}").unwrap();
        let mut w = g.mesh_writer(0, "tri").unwrap();
        w.push_positions(&P).unwrap();
        w.push_normals(&N).unwrap();
        w.push_uvs(&[[0.0, 0.0], [1.0, 0.0], [0.5, 1.0]]).unwrap();
        w.begin_primitive(Some(0));
        w.push_triangles(&[[0, 1, 2]]).unwrap();
        g.add_geometry(0, w).unwrap();
        g.add(crate::store::MeshEntry {
            mesh: 1,
            geometry: None,
            vertex_count: 0,
            triangle_count: 0,
            file_bytes: 0,
            status: crate::store::MeshStatus::Failed("test".into()),
            history: None,
            importance: None,
        });
        store.commit(g).unwrap();
        (sd, trs.matrix())
    }

    #[test]
    fn instances_are_flattened_with_their_world_matrix() {
        let dir = tempfile::tempdir().unwrap();
        let (sd, m) = instanced_store(dir.path());
        let nm = normal_matrix(&m).unwrap();
        let moved: Vec<[u32; 3]> = P
            .iter()
            .map(|p| m.transform_point3(Vec3::from(*p)).to_array().map(f32::to_bits))
            .collect();
        let turned: Vec<[u32; 3]> = N.iter().map(|n| transform_normal(&nm, *n).map(f32::to_bits)).collect();
        let orig: Vec<[u32; 3]> = P.iter().map(|p| p.map(f32::to_bits)).collect();
        let n0: Vec<[u32; 3]> = N.iter().map(|n| n.map(f32::to_bits)).collect();

        let ply = dir.path().join("flat.ply");
        let rep = export(&sd, &ply);
        assert_eq!((rep.meshes, rep.instances, rep.vertices, rep.triangles), (1, 2, 6, 2));
        assert_eq!(rep.warnings.len(), 1, "{:?}", rep.warnings);
        let (s, _) = import(&ply, dir.path()).unwrap();
        let got = read_store(&s);
        assert_eq!(got.len(), 1);
        let tris = &got[0].1;
        assert_eq!(tris.len(), 2);
        for k in 0..3 {
            assert_eq!(tris[0][k].0, orig[k]);
            assert_eq!(tris[0][k].1, Some(n0[k]));
            assert_eq!(tris[1][k].0, moved[k]);
            assert_eq!(tris[1][k].1, Some(turned[k]));
            assert_eq!(tris[0][k].2, tris[1][k].2);
        }
        // The stretched normal is the inverse transpose's, unit length.
        let n = Vec3::from(tris[1][1].1.unwrap().map(f32::from_bits));
        assert!((n.length() - 1.0).abs() < 1e-6);
        let e = (m.inverse().transpose().transform_vector3(Vec3::from(N[1]))).normalize();
        assert!((n - e).length() < 1e-6);

        let obj = dir.path().join("flat.obj");
        let rep = export(&sd, &obj);
        assert_eq!((rep.meshes, rep.instances, rep.vertices, rep.triangles), (1, 2, 6, 2));
        let (s, r) = import(&obj, dir.path()).unwrap();
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
        let got = read_store(&s);
        let names: Vec<&str> = got.iter().map(|g| g.0.as_str()).collect();
        assert_eq!(names, ["tri", "tri.1"]);
        for k in 0..3 {
            assert_eq!(got[0].1[0][k].0, orig[k]);
            assert_eq!(got[1].1[0][k].0, moved[k]);
            assert_eq!(got[1].1[0][k].1, Some(turned[k]));
        }
        let st = Store::open(&s).unwrap();
        assert_eq!(st.scene().materials.len(), 1);
        let e = &st.generation(None).unwrap().meshes[1];
        assert_eq!(st.mesh_reader(e).unwrap().meta().primitives[0].material, Some(0));
    }
}
