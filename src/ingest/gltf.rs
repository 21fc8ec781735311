//! glTF 2.0 importer: `.gltf` (JSON with external or base64 `data:` buffers) and `.glb` (binary container).
//!
//! Follows the Khronos glTF 2.0 specification (<https://registry.khronos.org/glTF/specs/2.0/glTF-2.0.html>)
//! and the ratified extensions KHR_lights_punctual, KHR_materials_transmission, KHR_materials_ior and
//! KHR_materials_emissive_strength, KHR_mesh_quantization (integer positions, normals and texture
//! coordinates; read as the values the file stores, with the node transforms that dequantize them) and
//! EXT_meshopt_compression (`meshopt`) and KHR_draco_mesh_compression (`draco`). Any other extension
//! the file lists in `extensionsRequired` is an unsupported-feature error naming it.
//!
//! The JSON is parsed with the `gltf` crate's serde types, but not validated by it: every index and byte
//! range is checked here, where a bad one gives a message that says what points where. Geometry is
//! streamed: accessors are decoded in pieces straight from the memory-mapped file (`accessor`) into the
//! store's [`MeshWriter`], and pages already read are released, so a GLB of many GiB imports in bounded
//! memory.
//!
//! Mapping to the scene model: each glTF mesh is one scene mesh and its triangle primitives are the mesh's
//! primitives. Primitives that share their POSITION/NORMAL/TEXCOORD_0 accessors share one vertex range,
//! written once; others append their own. Strips and fans are triangulated as the spec's section 3.7.2.1
//! ("Topology Types") defines; point and line primitives are skipped and counted.
//!
//! Everything else passes through (`residue`): every other vertex attribute (`COLOR_n`, `TEXCOORD_n`,
//! `TANGENT`, `JOINTS_n`, `WEIGHTS_n`, custom `_NAME`) and every morph target's attributes are kept raw as
//! the geometry's extra attributes; images (GLB views, data URIs, files beside the asset) go byte for byte
//! into the store's scene data file, as do the accessors skins and animations read; textures, samplers and
//! the materials' texture references are typed; and extras, unknown extensions, skins and animations are
//! kept as JSON.

mod accessor;
mod census;
mod draco;
mod meshopt;
mod residue;
mod source;
#[cfg(test)]
pub(crate) mod tests;
#[cfg(test)]
pub(crate) mod testutil;

use std::collections::HashMap;
use std::path::Path;

use gltf::json;
use json::mesh::{Mode, Semantic};
use json::validation::Checked;
use serde_json::Value;

use self::accessor::{Accessor, PIECE};
use self::census::Census;
use self::residue::{ImageSource, Residue};
use self::source::{Input, Source};
use super::{zero_area, Sink};
use crate::error::{Error, Result};
use crate::scene::{AlphaMode, Camera, Light, LightKind, Material, Node, Projection, Transform};
use crate::scene::{DataAccessor, Image};
use crate::store::{Attribute, MeshWriter};

/// The extensions meshlight reads, and so accepts in `extensionsRequired`.
pub const SUPPORTED_EXTENSIONS: &[&str] = &[
    "KHR_lights_punctual",
    "KHR_materials_transmission",
    "KHR_materials_ior",
    "KHR_materials_emissive_strength",
    "KHR_mesh_quantization",
    "EXT_meshopt_compression",
    "KHR_draco_mesh_compression",
];

/// Import `path` (`.gltf` or `.glb`) into `sink`.
pub fn import(path: &Path, sink: &mut Sink) -> Result<()> {
    let source = Source::open(path)?;
    // What parsing builds is priced before it is built (an invalid document is left to the parse).
    if let Some(c) = Census::of(source.json()) {
        sink.charge(c.bytes(), |src| format!("{src}: the scene graph ({})", c.describe()))?;
    }
    let root: json::Root = serde_json::from_slice(source.json()).map_err(|e| {
        if source.is_glb() {
            Error::parse(path, None, format!("JSON chunk is not valid glTF: {e}"))
        } else {
            Error::parse_line(path, e.line() as u64, format!("not valid glTF JSON: {e}"))
        }
    })?;
    check_version(path, &root)?;
    check_extensions(path, &root)?;
    // What the typed document does not carry (the compression extensions' objects, every attribute,
    // textures, extras, skins, animations): the JSON is read once more, as a plain value, priced as the
    // typed one.
    if let Some(c) = Census::of(source.json()) {
        sink.charge(c.bytes(), |src| {
            format!("{src}: the scene graph as JSON ({})", c.describe())
        })?;
    }
    let uses = |ext: &str| root.extensions_used.iter().any(|e| e == ext);
    let raw: Value =
        serde_json::from_slice(source.json()).map_err(|e| Error::parse(path, None, format!("JSON: {e}")))?;
    let residue = residue::read(path, &raw)?;
    // EXT_meshopt_compression: its views are decoded into memory when the input opens, priced first.
    let meshopt = if uses(meshopt::EXT) {
        meshopt::Plan::of(path, &raw)?
    } else {
        None
    };
    if let Some(m) = &meshopt {
        sink.charge(m.decoded_bytes(), |src| {
            format!("{src}: its {} compressed buffer views, decoded", meshopt::EXT)
        })?;
    }
    // KHR_draco_mesh_compression: its primitives are decoded when the input opens, priced first from the
    // counts their accessors declare (the decode is checked against them).
    let draco_prims = if uses(draco::EXT) {
        draco::plan(path, &raw)?
    } else {
        Vec::new()
    };
    if !draco_prims.is_empty() {
        let count = |a: Option<usize>| a.and_then(|a| root.accessors.get(a)).map_or(0, |a| a.count.0);
        let bytes: u64 = draco_prims
            .iter()
            .filter_map(|c| root.meshes.get(c.mesh)?.primitives.get(c.primitive))
            .map(|p| {
                let attr = |s: Semantic| count(p.attributes.get(&Checked::Valid(s)).map(|a| a.value()));
                attr(Semantic::Positions) * 12
                    + attr(Semantic::Normals) * 12
                    + attr(Semantic::TexCoords(0)) * 8
                    + count(p.indices.map(|i| i.value())) * 4
            })
            .sum();
        sink.charge(bytes, |src| format!("{src}: its {} primitives, decoded", draco::EXT))?;
    }
    let mut input = Input::new(
        source,
        &root,
        sink.memory_limit(),
        sink.allow_outside_paths(),
        meshopt.as_ref(),
    )?;
    input.decode_draco(&root, &draco_prims, sink.memory_limit())?;
    sink.charge(input.owned_bytes(), |src| format!("{src}: the buffers in data URIs"))?;
    // The bar starts at the asset file's length; external buffers are read too.
    sink.set_progress_total(input.progress_total());
    let mut imp = Importer {
        path,
        root: &root,
        doc: &raw,
        input: &input,
        notes: Notes::default(),
        p3: Vec::with_capacity(PIECE),
        p2: Vec::with_capacity(PIECE),
        idx: Vec::with_capacity(PIECE),
        tris: Vec::with_capacity(PIECE),
        raw: Vec::new(),
    };
    imp.scene(sink, residue)?;
    for (i, mesh) in root.meshes.iter().enumerate() {
        imp.mesh(sink, i, mesh)?;
    }
    sink.progress(input.progress_total().max(input.bytes_read()));
    imp.notes.report(sink);
    Ok(())
}

