//! The rendered view (`/camera/image`) against an independent ray cast: at every pixel centre,
//! the nearest plane polygon met by the ray through it, in its colour (darker on the hidden
//! side of a one-sided plane), or the background.

use crate::common;

use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use servo::geometry::Pose;
use servo::scene::Scene;
use servo::world::PLANE_COLORS;

/// What the ray through pixel centre `(u, v)` from `pose` meets: the colour, or `None` when
/// rounding could decide it (the ray within 1e-7 of the depth of a polygon edge, or two
/// surfaces at depths within 1e-5 of each other).
fn ray_cast(scene: &Scene, pose: &Pose, u: f64, v: f64) -> Option<[u8; 3]> {
    let Some((i, ..)) = common::nearest_hit(scene, pose, u, v)? else {
        return Some([38, 38, 42]);
    };
    let plane = &scene.planes()[i];
    let front = plane.in_camera(pose).1 > 0.0 || plane.two_sided;
    let shade = if front { 1.0 } else { 0.45f32 };
    Some(PLANE_COLORS[i % PLANE_COLORS.len()].map(|c| (c as f32 * shade).round() as u8))
}

#[test]
fn the_view_is_the_nearest_polygon_at_every_pixel_centre() {
    for name in [
        "paper-fig4.toml",
        "four-planes.toml",
        "wall-crossing.toml",
        "paper-fig3.toml",
    ] {
        check_views(&common::shipped(name), name);
    }
}

/// Through a distorting lens (each model), where edges are imaged as curves and the picture
/// is ray cast: the nearest polygon at every pixel centre still.
#[test]
fn the_view_through_a_lens_is_the_nearest_polygon_at_every_pixel_centre() {
    for lens in [
        "{ model = \"brown\", k1 = -0.4, k2 = 0.25, k3 = -0.08, p1 = -0.002, p2 = 0.003 }",
        "{ model = \"fisheye\", k1 = -0.3, k2 = 0.1 }",
    ] {
        for name in ["four-planes.toml", "wall-crossing.toml"] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("configs")
                .join(name);
            let text = std::fs::read_to_string(&path).unwrap().replacen(
                "[camera]\n",
                &format!("[camera]\ndistortion = {lens}\n"),
                1,
            );
            let scene = common::parse(&text);
            assert!(scene.true_camera().lens().is_some());
            check_views(&scene, &format!("{name} {lens}"));
        }
    }
}

/// The picture at the goal, the start and four poses around the goal against [`ray_cast`].
fn check_views(scene: &Scene, name: &str) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let mut renderer = scene.renderer();
    let (w, h) = (
        scene.believed_camera().width,
        scene.believed_camera().height,
    );
    for k in 0..6 {
        // The goal, the start, and poses around the goal (0.3 m, 25 deg).
        let pose = match k {
            0 => *scene.world_from_goal(),
            1 => *scene.world_from_start(),
            _ => {
                let mut p = *scene.world_from_goal();
                p.translation.vector += Vector3::from_fn(|_, _| rng.gen_range(-0.3..0.3));
                let axis = Vector3::from_fn(|_, _| rng.gen_range(-1.0..1.0));
                p.rotation =
                    UnitQuaternion::new(axis.normalize() * 25f64.to_radians()) * p.rotation;
                p
            }
        };
        let picture = renderer.render(&pose);
        let (mut checked, mut undecided, mut colours) = (0, 0, std::collections::BTreeSet::new());
        for j in 0..h {
            for i in 0..w {
                let got = picture.rgb(i, j);
                colours.insert(got);
                let Some(want) = ray_cast(scene, &pose, i as f64 + 0.5, j as f64 + 0.5) else {
                    undecided += 1;
                    continue;
                };
                assert_eq!(got, want, "{name} pose {k}: pixel ({i}, {j})");
                checked += 1;
            }
        }
        assert!(
            undecided * 1000 < checked,
            "{name} pose {k}: {undecided} pixels undecided"
        );
        if k == 0 {
            // The goal view shows every plane.
            assert!(colours.len() > scene.planes().len(), "{name}: {colours:?}");
        }
    }
}

/// `same_view` (a picture resent instead of rendered) holds for poses whose pictures differ by
/// less than the tolerance at every polygon corner, checked against the corners' own pixels.
#[test]
fn the_same_view_is_within_its_tolerance_at_every_corner() {
    let scene = common::shipped("paper-fig4.toml");
    let renderer = scene.renderer();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let corners: Vec<Vector3<f64>> = scene
        .planes()
        .iter()
        .flat_map(|p| p.polygon.vertices().iter().copied())
        .collect();
    let (mut same, mut differ) = (0, 0);
    for _ in 0..400 {
        let a = *scene.world_from_goal();
        let mut b = a;
        let size = 10f64.powf(rng.gen_range(-5.0..-2.0));
        b.translation.vector += Vector3::from_fn(|_, _| rng.gen_range(-size..size));
        let axis = Vector3::from_fn(|_, _| rng.gen_range(-1.0..1.0)).normalize();
        b.rotation = UnitQuaternion::new(axis * size) * b.rotation;
        let moved = corners
            .iter()
            .map(|v| {
                let p = scene
                    .believed_camera()
                    .project(&(a.inverse() * nalgebra::Point3::from(*v)).coords);
                let q = scene
                    .believed_camera()
                    .project(&(b.inverse() * nalgebra::Point3::from(*v)).coords);
                (p.unwrap() - q.unwrap()).norm()
            })
            .fold(0.0, f64::max);
        let said = renderer.same_view(&a, &b, 0.5);
        assert_eq!(said, moved < 0.5, "corners moved by {moved} px");
        if said {
            same += 1;
        } else {
            differ += 1;
        }
    }
    assert!(same > 50 && differ > 50, "{same} same, {differ} differ");
}
