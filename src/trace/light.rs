//! Lights: KHR_lights_punctual point, spot and directional lights (placed by their node, shining down its
//! -Z), and every emissive triangle of every instance as an area light. One distribution over all of them
//! picks the light for next-event estimation in proportion to an estimate of its power (pbrt-v4's power
//! light sampler): `4 pi I` for a point light, `2 pi (1 - (cos_inner + cos_outer) / 2) I` for a spot,
//! `pi R^2 E` for a directional light (`R` the radius of the scene's bounding sphere), `pi A Le` for an
//! emissive triangle (twice that when it emits from both sides), each with the luminance of its colour.
//! The triangles of one connected patch of an emissive primitive instance are one area light
//! ([`LightPatch`]): sampled triangle by triangle (in proportion to power, which for a uniform radiance is
//! the patch sampled by area), sized and left out of the outshining test as a whole.
//!
//! Units are the scene's own: a point light of intensity `I` gives irradiance `I cos / r^2` (no
//! photometric conversion). Spot cones fall off as glTF specifies (squared smoothstep-like ramp between
//! the outer and inner cone cosines); a `range` windows the inverse-square law with
//! `clamp(1 - (d / range)^4, 0, 1)` as the glTF specification recommends.

use glam::{Vec2, Vec3};

use super::sampling::{luminance, uniform_triangle};

/// What a light is.
#[derive(Clone, Debug, PartialEq)]
pub enum LightKind {
    Point {
        position: Vec3,
        intensity: Vec3,
        range: Option<f32>,
    },
    Spot {
        position: Vec3,
        /// Unit direction the spot shines in.
        direction: Vec3,
        intensity: Vec3,
        range: Option<f32>,
        cos_inner: f32,
        cos_outer: f32,
    },
    Directional {
        /// Unit direction the light travels in.
        direction: Vec3,
        irradiance: Vec3,
    },
    Triangle {
        instance: u32,
        face: u32,
        /// The area light it is part of ([`LightPatch`], an index of [`super::ProxyScene::light_patches`]).
        patch: u32,
        /// World-space vertices, in the mesh's vertex order.
        vertices: [Vec3; 3],
        /// Unit front (emitting) normal in world space.
        normal: Vec3,
        area: f32,
        radiance: Vec3,
        two_sided: bool,
    },
    /// One cluster of the environment map ([`super::environment`]), sampled by the scene, which holds
    /// the map.
    Environment {
        cluster: u32,
        /// `sum lum(L) dw` over the cluster.
        power: f32,
    },
}

/// A light of the proxy scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Light {
    pub kind: LightKind,
    /// The node of a punctual light.
    pub node: Option<u32>,
    /// The power estimate that its selection probability is proportional to.
    pub power: f32,
}

/// The geometry of the sampled light, for penumbra estimates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LightShape {
    Point,
    Directional,
    Triangle([Vec3; 3]),
    /// An area light of several triangles ([`LightPatch`]): the covariance of its surface (uniform by
    /// area), as three columns.
    Patch([Vec3; 3]),
    /// A light at infinity seen as a cone of this half-angle (an environment map's cluster).
    Cone(f32),
}

/// One area light made of emissive triangles: a connected patch of one emissive primitive of one
/// instance (paper section 3.4 sizes the penumbra by "the light's primitive"; a panel tessellated into
/// many triangles is one light, not many small ones). Its triangles are the lights `first..end`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LightPatch {
    pub instance: u32,
    pub first: u32,
    pub end: u32,
    /// World-space area.
    pub area: f32,
    /// The covariance of a point uniform on the patch (world space), as three columns.
    pub covariance: [Vec3; 3],
}

