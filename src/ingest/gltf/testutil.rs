//! Test helpers: build small glTF and GLB files by hand, byte by byte, with the JSON written in the test.

use base64::Engine as _;
use serde_json::{json, Value};

/// Component type codes (glTF 2.0 spec, accessor.componentType).
pub(crate) const U8: u32 = 5121;
pub(crate) const U16: u32 = 5123;
pub(crate) const U32: u32 = 5125;
pub(crate) const F32: u32 = 5126;

/// Collects binary data, buffer views and accessors; the rest of the JSON comes from the test.
#[derive(Default)]
pub(crate) struct Builder {
    pub bin: Vec<u8>,
    pub views: Vec<Value>,
    pub accessors: Vec<Value>,
}

pub(crate) fn f32_bytes<const N: usize>(v: &[[f32; N]]) -> Vec<u8> {
    v.iter().flatten().flat_map(|x| x.to_le_bytes()).collect()
}

impl Builder {
    pub(crate) fn new() -> Builder {
        Builder::default()
    }

    /// Append `bytes` (padded to 4) as a buffer view; returns its index.
    pub(crate) fn view(&mut self, bytes: &[u8], stride: Option<usize>) -> usize {
        let mut v = json!({"buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len()});
        if let Some(s) = stride {
            v["byteStride"] = json!(s);
        }
        self.bin.extend_from_slice(bytes);
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        self.views.push(v);
        self.views.len() - 1
    }

    /// Add an accessor; `extra` is merged into it (min, max, normalized, sparse...).
    pub(crate) fn accessor(
        &mut self,
        view: Option<usize>,
        offset: usize,
        comp: u32,
        ty: &str,
        count: usize,
        extra: Value,
    ) -> usize {
        let mut a = json!({"componentType": comp, "type": ty, "count": count});
        if let Some(v) = view {
            a["bufferView"] = json!(v);
            if offset > 0 {
                a["byteOffset"] = json!(offset);
            }
        }
        if let Value::Object(m) = extra {
            for (k, v) in m {
                a[k] = v;
            }
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }

    /// POSITION data with its min and max.
    pub(crate) fn positions(&mut self, p: &[[f32; 3]]) -> usize {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for q in p {
            for (k, &c) in q.iter().enumerate() {
                lo[k] = lo[k].min(c);
                hi[k] = hi[k].max(c);
            }
        }
        let v = self.view(&f32_bytes(p), None);
        self.accessor(Some(v), 0, F32, "VEC3", p.len(), json!({"min": lo, "max": hi}))
    }

    pub(crate) fn vec3(&mut self, p: &[[f32; 3]]) -> usize {
        let v = self.view(&f32_bytes(p), None);
        self.accessor(Some(v), 0, F32, "VEC3", p.len(), json!({}))
    }

    pub(crate) fn vec2(&mut self, p: &[[f32; 2]]) -> usize {
        let v = self.view(&f32_bytes(p), None);
        self.accessor(Some(v), 0, F32, "VEC2", p.len(), json!({}))
    }

    pub(crate) fn indices_u8(&mut self, i: &[u8]) -> usize {
        let v = self.view(i, None);
        self.accessor(Some(v), 0, U8, "SCALAR", i.len(), json!({}))
    }

    pub(crate) fn indices_u16(&mut self, i: &[u16]) -> usize {
        let b: Vec<u8> = i.iter().flat_map(|x| x.to_le_bytes()).collect();
        let v = self.view(&b, None);
        self.accessor(Some(v), 0, U16, "SCALAR", i.len(), json!({}))
    }

    pub(crate) fn indices_u32(&mut self, i: &[u32]) -> usize {
        let b: Vec<u8> = i.iter().flat_map(|x| x.to_le_bytes()).collect();
        let v = self.view(&b, None);
        self.accessor(Some(v), 0, U32, "SCALAR", i.len(), json!({}))
    }

    /// The document: `rest` (nodes, meshes, materials, ...) plus asset, buffer views, accessors and a buffer
    /// whose `uri` is `uri` (none for GLB).
    fn document(&self, rest: &Value, uri: Option<String>) -> Value {
        let mut doc = json!({"asset": {"version": "2.0"}});
        if !self.bin.is_empty() {
            let mut b = json!({"byteLength": self.bin.len()});
            if let Some(u) = uri {
                b["uri"] = json!(u);
            }
            doc["buffers"] = json!([b]);
            doc["bufferViews"] = json!(self.views);
            doc["accessors"] = json!(self.accessors);
        }
        if let Value::Object(m) = rest {
            for (k, v) in m {
                doc[k] = v.clone();
            }
        }
        doc
    }

    /// A `.gltf` with the buffer as a base64 data URI.
    pub(crate) fn gltf(&self, rest: Value) -> String {
        let uri = format!(
            "data:application/octet-stream;base64,{}",
            base64::engine::general_purpose::STANDARD.encode(&self.bin)
        );
        serde_json::to_string_pretty(&self.document(&rest, Some(uri))).unwrap()
    }

    /// A `.gltf` whose buffer is the external file `uri`.
    pub(crate) fn gltf_external(&self, rest: Value, uri: &str) -> String {
        serde_json::to_string_pretty(&self.document(&rest, Some(uri.to_string()))).unwrap()
    }

    /// A `.glb` with the buffer in its BIN chunk.
    pub(crate) fn glb(&self, rest: Value) -> Vec<u8> {
        let mut json = serde_json::to_vec(&self.document(&rest, None)).unwrap();
        while !json.len().is_multiple_of(4) {
            json.push(b' ');
        }
        let mut out = Vec::new();
        let bin_chunk = if self.bin.is_empty() { 0 } else { 8 + self.bin.len() };
        let total = 12 + 8 + json.len() + bin_chunk;
        out.extend_from_slice(b"glTF");
        out.extend_from_slice(&2u32.to_le_bytes());
        out.extend_from_slice(&(total as u32).to_le_bytes());
        out.extend_from_slice(&(json.len() as u32).to_le_bytes());
        out.extend_from_slice(b"JSON");
        out.extend_from_slice(&json);
        if !self.bin.is_empty() {
            out.extend_from_slice(&(self.bin.len() as u32).to_le_bytes());
            out.extend_from_slice(b"BIN\0");
            out.extend_from_slice(&self.bin);
        }
        out
    }
}

/// A small scene exercising most of what the importer reads: two meshes (one with two primitives and
/// normals and uvs, one without), the first instanced twice, a matrix and TRS transforms, a hierarchy, a
/// camera, two lights, two materials (one with every supported extension).
pub(crate) fn sample_scene() -> (Builder, Value) {
    let mut b = Builder::new();
    let quad_p = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]];
    let quad_n = [[0.0, 0.0, 1.0]; 4];
    let quad_uv = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
    let pos = b.positions(&quad_p);
    let nrm = b.vec3(&quad_n);
    let uv = b.vec2(&quad_uv);
    let i0 = b.indices_u16(&[0, 1, 2]);
    let i1 = b.indices_u8(&[0, 2, 3]);
    let tri_p = [[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [0.0, 3.0, 1.5]];
    let tpos = b.positions(&tri_p);
    let ti = b.indices_u32(&[2, 1, 0]);
    let rest = json!({
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [
            {"name": "root", "children": [1, 2, 3, 4], "translation": [1.0, 2.0, 3.0]},
            {"name": "quad A", "mesh": 0,
             "matrix": [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 5.0, 0.0, 0.0, 1.0]},
            {"mesh": 0, "rotation": [0.0, 0.70710677, 0.0, 0.70710677], "scale": [2.0, 2.0, 2.0]},
            {"name": "cam", "camera": 0, "translation": [0.0, 0.0, 10.0]},
            {"name": "lamp", "mesh": 1, "children": [5],
             "extensions": {"KHR_lights_punctual": {"light": 0}}},
            {"name": "sun", "camera": 1, "extensions": {"KHR_lights_punctual": {"light": 1}}}
        ],
        "meshes": [
            {"name": "quad", "primitives": [
                {"attributes": {"POSITION": pos, "NORMAL": nrm, "TEXCOORD_0": uv}, "indices": i0, "material": 0},
                {"attributes": {"POSITION": pos, "NORMAL": nrm, "TEXCOORD_0": uv}, "indices": i1, "material": 1}
            ]},
            {"primitives": [{"attributes": {"POSITION": tpos}, "indices": ti}]}
        ],
        "materials": [
            {"name": "red", "pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.1, 0.1, 1.0],
              "metallicFactor": 0.0, "roughnessFactor": 0.5}, "doubleSided": true},
            {"name": "glass", "emissiveFactor": [1.0, 0.5, 0.25], "alphaMode": "MASK", "alphaCutoff": 0.3,
             "extensions": {"KHR_materials_transmission": {"transmissionFactor": 0.9},
                            "KHR_materials_ior": {"ior": 1.45},
                            "KHR_materials_emissive_strength": {"emissiveStrength": 4.0}}}
        ],
        "cameras": [
            {"name": "persp", "type": "perspective",
             "perspective": {"yfov": 0.8, "znear": 0.1, "zfar": 100.0, "aspectRatio": 1.5}},
            {"type": "orthographic", "orthographic": {"xmag": 2.0, "ymag": 1.0, "znear": 0.01, "zfar": 50.0}}
        ],
        "extensionsUsed": ["KHR_lights_punctual", "KHR_materials_transmission", "KHR_materials_ior",
                           "KHR_materials_emissive_strength"],
        "extensions": {"KHR_lights_punctual": {"lights": [
            {"name": "spot", "type": "spot", "color": [1.0, 0.9, 0.8], "intensity": 50.0, "range": 20.0,
             "spot": {"innerConeAngle": 0.2, "outerConeAngle": 0.6}},
            {"type": "directional", "intensity": 3.0}
        ]}}
    });
    (b, rest)
}
