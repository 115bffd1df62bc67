//! The figures of a multi-law folder (`servo run --law a,b,...`: one run folder per law, the
//! same scene and noise): every law on shared axes.

use super::chart::{self, Line, Panel};
use super::image;
use super::run::{self, CameraPath, RunData};
use super::style::{color, figure, Dash, Style};
use super::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// The law folders of `dir` (sub-folders holding a `steps.csv`), sorted by name.
pub fn law_folders(dir: &Path) -> Vec<PathBuf> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .flatten()
                .map(|e| e.path())
                .filter(|p| {
                    std::fs::symlink_metadata(p).is_ok_and(|m| m.is_dir())
                        && p.join("steps.csv").is_file()
                })
                .collect()
        })
        .unwrap_or_default();
    found.sort();
    found
}

fn draw_twist_norms<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    st: &Style,
    title: &str,
    runs: &[(&RunData, RGBColor)],
) -> Result<()> {
    let root = root.titled(title, st.font(13.0)).map_err(super::drawing)?;
    let areas = root.split_evenly((2, 1));
    let groups = [
        (["vx", "vy", "vz"], "|v| (m/s)"),
        (["wx", "wy", "wz"], "|w| (rad/s)"),
    ];
    for (k, (area, (columns, desc))) in areas.iter().zip(groups).enumerate() {
        let lines: Vec<Line> = runs
            .iter()
            .map(|(r, c)| Line {
                label: Some(r.law.clone()),
                color: *c,
                dash: Dash::Solid,
                width: 1.3,
                points: r.norm(columns),
            })
            .collect();
        chart::draw(
            area,
            st,
            &Panel {
                x_desc: if k == 1 { "time (s)" } else { "" },
                y_desc: desc,
                lines: &lines,
                legend: k == 0,
                ..Panel::default()
            },
        )?;
    }
    Ok(())
}

fn draw_reference<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    st: &Style,
    title: &str,
    runs: &[(&RunData, RGBColor)],
) -> Result<()> {
    let first = runs[0].0;
    let size = first.scene.as_ref().map_or((640.0, 480.0), |s| {
        (s.camera.width as f64, s.camera.height as f64)
    });
    let (frame, x, y) = image::image_frame(size);
    let mut lines = vec![frame];
    let reference = first
        .features
        .as_ref()
        .and_then(|f| image::reference_feature(f, first.scene.as_ref()));
    let mut straight = None;
    for (r, c) in runs {
        let Some((features, k)) = r.features.as_ref().zip(reference) else {
            continue;
        };
        let (path, goal) = image::feature_path(features, k);
        if straight.is_none() {
            if let (Some(start), Some(g)) = (path.iter().find(|p| p.0.is_finite()).copied(), goal) {
                straight = Some(vec![start, g]);
            }
        }
        lines.push(Line {
            label: Some(r.law.clone()),
            color: *c,
            dash: Dash::Solid,
            width: 1.5,
            points: path,
        });
    }
    if let Some(points) = straight {
        lines.push(Line {
            label: Some("straight image path".into()),
            color: RGBColor(0, 0, 0),
            dash: Dash::Dashed(4.0, 3.0),
            width: 1.0,
            points,
        });
    }
    let title = match reference {
        Some(k) => format!("{title} (feature {k})"),
        None => format!("{title} (no feature seen at the start and the goal)"),
    };
    chart::draw(
        root,
        st,
        &Panel {
            title: &title,
            x_desc: "u (px)",
            y_desc: "v (px)",
            x,
            y,
            lines: &lines,
            legend: true,
            ..Panel::default()
        },
    )
}

/// Writes the overlays of the law folders `laws` of `dir` into `out`.
pub fn figures(dir: &Path, laws: &[PathBuf], out: &Path, st: &Style) -> Result<Vec<PathBuf>> {
    let runs: Vec<RunData> = laws
        .iter()
        .map(|l| RunData::load(l, true))
        .collect::<Result<_>>()?;
    let scene_name = runs[0].scene_name.clone().unwrap_or_else(|| {
        dir.file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into())
    });
    let coloured: Vec<(&RunData, RGBColor)> = runs
        .iter()
        .enumerate()
        .map(|(i, r)| (r, color(i)))
        .collect();
    let dashed: Vec<(&RunData, RGBColor, Dash)> = coloured
        .iter()
        .map(|(r, c)| (*r, *c, Dash::Solid))
        .collect();
    let mut files = Vec::new();
    let title = format!("{scene_name}: errors of {} laws", runs.len());
    files.extend(figure!(out, "errors", st.size((8.0, 8.0)), |root| {
        run::draw_errors(root, st, &title, &dashed, true)
    })?);
    let title = format!("{scene_name}: speed of {} laws", runs.len());
    files.extend(figure!(out, "twist", st.size((8.0, 6.0)), |root| {
        draw_twist_norms(root, st, &title, &coloured)
    })?);
    let paths: Vec<CameraPath> = coloured
        .iter()
        .map(|(r, c)| CameraPath {
            run: r,
            color: *c,
            label: r.law.clone(),
        })
        .collect();
    let title = format!("{scene_name}: camera paths");
    files.extend(figure!(
        out,
        "camera-paths",
        st.size((11.0, 5.8)),
        |root| { run::draw_paths(root, st, &title, &paths, runs[0].scene.as_ref()) }
    )?);
    let title = format!("{scene_name}: the reference point's image path");
    files.extend(figure!(
        out,
        "reference-point",
        st.size((9.0, 7.2)),
        |root| { draw_reference(root, st, &title, &coloured) }
    )?);
    Ok(files)
}
