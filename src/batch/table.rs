//! The batch tables: `runs.csv` (one row per run and law) and `aggregate.csv` / `.md` (one
//! row per law), written and read back so that shards merge byte for byte.

use crate::control::LawKind;
use crate::geometry::Pose;
use crate::log::{write_atomic, Metric, Summary};
use crate::scene::vary::{self, Varied};
use crate::sim::Status;
use std::fs::File;
use std::io::{self, BufReader, Read, Seek};
use std::path::Path;

/// The columns of the start pose, `[x, y, z, qw, qx, qy, qz]`.
const POSE: [&str; 7] = ["x", "y", "z", "qw", "qx", "qy", "qz"];

/// The columns of `runs.csv` before the metrics (the pose's are [`POSE`]).
const RUNS_PREFIX: [&str; 12] = [
    "run", "law", "seed", "x", "y", "z", "qw", "qx", "qy", "qz", "status", "steps",
];

/// The last column of `runs.csv`: what ended the run, in words (`summary.json`'s `reason`; for
/// a run without a summary, why).
const REASON: &str = "reason";

/// The columns of a batch on images (`[sensor] kind = "klt"`), after the metrics: its tracking
/// errors (`summary.json`'s `metrics.tracking`), pixels.
const TRACKING: [&str; 3] = crate::sim::TrackingErrors::COLUMNS;

/// The columns of a batch's `runs.csv` beyond the fixed ones.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Columns {
    /// Whether it has the [`TRACKING`] columns (a batch on images).
    pub tracking: bool,
    /// The parameters of `[batch.vary]` (none without).
    pub varied: Vec<&'static str>,
}

impl Columns {
    /// Those of a batch of `scene`.
    pub fn of(scene: &crate::scene::Scene) -> Self {
        Self {
            tracking: scene.on_images(),
            varied: scene.batch.vary.iter().map(|v| v.variable.name).collect(),
        }
    }

    /// Those of rows (the first's: every row of a batch has the same).
    fn of_rows(rows: &[RunRow]) -> Self {
        rows.first().map_or_else(Self::default, |r| Self {
            tracking: r.tracking.is_some(),
            varied: r.varied.iter().map(|&(n, _)| n).collect(),
        })
    }
}

/// The columns of `runs.csv`: [`RUNS_PREFIX`], every [`Metric`], the [`TRACKING`] errors of a
/// batch on images, the parameters of `[batch.vary]`, then [`REASON`].
pub fn runs_header(columns: &Columns) -> Vec<&'static str> {
    let tracking: &[&'static str] = if columns.tracking { &TRACKING } else { &[] };
    RUNS_PREFIX
        .iter()
        .copied()
        .chain(Metric::ALL.iter().map(|m| m.name()))
        .chain(tracking.iter().copied())
        .chain(columns.varied.iter().copied())
        .chain(std::iter::once(REASON))
        .collect()
}

/// How a run of a batch ended (the `status` column of `runs.csv`): the closed loop's status,
/// or why the run never reached the loop's end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunStatus {
    /// The closed loop ran and ended with this status.
    Ended(Status),
    /// No start pose with a plane in view could be drawn (`invalid_start`).
    InvalidStart,
    /// The run panicked (`panicked`: a bug, its message in `reason`).
    Panicked,
}

impl RunStatus {
    /// The name in `runs.csv`.
    pub fn name(self) -> &'static str {
        match self {
            RunStatus::Ended(s) => s.name(),
            RunStatus::InvalidStart => "invalid_start",
            RunStatus::Panicked => "panicked",
        }
    }

    /// The status by its name in `runs.csv` (or `summary.json`).
    pub fn from_name(name: &str) -> Option<RunStatus> {
        match name {
            "invalid_start" => Some(RunStatus::InvalidStart),
            "panicked" => Some(RunStatus::Panicked),
            _ => Status::from_name(name).map(RunStatus::Ended),
        }
    }

    /// Whether the run reached both stop thresholds.
    pub fn converged(self) -> bool {
        self == RunStatus::Ended(Status::Converged)
    }
}

