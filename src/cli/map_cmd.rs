//! `rescue-station map LOG`: headless mapping with the fallback mapper.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use serde::Serialize;

use super::{MapOutputs, MapperFlags};
use crate::export::ExportModel;
use crate::logs::{LogEvent, LogOptions, LogReader};
use crate::mapper::Mapper;
use crate::scanmatch::{CorrectedMapper, PoseCorrection, ScanMatchConfig};
use crate::trajectory::Trajectory;

/// Arguments of `map`.
#[derive(Debug, Args)]
pub struct MapArgs {
    /// The log to map: Carmen `.clf`/`.log` (optionally gzipped), DP-SLAM, or a link recording
    /// (`.mcap`, re-mapped from its scans). Omit it to map from the live link (`--connect`).
    #[arg(value_name = "LOG", required_unless_present_any = ["connect", "listen"])]
    pub log: Option<PathBuf>,
    /// Live link: where to connect / listen (instead of LOG).
    #[command(flatten)]
    pub link: super::live::LinkFlags,
    /// Live link or recording: the robot to map (default: the first one heard).
    #[arg(long, value_name = "ID")]
    pub robot: Option<String>,
    /// Live link: stop after this many seconds (default: at Ctrl+C).
    #[arg(long, value_name = "N")]
    pub seconds: Option<f64>,
    /// Live link: write the station's fallback map of the robot's scans instead of its own map.
    #[arg(long)]
    pub fallback: bool,
    /// Live ROS 2 robot (`--ros2`): which robot and how its topics are named.
    #[command(flatten)]
    pub ros2: super::ros2_cmd::Ros2Flags,
    /// Live ROS 2: save the robot's own /map (nav2 YAML via --map-yaml) instead of the fallback map.
    #[arg(long, requires = "ros2")]
    pub robot_map: bool,
    /// Skip malformed lines (counted and reported) instead of stopping at the first one.
    #[arg(long)]
    pub skip_malformed: bool,
    /// Mapper numbers.
    #[command(flatten)]
    pub mapper: MapperFlags,
    /// Output files.
    #[command(flatten)]
    pub outputs: MapOutputs,
    /// Pose correction: `none` (odometry as logged, the seed's mapper) or `scan-match` (each scan
    /// aligned to the map built so far before it is inserted).
    #[arg(long, value_name = "MODE", default_value_t = PoseCorrection::None)]
    pub pose_correction: PoseCorrection,
    /// Scan matcher settings as JSON (fields of `ScanMatchConfig`; missing fields keep their defaults).
    #[arg(long, value_name = "FILE.json")]
    pub scan_match_config: Option<PathBuf>,
    /// Write the trajectory the scans were inserted at: `timestamp x y theta` per scan.
    #[arg(long, value_name = "FILE")]
    pub poses_out: Option<PathBuf>,
    /// Write the same trajectory in the TUM format (`t x y z qx qy qz qw`).
    #[arg(long, value_name = "FILE")]
    pub trajectory_tum: Option<PathBuf>,
}

/// What `--stats-json` writes.
#[derive(Debug, Serialize)]
pub struct MapStats {
    /// Scans read.
    pub scans: u64,
    /// Beams that updated the grid.
    pub beams_used: u64,
    /// Beams discarded (≥ reliable distance, NaN, ≤ 0).
    pub beams_discarded: u64,
    /// Cells with belief < 0.
    pub cells_free: u64,
    /// Cells with belief > 0.
    pub cells_occupied: u64,
    /// Cells with belief 0 inside the bounding box of the known cells.
    pub cells_unknown_in_bounds: u64,
    /// Seconds spent inserting scans (parsing excluded).
    pub insert_seconds: f64,
    /// Cell updates made.
    pub cells_updated: u64,
    /// Scans rejected for a non-finite or absurd pose.
    pub scans_rejected: u64,
    /// Malformed lines skipped (with --skip-malformed).
    pub malformed_lines_skipped: u64,
    /// Tiles allocated.
    pub tiles: usize,
    /// Grid memory in bytes.
    pub grid_bytes: usize,
    /// Cell size in metres.
    pub resolution: f64,
    /// Pose correction used (`none` or `scan-match`).
    pub pose_correction: PoseCorrection,
    /// Scans aligned by the scan matcher.
    pub scans_matched: u64,
    /// Scans that fell back to the odometry prediction (too few returns or a rejected match).
    pub scans_fell_back: u64,
    /// Of those, scans with too few usable returns.
    pub scans_fell_back_few_returns: u64,
    /// Of those, scans whose match was rejected (moved too far from the prediction).
    pub scans_fell_back_diverged: u64,
    /// Matched scans re-anchored to the old map (loops closed).
    pub scans_relocalized: u64,
}

