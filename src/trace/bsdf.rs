//! Materials: the scene's glTF metallic-roughness parameters turned into a BSDF at a hit.
//!
//! The model (glTF 2.0 appendix B, "BRDF implementation", simplified where said):
//! - **Lobe choice per hit.** With probability `transmission * (1 - metallic)` (KHR_materials_transmission
//!   applies to the dielectric part only) the surface acts as a smooth dielectric, otherwise as the opaque
//!   metallic-roughness BRDF. Choosing a lobe with the probability of its weight and then using that
//!   lobe alone is an unbiased estimator of the mixture; next-event estimation and MIS then work on the
//!   chosen lobe.
//! - **Opaque** `f = (1 - F(n.wo)) * (1 - metallic) * base / pi + F(wo.h) * D(h) G2(wo, wi) / (4 |n.wo| |n.wi|)`
//!   with `D` the GGX (Trowbridge-Reitz) distribution, `alpha = max(roughness^2, 1e-3)`, `G2` Smith's
//!   height-correlated masking-shadowing, and Schlick's Fresnel `F(c) = F0 + (f90 - F0)(1 - c)^5` with
//!   `F0 = mix(((ior - 1)/(ior + 1))^2, base, metallic)` (KHR_materials_ior). The diffuse weight uses the
//!   Fresnel of the outgoing direction only, so diffuse and specular never together reflect more than
//!   arrives (the glTF reference mixes with `F(wo.h)`, which can exceed 1 slightly). `f90 =
//!   clamp(50 * max(F0), 0, 1)` (Karis, "Real Shading in Unreal Engine 4", 2013): an F0 of zero (ior 1)
//!   means no specular at all, so `metallic = 0, ior = 1` is an exact Lambertian.
//!   Sampling picks the specular lobe with probability `lum(F(n.wo)) / (lum(F) + lum(diffuse part))`
//!   (kept in [0.1, 0.9] when both lobes exist), samples visible normals (Heitz, "Sampling the GGX
//!   Distribution of Visible Normals", JCGT 2018) or the cosine-weighted hemisphere, and reports the
//!   mixture density, so MIS sees the real density of the direction.
//! - **Mirror**: `metallic >= 0.99` and `roughness < 0.01` is a perfect (delta) reflector with Schlick
//!   Fresnel, without the alpha floor.
//! - **Smooth dielectric** (delta): exact Fresnel reflectance of the interface with relative index `ior`
//!   (entering on the front face, leaving on the back, by the geometric normal); reflection or refraction
//!   is chosen with probability `R`, refraction is tinted by the base colour and carries the `1 / eta^2`
//!   radiance scaling (Veach 1997, section 5.2). Rough transmission is rendered as smooth.
//! - Surfaces are two-sided for scattering (the normals are turned to the side the path arrives from).
//!   Textures (base colour, emission, normal maps) and alpha coverage are applied before a BSDF is made,
//!   by the proxy scene ([`super::maps`]). A primitive without a material is a diffuse grey 0.8.

use glam::{Vec2, Vec3};

use super::sampling::{cosine_hemisphere, luminance, Frame};
use crate::scene::Material as SceneMaterial;

const INV_PI: f32 = std::f32::consts::FRAC_1_PI;
const ALPHA_MIN: f32 = 1e-3;

/// A material prepared for shading (parameters clamped to their valid ranges).
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    pub base: Vec3,
    pub metallic: f32,
    pub roughness: f32,
    pub transmission: f32,
    pub ior: f32,
    /// Emitted radiance (`emissive * emissive_strength`).
    pub emission: Vec3,
    /// Emits from both sides (otherwise from the front, counter-clockwise, side only).
    pub double_sided: bool,
}

fn finite_or(x: f32, d: f32) -> f32 {
    if x.is_finite() {
        x
    } else {
        d
    }
}

impl Material {
    /// From the scene's material; NaN and out-of-range values are clamped.
    pub fn from_scene(m: &SceneMaterial) -> Material {
        let c = |x: f32| finite_or(x, 0.0).clamp(0.0, 1.0);
        let strength = finite_or(m.emissive_strength, 1.0).max(0.0);
        let e = |x: f32| (finite_or(x, 0.0).max(0.0) * strength).min(f32::MAX);
        Material {
            base: Vec3::new(c(m.base_color[0]), c(m.base_color[1]), c(m.base_color[2])),
            metallic: c(m.metallic),
            roughness: c(m.roughness),
            transmission: c(m.transmission),
            ior: finite_or(m.ior, 1.5).clamp(1.0, 10.0),
            emission: Vec3::new(e(m.emissive[0]), e(m.emissive[1]), e(m.emissive[2])),
            double_sided: m.double_sided,
        }
    }

