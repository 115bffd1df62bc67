//! Lens distortion: where a lens puts a point whose pinhole image is `x = (X/Z, Y/Z)`, in
//! normalised coordinates, `x_d = D(x)`; the pixel is then `K x_d`. Two models, each in
//! OpenCV's convention so that a calibration file's coefficients paste unchanged:
//!
//! - Brown-Conrady (`cv::projectPoints`): with `r^2 = x^2 + y^2`,
//!   `x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)`,
//!   `y_d = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y`;
//! - Kannala-Brandt (`cv::fisheye::projectPoints`, no skew): with `r = |x|`, the angle to the
//!   axis `theta = atan r`, `theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4
//!   theta^8)`, `x_d = (theta_d / r) x`.
//!
//! The inverse has no closed form: [`Distortion::undistort`] solves `D(x) = x_d` by Newton's
//! method (2D for Brown, on `theta` for the fisheye), from a start the caller gives (the
//! previous step's solution of a track converges in one or two iterations).

use super::Normalized;
use nalgebra::{Matrix2, Vector2};

/// The coefficients of OpenCV's radial-tangential model.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Brown {
    /// Radial coefficient of `r^2`.
    pub k1: f64,
    /// Radial coefficient of `r^4`.
    pub k2: f64,
    /// Radial coefficient of `r^6`.
    pub k3: f64,
    /// Tangential (decentring) coefficient of `2 x y` in `x_d`.
    pub p1: f64,
    /// Tangential (decentring) coefficient of `2 x y` in `y_d`.
    pub p2: f64,
}

/// The coefficients of OpenCV's fisheye (Kannala-Brandt) model: `theta_d = theta (1 + k1
/// theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Fisheye {
    /// Coefficient of `theta^3`.
    pub k1: f64,
    /// Coefficient of `theta^5`.
    pub k2: f64,
    /// Coefficient of `theta^7`.
    pub k3: f64,
    /// Coefficient of `theta^9`.
    pub k4: f64,
}

/// A lens distortion model (see the module).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Distortion {
    /// Radial-tangential.
    Brown(Brown),
    /// Kannala-Brandt.
    Fisheye(Fisheye),
}

/// The step below which a warm-started inversion ends ([`Distortion::newton_step`]),
/// normalised coordinates: the error left is about `|D''| |J^-1| s^2 / 2`, below 1e-15 for
/// lenses of `|D''| |J^-1|` up to 10.
pub const TRACKED_STEP: f64 = 1e-8;

/// Newton's iterations stop when the step is below this, in normalised coordinates (about
/// 1e-10 px at a focal length of 1000 px).
const STEP_TOLERANCE: f64 = 1e-13;

/// Most Newton iterations of one inversion (a cold start at strong distortion takes about 8).
const MAX_ITERATIONS: usize = 40;

