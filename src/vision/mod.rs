//! The vision pipeline of the paper (sections 2-3): one homography per planar region, weights
//! from reprojection error, scale-free determinant and area rate, the fused homography
//! `H_res = sum lambda_i H_i` (eq. 3), and its decomposition.

mod choice;
mod cholesky;
pub mod decomposition;
mod estimator;
pub mod estimators;
pub mod filter;
pub mod goal_normal;
pub mod gram;
pub mod homography;
pub mod nullspace;
pub mod parallax;
mod pipeline;
mod planes;
pub mod scale;
pub mod subspace;
pub mod sym3;
mod undistort;

use crate::geometry::Pixel;
pub use decomposition::{decompose, Motion, Rule, Solutions};
pub use estimator::{Estimate, Estimator, EstimatorKind, UnknownEstimator, VisionError};
pub use estimators::{make_estimator, PlaneChoice};
pub use goal_normal::GoalNormalMode;
pub use homography::Homography;
pub use pipeline::{Pipeline, Update};
pub use planes::{ObserveStage, PlaneObserver, PlaneSet, INVALID_DET, MAX_SHARE_STEP};
pub use scale::{GoalPlanes, PlaneSample, Scale};
pub use undistort::Undistorter;

/// Parameters of the pipeline (`[weights]` and `[vision]` in the scene file).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisionParams {
    /// Reprojection (RMS transfer) error threshold and sigma, pixels.
    pub reproj_thres_px: f64,
    /// Sigma of the reprojection weight beyond its threshold, pixels.
    pub reproj_sigma_px: f64,
    /// Scale-free determinant threshold and sigma.
    pub det_thres: f64,
    /// Sigma of the determinant weight beyond its threshold.
    pub det_sigma: f64,
    /// Relative area rate threshold and sigma, 1/s (negative: shrinking).
    pub area_rate_thres: f64,
    /// Sigma of the area-rate weight beyond its threshold, 1/s.
    pub area_rate_sigma: f64,
    /// Time constant of the low-pass on the area rate, seconds (0: none).
    pub area_smoothing_s: f64,
    /// A region whose feature centroid is closer than this to the image border is not a basis.
    pub border_margin_px: f64,
    /// Time constant of the low-pass on the weights, seconds (0: none).
    pub smoothing_s: f64,
    /// Most bases fused (the paper: 4).
    pub max_bases: usize,
    /// Trimmed refit against outliers in each homography.
    pub robust: bool,
    /// The estimator of the laws on the fused homography (`[vision] estimator`: joint or
    /// fused; the single-homography laws use the single-plane one).
    pub estimator: EstimatorKind,
    /// Where the planes' goal normals come from ([`goal_normal::GoalNormal`]).
    pub goal_normal: GoalNormalMode,
    /// What the filtered estimator believes of its measurements and motion.
    pub filter: filter::FilterBelief,
}

impl Default for VisionParams {
    fn default() -> Self {
        Self {
            reproj_thres_px: 1.0,
            reproj_sigma_px: 1.0,
            det_thres: 0.2,
            det_sigma: 0.06,
            area_rate_thres: -0.3,
            area_rate_sigma: 0.3,
            area_smoothing_s: 0.5,
            border_margin_px: 20.0,
            smoothing_s: 0.2,
            max_bases: 4,
            robust: false,
            estimator: EstimatorKind::Joint,
            goal_normal: GoalNormalMode::Learned,
            filter: filter::FilterBelief::default(),
        }
    }
}

/// Per-plane weight components of one step (the rows of `weights.csv`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WeightRow {
    /// The plane's index.
    pub plane: usize,
    /// Its share of `H_res` (eq. 3), after the low-pass.
    pub lambda: f64,
    /// The reprojection weight (section 3.1).
    pub w_reproj: f64,
    /// The determinant weight.
    pub w_det: f64,
    /// The area-rate weight.
    pub w_area: f64,
    /// RMS transfer error of its homography, pixels.
    pub reproj_err: f64,
    /// Scale-free determinant of its homography.
    pub det: f64,
    /// Relative rate of its hull's area, 1/s.
    pub area_rate: f64,
    /// Correspondences of its fit.
    pub points: usize,
    /// Whether it is one of the rank-4 basis planes.
    pub selected: bool,
}

impl WeightRow {
    /// The row's columns, by name, in the order of `weights.csv` (after `step`), of `/weights`
    /// and of `servo.Vision`'s dict: the plane, the seven [`WeightRow::numbers`], `points`,
    /// `selected`.
    pub const COLUMNS: [&'static str; 10] = [
        "plane",
        "lambda",
        "w_reproj",
        "w_det",
        "w_area",
        "reproj_err",
        "det",
        "area_rate",
        "points",
        "selected",
    ];

