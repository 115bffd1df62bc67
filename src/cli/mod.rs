//! The command line: [`run`] carries out one parsed command and returns its exit status or
//! its error; `main` prints the error ([`report`]) and exits with [`CliError::exit_code`].

mod args;
mod describe;
mod error;

pub use args::Cli;
pub use error::CliError;

use args::{BatchArgs, BenchArgs, CheckArgs, Command, EstimateArgs, MergeArgs, PlotArgs, RunArgs};
use error::{INTERRUPTED, REGRESSED};
use servo::batch::{self, BatchLaw, BatchOptions};
use servo::control::LawKind;
use servo::experiment::{self, RunOptions};
use servo::plot::PlotError;
use servo::scene::Scene;
use std::path::Path;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// `print!` that treats a closed stdout (`servo ... | head`) as the end of the output instead
/// of a panic: the work goes on, and what it writes to files is complete. Any other failure
/// to write (a full device) is kept for [`stdout_written`].
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write;
        $crate::cli::note_stdout(write!(std::io::stdout(), $($arg)*));
    }};
}

/// `println!`, with [`out!`]'s treatment of stdout.
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write;
        $crate::cli::note_stdout(writeln!(std::io::stdout(), $($arg)*));
    }};
}

/// The first failure to write stdout other than a closed pipe.
static STDOUT_ERROR: std::sync::Mutex<Option<std::io::Error>> = std::sync::Mutex::new(None);

/// Keeps the first failure of a write to stdout, a closed pipe (the reader has what it wanted)
/// excepted.
pub fn note_stdout(written: std::io::Result<()>) {
    if let Err(e) = written {
        if e.kind() != std::io::ErrorKind::BrokenPipe {
            let mut first = STDOUT_ERROR.lock().unwrap_or_else(|p| p.into_inner());
            first.get_or_insert(e);
        }
    }
}

/// Whether everything printed reached stdout: flushed, and no write failed but on a closed
/// pipe; otherwise the error that is the command's (exit 1: the output is lost).
pub fn stdout_written() -> Result<(), CliError> {
    use std::io::Write;
    note_stdout(std::io::stdout().flush());
    match STDOUT_ERROR
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .take()
    {
        None => Ok(()),
        Some(e) => Err(CliError::Io(std::io::Error::new(
            e.kind(),
            format!("cannot write to standard output: {e}"),
        ))),
    }
}

/// Prints a command's error on stderr, the one way every error is shown.
pub fn report(e: &CliError) {
    eprintln!("error: {e}");
}

/// Refuses an output path under a file (`--out notes.txt/run`): what the command was given,
/// exit 2 before any work, where creating it would fail with "Not a directory".
fn folder_path(out: &Path) -> Result<(), CliError> {
    match out.ancestors().skip(1).find(|a| a.exists()) {
        Some(file) if !file.is_dir() => Err(CliError::Usage(format!(
            "--out {}: {} is a file, not a folder: give --out a path of folders",
            out.display(),
            file.display()
        ))),
        _ => Ok(()),
    }
}

static INTERRUPT: AtomicBool = AtomicBool::new(false);
static INTERRUPTS: AtomicUsize = AtomicUsize::new(0);

/// First Ctrl-C: finish the current step and close the logs. Second: exit at once (the output
/// folder then stays under its temporary `.partial` name, never looking complete).
fn install_interrupt_handler() {
    let _ = ctrlc::set_handler(|| {
        INTERRUPT.store(true, Ordering::SeqCst);
        if INTERRUPTS.fetch_add(1, Ordering::SeqCst) >= 1 {
            eprintln!("servo: interrupted twice, exiting now");
            std::process::exit(INTERRUPTED.into());
        }
    });
}

/// A write past `ulimit -f` must be an error (EFBIG) that names the file, not a SIGXFSZ that
/// kills servo without a word and leaves its temporary folders.
pub fn ignore_file_size_signal() {
    // SAFETY: setting a signal's disposition to SIG_IGN at start, before any thread exists.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
}

