//! Experiments at scale: many random starts of one scene, for one or several laws, in
//! parallel, sharded across machines, summarised per law, and checked against baselines.
//!
//! Run `i` of a batch with seed `S` uses the seed `splitmix64(S, i)` for its start pose and its
//! noise, so its result depends on `(S, i)` only: not on `--jobs`, nor on the sharding.

mod check;
mod error;
mod lock;
mod merge;
mod table;

pub use check::{check, CheckError, CheckReport};
pub use error::BatchError;
pub use merge::{merge, MergeError};
pub use table::{
    aggregate, aggregate_header, read_runs, runs_header, write_tables, AggregateRow, LawName,
    RunRow, RunStatus,
};

use crate::control::{make_controller, Controller, LawKind, Setup};
use crate::geometry::{exp_se3, Pose, Twist};
use crate::log::{Kind, OutputDir};
use crate::scene::{BatchSpec, Scene};
use crate::sim;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// Most runs one `servo batch` process takes (its rows are held until the tables are
/// written): more is cut into shards.
pub const MAX_SHARD_RUNS: u64 = 10_000_000;

/// Most worker threads of a batch (`--jobs` above is clamped): one run a core is the point, and
/// a pool of 100,000 threads only costs their start.
pub const MAX_JOBS: usize = 256;

/// What a batch keeps of each run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Logs {
    /// Only the batch tables.
    None,
    /// Plus each run's `summary.json`.
    Summary,
    /// Plus each run's complete logs (CSV, MCAP).
    Full,
}

/// A batch to run.
#[derive(Debug, Clone)]
pub struct BatchOptions {
    /// Runs of the whole batch (before sharding).
    pub runs: u64,
    /// The batch seed: run `i` uses `splitmix64(seed, i)`.
    pub seed: u64,
    /// The laws each run is run with.
    pub laws: Vec<BatchLaw>,
    /// `(k, m)`: the k-th (1-based) of m disjoint slices: runs with `i % m == k - 1`.
    pub shard: (u64, u64),
    /// Worker threads (one run a thread).
    pub jobs: usize,
    /// The batch folder.
    pub out: PathBuf,
    /// What each run keeps beyond its row of `runs.csv`.
    pub logs: Logs,
    /// What each run's logs hold (with full logs).
    pub log_options: crate::log::LogOptions,
    /// Replace a batch folder servo wrote.
    pub force: bool,
    /// Continue an interrupted batch in `out`: keep its finished runs, run the others.
    pub resume: bool,
    /// Show a progress bar (on a terminal).
    pub progress: bool,
}

/// `batch.json`: what a batch folder holds, what produced it, and whether it is complete.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BatchState {
    /// The scene, its hash, and the build that ran the batch.
    #[serde(flatten)]
    pub provenance: crate::log::Provenance,
    /// Runs of the whole batch.
    pub runs: u64,
    /// The batch seed.
    pub seed: u64,
    /// The laws, by name.
    pub laws: Vec<String>,
    /// The shard, `K/M`.
    pub shard: String,
    /// Rows in `runs.csv`, and rows the (shard of the) batch has in all.
    pub done: u64,
    /// Rows the (shard of the) batch has in all.
    pub total: u64,
    /// False after an interrupt: `servo batch ... --resume` finishes it.
    pub complete: bool,
    /// A merge of only some of the shards (`servo merge --partial`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub partial: bool,
}

impl BatchState {
    /// Reads `DIR/batch.json`.
    pub fn read(dir: &Path) -> std::io::Result<Self> {
        let path = dir.join("batch.json");
        let text = std::fs::read_to_string(&path)
            .map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
        serde_json::from_str(&text).map_err(|e| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!(
                    "{}: {e} (not a servo batch folder, or written by an older servo)",
                    path.display()
                ),
            )
        })
    }

    /// Writes `DIR/batch.json` (through a temporary file).
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        let json = serde_json::to_string_pretty(self).expect("state serialises") + "\n";
        crate::log::write_atomic(&dir.join("batch.json"), json.as_bytes())
    }
}

/// How a batch call ended.
#[derive(Debug, Clone)]
pub struct BatchOutcome {
    /// Every row written, sorted by run then law.
    pub rows: Vec<RunRow>,
    /// What `batch.json` says of the batch.
    pub state: BatchState,
}

