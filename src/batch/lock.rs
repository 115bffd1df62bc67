//! `batch.lock`: one servo process at a time writes a batch folder. The lock is an advisory
//! lock the kernel keeps on the open file (`flock`: on a shared file system, NFS included, the
//! server's lock), so it is released when its holder exits or is killed, on any node and in
//! any pid namespace; the file's text, `pid host`, only names the holder in a refusal.
//!
//! A lock left held by a holder that is gone without its kernel knowing (a node of a cluster
//! that died while its NFS lease runs) is broken by removing `batch.lock` by hand: the next
//! servo creates a new file and locks that one.

use super::BatchError;
use std::fs::{File, TryLockError};
use std::io::{Read, Seek, Write};
use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

/// The lock file of a batch folder.
pub const LOCK: &str = "batch.lock";

/// A held lock: the open, locked file, removed when dropped (the kernel's lock goes with the
/// file's last descriptor).
#[derive(Debug)]
pub struct BatchLock {
    path: PathBuf,
    _file: File,
}

/// Opens (or creates) `path` for reading and writing, never through a link.
fn open(path: &Path) -> std::io::Result<File> {
    std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
}

/// Who holds `dir`'s lock (its `pid host` text), if another open file holds it now.
pub fn holder(dir: &Path) -> Option<String> {
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW)
        .open(dir.join(LOCK))
        .ok()?;
    match file.try_lock_shared() {
        Ok(()) => None, // nobody holds it (released when `file` closes)
        Err(TryLockError::WouldBlock) => Some(text_of(&file)),
        Err(TryLockError::Error(_)) => None,
    }
}

/// The holder's words from the lock's text: `pid P on H`, or what the file says.
fn text_of(mut file: &File) -> String {
    let mut text = String::new();
    let _ = file.read_to_string(&mut text);
    match text.split_whitespace().collect::<Vec<_>>()[..] {
        [pid, host] => format!("pid {pid} on {host}"),
        [pid] => format!("pid {pid}"),
        _ => "a process that does not say which".into(),
    }
}

/// The refusal of a batch folder `dir` another servo (`who`) is writing.
pub(super) fn busy(who: &str, dir: &Path) -> BatchError {
    BatchError::Refused(format!(
        "another servo ({who}) is writing {}: wait for it, or stop it first (a holder that is \
         gone without its kernel knowing, a dead node on a shared file system: remove {} by \
         hand)",
        dir.display(),
        dir.join(LOCK).display()
    ))
}

/// This machine's name, for the lock's text.
fn host() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty() && !h.contains(char::is_whitespace))
        .unwrap_or_else(|| "unknown-host".into())
}

impl BatchLock {
    /// Takes the lock of the batch folder `dir`: refused while another servo holds it.
    pub fn acquire(dir: &Path) -> Result<Self, BatchError> {
        let path = dir.join(LOCK);
        let io = |e: std::io::Error| {
            BatchError::Io(std::io::Error::new(
                e.kind(),
                format!("cannot take the lock {}: {e}", path.display()),
            ))
        };
        // A lock removed by its holder between our open and our lock is a lock on a file no
        // longer at `path`: try again on the one there now.
        for _ in 0..8 {
            let mut file = open(&path).map_err(io)?;
            match file.try_lock() {
                Ok(()) => {}
                Err(TryLockError::WouldBlock) => return Err(busy(&text_of(&file), dir)),
                Err(TryLockError::Error(e)) => return Err(io(e)),
            }
            let same = std::fs::symlink_metadata(&path)
                .is_ok_and(|m| file.metadata().is_ok_and(|f| f.ino() == m.ino()));
            if !same {
                continue;
            }
            file.set_len(0).map_err(io)?;
            file.rewind().map_err(io)?;
            file.write_all(format!("{} {}\n", std::process::id(), host()).as_bytes())
                .map_err(io)?;
            return Ok(Self { path, _file: file });
        }
        Err(BatchError::Refused(format!(
            "cannot take the lock {}: other servos keep replacing it",
            path.display()
        )))
    }

    /// The lock follows its folder, renamed to `dir`.
    pub fn moved_to(&mut self, dir: &Path) {
        self.path = dir.join(LOCK);
    }
}

impl Drop for BatchLock {
    fn drop(&mut self) {
        // Removed while still locked: a servo that opened it meanwhile finds it gone from the
        // path once it holds it, and takes the new one.
        let _ = std::fs::remove_file(&self.path);
    }
}
