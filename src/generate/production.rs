//! The `production` scene: a GLB with what real scenes carry and the other recipes do not, for checking
//! that everything passes through a reduction (issue 13's done criteria) and for the Blender comparison.
//!
//! - a floor with a checker base colour texture, a normal map, and a REPEAT sampler (its texture
//!   coordinates run 0..8), under `KHR_texture_transform`;
//! - a statue (a seeded blob) with vertex colours (`COLOR_0`), a second UV set (`TEXCOORD_1`), tangents,
//!   a morph target, and a material with `KHR_materials_clearcoat` (an extension meshlight does not read);
//! - an alpha-masked foliage card (a leaf-shaped cutout, `alphaMode` MASK) out of the camera's view,
//!   between the light (behind the camera) and the floor, so that only its shadow shows;
//! - a flat-shaded hard-surface box (a normal per face, every vertex split);
//! - a skinned cylinder (`JOINTS_0`/`WEIGHTS_0`, two joints, inverse bind matrices) with an animation;
//! - `extras` on the asset, scene, nodes, meshes and materials, and a custom `_ID` attribute;
//! - a camera, and a point light of 54,351 cd: Blender's default point light (1000 W; its glTF exporter and
//!   importer convert W = cd 4 pi / 683), so that Blender and Cycles show the scene as meshlight does.
//!
//! The images are PNGs encoded here, so their bytes are known exactly. The output is deterministic.

use glam::{Mat4, Quat, Vec3};
use serde_json::{json, Value};

use super::shapes::{MeshData, Shape};
use crate::error::{Error, Result};

