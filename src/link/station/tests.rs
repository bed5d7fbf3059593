//! The resync rules, without a network.

use super::*;
use crate::link::protocol::{SensorInfo, TileCells, WireTile, encode};
use crate::mapping::geometry::Pose2;
use crate::mapping::grid::CellIndex;
use crate::mapping::trajectory::TimedPose;

/// A robot-side grid that publishes the way `RobotLink` does.
struct FakeRobot {
    grid: BeliefGrid,
    epoch: u64,
    published: u64,
    k: i32,
}

impl FakeRobot {
    fn new(epoch: u64) -> Self {
        Self {
            grid: BeliefGrid::new(0.25).unwrap(),
            epoch,
            published: 0,
            k: 0,
        }
    }

    /// One mapper batch, returned as the delta the robot would publish.
    fn step(&mut self) -> Vec<u8> {
        self.k += 1;
        let v = self.grid.begin_change();
        // Spread out, but within one building (the station caps a map's extent).
        self.grid.set_in_batch(
            CellIndex::new((self.k * 7) % 30_000, -self.k),
            -10 * (self.k as i16 % 20),
            v,
        );
        self.grid
            .set_in_batch(CellIndex::new((self.k * 50) % 30_000, 3), 40, v);
        let d = self.grid.changes_since(self.published);
        self.published = self.grid.version();
        encode(&MapUpdate::from_delta(self.epoch, 250, &d)).unwrap()
    }

    fn snapshot(&self) -> Vec<u8> {
        encode(&MapUpdate::from_delta(
            self.epoch,
            250,
            &self.grid.snapshot(),
        ))
        .unwrap()
    }
}

fn info(id: &str, epoch: u64, onboard: bool) -> Vec<u8> {
    encode(&RobotInfo {
        robot_id: id.into(),
        name: format!("robot {id}"),
        simulated: true,
        epoch,
        onboard_mapper: onboard,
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
        mapper: Some(MapperConfig::default()),
        software: "test".into(),
    })
    .unwrap()
}

fn scan(epoch: u64, seq: u64, x: f64) -> Vec<u8> {
    encode(&ScanMsg {
        epoch,
        seq,
        timestamp: seq as f64,
        angle_min: -0.5,
        angle_increment: 0.5,
        ranges: vec![1.0, 1.5, 2.0],
        sensor_pose_in_map: Pose2::new(x, 0.0, 0.0),
        odom_pose: None,
    })
    .unwrap()
}

fn snapshot_query(actions: &[Action]) -> Option<QueryId> {
    actions.iter().find_map(|a| match a {
        Action::QuerySnapshot { query, .. } => Some(*query),
        _ => None,
    })
}

fn mirror<'a>(st: &'a StationState, id: &str) -> &'a BeliefGrid {
    st.robot(id)
        .unwrap()
        .current_layer(LayerKind::Onboard)
        .unwrap()
        .grid()
}

#[test]
fn deltas_in_sequence_mirror_cell_exact() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let mut robot = FakeRobot::new(11);
    for _ in 0..20 {
        let a = st.on_sample("r1", Stream::MapDelta, &robot.step(), now);
        assert!(a.is_empty(), "{a:?}");
    }
    assert_eq!(mirror(&st, "r1").first_difference(&robot.grid), None);
    assert_eq!(mirror(&st, "r1").version(), robot.grid.version());
    let h = &st.robot("r1").unwrap().health;
    assert_eq!(
        (h.deltas_applied, h.resyncs, h.snapshots_applied),
        (20, 0, 0)
    );
}

