//! The main job, `meshlight run`: output bytes independent of interruptions (SIGKILL at every task
//! boundary and at random moments), nothing left behind that the manifest does not list, changed options
//! redoing only what they change, and the paper's figure-1 claims on the generated scene.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use meshlight::generate::{write_scene, Figure1Light, GenOptions, Recipe};
use meshlight::store::Store;

/// The job tests run one at a time: a child spawned by one test inherits, between its fork and its exec,
/// the store lock another test's thread holds, which makes that thread's next writer see the store busy.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

pub(crate) fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

pub(crate) fn meshlight() -> Command {
    Command::new(env!("CARGO_BIN_EXE_meshlight"))
}

/// A small figure-1 scene as GLB in `dir`.
pub(crate) fn small_scene(dir: &Path, detail: u32) -> PathBuf {
    let staging = dir.join("gen.store");
    write_scene(
        &Recipe::Figure1 {
            light: Figure1Light::Point,
            detail,
        },
        &staging,
        &GenOptions {
            overwrite: true,
            quiet: true,
        },
    )
    .unwrap();
    glb_of(&staging, dir)
}

/// The generated store `staging` exported as `dir/scene.glb`; the store is removed.
pub(crate) fn glb_of(staging: &Path, dir: &Path) -> PathBuf {
    let scene = dir.join("scene.glb");
    meshlight::export::export(
        &Store::open(staging).unwrap(),
        &scene,
        &meshlight::export::ExportOptions {
            generation: None,
            quiet: true,
            force: false,
            resume: None,
            up: Default::default(),
            quantize: false,
            compress: Default::default(),
        },
    )
    .unwrap();
    std::fs::remove_dir_all(staging).unwrap();
    scene
}

/// The job's command line: small enough to run many times, with one refinement pass and a report.
pub(crate) fn job_args(scene: &Path, out: &Path, job: &Path, report: &Path) -> Vec<String> {
    let s = |p: &Path| p.to_string_lossy().into_owned();
    vec![
        "run".into(),
        s(scene),
        s(out),
        "--job".into(),
        s(job),
        "--reduction".into(),
        "0.9".into(),
        "--iterations".into(),
        "4".into(),
        "--width".into(),
        "64".into(),
        "--height".into(),
        "48".into(),
        "--passes".into(),
        "1".into(),
        "--report".into(),
        s(report),
        "--report-spp".into(),
        "4".into(),
        "--quiet".into(),
    ]
}

/// Output, job and report of one run, in a directory of its own, under the same names in every run.
pub(crate) fn paths(dir: &Path, run: &str) -> (PathBuf, PathBuf, PathBuf) {
    let d = dir.join(run);
    std::fs::create_dir_all(&d).unwrap();
    (d.join("out.glb"), d.join("out.job"), d.join("report"))
}

pub(crate) fn spawn(args: &[String], pause_at: Option<&str>) -> Child {
    let mut c = meshlight();
    c.args(args).stdout(Stdio::null()).stderr(Stdio::piped());
    if let Some(p) = pause_at {
        c.env(meshlight::job::run::PAUSE_AT, p);
    }
    c.spawn().unwrap()
}

pub(crate) fn kill9(child: &mut Child) {
    // SIGKILL: no destructor, no flush, no cleanup runs.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGKILL);
    }
    let _ = child.wait();
}

/// Every file under `dir`, relative.
pub(crate) fn files_under(dir: &Path) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else { continue };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(dir).unwrap().to_string_lossy().into_owned());
            }
        }
    }
    out
}

/// The store lists every file it holds (beside its manifest, lock and scene file).
pub(crate) fn assert_no_unlisted_files(store: &Path) {
    let s = Store::open(store).unwrap();
    let listed = s.manifest().listed_files();
    for f in files_under(store) {
        let ok = listed.contains(&f) || f == "MANIFEST" || f == "LOCK" || f == s.manifest().scene;
        assert!(ok, "{}: {f} is not listed in the manifest", store.display());
    }
}

pub(crate) fn assert_no_temporaries(dirs: &[&Path]) {
    for d in dirs {
        for f in files_under(d) {
            assert!(
                !f.contains(".tmp") && !f.contains(".importing") && !f.ends_with(".partial"),
                "{}: left {f}",
                d.display()
            );
        }
    }
}

