//! `[robot]`: latency, lag and limits of the arm, against their theory.

use crate::common;
use nalgebra::Vector6;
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
        (
            "[control]\nlatency_compensation_steps = 1001",
            "control.latency_compensation_steps: at most 1000 control periods, got 1001",
        ),
        (
            "[control]\nlatency_compensation_steps = -1",
            "control.latency_compensation_steps",
        ),
    ] {
        let table = if table.starts_with('[') {
            table.to_string()
        } else {
            format!("[robot]\n{table}")
        };
        let text = common::scene_text("position = [0.1, 0.0, -0.3]", &format!("{table}\n"));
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

/// Every row's true pose and the law's command.
#[derive(Default)]
struct Poses {
    world_from_camera: Vec<servo::geometry::Pose>,
    commanded: Vec<servo::geometry::Twist>,
}

impl Recorder for Poses {
    fn record(&mut self, rec: &StepRecord) -> std::io::Result<()> {
        self.world_from_camera.push(*rec.world_from_camera);
        self.commanded.push(*rec.commanded);
        Ok(())
    }
}

/// `law` on a fronto-parallel plane 1 m ahead of the goal (`desired_depth` exact, no noise: its
/// estimate is the true pose) under a delay of `latency` periods, believing `compensation`.
fn delayed(law: &str, latency: u32, compensation: u32) -> Poses {
    let text = format!(
        r#"
name = "ahead"
{camera}
[goal]
position = [0.0, 0.0, 0.0]
[start]
position = [0.08, -0.05, -0.1]
theta_u_deg = [4.0, -6.0, 12.0]
[[plane]]
name = "wall"
vertices = [[-0.4, -0.3, 1.0], [0.4, -0.3, 1.0], [0.4, 0.3, 1.0], [-0.4, 0.3, 1.0]]
features = {{ grid = [5, 5] }}
[control]
law = "{law}"
gain = 2.0
dt = 0.04
max_steps = 40
desired_depth = 1.0
latency_compensation_steps = {compensation}
[stop]
translation = 0.0
[robot]
latency_steps = {latency}
"#,
        camera = common::CAMERA
    );
    let scene = common::parse(&text);
    let mut law = servo::control::make_controller(scene.control().law, &scene.setup());
    let mut rows = Poses::default();
    servo::sim::run(&scene, law.as_mut(), &mut rows, None).unwrap();
    rows
}

/// Latency compensation: the command of step `k` is the 3D law at the pose it will act on,
/// step `k + 2`'s (its estimate carried by the two commands in flight), to 1e-9; without it,
/// the law acts on step `k`'s pose, which differs from step `k + 2`'s by far more.
#[test]
fn with_latency_compensation_the_law_acts_on_the_pose_its_twist_will_meet() {
    let gains = servo::control::Gains { v: 2.0, w: 2.0 };
    let law_at = |pose: &servo::geometry::Pose| {
        let r = pose.rotation.to_rotation_matrix().into_inner();
        servo::control::pbvs_twist(&r, &pose.translation.vector, gains)
    };
    let compensated = delayed("pbvs", 2, 2);
    let n = compensated.commanded.len();
    assert!(n > 30, "{n} rows");
    for k in 0..n - 3 {
        let want = law_at(&compensated.world_from_camera[k + 2]);
        let got = compensated.commanded[k];
        let e = (Vector6::from(got.to_array()) - Vector6::from(want.to_array())).amax();
        assert!(e < 1e-9, "step {k}: {e}");
    }
    let plain = delayed("pbvs", 2, 0);
    let at_image = law_at(&plain.world_from_camera[5]);
    assert!(
        (Vector6::from(plain.commanded[5].to_array()) - Vector6::from(at_image.to_array())).amax()
            < 1e-9
    );
    let ahead = law_at(&plain.world_from_camera[7]);
    let gap =
        (Vector6::from(plain.commanded[5].to_array()) - Vector6::from(ahead.to_array())).amax();
    assert!(gap > 1e-3, "{gap}");
}

/// Latency compensation of the laws that read a reference point: the point and its depth are
/// carried to the camera the twist will act on, so that under a delay of `d` periods believed
/// exactly, the camera follows the undelayed run's path `d` steps late (the first `d` at
/// rest), to 1e-9 m, for 2 1/2 D and the proposed law, `d` = 1 and 3.
#[test]
fn a_compensated_delay_follows_the_undelayed_path_late() {
    for law in ["2.5d", "proposed"] {
        let undelayed = delayed(law, 0, 0);
        for d in [1usize, 3] {
            let late = delayed(law, d as u32, d as u32);
            for j in 0..30 {
                let (a, b) = (
                    &undelayed.world_from_camera[j],
                    &late.world_from_camera[j + d],
                );
                let e = (a.translation.vector - b.translation.vector).amax()
                    + a.rotation.angle_to(&b.rotation);
                assert!(e < 1e-9, "{law}, delay {d}, step {j}: {e}");
            }
            // Without compensation the path is another.
            let plain = delayed(law, d as u32, 0);
            let gap = (undelayed.world_from_camera[20].translation.vector
                - plain.world_from_camera[20 + d].translation.vector)
                .amax();
            assert!(gap > 1e-4, "{law}, delay {d}: {gap}");
        }
    }
}
