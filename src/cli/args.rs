//! The command line as clap parses it: one `Args` struct a subcommand, each option parsed into
//! its type where it is read (a law, a shard, a compression, a replayed run), so that a bad
//! value is refused with its option's name before any work.

use clap::{Args, Parser, Subcommand, ValueEnum};
use servo::batch::Logs;
use servo::control::LawKind;
use servo::log::{Compression, LogOptions};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "servo",
    version,
    about = "Homography-based visual servoing simulator"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Run the closed servo loop on a scene and write its logs.
    Run(RunArgs),
    /// Check a scene file and print a summary of it.
    Validate {
        /// Scene file (TOML).
        scene: PathBuf,
    },
    /// Run many random starts of a scene (drawn from its [batch] table), for one or more laws.
    Batch(BatchArgs),
    /// Accuracy of every motion estimator at N poses drawn like batch starts, on the same
    /// measurements: joint, fused, plane:<name>, best-plane, optimum.
    Estimate(EstimateArgs),
    /// Combine shard folders into the tables of the whole batch.
    Merge(MergeArgs),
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
    Check(CheckArgs),
    /// Figures of a run folder, a multi-law folder or a batch folder (SVG and PNG, under the
    /// folder's figures/).
    Plot(PlotArgs),
    /// Time the stages of a servo step on a scene (median, p90, mean) and the whole loop.
    Bench(BenchArgs),
    /// Compare the runs of a scene (runs/<name>/<law>/): print a table, write compare.csv and
    /// compare.md.
    Compare {
        /// Folder holding one folder per law.
        dir: PathBuf,
    },
}

/// The options of a run's logs, shared by `run` and `batch --logs full`.
#[derive(Args)]
pub struct LogArgs {
    /// Chunk compression of run.mcap: none (fastest), lz4, or zstd (2.5x smaller).
    #[arg(long, default_value = "none", value_parser = compression)]
    pub mcap_compression: Compression,
    /// The camera's view (the planes, rendered) on /camera/image of run.mcap every N steps
    /// and at the last; 0 for none.
    #[arg(long, value_name = "N", default_value_t = LogOptions::IMAGE_EVERY)]
    pub image_every: u32,
    /// Log the rows (CSV) and per-step messages (MCAP) of every N-th step only, and of
    /// every step with an event and the last; summary.json still covers every step.
    #[arg(long, value_name = "N", default_value_t = 1,
          value_parser = clap::value_parser!(u32).range(1..))]
    pub log_every: u32,
}

impl LogArgs {
    pub fn options(&self) -> LogOptions {
        LogOptions {
            compression: self.mcap_compression,
            image_every: self.image_every,
            log_every: self.log_every,
        }
    }
}

#[derive(Args)]
pub struct RunArgs {
    /// Scene file (TOML).
    pub scene: PathBuf,
    #[arg(long, value_delimiter = ',', value_parser = law,
          help = laws_help("Law(s) to run instead of the scene's `[control] law`"))]
    pub law: Vec<LawKind>,
    /// Output folder (default `runs/<scene>/<law>`; with several laws, `DIR/<law>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace an existing output folder.
    #[arg(long)]
    pub force: bool,
    /// No progress bar and no summary line.
    #[arg(long, short)]
    pub quiet: bool,
    #[command(flatten)]
    pub logs: LogArgs,
    /// Replay run RUN of `servo batch --seed SEED` on this scene (the same start pose and
    /// noise) with every log; default output where `servo batch --logs full` writes it,
    /// `runs/<scene>/batch/runs/<RUN>/<law>`.
    #[arg(long, value_name = "SEED:RUN", value_parser = batch_run)]
    pub batch_run: Option<(u64, u64)>,
}

/// `--logs` of `servo batch`.
#[derive(Clone, Copy, ValueEnum)]
pub enum LogsArg {
    /// The batch's tables only.
    None,
    /// And each run's summary.json.
    Summary,
    /// And all of each run's logs.
    Full,
}

impl From<LogsArg> for Logs {
    fn from(l: LogsArg) -> Self {
        match l {
            LogsArg::None => Logs::None,
            LogsArg::Summary => Logs::Summary,
            LogsArg::Full => Logs::Full,
        }
    }
}

#[derive(Args)]
pub struct BatchArgs {
    /// Scene file (TOML).
    pub scene: PathBuf,
    /// Number of runs (of the whole batch, before sharding).
    #[arg(long, default_value_t = 100, value_parser = runs)]
    pub runs: u64,
    /// Batch seed: run i uses a seed derived from (seed, i) only.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, value_delimiter = ',', value_parser = law,
          help = laws_help("Law(s) (default: the scene's)"))]
    pub law: Vec<LawKind>,
    /// K/M: run only the K-th of M disjoint slices (K from 1).
    #[arg(long, default_value = "1/1", value_parser = shard)]
    pub shard: (u64, u64),
    /// Parallel jobs (default: the number of cores).
    #[arg(long, value_parser = jobs)]
    pub jobs: Option<usize>,
    /// Output folder (default runs/<name>/batch).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// What to keep of each run: none, summary (its summary.json) or full (all its logs).
    #[arg(long, value_enum, default_value = "none")]
    pub logs: LogsArg,
    #[command(flatten)]
    pub log_options: LogArgs,
    /// Replace an existing batch in the output folder.
    #[arg(long)]
    pub force: bool,
    /// Finish an interrupted batch in the output folder (same options), keeping its runs.
    #[arg(long)]
    pub resume: bool,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

