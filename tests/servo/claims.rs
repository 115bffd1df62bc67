//! The paper's claims about the laws, as tests on the simulator's logs and ground truth.

use crate::common;

use servo::control::{make_controller, Diagnostics, LawKind};
use servo::geometry::Pixel;
use servo::scene::Scene;
use servo::sim::{self, Outcome, Recorder, Status, StepRecord};
use servo::world::{Frame, Sensor, SyntheticTracker};

/// Records the twists applied and one feature's true image path.
#[derive(Default)]
struct Log {
    twists: Vec<servo::geometry::Twist>,
    feature: usize,
    path: Vec<(Pixel, Pixel)>,
}

impl Recorder for Log {
    fn record(&mut self, rec: &StepRecord) -> std::io::Result<()> {
        if rec.twist.norm() > 0.0 {
            self.twists.push(*rec.twist);
        }
        if let (Some(p), Some(g)) = (rec.frame.true_px[self.feature], rec.goal_px[self.feature]) {
            self.path.push((p, g));
        }
        Ok(())
    }
}

fn run(scene: &Scene, law: LawKind, feature: usize) -> (Outcome, Log) {
    let mut c = make_controller(law, &scene.setup());
    let mut log = Log {
        feature,
        ..Default::default()
    };
    let out = sim::run(scene, c.as_mut(), &mut log, None).unwrap();
    (out, log)
}

/// Step-to-step changes of the twist.
fn changes(log: &Log) -> Vec<f64> {
    log.twists
        .windows(2)
        .map(|w| (w[1] - w[0]).norm())
        .collect()
}

fn percentile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q) as usize]
}

#[test]
fn single_homography_laws_jump_at_the_switch_and_the_proposed_law_does_not() {
    let scene = common::shipped("paper-fig3.toml");
    for law in [LawKind::SinglePlane, LawKind::VirtualParallax] {
        let (out, log) = run(&scene, law, 0);
        assert_eq!(out.status, Status::Converged, "{law}: {}", out.reason);
        let d = changes(&log);
        let (max, typical) = (d.iter().cloned().fold(0.0, f64::max), percentile(&d, 0.9));
        eprintln!("{law}: largest twist change {max:.4}, 90th percentile {typical:.5}");
        // The switch: far above the law's own typical step-to-step change.
        assert!(
            max > 20.0 * typical,
            "{law}: largest change {max} vs typical {typical}"
        );
    }
    let (out, log) = run(&scene, LawKind::Proposed, 0);
    assert_eq!(out.status, Status::Converged, "{}", out.reason);
    let d = changes(&log);
    let (max, typical) = (d.iter().cloned().fold(0.0, f64::max), percentile(&d, 0.9));
    eprintln!("proposed: largest twist change {max:.4}, 90th percentile {typical:.5}");
    assert!(
        max < 5.0 * typical,
        "proposed: largest change {max} vs typical {typical}"
    );
}

/// Normalised correlation of two series.
fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let na: f64 = a.iter().map(|x| x * x).sum::<f64>().sqrt();
    let nb: f64 = b.iter().map(|x| x * x).sum::<f64>().sqrt();
    dot / (na * nb)
}

/// Largest distance of an image path from the segment between its ends.
fn straightness(path: &[(Pixel, Pixel)]) -> f64 {
    let (a, g) = (path[0].0, path[0].1);
    let ab = g - a;
    path.iter()
        .map(|(p, _)| ab.perp(&(*p - a)).abs() / ab.norm())
        .fold(0.0, f64::max)
}

