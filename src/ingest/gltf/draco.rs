//! KHR_draco_mesh_compression (Khronos extension repository, `extensions/2.0/Khronos/KHR_draco_mesh_compression`):
//! a primitive whose geometry is one Draco bitstream in a buffer view, with the attributes it carries
//! named by Draco unique id (`"attributes": {"POSITION": 0, ...}`). The primitive's accessors then have no
//! buffer view, only the count and type of what the stream decodes to. gltf-transform `draco` and Blender's
//! exporter write it.
//!
//! Every compressed primitive is decoded once, when the asset is opened, by draco-core (a pure-Rust
//! Draco decoder), into positions, normals and texture coordinates as floats (Draco's quantization and
//! octahedral transforms undone) and triangle indices, kept in memory (priced against `--memory-limit`)
//! and read by the importer as any other attribute. A stream that does not decode, or decodes to other
//! counts than the accessors declare, is an error naming the mesh and primitive.

use std::path::Path;

use draco_core::{DecodeLimits, DecoderBuffer, Mesh, MeshDecoder};
use serde_json::Value;

use crate::error::{Error, Result};

/// The extension's name.
pub(super) const EXT: &str = "KHR_draco_mesh_compression";

/// One compressed primitive: where its stream is, and the Draco ids of the attributes meshlight reads.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct Compressed {
    pub mesh: usize,
    pub primitive: usize,
    pub view: usize,
    pub position: Option<u32>,
    pub normal: Option<u32>,
    pub uv: Option<u32>,
}

/// A primitive decoded: flat arrays, in Draco's point order.
#[derive(Clone, Debug, Default, PartialEq)]
pub(super) struct Decoded {
    pub positions: Vec<[f32; 3]>,
    pub normals: Option<Vec<[f32; 3]>>,
    pub uvs: Option<Vec<[f32; 2]>>,
    pub indices: Vec<u32>,
}

/// The compressed primitives of an asset, from its JSON (empty if none).
pub(super) fn plan(path: &Path, doc: &Value) -> Result<Vec<Compressed>> {
    let mut out = Vec::new();
    let meshes = doc.get("meshes").and_then(Value::as_array).cloned().unwrap_or_default();
    for (mi, m) in meshes.iter().enumerate() {
        let prims = m
            .get("primitives")
            .and_then(Value::as_array)
            .cloned()
            .unwrap_or_default();
        for (pi, p) in prims.iter().enumerate() {
            let Some(e) = p.get("extensions").and_then(|e| e.get(EXT)) else {
                continue;
            };
            let bad = |what: &str| Error::parse(path, None, format!("mesh {mi} primitive {pi}: {EXT} {what}"));
            let view = e
                .get("bufferView")
                .and_then(Value::as_u64)
                .and_then(|v| usize::try_from(v).ok())
                .ok_or_else(|| bad("has no valid 'bufferView'"))?;
            let attrs = e.get("attributes").cloned().unwrap_or(Value::Null);
            let id = |k: &str| -> Result<Option<u32>> {
                match attrs.get(k) {
                    None => Ok(None),
                    Some(x) => x
                        .as_u64()
                        .and_then(|x| u32::try_from(x).ok())
                        .map(Some)
                        .ok_or_else(|| bad(&format!("attribute {k} is not a Draco id: {x}"))),
                }
            };
            out.push(Compressed {
                mesh: mi,
                primitive: pi,
                view,
                position: id("POSITION")?,
                normal: id("NORMAL")?,
                uv: id("TEXCOORD_0")?,
            });
        }
    }
    Ok(out)
}

/// Decode one primitive's stream, refusing one that decodes to more than `faces` triangles (what its
/// indices accessor declares) or more than `bytes` of attribute values (the memory limit) before it
/// allocates them: a hostile header cannot make the decoder take more than the import priced.
pub(super) fn decode(path: &Path, c: &Compressed, stream: &[u8], faces: u64, bytes: u64) -> Result<Decoded> {
    let bad = |what: String| {
        Error::parse(
            path,
            None,
            format!("mesh {} primitive {}: {EXT}: {what}", c.mesh, c.primitive),
        )
    };
    let mut buffer = DecoderBuffer::new(stream).with_limits(
        DecodeLimits::default()
            .with_max_faces(faces)
            .with_max_decoded_bytes(bytes),
    );
    let mut mesh = Mesh::new();
    MeshDecoder::new().decode(&mut buffer, &mut mesh).map_err(|e| {
        bad(format!(
            "the Draco stream in buffer view {} does not decode ({e})",
            c.view
        ))
    })?;
    let n = mesh.num_points();
    let read = |id: Option<u32>, components: usize, what: &str| -> Result<Option<Vec<f32>>> {
        let Some(id) = id else { return Ok(None) };
        let a = mesh
            .attribute_by_unique_id(id)
            .ok_or_else(|| bad(format!("the stream has no attribute {id} for {what}")))?;
        Ok(Some(a.read_f32s(n, components)))
    };
    let positions = read(c.position, 3, "POSITION")?.ok_or_else(|| bad("names no POSITION".into()))?;
    let normals = read(c.normal, 3, "NORMAL")?;
    let uvs = read(c.uv, 2, "TEXCOORD_0")?;
    let mut indices = Vec::with_capacity(mesh.num_faces() * 3);
    for f in mesh.faces() {
        for p in f {
            if p.0 as usize >= n {
                return Err(bad(format!("a face names point {} of {n}", p.0)));
            }
            indices.push(p.0);
        }
    }
    let v3 = |v: Vec<f32>| v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect::<Vec<_>>();
    Ok(Decoded {
        positions: v3(positions),
        normals: normals.map(v3),
        uvs: uvs.map(|v| v.chunks_exact(2).map(|c| [c[0], c[1]]).collect()),
        indices,
    })
}
