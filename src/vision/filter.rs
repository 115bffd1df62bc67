//! The filtered estimator's core (`[vision] estimator = "filtered"`): an iterated extended
//! Kalman filter on SE(3) of the current camera's pose in the goal frame, `c*Tc = (R, t)`
//! (`X* = R X + t`), `t` a free vector in the run's fixed scale (nothing divides by `|t|`).
//!
//! - Uncertainty on the right: the pose is `T = T_hat Exp(delta)`, `delta = (rho, phi)` in the
//!   order of a twist (translation, then rotation; current camera frame), `delta ~ N(0, P)`.
//! - The run's scale: the commanded twist is in metres and the pose in the run's scale, `k`
//!   times the metre (`desired_depth` fixes it from a coarse distance: `k` is near 1, not 1).
//!   `k` is a state, `log k = l` with `l ~ N(l_hat, P_ll)`, the only one the images see through
//!   the motion: `delta = (rho, phi, l)`, 7 coordinates, its prior `l = 0 +- `[`SCALE_PRIOR`].
//! - Prediction by the commanded twist `xi = (v, w)` held for `dt`: `T <- T Exp(dt (k v, w))`,
//!   the loop's own integration in the run's scale, and `P <- F P F^T + Q` with `F = [[Ad, B],
//!   [0, 1]]`, `Ad = Ad(Exp(-dt (k v, w))) = [[R', [t']x R'], [0, R']]` of `(R', t') = Exp(-dt
//!   (k v, w))` and `B = (dt k v, 0)`: a change of `l` stretches the motion's translation, to
//!   first order in `dt` (the right Jacobian of `Exp` taken as the identity, an error of the
//!   order of `dt |w|`).
//! - Measurement: each feature of a plane whose goal plane `pi* = n*/d*` is known has the goal
//!   point `X* = x* / (pi*^T x*)` (its goal ray `x*` at its goal depth); it is seen at
//!   `u = proj(R^T (X* - t))` (normalised coordinates), measured with the standard deviation
//!   `sigma / sqrt(w)` per coordinate (`sigma` the believed pixel noise over the focal length, `w`
//!   its plane's weight product). With `p = R^T (X* - t)` at `T_hat`, `p(delta) = Exp(-delta) p
//!   = p - rho + [p]x phi` to first order, so `du/d delta = (1/z) [[1, 0, -u_x], [0, 1, -u_y]]
//!   [-I | [p]x]`.
//! - Update, iterated (Gauss-Newton on the posterior): from `T_0 = T_pred`, each iterate
//!   `T_j = T_pred Exp(delta_j)` solves `(P^-1 + A) eps = b - P^-1 delta_j` (`A = sum H^T W H`,
//!   `b = sum H^T W r` at `T_j`), then `T_{j+1} = T_j Exp(eps)`, `delta_{j+1} = delta_j + eps`,
//!   until `eps` is a thousandth of a standard deviation ([`CONVERGED`]) or [`MAX_ITERATIONS`]; `P <- (P^-1 + A)^-1` there. A
//!   point whose whitened residual exceeds [`GATE`] (chi-square, 2 degrees of freedom, 99.97%)
//!   at an iterate is left out of it.
//! - Process noise, from the scene's noise: the tracks drift by `drift` a coordinate an image
//!   (a random walk), which moves the pose that explains them by `Q_drift = drift^2 (sum w
//!   H^T H)^-1` (the least-squares pose of independent pixel increments), kept from the last
//!   update; and the executed twist may differ from the commanded one by a fraction `kappa` of
//!   it, `Q_twist = diag(kappa dt xi)^2`.
//! - Faded memory: the goal points are estimates whose errors the model does not hold, and a
//!   prediction they disagree with beyond chance (its normalised innovation squared above the
//!   99.9% bound of its chi-square) has its pose covariance scaled up by the excess ([`fade`]).
//! - Lost: when the gate refuses half of a step's points at the prediction, the prediction no
//!   longer explains the images (a poor start, goal planes learned better since), and when
//!   the joint estimate's translation points against the prediction's, both clear of its
//!   uncertainty (the filter started on the mirror solution the joint estimate has left), the
//!   filter starts again from the joint estimate.
//! - Start: the first update has no prior (`P^-1 = 0`): the maximum-likelihood pose of the
//!   step's points from the joint estimate's pose, and its covariance `A^-1`.

