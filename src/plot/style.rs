//! What every figure shares: the font, the colours and dashes, sizes in inches at a chosen
//! resolution, tick labels, and the writing of one figure as SVG and PNG.

use super::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

const FONT_PATHS: [&str; 5] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/Library/Fonts/Arial Unicode.ttf",
];

/// Registers the font once for the process: `SERVO_FONT`, or the first of [`FONT_PATHS`].
pub fn register_font() -> Result<()> {
    static DONE: std::sync::OnceLock<std::result::Result<(), String>> = std::sync::OnceLock::new();
    register_once(&DONE).map_err(super::PlotError::Font)
}

/// The registration of [`register_font`], its outcome kept for the process.
fn register_once(
    done: &'static std::sync::OnceLock<std::result::Result<(), String>>,
) -> std::result::Result<(), String> {
    done.get_or_init(|| {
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
        let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("{}: not a usable TrueType font", path.display()))
    })
    .clone()
}

/// Colour-blind-safe qualitative colours (Okabe and Ito), in the order series take them.
pub const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(120, 120, 120),
    RGBColor(240, 228, 66),
];

/// The colour of series `i`.
pub fn color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// How a line is drawn: solid, or dashed with its dash and gap lengths in points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Dash {
    Solid,
    Dashed(f64, f64),
}

/// The dash of series `i` among series of one colour (solid, long, short, dotted).
pub fn dash(i: usize) -> Dash {
    [
        Dash::Solid,
        Dash::Dashed(7.0, 4.0),
        Dash::Dashed(3.0, 3.0),
        Dash::Dashed(1.2, 2.5),
    ][i % 4]
}

/// Sizes of one figure: points scale with the resolution (`dpi / 72` pixels a point), so a
/// figure at 300 dpi is the figure at 100 dpi with three times the pixels.
#[derive(Debug, Clone, Copy)]
pub struct Style {
    pub dpi: u32,
}

impl Style {
    /// Pixels of `points` (1/72 inch).
    pub fn px(&self, points: f64) -> u32 {
        (points * self.dpi as f64 / 72.0).round().max(1.0) as u32
    }

    /// The figure's size in pixels for a size in inches.
    pub fn size(&self, inches: (f64, f64)) -> (u32, u32) {
        (
            (inches.0 * self.dpi as f64).round() as u32,
            (inches.1 * self.dpi as f64).round() as u32,
        )
    }

    /// The text style of `points`.
    pub fn font(&self, points: f64) -> TextStyle<'static> {
        ("sans-serif", self.px(points) as f64).into_font().into()
    }

    /// A line style of `color` and `points` width.
    pub fn stroke(&self, color: RGBColor, points: f64) -> ShapeStyle {
        color.stroke_width(self.px(points))
    }
}

/// A tick label: no `-0`, at most four significant digits, powers of ten as `1e-3`.
pub fn tick(v: &f64) -> String {
    let v = *v + 0.0;
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        let e = a.log10().floor() as i32;
        let m = v / 10f64.powi(e);
        return if (m.abs() - 1.0).abs() < 1e-9 {
            format!("{}1e{e}", if v < 0.0 { "-" } else { "" })
        } else {
            format!("{m:.1}e{e}")
        };
    }
    let s = format!("{:.4}", v);
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.into()
    }
}

/// The range of finite `values` with 5% of room each side (`(0, 1)` when there are none).
pub fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    if lo > hi {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9 * (1.0 + hi.abs()));
    (lo - pad, hi + pad)
}

/// The smallest and largest ends of a logarithmic axis.
const LOG_LIMITS: (f64, f64) = (1e-100, 1e100);

