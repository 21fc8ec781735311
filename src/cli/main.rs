//! The meshlight command line: parse, validate, call the library, print. Nothing else lives here.
//!
//! Exit codes: 0 done, 1 done but some meshes failed (they are listed), otherwise the fatal error's kind
//! decides ([`meshlight::error::Kind::exit_code`]: 2, or 70 for a bug). Library errors name settings and
//! ways out in the library's terms; `errors::message` names the flags. The flags are in `args`.

// Unsafe code: only restore_sigpipe below (the library keeps its own in util::mmap).
#![deny(unsafe_code)]

use std::process::ExitCode;

use clap::Parser;
use meshlight::error::Setting;
use meshlight::export::{self, ExportOptions};
use meshlight::ingest::{self, ImportOptions};
use meshlight::job::{predecimate, reduce, refine};
use meshlight::store::Store;
use meshlight::util::default_memory_limit;
use meshlight::{info, Error};

mod args;
mod errors;

use args::{parse_generation, Cli, Command, Global};
use errors::{fail, print_json_error};

/// More worker threads than this many per core only add memory and start-up time.
const THREADS_PER_CORE_MAX: usize = 4;

fn main() -> ExitCode {
    restore_sigpipe();
    let json = std::env::args_os().any(|a| a == "--json");
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let usage = e.use_stderr();
            if usage && json {
                let text = e.to_string();
                let first = text.lines().next().unwrap_or_default();
                print_json_error("usage", first.trim_start_matches("error: "), None);
            }
            // Help and version go to stdout with exit 0, usage errors to stderr with exit 2.
            let _ = e.print();
            return ExitCode::from(if usage { 2 } else { 0 });
        }
    };
    if let Err(e) = meshlight::util::scratch::install_signal_handlers() {
        eprintln!(
            "meshlight: warning: cannot watch for Ctrl-C ({e}); an interrupted command may leave temporary files"
        );
    }
    if let Err(e) = start_threads(&cli.global) {
        return fail(&cli.global, &e);
    }
    match run(&cli) {
        Ok(code) => ExitCode::from(code),
        Err(e) => fail(&cli.global, &e),
    }
}

