//! `servo validate`'s description of a valid scene.

use servo::scene::Scene;

/// A short human-readable description of a valid scene.
pub fn describe(s: &Scene) -> String {
    let world = s.world();
    // One viewpoint each for the start and the goal (not one per plane).
    let (from_start, from_goal) = (
        world.viewpoint(s.world_from_start()),
        world.viewpoint(s.world_from_goal()),
    );
    let seen = |view, range: std::ops::Range<usize>| {
        range
            .filter(|&f| world.observe_from(view, f).is_some())
            .count()
    };
    let rel = s.world_from_goal().inverse() * s.world_from_start();
    let mut out = format!(
        "scene {:?}: valid\n  camera {}x{} px, f = ({}, {}), c = ({}, {})\n  start -> goal: {:.3} m, {:.1} deg\n  law {}, gain {}, dt {} s, max_steps {}\n  noise: pixel {} px, drift {} px/step, seed {}\n  planes:\n",
        s.name(),
        s.true_camera().width,
        s.true_camera().height,
        s.true_camera().fx,
        s.true_camera().fy,
        s.true_camera().cx,
        s.true_camera().cy,
        rel.translation.vector.norm(),
        rel.rotation.angle().to_degrees(),
        s.control().law,
        s.control().gain,
        s.control().dt,
        s.control().max_steps,
        s.noise().pixel_sigma,
        s.noise().drift_sigma,
        s.noise().seed,
    );
    for p in s.planes() {
        out += &format!(
            "    {:<12} {:>3} features, {:>3} seen from the start, {:>3} from the goal{}\n",
            p.name,
            p.features.len(),
            seen(&from_start, p.features.clone()),
            seen(&from_goal, p.features.clone()),
            if p.two_sided { ", two-sided" } else { "" }
        );
    }
    let (b, t) = (s.believed_camera(), s.true_camera());
    if **b != **t {
        out += &format!(
            "  the laws believe f = ({}, {}), c = ({}, {})\n",
            b.fx, b.fy, b.cx, b.cy
        );
    }
    let lens = |l: Option<&servo::geometry::Distortion>| match l {
        None => "none (a pinhole)".to_string(),
        Some(servo::geometry::Distortion::Brown(b)) => format!(
            "brown, k = ({}, {}, {}), p = ({}, {})",
            b.k1, b.k2, b.k3, b.p1, b.p2
        ),
        Some(servo::geometry::Distortion::Fisheye(f)) => {
            format!("fisheye, k = ({}, {}, {}, {})", f.k1, f.k2, f.k3, f.k4)
        }
    };
    if t.lens().is_some() {
        out += &format!(
            "  lens distortion: {}
",
            lens(t.lens())
        );
    }
    if b.lens() != t.lens() {
        out += &format!(
            "  the laws correct for lens distortion {}
",
            lens(b.lens())
        );
    }
    if let Some(x) = s.hand_eye() {
        out += &format!(
            "  the camera is mounted {:.4} m and {:.2} deg off the commanded frame\n",
            x.translation.vector.norm(),
            x.rotation.angle().to_degrees()
        );
    }
    out
}