/// The area-weighted covariance of the points of these world-space triangles: per triangle
/// `E[x x^T] = (sum v_i v_i^T + s s^T) / 12` with `s = sum v_i`, about the first vertex (so that far
/// coordinates keep their precision), in f64.
pub fn patch_covariance(triangles: impl Iterator<Item = [Vec3; 3]>) -> (f32, [Vec3; 3]) {
    let mut origin = None;
    let (mut area, mut first) = (0.0f64, [0.0f64; 3]);
    let mut second = [[0.0f64; 3]; 3];
    for t in triangles {
        let o = *origin.get_or_insert(t[0]);
        let v = t.map(|p| (p - o).as_dvec3());
        let a = 0.5 * (v[1] - v[0]).cross(v[2] - v[0]).length();
        if !(a.is_finite() && a > 0.0) {
            continue;
        }
        let s = v[0] + v[1] + v[2];
        area += a;
        for i in 0..3 {
            first[i] += a * s[i] / 3.0;
            for j in 0..3 {
                let vv: f64 = v.iter().map(|p| p[i] * p[j]).sum();
                second[i][j] += a * (vv + s[i] * s[j]) / 12.0;
            }
        }
    }
    if area <= 0.0 {
        return (0.0, [Vec3::ZERO; 3]);
    }
    let mean = first.map(|x| x / area);
    let col = |j: usize| {
        Vec3::new(
            (second[0][j] / area - mean[0] * mean[j]) as f32,
            (second[1][j] / area - mean[1] * mean[j]) as f32,
            (second[2][j] / area - mean[2] * mean[j]) as f32,
        )
    };
    (area as f32, [col(0), col(1), col(2)])
}

impl LightShape {
    /// The edge vectors of an area light's primitive (`v1 - v0`, `v2 - v1`, `v0 - v2`); `None` for
    /// punctual lights (whose penumbra size is 0).
    pub fn edges(&self) -> Option<[Vec3; 3]> {
        match *self {
            LightShape::Triangle([a, b, c]) => Some([b - a, c - b, a - c]),
            _ => None,
        }
    }

    /// The light's narrowest width seen along the unit direction `r`: for a triangle its shortest edge
    /// projected onto the plane perpendicular to `r` (ALGORITHM.md section 3.4), for a patch the minor
    /// axis `2 sqrt(3 lambda)` of its covariance projected onto that plane (the full width of a uniform
    /// segment, so a square panel of side `L` seen face-on is `L` wide, as its triangles' edges are); 0
    /// for punctual lights.
    pub fn extent(&self, r: Vec3) -> f32 {
        match *self {
            // A cone's width depends on the distance; `LightShape::penumbra_ratio` sizes it.
            LightShape::Point | LightShape::Directional | LightShape::Cone(_) => 0.0,
            LightShape::Triangle(_) => self
                .edges()
                .map(|edges| {
                    edges
                        .iter()
                        .map(|e| (*e - r * r.dot(*e)).length())
                        .fold(f32::INFINITY, f32::min)
                })
                .unwrap_or(0.0),
            LightShape::Patch([c0, c1, c2]) => {
                let (t, b) = r.normalize_or_zero().any_orthonormal_pair();
                let m = |x: Vec3, y: Vec3| x.x * (c0.dot(y)) + x.y * (c1.dot(y)) + x.z * (c2.dot(y));
                let (a, bb, c) = (m(t, t), m(t, b), m(b, b));
                let h = 0.5 * (a - c);
                let lambda = 0.5 * (a + c) - (h * h + bb * bb).sqrt();
                let w = 2.0 * (3.0 * lambda.max(0.0)).sqrt();
                if w.is_finite() {
                    w
                } else {
                    0.0
                }
            }
        }
    }
}

/// A point sampled on a light, seen from a receiver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LightSample {
    /// Index of the light in [`super::ProxyScene::lights`].
    pub light: u32,
    /// The sampled point `y` (for a directional light, a point outside the scene along `wi`).
    pub point: Vec3,
    /// The light surface's normal at `y`, turned towards the receiver (zero for punctual lights).
    pub normal: Vec3,
    /// Unit direction from the receiver to the light.
    pub wi: Vec3,
    /// Distance from the receiver to `point` (infinite for a directional light).
    pub dist: f32,
    /// Radiance arriving along `wi` divided by the sample's density: `Le cos_l / (d^2 pdf_area pmf)` for an
    /// area light, `I / (d^2 pmf)` or `E / pmf` for punctual lights. Times the receiver's cosine this is the
    /// differential irradiance `dE` before MIS.
    pub incident: Vec3,
    /// Solid-angle density of `wi` including the selection probability (area lights), or the selection
    /// probability alone (punctual lights, `delta`).
    pub pdf: f32,
    pub delta: bool,
    pub shape: LightShape,
}