#[derive(Args)]
pub struct EstimateArgs {
    /// Scene file (TOML).
    pub scene: PathBuf,
    /// Number of poses (draw i is the first frame of run i of `servo batch --seed S`).
    #[arg(long, default_value_t = 100, value_parser = draws)]
    pub draws: u64,
    /// Seed: draw i uses a seed derived from (seed, i) only.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Parallel jobs (default: the number of cores).
    #[arg(long, value_parser = jobs)]
    pub jobs: Option<usize>,
    /// Output folder (default runs/<name>/estimate).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace an estimate folder servo wrote.
    #[arg(long)]
    pub force: bool,
    /// Print no table.
    #[arg(long, short)]
    pub quiet: bool,
}

#[derive(Args)]
pub struct MergeArgs {
    /// Shard folders (each with a runs.csv).
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing batch folder servo wrote (as `servo batch --force`).
    #[arg(long)]
    pub force: bool,
    /// No summary line.
    #[arg(long, short)]
    pub quiet: bool,
    /// Merge the shards given even if some of the batch's are missing (the merged
    /// batch.json then says `"partial": true` and is not complete).
    #[arg(long)]
    pub partial: bool,
}

#[derive(Args)]
pub struct CheckArgs {
    /// A batch folder (runs.csv) or a run folder (summary.json).
    pub dir: PathBuf,
    /// Baseline TOML: one table per law, `metric = ">= value"`.
    #[arg(long)]
    pub baseline: PathBuf,
    /// Check an interrupted batch's finished runs (with a warning) instead of refusing it.
    #[arg(long)]
    pub allow_incomplete: bool,
}

#[derive(Args)]
pub struct PlotArgs {
    /// A run folder (steps.csv ...), a multi-law folder (`servo run --law a,b`: one run
    /// folder per law, drawn on shared axes) or a batch folder (runs.csv).
    pub dir: PathBuf,
    /// Resolution of the PNGs, pixels an inch (50 to 600; figures are 8 to 11 inches wide).
    #[arg(long, default_value_t = 150, value_parser = clap::value_parser!(u32).range(50..=600))]
    pub dpi: u32,
}

#[derive(Args)]
pub struct BenchArgs {
    /// Scene file (TOML); default: the benchmark scene `configs/four-planes.toml`, built
    /// into the binary (so that `servo bench` runs from any folder).
    pub scene: Option<PathBuf>,
    /// Law to time (default: the scene's).
    #[arg(long, value_parser = law)]
    pub law: Option<LawKind>,
    /// Steps timed stage by stage (and steps of the whole loop).
    #[arg(long, default_value_t = 20_000, value_parser = bench_steps)]
    pub steps: usize,
    /// Also time the loop writing its full logs (CSV + MCAP, to a temporary folder), in
    /// turns with the bare loop (three pairs, medians).
    #[arg(long)]
    pub logs: bool,
    /// Print the report as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// A law by its name (`--law`).
/// The help of a `--law` option: `what`, then every law's name (from [`LawKind::ALL`]).
fn laws_help(what: &str) -> String {
    let names: Vec<&str> = LawKind::ALL.iter().map(|l| l.name()).collect();
    format!("{what}, comma-separated: {}", names.join(", "))
}

fn law(name: &str) -> Result<LawKind, servo::control::UnknownLaw> {
    name.trim().parse()
}

/// `--mcap-compression`.
fn compression(name: &str) -> Result<Compression, String> {
    Compression::parse(name).ok_or_else(|| format!("expected {}", Compression::CHOICES))
}

/// `K/M` of `--shard`: the K-th of M slices, `1 <= K <= M`.
fn shard(text: &str) -> Result<(u64, u64), String> {
    text.split_once('/')
        .and_then(|(k, m)| Some((k.trim().parse::<u64>().ok()?, m.trim().parse::<u64>().ok()?)))
        .filter(|&(k, m)| m >= 1 && (1..=m).contains(&k))
        .ok_or_else(|| "expected K/M with 1 <= K <= M, e.g. 2/8".to_string())
}

/// `--runs`: at least one.
fn runs(text: &str) -> Result<u64, String> {
    match text.trim().parse::<u64>() {
        Ok(0) => Err("a batch needs at least one run".into()),
        Ok(n) => Ok(n),
        Err(_) => Err("expected a number of runs".into()),
    }
}

/// `--draws`: from one to [`servo::estimate::MAX_DRAWS`] (every row is held until the tables
/// are written).
fn draws(text: &str) -> Result<u64, String> {
    let most = servo::estimate::MAX_DRAWS;
    match text.trim().parse::<u64>() {
        Ok(0) => Err("expected at least 1 pose".into()),
        Ok(n) if n > most => Err(format!(
            "at most {most} poses a call (their rows are held in memory): run several with \
             other --seed values"
        )),
        Ok(n) => Ok(n),
        Err(_) => Err("expected a number of poses".into()),
    }
}

/// `--jobs`: at least one.
fn jobs(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(0) => Err("expected at least 1 (leave it out for one job a core)".into()),
        Ok(n) => Ok(n),
        Err(_) => Err("expected a number of jobs".into()),
    }
}

/// `SEED:RUN` of `--batch-run`.
fn batch_run(text: &str) -> Result<(u64, u64), String> {
    let parsed = text
        .split_once(':')
        .and_then(|(s, r)| Some((s.trim().parse().ok()?, r.trim().parse().ok()?)));
    parsed.ok_or_else(|| {
        "expected SEED:RUN, the batch's --seed and a run number of its runs.csv (e.g. 7:355)"
            .to_string()
    })
}

/// `--steps` of `servo bench`: 1 to [`servo::bench::MAX_STEPS`].
fn bench_steps(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(steps) if (1..=servo::bench::MAX_STEPS).contains(&steps) => Ok(steps),
        _ => Err(format!(
            "expected 1 to {} steps to time (every step's stage times are kept for the \
             percentiles: run several benches for more)",
            servo::bench::MAX_STEPS
        )),
    }
}
