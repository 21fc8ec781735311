//! What a material's textures do to the tracer (issue 13: "the path tracer sees what the renderer will
//! see"), per glTF 2.0 section 3.9:
//!
//! - `baseColorTexture` (sRGB) times `baseColorFactor` times the vertex colour `COLOR_0` (gathered from
//!   the originals through the proxy's sources) is the albedo; the texture's alpha times the factor's is the
//!   coverage. `alphaMode` MASK is a cut-out: a ray passes where alpha < `alphaCutoff` (0.5 by default),
//!   for camera rays, shadow rays and the silhouette test alike, so alpha-masked foliage casts the shadow of
//!   its texture, not of its card. BLEND is stochastic transparency (Enderton et al., "Stochastic
//!   Transparency", I3D 2010): a ray stops with probability alpha, decided by a hash of the ray and the
//!   face, so the estimate is unbiased and deterministic. OPAQUE ignores alpha, as glTF says.
//! - `emissiveTexture` (sRGB) scales the emissive factor, where a path hits the emitter and in next-event
//!   estimation (light selection still weighs the triangle by its factor).
//! - `normalTexture` perturbs the shading normal in the tangent frame of the triangle's texture
//!   coordinates (`T = dp/du`, `B = dp/dv'` with `v' = 1 - v`, MikkTSpace's orientation), scaled by
//!   `normalTexture.scale`.
//!
//! Maps on `TEXCOORD_0` read the proxy's texture coordinates; maps on `TEXCOORD_1` (lightmaps, detail
//! maps) read the originals' second set, gathered through the proxy's sources. A map on another set is
//! traced with its factor alone, and said so.
//! - `metallicRoughnessTexture` (linear) scales roughness by its green and metalness by its blue channel.
//! - `occlusionTexture` is not read: it bakes the occlusion a path tracer computes.

use glam::{Vec2, Vec3, Vec4};

use super::texture::{Encoding, TexSampler, UvTransform};
use crate::scene::{AlphaMode, Material as SceneMaterial, Scene, TextureRef};

/// How a surface stops rays (glTF `alphaMode`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Coverage {
    #[default]
    Opaque,
    /// A cut-out: rays stop where alpha >= the cutoff.
    Mask(f32),
    /// Stochastic transparency: rays stop with probability alpha.
    Blend,
}

/// One texture as a material uses it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TexMap {
    /// The scene's image index.
    pub image: u32,
    pub sampler: TexSampler,
    pub transform: UvTransform,
    /// `normalTexture.scale`; 1 for the others.
    pub scale: f32,
    /// The texture coordinate set, 0 or 1.
    pub set: u8,
}

/// A material's maps as the tracer applies them.
#[derive(Clone, Debug, PartialEq)]
pub struct MaterialMaps {
    pub base_color: Option<TexMap>,
    pub metallic_roughness: Option<TexMap>,
    pub emissive: Option<TexMap>,
    pub normal: Option<TexMap>,
    pub coverage: Coverage,
    /// `baseColorFactor.a`.
    pub alpha: f32,
}

impl Default for MaterialMaps {
    fn default() -> Self {
        MaterialMaps {
            base_color: None,
            metallic_roughness: None,
            emissive: None,
            normal: None,
            coverage: Coverage::Opaque,
            alpha: 1.0,
        }
    }
}

impl MaterialMaps {
    /// The maps of material `index`; what the tracer cannot apply is said in `notes`.
    pub fn from_scene(scene: &Scene, index: usize, m: &SceneMaterial, notes: &mut Vec<String>) -> MaterialMaps {
        let name = m.name.clone().unwrap_or_else(|| format!("material {index}"));
        let mut map = |slot: &str, r: &Option<TextureRef>| -> Option<TexMap> {
            let r = r.as_ref()?;
            let set = r.transform.as_ref().and_then(|t| t.tex_coord).unwrap_or(r.tex_coord);
            if set > 1 {
                notes.push(format!(
                    "{name}: its {slot} reads TEXCOORD_{set}; the tracer reads TEXCOORD_0 and TEXCOORD_1, so \
                     importance sees the {slot}'s factor alone"
                ));
                return None;
            }
            let t = scene.textures.get(r.texture as usize)?;
            let image = t.source?;
            Some(TexMap {
                image,
                sampler: TexSampler::from_scene(t.sampler.and_then(|s| scene.samplers.get(s as usize))),
                transform: UvTransform::from_scene(r.transform.as_ref()),
                scale: if r.scale.is_finite() { r.scale } else { 1.0 },
                set: set as u8,
            })
        };
        let base_color = map("baseColorTexture", &m.base_color_texture);
        let metallic_roughness = map("metallicRoughnessTexture", &m.metallic_roughness_texture);
        let emissive = map("emissiveTexture", &m.emissive_texture);
        let normal = map("normalTexture", &m.normal_texture);
        let alpha = if m.base_color[3].is_finite() {
            m.base_color[3].clamp(0.0, 1.0)
        } else {
            1.0
        };
        let coverage = match m.alpha_mode {
            AlphaMode::Opaque => Coverage::Opaque,
            AlphaMode::Mask => Coverage::Mask(m.alpha_cutoff.filter(|c| c.is_finite()).unwrap_or(0.5)),
            AlphaMode::Blend => Coverage::Blend,
        };
        // A cut-out or blend that is everywhere opaque needs no test per hit.
        let coverage = match coverage {
            Coverage::Mask(c) if base_color.is_none() && alpha >= c => Coverage::Opaque,
            Coverage::Blend if base_color.is_none() && alpha >= 1.0 => Coverage::Opaque,
            c => c,
        };
        MaterialMaps {
            base_color,
            metallic_roughness,
            emissive,
            normal,
            coverage,
            alpha,
        }
    }

