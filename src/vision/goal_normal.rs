//! A static plane's normal in the GOAL frame, `n*_i = R n_i`: a constant of the run, and the
//! cue a practitioner uses to pick between the two visible decompositions of a plane's
//! homography (ViSP's `vpHomography` choice with a prior normal).
//!
//! `R = c*Rc` and `n_i` (current frame, pointing away from the camera, `n^T p = d > 0`) change
//! at every step; `R n_i` does not, up to its sign (a two-sided plane seen from its other side
//! has the opposite current normal). The wrong decomposition's `R' n'` follows the noise and
//! the translation instead, so once `n*_i` is known the candidate whose `R n` is closest to it
//! (as an axis) is the right one at every later step.
//!
//! `n*_i` is given (`[vision] goal_normal = "truth"`: the scene's planes in the goal view, as
//! measured at a teaching step) or learned (default): a weighted mean over the steps whose
//! choice the geometry itself decided (the joint estimate of two planes or more, the only
//! visible solution, a clear pair of planes, a clear epipolar residual), each sample
//! weighted by `|t/d_i|^2` (a plane's normal is determined by its homography's departure from a
//! rotation, `t n^T / d`).

use super::{Motion, Solutions};
use nalgebra::Vector3;

/// Where the goal normals come from (`[vision] goal_normal`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GoalNormalMode {
    /// Learned from the steps whose choice the geometry decided (default).
    #[default]
    Learned,
    /// The scene's true planes in the goal view (a teaching step that measured them).
    Truth,
    /// Not used: the decomposition rules alone (for ablation).
    Off,
}

/// Learned evidence (sum of the weights `|t/d|^2`) below which the prior is not used: one
/// sample at `|t/d|` = 0.03.
pub const MIN_EVIDENCE: f64 = 1e-3;

/// Angle (degrees) by which the candidate that continues the previous choice must agree better
/// with `n*` than the other to be picked; a switch to the other needs [`SWITCH_MARGIN_DEG`]
/// (hysteresis: near the goal both normals are noisy and close).
pub const KEEP_MARGIN_DEG: f64 = 1.0;
/// Angle (degrees) by which the other candidate must agree better with `n*` to switch to it.
pub const SWITCH_MARGIN_DEG: f64 = 5.0;

/// One plane's goal normal: given, or accumulated from confident steps.
#[derive(Debug, Clone, Copy, Default)]
pub struct GoalNormal {
    /// Weighted sum of the oriented samples (or the given normal).
    sum: Vector3<f64>,
    /// Sum of the weights.
    evidence: f64,
    /// Given by the user: never updated.
    given: bool,
}

impl GoalNormal {
    /// A normal known beforehand (unit or not; zero: unknown).
    pub fn given(n: Vector3<f64>) -> Self {
        let len = n.norm();
        if len > 0.0 && len.is_finite() {
            Self {
                sum: n / len,
                evidence: f64::INFINITY,
                given: true,
            }
        } else {
            Self::default()
        }
    }

    /// The unit goal normal, once known.
    pub fn normal(&self) -> Option<Vector3<f64>> {
        (self.evidence >= MIN_EVIDENCE && self.sum.norm() > 0.0).then(|| self.sum.normalize())
    }

    /// Adds one confident step's sample `R n_i` with the weight `|t/d_i|^2` (ignored when the
    /// normal was given). Samples are oriented along the sum so far: the normal is an axis.
    pub fn learn(&mut self, motion: &Motion) {
        if self.given {
            return;
        }
        let sample = motion.r * motion.n;
        let weight = motion.t_over_d.norm_squared();
        if !(weight > 0.0 && weight.is_finite() && sample.norm() > 0.5) {
            return;
        }
        let sign = if self.sum.dot(&sample) < 0.0 {
            -1.0
        } else {
            1.0
        };
        self.sum += sample * (sign * weight);
        self.evidence += weight;
    }

    /// The candidate whose goal normal `R n` agrees with this one, when it does clearly:
    /// by [`KEEP_MARGIN_DEG`] if it continues `previous` (the rotation chosen at the last step,
    /// carried by the commanded rotation), by [`SWITCH_MARGIN_DEG`] otherwise. `None` with fewer
    /// than two candidates, an unknown normal, or no clear agreement.
    pub fn pick(
        &self,
        candidates: &Solutions,
        previous: Option<&nalgebra::Matrix3<f64>>,
    ) -> Option<Motion> {
        let n_star = self.normal()?;
        let mut it = candidates.iter();
        let c = [*it.next()?, *it.next()?];
        let angle = |m: &Motion| {
            let n = m.r * m.n;
            let len = n.norm();
            if len > 0.0 {
                (n.dot(&n_star).abs() / len).min(1.0).acos().to_degrees()
            } else {
                90.0
            }
        };
        let (a, b) = (angle(&c[0]), angle(&c[1]));
        let (best, gap) = if a <= b { (0, b - a) } else { (1, a - b) };
        let continues = previous.is_some_and(|r| {
            let d = [(c[0].r - r).norm(), (c[1].r - r).norm()];
            d[best] <= d[1 - best]
        });
        let margin = if continues {
            KEEP_MARGIN_DEG
        } else {
            SWITCH_MARGIN_DEG
        };
        (gap > margin).then_some(c[best])
    }
}
