//! LDR-ꟻLIP: the perceptual difference of two display images.
//!
//! Implements Andersson, Nilsson, Akenine-Möller, Oskarsson, Åström and Fairchild, "ꟻLIP: A Difference
//! Evaluator for Alternating Images" (HPG 2020, PACMCGIT 3(2) 15), following the reference implementation
//! NVlabs/flip (`FLIP.h`, BSD-3-Clause, version 1.x) step by step and in the same `f32` arithmetic, so the
//! error maps agree with the reference's `flip_evaluator` package to about 1e-6:
//!
//! * colour pipeline: encoded sRGB in [0, 1] is linearised, taken to the YCxCz opponent space (a linear
//!   version of CIELAB, D65), and each channel is filtered with the contrast sensitivity function as a
//!   separable sum of Gaussians (blue-yellow is a sum of two, split into two separable passes as in the
//!   reference's `separatedConvolutions.pdf`); the filtered colour is clamped in linear RGB, taken to
//!   CIELAB, Hunt-adjusted (`a, b *= 0.01 L`), and compared with the HyAB distance raised to `qc`, then
//!   remapped so that `pc cmax` maps to `pt` and `cmax` (green against blue) to 1;
//! * feature pipeline: the achromatic channel (normalised to [0, 1]) is filtered with the first and
//!   second derivatives of a Gaussian of standard deviation `0.5 gw ppd`, giving edge and point
//!   strengths; the feature difference is `(max(|Δedge|, |Δpoint|) / √2)^qf`;
//! * the error is `ΔE_c^(1 - ΔE_f)` per pixel.
//!
//! Borders are handled by clamping to the nearest pixel, as the reference does.

use rayon::prelude::*;

/// Pixels per degree for a 0.7 m wide, 3840 pixel monitor seen from 0.7 m (the reference default, ≈67).
pub fn default_ppd() -> f32 {
    ppd(0.7, 3840.0, 0.7)
}

/// Pixels per degree at viewing distance `dist` (m) of a monitor `resolution_x` pixels and `width` m wide.
pub fn ppd(dist: f32, resolution_x: f32, width: f32) -> f32 {
    dist * (resolution_x / width) * (std::f32::consts::PI / 180.0)
}

/// The largest pixels per degree accepted (the filters grow linearly with it).
pub const MAX_PPD: f32 = 10_000.0;

const PI: f32 = std::f32::consts::PI;
const QC: f32 = 0.7;
const PC: f32 = 0.4;
const PT: f32 = 0.95;
const GW: f32 = 0.082;
const QF: f32 = 0.5;

/// CSF Gaussians (paper table 1): amplitudes `a` and scales `b` for Y, Cx, Cz; the second Gaussian is
/// used by Cz only.
const A1: [f32; 3] = [1.0, 1.0, 34.1];
const B1: [f32; 3] = [0.0047, 0.0053, 0.04];
const A2: [f32; 3] = [0.0, 0.0, 13.5];
const B2: [f32; 3] = [1.0e-5, 1.0e-5, 0.025];

/// D65 white and its inverse, as in the reference.
const WHITE: [f32; 3] = [0.95042855, 1.0, 1.0889003];
const INV_WHITE: [f32; 3] = [1.0521569, 1.0, 0.9183577];

fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

fn linear_rgb_to_xyz(c: [f32; 3]) -> [f32; 3] {
    // The sRGB (D65) primaries as exact ratios, as in the reference.
    let m = [
        [10135552.0 / 24577794.0, 8788810.0 / 24577794.0, 4435075.0 / 24577794.0],
        [2613072.0 / 12288897.0, 8788810.0 / 12288897.0, 887015.0 / 12288897.0],
        [1425312.0 / 73733382.0, 8788810.0 / 73733382.0, 70074185.0 / 73733382.0],
    ];
    m.map(|r: [f32; 3]| r[0] * c[0] + r[1] * c[1] + r[2] * c[2])
}

