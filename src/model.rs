//! The scene model: the cameras, the planes, their features and the tracker's noise, in the
//! world frame.
//!
//! These are the parts of a scene the world, the vision pipeline and the laws are built from;
//! they depend on [`crate::geometry`] alone. The scene file that holds them, with the run's
//! law, gains, stop rule and batch draws, is [`crate::scene`].

use crate::geometry::{Distortion, Intrinsics, Normalized, Pixel, Polygon, Pose};
use nalgebra::Vector3;
use std::ops::Deref;

/// The camera the simulator projects the world with: the true intrinsics and lens. Only the
/// world (what the camera sees) and the logs of the truth are given it; no law or estimator
/// takes one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrueCamera {
    intrinsics: Intrinsics,
    lens: Option<Distortion>,
}

/// The camera model the laws and the estimators believe in: every pixel they read is turned
/// into a ray with it. A scene's believed camera is its true one unless `[calibration]` says
/// otherwise; they are distinct types so that a law can be given only this one:
///
/// ```compile_fail
/// # let scene = servo::scene::Scene::load(std::path::Path::new("configs/paper-fig4.toml")).unwrap();
/// // The vision pipeline takes the believed camera; the true one is refused.
/// let pipeline = servo::vision::Pipeline::new(
///     scene.vision(), *scene.true_camera(), scene.plane_labels(), None);
/// ```
///
/// while the believed one is taken:
///
/// ```
/// # let scene = servo::scene::Scene::load(std::path::Path::new("configs/paper-fig4.toml")).unwrap();
/// let pipeline = servo::vision::Pipeline::new(
///     scene.vision(), *scene.believed_camera(), scene.plane_labels(), None);
/// ```
///
/// Its intrinsics (what it dereferences to) are those of the pinhole image the laws read:
/// the measurements reach a law corrected for the believed lens ([`crate::vision::Undistorter`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BelievedCamera {
    intrinsics: Intrinsics,
    lens: Option<Distortion>,
}

/// The constructors, the lens and the intrinsics (what it dereferences to) of a camera type.
macro_rules! camera {
    ($t:ident, $which:literal) => {
        impl $t {
            #[doc = concat!("The ", $which, " pinhole camera of intrinsics `k`.")]
            pub fn new(k: Intrinsics) -> Self {
                Self::with_lens(k, None)
            }

            #[doc = concat!("The ", $which, " camera of intrinsics `k` and lens distortion `lens` (`None`: a pinhole).")]
            pub fn with_lens(k: Intrinsics, lens: Option<Distortion>) -> Self {
                Self {
                    intrinsics: k,
                    lens,
                }
            }

            /// Its lens distortion (`None`: a pinhole).
            pub fn lens(&self) -> Option<&Distortion> {
                self.lens.as_ref()
            }
        }

        impl Deref for $t {
            type Target = Intrinsics;
            fn deref(&self) -> &Intrinsics {
                &self.intrinsics
            }
        }
    };
}

camera!(TrueCamera, "true");
camera!(BelievedCamera, "believed");

impl TrueCamera {
    /// The pixel where the camera images a point `p` of its frame, `K D(p / z)` (the lens's
    /// distortion `D`, the identity for a pinhole), or `None` when it is not in front of the
    /// camera. Whether it is in view is then decided on this pixel.
    pub fn image_of(&self, p: &Vector3<f64>) -> Option<Pixel> {
        match &self.lens {
            None => self.intrinsics.project(p),
            Some(lens) => {
                let ideal = self.intrinsics.project_normalized(p)?;
                Some(self.intrinsics.to_pixel(&lens.distort(&ideal)))
            }
        }
    }

    /// The pinhole (normalised) coordinates of the ray the camera images at pixel `px`,
    /// `D^-1(K^-1 px)`; `None` where the lens cannot be inverted (outside the image, beyond
    /// its fold).
    pub fn ray_of(&self, px: &Pixel) -> Option<Normalized> {
        let distorted = self.intrinsics.to_normalized(px);
        match &self.lens {
            None => Some(distorted),
            Some(lens) => lens.undistort(&distorted, &distorted),
        }
    }
}

/// A planar patch: a convex polygon whose normal faces the goal camera, and its features.
#[derive(Debug, Clone)]
pub struct Plane {
    /// The plane's name (letters, digits, '-' or '_').
    pub name: String,
    /// Its convex polygon (world frame).
    pub polygon: Polygon,
    /// Whether its features are seen from both sides.
    pub two_sided: bool,
    /// Indices of this plane's features in the scene's feature list.
    pub features: std::ops::Range<usize>,
    /// How its surface looks in the camera's images (`texture`).
    pub texture: Texture,
}

