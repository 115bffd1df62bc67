//! One step of the vision pipeline: per-plane homographies, basis selection, weights, fusion
//! and decomposition, with buffers reused from step to step.

use super::decomposition::{
    choose, compatible_pair, decompose, motion_distance, Motion, Rule, Solutions,
};
use super::goal_normal::{GoalNormal, GoalNormalMode};
use super::homography::{self, Homography, RobustScratch};
use super::subspace::{
    basin_bound, joint_motion, refine_keep_best, PlaneModel, MAX_JOINT_PLANES, MAX_SEEDS,
    REFINED_SEEDS,
};
use super::WeightRow;
use super::{hull_area, one_sided, MIN_WEIGHT};
use crate::geometry::{Intrinsics, Normalized, Pixel};
use crate::model::Plane;
use crate::world::Frame;
use nalgebra::Matrix3;
use std::fmt;

/// A fit whose scale-free determinant is below this (in magnitude) is invalid: its features
/// have collapsed to a line (or a line and one point: 1e-17), a degenerate DLT whose matrix can
/// have a norm in the thousands. It leaves `H_res` at once.
pub const INVALID_DET: f64 = 1e-6;

/// Most a plane's share of `H_res` changes in a step while its fit stays valid: a share whose
/// weights fall fades out (the low-pass alone moves a share of 0.25 by 0.05 at its first step).
pub const MAX_SHARE_STEP: f64 = 0.05;

/// A plane's target share of `H_res` below this is cut to 0 (the weights stage of
/// [`Pipeline::observe`]).
const MIN_SHARE: f64 = 0.01;

/// The fused homography's visibility test (which decomposition has the points in front) uses
/// the points of the planes whose share of `H_res` is above this: a fading plane's points do
/// not vote.
const VISIBILITY_SHARE: f64 = 0.05;

/// Inlier threshold of the robust fit (`[vision] robust = true`), pixels of transfer error.
const ROBUST_INLIER_PX: f64 = 2.0;

/// A plane out of the bases replaces the weakest basis only when its hull is this many times
/// larger (hysteresis: two planes of about the same area do not swap bases at every step).
const BASIS_SWAP_AREA: f64 = 1.5;

/// A choice between decompositions is clear when the best is more than this many times its
/// own mismatch (plus [`CLEAR_MARGIN_FLOOR`]) ahead of the next: the planes' pairs in
/// [`Pipeline::reference_motion`].
const CLEAR_MARGIN: f64 = 2.0;

/// The absolute part of a clear margin (rotation angle in radians plus translation chord),
/// in [`Pipeline::reference_motion`] and `clearly_closest`.
const CLEAR_MARGIN_FLOOR: f64 = 1e-3;

/// Parameters of the pipeline (`[weights]` and `[vision]` in the scene file).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisionParams {
    /// Reprojection (RMS transfer) error threshold and sigma, pixels.
    pub reproj_thres_px: f64,
    /// Sigma of the reprojection weight beyond its threshold, pixels.
    pub reproj_sigma_px: f64,
    /// Scale-free determinant threshold and sigma.
    pub det_thres: f64,
    /// Sigma of the determinant weight beyond its threshold.
    pub det_sigma: f64,
    /// Relative area rate threshold and sigma, 1/s (negative: shrinking).
    pub area_rate_thres: f64,
    /// Sigma of the area-rate weight beyond its threshold, 1/s.
    pub area_rate_sigma: f64,
    /// Time constant of the low-pass on the area rate, seconds (0: none).
    pub area_smoothing_s: f64,
    /// A region whose feature centroid is closer than this to the image border is not a basis.
    pub border_margin_px: f64,
    /// Time constant of the low-pass on the weights, seconds (0: none).
    pub smoothing_s: f64,
    /// Most bases fused (the paper: 4).
    pub max_bases: usize,
    /// Trimmed refit against outliers in each homography.
    pub robust: bool,
    /// Estimate the motion from all planes jointly (subspace + maximum likelihood); false:
    /// the paper's decomposition of `H_res` alone.
    pub joint: bool,
    /// Where the planes' goal normals come from ([`GoalNormal`]).
    pub goal_normal: GoalNormalMode,
}

impl Default for VisionParams {
    fn default() -> Self {
        Self {
            reproj_thres_px: 1.0,
            reproj_sigma_px: 1.0,
            det_thres: 0.2,
            det_sigma: 0.06,
            area_rate_thres: -0.3,
            area_rate_sigma: 0.3,
            area_smoothing_s: 0.5,
            border_margin_px: 20.0,
            smoothing_s: 0.2,
            max_bases: 4,
            robust: false,
            joint: true,
            goal_normal: GoalNormalMode::Learned,
        }
    }
}

/// Which homography [`Pipeline::estimate`] decomposes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// `H_res = sum lambda_i H_i` (and, with `[vision] estimator = "joint"`, all planes jointly).
    Fused,
    /// One plane's own homography.
    Plane(usize),
}

/// The stages of [`Pipeline::observe`], in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObserveStage {
    /// Every plane's correspondences and homography (the DLTs).
    Dlts,
    /// Every plane's reprojection error, border distance, hull area and its rate.
    PlaneMeasures,
    /// Basis selection and the weights.
    Weights,
}

