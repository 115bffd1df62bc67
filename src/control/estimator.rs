//! What the homography-based laws share: the vision pipeline run in one of two modes (the
//! fused homography, or one plane at a time with switching), the reference point, and its
//! depth.

use super::scale::{GoalPlanes, PlaneSample};
use super::Setup;
use super::TwistSource;
use super::{ControlError, Diagnostics, Lost, Observation, PlaneSwitcher, Stage};
use crate::geometry::{Normalized, Pixel};
use crate::vision::goal_normal::GoalNormalMode;
use crate::vision::{Estimate, ObserveStage, Observed, Pipeline, Source, VisionParams, MIN_WEIGHT};
use nalgebra::{Point2, Vector3};

/// Which homography a law uses.
#[derive(Debug, Clone)]
pub enum Mode {
    /// The fused homography of the pipeline (the paper's method).
    Fused,
    /// One plane's homography at a time, switched when it degenerates.
    Single(PlaneSwitcher),
}

/// One step's estimate.
#[derive(Debug, Clone, Copy)]
pub struct Step {
    /// The step's estimate from the vision pipeline.
    pub est: Estimate,
    /// The plane in use (single-plane mode).
    pub plane: Option<usize>,
    /// The current distance of the homography's plane in the run's scale, metres, so that
    /// `t = (t/d) d_hat`: with the fused homography, `|t|` from the planes' goal planes in the
    /// scale fixed at the first step ([`GoalPlanes`]); with one plane's, `d*_hat / |det H|`
    /// (eq. 7, the user's `d*` for the plane in use).
    pub d_hat: f64,
}

/// The vision pipeline of a law, with its mode.
#[derive(Debug, Clone)]
pub struct HomographyEstimator {
    pipeline: Pipeline,
    mode: Mode,
    dt: f64,
    desired_depth: f64,
    feature_plane: Vec<usize>,
    /// Every plane's goal plane in the run's scale (section 5).
    goal_planes: GoalPlanes,
    /// The planes' names, for events.
    plane_names: Vec<String>,
    /// `[control] scale = "fixed"`.
    fixed_scale: bool,
    /// This step's plane samples (reused).
    samples: Vec<PlaneSample>,
    /// The features' goal depths at the unit scale, when the scale is fixed (reused).
    depths: Vec<f64>,
}

impl HomographyEstimator {
    /// An estimator of `setup`'s planes with the pipeline parameters `params`, fused or on one
    /// plane at a time (`mode`).
    pub fn new(setup: &Setup, params: VisionParams, mode: Mode) -> Self {
        let mut pipeline = Pipeline::new(params, setup.camera, setup.planes);
        if params.goal_normal == GoalNormalMode::Truth {
            pipeline.set_goal_normals(setup.planes.iter().map(|p| p.in_camera(&setup.goal).0));
        }
        Self {
            pipeline,
            mode,
            dt: setup.control.dt,
            desired_depth: setup.control.desired_depth,
            feature_plane: setup.features.iter().map(|f| f.plane).collect(),
            goal_planes: GoalPlanes::new(setup.planes.len()),
            plane_names: setup.planes.iter().map(|p| p.name.clone()).collect(),
            fixed_scale: setup.control.fixed_scale,
            samples: Vec::with_capacity(setup.planes.len()),
            depths: Vec::with_capacity(setup.features.len()),
        }
    }

    /// The same estimator with its translation scale fixed at the first step whatever
    /// `[control] scale` says (IBVS's goal depths need one scale for every plane).
    pub fn fixed(mut self) -> Self {
        self.fixed_scale = true;
        self
    }

    /// The vision pipeline (its homographies, weights and estimates of this step).
    pub fn pipeline(&self) -> &Pipeline {
        &self.pipeline
    }

    /// The plane of feature `f`.
    pub fn plane_of(&self, f: usize) -> usize {
        self.feature_plane[f]
    }

