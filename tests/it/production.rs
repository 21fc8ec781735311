//! Issue 13, production scenes: what real scenes bring that the generated demo does not (so far: flat
//! shading and meshes that cannot reach their budget).

use std::fmt::Write as _;
use std::path::Path;
use std::process::Command;

fn meshlight() -> Command {
    Command::new(env!("CARGO_BIN_EXE_meshlight"))
}

/// Run meshlight with these arguments and expect success (stderr in the message otherwise).
macro_rules! run_ok {
    ($($a:expr),+ $(,)?) => {{
        let o = meshlight()$(.arg($a))+.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }};
}

/// The unit UV sphere of `seg` x `rings`: its points (a vertex per pole) and its outward faces.
fn unit_sphere(seg: u32, rings: u32) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let mut p = vec![[0.0f32, 0.0, 1.0]];
    for r in 1..rings {
        let th = std::f32::consts::PI * r as f32 / rings as f32;
        for s in 0..seg {
            let ph = std::f32::consts::TAU * s as f32 / seg as f32;
            p.push([th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()]);
        }
    }
    p.push([0.0, 0.0, -1.0]);
    let south = p.len() as u32 - 1;
    let id = |r: u32, s: u32| 1 + (r - 1) * seg + s % seg;
    let mut f = Vec::new();
    for s in 0..seg {
        f.push([0, id(1, s), id(1, s + 1)]);
        f.push([south, id(rings - 1, s + 1), id(rings - 1, s)]);
    }
    for r in 1..rings - 1 {
        for s in 0..seg {
            let (a, b, cc, d) = (id(r, s), id(r + 1, s), id(r + 1, s + 1), id(r, s + 1));
            f.push([a, b, cc]);
            f.push([a, cc, d]);
        }
    }
    (p, f)
}

/// A UV sphere of `seg` x `rings` around `c` as OBJ text, flat-shaded (a normal per face, every corner
/// split, as Blender writes its default primitives) or smooth; `base` is the number of `v` and `vn`
/// lines before it.
pub(crate) fn uv_sphere(
    name: &str,
    c: [f32; 3],
    seg: u32,
    rings: u32,
    flat: bool,
    base: (u32, u32),
) -> (String, u32, u32) {
    let (p, f) = unit_sphere(seg, rings);
    let mut o = format!("o {name}\n");
    for q in &p {
        let _ = writeln!(o, "v {} {} {}", q[0] + c[0], q[1] + c[1], q[2] + c[2]);
    }
    let (v0, n0) = base;
    let normals = if flat {
        for t in &f {
            let [a, b, cc] = t.map(|i| glam::Vec3::from(p[i as usize]));
            let n = (b - a).cross(cc - a).normalize();
            let _ = writeln!(o, "vn {} {} {}", n.x, n.y, n.z);
        }
        for (k, t) in f.iter().enumerate() {
            let n = n0 + k as u32 + 1;
            let _ = writeln!(
                o,
                "f {}//{n} {}//{n} {}//{n}",
                v0 + t[0] + 1,
                v0 + t[1] + 1,
                v0 + t[2] + 1
            );
        }
        f.len() as u32
    } else {
        for q in &p {
            let _ = writeln!(o, "vn {} {} {}", q[0], q[1], q[2]);
        }
        for t in &f {
            let [a, b, cc] = t.map(|i| v0 + i + 1);
            let _ = writeln!(o, "f {a}//{} {b}//{} {cc}//{}", a - v0 + n0, b - v0 + n0, cc - v0 + n0);
        }
        p.len() as u32
    };
    (o, p.len() as u32, normals)
}

/// An `n` x `n` grid at height `z` whose every face is there twice, once each way: a double-sided
/// sheet, non-manifold everywhere, so no vertex of it may move.
fn double_sided_sheet(name: &str, n: u32, z: f32, v0: u32) -> String {
    let mut o = format!("o {name}\n");
    for j in 0..n {
        for i in 0..n {
            let _ = writeln!(
                o,
                "v {} {} {z}",
                i as f32 / (n - 1) as f32 * 4.0 - 2.0,
                j as f32 / (n - 1) as f32 * 4.0 - 2.0
            );
        }
    }
    for j in 0..n - 1 {
        for i in 0..n - 1 {
            let a = v0 + j * n + i + 1;
            let (b, c, d) = (a + 1, a + n + 1, a + n);
            let _ = writeln!(o, "f {a} {b} {c}\nf {a} {c} {d}\nf {a} {c} {b}\nf {a} {d} {c}");
        }
    }
    o
}

