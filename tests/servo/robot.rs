//! `[robot]`: latency, lag and limits of the arm, against their theory.

use crate::common;
use servo::sim::{Recorder, StepRecord};

/// Every row's translation error, and its executed and commanded twists.
#[derive(Default)]
struct Rows {
    errors: Vec<f64>,
    executed: Vec<servo::geometry::Twist>,
    commanded: Vec<servo::geometry::Twist>,
}

impl Recorder for Rows {
    fn record(&mut self, rec: &StepRecord) -> std::io::Result<()> {
        self.errors.push(rec.errors.translation);
        self.executed.push(*rec.twist);
        self.commanded.push(*rec.commanded);
        Ok(())
    }
}

fn run(robot: &str, gain: f64, steps: u32) -> (servo::sim::Outcome, Rows) {
    let text = common::scene_text(
        "position = [0.02, -0.01, 0.03]",
        &format!(
            "[control]\nlaw = \"pbvs-oracle\"\ndt = 0.04\ngain = {gain}\nmax_steps = {steps}\n\
             [stop]\ntranslation = 0.0\n[robot]\n{robot}\n"
        ),
    );
    let scene = common::parse(&text);
    let mut law = servo::control::make_controller(scene.control().law, &scene.setup());
    let mut rows = Rows::default();
    let out = servo::sim::run(&scene, law.as_mut(), &mut rows, None).unwrap();
    (out, rows)
}

/// The oracle 3D law from a pure translation under a pure delay of `d` control periods: its
/// error obeys `e_k+1 = e_k - g e_k-d`, `g = lambda dt`, stable exactly when
/// `g < 2 sin(pi / (2 (2d + 1)))`. With the gain 2% below that bound the error falls (by 10 or
/// more over 3000 steps), 2% above it it grows, for `d` = 1, 2, 3.
#[test]
fn a_delayed_oracle_is_stable_exactly_below_the_theoretical_gain() {
    let dt = 0.04;
    for d in 1..=3u32 {
        let bound = 2.0 * (std::f64::consts::PI / (2.0 * (2 * d + 1) as f64)).sin() / dt;
        for (factor, stable) in [(0.98, true), (1.02, false)] {
            let (_, rows) = run(&format!("latency_steps = {d}"), bound * factor, 3000);
            let first = rows.errors[..50].iter().cloned().fold(0.0, f64::max);
            let last = rows.errors[rows.errors.len() - 50..]
                .iter()
                .cloned()
                .fold(0.0, f64::max);
            if stable {
                assert!(
                    last < first / 10.0,
                    "d = {d}, gain {factor} x bound: {first} -> {last}"
                );
            } else {
                assert!(
                    last > first,
                    "d = {d}, gain {factor} x bound: {first} -> {last}"
                );
            }
        }
    }
}

/// In the loop, the executed twist is the command `d` steps late, and the law's commands are
/// logged beside it.
#[test]
fn the_loop_executes_the_command_of_latency_steps_ago() {
    let (_, rows) = run("latency_steps = 2", 0.5, 30);
    for k in 0..rows.executed.len() - 1 {
        let want = if k < 2 {
            servo::geometry::Twist::zeros()
        } else {
            rows.commanded[k - 2]
        };
        assert_eq!(rows.executed[k], want, "step {k}");
    }
}

