//! Issue 11, the importers: never read outside the scene's folder, never open what is not a regular file,
//! refuse scene graphs that are not trees or overflow, drop zero-area triangles, count the scene graph
//! against `--memory-limit`, and keep scratch files out of the working directory.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use base64::Engine as _;
use serde_json::{json, Value};

use crate::cli::meshlight;

/// Run `cmd`, killing it (and failing) if it takes longer than a minute: a test must not hang on a FIFO.
fn run(cmd: &mut Command) -> Output {
    let mut child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(60) {
            child.kill().unwrap();
            let out = child.wait_with_output().unwrap();
            panic!("{cmd:?} hangs; stderr: {}", String::from_utf8_lossy(&out.stderr));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    child.wait_with_output().unwrap()
}

/// `meshlight [--json] import SCENE STORE EXTRA...`: exit code, stdout, stderr.
fn import(scene: &Path, store: &Path, extra: &[&str]) -> (i32, String, String) {
    let out = run(meshlight().arg("import").arg(scene).arg(store).args(extra));
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The import report (`--json import`), after checking the exit code.
fn import_json(scene: &Path, store: &Path, code: i32) -> Value {
    let out = run(meshlight().arg("--json").arg("import").arg(scene).arg(store));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(code),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

fn mkfifo(p: &Path) {
    assert!(Command::new("mkfifo").arg(p).status().unwrap().success());
}

fn symlink(target: &Path, link: &Path) {
    std::os::unix::fs::symlink(target, link).unwrap();
}

fn f32_bytes(ps: &[[f32; 3]]) -> Vec<u8> {
    ps.iter().flatten().flat_map(|c| c.to_le_bytes()).collect()
}

const TRIANGLE: [[f32; 3]; 3] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];

/// A glTF document whose meshes are non-indexed triangle lists (`meshes[i]` = (name, positions)), with
/// `nodes` and `scenes` as given, and one buffer: at `uri`, or embedded when `uri` is `None`. Returns the
/// JSON and the buffer's bytes.
fn gltf(meshes: &[(&str, &[[f32; 3]])], nodes: Value, scenes: Option<Value>, uri: Option<&str>) -> (String, Vec<u8>) {
    let mut bin = Vec::new();
    let (mut views, mut accessors, mut ms) = (Vec::new(), Vec::new(), Vec::new());
    for (i, (name, ps)) in meshes.iter().enumerate() {
        let b = f32_bytes(ps);
        views.push(json!({"buffer": 0, "byteOffset": bin.len(), "byteLength": b.len()}));
        accessors.push(json!({"bufferView": i, "componentType": 5126, "count": ps.len(), "type": "VEC3"}));
        ms.push(json!({"name": name, "primitives": [{"attributes": {"POSITION": i}}]}));
        bin.extend(b);
    }
    let uri = match uri {
        Some(u) => u.to_string(),
        None => format!(
            "data:application/octet-stream;base64,{}",
            base64::engine::general_purpose::STANDARD.encode(&bin)
        ),
    };
    let mut doc = json!({
        "asset": {"version": "2.0"},
        "buffers": [{"uri": uri, "byteLength": bin.len()}],
        "bufferViews": views,
        "accessors": accessors,
        "meshes": ms,
        "nodes": nodes,
    });
    if let Some(s) = scenes {
        doc["scenes"] = s;
        doc["scene"] = json!(0);
    }
    (doc.to_string(), bin)
}

/// One triangle, one node, the buffer at `uri`.
fn one_triangle(uri: &str) -> String {
    let nodes = json!([{"mesh": 0}]);
    gltf(&[("tri", &TRIANGLE)], nodes, Some(json!([{"nodes": [0]}])), Some(uri)).0
}

fn write(dir: &Path, name: &str, data: impl AsRef<[u8]>) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, data).unwrap();
    p
}

// --- Never read outside the scene ---------------------------------------------------------------

