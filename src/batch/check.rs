//! `servo check`: a batch's (or one run's) metrics against a baseline of per-law bounds.
//!
//! The baseline is TOML, one table per law, keys named as the columns of `aggregate.csv`,
//! values a comparison as a string: `convergence_rate = ">= 0.98"`.

use super::aggregate::{aggregate, aggregate_header, AggregateRow};
use super::table::{read_runs, LawName, RunRow};
use crate::control::LawKind;
use crate::log::Summary;
use std::fmt;
use std::path::{Path, PathBuf};

/// Why a check could not be made (exit status 2): its results or its baseline.
#[derive(Debug)]
pub enum CheckError {
    /// The folder holds no results, or they cannot be read (the error names the file).
    Results(std::io::Error),
    /// The batch is incomplete and `--allow-incomplete` was not given: what is missing.
    Incomplete(String),
    /// The baseline file cannot be read.
    BaselineUnreadable {
        /// The baseline file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The baseline is malformed.
    Baseline {
        /// The baseline file.
        path: PathBuf,
        /// What is wrong, and where in it.
        message: String,
    },
}

impl fmt::Display for CheckError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CheckError::Results(e) => write!(f, "{e}"),
            CheckError::Incomplete(why) => write!(
                f,
                "{why}: finish it (servo batch ... --resume) or pass --allow-incomplete"
            ),
            CheckError::BaselineUnreadable { path, source } => {
                write!(f, "{}: {source}", path.display())
            }
            CheckError::Baseline { path, message } => write!(f, "{}: {message}", path.display()),
        }
    }
}

impl std::error::Error for CheckError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            CheckError::Results(e) | CheckError::BaselineUnreadable { source: e, .. } => Some(e),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Op {
    Ge,
    Le,
    Gt,
    Lt,
    Eq,
}

impl Op {
    fn holds(self, value: f64, bound: f64) -> bool {
        match self {
            Op::Ge => value >= bound,
            Op::Le => value <= bound,
            Op::Gt => value > bound,
            Op::Lt => value < bound,
            Op::Eq => value == bound,
        }
    }
}

/// One bound and its verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    pub law: String,
    pub metric: String,
    pub bound: String,
    pub value: Option<f64>,
    pub holds: bool,
}

/// Every bound's verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckReport {
    /// One verdict a bound of the baseline, in its order.
    pub verdicts: Vec<Verdict>,
    /// Set when the batch is incomplete and that was allowed: what is missing.
    pub incomplete: Option<String>,
}

impl CheckReport {
    /// Whether every bound holds.
    pub fn passed(&self) -> bool {
        self.verdicts.iter().all(|v| v.holds)
    }

    /// The table of failed bounds: law, metric, bound, value, and by how much it misses.
    pub fn failures(&self) -> String {
        let mut out = String::from("law | metric | bound | value | off by\n");
        for v in self.verdicts.iter().filter(|v| !v.holds) {
            let (value, off) = match v.value {
                None => ("missing".to_string(), "-".to_string()),
                Some(x) => {
                    let b: f64 = v
                        .bound
                        .trim_start_matches(['>', '<', '='])
                        .trim()
                        .parse()
                        .unwrap_or(f64::NAN);
                    (format!("{x}"), format!("{:+}", x - b))
                }
            };
            out += &format!("{} | {} | {} | {value} | {off}\n", v.law, v.metric, v.bound);
        }
        out
    }
}

fn parse_bound(s: &str) -> Option<(Op, f64)> {
    let s = s.trim();
    let (op, rest) = [
        (">=", Op::Ge),
        ("<=", Op::Le),
        ("==", Op::Eq),
        (">", Op::Gt),
        ("<", Op::Lt),
    ]
    .into_iter()
    .find_map(|(p, op)| s.strip_prefix(p).map(|r| (op, r)))?;
    let v: f64 = rest.trim().parse().ok()?;
    v.is_finite().then_some((op, v))
}

