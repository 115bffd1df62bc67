//! `servo bench`: what a servo step costs on a scene, stage by stage, so that users can size
//! their sweeps.
//!
//! The closed loop of a law runs on the scene (restarting from the start pose whenever a run
//! ends) and every stage of every step is timed with the monotonic clock. For the `proposed`
//! law the stages are those of the paper's pipeline: tracking, the per-plane DLTs, the
//! per-plane errors and areas, the weights, the motion (fusion, subspace, decomposition,
//! joint refinement), the control law, the integration; for the other laws the law is one
//! stage. The loop's throughput (`sim::run` without logs, metrics included) is measured
//! separately, and with `logs` the same loop writing its full logs.

use crate::control::{
    make_controller, make_proposed, Controller, Diagnostics, LawKind, Observation, Proposed, Truth,
};
use crate::geometry::{exp_se3, Twist};
use crate::scene::Scene;
use crate::sim::{self, NoRecorder};
use crate::world::{Frame, Sensor, World};
use nalgebra::Point2;
use serde::Serialize;
use std::time::Instant;

/// How much to measure.
#[derive(Debug, Clone, Copy)]
pub struct BenchOptions {
    /// Steps timed stage by stage (after `warmup` untimed ones).
    pub steps: usize,
    /// Untimed steps before the timed ones.
    pub warmup: usize,
    /// Steps of the whole loop timed for the throughput.
    pub loop_steps: usize,
    /// Also time the loop with full logs (CSV + MCAP written to a temporary folder).
    pub logs: bool,
}

impl Default for BenchOptions {
    fn default() -> Self {
        Self {
            steps: 20_000,
            warmup: 500,
            loop_steps: 20_000,
            logs: false,
        }
    }
}

/// Most steps one bench times: every step's stage times are kept for the percentiles
/// (about 64 MB at this count).
pub const MAX_STEPS: usize = 1_000_000;

/// Statistics of one stage over the timed steps, nanoseconds.
#[derive(Debug, Clone, Serialize)]
pub struct StageTiming {
    /// The stage's name in the table.
    pub stage: &'static str,
    /// What the stage does.
    pub what: &'static str,
    /// Median time of the stage a step, ns.
    pub median_ns: f64,
    /// 90th percentile (nearest rank), ns.
    pub p90_ns: f64,
    /// Mean, ns.
    pub mean_ns: f64,
}

/// The report of `servo bench`.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// The scene's name.
    pub scene: String,
    /// The law timed.
    pub law: &'static str,
    /// Planes of the scene.
    pub planes: usize,
    /// Features of the scene.
    pub features: usize,
    /// Steps timed stage by stage.
    pub steps: usize,
    /// Runs those steps came from (a run restarts from the start pose when it ends: converged,
    /// last step, or failed; many runs per few steps means a law that stops early).
    pub runs: u64,
    /// Each stage's timing, in step order.
    pub stages: Vec<StageTiming>,
    /// The sum of the stages, per step.
    pub step: StageTiming,
    /// The whole loop (`sim::run`, no logs, metrics included): mean time a step and rate.
    /// With `--logs`, the median of three runs.
    pub loop_ns_per_step: f64,
    /// Steps a second of the whole loop on one core.
    pub loop_steps_per_s: f64,
    /// With `--logs`: the same loop writing every log (ns a step, the median of three runs,
    /// each after a bare one), and its cost over the bare loop (fraction, the median of the
    /// three pairs').
    pub full_logs_ns_per_step: Option<f64>,
    /// Its cost over the bare loop, a fraction.
    pub full_logs_overhead: Option<f64>,
}

/// The stages of the proposed law's step, in order.
const PROPOSED_STAGES: [(&str, &str); 7] = [
    (
        "measure",
        "project, visibility, occlusion, noise and drift of every feature",
    ),
    (
        "dlts",
        "per plane: correspondences, DLT, scale, sign and determinant of H_i",
    ),
    (
        "plane-measures",
        "per plane: reprojection error, border distance, hull area and its rate",
    ),
    ("weights", "basis selection, the three weights, low-pass"),
    (
        "motion",
        "fusion H_res, subspace or decomposition, joint refinement",
    ),
    ("control", "reference point, depth, the twist (eqs. 4-9)"),
    ("integrate", "wTc <- wTc exp(dt xi)"),
];

