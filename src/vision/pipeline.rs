//! One step of the vision pipeline as a data flow: the per-plane stages ([`PlaneObserver`])
//! hand the step's [`PlaneSet`] to an [`Estimator`], which fills the step's [`Estimate`].

use super::estimator::{Estimate, Estimator, EstimatorKind, VisionError};
use super::estimators::{make_estimator, PlaneChoice};
use super::planes::{ObserveStage, PlaneObserver, PlaneSet};
use super::VisionParams;
use crate::geometry::Pixel;
use crate::model::{BelievedCamera, PlaneLabel};
use crate::world::Measurement;
use nalgebra::Vector3;

/// The per-plane stages and one estimator, with the step's estimate (buffers reused).
#[derive(Debug)]
pub struct Pipeline {
    observer: PlaneObserver,
    estimator: Box<dyn Estimator>,
    estimate: Estimate,
}

/// One step's result: its planes and its estimate (or why there is none). It borrows the
/// pipeline, so it cannot outlive its step.
#[derive(Debug)]
pub struct Update<'a> {
    planes: PlaneSet<'a>,
    estimate: &'a mut Estimate,
    result: Result<(), VisionError>,
}

impl<'a> Update<'a> {
    /// The step's planes (homographies, correspondences, weights).
    pub fn planes(&self) -> PlaneSet<'a> {
        self.planes
    }

    /// The step's estimate, or why there is none.
    pub fn estimate(&self) -> Result<&Estimate, VisionError> {
        self.result.clone().map(|()| &*self.estimate)
    }

    /// The plane the single-plane estimator used at this step (even when its estimate failed).
    pub fn plane_in_use(&self) -> Option<usize> {
        self.estimate.plane_in_use()
    }

    /// The plane the single-plane estimator switched from at this step (even when its estimate
    /// failed).
    pub fn switched_from(&self) -> Option<usize> {
        self.estimate.switched_from()
    }

    /// The planes and the estimate, which the caller may still change (its scale's sign).
    pub fn into_parts(self) -> (PlaneSet<'a>, Result<&'a mut Estimate, VisionError>) {
        let estimate = self.estimate;
        (self.planes, self.result.map(|()| estimate))
    }
}

impl Pipeline {
    /// The pipeline of `planes` seen through `camera` with the estimator of `params`
    /// (`[vision] estimator`); `goal_normals` are the planes' normals in the goal frame when
    /// taught (`[vision] goal_normal = "truth"`, [`Taught`](crate::model::Taught)).
    pub fn new(
        params: VisionParams,
        camera: BelievedCamera,
        planes: &[PlaneLabel],
        goal_normals: Option<&[Vector3<f64>]>,
    ) -> Self {
        Self::with_estimator(
            params,
            camera,
            planes,
            goal_normals,
            params.estimator,
            PlaneChoice::Switching {
                first: None,
                switch_det: 0.0,
            },
        )
    }

    /// [`Pipeline::new`] with the estimator `kind` (the single-plane one on the plane `choice`
    /// says) instead of the scene's.
    pub fn with_estimator(
        params: VisionParams,
        camera: BelievedCamera,
        planes: &[PlaneLabel],
        goal_normals: Option<&[Vector3<f64>]>,
        kind: EstimatorKind,
        choice: PlaneChoice,
    ) -> Self {
        Self {
            observer: PlaneObserver::new(params, camera, planes),
            estimator: make_estimator(
                kind,
                planes.len(),
                planes.iter().map(|p| p.features.len()).sum(),
                params.goal_normal,
                goal_normals.unwrap_or(&[]),
                choice,
            ),
            estimate: Estimate::new(planes.len()),
        }
    }

    /// The estimator's kind.
    pub fn kind(&self) -> EstimatorKind {
        self.estimator.kind()
    }

    /// One step on the sensor's measurement (`goal_px`: the goal image, `dt`: the period since the
    /// last step).
    pub fn update(
        &mut self,
        measured: &Measurement,
        goal_px: &[Option<Pixel>],
        dt: f64,
    ) -> Update<'_> {
        self.update_staged(measured, goal_px, dt, |_| {})
    }

    /// [`Pipeline::update`], calling `done` after each per-plane stage, for a stopwatch.
    pub fn update_staged(
        &mut self,
        measured: &Measurement,
        goal_px: &[Option<Pixel>],
        dt: f64,
        done: impl FnMut(ObserveStage),
    ) -> Update<'_> {
        let planes = self.observer.observe_staged(measured, goal_px, dt, done);
        let result = self.estimator.estimate(&planes, &mut self.estimate);
        Update {
            planes,
            estimate: &mut self.estimate,
            result,
        }
    }

    /// The per-plane stages alone (homographies and weights, no estimate), for the laws that
    /// decompose no homography.
    pub fn observe_staged(
        &mut self,
        measured: &Measurement,
        goal_px: &[Option<Pixel>],
        dt: f64,
        done: impl FnMut(ObserveStage),
    ) -> PlaneSet<'_> {
        self.observer.observe_staged(measured, goal_px, dt, done)
    }

    /// The angular velocity applied for `dt` seconds after the step (camera frame, rad/s),
    /// which carries the estimator's rotations.
    pub fn applied(&mut self, angular: &Vector3<f64>, dt: f64) {
        self.estimator.applied(angular, dt);
    }

    /// Plane `i`'s normal in the goal frame, once given or learned.
    pub fn goal_normal(&self, i: usize) -> Option<Vector3<f64>> {
        self.estimator.goal_normal(i)
    }
}