impl std::fmt::Display for RunStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A law's name in a batch's tables: a built-in law, or a law built outside the crate (a
/// Python law) under a name of its own.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum LawName {
    /// A built-in law.
    BuiltIn(LawKind),
    /// A law built outside the crate, by its name (never a built-in law's).
    External(String),
}

impl LawName {
    /// The name in `runs.csv`, `aggregate.csv` and the run folders.
    pub fn name(&self) -> &str {
        match self {
            LawName::BuiltIn(k) => k.name(),
            LawName::External(n) => n,
        }
    }

    /// The law named `name` among `known` (a batch's laws, from its `batch.json`): built-in
    /// names are always known; `None` for any other name not in `known`.
    pub fn parse(name: &str, known: &[String]) -> Option<LawName> {
        match name.parse::<LawKind>() {
            Ok(k) => Some(LawName::BuiltIn(k)),
            Err(_) => known
                .iter()
                .any(|n| n == name)
                .then(|| LawName::External(name.to_string())),
        }
    }
}

impl From<LawKind> for LawName {
    fn from(k: LawKind) -> Self {
        LawName::BuiltIn(k)
    }
}

impl std::fmt::Display for LawName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One run of one law.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRow {
    /// The run's number in the batch.
    pub run: u64,
    /// The law it ran.
    pub law: LawName,
    /// The run's seed (start pose and noise).
    pub seed: u64,
    /// Start pose `[x, y, z, qw, qx, qy, qz]` (absent when no valid start could be drawn).
    pub start: Option<[f64; 7]>,
    /// How it ended.
    pub status: RunStatus,
    /// Steps it ran (rows its `steps.csv` would have).
    pub steps: u64,
    /// Every [`Metric`] by [`Metric::index`], `None` when undefined.
    pub metrics: [Option<f64>; Metric::ALL.len()],
    /// In a batch on images, the run's [`TRACKING`] errors (`None` each when undefined: no
    /// feature measured, or no summary); `None` in a batch on points.
    pub tracking: Option<[Option<f64>; 3]>,
    /// The run's values of `[batch.vary]`, by parameter (empty without).
    pub varied: Vec<(&'static str, f64)>,
    /// What ended the run, in words.
    pub reason: String,
}

fn pose_cells(p: &Pose) -> [f64; 7] {
    let (t, q) = (p.translation.vector, p.rotation);
    [t.x, t.y, t.z, q.w, q.i, q.j, q.k]
}

impl RunRow {
    /// The row of a run that produced `s`, started at `start` (when known).
    pub fn from_summary(run: u64, law: LawName, start: Option<&Pose>, s: &Summary) -> Self {
        Self {
            run,
            law,
            seed: s.seed,
            start: start.map(pose_cells),
            status: RunStatus::Ended(s.status),
            steps: s.steps as u64,
            metrics: Metric::ALL.map(|m| m.of(s)),
            tracking: s
                .metrics
                .tracking
                .as_ref()
                .map(crate::sim::TrackingErrors::cells),
            varied: Vec::new(),
            reason: s.reason.clone(),
        }
    }

    /// A run that produced no summary: `invalid_start` or `panicked`, and why.
    pub fn failed(
        run: u64,
        law: LawName,
        seed: u64,
        start: Option<&Pose>,
        status: RunStatus,
        reason: String,
    ) -> Self {
        Self {
            run,
            law,
            seed,
            start: start.map(pose_cells),
            status,
            steps: 0,
            metrics: [None; Metric::ALL.len()],
            tracking: None,
            varied: Vec::new(),
            reason,
        }
    }

    pub(crate) fn cells(&self) -> Vec<String> {
        let num = |x: Option<f64>| x.map_or_else(String::new, |v| v.to_string());
        let mut c = vec![
            self.run.to_string(),
            self.law.name().to_string(),
            self.seed.to_string(),
        ];
        match self.start {
            Some(p) => c.extend(p.iter().map(|v| v.to_string())),
            None => c.extend(std::iter::repeat_n(String::new(), 7)),
        }
        c.push(self.status.name().to_string());
        c.push(self.steps.to_string());
        c.extend(self.metrics.iter().map(|&m| num(m)));
        c.extend(self.tracking.iter().flatten().map(|&t| num(t)));
        c.extend(self.varied.iter().map(|&(_, v)| v.to_string()));
        c.push(self.reason.clone());
        c
    }

