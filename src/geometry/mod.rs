//! Rigid-body geometry: SE(3) exponential and logarithm, theta-u rotations, the pinhole camera,
//! lens distortion and convex planar polygons.
//!
//! Conventions (docs/conventions.md): a pose `aTb` maps coordinates of frame `b` into frame `a`,
//! `P_a = aRb P_b + atb`; camera frames have x right, y down, z along the optical axis; a twist
//! `[v, w]` is expressed in the moving (current camera) frame.

mod camera;
mod lens;
mod polygon;
mod se3;
mod twist;

pub use camera::{point_interaction, Intrinsics, Normalized, Pixel};
pub use lens::{Brown, Distortion, Fisheye, NewtonBatch, TRACKED_STEP};
pub use polygon::{Polygon, PolygonError};
pub use se3::{exp_se3, log_se3, rotation_angle, skew, theta_u, Pose};
pub use twist::Twist;
