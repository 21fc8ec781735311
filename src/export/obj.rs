//! Wavefront OBJ exporter, with an MTL material library beside it (the formats of the Wavefront "Advanced
//! Visualizer" manual, Appendix B1 and B2; copies at paulbourke.net/dataformats/obj and /mtl).
//!
//! `OUT.obj` names `OUT.mtl` in a `mtllib` line. Each mesh instance of the generation becomes one object,
//! `o <mesh name>` (made unique by appending `.1`, `.2`, ...), flattened into world space: its `v` lines,
//! then `vt` and `vn` when the mesh has them, then its faces `f a/b/c` with 1-based indices global to the
//! file, and a `usemtl` wherever the material changes (`usemtl meshlight_default`, [`NO_MATERIAL`], is a
//! mesh without a material, which the OBJ importer reads back as none). Where the world matrix is the identity, positions and normals are
//! written exactly as stored; otherwise positions are transformed by the matrix and normals by its inverse
//! transpose and renormalised. Floats are written in the shortest form that parses back to the same `f32`
//! (ryu), so an import of the file gives bit-identical values.
//!
//! The MTL file holds every material of the scene, the inverse of the importer's mapping: `Kd` = base
//! colour, `d` = alpha, `Pr` = roughness and `Pm` = metallic (the PBR extension, which Blender reads and
//! the importer prefers), `Ns` = 1000 (1 - roughness)^2 (Blender's mapping, for readers without `Pr`),
//! `Ks` = black for roughness 1, else the dielectric 0.04 blended towards the base colour by metallic,
//! `Ni` = index of refraction, `Tf` = transmission (Blender reads it so), `Ke` = emissive times emissive
//! strength. A mesh without a material uses [`NO_MATERIAL`], written to the MTL when any mesh needs it.
//!
//! Textures: every image a material uses (base colour, normal, emissive) is written beside the OBJ, byte
//! for byte, as `OUT_<n>.<ext>` (`OUT_<n>_<name>.<ext>` when the image has a name), and the MTL names it in
//! `map_Kd`, `map_Bump -bm <scale>` (Blender reads it as a normal map) and `map_Ke`, with a
//! `KHR_texture_transform` offset and scale as `-o` and `-s`. Such a file is replaced only when it does not
//! exist or the MTL beside it is meshlight's and names it (`check_images`). Vertex colours (`COLOR_0`)
//! are written as `v x y z r g b`.
//!
//! Everything is streamed chunk by chunk from the store; every file is written under a temporary name and
//! renamed into place when complete.

use std::collections::HashSet;
use std::io::Write;
use std::path::{Path, PathBuf};

use glam::{Mat4, Vec3};

use super::ply::{instances, normal_matrix, transform_normal};
use super::{ExportReport, OutFile};
use crate::error::{Error, IoContext, Result};
use crate::scene::Material;
use crate::store::{MeshReader, UvOrigin};

/// Names in use, for making object and material names unique.
#[derive(Default)]
struct Names(HashSet<String>);

impl Names {
    fn unique(&mut self, base: &str) -> String {
        // A name is the rest of its line: no line breaks.
        let base: String = base
            .chars()
            .map(|c| if c == '\n' || c == '\r' { '_' } else { c })
            .collect();
        let base = base.trim();
        if self.0.insert(base.to_string()) {
            return base.to_string();
        }
        (1u64..)
            .map(|k| format!("{base}.{k}"))
            .find(|c| self.0.insert(c.clone()))
            .unwrap_or_default()
    }
}

/// Append a float in its shortest round-trip form.
#[inline]
fn push_f32(buf: &mut Vec<u8>, x: f32) {
    let mut b = ryu::Buffer::new();
    buf.extend_from_slice(b.format(x).as_bytes());
}

/// Append a decimal integer.
#[inline]
fn push_u64(buf: &mut Vec<u8>, mut x: u64) {
    let mut d = [0u8; 20];
    let mut i = d.len();
    loop {
        i -= 1;
        d[i] = b'0' + (x % 10) as u8;
        x /= 10;
        if x == 0 {
            break;
        }
    }
    buf.extend_from_slice(&d[i..]);
}

fn push_vec(buf: &mut Vec<u8>, key: &[u8], v: &[f32]) {
    buf.extend_from_slice(key);
    for &x in v {
        buf.push(b' ');
        push_f32(buf, x);
    }
    buf.push(b'\n');
}

/// The material a mesh without one is written with (`usemtl` has no "none", and a reader keeps the last
/// material): meshlight's tracer's default, diffuse grey. The OBJ importer reads it back as no material.
pub const NO_MATERIAL: &str = "meshlight_default";

