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
//! accessor shared by all its primitives, one accessor per extra attribute and morph target attribute
//! (gathered from the originals through the geometry's `sources`), and one index accessor per primitive
//! (u16 when the mesh has fewer than 65536 vertices, else u32). After the meshes: every image, byte for
//! byte, and the accessors of skins and animations, from the scene data file. Every buffer view starts on
//! a 4-byte boundary, and attribute elements of 1 to 3 bytes are padded to 4 (`byteStride`).
//!
//! The JSON meshlight keeps without reading ([`crate::scene::GltfResidue`]: whole materials and textures,
//! extras, extensions it does not read, skins, animations) is spliced into the document as it was, with
//! accessor indices renumbered to this file's.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use serde_json::Value;

use gltf::json;
use json::validation::{Checked::Valid, USize64};
use json::Index;

use meshoptimizer_rs::codec::{encode_index_buffer, encode_vertex_buffer, IndexEncoding, VertexEncoding};

use super::quantize::{self, Quant};
use super::{gather, Compression, ExportReport, OutFile, Target};
use crate::error::{Error, IoContext, Result};
use crate::scene::{self, AlphaMode, LightKind, Projection, Scene, Transform};
use crate::store::{Attribute, Component, Generation, GeometryMeta, MeshEntry, Primitive, Store, UvOrigin};
use crate::util::Progress;

