//! The tracer sees what the renderer will see (issue 13, item 2): an alpha-masked checker card's shadow
//! is the checker, cell by cell, against the analytic projection; a blended card stops the fraction of
//! rays its alpha says; base colour textures are sRGB and scale the albedo of a rendered plane exactly;
//! normal maps tilt the shading normal; emissive textures scale what an emitter sends.

use glam::{Mat4, Vec2, Vec3};

use super::*;
use crate::scene::{AlphaMode, Image, Texture as SceneTexture, TextureRef};
use crate::trace::texture::Texture;

/// `n` images (their bytes are set on the proxy) and a texture of each: texture `i` shows image `i`.
fn add_images(ts: &mut TestScene, n: u32) {
    for i in 0..n {
        ts.scene.images.push(Image {
            name: None,
            mime_type: Some("image/png".into()),
            blob: None,
            uri: None,
        });
        ts.scene.textures.push(SceneTexture {
            name: None,
            source: Some(i),
            sampler: None,
        });
    }
}

/// The material seen at the centre of a 2 x 2 plane of material `m` whose corners all have texture
/// coordinates `uv` (set 0) and `uv1` (set 1), image 0 being `image`.
fn material_on_plane(mut ts: TestScene, m: u32, uv: [f32; 2], uv1: [f32; 2], image: Texture) -> crate::trace::Material {
    let mut plane = quad(Vec3::new(-1.0, -1.0, 0.0), Vec3::X * 2.0, Vec3::Y * 2.0, Some(m));
    plane.uvs = vec![uv; 4];
    plane.uvs1 = vec![uv1; 4];
    let plane = ts.mesh(plane);
    ts.instance(plane, Mat4::IDENTITY);
    ts.camera(Mat4::from_translation(Vec3::new(0.0, 0.0, 3.0)), 60.0);
    let mut s = ts.in_memory();
    s.set_texture(0, image);
    let h = s
        .closest_hit(&Ray::new(Vec3::new(0.2, 0.1, 1.0), -Vec3::Z), 0.0, f32::INFINITY)
        .unwrap();
    s.material_at(&s.surface(&h)).into_owned()
}

/// `n x n` cells, the even ones (x + y even) opaque white, the odd ones fully transparent.
fn checker(n: u32) -> Texture {
    let texels = (0..n * n)
        .map(|i| {
            if (i % n + i / n).is_multiple_of(2) {
                [255, 255, 255, 255]
            } else {
                [255, 255, 255, 0]
            }
        })
        .collect();
    Texture::from_rgba8(n, n, texels).unwrap()
}

/// A 2 x 2 card at height `CARD_Z` over a floor, a point light above at `LIGHT`, a camera looking down.
/// The card's texture coordinates put (0, 0) at its top-left corner (x = -1, y = +1), as glTF does.
const CARD_Z: f32 = 1.0;
const LIGHT: Vec3 = Vec3::new(0.0, 0.0, 3.0);

fn card_scene(alpha_mode: AlphaMode, alpha: f32, texture: Option<Texture>) -> ProxyScene {
    let mut ts = TestScene::new();
    add_images(&mut ts, 1);
    let card_m = ts.material(SceneMaterial {
        base_color: [1.0, 1.0, 1.0, alpha],
        alpha_mode,
        alpha_cutoff: (alpha_mode == AlphaMode::Mask).then_some(0.5),
        double_sided: true,
        base_color_texture: texture.is_some().then_some(TextureRef {
            texture: 0,
            tex_coord: 0,
            scale: 1.0,
            transform: None,
        }),
        ..diffuse(0.5)
    });
    let floor_m = ts.material(diffuse(0.5));
    let mut card = quad(
        Vec3::new(-1.0, -1.0, CARD_Z),
        Vec3::X * 2.0,
        Vec3::Y * 2.0,
        Some(card_m),
    );
    card.uvs = vec![[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]];
    let card = ts.mesh(card);
    let floor = ts.mesh(quad(
        Vec3::new(-3.0, -3.0, 0.0),
        Vec3::X * 6.0,
        Vec3::Y * 6.0,
        Some(floor_m),
    ));
    ts.instance(card, Mat4::IDENTITY);
    ts.instance(floor, Mat4::IDENTITY);
    ts.camera(Mat4::from_translation(Vec3::new(0.0, 0.0, 5.0)), 40.0);
    ts.light(SceneLightKind::Point, 10.0, Mat4::from_translation(LIGHT));
    let mut s = ts.in_memory();
    if let Some(t) = texture {
        s.set_texture(0, t);
    }
    s
}