#[test]
fn a_gap_queries_the_snapshot_and_replays_buffered_deltas() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let mut robot = FakeRobot::new(5);
    st.on_sample("r", Stream::MapDelta, &robot.step(), now);
    robot.step(); // lost on the way
    let a = st.on_sample("r", Stream::MapDelta, &robot.step(), now);
    let q = snapshot_query(&a).expect("a gap must query the snapshot");
    assert!(st.robot("r").unwrap().is_resyncing());
    let snap = robot.snapshot();
    // Deltas keep coming while the query is out; they must not be lost.
    let late1 = robot.step();
    let late2 = robot.step();
    assert!(st.on_sample("r", Stream::MapDelta, &late1, now).is_empty());
    assert!(st.on_sample("r", Stream::MapDelta, &late2, now).is_empty());
    st.on_reply("r", Stream::MapSnapshot, q, &snap, now);
    assert!(st.robot("r").unwrap().is_synced());
    assert_eq!(mirror(&st, "r").first_difference(&robot.grid), None);
    assert_eq!(mirror(&st, "r").version(), robot.grid.version());
    assert_eq!(st.robot("r").unwrap().health.resyncs, 1);
}

#[test]
fn stale_answers_and_duplicates_are_ignored() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let mut robot = FakeRobot::new(5);
    st.on_sample("r", Stream::MapDelta, &robot.step(), now);
    let second = robot.step();
    st.on_sample("r", Stream::MapDelta, &second, now);
    let a = st.on_presence("r", true, now);
    let q = snapshot_query(&a).unwrap();
    let old_snap = robot.snapshot();
    st.on_reply("r", Stream::MapSnapshot, q, &old_snap, now);
    for _ in 0..3 {
        st.on_sample("r", Stream::MapDelta, &robot.step(), now);
    }
    // A duplicate of an applied delta, and a second answer to the same (finished) query.
    assert!(st.on_sample("r", Stream::MapDelta, &second, now).is_empty());
    st.on_reply("r", Stream::MapSnapshot, q, &old_snap, now);
    assert_eq!(mirror(&st, "r").first_difference(&robot.grid), None);
    assert_eq!(st.robot("r").unwrap().health.stale_deltas, 1);
    assert_eq!(st.robot("r").unwrap().layers().len(), 1);
}

#[test]
fn a_first_delta_overtaken_by_the_snapshot_is_stale_not_a_reset() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let mut robot = FakeRobot::new(3);
    let first = robot.step();
    let q = snapshot_query(&st.on_presence("r", true, now)).unwrap();
    robot.step();
    st.on_reply("r", Stream::MapSnapshot, q, &robot.snapshot(), now);
    assert!(st.on_sample("r", Stream::MapDelta, &first, now).is_empty());
    let r = st.robot("r").unwrap();
    assert_eq!(r.layers().len(), 1);
    assert_eq!(r.health.stale_deltas, 1);
    assert_eq!(mirror(&st, "r").first_difference(&robot.grid), None);
}

fn info_query(actions: &[Action]) -> Option<QueryId> {
    actions.iter().find_map(|a| match a {
        Action::QueryInfo { query, .. } => Some(*query),
        _ => None,
    })
}

/// The robot answers the station's info query (one Zenoh session, `replier`).
fn answer_info(
    st: &mut StationState,
    id: &str,
    q: QueryId,
    replier: &str,
    epoch: u64,
) -> Vec<Action> {
    let now = Instant::now();
    let mut a = st.on_reply_from(
        id,
        Stream::Info,
        q,
        Some(replier.into()),
        &info(id, epoch, true),
        now,
    );
    a.extend(st.on_query_done(id, Stream::Info, q, now));
    a
}

