//! The 9 x 9 Gram matrices of homography estimation in block form.
//!
//! Both the DLT (algebraic rows of `b x (H a) = 0`) and the Gauss-Newton model of the
//! reprojection error (rows of `d pi(H p) / d vec(H)`) stack, per correspondence, two rows of
//! the form `[a^T, 0, -x a^T]` and `[0, a^T, -y a^T]` (`vec(H)` = the rows of `H` stacked), so
//! their Gram matrix `M = sum r r^T` is
//!
//! `M = [[S, 0, -Sx], [0, S, -Sy], [-Sx, -Sy, Sr]]`,
//! `S = sum a a^T`, `Sx = sum x a a^T`, `Sy = sum y a a^T`, `Sr = sum (x^2 + y^2) a a^T`:
//!
//! 36 multiply-adds a correspondence instead of two 9 x 9 outer products, and 45 for `M v`
//! instead of 81.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// `M` by its four symmetric 3 x 3 moments, each as its upper triangle
/// `[m00, m01, m02, m11, m12, m22]` while accumulating.
#[derive(Debug, Clone, Copy, Default)]
pub struct Gram {
    /// `S`, `Sx`, `Sy`, `Sr`.
    upper: [[f64; 6]; 4],
}

/// Most inverse iterations of [`Gram::smallest_eigenvector`].
const INVERSE_ITERATIONS: usize = 12;

fn symmetric(u: &[f64; 6]) -> Matrix3<f64> {
    Matrix3::new(u[0], u[1], u[2], u[1], u[3], u[4], u[2], u[4], u[5])
}

impl Gram {
    /// Adds the two rows `[a^T, 0, -x a^T]`, `[0, a^T, -y a^T]`.
    #[inline]
    pub fn add(&mut self, a: &Vector3<f64>, x: f64, y: f64) {
        let aa = [
            a.x * a.x,
            a.x * a.y,
            a.x * a.z,
            a.y * a.y,
            a.y * a.z,
            a.z * a.z,
        ];
        let factors = [1.0, x, y, x * x + y * y];
        for (moment, f) in self.upper.iter_mut().zip(factors) {
            for (m, v) in moment.iter_mut().zip(aa) {
                *m += f * v;
            }
        }
    }

    /// The four moments as matrices `(S, Sx, Sy, Sr)`.
    pub fn blocks(&self) -> Blocks {
        let [s, sx, sy, sr] = self.upper.map(|u| symmetric(&u));
        Blocks { s, sx, sy, sr }
    }

    /// Whether every moment is finite.
    pub fn is_finite(&self) -> bool {
        self.upper.iter().flatten().all(|x| x.is_finite())
    }
}

/// `(t (x) I)^T X = sum_r t_r X_r` (`X_r` the 3-row blocks of `X`): the product of any 9-row
/// matrix with the transpose of the Jacobian `d vec(t m^T) / d m` (`vec` stacking rows).
pub fn contract_kron<const C: usize>(
    t: &Vector3<f64>,
    x: &SMatrix<f64, 9, C>,
) -> SMatrix<f64, 3, C> {
    x.fixed_rows::<3>(0) * t.x + x.fixed_rows::<3>(3) * t.y + x.fixed_rows::<3>(6) * t.z
}

/// `(I (x) m)^T X`: row `r` is `m^T X_r` (`X_r` the 3-row blocks of `X`), so that
/// `vec(b m^T)^T X = b^T (I (x) m)^T X` for any `b` (`vec` stacking rows: `vec(b m^T) = b (x) m`).
pub fn contract_inner<const C: usize>(
    m: &Vector3<f64>,
    x: &SMatrix<f64, 9, C>,
) -> SMatrix<f64, 3, C> {
    let mut y = SMatrix::<f64, 3, C>::zeros();
    for r in 0..3 {
        y.set_row(r, &(m.transpose() * x.fixed_rows::<3>(3 * r)));
    }
    y
}

/// `M` by its blocks as matrices: for repeated products (the joint refinement keeps one per
/// plane).
#[derive(Debug, Clone, Copy, Default)]
pub struct Blocks {
    s: Matrix3<f64>,
    sx: Matrix3<f64>,
    sy: Matrix3<f64>,
    sr: Matrix3<f64>,
}

