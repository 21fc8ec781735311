//! The memory a glTF document's scene graph will take, estimated before it is parsed.
//!
//! Parsing the JSON builds every node, mesh, material, accessor, ... at once (the `gltf` crate's types),
//! and the importer keeps its own scene graph beside it: a file of a million nodes takes hundreds of MB,
//! however small its geometry. So before parsing, one pass over the JSON with a visitor that keeps
//! nothing counts the entities of each top-level array and every value and string byte below them, and
//! [`Census::bytes`] prices them; the importer refuses a file whose price exceeds `--memory-limit`
//! ([`crate::Error::Memory`]) instead of finding out by running out of memory.

use std::fmt;

use gltf::json;
use serde::de::{DeserializeSeed, Deserializer, IgnoredAny, MapAccess, SeqAccess, Visitor};

/// Counts of one JSON document.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub(super) struct Census {
    pub nodes: u64,
    pub meshes: u64,
    pub materials: u64,
    pub accessors: u64,
    /// Primitives of all meshes.
    pub primitives: u64,
    /// Elements of the other top-level arrays (buffers, views, images, textures, scenes, ...).
    pub others: u64,
    /// Every JSON value inside the top-level arrays (numbers, strings, arrays and objects, keys too).
    pub values: u64,
    /// Bytes of the strings among them.
    pub string_bytes: u64,
}

/// Bytes one JSON value inside an entity costs at most once parsed, beyond the entity's own struct: a
/// `Vec` element, a map entry of the attributes, an extension's fields (measured on generated files:
/// see `tools/gen_many_nodes.py`).
const PER_VALUE: u64 = 24;

/// Heap bytes of one primitive beyond the structs: its attribute map's node and the descriptions of its
/// accessors (measured as above).
const PER_PRIMITIVE_HEAP: usize = 512;

impl Census {
    /// Count `json`; `None` if it is not valid JSON (the parse that follows says why).
    pub(super) fn of(json: &[u8]) -> Option<Census> {
        let mut c = Census::default();
        let mut de = serde_json::Deserializer::from_slice(json);
        de.deserialize_any(Top(&mut c)).ok()?;
        Some(c)
    }

    /// The memory the parsed document and the importer's scene graph take, in bytes: per entity its parsed
    /// struct and, for nodes and materials, the scene's own copy (a node also its share of the checks of
    /// the graph and of where it places a mesh); then every value and string below them.
    pub(super) fn bytes(&self) -> u64 {
        use std::mem::size_of;
        let node = size_of::<json::Node>()
            + size_of::<crate::scene::Node>()
            // Parents and the roots (graph checks), an instance record (placement checks).
            + 2 * size_of::<Option<u32>>()
            + size_of::<(u32, u32, [f32; 12])>();
        // The scene's own mesh records are counted as the meshes begin (`Sink::begin_mesh`).
        let mesh = size_of::<json::Mesh>();
        // The parsed primitive and the importer's (its accessors opened), the writer's record and the
        // metadata's; its attribute map and the accessors' descriptions for messages.
        let primitive = size_of::<json::mesh::Primitive>()
            + size_of::<super::Prim>()
            + 2 * size_of::<crate::store::Primitive>()
            + PER_PRIMITIVE_HEAP;
        let material = size_of::<json::Material>() + size_of::<crate::scene::Material>();
        let accessor = size_of::<json::Accessor>();
        let other = size_of::<json::Texture>()
            .max(size_of::<json::Image>())
            .max(size_of::<json::buffer::View>())
            .max(size_of::<json::Buffer>())
            .max(size_of::<json::Scene>())
            .max(size_of::<json::Camera>())
            .max(size_of::<json::Skin>())
            .max(size_of::<json::Animation>());
        let price = |n: u64, each: usize| n.saturating_mul(each as u64);
        price(self.nodes, node)
            .saturating_add(price(self.meshes, mesh))
            .saturating_add(price(self.primitives, primitive))
            .saturating_add(price(self.materials, material))
            .saturating_add(price(self.accessors, accessor))
            .saturating_add(price(self.others, other))
            .saturating_add(self.values.saturating_mul(PER_VALUE))
            .saturating_add(self.string_bytes.saturating_mul(2))
    }

    /// "1000000 nodes, 1 meshes, ..." for messages.
    pub(super) fn describe(&self) -> String {
        format!(
            "{} nodes, {} meshes with {} primitives, {} materials, {} accessors, {} other entities, {} values",
            self.nodes, self.meshes, self.primitives, self.materials, self.accessors, self.others, self.values
        )
    }
}

/// The top-level object: its arrays' elements are counted by kind, everything below them as values.
struct Top<'c>(&'c mut Census);

impl<'de> Visitor<'de> for Top<'_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a glTF JSON object")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        while let Some(key) = map.next_key::<std::borrow::Cow<'de, str>>()? {
            let c = &mut *self.0;
            let kind = match &*key {
                "nodes" => Kind::Nodes,
                "meshes" => Kind::Meshes,
                "materials" => Kind::Materials,
                "accessors" => Kind::Accessors,
                "asset" | "scene" | "extensionsUsed" | "extensionsRequired" => {
                    map.next_value::<IgnoredAny>()?;
                    continue;
                }
                _ => Kind::Other,
            };
            map.next_value_seed(Entities { c, kind })?;
        }
        Ok(())
    }
}

