//! The link defences that hold without keys, through the station's public state machine (the
//! same `StationState` the Zenoh link runs): epoch injection, two robots with one id, stamps far
//! in the future, a tile flood. Written against the API the station had before these defences,
//! so each can be run on the old code to show what the attack did there (every one failed).

use std::time::{Duration, Instant};

use rescue_station::link::protocol::{
    self, MapUpdate, PoseMsg, RobotInfo, SensorInfo, Stream, TileCells, WireTile,
};
use rescue_station::link::station::Action;
use rescue_station::link::{LayerKind, StationConfig, StationState};
use rescue_station::mapping::geometry::Pose2;
use rescue_station::mapping::grid::{BeliefGrid, CellIndex};

/// A robot-side grid that publishes the way `RobotLink` does.
struct Robot {
    grid: BeliefGrid,
    epoch: u64,
    published: u64,
    k: i32,
}

impl Robot {
    fn new(epoch: u64, k: i32) -> Self {
        Self {
            grid: BeliefGrid::new(0.25).unwrap(),
            epoch,
            published: 0,
            k,
        }
    }

    fn step(&mut self) -> Vec<u8> {
        self.k += 1;
        let v = self.grid.begin_change();
        self.grid
            .set_in_batch(CellIndex::new(self.k % 500, self.k % 37), 40, v);
        let d = self.grid.changes_since(self.published);
        self.published = self.grid.version();
        protocol::encode(&MapUpdate::from_delta(self.epoch, 250, &d)).unwrap()
    }

    fn snapshot(&self) -> Vec<u8> {
        protocol::encode(&MapUpdate::from_delta(
            self.epoch,
            250,
            &self.grid.snapshot(),
        ))
        .unwrap()
    }
}

fn info(id: &str, epoch: u64, name: &str) -> Vec<u8> {
    protocol::encode(&RobotInfo {
        robot_id: id.into(),
        name: name.into(),
        simulated: true,
        epoch,
        onboard_mapper: true,
        sensor: SensorInfo {
            model: "test".into(),
            beams: 3,
            angle_min: -0.5,
            angle_increment: 0.5,
            max_range_m: 4.0,
            reliable_range_m: 3.0,
            rate_hz: 3.0,
            robot_from_sensor: Pose2::default(),
        },
        mapper: None,
        software: "test".into(),
    })
    .unwrap()
}

fn query(actions: &[Action], info: bool) -> Option<u64> {
    actions.iter().find_map(|a| match (a, info) {
        (Action::QueryInfo { query, .. }, true) | (Action::QuerySnapshot { query, .. }, false) => {
            Some(*query)
        }
        _ => None,
    })
}

/// Robot `r` on the link: token, its info answer, its snapshot, a few deltas.
fn joined(st: &mut StationState, robot: &mut Robot, now: Instant) {
    let a = st.on_presence("r", true, now);
    st.on_reply(
        "r",
        Stream::Info,
        query(&a, true).unwrap(),
        &info("r", robot.epoch, "r"),
        now,
    );
    st.tick(now + Duration::from_secs(1));
    st.on_reply(
        "r",
        Stream::MapSnapshot,
        query(&a, false).unwrap(),
        &robot.snapshot(),
        now,
    );
    for _ in 0..3 {
        st.on_sample("r", Stream::MapDelta, &robot.step(), now);
    }
}

fn mirror(st: &StationState) -> BeliefGrid {
    st.robot("r")
        .unwrap()
        .current_layer(LayerKind::Onboard)
        .unwrap()
        .grid()
        .clone()
}

#[test]
fn epoch_injection_one_stray_message_does_not_detach_the_robot() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let mut robot = Robot::new(100, 0);
    joined(&mut st, &mut robot, now);
    // An attacker (or a confused peer) publishes one pose with a new epoch.
    let stray = protocol::encode(&PoseMsg {
        epoch: 7777,
        timestamp: 1.0,
        sensor_pose_in_map: Pose2::new(40.0, 40.0, 0.0),
    })
    .unwrap();
    let later = now + Duration::from_secs(3);
    let mut actions = st.on_sample("r", Stream::Pose, &stray, later);
    // The station asks the robot; the robot (the only one answering) is still in epoch 100.
    if let Some(q) = query(&actions, true) {
        st.on_reply("r", Stream::Info, q, &info("r", 100, "r"), later);
    }
    actions.extend(st.tick(later + Duration::from_secs(1)));
    for _ in 0..5 {
        st.on_sample("r", Stream::MapDelta, &robot.step(), now);
    }
    let r = st.robot("r").unwrap();
    assert_eq!(
        r.current_epoch(),
        Some(100),
        "the stray epoch became current"
    );
    assert_eq!(
        mirror(&st).first_difference(&robot.grid),
        None,
        "the robot's map stopped"
    );
    assert_eq!(r.layers().len(), 1);
}

