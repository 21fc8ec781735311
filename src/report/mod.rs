//! The report page of a reduction job: an HTML page comparing the original and the reduced scene.
//!
//! [`write()`] puts into one directory `index.html` and the pictures it shows: the two renders from the
//! scene camera side by side (`original.png`, `reduced.png`, tone-mapped exactly like `meshlight render`
//! PNGs, at the exposure [`ReportInput::exposure`] gives, the job's automatic one from the original
//! render), their difference (`difference.png`, the ꟻLIP error
//! map through the magma colour map, see [`difference_image`]), the importance heat map (`heatmap.png`)
//! and the shadow masks (`shadow_mask.png`) when given, a table per mesh, the job summary, and the image
//! error ([`image_error`]: RMSE and ꟻLIP between the two renders).
//!
//! The error metric is LDR-ꟻLIP (Andersson et al., "ꟻLIP: A Difference Evaluator for Alternating
//! Images", HPG 2020) on the tone-mapped sRGB renders, implemented in [`flip`] after the reference
//! implementation NVlabs/flip and checked against its `flip-evaluator` package.
//!
//! The page is a single self-contained file (inline CSS, no scripts) referencing the PNGs by relative
//! name; every text that goes into it is HTML-escaped (mesh names come from user files). Every file is
//! written under a temporary name in the directory and renamed into place, the page last, so a crash never
//! leaves a half-written file nor a page naming a picture that is not there.

pub mod flip;
mod html;

use std::io::Write;
use std::path::{Path, PathBuf};

use image::ImageEncoder;
use rayon::prelude::*;
use serde::Serialize;

use crate::error::{Error, IoContext, Result};
use crate::export::OutFile;
use crate::trace::{tone_map, Image};

pub use html::escape;

/// File names inside the report directory.
pub const INDEX_FILE: &str = "index.html";
pub const ORIGINAL_FILE: &str = "original.png";
pub const REDUCED_FILE: &str = "reduced.png";
pub const DIFFERENCE_FILE: &str = "difference.png";
pub const HEATMAP_FILE: &str = "heatmap.png";
pub const SHADOW_MASK_FILE: &str = "shadow_mask.png";
/// Every file a report may consist of.
pub const FILES: [&str; 6] = [
    INDEX_FILE,
    ORIGINAL_FILE,
    REDUCED_FILE,
    DIFFERENCE_FILE,
    HEATMAP_FILE,
    SHADOW_MASK_FILE,
];

/// One line of the per-mesh table.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct MeshRow {
    pub name: String,
    pub vertices_before: u64,
    pub vertices_after: u64,
    pub triangles_before: u64,
    pub triangles_after: u64,
    /// Fraction of the scene's vertex target given to this mesh, in [0, 1].
    pub budget_share: f64,
    /// Importance sums of the mesh: view, irradiance, silhouette, shadow.
    pub view: f64,
    pub irradiance: f64,
    pub silhouette: f64,
    pub shadow: f64,
    /// "reduced", "kept", "skipped: ...", ...
    pub status: String,
}

/// What the page shows.
#[derive(Clone, Debug)]
pub struct ReportInput<'a> {
    pub title: String,
    /// The renders of the original and the reduced scene: linear radiance, same size.
    pub original: &'a Image,
    pub reduced: &'a Image,
    /// Display images (encoded sRGB in [0, 1]): [`crate::importance::heatmap`] and
    /// [`crate::importance::ShadowMasks::image`].
    pub heatmap: Option<&'a Image>,
    pub shadow_mask: Option<&'a Image>,
    pub meshes: Vec<MeshRow>,
    /// Key / value lines: mode, reduction, passes, vertex totals, timings, ...
    pub summary: Vec<(String, String)>,
    /// The display exposure scale of both renders and of the error between them.
    pub exposure: f32,
}

/// The difference between two renders.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ImageError {
    /// RMSE of the tone-mapped display values in [0, 1], over all pixels and channels.
    pub rmse: f64,
    /// RMSE of the linear radiance, over all pixels and channels.
    pub rmse_linear: f64,
    /// Mean and largest per-pixel LDR-ꟻLIP error (in [0, 1]) of the tone-mapped renders.
    pub flip_mean: f64,
    pub flip_max: f64,
}

/// The files a report consists of.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReportFiles {
    pub index: PathBuf,
    pub original: PathBuf,
    pub reduced: PathBuf,
    pub difference: PathBuf,
    pub heatmap: Option<PathBuf>,
    pub shadow_mask: Option<PathBuf>,
    /// At the exposure of the pictures.
    pub error: ImageError,
    /// That exposure, in stops.
    pub exposure_ev: f32,
}

fn check(img: &Image, what: &str) -> Result<()> {
    let n = img.width as u64 * img.height as u64;
    if img.pixels.len() as u64 != n {
        return Err(Error::internal(format!(
            "report: the {what} image has {} pixels, not {} × {}",
            img.pixels.len(),
            img.width,
            img.height
        )));
    }
    Ok(())
}

fn display(img: &Image, exposure: f32) -> Vec<[f32; 3]> {
    img.pixels
        .par_iter()
        .map(|p| crate::trace::tone_map_exposure(*p, exposure))
        .collect()
}

/// The error between the renders `a` (reference) and `b` (test), both linear radiance. The display
/// values are [`tone_map`] at exposure 1, as `meshlight render` writes them. Errors if the sizes differ.
pub fn image_error(a: &Image, b: &Image) -> Result<ImageError> {
    image_error_at(a, b, 1.0)
}

