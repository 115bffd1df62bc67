//! The scene file as written in TOML: every table and field, with its default.
//!
//! These names are a contract shared with other tools (docs/scene.md).
//! Unknown fields are rejected so that a typo is reported, not silently ignored.

use serde::Deserialize;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
/// The scene file as written (raw, before validation): the tables of docs/scene.md.
pub struct SceneSpec {
    /// Scene name; default: the file name without its extension.
    pub name: Option<String>,
    /// `[camera]`.
    pub camera: CameraSpec,
    /// `[goal]`.
    pub goal: PoseSpec,
    /// `[start]`.
    pub start: PoseSpec,
    #[serde(rename = "plane", default)]
    /// `[[plane]]`, in file order.
    pub planes: Vec<PlaneSpec>,
    #[serde(default)]
    /// `[noise]`.
    pub noise: NoiseSpec,
    #[serde(default)]
    /// `[control]`.
    pub control: ControlSpec,
    #[serde(default)]
    /// `[stop]`.
    pub stop: StopSpec,
    #[serde(default)]
    /// `[weights]`.
    pub weights: WeightsSpec,
    #[serde(default)]
    /// `[vision]`.
    pub vision: VisionSpec,
    #[serde(default)]
    /// `[batch]`.
    pub batch: BatchTable,
    /// `[calibration]`: what the laws believe of the camera (absent: the truth).
    pub calibration: Option<CalibrationSpec>,
    /// `[robot]`: how the commanded twist is executed (absent: at once, exactly).
    pub robot: Option<RobotSpec>,
    /// `[sensor]`: what measures the features (absent: exact projections + `[noise]`).
    pub sensor: Option<SensorSpec>,
}

/// `[robot]`: the arm between the law and the camera.
#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RobotSpec {
    /// Control periods between an image and the execution of the twist computed from it.
    pub latency_steps: u32,
    /// A new image every this many control periods (default 1).
    pub camera_every: Option<u32>,
    /// Time constant of the first-order lag of the executed twist, seconds (0: none).
    pub time_constant_s: f64,
    /// Speed and acceleration limits of the executed twist (absent: none).
    pub linear_speed_limit: Option<f64>,
    pub angular_speed_limit: Option<f64>,
    pub linear_accel_limit: Option<f64>,
    pub angular_accel_limit: Option<f64>,
}

/// `[calibration]`: the camera the laws believe in, as errors from `[camera]` or believed
/// values, and the camera's mounting on the frame the laws command (the hand-eye calibration).
#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct CalibrationSpec {
    /// Believed focal lengths and principal point, pixels (default: `[camera]`'s, changed by the
    /// errors below).
    pub fx: Option<f64>,
    pub fy: Option<f64>,
    pub cx: Option<f64>,
    pub cy: Option<f64>,
    /// Relative errors of the believed focal lengths: `fx_believed = fx (1 + fx_error)`.
    pub fx_error: Option<f64>,
    pub fy_error: Option<f64>,
    /// Errors of the believed principal point, pixels: `cx_believed = cx + cx_error`.
    pub cx_error: Option<f64>,
    pub cy_error: Option<f64>,
    /// The believed lens distortion (absent: `[camera]`'s; `{ model = "none" }`: none).
    pub distortion: Option<DistortionSpec>,
    /// The camera's pose in the frame the laws command (`tool_from_camera`): the twist a law
    /// commands moves that frame, and the camera with it.
    pub hand_eye: Option<HandEyeSpec>,
}

/// A rigid offset: a translation (metres) and a theta-u rotation (degrees).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandEyeSpec {
    #[serde(default)]
    pub translation: [f64; 3],
    #[serde(default)]
    pub theta_u_deg: [f64; 3],
}

/// `[batch]`: how `servo batch` draws random starts.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BatchTable {
    /// Half-widths of the box of position offsets, metres, in the frame of the centre pose.
    pub position_box: [f64; 3],
    /// Largest rotation from the centre pose, degrees.
    pub max_rotation_deg: f64,
    /// `"goal"` (default) or `"start"`: the pose the draws are around.
    pub around: Around,
    /// Require every plane (4+ features) in view at the start; default: one plane.
    pub all_planes_visible: bool,
    /// `[batch.vary]`: parameters drawn per run, each `[lo, hi]`.
    pub vary: std::collections::BTreeMap<String, [f64; 2]>,
}

