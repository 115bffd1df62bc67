//! servo: a simulator for homography-based visual servoing in piecewise planar scenes.
//!
//! The layout follows the data flow of one servo step:
//! - [`geometry`]: SE(3), theta-u, the pinhole camera, convex polygons;
//! - [`scene`]: the TOML scene file, validated into a [`scene::Scene`];
//! - [`world`]: what the camera sees (visibility, occlusion) and the noisy tracker;
//! - [`vision`]: per-plane homographies, weights, fusion, decomposition;
//! - [`control`]: the control laws behind one [`control::Controller`] trait;
//! - [`sim`]: the closed loop and its metrics;
//! - [`log`]: CSV, MCAP and summary outputs;
//! - [`experiment`]: one run end to end, as the CLI calls it;
//! - [`compare`]: the table of a scene's runs, one row a law;
//! - [`batch`]: random-start batches, shards, aggregates and baseline checks;
//! - [`estimate`]: the motion estimators' accuracy at fixed poses (`servo estimate`);
//! - [`bench`]: per-stage timings of the servo step (`servo bench`);
//! - [`plot`]: SVG and PNG figures of a run or a batch.

pub mod batch;
pub mod bench;
pub mod compare;
pub mod control;
pub mod estimate;
pub mod experiment;
pub mod geometry;
pub mod log;
pub mod plot;
pub mod scene;
pub mod sim;
pub mod vision;
pub mod world;
