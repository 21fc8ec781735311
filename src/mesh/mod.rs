//! One mesh in memory as flat arrays, and the topology the decimator reads from it
//! (design: `/work/shared/design/ALGORITHM.md` sections 2 and 7).
//!
//! [`Mesh`] holds what a geometry file holds (`format/geometry.md`): positions, optional normals and
//! texture coordinates, and triangles, all as flat arrays. It is valid by construction: [`Mesh::new`]
//! checks every index and every position once, so later stages may index without checks and cannot panic
//! on data that came from a file.
//!
//! [`Topology`] is derived from a mesh in named phases over flat arrays (the layout of meshoptimizer's
//! simplifier, not its code):
//! 1. **weld** ([`weld`]): vertices with bit-identical positions (+0 and -0 are one) are one topological
//!    vertex. `remap[v]` is the first referenced vertex of v's position; the vertices of one position are
//!    its *wedges*, linked in a ring (`wedge[v]` is the next wedge of v's position, `wedge[v] == v` for a
//!    position with one vertex).
//! 2. **adjacency**: vertex-to-face lists in CSR form (`offsets`, `faces`) per topological vertex.
//! 3. **classify**: one [`VertexKind`] per topological vertex, decided once from the topology.
//!
//! There is no half-edge object graph: the decimator keeps its own flat working copies.

mod topology;
pub mod weld;

pub use topology::{FanFace, Topology, VertexKind};

use crate::error::{Error, Result};
use crate::store::{MeshReader, Primitive};

/// One triangle mesh. Every index is below the vertex count, the three indices of a triangle differ,
/// positions are finite, and normals and texture coordinates, when present, have one entry per vertex.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    name: String,
    positions: Vec<[f32; 3]>,
    normals: Option<Vec<[f32; 3]>>,
    uvs: Option<Vec<[f32; 2]>>,
    triangles: Vec<[u32; 3]>,
    /// Per vertex, a hash of the attributes the decimator does not read (colours, skin weights, ...;
    /// [`crate::store::Attribute`]), so that vertices differing only in those are not merged.
    extras_key: Option<Vec<u64>>,
}

