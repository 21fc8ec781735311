//! glTF 2.0 exporter: `.glb` (binary container), or `.gltf` with its geometry in a `.bin` beside it, which has
//! no size limit (a GLB cannot exceed 4 GiB: its lengths are 32-bit).
//!
//! Follows the Khronos glTF 2.0 specification (<https://registry.khronos.org/glTF/specs/2.0/glTF-2.0.html>),
//! section 4.4 for the GLB layout, and KHR_lights_punctual plus the KHR_materials_transmission, _ior and
//! _emissive_strength extensions (written only where a material differs from their defaults).
//!
//! Everything the JSON needs is computed up front from the geometry metadata (counts, primitives, exact
//! bounds), so the JSON is written first and the binary data then streamed mesh by mesh and chunk by chunk
//! from the store, never holding a whole mesh. Per mesh: one POSITION (with min/max), NORMAL and TEXCOORD_0
//! accessor shared by all its primitives, and one index accessor per primitive (u16 when the mesh has
//! fewer than 65536 vertices, else u32). Every buffer view starts on a 4-byte boundary.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use gltf::json;
use json::validation::{Checked::Valid, USize64};
use json::Index;

use super::{ExportReport, OutFile, Target};
use crate::error::{Error, IoContext, Result};
use crate::scene::{self, AlphaMode, LightKind, Projection, Scene, Transform};
use crate::store::{Generation, GeometryMeta, MeshEntry, Primitive, Store, UvOrigin};
use crate::util::Progress;

/// Write `generation` of `store` to `out`: a GLB when `binary`, else `out` (`.gltf`) and `out` with the
/// extension `.bin`.
pub(crate) fn export(to: &Target, binary: bool) -> Result<ExportReport> {
    let (store, generation, out, progress) = (to.store, to.generation, to.out, to.progress);
    let scene = store.scene();
    let mut report = ExportReport::default();
    let plan = Plan::build(store, generation, &mut report)?;
    let bin_path = out.with_extension("bin");
    let bin_uri = (!binary).then(|| {
        let name = bin_path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        percent_encode(&name)
    });
    let root = plan.document(scene, bin_uri, &mut report);
    report.meshes = plan.meshes.len() as u64;
    report.vertices = plan.meshes.iter().map(|m| m.meta.vertex_count).sum();
    report.triangles = plan.meshes.iter().map(|m| m.meta.triangle_count).sum();
    report.instances = root.nodes.iter().filter(|n| n.mesh.is_some()).count() as u64;
    super::check_disk(out, plan.bin_len)?;
    if binary {
        let json = serialize(out, &root, false)?;
        let json_len = json.len().next_multiple_of(4) as u64;
        let total = glb_length(out, json_len, plan.bin_len)?;
        let mut f = OutFile::resumable(out, to.resume, plan.meshes.len() as u64)?;
        let start = f.start();
        let mut head = Vec::with_capacity(20 + json_len as usize);
        head.extend_from_slice(b"glTF");
        head.extend_from_slice(&2u32.to_le_bytes());
        head.extend_from_slice(&total.to_le_bytes());
        head.extend_from_slice(&(json_len as u32).to_le_bytes());
        head.extend_from_slice(b"JSON");
        head.extend_from_slice(&json);
        head.resize(20 + json_len as usize, b' ');
        if plan.bin_len > 0 {
            head.extend_from_slice(&(plan.bin_len as u32).to_le_bytes());
            head.extend_from_slice(b"BIN\0");
        }
        if start.units == 0 {
            f.writer().write_all(&head).at(out)?;
        }
        report.resumed_units = start.units;
        plan.stream(store, &mut f, out, progress, start.units)?;
        report.files.push(f.commit()?);
    } else {
        let json = serialize(out, &root, true)?;
        let bin = if plan.bin_len > 0 {
            let mut f = OutFile::resumable(&bin_path, to.resume, plan.meshes.len() as u64)?;
            report.resumed_units = f.start().units;
            plan.stream(store, &mut f, &bin_path, progress, report.resumed_units)?;
            Some(f)
        } else {
            None
        };
        let mut f = OutFile::create(out)?;
        f.writer().write_all(&json).at(out)?;
        // The .bin goes into place first, so the .gltf never names a file that is not there.
        let bin = bin.map(OutFile::commit).transpose()?;
        report.files.push(f.commit()?);
        report.files.extend(bin);
    }
    Ok(report)
}

