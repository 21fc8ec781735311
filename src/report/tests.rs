use super::flip::{default_ppd, flip_map, magma};
use super::*;

/// A `w × h` image of encoded sRGB values `f(x, y, channel)` (computed in f64 and rounded to f32, as the
/// NumPy script that produced the reference numbers did).
fn srgb(w: usize, h: usize, f: impl Fn(usize, usize, usize) -> f64) -> Vec<[f32; 3]> {
    (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| [0, 1, 2].map(|c| f(x, y, c) as f32))
        .collect()
}

/// The script's integer hash noise in [0, 1].
fn hashv(x: usize, y: usize, c: usize, seed: u32) -> f64 {
    let mut h = (x as u32).wrapping_mul(73856093)
        ^ (y as u32).wrapping_mul(19349663)
        ^ (c as u32).wrapping_mul(83492791)
        ^ seed.wrapping_mul(2654435761);
    h = h.wrapping_mul(2246822519);
    h ^= h >> 13;
    (h >> 24) as f64 / 255.0
}

/// The script's smooth pattern with a little noise.
fn smooth(x: usize, y: usize, c: usize, seed: u32) -> f64 {
    let v = 0.5 + 0.4 * (0.21 * x as f64 + 0.13 * y as f64 * (c + 1) as f64).sin() + 0.1 * (hashv(x, y, c, seed) - 0.5);
    v.clamp(0.0, 1.0)
}

struct Case {
    name: &'static str,
    w: usize,
    h: usize,
    reference: Vec<[f32; 3]>,
    test: Vec<[f32; 3]>,
    /// mean, max, pixel (0, 0), pixel (w / 2, h / 2) printed by `flip_reference.py`: `flip_evaluator` 1.7
    /// (`evaluate(ref, test, "LDR", applyMagma=False)` on float32 sRGB arrays).
    expected: [f64; 4],
}

fn cases() -> Vec<Case> {
    let grad = |x: usize, y: usize, c: usize| [x as f64 / 22.0, y as f64 / 16.0, 0.5][c];
    let checker = |x: usize, y: usize| if ((x / 3) + (y / 3)) % 2 == 1 { 1.0 } else { 0.0 };
    vec![
        Case {
            name: "black_white",
            w: 16,
            h: 16,
            reference: srgb(16, 16, |_, _, _| 0.0),
            test: srgb(16, 16, |_, _, _| 1.0),
            expected: [0.9673910, 0.9673883, 0.9673883, 0.9673883],
        },
        Case {
            name: "gray_levels",
            w: 12,
            h: 9,
            reference: srgb(12, 9, |_, _, _| 64.0 / 255.0),
            test: srgb(12, 9, |_, _, _| 80.0 / 255.0),
            expected: [0.2232336, 0.2232332, 0.2232332, 0.2232332],
        },
        Case {
            name: "gradient_square",
            w: 23,
            h: 17,
            reference: srgb(23, 17, grad),
            test: srgb(23, 17, |x, y, c| {
                if (6..12).contains(&x) && (4..10).contains(&y) {
                    if c == 0 {
                        0.9
                    } else {
                        0.1
                    }
                } else {
                    grad(x, y, c)
                }
            }),
            expected: [0.1397639, 0.8104438, 0.0049751, 0.6348484],
        },
        Case {
            name: "noise",
            w: 20,
            h: 14,
            reference: srgb(20, 14, |x, y, c| hashv(x, y, c, 1)),
            test: srgb(20, 14, |x, y, c| hashv(x, y, c, 2)),
            expected: [0.5181621, 0.9641945, 0.6455027, 0.7039356],
        },
        Case {
            name: "noise_vs_blur",
            w: 31,
            h: 25,
            reference: srgb(31, 25, |x, y, c| hashv(x, y, c, 3)),
            test: srgb(31, 25, |x, y, c| (hashv(x, y, c, 3) + hashv(x + 1, y, c, 3)) / 2.0),
            expected: [0.2703409, 0.5344671, 0.3864103, 0.2851609],
        },
        Case {
            name: "checker_shift",
            w: 24,
            h: 24,
            reference: srgb(24, 24, |x, y, _| checker(x, y)),
            test: srgb(24, 24, |x, y, _| checker(x + 1, y)),
            expected: [0.3105916, 0.9701961, 0.6073215, 0.1845016],
        },
        Case {
            name: "column",
            w: 1,
            h: 7,
            reference: srgb(1, 7, |_, y, _| y as f64 / 6.0),
            test: srgb(1, 7, |_, y, _| (6 - y) as f64 / 6.0),
            expected: [0.7835722, 0.9819925, 0.9819925, 0.0000139],
        },
        Case {
            name: "large",
            w: 64,
            h: 48,
            reference: srgb(64, 48, |x, y, c| smooth(x, y, c, 5)),
            test: srgb(64, 48, |x, y, c| 0.8 * smooth(x + 1, y, c, 6)),
            expected: [0.5644272, 0.8147973, 0.4085364, 0.4415184],
        },
        Case {
            name: "red_blue",
            w: 8,
            h: 8,
            reference: srgb(8, 8, |_, _, c| [1.0, 0.0, 0.0][c]),
            test: srgb(8, 8, |_, _, c| [0.0, 0.0, 1.0][c]),
            expected: [0.9650831, 0.9650824, 0.9650824, 0.9650824],
        },
    ]
}

