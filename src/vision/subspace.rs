//! Motion from several plane homographies at once, through their shared structure (the
//! rank-4 subspace of section 3): every `H_i = R + t m_i^T` with the same `R` and `t`.
//!
//! - `H_i - H_res = t (m_i - m_res)^T` are rank one with the common left factor `t`, so the
//!   direction of `t` is the top eigenvector of `sum lambda_i (H_i - H_res)(H_i - H_res)^T`;
//! - with `P = I - t^ t^^T`, `P H_i = P R` for every plane: `A = P H_res` is `R` without its
//!   row along `t^`, and that row `r = R^T t^` is the unit null vector of `A`
//!   (`A r = R R^T t^ - t^ = 0`), so `R = A + t^ r^T` (sign of `r` from `det R = +1`);
//! - the fused homography then decomposes uniquely: `H_res - R = t' n^T` with
//!   `n = (H_res - R)^T t^ / |.|`, `t' = t^ |(H_res - R)^T t^|`, the sign of `(t^, n)` from
//!   visibility.
//!
//! Unlike decomposing `H_res` alone, the rotation's accuracy comes from the spread of the
//! planes' normals, not from the virtual plane's slant (a near-frontal virtual plane seen in a
//! narrow field of view confuses rotation and translation). Needs two planes with distinct
//! normals and a translation above the noise: `None` otherwise.

use super::decomposition::Motion;
use super::gram::{contract_inner, contract_kron, Blocks, Gram};
use super::Homography;
use super::MIN_WEIGHT;
use crate::geometry::Normalized;
use nalgebra::{Matrix2, Matrix3, Matrix3x2, SMatrix, SVector, Vector2, Vector3};

/// The shared motion of weighted homographies `(H_i, lambda_i)` whose weighted sum is `h_res`
/// (planes with `lambda_i` below [`MIN_WEIGHT`] ignored);
/// `points` (current view) fixes the sign of the normal. `None` when the planes do not
/// determine the translation direction (one plane, parallel planes, no translation).
pub fn joint_motion(
    planes: &[(Homography, f64)],
    h_res: &Matrix3<f64>,
    points: &[Normalized],
) -> Option<Motion> {
    let mut scatter = Matrix3::zeros();
    let mut count = 0;
    for (h, l) in planes.iter().filter(|(_, l)| *l >= MIN_WEIGHT) {
        let d = **h - h_res;
        scatter += d * d.transpose() * *l;
        count += 1;
    }
    if count < 2 {
        return None;
    }
    let ([e1, e2, _], vectors) = super::sym3::eigen(&scatter);
    // Rank one, clearly above rounding: the spread of the normals shows the translation.
    if e1.is_nan() || e1 <= 1e-18 * h_res.norm_squared() || e2 > 0.05 * e1 {
        return None;
    }
    let t_hat: Vector3<f64> = vectors.column(0).into_owned();
    let a = (Matrix3::identity() - t_hat * t_hat.transpose()) * h_res;
    let mut r_row = super::sym3::smallest_eigenvector(&(a.transpose() * a));
    let mut r = a + t_hat * r_row.transpose();
    if r.determinant() < 0.0 {
        r_row = -r_row;
        r = a + t_hat * r_row.transpose();
    }
    // Nearest rotation (removes the noise left in A).
    let svd = r.svd(true, true);
    let mut r = svd.u? * svd.v_t?;
    if r.determinant() < 0.0 {
        r = -r;
    }
    let u = (h_res - r).transpose() * t_hat;
    let len = u.norm();
    if len.is_nan() || len <= 0.0 {
        return None;
    }
    let mut n = u / len;
    let mut t = t_hat * len;
    let front: f64 = points
        .iter()
        .map(|p| n.dot(&Vector3::new(p.x, p.y, 1.0)))
        .sum();
    if front < 0.0 {
        n = -n;
        t = -t;
    }
    Some(Motion { r, t_over_d: t, n })
}

