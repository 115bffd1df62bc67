//! The translation scale of an estimate ([`Scale`]): the paper's per-step scale (eq. 7), or the
//! fused estimators' scale as a constant of the run (`[control] scale = "fixed"`;
//! docs/conventions.md, "The translation scale"), and the reconstruction of section 5 (in
//! either scale).
//!
//! The paper takes `|t| = |t/d| d*/det(H_res)` from the fused virtual plane at every step. That
//! plane's goal distance changes whenever the weights change, and collapses when a plane seen
//! from its other side (`det H_i < 0`) is fused: `det(H_res)` heads to 0 while every plane looks
//! healthy, and the commanded speed grows by the same factor. With the fixed scale, the scale is
//! set once ([`Scale::distance`]: the median goal depth of the measured features is the
//! user's `desired_depth`); from then on every plane carries its goal plane in that scale, and
//! `|t|` comes from the planes' own motions ([`GoalPlanes::scale`]).
//!
//! A plane `n*^T X* = d*` of the goal frame is kept as `pi* = n* / d*`: the same vector for
//! either orientation of its normal, so a two-sided plane whose current normal flips when the
//! camera crosses its extension keeps one value. With the shared motion `(R, t = s t^)` and the
//! plane's `m = s n / d` (current frame;
//! [`Estimate::plane_motion`]),
//! `q = R m = s pi* / (1 - s pi*^T t^)`, hence
//! - the scale from a known plane, from the norms: `s = |q| / (sigma |pi*| + |q| pi*^T t^)`,
//!   `sigma` the sign of `1 - s pi*^T t^` (that of `det H = 1 + q^T t^ = d*/d`);
//! - the plane from a known scale: `pi* = q / (s (1 + q^T t^))`.
//!
//! Each plane's `pi*` is the weighted mean of its samples, weighted by `s^2` (a sample's `pi*`
//! scales as `1/s`: those of a small translation carry little) times its weight product and
//! points, over the steps whose `s` is at least half the largest of the run.

use super::estimator::{Estimate, VisionError};
use super::planes::PlaneSet;
use super::MIN_WEIGHT;
use nalgebra::Vector3;

/// The translation scale of a run's estimates, and every plane's goal plane in it.
#[derive(Debug, Clone)]
pub struct Scale {
    /// Every plane's goal plane in the run's scale (section 5).
    goal_planes: GoalPlanes,
    /// `[control] scale = "fixed"`, for the fused estimators.
    fixed: bool,
    /// `d*`, metres: `[control] desired_depth`.
    desired_depth: f64,
    /// This step's plane samples (reused).
    samples: Vec<PlaneSample>,
    /// The features' goal depths at the unit scale, when the scale is fixed (reused).
    depths: Vec<f64>,
}

impl Scale {
    /// The scale of a scene of `planes` planes and `features` features, `desired_depth` the
    /// goal distance `d*` (metres) of the homography's plane, fixed at the first step for the
    /// fused estimators when `fixed`.
    pub fn new(planes: usize, features: usize, desired_depth: f64, fixed: bool) -> Self {
        Self {
            goal_planes: GoalPlanes::new(planes),
            fixed,
            desired_depth,
            samples: Vec::with_capacity(planes),
            depths: Vec::with_capacity(features),
        }
    }

    /// The same scale fixed at the first step whatever `[control] scale` says (IBVS's goal
    /// depths need one scale for every plane).
    pub fn fixed(mut self) -> Self {
        self.fixed = true;
        self
    }

    /// Every plane's goal plane in the run's scale (section 5).
    pub fn goal_planes(&self) -> &GoalPlanes {
        &self.goal_planes
    }