/// A procedural texture's pattern (`[[plane]] texture = { pattern = ... }`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pattern {
    /// Smooth value noise at two scales.
    Noise,
    /// Black and white squares.
    Checker,
    /// Dark and bright discs on grey.
    Blobs,
}

/// How a plane's surface looks (its conventions: [`crate::world::MipMap`]).
#[derive(Debug, Clone, PartialEq)]
pub enum Texture {
    /// A seeded procedural pattern of period `scale_m` metres and `contrast` in `(0, 1]`.
    Pattern {
        /// The pattern.
        pattern: Pattern,
        /// Its period, metres.
        scale_m: f64,
        /// Its contrast: the swing about mid grey, as a share of the full swing.
        contrast: f64,
        /// The seed of its random draws.
        seed: u64,
    },
    /// A grey image of `width x height` pixels (row-major), repeated every `size_m` metres.
    Image {
        /// Grey levels, row by row.
        luma: std::sync::Arc<[u8]>,
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
        /// The width and height it covers on the plane, metres.
        size_m: [f64; 2],
    },
}

impl Plane {
    /// The plane in the frame of a camera at `wTc`, as `n^T P = d` with `n` pointing away from
    /// the camera (`d > 0` on the visible side): `n = -R^T n_w`, `d = n_w^T t - offset`.
    pub fn in_camera(&self, world_from_camera: &Pose) -> (Vector3<f64>, f64) {
        let n_w = self.polygon.normal();
        let n = -(world_from_camera.rotation.inverse() * n_w);
        (
            n,
            n_w.dot(&world_from_camera.translation.vector) - self.polygon.offset(),
        )
    }
}

/// What a law knows of a plane without the truth: its name and which features the tracker
/// assigns to it (the image's segmentation into planes), not where the plane is.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneLabel {
    /// The plane's name.
    pub name: String,
    /// Indices of its features in the scene's feature list.
    pub features: std::ops::Range<usize>,
}

impl PlaneLabel {
    /// The plane of each of the `labels`' features, by feature index.
    pub fn feature_planes(labels: &[PlaneLabel]) -> Vec<usize> {
        let n = labels.last().map_or(0, |l| l.features.end);
        let mut plane = vec![0; n];
        for (i, l) in labels.iter().enumerate() {
            plane[l.features.clone()].fill(i);
        }
        plane
    }
}

/// The truth a run's options hand to its law, each only when an option asks for it (a law
/// sees nothing else of the truth, unless it is an oracle). Derived from the goal pose.
#[derive(Debug, Clone, Copy, Default)]
pub struct Taught<'a> {
    /// Every plane's unit normal in the goal camera frame (`[vision] goal_normal = "truth"`).
    pub goal_normals: Option<&'a [Vector3<f64>]>,
    /// Every feature's depth in the goal camera frame, metres (`[control] ibvs_depth =
    /// "goal-truth"`).
    pub goal_depths: Option<&'a [f64]>,
}

/// A 3D feature point (world frame) on one plane.
#[derive(Debug, Clone, Copy)]
pub struct Feature {
    /// Position in the world frame, metres.
    pub position: Vector3<f64>,
    /// Index of its plane.
    pub plane: usize,
}

/// The simulated tracker's errors (`[noise]`), pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Noise {
    /// White noise on every measured pixel, standard deviation per coordinate.
    pub pixel_sigma: f64,
    /// The drift's increment a step, standard deviation per coordinate.
    pub drift_sigma: f64,
    /// The factor each feature's drift keeps from one step to the next: 1 for the random walk
    /// (`drift_time_constant_s = 0`), `exp(-dt / tau)` for the mean-reverting drift of time
    /// constant `tau` (an Ornstein-Uhlenbeck process sampled exactly at the control period).
    pub drift_decay: f64,
    /// The seed of the noise stream (one stream a run).
    pub seed: u64,
    /// Whether the goal image is measured with the same white noise.
    pub goal_noise: bool,
    /// Probability that a measurement is replaced, for one step, by an outlier.
    pub outlier_rate: f64,
    /// An outlier (and the wrong point of a stuck track) lies uniformly in the disc of this
    /// radius about the true pixel, pixels.
    pub outlier_radius_px: f64,
    /// Probability, a step, that a track starts to follow a wrong point until it leaves view.
    pub stuck_rate: f64,
    /// Probability, a step, that a track swaps with the track of its nearest neighbour in the
    /// image: each then reports the other's point, until one of them leaves view.
    pub swap_rate: f64,
}