/// [`refine`] stops when an iteration lowers the cost by less than this fraction. The cost is
/// about `n sigma^2` for `n` residuals of standard deviation `sigma`, so a decrease `f c`
/// means the parameters moved by about `sqrt(f n)` standard deviations: 0.14 for
/// `f = 1e-4` and 200 residuals, inside the estimate's own uncertainty.
const STOP_DECREASE: f64 = 1e-4;

/// Most linear solves of one [`refine`] (accepted steps and retries with more damping).
pub const MAX_SOLVES: usize = 20;

/// Most planes refined jointly (the heaviest are kept).
pub const MAX_JOINT_PLANES: usize = 8;

/// `vec(H)`: the rows of `H` stacked, `h[3r + c] = H[(r, c)]`.
fn vec9(h: &Matrix3<f64>) -> SVector<f64, 9> {
    SVector::<f64, 9>::from_fn(|k, _| h[(k / 3, k % 3)])
}

/// One plane's reprojection cost `sum_k |pi(H p_k) - q_k|^2` as its Gauss-Newton model around
/// the plane's own estimate `H0`: with `J_k = d pi(H p_k) / d vec(H)` at `H0` (2 x 9) and the
/// residuals `e_k`, `cost(H) ~ |e + J d|^2 = c0 + 2 g^T d + d^T F d`, `d = vec(H) - vec(H0)`,
/// `F = sum J_k^T J_k`, `g = sum J_k^T e_k`. With `y = H0 p_k`, `(u, v) = pi(y)`, the rows of
/// `J_k` are `[a^T, 0, -u a^T]`, `[0, a^T, -v a^T]`, `a = p_k / y_z`: `F` is a [`Gram`] matrix. One
/// pass over the points per step, after which the joint refinement costs the same for 10 or
/// 10,000 points. The scale of `H` is a gauge (`J_k vec(H0) = 0`), as in the exact cost.
#[derive(Debug, Clone, Copy)]
pub struct PlaneModel {
    h0: SVector<f64, 9>,
    c0: f64,
    f: Blocks,
    g: SVector<f64, 9>,
    weight: f64,
    /// Correspondences in the model.
    points: usize,
}

impl PlaneModel {
    /// The model of the correspondences `(cur, goal)` (normalised, `goal ~ H cur`) around `h0`,
    /// weighted by `weight`.
    pub fn new(h0: &Homography, cur: &[Normalized], goal: &[Normalized], weight: f64) -> Self {
        let mut f = Gram::default();
        let (mut g0, mut g1, mut g2) = (Vector3::zeros(), Vector3::zeros(), Vector3::zeros());
        let mut c0 = 0.0;
        let mut points = 0;
        for (p, q) in cur.iter().zip(goal) {
            let pv = Vector3::new(p.x, p.y, 1.0);
            let y = h0.matrix() * pv;
            if y.z.abs() < 1e-12 {
                continue;
            }
            let a = pv / y.z;
            let (u, v) = (y.x / y.z, y.y / y.z);
            let e = (u - q.x, v - q.y);
            c0 += e.0 * e.0 + e.1 * e.1;
            points += 1;
            f.add(&a, u, v);
            g0 += a * e.0;
            g1 += a * e.1;
            g2 -= a * (u * e.0 + v * e.1);
        }
        let mut g = SVector::<f64, 9>::zeros();
        g.fixed_rows_mut::<3>(0).copy_from(&g0);
        g.fixed_rows_mut::<3>(3).copy_from(&g1);
        g.fixed_rows_mut::<3>(6).copy_from(&g2);
        Self {
            h0: vec9(h0),
            c0,
            f: f.blocks(),
            g,
            weight,
            points,
        }
    }

