//! The closed servo loop: measure, control, record, integrate, until a stop condition.

pub mod json;
mod metrics;
mod robot;

pub use metrics::{Metrics, MetricsAccumulator, TrackingErrors};
pub use robot::Robot;

use crate::control::{
    ControlError, Controller, Diagnostics, Observation, Stage, StageClock, StageRow, Truth,
    TwistSource,
};
use crate::geometry::Pixel;
use crate::geometry::{exp_se3, rotation_angle, Pose, Twist};
use crate::scene::Scene;
use crate::vision::{Undistorter, WeightRow};
use crate::world::{Frame, SensorImage};
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Both `[stop]` thresholds met.
    Converged,
    /// `max_steps` reached first.
    MaxSteps,
    /// The law had too few features to compute anything.
    Lost,
    /// Non-finite twist or one faster than `[control] max_linear_speed` or
    /// `max_angular_speed`.
    Diverged,
    /// Stopped by the user (Ctrl-C).
    Interrupted,
    /// The law cannot run on this scene (e.g. virtual parallax on a planar scene).
    Unsupported,
    /// The law failed (a law written outside this crate: a Python law's exception).
    Error,
}

impl Status {
    /// Every status, in the order of the enum.
    pub const ALL: [Status; 7] = [
        Status::Converged,
        Status::MaxSteps,
        Status::Lost,
        Status::Diverged,
        Status::Interrupted,
        Status::Unsupported,
        Status::Error,
    ];

    /// The status by its name in `summary.json` and `runs.csv`.
    pub fn from_name(name: &str) -> Option<Status> {
        Status::ALL.into_iter().find(|s| s.name() == name)
    }

    /// The status's name in `summary.json` and `runs.csv` (`converged`, `max_steps`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Status::Converged => "converged",
            Status::MaxSteps => "max_steps",
            Status::Lost => "lost",
            Status::Diverged => "diverged",
            Status::Interrupted => "interrupted",
            Status::Unsupported => "unsupported",
            Status::Error => "error",
        }
    }
}

/// One row of the run: the state at a step and the twist applied from it.
pub struct StepRecord<'a> {
    /// The step number, from 0.
    pub step: u32,
    /// Simulated time, seconds.
    pub t: f64,
    /// Camera pose in the world frame, before the twist is applied.
    pub world_from_camera: &'a Pose,
    /// The twist applied at this step (zero at a final row where the run stops): the one the
    /// arm executed.
    pub twist: &'a Twist,
    /// The twist the law commanded at this step (the applied one without `[robot]`).
    pub commanded: &'a Twist,
    /// Errors at this step.
    pub errors: Errors,
    /// The tracker's output.
    pub frame: &'a Frame,
    /// The goal image, pixels.
    pub goal_px: &'a [Option<Pixel>],
    /// Per plane, its weights (empty for laws without).
    pub weights: &'a [WeightRow],
    /// Where the twist comes from.
    pub source: TwistSource,
    /// The filtered estimator's pose and its uncertainty (`Diagnostics::pose_belief`).
    pub pose_belief: Option<crate::control::PoseBelief>,
    /// Events of the step (switches), in words.
    pub events: &'a [String],
    /// Whether this is the run's final row.
    pub last: bool,
    /// The image the sensor measured this step on, for a sensor that measures on images.
    pub image: Option<SensorImage<'a>>,
}

/// Errors to the goal at one step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Errors {
    /// Distance of the camera centre to the goal centre, metres.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub translation: f64,
    /// Rotation angle between the camera and goal orientations, degrees.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub rotation_deg: f64,
    /// Mean distance between the true and goal pixels of the features measured now and in the
    /// goal image, pixels (NaN when there is none).
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub image_px: f64,
}

/// Receives every step of a run (CSV, MCAP, metrics...).
pub trait Recorder {
    /// Receives one step (in order; the last is the run's final row).
    fn record(&mut self, rec: &StepRecord) -> std::io::Result<()>;
}

/// Records nothing (batches without logs, benchmarks): the metrics come with the outcome.
pub struct NoRecorder;

impl Recorder for NoRecorder {
    fn record(&mut self, _: &StepRecord) -> std::io::Result<()> {
        Ok(())
    }
}

/// The end of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// How the run ended.
    pub status: Status,
    /// What ended it, in words.
    pub reason: String,
    /// Number of rows recorded (loop iterations).
    pub steps: u32,
    /// Errors at the last row.
    pub final_errors: Errors,
    /// The run's metrics.
    pub metrics: Metrics,
}

