//! Python bindings of servo (`import servo`): scenes, the closed loop with a law written in
//! Python, the vision pipeline on an observation, and the same run folders as the CLI.
//!
//! The Rust library is the one implementation: a Python law is a [`Controller`] that calls
//! the Python callable once a step, so the scene, the noise, the stop rules and the logs are
//! the built-in laws'.

use numpy::{PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::create_exception;
use pyo3::exceptions::{PyKeyboardInterrupt, PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyType};
use servo::batch::{self as batches, BatchLaw, BatchOptions};
use servo::control::{
    make_controller, ControlError, Controller, Diagnostics, LawKind, Observation, TwistSource,
};
use servo::experiment::{self, RunOptions};
use servo::geometry::{Pixel, Pose, Twist};
use servo::log::{Compression, LogOptions};
use servo::model::BelievedCamera;
use servo::scene::Scene as RustScene;
use servo::vision::{EstimatorKind, Pipeline, WeightRow};
use servo::world::Measurement;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender};
use std::sync::Arc;
use std::thread::JoinHandle;

create_exception!(
    servo,
    SceneError,
    PyValueError,
    "A scene file that cannot be loaded: the file, line, column and field, what is wrong and \
     what to do."
);

/// A validated scene (`Scene.load(path)`).
#[pyclass(module = "servo", name = "Scene", frozen)]
struct Scene {
    inner: RustScene,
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

    /// The calibration matrix `K` (3 x 3, pixels).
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

/// What a law receives at a step. Pixels are `(N, 2)` arrays (NaN where not measured) with a
/// visibility mask; `plane_of[f]` is feature `f`'s plane; `K` the intrinsics; the truth
/// (`world_from_camera`, `world_from_goal`, `goal_from_current`, 4 x 4) only for an oracle law.
#[pyclass(module = "servo", name = "Observation", frozen)]
struct PyObservation {
    /// The step number, from 0.
    #[pyo3(get)]
    step: u32,
    /// The control period, seconds.
    #[pyo3(get)]
    dt: f64,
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
    /// The calibration matrix, 3 x 3.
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
    measurement: Measurement,
    goal_px: Vec<Option<Pixel>>,
}

fn matrix3<'py>(py: Python<'py>, m: &nalgebra::Matrix3<f64>) -> Bound<'py, PyArray2<f64>> {
    let rows: Vec<Vec<f64>> = (0..3)
        .map(|r| (0..3).map(|c| m[(r, c)]).collect())
        .collect();
    PyArray2::from_vec2(py, &rows).expect("3 rows of 3")
}

fn vector3<'py>(py: Python<'py>, v: &nalgebra::Vector3<f64>) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, v.as_slice())
}

fn pose4<'py>(py: Python<'py>, p: &Pose) -> Bound<'py, PyArray2<f64>> {
    let m = p.to_homogeneous();
    let rows: Vec<Vec<f64>> = (0..4)
        .map(|r| (0..4).map(|c| m[(r, c)]).collect())
        .collect();
    PyArray2::from_vec2(py, &rows).expect("4 rows of 4")
}

fn pixels<'py>(py: Python<'py>, px: &[Option<Pixel>]) -> Bound<'py, PyArray2<f64>> {
    let rows: Vec<Vec<f64>> = px
        .iter()
        .map(|p| p.map_or(vec![f64::NAN, f64::NAN], |p| vec![p.x, p.y]))
        .collect();
    if rows.is_empty() {
        return PyArray2::zeros(py, [0, 2], false);
    }
    PyArray2::from_vec2(py, &rows).expect("rows of 2")
}

fn mask<'py>(py: Python<'py>, px: &[Option<Pixel>]) -> Bound<'py, PyArray1<bool>> {
    let m: Vec<bool> = px.iter().map(Option::is_some).collect();
    PyArray1::from_vec(py, m)
}