    /// The current distance `d_hat` of the estimate's plane in the run's scale, metres, so that
    /// `t = (t/d) d_hat`, and this step's samples of every plane's goal plane. Fixed (`[control]
    /// scale = "fixed"`, a fused estimate): the fused homography's scale, fixed at the first
    /// step with a translation estimated from two planes or more so that the median goal depth
    /// of the features measured then is `desired_depth` ("a coarse distance to the scene in the
    /// goal view"), then carried by the planes ([`GoalPlanes`]), which also decide the sign of
    /// the translation (`est` is flipped when they say so); otherwise (and before that step)
    /// the paper's eq. 7 on the homography in use, `d*_hat / |det H|`.
    pub fn distance(&mut self, planes: &PlaneSet, est: &mut Estimate) -> Result<f64, VisionError> {
        let fixed = self.fixed && est.plane_in_use().is_none();
        let motion = est.motion;
        let base = motion.t_over_d.norm();
        let mut t_hat = motion.t_over_d / base;
        self.samples.clear();
        if base > 1e-12 {
            for i in 0..self.goal_planes.planes() {
                let row = planes.row(i);
                let Some((_, m)) = est.plane_motion(i) else {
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
            est.flip_translation();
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
                for i in 0..planes.len() {
                    let Some(pi) = self
                        .samples
                        .iter()
                        .find(|s| s.plane == i)
                        .and_then(|s| s.plane_at_unit_scale(&t_hat))
                    else {
                        continue;
                    };
                    for p in planes.correspondences(i).1 {
                        let depth = 1.0 / pi.dot(&Vector3::new(p.x, p.y, 1.0));
                        if depth.is_finite() && depth > 0.0 {
                            self.depths.push(depth);
                        }
                    }
                }
                if self.depths.is_empty() {
                    return Err(VisionError::NoGoalDepth);
                }
                self.depths.sort_by(f64::total_cmp);
                self.desired_depth / self.depths[self.depths.len() / 2] / base
            }
            // det(H) = d*/d: negative when the camera and the goal are on opposite sides of
            // the plane (a two-sided plane); the decomposition's visible solution already has
            // d > 0, so the distance is d*_hat / |det H|. Zero is the degeneracy.
            None => {
                if est.det.is_nan() || est.det.abs() <= 1e-6 {
                    return Err(VisionError::AtPlane { det: est.det });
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
}

/// One plane's evidence at one step: `q = R m` (goal frame) and its weight (weight product x
/// points).
#[derive(Debug, Clone, Copy)]
pub struct PlaneSample {
    /// The plane's index.
    pub plane: usize,
    /// `q = R m`: the plane's `n*/d*` in the goal frame, in the run's scale.
    pub q: Vector3<f64>,
    /// Its weight: weight product x points.
    pub weight: f64,
}

impl PlaneSample {
    /// The plane's `pi*` at the scale `s = 1`: `q / (1 + q^T t^)`; `None` without a baseline
    /// or at `det H = 0`.
    pub fn plane_at_unit_scale(&self, t_hat: &Vector3<f64>) -> Option<Vector3<f64>> {
        let det = 1.0 + self.q.dot(t_hat);
        let pi = self.q / det;
        (self.q.norm() >= MIN_BASELINE && det.abs() >= 1e-6 && pi.iter().all(|x| x.is_finite()))
            .then_some(pi)
    }
}

/// The planes of the goal frame in the run's fixed scale.
#[derive(Debug, Clone)]
pub struct GoalPlanes {
    /// Per plane: the weighted sum of `pi*` samples, the sum of their weights, the largest
    /// baseline `|q|` met.
    sums: Vec<(Vector3<f64>, f64, f64)>,
    /// The largest scale `s` of the samples so far.
    largest: f64,
}

/// A known plane takes samples only at a scale of at least this fraction of the largest seen:
/// a plane's normal needs a baseline, and as the camera nears the goal the estimated `m_i`
/// turn with the noise (tens of degrees at a few centimetres), which the `s^2` weights alone
/// let accumulate into a drift of `pi*`. A plane's first samples are taken at any scale.
const FREEZE_BELOW: f64 = 0.5;

/// The least `|t|` [`GoalPlanes::scale`] answers, metres: a translation at the noise level
/// may give a median at or below 0, and the laws divide by the depths that scale with it
/// (`v / Z` does not depend on the scale, so any positive floor gives the same twist).
pub const MIN_SCALE: f64 = 1e-12;

/// Most planes [`GoalPlanes::scale`] takes (the heaviest are the first the pipeline lists).
const MAX_SCALE_SAMPLES: usize = 64;

/// Below this baseline `|t|/d` a sample says nothing about a plane (and `t^` is noise).
const MIN_BASELINE: f64 = 1e-6;

impl GoalPlanes {
    /// An empty accumulator for `planes` planes.
    pub fn new(planes: usize) -> Self {
        Self {
            sums: vec![(Vector3::zeros(), 0.0, 0.0); planes],
            largest: 0.0,
        }
    }

    /// The number of planes.
    pub fn planes(&self) -> usize {
        self.sums.len()
    }

    /// Whether the scale is fixed: some plane's goal plane is known.
    pub fn is_fixed(&self) -> bool {
        self.sums.iter().any(|s| s.1 > 0.0)
    }

    /// `pi* = n*/d*` of plane `i` in the run's scale, once it has a sample.
    pub fn plane(&self, i: usize) -> Option<Vector3<f64>> {
        let (sum, w, _) = self.sums[i];
        (w > 0.0).then(|| sum / w)
    }

    /// `(n*, d*, baseline)` of plane `i` (goal frame, `d* > 0`, `n*` from the goal camera
    /// toward the plane), once known.
    pub fn goal_plane(&self, i: usize) -> Option<(Vector3<f64>, f64, f64)> {
        let pi = self.plane(i)?;
        let len = pi.norm();
        (len > 0.0 && len.is_finite()).then(|| (pi / len, 1.0 / len, self.sums[i].2))
    }

    /// `s = |t|` from the planes whose goal plane is known (`t_hat` the unit translation
    /// direction, goal frame), and whether `(t^, m_i)` must be flipped: `(t^, m_i)` and
    /// `(-t^, -m_i)` give the same homographies, and the known planes decide (the sign of
    /// `sum w_i sign(det H_i) alpha_i`; near the goal the estimate's own rule, the points in
    /// front of their planes, fails with the noise). Plane `i` gives, from `|q| = s |pi*| / |1 - s c|`
    /// (`c = pi*^T t^`, `sigma` the sign of `1 - s c`, that of `det H_i = 1 + q^T t^`),
    /// `s_i = |q| / (sigma |pi*| + |q| c)`: from the norm of `q`, not its projection on `pi*`,
    /// since near the goal the estimate's `m_i` turn with the noise (a projection would shrink
    /// the scale, and the law would stop translating short of the goal). `s` is the weighted
    /// median of the `s_i` (weights: weight product x points x `|pi*_i|^2`, the precision of
    /// `alpha_i`), then the weighted mean of those within half of it: as efficient as the mean
    /// where the planes agree, as robust as the median where one is wild. At least
    /// [`MIN_SCALE`]. `None` when no known plane has a usable sample.
    pub fn scale(&self, samples: &[PlaneSample], t_hat: &Vector3<f64>) -> Option<(f64, bool)> {
        let evidence: f64 = samples
            .iter()
            .filter_map(|s| {
                let pi = self.plane(s.plane)?;
                // `q = s pi* det H_i`: along `pi*` times the sign of `det H_i` (negative for a
                // plane seen from its other side) when the sign is right.
                Some(s.weight * (1.0 + s.q.dot(t_hat)).signum() * s.q.dot(&pi))
            })
            .sum();
        let flip = evidence < 0.0;
        let t_hat = if flip { -t_hat } else { *t_hat };
        let mut values = [(0.0, 0.0); MAX_SCALE_SAMPLES];
        let mut n = 0;
        for s in samples {
            let Some(pi) = self.plane(s.plane) else {
                continue;
            };
            let q = if flip { -s.q } else { s.q };
            let sigma = (1.0 + q.dot(&t_hat)).signum();
            let den = sigma * pi.norm() + q.norm() * pi.dot(&t_hat);
            let scale = q.norm() / den;
            let weight = s.weight * pi.norm_squared();
            // `den = |pi*| d*/d`: below a quarter of `|pi*|` the camera would be four times
            // farther from the plane than the goal is, outside any servoing range: an estimate
            // whose `(t^, m_i)` disagree with the known plane, not a scale.
            if scale.is_finite() && den > 0.25 * pi.norm() && weight > 0.0 && n < MAX_SCALE_SAMPLES
            {
                values[n] = (scale, weight);
                n += 1;
            }
        }
        if n == 0 {
            return None;
        }
        let values = &mut values[..n];
        values.sort_by(|a, b| a.0.total_cmp(&b.0));
        let half = 0.5 * values.iter().map(|v| v.1).sum::<f64>();
        let mut below = 0.0;
        let median = values
            .iter()
            .find(|v| {
                below += v.1;
                below >= half
            })
            .map_or(values[n - 1].0, |v| v.0);
        let band = 0.5 * median;
        let (mut sum, mut total) = (0.0, 0.0);
        for &(s, w) in values.iter().filter(|v| (v.0 - median).abs() <= band) {
            sum += s * w;
            total += w;
        }
        let s = if total > 0.0 { sum / total } else { median };
        Some((s.max(MIN_SCALE), flip))
    }

    /// Adds this step's samples at the scale `s` (none at the floor [`MIN_SCALE`]: a sample's
    /// `pi*` is inversely proportional to `s`, so a scale at the noise floor would outweigh
    /// every earlier sample).
    pub fn update(&mut self, samples: &[PlaneSample], t_hat: &Vector3<f64>, s: f64) {
        if !(s > MIN_SCALE && s.is_finite()) {
            return;
        }
        self.largest = self.largest.max(s);
        let frozen = s < FREEZE_BELOW * self.largest;
        for sample in samples {
            if frozen && self.sums[sample.plane].1 > 0.0 {
                continue;
            }
            let Some(pi) = sample.plane_at_unit_scale(t_hat) else {
                continue;
            };
            let pi = pi / s;
            let baseline = sample.q.norm();
            let w = s * s * sample.weight;
            let entry = &mut self.sums[sample.plane];
            entry.0 += pi * w;
            entry.1 += w;
            entry.2 = entry.2.max(baseline);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    /// Exact samples of random planes at random motions give back every plane's `pi*` and the
    /// scale, whichever orientation each plane's current normal has.
    #[test]
    fn exact_samples_give_back_the_planes_and_the_scale() {
        let r = *Rotation3::new(Vector3::new(0.1, -0.2, 0.3)).matrix();
        let planes = [
            (Vector3::new(0.1, 0.2, 1.0).normalize(), 1.2),
            (Vector3::new(-0.6, 0.1, 0.8).normalize(), 0.9),
            // Seen from its other side now: `d < 0` with this normal, flipped below.
            (Vector3::new(1.0, 0.0, 0.1).normalize(), 0.2),
        ];
        let sample = |t: &Vector3<f64>| -> Vec<PlaneSample> {
            planes
                .iter()
                .enumerate()
                .map(|(i, (n_star, d_star))| {
                    // Current frame: n = R^T n*, d = d* - n*^T t; oriented so that d > 0.
                    let (mut n, mut d) = (r.transpose() * n_star, d_star - n_star.dot(t));
                    if d < 0.0 {
                        (n, d) = (-n, -d);
                    }
                    let m = n * (t.norm() / d);
                    PlaneSample {
                        plane: i,
                        q: r * m,
                        weight: 1.0,
                    }
                })
                .collect()
        };
        let t = Vector3::new(0.3, -0.1, -0.2);
        let mut g = GoalPlanes::new(3);
        assert!(!g.is_fixed());
        g.update(&sample(&t), &t.normalize(), t.norm());
        for (i, (n_star, d_star)) in planes.iter().enumerate() {
            let (n, d, _) = g.goal_plane(i).unwrap();
            let (n_true, d_true) = if *d_star > 0.0 {
                (*n_star, *d_star)
            } else {
                (-n_star, -d_star)
            };
            assert!(
                (n - n_true).norm() < 1e-12 && (d - d_true).abs() < 1e-12,
                "{i}"
            );
        }
        // Another motion: the scale comes back from the known planes.
        let t2 = Vector3::new(-0.05, 0.12, 0.07);
        let (s, flip) = g.scale(&sample(&t2), &t2.normalize()).unwrap();
        assert!(
            (s - t2.norm()).abs() < 1e-12 * t2.norm() && !flip,
            "{s} vs {}",
            t2.norm()
        );
        // The same homographies with (-t^, -m_i): flipped, the same scale.
        let flipped: Vec<PlaneSample> = sample(&t2)
            .into_iter()
            .map(|p| PlaneSample { q: -p.q, ..p })
            .collect();
        let (s, flip) = g.scale(&flipped, &-t2.normalize()).unwrap();
        assert!((s - t2.norm()).abs() < 1e-12 * t2.norm() && flip, "{s}");
    }
}
