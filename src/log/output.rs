//! Output folders and files that appear only when complete, replace only what servo wrote, and
//! never write through a link.
//!
//! - A folder is written under a temporary sibling `.NAME.partial-PID[-K]`, created exclusively
//!   (an existing entry of that name, a planted link included, is never reused), and renamed to
//!   its final name when complete: a folder with the final name is always complete.
//! - `--force` replaces an existing folder only when servo wrote it ([`Kind`]: a run folder holds
//!   a servo `summary.json`, a batch folder its `batch.json` or `runs.csv`, and nothing but the
//!   files servo writes there); anything else is refused before any work is done. The old
//!   folder is moved aside, the new one renamed into place, then the old one removed: the final
//!   name never holds a mix of old and new files.
//! - Files are created with `create_new` (never following or truncating an existing entry), and
//!   single files are replaced by renaming a fresh temporary file over them ([`write_atomic`]),
//!   which replaces a link rather than writing through it.

use std::ffi::OsString;
use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::path::{Component, Path, PathBuf};

/// What kind of folder servo writes, to recognise one it may replace.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// One run's logs (`servo run`, a batch's `--logs full` run).
    Run,
    /// A batch or merged batch (`servo batch`, `servo merge`).
    Batch,
    /// The estimator table of `servo estimate`.
    Estimate,
}

/// Files `servo run` writes into a run folder.
pub const RUN_FILES: [&str; 7] = [
    "steps.csv",
    "features.csv",
    "weights.csv",
    "run.mcap",
    "summary.json",
    "scene.toml",
    "foxglove-layout.json",
];

/// Figures `servo plot` writes into the `figures` folder of a run, multi-law or batch folder
/// (each as `.svg` and `.png`).
pub const FIGURES: [&str; 12] = [
    "errors",
    "twist",
    "weights",
    "camera-path",
    "image-trajectories",
    "camera-paths",
    "reference-point",
    "steps-to-converge",
    "final-translation-error",
    "final-rotation-error",
    "domain-rotation-convergence",
    "domain-distance-convergence",
];

/// Whether `stem` names a figure servo writes: one of [`FIGURES`], or a robustness curve of
/// a batch with `[batch.vary]`, `vary-<parameter>-convergence` or `vary-<parameter>-error`.
pub fn is_figure(stem: &str) -> bool {
    FIGURES.contains(&stem)
        || stem
            .strip_prefix("vary-")
            .and_then(|s| {
                s.strip_suffix("-convergence")
                    .or_else(|| s.strip_suffix("-error"))
            })
            .is_some_and(|p| crate::scene::vary::variable(p).is_some())
}

/// The folder of [`FIGURES`].
pub const FIGURES_FOLDER: &str = "figures";

/// Figures earlier versions of `servo plot` wrote beside a run's logs (still servo's files).
pub const RUN_FIGURES: [&str; 5] = [
    "twist-linear",
    "twist-angular",
    "weights",
    "camera-path",
    "image-trajectories",
];

/// Files `servo batch` and `servo merge` write into a batch folder, besides the `runs` folder.
pub const BATCH_FILES: [&str; 7] = [
    "runs.csv",
    "aggregate.csv",
    "aggregate.md",
    "batch.json",
    "scene.toml",
    "runs.journal",
    "batch.lock",
];

/// Files `servo estimate` writes.
pub const ESTIMATE_FILES: [&str; 3] = ["estimates.csv", "estimate.csv", "estimate.md"];

/// Figures earlier versions of `servo plot` wrote beside a batch's tables.
pub const BATCH_FIGURES: [&str; 3] = [
    "histogram-steps",
    "histogram-final-translation-error",
    "histogram-final-rotation-error",
];

fn error(kind: io::ErrorKind, message: String) -> io::Error {
    io::Error::new(kind, message)
}

/// `(parent, name)` of an output path: the last component must name a folder (`dir/.` is
/// `dir`; `..`, `/` and the empty path are refused).
fn split(target: &Path) -> io::Result<(PathBuf, OsString)> {
    let Some(Component::Normal(name)) = target.components().next_back() else {
        return Err(error(
            io::ErrorKind::InvalidInput,
            format!(
                "{} names no folder: give a folder name, e.g. runs/mine",
                target.display()
            ),
        ));
    };
    let parent = target
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    Ok((parent.to_path_buf(), name.to_os_string()))
}

