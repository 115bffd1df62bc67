//! One physical plane at a time, for the single-homography baselines: the plane in use is kept
//! while its homography is sound and replaced by the best other plane when it degenerates.

use super::Diagnostics;
use crate::vision::Pipeline;

/// Below this weight for its reprojection error or its area rate (section 3.1) the plane in
/// use counts as degenerate and is switched.
pub const SWITCH_BELOW: f64 = 0.1;

/// The plane a single-homography law uses, and when it switches.
#[derive(Debug, Clone)]
pub struct PlaneSwitcher {
    current: Option<usize>,
    /// `[control] plane`: the plane to start from.
    first: Option<usize>,
    names: Vec<String>,
    /// `[control] switch_det`: the scale-free determinant below which the plane is degenerate.
    switch_det: f64,
}

impl PlaneSwitcher {
    /// Starts on `first` (else the plane chosen at the first step), names for the events, switching
    /// below `|det H| = switch_det`.
    pub fn new(first: Option<usize>, names: Vec<String>, switch_det: f64) -> Self {
        Self {
            current: None,
            first,
            names,
            switch_det,
        }
    }

    fn score(&self, pipeline: &Pipeline, i: usize) -> Option<f64> {
        if !self.sound(pipeline, i) {
            return None;
        }
        let r = pipeline.row(i);
        Some(r.product() * r.points as f64)
    }

    /// A plane stays in use while it has a homography (4+ points), its scale-free determinant
    /// stays above `switch_det` (the camera centre nearing the plane or its extension) and its
    /// reprojection and area weights above [`SWITCH_BELOW`].
    fn sound(&self, pipeline: &Pipeline, i: usize) -> bool {
        let r = pipeline.row(i);
        pipeline.plane_homography(i).is_some()
            && r.det.abs() >= self.switch_det
            && r.w_reproj >= SWITCH_BELOW
            && r.w_area >= SWITCH_BELOW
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
        if let Some(c) = self.current.filter(|&c| self.sound(pipeline, c)) {
            return Some(c);
        }
        let best = match (self.current, self.first) {
            (None, Some(f)) if pipeline.plane_homography(f).is_some() => Some(f),
            _ => (0..self.names.len())
                .filter(|&i| Some(i) != self.current)
                .filter_map(|i| Some((i, self.score(pipeline, i)?)))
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
}