impl Distortion {
    /// The model's name in a scene file (`"brown"`, `"fisheye"`).
    pub fn name(&self) -> &'static str {
        match self {
            Distortion::Brown(_) => "brown",
            Distortion::Fisheye(_) => "fisheye",
        }
    }

    /// Where the lens puts the point of pinhole coordinates `x`: `D(x)`.
    pub fn distort(&self, x: &Normalized) -> Normalized {
        match self {
            Distortion::Brown(b) => {
                let (u, v) = (x.x, x.y);
                let r2 = u * u + v * v;
                let radial = 1.0 + r2 * (b.k1 + r2 * (b.k2 + r2 * b.k3));
                Normalized::new(
                    u * radial + 2.0 * b.p1 * u * v + b.p2 * (r2 + 2.0 * u * u),
                    v * radial + b.p1 * (r2 + 2.0 * v * v) + 2.0 * b.p2 * u * v,
                )
            }
            Distortion::Fisheye(f) => {
                let r = (x.x * x.x + x.y * x.y).sqrt();
                let scale = if r < 1e-12 {
                    1.0 // theta_d / r -> 1 at the axis
                } else {
                    f.theta_d(r.atan()) / r
                };
                Normalized::new(x.x * scale, x.y * scale)
            }
        }
    }

    /// The pinhole coordinates `x` with `D(x) = distorted`, by Newton's method from `start`
    /// (the previous solution of the same track, or `distorted` itself); `None` when it does
    /// not converge in [`MAX_ITERATIONS`] (the point is beyond where the lens folds over).
    pub fn undistort(&self, distorted: &Normalized, start: &Normalized) -> Option<Normalized> {
        match self {
            Distortion::Brown(b) => b.undistort(distorted, start),
            Distortion::Fisheye(f) => f.undistort(distorted, start),
        }
    }

    /// One Newton step of the inversion for the first `n` points of `batch` at once: for each
    /// `k`, from the start `(x[k], y[k])` towards the distorted point `(target_x[k],
    /// target_y[k])`, `x += J^-1 (x_d - D(x))`; `inverse[k]` receives `J^-1` at the start
    /// (row-major) and `step[k]` the step's largest coordinate (infinite where `J` is singular).
    /// Newton's error after a step of `s` is of the order of `|D''| |J^-1| s^2 / 2`, so the
    /// inversion is done after a step `step[k] < `[`TRACKED_STEP`]. Written over plain arrays
    /// so that the radial-tangential step compiles to vector instructions (0.4 us for 100
    /// points).
    pub fn newton_step(&self, batch: &mut NewtonBatch, n: usize) {
        // One loop per model, so that each compiles without a branch inside.
        match self {
            Distortion::Brown(b) => {
                newton_loop(|u, v| invert_local(b.with_jacobian(u, v)), batch, n)
            }
            Distortion::Fisheye(f) => newton_loop(
                |u, v| invert_local(f.with_jacobian(&Vector2::new(u, v))),
                batch,
                n,
            ),
        }
    }

    /// `D(x)` and its Jacobian `dD/dx` at the pinhole point `x`.
    pub fn distort_with_jacobian(&self, x: &Normalized) -> (Normalized, Matrix2<f64>) {
        let (d, j) = match self {
            Distortion::Brown(b) => b.with_jacobian(x.x, x.y),
            Distortion::Fisheye(f) => f.with_jacobian(&Vector2::new(x.x, x.y)),
        };
        (Normalized::new(d.x, d.y), j)
    }

    /// The inverse of the Jacobian `dD/dx` at the pinhole point `x`, row-major (`None` where
    /// it is singular).
    pub fn inverse_jacobian(&self, x: &Normalized) -> Option<[f64; 4]> {
        let (_, inverse, det) = self.local(x.x, x.y);
        (det.abs() > 1e-12).then_some(inverse)
    }

    /// `D(x)`, the inverse of its Jacobian (row-major) and the Jacobian's determinant.
    fn local(&self, u: f64, v: f64) -> (Vector2<f64>, [f64; 4], f64) {
        match self {
            Distortion::Brown(b) => invert_local(b.with_jacobian(u, v)),
            Distortion::Fisheye(f) => invert_local(f.with_jacobian(&Vector2::new(u, v))),
        }
    }

    /// Where the radial profile of the model stops increasing, as `(pinhole radius,
    /// distorted radius)`: inside the distorted radius every point has one pinhole point and
    /// the inversion is well posed; beyond it the lens folds over. Found by scanning the
    /// profile's derivative out to a pinhole radius of 100 (89.4 degrees off the axis; the
    /// fisheye's profile out to 90 degrees), `None` when it increases all the way.
    pub fn fold(&self) -> Option<(f64, f64)> {
        const SAMPLES: usize = 100_000;
        match self {
            Distortion::Brown(b) => (1..=SAMPLES)
                .map(|i| 100.0 * (i as f64 / SAMPLES as f64).powi(2))
                .find_map(|r| {
                    let r2 = r * r;
                    // d/dr [r (1 + k1 r^2 + k2 r^4 + k3 r^6)]
                    let slope = 1.0 + r2 * (3.0 * b.k1 + r2 * (5.0 * b.k2 + r2 * 7.0 * b.k3));
                    (slope <= 0.0).then_some((r, r * (1.0 + r2 * (b.k1 + r2 * (b.k2 + r2 * b.k3)))))
                }),
            Distortion::Fisheye(f) => (1..=SAMPLES).find_map(|i| {
                let theta = std::f64::consts::FRAC_PI_2 * i as f64 / SAMPLES as f64;
                let t2 = theta * theta;
                let slope = 1.0
                    + t2 * (3.0 * f.k1 + t2 * (5.0 * f.k2 + t2 * (7.0 * f.k3 + t2 * 9.0 * f.k4)));
                (slope <= 0.0 || i == SAMPLES).then(|| (theta.tan(), f.theta_d(theta)))
            }),
        }
    }
}