#[test]
fn the_proposed_twist_follows_the_3d_law_and_keeps_its_point_straight() {
    let scene = common::shipped("paper-fig5.toml");
    // The proposed law's reference point: seen at the start, goal pixel nearest the centre.
    let world = scene.world();
    let centre = Pixel::new(scene.believed_camera().cx, scene.believed_camera().cy);
    let reference = (0..scene.features().len())
        .filter(|&f| world.observe(scene.world_from_start(), f).is_some())
        .min_by(|&a, &b| {
            let d = |f| (world.observe(scene.world_from_goal(), f).unwrap() - centre).norm();
            d(a).total_cmp(&d(b))
        })
        .unwrap();
    let (p_out, p) = run(&scene, LawKind::Proposed, reference);
    let (b_out, b) = run(&scene, LawKind::Pbvs, reference);
    assert_eq!(
        (p_out.status, b_out.status),
        (Status::Converged, Status::Converged)
    );
    let axis = |log: &Log, k: usize| log.twists.iter().map(|t| t.linear()[k]).collect::<Vec<_>>();
    for k in 0..3 {
        let c = correlation(&axis(&p, k), &axis(&b, k));
        eprintln!(
            "v{}: correlation proposed / pbvs {c:.4}",
            ["x", "y", "z"][k]
        );
        assert!(c > 0.95, "axis {k}: correlation {c}");
    }
    let all = |log: &Log| {
        log.twists
            .iter()
            .flat_map(|t| t.linear().iter().copied().collect::<Vec<_>>())
            .collect::<Vec<_>>()
    };
    let c = correlation(&all(&p), &all(&b));
    assert!(c > 0.98, "translational twist correlation {c}");
    let (sp, sb) = (straightness(&p.path), straightness(&b.path));
    eprintln!("translation correlation {c:.4}; reference point image path deviation: proposed {sp:.3} px, pbvs {sb:.3} px");
    assert!(
        sp < 5.0,
        "the proposed law's reference point deviates {sp} px"
    );
    assert!(sp < 0.5 * sb, "proposed {sp} px vs pbvs {sb} px");
}

#[test]
fn on_a_planar_scene_the_proposed_law_converges_and_virtual_parallax_says_it_cannot_run() {
    let scene = common::shipped("planar.toml")
        .with("[noise]\npixel_sigma = 0.0\ndrift_sigma = 0.0")
        .unwrap();
    let (out, _) = run(&scene, LawKind::Proposed, 0);
    assert_eq!(out.status, Status::Converged, "{}", out.reason);
    let (out, _) = run(&scene, LawKind::VirtualParallax, 0);
    assert_eq!(out.status, Status::Unsupported);
    assert!(out.reason.contains("planar scene"), "{}", out.reason);
}

/// On the piecewise-planar scenes virtual parallax has parallax to start from, so however its
/// run ends it must not report a scene it cannot run on: where its parallax test fails later
/// (on `paper-fig4` at about 10 cm from the goal, under the scene's noise), the run is lost,
/// and says why.
#[test]
fn on_piecewise_planar_scenes_virtual_parallax_never_calls_the_scene_planar() {
    for file in ["paper-fig4.toml", "four-planes.toml", "paper-fig3.toml"] {
        let scene = common::shipped(file);
        let (out, log) = run(&scene, LawKind::VirtualParallax, 0);
        assert!(!log.twists.is_empty(), "{file}: no step");
        assert_ne!(out.status, Status::Unsupported, "{file}: {}", out.reason);
        if out.status == Status::Lost {
            assert!(out.reason.contains("parallax"), "{file}: {}", out.reason);
        }
    }
}

