//! `rescue-station` without a subcommand: the station window.
//!
//! - no flags: the built-in simulated robot, in-process, through the real Zenoh link on loopback;
//! - `--connect` / `--listen` / `--zenoh-config`: real robots over Zenoh;
//! - `--ros2` (with `--connect`, `--domain`, `--namespace`, topic flags): a ROS 2 robot over
//!   rmw_zenoh (or `--bridge`: zenoh-bridge-ros2dds), the operator's markers published back on
//!   `--markers-topic`;
//! - `--open FILE`: a saved session, a Carmen / DP-SLAM log or an MCAP recording (no simulated
//!   robot unless a link flag is given too).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use super::flags::{MapperFlags, Ros2Flags};
use crate::link::zenoh_cfg::Endpoints;
use crate::ui::app::{AppConfig, GamepadChoice, LiveChoice, run};

/// Flags of the station window (used when no subcommand is given).
#[derive(Debug, Args)]
pub struct StationArgs {
    /// Connect to robots (or a Zenoh router) at this endpoint, e.g. tcp/192.168.1.20:7447.
    /// Repeatable.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Listen for robots on this endpoint, e.g. tcp/0.0.0.0:7447. Repeatable.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Start from this Zenoh configuration file (JSON5).
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Mission keys (`--keys DIR --identity station-NAME`): mutual TLS and access control, also
    /// for robots reached from File > Connect.
    #[command(flatten)]
    pub keys: super::keys_cmd::KeysFlags,
    /// Open a saved session (.json), a Carmen / DP-SLAM log or an MCAP link recording (logs and
    /// recordings are replayed through the fallback mapper).
    #[arg(long, value_name = "FILE")]
    pub open: Option<PathBuf>,
    /// Run the station's fallback mapper on every robot's scans, beside the robot's own map (the
    /// robots panel then lets the operator choose which one is shown). Default: only for robots
    /// that send no map.
    #[arg(long)]
    pub fallback: bool,
    /// How the station's fallback mapper places live robots' scans: `none` (at the robot's pose,
    /// the seed's mapper), `scan-match` (aligned to the map so far first) or `graph` (also closes
    /// loops: the map and path are redrawn from the optimised poses within a second or two of a
    /// closure); docs/scan-matching.md. Replays choose in their panel.
    #[arg(long, value_name = "MODE", default_value_t = crate::mapping::scanmatch::PoseCorrection::None)]
    pub pose_correction: crate::mapping::scanmatch::PoseCorrection,
    /// The robot runs ROS 2 (see the ROS 2 flags: `--domain`, `--namespace`, topic names).
    #[command(flatten)]
    pub ros2: Ros2Flags,
    /// The fallback mapper's numbers for replays and live robots (`--resolution 0.05` for a
    /// building-scale map), as for `map`.
    #[command(flatten)]
    pub mapper: MapperFlags,
    /// With `--ros2`: publish the operator's victims and features as a latched
    /// `visualization_msgs/MarkerArray` on this topic.
    #[arg(long, value_name = "TOPIC", default_value = crate::station::ros2_live::DEFAULT_MARKERS_TOPIC)]
    pub markers_topic: String,
    /// With `--ros2`: do not publish the markers.
    #[arg(long)]
    pub no_markers: bool,
    /// With `--ros2`: teleoperation set-points go to this topic (relative to `--namespace`).
    #[arg(long, value_name = "TOPIC", default_value = crate::ros2::cmd_vel::DEFAULT_CMD_VEL_TOPIC)]
    pub cmd_vel_topic: String,
    /// Teleoperation: full speed forward / back, m/s.
    #[arg(
        long,
        value_name = "M/S",
        default_value_t = 0.5,
        allow_negative_numbers = true
    )]
    pub drive_max_speed: f64,
    /// Teleoperation: full turn rate, rad/s.
    #[arg(
        long,
        value_name = "RAD/S",
        default_value_t = 1.0,
        allow_negative_numbers = true
    )]
    pub drive_max_turn: f64,
    /// Teleoperation: fraction of the limits in slow mode (Shift).
    #[arg(
        long,
        value_name = "FRACTION",
        default_value_t = 0.3,
        allow_negative_numbers = true
    )]
    pub drive_slow: f64,
    /// Teleoperation: set-points per second while driving.
    #[arg(
        long,
        value_name = "HZ",
        default_value_t = 10.0,
        allow_negative_numbers = true
    )]
    pub drive_rate: f64,
    /// With `--ros2`: send `geometry_msgs/TwistStamped` (as Jazzy's diff_drive_controller expects)
    /// instead of `Twist`.
    #[arg(long)]
    pub cmd_vel_stamped: bool,
    /// Do not read gamepads (their settings: `gamepad.json` in the config directory,
    /// `~/.config/rescue-station/` or `$RESCUE_STATION_CONFIG_DIR`).
    #[arg(long)]
    pub no_gamepad: bool,
    /// Disk budget of the flight recordings (all of them together; the oldest are deleted first,
    /// never the current one), e.g. `2GiB`, `500MB`.
    #[arg(long, value_name = "SIZE", default_value = "2GiB", value_parser = crate::station::recorder::parse_byte_size)]
    pub record_budget: u64,
    /// Do not record live sessions (the flight recorder is on by default).
    #[arg(long)]
    pub no_record: bool,
}

