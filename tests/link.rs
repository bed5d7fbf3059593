//! Link tests with real Zenoh sessions on loopback (explicit tcp/127.0.0.1 endpoints), the real
//! simulated robot and the real binary. One test binary for all of them, to limit link time.

mod common;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use rescue_station::link::protocol::{
    self, MapUpdate, PoseMsg, ScanMsg, Stream, TileCells, WireTile,
};
use rescue_station::link::{
    Endpoints, FallbackPolicy, LayerKind, LinkConfig, StationConfig, StationLink,
};
use rescue_station::mapping::geometry::Pose2;
use rescue_station::mapping::grid::BeliefGrid;
use rescue_station::mapping::mapper::{Mapper, MapperConfig};
use rescue_station::mapping::trajectory::Trajectory;
use rescue_station::record::{McapRecorder, read_scans};
use rescue_station::sim::{self, SimConfig, SimHandle};
use zenoh::Wait;

const ANY_PORT: &str = "tcp/127.0.0.1:0";

fn sim_config(id: &str, endpoints: Endpoints, seed: u64) -> SimConfig {
    SimConfig {
        robot_id: id.into(),
        name: format!("test robot {id}"),
        endpoints,
        time_scale: 8.0,
        seed,
        ..SimConfig::default()
    }
}

fn station(endpoints: Endpoints) -> StationLink {
    StationLink::start(LinkConfig {
        endpoints,
        ..LinkConfig::default()
    })
    .unwrap()
}

fn wait_for(timeout: Duration, cond: impl FnMut() -> bool) -> bool {
    common::wait_for(timeout, cond)
}

/// The robot's onboard grid and path while it is paused.
fn robot_map(sim: &SimHandle) -> (BeliefGrid, Trajectory) {
    sim.with_world(|w| (w.mapper().unwrap().grid().clone(), w.path().clone()))
        .unwrap()
}

/// Waits until the station's onboard mirror of `id` reaches `grid`'s version; returns its copy.
fn synced_mirror(st: &StationLink, id: &str, grid: &BeliefGrid) -> BeliefGrid {
    let version = grid.version();
    let ok = wait_for(Duration::from_secs(10), || {
        st.lock_state()
            .robot(id)
            .and_then(|r| r.current_layer(LayerKind::Onboard))
            .is_some_and(|l| l.version() == version)
    });
    let state = st.lock_state();
    let r = state
        .robot(id)
        .unwrap_or_else(|| panic!("robot {id} never heard"));
    assert!(
        ok,
        "mirror of {id} stuck: {:?}",
        r.health.summary(Instant::now())
    );
    r.current_layer(LayerKind::Onboard).unwrap().grid().clone()
}

fn assert_same_map(station: &BeliefGrid, robot: &BeliefGrid) {
    assert_eq!(
        station.first_difference(robot),
        None,
        "station and robot maps differ (cell, station, robot)"
    );
    assert!(
        robot.census().occupied > 20,
        "the robot mapped too little to compare: {:?}",
        robot.census()
    );
}

fn run_for(sim: &SimHandle, wall: Duration) {
    std::thread::sleep(wall);
    assert!(sim.pause(), "sim did not pause");
}

#[test]
fn sim_to_station_mirrors_the_map_cell_for_cell_and_the_path() {
    let (sim, st) = sim::spawn_loopback(
        sim_config("mirror", Endpoints::default(), 1),
        StationConfig::default(),
    )
    .unwrap();
    run_for(&sim, Duration::from_secs(3));
    let (grid, path) = robot_map(&sim);
    assert_same_map(&synced_mirror(&st, "mirror", &grid), &grid);
    assert!(wait_for(Duration::from_secs(5), || {
        st.lock_state()
            .robot("mirror")
            .unwrap()
            .current_path()
            .is_some_and(|p| p.len() == path.len())
    }));
    let state = st.lock_state();
    let r = state.robot("mirror").unwrap();
    assert_eq!(
        r.current_path().unwrap().poses(),
        path.poses(),
        "path differs"
    );
    assert_eq!(r.info().unwrap().sensor.beams, 91);
    assert!(r.health.present);
    assert_eq!(r.health.decode_errors, 0);
    let now = Instant::now();
    assert!(r.health.stream(Stream::MapDelta).unwrap().messages > 10);
    assert!(r.health.stream(Stream::Scan).unwrap().age(now).unwrap() < Duration::from_secs(2));
}

