//! `servo plot`: figures of a run (the twist, the weights, the camera path with the planes, the
//! image trajectories) or of a batch (histograms of steps and final errors per law), as SVG and
//! PNG, one figure per file, named by content.
//!
//! Text needs a TrueType font: `SERVO_FONT`, or DejaVu Sans / Liberation Sans where Linux
//! distributions install them.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

type Result<T> = std::result::Result<T, String>;

fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

const FONT_PATHS: [&str; 5] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/Library/Fonts/Arial Unicode.ttf",
];

/// Registers the font once for the process.
fn register_font() -> Result<()> {
    static DONE: std::sync::OnceLock<std::result::Result<(), String>> = std::sync::OnceLock::new();
    DONE.get_or_init(|| {
        // A font the user names must be used or refused, never passed over silently.
        let path = match std::env::var_os("SERVO_FONT").map(PathBuf::from) {
            Some(p) if p.is_file() => p,
            Some(p) => {
                return Err(format!(
                    "SERVO_FONT={}: no such file; name a TrueType font, or unset it for the system's",
                    p.display()
                ))
            }
            None => FONT_PATHS.iter().map(PathBuf::from).find(|p| p.is_file()).ok_or_else(|| {
                "no TrueType font found for the figures: install DejaVu Sans (Debian: fonts-dejavu-core) or set SERVO_FONT=/path/to/font.ttf"
                    .to_string()
            })?,
        };
        let bytes: &'static [u8] = Box::leak(std::fs::read(&path).map_err(err)?.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("{}: not a usable TrueType font", path.display()))
    })
    .clone()
}

const PALETTE: [RGBColor; 7] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
];

/// Draws one figure into `<stem>.svg` and `<stem>.png`.
macro_rules! save {
    ($out:expr, $stem:expr, $size:expr, $draw:ident, $($arg:expr),*) => {{
        let svg = $stem.with_extension("svg");
        {
            let root = SVGBackend::new(&svg, $size).into_drawing_area();
            root.fill(&WHITE).map_err(err)?;
            $draw(&root, $($arg),*)?;
            root.present().map_err(err)?;
        }
        let png = $stem.with_extension("png");
        {
            let root = BitMapBackend::new(&png, $size).into_drawing_area();
            root.fill(&WHITE).map_err(err)?;
            $draw(&root, $($arg),*)?;
            root.present().map_err(err)?;
        }
        $out.push(svg);
        $out.push(png);
    }};
}

/// Most steps a figure of one run draws: a longer run is read every `k`-th step (and its last),
/// so that `plot` holds a bounded table whatever the run's length.
const MAX_PLOTTED_STEPS: u64 = 4000;

/// Numeric columns of a CSV file by name (empty cells: NaN), plus the text columns asked for.
struct Table {
    columns: BTreeMap<String, Vec<f64>>,
    text: BTreeMap<String, Vec<String>>,
}

/// Which rows [`Table::read`] keeps: all, or those of every `stride`-th value of the `step`
/// column and of the last step.
#[derive(Clone, Copy)]
struct Rows {
    stride: u64,
    last: u64,
}

impl Rows {
    const ALL: Rows = Rows { stride: 1, last: 0 };

    /// The rows of a run of `steps` rows, thinned to [`MAX_PLOTTED_STEPS`].
    fn thinned(steps: u64) -> Self {
        Rows {
            stride: steps.div_ceil(MAX_PLOTTED_STEPS).max(1),
            last: steps.saturating_sub(1),
        }
    }

    fn keeps(&self, step: u64) -> bool {
        self.stride == 1 || step.is_multiple_of(self.stride) || step == self.last
    }
}

