//! The station's plain state, without egui: what the operator sees and does ([`app_state`]), where the
//! data comes from (replay, the native link, ROS 2 robots, the built-in sim), autosave, teleoperation
//! (keys, on-screen pad, gamepads), dropped files, exports on a worker, the map view's transform.
//! Tested without a window.
//! May use: `mapping`, `session`, `logs`, `export`, `link`, `record`, `sim`, `ros2`.

pub mod app_state;
pub mod autosave;
pub mod connect;
pub mod dropped;
pub mod evidence;
pub mod export_job;
pub mod gamepad;
pub mod gamepad_poll;
pub mod live;
pub mod recorder;
pub mod replay;
pub mod ros2_live;
pub mod route_worker;
pub mod source;
pub mod teleop;
pub mod view;
