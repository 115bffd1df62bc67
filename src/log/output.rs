//! An output folder written under a temporary name and renamed into place when complete, so
//! that a folder with the final name is always a complete run.

use std::io;
use std::path::{Path, PathBuf};

/// A run's output folder in the making.
#[derive(Debug)]
pub struct OutputDir {
    tmp: PathBuf,
    target: PathBuf,
    force: bool,
    committed: bool,
}

impl OutputDir {
    /// Prepares `target`: fails when it exists and `force` is false; otherwise creates a fresh
    /// temporary sibling `.NAME.partial-PID` to write into.
    pub fn create(target: &Path, force: bool) -> io::Result<Self> {
        if target.exists() && !force {
            return Err(io::Error::new(
                io::ErrorKind::AlreadyExists,
                format!(
                    "{} already exists: pass --force to replace it, or --out another folder",
                    target.display()
                ),
            ));
        }
        let name = target.file_name().ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("{} names no folder", target.display()),
            )
        })?;
        let parent = target
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        std::fs::create_dir_all(parent).map_err(|e| {
            io::Error::new(e.kind(), format!("cannot create {}: {e}", parent.display()))
        })?;
        let tmp = parent.join(format!(
            ".{}.partial-{}",
            name.to_string_lossy(),
            std::process::id()
        ));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp)?;
        }
        std::fs::create_dir(&tmp).map_err(|e| {
            io::Error::new(e.kind(), format!("cannot create {}: {e}", tmp.display()))
        })?;
        Ok(Self {
            tmp,
            target: target.to_path_buf(),
            force,
            committed: false,
        })
    }

    /// Path of a file inside the folder being written.
    pub fn file(&self, name: &str) -> PathBuf {
        self.tmp.join(name)
    }

    /// The final folder.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Moves the complete folder into place (replacing an old one when forced).
    pub fn commit(mut self) -> io::Result<PathBuf> {
        if self.target.exists() && self.force {
            std::fs::remove_dir_all(&self.target)?;
        }
        std::fs::rename(&self.tmp, &self.target)?;
        self.committed = true;
        Ok(self.target.clone())
    }
}

impl Drop for OutputDir {
    /// An output folder that was never committed is removed: nothing half-written is left.
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}
