//! A law written in Python: a callable called once a step, behind the library's `Controller`.

use crate::observation::{PyObservation, Snapshot};
use pyo3::exceptions::{PyKeyboardInterrupt, PyValueError};
use pyo3::prelude::*;
use servo::control::{ControlError, Controller, Diagnostics, LawKind, Observation, TwistSource};
use servo::geometry::Twist;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// A law written in Python: `law(observation) -> twist`, the twist `[vx, vy, vz, wx, wy, wz]`
/// in the current camera frame (m/s, rad/s).
pub(crate) struct PythonLaw {
    pub(crate) law: Py<PyAny>,
    pub(crate) oracle: bool,
    pub(crate) dt: f64,
    /// The time between two images, seconds.
    pub(crate) image_period: f64,
    /// The twist the arm executed over the last control period.
    pub(crate) executed: Twist,
    pub(crate) plane_of: Vec<i64>,
    /// Set when the law is interrupted (Ctrl-C in Python): the loop ends `interrupted` at the
    /// next step.
    pub(crate) interrupt: Arc<AtomicBool>,
}

/// The text of a Python exception with its traceback, as Python prints it.
pub(crate) fn traceback_text(py: Python<'_>, e: &PyErr) -> String {
    let formatted = py.import("traceback").and_then(|tb| {
        tb.call_method1(
            "format_exception",
            (e.get_type(py), e.value(py), e.traceback(py)),
        )
    });
    match formatted.and_then(|lines| {
        let lines: Vec<String> = lines.extract()?;
        Ok(lines.concat())
    }) {
        Ok(text) => text.trim_end().to_string(),
        Err(_) => e.to_string(),
    }
}

/// A Python law's return as a twist, or why it is none.
pub(crate) fn twist_of(out: &Bound<'_, PyAny>) -> Result<Twist, ControlError> {
    let values: Vec<f64> = out.extract().map_err(|_| {
        let repr = out
            .repr()
            .map_or_else(|_| "?".to_string(), |r| r.to_string());
        ControlError::NotATwist(format!("{repr} is not a sequence of 6 numbers"))
    })?;
    let values: [f64; 6] = values.try_into().map_err(|v: Vec<f64>| {
        ControlError::NotATwist(format!(
            "{} numbers, not 6 (vx, vy, vz, wx, wy, wz)",
            v.len()
        ))
    })?;
    Ok(Twist::from_array(values))
}

impl Controller for PythonLaw {
    fn compute(
        &mut self,
        obs: &Observation,
        diag: &mut Diagnostics,
    ) -> Result<Twist, ControlError> {
        diag.source = if self.oracle {
            TwistSource::Truth
        } else {
            TwistSource::User
        };
        Python::attach(|py| {
            let snapshot = Snapshot::of(obs, self.executed, self.image_period);
            let o = Py::new(
                py,
                PyObservation::from_snapshot(py, snapshot, self.dt, &self.plane_of),
            )
            .map_err(|e| ControlError::Failed(traceback_text(py, &e)))?;
            let out = match self.law.call1(py, (o,)) {
                Ok(out) => out,
                Err(e) if e.is_instance_of::<PyKeyboardInterrupt>(py) => {
                    // The loop sees the interrupt at the next step; this one applies nothing.
                    self.interrupt.store(true, Ordering::Relaxed);
                    return Ok(Twist::zeros());
                }
                Err(e) => return Err(ControlError::Failed(traceback_text(py, &e))),
            };
            twist_of(out.bind(py))
        })
    }

    fn applied(&mut self, twist: &Twist) {
        self.executed = *twist;
    }

    fn is_oracle(&self) -> bool {
        self.oracle
    }
}

/// The law a caller gave: a built-in law's name, or a Python callable with its name and
/// whether it reads the truth.
pub(crate) enum Law {
    BuiltIn(LawKind),
    Python {
        law: Py<PyAny>,
        name: String,
        oracle: bool,
    },
}

/// A Python law's name: not a built-in law's (their folders and rows would mix), and one
/// a run folder can be named by.
pub(crate) fn check_law_name(name: &str) -> PyResult<()> {
    if LawKind::ALL.iter().any(|k| k.name() == name) {
        return Err(PyValueError::new_err(format!(
            "a Python law cannot be named {name:?}, a built-in law's name: pass name=..."
        )));
    }
    match servo::scene::name_rule(name) {
        Some(why) => Err(PyValueError::new_err(format!("a law's name: {why}"))),
        None => Ok(()),
    }
}

pub(crate) fn law_of(
    law: &Bound<'_, PyAny>,
    name: Option<String>,
    oracle: Option<bool>,
) -> PyResult<Law> {
    if let Ok(text) = law.extract::<String>() {
        return text
            .parse::<LawKind>()
            .map(Law::BuiltIn)
            .map_err(|e| PyValueError::new_err(e.to_string()));
    }
    if !law.is_callable() {
        return Err(PyValueError::new_err(
            "law must be a built-in law's name or a callable law(observation) -> twist",
        ));
    }
    let oracle = match oracle {
        Some(o) => o,
        None => law
            .getattr("oracle")
            .ok()
            .and_then(|o| o.extract::<bool>().ok())
            .unwrap_or(false),
    };
    let name = match name {
        Some(n) => n,
        None => law
            .getattr("__name__")
            .ok()
            .and_then(|n| n.extract::<String>().ok())
            .filter(|n| !n.is_empty() && n != "<lambda>")
            .unwrap_or_else(|| "python".to_string()),
    };
    check_law_name(&name)?;
    Ok(Law::Python {
        law: law.clone().unbind(),
        name,
        oracle,
    })
}