/// The light distribution: a cumulative table over the lights' powers.
#[derive(Clone, Debug, Default)]
pub struct LightSampler {
    /// `cdf[i]` = sum of the powers of lights `0..i`; one entry more than there are lights.
    cdf: Vec<f64>,
}

impl LightSampler {
    pub fn new(lights: &[Light]) -> LightSampler {
        let mut cdf = Vec::with_capacity(lights.len() + 1);
        let mut acc = 0.0f64;
        cdf.push(0.0);
        for l in lights {
            let p = if l.power.is_finite() && l.power > 0.0 {
                l.power as f64
            } else {
                0.0
            };
            acc += p;
            cdf.push(acc);
        }
        LightSampler { cdf }
    }

    fn total(&self) -> f64 {
        self.cdf.last().copied().unwrap_or(0.0)
    }

    fn weight(&self, i: u32) -> f64 {
        let i = i as usize;
        match (self.cdf.get(i), self.cdf.get(i + 1)) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }

    /// Whether any light has power.
    pub fn is_empty(&self) -> bool {
        self.total() <= 0.0
    }

    /// The summed power of the lights `lo..hi`.
    fn range_weight(&self, (lo, hi): (u32, u32)) -> f64 {
        let n = self.cdf.len().saturating_sub(1);
        let (lo, hi) = ((lo as usize).min(n), (hi as usize).min(n));
        if lo >= hi {
            0.0
        } else {
            self.cdf[hi] - self.cdf[lo]
        }
    }

    /// The probability that the light picked is one of `lo..hi` (one light, or the triangles of one area
    /// light).
    pub fn range_pmf(&self, range: (u32, u32)) -> f32 {
        let total = self.total();
        if total <= 0.0 {
            0.0
        } else {
            (self.range_weight(range) / total) as f32
        }
    }

    /// Selection probability of light `i`, with the lights `exclude = (lo, hi)` (`lo..hi`: one light, or
    /// the triangles of one area light) left out of the distribution.
    pub fn pmf(&self, i: u32, exclude: Option<(u32, u32)>) -> f32 {
        if exclude.is_some_and(|(lo, hi)| (lo..hi).contains(&i)) {
            return 0.0;
        }
        let total = self.total() - exclude.map_or(0.0, |e| self.range_weight(e));
        if total <= 0.0 {
            return 0.0;
        }
        (self.weight(i) / total) as f32
    }

    /// Pick a light with `u` in `[0, 1)`, leaving out the lights `exclude = (lo, hi)`: `(light, pmf)`.
    pub fn sample(&self, u: f32, exclude: Option<(u32, u32)>) -> Option<(u32, f32)> {
        let n = self.cdf.len().saturating_sub(1);
        let w_ex = exclude.map_or(0.0, |e| self.range_weight(e));
        let total = self.total() - w_ex;
        if n == 0 || total <= 0.0 {
            return None;
        }
        let mut x = u.clamp(0.0, 1.0) as f64 * total;
        if let Some((lo, _)) = exclude {
            if x >= self.cdf[(lo as usize).min(n)] {
                x += w_ex;
            }
        }
        // The first light whose interval [cdf[i], cdf[i + 1]) holds x; zero-power lights have empty ones.
        let mut i = self.cdf[1..].partition_point(|&c| c <= x).min(n - 1);
        while i > 0 && self.cdf[i + 1] <= self.cdf[i] {
            i -= 1;
        }
        let i = i as u32;
        let w = self.weight(i);
        if w <= 0.0 || exclude.is_some_and(|(lo, hi)| (lo..hi).contains(&i)) {
            return None;
        }
        Some((i, (w / total) as f32))
    }
}

/// glTF's range window times the inverse-square law.
fn distance_falloff(d2: f32, range: Option<f32>) -> f32 {
    let inv = 1.0 / d2.max(1e-20);
    match range {
        Some(r) if r > 0.0 && r.is_finite() => {
            let x = d2 / (r * r);
            (1.0 - x * x).clamp(0.0, 1.0) * inv
        }
        _ => inv,
    }
}

