//! The `servo` command line: a thin layer over the `servo` library.

use clap::{Parser, Subcommand};
use servo::batch::{self, BatchOptions, Logs};
use servo::control::LawKind;
use servo::experiment::{self, RunOptions};
use servo::log::{Compression, LogOptions};
use servo::scene::Scene;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

#[derive(Parser)]
#[command(
    name = "servo",
    version,
    about = "Homography-based visual servoing simulator"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the closed servo loop on a scene and write its logs.
    Run {
        /// Scene file (TOML).
        scene: PathBuf,
        /// Law(s) to run instead of the scene's `[control] law`, comma-separated: pbvs-oracle,
        /// proposed, pbvs, 2.5d, single-plane, ibvs, virtual-parallax.
        #[arg(long, value_delimiter = ',')]
        law: Vec<String>,
        /// Output folder (default `runs/<scene>/<law>`; with several laws, `DIR/<law>`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace an existing output folder.
        #[arg(long)]
        force: bool,
        /// No progress bar and no summary line.
        #[arg(long, short)]
        quiet: bool,
        /// Chunk compression of run.mcap: none (fastest), lz4, or zstd (2.5x smaller).
        #[arg(long, default_value = "none")]
        mcap_compression: String,
        /// The camera's view (the planes, rendered) on /camera/image of run.mcap every N steps
        /// and at the last; 0 for none.
        #[arg(long, value_name = "N", default_value_t = LogOptions::IMAGE_EVERY)]
        image_every: u32,
        /// Log the rows (CSV) and per-step messages (MCAP) of every N-th step only, and of
        /// every step with an event and the last; summary.json still covers every step.
        #[arg(long, value_name = "N", default_value_t = 1,
              value_parser = clap::value_parser!(u32).range(1..))]
        log_every: u32,
        /// Replay run RUN of `servo batch --seed SEED` on this scene (the same start pose and
        /// noise) with every log; default output where `servo batch --logs full` writes it,
        /// `runs/<scene>/batch/runs/<RUN>/<law>`.
        #[arg(long, value_name = "SEED:RUN")]
        batch_run: Option<String>,
    },
    /// Check a scene file and print a summary of it.
    Validate {
        /// Scene file (TOML).
        scene: PathBuf,
    },
    /// Run many random starts of a scene (drawn from its [batch] table), for one or more laws.
    Batch {
        /// Scene file (TOML).
        scene: PathBuf,
        /// Number of runs (of the whole batch, before sharding).
        #[arg(long, default_value_t = 100)]
        runs: u64,
        /// Batch seed: run i uses a seed derived from (seed, i) only.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Law(s), comma-separated (default: the scene's): pbvs-oracle, proposed, pbvs, 2.5d,
        /// single-plane, ibvs, virtual-parallax.
        #[arg(long, value_delimiter = ',')]
        law: Vec<String>,
        /// K/M: run only the K-th of M disjoint slices (K from 1).
        #[arg(long, default_value = "1/1")]
        shard: String,
        /// Parallel jobs (default: the number of cores).
        #[arg(long)]
        jobs: Option<usize>,
        /// Output folder (default runs/<name>/batch).
        #[arg(long)]
        out: Option<PathBuf>,
        /// What to keep of each run: none, summary (its summary.json) or full (all its logs).
        #[arg(long, default_value = "none")]
        logs: String,
        /// Chunk compression of each run.mcap (with --logs full): none (fastest), lz4, or zstd (2.5x smaller).
        #[arg(long, default_value = "none")]
        mcap_compression: String,
        /// With --logs full: the camera's view on /camera/image of each run.mcap every N steps
        /// and at the last; 0 for none.
        #[arg(long, value_name = "N", default_value_t = LogOptions::IMAGE_EVERY)]
        image_every: u32,
        /// With --logs full: log every N-th step of each run only (and steps with events, and
        /// the last); runs.csv and summaries still cover every step.
        #[arg(long, value_name = "N", default_value_t = 1,
              value_parser = clap::value_parser!(u32).range(1..))]
        log_every: u32,
        /// Replace an existing batch in the output folder.
        #[arg(long)]
        force: bool,
        /// Finish an interrupted batch in the output folder (same options), keeping its runs.
        #[arg(long)]
        resume: bool,
        /// No progress bar.
        #[arg(long, short)]
        quiet: bool,
    },
    /// Accuracy of every motion estimator at N poses drawn like batch starts, on the same
    /// measurements: joint, fused, plane:<name>, best-plane, optimum.
    Estimate {
        /// Scene file (TOML).
        scene: PathBuf,
        /// Number of poses (draw i is the first frame of run i of `servo batch --seed S`).
        #[arg(long, default_value_t = 100)]
        draws: u64,
        /// Seed: draw i uses a seed derived from (seed, i) only.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Parallel jobs (default: the number of cores).
        #[arg(long)]
        jobs: Option<usize>,
        /// Output folder (default runs/<name>/estimate).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace an estimate folder servo wrote.
        #[arg(long)]
        force: bool,
        /// Print no table.
        #[arg(long, short)]
        quiet: bool,
    },
    /// Combine shard folders into the tables of the whole batch.
    Merge {
        /// Shard folders (each with a runs.csv).
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Replace an existing batch folder servo wrote (as `servo batch --force`).
        #[arg(long)]
        force: bool,
        /// No summary line.
        #[arg(long, short)]
        quiet: bool,
        /// Merge the shards given even if some of the batch's are missing (the merged
        /// batch.json then says `"partial": true` and is not complete).
        #[arg(long)]
        partial: bool,
    },
    /// Check a batch's (or one run's) metrics against a baseline: exit 0 if every bound holds,
    /// 1 if some regressed, 2 on a malformed baseline.
    #[command(
        after_help = "Metrics (the columns of aggregate.csv; for a run folder, of its \
        one-run aggregate): runs, converged, convergence_rate, median_steps, p95_steps, \
        median_err_t, p95_err_t, median_err_r_deg, p95_err_r_deg, median_max_path_deviation, \
        median_path_length_ratio, median_image_deviation_px, median_reference_deviation_px, \
        view_exits, max_twist_jump.\n\nA bound is \">= v\", \"<= v\", \"> v\", \"< v\" or \
        \"== v\", e.g.\n  [proposed]\n  convergence_rate = \">= 0.95\"\n  p95_steps = \"<= 400\""
    )]
    Check {
        /// A batch folder (runs.csv) or a run folder (summary.json).
        dir: PathBuf,
        /// Baseline TOML: one table per law, `metric = ">= value"`.
        #[arg(long)]
        baseline: PathBuf,
        /// Check an interrupted batch's finished runs (with a warning) instead of refusing it.
        #[arg(long)]
        allow_incomplete: bool,
    },
    /// Figures of a run folder, a multi-law folder or a batch folder (SVG and PNG, under the
    /// folder's figures/).
    Plot {
        /// A run folder (steps.csv ...), a multi-law folder (`servo run --law a,b`: one run
        /// folder per law, drawn on shared axes) or a batch folder (runs.csv).
        dir: PathBuf,
        /// Resolution of the PNGs, pixels an inch (50 to 600; figures are 8 to 11 inches wide).
        #[arg(long, default_value_t = 150, value_parser = clap::value_parser!(u32).range(50..=600))]
        dpi: u32,
    },
    /// Time the stages of a servo step on a scene (median, p90, mean) and the whole loop.
    Bench {
        /// Scene file (TOML); default: the benchmark scene `configs/four-planes.toml`, built
        /// into the binary (so that `servo bench` runs from any folder).
        scene: Option<PathBuf>,
        /// Law to time (default: the scene's).
        #[arg(long)]
        law: Option<String>,
        /// Steps timed stage by stage (and steps of the whole loop).
        #[arg(long, default_value_t = 20_000)]
        steps: usize,
        /// Also time the loop writing its full logs (CSV + MCAP, to a temporary folder), in
        /// turns with the bare loop (three pairs, medians).
        #[arg(long)]
        logs: bool,
        /// Print the report as JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Compare the runs of a scene (runs/<name>/<law>/): print a table, write compare.csv and compare.md.
    Compare {
        /// Folder holding one folder per law.
        dir: PathBuf,
    },
}

