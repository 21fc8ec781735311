//! Issue 11, the tracer: a mesh the tracer cannot take (coordinates of 1e20 or 1e25, all vertices on one
//! point) is skipped and listed, with exit 1, and never panics nor ends the whole job; coincident triangles
//! are traced.

use std::path::Path;
use std::process::Output;

use meshlight::scene::{Light, LightKind, Mesh, Node, Scene, Transform};
use meshlight::store::Store;

use crate::cli::meshlight;

/// An `n x n` grid of `n^2` vertices (bumpy, so that it is not flat), scaled by `scale`, moved by `offset`.
fn grid(n: u32, scale: f32, offset: f32) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let mut p = Vec::new();
    for i in 0..n {
        for j in 0..n {
            let (x, y) = (i as f32 / (n - 1) as f32 - 0.5, j as f32 / (n - 1) as f32 - 0.5);
            let z = ((i * 7 + j * 3) % 5) as f32 * 0.01;
            p.push([x * scale + offset, y * scale, z * scale]);
        }
    }
    let mut t = Vec::new();
    for i in 0..n - 1 {
        for j in 0..n - 1 {
            let a = i * n + j;
            t.push([a, a + n, a + n + 1]);
            t.push([a, a + n + 1, a + 1]);
        }
    }
    (p, t)
}

/// An OBJ of one good mesh and one mesh at coordinates of `far` (both of 144 vertices, so both are
/// reduced and both get importance gathered).
fn scene_obj(path: &Path, far: f32) {
    let mut s = String::new();
    let mut base = 1;
    for (name, scale, offset) in [("good", 2.0, 0.0), ("bad", far, far)] {
        let (p, t) = grid(12, scale, offset);
        s += &format!("o {name}\n");
        for v in &p {
            s += &format!("v {:e} {:e} {:e}\n", v[0], v[1], v[2]);
        }
        for f in &t {
            s += &format!("f {} {} {}\n", f[0] + base, f[1] + base, f[2] + base);
        }
        base += p.len() as u32;
    }
    std::fs::write(path, s).unwrap();
}

fn text(out: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

const FAST: [&str; 8] = ["--iterations", "2", "--width", "16", "--height", "12", "--seed", "3"];

#[test]
fn run_skips_a_mesh_of_huge_coordinates_lists_it_and_writes_the_output() {
    // 1e25 made `run` panic in the BVH builder (exit 101, no output); 1e20 ended the job with "its BVH is
    // too deep to traverse" (exit 2, no output).
    for far in [1e25f32, 1e20] {
        let dir = tempfile::tempdir().unwrap();
        let scene = dir.path().join("scene.obj");
        scene_obj(&scene, far);
        let out_obj = dir.path().join("out.obj");
        let out = meshlight()
            .args(["run", "-q", "--json", "--reduction", "0.5"])
            .args(FAST)
            .arg(&scene)
            .arg(&out_obj)
            .output()
            .unwrap();
        let (stdout, stderr) = text(&out);
        assert_eq!(out.status.code(), Some(1), "{far}: {stderr}");
        assert!(
            stderr.contains("mesh 'bad' not traced") && stderr.contains("lies beyond"),
            "{stderr}"
        );
        let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        let skipped = &report["importance"][0]["skipped"];
        assert_eq!(skipped.as_array().map(Vec::len), Some(1), "{report}");
        assert_eq!(skipped[0]["name"], "bad");
        assert_eq!(skipped[0]["whole"], true);
        assert!(skipped[0]["reason"].as_str().unwrap().contains("f32 arithmetic"));
        // The output is written: the good mesh reduced, the bad one kept as it is (it has no importance).
        let written = std::fs::read_to_string(&out_obj).unwrap();
        assert!(written.contains("o good") && written.contains("o bad"), "{written}");
        let mesh = |name: &str| {
            report["reduce"]["meshes"]
                .as_array()
                .unwrap()
                .iter()
                .find(|m| m["name"] == name)
                .unwrap()
                .clone()
        };
        let (good, bad) = (mesh("good"), mesh("bad"));
        // (The target is the reduction of all reducible vertices, so the good mesh may keep all of its.)
        assert!(good["vertices_after"].as_u64().unwrap() > 0, "{good}");
        assert_eq!(bad["vertices_after"], 144, "{bad}");
        assert!(bad["stop"].as_str().unwrap().starts_with("not traced"), "{bad}");
    }
}

#[test]
fn run_on_a_scene_the_tracer_can_take_none_of_keeps_every_mesh_and_exits_1() {
    // Every mesh skipped by the tracer made the job fail ("generation 1 has no importance", exit 2, no
    // output) on the first pass and again on a rerun.
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("far.obj");
    let obj = "v 0 0 0\nv 1e25 0 0\nv 0 1e25 0\nv 1e25 1e25 0\nf 1 2 3\nf 2 4 3\n";
    std::fs::write(&scene, obj).unwrap();
    let out_obj = dir.path().join("out.obj");
    let out = meshlight()
        .args(["run", "-q", "--passes", "1"])
        .args(FAST)
        .arg(&scene)
        .arg(&out_obj)
        .output()
        .unwrap();
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("mesh 'far' not traced"), "{stderr}");
    let written = std::fs::read_to_string(&out_obj).unwrap();
    let body: Vec<&str> = written.lines().filter(|l| l.starts_with(['v', 'f'])).collect();
    assert_eq!(
        body,
        [
            "v 0.0 0.0 0.0",
            "v 1e25 0.0 0.0",
            "v 0.0 1e25 0.0",
            "v 1e25 1e25 0.0",
            "f 1 2 3",
            "f 2 4 3"
        ],
        "{written}"
    );
}

