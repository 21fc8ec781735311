//! Textures as the tracer reads them: the images a material's maps name, decoded once at the resolution
//! the cameras need, and sampled as glTF 2.0 says (section 3.8: samplers; `KHR_texture_transform`).
//!
//! - **One level per image.** The tracer has no ray differentials, so it samples one level of the image's
//!   box-filtered pyramid: the finest level whose texels are no smaller on screen than a pixel at the
//!   importance resolution, judged on the triangle that magnifies the image most ([`level_for`]). A 4k
//!   texture on a distant object then costs kilobytes, not 64 MiB, and the memory it took is reported.
//! - **Texels are kept as the file's bytes** (RGBA8), since one image may serve as colour (sRGB) and as
//!   data (alpha, normals, linear). Colour lookups decode sRGB per texel before filtering, so bilinear
//!   filtering is in linear space; pyramid levels of colour images are averaged in linear space too.
//! - **Sampler**: REPEAT, CLAMP_TO_EDGE and MIRRORED_REPEAT per axis, bilinear unless the magnification
//!   filter is NEAREST. `uv` is glTF's: (0, 0) is the top-left corner of the image.

use glam::{Vec2, Vec4};

use crate::scene::{Sampler, TextureTransform};

/// glTF's wrap modes.
const CLAMP_TO_EDGE: u32 = 33071;
const MIRRORED_REPEAT: u32 = 33648;
/// glTF's NEAREST filter.
const NEAREST: u32 = 9728;

/// The smallest side a level is reduced to (unless the image is smaller): a cut-out's shape stays
/// recognisable in its shadow even when the card itself is tiny on screen.
pub const MIN_SIDE: u32 = 64;
/// The longest side kept for an image no camera sees a footprint of (only reached by paths).
pub const UNSEEN_SIDE: u32 = 256;

/// One decoded level of an image.
#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    width: u32,
    height: u32,
    texels: Vec<[u8; 4]>,
    /// The pyramid level kept (0: full resolution) and the full resolution.
    pub level: u32,
    pub full: (u32, u32),
}

/// How to read a texel's values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    /// RGB are sRGB-encoded colour (baseColor, emissive); alpha is linear.
    Srgb,
    /// Every channel is linear data (normal maps, metallic-roughness).
    Linear,
}

fn srgb_table() -> &'static [f32; 256] {
    static TABLE: std::sync::OnceLock<[f32; 256]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| std::array::from_fn(|i| srgb_to_linear(i as f32 / 255.0)))
}

/// The sRGB EOTF (IEC 61966-2-1).
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