#[test]
fn a_late_joining_station_gets_the_whole_map_and_path() {
    let sim = sim::spawn(sim_config("late", Endpoints::listen(ANY_PORT), 2)).unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let st = station(Endpoints::connect(sim.locators()[0].clone()));
    run_for(&sim, Duration::from_secs(1));
    let (grid, path) = robot_map(&sim);
    assert_same_map(&synced_mirror(&st, "late", &grid), &grid);
    assert!(wait_for(Duration::from_secs(5), || {
        st.lock_state()
            .robot("late")
            .unwrap()
            .current_path()
            .is_some_and(|p| p.len() == path.len())
    }));
    assert_eq!(
        st.lock_state()
            .robot("late")
            .unwrap()
            .current_path()
            .unwrap()
            .poses(),
        path.poses()
    );
    assert!(
        path.len() > 30,
        "the path was mostly before the join: {}",
        path.len()
    );
    assert!(
        st.lock_state()
            .robot("late")
            .unwrap()
            .health
            .snapshots_applied
            >= 1
    );
}

#[test]
fn restarts_resync_cell_exact_and_keep_the_previous_epoch() {
    let st = station(Endpoints::listen(ANY_PORT));
    let ep = st.locators()[0].clone();
    let config = SimConfig {
        epoch: Some(42),
        ..sim_config("phoenix", Endpoints::connect(ep.clone()), 3)
    };
    let sim = sim::spawn(config.clone()).unwrap();
    run_for(&sim, Duration::from_secs(2));
    let (grid, _) = robot_map(&sim);
    assert_same_map(&synced_mirror(&st, "phoenix", &grid), &grid);
    // Killed mid-run.
    sim.resume();
    std::thread::sleep(Duration::from_millis(500));
    let world = sim.stop().unwrap();
    assert!(wait_for(Duration::from_secs(5), || !st
        .lock_state()
        .robot("phoenix")
        .unwrap()
        .health
        .present));

    // Same epoch: the robot comes back with its map (versions continue, the station missed some).
    let sim = sim::spawn_resumed(config.clone(), world, 42).unwrap();
    run_for(&sim, Duration::from_secs(2));
    let (grid, _) = robot_map(&sim);
    assert_same_map(&synced_mirror(&st, "phoenix", &grid), &grid);
    {
        let state = st.lock_state();
        let r = state.robot("phoenix").unwrap();
        assert_eq!(r.layers().len(), 1, "same epoch: one map");
        assert!(
            r.health.resyncs >= 2,
            "join + reconnect: {}",
            r.health.resyncs
        );
        assert_eq!(r.health.presence_changes, 3);
    }
    let old = sim.stop().unwrap().mapper().unwrap().grid().clone();

    // New epoch (fresh map): a new layer; the previous epoch's map stays as it was.
    let sim = sim::spawn(SimConfig {
        epoch: Some(43),
        ..config
    })
    .unwrap();
    run_for(&sim, Duration::from_secs(2));
    let (grid, _) = robot_map(&sim);
    assert_same_map(&synced_mirror(&st, "phoenix", &grid), &grid);
    let state = st.lock_state();
    let r = state.robot("phoenix").unwrap();
    assert_eq!(r.layers().len(), 2);
    assert_eq!(r.current_epoch(), Some(43));
    let kept = &r.layers()[0];
    assert!(!kept.is_live());
    assert_eq!(kept.epoch(), 42);
    assert_eq!(
        kept.grid().first_difference(&old),
        None,
        "previous epoch's map changed"
    );
    assert_eq!(r.tracks().len(), 2);
}

/// A peer that publishes whatever bytes it is told to.
fn raw_session(connect: &str) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    c.insert_json5("listen/endpoints", "[]").unwrap();
    c.insert_json5("connect/endpoints", &format!("[\"{connect}\"]"))
        .unwrap();
    zenoh::open(c).wait().unwrap()
}

