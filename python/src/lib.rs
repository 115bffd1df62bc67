//! Python bindings of servo (`import servo`): scenes, the closed loop with a law written in
//! Python, the vision pipeline on an observation, and the same run folders as the CLI.
//!
//! The Rust library is the one implementation: a Python law is a
//! [`Controller`](servo::control::Controller) that calls
//! the Python callable once a step, so the scene, the noise, the stop rules and the logs are
//! the built-in laws'.

mod batch;
mod law;
mod observation;
mod run;
mod scene;
mod simulation;
mod vision;

use numpy::{PyArray1, PyReadonlyArray2};
use observation::{vector3, PyObservation};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use scene::Scene;
use servo::control::LawKind;
use simulation::Simulation;
use vision::Vision;

create_exception!(
    servo,
    SceneError,
    PyValueError,
    "A scene file that cannot be loaded: the file, line, column and field, what is wrong and \
     what to do."
);

/// `theta u` of a rotation matrix (3 x 3), the library's own (the 3D law's rotation error).
#[pyfunction]
fn theta_u<'py>(py: Python<'py>, r: PyReadonlyArray2<f64>) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let a = r.as_array();
    if a.shape() != [3, 3] {
        return Err(PyValueError::new_err("R must be 3 x 3"));
    }
    let m = nalgebra::Matrix3::from_fn(|i, j| a[[i, j]]);
    Ok(vector3(py, &servo::geometry::theta_u(&m)))
}

/// The built-in laws' names.
#[pyfunction]
fn laws() -> Vec<&'static str> {
    LawKind::ALL.iter().map(|k| k.name()).collect()
}

#[pymodule]
fn _servo(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Scene>()?;
    m.add_class::<PyObservation>()?;
    m.add_class::<Vision>()?;
    m.add_class::<Simulation>()?;
    m.add_function(wrap_pyfunction!(run::run, m)?)?;
    m.add_function(wrap_pyfunction!(batch::batch, m)?)?;
    m.add_function(wrap_pyfunction!(theta_u, m)?)?;
    m.add_function(wrap_pyfunction!(laws, m)?)?;
    m.add("SceneError", m.py().get_type::<SceneError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
