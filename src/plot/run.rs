//! The figures of one run folder: errors against time, the twist, the weights plane by plane,
//! the camera path in two views, the image trajectories, and on images the tracking error.

use super::chart::{self, Axis, Corner, Line, Mark, Panel, Shape};
use super::image::draw_image;
use super::style::{color, dash, figure, Dash, Style};
use super::table::{Rows, Table};
use super::Result;
use crate::scene::Scene;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// A run folder's tables, its scene and its title.
pub struct RunData {
    /// `scene · law`, from `summary.json` (the folder's name without one).
    pub title: String,
    /// The law, from `summary.json` (the folder's name without one).
    pub law: String,
    /// The scene's name, from `summary.json`.
    pub scene_name: Option<String>,
    pub steps: Table,
    pub features: Option<Table>,
    pub weights: Option<Table>,
    pub scene: Option<Scene>,
    /// The control period, seconds.
    pub dt: f64,
}

impl RunData {
    /// Reads the run folder `dir` (its `steps.csv` at least), every table thinned alike.
    pub fn load(dir: &Path, with_features: bool) -> Result<Self> {
        let summary = std::fs::read_to_string(dir.join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
        let folder = dir
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        let field = |k: &str| {
            summary
                .as_ref()
                .and_then(|s| s[k].as_str().map(String::from))
        };
        let law = field("law").unwrap_or_else(|| folder.clone());
        let scene_name = field("scene");
        let title = match &scene_name {
            Some(scene) => format!("{scene} · {law}"),
            None => law.clone(),
        };
        // The run's length from its summary (without one: every row).
        let rows = summary
            .as_ref()
            .and_then(|s| s["steps"].as_u64())
            .map_or(Rows::ALL, Rows::thinned);
        let steps = Table::read(&dir.join("steps.csv"), &[], rows)?;
        let optional = |name: &str, text: &[&str]| -> Result<Option<Table>> {
            let path = dir.join(name);
            if path.is_file() {
                Table::read(&path, text, rows).map(Some)
            } else {
                Ok(None)
            }
        };
        let weights = optional("weights.csv", &["plane"])?;
        let features = if with_features {
            optional("features.csv", &["plane"])?
        } else {
            None
        };
        let scene = std::fs::read_to_string(dir.join("scene.toml"))
            .ok()
            .and_then(|text| Scene::parse(&dir.join("scene.toml"), &text).ok());
        let dt = scene.as_ref().map_or(0.04, |s| s.control.dt);
        Ok(Self {
            title,
            law,
            scene_name,
            steps,
            features,
            weights,
            scene,
            dt,
        })
    }

    /// `(t, column)` points of the steps table.
    pub fn series(&self, column: &str) -> Vec<(f64, f64)> {
        let t = self.steps.col("t");
        t.iter()
            .zip(self.steps.col(column))
            .map(|(&a, &b)| (a, b))
            .collect()
    }

    /// `(t, |(a, b, c)|)` points of three columns of the steps table.
    pub fn norm(&self, columns: [&str; 3]) -> Vec<(f64, f64)> {
        let [a, b, c] = columns.map(|k| self.steps.col(k));
        self.steps
            .col("t")
            .iter()
            .enumerate()
            .map(|(i, &t)| (t, (a[i] * a[i] + b[i] * b[i] + c[i] * c[i]).sqrt()))
            .collect()
    }

    /// The stop thresholds of the scene, `(translation m, rotation deg)`.
    pub fn stop(&self) -> Option<(f64, f64)> {
        self.scene
            .as_ref()
            .map(|s| (s.stop.translation, s.stop.rotation_deg))
    }
}

/// The three error panels (translation, rotation, image), log scale, against time.
pub fn draw_errors<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    st: &Style,
    title: &str,
    runs: &[(&RunData, RGBColor, Dash)],
    legend: bool,
) -> Result<()> {
    let root = root.titled(title, st.font(13.0)).map_err(super::drawing)?;
    let areas = root.split_evenly((3, 1));
    let stop = runs.first().and_then(|(r, _, _)| r.stop());
    let specs = [
        ("err_t", "translation error (m)", stop.map(|s| s.0)),
        ("err_r_deg", "rotation error (deg)", stop.map(|s| s.1)),
        ("err_px", "image error (px, RMS)", None),
    ];
    for (k, (area, (column, desc, threshold))) in areas.iter().zip(specs).enumerate() {
        let lines: Vec<Line> = runs
            .iter()
            .map(|(r, c, d)| Line {
                label: Some(r.law.clone()),
                color: *c,
                dash: *d,
                width: 1.3,
                points: r.series(column),
            })
            .collect();
        let refs: Vec<(f64, String)> = threshold
            .map(|v| (v, "stop threshold".to_string()))
            .into_iter()
            .collect();
        chart::draw(
            area,
            st,
            &Panel {
                x_desc: if k == 2 { "time (s)" } else { "" },
                y_desc: desc,
                y: Axis::LOG,
                lines: &lines,
                y_refs: &refs,
                legend: legend && k == 0,
                ..Panel::default()
            },
        )?;
    }
    Ok(())
}

