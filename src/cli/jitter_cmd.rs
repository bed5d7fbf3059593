//! `rescue-station pose-jitter LOG [--poses POSES]`: how far a trajectory's poses disagree with
//! its own scans, pose by pose (`mapping::jitter`), for a reference's poses (the log's own) or an
//! estimate's (`map --poses-out`).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use serde::Serialize;

use crate::logs::poses::read_poses;
use crate::logs::{LogOptions, read_log};
use crate::mapping::eval::{DEFAULT_TOLERANCE_S, nearest};
use crate::mapping::jitter::{PosedScan, pose_jitter};

/// Arguments of `pose-jitter`.
#[derive(Debug, Args)]
pub struct JitterArgs {
    /// The log whose scans are aligned (Carmen / DP-SLAM, optionally .gz).
    #[arg(value_name = "LOG")]
    pub log: PathBuf,
    /// The trajectory to judge (`timestamp x y theta` per line, as `map --poses-out` writes it, or
    /// TUM); without it, the log's own sensor poses.
    #[arg(long, value_name = "POSES")]
    pub poses: Option<PathBuf>,
    /// Largest difference in seconds between a scan's timestamp and the pose paired with it.
    #[arg(long, value_name = "SECONDS", default_value_t = DEFAULT_TOLERANCE_S)]
    pub tolerance: f64,
    /// Measure at gaps 1 to this many scans apart.
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub gaps: usize,
    /// Beams at or beyond this range (metres) are left out: far end points are sparse and noisy.
    #[arg(long, value_name = "METRES", default_value_t = 20.0)]
    pub max_range: f64,
    /// Also write the measurement as JSON (one entry per gap; angles in degrees).
    #[arg(long, value_name = "OUT.json")]
    pub json: Option<PathBuf>,
}

/// One gap's measurement as `--json` writes it.
#[derive(Debug, Serialize)]
struct GapReport {
    gap: usize,
    pairs: usize,
    refused: usize,
    heading_correction_rms_deg: f64,
    position_correction_rms_m: f64,
    heading_jitter_deg: f64,
    position_jitter_m_per_axis: f64,
}

/// What `--json` writes.
#[derive(Debug, Serialize)]
struct Report {
    scans: usize,
    scans_with_pose: usize,
    max_range_m: f64,
    /// Gaps with too few pairs aligned are left out.
    gaps: Vec<GapReport>,
}

/// Shortest beam used, metres (below it a scanner sees itself or dust).
const MIN_RANGE_M: f64 = 0.1;

/// Runs `pose-jitter`: prints the measurement on stdout.
pub fn run(args: &JitterArgs) -> anyhow::Result<()> {
    if !(args.tolerance.is_finite() && args.tolerance >= 0.0) {
        anyhow::bail!(
            "--tolerance must be a finite number of seconds ≥ 0, got {}",
            args.tolerance
        );
    }
    if !(args.max_range.is_finite() && args.max_range > MIN_RANGE_M) {
        anyhow::bail!(
            "--max-range must be a finite number of metres > {MIN_RANGE_M}, got {}",
            args.max_range
        );
    }
    if !(1..=50).contains(&args.gaps) {
        anyhow::bail!("--gaps must be 1 to 50, got {}", args.gaps);
    }
    // The log's errors name the file and line already.
    let log = read_log(&args.log, LogOptions::default())?;
    let poses = match &args.poses {
        Some(path) => {
            let mut p = read_poses(path)?;
            p.sort_by(|a, b| a.timestamp.total_cmp(&b.timestamp));
            Some(p)
        }
        None => None,
    };
    let mut total = 0usize;
    let mut posed: Vec<PosedScan> = Vec::new();
    for scan in log.scans() {
        total += 1;
        let pose = match &poses {
            Some(p) => nearest(p, scan.timestamp, args.tolerance),
            None => Some(scan.sensor_pose_in_map),
        };
        if let Some(pose) = pose {
            posed.push(PosedScan {
                points_in_sensor: scan.end_points_in_sensor(MIN_RANGE_M, args.max_range),
                pose,
            });
        }
    }
    if total == 0 {
        anyhow::bail!("{} holds no laser scans", args.log.display());
    }
    if let (Some(path), true) = (&args.poses, posed.is_empty()) {
        anyhow::bail!(
            "none of the {total} scans of {} has a pose in {} within {} s",
            args.log.display(),
            path.display(),
            args.tolerance
        );
    }
    let source = args
        .poses
        .as_ref()
        .map_or_else(|| "the log's own".to_owned(), |p| p.display().to_string());
    outln!(
        "scans: {} with a pose of {} ({source} poses); beams {MIN_RANGE_M}–{} m",
        posed.len(),
        total,
        args.max_range
    )?;
    let mut gaps = Vec::new();
    for gap in 1..=args.gaps {
        let Some(j) = pose_jitter(&posed, gap) else {
            outln!("gap {gap}: too few pairs aligned to measure")?;
            continue;
        };
        gaps.push(GapReport {
            gap,
            pairs: j.pairs,
            refused: j.refused,
            heading_correction_rms_deg: j.heading_correction_rms_rad.to_degrees(),
            position_correction_rms_m: j.position_correction_rms_m,
            heading_jitter_deg: j.heading_sd_rad().to_degrees(),
            position_jitter_m_per_axis: j.position_sd_m(),
        });
        outln!(
            "gap {gap}: {} pairs aligned ({} refused); corrections rms {:.3} deg, {:.4} m; \
             per-pose jitter {:.3} deg, {:.4} m per axis",
            j.pairs,
            j.refused,
            j.heading_correction_rms_rad.to_degrees(),
            j.position_correction_rms_m,
            j.heading_sd_rad().to_degrees(),
            j.position_sd_m()
        )?;
    }
    if !gaps.is_empty() {
        outln!(
            "  on a relation d metres long, a heading jitter of σ costs about 0.8·σ·d and a \
             position jitter of σ about 1.8·σ"
        )?;
    }
    if let Some(json) = &args.json {
        let report = Report {
            scans: total,
            scans_with_pose: posed.len(),
            max_range_m: args.max_range,
            gaps,
        };
        let text = serde_json::to_string_pretty(&report)?;
        crate::session::fsutil::write_atomic(json, text.as_bytes())
            .with_context(|| format!("cannot write {}", json.display()))?;
    }
    Ok(())
}