/// The length of a GLB with a JSON chunk of `json_len` bytes (padded) and a binary chunk of `bin_len`, or
/// an error if it exceeds what the GLB header can hold.
fn glb_length(out: &Path, json_len: u64, bin_len: u64) -> Result<u32> {
    let bin_chunk = if bin_len > 0 { 8 + bin_len } else { 0 };
    let total = 12 + 8 + json_len + bin_chunk;
    u32::try_from(total).map_err(|_| {
        Error::usage(format!(
            "{}: the scene needs {total} bytes as GLB, over the format's 4 GiB limit; export to a .gltf path \
             instead (it writes the geometry to a .bin beside it, without that limit)",
            out.display()
        ))
    })
}

fn serialize(out: &Path, root: &json::Root, pretty: bool) -> Result<Vec<u8>> {
    let r = if pretty {
        serde_json::to_vec_pretty(root)
    } else {
        serde_json::to_vec(root)
    };
    r.map_err(|e| Error::io(out, std::io::Error::other(e)))
}

/// One mesh as it will be written.
struct MeshPlan<'a> {
    entry: &'a MeshEntry,
    meta: GeometryMeta,
    /// The primitives with triangles, in order (they tile the triangles).
    prims: Vec<Primitive>,
    u16_indices: bool,
    json: json::Mesh,
}

/// The layout of the binary buffer and the JSON objects that describe it.
struct Plan<'a> {
    meshes: Vec<MeshPlan<'a>>,
    /// glTF mesh index of every scene mesh (none when it has no geometry to write).
    mesh_map: Vec<Option<u32>>,
    views: Vec<json::buffer::View>,
    accessors: Vec<json::Accessor>,
    bin_len: u64,
}

impl<'a> Plan<'a> {
    fn build(store: &Store, generation: &'a Generation, report: &mut ExportReport) -> Result<Plan<'a>> {
        let scene = store.scene();
        let mut plan = Plan {
            meshes: Vec::new(),
            mesh_map: vec![None; scene.meshes.len()],
            views: Vec::new(),
            accessors: Vec::new(),
            bin_len: 0,
        };
        let (mut without_geometry, mut empty) = (0u64, 0u64);
        for entry in &generation.meshes {
            if entry.geometry.is_none() {
                without_geometry += 1;
                continue;
            }
            let meta = store.mesh_reader(entry)?.meta().clone();
            let prims: Vec<Primitive> = meta
                .primitives
                .iter()
                .filter(|p| p.triangle_count > 0)
                .cloned()
                .collect();
            if meta.triangle_count == 0 || prims.is_empty() {
                empty += 1;
                continue;
            }
            let Some(slot) = plan.mesh_map.get_mut(entry.mesh as usize) else {
                continue;
            };
            *slot = Some(plan.meshes.len() as u32);
            let name = scene.meshes.get(entry.mesh as usize).map(|m| m.name.clone());
            let m = plan.add_mesh(entry, meta, prims, name, scene.materials.len());
            plan.meshes.push(m);
        }
        if without_geometry > 0 {
            report.warnings.push(format!(
                "{without_geometry} mesh(es) have no geometry in generation {} (failed or culled); their nodes are \
                 written without a mesh",
                generation.id
            ));
        }
        if empty > 0 {
            report.warnings.push(format!(
                "{empty} mesh(es) have no triangles in generation {}; their nodes are written without a mesh",
                generation.id
            ));
        }
        Ok(plan)
    }

    /// Add a buffer view of `len` bytes (padded to 4) and an accessor over it; returns the accessor index.
    fn add(&mut self, len: u64, target: json::buffer::Target, accessor: json::Accessor) -> Index<json::Accessor> {
        let view = self.views.len() as u32;
        self.views.push(json::buffer::View {
            buffer: Index::new(0),
            byte_length: USize64(len),
            byte_offset: Some(USize64(self.bin_len)),
            byte_stride: None,
            name: None,
            target: Some(Valid(target)),
            extensions: None,
            extras: Default::default(),
        });
        self.bin_len += len.next_multiple_of(4);
        self.accessors.push(json::Accessor {
            buffer_view: Some(Index::new(view)),
            ..accessor
        });
        Index::new(self.accessors.len() as u32 - 1)
    }

    fn add_mesh(
        &mut self,
        entry: &'a MeshEntry,
        meta: GeometryMeta,
        prims: Vec<Primitive>,
        name: Option<String>,
        material_count: usize,
    ) -> MeshPlan<'a> {
        use json::accessor::{ComponentType, Type};
        use json::buffer::Target;
        use json::mesh::Semantic;
        let v = meta.vertex_count;
        let mut attributes = BTreeMap::new();
        let pos = self.add(
            v * 12,
            Target::ArrayBuffer,
            accessor(
                v,
                ComponentType::F32,
                Type::Vec3,
                Some((meta.bounds_min, meta.bounds_max)),
            ),
        );
        attributes.insert(Valid(Semantic::Positions), pos);
        if meta.has_normals {
            let a = self.add(
                v * 12,
                Target::ArrayBuffer,
                accessor(v, ComponentType::F32, Type::Vec3, None),
            );
            attributes.insert(Valid(Semantic::Normals), a);
        }
        if meta.has_uvs {
            let a = self.add(
                v * 8,
                Target::ArrayBuffer,
                accessor(v, ComponentType::F32, Type::Vec2, None),
            );
            attributes.insert(Valid(Semantic::TexCoords(0)), a);
        }
        let u16_indices = v < 1 << 16;
        let (comp, size) = if u16_indices {
            (ComponentType::U16, 2)
        } else {
            (ComponentType::U32, 4)
        };
        let mut primitives = Vec::with_capacity(prims.len());
        for p in &prims {
            let n = p.triangle_count * 3;
            let indices = self.add(
                n * size,
                Target::ElementArrayBuffer,
                accessor(n, comp, Type::Scalar, None),
            );
            primitives.push(json::mesh::Primitive {
                attributes: attributes.clone(),
                extensions: None,
                extras: Default::default(),
                indices: Some(indices),
                material: p.material.filter(|&m| (m as usize) < material_count).map(Index::new),
                mode: Valid(json::mesh::Mode::Triangles),
                targets: None,
            });
        }
        MeshPlan {
            entry,
            meta,
            prims,
            u16_indices,
            json: json::Mesh {
                extensions: None,
                extras: Default::default(),
                name,
                primitives,
                weights: None,
            },
        }
    }

