//! Numerical faults: every law stops or falls back with a named status, never a panic or a
//! non-finite twist.

use crate::common;

use servo::control::{make_controller, LawKind};
use servo::sim::{self, Recorder, Status, StepRecord};

struct Finite;

impl Recorder for Finite {
    fn record(&mut self, rec: &StepRecord) -> std::io::Result<()> {
        assert!(rec.twist.is_finite(), "a non-finite twist was applied");
        Ok(())
    }
}

fn every_law(text: &str) -> Vec<(LawKind, Status, String)> {
    let scene = common::parse(text)
        .with("[control]\nmax_steps = 300")
        .unwrap();
    LawKind::ALL
        .iter()
        .map(|&law| {
            let mut c = make_controller(law, &scene.setup());
            let out = sim::run(&scene, c.as_mut(), &mut Finite, None).unwrap();
            assert!(!out.reason.is_empty());
            (law, out.status, out.reason)
        })
        .collect()
}

#[test]
fn features_all_on_one_line_give_no_homography() {
    // Plane A's features on one line; plane B is the only usable one.
    let text = common::scene_text("position = [0.05, 0.0, -0.2]", "").replacen(
        "features = { grid = [4, 4] }",
        "features = { points = [[-0.25, 0.0, 1.0166666666666666], [-0.2, 0.0, 1.0333333333333334], [-0.1, 0.0, 1.0666666666666667], [-0.05, 0.0, 1.0833333333333333]] }",
        1,
    );
    for (law, status, reason) in every_law(&text) {
        // Virtual parallax needs 5 points off its plane; the 4 on A's line are too few.
        let ok = matches!(status, Status::Converged | Status::MaxSteps)
            || (law == LawKind::VirtualParallax && status == Status::Unsupported);
        assert!(ok, "{law}: {status:?} {reason}");
    }
    // With only the collinear plane, the homography laws stop with a named status.
    let only_a = text[..text.find("[[plane]]\nname = \"B\"").unwrap()].to_string();
    for (law, status, reason) in every_law(&only_a) {
        match law {
            LawKind::PbvsOracle => assert_eq!(status, Status::Converged),
            _ => {
                assert!(
                    matches!(status, Status::Lost | Status::Unsupported),
                    "{law}: {status:?}"
                );
                assert!(
                    reason.contains("homography")
                        || reason.contains("parallax")
                        || reason.contains("points"),
                    "{law}: {reason}"
                );
            }
        }
    }
}

#[test]
fn a_camera_in_a_plane_or_nearly_touching_one_ends_with_a_status() {
    // The start camera in the extension of plane B (it sees B edge-on), then nearly touching A.
    let on_b = "position = [0.45, 0.0, 0.875]\nlook_at = [0.0, 0.0, 1.0]";
    let at_a = "position = [-0.15, 0.0, 1.04]\nlook_at = [-0.15, 0.0, 2.0]";
    let mut accepted = 0;
    for start in [on_b, at_a] {
        let text = common::scene_text(start, "");
        match servo::scene::Scene::parse(std::path::Path::new("t.toml"), &text) {
            Err(e) => assert!(e.to_string().contains("start"), "{e}"),
            Ok(_) => {
                accepted += 1;
                // The edge-on plane gives the homography laws nothing sound: they may be lost
                // or stop at max_steps, but never diverge; the oracle needs no image.
                for (law, status, reason) in every_law(&text) {
                    let ok = match law {
                        LawKind::PbvsOracle => {
                            matches!(status, Status::Converged | Status::MaxSteps)
                        }
                        _ => matches!(
                            status,
                            Status::Converged
                                | Status::MaxSteps
                                | Status::Lost
                                | Status::Unsupported
                        ),
                    };
                    assert!(ok, "{start:?} {law}: {status:?} ({reason})");
                }
            }
        }
    }
    assert!(
        accepted >= 1,
        "neither start is a valid scene: the test checks nothing"
    );
}

/// A law built outside the crate (a Python law) that fails ends the run `error`, one that
/// returns something that is not a twist ends it `diverged`, each at its first step with the
/// law's words in the reason and a zero twist recorded; a finished run's status reads back.
#[test]
fn an_outside_laws_failure_is_an_error_and_its_non_twist_a_divergence() {
    use servo::control::{ControlError, Controller, Diagnostics, Observation};
    struct Failing(ControlError);
    impl Controller for Failing {
        fn compute(
            &mut self,
            _: &Observation,
            _: &mut Diagnostics,
        ) -> Result<servo::geometry::Twist, ControlError> {
            Err(self.0.clone())
        }
    }
    let scene = common::shipped("paper-fig4.toml");
    for (error, status, words) in [
        (
            ControlError::Failed("Traceback: ValueError".into()),
            Status::Error,
            "the law failed: Traceback: ValueError",
        ),
        (
            ControlError::NotATwist("5 numbers".into()),
            Status::Diverged,
            "the law returned no twist: 5 numbers",
        ),
    ] {
        let out = sim::run(&scene, &mut Failing(error), &mut Finite, None).unwrap();
        assert_eq!((out.status, out.steps), (status, 1));
        assert_eq!(out.reason, words);
        assert_eq!(Status::from_name(status.name()), Some(status));
    }
}
