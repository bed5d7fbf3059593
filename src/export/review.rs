//! The review before handover: what needs a look before the briefing goes to the rescue team —
//! victims without a status, a victim on an occupied or unknown cell, a victim with no route,
//! empty mission fields, markers on a map layer that is not shown.
//!
//! One plain function, [`review`], over the mission, the markers and a [`ReviewContext`] that says
//! what the map under each marker holds and how the routes came out: the export model answers it
//! for `rescue-station export` (which prints the items as warnings and fails on them with
//! `--strict`), the station's state for the window (which lists them, each centring the map on its
//! item).

use crate::mapping::routes::{NoRoute, Route};
use crate::session::Mission;
use crate::session::annotations::{Marker, MarkerId, MarkerKind};

use super::briefing::ExportModel;

/// What kind of problem an item is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ReviewKind {
    /// A victim whose status was never set.
    VictimWithoutStatus,
    /// A victim on a cell the map believes occupied.
    VictimOnOccupied,
    /// A victim on a cell nobody has seen (or off the map).
    VictimOnUnknown,
    /// A victim no route reaches.
    VictimWithoutRoute,
    /// A mission field the briefing prints is empty.
    EmptyMissionField,
    /// A marker whose robot or layer is not the one shown.
    MarkerOnHiddenLayer,
    /// The routes could not be planned at all.
    RoutesNotPlanned,
}

/// One thing to look at.
#[derive(Clone, Debug, PartialEq)]
pub struct ReviewItem {
    /// What kind.
    pub kind: ReviewKind,
    /// For people: names the marker and says what is wrong.
    pub message: String,
    /// The marker concerned, if any.
    pub marker: Option<MarkerId>,
    /// Where to look, map frame (of `robot_id`'s map).
    pub point_in_map: Option<[f64; 2]>,
    /// The robot whose map `point_in_map` is on.
    pub robot_id: Option<String>,
}

/// Which layer of a robot is shown (or exported).
#[derive(Clone, Debug, PartialEq)]
pub enum ShownLayer {
    /// The robot is not in the session.
    UnknownRobot,
    /// The robot is there but none of its layers is drawn.
    None,
    /// This layer is drawn.
    Named(String),
}

/// What the review needs to know about the map and the routes.
pub trait ReviewContext {
    /// The belief of the cell under a marker on the map it is drawn on; `None` when no map is drawn
    /// under it.
    fn belief_under(&self, marker: &Marker) -> Option<i16>;
    /// The route to a victim: `None` while routes are not known (being computed, or not planned).
    fn route_to(&self, number: u32) -> Option<Result<&Route, NoRoute>>;
    /// Why routes were not planned at all, if so.
    fn routes_not_planned(&self) -> Option<String>;
    /// The layer shown for a robot.
    fn shown_layer(&self, robot_id: &str) -> ShownLayer;
}