/// Why no estimate could be made.
#[derive(Debug, Clone, PartialEq)]
pub enum VisionError {
    /// No plane has a homography: 4 measured features with a goal image, not all on a line.
    NoPlane,
    /// Planes have homographies, but the weights reject every one of them.
    Rejected,
    /// The estimate is not finite (degenerate or absurd correspondences).
    NonFinite,
    /// The observation given to [`Pipeline::estimate`] is not the pipeline's latest.
    Stale,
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
            VisionError::Stale => write!(
                f,
                "the observation is not the pipeline's latest (observe this step's frame first)"
            ),
        }
    }
}

/// What [`Pipeline::observe`] returns: the proof that this step's per-plane stages ran, which
/// [`Pipeline::estimate`] asks for. Only the pipeline makes one, and only the pipeline's
/// latest is accepted, so an estimate is never made from another step's measures.
#[must_use = "the step's estimate needs it"]
#[derive(Debug)]
pub struct Observed {
    step: u64,
}

/// The number of the next observed step, across every pipeline of the process (from 1: a new
/// pipeline's 0 is no step), so that an observation or an estimate is only ever its own
/// pipeline's.
static NEXT_STEP: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);

/// The first stage's result: every plane's correspondences and homography are this step's.
struct Fitted;

/// The second stage's result: every plane's measures are this step's.
struct Measured;

/// The estimate of one step, made only by [`Pipeline::estimate`].
#[derive(Debug, Clone, Copy)]
pub struct Estimate {
    /// `H_res` (current -> goal): `sum lambda_i H_i` of the planes' normalised homographies
    /// (their shares sum to 1, so it is close to normalised but not exactly), or, with the
    /// joint estimate, `R + t^ (sum lambda_i m_i)^T` rebuilt from it.
    pub h: Matrix3<f64>,
    /// Its chosen decomposition `(R, t/d, n)`, `n` the virtual plane's normal (current frame).
    pub motion: Motion,
    /// The rule that chose the decomposition.
    pub rule: Rule,
    /// `det(H_res) = d*/d` (metric, for depth).
    pub det: f64,
    /// The pipeline's step this estimate belongs to ([`Pipeline::plane_motion`]).
    step: u64,
}

#[derive(Debug, Clone, Default)]
struct PlaneState {
    h: Option<Homography>,
    row: WeightRow,
    prev_area: Option<f64>,
    border: f64,
    /// The sorted order of the plane's image points at the last step ([`hull_area`]).
    hull_order: Vec<usize>,
    /// Range of this plane's correspondences in the pipeline's buffers.
    range: std::ops::Range<usize>,
    /// Its share left `H_res` at once at this step: its fit became invalid ([`INVALID_DET`]).
    left: bool,
}

/// Rotations carried from step to step to resolve what one step's geometry cannot (a single
/// plane: two visible solutions, no second homography, no off-plane points).
///
/// The true `R = c*Rc` evolves as `R <- R exp([w]x dt)` under the commanded angular velocity;
/// the other solution of the decomposition does not. While two solutions stay undecided, each
/// hypothesis is propagated and matched to the nearest new solution, and its mismatch is
/// accumulated: the hypothesis with the smaller total is chosen (`temporal`). A new ambiguity
/// starts from the solution nearest the previously chosen rotation, or, at the first step,
/// from the one whose normal is closest to the optical axis (`prior`).
#[derive(Debug, Clone, Default)]
struct Tracks {
    chosen: Option<Matrix3<f64>>,
    hypotheses: Option<[(Matrix3<f64>, f64); 2]>,
}

impl Tracks {
    fn resolve(&mut self, candidates: &Solutions) -> Option<(Motion, Rule)> {
        let mut it = candidates.iter();
        let c = [*it.next()?, *it.next()?];
        let nearest = |r: &Matrix3<f64>| {
            let (d0, d1) = ((c[0].r - r).norm(), (c[1].r - r).norm());
            if d0 <= d1 {
                (0, d0)
            } else {
                (1, d1)
            }
        };
        if let Some(h) = &mut self.hypotheses {
            let mut continues = [0usize; 2];
            for (j, (r, score)) in h.iter_mut().enumerate() {
                let (k, e) = nearest(r);
                *score += e;
                *r = c[k].r;
                continues[j] = k;
            }
            let j = if h[0].1 <= h[1].1 { 0 } else { 1 };
            return Some((c[continues[j]], Rule::Temporal));
        }
        self.hypotheses = Some([(c[0].r, 0.0), (c[1].r, 0.0)]);
        match self.chosen {
            Some(r) => Some((c[nearest(&r).0], Rule::Temporal)),
            None => {
                let k = if c[0].n.z.abs() >= c[1].n.z.abs() {
                    0
                } else {
                    1
                };
                Some((c[k], Rule::Prior))
            }
        }
    }
}