#[test]
fn malformed_payloads_are_counted_and_ignored_and_the_map_survives() {
    let st = station(Endpoints::listen(ANY_PORT));
    let ep = st.locators()[0].clone();
    let sim = sim::spawn(SimConfig {
        epoch: Some(7),
        ..sim_config("target", Endpoints::connect(ep.clone()), 4)
    })
    .unwrap();
    std::thread::sleep(Duration::from_secs(1));
    let evil = raw_session(&ep);
    let mut x: u32 = 12345;
    let random: Vec<u8> = (0..300)
        .map(|_| {
            x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
            (x >> 16) as u8
        })
        .collect();
    let mut wrong_version = protocol::encode(&PoseMsg {
        epoch: 7,
        timestamp: 1.0,
        sensor_pose_in_map: Pose2::default(),
    })
    .unwrap();
    wrong_version[0] = 99;
    let out_of_range = protocol::encode(&MapUpdate {
        epoch: 7,
        base_version: 1,
        version: 2,
        resolution: 0.25,
        max_belief: 250,
        tiles: vec![WireTile {
            tx: i32::MAX,
            ty: 0,
            version: 2,
            cells: TileCells::Rle(vec![0, 16, 0, 0]),
        }],
    })
    .unwrap();
    let nan_pose = protocol::encode(&PoseMsg {
        epoch: 7,
        timestamp: 5.0,
        sensor_pose_in_map: Pose2::new(f64::NAN, 1.0, 0.0),
    })
    .unwrap();
    let nan_scan = protocol::encode(&ScanMsg {
        epoch: 7,
        seq: 1,
        timestamp: 5.0,
        angle_min: -1.0,
        angle_increment: 0.1,
        ranges: vec![1.0; 20],
        sensor_pose_in_map: Pose2::new(0.0, f64::INFINITY, 0.0),
        odom_pose: None,
    })
    .unwrap();
    // A length prefix claiming ~2^62 beams, and a frame over the stream's size limit.
    let mut absurd_len = vec![protocol::PROTOCOL_VERSION, 7, 1];
    absurd_len.extend_from_slice(&[0; 24]);
    absurd_len.extend_from_slice(&[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x3f]);
    let oversized = vec![protocol::PROTOCOL_VERSION; 100_000];
    let bad: Vec<(&str, Vec<u8>)> = vec![
        ("map/delta", random.clone()),
        ("map/delta", out_of_range),
        ("map/delta", vec![]),
        ("pose", wrong_version),
        ("pose", nan_pose),
        ("scan", nan_scan),
        ("scan", absurd_len),
        ("scan", oversized),
        ("info", random.clone()),
        ("odom", random),
    ];
    let n = bad.len() as u64;
    let publish = |key: String, bytes: Vec<u8>| {
        let p = evil
            .declare_publisher(key)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .unwrap();
        // Only once the station's subscription is known here does a put reach it.
        assert!(wait_for(Duration::from_secs(5), || p
            .matching_status()
            .wait()
            .unwrap()
            .matching()));
        p.put(bytes).wait().unwrap();
    };
    for (suffix, bytes) in &bad {
        publish(format!("rescue/target/{suffix}"), bytes.clone());
    }
    publish("rescue/target/no-such-stream".into(), vec![1u8, 2, 3]);
    assert!(wait_for(Duration::from_secs(5), || {
        st.lock_state()
            .robot("target")
            .is_some_and(|r| r.health.decode_errors >= n)
    }));
    run_for(&sim, Duration::from_secs(1));
    let (grid, path) = robot_map(&sim);
    assert_same_map(&synced_mirror(&st, "target", &grid), &grid);
    let state = st.lock_state();
    let r = state.robot("target").unwrap();
    assert_eq!(
        r.health.decode_errors,
        n,
        "{:?}",
        r.health.summary(Instant::now())
    );
    assert!(
        r.current_path()
            .unwrap()
            .poses()
            .iter()
            .all(|p| p.pose.is_finite())
    );
    assert!(r.current_path().unwrap().len() <= path.len());
    assert_eq!(
        r.info().unwrap().name,
        "test robot target",
        "garbage info replaced the real one"
    );
    assert_eq!(state.unattributed_errors(), 1);
}

#[test]
fn two_sims_are_two_robots_with_separate_maps() {
    let st = station(Endpoints::listen(ANY_PORT));
    let ep = st.locators()[0].clone();
    let a = sim::spawn(sim_config("alpha", Endpoints::connect(ep.clone()), 10)).unwrap();
    let b = sim::spawn(SimConfig {
        pilot: sim::PilotKind::Wander,
        ..sim_config("bravo", Endpoints::connect(ep), 11)
    })
    .unwrap();
    std::thread::sleep(Duration::from_secs(3));
    assert!(a.pause() && b.pause());
    let (ga, _) = robot_map(&a);
    let (gb, _) = robot_map(&b);
    assert_same_map(&synced_mirror(&st, "alpha", &ga), &ga);
    assert_same_map(&synced_mirror(&st, "bravo", &gb), &gb);
    assert!(ga.first_difference(&gb).is_some());
    let state = st.lock_state();
    assert_eq!(state.robots().len(), 2);
    for r in state.robots().values() {
        assert_eq!(r.layers().len(), 1);
        assert!(r.current_path().is_some_and(|p| p.len() > 10));
    }
}

