//! `rescue-station map LOG`: headless mapping with the fallback mapper.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::Serialize;

use super::flags::MapArgs;
use super::outputs::write_outputs;
use crate::logs::{LogEvent, LogOptions, LogReader};
use crate::mapping::coverage::Coverage;
use crate::mapping::scanmatch::{
    CorrectedMapper, CorrectionStats, PoseCorrection, ScanMatchConfig,
};
use crate::mapping::trajectory::Trajectory;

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
    /// Pose correction used (`none`, `scan-match` or `graph`).
    pub pose_correction: PoseCorrection,
    /// Known cells (free + occupied).
    pub known_cells: u64,
    /// Grid memory per known cell, bytes.
    pub grid_bytes_per_known_cell: f64,
    /// Bytes of this map as a layer of a session file (pretty JSON, run-length-encoded base64 tiles).
    pub session_map_bytes: usize,
    /// Session bytes per known cell.
    pub session_bytes_per_known_cell: f64,
    /// What the pose correction did.
    #[serde(flatten)]
    pub correction: CorrectionReport,
    /// `graph`: how sure the positions are as the pose graph believes it (3σ from the start:
    /// `typical_m`, `worst_m`, `unsure_share` beyond 1 m); absent in the other modes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub position_certainty: Option<crate::export::briefing::PositionCertainty>,
}

/// The pose-correction counts of `--stats-json` (docs/scan-matching.md says what each means).
#[derive(Debug, Default, Serialize)]
pub struct CorrectionReport {
    /// Scans aligned by the scan matcher (and accepted).
    pub scans_matched: u64,
    /// Matches the matcher refused and replaced by the odometry prediction (`graph`: they
    /// disagreed with the odometry beyond its expected error, or scored poorly; `scan-match`:
    /// they moved farther from the prediction than allowed).
    pub scans_refused: u64,
    /// Of the refused, those that disagreed with the odometry (`graph`).
    pub scans_refused_disagreement: u64,
    /// Of the refused, those that scored poorly (`graph`).
    pub scans_refused_score: u64,
    /// Scans that fell back to the odometry prediction, for any reason (refused, too few returns).
    pub scans_fell_back: u64,
    /// Of those, scans with too few usable returns.
    pub scans_fell_back_few_returns: u64,
    /// Of those, scans whose match failed or moved too far from the prediction.
    pub scans_fell_back_diverged: u64,
    /// `scan-match`: matched scans re-anchored to the old map.
    pub scans_relocalized: u64,
    /// `graph`: loop-closure searches run.
    pub closure_searches: u64,
    /// `graph`: loop closures accepted into the pose graph.
    pub closures_accepted: u64,
    /// `graph`: loop-closure matches rejected (unconfirmed, inconsistent, or outvoted by the
    /// optimisation).
    pub closures_rejected: u64,
    /// `graph`: pose-graph optimisations.
    pub optimizations: u64,
    /// `graph`: nodes of the pose graph.
    pub graph_nodes: u64,
    /// `graph`: edges of the end-of-run alignment (each node's scan aligned onto its older
    /// neighbours' scans by ICP; 0 until the run ends).
    pub alignment_edges: u64,
    /// `graph`: times the belief grid was redrawn from optimised poses.
    pub grid_rebuilds: u64,
    /// `graph`: matched scans fused with the odometry, weighted by its error as learnt from the
    /// run.
    pub scans_fused_with_odometry: u64,
    /// `graph`: fused steps whose odometry was taken for a glitch (see `CorrectionStats`).
    pub odometry_glitches: u64,
    /// `graph`: 1 when the start of the run was mapped again, fused with the odometry, once its
    /// error was known (the odometry proved better than the matcher).
    pub warm_up_replays: u64,
    /// `graph`: the matcher's error as the fusion last learnt it, relative to the configured
    /// `matched_sigma_m` and `matched_sigma_rad`: `[translation, heading]`, or null before it
    /// was learnt (below 1: the scans pin the pose better than configured).
    pub fusion_matcher_scale: Option<[f64; 2]>,
}

