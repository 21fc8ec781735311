//! The binary as a user meets it: help, exit codes, errors that name the file.

use std::process::Command;

pub fn meshlight() -> Command {
    Command::new(env!("CARGO_BIN_EXE_meshlight"))
}

#[test]
fn every_command_has_help() {
    for cmd in ["import", "export", "info", "demo"] {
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
