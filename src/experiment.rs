//! One run of a scene with one law, end to end: controller, loop, logs in an atomic folder.

use crate::control::{make_controller, Controller, LawKind};
use crate::log::{Kind, LogOptions, OutputDir, RunLog, Summary};
use crate::scene::Scene;
use crate::sim::{self, Recorder, Status, StepRecord};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// How to run and where to write.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Output folder; default `runs/<scene>/<law>`.
    pub out: Option<PathBuf>,
    /// Replace an existing output folder.
    pub force: bool,
    /// Show a progress bar (only drawn on a terminal, for runs longer than a second).
    pub progress: bool,
    /// What the logs hold (compression, rendered images, thinning).
    pub logs: LogOptions,
}

/// A finished run: its summary and where its logs are.
#[derive(Debug, Clone)]
pub struct RunReport {
    /// The run's `summary.json`.
    pub summary: Summary,
    /// The run folder.
    pub dir: PathBuf,
}

/// The default output folder of a run of the law named `law`: `runs/<scene>/<law>`.
pub fn default_out(scene: &Scene, law: &str) -> PathBuf {
    Path::new("runs").join(&scene.name).join(law)
}

/// A progress bar that appears only after a second, and only on a terminal.
struct Progress<'a> {
    inner: &'a mut dyn Recorder,
    bar: Option<ProgressBar>,
    started: Instant,
    total: u64,
}

impl Recorder for Progress<'_> {
    fn record(&mut self, rec: &StepRecord) -> std::io::Result<()> {
        self.inner.record(rec)?;
        if rec.step.is_multiple_of(32) && self.started.elapsed() > Duration::from_secs(1) {
            let total = self.total;
            let bar = self.bar.get_or_insert_with(|| {
                let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
                bar.set_style(
                    ProgressStyle::with_template(
                        "{bar:40} {pos}/{len} steps  {per_sec}  eta {eta}  {msg}",
                    )
                    .expect("valid template"),
                );
                bar
            });
            bar.set_position(rec.step as u64);
            bar.set_message(format!(
                "err {:.4} m {:.3} deg",
                rec.errors.translation, rec.errors.rotation_deg
            ));
        }
        Ok(())
    }
}

/// Runs `scene` with `law` and writes its logs. The folder appears complete or not at all; a
/// run that ends badly (lost, diverged, max_steps, interrupted) still writes every file.
pub fn run(
    scene: &Scene,
    law: LawKind,
    opts: &RunOptions,
    interrupt: Option<&AtomicBool>,
) -> std::io::Result<RunReport> {
    let mut controller = make_controller(law, &scene.setup());
    run_controller(scene, law.name(), controller.as_mut(), opts, interrupt)
}

/// [`run`] with a law built elsewhere (a Python law), named `law` in the logs and the default
/// output folder.
pub fn run_controller(
    scene: &Scene,
    law: &str,
    controller: &mut dyn Controller,
    opts: &RunOptions,
    interrupt: Option<&AtomicBool>,
) -> std::io::Result<RunReport> {
    let target = opts.out.clone().unwrap_or_else(|| default_out(scene, law));
    let dir = OutputDir::create(&target, opts.force, Kind::Run)?;
    let mut log = RunLog::create(&dir.file(""), scene, law, &opts.logs)?;
    let show = opts.progress && std::io::stderr().is_terminal();
    let outcome = {
        let mut progress = Progress {
            inner: &mut log,
            bar: None,
            started: Instant::now(),
            total: scene.control.max_steps as u64,
        };
        let out = sim::run(
            scene,
            controller,
            if show { &mut progress } else { progress.inner },
            interrupt,
        )?;
        if let Some(bar) = progress.bar {
            bar.finish_and_clear();
        }
        out
    };
    let reconstruction = controller.reconstruction();
    let summary = Summary::new(scene, law, &outcome, &reconstruction);
    let level = match outcome.status {
        Status::Converged => foxglove::schemas::log::Level::Info,
        Status::MaxSteps | Status::Interrupted => foxglove::schemas::log::Level::Warning,
        Status::Lost | Status::Diverged | Status::Unsupported | Status::Error => {
            foxglove::schemas::log::Level::Error
        }
    };
    let ending = format!("{}: {}", outcome.status.name(), outcome.reason);
    log.finish(scene, reconstruction, level, ending)?;
    crate::log::create_new(&dir.file("summary.json"))?.write_all(summary.to_json().as_bytes())?;
    // The scene as read (the run's start may differ: batches draw it; summary.json has it).
    crate::log::create_new(&dir.file("scene.toml"))?.write_all(scene.source.as_bytes())?;
    crate::log::create_new(&dir.file("foxglove-layout.json"))?
        .write_all(crate::log::layout::for_scene(scene).as_bytes())?;
    let dir = dir.commit()?;
    Ok(RunReport { summary, dir })
}