/// Carries out `cli`'s command.
pub fn run(cli: Cli) -> Result<ExitCode, CliError> {
    match cli.command {
        Command::Run(a) => run_laws(a),
        Command::Validate { scene } => {
            out!("{}", describe::describe(&Scene::load(&scene)?));
            Ok(ExitCode::SUCCESS)
        }
        Command::Batch(a) => run_batch(a),
        Command::Estimate(a) => estimate(a),
        Command::Merge(a) => merge(a),
        Command::Check(a) => check(a),
        Command::Plot(a) => plot(a),
        Command::Bench(a) => bench(a),
        Command::Compare { dir } => {
            if dir.exists() && !dir.is_dir() {
                return Err(CliError::Usage(format!(
                    "{} is a file: compare takes a folder of runs (runs/<scene>)",
                    dir.display()
                )));
            }
            let rows = servo::compare::collect(&dir)?;
            out!("{}", servo::compare::text_table(&rows));
            let paths = servo::compare::write(&dir, &rows)?;
            eprintln!("wrote {} and {}", paths[0].display(), paths[1].display());
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// The laws to run: those of `--law`, each named once, or the scene's.
fn laws_of(scene: &Scene, laws: &[LawKind]) -> Result<Vec<LawKind>, CliError> {
    if laws.is_empty() {
        return Ok(vec![scene.control().law]);
    }
    if let Some(twice) = laws
        .iter()
        .enumerate()
        .find_map(|(i, l)| laws[..i].contains(l).then_some(l))
    {
        return Err(CliError::Usage(format!(
            "--law: {} is listed twice: name each law once",
            twice.name()
        )));
    }
    Ok(laws.to_vec())
}

/// The number of worker threads: `--jobs`, or one a core.
fn jobs_or_cores(jobs: Option<usize>) -> usize {
    jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

fn run_laws(a: RunArgs) -> Result<ExitCode, CliError> {
    let mut scene = Scene::load(&a.scene)?;
    let laws = laws_of(&scene, &a.law)?;
    if let Some((seed, run)) = a.batch_run {
        scene = batch::run_scene(&scene, seed, run).ok_or_else(|| {
            CliError::Usage(format!(
                "--batch-run {seed}:{run}: no start of this run sees a plane (its status in \
                 runs.csv is invalid_start)"
            ))
        })?;
    }
    if let Some(out) = &a.out {
        folder_path(out)?;
    }
    install_interrupt_handler();
    let mut code = ExitCode::SUCCESS;
    for (k, l) in laws.iter().enumerate() {
        // A replayed batch run writes where its batch's full logs go, unless told.
        let out = match (&a.out, a.batch_run) {
            (Some(o), _) if laws.len() > 1 => Some(o.join(l.name())),
            (Some(o), _) => Some(o.clone()),
            (None, Some((_, run))) => {
                Some(batch::replay_dir(&batch::default_out(&scene), run)?.join(l.name()))
            }
            (None, None) => None,
        };
        let opts = RunOptions {
            out,
            force: a.force,
            progress: !a.quiet,
            logs: a.logs.options(),
        };
        match experiment::run(&scene, *l, &opts, Some(&INTERRUPT)) {
            Ok(r) if !a.quiet => {
                let s = &r.summary;
                outln!(
                    "{} {}: {} after {} steps (t = {:.2} s): error {:.2e} m, {:.3} deg -> {}",
                    s.provenance.scene,
                    s.law,
                    s.status.name(),
                    s.steps,
                    s.time,
                    s.final_errors.translation,
                    s.final_errors.rotation_deg,
                    r.dir.display()
                );
            }
            Ok(_) => {}
            // One law's failure does not stop the others: it is reported, and the status is
            // the last failure's.
            Err(e) => {
                let failed =
                    CliError::Io(std::io::Error::new(e.kind(), format!("{}: {e}", l.name())));
                code = failed.exit_code();
                report(&failed);
            }
        }
        if INTERRUPT.load(Ordering::SeqCst) {
            // The run of this law was cut short (its summary says `interrupted`); the laws
            // after it are not run, and the exit status says so.
            let rest: Vec<&str> = laws[k + 1..].iter().map(|l| l.name()).collect();
            if !rest.is_empty() {
                eprintln!(
                    "servo: interrupted during {}: not run: {}",
                    l.name(),
                    rest.join(", ")
                );
            }
            return Ok(ExitCode::from(INTERRUPTED));
        }
    }
    Ok(code)
}

fn run_batch(a: BatchArgs) -> Result<ExitCode, CliError> {
    let scene = Scene::load(&a.scene)?;
    let laws = laws_of(&scene, &a.law)?;
    if let Some(out) = &a.out {
        folder_path(out)?;
    }
    let (k, m) = a.shard;
    let shard_runs = a.runs.saturating_sub(k - 1).div_ceil(m);
    if shard_runs > batch::MAX_SHARD_RUNS {
        return Err(CliError::Usage(format!(
            "--runs {} --shard {k}/{m}: {shard_runs} runs in one process, at most {}; cut the \
             batch into more shards (--shard K/M) and merge them",
            a.runs,
            batch::MAX_SHARD_RUNS
        )));
    }
    let opts = BatchOptions {
        runs: a.runs,
        seed: a.seed,
        laws: laws.into_iter().map(BatchLaw::from).collect(),
        shard: (k, m),
        jobs: jobs_or_cores(a.jobs),
        out: a.out.unwrap_or_else(|| batch::default_out(&scene)),
        logs: a.logs.into(),
        log_options: a.log_options.options(),
        force: a.force,
        resume: a.resume,
        progress: !a.quiet,
    };
    install_interrupt_handler();
    let done = batch::run_batch(&scene, &opts, Some(&INTERRUPT))?;
    if !done.state.complete {
        eprintln!(
            "interrupted: {} of {} runs done, written to {}; finish with the same command and \
             --resume",
            done.state.done,
            done.state.total,
            opts.out.display()
        );
        return Ok(ExitCode::from(INTERRUPTED));
    }
    if !a.quiet {
        out!(
            "{}",
            std::fs::read_to_string(opts.out.join("aggregate.md")).unwrap_or_default()
        );
        eprintln!("{} runs -> {}", done.state.done, opts.out.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn estimate(a: EstimateArgs) -> Result<ExitCode, CliError> {
    let scene = Scene::load(&a.scene)?;
    if let Some(out) = &a.out {
        folder_path(out)?;
    }
    let opts = servo::estimate::EstimateOptions {
        draws: a.draws,
        seed: a.seed,
        jobs: jobs_or_cores(a.jobs),
        out: a
            .out
            .unwrap_or_else(|| servo::estimate::default_out(&scene)),
        force: a.force,
    };
    let (rows, dir) = servo::estimate::run(&scene, &opts)?;
    if !a.quiet {
        out!(
            "{}",
            servo::estimate::markdown(&servo::estimate::summarize(&rows))
        );
        eprintln!("{} draws -> {}", a.draws, dir.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn merge(a: MergeArgs) -> Result<ExitCode, CliError> {
    folder_path(&a.out)?;
    let (rows, state) = batch::merge(&a.dirs, &a.out, a.force, a.partial).map_err(|e| match e {
        batch::MergeError::Refused(why) => CliError::Refused(why),
        batch::MergeError::Io(e) => CliError::Io(e),
    })?;
    if !a.quiet {
        eprintln!(
            "merged {} rows from {} folders -> {}{}",
            rows.len(),
            a.dirs.len(),
            a.out.display(),
            if state.partial {
                format!(" (partial: shards {})", state.shard)
            } else {
                String::new()
            }
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn check(a: CheckArgs) -> Result<ExitCode, CliError> {
    let report = batch::check(&a.dir, &a.baseline, a.allow_incomplete)
        .map_err(|e| CliError::Refused(e.to_string()))?;
    if let Some(why) = &report.incomplete {
        eprintln!("warning: {why}");
    }
    if report.passed() {
        outln!("{} bounds hold", report.verdicts.len());
        Ok(ExitCode::SUCCESS)
    } else {
        out!("{}", report.failures());
        Ok(ExitCode::from(REGRESSED))
    }
}

fn plot(a: PlotArgs) -> Result<ExitCode, CliError> {
    if !a.dir.is_dir() {
        return Err(CliError::Usage(format!(
            "{}: no such folder (a run or batch folder servo wrote)",
            a.dir.display()
        )));
    }
    let files = servo::plot::plot(&a.dir, &servo::plot::PlotOptions { dpi: a.dpi }).map_err(
        |e| match e {
            PlotError::Input(why) => CliError::Usage(why),
            PlotError::Io(e) => CliError::Io(e),
            other => CliError::Failed(other.to_string()),
        },
    )?;
    for f in files {
        outln!("{}", f.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn bench(a: BenchArgs) -> Result<ExitCode, CliError> {
    let scene = match &a.scene {
        Some(path) => Scene::load(path)?,
        None => Scene::parse(
            Path::new("configs/four-planes.toml"),
            include_str!("../../configs/four-planes.toml"),
        )?,
    };
    let law = a.law.unwrap_or(scene.control().law);
    install_interrupt_handler();
    let options = servo::bench::BenchOptions {
        steps: a.steps,
        loop_steps: a.steps,
        logs: a.logs,
        interrupt: Some(&INTERRUPT),
        ..Default::default()
    };
    let report = servo::bench::bench(&scene, law, &options);
    if INTERRUPT.load(Ordering::SeqCst) {
        // Its temporary logs are gone; its figures are of a cut loop: not printed.
        eprintln!("servo: bench interrupted; nothing reported, its temporary logs removed");
        return Ok(ExitCode::from(INTERRUPTED));
    }
    if a.json {
        let text =
            serde_json::to_string_pretty(&report).map_err(|e| CliError::Failed(e.to_string()))?;
        outln!("{text}");
    } else {
        out!("{}", report.table());
    }
    Ok(ExitCode::SUCCESS)
}