/// The stages of any other law's step.
const LAW_STAGES: [(&str, &str); 3] = [
    (
        "measure",
        "project, visibility, occlusion, noise and drift of every feature",
    ),
    ("law", "the law's whole computation, vision included"),
    ("integrate", "wTc <- wTc exp(dt xi)"),
];

/// One episode of the loop: the tracker and the pose; restarted when a run ends.
struct Episode {
    sensor: Sensor,
    frame: Frame,
    goal_px: Vec<Option<Point2<f64>>>,
    pose: crate::geometry::Pose,
    step: u32,
    diag: Diagnostics,
}

impl Episode {
    fn new(scene: &Scene, world: &World, restart: u64) -> Self {
        let mut noise = scene.noise;
        noise.seed = noise.seed.wrapping_add(restart);
        let mut sensor = Sensor::new(noise, world.features().len());
        let goal_px = sensor.goal_image(world, &scene.goal);
        Self {
            sensor,
            frame: Frame::with_features(world.features().len()),
            goal_px,
            pose: scene.start,
            step: 0,
            diag: Diagnostics::for_planes(scene.planes.len()),
        }
    }

    /// Whether the run would stop here (both `[stop]` thresholds met, or the last step), by
    /// the loop's own errors.
    fn done(&self, scene: &Scene) -> bool {
        let e = sim::errors(&self.pose, &scene.goal, &self.frame, &self.goal_px);
        self.step + 1 >= scene.control.max_steps
            || (e.translation < scene.stop.translation && e.rotation_deg < scene.stop.rotation_deg)
    }
}

/// A stopwatch of one step: `lap(k)` adds the time since the previous lap to stage `k`.
struct Laps<'a> {
    last: Instant,
    row: &'a mut [u64],
}

impl Laps<'_> {
    fn lap(&mut self, k: usize) {
        let now = Instant::now();
        self.row[k] += (now - self.last).as_nanos() as u64;
        self.last = now;
    }
}

/// The closed loop of a law run stage by stage, each stage timed: what `servo bench` and the
/// criterion benchmarks measure. A run that ends (converged, last step, failed) restarts from
/// the start pose with the next noise seed.
pub struct StagedLoop {
    scene: Scene,
    law: LawKind,
    world: World,
    episode: Episode,
    proposed: Proposed,
    other: Box<dyn Controller + Send>,
    runs: u64,
}

impl StagedLoop {
    /// The loop of `law` on `scene`, ready to time.
    pub fn new(scene: &Scene, law: LawKind) -> Self {
        let world = scene.world();
        Self {
            episode: Episode::new(scene, &world, 0),
            proposed: make_proposed(&scene.setup()),
            other: make_controller(law, &scene.setup()),
            scene: scene.clone(),
            law,
            world,
            runs: 1,
        }
    }

