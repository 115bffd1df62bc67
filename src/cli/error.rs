//! Why a command failed, and the one table of exit statuses (the README's "Exit status").

use servo::batch::BatchError;
use servo::scene::SceneError;
use std::fmt;
use std::io;
use std::process::ExitCode;

/// A command's failure: [`CliError::exit_code`] is its status, its text what `main` prints
/// after `error: `.
#[derive(Debug)]
pub enum CliError {
    /// What the command was given cannot be used (a law named twice, a replayed run without a
    /// start, a missing folder): nothing was done.
    Usage(String),
    /// The scene file.
    Scene(SceneError),
    /// Reading or writing: a missing input or an output folder that exists or is not servo's
    /// (nothing was done), or a failure during the work.
    Io(io::Error),
    /// The folders to merge are not the shards of one batch, a baseline is malformed, or a
    /// batch folder cannot be used as asked (another servo writes it, a resumed batch is not
    /// the one in it).
    Refused(String),
    /// The work failed for another reason (a figure that cannot be drawn).
    Failed(String),
}

impl CliError {
    /// 2 when the command could not start because of what it was given (before any work), 1
    /// for a failure during the work.
    pub fn exit_code(&self) -> ExitCode {
        match self {
            CliError::Usage(_) | CliError::Scene(_) | CliError::Refused(_) => ExitCode::from(2),
            CliError::Io(e) => io_exit_code(e),
            CliError::Failed(_) => ExitCode::FAILURE,
        }
    }
}

/// The status of an I/O error: 2 for what the command was given (a missing input path, an
/// output folder that exists or is not servo's, a path naming no folder), 1 otherwise.
fn io_exit_code(e: &io::Error) -> ExitCode {
    use io::ErrorKind::{AlreadyExists, InvalidInput, NotFound};
    match e.kind() {
        AlreadyExists | InvalidInput | NotFound => ExitCode::from(2),
        _ => ExitCode::FAILURE,
    }
}

/// A first Ctrl-C (or SIGTERM, SIGHUP) stopped the work cleanly.
pub const INTERRUPTED: u8 = 130;

/// A check found a regression.
pub const REGRESSED: u8 = 1;

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CliError::Usage(why) | CliError::Refused(why) | CliError::Failed(why) => {
                f.write_str(why)
            }
            CliError::Scene(e) => write!(f, "{e}"),
            CliError::Io(e) => write!(f, "{e}"),
        }
    }
}

impl From<io::Error> for CliError {
    fn from(e: io::Error) -> Self {
        CliError::Io(e)
    }
}

impl From<BatchError> for CliError {
    fn from(e: BatchError) -> Self {
        match e {
            BatchError::Refused(why) => CliError::Refused(why),
            BatchError::Io(e) => CliError::Io(e),
        }
    }
}

impl From<SceneError> for CliError {
    fn from(e: SceneError) -> Self {
        CliError::Scene(e)
    }
}
