//! Routes to the victims in the window: [`RouteWorker`] plans them on a worker thread from a copy
//! of the shown layer, again whenever the map or the markers change (at most once a second), so the
//! GUI thread never waits on the planner.

use std::sync::mpsc::{self, Receiver, TryRecvError};
use std::time::{Duration, Instant};

use crate::mapping::routes::{RouteConfig, plan_routes};
use crate::session::annotations::FeatureKind;
use crate::station::app_state::AppState;

/// Least time between two plans while the map grows.
pub const REPLAN_INTERVAL: Duration = Duration::from_secs(1);

/// One route as the map view draws it.
#[derive(Clone, Debug, PartialEq)]
pub struct ShownRoute {
    /// Victim number.
    pub number: u32,
    /// Map-frame polyline, entry to victim.
    pub points_in_map: Vec<[f64; 2]>,
    /// Length, metres.
    pub length_m: f64,
}

/// What the routes were planned from: the robot, its shown layer and its version, the markers.
#[derive(Clone, Debug, PartialEq)]
struct PlanKey {
    robot: String,
    layer: String,
    generation: u64,
    version: u64,
    annotations: u64,
    clearance_bits: u64,
}

/// Plans the routes of the selected robot's shown layer in the background while routes are shown.
#[derive(Debug, Default)]
pub struct RouteWorker {
    job: Option<Receiver<Vec<ShownRoute>>>,
    planned: Option<PlanKey>,
    started: Option<Instant>,
}

impl RouteWorker {
    /// A worker; plans keep [`AppState::route_clearance_m`].
    pub fn new() -> Self {
        Self::default()
    }

    /// Once per frame: takes a finished plan into `state.routes`, and starts a new one when the
    /// map or the markers changed since the last (not while one runs, and at most every
    /// [`REPLAN_INTERVAL`]). With routes hidden it does nothing.
    pub fn update(&mut self, state: &mut AppState, now: Instant) {
        if let Some(rx) = &self.job {
            match rx.try_recv() {
                Ok(routes) => {
                    state.routes = routes;
                    self.job = None;
                }
                Err(TryRecvError::Empty) => return,
                Err(TryRecvError::Disconnected) => self.job = None,
            }
        }
        if !state.show_routes {
            return;
        }
        let Some(robot) = state.robot() else {
            state.routes.clear();
            self.planned = None;
            return;
        };
        let Some(layer) = robot.shown() else {
            state.routes.clear();
            self.planned = None;
            return;
        };
        let key = PlanKey {
            robot: robot.id.clone(),
            layer: layer.name.clone(),
            generation: layer.generation,
            version: layer.grid.version(),
            annotations: state.changes(),
            clearance_bits: state.route_clearance_m.to_bits(),
        };
        if self.planned.as_ref() == Some(&key)
            || self
                .started
                .is_some_and(|t| now.duration_since(t) < REPLAN_INTERVAL)
        {
            return;
        }
        let mut entries: Vec<[f64; 2]> = state
            .visible_markers()
            .filter(|m| m.feature() == Some(&FeatureKind::Entry))
            .map(|m| [m.x, m.y])
            .collect();
        if entries.is_empty()
            && let Some(s) = robot.start_pose()
        {
            entries.push([s.x, s.y]);
        }
        let victims: Vec<(u32, [f64; 2])> = state
            .visible_markers()
            .filter_map(|m| m.victim_number().map(|n| (n, [m.x, m.y])))
            .collect();
        self.planned = Some(key);
        self.started = Some(now);
        if entries.is_empty() || victims.is_empty() {
            state.routes.clear();
            return;
        }
        let grid = layer.grid.clone();
        let config = RouteConfig {
            clearance_m: state.route_clearance_m,
            ..RouteConfig::default()
        };
        let (tx, rx) = mpsc::channel();
        let spawned = std::thread::Builder::new()
            .name("routes".into())
            .spawn(move || {
                let targets: Vec<[f64; 2]> = victims.iter().map(|v| v.1).collect();
                let routes = match plan_routes(&grid, &entries, &targets, &config) {
                    Ok(plan) => victims
                        .iter()
                        .zip(plan.routes)
                        .filter_map(|(&(number, _), r)| {
                            r.ok().map(|r| ShownRoute {
                                number,
                                points_in_map: r.points_in_map,
                                length_m: r.length_m,
                            })
                        })
                        .collect(),
                    Err(e) => {
                        tracing::warn!("routes not planned: {e}");
                        Vec::new()
                    }
                };
                let _ = tx.send(routes);
            });
        match spawned {
            Ok(_) => self.job = Some(rx),
            Err(e) => tracing::warn!("cannot start the route planner: {e}"),
        }
    }

    /// Whether a plan is running.
    pub fn busy(&self) -> bool {
        self.job.is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::geometry::Pose2;
    use crate::mapping::grid::{BeliefGrid, CellIndex};
    use crate::session::LayerSource;
    use crate::station::app_state::LiveLayer;

    #[test]
    fn routes_follow_the_map_and_the_markers() {
        // A corridor 10 m long, 2.5 m wide; the robot started at its west end.
        let mut g = BeliefGrid::new(0.25).unwrap();
        let v = g.begin_change();
        for j in 0..10 {
            for i in 0..40 {
                let wall = i == 0 || j == 0 || i == 39 || j == 9;
                g.set_in_batch(CellIndex::new(i, j), if wall { 250 } else { -250 }, v);
            }
        }
        let mut state = AppState::new();
        let r = state.robot_entry("sim1", "Scout");
        r.layers.push(LiveLayer::new(
            "onboard",
            LayerSource::Onboard { epoch: 1 },
            250,
            g,
        ));
        r.path.push(0.0, Pose2::new(1.125, 1.125, 0.0));
        state.show_routes = true;
        state
            .drop_victim_at([6.125, 1.125], chrono::Utc::now())
            .unwrap();
        let mut w = RouteWorker::new();
        let t0 = Instant::now();
        w.update(&mut state, t0);
        while w.busy() {
            std::thread::sleep(Duration::from_millis(5));
            w.update(&mut state, t0);
        }
        assert_eq!(state.routes.len(), 1);
        assert_eq!(state.routes[0].number, 1);
        assert!((state.routes[0].length_m - 5.0).abs() < 1e-9);
        // Nothing changed: no new plan.
        w.update(&mut state, t0 + REPLAN_INTERVAL * 2);
        assert!(!w.busy());
        // A second victim: planned again once the interval has passed.
        state
            .drop_victim_at([8.125, 1.125], chrono::Utc::now())
            .unwrap();
        let t1 = t0 + REPLAN_INTERVAL * 3;
        w.update(&mut state, t1);
        while w.busy() {
            std::thread::sleep(Duration::from_millis(5));
            w.update(&mut state, t1);
        }
        assert_eq!(state.routes.len(), 2);
        assert!((state.routes[1].length_m - 7.0).abs() < 1e-9);
    }
}
