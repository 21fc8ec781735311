//! Quadric error metric (Garland & Heckbert, "Surface Simplification Using Quadric Error Metrics",
//! SIGGRAPH 1997).
//!
//! A quadric is the sum of weighted squared distances to a set of planes, `Q(x) = x^T A x + 2 b.x + c`,
//! stored as the ten distinct coefficients of the symmetric 4x4 matrix. Coefficients are f64: the
//! expansion cancels badly in f32 when the distances are small compared with the coordinates, which is
//! exactly the case for the first collapses on a dense mesh.

/// A symmetric quadric form: `a` = upper triangle of A (xx, xy, xz, yy, yz, zz), `b`, `c`, and `w` the
/// sum of the plane weights (for the weighted mean squared distance, [`Quadric::mean`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Quadric {
    pub a: [f64; 6],
    pub b: [f64; 3],
    pub c: f64,
    pub w: f64,
}

impl Quadric {
    /// `w * (n.x + d)^2` for the plane `n.x + d = 0` (n of unit length).
    pub fn from_plane(n: [f64; 3], d: f64, w: f64) -> Quadric {
        let [x, y, z] = n;
        Quadric {
            a: [w * x * x, w * x * y, w * x * z, w * y * y, w * y * z, w * z * z],
            b: [w * x * d, w * y * d, w * z * d],
            c: w * d * d,
            w,
        }
    }

    /// The plane of triangle `p0 p1 p2` weighted by its area (zero for a degenerate triangle).
    pub fn from_triangle(p0: [f64; 3], p1: [f64; 3], p2: [f64; 3]) -> Quadric {
        let n = cross(sub(p1, p0), sub(p2, p0));
        let len = norm(n);
        if len == 0.0 || !len.is_finite() {
            return Quadric::default();
        }
        let n = scale(n, 1.0 / len);
        Quadric::from_plane(n, -dot(n, p0), 0.5 * len)
    }

    /// The constraint plane of open edge `p0 p1` of triangle `p0 p1 p2`: it contains the edge and is
    /// perpendicular to the triangle, so moving along the border costs nothing while pulling the border
    /// inwards or outwards does. Weight `weight * |p1 - p0|^2`, in the same units as the area weight.
    pub fn from_border_edge(p0: [f64; 3], p1: [f64; 3], p2: [f64; 3], weight: f64) -> Quadric {
        let e = sub(p1, p0);
        let n = cross(e, sub(p2, p0));
        let m = cross(e, n);
        let len = norm(m);
        if len == 0.0 || !len.is_finite() {
            return Quadric::default();
        }
        let m = scale(m, 1.0 / len);
        Quadric::from_plane(m, -dot(m, p0), weight * dot(e, e))
    }

    /// Add another quadric.
    #[inline]
    pub fn add(&mut self, o: &Quadric) {
        for i in 0..6 {
            self.a[i] += o.a[i];
        }
        for i in 0..3 {
            self.b[i] += o.b[i];
        }
        self.c += o.c;
        self.w += o.w;
    }

    /// `Q(p)`, clamped at zero (rounding can make a sum of squares slightly negative).
    #[inline]
    pub fn eval(&self, p: [f64; 3]) -> f64 {
        let [x, y, z] = p;
        let a = &self.a;
        let r = x * (a[0] * x + 2.0 * (a[1] * y + a[2] * z + self.b[0]))
            + y * (a[3] * y + 2.0 * (a[4] * z + self.b[1]))
            + z * (a[5] * z + 2.0 * self.b[2])
            + self.c;
        r.max(0.0)
    }

    /// `Q(p) / w`: the weighted mean squared distance to the planes (zero for an empty quadric).
    #[inline]
    pub fn mean(&self, p: [f64; 3]) -> f64 {
        if self.w > 0.0 {
            self.eval(p) / self.w
        } else {
            0.0
        }
    }
}

/// The engine's compact quadric: `Q(p + d)` for a base point `p` (the position of the vertex that owns
/// it), so the coefficients are in the scale of the local edge lengths rather than the coordinates and
/// f32 storage keeps the precision the f64 global form has (the global expansion cancels badly in f32).
/// A face or open-edge plane through the base point has `b = 0` and `c = 0` exactly. Arithmetic is f64;
/// only the storage is f32 (44 bytes instead of 88: it fits beside the vertex in one record).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(super) struct LocalQuadric {
    pub a: [f32; 6],
    pub b: [f32; 3],
    pub c: f32,
    pub w: f32,
}

impl LocalQuadric {
    /// `w n n^T` alone: a plane through the base point, unit normal `n`.
    #[inline]
    pub fn plane(n: [f64; 3], w: f64) -> LocalQuadric {
        let [x, y, z] = n;
        let t = [w * x * x, w * x * y, w * x * z, w * y * y, w * y * z, w * z * z];
        LocalQuadric {
            a: t.map(|v| v as f32),
            w: w as f32,
            ..LocalQuadric::default()
        }
    }

    /// Add the `A` and weight of `o` (a quadric of planes through this base point: `b = c = 0`).
    #[inline]
    pub fn add_a(&mut self, o: &LocalQuadric) {
        for i in 0..6 {
            self.a[i] += o.a[i];
        }
        self.w += o.w;
    }

    /// `Q(base + d)`, clamped at zero.
    #[inline]
    pub fn eval(&self, d: [f64; 3]) -> f64 {
        self.widen().eval(d)
    }

    /// `Q(base + d) / w` (zero for an empty quadric); the engine uses [`Wide::mean`] of [`Self::widen`].
    #[cfg(test)]
    pub fn mean(&self, d: [f64; 3]) -> f64 {
        self.widen().mean(d)
    }

