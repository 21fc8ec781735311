//! The camera: glTF 2.0 cameras (section 3.10: a camera looks down its node's -Z with +Y up), or a
//! default that frames the scene's bounds.
//!
//! The image's aspect ratio is the render's `width / height`; a glTF `aspectRatio` only suggests a
//! resolution ([`Camera::aspect_ratio`]). Pixel `(0, 0)` is the top left corner.

use glam::{Mat4, Vec3};

use super::accel::Ray;
use crate::scene::Projection;

/// How the camera projects.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CameraProjection {
    /// `yfov` the vertical field of view in radians.
    Perspective { yfov: f32 },
    /// Half extents of the view volume.
    Orthographic { xmag: f32, ymag: f32 },
}

/// A placed camera with an orthonormal frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub position: Vec3,
    /// Unit viewing direction (the node's -Z).
    pub forward: Vec3,
    /// Unit up (the node's +Y, orthogonalised).
    pub up: Vec3,
    /// Unit right (`forward x up`).
    pub right: Vec3,
    pub projection: CameraProjection,
    /// The file's aspect ratio, if it gave one.
    pub aspect_ratio: Option<f32>,
    /// The node it came from (`None` for the default camera).
    pub node: Option<u32>,
}

impl Camera {
    /// A camera placed by a world matrix. `None` if the matrix does not give a usable frame.
    pub fn from_node(world: Mat4, projection: &Projection, node: Option<u32>) -> Option<Camera> {
        let position = world.transform_point3(Vec3::ZERO);
        let forward = (-world.transform_vector3(Vec3::Z)).normalize_or_zero();
        let up0 = world.transform_vector3(Vec3::Y);
        let right = forward.cross(up0).normalize_or_zero();
        let up = right.cross(forward).normalize_or_zero();
        if !position.is_finite() || forward == Vec3::ZERO || right == Vec3::ZERO || up == Vec3::ZERO {
            return None;
        }
        let (projection, aspect_ratio) = match *projection {
            Projection::Perspective { yfov, aspect_ratio, .. } => {
                let yfov = if yfov.is_finite() && yfov > 1e-4 && yfov < std::f32::consts::PI - 1e-3 {
                    yfov
                } else {
                    std::f32::consts::FRAC_PI_4
                };
                (CameraProjection::Perspective { yfov }, aspect_ratio)
            }
            Projection::Orthographic { xmag, ymag, .. } => {
                let ok = |x: f32| x.is_finite() && x.abs() > 0.0;
                let (xmag, ymag) = if ok(xmag) && ok(ymag) {
                    (xmag.abs(), ymag.abs())
                } else {
                    (1.0, 1.0)
                };
                (CameraProjection::Orthographic { xmag, ymag }, Some(xmag / ymag))
            }
        };
        Some(Camera {
            position,
            forward,
            up,
            right,
            projection,
            aspect_ratio: aspect_ratio.filter(|a| a.is_finite() && *a > 0.0),
            node,
        })
    }

    /// A perspective camera (45 degrees vertical) that sees the whole box `lo..hi` for an image of
    /// `aspect` (width / height), looking at its centre from the front (+Z) and a little above.
    pub fn framing(lo: Vec3, hi: Vec3, aspect: f32) -> Camera {
        let (lo, hi) = if lo.is_finite() && hi.is_finite() && lo.cmple(hi).all() {
            (lo, hi)
        } else {
            (Vec3::splat(-1.0), Vec3::splat(1.0))
        };
        let center = 0.5 * (lo + hi);
        let radius = (0.5 * (hi - lo).length()).max(1e-3);
        let yfov = std::f32::consts::FRAC_PI_4;
        let aspect = if aspect.is_finite() && aspect > 0.0 {
            aspect
        } else {
            1.0
        };
        let half_y = 0.5 * yfov;
        let half_x = (half_y.tan() * aspect).atan();
        let dist = radius / half_y.min(half_x).sin() * 1.05;
        let dir = Vec3::new(0.0, 0.35, 1.0).normalize();
        let position = center + dir * dist;
        let forward = -dir;
        let right = forward.cross(Vec3::Y).normalize();
        let up = right.cross(forward).normalize();
        Camera {
            position,
            forward,
            up,
            right,
            projection: CameraProjection::Perspective { yfov },
            aspect_ratio: None,
            node: None,
        }
    }

    /// The primary ray through image position `(x, y)` (continuous pixel coordinates, `0..width`,
    /// `0..height`, y down) with a unit direction.
    pub fn generate_ray(&self, width: u32, height: u32, x: f32, y: f32) -> Ray {
        self.pixel_rays(width, height).ray(x, y)
    }

