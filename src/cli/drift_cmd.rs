//! `rescue-station drift CORRECTED.log --out DRIFTED.clf`: a corrected log with seeded odometry
//! drift added (`mapping::drift`), and the reference relations that score a run on it, so that
//! `map --pose-correction …` and `eval-relations` can be checked on data whose truth is known.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::logs::writer::format_carmen;
use crate::logs::{LogOptions, read_log};
use crate::mapping::drift::{DriftModel, add_drift, far_relations, nearby_relations};
use crate::mapping::eval::format_relations;
use crate::mapping::recast::{RecastSettings, recast_scans};
use crate::mapping::scan::LaserScan;
use crate::mapping::trajectory::TimedPose;
use crate::session::fsutil::write_atomic;

/// Arguments of `drift`.
#[derive(Debug, Args)]
pub struct DriftArgs {
    /// A SLAM-corrected log (Carmen / DP-SLAM, optionally .gz): its poses are the reference.
    #[arg(value_name = "CORRECTED_LOG")]
    pub log: PathBuf,
    /// The log with drift added (Carmen FLASER lines).
    #[arg(long, value_name = "DRIFTED.clf")]
    pub out: PathBuf,
    /// Also write the nearby reference relations (consecutive scans, and scans less than
    /// `--near-travel` metres of travel apart).
    #[arg(long, value_name = "OUT.relations")]
    pub near_relations: Option<PathBuf>,
    /// Also write far-apart reference relations (random pairs at least `--far-travel` metres of
    /// travel apart).
    #[arg(long, value_name = "OUT.relations")]
    pub far_relations: Option<PathBuf>,
    /// Seed of the noise (and of the far pairs).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// σ of each translation component per step, as a fraction of the step's length.
    #[arg(long, default_value_t = 0.10)]
    pub translation_noise: f64,
    /// σ of each step's turn, as a fraction of the turn.
    #[arg(long, default_value_t = 0.10)]
    pub rotation_noise: f64,
    /// Systematic relative error of every turn (0.03: turns read 3 % too large).
    #[arg(long, default_value_t = 0.03)]
    pub rotation_scale_error: f64,
    /// Travel below which two scans are a nearby pair, metres.
    #[arg(long, default_value_t = 1.0)]
    pub near_travel: f64,
    /// Travel above which two scans may be a far-apart pair, metres.
    #[arg(long, default_value_t = 10.0)]
    pub far_travel: f64,
    /// Number of far-apart pairs.
    #[arg(long, default_value_t = 1000)]
    pub far_count: usize,
    /// Cast every scan again from its corrected pose, through a world made of the log's own end
    /// points, so that the poses are exactly right for the scans (`mapping::recast`): the check
    /// then scores the method, not the disagreement between the reference and its scans.
    #[arg(long)]
    pub recast: bool,
    /// With `--recast`: σ of the noise added to each re-cast range, metres.
    #[arg(
        long,
        value_name = "METRES",
        default_value_t = 0.01,
        requires = "recast"
    )]
    pub recast_noise: f64,
}

/// Runs `drift`.
pub fn run(args: &DriftArgs) -> anyhow::Result<()> {
    let model = DriftModel {
        translation_noise: args.translation_noise,
        rotation_noise: args.rotation_noise,
        rotation_scale_error: args.rotation_scale_error,
        seed: args.seed,
    };
    model.validate().context("invalid drift settings")?;
    for (flag, value) in [
        ("--near-travel", args.near_travel),
        ("--far-travel", args.far_travel),
    ] {
        if !(value.is_finite() && value > 0.0) {
            anyhow::bail!("{flag} must be a finite number of metres > 0, got {value}");
        }
    }
    if !(args.recast_noise.is_finite() && (0.0..=1.0).contains(&args.recast_noise)) {
        anyhow::bail!(
            "--recast-noise must be 0 to 1 metres, got {}",
            args.recast_noise
        );
    }
    // The log's errors name the file and line already.
    let log = read_log(&args.log, LogOptions::default())?;
    let mut scans: Vec<LaserScan> = log.scans().cloned().collect();
    if scans.is_empty() {
        anyhow::bail!("{} holds no laser scans", args.log.display());
    }
    if args.recast {
        let settings = RecastSettings {
            range_noise_m: args.recast_noise,
            seed: args.seed,
            ..RecastSettings::default()
        };
        scans = recast_scans(&scans, &settings)
            .with_context(|| format!("cannot re-cast the scans of {}", args.log.display()))?;
    }
    let drifted = add_drift(&scans, &model);
    let recast = if args.recast {
        format!(
            ";\nscans re-cast from the corrected poses through the log's own map, range noise {} m",
            args.recast_noise
        )
    } else {
        String::new()
    };
    let header = format!(
        "{} with odometry drift added by rescue-station drift:\n\
         translation noise {}, rotation noise {}, rotation scale error {}, seed {}{recast}",
        args.log.display(),
        model.translation_noise,
        model.rotation_noise,
        model.rotation_scale_error,
        model.seed
    );
    write_atomic(&args.out, format_carmen(&drifted, &header).as_bytes())
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    let truth: Vec<TimedPose> = scans
        .iter()
        .map(|s| TimedPose {
            timestamp: s.timestamp,
            pose: s.sensor_pose_in_map,
        })
        .collect();
    let mut counts = Vec::new();
    if let Some(path) = &args.near_relations {
        let near = nearby_relations(&truth, args.near_travel);
        write_atomic(path, format_relations(&near).as_bytes())
            .with_context(|| format!("cannot write {}", path.display()))?;
        counts.push(format!("{} nearby relations", near.len()));
    }
    if let Some(path) = &args.far_relations {
        let far = far_relations(&truth, args.far_travel, args.far_count, args.seed);
        write_atomic(path, format_relations(&far).as_bytes())
            .with_context(|| format!("cannot write {}", path.display()))?;
        counts.push(format!("{} far-apart relations", far.len()));
    }
    tracing::info!(
        "{}: {} scans with drift added{}{}",
        args.out.display(),
        drifted.len(),
        if counts.is_empty() { "" } else { "; " },
        counts.join(", ")
    );
    Ok(())
}
