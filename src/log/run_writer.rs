//! The seam of the log formats: one [`RunWriter`] a format, fed every logged step in order on
//! the log thread and then the end of the run. The list a run writes is [`run_writers`]; a new
//! format is a file of this module implementing the trait and its line there.

use super::{CsvLog, LogOptions, McapLog};
use crate::control::PlaneReconstruction;
use crate::scene::Scene;
use crate::sim::StepRecord;
use foxglove::schemas::log::Level;
use std::io;
use std::path::Path;

/// How a run ended, for the formats that log it.
pub struct RunEnd<'a> {
    /// The run's scene.
    pub scene: &'a Scene,
    /// The planes the law reconstructed (section 5), drawn from the scene's goal view.
    pub reconstruction: &'a [PlaneReconstruction],
    /// The level of the final event (an error for a run that failed).
    pub level: Level,
    /// The final event: the run's status and reason.
    pub message: &'a str,
}

/// One log format of a run folder. Its files are created before the run starts (so a folder
/// that cannot be written fails before the loop), written on the log thread, and complete
/// only after [`RunWriter::finish`].
pub trait RunWriter: Send {
    /// Writes one logged step.
    fn record(&mut self, rec: &StepRecord) -> io::Result<()>;

    /// Writes the end of the run and closes the files.
    fn finish(self: Box<Self>, end: &RunEnd) -> io::Result<()>;
}

/// The formats of a run of `law` on `scene` in `dir`, in the order they are fed: the CSV
/// tables, then `run.mcap`.
pub fn run_writers(
    dir: &Path,
    scene: &Scene,
    law: &str,
    options: &LogOptions,
) -> io::Result<Vec<Box<dyn RunWriter>>> {
    Ok(vec![
        Box::new(CsvLog::create(dir, scene)?),
        Box::new(McapLog::create(&dir.join("run.mcap"), scene, law, options)?),
    ])
}
