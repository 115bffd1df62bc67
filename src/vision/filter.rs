//! The filtered estimator's core (`[vision] estimator = "filtered"`): an iterated extended
//! Kalman filter of the current camera's pose in the goal frame, `c*Tc = (R, t)` (`X* = R X +
//! t`), the run's scale and the goal planes, `t` a free vector (nothing divides by `|t|`).
//!
//! - State: the pose on SE(3), uncertain on the right, `T = T_hat Exp(delta)`, `delta = (rho,
//!   phi)` in the order of a twist (current camera frame); `l = log k`, `k` the run's scale
//!   against the metre (the commanded twist is in metres, the pose in the run's scale, which
//!   `desired_depth` fixes from a coarse distance: near 1, not 1), prior `0 +- `[`SCALE_PRIOR`];
//!   and up to [`MAX_FILTER_PLANES`] goal planes `pi* = n*/d*` (goal frame, the run's scale),
//!   each entering with the value the fixed scale learned and a prior of [`PLANE_PRIOR`] of
//!   its length a coordinate. With free planes one step's update is the joint estimate's
//!   maximum likelihood (a rigid motion and a plane a region); the steps add their evidence.
//! - Prediction by the applied twist `xi = (v, w)` of each control period `dt`: `T <- T Exp(dt
//!   (k v, w))`, the loop's own integration in the run's scale, and `P <- F P F^T + Q`: `F` is the identity
//!   but for its pose block `Ad(Exp(-dt (k v, w))) = [[R', [t']x R'], [0, R']]` of `(R', t') =
//!   Exp(-dt (k v, w))` and its pose-scale column `(dt k v, 0)` (a change of `l` stretches the
//!   motion's translation; first order in `dt`, the right Jacobian of `Exp` taken as the
//!   identity, an error of the order of `dt |w|`). The planes do not move.
//! - Measurement: a feature of goal ray `x*` on a plane of the state has the goal point `X* =
//!   x* / (pi*^T x*)`, seen at `u = proj(R^T (X* - t))` (normalised coordinates) with the
//!   standard deviation `sigma / sqrt(w)` a coordinate (`sigma` the believed pixel noise over the
//!   focal length, `w` its plane's weight product). With `p = R^T (X* - t)`, `p(delta) =
//!   Exp(-delta) p = p - rho + [p]x phi` to first order and `dX*/dpi* = -x* x*^T / (pi*^T
//!   x*)^2`, so `du/d delta = J [-I | [p]x]` and `du/dpi* = J R^T dX*/dpi*`, `J = (1/z) [[1, 0,
//!   -u_x], [0, 1, -u_y]]`.
//! - Start: [`START_IMAGES`] images after the run's scale is fixed, from the joint estimate
//!   ([`PoseFilter::may_start`]).
//! - Update, iterated (Gauss-Newton on the posterior): from the prediction, each iterate `x_j`
//!   (at `delta_j` from it) solves `(P^-1 + A) eps = b - P^-1 delta_j` (`A = sum H^T W H`, `b =
//!   sum H^T W r` at `x_j`), moves the pose by `Exp(eps_pose)` and the rest by addition, until
//!   `eps` is a thousandth of a standard deviation ([`CONVERGED`]) or [`MAX_ITERATIONS`]; then
//!   `P <- (P^-1 + A)^-1`. A point whose residual at the prediction exceeds [`GATE`] (chi-square
//!   of 2 degrees of freedom at 99.97%, against the innovation's covariance `H P H^T + R`) is
//!   left out of the update.
//! - Process noise, from the scene's noise: the tracks drift by `drift` a coordinate an image
//!   (a random walk of every track), which moves the pose that explains them as one image's
//!   estimate would move under noise of `drift`: `Q_drift = (drift / sigma)^2 P_1`, `P_1` the
//!   pose covariance of the last update's points alone, each plane known to its covariance
//!   (`one_image_pose_covariance`); the executed twist may differ from the commanded one by a
//!   fraction `kappa` of it, `Q_twist = diag(kappa dt xi)^2`.
//! - The error against the truth: the pose the filter tracks is the one that explains the
//!   tracks, which their drift has moved from the truth by an offset the images cannot show.
//!   After `n` images of the run every track has drifted by `n drift^2` a coordinate, each on
//!   its own, and the pose that explains them is off as one image's estimate under that noise:
//!   `O = n (drift / sigma)^2 P_1`, through this image's geometry (not the sum of the past
//!   increments through the geometries they were drawn at: a pixel offset seen from nearer
//!   moves the pose less). `O` is added to the filter's own covariance in what it reports
//!   ([`PoseFilter::state`], [`PoseFilter::metric`]), the two counted as independent.
//! - Faded memory: a prediction its planes disagree with beyond chance (the median plane's
//!   normalised innovation squared a coordinate, times all the coordinates, above the 99.9%
//!   bound of their chi-square) has its pose covariance scaled up by that median (`fade`).
//! - The planes' test (the paper's reprojection test, against the filter's uncertainty): a
//!   plane whose kept points' normalised innovation squared, or their mean residual against
//!   its covariance (`H_mean P H_mean^T + R / k`: the prediction's uncertainty does not average
//!   out over the plane), is beyond its 99.9% bound has its noise scaled up by the statistic's
//!   ratio to its mean ([`PlaneTest`]): a patch whose tracks have moved together, which its own
//!   homography cannot show, weighs less the farther it has moved.
//! - Lost: when the gate refuses half of a step's points at the prediction, or when the joint
//!   estimate's translation points against the prediction's, both clear of its uncertainty
//!   (the mirror solution of a homography), the filter starts again from the joint estimate.

use super::cholesky::Cholesky;
use crate::geometry::{exp_se3, skew, Normalized, Pose, Twist};
use nalgebra::{
    Matrix2, Matrix2x3, Matrix2x6, Matrix3, Matrix6, SMatrix, SVector, Vector2, Vector3, Vector6,
};

/// Most Gauss-Newton iterations of an update.
pub const MAX_ITERATIONS: usize = 8;

/// An iteration's step whose squared Mahalanobis length in the posterior (`eps^T (P^-1 + A)
/// eps`) is below this ends the update: a thousandth of a standard deviation.
pub const CONVERGED: f64 = 1e-6;

