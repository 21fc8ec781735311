//! Issue 14, fidelity: importance that behaves on any scene, lights as the renderer sees them, and the
//! paper's baselines.

use std::path::Path;
use std::process::Command;

use crate::production::{pebbles, uv_sphere};

fn meshlight() -> Command {
    Command::new(env!("CARGO_BIN_EXE_meshlight"))
}

/// `meshlight --json run SCENE OUT` with a quick gathering and `extra`, expecting exit 0: the report.
fn run(scene: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let _guard = crate::job::serial();
    let o = meshlight()
        .args(["--json", "run"])
        .arg(scene)
        .arg(out)
        .args(["--iterations", "4", "--width", "64", "--height", "48", "-q"])
        .args(extra)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

/// A mesh culled by the reduction (`--cull-invisible`: pebbles inside a closed ball, never seen) stays
/// culled in a refinement pass. It used to have no importance in the pass's source, which failed it and
/// then refused the export ("generation 5 is incomplete").
#[test]
fn a_mesh_culled_by_the_reduction_stays_culled_in_a_refinement() {
    let tmp = tempfile::tempdir().unwrap();
    let (ball, bv, _) = uv_sphere("ball", [0.0, 0.0, 1.2], 64, 32, false, (0, 0));
    let scene = tmp.path().join("scene.obj");
    std::fs::write(&scene, format!("{ball}{}", pebbles("hidden", 4, [0.0, 0.0, 1.2], bv))).unwrap();
    let out = tmp.path().join("out.glb");
    let r = run(
        &scene,
        &out,
        &["--cull-invisible", "--passes", "1", "--reduction", "0.8"],
    );
    let row = |stage: &serde_json::Value| {
        stage["meshes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|m| m["name"] == "hidden")
            .cloned()
            .unwrap()
    };
    assert_eq!(row(&r["reduce"])["stop"], "culled", "{}", r["reduce"]);
    let refined = row(&r["refine"][0]);
    assert!(refined["stop"].as_str().unwrap().starts_with("culled"), "{refined}");
    assert_eq!(refined["vertices_after"], 0);
    assert_eq!(r["refine"][0]["failed"], 0);
    // The output has the ball and not the culled mesh.
    let doc = gltf::Gltf::open(&out).unwrap();
    let names: Vec<_> = doc.meshes().filter_map(|m| m.name().map(String::from)).collect();
    assert_eq!(names, ["ball"]);
}
