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

/// A mesh that emits light keeps its shape (issue 14): a finely tessellated lamp used to be budgeted
/// like any mesh, so an out-of-view one could be cut to a few vertices and change the scene's lighting.
/// It is kept whole by the pre-decimation and the reduction (and not culled), unless
/// `--reduce-emitters` asks for it.
#[test]
fn a_mesh_that_emits_light_keeps_its_shape_unless_asked() {
    let tmp = tempfile::tempdir().unwrap();
    let (ball, bv, bn) = uv_sphere("ball", [0.0, 0.0, 1.2], 48, 24, false, (0, 0));
    let (lamp, _, _) = uv_sphere("lamp", [0.0, 0.0, 6.0], 32, 16, false, (bv, bn));
    let lamp = lamp.replacen("o lamp\n", "o lamp\nusemtl glow\n", 1);
    let ball = ball.replacen("o ball\n", "o ball\nusemtl grey\n", 1);
    std::fs::write(
        tmp.path().join("scene.mtl"),
        "newmtl grey\nKd 0.8 0.8 0.8\nnewmtl glow\nKd 0 0 0\nKe 20 20 20\n",
    )
    .unwrap();
    let scene = tmp.path().join("scene.obj");
    std::fs::write(&scene, format!("mtllib scene.mtl\n{ball}{lamp}")).unwrap();
    let row = |r: &serde_json::Value, stage: &str| {
        r[stage]["meshes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|m| m["name"] == "lamp")
            .cloned()
            .unwrap()
    };
    let kept = run(
        &scene,
        &tmp.path().join("kept.glb"),
        &["--reduction", "0.9", "--cull-invisible"],
    );
    for stage in ["predecimate", "reduce"] {
        let m = row(&kept, stage);
        assert_eq!(m["vertices_after"], m["vertices_before"], "{stage}: {m}");
        assert!(m["stop"].as_str().unwrap().starts_with("emitter"), "{stage}: {m}");
    }
    // The ball alone makes up the target: 10% of its vertices.
    let ball_row = kept["reduce"]["meshes"][0].clone();
    assert_eq!(ball_row["name"], "ball");
    assert_eq!(
        kept["reduce"]["target"],
        ball_row["vertices_before"].as_u64().unwrap().div_ceil(10)
    );
    let reduced = run(
        &scene,
        &tmp.path().join("reduced.glb"),
        &["--reduction", "0.9", "--reduce-emitters"],
    );
    let m = row(&reduced, "reduce");
    assert!(m["vertices_after"].as_u64() < m["vertices_before"].as_u64(), "{m}");
}
