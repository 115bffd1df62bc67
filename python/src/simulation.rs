//! `servo.Simulation`: the closed loop stepped from Python, one observation and one twist a
//! step over channels to the loop's thread.

use crate::law::{check_law_name, twist_of};
use crate::observation::{PyObservation, Snapshot};
use crate::run::{json_to_py, log_options};
use crate::scene::Scene;
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use servo::control::{
    make_controller, ControlError, Controller, Diagnostics, LawKind, Observation, TwistSource,
};
use servo::experiment::{self, RunOptions};
use servo::geometry::Twist;
use std::path::PathBuf;
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::thread::JoinHandle;

/// What Python answers an observation of a [`Simulation`] with.
pub(crate) enum Answer {
    /// This twist (or why it is none).
    Twist(Result<Twist, ControlError>),
    /// The simulation's own built-in law's twist.
    Law,
}

/// The loop's side of a [`Simulation`]: sends each step's observation to Python and waits for
/// the twist Python applies, or for its built-in law to give it.
pub(crate) struct Remote {
    observations: SyncSender<Snapshot>,
    twists: Receiver<Answer>,
    oracle: bool,
    law: Option<Box<dyn Controller + Send>>,
    /// The twist the arm executed over the last control period, and the time between images.
    executed: Twist,
    image_period: f64,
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
            .send(Snapshot::of(obs, self.executed, self.image_period))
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
        self.executed = *twist;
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
pub(crate) struct Simulation {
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
                executed: Twist::zeros(),
                image_period: run_scene.setup().image_period_s,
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
pub(crate) struct Failing(pub(crate) ControlError);

impl Controller for Failing {
    fn compute(&mut self, _: &Observation, _: &mut Diagnostics) -> Result<Twist, ControlError> {
        Err(self.0.clone())
    }
}