    /// The stages of a step, `(name, what)`, in the order of [`StagedLoop::step`]'s `row`.
    pub fn stages(&self) -> &'static [(&'static str, &'static str)] {
        if self.law == LawKind::Proposed {
            &PROPOSED_STAGES
        } else {
            &LAW_STAGES
        }
    }

    /// Runs started so far.
    pub fn runs(&self) -> u64 {
        self.runs
    }

    /// One step; adds each stage's nanoseconds to `row` (one entry a stage).
    pub fn step(&mut self, row: &mut [u64]) {
        let (scene, dt) = (&self.scene, self.scene.control.dt);
        let last = self.stages().len() - 1;
        let e = &mut self.episode;
        e.diag.weights.clear();
        e.diag.source = crate::control::TwistSource::None;
        e.diag.events.clear();
        let mut laps = Laps {
            last: Instant::now(),
            row,
        };
        e.sensor.measure(&self.world, &e.pose, &mut e.frame);
        laps.lap(0);
        let obs = Observation {
            step: e.step,
            camera: &scene.camera,
            frame: &e.frame,
            goal_px: &e.goal_px,
            truth: self.other.is_oracle().then_some(Truth {
                pose: &e.pose,
                goal: &scene.goal,
            }),
        };
        let twist = if self.law == LawKind::Proposed {
            let estimator = self.proposed.estimator_mut();
            let pipeline = estimator.pipeline_mut();
            pipeline.fit_planes(&e.frame, &e.goal_px);
            laps.lap(1);
            pipeline.plane_measures(dt);
            laps.lap(2);
            pipeline.weights(dt);
            e.diag.weights.extend(estimator.pipeline().rows().cloned());
            laps.lap(3);
            let step = estimator.decide(&obs, &mut e.diag);
            laps.lap(4);
            let twist = step.and_then(|s| self.proposed.control(&obs, &s));
            laps.lap(5);
            twist
        } else {
            let twist = self.other.compute(&obs, &mut e.diag);
            laps.lap(1);
            twist
        };
        let failed = !twist
            .as_ref()
            .is_ok_and(|t| t.iter().all(|c| c.is_finite()));
        let xi = twist.unwrap_or_else(|_| Twist::zeros());
        e.pose *= exp_se3(&(xi * dt));
        e.pose.rotation.renormalize();
        laps.lap(last);
        e.step += 1;
        if failed || e.done(scene) {
            self.episode = Episode::new(scene, &self.world, self.runs);
            self.proposed = make_proposed(&scene.setup());
            self.other = make_controller(self.law, &scene.setup());
            self.runs += 1;
        }
    }
}

/// Times the stages of `law` on `scene`.
pub fn bench(scene: &Scene, law: LawKind, options: &BenchOptions) -> BenchReport {
    let mut staged = StagedLoop::new(scene, law);
    let stages = staged.stages();
    let total = options.warmup + options.steps;
    let mut samples = vec![0u64; total * stages.len()];
    for row in samples.chunks_mut(stages.len()) {
        staged.step(row);
    }
    let timed = &samples[options.warmup * stages.len()..];
    let column = |k: usize| -> Vec<u64> {
        timed
            .iter()
            .skip(k)
            .step_by(stages.len())
            .copied()
            .collect()
    };
    let per_step: Vec<u64> = timed.chunks(stages.len()).map(|c| c.iter().sum()).collect();
    let (loop_ns, loop_rate, full_logs, full_logs_overhead) = if options.logs {
        // The machine's pace drifts between one run and the next: bare and logged loops run
        // in turns, and the overhead is the median of each pair's.
        let pairs: Vec<(f64, f64)> = (0..LOG_ROUNDS)
            .map(|_| {
                let bare = time_loop(scene, law, options.loop_steps, false).0;
                (bare, time_loop(scene, law, options.loop_steps, true).0)
            })
            .collect();
        let bare = median(pairs.iter().map(|p| p.0).collect());
        let logged = median(pairs.iter().map(|p| p.1).collect());
        let overhead = median(pairs.iter().map(|p| p.1 / p.0 - 1.0).collect());
        (bare, 1e9 / bare, Some(logged), Some(overhead))
    } else {
        let (ns, rate) = time_loop(scene, law, options.loop_steps, false);
        (ns, rate, None, None)
    };
    BenchReport {
        scene: scene.name.clone(),
        law: law.name(),
        planes: scene.planes.len(),
        features: scene.features.len(),
        steps: options.steps,
        runs: staged.runs(),
        stages: stages
            .iter()
            .enumerate()
            .map(|(k, (stage, what))| summarize(stage, what, column(k)))
            .collect(),
        step: summarize("step", "the sum of the stages", per_step),
        loop_ns_per_step: loop_ns,
        loop_steps_per_s: loop_rate,
        full_logs_ns_per_step: full_logs,
        full_logs_overhead,
    }
}