fn check_version(path: &Path, root: &json::Root) -> Result<()> {
    let major = |v: &str| v.split('.').next().and_then(|m| m.trim().parse::<u32>().ok());
    let version = &root.asset.version;
    if major(version) != Some(2) {
        return Err(Error::unsupported(
            path,
            format!("glTF version '{version}' (meshlight reads glTF 2.x)"),
        ));
    }
    if let Some(min) = &root.asset.min_version {
        let minor = min.split('.').nth(1).and_then(|m| m.trim().parse::<u32>().ok());
        if major(min) != Some(2) || minor.is_none_or(|m| m > 0) {
            return Err(Error::unsupported(
                path,
                format!("the file needs glTF {min} (meshlight reads glTF 2.0)"),
            ));
        }
    }
    Ok(())
}

fn check_extensions(path: &Path, root: &json::Root) -> Result<()> {
    let missing: Vec<&str> = root
        .extensions_required
        .iter()
        .map(String::as_str)
        .filter(|e| !SUPPORTED_EXTENSIONS.contains(e))
        .collect();
    if missing.is_empty() {
        return Ok(());
    }
    Err(Error::unsupported(
        path,
        format!(
            "required extension{} {} (meshlight supports {})",
            if missing.len() > 1 { "s" } else { "" },
            missing.join(", "),
            SUPPORTED_EXTENSIONS.join(", ")
        ),
    ))
}

/// Things to warn about once, at the end, with counts.
#[derive(Default)]
struct Notes {
    points: u64,
    lines: u64,
    no_position: u64,
    matrix_and_trs: u64,
    /// Attributes not kept, with why (one line each, the first few).
    dropped_attributes: Vec<String>,
    dropped_attribute_count: u64,
    /// Images whose bytes were not read, with why.
    unread_images: Vec<String>,
    mixed_attributes: u64,
    first_mixed: Option<String>,
}

impl Notes {
    fn report(self, sink: &mut Sink) {
        if self.points + self.lines > 0 {
            sink.warn(format!(
                "skipped {} point and {} line primitive(s): meshlight keeps triangle geometry only",
                self.points, self.lines
            ));
        }
        if self.no_position > 0 {
            sink.warn(format!("skipped {} primitive(s) without POSITION", self.no_position));
        }
        if let Some(first) = self.first_mixed {
            sink.warn(format!(
                "{} mesh(es) (first: '{first}') mix primitives with and without normals or texture coordinates; \
                 the missing ones were filled with +Z normals and (0, 0) texture coordinates",
                self.mixed_attributes
            ));
        }
        if self.dropped_attribute_count > 0 {
            sink.warn(format!(
                "{} vertex attribute(s) were not kept: {}{}",
                self.dropped_attribute_count,
                self.dropped_attributes.join("; "),
                if self.dropped_attribute_count as usize > self.dropped_attributes.len() {
                    "; ..."
                } else {
                    ""
                }
            ));
        }
        for why in self.unread_images {
            sink.warn(why);
        }
        if self.matrix_and_trs > 0 {
            sink.warn(format!(
                "{} node(s) have both a matrix and translation/rotation/scale; the matrix is used",
                self.matrix_and_trs
            ));
        }
    }
}

/// Check an index read from the file against the length of what it indexes.
fn index(path: &Path, i: usize, len: usize, what: &str, from: impl FnOnce() -> String) -> Result<u32> {
    if i < len {
        Ok(i as u32)
    } else {
        Err(Error::parse(
            path,
            None,
            format!("{} refers to {what} {i}, but the file has {len}", from()),
        ))
    }
}

/// How a triangle primitive's indices form triangles.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Topology {
    List,
    Strip,
    Fan,
}

