//! The robustness curves of a batch with `[batch.vary]`: for each varied parameter, the
//! convergence rate (with its Wilson 95% band) and the median final translation error against
//! the parameter, one line a law, over equal-width bins of the drawn values.

use super::chart::{self, Axis, Corner, Line, Mark, Panel, Shape};
use super::style::{color, figure, Dash, Style};
use super::Result;
use crate::batch::RunRow;
use crate::log::Metric;
use std::path::{Path, PathBuf};

/// Bins of the drawn values of a parameter.
const BINS: usize = 8;

/// The Wilson score interval of `k` successes in `n` trials at 95% (`z = 1.96`), `(lo, hi)`.
pub fn wilson(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (z, n, p) = (1.96f64, n as f64, k as f64 / n as f64);
    let d = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / d;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / d;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// One bin of one law: its centre, runs, converged runs and median final translation error.
struct Bin {
    centre: f64,
    runs: usize,
    converged: usize,
    median_err_t: Option<f64>,
}

/// The bins of `law`'s runs over the drawn values of the parameter at `column` of their
/// `varied`, `[lo, hi]` cut into [`BINS`] equal bins (empty bins left out).
fn bins(rows: &[&RunRow], column: usize, lo: f64, hi: f64) -> Vec<Bin> {
    let width = (hi - lo) / BINS as f64;
    (0..BINS)
        .filter_map(|b| {
            let (a, z) = (lo + width * b as f64, lo + width * (b + 1) as f64);
            let inside: Vec<&&RunRow> = rows
                .iter()
                .filter(|r| {
                    let v = r.varied[column].1;
                    v >= a && (v < z || (b + 1 == BINS && v <= z))
                })
                .collect();
            if inside.is_empty() {
                return None;
            }
            let errors = crate::stats::sorted(
                inside
                    .iter()
                    .filter_map(|r| r.metric(Metric::ErrT))
                    .collect(),
            );
            Some(Bin {
                centre: 0.5 * (a + z),
                runs: inside.len(),
                converged: inside.iter().filter(|r| r.status.converged()).count(),
                median_err_t: crate::stats::percentile(&errors, 0.5),
            })
        })
        .collect()
}

/// Writes `vary-<parameter>-convergence` and `vary-<parameter>-error` for every varied
/// parameter of the batch's `runs` into `out` (none without `[batch.vary]`).
pub fn figures(name: &str, runs: &[RunRow], out: &Path, st: &Style) -> Result<Vec<PathBuf>> {
    let Some(first) = runs.first() else {
        return Ok(Vec::new());
    };
    let mut laws: Vec<&str> = runs.iter().map(|r| r.law.name()).collect();
    laws.sort();
    laws.dedup();
    let size = st.size((8.0, 5.0));
    let mut files = Vec::new();
    for (column, &(parameter, _)) in first.varied.iter().enumerate() {
        let values = runs.iter().map(|r| r.varied[column].1);
        let (lo, hi) = values.fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
        let hi = if hi > lo { hi } else { lo + 1.0 };
        let per_law: Vec<(&str, Vec<Bin>)> = laws
            .iter()
            .map(|&law| {
                let rows: Vec<&RunRow> = runs.iter().filter(|r| r.law.name() == law).collect();
                (law, bins(&rows, column, lo, hi))
            })
            .collect();
        let mut rate_lines = Vec::new();
        let mut error_lines = Vec::new();
        let mut marks = Vec::new();
        for (i, (law, bins)) in per_law.iter().enumerate() {
            let rate: Vec<(f64, f64)> = bins
                .iter()
                .map(|b| (b.centre, b.converged as f64 / b.runs as f64))
                .collect();
            let band = |edge: fn((f64, f64)) -> f64| -> Vec<(f64, f64)> {
                bins.iter()
                    .map(|b| (b.centre, edge(wilson(b.converged, b.runs))))
                    .collect()
            };
            let runs_of: usize = bins.iter().map(|b| b.runs).sum();
            rate_lines.push(Line {
                label: Some(format!("{law} ({runs_of} runs)")),
                color: color(i),
                dash: Dash::Solid,
                width: 1.8,
                points: rate,
            });
            for (edge, points) in [band(|w| w.0), band(|w| w.1)].into_iter().enumerate() {
                rate_lines.push(Line {
                    label: (edge == 0).then(|| format!("{law}: 95% interval")),
                    color: color(i),
                    dash: Dash::Dashed(3.0, 3.0),
                    width: 0.8,
                    points,
                });
            }
            let errors: Vec<(f64, f64)> = bins
                .iter()
                .filter_map(|b| Some((b.centre, b.median_err_t?)))
                .collect();
            marks.extend(errors.iter().map(|&at| Mark {
                at,
                shape: Shape::Circle,
                color: color(i),
                size: 3.0,
                label: None,
            }));
            error_lines.push(Line {
                label: Some(law.to_string()),
                color: color(i),
                dash: Dash::Solid,
                width: 1.6,
                points: errors,
            });
        }
        let file = format!("vary-{parameter}-convergence");
        let title = format!("{name}: convergence rate against {parameter}");
        files.extend(figure!(out, &file, size, |root| chart::draw(
            root,
            st,
            &Panel {
                title: &title,
                x_desc: parameter,
                y_desc: "converged runs (fraction)",
                x: Axis::LINEAR,
                y: Axis::fixed(0.0, 1.02),
                lines: &rate_lines,
                legend: true,
                legend_at: Corner::Lower,
                ..Panel::default()
            },
        ))?);
        let file = format!("vary-{parameter}-error");
        let title = format!("{name}: median final translation error against {parameter}");
        files.extend(figure!(out, &file, size, |root| chart::draw(
            root,
            st,
            &Panel {
                title: &title,
                x_desc: parameter,
                y_desc: "median final translation error (m)",
                x: Axis::LINEAR,
                y: Axis::LOG,
                lines: &error_lines,
                marks: &marks,
                legend: true,
                legend_at: Corner::Upper,
                ..Panel::default()
            },
        ))?);
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::wilson;

    /// Against the textbook values of the Wilson interval (Newcombe 1998, table I).
    #[test]
    fn the_wilson_interval_matches_reference_values() {
        let close =
            |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).abs() < 5e-5 && (a.1 - b.1).abs() < 5e-5;
        assert!(
            close(wilson(81, 263), (0.2553, 0.3662)),
            "{:?}",
            wilson(81, 263)
        );
        assert!(
            close(wilson(15, 148), (0.0624, 0.1605)),
            "{:?}",
            wilson(15, 148)
        );
        assert!(close(wilson(0, 20), (0.0, 0.1611)), "{:?}", wilson(0, 20));
        assert!(
            close(wilson(1, 29), (0.0061, 0.1718)),
            "{:?}",
            wilson(1, 29)
        );
    }
}