/// A store of four meshes (each instanced once, with a point light): a good grid, one of coordinates
/// 1e25, one whose vertices are all one point, and 2000 copies of one triangle; written directly, as an
/// importer that does not drop degenerate triangles or huge coordinates would.
fn mixed_store(dir: &Path) {
    let names = ["good", "far", "point", "coincident"];
    let mut nodes: Vec<Node> = (0..4)
        .map(|m| Node {
            mesh: Some(m),
            ..Default::default()
        })
        .collect();
    nodes.push(Node {
        light: Some(0),
        transform: Transform::Trs {
            translation: [0.0, 0.0, 3.0],
            rotation: [0.0, 0.0, 0.0, 1.0],
            scale: [1.0; 3],
        },
        ..Default::default()
    });
    let scene = Scene {
        meshes: names.iter().map(|n| Mesh { name: n.to_string() }).collect(),
        roots: (0..nodes.len() as u32).collect(),
        nodes,
        lights: vec![Light {
            name: None,
            color: [1.0; 3],
            intensity: 20.0,
            range: None,
            kind: LightKind::Point,
        }],
        ..Default::default()
    };
    let (good, tris) = grid(12, 2.0, 0.0);
    let far = grid(12, 1e25, 1e25).0;
    let point = vec![[0.5, 0.25, 0.125]; good.len()];
    let coincident = vec![[0.0, 0.0, 0.5], [0.5, 0.0, 0.5], [0.0, 0.5, 0.5]];
    let geometry = [
        (good, tris.clone()),
        (far, tris.clone()),
        (point, tris),
        (coincident, vec![[0, 1, 2]; 2000]),
    ];
    let mut s = Store::create(dir, scene, false).unwrap();
    let mut g = s.begin_generation("import", None, "{}").unwrap();
    for (i, (p, t)) in geometry.iter().enumerate() {
        let mut w = g.mesh_writer(i as u32, names[i]).unwrap();
        w.push_positions(p).unwrap();
        w.push_triangles(t).unwrap();
        g.add_geometry(i as u32, w).unwrap();
    }
    s.commit(g).unwrap();
}

#[test]
fn render_and_importance_skip_meshes_they_cannot_trace_and_exit_1() {
    // On such a store `render` and `importance` panicked (1e25) or failed as a whole ("BVH is too deep")
    // before. Now the two bad meshes are listed, the coincident triangles are traced, the picture and
    // the importance of the others are written.
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    mixed_store(&store);
    let png = dir.path().join("r.png");
    let out = meshlight()
        .args([
            "render", "-q", "--json", "--spp", "1", "--width", "16", "--height", "12",
        ])
        .arg(&store)
        .arg("-o")
        .arg(&png)
        .output()
        .unwrap();
    let (stdout, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let names: Vec<&str> = report["skipped"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["far", "point"], "{report}");
    assert!(
        stderr.contains("mesh 'far' not traced") && stderr.contains("mesh 'point' not traced"),
        "{stderr}"
    );
    assert!(stderr.contains("none of its 242 triangles can be traced"), "{stderr}");

    let out = meshlight()
        .args(["importance", "--json", "-q"])
        .args(FAST)
        .arg(&store)
        .output()
        .unwrap();
    let (stdout, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let skipped: Vec<u64> = report["skipped"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["mesh"].as_u64().unwrap())
        .collect();
    assert_eq!(skipped, [1, 2], "{report}");
    let files: Vec<u64> = report["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f[0].as_u64().unwrap())
        .collect();
    assert_eq!(files, [0, 3], "{report}");
    let s = Store::open(&store).unwrap();
    let g = s.generation(None).unwrap();
    let with: Vec<bool> = g.meshes.iter().map(|m| m.importance.is_some()).collect();
    assert_eq!(with, [true, false, false, true]);
}