fn linear_to_srgb(c: f32) -> f32 {
    if c <= 0.003_130_8 {
        c * 12.92
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

fn wrap(i: i64, n: u32, mode: u32) -> usize {
    let n = n as i64;
    let j = match mode {
        CLAMP_TO_EDGE => i.clamp(0, n - 1),
        MIRRORED_REPEAT => {
            let m = i.rem_euclid(2 * n);
            if m >= n {
                2 * n - 1 - m
            } else {
                m
            }
        }
        _ => i.rem_euclid(n),
    };
    j as usize
}

impl Texture {
    /// A texture from RGBA8 texels, row by row from the top.
    pub fn from_rgba8(width: u32, height: u32, texels: Vec<[u8; 4]>) -> Option<Texture> {
        (width > 0 && height > 0 && texels.len() as u64 == width as u64 * height as u64).then_some(Texture {
            width,
            height,
            texels,
            level: 0,
            full: (width, height),
        })
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    /// Bytes held.
    pub fn memory_bytes(&self) -> u64 {
        self.texels.capacity() as u64 * 4
    }

    /// The next level of the pyramid: each texel the mean of (up to) 2 x 2, colour averaged in linear space
    /// for [`Encoding::Srgb`].
    pub fn halve(&self, enc: Encoding) -> Texture {
        let (w, h) = ((self.width / 2).max(1), (self.height / 2).max(1));
        let lut = srgb_table();
        let mut texels = Vec::with_capacity(w as usize * h as usize);
        for y in 0..h {
            for x in 0..w {
                let mut acc = [0.0f32; 4];
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let sx = (2 * x + dx).min(self.width - 1);
                    let sy = (2 * y + dy).min(self.height - 1);
                    let t = self.texels[(sy * self.width + sx) as usize];
                    for c in 0..4 {
                        acc[c] += match enc {
                            Encoding::Srgb if c < 3 => lut[t[c] as usize],
                            _ => t[c] as f32 / 255.0,
                        };
                    }
                }
                texels.push(std::array::from_fn(|c| {
                    let m = acc[c] * 0.25;
                    let e = match enc {
                        Encoding::Srgb if c < 3 => linear_to_srgb(m),
                        _ => m,
                    };
                    (e * 255.0 + 0.5).clamp(0.0, 255.0) as u8
                }));
            }
        }
        Texture {
            width: w,
            height: h,
            texels,
            level: self.level + 1,
            full: self.full,
        }
    }

    fn texel(&self, x: usize, y: usize, enc: Encoding) -> Vec4 {
        let t = self.texels[y * self.width as usize + x];
        match enc {
            Encoding::Srgb => {
                let lut = srgb_table();
                Vec4::new(
                    lut[t[0] as usize],
                    lut[t[1] as usize],
                    lut[t[2] as usize],
                    t[3] as f32 / 255.0,
                )
            }
            Encoding::Linear => Vec4::new(t[0] as f32, t[1] as f32, t[2] as f32, t[3] as f32) / 255.0,
        }
    }

    /// The filtered value at `uv` (after the map's transform), in `[0, 1]` per channel.
    pub fn sample(&self, uv: Vec2, sampler: &TexSampler, enc: Encoding) -> Vec4 {
        // Keep the texel arithmetic in i64 range; past it every wrap mode is periodic or clamped anyway.
        let clampf = |x: f32| if x.is_finite() { x.clamp(-1e9, 1e9) } else { 0.0 };
        let x = clampf(uv.x) * self.width as f32;
        let y = clampf(uv.y) * self.height as f32;
        if sampler.nearest {
            let xi = wrap(x.floor() as i64, self.width, sampler.wrap_s);
            let yi = wrap(y.floor() as i64, self.height, sampler.wrap_t);
            return self.texel(xi, yi, enc);
        }
        let (x, y) = (x - 0.5, y - 0.5);
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let (x0, y0) = (x0 as i64, y0 as i64);
        let xs = [
            wrap(x0, self.width, sampler.wrap_s),
            wrap(x0 + 1, self.width, sampler.wrap_s),
        ];
        let ys = [
            wrap(y0, self.height, sampler.wrap_t),
            wrap(y0 + 1, self.height, sampler.wrap_t),
        ];
        let a = self.texel(xs[0], ys[0], enc).lerp(self.texel(xs[1], ys[0], enc), fx);
        let b = self.texel(xs[0], ys[1], enc).lerp(self.texel(xs[1], ys[1], enc), fx);
        a.lerp(b, fy)
    }
}

/// A glTF sampler as the tracer applies it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TexSampler {
    pub wrap_s: u32,
    pub wrap_t: u32,
    pub nearest: bool,
}

impl TexSampler {
    pub fn from_scene(s: Option<&Sampler>) -> TexSampler {
        let d = Sampler::default();
        let s = s.unwrap_or(&d);
        TexSampler {
            wrap_s: s.wrap_s,
            wrap_t: s.wrap_t,
            nearest: s.mag_filter == Some(NEAREST),
        }
    }
}

/// `KHR_texture_transform` as a 2 x 3 matrix: `uv' = T(offset) R(rotation) S(scale) uv`, with the
/// extension's rotation matrix `[cos sin; -sin cos]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UvTransform {
    pub m: [[f32; 3]; 2],
}

impl UvTransform {
    pub const IDENTITY: UvTransform = UvTransform {
        m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
    };

    pub fn from_scene(t: Option<&TextureTransform>) -> UvTransform {
        let Some(t) = t else {
            return UvTransform::IDENTITY;
        };
        let f = |x: f32, d: f32| if x.is_finite() { x } else { d };
        let (s, c) = f(t.rotation, 0.0).sin_cos();
        let (sx, sy) = (f(t.scale[0], 1.0), f(t.scale[1], 1.0));
        let (ox, oy) = (f(t.offset[0], 0.0), f(t.offset[1], 0.0));
        UvTransform {
            m: [[c * sx, s * sy, ox], [-s * sx, c * sy, oy]],
        }
    }

    #[inline]
    pub fn apply(&self, uv: Vec2) -> Vec2 {
        let m = &self.m;
        Vec2::new(
            m[0][0] * uv.x + m[0][1] * uv.y + m[0][2],
            m[1][0] * uv.x + m[1][1] * uv.y + m[1][2],
        )
    }

    /// How much the transform scales areas (`|det|`).
    pub fn area_scale(&self) -> f32 {
        (self.m[0][0] * self.m[1][1] - self.m[0][1] * self.m[1][0]).abs()
    }
}

