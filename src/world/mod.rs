//! The simulated world: which features a camera sees, and the noisy tracker that measures them.

mod sensor;

pub use sensor::{Frame, Sensor};

use crate::geometry::{Intrinsics, Pose};
use crate::scene::{Feature, Plane, Scene};
use nalgebra::{Point2, Point3};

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
    pub camera: Intrinsics,
    pub planes: Vec<Plane>,
    pub features: Vec<Feature>,
}

impl World {
    pub fn new(scene: &Scene) -> Self {
        Self {
            camera: scene.camera,
            planes: scene.planes.clone(),
            features: scene.features.clone(),
        }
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
        let feature = &self.features[f];
        let plane = &self.planes[feature.plane];
        let centre = w_t_c.translation.vector;
        let in_camera = w_t_c.inverse_transform_point(&Point3::from(feature.position));
        let in_view = self
            .camera
            .project(&in_camera.coords)
            .filter(|px| self.camera.contains(px));
        let Some(px) = in_view else {
            return Sight::OutOfView;
        };
        if !plane.two_sided && plane.polygon.signed_distance(&centre) <= 0.0 {
            return Sight::Hidden;
        }
        let occluded = self.planes.iter().enumerate().any(|(j, other)| {
            j != feature.plane && other.polygon.blocks_segment(&centre, &feature.position)
        });
        if occluded {
            Sight::Hidden
        } else {
            Sight::Measured(px)
        }
    }
}
