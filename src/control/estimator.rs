//! What the homography-based laws share: the vision pipeline with the estimator of their
//! kind (fused or joint on the fused homography, or one plane at a time with switching), the
//! translation scale, the reference point and its depth.

use super::Setup;
use super::TwistSource;
use super::{ControlError, Diagnostics, Lost, Observation, PoseBelief, Stage};
use crate::geometry::Pose;
use crate::geometry::{Normalized, Pixel, Twist};
use crate::model::PlaneLabel;
use crate::vision::filter::{GoalPoint, PoseFilter};
use crate::vision::{
    Estimate, EstimatorKind, GoalPlanes, ObserveStage, Pipeline, PlaneChoice, PlaneSet, Scale,
    VisionParams, MIN_WEIGHT,
};
use nalgebra::{Matrix3, Point2, Rotation3, UnitQuaternion, Vector3};

/// One step's estimate, with the planes it was made from: everything a law reads of the step.
#[derive(Debug, Clone, Copy)]
pub struct Step<'a> {
    /// The step's estimate from the vision pipeline.
    pub est: &'a Estimate,
    /// The step's planes (homographies, correspondences, weights).
    pub planes: PlaneSet<'a>,
    /// The current distance of the homography's plane in the run's scale, metres, so that
    /// `t = (t/d) d_hat` ([`Scale::distance`]).
    pub d_hat: f64,
    feature_plane: &'a [usize],
    /// With latency compensation, the motion of the commands in flight (`cTc'`, the run's
    /// scale): from the image's camera to the one the twist will act on.
    motion_ahead: Option<Pose>,
}

impl Step<'_> {
    /// The rotation `c*Rc` the twist acts on: the estimate's, carried by the commands in flight
    /// with latency compensation (`R R_m`).
    pub fn rotation(&self) -> Matrix3<f64> {
        let r = self.est.motion.r;
        match &self.motion_ahead {
            None => r,
            Some(m) => r * m.rotation.to_rotation_matrix().matrix(),
        }
    }

    /// Feature `f`'s normalised point `x` and depth `z` (the run's scale), as the camera the
    /// twist acts on will see it: `P' = R_m^T (z x - t_m)` with latency compensation, as they
    /// are without. `None` when the point would be behind that camera.
    pub fn ahead(&self, x: &Normalized, z: f64) -> Option<(Normalized, f64)> {
        let Some(m) = &self.motion_ahead else {
            return Some((*x, z));
        };
        let p = m.inverse_transform_point(&nalgebra::Point3::new(x.x * z, x.y * z, z));
        (p.z > 1e-9).then(|| (Normalized::new(p.x / p.z, p.y / p.z), p.z))
    }

    /// The plane in use (the single-plane estimator).
    pub fn plane(&self) -> Option<usize> {
        self.est.plane_in_use()
    }

    /// The plane of feature `f`.
    pub fn plane_of(&self, f: usize) -> usize {
        self.feature_plane[f]
    }

    /// The translation `t` of the current camera in the goal frame (`C*TC`), metres in the
    /// run's scale: `(t/d) d_hat`; with latency compensation that of the camera the twist acts
    /// on, `t + R t_m`.
    pub fn translation(&self) -> Vector3<f64> {
        let t = self.est.motion.t_over_d * self.d_hat;
        match &self.motion_ahead {
            None => t,
            Some(m) => t + self.est.motion.r * m.translation.vector,
        }
    }

    /// Depth of feature `f` at normalised `x`, from its own plane `i`: all planes share `t`,
    /// so `d_i = d_hat |t/d| / |t/d_i|` and `Z = d_i / (n_i^T p)`, in the scale of `d_hat`
    /// (the same as the translation's); eq. (8) on the homography's plane as the fallback.
    pub fn depth(&self, f: usize, x: &Normalized) -> f64 {
        let p = Vector3::new(x.x, x.y, 1.0);
        let motion = &self.est.motion;
        if let Some((_, m_i)) = self.est.plane_motion(self.plane_of(f)) {
            let (base, t_i, np_i) = (motion.t_over_d.norm(), m_i.t_over_d.norm(), m_i.n.dot(&p));
            if base > 1e-12 && t_i > 1e-12 && np_i > 1e-9 {
                return self.d_hat * base / (t_i * np_i);
            }
        }
        // A pure rotation (n = 0, t = 0) needs no depth.
        let np = motion.n.dot(&p);
        if np > 1e-6 {
            self.d_hat / np
        } else {
            self.d_hat
        }
    }

    /// The reference point of this step (on the plane in use, in single-plane mode): its
    /// feature and its normalised current and goal coordinates.
    pub fn reference(
        &self,
        reference: &mut ReferencePoint,
        obs: &Observation,
    ) -> Result<(usize, Normalized, Normalized), ControlError> {
        let plane = self.plane();
        let f = reference
            .select(obs, |f| plane.is_none_or(|p| self.plane_of(f) == p))
            .ok_or_else(|| ControlError::from(Lost::NoReference))?;
        let x = obs
            .camera
            .to_normalized(&obs.measured.px[f].expect("the reference is measured"));
        let x_goal = obs
            .camera
            .to_normalized(&obs.goal_px[f].expect("the reference is in the goal image"));
        Ok((f, x, x_goal))
    }
}

