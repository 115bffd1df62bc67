//! Control laws: each law is a [`Controller`] that turns one step's measurements into a camera
//! twist (linear then angular velocity, in the current camera frame).

mod error;
mod estimator;
mod ibvs;
mod pbvs;
mod proposed;
mod stages;
mod two_half_d;
mod virtual_parallax;

pub use error::{ControlError, Lost};
pub use estimator::{HomographyEstimator, ReferencePoint, Seen, Step};
pub use ibvs::{Ibvs, IbvsDepth};
pub use pbvs::{pbvs_twist, Pbvs, PbvsOracle};
pub use proposed::{point_rotation, Proposed, ProposedGains};
pub use stages::{Stage, StageClock, StageRow};
pub use two_half_d::TwoHalfD;
pub use virtual_parallax::VirtualParallax;

use crate::geometry::{Pixel, Pose, Twist};
use crate::model::{BelievedCamera, PlaneLabel, Taught};
use crate::vision::{EstimatorKind, Rule, VisionParams, WeightRow};
use crate::world::Measurement;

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
    /// Every law, in the order of the documentation.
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

/// A name that is no law's.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownLaw(pub String);

impl fmt::Display for UnknownLaw {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<&str> = LawKind::ALL.iter().map(|k| k.name()).collect();
        write!(
            f,
            "unknown law {:?}; expected one of: {}",
            self.0,
            names.join(", ")
        )
    }
}

impl std::error::Error for UnknownLaw {}

impl FromStr for LawKind {
    type Err = UnknownLaw;
    fn from_str(s: &str) -> Result<Self, UnknownLaw> {
        LawKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| UnknownLaw(s.to_string()))
    }
}

/// What a controller sees at one step.
pub struct Observation<'a> {
    /// The step number, from 0.
    pub step: u32,
    /// The camera the law believes in.
    pub camera: &'a BelievedCamera,
    /// What the sensor measured at this step (the exact pixels are not the law's to read).
    pub measured: &'a Measurement,
    /// The goal image (pixels), indexed by feature; `None` for features the goal view misses.
    pub goal_px: &'a [Option<Pixel>],
    /// The simulator's ground truth: given only to a law whose [`Controller::is_oracle`] is
    /// true (`None` for every other law).
    pub truth: Option<Truth<'a>>,
}

/// The simulator's ground truth at a step, which only an oracle law is given.
#[derive(Debug, Clone, Copy)]
pub struct Truth<'a> {
    /// The camera pose in the world frame.
    pub world_from_camera: &'a Pose,
    /// The goal camera pose in the world frame.
    pub world_from_goal: &'a Pose,
}

/// What a law is built from: what it believes of the scene (the camera, the planes' names and
/// features) and the run's `[control]` and `[vision]` parameters, with the truth the options
/// teach it ([`Taught`]); never the scene's true geometry ([`crate::scene::Scene::setup`]
/// gives a scene's). A law cannot read the goal pose or the features' positions from it:
///
/// ```compile_fail
/// fn peek(setup: &servo::control::Setup) -> servo::geometry::Pose {
///     setup.goal // no such field
/// }
/// ```
///
/// ```compile_fail
/// fn peek(setup: &servo::control::Setup) -> nalgebra::Vector3<f64> {
///     setup.planes[0].polygon.normal() // a label has no geometry
/// }
/// ```
///
/// while what it believes is there:
///
/// ```
/// fn features(setup: &servo::control::Setup) -> usize {
///     setup.planes.iter().map(|p| p.features.len()).sum::<usize>() + setup.camera.width as usize
/// }
/// ```
#[derive(Debug, Clone, Copy)]
pub struct Setup<'a> {
    /// The camera the laws believe in.
    pub camera: BelievedCamera,
    /// The planes, by name and features.
    pub planes: &'a [PlaneLabel],
    /// The `[control]` parameters.
    pub control: &'a ControlParams,
    /// The `[vision]` and `[weights]` parameters.
    pub vision: VisionParams,
    /// The truth the options hand over (goal normals, goal depths), each only when asked.
    pub taught: Taught<'a>,
    /// Time between two images, seconds: the control period times `[robot] camera_every` (a
    /// law runs once an image; its twist is applied, one control period at a time, in between).
    pub image_period_s: f64,
}

