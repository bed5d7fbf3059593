//! The station against a third-party ROS 2 robot side: tests/ros2_peer/peer.py, which builds and
//! serializes its messages with `rosbags` and talks rmw_zenoh's wire format (or
//! zenoh-bridge-ros2dds') through the `eclipse-zenoh` Python binding. Real Zenoh sessions on
//! loopback with explicit tcp/127.0.0.1 endpoints. `.ci/run` installs the Python packages.

mod common;

use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use rescue_station::mapping::geometry::Pose2;
use rescue_station::mapping::mapper::{Mapper, MapperConfig};
use rescue_station::mapping::scan::LaserScan;
use rescue_station::ros2::convert::belief_from_occupancy;
use rescue_station::ros2::keys::{KeyFormat, Naming};
use rescue_station::ros2::source::lock;
use rescue_station::ros2::{
    Role, Ros2Config, Ros2Robot, Ros2Source, SessionEndpoints, open_session,
};
use serde_json::json;

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

fn peer_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/ros2_peer/peer.py")
}

/// The Python side must be installed (`.ci/run` does it); say how if it is not.
fn check_python() {
    let ok = Command::new("python3")
        .args(["-c", "import zenoh, zenoh.ext, rosbags, numpy"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "the ROS 2 peer needs Python packages: python3 -m pip install eclipse-zenoh==1.10.2 rosbags==0.11.9 (see .ci/run)"
    );
}

struct Peer {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: Receiver<String>,
    _dir: tempfile::TempDir,
}

impl Peer {
    fn spawn(scenario: serde_json::Value) -> Peer {
        check_python();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scenario.json");
        std::fs::write(&path, scenario.to_string()).unwrap();
        let mut child = Command::new("python3")
            .arg(peer_script())
            .arg(&path)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("python3 runs");
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let stdin = child.stdin.take();
        Peer {
            child,
            stdin,
            lines: rx,
            _dir: dir,
        }
    }

    /// Waits for a stdout line starting with `prefix`; returns it.
    fn expect(&self, prefix: &str, timeout: Duration) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(l) if l.starts_with(prefix) => return l,
                Ok(_) => {}
                Err(_) => panic!("the peer never printed {prefix:?}"),
            }
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        drop(self.stdin.take());
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Walls of a 10 m × 8 m room with a 1 m pillar, as segments in the odom frame.
fn arena() -> Vec<[f64; 4]> {
    let mut w = vec![
        [-5.0, -4.0, 5.0, -4.0],
        [5.0, -4.0, 5.0, 4.0],
        [5.0, 4.0, -5.0, 4.0],
        [-5.0, 4.0, -5.0, -4.0],
    ];
    let (cx, cy, h) = (0.0, 0.0, 0.5);
    w.extend([
        [cx - h, cy - h, cx + h, cy - h],
        [cx + h, cy - h, cx + h, cy + h],
        [cx + h, cy + h, cx - h, cy + h],
        [cx - h, cy + h, cx - h, cy - h],
    ]);
    w
}

fn cast(walls: &[[f64; 4]], x: f64, y: f64, a: f64) -> f64 {
    let (dx, dy) = (a.cos(), a.sin());
    let mut best = f64::INFINITY;
    for [x1, y1, x2, y2] in walls {
        let (ex, ey) = (x2 - x1, y2 - y1);
        let den = dx * ey - dy * ex;
        if den.abs() < 1e-12 {
            continue;
        }
        let t = ((x1 - x) * ey - (y1 - y) * ex) / den;
        let u = ((x1 - x) * dy - (y1 - y) * dx) / den;
        if t > 0.0 && (0.0..=1.0).contains(&u) {
            best = best.min(t);
        }
    }
    best
}

const LASER_OFFSET: (f64, f64) = (0.15, 0.0);
const RANGE_MIN: f32 = 0.05;
const RANGE_MAX: f32 = 6.0;

struct Frame {
    t: f64,
    odom: Pose2,
    ranges: Vec<f32>,
}

/// A loop around the pillar; beams past 6 m come back as +inf (no return), as REP 117 says.
fn trajectory(n: usize) -> Vec<Frame> {
    let walls = arena();
    let angle_min = (-std::f64::consts::FRAC_PI_2) as f32;
    let inc = (std::f64::consts::PI / 180.0) as f32;
    (0..n)
        .map(|k| {
            let s = k as f64 / n as f64 * std::f64::consts::TAU;
            let odom = Pose2::new(
                3.0 * s.cos(),
                2.2 * s.sin(),
                s + std::f64::consts::FRAC_PI_2,
            );
            let sensor = odom.compose(&Pose2::new(LASER_OFFSET.0, LASER_OFFSET.1, 0.0));
            let ranges = (0..181)
                .map(|b| {
                    let a = sensor.theta + f64::from(angle_min) + f64::from(inc) * f64::from(b);
                    let r = cast(&walls, sensor.x, sensor.y, a);
                    if r > f64::from(RANGE_MAX) {
                        f32::INFINITY
                    } else {
                        r as f32
                    }
                })
                .collect();
            Frame {
                t: 1000.0 + k as f64 * 0.05,
                odom,
                ranges,
            }
        })
        .collect()
}

fn frames_json(frames: &[Frame]) -> serde_json::Value {
    let angle_min = (-std::f64::consts::FRAC_PI_2) as f32;
    let inc = (std::f64::consts::PI / 180.0) as f32;
    frames
        .iter()
        .map(|f| {
            json!({
                "t": f.t,
                "odom": [f.odom.x, f.odom.y, f.odom.theta],
                "scan": {
                    "angle_min": angle_min, "angle_increment": inc,
                    "range_min": RANGE_MIN, "range_max": RANGE_MAX,
                    // JSON has no infinity: the peer reads null as +inf.
                    "ranges": f.ranges.iter().map(|r| if r.is_finite() { json!(r) } else { json!(null) }).collect::<Vec<_>>(),
                },
            })
        })
        .collect()
}

/// A frame's scan as the native mapper sees it: beams outside [range_min, range_max) are
/// no-readings, the sensor at the laser's offset from the odometry pose.
fn native_scan(f: &Frame) -> LaserScan {
    let ranges = f
        .ranges
        .iter()
        .map(|&r| {
            if (RANGE_MIN..RANGE_MAX).contains(&r) {
                r
            } else {
                f32::NAN
            }
        })
        .collect();
    LaserScan {
        timestamp: f.t,
        angle_min: f64::from((-std::f64::consts::FRAC_PI_2) as f32),
        angle_increment: f64::from((std::f64::consts::PI / 180.0) as f32),
        ranges,
        sensor_pose_in_map: f
            .odom
            .compose(&Pose2::new(LASER_OFFSET.0, LASER_OFFSET.1, 0.0)),
        odom_pose: None,
    }
}

/// The map the native fallback mapper builds from the same scans at the same poses.
fn native_map(frames: &[Frame], config: MapperConfig) -> Mapper {
    let mut m = Mapper::new(config).unwrap();
    for f in frames {
        m.insert_scan(&native_scan(f));
    }
    m
}

fn station(
    port: u16,
    format: KeyFormat,
    namespace: &str,
    mapper: MapperConfig,
) -> (zenoh::Session, Ros2Source) {
    let session = open_session(&SessionEndpoints {
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..SessionEndpoints::default()
    })
    .unwrap();
    let robot = Ros2Robot::new(Ros2Config {
        naming: Naming { format, domain: 7 },
        namespace: namespace.into(),
        mapper,
        ..Ros2Config::default()
    })
    .unwrap();
    let source = Ros2Source::start(&session, robot, None).unwrap();
    (session, source)
}

/// A ready rmw_zenoh robot `/robot1` (domain 7) at `port` publishing the scans, odometry and
/// transforms of `frames` at `rate_hz`.
fn scan_peer(port: u16, frames: &[Frame], rate_hz: f64) -> Peer {
    let peer = Peer::spawn(json!({
        "endpoint": format!("tcp/127.0.0.1:{port}"),
        "domain": 7,
        "namespace": "/robot1",
        "laser_offset": [LASER_OFFSET.0, LASER_OFFSET.1, 0.2],
        "frames": frames_json(frames),
        "rate_hz": rate_hz,
    }));
    peer.expect("peer: ready", Duration::from_secs(20));
    peer
}

fn wait_until(timeout: Duration, f: impl FnMut() -> bool) -> bool {
    common::wait_for(timeout, f)
}

fn truncated_and_bogus_scans(frames: &[Frame]) -> Vec<String> {
    // A real scan cut short, one whose ranges claim 2^31 floats, and a non-CDR encapsulation.
    use rescue_station::ros2::msgs;
    let s = msgs::LaserScan {
        header: msgs::Header {
            frame_id: "laser".into(),
            ..msgs::Header::default()
        },
        ranges: frames[0].ranges.clone(),
        ..msgs::LaserScan::default()
    };
    let good = msgs::encode(&s).unwrap();
    let mut huge = good.clone();
    // ranges' length follows header (4+4 stamp, 4+6 "laser\0" → 18, padded to 20) and 7 floats.
    let at = 4 + 20 + 28;
    huge[at..at + 4].copy_from_slice(&0x8000_0000u32.to_le_bytes());
    let mut xcdr = good.clone();
    xcdr[1] = 0x07;
    let hex = |b: &[u8]| b.iter().map(|x| format!("{x:02x}")).collect::<String>();
    vec![
        hex(&good[..good.len() / 2]),
        hex(&huge),
        hex(&xcdr),
        hex(&good[..3]),
    ]
}

#[test]
fn scans_over_rmw_zenoh_map_like_the_native_mapper_and_bad_cdr_loses_nothing() {
    let frames = trajectory(160);
    let config = MapperConfig {
        resolution: 0.1,
        ..MapperConfig::default()
    };
    let port = free_port();
    let bad = truncated_and_bogus_scans(&frames);
    let peer = Peer::spawn(json!({
        "endpoint": format!("tcp/127.0.0.1:{port}"),
        "domain": 7,
        "namespace": "/robot1",
        "laser_offset": [LASER_OFFSET.0, LASER_OFFSET.1, 0.2],
        "frames": frames_json(&frames),
        "malformed": {"10": bad, "90": bad},
        "rate_hz": 200.0,
    }));
    peer.expect("peer: ready", Duration::from_secs(20));
    let (_session, source) = station(port, KeyFormat::RmwZenoh, "/robot1", config);
    peer.expect("peer: done", Duration::from_secs(30));
    let state = source.state().clone();
    let all_in = wait_until(Duration::from_secs(10), || {
        lock(&state).scan_counters().inserted == frames.len() as u64
    });
    let st = lock(&state);
    assert!(
        all_in,
        "inserted {:?} of {}",
        st.scan_counters(),
        frames.len()
    );
    assert!(st.is_present(), "liveliness tokens make the robot present");
    let scan_h = &st.health()[&Role::Scan];
    assert_eq!(scan_h.topic, "/robot1/scan");
    assert_eq!(scan_h.messages, frames.len() as u64 + 8);
    assert_eq!(
        scan_h.decode_errors, 8,
        "every malformed payload is counted: {:?}",
        scan_h.last_error
    );
    assert_eq!(scan_h.publishers, 1);
    assert_eq!(scan_h.lost, 0);
    assert_eq!(st.health()[&Role::Odom].messages, frames.len() as u64);
    assert_eq!(st.health()[&Role::Odom].decode_errors, 0);
    assert_eq!(
        st.health()[&Role::TfStatic].messages,
        1,
        "latched base_link→laser arrives once"
    );
    let native = native_map(&frames, config);
    assert_eq!(st.mapper().grid().first_difference(native.grid()), None);
    assert!(
        native.grid().census().occupied > 300,
        "the arena is really mapped"
    );
    assert_eq!(st.path().len(), frames.len());
}

fn grid_json(w: u32, h: u32) -> (Vec<i8>, serde_json::Value) {
    let data: Vec<i8> = (0..w * h)
        .map(|k| match k % 7 {
            0 => -1,
            1 => 0,
            2 => 100,
            3 => 50,
            4 => 65,
            5 => 12,
            _ => 0,
        })
        .collect();
    let v =
        json!({"resolution": 0.05, "width": w, "height": h, "origin": [-2.0, -1.5], "data": data});
    (data, v)
}

#[test]
fn late_joiner_gets_the_latched_map_and_its_updates() {
    let (w, h) = (120u32, 80u32);
    let (mut expected, map) = grid_json(w, h);
    let updates = vec![
        json!({"x": 10, "y": 5, "width": 3, "height": 2, "data": [100, 100, 100, 0, 0, 0]}),
        json!({"x": 117, "y": 79, "width": 3, "height": 1, "data": [-1, 77, 100]}),
    ];
    for u in &updates {
        let (x, y, uw) = (
            u["x"].as_u64().unwrap(),
            u["y"].as_u64().unwrap(),
            u["width"].as_u64().unwrap(),
        );
        for (k, v) in u["data"].as_array().unwrap().iter().enumerate() {
            let (dx, dy) = (k as u64 % uw, k as u64 / uw);
            expected[((y + dy) * u64::from(w) + x + dx) as usize] = v.as_i64().unwrap() as i8;
        }
    }
    let port = free_port();
    let peer = Peer::spawn(json!({
        "endpoint": format!("tcp/127.0.0.1:{port}"),
        "domain": 7,
        "map": map,
        "map_updates": updates,
    }));
    // The map is published before the station exists: it can only come from the publisher's cache.
    peer.expect("peer: ready", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(300));
    let (_session, source) = station(port, KeyFormat::RmwZenoh, "", MapperConfig::default());
    peer.expect("peer: done", Duration::from_secs(30));
    let state = source.state().clone();
    let ok = wait_until(Duration::from_secs(10), || {
        lock(&state).map().is_some_and(|m| m.updates_applied() == 2)
    });
    let st = lock(&state);
    assert!(ok, "map {:?}", st.health()[&Role::Map]);
    let layer = st.map().unwrap();
    assert_eq!(layer.maps_received(), 1);
    let occ = layer.occupancy();
    assert_eq!((occ.width, occ.height, occ.resolution), (w, h, 0.05));
    assert_eq!(
        occ.data, expected,
        "the station's layer equals the published grid"
    );
    for y in 0..h {
        for x in 0..w {
            let v = expected[(y * w + x) as usize];
            let b = layer.grid().get(layer.cell_of(x, y).unwrap());
            assert_eq!(
                Some(b),
                belief_from_occupancy(v, 250),
                "cell ({x}, {y}) = {v}"
            );
        }
    }
    assert_eq!(layer.cell_of(0, 0).map(|c| (c.i, c.j)), Some((-40, -30)));
    assert_eq!(st.health()[&Role::MapUpdates].decode_errors, 0);
}

#[test]
fn dds_robot_behind_zenoh_bridge_ros2dds() {
    let frames = trajectory(60);
    let (expected, map) = grid_json(40, 30);
    let port = free_port();
    let dir = tempfile::tempdir().unwrap();
    let go = dir.path().join("go");
    let peer = Peer::spawn(json!({
        "endpoint": format!("tcp/127.0.0.1:{port}"),
        "format": "bridge",
        "namespace": "/robot2",
        "laser_offset": [LASER_OFFSET.0, LASER_OFFSET.1, 0.2],
        "frames": frames_json(&frames),
        "map": map,
        "go_file": go.to_str().unwrap(),
        "rate_hz": 200.0,
    }));
    peer.expect("peer: ready", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(300));
    let config = MapperConfig {
        resolution: 0.1,
        ..MapperConfig::default()
    };
    let (_session, source) = station(port, KeyFormat::Bridge, "/robot2", config);
    std::thread::sleep(Duration::from_millis(500));
    std::fs::File::create(&go).unwrap().flush().unwrap();
    peer.expect("peer: done", Duration::from_secs(30));
    let state = source.state().clone();
    let ok = wait_until(Duration::from_secs(10), || {
        let s = lock(&state);
        s.scan_counters().inserted == frames.len() as u64 && s.map().is_some()
    });
    let st = lock(&state);
    assert!(
        ok,
        "{:?} map {:?}",
        st.scan_counters(),
        st.health()[&Role::Map]
    );
    assert!(st.is_present(), "bridge tokens make the robot present");
    assert_eq!(st.map().unwrap().occupancy().data, expected);
    let native = native_map(&frames, config);
    assert_eq!(st.mapper().grid().first_difference(native.grid()), None);
}

#[test]
fn ros_tools_see_the_victims_as_a_marker_array() {
    use rescue_station::ros2::markers::MarkerPublisher;
    use rescue_station::session::annotations::{Annotations, Edit};
    let port = free_port();
    let session = open_session(&SessionEndpoints {
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        ..SessionEndpoints::default()
    })
    .unwrap();
    let naming = Naming {
        format: KeyFormat::RmwZenoh,
        domain: 7,
    };
    let mut publisher = MarkerPublisher::new(&session, &naming, "/rescue_station/victims").unwrap();
    let mut notes = Annotations::new();
    let now = chrono::Utc::now();
    notes
        .apply(
            Edit::AddVictim {
                x: 2.5,
                y: -1.0,
                robot_id: None,
            },
            now,
        )
        .unwrap();
    // Published before the ROS side exists: it must come from the latched cache.
    publisher.publish(notes.markers(), "odom").unwrap();
    let peer = Peer::spawn(json!({
        "endpoint": format!("tcp/127.0.0.1:{port}"),
        "mode": "connect",
        "domain": 7,
        "markers_topic": "/rescue_station/victims",
        "markers_only": true,
    }));
    let line = peer.expect("peer: markers", Duration::from_secs(20));
    let arr: serde_json::Value =
        serde_json::from_str(line.trim_start_matches("peer: markers ")).unwrap();
    assert_eq!(arr[0][3], 3, "DELETEALL first");
    assert_eq!(arr[1][0], "victims");
    assert_eq!(
        (arr[1][1].as_i64(), arr[1][5].as_f64(), arr[1][6].as_f64()),
        (Some(1), Some(2.5), Some(-1.0))
    );
    assert_eq!(arr[1][4], "odom");
    assert_eq!(arr[2][7], "Victim 1");
    notes
        .apply(
            Edit::AddVictim {
                x: 0.0,
                y: 3.0,
                robot_id: None,
            },
            now,
        )
        .unwrap();
    publisher.publish(notes.markers(), "odom").unwrap();
    let line = peer.expect("peer: markers", Duration::from_secs(10));
    let arr: serde_json::Value =
        serde_json::from_str(line.trim_start_matches("peer: markers ")).unwrap();
    assert_eq!(arr.as_array().map(Vec::len), Some(5));
    assert_eq!(arr[4][7], "Victim 2");
}

fn station_cli(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_rescue-station"))
        .args(args)
        .output()
        .expect("the station binary runs")
}

#[test]
fn headless_map_and_record_of_a_ros2_robot() {
    use rescue_station::export::nav2::{OccupancyMap, read_map_yaml};
    let frames = trajectory(60);
    let (_, map) = grid_json(40, 30);
    let dir = tempfile::tempdir().unwrap();
    let run_cmd = |cmd: &str, extra: &[&str]| {
        let port = free_port();
        let peer = Peer::spawn(json!({
            "endpoint": format!("tcp/127.0.0.1:{port}"),
            "domain": 7,
            "namespace": "/robot1",
            "laser_offset": [LASER_OFFSET.0, LASER_OFFSET.1, 0.2],
            "frames": frames_json(&frames),
            "map": map,
            "rate_hz": 100.0,
        }));
        peer.expect("peer: ready", Duration::from_secs(20));
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let mut args = vec![
            cmd,
            "--connect",
            &endpoint,
            "--ros2",
            "--domain",
            "7",
            "--namespace",
            "/robot1",
            "--seconds",
            "4",
        ];
        args.extend_from_slice(extra);
        let out = station_cli(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        peer.expect("peer: done", Duration::from_secs(5));
    };
    let run = |extra: &[&str]| run_cmd("map", extra);

    // Fallback map of the scans, as nav2 YAML: equal to the native mapper's export.
    let yaml = dir.path().join("fallback.yaml");
    let stats = dir.path().join("stats.json");
    run(&[
        "--resolution",
        "0.1",
        "--map-yaml",
        yaml.to_str().unwrap(),
        "--stats-json",
        stats.to_str().unwrap(),
    ]);
    let got = read_map_yaml(&yaml).unwrap();
    let native = native_map(
        &frames,
        MapperConfig {
            resolution: 0.1,
            ..MapperConfig::default()
        },
    );
    let want = OccupancyMap::from_grid(native.grid()).unwrap();
    assert_eq!(
        (got.width, got.height, &got.data),
        (want.width, want.height, &want.data)
    );
    let st: serde_json::Value = serde_json::from_slice(&std::fs::read(&stats).unwrap()).unwrap();
    assert_eq!(st["scans"]["inserted"], frames.len());
    assert_eq!(st["present"], true);

    // With the pose graph behind the matcher: the trajectory the map was drawn at, one pose
    // per scan, and the graph's counts.
    let poses = dir.path().join("graph.poses");
    let sigmas = dir.path().join("graph.sigmas");
    let graph_stats = dir.path().join("graph.json");
    let briefing = dir.path().join("graph.pdf");
    run(&[
        "--resolution",
        "0.1",
        "--pose-correction",
        "graph",
        "--poses-out",
        poses.to_str().unwrap(),
        "--pose-sigmas-out",
        sigmas.to_str().unwrap(),
        "--stats-json",
        graph_stats.to_str().unwrap(),
        "--pdf",
        briefing.to_str().unwrap(),
    ]);
    // The rescue team's briefing of a ROS 2 robot's map says how sure its positions are.
    let pdf_text = common::pdf_text(&briefing);
    assert!(
        pdf_text.contains("How sure the positions are"),
        "{pdf_text}"
    );
    let text = std::fs::read_to_string(&poses).unwrap();
    assert_eq!(
        text.lines().filter(|l| !l.starts_with('#')).count(),
        frames.len()
    );
    // The pose graph's account of the same poses, timestamp by timestamp.
    let sigma_text = std::fs::read_to_string(&sigmas).unwrap();
    let stamps = |t: &str| -> Vec<String> {
        t.lines()
            .filter(|l| !l.starts_with('#'))
            .map(|l| l.split_whitespace().next().unwrap().to_string())
            .collect()
    };
    assert_eq!(stamps(&sigma_text), stamps(&text));
    let g: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&graph_stats).unwrap()).unwrap();
    assert_eq!(g["scans"]["inserted"], frames.len());
    assert_eq!(g["pose_correction"], "graph");
    assert!(g["graph_nodes"].as_u64().unwrap() > 0, "{g}");
    assert!(g["scans_matched"].as_u64().unwrap() > 0, "{g}");
    let certainty = &g["position_certainty"];
    let (typical, worst) = (
        certainty["typical_m"].as_f64().unwrap(),
        certainty["worst_m"].as_f64().unwrap(),
    );
    assert!(0.0 < typical && typical <= worst, "{g}");

    // The robot's own latched /map, saved as it published it.
    let robot_yaml = dir.path().join("robot.yaml");
    run(&["--robot-map", "--map-yaml", robot_yaml.to_str().unwrap()]);
    let got = read_map_yaml(&robot_yaml).unwrap();
    assert_eq!(
        (got.width, got.height, got.resolution, got.origin),
        (40, 30, 0.05, (-2.0, -1.5))
    );

    // MCAP recording, read back by the third-party mcap-ros2-support decoder.
    let mcap = dir.path().join("rec.mcap");
    run_cmd("record", &["--out", mcap.to_str().unwrap()]);
    let check = r#"
import sys, collections
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
n = collections.Counter()
with open(sys.argv[1], "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    assert r.get_header().profile == "ros2", r.get_header().profile
    for schema, channel, message, msg in r.iter_decoded_messages():
        n[channel.topic] += 1
        if channel.topic == "/robot1/scan":
            assert len(msg.ranges) == 181 and msg.header.frame_id == "laser"
        if channel.topic == "/robot1/map":
            assert (msg.info.width, msg.info.height) == (40, 30)
print(dict(n))
"#;
    let out = Command::new("python3")
        .args(["-c", check, mcap.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let counts = String::from_utf8_lossy(&out.stdout);
    assert!(
        counts.contains(&format!("'/robot1/scan': {}", frames.len())),
        "{counts}"
    );
    assert!(counts.contains("'/robot1/map': 1"), "{counts}");
    assert!(
        counts.contains(&format!("'/robot1/odom': {}", frames.len())),
        "{counts}"
    );
}

/// The station window as an operator uses it: File > Connect to robot…, ROS 2, the robot's
/// endpoint and domain, Connect. Its scans build the fallback layer (equal to the native mapper's
/// map), its latched `/map` becomes a layer, and a victim dropped on the map reaches ROS tools as a
/// `MarkerArray` in the frame of the map the operator looks at.
#[test]
fn the_station_window_connects_to_a_ros2_robot_and_publishes_its_victims() {
    use egui_kittest::kittest::Queryable;
    use rescue_station::session::LayerSource;
    use rescue_station::ui::app::{AppConfig, StationApp};

    let frames = trajectory(80);
    let (_, map) = grid_json(40, 30);
    let port = free_port();
    // A camera picture: a gradient with a bright square, as JPEG.
    let picture = image::RgbImage::from_fn(160, 120, |x, y| {
        if (60..100).contains(&x) && (40..80).contains(&y) {
            image::Rgb([250, 250, 250])
        } else {
            image::Rgb([(x + 40) as u8, (y * 2) as u8, 60])
        }
    });
    let dir = tempfile::tempdir().unwrap();
    let jpeg = dir.path().join("camera.jpg");
    picture.save(&jpeg).unwrap();
    let peer = Peer::spawn(json!({
        "endpoint": format!("tcp/127.0.0.1:{port}"),
        "domain": 7,
        "namespace": "/robot1",
        "laser_offset": [LASER_OFFSET.0, LASER_OFFSET.1, 0.2],
        "frames": frames_json(&frames),
        "map": map,
        "markers_topic": "/rescue_station/victims",
        "camera": {"file": jpeg.to_str().unwrap(), "format": "rgb8; jpeg compressed bgr8", "every": 10},
        "rate_hz": 200.0,
    }));
    peer.expect("peer: ready", Duration::from_secs(20));

    let app = StationApp::new(AppConfig::default());
    let mut h = common::station_harness_rendering(app);
    h.get_by_label("File").click();
    h.run();
    h.get_by_label("Connect to robot…").click();
    h.run();
    h.get_by_label("ROS 2 (rmw_zenoh)").click();
    h.run();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    for (field, text) in [
        ("Endpoint", endpoint.as_str()),
        ("Domain", "7"),
        ("Namespace", "/robot1"),
    ] {
        h.get_by_label(field).click();
        h.run();
        h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::A);
        h.run();
        h.get_by_label(field).type_text(text);
        h.run();
    }
    h.get_by_label("Connect").click();
    h.run_steps(3);
    assert!(
        h.query_by_label("Connect to a robot").is_none(),
        "the dialog closes on success: {:?}",
        h.state().state.notices
    );
    peer.expect("peer: done", Duration::from_secs(30));

    let native = native_map(&frames, MapperConfig::default());
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        h.step();
        let done = h.state().state.robot().is_some_and(|r| {
            r.id == "ros2:/robot1"
                && r.path.len() == frames.len()
                && r.layers.iter().any(|l| l.source == LayerSource::Ros)
                && r.layers.iter().any(|l| {
                    l.source == LayerSource::Fallback
                        && l.grid.first_difference(native.grid()).is_none()
                })
        });
        if done {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the ROS 2 robot's maps did not reach the window: {:?}",
            h.state()
                .state
                .robots
                .iter()
                .map(|r| (&r.id, r.layers.len(), r.path.len()))
                .collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let r = h.state().state.robot().unwrap();
    assert_eq!(r.health.present, Some(true));
    assert!(
        r.health.streams.iter().any(|s| s.name == "/robot1/scan"),
        "{:?}",
        r.health.streams
    );
    assert_eq!(
        r.shown().map(|l| l.source.clone()),
        Some(LayerSource::Ros),
        "the robot's own map is shown"
    );
    // The camera stream is decoded and shown in its panel.
    let frame = r.camera.clone().expect("a camera frame");
    assert_eq!((frame.width, frame.height), (160, 120));
    assert_eq!(frame.topic, "/robot1/camera/image_raw/compressed");
    let px = |x: u32, y: u32| {
        let k = ((y * 160 + x) * 4) as usize;
        [frame.rgba[k], frame.rgba[k + 1], frame.rgba[k + 2]]
    };
    assert!(px(80, 60).iter().all(|&c| c > 230), "{:?}", px(80, 60));
    assert!(
        px(10, 100)[1] > 170 && px(10, 100)[2] < 100,
        "{:?}",
        px(10, 100)
    );
    h.run_steps(2);
    h.get_by_label("Camera");
    assert_eq!(
        h.state().camera_ui_state().shown(),
        Some(("ros2:/robot1", frame.seq))
    );
    // Keep a picture of the window for people to look at.
    match h.render() {
        Ok(img) => {
            let keep = Path::new(env!("CARGO_TARGET_TMPDIR")).join("ros2-window.png");
            if img.save(&keep).is_ok() {
                eprintln!("window picture kept at {}", keep.display());
            }
        }
        Err(e) => eprintln!("no window picture (renderer): {e}"),
    }

    // Drop a victim on the map: ROS tools get it, in the frame of the shown map.
    h.get_by_label("Victim (V)").click();
    h.run_steps(3);
    h.get_by_label("Map").click();
    h.run_steps(3);
    let victim = h.state().state.annotations().markers()[0].clone();
    assert_eq!(victim.robot_id.as_deref(), Some("ros2:/robot1"));
    let deadline = Instant::now() + Duration::from_secs(10);
    let arr = loop {
        h.step();
        if let Ok(line) = peer.lines.recv_timeout(Duration::from_millis(50))
            && line.contains("Victim 1")
        {
            let arr: serde_json::Value =
                serde_json::from_str(line.trim_start_matches("peer: markers ")).unwrap();
            break arr;
        }
        assert!(Instant::now() < deadline, "no MarkerArray with the victim");
    };
    assert_eq!(arr[1][0], "victims");
    assert_eq!(arr[1][4], "map", "in the frame of the map shown");
    let (x, y) = (arr[1][5].as_f64().unwrap(), arr[1][6].as_f64().unwrap());
    assert!((x - victim.x).abs() < 1e-9 && (y - victim.y).abs() < 1e-9);
}

/// Teleoperation set-points reach a ROS 2 robot as `geometry_msgs/Twist` on rmw_zenoh, and as
/// `TwistStamped` through zenoh-bridge-ros2dds keys, decoded by the third-party side.
#[test]
fn teleop_set_points_reach_the_robot_as_twist_and_twist_stamped() {
    use rescue_station::ros2::cmd_vel::TwistPublisher;
    for (format, stamped, ty) in [
        (KeyFormat::RmwZenoh, false, "geometry_msgs/msg/Twist"),
        (KeyFormat::Bridge, true, "geometry_msgs/msg/TwistStamped"),
    ] {
        let port = free_port();
        let peer = Peer::spawn(json!({
            "endpoint": format!("tcp/127.0.0.1:{port}"),
            "format": if format == KeyFormat::Bridge { "bridge" } else { "rmw" },
            "domain": 7,
            "namespace": "/robot1",
            "cmd_vel_topic": "cmd_vel",
            "cmd_vel_type": ty,
            "cmd_vel_only": true,
        }));
        peer.expect("peer: ready", Duration::from_secs(20));
        let session = open_session(&SessionEndpoints {
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            ..SessionEndpoints::default()
        })
        .unwrap();
        let naming = Naming { format, domain: 7 };
        let mut p = TwistPublisher::new(&session, &naming, "/robot1/cmd_vel", stamped, "base_link")
            .unwrap();
        // Let the subscription route reach us before the first command.
        std::thread::sleep(Duration::from_millis(500));
        for k in 0..10 {
            p.publish(0.05 * f64::from(k), -0.1).unwrap();
            std::thread::sleep(Duration::from_millis(100));
        }
        p.publish(0.0, 0.0).unwrap();
        let mut got = Vec::new();
        while got.len() < 11 {
            let line = peer.expect("peer: cmd_vel", Duration::from_secs(5));
            let v: serde_json::Value =
                serde_json::from_str(line.trim_start_matches("peer: cmd_vel ")).unwrap();
            got.push(v);
        }
        for (k, v) in got.iter().take(10).enumerate() {
            assert!(
                (v[1].as_f64().unwrap() - 0.05 * k as f64).abs() < 1e-12,
                "{v}"
            );
            assert_eq!(v[2].as_f64(), Some(-0.1));
        }
        assert_eq!(
            (got[10][1].as_f64(), got[10][2].as_f64()),
            (Some(0.0), Some(0.0))
        );
        if stamped {
            assert_eq!(got[0][3], "base_link");
        } else {
            // rmw_zenoh's attachment: sequence numbers count up from 1.
            let seqs: Vec<i64> = got.iter().map(|v| v[4].as_i64().unwrap()).collect();
            assert_eq!(seqs, (1..=11).collect::<Vec<_>>());
        }
    }
}

/// A station window connected at start-up to the rmw_zenoh robot `/robot1` (domain 7) at `port`,
/// with the rest of its settings from `robot`.
fn ros2_window(
    port: u16,
    robot: Ros2Config,
) -> egui_kittest::Harness<'static, rescue_station::ui::app::StationApp> {
    use rescue_station::station::ros2_live::Ros2LiveConfig;
    use rescue_station::ui::app::{AppConfig, LiveChoice, StationApp};
    let app = StationApp::new(AppConfig {
        live: LiveChoice::Ros2(Box::new(Ros2LiveConfig {
            endpoints: SessionEndpoints {
                connect: vec![format!("tcp/127.0.0.1:{port}")],
                ..SessionEndpoints::default()
            },
            robot: Ros2Config {
                naming: Naming {
                    format: KeyFormat::RmwZenoh,
                    domain: 7,
                },
                namespace: "/robot1".into(),
                ..robot
            },
            markers_topic: None,
            cmd_vel_topic: "cmd_vel".into(),
            cmd_vel_stamped: false,
        })),
        ..AppConfig::default()
    });
    common::station_harness(app)
}

/// Driving a ROS 2 robot from the window: the held arrow key becomes `geometry_msgs/Twist` on the
/// robot's `cmd_vel` at the teleop rate, STOP sends a zero and keeps sending only zeros.
#[test]
fn the_window_drives_a_ros2_robot_with_twist_and_stop_sends_zero() {
    use egui::Key;
    use egui_kittest::kittest::Queryable;

    let port = free_port();
    let peer = Peer::spawn(json!({
        "endpoint": format!("tcp/127.0.0.1:{port}"),
        "domain": 7,
        "namespace": "/robot1",
        "cmd_vel_topic": "cmd_vel",
        "cmd_vel_only": true,
    }));
    peer.expect("peer: ready", Duration::from_secs(20));
    let mut h = ros2_window(port, Ros2Config::default());
    use common::frames_for;
    // The robot's liveliness tokens make it present: driving is enabled.
    let deadline = Instant::now() + Duration::from_secs(10);
    while !h.state().teleop().status().enabled {
        assert!(
            Instant::now() < deadline,
            "driving never enabled: {:?}",
            h.state().teleop().status()
        );
        frames_for(&mut h, Duration::from_millis(50));
    }
    assert_eq!(
        h.state().teleop().status().robot.as_deref(),
        Some("ros2:/robot1")
    );
    h.key_down(Key::ArrowUp);
    frames_for(&mut h, Duration::from_millis(1500));
    let stop_clicked_at = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    h.get_by_label("STOP").click();
    h.run_steps(2);
    frames_for(&mut h, Duration::from_millis(500));
    h.key_up(Key::ArrowUp);
    frames_for(&mut h, Duration::from_millis(100));

    let mut got: Vec<serde_json::Value> = Vec::new();
    while let Ok(line) = peer.lines.recv_timeout(Duration::from_millis(500)) {
        if let Some(v) = line.strip_prefix("peer: cmd_vel ") {
            got.push(serde_json::from_str(v).unwrap());
        }
    }
    let max_linear = rescue_station::station::teleop::TeleopConfig::default().max_linear;
    let ahead: Vec<&serde_json::Value> = got
        .iter()
        .filter(|v| v[1].as_f64() == Some(max_linear))
        .collect();
    // 1.5 s held at 10 Hz (fewer if this machine is too loaded to draw 10 frames a second).
    assert!(
        (8..=17).contains(&ahead.len()),
        "{} full-ahead set-points: {got:?}",
        ahead.len()
    );
    let t = |v: &serde_json::Value| v[0].as_f64().unwrap();
    let span = t(ahead[ahead.len() - 1]) - t(ahead[0]);
    let rate = (ahead.len() - 1) as f64 / span;
    assert!((6.0..=11.0).contains(&rate), "{rate:.1} Hz: {got:?}");
    eprintln!(
        "ROS 2 robot received {} full-ahead Twists at {rate:.2} Hz",
        ahead.len()
    );
    // After STOP only zeros reach the robot, although the key is still held (the set-point due
    // in the click's frame may precede the first zero).
    let zero = |v: &&serde_json::Value| v[1].as_f64() == Some(0.0) && v[2].as_f64() == Some(0.0);
    let after: Vec<&serde_json::Value> = got.iter().filter(|v| t(v) > stop_clicked_at).collect();
    let first_zero = after.iter().position(zero).expect("STOP sent no zero");
    assert!(first_zero <= 2, "{after:?}");
    assert!(
        after.len() - first_zero > 3,
        "zeros keep coming while latched: {after:?}"
    );
    assert!(after.iter().skip(first_zero).all(zero), "{after:?}");
    assert!(h.state().teleop().status().stop_latched);
}

/// With `--pose-correction scan-match`, a ROS 2 robot's scans go through the same matcher as the
/// native `map --pose-correction scan-match`: the same map, cell for cell, and the same poses.
#[test]
fn scan_matching_a_ros2_robot_matches_the_native_corrected_mapper() {
    use rescue_station::mapping::scanmatch::PoseCorrection;
    corrected_ros2_robot_matches_the_native_mapper(PoseCorrection::ScanMatch);
}

/// `graph` for a ROS 2 robot: its redraws run on the source's rebuild thread; at the end map and
/// path are the native `graph` mapper's.
#[test]
fn the_pose_graph_of_a_ros2_robot_matches_the_native_corrected_mapper() {
    use rescue_station::mapping::scanmatch::PoseCorrection;
    corrected_ros2_robot_matches_the_native_mapper(PoseCorrection::Graph);
}

fn corrected_ros2_robot_matches_the_native_mapper(
    mode: rescue_station::mapping::scanmatch::PoseCorrection,
) {
    use rescue_station::mapping::scanmatch::{CorrectedMapper, PoseCorrection, ScanMatchConfig};
    let frames = trajectory(120);
    let config = MapperConfig {
        resolution: 0.1,
        ..MapperConfig::default()
    };
    let port = free_port();
    let peer = scan_peer(port, &frames, 200.0);
    let session = open_session(&SessionEndpoints {
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..SessionEndpoints::default()
    })
    .unwrap();
    let robot = Ros2Robot::new(Ros2Config {
        naming: Naming {
            format: KeyFormat::RmwZenoh,
            domain: 7,
        },
        namespace: "/robot1".into(),
        mapper: config,
        pose_correction: mode,
        ..Ros2Config::default()
    })
    .unwrap();
    let source = Ros2Source::start(&session, robot, None).unwrap();
    peer.expect("peer: done", Duration::from_secs(30));
    let state = source.state().clone();
    assert!(wait_until(Duration::from_secs(10), || {
        lock(&state).scan_counters().inserted == frames.len() as u64
    }));
    // The native side: the same scans (as native_map builds them) through CorrectedMapper.
    let plain = native_map(&frames, config);
    let mut native = CorrectedMapper::new(config, mode, ScanMatchConfig::default()).unwrap();
    let mut poses: Vec<Pose2> = frames
        .iter()
        .map(|f| native.insert_scan(&native_scan(f)).pose)
        .collect();
    let mut st = lock(&state);
    if mode == PoseCorrection::Graph {
        st.finish_mapping();
        native.finish();
        poses = native
            .trajectory()
            .unwrap()
            .iter()
            .map(|p| p.pose)
            .collect();
        assert!(st.correction().graph_nodes > 0, "{:?}", st.correction());
        // The same account of how sure the poses are, for the window and the exports (up to
        // the float noise of the poses).
        let native_sigmas = native.position_sigmas_m();
        assert_eq!(st.position_sigmas().len(), frames.len());
        assert_eq!(native_sigmas.len(), frames.len());
        for (a, b) in st.position_sigmas().iter().zip(&native_sigmas) {
            assert!((a - b).abs() <= 1e-9 + 1e-6 * b, "{a} vs {b}");
        }
    }
    assert_eq!(st.correction().scans, frames.len() as u64);
    assert!(st.correction().matched > 100, "{:?}", st.correction());
    assert_eq!(st.mapper().grid().first_difference(native.grid()), None);
    // Equal up to the float noise of the tf quaternion round trip.
    let station_poses: Vec<Pose2> = st.path().poses().iter().map(|p| p.pose).collect();
    assert_eq!(station_poses.len(), poses.len());
    for (a, b) in station_poses.iter().zip(&poses) {
        let d = a.between(b);
        assert!(
            d.x.hypot(d.y) < 1e-9 && d.theta.abs() < 1e-9,
            "{a:?} vs {b:?}"
        );
    }
    assert!(
        plain.grid().first_difference(native.grid()).is_some(),
        "matching changed something (else this test shows nothing)"
    );
}

/// A ROS 2 robot mapped by the station's `graph` fallback mapper: the window's path comes with
/// the pose graph's account of it (the map view dots where it may be off), redraw by redraw,
/// until it covers every scan.
#[test]
fn the_window_shows_how_sure_a_ros2_robots_graph_path_is() {
    use rescue_station::mapping::scanmatch::PoseCorrection;
    use rescue_station::session::LayerSource;

    let frames = trajectory(120);
    let port = free_port();
    let peer = scan_peer(port, &frames, 100.0);
    let mut h = ros2_window(
        port,
        Ros2Config {
            mapper: MapperConfig {
                resolution: 0.1,
                ..MapperConfig::default()
            },
            pose_correction: PoseCorrection::Graph,
            ..Ros2Config::default()
        },
    );
    peer.expect("peer: done", Duration::from_secs(30));
    // The last redraw comes at most a second after the last scan (plus the redraw itself).
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        common::frames_for(&mut h, Duration::from_millis(50));
        let r = h.state().state.robot().unwrap();
        if r.path.len() == frames.len() && r.position_sigmas_m.len() == frames.len() {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the pose graph's account never covered the path: {} poses, {} sigmas",
            r.path.len(),
            r.position_sigmas_m.len()
        );
    }
    let r = h.state().state.robot().unwrap();
    assert!(
        r.layers.iter().any(|l| l.source == LayerSource::Fallback),
        "{:?}",
        r.layers.iter().map(|l| &l.name).collect::<Vec<_>>()
    );
    let sigmas = &r.position_sigmas_m;
    // Relative to the start, which fixes the map: sure there, less sure further on.
    assert!(sigmas[0] < 1e-3, "{sigmas:?}");
    assert!(sigmas.iter().all(|s| s.is_finite() && *s >= 0.0));
    let last = sigmas[sigmas.len() - 1];
    assert!(last > sigmas[0] && last < 1.0, "{sigmas:?}");
}