/// One step's planes and the run's goal planes.
#[derive(Debug, Clone, Copy)]
pub struct Seen<'a> {
    /// The step's planes.
    pub planes: PlaneSet<'a>,
    /// Every plane's goal plane in the run's scale (section 5).
    pub goal_planes: &'a GoalPlanes,
}

/// The vision pipeline of a law, with its translation scale.
#[derive(Debug)]
pub struct HomographyEstimator {
    pipeline: Pipeline,
    scale: Scale,
    /// The control period (the applied twists' duration) and the time between images.
    dt: f64,
    image_dt: f64,
    feature_plane: Vec<usize>,
    /// The planes' names, for events.
    plane_names: Vec<String>,
    /// The filter of the filtered estimator, its points and the known goal planes (reused).
    filter: Option<PoseFilter>,
    points: Vec<GoalPoint>,
    known: Vec<(usize, Vector3<f64>)>,
    in_flight: InFlight,
}

/// The commands in flight, for latency compensation: the last `[control]
/// latency_compensation_steps` commanded twists, one a control period, oldest at `next` (at
/// rest before the first).
#[derive(Debug)]
struct InFlight {
    twists: Vec<Twist>,
    next: usize,
    /// The twist the law last commanded, held until the next.
    command: Twist,
}

impl InFlight {
    fn new(steps: usize) -> Self {
        Self {
            twists: vec![Twist::zeros(); steps],
            next: 0,
            command: Twist::zeros(),
        }
    }

    /// A control period went by with the held command sent.
    fn period(&mut self) {
        if let Some(slot) = self.twists.get_mut(self.next) {
            *slot = self.command;
            self.next = (self.next + 1) % self.twists.len();
        }
    }

    /// The motion `cTc'` the commands make over `dt` each, oldest first, their translation
    /// taken to the run's scale by `k` (`Exp(dt (k v, w))` in turn); `None` without latency
    /// compensation.
    fn motion(&self, dt: f64, k: f64) -> Option<Pose> {
        if self.twists.is_empty() {
            return None;
        }
        let (older, newer) = self.twists.split_at(self.next);
        Some(newer.iter().chain(older).fold(Pose::identity(), |m, xi| {
            m * crate::geometry::exp_se3(&(Twist::new(xi.linear() * k, xi.angular()) * dt))
        }))
    }
}

impl HomographyEstimator {
    /// An estimator of `setup`'s planes with the pipeline parameters `params` and the estimator
    /// `kind` (the single-plane one switching from `[control] plane` below `switch_det`).
    pub fn new(setup: &Setup, params: VisionParams, kind: EstimatorKind) -> Self {
        let c = setup.control;
        let choice = PlaneChoice::Switching {
            first: c.plane,
            switch_det: c.switch_det,
        };
        Self {
            pipeline: Pipeline::with_estimator(
                params,
                setup.camera,
                setup.planes,
                setup.taught.goal_normals,
                kind,
                choice,
            ),
            scale: Scale::new(
                setup.planes.len(),
                setup.planes.iter().map(|p| p.features.len()).sum(),
                c.desired_depth,
                c.fixed_scale,
            ),
            dt: c.dt,
            image_dt: setup.image_period_s,
            feature_plane: PlaneLabel::feature_planes(setup.planes),
            plane_names: setup.planes.iter().map(|p| p.name.clone()).collect(),
            filter: (kind == EstimatorKind::Filtered).then(|| {
                let features = setup.planes.iter().map(|p| p.features.len()).sum();
                PoseFilter::new(
                    params.filter.params(setup.camera.fx, setup.camera.fy),
                    features,
                )
            }),
            points: Vec::with_capacity(setup.planes.iter().map(|p| p.features.len()).sum()),
            known: Vec::with_capacity(setup.planes.len()),
            in_flight: InFlight::new(c.latency_compensation_steps),
        }
    }