/// Accessor indices that decide whether two primitives share their vertices: POSITION, NORMAL,
/// TEXCOORD_0, and the extra attributes (sorted by name and target).
type VertexKey = (usize, Option<usize>, Option<usize>, Vec<usize>);

/// An extra attribute of a primitive: name, morph target, accessor.
type ExtraKey = (String, Option<u32>);

/// A triangle primitive with its accessors opened (all byte ranges checked).
struct Prim<'a> {
    index: usize,
    material: Option<u32>,
    topology: Topology,
    key: VertexKey,
    position: Accessor<'a>,
    normal: Option<Accessor<'a>>,
    uv: Option<Accessor<'a>>,
    indices: Option<Accessor<'a>>,
    /// Extra attributes kept raw, with their store format.
    extras: Vec<(ExtraKey, Attribute, Accessor<'a>)>,
}

struct Importer<'a> {
    path: &'a Path,
    root: &'a json::Root,
    /// The same JSON as a plain value.
    doc: &'a Value,
    input: &'a Input,
    notes: Notes,
    // Reused piece buffers, so streaming allocates nothing per piece.
    p3: Vec<[f32; 3]>,
    p2: Vec<[f32; 2]>,
    idx: Vec<u32>,
    tris: Vec<[u32; 3]>,
    raw: Vec<u8>,
}

impl<'a> Importer<'a> {
    /// Materials, textures, images, cameras, lights, nodes and roots, and what is kept of the rest.
    fn scene(&mut self, sink: &mut Sink, residue: Residue) -> Result<()> {
        let path = self.path;
        let root = self.root;
        let mut materials = root
            .materials
            .iter()
            .enumerate()
            .map(|(i, m)| material(path, i, m))
            .collect::<Result<Vec<_>>>()?;
        for (m, [base, mr, normal, occlusion, emissive]) in materials.iter_mut().zip(residue.material_textures) {
            m.base_color_texture = base;
            m.metallic_roughness_texture = mr;
            m.normal_texture = normal;
            m.occlusion_texture = occlusion;
            m.emissive_texture = emissive;
        }
        let images = self.images(sink, residue.images)?;
        let mut gltf = residue.gltf;
        gltf.accessors = self.kept_accessors(sink, &residue.kept_accessors)?;
        let cameras = root
            .cameras
            .iter()
            .enumerate()
            .map(|(i, c)| camera(path, i, c))
            .collect::<Result<Vec<_>>>()?;
        let json_lights = root
            .extensions
            .as_ref()
            .and_then(|e| e.khr_lights_punctual.as_ref())
            .map_or(&[][..], |l| &l.lights[..]);
        let lights = json_lights
            .iter()
            .enumerate()
            .map(|(i, l)| light(path, i, l))
            .collect::<Result<Vec<_>>>()?;
        let mut nodes = Vec::with_capacity(root.nodes.len());
        for (i, n) in root.nodes.iter().enumerate() {
            nodes.push(self.node(i, n, lights.len())?);
        }
        let roots = roots(path, root, &nodes)?;
        let scene = sink.scene_mut();
        scene.materials = materials;
        scene.textures = residue.textures;
        scene.samplers = residue.samplers;
        scene.images = images;
        scene.gltf = gltf;
        scene.cameras = cameras;
        scene.lights = lights;
        scene.nodes = nodes;
        scene.roots = roots;
        // The node hierarchy must be a forest with finite transforms before anything is placed by it.
        scene
            .for_each_world(|_, _| {})
            .map_err(|m| Error::parse(path, None, format!("scene graph: {m}")))?;
        Ok(())
    }

    /// Copy every image's bytes into the scene data file: a GLB or buffer view, a data URI, or a file
    /// beside the asset (resolved as buffers are). An image that cannot be read is a warning, and is kept
    /// without bytes.
    fn images(
        &mut self,
        sink: &mut Sink,
        sources: Vec<(Option<String>, Option<String>, ImageSource)>,
    ) -> Result<Vec<Image>> {
        let (path, root, input) = (self.path, self.root, self.input);
        let dir = crate::ingest::input::scene_dir(path);
        let mut out = Vec::with_capacity(sources.len());
        for (i, (name, mime, src)) in sources.into_iter().enumerate() {
            let what = format!("image {i}");
            let mut head = Vec::new();
            let mut unread = None;
            let blob = match src {
                ImageSource::None => None,
                ImageSource::View(v) => {
                    let (bytes, buffer, offset, _) = accessor::view(path, root, input, v, &what)?;
                    head.extend_from_slice(&bytes[..bytes.len().min(16)]);
                    let data = sink.data()?;
                    let b = data.begin()?;
                    for piece in bytes.chunks(crate::store::CHUNK_ELEMENTS) {
                        data.push(piece)?;
                    }
                    input.release(buffer, offset..offset + bytes.len());
                    Some(b)
                }
                ImageSource::Uri(uri) if uri.starts_with("data:") => {
                    let bytes = source::decode_data_uri(path, &what, &uri, sink.memory_limit())?;
                    head.extend_from_slice(&bytes[..bytes.len().min(16)]);
                    Some(sink.data()?.blob(&bytes)?)
                }
                ImageSource::Uri(uri) => {
                    let opened = crate::ingest::resolve_uri(&dir, &uri, sink.allow_outside_paths())
                        .map_err(|e| e.to_string())
                        .and_then(|file| crate::ingest::input::map_regular(&file).map_err(|e| e.to_string()));
                    match opened {
                        Err(e) => {
                            self.notes.unread_images.push(format!(
                                "{}: {what}: {e}; its URI is written back as it is",
                                path.display()
                            ));
                            unread = Some(uri);
                            None
                        }
                        Ok(map) => {
                            head.extend_from_slice(&map[..map.len().min(16)]);
                            let data = sink.data()?;
                            let b = data.begin()?;
                            for (k, piece) in map.chunks(crate::store::CHUNK_ELEMENTS).enumerate() {
                                data.push(piece)?;
                                let at = k * crate::store::CHUNK_ELEMENTS;
                                crate::util::mmap::release(&map, at, at + piece.len());
                            }
                            Some(b)
                        }
                    }
                }
            };
            let mime_type = mime.or_else(|| crate::ingest::input::sniff_mime(&head).map(str::to_string));
            out.push(Image {
                name,
                mime_type,
                blob,
                uri: unread,
            });
        }
        Ok(out)
    }