/// Errors between a pose and the goal, with the image error from a frame.
pub fn errors(pose: &Pose, goal: &Pose, frame: &Frame, goal_px: &[Option<Pixel>]) -> Errors {
    let rel = goal.inverse() * pose;
    let (mut sum, mut n) = (0.0, 0usize);
    for (now, g) in frame.true_px.iter().zip(goal_px) {
        if let (Some(now), Some(g)) = (now, g) {
            sum += (*now - *g).norm();
            n += 1;
        }
    }
    Errors {
        translation: rel.translation.vector.norm(),
        rotation_deg: rotation_angle(rel.rotation.to_rotation_matrix().matrix()).to_degrees(),
        image_px: if n > 0 { sum / n as f64 } else { f64::NAN },
    }
}

/// Runs the closed loop of `scene` with `controller`, feeding every step to `recorder`.
///
/// Each iteration measures the features at the current pose, checks convergence (both
/// `[stop]` thresholds), asks the controller for a twist, tells the controller the twist it
/// applies ([`Controller::applied`]), records the row and integrates the pose exactly,
/// `wTc <- wTc exp(dt [v, w])`. `interrupt`, when set, ends the run after the
/// current step with status `interrupted`.
pub fn run(
    scene: &Scene,
    controller: &mut dyn Controller,
    recorder: &mut dyn Recorder,
    interrupt: Option<&AtomicBool>,
) -> std::io::Result<Outcome> {
    run_loop(scene, controller, recorder, interrupt, None)
}

/// [`run`], timing the stages of every step ([`Stage`]) into `times` (one row a step while it
/// has room: reserve its capacity first, for no allocation in the loop). The outputs are those
/// of [`run`]: only the clock is added.
pub fn run_timed(
    scene: &Scene,
    controller: &mut dyn Controller,
    recorder: &mut dyn Recorder,
    times: &mut Vec<StageRow>,
) -> std::io::Result<Outcome> {
    run_loop(scene, controller, recorder, None, Some(times))
}