fn run_json(scene: &Path, dir: &Path, mode: &str, reduction: &str) -> (serde_json::Value, String) {
    let _guard = crate::job::serial();
    let out = meshlight()
        .args(["--json", "run"])
        .arg(scene)
        .arg(dir.join(format!("out-{mode}.glb")))
        .arg("--job")
        .arg(dir.join(format!("job-{mode}")))
        .args([
            "--mode",
            mode,
            "--reduction",
            reduction,
            "--iterations",
            "2",
            "--width",
            "64",
            "--height",
            "48",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    (serde_json::from_slice(&out.stdout).unwrap(), stderr)
}

/// A flat-shaded mesh reduces to its budget (it used to stay whole, `no-legal-collapse`, exit 0 without
/// a word), and a mesh that cannot reach its budget is a warning that names it and the reason, while
/// the vertices it cannot give up come out of the other meshes' budgets, so the scene meets its target.
#[test]
fn flat_shaded_meshes_reduce_and_a_mesh_that_cannot_is_warned_of_and_paid_for_by_the_others() {
    let tmp = tempfile::tempdir().unwrap();
    let (flat, fv, fnn) = uv_sphere("flat", [0.0, 0.0, 1.2], 48, 24, true, (0, 0));
    let (smooth, sv, _) = uv_sphere("smooth", [2.5, 0.0, 1.2], 64, 32, false, (fv, fnn));
    let sheet = double_sided_sheet("sheet", 20, 0.0, fv + sv);
    let scene = tmp.path().join("scene.obj");
    std::fs::write(&scene, format!("{flat}{smooth}{sheet}")).unwrap();

    for mode in ["geometric", "full"] {
        let (r, stderr) = run_json(&scene, tmp.path(), mode, "0.8");
        let reduce = &r["reduce"];
        assert!(reduce.is_object(), "{r}");
        let rows = reduce["meshes"].as_array().unwrap();
        let row = |name: &str| {
            rows.iter()
                .find(|m| m["name"] == name)
                .unwrap_or_else(|| panic!("{name} in {reduce}"))
        };
        let (f, s, sh) = (row("flat"), row("smooth"), row("sheet"));
        let v = |m: &serde_json::Value, k: &str| m[k].as_u64().unwrap();
        // The flat sphere: 6 corners per position, welded for the decimation, within 1.1x its budget.
        assert!(v(f, "vertices_after") <= v(f, "budget") * 11 / 10, "{mode}: flat {f}");
        assert!(v(f, "vertices_after") * 4 < v(f, "vertices_before"), "{mode}: flat {f}");
        // The sheet keeps every vertex, says why, and is counted and warned of.
        assert_eq!(v(sh, "vertices_after"), 400, "{mode}: sheet {sh}");
        assert!(
            sh["short_of_budget"]
                .as_str()
                .is_some_and(|w| w.contains("non-manifold")),
            "{mode}: {sh}"
        );
        assert_eq!(reduce["short_of_budget"], 1, "{mode}");
        assert!(
            stderr.contains("warning: mesh 'sheet' kept 400 vertices"),
            "{mode}: {stderr}"
        );
        // Its budget was its floor, and the others paid for it: the scene meets the target.
        assert_eq!(v(sh, "budget"), 400, "{mode}: sheet {sh}");
        let total: u64 = rows.iter().map(|m| v(m, "vertices_after")).sum();
        let target = reduce["target"].as_u64().unwrap();
        assert!(
            total <= target + target / 100,
            "{mode}: {total} vertices for a target of {target}"
        );
        assert!(
            v(s, "vertices_after") < v(s, "vertices_before") / 2,
            "{mode}: smooth {s}"
        );
    }
}

/// `n` x `n` small closed spheres of 34 vertices in one mesh, spaced around `c`, as OBJ text (`v0` the
/// `v` lines before it): each part stops at a tetrahedron, so the mesh cannot go below `4 n^2` vertices
/// (12% of its count), which a pre-decimation to a higher count does not find.
pub(crate) fn pebbles(name: &str, n: u32, c: [f32; 3], v0: u32) -> String {
    let r = 0.04f32;
    let (p, f) = unit_sphere(8, 5);
    let mut o = format!("o {name}\n");
    let mut base = v0;
    for k in 0..n * n {
        let centre = [
            c[0] + 0.1 * (k % n) as f32 - 0.05 * n as f32,
            c[1] + 0.1 * (k / n) as f32 - 0.05 * n as f32,
            c[2],
        ];
        for q in &p {
            let _ = writeln!(
                o,
                "v {} {} {}",
                centre[0] + r * q[0],
                centre[1] + r * q[1],
                centre[2] + r * q[2]
            );
        }
        for t in &f {
            let _ = writeln!(o, "f {} {} {}", base + t[0] + 1, base + t[1] + 1, base + t[2] + 1);
        }
        base += p.len() as u32;
    }
    o
}

/// A ball with 100 pebbles inside it (unseen: no importance, so their budget is the floor of 4), whose
/// 3,400 vertices can only go down to 400: the pre-decimation to 20% reaches its target, and the
/// reduction's budget for the pebbles is below what they can reach. The first round ends above the scene
/// target, so a second round budgets the pebbles at the 400 they kept (taking their mesh from the first
/// round) and reduces the ball again to make up for it: the scene meets its target exactly. Found done
/// when run again.
#[test]
fn a_mesh_that_stops_above_its_budget_is_paid_for_by_a_second_round() {
    let tmp = tempfile::tempdir().unwrap();
    let (ball, bv, _) = uv_sphere("ball", [0.0, 0.0, 1.2], 128, 64, false, (0, 0));
    let scene = tmp.path().join("scene.obj");
    std::fs::write(&scene, format!("{ball}{}", pebbles("pebbles", 10, [0.0, 0.0, 1.2], bv))).unwrap();
    let (r, stderr) = run_json(&scene, tmp.path(), "full", "0.8");
    let reduce = &r["reduce"];
    let v = |m: &serde_json::Value, k: &str| m[k].as_u64().unwrap_or_else(|| panic!("{k} in {m}"));
    let rows = reduce["meshes"].as_array().unwrap();
    let row = |name: &str| rows.iter().find(|m| m["name"] == name).unwrap();
    let (b, p) = (row("ball"), row("pebbles"));
    let target = v(reduce, "target");
    assert_eq!(target, ((8066.0f64 + 3400.0) * 0.2).ceil() as u64);
    // Round 1 left the pebbles at 400 for a budget of 4, and the scene above its target.
    let rounds = reduce["rounds"]
        .as_array()
        .unwrap_or_else(|| panic!("no rounds: {reduce}"));
    assert_eq!(rounds.len(), 2, "{reduce}");
    assert_eq!(v(&rounds[0], "rebalanced"), 1);
    assert_eq!(v(&rounds[0], "vertices_after"), target - 4 + 400);
    // Round 2: the pebbles' budget is the 400 they kept, the ball takes the rest, the total is the target.
    assert_eq!((v(p, "budget"), v(p, "vertices_after")), (400, 400), "{p}");
    assert_eq!(p["stop"], "target");
    assert!(
        p["short_of_budget"].as_str().is_some_and(|w| w.contains("tetrahedron")),
        "{p}"
    );
    assert_eq!(v(b, "vertices_after"), target - 400, "{b}");
    assert_eq!(v(b, "vertices_after"), v(b, "budget"));
    assert_eq!(v(&rounds[1], "vertices_after"), target);
    assert_eq!(v(reduce, "vertices_after"), target);
    assert_eq!(
        (v(&rounds[1], "reduced"), v(reduce, "reduced")),
        (1, 1),
        "only the ball again"
    );
    assert_eq!(v(reduce, "short_of_budget"), 1);
    assert!(stderr.contains("warning: mesh 'pebbles' kept 400 vertices"), "{stderr}");
    // The pebbles' file is the first round's, listed by both generations; the ball's is the second's.
    let store = meshlight::store::Store::open(&tmp.path().join("job-full/store")).unwrap();
    let (g1, g2) = (v(&rounds[0], "generation") as u32, v(&rounds[1], "generation") as u32);
    assert_eq!(v(reduce, "generation") as u32, g2);
    let file = |g: u32, m: usize| store.generation(Some(g)).unwrap().meshes[m].geometry.clone().unwrap();
    assert_eq!(file(g2, 1), file(g1, 1));
    assert!(file(g2, 0).starts_with(&format!("g{g2:04}/")), "{}", file(g2, 0));
    let generations = store.manifest().generations.len();
    drop(store);
    // Run again: every round is found done, and nothing new is made.
    let (again, _) = run_json(&scene, tmp.path(), "full", "0.8");
    assert!(again["reduce"].is_null(), "{again}");
    assert!(
        again["resumed"].as_array().unwrap().iter().any(|t| t == "reduce"),
        "{again}"
    );
    assert_eq!(v(&again, "generation") as u32, g2);
    let store = meshlight::store::Store::open(&tmp.path().join("job-full/store")).unwrap();
    assert_eq!(store.manifest().generations.len(), generations);
    drop(store);
    // gc removes the first round and keeps the file the second shares; the reduction is still done.
    let gc = meshlight().arg("gc").arg(tmp.path().join("job-full")).output().unwrap();
    assert!(gc.status.success(), "{}", String::from_utf8_lossy(&gc.stderr));
    assert!(String::from_utf8_lossy(&gc.stdout).contains(&format!("removed [{g1}]")));
    let (again, _) = run_json(&scene, tmp.path(), "full", "0.8");
    assert!(again["reduce"].is_null(), "{again}");
    assert_eq!(v(&again, "generation") as u32, g2);
}

/// In geometric mode the second round gives exactly what one round gives when the floor is known in
/// advance (here, from a pre-decimation as deep as the reduction), and a job killed between the rounds
/// resumes in the second round, keeping the first.
#[test]
fn a_second_round_is_what_a_known_floor_gives_and_resumes_after_the_first() {
    let _guard = crate::job::serial();
    let tmp = tempfile::tempdir().unwrap();
    let (ball, bv, _) = uv_sphere("ball", [0.0, 0.0, 1.2], 96, 48, false, (0, 0));
    let scene = tmp.path().join("scene.obj");
    std::fs::write(&scene, format!("{ball}{}", pebbles("pebbles", 10, [0.0, 0.0, 1.2], bv))).unwrap();
    let s = |p: &Path| p.to_string_lossy().into_owned();
    let args = |name: &str, proxy: &str| -> Vec<String> {
        let mut a: Vec<String> = vec!["run".into(), s(&scene), s(&tmp.path().join(format!("{name}.glb")))];
        a.extend(
            [
                "--mode",
                "geometric",
                "--reduction",
                "0.9",
                "--proxy-reduction",
                proxy,
                "-q",
                "--json",
            ]
            .map(String::from),
        );
        a
    };
    // The proxy at 90% runs out of legal collapses at the pebbles' 400: one round, budgeted with it.
    let one = meshlight().args(args("one", "0.9")).output().unwrap();
    assert!(one.status.success());
    let one: serde_json::Value = serde_json::from_slice(&one.stdout).unwrap();
    assert!(one["reduce"]["rounds"].is_null(), "{}", one["reduce"]);
    // The proxy at 80% reaches its target: the first round budgets the pebbles at 340 and they stop at 400.
    crate::job::kill_at(&args("two", "0.8"), "reduce-round-1");
    let store = meshlight::store::Store::open(&tmp.path().join("two.glb.job/store")).unwrap();
    let first: Vec<u32> = store
        .manifest()
        .generations
        .iter()
        .filter(|g| g.stage == "reduce")
        .map(|g| g.id)
        .collect();
    assert_eq!(first.len(), 1);
    drop(store);
    let two = meshlight().args(args("two", "0.8")).output().unwrap();
    assert!(two.status.success(), "{}", String::from_utf8_lossy(&two.stderr));
    let two: serde_json::Value = serde_json::from_slice(&two.stdout).unwrap();
    let rounds = two["reduce"]["rounds"].as_array().unwrap();
    assert_eq!(rounds.len(), 2);
    assert_eq!(
        rounds[0]["generation"].as_u64(),
        Some(u64::from(first[0])),
        "the first round is kept"
    );
    assert!(rounds[0]["vertices_after"].as_u64() > two["reduce"]["target"].as_u64());
    assert_eq!(rounds[1]["vertices_after"], two["reduce"]["target"]);
    // The same reduction, byte for byte.
    let read = |n: &str| std::fs::read(tmp.path().join(n)).unwrap();
    assert!(
        read("one.glb") == read("two.glb"),
        "the rounds' output differs from one round with the floor known"
    );
    // The same as tasks in three shards: the committer finds the second round needed and prepares it,
    // and the shards reduce again.
    let planned = meshlight()
        .args(args("tasks", "0.8"))
        .args(["--executor", "external"])
        .output()
        .unwrap();
    assert!(planned.status.success(), "{}", String::from_utf8_lossy(&planned.stderr));
    let ran = crate::tasks::drive(&tmp.path().join("tasks.glb.job"), 3, None);
    assert_eq!(ran.iter().filter(|t| *t == "reduce").count(), 2, "{ran:?}");
    assert!(
        read("tasks.glb") == read("two.glb"),
        "the rounds as tasks differ from the local run"
    );
}

/// The conventions users of gltfpack and gltf-transform expect: `--keep F` (the fraction kept, as
/// gltfpack's `-si`) is `--reduction 1-F`, and `-` writes the GLB to standard output with the report on
/// stderr.
#[test]
fn keep_is_the_other_side_of_reduction_and_a_dash_is_stdout() {
    let _guard = crate::job::serial();
    let tmp = tempfile::tempdir().unwrap();
    let (flat, _, _) = uv_sphere("ball", [0.0; 3], 32, 16, false, (0, 0));
    let scene = tmp.path().join("ball.obj");
    std::fs::write(&scene, flat).unwrap();
    let common = ["--mode", "geometric", "-q"];
    let file = tmp.path().join("r.glb");
    let a = meshlight()
        .arg("run")
        .arg(&scene)
        .arg(&file)
        .args(["--reduction", "0.7"])
        .args(common)
        .output()
        .unwrap();
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    let b = meshlight()
        .arg("run")
        .arg(&scene)
        .arg("-")
        .arg("--job")
        .arg(tmp.path().join("job-stdout"))
        .args(["--keep", "0.3"])
        .args(common)
        .output()
        .unwrap();
    assert!(b.status.success(), "{}", String::from_utf8_lossy(&b.stderr));
    assert_eq!(
        b.stdout,
        std::fs::read(&file).unwrap(),
        "--keep 0.3 to stdout is --reduction 0.7"
    );
    assert!(
        String::from_utf8_lossy(&b.stderr).contains("wrote"),
        "the report goes to stderr"
    );
    // `export STORE -` too.
    let store = tmp.path().join("job-stdout/store");
    let c = meshlight()
        .arg("export")
        .arg(&store)
        .arg("-")
        .arg("-q")
        .output()
        .unwrap();
    assert!(c.status.success());
    assert_eq!(c.stdout, b.stdout);
    // Without --job the job has no name; --keep 0 and both amounts are usage errors.
    for args in [
        vec!["-"],
        vec!["x.glb", "--keep", "0"],
        vec!["x.glb", "--keep", "0.5", "--reduction", "0.5"],
    ] {
        let o = meshlight().arg("run").arg(&scene).args(&args).output().unwrap();
        assert_eq!(o.status.code(), Some(2), "{args:?}");
    }
}

/// World-space vertex positions of a scene, as `meshlight export` writes them to OBJ (flattened).
fn world_positions(scene: &Path, dir: &Path, name: &str) -> Vec<[f64; 3]> {
    let store = dir.join(format!("{name}.store"));
    let obj = dir.join(format!("{name}.obj"));
    for args in [
        vec!["import".into(), scene.to_path_buf(), store.clone()],
        vec!["export".into(), store.clone(), obj.clone()],
    ] {
        let o = meshlight().args(&args).arg("-q").output().unwrap();
        assert!(o.status.success(), "{name}: {}", String::from_utf8_lossy(&o.stderr));
    }
    std::fs::read_to_string(&obj)
        .unwrap()
        .lines()
        .filter_map(|l| l.strip_prefix("v "))
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            [v[0], v[1], v[2]]
        })
        .collect()
}