    /// The plane's `m = (H0 - R)^T t^` for a motion `(R, t^)`: the least-squares `m` of
    /// `H0 = R + t^ m^T` (the initial guess of [`refine`]).
    pub fn plane_vector(&self, r: &Matrix3<f64>, t_hat: &Vector3<f64>) -> Vector3<f64> {
        let h0 = Matrix3::from_fn(|i, j| self.h0[3 * i + j]);
        (h0 - r).transpose() * t_hat
    }

    /// The `m` of least modelled cost for a motion `(R, t^)`: with `d0 = vec(R) - vec(H0)` and
    /// `K = d vec(t^ m^T) / d m = t^ (x) I`, the cost is quadratic in `m` and least at
    /// `m = -(K^T F K)^-1 K^T (g + F d0)` (a 3 x 3 solve; the algebraic
    /// [`PlaneModel::plane_vector`] when that system is singular).
    pub fn best_plane_vector(&self, r: &Matrix3<f64>, t_hat: &Vector3<f64>) -> Vector3<f64> {
        let d0 = vec9(r) - self.h0;
        let c = self.f.kron_quadratic(t_hat);
        let rhs = contract_kron(t_hat, &(self.g + self.f.mul(&d0)));
        match c.try_inverse() {
            Some(ci) => -(ci * rhs),
            None => self.plane_vector(r, t_hat),
        }
    }

    /// The cost of the plane's own estimate `H0` (weighted): about the least any motion can
    /// give this plane, as its own homography fits it best.
    pub fn fit_cost(&self) -> f64 {
        self.weight * self.c0
    }

    /// The residual degrees of freedom of the plane's own fit: `2 n - 8` for `n`
    /// correspondences (two residuals each, eight parameters of `H`), at least 1.
    pub fn fit_dof(&self) -> usize {
        (2 * self.points).saturating_sub(8).max(1)
    }

    /// The modelled cost of `H`, `|e + J d|^2` (weighted): never negative.
    fn cost(&self, h: &Matrix3<f64>) -> f64 {
        self.cost_and_product(h).0
    }

    /// [`PlaneModel::cost`] and the product `F d` it is made of, `d = vec(H) - vec(H0)`
    /// (the model's gradient at `H` is `g + F d`).
    fn cost_and_product(&self, h: &Matrix3<f64>) -> (f64, SVector<f64, 9>) {
        let d = vec9(h) - self.h0;
        let fd = self.f.mul(&d);
        let cost = self.weight * (self.c0 + 2.0 * self.g.dot(&d) + d.dot(&fd));
        (cost, fd)
    }
}

/// How far above the planes' own fits a joint cost may lie in the basin of the true motion:
/// with Gaussian pixel noise of variance `s^2` (per normalised coordinate), each plane's own fit
/// costs `s^2 chi^2(2 n_i - 8)` and the joint fit of `k` planes, `5 + 3k` parameters instead
/// of `8k`, costs `s^2 chi^2(5k - 5)` more. The excess is accepted up to its mean plus
/// [`BASIN_SIGMAS`] standard deviations, `s^2 (5k - 5 + z sqrt(2 (5k - 5)))`, with `s^2`
/// estimated from the own fits (their cost over their degrees of freedom). A wrong
/// decomposition, or a local minimum of the translation direction tens of degrees off, costs
/// more (a converged local minimum of four planes of 25 points at 0.5 px: 37% above the own
/// fits, against this bound's 26%).
pub fn basin_bound(planes: &[PlaneModel]) -> f64 {
    let floor: f64 = planes.iter().map(PlaneModel::fit_cost).sum();
    let dof: usize = planes.iter().map(PlaneModel::fit_dof).sum();
    let excess = (5 * planes.len()).saturating_sub(5) as f64;
    let s2 = floor / dof as f64;
    floor + s2 * (excess + BASIN_SIGMAS * (2.0 * excess).sqrt())
}

/// Standard deviations of the joint fit's excess cost accepted by [`basin_bound`].
pub const BASIN_SIGMAS: f64 = 4.0;