#[test]
fn flip_matches_reference_implementation() {
    assert!((default_ppd() - 67.020645).abs() < 1e-4);
    for c in cases() {
        let map = flip_map(&c.reference, &c.test, c.w, c.h, default_ppd());
        assert_eq!(map.len(), c.w * c.h, "{}", c.name);
        let mean = map.iter().map(|&v| v as f64).sum::<f64>() / map.len() as f64;
        let max = map.iter().copied().fold(0.0f32, f32::max) as f64;
        let got = [mean, max, map[0] as f64, map[(c.h / 2) * c.w + c.w / 2] as f64];
        eprintln!("{}: {got:?} reference {:?}", c.name, c.expected);
        for (k, (g, e)) in got.iter().zip(c.expected).enumerate() {
            // Same arithmetic as the reference but for summation order and rounding (the column case's
            // middle pixel is 0 up to rounding noise, which the power 0.7 magnifies to 1e-5).
            assert!((g - e).abs() < 1e-4, "{} value {k}: got {g}, reference {e}", c.name);
        }
    }
}

#[test]
fn flip_is_symmetric_for_swapped_uniform_images() {
    // Colour and feature terms are both symmetric in the two images.
    let c = &cases()[3];
    let a = flip_map(&c.reference, &c.test, c.w, c.h, default_ppd());
    let b = flip_map(&c.test, &c.reference, c.w, c.h, default_ppd());
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-6);
    }
}

#[test]
fn flip_handles_degenerate_input() {
    let ppd = default_ppd();
    assert!(flip_map(&[], &[], 0, 0, ppd).is_empty());
    assert!(flip_map(&[[0.0; 3]; 3], &[[0.0; 3]; 4], 2, 2, ppd).is_empty());
    assert!(flip_map(&[[0.0; 3]; 4], &[[0.0; 3]; 4], 2, 2, 0.0).is_empty());
    assert!(flip_map(&[[0.0; 3]; 4], &[[0.0; 3]; 4], 2, 2, f32::NAN).is_empty());
    assert!(flip_map(&[[0.0; 3]; 4], &[[0.0; 3]; 4], 2, 2, 1e30).is_empty());
    assert!(flip_map(&[[0.0; 3]; 4], &[[0.0; 3]; 4], usize::MAX, 2, ppd).is_empty());
    // NaN, infinities and out-of-range values are clamped, never propagated.
    let odd = [[f32::NAN, f32::INFINITY, -1.0], [2.0, f32::NEG_INFINITY, 0.5]];
    let map = flip_map(&odd, &[[0.5; 3]; 2], 2, 1, ppd);
    assert_eq!(map.len(), 2);
    assert!(map.iter().all(|v| (0.0..=1.0).contains(v)), "{map:?}");
    // A single pixel.
    let one = flip_map(&[[0.0; 3]], &[[1.0; 3]], 1, 1, ppd);
    assert!((one[0] - 0.9673883).abs() < 1e-5);
}

