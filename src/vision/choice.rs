//! What every estimator shares: the homography it decomposes (the fused one, or one plane's),
//! the choice among its decompositions (the rules of `decomposition.rs`, the planes' pairs, the
//! goal normals, the rotation hypotheses carried from step to step), and the planes' own
//! motions consistent with the choice. The joint estimator adds its refinement on top.

use super::decomposition::Solutions;
use super::decomposition::{choose, compatible_pair, decompose, motion_distance, Motion, Rule};
use super::estimator::{Estimate, VisionError};
use super::estimators::joint::JointRefinement;
use super::goal_normal::{GoalNormal, GoalNormalMode};
use super::planes::PlaneSet;
use super::subspace::joint_motion;
use super::{Homography, MIN_WEIGHT};
use crate::geometry::Normalized;
use nalgebra::{Matrix3, Vector3};

/// The fused homography's visibility test (which decomposition has the points in front) uses
/// the points of the planes whose share of `H_res` is above this: a fading plane's points do
/// not vote.
const VISIBILITY_SHARE: f64 = 0.05;

/// A choice between decompositions is clear when the best is more than this many times its
/// own mismatch (plus [`CLEAR_MARGIN_FLOOR`]) ahead of the next: the planes' pairs in
/// [`Decider::reference_motion`].
const CLEAR_MARGIN: f64 = 2.0;

/// The absolute part of a clear margin (rotation angle in radians plus translation chord),
/// in [`Decider::reference_motion`] and `clearly_closest`.
const CLEAR_MARGIN_FLOOR: f64 = 1e-3;

/// Most planes whose solutions are compared pair by pair for the reference motion (496 pairs):
/// a scene of more keeps those fitted on the most points, and a step stays near-linear in
/// the planes.
const MOST_PAIRED: usize = 32;

/// Which homography an estimate decomposes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Source {
    /// `H_res = sum lambda_i H_i`.
    Fused,
    /// One plane's own homography.
    Plane(usize),
}

/// Rotations carried from step to step to resolve what one step's geometry cannot (a single
/// plane: two visible solutions, no second homography, no off-plane points).
///
/// The true `R = c*Rc` evolves as `R <- R exp([w]x dt)` under the applied angular velocity;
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

/// The choice among decompositions and its state across steps, with buffers reused.
#[derive(Debug, Clone)]
pub(super) struct Decider {
    goal_normal: GoalNormalMode,
    tracks: Tracks,
    /// Per plane, its normal in the goal frame (given or learned).
    goal_normals: Vec<GoalNormal>,
    vis_cur: Vec<Normalized>,
    vis_goal: Vec<Normalized>,
    /// `(H_i, lambda_i)` of the planes with a homography.
    weighted: Vec<(Homography, f64)>,
}

impl Decider {
    /// A decider for `planes` planes of `features` features in all, whose goal normals are
    /// `goal_normal`'s: with [`GoalNormalMode::Truth`], `given` holds them (goal frame, plane
    /// order).
    pub(super) fn new(
        planes: usize,
        features: usize,
        goal_normal: GoalNormalMode,
        given: &[Vector3<f64>],
    ) -> Self {
        let mut goal_normals = vec![GoalNormal::default(); planes];
        if goal_normal == GoalNormalMode::Truth {
            for (g, n) in goal_normals.iter_mut().zip(given) {
                *g = GoalNormal::given(*n);
            }
        }
        Self {
            goal_normal,
            tracks: Tracks::default(),
            goal_normals,
            vis_cur: Vec::with_capacity(features),
            vis_goal: Vec::with_capacity(features),
            weighted: Vec::with_capacity(planes),
        }
    }

    /// Plane `i`'s goal normal, once given or learned.
    pub(super) fn goal_normal(&self, i: usize) -> Option<Vector3<f64>> {
        self.goal_normals[i].normal()
    }

    /// Carries the rotations by the angular velocity `w` applied for `dt`.
    pub(super) fn applied(&mut self, w: &Vector3<f64>, dt: f64) {
        let step = *nalgebra::Rotation3::new(w * dt).matrix();
        if let Some(r) = &mut self.tracks.chosen {
            *r *= step;
        }
        for (r, _) in self.tracks.hypotheses.iter_mut().flatten() {
            *r *= step;
        }
    }