impl StationArgs {
    /// The teleoperation limits these flags give, checked.
    pub fn teleop(&self) -> anyhow::Result<crate::station::teleop::TeleopConfig> {
        let config = crate::station::teleop::TeleopConfig {
            max_linear: self.drive_max_speed,
            max_angular: self.drive_max_turn,
            slow_factor: self.drive_slow,
            rate_hz: self.drive_rate,
            ..crate::station::teleop::TeleopConfig::default()
        };
        config.validate().context("invalid --drive-* settings")?;
        Ok(config)
    }

    /// Which live link these flags ask for.
    pub fn live(&self) -> anyhow::Result<LiveChoice> {
        let link_given =
            !self.connect.is_empty() || !self.listen.is_empty() || self.zenoh_config.is_some();
        let endpoints = Endpoints {
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            config_file: self.zenoh_config.clone(),
            keys: None,
        };
        if self.keys.keys.is_some() && self.ros2.ros2 {
            anyhow::bail!(
                "--keys secures the Rescue Station link; a ROS 2 robot's session is secured by its \
                 own Zenoh config (--zenoh-config FILE)"
            );
        }
        if self.ros2.ros2 {
            let endpoints = if link_given {
                endpoints
            } else {
                // rmw_zenoh's own default: the router on this machine.
                Endpoints {
                    connect: vec![crate::station::ros2_live::DEFAULT_ROUTER.to_string()],
                    ..endpoints
                }
            };
            let markers_topic = if self.no_markers {
                None
            } else {
                Some(
                    crate::station::ros2_live::check_markers_topic(&self.markers_topic)
                        .map_err(|e| anyhow::anyhow!("--markers-topic: {e}"))?,
                )
            };
            let robot = crate::ros2::Ros2Config {
                pose_correction: self.pose_correction,
                ..self.ros2.config(self.mapper.config())
            };
            crate::ros2::Ros2Robot::new(robot.clone()).context("invalid ROS 2 settings")?;
            return Ok(LiveChoice::Ros2(Box::new(
                crate::station::ros2_live::Ros2LiveConfig {
                    endpoints,
                    robot,
                    markers_topic,
                    cmd_vel_topic: self.cmd_vel_topic.clone(),
                    cmd_vel_stamped: self.cmd_vel_stamped,
                },
            )));
        }
        Ok(if link_given {
            LiveChoice::Link(endpoints.with_keys(self.keys.station()?))
        } else if self.open.is_some() || self.keys.keys.is_some() {
            // With keys the operator means real robots: they are reached from File > Connect
            // (with the keys), not the built-in simulated robot.
            LiveChoice::None
        } else {
            LiveChoice::Simulated
        })
    }
}

