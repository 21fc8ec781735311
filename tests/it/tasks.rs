//! A job run as tasks by an engine (`meshlight task JOB next | NAME [--shard K/N]`): the same output
//! bytes as a local run, shards of one stage running at once on one store, tasks killed at random (and
//! the committer too) with the store verifying throughout and nothing of theirs left at the end, and a
//! task run again doing nothing.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use super::job::{
    assert_no_temporaries, assert_no_unlisted_files, assert_same, finish, job_args, kill9, many_spheres, meshlight,
    outcome, paths, serial, small_scene,
};

fn s(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

/// Shards the chaos killed while they ran.
static KILLED: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// A small xorshift: the kills' moments, reproducible.
pub(crate) struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
}

fn task(job: &Path) -> Command {
    let mut c = meshlight();
    c.arg("--quiet").arg("task").arg(job);
    c
}

/// `meshlight task JOB next`: the next task and whether it is for shards; None when the job is done.
fn next(job: &Path) -> Option<(String, bool)> {
    let o = task(job).arg("next").output().unwrap();
    assert!(o.status.success(), "next: {}", String::from_utf8_lossy(&o.stderr));
    let line = String::from_utf8_lossy(&o.stdout).trim().to_string();
    let mut words = line.split_whitespace();
    let name = words.next().unwrap().to_string();
    (name != "done").then(|| (name, words.next() == Some("shards")))
}