#[test]
fn import_refuses_buffer_uris_that_leave_the_scene_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().canonicalize().unwrap();
    let scene = root.join("scene");
    std::fs::create_dir_all(scene.join("sub")).unwrap();
    let secret = write(&root, "secret.bin", f32_bytes(&TRIANGLE));
    symlink(&secret, &scene.join("link.bin"));
    symlink(&root, &scene.join("up"));
    let abs = secret.to_str().unwrap().to_string();
    let uris = [
        "../secret.bin".to_string(),
        "%2e%2e/secret.bin".into(),
        "..%2Fsecret.bin".into(),
        "%2E%2E%2Fsecret.bin".into(),
        "sub/../../secret.bin".into(),
        abs.clone(),
        abs.replace('/', "%2F"),
        format!("file://{abs}"),
        "link.bin".into(),
        "up/secret.bin".into(),
        "../../../../../../../../etc/passwd".into(),
        "/etc/passwd".into(),
    ];
    for (i, uri) in uris.iter().enumerate() {
        let src = write(&scene, &format!("t{i}.gltf"), one_triangle(uri));
        let store = root.join(format!("st{i}"));
        let (code, out, err) = import(&src, &store, &[]);
        assert_eq!(code, 2, "{uri}: {out}{err}");
        assert!(err.contains(&format!("t{i}.gltf")) && err.contains(uri), "{uri}: {err}");
        assert!(!store.exists(), "{uri}");
    }
    // Inside the folder is fine, also through a subfolder; outside only when asked for.
    std::fs::copy(&secret, scene.join("sub/in side.bin")).unwrap();
    let src = write(&scene, "inside.gltf", one_triangle("sub/in%20side.bin"));
    let (code, out, err) = import(&src, &root.join("inside"), &[]);
    assert_eq!(code, 0, "{out}{err}");
    let src = write(&scene, "out.gltf", one_triangle("../secret.bin"));
    let (code, out, err) = import(&src, &root.join("out"), &["--allow-outside-paths"]);
    assert_eq!(code, 0, "{out}{err}");
    // `run` imports the same way, and opts in the same way.
    for (extra, code) in [(None, 2), (Some("--allow-outside-paths"), 0)] {
        let o = run(meshlight()
            .arg("run")
            .arg(&src)
            .arg(root.join("run.glb"))
            .args(["--iterations", "1", "--width", "16", "--height", "12", "--quiet"])
            .args(extra));
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(code), "{extra:?}: {err}");
        if code == 2 {
            assert!(err.contains("../secret.bin") && err.contains("outside"), "{err}");
            assert!(!root.join("run.glb").exists());
        }
    }
}

#[test]
fn obj_material_libraries_outside_the_scene_folder_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().canonicalize().unwrap();
    let scene = root.join("scene");
    std::fs::create_dir_all(&scene).unwrap();
    let evil = write(&root, "evil.mtl", "newmtl stolen\nKd 1 0 0\n");
    symlink(&evil, &scene.join("link.mtl"));
    let body = "v 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl stolen\nf 1 2 3\n";
    for (i, lib) in ["../evil.mtl", evil.to_str().unwrap(), "link.mtl"].iter().enumerate() {
        let src = write(&scene, &format!("t{i}.obj"), format!("mtllib {lib}\n{body}"));
        let (code, out, err) = import(&src, &root.join(format!("st{i}")), &[]);
        assert_eq!(code, 2, "{lib}: {out}{err}");
        assert!(
            err.contains(&format!("t{i}.obj:1")) && err.contains(lib) && err.contains("outside"),
            "{err}"
        );
    }
    let src = write(&scene, "ok.obj", format!("mtllib ../evil.mtl\n{body}"));
    let r = {
        let out = run(meshlight()
            .args(["--json", "import", "--allow-outside-paths"])
            .arg(&src)
            .arg(root.join("ok")));
        assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice::<Value>(&out.stdout).unwrap()
    };
    assert_eq!(r["warnings"], json!([]), "{r}");
}

#[test]
fn import_refuses_buffers_that_are_fifos_devices_or_folders() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = tmp.path().join("scene");
    std::fs::create_dir_all(scene.join("folder.bin")).unwrap();
    mkfifo(&scene.join("fifo.bin"));
    for (i, (uri, what, extra)) in [
        ("fifo.bin", "a FIFO", &[][..]),
        ("folder.bin", "a folder", &[][..]),
        ("/dev/zero", "a device", &["--allow-outside-paths"][..]),
    ]
    .into_iter()
    .enumerate()
    {
        let src = write(&scene, &format!("t{i}.gltf"), one_triangle(uri));
        let (code, out, err) = import(&src, &tmp.path().join(format!("st{i}")), extra);
        assert_eq!(code, 2, "{uri}: {out}{err}");
        assert!(
            err.contains("is not a regular file") && err.contains(what),
            "{uri}: {err}"
        );
    }
    // A material library that is a FIFO is refused the same way.
    mkfifo(&scene.join("m.mtl"));
    let src = write(&scene, "m.obj", "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n");
    let (code, out, err) = import(&src, &tmp.path().join("st-m"), &[]);
    assert_eq!(code, 2, "{out}{err}");
    assert!(err.contains("m.mtl") && err.contains("is not a regular file"), "{err}");
}