/// Issue 13: every compressed variant gltf-transform (`quantize`, `meshopt`, `draco`) and gltfpack
/// (default, `-cc`) make of a scene imports, with every position within the quantization step of the
/// uncompressed source (14 bits over the mesh's extent, both tools' default). They were refused before.
#[test]
fn compressed_gltf_from_gltf_transform_and_gltfpack_imports_within_the_quantization_step() {
    let tmp = tempfile::tempdir().unwrap();
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let source = world_positions(&data.join("obj-spot.obj"), tmp.path(), "source");
    let (lo, hi) = source.iter().fold(([f64::MAX; 3], [f64::MIN; 3]), |(lo, hi), p| {
        (
            [lo[0].min(p[0]), lo[1].min(p[1]), lo[2].min(p[2])],
            [hi[0].max(p[0]), hi[1].max(p[1]), hi[2].max(p[2])],
        )
    });
    let extent = (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max);
    let step = extent / ((1 << 14) - 1) as f64;
    // Nearest source vertex by a grid of cells a few steps wide (the tools may reorder and merge).
    let cell = 8.0 * step;
    let key = |p: &[f64; 3]| p.map(|x| (x / cell).floor() as i64);
    let mut grid: std::collections::HashMap<[i64; 3], Vec<[f64; 3]>> = Default::default();
    for p in &source {
        grid.entry(key(p)).or_default().push(*p);
    }
    for variant in ["gt-quantize", "gt-meshopt", "gt-draco", "gltfpack", "gltfpack-cc"] {
        let file = data.join(format!("compressed/spot-{variant}.glb"));
        let got = world_positions(&file, tmp.path(), variant);
        assert!(
            got.len() * 10 >= source.len() * 9,
            "{variant}: {} of {} vertices",
            got.len(),
            source.len()
        );
        let mut worst = 0.0f64;
        for q in &got {
            let k = key(q);
            let mut best = f64::INFINITY;
            for d in 0..27 {
                let c = [k[0] + d % 3 - 1, k[1] + d / 3 % 3 - 1, k[2] + d / 9 - 1];
                for p in grid.get(&c).into_iter().flatten() {
                    best = best.min((0..3).map(|i| (p[i] - q[i]).abs()).fold(0.0, f64::max));
                }
            }
            worst = worst.max(best);
        }
        assert!(
            worst <= step * 1.01,
            "{variant}: a vertex {worst:e} from the source, step {step:e}"
        );
    }
}