/// The modelled cost of the motion `(R, t^)` with each plane's
/// [`PlaneModel::best_plane_vector`]: how good a starting point of [`refine`] it is.
pub fn start_cost(planes: &[PlaneModel], r: &Matrix3<f64>, t_hat: &Vector3<f64>) -> f64 {
    planes
        .iter()
        .map(|p| p.cost(&(r + t_hat * p.best_plane_vector(r, t_hat).transpose())))
        .sum()
}

/// Joint maximum-likelihood refinement of `(R, t^, m_1..m_k)` over all planes,
/// `H_i = R + t^ m_i^T`, minimising `sum_i lambda_i cost_i(H_i)` with each plane's cost
/// through its [`PlaneModel`] (the reprojection errors `sum_k |pi(H_i p_k) - p*_k|^2`
/// linearised at the plane's own estimate: exact to second order in the correction, which is
/// at the noise level). Levenberg-Marquardt: Gauss-Newton steps, and a step that would raise
/// the cost is retried with ten times the damping (`mu tr / n` added to the diagonal) until it
/// lowers it; the damping falls tenfold after each accepted step. It stops once a step changes
/// the cost by less than [`STOP_DECREASE`] (up or down: a minimum to rounding), after
/// [`MAX_SOLVES`] solves, or when no damping below `1e4` lowers the cost. The
/// normal equations are block-arrowhead: the 5 shared parameters (rotation, translation
/// direction) against one independent 3 x 3 block per plane, so they are solved through the
/// Schur complement on the shared block, in fixed-size stack matrices. This is the estimate
/// that uses every plane's evidence on the shared motion; decomposing `H_res` alone only
/// averages the planes' noise. `m` holds each plane's `m_i = |t| n_i / d_i` (initial guess in,
/// refined out). Returns the refined `(R, t^)` and its modelled cost. At most
/// [`MAX_JOINT_PLANES`] planes.
pub fn refine(
    r: &Matrix3<f64>,
    t_hat: &Vector3<f64>,
    planes: &[PlaneModel],
    m: &mut [Vector3<f64>],
) -> (Matrix3<f64>, Vector3<f64>, f64) {
    use nalgebra::{Matrix5, Matrix5x3, Vector5};
    let k = planes.len().min(MAX_JOINT_PLANES).min(m.len());
    let (mut r, mut t) = (*r, t_hat.normalize());
    // The cost of `(R, t^, m_i)` and each plane's `F d`, from which the next iteration's
    // gradients follow.
    let cost = |r: &Matrix3<f64>,
                t: &Vector3<f64>,
                m: &[Vector3<f64>],
                fd: &mut [SVector<f64, 9>; MAX_JOINT_PLANES]|
     -> f64 {
        let mut sum = 0.0;
        for ((p, mi), fd) in planes[..k].iter().zip(m).zip(fd.iter_mut()) {
            let (c, product) = p.cost_and_product(&(r + t * mi.transpose()));
            sum += c;
            *fd = product;
        }
        sum
    };
    let mut fd = [SVector::<f64, 9>::zeros(); MAX_JOINT_PLANES];
    let mut current = cost(&r, &t, m, &mut fd);
    let mut mu = 0.0;
    let mut solves = 0;
    'steps: while solves < MAX_SOLVES {
        // Tangent basis of the unit sphere at t.
        let seed = if t.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let b1 = t.cross(&seed).normalize();
        let b2 = t.cross(&b1);
        // d vec(H_i) / d(theta, t, m_i): rotation R exp([theta]x) ~ R (I + [theta]x), shared.
        let mut j_theta = SMatrix::<f64, 9, 3>::zeros();
        for j in 0..3 {
            let dr = r * crate::geometry::skew(&Vector3::ith(j, 1.0));
            j_theta.set_column(j, &vec9(&dr));
        }
        // The normal equations in blocks, with J_s = [J_theta | J_tau_i] the shared columns and
        // J_m = t (x) I the plane's own: J_theta is the same for every plane, so its blocks
        // come from the weighted sums of the planes' F, gradients and F J_tau_i, once.
        let tangent = Matrix3x2::from_columns(&[b1, b2]);
        let mut f_sum = Blocks::default();
        let mut grad_sum = SVector::<f64, 9>::zeros();
        let mut f_tau_sum = SMatrix::<f64, 9, 2>::zeros();
        let mut a_tau = Matrix2::<f64>::zeros();
        let mut g_tau = Vector2::<f64>::zeros();
        let mut bs = [Matrix5x3::<f64>::zeros(); MAX_JOINT_PLANES];
        let mut cs = [Matrix3::<f64>::zeros(); MAX_JOINT_PLANES];
        let mut gs = [Vector3::<f64>::zeros(); MAX_JOINT_PLANES];
        for (i, plane) in planes.iter().enumerate().take(k) {
            let w = plane.weight;
            let grad = plane.g + fd[i];
            // F J through the structure of the columns: the tangent ones are rank one
            // (vec(b m^T)) and d vec(H) / d m = t (x) I.
            let f_tau = plane.f.mul_outer(&tangent, &m[i]);
            let f_m = plane.f.mul_kron(&t);
            f_sum.add_scaled(&plane.f, w);
            grad_sum += grad * w;
            f_tau_sum += f_tau * w;
            // The tangent rows: vec(b m^T)^T X = b^T (I (x) m)^T X.
            a_tau += tangent.transpose() * contract_inner(&m[i], &f_tau) * w;
            g_tau += tangent.transpose() * contract_inner(&m[i], &grad) * w;
            let mut b = Matrix5x3::<f64>::zeros();
            b.fixed_rows_mut::<3>(0)
                .copy_from(&(j_theta.transpose() * f_m));
            b.fixed_rows_mut::<2>(3)
                .copy_from(&(tangent.transpose() * contract_inner(&m[i], &f_m)));
            bs[i] = b * w;
            cs[i] = contract_kron(&t, &f_m) * w;
            gs[i] = contract_kron(&t, &grad) * w;
        }
        let mut a = Matrix5::<f64>::zeros();
        a.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(j_theta.transpose() * f_sum.mul(&j_theta)));
        let a_cross = j_theta.transpose() * f_tau_sum;
        a.fixed_view_mut::<3, 2>(0, 3).copy_from(&a_cross);
        a.fixed_view_mut::<2, 3>(3, 0)
            .copy_from(&a_cross.transpose());
        a.fixed_view_mut::<2, 2>(3, 3).copy_from(&a_tau);
        let mut g = Vector5::<f64>::zeros();
        g.fixed_rows_mut::<3>(0)
            .copy_from(&(j_theta.transpose() * grad_sum));
        g.fixed_rows_mut::<2>(3).copy_from(&g_tau);
        let trace = a.trace() + cs[..k].iter().map(|c| c.trace()).sum::<f64>();
        let scale = trace / (5 + 3 * k) as f64;
        // Damped solves at this point until one lowers the cost.
        loop {
            solves += 1;
            let damping = scale * (1e-9 + mu);
            let step = solve_arrowhead(&a, &g, &bs[..k], &cs[..k], &gs[..k], damping);
            let lowered = step.map(|ds| {
                let r_new =
                    r * *nalgebra::Rotation3::new(Vector3::new(ds[0], ds[1], ds[2])).matrix();
                let t_new = (t + b1 * ds[3] + b2 * ds[4]).normalize();
                // Variable projection: each m_i, linear in the model, is solved exactly for the
                // new (R, t^) (no worse than the linearised step's own m_i + dm_i).
                let mut m_new = [Vector3::<f64>::zeros(); MAX_JOINT_PLANES];
                for (mi, p) in m_new.iter_mut().zip(&planes[..k]) {
                    *mi = p.best_plane_vector(&r_new, &t_new);
                }
                let mut fd_new = [SVector::<f64, 9>::zeros(); MAX_JOINT_PLANES];
                let next = cost(&r_new, &t_new, &m_new[..k], &mut fd_new);
                (r_new, t_new, m_new, fd_new, next)
            });
            let lowered = match lowered {
                Some(x) if x.4 < current => Some(x),
                // At the minimum: the step is at rounding level and the cost does not move.
                Some(x) if x.4 <= current * (1.0 + STOP_DECREASE) => break 'steps,
                _ => None,
            };
            match lowered {
                Some((r_new, t_new, m_new, fd_new, next)) => {
                    let falling = next < current * (1.0 - STOP_DECREASE);
                    m[..k].copy_from_slice(&m_new[..k]);
                    fd = fd_new;
                    (r, t, current) = (r_new, t_new, next);
                    mu = if mu <= 1e-6 { 0.0 } else { mu / 10.0 };
                    if !falling {
                        break 'steps;
                    }
                    continue 'steps;
                }
                None => {
                    mu = if mu == 0.0 { 1e-4 } else { mu * 10.0 };
                    if mu > 1e4 || solves >= MAX_SOLVES {
                        break 'steps;
                    }
                }
            }
        }
    }
    (r, t, current)
}

