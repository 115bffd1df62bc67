//! Control laws: each law is a [`Controller`] that turns one step's measurements into a camera
//! twist (linear then angular velocity, in the current camera frame).

mod estimator;
mod ibvs;
mod pbvs;
mod proposed;
mod scale;
mod switching;
mod two_half_d;
mod virtual_parallax;

pub use estimator::{HomographyEstimator, Mode, ReferencePoint, Step};
pub use ibvs::{Ibvs, IbvsDepth};
pub use pbvs::{pbvs_twist, Pbvs, PbvsOracle};
pub use proposed::{point_rotation, Proposed, ProposedGains};
pub use scale::{GoalPlanes, PlaneSample};
pub use switching::{PlaneSwitcher, SWITCH_BELOW};
pub use two_half_d::TwoHalfD;
pub use virtual_parallax::VirtualParallax;

use crate::geometry::{Intrinsics, Pose, Twist};
use crate::world::Frame;
use nalgebra::Point2;
use std::fmt;
use std::str::FromStr;

/// The control laws a scene can name in `[control] law`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum LawKind {
    /// The 3D law fed with the true pose: the ground-truth reference.
    PbvsOracle,
    /// The paper's law on the fused homography (eqs. 3-9).
    Proposed,
    /// The 3D law from an estimated homography (one plane at a time, or the fused one).
    Pbvs,
    /// 2 1/2 D visual servoing (Malis, Chaumette and Boudet 1999).
    TwoHalfD,
    /// The proposed law on one physical plane's homography at a time, with switching.
    SinglePlane,
    /// Image-based servoing on all features.
    Ibvs,
    /// 2 1/2 D on a virtual plane through three points (Malis and Chaumette 2000).
    VirtualParallax,
}

impl LawKind {
    pub const ALL: [LawKind; 7] = [
        LawKind::PbvsOracle,
        LawKind::Proposed,
        LawKind::Pbvs,
        LawKind::TwoHalfD,
        LawKind::SinglePlane,
        LawKind::Ibvs,
        LawKind::VirtualParallax,
    ];

    /// The name used in scene files, on the command line and in output folders.
    pub fn name(self) -> &'static str {
        match self {
            LawKind::PbvsOracle => "pbvs-oracle",
            LawKind::Proposed => "proposed",
            LawKind::Pbvs => "pbvs",
            LawKind::TwoHalfD => "2.5d",
            LawKind::SinglePlane => "single-plane",
            LawKind::Ibvs => "ibvs",
            LawKind::VirtualParallax => "virtual-parallax",
        }
    }
}

impl fmt::Display for LawKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for LawKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        LawKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = LawKind::ALL.iter().map(|k| k.name()).collect();
                format!("unknown law {s:?}; expected one of: {}", names.join(", "))
            })
    }
}

/// What a controller sees at one step.
pub struct Observation<'a> {
    pub step: u32,
    pub camera: &'a Intrinsics,
    /// The tracker's output at this step.
    pub frame: &'a Frame,
    /// The goal image (pixels), indexed by feature; `None` for features the goal view misses.
    pub goal_px: &'a [Option<Point2<f64>>],
    /// True camera pose `wTc`: only oracle laws may read it.
    pub true_pose: &'a Pose,
    /// True goal pose `wTc*`: only oracle laws may read it.
    pub true_goal: &'a Pose,
}

/// Per-plane weight components of one step (the rows of `weights.csv`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WeightRow {
    pub plane: usize,
    pub lambda: f64,
    pub w_reproj: f64,
    pub w_det: f64,
    pub w_area: f64,
    pub reproj_err: f64,
    pub det: f64,
    pub area_rate: f64,
    pub points: usize,
    pub selected: bool,
}

impl WeightRow {
    /// The plane's weight before normalisation, `w_reproj w_det w_area`: 1 when all three
    /// constraints of section 3.1 accept its homography.
    pub fn product(&self) -> f64 {
        self.w_reproj * self.w_det * self.w_area
    }

