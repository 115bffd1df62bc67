//! 2 1/2 D visual servoing (Malis, Chaumette and Boudet, IEEE TRA 15(2), 1999),
//! on one plane's homography at a time (or the fused one).
//!
//! Features `s = (x, y, log(Z/Z*), theta u)` of one reference point and the rotation
//! `R = c*Rc`. With `e_v = (x - x*, y - y*, log(Z/Z*))`:
//! `w = -lambda theta u`, `v = -Z L_v^-1 (lambda e_v + L_vw w)`, with
//! `L_v^-1 = [[-1, 0, -x], [0, -1, -y], [0, 0, -1]]` and
//! `L_vw = [[xy, -(1+x^2), y], [1+y^2, -xy, -x], [-y, x, 0]]`.
//! `Z/Z* = 1 / (H_i p)_3` from the point's plane homography (current -> goal,
//! `(Z*/Z) p* = H p`), `Z` its depth in the scale of `d*_hat` as for the proposed law.

use super::{
    ControlError, Controller, Diagnostics, HomographyEstimator, Lost, Observation, ReferencePoint,
};
use crate::geometry::{theta_u, Normalized, Twist};
use nalgebra::{Matrix3, Vector3};

#[derive(Debug)]
/// 2 1/2 D visual servoing (Malis, Chaumette and Boudet 1999) on the reference point and the
/// estimated rotation.
pub struct TwoHalfD {
    estimator: HomographyEstimator,
    reference: ReferencePoint,
    gain_v: f64,
    gain_w: f64,
}

impl TwoHalfD {
    /// The law on `estimator`'s motion, steering the `reference` point, with gains `gain_v`
    /// (translation) and `gain_w` (rotation).
    pub fn new(
        estimator: HomographyEstimator,
        reference: ReferencePoint,
        gain_v: f64,
        gain_w: f64,
    ) -> Self {
        Self {
            estimator,
            reference,
            gain_v,
            gain_w,
        }
    }
}

impl Controller for TwoHalfD {
    fn compute(
        &mut self,
        obs: &Observation,
        diag: &mut Diagnostics,
    ) -> Result<Twist, ControlError> {
        let step = self.estimator.step(obs, diag)?;
        let (f, x, x_goal) = step.reference(&mut self.reference, obs)?;
        let p = Vector3::new(x.x, x.y, 1.0);
        let h = step
            .est
            .plane_motion(step.plane_of(f))
            .map_or(step.est.h, |(h, _)| *h);
        let ratio = (h * p).z; // Z*/Z
        if ratio.is_nan() || ratio <= 1e-9 {
            return Err(Lost::ReferenceBehindGoal.into());
        }
        let z = step.depth(f, &x);
        // With latency compensation, the point as the camera the twist acts on will see it:
        // its depth ratio follows its depth.
        let (x_ahead, z_ahead) = step.ahead(&x, z).ok_or(Lost::ReferenceBehindCamera)?;
        let twist = two_half_d_twist(
            &x_ahead,
            &x_goal,
            ratio * (z / z_ahead),
            z_ahead,
            &step.rotation(),
            self.gain_v,
            self.gain_w,
        );
        self.estimator.commanded(&twist);
        Ok(twist)
    }

    fn applied(&mut self, twist: &Twist) {
        self.estimator.applied(twist);
    }
}

/// The 2 1/2 D twist (module doc) for the reference point at normalised `x` with goal
/// `x_goal`, depth ratio `Z*/Z = ratio`, depth `z` and rotation `R = c*Rc`.
pub fn two_half_d_twist(
    x: &Normalized,
    x_goal: &Normalized,
    ratio: f64,
    z: f64,
    r: &Matrix3<f64>,
    gain_v: f64,
    gain_w: f64,
) -> Twist {
    let w = -theta_u(r) * gain_w;
    let e_v = Vector3::new(x.x - x_goal.x, x.y - x_goal.y, -ratio.ln());
    let l_v_inv = Matrix3::new(-1.0, 0.0, -x.x, 0.0, -1.0, -x.y, 0.0, 0.0, -1.0);
    // The rotation columns of the point's interaction matrix, and of the log depth
    // `d(log Z)/dt = ... + (-y, x, 0) w`.
    let l_w = crate::geometry::point_interaction(x, z)
        .fixed_view::<2, 3>(0, 3)
        .into_owned();
    let mut l_vw = Matrix3::zeros();
    l_vw.fixed_view_mut::<2, 3>(0, 0).copy_from(&l_w);
    l_vw.set_row(2, &nalgebra::RowVector3::new(-x.y, x.x, 0.0));
    let v = -(l_v_inv * (e_v * gain_v + l_vw * w)) * z;
    Twist::new(v, w)
}
