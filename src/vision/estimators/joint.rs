//! The joint estimator (`[vision] estimator = "joint"`, the default): the motion shared by every
//! plane, seeded by the rank-4 subspace of their homographies (`subspace.rs`) or, where that
//! fails, by the fused homography's decomposition, then refined to the maximum-likelihood
//! `(R, t^, m_i)` over the weighted planes (docs/estimation.md).

use crate::vision::choice::{Decider, Source};
use crate::vision::decomposition::{decompose, Motion, Rule};
use crate::vision::estimator::{Estimate, Estimator, EstimatorKind, VisionError};
use crate::vision::goal_normal::GoalNormalMode;
use crate::vision::planes::PlaneSet;
use crate::vision::subspace::{
    basin_bound, refine_keep_best, PlaneModel, MAX_JOINT_PLANES, MAX_SEEDS, REFINED_SEEDS,
};
use crate::vision::MIN_WEIGHT;
use nalgebra::{Matrix3, Vector3};

/// The joint estimator.
#[derive(Debug, Clone)]
pub struct JointEstimator {
    decider: Decider,
    joint: JointRefinement,
}

impl JointEstimator {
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
            joint: JointRefinement::new(planes),
        }
    }
}

impl Estimator for JointEstimator {
    fn kind(&self) -> EstimatorKind {
        EstimatorKind::Joint
    }

    fn estimate(&mut self, planes: &PlaneSet, out: &mut Estimate) -> Result<(), VisionError> {
        out.plane_in_use = None;
        out.switched_from = None;
        self.decider
            .estimate(Some(&mut self.joint), planes, Source::Fused, out)
    }

    fn applied(&mut self, angular: &Vector3<f64>, dt: f64) {
        self.decider.applied(angular, dt);
    }

    fn goal_normal(&self, i: usize) -> Option<Vector3<f64>> {
        self.decider.goal_normal(i)
    }
}

/// The joint refinement's state across steps and its buffers.
#[derive(Debug, Clone)]
pub(crate) struct JointRefinement {
    /// Planes of the refinement: (plane, weight).
    planes: Vec<(usize, f64)>,
    /// Their refined `m_i` (reused buffer).
    m: Vec<Vector3<f64>>,
    /// The translation direction of the last refinement (its next starting point).
    previous_t_hat: Option<Vector3<f64>>,
}

impl JointRefinement {
    fn new(planes: usize) -> Self {
        Self {
            planes: Vec::with_capacity(planes),
            m: Vec::with_capacity(planes),
            previous_t_hat: None,
        }
    }

    /// Forgets the last translation direction (after an estimate that was not finite).
    pub(crate) fn forget(&mut self) {
        self.previous_t_hat = None;
    }

