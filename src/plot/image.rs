//! The image-plane figure of a run: every feature's path in pixels towards its goal, the
//! reference point's drawn apart, in the camera's frame.

use super::chart::{self, Axis, Line, Mark, Panel, Shape};
use super::run::RunData;
use super::style::{color, Dash, Style};
use super::table::Table;
use super::Result;
use crate::scene::Scene;
use plotters::coord::Shift;
use plotters::prelude::*;

/// The feature whose image path the figures single out, as the metrics do: the scene's
/// `reference_feature`, or else the feature measured at the first step whose goal pixel is
/// nearest the principal point.
pub fn reference_feature(features: &Table, scene: Option<&Scene>) -> Option<usize> {
    if let Some(f) = scene.and_then(|s| s.control.reference_feature) {
        return Some(f);
    }
    let (cx, cy) = scene.map_or((320.0, 240.0), |s| (s.camera.cx, s.camera.cy));
    let (step, f, u, ug, vg) = (
        features.col("step"),
        features.col("feature"),
        features.col("u_true"),
        features.col("u_goal"),
        features.col("v_goal"),
    );
    let first = step.first().copied()?;
    (0..f.len())
        .filter(|&i| step[i] == first && u[i].is_finite() && ug[i].is_finite())
        .min_by(|&a, &b| {
            let d = |i: usize| (ug[i] - cx).hypot(vg[i] - cy);
            d(a).total_cmp(&d(b))
        })
        .map(|i| f[i] as usize)
}

/// A pixel `(u, v)`.
type Px = (f64, f64);

/// `(u, v)` true pixels of feature `k` over the run (NaN where it is not measured) and its goal
/// pixel.
pub fn feature_path(features: &Table, k: usize) -> (Vec<Px>, Option<Px>) {
    let (f, u, v, ug, vg) = (
        features.col("feature"),
        features.col("u_true"),
        features.col("v_true"),
        features.col("u_goal"),
        features.col("v_goal"),
    );
    let rows: Vec<usize> = (0..f.len()).filter(|&i| f[i] as usize == k).collect();
    let goal = rows
        .first()
        .filter(|&&i| ug[i].is_finite())
        .map(|&i| (ug[i], vg[i]));
    (rows.iter().map(|&i| (u[i], v[i])).collect(), goal)
}

/// The image frame as a closed line, and the axes of an image of `(width, height)`.
pub fn image_frame(size: (f64, f64)) -> (Line, Axis, Axis) {
    let (w, h) = size;
    let frame = Line {
        label: Some("image border".into()),
        color: RGBColor(0, 0, 0),
        dash: Dash::Solid,
        width: 1.0,
        points: vec![(0.0, 0.0), (w, 0.0), (w, h), (0.0, h), (0.0, 0.0)],
    };
    let (mw, mh) = (0.04 * w, 0.04 * h);
    (
        frame,
        Axis::fixed(-mw, w + mw),
        Axis {
            reversed: true,
            ..Axis::fixed(-mh, h + mh)
        },
    )
}

pub(super) fn draw_image<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    st: &Style,
    run: &RunData,
    features: &Table,
) -> Result<()> {
    let size = run.scene.as_ref().map_or((640.0, 480.0), |s| {
        (s.camera.width as f64, s.camera.height as f64)
    });
    let (frame, x, y) = image_frame(size);
    let mut lines = vec![frame];
    let mut marks = Vec::new();
    let f = features.col("feature");
    let plane = features.text("plane");
    let count = f.iter().fold(0.0f64, |a, &b| a.max(b + 1.0)) as usize;
    let mut planes: Vec<&str> = Vec::new();
    let mut labelled: Vec<&str> = Vec::new();
    for k in 0..count {
        let Some(row) = (0..f.len()).find(|&i| f[i] as usize == k) else {
            continue;
        };
        let name = plane[row].as_str();
        if !planes.contains(&name) {
            planes.push(name);
        }
        let c = color(planes.iter().position(|p| *p == name).unwrap_or(0));
        let (path, goal) = feature_path(features, k);
        let label = (!labelled.contains(&name)).then(|| {
            labelled.push(name);
            format!("plane {name}")
        });
        if let Some(start) = path.iter().find(|p| p.0.is_finite()) {
            marks.push(Mark {
                at: *start,
                shape: Shape::Cross,
                color: c,
                size: 2.5,
                label: None,
            });
        }
        if let Some(g) = goal {
            marks.push(Mark {
                at: g,
                shape: Shape::Circle,
                color: c,
                size: 2.0,
                label: None,
            });
        }
        lines.push(Line {
            label,
            color: c,
            dash: Dash::Solid,
            width: 0.8,
            points: path,
        });
    }
    if let Some(k) = reference_feature(features, run.scene.as_ref()) {
        let (path, goal) = feature_path(features, k);
        if let (Some(start), Some(g)) = (path.iter().find(|p| p.0.is_finite()).copied(), goal) {
            lines.push(Line {
                label: Some("straight image path".into()),
                color: RGBColor(0, 0, 0),
                dash: Dash::Dashed(4.0, 3.0),
                width: 1.0,
                points: vec![start, g],
            });
        }
        lines.push(Line {
            label: Some(format!("reference feature {k}")),
            color: RGBColor(0, 0, 0),
            dash: Dash::Solid,
            width: 2.0,
            points: path,
        });
    }
    chart::draw(
        root,
        st,
        &Panel {
            title: &format!(
                "{}: image trajectories (true pixels; x start, o goal)",
                run.title
            ),
            x_desc: "u (px)",
            y_desc: "v (px)",
            x,
            y,
            lines: &lines,
            marks: &marks,
            legend: true,
            ..Panel::default()
        },
    )
}
