//! Issue 11, the store's part: a writer never removes what is not meshlight's, never follows a link, a
//! `--force` import is safe at every instant, two writers never delete each other's staging, `info
//! --verify` reads every file, and a scene without geometry is an error.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Output;

use crate::cli::meshlight;

fn run(args: &[&std::ffi::OsStr]) -> Output {
    meshlight().args(args).output().unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

// ---- case 5: info --verify reads every listed file -------------------------------------------------------

fn store_with_history_and_importance(tmp: &Path) -> (PathBuf, String, String) {
    let st = tmp.join("st");
    meshlight::generate::write_scene(
        &meshlight::generate::Recipe::Figure1 {
            light: meshlight::generate::Figure1Light::Point,
            detail: 1,
        },
        &st,
        &Default::default(),
    )
    .unwrap();
    let opts = meshlight::job::predecimate::Options {
        target: meshlight::job::predecimate::Target::Reduction(0.5),
        vertex_threshold: 10,
        memory_limit: 1 << 30,
        quiet: true,
    };
    meshlight::job::predecimate::run(&st, &opts).unwrap();
    let gather = meshlight::importance::GatherOptions {
        iterations: 1,
        width: 16,
        height: 12,
        ..Default::default()
    };
    let rep = meshlight::importance::run(&st, None, &gather).unwrap();
    let s = meshlight::store::Store::open(&st).unwrap();
    let g = s.generation(None).unwrap();
    let hist = g.meshes.iter().find_map(|m| m.history.clone()).expect("a history");
    let imp = rep.files[0].1.clone();
    (st, hist, imp)
}

#[test]
fn info_verify_reads_collapse_histories_and_importance_files() {
    for (which, how) in [
        ("hist", "truncate"),
        ("hist", "flip"),
        ("imp", "truncate"),
        ("imp", "flip"),
    ] {
        let tmp = tempfile::tempdir().unwrap();
        let (st, hist, imp) = store_with_history_and_importance(tmp.path());
        let out = meshlight().args(["info", "--verify"]).arg(&st).output().unwrap();
        assert_eq!(out.status.code(), Some(0), "{}", text(&out.stdout));
        let name = if which == "hist" { hist } else { imp };
        let p = st.join(&name);
        let mut bytes = fs::read(&p).unwrap();
        if how == "truncate" {
            bytes.truncate(bytes.len() - 7);
        } else {
            // A byte inside the first chunk's payload (after the 16-byte header).
            bytes[20] ^= 0x40;
        }
        fs::write(&p, &bytes).unwrap();
        let out = meshlight().args(["info", "--verify"]).arg(&st).output().unwrap();
        assert_eq!(out.status.code(), Some(1), "{which} {how}: {}", text(&out.stdout));
        assert!(
            text(&out.stdout).contains(&name),
            "{which} {how}: {}",
            text(&out.stdout)
        );
    }
}

// ---- case 6: a scene without geometry is an error --------------------------------------------------------

#[test]
fn a_scene_without_geometry_is_an_error_that_leaves_no_store() {
    let tmp = tempfile::tempdir().unwrap();
    let mut noise = Vec::new();
    let mut x: u32 = 12345;
    for _ in 0..4096 {
        x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
        noise.push((x >> 16) as u8);
    }
    let scenes: Vec<(&str, Vec<u8>)> = vec![
        ("empty.obj", Vec::new()),
        ("noise.obj", noise),
        ("comments.obj", b"# nothing here\nv 0 0 0\nv 1 0 0\n".to_vec()),
        (
            "nomesh.gltf",
            br#"{"asset":{"version":"2.0"},"scenes":[{"nodes":[0]}],"nodes":[{}]}"#.to_vec(),
        ),
    ];
    for (name, bytes) in scenes {
        let scene = tmp.path().join(name);
        fs::write(&scene, bytes).unwrap();
        let st = tmp.path().join("st");
        let out = run(&["import".as_ref(), scene.as_os_str(), st.as_os_str()]);
        assert_eq!(out.status.code(), Some(2), "{name}: {}", text(&out.stdout));
        let err = text(&out.stderr);
        assert!(err.contains(name), "{name}: {err}");
        assert!(!st.exists(), "{name}");
        assert!(!tmp.path().join(".st.importing").exists(), "{name}");
    }
}

#[test]
fn a_failed_mesh_is_listed_on_stderr_and_in_the_summary() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = tmp.path().join("two.obj");
    fs::write(
        &scene,
        "o good\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\no bad\nv nan 0 0\nv 1 0 1\nv 0 1 1\nf 4 5 6\n",
    )
    .unwrap();
    let st = tmp.path().join("st");
    let out = run(&["import".as_ref(), scene.as_os_str(), st.as_os_str()]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out.stderr));
    assert!(text(&out.stdout).contains("bad"), "{}", text(&out.stdout));
    assert!(text(&out.stderr).contains("bad"), "{}", text(&out.stderr));
    let st2 = tmp.path().join("st2");
    let out = run(&["import".as_ref(), "--json".as_ref(), scene.as_os_str(), st2.as_os_str()]);
    assert_eq!(out.status.code(), Some(1));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["failed_meshes"][0][0], "bad");
    assert!(text(&out.stderr).contains("bad"), "{}", text(&out.stderr));
}
