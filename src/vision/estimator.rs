//! The seam of the motion estimators: one [`Estimator`] trait, named by an [`EstimatorKind`],
//! that turns one step's [`PlaneSet`] into an [`Estimate`] carrying everything a law reads of
//! it (the motion, and every plane's own motion consistent with it). The implementations are in
//! `estimators/`, one file each; `estimators/mod.rs` is the registry.

use super::decomposition::{motion_distance, Motion, Rule, Solutions};
use super::planes::PlaneSet;
use super::subspace::PlaneModel;
use super::Homography;
use nalgebra::{Matrix3, Vector3};
use std::fmt;
use std::str::FromStr;

/// The motion estimators, by the name a scene (`[vision] estimator`), `servo estimate` and the
/// Python package use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EstimatorKind {
    /// Every plane's homography jointly: the rank-4 subspace seed, refined to the maximum
    /// likelihood motion over the weighted planes (the default).
    Joint,
    /// The paper's: the decomposition of the fused homography `H_res` alone (eq. 3).
    Fused,
    /// One physical plane's homography at a time, switched when it degenerates (the
    /// single-homography baselines).
    SinglePlane,
    /// The joint estimate until the run's scale is fixed, then an iterated extended Kalman
    /// filter of the pose (`filter.rs`): predicted by the commanded twist, corrected by every
    /// known plane's points.
    Filtered,
}

impl EstimatorKind {
    /// Every estimator, in the order of the documentation.
    pub const ALL: [EstimatorKind; 4] = [
        EstimatorKind::Joint,
        EstimatorKind::Fused,
        EstimatorKind::SinglePlane,
        EstimatorKind::Filtered,
    ];

    /// The estimator's name.
    pub fn name(self) -> &'static str {
        match self {
            EstimatorKind::Joint => "joint",
            EstimatorKind::Fused => "fused",
            EstimatorKind::SinglePlane => "single-plane",
            EstimatorKind::Filtered => "filtered",
        }
    }
}

impl fmt::Display for EstimatorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is no estimator's.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownEstimator(pub String);

impl fmt::Display for UnknownEstimator {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<&str> = EstimatorKind::ALL.iter().map(|k| k.name()).collect();
        write!(
            f,
            "unknown estimator {:?}; expected one of: {}",
            self.0,
            names.join(", ")
        )
    }
}

impl std::error::Error for UnknownEstimator {}

impl FromStr for EstimatorKind {
    type Err = UnknownEstimator;
    fn from_str(s: &str) -> Result<Self, UnknownEstimator> {
        EstimatorKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| UnknownEstimator(s.to_string()))
    }
}

/// Why no estimate could be made.
#[derive(Debug, Clone, PartialEq)]
pub enum VisionError {
    /// No plane has a homography: 4 measured features with a goal image, not all on a line.
    NoPlane,
    /// The single-plane estimator finds no plane with a homography to use.
    NoPlaneToUse,
    /// Planes have homographies, but the weights reject every one of them.
    Rejected,
    /// The estimate is not finite (degenerate or absurd correspondences).
    NonFinite,
    /// The camera is at the plane of the homography in use (the paper's scale, eq. 7, divides
    /// by `det H`, the ratio of distances `d*/d`).
    AtPlane {
        /// `det H` (signed).
        det: f64,
    },
    /// No measured feature has a depth at the goal to fix the translation scale.
    NoGoalDepth,
}

impl fmt::Display for VisionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            VisionError::NoPlane => {
                write!(
                    f,
                    "no plane has a homography (4 measured features, not all on a line)"
                )
            }
            VisionError::NoPlaneToUse => write!(f, "no plane has a homography"),
            VisionError::Rejected => {
                write!(
                    f,
                    "the weights reject every plane's homography (reprojection error, \
                     determinant or area rate)"
                )
            }
            VisionError::NonFinite => {
                write!(f, "the estimate is not finite (degenerate correspondences)")
            }
            VisionError::AtPlane { det } => write!(
                f,
                "det(H) = {det:.3e}: the camera is at the homography's plane"
            ),
            VisionError::NoGoalDepth => {
                write!(f, "no measured feature has a goal depth to fix the scale")
            }
        }
    }
}

impl std::error::Error for VisionError {}

/// A motion estimator: from one step's planes to the motion of the current camera in the goal
/// frame. It may keep state from step to step (rotation hypotheses, the planes' goal normals,
/// the last translation direction), which the twist applied after each step carries forward.
pub trait Estimator: fmt::Debug + Send + Sync {
    /// The estimator's kind.
    fn kind(&self) -> EstimatorKind;

    /// This step's estimate into `out` (its buffers reused); on an error `out` holds nothing
    /// of this step but [`Estimate::plane_in_use`] and [`Estimate::switched_from`].
    fn estimate(&mut self, planes: &PlaneSet, out: &mut Estimate) -> Result<(), VisionError>;

    /// The angular velocity applied for `dt` seconds after the step (camera frame, rad/s):
    /// `R <- R exp([w]x dt)` of every rotation the estimator carries.
    fn applied(&mut self, angular: &Vector3<f64>, dt: f64);

    /// Plane `i`'s normal in the goal frame, once given or learned.
    fn goal_normal(&self, i: usize) -> Option<Vector3<f64>>;
}

