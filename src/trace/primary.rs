//! Camera rays without a traversal: per pixel, the list of the flat BVH's triangles that its camera rays
//! can hit, from a conservative raster of the triangles into the image.
//!
//! Why: on a small proxy (the demo's 16k triangles) a camera ray's traversal of the flat BVH costs about
//! 450 instructions more than testing its pixel's list (a camera path, `--max-depth 0`, took 1,848
//! instructions before the lists and 1,391 with them), and every iteration of the gathering traces the
//! same pixels again. The triangles a pixel's rays can meet are known before any ray is traced: those
//! whose projection meets the pixel's square. Raster each triangle once per gathering into the pixels it
//! covers, widened by a margin beyond the rounding of the camera's rays and of the watertight test, and a
//! camera ray then tests only its pixel's list, with
//! the traversal's own leaf test and tie rule ([`super::accel::intersect_lanes`]). The closest hit is
//! the traversal's, bit for bit: the list holds every triangle the traversal could report (a superset),
//! and the closest of them by `(t, instance, face)` does not depend on the order they are offered in.
//! This is the visibility pass of hybrid renderers (a rasterised first hit, traced paths after it),
//! with conservative rasterisation (Akenine-Möller and Aila, "Conservative and tiled rasterization
//! using a modified triangle setup", JGT 2005) in place of sampled coverage, so nothing is missed.
//!
//! The geometry: a camera ray of pixel `(x, y)` passes through an image point `(X, Y)` in the closed
//! square `[x, x + 1] x [y, y + 1]` ([`super::path::trace_pixel_sample`] jitters inside it). In the
//! camera's frame `q = M^-1 (p - position)`, with `M`'s columns the camera's forward, right and up,
//! the perspective ray of `(X, Y)` is the half-line `s (1, a, b)`, `s > 0`, with `a = (2X / w - 1) hx`
//! and `b = (1 - 2Y / h) hy` ([`super::camera::PixelRays::ray`]); a point `q = (s, A, B)` projects to
//! `X = (A / (s hx) + 1) w / 2`, `Y = (1 - B / (s hy)) h / 2`. Orthographic rays are `(s, a, b)`, `s >= 0`.
//!
//! - The part of a triangle behind the camera cannot be hit. A perspective triangle is clipped to
//!   `s >= s_c`, where `s_c` is its distance `D` from the eye over a factor: a point of it nearer the
//!   image plane than `s_c` is still at least `D` away, so it lies far outside the field of view, where no
//!   camera ray goes (see [`clip_depth`]). A triangle through the eye (`D = 0`) is listed everywhere.
//! - The margin covers the rounding of the ray's f32 arithmetic and of the watertight test, whose edge
//!   functions have the right sign beyond an angle of a few units of f32 rounding (see [`margin`]; an
//!   orthographic ray's origin is rounded at the magnitude of the camera's position). It is widened 64
//!   times beyond that estimate: a wider margin costs only a few more candidates at the triangles' edges.
//! - A pixel whose list would be longer than [`MAX_LISTED`] is left to the BVH (a traversal tests fewer
//!   triangles there), and the lists are made only within a byte budget.
//!
//! Instanced meshes (and cut-out ones) are not in the flat BVH; their instance BVH is traversed after the
//! list as before.

use glam::{DMat3, DVec2, DVec3};
use rayon::prelude::*;

use super::camera::{CameraProjection, PixelRays};
use super::scene::ProxyScene;

/// Longest list a pixel keeps: beyond it the BVH's traversal, which skips the leaves behind the hit
/// already found, tests fewer triangles.
const MAX_LISTED: u32 = 16;

/// Marks a pixel whose rays go through the BVH ([`PrimaryLists::start`]).
const TRAVERSED: u32 = 1 << 31;

/// Rows rastered by one task.
const BAND_ROWS: u32 = 8;

/// How many times the estimated rounding the margin is widened.
const MARGIN_FACTOR: f64 = 64.0;