    /// Runs only the per-plane part of the pipeline (homographies and weights), filling the
    /// weights of `diag`: for laws that do not decompose a homography.
    pub fn observe(&mut self, obs: &Observation, diag: &mut Diagnostics) {
        let _ = self.observe_planes(obs, diag);
    }

    /// [`HomographyEstimator::observe`], returning the pipeline's proof of it.
    fn observe_planes(&mut self, obs: &Observation, diag: &mut Diagnostics) -> Observed {
        let observed = self
            .pipeline
            .observe_staged(obs.frame, obs.goal_px, self.dt, |stage| {
                diag.lap(match stage {
                    ObserveStage::Dlts => Stage::Dlts,
                    ObserveStage::PlaneMeasures => Stage::PlaneMeasures,
                    ObserveStage::Weights => Stage::Weights,
                })
            });
        diag.weights.extend(self.pipeline.rows().cloned());
        for (i, name) in self.plane_names.iter().enumerate() {
            if self.pipeline.left_at_once(i) {
                diag.events.push(format!(
                    "plane {name} leaves H_res at once: its fit is invalid (no homography, or \
                     its features on a line)"
                ));
            }
        }
        diag.lap(Stage::Weights);
        observed
    }

    /// Runs the pipeline on this step's frame and fills the weights, `source` and motion of
    /// `diag`. In single-plane mode the weights rows show the plane in use (`selected`,
    /// `lambda` = 1) instead of the fusion's.
    pub fn step(
        &mut self,
        obs: &Observation,
        diag: &mut Diagnostics,
    ) -> Result<Step, ControlError> {
        let observed = self.observe_planes(obs, diag);
        self.decide(&observed, obs, diag)
    }

    /// The second half of [`HomographyEstimator::step`], on the step `observed`: the
    /// homography in use (fused, or the switcher's plane), its motion and the plane distance.
    fn decide(
        &mut self,
        observed: &Observed,
        obs: &Observation,
        diag: &mut Diagnostics,
    ) -> Result<Step, ControlError> {
        let (source, plane) = match &mut self.mode {
            Mode::Fused => (Source::Fused, None),
            Mode::Single(switcher) => {
                let p = switcher
                    .choose(&self.pipeline, obs.step, diag)
                    .ok_or_else(|| ControlError::from(Lost::NoPlane))?;
                for row in &mut diag.weights {
                    row.selected = row.plane == p;
                    row.lambda = if row.plane == p { 1.0 } else { 0.0 };
                }
                (Source::Plane(p), Some(p))
            }
        };
        let est = self
            .pipeline
            .estimate(observed, source)
            .map_err(|e| ControlError::from(Lost::Vision(e)))?;
        diag.source = match plane {
            Some(plane) => TwistSource::Plane {
                plane,
                rule: est.rule,
            },
            None => TwistSource::Fused { rule: est.rule },
        };
        diag.motion = Some(est.motion);
        let mut est = est;
        let d_hat = self.distance(obs, &mut est, plane.is_none() && self.fixed_scale)?;
        diag.lap(Stage::Motion);
        Ok(Step { est, plane, d_hat })
    }

