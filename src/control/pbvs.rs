//! The 3D (position-based) law: `v = -lambda_v R^T t`, `w = -lambda_w theta u`.
//!
//! `(R, t) = C*TC` is the pose of the current camera in the goal frame (`P* = R P + t`), so
//! the camera centre seen from the goal is `t` and `dt/dt = R v = -lambda_v t`: a straight
//! path to the goal. (The paper writes `-lambda_v (t/d) d`; without `R^T` the path bends under
//! rotation; docs/conventions.md, "The laws' translation".)

use super::TwistSource;
use super::{ControlError, Controller, Diagnostics, Gains, Observation};
use crate::geometry::{theta_u, Twist};
use nalgebra::{Matrix3, Vector3};

/// The 3D law's twist from the displacement `(R, t) = C*TC`.
pub fn pbvs_twist(r: &Matrix3<f64>, t: &Vector3<f64>, gains: Gains) -> Twist {
    let v = -gains.v * (r.transpose() * t);
    let w = -gains.w * theta_u(r);
    Twist::new(v, w)
}

/// The 3D law fed with the true pose: exact, noise-free, the reference for every other law.
#[derive(Debug, Clone)]
pub struct PbvsOracle {
    gains: Gains,
}

impl PbvsOracle {
    /// The oracle with the gains `gains`.
    pub fn new(gains: Gains) -> Self {
        Self { gains }
    }
}

impl Controller for PbvsOracle {
    fn compute(
        &mut self,
        obs: &Observation,
        diag: &mut Diagnostics,
    ) -> Result<Twist, ControlError> {
        let truth = obs.truth.ok_or(ControlError::NoTruth)?;
        let goal_from_current = truth.world_from_goal.inverse() * truth.world_from_camera;
        diag.source = TwistSource::Truth;
        Ok(pbvs_twist(
            goal_from_current.rotation.to_rotation_matrix().matrix(),
            &goal_from_current.translation.vector,
            self.gains,
        ))
    }

    fn is_oracle(&self) -> bool {
        true
    }
}

/// The 3D law from an estimated homography: the fused one (`[control] homography = "fused"`)
/// or one plane's at a time (default, switched when it degenerates), decomposed as in the
/// vision pipeline, `t = (t/d) d*/det(H)`.
#[derive(Debug)]
pub struct Pbvs {
    estimator: super::HomographyEstimator,
    gains: Gains,
}

impl Pbvs {
    /// PBVS on `estimator`'s motion estimate.
    pub fn new(estimator: super::HomographyEstimator, gains: Gains) -> Self {
        Self { estimator, gains }
    }
}

impl Controller for Pbvs {
    fn compute(
        &mut self,
        obs: &Observation,
        diag: &mut Diagnostics,
    ) -> Result<Twist, ControlError> {
        let step = self.estimator.step(obs, diag)?;
        let twist = pbvs_twist(&step.rotation(), &step.translation(), self.gains);
        self.estimator.commanded(&twist);
        Ok(twist)
    }

    fn applied(&mut self, twist: &Twist) {
        self.estimator.applied(twist);
    }
}
