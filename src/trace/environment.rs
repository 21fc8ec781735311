//! The environment light (issue 14; the paper's future work, section 6): an equirectangular map of linear
//! radiance at infinity, importance-sampled for next-event estimation, its shadows given the silhouette
//! test with penumbrae estimated by clustering the map into a few distinct area lights (Annen et al.
//! 2008, "Real-time all-frequency shadows in dynamic scenes", fit area lights to an environment; the
//! clusters here are Debevec's 2005 median cut, "A median cut algorithm for light probe sampling").
//!
//! **Orientation, Mitsuba 3's `envmap`:** +Y is up; a world direction `d` looks up the texel at
//! `u = atan2(d.x, -d.z) / 2 pi` (wrapped into `[0, 1)`), `v = acos(d.y) / pi`, row 0 at the top of the
//! image (`v = 0` is straight up). So the image's centre column looks along +Z, its left edge along -Z,
//! a quarter of the way in along +X. The inverse, for a sample: `theta = v pi`, `phi = u 2 pi`,
//! `d = (sin theta sin phi, cos theta, -sin theta cos phi)`.
//!
//! The map is held at most [`MAX_WIDTH`] texels wide (halved by box filtering, which keeps its power), and
//! looked up without interpolation, so the sampling density and the radiance are the same piecewise
//! constant function (Mitsuba filters bilinearly; on maps of more than a few hundred texels the
//! difference does not show).
//!
//! **Sampling.** A texel is picked in proportion to `lum(L) sin theta` (its power: the solid angle of a
//! texel is `(2 pi / W)(pi / H) sin theta`), uniformly within it in `(u, v)`: the density over solid angle
//! is `p_texel W H / (2 pi^2 sin theta)` (pbrt-v4's image infinite light).
//!
//! **Clusters.** The median cut splits the map (in texels, widths scaled by `sin theta`) along its longer
//! side at the power median, [`CLUSTER_LEVELS`] times: `2^levels` regions of equal power. Each region is
//! one light of the scene ([`super::LightKind::Environment`]): it is picked by its power and sampled within
//! itself, so the light sampler's distribution over all regions is the texel distribution above, and the
//! outshining test leaves only the shadowed region out (the sky fills the sun's shadow). A region's
//! penumbra is that of a cone of the same spread: with `R` the length of its power-weighted mean direction
//! (1 for a point, `(1 + cos a) / 2` for a uniform cone of half-angle `a`), the half-angle
//! `a = acos(2 R - 1)`. A sun gets a small region of its own and sharp shadows; an overcast sky large ones
//! and soft shadows.

use std::path::Path;

use glam::{Vec2, Vec3};

use super::sampling::luminance;
use crate::error::{Error, Result};

/// The environment a command was asked for (`--environment FILE --environment-strength S`): what a job
/// records, so that another map, or the same file changed, is another gathering.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnvironmentSpec {
    /// The map, as an absolute path.
    pub path: std::path::PathBuf,
    pub strength: f32,
    /// CRC-32 of the file's bytes.
    pub crc32: u32,
}

impl EnvironmentSpec {
    /// The spec of the map at `path` (read once for its checksum; nothing else is checked yet).
    pub fn new(path: &Path, strength: f32) -> Result<EnvironmentSpec> {
        if !(strength.is_finite() && strength >= 0.0) {
            return Err(Error::usage(format!(
                "--environment-strength must be a finite number, at least 0, not {strength}"
            )));
        }
        let abs = std::fs::canonicalize(path).map_err(|e| Error::io(path, e))?;
        let bytes = std::fs::read(&abs).map_err(|e| Error::io(path, e))?;
        Ok(EnvironmentSpec {
            path: abs,
            strength,
            crc32: crc32fast::hash(&bytes),
        })
    }

    /// Read the map, refusing a file that changed since the spec was made.
    pub fn load(&self) -> Result<Environment> {
        let bytes = std::fs::read(&self.path).map_err(|e| Error::io(&self.path, e))?;
        if crc32fast::hash(&bytes) != self.crc32 {
            return Err(Error::state(format!(
                "{}: the environment map changed since this job recorded it; run again to start over with it",
                self.path.display()
            )));
        }
        Environment::load(&self.path, self.strength)
    }
}

