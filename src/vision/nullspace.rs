//! The null vector of a tall design matrix, correct by construction: the rows are folded into
//! an `N x N` upper triangle `R` by Givens rotations (`A = Q R`, so `A^T A = R^T R` without
//! squaring the condition number, as the Gram matrix does), and `R`'s right singular vectors
//! come from a one-sided Jacobi SVD (Hestenes), which computes even the smallest singular
//! values to high relative accuracy. Fixed-size and allocation-free: the fallback of the DLT
//! when the fast Gram-matrix path cannot vouch for its answer, and the solver of virtual
//! parallax.

use nalgebra::{SMatrix, SVector};

/// `R` of the rows added so far (`A = Q R`).
#[derive(Debug, Clone, Copy)]
pub struct Triangle<const N: usize> {
    r: SMatrix<f64, N, N>,
}

impl<const N: usize> Default for Triangle<N> {
    fn default() -> Self {
        Self {
            r: SMatrix::zeros(),
        }
    }
}

/// The smallest right singular vector of a design matrix and the singular values that say
/// whether it is determined.
#[derive(Debug, Clone, Copy)]
pub struct NullVector<const N: usize> {
    /// Unit vector minimising `|A v|`.
    pub v: SVector<f64, N>,
    /// The smallest singular value, `|A v|`.
    pub smallest: f64,
    /// The second smallest: the null vector is determined when it is well above `smallest`
    /// and above the rounding level of `largest`.
    pub second: f64,
    /// The largest singular value.
    pub largest: f64,
}

impl<const N: usize> Triangle<N> {
    /// Folds one row of `A` into `R` (one Givens rotation per non-zero entry).
    pub fn add_row(&mut self, row: &[f64; N]) {
        let mut x = *row;
        for j in 0..N {
            if x[j] == 0.0 {
                continue;
            }
            let (a, b) = (self.r[(j, j)], x[j]);
            let h = a.hypot(b);
            let (c, s) = (a / h, b / h);
            self.r[(j, j)] = h;
            x[j] = 0.0;
            for (k, xk) in x.iter_mut().enumerate().skip(j + 1) {
                let rk = self.r[(j, k)];
                self.r[(j, k)] = c * rk + s * *xk;
                *xk = c * *xk - s * rk;
            }
        }
    }

    /// The one-sided Jacobi rotations of `R`: `(R V, V)` with the columns of `R V` orthogonal
    /// (to 1e-15 of their norms) and `V` orthogonal. `None` when an entry is not finite.
    fn jacobi(&self) -> Option<(SMatrix<f64, N, N>, SMatrix<f64, N, N>)> {
        if !self.r.iter().all(|x| x.is_finite()) {
            return None;
        }
        let mut a = self.r;
        let mut v = SMatrix::<f64, N, N>::identity();
        for _ in 0..60 {
            let mut rotated = false;
            for p in 0..N {
                for q in p + 1..N {
                    let alpha = a.column(p).norm_squared();
                    let beta = a.column(q).norm_squared();
                    let gamma = a.column(p).dot(&a.column(q));
                    if gamma == 0.0 || gamma.abs() <= 1e-15 * (alpha * beta).sqrt() {
                        continue;
                    }
                    rotated = true;
                    let zeta = (beta - alpha) / (2.0 * gamma);
                    let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
                    let c = 1.0 / (1.0 + t * t).sqrt();
                    let s = c * t;
                    for m in [&mut a, &mut v] {
                        for k in 0..N {
                            let (xp, xq) = (m[(k, p)], m[(k, q)]);
                            m[(k, p)] = c * xp - s * xq;
                            m[(k, q)] = s * xp + c * xq;
                        }
                    }
                }
            }
            if !rotated {
                break;
            }
        }
        Some((a, v))
    }

    /// The triangle `R`.
    pub fn r(&self) -> &SMatrix<f64, N, N> {
        &self.r
    }

    /// The smallest right singular vector of `A` (of `R`), by one-sided Jacobi on `R`'s
    /// columns: rotations `V` make the columns of `R V` orthogonal, their norms are the
    /// singular values and the columns of `V` the right singular vectors. `None` when an entry
    /// is not finite.
    pub fn null_vector(&self) -> Option<NullVector<N>> {
        let (a, v) = self.jacobi()?;
        let norms: [f64; N] = std::array::from_fn(|j| a.column(j).norm());
        let mut order: [usize; N] = std::array::from_fn(|j| j);
        order.sort_by(|&i, &j| norms[i].total_cmp(&norms[j]));
        let v_min = v.column(order[0]).normalize();
        Some(NullVector {
            smallest: (self.r * v_min).norm(),
            v: v_min,
            second: norms[order[1.min(N - 1)]],
            largest: norms[order[N - 1]],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use proptest::prelude::*;

    proptest! {
        /// `R^T R = A^T A`; the Jacobi rotations make an SVD of `R` (orthogonal `V`, columns
        /// of `R V` orthogonal to 1e-14 of their norms: what defines the singular vectors,
        /// with no reference needed); the null vector is the column of least norm, its
        /// `|A v|` computed from the dense `A`; and the singular values agree with nalgebra's
        /// SVD to the accuracy of that SVD (1e-8 of the largest: its smallest singular values
        /// were off by 6e-4 relative on such matrices, ours by 2e-14 against a 50-digit
        /// reference). Random rows, columns scaled over 8 decades (ill-conditioned).
        #[test]
        fn the_jacobi_rotations_are_an_svd_and_find_the_null_vector(
            rows in proptest::collection::vec(proptest::collection::vec(-1.0f64..1.0, 6), 6..20),
            decades in proptest::collection::vec(0.0f64..8.0, 6),
        ) {
            let mut t = Triangle::<6>::default();
            let a = DMatrix::from_fn(rows.len(), 6, |i, j| rows[i][j] * 10f64.powf(-decades[j]));
            for i in 0..rows.len() {
                let row: [f64; 6] = std::array::from_fn(|j| a[(i, j)]);
                t.add_row(&row);
            }
            let gram = a.transpose() * &a;
            let rtr = t.r().transpose() * t.r();
            prop_assert!((DMatrix::from_column_slice(6, 6, rtr.as_slice()) - &gram).norm() <= 1e-13 * gram.norm());
            let (rv, v) = t.jacobi().unwrap();
            prop_assert!((v.transpose() * v - SMatrix::<f64, 6, 6>::identity()).norm() <= 1e-14);
            for p in 0..6 {
                for q in p + 1..6 {
                    let (cp, cq) = (rv.column(p), rv.column(q));
                    prop_assert!(cp.dot(&cq).abs() <= 1e-14 * cp.norm() * cq.norm());
                }
            }
            let n = t.null_vector().unwrap();
            let dense_v = nalgebra::DVector::from_column_slice(n.v.as_slice());
            let least = (0..6).map(|j| rv.column(j).norm()).fold(f64::INFINITY, f64::min);
            prop_assert!(((&a * &dense_v).norm() - least).abs() <= 1e-13 * n.largest);
            prop_assert!((n.smallest - least).abs() <= 1e-13 * n.largest);
            let mut sv: Vec<f64> = a.clone().svd(true, true).singular_values.iter().copied().collect();
            sv.sort_by(f64::total_cmp);
            prop_assert!((n.smallest - sv[0]).abs() <= 1e-8 * sv[5], "{} {:?}", n.smallest, sv);
            prop_assert!((n.second - sv[1]).abs() <= 1e-8 * sv[5]);
            prop_assert!((n.largest - sv[5]).abs() <= 1e-8 * sv[5]);
        }
    }
}
