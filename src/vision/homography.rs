//! Per-plane homography estimation: Hartley-normalised DLT, metric normalisation and sign, and
//! reprojection errors.
//!
//! Direction: `H` maps the CURRENT view to the GOAL view, `(Z*/Z) p* = H p` (paper eq. 2),
//! `H = R + t n^T / d` with `(R, t) = C*TC` and `n^T P = d` the plane in the current frame.

use nalgebra::{Matrix3, Point2, SMatrix, SymmetricEigen, Vector3};

/// Hartley's conditioning: translate the centroid to the origin, scale the mean distance to
/// sqrt(2). Returns `T` with `T p` conditioned.
fn conditioning(points: &[Point2<f64>]) -> Option<Matrix3<f64>> {
    let n = points.len() as f64;
    let c = points
        .iter()
        .fold(nalgebra::Vector2::zeros(), |a, p| a + p.coords)
        / n;
    let mean = points.iter().map(|p| (p.coords - c).norm()).sum::<f64>() / n;
    if !(mean > 1e-12 && mean.is_finite()) {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / mean;
    Some(Matrix3::new(
        s,
        0.0,
        -s * c.x,
        0.0,
        s,
        -s * c.y,
        0.0,
        0.0,
        1.0,
    ))
}

/// The DLT estimate of `H` with `goal_i ~ H cur_i` (normalised coordinates, 4+ points), scaled
/// and signed by [`normalize`]. `None` for degenerate input (fewer than 4 points, coincident or
/// collinear points, non-finite values).
pub fn estimate(cur: &[Point2<f64>], goal: &[Point2<f64>]) -> Option<Matrix3<f64>> {
    if cur.len() < 4 || cur.len() != goal.len() {
        return None;
    }
    let (t1, t2) = (conditioning(cur)?, conditioning(goal)?);
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (p, q) in cur.iter().zip(goal) {
        let a = t1 * Vector3::new(p.x, p.y, 1.0);
        let b = t2 * Vector3::new(q.x, q.y, 1.0);
        // b x (H a) = 0: two independent rows of the cross product.
        let r1 = [
            0.0,
            0.0,
            0.0,
            -a.x,
            -a.y,
            -a.z,
            b.y * a.x,
            b.y * a.y,
            b.y * a.z,
        ];
        let r2 = [
            a.x,
            a.y,
            a.z,
            0.0,
            0.0,
            0.0,
            -b.x * a.x,
            -b.x * a.y,
            -b.x * a.z,
        ];
        for r in [r1, r2] {
            let v = SMatrix::<f64, 9, 1>::from_row_slice(&r);
            ata += v * v.transpose();
        }
    }
    if !ata.iter().all(|x| x.is_finite()) {
        return None;
    }
    let eig = SymmetricEigen::new(ata);
    let (i_min, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .fold((0, f64::MAX), |b, (i, &v)| if v < b.1 { (i, v) } else { b });
    // The null space must be one-dimensional: the second smallest eigenvalue clearly above it.
    let mut sorted: [f64; 9] = eig.eigenvalues.as_slice().try_into().ok()?;
    sorted.sort_by(f64::total_cmp);
    if sorted[1] <= 1e-12 * sorted[8].max(1e-300) {
        return None;
    }
    let h = eig.eigenvectors.column(i_min);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let h = t2.try_inverse()? * hn * t1;
    normalize(&h, cur, goal)
}

/// Metric normalisation and sign (DESIGN.md): divide by the middle singular value (exactly 1
/// for `R + t n^T/d`), then make `p*^T H p > 0` summed over the plane's points.
pub fn normalize(
    h: &Matrix3<f64>,
    cur: &[Point2<f64>],
    goal: &[Point2<f64>],
) -> Option<Matrix3<f64>> {
    let s = singular_values(h);
    if !(s[1] > 0.0 && s[1].is_finite()) {
        return None;
    }
    let mut h = h / s[1];
    let side: f64 = cur
        .iter()
        .zip(goal)
        .map(|(p, q)| Vector3::new(q.x, q.y, 1.0).dot(&(h * Vector3::new(p.x, p.y, 1.0))))
        .sum();
    if side < 0.0 {
        h = -h;
    }
    Some(h)
}

/// Sorted singular values `sigma_1 >= sigma_2 >= sigma_3`.
pub fn singular_values(h: &Matrix3<f64>) -> [f64; 3] {
    let sv = h.singular_values();
    let mut s = [sv[0], sv[1], sv[2]];
    s.sort_by(|a, b| b.total_cmp(a));
    s
}

/// The scale-free determinant `sigma_1 sigma_2 sigma_3 / sigma_1^3` (DESIGN.md): 1 for a pure
/// rotation, tending to 0 when the camera centre nears the plane or sees it edge-on.
pub fn scale_free_det(h: &Matrix3<f64>) -> f64 {
    let [s1, s2, s3] = singular_values(h);
    h.determinant().signum() * s2 * s3 / (s1 * s1)
}

/// The paper's reprojection error (section 3.1): `sum_k | p*_k/|p*_k| - H p_k/|H p_k| |`.
pub fn reprojection_error(h: &Matrix3<f64>, cur: &[Point2<f64>], goal: &[Point2<f64>]) -> f64 {
    cur.iter()
        .zip(goal)
        .map(|(p, q)| {
            let a = Vector3::new(q.x, q.y, 1.0).normalize();
            let b = (h * Vector3::new(p.x, p.y, 1.0)).normalize();
            (a - b).norm()
        })
        .sum()
}

/// RMS transfer error in goal-image pixels, `|K (H p)/(H p)_3 - K p*|`, with focal lengths
/// `(fx, fy)`.
pub fn rms_transfer_px(
    h: &Matrix3<f64>,
    cur: &[Point2<f64>],
    goal: &[Point2<f64>],
    fx: f64,
    fy: f64,
) -> f64 {
    let sum: f64 = cur
        .iter()
        .zip(goal)
        .map(|(p, q)| transfer_px(h, p, q, fx, fy).powi(2))
        .sum();
    (sum / cur.len().max(1) as f64).sqrt()
}

/// Transfer error of one correspondence in goal-image pixels.
pub fn transfer_px(h: &Matrix3<f64>, p: &Point2<f64>, q: &Point2<f64>, fx: f64, fy: f64) -> f64 {
    let m = h * Vector3::new(p.x, p.y, 1.0);
    if m.z.abs() < 1e-300 {
        return f64::INFINITY;
    }
    let (dx, dy) = (m.x / m.z - q.x, m.y / m.z - q.y);
    ((dx * fx).powi(2) + (dy * fy).powi(2)).sqrt()
}

/// Robust estimate: fit, then refit up to three times on the correspondences whose transfer
/// error is below `max(threshold_px, 3 * 1.4826 * MAD)`, keeping at least 4. Survives a
/// minority of grossly drifting features. `inliers` is a reusable buffer of flags.
pub fn estimate_robust(
    cur: &[Point2<f64>],
    goal: &[Point2<f64>],
    fx: f64,
    fy: f64,
    threshold_px: f64,
    scratch: &mut RobustScratch,
) -> Option<Matrix3<f64>> {
    let mut h = estimate(cur, goal)?;
    for _ in 0..3 {
        scratch.errors.clear();
        scratch.errors.extend(
            cur.iter()
                .zip(goal)
                .map(|(p, q)| transfer_px(&h, p, q, fx, fy)),
        );
        scratch.sorted.clear();
        scratch.sorted.extend_from_slice(&scratch.errors);
        scratch.sorted.sort_by(f64::total_cmp);
        let median = scratch.sorted[scratch.sorted.len() / 2];
        scratch
            .sorted
            .iter_mut()
            .for_each(|e| *e = (*e - median).abs());
        scratch.sorted.sort_by(f64::total_cmp);
        let mad = scratch.sorted[scratch.sorted.len() / 2];
        let cut = threshold_px.max(median + 3.0 * 1.4826 * mad);
        scratch.cur.clear();
        scratch.goal.clear();
        for ((p, q), e) in cur.iter().zip(goal).zip(&scratch.errors) {
            if *e <= cut {
                scratch.cur.push(*p);
                scratch.goal.push(*q);
            }
        }
        if scratch.cur.len() == cur.len() || scratch.cur.len() < 4 {
            break;
        }
        h = estimate(&scratch.cur, &scratch.goal)?;
    }
    Some(h)
}

/// Reusable buffers of [`estimate_robust`].
#[derive(Debug, Clone, Default)]
pub struct RobustScratch {
    errors: Vec<f64>,
    sorted: Vec<f64>,
    cur: Vec<Point2<f64>>,
    goal: Vec<Point2<f64>>,
}

/// Ratio `sigma_5 / sigma_1` of the 9 x k matrix of stacked `vec(H_i)` (0 for fewer than 5):
/// the rank-4 property of homographies between one pair of views (paper section 3) makes it 0
/// for exact homographies.
pub fn rank4_residual(hs: &[Matrix3<f64>]) -> f64 {
    if hs.len() < 5 {
        return 0.0;
    }
    let m = nalgebra::DMatrix::from_fn(9, hs.len(), |r, c| hs[c][(r / 3, r % 3)]);
    let mut s: Vec<f64> = m.singular_values().iter().copied().collect();
    s.sort_by(|a, b| b.total_cmp(a));
    s[4] / s[0]
}