#[test]
fn a_new_epoch_keeps_the_old_map_as_a_layer() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let mut run1 = FakeRobot::new(100);
    for _ in 0..5 {
        st.on_sample("r", Stream::MapDelta, &run1.step(), now);
    }
    // Restart: fresh map, new epoch; its token appears, its info says the new epoch. The station
    // joins mid-run (first delta lost).
    let mut run2 = FakeRobot::new(200);
    run2.step();
    let a = st.on_presence("r", true, now);
    let qi = info_query(&a).expect("presence asks who it is");
    let q = snapshot_query(&a).expect("presence resyncs");
    // Its deltas may come first: not used until its own info confirms the epoch.
    assert!(
        st.on_sample("r", Stream::MapDelta, &run2.step(), now)
            .is_empty()
    );
    assert_eq!(st.robot("r").unwrap().current_epoch(), Some(100));
    answer_info(&mut st, "r", qi, "session-2", 200);
    assert_eq!(st.robot("r").unwrap().current_epoch(), Some(200));
    st.on_reply("r", Stream::MapSnapshot, q, &run2.snapshot(), now);
    let r = st.robot("r").unwrap();
    assert_eq!(r.layers().len(), 2);
    assert_eq!(r.current_epoch(), Some(200));
    let old = &r.layers()[0];
    assert!(!old.is_live());
    assert_eq!(old.epoch(), 100);
    assert_eq!(
        old.grid().first_difference(&run1.grid),
        None,
        "old epoch's map kept intact"
    );
    assert_eq!(mirror(&st, "r").first_difference(&run2.grid), None);
    // Stragglers of the old epoch change nothing.
    run1.step();
    st.on_sample("r", Stream::MapDelta, &run1.step(), now);
    assert_ne!(
        st.robot("r").unwrap().layers()[0].grid().version(),
        run1.grid.version()
    );
}

#[test]
fn a_map_reset_without_new_epoch_is_detected_and_kept() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let mut run1 = FakeRobot::new(7);
    for _ in 0..10 {
        st.on_sample("r", Stream::MapDelta, &run1.step(), now);
    }
    st.on_presence("r", true, now);
    let q = snapshot_query(&st.tick(now + Duration::from_secs(3))).unwrap();
    st.on_reply("r", Stream::MapSnapshot, q, &run1.snapshot(), now);
    st.on_presence("r", false, now);
    // Same epoch, map started over: presence comes back, the snapshot is behind the mirror.
    let mut run2 = FakeRobot::new(7);
    run2.k = 1000;
    run2.step();
    let q = snapshot_query(&st.on_presence("r", true, now)).unwrap();
    st.on_reply("r", Stream::MapSnapshot, q, &run2.snapshot(), now);
    let r = st.robot("r").unwrap();
    assert_eq!(r.layers().len(), 2);
    assert!(r.layers()[0].name().contains("before reset"));
    assert_eq!(r.layers()[0].grid().first_difference(&run1.grid), None);
    assert_eq!(mirror(&st, "r").first_difference(&run2.grid), None);

    // Without a presence change: a restarted map's first delta (from an empty grid) that is newer
    // than the mirror shows it at once (its link came up after 15 scans).
    for _ in 0..9 {
        st.on_sample("r", Stream::MapDelta, &run2.step(), now);
    }
    assert_eq!(mirror(&st, "r").first_difference(&run2.grid), None);
    let mut run3 = FakeRobot::new(7);
    run3.k = 5000;
    for _ in 0..14 {
        run3.step();
    }
    run3.published = 0;
    assert!(
        st.on_sample("r", Stream::MapDelta, &run3.step(), now)
            .is_empty()
    );
    assert_eq!(st.robot("r").unwrap().layers().len(), 3);
    assert_eq!(
        st.robot("r").unwrap().layers()[1]
            .grid()
            .first_difference(&run2.grid),
        None
    );
    for _ in 0..11 {
        st.on_sample("r", Stream::MapDelta, &run3.step(), now);
    }
    assert_eq!(mirror(&st, "r").first_difference(&run3.grid), None);

    // And if that first delta is lost: stale deltas in a row trigger a resync.
    let mut run4 = FakeRobot::new(7);
    run4.k = 9000;
    run4.step();
    let mut asked = None;
    for _ in 0..3 {
        asked = asked.or(snapshot_query(&st.on_sample(
            "r",
            Stream::MapDelta,
            &run4.step(),
            now,
        )));
    }
    let q = asked.expect("three stale deltas → resync");
    st.on_reply("r", Stream::MapSnapshot, q, &run4.snapshot(), now);
    assert_eq!(mirror(&st, "r").first_difference(&run4.grid), None);
    assert_eq!(st.robot("r").unwrap().layers().len(), 4);
}