    /// The glTF document.
    #[allow(clippy::needless_update)] // see `node`
    fn document(&self, scene: &Scene, bin_uri: Option<String>, report: &mut ExportReport) -> json::Root {
        let mut used = Vec::new();
        let materials: Vec<json::Material> = scene.materials.iter().map(|m| material(m, &mut used)).collect();
        let lights: Vec<_> = scene.lights.iter().map(light).collect();
        if !lights.is_empty() {
            used.push("KHR_lights_punctual".to_string());
        }
        used.sort();
        used.dedup();
        let nodes = scene.nodes.iter().map(|n| node(n, &self.mesh_map)).collect();
        let buffers = if self.bin_len > 0 {
            vec![json::Buffer {
                byte_length: USize64(self.bin_len),
                name: None,
                uri: bin_uri,
                extensions: None,
                extras: Default::default(),
            }]
        } else {
            Vec::new()
        };
        if scene.roots.is_empty() && !scene.nodes.is_empty() {
            report
                .warnings
                .push("the scene has no root nodes; no glTF scene is written".to_string());
        }
        let scenes = if scene.roots.is_empty() {
            Vec::new()
        } else {
            vec![json::Scene {
                extensions: None,
                extras: Default::default(),
                name: None,
                nodes: scene.roots.iter().map(|&r| Index::new(r)).collect(),
            }]
        };
        json::Root {
            asset: json::Asset {
                copyright: None,
                extensions: None,
                extras: Default::default(),
                generator: Some(format!("meshlight {}", env!("CARGO_PKG_VERSION"))),
                min_version: None,
                version: "2.0".to_string(),
            },
            scene: (!scenes.is_empty()).then(|| Index::new(0)),
            scenes,
            nodes,
            meshes: self.meshes.iter().map(|m| m.json.clone()).collect(),
            materials,
            cameras: scene.cameras.iter().map(camera).collect(),
            accessors: self.accessors.clone(),
            buffer_views: self.views.clone(),
            buffers,
            extensions: (!lights.is_empty()).then(|| json::extensions::root::Root {
                khr_lights_punctual: Some(json::extensions::root::KhrLightsPunctual { lights }),
                ..Default::default()
            }),
            extensions_used: used,
            ..Default::default()
        }
    }

