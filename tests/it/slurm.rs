//! `meshlight run --executor slurm` on a real single-node Slurm cluster of the test's own (munged,
//! slurmctld and slurmd on localhost, started by `tools/slurm-cluster.sh`; root and Debian's slurm-wlm
//! and munge, which `tools/test.sh` installs): the figure-1 scene and a 200-mesh scene in 8 shards
//! give the bytes of a local run, also with one array element cancelled (`scancel`) or its process
//! killed (`kill -9`) in the middle of the reduction, and nothing of theirs is left in the store.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use super::job::{assert_no_unlisted_files, finish, many_spheres, meshlight, paths, serial, small_scene};
use super::tasks::assert_no_task_files;

/// A private cluster, stopped when dropped.
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
}

impl Cluster {
    fn start(dir: &Path) -> Cluster {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/slurm-cluster.sh");
        let dir = dir.join("slurm");
        let o = Command::new(&script).arg("start").arg(&dir).output().unwrap();
        assert!(
            o.status.success(),
            "the test's Slurm cluster did not start (tools/test.sh installs Slurm; it needs root): {}",
            String::from_utf8_lossy(&o.stderr)
        );
        Cluster {
            conf: dir.join("slurm.conf"),
            dir,
        }
    }

    fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/slurm-cluster.sh");
        let _ = Command::new(script).arg("stop").arg(&self.dir).status();
    }
}