fn xyz_to_linear_rgb(c: [f32; 3]) -> [f32; 3] {
    let m = [
        [3.2410033, -1.5373989, -0.49861586],
        [-0.96922433, 1.8759301, 0.041554224],
        [0.055639423, -0.2040112, 1.0571489],
    ];
    m.map(|r: [f32; 3]| r[0] * c[0] + r[1] * c[1] + r[2] * c[2])
}

fn xyz_to_ycxcz(c: [f32; 3]) -> [f32; 3] {
    let (x, y, z) = (c[0] * INV_WHITE[0], c[1] * INV_WHITE[1], c[2] * INV_WHITE[2]);
    [116.0 * y - 16.0, 500.0 * (x - y), 200.0 * (y - z)]
}

fn ycxcz_to_xyz(c: [f32; 3]) -> [f32; 3] {
    let y = (c[0] + 16.0) / 116.0;
    let (x, z) = (y + c[1] / 500.0, y - c[2] / 200.0);
    [x * WHITE[0], y * WHITE[1], z * WHITE[2]]
}

fn xyz_to_lab(c: [f32; 3]) -> [f32; 3] {
    let delta = 6.0f32 / 29.0;
    let delta_cube = delta * delta * delta;
    let factor = 1.0 / (3.0 * delta * delta);
    let term = 4.0f32 / 29.0;
    let f = |v: f32| {
        if v > delta_cube {
            v.powf(1.0 / 3.0)
        } else {
            factor * v + term
        }
    };
    let (x, y, z) = (f(c[0] * INV_WHITE[0]), f(c[1] * INV_WHITE[1]), f(c[2] * INV_WHITE[2]));
    [116.0 * y - 16.0, 500.0 * (x - y), 200.0 * (y - z)]
}

/// Lab with the Hunt effect applied to the chroma.
fn hunt(lab: [f32; 3]) -> [f32; 3] {
    [lab[0], 0.01 * lab[0] * lab[1], 0.01 * lab[0] * lab[2]]
}

fn hyab(a: [f32; 3], b: [f32; 3]) -> f32 {
    let (da, db) = (a[1] - b[1], a[2] - b[2]);
    (a[0] - b[0]).abs() + (da * da + db * db).sqrt()
}

/// `cmax`: the distance between green and blue, the largest in the sRGB gamut.
fn max_distance() -> f32 {
    let green = hunt(xyz_to_lab(linear_rgb_to_xyz([0.0, 1.0, 0.0])));
    let blue = hunt(xyz_to_lab(linear_rgb_to_xyz([0.0, 0.0, 1.0])));
    hyab(green, blue).powf(QC)
}

/// The CSF Gaussian in the paper's form, `a sqrt(π / b) exp(-π² x² / b)`.
fn gaussian_ab(x2: f32, a: f32, b: f32) -> f32 {
    a * (PI / b).sqrt() * (-PI * PI * x2 / b).exp()
}

/// The square root of the amplitude: one factor of a separable term of the Cz sum of Gaussians.
fn gaussian_sqrt(x2: f32, a: f32, b: f32) -> f32 {
    (a * (PI / b).sqrt()).sqrt() * (-PI * PI * x2 / b).exp()
}

fn spatial_radius(ppd: f32) -> usize {
    let max_b = B1.iter().chain(B2.iter()).copied().fold(0.0f32, f32::max);
    (3.0 * (max_b / (2.0 * PI * PI)).sqrt() * ppd).ceil().max(0.0) as usize
}

