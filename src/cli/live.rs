//! `map` fed from the live link or from a recording.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, bail};
use serde::Serialize;

use super::flags::MapArgs;
use super::interrupt::wait_until;
use super::outputs::{Run, write_outputs, write_run};
use crate::link::station::{FallbackPolicy, LayerKind, StationConfig};
use crate::link::{HealthSummary, LinkConfig, StationLink};
use crate::mapping::coverage::Coverage;
use crate::mapping::grid::GridCensus;
use crate::mapping::mapper::Mapper;
use crate::mapping::trajectory::Trajectory;

/// What `map --connect ... --stats-json` writes.
#[derive(Debug, Serialize)]
struct LiveMapStats {
    robot: String,
    robot_name: String,
    layer: String,
    layer_kind: &'static str,
    epoch: u64,
    grid_version: u64,
    seconds: f64,
    interrupted: bool,
    robots_seen: Vec<String>,
    layers_kept: usize,
    cells_free: u64,
    cells_occupied: u64,
    cells_unknown_in_bounds: u64,
    tiles: usize,
    resolution: f64,
    path_poses: usize,
    path_length_m: f64,
    fallback_scans: Option<u64>,
    /// The fallback mapper's pose correction (`--pose-correction`), with its counts.
    pose_correction: crate::mapping::scanmatch::PoseCorrection,
    #[serde(skip_serializing_if = "Option::is_none", flatten)]
    correction: Option<super::map_cmd::CorrectionReport>,
    /// `graph`: how sure the positions are (as `map LOG --stats-json`); absent otherwise.
    #[serde(skip_serializing_if = "Option::is_none")]
    position_certainty: Option<crate::export::briefing::PositionCertainty>,
    link: HealthSummary,
}

/// `map --connect/--listen`: maps from the live link until `--seconds` or Ctrl+C, then writes the
/// robot's own grid (or, with `--fallback`, the station's fallback map of its scans).
pub fn map_live(args: &MapArgs) -> anyhow::Result<()> {
    let mapper = args.mapper.config();
    mapper.validate().context("invalid mapper settings")?;
    let link = StationLink::start(LinkConfig {
        endpoints: args.link.station_endpoints()?,
        robot: args.robot.clone(),
        station: StationConfig {
            fallback: if args.fallback {
                FallbackPolicy::Always
            } else {
                FallbackPolicy::Auto
            },
            fallback_mapper: mapper,
            pose_correction: args.pose_correction,
            scan_match: super::map_cmd::scan_match_config(args)?,
            ..StationConfig::default()
        },
    })
    .context("cannot start the station link")?;
    match args.seconds {
        Some(s) => tracing::info!("mapping from the link for {s} s (Ctrl+C ends early)"),
        None => tracing::info!("mapping from the link until Ctrl+C"),
    }
    let started = Instant::now();
    let interrupted = wait_until(args.seconds, || false);
    let seconds = started.elapsed().as_secs_f64();
    let mut state = link.lock_state();
    // `graph`: the last optimisation and redraw, here (nothing waits for this thread).
    state.finish_fallback_layers();
    let now = Instant::now();
    let mut robots: Vec<&crate::link::RobotState> = state.robots().values().collect();
    robots.sort_by_key(|r| state.first_seen(r.id()));
    let robots_seen: Vec<String> = robots.iter().map(|r| r.id().to_string()).collect();
    let Some(robot) = robots.first() else {
        bail!(
            "no robot was heard on the link in {seconds:.1} s (endpoints: connect {:?}, listen {:?})",
            args.link.connect,
            args.link.listen
        );
    };
    if robots.len() > 1 {
        tracing::warn!(
            "several robots on the link ({}); writing {} (choose with --robot)",
            robots_seen.join(", "),
            robot.id()
        );
    }
    let wanted = if args.fallback {
        LayerKind::Fallback
    } else {
        LayerKind::Onboard
    };
    let layer = match robot.current_layer(wanted) {
        Some(l) => l,
        None if !args.fallback => match robot.current_layer(LayerKind::Fallback) {
            Some(l) => {
                tracing::info!(
                    "robot {} sends no map of its own; writing the station's map of its scans",
                    robot.id()
                );
                l
            }
            None => bail!(
                "robot {} sent no map and no scans in {seconds:.1} s",
                robot.id()
            ),
        },
        None => bail!(
            "robot {} sent no scans to map in {seconds:.1} s",
            robot.id()
        ),
    };
    // With a correction the map's own poses, which the robot's reported path does not match.
    let path = match layer.corrected_path() {
        Some(p) => p.clone(),
        None => robot
            .track(layer.epoch())
            .map(|t| t.path.clone())
            .unwrap_or_default(),
    };
    super::map_cmd::write_trajectories(&path, args)?;
    let account = match layer.corrected_mapper() {
        Some(m) => super::map_cmd::PoseAccount::of_run(args, m, &path)?,
        None => super::map_cmd::PoseAccount::default(),
    };
    let grid = layer.grid();
    let census: GridCensus = grid.census();
    let stats = LiveMapStats {
        robot: robot.id().to_string(),
        robot_name: robot.name().to_string(),
        layer: layer.name().to_string(),
        layer_kind: match layer.kind() {
            LayerKind::Onboard => "onboard",
            LayerKind::Fallback => "fallback",
        },
        epoch: layer.epoch(),
        grid_version: grid.version(),
        seconds,
        interrupted,
        robots_seen,
        layers_kept: robot.layers().len(),
        cells_free: census.free,
        cells_occupied: census.occupied,
        cells_unknown_in_bounds: census.unknown_in_bounds,
        tiles: grid.tile_count(),
        resolution: grid.resolution(),
        path_poses: path.len(),
        path_length_m: path.length_m(),
        fallback_scans: layer.fallback_mapper().map(Mapper::scans),
        pose_correction: args.pose_correction,
        correction: layer
            .fallback_correction()
            .map(|c| super::map_cmd::CorrectionReport::of(c, args.pose_correction)),
        position_certainty: account.certainty,
        link: robot.health.summary(now),
    };
    if let Some(c) = layer.fallback_correction()
        && args.pose_correction != crate::mapping::scanmatch::PoseCorrection::None
    {
        tracing::info!("{}", super::map_cmd::describe_correction(c));
    }
    tracing::info!(
        "robot {}: {} ({} free, {} occupied cells, version {}), path {} poses; {} resyncs, {} decode errors",
        stats.robot,
        stats.layer,
        stats.cells_free,
        stats.cells_occupied,
        stats.grid_version,
        stats.path_poses,
        stats.link.resyncs,
        stats.link.decode_errors
    );
    let layer_name = format!("{} of {} over the link", layer.name(), robot.id());
    write_run(
        Run {
            grid,
            max_belief: layer.max_belief(),
            path: &path,
            name: robot.name(),
            layer: Some(&layer_name),
            coverage: None,
            position_sigmas_m: account.positions_m,
        },
        &stats,
        &args.outputs,
    )
}