    /// Stream the binary buffer to `f`, in the order the views were laid out, after the first `skip`
    /// meshes (a resumed export's file holds them). `path` names the output for errors.
    fn stream(&self, store: &Store, f: &mut OutFile, path: &Path, progress: &Progress, skip: u64) -> Result<()> {
        let skip = skip as usize;
        let before: u64 = self.meshes.iter().take(skip).map(|m| self.views_bytes_of(m)).sum();
        let mut n = before;
        for m in self.meshes.iter().take(skip) {
            progress.inc(m.entry.file_bytes);
        }
        for (i, m) in self.meshes.iter().enumerate().skip(skip) {
            let mut out = Counting { w: f.writer(), n, path };
            let r = store.mesh_reader(m.entry)?;
            if r.meta() != &m.meta {
                return Err(Error::corrupt(r.path(), "geometry metadata changed during the export"));
            }
            let start = out.n;
            r.for_each_position_chunk(|_, c| out.f32s(bytemuck::cast_slice(c)))?;
            if m.meta.has_normals {
                r.for_each_normal_chunk(|_, c| out.f32s(bytemuck::cast_slice(c)))?;
            }
            if m.meta.has_uvs {
                r.for_each_uv_chunk_as(UvOrigin::TopLeft, |_, c| out.f32s(bytemuck::cast_slice(c)))?;
            }
            let mut p = 0usize;
            let mut scratch: Vec<u16> = Vec::new();
            let mismatch = || Error::corrupt(r.path(), "triangles do not match the primitive ranges");
            r.for_each_triangle_chunk(|first, ts| {
                let mut t = first;
                let mut rest = ts;
                while !rest.is_empty() {
                    let prim = m.prims.get(p).ok_or_else(mismatch)?;
                    let end = prim.first_triangle + prim.triangle_count;
                    if t < prim.first_triangle || t >= end {
                        return Err(mismatch());
                    }
                    let take = ((end - t) as usize).min(rest.len());
                    let (now, later) = rest.split_at(take);
                    let flat: &[u32] = bytemuck::cast_slice(now);
                    if m.u16_indices {
                        scratch.clear();
                        // Every index is below the vertex count (checked by the reader), which is < 65536.
                        scratch.extend(flat.iter().map(|&i| i as u16));
                        out.u16s(&scratch)?;
                    } else {
                        out.u32s(flat)?;
                    }
                    t += take as u64;
                    rest = later;
                    if t == end {
                        out.pad4()?;
                        p += 1;
                    }
                }
                Ok(())
            })?;
            if p != m.prims.len() {
                return Err(mismatch());
            }
            let expected: u64 = self.views_bytes_of(m);
            if out.n - start != expected {
                return Err(Error::corrupt(
                    r.path(),
                    format!("wrote {} bytes for the mesh, its layout has {expected}", out.n - start),
                ));
            }
            progress.inc(m.entry.file_bytes);
            n = out.n;
            f.done(i as u64 + 1, serde_json::Value::Null)?;
        }
        if n != self.bin_len {
            return Err(Error::corrupt(
                store.dir(),
                format!("wrote {n} bytes of geometry, the layout has {}", self.bin_len),
            ));
        }
        Ok(())
    }

    /// Bytes (with padding) the views of mesh `m` take.
    fn views_bytes_of(&self, m: &MeshPlan) -> u64 {
        let v = m.meta.vertex_count;
        let attrs = v * 12 + if m.meta.has_normals { v * 12 } else { 0 } + if m.meta.has_uvs { v * 8 } else { 0 };
        let size = if m.u16_indices { 2 } else { 4 };
        attrs
            + m.prims
                .iter()
                .map(|p| (p.triangle_count * 3 * size).next_multiple_of(4))
                .sum::<u64>()
    }
}

