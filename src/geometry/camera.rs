//! Pinhole camera intrinsics: pixels `(u, v)` and normalised image coordinates `(x, y)`,
//! `u = fx x + cx`, `v = fy y + cy`, with `(x, y, 1) = P / Z` for a point `P` in the camera frame.

use nalgebra::{Matrix3, Point2, Vector2, Vector3};

/// An image point in pixels `(u, v)`: `u` right, `v` down, the origin at the top-left corner of
/// the image. Built by [`Pixel::new`] or [`Intrinsics::to_pixel`]; it reads as a `Point2` (`.x`
/// is `u`, `.y` is `v`) but is never taken for normalised coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pixel(Point2<f64>);

/// Normalised image coordinates `(x, y) = (X/Z, Y/Z)` of a point `(X, Y, Z)` in the camera
/// frame, `K^-1 (u, v, 1)`. Built by [`Normalized::new`] or [`Intrinsics::to_normalized`]; it
/// reads as a `Point2` but is never taken for pixels.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Normalized(Point2<f64>);

macro_rules! image_point {
    ($t:ident, $a:ident, $b:ident) => {
        impl $t {
            #[doc = concat!("The point `(", stringify!($a), ", ", stringify!($b), ")`.")]
            pub fn new($a: f64, $b: f64) -> Self {
                Self(Point2::new($a, $b))
            }

            /// Its coordinates as a plain point.
            pub fn point(&self) -> Point2<f64> {
                self.0
            }

            /// Whether both coordinates are finite.
            pub fn is_finite(&self) -> bool {
                self.0.x.is_finite() && self.0.y.is_finite()
            }
        }

        /// The point moved by a displacement in the same coordinates.
        impl std::ops::Add<Vector2<f64>> for $t {
            type Output = $t;
            fn add(self, d: Vector2<f64>) -> $t {
                Self(self.0 + d)
            }
        }

        /// Moves the point by a displacement in the same coordinates.
        impl std::ops::AddAssign<Vector2<f64>> for $t {
            fn add_assign(&mut self, d: Vector2<f64>) {
                self.0 += d;
            }
        }

        /// The displacement from `b` to `a`, `a - b`, in the same coordinates.
        impl std::ops::Sub for $t {
            type Output = Vector2<f64>;
            fn sub(self, b: $t) -> Vector2<f64> {
                self.0 - b.0
            }
        }

        impl std::fmt::Display for $t {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                self.0.fmt(f)
            }
        }

        impl std::ops::Deref for $t {
            type Target = Point2<f64>;
            fn deref(&self) -> &Point2<f64> {
                &self.0
            }
        }
    };
}

image_point!(Pixel, u, v);
image_point!(Normalized, x, y);

/// Pinhole intrinsics and image size, in pixels. No distortion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point, u, pixels.
    pub cx: f64,
    /// Principal point, v, pixels.
    pub cy: f64,
}

impl Intrinsics {
    /// The calibration matrix `K`.
    pub fn k(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Pixel of a point in the camera frame, or `None` when it is not in front of the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<Pixel> {
        if p.z <= 1e-9 {
            return None;
        }
        Some(self.to_pixel(&Normalized::new(p.x / p.z, p.y / p.z)))
    }

    /// Normalised coordinates `(x/z, y/z)` of a point in the camera frame, or `None` when it
    /// is not in front of the camera.
    pub fn project_normalized(&self, p: &Vector3<f64>) -> Option<Normalized> {
        (p.z > 1e-9).then(|| Normalized::new(p.x / p.z, p.y / p.z))
    }

    /// Normalised coordinates `K^-1 (u, v, 1)` of a pixel.
    pub fn to_normalized(&self, px: &Pixel) -> Normalized {
        Normalized::new((px.x - self.cx) / self.fx, (px.y - self.cy) / self.fy)
    }

    /// Pixel `K (x, y, 1)` of normalised coordinates.
    pub fn to_pixel(&self, m: &Normalized) -> Pixel {
        Pixel::new(self.fx * m.x + self.cx, self.fy * m.y + self.cy)
    }

    /// Whether a pixel lies inside the image rectangle `[0, width] x [0, height]`.
    pub fn contains(&self, px: &Pixel) -> bool {
        px.x >= 0.0 && px.y >= 0.0 && px.x <= self.width as f64 && px.y <= self.height as f64
    }

    /// Distance of a pixel to the nearest image border (negative outside the image).
    pub fn border_distance(&self, px: &Pixel) -> f64 {
        px.x.min(px.y)
            .min(self.width as f64 - px.x)
            .min(self.height as f64 - px.y)
    }
}

/// The interaction matrix of a normalised image point `x = (x, y)` of a static point at depth
/// `z` (camera frame): `x_dot = L xi` for the camera's twist `xi = (v, w)` in its own frame
/// (Chaumette and Hutchinson's `L_x`),
///
/// `L = [[-1/z, 0, x/z, x y, -(1 + x^2), y], [0, -1/z, y/z, 1 + y^2, -x y, -x]]`.
///
/// The one definition the laws use (IBVS stacks it, the proposed law inverts its rotation
/// about x and y, 2 1/2 D extends it with the log-depth row).
pub fn point_interaction(x: &Normalized, z: f64) -> nalgebra::Matrix2x6<f64> {
    let (u, w) = (x.x, x.y);
    nalgebra::Matrix2x6::new(
        -1.0 / z,
        0.0,
        u / z,
        u * w,
        -(1.0 + u * u),
        w,
        0.0,
        -1.0 / z,
        w / z,
        1.0 + w * w,
        -u * w,
        -u,
    )
}
