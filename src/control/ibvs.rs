//! Classical image-based servoing on all features (Chaumette and Hutchinson 2006):
//! `[v, w] = -lambda L^+ (s - s*)`, `s` the normalised points measured now and in the goal
//! image, `L` their stacked interaction matrices, `L^+ = (L^T L)^-1 L^T`.
//!
//! Depths: each point's current depth from its plane's homography, `Z = Z* / (H_i p)_3`
//! (`(Z*/Z) p* = H p`), with the goal depth `Z*` taken as `[control] desired_depth` for every
//! point: the usual coarse choice, exact in the ratio `Z/Z*`.

use super::{ControlError, Controller, Diagnostics, HomographyEstimator, Observation};
use crate::geometry::Twist;
use nalgebra::{Matrix6, Vector3, Vector6};

#[derive(Debug, Clone)]
pub struct Ibvs {
    estimator: HomographyEstimator,
    gain: f64,
    desired_depth: f64,
}

impl Ibvs {
    pub fn new(estimator: HomographyEstimator, gain: f64, desired_depth: f64) -> Self {
        Self {
            estimator,
            gain,
            desired_depth,
        }
    }
}

impl Controller for Ibvs {
    fn compute(
        &mut self,
        obs: &Observation,
        diag: &mut Diagnostics,
    ) -> Result<Twist, ControlError> {
        self.estimator.observe(obs, diag);
        diag.source.push_str("all-points");
        let (mut ltl, mut lte, mut count) = (Matrix6::zeros(), Vector6::zeros(), 0);
        for f in 0..obs.frame.measured_px.len() {
            let (Some(m), Some(g)) = (obs.frame.measured_px[f], obs.goal_px[f]) else {
                continue;
            };
            let Some(h) = self
                .estimator
                .pipeline()
                .plane_homography(self.estimator.plane_of(f))
            else {
                continue;
            };
            let (x, xg) = (obs.camera.to_normalized(&m), obs.camera.to_normalized(&g));
            let ratio = (h * Vector3::new(x.x, x.y, 1.0)).z;
            if ratio.is_nan() || ratio <= 1e-9 {
                continue;
            }
            let z = self.desired_depth / ratio;
            let rows = [
                [-1.0 / z, 0.0, x.x / z, x.x * x.y, -(1.0 + x.x * x.x), x.y],
                [0.0, -1.0 / z, x.y / z, 1.0 + x.y * x.y, -x.x * x.y, -x.x],
            ];
            for (row, e) in rows.iter().zip([x.x - xg.x, x.y - xg.y]) {
                let l = Vector6::from_row_slice(row);
                ltl += l * l.transpose();
                lte += l * e;
            }
            count += 1;
        }
        if count < 3 {
            return Err(ControlError::Lost(format!(
                "{count} points with a depth; IBVS needs 3"
            )));
        }
        let xi = ltl
            .cholesky()
            .ok_or_else(|| ControlError::Lost("the interaction matrix is singular".into()))?
            .solve(&lte)
            * -self.gain;
        Ok(xi)
    }
}