/// The widest map the tracer holds (texels); wider maps are halved until they fit.
pub const MAX_WIDTH: u32 = 2048;
/// Median-cut levels: `2^levels` clusters.
pub const CLUSTER_LEVELS: u32 = 4;

/// One region of the median cut: a rectangle of texels `x0..x1`, `y0..y1`.
#[derive(Clone, Debug, PartialEq)]
pub struct Cluster {
    pub x0: u32,
    pub x1: u32,
    pub y0: u32,
    pub y1: u32,
    /// `sum lum(L) dw` over its texels.
    pub power: f64,
    /// Half-angle of the cone of the same spread (radians).
    pub half_angle: f32,
    /// Cumulative sampling weights of its texels, in row-major order within the rectangle.
    cdf: Vec<f64>,
}

/// An equirectangular environment map in the tracer.
#[derive(Clone, Debug, PartialEq)]
pub struct Environment {
    pub width: u32,
    pub height: u32,
    /// Linear radiance times the strength, row 0 at the top.
    radiance: Vec<Vec3>,
    /// Per texel, its cluster.
    cluster_of: Vec<u16>,
    pub clusters: Vec<Cluster>,
}

/// A direction sampled on the environment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnvSample {
    pub wi: Vec3,
    pub radiance: Vec3,
    /// Density over solid angle within the cluster.
    pub pdf: f32,
}

fn texel_weight(l: Vec3, sin_theta: f32) -> f64 {
    let w = luminance(l) as f64 * sin_theta as f64;
    if w.is_finite() && w > 0.0 {
        w
    } else {
        0.0
    }
}

/// `(u, v)` in `[0, 1)^2` of a unit direction (Mitsuba's `envmap`).
pub fn direction_to_uv(d: Vec3) -> Vec2 {
    let mut u = d.x.atan2(-d.z) * (0.5 * std::f32::consts::FRAC_1_PI);
    if u < 0.0 {
        u += 1.0;
    }
    // atan2 rather than acos(d.y): as precise near the poles as elsewhere.
    let v = (d.x * d.x + d.z * d.z).sqrt().atan2(d.y) * std::f32::consts::FRAC_1_PI;
    Vec2::new(u.min(1.0 - f32::EPSILON), v)
}

/// The unit direction of `(u, v)`.
pub fn uv_to_direction(uv: Vec2) -> Vec3 {
    let theta = uv.y * std::f32::consts::PI;
    let phi = uv.x * std::f32::consts::TAU;
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = phi.sin_cos();
    Vec3::new(st * sp, ct, -st * cp)
}

impl Environment {
    /// A map of `width x height` texels of radiance (row 0 at the top), clustered.
    pub fn new(width: u32, height: u32, radiance: Vec<Vec3>) -> Result<Environment> {
        if width == 0 || height == 0 || radiance.len() != width as usize * height as usize {
            return Err(Error::internal("environment map of inconsistent size"));
        }
        let radiance: Vec<Vec3> = radiance
            .into_iter()
            .map(|l| if l.is_finite() { l.max(Vec3::ZERO) } else { Vec3::ZERO })
            .collect();
        let mut env = Environment {
            width,
            height,
            radiance,
            cluster_of: vec![0; width as usize * height as usize],
            clusters: Vec::new(),
        };
        env.cluster();
        Ok(env)
    }

