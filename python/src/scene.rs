//! `servo.Scene`: a validated scene, loaded from its file or changed into another.

use crate::observation::matrix3;
use crate::SceneError;
use numpy::PyArray2;
use pyo3::prelude::*;
use servo::scene::Scene as RustScene;
use std::path::PathBuf;

/// A validated scene (`Scene.load(path)`).
#[pyclass(module = "servo", name = "Scene", frozen)]
pub(crate) struct Scene {
    pub(crate) inner: RustScene,
}

#[pymethods]
impl Scene {
    /// Reads and validates a scene file; raises `servo.SceneError` with the located message.
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Self> {
        RustScene::load(&path)
            .map(|inner| Scene { inner })
            .map_err(|e| SceneError::new_err(e.to_string()))
    }

    /// The scene with `changes` (TOML, e.g. `"[noise]\npixel_sigma = 0.0"`) written over its
    /// file and validated again; raises `servo.SceneError` for a value the file would refuse.
    fn changed(&self, changes: &str) -> PyResult<Self> {
        self.inner
            .with(changes)
            .map(|inner| Scene { inner })
            .map_err(|e| SceneError::new_err(e.to_string()))
    }

    /// The scene's name (run folders are `runs/<name>/<law>`).
    #[getter]
    fn name(&self) -> &str {
        self.inner.name()
    }

    /// The law of its `[control] law`.
    #[getter]
    fn law(&self) -> &'static str {
        self.inner.control().law.name()
    }

    /// The planes' names, in file order.
    #[getter]
    fn planes(&self) -> Vec<String> {
        self.inner.planes().iter().map(|p| p.name.clone()).collect()
    }

    /// The number of features.
    #[getter]
    fn features(&self) -> usize {
        self.inner.features().len()
    }

    /// The control period, seconds.
    #[getter]
    fn dt(&self) -> f64 {
        self.inner.control().dt
    }

    /// The 3D law's translation and rotation gains `(gain_v, gain)`, 1/s (`[control]`).
    #[getter]
    fn gains(&self) -> (f64, f64) {
        (self.inner.control().gain_v, self.inner.control().gain)
    }

    /// `[control] desired_depth`: the distance of the fused plane in the goal view, metres (the
    /// translation's scale, `d*` of eq. 7).
    #[getter]
    fn desired_depth(&self) -> f64 {
        self.inner.control().desired_depth
    }

    /// The calibration matrix `K` the laws believe in (3 x 3, pixels; `[calibration]`, else
    /// `[camera]`'s).
    #[getter]
    fn k<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        matrix3(py, &self.inner.believed_camera().k())
    }

    fn __repr__(&self) -> String {
        format!(
            "Scene({:?}: {} planes, {} features, law {})",
            self.inner.name(),
            self.inner.planes().len(),
            self.inner.features().len(),
            self.inner.control().law.name()
        )
    }
}