/// Runs `map`.
pub fn run(args: &MapArgs) -> anyhow::Result<()> {
    let from_log_file = args
        .log
        .as_ref()
        .is_some_and(|l| !super::live::is_mcap(l) && !args.link.is_set() && !args.ros2.ros2);
    let trajectory_flags = args.poses_out.is_some() || args.trajectory_tum.is_some();
    if !from_log_file && (args.pose_correction != PoseCorrection::None || trajectory_flags) {
        anyhow::bail!(
            "--pose-correction, --poses-out and --trajectory-tum work on Carmen / DP-SLAM log files only \
             (not yet on recordings or live links)"
        );
    }
    let log = match &args.log {
        Some(log) if args.link.is_set() => {
            anyhow::bail!(
                "give either LOG ({}) or --connect/--listen, not both",
                log.display()
            )
        }
        Some(log) if args.ros2.ros2 => {
            anyhow::bail!(
                "--ros2 maps a live robot; give --connect/--listen instead of LOG ({})",
                log.display()
            )
        }
        Some(log) => log,
        None if args.ros2.ros2 => return super::ros2_cmd::map_live(args),
        None => return super::live::map_live(args),
    };
    if super::live::is_mcap(log) {
        return super::live::map_recording(args, log);
    }
    let config = args.mapper.config();
    let match_config = match &args.scan_match_config {
        Some(path) => read_scan_match_config(path)?,
        None => ScanMatchConfig::default(),
    };
    let mut mapper = CorrectedMapper::new(config, args.pose_correction, match_config)
        .context("invalid mapper settings")?;
    let options = LogOptions {
        skip_malformed: args.skip_malformed,
        ..LogOptions::default()
    };
    let mut reader = LogReader::open(log, options)
        .with_context(|| format!("cannot open log {}", log.display()))?;
    let progress = progress_bar(reader.total_bytes().unwrap_or(0));
    let mut path = Trajectory::new();
    let mut insert_time = Duration::ZERO;
    let mut n = 0u64;
    while let Some(event) = reader.next() {
        let event = event.context("cannot read the log")?;
        if let LogEvent::Scan(scan) = event {
            let t = Instant::now();
            let outcome = mapper.insert_scan(&scan);
            insert_time += t.elapsed();
            path.push(scan.timestamp, outcome.pose);
            n += 1;
            if let Some(p) = progress.as_ref().filter(|_| n.is_multiple_of(64)) {
                p.set_position(reader.bytes_read());
            }
        }
    }
    if let Some(p) = progress {
        p.finish_and_clear();
    }
    let malformed = reader.stats().skipped_malformed;
    if malformed > 0 {
        tracing::warn!("skipped {malformed} malformed lines in {}", log.display());
    }
    let correction = *mapper.stats();
    let mapper = mapper.into_mapper();
    let grid = mapper.grid();
    let census = grid.census();
    let st = mapper.stats();
    let stats = MapStats {
        scans: mapper.scans(),
        beams_used: st.beams_used,
        beams_discarded: st.beams_discarded,
        cells_free: census.free,
        cells_occupied: census.occupied,
        cells_unknown_in_bounds: census.unknown_in_bounds,
        insert_seconds: insert_time.as_secs_f64(),
        cells_updated: st.cells_updated,
        scans_rejected: st.scans_rejected,
        malformed_lines_skipped: malformed,
        tiles: grid.tile_count(),
        grid_bytes: grid.memory_bytes(),
        resolution: grid.resolution(),
        pose_correction: args.pose_correction,
        scans_matched: correction.matched,
        scans_fell_back: correction.fell_back(),
        scans_fell_back_few_returns: correction.fell_back_few_returns,
        scans_fell_back_diverged: correction.fell_back_diverged,
        scans_relocalized: correction.relocalized,
    };
    if args.pose_correction == PoseCorrection::ScanMatch {
        tracing::info!(
            "scan matching: {} matched ({} re-anchored to the old map), {} fell back to odometry ({} too few returns, {} rejected)",
            stats.scans_matched,
            stats.scans_relocalized,
            stats.scans_fell_back,
            stats.scans_fell_back_few_returns,
            stats.scans_fell_back_diverged
        );
    }
    write_trajectories(&path, args)?;
    tracing::info!(
        "{} scans, {} beams used, {} discarded, {:.3} s inserting ({:.2e} cells/s)",
        stats.scans,
        stats.beams_used,
        stats.beams_discarded,
        stats.insert_seconds,
        stats.cells_updated as f64 / stats.insert_seconds.max(1e-9)
    );
    let name = log.file_name().map_or_else(
        || log.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    write_outputs(&mapper, &path, &stats, &args.outputs, &name)
}

/// Reads a `--scan-match-config` file.
fn read_scan_match_config(path: &std::path::Path) -> anyhow::Result<ScanMatchConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read scan matcher settings {}", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("invalid scan matcher settings in {}", path.display()))
}

