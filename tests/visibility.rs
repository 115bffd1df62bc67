//! What the simulated camera measures: occlusion by other polygons and hidden back sides.

mod common;

use nalgebra::Vector3;
use servo::geometry::Pose;
use servo::world::World;

fn world(extra: &str) -> (servo::scene::Scene, World) {
    let s = common::parse(&common::scene_text("position = [0.0, 0.0, -0.2]", extra));
    let w = World::new(&s);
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
    let a = &s.planes[0];
    let mut hidden = 0;
    for f in a.features.clone() {
        let p = s.features[f].position;
        // Independent test: does the ray from the origin to p cross z = 0.5 inside the occluder?
        let hit = p * (0.5 / p.z);
        let behind = (-0.2..=-0.1).contains(&hit.x) && hit.y.abs() <= 0.2;
        assert_eq!(
            w.observe(&s.goal, f).is_none(),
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
    assert!((0..s.features.len()).all(|f| w.observe(&back, f).is_none()));
    // The same features are in front of that camera and inside its image: only the side hides them.
    let in_view = (0..s.features.len())
        .filter(|&f| {
            let p = back.inverse_transform_point(&s.features[f].position.into());
            s.camera
                .project(&p.coords)
                .is_some_and(|px| s.camera.contains(&px))
        })
        .count();
    assert!(in_view > 10);
    let (s2, _) = world("");
    let mut s2 = s2;
    for p in &mut s2.planes {
        p.two_sided = true;
    }
    let w2 = World::new(&s2);
    let seen = (0..s2.features.len())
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
    assert!((0..s.features.len()).all(|f| w.observe(&away, f).is_none()));
    let sideways = Pose::from_parts(
        Vector3::zeros().into(),
        nalgebra::UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 1.2),
    );
    assert!((0..s.features.len()).all(|f| w.observe(&sideways, f).is_none()));
}
