//! The paper's estimator (`[vision] estimator = "fused"`): the fused homography
//! `H_res = sum lambda_i H_i` (eq. 3) decomposed alone, its decomposition chosen by the rules of
//! `decomposition.rs`, the planes' pairs, the goal normals and the rotation hypotheses.

use crate::vision::choice::{Decider, Source};
use crate::vision::estimator::{Estimate, Estimator, EstimatorKind, VisionError};
use crate::vision::goal_normal::GoalNormalMode;
use crate::vision::planes::PlaneSet;
use nalgebra::Vector3;

/// The fused estimator.
#[derive(Debug, Clone)]
pub struct FusedEstimator {
    decider: Decider,
}

impl FusedEstimator {
    /// The estimator of `planes` planes; `given` holds their goal normals (goal frame) under
    /// [`GoalNormalMode::Truth`].
    pub fn new(
        planes: usize,
        features: usize,
        goal_normal: GoalNormalMode,
        given: &[Vector3<f64>],
    ) -> Self {
        Self {
            decider: Decider::new(planes, features, goal_normal, given),
        }
    }
}

impl Estimator for FusedEstimator {
    fn kind(&self) -> EstimatorKind {
        EstimatorKind::Fused
    }

    fn estimate(&mut self, planes: &PlaneSet, out: &mut Estimate) -> Result<(), VisionError> {
        out.plane_in_use = None;
        out.switched_from = None;
        self.decider.estimate(None, planes, Source::Fused, out)
    }

    fn applied(&mut self, angular: &Vector3<f64>, dt: f64) {
        self.decider.applied(angular, dt);
    }

    fn goal_normal(&self, i: usize) -> Option<Vector3<f64>> {
        self.decider.goal_normal(i)
    }
}