/// `target` as [`split`] reads it: `dir/.` is `dir`, a bare name stays bare.
fn normalized(target: &Path) -> io::Result<PathBuf> {
    let (parent, name) = split(target)?;
    Ok(
        match target.parent().filter(|p| !p.as_os_str().is_empty()) {
            Some(_) => parent.join(name),
            None => PathBuf::from(name),
        },
    )
}

/// Why `dir` is not a folder servo wrote of `kind`, or `None` when it is. With `whole`, the
/// folder is to be replaced, and every run folder of a batch's `runs` is checked too (a resume
/// deletes nothing there: it writes only runs not yet done, each file created new).
fn not_written_by_servo(dir: &Path, kind: Kind, whole: bool) -> Option<String> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) => return Some(format!("it cannot be read ({e})")),
    };
    let marker: &[&str] = match kind {
        Kind::Run => &["summary.json"],
        Kind::Batch => &["batch.json", "runs.csv"],
        Kind::Estimate => &["estimates.csv"],
    };
    let mut marked = false;
    for entry in entries {
        let Ok(entry) = entry else {
            return Some("it cannot be read".into());
        };
        let name = entry.file_name();
        let name = name.to_string_lossy();
        match std::fs::symlink_metadata(entry.path()) {
            Err(_) => return Some(format!("{name} cannot be read")),
            Ok(m) if m.file_type().is_symlink() => {
                return Some(format!(
                    "{name} is a symbolic link, which servo never writes"
                ))
            }
            Ok(_) => {}
        }
        if !servos_entry(&entry.path(), &name, kind) {
            return Some(format!("it holds {name}, which servo does not write there"));
        }
        marked |= marker.contains(&name.as_ref());
    }
    if !marked {
        return Some(format!("it has no {}", marker.join(" or ")));
    }
    contents_are_servos(dir, kind, whole)
}

/// The fields servo's JSON files carry, by file: a file of that name without them is not
/// servo's.
const JSON_FIELDS: [(&str, &[&str]); 2] = [
    ("summary.json", &["scene", "law", "status"]),
    (
        "batch.json",
        &["scene", "scene_sha256", "runs", "seed", "laws", "complete"],
    ),
];

/// The first columns of servo's tables, by file (`batch::runs_header`,
/// `batch::aggregate_header`, `estimate::ESTIMATES_HEADER`, `estimate::SUMMARY_HEADER`;
/// `output::force_recognises_servos_folders_by_their_contents_not_their_names` checks that
/// servo's own folders pass): a table of that name that begins otherwise is not servo's.
const TABLE_STARTS: [(&str, &str); 4] = [
    ("runs.csv", "run,law,seed,"),
    ("aggregate.csv", "law,runs,converged,"),
    ("estimates.csv", "draw,seed,estimator,"),
    ("estimate.csv", "estimator,draws,failed,"),
];

/// Why the files by which servo recognises a folder of `kind` are not servo's (a user's own
/// `runs.csv`, a `batch.json` of other fields), or `None`: each JSON file and table present
/// must be servo's by its content, and every run folder of a batch's `runs` too.
fn contents_are_servos(dir: &Path, kind: Kind, runs: bool) -> Option<String> {
    // The batch's laws, from its batch.json (read once, with the fields' check).
    let mut laws: Option<Vec<String>> = None;
    for (file, fields) in JSON_FIELDS {
        let Ok(text) = std::fs::read_to_string(dir.join(file)) else {
            continue;
        };
        let json: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
        if file == "batch.json" {
            laws = json.get("laws").and_then(|l| l.as_array()).map(|l| {
                l.iter()
                    .filter_map(|n| n.as_str().map(str::to_string))
                    .collect()
            });
        }
        if !fields.iter().all(|k| json.get(k).is_some()) {
            return Some(format!(
                "its {file} is not servo's: it lacks the fields {}",
                fields.join(", ")
            ));
        }
    }
    for (file, start) in TABLE_STARTS {
        let Ok(file_handle) = File::open(dir.join(file)) else {
            continue;
        };
        let mut first = String::new();
        let _ = io::BufRead::read_line(&mut io::BufReader::new(file_handle), &mut first);
        if !first.starts_with(start) {
            return Some(format!(
                "its {file} is not servo's: its header does not begin {start}"
            ));
        }
    }
    if kind == Kind::Batch && runs {
        // (A batch stopped before its batch.json, journal only, names no laws.)
        return runs_contents_are_servos(&dir.join("runs"), laws.as_deref());
    }
    None
}

