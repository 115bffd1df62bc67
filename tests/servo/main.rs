//! The integration tests, one binary (one link on a fresh machine instead of one per file):
//! each module tests one part of servo through its public API or its binary.

mod common;

mod alloc;
mod batch;
mod bench;
mod calibration;
mod claims;
mod control_laws;
mod estimate;
mod faults;
mod filtered;
mod fuzz;
mod geometry;
mod images;
mod interrupt;
mod layers;
mod lens;
mod logs;
mod oracle_loop;
mod output;
mod plot;
mod proposed_loop;
mod render;
mod robot;
mod scene_errors;
mod sensor;
mod visibility;
mod vision;
mod weights;