fn draw_twist<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    st: &Style,
    run: &RunData,
) -> Result<()> {
    let root = root
        .titled(&format!("{}: velocity screw", run.title), st.font(13.0))
        .map_err(super::drawing)?;
    let areas = root.split_evenly((2, 1));
    let groups = [
        (["vx", "vy", "vz"], "translation (m/s)"),
        (["wx", "wy", "wz"], "rotation (rad/s)"),
    ];
    for (k, (area, (columns, desc))) in areas.iter().zip(groups).enumerate() {
        let lines: Vec<Line> = columns
            .iter()
            .enumerate()
            .map(|(i, c)| Line {
                label: Some(c.to_string()),
                color: color(i),
                dash: dash(i),
                width: 1.3,
                points: run.series(c),
            })
            .collect();
        chart::draw(
            area,
            st,
            &Panel {
                x_desc: if k == 1 { "time (s)" } else { "" },
                y_desc: desc,
                lines: &lines,
                legend: true,
                ..Panel::default()
            },
        )?;
    }
    Ok(())
}

/// The planes of a weights table in order of first appearance.
fn plane_names(weights: &Table) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for p in weights.text("plane") {
        if !names.contains(p) {
            names.push(p.clone());
        }
    }
    names
}

fn draw_weights<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    st: &Style,
    run: &RunData,
    weights: &Table,
) -> Result<()> {
    let root = root
        .titled(
            &format!("{}: weights, plane by plane", run.title),
            st.font(13.0),
        )
        .map_err(super::drawing)?;
    let names = plane_names(weights);
    let cols = names.len().clamp(1, 3);
    let rows = names.len().div_ceil(cols).max(1);
    let areas = root.split_evenly((rows, cols));
    let plane = weights.text("plane");
    let step = weights.col("step");
    let series = [
        (
            "lambda",
            "lambda (share of H_res)",
            RGBColor(0, 0, 0),
            Dash::Solid,
            1.8,
        ),
        ("w_reproj", "w_reproj", color(0), dash(1), 1.1),
        ("w_det", "w_det", color(1), dash(2), 1.1),
        ("w_area", "w_area", color(2), dash(3), 1.1),
    ];
    for (k, (area, name)) in areas.iter().zip(&names).enumerate() {
        let rows: Vec<usize> = (0..plane.len()).filter(|&i| &plane[i] == name).collect();
        let lines: Vec<Line> = series
            .iter()
            .map(|(column, label, c, d, w)| {
                let v = weights.col(column);
                Line {
                    label: Some(label.to_string()),
                    color: *c,
                    dash: *d,
                    width: *w,
                    points: rows.iter().map(|&i| (step[i] * run.dt, v[i])).collect(),
                }
            })
            .collect();
        chart::draw(
            area,
            st,
            &Panel {
                title: &format!("plane {name}"),
                x_desc: "time (s)",
                y_desc: "weight",
                y: Axis::fixed(-0.03, 1.05),
                lines: &lines,
                legend: k == 0,
                legend_at: Corner::Middle,
                ..Panel::default()
            },
        )?;
    }
    Ok(())
}