/// `print!` that treats a closed stdout (`servo ... | head`) as the end of the output instead
/// of a panic: the work goes on, and what it writes to files is complete.
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write;
        let _ = write!(std::io::stdout(), $($arg)*);
    }};
}

/// `println!`, with [`out!`]'s treatment of a closed stdout.
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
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
            std::process::exit(130);
        }
    });
}

/// A write past `ulimit -f` must be an error (EFBIG) that names the file, not a SIGXFSZ that
/// kills servo without a word and leaves its temporary folders.
fn ignore_file_size_signal() {
    // SAFETY: setting a signal's disposition to SIG_IGN at start, before any thread exists.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
}

fn main() -> ExitCode {
    ignore_file_size_signal();
    let cli = Cli::parse();
    match cli.command {
        Command::Validate { scene } => match Scene::load(&scene) {
            Ok(s) => {
                out!("{}", describe(&s));
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
        Command::Batch {
            scene,
            runs,
            seed,
            law,
            shard,
            jobs,
            out,
            logs,
            mcap_compression,
            image_every,
            log_every,
            force,
            resume,
            quiet,
        } => {
            let (scene, laws) = match load(&scene, &law) {
                Ok(x) => x,
                Err(code) => return code,
            };
            let parsed = (|| -> Result<BatchOptions, String> {
                if runs == 0 {
                    return Err("--runs 0: a batch needs at least one run".into());
                }
                if jobs == Some(0) {
                    return Err(
                        "--jobs 0: expected at least 1 (leave it out for one job a core)".into(),
                    );
                }
                let (k, m) = shard
                    .split_once('/')
                    .and_then(|(k, m)| {
                        Some((k.trim().parse::<u64>().ok()?, m.trim().parse::<u64>().ok()?))
                    })
                    .filter(|&(k, m)| m >= 1 && (1..=m).contains(&k))
                    .ok_or_else(|| {
                        format!("--shard {shard:?}: expected K/M with 1 <= K <= M, e.g. 2/8")
                    })?;
                let shard_runs = runs.saturating_sub(k - 1).div_ceil(m);
                if shard_runs > batch::MAX_SHARD_RUNS {
                    return Err(format!(
                        "--runs {runs} --shard {k}/{m}: {shard_runs} runs in one process, at most \
                         {}; cut the batch into more shards (--shard K/M) and merge them",
                        batch::MAX_SHARD_RUNS
                    ));
                }
                let logs = match logs.as_str() {
                    "none" => Logs::None,
                    "summary" => Logs::Summary,
                    "full" => Logs::Full,
                    other => {
                        return Err(format!("--logs {other:?}: expected none, summary or full"))
                    }
                };
                let compression = parse_compression(&mcap_compression)?;
                let jobs = jobs
                    .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
                let out = out.unwrap_or_else(|| batch::default_out(&scene));
                Ok(BatchOptions {
                    runs,
                    seed,
                    laws,
                    shard: (k, m),
                    jobs,
                    out,
                    logs,
                    log_options: LogOptions {
                        compression,
                        image_every,
                        log_every,
                    },
                    force,
                    resume,
                    progress: !quiet,
                })
            })();
            let opts = match parsed {
                Ok(o) => o,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            install_interrupt_handler();
            match batch::run_batch(&scene, &opts, Some(&INTERRUPT)) {
                Ok(done) if !done.state.complete => {
                    eprintln!(
                        "interrupted: {} of {} runs done, written to {}; finish with the same command and --resume",
                        done.state.done,
                        done.state.total,
                        opts.out.display()
                    );
                    ExitCode::from(130)
                }
                Ok(done) => {
                    if !quiet {
                        out!(
                            "{}",
                            std::fs::read_to_string(opts.out.join("aggregate.md"))
                                .unwrap_or_default()
                        );
                        eprintln!("{} runs -> {}", done.rows.len(), opts.out.display());
                    }
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    exit_of(&e)
                }
            }
        }
        Command::Estimate {
            scene,
            draws,
            seed,
            jobs,
            out,
            force,
            quiet,
        } => {
            let scene = match Scene::load(&scene) {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            if draws == 0 || jobs == Some(0) {
                eprintln!("error: --draws and --jobs must be at least 1");
                return ExitCode::from(2);
            }
            let opts = servo::estimate::EstimateOptions {
                draws,
                seed,
                jobs: jobs
                    .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
                out: out.unwrap_or_else(|| servo::estimate::default_out(&scene)),
                force,
            };
            match servo::estimate::run(&scene, &opts) {
                Ok((rows, dir)) => {
                    if !quiet {
                        out!(
                            "{}",
                            servo::estimate::markdown(&servo::estimate::summarize(&rows))
                        );
                        eprintln!("{draws} draws -> {}", dir.display());
                    }
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    exit_of(&e)
                }
            }
        }
        Command::Merge {
            dirs,
            out,
            force,
            quiet,
            partial,
        } => match batch::merge(&dirs, &out, force, partial) {
            Ok((rows, state)) => {
                if quiet {
                    return ExitCode::SUCCESS;
                }
                eprintln!(
                    "merged {} rows from {} folders -> {}{}",
                    rows.len(),
                    dirs.len(),
                    out.display(),
                    if state.partial {
                        format!(" (partial: shards {})", state.shard)
                    } else {
                        String::new()
                    }
                );
                ExitCode::SUCCESS
            }
            Err(e @ batch::MergeError::Refused(_)) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
            Err(batch::MergeError::Io(e)) => {
                eprintln!("error: {e}");
                exit_of(&e)
            }
        },
        Command::Check {
            dir,
            baseline,
            allow_incomplete,
        } => match batch::check(&dir, &baseline, allow_incomplete) {
            Ok(report) if report.passed() => {
                if let Some(why) = &report.incomplete {
                    eprintln!("warning: {why}");
                }
                outln!("{} bounds hold", report.verdicts.len());
                ExitCode::SUCCESS
            }
            Ok(report) => {
                if let Some(why) = &report.incomplete {
                    eprintln!("warning: {why}");
                }
                out!("{}", report.failures());
                ExitCode::from(1)
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
        Command::Plot { dir, .. } if !dir.is_dir() => {
            eprintln!(
                "error: {}: no such folder (a run or batch folder servo wrote)",
                dir.display()
            );
            ExitCode::from(2)
        }
        Command::Plot { dir, dpi } => {
            match servo::plot::plot(&dir, &servo::plot::PlotOptions { dpi }) {
                Ok(files) => {
                    for f in files {
                        outln!("{}", f.display());
                    }
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Compare { dir } => match servo::compare::collect(&dir).and_then(|rows| {
            out!("{}", servo::compare::text_table(&rows));
            servo::compare::write(&dir, &rows)
        }) {
            Ok(paths) => {
                eprintln!("wrote {} and {}", paths[0].display(), paths[1].display());
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                exit_of(&e)
            }
        },
        Command::Bench {
            scene,
            law,
            steps,
            logs,
            json,
        } => {
            if steps == 0 || steps > servo::bench::MAX_STEPS {
                eprintln!(
                    "error: --steps {steps}: expected 1 to {} steps to time (every step's stage \
                     times are kept for the percentiles: run several benches for more)",
                    servo::bench::MAX_STEPS
                );
                return ExitCode::from(2);
            }
            let law: Vec<String> = law.into_iter().collect();
            let loaded = match &scene {
                Some(path) => load(path, &law),
                None => Scene::parse(
                    std::path::Path::new("configs/four-planes.toml"),
                    include_str!("../configs/four-planes.toml"),
                )
                .map_err(|e| {
                    eprintln!("error: {e}");
                    ExitCode::from(2)
                })
                .and_then(|s| laws_of(s, &law)),
            };
            let (scene, laws) = match loaded {
                Ok(x) => x,
                Err(code) => return code,
            };
            let options = servo::bench::BenchOptions {
                steps,
                loop_steps: steps,
                logs,
                ..Default::default()
            };
            let report = servo::bench::bench(&scene, laws[0], &options);
            if json {
                match serde_json::to_string_pretty(&report) {
                    Ok(text) => outln!("{text}"),
                    Err(e) => {
                        eprintln!("error: {e}");
                        return ExitCode::FAILURE;
                    }
                }
            } else {
                out!("{}", report.table());
            }
            ExitCode::SUCCESS
        }
        Command::Run {
            scene,
            law,
            out,
            force,
            quiet,
            mcap_compression,
            image_every,
            log_every,
            batch_run,
        } => {
            let compression = match parse_compression(&mcap_compression) {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            let replay = match batch_run.as_deref().map(parse_batch_run).transpose() {
                Ok(r) => r,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            let (mut scene, laws) = match load(&scene, &law) {
                Ok(x) => x,
                Err(code) => return code,
            };
            if let Some((seed, run)) = replay {
                let Some(s) = batch::run_scene(&scene, seed, run) else {
                    eprintln!(
                        "error: --batch-run {seed}:{run}: no start of this run sees a plane \
                         (its status in runs.csv is invalid_start)"
                    );
                    return ExitCode::from(2);
                };
                scene = s;
            }
            install_interrupt_handler();
            let mut code = ExitCode::SUCCESS;
            for (k, l) in laws.iter().enumerate() {
                // A replayed batch run writes where its batch's full logs go, unless told.
                let out = match (&out, replay) {
                    (Some(o), _) if laws.len() > 1 => Some(o.join(l.name())),
                    (Some(o), _) => Some(o.clone()),
                    (None, Some((_, run))) => {
                        Some(batch::run_dir(&batch::default_out(&scene), run, *l))
                    }
                    (None, None) => None,
                };
                let opts = RunOptions {
                    out,
                    force,
                    progress: !quiet,
                    logs: LogOptions {
                        compression,
                        image_every,
                        log_every,
                    },
                };
                match experiment::run(&scene, *l, &opts, Some(&INTERRUPT)) {
                    Ok(r) => {
                        if !quiet {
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
                    }
                    Err(e) => {
                        eprintln!("error: {}: {e}", l.name());
                        code = exit_of(&e);
                    }
                }
                if INTERRUPT.load(Ordering::SeqCst) {
                    // The run of this law was cut short (its summary says `interrupted`); the
                    // laws after it are not run, and the exit status says so.
                    let rest: Vec<&str> = laws[k + 1..].iter().map(|l| l.name()).collect();
                    if !rest.is_empty() {
                        eprintln!(
                            "servo: interrupted during {}: not run: {}",
                            l.name(),
                            rest.join(", ")
                        );
                    }
                    return ExitCode::from(130);
                }
            }
            code
        }
    }
}

/// The scene file and the laws to run (`--law`, or the scene's), or the exit code of the error
/// (printed).
fn load(path: &std::path::Path, laws: &[String]) -> Result<(Scene, Vec<LawKind>), ExitCode> {
    let scene = Scene::load(path).map_err(|e| {
        eprintln!("error: {e}");
        ExitCode::from(2)
    })?;
    laws_of(scene, laws)
}

/// The scene with the laws of `--law` (default: the scene's), each named once.
fn laws_of(scene: Scene, laws: &[String]) -> Result<(Scene, Vec<LawKind>), ExitCode> {
    let laws: Result<Vec<LawKind>, String> = if laws.is_empty() {
        Ok(vec![scene.control.law])
    } else {
        laws.iter().map(|l| l.trim().parse()).collect()
    };
    let laws = laws.map_err(|e| {
        eprintln!("error: --law: {e}");
        ExitCode::from(2)
    })?;
    if let Some(twice) = laws
        .iter()
        .enumerate()
        .find_map(|(i, l)| laws[..i].contains(l).then_some(l))
    {
        eprintln!(
            "error: --law: {} is listed twice: name each law once",
            twice.name()
        );
        return Err(ExitCode::from(2));
    }
    Ok((scene, laws))
}

/// A short human-readable description of a valid scene.
fn describe(s: &Scene) -> String {
    let world = s.world();
    // One viewpoint each for the start and the goal (not one per plane).
    let (from_start, from_goal) = (world.viewpoint(&s.start), world.viewpoint(&s.goal));
    let seen = |view, range: std::ops::Range<usize>| {
        range
            .filter(|&f| world.observe_from(view, f).is_some())
            .count()
    };
    let rel = s.goal.inverse() * s.start;
    let mut out = format!(
        "scene {:?}: valid\n  camera {}x{} px, f = ({}, {}), c = ({}, {})\n  start -> goal: {:.3} m, {:.1} deg\n  law {}, gain {}, dt {} s, max_steps {}\n  noise: pixel {} px, drift {} px/step, seed {}\n  planes:\n",
        s.name,
        s.camera.width,
        s.camera.height,
        s.camera.fx,
        s.camera.fy,
        s.camera.cx,
        s.camera.cy,
        rel.translation.vector.norm(),
        rel.rotation.angle().to_degrees(),
        s.control.law,
        s.control.gain,
        s.control.dt,
        s.control.max_steps,
        s.noise.pixel_sigma,
        s.noise.drift_sigma,
        s.noise.seed,
    );
    for p in &s.planes {
        out += &format!(
            "    {:<12} {:>3} features, {:>3} seen from the start, {:>3} from the goal{}\n",
            p.name,
            p.features.len(),
            seen(&from_start, p.features.clone()),
            seen(&from_goal, p.features.clone()),
            if p.two_sided { ", two-sided" } else { "" }
        );
    }
    out
}

/// The exit status of an I/O error (the README's exit-status table): 2 when the command could
/// not start because of what it was given (a missing input path, an output folder that exists
/// or is not servo's, a path naming no folder), 1 for a failure during the work.
fn exit_of(e: &std::io::Error) -> ExitCode {
    use std::io::ErrorKind::{AlreadyExists, InvalidInput, NotFound};
    match e.kind() {
        AlreadyExists | InvalidInput | NotFound => ExitCode::from(2),
        _ => ExitCode::FAILURE,
    }
}

/// `SEED:RUN` of `--batch-run`.
fn parse_batch_run(text: &str) -> Result<(u64, u64), String> {
    let parsed = text
        .split_once(':')
        .and_then(|(s, r)| Some((s.trim().parse().ok()?, r.trim().parse().ok()?)));
    parsed.ok_or_else(|| {
        format!(
            "--batch-run {text:?}: expected SEED:RUN, the batch's --seed and a run number of its \
             runs.csv (e.g. 7:355)"
        )
    })
}

fn parse_compression(name: &str) -> Result<Compression, String> {
    Compression::parse(name).ok_or_else(|| {
        format!(
            "--mcap-compression {name:?}: expected {}",
            Compression::CHOICES
        )
    })
}