/// A point whose squared whitened residual exceeds this is gated out of an iterate: the
/// chi-square quantile of 2 degrees of freedom at 99.97%.
pub const GATE: f64 = 16.0;

/// The prior standard deviation of `log k`, the run's scale against the metre: `desired_depth`
/// is a coarse distance, within a quarter of the truth.
pub const SCALE_PRIOR: f64 = 0.25;

/// The prior standard deviation of a goal plane's `pi*` a coordinate, relative to its length:
/// the fixed scale's value is a start the filter's own evidence soon outweighs.
pub const PLANE_PRIOR: f64 = 0.25;

/// Most goal planes in the filter's state (the first known take the places; the points of
/// other planes are not used).
pub const MAX_FILTER_PLANES: usize = 5;

/// The state's dimension: pose, scale, planes.
const N: usize = 7 + 3 * MAX_FILTER_PLANES;
type MatrixN = SMatrix<f64, N, N>;
type VectorN = SVector<f64, N>;

/// Images the filter waits by default, once the run's scale is fixed, before it starts from the
/// joint estimate: the first estimates are made from the farthest poses, where a small
/// patch's rotation and translation trade against each other over the widest valley, and the
/// goal planes' first samples weigh the most; a filter started there tracks the basin it
/// started in. Over 10 starts of `four-planes` at 0.5 px, 0, 3, 5, 10 and 20 images give a
/// mean closed-loop NEES of 1079, 336, 403, 7.9 and 5.0; 20 images leave the near-goal speed
/// on `paper-fig4` at 5.3 times the oracle's against 2.8 (docs/laws.md).
pub const START_IMAGES: usize = 10;

/// The filter's beliefs about its measurements and its motion model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterParams {
    /// Standard deviation of a measured coordinate, normalised (pixels over the focal length).
    pub sigma: f64,
    /// The tracks' drift a coordinate an image, normalised: a random walk.
    pub drift: f64,
    /// The executed twist's error, a fraction of the commanded twist.
    pub twist_error: f64,
    /// Images to wait, once the scale is fixed, before starting ([`START_IMAGES`]).
    pub start_images: usize,
}

/// What the filtered estimator believes of its measurements and of its motion model, in pixels,
/// and when it starts (`[vision] filter_pixel_sigma`, `filter_drift_sigma`,
/// `filter_twist_error`, `filter_start_images`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterBelief {
    /// Standard deviation of a measured coordinate, pixels.
    pub pixel_sigma_px: f64,
    /// The tracks' drift a coordinate an image, pixels.
    pub drift_px: f64,
    /// The executed twist's error, a fraction of the commanded twist.
    pub twist_error: f64,
    /// Images to wait, once the scale is fixed, before starting.
    pub start_images: usize,
}

impl Default for FilterBelief {
    fn default() -> Self {
        Self {
            pixel_sigma_px: 0.5,
            drift_px: 0.0,
            twist_error: 0.0,
            start_images: START_IMAGES,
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
            start_images: self.start_images,
        }
    }
}

/// One measured feature: its current point and its goal ray, on a plane of the scene.
#[derive(Debug, Clone, Copy)]
pub struct GoalPoint {
    /// The measured point, normalised.
    pub current: Normalized,
    /// Its goal ray `x* = (x, y, 1)`, normalised.
    pub ray: Vector3<f64>,
    /// Its plane (the scene's index).
    pub plane: usize,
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
    /// Planes whose points the planes' test found off the prediction (their noise scaled up).
    pub discounted: usize,
}

/// The filter's state and its covariance (coordinates: pose 0-5, scale 6, plane slot `j` at
/// `7 + 3 j`).
#[derive(Debug, Clone, Copy)]
struct State {
    pose: Pose,
    log_scale: f64,
    /// Per slot, the scene plane it holds and its `pi*`.
    planes: [Option<(usize, Vector3<f64>)>; MAX_FILTER_PLANES],
    p: MatrixN,
}

impl State {
    /// Point `g`'s residual at the state; `None` when its plane is not held or the point not
    /// seen (`view` the state's pose, [`View::of`]).
    fn residual(&self, view: &View, g: &GoalPoint) -> Option<Residual> {
        let j = self.slot(g.plane)?;
        let pi = self.planes[j].expect("a held slot").1;
        let m = measure(view, &pi, &g.ray)?;
        Some(Residual {
            at: 7 + 3 * j,
            r: Vector2::new(g.current.x, g.current.y) - m.u,
            h_pose: m.h_pose,
            along: m.along,
            c: m.c,
        })
    }

    /// The coordinates in use: pose, scale and the held slots (a prefix: a slot is taken by
    /// the first free one and freed only with the whole state).
    fn dim(&self) -> usize {
        7 + 3 * self.planes.iter().take_while(|s| s.is_some()).count()
    }

    fn slot(&self, plane: usize) -> Option<usize> {
        self.planes
            .iter()
            .position(|s| s.is_some_and(|(i, _)| i == plane))
    }

    /// Takes `plane` of goal plane `pi` into a free slot, at its prior.
    fn admit(&mut self, plane: usize, pi: &Vector3<f64>) {
        if self.slot(plane).is_some() {
            return;
        }
        let Some(j) = self.planes.iter().position(Option::is_none) else {
            return;
        };
        self.planes[j] = Some((plane, *pi));
        let at = 7 + 3 * j;
        let var = (PLANE_PRIOR * pi.norm()).powi(2);
        for k in 0..N {
            for d in 0..3 {
                self.p[(at + d, k)] = 0.0;
                self.p[(k, at + d)] = 0.0;
            }
        }
        for d in 0..3 {
            self.p[(at + d, at + d)] = var;
        }
    }
}

/// A point's residual at a state and its Jacobians.
#[derive(Debug, Clone, Copy)]
struct Residual {
    /// The first coordinate of its plane in the state.
    at: usize,
    /// Measured minus predicted, normalised.
    r: Vector2<f64>,
    /// With respect to the pose.
    h_pose: Matrix2x6<f64>,
    /// With respect to its plane's `pi*`, the rank-one `along c^T` ([`Measured`]).
    along: Vector2<f64>,
    c: Vector3<f64>,
}

impl Residual {
    /// Its plane's slot.
    fn slot(&self) -> usize {
        (self.at - 7) / 3
    }
}

