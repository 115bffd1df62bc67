//! The weights of section 3.1 in the pipeline: a plane heading into a degeneracy fades out
//! smoothly before it (the paper's Fig. 4b), and an occluded plane fades as its area shrinks.

use crate::common;

use servo::control::{make_controller, LawKind};
use servo::sim::{self, Recorder, Status, StepRecord};
use servo::vision::Pipeline;
use servo::world::{Frame, Sensor, SyntheticTracker};

/// Plane A's weight and the camera's signed distance to A's plane, step by step.
struct Trace {
    plane: usize,
    lambda: Vec<f64>,
    side: Vec<f64>,
    scene: servo::scene::Scene,
}

impl Recorder for Trace {
    fn record(&mut self, rec: &StepRecord) -> std::io::Result<()> {
        // The final row (no control computed) has no weights.
        let Some(w) = rec.weights.iter().find(|w| w.plane == self.plane) else {
            return Ok(());
        };
        self.lambda.push(w.lambda);
        let polygon = &self.scene.planes()[self.plane].polygon;
        self.side
            .push(polygon.signed_distance(&rec.world_from_camera.translation.vector));
        Ok(())
    }
}

#[test]
fn a_plane_whose_extension_the_camera_crosses_fades_out_before_the_crossing() {
    let scene = common::shipped("paper-fig3.toml");
    let mut trace = Trace {
        plane: 0,
        lambda: vec![],
        side: vec![],
        scene: scene.clone(),
    };
    let mut c = make_controller(LawKind::Proposed, &scene.setup());
    let out = sim::run(&scene, c.as_mut(), &mut trace, None).unwrap();
    assert_eq!(out.status, Status::Converged, "{}", out.reason);
    let crossing = trace
        .side
        .windows(2)
        .position(|w| w[0].signum() != w[1].signum())
        .expect("the path crosses A's plane");
    assert!(
        crossing > 10,
        "the crossing must come after the start: step {crossing}"
    );
    // Before the crossing A's weight has fallen to (nearly) nothing, without any jump.
    assert!(
        trace.lambda[crossing] < 1e-3,
        "lambda_A = {} at the crossing",
        trace.lambda[crossing]
    );
    let largest_step = trace
        .lambda
        .windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .fold(0.0, f64::max);
    assert!(
        largest_step < 0.05,
        "lambda_A changed by {largest_step} in one step"
    );
    // ...and the velocity screw stays smooth through it: its largest step-to-step change is a
    // small fraction of the initial speed.
    let speed0 = out.metrics.path_length.max(1e-9); // scale reference
    assert!(
        out.metrics.max_twist_jump < 0.02,
        "twist jump {} (path {speed0})",
        out.metrics.max_twist_jump
    );
    eprintln!(
        "paper-fig3: crossing at step {crossing}, lambda_A there {:.2e}, largest lambda step {largest_step:.4}, largest twist jump {:.4}",
        trace.lambda[crossing], out.metrics.max_twist_jump
    );
}