#[derive(Clone, Copy)]
enum Kind {
    Nodes,
    Meshes,
    Materials,
    Accessors,
    Other,
}

/// A top-level member: an array of entities (or, for `extensions` and `extras`, any value).
struct Entities<'c> {
    c: &'c mut Census,
    kind: Kind,
}

impl<'de> DeserializeSeed<'de> for Entities<'_> {
    type Value = ();

    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Entities<'_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a JSON value")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        let within = match self.kind {
            Kind::Meshes => Within::Mesh,
            _ => Within::Any,
        };
        while seq
            .next_element_seed(Values {
                c: &mut *self.c,
                within,
            })?
            .is_some()
        {
            let n = match self.kind {
                Kind::Nodes => &mut self.c.nodes,
                Kind::Meshes => &mut self.c.meshes,
                Kind::Materials => &mut self.c.materials,
                Kind::Accessors => &mut self.c.accessors,
                Kind::Other => &mut self.c.others,
            };
            *n += 1;
        }
        Ok(())
    }

    fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<(), A::Error> {
        Values::any(self.c).visit_map(map)
    }

    fn visit_bool<E>(self, _: bool) -> Result<(), E> {
        Ok(())
    }

    fn visit_i64<E>(self, _: i64) -> Result<(), E> {
        Ok(())
    }

    fn visit_u64<E>(self, _: u64) -> Result<(), E> {
        Ok(())
    }

    fn visit_f64<E>(self, _: f64) -> Result<(), E> {
        Ok(())
    }

    fn visit_str<E>(self, s: &str) -> Result<(), E> {
        self.c.string_bytes += s.len() as u64;
        Ok(())
    }

    fn visit_unit<E>(self) -> Result<(), E> {
        Ok(())
    }
}

/// What a value below the top level is part of.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Within {
    Any,
    /// A mesh object: its `primitives` are counted.
    Mesh,
    /// A mesh's `primitives` array.
    Primitives,
}

/// Any JSON value below the top level: counted with everything inside it.
struct Values<'c> {
    c: &'c mut Census,
    within: Within,
}

impl<'c> Values<'c> {
    fn any(c: &'c mut Census) -> Values<'c> {
        Values { c, within: Within::Any }
    }
}

impl<'de> DeserializeSeed<'de> for Values<'_> {
    type Value = ();

    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Values<'_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a JSON value")
    }

    fn visit_bool<E>(self, _: bool) -> Result<(), E> {
        self.c.values += 1;
        Ok(())
    }

    fn visit_i64<E>(self, _: i64) -> Result<(), E> {
        self.c.values += 1;
        Ok(())
    }

    fn visit_u64<E>(self, _: u64) -> Result<(), E> {
        self.c.values += 1;
        Ok(())
    }

    fn visit_f64<E>(self, _: f64) -> Result<(), E> {
        self.c.values += 1;
        Ok(())
    }

    fn visit_str<E>(self, s: &str) -> Result<(), E> {
        self.c.values += 1;
        self.c.string_bytes += s.len() as u64;
        Ok(())
    }

    fn visit_unit<E>(self) -> Result<(), E> {
        self.c.values += 1;
        Ok(())
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        self.c.values += 1;
        while seq.next_element_seed(Values::any(&mut *self.c))?.is_some() {
            if self.within == Within::Primitives {
                self.c.primitives += 1;
            }
        }
        Ok(())
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        self.c.values += 1;
        while let Some(key) = map.next_key::<std::borrow::Cow<'de, str>>()? {
            self.c.values += 1;
            self.c.string_bytes += key.len() as u64;
            let within = if self.within == Within::Mesh && key == "primitives" {
                Within::Primitives
            } else {
                Within::Any
            };
            map.next_value_seed(Values {
                c: &mut *self.c,
                within,
            })?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_entities_values_and_strings_and_keeps_nothing() {
        let doc = br#"{"asset":{"version":"2.0"},"scene":0,
            "nodes":[{"mesh":0,"translation":[1,2,3]},{"name":"ab","children":[0]}],
            "meshes":[{"primitives":[{"attributes":{"POSITION":0}}]}],
            "scenes":[{"nodes":[1]}],"extras":{"k":"xyz"}}"#;
        let c = Census::of(doc).unwrap();
        assert_eq!((c.nodes, c.meshes, c.materials, c.accessors, c.others), (2, 1, 0, 0, 1));
        assert_eq!(c.primitives, 1);
        // nodes: 2 objects, keys mesh/translation/name/children (4), 0, [1,2,3] (4), "ab", [0] (2)
        // meshes: object, key, array, object, key, object, key, 0 (8); scenes: object, key, [1] (4);
        // extras: object, key, value (3).
        assert_eq!(c.values, 2 + 4 + 1 + 4 + 1 + 2 + 8 + 4 + 3);
        assert_eq!(
            c.string_bytes,
            "meshtranslationnameabchildren".len() as u64 + 28 + 5 + 4
        );
        assert!(c.bytes() > 2 * std::mem::size_of::<json::Node>() as u64);
        assert_eq!(Census::of(b"{\"nodes\":[}"), None);
    }
}