#[test]
fn noise_free_every_law_estimates_the_true_motion_at_the_start() {
    for file in ["paper-fig4.toml", "paper-fig3.toml"] {
        let scene = common::shipped(file)
            .with("[noise]\npixel_sigma = 0.0\ndrift_sigma = 0.0")
            .unwrap();
        let world = scene.world();
        let mut sensor = SyntheticTracker::new(scene.noise(), world.features().len());
        let goal_px = sensor.goal_image(&world, scene.world_from_goal());
        let mut frame = Frame::with_features(world.features().len());
        sensor.measure(&world, scene.world_from_start(), &mut frame);
        let truth = scene.world_from_goal().inverse() * scene.world_from_start();
        let (r_true, t_true) = (
            *truth.rotation.to_rotation_matrix().matrix(),
            truth.translation.vector,
        );
        for law in [
            LawKind::Proposed,
            LawKind::Pbvs,
            LawKind::TwoHalfD,
            LawKind::SinglePlane,
            LawKind::VirtualParallax,
        ] {
            let mut c = make_controller(law, &scene.setup());
            let mut diag = Diagnostics::default();
            let obs = common::observation(&scene, &frame, &goal_px, c.as_ref());
            c.compute(&obs, &mut diag)
                .unwrap_or_else(|e| panic!("{file} {law}: {e}"));
            let m = diag.motion.expect("the law reports its motion");
            let rot = servo::geometry::rotation_angle(&(m.r.transpose() * r_true)).to_degrees();
            let dir = m.t_over_d.normalize().dot(&t_true.normalize());
            // 1e-4 deg: plane A of paper-fig3 is seen nearly edge-on (|D| = 0.05), which costs digits.
            assert!(
                rot < 1e-4 && dir > 1.0 - 1e-9,
                "{file} {law}: rotation off {rot} deg, direction cos {dir}"
            );
        }
    }
}

/// A two-sided plane seen from its other side at the goal, with a full share of `H_res` from
/// the first step (`configs/wall-crossing.toml`, 0.3 px), over 150 random starts: the proposed
/// law converges in at least 97% of runs, and while the camera is more than 2 cm from the goal
/// (the crossing and the approach; the "near the goal" is 3 mm to 2 cm) no run changes
/// its twist by more than 4 times its own 90th percentile of step-to-step changes (86 times
/// before the translation scale was fixed: the fused homography's vanishing determinant set
/// it). The largest, 3.88 times, is in the first steps of a run, where the twist is largest and
/// its few-percent noise from the estimate is many times the small changes of the approach that
/// set the run's percentile; nearer the goal the estimate's noise alone makes changes of up to
/// 4-14 times.
#[test]
fn a_crossed_two_sided_plane_with_a_real_share_does_not_make_the_fused_law_jump() {
    let base = common::shipped("wall-crossing.toml");
    let (mut converged, runs) = (0, 150);
    let mut worst: (f64, u64) = (0.0, 0);
    for i in 0..runs {
        let scene = servo::batch::run_scene(&base, 1, i).expect("a start");
        let mut c = make_controller(LawKind::Proposed, &scene.setup());
        let mut log = Share::default();
        let out = sim::run(&scene, c.as_mut(), &mut log, None).unwrap();
        converged += (out.status == Status::Converged) as usize;
        if i == 0 {
            assert!(
                log.first_share > 0.2,
                "the wall's first share is {}",
                log.first_share
            );
        }
        let d: Vec<f64> = log
            .twists
            .windows(2)
            .map(|w| (w[1] - w[0]).norm())
            .collect();
        let far = d
            .iter()
            .zip(&log.errors)
            .filter(|(_, e)| **e > 0.02)
            .map(|(d, _)| *d)
            .fold(0.0, f64::max);
        let ratio = far / percentile(&d, 0.9);
        if ratio > worst.0 {
            worst = (ratio, i);
        }
    }
    eprintln!(
        "wall-crossing, {runs} starts: {converged} converged; largest twist change farther than 2 cm: {:.2} times its run's p90 (run {})",
        worst.0, worst.1
    );
    assert!(
        converged as f64 >= 0.97 * runs as f64,
        "{converged} of {runs}"
    );
    assert!(worst.0 <= 4.0, "run {}: {:.2} x p90", worst.1, worst.0);
}

/// Records the twists and the first share of plane 0.
#[derive(Default)]
struct Share {
    twists: Vec<servo::geometry::Twist>,
    errors: Vec<f64>,
    first_share: f64,
}

