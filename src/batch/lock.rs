//! `batch.lock`: one servo process at a time writes a batch folder. The lock holds the pid of
//! its owner; a lock whose process is gone (a kill) is taken over.

use super::BatchError;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The lock file of a batch folder.
pub const LOCK: &str = "batch.lock";

/// A held lock, released (removed) when dropped.
#[derive(Debug)]
pub struct BatchLock {
    path: PathBuf,
}

/// The pid holding `dir`'s lock, if its process is alive.
pub fn holder(dir: &Path) -> Option<u32> {
    let pid: u32 = std::fs::read_to_string(dir.join(LOCK))
        .ok()?
        .trim()
        .parse()
        .ok()?;
    (pid != std::process::id() && alive(pid)).then_some(pid)
}

fn alive(pid: u32) -> bool {
    Path::new("/proc").join(pid.to_string()).exists()
}

/// The refusal of a batch folder `dir` another live servo (`pid`) is writing.
pub(super) fn busy(pid: u32, dir: &Path) -> BatchError {
    BatchError::Refused(format!(
        "another servo (pid {pid}) is writing {}: wait for it, or stop it first",
        dir.display()
    ))
}

impl BatchLock {
    /// Takes the lock of the batch folder `dir`: refused while another live servo holds it.
    pub fn acquire(dir: &Path) -> Result<Self, BatchError> {
        let path = dir.join(LOCK);
        for _ in 0..2 {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    f.write_all(format!("{}\n", std::process::id()).as_bytes())?;
                    return Ok(Self { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    if let Some(pid) = holder(dir) {
                        return Err(busy(pid, dir));
                    }
                    // Left by a killed servo (never a link: only removed, not followed).
                    std::fs::remove_file(&path)?;
                }
                Err(e) => {
                    return Err(BatchError::Io(std::io::Error::new(
                        e.kind(),
                        format!("cannot create {}: {e}", path.display()),
                    )))
                }
            }
        }
        Err(BatchError::Refused(format!(
            "cannot take the lock {}: another servo keeps creating it",
            path.display()
        )))
    }
}

impl BatchLock {
    /// The lock follows its folder, renamed to `dir`.
    pub fn moved_to(&mut self, dir: &Path) {
        self.path = dir.join(LOCK);
    }
}

impl Drop for BatchLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}
