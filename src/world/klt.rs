//! The tracker on images: every frame rendered ([`Camera`]) and each feature followed from
//! frame to frame by pyramidal Lucas-Kanade with a forward-backward check (the
//! `optical-flow-lk` crate, whose kernels follow OpenCV's `calcOpticalFlowPyrLK` in fixed point
//! and give the same bits on every instruction set), and the features themselves detected in the
//! goal image (Shi-Tomasi) when the scene asks.
//!
//! Conventions: servo's pixel `(u, v)` has the top-left pixel's centre at `(0.5, 0.5)`; the
//! crate's at `(0, 0)`: a position crosses the seam by 0.5.
//!
//! A track starts at its feature's true pixel in the first frame (as a matcher against the
//! goal image would give it) and is then only tracked: each frame's template is the last
//! frame's patch at the last tracked position, so its error accumulates (drift), grows on weak
//! texture and at grazing angles. A track is lost, for good unless `redetect`, when the
//! tracker reports anything but a converged, round-trip-consistent match, when the position
//! leaves the image, or when its feature's true point leaves view or is hidden (the
//! simulator's knowledge that the patch is occluded). With `redetect`, a lost feature back in
//! view starts again at its true pixel.

use super::photo::{Camera, Shutter};
use super::sensor::{Frame, Sensor, SensorImage};
use super::{Sight, Viewpoint, World};
use crate::geometry::{Pixel, Pose};
use crate::model::{Detection, Feature, KltParams, Plane, TrueCamera};
use image_lk::GrayImage;
use optical_flow_lk::{TrackParams, TrackStatus, TrackerContext};

/// Half a pixel: servo's pixel centres minus the crate's.
const HALF: f32 = 0.5;

/// The image tracker of `[sensor] kind = "klt"`.
pub struct KltTracker {
    shutter: Shutter,
    params: KltParams,
    context: TrackerContext,
    /// The frame being tracked into.
    frame: GrayImage,
    /// Per feature, its track's position in the last frame (the crate's coordinates).
    tracks: Vec<Option<(f32, f32)>>,
    /// Per feature, whether its track was lost at the last frame (for the picture).
    lost: Vec<bool>,
    /// The tracked features' last positions and indices, for one tracking call.
    points: Vec<(f32, f32)>,
    index: Vec<usize>,
    view: Viewpoint,
}

impl std::fmt::Debug for KltTracker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KltTracker")
            .field("params", &self.params)
            .field("frames", &self.shutter.frames())
            .finish_non_exhaustive()
    }
}

impl KltTracker {
    /// A tracker of `features` features on `planes` seen through `camera`, one image every
    /// `period_s` seconds, the noise seeded by `seed`.
    pub fn new(
        camera: TrueCamera,
        planes: &[Plane],
        features: usize,
        params: KltParams,
        period_s: f64,
        seed: u64,
    ) -> Self {
        let (width, height) = (camera.width, camera.height);
        Self {
            shutter: Shutter::new(
                Camera::new(camera, planes, params.photometric, seed),
                period_s,
            ),
            params,
            context: TrackerContext::new(),
            frame: GrayImage::new(width, height),
            tracks: vec![None; features],
            lost: vec![false; features],
            points: Vec::with_capacity(features),
            index: Vec::with_capacity(features),
            view: Viewpoint::default(),
        }
    }

    fn track_params(&self) -> TrackParams {
        TrackParams {
            window_size: self.params.window_px,
            max_iterations: self.params.iterations,
            min_eigen_threshold: self.params.min_eigen as f32,
        }
    }
}

impl Sensor for KltTracker {
    /// The features' exact pixels at the goal: the points a detection defined, or the scene's.
    fn goal_image(&mut self, world: &World, world_from_goal: &Pose) -> Vec<Option<Pixel>> {
        let view = world.viewpoint(world_from_goal);
        (0..world.features().len())
            .map(|f| world.observe_from(&view, f))
            .collect()
    }

    fn measure(&mut self, world: &World, world_from_camera: &Pose, frame: &mut Frame) {
        let first = self.shutter.frames() == 0;
        self.shutter.take(world_from_camera, &mut self.frame);
        self.context.advance(&self.frame, self.params.levels);
        self.points.clear();
        self.index.clear();
        for (f, track) in self.tracks.iter().enumerate() {
            if let Some(p) = track {
                self.points.push(*p);
                self.index.push(f);
            }
        }
        self.lost.fill(false);
        if !self.points.is_empty() {
            let params = self.track_params();
            let results = self.context.track_fb(
                &self.points,
                None,
                params,
                self.params.fb_threshold_px as f32,
            );
            let (w, h) = (self.frame.width() as f32, self.frame.height() as f32);
            for (&f, r) in self.index.iter().zip(results) {
                let (x, y) = r.pos;
                let inside = x + HALF >= 0.0 && y + HALF >= 0.0 && x + HALF < w && y + HALF < h;
                if r.status == TrackStatus::Tracked && inside && x.is_finite() && y.is_finite() {
                    self.tracks[f] = Some(r.pos);
                } else {
                    self.tracks[f] = None;
                    self.lost[f] = true;
                }
            }
        }
        world.update_viewpoint(world_from_camera, &mut self.view);
        frame.measured.visible = 0;
        for f in 0..world.features().len() {
            let sight = world.classify_from(&self.view, f);
            frame.out_of_view[f] = sight == Sight::OutOfView;
            let truth = match sight {
                Sight::Measured(px) => Some(px),
                _ => None,
            };
            match truth {
                None => {
                    self.lost[f] |= self.tracks[f].is_some();
                    self.tracks[f] = None;
                }
                Some(px) if self.tracks[f].is_none() && (first || self.params.redetect) => {
                    self.tracks[f] = Some((px.x as f32 - HALF, px.y as f32 - HALF));
                }
                Some(_) => {}
            }
            frame.true_px[f] = self.tracks[f].and(truth);
            frame.measured.px[f] =
                self.tracks[f].map(|(x, y)| Pixel::new((x + HALF) as f64, (y + HALF) as f64));
            frame.measured.visible += usize::from(frame.measured.px[f].is_some());
        }
    }

