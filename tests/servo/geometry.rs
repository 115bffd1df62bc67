//! SE(3), theta-u and projection against independent constructions, over random inputs.

use nalgebra::{Point2, Rotation3, Unit, Vector3};
use proptest::prelude::*;
use servo::geometry::{exp_se3, log_se3, theta_u, Intrinsics, Twist};

fn vec3(r: f64) -> impl Strategy<Value = Vector3<f64>> {
    (-r..r, -r..r, -r..r).prop_map(|(x, y, z)| Vector3::new(x, y, z))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// The point interaction matrix is the derivative of the image point under the camera's
    /// twist: `L xi` against central differences of the exact motion, to 1e-6.
    #[test]
    fn the_point_interaction_matrix_is_the_image_velocity(
        p in (-0.8..0.8f64, -0.6..0.6f64, 0.2..5.0f64), v in vec3(1.0), w in vec3(1.0),
    ) {
        let p = Vector3::new(p.0 * p.2, p.1 * p.2, p.2);
        let x = servo::geometry::Normalized::new(p.x / p.z, p.y / p.z);
        let xi = Twist::new(v, w);
        let want = crate::common::image_velocity(&p, &xi);
        let got = servo::geometry::point_interaction(&x, p.z) * xi;
        prop_assert!((got - want).norm() < 1e-6 * (1.0 + want.norm()), "{got} vs {want}");
    }

    /// exp then log returns the twist (rotation angle below pi), to 1e-9.
    #[test]
    fn exp_log_round_trip(v in vec3(3.0), axis in vec3(1.0), angle in 0.0..3.1f64) {
        prop_assume!(axis.norm() > 1e-3);
        let w = axis.normalize() * angle;
        let xi = Twist::new(v, w);
        let back = log_se3(&exp_se3(&xi));
        prop_assert!((back - xi).norm() < 1e-9 * (1.0 + xi.norm()), "{xi} -> {back}");
    }

    /// The rotation of exp agrees with nalgebra's independent axis-angle construction, and its
    /// translation with integrating the screw motion numerically.
    #[test]
    fn exp_matches_screw_integration(v in vec3(1.0), w in vec3(2.0)) {
        let xi = Twist::new(v, w);
        let pose = exp_se3(&xi);
        let r = Rotation3::new(w);
        prop_assert!((pose.rotation.to_rotation_matrix().matrix() - r.matrix()).norm() < 1e-12);
        // p' = R(s) v, p(0) = 0, integrated with midpoint rule over 1000 steps.
        let n = 1000;
        let mut p = Vector3::zeros();
        for k in 0..n {
            let s = (k as f64 + 0.5) / n as f64;
            p += Rotation3::new(w * s) * v / n as f64;
        }
        prop_assert!((pose.translation.vector - p).norm() < 1e-6);
    }

    /// theta-u of nalgebra's rotation from axis-angle gives back the axis-angle, at every angle
    /// in [0, pi), including tiny ones.
    #[test]
    fn theta_u_inverts_rodrigues(axis in vec3(1.0), log_angle in -12.0..0.49f64) {
        prop_assume!(axis.norm() > 1e-3);
        let angle = 10f64.powf(log_angle).min(std::f64::consts::PI - 1e-6);
        let tu = axis.normalize() * angle;
        let r = Rotation3::new(tu);
        let back = theta_u(r.matrix());
        prop_assert!((back - tu).norm() < 1e-12 + 1e-9 * angle, "{tu} -> {back}");
    }

    /// Projection then back-projection at the true depth gives the point back.
    #[test]
    fn projection_round_trip(x in -2.0..2.0f64, y in -2.0..2.0f64, z in 0.1..10.0f64) {
        let cam = Intrinsics { width: 640, height: 480, fx: 800.0, fy: 700.0, cx: 320.0, cy: 240.0 };
        let p = Vector3::new(x, y, z);
        let px = cam.project(&p).unwrap();
        let m = cam.to_normalized(&px);
        prop_assert!((Vector3::new(m.x, m.y, 1.0) * z - p).norm() < 1e-12 * (1.0 + p.norm()));
        let k = cam.k() * Vector3::new(x / z, y / z, 1.0);
        prop_assert!((Point2::new(k.x, k.y) - *px).norm() < 1e-9);
    }
}

#[test]
fn theta_u_at_zero_and_near_pi() {
    assert_eq!(theta_u(&nalgebra::Matrix3::identity()), Vector3::zeros());
    for axis in [
        Vector3::x(),
        Vector3::y(),
        Vector3::z(),
        Vector3::new(1.0, -2.0, 0.5),
    ] {
        let axis = Unit::new_normalize(axis);
        for angle in [
            std::f64::consts::PI,
            std::f64::consts::PI - 1e-9,
            std::f64::consts::PI - 1e-5,
        ] {
            let r = Rotation3::from_axis_angle(&axis, angle);
            let tu = theta_u(r.matrix());
            assert!(tu.iter().all(|c| c.is_finite()));
            assert!(
                (tu.norm() - angle).abs() < 1e-8,
                "angle {angle}: {}",
                tu.norm()
            );
            // At pi the axis is defined up to sign.
            assert!(tu.normalize().dot(&axis).abs() > 1.0 - 1e-9);
            assert!((Rotation3::new(tu).matrix() - r.matrix()).norm() < 1e-8);
        }
    }
    // Tiny rotations: no 0/0.
    let tiny = Rotation3::new(Vector3::new(1e-15, -2e-15, 3e-15));
    assert!((theta_u(tiny.matrix()) - Vector3::new(1e-15, -2e-15, 3e-15)).norm() < 1e-20);
}
