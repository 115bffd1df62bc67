//! The motion estimators behind [`Estimator`](super::Estimator), one file each, and the
//! registry that makes one of a kind. A new estimator is a file here, a variant of
//! [`EstimatorKind`] and a line of [`make_estimator`].

pub(super) mod fused;
pub(super) mod joint;
pub(super) mod single_plane;

pub use fused::FusedEstimator;
pub use joint::JointEstimator;
pub use single_plane::{PlaneChoice, SinglePlaneEstimator, SWITCH_BELOW};

use super::estimator::{Estimator, EstimatorKind};
use super::goal_normal::GoalNormalMode;
use nalgebra::Vector3;

/// An estimator of `kind` for `planes` planes of `features` features in all, its goal normals from `goal_normal` (`given`,
/// goal frame and plane order, under [`GoalNormalMode::Truth`]); the single-plane estimator on
/// the plane `choice` says.
pub fn make_estimator(
    kind: EstimatorKind,
    planes: usize,
    features: usize,
    goal_normal: GoalNormalMode,
    given: &[Vector3<f64>],
    choice: PlaneChoice,
) -> Box<dyn Estimator> {
    match kind {
        // (The filtered estimator's filter runs on the joint estimate, beside the scale that
        // knows the goal planes: `control::HomographyEstimator`.)
        EstimatorKind::Joint | EstimatorKind::Filtered => {
            Box::new(JointEstimator::new(planes, features, goal_normal, given))
        }
        EstimatorKind::Fused => Box::new(FusedEstimator::new(planes, features, goal_normal, given)),
        EstimatorKind::SinglePlane => Box::new(SinglePlaneEstimator::new(
            planes,
            features,
            goal_normal,
            given,
            choice,
        )),
    }
}