    /// The row with the run's values of `[batch.vary]`.
    pub fn with_varied(mut self, vary: &[Varied], values: &[f64]) -> Self {
        self.varied = vary
            .iter()
            .zip(values)
            .map(|(v, &x)| (v.variable.name, x))
            .collect();
        self
    }

    /// The row in a batch on `images` or not: the [`TRACKING`] columns, empty for a run
    /// without a summary, or none.
    pub fn with_tracking(mut self, images: bool) -> Self {
        self.tracking = if images {
            Some(self.tracking.unwrap_or_default())
        } else {
            None
        };
        self
    }

    /// The run's value of `metric` (`None` when undefined).
    pub fn metric(&self, metric: Metric) -> Option<f64> {
        self.metrics[metric.index()]
    }
}

/// Writes `runs.csv`, `aggregate.csv` and `aggregate.md` into `dir`; returns the SHA-256 of
/// `runs.csv` (hex), which `batch.json` records.
pub fn write_tables(dir: &Path, rows: &[RunRow]) -> io::Result<String> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(runs_header(&Columns::of_rows(rows)))?;
    for r in rows {
        w.write_record(r.cells())?;
    }
    let runs = w
        .into_inner()
        .map_err(|e| io::Error::other(e.to_string()))?;
    write_atomic(&dir.join("runs.csv"), &runs)?;
    let digest = crate::log::scene_sha256(&runs);
    super::aggregate::write_aggregates(dir, &super::aggregate::aggregate(rows))?;
    Ok(digest)
}

/// Reads the rows of a `runs.csv`. Its laws are built-in ones or those its batch's
/// `batch.json` (beside it) lists.
pub fn read_runs(path: &Path) -> io::Result<Vec<RunRow>> {
    let file = std::fs::File::open(path)
        .map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
    let known = known_laws(path.parent().unwrap_or(Path::new(".")))?;
    parse_runs(file, path, &known)
}

/// The laws a batch folder's `batch.json` lists (none without one).
fn known_laws(dir: &Path) -> io::Result<Vec<String>> {
    if dir.join("batch.json").exists() {
        Ok(super::BatchState::read(dir)?.laws)
    } else {
        Ok(Vec::new())
    }
}

/// The file of a running batch that lists its finished runs as they finish (the columns of
/// `runs.csv`, in the order the runs finished): what `--resume` keeps after a kill.
pub const JOURNAL: &str = "runs.journal";

/// Appends each finished run to the batch's [`JOURNAL`], one write a row, so that a batch
/// killed at any moment (SIGKILL, power loss of the process) keeps every run it finished.
#[derive(Debug)]
pub struct Journal {
    file: std::sync::Mutex<std::fs::File>,
    path: std::path::PathBuf,
}

impl Journal {
    /// Opens the journal of the batch folder `dir` for appending (created with the header of
    /// `columns`, when absent); a symbolic link there is refused, never followed.
    pub fn open(dir: &Path, columns: &Columns) -> io::Result<Self> {
        let path = dir.join(JOURNAL);
        let failed = |e: io::Error| io::Error::new(e.kind(), format!("{}: {e}", path.display()));
        let exists = match std::fs::symlink_metadata(&path) {
            Ok(m) if m.file_type().is_symlink() || !m.is_file() => {
                return Err(io::Error::other(format!(
                    "{} is not a file servo wrote (a link or a folder): remove it",
                    path.display()
                )))
            }
            Ok(_) => true,
            Err(e) if e.kind() == io::ErrorKind::NotFound => false,
            Err(e) => return Err(failed(e)),
        };
        let mut file = std::fs::OpenOptions::new()
            .append(true)
            .create(!exists)
            .create_new(!exists)
            .open(&path)
            .map_err(failed)?;
        if !exists {
            use std::io::Write;
            file.write_all((runs_header(columns).join(",") + "\n").as_bytes())
                .map_err(failed)?;
        }
        Ok(Self {
            file: std::sync::Mutex::new(file),
            path,
        })
    }

