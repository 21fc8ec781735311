//! Random streams and the sampling routines of the path tracer.
//!
//! The random stream of one camera sample depends only on `(seed, iteration, pixel)` (ARCHITECTURE.md,
//! "Determinism"): [`Rng::for_sample`] hashes the key with the SplitMix64 finaliser (Steele, Lea, Flood,
//! "Fast splittable pseudorandom number generators", OOPSLA 2014) and the stream is SplitMix64 from that
//! state. No state is shared between samples, so the image does not depend on the thread count or on the
//! order in which tiles are traced.
//!
//! Warps follow pbrt-v4 (Pharr, Jakob, Humphreys, "Physically Based Rendering", 4th ed., ch. A.5): the
//! concentric disk for cosine-weighted hemisphere sampling, the square-root warp for uniform triangle
//! sampling; the orthonormal basis is Duff et al., "Building an Orthonormal Basis, Revisited" (JCGT 2017).

use glam::{Vec2, Vec3};

const GOLDEN_GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;

/// The SplitMix64 finaliser: a bijective 64-bit mix.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A counter-based random stream (SplitMix64).
#[derive(Clone, Debug)]
pub struct Rng {
    state: u64,
}

impl Rng {
    /// A stream from an explicit state.
    pub fn new(state: u64) -> Rng {
        Rng { state: mix64(state) }
    }

    /// The stream of one camera sample: a function of `(seed, iteration, pixel)` only.
    pub fn for_sample(seed: u64, iteration: u32, pixel: u64) -> Rng {
        let a = mix64(seed ^ 0x6d65_7368_6c69_6768);
        let b = mix64(a ^ (iteration as u64).wrapping_mul(GOLDEN_GAMMA));
        Rng {
            state: mix64(b ^ pixel.wrapping_mul(0xd1b5_4a32_d192_ed03)),
        }
    }

    /// The next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        mix64(self.state)
    }

    /// A uniform number in `[0, 1)` (24 bits, so it is never rounded up to 1).
    #[inline]
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }

    /// Two uniform numbers in `[0, 1)`.
    #[inline]
    pub fn next_2d(&mut self) -> Vec2 {
        let x = self.next_f32();
        Vec2::new(x, self.next_f32())
    }
}

/// An orthonormal frame around a unit normal (`z` is the normal).
#[derive(Clone, Copy, Debug)]
pub struct Frame {
    pub x: Vec3,
    pub y: Vec3,
    pub z: Vec3,
}

impl Frame {
    /// A frame with `n` (unit) as its z axis (Duff et al. 2017).
    #[inline]
    pub fn from_normal(n: Vec3) -> Frame {
        let sign = 1.0f32.copysign(n.z);
        let a = -1.0 / (sign + n.z);
        let b = n.x * n.y * a;
        Frame {
            x: Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
            y: Vec3::new(b, sign + n.y * n.y * a, -n.y),
            z: n,
        }
    }

    /// World to local.
    #[inline]
    pub fn to_local(&self, v: Vec3) -> Vec3 {
        Vec3::new(v.dot(self.x), v.dot(self.y), v.dot(self.z))
    }

    /// Local to world.
    #[inline]
    pub fn to_world(&self, v: Vec3) -> Vec3 {
        self.x * v.x + self.y * v.y + self.z * v.z
    }
}

/// Concentric mapping of the unit square to the unit disk (Shirley and Chiu 1997).
#[inline]
pub fn concentric_disk(u: Vec2) -> Vec2 {
    let o = 2.0 * u - Vec2::ONE;
    if o.x == 0.0 && o.y == 0.0 {
        return Vec2::ZERO;
    }
    let (r, theta) = if o.x.abs() > o.y.abs() {
        (o.x, std::f32::consts::FRAC_PI_4 * (o.y / o.x))
    } else {
        (
            o.y,
            std::f32::consts::FRAC_PI_2 - std::f32::consts::FRAC_PI_4 * (o.x / o.y),
        )
    };
    r * Vec2::new(theta.cos(), theta.sin())
}

/// A cosine-weighted direction on the local hemisphere around +z; its density is `z / pi`.
#[inline]
pub fn cosine_hemisphere(u: Vec2) -> Vec3 {
    let d = concentric_disk(u);
    let z = (1.0 - d.length_squared()).max(0.0).sqrt();
    Vec3::new(d.x, d.y, z)
}