/// The seed of run `i` of a batch seeded `seed` (SplitMix64 of the pair).
pub fn run_seed(seed: u64, i: u64) -> u64 {
    let mut z = seed
        ^ i.wrapping_mul(0x9e37_79b9_7f4a_7c15)
            .wrapping_add(0x6a09_e667_f3bc_c909);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A random start drawn from `[batch]` with the run's seed: `None` when 1000 draws all fail
/// the visibility constraint. A plane is in view at a start when a homography can be estimated
/// from its exact pixels: 4 or more of its features seen both from the start and in the goal
/// image, not all on a line (a start that sees one row of a grid gives no law anything to
/// start from).
pub fn draw_start(scene: &Scene, spec: &BatchSpec, seed: u64) -> Option<Pose> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(1);
    let world = scene.world();
    let goal_view = world.viewpoint(&scene.world_from_goal);
    let (mut cur, mut goal) = (Vec::new(), Vec::new());
    let mut in_view = |view: &crate::world::Viewpoint, features: std::ops::Range<usize>| {
        cur.clear();
        goal.clear();
        for f in features {
            if let (Some(p), Some(q)) = (
                world.observe_from(view, f),
                world.observe_from(&goal_view, f),
            ) {
                cur.push(scene.camera.to_normalized(&p));
                goal.push(scene.camera.to_normalized(&q));
            }
        }
        crate::vision::homography::estimate(&cur, &goal).is_some()
    };
    let centre = if spec.around_start {
        scene.world_from_start
    } else {
        scene.world_from_goal
    };
    let need = if spec.all_planes_visible {
        scene.planes.len()
    } else {
        1
    };
    for _ in 0..1000 {
        let b = spec.position_box;
        let offset = [
            rng.gen_range(-b[0]..=b[0]),
            rng.gen_range(-b[1]..=b[1]),
            rng.gen_range(-b[2]..=b[2]),
        ];
        // A uniform axis (normalised Gaussian) and a uniform angle.
        let axis: nalgebra::Vector3<f64> = loop {
            let v = nalgebra::Vector3::new(
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
            );
            let n = v.norm();
            if n > 1e-3 && n <= 1.0 {
                break v / n;
            }
        };
        let angle: f64 = rng.gen_range(0.0..=spec.max_rotation_deg.to_radians());
        let w = axis * angle;
        let step = exp_se3(&Twist::translation(nalgebra::Vector3::from(offset)))
            * exp_se3(&Twist::rotation(w));
        let start = centre * step;
        let view = world.viewpoint(&start);
        let seen = scene
            .planes
            .iter()
            .filter(|p| in_view(&view, p.features.clone()))
            .count();
        if seen >= need {
            return Some(start);
        }
    }
    None
}

/// The scene of run `run` of a batch seeded `seed`, as [`run_one`] runs it: the start drawn
/// from `[batch]` with the run's seed, and that seed for the noise (`servo run --batch-run`
/// replays a run of a batch with it). `None` when no start can be drawn (the run's status is
/// `invalid_start`).
pub fn run_scene(scene: &Scene, seed: u64, run: u64) -> Option<Scene> {
    let seed = run_seed(seed, run);
    let mut s = scene.clone();
    s.world_from_start = draw_start(scene, &scene.batch, seed)?;
    s.noise.seed = seed;
    Some(s)
}

/// The default folder of a batch of `scene`, `runs/<scene>/batch`.
pub fn default_out(scene: &Scene) -> PathBuf {
    PathBuf::from("runs").join(&scene.name).join("batch")
}

/// The folder of run `run`'s logs for the law named `law` in the batch folder `out` (`--logs
/// summary|full`).
pub fn run_dir(out: &std::path::Path, run: u64, law: &str) -> PathBuf {
    out.join("runs").join(format!("{run:06}")).join(law)
}

/// Makes a fresh law for each run of a batch from the scene's [`Setup`].
pub type LawFactory = std::sync::Arc<dyn Fn(&Setup) -> Box<dyn Controller> + Send + Sync>;

/// A law of a batch: built in, or made for each run by a factory (a law written outside the
/// crate, such as a Python law) under a name of its own.
#[derive(Clone)]
pub enum BatchLaw {
    /// A built-in law.
    BuiltIn(LawKind),
    /// A law made by `make` for each run, named `name` in the tables (never a built-in law's).
    External {
        /// Its name in the tables and run folders.
        name: String,
        /// Makes the law of one run.
        make: LawFactory,
    },
}

impl BatchLaw {
    /// The law's name in the tables.
    pub fn name(&self) -> &str {
        match self {
            BatchLaw::BuiltIn(k) => k.name(),
            BatchLaw::External { name, .. } => name,
        }
    }

    /// Its name as a row of `runs.csv` holds it.
    pub fn law_name(&self) -> LawName {
        match self {
            BatchLaw::BuiltIn(k) => LawName::BuiltIn(*k),
            BatchLaw::External { name, .. } => LawName::External(name.clone()),
        }
    }

