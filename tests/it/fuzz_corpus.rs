//! The fuzz corpus replayed without libFuzzer: every file of `fuzz/corpus/TARGET/` (the seeds, and the
//! minimised input of every finding, named `crash-*`) goes through the fuzz target's own entry point
//! (`fuzz/harness.rs`), and each must give `Ok` or `Err`, never a panic. The seeds (`seed-*`) are valid
//! files and must import or read without an error, so that they stay useful starting points.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

#[path = "../../fuzz/harness.rs"]
mod harness;

fn corpus(target: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus").join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{}: no corpus", dir.display());
    files
}

/// Replay the corpus of `target`; returns how many files it holds.
fn replay(target: &str) -> usize {
    let entry = harness::TARGETS
        .iter()
        .find(|(n, _)| *n == target)
        .map(|(_, f)| *f)
        .expect("a target of fuzz/harness.rs");
    let files = corpus(target);
    let mut bad = Vec::new();
    for f in &files {
        let data = std::fs::read(f).unwrap();
        let name = f.file_name().unwrap().to_string_lossy().into_owned();
        match catch_unwind(AssertUnwindSafe(|| entry(&data))) {
            Err(_) => bad.push(format!("{name}: panicked")),
            Ok(Err(e)) if name.starts_with("seed-") => bad.push(format!("{name}: a seed that does not read: {e}")),
            Ok(_) => {}
        }
    }
    assert!(bad.is_empty(), "fuzz corpus '{target}':\n{}", bad.join("\n"));
    files.len()
}

#[test]
fn fuzz_corpus_glb_imports_without_a_panic() {
    replay("glb");
}

#[test]
fn fuzz_corpus_gltf_imports_without_a_panic() {
    replay("gltf");
}

#[test]
fn fuzz_corpus_obj_imports_without_a_panic() {
    replay("obj");
}

#[test]
fn fuzz_corpus_ply_imports_without_a_panic() {
    replay("ply");
}

#[test]
fn fuzz_corpus_container_reads_without_a_panic() {
    replay("container");
}

#[test]
fn fuzz_harness_checksum_fixup_keeps_a_valid_file_valid() {
    // The container target's bit that recomputes checksums must leave a good file's bytes as they are, or
    // the fuzzer would never get past them to what they protect.
    for f in corpus("container") {
        let data = std::fs::read(&f).unwrap();
        if data.get(1) == Some(&1) && data[0] != 5 {
            let mut fixed = data[2..].to_vec();
            harness::fix_checksums(&mut fixed);
            assert!(fixed == data[2..], "{}: fixup changed a valid file", f.display());
        }
    }
}

#[test]
fn import_quiet_prints_no_warnings_but_reports_them() {
    // Found by the fuzz harness, whose logs filled with warnings although it imports with `quiet`: the
    // importers printed every warning whatever `--quiet` said (the README: it "drops them and the warnings").
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("warns.obj");
    std::fs::write(&src, "mtllib none.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\np 1\nf 1 2 3\n").unwrap();
    let run = |quiet: bool, store: &str| {
        let mut cmd = crate::cli::meshlight();
        cmd.arg("import").arg(&src).arg(dir.path().join(store));
        if quiet {
            cmd.arg("--quiet");
        }
        let out = cmd.output().unwrap();
        assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let loud = run(false, "loud");
    assert!(loud.contains("warning:") && loud.contains("none.mtl"), "{loud}");
    assert_eq!(run(true, "quiet"), "");
    // The report still lists them.
    let r = meshlight::ingest::import(&src, &dir.path().join("lib"), &Default::default()).unwrap();
    assert!(r.warnings.iter().any(|w| w.contains("none.mtl")), "{:?}", r.warnings);
}

#[test]
fn info_sums_counts_from_a_damaged_manifest_without_overflow() {
    // Fuzz finding (fuzz/corpus/container/crash-info-vertex-count-overflow): `info` multiplied and added the
    // manifest's counts unchecked, so huge ones panicked in a debug build and wrapped in a release build.
    use meshlight::scene::{Mesh, Node, Scene};
    use meshlight::store::{MeshEntry, MeshStatus, Store};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("st");
    let node = |name: &str| Node {
        name: Some(name.into()),
        mesh: Some(0),
        ..Default::default()
    };
    let scene = Scene {
        meshes: vec![Mesh { name: "m".into() }],
        nodes: vec![node("a"), node("b")],
        roots: vec![0, 1],
        ..Default::default()
    };
    let mut store = Store::create(&path, scene, false).unwrap();
    let mut g = store.begin_generation("import", None, "{}").unwrap();
    g.add(MeshEntry {
        vertex_count: u64::MAX / 2 + 1,
        triangle_count: u64::MAX,
        ..MeshEntry::without_geometry(0, MeshStatus::Ok)
    });
    store.commit(g).unwrap();
    let r = meshlight::info::info(&Store::open(&path).unwrap(), false, true).unwrap();
    let gi = &r.generations[0];
    assert_eq!(gi.vertices, u64::MAX / 2 + 1);
    assert_eq!(gi.instanced_vertices, u64::MAX, "two instances of 2^63 vertices");
    assert_eq!(gi.instanced_triangles, u64::MAX);
    assert_eq!(gi.bytes_in_memory, u64::MAX);
}