    /// [`Self::generate_ray`] for the pixels of one `width` x `height` image, with what every pixel
    /// shares computed once (a tangent, 3% of importance gathering when it was taken per ray).
    pub fn pixel_rays(&self, width: u32, height: u32) -> PixelRays {
        let w = width.max(1) as f32;
        let h = height.max(1) as f32;
        let half = match self.projection {
            CameraProjection::Perspective { yfov } => (0.5 * yfov).tan(),
            CameraProjection::Orthographic { ymag, .. } => ymag,
        };
        PixelRays {
            camera: *self,
            w,
            h,
            aspect: w / h,
            half,
        }
    }
}

/// A camera's primary rays through one image ([`Camera::pixel_rays`]).
#[derive(Clone, Copy, Debug)]
pub struct PixelRays {
    camera: Camera,
    w: f32,
    h: f32,
    aspect: f32,
    /// The image's half height at unit distance (perspective, `tan(yfov / 2)`) or in world units
    /// (orthographic, `ymag`).
    half: f32,
}

impl PixelRays {
    /// The camera, the image's width and height, and its half extents at unit distance (perspective) or in
    /// world units (orthographic), horizontal then vertical: what [`Self::ray`] maps pixels with.
    pub(crate) fn frame(&self) -> (&Camera, f32, f32, f32, f32) {
        (&self.camera, self.w, self.h, self.half * self.aspect, self.half)
    }

    /// The ray through image position `(x, y)`, as [`Camera::generate_ray`] gives it.
    #[inline]
    pub fn ray(&self, x: f32, y: f32) -> Ray {
        let c = &self.camera;
        let sx = 2.0 * x / self.w - 1.0;
        let sy = 1.0 - 2.0 * y / self.h;
        let (aspect, half) = (self.aspect, self.half);
        match c.projection {
            CameraProjection::Perspective { .. } => {
                let d = c.forward + c.right * (sx * half * aspect) + c.up * (sy * half);
                Ray::new(c.position, d.normalize())
            }
            CameraProjection::Orthographic { .. } => {
                let o = c.position + c.right * (sx * half * aspect) + c.up * (sy * half);
                Ray::new(o, c.forward)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_gltf_camera_looks_down_minus_z() {
        let p = Projection::Perspective {
            yfov: 1.0,
            aspect_ratio: Some(1.5),
            znear: 0.1,
            zfar: None,
        };
        let c = Camera::from_node(Mat4::from_translation(Vec3::new(1.0, 2.0, 3.0)), &p, Some(4)).unwrap();
        assert_eq!(c.position, Vec3::new(1.0, 2.0, 3.0));
        assert!((c.forward + Vec3::Z).length() < 1e-6);
        assert!((c.up - Vec3::Y).length() < 1e-6);
        assert!((c.right - Vec3::X).length() < 1e-6);
        let r = c.generate_ray(100, 50, 50.0, 25.0);
        assert!((r.dir + Vec3::Z).length() < 1e-6);
        // The top edge of the image is yfov / 2 above the axis.
        let r = c.generate_ray(100, 50, 50.0, 0.0);
        assert!((r.dir.y.atan2(-r.dir.z) - 0.5).abs() < 1e-5);
        // The left edge is to -X.
        let r = c.generate_ray(100, 50, 0.0, 25.0);
        assert!(r.dir.x < 0.0);
        // A degenerate matrix gives no camera.
        assert!(Camera::from_node(Mat4::ZERO, &p, None).is_none());
    }

    #[test]
    fn the_default_camera_sees_the_whole_box() {
        let lo = Vec3::new(-2.0, 0.0, -1.0);
        let hi = Vec3::new(3.0, 1.0, 1.0);
        for aspect in [0.5f32, 1.0, 2.0] {
            let c = Camera::framing(lo, hi, aspect);
            let CameraProjection::Perspective { yfov } = c.projection else {
                panic!()
            };
            let ty = (0.5 * yfov).tan();
            for i in 0..8 {
                let corner = Vec3::new(
                    if i & 1 == 0 { lo.x } else { hi.x },
                    if i & 2 == 0 { lo.y } else { hi.y },
                    if i & 4 == 0 { lo.z } else { hi.z },
                );
                let d = corner - c.position;
                let z = d.dot(c.forward);
                assert!(z > 0.0);
                assert!((d.dot(c.up) / z).abs() <= ty * 1.0001);
                assert!((d.dot(c.right) / z).abs() <= ty * aspect * 1.0001);
            }
        }
    }
}