#[test]
fn malformed_payloads_are_counted_and_change_nothing() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let mut robot = FakeRobot::new(1);
    st.on_sample("r", Stream::MapDelta, &robot.step(), now);
    let before = mirror(&st, "r").clone();
    let mut bad_version = robot.step();
    bad_version[0] = 2;
    let mut cut = robot.step();
    cut.truncate(cut.len() / 2);
    let bad: Vec<(Stream, Vec<u8>)> = vec![
        (Stream::MapDelta, vec![]),
        (Stream::MapDelta, bad_version),
        (Stream::MapDelta, cut),
        (Stream::MapDelta, vec![1, 0xff, 0xff, 0xff, 0xff, 0x0f]),
        (Stream::Pose, vec![1; 4000]),
        (Stream::Scan, b"random garbage".to_vec()),
        (Stream::Info, info("someone-else", 1, true)),
        (
            Stream::Pose,
            encode(&PoseMsg {
                epoch: 1,
                timestamp: 0.0,
                sensor_pose_in_map: Pose2::new(0.0, f64::NAN, 0.0),
            })
            .unwrap(),
        ),
    ];
    let n = bad.len() as u64;
    for (stream, bytes) in bad {
        st.on_sample("r", stream, &bytes, now);
    }
    let r = st.robot("r").unwrap();
    assert_eq!(r.health.decode_errors, n);
    assert!(
        r.health
            .last_error
            .as_deref()
            .unwrap()
            .contains("rescue/r/pose")
    );
    assert_eq!(mirror(&st, "r").first_difference(&before), None);
    assert_eq!(mirror(&st, "r").version(), before.version());
    assert!(r.current_path().is_none_or(|p| p.is_empty()));
}

#[test]
fn scans_only_robots_get_the_fallback_mapper_and_a_path() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    // Scans before the info are held, then mapped once the info says "no onboard mapper".
    st.on_sample("s", Stream::Scan, &scan(3, 0, 0.0), now);
    st.on_sample("s", Stream::Scan, &scan(3, 1, 0.1), now);
    assert!(st.robot("s").unwrap().layers().is_empty());
    st.on_sample("s", Stream::Info, &info("s", 3, false), now);
    st.on_sample("s", Stream::Scan, &scan(3, 2, 0.2), now);
    let r = st.robot("s").unwrap();
    let l = r
        .current_layer(LayerKind::Fallback)
        .expect("fallback layer");
    assert_eq!(l.fallback_mapper().unwrap().scans(), 3);
    assert!(l.grid().census().free > 0);
    assert_eq!(r.current_path().unwrap().len(), 3);
    assert!(r.current_layer(LayerKind::Onboard).is_none());

    // An onboard robot under Auto: its early scans are dropped once it says it maps itself.
    st.on_sample("o", Stream::Scan, &scan(4, 0, 0.0), now);
    st.on_sample("o", Stream::Info, &info("o", 4, true), now);
    st.on_sample("o", Stream::Scan, &scan(4, 1, 0.0), now);
    assert!(
        st.robot("o")
            .unwrap()
            .current_layer(LayerKind::Fallback)
            .is_none()
    );

    // With Always, every robot's scans are mapped.
    let mut st = StationState::new(StationConfig {
        fallback: FallbackPolicy::Always,
        ..StationConfig::default()
    });
    st.on_sample("o", Stream::Info, &info("o", 4, true), now);
    st.on_sample("o", Stream::Scan, &scan(4, 1, 0.0), now);
    assert!(
        st.robot("o")
            .unwrap()
            .current_layer(LayerKind::Fallback)
            .is_some()
    );
}

