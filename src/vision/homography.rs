//! Per-plane homography estimation: Hartley-normalised DLT, metric normalisation and sign, and
//! reprojection errors.
//!
//! Direction: `H` maps the CURRENT view to the GOAL view, `(Z*/Z) p* = H p` (paper eq. 2),
//! `H = R + t n^T / d` with `(R, t) = C*TC` and `n^T P = d` the plane in the current frame.

use super::gram::Gram;
use super::nullspace::Triangle;
use crate::geometry::Normalized;
use nalgebra::{Matrix3, SVector, Vector2, Vector3};

/// A plane's homography from the current view to the goal view, `(Z*/Z) p* = H p`, metrically
/// normalised (middle singular value 1, so that `H = R + t n^T / d` exactly) and signed
/// (`p*^T H p > 0` summed over the plane's points: the points in front of both cameras).
///
/// Built only by [`normalize`] (from any matrix proportional to one: a DLT's) and
/// [`Homography::from_motion`] (from a motion, normalised by construction); the fusion, the
/// joint refinement and the weights take this type, so no raw DLT matrix reaches them. It
/// reads as the matrix. `H_res`, a weighted sum of these, is a plain matrix
/// ([`Estimate::h`](super::Estimate::h)): it is not itself normalised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homography(Matrix3<f64>);

impl Homography {
    /// `H = R + (t/d) n^T` of a motion (`R = c*Rc`, `t/d`, `n` the plane's unit normal in the
    /// current frame): its middle singular value is 1 for any `R`, `t` and `n`
    /// (Malis and Vargas), so it needs no scaling.
    pub fn from_motion(m: &super::Motion) -> Self {
        Self::rigid(&m.r, &m.t_over_d, &m.n)
    }

    /// `H = R + a b^T` for a rotation `R` and any vectors `a`, `b` (`t/d` and `n`, or the joint
    /// estimate's `t^` and `m_i = |t| n_i / d_i`): normalised for the same reason.
    pub fn rigid(r: &Matrix3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> Self {
        Self(r + a * b.transpose())
    }

    /// The matrix.
    pub fn matrix(&self) -> &Matrix3<f64> {
        &self.0
    }
}

impl std::ops::Deref for Homography {
    type Target = Matrix3<f64>;
    fn deref(&self) -> &Matrix3<f64> {
        &self.0
    }
}

/// Hartley's conditioning: translate the centroid `c` to the origin, scale the mean distance
/// to sqrt(2) by `s`, so that `T p = (s (p - c), 1)`.
#[derive(Debug, Clone, Copy)]
struct Conditioning {
    c: Vector2<f64>,
    s: f64,
}

impl Conditioning {
    fn of(points: &[Normalized]) -> Option<Self> {
        let n = points.len() as f64;
        let c = points.iter().fold(Vector2::zeros(), |a, p| a + p.coords) / n;
        let mean = points.iter().map(|p| (p.coords - c).norm()).sum::<f64>() / n;
        if !(mean > 1e-12 && mean.is_finite()) {
            return None;
        }
        Some(Self {
            c,
            s: std::f64::consts::SQRT_2 / mean,
        })
    }

    /// `(x, y)` of `T p` (its third coordinate is 1).
    fn apply(&self, p: &Normalized) -> Vector2<f64> {
        (p.coords - self.c) * self.s
    }

    fn matrix(&self) -> Matrix3<f64> {
        let (s, c) = (self.s, self.c);
        Matrix3::new(s, 0.0, -s * c.x, 0.0, s, -s * c.y, 0.0, 0.0, 1.0)
    }