    /// The plane's weight before normalisation, `w_reproj w_det w_area`: 1 when all three
    /// constraints of section 3.1 accept its homography.
    pub fn product(&self) -> f64 {
        self.w_reproj * self.w_det * self.w_area
    }

    /// The seven numbers of the row, `lambda` to `area_rate` ([`WeightRow::COLUMNS`] 1 to 7).
    pub fn numbers(&self) -> [f64; 7] {
        [
            self.lambda,
            self.w_reproj,
            self.w_det,
            self.w_area,
            self.reproj_err,
            self.det,
            self.area_rate,
        ]
    }
}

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

/// Below this weight product the weights reject a plane's homography (a degenerate or garbage
/// fit can be far from the others, and even a small weight times a large difference would
/// steer the motion): it takes no part in `H_res` (the weights of [`PlaneObserver::observe`]),
/// in the joint estimate, or in the depths of [`Estimate::plane_motion`].
pub const MIN_WEIGHT: f64 = 0.05;

/// Area of the convex hull of pixel points, by Andrew's monotone chain.
///
/// The points are sorted along `u = x + HULL_SHEAR y` (then `y`), a direction no grid of
/// features is likely to be aligned with: sorted by `x`, the features of a column that the
/// camera sees upright have the same `x` but for the noise, and their order changes at every
/// step. The chain is the same in these sheared coordinates (a shear keeps the turns' signs).
/// `order` holds the sorted order of the previous call on the same plane and is re-sorted by
/// insertion: the image points barely move between steps, so this is a pass over the points
/// rather than a sort; past 4n shifts (the number of points changed and `order` was reset to
/// `0..n`) a full sort takes over, so a step is O(n log n) at worst. The line from the
/// first point `L` to the last `R` of that order splits the rest: the lower chain only needs
/// the points below it, the upper chain those above (a point on the other side, or on the
/// line, cannot be a vertex of that chain), so each chain walks about half the points. The
/// area is summed from the vertex smallest in `(x, y)`, counter-clockwise, so that it does not
/// depend on the sort direction. `hull` is a reusable buffer; its vertices end
/// counter-clockwise from `L`.
pub fn hull_area(points: &[Pixel], order: &mut Vec<usize>, hull: &mut Vec<Pixel>) -> f64 {
    let n = points.len();
    if n < 3 {
        return 0.0;
    }
    if order.len() != n {
        order.clear();
        order.extend(0..n);
    }
    let before = |i: usize, j: usize| {
        let (a, b) = (&points[i], &points[j]);
        let (ua, ub) = (a.x + HULL_SHEAR * a.y, b.x + HULL_SHEAR * b.y);
        ua < ub || (ua == ub && a.y < b.y)
    };
    // Insertion from the last step's order while it is nearly sorted (a few shifts a point);
    // beyond a budget of 4n shifts, a full sort (O(n log n), no allocation).
    let mut budget = 4 * n;
    'insertion: for k in 1..n {
        let key = order[k];
        let mut j = k;
        while j > 0 && before(key, order[j - 1]) {
            if budget == 0 {
                order[j] = key;
                order.sort_unstable_by(|&i, &j| {
                    if before(i, j) {
                        std::cmp::Ordering::Less
                    } else if before(j, i) {
                        std::cmp::Ordering::Greater
                    } else {
                        i.cmp(&j)
                    }
                });
                break 'insertion;
            }
            budget -= 1;
            order[j] = order[j - 1];
            j -= 1;
        }
        order[j] = key;
    }
    let turn = |o: &Pixel, a: &Pixel, b: &Pixel| (**a - **o).perp(&(**b - **o));
    let (left, right) = (points[order[0]], points[order[n - 1]]);
    // Lower chain, left to right, then the upper one back from the right.
    hull.clear();
    hull.push(left);
    let below = order[1..n - 1]
        .iter()
        .map(|&i| &points[i])
        .filter(|p| turn(&left, &right, p) < 0.0);
    for p in below.chain(std::iter::once(&right)) {
        while hull.len() >= 2 && turn(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(*p);
    }
    let lower = hull.len() + 1;
    let above = order[1..n - 1]
        .iter()
        .rev()
        .map(|&i| &points[i])
        .filter(|p| turn(&left, &right, p) > 0.0);
    for p in above.chain(std::iter::once(&left)) {
        while hull.len() >= lower && turn(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(*p);
    }
    hull.pop();
    let m = hull.len();
    let first = (1..m).fold(0, |k, i| {
        let (a, b) = (&hull[i], &hull[k]);
        if a.x < b.x || (a.x == b.x && a.y < b.y) {
            i
        } else {
            k
        }
    });
    let twice: f64 = (first..m)
        .chain(0..first)
        .map(|i| {
            let next = if i + 1 == m { 0 } else { i + 1 };
            hull[i].coords.perp(&hull[next].coords)
        })
        .sum();
    0.5 * twice.abs()
}

/// The slope of [`hull_area`]'s sort direction: `u = x + HULL_SHEAR y`.
const HULL_SHEAR: f64 = 0.2360679774997897;

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Points on the hull's edges, on the line from the first to the last sorted point and
    /// repeated ones (an integer grid, where every turn is exact) leave the area of the
    /// corners, and an order left from another set of points does not change it.
    #[test]
    fn hull_area_of_a_grid_is_the_area_of_its_corners() {
        let mut points: Vec<Pixel> = (0..25)
            .map(|k| Pixel::new(10.0 * (k % 5) as f64, 7.0 * (k / 5) as f64))
            .collect();
        points.push(points[12]);
        points.push(points[0]);
        let (mut order, mut hull) = (Vec::new(), Vec::new());
        assert_eq!(hull_area(&points, &mut order, &mut hull), 40.0 * 28.0);
        assert_eq!(hull.len(), 4, "{hull:?}");
        points.reverse();
        assert_eq!(hull_area(&points, &mut order, &mut hull), 40.0 * 28.0);
        // A grid whose columns run along the sort direction (equal `u` but for rounding).
        let sheared: Vec<Pixel> = points
            .iter()
            .map(|p| Pixel::new(p.x - HULL_SHEAR * p.y, p.y))
            .collect();
        let area = hull_area(&sheared, &mut order, &mut hull);
        assert!((area - 40.0 * 28.0).abs() < 1e-9, "{area}");
        // Collinear or coincident points have no area.
        let line: Vec<Pixel> = (0..6)
            .map(|k| Pixel::new(k as f64, 2.0 * k as f64))
            .collect();
        assert_eq!(hull_area(&line, &mut order, &mut hull), 0.0);
        assert_eq!(
            hull_area(&[Pixel::new(1.0, 1.0); 4], &mut order, &mut hull),
            0.0
        );
    }

    proptest! {
        /// The hull of a convex polygon's vertices and points inside it, shuffled, has the
        /// polygon's area (shoelace over the vertices in angle order), whatever order is left
        /// from an earlier call.
        #[test]
        fn hull_area_is_the_area_of_the_enclosing_convex_polygon(
            mut angles in proptest::collection::vec(0.0f64..std::f64::consts::TAU, 3..12),
            inside in proptest::collection::vec((0.0f64..1.0, 0.0f64..1.0), 0..30),
            radius in 1.0f64..300.0,
            shuffle in any::<u64>(),
            stale in any::<bool>(),
        ) {
            angles.sort_by(f64::total_cmp);
            let vertices: Vec<Pixel> = angles
                .iter()
                .map(|a| Pixel::new(320.0 + radius * a.cos(), 240.0 + radius * a.sin()))
                .collect();
            let n = vertices.len();
            let area = 0.5 * (0..n)
                .map(|i| vertices[i].coords.perp(&vertices[(i + 1) % n].coords))
                .sum::<f64>()
                .abs();
            // Points inside: on the triangle fan from vertex 0.
            let mut points = vertices.clone();
            for (k, (u, v)) in inside.iter().enumerate() {
                let (a, b, c) = (vertices[0], vertices[1 + k % (n - 2)], vertices[2 + k % (n - 2)]);
                let (u, v) = if u + v > 1.0 { (1.0 - u, 1.0 - v) } else { (*u, *v) };
                points.push(a + ((b - a) * u + (c - a) * v));
            }
            let len = points.len();
            for i in (1..len).rev() {
                points.swap(i, (shuffle.rotate_left(i as u32) as usize) % (i + 1));
            }
            // Left from an earlier call: a permutation of the right length (reversed: the most
            // work for the insertion), or of another length (reset).
            let mut order: Vec<usize> = if stale { (0..len).rev().collect() } else { vec![0, 1] };
            let mut hull = Vec::new();
            let got = hull_area(&points, &mut order, &mut hull);
            prop_assert!((got - area).abs() <= 1e-9 * area.max(1.0), "{got} vs {area}");
            // A second call reuses the order and gives the same bits.
            prop_assert_eq!(hull_area(&points, &mut order, &mut hull).to_bits(), got.to_bits());
        }
    }
}
