//! Seeded randomness for the generator: SplitMix64 (Steele, Lea, Flood, "Fast splittable pseudorandom
//! number generators", OOPSLA 2014) and a smooth band-limited displacement field made of a few random
//! plane waves, whose gradient is exact so displaced surfaces get exact normals.
//!
//! Both are pure functions of the seed, with no platform-dependent state, so a scene is the same bytes
//! on every machine (up to the libm's `sin`/`cos`, which Rust's std takes from the platform; the tests
//! only compare runs on one machine).

use glam::Vec3;

/// SplitMix64: tiny, fast, and good enough to place meshes and seed noise.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> SplitMix64 {
        SplitMix64(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix(self.0)
    }

    /// Uniform in `[0, 1)` with 24 bits of precision (exactly representable as `f32`).
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.next_f32()
    }

    /// A uniformly distributed unit vector (uniform height and azimuth: Archimedes' hat-box theorem).
    pub fn unit_vector(&mut self) -> Vec3 {
        let z = self.range(-1.0, 1.0);
        let phi = self.range(0.0, std::f32::consts::TAU);
        let r = (1.0 - z * z).max(0.0).sqrt();
        Vec3::new(r * phi.cos(), r * phi.sin(), z)
    }
}

/// The SplitMix64 output function; also a good 64-bit hash for deriving per-item seeds.
pub fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Number of plane waves in a [`WaveField`]: enough to look irregular, few enough to stay cheap.
const WAVES: usize = 7;

/// A smooth scalar field `f(x) = sum_k a_k sin(w_k . x + phi_k)` with `|f| <= amplitude`.
#[derive(Clone, Debug, PartialEq)]
pub struct WaveField {
    dirs: [Vec3; WAVES],
    amps: [f32; WAVES],
    phases: [f32; WAVES],
}

impl WaveField {
    /// The field for `seed`: random directions, frequencies in [1.5, 4] (a few bumps across a unit
    /// sphere), amplitudes falling with frequency and normalised so that they sum to `amplitude`.
    pub fn new(seed: u64, amplitude: f32) -> WaveField {
        let mut rng = SplitMix64::new(mix(seed ^ 0x6D65_7368_6C69_6768));
        let mut dirs = [Vec3::ZERO; WAVES];
        let mut amps = [0.0; WAVES];
        let mut phases = [0.0; WAVES];
        for k in 0..WAVES {
            let freq = rng.range(1.5, 4.0);
            dirs[k] = rng.unit_vector() * freq;
            amps[k] = 1.0 / freq;
            phases[k] = rng.range(0.0, std::f32::consts::TAU);
        }
        let sum: f32 = amps.iter().sum();
        for a in &mut amps {
            *a *= amplitude / sum;
        }
        WaveField { dirs, amps, phases }
    }

    /// The value and the gradient at `x`.
    pub fn eval(&self, x: Vec3) -> (f32, Vec3) {
        let mut v = 0.0;
        let mut g = Vec3::ZERO;
        for k in 0..WAVES {
            let (s, c) = (self.dirs[k].dot(x) + self.phases[k]).sin_cos();
            v += self.amps[k] * s;
            g += self.dirs[k] * (self.amps[k] * c);
        }
        (v, g)
    }

    /// The largest value the field can take.
    pub fn bound(&self) -> f32 {
        self.amps.iter().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix_is_deterministic_and_in_range() {
        let mut a = SplitMix64::new(7);
        let mut b = SplitMix64::new(7);
        for _ in 0..1000 {
            let x = a.next_f32();
            assert_eq!(x, b.next_f32());
            assert!((0.0..1.0).contains(&x));
        }
        assert_ne!(SplitMix64::new(1).next_u64(), SplitMix64::new(2).next_u64());
        let v = SplitMix64::new(3).unit_vector();
        assert!((v.length() - 1.0).abs() < 1e-5);
    }

    #[test]
    fn wave_field_gradient_matches_finite_differences() {
        let f = WaveField::new(11, 0.2);
        assert!((f.bound() - 0.2).abs() < 1e-6);
        let x = Vec3::new(0.3, -0.5, 0.8);
        let (v, g) = f.eval(x);
        assert!(v.abs() <= 0.2 + 1e-6);
        let h = 1e-3;
        for axis in [Vec3::X, Vec3::Y, Vec3::Z] {
            let fd = (f.eval(x + axis * h).0 - f.eval(x - axis * h).0) / (2.0 * h);
            assert!((fd - g.dot(axis)).abs() < 1e-3, "{fd} vs {}", g.dot(axis));
        }
        assert_ne!(WaveField::new(1, 0.2), WaveField::new(2, 0.2));
    }
}