/// The least margin, in pixels (the ray generator's own rounding is below 1e-3 px).
const MIN_MARGIN: f64 = 0.02;

/// Per pixel of one image, the flat BVH's triangles its camera rays can hit.
pub(crate) struct PrimaryLists {
    width: u32,
    /// Per pixel in row order, where its list starts in `lanes` (the next pixel's start ends it), and one
    /// past the last; with [`TRAVERSED`] set, the pixel has no list.
    start: Vec<u32>,
    /// The lists, each in lane order ([`super::accel::Blas::for_each_lane`]).
    lanes: Vec<u32>,
}

/// One triangle's widened footprint in the image: a convex polygon (the clipped triangle, projected) as
/// its edges' inward half-planes, each widened by the margin and by half the pixel's extent across it, and
/// the pixels of its bounding box.
struct Footprint {
    lane: u32,
    /// Pixel columns and rows `x0..=x1`, `y0..=y1` (empty when `x0 > x1` or `y0 > y1`).
    x0: u32,
    x1: u32,
    y0: u32,
    y1: u32,
    /// Edges used (0: the box alone).
    n: usize,
    /// Per edge `[nx, ny, k]`: a pixel centre `c` is kept when `nx c.x + ny c.y + k >= 0`.
    edges: [[f64; 3]; 4],
}

impl PrimaryLists {
    /// The lists of `rays`' image over `scene`'s flat BVH, within `budget` bytes; `None` when there is no
    /// flat BVH, the camera's frame cannot be inverted, or they do not fit.
    pub(crate) fn build(scene: &ProxyScene, rays: &PixelRays, budget: u64) -> Option<PrimaryLists> {
        let flat = scene.flat();
        let (camera, w, h, hx, hy) = rays.frame();
        let (width, height) = (w as u32, h as u32);
        if flat.is_empty() {
            return None;
        }
        let m = DMat3::from_cols(camera.forward.as_dvec3(), camera.right.as_dvec3(), camera.up.as_dvec3());
        let inv = m.inverse();
        if !inv.is_finite() || m.determinant().abs() < 0.5 {
            return None;
        }
        let view = View {
            inv,
            position: camera.position.as_dvec3(),
            perspective: matches!(camera.projection, CameraProjection::Perspective { .. }),
            w: w as f64,
            h: h as f64,
            hx: hx as f64,
            hy: hy as f64,
        };
        let pixels = width as u64 * height as u64;
        if pixels == 0 || pixels >= TRAVERSED as u64 {
            return None;
        }
        // The fixed part first, so that a budget too small for it costs no raster.
        let start_bytes = (pixels + 1) * 4;
        let footprint_bytes = (flat.lane_slots() * std::mem::size_of::<Footprint>()) as u64;
        if start_bytes + footprint_bytes + pixels * 4 > budget {
            return None;
        }
        let mut footprints = Vec::with_capacity(flat.lane_slots());
        flat.for_each_lane(|lane, v| {
            if let Some(f) = view.footprint(lane, v, width, height) {
                footprints.push(f);
            }
        });
        let band_len = width as usize * BAND_ROWS as usize;
        let mut counts = vec![0u32; pixels as usize];
        counts.par_chunks_mut(band_len).enumerate().for_each(|(b, band)| {
            raster_band(&footprints, b as u32, width, |p, _| band[p] += 1);
        });
        // The longest list kept: at most MAX_LISTED, and shorter while the lists do not fit the budget.
        // (Entries are counted in u32, as the starts are.)
        let room = (budget.saturating_sub(start_bytes + footprint_bytes + pixels * 4) / 4).min(TRAVERSED as u64 - 1);
        let mut histogram = [0u64; MAX_LISTED as usize + 1];
        for &c in &counts {
            if c <= MAX_LISTED {
                histogram[c as usize] += c as u64;
            }
        }
        let mut longest = MAX_LISTED;
        let mut total: u64 = histogram.iter().sum();
        while total > room {
            total -= histogram[longest as usize];
            longest -= 1;
        }
        let mut start = Vec::with_capacity(pixels as usize + 1);
        let mut at = 0u32;
        for &c in &counts {
            if c <= longest {
                start.push(at);
                at += c;
            } else {
                start.push(at | TRAVERSED);
            }
        }
        start.push(at);
        drop(counts);
        let mut lanes = vec![0u32; at as usize];
        // Each band's lists are one run of `lanes`: hand every band its own.
        let mut runs = Vec::new();
        let mut rest = lanes.as_mut_slice();
        let mut done = 0u32;
        for b in 0..height.div_ceil(BAND_ROWS) {
            let end_pixel = ((b + 1) * BAND_ROWS).min(height) as usize * width as usize;
            let end = start[end_pixel] & !TRAVERSED;
            let (run, more) = std::mem::take(&mut rest).split_at_mut((end - done) as usize);
            runs.push((b, done, run));
            rest = more;
            done = end;
        }
        let start_ref = &start;
        runs.into_par_iter().for_each(|(b, base, run)| {
            let first = (b * BAND_ROWS) as usize * width as usize;
            let mut next: Vec<u32> = start_ref[first..(first + band_len).min(pixels as usize)]
                .iter()
                .map(|&s| (s & !TRAVERSED) - base)
                .collect();
            raster_band(&footprints, b, width, |p, lane| {
                if start_ref[first + p] & TRAVERSED == 0 {
                    run[next[p] as usize] = lane;
                    next[p] += 1;
                }
            });
        });
        Some(PrimaryLists { width, start, lanes })
    }