use crate::geometry::{exp_se3, skew, Normalized, Pose, Twist};
use nalgebra::{Matrix2x6, Matrix3, Matrix6, Vector2, Vector3, Vector6};

/// Most Gauss-Newton iterations of an update.
pub const MAX_ITERATIONS: usize = 4;

/// An iteration's step whose squared Mahalanobis length in the posterior (`eps^T (P^-1 + A)
/// eps`) is below this ends the update: a thousandth of a standard deviation.
pub const CONVERGED: f64 = 1e-6;

/// A point whose squared whitened residual exceeds this is gated out of an iterate: the
/// chi-square quantile of 2 degrees of freedom at 99.97%.
pub const GATE: f64 = 16.0;

/// The prior standard deviation of `log k`, the run's scale against the metre: `desired_depth`
/// is a coarse distance, within a quarter of the truth.
pub const SCALE_PRIOR: f64 = 0.25;

type Matrix7 = nalgebra::SMatrix<f64, 7, 7>;
type Vector7 = nalgebra::SVector<f64, 7>;

/// The filter's state: the pose, `log k`, and their covariance.
#[derive(Debug, Clone, Copy)]
struct State {
    pose: Pose,
    log_scale: f64,
    p: Matrix7,
}

/// The filter's beliefs about its measurements and its motion model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterParams {
    /// Standard deviation of a measured coordinate, normalised (pixels over the focal length).
    pub sigma: f64,
    /// The tracks' drift a coordinate an image, normalised: a random walk.
    pub drift: f64,
    /// The executed twist's error, a fraction of the commanded twist.
    pub twist_error: f64,
}

/// What the filtered estimator believes of its measurements and of its motion model, in pixels
/// (`[vision] filter_pixel_sigma`, `filter_drift_sigma`, `filter_twist_error`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterBelief {
    /// Standard deviation of a measured coordinate, pixels.
    pub pixel_sigma_px: f64,
    /// The tracks' drift a coordinate an image, pixels.
    pub drift_px: f64,
    /// The executed twist's error, a fraction of the commanded twist.
    pub twist_error: f64,
}

impl Default for FilterBelief {
    fn default() -> Self {
        Self {
            pixel_sigma_px: 0.5,
            drift_px: 0.0,
            twist_error: 0.0,
        }
    }
}

impl FilterBelief {
    /// The filter's parameters through a camera of focal lengths `fx`, `fy` (pixels): pixels
    /// over the focal length `sqrt(fx fy)`.
    pub fn params(&self, fx: f64, fy: f64) -> FilterParams {
        let f = (fx * fy).sqrt();
        FilterParams {
            sigma: self.pixel_sigma_px / f,
            drift: self.drift_px / f,
            twist_error: self.twist_error,
        }
    }
}

/// One feature of a plane whose goal plane is known: its measured current point and its goal
/// point (goal frame, the run's scale), with its plane's weight.
#[derive(Debug, Clone, Copy)]
pub struct GoalPoint {
    /// The measured point, normalised.
    pub current: Normalized,
    /// `X*`, goal frame.
    pub goal: Vector3<f64>,
    /// The weight product of its plane (the measurement's variance is `sigma^2 / weight`).
    pub weight: f64,
}

/// What an update did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Updated {
    /// Gauss-Newton iterations.
    pub iterations: usize,
    /// Points in the last iterate (after the gate).
    pub points: usize,
    /// Whether the prediction was lost and the filter started again from the seed.
    pub restarted: bool,
}

/// The filter: the pose `c*Tc` and its covariance, once started.
#[derive(Debug, Clone)]
pub struct PoseFilter {
    params: FilterParams,
    /// The pose that explains the tracks (the truth moved by their drift), the scale, and their
    /// covariance.
    state: Option<State>,
    /// `drift^2 (sum w H^T H)^-1` of the last update.
    drift_noise: Matrix6<f64>,
    /// The drift's share of the error against the truth: what the tracks moved the pose they
    /// explain by since the start, unobservable from the images.
    drift_offset: Matrix6<f64>,
}