/// The images the scene's materials use and the file each is written to beside `out`.
pub(crate) fn image_files(scene: &crate::scene::Scene, out: &Path) -> Vec<(u32, PathBuf)> {
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut used: Vec<u32> = scene
        .materials
        .iter()
        .flat_map(|m| [&m.base_color_texture, &m.normal_texture, &m.emissive_texture])
        .flatten()
        .filter_map(|t| scene.textures.get(t.texture as usize)?.source)
        .filter(|&i| scene.images.get(i as usize).is_some_and(|im| im.blob.is_some()))
        .collect();
    used.sort_unstable();
    used.dedup();
    used.into_iter()
        .map(|i| {
            let im = &scene.images[i as usize];
            let ext = match im.mime_type.as_deref() {
                Some("image/jpeg") => "jpg",
                Some("image/webp") => "webp",
                Some("image/ktx2") => "ktx2",
                Some("image/vnd-ms.dds") => "dds",
                _ => "png",
            };
            let name: String = im
                .name
                .as_deref()
                .unwrap_or("")
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || "-_".contains(c) {
                        c
                    } else {
                        '_'
                    }
                })
                .take(40)
                .collect();
            let file = if name.is_empty() {
                format!("{stem}_{i}.{ext}")
            } else {
                format!("{stem}_{i}_{name}.{ext}")
            };
            (i, out.with_file_name(file))
        })
        .collect()
}

/// Refuse to replace an image file beside `out` that an earlier export of meshlight did not write: one
/// may be replaced when it does not exist, or when the MTL beside `out` starts with our header and names
/// it in a statement.
pub(crate) fn check_images(scene: &crate::scene::Scene, out: &Path, force: bool) -> Result<()> {
    if force {
        return Ok(());
    }
    let mtl = std::fs::read(out.with_extension("mtl")).unwrap_or_default();
    let ours = mtl.starts_with(HEADER.as_bytes());
    for (_, f) in image_files(scene, out) {
        if std::fs::symlink_metadata(&f).is_err() {
            continue;
        }
        let name = f
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let named = mtl
            .split(|&c| c == b'\n')
            .any(|l| l.starts_with(b"map_") && l.ends_with(name.as_bytes()));
        if !(ours && named) {
            return Err(Error::usage(format!(
                "{}: exists and was not written by an export of meshlight to {}; writing {} would replace it \
                 (move it away or choose another output name)",
                f.display(),
                out.display(),
                out.display()
            ))
            .with_hint(crate::error::Hint::Force));
        }
    }
    Ok(())
}

/// The `map_*` lines of material `m`, naming the image files in `files` (image -> file name).
fn map_lines(scene: &crate::scene::Scene, m: &Material, files: &std::collections::HashMap<u32, String>) -> Vec<u8> {
    let mut b = Vec::new();
    let slots = [
        ("map_Kd", &m.base_color_texture, false),
        ("map_Bump", &m.normal_texture, true),
        ("map_Ke", &m.emissive_texture, false),
    ];
    for (key, t, bump) in slots {
        let Some(t) = t else { continue };
        let Some(file) = scene
            .textures
            .get(t.texture as usize)
            .and_then(|x| x.source)
            .and_then(|i| files.get(&i))
        else {
            continue;
        };
        b.extend_from_slice(key.as_bytes());
        if bump {
            push_vec(&mut b, b" -bm", &[t.scale]);
            b.pop();
        }
        if let Some(x) = &t.transform {
            push_vec(&mut b, b" -o", &x.offset);
            b.pop();
            push_vec(&mut b, b" -s", &x.scale);
            b.pop();
        }
        b.push(b' ');
        b.extend_from_slice(file.as_bytes());
        b.push(b'\n');
        // A cut-out or blended material's alpha is the base colour image's (Blender reads it from map_d).
        if key == "map_Kd" && m.alpha_mode != crate::scene::AlphaMode::Opaque {
            b.extend_from_slice(b"map_d ");
            b.extend_from_slice(file.as_bytes());
            b.push(b'\n');
        }
    }
    b
}