/// The 1-D spatial filters: `[Y, Cx]` and the two Cz factors, each of width `2 r + 1`.
fn spatial_filters(ppd: f32, radius: usize) -> (Vec<[f32; 2]>, Vec<[f32; 2]>) {
    let dx = 1.0 / ppd;
    let mut ycx: Vec<[f32; 2]> = Vec::with_capacity(2 * radius + 1);
    let mut cz: Vec<[f32; 2]> = Vec::with_capacity(2 * radius + 1);
    let (mut sum_ycx, mut sum_cz) = ([0.0f32; 2], [0.0f32; 2]);
    for i in 0..=2 * radius {
        let x = (i as f32 - radius as f32) * dx;
        let x2 = x * x;
        let a = [gaussian_ab(x2, A1[0], B1[0]), gaussian_ab(x2, A1[1], B1[1])];
        let b = [gaussian_sqrt(x2, A1[2], B1[2]), gaussian_sqrt(x2, A2[2], B2[2])];
        for k in 0..2 {
            sum_ycx[k] += a[k];
            sum_cz[k] += b[k];
        }
        ycx.push(a);
        cz.push(b);
    }
    // Y and Cx sum to 1 each; the two Cz passes together sum to 1 in 2-D.
    let norm_cz = 1.0 / (sum_cz[0] * sum_cz[0] + sum_cz[1] * sum_cz[1]).sqrt();
    for w in &mut ycx {
        *w = [w[0] / sum_ycx[0], w[1] / sum_ycx[1]];
    }
    for w in &mut cz {
        *w = [w[0] * norm_cz, w[1] * norm_cz];
    }
    (ycx, cz)
}

/// The 1-D feature filter: Gaussian, first and second derivative, normalised as in the reference (the
/// Gaussian sums to 1, the positive and negative lobes of the derivatives to 1 and -1).
fn feature_filter(ppd: f32) -> Vec<[f32; 3]> {
    let sd = 0.5 * GW * ppd;
    let radius = (3.0 * sd).ceil().max(0.0) as i64;
    let mut f = Vec::with_capacity(2 * radius as usize + 1);
    let (mut g_sum, mut dg_pos, mut dg_neg, mut ddg_pos, mut ddg_neg) = (0.0f32, 0.0f32, 0.0f32, 0.0f32, 0.0f32);
    for i in -radius..=radius {
        let x = i as f32;
        let g = (-(x * x) / (2.0 * sd * sd)).exp();
        g_sum += g;
        let dg = -x * g;
        if dg > 0.0 {
            dg_pos += dg;
        } else {
            dg_neg -= dg;
        }
        let ddg = (x * x / (sd * sd) - 1.0) * g;
        if ddg > 0.0 {
            ddg_pos += ddg;
        } else {
            ddg_neg -= ddg;
        }
        f.push([g, dg, ddg]);
    }
    for w in &mut f {
        *w = [
            w[0] / g_sum,
            w[1] / if w[1] > 0.0 { dg_pos } else { dg_neg },
            w[2] / if w[2] > 0.0 { ddg_pos } else { ddg_neg },
        ];
    }
    f
}

/// Index of `i + d - r` clamped to `[0, n)`.
#[inline]
fn clamped(i: usize, d: usize, r: usize, n: usize) -> usize {
    (i + d).saturating_sub(r).min(n - 1)
}

/// Filter rows (x direction) of a `w × h` image in parallel: `out[y][x] = f(row y, x)`.
fn map_rows<T: Sync, U: Send + Copy + Default>(
    src: &[T],
    w: usize,
    h: usize,
    f: impl Fn(&[T], usize) -> U + Sync,
) -> Vec<U> {
    let mut out = vec![U::default(); w * h];
    out.par_chunks_mut(w).zip(src.par_chunks(w)).for_each(|(o, row)| {
        for (x, v) in o.iter_mut().enumerate() {
            *v = f(row, x);
        }
    });
    out
}