    /// The seven numbers of the row, in the order of `weights.csv` and of `/weights`
    /// (`lambda` to `area_rate`).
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

/// What a controller reports besides its twist, reused from step to step.
#[derive(Debug, Clone, Default)]
pub struct Diagnostics {
    pub weights: Vec<WeightRow>,
    /// The plane, triplet or estimate the twist comes from (the `source` column).
    pub source: String,
    /// Events of this step (a plane or triplet switch), logged on `/events`.
    pub events: Vec<String>,
    /// The motion `(R, t/d, n)` the law estimated, when it estimates one.
    pub motion: Option<crate::vision::Motion>,
}

impl Diagnostics {
    /// Buffers sized for a scene of `planes` planes, so that the steps do not allocate (an
    /// event, a switch, still formats its message).
    pub fn for_planes(planes: usize) -> Self {
        Self {
            weights: Vec::with_capacity(planes),
            source: String::with_capacity(128),
            events: Vec::with_capacity(4),
            motion: None,
        }
    }
}

/// Why a controller cannot produce a twist.
#[derive(Debug, Clone, PartialEq)]
pub enum ControlError {
    /// Nothing to compute a twist from at this step: too few features, a degenerate geometry,
    /// every homography rejected by its weights (the text says which).
    Lost(String),
    /// The law cannot run on this scene at all (e.g. virtual parallax on a planar scene).
    Unsupported(String),
}

impl fmt::Display for ControlError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ControlError::Lost(why) => write!(f, "lost: {why}"),
            ControlError::Unsupported(why) => write!(f, "the law cannot run on this scene: {why}"),
        }
    }
}

/// A control law. It may keep state from step to step.
pub trait Controller {
    /// The twist to apply now; `diag` is cleared by the caller before each call.
    fn compute(&mut self, obs: &Observation, diag: &mut Diagnostics)
        -> Result<Twist, ControlError>;

    /// The scene planes this law reconstructed (paper section 5), if any.
    fn reconstruction(&self) -> Vec<PlaneReconstruction> {
        Vec::new()
    }
}

/// One plane reconstructed from the homographies (paper section 5, eq. 10), in the GOAL
/// camera frame: `normal^T P* = distance`, `normal` pointing away from the camera. Distances
/// share the unknown scale of `[control] desired_depth` (the fused plane's `d*`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneReconstruction {
    pub plane: usize,
    pub normal: nalgebra::Vector3<f64>,
    pub distance: f64,
    /// Largest `|t|/d` of the fused plane among the steps it was estimated at.
    pub baseline: f64,
}

/// Gains of the laws, from `[control]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    pub v: f64,
    pub w: f64,
}

/// The proposed law configured from the scene (the concrete type: `servo bench` runs its
/// stages one by one).
pub fn make_proposed(scene: &crate::scene::Scene) -> Proposed {
    let c = &scene.control;
    let gains = ProposedGains {
        v: c.gain_v,
        xy: c.gain_xy,
        z: c.gain_z,
    };
    Proposed::new(scene, gains, scene.vision, Mode::Fused)
}

/// The controller of a law, configured from the scene.
pub fn make_controller(law: LawKind, scene: &crate::scene::Scene) -> Box<dyn Controller + Send> {
    let c = &scene.control;
    let names: Vec<String> = scene.planes.iter().map(|p| p.name.clone()).collect();
    let single = || Mode::Single(PlaneSwitcher::new(c.plane, names.clone(), c.switch_det));
    let one_or_fused = || {
        if c.fused_homography {
            Mode::Fused
        } else {
            single()
        }
    };
    let estimator = |mode| HomographyEstimator::new(scene, scene.vision, mode);
    let proposed_gains = ProposedGains {
        v: c.gain_v,
        xy: c.gain_xy,
        z: c.gain_z,
    };
    match law {
        LawKind::PbvsOracle => Box::new(PbvsOracle::new(Gains {
            v: c.gain_v,
            w: c.gain,
        })),
        LawKind::Proposed => Box::new(make_proposed(scene)),
        LawKind::SinglePlane => {
            Box::new(Proposed::new(scene, proposed_gains, scene.vision, single()))
        }
        LawKind::Pbvs => Box::new(Pbvs::new(
            estimator(one_or_fused()),
            Gains {
                v: c.gain_v,
                w: c.gain,
            },
        )),
        LawKind::TwoHalfD => Box::new(TwoHalfD::new(
            estimator(one_or_fused()),
            ReferencePoint::new(c.reference_feature),
            c.gain_v,
            c.gain,
        )),
        LawKind::Ibvs => Box::new(Ibvs::new(estimator(Mode::Fused).fixed(), scene)),
        LawKind::VirtualParallax => Box::new(VirtualParallax::new(scene)),
    }
}