/// Pairs of runs (bare loop, then with logs) timed by `--logs`: an odd number, so that a
/// median is one of them.
const LOG_ROUNDS: usize = 3;

/// The median of `LOG_ROUNDS` values (the middle one: an odd number).
fn median(v: Vec<f64>) -> f64 {
    crate::stats::percentile(&crate::stats::sorted(v), 0.5).unwrap_or(f64::NAN)
}

/// Runs the whole loop until `steps` steps have run (runs of at most `steps` steps that stop
/// only at `max_steps` or on a failure, restarted with the next seed); returns (ns a step,
/// steps/s). With `logs`, every run writes its full logs (CSV + MCAP) into a temporary folder.
fn time_loop(scene: &Scene, law: LawKind, steps: usize, logs: bool) -> (f64, f64) {
    static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let scratch = std::env::temp_dir().join(format!("servo-bench-{}-{call}", std::process::id()));
    let (mut done, mut restart) = (0usize, 0u64);
    let start = Instant::now();
    while done < steps.max(1) {
        let mut s = scene.clone();
        s.noise.seed = s.noise.seed.wrapping_add(restart);
        s.control.max_steps = (steps - done).max(2) as u32;
        s.stop.translation = 0.0;
        let ran = if logs {
            let opts = crate::experiment::RunOptions {
                out: Some(scratch.clone()),
                force: true,
                ..Default::default()
            };
            crate::experiment::run(&s, law, &opts, None).map(|r| r.summary.steps)
        } else {
            let mut c = make_controller(law, &s.setup());
            sim::run(&s, c.as_mut(), &mut NoRecorder, None).map(|o| o.steps)
        };
        done += ran.map(|n| n as usize).unwrap_or(steps);
        restart += 1;
    }
    let secs = start.elapsed().as_secs_f64();
    let _ = std::fs::remove_dir_all(&scratch);
    (secs * 1e9 / done as f64, done as f64 / secs)
}

fn summarize(stage: &'static str, what: &'static str, ns: Vec<u64>) -> StageTiming {
    let ns = crate::stats::sorted(ns.into_iter().map(|x| x as f64).collect());
    let at = |q: f64| crate::stats::percentile(&ns, q).unwrap_or(0.0);
    StageTiming {
        stage,
        what,
        median_ns: at(0.5),
        p90_ns: at(0.9),
        mean_ns: crate::stats::mean(&ns).unwrap_or(0.0),
    }
}

impl BenchReport {
    /// The table `servo bench` prints.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut out = String::new();
        let _ = writeln!(
            out,
            "scene {} ({} planes, {} features), law {}, {} steps timed (and warm-up) from {} runs\n",
            self.scene, self.planes, self.features, self.law, self.steps, self.runs
        );
        let _ = writeln!(out, "| stage | median us | p90 us | mean us | what |");
        let _ = writeln!(out, "|---|---:|---:|---:|---|");
        for s in self.stages.iter().chain(std::iter::once(&self.step)) {
            let _ = writeln!(
                out,
                "| {} | {:.2} | {:.2} | {:.2} | {} |",
                s.stage,
                s.median_ns / 1e3,
                s.p90_ns / 1e3,
                s.mean_ns / 1e3,
                s.what
            );
        }
        let _ = writeln!(
            out,
            "\nwhole loop (no logs, metrics included): {:.2} us a step, {:.0} steps/s on one core",
            self.loop_ns_per_step / 1e3,
            self.loop_steps_per_s
        );
        if let (Some(ns), Some(over)) = (self.full_logs_ns_per_step, self.full_logs_overhead) {
            let _ = writeln!(
                out,
                "with full logs (CSV + MCAP): {:.2} us a step, {:+.0}% over the bare loop \
                 (medians of {LOG_ROUNDS} runs of each, in turns)",
                ns / 1e3,
                over * 100.0
            );
        }
        out
    }
}
