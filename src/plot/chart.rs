//! One panel of a figure: lines (solid or dashed), marks, reference lines, on linear or
//! logarithmic axes, with labelled axes and a legend.

use super::style::{log_range, range, tick, Dash, Style};
use super::Result;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;

/// A polyline; NaN points break it.
pub struct Line {
    pub label: Option<String>,
    pub color: RGBColor,
    pub dash: Dash,
    /// Width in points.
    pub width: f64,
    pub points: Vec<(f64, f64)>,
}

/// The shape of a [`Mark`].
#[derive(Debug, Clone, Copy)]
pub enum Shape {
    Circle,
    Cross,
    Triangle,
}

/// A marker at one point, with an optional legend entry.
pub struct Mark {
    pub at: (f64, f64),
    pub shape: Shape,
    pub color: RGBColor,
    /// Size in points.
    pub size: f64,
    pub label: Option<String>,
}

/// An axis: linear or logarithmic, its range (from the data when `None`), reversed or not.
#[derive(Debug, Clone, Copy, Default)]
pub struct Axis {
    pub log: bool,
    pub range: Option<(f64, f64)>,
    pub reversed: bool,
}

impl Axis {
    pub const LINEAR: Axis = Axis {
        log: false,
        range: None,
        reversed: false,
    };
    pub const LOG: Axis = Axis {
        log: true,
        range: None,
        reversed: false,
    };

    pub fn fixed(lo: f64, hi: f64) -> Axis {
        Axis {
            range: Some((lo, hi)),
            ..Axis::LINEAR
        }
    }
}

/// What a panel shows (by default: nothing, on linear axes, without a legend).
#[derive(Default)]
pub struct Panel<'a> {
    pub title: &'a str,
    pub x_desc: &'a str,
    pub y_desc: &'a str,
    pub x: Axis,
    pub y: Axis,
    pub lines: &'a [Line],
    pub marks: &'a [Mark],
    /// Horizontal reference lines `(y, label)` (a stop threshold).
    pub y_refs: &'a [(f64, String)],
    /// Vertical reference lines `(x, label)`.
    pub x_refs: &'a [(f64, String)],
    pub legend: bool,
    /// Where the legend goes.
    pub legend_at: Corner,
}

/// Where the legend goes on the right of the plotting area.
#[derive(Debug, Clone, Copy, Default)]
pub enum Corner {
    #[default]
    Upper,
    Middle,
    Lower,
    /// The lower left corner.
    LowerLeft,
    /// The upper left corner.
    UpperLeft,
}

impl Panel<'_> {
    fn values(&self, k: usize) -> impl Iterator<Item = f64> + '_ {
        let pick = move |p: &(f64, f64)| if k == 0 { p.0 } else { p.1 };
        self.lines
            .iter()
            .flat_map(move |l| l.points.iter().map(pick))
            .chain(self.marks.iter().map(move |m| pick(&m.at)))
            .chain(
                if k == 0 { self.x_refs } else { self.y_refs }
                    .iter()
                    .map(|r| r.0),
            )
    }

    /// The range of axis `k` (0: x, 1: y) and whether it is logarithmic.
    fn axis_range(&self, k: usize) -> ((f64, f64), bool) {
        let axis = if k == 0 { self.x } else { self.y };
        let (r, log) = match (axis.range, axis.log) {
            (Some(r), log) => (r, log),
            (None, true) => match log_range(self.values(k)) {
                Some(r) => (r, true),
                None => (range(self.values(k)), false),
            },
            (None, false) => (range(self.values(k)), false),
        };
        (if axis.reversed { (r.1, r.0) } else { r }, log)
    }
}

/// Draws `panel` into `area`.
pub fn draw<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    st: &Style,
    panel: &Panel,
) -> Result<()> {
    let ((x0, x1), log_x) = panel.axis_range(0);
    let ((y0, y1), log_y) = panel.axis_range(1);
    // On a linear axis a tick within rounding of zero (`-5.6e-17` from summed steps) is 0.
    let snapped = |span: f64, log: bool| {
        let tiny = if log { 0.0 } else { 1e-9 * span.abs() };
        move |v: &f64| tick(&if v.abs() < tiny { 0.0 } else { *v })
    };
    let (x_tick, y_tick) = (snapped(x1 - x0, log_x), snapped(y1 - y0, log_y));
    let ticks: Ticks = (&x_tick, &y_tick);
    let mut builder = ChartBuilder::on(area);
    builder
        .margin(st.px(8.0))
        .x_label_area_size(st.px(30.0))
        .y_label_area_size(st.px(48.0));
    if !panel.title.is_empty() {
        builder.caption(panel.title, st.font(11.0));
    }
    match (log_x, log_y) {
        (false, false) => {
            let mut chart = builder
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(super::drawing)?;
            mesh(&mut chart.configure_mesh(), st, panel, ticks)?;
            populate(&mut chart, st, panel, (x0, x1), (y0, y1))
        }
        (false, true) => {
            let mut chart = builder
                .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
                .map_err(super::drawing)?;
            mesh(&mut chart.configure_mesh(), st, panel, ticks)?;
            populate(&mut chart, st, panel, (x0, x1), (y0, y1))
        }
        (true, _) => {
            let mut chart = builder
                .build_cartesian_2d((x0..x1).log_scale(), y0..y1)
                .map_err(super::drawing)?;
            mesh(&mut chart.configure_mesh(), st, panel, ticks)?;
            populate(&mut chart, st, panel, (x0, x1), (y0, y1))
        }
    }
}