impl Recorder for Share {
    fn record(&mut self, rec: &StepRecord) -> std::io::Result<()> {
        if rec.step == 0 {
            self.first_share = rec.weights.first().map_or(0.0, |w| w.lambda);
        }
        if rec.twist.norm() > 0.0 {
            self.twists.push(*rec.twist);
            self.errors.push(rec.errors.translation);
        }
        Ok(())
    }
}

/// Section 5 noise-free on the crossing scene: every plane's reconstructed normal within
/// 1 degree of the truth, the crossed two-sided wall included (oriented from the goal camera,
/// its distance positive), and one scale for all: every distance ratio within 1% of the
/// others'.
#[test]
fn the_crossed_plane_is_reconstructed_in_the_one_scale_of_the_others() {
    let scene = common::shipped("wall-crossing.toml")
        .with("[noise]\npixel_sigma = 0.0")
        .unwrap();
    let mut c = make_controller(LawKind::Proposed, &scene.setup());
    let out = sim::run(&scene, c.as_mut(), &mut sim::NoRecorder, None).unwrap();
    assert_eq!(out.status, Status::Converged, "{}", out.reason);
    let summary = servo::log::Summary::new(&scene, "proposed", &out, &c.reconstruction());
    let planes = &summary.reconstruction;
    assert_eq!(planes.len(), scene.planes().len());
    let first = planes[0].distance_ratio;
    for p in planes {
        assert!(
            p.normal_error_deg < 1.0,
            "{}: {} deg",
            p.plane,
            p.normal_error_deg
        );
        assert!(
            (p.distance_ratio / first - 1.0).abs() < 0.01,
            "{}: ratio {} against {first}",
            p.plane,
            p.distance_ratio
        );
    }
}

/// Issue 18.5: IBVS with every point's own goal depth converges on planes at different depths
/// (noise-free, from the shipped start 0.46 m and 25 deg away), with the depths estimated from
/// the planes' reconstruction and with the true ones; one `desired_depth` for every point is
/// the straw man that stalls or runs off.
#[test]
fn ibvs_with_each_points_own_goal_depth_converges_on_planes_at_different_depths() {
    use servo::control::IbvsDepth;
    let base = common::shipped("generic-planes.toml")
        .with("[noise]\npixel_sigma = 0.0")
        .unwrap();
    for (mode, name, converges) in [
        (IbvsDepth::Estimated, "estimated", true),
        (IbvsDepth::GoalTruth, "goal-truth", true),
        (IbvsDepth::DesiredDepth, "desired-depth", false),
    ] {
        let scene = base
            .with(&format!("[control]\nibvs_depth = \"{name}\""))
            .unwrap();
        assert_eq!(scene.control().ibvs_depth, mode);
        let (out, _) = run(&scene, LawKind::Ibvs, 0);
        eprintln!(
            "ibvs {mode:?}: {:?} after {} steps, {:.2e} m",
            out.status, out.steps, out.final_errors.translation
        );
        assert_eq!(
            out.status == Status::Converged,
            converges,
            "{mode:?}: {out:?}"
        );
    }
}

/// Issue 18.4: over 300 random starts of a generic noisy multi-plane scene (0.3 px), every
/// single-homography baseline converges in at least 95% of the runs and the proposed law in
/// at least 99%.
#[test]
fn the_baselines_are_as_strong_as_their_best_practice_on_a_generic_noisy_scene() {
    let base = common::shipped("generic-planes.toml");
    let runs = 300;
    for (law, floor) in [
        (LawKind::Proposed, 0.99),
        (LawKind::Pbvs, 0.95),
        (LawKind::TwoHalfD, 0.95),
        (LawKind::SinglePlane, 0.95),
    ] {
        let mut converged = 0;
        for i in 0..runs {
            let scene = servo::batch::run_scene(&base, 1, i).expect("a start");
            let mut c = make_controller(law, &scene.setup());
            let out = sim::run(&scene, c.as_mut(), &mut Share::default(), None).unwrap();
            converged += (out.status == Status::Converged) as usize;
        }
        eprintln!("generic-planes, {law:?}: {converged} of {runs} converge");
        assert!(
            converged as f64 >= floor * runs as f64,
            "{law:?}: {converged} of {runs}"
        );
    }
}