    fn render_ns(&self) -> u64 {
        self.shutter.render_ns()
    }

    fn image(&self) -> Option<SensorImage<'_>> {
        Some(SensorImage {
            luma: self.frame.as_raw(),
            width: self.frame.width(),
            height: self.frame.height(),
            lost: &self.lost,
        })
    }
}

/// A detected corner's least score, as a share of the strongest on its plane (OpenCV's
/// `qualityLevel`).
const QUALITY: f32 = 0.01;

/// Why the goal image does not give a plane its features.
#[derive(Debug, Clone, PartialEq)]
pub struct TooFewCorners {
    /// The plane's index.
    pub plane: usize,
    /// Corners found on it.
    pub found: usize,
}

/// The features a detection finds in the goal image of `planes` seen through `camera` from
/// `wTg`: Shi-Tomasi corners (at least [`QUALITY`] of the strongest on their plane,
/// `min_spacing_px` apart) whose whole `window_px` window lies on one plane's region, the
/// strongest `per_plane` of each plane, each
/// back-projected onto its plane (the ray of its pixel through the true lens). Their order:
/// plane by plane, strongest first. A plane with fewer than `least` is an error.
pub fn detect_features(
    camera: TrueCamera,
    planes: &[Plane],
    world_from_goal: &Pose,
    detection: &Detection,
    least: usize,
) -> Result<Vec<Vec<Feature>>, TooFewCorners> {
    let (per_plane, min_spacing_px) = (detection.per_plane, detection.min_spacing_px);
    // The goal image is taught clean: no noise, no motion.
    let mut clean = detection.photometric;
    (clean.read_noise, clean.full_well, clean.exposure_s) = (0.0, 0.0, 0.0);
    let mut photo = Camera::new(camera, planes, clean, 0);
    let (width, height) = photo.size();
    let mut image = GrayImage::new(width, height);
    photo.shoot(world_from_goal, None, 0.0, 1.0, &mut image);
    let seen = photo.planes_seen(world_from_goal).to_vec();
    // Corners of any strength (spaced strongest first) whose window lies on one plane, then per
    // plane those within [`QUALITY`] of its strongest: a plane's own edges against another
    // surface do not count, and a plane of weak texture keeps its own best corners.
    let corners = optical_flow_lk::good_features_to_track(&image, 1e-7, min_spacing_px);
    let half = (detection.window_px / 2 + 1) as i64;
    let (w, h) = (width as i64, height as i64);
    let on_one_plane = |x: i64, y: i64| -> Option<usize> {
        if x < half || y < half || x + half >= w || y + half >= h {
            return None;
        }
        let id = seen[(y * w + x) as usize];
        let whole = (y - half..=y + half)
            .all(|j| (x - half..=x + half).all(|i| seen[(j * w + i) as usize] == id));
        (id > 0 && whole).then_some(id as usize - 1)
    };
    let inside: Vec<(usize, &optical_flow_lk::Corner)> = corners
        .iter()
        .filter_map(|c| Some((on_one_plane(c.x as i64, c.y as i64)?, c)))
        .collect();
    let mut strongest = vec![0.0f32; planes.len()];
    for (plane, c) in &inside {
        strongest[*plane] = strongest[*plane].max(c.score);
    }
    let mut found: Vec<Vec<Feature>> = vec![Vec::new(); planes.len()];
    for (plane, c) in inside {
        if found[plane].len() >= per_plane || c.score < QUALITY * strongest[plane] {
            continue;
        }
        let px = Pixel::new(c.x as f64 + 0.5, c.y as f64 + 0.5);
        let Some(ray) = camera.ray_of(&px) else {
            continue;
        };
        let ray = nalgebra::Vector3::new(ray.x, ray.y, 1.0);
        let (n, d) = planes[plane].in_camera(world_from_goal);
        let along = n.dot(&ray);
        if along.abs() < 1e-12 {
            continue;
        }
        let in_goal = ray * (d / along);
        found[plane].push(Feature {
            position: (world_from_goal * nalgebra::Point3::from(in_goal)).coords,
            plane,
        });
    }
    if let Some((plane, f)) = found.iter().enumerate().find(|(_, f)| f.len() < least) {
        return Err(TooFewCorners {
            plane,
            found: f.len(),
        });
    }
    Ok(found)
}