    /// Appends one finished run (one `write` of the whole line); an error names the journal.
    pub fn append(&self, row: &RunRow) -> io::Result<()> {
        use std::io::Write;
        let mut w = csv::Writer::from_writer(Vec::new());
        w.write_record(row.cells())?;
        let line = w
            .into_inner()
            .map_err(|e| io::Error::other(e.to_string()))?;
        let mut file = self.file.lock().unwrap_or_else(|e| e.into_inner());
        file.write_all(&line).map_err(|e| {
            io::Error::new(
                e.kind(),
                format!("cannot write {}: {e}", self.path.display()),
            )
        })
    }
}

/// The runs a batch's journal lists (none without one). A last line cut by a kill in the
/// middle of its write is dropped: that run is redone.
pub fn read_journal(dir: &Path) -> io::Result<Vec<RunRow>> {
    match journal_rows(dir, &known_laws(dir)?)? {
        Some(rows) => rows.collect(),
        None => Ok(Vec::new()),
    }
}

/// The rows of a batch folder's journal up to its last whole line (a line cut by a kill in
/// the middle of its write is dropped: that run is redone); `None` without a journal.
pub(super) fn journal_rows(
    dir: &Path,
    known: &[String],
) -> io::Result<Option<Rows<io::Take<BufReader<File>>>>> {
    let path = dir.join(JOURNAL);
    let named = |e: io::Error| io::Error::new(e.kind(), format!("{}: {e}", path.display()));
    let mut file = match File::open(&path) {
        Ok(f) => f,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(named(e)),
    };
    let whole = last_line_end(&mut file).map_err(named)?;
    file.rewind().map_err(named)?;
    Ok(Some(Rows::new(
        BufReader::new(file).take(whole),
        &path,
        known,
    )?))
}

/// The length of `file` up to and with its last newline (0 without one), read from its end.
fn last_line_end(file: &mut File) -> io::Result<u64> {
    let mut end = file.metadata()?.len();
    let mut chunk = vec![0u8; 1 << 16];
    while end > 0 {
        let start = end.saturating_sub(chunk.len() as u64);
        let part = &mut chunk[..(end - start) as usize];
        file.seek(io::SeekFrom::Start(start))?;
        file.read_exact(part)?;
        if let Some(i) = part.iter().rposition(|&b| b == b'\n') {
            return Ok(start + i as u64 + 1);
        }
        end = start;
    }
    Ok(0)
}

fn parse_runs(input: impl io::Read, path: &Path, known: &[String]) -> io::Result<Vec<RunRow>> {
    Rows::new(input, path, known)?.collect()
}

/// The rows of a `runs.csv` or a journal, read one at a time (the columns checked first).
pub struct Rows<R: io::Read> {
    rd: csv::Reader<R>,
    columns: Vec<&'static str>,
    extra: Columns,
    known: Vec<String>,
    path: std::path::PathBuf,
    line: usize,
}

impl<R: io::Read> Rows<R> {
    /// The rows of `input` (read from `path`, for the messages); laws built-in or in `known`.
    pub fn new(input: R, path: &Path, known: &[String]) -> io::Result<Self> {
        let mut rd = csv::Reader::from_reader(input);
        let header: Vec<String> = rd
            .headers()
            .map_err(|e| bad(path, e.to_string()))?
            .iter()
            .map(String::from)
            .collect();
        // After the metrics, the tracking errors of a batch on images; the varied parameters
        // are the columns between those and the reason.
        let mut fixed = RUNS_PREFIX.len() + Metric::ALL.len();
        let tracking =
            header.get(fixed..fixed + TRACKING.len()) == Some(&TRACKING.map(String::from)[..]);
        if tracking {
            fixed += TRACKING.len();
        }
        let varied: Option<Vec<&'static str>> = header
            .get(fixed..header.len().saturating_sub(1))
            .unwrap_or_default()
            .iter()
            .map(|c| vary::variable(c).map(|v| v.name))
            .collect();
        let extra = Columns {
            tracking,
            varied: varied.unwrap_or_default(),
        };
        let columns = runs_header(&extra);
        if header != columns {
            return Err(bad(
                path,
                "not a runs.csv of this version (its columns differ)".into(),
            ));
        }
        Ok(Self {
            rd,
            columns,
            extra,
            known: known.to_vec(),
            path: path.to_path_buf(),
            line: 1,
        })
    }

