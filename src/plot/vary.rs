//! The robustness curves of a batch: the convergence rate (with its Wilson 95% band) against a
//! quantity of each run, one line a law, over equal-width bins of its values. For every batch,
//! the convergence domain: the rate against the start's rotation angle and distance to the
//! goal; with `[batch.vary]`, for each varied parameter, the rate and the median final
//! translation error against the parameter.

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

/// How the drawn values are cut into bins.
#[derive(Debug, Clone, PartialEq)]
enum Cuts {
    /// At most [`BINS`] distinct values (a whole number of periods, say): a bin each, at it.
    Values(Vec<f64>),
    /// `[lo, hi]` in [`BINS`] equal bins.
    Equal(f64, f64),
}

impl Cuts {
    /// The cuts of `values` (`None` without any).
    fn of(values: impl Iterator<Item = f64>) -> Option<Cuts> {
        let mut distinct: Vec<f64> = Vec::with_capacity(BINS + 1);
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        for v in values {
            (lo, hi) = (lo.min(v), hi.max(v));
            if distinct.len() <= BINS && !distinct.contains(&v) {
                distinct.push(v);
            }
        }
        if lo > hi {
            return None;
        }
        Some(if distinct.len() <= BINS {
            distinct.sort_by(f64::total_cmp);
            Cuts::Values(distinct)
        } else {
            Cuts::Equal(lo, hi)
        })
    }

    /// Each bin's `(from, to, centre)`: a value `v` is in it when `from <= v < to` (`<= to` for
    /// the last), or `v == from` for a bin of one value.
    fn bins(&self) -> Vec<(f64, f64, f64)> {
        match self {
            Cuts::Values(values) => values.iter().map(|&v| (v, v, v)).collect(),
            Cuts::Equal(lo, hi) => {
                let width = (hi - lo) / BINS as f64;
                (0..BINS)
                    .map(|b| {
                        let (a, z) = (lo + width * b as f64, lo + width * (b + 1) as f64);
                        (a, z, 0.5 * (a + z))
                    })
                    .collect()
            }
        }
    }
}

/// The bins of `law`'s runs over their values `value` (runs without one left out), by `cuts`
/// (empty bins left out).
fn bins(rows: &[&RunRow], value: &dyn Fn(&RunRow) -> Option<f64>, cuts: &Cuts) -> Vec<Bin> {
    let edges = cuts.bins();
    let last = edges.len() - 1;
    edges
        .iter()
        .enumerate()
        .filter_map(|(b, &(a, z, centre))| {
            let inside: Vec<&&RunRow> = rows
                .iter()
                .filter(|r| {
                    value(r).is_some_and(|v| {
                        if a == z {
                            v == a
                        } else {
                            v >= a && (v < z || (b == last && v <= z))
                        }
                    })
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
                centre,
                runs: inside.len(),
                converged: inside.iter().filter(|r| r.status.converged()).count(),
                median_err_t: crate::stats::percentile(&errors, 0.5),
            })
        })
        .collect()
}

/// What the rate is drawn against: a quantity of each run (`None`: the run has none).
struct Against<'a> {
    /// The axis's label.
    label: &'a str,
    /// The figures' names: `<stem>-convergence`, `<stem>-error`.
    stem: String,
    value: &'a dyn Fn(&RunRow) -> Option<f64>,
    /// Whether to draw the median final error too.
    error: bool,
}

/// The corner of a rate figure (`y` in [0, 1]) whose third of the width and of the height
/// holds the fewest points of `lines`, for its legend (the lower right on a tie).
fn emptiest_corner(lines: &[Line]) -> Corner {
    let points: Vec<(f64, f64)> = lines
        .iter()
        .flat_map(|l| l.points.iter().copied())
        .collect();
    let (lo, hi) = points
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let span = (hi - lo).max(f64::MIN_POSITIVE);
    let count = |right: bool, upper: bool| {
        points
            .iter()
            .filter(|(x, y)| {
                let u = (x - lo) / span;
                (if right { u > 2.0 / 3.0 } else { u < 1.0 / 3.0 })
                    && (if upper {
                        *y > 2.0 / 3.0
                    } else {
                        *y < 1.0 / 3.0
                    })
            })
            .count()
    };
    [
        (Corner::Lower, count(true, false)),
        (Corner::LowerLeft, count(false, false)),
        (Corner::Upper, count(true, true)),
        (Corner::UpperLeft, count(false, true)),
    ]
    .into_iter()
    .min_by_key(|c| c.1)
    .map_or(Corner::Lower, |c| c.0)
}

/// The laws of `runs`, by name, sorted.
fn law_names(runs: &[RunRow]) -> Vec<&str> {
    let mut laws: Vec<&str> = runs.iter().map(|r| r.law.name()).collect();
    laws.sort();
    laws.dedup();
    laws
}

/// Writes `vary-<parameter>-convergence` and `vary-<parameter>-error` for every varied
/// parameter of the batch's `runs` into `out` (none without `[batch.vary]`).
pub fn figures(name: &str, runs: &[RunRow], out: &Path, st: &Style) -> Result<Vec<PathBuf>> {
    let Some(first) = runs.first() else {
        return Ok(Vec::new());
    };
    let mut files = Vec::new();
    for (column, &(parameter, _)) in first.varied.iter().enumerate() {
        let value = move |r: &RunRow| Some(r.varied[column].1);
        files.extend(rate_figures(
            name,
            runs,
            &Against {
                label: parameter,
                stem: format!("vary-{parameter}"),
                value: &value,
                error: true,
            },
            out,
            st,
        )?);
    }
    Ok(files)
}