/// Writes `--poses-out` and `--trajectory-tum`.
fn write_trajectories(path: &Trajectory, args: &MapArgs) -> anyhow::Result<()> {
    let outputs = [
        (
            &args.poses_out,
            crate::eval::format_poses as fn(&[_]) -> String,
        ),
        (&args.trajectory_tum, crate::eval::format_tum),
    ];
    for (file, format) in outputs {
        if let Some(file) = file {
            crate::fsutil::write_atomic(file, format(path.poses()).as_bytes())
                .with_context(|| format!("cannot write {}", file.display()))?;
        }
    }
    Ok(())
}

/// Writes the requested outputs of a mapping run.
pub fn write_outputs(
    mapper: &Mapper,
    path: &Trajectory,
    stats: &impl Serialize,
    outputs: &MapOutputs,
    name: &str,
) -> anyhow::Result<()> {
    write_grid_outputs(
        mapper.grid(),
        mapper.config().max_belief,
        path,
        stats,
        outputs,
        name,
        None,
    )
}

/// Writes the requested outputs for a grid (a mapper's, or a robot's own map from the link);
/// `layer` names the map in the exports when it is not the fallback mapper's.
pub fn write_grid_outputs(
    grid: &crate::grid::BeliefGrid,
    max_belief: i16,
    path: &Trajectory,
    stats: &impl Serialize,
    outputs: &MapOutputs,
    name: &str,
    layer: Option<&str>,
) -> anyhow::Result<()> {
    let targets = outputs.targets();
    if !targets.is_empty() {
        // The same exports as `export SESSION`, from a model of this run (one robot, no markers).
        let mut model =
            ExportModel::from_map_run(grid.clone(), max_belief, path, name, chrono::Utc::now());
        model.north_in_map = outputs.export.north_deg.map(f64::to_radians);
        if let Some(layer) = layer {
            model.layer_names = vec![layer.to_string()];
        }
        super::export_cmd::run_exports(&model, &targets)?;
    }
    if let Some(js) = &outputs.stats_json {
        let text = serde_json::to_string_pretty(stats)?;
        crate::fsutil::write_atomic(js, text.as_bytes())
            .with_context(|| format!("cannot write {}", js.display()))?;
    }
    Ok(())
}

fn progress_bar(total: u64) -> Option<indicatif::ProgressBar> {
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let p = indicatif::ProgressBar::new(total);
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{bar:40} {bytes}/{total_bytes} {eta}")
    {
        p.set_style(style);
    }
    Some(p)
}
