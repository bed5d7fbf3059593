//! `rescue-station` without a subcommand: the station window.
//!
//! - no flags: the built-in simulated robot, in-process, through the real Zenoh link on loopback;
//! - `--connect` / `--listen` / `--zenoh-config`: real robots over Zenoh;
//! - `--open FILE`: a saved session, a Carmen / DP-SLAM log or an MCAP recording (no simulated
//!   robot unless a link flag is given too).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::app::{AppConfig, LiveChoice, run};
use crate::link::zenoh_cfg::Endpoints;
use crate::mapper::MapperConfig;

/// Flags of the station window (used when no subcommand is given).
#[derive(Debug, Args, Default)]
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
    /// Open a saved session (.json), a Carmen / DP-SLAM log or an MCAP link recording (logs and
    /// recordings are replayed through the fallback mapper).
    #[arg(long, value_name = "FILE")]
    pub open: Option<PathBuf>,
    /// Run the station's fallback mapper on every robot's scans, beside the robot's own map (the
    /// robots panel then lets the operator choose which one is shown). Default: only for robots
    /// that send no map.
    #[arg(long)]
    pub fallback: bool,
}

impl StationArgs {
    /// Which live link these flags ask for.
    pub fn live(&self) -> LiveChoice {
        if !self.connect.is_empty() || !self.listen.is_empty() || self.zenoh_config.is_some() {
            LiveChoice::Link(Endpoints {
                connect: self.connect.clone(),
                listen: self.listen.clone(),
                config_file: self.zenoh_config.clone(),
            })
        } else if self.open.is_some() {
            LiveChoice::None
        } else {
            LiveChoice::Simulated
        }
    }
}

/// Opens the window and runs until it is closed.
pub fn run_station(args: &StationArgs) -> anyhow::Result<()> {
    let data_dir = crate::autosave::data_dir();
    if data_dir.is_none() {
        tracing::warn!(
            "no data directory (set {}): autosave and crash restore are off",
            crate::autosave::DATA_DIR_ENV
        );
    }
    let station = crate::link::StationConfig {
        fallback: if args.fallback {
            crate::link::FallbackPolicy::Always
        } else {
            crate::link::FallbackPolicy::Auto
        },
        ..crate::link::StationConfig::default()
    };
    let config = AppConfig {
        live: args.live(),
        station,
        data_dir,
        open: args.open.clone(),
        mapper: MapperConfig::default(),
        teleop: crate::teleop::TeleopConfig::default(),
    };
    run(config)
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("the station window failed")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_flags_means_the_simulated_robot() {
        assert!(matches!(
            StationArgs::default().live(),
            LiveChoice::Simulated
        ));
        let open = StationArgs {
            open: Some("s.json".into()),
            ..StationArgs::default()
        };
        assert!(matches!(open.live(), LiveChoice::None));
        let connect = StationArgs {
            connect: vec!["tcp/10.0.0.2:7447".into()],
            open: Some("s.json".into()),
            ..StationArgs::default()
        };
        let LiveChoice::Link(e) = connect.live() else {
            panic!("expected a link")
        };
        assert_eq!(e.connect, ["tcp/10.0.0.2:7447"]);
    }
}
