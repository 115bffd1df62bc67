//! The `pbvs-oracle` law in the closed loop, noise-free: it is the reference every other law is
//! judged against, so its path must be exactly what the 3D law promises.

use crate::common;

use servo::control::{make_controller, LawKind};
use servo::scene::Scene;
use servo::sim::{self, Recorder, Status, StepRecord};

/// Records camera centres and errors.
#[derive(Default)]
struct Trace {
    centres: Vec<nalgebra::Vector3<f64>>,
    err_t: Vec<f64>,
    err_r: Vec<f64>,
}

impl Recorder for Trace {
    fn record(&mut self, rec: &StepRecord) -> std::io::Result<()> {
        self.centres.push(rec.world_from_camera.translation.vector);
        self.err_t.push(rec.errors.translation);
        self.err_r.push(rec.errors.rotation_deg);
        Ok(())
    }
}

fn run(scene: &Scene) -> (sim::Outcome, Trace) {
    let mut c = make_controller(LawKind::PbvsOracle, &scene.setup());
    let mut trace = Trace::default();
    let out = sim::run(scene, c.as_mut(), &mut trace, None).unwrap();
    (out, trace)
}

/// Largest distance of the path from the segment start -> goal, relative to its length.
fn relative_deviation(trace: &Trace, scene: &Scene) -> f64 {
    let a = trace.centres[0];
    let b = scene.world_from_goal().translation.vector;
    let len = (b - a).norm();
    let dir = (b - a) / len;
    trace
        .centres
        .iter()
        .map(|c| {
            let d = c - a;
            (d - dir * d.dot(&dir)).norm()
        })
        .fold(0.0, f64::max)
        / len
}

const STARTS: [&str; 5] = [
    "position = [0.25, -0.15, -0.4]\ntheta_u_deg = [10.0, -15.0, 35.0]",
    "position = [-0.2, 0.1, -0.3]\ntheta_u_deg = [-5.0, 20.0, -60.0]",
    "position = [0.1, 0.1, 0.3]\ntheta_u_deg = [0.0, 0.0, 90.0]",
    "position = [0.0, -0.2, -0.6]\nlook_at = [0.0, 0.0, 1.0]",
    "position = [0.3, 0.0, 0.0]\ntheta_u_deg = [0.0, -12.0, 0.0]",
];

#[test]
fn converges_from_several_starts_with_monotone_errors() {
    for start in STARTS {
        let scene = common::parse(&common::scene_text(start, ""));
        let (out, trace) = run(&scene);
        assert_eq!(out.status, Status::Converged, "{start}: {}", out.reason);
        assert!(out.final_errors.translation < 1e-3 && out.final_errors.rotation_deg < 0.1);
        // Exponential decay: every step strictly reduces both errors.
        for w in trace.err_t.windows(2) {
            assert!(
                w[1] < w[0],
                "{start}: translation error rose {} -> {}",
                w[0],
                w[1]
            );
        }
        for w in trace.err_r.windows(2) {
            assert!(
                w[1] < w[0] || w[0] < 1e-12,
                "{start}: rotation error rose {} -> {}",
                w[0],
                w[1]
            );
        }
    }
}

#[test]
fn pure_translation_gives_a_straight_path() {
    for p in [
        "[0.25, -0.15, -0.4]",
        "[-0.3, 0.2, 0.2]",
        "[0.0, 0.0, -0.7]",
    ] {
        let scene = common::parse(&common::scene_text(&format!("position = {p}"), ""));
        let (out, trace) = run(&scene);
        assert_eq!(out.status, Status::Converged);
        let dev = relative_deviation(&trace, &scene);
        assert!(
            dev < 1e-9,
            "start {p}: deviation {dev:e} of the path length"
        );
    }
}

#[test]
fn with_rotation_the_deviation_is_first_order_in_dt() {
    let start = "position = [0.25, -0.15, -0.4]\ntheta_u_deg = [10.0, -15.0, 35.0]";
    let dev = |dt: f64| {
        let text = common::scene_text(start, &format!("[control]\ndt = {dt}\nmax_steps = 20000"));
        let scene = common::parse(&text);
        let (out, trace) = run(&scene);
        assert_eq!(out.status, Status::Converged);
        relative_deviation(&trace, &scene)
    };
    let (d1, d2, d3) = (dev(0.08), dev(0.04), dev(0.02));
    assert!(
        d1 > 1e-6,
        "rotation must bend the path within a step: {d1:e}"
    );
    for (a, b) in [(d1, d2), (d2, d3)] {
        let ratio = a / b;
        assert!(
            (1.8..2.2).contains(&ratio),
            "halving dt should halve the deviation: {a:e} / {b:e} = {ratio}"
        );
    }
}