impl CorrectionReport {
    /// The report of a run's counts in `mode`.
    pub fn of(c: &CorrectionStats, mode: PoseCorrection) -> Self {
        // The incremental matcher's only refusal is a match that moved too far.
        let refused = match mode {
            PoseCorrection::ScanMatch => c.fell_back_diverged,
            _ => c.refused(),
        };
        Self {
            scans_matched: c.matched,
            scans_refused: refused,
            scans_refused_disagreement: c.refused_disagreement,
            scans_refused_score: c.refused_score,
            scans_fell_back: c.fell_back(),
            scans_fell_back_few_returns: c.fell_back_few_returns,
            scans_fell_back_diverged: c.fell_back_diverged,
            scans_relocalized: c.relocalized,
            closure_searches: c.closure_searches,
            closures_accepted: c.closures_accepted,
            closures_rejected: c.closures_rejected,
            optimizations: c.optimizations,
            graph_nodes: c.graph_nodes,
            alignment_edges: c.alignment_edges,
            grid_rebuilds: c.grid_rebuilds,
            scans_fused_with_odometry: c.fused_with_odometry,
            odometry_glitches: c.odometry_glitches,
            warm_up_replays: c.warm_up_replays,
            fusion_matcher_scale: c.fusion_matcher_scale,
        }
    }
}

/// One line for the log: what the pose correction did.
pub fn describe_correction(c: &CorrectionStats) -> String {
    let mut s = format!(
        "pose correction: {} matched, {} refused ({} disagreed with the odometry, {} scored poorly), \
         {} fell back ({} too few returns, {} diverged)",
        c.matched,
        c.refused(),
        c.refused_disagreement,
        c.refused_score,
        c.fell_back(),
        c.fell_back_few_returns,
        c.fell_back_diverged
    );
    if c.relocalized > 0 {
        s += &format!(", {} re-anchored to the old map", c.relocalized);
    }
    if c.graph_nodes > 0 {
        s += &format!(
            "; pose graph: {} nodes, {} closure searches, {} closures accepted, {} rejected, {} optimisations",
            c.graph_nodes,
            c.closure_searches,
            c.closures_accepted,
            c.closures_rejected,
            c.optimizations
        );
        if c.alignment_edges > 0 {
            s += &format!(", {} alignment edges", c.alignment_edges);
        }
    }
    if let Some([t, h]) = c.fusion_matcher_scale {
        s += &format!(
            "; matcher error learnt: {t:.2} × matched_sigma_m, {h:.2} × matched_sigma_rad"
        );
    }
    s
}

