//! Rendering an image of the proxy scene, the display tone mapping, and PNG / EXR output.
//!
//! Rows are traced in parallel in fixed bands; every pixel accumulates its samples in iteration order in
//! f64, so the image is bit-identical for a seed whatever the thread count.
//!
//! Tone mapping ([`tone_map`]) is a pure function of radiance, so the importance's outshining test
//! (ALGORITHM.md section 3.4) can use the same curve as the display: per channel, the radiance times
//! `exposure` goes through Narkowicz's fit of the ACES filmic curve ("ACES Filmic Tone Mapping Curve",
//! 2016, with its 0.6 input scale), is clamped to [0, 1], and is encoded with the sRGB transfer function
//! (IEC 61966-2-1). PNG files hold that (8-bit sRGB); EXR files hold the linear radiance.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use glam::Vec3;
use rayon::prelude::*;
use serde::Serialize;

use super::camera::Camera;
use super::path::{trace_pixel_sample, CameraPass, NoObserver, PathObserver, PathRecord, TraceSettings};
use super::scene::ProxyScene;
use crate::error::{Error, Result};

/// Rows per band of parallel work (fixed, so that band boundaries do not depend on the thread count).
pub const BAND_ROWS: u32 = 4;

/// What to render.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions {
    pub width: u32,
    pub height: u32,
    /// Samples (iterations) per pixel.
    pub spp: u32,
    pub seed: u64,
    /// Bounces (see [`super::path`]).
    pub max_depth: u32,
    /// Russian roulette starts at this depth.
    pub rr_depth: u32,
    /// Radiance of rays leaving the scene.
    pub background: [f32; 3],
    /// A camera other than the scene's.
    pub camera: Option<Camera>,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            width: 800,
            height: 600,
            spp: 16,
            seed: 0,
            max_depth: 16,
            rr_depth: 3,
            background: [0.0; 3],
            camera: None,
        }
    }
}

impl RenderOptions {
    /// The path loop's settings.
    pub fn settings(&self) -> TraceSettings {
        TraceSettings {
            max_depth: self.max_depth,
            rr_depth: self.rr_depth,
            background: Vec3::from(self.background).max(Vec3::ZERO),
        }
    }

    /// The camera: the given one, the scene's, or one framing the scene.
    pub fn camera_for(&self, scene: &ProxyScene) -> Camera {
        self.camera
            .unwrap_or_else(|| scene.camera(self.width.max(1) as f32 / self.height.max(1) as f32))
    }
}

/// A linear RGB image, row-major from the top left.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<[f32; 3]>,
}

impl Image {
    /// A black image.
    pub fn new(width: u32, height: u32) -> Image {
        Image {
            width,
            height,
            pixels: vec![[0.0; 3]; width as usize * height as usize],
        }
    }

    /// The pixel at `(x, y)`.
    pub fn get(&self, x: u32, y: u32) -> [f32; 3] {
        self.pixels
            .get(y as usize * self.width as usize + x as usize)
            .copied()
            .unwrap_or([0.0; 3])
    }

    /// The geometric mean of the luminance of the pixels that show anything (luminance above zero and
    /// finite), or `None` if none does. Pixels of nothing (an empty background) are left out, so that a
    /// small object against black is exposed for itself.
    pub fn log_average_luminance(&self) -> Option<f64> {
        let (mut sum, mut n) = (0.0f64, 0u64);
        for p in &self.pixels {
            let l = super::sampling::luminance(Vec3::from(*p)) as f64;
            if l > 0.0 && l.is_finite() {
                sum += l.ln();
                n += 1;
            }
        }
        (n > 0).then(|| (sum / n as f64).exp())
    }

    /// Tone-mapped 8-bit sRGB bytes (RGB, row-major).
    pub fn to_srgb8(&self, exposure: f32) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.pixels.len() * 3);
        for p in &self.pixels {
            out.extend(srgb8(*p, exposure));
        }
        out
    }

    /// Write a tone-mapped 8-bit sRGB PNG.
    pub fn write_png(&self, path: &Path, exposure: f32) -> Result<()> {
        write_rgb8_png(path, self.width, self.height, &self.to_srgb8(exposure))
    }

    /// Write the linear radiance as a 32-bit float RGB OpenEXR file.
    pub fn write_exr(&self, path: &Path) -> Result<()> {
        let w = self.width as usize;
        exr::prelude::write_rgb_file(path, w, self.height as usize, |x, y| {
            let p = self.pixels.get(y * w + x).copied().unwrap_or([0.0; 3]);
            (p[0], p[1], p[2])
        })
        .map_err(|e| match e {
            exr::error::Error::Io(io) => Error::io(path, io),
            other => Error::io(path, std::io::Error::other(other.to_string())),
        })
    }

    /// Mean of every pixel.
    pub fn mean(&self) -> [f64; 3] {
        let mut s = [0.0f64; 3];
        for p in &self.pixels {
            for k in 0..3 {
                s[k] += p[k] as f64;
            }
        }
        let n = self.pixels.len().max(1) as f64;
        s.map(|x| x / n)
    }
}

