//! The seam between the world and vision: a [`Sensor`] turns a camera pose into a [`Frame`],
//! whose [`Measurement`] is all a law reads of the image; the exact pixels and the out-of-view
//! flags beside it are the simulator's, for the logs and the metrics. The first sensor is the
//! synthetic feature tracker ([`SyntheticTracker`]): true projection + white pixel noise +
//! per-feature drift (a random walk, or mean-reverting with `[noise] drift_time_constant_s`).

use super::{Viewpoint, World};
use crate::geometry::Pixel;
use crate::geometry::Pose;
use crate::model::Noise;
use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;

/// What the sensor reports at one step, indexed by feature: all a law reads of the image.
/// A law's [`Observation`](crate::control::Observation) holds this, not the [`Frame`], so the
/// exact pixels are out of its reach:
///
/// ```compile_fail
/// fn peek(obs: &servo::control::Observation) -> usize {
///     obs.measured.true_px.len() // no such field: the truth stays with the frame
/// }
/// ```
///
/// while the measured pixels are:
///
/// ```
/// fn count(obs: &servo::control::Observation) -> usize {
///     obs.measured.px.len()
/// }
/// ```
#[derive(Debug, Clone, Default)]
pub struct Measurement {
    /// Measured pixel of each feature (`None`: not measured at this step).
    pub px: Vec<Option<Pixel>>,
    /// Number of measured features.
    pub visible: usize,
}

/// One step of the sensor: its measurement, and the truth beside it that only the simulator
/// reads (the logs, the metrics).
#[derive(Debug, Clone, Default)]
pub struct Frame {
    /// What the sensor reports.
    pub measured: Measurement,
    /// Exact pixel of each measured feature (`None`: not measured at this step).
    pub true_px: Vec<Option<Pixel>>,
    /// Per feature, whether it is out of view (behind the camera or outside the image).
    pub out_of_view: Vec<bool>,
}

impl Frame {
    /// A frame of `n` features, none measured.
    pub fn with_features(n: usize) -> Self {
        Self {
            measured: Measurement {
                px: vec![None; n],
                visible: 0,
            },
            true_px: vec![None; n],
            out_of_view: vec![false; n],
        }
    }
}

/// The picture a sensor measured its last frame on, for the logs: grey levels row by row,
/// and which tracks it lost on it.
#[derive(Debug, Clone, Copy)]
pub struct SensorImage<'a> {
    /// `width x height` grey levels, row by row.
    pub luma: &'a [u8],
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Per feature, whether its track was lost on this frame.
    pub lost: &'a [bool],
}

/// A sensor: from the world and a camera pose to what a law measures. Seeded and stateful
/// (a track's drift); the same seed gives the same frames.
pub trait Sensor: std::fmt::Debug + Send {
    /// The goal image: what the sensor reports at the goal pose `world_from_goal`, taught once
    /// before the run.
    fn goal_image(&mut self, world: &World, world_from_goal: &Pose) -> Vec<Option<Pixel>>;

    /// Measures every feature from the camera pose `world_from_camera` into `frame` (no
    /// allocation).
    fn measure(&mut self, world: &World, world_from_camera: &Pose, frame: &mut Frame);

    /// The image the last frame was measured on, for a sensor that measures on images.
    fn image(&self) -> Option<SensorImage<'_>> {
        None
    }

    /// Nanoseconds the last [`Sensor::measure`] spent rendering its image (`servo bench`'s
    /// render stage; 0 for a sensor without images).
    fn render_ns(&self) -> u64 {
        0
    }
}

/// A seeded tracker. Each measured feature carries a drift `d_k+1 = a d_k + drift_sigma e_k`
/// (`e_k` standard normal per axis): the random walk with `a = 1`, or a mean-reverting drift
/// with `a = exp(-dt / tau)`, whose standard deviation per axis settles at
/// `drift_sigma / sqrt(1 - a^2)` (about `drift_sigma sqrt(tau / (2 dt))`); a feature that leaves
/// view loses its track and restarts with zero drift when it is re-acquired. Every draw comes
/// from one xoshiro256++ generator seeded by `[noise] seed` (through SplitMix64,
/// `seed_from_u64`): a small-state generator whose integer arithmetic gives the same stream on
/// every machine, and whose four 64-bit words of state make the 400 normal draws of a
/// 100-feature step cheap (the ziggurat sampler of `rand_distr` on top).
#[derive(Debug, Clone)]
pub struct SyntheticTracker {
    noise: Noise,
    rng: Xoshiro256PlusPlus,
    drift: Vec<Vector2<f64>>,
    /// Per feature, the offset of the wrong point its track follows once stuck.
    stuck: Vec<Option<Vector2<f64>>>,
    /// Per feature, the feature whose track it has swapped with (`[noise] swap_rate`).
    swapped: Vec<Option<usize>>,
    /// Per feature, whether its swap draw succeeded this step.
    swaps: Vec<bool>,
    /// The camera pose of the current step, prepared for classifying ([`World::update_viewpoint`]).
    view: Viewpoint,
}

impl SyntheticTracker {
    /// A tracker of `features` features with `noise`, seeded by `noise.seed`.
    pub fn new(noise: Noise, features: usize) -> Self {
        Self {
            noise,
            rng: Xoshiro256PlusPlus::seed_from_u64(noise.seed),
            drift: vec![Vector2::zeros(); features],
            stuck: vec![None; features],
            swapped: vec![None; features],
            swaps: vec![false; features],
            view: Viewpoint::default(),
        }
    }

