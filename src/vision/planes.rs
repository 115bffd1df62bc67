//! The per-plane half of a step (paper section 3, algorithm steps 1-3): every plane's
//! correspondences and homography, its measures (transfer error, border distance, hull area
//! and its rate), the bases and the weights. [`PlaneObserver::observe`] hands the step's result
//! on as a [`PlaneSet`], a view that lives until the next step is observed: an estimator reads
//! only the planes of the step it is given.

use super::homography::{self, Homography, RobustScratch};
use super::{hull_area, one_sided, VisionParams, WeightRow, MIN_WEIGHT};
use crate::geometry::{Normalized, Pixel};
use crate::model::{BelievedCamera, PlaneLabel};
use crate::world::Measurement;

/// A fit whose scale-free determinant is below this (in magnitude) is invalid: its features
/// have collapsed to a line (or a line and one point: 1e-17), a degenerate DLT whose matrix can
/// have a norm in the thousands. It leaves `H_res` at once.
pub const INVALID_DET: f64 = 1e-6;

/// Most a plane's share of `H_res` changes in a step while its fit stays valid: a share whose
/// weights fall fades out (the low-pass alone moves a share of 0.25 by 0.05 at its first step).
pub const MAX_SHARE_STEP: f64 = 0.05;

/// A plane's target share of `H_res` below this is cut to 0 (the weights stage).
const MIN_SHARE: f64 = 0.01;

/// Inlier threshold of the robust fit (`[vision] robust = true`), pixels of transfer error.
const ROBUST_INLIER_PX: f64 = 2.0;

/// A plane out of the bases replaces the weakest basis only when its hull is this many times
/// larger (hysteresis: two planes of about the same area do not swap bases at every step).
const BASIS_SWAP_AREA: f64 = 1.5;

/// The stages of [`PlaneObserver::observe_staged`], in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObserveStage {
    /// Every plane's correspondences and homography (the DLTs).
    Dlts,
    /// Every plane's reprojection error, border distance, hull area and its rate.
    PlaneMeasures,
    /// Basis selection and the weights.
    Weights,
}

/// One plane's state: this step's fit and measures, and what carries over to the next step
/// (the previous hull area, the low-passed area rate and share, the basis selection).
#[derive(Debug, Clone, Default)]
struct PlaneState {
    h: Option<Homography>,
    row: WeightRow,
    prev_area: Option<f64>,
    border: f64,
    /// The sorted order of the plane's image points at the last step ([`hull_area`]).
    hull_order: Vec<usize>,
    /// Range of this plane's correspondences in the observer's buffers.
    range: std::ops::Range<usize>,
    /// Its share left `H_res` at once at this step: its fit became invalid ([`INVALID_DET`]).
    left: bool,
}

/// The per-plane stages and their state across steps, with buffers reused from step to step.
#[derive(Debug, Clone)]
pub struct PlaneObserver {
    params: VisionParams,
    camera: BelievedCamera,
    planes: Vec<PlaneState>,
    feature_ranges: Vec<std::ops::Range<usize>>,
    cur: Vec<Normalized>,
    goal: Vec<Normalized>,
    px: Vec<Pixel>,
    hull: Vec<Pixel>,
    robust: RobustScratch,
}

/// One step's planes, as [`PlaneObserver::observe`] leaves them: per plane its correspondences
/// (normalised, current and goal), homography (current -> goal) and weight row. It borrows the
/// observer, so it cannot outlive its step.
#[derive(Debug, Clone, Copy)]
pub struct PlaneSet<'a> {
    planes: &'a [PlaneState],
    cur: &'a [Normalized],
    goal: &'a [Normalized],
    camera: &'a BelievedCamera,
}

impl<'a> PlaneSet<'a> {
    /// The number of planes (every plane of the scene, seen or not).
    pub fn len(&self) -> usize {
        self.planes.len()
    }

    /// Whether the scene has no plane.
    pub fn is_empty(&self) -> bool {
        self.planes.is_empty()
    }