/// Most seeds of [`refine_best`]: the step's initial motion, the previous step's estimate,
/// and up to two visible solutions of each plane.
pub const MAX_SEEDS: usize = 2 + 2 * MAX_JOINT_PLANES;

/// How many seeds [`refine_best`] refines.
pub const REFINED_SEEDS: usize = 2;

/// Two seeds closer than this (rotation angle in radians plus translation-direction chord,
/// either sign of `t^`: about 3 degrees) lie in one basin of the cost: only the better one is
/// refined. The basins that matter are those of the other decompositions, tens of degrees
/// away.
const SAME_SEED: f64 = 0.05;

/// The refinement that reaches the lowest cost from several seeds `(R, t^)`: the
/// [`REFINED_SEEDS`] distinct seeds of lowest [`start_cost`] are refined by [`refine`] and the
/// lowest final cost is kept (a single Gauss-Newton descent can end in the basin of a wrong
/// decomposition or at a saddle of the seed it was given). `m` receives the winner's `m_i`.
/// Returns `(R, t^, cost)`, `None` without a seed.
pub fn refine_best(
    seeds: &[(Matrix3<f64>, Vector3<f64>)],
    planes: &[PlaneModel],
    m: &mut [Vector3<f64>],
) -> Option<(Matrix3<f64>, Vector3<f64>, f64)> {
    refine_ranked(seeds, planes, 0..REFINED_SEEDS, m)
}

