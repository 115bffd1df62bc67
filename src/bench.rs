//! `servo bench`: what a servo step costs on a scene, stage by stage, so that users can size
//! their sweeps.
//!
//! The stages are timed inside the loop users run ([`sim::run_timed`]: `sim::run` with the
//! step's stopwatch in its diagnostics, [`crate::control::StageClock`]), the runs restarted
//! with the next noise seed whenever one ends. For the `proposed` law the stages are those of
//! the paper's pipeline: tracking, the per-plane DLTs, the per-plane errors and areas, the
//! weights, the motion (fusion, subspace, decomposition, joint refinement), the control law,
//! the integration; for the other laws the law is one stage. The loop's throughput (`sim::run`
//! without logs or clock, metrics included) is measured separately, and with `logs` the same
//! loop writing its full logs.

use crate::control::{make_controller, LawKind, Stage, StageRow};
use crate::scene::Scene;
use crate::sim::{self, NoRecorder};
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
    /// Set (Ctrl-C) to stop: the run under way ends at its step, no other starts, and the
    /// temporary logs are removed ([`bench`] then reports what was timed).
    pub interrupt: Option<&'static std::sync::atomic::AtomicBool>,
}

impl Default for BenchOptions {
    fn default() -> Self {
        Self {
            steps: 20_000,
            warmup: 500,
            loop_steps: 20_000,
            logs: false,
            interrupt: None,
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

/// A reported stage of a step: its name, what it does, and the [`Stage`]s it sums.
pub type ReportedStage = (&'static str, &'static str, &'static [Stage]);

/// The stages of the proposed law's step, in order (its control with the law's remainder).
pub const PROPOSED_STAGES: [ReportedStage; 7] = [
    (
        "measure",
        "project, visibility, occlusion, noise and drift of every feature",
        &[Stage::Render, Stage::Measure],
    ),
    (
        "dlts",
        "per plane: correspondences, DLT, scale, sign and determinant of H_i",
        &[Stage::Dlts],
    ),
    (
        "plane-measures",
        "per plane: reprojection error, border distance, hull area and its rate",
        &[Stage::PlaneMeasures],
    ),
    (
        "weights",
        "basis selection, the three weights, low-pass",
        &[Stage::Weights],
    ),
    (
        "motion",
        "fusion H_res, subspace or decomposition, joint refinement",
        &[Stage::Motion],
    ),
    (
        "control",
        "reference point, depth, the twist (eqs. 4-9)",
        &[Stage::Control, Stage::Law],
    ),
    ("integrate", "wTc <- wTc exp(dt xi)", &[Stage::Integrate]),
];

/// The stages of any other law's step: its whole computation is one.
pub const LAW_STAGES: [ReportedStage; 3] = [
    PROPOSED_STAGES[0],
    (
        "law",
        "the law's whole computation, vision included",
        &[
            Stage::Dlts,
            Stage::PlaneMeasures,
            Stage::Weights,
            Stage::Motion,
            Stage::Control,
            Stage::Law,
        ],
    ),
    PROPOSED_STAGES[6],
];

/// The sensor's stages on images (`[sensor] kind = "klt"` or `"esm"`), in place of `measure`.
pub const IMAGE_STAGES: [ReportedStage; 2] = [
    (
        "render",
        "the image of the textured planes, its photometric effects",
        &[Stage::Render],
    ),
    (
        "track",
        "the tracker: Lucas-Kanade forward and back of every track (klt) or each plane's \
         alignment (esm), visibility of every feature",
        &[Stage::Measure],
    ),
];

/// The stages reported for `law` on a scene whose sensor is on images (`images`) or not: the
/// law's table, its `measure` split into [`IMAGE_STAGES`] on images.
pub fn reported_stages(law: LawKind, images: bool) -> Vec<ReportedStage> {
    let table: &[ReportedStage] = if law == LawKind::Proposed {
        &PROPOSED_STAGES
    } else {
        &LAW_STAGES
    };
    if images {
        IMAGE_STAGES.iter().chain(&table[1..]).copied().collect()
    } else {
        table.to_vec()
    }
}

/// The timed rows of `steps` steps of `law`'s closed loop on `scene`: [`sim::run_timed`],
/// the loop users run, its runs restarted with the next noise seed whenever one ends
/// (converged, last step, failed). Returns the rows and the runs started.
pub fn step_times(scene: &Scene, law: LawKind, steps: usize) -> (Vec<StageRow>, u64) {
    step_times_until(scene, law, steps, None)
}

/// [`step_times`], starting no run once `interrupt` is set.
fn step_times_until(
    scene: &Scene,
    law: LawKind,
    steps: usize,
    interrupt: Option<&std::sync::atomic::AtomicBool>,
) -> (Vec<StageRow>, u64) {
    let mut times = Vec::with_capacity(steps.max(1));
    let mut runs = 0u64;
    while times.len() < steps.max(1)
        && !interrupt.is_some_and(|i| i.load(std::sync::atomic::Ordering::Relaxed))
    {
        let mut s = scene.clone();
        s.noise.seed = s.noise.seed.wrapping_add(runs);
        let mut c = make_controller(law, &s.setup());
        let before = times.len();
        let ran = sim::run_timed(&s, c.as_mut(), &mut NoRecorder, &mut times);
        runs += 1;
        // A run that cannot step (an error, or not a row) would loop for ever.
        if ran.is_err() || times.len() == before {
            break;
        }
    }
    (times, runs)
}

/// Times the stages of `law` on `scene`.
pub fn bench(scene: &Scene, law: LawKind, options: &BenchOptions) -> BenchReport {
    let images = scene.on_images();
    let stages = reported_stages(law, images);
    let (rows, runs) = step_times_until(
        scene,
        law,
        options.warmup + options.steps,
        options.interrupt,
    );
    let timed = &rows[options.warmup.min(rows.len())..];
    let column = |parts: &[Stage]| -> Vec<u64> {
        timed
            .iter()
            .map(|row| parts.iter().map(|p| row[p.index()]).sum())
            .collect()
    };
    let per_step: Vec<u64> = timed.iter().map(|row| row.iter().sum()).collect();
    let (loop_ns, loop_rate, full_logs, full_logs_overhead) = if options.logs {
        // The machine's pace drifts between one run and the next: bare and logged loops run
        // in turns, and the overhead is the median of each pair's.
        let pairs: Vec<(f64, f64)> = (0..LOG_ROUNDS)
            .map(|_| {
                let bare = time_loop(scene, law, options, false).0;
                (bare, time_loop(scene, law, options, true).0)
            })
            .collect();
        let bare = median(pairs.iter().map(|p| p.0).collect());
        let logged = median(pairs.iter().map(|p| p.1).collect());
        let overhead = median(pairs.iter().map(|p| p.1 / p.0 - 1.0).collect());
        (bare, 1e9 / bare, Some(logged), Some(overhead))
    } else {
        let (ns, rate) = time_loop(scene, law, options, false);
        (ns, rate, None, None)
    };
    BenchReport {
        scene: scene.name.clone(),
        law: law.name(),
        planes: scene.planes.len(),
        features: scene.features.len(),
        steps: timed.len(),
        runs,
        stages: stages
            .iter()
            .map(|(stage, what, parts)| summarize(stage, what, column(parts)))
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
fn time_loop(scene: &Scene, law: LawKind, options: &BenchOptions, logs: bool) -> (f64, f64) {
    let steps = options.loop_steps;
    let interrupted = || {
        options
            .interrupt
            .is_some_and(|i| i.load(std::sync::atomic::Ordering::Relaxed))
    };
    static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let scratch = std::env::temp_dir().join(format!("servo-bench-{}-{call}", std::process::id()));
    let (mut done, mut restart) = (0usize, 0u64);
    let start = Instant::now();
    while done < steps.max(1) && !interrupted() {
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
            crate::experiment::run(&s, law, &opts, options.interrupt).map(|r| r.summary.steps)
        } else {
            let mut c = make_controller(law, &s.setup());
            sim::run(&s, c.as_mut(), &mut NoRecorder, options.interrupt).map(|o| o.steps)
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
