//! The stages of a servo step, and the stopwatch that times them inside the loop users run
//! (`sim::run` with a clock: what `servo bench` reports). Without a clock a lap is one branch.

use std::time::Instant;

/// A stage of one servo step, in the order the loop runs them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// The image a sensor on images measures on (`world::Camera`; zero for the synthetic
    /// tracker).
    Render,
    /// Projection, visibility, occlusion, noise and drift of every feature, or an image
    /// sensor's tracking (`sim`).
    Measure,
    /// Per plane: correspondences, DLT, scale, sign and determinant of `H_i`.
    Dlts,
    /// Per plane: reprojection error, border distance, hull area and its rate.
    PlaneMeasures,
    /// Basis selection, the three weights, the low-pass.
    Weights,
    /// Fusion `H_res`, subspace or decomposition, joint refinement.
    Motion,
    /// The proposed law's control (reference point, depth, eqs. 4-9).
    Control,
    /// The rest of the law's computation (for a law without the stages above, all of it).
    Law,
    /// `wTc <- wTc exp(dt xi)` (`sim`).
    Integrate,
}

impl Stage {
    /// Every stage, in order.
    pub const ALL: [Stage; 9] = [
        Stage::Render,
        Stage::Measure,
        Stage::Dlts,
        Stage::PlaneMeasures,
        Stage::Weights,
        Stage::Motion,
        Stage::Control,
        Stage::Law,
        Stage::Integrate,
    ];

    /// The stage's index in [`Stage::ALL`] and in a [`StageClock`]'s row.
    pub fn index(self) -> usize {
        self as usize
    }
}

/// The nanoseconds of each stage of one step, indexed by [`Stage::index`].
pub type StageRow = [u64; Stage::ALL.len()];

/// A stopwatch of one step's stages: [`StageClock::lap`] adds the time since the previous lap
/// (or since [`StageClock::start`]) to a stage.
#[derive(Debug, Clone, Copy)]
pub struct StageClock {
    last: Instant,
    row: StageRow,
}

impl Default for StageClock {
    fn default() -> Self {
        Self {
            last: Instant::now(),
            row: [0; Stage::ALL.len()],
        }
    }
}

impl StageClock {
    /// Starts a step: the row is cleared and the next lap counts from now.
    pub fn start(&mut self) {
        self.row = [0; Stage::ALL.len()];
        self.last = Instant::now();
    }

    /// Leaves out the time since the previous lap (work that is no stage: the loop's errors
    /// and stop rule, its metrics and recording).
    pub fn skip(&mut self) {
        self.last = Instant::now();
    }

    /// Ends `stage`: the time since the previous lap is added to it.
    pub fn lap(&mut self, stage: Stage) {
        let now = Instant::now();
        self.row[stage.index()] += (now - self.last).as_nanos() as u64;
        self.last = now;
    }

    /// Moves `ns` nanoseconds of the step from stage `from` to stage `to` (a part of a lap
    /// timed inside it: the render inside the sensor's measure).
    pub fn moves(&mut self, from: Stage, to: Stage, ns: u64) {
        let ns = ns.min(self.row[from.index()]);
        self.row[from.index()] -= ns;
        self.row[to.index()] += ns;
    }

    /// The step's nanoseconds, stage by stage.
    pub fn row(&self) -> &StageRow {
        &self.row
    }
}
