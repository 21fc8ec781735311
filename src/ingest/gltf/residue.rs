//! What a glTF file carries beyond geometry, read from its JSON as a plain value: textures, samplers and
//! images (typed, for the tracer and for the other formats' writers), each material's texture references
//! (`textureInfo` with `KHR_texture_transform`), and the JSON meshlight keeps without reading
//! ([`GltfResidue`]: extras, unknown extensions, skins, animations), re-emitted verbatim on export.
//!
//! Skins and animations name accessors; those are listed in [`Residue::kept_accessors`] (source accessor
//! indices, in their new order) for the importer to copy into the scene data file, and the kept JSON
//! already names them by their new index.

use std::collections::HashMap;
use std::path::Path;

use serde_json::{Map, Value};

use crate::error::{Error, Result};
use crate::scene::{GltfResidue, Sampler, Texture, TextureRef, TextureTransform, REPEAT};

/// Extensions meshlight decodes on import: the output does not use them (it writes plain data).
pub(super) const DECODED: &[&str] = &[
    "KHR_mesh_quantization",
    "EXT_meshopt_compression",
    "KHR_draco_mesh_compression",
];

/// Extensions whose objects meshlight writes itself from the typed scene.
const WRITTEN: &[&str] = &["KHR_lights_punctual"];

/// Texture extensions that name an image of another format in place of (or besides) `source`.
const IMAGE_EXTENSIONS: &[&str] = &[
    "KHR_texture_basisu",
    "EXT_texture_webp",
    "EXT_texture_avif",
    "MSFT_texture_dds",
];

/// An image as the source gives it.
pub(super) enum ImageSource {
    View(usize),
    Uri(String),
    None,
}

/// What [`read`] finds.
pub(super) struct Residue {
    pub textures: Vec<Texture>,
    pub samplers: Vec<Sampler>,
    /// Per image: name, media type, where its bytes are.
    pub images: Vec<(Option<String>, Option<String>, ImageSource)>,
    /// Per material: base colour, metallic-roughness, normal, occlusion, emissive.
    pub material_textures: Vec<[Option<TextureRef>; 5]>,
    pub gltf: GltfResidue,
    /// Source accessor indices the skins and animations read; kept accessor `k` is `kept_accessors[k]`.
    pub kept_accessors: Vec<usize>,
}

fn array<'a>(doc: &'a Value, key: &str) -> &'a [Value] {
    doc.get(key).and_then(Value::as_array).map_or(&[], Vec::as_slice)
}

fn text(v: &Value, key: &str) -> Option<String> {
    v.get(key).and_then(Value::as_str).map(str::to_string)
}

/// The keys of `obj` kept (`keys`, and `extensions` without `drop`), as a JSON object; none if empty.
fn keep(obj: &Value, keys: &[&str], drop: &[&str]) -> Option<String> {
    let mut out = Map::new();
    for &k in keys {
        if let Some(v) = obj.get(k) {
            out.insert(k.to_string(), v.clone());
        }
    }
    if let Some(Value::Object(ext)) = obj.get("extensions") {
        let ext: Map<String, Value> = ext
            .iter()
            .filter(|(k, _)| !drop.contains(&k.as_str()) && !WRITTEN.contains(&k.as_str()))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        if !ext.is_empty() {
            out.insert("extensions".into(), Value::Object(ext));
        }
    }
    (!out.is_empty()).then(|| Value::Object(out).to_string())
}