/// glTF's spot cone attenuation for `cd = cos(angle to the axis)`.
pub fn spot_falloff(cd: f32, cos_inner: f32, cos_outer: f32) -> f32 {
    let scale = 1.0 / (cos_inner - cos_outer).max(1e-3);
    let offset = -cos_outer * scale;
    let a = (cd * scale + offset).clamp(0.0, 1.0);
    a * a
}

impl Light {
    /// Sample a point of this light as seen from `p` (`u` for the position on an area light), with
    /// selection probability `pmf`. `far` gives a distance beyond which nothing in the scene lies (for the
    /// point of a directional light; the other kinds do not ask, so it is not computed per sample).
    pub fn sample(&self, index: u32, p: Vec3, u: Vec2, pmf: f32, far: impl FnOnce() -> f32) -> Option<LightSample> {
        if pmf <= 0.0 {
            return None;
        }
        match self.kind {
            LightKind::Point {
                position,
                intensity,
                range,
            } => {
                let d = position - p;
                let d2 = d.length_squared();
                let dist = d2.sqrt();
                if dist <= 0.0 || !dist.is_finite() {
                    return None;
                }
                Some(LightSample {
                    light: index,
                    point: position,
                    normal: Vec3::ZERO,
                    wi: d / dist,
                    dist,
                    incident: intensity * (distance_falloff(d2, range) / pmf),
                    pdf: pmf,
                    delta: true,
                    shape: LightShape::Point,
                })
            }
            LightKind::Spot {
                position,
                direction,
                intensity,
                range,
                cos_inner,
                cos_outer,
            } => {
                let d = position - p;
                let d2 = d.length_squared();
                let dist = d2.sqrt();
                if dist <= 0.0 || !dist.is_finite() {
                    return None;
                }
                let wi = d / dist;
                let cone = spot_falloff(direction.dot(-wi), cos_inner, cos_outer);
                Some(LightSample {
                    light: index,
                    point: position,
                    normal: Vec3::ZERO,
                    wi,
                    dist,
                    incident: intensity * (cone * distance_falloff(d2, range) / pmf),
                    pdf: pmf,
                    delta: true,
                    shape: LightShape::Point,
                })
            }
            LightKind::Directional { direction, irradiance } => {
                let wi = -direction;
                Some(LightSample {
                    light: index,
                    point: p + wi * far(),
                    normal: Vec3::ZERO,
                    wi,
                    dist: f32::INFINITY,
                    incident: irradiance / pmf,
                    pdf: pmf,
                    delta: true,
                    shape: LightShape::Directional,
                })
            }
            LightKind::Triangle {
                vertices: [a, b, c],
                normal,
                area,
                radiance,
                two_sided,
                ..
            } => {
                if area <= 0.0 {
                    return None;
                }
                let (b1, b2) = uniform_triangle(u);
                let y = a + (b - a) * b1 + (c - a) * b2;
                let d = y - p;
                let d2 = d.length_squared();
                let dist = d2.sqrt();
                if dist <= 0.0 || !dist.is_finite() {
                    return None;
                }
                let wi = d / dist;
                let cos_l = normal.dot(-wi);
                let visible_side = cos_l > 0.0 || (two_sided && cos_l < 0.0);
                let cos_abs = cos_l.abs();
                let pdf = pmf * d2 / (cos_abs * area);
                let incident = if visible_side && pdf.is_finite() && pdf > 0.0 {
                    radiance / pdf
                } else {
                    Vec3::ZERO
                };
                Some(LightSample {
                    light: index,
                    point: y,
                    normal: if cos_l >= 0.0 { normal } else { -normal },
                    wi,
                    dist,
                    incident,
                    pdf: if pdf.is_finite() { pdf } else { 0.0 },
                    delta: false,
                    shape: LightShape::Triangle([a, b, c]),
                })
            }
            // The scene holds the map and samples it (`ProxyScene::sample_direct`).
            LightKind::Environment { .. } => None,
        }
    }

