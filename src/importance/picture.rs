//! Pictures of the importance: the proxy coloured by importance density (paper figure 5: red high, blue
//! low) and the shadow masks (paper figure 10).
//!
//! Both return display colours (encoded sRGB in [0, 1], not radiance); [`write_display_png`] writes them
//! with the tracer's PNG writer by first turning each colour into the radiance that the display tone
//! mapping ([`crate::trace::tone_map`]) maps back to it.
//!
//! Heat map scale: logarithmic over [`HEATMAP_DECADES`] decades below the highest density seen in the
//! picture, `t = log10(I(T) / max) / DECADES + 1` clamped to [0, 1], through the ramp blue, cyan, green,
//! yellow, red. Faces of density 0 are dark blue, the background black. The colour is shaded by
//! `0.35 + 0.65 |cos|` of the view angle so the shapes stay readable.

use std::path::Path;

use rayon::prelude::*;

use super::{face_areas, Importance, MeshImportance, ShadowMasks, Weights};
use crate::error::Result;
use crate::trace::{Image, ProxyScene};

/// Decades of density the heat map spans.
pub const HEATMAP_DECADES: f64 = 4.0;

const ZERO_COLOUR: [f32; 3] = [0.0, 0.0, 0.3];

/// The ramp at `t` in [0, 1]: blue, cyan, green, yellow, red.
fn ramp(t: f64) -> [f32; 3] {
    const STOPS: [[f32; 3]; 5] = [
        [0.0, 0.0, 1.0],
        [0.0, 1.0, 1.0],
        [0.0, 1.0, 0.0],
        [1.0, 1.0, 0.0],
        [1.0, 0.0, 0.0],
    ];
    let x = (t.clamp(0.0, 1.0) * 4.0) as f32;
    let i = (x.floor() as usize).min(3);
    let f = x - i as f32;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    [0, 1, 2].map(|k| a[k] + (b[k] - a[k]) * f)
}

/// Render the proxy from the scene camera (one primary ray through each pixel centre) coloured by the
/// importance density `I(T)` of the face it hits.
pub fn heatmap(scene: &ProxyScene, importance: &Importance, weights: &Weights, width: u32, height: u32) -> Image {
    heatmap_of(scene, &importance.meshes, weights, width, height)
}

/// [`heatmap`] of per-mesh importance (in mesh order, as read back from a store's importance files).
pub fn heatmap_of(
    scene: &ProxyScene,
    importance: &[Option<MeshImportance>],
    weights: &Weights,
    width: u32,
    height: u32,
) -> Image {
    let densities: Vec<Vec<f64>> = scene
        .meshes()
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let (Some(m), Some(Some(imp))) = (m, importance.get(i)) else {
                return Vec::new();
            };
            imp.densities(&m.triangles, &face_areas(&m.positions, &m.triangles), weights)
                .unwrap_or_default()
        })
        .collect();
    let camera = scene.camera(width.max(1) as f32 / height.max(1) as f32);
    // Per pixel: the density seen and the shading factor, or None for the background.
    let seen: Vec<Option<(f64, f32)>> = (0..width as u64 * height as u64)
        .into_par_iter()
        .map(|i| {
            let (x, y) = ((i % width as u64) as u32, (i / width as u64) as u32);
            let ray = camera.generate_ray(width, height, x as f32 + 0.5, y as f32 + 0.5);
            let hit = scene.closest_hit(&ray, 0.0, f32::INFINITY)?;
            let d = densities
                .get(hit.mesh as usize)
                .and_then(|v| v.get(hit.face as usize))
                .copied()
                .unwrap_or(0.0);
            let ng = scene.surface(&hit).ng;
            Some((d, 0.35 + 0.65 * ng.dot(ray.dir).abs()))
        })
        .collect();
    let max = seen.iter().flatten().map(|p| p.0).fold(0.0f64, f64::max);
    let pixels = seen
        .iter()
        .map(|p| match *p {
            None => [0.0; 3],
            Some((d, shade)) => {
                let c = if d > 0.0 && max > 0.0 {
                    ramp((d / max).log10() / HEATMAP_DECADES + 1.0)
                } else {
                    ZERO_COLOUR
                };
                c.map(|x| x * shade)
            }
        })
        .collect();
    Image { width, height, pixels }
}

impl ShadowMasks {
    /// The masks as a picture: white where a silhouette was found, red where a shadow was outshone and
    /// nothing was recorded, blue where shadow importance (without silhouette) was recorded, black
    /// elsewhere; a pixel with several kinds shows the first in that order.
    pub fn image(&self) -> Image {
        let n = self.width as usize * self.height as usize;
        let pixels = (0..n)
            .map(|i| {
                let get = |v: &Vec<u32>| v.get(i).copied().unwrap_or(0);
                if get(&self.silhouette) > 0 {
                    [1.0, 1.0, 1.0]
                } else if get(&self.outshone) > 0 {
                    [0.9, 0.1, 0.1]
                } else if get(&self.shadow) > 0 {
                    [0.2, 0.3, 0.8]
                } else {
                    [0.0; 3]
                }
            })
            .collect();
        Image {
            width: self.width,
            height: self.height,
            pixels,
        }
    }
}

/// The linear radiance that the display tone mapping at exposure 1 maps to the encoded sRGB value `c`
/// (the inverse of `srgb(aces(0.6 x))`; 1 and above map to a radiance that saturates).
pub fn to_display_radiance(c: f32) -> f32 {
    if c.is_nan() || c <= 0.0 {
        return 0.0;
    }
    if c >= 1.0 {
        return 1.0e4;
    }
    let lin = if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    } as f64;
    // aces(u) = lin: (2.51 - 2.43 lin) u^2 + (0.03 - 0.59 lin) u - 0.14 lin = 0, positive root.
    let (a, b, k) = (2.51 - 2.43 * lin, 0.03 - 0.59 * lin, -0.14 * lin);
    let u = (-b + (b * b - 4.0 * a * k).sqrt()) / (2.0 * a);
    (u / 0.6) as f32
}

/// The 8-bit sRGB bytes of an image of display colours, as [`Image::write_png`] writes the radiance
/// [`to_display_radiance`] gives them. A run of equal pixels is converted once: a shadow mask has four
/// colours, and each pixel's round trip through the tone map is two `powf` per channel, which at
/// 800x600 was 2% of the demo's `run`.
pub fn display_bytes(img: &Image) -> Vec<u8> {
    let mut out = Vec::with_capacity(img.pixels.len() * 3);
    let mut last: Option<([u32; 3], [u8; 3])> = None;
    for p in &img.pixels {
        let key = p.map(f32::to_bits);
        let bytes = match last {
            Some((k, b)) if k == key => b,
            _ => {
                let b = crate::trace::srgb8(p.map(to_display_radiance), 1.0);
                last = Some((key, b));
                b
            }
        };
        out.extend(bytes);
    }
    out
}

/// Write an image of display colours as an 8-bit sRGB PNG ([`display_bytes`]).
pub fn write_display_png(img: &Image, path: &Path) -> Result<()> {
    crate::trace::write_rgb8_png(path, img.width, img.height, &display_bytes(img))
}