    fn parse(&self, rec: &csv::StringRecord) -> io::Result<RunRow> {
        let (line, columns, path) = (self.line, &self.columns, &self.path);
        let bad = |what: String| bad(path, what);
        // The cells by column (the header is `runs_header(&self.extra)`, checked above).
        let at = |name: &str| match RUNS_PREFIX.iter().position(|c| *c == name) {
            Some(i) => i,
            None if name == REASON => columns.len() - 1,
            None => columns.iter().position(|c| *c == name).expect("a column"),
        };
        let cell = |name: &str| -> &str { &rec[at(name)] };
        let num_at = |i: usize| -> io::Result<Option<f64>> {
            let s = &rec[i];
            if s.is_empty() {
                Ok(None)
            } else {
                s.parse().map(Some).map_err(|_| {
                    bad(format!(
                        "row {line}: column {} is not a number: {s:?}",
                        columns[i]
                    ))
                })
            }
        };
        let num = |name: &str| num_at(at(name));
        let int = |name: &str| -> io::Result<u64> {
            cell(name)
                .parse()
                .map_err(|_| bad(format!("row {line}: column {name} is not an integer")))
        };
        let mut pose = [None; 7];
        for (p, name) in pose.iter_mut().zip(POSE) {
            *p = num(name)?;
        }
        // All seven, or none (a run without a valid start).
        let start = pose
            .iter()
            .all(Option::is_some)
            .then(|| pose.map(|p| p.unwrap_or_default()));
        let mut metrics = [None; Metric::ALL.len()];
        for (i, value) in metrics.iter_mut().enumerate() {
            *value = num_at(RUNS_PREFIX.len() + i)?;
        }
        let tracking = match self.extra.tracking {
            false => None,
            true => {
                let first = RUNS_PREFIX.len() + Metric::ALL.len();
                Some([num_at(first)?, num_at(first + 1)?, num_at(first + 2)?])
            }
        };
        let known = &self.known;
        let law = LawName::parse(cell("law"), known).ok_or_else(|| {
            let others = if known.is_empty() {
                String::new()
            } else {
                format!(" or one of its batch's ({})", known.join(", "))
            };
            bad(format!(
                "row {line}: column law: unknown law {:?}: a built-in law{others}",
                cell("law")
            ))
        })?;
        let status = RunStatus::from_name(cell("status")).ok_or_else(|| {
            bad(format!(
                "row {line}: column status: unknown status {:?}",
                cell("status")
            ))
        })?;
        Ok(RunRow {
            run: int("run")?,
            law,
            seed: int("seed")?,
            start,
            status,
            steps: int("steps")?,
            metrics,
            tracking,
            varied: self
                .extra
                .varied
                .iter()
                .map(|&name| {
                    num(name)?
                        .map(|v| (name, v))
                        .ok_or_else(|| bad(format!("row {line}: column {name} is empty")))
                })
                .collect::<io::Result<_>>()?,
            reason: cell(REASON).to_string(),
        })
    }
}

impl<R: io::Read> Iterator for Rows<R> {
    type Item = io::Result<RunRow>;

    fn next(&mut self) -> Option<io::Result<RunRow>> {
        let mut rec = csv::StringRecord::new();
        match self.rd.read_record(&mut rec) {
            Ok(false) => None,
            Err(e) => Some(Err(bad(&self.path, e.to_string()))),
            Ok(true) => {
                self.line += 1;
                Some(self.parse(&rec))
            }
        }
    }
}

fn bad(path: &Path, what: String) -> io::Error {
    io::Error::new(
        io::ErrorKind::InvalidData,
        format!("{}: {what}", path.display()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pose_columns_are_those_of_the_header_and_each_metric_is_named_once() {
        assert_eq!(RUNS_PREFIX[3..10], POSE);
        let header = runs_header(&Columns {
            tracking: true,
            varied: vec!["gain", "k1"],
        });
        let unique: std::collections::BTreeSet<&&str> = header.iter().collect();
        assert_eq!(unique.len(), header.len(), "{header:?}");
    }
}