#[test]
fn path_replies_merge_with_live_poses() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let a = st.on_presence("r", true, now);
    let q = a
        .iter()
        .find_map(|a| match a {
            Action::QueryPath { query, .. } => Some(*query),
            _ => None,
        })
        .unwrap();
    let pose = |t: f64| {
        encode(&PoseMsg {
            epoch: 9,
            timestamp: t,
            sensor_pose_in_map: Pose2::new(t, 0.0, 0.0),
        })
        .unwrap()
    };
    // Live poses 5 and 6 arrive before the reply covering 0..=5.
    st.on_sample("r", Stream::Pose, &pose(5.0), now);
    st.on_sample("r", Stream::Pose, &pose(6.0), now);
    let reply = encode(&PathMsg {
        epoch: 9,
        poses: (0..=5)
            .map(|k| TimedPose {
                timestamp: f64::from(k),
                pose: Pose2::new(f64::from(k), 0.0, 0.0),
            })
            .collect(),
    })
    .unwrap();
    st.on_reply("r", Stream::Path, q, &reply, now);
    let ts: Vec<f64> = st
        .robot("r")
        .unwrap()
        .current_path()
        .unwrap()
        .poses()
        .iter()
        .map(|p| p.timestamp)
        .collect();
    assert_eq!(ts, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
}

#[test]
fn unanswered_snapshot_queries_are_repeated_while_the_robot_is_there() {
    let t0 = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let q1 = snapshot_query(&st.on_presence("r", true, t0)).unwrap();
    assert!(st.tick(t0 + Duration::from_millis(500)).is_empty());
    let q2 = snapshot_query(&st.tick(t0 + Duration::from_secs(3))).unwrap();
    assert_ne!(q1, q2);
    // The answer to the first query no longer counts.
    let robot = FakeRobot::new(1);
    st.on_reply("r", Stream::MapSnapshot, q1, &robot.snapshot(), t0);
    assert!(st.robot("r").unwrap().is_resyncing());
    st.on_reply("r", Stream::MapSnapshot, q2, &robot.snapshot(), t0);
    assert!(st.robot("r").unwrap().is_synced());
    // Gone: no more queries.
    st.on_presence("r", false, t0);
    assert!(st.tick(t0 + Duration::from_secs(60)).is_empty());
}

#[test]
fn robots_are_kept_apart() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let mut a = FakeRobot::new(1);
    let mut b = FakeRobot::new(1);
    b.k = 300;
    for _ in 0..4 {
        st.on_sample("a", Stream::MapDelta, &a.step(), now);
        st.on_sample("b", Stream::MapDelta, &b.step(), now);
    }
    assert_eq!(mirror(&st, "a").first_difference(&a.grid), None);
    assert_eq!(mirror(&st, "b").first_difference(&b.grid), None);
    assert!(a.grid.first_difference(&b.grid).is_some());
    let records = st.robot_records();
    assert_eq!(records.len(), 2);
    assert_eq!(
        records[0].layers[0]
            .grid
            .decode()
            .unwrap()
            .first_difference(&a.grid),
        None
    );
}

#[test]
fn decoded_messages_from_another_transport_feed_the_same_rules() {
    // What a ROS 2 bridge would do: hand over decoded messages for a robot never seen before.
    let now = Instant::now();
    let mut st = StationState::new(StationConfig {
        fallback: FallbackPolicy::Always,
        ..StationConfig::default()
    });
    let s: ScanMsg = protocol::decode(Stream::Scan, &scan(8, 0, 0.5)).unwrap();
    assert!(st.on_scan("ros_bot", s, now).is_empty());
    let mut robot = FakeRobot::new(8);
    let u: MapUpdate = protocol::decode(Stream::MapDelta, &robot.step()).unwrap();
    st.on_delta("ros_bot", u, now);
    let r = st.robot("ros_bot").unwrap();
    assert!(r.current_layer(LayerKind::Fallback).is_some());
    assert_eq!(
        r.current_layer(LayerKind::Onboard)
            .unwrap()
            .grid()
            .first_difference(&robot.grid),
        None
    );
}

// The defences that hold without keys. Each of these failed on the code before them.