/// The range of the positive `values` for a log axis, widened to whole factors of ten below
/// and above when it spans less than one, within [`LOG_LIMITS`]; `None` when no value is
/// positive.
pub fn log_range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    (lo <= hi).then(|| {
        // Held within LOG_LIMITS: the plotting library's search for a logarithmic axis's
        // ticks does not end on a range of 400 decades, or on a subnormal or infinite end
        // (200 decades take milliseconds); values outside are clipped.
        let (lo, hi) = (
            (lo / 1.5).clamp(LOG_LIMITS.0, LOG_LIMITS.1),
            (hi * 1.5).clamp(LOG_LIMITS.0, LOG_LIMITS.1),
        );
        let hi = if hi > lo { hi } else { lo * 10.0 };
        if hi / lo < 10.0 {
            (
                10f64.powf(lo.log10().floor()),
                10f64.powf(hi.log10().ceil()),
            )
        } else {
            (lo, hi)
        }
    })
}

/// Writes one figure as `<dir>/<name>.svg` and `<dir>/<name>.png` (each written whole under a
/// temporary name and renamed), drawing it twice through `draw`; returns the two paths.
pub fn save(
    dir: &Path,
    name: &str,
    size: (u32, u32),
    draw_svg: impl FnOnce(&DrawingArea<SVGBackend, Shift>) -> Result<()>,
    draw_png: impl FnOnce(&DrawingArea<BitMapBackend, Shift>) -> Result<()>,
) -> Result<[PathBuf; 2]> {
    let failed = |path: &Path, e: &dyn std::fmt::Display| {
        super::PlotError::Draw(format!("{}: {e}", path.display()))
    };
    let svg_path = dir.join(format!("{name}.svg"));
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| failed(&svg_path, &e))?;
        draw_svg(&root)?;
        root.present().map_err(|e| failed(&svg_path, &e))?;
    }
    crate::log::write_atomic(&svg_path, svg.as_bytes())?;
    let png_path = dir.join(format!("{name}.png"));
    let mut pixels = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| failed(&png_path, &e))?;
        draw_png(&root)?;
        root.present().map_err(|e| failed(&png_path, &e))?;
    }
    let mut png = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut png),
        &pixels,
        size.0,
        size.1,
        image::ColorType::Rgb8,
    )
    .map_err(|e| failed(&png_path, &e))?;
    crate::log::write_atomic(&png_path, &png)?;
    Ok([svg_path, png_path])
}

/// [`save`] with one drawing function for both backends: `figure!(dir, name, size, |root|
/// body)` expands `body` once per backend.
macro_rules! figure {
    ($dir:expr, $name:expr, $size:expr, |$root:ident| $body:expr) => {
        $crate::plot::style::save(
            $dir,
            $name,
            $size,
            |$root: &plotters::drawing::DrawingArea<
                plotters::backend::SVGBackend,
                plotters::coord::Shift,
            >| $body,
            |$root: &plotters::drawing::DrawingArea<
                plotters::backend::BitMapBackend,
                plotters::coord::Shift,
            >| $body,
        )
    };
}
pub(crate) use figure;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_have_no_negative_zero_and_few_digits() {
        assert_eq!(tick(&-0.0), "0");
        assert_eq!(tick(&(-1e-17 + 1e-17)), "0");
        assert_eq!(tick(&0.25), "0.25");
        assert_eq!(tick(&-0.1), "-0.1");
        assert_eq!(tick(&0.30000000000000004), "0.3");
        assert_eq!(tick(&1e-4), "1e-4");
        assert_eq!(tick(&2.5e-5), "2.5e-5");
        assert_eq!(tick(&120.0), "120");
    }

    #[test]
    fn log_ranges_cover_their_values_and_a_decade() {
        let (lo, hi) = log_range([0.02, 0.05, -1.0, f64::NAN].into_iter()).unwrap();
        assert!(lo <= 0.02 && hi >= 0.05 && hi / lo >= 10.0, "{lo} {hi}");
        assert!(log_range([0.0, -1.0].into_iter()).is_none());
        // Extreme values: ends a logarithmic axis can tick (audit item 12).
        for v in [5e-324, 1e-310, 1e308, f64::MAX] {
            let (lo, hi) = log_range([v, 1.0].into_iter()).unwrap();
            assert!(lo >= 1e-100 && hi <= 1e100 && lo < hi, "{v}: {lo} {hi}");
        }
    }
}