    fn inverse(&self) -> Matrix3<f64> {
        let (s, c) = (self.s, self.c);
        Matrix3::new(1.0 / s, 0.0, c.x, 0.0, 1.0 / s, c.y, 0.0, 0.0, 1.0)
    }
}

/// The DLT estimate of `H` with `goal_i ~ H cur_i` (normalised coordinates, 4+ points), scaled
/// and signed by [`normalize`]: `h` minimises `|A h|` over unit vectors (`A` the
/// Hartley-conditioned design matrix), the smallest eigenvector of `A^T A`. The fast path is
/// inverse iteration on the Gram matrix
/// ([`Blocks::smallest_eigenvector`](super::gram::Blocks::smallest_eigenvector)),
/// taken only when its own error bound vouches for 1e-10; otherwise (thin strips, near-collinear
/// points: an ill-conditioned Gram matrix) the SVD of `A` itself ([`nullspace`](super::nullspace)).
/// `None` when the data do not determine `H`: fewer than 4 points, non-finite values, or a
/// second smallest singular value of `A` below [`DETERMINED`] of the largest (coincident or
/// collinear points).
pub fn estimate(cur: &[Normalized], goal: &[Normalized]) -> Option<Homography> {
    estimate_fit(cur, goal).map(|f| f.h)
}

/// A plane's homography with its scale-free determinant (from the same singular values).
#[derive(Debug, Clone, Copy)]
pub struct Fit {
    /// `H`, normalised and signed by [`normalize`].
    pub h: Homography,
    /// [`scale_free_det`] of `h`.
    pub det: f64,
}

/// [`estimate`] with the scale-free determinant of the result.
pub fn estimate_fit(cur: &[Normalized], goal: &[Normalized]) -> Option<Fit> {
    if cur.len() < 4 || cur.len() != goal.len() {
        return None;
    }
    let (t1, t2) = (Conditioning::of(cur)?, Conditioning::of(goal)?);
    // Each conditioned correspondence `a = T1 p`, `b = T2 q` gives the two rows of
    // `b x (H a) = 0`, `[a^T, 0, -b_x a^T]` and `[0, a^T, -b_y a^T]` (up to sign).
    let mut m = Gram::default();
    for (p, q) in cur.iter().zip(goal) {
        let (a, b) = (t1.apply(p), t2.apply(q));
        m.add(&Vector3::new(a.x, a.y, 1.0), b.x, b.y);
    }
    if !m.is_finite() {
        return None;
    }
    let h = match m.blocks().smallest_eigenvector() {
        Some(h) => h,
        None => svd_null_vector(cur, goal, &t1, &t2)?,
    };
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let h = t2.inverse() * hn * t1.matrix();
    let (h, sigma1) = normalize_scaled(&h, cur, goal)?;
    Some(Fit {
        h,
        det: h.0.determinant() / (sigma1 * sigma1 * sigma1),
    })
}

/// Below this ratio of `A`'s second smallest to largest singular value the DLT's null vector is
/// not determined (its rounding error alone would exceed 1e-8): [`estimate`] answers `None`.
pub const DETERMINED: f64 = 1e-8;

/// The DLT's null vector from the SVD of the conditioned design matrix (rows of
/// `b x (H a) = 0`), `None` when it is not determined ([`DETERMINED`]).
fn svd_null_vector(
    cur: &[Normalized],
    goal: &[Normalized],
    t1: &Conditioning,
    t2: &Conditioning,
) -> Option<SVector<f64, 9>> {
    let mut tri = Triangle::<9>::default();
    for (p, q) in cur.iter().zip(goal) {
        let (a, b) = (t1.apply(p), t2.apply(q));
        tri.add_row(&[a.x, a.y, 1.0, 0.0, 0.0, 0.0, -b.x * a.x, -b.x * a.y, -b.x]);
        tri.add_row(&[0.0, 0.0, 0.0, a.x, a.y, 1.0, -b.y * a.x, -b.y * a.y, -b.y]);
    }
    let n = tri.null_vector()?;
    (n.second > DETERMINED * n.largest).then_some(n.v)
}

/// Metric normalisation and sign (docs/conventions.md, "Planes and homographies"): divide by the middle singular value (exactly 1
/// for `R + t n^T/d`), then make `p*^T H p > 0` summed over the plane's points. `None` when
/// that singular value is 0 or not finite.
pub fn normalize(h: &Matrix3<f64>, cur: &[Normalized], goal: &[Normalized]) -> Option<Homography> {
    normalize_scaled(h, cur, goal).map(|(h, _)| h)
}

/// [`normalize`], with the largest singular value of the result, `sigma_1 / sigma_2`.
fn normalize_scaled(
    h: &Matrix3<f64>,
    cur: &[Normalized],
    goal: &[Normalized],
) -> Option<(Homography, f64)> {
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
    Some((Homography(h), s[0] / s[1]))
}

/// Sorted singular values `sigma_1 >= sigma_2 >= sigma_3`: `sigma_1^2`, `sigma_2^2` are the
/// two largest eigenvalues of `H^T H` (Jacobi), `sigma_3 = |det H| / (sigma_1 sigma_2)`
/// (relative accuracy even when `sigma_3` is tiny).
pub fn singular_values(h: &Matrix3<f64>) -> [f64; 3] {
    if !h.iter().all(|x| x.is_finite()) {
        return [f64::NAN; 3];
    }
    let [l1, l2, _] = super::sym3::eigenvalues(&(h.transpose() * h));
    let (s1, s2) = (l1.max(0.0).sqrt(), l2.max(0.0).sqrt());
    let s3 = if s1 * s2 > 0.0 {
        (h.determinant().abs() / (s1 * s2)).min(s2)
    } else {
        0.0
    };
    [s1, s2, s3]
}

/// The scale-free determinant `sigma_1 sigma_2 sigma_3 / sigma_1^3 = det(H) / sigma_1^3`
/// (docs/conventions.md), signed: 1 for a pure rotation, tending to 0 when the camera centre nears the
/// plane or sees it edge-on.
pub fn scale_free_det(h: &Matrix3<f64>) -> f64 {
    let s1 = singular_values(h)[0];
    h.determinant() / (s1 * s1 * s1)
}

/// The paper's reprojection error (section 3.1): `sum_k | p*_k/|p*_k| - H p_k/|H p_k| |`.
pub fn reprojection_error(h: &Matrix3<f64>, cur: &[Normalized], goal: &[Normalized]) -> f64 {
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
    cur: &[Normalized],
    goal: &[Normalized],
    fx: f64,
    fy: f64,
) -> f64 {
    let sum: f64 = cur
        .iter()
        .zip(goal)
        .map(|(p, q)| squared_transfer_px(h, p, q, fx, fy))
        .sum();
    (sum / cur.len().max(1) as f64).sqrt()
}

/// Transfer error of one correspondence in goal-image pixels.
pub fn transfer_px(h: &Matrix3<f64>, p: &Normalized, q: &Normalized, fx: f64, fy: f64) -> f64 {
    squared_transfer_px(h, p, q, fx, fy).sqrt()
}

/// The square of [`transfer_px`].
fn squared_transfer_px(h: &Matrix3<f64>, p: &Normalized, q: &Normalized, fx: f64, fy: f64) -> f64 {
    let m = h * Vector3::new(p.x, p.y, 1.0);
    if m.z.abs() < 1e-300 {
        return f64::INFINITY;
    }
    let (dx, dy) = (m.x / m.z - q.x, m.y / m.z - q.y);
    (dx * fx).powi(2) + (dy * fy).powi(2)
}

/// Robust estimate: fit, then refit up to three times on the correspondences whose transfer
/// error is below `max(threshold_px, median + 3 * 1.4826 * MAD)`, keeping at least 4. Survives
/// a minority of grossly drifting features. Afterwards [`RobustScratch::inliers`] flags the
/// correspondences within that cut of the returned fit (all of them when fewer than 4 are).
pub fn estimate_robust(
    cur: &[Normalized],
    goal: &[Normalized],
    fx: f64,
    fy: f64,
    threshold_px: f64,
    scratch: &mut RobustScratch,
) -> Option<Fit> {
    let mut fit = estimate_fit(cur, goal)?;
    for _ in 0..3 {
        let cut = scratch.cut(&fit.h, cur, goal, (fx, fy), threshold_px);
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
        fit = estimate_fit(&scratch.cur, &scratch.goal)?;
    }
    let cut = scratch.cut(&fit.h, cur, goal, (fx, fy), threshold_px);
    scratch.inliers.clear();
    scratch
        .inliers
        .extend(scratch.errors.iter().map(|e| *e <= cut));
    if scratch.inliers.iter().filter(|&&i| i).count() < 4 {
        scratch.inliers.fill(true);
    }
    Some(fit)
}

/// Reusable buffers of [`estimate_robust`].
#[derive(Debug, Clone, Default)]
pub struct RobustScratch {
    errors: Vec<f64>,
    sorted: Vec<f64>,
    cur: Vec<Normalized>,
    goal: Vec<Normalized>,
    inliers: Vec<bool>,
}

impl RobustScratch {
    /// The transfer errors of `h` on the correspondences into `errors`, and their inlier cut
    /// `max(threshold_px, median + 3 * 1.4826 * MAD)`, pixels (`f`: the focal lengths).
    fn cut(
        &mut self,
        h: &Matrix3<f64>,
        cur: &[Normalized],
        goal: &[Normalized],
        f: (f64, f64),
        threshold_px: f64,
    ) -> f64 {
        self.errors.clear();
        self.errors.extend(
            cur.iter()
                .zip(goal)
                .map(|(p, q)| transfer_px(h, p, q, f.0, f.1)),
        );
        self.sorted.clear();
        self.sorted.extend_from_slice(&self.errors);
        self.sorted.sort_by(f64::total_cmp);
        let median = self.sorted[self.sorted.len() / 2];
        self.sorted
            .iter_mut()
            .for_each(|e| *e = (*e - median).abs());
        self.sorted.sort_by(f64::total_cmp);
        let mad = self.sorted[self.sorted.len() / 2];
        threshold_px.max(median + 3.0 * 1.4826 * mad)
    }

    /// Per correspondence of the last [`estimate_robust`], whether it is an inlier of its fit.
    pub fn inliers(&self) -> &[bool] {
        &self.inliers
    }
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
