//! Rescue Station: the operator control station for teleoperated rescue robots.
//!
//! The library holds every part that knows nothing of the GUI (grid, mapper, logs, link, exports);
//! the `ui` module is a thin egui layer over it. See ARCHITECTURE.md for the data flow.

pub mod annotations;
pub mod cli;
pub mod eval;
pub mod export;
pub mod fsutil;
pub mod geometry;
pub mod grid;
pub mod logs;
pub mod mapper;
pub mod odometry;
pub mod render;
pub mod scan;
pub mod scanmatch;
pub mod session;
pub mod trajectory;
