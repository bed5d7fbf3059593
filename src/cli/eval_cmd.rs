//! `rescue-station eval-relations POSES RELATIONS`: the relations metric of Kümmerle et al. 2009.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::logs::poses::{read_poses, read_relations};
use crate::mapping::eval::{
    DEFAULT_TOLERANCE_S, STRAIGHT_MAX_SECONDS, STRAIGHT_MAX_TURN_RAD, STRAIGHT_MIN_FORWARD_M,
    evaluate_relations,
};

/// Arguments of `eval-relations`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Estimated trajectory: `timestamp x y theta` per line (as `map --poses-out` writes it) or TUM.
    #[arg(value_name = "POSES")]
    pub poses: PathBuf,
    /// Reference relations: `t1 t2 dx dy dz droll dpitch dyaw` per line (benchmark `.relations`).
    #[arg(value_name = "RELATIONS")]
    pub relations: PathBuf,
    /// Largest difference in seconds between a relation's timestamp and the pose paired with it.
    #[arg(long, value_name = "SECONDS", default_value_t = DEFAULT_TOLERANCE_S)]
    pub tolerance: f64,
    /// Also write the report, with every relation's error, as JSON.
    #[arg(long, value_name = "OUT.json")]
    pub json: Option<PathBuf>,
}

/// Runs `eval-relations`: prints the report on stdout.
pub fn run(args: &EvalArgs) -> anyhow::Result<()> {
    if !(args.tolerance.is_finite() && args.tolerance >= 0.0) {
        anyhow::bail!(
            "--tolerance must be a finite number of seconds ≥ 0, got {}",
            args.tolerance
        );
    }
    let poses = read_poses(&args.poses)?;
    let relations = read_relations(&args.relations)?;
    let report = evaluate_relations(&poses, &relations, args.tolerance);
    if report.used == 0 {
        anyhow::bail!(
            "none of the {} relations in {} has both timestamps among the {} poses of {} (tolerance {} s)",
            report.relations,
            args.relations.display(),
            poses.len(),
            args.poses.display(),
            args.tolerance
        );
    }
    // The file first: a reader of the text that leaves early (`| head`) ends the printing.
    if let Some(json) = &args.json {
        let text = serde_json::to_string_pretty(&report)?;
        crate::session::fsutil::write_atomic(json, text.as_bytes())
            .with_context(|| format!("cannot write {}", json.display()))?;
    }
    let t = &report.translation_m;
    let r = &report.rotation_deg;
    outln!(
        "relations: {} used of {} ({} without a pose within {} s)",
        report.used,
        report.relations,
        report.unmatched,
        args.tolerance
    )?;
    outln!(
        "translation error: {:.4} ± {:.4} m (max {:.4} m, mean square {:.6} m²)",
        t.mean,
        t.std,
        t.max,
        t.mean_square
    )?;
    outln!(
        "rotation error:    {:.3} ± {:.3} deg (max {:.3} deg, mean square {:.4} deg²)",
        r.mean,
        r.std,
        r.max,
        r.mean_square
    )?;
    if let Some(s) = &report.straight_sideways {
        outln!(
            "straight relations: {} (turn < {:.1} deg, ≥ {} m forward, ≤ {} s); sideways motion σ {:.4} m \
             in the reference, {:.4} m in the estimate",
            s.relations,
            STRAIGHT_MAX_TURN_RAD.to_degrees(),
            STRAIGHT_MIN_FORWARD_M,
            STRAIGHT_MAX_SECONDS,
            s.reference_sd_m,
            s.estimate_sd_m
        )?;
        if s.reference_looks_noisy() {
            outln!(
                "  the reference moves sideways while driving straight and the estimate does not: most \
                 likely noise of the reference, which no trajectory can match more closely"
            )?;
        }
    }
    Ok(())
}