    /// The coefficients in f64, to evaluate at many points.
    #[inline]
    pub fn widen(&self) -> Wide {
        Wide {
            a: self.a.map(|v| v as f64),
            b2: self.b.map(|v| 2.0 * v as f64),
            c: self.c as f64,
            w: self.w as f64,
        }
    }

    /// Add `o`, whose base point is `d` away from this one's (`d = base(self) - base(o)`): `o` is moved
    /// to this base first (`b += A d`, `c = Q_o(base(self))`).
    #[inline]
    pub fn add_moved(&mut self, o: &LocalQuadric, d: [f64; 3]) {
        let oa = o.a.map(|v| v as f64);
        let ad = [
            oa[0] * d[0] + oa[1] * d[1] + oa[2] * d[2],
            oa[1] * d[0] + oa[3] * d[1] + oa[4] * d[2],
            oa[2] * d[0] + oa[4] * d[1] + oa[5] * d[2],
        ];
        let c = o.eval(d);
        for (s, &x) in self.a.iter_mut().zip(&oa) {
            *s = (*s as f64 + x) as f32;
        }
        for ((s, &x), &y) in self.b.iter_mut().zip(&o.b).zip(&ad) {
            *s = (*s as f64 + x as f64 + y) as f32;
        }
        self.c = (self.c as f64 + c) as f32;
        self.w = (self.w as f64 + o.w as f64) as f32;
    }
}

/// A [`LocalQuadric`] widened to f64 (`b2` = 2 b), for repeated evaluation.
#[derive(Clone, Copy, Debug)]
pub(super) struct Wide {
    a: [f64; 6],
    b2: [f64; 3],
    c: f64,
    w: f64,
}

impl Wide {
    /// `Q(base + d)`, clamped at zero.
    #[inline]
    pub fn eval(&self, d: [f64; 3]) -> f64 {
        let [x, y, z] = d;
        let a = &self.a;
        let b = &self.b2;
        let r = x * (a[0] * x + 2.0 * (a[1] * y + a[2] * z) + b[0])
            + y * (a[3] * y + 2.0 * a[4] * z + b[1])
            + z * (a[5] * z + b[2])
            + self.c;
        r.max(0.0)
    }

    /// `Q(base + d) / w` (zero for an empty quadric).
    #[inline]
    pub fn mean(&self, d: [f64; 3]) -> f64 {
        if self.w > 0.0 {
            self.eval(d) / self.w
        } else {
            0.0
        }
    }
}

#[inline]
pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline]
pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}
#[inline]
fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline]
pub(crate) fn f64x3(p: [f32; 3]) -> [f64; 3] {
    [p[0] as f64, p[1] as f64, p[2] as f64]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_distance_squared() {
        let q = Quadric::from_plane([0.0, 0.0, 1.0], -2.0, 3.0);
        assert_eq!(q.eval([5.0, -7.0, 2.0]), 0.0);
        assert_eq!(q.eval([0.0, 0.0, 4.0]), 12.0);
    }

    #[test]
    fn triangle_is_area_weighted() {
        let q = Quadric::from_triangle([0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [0.0, 2.0, 1.0]);
        // area 2, distance 1.5 from z = 1
        assert!((q.eval([3.0, 3.0, 2.5]) - 2.0 * 2.25).abs() < 1e-12);
        assert_eq!(
            Quadric::from_triangle([0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]),
            Quadric::default()
        );
    }

    #[test]
    fn border_plane_holds_the_edge_line() {
        let q = Quadric::from_border_edge([0.0; 3], [2.0, 0.0, 0.0], [0.0, 1.0, 0.0], 1.0);
        assert!(q.eval([7.0, 0.0, 0.0]).abs() < 1e-12);
        assert!(q.eval([7.0, 0.0, 3.0]).abs() < 1e-12); // perpendicular to the face: z is free
        assert!((q.eval([0.0, 0.5, 0.0]) - 4.0 * 0.25).abs() < 1e-12);
    }

    #[test]
    fn local_quadrics_match_the_global_form() {
        // Two planes through different points; the local form based at p and moved to p2 must agree
        // with the f64 global form everywhere.
        let (p, p2) = ([1.0, 2.0, 3.0], [1.5, 2.0, 2.5]);
        let n1 = [0.0, 0.6, 0.8];
        let n2 = [1.0, 0.0, 0.0];
        let mut g = Quadric::from_plane(n1, -dot(n1, p), 2.0);
        g.add(&Quadric::from_plane(n2, -dot(n2, p2), 0.5));
        let mut l1 = LocalQuadric::default();
        l1.add_a(&LocalQuadric::plane(n1, 2.0));
        let mut l2 = LocalQuadric::default();
        l2.add_a(&LocalQuadric::plane(n2, 0.5));
        l2.add_moved(&l1, sub(p2, p));
        for x in [[0.0, 0.0, 0.0], [3.0, -1.0, 2.0], [1.5, 2.0, 2.5]] {
            let want = g.eval(x);
            let got = l2.eval(sub(x, p2));
            assert!((want - got).abs() < 1e-5 * (1.0 + want), "{want} {got}");
        }
        assert!((l2.mean(sub(p, p2)) - g.mean(p)).abs() < 1e-6);
    }

    #[test]
    fn sums_add() {
        let mut q = Quadric::from_plane([1.0, 0.0, 0.0], 0.0, 1.0);
        q.add(&Quadric::from_plane([0.0, 1.0, 0.0], -1.0, 2.0));
        assert!((q.eval([1.0, 0.0, 0.0]) - (1.0 + 2.0)).abs() < 1e-12);
    }
}