    /// The material of a primitive without one: diffuse grey.
    pub fn default_diffuse() -> Material {
        Material {
            base: Vec3::splat(0.8),
            metallic: 0.0,
            roughness: 1.0,
            transmission: 0.0,
            ior: 1.5,
            emission: Vec3::ZERO,
            double_sided: true,
        }
    }

    /// Whether it emits.
    pub fn is_emissive(&self) -> bool {
        self.emission.max_element() > 0.0
    }

    /// Emitted radiance towards `wo` from a surface whose front normal is `n_front`.
    pub fn emitted(&self, n_front: Vec3, wo: Vec3) -> Vec3 {
        if self.double_sided || n_front.dot(wo) > 0.0 {
            self.emission
        } else {
            Vec3::ZERO
        }
    }

    fn f0(&self) -> Vec3 {
        let d = ((self.ior - 1.0) / (self.ior + 1.0)).powi(2);
        Vec3::splat(d).lerp(self.base, self.metallic)
    }
}

/// The lobe chosen at a hit.
#[derive(Clone, Copy, Debug)]
enum Lobe {
    Opaque {
        /// The diffuse term `(1 - F(n.wo)) (1 - metallic) base / pi`, which depends on `wo` alone.
        diffuse: Vec3,
        /// Smith's `Lambda(wo)`, `G1(wo) = 1 / (1 + Lambda(wo))` and `1 / (4 |n.wo|)`: the specular terms that
        /// depend on `wo` alone, so that the specular value and density of an evaluation take one division instead of four.
        lambda_o: f32,
        g1_o: f32,
        inv_4o: f32,
        f0: Vec3,
        f90: f32,
        alpha: f32,
        p_spec: f32,
    },
    Mirror {
        f0: Vec3,
        f90: f32,
    },
    Glass {
        /// Relative index of refraction across the surface in the direction of transmission from `wo`.
        eta: f32,
        tint: Vec3,
    },
}

/// A BSDF at one hit, in the frame of the shading normal turned towards `wo`, for that `wo`: what depends on
/// `wo` alone is computed once, not at every evaluation (each vertex evaluates it for its light sample
/// and for its own sampled direction).
#[derive(Clone, Copy, Debug)]
pub struct Bsdf {
    frame: Frame,
    /// The direction back along the arriving ray, in world space and in `frame`.
    wo: Vec3,
    o: Vec3,
    /// Geometric normal on the side of `wo`.
    ng: Vec3,
    lobe: Lobe,
}

/// A sampled direction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BsdfSample {
    /// The new direction (unit, away from the surface).
    pub wi: Vec3,
    /// BSDF value times `|cos|` with the shading normal; for a delta lobe the discrete mass of the branch
    /// taken (Fresnel reflectance, transmittance, ...).
    pub f_cos: Vec3,
    /// Density of `wi` (solid angle) over the whole chosen lobe; for a delta lobe the discrete probability
    /// of the branch taken.
    pub pdf: f32,
    /// `f_cos / pdf`: what the path throughput is multiplied by.
    pub weight: Vec3,
    pub delta: bool,
    /// Refraction through the surface (relative index `eta`; 1 for reflection).
    pub transmission: bool,
    pub eta: f32,
}

#[inline]
fn schlick(f0: Vec3, f90: f32, c: f32) -> Vec3 {
    let m = (1.0 - c.clamp(0.0, 1.0)).powi(5);
    f0 + (Vec3::splat(f90) - f0) * m
}

/// Exact Fresnel reflectance of a dielectric interface; `eta = n_t / n_i`, `cos_i >= 0`.
pub fn fresnel_dielectric(cos_i: f32, eta: f32) -> f32 {
    let cos_i = cos_i.clamp(0.0, 1.0);
    let sin2_t = (1.0 - cos_i * cos_i) / (eta * eta);
    if sin2_t >= 1.0 {
        return 1.0;
    }
    let cos_t = (1.0 - sin2_t).max(0.0).sqrt();
    let r_par = (eta * cos_i - cos_t) / (eta * cos_i + cos_t);
    let r_perp = (cos_i - eta * cos_t) / (cos_i + eta * cos_t);
    0.5 * (r_par * r_par + r_perp * r_perp)
}

