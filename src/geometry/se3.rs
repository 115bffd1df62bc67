//! SE(3) exponential/logarithm and the theta-u (axis-angle) parameterisation of rotations.

use super::Twist;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// A rigid transform `aTb`, `P_a = R P_b + t`: named `a_from_b` in the code (`world_from_camera`
/// is `wTc`, the camera pose in the world frame; `goal_from_current` is `c*Tc`).
pub type Pose = Isometry3<f64>;

/// The skew-symmetric matrix `[a]x` with `[a]x b = a x b`.
pub fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// Coefficients `(sin t / t, (1 - cos t) / t^2, (t - sin t) / t^3)` of the SE(3) exponential.
/// `1 - cos t` is computed as `2 sin^2(t/2)` (no cancellation); `t - sin t` cancels for small
/// `t`, so below `t = 0.1` its Taylor series (to `t^6`, truncation below 1e-16) is used.
fn exp_coefficients(theta: f64) -> (f64, f64, f64) {
    let t2 = theta * theta;
    if theta < 1e-8 {
        return (1.0, 0.5, 1.0 / 6.0);
    }
    let half = (0.5 * theta).sin();
    let a = theta.sin() / theta;
    let b = 2.0 * half * half / t2;
    let c = if theta < 0.1 {
        1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0 - t2 * t2 * t2 / 362_880.0
    } else {
        (theta - theta.sin()) / (t2 * theta)
    };
    (a, b, c)
}

/// The exponential of a twist: the pose reached after moving with the constant twist `xi` for
/// unit time, `exp([v, w]) = (exp([w]x), V v)` with
/// `V = I + (1 - cos t)/t^2 [w]x + (t - sin t)/t^3 [w]x^2`, `t = |w|`.
pub fn exp_se3(xi: &Twist) -> Pose {
    let (v, w) = (xi.linear(), xi.angular());
    let theta = w.norm();
    let (a, b, c) = exp_coefficients(theta);
    let k = skew(&w);
    let k2 = k * k;
    let rotation = Matrix3::identity() + k * a + k2 * b;
    let v_mat = Matrix3::identity() + k * b + k2 * c;
    let rotation =
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation));
    Isometry3::from_parts(Translation3::from(v_mat * v), rotation)
}

/// The logarithm of a pose: the twist `xi` with `exp_se3(xi) = pose`, rotation angle in `[0, pi]`.
pub fn log_se3(pose: &Pose) -> Twist {
    let w = theta_u(pose.rotation.to_rotation_matrix().matrix());
    let theta = w.norm();
    let k = skew(&w);
    // V^-1 = I - [w]x / 2 + (1 - a / (2 b)) / t^2 [w]x^2, with a, b from exp_coefficients.
    // The closed form cancels for small t: Taylor series to t^6 below t = 0.1.
    let t2 = theta * theta;
    let coeff = if theta < 0.1 {
        1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30_240.0 + t2 * t2 * t2 / 1_209_600.0
    } else {
        let (a, b, _) = exp_coefficients(theta);
        (1.0 - a / (2.0 * b)) / (theta * theta)
    };
    let v_inv = Matrix3::identity() - k * 0.5 + k * k * coeff;
    let v = v_inv * pose.translation.vector;
    Twist::new(v, w)
}

/// The theta-u vector (rotation axis times angle, angle in `[0, pi]`) of a rotation matrix.
///
/// Computed through the unit quaternion (Shepperd's method in nalgebra), so that it stays
/// accurate at `theta -> 0` (no division by `sin theta`) and at `theta -> pi` (no division by
/// `R - R^T`, which vanishes there).
pub fn theta_u(r: &Matrix3<f64>) -> Vector3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    let (mut w, mut v) = (q.w, q.imag());
    if w < 0.0 {
        w = -w;
        v = -v;
    }
    let s = v.norm();
    if s < 1e-300 {
        return Vector3::zeros();
    }
    let theta = 2.0 * s.atan2(w);
    // theta / sin(theta / 2): series below 1e-8 where the ratio is 2 to machine precision.
    let scale = if s < 1e-8 { 2.0 / w } else { theta / s };
    v * scale
}

/// The rotation angle of `r` in radians, in `[0, pi]`.
pub fn rotation_angle(r: &Matrix3<f64>) -> f64 {
    theta_u(r).norm()
}