/// Runs `map`.
pub fn run(args: &MapArgs) -> anyhow::Result<()> {
    // Log files and recordings are mapped offline, with every pose correction mode.
    let from_file = args.log.is_some() && !args.link.is_set() && !args.ros2.ros2;
    if !from_file
        && args.pose_correction != PoseCorrection::None
        && !args.fallback
        && !args.ros2.ros2
    {
        // A live link's corrections are the station's fallback mapper's: they place the station's
        // own map of the robot's scans, so they need that map (a ROS 2 robot is always mapped so).
        anyhow::bail!(
            "--pose-correction {} corrects the station's map of the robot's scans: add --fallback",
            args.pose_correction
        );
    }
    if args.pose_sigmas_out.is_some() && args.pose_correction != PoseCorrection::Graph {
        // Said before the run, not after it: only the pose graph keeps an account of its error
        // (live, the station's fallback mapper's graph: the check above asks for that map).
        anyhow::bail!(
            "--pose-sigmas-out needs --pose-correction graph (`{}` keeps no account of its error)",
            args.pose_correction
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
        Some(log) => {
            args.link
                .refuse_keys("a log or recording file is read from disk, not over a link")?;
            log
        }
        None if args.ros2.ros2 => {
            args.link.refuse_keys(
                "a ROS 2 robot's session is secured by its own Zenoh config (--zenoh-config FILE)",
            )?;
            return super::ros2_cmd::map_live(args);
        }
        None => return super::live::map_live(args),
    };
    if super::live::is_mcap(log) {
        return super::live::map_recording(args, log);
    }
    let config = args.mapper.config();
    let match_config = scan_match_config(args)?;
    let mut mapper = CorrectedMapper::new(config, args.pose_correction, match_config)
        .context("invalid mapper settings")?;
    let options = LogOptions {
        skip_malformed: args.skip_malformed,
        ..LogOptions::default()
    };
    // The reader's error already names the file ("cannot open X: cause").
    let mut reader = LogReader::open(log, options)?;
    let progress = progress_bar(reader.total_bytes().unwrap_or(0));
    let mut path = Trajectory::new();
    let mut coverage = Coverage::new(config.reliable_distance);
    let mut insert_time = Duration::ZERO;
    let mut n = 0u64;
    while let Some(event) = reader.next() {
        let event = event.context("cannot read the log")?;
        if let LogEvent::Scan(scan) = event {
            let t = Instant::now();
            let outcome = mapper.insert_scan(&scan);
            insert_time += t.elapsed();
            path.push(scan.timestamp, outcome.pose);
            coverage.add_scan_at(&scan, outcome.pose);
            n += 1;
            if let Some(p) = progress.as_ref().filter(|_| n.is_multiple_of(64)) {
                p.set_position(reader.bytes_read());
            }
        }
    }
    if let Some(p) = progress {
        p.finish_and_clear();
    }
    // An empty map written without a word would look like a real (blank) result.
    if n == 0 {
        anyhow::bail!(
            "{}: no laser scans in this file (a Carmen or DP-SLAM log was expected)",
            log.display()
        );
    }
    // `graph`: the last optimisation, then the map and the trajectory of the final poses.
    let t = Instant::now();
    mapper.finish();
    insert_time += t.elapsed();
    if let Some(optimised) = mapper.trajectory() {
        path = optimised.into_iter().collect();
    }
    let account = PoseAccount::of_run(args, &mapper, &path)?;
    let malformed = reader.stats().skipped_malformed;
    if malformed > 0 {
        tracing::warn!("skipped {malformed} malformed lines in {}", log.display());
    }
    let correction = *mapper.stats();
    let mapper = mapper.into_mapper();
    let grid = mapper.grid();
    let census = grid.census();
    // Encoding the map costs a fraction of a second at building scale: only for --stats-json.
    let session_map_bytes = if args.outputs.stats_json.is_some() {
        serde_json::to_string_pretty(&crate::session::EncodedGrid::encode(grid))
            .map_or(0, |t| t.len())
    } else {
        0
    };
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
        correction: CorrectionReport::of(&correction, args.pose_correction),
        known_cells: census.free + census.occupied,
        grid_bytes_per_known_cell: per_cell(grid.memory_bytes(), census.free + census.occupied),
        session_map_bytes,
        session_bytes_per_known_cell: per_cell(session_map_bytes, census.free + census.occupied),
        position_certainty: account.certainty,
    };
    if args.pose_correction != PoseCorrection::None {
        tracing::info!("{}", describe_correction(&correction));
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
    write_outputs(
        &mapper,
        &path,
        &stats,
        &args.outputs,
        &name,
        Some(&coverage),
        account.positions_m,
    )
}

fn per_cell(bytes: usize, cells: u64) -> f64 {
    if cells == 0 {
        0.0
    } else {
        bytes as f64 / cells as f64
    }
}

/// The matcher settings of `--scan-match-config`, or the defaults.
pub fn scan_match_config(args: &MapArgs) -> anyhow::Result<ScanMatchConfig> {
    let config = match &args.scan_match_config {
        Some(path) => read_scan_match_config(path)?,
        None => ScanMatchConfig::default(),
    };
    config.validate().context("invalid scan matcher settings")?;
    Ok(config)
}

/// Reads a `--scan-match-config` file.
pub fn read_scan_match_config(path: &std::path::Path) -> anyhow::Result<ScanMatchConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read scan matcher settings {}", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("invalid scan matcher settings in {}", path.display()))
}