/// Write `generation` of `store` to `out`: a GLB when `binary`, else `out` (`.gltf`) and `out` with the
/// extension `.bin`.
pub(crate) fn export(to: &Target, binary: bool) -> Result<ExportReport> {
    let (store, generation, out, progress) = (to.store, to.generation, to.out, to.progress);
    let scene = store.scene();
    let mut report = ExportReport::default();
    let mut plan = Plan::build(store, generation, to.quantize, &mut report)?;
    if to.compress == Compression::Meshopt {
        plan.compress(store)?;
    }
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
    let root = plan.splice(scene, root, out)?;
    let units = plan.units();
    super::check_disk(out, plan.bin_len)?;
    if binary {
        let json = serialize(out, &root, false)?;
        let json_len = json.len().next_multiple_of(4) as u64;
        let total = glb_length(out, json_len, plan.bin_len)?;
        let mut f = OutFile::resumable(out, to.resume, units)?;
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
            let mut f = OutFile::resumable(&bin_path, to.resume, units)?;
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

fn serialize(out: &Path, root: &Value, pretty: bool) -> Result<Vec<u8>> {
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
    /// The extra attributes, in the originals' order, and the original geometry that holds them (none:
    /// this geometry is the original).
    extras: Vec<Attribute>,
    origin: Option<MeshEntry>,
    /// Per primitive's JSON: extra attribute name -> accessor, and per morph target the same.
    extra_json: (BTreeMap<String, u32>, Vec<BTreeMap<String, u32>>),
    /// `KHR_mesh_quantization` of its positions, normals and texture coordinates (`--quantize`).
    quant: Option<Quant>,
    /// Its views, in [`Plan::views`].
    views: std::ops::Range<usize>,
    /// Its views' `EXT_meshopt_compression` streams (`--compress meshopt`).
    meshopt: Option<MeshoptMesh>,
}

/// A mesh's compressed views, in the order of its views.
#[derive(Clone, Debug)]
struct MeshoptMesh {
    views: Vec<MeshoptView>,
}

/// One view as an `EXT_meshopt_compression` stream.
#[derive(Clone, Copy, Debug)]
struct MeshoptView {
    /// Elements (vertices, or indices for `TRIANGLES`) and their size in bytes.
    count: u64,
    stride: u64,
    triangles: bool,
    /// The stream's length and offset in buffer 0.
    len: u64,
    offset: u64,
}

/// The layout of the binary buffer and the JSON objects that describe it.
struct Plan<'a> {
    meshes: Vec<MeshPlan<'a>>,
    /// glTF mesh index of every scene mesh (none when it has no geometry to write).
    mesh_map: Vec<Option<u32>>,
    views: Vec<json::buffer::View>,
    accessors: Vec<json::Accessor>,
    bin_len: u64,
    /// Blobs of the scene data file written after the meshes, in order, with their view.
    blobs: Vec<(u32, u32)>,
    /// With `--compress meshopt`: the length of the fallback buffer (buffer 1, without data) that holds the
    /// mesh views' uncompressed layout.
    fallback_len: Option<u64>,
}

impl<'a> Plan<'a> {
    fn build(store: &Store, generation: &'a Generation, quantize: bool, report: &mut ExportReport) -> Result<Plan<'a>> {
        let scene = store.scene();
        // Meshes a skin deforms: a skinned mesh ignores its node's transform, so it cannot be dequantized by
        // a node and stays in floats.
        let mut skinned = vec![false; scene.meshes.len()];
        for (i, n) in scene.nodes.iter().enumerate() {
            let kept = scene.gltf.nodes.get(i).and_then(|k| k.as_deref());
            let has_skin = kept
                .and_then(|k| serde_json::from_str::<Value>(k).ok())
                .is_some_and(|v| v.get("skin").is_some());
            if let (true, Some(m)) = (has_skin, n.mesh) {
                if let Some(s) = skinned.get_mut(m as usize) {
                    *s = true;
                }
            }
        }
        let mut kept_float: Vec<String> = Vec::new();
        let mut plan = Plan {
            meshes: Vec::new(),
            mesh_map: vec![None; scene.meshes.len()],
            views: Vec::new(),
            accessors: Vec::new(),
            bin_len: 0,
            blobs: Vec::new(),
            fallback_len: None,
        };
        let originals = store.generation(Some(0))?;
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
            // The extra attributes are the originals'; a derived geometry names them through `sources`.
            let origin = if meta.has_sources {
                originals
                    .meshes
                    .get(entry.mesh as usize)
                    .filter(|o| o.geometry.is_some())
                    .cloned()
            } else {
                None
            };
            let extras = match &origin {
                Some(o) => store.mesh_reader(o)?.meta().attributes.clone(),
                None => meta.attributes.clone(),
            };
            let target_bounds = target_position_bounds(store, entry, origin.as_ref(), &extras)?;
            let morphs = extras.iter().any(|a| a.target.is_some());
            let quant = if !quantize {
                None
            } else if morphs || skinned.get(entry.mesh as usize).copied().unwrap_or(false) {
                kept_float.push(format!(
                    "{} ({})",
                    name.as_deref().unwrap_or("unnamed"),
                    if morphs { "morph targets" } else { "skinned" }
                ));
                None
            } else {
                let mut range: Option<([f32; 2], [f32; 2])> = None;
                if meta.has_uvs {
                    store
                        .mesh_reader(entry)?
                        .for_each_uv_chunk_as(UvOrigin::TopLeft, |_, c| {
                            for t in c {
                                let r = range.get_or_insert((*t, *t));
                                for (k, &x) in t.iter().enumerate() {
                                    r.0[k] = r.0[k].min(x);
                                    r.1[k] = r.1[k].max(x);
                                }
                            }
                            Ok(())
                        })?;
                }
                Some(Quant::of(meta.bounds_min, meta.bounds_max, range))
            };
            let m = plan.add_mesh(
                entry,
                meta,
                prims,
                name,
                scene.materials.len(),
                extras,
                origin,
                target_bounds,
                quant,
            );
            plan.meshes.push(m);
        }
        if !kept_float.is_empty() {
            report.warnings.push(format!(
                "quantization: {} mesh(es) are written in floats, as no node can dequantize them: {}",
                kept_float.len(),
                kept_float.join(", ")
            ));
        }
        // Images and kept accessors, after the meshes.
        for (b, &len) in scene.blobs.iter().enumerate() {
            let view = plan.views.len() as u32;
            plan.views.push(json::buffer::View {
                buffer: Index::new(0),
                byte_length: USize64(len),
                byte_offset: Some(USize64(plan.bin_len)),
                byte_stride: None,
                name: None,
                target: None,
                extensions: None,
                extras: Default::default(),
            });
            plan.bin_len += len.next_multiple_of(4);
            plan.blobs.push((b as u32, view));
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
        self.add_strided(len, target, None, accessor)
    }

    /// [`Plan::add`] with a `byteStride`.
    fn add_strided(
        &mut self,
        len: u64,
        target: json::buffer::Target,
        stride: Option<usize>,
        accessor: json::Accessor,
    ) -> Index<json::Accessor> {
        let view = self.views.len() as u32;
        self.views.push(json::buffer::View {
            buffer: Index::new(0),
            byte_length: USize64(len),
            byte_offset: Some(USize64(self.bin_len)),
            byte_stride: stride.map(json::buffer::Stride),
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

    #[allow(clippy::too_many_arguments)]
    fn add_mesh(
        &mut self,
        entry: &'a MeshEntry,
        meta: GeometryMeta,
        prims: Vec<Primitive>,
        name: Option<String>,
        material_count: usize,
        extras: Vec<Attribute>,
        origin: Option<MeshEntry>,
        target_bounds: Vec<Option<Bounds>>,
        quant: Option<Quant>,
    ) -> MeshPlan<'a> {
        use json::accessor::{ComponentType, Type};
        use json::buffer::Target;
        use json::mesh::Semantic;
        let v = meta.vertex_count;
        let first_view = self.views.len();
        let mut attributes = BTreeMap::new();
        let pos = match &quant {
            None => self.add(
                v * 12,
                Target::ArrayBuffer,
                accessor(
                    v,
                    ComponentType::F32,
                    Type::Vec3,
                    Some((meta.bounds_min, meta.bounds_max)),
                ),
            ),
            Some(q) => self.add_strided(
                v * 8,
                Target::ArrayBuffer,
                Some(8),
                accessor(
                    v,
                    ComponentType::U16,
                    Type::Vec3,
                    Some(([0.0; 3], q.max_q.map(f32::from))),
                ),
            ),
        };
        attributes.insert(Valid(Semantic::Positions), pos);
        if meta.has_normals {
            let a = match quant {
                None => self.add(
                    v * 12,
                    Target::ArrayBuffer,
                    accessor(v, ComponentType::F32, Type::Vec3, None),
                ),
                Some(_) => {
                    let mut acc = accessor(v, ComponentType::I8, Type::Vec3, None);
                    acc.normalized = true;
                    self.add_strided(v * 4, Target::ArrayBuffer, Some(4), acc)
                }
            };
            attributes.insert(Valid(Semantic::Normals), a);
        }
        if meta.has_uvs {
            let a = match quant {
                Some(q) if q.uvs => {
                    let mut acc = accessor(v, ComponentType::U16, Type::Vec2, None);
                    acc.normalized = true;
                    self.add(v * 4, Target::ArrayBuffer, acc)
                }
                _ => self.add(
                    v * 8,
                    Target::ArrayBuffer,
                    accessor(v, ComponentType::F32, Type::Vec2, None),
                ),
            };
            attributes.insert(Valid(Semantic::TexCoords(0)), a);
        }
        let mut extra_json: (BTreeMap<String, u32>, Vec<BTreeMap<String, u32>>) = Default::default();
        for (a, bounds) in extras.iter().zip(&target_bounds) {
            let padded = a.elem_size().next_multiple_of(4);
            let mut acc = accessor(v, component_type(a.component), vec_type(a.components), *bounds);
            acc.normalized = a.normalized;
            let stride = (padded != a.elem_size()).then_some(padded);
            let i = self
                .add_strided(v * padded as u64, Target::ArrayBuffer, stride, acc)
                .value() as u32;
            match a.target {
                None => {
                    extra_json.0.insert(semantic(&a.name), i);
                }
                Some(t) => {
                    let t = t as usize;
                    if extra_json.1.len() <= t {
                        extra_json.1.resize(t + 1, BTreeMap::new());
                    }
                    extra_json.1[t].insert(semantic(&a.name), i);
                }
            }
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
            extras,
            origin,
            extra_json,
            quant,
            views: first_view..self.views.len(),
            meshopt: None,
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
        let mut nodes: Vec<json::Node> = scene.nodes.iter().map(|n| node(n, &self.mesh_map)).collect();
        // A quantized mesh is placed by a child of each node that instanced it, whose translation and scale
        // dequantize it (the node keeps its transform, children, camera, light and what was kept of it).
        let quantized = self.meshes.iter().any(|m| m.quant.is_some());
        for i in 0..nodes.len() {
            let Some(q) = nodes[i]
                .mesh
                .and_then(|m| self.meshes.get(m.value()).and_then(|m| m.quant))
            else {
                continue;
            };
            let child = json::Node {
                mesh: nodes[i].mesh.take(),
                translation: Some(q.min),
                scale: Some([q.step; 3]),
                ..Default::default()
            };
            let c = Index::new(nodes.len() as u32);
            nodes.push(child);
            nodes[i].children.get_or_insert_with(Vec::new).push(c);
        }
        if quantized {
            used.push("KHR_mesh_quantization".to_string());
        }
        let mut buffers = if self.bin_len > 0 || self.fallback_len.is_some() {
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
        if let Some(len) = self.fallback_len {
            // The fallback of the compressed views: declared, never written (the extension is required).
            buffers.push(json::Buffer {
                byte_length: USize64(len),
                name: None,
                uri: None,
                extensions: None,
                extras: Default::default(),
            });
            used.push("EXT_meshopt_compression".to_string());
        }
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

    /// The document as JSON, with what the scene keeps without reading ([`crate::scene::GltfResidue`])
    /// spliced in: images, samplers and textures, whole materials, skins and animations with their
    /// accessors (renumbered after the meshes'), and extras and extensions on every object.
    fn splice(&self, scene: &Scene, root: json::Root, out: &Path) -> Result<Value> {
        use serde_json::Map;
        // Through text, so that f32 values keep their shortest form (to_value would widen them to f64).
        let text = serde_json::to_vec(&root).map_err(|e| Error::io(out, std::io::Error::other(e)))?;
        let mut doc: Value = serde_json::from_slice(&text).map_err(|e| Error::io(out, std::io::Error::other(e)))?;
        let r = &scene.gltf;
        // The kept JSON was written by meshlight's importer; a string that does not parse is left out.
        let parse = |s: &str| serde_json::from_str::<Value>(s).ok();
        let view_of: std::collections::HashMap<u32, u32> = self.blobs.iter().copied().collect();
        let set = |doc: &mut Value, key: &str, items: Vec<Value>| {
            if !items.is_empty() {
                doc[key] = Value::Array(items);
            }
        };

        // Accessors of skins and animations, after the meshes'.
        let base = doc.get("accessors").and_then(Value::as_array).map_or(0, Vec::len) as u64;
        let mut extra_accessors = Vec::new();
        for a in &r.accessors {
            let (Some(mut j), Some(&view)) = (parse(&a.json), view_of.get(&a.blob)) else {
                continue;
            };
            j["bufferView"] = view.into();
            extra_accessors.push(j);
        }
        if !extra_accessors.is_empty() {
            let mut all = doc
                .get("accessors")
                .and_then(Value::as_array)
                .cloned()
                .unwrap_or_default();
            all.extend(extra_accessors);
            doc["accessors"] = Value::Array(all);
        }
        let renumber = |v: &mut Value, key: &str| {
            if let Some(i) = v.get(key).and_then(Value::as_u64) {
                v[key] = (base + i).into();
            }
        };
        let skins = r.skins.iter().filter_map(|s| parse(s)).map(|mut j| {
            renumber(&mut j, "inverseBindMatrices");
            j
        });
        set(&mut doc, "skins", skins.collect());
        let animations = r.animations.iter().filter_map(|s| parse(s)).map(|mut j| {
            if let Some(Value::Array(samplers)) = j.get_mut("samplers") {
                for s in samplers {
                    renumber(s, "input");
                    renumber(s, "output");
                }
            }
            j
        });
        set(&mut doc, "animations", animations.collect());

        // Images, samplers, textures, materials.
        let kept = |list: &[Option<String>], i: usize| list.get(i).and_then(|s| s.as_deref()).and_then(parse);
        let mut images = Vec::with_capacity(scene.images.len());
        for (i, im) in scene.images.iter().enumerate() {
            let mut j = Map::new();
            if let Some(n) = &im.name {
                j.insert("name".into(), n.clone().into());
            }
            match (im.blob.and_then(|b| view_of.get(&b)), &im.uri) {
                (Some(&view), _) => {
                    j.insert("bufferView".into(), view.into());
                    let mime = im.mime_type.clone().unwrap_or_else(|| "image/png".into());
                    j.insert("mimeType".into(), mime.into());
                }
                (None, Some(uri)) => {
                    j.insert("uri".into(), uri.clone().into());
                }
                (None, None) => {}
            }
            let mut j = Value::Object(j);
            merge(&mut j, kept(&r.images, i));
            images.push(j);
        }
        set(&mut doc, "images", images);
        let samplers = scene.samplers.iter().enumerate().map(|(i, sm)| {
            let mut j = Map::new();
            let mut put = |k: &str, v: Option<u32>| {
                if let Some(v) = v {
                    j.insert(k.into(), v.into());
                }
            };
            put("magFilter", sm.mag_filter);
            put("minFilter", sm.min_filter);
            put("wrapS", (sm.wrap_s != scene::REPEAT).then_some(sm.wrap_s));
            put("wrapT", (sm.wrap_t != scene::REPEAT).then_some(sm.wrap_t));
            if let Some(n) = &sm.name {
                j.insert("name".into(), n.clone().into());
            }
            let mut j = Value::Object(j);
            merge(&mut j, kept(&r.samplers, i));
            j
        });
        set(&mut doc, "samplers", samplers.collect());
        let textures = scene.textures.iter().enumerate().map(|(i, t)| {
            kept(&r.textures, i).unwrap_or_else(|| {
                let mut j = Map::new();
                if let Some(s) = t.source {
                    j.insert("source".into(), s.into());
                }
                if let Some(s) = t.sampler {
                    j.insert("sampler".into(), s.into());
                }
                if let Some(n) = &t.name {
                    j.insert("name".into(), n.clone().into());
                }
                Value::Object(j)
            })
        });
        set(&mut doc, "textures", textures.collect());
        if let Some(Value::Array(materials)) = doc.get_mut("materials") {
            for (i, m) in materials.iter_mut().enumerate() {
                if let Some(whole) = kept(&r.materials, i) {
                    *m = whole;
                } else if let Some(typed) = scene.materials.get(i) {
                    texture_refs(m, typed);
                }
            }
        }

        // Extras and extensions on nodes, meshes, cameras, lights; extra attributes on primitives.
        let each = |doc: &mut Value, key: &str, list: &[Option<String>], at: &dyn Fn(usize) -> Option<usize>| {
            if let Some(Value::Array(items)) = doc.get_mut(key) {
                for (i, k) in list.iter().enumerate() {
                    let Some(k) = k.as_deref().and_then(parse) else {
                        continue;
                    };
                    if let Some(item) = at(i).and_then(|j| items.get_mut(j)) {
                        merge(item, Some(k));
                    }
                }
            }
        };
        each(&mut doc, "nodes", &r.nodes, &|i| Some(i));
        each(&mut doc, "cameras", &r.cameras, &|i| Some(i));
        each(&mut doc, "meshes", &r.meshes, &|i| {
            self.mesh_map.get(i).copied().flatten().map(|j| j as usize)
        });
        if let Some(lights) = doc.pointer_mut("/extensions/KHR_lights_punctual") {
            each(lights, "lights", &r.lights, &|i| Some(i));
        }
        if let Some(Value::Array(meshes)) = doc.get_mut("meshes") {
            for (m, plan) in meshes.iter_mut().zip(&self.meshes) {
                let (base_attrs, targets) = &plan.extra_json;
                let Some(Value::Array(prims)) = m.get_mut("primitives") else {
                    continue;
                };
                for p in prims {
                    for (name, &a) in base_attrs {
                        p["attributes"][name] = a.into();
                    }
                    if !targets.is_empty() {
                        let t: Vec<Value> = targets
                            .iter()
                            .map(|t| Value::Object(t.iter().map(|(k, &a)| (k.clone(), a.into())).collect()))
                            .collect();
                        p["targets"] = Value::Array(t);
                    }
                }
            }
        }
        if let Some(k) = r.root.as_deref().and_then(parse) {
            merge(&mut doc, Some(k));
        }
        if let (Some(k), Some(Value::Array(scenes))) = (r.scene.as_deref().and_then(parse), doc.get_mut("scenes")) {
            if let Some(s) = scenes.first_mut() {
                merge(s, Some(k));
            }
        }
        if let Some(k) = r.asset.as_deref().and_then(parse) {
            merge(&mut doc["asset"], Some(k));
        }
        let mut used: Vec<String> = doc["extensionsUsed"]
            .as_array()
            .map(|a| a.iter().filter_map(Value::as_str).map(str::to_string).collect())
            .unwrap_or_default();
        used.extend(r.extensions_used.iter().cloned());
        if scene.materials.iter().any(has_texture_transform) {
            used.push("KHR_texture_transform".into());
        }
        used.sort();
        used.dedup();
        set(&mut doc, "extensionsUsed", used.into_iter().map(Value::from).collect());
        if self.fallback_len.is_some() {
            doc["buffers"][1]["extensions"] = serde_json::json!({"EXT_meshopt_compression": {"fallback": true}});
            for m in &self.meshes {
                let Some(c) = &m.meshopt else { continue };
                for (vi, v) in m.views.clone().zip(&c.views) {
                    doc["bufferViews"][vi]["extensions"] = serde_json::json!({"EXT_meshopt_compression": {
                        "buffer": 0,
                        "byteOffset": v.offset,
                        "byteLength": v.len,
                        "byteStride": v.stride,
                        "count": v.count,
                        "mode": if v.triangles { "TRIANGLES" } else { "ATTRIBUTES" },
                    }});
                }
            }
        }
        let mut required = r.extensions_required.clone();
        if self.meshes.iter().any(|m| m.quant.is_some()) {
            // Integer positions are not valid glTF without it.
            required.push("KHR_mesh_quantization".to_string());
        }
        if self.fallback_len.is_some() {
            // The fallback buffer has no data.
            required.push("EXT_meshopt_compression".to_string());
        }
        required.sort();
        required.dedup();
        set(
            &mut doc,
            "extensionsRequired",
            required.into_iter().map(Value::from).collect(),
        );
        Ok(doc)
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
            let start = out.n;
            match &m.meshopt {
                None => self.write_mesh(store, m, &mut out)?,
                Some(c) => {
                    for view in self.encode_mesh(store, m, c)? {
                        out.bytes(&view)?;
                        out.pad4()?;
                    }
                }
            }
            let expected: u64 = self.views_bytes_of(m);
            if out.n - start != expected {
                return Err(Error::corrupt(
                    store.dir().join(
                        m.entry
                            .geometry
                            .as_deref()
                            .map(crate::store::pack::file_of)
                            .unwrap_or_default(),
                    ),
                    format!("wrote {} bytes for the mesh, its layout has {expected}", out.n - start),
                ));
            }
            progress.inc(m.entry.file_bytes);
            n = out.n;
            f.done(i as u64 + 1, serde_json::Value::Null)?;
        }
        if !self.blobs.is_empty() {
            let data = store
                .data()?
                .ok_or_else(|| Error::corrupt(store.dir(), "the scene lists blobs but has no scene data file"))?;
            let mut out = Counting { w: f.writer(), n, path };
            for &(b, _) in &self.blobs {
                data.for_each_chunk(b, |_, c| out.bytes(c))?;
                out.pad4()?;
            }
            n = out.n;
            f.done(self.meshes.len() as u64 + 1, serde_json::Value::Null)?;
        }
        if n != self.bin_len {
            return Err(Error::corrupt(
                store.dir(),
                format!("wrote {n} bytes of geometry, the layout has {}", self.bin_len),
            ));
        }
        Ok(())
    }

    /// Write mesh `m`'s views, uncompressed and each padded to 4 bytes, in the order of the plan.
    fn write_mesh<W: Write>(&self, store: &Store, m: &MeshPlan, out: &mut Counting<W>) -> Result<()> {
        let r = store.mesh_reader(m.entry)?;
        if r.meta() != &m.meta {
            return Err(Error::corrupt(r.path(), "geometry metadata changed during the export"));
        }
        match m.quant {
            None => {
                r.for_each_position_chunk(|_, c| out.f32s(bytemuck::cast_slice(c)))?;
                if m.meta.has_normals {
                    r.for_each_normal_chunk(|_, c| out.f32s(bytemuck::cast_slice(c)))?;
                }
                if m.meta.has_uvs {
                    r.for_each_uv_chunk_as(UvOrigin::TopLeft, |_, c| out.f32s(bytemuck::cast_slice(c)))?;
                }
            }
            Some(q) => {
                let mut buf: Vec<u16> = Vec::new();
                r.for_each_position_chunk(|_, c| {
                    buf.clear();
                    buf.extend(c.iter().flat_map(|&p| q.position(p)));
                    out.u16s(&buf)
                })?;
                if m.meta.has_normals {
                    let mut bytes: Vec<u8> = Vec::new();
                    r.for_each_normal_chunk(|_, c| {
                        bytes.clear();
                        bytes.extend(c.iter().flat_map(|&n| quantize::normal(n).map(|x| x as u8)));
                        out.bytes(&bytes)
                    })?;
                }
                if m.meta.has_uvs {
                    r.for_each_uv_chunk_as(UvOrigin::TopLeft, |_, c| {
                        if !q.uvs {
                            return out.f32s(bytemuck::cast_slice(c));
                        }
                        buf.clear();
                        buf.extend(c.iter().flat_map(|&t| quantize::uv(t)));
                        out.u16s(&buf)
                    })?;
                }
            }
        }
        if !m.extras.is_empty() {
            let origin = m.origin.as_ref().map(|o| store.mesh_reader(o)).transpose()?;
            let sources = if origin.is_some() { Some(r.sources()?) } else { None };
            let from = origin.as_ref().unwrap_or(&r);
            let mut padded = Vec::new();
            for (k, a) in m.extras.iter().enumerate() {
                let size = a.elem_size();
                let pad = size.next_multiple_of(4);
                gather(from, k, sources.as_deref(), size, |bytes| {
                    if pad == size {
                        return out.bytes(bytes);
                    }
                    padded.clear();
                    for e in bytes.chunks_exact(size) {
                        padded.extend_from_slice(e);
                        padded.resize(padded.len() + pad - size, 0);
                    }
                    out.bytes(&padded)
                })?;
            }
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
        Ok(())
    }

    /// Mesh `m`'s views as `EXT_meshopt_compression` streams (one mesh in memory at a time): attributes
    /// with the vertex codec (version 0, the extension's), indices with the triangle codec.
    fn encode_mesh(&self, store: &Store, m: &MeshPlan, c: &MeshoptMesh) -> Result<Vec<Vec<u8>>> {
        let mut raw: Vec<u8> = Vec::new();
        let path = store.dir().to_path_buf();
        self.write_mesh(
            store,
            m,
            &mut Counting {
                w: &mut raw,
                n: 0,
                path: &path,
            },
        )?;
        let mut ws = meshoptimizer_rs::Workspace::default();
        let fail =
            |e: meshoptimizer_rs::Error| Error::internal(format!("meshopt encoding of '{}': {e:?}", m.meta.name));
        let mut at = 0usize;
        let mut views = Vec::with_capacity(c.views.len());
        for v in &c.views {
            let len = (v.count * v.stride) as usize;
            let bytes = raw
                .get(at..at + len)
                .ok_or_else(|| Error::internal("meshopt: a view past the mesh's bytes"))?;
            at += len.next_multiple_of(4);
            let enc = if v.triangles {
                let idx: Vec<u32> = if v.stride == 2 {
                    bytes
                        .chunks_exact(2)
                        .map(|b| u16::from_le_bytes([b[0], b[1]]) as u32)
                        .collect()
                } else {
                    bytes
                        .chunks_exact(4)
                        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                        .collect()
                };
                encode_index_buffer(&idx, IndexEncoding::DEFAULT, &mut ws).map_err(fail)?
            } else {
                let level = VertexEncoding::new(0, 2).map_err(fail)?;
                encode_vertex_buffer(bytes, v.count as usize, v.stride as usize, level, &mut ws).map_err(fail)?
            };
            views.push(enc);
        }
        Ok(views)
    }

    /// Lay the mesh views out compressed (`--compress meshopt`): encode every mesh once to learn its
    /// streams' lengths (the file's layout must be known before it is written; the stream encodes again,
    /// the codec being deterministic), move each mesh view to the fallback buffer (`buffer 1`, no data)
    /// with its compressed stream in `buffer 0`, and lay the blobs out after the streams.
    fn compress(&mut self, store: &Store) -> Result<()> {
        let mut bin = 0u64;
        let mut fallback = 0u64;
        // Elements of each view: every mesh view has the one accessor `add_strided` made over it.
        let mut count_of = vec![0u64; self.views.len()];
        for a in &self.accessors {
            if let Some(c) = a.buffer_view.and_then(|v| count_of.get_mut(v.value())) {
                *c = a.count.0;
            }
        }
        for k in 0..self.meshes.len() {
            let range = self.meshes[k].views.clone();
            let mut c = MeshoptMesh { views: Vec::new() };
            for vi in range.clone() {
                let v = &self.views[vi];
                let count = count_of[vi];
                let triangles = v.target == Some(Valid(json::buffer::Target::ElementArrayBuffer));
                let stride = match v.byte_stride {
                    Some(s) => s.0 as u64,
                    None if count > 0 => v.byte_length.0 / count,
                    None => 4,
                };
                c.views.push(MeshoptView {
                    count,
                    stride,
                    triangles,
                    len: 0,
                    offset: 0,
                });
            }
            let streams = self.encode_mesh(store, &self.meshes[k], &c)?;
            for (v, s) in c.views.iter_mut().zip(&streams) {
                v.len = s.len() as u64;
                v.offset = bin;
                bin += v.len.next_multiple_of(4);
            }
            for vi in range {
                let view = &mut self.views[vi];
                view.buffer = Index::new(1);
                view.byte_offset = Some(USize64(fallback));
                fallback += view.byte_length.0.next_multiple_of(4);
            }
            self.meshes[k].meshopt = Some(c);
        }
        for &(_, vi) in &self.blobs {
            let view = &mut self.views[vi as usize];
            view.byte_offset = Some(USize64(bin));
            bin += view.byte_length.0.next_multiple_of(4);
        }
        self.bin_len = bin;
        self.fallback_len = Some(fallback);
        Ok(())
    }

    /// Steps of the streamed file: a mesh each, and the scene data as one.
    fn units(&self) -> u64 {
        self.meshes.len() as u64 + u64::from(!self.blobs.is_empty())
    }

    /// Bytes (with padding) the views of mesh `m` take.
    fn views_bytes_of(&self, m: &MeshPlan) -> u64 {
        if let Some(c) = &m.meshopt {
            return c.views.iter().map(|v| v.len.next_multiple_of(4)).sum();
        }
        let v = m.meta.vertex_count;
        let (pos, nrm, uv) = match m.quant {
            None => (12, 12, 8),
            Some(q) => (8, 4, if q.uvs { 4 } else { 8 }),
        };
        let attrs = v * pos + if m.meta.has_normals { v * nrm } else { 0 } + if m.meta.has_uvs { v * uv } else { 0 };
        let attrs = attrs
            + m.extras
                .iter()
                .map(|a| v * a.elem_size().next_multiple_of(4) as u64)
                .sum::<u64>();
        let size = if m.u16_indices { 2 } else { 4 };
        attrs
            + m.prims
                .iter()
                .map(|p| (p.triangle_count * 3 * size).next_multiple_of(4))
                .sum::<u64>()
    }
}

/// The glTF attribute name of an extra attribute: a glTF semantic, or an application-specific one (with
/// its leading underscore), as it is; any other name (a PLY property's) as an application-specific one,
/// `_` and the name in upper case (`quality` -> `_QUALITY`).
fn semantic(name: &str) -> String {
    let numbered = |prefix: &str| {
        name.strip_prefix(prefix)
            .is_some_and(|n| !n.is_empty() && n.bytes().all(|c| c.is_ascii_digit()))
    };
    let known = ["POSITION", "NORMAL", "TANGENT"].contains(&name)
        || ["TEXCOORD_", "COLOR_", "JOINTS_", "WEIGHTS_"]
            .iter()
            .any(|p| numbered(p));
    if known || name.starts_with('_') {
        return name.to_string();
    }
    let body: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_uppercase()
            } else {
                '_'
            }
        })
        .collect();
    format!("_{body}")
}

/// Exact component-wise minimum and maximum of a VEC3 accessor.
type Bounds = ([f32; 3], [f32; 3]);

/// Exact bounds of every morph target POSITION among `extras` (the glTF spec requires them), as the
/// geometry `entry` keeps them; none for the other attributes.
fn target_position_bounds(
    store: &Store,
    entry: &MeshEntry,
    origin: Option<&MeshEntry>,
    extras: &[Attribute],
) -> Result<Vec<Option<Bounds>>> {
    let wanted = |a: &Attribute| {
        a.target.is_some() && a.name == "POSITION" && a.component == Component::F32 && a.components == 3
    };
    if !extras.iter().any(wanted) {
        return Ok(vec![None; extras.len()]);
    }
    let r = store.mesh_reader(entry)?;
    let o = origin.map(|o| store.mesh_reader(o)).transpose()?;
    let sources = if o.is_some() { Some(r.sources()?) } else { None };
    let from = o.as_ref().unwrap_or(&r);
    let mut out = Vec::with_capacity(extras.len());
    for (k, a) in extras.iter().enumerate() {
        if !wanted(a) {
            out.push(None);
            continue;
        }
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        gather(from, k, sources.as_deref(), 12, |bytes| {
            for e in bytes.chunks_exact(12) {
                for c in 0..3 {
                    let x = f32::from_le_bytes([e[4 * c], e[4 * c + 1], e[4 * c + 2], e[4 * c + 3]]);
                    lo[c] = lo[c].min(x);
                    hi[c] = hi[c].max(x);
                }
            }
            Ok(())
        })?;
        out.push(lo[0].is_finite().then_some((lo, hi)));
    }
    Ok(out)
}

fn component_type(c: Component) -> json::accessor::ComponentType {
    use json::accessor::ComponentType as T;
    match c {
        Component::I8 => T::I8,
        Component::U8 => T::U8,
        Component::I16 => T::I16,
        Component::U16 => T::U16,
        Component::U32 => T::U32,
        Component::F32 => T::F32,
    }
}

fn vec_type(components: u8) -> json::accessor::Type {
    use json::accessor::Type;
    match components {
        1 => Type::Scalar,
        2 => Type::Vec2,
        3 => Type::Vec3,
        _ => Type::Vec4,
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

/// Merge the kept keys `kept` (a JSON object) into `obj`: `extensions` key by key, the rest replacing.
fn merge(obj: &mut Value, kept: Option<Value>) {
    let (Some(Value::Object(kept)), Value::Object(o)) = (kept, obj) else {
        return;
    };
    for (k, v) in kept {
        match (k.as_str(), v, o.get_mut("extensions")) {
            ("extensions", Value::Object(ext), Some(Value::Object(have))) => have.extend(ext),
            (_, v, _) => {
                o.insert(k, v);
            }
        }
    }
}

fn has_texture_transform(m: &scene::Material) -> bool {
    [
        &m.base_color_texture,
        &m.metallic_roughness_texture,
        &m.normal_texture,
        &m.occlusion_texture,
        &m.emissive_texture,
    ]
    .into_iter()
    .flatten()
    .any(|t| t.transform.is_some())
}

/// Write a typed material's texture references into its JSON `m` (a material that came with JSON of its
/// own is written as that JSON instead).
fn texture_refs(m: &mut Value, typed: &scene::Material) {
    let info = |t: &scene::TextureRef, scale_key: Option<&str>| {
        let mut j = serde_json::Map::new();
        j.insert("index".into(), t.texture.into());
        if t.tex_coord != 0 {
            j.insert("texCoord".into(), t.tex_coord.into());
        }
        if let Some(k) = scale_key.filter(|_| t.scale != 1.0) {
            j.insert(k.into(), t.scale.into());
        }
        if let Some(x) = &t.transform {
            let mut e = serde_json::json!({
                "offset": x.offset, "rotation": x.rotation, "scale": x.scale,
            });
            if let Some(c) = x.tex_coord {
                e["texCoord"] = c.into();
            }
            j.insert("extensions".into(), serde_json::json!({ "KHR_texture_transform": e }));
        }
        Value::Object(j)
    };
    if let Some(t) = &typed.base_color_texture {
        m["pbrMetallicRoughness"]["baseColorTexture"] = info(t, None);
    }
    if let Some(t) = &typed.metallic_roughness_texture {
        m["pbrMetallicRoughness"]["metallicRoughnessTexture"] = info(t, None);
    }
    if let Some(t) = &typed.normal_texture {
        m["normalTexture"] = info(t, Some("scale"));
    }
    if let Some(t) = &typed.occlusion_texture {
        m["occlusionTexture"] = info(t, Some("strength"));
    }
    if let Some(t) = &typed.emissive_texture {
        m["emissiveTexture"] = info(t, None);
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