/// `Ad(T)` of `T = (R, t)` for twists `(v, w)`: `[[R, [t]x R], [0, R]]`.
pub fn adjoint(pose: &Pose) -> Matrix6<f64> {
    let r = *pose.rotation.to_rotation_matrix().matrix();
    let t = pose.translation.vector;
    let mut ad = Matrix6::zeros();
    ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(0, 3).copy_from(&(skew(&t) * r));
    ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    ad
}

/// The point `X*` seen from `c*Tc`: `p = R^T (X* - t)`.
fn in_current(pose: &Pose, goal: &Vector3<f64>) -> Vector3<f64> {
    pose.inverse_transform_vector(&(goal - pose.translation.vector))
}

/// The normalised image of `p` and its Jacobian with respect to the pose's right perturbation
/// (module doc); `None` behind the camera.
pub fn project(p: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x6<f64>)> {
    if p.z <= 1e-9 {
        return None;
    }
    let iz = 1.0 / p.z;
    let u = Vector2::new(p.x * iz, p.y * iz);
    // du/dp = (1/z) [[1, 0, -u_x], [0, 1, -u_y]]; dp/d delta = [-I | [p]x].
    let du_dp = nalgebra::Matrix2x3::new(iz, 0.0, -u.x * iz, 0.0, iz, -u.y * iz);
    let mut dp = nalgebra::Matrix3x6::zeros();
    dp.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&-Matrix3::identity());
    dp.fixed_view_mut::<3, 3>(0, 3).copy_from(&skew(p));
    Some((u, du_dp * dp))
}

impl PoseFilter {
    /// A filter not yet started.
    pub fn new(params: FilterParams) -> Self {
        Self {
            params,
            state: None,
            drift_noise: Matrix6::zeros(),
            drift_offset: Matrix6::zeros(),
        }
    }

    /// Whether it has a pose.
    pub fn is_running(&self) -> bool {
        self.state.is_some()
    }

    /// The pose `c*Tc` and its covariance against the truth (right perturbation, `(rho,
    /// phi)`), once started: the filter's own, plus the drift's share it cannot see.
    pub fn state(&self) -> Option<(Pose, Matrix6<f64>)> {
        self.state.map(|s| {
            let p: Matrix6<f64> = s.p.fixed_view::<6, 6>(0, 0).into();
            (s.pose, p + self.drift_offset)
        })
    }

    /// `k`, the run's scale against the metre, and the standard deviation of `log k`.
    pub fn scale(&self) -> Option<(f64, f64)> {
        self.state.map(|s| (s.log_scale.exp(), s.p[(6, 6)].sqrt()))
    }

    /// Forgets the pose (the next update starts again).
    pub fn reset(&mut self) {
        self.state = None;
        self.drift_offset = Matrix6::zeros();
    }

    /// The commanded twist `xi` (current camera frame, metres) held for `dt` seconds.
    pub fn predict(&mut self, xi: &Twist, dt: f64) {
        let Some(state) = &mut self.state else {
            return;
        };
        let k = state.log_scale.exp();
        let scaled = Twist::new(xi.linear() * k, xi.angular());
        let motion = exp_se3(&(scaled * dt));
        state.pose *= motion;
        let ad = adjoint(&motion.inverse());
        let mut f = Matrix7::identity();
        f.fixed_view_mut::<6, 6>(0, 0).copy_from(&ad);
        f.fixed_view_mut::<3, 1>(0, 6)
            .copy_from(&(scaled.linear() * dt));
        let e = self.params.twist_error * dt;
        let mut q = Matrix7::zeros();
        let twist_noise = Vector6::from(scaled.to_array()).map(|x| (x * e) * (x * e));
        q.fixed_view_mut::<6, 6>(0, 0)
            .copy_from(&(self.drift_noise + Matrix6::from_diagonal(&twist_noise)));
        state.p = f * state.p * f.transpose() + q;
        self.drift_offset = ad * self.drift_offset * ad.transpose() + self.drift_noise;
    }