#[inline]
fn ggx_d(h: Vec3, alpha: f32) -> f32 {
    let a2 = alpha * alpha;
    let c2 = h.z * h.z;
    let d = c2 * (a2 - 1.0) + 1.0;
    a2 * INV_PI / (d * d)
}

#[inline]
fn smith_lambda(w: Vec3, alpha: f32) -> f32 {
    let c2 = w.z * w.z;
    if c2 <= 0.0 {
        return f32::INFINITY;
    }
    let t2 = (1.0 - c2).max(0.0) / c2;
    0.5 * ((1.0 + alpha * alpha * t2).sqrt() - 1.0)
}

/// Heitz 2018: a visible normal for `wo` (local, `wo.z > 0`).
fn sample_vndf(wo: Vec3, alpha: f32, u: Vec2) -> Vec3 {
    let vh = Vec3::new(alpha * wo.x, alpha * wo.y, wo.z).normalize();
    let lensq = vh.x * vh.x + vh.y * vh.y;
    let t1 = if lensq > 0.0 {
        Vec3::new(-vh.y, vh.x, 0.0) / lensq.sqrt()
    } else {
        Vec3::X
    };
    let t2 = vh.cross(t1);
    let r = u.x.sqrt();
    let phi = std::f32::consts::TAU * u.y;
    let p1 = r * phi.cos();
    let mut p2 = r * phi.sin();
    let s = 0.5 * (1.0 + vh.z);
    p2 = (1.0 - s) * (1.0 - p1 * p1).max(0.0).sqrt() + s * p2;
    let nh = t1 * p1 + t2 * p2 + vh * (1.0 - p1 * p1 - p2 * p2).max(0.0).sqrt();
    Vec3::new(alpha * nh.x, alpha * nh.y, nh.z.max(1e-7)).normalize()
}

#[inline]
fn reflect(w: Vec3, n: Vec3) -> Vec3 {
    2.0 * w.dot(n) * n - w
}

impl Bsdf {
    /// The BSDF at a hit. `ng_front` is the unit geometric front normal, `ns` the unit shading normal (same
    /// side as `ng_front` or not; it is turned), `wo` the unit direction back along the arriving ray, and
    /// `u_lobe` a uniform number that picks the lobe.
    pub fn new(m: &Material, ng_front: Vec3, ns: Vec3, wo: Vec3, u_lobe: f32) -> Bsdf {
        let front = ng_front.dot(wo) >= 0.0;
        let ng = if front { ng_front } else { -ng_front };
        let mut n = if ns.dot(ng) < 0.0 { -ns } else { ns };
        if n.dot(wo) <= 1e-6 || !n.is_finite() {
            n = ng;
        }
        let frame = Frame::from_normal(n);
        let o = frame.to_local(wo);
        let p_glass = m.transmission * (1.0 - m.metallic);
        let lobe = if p_glass > 0.0 && u_lobe < p_glass {
            Lobe::Glass {
                eta: if front { m.ior } else { 1.0 / m.ior },
                tint: m.base,
            }
        } else {
            let f0 = m.f0();
            let f90 = (50.0 * f0.max_element()).clamp(0.0, 1.0);
            if m.metallic >= 0.99 && m.roughness < 0.01 {
                Lobe::Mirror { f0, f90 }
            } else {
                let diffuse = m.base * (1.0 - m.metallic);
                let fo = schlick(f0, f90, o.z);
                let ws = luminance(fo);
                let wd = luminance((Vec3::ONE - fo) * diffuse);
                let alpha = (m.roughness * m.roughness).max(ALPHA_MIN);
                let p_spec = if ws <= 0.0 {
                    0.0
                } else if wd <= 0.0 {
                    1.0
                } else {
                    (ws / (ws + wd)).clamp(0.1, 0.9)
                };
                let lambda_o = smith_lambda(o, alpha);
                Lobe::Opaque {
                    diffuse: (Vec3::ONE - fo) * diffuse * INV_PI,
                    lambda_o,
                    g1_o: 1.0 / (1.0 + lambda_o),
                    inv_4o: 0.25 / o.z,
                    f0,
                    f90,
                    alpha,
                    p_spec,
                }
            }
        };
        Bsdf { frame, wo, o, ng, lobe }
    }

