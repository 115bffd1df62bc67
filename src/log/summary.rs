//! `summary.json`: how a run ended and its metrics.

use crate::sim::{Errors, Metrics, Outcome, Status};
use serde::Serialize;

/// The content of `summary.json`. Deterministic: no wall-clock time in it.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub scene: String,
    pub law: String,
    pub seed: u64,
    pub status: Status,
    /// What ended the run, in words.
    pub reason: String,
    /// Number of rows in `steps.csv`.
    pub steps: u32,
    /// Simulated time at the last row, seconds.
    pub time: f64,
    pub final_errors: Errors,
    pub metrics: Metrics,
}

impl Summary {
    pub fn new(scene: &crate::scene::Scene, law: &str, outcome: &Outcome) -> Self {
        Self {
            scene: scene.name.clone(),
            law: law.to_string(),
            seed: scene.noise.seed,
            status: outcome.status,
            reason: outcome.reason.clone(),
            steps: outcome.steps,
            time: outcome.steps.saturating_sub(1) as f64 * scene.control.dt,
            final_errors: outcome.final_errors,
            metrics: outcome.metrics.clone(),
        }
    }

    /// Pretty JSON; NaN and infinities (undefined metrics) become `null`.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("summary serialises") + "\n"
    }
}
