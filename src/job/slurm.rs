//! `meshlight run --executor slurm`: the job's tasks ([`super::tasks`]) as Slurm jobs, with the job
//! folder (store, plan, output) on storage every node sees at the same path.
//!
//! This process is the committer: it runs `next` here ([`Drive::Next`]: fold what the tasks recorded,
//! do what needs no decimation, prepare the next stage), submits what `next` names with `sbatch` (one
//! job for a task, a job array of `--tasks` elements for a per-mesh task, each element `meshlight task
//! JOB NAME --shard $SLURM_ARRAY_TASK_ID/N`), waits for it, and goes on. The chain is not submitted at
//! once with `--dependency`: what follows a stage is known only once its tasks are committed (a
//! reduction may need another round, a stage may be finished by the committer alone), and the committer
//! is not a compute job. Elements are `--requeue`d by Slurm when a node is lost; an element cancelled or
//! killed leaves its shard's meshes pending, and the next `next` names the stage again: only the shards
//! still holding pending meshes are submitted again, and a stage whose shards keep failing without
//! progress is an error naming its logs. A killed coordinator is run again: it first waits for the jobs
//! its predecessor submitted (`JOB/slurm/submitted`).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use super::run::{drive, Drive, Driven, JobReport, Options};
use super::tasks::assign;
use crate::error::{Error, IoContext, Result};
use crate::store::Store;
use crate::util::slurm_mem_mib;
use crate::util::Progress;

/// How the job's tasks are submitted.
#[derive(Clone, Debug, Default)]
pub struct SlurmOptions {
    /// Shards of each per-mesh stage (array elements).
    pub tasks: u32,
    pub partition: Option<String>,
    /// More `sbatch` options, as one shell word list (`--slurm-args "--time=1:00:00 --qos=low"`).
    pub args: String,
}

/// Stages submitted again without their pending meshes going down, before the job fails.
const MAX_FRUITLESS: u32 = 2;