#[test]
fn scans_only_robots_are_mapped_by_the_station() {
    let sim = sim::spawn(SimConfig {
        scans_only: true,
        ..sim_config("blind", Endpoints::listen(ANY_PORT), 5)
    })
    .unwrap();
    let st = station(Endpoints::connect(sim.locators()[0].clone()));
    run_for(&sim, Duration::from_secs(3));
    let scans = sim.status().scans;
    assert!(wait_for(Duration::from_secs(5), || {
        st.lock_state()
            .robot("blind")
            .and_then(|r| r.current_layer(LayerKind::Fallback))
            .and_then(|l| l.fallback_mapper())
            .is_some_and(|m| m.scans() * 10 >= scans * 8)
    }));
    let state = st.lock_state();
    let r = state.robot("blind").unwrap();
    assert!(r.current_layer(LayerKind::Onboard).is_none());
    assert!(
        !r.is_resyncing(),
        "a scans-only robot has no snapshot to wait for"
    );
    let l = r.current_layer(LayerKind::Fallback).unwrap();
    assert!(l.grid().census().occupied > 20);
    assert!(r.current_path().is_some_and(|p| p.len() > 10));
    assert!(r.last_odom().is_some());
}

#[test]
fn a_recording_remaps_to_the_robots_own_map() {
    let st = StationLink::start(LinkConfig {
        endpoints: Endpoints::listen(ANY_PORT),
        station: StationConfig {
            fallback: FallbackPolicy::Never,
            ..StationConfig::default()
        },
        ..LinkConfig::default()
    })
    .unwrap();
    let tap = st.tap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run.mcap");
    let writer = {
        let out = out.clone();
        std::thread::spawn(move || {
            let mut rec = McapRecorder::create(&out).unwrap();
            while let Ok(m) = tap.recv() {
                rec.write(&m).unwrap();
            }
            rec.finish().unwrap()
        })
    };
    let sim = sim::spawn(SimConfig {
        wait_for_station: Some(Duration::from_secs(5)),
        ..sim_config("rec", Endpoints::connect(st.locators()[0].clone()), 6)
    })
    .unwrap();
    run_for(&sim, Duration::from_secs(3));
    let (grid, _) = robot_map(&sim);
    synced_mirror(&st, "rec", &grid);
    let scans = sim.status().scans;
    st.stop();
    let stats = writer.join().unwrap();
    assert!(stats.per_topic.contains_key("rescue/rec/map/delta"));
    let rec = read_scans(&out, None).unwrap();
    assert_eq!(rec.robot, "rec");
    let (_, path) = robot_map(&sim);
    let missing: Vec<usize> = path
        .poses()
        .iter()
        .enumerate()
        .filter(|(_, p)| !rec.scans.iter().any(|s| s.timestamp == p.timestamp))
        .map(|(k, _)| k)
        .collect();
    assert_eq!(
        rec.scans.len() as u64,
        scans,
        "scans lost on loopback: {missing:?} of {}",
        path.len()
    );
    let mut m = Mapper::new(MapperConfig::default()).unwrap();
    for s in &rec.scans {
        m.insert_scan(s);
    }
    assert_same_map(m.grid(), &grid);
}

// ---- the binary ----

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rescue-station"));
    c.env("RUST_LOG", "info,zenoh=warn").stdin(Stdio::null());
    c
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

struct Kill(Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn_sim(args: &[&str], log: &Path) -> Kill {
    let log = std::fs::File::create(log).unwrap();
    Kill(
        bin()
            .arg("sim")
            .args(args)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap(),
    )
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
    )
    .unwrap()
}