#[test]
fn an_occluded_plane_fades_as_its_area_shrinks() {
    // paper-fig4 with a dense plane B (12 x 12 features), so that its visible area shrinks
    // nearly continuously as the occluder sweeps over it.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper-fig4.toml");
    let text = std::fs::read_to_string(path).unwrap();
    let b_at = text.find("name = \"B\"").unwrap();
    let text = format!(
        "{}{}",
        &text[..b_at],
        text[b_at..].replacen("grid = [4, 4]", "grid = [12, 12]", 1)
    );
    let scene = common::parse(&text);
    let world = scene.world();
    let mut sensor = SyntheticTracker::new(
        servo::scene::Noise {
            pixel_sigma: 0.0,
            drift_sigma: 0.0,
            ..scene.noise()
        },
        world.features().len(),
    );
    let goal_px = sensor.goal_image(&world, scene.world_from_goal());
    let mut frame = Frame::with_features(world.features().len());
    let start = scene.world_from_goal() * nalgebra::Isometry3::translation(0.05, 0.02, -0.2);
    let mut pipeline = Pipeline::new(
        scene.vision(),
        *scene.believed_camera(),
        scene.plane_labels(),
        scene.taught().goal_normals,
    );
    let b = 1;
    let features = scene.planes()[b].features.clone();
    let (u_min, u_max) = features.clone().fold((f64::MAX, f64::MIN), |(lo, hi), f| {
        let u = world.observe(&start, f).unwrap().x;
        (lo.min(u), hi.max(u))
    });
    let mut lambdas = Vec::new();
    let steps = 40;
    for k in 0..steps {
        sensor.measure(&world, &start, &mut frame);
        // An occluder sweeps over B from its left edge: everything left of `edge` is hidden.
        let edge = u_min - 1.0 + (u_max - u_min) * 0.8 * k as f64 / steps as f64;
        for f in features.clone() {
            if frame.true_px[f].is_some_and(|p| p.x < edge) {
                frame.true_px[f] = None;
                frame.measured.px[f] = None;
            }
        }
        let step = pipeline.update(&frame.measured, &goal_px, scene.control().dt);
        step.estimate().unwrap();
        lambdas.push(step.planes().row(b).lambda);
    }
    eprintln!(
        "occluded plane B: lambda {:?}",
        lambdas
            .iter()
            .map(|l| (l * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>()
    );
    assert!(
        lambdas[steps - 1] < 0.25 * lambdas[0],
        "lambda_B {:?}",
        lambdas
    );
    // Its trend (means over 5 steps) falls throughout the sweep.
    let means: Vec<f64> = lambdas
        .chunks(5)
        .map(|c| c.iter().sum::<f64>() / c.len() as f64)
        .collect();
    for w in means.windows(2) {
        assert!(
            w[1] < w[0] || w[1] == 0.0,
            "lambda_B's trend rose while B was being hidden: {means:?}"
        );
    }
}

/// The largest share of plane `plane` in `H_res` over a run, and the run's largest twist jump.
struct Share {
    plane: usize,
    max_lambda: f64,
    max_det: f64,
}

impl Recorder for Share {
    fn record(&mut self, rec: &StepRecord) -> std::io::Result<()> {
        if let Some(w) = rec.weights.iter().find(|w| w.plane == self.plane) {
            self.max_lambda = self.max_lambda.max(w.lambda);
            if w.det.is_finite() {
                self.max_det = self.max_det.max(w.det.abs());
            }
        }
        Ok(())
    }
}

#[test]
fn a_degenerate_plane_gets_no_share_of_the_fused_homography() {
    // A third plane whose five features lie on one line: with noise its DLT is a garbage
    // matrix of huge norm (|D| ~ 0), which even a tiny weight would carry into H_res. The
    // weights reject it completely, and the run behaves as with two planes.
    let line = "[[plane]]\nname = \"L\"\nvertices = [[-0.1, 0.25, 1.0], [0.1, 0.25, 1.0], [0.1, 0.3, 1.0], [-0.1, 0.3, 1.0]]\nfeatures = { points = [[-0.08, 0.27, 1.0], [-0.04, 0.27, 1.0], [0.0, 0.27, 1.0], [0.04, 0.27, 1.0], [0.08, 0.27, 1.0]] }\n[noise]\npixel_sigma = 0.5\nseed = 3\n[stop]\ntranslation = 0.005\nrotation_deg = 0.5\n";
    let text = common::scene_text(
        "position = [0.05, -0.03, -0.15]\ntheta_u_deg = [3.0, -4.0, 8.0]",
        line,
    );
    let scene = common::parse(&text);
    let mut share = Share {
        plane: 2,
        max_lambda: 0.0,
        max_det: 0.0,
    };
    let mut c = make_controller(LawKind::Proposed, &scene.setup());
    let out = sim::run(&scene, c.as_mut(), &mut share, None).unwrap();
    assert_eq!(out.status, Status::Converged, "{}", out.reason);
    assert!(
        share.max_det < 0.05,
        "the line's |D| reached {}",
        share.max_det
    );
    assert_eq!(share.max_lambda, 0.0, "the degenerate plane entered H_res");
    assert!(
        out.metrics.max_twist_jump < 0.1,
        "twist jump {}",
        out.metrics.max_twist_jump
    );
}

/// The benchmark scene noise-free, seen from a pose that sees all four planes: its goal image
/// and that pose's frame.
struct View {
    scene: servo::scene::Scene,
    goal_px: Vec<Option<servo::geometry::Pixel>>,
    frame: Frame,
    pose: servo::geometry::Pose,
}

fn view() -> View {
    let scene = common::shipped("four-planes.toml")
        .with("[noise]\npixel_sigma = 0.0\ndrift_sigma = 0.0")
        .unwrap();
    let world = scene.world();
    let mut sensor = SyntheticTracker::new(scene.noise(), world.features().len());
    let goal_px = sensor.goal_image(&world, scene.world_from_goal());
    let mut frame = Frame::with_features(world.features().len());
    let pose = scene.world_from_goal()
        * nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(0.05, -0.03, -0.08),
            nalgebra::UnitQuaternion::from_scaled_axis(nalgebra::Vector3::new(0.03, -0.04, 0.06)),
        );
    sensor.measure(&world, &pose, &mut frame);
    View {
        scene,
        goal_px,
        frame,
        pose,
    }
}

/// A plane whose weights reject its homography at one step (its features, scrambled by 10-30
/// px, give a reprojection error far above the threshold, but its fit is valid) fades out of
/// `H_res`: its share falls by 0.05 a step, the shares sum to 1; the joint estimate leaves it
/// out at once and gives the true rotation and translation direction (noise-free). With every
/// plane rejected there is no estimate, and the error says why.
#[test]
fn a_plane_whose_weights_reject_its_homography_fades_out_and_leaves_the_joint_estimate() {
    use servo::vision::VisionError;
    let View {
        scene,
        goal_px,
        mut frame,
        pose,
    } = view();
    let dt = scene.control().dt;
    let truth = scene.world_from_goal().inverse() * pose;
    let (r_true, t_true) = (
        *truth.rotation.to_rotation_matrix().matrix(),
        truth.translation.vector,
    );
    // Offsets of 10-30 px in directions that turn with the feature index.
    let scramble = |frame: &mut Frame, plane: usize| {
        for (k, f) in scene.planes()[plane].features.clone().enumerate() {
            let (r, a) = (10.0 + (k * 7 % 21) as f64, 2.4 * k as f64);
            if let Some(px) = &mut frame.measured.px[f] {
                *px += nalgebra::Vector2::new(r * a.cos(), r * a.sin());
            }
        }
    };
    let mut pipeline = Pipeline::new(
        scene.vision(),
        *scene.believed_camera(),
        scene.plane_labels(),
        scene.taught().goal_normals,
    );
    let before = {
        let step = pipeline.update(&frame.measured, &goal_px, dt);
        step.estimate().unwrap();
        step.planes().row(0).lambda
    };
    assert!(before > 0.2, "plane A's share before: {before}");
    scramble(&mut frame, 0);
    let mut previous = before;
    // 0.25 x 0.8^n falls below the 1% cut in 15 steps (the low-pass: 0.2 s at 40 ms).
    for step in 0..15 {
        let update = pipeline.update(&frame.measured, &goal_px, dt);
        let (planes, est) = (update.planes(), update.estimate().unwrap());
        let lambda = planes.row(0).lambda;
        assert!(planes.row(0).product() < 0.05, "{:?}", planes.row(0));
        assert!(!planes.left_at_once(0), "a valid fit left at once");
        assert!(
            (lambda < previous || previous == 0.0) && previous - lambda <= 0.05 + 1e-12,
            "step {step}: A's share {previous} -> {lambda}"
        );
        let shares: f64 = (0..4).map(|i| planes.row(i).lambda).sum();
        assert!((shares - 1.0).abs() < 1e-12, "the shares sum to {shares}");
        let angle = servo::geometry::rotation_angle(&(r_true.transpose() * est.motion.r));
        let cos = est.motion.t_over_d.normalize().dot(&t_true.normalize());
        assert!(
            angle < 1e-6 && cos > 1.0 - 1e-9,
            "step {step}: rotation off by {angle} rad, translation direction cosine {cos}"
        );
        previous = lambda;
    }
    assert_eq!(previous, 0.0, "A's share has not faded out in 15 steps");
    for plane in 1..4 {
        scramble(&mut frame, plane);
    }
    let err = pipeline
        .update(&frame.measured, &goal_px, dt)
        .estimate()
        .unwrap_err();
    assert_eq!(err, VisionError::Rejected);
    assert!(err.to_string().contains("reject every plane"), "{err}");
}

/// Every share, step by step, and the steps with an invalid-fit event.
#[derive(Default)]
struct Shares {
    lambda: Vec<Vec<f64>>,
    left: Vec<bool>,
}

impl Recorder for Shares {
    fn record(&mut self, rec: &StepRecord) -> std::io::Result<()> {
        if rec.weights.is_empty() {
            return Ok(());
        }
        self.lambda
            .push(rec.weights.iter().map(|w| w.lambda).collect());
        self.left.push(
            rec.events
                .iter()
                .any(|e| e.contains("leaves H_res at once")),
        );
        Ok(())
    }
}

/// On the crossing scene with a real initial share (`configs/wall-crossing.toml`, the wall
/// holding a quarter of `H_res` at the start), noise-free and at 0.3 px over 20 random
/// starts: no plane's share changes by more than 0.05 in a step, except at a step whose
/// event says a fit became invalid; and the wall's share fades out before the camera reaches
/// its plane.
#[test]
fn on_a_crossing_scene_shares_move_by_at_most_0_05_a_step() {
    let base = common::shipped("wall-crossing.toml");
    for (i, noise) in (0..20).map(|i| (i, if i % 2 == 0 { 0.0 } else { 0.3 })) {
        let scene = servo::batch::run_scene(&base, 5, i)
            .expect("a start")
            .with(&format!("[noise]\npixel_sigma = {noise:?}"))
            .unwrap();
        let mut c = make_controller(LawKind::Proposed, &scene.setup());
        let mut log = Shares::default();
        let out = sim::run(&scene, c.as_mut(), &mut log, None).unwrap();
        assert_eq!(out.status, Status::Converged, "start {i}: {}", out.reason);
        assert!(
            log.lambda[0][0] > 0.2,
            "start {i}: the wall's share {}",
            log.lambda[0][0]
        );
        for k in 1..log.lambda.len() {
            if log.left[k] {
                continue;
            }
            for (p, (a, b)) in log.lambda[k - 1].iter().zip(&log.lambda[k]).enumerate() {
                assert!(
                    (b - a).abs() <= 0.05 + 1e-12,
                    "start {i}, step {k}: plane {p}'s share {a} -> {b}"
                );
            }
        }
        assert!(
            log.lambda.iter().any(|l| l[0] == 0.0),
            "start {i}: the wall never faded out"
        );
    }
}

/// A plane whose features collapse onto a line (an invalid fit: no homography) leaves
/// `H_res` at once, and the pipeline says so for the step's event; the other shares take its
/// place at that step.
#[test]
fn an_invalid_fit_leaves_the_fused_homography_at_once() {
    let View {
        scene,
        goal_px,
        mut frame,
        ..
    } = view();
    let dt = scene.control().dt;
    let mut pipeline = Pipeline::new(
        scene.vision(),
        *scene.believed_camera(),
        scene.plane_labels(),
        scene.taught().goal_normals,
    );
    let step = pipeline.update(&frame.measured, &goal_px, dt);
    step.estimate().unwrap();
    assert!(step.planes().row(0).lambda > 0.2 && !step.planes().left_at_once(0));
    for (k, f) in scene.planes()[0].features.clone().enumerate() {
        if let Some(px) = &mut frame.measured.px[f] {
            *px = servo::geometry::Pixel::new(100.0 + 10.0 * k as f64, 200.0 + 3.0 * k as f64);
        }
    }
    let step = pipeline.update(&frame.measured, &goal_px, dt);
    step.estimate().unwrap();
    let planes = step.planes();
    assert!(planes.homography(0).is_none());
    assert_eq!(planes.row(0).lambda, 0.0);
    assert!(planes.left_at_once(0));
    let shares: f64 = (1..4).map(|i| planes.row(i).lambda).sum();
    assert!((shares - 1.0).abs() < 1e-12, "{shares}");
    let step = pipeline.update(&frame.measured, &goal_px, dt);
    step.estimate().unwrap();
    assert!(
        !step.planes().left_at_once(0),
        "it left at the previous step, not again"
    );
}
