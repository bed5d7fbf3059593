//! `rescue-station` without a subcommand: the station window.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::app::{AppConfig, run};
use crate::mapper::MapperConfig;

/// Flags of the station window (used when no subcommand is given).
#[derive(Debug, Args, Default)]
pub struct StationArgs {
    /// Open a saved session (.json), a Carmen / DP-SLAM log (replayed through the fallback mapper)
    /// or an MCAP recording.
    #[arg(long, value_name = "FILE")]
    pub open: Option<PathBuf>,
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
    let config = AppConfig {
        data_dir,
        open: args.open.clone(),
        mapper: MapperConfig::default(),
    };
    run(config)
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("the station window failed")
}
