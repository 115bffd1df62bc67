//! Experiments at scale: many random starts of one scene, for one or several laws, in
//! parallel, sharded across machines, summarised per law, and checked against baselines.
//!
//! Run `i` of a batch with seed `S` uses the seed `splitmix64(S, i)` for its start pose and its
//! noise, so its result depends on `(S, i)` only: not on `--jobs`, nor on the sharding.

mod aggregate;
mod check;
mod consolidate;
mod error;
mod laws;
mod lock;
mod merge;
mod run;
mod starts;
mod table;

pub use aggregate::{aggregate, aggregate_header, AggregateRow};
pub use check::{check, CheckError, CheckReport};
pub use error::BatchError;
pub use laws::{BatchLaw, LawFactory};
pub use merge::{merge, MergeError};
pub use run::run_batch;
pub use starts::{draw_start, run_scene, run_seed};
pub use table::{read_runs, runs_header, write_tables, Columns, LawName, RunRow, RunStatus};

use crate::scene::Scene;
use std::path::{Path, PathBuf};

/// Most runs one `servo batch` process takes: more is cut into shards.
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
    /// SHA-256 of `runs.csv` as written (hex; absent before the tables are): an edited table
    /// is refused by `merge` and `check`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub runs_sha256: Option<String>,
    /// What the batch keeps of each run beyond the tables (absent: nothing).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub logs: Option<LogsRecord>,
}

/// What a batch keeps of each run, as `batch.json` records it: `--logs` (`summary` or `full`)
/// and, for full logs, their options. A resumed batch must keep the same.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct LogsRecord {
    /// `--logs`.
    pub logs: String,
    /// `--mcap-compression` of full logs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mcap_compression: Option<String>,
    /// `--image-every` of full logs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_every: Option<u32>,
    /// `--log-every` of full logs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log_every: Option<u32>,
}

impl LogsRecord {
    /// The record of `logs` with `options` (`None` for tables only).
    pub fn of(logs: Logs, options: &crate::log::LogOptions) -> Option<Self> {
        let full = logs == Logs::Full;
        let mode = match logs {
            Logs::None => return None,
            Logs::Summary => "summary",
            Logs::Full => "full",
        };
        Some(Self {
            logs: mode.into(),
            mcap_compression: full.then(|| options.compression.name().to_string()),
            image_every: full.then_some(options.image_every),
            log_every: full.then_some(options.log_every),
        })
    }

    /// In words, for a message (`none` for tables only).
    pub fn describe(record: Option<&Self>) -> String {
        match record {
            None => "--logs none".into(),
            Some(r) => {
                let mut s = format!("--logs {}", r.logs);
                if let (Some(c), Some(i), Some(l)) =
                    (&r.mcap_compression, r.image_every, r.log_every)
                {
                    s += &format!(" --mcap-compression {c} --image-every {i} --log-every {l}");
                }
                s
            }
        }
    }
}

impl BatchState {
    /// Why the tables of the batch in `dir` are not the ones this state describes, or `None`:
    /// `runs.csv` must hash to [`BatchState::runs_sha256`] (not edited), hold `done` rows, and,
    /// when `complete`, every row of the shard (`done == total`).
    pub fn tables_differ(&self, dir: &Path) -> Option<String> {
        let runs = dir.join("runs.csv");
        let bytes = match std::fs::read(&runs) {
            Ok(b) => b,
            Err(e) => return Some(format!("cannot read {}: {e}", runs.display())),
        };
        match &self.runs_sha256 {
            None => {
                return Some(format!(
                    "{}/batch.json records no digest of its runs.csv: run the batch again",
                    dir.display()
                ))
            }
            Some(d) if *d != crate::log::scene_sha256(&bytes) => {
                return Some(format!(
                    "{} is not the table its batch.json records (its SHA-256 differs: it was \
                     edited): run the batch again, or restore it",
                    runs.display()
                ))
            }
            Some(_) => {}
        }
        // (Records, not lines: a reason may hold a quoted line break.)
        let rows = csv::Reader::from_reader(&bytes[..]).records().count() as u64;
        if rows != self.done || (self.complete && self.done != self.total) {
            return Some(format!(
                "{} holds {rows} rows, and its batch.json says {} of {}{}",
                runs.display(),
                self.done,
                self.total,
                if self.complete { ", complete" } else { "" }
            ));
        }
        None
    }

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
    /// The per-law aggregates written (`aggregate.csv`).
    pub aggregates: Vec<AggregateRow>,
    /// What `batch.json` says of the batch.
    pub state: BatchState,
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

/// Prepares the batch folder `out` for a replay of its run `run` (`servo run --batch-run`
/// without `--out`): refused while another live servo holds its lock (the batch would trip
/// over the replayed run), and its `runs/NNNNNN` made only of real folders (a link planted on
/// the way is refused, never written through). Returns the folder the run's law folders go in.
pub fn replay_dir(out: &std::path::Path, run: u64) -> Result<PathBuf, BatchError> {
    if let Some(who) = lock::holder(out) {
        return Err(lock::busy(&who, out));
    }
    if std::fs::symlink_metadata(out).is_ok_and(|m| !m.is_dir()) {
        return Err(BatchError::Refused(format!(
            "{} is not a batch folder (a link or a file): replay into --out another folder",
            out.display()
        )));
    }
    std::fs::create_dir_all(out)?;
    let rel = std::path::Path::new("runs").join(format!("{run:06}"));
    Ok(crate::log::create_dirs_within(out, &rel)?)
}
