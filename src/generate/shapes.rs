//! Procedural meshes with normals and texture coordinates: uv-sphere, seeded "blob" (a sphere displaced
//! by a smooth [`WaveField`]), torus, box, subdivided plane and a single quad.
//!
//! Conventions follow glTF 2.0 (§3.7.2.1 meshes, §3.8 coordinate system): +Y up, right-handed, metres,
//! counter-clockwise front faces, texture coordinate (0, 0) at the top left. Every surface is a grid of
//! vertices with the seam and pole vertices repeated, so each vertex has one texture coordinate.
//!
//! A shape is generated straight into a [`GeomSink`] in batches of [`CHUNK_ELEMENTS`] elements, so a
//! mesh of any resolution is never held whole in memory: the [`MeshWriter`] sink keeps one chunk per
//! stream, and [`MeshData`] collects everything for tests and small meshes.

use std::f32::consts::{PI, TAU};

use glam::Vec3;

use super::noise::WaveField;
use crate::error::{Error, Result};
use crate::store::{MeshWriter, CHUNK_ELEMENTS};

/// A procedural mesh in its local frame.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// A sphere centred at the origin; `segments` around the Y axis, `rings` from pole to pole.
    UvSphere { radius: f32, segments: u32, rings: u32 },
    /// A uv-sphere whose radius is scaled by `1 + f(direction)` with `f` the smooth seeded field of
    /// amplitude `amplitude`; different seeds give different meshes.
    Blob {
        radius: f32,
        segments: u32,
        rings: u32,
        seed: u64,
        amplitude: f32,
    },
    /// A torus around the Y axis (lying flat on the XZ plane), centred at the origin.
    Torus {
        major_radius: f32,
        minor_radius: f32,
        major_segments: u32,
        minor_segments: u32,
    },
    /// An axis-aligned box centred at the origin, each face a grid of `subdivisions`² quads.
    Box { size: [f32; 3], subdivisions: u32 },
    /// A plane in XZ at y = 0 facing +Y (a floor), `size` = (x extent, z extent), `subdivisions`² quads.
    Plane { size: [f32; 2], subdivisions: u32 },
    /// One quad in XZ at y = 0 facing -Y (an area light shining down), `size` = (x extent, z extent).
    Quad { size: [f32; 2] },
}

/// Where generated geometry goes. The generator sends all vertices first, then the triangles, and calls
/// `begin_primitive` before the first triangle of each primitive.
pub trait GeomSink {
    /// Append vertices; the three slices have the same length.
    fn vertices(&mut self, positions: &[[f32; 3]], normals: &[[f32; 3]], uvs: &[[f32; 2]]) -> Result<()>;
    /// Append triangles.
    fn triangles(&mut self, triangles: &[[u32; 3]]) -> Result<()>;
    /// Start a primitive with `material`.
    fn begin_primitive(&mut self, material: Option<u32>) -> Result<()>;
}

impl GeomSink for MeshWriter {
    fn vertices(&mut self, positions: &[[f32; 3]], normals: &[[f32; 3]], uvs: &[[f32; 2]]) -> Result<()> {
        self.push_positions(positions)?;
        self.push_normals(normals)?;
        self.push_uvs(uvs)
    }

    fn triangles(&mut self, triangles: &[[u32; 3]]) -> Result<()> {
        self.push_triangles(triangles)
    }

    fn begin_primitive(&mut self, material: Option<u32>) -> Result<()> {
        MeshWriter::begin_primitive(self, material);
        Ok(())
    }
}

/// A whole mesh in memory (for tests and for checking small scenes).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MeshData {
    pub positions: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    pub uvs: Vec<[f32; 2]>,
    pub triangles: Vec<[u32; 3]>,
    /// `(first triangle, material)` of each primitive.
    pub primitives: Vec<(u64, Option<u32>)>,
}

impl GeomSink for MeshData {
    fn vertices(&mut self, positions: &[[f32; 3]], normals: &[[f32; 3]], uvs: &[[f32; 2]]) -> Result<()> {
        self.positions.extend_from_slice(positions);
        self.normals.extend_from_slice(normals);
        self.uvs.extend_from_slice(uvs);
        Ok(())
    }

    fn triangles(&mut self, triangles: &[[u32; 3]]) -> Result<()> {
        self.triangles.extend_from_slice(triangles);
        Ok(())
    }

