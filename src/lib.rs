//! Rescue Station: the operator control station for teleoperated rescue robots.
//!
//! The library holds every part that knows nothing of the GUI (grid, mapper, logs, link, exports);
//! the `ui` module is a thin egui layer over it. See ARCHITECTURE.md for the data flow.

pub mod annotations;
pub mod app;
pub mod app_state;
pub mod autosave;
pub mod camera;
pub mod cli;
pub mod connect;
pub mod eval;
pub mod export;
pub mod export_job;
pub mod fsutil;
pub mod geometry;
pub mod grid;
pub mod link;
pub mod live;
pub mod logs;
pub mod mapper;
pub mod odometry;
pub mod record;
pub mod render;
pub mod replay;
pub mod ros2;
pub mod scan;
pub mod scanmatch;
pub mod session;
pub mod sim;
pub mod source;
pub mod teleop;
pub mod trajectory;
pub mod ui;
pub mod view;
