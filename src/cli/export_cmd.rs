//! `rescue-station export SESSION`: the rescue-team exports of a saved session (PDF briefing,
//! annotated PNG, RoboCup GeoTIFF with world file and victims CSV, nav2 map, victims CSV).

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;

use super::flags::ExportFlags;
use crate::export::briefing::{DEFAULT_MAX_BELIEF, prior_layer_from_nav2};
use crate::export::review::review;
use crate::export::{ExportModel, ExportTargets, LayerChoice, export_all};
use crate::session::Session;

/// Arguments of `export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The session file (JSON) to export.
    #[arg(value_name = "SESSION")]
    pub session: PathBuf,
    /// Write the annotated map page as PNG (legend, scale bar, grid, path, numbered markers).
    #[arg(long, value_name = "OUT.png")]
    pub png: Option<PathBuf>,
    /// Pixels per map cell in the PNG and GeoTIFF (defaults: about 20 px/m and 60 px/m).
    #[arg(long, value_name = "N")]
    pub pixels_per_cell: Option<u32>,
    /// Write a nav2 map_server map: OUT.yaml + OUT.pgm.
    #[arg(long, value_name = "OUT.yaml")]
    pub map_yaml: Option<PathBuf>,
    /// PDF, GeoTIFF, victims CSV, paper, north.
    #[command(flatten)]
    pub export: ExportFlags,
    /// Draw this layer of a robot, as `ROBOT_ID:INDEX` (0 = oldest); repeatable. Default: every
    /// robot's newest layer.
    #[arg(long = "layer", value_name = "ROBOT:INDEX")]
    pub layers: Vec<String>,
    /// Draw a nav2 map (e.g. a floor plan) under the live map, as a prior layer; repeatable.
    #[arg(long = "prior", value_name = "MAP.yaml")]
    pub priors: Vec<PathBuf>,
    /// Fail (and write nothing) when the review before handover finds anything: victims without
    /// status, on occupied or unknown cells or without a route, empty mission fields, markers on
    /// a layer that is not shown.
    #[arg(long)]
    pub strict: bool,
}

fn parse_layer(s: &str) -> anyhow::Result<(String, usize)> {
    let Some((robot, index)) = s.rsplit_once(':') else {
        bail!("--layer `{s}`: expected ROBOT_ID:INDEX, e.g. sim1:0");
    };
    let index = index
        .parse()
        .with_context(|| format!("--layer `{s}`: `{index}` is not a layer index"))?;
    Ok((robot.to_string(), index))
}

/// Runs `export`.
pub fn run(args: &ExportArgs) -> anyhow::Result<()> {
    let targets = ExportTargets {
        pdf: args.export.pdf.clone(),
        png: args.png.clone(),
        geotiff: args.export.geotiff.clone(),
        map_yaml: args.map_yaml.clone(),
        victims_csv: args.export.victims_csv.clone(),
        paper: args.export.paper,
        pixels_per_cell: args.pixels_per_cell,
        routes_csv: args.export.routes_csv.clone(),
        coverage_page: args.export.coverage_page,
    };
    if targets.is_empty() {
        bail!(
            "nothing to export: give at least one of --pdf, --png, --geotiff, --map-yaml, --victims-csv, --routes-csv"
        );
    }
    let route_config = args.export.route_config();
    route_config
        .validate()
        .context("--route-clearance is out of range")?;
    let mut loaded = Session::load(&args.session).context("cannot load the session")?;
    for w in &loaded.warnings {
        tracing::warn!("{}: {w}", args.session.display());
    }
    for prior in &args.priors {
        let layer = prior_layer_from_nav2(prior, DEFAULT_MAX_BELIEF)
            .with_context(|| format!("cannot use {} as a prior map", prior.display()))?;
        loaded.session.base_layers.push(layer);
    }
    let choice = if args.layers.is_empty() {
        LayerChoice::Newest
    } else {
        LayerChoice::Shown(
            args.layers
                .iter()
                .map(|s| parse_layer(s))
                .collect::<anyhow::Result<_>>()?,
        )
    };
    let mut model = ExportModel::from_session(&loaded.session, &choice, chrono::Utc::now())
        .with_context(|| format!("cannot use the map of {}", args.session.display()))?;
    // The flag overrides the session's Mission details; without it the session's north stands.
    if let Some(deg) = args.export.north_deg {
        model.north_in_map = Some(deg.to_radians());
    }
    if route_config != model.route_config {
        model.plan_routes(route_config);
    }
    let items = review(
        &loaded.session.mission,
        loaded.session.annotations.markers(),
        &model,
    );
    for item in &items {
        tracing::warn!("needs a look: {}", item.message);
    }
    if !items.is_empty() {
        if args.strict {
            bail!(
                "the review before handover found {} item{} to look at (listed above); nothing was exported (--strict)",
                items.len(),
                if items.len() == 1 { "" } else { "s" }
            );
        }
        tracing::warn!(
            "the review before handover found {} item{} to look at; exporting anyway (--strict refuses)",
            items.len(),
            if items.len() == 1 { "" } else { "s" }
        );
    }
    for line in model
        .routes
        .iter()
        .map(|r| r.describe(&model.route_entries))
    {
        tracing::info!("{line}");
    }
    run_exports(&model, &targets)
}

/// Writes the requested exports of a model with a progress bar on a terminal.
pub fn run_exports(model: &ExportModel, targets: &ExportTargets) -> anyhow::Result<()> {
    let bar = std::io::stderr().is_terminal().then(|| {
        let p = indicatif::ProgressBar::new(1000);
        if let Ok(style) = indicatif::ProgressStyle::with_template("exporting {bar:40} {percent}%")
        {
            p.set_style(style);
        }
        p
    });
    let start = Instant::now();
    let written = export_all(model, targets, &mut |f| {
        if let Some(b) = &bar {
            b.set_position((f.clamp(0.0, 1.0) * 1000.0) as u64);
        }
    });
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let written = written.context("export failed")?;
    for f in &written {
        tracing::info!("wrote {}", f.display());
    }
    tracing::info!("exports took {:.2} s", start.elapsed().as_secs_f64());
    Ok(())
}