/// A point linearised at the prediction.
#[derive(Debug, Clone, Copy)]
struct Linearised {
    /// Its index in the step's points.
    index: usize,
    res: Residual,
    /// Its information, `w / sigma^2`.
    w: f64,
    /// Its innovation's covariance `H P H^T + I / w` in three parts, so that a fading of the
    /// pose's covariance by `s^2` (its cross terms by `s`) is `s^2 pose + s cross + rest`.
    innovation: Innovation,
    /// Its normalised innovation squared at the prediction, `r^T (H P H^T + I / w)^-1 r`
    /// (`None`: a singular covariance).
    nis: Option<f64>,
    /// Whether the gate keeps it.
    kept: bool,
}

/// `H P H^T + I / w` of a point, by the blocks of `P` it meets.
#[derive(Debug, Clone, Copy)]
struct Innovation {
    /// `H_pose P_pose H_pose^T`.
    pose: Matrix2<f64>,
    /// `H_pose P_pose,plane H_plane^T` and its transpose.
    cross: Matrix2<f64>,
    /// `H_plane P_plane H_plane^T + I / w`.
    rest: Matrix2<f64>,
}

impl Innovation {
    fn new(p: &MatrixN, res: &Residual, w: f64) -> Self {
        let pp = p.fixed_view::<6, 6>(0, 0);
        let pq = p.fixed_view::<6, 3>(0, res.at);
        let qq = p.fixed_view::<3, 3>(res.at, res.at);
        // H_plane = along c^T: H_pose P_pq c along^T and (c^T P_qq c) along along^T.
        let cross = (res.h_pose * (pq * res.c)) * res.along.transpose();
        Self {
            pose: res.h_pose * pp * res.h_pose.transpose(),
            cross: cross + cross.transpose(),
            rest: res.along * res.along.transpose() * res.c.dot(&(qq * res.c))
                + Matrix2::identity() / w,
        }
    }

    /// `r^T S^-1 r` of the residual `r`, with the pose's covariance faded by `s2` (1: as it
    /// is); `None` when `S` is singular.
    fn nis(&self, r: &Vector2<f64>, s2: f64) -> Option<f64> {
        let s = self.pose * s2 + self.cross * s2.sqrt() + self.rest;
        s.try_inverse().map(|si| r.dot(&(si * r)))
    }
}

/// The filter: the pose `c*Tc`, the scale, the planes and their covariance, once started.
#[derive(Debug, Clone)]
pub struct PoseFilter {
    params: FilterParams,
    /// The state that explains the tracks (the truth moved by their drift).
    state: Option<State>,
    /// `(drift / sigma)^2 P_pose` of the last update.
    drift_noise: Matrix6<f64>,
    /// The drift's share of the error against the truth: what the tracks moved the pose they
    /// explain by since the run's first image, unobservable from the images.
    drift_offset: Matrix6<f64>,
    /// The run's images so far ([`PoseFilter::image`]): each track's drift is a random walk of
    /// as many increments.
    images: usize,
    /// The step's points linearised at the prediction (reused).
    linearised: Vec<Linearised>,
    /// Images seen since the scale was fixed, while idle.
    waited: usize,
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

/// The normalised image of `p` and `J = du/dp`; `None` behind the camera.
fn image(p: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
    if p.z <= 1e-9 {
        return None;
    }
    let iz = 1.0 / p.z;
    let u = Vector2::new(p.x * iz, p.y * iz);
    Some((u, Matrix2x3::new(iz, 0.0, -u.x * iz, 0.0, iz, -u.y * iz)))
}

/// The normalised image of `p` and its Jacobian with respect to the pose's right perturbation
/// (module doc); `None` behind the camera.
pub fn project(p: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x6<f64>)> {
    let (u, j) = image(p)?;
    let mut dp = nalgebra::Matrix3x6::zeros();
    dp.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&-Matrix3::identity());
    dp.fixed_view_mut::<3, 3>(0, 3).copy_from(&skew(p));
    Some((u, j * dp))
}

/// The state's pose as the measurement reads it: `R^T` and `R^T t`.
#[derive(Debug, Clone, Copy)]
struct View {
    r_t: Matrix3<f64>,
    r_t_t: Vector3<f64>,
}

impl View {
    fn of(pose: &Pose) -> Self {
        let r_t = pose.rotation.to_rotation_matrix().matrix().transpose();
        Self {
            r_t,
            r_t_t: r_t * pose.translation.vector,
        }
    }
}

/// A point's image from the state and its Jacobians.
#[derive(Debug, Clone, Copy)]
struct Measured {
    /// The normalised image `u = (x, y)`.
    u: Vector2<f64>,
    /// `du/d delta`: `[[-1/z, 0, x/z, x y, -(1 + x^2), y], [0, -1/z, y/z, 1 + y^2, -x y, -x]]`
    /// (`J [-I | [p]x]` written out, `p = (X, Y, z)` the point in the current camera).
    h_pose: Matrix2x6<f64>,
    /// `du/dpi* = along c^T`, rank one: `along = J R^T x*`, `c = -x* / (pi*^T x*)^2`.
    along: Vector2<f64>,
    c: Vector3<f64>,
}

impl Measured {
    /// `du/dpi*` as a matrix.
    #[cfg(test)]
    fn h_plane(&self) -> Matrix2x3<f64> {
        self.along * self.c.transpose()
    }
}

/// The image of the goal ray `x*` on the plane `pi*` from the pose `view`, with its Jacobians:
/// `p = R^T (X* - t) = R^T x* / (pi*^T x*) - R^T t`; `None` behind either camera.
fn measure(view: &View, pi: &Vector3<f64>, ray: &Vector3<f64>) -> Option<Measured> {
    let inverse_depth = pi.dot(ray);
    if inverse_depth <= 1e-9 {
        return None;
    }
    let q = view.r_t * ray;
    let p = q / inverse_depth - view.r_t_t;
    if p.z <= 1e-9 {
        return None;
    }
    let iz = 1.0 / p.z;
    let (x, y) = (p.x * iz, p.y * iz);
    let h_pose = Matrix2x6::new(
        -iz,
        0.0,
        x * iz,
        x * y,
        -(1.0 + x * x),
        y,
        0.0,
        -iz,
        y * iz,
        1.0 + y * y,
        -x * y,
        -x,
    );
    Some(Measured {
        u: Vector2::new(x, y),
        h_pose,
        along: Vector2::new(q.x - x * q.z, q.y - y * q.z) * iz,
        c: ray * (-1.0 / (inverse_depth * inverse_depth)),
    })
}

