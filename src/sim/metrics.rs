//! Run metrics, accumulated step by step in constant memory (no per-step allocation).

use super::StepRecord;
use crate::geometry::{Intrinsics, Pixel, Twist};
use crate::scene::Scene;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// The metrics of `summary.json` (docs/output.md for each field).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Length of the camera path, metres.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub path_length: f64,
    /// Distance from the start camera centre to the goal centre, metres.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub straight_distance: f64,
    /// `path_length / straight_distance` (1 for a straight path; NaN when the start is the goal).
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub path_length_ratio: f64,
    /// Largest distance of the camera centre from the segment start -> goal, metres.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub max_path_deviation: f64,
    /// Mean and largest distance of a feature's true pixel from the segment between its start
    /// and goal pixels, over the steps it is measured, pixels.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub mean_image_deviation_px: f64,
    /// Largest such distance, pixels.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub max_image_deviation_px: f64,
    /// Largest distance of the reference feature's true pixel from the segment between its
    /// start and goal pixels (the paper's Fig. 5 claim: the proposed law keeps it straight),
    /// pixels; NaN when no feature is seen at the start and the goal. The reference feature is
    /// the same for every law: `[control] reference_feature`, or else the feature seen at the
    /// start and the goal whose goal pixel is nearest the principal point (the proposed law's
    /// first choice).
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub max_reference_deviation_px: f64,
    /// Smallest distance of any measured feature to the image border, pixels.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub min_border_distance_px: f64,
    /// Feature-steps in which a feature of the goal image was not measured.
    pub lost_feature_steps: u64,
    /// Of those, the feature-steps out of view (outside the image or behind the camera), as
    /// opposed to hidden by another plane or its own.
    pub out_of_view_feature_steps: u64,
    /// Times a measured feature left the view (measured at one step, out of view at the next).
    pub view_exits: u64,
    /// Largest step-to-step change of the applied twist: whole 6-vector, linear part (m/s),
    /// angular part (rad/s).
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub max_twist_jump: f64,
    /// Largest change of the linear part, m/s.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub max_twist_jump_v: f64,
    /// Largest change of the angular part, rad/s.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub max_twist_jump_w: f64,
    /// The image tracker's errors, for runs on images (`[sensor] kind = "klt"`); absent for
    /// the synthetic tracker, whose errors are the ones `[noise]` injects.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tracking: Option<TrackingErrors>,
}

/// The tracking error of a run on images: the distance between a tracked feature's measured
/// pixel and its true one (`|(u, v) - (u_true, v_true)|` of `features.csv`), over the
/// feature-steps it is measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackingErrors {
    /// Mean over every measured feature-step, pixels (NaN when none is measured).
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub mean_px: f64,
    /// Largest, pixels.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub max_px: f64,
    /// Mean over the features measured at the last step: the drift the run ends with, pixels.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub final_mean_px: f64,
}

impl TrackingErrors {
    /// Their columns in `servo compare` and in a batch's `runs.csv`.
    pub const COLUMNS: [&'static str; 3] = [
        "mean_tracking_error_px",
        "max_tracking_error_px",
        "final_tracking_error_px",
    ];

    /// Their cells in [`TrackingErrors::COLUMNS`]' order, `None` where undefined.
    pub fn cells(&self) -> [Option<f64>; 3] {
        [self.mean_px, self.max_px, self.final_mean_px].map(|x| x.is_finite().then_some(x))
    }
}

/// Sums of [`TrackingErrors`] over the steps.
#[derive(Debug, Clone, Default)]
struct TrackingSums {
    sum: f64,
    count: u64,
    max: f64,
    last_sum: f64,
    last_count: u64,
}

/// Accumulates [`Metrics`] over the steps of a run.
#[derive(Debug, Clone)]
pub struct MetricsAccumulator {
    camera: Intrinsics,
    goal_centre: Vector3<f64>,
    start_centre: Option<Vector3<f64>>,
    last_centre: Option<Vector3<f64>>,
    /// Per feature, the pixel segment start -> goal (for features seen at the start and goal).
    segments: Vec<Option<(Pixel, Pixel)>>,
    goal_seen: Vec<bool>,
    measured: Vec<bool>,
    last_twist: Option<Twist>,
    /// `[control] reference_feature`, then the feature [`Metrics::max_reference_deviation_px`]
    /// follows (set at the first step).
    pinned_reference: Option<usize>,
    reference: Option<usize>,
    m: Metrics,
    image_dev_sum: f64,
    image_dev_count: u64,
    /// Kept for runs on images only.
    tracking: Option<TrackingSums>,
}

/// Distance from `p` to the segment `a -> b` in any dimension.
fn segment_distance<const D: usize>(
    p: &nalgebra::SVector<f64, D>,
    a: &nalgebra::SVector<f64, D>,
    b: &nalgebra::SVector<f64, D>,
) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let s = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * s)).norm()
}

