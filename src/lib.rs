//! Rescue Station: the operator control station for teleoperated rescue robots.
//!
//! The source tree is layered; each layer uses only the ones listed before it (its `mod.rs` says
//! which exactly, and `tests/layers.rs` fails when an import reaches up):
//!
//! - [`mapping`]: the pure core (geometry, scans, belief grid, mapper, scan matcher, metrics);
//! - [`session`]: the mission document (annotations, mission details, map layers, session files);
//! - [`logs`], [`export`], [`link`]: log files in, the rescue team's exports out, the native robot link;
//! - [`record`], [`sim`], [`ros2`]: MCAP recordings, the built-in simulated robot, ROS 2 robots;
//! - [`station`]: the station's plain state and its sources, without egui;
//! - [`ui`]: the egui panels and the eframe app, a thin layer over [`station`];
//! - [`cli`]: the command line.
//!
//! See ARCHITECTURE.md for the data flow.

pub mod cli;
pub mod export;
pub mod link;
pub mod logs;
pub mod mapping;
pub mod record;
pub mod report;
pub mod ros2;
pub mod session;
pub mod sim;
pub mod station;
pub mod ui;