/// Collects the binary chunk, buffer views and accessors of the GLB.
#[derive(Default)]
struct Bin {
    bytes: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Bin {
    fn view(&mut self, data: &[u8], target: Option<u32>) -> usize {
        let mut v = json!({"buffer": 0, "byteOffset": self.bytes.len(), "byteLength": data.len()});
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.bytes.extend_from_slice(data);
        self.bytes.resize(self.bytes.len().next_multiple_of(4), 0);
        self.views.push(v);
        self.views.len() - 1
    }

    fn accessor(&mut self, data: &[u8], target: Option<u32>, comp: u32, ty: &str, count: usize, extra: Value) -> usize {
        let view = self.view(data, target);
        let mut a = json!({"bufferView": view, "componentType": comp, "type": ty, "count": count});
        if let Value::Object(m) = extra {
            for (k, v) in m {
                a[k] = v;
            }
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }

    fn floats<const N: usize>(&mut self, v: &[[f32; N]], ty: &str, bounds: bool) -> usize {
        let data: Vec<u8> = v.iter().flatten().flat_map(|x| x.to_le_bytes()).collect();
        let extra = if bounds {
            let lo: Vec<f32> = (0..N)
                .map(|k| v.iter().map(|p| p[k]).fold(f32::INFINITY, f32::min))
                .collect();
            let hi: Vec<f32> = (0..N)
                .map(|k| v.iter().map(|p| p[k]).fold(f32::NEG_INFINITY, f32::max))
                .collect();
            json!({"min": lo, "max": hi})
        } else {
            json!({})
        };
        self.accessor(&data, Some(ARRAY_BUFFER), F32, ty, v.len(), extra)
    }

    fn indices(&mut self, t: &[[u32; 3]]) -> usize {
        let data: Vec<u8> = t.iter().flatten().flat_map(|x| x.to_le_bytes()).collect();
        self.accessor(&data, Some(ELEMENT_ARRAY_BUFFER), U32, "SCALAR", t.len() * 3, json!({}))
    }
}

const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const U8: u32 = 5121;
const U16: u32 = 5123;
const U32: u32 = 5125;
const F32: u32 = 5126;

/// Encode an RGBA8 image as PNG.
fn png(width: u32, height: u32, rgba: &[u8]) -> Result<Vec<u8>> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(rgba, width, height, image::ExtendedColorType::Rgba8)
        .map_err(|e| Error::internal(format!("encoding a generated PNG: {e}")))?;
    Ok(out)
}

/// The images: checker (base colour), bumps (normal map), leaf (alpha cutout), each `size` pixels square.
fn images(size: u32) -> Result<[Vec<u8>; 3]> {
    let n = size as usize;
    let mut checker = Vec::with_capacity(n * n * 4);
    let mut normal = Vec::with_capacity(n * n * 4);
    let mut leaf = Vec::with_capacity(n * n * 4);
    for y in 0..n {
        for x in 0..n {
            let on = (x * 8 / n + y * 8 / n).is_multiple_of(2);
            checker.extend_from_slice(if on { &[200, 190, 170, 255] } else { &[60, 70, 90, 255] });
            // Gentle bumps: a tangent-space normal tilted by a sine field.
            let (u, v) = (x as f32 / n as f32, y as f32 / n as f32);
            let (dx, dy) = (
                0.3 * (u * std::f32::consts::TAU * 4.0).sin(),
                0.3 * (v * std::f32::consts::TAU * 4.0).sin(),
            );
            let nz = (1.0 - dx * dx - dy * dy).max(0.0).sqrt();
            let enc = |c: f32| ((c * 0.5 + 0.5) * 255.0).round() as u8;
            normal.extend_from_slice(&[enc(dx), enc(dy), enc(nz), 255]);
            // A leaf: an ellipse pointed at both ends, with a hole (so its shadow is not the card's).
            let (cx, cy) = (u * 2.0 - 1.0, v * 2.0 - 1.0);
            let width = 0.55 * (1.0 - cy * cy).max(0.0);
            let hole = (cx * cx + (cy - 0.2) * (cy - 0.2)) < 0.02;
            let inside = cx.abs() < width && !hole;
            leaf.extend_from_slice(&[40, 120, 30, if inside { 255 } else { 0 }]);
        }
    }
    Ok([
        png(size, size, &checker)?,
        png(size, size, &normal)?,
        png(size, size, &leaf)?,
    ])
}

/// Per-vertex tangents (xyz, w = handedness) from positions, normals and uvs (Lengyel's method).
fn tangents(m: &MeshData) -> Vec<[f32; 4]> {
    let mut t = vec![Vec3::ZERO; m.positions.len()];
    for tri in &m.triangles {
        let [a, b, c] = tri.map(|i| i as usize);
        let (p0, p1, p2) = (
            Vec3::from(m.positions[a]),
            Vec3::from(m.positions[b]),
            Vec3::from(m.positions[c]),
        );
        let (w0, w1, w2) = (m.uvs[a], m.uvs[b], m.uvs[c]);
        let (e1, e2) = (p1 - p0, p2 - p0);
        let (s1, t1, s2, t2) = (w1[0] - w0[0], w1[1] - w0[1], w2[0] - w0[0], w2[1] - w0[1]);
        let d = s1 * t2 - s2 * t1;
        if d.abs() > 1e-12 {
            let dir = (e1 * t2 - e2 * t1) / d;
            for v in [a, b, c] {
                t[v] += dir;
            }
        }
    }
    t.iter()
        .zip(&m.normals)
        .map(|(t, n)| {
            let n = Vec3::from(*n);
            let t = (*t - n * n.dot(*t))
                .try_normalize()
                .unwrap_or_else(|| n.any_orthonormal_vector());
            [t.x, t.y, t.z, 1.0]
        })
        .collect()
}

/// A box with a normal per face and every vertex split: 24 vertices, 12 triangles.
fn flat_box(size: f32) -> MeshData {
    let mut m = MeshData::default();
    let h = size / 2.0;
    for axis in 0..3 {
        for sign in [1.0f32, -1.0] {
            let mut n = [0.0f32; 3];
            n[axis] = sign;
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let base = m.positions.len() as u32;
            for (a, b) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                let mut p = [0.0f32; 3];
                p[axis] = sign * h;
                p[u] = a * h;
                p[v] = b * h;
                m.positions.push(p);
                m.normals.push(n);
                m.uvs.push([(a + 1.0) / 2.0, (b + 1.0) / 2.0]);
            }
            let q = [[base, base + 1, base + 2], [base, base + 2, base + 3]];
            for t in q {
                let t = if sign > 0.0 { t } else { [t[0], t[2], t[1]] };
                m.triangles.push(t);
            }
        }
    }
    m
}