fn run_loop(
    scene: &Scene,
    controller: &mut dyn Controller,
    recorder: &mut dyn Recorder,
    interrupt: Option<&AtomicBool>,
    mut times: Option<&mut Vec<StageRow>>,
) -> std::io::Result<Outcome> {
    let world = scene.world();
    let mut sensor = scene.sensor();
    let goal_px = sensor.goal_image(&world, &scene.world_from_goal);
    let mut frame = Frame::with_features(world.features().len());
    // What the law reads: the sensor's pixels corrected for the believed lens, if any.
    let mut undistorter = Undistorter::new(&scene.believed, world.features().len());
    let law_goal_px = undistorter.as_ref().map(|u| u.image(&goal_px));
    let law_goal_px = law_goal_px.as_deref().unwrap_or(&goal_px);
    let mut diag = Diagnostics::for_planes(scene.planes.len());
    if times.is_some() {
        diag.clock = Some(StageClock::default());
    }
    let mut metrics = MetricsAccumulator::new(scene, &goal_px);
    let dt = scene.control.dt;
    let mut pose = scene.world_from_start;
    let zero = Twist::zeros();
    let mut robot = scene.robot.map(|p| Robot::new(p, dt));
    let camera_every = scene.robot.map_or(1, |r| r.camera_every);
    let mut held = zero;
    let mut step = 0u32;
    loop {
        if let Some(clock) = &mut diag.clock {
            clock.start();
        }
        // A new image every `camera_every` periods; in between, the frame and what the law
        // last read are held, and so is its twist.
        let image = (step as usize).is_multiple_of(camera_every);
        if image {
            sensor.measure(&world, &pose, &mut frame);
        }
        let measured = match &mut undistorter {
            None => &frame.measured,
            Some(u) if image => u.correct(&frame.measured),
            Some(u) => u.corrected(),
        };
        diag.lap(Stage::Measure);
        if let (true, Some(clock)) = (image, &mut diag.clock) {
            clock.moves(Stage::Measure, Stage::Render, sensor.render_ns());
        }
        let errors = errors(&pose, &scene.world_from_goal, &frame, &goal_px);
        diag.events.clear();
        if image {
            diag.weights.clear();
            diag.source = TwistSource::None;
            diag.motion = None;
            diag.pose_belief = None;
        }
        let (stop, twist) = if errors.translation < scene.stop.translation
            && errors.rotation_deg < scene.stop.rotation_deg
        {
            (
                Some((Status::Converged, "both stop thresholds met".to_string())),
                zero,
            )
        } else if interrupt.is_some_and(|f| f.load(Ordering::Relaxed)) {
            (
                Some((Status::Interrupted, "interrupted by the user".to_string())),
                zero,
            )
        } else if step + 1 >= scene.control.max_steps {
            // (`>=`: a `max_steps` of 0, which validation refuses, set through the API, ends
            // the run at its first row.)
            (
                Some((
                    Status::MaxSteps,
                    format!("max_steps = {} reached", scene.control.max_steps),
                )),
                zero,
            )
        } else if !image {
            (None, held)
        } else {
            let obs = Observation {
                step,
                camera: &scene.believed,
                measured,
                goal_px: law_goal_px,
                truth: controller.is_oracle().then_some(Truth {
                    world_from_camera: &pose,
                    world_from_goal: &scene.world_from_goal,
                }),
            };
            if let Some(clock) = &mut diag.clock {
                clock.skip();
            }
            let twist = controller.compute(&obs, &mut diag);
            diag.lap(Stage::Law);
            match twist {
                Err(e @ ControlError::Lost(_)) => (Some((Status::Lost, e.to_string())), zero),
                Err(e @ (ControlError::Unsupported(_) | ControlError::NoTruth)) => {
                    (Some((Status::Unsupported, e.to_string())), zero)
                }
                Err(e @ ControlError::Failed(_)) => (Some((Status::Error, e.to_string())), zero),
                Err(e @ ControlError::NotATwist(_)) => {
                    (Some((Status::Diverged, e.to_string())), zero)
                }
                Ok(xi) if !xi.is_finite() => (
                    Some((
                        Status::Diverged,
                        "the law returned a non-finite twist".to_string(),
                    )),
                    zero,
                ),
                Ok(xi)
                    if xi.linear().norm() > scene.control.max_linear_speed
                        || xi.angular().norm() > scene.control.max_angular_speed =>
                {
                    let why = format!(
                        "twist |v| = {:.3e} m/s, |w| = {:.3e} rad/s exceeds max_linear_speed = \
                         {} m/s or max_angular_speed = {} rad/s",
                        xi.linear().norm(),
                        xi.angular().norm(),
                        scene.control.max_linear_speed,
                        scene.control.max_angular_speed
                    );
                    (Some((Status::Diverged, why)), zero)
                }
                Ok(xi) => (None, xi),
            }
        };
        // The arm executes the command (delayed, lagged, limited) while the run goes on.
        let commanded = twist;
        held = commanded;
        let twist = match (&mut robot, &stop) {
            (Some(r), None) => r.execute(commanded),
            _ => commanded,
        };
        // A finite twist whose integration over dt is not (dt x twist overflows): a
        // divergence, named, instead of a pose of NaN that every law would call lost.
        if let Some(clock) = &mut diag.clock {
            clock.skip();
        }
        // The twist moves the commanded frame; a camera mounted on it at `tool_from_camera`
        // moves by that motion seen from the camera.
        let next = match &scene.hand_eye {
            None => pose * exp_se3(&(twist * dt)),
            Some(x) => pose * x.inverse() * exp_se3(&(twist * dt)) * x,
        };
        diag.lap(Stage::Integrate);
        let finite_pose = next.translation.vector.iter().all(|c| c.is_finite())
            && next.rotation.coords.iter().all(|c| c.is_finite());
        let (stop, twist) = match stop {
            None if !finite_pose => (
                Some((
                    Status::Diverged,
                    format!("the pose after dt = {dt} s of this twist is not finite"),
                )),
                zero,
            ),
            other => (other, twist),
        };
        if stop.is_none() {
            controller.applied(&twist);
        }
        let rec = StepRecord {
            step,
            t: step as f64 * dt,
            world_from_camera: &pose,
            twist: &twist,
            commanded: &commanded,
            errors,
            frame: &frame,
            goal_px: &goal_px,
            weights: &diag.weights,
            source: diag.source,
            pose_belief: diag.pose_belief,
            events: &diag.events,
            last: stop.is_some(),
            image: sensor.image(),
        };
        metrics.record(&rec, stop.is_none());
        recorder.record(&rec)?;
        if let (Some(times), Some(clock)) = (times.as_deref_mut(), &diag.clock) {
            if times.len() < times.capacity() {
                times.push(*clock.row());
            }
        }
        step += 1;
        if let Some((status, reason)) = stop {
            return Ok(Outcome {
                status,
                reason,
                steps: step,
                final_errors: errors,
                metrics: metrics.finish(),
            });
        }
        pose = next;
        pose.rotation.renormalize();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{make_controller, LawKind};

    /// A finite twist whose integration over the control period is not (a period the scene
    /// validation refuses and the API cannot set, so set here inside the crate) ends the run
    /// `diverged` with the reason, instead of a pose of NaN that the laws would call lost.
    #[test]
    fn a_pose_that_overflows_is_a_divergence() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/planar.toml");
        let mut scene = Scene::load(&path).unwrap();
        scene.control.dt = 1e308;
        let mut c = make_controller(LawKind::PbvsOracle, &scene.setup());
        let out = run(&scene, c.as_mut(), &mut NoRecorder, None).unwrap();
        assert_eq!(out.status, Status::Diverged, "{}", out.reason);
        assert!(out.reason.contains("not finite"), "{}", out.reason);
    }
}