/// Issue 20.3: a run held at the goal under 0.5 px noise and 0.02 px/step drift
/// (`configs/paper-fig4.toml`, started 2 mm off the goal, never stopped by its thresholds).
/// With the random walk the drift carries the image, and the camera with it, away until the
/// weights reject every plane (lost after 25,062 steps); with the mean-reverting drift of
/// `drift_time_constant_s = 2` the run holds for all 30,000 steps (20 minutes of control),
/// ending within 5 mm of the goal.
#[test]
fn a_run_held_at_the_goal_holds_with_the_mean_reverting_drift() {
    let base = common::shipped("paper-fig4.toml")
        .with("[stop]\ntranslation = 1e-12\nrotation_deg = 1e-12\n[control]\nmax_steps = 30_000")
        .unwrap();
    let base = base
        .with_start(base.world_from_goal() * nalgebra::Isometry3::translation(0.002, 0.0, 0.0))
        .unwrap();
    let mut outcomes = Vec::new();
    for tau in [0.0f64, 2.0] {
        let scene = base
            .with(&format!("[noise]\ndrift_time_constant_s = {tau:?}"))
            .unwrap();
        let mut c = make_controller(LawKind::Proposed, &scene.setup());
        outcomes.push(sim::run(&scene, c.as_mut(), &mut sim::NoRecorder, None).unwrap());
    }
    let (walk, reverting) = (&outcomes[0], &outcomes[1]);
    assert_eq!(walk.status, Status::Lost, "{}", walk.reason);
    assert_eq!(reverting.status, Status::MaxSteps, "{}", reverting.reason);
    assert!(
        reverting.final_errors.translation < 0.005,
        "{}",
        reverting.final_errors.translation
    );
}

/// Issue 18.6: near the goal (3 to 6 mm, where every plane's `m_i` is noise-dominated) the
/// fused law's largest translation speed is many times its median there without
/// `[control] translation_gate` (16.8 times on `wall-crossing`, 20 starts held for 500 steps)
/// and at most 3 times with it (2.0 times); every run holds its 500 steps.
#[test]
fn the_translation_gate_bounds_the_near_goal_speed_of_the_fused_law() {
    let wall = common::shipped("wall-crossing.toml")
        .with("[stop]\ntranslation = 1e-9\n[control]\nmax_steps = 500")
        .unwrap();
    let mut ratios = Vec::new();
    for gate in [false, true] {
        let base = wall
            .with(&format!("[control]\ntranslation_gate = {gate}"))
            .unwrap();
        let mut speeds = Vec::new();
        for i in 0..20 {
            let scene = servo::batch::run_scene(&base, 3, i).expect("a start");
            let mut c = make_controller(LawKind::Proposed, &scene.setup());
            let mut log = Share::default();
            let out = sim::run(&scene, c.as_mut(), &mut log, None).unwrap();
            assert_eq!(out.status, Status::MaxSteps, "run {i}: {}", out.reason);
            speeds.extend(
                log.twists
                    .iter()
                    .zip(&log.errors)
                    .filter(|(_, e)| (0.003..0.006).contains(*e))
                    .map(|(t, _)| t.linear().norm()),
            );
        }
        speeds.sort_by(f64::total_cmp);
        assert!(
            speeds.len() > 100,
            "{} steps 3-6 mm from the goal",
            speeds.len()
        );
        ratios.push(speeds[speeds.len() - 1] / speeds[speeds.len() / 2]);
    }
    eprintln!(
        "wall-crossing 3-6 mm from the goal: largest / median speed {:.1} without the gate, {:.1} with it",
        ratios[0], ratios[1]
    );
    assert!(ratios[0] > 5.0, "without the gate: {}", ratios[0]);
    assert!(ratios[1] <= 3.0, "with the gate: {}", ratios[1]);
}