    /// [`Step::d_hat`], and this step's samples of every plane's goal plane. `fixed`
    /// (`[control] scale = "fixed"`, fused homography): the
    /// fused homography's scale, fixed at the first step with a translation estimated from two
    /// planes or more so that the median goal depth of the features measured then is
    /// `desired_depth` ("a coarse distance to the scene in the goal view"), then carried by
    /// the planes ([`GoalPlanes`]); otherwise (and before that step) the paper's eq. 7 on the
    /// homography in use, `d*_hat / |det H|`.
    fn distance(
        &mut self,
        obs: &Observation,
        est: &mut Estimate,
        fixed: bool,
    ) -> Result<f64, ControlError> {
        let motion = est.motion;
        let estimate = *est;
        let base = motion.t_over_d.norm();
        let mut t_hat = motion.t_over_d / base;
        self.samples.clear();
        if base > 1e-12 {
            for i in 0..self.goal_planes.planes() {
                let row = self.pipeline.row(i);
                let Some((_, m)) = self.pipeline.plane_motion(i, &estimate) else {
                    continue;
                };
                if row.product() < MIN_WEIGHT {
                    continue;
                }
                self.samples.push(PlaneSample {
                    plane: i,
                    q: motion.r * m.n * m.t_over_d.norm(),
                    weight: row.product() * row.points as f64,
                });
            }
        }
        // The planes carry the scale only from estimates that two planes or more make (one
        // plane's two visible decompositions are equally likely: a wrong first choice kept in
        // memory would steer the whole run); before that, the paper's per-step scale.
        let several = base > 1e-12 && self.samples.len() >= 2;
        let paper = !fixed;
        let fixed = fixed && several;
        let scale = fixed
            .then(|| self.goal_planes.scale(&self.samples, &t_hat))
            .flatten();
        // The sign of `(t^, m_i)`, a gauge of the homographies, from the known planes.
        if let Some((_, true)) = scale {
            t_hat = -t_hat;
            est.motion.t_over_d = -est.motion.t_over_d;
            est.motion.n = -est.motion.n;
            self.samples.iter_mut().for_each(|p| p.q = -p.q);
        }
        let scale = scale.map(|(s, _)| s);
        let d_hat = match scale {
            Some(s) => s / base,
            None if fixed => {
                // The first step: the planes at the unit scale, then the scale that puts the
                // median goal depth of the measured features at `desired_depth` (depths scale
                // with `s`; the depth of goal point `p*` on plane `i` is `1 / (pi*_i^T p*)`).
                self.depths.clear();
                for (f, goal) in obs.goal_px.iter().enumerate() {
                    let (Some(goal), Some(_)) = (goal, obs.frame.measured_px[f]) else {
                        continue;
                    };
                    let plane = self.feature_plane[f];
                    let Some(pi) = self
                        .samples
                        .iter()
                        .find(|s| s.plane == plane)
                        .and_then(|s| s.plane_at_unit_scale(&t_hat))
                    else {
                        continue;
                    };
                    let p = obs.camera.to_normalized(goal);
                    let depth = 1.0 / pi.dot(&Vector3::new(p.x, p.y, 1.0));
                    if depth.is_finite() && depth > 0.0 {
                        self.depths.push(depth);
                    }
                }
                if self.depths.is_empty() {
                    return Err(Lost::NoGoalDepth.into());
                }
                self.depths.sort_by(f64::total_cmp);
                self.desired_depth / self.depths[self.depths.len() / 2] / base
            }
            // det(H) = d*/d: negative when the camera and the goal are on opposite sides of
            // the plane (a two-sided plane); the decomposition's visible solution already has
            // d > 0, so the distance is d*_hat / |det H|. Zero is the degeneracy.
            None => {
                if est.det.is_nan() || est.det.abs() <= 1e-6 {
                    return Err(Lost::AtPlane { det: est.det }.into());
                }
                self.desired_depth / est.det.abs()
            }
        };
        // The reconstruction of section 5 (in the paper's scale, which changes with the
        // weights, or in the fixed one).
        if fixed || (paper && base > 1e-12) {
            self.goal_planes.update(&self.samples, &t_hat, base * d_hat);
        }
        Ok(d_hat)
    }

    /// Every plane's goal plane in the run's scale (section 5).
    pub fn goal_planes(&self) -> &GoalPlanes {
        &self.goal_planes
    }