/// Where the segment from floor point `p` to the light crosses the card, in texels of an `n`-cell
/// checker: `None` outside the card.
fn crossing(p: Vec3, n: u32) -> Option<Vec2> {
    let s = CARD_Z / LIGHT.z;
    let q = p + (LIGHT - p) * s;
    let uv = Vec2::new((q.x + 1.0) / 2.0, (1.0 - q.y) / 2.0);
    (uv.cmpgt(Vec2::ZERO).all() && uv.cmplt(Vec2::ONE).all()).then_some(uv * n as f32)
}

#[test]
fn an_alpha_masked_checker_card_casts_the_checker_as_its_shadow() {
    let n = 8;
    let s = card_scene(AlphaMode::Mask, 1.0, Some(checker(n)));
    let (mut checked, mut shadowed) = (0, 0);
    for iy in 0..80 {
        for ix in 0..80 {
            let p = Vec3::new(-1.48 + 2.96 * ix as f32 / 79.0, -1.48 + 2.96 * iy as f32 / 79.0, 0.0);
            let Some(t) = crossing(p, n) else {
                continue;
            };
            let f = t.fract();
            // Bilinear filtering puts the 0.5 crossing exactly on a cell border; stay off the borders.
            if f.x < 0.05 || f.x > 0.95 || f.y < 0.05 || f.y > 0.95 {
                continue;
            }
            let opaque = (t.x as u32 + t.y as u32).is_multiple_of(2);
            let clear = s.segment_clear(p, Vec3::Z, LIGHT, Vec3::ZERO);
            assert_eq!(clear, !opaque, "floor point {p}: card texel {t}");
            // The silhouette test's query sees the same card.
            let (ray, tmax) = segment_ray(p, Vec3::Z, LIGHT, Vec3::ZERO);
            assert_eq!(s.first_two_hits(&ray, 0.0, tmax).first.is_some(), opaque);
            checked += 1;
            shadowed += usize::from(!clear);
        }
    }
    assert!(checked > 2000, "{checked}");
    let f = shadowed as f64 / checked as f64;
    assert!((f - 0.5).abs() < 0.05, "shadowed fraction {f}");

    // Camera rays pass the transparent cells to the floor and stop on the opaque ones.
    for (t, want_z) in [(Vec2::new(0.5, 0.5), CARD_Z), (Vec2::new(1.5, 0.5), 0.0)] {
        let uv = t / n as f32;
        let x = Vec3::new(uv.x * 2.0 - 1.0, 1.0 - uv.y * 2.0, 5.0);
        let h = s.closest_hit(&Ray::new(x, -Vec3::Z), 0.0, f32::INFINITY).unwrap();
        assert!((s.surface(&h).position.z - want_z).abs() < 1e-4, "texel {t}");
    }
}

#[test]
fn an_opaque_card_ignores_its_alpha_and_a_card_without_its_image_is_its_factor() {
    // OPAQUE: the texture's alpha is not read, the whole card shadows.
    let s = card_scene(AlphaMode::Opaque, 1.0, Some(checker(8)));
    assert!(!s.segment_clear(Vec3::new(0.1, 0.3, 0.0), Vec3::Z, LIGHT, Vec3::ZERO));
    assert!(!s.segment_clear(Vec3::new(0.4, 0.3, 0.0), Vec3::Z, LIGHT, Vec3::ZERO));
    // MASK with a factor below the cutoff and no texture: nothing stops.
    let s = card_scene(AlphaMode::Mask, 0.4, None);
    assert!(s.segment_clear(Vec3::new(0.1, 0.3, 0.0), Vec3::Z, LIGHT, Vec3::ZERO));
}

#[test]
fn a_blended_card_stops_the_fraction_of_rays_its_alpha_says() {
    for alpha in [0.25f32, 0.75] {
        let s = card_scene(AlphaMode::Blend, alpha, None);
        let mut rng = Rng::new(3);
        let (mut n, mut blocked) = (0, 0);
        while n < 8000 {
            let p = Vec3::new(rng.next_f32() * 2.8 - 1.4, rng.next_f32() * 2.8 - 1.4, 0.0);
            if crossing(p, 1).is_none() {
                continue;
            }
            n += 1;
            blocked += usize::from(!s.segment_clear(p, Vec3::Z, LIGHT, Vec3::ZERO));
        }
        let f = blocked as f64 / n as f64;
        // Binomial standard deviation at 8000 rays is under 0.005.
        assert!((f - alpha as f64).abs() < 0.02, "alpha {alpha}: blocked {f}");
    }
}