impl PoseFilter {
    /// A filter not yet started, for steps of at most `points` points (its buffers sized).
    pub fn new(params: FilterParams, points: usize) -> Self {
        Self {
            params,
            state: None,
            drift_noise: Matrix6::zeros(),
            drift_offset: Matrix6::zeros(),
            images: 0,
            linearised: Vec::with_capacity(points),
            waited: 0,
        }
    }

    /// Whether an idle filter may start at this image, the run's scale being fixed: after
    /// [`FilterParams::start_images`] images (each call counts one).
    pub fn may_start(&mut self) -> bool {
        self.waited += 1;
        self.waited > self.params.start_images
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

    /// The pose in metres, `(R, t / k)`, and its covariance against the truth (right
    /// perturbation): `rho_m = rho / k - R^T t_m l`, `phi_m = phi`, to first order in `(rho,
    /// phi, l)`, plus the drift's share (its `rho` over `k` likewise).
    pub fn metric(&self) -> Option<(Pose, Matrix6<f64>)> {
        let s = self.state.as_ref()?;
        let k = s.log_scale.exp();
        let mut pose = s.pose;
        pose.translation.vector /= k;
        let body = pose.inverse_transform_vector(&pose.translation.vector);
        let mut j = SMatrix::<f64, 6, N>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(Matrix3::identity() / k));
        j.fixed_view_mut::<3, 1>(0, 6).copy_from(&-body);
        j.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&Matrix3::identity());
        // `o` in metres: its `rho` over `k`.
        let mut d = Matrix6::identity();
        d.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(Matrix3::identity() / k));
        Some((pose, j * s.p * j.transpose() + d * self.drift_offset * d))
    }

    /// The run's scale against the metre, `k = exp(l)`, once started.
    pub fn scale(&self) -> Option<f64> {
        self.state.map(|s| s.log_scale.exp())
    }

    /// Plane `i`'s goal plane `pi*` as the filter holds it, when it does.
    pub fn plane(&self, i: usize) -> Option<Vector3<f64>> {
        let s = self.state.as_ref()?;
        s.planes[s.slot(i)?].map(|(_, pi)| pi)
    }

    /// Counts one image of the run (every image, whether or not the filter runs).
    pub fn image(&mut self) {
        self.images += 1;
    }

    /// Forgets the state (the next update starts again; the tracks keep their drift).
    pub fn reset(&mut self) {
        self.state = None;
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
        // F = diag(F_core, I): only the rows and columns of pose and scale change.
        let mut f = SMatrix::<f64, 7, 7>::identity();
        f.fixed_view_mut::<6, 6>(0, 0).copy_from(&ad);
        f.fixed_view_mut::<3, 1>(0, 6)
            .copy_from(&(scaled.linear() * dt));
        let rows: SMatrix<f64, 7, N> = f * state.p.fixed_view::<7, N>(0, 0);
        state.p.fixed_view_mut::<7, N>(0, 0).copy_from(&rows);
        let cols: SMatrix<f64, N, 7> = state.p.fixed_view::<N, 7>(0, 0) * f.transpose();
        state.p.fixed_view_mut::<N, 7>(0, 0).copy_from(&cols);
        let e = self.params.twist_error * dt;
        let twist_noise = Vector6::from(scaled.to_array()).map(|x| (x * e) * (x * e));
        let mut pose = state.p.fixed_view_mut::<6, 6>(0, 0);
        pose += self.drift_noise + Matrix6::from_diagonal(&twist_noise);
        // The offset moves with the camera until the next image sets it.
        self.drift_offset = ad * self.drift_offset * ad.transpose();
    }

    /// Corrects the state with this step's `points`, the planes of `known` (scene plane and the
    /// `pi*` the fixed scale learned) taken into free slots; an idle filter starts from `seed`
    /// (the joint estimate's pose) with no prior on the pose. `None` (the state unchanged) when
    /// the points do not fix a pose: fewer than 3 in front of the camera, or a singular system.
    pub fn update(
        &mut self,
        seed: &Pose,
        points: &[GoalPoint],
        known: &[(usize, Vector3<f64>)],
    ) -> Option<Updated> {
        let info = 1.0 / (self.params.sigma * self.params.sigma);
        if self.state.is_some_and(|s| opposed(&s, seed)) {
            return self.restart(seed, points, known);
        }
        let started = self.state.is_some();
        let mut state = self.state.unwrap_or_else(|| {
            let mut p = MatrixN::identity();
            // No prior on the pose: a large variance, whose information is negligible.
            for k in 0..6 {
                p[(k, k)] = 1e12;
            }
            p[(6, 6)] = SCALE_PRIOR * SCALE_PRIOR;
            State {
                pose: *seed,
                log_scale: 0.0,
                planes: [None; MAX_FILTER_PLANES],
                p,
            }
        });
        for (i, pi) in known {
            state.admit(*i, pi);
        }
        let n = state.dim();
        // Every point on a held plane and in front of the camera, linearised at the prediction
        // once: the memory's fading, the gate and the first iterate read it.
        self.linearised.clear();
        let view = View::of(&state.pose);
        for (index, g) in points.iter().enumerate() {
            if let Some(res) = state.residual(&view, g) {
                let w = info * g.weight;
                let innovation = Innovation::new(&state.p, &res, w);
                self.linearised.push(Linearised {
                    index,
                    res,
                    w,
                    nis: innovation.nis(&res.r, 1.0),
                    innovation,
                    kept: true,
                });
            }
        }
        let seen = self.linearised.len();
        let mut discounted = 0;
        if started {
            let s2 = fade(&mut state, &self.linearised);
            // The gate, at the prediction, against the innovation's covariance (none without a
            // prior); the iterates after it keep its choice. Then each plane's test over its
            // kept points ([`PlaneTest`]: the paper's reprojection test, against the filter's
            // own uncertainty, for a plane whose tracks have moved together, which its own
            // homography cannot show) scales up the noise of a plane beyond its bounds.
            let mut used = 0;
            let mut tests = [PlaneTest::default(); MAX_FILTER_PLANES];
            for l in &mut self.linearised {
                // Without fading, the one computed at the linearisation.
                let nis = if s2 == 1.0 {
                    l.nis
                } else {
                    l.innovation.nis(&l.res.r, s2)
                };
                let nis = nis.unwrap_or(f64::INFINITY);
                l.kept = nis <= GATE;
                if l.kept {
                    tests[l.res.slot()].add(l, nis);
                }
                used += usize::from(l.kept);
            }
            let scale = tests.map(|t| t.scale(&state.p));
            for l in self.linearised.iter_mut().filter(|l| l.kept) {
                l.w /= scale[l.res.slot()];
            }
            discounted = scale.iter().filter(|s| **s > 1.0).count();
            // A prediction half of whose points (on its planes, in front of the camera) the
            // gate refuses has lost the images (a wrong start, goal planes learned since): the
            // filter starts again from the seed.
            if 2 * used < seen {
                return self.restart(seed, points, known);
            }
        }
        let mut prior_information = MatrixN::zeros();
        Cholesky::new(&state.p, n)?.inverse_into(&mut prior_information);
        let mut delta = VectorN::zeros();
        let mut iterations = 0;
        let mut used = 0;
        let mut factor = None;
        let mut normal = Normal::default();
        while iterations < MAX_ITERATIONS {
            iterations += 1;
            // The posterior's normal equations: the prior's information and its pull back to
            // the prediction, then the points'.
            normal.start(&prior_information, &delta);
            if iterations == 1 {
                for l in self.linearised.iter().filter(|l| l.kept) {
                    normal.add(&l.res, l.w);
                }
            } else {
                let view = View::of(&state.pose);
                for l in self.linearised.iter().filter(|l| l.kept) {
                    if let Some(res) = state.residual(&view, &points[l.index]) {
                        normal.add(&res, l.w);
                    }
                }
            }
            used = normal.points;
            if used < 3 {
                return None;
            }
            let chol = Cholesky::new(&normal.a, n)?;
            let eps = chol.solve(&normal.b);
            let step: Vector6<f64> = eps.fixed_view::<6, 1>(0, 0).into();
            state.pose *= exp_se3(&Twist::from_array(step.into()));
            state.log_scale += eps[6];
            for (j, slot) in state.planes.iter_mut().enumerate() {
                if let Some((_, pi)) = slot {
                    *pi += eps.fixed_view::<3, 1>(7 + 3 * j, 0);
                }
            }
            delta += eps;
            factor = Some(chol);
            // eps^T (P^-1 + A) eps, the posterior's matrix times eps being the right-hand side.
            if eps.dot(&normal.b) < CONVERGED {
                break;
            }
        }
        let mut p = state.p;
        factor?.inverse_into(&mut p);
        // The drift moves every track at once: the pose that explains the tracks moves as one
        // image's estimate would under noise of `drift` (its increments are new each image, the
        // step's earlier images do not average them out): `(drift / sigma)^2` times the pose
        // covariance of this image's points alone, the planes known as well as they are now.
        let ratio = self.params.drift / self.params.sigma;
        if ratio > 0.0 {
            let single =
                one_image_pose_covariance(&normal.information(&prior_information, n), &p, &state)
                    .unwrap_or_else(|| p.fixed_view::<6, 6>(0, 0).into());
            self.drift_noise = single * (ratio * ratio);
            // Each track has drifted by `drift^2` a coordinate an image of the run so far, on
            // its own: the pose that explains them is off by what that noise, through this
            // image's geometry, moves a one-image estimate by.
            self.drift_offset = self.drift_noise * self.images as f64;
        }
        state.p = p;
        self.state = Some(state);
        Some(Updated {
            iterations,
            points: used,
            restarted: false,
            discounted,
        })
    }

    /// Starts again from `seed`: the prediction lost the images.
    fn restart(
        &mut self,
        seed: &Pose,
        points: &[GoalPoint],
        known: &[(usize, Vector3<f64>)],
    ) -> Option<Updated> {
        self.reset();
        self.update(seed, points, known).map(|u| Updated {
            restarted: true,
            ..u
        })
    }
}