    /// Copy the accessors skins and animations read into the scene data file (tightly packed, sparse
    /// substitutions applied), with their JSON.
    fn kept_accessors(&mut self, sink: &mut Sink, kept: &[usize]) -> Result<Vec<DataAccessor>> {
        let (path, root, input) = (self.path, self.root, self.input);
        let mut out = Vec::with_capacity(kept.len());
        let mut raw = Vec::new();
        for &a in kept {
            let acc = Accessor::open(path, root, input, a, "a skin or animation", accessor::ANY, "")?;
            let data = sink.data()?;
            let blob = data.begin()?;
            let mut cur = acc.cursor();
            while cur.next_raw(input, &mut raw)? > 0 {
                data.push(&raw)?;
            }
            let j = &self.doc["accessors"][a];
            let mut kept = serde_json::Map::new();
            for k in ["type", "componentType", "count", "normalized", "min", "max", "name"] {
                if let Some(v) = j.get(k) {
                    kept.insert(k.to_string(), v.clone());
                }
            }
            out.push(DataAccessor {
                json: Value::Object(kept).to_string(),
                blob,
            });
        }
        Ok(out)
    }

    fn node(&mut self, i: usize, n: &json::Node, light_count: usize) -> Result<Node> {
        let path = self.path;
        let root = self.root;
        let from = || format!("node {i}");
        let has_trs = n.translation.is_some() || n.rotation.is_some() || n.scale.is_some();
        let transform = match n.matrix {
            Some(m) => {
                if has_trs {
                    self.notes.matrix_and_trs += 1;
                }
                Transform::Matrix(m)
            }
            None if has_trs => Transform::Trs {
                translation: n.translation.unwrap_or([0.0; 3]),
                rotation: n.rotation.map_or([0.0, 0.0, 0.0, 1.0], |q| q.0),
                scale: n.scale.unwrap_or([1.0; 3]),
            },
            None => Transform::IDENTITY,
        };
        let light = n
            .extensions
            .as_ref()
            .and_then(|e| e.khr_lights_punctual.as_ref())
            .map(|l| index(path, l.light.value(), light_count, "light", from))
            .transpose()?;
        Ok(Node {
            name: n.name.clone(),
            transform,
            mesh: n
                .mesh
                .map(|m| index(path, m.value(), root.meshes.len(), "mesh", from))
                .transpose()?,
            camera: n
                .camera
                .map(|c| index(path, c.value(), root.cameras.len(), "camera", from))
                .transpose()?,
            light,
            children: n
                .children
                .iter()
                .flatten()
                .map(|c| index(path, c.value(), root.nodes.len(), "child node", from))
                .collect::<Result<Vec<_>>>()?,
        })
    }

    /// Import mesh `mi`: its primitives are opened and checked first (a bad accessor aborts the import),
    /// then streamed; a data error (NaN, index out of range) fails only this mesh.
    fn mesh(&mut self, sink: &mut Sink, mi: usize, mesh: &json::Mesh) -> Result<()> {
        let name = mesh.name.clone().unwrap_or_else(|| format!("mesh{mi}"));
        let prims = self.primitives(sink, mi, mesh, &name)?;
        let (idx, mut w) = sink.begin_mesh(&name)?;
        let outcome = self.fill(sink, &name, &prims, &mut w);
        sink.end_mesh(idx, w, outcome)
    }