/// Run the job to the end from whatever state `job` is in.
pub(crate) fn finish(args: &[String]) {
    let out = meshlight().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "resumed run failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

pub(crate) struct Outcome {
    out: Vec<u8>,
    report: Vec<(String, Vec<u8>)>,
}

pub(crate) fn outcome(out: &Path, report: &Path) -> Outcome {
    Outcome {
        out: std::fs::read(out).unwrap(),
        report: files_under(report)
            .into_iter()
            .map(|f| {
                let b = std::fs::read(report.join(&f)).unwrap();
                (f, b)
            })
            .collect(),
    }
}

pub(crate) fn assert_same(a: &Outcome, b: &Outcome, what: &str) {
    assert!(a.out == b.out, "{what}: the output differs from the uninterrupted run");
    assert_eq!(
        a.report.iter().map(|x| &x.0).collect::<Vec<_>>(),
        b.report.iter().map(|x| &x.0).collect::<Vec<_>>(),
        "{what}: report files"
    );
    for ((name, x), (_, y)) in a.report.iter().zip(&b.report) {
        assert!(x == y, "{what}: report file {name} differs");
    }
}

#[test]
fn a_killed_job_resumes_to_the_same_bytes() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let scene = small_scene(dir.path(), 1);
    let reference = {
        let (out, job, rep) = paths(dir.path(), "ref");
        let args = job_args(&scene, &out, &job, &rep);
        let t0 = Instant::now();
        finish(&args);
        let elapsed = t0.elapsed();
        assert_no_unlisted_files(&job.join("store"));
        // Running it again finds everything done and changes nothing.
        let before = outcome(&out, &rep);
        finish(&args);
        assert_same(&before, &outcome(&out, &rep), "rerun of a finished job");
        (before, elapsed)
    };
    let (reference, elapsed) = reference;

    // At every task boundary: the job waits there, is killed, and is resumed.
    let boundaries = [
        "import",
        "predecimate",
        "importance-g1",
        "reduce",
        "importance-g3",
        "refine-1",
        "export",
        "report",
    ];
    for (i, b) in boundaries.iter().enumerate() {
        let (out, job, rep) = paths(dir.path(), &format!("b{i}"));
        let args = job_args(&scene, &out, &job, &rep);
        let mut child = spawn(&args, Some(b));
        let mut stderr = child.stderr.take().unwrap();
        // Wait for the pause message (the job stops there until killed).
        let mut seen = String::new();
        let t0 = Instant::now();
        while !seen.contains("paused at") {
            let mut buf = [0u8; 256];
            let n = std::io::Read::read(&mut stderr, &mut buf).unwrap();
            assert!(n > 0, "job ended before reaching boundary {b}: {seen}");
            seen += &String::from_utf8_lossy(&buf[..n]);
            assert!(t0.elapsed() < Duration::from_secs(300), "boundary {b} never reached");
        }
        kill9(&mut child);
        finish(&args);
        assert_same(&reference, &outcome(&out, &rep), &format!("killed at boundary {b}"));
        assert_no_unlisted_files(&job.join("store"));
        assert_no_temporaries(&[&job, &rep, dir.path()]);
    }

    // At random moments, repeatedly on the same job until it finishes on its own.
    let mut rng = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        rng
    };
    // The window the kills fall in starts at 3/4 of the reference's time and shrinks by a third
    // whenever a fresh job finishes before its first kill: the reference may have run under more
    // load (the other tests run beside it) than the rounds do, and the kills must land whatever
    // the load. (A resumed job finishing early is expected: it has less left to do.)
    let mut window_ms = (elapsed.as_millis().max(50) as u64) * 3 / 4;
    let mut all_kills = 0;
    for round in 0..8 {
        let (out, job, rep) = paths(dir.path(), &format!("r{round}"));
        let args = job_args(&scene, &out, &job, &rep);
        let mut kills = 0;
        for _ in 0..6 {
            let mut child = spawn(&args, None);
            std::thread::sleep(Duration::from_millis(next() % window_ms.max(1)));
            if child.try_wait().unwrap().is_some() {
                if kills == 0 {
                    window_ms = window_ms * 2 / 3;
                }
                break;
            }
            kill9(&mut child);
            kills += 1;
        }
        finish(&args);
        all_kills += kills;
        assert_same(
            &reference,
            &outcome(&out, &rep),
            &format!("round {round}, {kills} kills"),
        );
        assert_no_unlisted_files(&job.join("store"));
        assert_no_temporaries(&[&job, &rep, dir.path()]);
    }
    assert!(
        all_kills >= 8,
        "only {all_kills} random kills landed before the job finished"
    );
}

