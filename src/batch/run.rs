//! Running a batch: its folder (new, or resumed and checked), its runs in parallel, each
//! journaled as it finishes, then its tables.

use super::aggregate::write_aggregates;
use super::consolidate::{self, consolidate, WINDOW};
use super::error::BatchError;
use super::starts::{run_scene, run_seed, run_values};
use super::table::{RunRow, RunStatus};
use super::MAX_JOBS;
use super::{
    lock, run_dir, table, BatchLaw, BatchOptions, BatchOutcome, BatchState, Logs, LogsRecord,
};
use crate::log::{Kind, OutputDir};
use crate::scene::Scene;
use crate::sim;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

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
    let values = run_values(scene, opts.seed, run);
    let vary = &scene.batch.vary;
    let images = scene.on_images();
    // Drawing the run's scene is guarded like the run: a bug there ends this run `panicked`,
    // not the batch.
    let failed = |status, reason: String| {
        RunRow::failed(
            run,
            law.law_name(),
            run_seed(opts.seed, run),
            None,
            status,
            reason,
        )
        .with_varied(vary, &values)
        .with_tracking(images)
    };
    let s = match guarded(|| run_scene(scene, opts.seed, run)) {
        Ok(Some(s)) => s,
        Ok(None) => {
            return Ok(failed(
                RunStatus::InvalidStart,
                "no start in view could be drawn".into(),
            ))
        }
        Err(message) => return Ok(failed(RunStatus::Panicked, message)),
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
        Ok(Ok(summary)) => Ok(
            RunRow::from_summary(run, law.law_name(), Some(&start), &summary)
                .with_varied(vary, &values)
                .with_tracking(images),
        ),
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
        )
        .with_varied(vary, &values)
        .with_tracking(images)),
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

/// Refuses to resume the batch folder `work` unless it holds this batch: the same scene file
/// and servo, log options, runs, seed, laws and shard as `state`.
fn check_resumable(work: &Path, opts: &BatchOptions, state: &BatchState) -> Result<(), BatchError> {
    let old = BatchState::read(work)
        .map_err(|e| std::io::Error::other(format!("cannot resume {}: {e}", opts.out.display())))?;
    if let Some((field, was, now)) = old.provenance.mismatch(&state.provenance) {
        return Err(BatchError::Refused(format!(
            "{} was run with another {field} ({was}; now {now}): a resumed batch must be run \
             on the same scene file by the same servo; start a new batch instead",
            opts.out.display()
        )));
    }
    if old.logs != state.logs {
        return Err(BatchError::Refused(format!(
            "{} was run with {}, and this resume asks for {}: resume with the same log options \
             (its runs would hold different logs)",
            opts.out.display(),
            LogsRecord::describe(old.logs.as_ref()),
            LogsRecord::describe(state.logs.as_ref())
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
    Ok(())
}

/// The jobs of a batch's shard, one bit each for whether it is done: job `j` is the shard's
/// `j / L`-th run and its `j % L`-th law (`L` laws). The shard `k/m` runs `k-1, k-1+m, ...`.
struct Jobs<'a> {
    laws: &'a [BatchLaw],
    first: u64,
    step: u64,
    total: u64,
    done: Vec<u64>,
    finished: u64,
}

impl<'a> Jobs<'a> {
    fn new(opts: &'a BatchOptions) -> Self {
        let (k, m) = opts.shard;
        // (Counted, not enumerated: a shard of 2^64 - 1 runs in 2^64 - 1 slices is one run.)
        let slices = if opts.runs >= k {
            (opts.runs - k) / m + 1
        } else {
            0
        };
        let total = slices.saturating_mul(opts.laws.len() as u64);
        Self {
            laws: &opts.laws,
            first: k - 1,
            step: m,
            total,
            done: vec![0; total.div_ceil(64) as usize],
            finished: 0,
        }
    }

    /// The run and law of job `j`.
    fn job(&self, j: u64) -> (u64, &'a BatchLaw) {
        let l = self.laws.len() as u64;
        (self.first + j / l * self.step, &self.laws[(j % l) as usize])
    }

    /// Marks the job of `row` done, refusing a row that is none of the shard's jobs.
    fn mark(&mut self, row: &RunRow) -> std::io::Result<()> {
        let law = self.laws.iter().position(|l| l.name() == row.law.name());
        let slice = row
            .run
            .checked_sub(self.first)
            .filter(|d| d % self.step == 0)
            .map(|d| d / self.step);
        let j = match (slice, law) {
            (Some(s), Some(l)) => s
                .checked_mul(self.laws.len() as u64)
                .and_then(|x| x.checked_add(l as u64))
                .filter(|&j| j < self.total),
            _ => None,
        };
        let Some(j) = j else {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!(
                    "run {} of {} is not a run of this batch or shard: not a table servo wrote \
                     for it",
                    row.run, row.law
                ),
            ));
        };
        let (word, bit) = ((j / 64) as usize, j % 64);
        if self.done[word] & (1 << bit) == 0 {
            self.done[word] |= 1 << bit;
            self.finished += 1;
        }
        Ok(())
    }

    /// The next window of at most [`WINDOW`] jobs not done, from job `*from` on (moved past
    /// them).
    fn window(&self, from: &mut u64) -> Vec<(u64, &'a BatchLaw)> {
        let mut window = Vec::with_capacity(WINDOW.min(self.total as usize));
        while *from < self.total && window.len() < WINDOW {
            let j = *from;
            *from += 1;
            if self.done[(j / 64) as usize] & (1 << (j % 64)) == 0 {
                window.push(self.job(j));
            }
        }
        window
    }
}

/// Runs a batch (or its shard) and writes `runs.csv`, `aggregate.csv` and `aggregate.md` into
/// `opts.out`, holding no more than a window of rows (`WINDOW`) in memory: each run's row
/// is journaled as it finishes, and the tables are written from the journal and the folder's
/// `runs.csv` at the end (a resumed batch's at its start too).
pub fn run_batch(
    scene: &Scene,
    opts: &BatchOptions,
    interrupt: Option<&AtomicBool>,
) -> Result<BatchOutcome, BatchError> {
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
        runs_sha256: None,
        logs: LogsRecord::of(opts.logs, &opts.log_options),
    };
    let mut jobs = Jobs::new(opts);
    let columns = table::Columns::of(scene);
    // A new batch is created under a temporary name and, once its batch.json says what it is
    // and that it is not complete, renamed to its final name (`--force` replacing a batch
    // folder servo wrote, whole); from then on it is written in place, like a resumed one.
    // Every finished run is appended to its journal at once, so that `--resume` after any
    // kill keeps it.
    let resuming = opts.resume && std::fs::symlink_metadata(&opts.out).is_ok();
    // A batch folder another live servo is writing is neither replaced nor resumed.
    if let Some(who) = lock::holder(&opts.out) {
        return Err(lock::busy(&who, &opts.out));
    }
    let dir = if resuming {
        OutputDir::in_place(&opts.out, Kind::Batch)?
    } else {
        OutputDir::create(&opts.out, opts.force, Kind::Batch)?
    };
    let mut held = None;
    state.total = jobs.total;
    if resuming {
        held = Some(lock::BatchLock::acquire(dir.path())?);
        check_resumable(dir.path(), opts, &state)?;
        // The runs it holds, in one sorted runs.csv (its journal's merged in), each marked
        // done: a resumed batch journals only the runs of this call.
        let written = consolidate(dir.path(), &columns, &state.laws, |row| jobs.mark(row))?;
        state.done = written.rows;
        state.runs_sha256 = Some(written.sha256);
        state.write(dir.path())?;
        remove_journal(dir.path())?;
        crate::log::remove_stale_run_files(&dir.path().join("runs"));
    }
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
    let journal = table::Journal::open(&work, &columns)?;
    run_jobs(scene, opts, &jobs, &work, &journal, interrupt)?;
    drop(journal);
    let written = consolidate(&work, &columns, &state.laws, |_| Ok(()))?;
    let aggregates = consolidate::aggregates(&work, &state.laws)?;
    write_aggregates(&work, &aggregates)?;
    state.done = written.rows;
    state.complete = state.done == state.total;
    state.runs_sha256 = Some(written.sha256);
    crate::log::write_atomic(&work.join("scene.toml"), scene.source.as_bytes())?;
    state.write(&work)?;
    // Every journaled run is in runs.csv now.
    remove_journal(&work)?;
    dir.commit()?;
    drop(held);
    Ok(BatchOutcome { aggregates, state })
}

