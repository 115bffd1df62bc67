//! One physical plane's homography at a time (the single-homography baselines): the plane in
//! use is kept while its homography is sound and replaced by the best other plane when it
//! degenerates; its homography is decomposed alone, with the choice rules of every estimator.

use crate::vision::choice::{Decider, Source};
use crate::vision::estimator::{Estimate, Estimator, EstimatorKind, VisionError};
use crate::vision::goal_normal::GoalNormalMode;
use crate::vision::planes::PlaneSet;
use nalgebra::Vector3;

/// Below this weight for its reprojection error or its area rate (section 3.1) the plane in
/// use counts as degenerate and is switched.
pub const SWITCH_BELOW: f64 = 0.1;

/// Which plane the estimator uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlaneChoice {
    /// Start from `first` (else the plane with the best weights x points at the first step),
    /// keep it while it is sound, and switch to the best other plane when it is not: sound
    /// means a homography, a scale-free `|det H|` of at least `switch_det` (`[control]
    /// switch_det`: the camera centre nearing the plane or its extension) and reprojection and
    /// area weights of at least [`SWITCH_BELOW`].
    Switching {
        /// `[control] plane`: the plane to start from.
        first: Option<usize>,
        /// `[control] switch_det`.
        switch_det: f64,
    },
    /// Always this plane (`servo estimate`'s per-plane rows).
    Pinned(usize),
}

/// The single-plane estimator.
#[derive(Debug, Clone)]
pub struct SinglePlaneEstimator {
    decider: Decider,
    choice: PlaneChoice,
    current: Option<usize>,
}

impl SinglePlaneEstimator {
    /// The estimator of `planes` planes, on the plane `choice` says; `given` holds their goal
    /// normals (goal frame) under [`GoalNormalMode::Truth`].
    pub fn new(
        planes: usize,
        features: usize,
        goal_normal: GoalNormalMode,
        given: &[Vector3<f64>],
        choice: PlaneChoice,
    ) -> Self {
        Self {
            decider: Decider::new(planes, features, goal_normal, given),
            choice,
            current: None,
        }
    }

    fn score(planes: &PlaneSet, switch_det: f64, i: usize) -> Option<f64> {
        if !Self::sound(planes, switch_det, i) {
            return None;
        }
        let r = planes.row(i);
        Some(r.product() * r.points as f64)
    }

    fn sound(planes: &PlaneSet, switch_det: f64, i: usize) -> bool {
        let r = planes.row(i);
        planes.homography(i).is_some()
            && r.det.abs() >= switch_det
            && r.w_reproj >= SWITCH_BELOW
            && r.w_area >= SWITCH_BELOW
    }

    /// The plane to use this step ([`PlaneChoice`]), and the plane it replaces when it switched.
    fn choose(&mut self, planes: &PlaneSet) -> (Option<usize>, Option<usize>) {
        let (first, switch_det) = match self.choice {
            PlaneChoice::Pinned(k) => return (Some(k), None),
            PlaneChoice::Switching { first, switch_det } => (first, switch_det),
        };
        if let Some(c) = self.current.filter(|&c| Self::sound(planes, switch_det, c)) {
            return (Some(c), None);
        }
        let best = match (self.current, first) {
            (None, Some(f)) if planes.homography(f).is_some() => Some(f),
            _ => (0..planes.len())
                .filter(|&i| Some(i) != self.current)
                .filter_map(|i| Some((i, Self::score(planes, switch_det, i)?)))
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(i, _)| i)
                // Nothing better: keep a degenerate plane while it still has a homography.
                .or(self.current.filter(|&c| planes.homography(c).is_some())),
        };
        let switched = match (self.current, best) {
            (Some(old), Some(new)) if old != new => Some(old),
            _ => None,
        };
        self.current = best;
        (best, switched)
    }
}

impl Estimator for SinglePlaneEstimator {
    fn kind(&self) -> EstimatorKind {
        EstimatorKind::SinglePlane
    }

    fn estimate(&mut self, planes: &PlaneSet, out: &mut Estimate) -> Result<(), VisionError> {
        let (plane, switched) = self.choose(planes);
        out.plane_in_use = plane;
        out.switched_from = switched;
        let plane = plane.ok_or(VisionError::NoPlaneToUse)?;
        self.decider
            .estimate(None, planes, Source::Plane(plane), out)
    }

    fn applied(&mut self, angular: &Vector3<f64>, dt: f64) {
        self.decider.applied(angular, dt);
    }

    fn goal_normal(&self, i: usize) -> Option<Vector3<f64>> {
        self.decider.goal_normal(i)
    }
}