/// [`refine_best`] over the distinct seeds of the given ranks by [`start_cost`] (`0..2`: the two
/// most promising; `2..MAX_SEEDS`: every other one, when those two ended in a wrong basin).
/// `None` when no seed has those ranks.
pub fn refine_ranked(
    seeds: &[(Matrix3<f64>, Vector3<f64>)],
    planes: &[PlaneModel],
    ranks: std::ops::Range<usize>,
    m: &mut [Vector3<f64>],
) -> Option<(Matrix3<f64>, Vector3<f64>, f64)> {
    let k = planes.len().min(MAX_JOINT_PLANES).min(m.len());
    let n = seeds.len().min(MAX_SEEDS);
    let mut costs = [f64::INFINITY; MAX_SEEDS];
    for (c, (r, t)) in costs.iter_mut().zip(&seeds[..n]) {
        *c = start_cost(&planes[..k], r, t);
        if !c.is_finite() {
            *c = f64::INFINITY;
        }
    }
    let mut order: [usize; MAX_SEEDS] = std::array::from_fn(|i| i);
    order[..n].sort_by(|&a, &b| costs[a].total_cmp(&costs[b]));
    let distance = |a: usize, b: usize| {
        let ((ra, ta), (rb, tb)) = (&seeds[a], &seeds[b]);
        let angle = crate::geometry::rotation_angle(&(ra.transpose() * rb));
        angle + (ta - tb).norm().min((ta + tb).norm())
    };
    let mut chosen = [0usize; MAX_SEEDS];
    let mut count = 0;
    for &i in &order[..n] {
        if count == ranks.end {
            break;
        }
        if costs[i].is_finite() && chosen[..count].iter().all(|&j| distance(i, j) > SAME_SEED) {
            chosen[count] = i;
            count += 1;
        }
    }
    if count == 0 && n > 0 {
        // No finite starting cost: the first seed is refined all the same.
        count = 1;
    }
    let mut best: Option<(Matrix3<f64>, Vector3<f64>, f64)> = None;
    let mut best_m = [Vector3::<f64>::zeros(); MAX_JOINT_PLANES];
    for &i in chosen[..count].iter().skip(ranks.start) {
        let (r, t) = &seeds[i];
        let mut mi = [Vector3::<f64>::zeros(); MAX_JOINT_PLANES];
        for (x, p) in mi.iter_mut().zip(&planes[..k]) {
            *x = p.best_plane_vector(r, t);
        }
        let refined = refine(r, t, &planes[..k], &mut mi[..k]);
        if best.is_none_or(|b| refined.2 < b.2) {
            best = Some(refined);
            best_m = mi;
        }
    }
    if best.is_some() {
        m[..k].copy_from_slice(&best_m[..k]);
    }
    best
}