/// Run the job on Slurm; returns the job's report (as a local run that finds every task done).
pub fn run(opts: &Options, slurm: &SlurmOptions) -> Result<JobReport> {
    let extra = shlex::split(&slurm.args)
        .ok_or_else(|| Error::usage(format!("--slurm-args '{}': unbalanced quotes", slurm.args)))?;
    let started = std::time::Instant::now();
    let tasks = slurm.tasks.max(1);
    let exe = std::env::current_exe().map_err(|e| Error::io(Path::new("meshlight"), e))?;
    let (job, lock, _) = super::run::plan_job(opts)?;
    drop(lock);
    let logs = logs(&job);
    std::fs::create_dir_all(&logs).at(&logs)?;
    let submitted = logs.join("submitted");
    // The jobs a killed coordinator submitted run on: wait for them before committing anything.
    if let Ok(id) = std::fs::read_to_string(&submitted) {
        wait(id.trim(), "the jobs an earlier run submitted", None, opts.quiet)?;
    }
    let mut fruitless = (String::new(), u64::MAX, 0u32);
    let mut last_log = PathBuf::new();
    let timing = |what: &str, t: std::time::Instant| {
        if !opts.quiet {
            eprintln!("meshlight: slurm: {what} in {:.2} s", t.elapsed().as_secs_f64());
        }
    };
    loop {
        let t_next = std::time::Instant::now();
        let next = match drive(opts, Drive::Next)? {
            Driven::Next(n) => n,
            Driven::Ran(_) => return Err(Error::internal("the committer ran a task")),
        };
        timing("committed", t_next);
        let Some(name) = next.task else { break };
        let t_task = std::time::Instant::now();
        let mut sbatch = Command::new("sbatch");
        sbatch
            .arg("--parsable")
            .arg(format!("--job-name=meshlight-{name}"))
            .arg("--requeue")
            .arg(format!("--mem={}M", slurm_mem_mib(opts.memory_limit)));
        if let Some(p) = &slurm.partition {
            sbatch.arg(format!("--partition={p}"));
        }
        let mut line = vec![
            quote(&exe.to_string_lossy())?,
            // The log keeps the task's report (its meshes and their times), not its progress bars.
            "--quiet".into(),
            "--json".into(),
            "--memory-limit".into(),
            opts.memory_limit.to_string(),
            "task".into(),
            quote(&job.to_string_lossy())?,
            quote(&name)?,
        ];
        // A step the committer names again without fewer pending meshes failed (a task failing for its
        // data, such as an export refusing a generation with a failed mesh, fails again the same way).
        let key = format!("{name} g{}", next.generation.unwrap_or_default());
        if fruitless.0 == key && next.pending >= fruitless.1 {
            fruitless.2 += 1;
        } else {
            fruitless = (key, next.pending, 0);
        }
        if fruitless.2 >= MAX_FRUITLESS {
            return Err(Error::state(match next.sharded {
                true => format!(
                    "the shards of task '{name}' failed {MAX_FRUITLESS} times without finishing a mesh; their logs \
                     are {}/{name}-*.out",
                    logs.display()
                ),
                false => format!(
                    "task '{name}' failed on Slurm {MAX_FRUITLESS} times; its last log, {}:\n{}",
                    last_log.display(),
                    tail(&last_log)
                ),
            }));
        }
        // The manifest does not change while the tasks run (only this process commits): opened once, it
        // names the shards to submit and the generation whose records show the progress.
        let store = match next.sharded {
            true => Some(Store::open(&job.join("store"))?),
            false => None,
        };
        let watch =
            match (&store, next.generation) {
                (Some(s), Some(id)) => Some((
                    s,
                    s.manifest().generations.iter().find(|g| g.id == id).ok_or_else(|| {
                        Error::internal(format!("the committer named generation {id}, not in the store"))
                    })?,
                )),
                _ => None,
            };
        let progress = match watch {
            Some((s, g)) => {
                sbatch
                    .arg(format!("--array={}", list(&pending_shards(s, g, tasks)?)))
                    .arg(format!("--output={}/{name}-%A_%a.out", logs.display()));
                line.push(format!("--shard \"$SLURM_ARRAY_TASK_ID\"/{tasks}"));
                let bar = Progress::new(&format!("{name} on slurm"), next.pending, false, opts.quiet);
                Some((bar, next.pending, s, g))
            }
            None => {
                sbatch.arg(format!("--output={}/{name}-%j.out", logs.display()));
                None
            }
        };
        sbatch.args(&extra).arg(format!("--wrap=exec {}", line.join(" ")));
        let out = sbatch
            .output()
            .map_err(|e| Error::usage(format!("sbatch: {e} (is Slurm installed, and SLURM_CONF set?)")))?;
        if !out.status.success() {
            return Err(Error::usage(format!(
                "sbatch refused task '{name}': {}",
                String::from_utf8_lossy(&out.stderr).trim()
            )));
        }
        let id = String::from_utf8_lossy(&out.stdout)
            .trim()
            .split(';')
            .next()
            .unwrap_or("")
            .to_string();
        last_log = logs.join(format!("{name}-{id}.out"));
        crate::export::write_atomic(&submitted, id.as_bytes())?;
        if !opts.quiet && progress.is_none() {
            eprintln!("meshlight: task {name}: slurm job {id}");
        }
        wait(
            &id,
            &name,
            progress.as_ref().map(|(p, n, s, g)| (p, *n, *s, *g)),
            opts.quiet,
        )?;
        if let Some((p, ..)) = progress {
            p.finish();
        }
        timing(&format!("task {name} ran"), t_task);
        std::fs::remove_file(&submitted).at(&submitted)?;
    }
    // Every task is done: the report of a local run that finds them so (the report pictures, if asked
    // for, were drawn by the export's task).
    let mut report = super::run::run(&Options {
        report: None,
        ..opts.clone()
    })?;
    report.seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

/// Wait until the Slurm job (or array) `id` has left the queue. With `progress`, show the meshes the
/// tasks have recorded of the `pending` ones of generation `g` in progress in `store` (reading only the
/// records).
fn wait(
    id: &str,
    what: &str,
    progress: Option<(&Progress, u64, &Store, &crate::store::Generation)>,
    quiet: bool,
) -> Result<()> {
    let mut polls = 0u64;
    loop {
        let out = Command::new("squeue")
            .args(["-h", "-o", "%i %T", "-j", id])
            .output()
            .map_err(|e| Error::usage(format!("squeue: {e}")))?;
        let text = String::from_utf8_lossy(&out.stdout);
        // squeue fails for a job it no longer knows: gone.
        if !out.status.success() || text.trim().is_empty() {
            return Ok(());
        }
        if let Some((p, pending, store, g)) = progress {
            let done = super::tasks::recorded(store, g).map_or(0, |r| r.len() as u64);
            p.set(done.min(pending));
        } else if !quiet && polls % 120 == 119 {
            eprintln!("meshlight: waiting for {what} (slurm job {id})");
        }
        polls += 1;
        std::thread::sleep(Duration::from_millis(500));
    }
}

/// The shards of `tasks` that hold a pending mesh of generation `g` in progress in `store` (the
/// committer has folded every record into it), or all when none does.
fn pending_shards(store: &Store, g: &crate::store::Generation, tasks: u32) -> Result<Vec<u32>> {
    let originals: Vec<u64> = store
        .generation(Some(0))?
        .meshes
        .iter()
        .map(|e| e.vertex_count)
        .collect();
    let shard_of = assign(&originals, tasks);
    let mut shards: Vec<u32> = g
        .meshes
        .iter()
        .filter(|m| m.status == crate::store::MeshStatus::Pending)
        .filter_map(|m| shard_of.get(m.mesh as usize).copied())
        .collect();
    shards.sort_unstable();
    shards.dedup();
    if shards.is_empty() {
        shards = (0..tasks).collect();
    }
    Ok(shards)
}

/// The last lines of a task's log.
fn tail(log: &Path) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(5)..].join("\n")
}

/// `0-3,5,7-8`: Slurm's `--array` list of sorted shards.
fn list(shards: &[u32]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < shards.len() {
        let mut j = i;
        while j + 1 < shards.len() && shards[j + 1] == shards[j] + 1 {
            j += 1;
        }
        out.push(match j > i {
            true => format!("{}-{}", shards[i], shards[j]),
            false => shards[i].to_string(),
        });
        i = j + 1;
    }
    out.join(",")
}

/// `s` as one word of a shell command line.
fn quote(s: &str) -> Result<String> {
    shlex::try_quote(s)
        .map(|q| q.into_owned())
        .map_err(|e| Error::usage(format!("'{s}' cannot be written on a shell command line: {e}")))
}

/// Where the logs of the job in `job` go.
pub fn logs(job: &Path) -> PathBuf {
    job.join("slurm")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_are_listed_as_slurm_array_ranges() {
        assert_eq!(list(&[0, 1, 2, 3, 5, 7, 8]), "0-3,5,7-8");
        assert_eq!(list(&[4]), "4");
        assert_eq!(list(&[]), "");
    }
}