/// Run to the end with `--json`; the tasks found done.
fn resumed(args: &[String]) -> Vec<String> {
    let o = meshlight().args(args).arg("--json").output().unwrap();
    assert!(o.status.success(), "run failed: {}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    v["resumed"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_str().unwrap().to_string())
        .collect()
}

fn with(args: &[String], flag: &str, value: &str) -> Vec<String> {
    let mut a = args.to_vec();
    match a.iter().position(|x| x == flag) {
        Some(i) => a[i + 1] = value.into(),
        None => a.extend([flag.to_string(), value.to_string()]),
    }
    a
}

#[test]
fn a_changed_option_redoes_only_what_it_changes_and_writes_the_bytes_of_a_fresh_job() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let scene = small_scene(dir.path(), 1);
    // Fresh jobs, one per set of options.
    let fresh = |name: &str, changes: &[(&str, &str)]| {
        let (out, job, rep) = paths(dir.path(), name);
        let mut args = job_args(&scene, &out, &job, &rep);
        for (f, v) in changes {
            args = with(&args, f, v);
        }
        finish(&args);
        outcome(&out, &rep)
    };
    let at_09 = fresh("f09", &[]);
    let at_08 = fresh("f08", &[("--reduction", "0.8")]);
    let illum_08 = fresh("i08", &[("--reduction", "0.8"), ("--mode", "illumination")]);

    // One job run with each in turn.
    let (out, job, rep) = paths(dir.path(), "one");
    let args = job_args(&scene, &out, &job, &rep);
    assert_eq!(resumed(&args), Vec::<String>::new());
    assert_same(&at_09, &outcome(&out, &rep), "first run");
    // Another reduction: the proxy follows the reduction (ALGORITHM.md section 2), so only the import
    // is found done.
    let r = resumed(&with(&args, "--reduction", "0.8"));
    assert_eq!(r, ["import"], "{r:?}");
    assert_same(&at_08, &outcome(&out, &rep), "rerun with --reduction 0.8");
    // Another mode: the proxy and its importance are the same; the reductions are redone.
    let a = with(&with(&args, "--reduction", "0.8"), "--mode", "illumination");
    let r = resumed(&a);
    assert_eq!(r, ["import", "predecimate", "importance-g6"], "{r:?}");
    assert_same(&illum_08, &outcome(&out, &rep), "rerun with --mode illumination");
    // Back to the first options: every task is found done, and only the export is written again.
    let r = resumed(&args);
    assert_eq!(
        r,
        [
            "import",
            "predecimate",
            "importance-g1",
            "reduce",
            "importance-g3",
            "refine-1"
        ],
        "{r:?}"
    );
    assert_same(&at_09, &outcome(&out, &rep), "back to --reduction 0.9");
    assert_no_unlisted_files(&job.join("store"));

    // gc keeps what the last run used and removes the rest with its files.
    let s = Store::open(&job.join("store")).unwrap();
    let all: Vec<u32> = s.manifest().generations.iter().map(|g| g.id).collect();
    drop(s);
    let o = meshlight().args(["gc", "--json"]).arg(&job).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let kept: Vec<u64> = v["kept"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap())
        .collect();
    assert_eq!(kept, [0, 1, 2, 3, 4, 5]);
    assert!(v["bytes_freed"].as_u64().unwrap() > 0);
    let s = Store::open(&job.join("store")).unwrap();
    let left: Vec<u32> = s.manifest().generations.iter().map(|g| g.id).collect();
    assert_eq!(left, [0, 1, 2, 3, 4, 5]);
    assert!(all.len() > left.len(), "{all:?}");
    drop(s);
    assert_no_unlisted_files(&job.join("store"));
    let r = resumed(&args);
    assert!(
        r.contains(&"refine-1".to_string()) && r.contains(&"export".to_string()),
        "{r:?}"
    );
    assert_same(&at_09, &outcome(&out, &rep), "after gc");

    // The scene is what every result builds on: a changed scene file is refused by name.
    std::fs::write(&scene, [std::fs::read(&scene).unwrap(), vec![0u8; 4]].concat()).unwrap();
    let o = meshlight().args(&args).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("scene_bytes") && err.contains(&job.display().to_string()),
        "{err}"
    );
}

