//! What the simulated camera measures: occlusion by other polygons and hidden back sides.

use crate::common;

use nalgebra::Vector3;
use servo::geometry::Pose;
use servo::world::{Sight, World};

fn world(extra: &str) -> (servo::scene::Scene, World) {
    let s = common::parse(&common::scene_text("position = [0.0, 0.0, -0.2]", extra));
    let w = s.world();
    (s, w)
}

#[test]
fn a_point_behind_another_polygon_is_not_measured() {
    // An occluder between the camera and the left half of plane A.
    let (s, w) = world(
        r#"[[plane]]
name = "occluder"
vertices = [[-0.2, -0.2, 0.5], [-0.1, -0.2, 0.5], [-0.1, 0.2, 0.5], [-0.2, 0.2, 0.5]]
features = { grid = [2, 2] }
two_sided = true"#,
    );
    let a = &s.planes()[0];
    let mut hidden = 0;
    for f in a.features.clone() {
        let p = s.features()[f].position;
        // Independent test: does the ray from the origin to p cross z = 0.5 inside the occluder?
        let hit = p * (0.5 / p.z);
        let behind = (-0.2..=-0.1).contains(&hit.x) && hit.y.abs() <= 0.2;
        assert_eq!(
            w.observe(s.world_from_goal(), f).is_none(),
            behind,
            "feature {f} at {p}"
        );
        hidden += behind as usize;
    }
    assert!(
        hidden > 0 && hidden < a.features.len(),
        "the test must hide some but not all: {hidden}"
    );
}

#[test]
fn a_plane_seen_from_behind_is_not_measured_unless_two_sided() {
    let (s, w) = world("");
    // A camera beyond the planes, looking back at the origin: it sees their backs.
    let eye = Vector3::new(0.0, 0.0, 2.5);
    let back = Pose::from_parts(
        eye.into(),
        nalgebra::UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI),
    );
    assert!((0..s.features().len()).all(|f| w.observe(&back, f).is_none()));
    // The same features are in front of that camera and inside its image: only the side hides them.
    let in_view = (0..s.features().len())
        .filter(|&f| {
            let p = back.inverse_transform_point(&s.features()[f].position.into());
            s.believed_camera()
                .project(&p.coords)
                .is_some_and(|px| s.believed_camera().contains(&px))
        })
        .count();
    assert!(in_view > 10);
    let (s2, _) = world("");
    let two_sided: Vec<servo::scene::Plane> = s2
        .planes()
        .iter()
        .map(|p| servo::scene::Plane {
            two_sided: true,
            ..p.clone()
        })
        .collect();
    let w2 = World::new(*s2.true_camera(), &two_sided, s2.features());
    let seen = (0..s2.features().len())
        .filter(|&f| w2.observe(&back, f).is_some())
        .count();
    assert_eq!(seen, in_view, "two-sided planes are seen from behind");
}

#[test]
fn features_outside_the_image_or_behind_the_camera_are_not_measured() {
    let (s, w) = world("");
    let away = Pose::from_parts(
        Vector3::zeros().into(),
        nalgebra::UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI),
    );
    assert!((0..s.features().len()).all(|f| w.observe(&away, f).is_none()));
    let sideways = Pose::from_parts(
        Vector3::zeros().into(),
        nalgebra::UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 1.2),
    );
    assert!((0..s.features().len()).all(|f| w.observe(&sideways, f).is_none()));
}

/// The classification of `f` from `pose` by testing every other polygon on the line of sight
/// (what [`World::classify_from`] must agree with: its per-step pruning of pairs is only a
/// shortcut), or `None` when the feature is within rounding of the image border or of the
/// camera's plane (where two ways of projecting may disagree in the last bit).
/// The scene model a world is built from: a camera, its planes and their features.
struct Model {
    camera: servo::geometry::Intrinsics,
    planes: Vec<servo::scene::Plane>,
    features: Vec<servo::scene::Feature>,
}

impl Model {
    fn camera(&self) -> &servo::geometry::Intrinsics {
        &self.camera
    }
    fn planes(&self) -> &[servo::scene::Plane] {
        &self.planes
    }
    fn features(&self) -> &[servo::scene::Feature] {
        &self.features
    }
}