/// Why a batch's `runs` folder holds something servo did not write, or `None`: under each
/// run-number folder only folders of the batch's laws (`laws_of_batch`; any law's name when
/// unknown) and their temporary folders (`.LAW.partial-PID`, `.LAW.old-PID`, left by a killed
/// run), each holding only what servo writes in a run folder, its summary servo's.
fn runs_contents_are_servos(runs: &Path, laws_of_batch: Option<&[String]>) -> Option<String> {
    let Ok(entries) = std::fs::read_dir(runs) else {
        return None; // no runs folder (a batch without per-run logs)
    };
    for run in entries.flatten() {
        let Ok(laws) = std::fs::read_dir(run.path()) else {
            return Some(format!(
                "runs/{} cannot be read",
                run.file_name().to_string_lossy()
            ));
        };
        for law in laws.flatten() {
            let name = law.file_name().to_string_lossy().into_owned();
            let at = format!("runs/{}/{name}", run.file_name().to_string_lossy());
            let real = std::fs::symlink_metadata(law.path()).is_ok_and(|m| m.is_dir());
            // A run's temporary folder: `.LAW.partial-PID[-k]` or `.LAW.old-PID[-k]`.
            let law_name = name
                .strip_prefix('.')
                .and_then(|n| n.split_once(".partial-").or_else(|| n.split_once(".old-")))
                .filter(|(_, pid)| pid.split('-').all(|p| p.parse::<u32>().is_ok()))
                .map_or(name.as_str(), |(law, _)| law);
            let known = match laws_of_batch {
                Some(laws) => laws.iter().any(|l| l == law_name),
                None => crate::scene::name_rule(law_name).is_none(),
            };
            if !real || !known {
                return Some(format!("it holds {at}, which servo does not write there"));
            }
            let Ok(files) = std::fs::read_dir(law.path()) else {
                return Some(format!("{at} cannot be read"));
            };
            for f in files.flatten() {
                let file = f.file_name().to_string_lossy().into_owned();
                if !servos_entry(&f.path(), &file, Kind::Run) {
                    return Some(format!(
                        "it holds {at}/{file}, which servo does not write there"
                    ));
                }
            }
            if let Some(why) = contents_are_servos(&law.path(), Kind::Run, false) {
                return Some(format!("{at}: {why}"));
            }
        }
    }
    None
}

/// A batch's `runs` folder holds only run-number folders (`000042`).
fn runs_folder_is_servos(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|entries| {
        entries.into_iter().all(|e| {
            e.is_ok_and(|e| {
                let name = e.file_name();
                let name = name.to_string_lossy();
                name.len() >= 6
                    && name.bytes().all(|b| b.is_ascii_digit())
                    && std::fs::symlink_metadata(e.path()).is_ok_and(|m| m.is_dir())
            })
        })
    })
}

/// Checks that `target` may be written: absent, or (with `force`) a real folder servo wrote,
/// every run of a batch included when it is to be replaced `whole` (not resumed).
fn check_replaceable(target: &Path, force: bool, kind: Kind, whole: bool) -> io::Result<bool> {
    let meta = match std::fs::symlink_metadata(target) {
        Ok(m) => m,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(false),
        Err(e) => {
            return Err(error(
                e.kind(),
                format!("cannot create {}: {e}", target.display()),
            ))
        }
    };
    if !force {
        return Err(error(
            io::ErrorKind::AlreadyExists,
            format!(
                "{} already exists: pass --force to replace it, or --out another folder",
                target.display()
            ),
        ));
    }
    let why = if meta.file_type().is_symlink() {
        Some("it is a symbolic link".to_string())
    } else if !meta.is_dir() {
        Some("it is not a folder".to_string())
    } else {
        not_written_by_servo(target, kind, whole)
    };
    match why {
        None => Ok(true),
        Some(why) => Err(error(
            io::ErrorKind::AlreadyExists,
            format!(
                "{} is not {} folder servo wrote ({why}): servo replaces or resumes only its \
                 own folders; remove it yourself or --out another folder",
                target.display(),
                match kind {
                    Kind::Run => "a run",
                    Kind::Batch => "a batch",
                    Kind::Estimate => "an estimate",
                }
            ),
        )),
    }
}