impl Mesh {
    /// Check and build a mesh. A bad index, a triangle repeating a vertex, a non-finite position or an
    /// attribute array of the wrong length is an [`crate::error::InputError::Mesh`] naming `name` and the first culprit.
    pub fn new(
        name: &str,
        positions: Vec<[f32; 3]>,
        normals: Option<Vec<[f32; 3]>>,
        uvs: Option<Vec<[f32; 2]>>,
        triangles: Vec<[u32; 3]>,
    ) -> Result<Mesh> {
        let v = positions.len();
        if u32::try_from(v).is_err() {
            return Err(Error::mesh(
                name,
                format!("{v} vertices, more than 32-bit indices can name"),
            ));
        }
        if let Some(i) = positions.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(Error::mesh(name, format!("vertex {i} has a non-finite position")));
        }
        if let Some(n) = &normals {
            if n.len() != v {
                return Err(Error::mesh(name, format!("{} normals for {v} vertices", n.len())));
            }
        }
        if let Some(t) = &uvs {
            if t.len() != v {
                return Err(Error::mesh(
                    name,
                    format!("{} texture coordinates for {v} vertices", t.len()),
                ));
            }
        }
        for (i, t) in triangles.iter().enumerate() {
            if t.iter().any(|&x| x as usize >= v) {
                return Err(Error::mesh(
                    name,
                    format!("triangle {i} {t:?} names a vertex past the {v} vertices"),
                ));
            }
            if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
                return Err(Error::mesh(name, format!("triangle {i} {t:?} repeats a vertex")));
            }
        }
        Ok(Mesh {
            name: name.to_string(),
            positions,
            normals,
            uvs,
            triangles,
            extras_key: None,
        })
    }

    /// The mesh with `keys` as its [`Mesh::extras_key`] (one per vertex, else ignored).
    pub fn with_extras_key(mut self, keys: Vec<u64>) -> Mesh {
        if keys.len() == self.positions.len() {
            self.extras_key = Some(keys);
        }
        self
    }

    /// Per vertex, a hash of the attributes the decimator does not read, if the mesh has any.
    pub fn extras_key(&self) -> Option<&[u64]> {
        self.extras_key.as_deref()
    }

    /// Read a whole geometry file of the store (every chunk is checked as it is read).
    pub fn read(reader: &MeshReader) -> Result<Mesh> {
        let meta = reader.meta();
        let normals = if meta.has_normals {
            Some(reader.normals()?)
        } else {
            None
        };
        let uvs = if meta.has_uvs { Some(reader.uvs()?) } else { None };
        let mesh = Mesh::new(&meta.name, reader.positions()?, normals, uvs, reader.triangles()?)?;
        if meta.attributes.is_empty() {
            return Ok(mesh);
        }
        // Every extra attribute's bytes, hashed per vertex (FNV-1a, then mixed), one chunk at a time.
        let mut keys = vec![0xCBF2_9CE4_8422_2325u64; mesh.vertex_count()];
        for (k, a) in meta.attributes.iter().enumerate() {
            let size = a.elem_size();
            reader.for_each_attribute_chunk(k, |first, raw| {
                for (i, e) in raw.chunks_exact(size).enumerate() {
                    if let Some(h) = keys.get_mut(first as usize + i) {
                        for &b in e {
                            *h = (*h ^ b as u64).wrapping_mul(0x0000_0100_0000_01B3);
                        }
                        *h ^= *h >> 29;
                    }
                }
                Ok(())
            })?;
        }
        Ok(mesh.with_extras_key(keys))
    }

    /// The mesh's name (used in error messages).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Positions, one per vertex.
    pub fn positions(&self) -> &[[f32; 3]] {
        &self.positions
    }

    /// Normals, one per vertex, if the mesh has them.
    pub fn normals(&self) -> Option<&[[f32; 3]]> {
        self.normals.as_deref()
    }

    /// Texture coordinates, one per vertex, if the mesh has them.
    pub fn uvs(&self) -> Option<&[[f32; 2]]> {
        self.uvs.as_deref()
    }

    /// Triangles (vertex indices, counter-clockwise front faces).
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// Take the arrays apart: `(positions, normals, uvs, triangles)`.
    #[allow(clippy::type_complexity)]
    pub fn into_parts(
        self,
    ) -> (
        Vec<[f32; 3]>,
        Option<Vec<[f32; 3]>>,
        Option<Vec<[f32; 2]>>,
        Vec<[u32; 3]>,
    ) {
        (self.positions, self.normals, self.uvs, self.triangles)
    }

    /// Whether the mesh is flat-shaded: it has normals, at every corner of every face with an area the
    /// normal is the face's own (within [`FLAT_NORMAL_COS`]), and they split some position into vertices
    /// of different normals, as Blender's default primitives and many CAD exports write them, one vertex
    /// per face corner. (A planar mesh whose normals split nothing is not: its normals are kept.)
    ///
    /// Such normals carry nothing but the geometry, and they split every position into as many vertices
    /// as it has faces, which leaves a decimator no vertex it may move. So the decimator welds a
    /// flat-shaded mesh without its normals (wedges differ only where the texture coordinates do) and
    /// the reduced mesh has no normals: glTF 2.0 (section 3.7.2.1) has the renderer compute flat normals
    /// then, as do OBJ and PLY readers, and meshlight's tracer shades with the face normal. Face normals
    /// are thus the one attribute a reduction recomputes rather than keeps.
    pub fn flat_shaded(&self) -> bool {
        self.faces_flat()
            && weld::duplicate_remap(
                &self.positions,
                None,
                self.uvs.as_deref(),
                self.extras_key.as_deref(),
                &self.triangles,
            )
            .iter()
            .enumerate()
            .any(|(v, &d)| self.normals_differ(v as u32, d))
    }

    /// The first half of [`Mesh::flat_shaded`]: the mesh has normals, and every corner of every face with
    /// an area has the face's own. One pass, no square roots.
    pub(crate) fn faces_flat(&self) -> bool {
        let Some(normals) = &self.normals else {
            return false;
        };
        let cos2 = FLAT_NORMAL_COS * FLAT_NORMAL_COS;
        let mut faces = 0usize;
        for t in &self.triangles {
            let p = |k: usize| glam::Vec3::from(self.positions[t[k] as usize]);
            let n = (p(1) - p(0)).cross(p(2) - p(0));
            let nn = n.length_squared();
            if !(nn > 0.0 && nn.is_finite()) {
                continue;
            }
            for &v in t {
                // cos(c, n) >= FLAT_NORMAL_COS, squared: (c.n)^2 >= cos^2 |c|^2 |n|^2 with c.n > 0.
                let c = glam::Vec3::from(normals[v as usize]);
                let d = c.dot(n);
                if !(d > 0.0 && d * d >= cos2 * c.length_squared() * nn) {
                    return false;
                }
            }
            faces += 1;
        }
        faces > 0
    }

    /// Whether vertices `a` and `b` have different normals (bit for bit).
    pub(crate) fn normals_differ(&self, a: u32, b: u32) -> bool {
        self.normals.as_ref().is_some_and(|n| n[a as usize] != n[b as usize])
    }

    /// The sub-mesh of the vertices in `survivors` (strictly increasing original vertex ids) and the given
    /// triangles, written in original vertex ids and renumbered here. Vertex `i` of the result is
    /// `survivors[i]` with its exact attributes, except that a flat-shaded mesh ([`Mesh::flat_shaded`])
    /// gives a mesh without normals. Used by the decimator and by history replay, so that both produce the
    /// same compact layout.
    pub(crate) fn compact(&self, survivors: &[u32], triangles: &[[u32; 3]]) -> Mesh {
        self.compact_with(survivors, triangles, self.flat_shaded())
    }

    /// [`Mesh::compact`] with [`Mesh::flat_shaded`] already known (`flat`).
    pub(crate) fn compact_with(&self, survivors: &[u32], triangles: &[[u32; 3]], flat: bool) -> Mesh {
        let mut index = vec![u32::MAX; self.positions.len()];
        for (i, &v) in survivors.iter().enumerate() {
            index[v as usize] = i as u32;
        }
        let pick3 = |src: &[[f32; 3]]| survivors.iter().map(|&v| src[v as usize]).collect::<Vec<_>>();
        Mesh {
            name: self.name.clone(),
            positions: pick3(&self.positions),
            normals: if flat { None } else { self.normals.as_deref().map(pick3) },
            uvs: self
                .uvs
                .as_deref()
                .map(|src| survivors.iter().map(|&v| src[v as usize]).collect()),
            extras_key: self
                .extras_key
                .as_deref()
                .map(|src| survivors.iter().map(|&v| src[v as usize]).collect()),
            triangles: triangles
                .iter()
                .map(|t| [index[t[0] as usize], index[t[1] as usize], index[t[2] as usize]])
                .collect(),
        }
    }

    /// Exact component-wise bounds of the positions (zero for an empty mesh).
    pub fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        if self.positions.is_empty() {
            return ([0.0; 3], [0.0; 3]);
        }
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in &self.positions {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        (lo, hi)
    }
}