/// A small figure-1 scene (point light) as `dir/scene.glb`, exported by meshlight.
fn figure1_glb(dir: &Path) -> std::path::PathBuf {
    let store = dir.join("gen");
    meshlight::generate::write_scene(
        &meshlight::generate::Recipe::Figure1 {
            light: meshlight::generate::Figure1Light::Point,
            detail: 1,
        },
        &store,
        &meshlight::generate::GenOptions {
            overwrite: true,
            quiet: true,
        },
    )
    .unwrap();
    let glb = dir.join("scene.glb");
    let o = meshlight()
        .arg("export")
        .arg(&store)
        .arg(&glb)
        .arg("-q")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    glb
}

/// A GLB with its JSON chunk changed by `edit`.
fn edit_glb(bytes: &[u8], edit: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
    let json_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let mut doc: serde_json::Value = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
    edit(&mut doc);
    let mut json = serde_json::to_vec(&doc).unwrap();
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    let rest = &bytes[20 + json_len..];
    let mut out = Vec::new();
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&((12 + 8 + json.len() + rest.len()) as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    out.extend_from_slice(rest);
    out
}

/// Mean and saturated fraction of an 8-bit PNG's channels.
fn png_stats(path: &Path) -> (f64, f64) {
    let img = image::open(path).unwrap().to_rgb8();
    let px = img.as_raw();
    let mean = px.iter().map(|&c| c as f64).sum::<f64>() / px.len() as f64 / 255.0;
    let saturated = px.iter().filter(|&&c| c == 255).count() as f64 / px.len() as f64;
    (mean, saturated)
}

/// Issue 13: a Blender-made light (2000 W, exported as 108,703 cd) made `meshlight render` pure white.
/// With the automatic exposure (the default) the picture is the same whatever the light's units; a
/// fixed `--exposure 0` shows what it was.
#[test]
fn a_blender_strength_light_renders_neither_black_nor_white() {
    let tmp = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(figure1_glb(tmp.path())).unwrap();
    let mut means = Vec::new();
    for (name, candela) in [("blender", 108_703.0), ("dim", 0.05)] {
        let scene = tmp.path().join(format!("{name}.glb"));
        std::fs::write(
            &scene,
            edit_glb(&bytes, |d| {
                d["extensions"]["KHR_lights_punctual"]["lights"][0]["intensity"] = candela.into()
            }),
        )
        .unwrap();
        let st = tmp.path().join(format!("{name}.store"));
        run_ok!("import", &scene, &st, "-q");
        for exposure in ["auto", "0"] {
            let png = tmp.path().join(format!("{name}-{exposure}.png"));
            let o = meshlight()
                .arg("render")
                .arg(&st)
                .arg("-o")
                .arg(&png)
                .args([
                    "--width",
                    "80",
                    "--height",
                    "60",
                    "--spp",
                    "4",
                    "--exposure",
                    exposure,
                    "-q",
                ])
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            let (mean, saturated) = png_stats(&png);
            if exposure == "auto" {
                assert!(
                    (0.1..0.8).contains(&mean) && saturated < 0.3,
                    "{name}: mean {mean}, {saturated} saturated"
                );
                means.push(mean);
            } else if name == "blender" {
                assert!(
                    saturated > 0.5,
                    "at EV 0 the 108,703 cd light burns the picture out ({saturated})"
                );
            } else {
                assert!(mean < 0.05, "at EV 0 the 0.05 cd light is black ({mean})");
            }
        }
    }
    // The same picture whatever the light's scale (up to the 8-bit rounding of dark pixels).
    assert!((means[0] - means[1]).abs() < 0.01, "{means:?}");
}

/// Issue 13: OBJ export wrote roughness through an `Ns` mapping Blender reads differently (0.5 arrived as
/// 0.827), `usemtl (null)` for meshes without a material, and lost transmission. Now `Pr`/`Pm` (read by
/// Blender), Blender's `Ns`, `Tf`, and a default material of its own; all of it reads back.
#[test]
fn obj_materials_say_roughness_metallic_and_transmission_as_blender_reads_them() {
    let tmp = tempfile::tempdir().unwrap();
    let edited = edit_glb(&std::fs::read(figure1_glb(tmp.path())).unwrap(), |d| {
        d["materials"][0]["pbrMetallicRoughness"]["roughnessFactor"] = 0.5.into();
        d["materials"][0]["pbrMetallicRoughness"]["metallicFactor"] = 0.25.into();
        d["materials"][1]["extensions"] =
            serde_json::json!({"KHR_materials_transmission": {"transmissionFactor": 0.75}});
        d["extensionsUsed"]
            .as_array_mut()
            .unwrap()
            .push("KHR_materials_transmission".into());
        for p in d["meshes"][2]["primitives"].as_array_mut().unwrap() {
            p.as_object_mut().unwrap().remove("material");
        }
    });
    let scene = tmp.path().join("mat.glb");
    std::fs::write(&scene, edited).unwrap();
    let st = tmp.path().join("mat.store");
    run_ok!("import", &scene, &st, "-q");
    let obj = tmp.path().join("mat.obj");
    run_ok!("export", &st, &obj, "-q");
    let mtl = std::fs::read_to_string(tmp.path().join("mat.mtl")).unwrap();
    let text = std::fs::read_to_string(&obj).unwrap();
    assert!(
        !text.contains("(null)") && text.contains("usemtl meshlight_default"),
        "no '(null)' material"
    );
    let block = |name: &str| mtl.split("newmtl ").find(|b| b.starts_with(name)).unwrap().to_string();
    let first = block(d_name(&st, 0).as_str());
    for line in ["Pr 0.5", "Pm 0.25", "Ns 250.0"] {
        assert!(first.contains(line), "{line} in {first}");
    }
    assert!(block(d_name(&st, 1).as_str()).contains("Tf 0.75 0.75 0.75"));
    assert!(block("meshlight_default").contains("Kd 0.8 0.8 0.8"));
    // And back: the same material values, and the third mesh without a material.
    let back = tmp.path().join("back.store");
    run_ok!("import", &obj, &back, "-q");
    let s = meshlight::store::Store::open(&back).unwrap();
    let m = &s.scene().materials;
    assert_eq!((m[0].roughness, m[0].metallic), (0.5, 0.25));
    assert_eq!(m[1].transmission, 0.75);
    assert!(
        m.iter().all(|x| x.name.as_deref() != Some("meshlight_default")),
        "{m:?}"
    );
    let g = s.generation(Some(0)).unwrap();
    let caster = s.mesh_reader(&g.meshes[2]).unwrap();
    assert!(
        caster.meta().primitives.iter().all(|p| p.material.is_none()),
        "the caster has no material"
    );
}

/// The name of material `i` of the store at `dir`.
fn d_name(dir: &Path, i: usize) -> String {
    let s = meshlight::store::Store::open(dir).unwrap();
    s.scene().materials[i].name.clone().unwrap()
}

/// Issue 13: a PLY export lay on its side in Blender, whose PLY import takes +Z as up. `--up z` turns the
/// scene (x, y, z) -> (x, -z, y) for OBJ and PLY; glTF refuses it (it is +Y up by definition).
#[test]
fn ply_and_obj_can_be_written_z_up() {
    let tmp = tempfile::tempdir().unwrap();
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let st = tmp.path().join("spot.store");
    run_ok!("import", data.join("obj-spot.obj"), &st, "-q");
    for ext in ["ply", "obj"] {
        let mut got = Vec::new();
        for up in ["y", "z"] {
            let out = tmp.path().join(format!("spot-{up}.{ext}"));
            let o = meshlight()
                .arg("export")
                .arg(&st)
                .arg(&out)
                .args(["--up", up, "-q"])
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            let back = tmp.path().join(format!("back-{up}-{ext}.store"));
            run_ok!("import", &out, &back, "-q");
            let s = meshlight::store::Store::open(&back).unwrap();
            let g = s.generation(Some(0)).unwrap();
            got.push(s.mesh_reader(&g.meshes[0]).unwrap().positions().unwrap());
        }
        assert_eq!(got[0].len(), got[1].len());
        for (y, z) in got[0].iter().zip(&got[1]) {
            assert_eq!(*z, [y[0], -y[2], y[1]], "{ext}");
        }
    }
    let o = meshlight()
        .arg("export")
        .arg(&st)
        .arg(tmp.path().join("x.glb"))
        .args(["--up", "z"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
}

/// A GLB's JSON and binary chunk.
fn read_glb(path: &Path) -> (serde_json::Value, Vec<u8>) {
    let b = std::fs::read(path).unwrap();
    let u32_at = |at: usize| u32::from_le_bytes(b[at..at + 4].try_into().unwrap()) as usize;
    let jl = u32_at(12);
    let json = serde_json::from_slice(&b[20..20 + jl]).unwrap();
    let bl = u32_at(20 + jl);
    (json, b[28 + jl..28 + jl + bl].to_vec())
}

/// The elements of accessor `i` as raw bytes each (its stride honoured).
fn elements(doc: &serde_json::Value, bin: &[u8], i: &serde_json::Value) -> Vec<Vec<u8>> {
    let a = &doc["accessors"][i.as_u64().unwrap() as usize];
    let comp = match a["componentType"].as_u64().unwrap() {
        5120 | 5121 => 1,
        5122 | 5123 => 2,
        _ => 4,
    };
    let n = match a["type"].as_str().unwrap() {
        "SCALAR" => 1,
        "VEC2" => 2,
        "VEC3" => 3,
        "VEC4" => 4,
        "MAT4" => 16,
        t => panic!("type {t}"),
    };
    let v = &doc["bufferViews"][a["bufferView"].as_u64().unwrap() as usize];
    let size = comp * n;
    let stride = v["byteStride"].as_u64().map_or(size, |s| s as usize);
    let start = v["byteOffset"].as_u64().unwrap_or(0) as usize + a["byteOffset"].as_u64().unwrap_or(0) as usize;
    (0..a["count"].as_u64().unwrap() as usize)
        .map(|k| bin[start + k * stride..start + k * stride + size].to_vec())
        .collect()
}

/// The bytes of buffer view `v`.
fn view_bytes<'a>(doc: &serde_json::Value, bin: &'a [u8], v: &serde_json::Value) -> &'a [u8] {
    let v = &doc["bufferViews"][v.as_u64().unwrap() as usize];
    let o = v["byteOffset"].as_u64().unwrap_or(0) as usize;
    &bin[o..o + v["byteLength"].as_u64().unwrap() as usize]
}

/// Issue 13, item 1: a production-like scene (textures with a REPEAT sampler and a normal map under
/// KHR_texture_transform, vertex colours, a second UV set, tangents, a custom attribute, a morph target,
/// an unknown material extension, alpha-masked foliage, a flat-shaded box, a skinned and animated mesh,
/// extras everywhere) comes out of `meshlight run` with every image byte-identical, every material and
/// extension, every attribute equal at the kept vertices, skins and animations intact. Before store
/// version 2 the images, textures, attributes, skins and animations were dropped (with warnings for
/// some).
#[test]
fn a_production_scene_comes_out_of_a_reduction_with_everything_it_carries() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("production.glb");
    std::fs::write(&src, meshlight::generate::production::production_glb(1).unwrap()).unwrap();
    let out = dir.path().join("out.glb");
    let o = meshlight()
        .arg("run")
        .arg(&src)
        .arg(&out)
        .arg("--job")
        .arg(dir.path().join("job"))
        .args([
            "--reduction",
            "0.7",
            "--iterations",
            "2",
            "--width",
            "64",
            "--height",
            "48",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(!stderr.contains("ignored") && !stderr.contains("not kept"), "{stderr}");
    let (a, ab) = read_glb(&src);
    let (c, cb) = read_glb(&out);

    // Images byte for byte, with their media type; textures and samplers as they were.
    assert_eq!(a["images"].as_array().unwrap().len(), 3);
    for (x, y) in a["images"]
        .as_array()
        .unwrap()
        .iter()
        .zip(c["images"].as_array().unwrap())
    {
        assert_eq!(
            view_bytes(&a, &ab, &x["bufferView"]),
            view_bytes(&c, &cb, &y["bufferView"])
        );
        assert_eq!((&x["name"], &x["mimeType"]), (&y["name"], &y["mimeType"]));
    }
    assert_eq!(a["textures"], c["textures"]);
    for (x, y) in a["samplers"]
        .as_array()
        .unwrap()
        .iter()
        .zip(c["samplers"].as_array().unwrap())
    {
        for k in ["magFilter", "minFilter"] {
            assert_eq!(x[k], y[k]);
        }
        for k in ["wrapS", "wrapT"] {
            assert_eq!(x[k].as_u64().unwrap_or(10497), y[k].as_u64().unwrap_or(10497));
        }
    }
    // Materials: the ones with extras or an unknown extension verbatim, the others the same values.
    for i in [0, 1] {
        assert_eq!(a["materials"][i], c["materials"][i], "material {i}");
    }
    assert_eq!(c["materials"][2]["alphaMode"], "MASK");
    assert_eq!(
        c["materials"][2]["pbrMetallicRoughness"]["baseColorTexture"]["index"],
        2
    );
    let used: Vec<&str> = c["extensionsUsed"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e.as_str().unwrap())
        .collect();
    for e in [
        "KHR_materials_clearcoat",
        "KHR_texture_transform",
        "KHR_lights_punctual",
    ] {
        assert!(used.contains(&e), "{used:?}");
    }
    // Extras and the kept keys of every object.
    assert_eq!(a["asset"]["extras"], c["asset"]["extras"]);
    assert_eq!(a["asset"]["copyright"], c["asset"]["copyright"]);
    assert_eq!(a["scenes"][0]["extras"], c["scenes"][0]["extras"]);
    assert_eq!(a["scenes"][0]["name"], c["scenes"][0]["name"]);
    for (i, (x, y)) in a["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .zip(c["nodes"].as_array().unwrap())
        .enumerate()
    {
        for k in ["name", "extras", "skin", "weights", "children", "mesh", "camera"] {
            assert_eq!(x[k], y[k], "node {i} {k}");
        }
    }
    // Skins and animations with their data.
    assert_eq!(a["skins"][0]["joints"], c["skins"][0]["joints"]);
    assert_eq!(
        elements(&a, &ab, &a["skins"][0]["inverseBindMatrices"]),
        elements(&c, &cb, &c["skins"][0]["inverseBindMatrices"])
    );
    assert_eq!(a["animations"][0]["channels"], c["animations"][0]["channels"]);
    for (x, y) in a["animations"][0]["samplers"]
        .as_array()
        .unwrap()
        .iter()
        .zip(c["animations"][0]["samplers"].as_array().unwrap())
    {
        assert_eq!(x["interpolation"], y["interpolation"]);
        for k in ["input", "output"] {
            assert_eq!(
                elements(&a, &ab, &x[k]),
                elements(&c, &cb, &y[k]),
                "animation sampler {k}"
            );
        }
    }
    // Every attribute (and morph target) of every mesh, equal at the kept vertices: a kept vertex is
    // found in the source by its position, normal and first texture coordinates.
    let mut reduced = 0;
    for (m1, m2) in a["meshes"]
        .as_array()
        .unwrap()
        .iter()
        .zip(c["meshes"].as_array().unwrap())
    {
        let name = m1["name"].as_str().unwrap();
        assert_eq!(m1["extras"], m2["extras"], "{name}");
        assert_eq!(m1["weights"], m2["weights"], "{name}");
        let (p1, p2) = (&m1["primitives"][0], &m2["primitives"][0]);
        let names = |p: &serde_json::Value| p["attributes"].as_object().unwrap().keys().cloned().collect::<Vec<_>>();
        let flat = name == "crate" && !p2["attributes"].as_object().unwrap().contains_key("NORMAL");
        if !flat {
            assert_eq!(names(p1), names(p2), "{name}");
        }
        let key_names: Vec<&str> = ["POSITION", "NORMAL", "TEXCOORD_0"]
            .into_iter()
            .filter(|k| p2["attributes"].get(*k).is_some())
            .collect();
        let key = |doc, bin, p: &serde_json::Value| {
            let cols: Vec<Vec<Vec<u8>>> = key_names
                .iter()
                .map(|k| elements(doc, bin, &p["attributes"][*k]))
                .collect();
            (0..cols[0].len())
                .map(|v| cols.iter().map(|c| c[v].clone()).collect::<Vec<_>>())
                .collect::<Vec<_>>()
        };
        let source: std::collections::HashMap<Vec<Vec<u8>>, usize> =
            key(&a, &ab, p1).into_iter().enumerate().map(|(i, k)| (k, i)).collect();
        let kept: Vec<usize> = key(&c, &cb, p2).into_iter().map(|k| source[&k]).collect();
        if kept.len() < source.len() {
            reduced += 1;
        }
        let mut streams = vec![(p1["attributes"].clone(), p2["attributes"].clone())];
        let targets = |p: &serde_json::Value| p["targets"].as_array().cloned().unwrap_or_default();
        assert_eq!(targets(p1).len(), targets(p2).len(), "{name}");
        streams.extend(targets(p1).into_iter().zip(targets(p2)));
        for (s1, s2) in streams {
            for (attr, acc) in s1.as_object().unwrap() {
                if key_names.contains(&attr.as_str()) && s1 == p1["attributes"] {
                    continue;
                }
                let (x, y) = (elements(&a, &ab, acc), elements(&c, &cb, &s2[attr]));
                for (k, &v) in kept.iter().enumerate() {
                    assert_eq!(x[v], y[k], "{name} {attr} at kept vertex {k} (source {v})");
                }
            }
        }
    }
    assert!(reduced >= 2, "the reduction reduced {reduced} meshes");
    // The output is a scene meshlight reads again, with the same textures; a .gltf export carries the
    // images in its .bin, byte for byte.
    let back = dir.path().join("back");
    run_ok!("import", &out, &back);
    let s = meshlight::store::Store::open(&back).unwrap();
    assert_eq!(s.scene().images.len(), 3);
    assert!(s.scene().materials[0].base_color_texture.is_some());
    let o = meshlight()
        .args(["--json", "info", "--verify"])
        .arg(&back)
        .output()
        .unwrap();
    let info: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (
            info["images"].as_u64(),
            info["skins"].as_u64(),
            info["animations"].as_u64()
        ),
        (Some(3), Some(1), Some(1))
    );
    assert_eq!(info["verify_errors"].as_array().map(Vec::len), Some(0), "{info}");
    let gltf = dir.path().join("out.gltf");
    run_ok!("export", &back, &gltf);
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&gltf).unwrap()).unwrap();
    let bin = std::fs::read(dir.path().join("out.bin")).unwrap();
    for i in 0..3 {
        assert_eq!(
            view_bytes(&doc, &bin, &doc["images"][i]["bufferView"]),
            view_bytes(&a, &ab, &a["images"][i]["bufferView"]),
            "image {i} in the .gltf's .bin"
        );
    }
    assert_eq!(doc["materials"][1], a["materials"][1]);
}