/// Writes `--poses-out` and `--trajectory-tum`.
pub fn write_trajectories(path: &Trajectory, args: &MapArgs) -> anyhow::Result<()> {
    let outputs = [
        (
            &args.poses_out,
            crate::mapping::eval::format_poses as fn(&[_]) -> String,
        ),
        (&args.trajectory_tum, crate::mapping::eval::format_tum),
    ];
    for (file, format) in outputs {
        if let Some(file) = file {
            crate::session::fsutil::write_atomic(file, format(path.poses()).as_bytes())
                .with_context(|| format!("cannot write {}", file.display()))?;
        }
    }
    Ok(())
}

/// What a finished `graph` run says of how sure its poses are, for every output that uses it.
#[derive(Debug, Default)]
pub struct PoseAccount {
    /// The σ (m) of each path pose's position, for the exports and the session.
    pub positions_m: Option<Vec<f64>>,
    /// Its summary, for `--stats-json`.
    pub certainty: Option<crate::export::briefing::PositionCertainty>,
}

impl PoseAccount {
    /// The pose graph's σ of each scan of a finished run (`mapper`, mapped along `path`), when
    /// something will use them (`--pose-sigmas-out`, `--stats-json`, an export, a session): they
    /// cost about one factorisation of the graph. Writes `--pose-sigmas-out` if asked. Empty
    /// outside `graph`.
    pub fn of_run(
        args: &MapArgs,
        mapper: &crate::mapping::scanmatch::CorrectedMapper,
        path: &Trajectory,
    ) -> anyhow::Result<Self> {
        let sigmas = pose_sigmas(args, mapper);
        write_pose_sigmas(args, path, sigmas.as_deref())?;
        let positions_m: Option<Vec<f64>> =
            sigmas.map(|v| v.iter().map(|s| s.position_m).collect());
        let certainty = positions_m
            .as_deref()
            .and_then(crate::export::briefing::PositionCertainty::of);
        Ok(Self {
            positions_m,
            certainty,
        })
    }
}

/// The pose graph's σ of each scan of a finished `graph` run, when something will use them.
fn pose_sigmas(
    args: &MapArgs,
    mapper: &crate::mapping::scanmatch::CorrectedMapper,
) -> Option<Vec<crate::mapping::scanmatch::slam::PoseSigma>> {
    let used = args.pose_sigmas_out.is_some()
        || args.outputs.stats_json.is_some()
        || super::outputs::exports_wanted(&args.outputs);
    let started = Instant::now();
    let sigmas = (used && args.pose_correction == PoseCorrection::Graph)
        .then(|| mapper.pose_sigmas())
        .flatten()?;
    let took = started.elapsed().as_secs_f64();
    let positions: Vec<f64> = sigmas.iter().map(|s| s.position_m).collect();
    if let Some(c) = crate::export::briefing::PositionCertainty::of(&positions) {
        tracing::info!(
            "positions as the pose graph believes them (3σ from the start): ±{:.2} m typical, \
             ±{:.2} m at worst; {:.0} % of the path beyond ±{} m ({:.0} ms)",
            c.typical_m,
            c.worst_m,
            100.0 * c.unsure_share,
            crate::export::briefing::UNSURE_POSITION_M,
            1000.0 * took
        );
    }
    Some(sigmas)
}

/// Writes `--pose-sigmas-out` (if asked): one line per pose of `path`, with its σ from the pose
/// graph (`sigmas`, from [`pose_sigmas`]).
fn write_pose_sigmas(
    args: &MapArgs,
    path: &Trajectory,
    sigmas: Option<&[crate::mapping::scanmatch::slam::PoseSigma]>,
) -> anyhow::Result<()> {
    let Some(file) = &args.pose_sigmas_out else {
        return Ok(());
    };
    let Some(sigmas) = sigmas else {
        anyhow::bail!(
            "cannot write {}: the pose graph of this run has a pose no edge ties down",
            file.display()
        );
    };
    let mut text = String::from(
        "# timestamp sigma_position_m sigma_heading_deg (one standard deviation, relative to the start)\n",
    );
    for (p, s) in path.poses().iter().zip(sigmas) {
        text.push_str(&format!(
            "{:.6} {:.4} {:.3}\n",
            p.timestamp,
            s.position_m,
            s.heading_rad.to_degrees()
        ));
    }
    crate::session::fsutil::write_atomic(file, text.as_bytes())
        .with_context(|| format!("cannot write {}", file.display()))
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