/// The pyramid level to keep of a `full`-sized image: the finest whose texels are still at least a pixel
/// on screen where the image is magnified most. `texels_per_pixel` is the smallest, over the triangles
/// that use the image, of (texel area at level 0) / (pixel area), or infinite when no camera sees a
/// footprint. Never below [`MIN_SIDE`] on the longer side.
pub fn level_for(full: (u32, u32), texels_per_pixel: f64) -> u32 {
    let long = full.0.max(full.1).max(1);
    let max_level = if long <= MIN_SIDE { 0 } else { (long / MIN_SIDE).ilog2() };
    let want = if texels_per_pixel.is_finite() {
        if texels_per_pixel <= 1.0 {
            0
        } else {
            (0.5 * texels_per_pixel.log2()).floor().min(31.0) as u32
        }
    } else if long <= UNSEEN_SIDE {
        0
    } else {
        (long / UNSEEN_SIDE).ilog2()
    };
    want.min(max_level)
}

/// The size of a level.
pub fn level_size(full: (u32, u32), level: u32) -> (u32, u32) {
    let l = level.min(31);
    ((full.0 >> l).max(1), (full.1 >> l).max(1))
}

/// Decode an image's bytes (PNG, JPEG or WebP) at full resolution. `max_bytes` bounds what the decoder
/// may allocate. Errors say what is wrong in a sentence.
pub fn decode_full(bytes: &[u8], max_bytes: u64) -> Result<Texture, String> {
    let format = image::guess_format(bytes).map_err(|_| "not a PNG, JPEG or WebP image".to_string())?;
    match format {
        image::ImageFormat::Png | image::ImageFormat::Jpeg | image::ImageFormat::WebP => {}
        other => return Err(format!("{other:?} images are not decoded by the tracer")),
    }
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(bytes), format);
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(max_bytes);
    reader.limits(limits);
    let decoder = reader.into_decoder().map_err(|e| e.to_string())?;
    let need = decode_cost(&decoder);
    if need > max_bytes {
        return Err(format!(
            "decoding it takes {need} bytes, more than the {max_bytes} allowed"
        ));
    }
    let img = image::DynamicImage::from_decoder(decoder).map_err(|e| e.to_string())?;
    // RGBA8 images become texels without a copy; others are converted once.
    let rgba = img.into_rgba8();
    let (w, h) = rgba.dimensions();
    let texels: Vec<[u8; 4]> = match bytemuck::allocation::try_cast_vec(rgba.into_raw()) {
        Ok(t) => t,
        Err((_, raw)) => raw.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect(),
    };
    Texture::from_rgba8(w, h, texels).ok_or_else(|| "the image is empty".to_string())
}

impl Texture {
    /// This texture reduced to `level` of its pyramid (each halving frees the level before).
    pub fn reduce_to(mut self, level: u32, enc: Encoding) -> Texture {
        while self.level < level && (self.width > 1 || self.height > 1) {
            self = self.halve(enc);
        }
        self.texels.shrink_to_fit();
        self
    }
}

/// The bytes decoding takes at its peak: the decoder's buffer, and the RGBA8 copy unless it is RGBA8.
fn decode_cost(d: &impl image::ImageDecoder) -> u64 {
    let (w, h) = d.dimensions();
    let copy = if d.color_type() == image::ColorType::Rgba8 {
        0
    } else {
        w as u64 * h as u64 * 4
    };
    d.total_bytes().saturating_add(copy)
}