    /// Read an OpenEXR (`.exr`) or Radiance (`.hdr`) file of linear radiance, times `strength`.
    pub fn load(path: &Path, strength: f32) -> Result<Environment> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        let (w, h, px) = match ext.as_str() {
            "exr" => read_exr(path)?,
            "hdr" => read_hdr(path)?,
            _ => {
                return Err(Error::unsupported(
                    path,
                    "an environment map is an equirectangular .exr or .hdr file of linear radiance",
                ))
            }
        };
        if w < 2 || h < 1 || w as u64 * h as u64 > 1 << 28 {
            return Err(Error::unsupported(
                path,
                format!("{w} x {h} texels is not an environment map"),
            ));
        }
        if !(strength.is_finite() && strength >= 0.0) {
            return Err(Error::usage(format!(
                "--environment-strength must be a finite number, at least 0, not {strength}"
            )));
        }
        let (mut w, mut h, mut px) = (w, h, px);
        while w > MAX_WIDTH && h >= 2 {
            (w, h, px) = halve(w, h, &px);
        }
        Environment::new(w, h, px.into_iter().map(|l| l * strength).collect())
    }

    fn texel(&self, x: u32, y: u32) -> Vec3 {
        self.radiance[y as usize * self.width as usize + x as usize]
    }

    fn sin_theta_row(&self, y: u32) -> f32 {
        ((y as f32 + 0.5) / self.height as f32 * std::f32::consts::PI).sin()
    }

    /// Solid angle of a texel of row `y`.
    fn texel_solid_angle(&self, y: u32) -> f64 {
        let (w, h) = (self.width as f64, self.height as f64);
        (std::f64::consts::TAU / w) * (std::f64::consts::PI / h) * self.sin_theta_row(y) as f64
    }

    fn texel_of(&self, d: Vec3) -> (u32, u32) {
        let uv = direction_to_uv(d);
        let x = ((uv.x * self.width as f32) as u32).min(self.width - 1);
        let y = ((uv.y * self.height as f32) as u32).min(self.height - 1);
        (x, y)
    }

    /// The radiance arriving from unit direction `d` (travelling against it).
    pub fn eval(&self, d: Vec3) -> Vec3 {
        let (x, y) = self.texel_of(d);
        self.texel(x, y)
    }

    /// The cluster of the texel that direction `d` looks up.
    pub fn cluster_of(&self, d: Vec3) -> u32 {
        let (x, y) = self.texel_of(d);
        self.cluster_of[y as usize * self.width as usize + x as usize] as u32
    }

    /// `sum lum(L) dw` over the whole map.
    pub fn power(&self) -> f64 {
        self.clusters.iter().map(|c| c.power).sum()
    }

    /// The density over solid angle of sampling `d` within its own cluster (0 where nothing is sampled).
    pub fn pdf_in_cluster(&self, d: Vec3) -> f32 {
        let (x, y) = self.texel_of(d);
        let c = &self.clusters[self.cluster_of[y as usize * self.width as usize + x as usize] as usize];
        let total = c.cdf.last().copied().unwrap_or(0.0);
        let sin_theta = (direction_to_uv(d).y * std::f32::consts::PI).sin();
        let w = texel_weight(self.texel(x, y), self.sin_theta_row(y));
        if total <= 0.0 || sin_theta <= 0.0 {
            return 0.0;
        }
        let (wt, ht) = (self.width as f64, self.height as f64);
        ((w / total) * wt * ht / (2.0 * std::f64::consts::PI * std::f64::consts::PI * sin_theta as f64)) as f32
    }

    /// Sample a direction of cluster `k` with `u` in `[0, 1)^2`.
    pub fn sample(&self, k: u32, u: Vec2) -> Option<EnvSample> {
        let c = self.clusters.get(k as usize)?;
        let total = *c.cdf.last()?;
        if total <= 0.0 {
            return None;
        }
        // Reuse u.x: the texel by its cumulative weight, then the position within it from what is left.
        let x_sel = (u.x as f64).clamp(0.0, 1.0) * total;
        let i = c.cdf.partition_point(|&s| s <= x_sel).min(c.cdf.len() - 1);
        let lo = if i == 0 { 0.0 } else { c.cdf[i - 1] };
        let span = c.cdf[i] - lo;
        if span <= 0.0 {
            return None;
        }
        let fx = (((x_sel - lo) / span) as f32).clamp(0.0, 1.0 - f32::EPSILON);
        let cw = c.x1 - c.x0;
        let (tx, ty) = (c.x0 + i as u32 % cw, c.y0 + i as u32 / cw);
        let uv = Vec2::new(
            (tx as f32 + fx) / self.width as f32,
            (ty as f32 + u.y.clamp(0.0, 1.0 - f32::EPSILON)) / self.height as f32,
        );
        let wi = uv_to_direction(uv);
        let sin_theta = (uv.y * std::f32::consts::PI).sin();
        if sin_theta <= 0.0 {
            return None;
        }
        let (wt, ht) = (self.width as f64, self.height as f64);
        let pdf =
            ((span / total) * wt * ht / (2.0 * std::f64::consts::PI * std::f64::consts::PI * sin_theta as f64)) as f32;
        Some(EnvSample {
            wi,
            radiance: self.texel(tx, ty),
            pdf,
        })
    }

    /// The median cut (module docs).
    fn cluster(&mut self) {
        let mut regions: Vec<Region> = vec![(0, self.width, 0, self.height)];
        for _ in 0..CLUSTER_LEVELS {
            let mut next = Vec::with_capacity(regions.len() * 2);
            for r in regions {
                match self.split(r) {
                    Some((a, b)) => {
                        next.push(a);
                        next.push(b);
                    }
                    None => next.push(r),
                }
            }
            regions = next;
        }
        self.clusters = regions
            .into_iter()
            .enumerate()
            .map(|(k, (x0, x1, y0, y1))| {
                let mut cdf = Vec::with_capacity(((x1 - x0) * (y1 - y0)) as usize);
                let (mut acc, mut power, mut mean) = (0.0f64, 0.0f64, glam::DVec3::ZERO);
                for y in y0..y1 {
                    let st = self.sin_theta_row(y);
                    let dw = self.texel_solid_angle(y);
                    for x in x0..x1 {
                        let l = self.texel(x, y);
                        acc += texel_weight(l, st);
                        cdf.push(acc);
                        self.cluster_of[y as usize * self.width as usize + x as usize] = k as u16;
                        let p = luminance(l) as f64 * dw;
                        if p.is_finite() && p > 0.0 {
                            power += p;
                            let uv = Vec2::new(
                                (x as f32 + 0.5) / self.width as f32,
                                (y as f32 + 0.5) / self.height as f32,
                            );
                            mean += p * uv_to_direction(uv).as_dvec3();
                        }
                    }
                }
                let r = if power > 0.0 {
                    (mean.length() / power).min(1.0)
                } else {
                    0.0
                };
                Cluster {
                    x0,
                    x1,
                    y0,
                    y1,
                    power,
                    half_angle: (2.0 * r - 1.0).clamp(-1.0, 1.0).acos() as f32,
                    cdf,
                }
            })
            .collect();
    }

    /// Split a region at the power median of its longer side (widths scaled by `sin theta`), or `None` if
    /// it is one texel wide and high, or has no power.
    fn split(&self, (x0, x1, y0, y1): Region) -> Option<(Region, Region)> {
        let mid_row = (y0 + y1) / 2;
        let width = (x1 - x0) as f32 * self.sin_theta_row(mid_row.min(self.height - 1)) * std::f32::consts::TAU
            / self.width as f32;
        let height = (y1 - y0) as f32 * std::f32::consts::PI / self.height as f32;
        let along_x = if x1 - x0 < 2 {
            false
        } else if y1 - y0 < 2 {
            true
        } else {
            width >= height
        };
        if (x1 - x0 < 2) && (y1 - y0 < 2) {
            return None;
        }
        // Power per column (or row) of the region.
        let n = if along_x { x1 - x0 } else { y1 - y0 } as usize;
        let mut line = vec![0.0f64; n];
        for y in y0..y1 {
            let dw = self.texel_solid_angle(y);
            for x in x0..x1 {
                let p = luminance(self.texel(x, y)) as f64 * dw;
                if p.is_finite() && p > 0.0 {
                    line[if along_x { x - x0 } else { y - y0 } as usize] += p;
                }
            }
        }
        let total: f64 = line.iter().sum();
        if total <= 0.0 {
            return None;
        }
        let mut acc = 0.0;
        let mut cut = 1;
        for (i, p) in line.iter().enumerate() {
            acc += p;
            if acc >= 0.5 * total {
                // The cut after this line, or before it when that is nearer the median.
                cut = if acc - p > 0.0 && (0.5 * total - (acc - p)) < (acc - 0.5 * total) {
                    i
                } else {
                    i + 1
                };
                break;
            }
        }
        let cut = (cut as u32).clamp(1, n as u32 - 1);
        Some(if along_x {
            ((x0, x0 + cut, y0, y1), (x0 + cut, x1, y0, y1))
        } else {
            ((x0, x1, y0, y0 + cut), (x0, x1, y0 + cut, y1))
        })
    }
}