    /// Corrects the pose with this step's `points`; an idle filter starts from `seed` (the joint
    /// estimate's pose) with no prior on the pose. `None` (the state unchanged) when the points
    /// do not fix a pose: fewer than 3 in front of the camera, or a singular system.
    pub fn update(&mut self, seed: &Pose, points: &[GoalPoint]) -> Option<Updated> {
        let info = 1.0 / (self.params.sigma * self.params.sigma);
        if self.state.is_some_and(|s| opposed(&s, seed)) {
            self.reset();
            return self.update(seed, points).map(|u| Updated {
                restarted: true,
                ..u
            });
        }
        if let Some(s) = &mut self.state {
            fade(s, points, info);
        }
        let (predicted, log_scale, prior_information) = match &self.state {
            Some(s) => (s.pose, s.log_scale, s.p.try_inverse()?),
            None => {
                let mut info = Matrix7::zeros();
                info[(6, 6)] = 1.0 / (SCALE_PRIOR * SCALE_PRIOR);
                (*seed, 0.0, info)
            }
        };
        let mut pose = predicted;
        let mut delta = Vector7::zeros();
        let mut iterations = 0;
        let (mut a_unit, mut used) = (Matrix6::zeros(), 0);
        let mut posterior = Matrix7::zeros();
        while iterations < MAX_ITERATIONS {
            iterations += 1;
            let mut b = Vector6::zeros();
            (a_unit, used) = (Matrix6::zeros(), 0);
            for g in points {
                let Some((u, h)) = project(&in_current(&pose, &g.goal)) else {
                    continue;
                };
                let r = Vector2::new(g.current.x, g.current.y) - u;
                let w = info * g.weight;
                // The gate: at the first iterate against the innovation's covariance
                // `H P H^T + R` (none without a prior), then against `R`.
                let gated = match (&self.state, iterations) {
                    (None, 1) => false,
                    (Some(s), 1) => {
                        let p = s.p.fixed_view::<6, 6>(0, 0);
                        let s = h * p * h.transpose() + nalgebra::Matrix2::identity() / w;
                        s.try_inverse().is_none_or(|si| r.dot(&(si * r)) > GATE)
                    }
                    _ => w * r.norm_squared() > GATE,
                };
                if gated {
                    continue;
                }
                let ht = h.transpose();
                a_unit += ht * h * g.weight;
                b += ht * r * w;
                used += 1;
            }
            // A prediction half of whose points the gate refuses has lost the images (a wrong
            // start, goal planes learned since): the filter starts again from the seed.
            if self.state.is_some() && iterations == 1 && 2 * used < points.len() {
                self.reset();
                return self.update(seed, points).map(|u| Updated {
                    restarted: true,
                    ..u
                });
            }
            if used < 3 {
                return None;
            }
            posterior = prior_information;
            let mut measured = posterior.fixed_view_mut::<6, 6>(0, 0);
            measured += a_unit * info;
            let mut rhs = -(prior_information * delta);
            let mut top = rhs.fixed_view_mut::<6, 1>(0, 0);
            top += b;
            let eps = posterior.cholesky()?.solve(&rhs);
            let step: Vector6<f64> = eps.fixed_view::<6, 1>(0, 0).into();
            pose *= exp_se3(&Twist::from_array(step.into()));
            delta += eps;
            if eps.dot(&(posterior * eps)) < CONVERGED {
                break;
            }
        }
        let p = posterior.try_inverse()?;
        let drift = self.params.drift;
        self.drift_noise = a_unit
            .try_inverse()
            .map_or(Matrix6::zeros(), |m| m * drift * drift);
        self.state = Some(State {
            pose,
            log_scale: log_scale + delta[6],
            p: 0.5 * (p + p.transpose()),
        });
        Some(Updated {
            iterations,
            points: used,
            restarted: false,
        })
    }
}

/// Whether the seed's translation (the joint estimate's, made from this step's homographies
/// alone) points against the prediction's while both are clear of the prediction's
/// uncertainty (beyond 3 standard deviations of its translation): the two mirror solutions of
/// a homography, the filter started on the one the joint estimate has since left.
fn opposed(state: &State, seed: &Pose) -> bool {
    let (t, t_seed) = (state.pose.translation.vector, seed.translation.vector);
    let sd = (state.p[(0, 0)] + state.p[(1, 1)] + state.p[(2, 2)]).sqrt();
    t.dot(&t_seed) < 0.0 && t.norm() > 3.0 * sd && t_seed.norm() > 3.0 * sd
}

