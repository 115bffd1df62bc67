//! Why a batch did not run: a refusal of what it was asked (nothing was done to the folder), or
//! a failure reading or writing.

use std::fmt;
use std::io;

/// A batch's failure.
#[derive(Debug)]
pub enum BatchError {
    /// The folder cannot be used as asked: another live servo is writing it, or a resumed
    /// batch is not the one in the folder (another scene, servo, seed, law list or shard).
    /// Nothing was written.
    Refused(String),
    /// Reading or writing the batch's folder.
    Io(io::Error),
}

impl fmt::Display for BatchError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BatchError::Refused(why) => f.write_str(why),
            BatchError::Io(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for BatchError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            BatchError::Refused(_) => None,
            BatchError::Io(e) => Some(e),
        }
    }
}

impl From<io::Error> for BatchError {
    fn from(e: io::Error) -> Self {
        BatchError::Io(e)
    }
}