impl Blocks {
    /// `self += w other`: weighted sums of Gram matrices keep the block form.
    pub fn add_scaled(&mut self, other: &Blocks, w: f64) {
        self.s += other.s * w;
        self.sx += other.sx * w;
        self.sy += other.sy * w;
        self.sr += other.sr * w;
    }

    /// The dense 9 x 9 matrix.
    pub fn full(&self) -> SMatrix<f64, 9, 9> {
        let mut m = SMatrix::<f64, 9, 9>::zeros();
        let blocks = [
            (0, 0, self.s),
            (3, 3, self.s),
            (0, 6, -self.sx),
            (3, 6, -self.sy),
            (6, 6, self.sr),
        ];
        for (r, c, b) in blocks {
            m.fixed_view_mut::<3, 3>(r, c).copy_from(&b);
            m.fixed_view_mut::<3, 3>(c, r).copy_from(&b.transpose());
        }
        m
    }

    /// An estimate of the second smallest eigenvalue, given the smallest one's eigenvector `x`:
    /// inverse iteration (`solve` applies `(M + eps I)^-1`) on the orthogonal complement of `x`
    /// converges to the second smallest eigenvector, and the Rayleigh quotient of its iterate
    /// approaches the second eigenvalue from above. Degenerate points (collinear ones: a null
    /// space of dimension 2 or more) bring it to rounding level.
    fn second_eigenvalue(
        &self,
        x: &SVector<f64, 9>,
        solve: impl Fn(&SVector<f64, 9>) -> SVector<f64, 9>,
    ) -> f64 {
        let mut z =
            SVector::<f64, 9>::from_column_slice(&[0.3, -0.5, 0.7, 0.2, 0.9, -0.4, 0.6, -0.8, 0.1]);
        for _ in 0..2 {
            z -= x * x.dot(&z);
            z = solve(&z);
            z -= x * x.dot(&z);
            z = z.normalize();
        }
        z.dot(&self.mul(&z))
    }

    /// `M X` through the blocks, for any number of columns.
    pub fn mul<const C: usize>(&self, x: &SMatrix<f64, 9, C>) -> SMatrix<f64, 9, C> {
        let (x0, x1, x2) = (
            x.fixed_rows::<3>(0),
            x.fixed_rows::<3>(3),
            x.fixed_rows::<3>(6),
        );
        let mut y = SMatrix::<f64, 9, C>::zeros();
        y.fixed_rows_mut::<3>(0)
            .copy_from(&(self.s * x0 - self.sx * x2));
        y.fixed_rows_mut::<3>(3)
            .copy_from(&(self.s * x1 - self.sy * x2));
        y.fixed_rows_mut::<3>(6)
            .copy_from(&(self.sr * x2 - self.sx * x0 - self.sy * x1));
        y
    }

    /// `M X` for the columns `vec(p_c q^T)` of rank one (`p_c` the columns of `p`): with `vec`
    /// stacking rows, block row `r` of `vec(p q^T)` is `p_r q`, so
    /// `M vec(p q^T) = [S q p_0 - Sx q p_2; S q p_1 - Sy q p_2; Sr q p_2 - Sx q p_0 - Sy q p_1]`:
    /// four 3 x 3 products shared by all columns.
    pub fn mul_outer<const C: usize>(
        &self,
        p: &SMatrix<f64, 3, C>,
        q: &Vector3<f64>,
    ) -> SMatrix<f64, 9, C> {
        let (sq, xq, yq, rq) = (self.s * q, self.sx * q, self.sy * q, self.sr * q);
        let (p0, p1, p2) = (p.row(0), p.row(1), p.row(2));
        let mut y = SMatrix::<f64, 9, C>::zeros();
        y.fixed_rows_mut::<3>(0).copy_from(&(sq * p0 - xq * p2));
        y.fixed_rows_mut::<3>(3).copy_from(&(sq * p1 - yq * p2));
        y.fixed_rows_mut::<3>(6)
            .copy_from(&(rq * p2 - xq * p0 - yq * p1));
        y
    }