#[test]
fn cli_sim_map_connect_record_and_remap() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let _sim = spawn_sim(
        &[
            "--robot-id",
            "cli",
            "--listen",
            &ep,
            "--time-scale",
            "8",
            "--seconds",
            "600",
        ],
        &d.join("sim.log"),
    );
    let live = bin()
        .args(["map", "--connect", &ep, "--seconds", "4"])
        .arg("--png")
        .arg(d.join("live.png"))
        .arg("--stats-json")
        .arg(d.join("live.json"))
        .arg("--map-yaml")
        .arg(d.join("live.yaml"))
        .output()
        .unwrap();
    assert!(
        live.status.success(),
        "{}",
        String::from_utf8_lossy(&live.stderr)
    );
    let s = json(&d.join("live.json"));
    assert_eq!(s["robot"], "cli");
    assert_eq!(s["layer_kind"], "onboard");
    assert!(s["cells_occupied"].as_u64().unwrap() > 20, "{s}");
    assert!(s["path_poses"].as_u64().unwrap() > 10);
    assert_eq!(s["link"]["decode_errors"], 0);
    assert!(d.join("live.png").exists() && d.join("live.pgm").exists());

    // The station's fallback map of the same robot, scan-matched live.
    let matched = bin()
        .args(["map", "--connect", &ep, "--seconds", "3", "--fallback"])
        .args(["--pose-correction", "scan-match"])
        .arg("--stats-json")
        .arg(d.join("matched.json"))
        .arg("--png")
        .arg(d.join("matched.png"))
        .output()
        .unwrap();
    assert!(
        matched.status.success(),
        "{}",
        String::from_utf8_lossy(&matched.stderr)
    );
    let m = json(&d.join("matched.json"));
    assert_eq!(m["layer_kind"], "fallback");
    assert_eq!(m["pose_correction"], "scan-match");
    let scans = m["fallback_scans"].as_u64().unwrap();
    let matched_scans = m["scans_matched"].as_u64().unwrap();
    assert!(scans > 5, "{m}");
    assert!(
        matched_scans > 0 && matched_scans < scans,
        "every scan but the first may be matched: {m}"
    );
    assert_eq!(
        matched_scans + m["scans_fell_back"].as_u64().unwrap() + 1,
        scans,
        "{m}"
    );

    // The same with the pose graph behind the matcher, and the trajectory the map was drawn at.
    let graphed = bin()
        .args(["map", "--connect", &ep, "--seconds", "3", "--fallback"])
        .args(["--pose-correction", "graph"])
        .arg("--stats-json")
        .arg(d.join("graph.json"))
        .arg("--poses-out")
        .arg(d.join("graph.poses"))
        .arg("--pose-sigmas-out")
        .arg(d.join("graph.sigmas"))
        .arg("--session-out")
        .arg(d.join("graph-session.json"))
        .output()
        .unwrap();
    assert!(
        graphed.status.success(),
        "{}",
        String::from_utf8_lossy(&graphed.stderr)
    );
    let g = json(&d.join("graph.json"));
    assert_eq!(g["pose_correction"], "graph");
    let scans = g["fallback_scans"].as_u64().unwrap();
    assert!(scans > 5, "{g}");
    assert!(g["graph_nodes"].as_u64().unwrap() > 0, "{g}");
    assert!(g["scans_matched"].as_u64().unwrap() > 0, "{g}");
    let poses = std::fs::read_to_string(d.join("graph.poses")).unwrap();
    assert_eq!(
        poses.lines().filter(|l| !l.starts_with('#')).count() as u64,
        scans,
        "one pose per scan mapped: {g}"
    );
    assert_eq!(g["path_poses"].as_u64().unwrap(), scans, "{g}");
    // The station's pose graph says how sure each of those poses is: in the file, the stats and
    // the session the rescue team's exports are made from.
    let sigmas = std::fs::read_to_string(d.join("graph.sigmas")).unwrap();
    assert_eq!(
        sigmas.lines().filter(|l| !l.starts_with('#')).count() as u64,
        scans,
        "{sigmas}"
    );
    assert!(
        g["position_certainty"]["worst_m"].as_f64().unwrap() > 0.0,
        "{g}"
    );
    let session = rescue_station::session::Session::load(&d.join("graph-session.json"))
        .unwrap()
        .session;
    assert_eq!(session.robots[0].position_sigmas_m.len() as u64, scans);

    let rec = bin()
        .args(["record", "--connect", &ep, "--seconds", "3"])
        .arg("--out")
        .arg(d.join("run.mcap"))
        .output()
        .unwrap();
    assert!(
        rec.status.success(),
        "{}",
        String::from_utf8_lossy(&rec.stderr)
    );
    let remap = bin()
        .arg("map")
        .arg(d.join("run.mcap"))
        .arg("--stats-json")
        .arg(d.join("remap.json"))
        .arg("--png")
        .arg(d.join("remap.png"))
        .output()
        .unwrap();
    assert!(
        remap.status.success(),
        "{}",
        String::from_utf8_lossy(&remap.stderr)
    );
    let r = json(&d.join("remap.json"));
    assert_eq!(r["robot"], "cli");
    assert!(r["scans"].as_u64().unwrap() > 30, "{r}");
    assert!(r["cells_occupied"].as_u64().unwrap() > 20);
    assert_eq!(r["pose_correction"], "none");

    // The same recording through the pose graph: every scan gets an optimised pose.
    let graph = bin()
        .arg("map")
        .arg(d.join("run.mcap"))
        .args(["--pose-correction", "graph"])
        .arg("--stats-json")
        .arg(d.join("graph.json"))
        .arg("--trajectory-tum")
        .arg(d.join("graph.tum"))
        .arg("--png")
        .arg(d.join("graph.png"))
        .output()
        .unwrap();
    assert!(
        graph.status.success(),
        "{}",
        String::from_utf8_lossy(&graph.stderr)
    );
    let g = json(&d.join("graph.json"));
    assert_eq!(g["pose_correction"], "graph");
    assert_eq!(g["scans"], r["scans"]);
    let (matched, refused) = (
        g["scans_matched"].as_u64().unwrap(),
        g["scans_refused"].as_u64().unwrap(),
    );
    assert!(
        matched > 0 && matched + refused <= g["scans"].as_u64().unwrap(),
        "{g}"
    );
    assert!(g["graph_nodes"].as_u64().unwrap() > 0, "{g}");
    assert!(g["cells_occupied"].as_u64().unwrap() > 20, "{g}");
    assert!(
        g["position_certainty"]["typical_m"].as_f64().unwrap() > 0.0,
        "{g}"
    );
    let tum = std::fs::read_to_string(d.join("graph.tum")).unwrap();
    let poses = tum.lines().filter(|l| !l.starts_with('#')).count() as u64;
    assert_eq!(poses, g["scans"].as_u64().unwrap(), "{tum}");

    let fb = bin()
        .args(["map", "--connect", &ep, "--seconds", "3", "--fallback"])
        .arg("--stats-json")
        .arg(d.join("fb.json"))
        .output()
        .unwrap();
    assert!(
        fb.status.success(),
        "{}",
        String::from_utf8_lossy(&fb.stderr)
    );
    let f = json(&d.join("fb.json"));
    assert_eq!(f["layer_kind"], "fallback");
    assert!(f["fallback_scans"].as_u64().unwrap() > 20, "{f}");
}