    /// The joint refinement of `(R, t^, m_i)` over the weighted planes (heaviest
    /// [`MAX_JOINT_PLANES`]) from `init` (chosen by `rule`; `decomposed`: every plane's own
    /// solutions are in `out`), warm-started from `chosen` (the last step's rotation carried
    /// by the applied twist) and the last translation direction, and the fused homography
    /// rebuilt from it, `H_res = R + t^ (sum lambda_i m_i)^T`, decomposed uniquely; into `out`.
    pub(crate) fn refine(
        &mut self,
        planes: &PlaneSet,
        chosen: Option<Matrix3<f64>>,
        init: &Motion,
        rule: Rule,
        decomposed: bool,
        out: &mut Estimate,
    ) {
        let t_hat = init.t_over_d.normalize();
        self.planes.clear();
        // Every plane with a homography adds its evidence on the shared motion, weighted by
        // its three constraints (bases or not); the bases' lambdas make the virtual plane.
        for i in 0..planes.len() {
            let w = planes.row(i).product();
            if let (Some(_), true) = (planes.homography(i), w >= MIN_WEIGHT) {
                self.planes.push((i, w));
            }
        }
        self.planes.sort_by(|a, b| b.1.total_cmp(&a.1));
        self.planes.truncate(MAX_JOINT_PLANES);
        let models = &mut out.joint_models;
        models.clear();
        for (i, w) in &self.planes {
            let h = planes.homography(*i).expect("has H");
            let (cur, goal) = planes.correspondences(*i);
            models.push(PlaneModel::new(h, cur, goal, *w));
        }
        // Seeds, in a cascade that stops once the cost is that of a correct fit (at most
        // `basin_bound`, a chi-square bound above the planes' own fits):
        // 1. warm: the previous estimate carried by the applied rotation (40 ms earlier the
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
        let several = models.len() >= 2;
        let k = models.len();
        let bound = basin_bound(models);
        let fits =
            |best: &Option<(Matrix3<f64>, Vector3<f64>, f64)>| best.is_some_and(|b| b.2 <= bound);
        self.m.clear();
        self.m.resize(k, Vector3::zeros());
        let mut best = None;
        let mut seeds = [(Matrix3::identity(), Vector3::z()); MAX_SEEDS];
        if let (Some(r), Some(t), true) = (chosen, self.previous_t_hat, several) {
            seeds[0] = (r, t);
            refine_keep_best(&seeds[..1], models, 0..1, &mut best, &mut self.m);
        }
        let mut n = 0;
        if !fits(&best) {
            let mut seed = |r: Matrix3<f64>, t: Vector3<f64>| {
                if n < MAX_SEEDS && t.norm() > 1e-12 {
                    seeds[n] = (r, t.normalize());
                    n += 1;
                }
            };
            seed(init.r, t_hat);
            if decomposed && several {
                for (i, _) in &self.planes {
                    for s in out.planes[*i].solutions.iter().flat_map(|s| s.iter()) {
                        seed(s.r, s.t_over_d);
                    }
                }
            }
            refine_keep_best(
                &seeds[..n],
                models,
                0..REFINED_SEEDS,
                &mut best,
                &mut self.m,
            );
        }
        if several && decomposed && !fits(&best) {
            refine_keep_best(
                &seeds[..n],
                models,
                REFINED_SEEDS..MAX_SEEDS,
                &mut best,
                &mut self.m,
            );
        }
        if several && !decomposed && !fits(&best) {
            let mut n = 0;
            for (i, _) in &self.planes {
                let (cur, goal) = planes.correspondences(*i);
                let Some(h) = planes.homography(*i) else {
                    continue;
                };
                for s in decompose(h).visible(cur, goal).iter() {
                    if n < MAX_SEEDS && s.t_over_d.norm() > 1e-12 {
                        seeds[n] = (s.r, s.t_over_d.normalize());
                        n += 1;
                    }
                }
            }
            refine_keep_best(&seeds[..n], models, 0..MAX_SEEDS, &mut best, &mut self.m);
        }
        let (r, mut t_hat, _) = best.expect("the initial motion is a seed");
        // `(t^, m_i)` and `(-t^, -m_i)` give the same homographies: the sign is the one that
        // puts the points in front of their planes, `m_i^T p > 0` (`n_i^T p = d_i > 0`,
        // docs/conventions.md), summed over the planes' points in the current view.
        let front: f64 = self
            .planes
            .iter()
            .zip(&self.m)
            .map(|((i, _), m)| {
                let sum = planes
                    .correspondences(*i)
                    .0
                    .iter()
                    .fold(Vector3::zeros(), |a, p| a + p.to_homogeneous());
                m.dot(&sum)
            })
            .sum();
        if front < 0.0 {
            t_hat = -t_hat;
            self.m.iter_mut().for_each(|m| *m = -*m);
        }
        self.previous_t_hat = Some(t_hat);
        let mut m_res = Vector3::zeros();
        let mut total = 0.0;
        for ((i, _), m) in self.planes.iter().zip(&self.m) {
            out.planes[*i].joint_m = Some(*m);
            let lambda = planes.row(*i).lambda;
            m_res += m * lambda;
            total += lambda;
        }
        if total > 0.0 {
            m_res /= total;
        }
        let h = r + t_hat * m_res.transpose();
        let len = m_res.norm();
        out.motion = if len > 0.0 {
            Motion {
                r,
                t_over_d: t_hat * len,
                n: m_res / len,
            }
        } else {
            Motion {
                r,
                t_over_d: Vector3::zeros(),
                n: Vector3::zeros(),
            }
        };
        out.h = h;
        out.rule = rule;
        out.det = h.determinant();
    }
}