/// Fades the memory of a prediction its measurements disagree with (the planes' goal points
/// are themselves estimates, which the model does not know the errors of): the normalised
/// innovation squared of the points at the prediction, `sum r^T (H P H^T + R)^-1 r` over `m`
/// coordinates, is `m` on average; above the 99.9% bound of its chi-square (`m + 3.1
/// sqrt(2 m)`), the pose's covariance is scaled by its ratio to `m`, `P_pose <- alpha P_pose`
/// (the cross terms with the scale by `sqrt(alpha)`).
fn fade(state: &mut State, points: &[GoalPoint], info: f64) {
    let p: Matrix6<f64> = state.p.fixed_view::<6, 6>(0, 0).into();
    let (mut nis, mut m) = (0.0f64, 0.0f64);
    for g in points {
        let Some((u, h)) = project(&in_current(&state.pose, &g.goal)) else {
            continue;
        };
        let r = Vector2::new(g.current.x, g.current.y) - u;
        let s = h * p * h.transpose() + nalgebra::Matrix2::identity() / (info * g.weight);
        if let Some(si) = s.try_inverse() {
            nis += r.dot(&(si * r));
            m += 2.0;
        }
    }
    if m > 0.0 && nis > m + 3.1 * (2.0 * m).sqrt() {
        let root = (nis / m).sqrt();
        let mut d = Vector7::repeat(root);
        d[6] = 1.0;
        state.p = Matrix7::from_diagonal(&d) * state.p * Matrix7::from_diagonal(&d);
    }
}

