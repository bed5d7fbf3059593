//! Everything written for people and tools outside the station: map images and ROS maps.

pub mod nav2;
pub mod raster;