fn mtl_text(name: &str, m: &Material) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend_from_slice(format!("newmtl {name}\n").as_bytes());
    push_vec(&mut b, b"Kd", &m.base_color[..3]);
    push_vec(&mut b, b"d", &m.base_color[3..4]);
    let r = m.roughness.clamp(0.0, 1.0);
    let metallic = m.metallic.clamp(0.0, 1.0);
    let ks: Vec<f32> = m.base_color[..3]
        .iter()
        .map(|&c| 0.04 + (c - 0.04) * metallic)
        .collect();
    push_vec(&mut b, b"Ks", if r >= 1.0 { &[0.0; 3] } else { &ks });
    // Blender's reading of Ns (roughness = 1 - sqrt(Ns / 1000)), for readers without the PBR extension;
    // Pr and Pm say it exactly for those with it (Blender among them).
    push_vec(&mut b, b"Ns", &[1000.0 * (1.0 - r) * (1.0 - r)]);
    push_vec(&mut b, b"Pr", &[r]);
    push_vec(&mut b, b"Pm", &[metallic]);
    push_vec(&mut b, b"Ni", &[m.ior]);
    if m.transmission > 0.0 {
        push_vec(&mut b, b"Tf", &[m.transmission.clamp(0.0, 1.0); 3]);
    }
    if m.emissive != [0.0; 3] {
        let ke: Vec<f32> = m.emissive.iter().map(|&e| e * m.emissive_strength).collect();
        push_vec(&mut b, b"Ke", &ke);
    }
    b.extend_from_slice(b"illum 2\n");
    b
}

/// The first line of every file this exporter writes: how an export knows an `.mtl` as its own.
pub(crate) const HEADER: &str = "# written by meshlight\n";

/// Bytes of an OBJ line of one position, normal or texture coordinate (three or two shortest-form floats
/// of about 9 characters) and of one face line: an estimate for the disk check, not a bound.
const OBJ_VERTEX_LINE_BYTES: u64 = 30;
const OBJ_FACE_LINE_BYTES: u64 = 24;

/// The first indices of the next object after one of `v` vertices (with texture coordinates, normals).
fn advance(base: &mut [u64; 3], v: u64, uv: bool, nrm: bool) {
    base[0] += v;
    if uv {
        base[1] += v;
    }
    if nrm {
        base[2] += v;
    }
}