/// A rectangle of texels `x0..x1, y0..y1`.
type Region = (u32, u32, u32, u32);

/// Halve a map by box filtering (odd last columns and rows fold into their neighbours).
fn halve(w: u32, h: u32, px: &[Vec3]) -> (u32, u32, Vec<Vec3>) {
    let (nw, nh) = ((w / 2).max(1), (h / 2).max(1));
    let mut out = vec![Vec3::ZERO; nw as usize * nh as usize];
    let mut count = vec![0u32; nw as usize * nh as usize];
    for y in 0..h {
        for x in 0..w {
            let (ox, oy) = ((x / 2).min(nw - 1), (y / 2).min(nh - 1));
            let i = oy as usize * nw as usize + ox as usize;
            out[i] += px[y as usize * w as usize + x as usize];
            count[i] += 1;
        }
    }
    for (o, c) in out.iter_mut().zip(count) {
        *o /= c.max(1) as f32;
    }
    (nw, nh, out)
}

fn read_exr(path: &Path) -> Result<(u32, u32, Vec<Vec3>)> {
    let read = exr::prelude::read_first_rgba_layer_from_file(
        path,
        |res, _| (res.width(), vec![Vec3::ZERO; res.width() * res.height()]),
        |px: &mut (usize, Vec<Vec3>), pos, (r, g, b, _a): (f32, f32, f32, f32)| {
            let w = px.0;
            if let Some(p) = px.1.get_mut(pos.y() * w + pos.x()) {
                *p = Vec3::new(r, g, b);
            }
        },
    )
    .map_err(|e| match e {
        exr::error::Error::Io(io) => Error::io(path, io),
        other => Error::parse(path, None, format!("not a readable OpenEXR image: {other}")),
    })?;
    let size = read.layer_data.size;
    Ok((
        size.width() as u32,
        size.height() as u32,
        read.layer_data.channel_data.pixels.1,
    ))
}