/// A tick labeller: the value's text.
type Ticks<'a> = (&'a dyn Fn(&f64) -> String, &'a dyn Fn(&f64) -> String);

fn mesh<'b, DB, X, Y>(
    m: &mut plotters::chart::MeshStyle<'_, 'b, X, Y, DB>,
    st: &Style,
    panel: &Panel,
    ticks: Ticks<'b>,
) -> Result<()>
where
    DB: DrawingBackend,
    X: plotters::coord::ranged1d::Ranged<ValueType = f64>
        + plotters::coord::ranged1d::ValueFormatter<f64>,
    Y: plotters::coord::ranged1d::Ranged<ValueType = f64>
        + plotters::coord::ranged1d::ValueFormatter<f64>,
{
    m.x_desc(panel.x_desc)
        .y_desc(panel.y_desc)
        .x_label_formatter(ticks.0)
        .y_label_formatter(ticks.1)
        .label_style(st.font(8.0))
        .axis_desc_style(st.font(9.0))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(210, 210, 210))
        .x_labels(7)
        .y_labels(6)
        .draw()
        .map_err(super::drawing)
}

fn populate<'a, DB, X, Y>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<X, Y>>,
    st: &Style,
    panel: &Panel,
    xs: (f64, f64),
    ys: (f64, f64),
) -> Result<()>
where
    DB: DrawingBackend + 'a,
    X: plotters::coord::ranged1d::Ranged<ValueType = f64>,
    Y: plotters::coord::ranged1d::Ranged<ValueType = f64>,
{
    let e = |e: plotters::drawing::DrawingAreaErrorKind<DB::ErrorType>| super::drawing(e);
    let grey = RGBColor(90, 90, 90);
    let refs = panel
        .y_refs
        .iter()
        .map(|(y, l)| (vec![(xs.0, *y), (xs.1, *y)], l))
        .chain(
            panel
                .x_refs
                .iter()
                .map(|(x, l)| (vec![(*x, ys.0), (*x, ys.1)], l)),
        );
    for (points, label) in refs {
        let style = st.stroke(grey, 1.0);
        let (dash, gap) = (st.px(4.0), st.px(3.0));
        let series = chart
            .draw_series(DashedLineSeries::new(points, dash, gap, style))
            .map_err(e)?;
        if panel.legend && !label.is_empty() {
            series.label(label.as_str()).legend(move |(x, y)| {
                DashedPathElement::new(vec![(x, y), (x + 18, y)], dash, gap, style)
            });
        }
    }
    for line in panel.lines {
        let style = st.stroke(line.color, line.width);
        // NaN breaks the line into pieces.
        let mut pieces: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
        for &p in &line.points {
            if p.0.is_finite() && p.1.is_finite() {
                pieces.last_mut().expect("a piece").push(p);
            } else if !pieces.last().expect("a piece").is_empty() {
                pieces.push(Vec::new());
            }
        }
        for (i, piece) in pieces.into_iter().enumerate() {
            let labelled = i == 0 && panel.legend;
            match line.dash {
                Dash::Solid => {
                    let s = chart
                        .draw_series(LineSeries::new(piece, style))
                        .map_err(e)?;
                    if let (true, Some(l)) = (labelled, &line.label) {
                        s.label(l.as_str()).legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 18, y)], style)
                        });
                    }
                }
                Dash::Dashed(d, g) => {
                    let (d, g) = (st.px(d), st.px(g));
                    let s = chart
                        .draw_series(DashedLineSeries::new(piece, d, g, style))
                        .map_err(e)?;
                    if let (true, Some(l)) = (labelled, &line.label) {
                        s.label(l.as_str()).legend(move |(x, y)| {
                            DashedPathElement::new(vec![(x, y), (x + 18, y)], d, g, style)
                        });
                    }
                }
            }
        }
    }
    for m in panel.marks {
        let size = st.px(m.size) as i32;
        let style = st.stroke(m.color, 1.5);
        let filled = m.color.filled();
        let at = m.at;
        let s = match m.shape {
            Shape::Circle => chart.draw_series(std::iter::once(Circle::new(at, size, filled))),
            Shape::Cross => chart.draw_series(std::iter::once(Cross::new(at, size, style))),
            Shape::Triangle => {
                chart.draw_series(std::iter::once(TriangleMarker::new(at, size, filled)))
            }
        }
        .map_err(e)?;
        if let (true, Some(l)) = (panel.legend, &m.label) {
            let s = s.label(l.as_str());
            match m.shape {
                Shape::Circle => s.legend(move |(x, y)| Circle::new((x + 9, y), size, filled)),
                Shape::Cross => s.legend(move |(x, y)| Cross::new((x + 9, y), size, style)),
                Shape::Triangle => {
                    s.legend(move |(x, y)| TriangleMarker::new((x + 9, y), size, filled))
                }
            };
        }
    }
    if panel.legend {
        chart
            .configure_series_labels()
            .label_font(st.font(8.0))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .position(match panel.legend_at {
                Corner::Upper => SeriesLabelPosition::UpperRight,
                Corner::Middle => SeriesLabelPosition::MiddleRight,
                Corner::Lower => SeriesLabelPosition::LowerRight,
                Corner::LowerLeft => SeriesLabelPosition::LowerLeft,
                Corner::UpperLeft => SeriesLabelPosition::UpperLeft,
            })
            .draw()
            .map_err(e)?;
    }
    Ok(())
}
