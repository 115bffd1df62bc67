//! `servo compare`: a table of the runs of one scene, one row a law.

use crate::log::Metric;
use crate::sim::TrackingErrors;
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

/// The columns of a run on images (`[sensor] kind = "klt"`), after [`METRICS`]: its tracking
/// errors ([`TrackingErrors`]), present when any compared run has them.
pub const TRACKING: [&str; 3] = TrackingErrors::COLUMNS;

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
    /// The run's tracking errors, for a run on images.
    pub tracking: Option<TrackingErrors>,
}

/// Whether the table of `rows` has the [`TRACKING`] columns.
fn tracked(rows: &[Row]) -> bool {
    rows.iter().any(|r| r.tracking.is_some())
}

/// The columns of `compare.csv` and of the printed table of `rows`: `law`, `status`, `steps`,
/// [`METRICS`], then [`TRACKING`] when a run is on images.
pub fn header(rows: &[Row]) -> Vec<&'static str> {
    let tracking = if tracked(rows) { &TRACKING[..] } else { &[] };
    ["law", "status", "steps"]
        .into_iter()
        .chain(METRICS.map(Metric::name))
        .chain(tracking.iter().copied())
        .collect()
}

impl Row {
    /// The run's value of `metric` (`None` when undefined or not a column).
    pub fn get(&self, metric: Metric) -> Option<f64> {
        let i = METRICS.iter().position(|&m| m == metric)?;
        self.metrics[i]
    }

    /// The cells of the row, `tracked` saying whether the table has the [`TRACKING`] columns;
    /// `cell` writes a value, `None` when undefined, with the metric it is of (`None` for the
    /// tracking errors, which are pixels).
    fn with_metrics(
        &self,
        tracked: bool,
        cell: impl Fn(Option<Metric>, Option<f64>) -> String,
    ) -> Vec<String> {
        let tracking = self.tracking.as_ref().map(TrackingErrors::cells);
        let tracking = tracking.unwrap_or([None; TRACKING.len()]);
        [
            self.law.clone(),
            self.status.clone(),
            self.steps.to_string(),
        ]
        .into_iter()
        .chain(
            METRICS
                .iter()
                .zip(self.metrics)
                .map(|(&m, v)| cell(Some(m), v)),
        )
        .chain(
            tracking
                .into_iter()
                .take(if tracked { TRACKING.len() } else { 0 })
                .map(|v| cell(None, v)),
        )
        .collect()
    }

    /// The row at full precision for `compare.csv` (the shortest text that reads back as the
    /// same `f64`, as in `summary.json`), empty cells for undefined values.
    fn csv_cells(&self, tracked: bool) -> Vec<String> {
        self.with_metrics(tracked, |_, v| {
            v.map_or_else(String::new, |x| x.to_string())
        })
    }

    /// The row rounded for reading (the terminal and `compare.md`), `-` for undefined values:
    /// the translation error in scientific notation, counts whole.
    fn cells(&self, tracked: bool) -> Vec<String> {
        self.with_metrics(tracked, |m, v| match (m, v) {
            (_, None) => "-".into(),
            (Some(Metric::ErrT), Some(x)) => format!("{x:.3e}"),
            (Some(m), Some(x)) if m.is_count() => x.to_string(),
            (_, Some(x)) => format!("{x:.4}"),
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
            tracking: s.metrics.tracking.clone(),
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
    let header = header(rows);
    let cells: Vec<Vec<String>> = rows.iter().map(|r| r.cells(tracked(rows))).collect();
    let widths: Vec<usize> = (0..header.len())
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
    let mut out = line(&header.iter().map(|h| h.to_string()).collect::<Vec<_>>());
    for r in &cells {
        out += &line(r);
    }
    out
}

/// The table in Markdown.
pub fn markdown(rows: &[Row]) -> String {
    let tracked = tracked(rows);
    crate::log::markdown::table(&header(rows), rows.iter().map(|r| r.cells(tracked)))
}

/// Writes `compare.csv` (full precision) and `compare.md` (rounded, for reading) into `dir`
/// (each through a temporary file renamed into place) and returns their paths.
pub fn write(dir: &Path, rows: &[Row]) -> io::Result<[PathBuf; 2]> {
    let mut csv = csv::Writer::from_writer(Vec::new());
    csv.write_record(header(rows))?;
    for r in rows {
        csv.write_record(r.csv_cells(tracked(rows)))?;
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