/// The tracking error of an image sensor's run, plane by plane: at each step the median and
/// the largest distance between the measured and the true pixel (`features.csv`'s `u, v` and
/// `u_true, v_true`) of the plane's tracked features, against time.
fn draw_tracking<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    st: &Style,
    run: &RunData,
    features: &Table,
) -> Result<()> {
    let (step, plane) = (features.col("step"), features.text("plane"));
    let [u, v, ut, vt] = ["u", "v", "u_true", "v_true"].map(|c| features.col(c));
    let names = plane_names(features);
    // Per plane, per step (in order), the errors of its tracked features.
    let mut errors: Vec<Vec<(f64, Vec<f64>)>> = vec![Vec::new(); names.len()];
    for i in 0..features.len() {
        let e = (u[i] - ut[i]).hypot(v[i] - vt[i]);
        if !e.is_finite() {
            continue; // not measured at this step
        }
        let Some(k) = names.iter().position(|n| n == &plane[i]) else {
            continue;
        };
        let t = step[i] * run.dt;
        match errors[k].last_mut() {
            Some((at, list)) if *at == t => list.push(e),
            _ => errors[k].push((t, vec![e])),
        }
    }
    let mut lines = Vec::new();
    // (A plane none of whose features was ever tracked draws nothing.)
    for (k, (name, steps)) in names.iter().zip(&errors).enumerate() {
        if steps.is_empty() {
            continue;
        }
        let summary = |pick: fn(&[f64]) -> f64| -> Vec<(f64, f64)> {
            steps
                .iter()
                .map(|(t, list)| {
                    let sorted = crate::stats::sorted(list.clone());
                    (*t, pick(&sorted))
                })
                .collect()
        };
        lines.push(Line {
            label: Some(format!("{name}: median")),
            color: color(k),
            dash: Dash::Solid,
            width: 1.6,
            points: summary(|s| crate::stats::percentile(s, 0.5).unwrap_or(f64::NAN)),
        });
        lines.push(Line {
            label: Some(format!("{name}: largest")),
            color: color(k),
            dash: dash(1),
            width: 0.9,
            points: summary(|s| s.last().copied().unwrap_or(f64::NAN)),
        });
    }
    chart::draw(
        root,
        st,
        &Panel {
            title: &format!("{}: tracking error, plane by plane", run.title),
            x_desc: "time (s)",
            y_desc: "|measured - true| (px)",
            lines: &lines,
            legend: true,
            legend_at: Corner::UpperLeft,
            ..Panel::default()
        },
    )
}

/// The optical axis of the camera of unit quaternion `(w, x, y, z)` (world from camera), in
/// the world frame.
fn optical_axis(q: [f64; 4]) -> [f64; 3] {
    let [w, x, y, z] = q;
    [
        2.0 * (x * z + w * y),
        2.0 * (y * z - w * x),
        1.0 - 2.0 * (x * x + y * y),
    ]
}

/// One path of the camera-path views.
pub struct CameraPath<'a> {
    pub run: &'a RunData,
    pub color: RGBColor,
    pub label: String,
}

