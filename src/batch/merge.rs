//! `servo merge`: the shard folders of one batch combined into the tables an unsharded batch
//! writes, byte for byte, after checking that they are the shards of ONE batch.

use super::{read_runs, write_tables, BatchState, RunRow};
use crate::log::{Kind, OutputDir};
use std::fmt;
use std::path::{Path, PathBuf};

/// Why a merge did not happen.
#[derive(Debug)]
pub enum MergeError {
    /// The folders are not the complete shards of one batch (exit 2): the message names the
    /// mismatch.
    Refused(String),
    /// Reading or writing failed (exit 1).
    Io(std::io::Error),
}

impl fmt::Display for MergeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MergeError::Refused(why) => write!(f, "{why}"),
            MergeError::Io(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for MergeError {}

impl From<std::io::Error> for MergeError {
    fn from(e: std::io::Error) -> Self {
        MergeError::Io(e)
    }
}

/// `k/m` of a shard.
fn shard_of(dir: &Path, s: &BatchState) -> Result<(u64, u64), MergeError> {
    s.shard
        .split_once('/')
        .and_then(|(k, m)| Some((k.parse().ok()?, m.parse().ok()?)))
        .filter(|&(k, m)| k >= 1 && k <= m)
        .ok_or_else(|| {
            MergeError::Refused(format!(
                "{}: batch.json names no shard k/m (\"{}\")",
                dir.display(),
                s.shard
            ))
        })
}

/// Combines the shard folders `dirs` into `out` (a new folder, or with `force` a batch folder
/// servo wrote, replaced whole). Refused: a folder without a readable `batch.json`, shards of
/// different scenes (name or content), builds, seeds, laws or run counts, an incomplete shard,
/// a shard given twice, a merged folder among them, and a set that misses shards unless
/// `partial` (the merged `batch.json` then says `"partial": true` and `"complete": false`).
/// Writes the tables, `batch.json` and `scene.toml`; returns the rows and the merged state.
pub fn merge(
    dirs: &[PathBuf],
    out: &Path,
    force: bool,
    partial: bool,
) -> Result<(Vec<RunRow>, BatchState), MergeError> {
    let mut states = Vec::with_capacity(dirs.len());
    for d in dirs {
        let s = BatchState::read(d).map_err(|e| MergeError::Refused(e.to_string()))?;
        if s.partial {
            return Err(MergeError::Refused(format!(
                "{} is itself a partial merge: merge the shard folders",
                d.display()
            )));
        }
        if !s.complete {
            return Err(MergeError::Refused(format!(
                "{} is incomplete ({} of {} rows): finish it with `servo batch ... --resume`",
                d.display(),
                s.done,
                s.total
            )));
        }
        if let Some(why) = s.tables_differ(d) {
            return Err(MergeError::Refused(why));
        }
        states.push((d, s));
    }
    let (first_dir, first) = states
        .first()
        .ok_or_else(|| MergeError::Refused("no shard folder given".into()))?;
    let (_, m) = shard_of(first_dir, first)?;
    let mut seen: Vec<Option<&Path>> =
        vec![None; usize::try_from(m).unwrap_or(usize::MAX).min(1 << 20)];
    if seen.len() as u64 != m {
        return Err(MergeError::Refused(format!(
            "{}: {m} shards is more than a merge takes (at most {})",
            first_dir.display(),
            1 << 20
        )));
    }
    for (d, s) in &states {
        if let Some((field, a, b)) = first.provenance.mismatch(&s.provenance) {
            return Err(MergeError::Refused(format!(
                "{} and {} come from different experiments: {field} {a} against {b}",
                first_dir.display(),
                d.display()
            )));
        }
        let differs = [
            ("seeds differ", first.seed != s.seed),
            ("laws differ", first.laws != s.laws),
            ("numbers of runs differ", first.runs != s.runs),
            ("log options differ", first.logs != s.logs),
        ];
        if let Some((what, _)) = differs.iter().find(|(_, d)| *d) {
            return Err(MergeError::Refused(format!(
                "{} and {} are shards of different batches: their {what} \
                 (seed {} / {}, laws {} / {}, runs {} / {})",
                first_dir.display(),
                d.display(),
                first.seed,
                s.seed,
                first.laws.join(","),
                s.laws.join(","),
                first.runs,
                s.runs
            )));
        }
        let (k, mk) = shard_of(d, s)?;
        if mk != m {
            return Err(MergeError::Refused(format!(
                "{} is shard {k}/{mk} and {} is cut in {m}: shards of one batch share m",
                d.display(),
                first_dir.display()
            )));
        }
        let slot = &mut seen[(k - 1) as usize];
        if let Some(other) = slot {
            return Err(MergeError::Refused(format!(
                "shard {k}/{m} is given twice: {} and {}",
                other.display(),
                d.display()
            )));
        }
        *slot = Some(d.as_path());
    }
    let (given, missing): (Vec<usize>, Vec<usize>) =
        (1..=seen.len()).partition(|&k| seen[k - 1].is_some());
    let numbers = |ks: &[usize]| ks.iter().map(usize::to_string).collect::<Vec<_>>();
    let (given, missing) = (numbers(&given), numbers(&missing));
    if !missing.is_empty() && !partial {
        let shown = missing
            .iter()
            .take(20)
            .cloned()
            .collect::<Vec<_>>()
            .join(", ");
        return Err(MergeError::Refused(format!(
            "{} of the {m} shards are missing (shard {shown}{}): give every shard folder, or \
             pass --partial to merge these (the merged batch.json then says so)",
            missing.len(),
            if missing.len() > 20 { ", ..." } else { "" }
        )));
    }
    // Every shard's scene.toml is the scene its batch.json names: an edited one would go into
    // the merged batch under the original hash.
    let mut scene = Vec::new();
    for (d, s) in &states {
        let path = d.join("scene.toml");
        let text = std::fs::read(&path)
            .map_err(|e| MergeError::Refused(format!("cannot read {}: {e}", path.display())))?;
        if crate::log::scene_sha256(&text) != s.provenance.scene_sha256 {
            return Err(MergeError::Refused(format!(
                "{} is not the scene of its batch (its SHA-256 is not batch.json's \
                 scene_sha256: it was edited): restore it, or run the shard again",
                path.display()
            )));
        }
        scene = text;
    }
    // Every row is a run of its shard under its law, of the seed its index says.
    let mut rows = Vec::new();
    for (d, s) in &states {
        let (k, m) = shard_of(d, s)?;
        let shard_rows = read_runs(&d.join("runs.csv"))?;
        // Runs k-1, k-1+m, ... below s.runs, each under every law.
        let share = s.runs.saturating_sub(k - 1).div_ceil(m) * s.laws.len() as u64;
        if shard_rows.len() as u64 != share {
            return Err(MergeError::Refused(format!(
                "{} holds {} rows, and shard {k}/{m} of {} runs of {} laws has {share}: rows \
                 were lost; run the shard again",
                d.display(),
                shard_rows.len(),
                s.runs,
                s.laws.len()
            )));
        }
        if let Some(r) = shard_rows.iter().find(|r| {
            (r.run % m) + 1 != k
                || r.seed != super::run_seed(s.seed, r.run)
                || !s.laws.iter().any(|l| l == r.law.name())
        }) {
            return Err(MergeError::Refused(format!(
                "{}: the row of run {} ({}) is not a run of this shard (its run number, seed \
                 or law is not the batch's)",
                d.display(),
                r.run,
                r.law.name()
            )));
        }
        rows.extend(shard_rows);
    }
    let dir = OutputDir::create(out, force, Kind::Batch)?;
    rows.sort_by(|a, b| (a.run, a.law.name()).cmp(&(b.run, b.law.name())));
    if let Some(w) = rows
        .windows(2)
        .find(|w| w[0].run == w[1].run && w[0].law == w[1].law)
    {
        return Err(MergeError::Refused(format!(
            "run {} of {} appears in two shards: were they cut from one batch?",
            w[0].run, w[0].law
        )));
    }
    let shard = if missing.is_empty() {
        "1/1".to_string()
    } else {
        format!("{}/{m}", given.join(","))
    };
    let state = BatchState {
        provenance: first.provenance.clone(),
        runs: first.runs,
        seed: first.seed,
        laws: first.laws.clone(),
        shard,
        done: rows.len() as u64,
        total: states.iter().map(|(_, s)| s.total).sum(),
        complete: missing.is_empty(),
        partial: !missing.is_empty(),
        runs_sha256: None,
        logs: first.logs.clone(),
    };
    let state = BatchState {
        runs_sha256: Some(write_tables(dir.path(), &rows)?),
        ..state
    };
    crate::log::write_atomic(&dir.path().join("scene.toml"), &scene)?;
    state.write(dir.path())?;
    dir.commit()?;
    Ok((rows, state))
}
