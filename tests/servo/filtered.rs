//! The filtered estimator in the closed loop (`[vision] estimator = "filtered"`; its equations
//! are tested against finite differences and Monte Carlo truth in `vision::filter`).

use crate::common;

use servo::control::{make_controller, LawKind};
use servo::sim::{self, Recorder, Status, StepRecord};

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
        self.sd.push(rec.pose_sd);
        Ok(())
    }
}

fn filtered(scene: &str) -> servo::scene::Scene {
    common::shipped(scene)
        .with("[vision]\nestimator = \"filtered\"")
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
        assert!(first < 5, "{name}: the filter starts at step {first}");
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
/// over 20 starts of each shipped scene of the fused laws, held for 500 steps, the proposed
/// law's largest speed there, over the oracle law's median speed there (`pbvs-oracle`, on the
/// true pose), is at most the joint estimate's (on `generic-planes` the same within 1%;
/// docs/laws.md has the figures).
#[test]
fn the_filtered_estimate_lowers_the_near_goal_speed() {
    for name in [
        "wall-crossing.toml",
        "paper-fig4.toml",
        "four-planes.toml",
        "generic-planes.toml",
    ] {
        let near = |estimator: &str, law: LawKind| {
            let base = common::shipped(name)
                .with(&format!(
                    "[vision]\nestimator = \"{estimator}\"\n[stop]\ntranslation = 1e-9\n\
                     rotation_deg = 1e-9\n[control]\nmax_steps = 500"
                ))
                .unwrap();
            let mut speeds = Vec::new();
            for i in 0..20 {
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
        twist
    }

    fn is_oracle(&self) -> bool {
        true
    }

    fn applied(&mut self, twist: &servo::geometry::Twist) {
        self.law.applied(twist);
    }
}

/// The filtered estimate against the joint one in the closed loop, over 10 starts of
/// `paper-fig4` and `four-planes` at 0.3 and 0.5 px: the mean rotation error and the mean error
/// of the translation's direction of the proposed law's estimate, within 2 cm of the goal and
/// farther. On `paper-fig4` the filter is the more accurate on both everywhere; on
/// `four-planes` on the rotation within 2 cm, and otherwise at most 4 times less accurate
/// (docs/laws.md has the figures).
#[test]
fn the_filtered_estimate_against_the_joint_one() {
    for name in ["paper-fig4.toml", "four-planes.toml"] {
        for sigma in [0.3, 0.5] {
            for far in [true, false] {
                let mean = |estimator: &str| {
                    let base = common::shipped(name)
                        .with(&format!(
                            "[vision]\nestimator = \"{estimator}\"\n[noise]\npixel_sigma = {sigma}"
                        ))
                        .unwrap();
                    let mut all = Vec::new();
                    for i in 0..10 {
                        let scene = servo::batch::run_scene(&base, 5, i).expect("a start");
                        let mut w = Watched {
                            law: make_controller(LawKind::Proposed, &scene.setup()),
                            errors: Vec::new(),
                            far,
                        };
                        sim::run(&scene, &mut w, &mut sim::NoRecorder, None).unwrap();
                        all.extend(w.errors);
                    }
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
                if name == "paper-fig4.toml" {
                    assert!(
                        filtered.0 < joint.0 && filtered.1 < joint.1,
                        "{name} {sigma} {far}"
                    );
                } else {
                    assert!(far || filtered.0 < joint.0, "{name} {sigma} px, near");
                    assert!(
                        filtered.0 <= 4.0 * joint.0 && filtered.1 <= 4.0 * joint.1,
                        "{name} {sigma} px {far}"
                    );
                }
            }
        }
    }
}