    fn begin_primitive(&mut self, material: Option<u32>) -> Result<()> {
        self.primitives.push((self.triangles.len() as u64, material));
        Ok(())
    }
}

/// Raw bytes of a mesh with normals and texture coordinates as glTF stores it uncompressed: `f32`
/// positions, normals and uvs (32 B per vertex) and `u32` indices (12 B per triangle).
pub fn raw_bytes(vertices: u64, triangles: u64) -> u64 {
    vertices.saturating_mul(32).saturating_add(triangles.saturating_mul(12))
}

impl Shape {
    /// Number of vertices the shape generates.
    pub fn vertex_count(&self) -> u64 {
        match *self {
            Shape::UvSphere { segments, rings, .. } | Shape::Blob { segments, rings, .. } => {
                2 + (segments as u64 + 1) * (rings as u64 - 1)
            }
            Shape::Torus {
                major_segments,
                minor_segments,
                ..
            } => (major_segments as u64 + 1) * (minor_segments as u64 + 1),
            Shape::Box { subdivisions, .. } => 6 * (subdivisions as u64 + 1).pow(2),
            Shape::Plane { subdivisions, .. } => (subdivisions as u64 + 1).pow(2),
            Shape::Quad { .. } => 4,
        }
    }

    /// Number of triangles the shape generates (the pole rows of a sphere have one triangle per segment).
    pub fn triangle_count(&self) -> u64 {
        match *self {
            Shape::UvSphere { segments, rings, .. } | Shape::Blob { segments, rings, .. } => {
                2 * segments as u64 * (rings as u64).saturating_sub(1)
            }
            Shape::Torus {
                major_segments,
                minor_segments,
                ..
            } => 2 * major_segments as u64 * minor_segments as u64,
            Shape::Box { subdivisions, .. } => 12 * (subdivisions as u64).pow(2),
            Shape::Plane { subdivisions, .. } => 2 * (subdivisions as u64).pow(2),
            Shape::Quad { .. } => 2,
        }
    }

    /// [`raw_bytes`] of the shape.
    pub fn raw_bytes(&self) -> u64 {
        raw_bytes(self.vertex_count(), self.triangle_count())
    }

    /// Radius of a sphere around the local origin that holds the whole shape.
    pub fn bounding_radius(&self) -> f32 {
        match *self {
            Shape::UvSphere { radius, .. } => radius,
            Shape::Blob { radius, amplitude, .. } => radius * (1.0 + amplitude.abs()),
            Shape::Torus {
                major_radius,
                minor_radius,
                ..
            } => major_radius + minor_radius,
            Shape::Box { size, .. } => 0.5 * Vec3::from_array(size).length(),
            Shape::Plane { size, .. } | Shape::Quad { size } => 0.5 * (size[0].hypot(size[1])),
        }
    }

    /// Check the resolution: enough segments for a closed surface, and few enough vertices for `u32`
    /// indices.
    pub fn check(&self) -> Result<()> {
        let bad = |msg: String| Err(Error::usage(format!("{self:?}: {msg}")));
        match *self {
            Shape::UvSphere { segments, rings, .. } | Shape::Blob { segments, rings, .. } => {
                if segments < 3 || rings < 2 {
                    return bad("a sphere needs at least 3 segments and 2 rings".into());
                }
            }
            Shape::Torus {
                major_segments,
                minor_segments,
                ..
            } => {
                if major_segments < 3 || minor_segments < 3 {
                    return bad("a torus needs at least 3 segments each way".into());
                }
            }
            Shape::Box { subdivisions, .. } | Shape::Plane { subdivisions, .. } => {
                if subdivisions < 1 {
                    return bad("needs at least 1 subdivision".into());
                }
            }
            Shape::Quad { .. } => {}
        }
        let v = self.vertex_count();
        if v > u32::MAX as u64 {
            return bad(format!("{v} vertices do not fit 32-bit indices"));
        }
        Ok(())
    }