/// Read everything but geometry from `doc` (the file's JSON); `path` names it in errors.
pub(super) fn read(path: &Path, doc: &Value) -> Result<Residue> {
    let bad = |msg: String| Error::parse(path, None, msg);
    let index = |v: &Value, key: &str, len: usize, what: &str| -> Result<Option<u32>> {
        match v.get(key) {
            None => Ok(None),
            Some(x) => match x.as_u64() {
                Some(i) if (i as usize) < len => Ok(Some(i as u32)),
                _ => Err(bad(format!("{what}: '{key}' is {x}, not one of the file's {len}"))),
            },
        }
    };
    let (images_json, samplers_json, textures_json) =
        (array(doc, "images"), array(doc, "samplers"), array(doc, "textures"));
    let mut images = Vec::with_capacity(images_json.len());
    for (i, im) in images_json.iter().enumerate() {
        let views = array(doc, "bufferViews").len();
        let source = match (index(im, "bufferView", views, &format!("image {i}"))?, text(im, "uri")) {
            (Some(v), _) => ImageSource::View(v as usize),
            (None, Some(uri)) => ImageSource::Uri(uri),
            (None, None) => ImageSource::None,
        };
        images.push((text(im, "name"), text(im, "mimeType"), source));
    }
    let mut samplers = Vec::with_capacity(samplers_json.len());
    for (i, s) in samplers_json.iter().enumerate() {
        let num = |k: &str| -> Result<Option<u32>> {
            match s.get(k) {
                None => Ok(None),
                Some(x) => x
                    .as_u64()
                    .and_then(|n| u32::try_from(n).ok())
                    .map(Some)
                    .ok_or_else(|| bad(format!("sampler {i}: '{k}' is {x}, not a glTF enum value"))),
            }
        };
        samplers.push(Sampler {
            name: text(s, "name"),
            mag_filter: num("magFilter")?,
            min_filter: num("minFilter")?,
            wrap_s: num("wrapS")?.unwrap_or(REPEAT),
            wrap_t: num("wrapT")?.unwrap_or(REPEAT),
        });
    }
    let mut textures = Vec::with_capacity(textures_json.len());
    for (i, t) in textures_json.iter().enumerate() {
        let what = format!("texture {i}");
        let mut source = index(t, "source", images.len(), &what)?;
        if source.is_none() {
            for e in IMAGE_EXTENSIONS {
                if let Some(x) = t.get("extensions").and_then(|x| x.get(*e)) {
                    source = index(x, "source", images.len(), &format!("{what} {e}"))?;
                    break;
                }
            }
        }
        textures.push(Texture {
            name: text(t, "name"),
            source,
            sampler: index(t, "sampler", samplers.len(), &what)?,
        });
    }
    let info = |m: &Value, key: &str, scale_key: &str, what: &str| -> Result<Option<TextureRef>> {
        let Some(ti) = m.get(key) else { return Ok(None) };
        let what = format!("{what} {key}");
        let Some(texture) = index(ti, "index", textures.len(), &what)? else {
            return Err(bad(format!("{what} has no 'index'")));
        };
        let f = |v: &Value, k: &str, d: f32| v.get(k).and_then(Value::as_f64).map_or(d, |x| x as f32);
        let f2 = |v: &Value, k: &str, d: [f32; 2]| match v.get(k).and_then(Value::as_array) {
            Some(a) if a.len() == 2 => [0, 1].map(|j| a[j].as_f64().map_or(d[j], |x| x as f32)),
            _ => d,
        };
        let transform = ti
            .get("extensions")
            .and_then(|e| e.get("KHR_texture_transform"))
            .map(|x| TextureTransform {
                offset: f2(x, "offset", [0.0, 0.0]),
                rotation: f(x, "rotation", 0.0),
                scale: f2(x, "scale", [1.0, 1.0]),
                tex_coord: x.get("texCoord").and_then(Value::as_u64).map(|c| c as u32),
            });
        Ok(Some(TextureRef {
            texture,
            tex_coord: ti.get("texCoord").and_then(Value::as_u64).map_or(0, |c| c as u32),
            scale: f(ti, scale_key, 1.0),
            transform,
        }))
    };
    let materials_json = array(doc, "materials");
    let mut material_textures = Vec::with_capacity(materials_json.len());
    for (i, m) in materials_json.iter().enumerate() {
        let what = format!("material {i}");
        let pbr = m.get("pbrMetallicRoughness").cloned().unwrap_or(Value::Null);
        material_textures.push([
            info(&pbr, "baseColorTexture", "", &what)?,
            info(&pbr, "metallicRoughnessTexture", "", &what)?,
            info(m, "normalTexture", "scale", &what)?,
            info(m, "occlusionTexture", "strength", &what)?,
            info(m, "emissiveTexture", "", &what)?,
        ]);
    }

    // Accessors of skins and animations, renumbered in the order they are first named.
    let accessors = array(doc, "accessors").len();
    let mut kept: Vec<usize> = Vec::new();
    let mut renumber: HashMap<usize, usize> = HashMap::new();
    let mut keep_accessor = |v: &mut Value, key: &str, what: &str| -> Result<()> {
        let Some(x) = v.get(key) else { return Ok(()) };
        let a = match x.as_u64() {
            Some(a) if (a as usize) < accessors => a as usize,
            _ => {
                return Err(bad(format!(
                    "{what}: '{key}' is {x}, not one of the file's {accessors} accessors"
                )))
            }
        };
        let k = *renumber.entry(a).or_insert_with(|| {
            kept.push(a);
            kept.len() - 1
        });
        v[key] = Value::from(k);
        Ok(())
    };
    let mut skins = Vec::new();
    for (i, s) in array(doc, "skins").iter().enumerate() {
        let mut s = s.clone();
        keep_accessor(&mut s, "inverseBindMatrices", &format!("skin {i}"))?;
        skins.push(s.to_string());
    }
    let mut animations = Vec::new();
    for (i, a) in array(doc, "animations").iter().enumerate() {
        let mut a = a.clone();
        if let Some(Value::Array(samplers)) = a.get_mut("samplers") {
            for (j, s) in samplers.iter_mut().enumerate() {
                let what = format!("animation {i} sampler {j}");
                keep_accessor(s, "input", &what)?;
                keep_accessor(s, "output", &what)?;
            }
        }
        animations.push(a.to_string());
    }

    let per = |key: &str, keys: &[&str]| -> Vec<Option<String>> {
        sparse(array(doc, key).iter().map(|o| keep(o, keys, &[])).collect())
    };
    let lights = doc
        .get("extensions")
        .and_then(|e| e.get("KHR_lights_punctual"))
        .map_or(&[][..], |l| array(l, "lights"));
    // The typed extensions' names are the exporter's to list, where its typed objects use them.
    let list = |key: &str, typed_too: bool| -> Vec<String> {
        array(doc, key)
            .iter()
            .filter_map(Value::as_str)
            .filter(|e| !DECODED.contains(e) && !WRITTEN.contains(e))
            .filter(|e| typed_too || !TYPED_EXTENSIONS.iter().any(|(n, _)| n == e))
            .map(str::to_string)
            .collect()
    };
    let default_scene = doc.get("scene").and_then(Value::as_u64).unwrap_or(0) as usize;
    let gltf = GltfResidue {
        materials: sparse(
            materials_json
                .iter()
                .map(|m| beyond_typed(m).then(|| m.to_string()))
                .collect(),
        ),
        nodes: per("nodes", &["skin", "weights", "extras"]),
        meshes: per("meshes", &["weights", "extras"]),
        cameras: per("cameras", &["extras"]),
        lights: sparse(lights.iter().map(|l| keep(l, &["extras"], &[])).collect()),
        textures: sparse(
            textures_json
                .iter()
                .map(|t| beyond_typed(t).then(|| t.to_string()))
                .collect(),
        ),
        samplers: per("samplers", &["extras"]),
        images: per("images", &["extras"]),
        skins,
        animations,
        accessors: Vec::new(),
        root: keep(doc, &["extras"], &[]),
        scene: array(doc, "scenes")
            .get(default_scene)
            .and_then(|s| keep(s, &["name", "extras"], &[])),
        asset: doc.get("asset").and_then(|a| keep(a, &["copyright", "extras"], &[])),
        extensions_used: list("extensionsUsed", false),
        extensions_required: list("extensionsRequired", true),
    };
    Ok(Residue {
        textures,
        samplers,
        images,
        material_textures,
        gltf,
        kept_accessors: kept,
    })
}