    fn primitives(&mut self, sink: &mut Sink, mi: usize, mesh: &json::Mesh, name: &str) -> Result<Vec<Prim<'a>>> {
        let (path, root, input) = (self.path, self.root, self.input);
        // KHR_mesh_quantization: integer positions, normals and texture coordinates (the node's
        // transform, or a texture transform, dequantizes them; both are kept as the file has them).
        let quantized = root.extensions_used.iter().any(|e| e == "KHR_mesh_quantization");
        let mut out = Vec::with_capacity(mesh.primitives.len());
        for (j, p) in mesh.primitives.iter().enumerate() {
            let what = |attr: &str| format!("{attr} of mesh {mi} '{name}' primitive {j}");
            let topology = match p.mode {
                Checked::Valid(Mode::Triangles) => Topology::List,
                Checked::Valid(Mode::TriangleStrip) => Topology::Strip,
                Checked::Valid(Mode::TriangleFan) => Topology::Fan,
                Checked::Valid(Mode::Points) => {
                    sink.skip_points(1);
                    self.notes.points += 1;
                    continue;
                }
                Checked::Valid(Mode::Lines | Mode::LineLoop | Mode::LineStrip) => {
                    sink.skip_lines(1);
                    self.notes.lines += 1;
                    continue;
                }
                Checked::Invalid => {
                    return Err(Error::parse(path, None, format!("{}: unknown mode", what("mode"))));
                }
            };
            let attr = |s: Semantic| p.attributes.get(&Checked::Valid(s)).map(|a| a.value());
            let Some(pos) = attr(Semantic::Positions) else {
                self.notes.no_position += 1;
                continue;
            };
            let count_of = |a: usize| root.accessors.get(a).map_or(0, |a| a.count.0);
            let (n, uv) = (attr(Semantic::Normals), attr(Semantic::TexCoords(0)));
            let open = |a: usize, label: &str, layouts, expect| {
                Accessor::open(path, root, input, a, &what(label), layouts, expect)
            };
            let (pos_layouts, pos_expect, n_layouts, n_expect, uv_layouts, uv_expect) = if quantized {
                (
                    accessor::POSITION_QUANTIZED,
                    "VEC3 FLOAT, BYTE, UNSIGNED_BYTE, SHORT or UNSIGNED_SHORT",
                    accessor::NORMAL_QUANTIZED,
                    "VEC3 FLOAT or normalized BYTE/SHORT",
                    accessor::UV_QUANTIZED,
                    "VEC2 FLOAT, BYTE, UNSIGNED_BYTE, SHORT or UNSIGNED_SHORT",
                )
            } else {
                (
                    accessor::VEC3_F32,
                    "VEC3 FLOAT (integer positions need KHR_mesh_quantization)",
                    accessor::VEC3_F32,
                    "VEC3 FLOAT",
                    accessor::UV,
                    "VEC2 FLOAT or normalized UNSIGNED_BYTE/UNSIGNED_SHORT",
                )
            };
            // KHR_draco_mesh_compression: the arrays were decoded when the input opened; the accessors only
            // declare their counts, which must match.
            let (position, normal, uvs, indices) = match input.draco(mi, j) {
                Some(d) => {
                    let declared = root.accessors.get(pos).map_or(0, |a| a.count.0);
                    if declared != d.positions.1 as u64 {
                        return Err(Error::parse(
                            path,
                            None,
                            format!(
                                "{}: the Draco stream decodes to {} points, the accessor declares {declared}",
                                what("POSITION"),
                                d.positions.1
                            ),
                        ));
                    }
                    let dec = |label: &str, b, comp, k| Accessor::decoded(path, input, what(label), b, comp, k);
                    (
                        dec("POSITION", d.positions, accessor::Comp::F32, 3),
                        n.and(d.normals).map(|b| dec("NORMAL", b, accessor::Comp::F32, 3)),
                        uv.and(d.uvs).map(|b| dec("TEXCOORD_0", b, accessor::Comp::F32, 2)),
                        Some(dec("indices", d.indices, accessor::Comp::U32, 1)),
                    )
                }
                None => (
                    open(pos, "POSITION", pos_layouts, pos_expect)?,
                    n.map(|a| open(a, "NORMAL", n_layouts, n_expect)).transpose()?,
                    uv.map(|a| open(a, "TEXCOORD_0", uv_layouts, uv_expect)).transpose()?,
                    p.indices
                        .map(|a| {
                            open(
                                a.value(),
                                "indices",
                                accessor::INDEX,
                                "SCALAR UNSIGNED_BYTE, UNSIGNED_SHORT or UNSIGNED_INT",
                            )
                        })
                        .transpose()?,
                ),
            };
            let extras = self.extra_attributes(mi, j, name, count_of(pos), input.draco(mi, j).is_some())?;
            let key_extras: Vec<usize> = extras.iter().map(|(_, a)| *a).collect();
            let extras = extras
                .into_iter()
                .map(|(k, a)| {
                    let label = match k.1 {
                        Some(t) => format!("target {t} {}", k.0),
                        None => k.0.clone(),
                    };
                    let acc = Accessor::open(path, root, input, a, &what(&label), accessor::ANY, "")?;
                    let (comp, normalized, elem) = acc.format();
                    let components = (elem / comp.size()) as u8;
                    let attr = Attribute {
                        name: k.0.clone(),
                        target: k.1,
                        component: comp,
                        components,
                        normalized,
                    };
                    Ok((k, attr, acc))
                })
                .collect::<Result<Vec<_>>>()?;
            out.push(Prim {
                index: j,
                extras,
                material: p
                    .material
                    .map(|m| index(path, m.value(), root.materials.len(), "material", || what("material")))
                    .transpose()?,
                topology,
                key: (pos, n, uv, key_extras),
                position,
                normal,
                uv: uvs,
                indices,
            });
        }
        Ok(out)
    }

    /// The extra attributes of primitive `j` of mesh `mi` (every attribute but POSITION, NORMAL and
    /// TEXCOORD_0, and every morph target's), sorted by name and target: `((name, target), accessor)`.
    /// Those meshlight cannot keep are noted (a matrix type, a count that is not the vertex count, a
    /// Draco-compressed one) and left out.
    fn extra_attributes(
        &mut self,
        mi: usize,
        j: usize,
        name: &str,
        vertices: u64,
        draco: bool,
    ) -> Result<Vec<(ExtraKey, usize)>> {
        let prim = &self.doc["meshes"][mi]["primitives"][j];
        let mut sets: Vec<(Option<u32>, &serde_json::Map<String, Value>)> = Vec::new();
        if let Some(a) = prim.get("attributes").and_then(Value::as_object) {
            sets.push((None, a));
        }
        if let Some(ts) = prim.get("targets").and_then(Value::as_array) {
            for (t, m) in ts.iter().enumerate() {
                if let Some(m) = m.as_object() {
                    sets.push((Some(t as u32), m));
                }
            }
        }
        let accessors = self.doc["accessors"].as_array().map_or(&[][..], Vec::as_slice);
        let mut out = Vec::new();
        for (target, set) in sets {
            for (attr, a) in set {
                if target.is_none() && ["POSITION", "NORMAL", "TEXCOORD_0"].contains(&attr.as_str()) {
                    continue;
                }
                let label = match target {
                    Some(t) => format!("morph target {t} {attr} of mesh '{name}'"),
                    None => format!("{attr} of mesh '{name}'"),
                };
                let Some(a) = a.as_u64().map(|a| a as usize).filter(|&a| a < accessors.len()) else {
                    return Err(Error::parse(
                        self.path,
                        None,
                        format!("{label} primitive {j} names accessor {a}, which the file does not have"),
                    ));
                };
                let acc = &accessors[a];
                let dims = match acc.get("type").and_then(Value::as_str) {
                    Some("SCALAR") => 1,
                    Some("VEC2") => 2,
                    Some("VEC3") => 3,
                    Some("VEC4") => 4,
                    _ => 0,
                };
                let count = acc.get("count").and_then(Value::as_u64);
                let why = if draco && acc.get("bufferView").is_none() {
                    Some("it is Draco-compressed, and meshlight decodes positions, normals and TEXCOORD_0 only")
                } else if dims == 0 {
                    Some("it is not a SCALAR or VEC2-4")
                } else if count != Some(vertices) {
                    Some("its count differs from POSITION's")
                } else {
                    None
                };
                if let Some(why) = why {
                    self.notes.dropped_attribute_count += 1;
                    if self.notes.dropped_attributes.len() < 5 {
                        self.notes.dropped_attributes.push(format!("{label} ({why})"));
                    }
                    continue;
                }
                out.push(((attr.clone(), target), a));
            }
        }
        out.sort();
        Ok(out)
    }

    /// Stream a mesh's primitives into `w`.
    fn fill(&mut self, sink: &Sink, name: &str, prims: &[Prim<'a>], w: &mut MeshWriter) -> Result<()> {
        let any_normals = prims.iter().any(|p| p.normal.is_some());
        let any_uvs = prims.iter().any(|p| p.uv.is_some());
        let mixed = (any_normals && prims.iter().any(|p| p.normal.is_none()))
            || (any_uvs && prims.iter().any(|p| p.uv.is_none()));
        if mixed {
            self.notes.mixed_attributes += 1;
            self.notes.first_mixed.get_or_insert_with(|| name.to_string());
        }
        // The mesh's extra attributes: every one any primitive has, in the format it first has (a
        // primitive without one gets zeros; one of another format is not kept).
        let mut extras: Vec<(ExtraKey, Attribute)> = Vec::new();
        for p in prims {
            for (k, a, _) in &p.extras {
                match extras.iter().find(|(e, _)| e == k) {
                    None => extras.push((k.clone(), a.clone())),
                    Some((_, b)) if b == a => {}
                    Some(_) => {
                        self.notes.dropped_attribute_count += 1;
                        if self.notes.dropped_attributes.len() < 5 {
                            self.notes.dropped_attributes.push(format!(
                                "{} of mesh '{name}' primitive {} (another primitive has it in another format)",
                                k.0, p.index
                            ));
                        }
                    }
                }
            }
        }
        let mut slots = Vec::with_capacity(extras.len());
        for (_, a) in &extras {
            slots.push(w.add_attribute(a.clone())?);
        }
        let mut ranges: HashMap<VertexKey, (u32, u64)> = HashMap::new();
        for p in prims {
            let range = match ranges.get(&p.key) {
                Some(&r) => r,
                None => {
                    let r = self.vertices(sink, name, p, any_normals, any_uvs, w)?;
                    for ((k, a), &slot) in extras.iter().zip(&slots) {
                        let mine = p.extras.iter().find(|(pk, pa, _)| pk == k && pa == a);
                        self.extra(mine.map(|(_, _, acc)| acc), a, r.1, slot, w)?;
                    }
                    ranges.insert(p.key.clone(), r);
                    r
                }
            };
            w.begin_primitive(p.material);
            self.triangles(sink, name, p, range, w)?;
        }
        Ok(())
    }

    /// Append `count` elements of extra attribute `slot`: from `acc`, or zeros.
    fn extra(
        &mut self,
        acc: Option<&Accessor<'a>>,
        a: &Attribute,
        count: u64,
        slot: usize,
        w: &mut MeshWriter,
    ) -> Result<()> {
        let input = self.input;
        let mut raw = std::mem::take(&mut self.raw);
        let r = match acc {
            Some(acc) => {
                let mut cur = acc.cursor();
                loop {
                    match cur.next_raw(input, &mut raw) {
                        Ok(0) => break Ok(()),
                        Ok(_) => w.push_attribute(slot, &raw)?,
                        Err(e) => break Err(e),
                    }
                }
            }
            None => {
                // A primitive without the attribute: zeros, but white for a colour (a missing COLOR_n is
                // white, not black, as renderers read it).
                let one: Vec<u8> = match a.component {
                    _ if !a.name.starts_with("COLOR_") => vec![0; a.component.size()],
                    crate::store::Component::F32 => 1f32.to_le_bytes().to_vec(),
                    c => vec![0xFF; c.size()],
                };
                raw.clear();
                for _ in 0..PIECE * a.components as usize {
                    raw.extend_from_slice(&one);
                }
                for_each_piece(count, |n| w.push_attribute(slot, &raw[..n * a.elem_size()]))
            }
        };
        self.raw = raw;
        r
    }

    /// Append the vertices of `p`; returns their first index in the mesh and their count.
    fn vertices(
        &mut self,
        sink: &Sink,
        name: &str,
        p: &Prim<'a>,
        fill_normals: bool,
        fill_uvs: bool,
        w: &mut MeshWriter,
    ) -> Result<(u32, u64)> {
        let input = self.input;
        let count = p.position.count() as u64;
        let base = w.vertex_count();
        if base + count > u32::MAX as u64 + 1 {
            return Err(Error::mesh(
                name,
                format!(
                    "has more than 2^32 vertices (primitive {} brings it to {})",
                    p.index,
                    base + count
                ),
            ));
        }
        for a in [&p.normal, &p.uv].into_iter().flatten() {
            if a.count() as u64 != count {
                return Err(Error::mesh(
                    name,
                    format!(
                        "primitive {}: {} has {} elements, but POSITION has {count}",
                        p.index,
                        a.what(),
                        a.count()
                    ),
                ));
            }
        }
        let mut cur = p.position.cursor();
        while cur.next(input, &mut self.p3)? > 0 {
            w.push_positions(&self.p3)?;
            sink.progress(input.bytes_read());
        }
        if let Some(a) = &p.normal {
            let mut cur = a.cursor();
            while cur.next(input, &mut self.p3)? > 0 {
                w.push_normals(&self.p3)?;
            }
        } else if fill_normals {
            self.p3.clear();
            self.p3.resize(PIECE, [0.0, 0.0, 1.0]);
            for_each_piece(count, |n| w.push_normals(&self.p3[..n]))?;
        }
        if let Some(a) = &p.uv {
            let mut cur = a.cursor();
            while cur.next(input, &mut self.p2)? > 0 {
                w.push_uvs(&self.p2)?;
            }
        } else if fill_uvs {
            self.p2.clear();
            self.p2.resize(PIECE, [0.0; 2]);
            for_each_piece(count, |n| w.push_uvs(&self.p2[..n]))?;
        }
        sink.progress(input.bytes_read());
        Ok((base as u32, count))
    }

    /// Append the triangles of `p`, whose vertices start at `base` and number `count`.
    fn triangles(
        &mut self,
        sink: &Sink,
        name: &str,
        p: &Prim<'a>,
        (base, count): (u32, u64),
        w: &mut MeshWriter,
    ) -> Result<()> {
        let input = self.input;
        let mut tri = Triangulator::new(p.topology);
        let mut feed = |idx: &[u32], tris: &mut Vec<[u32; 3]>| -> Result<()> {
            if let Some(m) = idx.iter().copied().max().filter(|&m| m as u64 >= count) {
                return Err(Error::mesh(
                    name,
                    format!(
                        "primitive {}: index {m} is out of range (its POSITION accessor has {count} vertices)",
                        p.index
                    ),
                ));
            }
            tris.clear();
            tri.feed(idx, base, tris);
            // Zero-area triangles are dropped (and counted) here, where their positions can be read.
            let at = |v: u32| p.position.get::<[f32; 3]>((v - base) as usize);
            let before = tris.len();
            tris.retain(|t| !zero_area(at(t[0]), at(t[1]), at(t[2])));
            w.count_degenerate((before - tris.len()) as u64);
            // The positions were released when they were streamed; let them go again.
            let (lo, hi) = (idx.iter().min(), idx.iter().max());
            if let (Some(&lo), Some(&hi)) = (lo, hi) {
                p.position.drop_elements(input, lo as usize, hi as usize);
            }
            w.push_triangles(tris)
        };
        match &p.indices {
            Some(a) => {
                let mut cur = a.cursor();
                while cur.next(input, &mut self.idx)? > 0 {
                    feed(&self.idx, &mut self.tris)?;
                    sink.progress(input.bytes_read());
                }
            }
            None => {
                let mut start = 0u64;
                while start < count {
                    let end = (start + PIECE as u64).min(count);
                    self.idx.clear();
                    // `count` is at most 2^32, so every vertex number fits in u32.
                    self.idx.extend((start..end).map(|v| v as u32));
                    feed(&self.idx, &mut self.tris)?;
                    start = end;
                }
            }
        }
        Ok(())
    }
}