/// Narkowicz's ACES filmic fit.
#[inline]
fn aces(x: f32) -> f32 {
    let (a, b, c, d, e) = (2.51, 0.03, 2.43, 0.59, 0.14);
    (x * (a * x + b)) / (x * (c * x + d) + e)
}

/// The sRGB transfer function (linear [0, 1] to encoded [0, 1]).
#[inline]
pub fn srgb_oetf(x: f32) -> f32 {
    if x <= 0.003_130_8 {
        12.92 * x
    } else if x >= 1.0 {
        1.0
    } else {
        (1.055 * x.powf(1.0 / 2.4) - 0.055).min(1.0)
    }
}

/// The display tone mapping with exposure 1: radiance to encoded sRGB in [0, 1].
pub fn tone_map(rgb: [f32; 3]) -> [f32; 3] {
    tone_map_exposure(rgb, 1.0)
}

/// How a render is exposed for display: a fixed exposure value (the radiance is scaled by `2^EV`), or
/// automatic, from the image's log-average luminance ([`Exposure::of`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Exposure {
    Auto,
    Ev(f32),
}

/// The log-average luminance an automatic exposure maps to the curve's input 0.18 (Reinhard et al.
/// 2002's middle grey), i.e. `0.6 * scale * L_avg = 0.18`.
pub const AUTO_KEY: f64 = 0.18;

impl Exposure {
    /// What a job recorded before it had an exposure setting: the radiance as it is (EV 0).
    pub fn legacy() -> Exposure {
        Exposure::Ev(0.0)
    }

    /// The scale factor for `image`: `2^EV`, or `0.18 / (0.6 L_avg)` (1 for an image that shows nothing).
    /// Automatic exposure makes the picture independent of the light's units: a scene lit by a
    /// 108,703 cd lamp (Blender's 2000 W point light) looks as one lit by 1 cd does.
    pub fn of(self, image: &Image) -> f32 {
        match self {
            Exposure::Ev(ev) => 2f32.powf(ev),
            Exposure::Auto => match image.log_average_luminance() {
                Some(l) if l > 0.0 => ((AUTO_KEY / 0.6) / l) as f32,
                _ => 1.0,
            },
        }
    }

    /// Parse `auto` or an exposure value (`-2`, `1.5`).
    pub fn parse(s: &str) -> std::result::Result<Exposure, String> {
        if s == "auto" {
            return Ok(Exposure::Auto);
        }
        match s.parse::<f32>() {
            Ok(ev) if ev.is_finite() && ev.abs() <= 64.0 => Ok(Exposure::Ev(ev)),
            _ => Err(format!(
                "expected 'auto' or an exposure value in stops (-64 to 64), not '{s}'"
            )),
        }
    }
}

/// The display tone mapping: `srgb(clamp(aces(0.6 * exposure * c)))` per channel; NaN and negative
/// values map to 0.
/// One pixel of [`Image::to_srgb8`]: linear radiance tone-mapped at `exposure` to 8-bit sRGB.
pub fn srgb8(rgb: [f32; 3], exposure: f32) -> [u8; 3] {
    tone_map_exposure(rgb, exposure).map(|c| (c * 255.0 + 0.5).clamp(0.0, 255.0) as u8)
}

/// Write 8-bit RGB bytes (row-major, `width x height`) as a PNG.
pub fn write_rgb8_png(path: &Path, width: u32, height: u32, bytes: &[u8]) -> Result<()> {
    image::save_buffer_with_format(
        path,
        bytes,
        width,
        height,
        image::ExtendedColorType::Rgb8,
        image::ImageFormat::Png,
    )
    .map_err(|e| match e {
        image::ImageError::IoError(io) => Error::io(path, io),
        other => Error::io(path, std::io::Error::other(other.to_string())),
    })
}

pub fn tone_map_exposure(rgb: [f32; 3], exposure: f32) -> [f32; 3] {
    rgb.map(|c| {
        let x = c * exposure * 0.6;
        if x > 0.0 {
            let y = if x.is_finite() { aces(x) } else { 1.0 };
            srgb_oetf(y.clamp(0.0, 1.0))
        } else {
            0.0
        }
    })
}

/// Render an image of the scene.
pub fn render(scene: &ProxyScene, opts: &RenderOptions) -> Image {
    render_observed(scene, opts, |_| NoObserver, None).0
}