    /// Solid-angle density (without the selection probability) with which [`Self::sample`] produces the
    /// point `y` of an area light seen from `p`. Zero for punctual lights.
    pub fn pdf_area_point(&self, p: Vec3, y: Vec3) -> f32 {
        match self.kind {
            LightKind::Triangle { normal, area, .. } => {
                let d = y - p;
                let d2 = d.length_squared();
                let cos = normal.dot(d).abs() / d2.sqrt();
                if area <= 0.0 || cos <= 0.0 {
                    0.0
                } else {
                    d2 / (cos * area)
                }
            }
            _ => 0.0,
        }
    }
}

/// The power estimate of a light (see the module doc).
pub fn power_of(kind: &LightKind, scene_radius: f32) -> f32 {
    let pi = std::f32::consts::PI;
    let p = match kind {
        LightKind::Point { intensity, .. } => 4.0 * pi * luminance(*intensity),
        LightKind::Spot {
            intensity,
            cos_inner,
            cos_outer,
            ..
        } => 2.0 * pi * (1.0 - 0.5 * (cos_inner + cos_outer)) * luminance(*intensity),
        LightKind::Directional { irradiance, .. } => pi * scene_radius * scene_radius * luminance(*irradiance),
        LightKind::Triangle {
            area,
            radiance,
            two_sided,
            ..
        } => pi * area * luminance(*radiance) * if *two_sided { 2.0 } else { 1.0 },
        LightKind::Environment { power, .. } => pi * scene_radius * scene_radius * *power,
    };
    if p.is_finite() {
        p.max(0.0)
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trace::sampling::Rng;

    fn point(power: f32) -> Light {
        Light {
            kind: LightKind::Point {
                position: Vec3::ZERO,
                intensity: Vec3::ONE,
                range: None,
            },
            node: None,
            power,
        }
    }

    /// The covariance of a patch is that of a uniform point on it: a 2 x 1 rectangle in the plane z = 5 (two
    /// triangles) has variances 4/12 and 1/12 and none across; seen face-on its narrowest width is 1 (the
    /// full width of the short side), edge-on along y it is 0, and a single triangle keeps the paper's
    /// shortest projected edge.
    #[test]
    fn a_patch_is_sized_by_the_covariance_of_its_surface() {
        let p = |x: f32, y: f32| Vec3::new(x, y, 5.0);
        let (area, c) = patch_covariance(
            [
                [p(0.0, 0.0), p(2.0, 0.0), p(2.0, 1.0)],
                [p(0.0, 0.0), p(2.0, 1.0), p(0.0, 1.0)],
            ]
            .into_iter(),
        );
        assert!((area - 2.0).abs() < 1e-6);
        let want = [
            Vec3::new(4.0 / 12.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0 / 12.0, 0.0),
            Vec3::ZERO,
        ];
        for (got, want) in c.iter().zip(want) {
            assert!((*got - want).length() < 1e-6, "{c:?}");
        }
        let shape = LightShape::Patch(c);
        assert!((shape.extent(Vec3::Z) - 1.0).abs() < 1e-5, "{}", shape.extent(Vec3::Z));
        assert!(shape.extent(Vec3::Y).abs() < 1e-3, "{}", shape.extent(Vec3::Y));
        // Seen along x: the 1-wide side and no depth.
        assert!(shape.extent(Vec3::X).abs() < 1e-3);
        // A patch far from the origin keeps its precision.
        let far = |v: Vec3| v + Vec3::splat(1e5);
        let (_, cf) = patch_covariance(
            [
                [far(p(0.0, 0.0)), far(p(2.0, 0.0)), far(p(2.0, 1.0))],
                [far(p(0.0, 0.0)), far(p(2.0, 1.0)), far(p(0.0, 1.0))],
            ]
            .into_iter(),
        );
        assert!((LightShape::Patch(cf).extent(Vec3::Z) - 1.0).abs() < 0.02);
        let tri = LightShape::Triangle([p(0.0, 0.0), p(2.0, 0.0), p(0.0, 1.0)]);
        assert!((tri.extent(Vec3::Z) - 1.0).abs() < 1e-6);
        assert_eq!(LightShape::Point.extent(Vec3::Z), 0.0);
    }

    #[test]
    fn selection_follows_power_and_exclusion() {
        let lights = vec![point(1.0), point(0.0), point(3.0), point(4.0)];
        let s = LightSampler::new(&lights);
        assert!((s.pmf(0, None) - 0.125).abs() < 1e-7);
        assert_eq!(s.pmf(1, None), 0.0);
        assert!((s.pmf(3, Some((2, 3))) - 0.8).abs() < 1e-7);
        assert_eq!(s.pmf(2, Some((2, 3))), 0.0);
        let mut r = Rng::new(1);
        let mut counts = [0u32; 4];
        let mut counts_ex = [0u32; 4];
        for _ in 0..80_000 {
            let (i, p) = s.sample(r.next_f32(), None).unwrap();
            assert_eq!(p, s.pmf(i, None));
            counts[i as usize] += 1;
            let (i, p) = s.sample(r.next_f32(), Some((3, 4))).unwrap();
            assert_eq!(p, s.pmf(i, Some((3, 4))));
            counts_ex[i as usize] += 1;
        }
        assert_eq!(counts[1], 0);
        assert!((counts[2] as f32 / 80_000.0 - 0.375).abs() < 0.01);
        assert_eq!(counts_ex[3], 0);
        assert!((counts_ex[0] as f32 / 80_000.0 - 0.25).abs() < 0.01);
        // A range of lights (the triangles of one area light) leaves them all out.
        assert!((s.pmf(0, Some((1, 4))) - 1.0).abs() < 1e-7);
        for _ in 0..1000 {
            assert_eq!(s.sample(r.next_f32(), Some((1, 4))).unwrap().0, 0);
            assert!(s.sample(r.next_f32(), Some((0, 3))).is_some_and(|(i, _)| i == 3));
        }
        assert!(s.sample(0.0, None).is_some_and(|x| x.0 == 0));
        assert!(s.sample(0.999_999_9, None).is_some_and(|x| x.0 == 3));
        assert!(LightSampler::new(&[]).sample(0.5, None).is_none());
        assert!(LightSampler::new(&[point(2.0)]).sample(0.5, Some((0, 1))).is_none());
    }

    #[test]
    fn spot_cone_falls_off_between_the_cones() {
        let (ci, co) = (0.9f32, 0.8f32);
        assert_eq!(spot_falloff(0.95, ci, co), 1.0);
        assert_eq!(spot_falloff(0.75, ci, co), 0.0);
        assert!((spot_falloff(0.85, ci, co) - 0.25).abs() < 1e-5);
    }

    #[test]
    fn triangle_samples_estimate_the_irradiance_of_a_small_emitter() {
        // A small emitter of area A at distance h straight above: E ~ Le A / h^2.
        let a = 0.01f32;
        let h = 2.0f32;
        let l = Light {
            kind: LightKind::Triangle {
                instance: 0,
                face: 0,
                patch: 0,
                vertices: [
                    Vec3::new(0.0, 0.0, h),
                    Vec3::new(0.0, (2.0 * a).sqrt(), h),
                    Vec3::new((2.0 * a).sqrt(), 0.0, h),
                ],
                normal: -Vec3::Z,
                area: a,
                radiance: Vec3::splat(5.0),
                two_sided: false,
            },
            node: None,
            power: 1.0,
        };
        let mut r = Rng::new(2);
        let mut e = 0.0f64;
        let n = 10_000;
        for _ in 0..n {
            let s = l.sample(0, Vec3::ZERO, r.next_2d(), 1.0, || 100.0).unwrap();
            e += (s.incident.x * s.wi.z) as f64;
            let back = l.pdf_area_point(Vec3::ZERO, s.point);
            assert!((back - s.pdf).abs() <= 1e-3 * s.pdf);
        }
        let want = 5.0 * a / (h * h);
        assert!(((e / n as f64) as f32 - want).abs() < 0.01 * want);
        // Seen from behind, a one-sided emitter gives nothing.
        let s = l
            .sample(0, Vec3::new(0.0, 0.0, 5.0), Vec2::splat(0.3), 1.0, || 100.0)
            .unwrap();
        assert_eq!(s.incident, Vec3::ZERO);
    }
}