/// Points inverted together by [`Distortion::newton_step`], one entry each: its distorted
/// point, its pinhole point's estimate (the start, then the solution), and the last step's
/// inverse Jacobian and size.
#[derive(Debug, Clone, Default)]
pub struct NewtonBatch {
    /// Distorted points, normalised coordinates.
    pub target_x: Vec<f64>,
    /// (The `y` coordinates.)
    pub target_y: Vec<f64>,
    /// Pinhole points' estimates, normalised coordinates.
    pub x: Vec<f64>,
    /// (The `y` coordinates.)
    pub y: Vec<f64>,
    /// `J^-1` where the last step started, row-major.
    pub inverse: Vec<[f64; 4]>,
    /// The last step's largest coordinate.
    pub step: Vec<f64>,
}

impl NewtonBatch {
    /// A batch of room for `n` points.
    pub fn new(n: usize) -> Self {
        Self {
            target_x: vec![0.0; n],
            target_y: vec![0.0; n],
            x: vec![0.0; n],
            y: vec![0.0; n],
            inverse: vec![[0.0; 4]; n],
            step: vec![0.0; n],
        }
    }
}

/// [`Distortion::newton_step`] with the model's `local(u, v) = (D(x), J^-1, det J)`.
#[inline(always)]
fn newton_loop(
    local: impl Fn(f64, f64) -> (Vector2<f64>, [f64; 4], f64),
    b: &mut NewtonBatch,
    n: usize,
) {
    let (target_x, target_y) = (&b.target_x[..n], &b.target_y[..n]);
    let (x, y, inverse, step) = (
        &mut b.x[..n],
        &mut b.y[..n],
        &mut b.inverse[..n],
        &mut b.step[..n],
    );
    for k in 0..n {
        let (d, [a, b, c, e], det) = local(x[k], y[k]);
        let (ex, ey) = (target_x[k] - d.x, target_y[k] - d.y);
        let (sx, sy) = (a * ex + b * ey, c * ex + e * ey);
        x[k] += sx;
        y[k] += sy;
        inverse[k] = [a, b, c, e];
        step[k] = if det.abs() > 1e-12 {
            sx.abs().max(sy.abs())
        } else {
            f64::INFINITY
        };
    }
}

/// `D(x)` and `J` to `D(x)`, `J^-1` (row-major) and `det J`.
#[inline(always)]
fn invert_local((d, j): (Vector2<f64>, Matrix2<f64>)) -> (Vector2<f64>, [f64; 4], f64) {
    let det = j.m11 * j.m22 - j.m12 * j.m21;
    let r = 1.0 / det;
    (d, [j.m22 * r, -j.m12 * r, -j.m21 * r, j.m11 * r], det)
}

impl Brown {
    /// `D(x)` and its Jacobian `dD/dx`.
    #[inline(always)]
    fn with_jacobian(&self, u: f64, v: f64) -> (Vector2<f64>, Matrix2<f64>) {
        let r2 = u * u + v * v;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        // d radial / d r^2
        let dradial = self.k1 + r2 * (2.0 * self.k2 + r2 * 3.0 * self.k3);
        let d = Vector2::new(
            u * radial + 2.0 * self.p1 * u * v + self.p2 * (r2 + 2.0 * u * u),
            v * radial + self.p1 * (r2 + 2.0 * v * v) + 2.0 * self.p2 * u * v,
        );
        let j = Matrix2::new(
            radial + 2.0 * u * u * dradial + 2.0 * self.p1 * v + 6.0 * self.p2 * u,
            2.0 * u * v * dradial + 2.0 * self.p1 * u + 2.0 * self.p2 * v,
            2.0 * u * v * dradial + 2.0 * self.p1 * u + 2.0 * self.p2 * v,
            radial + 2.0 * v * v * dradial + 6.0 * self.p1 * v + 2.0 * self.p2 * u,
        );
        (d, j)
    }

    fn undistort(&self, distorted: &Normalized, start: &Normalized) -> Option<Normalized> {
        let target = distorted.point().coords;
        let mut x = start.point().coords;
        for _ in 0..MAX_ITERATIONS {
            let (d, [a, b, c, e], det) = invert_local(self.with_jacobian(x.x, x.y));
            if det.abs() <= 1e-12 {
                return None;
            }
            let r = target - d;
            let step = Vector2::new(a * r.x + b * r.y, c * r.x + e * r.y);
            x += step;
            if !x.iter().all(|c| c.is_finite()) {
                return None;
            }
            if step.amax() < STEP_TOLERANCE {
                return Some(Normalized::new(x.x, x.y));
            }
        }
        None
    }
}