    /// The same estimator with its translation scale fixed at the first step whatever
    /// `[control] scale` says (IBVS's goal depths need one scale for every plane).
    pub fn fixed(mut self) -> Self {
        self.scale = self.scale.fixed();
        self
    }

    /// Every plane's goal plane in the run's scale (section 5).
    pub fn goal_planes(&self) -> &GoalPlanes {
        self.scale.goal_planes()
    }

    /// Runs only the per-plane part of the pipeline (homographies and weights), filling the
    /// weights of `diag`: for laws that do not decompose a homography.
    pub fn observe(&mut self, obs: &Observation, diag: &mut Diagnostics) -> Seen<'_> {
        let planes =
            self.pipeline
                .observe_staged(obs.measured, obs.goal_px, self.image_dt, |stage| {
                    lap(diag, stage)
                });
        report(&planes, &self.plane_names, diag);
        diag.lap(Stage::Weights);
        Seen {
            planes,
            goal_planes: self.scale.goal_planes(),
        }
    }

    /// Runs the pipeline on this step's frame and fills the weights, `source` and motion of
    /// `diag`. In single-plane mode the weights rows show the plane in use (`selected`,
    /// `lambda` = 1) instead of the fusion's.
    pub fn step(
        &mut self,
        obs: &Observation,
        diag: &mut Diagnostics,
    ) -> Result<Step<'_>, ControlError> {
        self.stepped(obs, diag).1
    }

    /// [`HomographyEstimator::step`], with the step's planes and the goal planes whether or
    /// not there is an estimate.
    pub fn stepped(
        &mut self,
        obs: &Observation,
        diag: &mut Diagnostics,
    ) -> (Seen<'_>, Result<Step<'_>, ControlError>) {
        let update =
            self.pipeline
                .update_staged(obs.measured, obs.goal_px, self.image_dt, |stage| {
                    lap(diag, stage)
                });
        report(&update.planes(), &self.plane_names, diag);
        if let Some(p) = update.plane_in_use() {
            if let Some(old) = update.switched_from() {
                diag.events.push(format!(
                    "step {}: switch from plane {} to plane {}",
                    obs.step, self.plane_names[old], self.plane_names[p]
                ));
            }
            for row in &mut diag.weights {
                row.selected = row.plane == p;
                row.lambda = if row.plane == p { 1.0 } else { 0.0 };
            }
        }
        let (planes, estimate) = update.into_parts();
        let step = estimate
            .and_then(|est| {
                diag.source = match est.plane_in_use() {
                    Some(plane) => TwistSource::Plane {
                        plane,
                        rule: est.rule,
                    },
                    None => TwistSource::Fused { rule: est.rule },
                };
                let d_hat = self.scale.distance(&planes, est)?;
                diag.pose_belief = None;
                if let Some(filter) = &mut self.filter {
                    let goal = self.scale.goal_planes();
                    let buffers = (&mut self.points, &mut self.known);
                    let (belief, restarted) = filtered(filter, &planes, goal, est, d_hat, buffers);
                    diag.pose_belief = belief;
                    if restarted {
                        diag.events.push(format!(
                            "step {}: the filter's prediction lost the images; it starts again \
                             from the joint estimate",
                            obs.step
                        ));
                    }
                }
                diag.motion = Some(est.motion);
                diag.lap(Stage::Motion);
                // The run's scale against the metre: the filter's, or the one `desired_depth`
                // states.
                let k = self
                    .filter
                    .as_ref()
                    .and_then(PoseFilter::scale)
                    .unwrap_or(1.0);
                Ok(Step {
                    est,
                    planes,
                    d_hat,
                    feature_plane: &self.feature_plane,
                    motion_ahead: self.in_flight.motion(self.dt, k),
                })
            })
            .map_err(|e| ControlError::from(Lost::Vision(e)));
        let seen = Seen {
            planes,
            goal_planes: self.scale.goal_planes(),
        };
        (seen, step)
    }

    /// The twist the law commanded at this image (latency compensation keeps it in flight).
    pub fn commanded(&mut self, twist: &Twist) {
        self.in_flight.command = *twist;
    }

    /// The twist the loop applied for a control period: the estimator carries its rotations by
    /// its angular velocity over the period, the filter its pose, and the held command goes in
    /// flight.
    pub fn applied(&mut self, twist: &Twist) {
        self.pipeline.applied(&twist.angular(), self.dt);
        if let Some(f) = &mut self.filter {
            f.predict(twist, self.dt);
        }
        self.in_flight.period();
    }
}