#[test]
fn import_refuses_a_scene_file_that_is_not_a_regular_file() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    for name in ["fifo.obj", "fifo.ply", "fifo.gltf", "fifo.glb"] {
        mkfifo(&d.join(name));
    }
    std::fs::create_dir(d.join("folder.glb")).unwrap();
    symlink(Path::new("/dev/zero"), &d.join("zero.ply"));
    for name in [
        "fifo.obj",
        "fifo.ply",
        "fifo.gltf",
        "fifo.glb",
        "folder.glb",
        "zero.ply",
    ] {
        let (code, out, err) = import(&d.join(name), &d.join(format!("st-{name}")), &[]);
        assert_eq!(code, 2, "{name}: {out}{err}");
        assert!(
            err.contains(name) && err.contains("is not a regular file"),
            "{name}: {err}"
        );
    }
}

// --- Scene graphs ---------------------------------------------------------------------------------

#[test]
fn gltf_node_cycles_self_children_and_shared_children_are_import_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let cases: Vec<(Value, Option<Value>, Vec<&str>)> = vec![
        (
            json!([{"name": "me", "mesh": 0, "children": [0]}]),
            Some(json!([{"nodes": [0]}])),
            vec!["node 0 'me' is its own child"],
        ),
        (
            json!([{"name": "a", "mesh": 0, "children": [1]}, {"name": "b", "children": [0]}]),
            Some(json!([{"nodes": [0]}])),
            vec!["cycle", "node 0 'a'", "node 1 'b'"],
        ),
        // Without a scene the roots are the nodes nobody lists as a child: here none.
        (
            json!([{"mesh": 0, "children": [1]}, {"children": [2]}, {"children": [0]}]),
            None,
            vec!["cycle", "node 0", "node 1", "node 2"],
        ),
        // A cycle that no root reaches is an error too.
        (
            json!([{"mesh": 0}, {"children": [2]}, {"children": [3]}, {"children": [1]}]),
            Some(json!([{"nodes": [0]}])),
            vec!["cycle", "node 1", "node 3"],
        ),
        (
            json!([{"children": [2]}, {"children": [2]}, {"name": "shared", "mesh": 0}]),
            Some(json!([{"nodes": [0, 1]}])),
            vec!["node 2 'shared' is a child of both node 0 and node 1"],
        ),
        (
            json!([{"children": [1]}, {"mesh": 0}]),
            Some(json!([{"nodes": [0, 1]}])),
            vec!["root node 1 is a child of node 0"],
        ),
        (
            json!([{"mesh": 0, "children": [1, 1]}, {}]),
            Some(json!([{"nodes": [0]}])),
            vec!["node 0 lists node 1 twice"],
        ),
    ];
    for (i, (nodes, scenes, expect)) in cases.into_iter().enumerate() {
        let (doc, _) = gltf(&[("tri", &TRIANGLE)], nodes, scenes, None);
        let src = write(tmp.path(), &format!("g{i}.gltf"), doc);
        let store = tmp.path().join(format!("st{i}"));
        let (code, out, err) = import(&src, &store, &[]);
        assert_eq!(code, 2, "case {i}: {out}{err}");
        assert!(err.contains(&format!("g{i}.gltf")), "case {i}: {err}");
        for e in expect {
            assert!(err.contains(e), "case {i}: expected '{e}' in: {err}");
        }
        assert!(!store.exists());
    }
}

// --- Degenerate triangles -------------------------------------------------------------------------

/// A good triangle, then three of zero area in f32: collinear, one point three times, and one so small
/// that the cross product of its edges underflows.
const MIXED: [[f32; 3]; 12] = [
    [0.0, 0.0, 0.0],
    [1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0],
    [1.0, 1.0, 1.0],
    [2.0, 2.0, 2.0],
    [5.0, 5.0, 5.0],
    [5.0, 5.0, 5.0],
    [5.0, 5.0, 5.0],
    [0.0, 0.0, 0.0],
    [1e-30, 0.0, 0.0],
    [0.0, 1e-30, 0.0],
];

/// Every vertex the same point.
const FLAT: [[f32; 3]; 6] = [[3.0, 3.0, 3.0]; 6];