/// How close to its face's normal a corner normal must be for [`Mesh::flat_shaded`]: cos 2.5 degrees,
/// loose enough for normals written with 6 decimals or quantized to 8 bits (KHR_mesh_quantization),
/// tight enough that a smooth-shaded curved surface (whose vertex normals average several faces) is not
/// taken for flat.
pub const FLAT_NORMAL_COS: f32 = 0.999;

/// The point of triangle `[a, b, c]` nearest to `p` (Ericson, "Real-Time Collision Detection", 5.1.5:
/// by the Voronoi regions of its corners and edges). Used for a triangle's distance from the eye
/// (`trace::primary`) and by the benchmarks' Hausdorff distance (`tools/hausdorff.rs`).
pub fn closest_point_on_triangle(p: glam::DVec3, [a, b, c]: [glam::DVec3; 3]) -> glam::DVec3 {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// The primitives (material ranges) of a mesh after some of its triangles were dropped with the order of
/// the rest kept: `triangle_source[i]` is the original index of output triangle `i` (increasing).
/// Primitives left without triangles are dropped, as [`crate::store::MeshWriter`] does.
pub fn surviving_primitives(primitives: &[Primitive], triangle_source: &[u32]) -> Vec<Primitive> {
    let mut out = Vec::with_capacity(primitives.len());
    let mut at = 0usize;
    for p in primitives {
        let end = p.first_triangle.saturating_add(p.triangle_count);
        let first = at;
        while at < triangle_source.len() && (triangle_source[at] as u64) < end {
            at += 1;
        }
        if at > first {
            out.push(Primitive {
                material: p.material,
                first_triangle: first as u64,
                triangle_count: (at - first) as u64,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The nearest point of a right triangle in each Voronoi region: its corners, its edges and inside.
    #[test]
    fn closest_points_on_a_triangle_by_region() {
        use glam::DVec3;
        let t = [DVec3::ZERO, DVec3::new(2.0, 0.0, 0.0), DVec3::new(0.0, 2.0, 0.0)];
        let at = |x: f64, y: f64, z: f64| closest_point_on_triangle(DVec3::new(x, y, z), t);
        assert_eq!(at(-1.0, -1.0, 3.0), t[0]);
        assert_eq!(at(3.0, -1.0, 0.0), t[1]);
        assert_eq!(at(-0.5, 4.0, 1.0), t[2]);
        assert_eq!(at(1.0, -2.0, 0.5), DVec3::new(1.0, 0.0, 0.0));
        assert_eq!(at(-3.0, 1.5, 0.0), DVec3::new(0.0, 1.5, 0.0));
        assert_eq!(at(2.0, 2.0, -1.0), DVec3::new(1.0, 1.0, 0.0));
        assert_eq!(at(0.5, 0.25, 7.0), DVec3::new(0.5, 0.25, 0.0));
    }

    #[test]
    fn new_checks_everything() {
        let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        assert!(Mesh::new("ok", p.clone(), None, None, vec![[0, 1, 2]]).is_ok());
        let e = Mesh::new("m", p.clone(), None, None, vec![[0, 1, 3]])
            .unwrap_err()
            .to_string();
        assert!(e.contains("'m'") && e.contains("triangle 0"), "{e}");
        assert!(Mesh::new("m", p.clone(), None, None, vec![[0, 1, 1]]).is_err());
        assert!(Mesh::new("m", p.clone(), Some(vec![[0.0; 3]]), None, vec![]).is_err());
        assert!(Mesh::new("m", p.clone(), None, Some(vec![[0.0; 2]; 4]), vec![]).is_err());
        let mut bad = p;
        bad[1][2] = f32::NAN;
        assert!(Mesh::new("m", bad, None, None, vec![]).is_err());
    }

    #[test]
    fn compact_renumbers_and_keeps_attributes() {
        let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]];
        let uv = vec![[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [0.3, 0.0]];
        let m = Mesh::new("q", p, None, Some(uv), vec![[0, 1, 2], [1, 3, 2]]).unwrap();
        let c = m.compact(&[1, 2, 3], &[[1, 3, 2]]);
        assert_eq!(c.positions(), &[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]]);
        assert_eq!(c.uvs().unwrap(), &[[0.1, 0.0], [0.2, 0.0], [0.3, 0.0]]);
        assert_eq!(c.triangles(), &[[0, 2, 1]]);
        assert_eq!(m.bounds(), ([0.0; 3], [1.0, 1.0, 0.0]));
    }

    #[test]
    fn primitives_follow_surviving_triangles() {
        let prims = vec![
            Primitive {
                material: Some(0),
                first_triangle: 0,
                triangle_count: 3,
            },
            Primitive {
                material: Some(1),
                first_triangle: 3,
                triangle_count: 2,
            },
            Primitive {
                material: Some(2),
                first_triangle: 5,
                triangle_count: 4,
            },
        ];
        let out = surviving_primitives(&prims, &[0, 2, 6, 8]);
        assert_eq!(
            out,
            vec![
                Primitive {
                    material: Some(0),
                    first_triangle: 0,
                    triangle_count: 2
                },
                Primitive {
                    material: Some(2),
                    first_triangle: 2,
                    triangle_count: 2
                }
            ]
        );
    }
}