impl Fisheye {
    /// `theta_d(theta)`.
    fn theta_d(&self, theta: f64) -> f64 {
        let t2 = theta * theta;
        theta * (1.0 + t2 * (self.k1 + t2 * (self.k2 + t2 * (self.k3 + t2 * self.k4))))
    }

    /// `D(x)` and its Jacobian: `D(x) = s(r) x` with `s = theta_d(atan r) / r`, so
    /// `J = s I + s'(r) x x^T / r`, `s' = (theta_d'(theta) / (1 + r^2) - s) / r`.
    fn with_jacobian(&self, x: &Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>) {
        let r2 = x.norm_squared();
        if r2 < 1e-24 {
            return (*x, Matrix2::identity()); // s = 1 and s' = 0 at the axis
        }
        let r = r2.sqrt();
        let theta = r.atan();
        let t2 = theta * theta;
        let s = self.theta_d(theta) / r;
        let slope = 1.0
            + t2 * (3.0 * self.k1
                + t2 * (5.0 * self.k2 + t2 * (7.0 * self.k3 + t2 * 9.0 * self.k4)));
        let ds_over_r = (slope / (1.0 + r2) - s) / r2;
        (
            x * s,
            Matrix2::identity() * s + x * x.transpose() * ds_over_r,
        )
    }

    fn undistort(&self, distorted: &Normalized, start: &Normalized) -> Option<Normalized> {
        let rd = distorted.x.hypot(distorted.y);
        if rd < 1e-12 {
            return Some(*distorted);
        }
        let r_start = start.x.hypot(start.y);
        let mut theta = r_start.atan();
        // A step in theta moves the pinhole radius by (1 + r^2) times as much (r near the
        // start's, in the one or two iterations of a warm start).
        let stretch = 1.0 + r_start * r_start;
        for _ in 0..MAX_ITERATIONS {
            let t2 = theta * theta;
            let slope = 1.0
                + t2 * (3.0 * self.k1
                    + t2 * (5.0 * self.k2 + t2 * (7.0 * self.k3 + t2 * 9.0 * self.k4)));
            let step = (rd - self.theta_d(theta)) / slope;
            theta += step;
            if !theta.is_finite() || !(0.0..std::f64::consts::FRAC_PI_2).contains(&theta) {
                return None;
            }
            if step.abs() * stretch < STEP_TOLERANCE {
                let scale = theta.tan() / rd;
                return Some(Normalized::new(distorted.x * scale, distorted.y * scale));
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The Jacobian against central differences.
    #[test]
    fn the_fisheye_jacobian_is_the_derivative() {
        let f = Fisheye {
            k1: 0.12,
            k2: -0.08,
            k3: 0.03,
            k4: -0.005,
        };
        for &(u, v) in &[(0.1, -0.2), (0.5, 0.3), (-0.6, 0.4), (1e-7, 2e-7)] {
            let x = Vector2::new(u, v);
            let (d, j) = f.with_jacobian(&x);
            let want = Distortion::Fisheye(f).distort(&Normalized::new(u, v));
            assert!((d - want.point().coords).amax() < 1e-15);
            let h = 1e-6;
            for c in 0..2 {
                let e = Vector2::from_fn(|i, _| if i == c { h } else { 0.0 });
                let numeric =
                    (f.with_jacobian(&(x + e)).0 - f.with_jacobian(&(x - e)).0) / (2.0 * h);
                assert!((numeric - j.column(c)).amax() < 1e-8, "{numeric} vs {j}");
            }
        }
    }

    #[test]
    fn the_brown_jacobian_is_the_derivative() {
        let b = Brown {
            k1: -0.3,
            k2: 0.12,
            k3: -0.02,
            p1: 0.001,
            p2: -0.002,
        };
        for &(u, v) in &[(0.1, -0.2), (0.5, 0.3), (-0.6, 0.4)] {
            let (_, j) = b.with_jacobian(u, v);
            let h = 1e-6;
            for c in 0..2 {
                let (dp, dm) = if c == 0 {
                    (b.with_jacobian(u + h, v).0, b.with_jacobian(u - h, v).0)
                } else {
                    (b.with_jacobian(u, v + h).0, b.with_jacobian(u, v - h).0)
                };
                let numeric = (dp - dm) / (2.0 * h);
                assert!((numeric - j.column(c)).amax() < 1e-8, "{numeric} vs {j}");
            }
        }
    }
}
