//! The files a mapping run writes (exports of the run's map, `--stats-json`), shared by `map` on
//! logs, recordings, the live link and ROS 2 robots.

use anyhow::Context;
use serde::Serialize;

use super::flags::MapOutputs;
use crate::export::ExportModel;
use crate::mapping::mapper::Mapper;
use crate::mapping::trajectory::Trajectory;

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
    grid: &crate::mapping::grid::BeliefGrid,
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
        crate::session::fsutil::write_atomic(js, text.as_bytes())
            .with_context(|| format!("cannot write {}", js.display()))?;
    }
    Ok(())
}
