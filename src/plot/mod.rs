//! `servo plot`: the figures of a run folder, of a multi-law folder (every law on shared axes)
//! or of a batch folder, as SVG and PNG under the folder's `figures/`, named by content:
//!
//! - a run: `errors` (translation, rotation and image errors against time, log scale, with the
//!   stop thresholds), `twist`, `weights` (one panel per plane: `lambda` and its three
//!   weights), `camera-path` (seen from above and from the side, to scale, with the planes,
//!   the start, the goal and the optical axis), `image-trajectories` (the image frame, every
//!   feature, the reference feature and its straight path);
//! - a multi-law folder (`servo run --law a,b`): `errors`, `twist` (speeds), `camera-paths`,
//!   `reference-point` (the reference feature's image path under every law);
//! - a batch: `steps-to-converge`, `final-translation-error`, `final-rotation-error`
//!   (ECDFs per law, the failures counted, the stop thresholds marked).
//!
//! Sizes are in inches at `--dpi` (default 150). Text needs a TrueType font: `SERVO_FONT`, or
//! DejaVu Sans / Liberation Sans where Linux distributions install them.

mod batch;
mod chart;
mod image;
mod laws;
mod run;
pub(crate) mod style;
mod table;
mod vary;

use std::path::{Path, PathBuf};

type Result<T> = std::result::Result<T, PlotError>;

/// Why figures could not be drawn.
#[derive(Debug)]
pub enum PlotError {
    /// The folder is none servo wrote, or an option is out of range: nothing was drawn.
    Input(String),
    /// A file could not be read or written (the error names it).
    Io(std::io::Error),
    /// A table lacks a column a figure needs, or cannot be read as CSV (its path and why).
    Table(String),
    /// No usable TrueType font for the figures' text.
    Font(String),
    /// The drawing library failed.
    Draw(String),
}

impl std::fmt::Display for PlotError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PlotError::Io(e) => write!(f, "{e}"),
            PlotError::Input(why)
            | PlotError::Table(why)
            | PlotError::Font(why)
            | PlotError::Draw(why) => f.write_str(why),
        }
    }
}

impl std::error::Error for PlotError {}

impl From<std::io::Error> for PlotError {
    fn from(e: std::io::Error) -> Self {
        PlotError::Io(e)
    }
}

/// A drawing error as a [`PlotError::Draw`].
fn drawing(e: impl std::fmt::Display) -> PlotError {
    PlotError::Draw(e.to_string())
}

/// Lowest and highest `--dpi`.
pub const DPI_RANGE: std::ops::RangeInclusive<u32> = 50..=600;

/// How the figures are drawn.
#[derive(Debug, Clone, Copy)]
pub struct PlotOptions {
    /// Pixels an inch of the PNGs (the SVGs have the same size in pixels).
    pub dpi: u32,
}

impl Default for PlotOptions {
    fn default() -> Self {
        Self { dpi: 150 }
    }
}

/// The figures of `dir` (a run, multi-law or batch folder), written under `dir/figures/`.
/// Returns the files written.
pub fn plot(dir: &Path, opts: &PlotOptions) -> Result<Vec<PathBuf>> {
    if !DPI_RANGE.contains(&opts.dpi) {
        return Err(PlotError::Input(format!(
            "--dpi {}: expected {} to {}",
            opts.dpi,
            DPI_RANGE.start(),
            DPI_RANGE.end()
        )));
    }
    style::register_font()?;
    let st = style::Style { dpi: opts.dpi };
    let out = || {
        crate::log::create_dirs_within(dir, Path::new(crate::log::FIGURES_FOLDER))
            .map_err(PlotError::Io)
    };
    if dir.join("runs.csv").is_file() {
        return batch::figures(dir, &out()?, &st);
    }
    if dir.join("steps.csv").is_file() {
        return run::figures(dir, &out()?, &st);
    }
    let laws = laws::law_folders(dir);
    if !laws.is_empty() {
        return laws::figures(dir, &laws, &out()?, &st);
    }
    Err(PlotError::Input(format!(
        "{}: not a folder servo wrote: no steps.csv (a run), runs.csv (a batch) or law folders \
         (servo run --law a,b)",
        dir.display()
    )))
}
