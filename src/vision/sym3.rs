//! Eigen-decomposition of symmetric 3 x 3 matrices in closed form: the per-step 3 x 3
//! problems (singular values of homographies, the translation direction, the rotation's
//! missing row) at a fraction of the cost of an iterative solver, with its accuracy.
//!
//! The trigonometric solution of the characteristic cubic (Smith 1961) is accurate for an
//! isolated eigenvalue but loses half the digits of two nearly equal ones (`acos` near +-1).
//! So only the most isolated eigenvalue is taken from it, its eigenvector from the cross
//! products of the rows of `A - l I`, and the other two from the exact 2 x 2 problem on the
//! orthogonal complement: every eigenvalue to about `1e-16 |A|`, vectors orthonormal.

use nalgebra::{Matrix3, Vector3};

/// Eigenvalues `l1 >= l2 >= l3` of the symmetric `a` and their unit eigenvectors (columns,
/// same order). Non-finite input gives non-finite output.
pub fn eigen(a: &Matrix3<f64>) -> ([f64; 3], Matrix3<f64>) {
    let Some(split) = reduce(a) else {
        // A multiple of the identity.
        return ([a.trace() / 3.0; 3], Matrix3::identity());
    };
    let (mean, radius) = split.pair();
    let angle = 0.5 * (2.0 * split.b12).atan2(split.b11 - split.b22);
    let (c, s) = (angle.cos(), angle.sin());
    let (u, w) = (split.u, split.w);
    let hi = u * c + w * s;
    let lo = w * c - u * s;
    let mut pairs = [
        (split.l_iso, split.v),
        (mean + radius, hi),
        (mean - radius, lo),
    ];
    pairs.sort_unstable_by(|x, y| y.0.total_cmp(&x.0));
    (
        pairs.map(|(l, _)| l),
        Matrix3::from_columns(&pairs.map(|(_, v)| v)),
    )
}

/// The eigenvalues of [`eigen`] alone, the same bits, without the rotation that gives the
/// vectors of the 2 x 2 problem.
pub fn eigenvalues(a: &Matrix3<f64>) -> [f64; 3] {
    let Some(split) = reduce(a) else {
        return [a.trace() / 3.0; 3];
    };
    let (mean, radius) = split.pair();
    let mut values = [split.l_iso, mean + radius, mean - radius];
    values.sort_unstable_by(|x, y| y.total_cmp(x));
    values
}

/// A symmetric matrix split into its most isolated eigenpair `(l_iso, v)` and, on the plane
/// `(u, w)` orthogonal to `v`, the 2 x 2 problem `[[b11, b12], [b12, b22]]`.
struct Split {
    l_iso: f64,
    v: Vector3<f64>,
    u: Vector3<f64>,
    w: Vector3<f64>,
    b11: f64,
    b12: f64,
    b22: f64,
}

impl Split {
    /// The eigenvalues of the 2 x 2 problem as `mean +- radius`.
    fn pair(&self) -> (f64, f64) {
        (
            0.5 * (self.b11 + self.b22),
            (0.5 * (self.b11 - self.b22)).hypot(self.b12),
        )
    }
}

/// The split of `a`, `None` for a multiple of the identity.
fn reduce(a: &Matrix3<f64>) -> Option<Split> {
    let q = a.trace() / 3.0;
    let off = a[(0, 1)].powi(2) + a[(0, 2)].powi(2) + a[(1, 2)].powi(2);
    let diag = (a[(0, 0)] - q).powi(2) + (a[(1, 1)] - q).powi(2) + (a[(2, 2)] - q).powi(2);
    let p = ((diag + 2.0 * off) / 6.0).sqrt();
    if p == 0.0 {
        return None;
    }
    // B = (A - q I) / p has eigenvalues 2 cos(phi + 2 pi k / 3), phi = acos(det B / 2) / 3
    // in [0, pi/3]: below pi/6 the largest is the isolated one, above it the smallest.
    let b = (a - Matrix3::identity() * q) / p;
    let phi = (b.determinant() / 2.0).clamp(-1.0, 1.0).acos() / 3.0;
    let isolated_is_largest = phi < std::f64::consts::PI / 6.0;
    let shift = if isolated_is_largest {
        0.0
    } else {
        2.0 * std::f64::consts::FRAC_PI_3
    };
    let l = q + 2.0 * p * (phi + shift).cos();
    let v = isolated_vector(a, l);
    // An orthonormal basis (u, w) of the plane orthogonal to v, and A on it.
    let axis = if v.x.abs() < 0.6 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = v.cross(&axis).normalize();
    let w = v.cross(&u);
    let (au, aw) = (a * u, a * w);
    Some(Split {
        l_iso: v.dot(&(a * v)),
        v,
        u,
        w,
        b11: u.dot(&au),
        b12: u.dot(&aw),
        b22: w.dot(&aw),
    })
}

/// The unit eigenvector of the isolated eigenvalue `l`: the rows of `a - l I` span the plane
/// orthogonal to it, so it is their largest cross product (the best conditioned pair).
fn isolated_vector(a: &Matrix3<f64>, l: f64) -> Vector3<f64> {
    let m = a - Matrix3::identity() * l;
    let (r0, r1, r2): (Vector3<f64>, Vector3<f64>, Vector3<f64>) = (
        m.row(0).transpose(),
        m.row(1).transpose(),
        m.row(2).transpose(),
    );
    let crosses = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)];
    let best = crosses
        .into_iter()
        .max_by(|x, y| x.norm_squared().total_cmp(&y.norm_squared()))
        .expect("three crosses");
    best.normalize()
}

/// The unit eigenvector of the smallest eigenvalue.
pub fn smallest_eigenvector(a: &Matrix3<f64>) -> Vector3<f64> {
    eigen(a).1.column(2).into_owned()
}
