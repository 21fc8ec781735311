//! Issue 11, the store's part: a writer never removes what is not meshlight's, never follows a link, a
//! `--force` import is safe at every instant, two writers never delete each other's staging, `info
//! --verify` reads every file, and a scene without geometry is an error.

use std::collections::BTreeMap;
use std::fs;
use std::os::unix::fs::symlink;
use std::path::{Path, PathBuf};
use std::process::Output;

use crate::cli::meshlight;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

fn run(args: &[&std::ffi::OsStr]) -> Output {
    meshlight().args(args).output().unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// Every file under `dir` (links not followed) with its bytes (or its link target).
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in fs::read_dir(dir).unwrap() {
            let e = e.unwrap();
            let p = e.path();
            let rel = p.strip_prefix(root).unwrap().to_path_buf();
            let t = fs::symlink_metadata(&p).unwrap().file_type();
            if t.is_symlink() {
                let mut v = b"link:".to_vec();
                v.extend_from_slice(fs::read_link(&p).unwrap().as_os_str().as_encoded_bytes());
                out.insert(rel, v);
            } else if t.is_dir() {
                out.insert(rel.clone(), b"dir".to_vec());
                walk(root, &p, out);
            } else {
                out.insert(rel, fs::read(&p).unwrap());
            }
        }
    }
    walk(dir, dir, &mut out);
    out
}

/// Import `scene` into `store` through the binary; panics unless it succeeds.
fn import_ok(scene: &Path, store: &Path) {
    let out = meshlight().arg("import").arg(scene).arg(store).output().unwrap();
    assert!(out.status.success(), "{}", text(&out.stderr));
}

