//! `servo.batch`: many random starts for built-in and Python laws in one batch folder.

use crate::law::{law_of, traceback_text, Law, PythonLaw};
use crate::run::{detached, log_options};
use crate::scene::Scene;
use crate::simulation::Failing;
use pyo3::exceptions::{PyKeyboardInterrupt, PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyType};
use servo::batch::{self as batches, BatchLaw, BatchOptions};
use servo::control::{ControlError, Controller};
use servo::geometry::Twist;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// A batch's law from Python: a built-in law's name, a callable (shared by every run), a
/// class (a fresh instance each run, for a law with state), or `(name, law)`.
pub(crate) fn batch_law(
    item: &Bound<'_, PyAny>,
    interrupt: &Arc<AtomicBool>,
) -> PyResult<BatchLaw> {
    let (name, law) = match item.extract::<(String, Bound<'_, PyAny>)>() {
        Ok((name, law)) => (Some(name), law),
        Err(_) => (None, item.clone()),
    };
    let (law, name, oracle) = match law_of(&law, name, None)? {
        Law::BuiltIn(kind) => return Ok(BatchLaw::BuiltIn(kind)),
        Law::Python { law, name, oracle } => (law, name, oracle),
    };
    let is_class = law.bind(item.py()).is_instance_of::<PyType>();
    let interrupt = interrupt.clone();
    let make = move |setup: &servo::control::Setup| -> Box<dyn Controller> {
        Python::attach(|py| {
            let made = if is_class {
                law.call0(py)
            } else {
                Ok(law.clone_ref(py))
            };
            match made {
                Ok(law) => Box::new(PythonLaw {
                    law,
                    oracle,
                    dt: setup.control.dt,
                    image_period: setup.image_period_s,
                    executed: Twist::zeros(),
                    plane_of: servo::model::PlaneLabel::feature_planes(setup.planes)
                        .into_iter()
                        .map(|p| p as i64)
                        .collect(),
                    interrupt: interrupt.clone(),
                }) as Box<dyn Controller>,
                Err(e) => Box::new(Failing(ControlError::Failed(traceback_text(py, &e)))),
            }
        })
    };
    Ok(BatchLaw::External {
        name,
        make: Arc::new(make),
    })
}

/// `runs` random starts of `scene` (its `[batch]` table, seeded by `seed`) for each of `laws`
/// (built-in names, Python callables, classes or `(name, law)`), the CLI's batch: `runs.csv`,
/// `aggregate.csv`, `aggregate.md`, `batch.json` in `out` (default `runs/<scene>/batch`);
/// returns the aggregate, one dict a law. A built-in law's rows are the CLI's; Python laws run
/// one step at a time whatever `jobs` (they take the interpreter lock). `logs`: "none",
/// "summary" or "full".
#[pyfunction]
#[pyo3(signature = (scene, runs, seed, laws, out=None, jobs=1, logs="none", force=false,
                    mcap_compression="none", image_every=10, log_every=1))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn batch<'py>(
    py: Python<'py>,
    scene: &Scene,
    runs: u64,
    seed: u64,
    laws: Vec<Bound<'py, PyAny>>,
    out: Option<PathBuf>,
    jobs: usize,
    logs: &str,
    force: bool,
    mcap_compression: &str,
    image_every: u32,
    log_every: u32,
) -> PyResult<Bound<'py, PyList>> {
    if runs == 0 || jobs == 0 || laws.is_empty() {
        return Err(PyValueError::new_err(
            "a batch needs at least one run, one job and one law",
        ));
    }
    let interrupt = Arc::new(AtomicBool::new(false));
    let laws = laws
        .iter()
        .map(|l| batch_law(l, &interrupt))
        .collect::<PyResult<Vec<_>>>()?;
    let mut names: Vec<&str> = laws.iter().map(BatchLaw::name).collect();
    names.sort_unstable();
    if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
        return Err(PyValueError::new_err(format!(
            "the law {:?} is named twice: give each law a name of its own",
            w[0]
        )));
    }
    let logs = match logs {
        "none" => batches::Logs::None,
        "summary" => batches::Logs::Summary,
        "full" => batches::Logs::Full,
        other => {
            return Err(PyValueError::new_err(format!(
                "logs must be none, summary or full, not {other:?}"
            )))
        }
    };
    let s = &scene.inner;
    let opts = BatchOptions {
        runs,
        seed,
        laws,
        shard: (1, 1),
        jobs,
        out: out.unwrap_or_else(|| batches::default_out(s)),
        logs,
        log_options: log_options(mcap_compression, image_every, log_every)?,
        force,
        resume: false,
        progress: false,
    };
    let outcome = detached(py, &interrupt, |flag| {
        batches::run_batch(s, &opts, Some(flag)).map_err(|e| match e {
            batches::BatchError::Io(e) => e,
            refused => std::io::Error::other(refused.to_string()),
        })
    })
    .map_err(|e| PyOSError::new_err(e.to_string()))?;
    if interrupt.load(Ordering::Relaxed) {
        return Err(PyKeyboardInterrupt::new_err(format!(
            "the batch was interrupted; its finished runs are in {}",
            opts.out.display()
        )));
    }
    let table = PyList::empty(py);
    for row in &outcome.aggregates {
        let d = PyDict::new(py);
        d.set_item("law", &row.law)?;
        for column in &batches::aggregate_header()[1..] {
            d.set_item(*column, row.get(column))?;
        }
        table.append(d)?;
    }
    Ok(table)
}
