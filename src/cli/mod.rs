//! Command line: the station (no subcommand) and the headless tools.
//!
//! Errors are reported here, once, with their context chain (`anyhow` at the edge).

mod eval_cmd;
mod export_cmd;
mod live;
mod map_cmd;
mod record_cmd;
mod ros2_cmd;
mod sim_cmd;
mod station_cmd;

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
    /// Station window flags (without a subcommand).
    #[command(flatten)]
    pub station: station_cmd::StationArgs,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Map a recorded log (Carmen .clf/.log[.gz], DP-SLAM, link recording .mcap) headlessly with
    /// the fallback mapper, or the live link (`--connect`; a ROS 2 robot with `--ros2`).
    Map(Box<map_cmd::MapArgs>),
    /// Run the built-in simulated robot on the Zenoh link.
    Sim(sim_cmd::SimArgs),
    /// Record every link message into an MCAP file, or with `--ros2` a ROS 2 robot's topics
    /// (ros2msg schemas, CDR) for ROS 2 tools and Foxglove.
    Record(Box<record_cmd::RecordArgs>),
    /// Export a saved session for the rescue team: PDF briefing, annotated PNG, RoboCup GeoTIFF,
    /// nav2 map, victims CSV.
    Export(export_cmd::ExportArgs),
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
    /// Write the annotated map page as PNG (seed colours, 1 m grid, path, entry, legend, scale bar).
    #[arg(long, value_name = "OUT.png")]
    pub png: Option<PathBuf>,
    /// Pixels per cell in the PNG and GeoTIFF (defaults: about 20 and 60 pixels per metre).
    #[arg(long, value_name = "N")]
    pub pixels_per_cell: Option<u32>,
    /// Write a nav2 map_server map: OUT.yaml + OUT.pgm.
    #[arg(long, value_name = "OUT.yaml")]
    pub map_yaml: Option<PathBuf>,
    /// Write run statistics as JSON.
    #[arg(long, value_name = "OUT.json")]
    pub stats_json: Option<PathBuf>,
    /// The rescue-team exports (PDF, GeoTIFF, victims CSV, paper, north).
    #[command(flatten)]
    pub export: ExportFlags,
}

/// Export outputs shared by `map` and `export` (besides `--png`, `--pixels-per-cell`, `--map-yaml`).
#[derive(Debug, Clone, Args, Default)]
pub struct ExportFlags {
    /// Write the PDF briefing: map page at a stated scale, then victim and feature tables.
    #[arg(long, value_name = "OUT.pdf")]
    pub pdf: Option<PathBuf>,
    /// Write the RoboCup Rescue GeoTIFF (+ .tfw world file and _victims.csv beside it); OUT may be
    /// an existing directory, then the file is named <competition>_<team>_<mission>.tif.
    #[arg(long, value_name = "OUT.tif")]
    pub geotiff: Option<PathBuf>,
    /// Write the victims CSV in the RoboCup Rescue league layout.
    #[arg(long, value_name = "OUT.csv")]
    pub victims_csv: Option<PathBuf>,
    /// Paper size of the PDF: a4 or letter.
    #[arg(long, value_name = "a4|letter", default_value = "a4")]
    pub paper: crate::export::Paper,
    /// Direction of north in the map frame, degrees counter-clockwise from the map's +x axis, when
    /// a compass reference is known (the exports then draw a north arrow).
    #[arg(long, value_name = "DEG", allow_negative_numbers = true)]
    pub north_deg: Option<f64>,
}

impl MapOutputs {
    /// The export targets these flags request.
    pub fn targets(&self) -> crate::export::ExportTargets {
        crate::export::ExportTargets {
            pdf: self.export.pdf.clone(),
            png: self.png.clone(),
            geotiff: self.export.geotiff.clone(),
            map_yaml: self.map_yaml.clone(),
            victims_csv: self.export.victims_csv.clone(),
            paper: self.export.paper,
            pixels_per_cell: self.pixels_per_cell,
        }
    }
}

/// Entry point of the binary.
pub fn main() -> ExitCode {
    init_tracing();
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Command::Map(args)) => map_cmd::run(&args),
        Some(Command::Sim(args)) => sim_cmd::run(&args),
        Some(Command::Record(args)) => record_cmd::run(&args),
        Some(Command::Export(args)) => export_cmd::run(&args),
        Some(Command::EvalRelations(args)) => eval_cmd::run(&args),
        None => station_cmd::run_station(&cli.station),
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
