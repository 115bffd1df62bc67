//! The Cholesky factorisation `A = U^T U` (`U` upper triangular) of the leading `n x n` block
//! of a fixed-size symmetric matrix, with its solve and its inverse: the filtered estimator's
//! state has room for every plane slot, but only the slots in use take part, so a step costs
//! `n^3 / 3` multiply-adds a factorisation and as much again an inverse, for the `n` in use.
//! Storage is nalgebra's, by columns: every inner product runs down two contiguous columns.

use nalgebra::{SMatrix, SVector};

/// `A = U^T U` over the leading `n x n` block (the rest of `u` zero).
#[derive(Debug, Clone, Copy)]
pub struct Cholesky<const D: usize> {
    u: SMatrix<f64, D, D>,
    n: usize,
}

/// `sum a_k b_k` over the shorter of the two.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

impl<const D: usize> Cholesky<D> {
    /// Factors the leading `n x n` block of the symmetric `a` (its upper triangle is read);
    /// `None` when that block is not positive definite (or `n > D`).
    pub fn new(a: &SMatrix<f64, D, D>, n: usize) -> Option<Self> {
        if n > D {
            return None;
        }
        let mut u = SMatrix::<f64, D, D>::zeros();
        let s = u.as_mut_slice();
        for j in 0..n {
            let (left, right) = s.split_at_mut(j * D);
            let col_j = &mut right[..D];
            // U_ij = (A_ij - sum_{k<i} U_ki U_kj) / U_ii, then U_jj from the column's norm.
            for i in 0..j {
                let col_i = &left[i * D..i * D + D];
                col_j[i] = (a[(i, j)] - dot(&col_i[..i], &col_j[..i])) / col_i[i];
            }
            let d = a[(j, j)] - dot(&col_j[..j], &col_j[..j]);
            if !(d > 0.0 && d.is_finite()) {
                return None;
            }
            col_j[j] = d.sqrt();
        }
        Some(Self { u, n })
    }

    /// `x` with `A x = b` over the leading `n` coordinates (the others of `x` zero).
    pub fn solve(&self, b: &SVector<f64, D>) -> SVector<f64, D> {
        let s = self.u.as_slice();
        let mut x = SVector::<f64, D>::zeros();
        // U^T y = b: row i of U^T is column i of U.
        for i in 0..self.n {
            let col = &s[i * D..i * D + D];
            x[i] = (b[i] - dot(&col[..i], &x.as_slice()[..i])) / col[i];
        }
        // U x = y, by columns: x_i found, its column leaves the rows above it.
        for i in (0..self.n).rev() {
            let col = &s[i * D..i * D + D];
            x[i] /= col[i];
            let xi = x[i];
            for (xk, uk) in x.as_mut_slice()[..i].iter_mut().zip(&col[..i]) {
                *xk -= xi * uk;
            }
        }
        x
    }

    /// `A^-1` in the leading `n x n` block of `out` (the rest of `out` untouched):
    /// `A^-1 = Z^T Z` with `Z = U^-T` lower triangular.
    pub fn inverse_into(&self, out: &mut SMatrix<f64, D, D>) {
        let s = self.u.as_slice();
        let mut z = SMatrix::<f64, D, D>::zeros();
        let zs = z.as_mut_slice();
        // Column j of Z solves U^T z = e_j: zero above j.
        for j in 0..self.n {
            let col_z = &mut zs[j * D..j * D + D];
            for i in j..self.n {
                let col_u = &s[i * D..i * D + D];
                let e = if i == j { 1.0 } else { 0.0 };
                col_z[i] = (e - dot(&col_u[j..i], &col_z[j..i])) / col_u[i];
            }
        }
        for b in 0..self.n {
            for a in 0..=b {
                let (za, zb) = (&zs[a * D..a * D + D], &zs[b * D..b * D + D]);
                let v = dot(&za[b..self.n], &zb[b..self.n]);
                out[(a, b)] = v;
                out[(b, a)] = v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use rand::{Rng, SeedableRng};

    const D: usize = 9;

    /// A random symmetric positive definite matrix in the leading `n x n` block, a condition
    /// number up to about 1e6, and garbage outside it.
    fn spd(rng: &mut impl Rng, n: usize) -> SMatrix<f64, D, D> {
        let g = DMatrix::<f64>::from_fn(n, n, |_, _| rng.gen_range(-1.0..1.0));
        let scales = DMatrix::<f64>::from_fn(n, 1, |_, _| 10f64.powf(rng.gen_range(-3.0..0.0)));
        let a = &g * DMatrix::from_diagonal(&scales.column(0)) * g.transpose()
            + DMatrix::<f64>::identity(n, n) * 1e-6;
        let mut out = SMatrix::<f64, D, D>::from_fn(|_, _| rng.gen_range(-9.0..9.0));
        for i in 0..n {
            for j in 0..n {
                out[(i, j)] = a[(i, j)];
            }
        }
        out
    }

    #[test]
    fn solve_and_inverse_are_nalgebras_over_the_leading_block() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        for trial in 0..400 {
            let n = 1 + trial % D;
            let a = spd(&mut rng, n);
            let block = DMatrix::<f64>::from_fn(n, n, |i, j| a[(i, j)]);
            let reference = block.clone().cholesky().expect("positive definite");
            let ours = Cholesky::new(&a, n).expect("positive definite");
            let b = SVector::<f64, D>::from_fn(|_, _| rng.gen_range(-1.0..1.0));
            let x = ours.solve(&b);
            let x_ref = reference.solve(&DMatrix::from_fn(n, 1, |i, _| b[i]));
            let inv_ref = reference.inverse();
            let scale = inv_ref.amax();
            for i in 0..n {
                assert!(
                    (x[i] - x_ref[i]).abs() <= 1e-9 * scale * b.amax(),
                    "trial {trial}"
                );
            }
            assert!(x.as_slice()[n..].iter().all(|&v| v == 0.0));
            let mut inv = SMatrix::<f64, D, D>::repeat(7.0);
            ours.inverse_into(&mut inv);
            for i in 0..D {
                for j in 0..D {
                    if i < n && j < n {
                        let e = (inv[(i, j)] - inv_ref[(i, j)]).abs();
                        assert!(e <= 1e-9 * scale, "trial {trial} ({i}, {j}): {e}");
                    } else {
                        assert_eq!(inv[(i, j)], 7.0, "outside the block");
                    }
                }
            }
        }
    }

    #[test]
    fn a_block_not_positive_definite_has_no_factor() {
        let mut a = SMatrix::<f64, D, D>::identity();
        a[(2, 2)] = -1.0;
        assert!(Cholesky::new(&a, 2).is_some(), "the block before it");
        assert!(Cholesky::new(&a, 3).is_none());
        a[(2, 2)] = f64::NAN;
        assert!(Cholesky::new(&a, 3).is_none());
        // Singular: the same row twice.
        let mut s = SMatrix::<f64, D, D>::identity();
        s[(0, 1)] = 1.0;
        s[(1, 0)] = 1.0;
        assert!(Cholesky::new(&s, 2).is_none());
        assert!(Cholesky::new(&SMatrix::<f64, D, D>::identity(), D + 1).is_none());
    }
}
