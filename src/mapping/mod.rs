//! The mapping core: sensor data, geometry, the belief grid and the seed's mapper, the scan matcher,
//! trajectories and the metrics that score them, belief colours. Pure: no I/O, no threads, no network.
//! May use: nothing else in the crate.

pub mod camera;
pub mod coverage;
pub mod drift;
pub mod eval;
pub mod geometry;
pub mod grid;
pub mod icp;
pub mod jitter;
pub mod mapper;
pub mod occupancy;
pub mod odometry;
pub mod pyramid;
pub mod recast;
pub mod render;
pub mod routes;
pub mod scan;
pub mod scanmatch;
pub mod trajectory;
