//! The control laws' formulas against finite differences of the true motion.

use nalgebra::{Point2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use servo::control::point_rotation;
use servo::geometry::{exp_se3, Pose, Twist};

/// Image velocity of a static point `p` (camera frame) under the twist, by central differences
/// of the exact motion.
fn image_velocity(p: &Vector3<f64>, xi: &Twist) -> nalgebra::Vector2<f64> {
    let h = 1e-6;
    let at = |s: f64| {
        let cam: Pose = exp_se3(&(xi * s));
        let q = cam.inverse_transform_point(&(*p).into());
        nalgebra::Vector2::new(q.x / q.z, q.y / q.z)
    };
    (at(h) - at(-h)) / (2.0 * h)
}

#[test]
fn point_rotation_moves_the_point_straight_to_its_goal() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for _ in 0..2000 {
        let p = Vector3::new(
            rng.gen_range(-0.5..0.5),
            rng.gen_range(-0.4..0.4),
            rng.gen_range(0.3..3.0),
        );
        let x = Point2::new(p.x / p.z, p.y / p.z);
        let goal = Point2::new(rng.gen_range(-0.4..0.4), rng.gen_range(-0.3..0.3));
        let v = Vector3::new(
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
        );
        let w_z = rng.gen_range(-1.0..1.0);
        let gain = rng.gen_range(0.1..2.0);
        let w = point_rotation(&x, &goal, p.z, &v, w_z, gain);
        let xi = Twist::new(v.x, v.y, v.z, w.x, w.y, w_z);
        let got = image_velocity(&p, &xi);
        let want = -(x - goal) * gain;
        assert!(
            (got - want).norm() < 1e-6 * (1.0 + want.norm()),
            "x_dot = {got}, wanted {want}"
        );
    }
}
