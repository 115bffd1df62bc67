//! `servo.run`: one run of a built-in or a Python law, its folder the CLI's; the work runs
//! detached from the interpreter, which keeps answering Ctrl-C.

use crate::law::{law_of, Law, PythonLaw};
use crate::scene::Scene;
use pyo3::exceptions::{PyKeyboardInterrupt, PyOSError, PyValueError};
use pyo3::prelude::*;
use servo::experiment::{self, RunOptions};
use servo::geometry::Twist;
use servo::log::{Compression, LogOptions};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, RecvTimeoutError};
use std::sync::Arc;

pub(crate) fn json_to_py<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (text,))
}

pub(crate) fn log_options(
    mcap_compression: &str,
    image_every: u32,
    log_every: u32,
) -> PyResult<LogOptions> {
    let compression = match mcap_compression {
        "none" => Compression::None,
        "lz4" => Compression::Lz4,
        "zstd" => Compression::Zstd,
        other => {
            return Err(PyValueError::new_err(format!(
                "mcap_compression must be none, lz4 or zstd, not {other:?}"
            )))
        }
    };
    if log_every == 0 {
        return Err(PyValueError::new_err("log_every must be at least 1"));
    }
    Ok(LogOptions {
        compression,
        image_every,
        log_every,
    })
}

/// Runs `work` in a thread of its own without the interpreter lock, looking for Ctrl-C every
/// 10 ms meanwhile (then `interrupt` is set, for `work` to end early); returns as soon as
/// `work` does.
pub(crate) fn detached<T: Send>(
    py: Python<'_>,
    interrupt: &AtomicBool,
    work: impl FnOnce(&AtomicBool) -> std::io::Result<T> + Send,
) -> std::io::Result<T> {
    std::thread::scope(|threads| {
        let (done_tx, mut done) = sync_channel::<()>(1);
        let job = threads.spawn(move || {
            let out = work(interrupt);
            let _ = done_tx.send(());
            out
        });
        loop {
            let (rx, waited) = py.detach(move || {
                let waited = done.recv_timeout(std::time::Duration::from_millis(10));
                (done, waited)
            });
            done = rx;
            if !matches!(waited, Err(RecvTimeoutError::Timeout)) {
                break;
            }
            if py.check_signals().is_err() {
                interrupt.store(true, Ordering::Relaxed);
            }
        }
        job.join()
            .unwrap_or_else(|_| Err(std::io::Error::other("the run panicked")))
    })
}

/// Runs `scene` with `law` (a built-in law's name or a Python callable) and writes the run
/// folder (`out`, default `runs/<scene>/<law>`); returns its summary (`summary.json`) as a
/// dict. A Python law's exception ends the run `error` with the traceback as its reason; a
/// non-finite twist, or one that is not 6 numbers, `diverged`; Ctrl-C ends it `interrupted`,
/// its folder complete, and raises `KeyboardInterrupt`.
#[pyfunction]
#[pyo3(signature = (scene, law, out=None, force=false, name=None, oracle=None,
                    mcap_compression="none", image_every=10, log_every=1))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn run<'py>(
    py: Python<'py>,
    scene: &Scene,
    law: &Bound<'py, PyAny>,
    out: Option<PathBuf>,
    force: bool,
    name: Option<String>,
    oracle: Option<bool>,
    mcap_compression: &str,
    image_every: u32,
    log_every: u32,
) -> PyResult<Bound<'py, PyAny>> {
    let opts = RunOptions {
        out,
        force,
        progress: false,
        logs: log_options(mcap_compression, image_every, log_every)?,
    };
    let scene = &scene.inner;
    let interrupt = Arc::new(AtomicBool::new(false));
    let report = match law_of(law, name, oracle)? {
        Law::BuiltIn(kind) => detached(py, &interrupt, |flag| {
            experiment::run(scene, kind, &opts, Some(flag))
        }),
        Law::Python { law, name, oracle } => {
            let mut controller = PythonLaw {
                law,
                oracle,
                dt: scene.control().dt,
                image_period: scene.setup().image_period_s,
                executed: Twist::zeros(),
                plane_of: scene.features().iter().map(|f| f.plane as i64).collect(),
                interrupt: interrupt.clone(),
            };
            experiment::run_controller(scene, &name, &mut controller, &opts, Some(&interrupt))
        }
    }
    .map_err(|e| PyOSError::new_err(e.to_string()))?;
    if interrupt.load(Ordering::Relaxed) {
        // The run folder is complete (status `interrupted`); the script stops as Ctrl-C asks.
        return Err(PyKeyboardInterrupt::new_err(format!(
            "the run was interrupted; its logs are in {}",
            report.dir.display()
        )));
    }
    json_to_py(py, &report.summary.to_json())
}
