//! `servo compare`: a table of the runs of one scene, one row a law.

use crate::log::Metric;
use std::io;
use std::path::{Path, PathBuf};

/// The metrics of the comparison, in its column order (after `law`, `status` and `steps`):
/// named as in a batch's `runs.csv`.
pub const METRICS: [Metric; 9] = [
    Metric::ErrT,
    Metric::ErrRDeg,
    Metric::MaxPathDeviation,
    Metric::PathLengthRatio,
    Metric::MeanImageDeviationPx,
    Metric::MaxReferenceDeviationPx,
    Metric::MinBorderDistancePx,
    Metric::ViewExits,
    Metric::MaxTwistJump,
];

/// The number of columns: `law`, `status`, `steps`, then [`METRICS`].
const COLUMNS: usize = 3 + METRICS.len();

/// One row of the comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// The law, by name.
    pub law: String,
    /// How the run ended.
    pub status: String,
    /// Steps of the run.
    pub steps: u64,
    /// The run's value of each of [`METRICS`], `None` when undefined.
    pub metrics: [Option<f64>; METRICS.len()],
}

/// The columns of `compare.csv` and of the printed table.
pub fn header() -> [&'static str; COLUMNS] {
    let mut h = ["law", "status", "steps"]
        .into_iter()
        .chain(METRICS.map(Metric::name));
    std::array::from_fn(|_| h.next().expect("one name a column"))
}

impl Row {
    /// The run's value of `metric` (`None` when undefined or not a column).
    pub fn get(&self, metric: Metric) -> Option<f64> {
        let i = METRICS.iter().position(|&m| m == metric)?;
        self.metrics[i]
    }

    fn with_metrics(&self, cell: impl Fn(Metric, Option<f64>) -> String) -> [String; COLUMNS] {
        let mut cells = [
            self.law.clone(),
            self.status.clone(),
            self.steps.to_string(),
        ]
        .into_iter()
        .chain(METRICS.iter().zip(self.metrics).map(|(&m, v)| cell(m, v)));
        std::array::from_fn(|_| cells.next().expect("one cell a column"))
    }

    /// The row at full precision for `compare.csv` (the shortest text that reads back as the
    /// same `f64`, as in `summary.json`), empty cells for undefined values.
    fn csv_cells(&self) -> [String; COLUMNS] {
        self.with_metrics(|_, v| v.map_or_else(String::new, |x| x.to_string()))
    }

    /// The row rounded for reading (the terminal and `compare.md`), `-` for undefined values:
    /// the translation error in scientific notation, counts whole.
    fn cells(&self) -> [String; COLUMNS] {
        self.with_metrics(|m, v| match v {
            None => "-".into(),
            Some(x) if m == Metric::ErrT => format!("{x:.3e}"),
            Some(x) if m.is_count() => x.to_string(),
            Some(x) => format!("{x:.4}"),
        })
    }
}

/// Reads `DIR/<law>/summary.json` for every law folder, sorted by law.
pub fn collect(dir: &Path) -> io::Result<Vec<Row>> {
    let mut rows = Vec::new();
    let entries = std::fs::read_dir(dir)
        .map_err(|e| io::Error::new(e.kind(), format!("cannot read {}: {e}", dir.display())))?;
    let named =
        |path: &Path, e: io::Error| io::Error::new(e.kind(), format!("{}: {e}", path.display()));
    for entry in entries {
        let path = entry
            .map_err(|e| named(dir, e))?
            .path()
            .join("summary.json");
        if !path.is_file() {
            continue;
        }
        let s = crate::log::Summary::read(&path)?;
        rows.push(Row {
            law: s.law.clone(),
            status: s.status.name().to_string(),
            steps: s.steps.into(),
            metrics: METRICS.map(|m| m.of(&s)),
        });
    }
    if rows.is_empty() {
        return Err(io::Error::new(
            io::ErrorKind::NotFound,
            format!("{} holds no run folder (DIR/<law>/summary.json): run `servo run SCENE --law ...` first", dir.display()),
        ));
    }
    rows.sort_by(|a, b| a.law.cmp(&b.law));
    Ok(rows)
}

/// The table as aligned text (for the terminal).
pub fn text_table(rows: &[Row]) -> String {
    let header = header();
    let cells: Vec<[String; COLUMNS]> = rows.iter().map(Row::cells).collect();
    let widths: Vec<usize> = (0..COLUMNS)
        .map(|c| {
            cells
                .iter()
                .map(|r| r[c].len())
                .chain([header[c].len()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let line = |r: &[String]| {
        r.iter()
            .zip(&widths)
            .map(|(c, w)| format!("{c:<w$}"))
            .collect::<Vec<_>>()
            .join("  ")
            .trim_end()
            .to_string()
            + "\n"
    };
    let mut out = line(&header.map(String::from));
    for r in &cells {
        out += &line(r);
    }
    out
}

/// The table in Markdown.
pub fn markdown(rows: &[Row]) -> String {
    crate::log::markdown::table(&header(), rows.iter().map(Row::cells))
}

/// Writes `compare.csv` (full precision) and `compare.md` (rounded, for reading) into `dir`
/// (each through a temporary file renamed into place) and returns their paths.
pub fn write(dir: &Path, rows: &[Row]) -> io::Result<[PathBuf; 2]> {
    let mut csv = csv::Writer::from_writer(Vec::new());
    csv.write_record(header())?;
    for r in rows {
        csv.write_record(r.csv_cells())?;
    }
    let csv = csv
        .into_inner()
        .map_err(|e| io::Error::other(e.to_string()))?;
    let paths = [dir.join("compare.csv"), dir.join("compare.md")];
    for (path, bytes) in paths.iter().zip([csv, markdown(rows).into_bytes()]) {
        crate::log::write_atomic(path, &bytes)?;
    }
    Ok(paths)
}