/// The convergence domain of a batch whose goal is `world_from_goal`: `domain-rotation-
/// convergence` and `domain-distance-convergence`, the rate against the start's rotation angle
/// to the goal (degrees) and its distance to it (metres).
pub fn domain_figures(
    name: &str,
    runs: &[RunRow],
    world_from_goal: &crate::geometry::Pose,
    out: &Path,
    st: &Style,
) -> Result<Vec<PathBuf>> {
    let from_goal = |r: &RunRow| {
        let [x, y, z, qw, qx, qy, qz] = r.start?;
        let start = crate::geometry::Pose::from_parts(
            nalgebra::Translation3::new(x, y, z),
            nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(qw, qx, qy, qz)),
        );
        Some(world_from_goal.inverse() * start)
    };
    let angle = |r: &RunRow| Some(from_goal(r)?.rotation.angle().to_degrees());
    let distance = |r: &RunRow| Some(from_goal(r)?.translation.vector.norm());
    let mut files = rate_figures(
        name,
        runs,
        &Against {
            label: "initial rotation to the goal (deg)",
            stem: "domain-rotation".into(),
            value: &angle,
            error: false,
        },
        out,
        st,
    )?;
    files.extend(rate_figures(
        name,
        runs,
        &Against {
            label: "initial distance to the goal (m)",
            stem: "domain-distance".into(),
            value: &distance,
            error: false,
        },
        out,
        st,
    )?);
    Ok(files)
}

/// The rate figure (and the error figure) of `runs` against `against`.
fn rate_figures(
    name: &str,
    runs: &[RunRow],
    against: &Against,
    out: &Path,
    st: &Style,
) -> Result<Vec<PathBuf>> {
    let Some(cuts) = Cuts::of(runs.iter().filter_map(|r| (against.value)(r))) else {
        return Ok(Vec::new()); // no run has a value
    };
    let size = st.size((8.0, 5.0));
    let per_law: Vec<(&str, Vec<Bin>)> = law_names(runs)
        .into_iter()
        .map(|law| {
            let rows: Vec<&RunRow> = runs.iter().filter(|r| r.law.name() == law).collect();
            (law, bins(&rows, against.value, &cuts))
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
    // One figure a panel, named `<stem>-<suffix>`, against the runs' values.
    let draw = |suffix: &str, panel: Panel| -> Result<[PathBuf; 2]> {
        let file = format!("{}-{suffix}", against.stem);
        figure!(out, &file, size, |root| chart::draw(root, st, &panel))
    };
    let title = format!("{name}: convergence rate against {}", against.label);
    let mut files = Vec::from(draw(
        "convergence",
        Panel {
            title: &title,
            x_desc: against.label,
            y_desc: "converged runs (fraction)",
            x: Axis::LINEAR,
            y: Axis::fixed(0.0, 1.02),
            legend_at: emptiest_corner(&rate_lines),
            lines: &rate_lines,
            legend: true,
            ..Panel::default()
        },
    )?);
    if against.error {
        let title = format!(
            "{name}: median final translation error against {}",
            against.label
        );
        files.extend(draw(
            "error",
            Panel {
                title: &title,
                x_desc: against.label,
                y_desc: "median final translation error (m)",
                x: Axis::LINEAR,
                y: Axis::LOG,
                lines: &error_lines,
                marks: &marks,
                legend: true,
                legend_at: Corner::Upper,
                ..Panel::default()
            },
        )?);
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::{bins, wilson, Cuts, BINS};
    use crate::batch::{RunRow, RunStatus};
    use crate::sim::Status;

    /// Runs of the values `values`, every third converged.
    fn runs(values: &[f64]) -> Vec<RunRow> {
        values
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                let status = if i % 3 == 0 {
                    Status::Converged
                } else {
                    Status::Lost
                };
                let mut r = RunRow::failed(
                    i as u64,
                    crate::control::LawKind::Proposed.into(),
                    0,
                    None,
                    RunStatus::Ended(status),
                    String::new(),
                );
                r.varied = vec![("latency_steps", v)];
                r
            })
            .collect()
    }

    /// Whole numbers of at most [`BINS`] values get a bin each, at the value; more values
    /// (or fractions), equal bins over their range. Every run is in one bin.
    #[test]
    fn few_distinct_values_get_a_bin_each_and_many_share_equal_bins() {
        let value = |r: &RunRow| Some(r.varied[0].1);
        let few: Vec<f64> = (0..60).map(|i| f64::from(i % 5)).collect();
        let cuts = Cuts::of(few.iter().copied()).unwrap();
        assert_eq!(cuts, Cuts::Values(vec![0.0, 1.0, 2.0, 3.0, 4.0]));
        let rows = runs(&few);
        let refs: Vec<&RunRow> = rows.iter().collect();
        let b = bins(&refs, &value, &cuts);
        assert_eq!(
            b.iter().map(|b| b.centre).collect::<Vec<_>>(),
            [0.0, 1.0, 2.0, 3.0, 4.0]
        );
        assert!(b.iter().all(|b| b.runs == 12 && b.converged == 4));
        let many: Vec<f64> = (0..90).map(|i| f64::from(i) / 10.0).collect();
        let cuts = Cuts::of(many.iter().copied()).unwrap();
        assert_eq!(cuts, Cuts::Equal(0.0, 8.9));
        let rows = runs(&many);
        let refs: Vec<&RunRow> = rows.iter().collect();
        let b = bins(&refs, &value, &cuts);
        assert_eq!(b.len(), BINS);
        assert_eq!(b.iter().map(|b| b.runs).sum::<usize>(), 90);
        assert!(Cuts::of(std::iter::empty()).is_none());
    }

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