#[test]
fn cli_a_killed_and_restarted_sim_is_picked_up_and_the_old_map_kept() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    // The station listens; the robot connects, so it can come back after being killed.
    let station = Kill(
        bin()
            .args(["map", "--listen", &ep, "--seconds", "9", "--robot", "kil"])
            .arg("--stats-json")
            .arg(d.join("s.json"))
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(d.join("station.log")).unwrap())
            .spawn()
            .unwrap(),
    );
    let args = ["--robot-id", "kil", "--connect", &ep, "--time-scale", "8"];
    let mut sim = spawn_sim(&args, &d.join("sim1.log"));
    std::thread::sleep(Duration::from_secs(3));
    sim.0.kill().unwrap();
    sim.0.wait().unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let _sim2 = spawn_sim(&args, &d.join("sim2.log"));
    let mut station = station;
    let status = station.0.wait().unwrap();
    let log = std::fs::read_to_string(d.join("station.log")).unwrap();
    assert!(status.success(), "{log}");
    let s = json(&d.join("s.json"));
    assert_eq!(s["layers_kept"], 2, "{s}\n{log}");
    assert!(s["cells_occupied"].as_u64().unwrap() > 5, "{s}");
    assert_eq!(s["link"]["presence_changes"], 3, "{s}");
}