/// Opens the window and runs until it is closed.
pub fn run_station(args: &StationArgs) -> anyhow::Result<()> {
    let data_dir = crate::station::autosave::data_dir();
    if data_dir.is_none() {
        tracing::warn!(
            "no data directory (set {}): autosave and crash restore are off",
            crate::station::autosave::DATA_DIR_ENV
        );
    }
    let mapper = args.mapper.config();
    mapper.validate().context("invalid mapper settings")?;
    let station = crate::link::StationConfig {
        fallback_mapper: mapper,
        fallback: if args.fallback {
            crate::link::FallbackPolicy::Always
        } else {
            crate::link::FallbackPolicy::Auto
        },
        pose_correction: args.pose_correction,
        ..crate::link::StationConfig::default()
    };
    let record = match (&data_dir, args.no_record) {
        (_, true) => None,
        (None, false) => {
            tracing::warn!("no data directory: live sessions are not recorded");
            None
        }
        (Some(d), false) => Some(crate::station::recorder::RecorderConfig {
            budget_bytes: args.record_budget,
            ..crate::station::recorder::RecorderConfig::in_data_dir(d)
        }),
    };
    let config = AppConfig {
        live: args.live()?,
        station,
        data_dir,
        open: args.open.clone(),
        mapper,
        teleop: args.teleop()?,
        gamepad: if args.no_gamepad {
            GamepadChoice::Off
        } else {
            GamepadChoice::from_config_dir(crate::station::gamepad::config_dir())
        },
        sim: crate::sim::SimConfig::default(),
        record,
        keys: args.keys.station()?,
    };
    run(config)
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("the station window failed")
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    fn args(line: &[&str]) -> StationArgs {
        let mut all = vec!["rescue-station"];
        all.extend_from_slice(line);
        crate::cli::Cli::try_parse_from(all).unwrap().station
    }

    #[test]
    fn no_flags_means_the_simulated_robot() {
        assert!(matches!(args(&[]).live().unwrap(), LiveChoice::Simulated));
        assert!(matches!(
            args(&["--open", "s.json"]).live().unwrap(),
            LiveChoice::None
        ));
        let LiveChoice::Link(e) = args(&["--connect", "tcp/10.0.0.2:7447", "--open", "s.json"])
            .live()
            .unwrap()
        else {
            panic!("expected a link")
        };
        assert_eq!(e.connect, ["tcp/10.0.0.2:7447"]);
        // Keys without a link: real robots come from File > Connect, no simulated robot.
        assert!(matches!(
            args(&["--keys", "/mission"]).live().unwrap(),
            LiveChoice::None
        ));
    }

    #[test]
    fn ros2_flags_describe_a_ros2_robot_with_markers() {
        let LiveChoice::Ros2(c) = args(&[
            "--connect",
            "tcp/10.0.0.9:7447",
            "--ros2",
            "--domain",
            "7",
            "--namespace",
            "/robot1",
        ])
        .live()
        .unwrap() else {
            panic!("expected ROS 2")
        };
        assert_eq!(c.endpoints.connect, ["tcp/10.0.0.9:7447"]);
        assert_eq!(c.robot.naming.domain, 7);
        assert_eq!(c.robot.robot_id(), "ros2:/robot1");
        assert_eq!(c.markers_topic.as_deref(), Some("/rescue_station/victims"));

        let LiveChoice::Ros2(c) = args(&["--ros2", "--no-markers"]).live().unwrap() else {
            panic!("expected ROS 2")
        };
        assert_eq!(
            c.endpoints.connect,
            ["tcp/127.0.0.1:7447"],
            "rmw_zenoh's router"
        );
        assert_eq!(c.markers_topic, None);

        let e = args(&["--ros2", "--markers-topic", "victims"])
            .live()
            .unwrap_err();
        assert!(e.to_string().contains("--markers-topic"), "{e}");
        let t = args(&["--drive-max-speed", "0.8", "--drive-rate", "20"])
            .teleop()
            .unwrap();
        assert_eq!((t.max_linear, t.rate_hz), (0.8, 20.0));
        let e = args(&["--drive-max-speed", "-1"]).teleop().unwrap_err();
        assert!(format!("{e:#}").contains("max_linear"), "{e:#}");
        let e = args(&["--drive-rate", "1"]).teleop().unwrap_err();
        assert!(format!("{e:#}").contains("deadman"), "{e:#}");
        let e = args(&["--ros2", "--namespace", "bad name!"])
            .live()
            .unwrap_err();
        assert!(format!("{e:#}").contains("ROS 2"), "{e:#}");
    }

    #[test]
    fn the_flight_recorder_flags() {
        let a = args(&[]);
        assert_eq!(a.record_budget, 2 << 30);
        assert!(!a.no_record);
        let a = args(&["--record-budget", "500MiB", "--no-record"]);
        assert_eq!(a.record_budget, 500 << 20);
        assert!(a.no_record);
        let e = crate::cli::Cli::try_parse_from(["rescue-station", "--record-budget", "plenty"])
            .unwrap_err();
        assert!(e.to_string().contains("--record-budget"), "{e}");
    }
}