#[test]
fn reduce_splits_the_target_by_importance_and_refine_reduces_again() {
    let _serial = serial();
    use meshlight::job::{predecimate, reduce, refine};
    let dir = tempfile::tempdir().unwrap();
    let scene = small_scene(dir.path(), 1);
    let store = dir.path().join("store");
    meshlight::ingest::import(
        &scene,
        &store,
        &meshlight::ingest::ImportOptions {
            memory_limit: 1 << 30,
            force: false,
            quiet: true,
            allow_outside_paths: false,
        },
    )
    .unwrap();
    let mut st = Store::open_for_write(&store).unwrap();
    predecimate::run(
        &mut st,
        &predecimate::Options {
            target: predecimate::Target::Reduction(0.9),
            vertex_threshold: 100,
            memory_limit: 1 << 30,
            quiet: true,
        },
    )
    .unwrap();
    let opts = |mode, source| reduce::Options {
        target: predecimate::Target::Reduction(0.9),
        mode,
        weights: meshlight::importance::Weights::default(),
        source,
        vertex_threshold: 100,
        min_vertices: 4,
        cull_invisible: false,
        memory_limit: 1 << 30,
        quiet: true,
        stage: "reduce".into(),
        allow_untraced: false,
        known_floors: Vec::new(),
        reduce_emitters: false,
    };
    // Without importance there is nothing to drive the reduction: an error that says what to run.
    let err = reduce::run(&mut st, &opts(reduce::Mode::Full, None)).unwrap_err();
    assert_eq!(err.kind(), meshlight::error::Kind::Store, "{err}");
    assert!(
        matches!(err.hint(), Some(meshlight::error::Hint::GatherImportance(_))),
        "{err}"
    );

    let gather = meshlight::importance::GatherOptions {
        iterations: meshlight::importance::Iterations::Fixed(4),
        width: 64,
        height: 48,
        ..Default::default()
    };
    // The proxy is the one whole scene held in memory: a limit it cannot fit is refused up front.
    let err = meshlight::job::importance::check_memory(&st, Some(1), 1000).unwrap_err();
    assert_eq!(err.kind(), meshlight::error::Kind::Memory, "{err}");
    assert!(err.to_string().contains("generation 1"), "{err}");
    meshlight::job::importance::check_memory(&st, Some(1), 1 << 30).unwrap();
    // Importance on the proxy (generation 1) is generation 2, which drives the reduction by default.
    let imp = meshlight::job::importance::run(&mut st, Some(1), &gather, u64::MAX).unwrap();
    assert_eq!((imp.on, imp.generation), (1, 2));
    let full = reduce::run(&mut st, &opts(reduce::Mode::Full, None)).unwrap();
    assert_eq!(full.source, Some(2));
    // Naming the proxy's geometry (generation 1) finds the importance gathered on it.
    match reduce::params(&st, &opts(reduce::Mode::Full, Some(1))).unwrap() {
        meshlight::job::params::StageParams::Reduce(p) => assert_eq!(p.source, Some(2)),
        other => panic!("{other:?}"),
    }
    assert_eq!(full.totals.failed, 0);
    // Budgets sum to the target, and the meshes reach them (a seam collapse may land one below).
    assert_eq!(full.budget_total, full.target, "{:?}", full.budget_note);
    let reduced: u64 = full
        .meshes
        .iter()
        .filter(|m| m.budget_share > Some(0.0))
        .map(|m| m.vertices_after)
        .sum();
    assert!(
        reduced <= full.target && reduced + 3 >= full.target,
        "{reduced} of {}",
        full.target
    );
    let share: f64 = full.meshes.iter().filter_map(|m| m.budget_share).sum();
    assert!((share - 1.0).abs() < 1e-9, "{share}");
    let caster = |r: &reduce::Report| r.meshes.iter().find(|m| m.name == "caster").unwrap().vertices_after;

    let illum = reduce::run(&mut st, &opts(reduce::Mode::Illumination, Some(2))).unwrap();
    assert!(
        caster(&full) >= 2 * caster(&illum),
        "{} vs {}",
        caster(&full),
        caster(&illum)
    );
    // Geometric: the same reduction for every reducible mesh, no importance read.
    let geo = reduce::run(&mut st, &opts(reduce::Mode::Geometric, None)).unwrap();
    assert_eq!(geo.source, None);
    for m in geo.meshes.iter().filter(|m| m.vertices_before > 100) {
        assert_eq!(m.budget, (m.vertices_before as f64 * 0.1).ceil() as u64, "{}", m.name);
    }

    // A refinement pass on the latest generation (geometric) is refused; on a full one it gathers and
    // reduces from the originals again, with the same target.
    let ropts = refine::Options {
        passes: 1,
        gather,
        memory_limit: 1 << 30,
        quiet: true,
    };
    assert!(refine::run(&mut st, &ropts)
        .unwrap_err()
        .to_string()
        .contains("geometric"));
    let again = reduce::run(&mut st, &opts(reduce::Mode::Full, Some(2))).unwrap();
    let passes = refine::run(&mut st, &ropts).unwrap();
    assert_eq!(passes.len(), 1);
    let p = &passes[0];
    let pi = p.importance.as_ref().unwrap();
    assert_eq!(pi.on, again.generation);
    assert_eq!(p.reduce.source, Some(pi.generation));
    assert_eq!(p.reduce.target, again.target);
    drop(st);
    let s = Store::open(&store).unwrap();
    let g = s.generation(None).unwrap();
    assert_eq!((g.stage.as_str(), g.parent), ("refine", Some(0)));
    assert!(g.meshes.iter().all(|m| m.status == meshlight::store::MeshStatus::Ok));
    assert_no_unlisted_files(&store);
}