fn accessor(
    count: u64,
    comp: json::accessor::ComponentType,
    ty: json::accessor::Type,
    bounds: Option<([f32; 3], [f32; 3])>,
) -> json::Accessor {
    json::Accessor {
        buffer_view: None,
        byte_offset: None,
        count: USize64(count),
        component_type: Valid(json::accessor::GenericComponentType(comp)),
        extensions: None,
        extras: Default::default(),
        type_: Valid(ty),
        min: bounds.map(|b| serde_json::json!(b.0)),
        max: bounds.map(|b| serde_json::json!(b.1)),
        name: None,
        normalized: false,
        sparse: None,
    }
}

/// A writer that counts bytes and writes little-endian numbers.
struct Counting<'w, 'p, W: Write> {
    w: &'w mut W,
    n: u64,
    path: &'p Path,
}

impl<W: Write> Counting<'_, '_, W> {
    fn bytes(&mut self, b: &[u8]) -> Result<()> {
        self.w.write_all(b).at(self.path)?;
        self.n += b.len() as u64;
        Ok(())
    }

    fn f32s(&mut self, v: &[f32]) -> Result<()> {
        self.u32s(bytemuck::cast_slice(v))
    }

    fn u32s(&mut self, v: &[u32]) -> Result<()> {
        if cfg!(target_endian = "little") {
            self.bytes(bytemuck::cast_slice(v))
        } else {
            let le: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
            self.bytes(&le)
        }
    }

    fn u16s(&mut self, v: &[u16]) -> Result<()> {
        if cfg!(target_endian = "little") {
            self.bytes(bytemuck::cast_slice(v))
        } else {
            let le: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
            self.bytes(&le)
        }
    }

    fn pad4(&mut self) -> Result<()> {
        let pad = (4 - self.n % 4) % 4;
        self.bytes(&[0u8; 3][..pad as usize])
    }
}

fn same_bits<const N: usize>(a: [f32; N], b: [f32; N]) -> bool {
    a.map(f32::to_bits) == b.map(f32::to_bits)
}

// `..Default::default()` on gltf-json structs keeps this compiling when a gltf feature adds fields.
#[allow(clippy::needless_update)]
fn node(n: &scene::Node, mesh_map: &[Option<u32>]) -> json::Node {
    let mut j = json::Node {
        camera: n.camera.map(Index::new),
        children: (!n.children.is_empty()).then(|| n.children.iter().map(|&c| Index::new(c)).collect()),
        extensions: n.light.map(|l| json::extensions::scene::Node {
            khr_lights_punctual: Some(json::extensions::scene::khr_lights_punctual::KhrLightsPunctual {
                light: Index::new(l),
            }),
            ..Default::default()
        }),
        mesh: n
            .mesh
            .and_then(|m| mesh_map.get(m as usize).copied().flatten())
            .map(Index::new),
        name: n.name.clone(),
        ..Default::default()
    };
    match n.transform {
        Transform::Matrix(m) => j.matrix = Some(m),
        Transform::Trs {
            translation,
            rotation,
            scale,
        } => {
            // Parts equal (bit for bit) to the identity are left out; a reader fills in the same values.
            if !same_bits(translation, [0.0; 3]) {
                j.translation = Some(translation);
            }
            if !same_bits(rotation, [0.0, 0.0, 0.0, 1.0]) {
                j.rotation = Some(json::scene::UnitQuaternion(rotation));
            }
            if !same_bits(scale, [1.0; 3]) {
                j.scale = Some(scale);
            }
        }
    }
    j
}

fn material(m: &scene::Material, used: &mut Vec<String>) -> json::Material {
    use json::extensions::material as ext;
    use json::material as mat;
    let d = scene::Material::default();
    let mut e = ext::Material::default();
    if m.transmission != d.transmission {
        e.transmission = Some(ext::Transmission {
            transmission_factor: ext::TransmissionFactor(m.transmission),
            ..Default::default()
        });
        used.push("KHR_materials_transmission".into());
    }
    if m.ior != d.ior {
        e.ior = Some(ext::Ior {
            ior: ext::IndexOfRefraction(m.ior),
            ..Default::default()
        });
        used.push("KHR_materials_ior".into());
    }
    if m.emissive_strength != d.emissive_strength {
        e.emissive_strength = Some(ext::EmissiveStrength {
            emissive_strength: ext::EmissiveStrengthFactor(m.emissive_strength),
        });
        used.push("KHR_materials_emissive_strength".into());
    }
    let any_ext = e.transmission.is_some() || e.ior.is_some() || e.emissive_strength.is_some();
    json::Material {
        alpha_cutoff: m.alpha_cutoff.map(mat::AlphaCutoff),
        alpha_mode: Valid(match m.alpha_mode {
            AlphaMode::Opaque => mat::AlphaMode::Opaque,
            AlphaMode::Mask => mat::AlphaMode::Mask,
            AlphaMode::Blend => mat::AlphaMode::Blend,
        }),
        double_sided: m.double_sided,
        name: m.name.clone(),
        pbr_metallic_roughness: mat::PbrMetallicRoughness {
            base_color_factor: mat::PbrBaseColorFactor(m.base_color),
            metallic_factor: mat::StrengthFactor(m.metallic),
            roughness_factor: mat::StrengthFactor(m.roughness),
            ..Default::default()
        },
        emissive_factor: mat::EmissiveFactor(m.emissive),
        extensions: any_ext.then_some(e),
        ..Default::default()
    }
}