/// The pipeline and its state across steps (selection, smoothed weights, previous rotation).
#[derive(Debug, Clone)]
pub struct Pipeline {
    params: VisionParams,
    camera: Intrinsics,
    planes: Vec<PlaneState>,
    feature_ranges: Vec<std::ops::Range<usize>>,
    cur: Vec<Normalized>,
    goal: Vec<Normalized>,
    px: Vec<Pixel>,
    hull: Vec<Pixel>,
    robust: RobustScratch,
    vis_cur: Vec<Normalized>,
    vis_goal: Vec<Normalized>,
    tracks: Tracks,
    /// Per plane, the visible solutions of its own homography's decomposition at this step,
    /// where [`Pipeline::plane_motion`] answers from them (None elsewhere).
    solutions: Vec<Option<Solutions>>,
    /// `(H_i, lambda_i)` of the planes with a homography (reused buffer).
    weighted: Vec<(Homography, f64)>,
    /// Planes of the joint refinement: (plane, correspondence range, weight), their cost
    /// models and their m_i.
    joint_planes: Vec<(usize, std::ops::Range<usize>, f64)>,
    joint_models: Vec<PlaneModel>,
    joint_buf: Vec<nalgebra::Vector3<f64>>,
    /// Per plane, its refined `m_i = |t| n_i / d_i` at this step (None: not refined).
    joint_m: Vec<Option<nalgebra::Vector3<f64>>>,
    /// The translation direction of the last joint refinement (its next starting point).
    previous_t_hat: Option<nalgebra::Vector3<f64>>,
    /// Per plane, its normal in the goal frame (given or learned).
    goal_normals: Vec<GoalNormal>,
    /// The number of the last observed step (0 before the first; [`Observed`], [`Estimate`]).
    step: u64,
}

impl Pipeline {
    /// A pipeline for `planes` seen through `camera`.
    pub fn new(params: VisionParams, camera: Intrinsics, planes: &[Plane]) -> Self {
        let n: usize = planes.iter().map(|p| p.features.len()).sum();
        Self {
            params,
            camera,
            planes: (0..planes.len())
                .map(|i| PlaneState {
                    row: WeightRow {
                        plane: i,
                        ..Default::default()
                    },
                    hull_order: Vec::with_capacity(planes[i].features.len()),
                    ..Default::default()
                })
                .collect(),
            feature_ranges: planes.iter().map(|p| p.features.clone()).collect(),
            cur: Vec::with_capacity(n),
            goal: Vec::with_capacity(n),
            px: Vec::with_capacity(n),
            hull: Vec::with_capacity(n),
            robust: RobustScratch::default(),
            vis_cur: Vec::with_capacity(n),
            vis_goal: Vec::with_capacity(n),
            tracks: Tracks::default(),
            weighted: Vec::with_capacity(planes.len()),
            joint_planes: Vec::with_capacity(planes.len()),
            joint_models: Vec::with_capacity(planes.len()),
            joint_buf: Vec::with_capacity(planes.len()),
            joint_m: vec![None; planes.len()],
            previous_t_hat: None,
            solutions: vec![None; planes.len()],
            goal_normals: vec![GoalNormal::default(); planes.len()],
            step: 0,
        }
    }

    /// Gives every plane's normal in the goal frame (`[vision] goal_normal = "truth"`), in
    /// plane order, pointing away from the goal camera.
    pub fn set_goal_normals(&mut self, normals: impl IntoIterator<Item = nalgebra::Vector3<f64>>) {
        for (g, n) in self.goal_normals.iter_mut().zip(normals) {
            *g = GoalNormal::given(n);
        }
    }

    /// Plane `i`'s goal normal, once given or learned.
    pub fn goal_normal(&self, i: usize) -> Option<nalgebra::Vector3<f64>> {
        self.goal_normals[i].normal()
    }

    /// Per-plane weight rows of the last step (every plane, selected or not).
    pub fn rows(&self) -> impl Iterator<Item = &WeightRow> {
        self.planes.iter().map(|p| &p.row)
    }

    /// Plane `i`'s weight row of the last step.
    pub fn row(&self, i: usize) -> &WeightRow {
        &self.planes[i].row
    }

    /// The current homography of plane `i`, if it has one.
    pub fn plane_homography(&self, i: usize) -> Option<&Homography> {
        self.planes[i].h.as_ref()
    }

    /// Plane `i`'s homography and its motion `(R, t/d_i, n_i)` consistent with the motion of
    /// `estimate`, an estimate of this step (`None` for another step's, or a pipeline's
    /// other than this one), as [`Pipeline::plane_motion_for`] its motion.
    pub fn plane_motion(&self, i: usize, estimate: &Estimate) -> Option<(Homography, Motion)> {
        if estimate.step != self.step {
            return None;
        }
        self.plane_motion_for(i, &estimate.motion)
    }