/// The `[control]` table, validated: the law, its gains and the loop's period and limits.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlParams {
    /// The scene's law (`servo run` without `--law`).
    pub law: LawKind,
    /// The law's gain `lambda` (1/s); the default of the three below.
    pub gain: f64,
    /// Translation gain (1/s).
    pub gain_v: f64,
    /// Gain of the reference point's image error, the rotation about x and y (1/s).
    pub gain_xy: f64,
    /// Gain of the rotation about z (1/s).
    pub gain_z: f64,
    /// The feature the proposed and 2 1/2 D laws steer straight (`None`: chosen at the start).
    pub reference_feature: Option<usize>,
    /// Index of `[control] plane`.
    pub plane: Option<usize>,
    /// `[control] homography = "fused"`.
    pub fused_homography: bool,
    /// `[control] scale = "fixed"`: the fused laws' translation scale is a constant of the run.
    pub fixed_scale: bool,
    /// `[control] ibvs_depth`.
    pub ibvs_depth: IbvsDepth,
    /// `[control] translation_gate`.
    pub translation_gate: bool,
    /// `[control] latency_compensation_steps`: the latency the laws with a pose estimate
    /// (pbvs, 2.5d, proposed) believe, control periods (0: none).
    pub latency_compensation_steps: usize,
    /// The three features of virtual parallax's virtual plane (`None`: chosen).
    pub triplet: Option<[usize; 3]>,
    /// Scale-free `|det H|` below which the single-homography laws switch planes.
    pub switch_det: f64,
    /// Control period, seconds.
    pub dt: f64,
    /// Most rows a run records.
    pub max_steps: u32,
    /// `d*`: the goal distance of the homography's plane, metres (the translation scale).
    pub desired_depth: f64,
    /// A twist faster than these (m/s, rad/s) is a divergence.
    pub max_linear_speed: f64,
    /// Largest angular speed, rad/s: a faster twist is a divergence.
    pub max_angular_speed: f64,
}

/// Where a step's twist comes from: the `source` column of `steps.csv`, as
/// [`TwistSource::text`] writes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TwistSource {
    /// No twist (the run's last row, a lost step): an empty cell.
    #[default]
    None,
    /// The simulator's ground truth (`truth`: the oracle).
    Truth,
    /// A law written outside this crate that does not read the truth (`user`: a Python law).
    User,
    /// Every measured point (`all-points`: IBVS).
    AllPoints,
    /// One plane's homography and the rule that picked its decomposition
    /// (`plane:NAME/RULE`).
    Plane {
        /// The plane's index.
        plane: usize,
        /// The rule that picked its decomposition.
        rule: Rule,
    },
    /// The fused homography and the rule that gave its motion (`fused/RULE`).
    Fused {
        /// The rule that gave the motion.
        rule: Rule,
    },
    /// The virtual plane of three features (`triplet:A-B-C`: virtual parallax).
    Triplet([usize; 3]),
}

impl TwistSource {
    /// The text of the `source` column, with the planes named by `plane_names`.
    pub fn text(&self, plane_names: &[String]) -> String {
        match self {
            TwistSource::None => String::new(),
            TwistSource::Truth => "truth".into(),
            TwistSource::User => "user".into(),
            TwistSource::AllPoints => "all-points".into(),
            TwistSource::Plane { plane, rule } => {
                let name = plane_names.get(*plane).map_or("?", String::as_str);
                format!("plane:{name}/{}", rule.name())
            }
            TwistSource::Fused { rule } => format!("fused/{}", rule.name()),
            TwistSource::Triplet([a, b, c]) => format!("triplet:{a}-{b}-{c}"),
        }
    }
}

/// What a controller reports besides its twist, reused from step to step.
#[derive(Debug, Clone, Default)]
pub struct Diagnostics {
    /// Per plane, its weights at this step (the rows of `weights.csv`).
    pub weights: Vec<WeightRow>,
    /// The plane, triplet or estimate the twist comes from (the `source` column).
    pub source: TwistSource,
    /// Events of this step (a plane or triplet switch), logged on `/events`.
    pub events: Vec<String>,
    /// The motion `(R, t/d, n)` the law estimated, when it estimates one.
    pub motion: Option<crate::vision::Motion>,
    /// The filtered estimator's pose and its uncertainty at this step, when it has one.
    pub pose_belief: Option<PoseBelief>,
    /// The stopwatch of the step's stages, when the loop times them (`servo bench`).
    pub clock: Option<StageClock>,
}