/// The photometric effects of the camera's images (`[sensor]`, the image sensor's): each off at
/// zero (their chain: [`crate::world::Camera`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Photometric {
    /// Read noise, standard deviation in grey levels.
    pub read_noise: f64,
    /// Electrons a pixel collects at grey level 255 (shot noise; 0: none).
    pub full_well: f64,
    /// Relative amplitude of the gain's sinusoidal change over time.
    pub gain_amplitude: f64,
    /// Period of the gain's change, seconds.
    pub gain_period_s: f64,
    /// Standard deviation of the defocus blur, pixels.
    pub defocus_sigma_px: f64,
    /// Exposure time, seconds (motion blur over the last `exposure_s` of the motion).
    pub exposure_s: f64,
    /// Renders averaged over the exposure.
    pub blur_samples: usize,
}

/// Where an image tracker's features come from (`[sensor] features`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FeatureSource {
    /// The scene's feature points.
    Scene,
    /// Shi-Tomasi corners of the goal image (`features_per_plane`, `min_spacing_px`).
    Detected {
        /// Most features a plane.
        per_plane: usize,
        /// Least distance between two features, pixels.
        min_spacing_px: u32,
    },
}

/// The image tracker's parameters (`[sensor] kind = "klt"`), validated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KltParams {
    /// Where the features come from.
    pub features: FeatureSource,
    /// Side of the tracking window, pixels (odd).
    pub window_px: usize,
    /// Pyramid levels.
    pub levels: usize,
    /// Most Lucas-Kanade iterations a level.
    pub iterations: usize,
    /// Largest forward-backward round-trip error of a kept track, pixels.
    pub fb_threshold_px: f64,
    /// Least mean minimum eigenvalue of a window's gradient matrix, (grey levels / pixel)^2.
    pub min_eigen: f64,
    /// Whether a lost feature back in view starts a new track.
    pub redetect: bool,
    /// The image's photometric effects.
    pub photometric: Photometric,
}

/// The ESM tracker's parameters (`[sensor] kind = "esm"`), validated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EsmParams {
    /// Where the features come from.
    pub features: FeatureSource,
    /// Side of the window a detected corner's neighbourhood must have on its plane, pixels.
    pub window_px: usize,
    /// Most ESM iterations a plane and frame.
    pub iterations: usize,
    /// Most template pixels a plane (a regular grid over its region in the goal image).
    pub pixels_per_plane: usize,
    /// Least zero-mean normalised cross-correlation of a kept plane's template and frame.
    pub min_correlation: f64,
    /// Least share of a plane's template pixels that must be seen for it to be kept.
    pub min_visible: f64,
    /// Whether a lost plane back in view starts again.
    pub redetect: bool,
    /// The image's photometric effects.
    pub photometric: Photometric,
}

/// What a detection of corners in the goal image needs of the sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// The goal image's photometric effects (its noise and motion are left out).
    pub photometric: Photometric,
    /// Side of the window a corner's neighbourhood must have on one plane, pixels.
    pub window_px: usize,
    /// Most features a plane.
    pub per_plane: usize,
    /// Least distance between two features, pixels.
    pub min_spacing_px: u32,
}

/// What measures the features (`[sensor] kind`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SensorKind {
    /// Exact projections with the synthetic errors of `[noise]` (the default).
    Points,
    /// Lucas-Kanade tracking on rendered images of the textured planes.
    Klt(KltParams),
    /// Each plane's homography aligned on rendered images by ESM.
    Esm(EsmParams),
}

impl SensorKind {
    /// Whether it measures on rendered images.
    pub fn on_images(&self) -> bool {
        !matches!(self, SensorKind::Points)
    }

    /// The corner detection its features come from (`features = "detected"`), if any.
    pub fn detection(&self) -> Option<Detection> {
        let (source, photometric, window_px) = match self {
            SensorKind::Points => return None,
            SensorKind::Klt(k) => (k.features, k.photometric, k.window_px),
            SensorKind::Esm(e) => (e.features, e.photometric, e.window_px),
        };
        match source {
            FeatureSource::Scene => None,
            FeatureSource::Detected {
                per_plane,
                min_spacing_px,
            } => Some(Detection {
                photometric,
                window_px,
                per_plane,
                min_spacing_px,
            }),
        }
    }
}

/// The arm between a law and its camera (`[robot]`), validated: how the commanded twist is
/// executed (`sim::Robot`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotParams {
    /// The twist is executed this many control periods after the image it was computed from.
    pub latency_steps: usize,
    /// A new image every this many control periods (1: every period); the law runs on each
    /// image and its twist is held in between.
    pub camera_every: usize,
    /// Time constant of the first-order lag the executed twist follows, seconds (0: none).
    pub time_constant_s: f64,
    /// Largest executed linear speed, m/s (infinite: none).
    pub linear_speed_limit: f64,
    /// Largest executed angular speed, rad/s.
    pub angular_speed_limit: f64,
    /// Largest change of the executed linear velocity, m/s^2.
    pub linear_accel_limit: f64,
    /// Largest change of the executed angular velocity, rad/s^2.
    pub angular_accel_limit: f64,
}