/// The one mesh name and vertex count of the latest generation, as `info --json` reports them.
fn store_identity(store: &Path) -> (String, u64) {
    let out = meshlight().args(["info", "--json"]).arg(store).output().unwrap();
    assert!(out.status.success(), "info: {}", text(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let g = v["generations"].as_array().unwrap().last().unwrap().clone();
    (
        g["per_mesh"][0]["name"].as_str().unwrap().to_string(),
        g["vertices"].as_u64().unwrap(),
    )
}

fn siblings(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

// ---- case 1: --force replaces only a store, never one holding the scene --------------------------------

#[test]
fn import_force_refuses_a_folder_that_is_not_a_store() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("papers");
    fs::create_dir(&p).unwrap();
    fs::write(p.join("MANIFEST"), "my shipping manifest\n").unwrap();
    fs::write(p.join("thesis.tex"), "\\documentclass{article}").unwrap();
    fs::create_dir(p.join("g0000")).unwrap();
    fs::write(p.join("g0000/m000000.geom"), "not a mesh").unwrap();
    let before = snapshot(&p);
    for force in [true, false] {
        let mut c = meshlight();
        c.arg("import").arg(data("fandisk.obj")).arg(&p);
        if force {
            c.arg("--force");
        }
        let out = c.output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
        let err = text(&out.stderr);
        assert!(err.contains("papers") && err.contains("not a meshlight store"), "{err}");
        assert_eq!(snapshot(&p), before);
    }
    assert_eq!(siblings(tmp.path()), ["papers"]);
}

#[test]
fn import_force_refuses_a_store_holding_files_that_are_not_meshlights() {
    let tmp = tempfile::tempdir().unwrap();
    let st = tmp.path().join("st");
    import_ok(&data("fandisk.obj"), &st);
    fs::write(st.join("notes.txt"), "mine").unwrap();
    fs::write(st.join("g0000/photo.jpg"), "mine too").unwrap();
    let before = snapshot(&st);
    let out = meshlight()
        .arg("import")
        .arg(data("obj-spot.obj"))
        .arg(&st)
        .arg("--force")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = text(&out.stderr);
    assert!(err.contains("notes.txt") || err.contains("photo.jpg"), "{err}");
    assert_eq!(snapshot(&st), before);
    assert_eq!(siblings(tmp.path()), ["st"]);
}

#[test]
fn import_force_refuses_a_store_that_contains_the_scene() {
    let tmp = tempfile::tempdir().unwrap();
    let st = tmp.path().join("st");
    import_ok(&data("fandisk.obj"), &st);
    // The scene inside the store, named the plain way, through `..`, and through a link to the store.
    fs::copy(data("obj-spot.obj"), st.join("scene.obj")).unwrap();
    symlink(&st, tmp.path().join("alias")).unwrap();
    let before = snapshot(&st);
    let scenes = [
        st.join("scene.obj"),
        tmp.path().join("st/../st/scene.obj"),
        tmp.path().join("alias/scene.obj"),
    ];
    for scene in &scenes {
        let out = meshlight()
            .arg("import")
            .arg(scene)
            .arg(&st)
            .arg("--force")
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{scene:?}");
        let err = text(&out.stderr);
        assert!(err.contains("scene.obj") && err.contains("inside"), "{err}");
        assert_eq!(snapshot(&st), before, "{scene:?}");
    }
    // The store named through the link is the same store.
    let out = meshlight()
        .arg("import")
        .arg(st.join("scene.obj"))
        .arg(tmp.path().join("alias"))
        .arg("--force")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(snapshot(&st), before);
}

#[test]
fn import_force_replaces_a_store_and_leaves_nothing_beside_it() {
    let tmp = tempfile::tempdir().unwrap();
    let st = tmp.path().join("st");
    import_ok(&data("fandisk.obj"), &st);
    let old = store_identity(&st);
    let out = meshlight()
        .arg("import")
        .arg(data("obj-spot.obj"))
        .arg(&st)
        .arg("--force")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let new = store_identity(&st);
    assert_ne!(old, new);
    assert_eq!(siblings(tmp.path()), ["st"]);
}

#[test]
fn import_makes_the_parent_folders_of_a_new_store() {
    let tmp = tempfile::tempdir().unwrap();
    let st = tmp.path().join("a/b/st");
    import_ok(&data("fandisk.obj"), &st);
    assert_eq!(siblings(&tmp.path().join("a/b")), ["st"]);
}

// ---- case 2: links inside a store are never followed -----------------------------------------------------

fn docs(tmp: &Path) -> PathBuf {
    let d = tmp.join("docs");
    fs::create_dir(&d).unwrap();
    fs::write(d.join("letter.txt"), "dear").unwrap();
    fs::write(d.join("m000000.geom"), "a file named like ours").unwrap();
    fs::write(d.join("MANIFEST.tmp"), "also").unwrap();
    d
}

#[test]
fn predecimate_never_empties_the_target_of_a_linked_generation_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let st = tmp.path().join("st");
    import_ok(&data("fandisk.obj"), &st);
    let d = docs(tmp.path());
    let before = snapshot(&d);
    symlink(&d, st.join("g0007")).unwrap();
    let out = meshlight()
        .args(["predecimate", "--reduction", "0.5"])
        .arg(&st)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = text(&out.stderr);
    assert!(err.contains("g0007") && err.contains("link"), "{err}");
    assert_eq!(snapshot(&d), before);
    assert!(fs::symlink_metadata(st.join("g0007")).unwrap().file_type().is_symlink());
}

#[test]
fn a_store_whose_entries_are_links_is_refused_naming_the_entry() {
    for entry in [
        "g0000",
        "scene.mls",
        "MANIFEST",
        // The mesh is small: its geometry is a member of the generation's pack.
        "g0000/p000000.pack",
        "LOCK",
        "MANIFEST.tmp",
    ] {
        let tmp = tempfile::tempdir().unwrap();
        let st = tmp.path().join("st");
        import_ok(&data("fandisk.obj"), &st);
        let elsewhere = tmp.path().join("elsewhere");
        let link = st.join(entry);
        if link.exists() {
            fs::rename(&link, &elsewhere).unwrap();
        } else {
            fs::write(&elsewhere, "a user's file").unwrap();
        }
        symlink(&elsewhere, &link).unwrap();
        let before = snapshot(tmp.path());
        // A writer refuses it and changes nothing.
        let out = meshlight()
            .args(["predecimate", "--reduction", "0.5"])
            .arg(&st)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{entry}: {}", text(&out.stderr));
        let err = text(&out.stderr);
        assert!(err.contains(entry) && err.contains("link"), "{entry}: {err}");
        assert_eq!(snapshot(tmp.path()), before, "{entry}");
        // A reader refuses to read through it.
        if !["LOCK", "MANIFEST.tmp"].contains(&entry) {
            let out = meshlight().args(["info", "--verify"]).arg(&st).output().unwrap();
            assert_ne!(out.status.code(), Some(0), "{entry}");
            let all = text(&out.stderr) + &text(&out.stdout);
            assert!(all.contains(entry) && all.contains("link"), "{entry}: {all}");
            assert_eq!(snapshot(tmp.path()), before, "{entry}");
        }
    }
}

// ---- case 3: a --force import is safe at every instant ---------------------------------------------------

/// Two stores of different scenes: `old` at `st` and `new` built elsewhere, moved into place by the test.
fn two_stores(tmp: &Path) -> (PathBuf, PathBuf, (String, u64), (String, u64)) {
    let st = tmp.join("st");
    import_ok(&data("fandisk.obj"), &st);
    let side = tmp.join("side");
    fs::create_dir(&side).unwrap();
    let new = side.join("new");
    import_ok(&data("obj-spot.obj"), &new);
    let (a, b) = (store_identity(&st), store_identity(&new));
    (st, new, a, b)
}

#[test]
fn a_kill_between_the_renames_of_a_force_import_is_rolled_back_by_the_next_command() {
    // The state the rename pair leaves at that instant: no `st`, the old store at `.st.replaced`, the new
    // one complete in `.st.importing`.
    for next in ["info", "predecimate", "import"] {
        let tmp = tempfile::tempdir().unwrap();
        let (st, new, old_id, new_id) = two_stores(tmp.path());
        fs::rename(&st, tmp.path().join(".st.replaced")).unwrap();
        fs::rename(&new, tmp.path().join(".st.importing")).unwrap();
        let out = match next {
            "info" => run(&["info".as_ref(), st.as_os_str()]),
            "predecimate" => run(&[
                "predecimate".as_ref(),
                "--reduction".as_ref(),
                "0.5".as_ref(),
                st.as_os_str(),
            ]),
            _ => run(&[
                "import".as_ref(),
                data("obj-teapot.obj").as_os_str(),
                st.as_os_str(),
                "--force".as_ref(),
            ]),
        };
        assert!(out.status.success(), "{next}: {}", text(&out.stderr));
        let id = store_identity(&st);
        match next {
            "import" => assert!(id != old_id && id != new_id, "{next}: {id:?}"),
            "predecimate" => assert_eq!(id.0, old_id.0, "{next}"),
            _ => assert_eq!(id, old_id, "{next}"),
        }
        assert!(!tmp.path().join(".st.replaced").exists(), "{next}");
        if next == "import" {
            assert_eq!(siblings(tmp.path()), ["side", "st"]);
        }
    }
}

#[test]
fn a_kill_after_the_swap_keeps_the_new_store_and_the_next_writer_removes_the_old() {
    let tmp = tempfile::tempdir().unwrap();
    let (st, new, _, new_id) = two_stores(tmp.path());
    let replaced = tmp.path().join(".st.replaced");
    fs::rename(&st, &replaced).unwrap();
    fs::rename(&new, &st).unwrap();
    // The kill came while the old store was being removed.
    fs::remove_file(replaced.join("scene.mls")).unwrap();
    assert_eq!(store_identity(&st), new_id);
    assert!(replaced.exists(), "a reader changes nothing here");
    let out = run(&[
        "predecimate".as_ref(),
        "--reduction".as_ref(),
        "0.5".as_ref(),
        st.as_os_str(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(store_identity(&st).0, new_id.0);
    assert_eq!(siblings(tmp.path()), ["side", "st"]);
}

#[test]
fn a_kill_before_the_swap_keeps_the_old_store_and_the_next_import_removes_the_staging() {
    let tmp = tempfile::tempdir().unwrap();
    let (st, new, old_id, _) = two_stores(tmp.path());
    fs::rename(&new, tmp.path().join(".st.importing")).unwrap();
    assert_eq!(store_identity(&st), old_id);
    let out = run(&[
        "import".as_ref(),
        data("obj-teapot.obj").as_os_str(),
        st.as_os_str(),
        "--force".as_ref(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_ne!(store_identity(&st), old_id);
    assert_eq!(siblings(tmp.path()), ["side", "st"]);
}

// ---- case 4 and 7: stagings are locked; stale ones of ours are removed, nothing else ---------------------

fn staging_with_leftovers(tmp: &Path) -> PathBuf {
    let s = tmp.join(".st.importing");
    fs::create_dir_all(s.join("g0000")).unwrap();
    fs::write(s.join("LOCK"), "").unwrap();
    fs::write(s.join("MANIFEST.tmp"), "half a manifest").unwrap();
    fs::write(s.join("g0000/m000000.geom"), "half a mesh").unwrap();
    s
}

#[test]
fn a_second_import_of_the_same_new_store_is_busy_while_the_first_holds_its_staging() {
    let tmp = tempfile::tempdir().unwrap();
    let staging = staging_with_leftovers(tmp.path());
    let st = tmp.path().join("st");
    let before = snapshot(&staging);
    let lock = fs::OpenOptions::new().write(true).open(staging.join("LOCK")).unwrap();
    lock.try_lock().unwrap();
    for force in [false, true] {
        let mut c = meshlight();
        c.arg("import").arg(data("fandisk.obj")).arg(&st);
        if force {
            c.arg("--force");
        }
        let out = c.output().unwrap();
        assert_eq!(out.status.code(), Some(2));
        assert!(text(&out.stderr).contains("busy"), "{}", text(&out.stderr));
        assert_eq!(snapshot(&staging), before);
        assert!(!st.exists());
    }
    drop(lock);
    import_ok(&data("fandisk.obj"), &st);
    assert_eq!(siblings(tmp.path()), ["st"]);
}

#[test]
fn import_force_is_busy_while_another_process_writes_the_store() {
    let tmp = tempfile::tempdir().unwrap();
    let st = tmp.path().join("st");
    import_ok(&data("fandisk.obj"), &st);
    let before = snapshot(&st);
    let lock = fs::OpenOptions::new().write(true).open(st.join("LOCK")).unwrap();
    lock.try_lock().unwrap();
    let out = run(&[
        "import".as_ref(),
        data("obj-spot.obj").as_os_str(),
        st.as_os_str(),
        "--force".as_ref(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("busy"), "{}", text(&out.stderr));
    drop(lock);
    assert_eq!(snapshot(&st), before);
    assert_eq!(siblings(tmp.path()), ["st"]);
}

#[test]
fn the_next_import_removes_a_stale_staging_of_ours_and_nothing_else() {
    let tmp = tempfile::tempdir().unwrap();
    staging_with_leftovers(tmp.path());
    // Neighbours with similar names, which are not ours.
    fs::write(tmp.path().join(".st.importing-notes"), "keep").unwrap();
    fs::create_dir(tmp.path().join(".other.importing")).unwrap();
    fs::write(tmp.path().join(".other.importing/x"), "keep").unwrap();
    let st = tmp.path().join("st");
    import_ok(&data("fandisk.obj"), &st);
    assert_eq!(siblings(tmp.path()), [".other.importing", ".st.importing-notes", "st"]);
    assert_eq!(fs::read(tmp.path().join(".other.importing/x")).unwrap(), b"keep");
}

#[test]
fn a_staging_that_holds_foreign_files_or_is_a_link_is_left_alone() {
    let tmp = tempfile::tempdir().unwrap();
    let st = tmp.path().join("st");
    let staging = staging_with_leftovers(tmp.path());
    fs::write(staging.join("thesis.tex"), "years of work").unwrap();
    let before = snapshot(tmp.path());
    let out = run(&["import".as_ref(), data("fandisk.obj").as_os_str(), st.as_os_str()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("thesis.tex"), "{}", text(&out.stderr));
    assert_eq!(snapshot(tmp.path()), before);

    let tmp = tempfile::tempdir().unwrap();
    let d = docs(tmp.path());
    symlink(&d, tmp.path().join(".st.importing")).unwrap();
    let before = snapshot(tmp.path());
    let out = run(&[
        "import".as_ref(),
        data("fandisk.obj").as_os_str(),
        tmp.path().join("st").as_os_str(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains(".st.importing"), "{}", text(&out.stderr));
    assert_eq!(snapshot(tmp.path()), before);
}

#[test]
fn an_import_stopped_by_a_signal_removes_its_staging() {
    let tmp = tempfile::tempdir().unwrap();
    let st = tmp.path().join("st");
    import_ok(&data("fandisk.obj"), &st);
    let before = snapshot(&st);
    // Another writer holds the store, so the import waits at its commit with the staging complete; it
    // is stopped there. (If it gave up as busy before the signal came, try again.)
    let lock = fs::OpenOptions::new().write(true).open(st.join("LOCK")).unwrap();
    lock.try_lock().unwrap();
    let staged = tmp.path().join(".st.importing").join("MANIFEST");
    let mut stopped = false;
    for _ in 0..5 {
        let mut child = meshlight()
            .arg("import")
            .arg(data("obj-spot.obj"))
            .arg(&st)
            .arg("--force")
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let start = std::time::Instant::now();
        while !staged.exists() && start.elapsed() < std::time::Duration::from_secs(30) {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        // SAFETY: kill(2) with the pid of our own child.
        unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
        let code = child.wait().unwrap().code();
        if code == Some(130) {
            stopped = true;
            break;
        }
        assert_eq!(code, Some(2), "the import either stops or reports busy");
    }
    assert!(stopped, "the import was never stopped at its commit");
    drop(lock);
    assert_eq!(snapshot(&st), before);
    assert_eq!(siblings(tmp.path()), ["st"]);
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
    let mut store = meshlight::store::Store::open_for_write(&st).unwrap();
    meshlight::job::predecimate::run(&mut store, &opts).unwrap();
    let gather = meshlight::importance::GatherOptions {
        iterations: meshlight::importance::Iterations::Fixed(1),
        width: 16,
        height: 12,
        ..Default::default()
    };
    let rep = meshlight::job::importance::run(&mut store, None, &gather, u64::MAX).unwrap();
    drop(store);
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
        // The file, or the pack member, and its bytes in the file.
        let loc = meshlight::store::Located::in_store(&st, &name).unwrap();
        let r = loc.range_in_file().unwrap();
        let p = loc.path.clone();
        let mut bytes = fs::read(&p).unwrap();
        if how == "truncate" {
            bytes.truncate(r.end as usize - 7);
        } else {
            // A byte inside the first chunk's payload (after the 16-byte header).
            bytes[r.start as usize + 20] ^= 0x40;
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