fn light(l: &scene::Light) -> json::extensions::scene::khr_lights_punctual::Light {
    use json::extensions::scene::khr_lights_punctual as klp;
    let (type_, spot) = match l.kind {
        LightKind::Point => (klp::Type::Point, None),
        LightKind::Directional => (klp::Type::Directional, None),
        LightKind::Spot {
            inner_cone_angle,
            outer_cone_angle,
        } => (
            klp::Type::Spot,
            Some(klp::Spot {
                inner_cone_angle,
                outer_cone_angle,
            }),
        ),
    };
    klp::Light {
        color: l.color,
        extensions: None,
        extras: Default::default(),
        intensity: l.intensity,
        name: l.name.clone(),
        range: l.range,
        spot,
        type_: Valid(type_),
    }
}

fn camera(c: &scene::Camera) -> json::Camera {
    use json::camera as cam;
    let (type_, perspective, orthographic) = match c.projection {
        Projection::Perspective {
            yfov,
            aspect_ratio,
            znear,
            zfar,
        } => (
            cam::Type::Perspective,
            Some(cam::Perspective {
                aspect_ratio,
                yfov,
                zfar,
                znear,
                extensions: None,
                extras: Default::default(),
            }),
            None,
        ),
        Projection::Orthographic {
            xmag,
            ymag,
            znear,
            zfar,
        } => (
            cam::Type::Orthographic,
            None,
            Some(cam::Orthographic {
                xmag,
                ymag,
                zfar,
                znear,
                extensions: None,
                extras: Default::default(),
            }),
        ),
    };
    json::Camera {
        name: c.name.clone(),
        orthographic,
        perspective,
        type_: Valid(type_),
        extensions: None,
        extras: Default::default(),
    }
}

/// Percent-encode a file name for a relative URI (RFC 3986: everything but unreserved characters).
/// Whether the `.gltf` at `gltf` was written by meshlight and names `bin` (a file beside it) as a buffer:
/// then `bin` is an earlier export's, which a new export of the same name may replace.
pub(crate) fn names_as_buffer(gltf: &Path, bin: &Path) -> bool {
    /// Our `.gltf` files hold the scene graph only; a larger one is not ours.
    const MAX_JSON: u64 = 256 << 20;
    let Some(name) = bin.file_name().map(|n| percent_encode(&n.to_string_lossy())) else {
        return false;
    };
    if !std::fs::metadata(gltf).is_ok_and(|m| m.is_file() && m.len() <= MAX_JSON) {
        return false;
    }
    let Ok(v) = std::fs::read(gltf).map(|b| serde_json::from_slice::<serde_json::Value>(&b)) else {
        return false;
    };
    let Ok(v) = v else {
        return false;
    };
    let ours = v["asset"]["generator"]
        .as_str()
        .is_some_and(|g| g.starts_with("meshlight"));
    let named = v["buffers"]
        .as_array()
        .is_some_and(|b| b.iter().any(|b| b["uri"].as_str() == Some(name.as_str())));
    ours && named
}

fn percent_encode(name: &str) -> String {
    let mut s = String::with_capacity(name.len());
    for b in name.bytes() {
        if b.is_ascii_alphanumeric() || b"-._~".contains(&b) {
            s.push(b as char);
        } else {
            s.push_str(&format!("%{b:02X}"));
        }
    }
    s
}

#[cfg(test)]
mod tests;