/// `info --verify` of the store passes (run while tasks write into it).
fn assert_verifies(store: &Path, when: &str) {
    let o = meshlight().arg("info").arg(store).arg("--verify").output().unwrap();
    assert!(
        o.status.success(),
        "{when}: the store does not verify: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// No task record is left in the store's generation folders, nor an attempt folder that holds nothing
/// (the attempts whose meshes were folded hold listed files: [`assert_no_unlisted_files`]).
pub(crate) fn assert_no_task_files(store: &Path) {
    for g in std::fs::read_dir(store).unwrap().flatten() {
        if !g.path().is_dir() {
            continue;
        }
        for f in std::fs::read_dir(g.path()).unwrap().flatten() {
            let name = f.file_name().to_string_lossy().into_owned();
            assert!(!name.contains(".task"), "{}: left {name}", g.path().display());
            if f.path().is_dir() {
                assert!(
                    std::fs::read_dir(f.path()).unwrap().next().is_some(),
                    "{}: left the empty attempt folder {name}",
                    g.path().display()
                );
            }
        }
    }
}

fn spawn_shard(job: &Path, name: &str, k: u32, n: u32) -> Child {
    task(job)
        .arg(name)
        .arg("--shard")
        .arg(format!("{k}/{n}"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Drive the job in `job` to its end as an engine would: `next`, then what it names, a per-mesh task's
/// `shards` shards all at once. With `chaos`, shards (and now and then the committer) are killed at
/// random moments and run again, as an engine retries them, and the store must verify after each kill.
/// Returns the tasks run, in order.
pub(crate) fn drive(job: &Path, shards: u32, mut chaos: Option<&mut Rng>) -> Vec<String> {
    let store = job.join("store");
    let mut done = Vec::new();
    for _ in 0..64 {
        if let Some(rng) = chaos.as_deref_mut() {
            if rng.next() % 4 == 0 && store.join("MANIFEST").exists() {
                // The committer killed at a random moment: its next run goes on.
                let mut c = task(job)
                    .arg("next")
                    .stdout(Stdio::null())
                    .stderr(Stdio::null())
                    .spawn()
                    .unwrap();
                std::thread::sleep(Duration::from_millis(rng.next() % 60));
                kill9(&mut c);
                assert_verifies(&store, "after the committer was killed");
            }
        }
        let Some((name, sharded)) = next(job) else {
            return done;
        };
        done.push(name.clone());
        if !sharded {
            let o = task(job).arg(&name).output().unwrap();
            assert!(o.status.success(), "{name}: {}", String::from_utf8_lossy(&o.stderr));
            continue;
        }
        let mut todo: Vec<u32> = (0..shards).collect();
        let mut rounds = 0;
        while !todo.is_empty() {
            rounds += 1;
            assert!(rounds < 50, "{name}: shards {todo:?} never finish");
            let mut running: Vec<(u32, Child)> =
                todo.iter().map(|&k| (k, spawn_shard(job, &name, k, shards))).collect();
            if let Some(rng) = chaos.as_deref_mut() {
                // A reader beside the writers sees a whole store. It runs beside them while they are
                // killed: waiting for it first let the shards finish before the kills (a run where only
                // two of them landed).
                let reader = meshlight()
                    .arg("info")
                    .arg(&store)
                    .arg("--verify")
                    .stdout(Stdio::null())
                    .stderr(Stdio::piped())
                    .spawn();
                std::thread::sleep(Duration::from_millis(rng.next() % 20));
                for (_, c) in running.iter_mut() {
                    if rng.next() % 2 == 0 {
                        kill9(c);
                    }
                }
                let o = reader.and_then(Child::wait_with_output).unwrap();
                assert!(
                    o.status.success(),
                    "while shards of {name} ran: the store does not verify: {}",
                    String::from_utf8_lossy(&o.stderr)
                );
            }
            todo.clear();
            for (k, mut c) in running {
                let status = c.wait().unwrap();
                if !status.success() {
                    let mut err = String::new();
                    if let Some(mut e) = c.stderr.take() {
                        let _ = std::io::Read::read_to_string(&mut e, &mut err);
                    }
                    // Killed (by the chaos): run again. Any other failure is the test's.
                    assert!(
                        std::os::unix::process::ExitStatusExt::signal(&status).is_some(),
                        "{name} shard {k}/{shards} failed: {err}"
                    );
                    todo.push(k);
                    KILLED.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            }
            if chaos.is_some() {
                assert_verifies(&store, &format!("after shards of {name} were killed"));
            }
        }
    }
    panic!("the job never finished: {done:?}");
}

/// Plan the job of `args` (a `run` command line) for an engine.
fn plan(args: &[String]) {
    let o = meshlight()
        .args(args)
        .args(["--executor", "external"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn a_job_run_as_tasks_in_shards_writes_the_bytes_of_a_local_run() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let scene = small_scene(dir.path(), 1);
    let (out, job, rep) = paths(dir.path(), "local");
    let local_args = job_args(&scene, &out, &job, &rep);
    finish(&local_args);
    let reference = outcome(&out, &rep);

    for shards in [1, 3] {
        let (out, job, rep) = paths(dir.path(), &format!("tasks{shards}"));
        let args = job_args(&scene, &out, &job, &rep);
        plan(&args);
        // Planning runs nothing: no store yet, and the first task is the import.
        assert!(!job.join("store").exists());
        let ran = drive(&job, shards, None);
        assert_eq!(
            ran,
            [
                "import",
                "predecimate",
                "importance-g1",
                "reduce",
                "importance-g3",
                "refine-1",
                "export"
            ],
            "{shards} shards"
        );
        assert_same(&reference, &outcome(&out, &rep), &format!("{shards} shards"));
        let store = job.join("store");
        assert_no_unlisted_files(&store);
        assert_no_task_files(&store);
        assert_no_temporaries(&[&job, &rep]);
        assert_verifies(&store, "at the end");
        // Every task run again does nothing: the manifest is not written again.
        let manifest = std::fs::read(store.join("MANIFEST")).unwrap();
        for (name, shard) in [("predecimate", Some("0/3")), ("reduce", Some("2/3")), ("export", None)] {
            let mut c = task(&job);
            c.arg(name);
            if let Some(k) = shard {
                c.args(["--shard", k]);
            }
            let o = c.output().unwrap();
            assert!(
                o.status.success(),
                "{name} again: {}",
                String::from_utf8_lossy(&o.stderr)
            );
        }
        assert!(next(&job).is_none());
        assert!(
            std::fs::read(store.join("MANIFEST")).unwrap() == manifest,
            "a task run again changed the store"
        );
        assert_same(&reference, &outcome(&out, &rep), "tasks run again");
    }
}

#[test]
fn tasks_out_of_order_or_of_no_stage_are_refused_and_a_shard_needs_its_stage_prepared() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let scene = small_scene(dir.path(), 1);
    let (out, job, rep) = paths(dir.path(), "tasks");
    let args = job_args(&scene, &out, &job, &rep);
    // Not a job yet.
    let o = task(&job).arg("next").output().unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("plan.json"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    plan(&args);
    let refused = |t: &str, shard: Option<&str>, says: &str| {
        let mut c = task(&job);
        c.arg(t);
        if let Some(k) = shard {
            c.args(["--shard", k]);
        }
        let o = c.output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(!o.status.success() && err.contains(says), "{t}: {err}");
    };
    refused("predecimate", Some("0/2"), "not imported");
    // Inside a Slurm allocation that grants less than the job's memory limit (1 MiB against the plan's).
    let o = task(&job).arg("next").env("SLURM_MEM_PER_NODE", "1").output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success() && err.contains("ask for --mem="), "{err}");
    assert_eq!(next(&job), Some(("import".into(), false)));
    let o = task(&job).arg("import").output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The import is done; the pre-decimation is not prepared until `next` says so.
    refused("predecimate", Some("0/2"), "not prepared");
    refused("export", None, "'predecimate' before it is not done");
    refused("no-such-task", None, "not done");
    refused("predecimate", Some("2/2"), "K must be below N");
    assert_eq!(next(&job), Some(("predecimate".into(), true)));
    refused("importance-g1", Some("0/2"), "not done");
    // A per-mesh task run whole, without shards, is the local stage.
    let o = task(&job).arg("predecimate").output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    refused("importance-g1", Some("0/2"), "one task: run it without --shard");
    assert_eq!(next(&job), Some(("importance-g1".into(), false)));
}

#[test]
fn tasks_and_their_committer_killed_at_random_leave_a_verifying_store_and_the_same_output() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let n = 40;
    let scene = many_spheres(dir.path(), n);
    let args = |out: &Path, job: &Path| -> Vec<String> {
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
    let (out, job, _) = paths(dir.path(), "local");
    finish(&args(&out, &job));
    let reference = std::fs::read(&out).unwrap();

    let mut rng = Rng(0x2545_f491_4f6c_dd1d);
    let killed = KILLED.load(std::sync::atomic::Ordering::Relaxed);
    for round in 0..3 {
        let (out, job, _) = paths(dir.path(), &format!("chaos{round}"));
        let a = args(&out, &job);
        plan(&a);
        drive(&job, 4, Some(&mut rng));
        assert!(
            std::fs::read(&out).unwrap() == reference,
            "round {round}: the output differs"
        );
        let store = job.join("store");
        assert_no_unlisted_files(&store);
        assert_no_task_files(&store);
        assert_verifies(&store, "at the end");
    }
    // The kills must land: shards killed while they ran, and retried.
    let landed = KILLED.load(std::sync::atomic::Ordering::Relaxed) - killed;
    eprintln!("{landed} shards killed while they ran");
    assert!(landed >= 3, "only {landed} kills landed");
}

#[test]
fn a_shard_killed_after_a_batch_is_retried_from_its_record_to_the_same_bytes() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let n = 32;
    let scene = many_spheres(dir.path(), n);
    let (out, job, _) = paths(dir.path(), "local");
    let local: Vec<String> = [
        "run",
        &s(&scene),
        &s(&out),
        "--job",
        &s(&job),
        "--mode",
        "geometric",
        "--quiet",
    ]
    .map(String::from)
    .to_vec();
    finish(&local);
    let reference = std::fs::read(&out).unwrap();

    let (out, job, _) = paths(dir.path(), "tasks");
    plan(
        &[
            "run",
            &s(&scene),
            &s(&out),
            "--job",
            &s(&job),
            "--mode",
            "geometric",
            "--quiet",
        ]
        .map(String::from),
    );
    assert_eq!(next(&job), Some(("import".into(), false)));
    assert!(task(&job).arg("import").status().unwrap().success());
    assert_eq!(next(&job), Some(("predecimate".into(), true)));
    // Shard 0 of 2 stops after its first batch's record, and is killed there.
    let mut c = task(&job)
        .args(["predecimate", "--shard", "0/2"])
        .env(meshlight::job::run::PAUSE_AT, "predecimate-batch")
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = c.stderr.take().unwrap();
    let mut seen = String::new();
    while !seen.contains("paused at") {
        let mut buf = [0u8; 256];
        let k = std::io::Read::read(&mut err, &mut buf).unwrap();
        assert!(k > 0, "the shard ended before its first batch: {seen}");
        seen += &String::from_utf8_lossy(&buf[..k]);
    }
    kill9(&mut c);
    // Its record lists what it finished; the retry takes those meshes as done and does the rest.
    let records = task_records(&job.join("store"));
    assert_eq!(records.len(), 1, "{records:?}");
    let o = task(&job)
        .args(["--json", "predecimate", "--shard", "0/2"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let meshes = v["predecimate"]["meshes"].as_array().unwrap();
    let resumed = meshes
        .iter()
        .filter(|m| m["stop"] == meshlight::job::predecimate::RESUMED)
        .count();
    assert!(
        resumed >= 1 && resumed < meshes.len(),
        "{resumed} of {} resumed",
        meshes.len()
    );
    assert_eq!(task_records(&job.join("store")).len(), 2);
    assert!(task(&job)
        .args(["predecimate", "--shard", "1/2"])
        .status()
        .unwrap()
        .success());
    drive(&job, 2, None);
    assert!(std::fs::read(&out).unwrap() == reference, "the output differs");
    assert_no_unlisted_files(&job.join("store"));
    assert_no_task_files(&job.join("store"));
}

/// The task records in the store's generation folders.
fn task_records(store: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for g in std::fs::read_dir(store).unwrap().flatten() {
        if g.path().is_dir() {
            for f in std::fs::read_dir(g.path()).unwrap().flatten() {
                if f.file_name().to_string_lossy().ends_with(".task") {
                    out.push(f.path());
                }
            }
        }
    }
    out
}