#[test]
fn two_robots_with_one_id_are_a_conflict_not_a_switch() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let mut first = Robot::new(100, 0);
    joined(&mut st, &mut first, now);
    let mut second = Robot::new(200, 1000);
    let mut infos = Vec::new();
    let later = now + Duration::from_secs(3);
    for _ in 0..5 {
        infos.extend(st.on_sample("r", Stream::MapDelta, &second.step(), later));
        st.on_sample("r", Stream::MapDelta, &first.step(), later);
    }
    // Both answer the info query.
    if let Some(q) = query(&infos, true) {
        st.on_reply("r", Stream::Info, q, &info("r", 100, "r"), later);
        st.on_reply("r", Stream::Info, q, &info("r", 200, "r (second)"), later);
    }
    st.tick(later + Duration::from_secs(1));
    for _ in 0..5 {
        st.on_sample("r", Stream::MapDelta, &second.step(), now);
        st.on_sample("r", Stream::MapDelta, &first.step(), now);
    }
    let r = st.robot("r").unwrap();
    assert_eq!(r.current_epoch(), Some(100), "switched to the second robot");
    assert_eq!(r.layers().len(), 1);
    assert_eq!(mirror(&st).first_difference(&first.grid), None);
    let shown = r.health.last_error.as_deref().unwrap_or("");
    assert!(
        shown.contains("conflict"),
        "not shown as a conflict: {shown:?}"
    );
}

#[test]
fn a_pose_stamped_far_in_the_future_does_not_freeze_the_path() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let pose = |t: f64, x: f64| {
        protocol::encode(&PoseMsg {
            epoch: 1,
            timestamp: t,
            sensor_pose_in_map: Pose2::new(x, 0.0, 0.0),
        })
        .unwrap()
    };
    let t0 = 1.75e9;
    let at = |k: u64| now + Duration::from_millis(300 * k);
    for k in 0..5u32 {
        st.on_sample(
            "r",
            Stream::Pose,
            &pose(t0 + 0.3 * f64::from(k), f64::from(k)),
            at(k.into()),
        );
    }
    st.on_sample("r", Stream::Pose, &pose(t0 + 1.0e9, 500.0), at(5));
    for k in 5..10u32 {
        st.on_sample(
            "r",
            Stream::Pose,
            &pose(t0 + 0.3 * f64::from(k), f64::from(k)),
            at(k.into()),
        );
    }
    let path = st.robot("r").unwrap().current_path().unwrap().clone();
    let xs: Vec<f64> = path.poses().iter().map(|p| p.pose.x).collect();
    assert_eq!(xs, (0..10).map(f64::from).collect::<Vec<_>>());
}

#[test]
fn a_tile_flood_does_not_allocate_a_map() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let mut robot = Robot::new(100, 0);
    joined(&mut st, &mut robot, now);
    let before = mirror(&st).tile_count();
    // 16 384 tiles far apart, one cell each: about 100 KB on the wire, 128 MiB once applied.
    let base = robot.grid.version();
    let tiles = (0..16_384)
        .map(|k: i32| WireTile {
            tx: (k % 128) * 4000,
            ty: (k / 128) * 4000,
            version: base + 1,
            cells: TileCells::Patch(vec![0, 2]),
        })
        .collect();
    let flood = protocol::encode(&MapUpdate {
        epoch: 100,
        base_version: base,
        version: base + 1,
        resolution: 0.25,
        max_belief: 250,
        tiles,
    })
    .unwrap();
    assert!(flood.len() < 200_000, "{}", flood.len());
    st.on_sample("r", Stream::MapDelta, &flood, now);
    let after = mirror(&st).tile_count();
    assert_eq!(
        after,
        before,
        "{} tiles allocated by one message",
        after - before
    );
}
