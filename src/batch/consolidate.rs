//! A batch's `runs.csv` written from the rows its folder holds, in memory bounded in their
//! number: the rows of its `runs.csv` (sorted by run, then law) and of its journal (in the order
//! the runs finished) merged into one sorted table, each run and law once.
//!
//! The journal's rows are nearly sorted: a batch runs its jobs window by window
//! ([`WINDOW`] jobs in run order, the next window started once the last one's runs are all
//! journaled), so a row lies less than a window and a run's laws from its place. A heap of
//! [`REORDER`] rows puts them in order; a row found out of order beyond it is an error, never
//! a table silently unsorted.

use super::table::{journal_rows, Rows, RunRow, JOURNAL};
use crate::log::write_atomic_with;
use sha2::{Digest, Sha256};
use std::cmp::{Ordering, Reverse};
use std::collections::BinaryHeap;
use std::fs::File;
use std::io::{self, BufReader, Write};
use std::path::Path;

/// Jobs a batch runs at once, in run order: its journal's rows are never further from their
/// place than this (and a run's laws).
pub const WINDOW: usize = 4096;

/// Rows the journal's reordering holds: twice [`WINDOW`], which a window and a run's laws
/// (at most [`WINDOW`]) never exceed.
const REORDER: usize = 2 * WINDOW;

/// A row ordered by run, then law name: the order of `runs.csv`.
struct Keyed(RunRow);

impl Keyed {
    fn key(&self) -> (u64, &str) {
        (self.0.run, self.0.law.name())
    }
}

impl PartialEq for Keyed {
    fn eq(&self, other: &Self) -> bool {
        self.key() == other.key()
    }
}

impl Eq for Keyed {}

impl PartialOrd for Keyed {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Keyed {
    fn cmp(&self, other: &Self) -> Ordering {
        self.key().cmp(&other.key())
    }
}

/// The rows of `rows` in order, through a heap of [`REORDER`].
struct Reordered<I> {
    rows: I,
    heap: BinaryHeap<Reverse<Keyed>>,
    last: Option<(u64, String)>,
    what: String,
}

impl<I: Iterator<Item = io::Result<RunRow>>> Iterator for Reordered<I> {
    type Item = io::Result<RunRow>;

    fn next(&mut self) -> Option<io::Result<RunRow>> {
        while self.heap.len() < REORDER {
            match self.rows.next() {
                Some(Ok(r)) => self.heap.push(Reverse(Keyed(r))),
                Some(Err(e)) => return Some(Err(e)),
                None => break,
            }
        }
        let Reverse(Keyed(row)) = self.heap.pop()?;
        let key = (row.run, row.law.name().to_string());
        if self.last.as_ref().is_some_and(|last| key < *last) {
            return Some(Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "{}: run {} of {} is out of the order servo writes (more than {REORDER} rows \
                     from its place): not a journal of this servo",
                    self.what, row.run, row.law
                ),
            )));
        }
        self.last = Some(key);
        Some(Ok(row))
    }
}

/// What [`consolidate`] wrote.
#[derive(Debug, Clone)]
pub struct Written {
    /// Rows of the new `runs.csv`.
    pub rows: u64,
    /// Its SHA-256 (hex), which `batch.json` records.
    pub sha256: String,
}

/// A writer that hashes what it writes.
struct Hashing<W> {
    inner: W,
    hash: Sha256,
}

impl<W: Write> Write for Hashing<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hash.update(&buf[..n]);
        Ok(n)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

/// Writes the batch folder `dir`'s `runs.csv` (with the `columns`) from the rows of its
/// `runs.csv` and of its journal, sorted by run then law, the first of two rows of one run and
/// law kept (a row both in `runs.csv` and in a journal not yet removed); `each` sees every row
/// written, in order, and may refuse it. The journal is left in place (removed by the caller
/// once `batch.json` records the new table).
pub fn consolidate(
    dir: &Path,
    columns: &super::table::Columns,
    known: &[String],
    mut each: impl FnMut(&RunRow) -> io::Result<()>,
) -> io::Result<Written> {
    let path = dir.join("runs.csv");
    let old = match File::open(&path) {
        Ok(f) => Some(Rows::new(BufReader::new(f), &path, known)?),
        Err(e) if e.kind() == io::ErrorKind::NotFound => None,
        Err(e) => return Err(io::Error::new(e.kind(), format!("{}: {e}", path.display()))),
    };
    let mut old = old.into_iter().flatten().peekable();
    let mut new = Reordered {
        rows: journal_rows(dir, known)?.into_iter().flatten(),
        heap: BinaryHeap::new(),
        last: None,
        what: dir.join(JOURNAL).display().to_string(),
    }
    .peekable();
    write_atomic_with(&path, |w| {
        let mut out = Hashing {
            inner: w,
            hash: Sha256::new(),
        };
        let mut rows = 0u64;
        let mut csv = csv::Writer::from_writer(&mut out);
        csv.write_record(super::runs_header(columns))?;
        let mut last: Option<(u64, String)> = None;
        loop {
            // The smaller of the two heads, the old table's first on a tie.
            let take_old = match (old.peek(), new.peek()) {
                (None, None) => break,
                (Some(Err(_)), _) | (Some(_), None) => true,
                (None, Some(_)) | (_, Some(Err(_))) => false,
                (Some(Ok(a)), Some(Ok(b))) => (a.run, a.law.name()) <= (b.run, b.law.name()),
            };
            let row = if take_old { old.next() } else { new.next() };
            let row = row.expect("a head was there")?;
            let key = (row.run, row.law.name().to_string());
            match &last {
                Some(l) if key == *l => continue,
                Some(l) if key < *l => {
                    return Err(io::Error::new(
                        io::ErrorKind::InvalidData,
                        format!(
                            "{}: run {} of {} is out of order (runs.csv is sorted by run, then \
                             law): not a table servo wrote",
                            path.display(),
                            row.run,
                            row.law
                        ),
                    ))
                }
                _ => {}
            }
            each(&row)?;
            csv.write_record(row.cells())?;
            rows += 1;
            last = Some(key);
        }
        csv.flush()?;
        drop(csv);
        Ok((rows, out.hash))
    })
    .map(|(rows, hash)| Written {
        rows,
        sha256: hash.finalize().iter().map(|b| format!("{b:02x}")).collect(),
    })
}

/// The aggregates of the batch folder `dir`'s `runs.csv`, over passes of the file.
pub fn aggregates(dir: &Path, known: &[String]) -> io::Result<Vec<super::AggregateRow>> {
    let path = dir.join("runs.csv");
    super::aggregate::aggregate_passes(
        || {
            let file = File::open(&path)
                .map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
            Rows::new(BufReader::new(file), &path, known)
        },
        super::aggregate::COLLECTED,
    )
}
