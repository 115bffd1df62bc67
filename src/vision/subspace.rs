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
use nalgebra::{Matrix3, Point2, SymmetricEigen, Vector3};

/// The shared motion of weighted homographies `(H_i, lambda_i)` whose weighted sum is `h_res`;
/// `points` (current view) fixes the sign of the normal. `None` when the planes do not
/// determine the translation direction (one plane, parallel planes, no translation).
pub fn joint_motion(
    planes: &[(Matrix3<f64>, f64)],
    h_res: &Matrix3<f64>,
    points: &[Point2<f64>],
) -> Option<Motion> {
    let mut scatter = Matrix3::zeros();
    let mut count = 0;
    for (h, l) in planes.iter().filter(|(_, l)| *l > 0.0) {
        let d = h - h_res;
        scatter += d * d.transpose() * *l;
        count += 1;
    }
    if count < 2 {
        return None;
    }
    let eig = SymmetricEigen::new(scatter);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let (e1, e2) = (eig.eigenvalues[order[0]], eig.eigenvalues[order[1]]);
    // Rank one, clearly above rounding: the spread of the normals shows the translation.
    if e1.is_nan() || e1 <= 1e-18 * h_res.norm_squared() || e2 > 0.05 * e1 {
        return None;
    }
    let t_hat: Vector3<f64> = eig.eigenvectors.column(order[0]).into_owned();
    let a = (Matrix3::identity() - t_hat * t_hat.transpose()) * h_res;
    let ata = SymmetricEigen::new(a.transpose() * a);
    let k = (0..3).min_by(|&x, &y| ata.eigenvalues[x].total_cmp(&ata.eigenvalues[y]))?;
    let mut r_row: Vector3<f64> = ata.eigenvectors.column(k).into_owned();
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

/// Most planes refined jointly (the heaviest are kept).
pub const MAX_JOINT_PLANES: usize = 8;

/// Joint maximum-likelihood refinement of `(R, t^, m_1..m_k)` over the correspondences of all
/// planes, `H_i = R + t^ m_i^T`, minimising `sum_i lambda_i sum_k |pi(H_i p_k) - p*_k|^2` by
/// Gauss-Newton (analytic Jacobian; at most five iterations, fewer once the cost stops
/// falling). The normal equations are block-arrowhead: the 5 shared parameters (rotation,
/// translation direction) against one independent 3 x 3 block per plane, so they are solved
/// through the Schur complement on the shared block, in fixed-size stack matrices. This is the
/// estimate that uses every plane's evidence on the shared motion; decomposing `H_res` alone
/// only averages the planes' noise. `planes` gives each plane's range in the correspondences
/// `(cur, goal)` and its weight; `m` its `m_i = |t| n_i / d_i` (initial guess in, refined
/// out). Returns the refined `(R, t^)`. At most [`MAX_JOINT_PLANES`] planes.
pub fn refine(
    r: &Matrix3<f64>,
    t_hat: &Vector3<f64>,
    planes: &[(std::ops::Range<usize>, f64)],
    (cur, goal): (&[Point2<f64>], &[Point2<f64>]),
    m: &mut [Vector3<f64>],
) -> (Matrix3<f64>, Vector3<f64>) {
    use nalgebra::{Matrix5, Matrix5x3, Vector5};
    let k = planes.len().min(MAX_JOINT_PLANES).min(m.len());
    let (mut r, mut t) = (*r, t_hat.normalize());
    let cost = |r: &Matrix3<f64>, t: &Vector3<f64>, m: &[Vector3<f64>]| -> f64 {
        let mut c = 0.0;
        for (i, (range, weight)) in planes.iter().enumerate().take(k) {
            let h = r + t * m[i].transpose();
            for (a, b) in cur[range.clone()].iter().zip(&goal[range.clone()]) {
                let y = h * Vector3::new(a.x, a.y, 1.0);
                c += weight * ((y.x / y.z - b.x).powi(2) + (y.y / y.z - b.y).powi(2));
            }
        }
        c
    };
    let mut current = cost(&r, &t, m);
    for _ in 0..5 {
        // Tangent basis of the unit sphere at t.
        let seed = if t.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let b1 = t.cross(&seed).normalize();
        let b2 = t.cross(&b1);
        let mut a = Matrix5::<f64>::zeros();
        let mut g = Vector5::<f64>::zeros();
        let mut bs = [Matrix5x3::<f64>::zeros(); MAX_JOINT_PLANES];
        let mut cs = [Matrix3::<f64>::zeros(); MAX_JOINT_PLANES];
        let mut gs = [Vector3::<f64>::zeros(); MAX_JOINT_PLANES];
        for (i, (range, weight)) in planes.iter().enumerate().take(k) {
            let h = r + t * m[i].transpose();
            for (p, q) in cur[range.clone()].iter().zip(&goal[range.clone()]) {
                let pv = Vector3::new(p.x, p.y, 1.0);
                let y = h * pv;
                if y.z.abs() < 1e-12 {
                    continue;
                }
                let res = nalgebra::Vector2::new(y.x / y.z - q.x, y.y / y.z - q.y);
                let dpi = nalgebra::Matrix2x3::new(
                    1.0 / y.z,
                    0.0,
                    -y.x / (y.z * y.z),
                    0.0,
                    1.0 / y.z,
                    -y.y / (y.z * y.z),
                );
                let mp = m[i].dot(&pv);
                // Jacobian of the residual: shared [theta(3), t(2)] and this plane's m_i(3).
                let j_theta = dpi * (-r * crate::geometry::skew(&pv));
                let j_t = dpi * nalgebra::Matrix3x2::from_columns(&[b1 * mp, b2 * mp]);
                let j_m = dpi * (t * pv.transpose());
                let mut j_s = nalgebra::Matrix2x5::<f64>::zeros();
                j_s.fixed_view_mut::<2, 3>(0, 0).copy_from(&j_theta);
                j_s.fixed_view_mut::<2, 2>(0, 3).copy_from(&j_t);
                a += j_s.transpose() * j_s * *weight;
                g += j_s.transpose() * res * *weight;
                bs[i] += j_s.transpose() * j_m * *weight;
                cs[i] += j_m.transpose() * j_m * *weight;
                gs[i] += j_m.transpose() * res * *weight;
            }
        }
        let trace = a.trace() + cs[..k].iter().map(|c| c.trace()).sum::<f64>();
        let damping = 1e-9 * trace / (5 + 3 * k) as f64;
        a += Matrix5::identity() * damping;
        // Schur complement: (A - sum B_i C_i^-1 B_i^T) ds = g - sum B_i C_i^-1 g_i.
        let mut schur = a;
        let mut rhs = g;
        let mut inverses = [Matrix3::<f64>::zeros(); MAX_JOINT_PLANES];
        let mut singular = false;
        for i in 0..k {
            match (cs[i] + Matrix3::identity() * damping).try_inverse() {
                Some(ci) => {
                    inverses[i] = ci;
                    schur -= bs[i] * ci * bs[i].transpose();
                    rhs -= bs[i] * (ci * gs[i]);
                }
                None => singular = true,
            }
        }
        let Some(chol) = (!singular).then(|| schur.cholesky()).flatten() else {
            break;
        };
        let ds = -chol.solve(&rhs);
        let r_new = r * *nalgebra::Rotation3::new(Vector3::new(ds[0], ds[1], ds[2])).matrix();
        let t_new = (t + b1 * ds[3] + b2 * ds[4]).normalize();
        let mut m_new = [Vector3::<f64>::zeros(); MAX_JOINT_PLANES];
        for i in 0..k {
            m_new[i] = m[i] - inverses[i] * (gs[i] + bs[i].transpose() * ds);
        }
        let next = cost(&r_new, &t_new, &m_new[..k]);
        if next >= current {
            break;
        }
        let falling = next < current * (1.0 - 1e-9);
        m[..k].copy_from_slice(&m_new[..k]);
        (r, t, current) = (r_new, t_new, next);
        if !falling {
            break;
        }
    }
    (r, t)
}