/// Removes from every run folder of a batch's `runs` folder the temporary files a killed servo
/// left there (`.summary.json.partial-PID` of a write cut short: a file servo writes in a run
/// folder, its process gone), so that a resumed batch ends with nothing half-written. Nothing
/// else is touched.
pub fn remove_stale_run_files(runs: &Path) {
    let Ok(entries) = std::fs::read_dir(runs) else {
        return;
    };
    for run in entries.flatten() {
        let Ok(laws) = std::fs::read_dir(run.path()) else {
            continue;
        };
        for law in laws.flatten() {
            let real = std::fs::symlink_metadata(law.path()).is_ok_and(|m| m.is_dir());
            let Ok(files) = std::fs::read_dir(law.path()) else {
                continue;
            };
            for f in files.flatten().filter(|_| real) {
                let name = f.file_name().to_string_lossy().into_owned();
                let Some((file, pid)) = name
                    .strip_prefix('.')
                    .and_then(|n| n.split_once(".partial-"))
                else {
                    continue;
                };
                let pid = pid.split('-').next().and_then(|p| p.parse::<u32>().ok());
                let dead = pid.is_some_and(|p| !Path::new("/proc").join(p.to_string()).exists());
                let regular = std::fs::symlink_metadata(f.path()).is_ok_and(|m| m.is_file());
                if dead && regular && RUN_FILES.contains(&file) {
                    let _ = std::fs::remove_file(f.path());
                }
            }
        }
    }
}

/// Removes the temporary folders `.NAME.partial-PID[-k]` and `.NAME.old-PID[-k]` that a killed
/// servo left beside `parent/NAME` (their process is gone: no `/proc/PID`). Only real folders
/// (never links) of that exact pattern, holding nothing but servo's own files (by name and
/// content, a batch's runs included), are removed.
fn remove_stale_siblings(parent: &Path, name: &OsString, kind: Kind) {
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    let prefix = format!(".{}.", name.to_string_lossy());
    for entry in entries.flatten() {
        let file = entry.file_name();
        let file = file.to_string_lossy();
        let Some(rest) = file.strip_prefix(&prefix) else {
            continue;
        };
        let Some(pid) = ["partial-", "old-"]
            .iter()
            .find_map(|tag| rest.strip_prefix(tag))
            .map(|p| p.split('-').next().unwrap_or(""))
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        let path = entry.path();
        let alive = Path::new("/proc").join(pid.to_string()).exists();
        let folder = std::fs::symlink_metadata(&path).is_ok_and(|m| m.is_dir());
        if !alive
            && folder
            && only_servo_files(&path, kind)
            && contents_are_servos(&path, kind, true).is_none()
        {
            let _ = std::fs::remove_dir_all(&path);
        }
    }
}

/// Whether the entry `name` at `path` is one servo writes in a folder of `kind`: one of its
/// files or figures (a real file), a temporary file of its own left by a killed write
/// (`.runs.csv.partial-PID`), or a batch's `runs` folder of run-number folders.
fn servos_entry(path: &Path, name: &str, kind: Kind) -> bool {
    let (files, figures): (&[&str], &[&str]) = match kind {
        Kind::Run => (&RUN_FILES, &RUN_FIGURES),
        Kind::Batch => (&BATCH_FILES, &BATCH_FIGURES),
        Kind::Estimate => (&ESTIMATE_FILES, &[]),
    };
    let Ok(meta) = std::fs::symlink_metadata(path) else {
        return false;
    };
    if kind == Kind::Batch && name == "runs" {
        return meta.is_dir() && runs_folder_is_servos(path);
    }
    if kind != Kind::Estimate && name == FIGURES_FOLDER {
        return meta.is_dir() && figures_folder_is_servos(path);
    }
    let figure = name
        .strip_suffix(".svg")
        .or_else(|| name.strip_suffix(".png"))
        .is_some_and(|stem| figures.contains(&stem));
    let temporary = name
        .strip_prefix('.')
        .and_then(|n| n.split_once(".partial-"))
        .is_some_and(|(file, _)| files.contains(&file));
    meta.is_file() && (files.contains(&name) || figure || temporary)
}

