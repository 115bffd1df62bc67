//! servo: a simulator for homography-based visual servoing in piecewise planar scenes.
//!
//! The modules are layers, in the order of the data flow of one servo step; each uses only the
//! layers above it in this list (`tests/servo/layers.rs` fails on any `crate::` path that runs
//! back up):
//! - [`stats`]: the one definition of each summary statistic of the tables;
//! - [`geometry`]: SE(3), theta-u, the pinhole camera, convex polygons;
//! - [`model`]: the scene model: planes, features, the tracker's noise;
//! - [`world`]: what the camera sees (visibility, occlusion, the rendered view) and the noisy
//!   tracker;
//! - [`vision`]: per-plane homographies, weights, fusion, decomposition, the joint estimate;
//! - [`control`]: the control laws behind one [`control::Controller`] trait;
//! - [`scene`]: the TOML scene file (the model, the law and its parameters, the stop rule, the
//!   batch draws), validated into a [`scene::Scene`] with located errors;
//! - [`sim`]: the closed loop and its metrics;
//! - [`log`]: CSV, MCAP and summary outputs;
//! - [`experiment`]: one run end to end, as the CLI calls it;
//! - [`compare`]: the table of a scene's runs, one row a law;
//! - [`batch`]: random-start batches, shards, aggregates and baseline checks;
//! - [`estimate`]: the motion estimators' accuracy at fixed poses (`servo estimate`);
//! - [`bench`]: per-stage timings of the servo step (`servo bench`);
//! - [`plot`]: SVG and PNG figures of a run or a batch.

#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod batch;
pub mod bench;
pub mod compare;
pub mod control;
pub mod estimate;
pub mod experiment;
pub mod geometry;
pub mod log;
pub mod model;
pub mod plot;
pub mod scene;
pub mod sim;
pub mod stats;
pub mod vision;
pub mod world;
