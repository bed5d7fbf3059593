//! The files a mapping run writes (exports of the run's map, `--stats-json`, `--session-out`),
//! shared by `map` on logs, recordings, the live link and ROS 2 robots.

use anyhow::Context;
use serde::Serialize;

use super::flags::MapOutputs;
use crate::export::ExportModel;
use crate::mapping::coverage::Coverage;
use crate::mapping::mapper::Mapper;
use crate::mapping::trajectory::Trajectory;
use crate::session::{EncodedGrid, LayerSource, MapLayer, RobotCoverage, RobotRecord, Session};

/// Writes the requested outputs of a mapping run, with the coverage of the run's scans (the PDF's
/// searched-area page, the session's last-observed times) and, for a `graph` run, the pose
/// graph's σ of each path pose (the exports then say how sure the positions are).
pub fn write_outputs(
    mapper: &Mapper,
    path: &Trajectory,
    stats: &impl Serialize,
    outputs: &MapOutputs,
    name: &str,
    coverage: Option<&Coverage>,
    position_sigmas_m: Option<Vec<f64>>,
) -> anyhow::Result<()> {
    write_run(
        Run {
            grid: mapper.grid(),
            max_belief: mapper.config().max_belief,
            path,
            name,
            layer: None,
            coverage,
            position_sigmas_m,
        },
        stats,
        outputs,
    )
}

/// What a mapping run produced: a grid (a mapper's, or a robot's own map from the link) and the
/// path it goes with.
pub struct Run<'a> {
    /// The map.
    pub grid: &'a crate::mapping::grid::BeliefGrid,
    /// The belief that shows at full colour.
    pub max_belief: i16,
    /// The robot's path on that map.
    pub path: &'a Trajectory,
    /// The log or robot, naming the robot and the layer.
    pub name: &'a str,
    /// The layer's name when it is not the fallback mapper's.
    pub layer: Option<&'a str>,
    /// Where the run's scans looked (the PDF's searched-area page, the session).
    pub coverage: Option<&'a Coverage>,
    /// `graph`: the pose graph's σ of each path pose.
    pub position_sigmas_m: Option<Vec<f64>>,
}

/// True when a run with these outputs writes an export or a session (the pose graph's σ are then
/// worth computing).
pub fn exports_wanted(outputs: &MapOutputs) -> bool {
    !outputs.targets().is_empty() || outputs.session_out.is_some()
}

/// Writes the requested outputs of `run`.
pub fn write_run(run: Run<'_>, stats: &impl Serialize, outputs: &MapOutputs) -> anyhow::Result<()> {
    let targets = outputs.targets();
    let route_config = outputs.export.route_config();
    route_config
        .validate()
        .context("--route-clearance is out of range")?;
    let wanted = exports_wanted(outputs);
    if wanted {
        // The same exports as `export SESSION`, from a model of this run (one robot, no markers).
        let mut model = ExportModel::from_map_run(
            run.grid.clone(),
            run.max_belief,
            run.path,
            run.name,
            chrono::Utc::now(),
        )
        .with_coverage(run.coverage.cloned())
        .with_position_sigmas(run.position_sigmas_m.clone().unwrap_or_default());
        model.north_in_map = outputs.export.north_deg.map(f64::to_radians);
        if let Some(layer) = run.layer {
            model.layer_names = vec![layer.to_string()];
            model.shown_layers = vec![(run.name.to_string(), layer.to_string())];
        }
        if let Some(id) = &outputs.incident_id {
            model.mission.incident_id = id.clone();
        }
        if let Some(n) = &outputs.mission_name {
            model.mission.name = n.clone();
        }
        if let Some(o) = &outputs.operator {
            model.mission.operator = o.clone();
        }
        if route_config != model.route_config {
            model.plan_routes(route_config);
        }
        if let Some(out) = &outputs.session_out {
            let session = run_session(&run, &model);
            session.save(out).context("cannot write the session")?;
            tracing::info!("wrote {}", out.display());
        }
        if !targets.is_empty() {
            super::export_cmd::run_exports(&model, &targets)?;
        }
    }
    if let Some(js) = &outputs.stats_json {
        let text = serde_json::to_string_pretty(stats)?;
        crate::session::fsutil::write_atomic(js, text.as_bytes())
            .with_context(|| format!("cannot write {}", js.display()))?;
    }
    Ok(())
}

/// The session of a headless run: its mission, one robot with the run's map, path, start and
/// coverage, no markers yet (a person or a tool adds them; `export` reads it back).
fn run_session(run: &Run<'_>, model: &ExportModel) -> Session {
    let id = match run.layer {
        None => format!("log:{}", run.name),
        Some(_) => run.name.to_string(),
    };
    let (layer_name, source) = match run.layer {
        None => (
            "fallback (log)".to_string(),
            LayerSource::Log {
                path: run.name.to_string(),
            },
        ),
        Some(l) => (l.to_string(), LayerSource::Fallback),
    };
    Session {
        mission: model.mission.clone(),
        robots: vec![RobotRecord {
            id: id.clone(),
            name: run.name.to_string(),
            simulated: false,
            layers: vec![MapLayer {
                name: layer_name,
                source,
                max_belief: run.max_belief.max(1),
                grid: EncodedGrid::encode(run.grid),
            }],
            path: run.path.clone(),
            start: run.path.start(),
            position_sigmas_m: model
                .robots
                .first()
                .map(|r| r.position_sigmas_m.clone())
                .unwrap_or_default(),
        }],
        coverage: run
            .coverage
            .filter(|c| !c.is_empty())
            .map(|c| RobotCoverage {
                robot_id: id,
                coverage: c.snapshot(),
            })
            .into_iter()
            .collect(),
        ..Session::default()
    }
}
