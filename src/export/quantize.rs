//! `KHR_mesh_quantization` output (`--quantize`): positions as 16-bit integers on one uniform grid per mesh,
//! normals as normalized bytes, texture coordinates in [0, 1] as normalized 16-bit integers. The spec
//! allows these types in place of floats (KHR_mesh_quantization, "Extending mesh attributes").
//!
//! Positions are `q = round((p - min) / step)` with one `step` for all three axes (the mesh's longest
//! extent over 65535), and the mesh is placed by a child node of each node that instanced it, with
//! translation `min` and uniform scale `step`, which dequantizes it exactly as gltfpack does. The grid is
//! uniform so that the node's scale leaves normals and tangents unskewed; its error is at most `step / 2`
//! per axis. A mesh with morph targets (whose displacements would need the same rescaling) or one a skin
//! deforms (a skinned mesh ignores its node's transform) stays in floats, and the export says so.
//! Texture coordinates outside [0, 1] stay floats too (normalized integers cannot hold them without a
//! texture transform in every material).

/// How one mesh is quantized.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Quant {
    /// The grid's origin and its step: the dequantizing node's translation and uniform scale.
    pub min: [f32; 3],
    pub step: f32,
    /// The largest quantized coordinate per axis (the POSITION accessor's `max`).
    pub max_q: [u16; 3],
    /// Whether the texture coordinates are written as normalized u16.
    pub uvs: bool,
}

impl Quant {
    /// The grid of a mesh with bounds `lo`, `hi`; `uv_range` is the range of its texture coordinates
    /// (glTF's convention), if it has any.
    pub fn of(lo: [f32; 3], hi: [f32; 3], uv_range: Option<([f32; 2], [f32; 2])>) -> Quant {
        let extent = (0..3).map(|k| hi[k] - lo[k]).fold(0.0f32, f32::max);
        let step = if extent.is_finite() && extent > 0.0 {
            extent / 65535.0
        } else {
            1.0
        };
        let min = if lo.iter().all(|c| c.is_finite()) { lo } else { [0.0; 3] };
        let mut q = Quant {
            min,
            step,
            max_q: [0; 3],
            uvs: uv_range.is_some_and(|(a, b)| a.iter().chain(&b).all(|c| (0.0..=1.0).contains(c))),
        };
        q.max_q = std::array::from_fn(|k| {
            let mut p = [0.0f32; 3];
            p[k] = hi[k];
            q.position(p)[k]
        });
        q
    }

    /// A position on the grid (the fourth component pads the element to 8 bytes).
    #[inline]
    pub fn position(&self, p: [f32; 3]) -> [u16; 4] {
        let c = |k: usize| ((p[k] - self.min[k]) / self.step).round().clamp(0.0, 65535.0) as u16;
        [c(0), c(1), c(2), 0]
    }

    /// Where a quantized position lands after the node's dequantization.
    #[cfg(test)]
    pub fn dequantize(&self, q: [u16; 4]) -> [f32; 3] {
        std::array::from_fn(|k| self.min[k] + q[k] as f32 * self.step)
    }
}

/// A unit normal as normalized signed bytes (padded to 4 bytes).
#[inline]
pub(crate) fn normal(n: [f32; 3]) -> [i8; 4] {
    let c = |x: f32| {
        if x.is_finite() {
            (x * 127.0).round().clamp(-127.0, 127.0) as i8
        } else {
            0
        }
    };
    [c(n[0]), c(n[1]), c(n[2]), 0]
}

/// A texture coordinate in [0, 1] as a normalized u16.
#[inline]
pub(crate) fn uv(t: [f32; 2]) -> [u16; 2] {
    t.map(|x| (x * 65535.0).round().clamp(0.0, 65535.0) as u16)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn positions_land_within_half_a_step_of_where_they_were() {
        let q = Quant::of([-2.0, 1.0, 0.5], [6.0, 3.0, 0.5], None);
        assert_eq!(q.step, 8.0 / 65535.0);
        assert_eq!(q.max_q, [65535, 16384, 0]);
        for p in [
            [-2.0, 1.0, 0.5],
            [6.0, 3.0, 0.5],
            [1.234_567, 2.5, 0.5],
            [5.999, 1.001, 0.5],
        ] {
            let back = q.dequantize(q.position(p));
            for k in 0..3 {
                assert!((back[k] - p[k]).abs() <= 0.5 * q.step * 1.001, "{p:?} -> {back:?}");
            }
        }
        // A mesh of one point quantizes to zeros on a unit grid.
        let one = Quant::of([1.0; 3], [1.0; 3], None);
        assert_eq!((one.step, one.position([1.0; 3])), (1.0, [0; 4]));
    }

    #[test]
    fn normals_and_texture_coordinates_use_the_full_integer_range() {
        assert_eq!(normal([1.0, -1.0, 0.0]), [127, -127, 0, 0]);
        assert_eq!(normal([f32::NAN, 0.5, -0.5]), [0, 64, -64, 0]);
        assert_eq!(uv([0.0, 1.0]), [0, 65535]);
        let m = ([0.0; 3], [1.0; 3]);
        assert!(Quant::of(m.0, m.1, Some(([0.0, 0.0], [1.0, 1.0]))).uvs);
        assert!(
            !Quant::of(m.0, m.1, Some(([0.0, -0.1], [1.0, 1.0]))).uvs,
            "REPEAT-style coordinates stay floats"
        );
        assert!(!Quant::of(m.0, m.1, None).uvs);
    }
}
