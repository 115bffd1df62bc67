//! Why a law gives no twist at a step, typed: the loop ends the run `lost`, `unsupported`,
//! `error` or `diverged` with the error's text as its reason (`summary.json`, `runs.csv`).

use crate::vision::parallax::ParallaxError;
use crate::vision::VisionError;
use std::fmt;

/// Why a controller cannot produce a twist.
#[derive(Debug, Clone, PartialEq)]
pub enum ControlError {
    /// Nothing to compute a twist from at this step.
    Lost(Lost),
    /// The law cannot run on this scene at all: virtual parallax on points that never showed
    /// parallax (a planar scene, or a start too close to the goal).
    Unsupported(ParallaxError),
    /// An oracle law was observed without the ground truth (a loop that does not honour
    /// [`super::Controller::is_oracle`]).
    NoTruth,
    /// A law written outside this crate failed (a Python law raised: the traceback). The run
    /// ends `error`.
    Failed(String),
    /// A law written outside this crate returned something that is not a twist (not 6 numbers).
    /// The run ends `diverged`.
    NotATwist(String),
}

/// What a law is missing at a step.
#[derive(Debug, Clone, PartialEq)]
pub enum Lost {
    /// The vision pipeline has no estimate (no homography, all rejected, not finite, no
    /// translation scale).
    Vision(VisionError),
    /// Virtual parallax finds no triplet and virtual plane.
    Parallax(ParallaxError),
    /// The parallax seen at earlier steps fell below the noise at this one.
    ParallaxFaded {
        /// The step.
        step: u32,
    },
    /// No decomposition of the virtual plane's homography has the triplet in front.
    NoVisibleDecomposition,
    /// The camera is at the virtual plane (`|det H|` below 1e-6).
    AtVirtualPlane,
    /// The reference point is behind the current or the goal camera (virtual parallax), or
    /// behind the camera the commands in flight lead to (latency compensation).
    ReferenceBehindCamera,
    /// The reference point is behind the goal camera (2 1/2 D).
    ReferenceBehindGoal,
    /// No feature of the reference plane is measured.
    NoReference,
    /// IBVS has fewer than 3 points with a depth.
    TooFewDepths {
        /// Points with a depth.
        count: usize,
    },
    /// IBVS's interaction matrix `L^T L` is singular.
    SingularInteraction,
}

impl From<Lost> for ControlError {
    fn from(lost: Lost) -> Self {
        ControlError::Lost(lost)
    }
}

impl fmt::Display for ControlError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ControlError::Lost(why) => write!(f, "lost: {why}"),
            ControlError::Unsupported(why) => write!(
                f,
                "the law cannot run on this scene: {why} (a planar scene, or a start too close \
                 to the goal)"
            ),
            ControlError::NoTruth => write!(f, "an oracle law was given no ground truth"),
            ControlError::Failed(why) => write!(f, "the law failed: {why}"),
            ControlError::NotATwist(what) => write!(f, "the law returned no twist: {what}"),
        }
    }
}

impl fmt::Display for Lost {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Lost::Vision(e) => write!(f, "{e}"),
            Lost::Parallax(e) => write!(f, "{e}"),
            Lost::ParallaxFaded { step } => write!(
                f,
                "the parallax of the points, seen until now, is below the noise at step {step}: \
                 virtual parallax cannot estimate its virtual plane"
            ),
            Lost::NoVisibleDecomposition => write!(f, "no visible decomposition"),
            Lost::AtVirtualPlane => write!(f, "the camera is at the virtual plane"),
            Lost::ReferenceBehindCamera => write!(f, "the reference point is behind a camera"),
            Lost::ReferenceBehindGoal => {
                write!(f, "the reference point is behind the goal camera")
            }
            Lost::NoReference => write!(f, "no reference point is measured"),
            Lost::TooFewDepths { count } => {
                write!(f, "{count} points with a depth; IBVS needs 3")
            }
            Lost::SingularInteraction => write!(f, "the interaction matrix is singular"),
        }
    }
}
