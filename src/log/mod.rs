//! Run logs: `steps.csv`, `features.csv`, `weights.csv`, `run.mcap` and `summary.json`,
//! written into a folder that appears only once it is complete, by a thread of their own.

mod csv_log;
pub mod layout;
pub mod markdown;
mod mcap_log;
mod mcap_scene;
mod metric;
mod output;
mod protobuf;
mod provenance;
mod row_block;
pub mod run_writer;
mod summary;
mod writer;

use csv_log::CsvLog;
use mcap_log::McapLog;
pub use metric::Metric;
pub use output::{
    create_dirs_within, create_new, is_figure, remove_stale_run_files, write_atomic,
    write_atomic_with, Kind, OutputDir, FIGURES, FIGURES_FOLDER, RUN_FILES,
};
pub use provenance::{scene_sha256, Provenance};
pub use summary::{ReconstructedPlane, Summary};
pub use writer::RunLog;

/// Chunk compression of `run.mcap`. None by default: compressing costs more than the rest of
/// the log (zstd about 25 and lz4 about 17 instructions a byte on this data, against the loop's
/// 250,000 a step for 12 KB of MCAP); `zstd` makes the file 2.5 times smaller, `lz4` 1.4 times.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    #[default]
    /// No compression (the fastest).
    None,
    /// LZ4 chunks.
    Lz4,
    /// Zstandard chunks (the smallest).
    Zstd,
}

/// What the logs of a run hold, besides what every run writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LogOptions {
    /// Chunk compression of `run.mcap`.
    pub compression: Compression,
    /// `/camera/image` of `run.mcap` (the rendered view) at the first logged step of every
    /// `image_every` steps; 0 for none.
    pub image_every: u32,
    /// The per-step rows of the CSV tables and messages of `run.mcap` of every `log_every`-th
    /// step (at least 1), of every step with an event, and of the last step.
    pub log_every: u32,
}

impl LogOptions {
    /// `--image-every` by default: 2.5 pictures a second at the usual 40 ms period.
    pub const IMAGE_EVERY: u32 = 10;
}

impl Default for LogOptions {
    fn default() -> Self {
        Self {
            compression: Compression::None,
            image_every: Self::IMAGE_EVERY,
            log_every: 1,
        }
    }
}

impl Compression {
    /// The values of `--mcap-compression`, in words.
    pub const CHOICES: &str = "none, lz4 or zstd";

    /// Its `--mcap-compression` name.
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Lz4 => "lz4",
            Self::Zstd => "zstd",
        }
    }

    /// The compression by its `--mcap-compression` name.
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "none" => Some(Self::None),
            "lz4" => Some(Self::Lz4),
            "zstd" => Some(Self::Zstd),
            _ => None,
        }
    }
}