/// Removes the batch folder `dir`'s journal, once its rows are in its `runs.csv`.
fn remove_journal(dir: &Path) -> std::io::Result<()> {
    let path = dir.join(table::JOURNAL);
    match std::fs::remove_file(&path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(std::io::Error::new(
            e.kind(),
            format!("cannot remove {}: {e}", path.display()),
        )),
        _ => Ok(()),
    }
}

/// Runs the jobs not done in parallel on `opts.jobs` threads, window by window (`WINDOW` in
/// run order, the next started once the last is journaled), each finished run appended to
/// `journal` at once and then dropped. The first failure of the batch's own output (a run's
/// logs, the journal) starts no run after it and is returned (exit 1), the finished runs kept
/// for `--resume`; a run cut short by `interrupt` is not finished (it is redone on resume).
fn run_jobs(
    scene: &Scene,
    opts: &BatchOptions,
    jobs: &Jobs,
    work: &Path,
    journal: &table::Journal,
    interrupt: Option<&AtomicBool>,
) -> Result<(), BatchError> {
    use rayon::prelude::*;
    let journal_error: std::sync::Mutex<Option<std::io::Error>> = std::sync::Mutex::new(None);
    let stop = AtomicBool::new(false);
    let bar = progress_bar(opts, jobs.total - jobs.finished);
    let counts = Counts::new(&opts.laws);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.jobs.clamp(1, MAX_JOBS))
        .build()
        .map_err(|e| std::io::Error::other(e.to_string()))?;
    let halted =
        || stop.load(Ordering::Relaxed) || interrupt.is_some_and(|f| f.load(Ordering::Relaxed));
    let mut from = 0;
    loop {
        let window = jobs.window(&mut from);
        if window.is_empty() || halted() {
            break;
        }
        pool.install(|| {
            window.par_iter().for_each(|&(i, law)| {
                if halted() {
                    return;
                }
                let row = match run_one(scene, law, i, opts, work, interrupt) {
                    Ok(row) if row.status == RunStatus::Ended(sim::Status::Interrupted) => return,
                    Ok(row) => journal.append(&row).map(|()| row),
                    Err(e) => Err(e),
                };
                match row {
                    Ok(row) => {
                        counts.add(law.name(), row.status.converged());
                        if let Some(b) = &bar {
                            b.inc(1);
                            b.set_message(counts.message());
                        }
                    }
                    Err(e) => {
                        stop.store(true, Ordering::Relaxed);
                        journal_error
                            .lock()
                            .unwrap_or_else(|e| e.into_inner())
                            .get_or_insert(e);
                    }
                }
            })
        });
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    match journal_error
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
    {
        Some(e) => Err(e.into()),
        None => Ok(()),
    }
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
    use super::super::table::{read_runs, write_tables};
    use super::*;
    use crate::control::LawKind;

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