    /// The list of pixel `(x, y)`, or `None` when its rays go through the BVH.
    #[inline]
    pub(crate) fn of(&self, x: u32, y: u32) -> Option<&[u32]> {
        let p = y as usize * self.width as usize + x as usize;
        let (s, e) = (*self.start.get(p)?, *self.start.get(p + 1)?);
        if s & TRAVERSED != 0 {
            return None;
        }
        self.lanes.get(s as usize..(e & !TRAVERSED) as usize)
    }

    /// Pixels with a list, and the entries of all lists.
    #[cfg(test)]
    pub(crate) fn counts(&self) -> (usize, usize) {
        let listed = self.start[..self.start.len() - 1]
            .iter()
            .filter(|&&s| s & TRAVERSED == 0)
            .count();
        (listed, self.lanes.len())
    }
}

/// Call `f(pixel in band, lane)` for every pixel of band `b` (rows `b * BAND_ROWS..`) each footprint
/// covers, footprint by footprint (so in lane order per pixel).
fn raster_band(footprints: &[Footprint], b: u32, width: u32, mut f: impl FnMut(usize, u32)) {
    let (r0, r1) = (b * BAND_ROWS, b * BAND_ROWS + BAND_ROWS - 1);
    for fp in footprints {
        let (y0, y1) = (fp.y0.max(r0), fp.y1.min(r1));
        if y0 > y1 || fp.x0 > fp.x1 {
            continue;
        }
        for y in y0..=y1 {
            let Some((x0, x1)) = fp.span(y) else {
                continue;
            };
            let row = (y - r0) as usize * width as usize;
            for x in x0..=x1 {
                f(row + x as usize, fp.lane);
            }
        }
    }
}