/// The normalised estimation error squared of `estimate` (with covariance `p`, right
/// perturbation) against `truth`: `e^T P^-1 e`, `e = Log(T_hat^-1 T)`.
pub fn nees(estimate: &Pose, p: &Matrix6<f64>, truth: &Pose) -> Option<f64> {
    let e = Vector6::from(crate::geometry::log_se3(&(estimate.inverse() * truth)).to_array());
    Some(e.dot(&(p.try_inverse()? * e)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::log_se3;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, StandardNormal};

    fn random_twist(rng: &mut impl Rng, lin: f64, ang: f64) -> Twist {
        Twist::from_array(std::array::from_fn(|k| {
            rng.gen_range(-1.0..1.0) * if k < 3 { lin } else { ang }
        }))
    }

    /// Points on three planes of a goal view about 1 m ahead.
    fn goal_points(rng: &mut impl Rng, n: usize) -> Vec<Vector3<f64>> {
        (0..n)
            .map(|_| {
                let (x, y) = (rng.gen_range(-0.4..0.4), rng.gen_range(-0.3..0.3));
                Vector3::new(x, y, 1.0 + 0.3 * x * (rng.gen_range(0..3) as f64 - 1.0))
            })
            .collect()
    }

    #[test]
    fn the_projection_jacobian_is_that_of_finite_differences() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        for _ in 0..200 {
            let pose = exp_se3(&random_twist(&mut rng, 0.3, 0.5));
            let goal = goal_points(&mut rng, 1)[0];
            let Some((u, h)) = project(&in_current(&pose, &goal)) else {
                continue;
            };
            for k in 0..6 {
                let step = 1e-6;
                let mut d = [0.0; 6];
                d[k] = step;
                let at = |s: f64| {
                    let e = Twist::from_array(d.map(|x| x * s));
                    project(&in_current(&(pose * exp_se3(&e)), &goal))
                        .unwrap()
                        .0
                };
                let numeric = (at(1.0) - at(-1.0)) / (2.0 * step);
                assert!(
                    (numeric - h.column(k)).norm() < 1e-7 * (1.0 + u.norm()),
                    "column {k}: {numeric} vs {}",
                    h.column(k)
                );
            }
        }
    }

    /// The identity the prediction's covariance rests on:
    /// `T Exp(delta) Exp(m) = T Exp(m) Exp(Ad(Exp(-m)) delta)`, exact.
    #[test]
    fn the_adjoint_carries_a_perturbation_through_the_motion() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(2);
        for _ in 0..200 {
            let pose = exp_se3(&random_twist(&mut rng, 0.5, 1.0));
            let m = exp_se3(&random_twist(&mut rng, 0.2, 0.4));
            let delta = random_twist(&mut rng, 0.01, 0.01);
            let moved = Vector6::from(delta.to_array());
            let carried = Twist::from_array((adjoint(&m.inverse()) * moved).into());
            let a = pose * exp_se3(&delta) * m;
            let b = pose * m * exp_se3(&carried);
            let e = log_se3(&(a.inverse() * b));
            assert!(e.norm() < 1e-12, "{}", e.norm());
        }
    }

    #[test]
    fn a_noise_free_update_finds_the_pose_from_a_poor_seed() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        for _ in 0..50 {
            let truth = exp_se3(&random_twist(&mut rng, 0.2, 0.3));
            let goals = goal_points(&mut rng, 40);
            let points: Vec<GoalPoint> = goals
                .iter()
                .filter_map(|g| {
                    let (u, _) = project(&in_current(&truth, g))?;
                    Some(GoalPoint {
                        current: Normalized::new(u.x, u.y),
                        goal: *g,
                        weight: 1.0,
                    })
                })
                .collect();
            let seed = truth * exp_se3(&random_twist(&mut rng, 0.03, 0.03));
            let mut f = PoseFilter::new(FilterParams {
                sigma: 1e-3,
                drift: 0.0,
                twist_error: 0.0,
            });
            let done = f.update(&seed, &points).unwrap();
            let (pose, _) = f.state().unwrap();
            let e = log_se3(&(pose.inverse() * truth)).norm();
            assert!(e < 1e-9, "{e} after {} iterations", done.iterations);
        }
    }

    /// Over many runs of noisy measurements of a camera moved by known twists, the estimate's
    /// error is as large as its covariance says: the mean NEES is 6 (the pose's dimension)
    /// within 5%, and 95% of the steps (within 1.5%) lie in the central 95% interval of the
    /// chi-square of 6 degrees of freedom, [1.237, 14.449]; with drifting tracks (the process
    /// noise of the module doc) at least 90% do.
    #[test]
    fn its_covariance_is_that_of_its_error() {
        for (drift, mean_within, share_at_least) in [(0.0, 0.05, 0.935), (2e-4, 0.25, 0.90)] {
            let mut rng = rand::rngs::StdRng::seed_from_u64(4);
            let sigma = 5e-4;
            let (mut sum, mut inside, mut count) = (0.0, 0, 0);
            for _ in 0..300 {
                let goals = goal_points(&mut rng, 60);
                let mut truth = exp_se3(&random_twist(&mut rng, 0.2, 0.3));
                let mut bias = vec![Vector2::zeros(); goals.len()];
                let mut f = PoseFilter::new(FilterParams {
                    sigma,
                    drift,
                    twist_error: 0.0,
                });
                let mut seed = truth;
                for step in 0..12 {
                    let points: Vec<GoalPoint> = goals
                        .iter()
                        .zip(&mut bias)
                        .filter_map(|(g, b)| {
                            *b += Vector2::new(
                                StandardNormal.sample(&mut rng),
                                StandardNormal.sample(&mut rng),
                            ) * drift;
                            let (u, _) = project(&in_current(&truth, g))?;
                            let noise: Vector2<f64> = Vector2::new(
                                StandardNormal.sample(&mut rng),
                                StandardNormal.sample(&mut rng),
                            ) * sigma;
                            let m = u + noise + *b;
                            Some(GoalPoint {
                                current: Normalized::new(m.x, m.y),
                                goal: *g,
                                weight: 1.0,
                            })
                        })
                        .collect();
                    f.update(&seed, &points).unwrap();
                    let (pose, p) = f.state().unwrap();
                    if step > 0 {
                        let e = nees(&pose, &p, &truth).unwrap();
                        sum += e;
                        inside += (1.237..=14.449).contains(&e) as usize;
                        count += 1;
                    }
                    seed = pose;
                    let xi = random_twist(&mut rng, 0.05, 0.1);
                    truth *= exp_se3(&(xi * 0.04));
                    f.predict(&xi, 0.04);
                }
            }
            let mean = sum / count as f64;
            let share = inside as f64 / count as f64;
            assert!(
                (mean / 6.0 - 1.0).abs() < mean_within,
                "drift {drift}: mean NEES {mean}"
            );
            assert!(share >= share_at_least, "drift {drift}: {share} inside");
        }
    }
}