/// The global thread pool, with `--threads` capped at a few per core.
fn start_threads(g: &Global) -> Result<(), Error> {
    let Some(mut n) = g.threads else {
        return Ok(());
    };
    if n == 0 {
        return Err(Error::invalid(Setting::Threads, "must be at least 1"));
    }
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    let max = cores * THREADS_PER_CORE_MAX;
    if n > max {
        if !g.quiet {
            eprintln!(
                "meshlight: warning: --threads {n} is more than {THREADS_PER_CORE_MAX} per core; using {max} ({cores} cores)"
            );
        }
        n = max;
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build_global()
        .map_err(|e| Error::usage(format!("cannot start {n} threads: {e}")))
}

/// Rust ignores SIGPIPE, so a write to a closed pipe (`meshlight info --json | head`) is an error that
/// `println!` turns into a panic. Restore the default action: the process ends quietly with status 141,
/// as `cat` and every other Unix filter does.
#[allow(unsafe_code)]
fn restore_sigpipe() {
    // SAFETY: setting a signal's disposition to its default at the start of main, before any thread
    // exists, has no memory-safety conditions.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// A batch goes on without a mesh that failed, and says so on stderr as well as in its report (which a
/// script may send elsewhere). The exit code: 1 if any failed.
fn list_failed(meshes: &[meshlight::job::pass::MeshReport]) -> u8 {
    let mut any = false;
    for m in meshes {
        if let Some(why) = m.stop.strip_prefix("failed: ") {
            eprintln!("meshlight: mesh '{}' failed: {why}", m.name);
            any = true;
        }
    }
    partial(any)
}

/// Print warnings on stderr (not with --quiet).
fn warn(warnings: &[String], quiet: bool) {
    if !quiet {
        for w in warnings {
            eprintln!("meshlight: warning: {w}");
        }
    }
}

/// Warn on stderr of the meshes a reduction left above their budget (not a failure: the mesh is as
/// small as its topology allows, and the others' budgets took what it could not give up).
fn warn_short(meshes: &[meshlight::job::pass::MeshReport], quiet: bool) {
    if quiet {
        return;
    }
    for m in meshes {
        if let Some(why) = &m.short_of_budget {
            eprintln!("meshlight: warning: mesh '{}' kept {why}", m.name);
        }
    }
}

/// List the meshes the tracer left out on stderr; the exit code: 1 if there are any.
fn list_skipped(skipped: &[meshlight::trace::SkippedMesh]) -> u8 {
    for m in skipped {
        let what = if m.whole { "not traced" } else { "partly traced" };
        eprintln!("meshlight: mesh '{}' {what}: {}", m.name, m.reason);
    }
    partial(!skipped.is_empty())
}

fn print_json(v: &impl serde::Serialize) -> Result<(), Error> {
    let s = serde_json::to_string_pretty(v).map_err(|e| Error::usage(format!("cannot print JSON: {e}")))?;
    println!("{s}");
    Ok(())
}

/// Print a command's result: as JSON with `--json`, else as its text.
fn print_report<R: serde::Serialize>(json: bool, r: &R, text: impl FnOnce() -> String) -> Result<(), Error> {
    if json {
        print_json(r)
    } else {
        print!("{}", text());
        Ok(())
    }
}

/// The exit code of a batch: 1 if any mesh failed or was left out (they are listed on stderr), else 0.
fn partial(any: bool) -> u8 {
    if any {
        meshlight::error::EXIT_PARTIAL
    } else {
        0
    }
}

/// Each command: its options from the flags, one library call, its report printed, its exit code.
fn run(cli: &Cli) -> Result<u8, Error> {
    let g = &cli.global;
    let memory_limit = g.memory_limit.unwrap_or_else(default_memory_limit);
    match &cli.command {
        Command::Import {
            scene,
            store,
            force,
            input,
        } => {
            let opts = ImportOptions {
                memory_limit,
                force: *force,
                quiet: g.quiet,
                allow_outside_paths: input.allow_outside_paths,
            };
            let r = ingest::import(scene, store, &opts)?;
            // Failed meshes go to stderr too (whatever --quiet and --json say), so that a script reading
            // stdout, or a user watching the terminal, cannot miss them.
            for (m, why) in &r.failed_meshes {
                eprintln!("meshlight: mesh '{m}' failed: {why}");
            }
            print_report(g.json, &r, || r.text())?;
            Ok(partial(!r.failed_meshes.is_empty()))
        }
        Command::Export {
            store,
            out,
            generation,
            force,
            up,
            quantize,
            compress,
        } => {
            let opts = ExportOptions {
                generation: generation.get()?,
                quiet: g.quiet,
                force: *force,
                resume: None,
                up: *up,
                quantize: *quantize,
                compress: *compress,
            };
            if out.as_os_str() == "-" {
                // The scene is the output: the report goes to stderr.
                let r = export::export_glb_to(&Store::open(store)?, &opts, &mut std::io::stdout().lock())?;
                if g.json {
                    eprintln!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
                } else {
                    eprint!("{}", r.text());
                }
                return Ok(0);
            }
            let r = export::export(&Store::open(store)?, out, &opts)?;
            print_report(g.json, &r, || r.text())?;
            if !g.json {
                for w in &r.warnings {
                    eprintln!("warning: {w}");
                }
            }
            Ok(0)
        }
        Command::Predecimate {
            store,
            amount,
            vertex_threshold,
        } => {
            let opts = predecimate::Options {
                target: amount.target(),
                vertex_threshold: *vertex_threshold,
                memory_limit,
                quiet: g.quiet,
            };
            let r = predecimate::run(&mut Store::open_for_write(store)?, &opts)?;
            print_report(g.json, &r, || r.text())?;
            Ok(list_failed(&r.meshes))
        }
        Command::Render {
            store,
            out,
            generation,
            spp,
            image,
            background,
            exposure,
        } => {
            let opts = meshlight::trace::RenderOptions {
                width: image.width,
                height: image.height,
                spp: *spp,
                seed: image.seed,
                max_depth: image.max_depth,
                background: [*background; 3],
                ..Default::default()
            };
            let s = Store::open(store)?;
            let r = meshlight::trace::render::render_file(
                &s,
                generation.get()?,
                out,
                &opts,
                &image.cameras,
                *exposure,
                g.quiet,
                memory_limit,
                image.environment()?.as_ref(),
            )?;
            print_report(g.json, &r, || r.text())?;
            warn(&r.warnings, g.quiet);
            Ok(list_skipped(&r.skipped))
        }
        Command::Importance {
            store,
            generation,
            gather,
            heatmap,
            shadow_mask,
        } => {
            let pictures = meshlight::job::importance::Pictures {
                heatmap: heatmap.as_deref(),
                shadow_mask: shadow_mask.as_deref(),
            };
            let (opts, generation) = (gather.options()?, generation.get()?);
            let mut s = Store::open_for_write(store)?;
            let r = meshlight::job::importance::run_drawing(&mut s, generation, &opts, memory_limit, pictures)?;
            print_report(g.json, &r, || r.text())?;
            warn(&r.warnings, g.quiet);
            Ok(list_skipped(&r.skipped))
        }
        Command::Reduce {
            store,
            amount,
            reduce,
            from,
            min_vertices,
        } => {
            // Options are checked before the store is opened.
            let opts = reduce::Options {
                target: amount.target(),
                mode: reduce.mode,
                weights: reduce.weights.weights()?,
                source: parse_generation(from)?,
                vertex_threshold: reduce.vertex_threshold,
                min_vertices: *min_vertices,
                cull_invisible: reduce.cull_invisible,
                memory_limit,
                quiet: g.quiet,
                stage: "reduce".into(),
                allow_untraced: false,
                known_floors: Vec::new(),
                reduce_emitters: reduce.reduce_emitters,
            };
            let r = reduce::run(&mut Store::open_for_write(store)?, &opts)?;
            print_report(g.json, &r, || r.text())?;
            warn_short(&r.meshes, g.quiet);
            Ok(list_failed(&r.meshes))
        }
        Command::Refine { store, passes, gather } => {
            let opts = refine::Options {
                passes: *passes,
                gather: gather.options()?,
                memory_limit,
                quiet: g.quiet,
            };
            let r = refine::run(&mut Store::open_for_write(store)?, &opts)?;
            print_report(g.json, &r, || r.iter().map(|p| p.reduce.text()).collect())?;
            for p in &r {
                warn_short(&p.reduce.meshes, g.quiet);
            }
            let failed = r.iter().map(|p| list_failed(&p.reduce.meshes)).max().unwrap_or(0);
            let skipped = r
                .iter()
                .filter_map(|p| p.importance.as_ref())
                .map(|i| list_skipped(&i.skipped))
                .max();
            Ok(failed.max(skipped.unwrap_or(0)))
        }
        Command::Run {
            scene,
            out,
            reduction,
            keep,
            proxy_reduction,
            job,
            passes,
            gather,
            reduce,
            report,
            report_spp,
            quantize,
            compress,
            executor,
            tasks,
            slurm_partition,
            slurm_args,
            input,
        } => {
            let w = reduce.weights.weights()?;
            // `-`: the job writes its output as a GLB of its own, which is then streamed to stdout.
            let to_stdout = out.as_os_str() == "-";
            let out = match (to_stdout, job) {
                (false, _) => out.clone(),
                (true, Some(job)) => job.join("stdout.glb"),
                (true, None) => {
                    return Err(Error::usage(
                        "OUT '-' (standard output) needs --job DIR: the job cannot be named after its output",
                    ))
                }
            };
            let opts = meshlight::job::run::Options {
                scene: scene.clone(),
                out: out.clone(),
                job: job.clone(),
                settings: meshlight::job::run::Settings {
                    reduction: keep.map_or(*reduction, args::reduction_keeping),
                    proxy_reduction: *proxy_reduction,
                    mode: reduce.mode,
                    gamma: w.gamma,
                    lambda: w.lambda,
                    delta: w.delta,
                    budget_exponent: w.budget_exponent,
                    budget_rule: w.budget_rule,
                    iterations: gather.iterations,
                    passes: *passes,
                    width: gather.image.width,
                    height: gather.image.height,
                    seed: gather.image.seed,
                    max_depth: gather.image.max_depth,
                    vertex_threshold: reduce.vertex_threshold,
                    cull_invisible: reduce.cull_invisible,
                    reduce_emitters: reduce.reduce_emitters,
                    cameras: gather.image.cameras.clone(),
                    exposure: gather.exposure,
                    environment: gather.image.environment()?,
                },
                report: report.clone(),
                report_spp: *report_spp,
                report_original: None,
                memory_limit,
                quiet: g.quiet,
                allow_outside_paths: input.allow_outside_paths,
                quantize: *quantize,
                compress: *compress,
            };
            if *executor == args::Executor::External {
                let (job, _lock, _) = meshlight::job::run::plan_job(&opts)?;
                if !g.quiet {
                    eprintln!(
                        "meshlight: planned job {}: run `meshlight task {} next` for its first task",
                        job.display(),
                        job.display()
                    );
                }
                return Ok(0);
            }
            let r = match executor {
                args::Executor::Slurm => meshlight::job::slurm::run(
                    &opts,
                    &meshlight::job::slurm::SlurmOptions {
                        tasks: *tasks,
                        partition: slurm_partition.clone(),
                        args: slurm_args.clone(),
                    },
                )?,
                _ => meshlight::job::run::run(&opts)?,
            };
            if to_stdout {
                let mut f = std::fs::File::open(&out).map_err(|e| Error::io(&out, e))?;
                let mut stdout = std::io::stdout().lock();
                std::io::copy(&mut f, &mut stdout).map_err(|e| Error::io(std::path::Path::new("-"), e))?;
                std::io::Write::flush(&mut stdout).map_err(|e| Error::io(std::path::Path::new("-"), e))?;
                if g.json {
                    eprintln!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
                } else {
                    eprint!("{}", r.text());
                }
            } else {
                print_report(g.json, &r, || r.text())?;
            }
            let skipped = r.importance.iter().map(|i| list_skipped(&i.skipped)).max().unwrap_or(0);
            // Once: every gathering of a job sees the same scene.
            if let Some(i) = r.importance.first() {
                warn(&i.warnings, g.quiet);
            }
            for x in r.reduce.iter().chain(&r.refine) {
                warn_short(&x.meshes, g.quiet);
            }
            let failed = r.reduce.iter().chain(&r.refine).map(|x| list_failed(&x.meshes)).max();
            Ok(skipped.max(failed.unwrap_or(0)))
        }
        Command::Task { job, task, shard } => {
            use meshlight::job::run::{drive, Drive, Driven};
            let opts = meshlight::job::run::Options::of_job(job, g.memory_limit, g.quiet)?;
            let how = match (task.as_str(), shard) {
                ("next", None) => Drive::Next,
                ("next", Some(_)) => return Err(Error::usage("`next` takes no --shard")),
                (t, None) => Drive::Task(t.to_string()),
                (t, Some(k)) => Drive::Shard(t.to_string(), *k),
            };
            match drive(&opts, how)? {
                Driven::Next(n) => {
                    if g.json {
                        println!("{}", serde_json::to_string_pretty(&n).unwrap_or_default());
                    } else {
                        match (&n.task, n.sharded) {
                            (None, _) => println!("done"),
                            (Some(t), false) => println!("{t}"),
                            (Some(t), true) => println!("{t} shards"),
                        }
                    }
                    Ok(0)
                }
                Driven::Ran(r) => {
                    if g.json {
                        println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
                    }
                    for x in r.reduce.iter().chain(&r.refine) {
                        warn_short(&x.meshes, g.quiet);
                        list_failed(&x.meshes);
                    }
                    Ok(0)
                }
            }
        }
        Command::Gc { job } => {
            let r = meshlight::job::gc::gc(job)?;
            print_report(g.json, &r, || r.text())?;
            Ok(0)
        }
        Command::Info { store, verify } => {
            let r = info::info(&Store::open(store)?, *verify, g.quiet)?;
            print_report(g.json, &r, || r.text())?;
            Ok(partial(!r.verify_errors.is_empty()))
        }
        Command::Demo { dir } => {
            let r = meshlight::demo::run(dir, memory_limit, g.quiet)?;
            print_report(g.json, &r, || r.text())?;
            Ok(0)
        }
    }
}