    /// Generate the shape into `sink`. `primitives` lists `(first triangle, material)` in increasing order
    /// of first triangle, the first at 0; empty means one primitive without material.
    pub fn generate(&self, sink: &mut dyn GeomSink, primitives: &[(u64, Option<u32>)]) -> Result<()> {
        self.check()?;
        let default = [(0, None)];
        let prims = if primitives.is_empty() {
            &default[..]
        } else {
            primitives
        };
        let mut e = Emitter::new(sink, prims);
        match *self {
            Shape::UvSphere {
                radius,
                segments,
                rings,
            } => sphere(&mut e, segments, rings, |d| (d * radius, d))?,
            Shape::Blob {
                radius,
                segments,
                rings,
                seed,
                amplitude,
            } => {
                let field = WaveField::new(seed, amplitude);
                sphere(&mut e, segments, rings, |d| {
                    // For P(d) = r(d) d on the unit sphere, the normal is r d - grad_t r (the tangential
                    // part of the gradient), so displaced normals are exact, not finite differences.
                    let (f, g) = field.eval(d);
                    let r = radius * (1.0 + f);
                    let g = g * radius;
                    let gt = g - d * g.dot(d);
                    (d * r, (d * r - gt).normalize_or(d))
                })?
            }
            Shape::Torus {
                major_radius,
                minor_radius,
                major_segments,
                minor_segments,
            } => torus(&mut e, major_radius, minor_radius, major_segments, minor_segments)?,
            Shape::Box { size, subdivisions } => {
                let s = Vec3::from_array(size);
                for (n, u, v) in BOX_FACES {
                    grid_face(&mut e, subdivisions, n, u, v, s * 0.5, s)?;
                }
                e.end_vertices()?;
                for f in 0..6 {
                    grid_face_triangles(&mut e, f * (subdivisions + 1).pow(2), subdivisions)?;
                }
            }
            Shape::Plane { size, subdivisions } => {
                let s = Vec3::new(size[0], 0.0, size[1]);
                grid_face(&mut e, subdivisions, Vec3::Y, Vec3::X, Vec3::NEG_Z, Vec3::ZERO, s)?;
                e.end_vertices()?;
                grid_face_triangles(&mut e, 0, subdivisions)?;
            }
            Shape::Quad { size } => {
                let s = Vec3::new(size[0], 0.0, size[1]);
                grid_face(&mut e, 1, Vec3::NEG_Y, Vec3::X, Vec3::Z, Vec3::ZERO, s)?;
                e.end_vertices()?;
                grid_face_triangles(&mut e, 0, 1)?;
            }
        }
        e.finish()
    }

    /// The whole mesh in memory.
    pub fn to_mesh_data(&self, primitives: &[(u64, Option<u32>)]) -> Result<MeshData> {
        let mut m = MeshData::default();
        self.generate(&mut m, primitives)?;
        Ok(m)
    }
}

/// Box faces as (outward normal, u axis, v axis) with u x v = normal, so that a grid traversed
/// counter-clockwise in (u, v) faces outward.
const BOX_FACES: [(Vec3, Vec3, Vec3); 6] = [
    (Vec3::X, Vec3::NEG_Z, Vec3::Y),
    (Vec3::NEG_X, Vec3::Z, Vec3::Y),
    (Vec3::Y, Vec3::X, Vec3::NEG_Z),
    (Vec3::NEG_Y, Vec3::X, Vec3::Z),
    (Vec3::Z, Vec3::X, Vec3::Y),
    (Vec3::NEG_Z, Vec3::NEG_X, Vec3::Y),
];

/// Batches vertices and triangles into chunk-sized pieces and opens primitives at their first triangle.
struct Emitter<'a> {
    sink: &'a mut dyn GeomSink,
    positions: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    uvs: Vec<[f32; 2]>,
    triangles: Vec<[u32; 3]>,
    primitives: &'a [(u64, Option<u32>)],
    next_primitive: usize,
    triangle_count: u64,
}

