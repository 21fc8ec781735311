//! The binary as a user meets it: help, exit codes, errors that name the file.

use std::process::Command;

pub fn meshlight() -> Command {
    Command::new(env!("CARGO_BIN_EXE_meshlight"))
}

#[test]
fn every_command_has_help() {
    for cmd in [
        "import",
        "export",
        "info",
        "demo",
        "run",
        "predecimate",
        "importance",
        "reduce",
        "refine",
        "render",
    ] {
        let out = meshlight().args([cmd, "--help"]).output().unwrap();
        assert!(out.status.success(), "{cmd} --help failed");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("Usage: meshlight"), "{cmd}: {text}");
    }
}

#[test]
fn usage_errors_exit_2() {
    let out = meshlight().args(["import"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let out = meshlight().args(["frobnicate"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let out = meshlight()
        .args(["info", "x", "--memory-limit", "lots"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("lots"));
    for bad in ["1.5", "-0.1", "NaN"] {
        let out = meshlight()
            .args(["reduce", "x", "--reduction", "0.9", "--budget-exponent", bad])
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{bad}");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains("--budget-exponent"),
            "{bad}"
        );
    }
    let out = meshlight()
        .args(["reduce", "x", "--reduction", "0.9", "--gamma", "-1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--gamma must be"));
}

#[test]
fn a_missing_store_or_scene_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope");
    let out = meshlight().arg("info").arg(&missing).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("nope") && err.contains("not a meshlight store"), "{err}");

    let out = meshlight()
        .arg("import")
        .arg(dir.path().join("scene.glb"))
        .arg(dir.path().join("s"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("scene.glb"), "{err}");

    let out = meshlight()
        .arg("import")
        .arg(dir.path().join("scene.fbx"))
        .arg(dir.path().join("s"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains(".fbx"));
}

/// The figure-1 scene at its smallest detail as a store `s` in `dir`.
fn small_figure1_store(dir: &std::path::Path) -> std::path::PathBuf {
    let store = dir.join("s");
    meshlight::generate::write_scene(
        &meshlight::generate::Recipe::Figure1 {
            light: meshlight::generate::Figure1Light::Point,
            detail: 1,
        },
        &store,
        &Default::default(),
    )
    .unwrap();
    store
}

#[test]
fn render_writes_the_same_png_whatever_the_thread_count() {
    let tmp = tempfile::tempdir().unwrap();
    let store = small_figure1_store(tmp.path());
    let mut images = Vec::new();
    for threads in ["1", "2"] {
        let png = tmp.path().join(format!("r{threads}.png"));
        let out = meshlight()
            .args([
                "render",
                "--spp",
                "2",
                "--width",
                "32",
                "--height",
                "24",
                "--seed",
                "7",
                "--threads",
                threads,
            ])
            .arg(&store)
            .arg("-o")
            .arg(&png)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        images.push(bytes);
    }
    assert!(images[0] == images[1], "the image depends on --threads");
    let out = meshlight()
        .args(["render", "-o", "x.jpg"])
        .arg(&store)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn importance_prints_the_same_importance_whatever_the_thread_count() {
    let tmp = tempfile::tempdir().unwrap();
    let mut reports = Vec::new();
    for threads in ["1", "2"] {
        let store = tmp.path().join(format!("s{threads}"));
        meshlight::generate::write_scene(
            &meshlight::generate::Recipe::Figure1 {
                light: meshlight::generate::Figure1Light::Point,
                detail: 1,
            },
            &store,
            &Default::default(),
        )
        .unwrap();
        let out = meshlight()
            .args([
                "importance",
                "--json",
                "--iterations",
                "4",
                "--width",
                "40",
                "--height",
                "30",
            ])
            .args(["--seed", "3", "--threads", threads])
            .arg(&store)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let mut v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        v.as_object_mut().unwrap().remove("timings");
        reports.push(v);
    }
    assert_eq!(reports[0], reports[1]);
    let caster = reports[0]["meshes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == "caster")
        .unwrap();
    assert!(caster["shadow"].as_f64().unwrap() > 0.0, "{caster}");
}

/// The README's main command, end to end.
#[test]
fn the_demo_reduces_the_figure_1_scene_in_three_modes_with_reports() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("demo");
    let out = meshlight().args(["demo", "--json"]).arg(&dir).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for f in [
        "scene.glb",
        "reduced-full.glb",
        "reduced-illumination.glb",
        "reduced-geometric.glb",
        "reduced-rgg15.glb",
        "report-full/index.html",
        "report-full/heatmap.png",
        "report-full/shadow_mask.png",
        "report-full/difference.png",
        "job-full/store/MANIFEST",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    let modes = v["modes"].as_array().unwrap();
    let get = |mode: &str, key: &str| modes.iter().find(|m| m["mode"] == mode).unwrap()[key].as_f64().unwrap();
    // The paper's figure 1: the caster outside the view keeps its shadow's silhouette only with the
    // shadow terms, at the same vertex total (give or take the vertex a last collapse may take with it
    // when it leaves another unreferenced: a budget is a most).
    assert!(
        (get("full", "vertices") - get("illumination", "vertices")).abs() <= 1.0,
        "{modes:?}"
    );
    assert!(
        get("full", "caster_vertices") >= 2.0 * get("illumination", "caster_vertices"),
        "{modes:?}"
    );
    assert!(get("full", "rmse") < get("illumination", "rmse"), "{modes:?}");
    assert!(get("full", "flip_mean") < get("illumination", "flip_mean"), "{modes:?}");
    // ... and spends the vertices better than quadric error alone at (within rounding) the same total.
    // These renders are 64 spp; tools/figure1_modes measures the same at 512 spp over seeds and depths.
    assert!(
        (get("full", "vertices") - get("geometric", "vertices")).abs() <= 3.0,
        "{modes:?}"
    );
    assert!(get("full", "rmse") < get("geometric", "rmse"), "{modes:?}");
    assert!(get("full", "flip_mean") < get("geometric", "flip_mean"), "{modes:?}");
    // ... and than Reich et al. 2015 as published (importance alone orders the collapses).
    assert!(
        (get("full", "vertices") - get("rgg15", "vertices")).abs() <= 3.0,
        "{modes:?}"
    );
    assert!(get("full", "rmse") < get("rgg15", "rmse"), "{modes:?}");
    assert!(get("full", "flip_mean") < get("rgg15", "flip_mean"), "{modes:?}");
}

/// Issue 15, item 3: `--iterations auto` reports its rounds, records `auto` as its setting and the
/// count it took in the importance, and a second run finds it done; a count is taken exactly, and 100
/// when none is given; zero and words other than `auto` are usage errors that name the flag.
#[test]
fn importance_gathers_until_stable_with_auto_and_a_count_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let store = small_figure1_store(tmp.path());
    let gather = |extra: &[&str]| {
        let out = meshlight()
            .args(["importance", "--json", "--width", "40", "--height", "30"])
            .args(extra)
            .arg(&store)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let auto = gather(&["--iterations", "auto"]);
    let rounds = auto["rounds"].as_array().unwrap();
    let n = auto["iterations"].as_u64().unwrap();
    assert!(
        !rounds.is_empty() && rounds.last().unwrap()["iterations"].as_u64() == Some(n),
        "{auto}"
    );
    assert!((4..=256).contains(&n), "{n}");
    let again = gather(&["--iterations", "auto"]);
    // Deterministic: the same rounds again.
    assert_eq!(
        (&again["iterations"], &again["rounds"]),
        (&auto["iterations"], &auto["rounds"])
    );
    // A job records the setting, not the count.
    let scene = tmp.path().join("scene.glb");
    let out = meshlight()
        .args(["export", "--quiet", "--generation", "0"])
        .arg(&store)
        .arg(&scene)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let job = tmp.path().join("job");
    let run = || {
        let out = meshlight()
            .args([
                "run",
                "--json",
                "--quiet",
                "--iterations",
                "auto",
                "--width",
                "40",
                "--height",
                "30",
            ])
            .arg("--job")
            .arg(&job)
            .arg(&scene)
            .arg(tmp.path().join("out.glb"))
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let first = run();
    assert!(first["importance"][0]["iterations"].as_u64().unwrap() >= 1, "{first}");
    let plan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(job.join("plan.json")).unwrap()).unwrap();
    assert_eq!(plan["iterations"], "auto");
    let second = run();
    let resumed = second["resumed"].as_array().unwrap();
    assert!(
        resumed
            .iter()
            .any(|s| s.as_str().is_some_and(|s| s.contains("importance"))),
        "{second}"
    );
    let fixed = gather(&["--iterations", "3"]);
    assert_eq!(fixed["iterations"], 3);
    assert!(fixed["rounds"].as_array().unwrap().is_empty());
    // The default is auto: the same rounds as asking for it.
    let default = gather(&[]);
    assert_eq!(
        (&default["iterations"], &default["rounds"]),
        (&auto["iterations"], &auto["rounds"])
    );
    for bad in ["0", "lots", "-1"] {
        let out = meshlight()
            .args(["importance", &format!("--iterations={bad}")])
            .arg(&store)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{bad}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--iterations"), "{bad}: {err}");
    }
}