/// What `map run.mcap --stats-json` writes.
#[derive(Debug, Serialize)]
struct RecordingMapStats {
    robot: String,
    robots_in_recording: Vec<String>,
    epochs: Vec<u64>,
    scans: u64,
    scan_decode_errors: u64,
    truncated: Option<String>,
    beams_used: u64,
    beams_discarded: u64,
    cells_free: u64,
    cells_occupied: u64,
    cells_unknown_in_bounds: u64,
    tiles: usize,
    resolution: f64,
    pose_correction: crate::mapping::scanmatch::PoseCorrection,
    #[serde(flatten)]
    correction: super::map_cmd::CorrectionReport,
    /// `graph`: how sure the positions are (as `map LOG --stats-json`); absent otherwise.
    #[serde(skip_serializing_if = "Option::is_none")]
    position_certainty: Option<crate::export::briefing::PositionCertainty>,
}

/// True for files the MCAP reader takes.
pub fn is_mcap(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

/// `map run.mcap`: re-maps a link recording from its scans with the fallback mapper, with the
/// same `--pose-correction` modes as a log file.
pub fn map_recording(args: &MapArgs, path: &Path) -> anyhow::Result<()> {
    let match_config = super::map_cmd::scan_match_config(args)?;
    let mut mapper = crate::mapping::scanmatch::CorrectedMapper::new(
        args.mapper.config(),
        args.pose_correction,
        match_config,
    )
    .context("invalid mapper settings")?;
    let rec = crate::record::read_scans(path, args.robot.as_deref())
        .with_context(|| format!("cannot read the recording {}", path.display()))?;
    if rec.scans.is_empty() {
        bail!(
            "{}: no scans recorded for robot {:?}",
            path.display(),
            rec.robot
        );
    }
    if let Some(t) = &rec.truncated {
        tracing::warn!(
            "{}: recording ends early ({t}); mapping what precedes",
            path.display()
        );
    }
    if rec.decode_errors > 0 {
        tracing::warn!(
            "{}: {} scans did not decode and were skipped; first: {}",
            path.display(),
            rec.decode_errors,
            rec.first_error.as_deref().unwrap_or("")
        );
    }
    if rec.epochs.len() > 1 {
        tracing::warn!(
            "{}: robot {} restarted {} times during the recording; its map frames differ, mapping them together",
            path.display(),
            rec.robot,
            rec.epochs.len() - 1
        );
    }
    let mut traj = Trajectory::new();
    let mut coverage = Coverage::new(args.mapper.config().reliable_distance);
    for s in &rec.scans {
        let outcome = mapper.insert_scan(s);
        traj.push(s.timestamp, outcome.pose);
        coverage.add_scan_at(s, outcome.pose);
    }
    // `graph`: the last optimisation, then the map and the trajectory of the final poses.
    mapper.finish();
    if let Some(optimised) = mapper.trajectory() {
        traj = optimised.into_iter().collect();
    }
    let correction = *mapper.stats();
    if args.pose_correction != crate::mapping::scanmatch::PoseCorrection::None {
        tracing::info!("{}", super::map_cmd::describe_correction(&correction));
    }
    super::map_cmd::write_trajectories(&traj, args)?;
    let account = super::map_cmd::PoseAccount::of_run(args, &mapper, &traj)?;
    let mapper = mapper.into_mapper();
    let grid = mapper.grid();
    let census = grid.census();
    let st = mapper.stats();
    let stats = RecordingMapStats {
        robot: rec.robot.clone(),
        robots_in_recording: rec.robots.iter().cloned().collect(),
        epochs: rec.epochs.clone(),
        scans: mapper.scans(),
        scan_decode_errors: rec.decode_errors,
        truncated: rec.truncated.clone(),
        beams_used: st.beams_used,
        beams_discarded: st.beams_discarded,
        cells_free: census.free,
        cells_occupied: census.occupied,
        cells_unknown_in_bounds: census.unknown_in_bounds,
        tiles: grid.tile_count(),
        resolution: grid.resolution(),
        pose_correction: args.pose_correction,
        correction: super::map_cmd::CorrectionReport::of(&correction, args.pose_correction),
        position_certainty: account.certainty,
    };
    tracing::info!(
        "{}: {} scans of robot {}, {} beams used, {} discarded",
        path.display(),
        stats.scans,
        stats.robot,
        stats.beams_used,
        stats.beams_discarded
    );
    let name = path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    write_outputs(
        &mapper,
        &traj,
        &stats,
        &args.outputs,
        &name,
        Some(&coverage),
        account.positions_m,
    )
}