/// The filtered estimator's step on the joint estimate `est` (its translation `t/d d_hat` in
/// the run's scale): once the scale is fixed and a goal plane known, and the filter's start
/// images have gone by ([`PoseFilter::may_start`]), every feature of a plane
/// whose weights keep it becomes a [`GoalPoint`], the planes with a known goal plane are
/// offered to the filter, the filter corrects its prediction with them (or starts from the
/// joint estimate), and its pose replaces the estimate's motion, its planes the plane motions.
/// Returns the pose and its uncertainty (`None`, the joint estimate kept, before the filter
/// runs) and whether the filter started again.
fn filtered(
    filter: &mut PoseFilter,
    planes: &PlaneSet,
    goal: &GoalPlanes,
    est: &mut Estimate,
    d_hat: f64,
    (points, known): (&mut Vec<GoalPoint>, &mut Vec<(usize, Vector3<f64>)>),
) -> (Option<PoseBelief>, bool) {
    filter.image();
    let running = filter.is_running() || (goal.is_fixed() && filter.may_start());
    if !running {
        return (None, false);
    }
    points.clear();
    known.clear();
    for i in 0..planes.len() {
        let weight = planes.row(i).product();
        if weight < MIN_WEIGHT {
            continue;
        }
        if let Some(pi) = goal.plane(i) {
            known.push((i, pi));
        }
        let (current, at_goal) = planes.correspondences(i);
        points.extend(current.iter().zip(at_goal).map(|(x, g)| GoalPoint {
            current: *x,
            ray: Vector3::new(g.x, g.y, 1.0),
            plane: i,
            weight,
        }));
    }
    let seed = Pose::from_parts(
        (est.motion.t_over_d * d_hat).into(),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(est.motion.r)),
    );
    // Without a correction (too few points), the prediction.
    let restarted = filter
        .update(&seed, points, known)
        .is_some_and(|u| u.restarted);
    let Some((pose, p)) = filter.state() else {
        return (None, false);
    };
    est.set_pose(
        pose.rotation.to_rotation_matrix().matrix(),
        &pose.translation.vector,
        d_hat,
        |i| filter.plane(i).or_else(|| goal.plane(i)),
    );
    let (goal_from_camera_m, covariance_m) = filter.metric().expect("a running filter");
    let belief = PoseBelief {
        goal_from_camera_m,
        covariance_m,
        sd: std::array::from_fn(|k| p[(k, k)].sqrt()),
    };
    (Some(belief), restarted)
}

/// Ends a per-plane stage on the step's stopwatch.
fn lap(diag: &mut Diagnostics, stage: ObserveStage) {
    diag.lap(match stage {
        ObserveStage::Dlts => Stage::Dlts,
        ObserveStage::PlaneMeasures => Stage::PlaneMeasures,
        ObserveStage::Weights => Stage::Weights,
    })
}

/// The step's weight rows into `diag`, and an event for every plane whose share left `H_res`
/// at once.
fn report(planes: &PlaneSet, names: &[String], diag: &mut Diagnostics) {
    diag.weights.extend(planes.rows().cloned());
    for (i, name) in names.iter().enumerate() {
        if planes.left_at_once(i) {
            diag.events.push(format!(
                "plane {name} leaves H_res at once: its fit is invalid (no homography, or \
                 its features on a line)"
            ));
        }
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
        let usable = |f: usize| obs.measured.px[f].is_some() && obs.goal_px[f].is_some() && on(f);
        if let Some(r) = self.feature.filter(|&r| usable(r)) {
            self.last_px = obs.measured.px[r];
            return Some(r);
        }
        if self.pinned && self.last_px.is_none() {
            return None;
        }
        let key = |f: usize| match self.last_px {
            Some(anchor) => (*obs.measured.px[f].expect("usable") - *anchor).norm(),
            None => (*obs.goal_px[f].expect("usable") - Point2::new(obs.camera.cx, obs.camera.cy))
                .norm(),
        };
        let best = (0..obs.measured.px.len())
            .filter(|&f| usable(f))
            .min_by(|&a, &b| key(a).total_cmp(&key(b)));
        self.feature = best;
        self.last_px = best.and_then(|f| obs.measured.px[f]);
        best
    }
}