/// Issue 13, item 1 for OBJ: textures come out beside the OBJ byte for byte, named by `map_Kd`,
/// `map_Bump -bm` and `map_d` (a cut-out), and read back; vertex colours as `v x y z r g b`. A file of the
/// user's where an image would go is not replaced.
#[test]
fn obj_export_writes_the_textures_and_vertex_colours_and_reads_them_back() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("production.glb");
    let glb = meshlight::generate::production::production_glb(1).unwrap();
    std::fs::write(&src, &glb).unwrap();
    let store = dir.path().join("store");
    run_ok!("import", &src, &store);
    let out = dir.path().join("out.obj");
    run_ok!("export", &store, &out);
    let (doc, bin) = read_glb(&src);
    for (i, name) in ["checker", "bumps", "leaf"].iter().enumerate() {
        let file = dir.path().join(format!("out_{i}_{name}.png"));
        assert_eq!(
            std::fs::read(&file).unwrap(),
            view_bytes(&doc, &bin, &doc["images"][i]["bufferView"]),
            "{name}"
        );
    }
    let mtl = std::fs::read_to_string(dir.path().join("out.mtl")).unwrap();
    for line in [
        "map_Kd -o 0.0 0.0 -s 1.0 1.0 out_0_checker.png",
        "map_Bump -bm 0.7 out_1_bumps.png",
        "map_d out_2_leaf.png",
    ] {
        assert!(mtl.contains(line), "{line}\n{mtl}");
    }
    let obj = std::fs::read_to_string(&out).unwrap();
    let coloured = obj
        .lines()
        .filter(|l| l.starts_with("v ") && l.split(' ').count() == 7)
        .count();
    assert!(coloured > 1000, "{coloured} coloured vertices");
    let back = dir.path().join("back");
    run_ok!("import", &out, &back);
    let s = meshlight::store::Store::open(&back).unwrap();
    assert_eq!((s.scene().images.len(), s.scene().textures.len()), (3, 3));
    let floor = s
        .scene()
        .materials
        .iter()
        .find(|m| m.name.as_deref() == Some("floor"))
        .unwrap();
    assert_eq!(floor.normal_texture.as_ref().map(|t| t.scale), Some(0.7));
    // A file that is not meshlight's where an image goes: refused, and left as it was.
    let other = dir.path().join("other");
    std::fs::create_dir(&other).unwrap();
    std::fs::write(other.join("out_1_bumps.png"), b"mine").unwrap();
    let o = meshlight()
        .arg("export")
        .arg(&store)
        .arg(other.join("out.obj"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("out_1_bumps.png"));
    assert_eq!(std::fs::read(other.join("out_1_bumps.png")).unwrap(), b"mine");
    assert!(!other.join("out.obj").exists());
}