fn read_hdr(path: &Path) -> Result<(u32, u32, Vec<Vec3>)> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let decoder = image::codecs::hdr::HdrDecoder::new(std::io::BufReader::new(file))
        .map_err(|e| Error::parse(path, None, format!("not a readable Radiance HDR image: {e}")))?;
    let img = image::DynamicImage::from_decoder(decoder)
        .map_err(|e| Error::parse(path, None, format!("not a readable Radiance HDR image: {e}")))?
        .to_rgb32f();
    let (w, h) = img.dimensions();
    let px = img.pixels().map(|p| Vec3::new(p.0[0], p.0[1], p.0[2])).collect();
    Ok((w, h, px))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directions_and_texels_follow_mitsubas_envmap() {
        // The centre column looks along +Z, the left edge along -Z, a quarter in along +X; row 0 is up.
        let uv = |d: Vec3| direction_to_uv(d.normalize());
        assert!((uv(Vec3::Z) - Vec2::new(0.5, 0.5)).length() < 1e-6);
        assert!((uv(Vec3::X) - Vec2::new(0.25, 0.5)).length() < 1e-6);
        assert!((uv(-Vec3::X) - Vec2::new(0.75, 0.5)).length() < 1e-6);
        assert!(uv(-Vec3::Z).x < 1e-6 || uv(-Vec3::Z).x > 1.0 - 1e-6);
        assert!(uv(Vec3::Y).y < 1e-6 && (uv(-Vec3::Y).y - 1.0).abs() < 1e-6);
        for d in [
            Vec3::new(0.3, 0.5, -0.8),
            Vec3::new(-0.9, -0.2, 0.1),
            Vec3::new(0.1, 0.9, 0.4),
        ] {
            let d = d.normalize();
            assert!((uv_to_direction(direction_to_uv(d)) - d).length() < 1e-5, "{d}");
        }
    }

    /// A map with one bright texel and a dim rest.
    fn sun_and_sky(w: u32, h: u32, sun: (u32, u32)) -> Environment {
        let mut px = vec![Vec3::splat(0.5); (w * h) as usize];
        px[(sun.1 * w + sun.0) as usize] = Vec3::splat(5000.0);
        Environment::new(w, h, px).unwrap()
    }

    #[test]
    fn the_sampling_density_integrates_to_one_and_matches_the_samples() {
        let env = sun_and_sky(32, 16, (20, 4));
        // Riemann sum of the density over the sphere, per cluster: 1.
        let n = 400;
        for k in 0..env.clusters.len() as u32 {
            let mut sum = 0.0f64;
            for i in 0..n {
                for j in 0..2 * n {
                    let uv = Vec2::new((j as f32 + 0.5) / (2 * n) as f32, (i as f32 + 0.5) / n as f32);
                    let d = uv_to_direction(uv);
                    if env.cluster_of(d) != k {
                        continue;
                    }
                    let dw = (std::f64::consts::TAU / (2 * n) as f64)
                        * (std::f64::consts::PI / n as f64)
                        * (uv.y as f64 * std::f64::consts::PI).sin();
                    sum += env.pdf_in_cluster(d) as f64 * dw;
                }
            }
            assert!((sum - 1.0).abs() < 0.01, "cluster {k}: {sum}");
        }
        // Every sample's density is the density of its direction, and it lies in its cluster.
        let mut rng = crate::trace::sampling::Rng::for_sample(1, 0, 0);
        for k in 0..env.clusters.len() as u32 {
            for _ in 0..200 {
                let s = env.sample(k, rng.next_2d()).unwrap();
                assert_eq!(env.cluster_of(s.wi), k);
                let p = env.pdf_in_cluster(s.wi);
                assert!((s.pdf / p - 1.0).abs() < 1e-3, "{} vs {p}", s.pdf);
                assert_eq!(s.radiance, env.eval(s.wi));
            }
        }
    }

    #[test]
    fn the_median_cut_gives_a_sun_a_small_cluster_and_the_sky_large_ones() {
        let env = sun_and_sky(64, 32, (40, 8));
        assert_eq!(env.clusters.len(), 1 << CLUSTER_LEVELS);
        let total = env.power();
        // Equal power halves at every level: the sun (most of the power) is cut into small regions.
        let sun_dir = uv_to_direction(Vec2::new(40.5 / 64.0, 8.5 / 32.0));
        let sun = &env.clusters[env.cluster_of(sun_dir) as usize];
        assert!(sun.half_angle < 0.1, "sun cluster half-angle {}", sun.half_angle);
        let widest = env.clusters.iter().map(|c| c.half_angle).fold(0.0, f32::max);
        assert!(widest > 0.5, "{widest}");
        let sum: f64 = env.clusters.iter().map(|c| c.power).sum();
        assert!((sum - total).abs() <= 1e-9 * total);
        // A uniform map: all clusters wide, the power 4 pi L.
        let uniform = Environment::new(64, 32, vec![Vec3::ONE; 64 * 32]).unwrap();
        assert!(
            (uniform.power() / (4.0 * std::f64::consts::PI) - 1.0).abs() < 1e-3,
            "{}",
            uniform.power()
        );
        assert!(uniform.clusters.iter().all(|c| c.half_angle > 0.4));
    }

    #[test]
    fn maps_are_read_from_exr_and_hdr_and_bad_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (8usize, 4usize);
        let value = |x: usize, y: usize| Vec3::new(x as f32 + 1.0, y as f32 * 0.5, 0.25);
        let exr_path = dir.path().join("sky.exr");
        exr::prelude::write_rgb_file(&exr_path, w, h, |x, y| {
            let v = value(x, y);
            (v.x, v.y, v.z)
        })
        .unwrap();
        let env = Environment::load(&exr_path, 2.0).unwrap();
        assert_eq!((env.width, env.height), (8, 4));
        assert_eq!(env.texel(3, 2), value(3, 2) * 2.0);
        let hdr_path = dir.path().join("sky.hdr");
        let img = image::Rgb32FImage::from_fn(w as u32, h as u32, |x, y| {
            let v = value(x as usize, y as usize);
            image::Rgb([v.x, v.y, v.z])
        });
        image::DynamicImage::ImageRgb32F(img).save(&hdr_path).unwrap();
        let env = Environment::load(&hdr_path, 1.0).unwrap();
        // RGBE keeps 8 bits of mantissa.
        assert!((env.texel(5, 1) - value(5, 1)).abs().max_element() < 0.05);
        let bad = dir.path().join("bad.exr");
        std::fs::write(&bad, b"not an exr").unwrap();
        let e = Environment::load(&bad, 1.0).unwrap_err();
        assert!(e.to_string().contains("bad.exr"), "{e}");
        let e = Environment::load(&dir.path().join("sky.png"), 1.0).unwrap_err();
        assert!(e.to_string().contains("sky.png"), "{e}");
        let e = Environment::load(&exr_path, f32::NAN).unwrap_err();
        assert!(e.to_string().contains("strength"), "{e}");
    }
}
