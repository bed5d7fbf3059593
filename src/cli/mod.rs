//! Command line: the station (no subcommand) and the headless tools.
//!
//! Errors are reported here, once, with their context chain (`anyhow` at the edge).

mod eval_cmd;
mod map_cmd;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

use crate::mapper::MapperConfig;

/// Rescue Station: operator control station for teleoperated rescue robots.
#[derive(Debug, Parser)]
#[command(name = "rescue-station", version, about, long_about = None)]
pub struct Cli {
    /// Headless tool to run; without one, the station window opens.
    #[command(subcommand)]
    pub command: Option<Command>,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Map a recorded log (Carmen .clf/.log[.gz], DP-SLAM) headlessly with the fallback mapper.
    Map(map_cmd::MapArgs),
    /// Score a trajectory against benchmark relations (Kümmerle et al. 2009): mean ± std of the
    /// translational and rotational errors.
    EvalRelations(eval_cmd::EvalArgs),
}

/// The mapper's numbers as flags (defaults are the seed's).
#[derive(Debug, Clone, Args)]
pub struct MapperFlags {
    /// Cell size in metres.
    #[arg(long, default_value_t = 0.25, allow_negative_numbers = true)]
    pub resolution: f64,
    /// Readings at or beyond this range (m) are discarded.
    #[arg(long, default_value_t = 3.0, allow_negative_numbers = true)]
    pub reliable: f64,
    /// Largest belief (fully occupied).
    #[arg(long, default_value_t = 250, allow_negative_numbers = true)]
    pub max_belief: i16,
    /// Smallest belief (fully free).
    #[arg(long, default_value_t = -250, allow_negative_numbers = true)]
    pub min_belief: i16,
    /// Added to the cell where a beam ends.
    #[arg(long, default_value_t = 10, allow_negative_numbers = true)]
    pub increment: i16,
    /// Subtracted from every cell a beam crosses.
    #[arg(long, default_value_t = 10, allow_negative_numbers = true)]
    pub decrement: i16,
}

impl MapperFlags {
    /// The config these flags describe.
    pub fn config(&self) -> MapperConfig {
        MapperConfig {
            max_belief: self.max_belief,
            min_belief: self.min_belief,
            increment: self.increment,
            decrement: self.decrement,
            reliable_distance: self.reliable,
            resolution: self.resolution,
        }
    }
}

/// Output files shared by the commands that produce a map.
#[derive(Debug, Clone, Args, Default)]
pub struct MapOutputs {
    /// Write the map as PNG (seed colours, 1 m grid, path in blue).
    #[arg(long, value_name = "OUT.png")]
    pub png: Option<PathBuf>,
    /// Pixels per cell in the PNG (default: about 20 pixels per metre).
    #[arg(long, value_name = "N")]
    pub pixels_per_cell: Option<u32>,
    /// Write a nav2 map_server map: OUT.yaml + OUT.pgm.
    #[arg(long, value_name = "OUT.yaml")]
    pub map_yaml: Option<PathBuf>,
    /// Write run statistics as JSON.
    #[arg(long, value_name = "OUT.json")]
    pub stats_json: Option<PathBuf>,
}

/// Entry point of the binary.
pub fn main() -> ExitCode {
    init_tracing();
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Command::Map(args)) => map_cmd::run(&args),
        Some(Command::EvalRelations(args)) => eval_cmd::run(&args),
        None => Err(anyhow::anyhow!(
            "the station window is not built yet; try `rescue-station map LOG --png out.png`"
        )),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn init_tracing() {
    use tracing_subscriber::EnvFilter;
    let filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .try_init();
}