/// The importance stage decodes the materials' images from the store at the level its resolution needs,
/// and reports what they took: a coarser level at a lower resolution, never more than the image (detail
/// 4 has 256 x 256 images, above the smallest level kept).
#[test]
fn the_tracer_reads_the_scenes_textures_at_the_level_its_resolution_needs() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("production.glb");
    std::fs::write(&src, meshlight::generate::production::production_glb(4).unwrap()).unwrap();
    let store = dir.path().join("store");
    for args in [
        vec!["import".as_ref(), src.as_os_str(), store.as_os_str()],
        vec![
            "predecimate".as_ref(),
            store.as_os_str(),
            "--reduction".as_ref(),
            "0.5".as_ref(),
        ],
    ] {
        let o = meshlight().arg("-q").args(args).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let gather = |w: &str, h: &str| -> serde_json::Value {
        let o = meshlight()
            .args(["--json", "importance"])
            .arg(&store)
            .args(["--generation", "1", "--iterations", "1", "--width", w, "--height", h])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert!(
            !r["warnings"].to_string().contains("image"),
            "every image decodes: {}",
            r["warnings"]
        );
        r["textures"].clone()
    };
    // The statue's COLOR_0 reaches the proxy through its sources (glTF multiplies it into the albedo).
    let st = meshlight::store::Store::open(&store).unwrap();
    let proxy = meshlight::trace::ProxyScene::load(&st, Some(1)).unwrap();
    let statue = proxy.meshes().iter().flatten().find(|m| m.name == "statue").unwrap();
    assert_eq!(statue.colors.len(), statue.positions.len());
    assert!(statue.colors.iter().flatten().all(|c| (0.0..=1.0).contains(c)));
    assert!(
        statue.colors.iter().any(|c| c != &statue.colors[0]),
        "the colours vary over the statue"
    );
    drop((proxy, st));
    let (small, large) = (gather("16", "12"), gather("800", "600"));
    for t in [&small, &large] {
        let images = t["images"].as_array().unwrap();
        assert_eq!(images.len(), 3, "{t}");
        let mut sum = 0;
        for i in images {
            let (full, kept) = (&i["full"], &i["kept"]);
            assert!(
                kept[0].as_u64() <= full[0].as_u64() && kept[1].as_u64() <= full[1].as_u64(),
                "{i}"
            );
            assert_eq!(
                i["bytes"].as_u64().unwrap(),
                kept[0].as_u64().unwrap() * kept[1].as_u64().unwrap() * 4
            );
            sum += i["bytes"].as_u64().unwrap();
        }
        assert_eq!(t["bytes"].as_u64(), Some(sum));
    }
    assert!(
        small["bytes"].as_u64() < large["bytes"].as_u64(),
        "a 16 x 12 gathering keeps coarser levels: {small} vs {large}"
    );
}