    /// With probability `outlier_rate`, an outlier's offset from the true pixel, uniform in the
    /// disc of radius `outlier_radius_px` (`r = R sqrt(u)`); no draw at a zero rate, so the
    /// stream of the other draws is the same as without outliers.
    fn outlier(&mut self) -> Option<Vector2<f64>> {
        if self.noise.outlier_rate == 0.0 || self.rng.gen::<f64>() >= self.noise.outlier_rate {
            return None;
        }
        Some(self.in_disc())
    }

    /// With probability `stuck_rate`, the offset of the wrong point a track starts to follow
    /// for good (until it leaves view): uniform in the disc of `outlier_radius_px`. No draw at
    /// a zero rate.
    fn sticks(&mut self) -> Option<Vector2<f64>> {
        if self.noise.stuck_rate == 0.0 || self.rng.gen::<f64>() >= self.noise.stuck_rate {
            return None;
        }
        Some(self.in_disc())
    }

    /// Track swaps, after every feature is measured: a swapped pair reports each other's
    /// points until one of them is not measured; then every measured track not swapped draws,
    /// with probability `swap_rate` (in feature order, no draw at a zero rate), and each that
    /// drew a swap, if still free, swaps with the nearest free measured track in the image.
    fn swap(&mut self, frame: &mut Frame) {
        if self.noise.swap_rate == 0.0 {
            return;
        }
        let px = &mut frame.measured.px;
        for f in 0..px.len() {
            if let Some(g) = self.swapped[f] {
                if px[f].is_none() || px[g].is_none() {
                    (self.swapped[f], self.swapped[g]) = (None, None);
                }
            }
        }
        for ((draws, m), swapped) in self.swaps.iter_mut().zip(px.iter()).zip(&self.swapped) {
            *draws =
                m.is_some() && swapped.is_none() && self.rng.gen::<f64>() < self.noise.swap_rate;
        }
        for f in 0..px.len() {
            if !self.swaps[f] || self.swapped[f].is_some() {
                continue;
            }
            let Some(at) = frame.true_px[f] else {
                continue; // (a measured feature always has its true pixel)
            };
            let nearest = (0..px.len())
                .filter(|&g| g != f && px[g].is_some() && self.swapped[g].is_none())
                .filter_map(|g| Some((g, (frame.true_px[g]? - at).norm_squared())))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((g, _)) = nearest {
                (self.swapped[f], self.swapped[g]) = (Some(g), Some(f));
            }
        }
        for f in 0..px.len() {
            if let Some(g) = self.swapped[f].filter(|&g| g > f) {
                px.swap(f, g);
            }
        }
    }

    /// A point uniform in the disc of radius `outlier_radius_px` (`r = R sqrt(u)`).
    fn in_disc(&mut self) -> Vector2<f64> {
        let r = self.noise.outlier_radius_px * self.rng.gen::<f64>().sqrt();
        let a = std::f64::consts::TAU * self.rng.gen::<f64>();
        Vector2::new(r * a.cos(), r * a.sin())
    }

    fn gaussian2(&mut self, sigma: f64) -> Vector2<f64> {
        if sigma == 0.0 {
            return Vector2::zeros();
        }
        let x: f64 = StandardNormal.sample(&mut self.rng);
        let y: f64 = StandardNormal.sample(&mut self.rng);
        Vector2::new(x, y) * sigma
    }
}

impl Sensor for SyntheticTracker {
    /// The exact projection at the goal pose, plus white noise when `goal_noise`.
    fn goal_image(&mut self, world: &World, world_from_goal: &Pose) -> Vec<Option<Pixel>> {
        let view = world.viewpoint(world_from_goal);
        (0..world.features().len())
            .map(|f| {
                let px = world.observe_from(&view, f)?;
                let sigma = if self.noise.goal_noise {
                    self.noise.pixel_sigma
                } else {
                    0.0
                };
                Some(px + self.gaussian2(sigma))
            })
            .collect()
    }

    /// The exact pixel + the track's drift + white noise of every measured feature.
    fn measure(&mut self, world: &World, world_from_camera: &Pose, frame: &mut Frame) {
        frame.measured.visible = 0;
        world.update_viewpoint(world_from_camera, &mut self.view);
        for f in 0..world.features().len() {
            let sight = world.classify_from(&self.view, f);
            frame.out_of_view[f] = sight == super::Sight::OutOfView;
            let truth = match sight {
                super::Sight::Measured(px) => Some(px),
                _ => None,
            };
            frame.true_px[f] = truth;
            frame.measured.px[f] = match truth {
                None => {
                    self.drift[f] = Vector2::zeros();
                    self.stuck[f] = None;
                    None
                }
                Some(px) => {
                    frame.measured.visible += 1;
                    let step = self.gaussian2(self.noise.drift_sigma);
                    self.drift[f] = self.drift[f] * self.noise.drift_decay + step;
                    let white = self.gaussian2(self.noise.pixel_sigma);
                    if self.stuck[f].is_none() {
                        self.stuck[f] = self.sticks();
                    }
                    Some(match (self.stuck[f], self.outlier()) {
                        (_, Some(offset)) => px + offset,
                        (Some(wrong), None) => px + wrong + white,
                        (None, None) => px + self.drift[f] + white,
                    })
                }
            };
        }
        self.swap(frame);
    }
}