#[test]
fn magma_stops() {
    assert_eq!(magma(0.0), [0.001462, 0.000466, 0.013866]);
    assert_eq!(magma(-3.0), magma(0.0));
    assert_eq!(magma(f32::NAN), magma(0.0));
    assert_eq!(magma(1.0), [0.987053, 0.991438, 0.749504]);
    assert_eq!(magma(7.0), magma(1.0));
    let m = magma(128.0 / 255.0);
    for (a, b) in m.iter().zip([0.716387, 0.214982, 0.475290]) {
        assert!((a - b).abs() < 1e-6);
    }
    // Brightness grows along the map.
    let lum = |c: [f32; 3]| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2];
    for i in 0..100 {
        assert!(lum(magma((i + 1) as f32 / 100.0)) > lum(magma(i as f32 / 100.0)));
    }
}

fn image(width: u32, height: u32, f: impl Fn(u32, u32) -> [f32; 3]) -> Image {
    let pixels = (0..height)
        .flat_map(|y| (0..width).map(move |x| (x, y)))
        .map(|(x, y)| f(x, y))
        .collect();
    Image { width, height, pixels }
}

#[test]
fn identical_images_have_no_error() {
    let a = image(9, 7, |x, y| [x as f32 * 0.3, y as f32 * 0.2, 0.5]);
    let e = image_error(&a, &a).unwrap();
    assert_eq!(e, ImageError::default());
    let d = difference_image(&a, &a);
    assert_eq!((d.width, d.height), (9, 7));
    assert!(d.pixels.iter().all(|&p| p == magma(0.0)));
}

#[test]
fn rmse_is_exact_on_a_tiny_image() {
    // Pixel 0: black against a radiance that saturates the display (1 after tone mapping); pixel 1:
    // equal. Display RMSE sqrt(3 / 6), linear sqrt(3 * 1e8 / 6).
    let a = image(2, 1, |_, _| [0.0; 3]);
    let b = image(2, 1, |x, _| if x == 0 { [1.0e4; 3] } else { [0.0; 3] });
    let e = image_error(&a, &b).unwrap();
    assert_eq!(e.rmse, 0.5f64.sqrt());
    assert!((e.rmse_linear - 1.0e4 * 0.5f64.sqrt()).abs() < 1e-9);
    assert!(e.flip_max > 0.9 && e.flip_mean > 0.0 && e.flip_mean <= e.flip_max);

    // One channel of one pixel off by a known display amount.
    let r = 0.25f32;
    let t = tone_map([r; 3])[0] as f64;
    let a = image(2, 2, |_, _| [0.0; 3]);
    let b = image(2, 2, |x, y| if (x, y) == (1, 1) { [0.0, r, 0.0] } else { [0.0; 3] });
    let e = image_error(&a, &b).unwrap();
    assert!((e.rmse - (t * t / 12.0).sqrt()).abs() < 1e-12);
    assert!((e.rmse_linear - (0.0625f64 / 12.0).sqrt()).abs() < 1e-12);
}

#[test]
fn bad_sizes_are_errors() {
    let a = image(4, 3, |_, _| [0.1; 3]);
    let b = image(3, 4, |_, _| [0.1; 3]);
    let err = image_error(&a, &b).unwrap_err().to_string();
    assert!(err.contains("differ in size"), "{err}");
    let mut broken = a.clone();
    broken.pixels.pop();
    assert!(image_error(&broken, &a).is_err());
    assert!(image_error(&a, &broken).is_err());
    // The difference picture compares the common part instead.
    let d = difference_image(&a, &b);
    assert_eq!((d.width, d.height, d.pixels.len()), (3, 3, 9));
    let d = difference_image(&broken, &a);
    assert_eq!(d.pixels.len(), 12);
    let empty = Image::new(0, 5);
    assert_eq!(image_error(&empty, &empty).unwrap(), ImageError::default());
    assert!(difference_image(&empty, &a).pixels.is_empty());
}

#[test]
fn html_escaping() {
    assert_eq!(
        escape(r#"<mesh a="1" & 'b'>"#),
        "&lt;mesh a=&quot;1&quot; &amp; &#39;b&#39;&gt;"
    );
    assert_eq!(escape("plain ümlaut"), "plain ümlaut");
}

fn input<'a>(original: &'a Image, reduced: &'a Image, extra: Option<&'a Image>) -> ReportInput<'a> {
    ReportInput {
        title: "Report <figure1>".into(),
        original,
        reduced,
        heatmap: extra,
        shadow_mask: extra,
        meshes: vec![
            MeshRow {
                name: "<script>alert(\"x\")</script>&".into(),
                vertices_before: 1_234_567,
                vertices_after: 12_345,
                triangles_before: 2_469_000,
                triangles_after: 24_600,
                budget_share: 0.75,
                view: 0.5,
                irradiance: 1.0e-7,
                silhouette: 0.0,
                shadow: 123.456,
                status: "reduced".into(),
            },
            MeshRow {
                name: "floor".into(),
                vertices_before: 4,
                vertices_after: 4,
                triangles_before: 2,
                triangles_after: 2,
                budget_share: 0.25,
                status: "kept (below threshold)".into(),
                ..MeshRow::default()
            },
        ],
        summary: vec![
            ("mode".into(), "silhouette".into()),
            ("time <total>".into(), "1.5 s".into()),
        ],
        exposure: 1.0,
    }
}

