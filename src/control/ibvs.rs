//! Classical image-based servoing on all features (Chaumette and Hutchinson 2006):
//! `[v, w] = -lambda L^+ (s - s*)`, `s` the normalised points measured now and in the goal
//! image, `L` their stacked interaction matrices, `L^+ = (L^T L)^-1 L^T`.
//!
//! Depths: each point's current depth from its plane's homography, `Z = Z* / (H_i p)_3`
//! (`(Z*/Z) p* = H_i p`), with the point's own goal depth `Z*` (`[control] ibvs_depth`):
//! - `"estimated"` (default): from its plane's goal plane `pi*_i = n*_i / d*_i`
//!   reconstructed in the run's fixed scale (section 5, `scale.rs`), `Z* = 1 / (pi*_i^T p*)`;
//!   `desired_depth` until the plane is reconstructed;
//! - `"goal-truth"`: the true goal depth of every point (the textbook law with known `Z*`);
//! - `"desired-depth"`: `desired_depth` for every point (one coarse `Z*`: on planes at
//!   different depths a false equilibrium).

use super::Setup;
use super::TwistSource;
use super::{ControlError, Controller, Diagnostics, HomographyEstimator, Lost, Observation};
use crate::geometry::{point_interaction, Twist};
use crate::model::PlaneLabel;
use crate::vision::GoalPlanes;
use nalgebra::{Matrix6, Vector3, Vector6};

/// Where IBVS takes each point's goal depth `Z*` from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum IbvsDepth {
    #[default]
    /// From the point's plane as the homographies reconstruct it, `pi* = n*/d*`:
    /// `Z* = 1 / (pi*^T p*)` (`desired_depth` until the plane is reconstructed).
    Estimated,
    /// From the true goal pose (an oracle's depths).
    GoalTruth,
    /// `[control] desired_depth` for every point (the classical approximation).
    DesiredDepth,
}

/// Image-based visual servoing on every measured point: `xi = -lambda L^+ (s - s*)`.
#[derive(Debug)]
pub struct Ibvs {
    estimator: HomographyEstimator,
    gain: f64,
    depths: GoalDepths,
    /// Per feature, its plane.
    feature_plane: Vec<usize>,
}

/// Where each point's goal depth comes from.
#[derive(Debug, Clone)]
struct GoalDepths {
    mode: IbvsDepth,
    desired_depth: f64,
    /// Per feature, its true goal depth (`goal-truth`), metres.
    goal_truth: Vec<f64>,
}

impl Ibvs {
    /// `estimator` must fix its scale (`HomographyEstimator::fixed`) for `estimated` depths.
    pub fn new(estimator: HomographyEstimator, setup: &Setup) -> Self {
        Self {
            estimator,
            gain: setup.control.gain,
            depths: GoalDepths {
                mode: setup.control.ibvs_depth,
                desired_depth: setup.control.desired_depth,
                goal_truth: setup.taught.goal_depths.unwrap_or_default().to_vec(),
            },
            feature_plane: PlaneLabel::feature_planes(setup.planes),
        }
    }
}

impl GoalDepths {
    /// The goal depth `Z*` of feature `f`, on `plane`, at normalised goal point `goal`.
    fn of(
        &self,
        goal_planes: &GoalPlanes,
        f: usize,
        plane: usize,
        goal: &crate::geometry::Normalized,
    ) -> f64 {
        match self.mode {
            IbvsDepth::GoalTruth => self.goal_truth[f],
            IbvsDepth::DesiredDepth => self.desired_depth,
            IbvsDepth::Estimated => goal_planes
                .plane(plane)
                .map(|pi| 1.0 / pi.dot(&Vector3::new(goal.x, goal.y, 1.0)))
                .filter(|z| z.is_finite() && *z > 0.0)
                .unwrap_or(self.desired_depth),
        }
    }
}

impl Controller for Ibvs {
    fn compute(
        &mut self,
        obs: &Observation,
        diag: &mut Diagnostics,
    ) -> Result<Twist, ControlError> {
        let seen = match self.depths.mode {
            // The motion estimate reconstructs the planes (its failure near a degeneracy only
            // leaves the last reconstruction in use).
            IbvsDepth::Estimated => {
                let (seen, step) = self.estimator.stepped(obs, diag);
                if step.is_err() {
                    diag.motion = None;
                }
                seen
            }
            _ => self.estimator.observe(obs, diag),
        };
        diag.source = TwistSource::AllPoints;
        let (mut ltl, mut lte, mut count) = (Matrix6::zeros(), Vector6::zeros(), 0);
        for f in 0..obs.measured.px.len() {
            let (Some(m), Some(g)) = (obs.measured.px[f], obs.goal_px[f]) else {
                continue;
            };
            let plane = self.feature_plane[f];
            let Some(h) = seen.planes.homography(plane) else {
                continue;
            };
            let (x, xg) = (obs.camera.to_normalized(&m), obs.camera.to_normalized(&g));
            let ratio = (h.matrix() * Vector3::new(x.x, x.y, 1.0)).z;
            if ratio.is_nan() || ratio <= 1e-9 {
                continue;
            }
            let z = self.depths.of(seen.goal_planes, f, plane, &xg) / ratio;
            let l = point_interaction(&x, z);
            for (row, e) in l.row_iter().zip([x.x - xg.x, x.y - xg.y]) {
                let l = row.transpose();
                ltl += l * l.transpose();
                lte += l * e;
            }
            count += 1;
        }
        if count < 3 {
            return Err(Lost::TooFewDepths { count }.into());
        }
        let xi = ltl
            .cholesky()
            .ok_or_else(|| ControlError::from(Lost::SingularInteraction))?
            .solve(&lte)
            * -self.gain;
        let xi = Twist::from_array(xi.into());
        Ok(xi)
    }

    fn applied(&mut self, twist: &Twist) {
        self.estimator.applied(twist);
    }
}