/// The normal equations of an iterate, `(P^-1 + sum H^T W H) eps = sum H^T W r - P^-1 delta`,
/// over its points (the matrix's upper triangle, which the factorisation reads).
struct Normal {
    a: MatrixN,
    b: VectorN,
    points: usize,
}

impl Default for Normal {
    fn default() -> Self {
        Self {
            a: MatrixN::zeros(),
            b: VectorN::zeros(),
            points: 0,
        }
    }
}

impl Normal {
    /// Starts from the prior: its information and its pull `-P^-1 delta` at `delta` from the
    /// prediction.
    fn start(&mut self, prior_information: &MatrixN, delta: &VectorN) {
        self.a.copy_from(prior_information);
        self.b = -(prior_information * delta);
        self.points = 0;
    }

    /// Adds a point of residual `res` and information `w` to the upper triangle: it meets the
    /// pose and its plane, `H = [H_pose | along c^T]`.
    fn add(&mut self, res: &Residual, w: f64) {
        let h = &res.h_pose;
        let wh = h * w;
        let at = res.at;
        self.points += 1;
        let mut part = self.b.fixed_view_mut::<6, 1>(0, 0);
        part += wh.transpose() * res.r;
        let mut part = self.b.fixed_view_mut::<3, 1>(at, 0);
        part += res.c * (res.along.dot(&res.r) * w);
        for j in 0..6 {
            for i in 0..=j {
                self.a[(i, j)] += wh[(0, i)] * h[(0, j)] + wh[(1, i)] * h[(1, j)];
            }
        }
        let g = wh.transpose() * res.along;
        let mut block = self.a.fixed_view_mut::<6, 3>(0, at);
        block += g * res.c.transpose();
        let s = res.along.norm_squared() * w;
        for j in 0..3 {
            for i in 0..=j {
                self.a[(at + i, at + j)] += s * res.c[i] * res.c[j];
            }
        }
    }