    /// `M (t (x) I)`, the product with the 9 x 3 matrix of columns `vec(t e_c^T)`: block rows
    /// `[t_0 S - t_2 Sx; t_1 S - t_2 Sy; t_2 Sr - t_0 Sx - t_1 Sy]`.
    pub fn mul_kron(&self, t: &Vector3<f64>) -> SMatrix<f64, 9, 3> {
        let mut y = SMatrix::<f64, 9, 3>::zeros();
        y.fixed_rows_mut::<3>(0)
            .copy_from(&(self.s * t.x - self.sx * t.z));
        y.fixed_rows_mut::<3>(3)
            .copy_from(&(self.s * t.y - self.sy * t.z));
        y.fixed_rows_mut::<3>(6)
            .copy_from(&(self.sr * t.z - self.sx * t.x - self.sy * t.y));
        y
    }

    /// `(t (x) I)^T M (t (x) I) = sum_rs t_r t_s M_rs` over the 3 x 3 blocks `M_rs`:
    /// `(t0^2 + t1^2) S + t2^2 Sr - 2 t0 t2 Sx - 2 t1 t2 Sy` (the blocks are symmetric), the
    /// Hessian of a cost `vec(t m^T)^T M vec(t m^T)` in `m`.
    pub fn kron_quadratic(&self, t: &Vector3<f64>) -> Matrix3<f64> {
        self.s * (t.x * t.x + t.y * t.y) + self.sr * (t.z * t.z)
            - self.sx * (2.0 * t.x * t.z)
            - self.sy * (2.0 * t.y * t.z)
    }