    /// The motion of the step's `planes` from the homography of `source`, refined jointly
    /// over the weighted planes when `joint` is given (with the fused homography), into `out`.
    pub(super) fn estimate(
        &mut self,
        mut joint: Option<&mut JointRefinement>,
        planes: &PlaneSet,
        source: Source,
        out: &mut Estimate,
    ) -> Result<(), VisionError> {
        let h = match source {
            Source::Fused => {
                let mut h = Matrix3::zeros();
                for (i, row) in planes.rows().enumerate() {
                    if let (Some(hi), true) = (planes.homography(i), row.lambda > 0.0) {
                        h += **hi * row.lambda;
                    }
                }
                h
            }
            Source::Plane(i) => planes.homography(i).map_or_else(Matrix3::zeros, |h| **h),
        };
        // Fused: at least one plane the weights accept (a fading share of rejected planes
        // alone is no estimate).
        let accepted = match source {
            Source::Fused => (0..planes.len()).any(|i| {
                let row = planes.row(i);
                planes.homography(i).is_some() && row.lambda > 0.0 && row.product() >= MIN_WEIGHT
            }),
            Source::Plane(_) => true,
        };
        if h == Matrix3::zeros() || !accepted {
            let fitted = match source {
                Source::Fused => (0..planes.len()).any(|i| planes.homography(i).is_some()),
                Source::Plane(_) => false,
            };
            return Err(if fitted {
                VisionError::Rejected
            } else {
                VisionError::NoPlane
            });
        }
        for (i, p) in out.planes.iter_mut().enumerate() {
            p.h = planes.homography(i).copied();
            p.joint_m = None;
        }
        out.joint_models.clear();
        // Visibility with the points of the planes that make `h`.
        self.vis_cur.clear();
        self.vis_goal.clear();
        for i in 0..planes.len() {
            let used = match source {
                Source::Fused => planes.row(i).lambda > VISIBILITY_SHARE,
                Source::Plane(k) => i == k,
            };
            if used {
                let (cur, goal) = planes.correspondences(i);
                self.vis_cur.extend_from_slice(cur);
                self.vis_goal.extend_from_slice(goal);
            }
        }
        self.weighted.clear();
        self.weighted.extend(
            (0..planes.len())
                .filter_map(|i| planes.homography(i).map(|h| (*h, planes.row(i).lambda))),
        );
        let joint_on = joint.is_some() && source == Source::Fused;
        let subspace = if joint_on {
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
                let reference = self.reference_motion(planes, out);
                decomposed = true;
                let epipolar = Some(planes.all_correspondences());
                let prior = if candidates.len() > 1 {
                    self.prior_choice(planes, out, source, &candidates)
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
        let refined = joint_on && init.t_over_d.norm() > 1e-12;
        match joint.as_deref_mut() {
            Some(j) if refined => {
                j.refine(planes, self.tracks.chosen, &init, rule, decomposed, out);
            }
            _ => {
                out.h = h;
                out.motion = init;
                out.rule = rule;
                out.det = h.determinant();
            }
        }
        // The planes whose own decomposition answers for their motion, which must be this
        // step's (only the fallback above makes every plane's): without a joint estimate,
        // every plane; with one, the planes beyond its heaviest. The joint estimate answers for
        // its own planes, and the planes it left out because their weights reject their
        // homography have no motion of their own.
        for k in 0..planes.len() {
            let own = !refined
                || (out.planes[k].joint_m.is_none() && planes.row(k).product() >= MIN_WEIGHT);
            if !own {
                out.planes[k].solutions = None;
            } else if !decomposed {
                out.planes[k].solutions = own_solutions(planes, k);
            }
        }
        self.tracks.chosen = Some(out.motion.r);
        let m = &out.motion;
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !(finite(out.h.as_slice())
            && finite(m.r.as_slice())
            && finite(m.t_over_d.as_slice())
            && finite(m.n.as_slice())
            && out.det.is_finite())
        {
            self.tracks = Tracks::default();
            if let Some(j) = joint {
                j.forget();
            }
            return Err(VisionError::NonFinite);
        }
        if confident && self.goal_normal == GoalNormalMode::Learned {
            let chosen = out.motion;
            self.learn_goal_normals(planes, out, &chosen, refined);
        }
        Ok(())
    }

    /// The motion the planes agree on: over every pair of planes with a homography (among the
    /// [`MOST_PAIRED`] fitted on the most points, when more have one), the compatible pair of
    /// visible solutions whose margin over the next-best pair is largest.
    /// It is used when the margin is clear (> 2 x its own mismatch + 1e-3), and at the first
    /// step whatever the margin (there is no previous rotation to fall back on); returned
    /// with whether the margin is clear. Every plane's own solutions are left in `out`.
    fn reference_motion(
        &mut self,
        planes: &PlaneSet,
        out: &mut Estimate,
    ) -> Option<(Motion, bool)> {
        for k in 0..planes.len() {
            out.planes[k].solutions = own_solutions(planes, k);
        }
        // The planes with solutions, at most MOST_PAIRED of most points (ties: the first), in
        // plane order, on the stack.
        let (mut paired, mut count) = ([0usize; MOST_PAIRED], 0);
        for k in (0..out.planes.len()).filter(|&k| out.planes[k].solutions.is_some()) {
            if count < MOST_PAIRED {
                paired[count] = k;
                count += 1;
                continue;
            }
            let points = |i: usize| planes.row(paired[i]).points;
            let weakest = (0..count)
                .rev()
                .min_by_key(|&i| points(i))
                .expect("MOST_PAIRED planes are held");
            if planes.row(k).points > points(weakest) {
                paired.copy_within(weakest + 1..count, weakest);
                paired[count - 1] = k;
            }
        }
        let paired = &paired[..count];
        let mut best: Option<(Motion, f64, f64)> = None;
        for (i, &a) in paired.iter().enumerate() {
            for &b in &paired[i + 1..] {
                let (Some(sa), Some(sb)) = (&out.planes[a].solutions, &out.planes[b].solutions)
                else {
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

    /// The decomposition the planes' goal normals pick among `candidates` (two visible
    /// solutions of the homography in use), `None` when they do not clearly: one plane's
    /// homography, by its own goal normal; the fused homography (whose virtual plane moves
    /// with the weights), by the motion the heaviest plane with a clear pick gives.
    fn prior_choice(
        &self,
        planes: &PlaneSet,
        out: &Estimate,
        source: Source,
        candidates: &Solutions,
    ) -> Option<(Motion, Rule)> {
        if self.goal_normal == GoalNormalMode::Off {
            return None;
        }
        let previous = self.tracks.chosen;
        let pick = |k: usize, sols: &Solutions| self.goal_normals[k].pick(sols, previous.as_ref());
        let motion = match source {
            Source::Plane(k) => pick(k, candidates)?,
            Source::Fused => {
                let heaviest = (0..planes.len())
                    .filter(|&k| planes.row(k).product() >= MIN_WEIGHT)
                    .filter_map(|k| {
                        let m = pick(k, out.planes[k].solutions.as_ref()?)?;
                        Some((planes.row(k).product(), m))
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
    fn learn_goal_normals(
        &mut self,
        planes: &PlaneSet,
        out: &Estimate,
        chosen: &Motion,
        joint: bool,
    ) {
        let several = joint && out.joint_models.len() >= 2;
        for k in 0..planes.len() {
            if planes.homography(k).is_none() || planes.row(k).product() < MIN_WEIGHT {
                continue;
            }
            let from_joint = several && out.planes[k].joint_m.is_some();
            let own = out.planes[k]
                .solutions
                .and_then(|s| clearly_closest(&s, chosen));
            let motion = if from_joint {
                out.plane_motion_for(k, chosen).map(|(_, m)| m)
            } else {
                own
            };
            if let Some(m) = motion {
                self.goal_normals[k].learn(&m);
            }
        }
    }
}

/// The visible solutions of the decomposition of plane `k`'s own homography.
pub(super) fn own_solutions(planes: &PlaneSet, k: usize) -> Option<Solutions> {
    let (cur, goal) = planes.correspondences(k);
    planes
        .homography(k)
        .map(|h| decompose(h).visible(cur, goal))
}

/// Among a plane's visible solutions, the one closest to `chosen` when the choice is clear
/// (the only one, or the next is farther than twice its distance + 1e-3), through
/// [`compatible_pair`] with `chosen` alone.
fn clearly_closest(solutions: &Solutions, chosen: &Motion) -> Option<Motion> {
    let (m, distance, margin) = compatible_pair(solutions, &Solutions::one(*chosen))?;
    (margin > distance + CLEAR_MARGIN_FLOOR).then_some(m)
}
