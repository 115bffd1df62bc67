//! The servo step allocates nothing after the first steps: a counting global allocator
//! watches the closed loop of every law (no logs) on the shipped scenes.

use crate::common;

use servo::control::{make_controller, LawKind};
use servo::sim::{self, Recorder, StepRecord};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// Counts the allocations and reallocations of each thread (the test harness's own threads
/// allocate while a test runs; only the thread running the loop is of interest).
struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    // `try_with`: no panic while the thread's locals are being destroyed.
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

/// This thread's allocations so far.
fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The allocation count after each recorded step, and its number of events.
struct Snapshots(Vec<(u64, usize)>);

impl Recorder for Snapshots {
    fn record(&mut self, rec: &StepRecord) -> std::io::Result<()> {
        self.0.push((allocations(), rec.events.len()));
        Ok(())
    }
}

/// Runs `law` on `scene` for 400 steps; returns the allocations of steps 1 to the last but one
/// (the final row carries the stop reason, formatted once) that had no event, those of steps
/// with events beyond one per event, and the steps run.
fn allocations_per_run(scene: &str, law: LawKind) -> (u64, u64, usize) {
    allocations_with(scene, law, "", 1)
}

/// [`allocations_per_run`] of the scene with `toml` written over it, from step `first` on.
fn allocations_with(scene: &str, law: LawKind, toml: &str, first: usize) -> (u64, u64, usize) {
    // Every max_steps run (no stop threshold).
    let s = common::shipped(scene)
        .with(&format!(
            "[stop]\ntranslation = 0.0\n[control]\nmax_steps = 400\n{toml}"
        ))
        .unwrap();
    let mut c = make_controller(law, &s.setup());
    let mut snaps = Snapshots(Vec::with_capacity(1000));
    let out = sim::run(&s, c.as_mut(), &mut snaps, None).unwrap();
    let n = snaps.0.len();
    assert!(
        n > 10,
        "{law} on {scene}: only {n} steps ({:?})",
        out.status
    );
    let (mut quiet, mut beyond_events) = (0, 0);
    for k in first..n - 1 {
        let (added, events) = (snaps.0[k].0 - snaps.0[k - 1].0, snaps.0[k].1 as u64);
        if events == 0 {
            quiet += added;
        } else {
            beyond_events += added.saturating_sub(events);
        }
    }
    (quiet, beyond_events, n)
}

#[test]
fn the_servo_step_allocates_nothing_after_the_first() {
    let mut report = Vec::new();
    let scenes = [
        "four-planes.toml",
        "four-planes-lens.toml", // every measurement corrected for the lens
        "paper-fig3.toml",
        "paper-fig4.toml",
        "planar.toml",
    ];
    // Virtual parallax needs parallax off its virtual plane, with features that stay in view:
    // the other scenes end it within a few steps. Fig. 3 switches triplets on the way.
    let parallax_scenes = ["paper-fig3.toml", "paper-fig5.toml"];
    for law in LawKind::ALL {
        let scenes = match law {
            LawKind::VirtualParallax => &parallax_scenes[..],
            _ => &scenes[..],
        };
        for &scene in scenes {
            let (quiet, beyond, steps) = allocations_per_run(scene, law);
            report.push(format!(
                "{scene} {law}: {steps} steps, {quiet} allocations in steps without events, \
                 {beyond} beyond one per event"
            ));
            assert!(quiet == 0 && beyond == 0, "{}", report.join("\n"));
        }
    }
    // The filtered estimator: fixed-size matrices, its buffers made at the first steps.
    for scene in ["four-planes.toml", "paper-fig4.toml"] {
        let (quiet, beyond, steps) = allocations_with(
            scene,
            LawKind::Proposed,
            "[vision]\nestimator = \"filtered\"",
            1,
        );
        report.push(format!(
            "{scene} proposed filtered: {steps} steps, {quiet} + {beyond}"
        ));
        assert!(quiet == 0 && beyond == 0, "{}", report.join("\n"));
    }
    // The ESM tracker on images: its templates made at the goal image, its buffers at start.
    let (quiet, beyond, steps) = allocations_with("paper-fig4-esm.toml", LawKind::Proposed, "", 1);
    report.push(format!(
        "paper-fig4-esm proposed: {steps} steps, {quiet} + {beyond}"
    ));
    assert!(quiet == 0 && beyond == 0, "{}", report.join("\n"));
    // The Lucas-Kanade tracker: the optical-flow-lk crate makes its pyramids' and gradients'
    // buffers at its first tracking call (step 1), and keeps them.
    let (quiet, beyond, steps) =
        allocations_with("paper-fig4-images.toml", LawKind::Proposed, "", 2);
    report.push(format!(
        "paper-fig4-images proposed: {steps} steps, {quiet} + {beyond} from step 2"
    ));
    assert!(quiet == 0 && beyond == 0, "{}", report.join("\n"));
    println!("{}", report.join("\n"));
}

/// Counts this thread's allocations in `record` of the wrapped recorder.
struct Watched<R> {
    inner: R,
    /// Per step: allocations during `record`, and the step's events.
    steps: Vec<(u64, usize)>,
}

impl<R: Recorder> Recorder for Watched<R> {
    fn record(&mut self, rec: &StepRecord) -> std::io::Result<()> {
        let before = allocations();
        self.inner.record(rec)?;
        self.steps.push((allocations() - before, rec.events.len()));
        Ok(())
    }
}

/// With full logs the loop's thread only copies each step into buffers made at the start, which
/// come back from the writer thread: it allocates nothing (but a copy of each event's text),
/// except once: the first time a thread waits on a channel, the standard library makes its
/// wait context (two allocations, kept for the thread's life).
#[test]
fn handing_steps_to_the_log_writer_allocates_nothing() {
    let s = common::shipped("four-planes.toml")
        .with("[stop]\ntranslation = 0.0\n[control]\nmax_steps = 1200")
        .unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let before = allocations();
    let log = servo::log::RunLog::create(tmp.path(), &s, "proposed", &Default::default()).unwrap();
    assert!(
        allocations() > before,
        "the buffers are made here: the count works"
    );
    let mut watched = Watched {
        inner: log,
        steps: Vec::with_capacity(2000),
    };
    let mut c = make_controller(LawKind::Proposed, &s.setup());
    let out = sim::run(&s, c.as_mut(), &mut watched, None).unwrap();
    let n = watched.steps.len();
    assert_eq!(n, 1200, "{:?}", out.status);
    let allocating: Vec<_> = watched
        .steps
        .iter()
        .enumerate()
        .filter(|(_, &(added, events))| added > events as u64)
        .map(|(k, &(added, events))| (k, added - events as u64))
        .collect();
    let first_wait = allocating.len() == 1 && allocating[0].1 <= 2;
    assert!(
        allocating.is_empty() || first_wait,
        "steps that allocated (step, allocations beyond one per event): {allocating:?}"
    );
    let reconstruction = c.reconstruction();
    watched
        .inner
        .finish(
            &s,
            reconstruction,
            foxglove::schemas::log::Level::Info,
            "done".into(),
        )
        .unwrap();
    assert!(tmp.path().join("features.csv").metadata().unwrap().len() > 1_000_000);
}