impl Table {
    fn read(path: &Path, text_columns: &[&str], rows: Rows) -> Result<Self> {
        let mut rd =
            csv::Reader::from_path(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let names: Vec<String> = rd
            .headers()
            .map_err(err)?
            .iter()
            .map(String::from)
            .collect();
        let step_column = names.iter().position(|n| n == "step");
        let mut columns: BTreeMap<String, Vec<f64>> =
            names.iter().map(|n| (n.clone(), Vec::new())).collect();
        let mut text: BTreeMap<String, Vec<String>> = text_columns
            .iter()
            .map(|n| (n.to_string(), Vec::new()))
            .collect();
        let mut rec = csv::StringRecord::new();
        while rd.read_record(&mut rec).map_err(err)? {
            if let Some(k) = step_column {
                let step = rec.get(k).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
                if !rows.keeps(step) {
                    continue;
                }
            }
            for (n, v) in names.iter().zip(rec.iter()) {
                columns
                    .get_mut(n)
                    .expect("column")
                    .push(v.parse().unwrap_or(f64::NAN));
                if let Some(t) = text.get_mut(n) {
                    t.push(v.to_string());
                }
            }
        }
        Ok(Self { columns, text })
    }

    fn col(&self, name: &str) -> &[f64] {
        self.columns.get(name).map_or(&[], |v| v.as_slice())
    }
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    if lo > hi {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    (lo - pad, hi + pad)
}

fn draw_series<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    y_desc: &str,
    t: &[f64],
    series: &[(&str, &[f64])],
) -> Result<()> {
    let (x0, x1) = range(t.iter().copied());
    let (y0, y1) = range(series.iter().flat_map(|(_, v)| v.iter().copied()));
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc(y_desc)
        .draw()
        .map_err(err)?;
    for (i, (name, v)) in series.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(
                t.iter()
                    .zip(v.iter())
                    .filter(|(_, y)| y.is_finite())
                    .map(|(&x, &y)| (x, y)),
                color.stroke_width(2),
            ))
            .map_err(err)?
            .label(*name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    Ok(())
}

fn draw_image<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    features: &Table,
    size: (f64, f64),
) -> Result<()> {
    let mut chart = ChartBuilder::on(root)
        .caption(
            "Image trajectories of the features (true pixels; o = goal)",
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..size.0, size.1..0.0)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("u (px)")
        .y_desc("v (px)")
        .draw()
        .map_err(err)?;
    let (f, u, v, ug, vg) = (
        features.col("feature"),
        features.col("u_true"),
        features.col("v_true"),
        features.col("u_goal"),
        features.col("v_goal"),
    );
    let count = f.iter().fold(0.0f64, |a, &b| a.max(b)) as usize + 1;
    let planes = &features.text["plane"];
    let mut plane_ids: Vec<&str> = Vec::new();
    for p in planes {
        if !plane_ids.contains(&p.as_str()) {
            plane_ids.push(p);
        }
    }
    for k in 0..count {
        let rows: Vec<usize> = (0..f.len()).filter(|&i| f[i] as usize == k).collect();
        let Some(&first) = rows.first() else { continue };
        let color = PALETTE[plane_ids
            .iter()
            .position(|p| *p == planes[first])
            .unwrap_or(0)
            % PALETTE.len()];
        // Break the line where the feature is not measured.
        let mut segment: Vec<(f64, f64)> = Vec::new();
        for &i in &rows {
            if u[i].is_finite() {
                segment.push((u[i], v[i]));
            } else if !segment.is_empty() {
                chart
                    .draw_series(LineSeries::new(std::mem::take(&mut segment), color))
                    .map_err(err)?;
            }
        }
        chart
            .draw_series(LineSeries::new(segment, color))
            .map_err(err)?;
        if ug[first].is_finite() {
            chart
                .draw_series(std::iter::once(Circle::new(
                    (ug[first], vg[first]),
                    3,
                    color,
                )))
                .map_err(err)?;
        }
    }
    Ok(())
}