/// Whether the `figures` folder `dir` holds nothing but figures servo writes ([`is_figure`],
/// real files) and their temporary files.
fn figures_folder_is_servos(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|entries| {
        entries.flatten().all(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let file = name
                .strip_prefix('.')
                .and_then(|n| n.split_once(".partial-"))
                .map_or(name.as_str(), |(file, _)| file);
            let figure = file
                .strip_suffix(".svg")
                .or_else(|| file.strip_suffix(".png"))
                .is_some_and(is_figure);
            figure && std::fs::symlink_metadata(e.path()).is_ok_and(|m| m.is_file())
        })
    })
}

/// Whether `dir` holds nothing but entries servo writes in a folder of `kind` (a temporary
/// folder may be killed before its marker file is written).
fn only_servo_files(dir: &Path, kind: Kind) -> bool {
    std::fs::read_dir(dir).is_ok_and(|entries| {
        entries
            .flatten()
            .all(|e| servos_entry(&e.path(), &e.file_name().to_string_lossy(), kind))
    })
}

/// A fresh sibling `.NAME.TAG-PID` (then `-1`, `-2`, ...) of `parent/name` that did not exist,
/// made by `make` (which must fail when the path exists; its error is named with the path).
fn fresh_sibling<T>(
    parent: &Path,
    name: &OsString,
    tag: &str,
    mut make: impl FnMut(&Path) -> io::Result<T>,
) -> io::Result<(PathBuf, T)> {
    let stem = format!(".{}.{tag}-{}", name.to_string_lossy(), std::process::id());
    for k in 0..100 {
        let path = if k == 0 {
            parent.join(&stem)
        } else {
            parent.join(format!("{stem}-{k}"))
        };
        match make(&path) {
            Ok(t) => return Ok((path, t)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
            Err(e) => {
                return Err(error(
                    e.kind(),
                    format!("cannot create {}: {e}", path.display()),
                ))
            }
        }
    }
    Err(error(
        io::ErrorKind::AlreadyExists,
        format!(
            "cannot create a temporary {} in {}: 100 names taken",
            tag,
            parent.display()
        ),
    ))
}

/// Creates `path` for writing; fails when anything (a link included) is there already.
pub fn create_new(path: &Path) -> io::Result<File> {
    OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(path)
        .map_err(|e| error(e.kind(), format!("cannot create {}: {e}", path.display())))
}

/// Replaces the file `path` with `bytes`: written to a fresh temporary sibling, then renamed
/// over `path` (a link at `path` is replaced, never followed). A failed write leaves `path` as
/// it was and removes the temporary file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// [`write_atomic`] of what `write` writes, streamed through a buffer (for a file too large to
/// hold): its result once the file is in place.
pub fn write_atomic_with<T>(
    path: &Path,
    write: impl FnOnce(&mut io::BufWriter<&mut File>) -> io::Result<T>,
) -> io::Result<T> {
    let (parent, name) = split(path)?;
    let (tmp, mut file) = fresh_sibling(&parent, &name, "partial", |p| {
        OpenOptions::new().write(true).create_new(true).open(p)
    })?;
    let written = (|| {
        let mut w = io::BufWriter::with_capacity(1 << 16, &mut file);
        let out = write(&mut w)?;
        w.flush()?;
        drop(w);
        file.sync_data()?;
        std::fs::rename(&tmp, path)?;
        Ok(out)
    })();
    written.map_err(|e: io::Error| {
        let _ = std::fs::remove_file(&tmp);
        error(e.kind(), format!("cannot write {}: {e}", path.display()))
    })
}

/// Creates the folders of `rel` below `base` (a folder servo writes into), refusing a link or a
/// file anywhere on the way: per-run files are written only inside real folders.
pub fn create_dirs_within(base: &Path, rel: &Path) -> io::Result<PathBuf> {
    let mut dir = base.to_path_buf();
    for c in rel.components() {
        let Component::Normal(c) = c else {
            return Err(error(
                io::ErrorKind::InvalidInput,
                format!("{} is not a plain relative path", rel.display()),
            ));
        };
        dir.push(c);
        match std::fs::create_dir(&dir) {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {
                let real = std::fs::symlink_metadata(&dir).is_ok_and(|m| m.is_dir());
                if !real {
                    return Err(error(
                        io::ErrorKind::AlreadyExists,
                        format!(
                            "{} is not a folder servo made (a link or a file): remove it",
                            dir.display()
                        ),
                    ));
                }
            }
            Err(e) => {
                return Err(error(
                    e.kind(),
                    format!("cannot create {}: {e}", dir.display()),
                ))
            }
        }
    }
    Ok(dir)
}

/// An output folder in the making.
#[derive(Debug)]
pub struct OutputDir {
    /// Where the files go: the temporary sibling, or the folder itself when resumed in place.
    work: PathBuf,
    target: PathBuf,
    kind: Kind,
    /// The target exists and is replaced on commit.
    replace: bool,
    /// Written in place (a resumed batch): nothing to rename, nothing to remove.
    in_place: bool,
    committed: bool,
}

impl OutputDir {
    /// Prepares `target`: fails when it exists, unless `force` is given and it is a folder
    /// servo wrote of `kind`; then creates a fresh temporary sibling to write into.
    pub fn create(target: &Path, force: bool, kind: Kind) -> io::Result<Self> {
        let (parent, name) = split(target)?;
        let target = normalized(target)?;
        let replace = check_replaceable(&target, force, kind, true)?;
        std::fs::create_dir_all(&parent)
            .map_err(|e| error(e.kind(), format!("cannot create {}: {e}", parent.display())))?;
        remove_stale_siblings(&parent, &name, kind);
        let (work, ()) = fresh_sibling(&parent, &name, "partial", |p| std::fs::create_dir(p))?;
        Ok(Self {
            work,
            target,
            kind,
            replace,
            in_place: false,
            committed: false,
        })
    }

    /// An existing folder servo wrote of `kind`, written into where it is (a batch resumed).
    pub fn in_place(target: &Path, kind: Kind) -> io::Result<Self> {
        let target = normalized(target)?;
        check_replaceable(&target, true, kind, false)?;
        Ok(Self {
            work: target.clone(),
            target,
            kind,
            replace: false,
            in_place: true,
            committed: false,
        })
    }

    /// The folder being written (temporary until [`commit`](Self::commit)).
    pub fn path(&self) -> &Path {
        &self.work
    }

    /// Path of a file inside the folder being written.
    pub fn file(&self, name: &str) -> PathBuf {
        self.work.join(name)
    }

    /// The final folder.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Moves the complete folder into place. An old folder is checked again, moved aside,
    /// replaced, then removed; when that removal fails the new folder is in place and the
    /// error names where the old one was left.
    pub fn commit(mut self) -> io::Result<PathBuf> {
        if self.in_place {
            self.committed = true;
            return Ok(self.target.clone());
        }
        let (parent, name) = split(&self.target)?;
        let old = if self.replace && check_replaceable(&self.target, true, self.kind, true)? {
            let (old, ()) = fresh_sibling(&parent, &name, "old", |p| {
                // Claim the name, then move the old folder onto it (rename replaces an empty
                // folder).
                std::fs::create_dir(p)?;
                std::fs::rename(&self.target, p).inspect_err(|_| {
                    let _ = std::fs::remove_dir(p);
                })
            })?;
            Some(old)
        } else {
            None
        };
        std::fs::rename(&self.work, &self.target).map_err(|e| match e.kind() {
            // Another servo took the name since `create` found it free (two started at once):
            // the folder is theirs, what this one wrote is dropped.
            io::ErrorKind::DirectoryNotEmpty | io::ErrorKind::AlreadyExists => error(
                io::ErrorKind::AlreadyExists,
                format!(
                    "{} appeared while this servo was preparing it: another servo writes there; \
                     --out another folder",
                    self.target.display()
                ),
            ),
            _ => error(
                e.kind(),
                format!(
                    "cannot move {} to {}: {e}",
                    self.work.display(),
                    self.target.display()
                ),
            ),
        })?;
        self.committed = true;
        if let Some(old) = old {
            std::fs::remove_dir_all(&old).map_err(|e| {
                error(
                    e.kind(),
                    format!(
                        "{} is complete, but the folder it replaced could not be removed and is \
                         left in {}: {e}",
                        self.target.display(),
                        old.display()
                    ),
                )
            })?;
        }
        Ok(self.target.clone())
    }
}

impl Drop for OutputDir {
    /// An output folder that was never committed is removed: nothing half-written is left.
    fn drop(&mut self) {
        if !self.committed && !self.in_place {
            let _ = std::fs::remove_dir_all(&self.work);
        }
    }
}
