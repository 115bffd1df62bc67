//! Pinhole camera intrinsics: pixels `(u, v)` and normalised image coordinates `(x, y)`,
//! `u = fx x + cx`, `v = fy y + cy`, with `(x, y, 1) = P / Z` for a point `P` in the camera frame.

use nalgebra::{Matrix3, Point2, Vector3};

/// Pinhole intrinsics and image size, in pixels. No distortion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// The calibration matrix `K`.
    pub fn k(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Pixel of a point in the camera frame, or `None` when it is not in front of the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<Point2<f64>> {
        if p.z <= 1e-9 {
            return None;
        }
        Some(self.to_pixel(&Point2::new(p.x / p.z, p.y / p.z)))
    }

    /// Normalised coordinates `K^-1 (u, v, 1)` of a pixel.
    pub fn to_normalized(&self, px: &Point2<f64>) -> Point2<f64> {
        Point2::new((px.x - self.cx) / self.fx, (px.y - self.cy) / self.fy)
    }

    /// Pixel `K (x, y, 1)` of normalised coordinates.
    pub fn to_pixel(&self, m: &Point2<f64>) -> Point2<f64> {
        Point2::new(self.fx * m.x + self.cx, self.fy * m.y + self.cy)
    }

    /// Whether a pixel lies inside the image rectangle `[0, width] x [0, height]`.
    pub fn contains(&self, px: &Point2<f64>) -> bool {
        px.x >= 0.0 && px.y >= 0.0 && px.x <= self.width as f64 && px.y <= self.height as f64
    }

    /// Distance of a pixel to the nearest image border (negative outside the image).
    pub fn border_distance(&self, px: &Point2<f64>) -> f64 {
        px.x.min(px.y)
            .min(self.width as f64 - px.x)
            .min(self.height as f64 - px.y)
    }
}
