//! `summary.json`: how a run ended and its metrics.

use crate::sim::{Errors, Metrics, Outcome, Status};
use serde::{Deserialize, Serialize};

/// The content of `summary.json`. Deterministic: no wall-clock time in it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// The scene, its hash, and the build that produced the run.
    #[serde(flatten)]
    pub provenance: super::Provenance,
    /// The law, by name.
    pub law: String,
    /// The run's noise seed.
    pub seed: u64,
    /// How the run ended.
    pub status: Status,
    /// What ended the run, in words.
    pub reason: String,
    /// Number of rows in `steps.csv`.
    pub steps: u32,
    /// Simulated time at the last row, seconds.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub time: f64,
    /// Errors at the last row.
    pub final_errors: Errors,
    /// The run's metrics.
    pub metrics: Metrics,
    /// Planes reconstructed by the law (section 5), against the truth; empty for laws that
    /// reconstruct nothing.
    pub reconstruction: Vec<ReconstructedPlane>,
}

/// One plane of `summary.json`'s `reconstruction`, in the goal camera frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReconstructedPlane {
    /// The plane's name.
    pub plane: String,
    /// Estimated unit normal.
    #[serde(deserialize_with = "crate::sim::json::f64s_or_nan")]
    pub normal: [f64; 3],
    /// True unit normal.
    #[serde(deserialize_with = "crate::sim::json::f64s_or_nan")]
    pub normal_true: [f64; 3],
    /// Angle between the two, degrees.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub normal_error_deg: f64,
    /// Estimated distance (in the scale of `desired_depth`) and the true one, metres.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub distance: f64,
    /// The true distance, metres.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub distance_true: f64,
    /// `distance / distance_true`: the same for every plane when the reconstruction is right
    /// up to the one unknown scale.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub distance_ratio: f64,
    /// `|t|/d` at the step the estimate comes from.
    #[serde(deserialize_with = "crate::sim::json::f64_or_nan")]
    pub baseline: f64,
}

impl ReconstructedPlane {
    /// The entry of the reconstruction `r` of `scene`'s plane.
    pub fn new(scene: &crate::scene::Scene, r: &crate::control::PlaneReconstruction) -> Self {
        let plane = &scene.planes[r.plane];
        let (n_true, d_true) = plane.in_camera(&scene.world_from_goal);
        let cos = r.normal.dot(&n_true).clamp(-1.0, 1.0);
        Self {
            plane: plane.name.clone(),
            normal: r.normal.into(),
            normal_true: n_true.into(),
            normal_error_deg: cos.acos().to_degrees(),
            distance: r.distance,
            distance_true: d_true,
            distance_ratio: r.distance / d_true,
            baseline: r.baseline,
        }
    }
}

impl Summary {
    /// The summary of a run of `law` on `scene`.
    pub fn new(
        scene: &crate::scene::Scene,
        law: &str,
        outcome: &Outcome,
        reconstruction: &[crate::control::PlaneReconstruction],
    ) -> Self {
        Self {
            provenance: super::Provenance::of(scene),
            law: law.to_string(),
            seed: scene.noise.seed,
            status: outcome.status,
            reason: outcome.reason.clone(),
            steps: outcome.steps,
            time: outcome.steps.saturating_sub(1) as f64 * scene.control.dt,
            final_errors: outcome.final_errors,
            metrics: outcome.metrics.clone(),
            reconstruction: reconstruction
                .iter()
                .map(|r| ReconstructedPlane::new(scene, r))
                .collect(),
        }
    }

    /// Pretty JSON; NaN and infinities (undefined metrics) become `null`.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("summary serialises") + "\n"
    }

    /// Reads a `summary.json` back (`null` numbers as NaN): an error names the file, and
    /// the field for a file servo did not write.
    pub fn read(path: &std::path::Path) -> std::io::Result<Summary> {
        use std::io::{Error, ErrorKind};
        let named =
            |e: String| Error::new(ErrorKind::InvalidData, format!("{}: {e}", path.display()));
        let text = std::fs::read_to_string(path)
            .map_err(|e| Error::new(e.kind(), format!("{}: {e}", path.display())))?;
        serde_json::from_str(&text).map_err(|e| named(e.to_string()))
    }
}
