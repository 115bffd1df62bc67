//! `servo.Vision`: the vision pipeline of a scene on an observation, for a Python law to
//! build on.

use crate::observation::{matrix3, vector3, PyObservation};
use crate::scene::Scene;
use numpy::PyReadonlyArray1;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use servo::vision::{EstimatorKind, Pipeline, WeightRow};

/// The paper's vision pipeline of a scene (its `[weights]` and `[vision]`), for a Python law
/// to build on: `update(observation)` runs one step and returns the per-plane homographies
/// and weights, `H_res`, the motion estimate and the decomposition candidates.
#[pyclass(module = "servo", name = "Vision")]
pub(crate) struct Vision {
    pipeline: Pipeline,
    planes: Vec<String>,
    dt: f64,
}

#[pymethods]
impl Vision {
    /// The pipeline of `scene`; `estimator`: "joint" (all planes jointly, the default of
    /// `[vision]`), "fused" (the paper's decomposition of `H_res` alone) or "single-plane" (one
    /// plane's homography at a time, switched when it degenerates), else the scene's.
    #[new]
    #[pyo3(signature = (scene, estimator=None))]
    fn new(scene: &Scene, estimator: Option<&str>) -> PyResult<Self> {
        let s = &scene.inner;
        let mut params = s.vision();
        if let Some(name) = estimator {
            params.estimator = name
                .parse::<EstimatorKind>()
                .map_err(|e| PyValueError::new_err(e.to_string()))?;
        }
        if params.estimator == EstimatorKind::Filtered {
            return Err(PyValueError::new_err(
                "the filtered estimator predicts from the twists the loop applies: run it in \
                 servo.Simulation or servo.run; Vision takes joint, fused or single-plane",
            ));
        }
        Ok(Vision {
            pipeline: Pipeline::new(
                params,
                *s.believed_camera(),
                s.plane_labels(),
                s.taught().goal_normals,
            ),
            planes: s.planes().iter().map(|p| p.name.clone()).collect(),
            dt: s.control().dt,
        })
    }

    /// One step of the pipeline on `observation`: a dict with `planes` (per plane: `name`,
    /// `H` (3 x 3, current -> goal, normalised) or None, `lambda`, `w_reproj`, `w_det`,
    /// `w_area`, `reproj_err`, `det`, `area_rate`, `points`, `selected`), and `estimate`
    /// (`H_res`, `R`, `t_over_d`, `n`, `rule`, `det`; or `error`, the reason there is none).
    fn update<'py>(
        &mut self,
        py: Python<'py>,
        observation: &PyObservation,
    ) -> PyResult<Bound<'py, PyDict>> {
        let step = self
            .pipeline
            .update(&observation.measurement, &observation.goal_px, self.dt);
        let observed = step.planes();
        let out = PyDict::new(py);
        let planes = PyList::empty(py);
        for (i, row) in observed.rows().enumerate() {
            let p = PyDict::new(py);
            p.set_item("name", &self.planes[i])?;
            match observed.homography(i) {
                Some(h) => p.set_item("H", matrix3(py, h.matrix()))?,
                None => p.set_item("H", py.None())?,
            }
            // The columns of `weights.csv`, by the one list of them.
            let [_, numbers @ .., points, selected] = WeightRow::COLUMNS;
            for (column, value) in numbers.iter().zip(row.numbers()) {
                p.set_item(*column, value)?;
            }
            p.set_item(points, row.points)?;
            p.set_item(selected, row.selected)?;
            planes.append(p)?;
        }
        out.set_item("planes", planes)?;
        let e = PyDict::new(py);
        let plane = step.plane_in_use().map(|i| self.planes[i].as_str());
        match step.estimate() {
            Ok(est) => {
                e.set_item("plane", plane)?;
                e.set_item("H_res", matrix3(py, &est.h))?;
                e.set_item("R", matrix3(py, &est.motion.r))?;
                e.set_item("t_over_d", vector3(py, &est.motion.t_over_d))?;
                e.set_item("n", vector3(py, &est.motion.n))?;
                e.set_item("rule", est.rule.name())?;
                e.set_item("det", est.det)?;
                let candidates = PyList::empty(py);
                for m in servo::vision::decompose(&est.h).iter() {
                    let c = PyDict::new(py);
                    c.set_item("R", matrix3(py, &m.r))?;
                    c.set_item("t_over_d", vector3(py, &m.t_over_d))?;
                    c.set_item("n", vector3(py, &m.n))?;
                    candidates.append(c)?;
                }
                e.set_item("candidates", candidates)?;
            }
            Err(why) => e.set_item("error", why.to_string())?,
        }
        out.set_item("estimate", e)?;
        Ok(out)
    }

    /// Tells the pipeline the angular velocity applied after the step (camera frame, rad/s),
    /// as the loop does for the built-in laws: it carries its rotation hypotheses with it.
    fn applied(&mut self, w: PyReadonlyArray1<f64>) -> PyResult<()> {
        let w = w.as_slice()?;
        if w.len() != 3 {
            return Err(PyValueError::new_err("w must hold 3 numbers"));
        }
        self.pipeline
            .applied(&nalgebra::Vector3::new(w[0], w[1], w[2]), self.dt);
        Ok(())
    }
}