/// A robot mapping in epoch 100, with its token and info: what an attacker tries to detach.
fn established(st: &mut StationState, robot: &mut FakeRobot, now: Instant) {
    let a = st.on_presence("r", true, now);
    let qi = info_query(&a).unwrap();
    let qs = snapshot_query(&a).unwrap();
    answer_info(st, "r", qi, "robot-session", robot.epoch);
    st.on_reply("r", Stream::MapSnapshot, qs, &robot.snapshot(), now);
    for _ in 0..3 {
        st.on_sample("r", Stream::MapDelta, &robot.step(), now);
    }
    assert_eq!(mirror(st, "r").first_difference(&robot.grid), None);
}

#[test]
fn one_stray_message_of_a_new_epoch_cannot_detach_a_robot() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let mut robot = FakeRobot::new(100);
    established(&mut st, &mut robot, now);
    // One pose, one scan, one delta and one info, each claiming a new epoch.
    let stray_pose = encode(&PoseMsg {
        epoch: 999,
        timestamp: 1.0,
        sensor_pose_in_map: Pose2::new(50.0, 50.0, 0.0),
    })
    .unwrap();
    let mut impostor = FakeRobot::new(999);
    let later = now + Duration::from_secs(5);
    let mut asked = Vec::new();
    for (stream, bytes) in [
        (Stream::Pose, stray_pose),
        (Stream::Scan, scan(999, 0, 50.0)),
        (Stream::MapDelta, impostor.step()),
        (Stream::Info, info("r", 999, true)),
    ] {
        asked.extend(st.on_sample("r", stream, &bytes, later));
    }
    let r = st.robot("r").unwrap();
    assert_eq!(
        r.current_epoch(),
        Some(100),
        "the stray epoch was not adopted"
    );
    assert_eq!(r.unconfirmed_epoch(), Some(999));
    assert_eq!(r.health.refused.unconfirmed_epoch, 4);
    // The station asks the robot; its own answer says epoch 100: the strays were strays.
    let qi = info_query(&asked).expect("an unconfirmed epoch asks the robot");
    answer_info(&mut st, "r", qi, "robot-session", 100);
    assert_eq!(st.robot("r").unwrap().unconfirmed_epoch(), None);
    // The robot goes on mapping, unaffected.
    for _ in 0..5 {
        assert!(
            st.on_sample("r", Stream::MapDelta, &robot.step(), later)
                .is_empty()
        );
    }
    let r = st.robot("r").unwrap();
    assert_eq!(r.layers().len(), 1);
    assert!(r.current_layer(LayerKind::Onboard).unwrap().is_live());
    assert_eq!(mirror(&st, "r").first_difference(&robot.grid), None);
    assert_eq!(r.health.resyncs, 1, "only the join");
    assert!(
        r.current_path()
            .is_none_or(|p| p.poses().iter().all(|q| q.pose.x < 10.0))
    );
}