/// Call `f(n)` for pieces of at most [`PIECE`] that add up to `count`.
fn for_each_piece(count: u64, mut f: impl FnMut(usize) -> Result<()>) -> Result<()> {
    let mut left = count;
    while left > 0 {
        let n = left.min(PIECE as u64);
        f(n as usize)?;
        left -= n;
    }
    Ok(())
}

/// Turns a stream of vertex indices into triangles (spec section 3.7.2.1: strip triangle `i` is
/// `{v_i, v_{i+1+i%2}, v_{i+2-i%2}}`, fan triangle `i` is `{v_{i+1}, v_{i+2}, v_0}`). State carries across
/// pieces.
struct Triangulator {
    topology: Topology,
    seen: u64,
    a: u32,
    b: u32,
}

impl Triangulator {
    fn new(topology: Topology) -> Triangulator {
        Triangulator {
            topology,
            seen: 0,
            a: 0,
            b: 0,
        }
    }

    /// Push the indices `idx`, each offset by `base` (the caller checked that this does not overflow).
    fn feed(&mut self, idx: &[u32], base: u32, out: &mut Vec<[u32; 3]>) {
        let mut rest = idx;
        if self.topology == Topology::List {
            // Finish a triangle begun in the previous piece, then take whole triangles at once.
            while !self.seen.is_multiple_of(3) {
                let Some((&v, r)) = rest.split_first() else {
                    return;
                };
                self.push(base + v, out);
                rest = r;
            }
            let whole = rest.chunks_exact(3);
            let tail = whole.remainder();
            out.extend(whole.map(|c| [base + c[0], base + c[1], base + c[2]]));
            self.seen += (rest.len() - tail.len()) as u64;
            rest = tail;
        }
        for &v in rest {
            self.push(base + v, out);
        }
    }