/// An OBJ of `n` small spheres in a row (each above the default vertex threshold).
pub(crate) fn many_spheres(dir: &Path, n: usize) -> PathBuf {
    use std::fmt::Write;
    let (rings, segments) = (10, 14);
    // Runs of four spheres share a material, so that an export resumed inside a run must know the
    // material in force (OBJ writes `usemtl` only where it changes).
    std::fs::write(
        dir.join("spheres.mtl"),
        "newmtl red\nKd 0.8 0.1 0.1\n\nnewmtl grey\nKd 0.5 0.5 0.5\n",
    )
    .unwrap();
    let mut s = String::from("mtllib spheres.mtl\n");
    let mut base = 1;
    for k in 0..n {
        let _ = writeln!(s, "o sphere{k}\nusemtl {}", ["red", "grey"][(k / 4) % 2]);
        let c = [(k % 8) as f32 * 2.5, (k / 8) as f32 * 2.5, 0.0];
        for r in 0..=rings {
            let th = std::f32::consts::PI * r as f32 / rings as f32;
            for q in 0..segments {
                let ph = std::f32::consts::TAU * q as f32 / segments as f32;
                let p = [th.sin() * ph.cos(), th.cos(), th.sin() * ph.sin()];
                let _ = writeln!(s, "v {} {} {}", c[0] + p[0], c[1] + p[1], c[2] + p[2]);
            }
        }
        for r in 0..rings {
            for q in 0..segments {
                let a = base + r * segments + q;
                let b = base + r * segments + (q + 1) % segments;
                let (c2, d) = (a + segments, b + segments);
                let _ = writeln!(s, "f {a} {c2} {d}\nf {a} {d} {b}");
            }
        }
        base += (rings + 1) * segments;
    }
    let p = dir.join("spheres.obj");
    std::fs::write(&p, s).unwrap();
    p
}