impl Footprint {
    /// The pixels of row `y` whose centre `c` passes every edge's test `nx c.x + ny c.y + k >= 0`, within
    /// the box's columns: each test is a bound on `c.x` along the row. The bounds are loosened by 1e-6 px,
    /// so that their division's rounding drops no pixel the test itself keeps.
    #[inline]
    fn span(&self, y: u32) -> Option<(u32, u32)> {
        let cy = y as f64 + 0.5;
        let (mut lo, mut hi) = (self.x0 as f64, self.x1 as f64);
        for &[nx, ny, k] in &self.edges[..self.n] {
            // nx c.x + r >= 0, with c.x = x + 0.5.
            let r = ny * cy + k;
            if nx > 0.0 {
                lo = lo.max((-r / nx - 0.5 - 1e-6).ceil());
            } else if nx < 0.0 {
                hi = hi.min((r / -nx - 0.5 + 1e-6).floor());
            } else if r < 0.0 {
                return None;
            }
        }
        (lo <= hi).then_some((lo as u32, hi as u32))
    }
}

/// The camera's frame and image, in f64.
struct View {
    inv: DMat3,
    position: DVec3,
    perspective: bool,
    w: f64,
    h: f64,
    hx: f64,
    hy: f64,
}

impl View {
    /// The footprint of the triangle `v` of `lane`; `None` when no camera ray can reach it.
    fn footprint(&self, lane: u32, v: [[f32; 3]; 3], width: u32, height: u32) -> Option<Footprint> {
        let world = v.map(|p| DVec3::from(p.map(f64::from)));
        let q = world.map(|p| self.inv * (p - self.position));
        let magnitude =
            world.iter().map(|p| p.abs().max_element()).fold(0.0, f64::max) + self.position.abs().max_element();
        let everywhere = Footprint {
            lane,
            x0: 0,
            x1: width - 1,
            y0: 0,
            y1: height - 1,
            n: 0,
            edges: [[0.0; 3]; 4],
        };
        let (poly, margin) = if self.perspective {
            let d = distance_to_origin(q);
            let margin = margin(self.w / (2.0 * self.hx), self.hx, self.hy);
            // Through the eye, within the rounding of its position.
            let near = d.is_nan() || d <= MARGIN_FACTOR * f32::EPSILON as f64 * magnitude;
            if near || !margin.is_finite() || margin > self.w + self.h {
                return Some(everywhere);
            }
            let poly = clip(q, clip_depth(d, self.hx, self.hy));
            let project = |p: DVec3| {
                DVec2::new(
                    (p.y / (p.x * self.hx) + 1.0) * 0.5 * self.w,
                    (1.0 - p.z / (p.x * self.hy)) * 0.5 * self.h,
                )
            };
            (poly.map(|(p, n)| (p.map(project), n)), margin)
        } else {
            // The ray's origin is rounded at the magnitude of the position and the image's extent.
            let spread = magnitude + self.hx + self.hy;
            let margin = MIN_MARGIN + MARGIN_FACTOR * f32::EPSILON as f64 * spread * self.w / (2.0 * self.hx);
            if !margin.is_finite() || margin > self.w + self.h {
                return Some(everywhere);
            }
            let poly = clip(q, -MARGIN_FACTOR * f32::EPSILON as f64 * spread);
            let project = |p: DVec3| {
                DVec2::new(
                    (p.y / self.hx + 1.0) * 0.5 * self.w,
                    (1.0 - p.z / self.hy) * 0.5 * self.h,
                )
            };
            (poly.map(|(p, n)| (p.map(project), n)), margin)
        };
        let (pts, n) = poly?;
        let pts = &pts[..n];
        if pts.iter().any(|p| !p.is_finite()) {
            return Some(everywhere);
        }
        let lo = pts.iter().fold(DVec2::INFINITY, |a, &p| a.min(p)) - margin;
        let hi = pts.iter().fold(DVec2::NEG_INFINITY, |a, &p| a.max(p)) + margin;
        // Pixel x covers [x, x + 1]: it meets [lo, hi] when x <= hi and x + 1 >= lo.
        let range = |lo: f64, hi: f64, size: u32| -> Option<(u32, u32)> {
            let first = (lo - 1.0).ceil().max(0.0);
            let last = hi.floor().min(size as f64 - 1.0);
            (first <= last).then_some((first as u32, last as u32))
        };
        let (x0, x1) = range(lo.x, hi.x, width)?;
        let (y0, y1) = range(lo.y, hi.y, height)?;
        // Orientation: the inside is to the left of every edge once the polygon runs counter-clockwise.
        let area: f64 = (0..n).map(|i| pts[i].perp_dot(pts[(i + 1) % n])).sum();
        let extent = (hi - lo).max_element();
        let mut edges = [[0.0; 3]; 4];
        let mut used = 0;
        // A polygon of (nearly) no area is seen edge on: its box alone, which holds its widened segment.
        if area.abs() > 1e-9 * extent * extent {
            for i in 0..n {
                let (a, b) = if area > 0.0 {
                    (pts[i], pts[(i + 1) % n])
                } else {
                    (pts[(i + 1) % n], pts[i])
                };
                let e = b - a;
                // Inward normal of a counter-clockwise edge; the pixel's half extent across it and the
                // margin widen the half-plane.
                let (nx, ny) = (-e.y, e.x);
                let slack = 0.5 * (nx.abs() + ny.abs()) + margin * e.length();
                edges[used] = [nx, ny, slack - nx * a.x - ny * a.y];
                used += 1;
            }
        }
        Some(Footprint {
            lane,
            x0,
            x1,
            y0,
            y1,
            n: used,
            edges,
        })
    }
}