    /// Plane `i`'s weight row.
    pub fn row(&self, i: usize) -> &'a WeightRow {
        &self.planes[i].row
    }

    /// Every plane's weight row, in plane order.
    pub fn rows(&self) -> impl Iterator<Item = &'a WeightRow> + 'a {
        self.planes.iter().map(|p| &p.row)
    }

    /// Plane `i`'s homography (current -> goal, normalised), if it has one (4 correspondences).
    pub fn homography(&self, i: usize) -> Option<&'a Homography> {
        self.planes[i].h.as_ref()
    }

    /// Plane `i`'s correspondences: normalised coordinates measured now and in the goal image.
    pub fn correspondences(&self, i: usize) -> (&'a [Normalized], &'a [Normalized]) {
        let range = self.planes[i].range.clone();
        (&self.cur[range.clone()], &self.goal[range])
    }

    /// Every plane's correspondences, plane after plane.
    pub fn all_correspondences(&self) -> (&'a [Normalized], &'a [Normalized]) {
        (self.cur, self.goal)
    }

    /// Whether plane `i`'s share left `H_res` at once at this step, its fit invalid
    /// ([`INVALID_DET`]).
    pub fn left_at_once(&self, i: usize) -> bool {
        self.planes[i].left
    }

    /// The camera the correspondences were normalised with.
    pub fn camera(&self) -> &'a BelievedCamera {
        self.camera
    }
}

impl PlaneObserver {
    /// An observer of `planes` seen through `camera`.
    pub fn new(params: VisionParams, camera: BelievedCamera, planes: &[PlaneLabel]) -> Self {
        let n: usize = planes.iter().map(|p| p.features.len()).sum();
        Self {
            params,
            camera,
            planes: (0..planes.len())
                .map(|i| PlaneState {
                    row: WeightRow {
                        plane: i,
                        ..Default::default()
                    },
                    hull_order: Vec::with_capacity(planes[i].features.len()),
                    ..Default::default()
                })
                .collect(),
            feature_ranges: planes.iter().map(|p| p.features.clone()).collect(),
            cur: Vec::with_capacity(n),
            goal: Vec::with_capacity(n),
            px: Vec::with_capacity(n),
            hull: Vec::with_capacity(n),
            robust: RobustScratch::default(),
        }
    }