#[test]
fn write_produces_the_page_and_pictures() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report");
    let a = image(40, 30, |x, y| [x as f32 / 40.0, y as f32 / 30.0, 0.3]);
    let b = image(40, 30, |x, y| {
        if x > 20 {
            [0.0; 3]
        } else {
            [x as f32 / 40.0, y as f32 / 30.0, 0.3]
        }
    });
    let heat = image(40, 30, |x, _| [x as f32 / 40.0, 0.0, 1.0 - x as f32 / 40.0]);
    let files = write(&out, &input(&a, &b, Some(&heat))).unwrap();
    assert_eq!(files.error, image_error(&a, &b).unwrap());
    assert!(files.error.flip_mean > 0.0 && files.error.rmse > 0.0);
    let html = std::fs::read_to_string(&files.index).unwrap();
    for f in [
        ORIGINAL_FILE,
        REDUCED_FILE,
        DIFFERENCE_FILE,
        HEATMAP_FILE,
        SHADOW_MASK_FILE,
    ] {
        assert!(out.join(f).is_file(), "{f}");
        assert!(html.contains(&format!("src=\"{f}\"")), "{f}");
    }
    assert_eq!(files.heatmap.as_deref(), Some(out.join(HEATMAP_FILE).as_path()));
    // Text is escaped: no markup from the input gets through.
    assert!(!html.contains("<script>"));
    assert!(html.contains("&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt;&amp;"));
    assert!(html.contains("Report &lt;figure1&gt;"));
    assert!(html.contains("time &lt;total&gt;"));
    assert!(html.contains(&format!("{:.4}", files.error.flip_mean)));
    assert!(html.contains("1\u{2009}234\u{2009}567"));
    assert!(html.contains("75.00\u{a0}%"));
    assert!(html.contains("red high, blue low"));
    assert!(html.contains("red: suppressed by outshining"));
    // Totals row.
    assert!(html.contains("1\u{2009}234\u{2009}571"));
    // Nothing left under a temporary name.
    let names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 6, "{names:?}");
    assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");

    // The renders decode to exactly the bytes `meshlight render` writes.
    let png = image::open(&files.original).unwrap().to_rgb8();
    assert_eq!(png.into_raw(), a.to_srgb8(1.0));
    let diff = image::open(&files.difference).unwrap().to_rgb8();
    assert_eq!((diff.width(), diff.height()), (40, 30));
    let heat_png = image::open(out.join(HEATMAP_FILE)).unwrap().to_rgb8();
    assert_eq!(heat_png.get_pixel(0, 0).0, [0, 0, 255]);

    // Without the importance pictures the page does not name them.
    let out2 = dir.path().join("report2");
    let files = write(&out2, &input(&a, &a, None)).unwrap();
    assert_eq!(files.error, ImageError::default());
    assert!(files.heatmap.is_none() && files.shadow_mask.is_none());
    let html = std::fs::read_to_string(&files.index).unwrap();
    assert!(!html.contains(HEATMAP_FILE) && !html.contains(SHADOW_MASK_FILE));
    assert!(!out2.join(HEATMAP_FILE).exists());
}

#[test]
fn write_rejects_bad_input_without_writing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    let a = image(4, 4, |_, _| [0.5; 3]);
    let b = image(5, 4, |_, _| [0.5; 3]);
    assert!(write(&out, &input(&a, &b, None)).is_err());
    let empty = Image::new(0, 0);
    assert!(write(&out, &input(&empty, &empty, None)).is_err());
    let mut bad_heat = a.clone();
    bad_heat.pixels.truncate(3);
    assert!(write(&out, &input(&a, &a, Some(&bad_heat))).is_err());
    assert!(!out.exists());
}