/// Render with a progress callback `progress(rows done, rows total)`, called from worker threads.
pub fn render_with_progress(scene: &ProxyScene, opts: &RenderOptions, progress: &(dyn Fn(u64, u64) + Sync)) -> Image {
    render_observed(scene, opts, |_| NoObserver, Some(progress)).0
}

/// Samples a pixel from which a render's camera rays test per-pixel lists of triangles
/// ([`CameraPass::with_lists`]; the same image).
const LISTS_FROM_SPP: u32 = 8;

/// Render while observers watch the paths: `make(band)` creates the observer of one band of
/// [`BAND_ROWS`] rows; the observers come back in band order, so whatever they gathered can be merged in
/// a fixed order.
pub fn render_observed<O, F>(
    scene: &ProxyScene,
    opts: &RenderOptions,
    make: F,
    progress: Option<&(dyn Fn(u64, u64) + Sync)>,
) -> (Image, Vec<O>)
where
    O: PathObserver + Send,
    F: Fn(u32) -> O + Sync,
{
    let (w, h) = (opts.width, opts.height);
    let camera = opts.camera_for(scene);
    let settings = opts.settings();
    let pass = CameraPass::new(scene, &camera, opts, &settings);
    // The lists' making (every flat triangle projected) pays from a few samples a pixel.
    let pass = if opts.spp >= LISTS_FROM_SPP {
        pass.with_lists(scene.scratch_budget())
    } else {
        pass
    };
    let bands = h.div_ceil(BAND_ROWS);
    let done = AtomicU64::new(0);
    let results: Vec<(Vec<[f32; 3]>, O)> = (0..bands)
        .into_par_iter()
        .map(|b| {
            let mut obs = make(b);
            let y0 = b * BAND_ROWS;
            let y1 = (y0 + BAND_ROWS).min(h);
            let mut out = Vec::with_capacity(((y1 - y0) * w) as usize);
            let mut record = PathRecord::default();
            for y in y0..y1 {
                for x in 0..w {
                    let mut acc = [0.0f64; 3];
                    for it in 0..opts.spp {
                        let l = trace_pixel_sample(&pass, (x, y), it, &mut record, &mut obs);
                        acc[0] += l.x as f64;
                        acc[1] += l.y as f64;
                        acc[2] += l.z as f64;
                    }
                    let n = opts.spp.max(1) as f64;
                    out.push(acc.map(|c| (c / n) as f32));
                }
                let d = done.fetch_add(1, Ordering::Relaxed) + 1;
                if let Some(p) = progress {
                    p(d, h as u64);
                }
            }
            (out, obs)
        })
        .collect();
    let mut img = Image {
        width: w,
        height: h,
        pixels: Vec::with_capacity(w as usize * h as usize),
    };
    let mut observers = Vec::with_capacity(results.len());
    for (px, o) in results {
        img.pixels.extend_from_slice(&px);
        observers.push(o);
    }
    (img, observers)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tone_mapping_is_monotonic_and_bounded() {
        assert_eq!(tone_map([0.0, -1.0, f32::NAN]), [0.0, 0.0, 0.0]);
        assert_eq!(tone_map([f32::INFINITY; 3]), [1.0; 3]);
        let mut last = 0.0;
        for i in 1..2000 {
            let x = i as f32 * 0.01;
            let y = tone_map([x; 3])[0];
            assert!(y >= last && y <= 1.0, "{x} -> {y}");
            last = y;
        }
        // Mid grey 0.18 at exposure 1 lands in the lower middle of the display range.
        let g = tone_map([0.18; 3])[0];
        assert!(g > 0.25 && g < 0.5, "{g}");
        assert!((srgb_oetf(1.0) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn png_and_exr_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let mut img = Image::new(3, 2);
        img.pixels[0] = [1.0, 0.5, 0.25];
        img.pixels[5] = [10.0, 0.0, 2.0];
        let png = dir.path().join("a.png");
        img.write_png(&png, 1.0).unwrap();
        let back = image::open(&png).unwrap().to_rgb8();
        assert_eq!(back.dimensions(), (3, 2));
        assert_eq!(back.as_raw(), &img.to_srgb8(1.0));
        let exr_path = dir.path().join("a.exr");
        img.write_exr(&exr_path).unwrap();
        let read = exr::prelude::read_first_rgba_layer_from_file(
            &exr_path,
            |res, _| vec![[0.0f32; 3]; res.width() * res.height()],
            |px: &mut Vec<[f32; 3]>, pos, (r, g, b, _a): (f32, f32, f32, f32)| {
                px[pos.y() * 3 + pos.x()] = [r, g, b];
            },
        )
        .unwrap();
        assert_eq!(read.layer_data.channel_data.pixels, img.pixels);
        let e = img.write_png(&dir.path().join("missing/dir/a.png"), 1.0).unwrap_err();
        assert!(e.to_string().contains("a.png"), "{e}");
    }
}

/// Wall-clock seconds of [`render_file`]'s steps.
#[derive(Clone, Debug, Serialize)]
pub struct RenderTimings {
    pub load_seconds: f64,
    pub render_seconds: f64,
}

/// What [`render_file`] did.
#[derive(Clone, Debug, Serialize)]
pub struct RenderReport {
    pub image: std::path::PathBuf,
    pub width: u32,
    pub height: u32,
    pub spp: u32,
    pub seed: u64,
    pub proxy_memory_bytes: u64,
    /// Meshes the tracer could not take, with why.
    pub skipped: Vec<super::SkippedMesh>,
    /// What was assumed for what the scene lacks ([`ProxyScene::defaults_used`]).
    pub warnings: Vec<String>,
    /// The exposure asked for, the scale it came to (applied to the PNG, not to EXR), and the image's
    /// log-average luminance it was computed from.
    pub exposure: Exposure,
    pub exposure_scale: f32,
    pub log_average_luminance: Option<f64>,
    pub timings: RenderTimings,
}

impl RenderReport {
    /// The report as one line.
    pub fn text(&self) -> String {
        format!(
            "rendered {} ({}x{}, {} spp) in {:.2} s; proxy scene {} in memory; exposure {}\n",
            self.image.display(),
            self.width,
            self.height,
            self.spp,
            self.timings.render_seconds,
            crate::util::human_bytes(self.proxy_memory_bytes),
            match self.exposure {
                Exposure::Auto => format!("auto ({:+.2} EV)", self.exposure_scale.log2()),
                Exposure::Ev(ev) => format!("{ev:+.2} EV"),
            }
        )
    }
}

/// Render `generation` (the latest when `None`) of `store` to `out`: PNG (tone-mapped) or EXR (linear),
/// after the extension, with a progress bar unless `quiet`.
/// Textures are kept within what `memory_limit` leaves beside the proxy.
#[allow(clippy::too_many_arguments)] // each is a separate user setting of `meshlight render`
pub fn render_file(
    store: &crate::store::Store,
    generation: Option<u32>,
    out: &Path,
    opts: &RenderOptions,
    cameras: &[String],
    exposure: Exposure,
    quiet: bool,
    memory_limit: u64,
    environment: Option<&super::EnvironmentSpec>,
) -> Result<RenderReport> {
    use crate::error::Setting;
    let ext = out
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if ext != "png" && ext != "exr" {
        return Err(Error::usage(format!("{}: write .png or .exr", out.display())));
    }
    for (setting, value) in [
        (Setting::Width, opts.width),
        (Setting::Height, opts.height),
        (Setting::Samples, opts.spp),
    ] {
        if value == 0 {
            return Err(Error::invalid(setting, "must be at least 1"));
        }
    }
    let t0 = std::time::Instant::now();
    let mut scene = ProxyScene::load(store, generation)?;
    if let Some(env) = environment {
        scene.set_environment(env.load()?);
    }
    scene.load_textures(
        store,
        super::scene::TextureView {
            height: opts.height,
            budget: memory_limit.saturating_sub(scene.memory_bytes()),
        },
    )?;
    scene.set_scratch_budget(memory_limit.saturating_sub(scene.memory_bytes()));
    let opts = &RenderOptions {
        camera: match opts.camera {
            Some(c) => Some(c),
            None => scene
                .pick_cameras(cameras, opts.width.max(1) as f32 / opts.height.max(1) as f32)?
                .first()
                .copied(),
        },
        ..opts.clone()
    };
    let load_seconds = t0.elapsed().as_secs_f64();
    let progress = crate::util::Progress::new("render", opts.width as u64 * opts.height as u64, false, quiet);
    let image = render_with_progress(&scene, opts, &|done, _| progress.set(done));
    progress.finish();
    let render_seconds = t0.elapsed().as_secs_f64() - load_seconds;
    // PNG is exposed for display; EXR stays linear radiance.
    let scale = exposure.of(&image);
    if ext == "png" {
        image.write_png(out, scale)?;
    } else {
        image.write_exr(out)?;
    }
    Ok(RenderReport {
        image: out.to_path_buf(),
        width: opts.width,
        height: opts.height,
        spp: opts.spp,
        seed: opts.seed,
        proxy_memory_bytes: scene.memory_bytes(),
        skipped: scene.skipped().to_vec(),
        warnings: scene.defaults_used(),
        exposure,
        exposure_scale: scale,
        log_average_luminance: image.log_average_luminance(),
        timings: RenderTimings {
            load_seconds,
            render_seconds,
        },
    })
}