    /// One step on the sensor's measurement (`goal_px`: the goal image, `dt`: the period since the
    /// last step): every plane's homography, measures and weights, the bases.
    pub fn observe(
        &mut self,
        measured: &Measurement,
        goal_px: &[Option<Pixel>],
        dt: f64,
    ) -> PlaneSet<'_> {
        self.observe_staged(measured, goal_px, dt, |_| {})
    }

    /// [`PlaneObserver::observe`], calling `done` after each of its stages (in this order: the
    /// DLTs, the planes' measures, the weights), for a stopwatch.
    pub fn observe_staged(
        &mut self,
        measured: &Measurement,
        goal_px: &[Option<Pixel>],
        dt: f64,
        mut done: impl FnMut(ObserveStage),
    ) -> PlaneSet<'_> {
        self.fit_planes(measured, goal_px);
        done(ObserveStage::Dlts);
        self.plane_measures(dt);
        done(ObserveStage::PlaneMeasures);
        self.select();
        self.weigh(dt);
        done(ObserveStage::Weights);
        PlaneSet {
            planes: &self.planes,
            cur: &self.cur,
            goal: &self.goal,
            camera: &self.camera,
        }
    }

    /// Every plane's correspondences (normalised coordinates, measured now and in the goal
    /// image) and, from 4 of them, its homography by the DLT, scaled, signed and with its
    /// scale-free determinant.
    fn fit_planes(&mut self, measured: &Measurement, goal_px: &[Option<Pixel>]) {
        self.cur.clear();
        self.goal.clear();
        self.px.clear();
        let cam = self.camera;
        for (i, features) in self.feature_ranges.iter().enumerate() {
            let start = self.cur.len();
            for f in features.clone() {
                if let (Some(m), Some(g)) = (measured.px[f], goal_px[f]) {
                    self.cur.push(cam.to_normalized(&m));
                    self.goal.push(cam.to_normalized(&g));
                    self.px.push(m);
                }
            }
            let state = &mut self.planes[i];
            state.range = start..self.cur.len();
            let (cur, goal) = (
                &self.cur[state.range.clone()],
                &self.goal[state.range.clone()],
            );
            state.row.points = cur.len();
            let fit = if cur.len() < 4 {
                None
            } else if self.params.robust {
                homography::estimate_robust(
                    cur,
                    goal,
                    cam.fx,
                    cam.fy,
                    ROBUST_INLIER_PX,
                    &mut self.robust,
                )
            } else {
                homography::estimate_fit(cur, goal)
            };
            // A robust fit's outliers take no further part: neither in the plane's measures
            // (its reprojection weight) nor in the estimate.
            if self.params.robust && fit.is_some() {
                let mut kept = start;
                for (k, &inlier) in self.robust.inliers().iter().enumerate() {
                    if inlier {
                        self.cur[kept] = self.cur[start + k];
                        self.goal[kept] = self.goal[start + k];
                        self.px[kept] = self.px[start + k];
                        kept += 1;
                    }
                }
                self.cur.truncate(kept);
                self.goal.truncate(kept);
                self.px.truncate(kept);
                state.range = start..kept;
                state.row.points = kept - start;
            }
            state.h = fit.map(|f| f.h);
            state.row.det = fit.map_or(f64::NAN, |f| f.det);
        }
    }

    /// Per plane with a homography, its RMS transfer error, the border distance of its feature
    /// centroid, the area of its features' hull and the low-passed rate of that area.
    fn plane_measures(&mut self, dt: f64) {
        let cam = self.camera;
        for state in &mut self.planes {
            let Some(h) = state.h else {
                state.prev_area = None;
                state.row.reproj_err = f64::NAN;
                state.row.area_rate = f64::NAN;
                continue;
            };
            let range = state.range.clone();
            let (cur, goal, px) = (
                &self.cur[range.clone()],
                &self.goal[range.clone()],
                &self.px[range],
            );
            state.row.reproj_err = homography::rms_transfer_px(&h, cur, goal, cam.fx, cam.fy);
            let centroid = px
                .iter()
                .fold(nalgebra::Vector2::zeros(), |a, p| a + p.coords)
                / px.len() as f64;
            state.border = cam.border_distance(&Pixel::new(centroid.x, centroid.y));
            let area = hull_area(px, &mut state.hull_order, &mut self.hull);
            // Relative rate (A_k - A_k-1) / (A_k-1 dt), low-passed over `area_smoothing_s` so
            // that a persistent decrease (occlusion or exit coming) counts, not one lost point.
            let instant = match state.prev_area {
                Some(a) if a > 0.0 && dt > 0.0 => (area - a) / (a * dt),
                _ => 0.0,
            };
            let alpha = if self.params.area_smoothing_s > 0.0 {
                (dt / self.params.area_smoothing_s).min(1.0)
            } else {
                1.0
            };
            let previous = if state.prev_area.is_some() && state.row.area_rate.is_finite() {
                state.row.area_rate
            } else {
                0.0
            };
            state.row.area_rate = previous + alpha * (instant - previous);
            state.prev_area = Some(area);
        }
    }

    /// Basis selection (paper, algorithm step 3): up to `max_bases` planes with a homography
    /// whose feature centroid is at least `border_margin_px` inside the image, by image area.
    /// The selection is kept while its planes stay eligible; a newcomer replaces the weakest
    /// basis only when its area is 1.5 times larger (hysteresis), one change a step.
    fn select(&mut self) {
        let margin = self.params.border_margin_px;
        let eligible = |p: &PlaneState| p.h.is_some() && p.border >= margin;
        let area = |p: &PlaneState| p.prev_area.unwrap_or(0.0);
        for p in &mut self.planes {
            if !eligible(p) {
                p.row.selected = false;
            }
        }
        let max = self.params.max_bases;
        loop {
            let count = self.planes.iter().filter(|p| p.row.selected).count();
            let best_out = (0..self.planes.len())
                .filter(|&i| !self.planes[i].row.selected && eligible(&self.planes[i]))
                .max_by(|&a, &b| area(&self.planes[a]).total_cmp(&area(&self.planes[b])));
            let Some(best_out) = best_out else { break };
            if count < max {
                self.planes[best_out].row.selected = true;
                continue;
            }
            let weakest = (0..self.planes.len())
                .filter(|&i| self.planes[i].row.selected)
                .min_by(|&a, &b| area(&self.planes[a]).total_cmp(&area(&self.planes[b])));
            if let Some(w) = weakest {
                if area(&self.planes[best_out]) > BASIS_SWAP_AREA * area(&self.planes[w]) {
                    self.planes[w].row.selected = false;
                    self.planes[best_out].row.selected = true;
                }
            }
            break;
        }
        // No plane far enough from the border: fall back to every plane with a homography.
        if !self.planes.iter().any(|p| p.row.selected) {
            for p in &mut self.planes {
                p.row.selected = p.h.is_some();
            }
        }
    }

    /// The weights of section 3.1, multiplied per plane, normalised, low-passed
    /// (docs/conventions.md, "The weights").
    ///
    /// Each family (reprojection error, scale-free determinant, area rate) is a one-sided
    /// normal in [0, 1], and a plane's weight is their product: it counts only when all three
    /// constraints accept it (a sum would keep up to 2/3 of a share for a plane whose
    /// determinant weight is 0, and `H_res` would still contain the degenerate homography).
    ///
    /// A plane whose weights fall fades out with the low-pass, its share moving by at most
    /// [`MAX_SHARE_STEP`] a step (below [`MIN_WEIGHT`] its target share is 0). A plane whose fit
    /// is invalid (no homography, a non-finite error, a scale-free determinant below
    /// [`INVALID_DET`]: features lost down to a line and one more) leaves at once, and
    /// [`PlaneSet::left_at_once`] says so for the step's events: even a fading share of a
    /// degenerate fit steers `H_res`.
    fn weigh(&mut self, dt: f64) {
        let p = self.params;
        let mut total = 0.0;
        for s in &mut self.planes {
            let r = &mut s.row;
            if s.h.is_none() {
                (r.w_reproj, r.w_det, r.w_area) = (0.0, 0.0, 0.0);
                continue;
            }
            r.w_reproj = one_sided(r.reproj_err, p.reproj_thres_px, p.reproj_sigma_px, true);
            // |D|: a two-sided plane seen from its other side has det < 0 and is valid data;
            // the degeneracy is |D| -> 0 (camera centre at the plane, or the plane edge-on).
            r.w_det = one_sided(r.det.abs(), p.det_thres, p.det_sigma, false);
            r.w_area = one_sided(r.area_rate, p.area_rate_thres, p.area_rate_sigma, false);
            if r.selected {
                total += r.product();
            }
        }
        let alpha = if p.smoothing_s > 0.0 {
            (dt / p.smoothing_s).min(1.0)
        } else {
            1.0
        };
        let first = self.planes.iter().all(|s| s.row.lambda == 0.0);
        let mut sum = 0.0;
        for s in &mut self.planes {
            let invalid =
                s.h.is_none() || !s.row.reproj_err.is_finite() || s.row.det.abs() < INVALID_DET;
            s.left = invalid && s.row.lambda > 0.0;
            let r = &mut s.row;
            // A share too small to matter (with many bases) is cut to 0; the low-pass then
            // takes lambda there smoothly.
            let share = if r.selected && total > 0.0 {
                r.product() / total
            } else {
                0.0
            };
            let target = if share < MIN_SHARE || r.product() < MIN_WEIGHT {
                0.0
            } else {
                share
            };
            r.lambda = if invalid {
                0.0
            } else if first {
                target
            } else {
                r.lambda + (alpha * (target - r.lambda)).clamp(-MAX_SHARE_STEP, MAX_SHARE_STEP)
            };
            // A fading share is cut once below MIN_SHARE (a change of at most 0.01).
            if r.lambda < 1e-9 || (target == 0.0 && r.lambda < MIN_SHARE) {
                r.lambda = 0.0;
            }
            sum += r.lambda;
        }
        if sum > 0.0 {
            self.planes.iter_mut().for_each(|s| s.row.lambda /= sum);
        }
    }
}
