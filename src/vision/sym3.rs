//! Eigen-decomposition of symmetric 3 x 3 matrices by cyclic Jacobi rotations: the per-step
//! 3 x 3 problems (singular values of homographies, the translation direction, the rotation's
//! missing row) at a fraction of the cost of a general iterative solver, with its accuracy
//! (eigenvalues to about `1e-16 |A|` even when they are nearly equal, orthonormal vectors).

use nalgebra::{Matrix3, Vector3};

/// Most Jacobi sweeps; convergence is quadratic, 4-5 sweeps reach rounding.
const MAX_SWEEPS: usize = 12;

/// Eigenvalues `l1 >= l2 >= l3` of the symmetric `a` and their unit eigenvectors (columns,
/// same order). `a` must be finite.
pub fn eigen(a: &Matrix3<f64>) -> ([f64; 3], Matrix3<f64>) {
    let mut a = *a;
    let mut v = Matrix3::identity();
    for _ in 0..MAX_SWEEPS {
        let off = a[(0, 1)].powi(2) + a[(0, 2)].powi(2) + a[(1, 2)].powi(2);
        let diag = a[(0, 0)].powi(2) + a[(1, 1)].powi(2) + a[(2, 2)].powi(2);
        if !(off > 1e-34 * diag) {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            let apq = a[(p, q)];
            if apq == 0.0 {
                continue;
            }
            // The rotation in the (p, q) plane that zeroes a_pq: tan of its angle is the
            // smaller root of t^2 + 2 theta t - 1 = 0.
            let theta = (a[(q, q)] - a[(p, p)]) / (2.0 * apq);
            let t = if theta.abs() > 1e150 {
                0.5 / theta
            } else {
                theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt())
            };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            let tau = s / (1.0 + c);
            // A <- J^T A J and V <- V J, only the entries that change (r: the third index).
            let r = 3 - p - q;
            a[(p, p)] -= t * apq;
            a[(q, q)] += t * apq;
            a[(p, q)] = 0.0;
            a[(q, p)] = 0.0;
            let (g, h) = (a[(r, p)], a[(r, q)]);
            a[(r, p)] = g - s * (h + g * tau);
            a[(r, q)] = h + s * (g - h * tau);
            a[(p, r)] = a[(r, p)];
            a[(q, r)] = a[(r, q)];
            for k in 0..3 {
                let (g, h) = (v[(k, p)], v[(k, q)]);
                v[(k, p)] = g - s * (h + g * tau);
                v[(k, q)] = h + s * (g - h * tau);
            }
        }
    }
    let mut order = [0usize, 1, 2];
    order.sort_by(|&x, &y| a[(y, y)].total_cmp(&a[(x, x)]));
    let values = order.map(|k| a[(k, k)]);
    let vectors = Matrix3::from_columns(&order.map(|k| v.column(k).into_owned()));
    (values, vectors)
}

/// The unit eigenvector of the largest (`largest = true`) or smallest eigenvalue.
pub fn extreme_eigenvector(a: &Matrix3<f64>, largest: bool) -> Vector3<f64> {
    let (_, v) = eigen(a);
    v.column(if largest { 0 } else { 2 }).into_owned()
}