#[test]
fn two_robots_claiming_one_id_are_a_conflict_not_a_flapping_map() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let mut first = FakeRobot::new(100);
    established(&mut st, &mut first, now);
    // A second robot started with the same --robot-id (its own epoch) joins the link later (past
    // the info-query rate limit of the first robot's join).
    let join = now + Duration::from_secs(3);
    let mut second = FakeRobot::new(200);
    second.k = 500;
    let mut actions = Vec::new();
    for _ in 0..4 {
        actions.extend(st.on_sample("r", Stream::MapDelta, &second.step(), join));
        actions.extend(st.on_sample("r", Stream::MapDelta, &first.step(), join));
    }
    let qi = info_query(&actions).expect("the unknown epoch asks who is there");
    st.on_reply_from(
        "r",
        Stream::Info,
        qi,
        Some("s1".into()),
        &info("r", 100, true),
        join,
    );
    st.on_reply_from(
        "r",
        Stream::Info,
        qi,
        Some("s2".into()),
        &info("r", 200, true),
        join,
    );
    let r = st.robot("r").unwrap();
    let c = r.conflict().expect("shown as a conflict");
    assert_eq!((c.claimants, c.epochs.clone()), (2, vec![100, 200]));
    // The map the station had goes on, cell for cell; nothing flips to the other robot.
    for _ in 0..3 {
        st.on_sample("r", Stream::MapDelta, &second.step(), join);
        st.on_sample("r", Stream::MapDelta, &first.step(), join);
    }
    let r = st.robot("r").unwrap();
    assert_eq!(r.current_epoch(), Some(100));
    assert_eq!(r.layers().len(), 1);
    assert_eq!(mirror(&st, "r").first_difference(&first.grid), None);
    // The conflict ends when only one answers again.
    let a = st.tick(join + Duration::from_secs(10));
    let qi = info_query(&a).expect("a conflict is re-checked");
    answer_info(&mut st, "r", qi, "s1", 100);
    assert!(st.robot("r").unwrap().conflict().is_none());

    // Two claimants in one epoch cannot be told apart: their map data is not used at all.
    let mut st = StationState::new(StationConfig::default());
    let mut a1 = FakeRobot::new(7);
    established(&mut st, &mut a1, now);
    let q = info_query(&st.tick(now + Duration::from_secs(60)))
        .or_else(|| {
            let a = st.on_sample(
                "r",
                Stream::Info,
                &{
                    let mut i: RobotInfo =
                        protocol::decode(Stream::Info, &info("r", 7, true)).unwrap();
                    i.name = "twin".into();
                    encode(&i).unwrap()
                },
                now + Duration::from_secs(60),
            );
            info_query(&a)
        })
        .expect("a changed info asks");
    st.on_reply_from(
        "r",
        Stream::Info,
        q,
        Some("s1".into()),
        &info("r", 7, true),
        now,
    );
    st.on_reply_from(
        "r",
        Stream::Info,
        q,
        Some("s2".into()),
        &info("r", 7, true),
        now,
    );
    assert!(
        st.robot("r")
            .unwrap()
            .conflict()
            .unwrap()
            .indistinguishable()
    );
    let before = mirror(&st, "r").clone();
    let mut a2 = FakeRobot::new(7);
    a2.k = 900;
    st.on_sample("r", Stream::MapDelta, &a2.step(), now);
    st.on_sample("r", Stream::MapDelta, &a1.step(), now);
    assert_eq!(mirror(&st, "r").first_difference(&before), None);
    assert_eq!(st.robot("r").unwrap().health.refused.conflicting, 2);
}

#[test]
fn poses_stamped_far_in_the_future_are_refused_not_trusted() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let pose = |t: f64, x: f64| {
        encode(&PoseMsg {
            epoch: 3,
            timestamp: t,
            sensor_pose_in_map: Pose2::new(x, 0.0, 0.0),
        })
        .unwrap()
    };
    let t0 = 1.7e9;
    for k in 0..5u32 {
        st.on_sample(
            "r",
            Stream::Pose,
            &pose(t0 + f64::from(k), f64::from(k)),
            now + Duration::from_secs(k.into()),
        );
    }
    // One pose from the year 2100.
    st.on_sample(
        "r",
        Stream::Pose,
        &pose(4.1e9, 99.0),
        now + Duration::from_secs(5),
    );
    for k in 5..10u32 {
        st.on_sample(
            "r",
            Stream::Pose,
            &pose(t0 + f64::from(k), f64::from(k)),
            now + Duration::from_secs(k.into()),
        );
    }
    let r = st.robot("r").unwrap();
    let xs: Vec<f64> = r
        .current_path()
        .unwrap()
        .poses()
        .iter()
        .map(|p| p.pose.x)
        .collect();
    assert_eq!(
        xs,
        (0..10).map(f64::from).collect::<Vec<_>>(),
        "the path goes on"
    );
    assert_eq!(r.health.refused.future_stamps, 1);
    // The same goes for scans (which also feed a scans-only robot's path and map).
    st.on_sample("s", Stream::Scan, &scan(4, 0, 0.0), now);
    let mut far = ScanMsg {
        timestamp: 1.0e12,
        ..protocol::decode(Stream::Scan, &scan(4, 1, 0.1)).unwrap()
    };
    st.on_sample("s", Stream::Scan, &encode(&far).unwrap(), now);
    far.timestamp = 1.0;
    far.seq = 2;
    st.on_sample("s", Stream::Scan, &encode(&far).unwrap(), now);
    let s = st.robot("s").unwrap();
    assert_eq!(s.current_path().unwrap().len(), 2);
    assert_eq!(s.health.refused.future_stamps, 1);
}