fn s(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

/// The run command line of a small job on `scene` (geometric for the many-mesh scene: its point is the
/// sharding, not the importance).
fn args(scene: &Path, out: &Path, job: &Path, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = [
        "run",
        &s(scene),
        &s(out),
        "--job",
        &s(job),
        "--iterations",
        "2",
        "--width",
        "48",
    ]
    .map(String::from)
    .to_vec();
    a.extend(["--height", "32", "--memory-limit", "1GiB", "--quiet"].map(String::from));
    a.extend(extra.iter().map(|x| x.to_string()));
    a
}

fn slurm_run(cluster: &Cluster, a: &[String]) -> Child {
    slurm_command(cluster, a).spawn().unwrap()
}

/// [`slurm_run`] with one reduce shard stopping after its first batch's record, in the middle of the
/// stage, once (`marker` remembers that it did).
fn slurm_run_paused(cluster: &Cluster, a: &[String], marker: &Path) -> Child {
    slurm_command(cluster, a)
        .env(meshlight::job::run::PAUSE_AT, "reduce-batch")
        .env(meshlight::job::PAUSE_ONCE, marker)
        .spawn()
        .unwrap()
}

fn slurm_command(cluster: &Cluster, a: &[String]) -> Command {
    let mut c = meshlight();
    c.args(a)
        .args(["--executor", "slurm", "--tasks", "8"])
        .env("SLURM_CONF", &cluster.conf)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

/// Cancel the array element that wrote the Slurm log `log` (its job id is in the name:
/// `reduce-ARRAY_INDEX.out`).
fn scancel_element(cluster: &Cluster, log: &str) {
    let id = log.trim_start_matches("reduce-").trim_end_matches(".out");
    let o = cluster.command("scancel").arg(id).output().unwrap();
    assert!(
        o.status.success(),
        "scancel {id}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The output of a local run of `scene` with `extra` (the job named `name`).
fn local_output(dir: &Path, name: &str, scene: &Path, extra: &[&str]) -> Vec<u8> {
    let (out, job, _) = paths(dir, name);
    finish(&args(scene, &out, &job, extra));
    std::fs::read(&out).unwrap()
}

/// A finished job: its output is `reference`, and its store holds no unlisted file or task record.
fn assert_finished_as(out: &Path, job: &Path, reference: &[u8], what: &str) {
    assert!(
        std::fs::read(out).unwrap() == reference,
        "{what}: the output differs from the local run's"
    );
    assert_no_unlisted_files(&job.join("store"));
    assert_no_task_files(&job.join("store"));
}

fn wait_ok(mut c: Child, what: &str) {
    let status = c.wait().unwrap();
    let mut err = String::new();
    if let Some(mut e) = c.stderr.take() {
        let _ = std::io::Read::read_to_string(&mut e, &mut err);
    }
    assert!(status.success(), "{what}: {err}");
}

/// The names of the job's Slurm logs that start with `prefix`.
fn logs_of(job: &Path, prefix: &str) -> Vec<String> {
    std::fs::read_dir(job.join("slurm"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|l| l.starts_with(prefix))
        .collect()
}

#[test]
fn slurm_job_arrays_write_the_bytes_of_a_local_run() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let cluster = Cluster::start(dir.path());
    let figure1 = small_scene(dir.path(), 1);
    let spheres = many_spheres(dir.path(), 200);
    for (scene, extra) in [
        (&figure1, &["--passes", "1"][..]),
        (&spheres, &["--mode", "geometric"][..]),
    ] {
        let name = scene.file_stem().unwrap().to_string_lossy().into_owned();
        let reference = local_output(dir.path(), &format!("{name}-local"), scene, extra);
        let (out, job, _) = paths(dir.path(), &format!("{name}-slurm"));
        wait_ok(slurm_run(&cluster, &args(scene, &out, &job, extra)), &name);
        assert_finished_as(&out, &job, &reference, &name);
        // The per-mesh stages ran as arrays of 8 (fewer elements where a stage has fewer meshes).
        let logs = logs_of(&job, "");
        let reduce = logs_of(&job, "reduce-").len();
        // The figure-1 scene's floor is under the vertex threshold: kept as it is by the committer, so
        // two of its three meshes go to shards.
        let expected = if name == "spheres" { 8 } else { 2 };
        assert_eq!(reduce, expected, "{name}: {logs:?}");
    }
}

#[test]
fn a_shard_cancelled_or_killed_in_the_reduction_is_run_again_to_the_same_bytes() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let cluster = Cluster::start(dir.path());
    let scene = many_spheres(dir.path(), 200);
    let extra = ["--mode", "geometric"];
    let reference = local_output(dir.path(), "local", &scene, &extra);

    for how in ["scancel", "kill -9"] {
        let run = how.replace(' ', "");
        let (out, job, _) = paths(dir.path(), &run);
        let marker = dir.path().join(format!("{run}.paused"));
        let coordinator = slurm_run_paused(&cluster, &args(&scene, &out, &job, &extra), &marker);
        let (log, pid) = paused(&job.join("slurm"));
        if how == "scancel" {
            scancel_element(&cluster, &log);
        } else {
            unsafe {
                libc::kill(pid, libc::SIGKILL);
            }
        }
        wait_ok(coordinator, how);
        assert_finished_as(&out, &job, &reference, how);
        // The shard ran twice: the element stopped, and the one submitted again.
        assert_eq!(logs_of(&job, "reduce-").len(), 9, "{how}");
    }
}

/// The reduce log that says its task paused, and the task's pid.
fn paused(logs: &Path) -> (String, i32) {
    let t0 = Instant::now();
    loop {
        assert!(t0.elapsed() < Duration::from_secs(180), "no reduce task paused");
        if let Ok(rd) = std::fs::read_dir(logs) {
            for e in rd.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if !name.starts_with("reduce-") {
                    continue;
                }
                let text = std::fs::read_to_string(e.path()).unwrap_or_default();
                if let Some(at) = text.find("(pid ") {
                    let pid: String = text[at + 5..].chars().take_while(|c| c.is_ascii_digit()).collect();
                    return (name, pid.parse().unwrap());
                }
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn a_task_that_fails_for_its_data_is_reported_with_its_mesh_not_retried_forever() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let cluster = Cluster::start(dir.path());
    let scene = small_scene(dir.path(), 1);
    let (out, job, _) = paths(dir.path(), "bad");
    let a = args(&scene, &out, &job, &[]);
    // Imported, then one original damaged: its pre-decimation fails, and the export refuses the result.
    let o = meshlight().args(&a).args(["--executor", "external"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = meshlight()
        .args(["-q", "task"])
        .arg(&job)
        .arg("import")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let store = meshlight::store::Store::open(&job.join("store")).unwrap();
    let rel = store.generation(Some(0)).unwrap().meshes[2].geometry.clone().unwrap();
    let loc = store.locate(&rel).unwrap();
    drop(store);
    let range = loc.range_in_file().unwrap();
    let mut bytes = std::fs::read(&loc.path).unwrap();
    bytes[(range.start + range.end) as usize / 2] ^= 0xff;
    std::fs::write(&loc.path, bytes).unwrap();
    let c = slurm_run(&cluster, &a);
    let o = c.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("task 'export' failed on Slurm") && err.contains("'caster'"),
        "{err}"
    );
    // The per-mesh stages ran once each: the failed mesh is a result, not a task to retry.
    let logs = logs_of(&job, "");
    assert_eq!(
        logs.iter().filter(|l| l.starts_with("predecimate-")).count(),
        2,
        "{logs:?}"
    );
    assert_eq!(logs.iter().filter(|l| l.starts_with("export-")).count(), 2, "{logs:?}");
    assert!(!out.exists());
}

#[test]
fn a_killed_coordinator_run_again_waits_for_its_jobs_and_finishes_the_same() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let cluster = Cluster::start(dir.path());
    let scene = many_spheres(dir.path(), 64);
    let extra = ["--mode", "geometric"];
    let reference = local_output(dir.path(), "local", &scene, &extra);

    let (out, job, _) = paths(dir.path(), "killed");
    let a = args(&scene, &out, &job, &extra);
    let mut first = slurm_run_paused(&cluster, &a, &dir.path().join("paused"));
    let (log, _) = paused(&job.join("slurm"));
    super::job::kill9(&mut first);
    // Run again while the first one's array still runs (one element paused in it): it waits for that
    // array before committing anything, then goes on when the element is cancelled.
    let second = slurm_run(&cluster, &a);
    std::thread::sleep(Duration::from_secs(3));
    let reduce_logs = || logs_of(&job, "reduce-").len();
    assert_eq!(
        reduce_logs(),
        8,
        "the second coordinator submitted while the first one's array ran"
    );
    scancel_element(&cluster, &log);
    wait_ok(second, "the second coordinator");
    assert_finished_as(&out, &job, &reference, "the second coordinator");
    assert!(!job.join("slurm/submitted").exists());
    assert_eq!(reduce_logs(), 9, "only the cancelled shard ran again");
}
