//! The simulated world: which features a camera sees, and the noisy tracker that measures them.

mod sensor;

pub use sensor::{Frame, Sensor};

use crate::geometry::{Intrinsics, Pose};
use crate::scene::{Feature, Plane, Scene};
use nalgebra::{Matrix3, Point2, Vector3};

/// Whether a feature is measured, and why not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sight {
    /// In view and not hidden: its exact pixel.
    Measured(Point2<f64>),
    /// Behind the camera or outside the image.
    OutOfView,
    /// In the image but on its plane's hidden side or behind another polygon.
    Hidden,
}

/// The static scene as the simulator sees it: camera model, planar patches and feature points.
#[derive(Debug, Clone)]
pub struct World {
    camera: Intrinsics,
    planes: Vec<Plane>,
    features: Vec<Feature>,
    /// `side[f * planes + j]`: signed distance of feature `f` to plane `j` (constant: the
    /// scene does not move), for the occlusion test.
    side: Vec<f64>,
}

/// A camera pose prepared for classifying many features: `cRw`, `ctw` and the centre.
#[derive(Debug, Clone, Copy)]
pub struct Viewpoint {
    c_r_w: Matrix3<f64>,
    c_t_w: Vector3<f64>,
    centre: Vector3<f64>,
}

impl Viewpoint {
    /// From the camera pose `wTc`.
    pub fn of(w_t_c: &Pose) -> Self {
        let c_r_w = w_t_c.rotation.to_rotation_matrix().matrix().transpose();
        let centre = w_t_c.translation.vector;
        Self {
            c_r_w,
            c_t_w: -(c_r_w * centre),
            centre,
        }
    }
}

impl World {
    pub fn new(scene: &Scene) -> Self {
        let side = scene
            .features
            .iter()
            .flat_map(|f| {
                scene
                    .planes
                    .iter()
                    .map(|p| p.polygon.signed_distance(&f.position))
            })
            .collect();
        Self {
            camera: scene.camera,
            planes: scene.planes.clone(),
            features: scene.features.clone(),
            side,
        }
    }

    pub fn features(&self) -> &[Feature] {
        &self.features
    }

    /// The exact pixel of feature `f` seen from the camera pose `wTc`, or `None` when it is not
    /// measured: behind the camera, outside the image, on the hidden side of its plane (unless
    /// the plane is two-sided), or hidden by another polygon on the line of sight.
    pub fn observe(&self, w_t_c: &Pose, f: usize) -> Option<Point2<f64>> {
        match self.classify(w_t_c, f) {
            Sight::Measured(px) => Some(px),
            Sight::OutOfView | Sight::Hidden => None,
        }
    }

    /// Why feature `f` is or is not measured from `wTc` (see [`World::observe`]).
    pub fn classify(&self, w_t_c: &Pose, f: usize) -> Sight {
        self.classify_from(&Viewpoint::of(w_t_c), f)
    }

    /// [`World::classify`] from a prepared viewpoint (the tracker's loop over features).
    pub fn classify_from(&self, view: &Viewpoint, f: usize) -> Sight {
        let feature = &self.features[f];
        let plane = &self.planes[feature.plane];
        let in_camera = view.c_r_w * feature.position + view.c_t_w;
        let in_view = self
            .camera
            .project(&in_camera)
            .filter(|px| self.camera.contains(px));
        let Some(px) = in_view else {
            return Sight::OutOfView;
        };
        let centre = &view.centre;
        if !plane.two_sided && plane.polygon.signed_distance(centre) <= 0.0 {
            return Sight::Hidden;
        }
        let sides = &self.side[f * self.planes.len()..(f + 1) * self.planes.len()];
        let occluded = self
            .planes
            .iter()
            .zip(sides)
            .enumerate()
            .any(|(j, (other, &db))| {
                j != feature.plane
                    && other.polygon.blocks_segment_from(
                        centre,
                        &feature.position,
                        other.polygon.signed_distance(centre),
                        db,
                    )
            });
        if occluded {
            Sight::Hidden
        } else {
            Sight::Measured(px)
        }
    }
}