#[test]
fn a_tile_flood_is_refused_and_counted() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig::default());
    let mut robot = FakeRobot::new(100);
    established(&mut st, &mut robot, now);
    let tiles_before = mirror(&st, "r").tile_count();
    // One delta of 16 384 far-apart tiles, one cell each (a few bytes per tile on the wire,
    // 8 KiB each once decoded: 128 MiB).
    let base = robot.grid.version();
    let flood = |n: usize, spacing: i32, base: u64| {
        let tiles: Vec<WireTile> = (0..n)
            .map(|k| {
                let k = k as i32;
                WireTile {
                    tx: (k % 128) * spacing,
                    ty: (k / 128) * spacing,
                    version: base + 1,
                    cells: TileCells::Patch(vec![0, 2]),
                }
            })
            .collect();
        MapUpdate {
            epoch: 100,
            base_version: base,
            version: base + 1,
            resolution: 0.25,
            max_belief: 250,
            tiles,
        }
    };
    let bytes = encode(&flood(16_384, 1000, base)).unwrap();
    assert!(bytes.len() < 200_000, "{} bytes", bytes.len());
    st.on_sample("r", Stream::MapDelta, &bytes, now);
    let r = st.robot("r").unwrap();
    assert_eq!(r.health.refused.tiles_per_message, 1);
    assert_eq!(mirror(&st, "r").tile_count(), tiles_before);
    // Within the per-message cap but far apart: the extent cap.
    st.on_sample(
        "r",
        Stream::MapDelta,
        &encode(&flood(1000, 1000, base)).unwrap(),
        now,
    );
    // Within both, repeated: the per-robot tile cap.
    let mut st2 = StationState::new(StationConfig {
        max_tiles_per_robot: 3000,
        ..StationConfig::default()
    });
    for round in 0..5 {
        let mut u = flood(1000, 1, round as u64);
        for t in &mut u.tiles {
            t.ty += round * 8;
        }
        st2.on_sample("q", Stream::MapDelta, &encode(&u).unwrap(), now);
    }
    let q = st2.robot("q").unwrap();
    assert!(
        q.current_layer(LayerKind::Onboard)
            .unwrap()
            .grid()
            .tile_count()
            <= 3000
    );
    assert!(q.health.refused.map_cap >= 1, "{:?}", q.health.refused);
    let r = st.robot("r").unwrap();
    assert_eq!(r.health.refused.map_cap, 1, "{:?}", r.health.refused);
    assert_eq!(mirror(&st, "r").tile_count(), tiles_before);
    // The robot itself maps on (after its resync).
    for _ in 0..3 {
        st.on_sample("r", Stream::MapDelta, &robot.step(), now);
    }
    assert!(st.robot("r").unwrap().health.decode_errors == 0);
}

#[test]
fn garbage_about_unknown_robots_creates_none_and_the_number_of_robots_is_capped() {
    let now = Instant::now();
    let mut st = StationState::new(StationConfig {
        max_robots: 3,
        ..StationConfig::default()
    });
    for k in 0..50u8 {
        st.on_sample("evil", Stream::Info, &[0xde, 0xad, k], now);
    }
    assert!(st.robot("evil").is_none());
    assert_eq!(st.unattributed_errors(), 50);
    for k in 0..10 {
        st.on_sample(&format!("r{k}"), Stream::Scan, &scan(1, 0, 0.0), now);
    }
    assert_eq!(st.robots().len(), 3);
    assert_eq!(st.robots_refused(), 7);
}