/// A small figure-1 scene imported into `dir/s`.
fn figure1_store(dir: &Path) -> std::path::PathBuf {
    let scene = figure1_glb(dir);
    let store = dir.join("s");
    let o = meshlight()
        .arg("-q")
        .arg("import")
        .arg(&scene)
        .arg(&store)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    store
}

/// Issue 13, item 3: `--quantize` writes KHR_mesh_quantization (16-bit positions dequantized by a child
/// node, 8-bit normals), required by the file, smaller, and every vertex comes back (through meshlight's
/// own importer) within half a step of the float export of the same generation; OBJ output refuses it.
#[test]
fn quantize_writes_integer_attributes_that_come_back_within_half_a_step() {
    let tmp = tempfile::tempdir().unwrap();
    let store = figure1_store(tmp.path());
    let (f, q) = (tmp.path().join("f.glb"), tmp.path().join("q.glb"));
    for (out, extra) in [(&f, None), (&q, Some("--quantize"))] {
        let o = meshlight()
            .arg("-q")
            .arg("export")
            .arg(&store)
            .arg(out)
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let (doc, _) = read_glb(&q);
    assert_eq!(doc["extensionsRequired"], serde_json::json!(["KHR_mesh_quantization"]));
    for m in doc["meshes"].as_array().unwrap() {
        let a = &m["primitives"][0]["attributes"];
        assert_eq!(
            doc["accessors"][a["POSITION"].as_u64().unwrap() as usize]["componentType"],
            5123
        );
        if let Some(n) = a["NORMAL"].as_u64() {
            let acc = &doc["accessors"][n as usize];
            assert_eq!(
                (&acc["componentType"], &acc["normalized"]),
                (&5120.into(), &true.into())
            );
        }
    }
    assert!(std::fs::metadata(&q).unwrap().len() < std::fs::metadata(&f).unwrap().len() * 7 / 10);
    let (pf, pq) = (
        world_positions(&f, tmp.path(), "f"),
        world_positions(&q, tmp.path(), "q"),
    );
    assert_eq!(pf.len(), pq.len());
    let extent = pf.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
    let (mut worst, mut moved) = (0.0f64, 0);
    for (a, b) in pf.iter().zip(&pq) {
        let d = (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max);
        worst = worst.max(d);
        moved += usize::from(d > 0.0);
    }
    // Half a step of a grid of 65535 over the largest mesh, with the OBJ's printed digits.
    assert!(worst <= 2.0 * extent / 65535.0 * 0.5 + 1e-6, "{worst:e} of {extent}");
    assert!(
        moved > pf.len() / 2,
        "the positions were quantized: {moved} of {} moved",
        pf.len()
    );
    let o = meshlight()
        .arg("export")
        .arg(&store)
        .arg(tmp.path().join("x.obj"))
        .arg("--quantize")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
}

/// Issue 13, item 3: `--compress meshopt` writes EXT_meshopt_compression (required, with a fallback buffer
/// that holds no data); meshlight's importer reads back exactly the positions and the triangles (each
/// with its winding, which the index codec may rotate) of the plain export, and with `--quantize` too
/// the file shrinks further.
#[test]
fn compress_meshopt_writes_streams_that_decode_to_the_plain_export() {
    let tmp = tempfile::tempdir().unwrap();
    let store = figure1_store(tmp.path());
    let files = [
        ("plain", vec![]),
        ("m", vec!["--compress", "meshopt"]),
        ("qm", vec!["--compress", "meshopt", "--quantize"]),
    ];
    let mut sizes = Vec::new();
    for (name, args) in &files {
        let out = tmp.path().join(format!("{name}.glb"));
        let o = meshlight()
            .arg("-q")
            .arg("export")
            .arg(&store)
            .arg(&out)
            .args(args)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        sizes.push(std::fs::metadata(&out).unwrap().len());
    }
    let (doc, _) = read_glb(&tmp.path().join("m.glb"));
    assert_eq!(
        doc["extensionsRequired"],
        serde_json::json!(["EXT_meshopt_compression"])
    );
    assert_eq!(
        doc["buffers"][1]["extensions"]["EXT_meshopt_compression"]["fallback"],
        true
    );
    assert!(doc["buffers"][1].get("uri").is_none());
    assert!(sizes[1] < sizes[0] * 8 / 10 && sizes[2] < sizes[1], "{sizes:?}");
    let obj = |name: &str| {
        let st = tmp.path().join(format!("{name}.store"));
        let out = tmp.path().join(format!("{name}.obj"));
        for args in [
            vec!["import".into(), tmp.path().join(format!("{name}.glb")), st.clone()],
            vec!["export".into(), st, out.clone()],
        ] {
            let o = meshlight().arg("-q").args(&args).output().unwrap();
            assert!(o.status.success(), "{name}: {}", String::from_utf8_lossy(&o.stderr));
        }
        let text = std::fs::read_to_string(out).unwrap();
        let v: Vec<String> = text
            .lines()
            .filter(|l| l.starts_with("v "))
            .map(str::to_string)
            .collect();
        let f: Vec<Vec<u64>> = text
            .lines()
            .filter_map(|l| l.strip_prefix("f "))
            .map(|l| {
                let t: Vec<u64> = l
                    .split_whitespace()
                    .map(|c| c.split('/').next().unwrap().parse().unwrap())
                    .collect();
                let i = (0..t.len()).min_by_key(|&i| t[i]).unwrap();
                [&t[i..], &t[..i]].concat()
            })
            .collect();
        (v, f)
    };
    let (plain, m, qm) = (obj("plain"), obj("m"), obj("qm"));
    assert_eq!(plain.0, m.0, "meshopt is lossless");
    assert_eq!(plain.1, m.1);
    assert_eq!(plain.1, qm.1);
    assert_eq!(plain.0.len(), qm.0.len());
}