fn obj_of(meshes: &[(&str, &[[f32; 3]])]) -> String {
    let mut s = String::new();
    let mut base = 1;
    for (name, ps) in meshes {
        s += &format!("o {name}\n");
        for p in *ps {
            s += &format!("v {:e} {:e} {:e}\n", p[0], p[1], p[2]);
        }
        for t in 0..ps.len() / 3 {
            let v = base + 3 * t;
            s += &format!("f {} {} {}\n", v, v + 1, v + 2);
        }
        base += ps.len();
    }
    s
}

fn failed(r: &Value) -> Vec<String> {
    r["failed_meshes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| format!("{}: {}", f[0].as_str().unwrap(), f[1].as_str().unwrap()))
        .collect()
}

#[test]
fn zero_area_triangles_are_dropped_and_a_mesh_left_without_triangles_is_skipped() {
    let tmp = tempfile::tempdir().unwrap();
    let meshes: [(&str, &[[f32; 3]]); 2] = [("good", &MIXED), ("flat", &FLAT)];
    let nodes = json!([{"mesh": 0}, {"mesh": 1}]);
    let (doc, _) = gltf(&meshes, nodes, Some(json!([{"nodes": [0, 1]}])), None);
    let srcs = [
        write(tmp.path(), "t.gltf", doc),
        write(tmp.path(), "t.obj", obj_of(&meshes)),
    ];
    for src in &srcs {
        let name = src.file_name().unwrap().to_string_lossy();
        let r = import_json(src, &tmp.path().join(format!("st-{name}")), 1);
        assert_eq!(
            (r["meshes"].as_u64(), r["triangles"].as_u64()),
            (Some(1), Some(1)),
            "{r}"
        );
        assert_eq!(r["degenerate_triangles"].as_u64(), Some(3 + 2), "{r}");
        let f = failed(&r);
        assert!(
            f.len() == 1 && f[0].starts_with("flat: ") && f[0].contains("degenerate"),
            "{f:?}"
        );
    }
}

/// A PLY of `ps` (one triangle per three vertices), ASCII or binary little-endian, with the faces before
/// the vertices if `faces_first`, and a list property in every vertex record if `vertex_list`.
fn ply(ps: &[[f32; 3]], binary: bool, faces_first: bool, vertex_list: bool) -> Vec<u8> {
    let nf = ps.len() / 3;
    let vertex_el = format!(
        "element vertex {}\nproperty float x\nproperty float y\nproperty float z\n{}",
        ps.len(),
        if vertex_list {
            "property list uchar int extra\n"
        } else {
            ""
        }
    );
    let face_el = format!("element face {nf}\nproperty list uchar int vertex_indices\n");
    let (a, b) = if faces_first {
        (&face_el, &vertex_el)
    } else {
        (&vertex_el, &face_el)
    };
    let format = if binary { "binary_little_endian" } else { "ascii" };
    let mut out = format!("ply\nformat {format} 1.0\n{a}{b}end_header\n").into_bytes();
    let mut vertices = Vec::new();
    for p in ps {
        if binary {
            vertices.extend(f32_bytes(&[*p]));
            if vertex_list {
                vertices.extend([1u8, 7, 0, 0, 0]);
            }
        } else {
            let extra = if vertex_list { " 1 7" } else { "" };
            vertices.extend(format!("{:e} {:e} {:e}{extra}\n", p[0], p[1], p[2]).into_bytes());
        }
    }
    let mut faces = Vec::new();
    for t in 0..nf as u32 {
        let v = 3 * t;
        if binary {
            faces.push(3u8);
            for k in 0..3 {
                faces.extend((v + k).to_le_bytes());
            }
        } else {
            faces.extend(format!("3 {} {} {}\n", v, v + 1, v + 2).into_bytes());
        }
    }
    if faces_first {
        out.extend(faces);
        out.extend(vertices);
    } else {
        out.extend(vertices);
        out.extend(faces);
    }
    out
}

#[test]
fn ply_zero_area_triangles_are_dropped_in_every_layout() {
    let tmp = tempfile::tempdir().unwrap();
    for binary in [false, true] {
        for faces_first in [false, true] {
            for vertex_list in [false, true] {
                let name = format!("m-{binary}-{faces_first}-{vertex_list}.ply");
                let src = write(tmp.path(), &name, ply(&MIXED, binary, faces_first, vertex_list));
                let store = tmp.path().join(format!("st-{name}"));
                let r = import_json(&src, &store, 0);
                assert_eq!(r["triangles"].as_u64(), Some(1), "{name}: {r}");
                assert_eq!(r["degenerate_triangles"].as_u64(), Some(3), "{name}: {r}");
                // The importer's scratch files are gone with the import.
                let left: Vec<_> = names_in(tmp.path())
                    .into_iter()
                    .filter(|n| n.contains("scratch"))
                    .collect();
                assert!(left.is_empty(), "{name}: {left:?}");
            }
        }
    }
}

// --- Coordinates that overflow --------------------------------------------------------------------

#[test]
fn coordinates_that_overflow_when_transformed_are_refused_not_exported_as_inf() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    // Nested scales whose product overflows f32: the node is named, nothing is imported.
    let nodes = json!([{"name": "outer", "scale": [1e30, 1e30, 1e30], "children": [1]},
                       {"name": "inner", "scale": [1e30, 1e30, 1e30], "mesh": 0}]);
    let (doc, _) = gltf(&[("tri", &TRIANGLE)], nodes, Some(json!([{"nodes": [0]}])), None);
    let (code, out, err) = import(&write(d, "nested.gltf", doc), &d.join("st-nested"), &[]);
    assert_eq!(code, 2, "{out}{err}");
    assert!(
        err.contains("nested.gltf") && err.contains("node 1 'inner'") && err.contains("not finite"),
        "{err}"
    );
    // A translation beyond f32 in the JSON is refused where it is read (JSON numbers are parsed exactly,
    // so one past f32's range is out of range, not infinity).
    let nodes = json!([{"name": "far", "translation": [1e39, 0, 0], "mesh": 0}]);
    let (doc, _) = gltf(&[("tri", &TRIANGLE)], nodes, Some(json!([{"nodes": [0]}])), None);
    let (code, out, err) = import(&write(d, "inf.gltf", doc), &d.join("st-inf"), &[]);
    assert_eq!(code, 2, "{out}{err}");
    assert!(err.contains("inf.gltf:1") && err.contains("out of range"), "{err}");

    // A finite position that a scale takes past f32, and a mesh whose extent overflows f32: these meshes
    // are skipped and listed, the others are imported (1e25 is finite: the tracer skips what it cannot
    // trace) and exported without inf.
    let big: [[f32; 3]; 3] = [[0.0; 3], [1e38, 0.0, 0.0], [0.0, 1e38, 0.0]];
    let wide: [[f32; 3]; 3] = [[-3e38, 0.0, 0.0], [3e38, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let huge: [[f32; 3]; 3] = [[0.0; 3], [1e25, 0.0, 0.0], [0.0, 1e25, 0.0]];
    let meshes: [(&str, &[[f32; 3]]); 4] = [("good", &TRIANGLE), ("big", &big), ("wide", &wide), ("huge", &huge)];
    let nodes = json!([{"mesh": 0}, {"name": "ten", "scale": [10, 10, 10], "mesh": 1}, {"mesh": 2}, {"mesh": 3}]);
    let (doc, _) = gltf(&meshes, nodes, Some(json!([{"nodes": [0, 1, 2, 3]}])), None);
    let store = d.join("st-big");
    let r = import_json(&write(d, "big.gltf", doc), &store, 1);
    let f = failed(&r);
    assert_eq!(f.len(), 2, "{f:?}");
    assert!(
        f[0].starts_with("big: placed by node 1 'ten', its vertices reach 1.000e39"),
        "{f:?}"
    );
    assert!(
        f[1].starts_with("wide: placed by node 2, its extent in world space is 6.000e38"),
        "{f:?}"
    );
    assert_eq!(r["meshes"].as_u64(), Some(2), "{r}");
    let obj = d.join("out.obj");
    let out = run(meshlight()
        .arg("export")
        .arg(&store)
        .arg(&obj)
        .args(["--generation", "0"]));
    if out.status.success() {
        let text = std::fs::read_to_string(&obj).unwrap().to_ascii_lowercase();
        assert!(!text.contains("inf") && !text.contains("nan"), "{text}");
    }
    // OBJ has no transforms: its own positions are checked the same way.
    let src = write(
        d,
        "wide.obj",
        obj_of(&[("good", &TRIANGLE), ("wide", &wide), ("huge", &huge)]),
    );
    let r = import_json(&src, &d.join("st-wide-obj"), 1);
    let f = failed(&r);
    assert!(
        f.len() == 1 && f[0].starts_with("wide: its extent in world space is 6.000e38"),
        "{f:?}"
    );
}

// --- Memory -----------------------------------------------------------------------------------------

#[test]
fn a_scene_graph_larger_than_the_memory_limit_is_refused_with_the_need() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    // 100,000 nodes instancing one triangle: a 4 MB file whose scene graph takes tens of MB.
    let n = 100_000;
    let nodes: Vec<Value> = (0..n)
        .map(|i| json!({"mesh": 0, "translation": [i % 1000, i / 1000, 0]}))
        .collect();
    let roots: Vec<u32> = (0..n).collect();
    let (doc, _) = gltf(
        &[("tri", &TRIANGLE)],
        json!(nodes),
        Some(json!([{"nodes": roots}])),
        None,
    );
    let src = write(d, "many.gltf", doc);
    let out = run(meshlight()
        .args(["--memory-limit", "16MiB", "import"])
        .arg(&src)
        .arg(d.join("st")));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("many.gltf") && err.contains("scene graph") && err.contains("100000 nodes"),
        "{err}"
    );
    assert!(
        err.contains("needs") && err.contains("--memory-limit 16777216"),
        "{err}"
    );
    assert!(!d.join("st").exists());
    let out = run(meshlight()
        .args(["--memory-limit", "1GiB", "import"])
        .arg(&src)
        .arg(d.join("st")));
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));

    // OBJ: many objects, each a mesh of its own.
    let mut obj = String::from("v 0 0 0\nv 1 0 0\nv 0 1 0\n");
    for i in 0..100_000 {
        obj += &format!("o part{i}\nf 1 2 3\n");
    }
    let src = write(d, "many.obj", obj);
    let out = run(meshlight()
        .args(["--memory-limit", "8MiB", "import"])
        .arg(&src)
        .arg(d.join("st-obj")));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("many.obj") && err.contains("meshes") && err.contains("needs"),
        "{err}"
    );
}