/// `v`, or nothing when every entry is none (the residue of a scene without extras stays empty).
fn sparse(v: Vec<Option<String>>) -> Vec<Option<String>> {
    if v.iter().all(Option::is_none) {
        Vec::new()
    } else {
        v
    }
}

/// Extension members the typed scene holds in full: a material or texture with no other extension
/// member and no `extras` anywhere is written back from its typed fields alone.
const TYPED_EXTENSIONS: &[(&str, &[&str])] = &[
    ("KHR_materials_transmission", &["transmissionFactor"]),
    ("KHR_materials_ior", &["ior"]),
    ("KHR_materials_emissive_strength", &["emissiveStrength"]),
    ("KHR_texture_transform", &["offset", "rotation", "scale", "texCoord"]),
];

/// Whether `v` (a material or texture) holds anything its typed form does not: `extras`, or an
/// extension (or extension member) at any depth that is not in [`TYPED_EXTENSIONS`].
fn beyond_typed(v: &Value) -> bool {
    match v {
        Value::Object(o) => o.iter().any(|(k, x)| match k.as_str() {
            "extras" => true,
            "extensions" => match x {
                Value::Object(ext) => ext.iter().any(|(name, e)| {
                    let known = TYPED_EXTENSIONS.iter().find(|(n, _)| n == name);
                    match (known, e) {
                        (Some((_, members)), Value::Object(m)) => m.keys().any(|k| !members.contains(&k.as_str())),
                        _ => true,
                    }
                }),
                _ => true,
            },
            _ => beyond_typed(x),
        }),
        Value::Array(a) => a.iter().any(beyond_typed),
        _ => false,
    }
}