fn draw_path<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    steps: &Table,
    scene: Option<&crate::scene::Scene>,
) -> Result<()> {
    let (x, y, z) = (steps.col("x"), steps.col("y"), steps.col("z"));
    let mut all: Vec<[f64; 3]> = (0..x.len()).map(|i| [x[i], y[i], z[i]]).collect();
    if let Some(s) = scene {
        for p in &s.planes {
            all.extend(p.polygon.vertices().iter().map(|v| [v.x, v.y, v.z]));
        }
    }
    let r = |k: usize| range(all.iter().map(|p| p[k]));
    let (rx, ry, rz) = (r(0), r(1), r(2));
    let mut chart = ChartBuilder::on(root)
        .caption(
            "Camera path (world frame) and the planes",
            ("sans-serif", 20),
        )
        .margin(12)
        .build_cartesian_3d(rx.0..rx.1, rz.0..rz.1, ry.0..ry.1)
        .map_err(err)?;
    chart.with_projection(|mut p| {
        p.yaw = 0.6;
        p.pitch = 0.35;
        p.scale = 0.85;
        p.into_matrix()
    });
    chart.configure_axes().draw().map_err(err)?;
    // Plotters' 3D axes are (x, y up, z); the world's y points down, so plot (x, z, -y).
    if let Some(s) = scene {
        for (i, p) in s.planes.iter().enumerate() {
            let mut loop_: Vec<(f64, f64, f64)> = p
                .polygon
                .vertices()
                .iter()
                .map(|v| (v.x, v.z, v.y))
                .collect();
            loop_.push(loop_[0]);
            let color = PALETTE[i % PALETTE.len()];
            chart
                .draw_series(LineSeries::new(loop_, color.stroke_width(2)))
                .map_err(err)?
                .label(format!("plane {}", p.name))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
    }
    chart
        .draw_series(LineSeries::new(
            (0..x.len()).map(|i| (x[i], z[i], y[i])),
            BLACK.stroke_width(2),
        ))
        .map_err(err)?
        .label("camera centre")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    Ok(())
}

fn draw_histogram<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    x_desc: &str,
    data: &[(String, Vec<f64>)],
) -> Result<()> {
    let (lo, hi) = range(data.iter().flat_map(|(_, v)| v.iter().copied()));
    let bins = 30;
    let width = (hi - lo) / bins as f64;
    let counts: Vec<Vec<u32>> = data
        .iter()
        .map(|(_, v)| {
            let mut c = vec![0u32; bins];
            for &x in v.iter().filter(|x| x.is_finite()) {
                c[(((x - lo) / width) as usize).min(bins - 1)] += 1;
            }
            c
        })
        .collect();
    let top = counts.iter().flatten().copied().max().unwrap_or(1).max(1) as f64;
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(lo..hi, 0.0..top * 1.1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc("runs")
        .draw()
        .map_err(err)?;
    let n = data.len().max(1) as f64;
    for (k, ((law, _), c)) in data.iter().zip(&counts).enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        chart
            .draw_series(c.iter().enumerate().map(|(b, &h)| {
                let x0 = lo + width * (b as f64 + k as f64 / n);
                Rectangle::new(
                    [(x0, 0.0), (x0 + width / n, h as f64)],
                    color.mix(0.8).filled(),
                )
            }))
            .map_err(err)?
            .label(law.as_str())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], color.filled()));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    Ok(())
}