/// The margin in pixels of a perspective image with `pixels_per_unit` pixels per unit of image-plane
/// coordinate at its centre. The watertight test takes the f32 corners and the ray's f32 origin and
/// direction as they are; its differences `p - origin` are each rounded once (relative to themselves),
/// and the shear and the edge functions after them add a few roundings more of the sheared coordinates,
/// so the edge functions' sign is exact beyond an angle of a few units of f32 rounding around the edges,
/// whatever the coordinates' magnitude. The ray's direction (made and normalised in f32) is off its
/// image point by as little. Towards the image's corners a pixel is a smaller angle, by up to
/// `1 + hx^2 + hy^2`.
fn margin(pixels_per_unit: f64, hx: f64, hy: f64) -> f64 {
    MIN_MARGIN + MARGIN_FACTOR * 4.0 * f32::EPSILON as f64 * pixels_per_unit * (1.0 + hx * hx + hy * hy)
}

/// The depth `s_c` a perspective triangle at distance `d` from the eye is clipped at: a point of it with
/// `s < s_c` has `|(A, B)| >= sqrt(d^2 - s_c^2)`, so one of `|A| / s`, `|B| / s` exceeds
/// `sqrt((k^2 - 1) / 2)` for `s_c = d / k`, which this `k` makes more than twice the field's half
/// extents: such a point projects far outside the image.
fn clip_depth(d: f64, hx: f64, hy: f64) -> f64 {
    let g = 2.0 * hx.max(hy);
    d / (2.0 * (1.0 + 2.0 * g * g).sqrt())
}

/// The part of triangle `q` with `s = q.x >= s_min` (Sutherland-Hodgman against one plane): up to four
/// corners, or `None` when nothing is left.
fn clip(q: [DVec3; 3], s_min: f64) -> Option<([DVec3; 4], usize)> {
    let mut out = [DVec3::ZERO; 4];
    let mut n = 0;
    for i in 0..3 {
        let (a, b) = (q[i], q[(i + 1) % 3]);
        let (ina, inb) = (a.x >= s_min, b.x >= s_min);
        if ina {
            out[n] = a;
            n += 1;
        }
        if ina != inb {
            let t = (s_min - a.x) / (b.x - a.x);
            let mut p = a + (b - a) * t;
            p.x = s_min;
            out[n] = p;
            n += 1;
        }
    }
    (n >= 3).then_some((out, n))
}

/// Distance from the origin to triangle `t`.
fn distance_to_origin(t: [DVec3; 3]) -> f64 {
    crate::mesh::closest_point_on_triangle(DVec3::ZERO, t).length()
}
