//! Command line: the station (no subcommand) and the headless tools.
//!
//! Errors are reported here, once, with their context chain (`anyhow` at the edge).

/// `println!` for a command's report on standard output, returning the write's error instead of
/// panicking on it: a reader that has gone (`eval-relations … | head -1`) ends the command
/// quietly ([`main`] lets a broken pipe pass).
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout().lock(), $($arg)*)
    }};
}

mod drift_cmd;
mod eval_cmd;
mod export_cmd;
mod flags;
mod interrupt;
mod jitter_cmd;
mod keys_cmd;
mod live;
mod map_cmd;
mod outputs;
mod record_cmd;
mod ros2_cmd;
mod sim_cmd;
mod station_cmd;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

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
    Map(Box<flags::MapArgs>),
    /// Run the built-in simulated robot on the Zenoh link.
    Sim(sim_cmd::SimArgs),
    /// Record every link message into an MCAP file, or with `--ros2` a ROS 2 robot's topics
    /// (ros2msg schemas, CDR) for ROS 2 tools and Foxglove.
    Record(Box<flags::RecordArgs>),
    /// Export a saved session for the rescue team: PDF briefing, annotated PNG, RoboCup GeoTIFF,
    /// nav2 map, victims CSV.
    Export(export_cmd::ExportArgs),
    /// Mission keys: a certificate authority per mission and a certificate per robot and station,
    /// for `--keys DIR` (mutual TLS and access control on the link).
    Keys(keys_cmd::KeysArgs),
    /// Score a trajectory against benchmark relations (Kümmerle et al. 2009): mean ± std of the
    /// translational and rotational errors.
    EvalRelations(eval_cmd::EvalArgs),
    /// Add seeded odometry drift to a corrected log, and write the reference relations that score
    /// a pose-corrected run on it (docs/scan-matching.md).
    Drift(Box<drift_cmd::DriftArgs>),
    /// How far a trajectory's poses disagree with its own scans, pose by pose (scan-to-scan ICP):
    /// the floor a reference's own jitter puts under every estimate scored against it.
    PoseJitter(jitter_cmd::JitterArgs),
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
        Some(Command::Keys(args)) => keys_cmd::run(&args),
        Some(Command::EvalRelations(args)) => eval_cmd::run(&args),
        Some(Command::Drift(args)) => drift_cmd::run(&args),
        Some(Command::PoseJitter(args)) => jitter_cmd::run(&args),
        None => station_cmd::run_station(&cli.station),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // The reader of standard output went away (`| head`): what it wanted it has.
        Err(e) if is_broken_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Whether an error comes from writing to a pipe whose reader has gone.
fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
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
