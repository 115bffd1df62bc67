//! The homography of a virtual plane through three feature points, estimated with the parallax
//! of the other points (Malis and Chaumette, IJCV 37(1), 2000, after Boufama and Mohr 1995).
//!
//! With `A = [p1 p2 p3]^-1` (current view) and `A* = [p1* p2* p3*]^-1` (goal view), the
//! homography goal -> current of the virtual plane is `G = A^-1 diag(g) A*` and every other
//! point satisfies `p_j ~ G p*_j + beta_j e` (`e` the epipole in the current image). The
//! collinearity `det[q_j, G' q*_j, e'] = 0` (`q = A p`, `q* = A* p*`, `G' = diag(g)`,
//! `e' = A e`) is linear in `u = (g1e2, g1e3, g2e1, g2e3, g3e1, g3e2)`: one row
//! `[q3 q*1, -q2 q*1, -q3 q*2, q1 q*2, q2 q*3, -q1 q*3]` per point, `u` the null vector.
//! Needs 5 points off the virtual plane (8 in all); all points on one plane leave the
//! epipole undetermined.

use super::nullspace::Triangle;
use crate::geometry::Normalized;
use nalgebra::{Matrix3, Vector3};
use std::fmt;

/// Why the virtual-plane homography cannot be estimated.
#[derive(Debug, Clone, PartialEq)]
pub enum ParallaxError {
    /// The three points are (nearly) collinear in one of the views.
    Collinear,
    /// Fewer than 5 points besides the three.
    TooFewPoints(usize),
    /// The null space is not one-dimensional: the points are (nearly) coplanar, so there is no
    /// parallax to find the epipole from.
    NoParallax,
}

impl fmt::Display for ParallaxError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Collinear => write!(f, "the three points of the virtual plane are collinear"),
            Self::TooFewPoints(n) => write!(f, "{n} points off the virtual plane; virtual parallax needs 5"),
            Self::NoParallax => write!(
                f,
                "the points show no parallax above the noise: virtual parallax needs points off the virtual plane"
            ),
        }
    }
}

/// The virtual plane's homography current -> goal (normalised, as `homography::estimate`
/// returns) and the epipole in the current image (normalised coordinates, up to sign).
#[derive(Debug, Clone, Copy)]
pub struct VirtualPlane {
    /// The virtual plane's homography, current -> goal.
    pub h: super::Homography,
    /// The epipole in the current image.
    pub epipole: Vector3<f64>,
}

fn columns(p: &[Normalized; 3]) -> Matrix3<f64> {
    Matrix3::from_columns(&[
        Vector3::new(p[0].x, p[0].y, 1.0),
        Vector3::new(p[1].x, p[1].y, 1.0),
        Vector3::new(p[2].x, p[2].y, 1.0),
    ])
}

/// Estimates the virtual plane through `tri_cur` / `tri_goal` from the other correspondences
/// `cur` / `goal` (normalised coordinates).
pub fn virtual_plane(
    tri_cur: &[Normalized; 3],
    tri_goal: &[Normalized; 3],
    cur: &[Normalized],
    goal: &[Normalized],
) -> Result<VirtualPlane, ParallaxError> {
    if cur.len() < 5 {
        return Err(ParallaxError::TooFewPoints(cur.len()));
    }
    let (c, cg) = (columns(tri_cur), columns(tri_goal));
    let scale = |m: &Matrix3<f64>| m.column_iter().map(|c| c.norm()).product::<f64>();
    if c.determinant().abs() < 1e-9 * scale(&c) || cg.determinant().abs() < 1e-9 * scale(&cg) {
        return Err(ParallaxError::Collinear);
    }
    let (a, a_star) = (
        c.try_inverse().ok_or(ParallaxError::Collinear)?,
        cg.try_inverse().ok_or(ParallaxError::Collinear)?,
    );
    let mut rows = Triangle::<6>::default();
    for (p, q) in cur.iter().zip(goal) {
        let q1 = a * Vector3::new(p.x, p.y, 1.0);
        let q2 = a_star * Vector3::new(q.x, q.y, 1.0);
        let (q1, q2) = (q1 / q1.norm(), q2 / q2.norm());
        rows.add_row(&[
            q1.z * q2.x,
            -q1.y * q2.x,
            -q1.z * q2.y,
            q1.x * q2.y,
            q1.y * q2.z,
            -q1.x * q2.z,
        ]);
    }
    // The null vector by the SVD of the stacked rows; a second singular value at the noise
    // level of the first (no parallax), or at rounding level (coplanar points), leaves it
    // undetermined.
    let null = rows.null_vector().ok_or(ParallaxError::NoParallax)?;
    if null.second <= 1e-5 * null.largest || null.smallest > 0.1f64.sqrt() * null.second {
        return Err(ParallaxError::NoParallax);
    }
    let u = null.v;
    if u[0].abs() < 1e-12 || u[1].abs() < 1e-12 {
        return Err(ParallaxError::NoParallax);
    }
    let g = Vector3::new(1.0, u[3] / u[1], u[5] / u[0]);
    let e_prime = Vector3::new(u[4], u[5], u[5] * u[1] / u[0]);
    let a_inv = c; // A^-1 = [p1 p2 p3]
    let g_mat = a_inv * Matrix3::from_diagonal(&g) * a_star;
    let h = g_mat.try_inverse().ok_or(ParallaxError::NoParallax)?;
    let h = super::homography::normalize(&h, tri_cur, tri_goal).ok_or(ParallaxError::NoParallax)?;
    let epipole = a_inv * e_prime;
    Ok(VirtualPlane {
        h,
        epipole: epipole / epipole.norm(),
    })
}