#[test]
fn a_station_requiring_a_password_hears_only_robots_that_know_it() {
    let dir = tempfile::tempdir().unwrap();
    let users = dir.path().join("users");
    std::fs::write(&users, "robot1:change-me\n").unwrap();
    let station_cfg = dir.path().join("station.json5");
    std::fs::write(
        &station_cfg,
        format!(
            r#"{{ transport: {{ auth: {{ usrpwd: {{ dictionary_file: "{}" }} }} }} }}"#,
            users.display()
        ),
    )
    .unwrap();
    let robot_cfg = |name: &str, password: &str| {
        let p = dir.path().join(name);
        std::fs::write(
            &p,
            format!(r#"{{ transport: {{ auth: {{ usrpwd: {{ user: "robot1", password: "{password}" }} }} }} }}"#),
        )
        .unwrap();
        p
    };
    let st = station(Endpoints {
        listen: vec![ANY_PORT.into()],
        config_file: Some(station_cfg),
        ..Endpoints::default()
    });
    let ep = st.locators()[0].clone();
    let endpoints = |cfg| Endpoints {
        connect: vec![ep.clone()],
        config_file: Some(cfg),
        ..Endpoints::default()
    };
    let good = sim::spawn(sim_config(
        "trusted",
        endpoints(robot_cfg("good.json5", "change-me")),
        20,
    ))
    .unwrap();
    let _bad = sim::spawn(sim_config(
        "intruder",
        endpoints(robot_cfg("bad.json5", "guess")),
        21,
    ))
    .unwrap();
    let _anonymous =
        sim::spawn(sim_config("anonymous", Endpoints::connect(ep.clone()), 22)).unwrap();
    run_for(&good, Duration::from_secs(2));
    let (grid, _) = robot_map(&good);
    assert_same_map(&synced_mirror(&st, "trusted", &grid), &grid);
    let state = st.lock_state();
    assert!(
        state.robot("intruder").is_none(),
        "a robot with a wrong password was heard"
    );
    assert!(
        state.robot("anonymous").is_none(),
        "a robot without credentials was heard"
    );
}

#[test]
fn the_station_can_scan_match_a_scans_only_robot() {
    use rescue_station::mapping::scanmatch::PoseCorrection;
    let sim = sim::spawn(SimConfig {
        scans_only: true,
        ..sim_config("blind", Endpoints::listen(ANY_PORT), 5)
    })
    .unwrap();
    let st = StationLink::start(LinkConfig {
        endpoints: Endpoints::connect(sim.locators()[0].clone()),
        station: StationConfig {
            pose_correction: PoseCorrection::ScanMatch,
            ..StationConfig::default()
        },
        ..LinkConfig::default()
    })
    .unwrap();
    run_for(&sim, Duration::from_secs(3));
    let scans = sim.status().scans;
    assert!(wait_for(Duration::from_secs(5), || {
        st.lock_state()
            .robot("blind")
            .and_then(|r| r.current_layer(LayerKind::Fallback))
            .and_then(|l| l.fallback_mapper())
            .is_some_and(|m| m.scans() * 10 >= scans * 8)
    }));
    let state = st.lock_state();
    let l = state
        .robot("blind")
        .and_then(|r| r.current_layer(LayerKind::Fallback))
        .unwrap();
    let stats = l.fallback_correction().unwrap();
    assert_eq!(stats.scans, l.fallback_mapper().unwrap().scans());
    // The first scan has nothing to match against; the sim's walls give the rest plenty.
    assert!(stats.matched * 10 >= (stats.scans - 1) * 8, "{stats:?}");
    assert!(l.grid().census().occupied > 20);
}

/// A robot whose odometry is near exact: `graph` maps the start of its run again on the
/// odometry once it knows that, and the live layer's path follows (it used to keep the warm-up's
/// poses as first matched, off the map drawn again).
#[test]
fn graph_fallback_path_follows_the_warm_up_mapped_again() {
    let t0 = Instant::now();
    let (mut st, mut offline) = graph_station(t0);
    let mut world = common::precise_loop();
    let mut seq = 0;
    // Until the warm-up is mapped again, and a little after; no redraws are exchanged, so the
    // path can only come from the layer itself.
    let mut after = 0;
    while world.time() < 300.0 && after < 10 {
        let Some(frame) = world.step() else {
            continue;
        };
        let now = t0 + Duration::from_secs_f64(world.time());
        let msg = ScanMsg::from_scan(1, seq, &frame.scan);
        seq += 1;
        offline.insert_scan(&msg.to_scan());
        st.on_scan("g", msg, now);
        if offline.stats().warm_up_replays > 0 {
            after += 1;
        }
    }
    let layer = st
        .robot("g")
        .unwrap()
        .current_layer(LayerKind::Fallback)
        .unwrap();
    assert_eq!(
        layer.fallback_correction().unwrap().warm_up_replays,
        1,
        "{:?}",
        layer.fallback_correction()
    );
    assert_eq!(
        offline.stats().closures_accepted,
        0,
        "{:?}",
        offline.stats()
    );
    // Without a closure no pose moved since the replay: the path is the mapper's poses.
    assert_eq!(
        layer.corrected_path().unwrap().poses(),
        offline.trajectory().unwrap().as_slice()
    );
    assert_eq!(layer.corrected_path().unwrap().len(), seq as usize);
}

/// A station state whose fallback mapper runs `graph`, told of the scans-only robot `g` at `t0`,
/// and an offline `graph` mapper to feed the same scans.
fn graph_station(
    t0: Instant,
) -> (
    rescue_station::link::station::StationState,
    rescue_station::mapping::scanmatch::CorrectedMapper,
) {
    use rescue_station::link::station::StationState;
    use rescue_station::mapping::scanmatch::{CorrectedMapper, PoseCorrection, ScanMatchConfig};
    let mut st = StationState::new(StationConfig {
        fallback: FallbackPolicy::Always,
        pose_correction: PoseCorrection::Graph,
        ..StationConfig::default()
    });
    let offline = CorrectedMapper::new(
        MapperConfig::default(),
        PoseCorrection::Graph,
        ScanMatchConfig::default(),
    )
    .unwrap();
    st.on_sample("g", Stream::Info, &scans_only_pb9_info(), t0);
    (st, offline)
}

/// The info frame of a scans-only simulated PB9-11 robot `g`, for a station state fed by hand.
fn scans_only_pb9_info() -> Vec<u8> {
    use rescue_station::link::protocol::{RobotInfo, SensorInfo, encode};
    encode(&RobotInfo {
        robot_id: "g".into(),
        name: "robot g".into(),
        simulated: true,
        epoch: 1,
        onboard_mapper: false,
        sensor: SensorInfo {
            model: "PB9-11".into(),
            beams: 91,
            angle_min: -81f64.to_radians(),
            angle_increment: 1.8f64.to_radians(),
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

/// `graph` on a live link without the network: the station state fed the scans of a drifting
/// loop, its redraws on the rebuild thread as the link's worker runs them.
#[test]
fn graph_fallback_redraws_off_the_lock_and_ends_as_the_offline_mapper_does() {
    use rescue_station::link::fallback::Rebuilder;
    use rescue_station::link::station::{LayerId, StationState};
    let t0 = Instant::now();
    let (mut st, mut offline) = graph_station(t0);
    let mut rebuilds = Rebuilder::<(String, LayerId)>::start();
    let mut world = common::drifting_loop();
    let mut scans = Vec::new();
    let (mut seq, mut installs, mut generations) = (0, 0, Vec::new());
    let exchange = |rebuilds: &mut Rebuilder<(String, LayerId)>,
                    st: &mut StationState,
                    now: Instant,
                    installs: &mut usize| {
        for ((robot, layer), grid) in rebuilds.done() {
            assert!(grid.is_some(), "a redraw was lost");
            st.install_rebuild(&robot, layer, grid, now);
            *installs += 1;
        }
        for (robot, layer, job) in st.take_rebuild_jobs(now) {
            if let Some(((robot, layer), grid)) = rebuilds.submit((robot, layer), job) {
                st.install_rebuild(&robot, layer, grid, now);
            }
        }
    };
    while world.time() < 400.0 {
        let Some(frame) = world.step() else {
            continue;
        };
        // Simulated time paces the redraws, so the test does not depend on this machine's speed.
        let now = t0 + Duration::from_secs_f64(world.time());
        let msg = ScanMsg::from_scan(1, seq, &frame.scan);
        seq += 1;
        offline.insert_scan(&msg.to_scan());
        scans.push(msg.to_scan());
        st.on_scan("g", msg, now);
        exchange(&mut rebuilds, &mut st, now, &mut installs);
        let layer = st
            .robot("g")
            .unwrap()
            .current_layer(LayerKind::Fallback)
            .unwrap();
        generations.push(layer.grid_generation());
    }
    // The last redraw handed out comes back.
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while rebuilds.pending() > 0 && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
        exchange(
            &mut rebuilds,
            &mut st,
            t0 + Duration::from_secs(1_000),
            &mut installs,
        );
    }
    assert_eq!(rebuilds.pending(), 0, "redraws still out after 30 s");
    // Once the scans stop, the redraw due last is of the current poses: the layer is then
    // exactly the map of its own path (a redraw is never forgotten because scans came after
    // the move that made it due).
    let later = t0 + Duration::from_secs(2_000);
    exchange(&mut rebuilds, &mut st, later, &mut installs);
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while rebuilds.pending() > 0 && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
        exchange(&mut rebuilds, &mut st, later, &mut installs);
    }
    // The current poses are the offline mapper's (same scans, same graph), before its finish.
    let layer = st
        .robot("g")
        .unwrap()
        .current_layer(LayerKind::Fallback)
        .unwrap();
    let current = offline.trajectory().unwrap();
    let mut drawn = Mapper::new(MapperConfig::default()).unwrap();
    for (scan, p) in scans.iter().zip(&current) {
        drawn.insert_scan_at(&p.pose, scan);
    }
    assert_eq!(layer.grid().first_difference(drawn.grid()), None);
    assert_eq!(layer.corrected_path().unwrap().poses(), current.as_slice());
    let closures = offline.stats().closures_accepted;
    assert!(closures > 0, "the loop closes: {:?}", offline.stats());
    assert!(
        installs >= 2,
        "redraws installed while scans arrived: {installs}"
    );
    // The layer's copy in a window is taken whole when the generation moves, never backwards.
    assert!(generations.windows(2).all(|w| w[0] <= w[1]));
    let layer = st
        .robot("g")
        .unwrap()
        .current_layer(LayerKind::Fallback)
        .unwrap();
    assert_eq!(
        layer.fallback_correction().unwrap().closures_accepted,
        closures
    );
    // While the run goes on, the path is the mapper's own poses, one per scan.
    assert_eq!(layer.corrected_path().unwrap().len(), seq as usize);

    // At the end the live layer is the offline map of the same scans, cell for cell, and its
    // path the offline optimised trajectory.
    st.finish_fallback_layers();
    offline.finish();
    let layer = st
        .robot("g")
        .unwrap()
        .current_layer(LayerKind::Fallback)
        .unwrap();
    assert_eq!(layer.grid().first_difference(offline.grid()), None);
    let live: Vec<Pose2> = layer
        .corrected_path()
        .unwrap()
        .poses()
        .iter()
        .map(|p| p.pose)
        .collect();
    let optimised: Vec<Pose2> = offline
        .trajectory()
        .unwrap()
        .iter()
        .map(|p| p.pose)
        .collect();
    assert_eq!(live, optimised);
}