impl Default for BatchTable {
    fn default() -> Self {
        let d = super::BatchSpec::default();
        Self {
            position_box: d.position_box,
            max_rotation_deg: d.max_rotation_deg,
            around: Around::Goal,
            all_planes_visible: d.all_planes_visible,
            vary: Default::default(),
        }
    }
}

#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Around {
    Goal,
    Start,
}

/// Weights of the fused homography (paper section 3.1); defaults in [`VisionParams`].
///
/// [`VisionParams`]: crate::vision::VisionParams
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WeightsSpec {
    pub reproj_thres_px: f64,
    pub reproj_sigma_px: f64,
    pub det_thres: f64,
    pub det_sigma: f64,
    pub area_rate_thres: f64,
    pub area_rate_sigma: f64,
    pub area_smoothing_s: f64,
    pub border_margin_px: f64,
    pub smoothing_s: f64,
    pub max_bases: u32,
}

impl Default for WeightsSpec {
    fn default() -> Self {
        let d = crate::vision::VisionParams::default();
        Self {
            reproj_thres_px: d.reproj_thres_px,
            reproj_sigma_px: d.reproj_sigma_px,
            det_thres: d.det_thres,
            det_sigma: d.det_sigma,
            area_rate_thres: d.area_rate_thres,
            area_rate_sigma: d.area_rate_sigma,
            area_smoothing_s: d.area_smoothing_s,
            border_margin_px: d.border_margin_px,
            smoothing_s: d.smoothing_s,
            max_bases: d.max_bases as u32,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisionSpec {
    /// Trimmed refit of each homography against outlying features.
    pub robust: bool,
    /// `"joint"` (all planes at once, maximum likelihood), `"fused"` (the paper: decompose
    /// `H_res` alone) or `"filtered"` (a Kalman filter of the pose on the joint estimate).
    pub estimator: Estimator,
    /// The filtered estimator's beliefs: a measured coordinate's standard deviation (pixels),
    /// the tracks' drift an image (pixels) and the executed twist's error (a fraction).
    pub filter_pixel_sigma: Option<f64>,
    pub filter_drift_sigma: Option<f64>,
    pub filter_twist_error: Option<f64>,
    /// Images the filtered estimator waits, once the scale is fixed, before it starts.
    pub filter_start_images: Option<u32>,
    /// The planes' normals in the goal frame that pick between two visible decompositions:
    /// `"learned"` (default), `"truth"` (the scene's, as from a teaching step) or `"off"`.
    pub goal_normal: GoalNormalMode,
}

impl Default for VisionSpec {
    fn default() -> Self {
        Self {
            robust: false,
            estimator: Estimator::Joint,
            filter_pixel_sigma: None,
            filter_drift_sigma: None,
            filter_twist_error: None,
            filter_start_images: None,
            goal_normal: GoalNormalMode::Learned,
        }
    }
}

pub use crate::vision::goal_normal::GoalNormalMode;

#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Estimator {
    Joint,
    Fused,
    Filtered,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// The lens's distortion (absent: a pinhole).
    pub distortion: Option<DistortionSpec>,
}

/// A lens distortion in OpenCV's convention: `model = "brown"` (k1, k2, k3, p1, p2),
/// `"fisheye"` (k1..k4), or `"none"`; absent coefficients are 0.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DistortionSpec {
    pub model: String,
    pub k1: Option<f64>,
    pub k2: Option<f64>,
    pub k3: Option<f64>,
    pub k4: Option<f64>,
    pub p1: Option<f64>,
    pub p2: Option<f64>,
}

/// A camera pose in the world frame: a position and either a theta-u orientation or a target.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseSpec {
    pub position: [f64; 3],
    /// Axis-angle vector in degrees (`wRc = exp([theta u]x)`); default: identity.
    pub theta_u_deg: Option<[f64; 3]>,
    /// A world point the optical axis passes through (instead of `theta_u_deg`).
    pub look_at: Option<[f64; 3]>,
    /// World direction that appears upwards in the image with `look_at`; default `[0, -1, 0]`.
    pub up: Option<[f64; 3]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaneSpec {
    pub name: String,
    pub vertices: Vec<[f64; 3]>,
    /// Required unless `[sensor] features = "detected"`.
    pub features: Option<FeatureSpec>,
    /// How the surface looks in images (default: a noise pattern of the plane's size / 20).
    pub texture: Option<TextureSpec>,
    /// Both sides visible (a plane normally shows only the side that faces the goal camera).
    #[serde(default)]
    pub two_sided: bool,
}

/// `[[plane]] texture`: an image file, or a procedural pattern.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TextureSpec {
    /// A PNG file (relative to the scene file), with `size_m`.
    pub image: Option<String>,
    /// The width and height the image covers on the plane, metres.
    pub size_m: Option<[f64; 2]>,
    /// `"noise"`, `"checker"` or `"blobs"`.
    pub pattern: Option<String>,
    /// The pattern's period, metres.
    pub scale_m: Option<f64>,
    /// Its contrast, in (0, 1] (default 0.8).
    pub contrast: Option<f64>,
    /// Its seed (default: the plane's index).
    pub seed: Option<u64>,
}