/// Figures of a run folder (`steps.csv`, `weights.csv`, `features.csv`, `scene.toml`) or of a
/// batch folder (`runs.csv`), written beside them. Returns the files written.
pub fn plot(dir: &Path) -> Result<Vec<PathBuf>> {
    register_font()?;
    let mut out = Vec::new();
    if dir.join("runs.csv").is_file() {
        let runs = Table::read(&dir.join("runs.csv"), &["law", "status"], Rows::ALL)?;
        let laws = &runs.text["law"];
        let mut names: Vec<String> = laws.clone();
        names.sort();
        names.dedup();
        let per_law = |col: &str, converged_only: bool| -> Vec<(String, Vec<f64>)> {
            names
                .iter()
                .map(|l| {
                    let v = (0..laws.len())
                        .filter(|&i| {
                            &laws[i] == l
                                && (!converged_only || runs.text["status"][i] == "converged")
                        })
                        .map(|i| runs.col(col)[i])
                        .collect();
                    (l.clone(), v)
                })
                .collect()
        };
        let steps = per_law("steps", true);
        save!(
            out,
            dir.join("histogram-steps"),
            (900, 500),
            draw_histogram,
            "Steps to converge",
            "steps",
            &steps
        );
        let err_t = per_law("err_t", false);
        save!(
            out,
            dir.join("histogram-final-translation-error"),
            (900, 500),
            draw_histogram,
            "Final translation error",
            "metres",
            &err_t
        );
        let err_r = per_law("err_r_deg", false);
        save!(
            out,
            dir.join("histogram-final-rotation-error"),
            (900, 500),
            draw_histogram,
            "Final rotation error",
            "degrees",
            &err_r
        );
        return Ok(out);
    }
    // The run's length from its summary (a missing one: every row).
    let rows = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|j| j["steps"].as_u64())
        .map_or(Rows::ALL, Rows::thinned);
    let steps = Table::read(&dir.join("steps.csv"), &[], rows)?;
    let t = steps.col("t");
    let lin: Vec<(&str, &[f64])> = ["vx", "vy", "vz"]
        .iter()
        .map(|&c| (c, steps.col(c)))
        .collect();
    save!(
        out,
        dir.join("twist-linear"),
        (900, 500),
        draw_series,
        "Velocity screw: translation",
        "m/s",
        t,
        &lin
    );
    let ang: Vec<(&str, &[f64])> = ["wx", "wy", "wz"]
        .iter()
        .map(|&c| (c, steps.col(c)))
        .collect();
    save!(
        out,
        dir.join("twist-angular"),
        (900, 500),
        draw_series,
        "Velocity screw: rotation",
        "rad/s",
        t,
        &ang
    );
    let weights = Table::read(&dir.join("weights.csv"), &["plane"], rows)?;
    if !weights.col("step").is_empty() {
        let plane = &weights.text["plane"];
        let mut names: Vec<String> = Vec::new();
        for p in plane {
            if !names.contains(p) {
                names.push(p.clone());
            }
        }
        // The control period (the rows may be thinned: per step of the `step` column).
        let step = steps.col("step");
        let dt = if t.len() > 1 && step.len() > 1 && step[1] > step[0] {
            (t[1] - t[0]) / (step[1] - step[0])
        } else {
            1.0
        };
        let per: Vec<(String, Vec<f64>, Vec<f64>)> = names
            .iter()
            .map(|n| {
                let idx: Vec<usize> = (0..plane.len()).filter(|&i| &plane[i] == n).collect();
                (
                    n.clone(),
                    idx.iter().map(|&i| weights.col("step")[i] * dt).collect(),
                    idx.iter().map(|&i| weights.col("lambda")[i]).collect(),
                )
            })
            .collect();
        let labels: Vec<String> = per.iter().map(|(n, _, _)| format!("plane {n}")).collect();
        let series: Vec<(&str, &[f64])> = per
            .iter()
            .zip(&labels)
            .map(|((_, _, l), name)| (name.as_str(), l.as_slice()))
            .collect();
        let times = &per[0].1;
        save!(
            out,
            dir.join("weights"),
            (900, 500),
            draw_series,
            "Normalised weights",
            "lambda",
            times,
            &series
        );
    }
    let scene = std::fs::read_to_string(dir.join("scene.toml"))
        .ok()
        .and_then(|text| crate::scene::Scene::parse(&dir.join("scene.toml"), &text).ok());
    save!(
        out,
        dir.join("camera-path"),
        (800, 700),
        draw_path,
        &steps,
        scene.as_ref()
    );
    let features = Table::read(&dir.join("features.csv"), &["plane"], rows)?;
    let size = scene.as_ref().map_or((640.0, 480.0), |s| {
        (s.camera.width as f64, s.camera.height as f64)
    });
    save!(
        out,
        dir.join("image-trajectories"),
        (900, 700),
        draw_image,
        &features,
        size
    );
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::{Rows, MAX_PLOTTED_STEPS};

    /// A run of any length is drawn from at most MAX_PLOTTED_STEPS + 1 steps, its first and
    /// last included; a short one from all of them.
    #[test]
    fn long_runs_are_thinned_to_a_bounded_number_of_steps_with_their_ends() {
        for steps in [1u64, 10, 3999, 4000, 4001, 60_000, 300_000, 10_000_000] {
            let rows = Rows::thinned(steps);
            let kept = (0..steps).filter(|&s| rows.keeps(s)).count() as u64;
            assert!(kept <= MAX_PLOTTED_STEPS + 1, "{steps}: {kept} kept");
            assert!(
                rows.keeps(0) && rows.keeps(steps - 1),
                "{steps}: an end dropped"
            );
            if steps <= MAX_PLOTTED_STEPS {
                assert_eq!(kept, steps);
            } else {
                assert!(kept >= MAX_PLOTTED_STEPS / 2, "{steps}: only {kept} kept");
            }
        }
    }
}
