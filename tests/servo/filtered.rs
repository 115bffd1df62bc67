//! The filtered estimator in the closed loop (`[vision] estimator = "filtered"`; its equations
//! are tested against finite differences and Monte Carlo truth in `vision::filter`).

use crate::common;

use servo::control::{make_controller, LawKind};
use servo::sim::{self, Recorder, Status, StepRecord};
use servo::vision::filter::nees;

/// Each step's applied twist, its distance to the goal, and the filter's standard deviations.
#[derive(Default)]
struct Steps {
    speeds: Vec<(f64, f64)>,
    sd: Vec<Option<[f64; 6]>>,
}

impl Recorder for Steps {
    fn record(&mut self, rec: &StepRecord) -> std::io::Result<()> {
        if rec.twist.norm() > 0.0 {
            self.speeds
                .push((rec.twist.linear().norm(), rec.errors.translation));
        }
        self.sd.push(rec.pose_belief.map(|b| b.sd));
        Ok(())
    }
}

fn filtered(scene: &str) -> servo::scene::Scene {
    with_estimator(scene, "filtered", "")
}

/// The shipped `scene` with `[vision] estimator` set and the TOML `extra` spliced in.
fn with_estimator(scene: &str, estimator: &str, extra: &str) -> servo::scene::Scene {
    common::shipped(scene)
        .with(&format!("[vision]\nestimator = \"{estimator}\"\n{extra}"))
        .unwrap()
}

/// The proposed law on the filtered estimate converges on the shipped scenes of the fused laws,
/// the filter reporting a pose at every step once the run's scale is fixed, its standard
/// deviations finite and shrinking towards the goal; the same scene and seed give the same
/// bytes.
#[test]
fn the_proposed_law_converges_on_the_filtered_estimate() {
    for name in [
        "paper-fig4.toml",
        "four-planes.toml",
        "generic-planes.toml",
        "wall-crossing.toml",
    ] {
        let scene = filtered(name);
        let mut c = make_controller(LawKind::Proposed, &scene.setup());
        let mut steps = Steps::default();
        let out = sim::run(&scene, c.as_mut(), &mut steps, None).unwrap();
        assert_eq!(out.status, Status::Converged, "{name}: {}", out.reason);
        let first = steps
            .sd
            .iter()
            .position(Option::is_some)
            .expect("a filtered pose");
        let latest = servo::vision::filter::START_IMAGES + 3;
        assert!(first <= latest, "{name}: the filter starts at step {first}");
        let sd: Vec<[f64; 6]> = steps.sd[first..steps.sd.len() - 1]
            .iter()
            .map(|s| s.unwrap_or_else(|| panic!("{name}: a step without a filtered pose")))
            .collect();
        assert!(sd.iter().flatten().all(|x| x.is_finite() && *x > 0.0));
        let (start, end) = (sd[0][0] + sd[0][1] + sd[0][2], {
            let l = sd[sd.len() - 1];
            l[0] + l[1] + l[2]
        });
        assert!(end < start, "{name}: translation sd {start} -> {end}");
    }
    let dir = tempfile::tempdir().unwrap();
    let scene = filtered("paper-fig4.toml");
    for d in ["a", "b"] {
        let opts = common::run_options(dir.path().join(d));
        servo::experiment::run(&scene, LawKind::Proposed, &opts, None).unwrap();
    }
    let read = |d: &str| std::fs::read(dir.path().join(d).join("steps.csv")).unwrap();
    assert_eq!(read("a"), read("b"));
    let text = String::from_utf8(read("a")).unwrap();
    assert!(text
        .lines()
        .next()
        .unwrap()
        .ends_with(",source,sd_tx,sd_ty,sd_tz,sd_rx,sd_ry,sd_rz"));
}