    /// Plane `i`'s homography and its motion `(R, t/d_i, n_i)` consistent with `chosen`: from
    /// the joint refinement when the plane took part; `None` for a plane it left out because
    /// its weights reject its homography; otherwise (no joint estimate at this step, or a plane
    /// beyond its [`MAX_JOINT_PLANES`] heaviest) the visible solution of the plane's own
    /// decomposition closest to `chosen` (all planes share `R` and the direction of `t`).
    fn plane_motion_for(&self, i: usize, chosen: &Motion) -> Option<(Homography, Motion)> {
        let h = self.planes[i].h?;
        if let Some(m) = self.joint_m[i].filter(|m| m.norm() > 0.0) {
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
        self.solutions[i]?;
        let best = self.solutions[i]?
            .iter()
            .min_by(|a, b| motion_distance(a, chosen).total_cmp(&motion_distance(b, chosen)))
            .copied()?;
        Some((h, best))
    }

    /// Whether plane `i`'s share left `H_res` at once at this step, its fit invalid
    /// ([`INVALID_DET`]).
    pub fn left_at_once(&self, i: usize) -> bool {
        self.planes[i].left
    }

    /// The cost models of the planes of the last joint refinement (empty when the last
    /// estimate made none): [`subspace::start_cost`](super::subspace::start_cost) of them is
    /// the maximum-likelihood cost of any motion on this step's measurements.
    pub fn joint_models(&self) -> &[PlaneModel] {
        &self.joint_models
    }

    /// Tells the pipeline the angular velocity commanded for the next `dt` (camera frame), so
    /// that it can predict the rotation `R <- R exp([w]x dt)` of each hypothesis it tracks.
    pub fn commanded(&mut self, w: &nalgebra::Vector3<f64>, dt: f64) {
        let step = *nalgebra::Rotation3::new(w * dt).matrix();
        if let Some(r) = &mut self.tracks.chosen {
            *r *= step;
        }
        for (r, _) in self.tracks.hypotheses.iter_mut().flatten() {
            *r *= step;
        }
    }

    /// Runs one step on the tracker's frame.
    pub fn update(
        &mut self,
        frame: &Frame,
        goal_px: &[Option<Pixel>],
        dt: f64,
    ) -> Result<Estimate, VisionError> {
        let observed = self.observe(frame, goal_px, dt);
        self.estimate(&observed, Source::Fused)
    }

    /// The per-plane part of a step: every plane's homography, errors and weights, the bases.
    /// [`Pipeline::estimate`] reads what it leaves, given what it returns.
    pub fn observe(&mut self, frame: &Frame, goal_px: &[Option<Pixel>], dt: f64) -> Observed {
        self.observe_staged(frame, goal_px, dt, |_| {})
    }

    /// [`Pipeline::observe`], calling `done` after each of its stages (in this order: the
    /// DLTs, the planes' measures, the weights), for a stopwatch.
    pub fn observe_staged(
        &mut self,
        frame: &Frame,
        goal_px: &[Option<Pixel>],
        dt: f64,
        mut done: impl FnMut(ObserveStage),
    ) -> Observed {
        let fitted = self.fit_planes(frame, goal_px);
        done(ObserveStage::Dlts);
        let measured = self.plane_measures(fitted, dt);
        done(ObserveStage::PlaneMeasures);
        let observed = self.weights(measured, dt);
        done(ObserveStage::Weights);
        observed
    }

    /// The weights stage of [`Pipeline::observe`], after the planes' measures: basis
    /// selection, then the weights; the step is then observed.
    fn weights(&mut self, _: Measured, dt: f64) -> Observed {
        self.select();
        self.weigh(dt);
        self.step = NEXT_STEP.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Observed { step: self.step }
    }

    /// The motion of the step `observed` (what [`Pipeline::observe`] returned) from the fused
    /// homography or from one plane's alone (the single-homography baselines: no fusion, no
    /// joint estimate); [`VisionError::Stale`] for an observation older than the pipeline's
    /// latest.
    pub fn estimate(
        &mut self,
        observed: &Observed,
        source: Source,
    ) -> Result<Estimate, VisionError> {
        if observed.step != self.step {
            return Err(VisionError::Stale);
        }
        let (h, joint) = match source {
            Source::Fused => {
                let mut h = Matrix3::zeros();
                for p in &self.planes {
                    if let (Some(hi), true) = (p.h, p.row.lambda > 0.0) {
                        h += *hi * p.row.lambda;
                    }
                }
                (h, self.params.joint)
            }
            Source::Plane(i) => (self.planes[i].h.map_or_else(Matrix3::zeros, |h| *h), false),
        };
        // Fused: at least one plane the weights accept (a fading share of rejected planes
        // alone is no estimate).
        let accepted = match source {
            Source::Fused => self
                .planes
                .iter()
                .any(|p| p.h.is_some() && p.row.lambda > 0.0 && p.row.product() >= MIN_WEIGHT),
            Source::Plane(_) => true,
        };
        if h == Matrix3::zeros() || !accepted {
            let fitted = match source {
                Source::Fused => self.planes.iter().any(|p| p.h.is_some()),
                Source::Plane(_) => false,
            };
            return Err(if fitted {
                VisionError::Rejected
            } else {
                VisionError::NoPlane
            });
        }
        // Visibility with the points of the planes that make `h`.
        self.vis_cur.clear();
        self.vis_goal.clear();
        for (i, p) in self.planes.iter().enumerate() {
            let used = match source {
                Source::Fused => p.row.lambda > VISIBILITY_SHARE,
                Source::Plane(k) => i == k,
            };
            if used {
                self.vis_cur.extend_from_slice(&self.cur[p.range.clone()]);
                self.vis_goal.extend_from_slice(&self.goal[p.range.clone()]);
            }
        }
        self.weighted.clear();
        self.weighted.extend(
            self.planes
                .iter()
                .filter_map(|p| p.h.map(|h| (h, p.row.lambda))),
        );
        self.joint_m.iter_mut().for_each(|m| *m = None);
        let subspace = if joint {
            joint_motion(&self.weighted, &h, &self.vis_cur)
        } else {
            None
        };
        // Whether every plane's own decomposition is this step's.
        let mut decomposed = false;
        // Whether the geometry of this step decided between the decompositions (the planes'
        // goal normals learn from such steps only).
        let mut confident = false;
        let (init, rule) = match subspace {
            Some(m) => {
                confident = true;
                self.tracks.hypotheses = None;
                (m, Rule::Subspace)
            }
            None => {
                let candidates = decompose(&h).visible(&self.vis_cur, &self.vis_goal);
                let reference = self.reference_motion();
                decomposed = true;
                let epipolar = Some((&self.cur[..], &self.goal[..]));
                let prior = if candidates.len() > 1 {
                    self.prior_choice(source, &candidates)
                } else {
                    None
                };
                let reference_motion = reference.map(|(m, _)| m);
                match prior.or_else(|| choose(&candidates, reference_motion.as_ref(), epipolar)) {
                    Some(decided) => {
                        self.tracks.hypotheses = None;
                        // The geometry decided (not the prior, nor an unclear pair of planes).
                        confident = match decided.1 {
                            Rule::SecondPlane => reference.is_some_and(|(_, clear)| clear),
                            Rule::GoalNormal => false,
                            _ => true,
                        };
                        decided
                    }
                    None => self
                        .tracks
                        .resolve(&candidates)
                        .ok_or(VisionError::NoPlane)?,
                }
            }
        };
        // The chosen solution seeds the joint maximum-likelihood refinement over all planes
        // (a pure rotation has no translation direction to refine).
        let refined = joint && init.t_over_d.norm() > 1e-12;
        let estimate = if refined {
            self.refine_jointly(&init, rule, decomposed)
        } else {
            Estimate {
                h,
                motion: init,
                rule,
                det: h.determinant(),
                step: self.step,
            }
        };
        // The planes `plane_motion` answers for from their own decomposition, which must be
        // this step's (only the fallback above makes every plane's): without a joint estimate,
        // every plane; with one, the planes beyond its `MAX_JOINT_PLANES` heaviest. The joint
        // estimate answers for its own planes, and the planes it left out because their weights
        // reject their homography have no motion of their own.
        for k in 0..self.planes.len() {
            let own = !refined
                || (self.joint_m[k].is_none() && self.planes[k].row.product() >= MIN_WEIGHT);
            if !own {
                self.solutions[k] = None;
            } else if !decomposed {
                self.solutions[k] = self.own_solutions(k);
            }
        }
        self.tracks.chosen = Some(estimate.motion.r);
        let m = &estimate.motion;
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !(finite(estimate.h.as_slice())
            && finite(m.r.as_slice())
            && finite(m.t_over_d.as_slice())
            && finite(m.n.as_slice())
            && estimate.det.is_finite())
        {
            self.tracks = Tracks::default();
            self.previous_t_hat = None;
            return Err(VisionError::NonFinite);
        }
        if confident && self.params.goal_normal == GoalNormalMode::Learned {
            self.learn_goal_normals(&estimate.motion, refined);
        }
        Ok(estimate)
    }

    /// The decomposition the planes' goal normals pick among `candidates` (two visible
    /// solutions of the homography in use), `None` when they do not clearly: one plane's
    /// homography, by its own goal normal; the fused homography (whose virtual plane moves
    /// with the weights), by the motion the heaviest plane with a clear pick gives.
    fn prior_choice(&self, source: Source, candidates: &Solutions) -> Option<(Motion, Rule)> {
        if self.params.goal_normal == GoalNormalMode::Off {
            return None;
        }
        let previous = self.tracks.chosen;
        let pick = |k: usize, sols: &Solutions| self.goal_normals[k].pick(sols, previous.as_ref());
        let motion = match source {
            Source::Plane(k) => pick(k, candidates)?,
            Source::Fused => {
                let heaviest = (0..self.planes.len())
                    .filter(|&k| self.planes[k].row.product() >= MIN_WEIGHT)
                    .filter_map(|k| {
                        let m = pick(k, self.solutions[k].as_ref()?)?;
                        Some((self.planes[k].row.product(), m))
                    })
                    .max_by(|a, b| a.0.total_cmp(&b.0))?;
                *candidates.iter().min_by(|a, b| {
                    motion_distance(a, &heaviest.1).total_cmp(&motion_distance(b, &heaviest.1))
                })?
            }
        };
        Some((motion, Rule::GoalNormal))
    }

    /// Adds this step's sample of every plane's goal normal, after a step the geometry decided:
    /// a plane of the joint estimate of two planes or more (`joint`), or a plane whose own
    /// visible solutions include one clearly closest to the chosen motion.
    fn learn_goal_normals(&mut self, chosen: &Motion, joint: bool) {
        let several = joint && self.joint_models.len() >= 2;
        for k in 0..self.planes.len() {
            if self.planes[k].h.is_none() || self.planes[k].row.product() < MIN_WEIGHT {
                continue;
            }
            let from_joint = several && self.joint_m[k].is_some();
            let own = self.solutions[k].and_then(|s| clearly_closest(&s, chosen));
            let motion = if from_joint {
                self.plane_motion_for(k, chosen).map(|(_, m)| m)
            } else {
                own
            };
            if let Some(m) = motion {
                self.goal_normals[k].learn(&m);
            }
        }
    }

    /// The joint refinement of `(R, t^, m_i)` over the weighted planes (heaviest
    /// [`MAX_JOINT_PLANES`]), and the fused homography rebuilt from it,
    /// `H_res = R + t^ (sum lambda_i m_i)^T`, decomposed uniquely.
    fn refine_jointly(&mut self, init: &Motion, rule: Rule, decomposed: bool) -> Estimate {
        let t_hat = init.t_over_d.normalize();
        self.joint_planes.clear();
        // Every plane with a homography adds its evidence on the shared motion, weighted by
        // its three constraints (bases or not); the bases' lambdas make the virtual plane.
        for (i, p) in self.planes.iter().enumerate() {
            let w = p.row.product();
            if let (Some(_), true) = (p.h, w >= MIN_WEIGHT) {
                self.joint_planes.push((i, p.range.clone(), w));
            }
        }
        self.joint_planes.sort_by(|a, b| b.2.total_cmp(&a.2));
        self.joint_planes.truncate(MAX_JOINT_PLANES);
        self.joint_models.clear();
        for (i, range, w) in &self.joint_planes {
            let h = self.planes[*i].h.expect("has H");
            let (cur, goal) = (&self.cur[range.clone()], &self.goal[range.clone()]);
            self.joint_models.push(PlaneModel::new(&h, cur, goal, *w));
        }
        // Seeds, in a cascade that stops once the cost is that of a correct fit (at most
        // `basin_bound`, a chi-square bound above the planes' own fits):
        // 1. warm: the previous estimate carried by the commanded rotation (40 ms earlier the
        //    motion was nearly the same);
        // 2. cold: this step's initial motion and, when it came from decomposing H_res (no
        //    rank-one seed), every plane's visible solutions, which that fallback has computed;
        // 3. every remaining seed: the other distinct seeds of 2 when it had the planes'
        //    solutions, otherwise every plane's visible solutions (a rank-one seed thrown off
        //    by the noise), all refined (a local minimum of the translation direction can
        //    hold the two most promising seeds).
        // With one plane only the decomposition rules' choice is refined: one plane's cost
        // cannot tell its two visible decompositions apart (both explain its homography).
        // The sign of `t^` is left to visibility below.
        let several = self.joint_models.len() >= 2;
        let k = self.joint_models.len();
        let bound = basin_bound(&self.joint_models);
        let fits = |best: &Option<(Matrix3<f64>, nalgebra::Vector3<f64>, f64)>| {
            best.is_some_and(|b| b.2 <= bound)
        };
        self.joint_buf.clear();
        self.joint_buf.resize(k, nalgebra::Vector3::zeros());
        let mut best = None;
        let mut seeds = [(Matrix3::identity(), nalgebra::Vector3::z()); MAX_SEEDS];
        if let (Some(r), Some(t), true) = (self.tracks.chosen, self.previous_t_hat, several) {
            seeds[0] = (r, t);
            refine_keep_best(
                &seeds[..1],
                &self.joint_models,
                0..1,
                &mut best,
                &mut self.joint_buf,
            );
        }
        let mut n = 0;
        if !fits(&best) {
            let mut seed = |r: Matrix3<f64>, t: nalgebra::Vector3<f64>| {
                if n < MAX_SEEDS && t.norm() > 1e-12 {
                    seeds[n] = (r, t.normalize());
                    n += 1;
                }
            };
            seed(init.r, t_hat);
            if decomposed && several {
                for (i, _, _) in &self.joint_planes {
                    for s in self.solutions[*i].iter().flat_map(|s| s.iter()) {
                        seed(s.r, s.t_over_d);
                    }
                }
            }
            refine_keep_best(
                &seeds[..n],
                &self.joint_models,
                0..REFINED_SEEDS,
                &mut best,
                &mut self.joint_buf,
            );
        }
        if several && decomposed && !fits(&best) {
            refine_keep_best(
                &seeds[..n],
                &self.joint_models,
                REFINED_SEEDS..MAX_SEEDS,
                &mut best,
                &mut self.joint_buf,
            );
        }
        if several && !decomposed && !fits(&best) {
            let mut n = 0;
            for (i, _, _) in &self.joint_planes {
                let p = &self.planes[*i];
                let (cur, goal) = (&self.cur[p.range.clone()], &self.goal[p.range.clone()]);
                let Some(h) = p.h else { continue };
                for s in decompose(&h).visible(cur, goal).iter() {
                    if n < MAX_SEEDS && s.t_over_d.norm() > 1e-12 {
                        seeds[n] = (s.r, s.t_over_d.normalize());
                        n += 1;
                    }
                }
            }
            refine_keep_best(
                &seeds[..n],
                &self.joint_models,
                0..MAX_SEEDS,
                &mut best,
                &mut self.joint_buf,
            );
        }
        let (r, mut t_hat, _) = best.expect("the initial motion is a seed");
        // `(t^, m_i)` and `(-t^, -m_i)` give the same homographies: the sign is the one that
        // puts the points in front of their planes, `m_i^T p > 0` (n_i^T p = d_i > 0, DESIGN.md),
        // summed over the planes' points in the current view.
        let front: f64 = self
            .joint_planes
            .iter()
            .zip(&self.joint_buf)
            .map(|((_, range, _), m)| {
                let sum = self.cur[range.clone()]
                    .iter()
                    .fold(nalgebra::Vector3::zeros(), |a, p| a + p.to_homogeneous());
                m.dot(&sum)
            })
            .sum();
        if front < 0.0 {
            t_hat = -t_hat;
            self.joint_buf.iter_mut().for_each(|m| *m = -*m);
        }
        self.previous_t_hat = Some(t_hat);
        let mut m_res = nalgebra::Vector3::zeros();
        let mut total = 0.0;
        for ((i, _, _), m) in self.joint_planes.iter().zip(&self.joint_buf) {
            self.joint_m[*i] = Some(*m);
            let lambda = self.planes[*i].row.lambda;
            m_res += m * lambda;
            total += lambda;
        }
        if total > 0.0 {
            m_res /= total;
        }
        let h = r + t_hat * m_res.transpose();
        let len = m_res.norm();
        let motion = if len > 0.0 {
            Motion {
                r,
                t_over_d: t_hat * len,
                n: m_res / len,
            }
        } else {
            Motion {
                r,
                t_over_d: nalgebra::Vector3::zeros(),
                n: nalgebra::Vector3::zeros(),
            }
        };
        Estimate {
            h,
            motion,
            rule,
            det: h.determinant(),
            step: self.step,
        }
    }

    /// The first stage of [`Pipeline::observe`]: every plane's correspondences
    /// (normalised coordinates, measured now and in the goal image) and, from 4 of them, its
    /// homography by the DLT, scaled, signed and with its scale-free determinant.
    fn fit_planes(&mut self, frame: &Frame, goal_px: &[Option<Pixel>]) -> Fitted {
        self.cur.clear();
        self.goal.clear();
        self.px.clear();
        let cam = self.camera;
        for (i, features) in self.feature_ranges.iter().enumerate() {
            let start = self.cur.len();
            for f in features.clone() {
                if let (Some(m), Some(g)) = (frame.measured_px[f], goal_px[f]) {
                    self.cur.push(cam.to_normalized(&m));
                    self.goal.push(cam.to_normalized(&g));
                    self.px.push(m);
                }
            }
            let state = &mut self.planes[i];
            state.range = start..self.cur.len();
            let (cur, goal) = (
                &self.cur[state.range.clone()],
                &self.goal[state.range.clone()],
            );
            state.row.points = cur.len();
            let fit = if cur.len() < 4 {
                None
            } else if self.params.robust {
                homography::estimate_robust(
                    cur,
                    goal,
                    cam.fx,
                    cam.fy,
                    ROBUST_INLIER_PX,
                    &mut self.robust,
                )
            } else {
                homography::estimate_fit(cur, goal)
            };
            state.h = fit.map(|f| f.h);
            state.row.det = fit.map_or(f64::NAN, |f| f.det);
        }
        Fitted
    }

    /// The second stage of [`Pipeline::observe`], after `fit_planes`: per
    /// plane with a homography, its RMS transfer error, the border distance of its feature
    /// centroid, the area of its features' hull and the low-passed rate of that area.
    fn plane_measures(&mut self, _: Fitted, dt: f64) -> Measured {
        let cam = self.camera;
        for state in &mut self.planes {
            let Some(h) = state.h else {
                state.prev_area = None;
                state.row.reproj_err = f64::NAN;
                state.row.area_rate = f64::NAN;
                continue;
            };
            let range = state.range.clone();
            let (cur, goal, px) = (
                &self.cur[range.clone()],
                &self.goal[range.clone()],
                &self.px[range],
            );
            state.row.reproj_err = homography::rms_transfer_px(&h, cur, goal, cam.fx, cam.fy);
            let centroid = px
                .iter()
                .fold(nalgebra::Vector2::zeros(), |a, p| a + p.coords)
                / px.len() as f64;
            state.border = cam.border_distance(&Pixel::new(centroid.x, centroid.y));
            let area = hull_area(px, &mut state.hull_order, &mut self.hull);
            // Relative rate (A_k - A_k-1) / (A_k-1 dt), low-passed over `area_smoothing_s` so
            // that a persistent decrease (occlusion or exit coming) counts, not one lost point.
            let instant = match state.prev_area {
                Some(a) if a > 0.0 && dt > 0.0 => (area - a) / (a * dt),
                _ => 0.0,
            };
            let alpha = if self.params.area_smoothing_s > 0.0 {
                (dt / self.params.area_smoothing_s).min(1.0)
            } else {
                1.0
            };
            let previous = if state.prev_area.is_some() && state.row.area_rate.is_finite() {
                state.row.area_rate
            } else {
                0.0
            };
            state.row.area_rate = previous + alpha * (instant - previous);
            state.prev_area = Some(area);
        }
        Measured
    }

    /// Basis selection (paper, algorithm step 3): up to `max_bases` planes with a homography
    /// whose feature centroid is at least `border_margin_px` inside the image, by image area.
    /// The selection is kept while its planes stay eligible; a newcomer replaces the weakest
    /// basis only when its area is 1.5 times larger (hysteresis), one change a step.
    fn select(&mut self) {
        let margin = self.params.border_margin_px;
        let eligible = |p: &PlaneState| p.h.is_some() && p.border >= margin;
        let area = |p: &PlaneState| p.prev_area.unwrap_or(0.0);
        for p in &mut self.planes {
            if !eligible(p) {
                p.row.selected = false;
            }
        }
        let max = self.params.max_bases;
        loop {
            let count = self.planes.iter().filter(|p| p.row.selected).count();
            let best_out = (0..self.planes.len())
                .filter(|&i| !self.planes[i].row.selected && eligible(&self.planes[i]))
                .max_by(|&a, &b| area(&self.planes[a]).total_cmp(&area(&self.planes[b])));
            let Some(best_out) = best_out else { break };
            if count < max {
                self.planes[best_out].row.selected = true;
                continue;
            }
            let weakest = (0..self.planes.len())
                .filter(|&i| self.planes[i].row.selected)
                .min_by(|&a, &b| area(&self.planes[a]).total_cmp(&area(&self.planes[b])));
            if let Some(w) = weakest {
                if area(&self.planes[best_out]) > BASIS_SWAP_AREA * area(&self.planes[w]) {
                    self.planes[w].row.selected = false;
                    self.planes[best_out].row.selected = true;
                }
            }
            break;
        }
        // No plane far enough from the border: fall back to every plane with a homography.
        if !self.planes.iter().any(|p| p.row.selected) {
            for p in &mut self.planes {
                p.row.selected = p.h.is_some();
            }
        }
    }

    /// Weights of section 3.1, multiplied per plane (see `weigh`'s note), normalised, low-passed.
    ///
    /// Each family (reprojection error, scale-free determinant, area rate) is a one-sided
    /// normal in [0, 1]. DESIGN.md sums the per-family normalised weights; that keeps up to 2/3
    /// of a share for a plane whose determinant weight is 0, so `H_res` would still contain
    /// the degenerate homography. The product makes a plane count only when all three
    /// constraints accept it, which is what the weights are for.
    ///
    /// A plane whose weights fall fades out with the low-pass, its share moving by at most
    /// [`MAX_SHARE_STEP`] a step (DESIGN.md: never a jump of its share; below [`MIN_WEIGHT`] its
    /// target share is 0). A plane whose fit is invalid (no homography, a non-finite error, a
    /// scale-free determinant below [`INVALID_DET`]: features lost down to a line and one more)
    /// leaves at once, and [`Pipeline::left_at_once`] says so for the step's events: even a
    /// fading share of a degenerate fit steers `H_res`.
    fn weigh(&mut self, dt: f64) {
        let p = self.params;
        let mut total = 0.0;
        for s in &mut self.planes {
            let r = &mut s.row;
            if s.h.is_none() {
                (r.w_reproj, r.w_det, r.w_area) = (0.0, 0.0, 0.0);
                continue;
            }
            r.w_reproj = one_sided(r.reproj_err, p.reproj_thres_px, p.reproj_sigma_px, true);
            // |D|: a two-sided plane seen from its other side has det < 0 and is valid data;
            // the degeneracy is |D| -> 0 (camera centre at the plane, or the plane edge-on).
            r.w_det = one_sided(r.det.abs(), p.det_thres, p.det_sigma, false);
            r.w_area = one_sided(r.area_rate, p.area_rate_thres, p.area_rate_sigma, false);
            if r.selected {
                total += r.product();
            }
        }
        let alpha = if p.smoothing_s > 0.0 {
            (dt / p.smoothing_s).min(1.0)
        } else {
            1.0
        };
        let first = self.planes.iter().all(|s| s.row.lambda == 0.0);
        let mut sum = 0.0;
        for s in &mut self.planes {
            let invalid =
                s.h.is_none() || !s.row.reproj_err.is_finite() || s.row.det.abs() < INVALID_DET;
            s.left = invalid && s.row.lambda > 0.0;
            let r = &mut s.row;
            // A share too small to matter (with many bases) is cut to 0; the low-pass then
            // takes lambda there smoothly.
            let share = if r.selected && total > 0.0 {
                r.product() / total
            } else {
                0.0
            };
            let target = if share < MIN_SHARE || r.product() < MIN_WEIGHT {
                0.0
            } else {
                share
            };
            r.lambda = if invalid {
                0.0
            } else if first {
                target
            } else {
                r.lambda + (alpha * (target - r.lambda)).clamp(-MAX_SHARE_STEP, MAX_SHARE_STEP)
            };
            // A fading share is cut once below MIN_SHARE (a change of at most 0.01).
            if r.lambda < 1e-9 || (target == 0.0 && r.lambda < MIN_SHARE) {
                r.lambda = 0.0;
            }
            sum += r.lambda;
        }
        if sum > 0.0 {
            self.planes.iter_mut().for_each(|s| s.row.lambda /= sum);
        }
    }

    /// The visible solutions of the decomposition of plane `k`'s own homography.
    fn own_solutions(&self, k: usize) -> Option<Solutions> {
        let p = &self.planes[k];
        let (cur, goal) = (&self.cur[p.range.clone()], &self.goal[p.range.clone()]);
        p.h.map(|h| decompose(&h).visible(cur, goal))
    }

    /// The motion the planes agree on: over every pair of planes with a homography, the
    /// compatible pair of visible solutions whose margin over the next-best pair is largest.
    /// It is used when the margin is clear (> 2 x its own mismatch + 1e-3), and at the first
    /// step whatever the margin (there is no previous rotation to fall back on); returned
    /// with whether the margin is clear.
    fn reference_motion(&mut self) -> Option<(Motion, bool)> {
        for k in 0..self.planes.len() {
            self.solutions[k] = self.own_solutions(k);
        }
        let mut best: Option<(Motion, f64, f64)> = None;
        for a in 0..self.solutions.len() {
            for b in a + 1..self.solutions.len() {
                let (Some(sa), Some(sb)) = (&self.solutions[a], &self.solutions[b]) else {
                    continue;
                };
                if let Some(pair) = compatible_pair(sa, sb) {
                    if best.is_none_or(|(_, d, m)| {
                        pair.2 - CLEAR_MARGIN * pair.1 > m - CLEAR_MARGIN * d
                    }) {
                        best = Some(pair);
                    }
                }
            }
        }
        let (motion, distance, margin) = best?;
        let clear = margin > CLEAR_MARGIN * distance + CLEAR_MARGIN_FLOOR;
        (clear || self.tracks.chosen.is_none()).then_some((motion, clear))
    }
}

/// Among a plane's visible solutions, the one closest to `chosen` when the choice is clear
/// (the only one, or the next is farther than twice its distance + 1e-3), through
/// [`compatible_pair`] with `chosen` alone.
fn clearly_closest(solutions: &Solutions, chosen: &Motion) -> Option<Motion> {
    let (m, distance, margin) = compatible_pair(solutions, &Solutions::one(*chosen))?;
    (margin > distance + CLEAR_MARGIN_FLOOR).then_some(m)
}