impl<'a> Emitter<'a> {
    fn new(sink: &'a mut dyn GeomSink, primitives: &'a [(u64, Option<u32>)]) -> Emitter<'a> {
        Emitter {
            sink,
            positions: Vec::with_capacity(CHUNK_ELEMENTS),
            normals: Vec::with_capacity(CHUNK_ELEMENTS),
            uvs: Vec::with_capacity(CHUNK_ELEMENTS),
            triangles: Vec::new(),
            primitives,
            next_primitive: 0,
            triangle_count: 0,
        }
    }

    fn vertex(&mut self, p: Vec3, n: Vec3, uv: [f32; 2]) -> Result<()> {
        self.positions.push(p.to_array());
        self.normals.push(n.to_array());
        self.uvs.push(uv);
        if self.positions.len() == CHUNK_ELEMENTS {
            self.flush_vertices()?;
        }
        Ok(())
    }

    fn flush_vertices(&mut self) -> Result<()> {
        if !self.positions.is_empty() {
            self.sink.vertices(&self.positions, &self.normals, &self.uvs)?;
            self.positions.clear();
            self.normals.clear();
            self.uvs.clear();
        }
        Ok(())
    }

    /// All vertices are out: free their buffers before the triangles need theirs.
    fn end_vertices(&mut self) -> Result<()> {
        self.flush_vertices()?;
        self.positions = Vec::new();
        self.normals = Vec::new();
        self.uvs = Vec::new();
        self.triangles.reserve(CHUNK_ELEMENTS);
        Ok(())
    }

    fn triangle(&mut self, a: u32, b: u32, c: u32) -> Result<()> {
        while let Some(&(first, material)) = self.primitives.get(self.next_primitive) {
            if first > self.triangle_count {
                break;
            }
            self.flush_triangles()?;
            self.sink.begin_primitive(material)?;
            self.next_primitive += 1;
        }
        self.triangles.push([a, b, c]);
        self.triangle_count += 1;
        if self.triangles.len() == CHUNK_ELEMENTS {
            self.flush_triangles()?;
        }
        Ok(())
    }

    fn flush_triangles(&mut self) -> Result<()> {
        if !self.triangles.is_empty() {
            self.sink.triangles(&self.triangles)?;
            self.triangles.clear();
        }
        Ok(())
    }

    fn finish(mut self) -> Result<()> {
        self.flush_vertices()?;
        self.flush_triangles()
    }
}

/// A sphere-topology grid: `surface(direction)` gives the position and unit normal for a unit direction.
fn sphere(e: &mut Emitter, segments: u32, rings: u32, surface: impl Fn(Vec3) -> (Vec3, Vec3)) -> Result<()> {
    // One vertex per pole (texture u = 0.5), and the seam column doubled for the texture's wrap. Poles
    // split into one wedge per segment, as some exporters write them, leave wedges that each lie on one
    // triangle and can never collapse, which stalls any decimator long before its target.
    let pole = |e: &mut Emitter, d: Vec3, v: f32| {
        let (p, n) = surface(d);
        e.vertex(p, n, [0.5, v])
    };
    pole(e, Vec3::Y, 0.0)?;
    for iy in 1..rings {
        let v = iy as f32 / rings as f32;
        let (sin_t, cos_t) = (v * PI).sin_cos();
        for ix in 0..=segments {
            let u = ix as f32 / segments as f32;
            let (sin_p, cos_p) = if ix == segments {
                (0.0, 1.0)
            } else {
                (u * TAU).sin_cos()
            };
            let d = Vec3::new(-cos_p * sin_t, cos_t, sin_p * sin_t);
            let (p, n) = surface(d);
            e.vertex(p, n, [u, v])?;
        }
    }
    pole(e, Vec3::NEG_Y, 1.0)?;
    e.end_vertices()?;
    let row = segments + 1;
    let bottom = 1 + (rings - 1) * row;
    // Vertex (iy, ix) of the full grid; the pole rows collapse to their one vertex.
    let at = |iy: u32, ix: u32| match iy {
        0 => 0,
        _ if iy == rings => bottom,
        _ => 1 + (iy - 1) * row + ix,
    };
    for iy in 0..rings {
        for ix in 0..segments {
            let a = at(iy, ix + 1);
            let b = at(iy, ix);
            let c = at(iy + 1, ix);
            let d = at(iy + 1, ix + 1);
            if iy != 0 {
                e.triangle(a, b, d)?;
            }
            if iy != rings - 1 {
                e.triangle(b, c, d)?;
            }
        }
    }
    Ok(())
}

fn torus(e: &mut Emitter, major: f32, minor: f32, major_segments: u32, minor_segments: u32) -> Result<()> {
    for j in 0..=minor_segments {
        let v = j as f32 / minor_segments as f32;
        let (sin_v, cos_v) = if j == minor_segments {
            (0.0, 1.0)
        } else {
            (v * TAU).sin_cos()
        };
        for i in 0..=major_segments {
            let u = i as f32 / major_segments as f32;
            let (sin_u, cos_u) = if i == major_segments {
                (0.0, 1.0)
            } else {
                (u * TAU).sin_cos()
            };
            let radial = Vec3::new(cos_u, 0.0, -sin_u);
            let n = radial * cos_v + Vec3::Y * sin_v;
            e.vertex(radial * major + n * minor, n, [u, v])?;
        }
    }
    e.end_vertices()?;
    let row = major_segments + 1;
    for j in 1..=minor_segments {
        for i in 1..=major_segments {
            let a = row * j + i - 1;
            let b = row * (j - 1) + i - 1;
            let c = row * (j - 1) + i;
            let d = row * j + i;
            e.triangle(a, b, d)?;
            e.triangle(b, c, d)?;
        }
    }
    Ok(())
}