fn every_pair(s: &Model, pose: &Pose, f: usize) -> Option<Sight> {
    let feature = s.features()[f];
    let p = pose.inverse_transform_point(&feature.position.into());
    if p.z.abs() < 1e-6 {
        return None;
    }
    let Some(px) = s.camera().project(&p.coords) else {
        return Some(Sight::OutOfView);
    };
    if s.camera().border_distance(&px).abs() < 1e-6 {
        return None;
    }
    if !s.camera().contains(&px) {
        return Some(Sight::OutOfView);
    }
    let centre = pose.translation.vector;
    let plane = &s.planes()[feature.plane];
    let hidden = (!plane.two_sided && plane.polygon.signed_distance(&centre) <= 0.0)
        || s.planes().iter().enumerate().any(|(j, other)| {
            j != feature.plane && other.polygon.blocks_segment(&centre, &feature.position)
        });
    Some(if hidden {
        Sight::Hidden
    } else {
        Sight::Measured(px)
    })
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(300))]
    /// Random rectangles in front of the camera, tilted every way, some two-sided, seen from
    /// random poses: every feature is classified as testing every polygon says (over the 300
    /// cases, about 30% of the features are hidden, in 93% of the cases).
    #[test]
    fn occlusion_agrees_with_testing_every_polygon(
        rects in proptest::collection::vec(
            ((-0.3f64..0.3, -0.3f64..0.3, 0.4f64..1.5), (-1.0f64..1.0, -1.0f64..1.0, -0.5f64..0.5),
             (0.05f64..0.5, 0.05f64..0.5), proptest::bool::ANY),
            2..6,
        ),
        eye in (-0.3f64..0.3, -0.3f64..0.3, -0.4f64..0.2),
        turn in (-0.4f64..0.4, -0.4f64..0.4, -0.4f64..0.4),
    ) {
        // The two planes of the common scene, and the rectangles with a 4 x 3 grid of features
        // each (built directly: the scene's own checks would reject many of these layouts).
        let base = common::parse(&common::scene_text("position = [0.0, 0.0, -0.2]", ""));
        let mut s = Model {
            camera: **base.true_camera(),
            planes: base.planes().to_vec(),
            features: base.features().to_vec(),
        };
        for ((x, y, z), (a, b, c), (w, h), two_sided) in &rects {
            let r = nalgebra::Rotation3::new(Vector3::new(*a, *b, *c));
            let at = |u: f64, v: f64| Vector3::new(*x, *y, *z) + r * Vector3::new(u * w, v * h, 0.0);
            let corners = vec![at(-1.0, -1.0), at(1.0, -1.0), at(1.0, 1.0), at(-1.0, 1.0)];
            let plane = s.planes().len();
            let first = s.features().len();
            for i in 0..4 {
                for j in 0..3 {
                    let (u, v) = (-0.9 + 0.6 * i as f64, -0.8 + 0.8 * j as f64);
                    s.features.push(servo::scene::Feature { position: at(u, v), plane });
                }
            }
            s.planes.push(servo::scene::Plane {
                name: format!("R{plane}"),
                polygon: servo::geometry::Polygon::new(corners).expect("a rectangle"),
                two_sided: *two_sided,
                features: first..s.features().len(),
                texture: servo::model::Texture::Pattern {
                    pattern: servo::model::Pattern::Noise,
                    scale_m: 0.1,
                    contrast: 0.8,
                    seed: 0,
                },
            });
        }
        let w = World::new(servo::model::TrueCamera::new(s.camera), &s.planes, &s.features);
        let pose = Pose::from_parts(
            Vector3::new(eye.0, eye.1, eye.2).into(),
            nalgebra::UnitQuaternion::new(Vector3::new(turn.0, turn.1, turn.2)),
        );
        let view = w.viewpoint(&pose);
        for f in 0..s.features().len() {
            let Some(expected) = every_pair(&s, &pose, f) else { continue };
            let got = w.classify_from(&view, f);
            match (got, expected) {
                (Sight::Measured(a), Sight::Measured(b)) => {
                    proptest::prop_assert!((a - b).norm() < 1e-9, "feature {f}: {a} vs {b}")
                }
                (a, b) => proptest::prop_assert_eq!(a, b, "feature {}", f),
            }
        }
    }
}

/// The tracker's drift (`world/sensor.rs`): with `drift_time_constant_s = tau` it is an
/// Ornstein-Uhlenbeck process, each axis's standard deviation settling at
/// `drift_sigma / sqrt(1 - a^2)`, `a = exp(-dt / tau)` (2.35 drift_sigma for tau = 0.4 s, dt =
/// 40 ms): measured over 32 features x 4000 steps within 5%; the random walk of the same seed
/// keeps growing (its standard deviation after 4000 steps is `drift_sigma sqrt(4000)`, within
/// 20%: 64 samples).
#[test]
fn the_mean_reverting_drift_settles_at_its_stationary_spread_and_the_random_walk_does_not() {
    use servo::world::{Frame, Sensor, SyntheticTracker};
    for (tau, steps) in [(0.4, 5000usize), (0.0, 4000)] {
        let extra =
            format!("[noise]\ndrift_sigma = 0.1\ndrift_time_constant_s = {tau}\nseed = 9\n");
        let s = common::parse(&common::scene_text("position = [0.0, 0.0, -0.2]", &extra));
        let w = s.world();
        let mut sensor = SyntheticTracker::new(s.noise(), w.features().len());
        let mut frame = Frame::with_features(w.features().len());
        let (mut sum2, mut count) = (0.0, 0usize);
        for k in 0..steps {
            sensor.measure(&w, s.world_from_start(), &mut frame);
            let settled = if tau > 0.0 { k >= 1000 } else { k + 1 == steps };
            if !settled {
                continue;
            }
            for (m, t) in frame.measured.px.iter().zip(&frame.true_px) {
                if let (Some(m), Some(t)) = (m, t) {
                    let d = *m - *t;
                    sum2 += d.x * d.x + d.y * d.y;
                    count += 2;
                }
            }
        }
        assert!(count >= 64, "{count} samples");
        let sd = (sum2 / count as f64).sqrt();
        if tau > 0.0 {
            let a: f64 = (-s.control().dt / tau).exp();
            let expected = 0.1 / (1.0 - a * a).sqrt();
            assert!(
                (sd / expected - 1.0).abs() < 0.05,
                "mean-reverting: {sd} against {expected}"
            );
        } else {
            let expected = 0.1 * (steps as f64).sqrt();
            assert!(
                (sd / expected - 1.0).abs() < 0.20,
                "random walk: {sd} against {expected}"
            );
        }
    }
}