/// A cylinder along +Y from 0 to `height`, `rings` + 1 rings of `segments` vertices (open ends).
fn cylinder(radius: f32, height: f32, segments: u32, rings: u32) -> MeshData {
    let mut m = MeshData::default();
    for r in 0..=rings {
        let y = height * r as f32 / rings as f32;
        for s in 0..segments {
            let a = std::f32::consts::TAU * s as f32 / segments as f32;
            m.positions.push([radius * a.cos(), y, radius * a.sin()]);
            m.normals.push([a.cos(), 0.0, a.sin()]);
            m.uvs.push([s as f32 / segments as f32, r as f32 / rings as f32]);
        }
    }
    for r in 0..rings {
        for s in 0..segments {
            let i = |r: u32, s: u32| r * segments + s % segments;
            let (a, b, c, d) = (i(r, s), i(r, s + 1), i(r + 1, s + 1), i(r + 1, s));
            m.triangles.push([a, c, b]);
            m.triangles.push([a, d, c]);
        }
    }
    m
}

fn node_matrix(t: Vec3, r: Quat, s: Vec3) -> Value {
    json!({"translation": t.to_array(), "rotation": r.to_array(), "scale": s.to_array()})
}

/// The production scene as GLB bytes; `detail` (1 to 16) scales every mesh's resolution and the images
/// (64 x `detail` pixels square).
pub fn production_glb(detail: u32) -> Result<Vec<u8>> {
    let d = detail.clamp(1, 16);
    let mut bin = Bin::default();
    let [checker, bumps, leaf] = images(64 * d)?;
    let image_views = [bin.view(&checker, None), bin.view(&bumps, None), bin.view(&leaf, None)];
    let mut meshes = Vec::new();

    // Floor: 16 m square, texture coordinates 0..8 (the REPEAT sampler tiles the checker), tangents.
    let mut floor = Shape::Plane {
        size: [16.0, 16.0],
        subdivisions: 16 * d,
    }
    .to_mesh_data(&[(0, Some(0))])?;
    for uv in &mut floor.uvs {
        *uv = [uv[0] * 8.0, uv[1] * 8.0];
    }
    let floor_tangents = tangents(&floor);
    let attrs = json!({
        "POSITION": bin.floats(&floor.positions, "VEC3", true),
        "NORMAL": bin.floats(&floor.normals, "VEC3", false),
        "TEXCOORD_0": bin.floats(&floor.uvs, "VEC2", false),
        "TANGENT": bin.floats(&floor_tangents, "VEC4", false),
    });
    meshes.push(json!({"name": "floor", "primitives": [{"attributes": attrs, "indices": bin.indices(&floor.triangles), "material": 0}], "extras": {"layer": "ground"}}));

    // Statue: vertex colours from height, a second UV set (planar), a custom id, a morph target.
    let statue = Shape::Blob {
        radius: 1.0,
        segments: 48 * d,
        rings: 24 * d,
        seed: 7,
        amplitude: 0.25,
    }
    .to_mesh_data(&[(0, Some(1))])?;
    let colors: Vec<[u8; 4]> = statue
        .positions
        .iter()
        .map(|p| {
            let h = ((p[1] + 1.3) / 2.6).clamp(0.0, 1.0);
            [
                (255.0 * h) as u8,
                (128.0 + 100.0 * (p[0] * 3.0).sin()) as u8,
                (255.0 * (1.0 - h)) as u8,
                255,
            ]
        })
        .collect();
    let uv1: Vec<[f32; 2]> = statue
        .positions
        .iter()
        .map(|p| [p[0] * 0.5 + 0.5, p[2] * 0.5 + 0.5])
        .collect();
    let ids: Vec<u16> = (0..statue.positions.len()).map(|i| (i % 65536) as u16).collect();
    let swell: Vec<[f32; 3]> = statue
        .normals
        .iter()
        .map(|n| [n[0] * 0.1, n[1] * 0.1, n[2] * 0.1])
        .collect();
    let color_bytes: Vec<u8> = colors.iter().flatten().copied().collect();
    // Two-byte elements at a 4-byte stride (vertex attributes are 4-byte aligned).
    let id_bytes: Vec<u8> = ids
        .iter()
        .flat_map(|x| {
            let b = x.to_le_bytes();
            [b[0], b[1], 0, 0]
        })
        .collect();
    let id_acc = bin.accessor(&id_bytes, Some(ARRAY_BUFFER), U16, "SCALAR", ids.len(), json!({}));
    let id_view = bin.accessors[id_acc]["bufferView"].as_u64().unwrap_or_default() as usize;
    bin.views[id_view]["byteStride"] = json!(4);
    let attrs = json!({
        "POSITION": bin.floats(&statue.positions, "VEC3", true),
        "NORMAL": bin.floats(&statue.normals, "VEC3", false),
        "TEXCOORD_0": bin.floats(&statue.uvs, "VEC2", false),
        "TEXCOORD_1": bin.floats(&uv1, "VEC2", false),
        "COLOR_0": bin.accessor(&color_bytes, Some(ARRAY_BUFFER), U8, "VEC4", colors.len(), json!({"normalized": true})),
        "_ID": id_acc,
    });
    let target = json!({"POSITION": bin.floats(&swell, "VEC3", true)});
    meshes.push(json!({"name": "statue", "primitives": [{"attributes": attrs, "indices": bin.indices(&statue.triangles), "material": 1, "targets": [target]}], "weights": [0.0], "extras": {"targetNames": ["swell"]}}));

    // Foliage: a card, alpha-masked; double-sided.
    let card = Shape::Plane {
        size: [1.2, 1.2],
        subdivisions: 4 * d,
    }
    .to_mesh_data(&[(0, Some(2))])?;
    let attrs = json!({
        "POSITION": bin.floats(&card.positions, "VEC3", true),
        "NORMAL": bin.floats(&card.normals, "VEC3", false),
        "TEXCOORD_0": bin.floats(&card.uvs, "VEC2", false),
    });
    meshes.push(json!({"name": "foliage", "primitives": [{"attributes": attrs, "indices": bin.indices(&card.triangles), "material": 2}]}));

    // Hard-surface box: flat-shaded, subdivided so that it has something to reduce.
    let flat = flat_box(1.0);
    let attrs = json!({
        "POSITION": bin.floats(&flat.positions, "VEC3", true),
        "NORMAL": bin.floats(&flat.normals, "VEC3", false),
        "TEXCOORD_0": bin.floats(&flat.uvs, "VEC2", false),
    });
    meshes.push(json!({"name": "crate", "primitives": [{"attributes": attrs, "indices": bin.indices(&flat.triangles), "material": 3}]}));

    // Skinned cylinder: joint 0 at the base, joint 1 at mid-height; weights blend over the middle.
    // Modelled where its joints are, so the bind pose (what meshlight traces) is the rest pose.
    let arm_base = Vec3::new(-1.8, 0.0, 1.5);
    let mut arm = cylinder(0.15, 2.0, 12 * d, 16 * d);
    for p in &mut arm.positions {
        *p = (Vec3::from(*p) + arm_base).to_array();
    }
    let mut weights: Vec<[f32; 4]> = arm
        .positions
        .iter()
        .map(|p| {
            let w1 = ((p[1] - arm_base.y - 0.6) / 0.8).clamp(0.0, 1.0);
            [1.0 - w1, w1, 0.0, 0.0]
        })
        .collect();
    // Joints with weight come first; a joint without weight is named 0, as validators expect.
    let mut joints: Vec<u8> = Vec::with_capacity(weights.len() * 4);
    for w in &mut weights {
        let used: Vec<(u8, f32)> = [(0u8, w[0]), (1, w[1])].into_iter().filter(|j| j.1 > 0.0).collect();
        let mut j = [0u8; 4];
        *w = [0.0; 4];
        for (k, &(joint, weight)) in used.iter().enumerate() {
            j[k] = joint;
            w[k] = weight;
        }
        joints.extend_from_slice(&j);
    }
    let attrs = json!({
        "POSITION": bin.floats(&arm.positions, "VEC3", true),
        "NORMAL": bin.floats(&arm.normals, "VEC3", false),
        "TEXCOORD_0": bin.floats(&arm.uvs, "VEC2", false),
        "JOINTS_0": bin.accessor(&joints, Some(ARRAY_BUFFER), U8, "VEC4", arm.positions.len(), json!({})),
        "WEIGHTS_0": bin.floats(&weights, "VEC4", false),
    });
    meshes.push(json!({"name": "arm", "primitives": [{"attributes": attrs, "indices": bin.indices(&arm.triangles), "material": 3}]}));
    let ibm: Vec<[f32; 16]> = [arm_base, arm_base + Vec3::Y]
        .iter()
        .map(|&t| Mat4::from_translation(t).inverse().to_cols_array())
        .collect();
    let ibm_bytes: Vec<u8> = ibm.iter().flatten().flat_map(|x| x.to_le_bytes()).collect();
    let ibm_acc = bin.accessor(&ibm_bytes, None, F32, "MAT4", 2, json!({}));
    let times = [0.0f32, 1.0, 2.0];
    let time_bytes: Vec<u8> = times.iter().flat_map(|x| x.to_le_bytes()).collect();
    let time_acc = bin.accessor(&time_bytes, None, F32, "SCALAR", 3, json!({"min": [0.0], "max": [2.0]}));
    let rotations: Vec<[f32; 4]> = [0.0f32, 0.6, 0.0]
        .iter()
        .map(|&a| Quat::from_rotation_z(a).to_array())
        .collect();
    let rot_bytes: Vec<u8> = rotations.iter().flatten().flat_map(|x| x.to_le_bytes()).collect();
    let rot_acc = bin.accessor(&rot_bytes, None, F32, "VEC4", 3, json!({}));

    // Nodes: 0 statue, 1 floor, 2 foliage, 3 crate, 4 arm (skinned), 5 arm root joint, 6 arm elbow joint,
    // 7 camera, 8 light.
    let eye = Vec3::new(0.0, 2.0, 7.0);
    let crate::scene::Transform::Trs { rotation, .. } = super::look_at(eye, Vec3::new(0.0, 0.6, 0.0)) else {
        return Err(Error::internal("look_at gives a TRS transform"));
    };
    let cam_rot = Quat::from_array(rotation);
    // Behind and above the camera, so the foliage card between it and the floor is out of view.
    let light_pos = Vec3::new(1.0, 6.0, 10.0);
    let mut nodes = vec![
        {
            let mut n = node_matrix(Vec3::new(0.0, 1.2, 0.0), Quat::IDENTITY, Vec3::ONE);
            n["mesh"] = json!(1);
            n["name"] = json!("statue");
            n["extras"] = json!({"asset_id": "ST-001"});
            n
        },
        json!({"name": "floor", "mesh": 0, "extras": {"walkable": true}}),
        {
            // A third of the way from the light to the floor in front of the statue, above the camera and
            // level with it: out of view, while its shadow (three times its size) is in view.
            let mut n = node_matrix(Vec3::new(0.67, 4.0, 7.0), Quat::IDENTITY, Vec3::ONE);
            n["mesh"] = json!(2);
            n["name"] = json!("foliage");
            n
        },
        {
            let mut n = node_matrix(Vec3::new(2.0, 0.5, 0.5), Quat::from_rotation_y(0.4), Vec3::ONE);
            n["mesh"] = json!(3);
            n["name"] = json!("crate");
            n
        },
        json!({"name": "arm", "mesh": 4, "skin": 0}),
        {
            let mut n = node_matrix(arm_base, Quat::IDENTITY, Vec3::ONE);
            n["name"] = json!("arm_root");
            n["children"] = json!([6]);
            n
        },
        json!({"name": "arm_elbow", "translation": [0.0, 1.0, 0.0]}),
        {
            let mut n = node_matrix(eye, cam_rot, Vec3::ONE);
            n["camera"] = json!(0);
            n["name"] = json!("camera");
            n
        },
        json!({"name": "light", "translation": light_pos.to_array(), "extensions": {"KHR_lights_punctual": {"light": 0}}}),
    ];
    nodes[0]["weights"] = json!([0.0]);

    let texture_transform =
        json!({"KHR_texture_transform": {"offset": [0.0, 0.0], "scale": [1.0, 1.0], "rotation": 0.0}});
    let doc = json!({
        "asset": {"version": "2.0", "generator": "meshlight-gen production", "copyright": "CC0", "extras": {"scene_id": "production-1"}},
        "extensionsUsed": ["KHR_lights_punctual", "KHR_materials_clearcoat", "KHR_texture_transform"],
        "scene": 0,
        "scenes": [{"name": "production", "nodes": [0, 1, 2, 3, 4, 5, 7, 8], "extras": {"shot": "010"}}],
        "nodes": nodes,
        "meshes": meshes,
        "skins": [{"joints": [5, 6], "inverseBindMatrices": ibm_acc, "skeleton": 5, "name": "arm_skin"}],
        "animations": [{"name": "wave", "channels": [{"sampler": 0, "target": {"node": 6, "path": "rotation"}}],
                        "samplers": [{"input": time_acc, "output": rot_acc, "interpolation": "LINEAR"}]}],
        "materials": [
            {"name": "floor", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0, "extensions": texture_transform}, "metallicFactor": 0.0, "roughnessFactor": 0.8},
             "normalTexture": {"index": 1, "scale": 0.7}, "extras": {"shader": "ground"}},
            {"name": "statue", "pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.4},
             "extensions": {"KHR_materials_clearcoat": {"clearcoatFactor": 0.8, "clearcoatRoughnessFactor": 0.1}}},
            {"name": "leaf", "pbrMetallicRoughness": {"baseColorTexture": {"index": 2}, "metallicFactor": 0.0, "roughnessFactor": 0.7},
             "alphaMode": "MASK", "alphaCutoff": 0.5, "doubleSided": true},
            {"name": "metal", "pbrMetallicRoughness": {"baseColorFactor": [0.6, 0.6, 0.65, 1.0], "metallicFactor": 1.0, "roughnessFactor": 0.3}},
        ],
        "textures": [{"source": 0, "sampler": 0}, {"source": 1, "sampler": 0}, {"source": 2, "sampler": 1}],
        "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497},
                     {"magFilter": 9729, "minFilter": 9729, "wrapS": 33071, "wrapT": 33071}],
        "images": [{"name": "checker", "bufferView": image_views[0], "mimeType": "image/png"},
                   {"name": "bumps", "bufferView": image_views[1], "mimeType": "image/png"},
                   {"name": "leaf", "bufferView": image_views[2], "mimeType": "image/png"}],
        "cameras": [{"type": "perspective", "perspective": {"yfov": super::YFOV, "aspectRatio": super::ASPECT, "znear": 0.05, "zfar": 100.0}}],
        "extensions": {"KHR_lights_punctual": {"lights": [{"type": "point", "color": [1.0, 0.95, 0.9], "intensity": 54351.0, "name": "key"}]}},
        "accessors": bin.accessors,
        "bufferViews": bin.views,
        "buffers": [{"byteLength": bin.bytes.len()}],
    });
    let mut json_bytes = serde_json::to_vec(&doc).map_err(|e| Error::internal(format!("production JSON: {e}")))?;
    json_bytes.resize(json_bytes.len().next_multiple_of(4), b' ');
    let total = 12 + 8 + json_bytes.len() + 8 + bin.bytes.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json_bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json_bytes);
    out.extend_from_slice(&(bin.bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin.bytes);
    Ok(out)
}