    /// The points' information `sum H^T W H` over the leading `n` coordinates, whole (the
    /// upper triangle gathered, mirrored).
    fn information(&self, prior_information: &MatrixN, n: usize) -> MatrixN {
        let mut a = self.a - prior_information;
        for j in 0..n {
            for i in 0..j {
                a[(j, i)] = a[(i, j)];
            }
        }
        a
    }
}

/// The pose covariance one image's points give, `(A_pp - sum_j A_pj (A_jj + P_jj^-1)^-1
/// A_jp)^-1` from their information `a` (pose and plane blocks: a point meets the pose and its
/// plane only) with each held plane known to its covariance in `p`; `None` when singular.
fn one_image_pose_covariance(a: &MatrixN, p: &MatrixN, state: &State) -> Option<Matrix6<f64>> {
    let mut s: Matrix6<f64> = a.fixed_view::<6, 6>(0, 0).into();
    for j in 0..(state.dim() - 7) / 3 {
        let at = 7 + 3 * j;
        let plane_information = p.fixed_view::<3, 3>(at, at).into_owned().try_inverse()?;
        let a_jj = a.fixed_view::<3, 3>(at, at) + plane_information;
        let a_pj = a.fixed_view::<6, 3>(0, at);
        s -= a_pj * a_jj.try_inverse()? * a_pj.transpose();
    }
    s.try_inverse()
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

/// A plane's test against the prediction, over its kept points: their normalised innovation
/// squared, and their mean residual against its covariance, `H_mean P H_mean^T + sum (I / w) /
/// k^2` (the prediction's uncertainty is shared by the points and does not average out).
#[derive(Debug, Clone, Copy, Default)]
struct PlaneTest {
    nis: f64,
    points: usize,
    residual: Vector2<f64>,
    h_pose: Matrix2x6<f64>,
    h_plane: Matrix2x3<f64>,
    noise: f64,
    at: usize,
}

/// The 99.9% quantile of a chi-square of 2 degrees of freedom, `-2 ln 0.001`.
const MEAN_BOUND: f64 = 13.82;

impl PlaneTest {
    fn add(&mut self, l: &Linearised, nis: f64) {
        self.nis += nis;
        self.points += 1;
        self.residual += l.res.r;
        self.h_pose += l.res.h_pose;
        self.h_plane += l.res.along * l.res.c.transpose();
        self.noise += 1.0 / l.w;
        self.at = l.res.at;
    }

    /// The scale of the plane's noise: 1 when both statistics are within their 99.9% bounds,
    /// else the larger ratio of a statistic beyond to its mean (`nis / m`, `T / 2` of the mean
    /// residual's `T`); `p` the prediction's covariance (faded).
    fn scale(&self, p: &MatrixN) -> f64 {
        if self.points == 0 {
            return 1.0;
        }
        let k = self.points as f64;
        let m = 2.0 * k;
        let mut scale = if self.nis > bound(m) {
            self.nis / m
        } else {
            1.0
        };
        let (hp, hq) = (self.h_pose / k, self.h_plane / k);
        let pp = p.fixed_view::<6, 6>(0, 0);
        let pq = p.fixed_view::<6, 3>(0, self.at);
        let qq = p.fixed_view::<3, 3>(self.at, self.at);
        let cross = hp * pq * hq.transpose();
        let covariance = hp * pp * hp.transpose()
            + cross
            + cross.transpose()
            + hq * qq * hq.transpose()
            + Matrix2::identity() * (self.noise / (k * k));
        let mean = self.residual / k;
        if let Some(t) = covariance.try_inverse().map(|c| mean.dot(&(c * mean))) {
            if t > MEAN_BOUND {
                scale = scale.max(t / 2.0);
            }
        }
        scale
    }
}

/// The 99.9% bound of a chi-square of `m` degrees of freedom, `m + 3.1 sqrt(2 m)` (infinite at
/// `m = 0`).
fn bound(m: f64) -> f64 {
    if m > 0.0 {
        m + 3.1 * (2.0 * m).sqrt()
    } else {
        f64::INFINITY
    }
}

/// Fades the memory of a prediction its points disagree with: their normalised innovation
/// squared at the prediction (pose and plane uncertainty), `r^T (H P H^T + R)^-1 r`, is 2 a
/// point on average. The planes' ratios of theirs to their coordinates `m_i`, `rho_i`, say how
/// far the prediction is off as each plane sees it; when their median times all the
/// coordinates is above the 99.9% bound of a chi-square of as many, the pose's covariance is
/// scaled by that median (its cross terms by the square root). The median, so that one plane's
/// tracks moved together fade nothing (the planes' test then discounts that plane). Returns
/// the scale (1 without fading).
fn fade(state: &mut State, points: &[Linearised]) -> f64 {
    let mut tests = [(0.0f64, 0.0f64); MAX_FILTER_PLANES];
    for l in points {
        if let Some(nis) = l.nis {
            let test = &mut tests[l.res.slot()];
            (test.0, test.1) = (test.0 + nis, test.1 + 2.0);
        }
    }
    let mut ratios = [0.0f64; MAX_FILTER_PLANES];
    let mut planes = 0;
    for (nis, m) in tests.iter().filter(|(_, m)| *m > 0.0) {
        ratios[planes] = nis / m;
        planes += 1;
    }
    if planes == 0 {
        return 1.0;
    }
    let ratios = &mut ratios[..planes];
    ratios.sort_by(f64::total_cmp);
    let median = if planes % 2 == 1 {
        ratios[planes / 2]
    } else {
        0.5 * (ratios[planes / 2 - 1] + ratios[planes / 2])
    };
    let m: f64 = tests.iter().map(|t| t.1).sum();
    if median.is_nan() || median * m <= bound(m) {
        return 1.0;
    }
    let s2 = median;
    let s = s2.sqrt();
    let mut rows = state.p.fixed_view_mut::<6, N>(0, 0);
    rows *= s;
    let mut cols = state.p.fixed_view_mut::<N, 6>(0, 0);
    cols *= s;
    s2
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

    /// The point `X*` seen from `c*Tc`: `p = R^T (X* - t)`.
    fn in_current(pose: &Pose, goal: &Vector3<f64>) -> Vector3<f64> {
        pose.inverse_transform_vector(&(goal - pose.translation.vector))
    }

    fn random_twist(rng: &mut impl Rng, lin: f64, ang: f64) -> Twist {
        Twist::from_array(std::array::from_fn(|k| {
            rng.gen_range(-1.0..1.0) * if k < 3 { lin } else { ang }
        }))
    }

    /// Plane `c` of three of a goal view 1 m ahead, tilted about y: `-0.3 (c - 1) x + z = 1`.
    fn plane(c: usize) -> Vector3<f64> {
        Vector3::new(-0.3 * (c as f64 - 1.0), 0.0, 1.0)
    }

    /// Points on the three planes, with their plane.
    fn goal_points(rng: &mut impl Rng, n: usize) -> Vec<(Vector3<f64>, usize)> {
        (0..n)
            .map(|_| {
                let (x, y, c) = (
                    rng.gen_range(-0.4..0.4),
                    rng.gen_range(-0.3..0.3),
                    rng.gen_range(0..3),
                );
                (Vector3::new(x, y, 1.0 + 0.3 * (c as f64 - 1.0) * x), c)
            })
            .collect()
    }

    /// The features of `goals` seen from `truth`, each with `noise(k)` added (normalised).
    fn seen(
        truth: &Pose,
        goals: &[(Vector3<f64>, usize)],
        mut noise: impl FnMut(usize) -> Vector2<f64>,
    ) -> Vec<GoalPoint> {
        goals
            .iter()
            .enumerate()
            .filter_map(|(k, (g, c))| {
                let (u, _) = project(&in_current(truth, g))?;
                let m = u + noise(k);
                Some(GoalPoint {
                    current: Normalized::new(m.x, m.y),
                    ray: g / g.z,
                    plane: *c,
                    weight: 1.0,
                })
            })
            .collect()
    }

    #[test]
    fn the_measurement_jacobians_are_those_of_finite_differences() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        for _ in 0..200 {
            let pose = exp_se3(&random_twist(&mut rng, 0.3, 0.5));
            let (goal, c) = goal_points(&mut rng, 1)[0];
            let (pi, ray) = (plane(c), goal / goal.z);
            let Some(m) = measure(&View::of(&pose), &pi, &ray) else {
                continue;
            };
            let (u, h_pose, h_plane) = (m.u, m.h_pose, m.h_plane());
            let step = 1e-6;
            for k in 0..9 {
                let at = |s: f64| {
                    let mut d = [0.0; 9];
                    d[k] = step * s;
                    let moved =
                        pose * exp_se3(&Twist::from_array([d[0], d[1], d[2], d[3], d[4], d[5]]));
                    measure(
                        &View::of(&moved),
                        &(pi + Vector3::new(d[6], d[7], d[8])),
                        &ray,
                    )
                    .unwrap()
                    .u
                };
                let numeric = (at(1.0) - at(-1.0)) / (2.0 * step);
                let analytic = if k < 6 {
                    h_pose.column(k).into_owned()
                } else {
                    h_plane.column(k - 6).into_owned()
                };
                assert!(
                    (numeric - analytic).norm() < 1e-7 * (1.0 + u.norm()),
                    "column {k}: {numeric} vs {analytic}"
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

    /// From a poor seed and exact planes, noise-free points give back the pose; from planes
    /// 10% off, the pose and the planes come back together up to the one scale (`t` and
    /// `pi*` scaled inversely), within the pull of the planes' prior.
    #[test]
    fn a_noise_free_update_finds_the_pose_and_the_planes() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        for _ in 0..50 {
            let truth = exp_se3(&random_twist(&mut rng, 0.2, 0.3));
            let goals = goal_points(&mut rng, 60);
            let points = seen(&truth, &goals, |_| Vector2::zeros());
            let seed = truth * exp_se3(&random_twist(&mut rng, 0.03, 0.03));
            let params = FilterParams {
                sigma: 1e-3,
                drift: 0.0,
                twist_error: 0.0,
                start_images: 0,
            };
            let mut f = PoseFilter::new(params, 60);
            let exact: Vec<(usize, Vector3<f64>)> = (0..3).map(|c| (c, plane(c))).collect();
            let done = f.update(&seed, &points, &exact).unwrap();
            let (pose, _) = f.state().unwrap();
            let e = log_se3(&(pose.inverse() * truth)).norm();
            assert!(e < 1e-5, "{e} after {} iterations", done.iterations);
            let mut g = PoseFilter::new(params, 60);
            let off: Vec<(usize, Vector3<f64>)> = (0..3)
                .map(|c| (c, plane(c) * rng.gen_range(0.9..1.1)))
                .collect();
            g.update(&seed, &points, &off).unwrap();
            let (pose, _) = g.state().unwrap();
            let rotation = (pose.rotation.inverse() * truth.rotation).angle();
            let scale = pose.translation.vector.norm() / truth.translation.vector.norm();
            assert!(rotation < 1e-4, "{rotation}");
            assert!(pose.translation.vector.angle(&truth.translation.vector) < 1e-4);
            for c in 0..3 {
                let pi = g.plane(c).unwrap();
                // (The planes' prior pulls, and the update stops a thousandth of a standard
                // deviation short: a part in 1e3 of the plane.)
                assert!(
                    (pi * scale - plane(c)).norm() < 1e-3,
                    "plane {c}: {pi} at scale {scale}"
                );
            }
        }
    }

    /// One plane's tracks sliding together (a patch whose tracker drifts: a common offset
    /// growing by 0.8 sigma an image, which its own homography cannot show) are found off the
    /// prediction and discounted, the other planes' hardly ever (in at most 2% of the images):
    /// over 40 runs of 30 images of a moving camera, the pose's NEES against the truth stays
    /// below the 99.9% bound of its chi-square (22.46) in at least 90% of the images after the
    /// 5th (96%; 76% with the points' statistic alone, without their mean's; 18% taking the
    /// plane at face value; from the 5th image on the gate also refuses its points one by one).
    #[test]
    fn a_plane_whose_tracks_slide_together_is_discounted() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let sigma = 5e-4;
        let params = FilterParams {
            sigma,
            drift: 0.0,
            twist_error: 0.0,
            start_images: 0,
        };
        let exact: Vec<(usize, Vector3<f64>)> = (0..3).map(|c| (c, plane(c))).collect();
        let (mut within, mut count, mut others_discounted, mut found) = (0, 0, 0, 0);
        for _ in 0..40 {
            let goals = goal_points(&mut rng, 90);
            let mut truth = exp_se3(&random_twist(&mut rng, 0.2, 0.3));
            let mut f = PoseFilter::new(params, 90);
            let direction = Vector2::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0));
            let slide = direction.normalize() * (0.8 * sigma);
            for step in 0..30 {
                let noise: Vec<Vector2<f64>> = goals
                    .iter()
                    .map(|(_, c)| {
                        let white = Vector2::new(
                            StandardNormal.sample(&mut rng),
                            StandardNormal.sample(&mut rng),
                        ) * sigma;
                        white
                            + if *c == 2 {
                                slide * step as f64
                            } else {
                                Vector2::zeros()
                            }
                    })
                    .collect();
                let points = seen(&truth, &goals, |k| noise[k]);
                let seed = f.state().map_or(truth, |(pose, _)| pose);
                let done = f.update(&seed, &points, &exact).unwrap();
                if step >= 5 {
                    let (pose, p) = f.metric().unwrap();
                    within += usize::from(nees(&pose, &p, &truth).unwrap() < 22.46);
                    count += 1;
                    found += usize::from(done.discounted == 1);
                    others_discounted += usize::from(done.discounted > 1);
                }
                let xi = random_twist(&mut rng, 0.05, 0.1);
                truth *= exp_se3(&(xi * 0.04));
                f.predict(&xi, 0.04);
            }
        }
        let share = within as f64 / count as f64;
        eprintln!(
            "sliding plane: {share:.3} within, found in {found} of {count}, others {others_discounted}"
        );
        assert!(share >= 0.9, "{share}");
        assert!(
            others_discounted * 50 <= count,
            "{others_discounted} of {count}"
        );
    }

    /// Points of planes the filter does not hold (no goal plane known, or no slot left) are
    /// neither used nor counted against the prediction: a filter holding one plane of three
    /// follows a moving camera without starting again.
    #[test]
    fn the_points_of_planes_not_held_do_not_lose_the_prediction() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(6);
        let goals = goal_points(&mut rng, 90);
        let mut truth = exp_se3(&random_twist(&mut rng, 0.2, 0.3));
        let params = FilterParams {
            sigma: 5e-4,
            drift: 0.0,
            twist_error: 0.0,
            start_images: 0,
        };
        let mut f = PoseFilter::new(params, 90);
        let held = [(1, plane(1))];
        for step in 0..20 {
            let noise = |_| {
                Vector2::new(
                    StandardNormal.sample(&mut rng),
                    StandardNormal.sample(&mut rng),
                ) * 5e-4
            };
            let points = seen(&truth, &goals, noise);
            let done = f.update(&truth, &points, &held).unwrap();
            assert!(!done.restarted, "step {step}");
            assert!(
                done.points < points.len() / 2,
                "only plane 1's points are used"
            );
            let xi = random_twist(&mut rng, 0.05, 0.1);
            truth *= exp_se3(&(xi * 0.04));
            f.predict(&xi, 0.04);
        }
    }

    /// Over many runs of noisy measurements of a camera moved by known twists (metres), planes
    /// started from a draw of their prior, the metric pose's error is as large as its
    /// covariance says ([`PoseFilter::metric`]: the run's scale learned from the motion): the
    /// mean NEES is 6 (the pose's dimension) within 17% (6.96: a prior of 25% on the planes is
    /// not linear), and at least 90% of the steps lie in the central 95% interval of the
    /// chi-square of 6 degrees of freedom, [1.237, 14.449]; with drifting tracks (the process
    /// noise and offset of the module doc), within 15% (5.31) and at least 90%.
    #[test]
    fn its_covariance_is_that_of_its_error() {
        for (drift, mean_within, share_at_least) in [(0.0, 0.17, 0.90), (2e-4, 0.15, 0.90)] {
            let mut rng = rand::rngs::StdRng::seed_from_u64(4);
            let sigma = 5e-4;
            let (mut sum, mut inside, mut count) = (0.0, 0, 0);
            for _ in 0..300 {
                let goals = goal_points(&mut rng, 60);
                let mut truth = exp_se3(&random_twist(&mut rng, 0.2, 0.3));
                let mut bias = vec![Vector2::zeros(); goals.len()];
                let mut f = PoseFilter::new(
                    FilterParams {
                        sigma,
                        drift,
                        twist_error: 0.0,
                        start_images: 0,
                    },
                    60,
                );
                let start: Vec<(usize, Vector3<f64>)> = (0..3)
                    .map(|c| {
                        let pi = plane(c);
                        let e: Vector3<f64> =
                            Vector3::from_fn(|_, _| StandardNormal.sample(&mut rng));
                        (c, pi + e * (PLANE_PRIOR * pi.norm()))
                    })
                    .collect();
                let mut seed = truth;
                for step in 0..12 {
                    for b in bias.iter_mut() {
                        *b += Vector2::new(
                            StandardNormal.sample(&mut rng),
                            StandardNormal.sample(&mut rng),
                        ) * drift;
                    }
                    let noise: Vec<Vector2<f64>> = (0..goals.len())
                        .map(|k| {
                            bias[k]
                                + Vector2::new(
                                    StandardNormal.sample(&mut rng),
                                    StandardNormal.sample(&mut rng),
                                ) * sigma
                        })
                        .collect();
                    let points = seen(&truth, &goals, |k| noise[k]);
                    f.image();
                    f.update(&seed, &points, &start).unwrap();
                    let (pose, p) = f.metric().unwrap();
                    if step > 0 {
                        let e = nees(&pose, &p, &truth).unwrap();
                        sum += e;
                        inside += (1.237..=14.449).contains(&e) as usize;
                        count += 1;
                    }
                    seed = f.state().unwrap().0;
                    let xi = random_twist(&mut rng, 0.05, 0.1);
                    truth *= exp_se3(&(xi * 0.04));
                    f.predict(&xi, 0.04);
                }
            }
            let mean = sum / count as f64;
            let share = inside as f64 / count as f64;
            eprintln!("drift {drift}: mean NEES {mean:.3}, {share:.3} inside");
            assert!(
                (mean / 6.0 - 1.0).abs() < mean_within,
                "drift {drift}: mean NEES {mean}"
            );
            assert!(share >= share_at_least, "drift {drift}: {share} inside");
        }
    }
}