impl MetricsAccumulator {
    /// An accumulator for a run of `scene` towards the goal image `goal_px`.
    pub fn new(scene: &Scene, goal_px: &[Option<Pixel>]) -> Self {
        Self {
            camera: *scene.camera,
            goal_centre: scene.world_from_goal.translation.vector,
            start_centre: None,
            last_centre: None,
            segments: vec![None; goal_px.len()],
            goal_seen: goal_px.iter().map(Option::is_some).collect(),
            measured: vec![false; goal_px.len()],
            last_twist: None,
            pinned_reference: scene.control.reference_feature,
            reference: None,
            m: Metrics {
                path_length: 0.0,
                straight_distance: 0.0,
                path_length_ratio: f64::NAN,
                max_path_deviation: 0.0,
                mean_image_deviation_px: 0.0,
                max_image_deviation_px: 0.0,
                max_reference_deviation_px: f64::NAN,
                min_border_distance_px: f64::INFINITY,
                lost_feature_steps: 0,
                out_of_view_feature_steps: 0,
                view_exits: 0,
                max_twist_jump: 0.0,
                max_twist_jump_v: 0.0,
                max_twist_jump_w: 0.0,
                tracking: None,
            },
            image_dev_sum: 0.0,
            image_dev_count: 0,
            tracking: scene.on_images().then(TrackingSums::default),
        }
    }

    /// Adds one step; `applied` says whether its twist was applied (not a final row).
    pub fn record(&mut self, rec: &StepRecord, applied: bool) {
        let c = rec.world_from_camera.translation.vector;
        let start = *self.start_centre.get_or_insert(c);
        if rec.step == 0 {
            for (f, seg) in self.segments.iter_mut().enumerate() {
                if let (Some(s), Some(g)) = (rec.frame.true_px[f], rec.goal_px[f]) {
                    *seg = Some((s, g));
                }
            }
            let principal = Pixel::new(self.camera.cx, self.camera.cy);
            let seen = |f: usize| self.segments[f].is_some();
            self.reference = match self.pinned_reference {
                Some(f) => Some(f).filter(|&f| f < self.segments.len() && seen(f)),
                None => (0..self.segments.len())
                    .filter(|&f| seen(f))
                    .min_by(|&a, &b| {
                        let d = |f: usize| (self.segments[f].expect("seen").1 - principal).norm();
                        d(a).total_cmp(&d(b))
                    }),
            };
            if self.reference.is_some() {
                self.m.max_reference_deviation_px = 0.0;
            }
        }
        if let Some(last) = self.last_centre {
            self.m.path_length += (c - last).norm();
        }
        self.last_centre = Some(c);
        let m = &mut self.m;
        m.max_path_deviation =
            m.max_path_deviation
                .max(segment_distance(&c, &start, &self.goal_centre));
        let cam = &rec.frame;
        for (f, px) in cam.true_px.iter().enumerate() {
            if self.measured[f] && cam.out_of_view[f] {
                m.view_exits += 1;
            }
            self.measured[f] = px.is_some();
            match px {
                Some(px) => {
                    m.min_border_distance_px = m
                        .min_border_distance_px
                        .min(self.camera.border_distance(px));
                    if let Some((s, g)) = &self.segments[f] {
                        let d = segment_distance(&px.coords, &s.coords, &g.coords);
                        self.image_dev_sum += d;
                        self.image_dev_count += 1;
                        m.max_image_deviation_px = m.max_image_deviation_px.max(d);
                        if self.reference == Some(f) {
                            m.max_reference_deviation_px = m.max_reference_deviation_px.max(d);
                        }
                    }
                }
                None if self.goal_seen[f] => {
                    m.lost_feature_steps += 1;
                    m.out_of_view_feature_steps += cam.out_of_view[f] as u64;
                }
                None => {}
            }
        }
        if let Some(t) = &mut self.tracking {
            (t.last_sum, t.last_count) = (0.0, 0);
            for (px, truth) in cam.measured.px.iter().zip(&cam.true_px) {
                if let (Some(px), Some(truth)) = (px, truth) {
                    let e = (*px - *truth).norm();
                    t.sum += e;
                    t.count += 1;
                    t.max = t.max.max(e);
                    t.last_sum += e;
                    t.last_count += 1;
                }
            }
        }
        if applied {
            if let Some(last) = self.last_twist {
                let d = *rec.twist - last;
                m.max_twist_jump = m.max_twist_jump.max(d.norm());
                m.max_twist_jump_v = m.max_twist_jump_v.max(d.linear().norm());
                m.max_twist_jump_w = m.max_twist_jump_w.max(d.angular().norm());
            }
            self.last_twist = Some(*rec.twist);
        }
    }

    /// The metrics of the steps seen.
    pub fn finish(mut self) -> Metrics {
        let start = self.start_centre.unwrap_or(self.goal_centre);
        self.m.straight_distance = (start - self.goal_centre).norm();
        if self.m.straight_distance > 0.0 {
            self.m.path_length_ratio = self.m.path_length / self.m.straight_distance;
        }
        if self.image_dev_count > 0 {
            self.m.mean_image_deviation_px = self.image_dev_sum / self.image_dev_count as f64;
        }
        self.m.tracking = self.tracking.map(|t| TrackingErrors {
            mean_px: t.sum / t.count as f64,
            max_px: if t.count > 0 { t.max } else { f64::NAN },
            final_mean_px: t.last_sum / t.last_count as f64,
        });
        self.m
    }
}