/// Filter columns (y direction) of a `w × h` image, row by row in parallel: every output pixel starts at
/// the default and `f(out, tap, input)` is applied for the taps `0..=2 radius` in order, the input being
/// the pixel `tap - radius` rows away (clamped to the image). The taps run in the reference's order, so
/// the sums round the same way.
fn filter_cols<S: Sync, T: Send + Copy + Default>(
    src: &[S],
    w: usize,
    h: usize,
    radius: usize,
    f: impl Fn(&mut T, usize, &S) + Sync,
) -> Vec<T> {
    let mut out = vec![T::default(); w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, o)| {
        for d in 0..=2 * radius {
            let row = &src[clamped(y, d, radius, h) * w..][..w];
            for (a, p) in o.iter_mut().zip(row) {
                f(a, d, p);
            }
        }
    });
    out
}

/// The per-pixel ꟻLIP error map (values in [0, 1], row-major) between a reference and a test image of
/// encoded sRGB colours, both `width × height`, at `ppd` pixels per degree. Values outside [0, 1] and NaN
/// are clamped first. An empty or inconsistent input (pixel counts not `width × height`, `ppd` not in
/// (0, [`MAX_PPD`]]) gives an empty map.
pub fn flip_map(reference: &[[f32; 3]], test: &[[f32; 3]], width: usize, height: usize, ppd: f32) -> Vec<f32> {
    let n = width.checked_mul(height).unwrap_or(0);
    if n == 0 || reference.len() != n || test.len() != n || !(ppd > 0.0 && ppd <= MAX_PPD) {
        return Vec::new();
    }
    let (w, h) = (width, height);
    let to_ycxcz = |img: &[[f32; 3]]| -> Vec<[f32; 3]> {
        img.par_iter()
            .map(|p| {
                let lin = p.map(|c| srgb_to_linear(if c > 0.0 { c.min(1.0) } else { 0.0 }));
                xyz_to_ycxcz(linear_rgb_to_xyz(lin))
            })
            .collect()
    };
    let (r, t) = (to_ycxcz(reference), to_ycxcz(test));

    // Colour pipeline. Each intermediate pixel holds [Y, Cx, Cz1, Cz2] after the x pass.
    let radius = spatial_radius(ppd);
    let (f_ycx, f_cz) = spatial_filters(ppd, radius);
    let x_pass = |img: &[[f32; 3]]| {
        map_rows(img, w, h, |row, x| {
            let mut acc = [0.0f32; 4];
            for (d, (a, b)) in f_ycx.iter().zip(&f_cz).enumerate() {
                let p = row[clamped(x, d, radius, w)];
                acc[0] += a[0] * p[0];
                acc[1] += a[1] * p[1];
                acc[2] += b[0] * p[2];
                acc[3] += b[1] * p[2];
            }
            acc
        })
    };
    let (ri, ti) = (x_pass(&r), x_pass(&t));
    let y_pass = |img: &[[f32; 4]]| {
        filter_cols(img, w, h, radius, |acc: &mut [f32; 4], d, p: &[f32; 4]| {
            let (a, b) = (f_ycx[d], f_cz[d]);
            acc[0] += a[0] * p[0];
            acc[1] += a[1] * p[1];
            acc[2] += b[0] * p[2];
            acc[3] += b[1] * p[3];
        })
    };
    let (rc, tc) = (y_pass(&ri), y_pass(&ti));
    drop((ri, ti));
    let lab = |acc: [f32; 4]| {
        let rgb = xyz_to_linear_rgb(ycxcz_to_xyz([acc[0], acc[1], acc[2] + acc[3]])).map(|c| c.clamp(0.0, 1.0));
        hunt(xyz_to_lab(linear_rgb_to_xyz(rgb)))
    };
    let cmax = max_distance();
    let pccmax = PC * cmax;
    let colour: Vec<f32> = rc
        .par_iter()
        .zip(&tc)
        .map(|(a, b)| {
            let d = hyab(lab(*a), lab(*b)).powf(QC);
            // pc cmax maps to pt; the rest of the range up to cmax is compressed into (pt, 1].
            if d < pccmax {
                d * (PT / pccmax)
            } else {
                PT + ((d - pccmax) / (cmax - pccmax)) * (1.0 - PT)
            }
        })
        .collect();
    drop((rc, tc));

    // Feature pipeline on the achromatic channel normalised to [0, 1]. After the x pass each pixel holds
    // [d/dx, d²/dx², Gaussian].
    let ff = feature_filter(ppd);
    let fr = ff.len() / 2;
    let fx_pass = |img: &[[f32; 3]]| {
        map_rows(img, w, h, |row, x| {
            let mut acc = [0.0f32; 3];
            for (d, k) in ff.iter().enumerate() {
                let v = row[clamped(x, d, fr, w)][0] * (1.0 / 116.0) + 16.0 / 116.0;
                acc[0] += k[1] * v;
                acc[1] += k[2] * v;
                acc[2] += k[0] * v;
            }
            acc
        })
    };
    let (rf, tf) = (fx_pass(&r), fx_pass(&t));
    drop((r, t));
    // After the y pass each pixel holds [d/dx, d²/dx², d/dy, d²/dy²].
    let fy_pass = |img: &[[f32; 3]]| {
        filter_cols(img, w, h, fr, |acc: &mut [f32; 4], d, p: &[f32; 3]| {
            let k = ff[d];
            acc[0] += k[0] * p[0];
            acc[1] += k[0] * p[1];
            acc[2] += k[1] * p[2];
            acc[3] += k[2] * p[2];
        })
    };
    let (rf, tf) = (fy_pass(&rf), fy_pass(&tf));
    let edge_point = |g: &[f32; 4]| ((g[0] * g[0] + g[2] * g[2]).sqrt(), (g[1] * g[1] + g[3] * g[3]).sqrt());
    rf.par_iter()
        .zip(&tf)
        .zip(&colour)
        .map(|((a, b), &c)| {
            let ((er, pr), (et, pt)) = (edge_point(a), edge_point(b));
            let feature = ((er - et).abs().max((pr - pt).abs()) * std::f32::consts::FRAC_1_SQRT_2).powf(QF);
            c.powf(1.0 - feature)
        })
        .collect()
}