/// `[sensor]`: what measures the features.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorSpec {
    /// `"points"` (exact projections + `[noise]`), `"klt"` (points tracked on images) or
    /// `"esm"` (each plane's homography aligned on images).
    pub kind: String,
    /// `"scene"` (the planes' feature points) or `"detected"` (corners of the goal image).
    pub features: String,
    pub features_per_plane: u32,
    pub min_spacing_px: u32,
    pub window_px: u32,
    pub levels: u32,
    pub iterations: u32,
    pub fb_threshold_px: f64,
    pub min_eigen: f64,
    pub redetect: bool,
    pub pixels_per_plane: u32,
    pub min_correlation: f64,
    pub min_visible: f64,
    pub read_noise: f64,
    pub full_well: f64,
    pub gain_amplitude: f64,
    pub gain_period_s: f64,
    pub defocus_sigma_px: f64,
    pub exposure_s: f64,
    pub blur_samples: u32,
}

impl Default for SensorSpec {
    fn default() -> Self {
        Self {
            kind: "points".into(),
            features: "scene".into(),
            features_per_plane: 25,
            min_spacing_px: 10,
            window_px: 21,
            levels: 3,
            iterations: 30,
            fb_threshold_px: 0.5,
            min_eigen: 1e-3,
            redetect: false,
            pixels_per_plane: 2000,
            min_correlation: 0.5,
            min_visible: 0.25,
            read_noise: 0.0,
            full_well: 0.0,
            gain_amplitude: 0.0,
            gain_period_s: 10.0,
            defocus_sigma_px: 0.0,
            exposure_s: 0.0,
            blur_samples: 5,
        }
    }
}

/// How the feature points of a plane are laid out.
#[derive(Debug, Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum FeatureSpec {
    /// `[nx, ny]` points on a regular grid over the polygon (docs/scene.md).
    Grid([u32; 2]),
    /// That many points drawn uniformly inside the polygon (fixed per plane, not per seed).
    Random(u32),
    /// Explicit world points, which must lie on the plane and inside the polygon.
    Points(Vec<[f64; 3]>),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseSpec {
    /// Standard deviation of the white noise on every measurement, pixels.
    pub pixel_sigma: f64,
    /// Standard deviation of each step of every feature's random-walk drift, pixels.
    pub drift_sigma: f64,
    /// Time constant of a mean-reverting drift, seconds (0: the random walk, unbounded).
    pub drift_time_constant_s: f64,
    pub seed: u64,
    /// Add pixel noise to the goal image too (default: the goal image is exact).
    pub goal_noise: bool,
    /// Probability that a measurement is, for one step, an outlier (default 0).
    pub outlier_rate: f64,
    /// An outlier's distance from the true pixel: uniform in a disc of this radius, pixels.
    pub outlier_radius_px: f64,
    /// Probability, a step, that a track starts to follow a wrong point (default 0).
    pub stuck_rate: f64,
    /// Probability, a step, that a track swaps with its nearest neighbour's (default 0).
    pub swap_rate: f64,
}

impl Default for NoiseSpec {
    fn default() -> Self {
        Self {
            pixel_sigma: 0.0,
            drift_sigma: 0.0,
            drift_time_constant_s: 0.0,
            seed: 0,
            goal_noise: false,
            outlier_rate: 0.0,
            outlier_radius_px: 20.0,
            stuck_rate: 0.0,
            swap_rate: 0.0,
        }
    }
}

