//! Issue 11, the job and the CLI: never write over what is not ours, never get stuck, say the true cause,
//! end quietly on a closed pipe, clean up when interrupted.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use super::cli::meshlight;

const FANDISK: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/fandisk.obj");
const INSTANCED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/gltf-instanced.gltf");

/// A small importance pass, so that whole jobs take a fraction of a second.
const QUICK: [&str; 7] = ["--iterations", "1", "--width", "16", "--height", "12", "--quiet"];

fn copy_in(dir: &Path, src: &str) -> PathBuf {
    let dst = dir.join(Path::new(src).file_name().unwrap());
    std::fs::copy(src, &dst).unwrap();
    dst
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn import(scene: &Path, store: &Path) {
    let o = meshlight()
        .arg("import")
        .arg(scene)
        .arg(store)
        .arg("--quiet")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn run_refuses_to_write_over_the_scene() {
    let d = tempfile::tempdir().unwrap();
    let scene = copy_in(d.path(), FANDISK);
    let before = std::fs::read(&scene).unwrap();
    // The output is the scene, by another spelling too.
    for out in [scene.clone(), d.path().join(".").join("fandisk.obj")] {
        let o = meshlight()
            .arg("run")
            .arg(&scene)
            .arg(&out)
            .args(QUICK)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains("is the scene"), "{}", stderr(&o));
    }
    // A job or report folder that contains the scene.
    for extra in [["--job", "."], ["--report", "."]] {
        let o = meshlight()
            .current_dir(d.path())
            .args(["run", "fandisk.obj", "out.glb"])
            .args(extra)
            .args(QUICK)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {}", stderr(&o));
        assert!(stderr(&o).contains("contains the scene"), "{}", stderr(&o));
    }
    // An output inside the job's store.
    let o = meshlight()
        .current_dir(d.path())
        .args(["run", "fandisk.obj", "j/store/x.glb", "--job", "j"])
        .args(QUICK)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert_eq!(std::fs::read(&scene).unwrap(), before);
}

#[test]
fn run_refuses_a_job_folder_that_is_not_a_job() {
    let d = tempfile::tempdir().unwrap();
    let scene = copy_in(d.path(), FANDISK);
    let mine = d.path().join("mine");
    std::fs::create_dir(&mine).unwrap();
    std::fs::write(mine.join("notes.txt"), b"keep").unwrap();
    let o = meshlight()
        .arg("run")
        .arg(&scene)
        .arg(d.path().join("out.glb"))
        .arg("--job")
        .arg(&mine)
        .args(QUICK)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("not a meshlight job"), "{}", stderr(&o));
    let names: Vec<_> = std::fs::read_dir(&mine)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, ["notes.txt"]);
}

#[test]
fn a_job_killed_before_its_plan_was_written_is_started_again() {
    let d = tempfile::tempdir().unwrap();
    let scene = copy_in(d.path(), FANDISK);
    let job = d.path().join("job");
    std::fs::create_dir(&job).unwrap();
    // What a kill between taking the lock and writing the plan leaves.
    std::fs::write(job.join("LOCK"), b"").unwrap();
    std::fs::write(job.join(format!(".plan.json.tmp{}", u32::MAX)), b"{").unwrap();
    let run = |job: &Path| {
        meshlight()
            .arg("run")
            .arg(&scene)
            .arg(d.path().join("out.glb"))
            .arg("--job")
            .arg(job)
            .args(QUICK)
            .output()
            .unwrap()
    };
    let o = run(&job);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(job.join("plan.json").is_file());
    // A LOCK with content is not ours: that folder is refused like any other.
    let other = d.path().join("other");
    std::fs::create_dir(&other).unwrap();
    std::fs::write(other.join("LOCK"), b"mine").unwrap();
    let o = run(&other);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert_eq!(std::fs::read(other.join("LOCK")).unwrap(), b"mine");
}

