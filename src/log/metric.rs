//! The per-run metrics read from a `summary.json`, by one name each: the columns of a batch's
//! `runs.csv`, of `servo compare` and of the baselines `servo check` reads.

use super::Summary;
use std::fmt;

/// A per-run metric. Its [`Metric::name`] is its column everywhere.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Metric {
    /// Final translation error, metres.
    ErrT,
    /// Final rotation error, degrees.
    ErrRDeg,
    /// Final mean image error, pixels.
    ErrPx,
    /// Length of the camera centre's path, metres.
    PathLength,
    /// Distance from the start to the goal, metres.
    StraightDistance,
    /// Path length over the straight distance.
    PathLengthRatio,
    /// Largest distance of the camera centre from the straight path, metres.
    MaxPathDeviation,
    /// Mean over the features of their distance to their straight image lines, pixels.
    MeanImageDeviationPx,
    /// Largest distance of a feature from its straight image line, pixels.
    MaxImageDeviationPx,
    /// Largest distance of the reference point from its straight image line, pixels.
    MaxReferenceDeviationPx,
    /// Smallest distance of a measured feature to the image border, pixels.
    MinBorderDistancePx,
    /// Feature-steps a feature seen at the start was not measured.
    LostFeatureSteps,
    /// Feature-steps a feature was out of view.
    OutOfViewFeatureSteps,
    /// Times a feature left the view.
    ViewExits,
    /// Largest step-to-step change of the twist.
    MaxTwistJump,
    /// Largest step-to-step change of the linear velocity, m/s.
    MaxTwistJumpV,
    /// Largest step-to-step change of the angular velocity, rad/s.
    MaxTwistJumpW,
}

impl Metric {
    /// Every metric, in the order of `runs.csv`'s columns.
    pub const ALL: [Metric; 17] = [
        Metric::ErrT,
        Metric::ErrRDeg,
        Metric::ErrPx,
        Metric::PathLength,
        Metric::StraightDistance,
        Metric::PathLengthRatio,
        Metric::MaxPathDeviation,
        Metric::MeanImageDeviationPx,
        Metric::MaxImageDeviationPx,
        Metric::MaxReferenceDeviationPx,
        Metric::MinBorderDistancePx,
        Metric::LostFeatureSteps,
        Metric::OutOfViewFeatureSteps,
        Metric::ViewExits,
        Metric::MaxTwistJump,
        Metric::MaxTwistJumpV,
        Metric::MaxTwistJumpW,
    ];

    /// Its column name.
    pub fn name(self) -> &'static str {
        match self {
            Metric::ErrT => "err_t",
            Metric::ErrRDeg => "err_r_deg",
            Metric::ErrPx => "err_px",
            Metric::PathLength => "path_length",
            Metric::StraightDistance => "straight_distance",
            Metric::PathLengthRatio => "path_length_ratio",
            Metric::MaxPathDeviation => "max_path_deviation",
            Metric::MeanImageDeviationPx => "mean_image_deviation_px",
            Metric::MaxImageDeviationPx => "max_image_deviation_px",
            Metric::MaxReferenceDeviationPx => "max_reference_deviation_px",
            Metric::MinBorderDistancePx => "min_border_distance_px",
            Metric::LostFeatureSteps => "lost_feature_steps",
            Metric::OutOfViewFeatureSteps => "out_of_view_feature_steps",
            Metric::ViewExits => "view_exits",
            Metric::MaxTwistJump => "max_twist_jump",
            Metric::MaxTwistJumpV => "max_twist_jump_v",
            Metric::MaxTwistJumpW => "max_twist_jump_w",
        }
    }

    /// Its position in [`Metric::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// Whether it counts (a whole number), not measures.
    pub fn is_count(self) -> bool {
        matches!(
            self,
            Metric::LostFeatureSteps | Metric::OutOfViewFeatureSteps | Metric::ViewExits
        )
    }

    /// Its value in the run's summary, `None` when undefined (not finite).
    pub fn of(self, s: &Summary) -> Option<f64> {
        let (e, m) = (&s.final_errors, &s.metrics);
        let v = match self {
            Metric::ErrT => e.translation,
            Metric::ErrRDeg => e.rotation_deg,
            Metric::ErrPx => e.image_px,
            Metric::PathLength => m.path_length,
            Metric::StraightDistance => m.straight_distance,
            Metric::PathLengthRatio => m.path_length_ratio,
            Metric::MaxPathDeviation => m.max_path_deviation,
            Metric::MeanImageDeviationPx => m.mean_image_deviation_px,
            Metric::MaxImageDeviationPx => m.max_image_deviation_px,
            Metric::MaxReferenceDeviationPx => m.max_reference_deviation_px,
            Metric::MinBorderDistancePx => m.min_border_distance_px,
            Metric::LostFeatureSteps => m.lost_feature_steps as f64,
            Metric::OutOfViewFeatureSteps => m.out_of_view_feature_steps as f64,
            Metric::ViewExits => m.view_exits as f64,
            Metric::MaxTwistJump => m.max_twist_jump,
            Metric::MaxTwistJumpV => m.max_twist_jump_v,
            Metric::MaxTwistJumpW => m.max_twist_jump_w,
        };
        v.is_finite().then_some(v)
    }

    /// The metric of column `name`.
    pub fn from_name(name: &str) -> Option<Metric> {
        Metric::ALL.into_iter().find(|m| m.name() == name)
    }
}

impl fmt::Display for Metric {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::Metric;

    #[test]
    fn every_metric_is_at_its_index_and_named_once() {
        for (i, m) in Metric::ALL.iter().enumerate() {
            assert_eq!(m.index(), i, "{m}");
            assert_eq!(Metric::from_name(m.name()), Some(*m));
        }
    }
}
