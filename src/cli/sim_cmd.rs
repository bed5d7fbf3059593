//! `rescue-station sim`: the built-in simulated robot, headless, on the real Zenoh link.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use super::flags::{LinkFlags, MapperFlags};
use super::interrupt::wait_until;
use crate::sim::{self, Arena, PilotKind, SimConfig};

/// Arguments of `sim`.
#[derive(Debug, Args)]
pub struct SimArgs {
    /// Link id: keys are `rescue/<ID>/...` (letters, digits, `_`, `-`).
    #[arg(long, default_value = "sim", value_name = "ID")]
    pub robot_id: String,
    /// Display name (default: "Simulated robot <ID>").
    #[arg(long)]
    pub name: Option<String>,
    /// Arena file (JSON, see docs/ARENA.md); default: the built-in yellow arena.
    #[arg(long, value_name = "FILE")]
    pub arena: Option<PathBuf>,
    /// Where to listen / connect; default `--listen tcp/127.0.0.1:7447`.
    #[command(flatten)]
    pub link: LinkFlags,
    /// Stop after this many simulated seconds (default: at Ctrl+C).
    #[arg(long, value_name = "N")]
    pub seconds: Option<f64>,
    /// Cruise speed in m/s.
    #[arg(long, default_value_t = 0.3)]
    pub speed: f64,
    /// Simulated seconds per wall-clock second.
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// Random seed (sensor noise, odometry errors, wandering).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Wander instead of driving the arena's waypoint route.
    #[arg(long, conflicts_with = "still")]
    pub wander: bool,
    /// Stand still until a station drives the robot (cmd_vel).
    #[arg(long)]
    pub still: bool,
    /// No forward camera (nothing published on `rescue/<ID>/camera`).
    #[arg(long)]
    pub no_camera: bool,
    /// Camera frames per second (320×240 JPEG).
    #[arg(long, default_value_t = 5.0, value_name = "HZ")]
    pub camera_rate: f64,
    /// No onboard mapper: publish only scans and odometry (the station maps them).
    #[arg(long)]
    pub scans_only: bool,
    /// Epoch to announce (default: Unix time in ms, new at every start).
    #[arg(long, value_name = "N")]
    pub epoch: Option<u64>,
    /// Before driving, wait up to N seconds for a station or recorder to subscribe.
    #[arg(long, value_name = "N")]
    pub wait_for_station: Option<f64>,
    /// Onboard mapper numbers.
    #[command(flatten)]
    pub mapper: MapperFlags,
    /// Teleoperation: fastest forward/backward speed obeyed (cmd_vel is clamped to it), m/s.
    #[arg(long, default_value_t = 0.5, value_name = "M/S")]
    pub teleop_max_speed: f64,
    /// Teleoperation: fastest turn rate obeyed, rad/s.
    #[arg(long, default_value_t = 1.0, value_name = "RAD/S")]
    pub teleop_max_turn: f64,
    /// Teleoperation dead-man timeout: stand still when the last cmd_vel is older, seconds.
    #[arg(long, default_value_t = 0.5, value_name = "S")]
    pub deadman: f64,
}

/// Runs `sim`.
pub fn run(args: &SimArgs) -> anyhow::Result<()> {
    let arena = match &args.arena {
        Some(p) => Arena::load(p).context("cannot load the arena")?,
        None => Arena::yellow(),
    };
    let keys = args.link.keys.robot(&args.robot_id)?;
    let mut endpoints = args.link.endpoints();
    if endpoints.connect.is_empty()
        && endpoints.listen.is_empty()
        && endpoints.config_file.is_none()
    {
        // With keys the default listener is TLS as well: plaintext is refused then.
        let proto = if keys.is_some() { "tls" } else { "tcp" };
        endpoints.listen.push(format!("{proto}/127.0.0.1:7447"));
    }
    let endpoints = endpoints.with_keys(keys);
    if !(args.deadman.is_finite() && args.deadman > 0.0 && args.deadman <= 60.0) {
        anyhow::bail!("--deadman must be in (0, 60] seconds, got {}", args.deadman);
    }
    let manual = sim::ManualLimits {
        max_linear: args.teleop_max_speed,
        max_angular: args.teleop_max_turn,
        deadman: std::time::Duration::from_secs_f64(args.deadman),
        ..sim::ManualLimits::default()
    };
    let config = SimConfig {
        robot_id: args.robot_id.clone(),
        manual,
        name: args
            .name
            .clone()
            .unwrap_or_else(|| format!("Simulated robot {}", args.robot_id)),
        arena,
        endpoints,
        seconds: args.seconds,
        speed: args.speed,
        time_scale: args.time_scale,
        seed: args.seed,
        scans_only: args.scans_only,
        epoch: args.epoch,
        mapper: args.mapper.config(),
        pilot: if args.wander {
            PilotKind::Wander
        } else if args.still {
            PilotKind::Still
        } else {
            PilotKind::Route
        },
        camera: (!args.no_camera).then(|| sim::CameraModel {
            rate_hz: args.camera_rate,
            ..sim::CameraModel::default()
        }),
        wait_for_station: args
            .wait_for_station
            .filter(|s| s.is_finite() && *s > 0.0)
            .map(std::time::Duration::from_secs_f64),
        ..SimConfig::default()
    };
    let handle = sim::spawn(config).context("cannot start the simulated robot")?;
    tracing::info!(
        "simulated robot {} (epoch {}) on {}; {}",
        handle.robot_id(),
        handle.epoch(),
        if handle.locators().is_empty() {
            "no listening endpoint".to_string()
        } else {
            handle.locators().join(", ")
        },
        if args.scans_only {
            "publishing scans and odometry only"
        } else {
            "mapping onboard"
        }
    );
    let interrupted = wait_until(None, || handle.is_finished());
    let status = handle.status();
    drop(handle);
    tracing::info!(
        "{} after {:.1} simulated s ({}): {} scans, map version {}, {} deltas ({} bytes), {} snapshot replies, {} cmd_vel received, {} refused{}",
        if interrupted { "stopped" } else { "finished" },
        status.sim_time,
        status.mode.label(),
        status.scans,
        status.map_version,
        status.link.deltas,
        status.link.delta_bytes,
        status.link.snapshot_replies,
        status.commands.received,
        status.commands.malformed,
        status
            .last_error
            .map(|e| format!("; last link error: {e}"))
            .unwrap_or_default()
    );
    Ok(())
}