/// A plane under a directional light, its base colour a texture of one texel.
fn textured_plane(texel: [u8; 4], factor: f32, emissive: bool, normal: Option<[u8; 4]>) -> ProxyScene {
    let mut ts = TestScene::new();
    add_images(&mut ts, 2);
    let r = |t| {
        Some(TextureRef {
            texture: t,
            tex_coord: 0,
            scale: 1.0,
            transform: None,
        })
    };
    let m = ts.material(SceneMaterial {
        base_color_texture: r(0),
        emissive_texture: if emissive { r(0) } else { None },
        emissive: if emissive { [1.0; 3] } else { [0.0; 3] },
        normal_texture: if normal.is_some() { r(1) } else { None },
        ..diffuse(factor)
    });
    let mut plane = quad(
        Vec3::new(-100.0, -100.0, 0.0),
        Vec3::X * 200.0,
        Vec3::Y * 200.0,
        Some(m),
    );
    plane.uvs = vec![[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]];
    let plane = ts.mesh(plane);
    ts.instance(plane, Mat4::IDENTITY);
    ts.camera(Mat4::from_translation(Vec3::new(0.0, 0.0, 3.0)), 60.0);
    ts.light(SceneLightKind::Directional, 3.0, Mat4::IDENTITY);
    let mut s = ts.in_memory();
    s.set_texture(0, Texture::from_rgba8(1, 1, vec![texel]).unwrap());
    if let Some(nt) = normal {
        s.set_texture(1, Texture::from_rgba8(1, 1, vec![nt]).unwrap());
    }
    s
}

#[test]
fn a_base_colour_texture_is_srgb_and_scales_the_rendered_albedo() {
    let (factor, e) = (0.8f32, 3.0f32);
    let s = textured_plane([188, 94, 255, 255], factor, false, None);
    let img = render(&s, &opts(8, 8, 2, 3));
    let lin = [188.0f32, 94.0, 255.0].map(|c| crate::trace::texture::srgb_to_linear(c / 255.0));
    for p in &img.pixels {
        for c in 0..3 {
            let want = factor * lin[c] / std::f32::consts::PI * e;
            assert!((p[c] - want).abs() < 1e-4 * want, "channel {c}: {} vs {want}", p[c]);
        }
    }
}

#[test]
fn an_emissive_texture_scales_the_emission_seen() {
    let s = textured_plane([188, 0, 255, 255], 0.0, true, None);
    let h = s
        .closest_hit(&Ray::new(Vec3::new(0.0, 0.0, 1.0), -Vec3::Z), 0.0, f32::INFINITY)
        .unwrap();
    let m = s.material_at(&s.surface(&h));
    let want = crate::trace::texture::srgb_to_linear(188.0 / 255.0);
    assert!(
        (m.emission - Vec3::new(want, 0.0, 1.0)).length() < 1e-6,
        "{}",
        m.emission
    );
}

#[test]
fn a_normal_map_tilts_the_shading_normal_and_the_shading() {
    // Texel (1, 0.5, 0.5): the tangent, +u, which is +X on this plane.
    let s = textured_plane([255, 255, 255, 255], 0.5, false, Some([255, 128, 128, 255]));
    let h = s
        .closest_hit(&Ray::new(Vec3::new(0.0, 0.0, 1.0), -Vec3::Z), 0.0, f32::INFINITY)
        .unwrap();
    let sh = s.surface(&h);
    assert!((sh.ns - Vec3::X).length() < 0.01, "{}", sh.ns);
    assert_eq!(sh.ng, Vec3::Z);
    // A flat texel leaves it.
    let s = textured_plane([255, 255, 255, 255], 0.5, false, Some([128, 128, 255, 255]));
    let sh = s.surface(
        &s.closest_hit(&Ray::new(Vec3::new(0.0, 0.0, 1.0), -Vec3::Z), 0.0, f32::INFINITY)
            .unwrap(),
    );
    assert!((sh.ns - Vec3::Z).length() < 0.01, "{}", sh.ns);
}

#[test]
fn vertex_colours_multiply_the_base_colour_as_gltf_says() {
    let (factor, e) = (0.8f32, 3.0f32);
    let colour = [0.5f32, 0.25, 1.0];
    let mut ts = TestScene::new();
    let m = ts.material(diffuse(factor));
    let mut plane = quad(
        Vec3::new(-100.0, -100.0, 0.0),
        Vec3::X * 200.0,
        Vec3::Y * 200.0,
        Some(m),
    );
    plane.colors = vec![colour; 4];
    let plane = ts.mesh(plane);
    ts.instance(plane, Mat4::IDENTITY);
    ts.camera(Mat4::from_translation(Vec3::new(0.0, 0.0, 3.0)), 60.0);
    ts.light(SceneLightKind::Directional, e, Mat4::IDENTITY);
    let img = render(&ts.in_memory(), &opts(8, 8, 2, 3));
    for p in &img.pixels {
        for c in 0..3 {
            let want = factor * colour[c] / std::f32::consts::PI * e;
            assert!((p[c] - want).abs() < 1e-4 * want, "channel {c}: {} vs {want}", p[c]);
        }
    }
}