/// The aggregates of a batch folder (`runs.csv`) or of one run folder (`summary.json`).
/// Whether the batch in `dir` is incomplete (its `batch.json` says so): `done of total`.
/// A batch killed before it wrote its tables holds only its journal: incomplete, with the
/// rows the journal has.
fn incomplete(dir: &Path) -> Option<String> {
    let state: Option<super::BatchState> = std::fs::read_to_string(dir.join("batch.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    match state {
        Some(state) if state.partial => Some(format!(
            "{} is a partial merge: shards {} only ({} rows)",
            dir.display(),
            state.shard,
            state.done
        )),
        Some(state) => (!state.complete).then(|| {
            format!(
                "{} is an incomplete batch: {} of {} runs",
                dir.display(),
                state.done,
                state.total
            )
        }),
        None => {
            let journal = super::table::read_journal(dir).unwrap_or_default();
            (!journal.is_empty()).then(|| {
                format!(
                    "{} is an incomplete batch: its journal holds {} finished runs, and it \
                     has no batch.json",
                    dir.display(),
                    journal.len()
                )
            })
        }
    }
}

fn results(dir: &Path) -> Result<Vec<AggregateRow>, CheckError> {
    let runs = dir.join("runs.csv");
    // The rows of runs.csv and of the journal of the runs finished since (a batch stopped or
    // killed), each run and law once.
    let journal = super::table::read_journal(dir).map_err(CheckError::Results)?;
    if runs.is_file() || !journal.is_empty() {
        let mut rows = if runs.is_file() {
            read_runs(&runs).map_err(CheckError::Results)?
        } else {
            Vec::new()
        };
        rows.extend(journal);
        let mut seen = std::collections::HashSet::new();
        rows.retain(|r| seen.insert((r.run, r.law.clone())));
        return Ok(aggregate(&rows));
    }
    let summary = dir.join("summary.json");
    if !summary.is_file() {
        return Err(CheckError::Results(std::io::Error::new(
            std::io::ErrorKind::NotFound,
            format!(
                "{} holds neither runs.csv (a batch) nor summary.json (a run)",
                dir.display()
            ),
        )));
    }
    let s = Summary::read(&summary).map_err(CheckError::Results)?;
    // A run folder's own law: a built-in one, or one written outside the crate.
    let law = LawName::parse(&s.law, std::slice::from_ref(&s.law)).ok_or_else(|| {
        CheckError::Results(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("{}: law: no law named {:?}", summary.display(), s.law),
        ))
    })?;
    let row = RunRow::from_summary(0, law, None, &s);
    Ok(aggregate(&[row]))
}

/// Checks the results in `dir` against the baseline file.
pub fn check(
    dir: &Path,
    baseline: &Path,
    allow_incomplete: bool,
) -> Result<CheckReport, CheckError> {
    // An interrupted batch's aggregates are those of the runs it finished: checked only when
    // asked, and then said.
    let incomplete = incomplete(dir);
    if let (Some(why), false) = (&incomplete, allow_incomplete) {
        return Err(CheckError::Incomplete(why.clone()));
    }
    // A complete batch's table is the one its batch.json records: not edited, no row lost.
    let state: Option<super::BatchState> = std::fs::read_to_string(dir.join("batch.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    if let Some(why) = state
        .filter(|s| s.complete)
        .and_then(|s| s.tables_differ(dir))
    {
        return Err(CheckError::Results(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            why,
        )));
    }
    let text =
        std::fs::read_to_string(baseline).map_err(|source| CheckError::BaselineUnreadable {
            path: baseline.to_path_buf(),
            source,
        })?;
    let malformed = |message: String| CheckError::Baseline {
        path: baseline.to_path_buf(),
        message,
    };
    let table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| malformed(e.message().trim().to_string()))?;
    // A truncated baseline must not pass: no law, or a law without a bound, is malformed.
    if table.is_empty() {
        return Err(malformed(
            "no bounds: a baseline names at least one law and one bound, e.g. [proposed] \
             convergence_rate = \">= 0.95\""
                .into(),
        ));
    }
    if let Some((law, _)) = table
        .iter()
        .find(|(_, b)| b.as_table().is_some_and(|t| t.is_empty()))
    {
        return Err(malformed(format!(
            "[{law}] has no bounds: give at least one, e.g. convergence_rate = \">= 0.95\""
        )));
    }
    let results = results(dir)?;
    let mut verdicts = Vec::new();
    for (law, bounds) in &table {
        // A built-in law, or a law of these results (one written outside the crate).
        if let Err(e) = law.parse::<LawKind>() {
            if !results.iter().any(|r| &r.law == law) {
                return Err(malformed(format!("[{law}]: {e}")));
            }
        }
        let bounds = bounds
            .as_table()
            .ok_or_else(|| malformed(format!("{law} must be a table of bounds")))?;
        let row = results.iter().find(|r| &r.law == law);
        for (metric, bound) in bounds {
            if metric == "law" || !aggregate_header().contains(&metric.as_str()) {
                return Err(malformed(format!(
                    "[{law}] {metric}: unknown metric; expected one of: {}",
                    aggregate_header()[1..].join(", ")
                )));
            }
            let text = bound.as_str().ok_or_else(|| {
                malformed(format!(
                    "[{law}] {metric}: the bound must be a string like \">= 0.98\""
                ))
            })?;
            let (op, b) = parse_bound(text).ok_or_else(|| {
                malformed(format!(
                    "[{law}] {metric} = {text:?}: expected a comparison (>=, <=, >, <, ==) and a \
                     finite number"
                ))
            })?;
            let value = row.and_then(|r| r.get(metric));
            let holds = value.is_some_and(|v| op.holds(v, b));
            verdicts.push(Verdict {
                law: law.clone(),
                metric: metric.clone(),
                bound: text.trim().to_string(),
                value,
                holds,
            });
        }
    }
    Ok(CheckReport {
        verdicts,
        incomplete,
    })
}