/// Near the goal (3 to 6 mm) the filtered estimate's translation is less each step's noise:
/// over twice [`starts`] starts of each shipped scene of the fused laws, held for 500 steps,
/// the proposed law's largest speed there, over the oracle law's median speed there
/// (`pbvs-oracle`, on the true pose), is at most the joint estimate's (docs/laws.md has the
/// figures).
#[test]
fn the_filtered_estimate_lowers_the_near_goal_speed() {
    for name in [
        "wall-crossing.toml",
        "paper-fig4.toml",
        "four-planes.toml",
        "generic-planes.toml",
    ] {
        let near = |estimator: &str, law: LawKind| {
            let base = with_estimator(
                name,
                estimator,
                "[stop]\ntranslation = 1e-9\nrotation_deg = 1e-9\n[control]\nmax_steps = 500",
            );
            let mut speeds = Vec::new();
            for i in 0..2 * starts() {
                let scene = servo::batch::run_scene(&base, 3, i).expect("a start");
                let mut c = make_controller(law, &scene.setup());
                let mut steps = Steps::default();
                let out = sim::run(&scene, c.as_mut(), &mut steps, None).unwrap();
                assert_eq!(
                    out.status,
                    Status::MaxSteps,
                    "{name} run {i}: {}",
                    out.reason
                );
                speeds.extend(
                    steps
                        .speeds
                        .iter()
                        .filter(|(_, e)| (0.003..0.006).contains(e))
                        .map(|(v, _)| *v),
                );
            }
            speeds.sort_by(f64::total_cmp);
            assert!(
                speeds.len() > 50,
                "{name}: {} steps 3-6 mm from the goal",
                speeds.len()
            );
            speeds
        };
        let oracle = near("joint", LawKind::PbvsOracle);
        let oracle = oracle[oracle.len() / 2];
        let ratios = ["joint", "filtered"].map(|e| {
            let v = near(e, LawKind::Proposed);
            let largest = v[v.len() - 1];
            (largest / v[v.len() / 2], largest / oracle)
        });
        eprintln!(
            "{name} 3-6 mm from the goal, largest speed / its median (/ the oracle's median): \
             joint {:.2} ({:.2}), filtered {:.2} ({:.2})",
            ratios[0].0, ratios[0].1, ratios[1].0, ratios[1].1
        );
        assert!(ratios[1].1 <= 1.01 * ratios[0].1, "{name}: {ratios:?}");
    }
}

/// A law watched against the truth: the simulator hands the truth to this wrapper (it says it
/// is an oracle), never to the law, and compares each step's estimated motion with it.
struct Watched {
    law: Box<dyn servo::control::Controller + Send>,
    /// Per step: rotation error and translation direction error (degrees), where the camera
    /// is more than 2 cm from the goal (`far`) or within 2 cm.
    errors: Vec<(f64, f64)>,
    far: bool,
    /// Per step with a filtered pose: the normalised estimation error squared of its metric
    /// pose against the truth.
    nees: Vec<f64>,
}

impl servo::control::Controller for Watched {
    fn compute(
        &mut self,
        obs: &servo::control::Observation,
        diag: &mut servo::control::Diagnostics,
    ) -> Result<servo::geometry::Twist, servo::control::ControlError> {
        let blind = servo::control::Observation {
            truth: None,
            ..*obs
        };
        let twist = self.law.compute(&blind, diag);
        let truth = obs
            .truth
            .expect("the simulator hands the truth to an oracle");
        let goal_from_camera = truth.world_from_goal.inverse() * truth.world_from_camera;
        let far = goal_from_camera.translation.vector.norm() > 0.02;
        if let (Some(m), true) = (diag.motion, far == self.far) {
            let r_true = goal_from_camera.rotation.to_rotation_matrix();
            let rotation =
                servo::geometry::rotation_angle(&(m.r.transpose() * r_true.matrix())).to_degrees();
            let t = goal_from_camera.translation.vector;
            let direction = m.t_over_d.angle(&t).to_degrees();
            self.errors.push((rotation, direction));
        }
        if let Some(b) = &diag.pose_belief {
            if let Some(e) = nees(&b.goal_from_camera_m, &b.covariance_m, &goal_from_camera) {
                self.nees.push(e);
            }
        }
        twist
    }

    fn is_oracle(&self) -> bool {
        true
    }

    fn applied(&mut self, twist: &servo::geometry::Twist) {
        self.law.applied(twist);
    }
}