#[test]
fn a_map_on_the_second_texture_coordinate_set_reads_that_set() {
    let mut ts = TestScene::new();
    add_images(&mut ts, 1);
    let m = ts.material(SceneMaterial {
        base_color_texture: Some(TextureRef {
            texture: 0,
            tex_coord: 1,
            scale: 1.0,
            transform: None,
        }),
        ..diffuse(1.0)
    });
    // Set 0 would read the left (black) texel, set 1 reads the right (white) one.
    let image = Texture::from_rgba8(2, 1, vec![[0, 0, 0, 255], [255, 255, 255, 255]]).unwrap();
    let mat = material_on_plane(ts, m, [0.25, 0.5], [0.75, 0.5], image);
    assert_eq!(mat.base, Vec3::ONE);
}

#[test]
fn a_metallic_roughness_texture_scales_roughness_by_green_and_metalness_by_blue() {
    let mut ts = TestScene::new();
    add_images(&mut ts, 1);
    let m = ts.material(SceneMaterial {
        metallic: 0.5,
        roughness: 1.0,
        metallic_roughness_texture: Some(TextureRef {
            texture: 0,
            tex_coord: 0,
            scale: 1.0,
            transform: None,
        }),
        ..diffuse(1.0)
    });
    let image = Texture::from_rgba8(1, 1, vec![[0, 51, 255, 255]]).unwrap();
    let mat = material_on_plane(ts, m, [0.5, 0.5], [0.5, 0.5], image);
    assert!(
        (mat.roughness - 0.2).abs() < 1e-6 && (mat.metallic - 0.5).abs() < 1e-6,
        "{mat:?}"
    );
}

/// `ProxyScene::shade` keeps what the hits of one face share in a memo: its answers are those of
/// `surface` and `material_at`, bit for bit, whether the memo holds the hit's face, another face, or the
/// same face number of another scene (instanced spheres with vertex normals, plain and glossy quads, a
/// base-colour and emissive texture, a normal map, vertex colours).
#[test]
fn shading_through_the_face_memo_is_the_surface_and_the_material_bit_for_bit() {
    let coloured = {
        let mut ts = TestScene::new();
        let m = ts.material(diffuse(0.8));
        let mut plane = quad(
            Vec3::new(-100.0, -100.0, 0.0),
            Vec3::X * 200.0,
            Vec3::Y * 200.0,
            Some(m),
        );
        plane.colors = vec![[0.5, 0.25, 1.0], [1.0, 0.5, 0.25], [0.25, 1.0, 0.5], [0.5, 0.5, 0.5]];
        let plane = ts.mesh(plane);
        ts.instance(plane, Mat4::IDENTITY);
        ts.in_memory()
    };
    let scenes = [
        (super::mixed_scene(), Vec3::new(0.0, -5.0, 2.0)),
        (
            textured_plane([200, 100, 50, 255], 0.8, true, None),
            Vec3::new(0.0, 0.0, 3.0),
        ),
        (
            textured_plane([90, 180, 40, 255], 0.5, false, Some([160, 90, 230, 255])),
            Vec3::new(0.0, 0.0, 3.0),
        ),
        (coloured, Vec3::new(0.0, 0.0, 3.0)),
    ];
    // Per scene, the hits of a fan of rays from its eye, each twice in a row (the memo holds its face).
    let mut rng = Rng::new(5);
    let hits: Vec<Vec<Hit>> = scenes
        .iter()
        .map(|(s, eye)| {
            let mut hits = Vec::new();
            for _ in 0..400 {
                let target = in_box(&mut rng, Vec3::new(-2.5, -2.5, 0.0), Vec3::new(5.0, 5.0, 1.5));
                if let Some(h) = s.closest_hit(&Ray::new(*eye, (target - *eye).normalize()), 0.0, f32::INFINITY) {
                    hits.extend([h, h]);
                }
            }
            assert!(hits.len() >= 400, "the rays meet the scene");
            hits
        })
        .collect();
    let mut memo = FaceMemo::default();
    let check = |s: &ProxyScene, h: &Hit, memo: &mut FaceMemo| {
        let want = s.surface(h);
        let (got, material) = s.shade(h, memo);
        assert_eq!(format!("{got:?}"), format!("{want:?}"), "the surface of {h:?}");
        assert_eq!(*material, *s.material_at(&want), "the material of {h:?}");
    };
    for (k, (s, _)) in scenes.iter().enumerate() {
        for h in &hits[k] {
            check(s, h, &mut memo);
        }
        if k != 2 {
            // Every face met here has its material as it is or textures without a normal map: kept.
            assert_ne!(memo, FaceMemo::default(), "scene {k} fills the memo");
        }
    }
    // Scenes taking turns, their hits interleaved: the same face numbers in other scenes.
    for i in 0..hits.iter().map(Vec::len).max().unwrap_or(0) {
        for (k, (s, _)) in scenes.iter().enumerate() {
            if let Some(h) = hits[k].get(i) {
                check(s, h, &mut memo);
            }
        }
    }
}