/// The vertices of one grid face: centre `n * half`, spanning `u` and `v` scaled component-wise by `size`.
fn grid_face(e: &mut Emitter, subdivisions: u32, n: Vec3, u: Vec3, v: Vec3, half: Vec3, size: Vec3) -> Result<()> {
    let centre = n * half;
    for b in 0..=subdivisions {
        let t = b as f32 / subdivisions as f32;
        for a in 0..=subdivisions {
            let s = a as f32 / subdivisions as f32;
            let p = centre + (u * (s - 0.5) + v * (t - 0.5)) * size;
            e.vertex(p, n, [s, 1.0 - t])?;
        }
    }
    Ok(())
}

fn grid_face_triangles(e: &mut Emitter, base: u32, subdivisions: u32) -> Result<()> {
    let row = subdivisions + 1;
    for b in 0..subdivisions {
        for a in 0..subdivisions {
            let i0 = base + b * row + a;
            let i1 = i0 + 1;
            let i2 = i1 + row;
            let i3 = i0 + row;
            e.triangle(i0, i1, i2)?;
            e.triangle(i0, i2, i3)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_shapes() -> Vec<Shape> {
        vec![
            Shape::UvSphere {
                radius: 2.0,
                segments: 8,
                rings: 5,
            },
            Shape::Blob {
                radius: 1.0,
                segments: 8,
                rings: 5,
                seed: 3,
                amplitude: 0.2,
            },
            Shape::Torus {
                major_radius: 1.0,
                minor_radius: 0.25,
                major_segments: 6,
                minor_segments: 4,
            },
            Shape::Box {
                size: [1.0, 2.0, 3.0],
                subdivisions: 2,
            },
            Shape::Plane {
                size: [4.0, 2.0],
                subdivisions: 3,
            },
            Shape::Quad { size: [1.0, 1.0] },
        ]
    }

    fn v(a: [f32; 3]) -> Vec3 {
        Vec3::from_array(a)
    }

    #[test]
    fn exact_counts() {
        let want = [
            (2 + 9 * 4, 2 * 8 * 4),
            (2 + 9 * 4, 64),
            (7 * 5, 2 * 6 * 4),
            (6 * 9, 12 * 4),
            (16, 18),
            (4, 2),
        ];
        for (shape, (nv, nt)) in small_shapes().iter().zip(want) {
            let m = shape.to_mesh_data(&[]).unwrap();
            assert_eq!((m.positions.len(), m.triangles.len()), (nv, nt), "{shape:?}");
            assert_eq!(shape.vertex_count(), nv as u64);
            assert_eq!(shape.triangle_count(), nt as u64);
            assert_eq!(m.normals.len(), nv);
            assert_eq!(m.uvs.len(), nv);
            assert_eq!(m.primitives, vec![(0, None)]);
            assert!(m.triangles.iter().flatten().all(|&i| (i as usize) < nv));
            assert!(m.triangles.iter().all(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2]));
            assert!(m.uvs.iter().flatten().all(|c| (0.0..=1.0).contains(c)));
            let r = shape.bounding_radius();
            assert!(m.positions.iter().all(|&p| v(p).length() <= r * 1.0001), "{shape:?}");
        }
    }

    #[test]
    fn sphere_normals_are_unit_and_outward() {
        let m = small_shapes()[0].to_mesh_data(&[]).unwrap();
        for (p, n) in m.positions.iter().zip(&m.normals) {
            let (p, n) = (v(*p), v(*n));
            assert!((n.length() - 1.0).abs() < 1e-6);
            assert!((p.length() - 2.0).abs() < 1e-5);
            assert!((n - p / 2.0).length() < 1e-6);
        }
    }

    #[test]
    fn normals_are_unit_and_faces_wind_counter_clockwise_outward() {
        for shape in small_shapes() {
            let m = shape.to_mesh_data(&[]).unwrap();
            for n in &m.normals {
                assert!((v(*n).length() - 1.0).abs() < 1e-5, "{shape:?}");
            }
            for t in &m.triangles {
                let [a, b, c] = t.map(|i| v(m.positions[i as usize]));
                let face = (b - a).cross(c - a);
                assert!(face.length() > 1e-7, "{shape:?}: zero-area triangle {t:?}");
                // The face normal agrees with the vertex normals (all shapes are convex enough locally).
                let vn = t.iter().map(|&i| v(m.normals[i as usize])).sum::<Vec3>();
                assert!(face.dot(vn) > 0.0, "{shape:?}: triangle {t:?} winds inward");
            }
        }
        let plane = small_shapes()[4].to_mesh_data(&[]).unwrap();
        assert!(plane.normals.iter().all(|&n| n == [0.0, 1.0, 0.0]));
        let quad = small_shapes()[5].to_mesh_data(&[]).unwrap();
        assert!(quad.normals.iter().all(|&n| n == [0.0, -1.0, 0.0]));
    }

    #[test]
    fn blob_normals_match_the_surface_and_seeds_differ() {
        let shape = Shape::Blob {
            radius: 1.0,
            segments: 64,
            rings: 32,
            seed: 5,
            amplitude: 0.2,
        };
        let m = shape.to_mesh_data(&[]).unwrap();
        // Away from the poles, the analytic normal is close to the normal of the fine mesh's faces.
        let mut worst: f32 = 1.0;
        for t in &m.triangles {
            let [a, b, c] = t.map(|i| v(m.positions[i as usize]));
            let face = (b - a).cross(c - a).normalize();
            let n = v(m.normals[t[0] as usize]);
            worst = worst.min(face.dot(n));
        }
        assert!(worst > 0.9, "worst alignment {worst}");
        let radii: Vec<f32> = m.positions.iter().map(|&p| v(p).length()).collect();
        assert!(radii.iter().all(|r| (0.8 - 1e-5..=1.2 + 1e-5).contains(r)));
        assert!(radii.iter().any(|r| (r - 1.0).abs() > 0.05), "blob is not displaced");
        let other = Shape::Blob {
            radius: 1.0,
            segments: 64,
            rings: 32,
            seed: 6,
            amplitude: 0.2,
        };
        assert_ne!(other.to_mesh_data(&[]).unwrap().positions, m.positions);
        assert_eq!(shape.to_mesh_data(&[]).unwrap(), m);
    }

    #[test]
    fn primitives_split_where_asked() {
        let shape = &small_shapes()[2];
        let m = shape.to_mesh_data(&[(0, Some(0)), (24, Some(1))]).unwrap();
        assert_eq!(m.primitives, vec![(0, Some(0)), (24, Some(1))]);
    }

    #[test]
    fn large_meshes_are_batched() {
        struct Count(usize, usize, u64);
        impl GeomSink for Count {
            fn vertices(&mut self, p: &[[f32; 3]], _: &[[f32; 3]], _: &[[f32; 2]]) -> Result<()> {
                assert!(p.len() <= CHUNK_ELEMENTS);
                self.0 = self.0.max(p.len());
                self.2 += p.len() as u64;
                Ok(())
            }
            fn triangles(&mut self, t: &[[u32; 3]]) -> Result<()> {
                assert!(t.len() <= CHUNK_ELEMENTS);
                self.1 = self.1.max(t.len());
                Ok(())
            }
            fn begin_primitive(&mut self, _: Option<u32>) -> Result<()> {
                Ok(())
            }
        }
        let shape = Shape::Plane {
            size: [1.0, 1.0],
            subdivisions: 400,
        };
        let mut c = Count(0, 0, 0);
        shape.generate(&mut c, &[]).unwrap();
        assert_eq!((c.0, c.1, c.2), (CHUNK_ELEMENTS, CHUNK_ELEMENTS, 401 * 401));
    }

    #[test]
    fn bad_resolutions_are_errors() {
        let bad = [
            Shape::UvSphere {
                radius: 1.0,
                segments: 2,
                rings: 2,
            },
            Shape::Torus {
                major_radius: 1.0,
                minor_radius: 0.1,
                major_segments: 3,
                minor_segments: 2,
            },
            Shape::Plane {
                size: [1.0, 1.0],
                subdivisions: 0,
            },
            Shape::UvSphere {
                radius: 1.0,
                segments: 70_000,
                rings: 70_000,
            },
        ];
        for s in bad {
            assert!(s.to_mesh_data(&[]).is_err(), "{s:?}");
        }
    }
}