    #[inline]
    fn push(&mut self, v: u32, out: &mut Vec<[u32; 3]>) {
        match self.topology {
            Topology::List => match self.seen % 3 {
                0 => self.a = v,
                1 => self.b = v,
                _ => out.push([self.a, self.b, v]),
            },
            Topology::Strip => {
                if self.seen >= 2 {
                    out.push(if self.seen.is_multiple_of(2) {
                        [self.a, self.b, v]
                    } else {
                        [self.a, v, self.b]
                    });
                }
                self.a = self.b;
                self.b = v;
            }
            Topology::Fan => {
                if self.seen == 0 {
                    self.a = v;
                } else {
                    if self.seen >= 2 {
                        out.push([self.b, v, self.a]);
                    }
                    self.b = v;
                }
            }
        }
        self.seen += 1;
    }
}

/// The roots: the default scene's, else scene 0's, else every node that is nobody's child.
fn roots(path: &Path, root: &json::Root, nodes: &[Node]) -> Result<Vec<u32>> {
    let chosen = root.scene.map(|s| s.value()).or((!root.scenes.is_empty()).then_some(0));
    match chosen {
        Some(s) => {
            let scene = root.scenes.get(s).ok_or_else(|| {
                Error::parse(
                    path,
                    None,
                    format!(
                        "the default scene is {s}, but the file has {} scenes",
                        root.scenes.len()
                    ),
                )
            })?;
            scene
                .nodes
                .iter()
                .map(|n| index(path, n.value(), nodes.len(), "node", || format!("scene {s}")))
                .collect()
        }
        None => {
            let mut is_child = vec![false; nodes.len()];
            for c in nodes.iter().flat_map(|n| &n.children) {
                if let Some(x) = is_child.get_mut(*c as usize) {
                    *x = true;
                }
            }
            Ok((0..nodes.len() as u32).filter(|&i| !is_child[i as usize]).collect())
        }
    }
}