/// The dimensions an image's header declares and the bytes decoding it takes at its peak, from its
/// first bytes (without decoding it).
pub fn header(bytes: &[u8]) -> Option<((u32, u32), u64)> {
    use image::ImageDecoder;
    let format = image::guess_format(bytes).ok()?;
    let d = image::ImageReader::with_format(std::io::Cursor::new(bytes), format)
        .into_decoder()
        .ok()?;
    Some((d.dimensions(), decode_cost(&d)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checker(n: u32) -> Texture {
        let texels = (0..n * n)
            .map(|i| {
                let (x, y) = (i % n, i / n);
                if (x + y) % 2 == 0 {
                    [255, 255, 255, 255]
                } else {
                    [0, 0, 0, 0]
                }
            })
            .collect();
        Texture::from_rgba8(n, n, texels).unwrap()
    }

    const NEAREST_REPEAT: TexSampler = TexSampler {
        wrap_s: 10497,
        wrap_t: 10497,
        nearest: true,
    };

    #[test]
    fn wrap_modes_fold_texel_indices_as_gltf_says() {
        assert_eq!(
            (-3..5).map(|i| wrap(i, 3, 10497)).collect::<Vec<_>>(),
            [0, 1, 2, 0, 1, 2, 0, 1]
        );
        assert_eq!(
            (-3..5).map(|i| wrap(i, 3, CLAMP_TO_EDGE)).collect::<Vec<_>>(),
            [0, 0, 0, 0, 1, 2, 2, 2]
        );
        assert_eq!(
            (-3..7).map(|i| wrap(i, 3, MIRRORED_REPEAT)).collect::<Vec<_>>(),
            [2, 1, 0, 0, 1, 2, 2, 1, 0, 0]
        );
    }

    #[test]
    fn nearest_and_bilinear_samples_are_exact_on_a_checker() {
        let t = checker(2);
        let s = NEAREST_REPEAT;
        assert_eq!(t.sample(Vec2::new(0.25, 0.25), &s, Encoding::Linear).w, 1.0);
        assert_eq!(t.sample(Vec2::new(0.75, 0.25), &s, Encoding::Linear).w, 0.0);
        // REPEAT: one period on is the same texel.
        assert_eq!(t.sample(Vec2::new(1.75, -0.75), &s, Encoding::Linear).w, 0.0);
        let bl = TexSampler { nearest: false, ..s };
        // Texel centres are exact; the corner shared by all four is their mean.
        assert_eq!(t.sample(Vec2::new(0.25, 0.75), &bl, Encoding::Linear).w, 0.0);
        assert!((t.sample(Vec2::new(0.5, 0.5), &bl, Encoding::Linear).w - 0.5).abs() < 1e-6);
    }

    #[test]
    fn colour_is_decoded_from_srgb_and_alpha_is_not() {
        let t = Texture::from_rgba8(1, 1, vec![[188, 188, 188, 128]]).unwrap();
        let v = t.sample(Vec2::new(0.5, 0.5), &NEAREST_REPEAT, Encoding::Srgb);
        assert!((v.x - srgb_to_linear(188.0 / 255.0)).abs() < 1e-6 && (v.x - 0.5).abs() < 0.01);
        assert!((v.w - 128.0 / 255.0).abs() < 1e-6);
        let l = t.sample(Vec2::new(0.5, 0.5), &NEAREST_REPEAT, Encoding::Linear);
        assert!((l.x - 188.0 / 255.0).abs() < 1e-6);
    }

    #[test]
    fn the_texture_transform_is_offset_rotation_scale() {
        let t = UvTransform::from_scene(Some(&TextureTransform {
            offset: [0.5, 0.25],
            rotation: std::f32::consts::FRAC_PI_2,
            scale: [2.0, 3.0],
            tex_coord: None,
        }));
        // S: (1, 0) -> (2, 0); R(pi/2) with [cos sin; -sin cos]: (2, 0) -> (0, -2); T: (0.5, -1.75).
        let p = t.apply(Vec2::new(1.0, 0.0));
        assert!((p - Vec2::new(0.5, -1.75)).length() < 1e-6, "{p}");
        assert!((t.area_scale() - 6.0).abs() < 1e-5);
    }

    #[test]
    fn halving_averages_colour_in_linear_space() {
        let t = Texture::from_rgba8(2, 1, vec![[255, 0, 0, 255], [0, 0, 0, 0]]).unwrap();
        let h = t.halve(Encoding::Srgb);
        assert_eq!((h.width(), h.height(), h.level), (1, 1, 1));
        // Linear mean 0.5 is sRGB 188; alpha is averaged as it is.
        assert_eq!(h.texels[0], [188, 0, 0, 128]);
        assert_eq!(t.halve(Encoding::Linear).texels[0], [128, 0, 0, 128]);
    }

    #[test]
    fn the_level_follows_the_footprint_within_its_bounds() {
        assert_eq!(level_for((4096, 4096), 1.0), 0);
        assert_eq!(level_for((4096, 4096), 16.0), 2);
        assert_eq!(level_for((4096, 4096), 15.9), 1);
        // Never below MIN_SIDE; an image no camera sees kept at UNSEEN_SIDE.
        assert_eq!(level_size((4096, 2048), level_for((4096, 2048), 1e30)), (64, 32));
        assert_eq!(
            level_size((4096, 2048), level_for((4096, 2048), f64::INFINITY)),
            (256, 128)
        );
        assert_eq!(level_for((32, 32), 1e30), 0);
    }

    #[test]
    fn png_bytes_decode_to_the_level_asked_and_garbage_is_refused() {
        let mut png = Vec::new();
        let img = image::RgbaImage::from_fn(8, 4, |x, _| image::Rgba([(x * 30) as u8, 0, 0, 255]));
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        assert_eq!(header(&png), Some(((8, 4), 8 * 4 * 4)));
        let t = decode_full(&png, 1 << 20).unwrap().reduce_to(1, Encoding::Linear);
        assert_eq!((t.width(), t.height(), t.full), (4, 2, (8, 4)));
        assert_eq!(t.texels[0], [15, 0, 0, 255]);
        assert!(decode_full(b"not an image", 1 << 20).is_err());
        assert!(decode_full(&png[..png.len() / 2], 1 << 20).is_err());
        assert!(decode_full(&png, 16).is_err(), "the allocation limit holds");
    }
}