/// One plane's part of an estimate: its homography, and what gives its own motion consistent
/// with the estimate's ([`Estimate::plane_motion`]).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct PlaneEvidence {
    /// Its homography at the step.
    pub(super) h: Option<Homography>,
    /// Its refined `m_i = |t| n_i / d_i` (current frame) when the joint refinement used it.
    pub(super) joint_m: Option<Vector3<f64>>,
    /// The visible solutions of its own decomposition, where it answers from them.
    pub(super) solutions: Option<Solutions>,
}

/// The estimate of one step: the motion of the current camera relative to the goal, and every
/// plane's own motion consistent with it. Made by an [`Estimator`], its buffers reused from
/// step to step; everything in it is of the step it was made at.
#[derive(Debug, Clone)]
pub struct Estimate {
    /// `H_res` (current -> goal): `sum lambda_i H_i` of the planes' normalised homographies
    /// (their shares sum to 1, so it is close to normalised but not exactly), with the joint
    /// estimate `R + t^ (sum lambda_i m_i)^T` rebuilt from it, or the one plane's in use.
    pub h: Matrix3<f64>,
    /// Its chosen decomposition `(R, t/d, n)`, `n` the virtual plane's normal (current frame).
    pub motion: Motion,
    /// The rule that chose the decomposition.
    pub rule: Rule,
    /// `det(H_res) = d*/d` (metric, for depth).
    pub det: f64,
    pub(super) plane_in_use: Option<usize>,
    pub(super) switched_from: Option<usize>,
    pub(super) planes: Vec<PlaneEvidence>,
    pub(super) joint_models: Vec<PlaneModel>,
}

impl Estimate {
    /// An empty estimate for a scene of `planes` planes.
    pub fn new(planes: usize) -> Self {
        Self {
            h: Matrix3::zeros(),
            motion: Motion {
                r: Matrix3::identity(),
                t_over_d: Vector3::zeros(),
                n: Vector3::zeros(),
            },
            rule: Rule::Prior,
            det: f64::NAN,
            plane_in_use: None,
            switched_from: None,
            planes: vec![PlaneEvidence::default(); planes],
            joint_models: Vec::with_capacity(planes),
        }
    }

    /// The one plane whose homography the estimate is made from (the single-plane estimator),
    /// `None` for the fused estimators.
    pub fn plane_in_use(&self) -> Option<usize> {
        self.plane_in_use
    }

    /// The plane used before this step, when the single-plane estimator switched from it.
    pub fn switched_from(&self) -> Option<usize> {
        self.switched_from
    }

    /// Plane `i`'s homography and its motion `(R, t/d_i, n_i)` consistent with the estimate:
    /// from the joint refinement when the plane took part (all planes share `R` and the
    /// direction of `t`); otherwise the visible solution of the plane's own decomposition
    /// closest to the estimate's motion; `None` for a plane without a homography or one the
    /// joint refinement left out because its weights reject its homography.
    pub fn plane_motion(&self, i: usize) -> Option<(Homography, Motion)> {
        self.plane_motion_for(i, &self.motion)
    }

    /// [`Estimate::plane_motion`] consistent with `chosen` instead of the estimate's motion.
    pub(super) fn plane_motion_for(
        &self,
        i: usize,
        chosen: &Motion,
    ) -> Option<(Homography, Motion)> {
        let plane = &self.planes[i];
        let h = plane.h?;
        if let Some(m) = plane.joint_m.filter(|m| m.norm() > 0.0) {
            let t_hat = chosen.t_over_d.normalize();
            return Some((
                Homography::rigid(&chosen.r, &t_hat, &m),
                Motion {
                    r: chosen.r,
                    t_over_d: t_hat * m.norm(),
                    n: m.normalize(),
                },
            ));
        }
        let best = plane
            .solutions?
            .iter()
            .min_by(|a, b| motion_distance(a, chosen).total_cmp(&motion_distance(b, chosen)))
            .copied()?;
        Some((h, best))
    }

    /// The cost models of the planes of the joint refinement (empty when the estimate made
    /// none): [`subspace::start_cost`](super::subspace::start_cost) of them is the
    /// maximum-likelihood cost of any motion on the step's measurements.
    pub fn joint_models(&self) -> &[PlaneModel] {
        &self.joint_models
    }

    /// The motion replaced by the pose `c*Tc = (R, t)` (`t` in the run's scale, `d_hat` the
    /// distance [`Scale`](super::Scale) gave: `t/d = t / d_hat`), and every plane whose goal
    /// plane `pi*` is known (`goal`) given the motion it implies, `m_i = |t| n_i / d_i` with
    /// `n_i / d_i = R^T pi* / (1 - pi*^T t)` (a plane at the camera's centre keeps its own).
    pub fn set_pose(
        &mut self,
        r: &Matrix3<f64>,
        t: &Vector3<f64>,
        d_hat: f64,
        goal: impl Fn(usize) -> Option<Vector3<f64>>,
    ) {
        self.motion.r = *r;
        self.motion.t_over_d = t / d_hat;
        let s = t.norm();
        for (i, plane) in self.planes.iter_mut().enumerate() {
            let Some(pi) = goal(i).filter(|_| plane.h.is_some()) else {
                continue;
            };
            let den = 1.0 - pi.dot(t);
            if den.abs() > 1e-9 {
                plane.joint_m = Some(r.transpose() * pi * (s / den));
            }
        }
    }

    /// The sign of the translation gauge flipped: `(t^, m_i)` and `(-t^, -m_i)` give the same
    /// homographies, and the known goal planes decided for the other (module `scale`).
    pub(super) fn flip_translation(&mut self) {
        self.motion.t_over_d = -self.motion.t_over_d;
        self.motion.n = -self.motion.n;
    }
}
