//! Run logs: `steps.csv`, `features.csv`, `weights.csv`, `run.mcap` and `summary.json`,
//! written into a folder that appears only once it is complete.

mod csv_log;
mod mcap_log;
mod output;
mod summary;

pub use csv_log::CsvLog;
pub use mcap_log::McapLog;
pub use output::OutputDir;
pub use summary::{ReconstructedPlane, Summary};

use crate::sim::{Recorder, StepRecord};

/// Every log of a run: the CSV tables and, optionally, the MCAP file.
pub struct RunLog {
    pub csv: CsvLog,
    pub mcap: Option<McapLog>,
}

impl Recorder for RunLog {
    fn record(&mut self, rec: &StepRecord) -> std::io::Result<()> {
        self.csv.record(rec)?;
        if let Some(m) = &mut self.mcap {
            m.record(rec)?;
        }
        Ok(())
    }
}