// --- Scratch files ----------------------------------------------------------------------------------

/// The names in `dir`, sorted.
fn names_in(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

#[test]
fn obj_import_scratch_files_are_removed_on_error_on_signals_and_after_a_kill() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    // Large enough that the import takes a moment to interrupt.
    let mut obj = String::new();
    let side = 400;
    for y in 0..=side {
        for x in 0..=side {
            obj += &format!("v {x} {y} 0\n");
        }
    }
    for y in 0..side {
        for x in 0..side {
            let v = y * (side + 1) + x + 1;
            obj += &format!("f {} {} {} {}\n", v, v + 1, v + side + 2, v + side + 1);
        }
    }
    write(d, "scene.obj", &obj);
    // An error in the middle of the file: the scratch files go with the failed import.
    write(d, "bad.obj", format!("{obj}v 1 2 x\n"));
    let (code, out, err) = import(&d.join("bad.obj"), &d.join("st-bad"), &[]);
    assert_eq!(code, 2, "{out}{err}");
    assert_eq!(names_in(d), ["bad.obj", "scene.obj"]);
    // Interrupted by `signal` once its scratch files exist (the import runs in `d`, the store is in it).
    let interrupt = |store: &str, signal: &str| {
        let mut child = meshlight()
            .args(["import", "scene.obj", store])
            .current_dir(d)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let start = Instant::now();
        let mut sent = false;
        while child.try_wait().unwrap().is_none() {
            let scratch = names_in(d).into_iter().any(|n| n.contains("scratch"));
            if scratch && !sent {
                let ok = Command::new("kill")
                    .args([signal, &child.id().to_string()])
                    .status()
                    .unwrap();
                assert!(ok.success());
                sent = true;
            }
            assert!(start.elapsed() < Duration::from_secs(120));
            std::thread::sleep(Duration::from_millis(1));
        }
        let status = child.wait().unwrap();
        assert!(!sent || !status.success(), "{status:?}");
        sent
    };
    let mut interrupted = 0;
    if interrupt("st", "-TERM") {
        // SIGTERM: the staging and the scratch folder are removed on the way out.
        assert_eq!(names_in(d), ["bad.obj", "scene.obj"]);
        interrupted += 1;
    }
    if interrupt("st", "-KILL") {
        interrupted += 1;
    }
    // After a kill the next import of the same store removes what the killed one left.
    let (code, out, err) = import(&d.join("scene.obj"), &d.join("st"), &[]);
    assert_eq!(code, 0, "{out}{err}");
    assert_eq!(names_in(d), ["bad.obj", "scene.obj", "st"]);
    assert!(interrupted > 0, "the import was too quick to interrupt");
}