/// Without `[robot]` the executed twist is the commanded one; with it `steps.csv` adds the
/// commanded twist's columns.
#[test]
fn steps_csv_holds_the_commanded_twist_with_a_robot() {
    let tmp = tempfile::tempdir().unwrap();
    let text = common::scene_text(
        "position = [0.02, -0.01, 0.03]",
        "[robot]\ntime_constant_s = 0.2\n",
    );
    let scene = common::parse(&text);
    let out = tmp.path().join("run");
    servo::experiment::run(
        &scene,
        servo::control::LawKind::PbvsOracle,
        &common::run_options(out.clone()),
        None,
    )
    .unwrap();
    let csv = std::fs::read_to_string(out.join("steps.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(
        header[header.len() - 6..],
        ["vx_cmd", "vy_cmd", "vz_cmd", "wx_cmd", "wy_cmd", "wz_cmd"]
    );
    let row: Vec<f64> = lines
        .nth(3)
        .unwrap()
        .split(',')
        .filter_map(|c| c.parse().ok())
        .collect();
    let vx = header.iter().position(|&h| h == "vx").unwrap();
    let cmd = header.len() - 6;
    // The lag: the executed speed trails the command.
    assert!(
        row[vx].abs() < row[cmd].abs(),
        "{} vs {}",
        row[vx],
        row[cmd]
    );
}

#[test]
fn a_broken_robot_table_gives_its_located_error() {
    for (table, want) in [
        (
            "latency_steps = 5000",
            "robot.latency_steps: at most 1000 control periods, got 5000",
        ),
        (
            "time_constant_s = -0.1",
            "robot.time_constant_s: must be zero or positive, got -0.1",
        ),
        (
            "linear_speed_limit = 0.0",
            "robot.linear_speed_limit: must be positive, got 0",
        ),
        (
            "camera_every = 0",
            "robot.camera_every: a whole number of control periods from 1 to 1000, got 0",
        ),
        ("latency = 2", "unknown field `latency`"),
    ] {
        let text = common::scene_text(
            "position = [0.1, 0.0, -0.3]",
            &format!("[robot]\n{table}\n"),
        );
        let err = common::refusal(&text);
        assert!(err.contains(want), "{table}: {err}");
    }
}

/// A new image every `m` control periods, the twist held in between: the oracle 3D law from a
/// pure translation then obeys `e_n+m = (1 - m g) e_n` from image to image (`g = lambda dt`),
/// stable exactly below `g = 2 / m`; within a block of `m` periods the command is the one of
/// the block's image.
#[test]
fn a_slow_camera_holds_the_twist_between_images() {
    let dt = 0.04;
    for m in [2usize, 3, 5] {
        let g = 0.3 / m as f64;
        let (_, rows) = run(&format!("camera_every = {m}"), g / dt, 60);
        for n in (0..rows.errors.len() - m).step_by(m) {
            let ratio = rows.errors[n + m] / rows.errors[n];
            assert!(
                (ratio - (1.0 - m as f64 * g)).abs() < 1e-9,
                "m = {m}, image at {n}: {ratio}"
            );
            for j in 1..m {
                assert_eq!(
                    rows.commanded[n + j],
                    rows.commanded[n],
                    "m = {m}, step {}",
                    n + j
                );
            }
        }
        let bound = 2.0 / m as f64 / dt;
        for (factor, stable) in [(0.98, true), (1.02, false)] {
            let (_, rows) = run(&format!("camera_every = {m}"), bound * factor, 3000);
            let (first, last) = (rows.errors[0], *rows.errors.last().unwrap());
            assert_eq!(
                last < first / 10.0,
                stable,
                "m = {m}, {factor} x bound: {first} -> {last}"
            );
        }
    }
}

/// The delay's stability boundary found by a batch, as a researcher would: for `d` = 1, 2, 3,
/// `servo batch` of the oracle 3D law under `latency_steps = d`, the gain drawn per run
/// (`[batch.vary] gain`) within 10% of the theoretical bound `2 sin(pi / (2 (2d + 1))) / dt`;
/// a run is stable when its final error is below its start's distance after 3000 steps. The
/// boundary between the largest stable and the smallest unstable gain is the theory's within
/// 2%.
#[test]
fn a_gain_sweep_in_a_batch_finds_the_delay_boundary() {
    let dt = 0.04;
    let tmp = tempfile::tempdir().unwrap();
    for d in 1..=3u32 {
        let bound = 2.0 * (std::f64::consts::PI / (2.0 * (2 * d + 1) as f64)).sin() / dt;
        let scene = common::parse(&common::scene_text(
            "position = [0.02, -0.01, 0.03]",
            &format!(
                "[control]\nlaw = \"pbvs-oracle\"\ndt = {dt}\nmax_steps = 3000\n\
                 [stop]\ntranslation = 0.0\n[robot]\nlatency_steps = {d}\n\
                 [batch]\nposition_box = [0.03, 0.03, 0.03]\nmax_rotation_deg = 0.0\n\
                 [batch.vary]\ngain = [{}, {}]\n",
                0.9 * bound,
                1.1 * bound
            ),
        ));
        let out = tmp.path().join(format!("d{d}"));
        servo::batch::run_batch(
            &scene,
            &servo::batch::BatchOptions {
                runs: 60,
                laws: vec![servo::control::LawKind::PbvsOracle.into()],
                ..common::batch_options(out.clone())
            },
            None,
        )
        .unwrap();
        let rows = servo::batch::read_runs(&out.join("runs.csv")).unwrap();
        assert_eq!(rows.len(), 60);
        let (mut stable, mut unstable) = (0.0f64, f64::INFINITY);
        for r in &rows {
            let gain = r.varied[0].1;
            let start = r.metric(servo::log::Metric::StraightDistance).unwrap();
            let settled = r
                .metric(servo::log::Metric::ErrT)
                .is_some_and(|e| e < start);
            if settled {
                stable = stable.max(gain);
            } else {
                unstable = unstable.min(gain);
            }
        }
        assert!(
            stable < unstable,
            "d = {d}: stable up to {stable}, unstable from {unstable}"
        );
        let found = 0.5 * (stable + unstable);
        assert!(
            (found / bound - 1.0).abs() < 0.02,
            "d = {d}: boundary {found} against {bound}"
        );
    }
}