/// Everything that needs a look, in a stable order: mission first, then markers in the order
/// given (victims by number).
pub fn review(mission: &Mission, markers: &[Marker], ctx: &dyn ReviewContext) -> Vec<ReviewItem> {
    let mut items = Vec::new();
    for (field, value, what) in [
        (
            "incident id",
            &mission.incident_id,
            "printed in every map title",
        ),
        ("mission name", &mission.name, "the briefing's title"),
        (
            "operator",
            &mission.operator,
            "\"prepared by\" on every map page",
        ),
    ] {
        if value.trim().is_empty() {
            items.push(ReviewItem {
                kind: ReviewKind::EmptyMissionField,
                message: format!("Mission details: the {field} is empty ({what})"),
                marker: None,
                point_in_map: None,
                robot_id: None,
            });
        }
    }
    if let Some(why) = ctx.routes_not_planned() {
        items.push(ReviewItem {
            kind: ReviewKind::RoutesNotPlanned,
            message: why,
            marker: None,
            point_in_map: None,
            robot_id: None,
        });
    }
    let mut ordered: Vec<&Marker> = markers.iter().collect();
    ordered.sort_by_key(|m| (m.victim_number().is_none(), m.victim_number()));
    let mut feature_n = 0;
    for m in ordered {
        let name = match &m.kind {
            MarkerKind::Victim { number } => format!("Victim {number}"),
            MarkerKind::Feature { feature } => {
                feature_n += 1;
                format!("{} F{feature_n}", feature.label())
            }
        };
        let item = |kind, message: String| ReviewItem {
            kind,
            message,
            marker: Some(m.id),
            point_in_map: Some([m.x, m.y]),
            robot_id: m.robot_id.clone(),
        };
        let mut drawn = true;
        if let Some(robot) = m.robot_id.as_deref() {
            match ctx.shown_layer(robot) {
                ShownLayer::UnknownRobot => {
                    drawn = false;
                    items.push(item(
                        ReviewKind::MarkerOnHiddenLayer,
                        format!(
                            "{name} was placed on robot {robot}'s map, which is not in this session"
                        ),
                    ));
                }
                ShownLayer::None => {
                    drawn = false;
                    items.push(item(
                        ReviewKind::MarkerOnHiddenLayer,
                        format!("{name} was placed on robot {robot}'s map, which is not shown"),
                    ));
                }
                ShownLayer::Named(shown) => {
                    if let Some(placed) = m.layer.as_deref()
                        && placed != shown
                    {
                        items.push(item(
                            ReviewKind::MarkerOnHiddenLayer,
                            format!(
                                "{name} was placed on {robot}'s layer \u{201c}{placed}\u{201d}, but \u{201c}{shown}\u{201d} is shown"
                            ),
                        ));
                    }
                }
            }
        }
        let MarkerKind::Victim { number } = m.kind else {
            continue;
        };
        if m.status.is_none() {
            items.push(item(
                ReviewKind::VictimWithoutStatus,
                format!(
                    "{name} has no status (alive responsive or unresponsive, deceased, unknown)"
                ),
            ));
        }
        if drawn {
            match ctx.belief_under(m) {
                Some(b) if b > 0 => items.push(item(
                    ReviewKind::VictimOnOccupied,
                    format!("{name} is on an occupied cell of the map (a wall?)"),
                )),
                Some(0) | None => items.push(item(
                    ReviewKind::VictimOnUnknown,
                    format!("{name} is on an unknown cell: nobody has seen that spot"),
                )),
                Some(_) => {}
            }
        }
        if let Some(Err(why)) = ctx.route_to(number) {
            items.push(item(
                ReviewKind::VictimWithoutRoute,
                format!("{name}: {}", why.describe()),
            ));
        }
    }
    items
}

impl ReviewContext for ExportModel {
    fn belief_under(&self, marker: &Marker) -> Option<i16> {
        self.grid
            .cell_from_world(marker.x, marker.y)
            .map(|c| self.grid.get(c))
    }

    fn route_to(&self, number: u32) -> Option<Result<&Route, NoRoute>> {
        self.route_of(number)
            .map(|r| r.outcome.as_ref().map_err(|e| *e))
    }

    fn routes_not_planned(&self) -> Option<String> {
        self.route_note.clone()
    }

