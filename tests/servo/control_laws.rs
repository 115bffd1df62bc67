//! The control laws' formulas against finite differences of the true motion.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use servo::control::point_rotation;
use servo::geometry::{Normalized, Twist};

#[test]
fn point_rotation_moves_the_point_straight_to_its_goal() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for _ in 0..2000 {
        let p = Vector3::new(
            rng.gen_range(-0.5..0.5),
            rng.gen_range(-0.4..0.4),
            rng.gen_range(0.3..3.0),
        );
        let x = Normalized::new(p.x / p.z, p.y / p.z);
        let goal = Normalized::new(rng.gen_range(-0.4..0.4), rng.gen_range(-0.3..0.3));
        let v = Vector3::new(
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
        );
        let w_z = rng.gen_range(-1.0..1.0);
        let gain = rng.gen_range(0.1..2.0);
        let w = point_rotation(&x, &goal, p.z, &v, w_z, gain);
        let xi = Twist::new(v, Vector3::new(w.x, w.y, w_z));
        let got = crate::common::image_velocity(&p, &xi);
        let want = -(x - goal) * gain;
        assert!(
            (got - want).norm() < 1e-6 * (1.0 + want.norm()),
            "x_dot = {got}, wanted {want}"
        );
    }
}

/// With nothing measured, every image-based law says why, as a typed error whose text is the
/// run's reason; the oracle needs no image.
#[test]
fn with_no_feature_measured_every_law_is_lost_for_its_own_reason() {
    use servo::control::{make_controller, ControlError, Diagnostics, LawKind, Lost};
    use servo::vision::parallax::ParallaxError;
    use servo::vision::VisionError;
    use servo::world::Frame;
    let scene = crate::common::shipped("paper-fig4.toml");
    let frame = Frame::with_features(scene.features().len());
    let goal_px: Vec<_> = {
        let world = scene.world();
        let view = world.viewpoint(scene.world_from_goal());
        (0..scene.features().len())
            .map(|f| world.observe_from(&view, f))
            .collect()
    };
    for law in LawKind::ALL {
        let mut c = make_controller(law, &scene.setup());
        let mut diag = Diagnostics::for_planes(scene.planes().len());
        let obs = crate::common::observation(&scene, &frame, &goal_px, c.as_ref());
        let got = c.compute(&obs, &mut diag);
        let expected = match law {
            LawKind::PbvsOracle => {
                assert!(got.is_ok(), "{law}: {got:?}");
                continue;
            }
            // The baselines estimate from one plane unless `[control] homography = "fused"`.
            LawKind::SinglePlane | LawKind::Pbvs | LawKind::TwoHalfD
                if !scene.control().fused_homography =>
            {
                ControlError::Lost(Lost::Vision(VisionError::NoPlaneToUse))
            }
            // IBVS's depths are fixed ones: it needs points, not a homography.
            LawKind::Ibvs => ControlError::Lost(Lost::TooFewDepths { count: 0 }),
            // Too few points is a lost step; only points without parallax are unsupported.
            LawKind::VirtualParallax => {
                ControlError::Lost(Lost::Parallax(ParallaxError::TooFewPoints(0)))
            }
            _ => ControlError::Lost(Lost::Vision(VisionError::NoPlane)),
        };
        assert_eq!(got, Err(expected.clone()), "{law}");
        assert!(expected.to_string().starts_with("lost: "), "{expected}");
    }
}

/// Only the oracle is given the ground truth; observed without it, it says so.
#[test]
fn only_the_oracle_reads_the_ground_truth() {
    use servo::control::{make_controller, ControlError, Diagnostics, LawKind};
    let scene = crate::common::shipped("paper-fig4.toml");
    for law in LawKind::ALL {
        let c = make_controller(law, &scene.setup());
        assert_eq!(c.is_oracle(), law == LawKind::PbvsOracle, "{law}");
    }
    let frame = servo::world::Frame::with_features(scene.features().len());
    let goal_px = vec![None; scene.features().len()];
    let mut oracle = make_controller(LawKind::PbvsOracle, &scene.setup());
    let pbvs = make_controller(LawKind::Pbvs, &scene.setup());
    // An observation made for a law that is not an oracle holds no truth.
    let obs = crate::common::observation(&scene, &frame, &goal_px, pbvs.as_ref());
    assert!(obs.truth.is_none());
    let mut diag = Diagnostics::for_planes(scene.planes().len());
    assert_eq!(oracle.compute(&obs, &mut diag), Err(ControlError::NoTruth));
}

/// The `source` column's texts, one per kind of source.
#[test]
fn every_twist_source_has_its_column_text() {
    use servo::control::TwistSource;
    use servo::vision::Rule;
    let names = ["A".to_string(), "wall 2".to_string()];
    let cases = [
        (TwistSource::None, ""),
        (TwistSource::Truth, "truth"),
        (TwistSource::AllPoints, "all-points"),
        (
            TwistSource::Plane {
                plane: 1,
                rule: Rule::GoalNormal,
            },
            "plane:wall 2/goal-normal",
        ),
        (
            TwistSource::Fused {
                rule: Rule::Subspace,
            },
            "fused/subspace",
        ),
        (TwistSource::Triplet([3, 14, 15]), "triplet:3-14-15"),
    ];
    for (source, text) in cases {
        assert_eq!(source.text(&names), text, "{source:?}");
    }
}
