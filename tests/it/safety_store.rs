//! Issue 11, the store's part: a writer never removes what is not meshlight's, never follows a link, a
//! `--force` import is safe at every instant, two writers never delete each other's staging, `info
//! --verify` reads every file, and a scene without geometry is an error.

use std::fs;
use std::path::{Path, PathBuf};

use crate::cli::meshlight;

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