    /// Whether any of it reads texture coordinate set `set`.
    pub fn uses_set(&self, set: u8) -> bool {
        self.images().any(|(m, _)| m.set == set)
    }

    /// Whether rays may pass through it.
    pub fn is_cutout(&self) -> bool {
        self.coverage != Coverage::Opaque
    }

    /// Every image it reads, with how.
    pub fn images(&self) -> impl Iterator<Item = (TexMap, Encoding)> + '_ {
        [
            (self.base_color, Encoding::Srgb),
            (self.metallic_roughness, Encoding::Linear),
            (self.emissive, Encoding::Srgb),
            (self.normal, Encoding::Linear),
        ]
        .into_iter()
        .filter_map(|(m, e)| m.map(|m| (m, e)))
    }
}

/// A number in `[0, 1)` from a ray and a face: the stochastic-transparency decision, the same on every
/// thread and every run (SplitMix64's finaliser over the bits).
#[inline]
pub fn coverage_hash(origin: Vec3, dir: Vec3, instance: u32, face: u32) -> f32 {
    let mut h = (origin.x.to_bits() as u64) ^ ((origin.y.to_bits() as u64) << 21) ^ ((origin.z.to_bits() as u64) << 42);
    h ^= (dir.x.to_bits() as u64).rotate_left(7)
        ^ (dir.y.to_bits() as u64).rotate_left(29)
        ^ (dir.z.to_bits() as u64).rotate_left(51);
    h ^= ((instance as u64) << 32) | face as u64;
    h = (h ^ (h >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    h ^= h >> 31;
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// The perturbed shading normal from a normal-map texel `t` (linear, `[0, 1]`), the interpolated normal
/// `ns` and the triangle's texture tangents `dp_du`, `dp_dv` (world space, `v` glTF's).
pub fn perturb(ns: Vec3, dp_du: Vec3, dp_dv: Vec3, t: Vec4, scale: f32) -> Vec3 {
    let tangent = (dp_du - ns * ns.dot(dp_du)).normalize_or_zero();
    if tangent == Vec3::ZERO {
        return ns;
    }
    // glTF's green channel points up the image, that is towards decreasing v.
    let up = -dp_dv;
    let sign = if ns.cross(tangent).dot(up) < 0.0 { -1.0 } else { 1.0 };
    let bitangent = ns.cross(tangent) * sign;
    let x = (2.0 * t.x - 1.0) * scale;
    let y = (2.0 * t.y - 1.0) * scale;
    let z = 2.0 * t.z - 1.0;
    let n = (tangent * x + bitangent * y + ns * z).normalize_or_zero();
    if n == Vec3::ZERO {
        ns
    } else {
        n
    }
}

/// Texture-space derivatives of a triangle: `(dp/du, dp/dv)` from its positions and texture coordinates;
/// zero when the texture coordinates are degenerate.
pub fn uv_tangents(p: [Vec3; 3], uv: [Vec2; 3]) -> (Vec3, Vec3) {
    let (e1, e2) = (p[1] - p[0], p[2] - p[0]);
    let (d1, d2) = (uv[1] - uv[0], uv[2] - uv[0]);
    let det = d1.x * d2.y - d1.y * d2.x;
    if det.abs() < 1e-20 || !det.is_finite() {
        return (Vec3::ZERO, Vec3::ZERO);
    }
    let r = 1.0 / det;
    ((e1 * d2.y - e2 * d1.y) * r, (e2 * d1.x - e1 * d2.x) * r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_coverage_hash_is_uniform_enough_to_be_a_probability() {
        let mut below = 0;
        let n = 20_000;
        for i in 0..n {
            let o = Vec3::new(i as f32 * 0.001, 0.5, -(i as f32) * 0.37);
            if coverage_hash(o, Vec3::Y, 3, i) < 0.25 {
                below += 1;
            }
        }
        let f = below as f64 / n as f64;
        assert!((f - 0.25).abs() < 0.015, "{f}");
        assert_eq!(
            coverage_hash(Vec3::ONE, Vec3::X, 1, 2),
            coverage_hash(Vec3::ONE, Vec3::X, 1, 2)
        );
    }

    #[test]
    fn a_flat_normal_texel_keeps_the_normal_and_a_tilted_one_tilts_along_the_tangent() {
        let ns = Vec3::Z;
        let (du, dv) = uv_tangents(
            [Vec3::ZERO, Vec3::X, Vec3::Y],
            [Vec2::new(0.0, 1.0), Vec2::new(1.0, 1.0), Vec2::new(0.0, 0.0)],
        );
        assert!(
            (du - Vec3::X).length() < 1e-6 && (dv + Vec3::Y).length() < 1e-6,
            "{du} {dv}"
        );
        let flat = perturb(ns, du, dv, Vec4::new(0.5, 0.5, 1.0, 1.0), 1.0);
        assert!((flat - ns).length() < 1e-6);
        // +X in the texel tilts towards the tangent (+u), +Y towards the image's top (-v here is +Y).
        let tx = perturb(ns, du, dv, Vec4::new(1.0, 0.5, 0.5, 1.0), 1.0);
        assert!((tx - Vec3::X).length() < 1e-6, "{tx}");
        let ty = perturb(ns, du, dv, Vec4::new(0.5, 1.0, 0.5, 1.0), 1.0);
        assert!((ty - Vec3::Y).length() < 1e-6, "{ty}");
    }
}
