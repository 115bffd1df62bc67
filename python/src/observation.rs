//! `servo.Observation`: what a law observes at a step, as numpy arrays, and the owned
//! snapshot it is made from.

use numpy::{PyArray1, PyArray2};
use pyo3::prelude::*;
use servo::control::Observation;
use servo::geometry::{Pixel, Pose, Twist};
use servo::model::BelievedCamera;
use servo::world::Measurement;

/// What a law receives at a step. Pixels are `(N, 2)` arrays (NaN where not measured) with a
/// visibility mask; `plane_of[f]` is feature `f`'s plane; `K` the intrinsics; the truth
/// (`world_from_camera`, `world_from_goal`, `goal_from_current`, 4 x 4) only for an oracle law.
#[pyclass(module = "servo", name = "Observation", frozen)]
pub(crate) struct PyObservation {
    /// The step number, from 0.
    #[pyo3(get)]
    step: u32,
    /// The control period, seconds.
    #[pyo3(get)]
    dt: f64,
    /// The time between two images, seconds (`dt` times `[robot] camera_every`): the time
    /// until the law is called again.
    #[pyo3(get)]
    image_period: f64,
    /// The twist the arm executed over the last control period `[vx, vy, vz, wx, wy, wz]`
    /// (zeros at the first step): the law's command but for `[robot]`'s latency, lag and limits.
    #[pyo3(get)]
    executed: Py<PyArray1<f64>>,
    /// Measured pixels `(u, v)`, `(N, 2)`, NaN where not measured.
    #[pyo3(get)]
    measured: Py<PyArray2<f64>>,
    /// Whether each feature is measured at this step, `(N,)`.
    #[pyo3(get)]
    visible: Py<PyArray1<bool>>,
    /// The goal image's pixels, `(N, 2)`, NaN where the goal view misses the feature.
    #[pyo3(get)]
    goal: Py<PyArray2<f64>>,
    /// Whether each feature is in the goal image, `(N,)`.
    #[pyo3(get)]
    goal_visible: Py<PyArray1<bool>>,
    /// Each feature's plane index, `(N,)`.
    #[pyo3(get)]
    plane_of: Py<PyArray1<i64>>,
    /// The calibration matrix the law believes in (`[calibration]`, else `[camera]`'s), 3 x 3.
    #[pyo3(get, name = "K")]
    k: Py<PyArray2<f64>>,
    /// The camera pose in the world frame (oracle laws only; otherwise None).
    #[pyo3(get)]
    world_from_camera: Option<Py<PyArray2<f64>>>,
    /// The goal camera pose in the world frame (oracle laws only).
    #[pyo3(get)]
    world_from_goal: Option<Py<PyArray2<f64>>>,
    /// The current camera in the goal frame, `(R, t) = C*TC` (oracle laws only).
    #[pyo3(get)]
    goal_from_current: Option<Py<PyArray2<f64>>>,
    /// The sensor's measurement and the goal image, for `servo.Vision.update`.
    pub(crate) measurement: Measurement,
    pub(crate) goal_px: Vec<Option<Pixel>>,
}

pub(crate) fn matrix3<'py>(
    py: Python<'py>,
    m: &nalgebra::Matrix3<f64>,
) -> Bound<'py, PyArray2<f64>> {
    let rows: Vec<Vec<f64>> = (0..3)
        .map(|r| (0..3).map(|c| m[(r, c)]).collect())
        .collect();
    PyArray2::from_vec2(py, &rows).expect("3 rows of 3")
}

pub(crate) fn vector3<'py>(
    py: Python<'py>,
    v: &nalgebra::Vector3<f64>,
) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, v.as_slice())
}

pub(crate) fn pose4<'py>(py: Python<'py>, p: &Pose) -> Bound<'py, PyArray2<f64>> {
    let m = p.to_homogeneous();
    let rows: Vec<Vec<f64>> = (0..4)
        .map(|r| (0..4).map(|c| m[(r, c)]).collect())
        .collect();
    PyArray2::from_vec2(py, &rows).expect("4 rows of 4")
}

pub(crate) fn pixels<'py>(py: Python<'py>, px: &[Option<Pixel>]) -> Bound<'py, PyArray2<f64>> {
    let rows: Vec<Vec<f64>> = px
        .iter()
        .map(|p| p.map_or(vec![f64::NAN, f64::NAN], |p| vec![p.x, p.y]))
        .collect();
    if rows.is_empty() {
        return PyArray2::zeros(py, [0, 2], false);
    }
    PyArray2::from_vec2(py, &rows).expect("rows of 2")
}

pub(crate) fn mask<'py>(py: Python<'py>, px: &[Option<Pixel>]) -> Bound<'py, PyArray1<bool>> {
    let m: Vec<bool> = px.iter().map(Option::is_some).collect();
    PyArray1::from_vec(py, m)
}

/// What a law observes at a step, owned (sent from the loop's thread to Python's by
/// [`Simulation`]).
pub(crate) struct Snapshot {
    step: u32,
    camera: BelievedCamera,
    measurement: Measurement,
    goal_px: Vec<Option<Pixel>>,
    /// `(world_from_camera, world_from_goal)` for an oracle law.
    truth: Option<(Pose, Pose)>,
    /// The twist executed over the last control period, and the time between images.
    executed: Twist,
    image_period: f64,
}

impl Snapshot {
    /// The snapshot of `obs`, after the arm executed `executed` over the last period, with
    /// `image_period` seconds between images.
    pub(crate) fn of(obs: &Observation, executed: Twist, image_period: f64) -> Self {
        Snapshot {
            executed,
            image_period,
            step: obs.step,
            camera: *obs.camera,
            measurement: obs.measured.clone(),
            goal_px: obs.goal_px.to_vec(),
            truth: obs
                .truth
                .map(|t| (*t.world_from_camera, *t.world_from_goal)),
        }
    }
}

impl PyObservation {
    pub(crate) fn from_snapshot(py: Python<'_>, obs: Snapshot, dt: f64, plane_of: &[i64]) -> Self {
        let truth = obs.truth.map(|(pose, goal)| {
            let goal_from_current = goal.inverse() * pose;
            (
                pose4(py, &pose).unbind(),
                pose4(py, &goal).unbind(),
                pose4(py, &goal_from_current).unbind(),
            )
        });
        let (pose, goal_pose, goal_from_current) = match truth {
            Some((a, b, c)) => (Some(a), Some(b), Some(c)),
            None => (None, None, None),
        };
        PyObservation {
            step: obs.step,
            dt,
            image_period: obs.image_period,
            executed: PyArray1::from_slice(py, &obs.executed.to_array()).unbind(),
            measured: pixels(py, &obs.measurement.px).unbind(),
            visible: mask(py, &obs.measurement.px).unbind(),
            goal: pixels(py, &obs.goal_px).unbind(),
            goal_visible: mask(py, &obs.goal_px).unbind(),
            plane_of: PyArray1::from_slice(py, plane_of).unbind(),
            k: matrix3(py, &obs.camera.k()).unbind(),
            world_from_camera: pose,
            world_from_goal: goal_pose,
            goal_from_current,
            measurement: obs.measurement,
            goal_px: obs.goal_px,
        }
    }
}

#[pymethods]
impl PyObservation {
    fn __repr__(&self) -> String {
        format!(
            "Observation(step {}, {} of {} features measured)",
            self.step,
            self.measurement.visible,
            self.goal_px.len()
        )
    }
}