#[test]
fn a_stage_killed_midway_redoes_only_the_meshes_it_had_not_committed() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let n = 48;
    let scene = many_spheres(dir.path(), n);
    let args = |out: &Path, job: &Path| -> Vec<String> {
        let s = |p: &Path| p.to_string_lossy().into_owned();
        [
            "run",
            &s(&scene),
            &s(out),
            "--job",
            &s(job),
            "--reduction",
            "0.5",
            "--iterations",
            "2",
            "--width",
            "32",
            "--height",
            "24",
            "--quiet",
        ]
        .map(String::from)
        .to_vec()
    };
    let (out, job, _) = paths(dir.path(), "ref");
    finish(&args(&out, &job));
    let reference = std::fs::read(&out).unwrap();
    for stage in ["predecimate", "reduce"] {
        let (out, job, _) = paths(dir.path(), stage);
        let a = args(&out, &job);
        kill_at(&a, &format!("{stage}-batch"));
        // The store holds the stage's generation in progress: the first batch committed, the rest pending.
        let s = Store::open(&job.join("store")).unwrap();
        let g = s.manifest().generations.iter().find(|g| g.stage == stage).unwrap();
        assert!(g.in_progress(), "{stage}");
        assert!(
            s.generation(None).unwrap().id != g.id,
            "{stage}: an unfinished generation is latest"
        );
        let committed = g
            .meshes
            .iter()
            .filter(|m| m.status != meshlight::store::MeshStatus::Pending)
            .count();
        assert!(
            (n / 16..n).contains(&committed),
            "{stage}: {committed} of {n} committed"
        );
        drop(s);
        // The resumed run redoes the others only, and writes the same bytes.
        let o = meshlight().args(&a).arg("--json").output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let meshes = v[stage]["meshes"].as_array().unwrap();
        let resumed = meshes
            .iter()
            .filter(|m| m["stop"] == meshlight::job::predecimate::RESUMED)
            .count();
        assert_eq!(resumed, committed, "{stage}");
        assert_eq!(meshes.len() - resumed, n - committed, "{stage}");
        assert!(
            std::fs::read(&out).unwrap() == reference,
            "{stage}: the resumed output differs"
        );
        assert_no_unlisted_files(&job.join("store"));
    }
}

/// Start `args` with the job pausing at `boundary`, wait until it says so, and kill it there.
pub(crate) fn kill_at(args: &[String], boundary: &str) {
    let mut child = spawn(args, Some(boundary));
    let mut stderr = child.stderr.take().unwrap();
    let mut seen = String::new();
    while !seen.contains("paused at") {
        let mut buf = [0u8; 256];
        let k = std::io::Read::read(&mut stderr, &mut buf).unwrap();
        assert!(k > 0, "the job ended before {boundary}: {seen}");
        seen += &String::from_utf8_lossy(&buf[..k]);
    }
    kill9(&mut child);
}