/// Starts a figure of this file is measured over: 10, or `SERVO_FILTER_STARTS` (the 100-start
/// figures of docs/laws.md: `SERVO_FILTER_STARTS=100 cargo test --release --test servo
/// filtered -- --nocapture`).
fn starts() -> u64 {
    std::env::var("SERVO_FILTER_STARTS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10)
}

/// The proposed law watched over [`starts`] starts of `base` (batch seed 5): every step's rotation and
/// translation direction errors where the camera is `far` (more than 2 cm from the goal) or
/// not, and every filtered pose's NEES.
fn watch(base: &servo::scene::Scene, far: bool) -> (Vec<(f64, f64)>, Vec<f64>) {
    let (mut errors, mut nees) = (Vec::new(), Vec::new());
    for i in 0..starts() {
        let scene = servo::batch::run_scene(base, 5, i).expect("a start");
        let mut w = Watched {
            law: make_controller(LawKind::Proposed, &scene.setup()),
            errors: Vec::new(),
            far,
            nees: Vec::new(),
        };
        sim::run(&scene, &mut w, &mut sim::NoRecorder, None).unwrap();
        errors.extend(w.errors);
        nees.extend(w.nees);
    }
    (errors, nees)
}

/// The filtered estimate against the joint one in the closed loop, over 10 starts of
/// `paper-fig4` and `four-planes` at 0.3 and 0.5 px: the mean rotation error and the mean error
/// of the translation's direction of the proposed law's estimate, within 2 cm of the goal and
/// farther: the filter is the more accurate on both, everywhere (docs/laws.md has the
/// figures).
#[test]
fn the_filtered_estimate_against_the_joint_one() {
    for name in ["paper-fig4.toml", "four-planes.toml"] {
        for sigma in [0.3, 0.5] {
            for far in [true, false] {
                let mean = |estimator: &str| {
                    let noise = format!("[noise]\npixel_sigma = {sigma}");
                    let base = with_estimator(name, estimator, &noise);
                    let (all, _) = watch(&base, far);
                    let n = all.len() as f64;
                    (
                        all.iter().map(|e| e.0).sum::<f64>() / n,
                        all.iter().map(|e| e.1).sum::<f64>() / n,
                    )
                };
                let (joint, filtered) = (mean("joint"), mean("filtered"));
                eprintln!(
                "{name} {sigma} px far {far}: mean rotation error {:.4} deg joint, {:.4} filtered; \
                 translation direction {:.3} deg joint, {:.3} filtered",
                joint.0, filtered.0, joint.1, filtered.1
            );
                assert!(
                    filtered.0 < joint.0 && filtered.1 < joint.1,
                    "{name} {sigma} px, far {far}"
                );
            }
        }
    }
}

/// With a new image every 3 control periods, the filter predicts by the twist of each period
/// (one period each): on `paper-fig4` at 0.5 px, far from the goal, over 10 starts, its mean
/// rotation error is 0.81 times the joint estimate's (a filter that moved by a whole image
/// period at each control period would be at 0.97).
#[test]
fn the_filter_predicts_period_by_period_between_images() {
    let mean = |estimator: &str| {
        let base = with_estimator(
            "paper-fig4.toml",
            estimator,
            "[noise]\npixel_sigma = 0.5\n[robot]\ncamera_every = 3",
        );
        let (errors, _) = watch(&base, true);
        errors.iter().map(|e| e.0).sum::<f64>() / errors.len() as f64
    };
    let (joint, filtered) = (mean("joint"), mean("filtered"));
    eprintln!("camera_every 3: mean rotation error {joint:.4} deg joint, {filtered:.4} filtered");
    assert!(filtered < 0.9 * joint, "{filtered} vs {joint}");
}

/// The filter's covariance in the closed loop: the normalised estimation error squared of its
/// metric pose against the truth (6 degrees of freedom), per step, over [`starts`] starts of
/// `paper-fig4` and `four-planes` at 0.3 and 0.5 px. At least 85% of the steps fall within the
/// 95% chi-square interval [1.237, 14.449], at most 7.5% below it (a covariance three times too
/// cautious has more than a quarter of its steps there) and at most 5% above its 99% bound 16.81 (89-97%,
/// 1.5-5.3% and 0.6-3.4% over 10 starts; 89-91%, 6-7% and 1.4-3.2% over 100: docs/laws.md).
#[test]
fn the_filtered_covariance_against_the_truth_in_the_loop() {
    for name in ["paper-fig4.toml", "four-planes.toml"] {
        for sigma in [0.3, 0.5] {
            let base = with_estimator(name, "filtered", &format!("[noise]\npixel_sigma = {sigma}"));
            let (_, all) = watch(&base, true);
            let n = all.len() as f64;
            let inside = all.iter().filter(|e| (1.237..=14.449).contains(*e)).count() as f64 / n;
            let above = all.iter().filter(|e| **e > 16.81).count() as f64 / n;
            let below = all.iter().filter(|e| **e < 1.237).count() as f64 / n;
            let mean = all.iter().sum::<f64>() / n;
            let mut sorted = all.clone();
            sorted.sort_by(f64::total_cmp);
            eprintln!(
                "{name} {sigma} px: {} steps, {:.1}% inside, {:.1}% below, {:.1}% above the 99% \
                 bound, mean NEES {mean:.2}, median {:.2}, p95 {:.1}",
                all.len(),
                100.0 * inside,
                100.0 * below,
                100.0 * above,
                sorted[sorted.len() / 2],
                sorted[sorted.len() * 95 / 100]
            );
            assert!(all.len() > 1000, "{name} {sigma}: {} steps", all.len());
            assert!(inside >= 0.85, "{name} {sigma}: {inside}");
            assert!(below <= 0.075, "{name} {sigma}: {below}");
            assert!(above <= 0.05, "{name} {sigma}: {above}");
        }
    }
}

/// The fields of a `/filter/pose` message, read by hand from its protobuf bytes (fields 1-7
/// doubles, field 8 repeated doubles, packed or not): the pose `(x, y, z, qw, qx, qy, qz)` and
/// the covariance; then fields 9-13, doubles: the errors against the truth, what the covariance
/// expects of them, and the NEES.
fn pose_belief(bytes: &[u8]) -> ([f64; 7], Vec<f64>, [f64; 5]) {
    let (mut pose, mut covariance, mut truth, mut at) = ([0.0; 7], Vec::new(), [0.0; 5], 0);
    let double = |b: &[u8]| f64::from_le_bytes(b.try_into().unwrap());
    let varint = |at: &mut usize| {
        let (mut v, mut shift) = (0u64, 0);
        loop {
            let b = bytes[*at];
            *at += 1;
            v |= u64::from(b & 0x7f) << shift;
            shift += 7;
            if b < 0x80 {
                return v as usize;
            }
        }
    };
    while at < bytes.len() {
        let key = varint(&mut at);
        match (key >> 3, key & 7) {
            (field @ 1..=7, 1) => {
                pose[field - 1] = double(&bytes[at..at + 8]);
                at += 8;
            }
            (8, 1) => {
                covariance.push(double(&bytes[at..at + 8]));
                at += 8;
            }
            (8, 2) => {
                let len = varint(&mut at);
                covariance.extend(bytes[at..at + len].chunks(8).map(double));
                at += len;
            }
            (field @ 9..=13, 1) => {
                truth[field - 9] = double(&bytes[at..at + 8]);
                at += 8;
            }
            other => panic!("unexpected field {other:?}"),
        }
    }
    (pose, covariance, truth)
}

/// `run.mcap` of a filtered run carries `/filter/pose` at every step `steps.csv` has the
/// filter's standard deviations: a unit quaternion, a symmetric positive definite 6 x 6
/// covariance whose rotation block's standard deviations are `steps.csv`'s `sd_rx..sd_rz` (the
/// rotation does not depend on the scale), and a translation within 3 standard deviations of
/// the truth's (`x, y, z` of the goal-to-camera pose). Its errors against the truth are those
/// of that pose against `steps.csv`'s, what its covariance expects of them the square roots of
/// its blocks' traces, and its NEES that of the pose, covariance and truth. A run of the joint
/// estimate has no such channel.
#[test]
fn the_mcap_carries_the_filtered_pose_and_its_covariance() {
    let dir = tempfile::tempdir().unwrap();
    let scene = filtered("paper-fig4.toml");
    let opts = common::run_options(dir.path().join("f"));
    servo::experiment::run(&scene, LawKind::Proposed, &opts, None).unwrap();
    let steps = std::fs::read_to_string(dir.path().join("f/steps.csv")).unwrap();
    let header: Vec<&str> = steps.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let sd_rows: Vec<Vec<f64>> = steps
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|f| !f[col("sd_rx")].is_empty())
        .map(|f| {
            [
                "sd_rx", "sd_ry", "sd_rz", "x", "y", "z", "qw", "qx", "qy", "qz",
            ]
            .iter()
            .map(|c| f[col(c)].parse().unwrap())
            .collect()
        })
        .collect();
    let bytes = std::fs::read(dir.path().join("f/run.mcap")).unwrap();
    let beliefs: Vec<_> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.channel.topic == "/filter/pose")
        .map(|m| pose_belief(&m.data))
        .collect();
    assert!(beliefs.len() > 100, "{} messages", beliefs.len());
    assert_eq!(beliefs.len(), sd_rows.len());
    let mut within = 0;
    for ((pose, cov, truth), row) in beliefs.iter().zip(&sd_rows) {
        let c = nalgebra::Matrix6::from_row_slice(cov);
        assert!((c - c.transpose()).amax() <= 1e-12 * c.amax());
        assert!(c.cholesky().is_some(), "positive definite");
        let q = nalgebra::Vector4::new(pose[3], pose[4], pose[5], pose[6]);
        assert!((q.norm() - 1.0).abs() < 1e-9);
        for k in 0..3 {
            let sd = c[(3 + k, 3 + k)].sqrt();
            assert!((sd - row[k]).abs() <= 1e-6 * row[k], "{sd} vs {}", row[k]);
        }
        // The goal is at the world's origin with no rotation: the truth's `goal_from_camera`
        // is the logged `world_from_camera`.
        let sd_t = (c[(0, 0)] + c[(1, 1)] + c[(2, 2)]).sqrt();
        let e =
            ((pose[0] - row[3]).powi(2) + (pose[1] - row[4]).powi(2) + (pose[2] - row[5]).powi(2))
                .sqrt();
        within += usize::from(e <= 3.0 * sd_t);
        let [error_t_mm, expected_t_mm, error_r_deg, expected_r_deg, logged_nees] = *truth;
        assert!(
            (error_t_mm - 1e3 * e).abs() <= 1e-5 * (1.0 + error_t_mm),
            "{error_t_mm} vs {e}"
        );
        assert!((expected_t_mm - 1e3 * sd_t).abs() <= 1e-9 * expected_t_mm);
        let sd_r = (c[(3, 3)] + c[(4, 4)] + c[(5, 5)]).sqrt().to_degrees();
        assert!((expected_r_deg - sd_r).abs() <= 1e-9 * sd_r);
        let quaternion = |q: &[f64]| {
            nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                q[0], q[1], q[2], q[3],
            ))
        };
        let (estimate, actual) = (quaternion(&pose[3..7]), quaternion(&row[6..10]));
        let r = estimate.angle_to(&actual).to_degrees();
        assert!(
            (error_r_deg - r).abs() <= 1e-4 * (1.0 + r),
            "{error_r_deg} vs {r}"
        );
        let pose_of = |t: &[f64], q| {
            servo::geometry::Pose::from_parts(nalgebra::Translation3::new(t[0], t[1], t[2]), q)
        };
        let recomputed = nees(
            &pose_of(&pose[..3], estimate),
            &c,
            &pose_of(&row[3..6], actual),
        )
        .unwrap();
        assert!(
            (logged_nees - recomputed).abs() <= 1e-3 * (1.0 + recomputed),
            "{logged_nees} vs {recomputed}"
        );
    }
    assert!(
        within * 10 >= beliefs.len() * 9,
        "{within} of {}",
        beliefs.len()
    );
    let joint = common::run_options(dir.path().join("j"));
    servo::experiment::run(
        &common::shipped("paper-fig4.toml"),
        LawKind::Proposed,
        &joint,
        None,
    )
    .unwrap();
    let bytes = std::fs::read(dir.path().join("j/run.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(summary.channels.values().all(|c| c.topic != "/filter/pose"));
    // The filtered run's layout plots the four errors and sizes, in its layout tree; the joint
    // run's has no such plot.
    let layout = |run: &str| -> serde_json::Value {
        let text = std::fs::read_to_string(dir.path().join(run).join("foxglove-layout.json"));
        serde_json::from_str(&text.unwrap()).unwrap()
    };
    let filtered_layout = layout("f");
    let paths: Vec<&str> = filtered_layout["configById"]["Plot!filter"]["paths"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["value"].as_str().unwrap())
        .collect();
    assert_eq!(
        paths,
        [
            "/filter/pose.error_translation_mm",
            "/filter/pose.expected_translation_mm",
            "/filter/pose.error_rotation_deg",
            "/filter/pose.expected_rotation_deg"
        ]
    );
    assert!(filtered_layout["layout"]
        .to_string()
        .contains("\"Plot!filter\""));
    assert!(!layout("j").to_string().contains("Plot!filter"));
}
