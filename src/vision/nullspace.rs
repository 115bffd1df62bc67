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
        /// `|A v|` computed from the dense `A`; and the singular values agree with a second,
        /// plain Jacobi SVD of the dense `A` (nalgebra's SVD is no reference here: off by up to
        /// 1% on such matrices). Random rows, columns scaled over 8 decades (ill-conditioned).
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
            let sv = dense_jacobi_singular_values(&a);
            // Each value to 1e-12 of itself plus 1e-14 of the largest (a normwise-stable SVD's
            // error is about 1e-16 of the largest; values far below that are as ill-determined
            // for any method as the matrix beyond its column scales).
            for (got, want) in [(n.smallest, sv[0]), (n.second, sv[1]), (n.largest, sv[5])] {
                prop_assert!(
                    (got - want).abs() <= 1e-12 * want + 1e-14 * sv[5],
                    "{got:e} vs {want:e}: {sv:?}"
                );
            }
        }
    }

    /// The singular values of `a` (ascending) by a plain one-sided Jacobi (Hestenes) on the
    /// dense matrix itself, a second implementation: rotate pairs of columns until every pair is
    /// orthogonal to rounding; the column norms are then the singular values, each to a few
    /// units in its own last place whatever the columns' scales (nalgebra's bidiagonal SVD is
    /// not: on column scales over 8 decades its second smallest value is 1% off, the case
    /// below).
    fn dense_jacobi_singular_values(a: &DMatrix<f64>) -> Vec<f64> {
        let mut a = a.clone();
        let n = a.ncols();
        for _ in 0..60 {
            let mut rotated = false;
            for p in 0..n {
                for q in p + 1..n {
                    let (alpha, beta) = (a.column(p).norm_squared(), a.column(q).norm_squared());
                    let gamma = a.column(p).dot(&a.column(q));
                    if gamma.abs() <= 1e-17 * (alpha * beta).sqrt() {
                        continue;
                    }
                    rotated = true;
                    let zeta = (beta - alpha) / (2.0 * gamma);
                    let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
                    let t = if zeta == 0.0 { 1.0 } else { t };
                    let c = 1.0 / (1.0 + t * t).sqrt();
                    let s = c * t;
                    for i in 0..a.nrows() {
                        let (x, y) = (a[(i, p)], a[(i, q)]);
                        a[(i, p)] = c * x - s * y;
                        a[(i, q)] = s * x + c * y;
                    }
                }
            }
            if !rotated {
                break;
            }
        }
        let mut sv: Vec<f64> = (0..n).map(|j| a.column(j).norm()).collect();
        sv.sort_by(f64::total_cmp);
        sv
    }

    /// A case where nalgebra's SVD is 1% off: ours against a 50-digit reference
    /// (mpmath's `svd_r` of the same f64 matrix), to 1e-13 of each value.
    #[test]
    fn singular_values_of_an_ill_scaled_case_match_a_50_digit_reference() {
        let rows = [
            [
                -0.8779833273316106,
                -0.9121785452837592,
                0.7914442199713604,
                0.2903849931464218,
                0.9902070205860166,
                0.49723237171884677,
            ],
            [
                0.23389621453414045,
                -0.4323979745064899,
                -0.019674074693804798,
                0.472737753443248,
                -0.6392296395496068,
                0.3633242578134392,
            ],
            [
                0.2352797736187671,
                -0.6450923193003402,
                0.46047827504799765,
                -0.8476532122268585,
                0.23540075007443004,
                -0.9694178614594042,
            ],
            [
                0.4474368362549043,
                -0.3328558904003012,
                0.5289852853302963,
                -0.1713185258875367,
                -0.9842722163938624,
                0.07361743963358758,
            ],
            [
                -0.19895857967390349,
                0.6993463200105259,
                0.43832130593666463,
                -0.5933644632934766,
                0.8875407155761708,
                -0.25063816367112557,
            ],
            [
                -0.8191161777634232,
                -0.8347549377198715,
                -0.7092922066934457,
                0.9253104086857716,
                0.09303574209155478,
                -0.9384415278458419,
            ],
            [
                0.09146703738364861,
                0.17802798568327682,
                0.10357921773743514,
                -0.6880367017173037,
                0.0,
                -0.0029413384064567536,
            ],
            [
                0.8011167191939341,
                0.6007272549036028,
                -0.5797137148461743,
                0.0,
                -0.18814710675276808,
                -0.9513795360813492,
            ],
        ];
        let decades = [
            7.948152353133635,
            3.534789402330878,
            0.4254100471471248,
            5.937236690257748,
            1.595052102135819,
            0.7102335156333023,
        ];
        let a = DMatrix::from_fn(rows.len(), 6, |i, j| rows[i][j] * 10f64.powf(-decades[j]));
        let mut t = Triangle::<6>::default();
        for i in 0..rows.len() {
            t.add_row(&std::array::from_fn(|j| a[(i, j)]));
        }
        let n = t.null_vector().unwrap();
        let reference = [
            6.805_101_147_989_824e-9,
            8.972_237_597_415_312e-7,
            0.578_206_845_312_927_2,
        ];
        for (got, want) in [n.smallest, n.second, n.largest].into_iter().zip(reference) {
            assert!((got - want).abs() <= 1e-13 * want, "{got:e} vs {want:e}");
        }
        let dense = dense_jacobi_singular_values(&a);
        for (got, want) in [dense[0], dense[1], dense[5]].into_iter().zip(reference) {
            assert!(
                (got - want).abs() <= 1e-13 * want,
                "reference Jacobi: {got:e} vs {want:e}"
            );
        }
    }
}