#[test]
fn a_second_run_of_the_same_job_is_busy_and_leaves_the_first_alone() {
    let d = tempfile::tempdir().unwrap();
    let scene = copy_in(d.path(), FANDISK);
    let out = d.path().join("out.glb");
    // The first run pauses right after its import, holding the job.
    let mut first = meshlight()
        .arg("run")
        .arg(&scene)
        .arg(&out)
        .args(QUICK)
        .env(meshlight::job::run::PAUSE_AT, "import")
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let job = d.path().join("out.glb.job");
    let started = std::time::Instant::now();
    while !job.join("store").join("MANIFEST").exists() {
        assert!(started.elapsed().as_secs() < 60, "the first run did not import");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let o = meshlight()
        .arg("run")
        .arg(&scene)
        .arg(&out)
        .args(QUICK)
        .output()
        .unwrap();
    first.kill().unwrap();
    first.wait().unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("busy"), "{}", stderr(&o));
    // The first one's work is intact: resuming finishes the job.
    let o = meshlight()
        .arg("run")
        .arg(&scene)
        .arg(&out)
        .args(QUICK)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("already done: import"));
}

#[test]
fn export_refuses_to_replace_a_users_file_beside_the_output() {
    let d = tempfile::tempdir().unwrap();
    let store = d.path().join("st");
    import(Path::new(FANDISK), &store);
    for (out, side) in [("out.gltf", "out.bin"), ("out.obj", "out.mtl")] {
        let (out, side) = (d.path().join(out), d.path().join(side));
        std::fs::write(&side, b"the user's own file").unwrap();
        let o = meshlight().arg("export").arg(&store).arg(&out).output().unwrap();
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains(side.to_str().unwrap()), "{}", stderr(&o));
        assert!(stderr(&o).contains("--force"), "{}", stderr(&o));
        assert_eq!(std::fs::read(&side).unwrap(), b"the user's own file");
        assert!(!out.exists());
        // With --force it is replaced; then it is ours, and a second export replaces it without.
        let o = meshlight()
            .arg("export")
            .arg(&store)
            .arg(&out)
            .arg("--force")
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        assert_ne!(std::fs::read(&side).unwrap(), b"the user's own file");
        let o = meshlight().arg("export").arg(&store).arg(&out).output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
    }
    // Not into the store either.
    let o = meshlight()
        .arg("export")
        .arg(&store)
        .arg(store.join("x.glb"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

#[test]
fn demo_refuses_a_folder_that_is_not_its_own() {
    let d = tempfile::tempdir().unwrap();
    std::fs::create_dir(d.path().join("job-full")).unwrap();
    std::fs::write(d.path().join("job-full").join("thesis.tex"), b"mine").unwrap();
    std::fs::write(d.path().join("scene.glb"), b"my scene").unwrap();
    let o = meshlight().arg("demo").arg(d.path()).arg("--quiet").output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("not an earlier demo's output"), "{}", stderr(&o));
    assert_eq!(
        std::fs::read(d.path().join("job-full").join("thesis.tex")).unwrap(),
        b"mine"
    );
    assert_eq!(std::fs::read(d.path().join("scene.glb")).unwrap(), b"my scene");
    assert!(!d.path().join(meshlight::demo::MARKER).exists());
}

#[test]
fn run_takes_scenes_whose_meshes_are_all_small_through_every_stage() {
    let d = tempfile::tempdir().unwrap();
    let scene = copy_in(d.path(), INSTANCED);
    let out = d.path().join("out.glb");
    let o = meshlight()
        .arg("run")
        .arg(&scene)
        .arg(&out)
        .args(QUICK)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.is_file());
    // And stage by stage.
    let store = d.path().join("st");
    import(&scene, &store);
    for args in [vec!["predecimate", "--reduction", "0.9"], vec!["importance"]] {
        let o = meshlight()
            .arg(args[0])
            .arg(&store)
            .args(&args[1..])
            .args(
                ["--iterations", "1", "--width", "16", "--height", "12"]
                    .iter()
                    .filter(|_| args[0] == "importance"),
            )
            .arg("--quiet")
            .output()
            .unwrap();
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    }
}