/// What a law observes at a step, owned (sent from the loop's thread to Python's by
/// [`Simulation`]).
struct Snapshot {
    step: u32,
    camera: BelievedCamera,
    measurement: Measurement,
    goal_px: Vec<Option<Pixel>>,
    /// `(world_from_camera, world_from_goal)` for an oracle law.
    truth: Option<(Pose, Pose)>,
}

impl Snapshot {
    fn of(obs: &Observation) -> Self {
        Snapshot {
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
    fn new(py: Python<'_>, obs: &Observation, dt: f64, plane_of: &[i64]) -> Self {
        Self::from_snapshot(py, Snapshot::of(obs), dt, plane_of)
    }

    fn from_snapshot(py: Python<'_>, obs: Snapshot, dt: f64, plane_of: &[i64]) -> Self {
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

/// A law written in Python: `law(observation) -> twist`, the twist `[vx, vy, vz, wx, wy, wz]`
/// in the current camera frame (m/s, rad/s).
struct PythonLaw {
    law: Py<PyAny>,
    oracle: bool,
    dt: f64,
    plane_of: Vec<i64>,
    /// Set when the law is interrupted (Ctrl-C in Python): the loop ends `interrupted` at the
    /// next step.
    interrupt: Arc<AtomicBool>,
}

/// The text of a Python exception with its traceback, as Python prints it.
fn traceback_text(py: Python<'_>, e: &PyErr) -> String {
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
fn twist_of(out: &Bound<'_, PyAny>) -> Result<Twist, ControlError> {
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
            let o = Py::new(py, PyObservation::new(py, obs, self.dt, &self.plane_of))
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

    fn is_oracle(&self) -> bool {
        self.oracle
    }
}

/// The law a caller gave: a built-in law's name, or a Python callable with its name and
/// whether it reads the truth.
enum Law {
    BuiltIn(LawKind),
    Python {
        law: Py<PyAny>,
        name: String,
        oracle: bool,
    },
}

/// A Python law's name: not a built-in law's (their folders and rows would mix), and one
/// a run folder can be named by.
fn check_law_name(name: &str) -> PyResult<()> {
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

fn law_of(law: &Bound<'_, PyAny>, name: Option<String>, oracle: Option<bool>) -> PyResult<Law> {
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

fn json_to_py<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (text,))
}

fn log_options(mcap_compression: &str, image_every: u32, log_every: u32) -> PyResult<LogOptions> {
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
fn detached<T: Send>(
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
fn run<'py>(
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

/// What Python answers an observation of a [`Simulation`] with.
enum Answer {
    /// This twist (or why it is none).
    Twist(Result<Twist, ControlError>),
    /// The simulation's own built-in law's twist.
    Law,
}

/// The loop's side of a [`Simulation`]: sends each step's observation to Python and waits for
/// the twist Python applies, or for its built-in law to give it.
struct Remote {
    observations: SyncSender<Snapshot>,
    twists: Receiver<Answer>,
    oracle: bool,
    law: Option<Box<dyn Controller + Send>>,
}

impl Controller for Remote {
    fn compute(
        &mut self,
        obs: &Observation,
        diag: &mut Diagnostics,
    ) -> Result<Twist, ControlError> {
        let closed =
            || ControlError::Failed("the simulation was closed before its run ended".into());
        self.observations
            .send(Snapshot::of(obs))
            .map_err(|_| closed())?;
        match (self.twists.recv().map_err(|_| closed())?, &mut self.law) {
            (Answer::Law, Some(law)) => law.compute(obs, diag),
            (Answer::Law, None) => Err(ControlError::NotATwist(
                "None, and the simulation has no law of its own".into(),
            )),
            (Answer::Twist(twist), _) => {
                diag.source = if self.oracle {
                    TwistSource::Truth
                } else {
                    TwistSource::User
                };
                twist
            }
        }
    }

    fn reconstruction(&self) -> Vec<servo::control::PlaneReconstruction> {
        self.law
            .as_ref()
            .map_or_else(Vec::new, |l| l.reconstruction())
    }

    fn applied(&mut self, twist: &Twist) {
        if let Some(law) = &mut self.law {
            law.applied(twist);
        }
    }

    fn is_oracle(&self) -> bool {
        self.oracle
    }
}

/// A run driven step by step from Python: `obs = sim.observe()` (None once the run has ended),
/// `sim.apply(twist)`, `sim.status` (None while it runs), `sim.summary`. The loop, its stop
/// rules and its logs are `servo.run`'s; it runs in a thread of its own, waiting at each step
/// for the twist. Closing it (or dropping it) before the end ends the run `error` with its logs.
#[pyclass(module = "servo", name = "Simulation", unsendable)]
struct Simulation {
    observations: Option<Receiver<Snapshot>>,
    twists: Option<SyncSender<Answer>>,
    thread: Option<JoinHandle<std::io::Result<experiment::RunReport>>>,
    summary: Option<String>,
    /// An observation handed out and not yet answered by `apply`.
    pending: bool,
    dt: f64,
    plane_of: Vec<i64>,
}

impl Simulation {
    /// Waits for the loop's thread and keeps its summary.
    fn finish(&mut self) -> PyResult<()> {
        self.observations = None;
        self.twists = None;
        self.pending = false;
        if let Some(thread) = self.thread.take() {
            let report = thread
                .join()
                .map_err(|_| PyOSError::new_err("the simulation's loop panicked"))?
                .map_err(|e| PyOSError::new_err(e.to_string()))?;
            self.summary = Some(report.summary.to_json());
        }
        Ok(())
    }
}

#[pymethods]
impl Simulation {
    /// Starts `scene`'s run named `name` (default output `runs/<scene>/<name>`); `oracle`: its
    /// observations carry the truth. With `law` (a built-in law's name), `apply(None)` applies
    /// that law's own twist (watch or override a built-in law step by step); the run is then
    /// named after it unless `name` says otherwise.
    #[new]
    #[pyo3(signature = (scene, law=None, name=None, out=None, force=false, oracle=false,
                        mcap_compression="none", image_every=10, log_every=1))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        scene: &Scene,
        law: Option<&str>,
        name: Option<String>,
        out: Option<PathBuf>,
        force: bool,
        oracle: bool,
        mcap_compression: &str,
        image_every: u32,
        log_every: u32,
    ) -> PyResult<Self> {
        let kind = law
            .map(|l| l.parse::<LawKind>())
            .transpose()
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        let name = match (name, kind) {
            (Some(n), k) if k.is_none_or(|k| k.name() != n) => {
                check_law_name(&n)?;
                n
            }
            (Some(n), _) => n,
            (None, Some(k)) => k.name().to_string(),
            (None, None) => "python".to_string(),
        };
        let oracle = oracle || kind == Some(LawKind::PbvsOracle);
        let opts = RunOptions {
            out,
            force,
            progress: false,
            logs: log_options(mcap_compression, image_every, log_every)?,
        };
        let (obs_tx, obs_rx) = sync_channel(0);
        let (twist_tx, twist_rx) = sync_channel(0);
        let run_scene = scene.inner.clone();
        let thread = std::thread::spawn(move || {
            let mut remote = Remote {
                observations: obs_tx,
                twists: twist_rx,
                oracle,
                law: kind.map(|k| make_controller(k, &run_scene.setup())),
            };
            experiment::run_controller(&run_scene, &name, &mut remote, &opts, None)
        });
        Ok(Simulation {
            observations: Some(obs_rx),
            twists: Some(twist_tx),
            thread: Some(thread),
            summary: None,
            pending: false,
            dt: scene.inner.control().dt,
            plane_of: scene
                .inner
                .features()
                .iter()
                .map(|f| f.plane as i64)
                .collect(),
        })
    }

    /// The observation of the next step, or None once the run has ended (then `status` and
    /// `summary` are set). Raises if the last observation has no twist yet.
    fn observe(&mut self, py: Python<'_>) -> PyResult<Option<PyObservation>> {
        if self.pending {
            return Err(PyRuntimeError::new_err(
                "apply a twist to the last observation first",
            ));
        }
        let Some(rx) = self.observations.take() else {
            return Ok(None);
        };
        // Waits without the interpreter lock: the loop's thread runs meanwhile.
        let (rx, next) = py.detach(move || {
            let next = rx.recv();
            (rx, next)
        });
        self.observations = Some(rx);
        match next {
            Ok(snapshot) => {
                self.pending = true;
                Ok(Some(PyObservation::from_snapshot(
                    py,
                    snapshot,
                    self.dt,
                    &self.plane_of,
                )))
            }
            Err(_) => {
                self.finish()?;
                Ok(None)
            }
        }
    }

    /// Applies `twist` (`[vx, vy, vz, wx, wy, wz]`, camera frame) for this step, or, for None,
    /// the simulation's built-in law's own; a value that is not 6 numbers ends the run
    /// `diverged`, as a non-finite one does.
    #[pyo3(signature = (twist=None))]
    fn apply(&mut self, twist: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        if !self.pending {
            return Err(PyRuntimeError::new_err(
                "observe a step before applying a twist",
            ));
        }
        self.pending = false;
        if let Some(tx) = &self.twists {
            // A run that has ended meanwhile is seen by the next `observe`.
            let _ = tx.send(match twist {
                Some(t) => Answer::Twist(twist_of(t)),
                None => Answer::Law,
            });
        }
        Ok(())
    }

    /// Ends the run now if it still runs (status `error`, logs written) and waits for it.
    fn close(&mut self) -> PyResult<()> {
        self.finish()
    }

    /// Whether the run goes on (its next observation is still to come).
    #[getter]
    fn running(&self) -> bool {
        self.thread.is_some()
    }

    /// The run's status once it has ended (`converged`, `max_steps`, ...), else None.
    #[getter]
    fn status<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        self.summary
            .as_ref()
            .map(|s| json_to_py(py, s)?.get_item("status"))
            .transpose()
    }

    /// The run's `summary.json` as a dict once it has ended, else None.
    #[getter]
    fn summary<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        self.summary.as_ref().map(|s| json_to_py(py, s)).transpose()
    }
}

impl Drop for Simulation {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

/// A law that fails at its first step (a Python law class that could not be made for a run).
struct Failing(ControlError);

impl Controller for Failing {
    fn compute(&mut self, _: &Observation, _: &mut Diagnostics) -> Result<Twist, ControlError> {
        Err(self.0.clone())
    }
}

/// A batch's law from Python: a built-in law's name, a callable (shared by every run), a
/// class (a fresh instance each run, for a law with state), or `(name, law)`.
fn batch_law(item: &Bound<'_, PyAny>, interrupt: &Arc<AtomicBool>) -> PyResult<BatchLaw> {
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
fn batch<'py>(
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
    for row in batches::aggregate(&outcome.rows) {
        let d = PyDict::new(py);
        d.set_item("law", &row.law)?;
        for column in &batches::aggregate_header()[1..] {
            d.set_item(*column, row.get(column))?;
        }
        table.append(d)?;
    }
    Ok(table)
}

/// The paper's vision pipeline of a scene (its `[weights]` and `[vision]`), for a Python law
/// to build on: `update(observation)` runs one step and returns the per-plane homographies
/// and weights, `H_res`, the motion estimate and the decomposition candidates.
#[pyclass(module = "servo", name = "Vision")]
struct Vision {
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
    m.add_function(wrap_pyfunction!(run, m)?)?;
    m.add_function(wrap_pyfunction!(batch, m)?)?;
    m.add_function(wrap_pyfunction!(theta_u, m)?)?;
    m.add_function(wrap_pyfunction!(laws, m)?)?;
    m.add("SceneError", m.py().get_type::<SceneError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