    /// Depth of feature `f` at normalised `x`, from its own plane `i`: all planes share `t`,
    /// so `d_i = d_hat |t/d| / |t/d_i|` and `Z = d_i / (n_i^T p)`, in the scale of `d_hat`
    /// (the same as the translation's); eq. (8) on the homography's plane as the fallback.
    pub fn depth(&self, f: usize, x: &Normalized, step: &Step) -> f64 {
        let p = Vector3::new(x.x, x.y, 1.0);
        let motion = &step.est.motion;
        if let Some((_, m_i)) = self.pipeline.plane_motion(self.feature_plane[f], &step.est) {
            let (base, t_i, np_i) = (motion.t_over_d.norm(), m_i.t_over_d.norm(), m_i.n.dot(&p));
            if base > 1e-12 && t_i > 1e-12 && np_i > 1e-9 {
                return step.d_hat * base / (t_i * np_i);
            }
        }
        // A pure rotation (n = 0, t = 0) needs no depth.
        let np = motion.n.dot(&p);
        if np > 1e-6 {
            step.d_hat / np
        } else {
            step.d_hat
        }
    }

    /// The reference point of this step (on the plane in use, in single-plane mode): its
    /// feature and its normalised current and goal coordinates.
    pub fn reference(
        &self,
        reference: &mut ReferencePoint,
        obs: &Observation,
        step: &Step,
    ) -> Result<(usize, Normalized, Normalized), ControlError> {
        let f = reference
            .select(obs, |f| step.plane.is_none_or(|p| self.plane_of(f) == p))
            .ok_or_else(|| ControlError::from(Lost::NoReference))?;
        let x = obs
            .camera
            .to_normalized(&obs.frame.measured_px[f].expect("the reference is measured"));
        let x_goal = obs
            .camera
            .to_normalized(&obs.goal_px[f].expect("the reference is in the goal image"));
        Ok((f, x, x_goal))
    }

    /// Reports the commanded angular velocity (for the single-plane temporal disambiguation).
    pub fn commanded(&mut self, w: &Vector3<f64>) {
        self.pipeline.commanded(w, self.dt);
    }
}

/// The reference point of the laws that servo one image point (`proposed`, `single-plane`,
/// `2.5d`): `[control] reference_feature` when given; otherwise, at the first step, the
/// feature measured now and in the goal image whose goal pixel is nearest the principal point
/// (among the plane in use, for single-plane laws). It is kept while it is measured (and on the
/// plane in use), so it does not move when the fused planes change; otherwise the measured
/// feature nearest to its last pixel takes over.
#[derive(Debug, Clone)]
pub struct ReferencePoint {
    feature: Option<usize>,
    pinned: bool,
    last_px: Option<Pixel>,
}

impl ReferencePoint {
    /// The feature `pinned` (`[control] reference_feature`), or else one chosen at the first
    /// step.
    pub fn new(pinned: Option<usize>) -> Self {
        Self {
            feature: pinned,
            pinned: pinned.is_some(),
            last_px: None,
        }
    }

    /// The reference feature of this step: `on(f)` filters the candidates (a plane).
    pub fn select(&mut self, obs: &Observation, on: impl Fn(usize) -> bool) -> Option<usize> {
        let usable =
            |f: usize| obs.frame.measured_px[f].is_some() && obs.goal_px[f].is_some() && on(f);
        if let Some(r) = self.feature.filter(|&r| usable(r)) {
            self.last_px = obs.frame.measured_px[r];
            return Some(r);
        }
        if self.pinned && self.last_px.is_none() {
            return None;
        }
        let key = |f: usize| match self.last_px {
            Some(anchor) => (*obs.frame.measured_px[f].expect("usable") - *anchor).norm(),
            None => (*obs.goal_px[f].expect("usable") - Point2::new(obs.camera.cx, obs.camera.cy))
                .norm(),
        };
        let best = (0..obs.frame.measured_px.len())
            .filter(|&f| usable(f))
            .min_by(|&a, &b| key(a).total_cmp(&key(b)));
        self.feature = best;
        self.last_px = best.and_then(|f| obs.frame.measured_px[f]);
        best
    }
}