    /// The shading normal in use (turned towards `wo`).
    pub fn normal(&self) -> Vec3 {
        self.frame.z
    }

    /// The geometric normal turned towards `wo`.
    pub fn geometric_normal(&self) -> Vec3 {
        self.ng
    }

    /// Whether the chosen lobe is a delta distribution (no light sampling possible).
    pub fn is_delta(&self) -> bool {
        !matches!(self.lobe, Lobe::Opaque { .. })
    }

    /// BSDF value (without the cosine) for light arriving along `wi` and leaving along the `wo` it was made
    /// for, and the density with which [`Self::sample`] picks `wi`. Zero for delta lobes and for directions
    /// below the surface.
    pub fn eval(&self, wi: Vec3) -> (Vec3, f32) {
        let Lobe::Opaque {
            diffuse,
            lambda_o,
            g1_o,
            inv_4o,
            f0,
            f90,
            alpha,
            p_spec,
        } = self.lobe
        else {
            return (Vec3::ZERO, 0.0);
        };
        if wi.dot(self.ng) <= 0.0 {
            return (Vec3::ZERO, 0.0);
        }
        let o = self.o;
        let i = self.frame.to_local(wi);
        if o.z <= 0.0 || i.z <= 0.0 {
            return (Vec3::ZERO, 0.0);
        }
        let mut f = diffuse;
        let mut pdf = (1.0 - p_spec) * i.z * INV_PI;
        if p_spec > 0.0 {
            let h = (o + i).normalize_or_zero();
            if h.z > 0.0 {
                let d = ggx_d(h, alpha);
                let li = smith_lambda(i, alpha);
                // `D G2 / (4 |n.wo| |n.wi|)` with `G2 = 1 / (1 + Lambda(wo) + Lambda(wi))`, in one division.
                let fr = schlick(f0, f90, o.dot(h));
                f += fr * (d * inv_4o / ((1.0 + lambda_o + li) * i.z));
                pdf += p_spec * g1_o * d * inv_4o;
            }
        }
        (f, pdf)
    }