/// The error between two renders of the display values at `exposure` (the scale of the radiance), so that
/// scenes in different units are compared as they are seen (e.g. at the original's automatic exposure).
pub fn image_error_at(a: &Image, b: &Image, exposure: f32) -> Result<ImageError> {
    compare(a, b, exposure).map(|(e, _)| e)
}

/// The error and the ꟻLIP map, of the display values at `exposure`.
fn compare(a: &Image, b: &Image, exposure: f32) -> Result<(ImageError, Vec<f32>)> {
    check(a, "original")?;
    check(b, "reduced")?;
    if (a.width, a.height) != (b.width, b.height) {
        return Err(Error::internal(format!(
            "report: the renders differ in size ({} × {} and {} × {})",
            a.width, a.height, b.width, b.height
        )));
    }
    let n = a.pixels.len();
    if n == 0 {
        return Ok((ImageError::default(), Vec::new()));
    }
    let (da, db) = (display(a, exposure), display(b, exposure));
    let mean_sq = |x: &[[f32; 3]], y: &[[f32; 3]], f: fn(f32) -> f64| -> f64 {
        let s: f64 = x
            .iter()
            .zip(y)
            .map(|(p, q)| (0..3).map(|k| (f(p[k]) - f(q[k])).powi(2)).sum::<f64>())
            .sum();
        s / (3 * n) as f64
    };
    let linear = |c: f32| if c.is_nan() { 0.0 } else { c as f64 };
    let map = flip::flip_map(&da, &db, a.width as usize, a.height as usize, flip::default_ppd());
    let error = ImageError {
        rmse: mean_sq(&da, &db, |c| c as f64).sqrt(),
        rmse_linear: mean_sq(&a.pixels, &b.pixels, linear).sqrt(),
        flip_mean: map.iter().map(|&v| v as f64).sum::<f64>() / n as f64,
        flip_max: map.iter().copied().fold(0.0f32, f32::max) as f64,
    };
    Ok((error, map))
}

fn magma_image(width: u32, height: u32, map: &[f32]) -> Image {
    Image {
        width,
        height,
        pixels: map.iter().map(|&v| flip::magma(v)).collect(),
    }
}

/// The difference picture of the renders `a` and `b` (linear radiance): the per-pixel ꟻLIP error of their
/// display values through the magma colour map (black: no visible difference, through purple and orange
/// to pale yellow: the largest). It is a display image (encoded sRGB in [0, 1]; write it with
/// [`crate::importance::write_display_png`]). If the sizes differ, the part both cover is compared.
pub fn difference_image(a: &Image, b: &Image) -> Image {
    let (w, h) = (a.width.min(b.width), a.height.min(b.height));
    let crop = |img: &Image| -> Vec<[f32; 3]> {
        (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| tone_map(img.get(x, y)))
            .collect()
    };
    let map = flip::flip_map(&crop(a), &crop(b), w as usize, h as usize, flip::default_ppd());
    let mut out = magma_image(w, h, &map);
    // flip_map is empty for an empty image: keep the pixel count consistent.
    out.pixels.resize(w as usize * h as usize, [0.0; 3]);
    out
}

/// Encode 8-bit RGB as PNG into `dst`, atomically.
fn write_png(dst: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<PathBuf> {
    let mut out = OutFile::create(dst)?;
    image::codecs::png::PngEncoder::new(out.writer())
        .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| match e {
            image::ImageError::IoError(io) => Error::io(dst, io),
            other => Error::io(dst, std::io::Error::other(other.to_string())),
        })?;
    out.commit()
}

/// Write the report into `dir` (created if missing): the pictures, then `index.html`.
pub fn write(dir: &Path, input: &ReportInput) -> Result<ReportFiles> {
    let (error, map) = compare(input.original, input.reduced, input.exposure)?;
    let (w, h) = (input.original.width, input.original.height);
    if w == 0 || h == 0 {
        return Err(Error::internal("report: the renders are empty (0 pixels)"));
    }
    for (img, what) in [(input.heatmap, "heat map"), (input.shadow_mask, "shadow mask")] {
        if let Some(img) = img {
            check(img, what)?;
            if img.width == 0 || img.height == 0 {
                return Err(Error::internal(format!("report: the {what} image is empty (0 pixels)")));
            }
        }
    }
    std::fs::create_dir_all(dir).at(dir)?;
    let original = write_png(&dir.join(ORIGINAL_FILE), w, h, &input.original.to_srgb8(input.exposure))?;
    let reduced = write_png(&dir.join(REDUCED_FILE), w, h, &input.reduced.to_srgb8(input.exposure))?;
    let difference = write_png(
        &dir.join(DIFFERENCE_FILE),
        w,
        h,
        &crate::importance::display_bytes(&magma_image(w, h, &map)),
    )?;
    let optional = |img: Option<&Image>, name: &str| -> Result<Option<PathBuf>> {
        img.map(|img| {
            write_png(
                &dir.join(name),
                img.width,
                img.height,
                &crate::importance::display_bytes(img),
            )
        })
        .transpose()
    };
    let heatmap = optional(input.heatmap, HEATMAP_FILE)?;
    let shadow_mask = optional(input.shadow_mask, SHADOW_MASK_FILE)?;

    let page = html::page(input, &error, heatmap.is_some(), shadow_mask.is_some());
    let index = dir.join(INDEX_FILE);
    let mut out = OutFile::create(&index)?;
    out.writer().write_all(page.as_bytes()).at(&index)?;
    let index = out.commit()?;
    Ok(ReportFiles {
        index,
        original,
        reduced,
        difference,
        heatmap,
        shadow_mask,
        error,
        exposure_ev: input.exposure.log2(),
    })
}

#[cfg(test)]
mod tests;