/// The filtered estimator's pose `c*Tc` at a step and its uncertainty (right perturbation
/// `(rho, phi)`, current camera frame: `T = T_hat Exp(delta)`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseBelief {
    /// The pose in metres, `(R, t / k)` (`k` the filter's run scale against the metre).
    pub goal_from_camera_m: Pose,
    /// Its covariance: `rho` in metres, `phi` in radians.
    pub covariance_m: nalgebra::Matrix6<f64>,
    /// The standard deviations of `(rho, phi)` in the run's scale (metres of the run, then
    /// radians): the `sd_*` columns of `steps.csv`.
    pub sd: [f64; 6],
}

impl Diagnostics {
    /// Buffers sized for a scene of `planes` planes, so that the steps do not allocate (an
    /// event, a switch, still formats its message).
    pub fn for_planes(planes: usize) -> Self {
        Self {
            weights: Vec::with_capacity(planes),
            source: TwistSource::None,
            events: Vec::with_capacity(4),
            motion: None,
            pose_belief: None,
            clock: None,
        }
    }

    /// Ends `stage` on the step's stopwatch, if the loop times the stages.
    pub fn lap(&mut self, stage: Stage) {
        if let Some(clock) = &mut self.clock {
            clock.lap(stage);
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

    /// Whether the law reads the simulator's ground truth (a reference, not a law a robot can
    /// run): only then does its [`Observation::truth`] hold it.
    fn is_oracle(&self) -> bool {
        false
    }

    /// The twist the loop applied for the period after this step (camera frame), called once
    /// the loop accepted it: the laws that carry estimates from step to step predict from it
    /// (the estimators' rotation hypotheses, `R <- R exp([w]x dt)`). Nothing by default.
    fn applied(&mut self, _twist: &Twist) {}
}

/// One plane reconstructed from the homographies (paper section 5, eq. 10), in the GOAL
/// camera frame: `normal^T P* = distance`, `normal` pointing away from the camera. Distances
/// share the unknown scale of `[control] desired_depth` (the fused plane's `d*`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneReconstruction {
    /// The plane's index in the scene.
    pub plane: usize,
    /// Unit normal in the goal frame, pointing away from the camera.
    pub normal: nalgebra::Vector3<f64>,
    /// Distance of the plane from the goal camera, in the scale of `desired_depth`.
    pub distance: f64,
    /// Largest `|t|/d` of the fused plane among the steps it was estimated at.
    pub baseline: f64,
}

/// Gains of the laws, from `[control]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// Translation gain (1/s).
    pub v: f64,
    /// Rotation gain (1/s).
    pub w: f64,
}

/// The proposed law configured from the scene (the concrete type: `servo bench` runs its
/// stages one by one).
pub fn make_proposed(setup: &Setup) -> Proposed {
    Proposed::new(setup, proposed_gains(setup.control), setup.vision.estimator)
}

fn proposed_gains(c: &ControlParams) -> ProposedGains {
    ProposedGains {
        v: c.gain_v,
        xy: c.gain_xy,
        z: c.gain_z,
    }
}

/// The controller of a law, configured from the setup.
pub fn make_controller(law: LawKind, setup: &Setup) -> Box<dyn Controller + Send> {
    let c = &setup.control;
    // The baselines on one plane's homography at a time unless `[control] homography = "fused"`.
    let one_or_fused = if c.fused_homography {
        setup.vision.estimator
    } else {
        EstimatorKind::SinglePlane
    };
    let estimator = |kind| HomographyEstimator::new(setup, setup.vision, kind);
    let gains = Gains {
        v: c.gain_v,
        w: c.gain,
    };
    match law {
        LawKind::PbvsOracle => Box::new(PbvsOracle::new(gains)),
        LawKind::Proposed => Box::new(make_proposed(setup)),
        LawKind::SinglePlane => Box::new(Proposed::new(
            setup,
            proposed_gains(c),
            EstimatorKind::SinglePlane,
        )),
        LawKind::Pbvs => Box::new(Pbvs::new(estimator(one_or_fused), gains)),
        LawKind::TwoHalfD => Box::new(TwoHalfD::new(
            estimator(one_or_fused),
            ReferencePoint::new(c.reference_feature),
            c.gain_v,
            c.gain,
        )),
        LawKind::Ibvs => Box::new(Ibvs::new(estimator(setup.vision.estimator).fixed(), setup)),
        LawKind::VirtualParallax => Box::new(VirtualParallax::new(setup)),
    }
}
