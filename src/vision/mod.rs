//! The vision pipeline of the paper (sections 2-3): one homography per planar region, weights
//! from reprojection error, scale-free determinant and area rate, the fused homography
//! `H_res = sum lambda_i H_i` (eq. 3), and its decomposition.

pub mod decomposition;
pub mod gram;
pub mod homography;
pub mod parallax;
mod pipeline;
pub mod subspace;
pub mod sym3;

pub use decomposition::{decompose, Motion, Rule, Solutions};
use nalgebra::Point2;
pub use pipeline::{Estimate, Pipeline, Source, VisionError, VisionParams};

/// The one-sided normal weight of section 3.1: 1 on the good side of `threshold`,
/// `exp(-(x - threshold)^2 / (2 sigma^2))` beyond it. `large_is_bad` says which side is bad.
pub fn one_sided(x: f64, threshold: f64, sigma: f64, large_is_bad: bool) -> f64 {
    let beyond = if large_is_bad {
        x > threshold
    } else {
        x < threshold
    };
    if !x.is_finite() {
        return 0.0;
    }
    if beyond {
        (-(x - threshold).powi(2) / (2.0 * sigma * sigma)).exp()
    } else {
        1.0
    }
}

/// Area of the convex hull of pixel points (Andrew's monotone chain). Sorts `points` in place;
/// `hull` is a reusable buffer.
pub fn hull_area(points: &mut [Point2<f64>], hull: &mut Vec<Point2<f64>>) -> f64 {
    if points.len() < 3 {
        return 0.0;
    }
    points.sort_unstable_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    let turn = |o: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>| (a - o).perp(&(b - o));
    hull.clear();
    for p in points.iter() {
        while hull.len() >= 2 && turn(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(*p);
    }
    let lower = hull.len() + 1;
    for p in points.iter().rev().skip(1) {
        while hull.len() >= lower && turn(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(*p);
    }
    hull.pop();
    let n = hull.len();
    let twice: f64 = (0..n)
        .map(|i| hull[i].coords.perp(&hull[(i + 1) % n].coords))
        .sum();
    0.5 * twice.abs()
}