/// The camera path(s) seen from above (x, z) and from the side (z, y; world y down), to scale,
/// with the planes' outlines, the start (triangle) and goal (circle), and the optical axis
/// every few steps.
pub fn draw_paths<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    st: &Style,
    title: &str,
    paths: &[CameraPath],
    scene: Option<&Scene>,
) -> Result<()> {
    let root = root.titled(title, st.font(13.0)).map_err(super::drawing)?;
    let areas = root.split_evenly((1, 2));
    // (horizontal, vertical) world axes of each view; the side view puts y down.
    let views = [
        (0usize, 2usize, "x (m)", "z (m)", "seen from above", false),
        (2, 1, "z (m)", "y (m), down", "seen from the side", true),
    ];
    let centres = |run: &RunData| -> Vec<[f64; 3]> {
        let (x, y, z) = (run.steps.col("x"), run.steps.col("y"), run.steps.col("z"));
        (0..x.len()).map(|i| [x[i], y[i], z[i]]).collect()
    };
    let mut all: Vec<[f64; 3]> = paths.iter().flat_map(|p| centres(p.run)).collect();
    if let Some(s) = scene {
        for p in &s.planes {
            all.extend(p.polygon.vertices().iter().map(|v| [v.x, v.y, v.z]));
        }
    }
    for (area, (h, v, h_desc, v_desc, view, down)) in areas.iter().zip(views) {
        // The same span on both axes: the view is to scale.
        let span = |k: usize| super::style::range(all.iter().map(|p| p[k]));
        let (rh, rv) = (span(h), span(v));
        let half = ((rh.1 - rh.0).max(rv.1 - rv.0)) / 2.0;
        let mid = |r: (f64, f64)| (r.0 + r.1) / 2.0;
        let (ch, cv) = (mid(rh), mid(rv));
        let mut lines = Vec::new();
        let mut marks = Vec::new();
        if let Some(s) = scene {
            for (i, p) in s.planes.iter().enumerate() {
                let mut outline: Vec<(f64, f64)> =
                    p.polygon.vertices().iter().map(|w| (w[h], w[v])).collect();
                outline.push(outline[0]);
                lines.push(Line {
                    label: Some(format!("plane {}", p.name)),
                    color: RGBColor(150, 150, 150),
                    dash: dash(i % 3 + 1),
                    width: 0.8,
                    points: outline,
                });
            }
        }
        for (k, path) in paths.iter().enumerate() {
            let c = centres(path.run);
            lines.push(Line {
                label: Some(path.label.clone()),
                color: path.color,
                dash: Dash::Solid,
                width: 1.8,
                points: c.iter().map(|p| (p[h], p[v])).collect(),
            });
            // The optical axis at a dozen points of the path.
            let q: Vec<[f64; 4]> = {
                let cols = ["qw", "qx", "qy", "qz"].map(|n| path.run.steps.col(n));
                (0..c.len())
                    .map(|i| [cols[0][i], cols[1][i], cols[2][i], cols[3][i]])
                    .collect()
            };
            let every = (c.len() / 12).max(1);
            let length = 0.08 * half;
            let mut axes = Vec::new();
            for i in (0..c.len()).step_by(every) {
                let a = optical_axis(q[i]);
                axes.push((c[i][h], c[i][v]));
                axes.push((c[i][h] + a[h] * length, c[i][v] + a[v] * length));
                axes.push((f64::NAN, f64::NAN));
            }
            lines.push(Line {
                label: (k == 0).then(|| "optical axis".to_string()),
                color: RGBColor(60, 60, 60),
                dash: Dash::Solid,
                width: 0.8,
                points: axes,
            });
            if let (Some(first), Some(last)) = (c.first(), c.last()) {
                marks.push(Mark {
                    at: (first[h], first[v]),
                    shape: Shape::Triangle,
                    color: color(2),
                    size: 4.0,
                    label: (k == 0).then(|| "start".to_string()),
                });
                if k == 0 {
                    if let Some(s) = scene {
                        let g = s.world_from_goal.translation.vector;
                        marks.push(Mark {
                            at: (g[h], g[v]),
                            shape: Shape::Circle,
                            color: color(1),
                            size: 3.5,
                            label: Some("goal".to_string()),
                        });
                    }
                }
                marks.push(Mark {
                    at: (last[h], last[v]),
                    shape: Shape::Cross,
                    color: path.color,
                    size: 3.5,
                    label: (k == 0).then(|| "end".to_string()),
                });
            }
        }
        chart::draw(
            area,
            st,
            &Panel {
                title: view,
                x_desc: h_desc,
                y_desc: v_desc,
                x: Axis::fixed(ch - half, ch + half),
                y: Axis {
                    reversed: down,
                    ..Axis::fixed(cv - half, cv + half)
                },
                lines: &lines,
                marks: &marks,
                legend: true,
                ..Panel::default()
            },
        )?;
    }
    Ok(())
}

/// Writes the figures of the run folder `dir` into `out`.
pub fn figures(dir: &Path, out: &Path, st: &Style) -> Result<Vec<PathBuf>> {
    let run = RunData::load(dir, true)?;
    let mut files = Vec::new();
    let errors_title = format!("{}: errors", run.title);
    let one = [(&run, color(0), Dash::Solid)];
    files.extend(figure!(out, "errors", st.size((8.0, 8.0)), |root| {
        draw_errors(root, st, &errors_title, &one, true)
    })?);
    files.extend(figure!(out, "twist", st.size((8.0, 6.0)), |root| {
        draw_twist(root, st, &run)
    })?);
    if let Some(w) = run.weights.as_ref().filter(|w| w.len() > 0) {
        let planes = plane_names(w).len().max(1);
        let rows = planes.div_ceil(planes.min(3)) as f64;
        files.extend(figure!(
            out,
            "weights",
            st.size((10.0, 0.5 + 3.0 * rows)),
            |root| { draw_weights(root, st, &run, w) }
        )?);
    }
    let paths = [CameraPath {
        run: &run,
        color: color(0),
        label: "camera centre".into(),
    }];
    let path_title = format!("{}: camera path", run.title);
    files.extend(figure!(out, "camera-path", st.size((11.0, 5.8)), |root| {
        draw_paths(root, st, &path_title, &paths, run.scene.as_ref())
    })?);
    let images = run.scene.as_ref().is_some_and(|s| s.on_images());
    if let (true, Some(features)) = (images, &run.features) {
        files.extend(figure!(
            out,
            "tracking-error",
            st.size((9.0, 5.5)),
            |root| { draw_tracking(root, st, &run, features) }
        )?);
    }
    if let Some(features) = &run.features {
        files.extend(figure!(
            out,
            "image-trajectories",
            st.size((9.0, 7.2)),
            |root| { draw_image(root, st, &run, features) }
        )?);
    }
    Ok(files)
}
