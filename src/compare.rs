//! `servo compare`: a table of the runs of one scene, one row a law.

use std::io;
use std::path::{Path, PathBuf};

/// One row of the comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// The law, by name.
    pub law: String,
    /// How the run ended.
    pub status: String,
    /// Steps of the run.
    pub steps: u64,
    /// Final translation error, metres.
    pub err_t: Option<f64>,
    /// Final rotation error, degrees.
    pub err_r_deg: Option<f64>,
    /// Largest distance of the camera centre from the straight path, metres (the path's
    /// measure: `path_length_ratio` also counts the noise's jitter).
    pub max_path_deviation: Option<f64>,
    /// Path length over the straight distance.
    pub path_length_ratio: Option<f64>,
    /// Mean over all features of their distance to their straight image lines, pixels.
    pub image_deviation_px: Option<f64>,
    /// Largest distance of the reference point from its straight image line, pixels.
    pub reference_deviation_px: Option<f64>,
    /// Smallest distance of a measured feature to the image border, pixels.
    pub min_border_px: Option<f64>,
    /// Times a feature left the view.
    pub view_exits: Option<u64>,
    /// Largest step-to-step change of the twist.
    pub max_twist_jump: Option<f64>,
}

/// The columns of `compare.csv` and of the printed table.
pub const HEADER: [&str; 12] = [
    "law",
    "status",
    "steps",
    "err_t",
    "err_r_deg",
    "max_path_deviation",
    "path_length_ratio",
    "image_deviation_px",
    "reference_deviation_px",
    "min_border_px",
    "view_exits",
    "max_twist_jump",
];

fn cell(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.4}"))
}

impl Row {
    /// The row at full precision for `compare.csv` (the shortest text that reads back as the
    /// same `f64`, as in `summary.json`), empty cells for undefined values.
    fn csv_cells(&self) -> [String; HEADER.len()] {
        let full = |v: Option<f64>| v.map_or_else(String::new, |x| x.to_string());
        [
            self.law.clone(),
            self.status.clone(),
            self.steps.to_string(),
            full(self.err_t),
            full(self.err_r_deg),
            full(self.max_path_deviation),
            full(self.path_length_ratio),
            full(self.image_deviation_px),
            full(self.reference_deviation_px),
            full(self.min_border_px),
            self.view_exits.map_or_else(String::new, |x| x.to_string()),
            full(self.max_twist_jump),
        ]
    }

    /// The row rounded for reading (the terminal and `compare.md`), `-` for undefined values.
    fn cells(&self) -> [String; HEADER.len()] {
        [
            self.law.clone(),
            self.status.clone(),
            self.steps.to_string(),
            self.err_t
                .map_or_else(|| "-".into(), |x| format!("{x:.3e}")),
            cell(self.err_r_deg),
            cell(self.max_path_deviation),
            cell(self.path_length_ratio),
            cell(self.image_deviation_px),
            cell(self.reference_deviation_px),
            cell(self.min_border_px),
            self.view_exits
                .map_or_else(|| "-".into(), |x| x.to_string()),
            cell(self.max_twist_jump),
        ]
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
        let (e, m) = (&s.final_errors, &s.metrics);
        let defined = |x: f64| x.is_finite().then_some(x);
        rows.push(Row {
            law: s.law.clone(),
            status: s.status.name().to_string(),
            steps: s.steps.into(),
            err_t: defined(e.translation),
            err_r_deg: defined(e.rotation_deg),
            max_path_deviation: defined(m.max_path_deviation),
            path_length_ratio: defined(m.path_length_ratio),
            image_deviation_px: defined(m.mean_image_deviation_px),
            reference_deviation_px: defined(m.max_reference_deviation_px),
            min_border_px: defined(m.min_border_distance_px),
            view_exits: Some(m.view_exits),
            max_twist_jump: defined(m.max_twist_jump),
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
    let cells: Vec<[String; HEADER.len()]> = rows.iter().map(Row::cells).collect();
    let widths: Vec<usize> = (0..HEADER.len())
        .map(|c| {
            cells
                .iter()
                .map(|r| r[c].len())
                .chain([HEADER[c].len()])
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
    let mut out = line(&HEADER.map(String::from));
    for r in &cells {
        out += &line(r);
    }
    out
}

/// The table in Markdown.
pub fn markdown(rows: &[Row]) -> String {
    crate::log::markdown::table(&HEADER, rows.iter().map(Row::cells))
}

/// Writes `compare.csv` (full precision) and `compare.md` (rounded, for reading) into `dir`
/// (each through a temporary file renamed into place) and returns their paths.
pub fn write(dir: &Path, rows: &[Row]) -> io::Result<[PathBuf; 2]> {
    let mut csv = csv::Writer::from_writer(Vec::new());
    csv.write_record(HEADER)?;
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