/// Stops of matplotlib's "magma" colour map (Smith and van der Walt, CC0), every 16th of its 256 entries
/// and the last, as encoded sRGB.
const MAGMA: [[f32; 3]; 17] = [
    [0.001462, 0.000466, 0.013866],
    [0.039608, 0.031090, 0.133515],
    [0.113094, 0.065492, 0.276784],
    [0.211718, 0.061992, 0.418647],
    [0.316654, 0.071690, 0.485380],
    [0.414709, 0.110431, 0.504662],
    [0.512831, 0.148179, 0.507648],
    [0.613617, 0.181811, 0.498536],
    [0.716387, 0.214982, 0.475290],
    [0.816914, 0.255895, 0.436461],
    [0.904281, 0.319610, 0.388137],
    [0.960949, 0.418323, 0.359630],
    [0.986700, 0.535582, 0.382210],
    [0.996096, 0.653659, 0.446213],
    [0.996898, 0.769591, 0.534892],
    [0.992440, 0.884330, 0.640099],
    [0.987053, 0.991438, 0.749504],
];

/// The magma colour of `t` in [0, 1] (encoded sRGB), interpolated linearly between the stops (which lie
/// at entries 0, 16, ..., 240, 255 of the 256-entry map).
pub fn magma(t: f32) -> [f32; 3] {
    let e = if t > 0.0 { t.min(1.0) * 255.0 } else { 0.0 };
    let i = ((e / 16.0) as usize).min(15);
    let (lo, hi) = (i as f32 * 16.0, if i == 15 { 255.0 } else { (i + 1) as f32 * 16.0 });
    let f = (e - lo) / (hi - lo);
    let (a, b) = (MAGMA[i], MAGMA[i + 1]);
    [0, 1, 2].map(|k| a[k] + (b[k] - a[k]) * f)
}