/// Default `max_linear_speed` per metre of `desired_depth`, 1/s: 5 m/s at a working distance
/// of 1 m, above the tool speed limits of common 6-axis arms (1-4 m/s), so that only a runaway
/// trips it; the loop's own commands stay near `gain x |t|` (0.25 m/s at 0.5 m and gain 0.5),
/// and a wrong first scale on `paper-fig3` commands 3.4 m/s for one step.
pub const DEFAULT_LINEAR_SPEED: f64 = 5.0;

/// Default `max_angular_speed`, rad/s: 180 deg/s, a wrist joint's usual limit.
pub const DEFAULT_ANGULAR_SPEED: f64 = std::f64::consts::PI;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlSpec {
    pub law: String,
    pub gain: f64,
    pub dt: f64,
    pub max_steps: u32,
    /// Coarse distance to the scene in the goal view (the paper's `d*`), metres.
    pub desired_depth: f64,
    /// A twist whose linear norm exceeds this (m/s) is a divergence (default:
    /// [`DEFAULT_LINEAR_SPEED`] x `desired_depth` per metre).
    pub max_linear_speed: Option<f64>,
    /// A twist whose angular norm exceeds this (rad/s) is a divergence.
    pub max_angular_speed: f64,
    /// Replaced by the two above: named in an error that says so.
    pub max_speed: Option<toml::Value>,
    /// Gains of the translation, of the rotation about x and y, and about z (default: `gain`).
    pub gain_v: Option<f64>,
    pub gain_xy: Option<f64>,
    pub gain_z: Option<f64>,
    /// Index (file order) of the feature the laws with one reference point use.
    pub reference_feature: Option<usize>,
    /// The plane single-homography laws start from (default: the one they judge best).
    pub plane: Option<String>,
    /// `"plane"` (default: one plane at a time) or `"fused"`, for `pbvs` and `2.5d`.
    pub homography: HomographySpec,
    /// The three features (indices) defining the virtual plane of `virtual-parallax`.
    pub triplet: Option<[usize; 3]>,
    /// Scale-free determinant below which single-homography laws switch planes.
    pub switch_det: f64,
    /// The fused laws' translation scale: `"paper"` (default: eq. 7 on `H_res` at every step)
    /// or `"fixed"` (set at the first step, carried by the planes' goal planes).
    pub scale: ScaleSpec,
    /// IBVS's goal depth of each point: `"estimated"` (default), `"goal-truth"` or
    /// `"desired-depth"`.
    pub ibvs_depth: crate::control::IbvsDepth,
    /// The fused `proposed` law holds each step's translation to its prediction from the last
    /// step and the commanded twist (default false: the paper's law).
    pub translation_gate: bool,
    /// The latency the laws with a pose estimate believe, control periods: they act on the
    /// pose predicted by the commands in flight (default 0: on the image's pose).
    pub latency_compensation_steps: u32,
}

#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum ScaleSpec {
    #[default]
    Paper,
    Fixed,
}

#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum HomographySpec {
    #[default]
    Plane,
    Fused,
}

impl Default for ControlSpec {
    fn default() -> Self {
        Self {
            law: "pbvs-oracle".into(),
            gain: 0.5,
            dt: 0.04,
            max_steps: 2000,
            desired_depth: 1.0,
            max_linear_speed: None,
            max_angular_speed: DEFAULT_ANGULAR_SPEED,
            max_speed: None,
            gain_v: None,
            gain_xy: None,
            gain_z: None,
            reference_feature: None,
            plane: None,
            homography: HomographySpec::Plane,
            triplet: None,
            switch_det: 0.01,
            scale: ScaleSpec::Paper,
            ibvs_depth: crate::control::IbvsDepth::Estimated,
            translation_gate: false,
            latency_compensation_steps: 0,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StopSpec {
    /// Converged when the camera is closer than this to the goal position, metres...
    pub translation: f64,
    /// ...and its rotation to the goal orientation is below this, degrees.
    pub rotation_deg: f64,
}

impl Default for StopSpec {
    fn default() -> Self {
        Self {
            translation: 1e-3,
            rotation_deg: 0.1,
        }
    }
}
