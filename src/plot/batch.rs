//! The figures of a batch folder: per law, the empirical distribution (ECDF) of the steps to
//! converge and of the final errors, with the failures counted and the stop thresholds marked.

use super::chart::{self, Axis, Corner, Line, Panel};
use super::style::{color, figure, Dash, Style};
use super::Result;
use crate::batch::{read_runs, RunRow};
use crate::log::Metric;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// The step function of the ECDF of `values` over `total` runs (values beyond those given, the
/// runs that never reached one, keep the curve below 1): `(v_i, i / total)` steps.
pub fn ecdf(values: &[f64], total: usize) -> Vec<(f64, f64)> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    let n = total.max(1) as f64;
    let mut points = Vec::with_capacity(2 * v.len());
    for (i, x) in v.iter().enumerate() {
        points.push((*x, i as f64 / n));
        points.push((*x, (i + 1) as f64 / n));
    }
    points
}

struct Law {
    name: String,
    runs: usize,
    converged: usize,
    steps: Vec<f64>,
    err_t: Vec<f64>,
    err_r: Vec<f64>,
}

/// Per law of the batch's rows (by name), its runs, converged runs, their steps and everyone's
/// final errors (a run without one counts as not reaching any value).
fn laws(runs: &[RunRow]) -> Vec<Law> {
    let mut names: Vec<&str> = runs.iter().map(|r| r.law.name()).collect();
    names.sort();
    names.dedup();
    names
        .into_iter()
        .map(|name| {
            let rows: Vec<&RunRow> = runs.iter().filter(|r| r.law.name() == name).collect();
            let metric = |m: Metric| -> Vec<f64> {
                rows.iter()
                    .map(|r| r.metric(m).unwrap_or(f64::NAN))
                    .collect()
            };
            Law {
                runs: rows.len(),
                converged: rows.iter().filter(|r| r.status.converged()).count(),
                steps: rows
                    .iter()
                    .filter(|r| r.status.converged())
                    .map(|r| r.steps as f64)
                    .collect(),
                err_t: metric(Metric::ErrT),
                err_r: metric(Metric::ErrRDeg),
                name: name.to_string(),
            }
        })
        .collect()
}

/// One ECDF figure: which values of a law, on which axis, labelled how.
struct Ecdf<'a> {
    file: &'static str,
    title: String,
    x_desc: &'static str,
    log_x: bool,
    values: fn(&Law) -> &[f64],
    label: &'a dyn Fn(&Law) -> String,
    threshold: Option<(f64, String)>,
}

fn draw_ecdf<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    st: &Style,
    spec: &Ecdf,
    laws: &[Law],
) -> Result<()> {
    let lines: Vec<Line> = laws
        .iter()
        .enumerate()
        .map(|(i, l)| Line {
            label: Some((spec.label)(l)),
            color: color(i),
            dash: Dash::Solid,
            width: 1.6,
            points: ecdf((spec.values)(l), l.runs),
        })
        .collect();
    let refs: Vec<(f64, String)> = spec.threshold.iter().cloned().collect();
    chart::draw(
        root,
        st,
        &Panel {
            title: &spec.title,
            x_desc: spec.x_desc,
            y_desc: "fraction of runs",
            x: if spec.log_x { Axis::LOG } else { Axis::LINEAR },
            y: Axis::fixed(0.0, 1.02),
            lines: &lines,
            x_refs: &refs,
            legend: true,
            legend_at: Corner::Lower,
            ..Panel::default()
        },
    )
}

/// Writes the batch figures of `dir` into `out`.
pub fn figures(dir: &Path, out: &Path, st: &Style) -> Result<Vec<PathBuf>> {
    let runs = read_runs(&dir.join("runs.csv"))?;
    let laws = laws(&runs);
    let scene = std::fs::read_to_string(dir.join("scene.toml"))
        .ok()
        .and_then(|t| crate::scene::Scene::parse(&dir.join("scene.toml"), &t).ok());
    let name = scene.as_ref().map_or_else(
        || {
            dir.file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into())
        },
        |s| s.name.clone(),
    );
    let total: usize = laws.iter().map(|l| l.runs).max().unwrap_or(0);
    let size = st.size((8.0, 5.0));
    let stop = scene.as_ref().map(|s| s.stop);
    let threshold = |v: Option<f64>| v.map(|v| (v, "stop threshold".to_string()));
    let converged = |l: &Law| format!("{}: {} of {} converged", l.name, l.converged, l.runs);
    let counted = |l: &Law| format!("{} ({} runs)", l.name, l.runs);
    let specs: [Ecdf; 3] = [
        Ecdf {
            file: "steps-to-converge",
            title: format!("{name}: steps to converge ({total} runs a law)"),
            x_desc: "steps",
            log_x: false,
            values: |l| &l.steps,
            label: &converged,
            threshold: None,
        },
        Ecdf {
            file: "final-translation-error",
            title: format!("{name}: final translation error"),
            x_desc: "translation error (m)",
            log_x: true,
            values: |l| &l.err_t,
            label: &counted,
            threshold: threshold(stop.map(|s| s.translation)),
        },
        Ecdf {
            file: "final-rotation-error",
            title: format!("{name}: final rotation error"),
            x_desc: "rotation error (deg)",
            log_x: true,
            values: |l| &l.err_r,
            label: &counted,
            threshold: threshold(stop.map(|s| s.rotation_deg)),
        },
    ];
    let mut files = Vec::new();
    for spec in &specs {
        files.extend(figure!(out, spec.file, size, |root| draw_ecdf(
            root, st, spec, &laws
        ))?);
    }
    if let Some(scene) = &scene {
        files.extend(super::vary::domain_figures(
            &name,
            &runs,
            scene.world_from_goal(),
            out,
            st,
        )?);
    }
    files.extend(super::vary::figures(&name, &runs, out, st)?);
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::ecdf;

    /// The ECDF climbs by 1/total at each value, in order, and stays below 1 by the share of
    /// runs without a value.
    #[test]
    fn the_ecdf_counts_every_run_and_its_failures() {
        let p = ecdf(&[3.0, 1.0, f64::NAN, 2.0], 5);
        assert_eq!(
            p,
            vec![
                (1.0, 0.0),
                (1.0, 0.2),
                (2.0, 0.2),
                (2.0, 0.4),
                (3.0, 0.4),
                (3.0, 0.6)
            ]
        );
    }
}