fn material(path: &Path, i: usize, m: &json::Material) -> Result<Material> {
    let pbr = &m.pbr_metallic_roughness;
    let ext = m.extensions.as_ref();
    let alpha_mode = match m.alpha_mode {
        Checked::Valid(json::material::AlphaMode::Opaque) => AlphaMode::Opaque,
        Checked::Valid(json::material::AlphaMode::Mask) => AlphaMode::Mask,
        Checked::Valid(json::material::AlphaMode::Blend) => AlphaMode::Blend,
        Checked::Invalid => {
            return Err(Error::parse(path, None, format!("material {i}: unknown alphaMode")));
        }
    };
    let defaults = Material::default();
    Ok(Material {
        name: m.name.clone(),
        base_color: pbr.base_color_factor.0,
        metallic: pbr.metallic_factor.0,
        roughness: pbr.roughness_factor.0,
        emissive: m.emissive_factor.0,
        emissive_strength: ext
            .and_then(|e| e.emissive_strength.as_ref())
            .map_or(defaults.emissive_strength, |s| s.emissive_strength.0),
        transmission: ext
            .and_then(|e| e.transmission.as_ref())
            .map_or(defaults.transmission, |t| t.transmission_factor.0),
        ior: ext.and_then(|e| e.ior.as_ref()).map_or(defaults.ior, |x| x.ior.0),
        double_sided: m.double_sided,
        alpha_mode,
        alpha_cutoff: m.alpha_cutoff.map(|a| a.0),
        ..defaults
    })
}

fn camera(path: &Path, i: usize, c: &json::Camera) -> Result<Camera> {
    use json::camera::Type;
    let projection = match (&c.type_, &c.perspective, &c.orthographic) {
        (Checked::Valid(Type::Perspective), Some(p), _) => Projection::Perspective {
            yfov: p.yfov,
            aspect_ratio: p.aspect_ratio,
            znear: p.znear,
            zfar: p.zfar,
        },
        (Checked::Valid(Type::Orthographic), _, Some(o)) => Projection::Orthographic {
            xmag: o.xmag,
            ymag: o.ymag,
            znear: o.znear,
            zfar: o.zfar,
        },
        _ => {
            return Err(Error::parse(
                path,
                None,
                format!("camera {i}: its type is unknown or has no matching perspective/orthographic object"),
            ))
        }
    };
    Ok(Camera {
        name: c.name.clone(),
        projection,
    })
}

fn light(path: &Path, i: usize, l: &json::extensions::scene::khr_lights_punctual::Light) -> Result<Light> {
    use json::extensions::scene::khr_lights_punctual::Type;
    let kind = match l.type_ {
        Checked::Valid(Type::Point) => LightKind::Point,
        Checked::Valid(Type::Directional) => LightKind::Directional,
        Checked::Valid(Type::Spot) => {
            let spot = l.spot.clone().unwrap_or_default();
            // A missing `spot` object means the defaults (0 and pi/4), as for missing members.
            let outer = if l.spot.is_some() {
                spot.outer_cone_angle
            } else {
                std::f32::consts::FRAC_PI_4
            };
            LightKind::Spot {
                inner_cone_angle: spot.inner_cone_angle,
                outer_cone_angle: outer,
            }
        }
        Checked::Invalid => {
            return Err(Error::parse(
                path,
                None,
                format!("KHR_lights_punctual light {i}: unknown type"),
            ))
        }
    };
    Ok(Light {
        name: l.name.clone(),
        color: l.color,
        intensity: l.intensity,
        range: l.range,
        kind,
    })
}