    fn shown_layer(&self, robot_id: &str) -> ShownLayer {
        if !self.robots.iter().any(|r| r.id == robot_id) {
            return ShownLayer::UnknownRobot;
        }
        // A robot with several layers drawn: the newest listed one is what the marker sits on.
        match self
            .shown_layers
            .iter()
            .rev()
            .find(|(id, _)| id == robot_id)
        {
            Some((_, layer)) => ShownLayer::Named(layer.clone()),
            None => ShownLayer::None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::LayerChoice;
    use crate::mapping::geometry::Pose2;
    use crate::mapping::grid::{BeliefGrid, CellIndex};
    use crate::session::annotations::{Edit, FeatureKind, VictimStatus};
    use crate::session::{EncodedGrid, LayerSource, MapLayer, RobotRecord, Session};
    use chrono::{DateTime, Utc};

    fn t(s: i64) -> DateTime<Utc> {
        DateTime::from_timestamp(1_780_000_000 + s, 0).unwrap()
    }

    /// A 10 × 4 m hall at 0.25 m with a wall across at x = 6 m (no opening): a victim behind it has
    /// no route; one victim in the wall, one in unknown space; a marker of a robot not shown.
    fn session() -> Session {
        let mut g = BeliefGrid::new(0.25).unwrap();
        let v = g.begin_change();
        for j in 0..16 {
            for i in 0..40 {
                let wall = i == 0 || j == 0 || i == 39 || j == 15 || i == 24;
                let unknown = (30..36).contains(&i) && (10..14).contains(&j);
                if !unknown {
                    g.set_in_batch(CellIndex::new(i, j), if wall { 200 } else { -200 }, v);
                }
            }
        }
        let mut s = Session::default();
        s.mission.name = "Hall".into();
        s.robots.push(RobotRecord {
            id: "r1".into(),
            name: "Scout".into(),
            layers: vec![MapLayer {
                name: "onboard (epoch 2)".into(),
                source: LayerSource::Onboard { epoch: 2 },
                max_belief: 250,
                grid: EncodedGrid::encode(&g),
            }],
            start: Some(Pose2::new(1.0, 1.0, 0.0)),
            ..RobotRecord::default()
        });
        s.robots.push(RobotRecord {
            id: "r2".into(),
            ..RobotRecord::default()
        });
        let mut add = |x: f64, y: f64, robot: &str| {
            s.annotations
                .apply(
                    Edit::AddVictim {
                        x,
                        y,
                        robot_id: Some(robot.into()),
                    },
                    t(0),
                )
                .unwrap()
        };
        let ok = add(3.0, 2.0, "r1"); // 1: fine once it has a status
        let _no_status = add(4.0, 2.0, "r1"); // 2
        let wall = add(6.1, 2.0, "r1"); // 3: in the wall, reached from this side
        let behind = add(8.0, 1.5, "r1"); // 4: behind the wall
        let unknown = add(8.1, 3.0, "r1"); // 5: unknown cell, behind the wall too
        let other = add(1.0, 1.0, "r2"); // 6: on r2's map, which has no layer
        for id in [ok, wall, behind, unknown, other] {
            s.annotations
                .apply(
                    Edit::SetVictimStatus {
                        id,
                        status: Some(VictimStatus::AliveResponsive),
                    },
                    t(1),
                )
                .unwrap();
        }
        s.annotations
            .tag_layer(ok, Some("onboard (epoch 2)".into()));
        let f = s
            .annotations
            .apply(
                Edit::AddFeature {
                    feature: FeatureKind::Gas,
                    x: 2.0,
                    y: 2.0,
                    robot_id: Some("r1".into()),
                },
                t(2),
            )
            .unwrap();
        s.annotations.tag_layer(f, Some("onboard (epoch 1)".into()));
        s
    }

    #[test]
    fn a_session_with_known_problems_lists_exactly_them() {
        let s = session();
        let model = ExportModel::from_session(&s, &LayerChoice::Newest, t(10)).unwrap();
        let items = review(&s.mission, s.annotations.markers(), &model);
        let got: Vec<(ReviewKind, String)> =
            items.iter().map(|i| (i.kind, i.message.clone())).collect();
        let want: Vec<(ReviewKind, &str)> = vec![
            (
                ReviewKind::EmptyMissionField,
                "Mission details: the incident id is empty",
            ),
            (
                ReviewKind::EmptyMissionField,
                "Mission details: the operator is empty",
            ),
            (ReviewKind::VictimWithoutStatus, "Victim 2 has no status"),
            (
                ReviewKind::VictimOnOccupied,
                "Victim 3 is on an occupied cell",
            ),
            (
                ReviewKind::VictimWithoutRoute,
                "Victim 4: no route through searched space",
            ),
            (
                ReviewKind::VictimOnUnknown,
                "Victim 5 is on an unknown cell",
            ),
            (
                ReviewKind::VictimWithoutRoute,
                "Victim 5: no route through searched space",
            ),
            (
                ReviewKind::MarkerOnHiddenLayer,
                "Victim 6 was placed on robot r2's map, which is not shown",
            ),
            (
                ReviewKind::MarkerOnHiddenLayer,
                "Gas F1 was placed on r1's layer \u{201c}onboard (epoch 1)\u{201d}, but \u{201c}onboard (epoch 2)\u{201d} is shown",
            ),
        ];
        assert_eq!(got.len(), want.len(), "{got:#?}");
        for ((gk, gm), (wk, wm)) in got.iter().zip(&want) {
            assert_eq!(gk, wk, "{gm}");
            assert!(gm.starts_with(wm), "{gm:?} should start with {wm:?}");
        }
        // Victim 3 in the wall is reached from the near side (within 1 m): no route problem.
        assert!(model.route_of(3).unwrap().outcome.is_ok());
        // Items point at their markers.
        let v4 = items
            .iter()
            .find(|i| i.message.starts_with("Victim 4"))
            .unwrap();
        assert_eq!(v4.point_in_map, Some([8.0, 1.5]));
        assert_eq!(v4.robot_id.as_deref(), Some("r1"));
        // Filling in the mission and fixing the victims clears those items.
        let mut fixed = s.clone();
        fixed.mission.incident_id = "X-1".into();
        fixed.mission.operator = "Ana".into();
        let model = ExportModel::from_session(&fixed, &LayerChoice::Newest, t(10)).unwrap();
        let items = review(&fixed.mission, fixed.annotations.markers(), &model);
        assert!(
            items
                .iter()
                .all(|i| i.kind != ReviewKind::EmptyMissionField)
        );
    }
}