    /// A fresh law for one run.
    fn controller(&self, setup: &Setup) -> Box<dyn Controller> {
        match self {
            BatchLaw::BuiltIn(k) => make_controller(*k, setup),
            BatchLaw::External { make, .. } => make(setup),
        }
    }
}

impl From<LawKind> for BatchLaw {
    fn from(k: LawKind) -> Self {
        BatchLaw::BuiltIn(k)
    }
}

impl std::fmt::Debug for BatchLaw {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BatchLaw::BuiltIn(k) => write!(f, "BuiltIn({})", k.name()),
            BatchLaw::External { name, .. } => write!(f, "External({name})"),
        }
    }
}

/// One run of a batch, for one law, its logs (with `--logs summary|full`) written into the
/// batch folder being written, `work`; never panics (a panic inside is caught and recorded).
/// The run's folders are created only as real folders below `work` (never through a link),
/// and a run folder left by an interrupted run of a resumed batch is replaced.
fn run_one(
    scene: &Scene,
    law: &BatchLaw,
    run: u64,
    opts: &BatchOptions,
    work: &Path,
    interrupt: Option<&AtomicBool>,
) -> std::io::Result<RunRow> {
    let Some(s) = run_scene(scene, opts.seed, run) else {
        return Ok(RunRow::failed(
            run,
            law.law_name(),
            run_seed(opts.seed, run),
            None,
            RunStatus::InvalidStart,
            "no start in view could be drawn".into(),
        ));
    };
    let start = s.world_from_start;
    let outcome = guarded(|| -> Result<crate::log::Summary, String> {
        // The run's folder below `work`; `whole`: created too (else only its parents).
        let folder = |whole: bool| -> Result<PathBuf, String> {
            let rel = run_dir(Path::new(""), run, law.name());
            let make = if whole {
                rel.as_path()
            } else {
                rel.parent().expect("runs/NNNNNN")
            };
            crate::log::create_dirs_within(work, make).map_err(|e| e.to_string())?;
            Ok(work.join(rel))
        };
        match opts.logs {
            Logs::Full => {
                let o = crate::experiment::RunOptions {
                    out: Some(folder(false)?),
                    force: opts.resume,
                    progress: false,
                    logs: opts.log_options,
                };
                let mut c = law.controller(&s.setup());
                crate::experiment::run_controller(&s, law.name(), c.as_mut(), &o, interrupt)
                    .map(|r| r.summary)
                    .map_err(|e| e.to_string())
            }
            Logs::None | Logs::Summary => {
                let mut c = law.controller(&s.setup());
                let out = sim::run(&s, c.as_mut(), &mut sim::NoRecorder, interrupt)
                    .map_err(|e| e.to_string())?;
                let summary = crate::log::Summary::new(&s, law.name(), &out, &c.reconstruction());
                if opts.logs == Logs::Summary {
                    let dir = folder(true)?;
                    crate::log::write_atomic(
                        &dir.join("summary.json"),
                        summary.to_json().as_bytes(),
                    )
                    .map_err(|e| e.to_string())?;
                }
                Ok(summary)
            }
        }
    });
    match outcome {
        Ok(Ok(summary)) => Ok(RunRow::from_summary(
            run,
            law.law_name(),
            Some(&start),
            &summary,
        )),
        // The run's logs could not be written: the batch's own output failed.
        Ok(Err(why)) => Err(std::io::Error::other(format!(
            "run {run} of {}: {why}",
            law.name()
        ))),
        Err(message) => Ok(RunRow::failed(
            run,
            law.law_name(),
            s.noise.seed,
            Some(&start),
            RunStatus::Panicked,
            message,
        )),
    }
}

/// Runs one run's `body`, a panic caught as its message (`Err`): a bug that panics in one run
/// ends that run as `panicked`, with the message in its `reason`, and the batch goes on.
fn guarded<T>(body: impl FnOnce() -> T) -> Result<T, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(body)).map_err(|panic| {
        panic
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "a panic without a message".into())
    })
}