/// Write `generation` of `store` to `out` (and the MTL file beside it).
pub(crate) fn export(to: &super::Target) -> Result<ExportReport> {
    let (store, generation, out, progress) = (to.store, to.generation, to.out, to.progress);
    let items = instances(store, generation, to.up)?;
    let mtl_path = out.with_extension("mtl");
    let mtl_name = mtl_path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .ok_or_else(|| Error::usage(format!("{}: not a file name", out.display())))?;
    let mut report = ExportReport::default();
    let lines: u64 = items
        .iter()
        .map(|i| {
            let streams = 1 + u64::from(i.meta.has_normals) + u64::from(i.meta.has_uvs);
            i.meta.vertex_count * streams * OBJ_VERTEX_LINE_BYTES + i.meta.triangle_count * OBJ_FACE_LINE_BYTES
        })
        .sum();
    super::check_disk(out, lines)?;

    let mut mat_names = Names::default();
    mat_names.0.insert("(null)".into());
    mat_names.0.insert(NO_MATERIAL.into());
    let mut mtl = OutFile::create(&mtl_path)?;
    mtl.writer().write_all(format!("{HEADER}\n").as_bytes()).at(&mtl_path)?;
    // The images the materials use, beside the OBJ.
    let scene = store.scene();
    let data = store.data()?;
    let mut files = std::collections::HashMap::new();
    let mut images = Vec::new();
    for (i, path) in image_files(scene, out) {
        let (Some(d), Some(blob)) = (&data, scene.images[i as usize].blob) else {
            continue;
        };
        let mut f = OutFile::create(&path)?;
        d.for_each_chunk(blob, |_, c| f.writer().write_all(c).at(&path))?;
        images.push(f);
        files.insert(
            i,
            path.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
        );
    }
    let mut names: Vec<String> = Vec::new();
    for (i, m) in store.scene().materials.iter().enumerate() {
        let n = mat_names.unique(
            m.name
                .as_deref()
                .filter(|n| !n.trim().is_empty())
                .unwrap_or(&format!("material_{i}")),
        );
        mtl.writer().write_all(&mtl_text(&n, m)).at(&mtl_path)?;
        mtl.writer().write_all(&map_lines(scene, m, &files)).at(&mtl_path)?;
        mtl.writer().write_all(b"\n").at(&mtl_path)?;
        names.push(n);
    }
    if items
        .iter()
        .any(|i| i.meta.primitives.iter().any(|p| p.material.is_none()))
    {
        let grey = Material {
            name: None,
            base_color: [0.8, 0.8, 0.8, 1.0],
            metallic: 0.0,
            roughness: 1.0,
            ..Material::default()
        };
        mtl.writer().write_all(&mtl_text(NO_MATERIAL, &grey)).at(&mtl_path)?;
        mtl.writer().write_all(b"\n").at(&mtl_path)?;
    }

    let mut obj = OutFile::resumable(out, to.resume, items.len() as u64)?;
    let start = obj.start();
    if start.units == 0 {
        obj.writer()
            .write_all(format!("{HEADER}mtllib {mtl_name}\n").as_bytes())
            .at(out)?;
    }
    report.resumed_units = start.units;
    let mut obj_names = Names::default();
    // Indices of the first vertex, texture coordinate and normal of the next object (1-based).
    let mut base = [1u64; 3];
    // The material of the last `usemtl` written: the one state a resumed export cannot tell from the
    // metadata of the meshes before it, so its checkpoints record it.
    let mut state: Option<u32> = serde_json::from_value(start.state.clone()).unwrap_or(None);
    let mut buf: Vec<u8> = Vec::with_capacity(1 << 20);
    let mut meshes = HashSet::new();
    for (k, it) in items.iter().enumerate() {
        let scene_name = store
            .scene()
            .meshes
            .get(it.mesh as usize)
            .map_or(it.meta.name.as_str(), |m| &m.name);
        let name = obj_names.unique(if scene_name.trim().is_empty() {
            "mesh"
        } else {
            scene_name
        });
        let (uv, nrm) = (it.meta.has_uvs, it.meta.has_normals);
        if (k as u64) < start.units {
            // In the file already: only what the meshes after it build on.
            advance(&mut base, it.meta.vertex_count, uv, nrm);
            meshes.insert(it.mesh);
            report.vertices += it.meta.vertex_count;
            report.triangles += it.meta.triangle_count;
            progress.inc(it.progress_bytes);
            continue;
        }
        let r = MeshReader::open_located(&it.path)?;
        let w = obj.writer();
        w.write_all(format!("o {name}\n").as_bytes()).at(out)?;
        let identity = it.world == Mat4::IDENTITY;
        let colours = super::colours(store, it.mesh, &r)?;
        r.for_each_position_chunk(|first, ps| {
            buf.clear();
            for (k, p) in ps.iter().enumerate() {
                let p = if identity {
                    *p
                } else {
                    it.world.transform_point3(Vec3::from_array(*p)).to_array()
                };
                match colours.as_ref().and_then(|c| c.get(first as usize + k)) {
                    Some(c) => push_vec(&mut buf, b"v", &[p[0], p[1], p[2], c[0], c[1], c[2]]),
                    None => push_vec(&mut buf, b"v", &p),
                }
            }
            obj.writer().write_all(&buf).at(out)
        })?;
        if uv {
            r.for_each_uv_chunk_as(UvOrigin::BottomLeft, |_, ts| {
                buf.clear();
                for t in ts {
                    push_vec(&mut buf, b"vt", t);
                }
                obj.writer().write_all(&buf).at(out)
            })?;
        }
        if nrm {
            let nm = normal_matrix(&it.world);
            r.for_each_normal_chunk(|_, ns| {
                buf.clear();
                for n in ns {
                    let n = nm.as_ref().map_or(*n, |m| transform_normal(m, *n));
                    push_vec(&mut buf, b"vn", &n);
                }
                obj.writer().write_all(&buf).at(out)
            })?;
        }
        let prims = &it.meta.primitives;
        let mut p = 0usize;
        r.for_each_triangle_chunk(|first, ts| {
            buf.clear();
            for (k, t) in ts.iter().enumerate() {
                let tri = first + k as u64;
                while p < prims.len() && prims[p].first_triangle <= tri {
                    let m = prims[p].material;
                    if m != state {
                        buf.extend_from_slice(b"usemtl ");
                        let n = m
                            .and_then(|m| names.get(m as usize))
                            .map_or(NO_MATERIAL, |s| s.as_str());
                        buf.extend_from_slice(n.as_bytes());
                        buf.push(b'\n');
                        state = m;
                    }
                    p += 1;
                }
                buf.push(b'f');
                for &i in t {
                    buf.push(b' ');
                    push_u64(&mut buf, base[0] + i as u64);
                    if uv || nrm {
                        buf.push(b'/');
                    }
                    if uv {
                        push_u64(&mut buf, base[1] + i as u64);
                    }
                    if nrm {
                        buf.push(b'/');
                        push_u64(&mut buf, base[2] + i as u64);
                    }
                }
                buf.push(b'\n');
            }
            obj.writer().write_all(&buf).at(out)
        })?;
        advance(&mut base, it.meta.vertex_count, uv, nrm);
        meshes.insert(it.mesh);
        report.vertices += it.meta.vertex_count;
        report.triangles += it.meta.triangle_count;
        progress.inc(it.progress_bytes);
        obj.done(k as u64 + 1, serde_json::json!(state))?;
    }
    // The images first: the MTL that names them goes into place after them.
    let images = images.into_iter().map(OutFile::commit).collect::<Result<Vec<_>>>()?;
    report.files.push(obj.commit()?);
    report.files.push(mtl.commit()?);
    report.files.extend(images);
    report.meshes = meshes.len() as u64;
    report.instances = items.len() as u64;
    Ok(report)
}