    /// The unit eigenvector of the smallest eigenvalue, by inverse iteration on `M + eps I`
    /// (same eigenvectors; `eps = 1e-10 tr(M) / 9` keeps it invertible when the points are
    /// exact). Each solve goes through the block structure: with `P = (S + eps I)^-1`,
    /// `x0 = P (y0 + Sx x2)`, `x1 = P (y1 + Sy x2)` and the 3 x 3 Schur complement
    /// `Q = Sr + eps I - Sx P Sx - Sy P Sy` gives `Q x2 = y2 + Sx P y0 + Sy P y1`. The error
    /// shrinks by `(l1 + eps) / (l2 + eps)` an iteration: a few for any well-posed fit.
    ///
    /// The answer is returned only when it vouches for itself: its error (the angle to the
    /// exact eigenvector of `M`) is at most `(|M x - rho x| + 1e-15 tr M) / (l2 - rho)` (the
    /// residual, plus the rounding of forming `M`, over the gap to the second eigenvalue), and
    /// that must be below 1e-10. `None` otherwise (close eigenvalues: thin or near-collinear
    /// layouts, where the Gram matrix squares an already large condition number), for the
    /// SVD of the design matrix to decide.
    pub fn smallest_eigenvector(&self) -> Option<SVector<f64, 9>> {
        let trace = 2.0 * self.s.trace() + self.sr.trace();
        let eps = 1e-10 * trace / 9.0;
        let id = Matrix3::identity() * eps;
        let p = (self.s + id).try_inverse()?;
        let (xp, yp) = (self.sx * p, self.sy * p);
        let q_inv = (self.sr + id - xp * self.sx - yp * self.sy).try_inverse()?;
        let solve = |y: &SVector<f64, 9>| -> SVector<f64, 9> {
            let (y0, y1, y2) = (
                y.fixed_rows::<3>(0),
                y.fixed_rows::<3>(3),
                y.fixed_rows::<3>(6),
            );
            let x2 = q_inv * (y2 + xp * y0 + yp * y1);
            let mut x = SVector::<f64, 9>::zeros();
            x.fixed_rows_mut::<3>(0)
                .copy_from(&(p * (y0 + self.sx * x2)));
            x.fixed_rows_mut::<3>(3)
                .copy_from(&(p * (y1 + self.sy * x2)));
            x.fixed_rows_mut::<3>(6).copy_from(&x2);
            x
        };
        // Start from h = (0, 0, 0, 0, 0, 0, 0, 0, 1): H's last row along e3.
        let mut x = SVector::<f64, 9>::zeros();
        x[8] = 1.0;
        let mut previous_change = f64::INFINITY;
        for _ in 0..INVERSE_ITERATIONS {
            // x - M_eps^-1 (M - rho) x = (eps + rho) M_eps^-1 x: the inverse-iteration step,
            // written as a correction from the exact residual so that the rounding of the
            // Schur complement scales the correction, not the eigenvector.
            let mx = self.mul(&x);
            let residual = mx - x * x.dot(&mx);
            let mut y = (x - solve(&residual)).normalize();
            if y.dot(&x) < 0.0 {
                y = -y;
            }
            let change = (y - x).norm();
            x = y;
            if !change.is_finite() {
                return None;
            }
            // Converged, or stalled: at the rounding level of an ill-conditioned M, or slowly
            // contracting (two close eigenvalues). The error bound below decides.
            if change < 1e-13 || change > 0.5 * previous_change {
                break;
            }
            previous_change = change;
        }
        let mx = self.mul(&x);
        let rho = x.dot(&mx);
        let residual = (mx - x * rho).norm();
        let gap = self.second_eigenvalue(&x, solve) - rho;
        (gap > 0.0 && residual + 1e-15 * trace <= 1e-10 * gap).then_some(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The Gram matrix of random rows, its blocks, and random vectors `p` (3 x 2), `q`, `t`.
    fn case(values: &[f64]) -> (Blocks, SMatrix<f64, 3, 2>, Vector3<f64>, Vector3<f64>) {
        let mut m = Gram::default();
        for v in values[..40].chunks(4) {
            m.add(&Vector3::new(v[0], v[1], 1.0), v[2], v[3]);
        }
        let p = SMatrix::<f64, 3, 2>::from_column_slice(&values[40..46]);
        let q = Vector3::from_column_slice(&values[46..49]);
        let t = Vector3::from_column_slice(&values[49..52]);
        (m.blocks(), p, q, t)
    }

    /// `vec(X)` with rows stacked.
    fn vec_rows(x: &Matrix3<f64>) -> SVector<f64, 9> {
        SVector::<f64, 9>::from_fn(|k, _| x[(k / 3, k % 3)])
    }

    proptest! {
        /// Every structured product equals the dense product with the explicit Jacobian
        /// columns, to rounding (1e-12 of the operands' size).
        #[test]
        fn structured_products_equal_the_dense_ones(
            values in proptest::collection::vec(-2.0f64..2.0, 52),
        ) {
            let (m, p, q, t) = case(&values);
            let full = m.full();
            let scale = full.norm() * (1.0 + p.norm() + q.norm() + t.norm()).powi(2);
            let outer = SMatrix::<f64, 9, 2>::from_columns(&[
                vec_rows(&(p.column(0) * q.transpose())),
                vec_rows(&(p.column(1) * q.transpose())),
            ]);
            let kron = SMatrix::<f64, 9, 3>::from_columns(&[
                vec_rows(&(t * Vector3::x().transpose())),
                vec_rows(&(t * Vector3::y().transpose())),
                vec_rows(&(t * Vector3::z().transpose())),
            ]);
            prop_assert!((m.mul(&outer) - full * outer).norm() <= 1e-12 * scale);
            prop_assert!((m.mul_outer(&p, &q) - full * outer).norm() <= 1e-12 * scale);
            prop_assert!((m.mul_kron(&t) - full * kron).norm() <= 1e-12 * scale);
            prop_assert!(
                (m.kron_quadratic(&t) - kron.transpose() * full * kron).norm() <= 1e-12 * scale
            );
            let y = full * outer;
            prop_assert!((contract_kron(&t, &y) - kron.transpose() * y).norm() <= 1e-12 * scale);
            // (I (x) q): the columns vec(e_c q^T).
            let inner = SMatrix::<f64, 9, 3>::from_columns(&[
                vec_rows(&(Vector3::x() * q.transpose())),
                vec_rows(&(Vector3::y() * q.transpose())),
                vec_rows(&(Vector3::z() * q.transpose())),
            ]);
            prop_assert!((contract_inner(&q, &y) - inner.transpose() * y).norm() <= 1e-12 * scale);
            let mut sum = m;
            sum.add_scaled(&m, t.x);
            prop_assert!((sum.full() - full * (1.0 + t.x)).norm() <= 1e-12 * scale);
        }
    }
}