/// Runs a batch (or its shard) and writes `runs.csv`, `aggregate.csv` and `aggregate.md` into
/// `opts.out`. Returns the rows, sorted by run then law.
pub fn run_batch(
    scene: &Scene,
    opts: &BatchOptions,
    interrupt: Option<&AtomicBool>,
) -> Result<BatchOutcome, BatchError> {
    use rayon::prelude::*;
    let (k, m) = opts.shard;
    let mut state = BatchState {
        provenance: crate::log::Provenance::of(scene),
        runs: opts.runs,
        seed: opts.seed,
        laws: opts.laws.iter().map(|l| l.name().to_string()).collect(),
        shard: format!("{k}/{m}"),
        done: 0,
        total: 0,
        complete: false,
        partial: false,
    };
    let mut done: Vec<RunRow> = Vec::new();
    // A new batch is created under a temporary name and, once its batch.json says what it is
    // and that it is not complete, renamed to its final name (`--force` replacing a batch
    // folder servo wrote, whole); from then on it is written in place, like a resumed one.
    // Every finished run is appended to its journal at once, so that `--resume` after any
    // kill keeps it.
    let resuming = opts.resume && std::fs::symlink_metadata(&opts.out).is_ok();
    // A batch folder another live servo is writing is neither replaced nor resumed.
    if let Some(pid) = lock::holder(&opts.out) {
        return Err(lock::busy(pid, &opts.out));
    }
    let dir = if resuming {
        OutputDir::in_place(&opts.out, Kind::Batch)?
    } else {
        OutputDir::create(&opts.out, opts.force, Kind::Batch)?
    };
    let mut held = None;
    if resuming {
        held = Some(lock::BatchLock::acquire(dir.path())?);
        let work = dir.path();
        let old = BatchState::read(work).map_err(|e| {
            std::io::Error::other(format!("cannot resume {}: {e}", opts.out.display()))
        })?;
        if let Some((field, was, now)) = old.provenance.mismatch(&state.provenance) {
            return Err(BatchError::Refused(format!(
                "{} was run with another {field} ({was}; now {now}): a resumed batch must be run \
                 on the same scene file by the same servo; start a new batch instead",
                opts.out.display()
            )));
        }
        if (old.runs, old.seed, &old.laws, &old.shard)
            != (state.runs, state.seed, &state.laws, &state.shard)
        {
            return Err(BatchError::Refused(format!(
                "{} holds another batch ({} runs, seed {}, laws {}, shard {}): resume with the same options",
                opts.out.display(),
                old.runs,
                old.seed,
                old.laws.join(","),
                old.shard
            )));
        }
        if work.join("runs.csv").exists() {
            done = read_runs(&work.join("runs.csv"))?;
        }
        done.extend(table::read_journal(work)?);
        let mut seen = std::collections::HashSet::new();
        done.retain(|r| seen.insert((r.run, r.law.clone())));
    }
    // The shard's runs k-1, k-1+m, ... (stepping, not filtering all of 0..runs: a shard of
    // 2^64 - 1 runs in 2^64 - 1 slices is one run); finished ones found through a set.
    let shard_runs = (k - 1..opts.runs).step_by(usize::try_from(m).unwrap_or(usize::MAX));
    let finished: std::collections::HashSet<(u64, &str)> =
        done.iter().map(|r| (r.run, r.law.name())).collect();
    let mut total = 0u64;
    let jobs: Vec<(u64, &BatchLaw)> = shard_runs
        .flat_map(|i| opts.laws.iter().map(move |l| (i, l)))
        .inspect(|_| total += 1)
        .filter(|(i, l)| !finished.contains(&(*i, l.name())))
        .collect();
    drop(finished);
    state.total = total;
    state.done = done.len() as u64;
    let dir = if resuming {
        dir
    } else {
        // Locked before it takes its final name.
        held = Some(lock::BatchLock::acquire(dir.path())?);
        crate::log::write_atomic(&dir.file("scene.toml"), scene.source.as_bytes())?;
        state.write(dir.path())?;
        let target = dir.commit()?;
        if let Some(l) = held.as_mut() {
            l.moved_to(&target);
        }
        OutputDir::in_place(&target, Kind::Batch)?
    };
    let work = dir.path().to_path_buf();
    let journal = table::Journal::open(&work)?;
    // The first failure of the batch's own output (a run's logs, the journal): no run starts
    // after it, and the batch ends with it (exit 1), its finished runs kept for --resume.
    let journal_error: std::sync::Mutex<Option<std::io::Error>> = std::sync::Mutex::new(None);
    let stop = AtomicBool::new(false);
    let bar = progress_bar(opts, jobs.len() as u64);
    let counts = Counts::new(&opts.laws);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.jobs.clamp(1, MAX_JOBS))
        .build()
        .map_err(|e| std::io::Error::other(e.to_string()))?;
    let fresh: Vec<RunRow> = pool.install(|| {
        jobs.par_iter()
            .filter_map(|&(i, law)| {
                if stop.load(Ordering::Relaxed)
                    || interrupt.is_some_and(|f| f.load(Ordering::Relaxed))
                {
                    return None;
                }
                // A run cut short by the interrupt is not finished: it is redone on resume.
                let row = match run_one(scene, law, i, opts, &work, interrupt) {
                    Ok(row) if row.status == RunStatus::Ended(sim::Status::Interrupted) => {
                        return None
                    }
                    Ok(row) => journal.append(&row).map(|()| row),
                    Err(e) => Err(e),
                };
                let row = match row {
                    Ok(row) => row,
                    Err(e) => {
                        stop.store(true, Ordering::Relaxed);
                        journal_error
                            .lock()
                            .unwrap_or_else(|e| e.into_inner())
                            .get_or_insert(e);
                        return None;
                    }
                };
                counts.add(law.name(), row.status.converged());
                if let Some(b) = &bar {
                    b.inc(1);
                    b.set_message(counts.message());
                }
                Some(row)
            })
            .collect()
    });
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if let Some(e) = journal_error
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
    {
        return Err(e.into());
    }
    let mut rows = done;
    rows.extend(fresh);
    rows.sort_by(|a, b| (a.run, a.law.name()).cmp(&(b.run, b.law.name())));
    state.done = rows.len() as u64;
    state.complete = state.done == state.total;
    write_tables(&work, &rows)?;
    crate::log::write_atomic(&work.join("scene.toml"), scene.source.as_bytes())?;
    state.write(&work)?;
    // Every journaled run is in runs.csv now.
    drop(journal);
    std::fs::remove_file(work.join(table::JOURNAL)).map_err(|e| {
        std::io::Error::new(
            e.kind(),
            format!("cannot remove {}: {e}", work.join(table::JOURNAL).display()),
        )
    })?;
    dir.commit()?;
    drop(held);
    Ok(BatchOutcome { rows, state })
}