/// A uniform point on a triangle: barycentric weights `(b1, b2)` of its second and third vertex.
#[inline]
pub fn uniform_triangle(u: Vec2) -> (f32, f32) {
    let s = u.x.sqrt();
    (s * (1.0 - u.y), s * u.y)
}

/// The power heuristic with exponent 2 (Veach 1997) for `a` samples of density `pa` against `pb`.
#[inline]
pub fn power_heuristic(pa: f32, pb: f32) -> f32 {
    if pa.is_infinite() {
        return 1.0;
    }
    let a = pa * pa;
    let b = pb * pb;
    if a + b > 0.0 {
        a / (a + b)
    } else {
        0.0
    }
}

/// Luminance of linear Rec. 709 RGB.
#[inline]
pub fn luminance(c: Vec3) -> f32 {
    0.2126 * c.x + 0.7152 * c.y + 0.0722 * c.z
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_depend_only_on_the_key() {
        let mut a = Rng::for_sample(7, 3, 1000);
        let mut b = Rng::for_sample(7, 3, 1000);
        let mut c = Rng::for_sample(7, 4, 1000);
        let mut d = Rng::for_sample(8, 3, 1000);
        let xa: Vec<u64> = (0..8).map(|_| a.next_u64()).collect();
        let xb: Vec<u64> = (0..8).map(|_| b.next_u64()).collect();
        let xc: Vec<u64> = (0..8).map(|_| c.next_u64()).collect();
        let xd: Vec<u64> = (0..8).map(|_| d.next_u64()).collect();
        assert_eq!(xa, xb);
        assert_ne!(xa, xc);
        assert_ne!(xa, xd);
    }

    #[test]
    fn uniform_numbers_are_in_range_and_unbiased() {
        let mut r = Rng::new(1);
        let n = 100_000;
        let mut sum = 0.0f64;
        for _ in 0..n {
            let x = r.next_f32();
            assert!((0.0..1.0).contains(&x));
            sum += x as f64;
        }
        assert!((sum / n as f64 - 0.5).abs() < 0.005);
    }

    #[test]
    fn frames_are_orthonormal() {
        let mut r = Rng::new(2);
        for _ in 0..1000 {
            let n = (Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 2.0 - 1.0).normalize_or(Vec3::Z);
            let f = Frame::from_normal(n);
            assert!((f.x.length() - 1.0).abs() < 1e-5 && (f.y.length() - 1.0).abs() < 1e-5);
            assert!(f.x.dot(f.y).abs() < 1e-5 && f.x.dot(n).abs() < 1e-5 && f.y.dot(n).abs() < 1e-5);
            let v = Vec3::new(0.3, -0.2, 0.9);
            assert!((f.to_local(f.to_world(v)) - v).length() < 1e-5);
        }
        let f = Frame::from_normal(-Vec3::Z);
        assert!(f.x.cross(f.y).dot(-Vec3::Z) > 0.99);
    }

    #[test]
    fn cosine_samples_have_the_right_moments() {
        // E[z] under the cosine density is 2/3.
        let mut r = Rng::new(3);
        let n = 200_000;
        let mut sum = 0.0f64;
        for _ in 0..n {
            let w = cosine_hemisphere(r.next_2d());
            assert!(w.z >= 0.0 && (w.length() - 1.0).abs() < 1e-4);
            sum += w.z as f64;
        }
        assert!((sum / n as f64 - 2.0 / 3.0).abs() < 0.003);
    }

    #[test]
    fn triangle_samples_are_uniform() {
        // The mean of uniform barycentrics is (1/3, 1/3).
        let mut r = Rng::new(4);
        let n = 200_000;
        let (mut s1, mut s2) = (0.0f64, 0.0f64);
        for _ in 0..n {
            let (b1, b2) = uniform_triangle(r.next_2d());
            assert!(b1 >= 0.0 && b2 >= 0.0 && b1 + b2 <= 1.0 + 1e-6);
            s1 += b1 as f64;
            s2 += b2 as f64;
        }
        assert!((s1 / n as f64 - 1.0 / 3.0).abs() < 0.003);
        assert!((s2 / n as f64 - 1.0 / 3.0).abs() < 0.003);
    }

    #[test]
    fn power_heuristic_edges() {
        assert_eq!(power_heuristic(1.0, 0.0), 1.0);
        assert_eq!(power_heuristic(0.0, 0.0), 0.0);
        assert_eq!(power_heuristic(f32::INFINITY, 3.0), 1.0);
        assert!((power_heuristic(1.0, 1.0) - 0.5).abs() < 1e-7);
    }
}