    /// Sample a direction. `u` drives the lobe's own warp (its first coordinate is reused to choose
    /// between diffuse and specular, and between reflection and refraction). `None` when the sample is
    /// absorbed (a direction below the surface, or a black lobe); its estimate is zero.
    pub fn sample(&self, u: Vec2) -> Option<BsdfSample> {
        let (wo, o) = (self.wo, self.o);
        if o.z <= 0.0 {
            return None;
        }
        match self.lobe {
            Lobe::Opaque { p_spec, alpha, .. } => {
                let i = if u.x < p_spec {
                    let u2 = Vec2::new(u.x / p_spec, u.y);
                    let h = sample_vndf(o, alpha, u2);
                    reflect(o, h)
                } else {
                    let u2 = Vec2::new(((u.x - p_spec) / (1.0 - p_spec)).min(1.0 - f32::EPSILON), u.y);
                    cosine_hemisphere(u2)
                };
                if i.z <= 0.0 {
                    return None;
                }
                let wi = self.frame.to_world(i).normalize();
                let (f, pdf) = self.eval(wi);
                if pdf <= 0.0 || !pdf.is_finite() {
                    return None;
                }
                let f_cos = f * i.z;
                if f_cos.max_element() <= 0.0 {
                    return None;
                }
                Some(BsdfSample {
                    wi,
                    f_cos,
                    pdf,
                    weight: f_cos / pdf,
                    delta: false,
                    transmission: false,
                    eta: 1.0,
                })
            }
            Lobe::Mirror { f0, f90 } => {
                let wi = reflect(wo, self.frame.z);
                if wi.dot(self.ng) <= 0.0 {
                    return None;
                }
                let fr = schlick(f0, f90, o.z);
                Some(BsdfSample {
                    wi,
                    f_cos: fr,
                    pdf: 1.0,
                    weight: fr,
                    delta: true,
                    transmission: false,
                    eta: 1.0,
                })
            }
            Lobe::Glass { eta, tint } => {
                let n = self.frame.z;
                let cos_i = o.z;
                let r = fresnel_dielectric(cos_i, eta);
                if u.x < r {
                    let wi = reflect(wo, n);
                    if wi.dot(self.ng) <= 0.0 {
                        return None;
                    }
                    Some(BsdfSample {
                        wi,
                        f_cos: Vec3::splat(r),
                        pdf: r,
                        weight: Vec3::ONE,
                        delta: true,
                        transmission: false,
                        eta: 1.0,
                    })
                } else {
                    let sin2_t = (1.0 - cos_i * cos_i) / (eta * eta);
                    let cos_t = (1.0 - sin2_t).max(0.0).sqrt();
                    let wi = (-wo / eta + (cos_i / eta - cos_t) * n).normalize();
                    if wi.dot(self.ng) >= 0.0 {
                        return None;
                    }
                    let t = 1.0 - r;
                    let f_cos = tint * (t / (eta * eta));
                    Some(BsdfSample {
                        wi,
                        f_cos,
                        pdf: t,
                        weight: tint / (eta * eta),
                        delta: true,
                        transmission: true,
                        eta,
                    })
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trace::sampling::Rng;

    fn mat(base: f32, metallic: f32, roughness: f32, ior: f32) -> Material {
        Material {
            base: Vec3::splat(base),
            metallic,
            roughness,
            transmission: 0.0,
            ior,
            emission: Vec3::ZERO,
            double_sided: false,
        }
    }

    /// Directional albedo by sampling (the estimator the path tracer uses).
    fn albedo(b: &Bsdf, n: usize) -> Vec3 {
        let mut r = Rng::new(9);
        let mut sum = Vec3::ZERO;
        for _ in 0..n {
            if let Some(s) = b.sample(r.next_2d()) {
                sum += s.weight;
            }
        }
        sum / n as f32
    }

    #[test]
    fn lambertian_with_ior_one_is_exact() {
        let m = mat(0.6, 0.0, 1.0, 1.0);
        let wo = Vec3::new(0.3, 0.1, 0.9).normalize();
        let b = Bsdf::new(&m, Vec3::Z, Vec3::Z, wo, 0.5);
        let wi = Vec3::new(-0.5, 0.2, 0.7).normalize();
        let (f, pdf) = b.eval(wi);
        assert!((f - Vec3::splat(0.6 / std::f32::consts::PI)).abs().max_element() < 1e-6);
        assert!((pdf - wi.z / std::f32::consts::PI).abs() < 1e-6);
        let s = b.sample(Vec2::new(0.3, 0.7)).unwrap();
        assert!((s.weight - Vec3::splat(0.6)).abs().max_element() < 1e-5);
    }

    #[test]
    fn sampled_weights_agree_with_eval_and_pdf() {
        let mut r = Rng::new(3);
        for &(base, metal, rough) in &[(0.8, 0.0, 0.5), (0.9, 1.0, 0.3), (0.5, 0.5, 0.05), (0.7, 0.0, 1.0)] {
            let m = mat(base, metal, rough, 1.5);
            let wo = Vec3::new(0.4, -0.2, 0.8).normalize();
            let b = Bsdf::new(&m, Vec3::Z, Vec3::Z, wo, 0.5);
            for _ in 0..200 {
                let Some(s) = b.sample(r.next_2d()) else {
                    continue;
                };
                let (f, pdf) = b.eval(s.wi);
                assert!((pdf - s.pdf).abs() <= 1e-4 * pdf.max(1.0));
                let w = f * s.wi.z / pdf;
                assert!((w - s.weight).abs().max_element() <= 1e-4 * w.max_element().max(1.0));
            }
        }
    }

    #[test]
    fn pdf_integrates_to_at_most_one_and_albedo_is_sane() {
        // Integrate the pdf and the albedo over the hemisphere by uniform sampling: the pdf integral must be
        // ~1 (the sampler covers the hemisphere), the albedo at most 1, and the sampling estimator must
        // agree with the integral. Uniform sampling is too noisy for sharp lobes, which are only checked
        // against 1.
        let mut r = Rng::new(4);
        for &(base, metal, rough) in &[
            (1.0, 0.0, 0.5),
            (1.0, 1.0, 0.4),
            (1.0, 0.0, 1.0),
            (1.0, 0.3, 0.35),
            (1.0, 1.0, 0.1),
        ] {
            let sharp = rough < 0.3;
            let m = mat(base, metal, rough, 1.5);
            for &c in &[0.9f32, 0.5, 0.15] {
                let wo = Vec3::new((1.0 - c * c).sqrt(), 0.0, c);
                let b = Bsdf::new(&m, Vec3::Z, Vec3::Z, wo, 0.5);
                let n = 200_000;
                let (mut ip, mut ia) = (0.0f64, 0.0f64);
                for _ in 0..n {
                    let u = r.next_2d();
                    let z = u.x;
                    let s = (1.0 - z * z).max(0.0).sqrt();
                    let phi = std::f32::consts::TAU * u.y;
                    let wi = Vec3::new(s * phi.cos(), s * phi.sin(), z);
                    let (f, pdf) = b.eval(wi);
                    ip += pdf as f64;
                    ia += (luminance(f) * z) as f64;
                }
                let ip = ip / n as f64 * std::f64::consts::TAU;
                let ia = ia / n as f64 * std::f64::consts::TAU;
                let sa = luminance(albedo(&b, 50_000)) as f64;
                let case = format!("{base} {metal} {rough} {c}");
                assert!(sa < 1.01, "sampled albedo {sa} ({case})");
                if sharp {
                    continue;
                }
                assert!(ip < 1.03, "pdf integral {ip} ({case})");
                assert!(ia < 1.02, "albedo {ia} ({case})");
                assert!(
                    (sa - ia).abs() < 0.03 + 0.03 * ia,
                    "sampled {sa} vs integrated {ia} ({case})"
                );
            }
        }
    }

    #[test]
    fn mirror_and_glass_are_delta_and_lossless() {
        let m = mat(1.0, 1.0, 0.0, 1.5);
        let wo = Vec3::new(0.6, 0.0, 0.8);
        let b = Bsdf::new(&m, Vec3::Z, Vec3::Z, wo, 0.5);
        assert!(b.is_delta());
        let s = b.sample(Vec2::new(0.2, 0.3)).unwrap();
        assert!((s.wi - Vec3::new(-0.6, 0.0, 0.8)).length() < 1e-6);
        assert_eq!(s.weight, Vec3::ONE);
        assert_eq!(b.eval(s.wi).0, Vec3::ZERO);

        let mut g = mat(1.0, 0.0, 0.0, 1.5);
        g.transmission = 1.0;
        let wo = Vec3::Z;
        let b = Bsdf::new(&g, Vec3::Z, Vec3::Z, wo, 0.5);
        assert!(b.is_delta());
        let r = fresnel_dielectric(1.0, 1.5);
        assert!((r - 0.04).abs() < 1e-6);
        let refl = b.sample(Vec2::new(0.01, 0.5)).unwrap();
        assert!(!refl.transmission && (refl.wi - Vec3::Z).length() < 1e-6);
        let refr = b.sample(Vec2::new(0.5, 0.5)).unwrap();
        assert!(refr.transmission && (refr.wi + Vec3::Z).length() < 1e-6);
        assert!((refr.weight - Vec3::splat(1.0 / 2.25)).abs().max_element() < 1e-6);
        // From the back side the relative index is inverted, and grazing light is totally reflected.
        let wo = Vec3::new(0.9, 0.0, -0.435_889_9).normalize();
        let b = Bsdf::new(&g, Vec3::Z, Vec3::Z, wo, 0.5);
        let s = b.sample(Vec2::new(0.99, 0.5)).unwrap();
        assert!(!s.transmission, "total internal reflection expected");
    }

    #[test]
    fn emission_is_one_sided_unless_double_sided() {
        let mut m = mat(0.5, 0.0, 1.0, 1.5);
        m.emission = Vec3::splat(2.0);
        assert_eq!(m.emitted(Vec3::Z, Vec3::Z), Vec3::splat(2.0));
        assert_eq!(m.emitted(Vec3::Z, -Vec3::Z), Vec3::ZERO);
        m.double_sided = true;
        assert_eq!(m.emitted(Vec3::Z, -Vec3::Z), Vec3::splat(2.0));
    }

    #[test]
    fn scene_materials_are_sanitised() {
        let s = SceneMaterial {
            base_color: [f32::NAN, 2.0, -1.0, 1.0],
            metallic: f32::INFINITY,
            roughness: -3.0,
            ior: 0.5,
            emissive: [1.0, f32::NAN, 0.0],
            emissive_strength: 3.0,
            ..Default::default()
        };
        let m = Material::from_scene(&s);
        assert_eq!(m.base, Vec3::new(0.0, 1.0, 0.0));
        assert_eq!(m.metallic, 0.0);
        assert_eq!(m.roughness, 0.0);
        assert_eq!(m.ior, 1.0);
        assert_eq!(m.emission, Vec3::new(3.0, 0.0, 0.0));
    }
}