#[test]
fn an_export_killed_midway_writes_only_the_meshes_it_had_not_committed() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let n = 48;
    let scene = many_spheres(dir.path(), n);
    let job = dir.path().join("job");
    let s = |p: &Path| p.to_string_lossy().into_owned();
    let args = |out: &Path| -> Vec<String> {
        let quick = ["--iterations", "2", "--width", "32", "--height", "24", "--quiet"];
        let mut a = vec!["run".into(), s(&scene), s(out), "--job".into(), s(&job)];
        a.extend(quick.map(String::from));
        a
    };
    for ext in ["glb", "gltf", "obj", "ply"] {
        // One job: a run to another output exports again and does nothing else.
        let reference = dir.path().join(format!("ref.{ext}"));
        finish(&args(&reference));
        let out = dir.path().join(format!("out.{ext}"));
        kill_at(&args(&out), "export-batch");
        // The streamed file is left as `.NAME.partial` with its progress record in the job.
        let streamed = if ext == "gltf" {
            out.with_extension("bin")
        } else {
            out.clone()
        };
        let partial = meshlight::export::resume::partial_name(&streamed);
        assert!(partial.is_file(), "{ext}: no {}", partial.display());
        assert!(!out.exists(), "{ext}: the output exists before the export finished");
        let record: serde_json::Value =
            serde_json::from_slice(&std::fs::read(job.join(meshlight::export::resume::RECORD)).unwrap()).unwrap();
        let committed = record["checkpoint"]["units"].as_u64().unwrap();
        let total = record["units_total"].as_u64().unwrap();
        assert_eq!(total, if ext == "ply" { 2 * n as u64 } else { n as u64 }, "{ext}");
        assert!(
            (total / 16..total).contains(&committed),
            "{ext}: {committed} of {total}"
        );
        // The resumed export writes only the steps after the checkpoint, and the same bytes.
        let o = meshlight().args(args(&out)).arg("--json").output().unwrap();
        assert!(o.status.success(), "{ext}: {}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["export"]["resumed_units"].as_u64(), Some(committed), "{ext}");
        // Every task before the export was found done.
        assert!(
            v["reduce"].is_null() && v["predecimate"].is_null(),
            "{ext}: {}",
            v["resumed"]
        );
        // The same bytes, but for the name of the file beside it (`.bin`, `.mtl`) that a .gltf or .obj names.
        let expected = String::from_utf8_lossy(&std::fs::read(&reference).unwrap()).replace("ref.", "out.");
        let got = std::fs::read(&out).unwrap();
        match ext {
            "gltf" | "obj" => assert!(got == expected.as_bytes(), "{ext}: output differs"),
            _ => assert!(got == std::fs::read(&reference).unwrap(), "{ext}: output differs"),
        }
        if ext == "gltf" {
            assert!(std::fs::read(&streamed).unwrap() == std::fs::read(reference.with_extension("bin")).unwrap());
        }
        assert!(
            !partial.exists() && !job.join(meshlight::export::resume::RECORD).exists(),
            "{ext}"
        );
    }
    // Killed after the partial file was created and before its first commit (seen in CI as a random
    // kill): the next run knows the file as its own, starts it again, and writes the same bytes.
    let out = dir.path().join("early.glb");
    kill_at(&args(&out), "export-partial");
    let partial = meshlight::export::resume::partial_name(&out);
    assert!(partial.is_file());
    let o = meshlight().args(args(&out)).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(std::fs::read(&out).unwrap() == std::fs::read(dir.path().join("ref.glb")).unwrap());
    assert!(!partial.exists());
    // An export abandoned midway: `meshlight gc` removes its partial file and record.
    let out = dir.path().join("abandoned.glb");
    kill_at(&args(&out), "export-batch");
    let partial = meshlight::export::resume::partial_name(&out);
    assert!(partial.is_file());
    let o = meshlight().arg("gc").arg(&job).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!partial.exists() && !job.join(meshlight::export::resume::RECORD).exists());
    // A `.NAME.partial` that no record of the job names is a user's: refused, and left as it is.
    let out = dir.path().join("mine.glb");
    let theirs = meshlight::export::resume::partial_name(&out);
    std::fs::write(&theirs, b"not ours").unwrap();
    let o = meshlight().args(args(&out)).output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("is not an export of this job in progress"));
    assert_eq!(std::fs::read(&theirs).unwrap(), b"not ours");
    assert!(!out.exists());
}

#[test]
fn with_a_fixed_proxy_reduction_another_reduction_reuses_the_proxy_and_its_importance() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let scene = small_scene(dir.path(), 1);
    let (out, job, rep) = paths(dir.path(), "fresh");
    let fresh = with(
        &with(&job_args(&scene, &out, &job, &rep), "--reduction", "0.8"),
        "--proxy-reduction",
        "0.9",
    );
    finish(&fresh);
    let want = outcome(&out, &rep);
    let (out, job, rep) = paths(dir.path(), "rerun");
    let args = with(&job_args(&scene, &out, &job, &rep), "--proxy-reduction", "0.9");
    assert_eq!(resumed(&args), Vec::<String>::new());
    let r = resumed(&with(&args, "--reduction", "0.8"));
    assert_eq!(r, ["import", "predecimate", "importance-g1"], "{r:?}");
    assert_same(&want, &outcome(&out, &rep), "rerun with --reduction 0.8");
    // The pinned proxy at the reduction it follows by default is the same proxy, and the same result.
    let (out2, job2, rep2) = paths(dir.path(), "default");
    finish(&job_args(&scene, &out2, &job2, &rep2));
    let r = resumed(&args);
    assert!(r.contains(&"refine-1".to_string()), "{r:?}");
    assert_same(
        &outcome(&out2, &rep2),
        &outcome(&out, &rep),
        "--proxy-reduction 0.9 at --reduction 0.9",
    );
    let o = meshlight()
        .args(with(&args, "--proxy-reduction", "1"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--proxy-reduction"));
}