fn progress_bar(opts: &BatchOptions, total: u64) -> Option<indicatif::ProgressBar> {
    use std::io::IsTerminal;
    if !opts.progress || !std::io::stderr().is_terminal() {
        return None;
    }
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} runs  {per_sec}  eta {eta}  {msg}",
        )
        .expect("valid template"),
    );
    Some(bar)
}

/// Converged / failed counts per law so far, for the progress bar.
struct Counts {
    laws: Vec<String>,
    ok: Vec<std::sync::atomic::AtomicU64>,
    failed: Vec<std::sync::atomic::AtomicU64>,
}

impl Counts {
    fn new(laws: &[BatchLaw]) -> Self {
        Self {
            laws: laws.iter().map(|l| l.name().to_string()).collect(),
            ok: laws.iter().map(|_| 0.into()).collect(),
            failed: laws.iter().map(|_| 0.into()).collect(),
        }
    }

    fn add(&self, law: &str, converged: bool) {
        let i = self
            .laws
            .iter()
            .position(|l| l == law)
            .expect("law of the batch");
        let c = if converged {
            &self.ok[i]
        } else {
            &self.failed[i]
        };
        c.fetch_add(1, Ordering::Relaxed);
    }

    fn message(&self) -> String {
        self.laws
            .iter()
            .enumerate()
            .map(|(i, l)| {
                format!(
                    "{l}: {} ok {} failed",
                    self.ok[i].load(Ordering::Relaxed),
                    self.failed[i].load(Ordering::Relaxed)
                )
            })
            .collect::<Vec<_>>()
            .join(" | ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panicking_run_is_caught_with_its_message() {
        assert_eq!(guarded(|| 7), Ok(7));
        let run = 2;
        let caught = guarded(|| -> u32 { panic!("fault injected into run {run}") });
        assert_eq!(caught, Err("fault injected into run 2".to_string()));
        assert_eq!(
            guarded(|| -> u32 { panic!("static") }),
            Err("static".into())
        );
        let odd = guarded(|| -> u32 { std::panic::panic_any(42u8) });
        assert_eq!(odd, Err("a panic without a message".into()));
    }

    #[test]
    fn a_panicked_run_is_a_row_of_runs_csv_with_its_reason() {
        let tmp = tempfile::tempdir().unwrap();
        let message = guarded(|| -> u32 { panic!("fault injected into run 2") }).unwrap_err();
        let rows = [RunRow::failed(
            2,
            LawKind::Proposed.into(),
            9,
            None,
            RunStatus::Panicked,
            message,
        )];
        write_tables(tmp.path(), &rows).unwrap();
        let read = read_runs(&tmp.path().join("runs.csv")).unwrap();
        assert_eq!(read.len(), 1);
        assert_eq!((read[0].run, read[0].status), (2, RunStatus::Panicked));
        assert_eq!(read[0].reason, "fault injected into run 2");
    }
}
