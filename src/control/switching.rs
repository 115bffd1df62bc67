//! One physical plane at a time, for the single-homography baselines: the plane in use is kept
//! while its homography is sound and replaced by the best other plane when it degenerates.

use super::Diagnostics;
use crate::vision::Pipeline;

/// Below this product of its three weights (section 3.1: reprojection error, scale-free
/// determinant, area rate) the plane in use counts as degenerate and is switched.
pub const SWITCH_BELOW: f64 = 0.1;

/// The plane a single-homography law uses, and when it switches.
#[derive(Debug, Clone)]
pub struct PlaneSwitcher {
    current: Option<usize>,
    /// `[control] plane`: the plane to start from.
    first: Option<usize>,
    names: Vec<String>,
}

impl PlaneSwitcher {
    pub fn new(first: Option<usize>, names: Vec<String>) -> Self {
        Self {
            current: None,
            first,
            names,
        }
    }

    fn score(pipeline: &Pipeline, i: usize) -> Option<f64> {
        pipeline.plane_homography(i)?;
        let r = pipeline.row(i);
        Some(r.w_reproj * r.w_det * r.w_area * r.points as f64)
    }

    fn sound(pipeline: &Pipeline, i: usize) -> bool {
        let r = pipeline.row(i);
        pipeline.plane_homography(i).is_some() && r.w_reproj * r.w_det * r.w_area >= SWITCH_BELOW
    }

    /// The plane to use this step (after `pipeline.observe`). Starts from `[control] plane`, or
    /// else from the plane with the best weights x points; keeps it while sound; otherwise
    /// takes the best other plane and reports the switch in `diag`.
    pub fn choose(
        &mut self,
        pipeline: &Pipeline,
        step: u32,
        diag: &mut Diagnostics,
    ) -> Option<usize> {
        if let Some(c) = self.current.filter(|&c| Self::sound(pipeline, c)) {
            return Some(c);
        }
        let best = match (self.current, self.first) {
            (None, Some(f)) if pipeline.plane_homography(f).is_some() => Some(f),
            _ => (0..self.names.len())
                .filter(|&i| Some(i) != self.current)
                .filter_map(|i| Some((i, Self::score(pipeline, i)?)))
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(i, _)| i)
                // Nothing better: keep a degenerate plane while it still has a homography.
                .or(self
                    .current
                    .filter(|&c| pipeline.plane_homography(c).is_some())),
        };
        if let (Some(old), Some(new)) = (self.current, best) {
            if old != new {
                diag.events.push(format!(
                    "step {step}: switch from plane {} to plane {}",
                    self.names[old], self.names[new]
                ));
            }
        }
        self.current = best;
        best
    }

    pub fn name(&self, i: usize) -> &str {
        &self.names[i]
    }
}