#[test]
fn run_names_the_mesh_over_the_memory_limit_and_resumes_with_a_larger_one() {
    let d = tempfile::tempdir().unwrap();
    let scene = copy_in(d.path(), FANDISK);
    let out = d.path().join("out.obj");
    let o = meshlight()
        .arg("run")
        .arg(&scene)
        .arg(&out)
        .args(QUICK)
        .args(["--memory-limit", "2MiB"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("mesh 0 'fandisk' needs") && e.contains("--memory-limit 2097152"),
        "{e}"
    );
    let o = meshlight()
        .arg("run")
        .arg(&scene)
        .arg(&out)
        .args(QUICK)
        .args(["--memory-limit", "256MiB"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.is_file());
}

#[test]
fn a_generation_with_failed_meshes_is_never_latest_nor_exported() {
    let d = tempfile::tempdir().unwrap();
    let store = d.path().join("st");
    import(Path::new(FANDISK), &store);
    let o = meshlight()
        .arg("predecimate")
        .arg(&store)
        .args(["--reduction", "0.9", "--memory-limit", "1MiB", "--quiet"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    // Listed on stderr as well as in the report.
    assert!(
        stderr(&o).contains("mesh 'fandisk' failed: mesh 'fandisk' needs"),
        "{}",
        stderr(&o)
    );
    let out = d.path().join("x.glb");
    let o = meshlight()
        .arg("export")
        .arg(&store)
        .arg(&out)
        .args(["--generation", "1"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("generation 1 is incomplete"), "{}", stderr(&o));
    assert!(!out.exists());
    // `latest` is the import, the last complete generation.
    let o = meshlight().arg("export").arg(&store).arg(&out).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("exported generation 0"));
}

#[test]
fn info_into_a_closed_pipe_ends_quietly() {
    let d = tempfile::tempdir().unwrap();
    // Enough meshes that the report is larger than a pipe's buffer: the writer must meet the closed end.
    let mut obj = String::new();
    for i in 0..3000 {
        obj += &format!("o m{i}\nv {i} 0 0\nv {i} 1 0\nv {i} 0 1\nf -3 -2 -1\n");
    }
    let scene = d.path().join("many.obj");
    std::fs::write(&scene, obj).unwrap();
    let store = d.path().join("st");
    import(&scene, &store);
    let mut child = meshlight()
        .arg("info")
        .arg(&store)
        .arg("--json")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    use std::os::unix::process::ExitStatusExt;
    assert!(
        o.status.signal() == Some(libc::SIGPIPE) || o.status.code() == Some(0),
        "{:?}: {}",
        o.status,
        stderr(&o)
    );
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
}

#[test]
fn threads_beyond_a_few_per_core_are_capped_with_a_message() {
    let o = meshlight()
        .args(["--threads", "100000", "info", "/nonexistent"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--threads 100000 is more than"), "{}", stderr(&o));
}

#[test]
fn with_json_errors_are_json_on_stdout_too() {
    let o = meshlight()
        .args(["info", "/nonexistent/store", "--json"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        v["error"]["message"].as_str().unwrap().contains("/nonexistent/store"),
        "{v}"
    );
    assert_eq!(v["error"]["kind"], "usage");
    assert!(stderr(&o).contains("/nonexistent/store"));
    // A usage error of the command line too.
    let o = meshlight().args(["info", "--json", "--bogus"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["error"]["kind"], "usage");
}

#[test]
fn an_interrupted_export_leaves_no_temporary_file() {
    let d = tempfile::tempdir().unwrap();
    let store = d.path().join("st");
    meshlight::generate::write_scene(
        &meshlight::generate::Recipe::Many {
            target_bytes: 80 << 20,
            seed: 1,
            mesh_vertices: 400_000,
        },
        &store,
        &Default::default(),
    )
    .unwrap();
    let out = d.path().join("o.obj");
    let mut child = meshlight()
        .arg("export")
        .arg(&store)
        .arg(&out)
        .arg("--quiet")
        .spawn()
        .unwrap();
    let tmp = d.path().join(format!(".o.obj.tmp{}", child.id()));
    let started = std::time::Instant::now();
    while !tmp.exists() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the export ended before it could be interrupted"
        );
        assert!(started.elapsed().as_secs() < 60);
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{status:?}");
    let left: Vec<_> = std::fs::read_dir(d.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n != "st")
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn an_export_the_disk_cannot_hold_is_refused_before_it_starts() {
    let d = tempfile::tempdir().unwrap();
    let store = d.path().join("st");
    import(Path::new(FANDISK), &store);
    for ext in ["ply", "obj", "glb", "gltf"] {
        let out = d.path().join(format!("flat.{ext}"));
        let o = meshlight()
            .arg("export")
            .arg(&store)
            .arg(&out)
            .env(meshlight::util::TEST_FREE_DISK, "100000")
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{ext}: {}", stderr(&o));
        assert!(stderr(&o).contains("the export needs about"), "{}", stderr(&o));
        let left: Vec<_> = std::fs::read_dir(d.path())
            .unwrap()
            .filter(|e| e.as_ref().unwrap().file_name() != "st")
            .collect();
        assert!(left.is_empty(), "{ext}: {left:?}");
    }
}

/// `(exit code, {"error": ...} printed with --json)` of `meshlight ARGS --json`.
fn json_error(args: &[&std::ffi::OsStr]) -> (Option<i32>, serde_json::Value) {
    let o = meshlight().args(args).arg("--json").output().unwrap();
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", stderr(&o)));
    (o.status.code(), v["error"].clone())
}

#[test]
fn errors_carry_their_kind_and_the_command_line_names_the_flag() {
    let d = tempfile::tempdir().unwrap();
    let scene = copy_in(d.path(), FANDISK);
    let out = d.path().join("out.obj");
    let os = |s: &'static str| std::ffi::OsStr::new(s);
    let run = [os("run"), scene.as_os_str(), out.as_os_str()];

    // A setting out of range: the library names the setting, the CLI its flag.
    let (code, e) = json_error(&[&run[..], &[os("--reduction"), os("1.5")]].concat());
    assert_eq!((code, e["kind"].as_str()), (Some(2), Some("usage")), "{e}");
    assert_eq!(e["message"], "--reduction: must be in [0, 1), not 1.5");

    // Work over the memory limit.
    let (code, e) = json_error(&[&run[..], &[os("--memory-limit"), os("2MiB")]].concat());
    assert_eq!((code, e["kind"].as_str()), (Some(2), Some("memory")), "{e}");
    assert!(
        e["message"]
            .as_str()
            .unwrap()
            .ends_with("more than --memory-limit 2097152 bytes"),
        "{e}"
    );

    // A scene naming a file outside its folder: an input error with the way out.
    let sub = d.path().join("sub");
    std::fs::create_dir(&sub).unwrap();
    std::fs::write(d.path().join("outside.mtl"), "newmtl m\nKd 1 0 0\n").unwrap();
    let obj = sub.join("s.obj");
    std::fs::write(&obj, "mtllib ../outside.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let store = d.path().join("st");
    let (code, e) = json_error(&[os("import"), obj.as_os_str(), store.as_os_str()]);
    assert_eq!((code, e["kind"].as_str()), (Some(2), Some("input")), "{e}");
    let m = e["message"].as_str().unwrap();
    assert!(
        m.contains("s.obj:1: material library") && m.ends_with("(--allow-outside-paths reads it anyway)"),
        "{m}"
    );
    assert_eq!(e["path"].as_str(), obj.to_str(), "{e}");

    // A store in the wrong state for the request: reduce before any importance.
    import(&scene, &store);
    let (code, e) = json_error(&[os("reduce"), store.as_os_str(), os("--reduction"), os("0.5")]);
    assert_eq!((code, e["kind"].as_str()), (Some(2), Some("store")), "{e}");
    assert!(
        e["message"]
            .as_str()
            .unwrap()
            .ends_with("(run `meshlight importance` first)"),
        "{e}"
    );

    // A corrupt store file.
    let manifest = store.join("MANIFEST");
    let mut bytes = std::fs::read(&manifest).unwrap();
    let n = bytes.len();
    bytes[n / 2] ^= 0x40;
    std::fs::write(&manifest, bytes).unwrap();
    let (code, e) = json_error(&[os("info"), store.as_os_str()]);
    assert_eq!((code, e["kind"].as_str()), (Some(2), Some("store")), "{e}");
    assert!(e["message"].as_str().unwrap().contains("corrupt"), "{e}");
}
