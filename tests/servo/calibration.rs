//! `[calibration]`: the camera the laws believe in against the true one, and the camera's
//! mounting on the frame the laws command.

use crate::common;
use nalgebra::{UnitQuaternion, Vector3};
use servo::control::{ControlError, Controller, Diagnostics, Observation};
use servo::geometry::{Pose, Twist};
use servo::vision::Pipeline;
use servo::world::{Frame, Sensor, SyntheticTracker};

fn with(table: &str) -> String {
    common::scene_text("position = [0.1, 0.0, -0.3]", "") + "\n[calibration]\n" + table + "\n"
}

/// Without `[calibration]` the belief is the truth and the camera is the commanded frame.
#[test]
fn without_calibration_the_belief_is_the_truth() {
    let scene = common::parse(&common::scene_text("position = [0.1, 0.0, -0.3]", ""));
    assert_eq!(**scene.believed_camera(), **scene.true_camera());
    assert!(scene.hand_eye().is_none());
}

/// The believed intrinsics, by value or by error; the truth unchanged.
#[test]
fn the_believed_camera_is_set_by_values_or_errors() {
    let s = common::parse(&with("fx_error = 0.2\ncy_error = -30.0\nfy = 700.0"));
    let (b, t) = (**s.believed_camera(), **s.true_camera());
    assert_eq!((t.fx, t.fy, t.cx, t.cy), (800.0, 800.0, 320.0, 240.0));
    assert!((b.fx - 960.0).abs() < 1e-12, "{}", b.fx);
    assert_eq!((b.fy, b.cx, b.cy), (700.0, 320.0, 210.0));
    assert_eq!((b.width, b.height), (t.width, t.height));
}

#[test]
fn a_broken_calibration_gives_its_located_error() {
    for (table, want) in [
        (
            "fx = 800.0\nfx_error = 0.1",
            "calibration.fx_error: give either fx or fx_error, not both",
        ),
        (
            "fx_error = -1.5",
            "calibration.fx: the believed fx must be positive, got -400",
        ),
        (
            "cx_error = nan",
            "calibration.cx_error: expected a finite number, got NaN",
        ),
        (
            "hand_eye = { translation = [0.0, inf, 0.0] }",
            "calibration.hand_eye.translation[1]: expected a finite number, got inf",
        ),
        ("fxx = 1.0", "unknown field `fxx`"),
    ] {
        let got = common::refusal(&with(table));
        assert!(got.contains(want), "{table}: {got}");
    }
}

/// The vision pipeline sees the pixels through the believed camera: its normalised points are
/// `K_believed^-1` of the measured pixels, not the true camera's.
#[test]
fn the_pipeline_normalises_with_the_believed_camera() {
    let s = common::parse(&with("fx_error = 0.25\ncx_error = 40.0"));
    let world = s.world();
    let mut sensor = SyntheticTracker::new(s.noise(), world.features().len());
    let goal_px = sensor.goal_image(&world, s.world_from_goal());
    let mut frame = Frame::with_features(world.features().len());
    sensor.measure(&world, s.world_from_start(), &mut frame);
    let mut pipeline = Pipeline::new(s.vision(), *s.believed_camera(), s.plane_labels(), None);
    let step = pipeline.update(&frame.measured, &goal_px, s.control().dt);
    let (b, t) = (**s.believed_camera(), **s.true_camera());
    let mut checked = 0;
    for (i, label) in s.plane_labels().iter().enumerate() {
        let (cur, _) = step.planes().correspondences(i);
        let seen: Vec<_> = label
            .features
            .clone()
            .filter_map(|f| frame.measured.px[f].filter(|_| goal_px[f].is_some()))
            .collect();
        assert_eq!(cur.len(), seen.len(), "plane {i}");
        for (n, px) in cur.iter().zip(&seen) {
            let want = ((px.x - b.cx) / b.fx, (px.y - b.cy) / b.fy);
            assert!((n.x - want.0).abs() < 1e-15 && (n.y - want.1).abs() < 1e-15);
            let truth = t.to_normalized(px);
            assert!(
                (n.x - truth.x).abs() > 1e-3,
                "normalised with the true camera"
            );
            checked += 1;
        }
    }
    assert!(checked > 8, "{checked}");
}

/// A law that commands one twist, always.
struct Constant(Twist);

impl Controller for Constant {
    fn compute(&mut self, _: &Observation, _: &mut Diagnostics) -> Result<Twist, ControlError> {
        Ok(self.0)
    }
}

/// The commanded twist moves the frame the camera is mounted on: a pure rotation about that
/// frame's z axis carries a camera mounted 10 cm off its axis around a circle about the
/// frame's origin (which stays put), and turns the camera by the same rotation.
#[test]
fn a_hand_eye_offset_moves_the_camera_about_the_commanded_frame() {
    let s = common::parse(&with(
        "hand_eye = { translation = [0.1, 0.0, 0.0], theta_u_deg = [0.0, 0.0, 20.0] }",
    ))
    .with("[control]\nmax_steps = 11\n[stop]\ntranslation = 0.0")
    .unwrap();
    let x = *s.hand_eye().expect("a hand-eye offset");
    let w = 0.5;
    let mut law = Constant(Twist::rotation(Vector3::new(0.0, 0.0, w)));
    let mut poses = Poses(Vec::new());
    servo::sim::run(&s, &mut law, &mut poses, None).unwrap();
    // The commanded frame at the start: world_from_tool = world_from_camera * camera_from_tool.
    let world_from_tool: Pose = s.world_from_start() * x.inverse();
    let dt = s.control().dt;
    assert!(poses.0.len() >= 10);
    for (k, p) in poses.0.iter().enumerate() {
        let turn = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, w * dt * k as f64));
        let tool = Pose::from_parts(world_from_tool.translation, world_from_tool.rotation * turn);
        let want = tool * x;
        let (dp, dr) = (
            (p.translation.vector - want.translation.vector).norm(),
            p.rotation.angle_to(&want.rotation),
        );
        assert!(dp < 1e-12 && dr < 1e-12, "step {k}: {dp:e} m, {dr:e} rad");
    }
    // The camera centre moved (it is off the rotation axis) while staying 10 cm from it.
    let first = poses.0[0].translation.vector;
    let last = poses.0.last().unwrap().translation.vector;
    assert!((first - last).norm() > 0.01);
    let axis = world_from_tool.translation.vector;
    assert!(((last - axis).norm() - 0.1).abs() < 1e-12);
}

/// The camera pose of every row.
struct Poses(Vec<Pose>);

impl servo::sim::Recorder for Poses {
    fn record(&mut self, rec: &servo::sim::StepRecord) -> std::io::Result<()> {
        self.0.push(*rec.world_from_camera);
        Ok(())
    }
}