/// [`refine_ranked`] of `seeds`, kept in `best` (with its `m_i` in `m`) when its cost is lower
/// than the one `best` holds.
#[allow(clippy::type_complexity)]
pub fn refine_keep_best(
    seeds: &[(Matrix3<f64>, Vector3<f64>)],
    planes: &[PlaneModel],
    ranks: std::ops::Range<usize>,
    best: &mut Option<(Matrix3<f64>, Vector3<f64>, f64)>,
    m: &mut [Vector3<f64>],
) {
    let k = planes.len().min(MAX_JOINT_PLANES).min(m.len());
    let mut mi = [Vector3::<f64>::zeros(); MAX_JOINT_PLANES];
    if let Some(found) = refine_ranked(seeds, planes, ranks, &mut mi[..k]) {
        if best.is_none_or(|b| found.2 < b.2) {
            *best = Some(found);
            m[..k].copy_from_slice(&mi[..k]);
        }
    }
}

/// The shared part `ds` of the damped block-arrowhead solve of [`refine`],
/// `[[A, B_i], [B_i^T, C_i]] [ds; dm_i] = -[g; g_i]` with `damping` on every diagonal entry,
/// through the Schur complement `(A - sum B_i C_i^-1 B_i^T) ds = -(g - sum B_i C_i^-1 g_i)`
/// (the planes' own `dm_i` are not needed: [`refine`] solves each `m_i` exactly afterwards).
/// `None` when a block is singular.
fn solve_arrowhead(
    a: &nalgebra::Matrix5<f64>,
    g: &nalgebra::Vector5<f64>,
    bs: &[nalgebra::Matrix5x3<f64>],
    cs: &[Matrix3<f64>],
    gs: &[Vector3<f64>],
    damping: f64,
) -> Option<nalgebra::Vector5<f64>> {
    let mut schur = a + nalgebra::Matrix5::identity() * damping;
    let mut rhs = *g;
    for ((b, c), gi) in bs.iter().zip(cs).zip(gs) {
        let ci = (c + Matrix3::identity() * damping).try_inverse()?;
        schur -= b * ci * b.transpose();
        rhs -= b * (ci * gi);
    }
    Some(-schur.cholesky()?.solve(&rhs))
}
