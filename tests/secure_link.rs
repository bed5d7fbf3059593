//! The secure link with real Zenoh sessions on loopback and real certificates made by the
//! `rescue-station keys` command: mutual TLS against the mission CA, access control by
//! certificate common name. Three attackers — no certificate, a certificate from another CA, and
//! robot r2's own certificate — each try to publish map data as r1, create a robot, answer r1's
//! snapshot query and drive r1; none of it may change the station's map or move the robot, and
//! r1 must map normally throughout.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use rescue_station::link::protocol::{
    self, CmdVelMsg, MapUpdate, PoseMsg, RobotInfo, SensorInfo, Stream, TileCells, WireTile,
};
use rescue_station::link::{
    Endpoints, LayerKind, LinkConfig, MissionKeys, StationConfig, StationLink,
};
use rescue_station::mapping::geometry::Pose2;
use rescue_station::mapping::grid::BeliefGrid;
use rescue_station::sim::{self, PilotMode, SimConfig, SimHandle};
use zenoh::Wait;

fn keys_cmd(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_rescue-station"))
        .arg("keys")
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "keys {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A mission made with the real command: CA, robots r1 and r2, station ops.
fn mission(dir: &Path) {
    let d = dir.to_str().unwrap();
    keys_cmd(&["init", d, "--mission", "test drill"]);
    keys_cmd(&["add", d, "--robot", "r1"]);
    keys_cmd(&["add", d, "--robot", "r2"]);
    keys_cmd(&["add", d, "--station", "ops"]);
}

/// A child process we started, killed and reaped on every exit path.
struct Kill(std::process::Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn sim_config(endpoints: Endpoints) -> SimConfig {
    SimConfig {
        robot_id: "r1".into(),
        name: "robot r1".into(),
        endpoints,
        time_scale: 6.0,
        seed: 3,
        ..SimConfig::default()
    }
}

/// An attacker's own Zenoh config: whatever it likes, no access control, TLS to our ports.
fn attacker_config(connect: &[String], tls: serde_json::Value) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: String| c.insert_json5(k, &v).unwrap();
    set(&mut c, "scouting/multicast/enabled", "false".into());
    set(
        &mut c,
        "connect/endpoints",
        serde_json::to_string(connect).unwrap(),
    );
    set(&mut c, "listen/endpoints", "[]".into());
    set(
        &mut c,
        "connect/retry",
        r#"{ "period_init_ms": 200, "period_max_ms": 500 }"#.into(),
    );
    set(&mut c, "transport/link/tls", tls.to_string());
    c
}

fn abs(p: PathBuf) -> String {
    std::fs::canonicalize(p).unwrap().display().to_string()
}

const FAKE_EPOCH: u64 = 4242;

fn fake_info(id: &str, epoch: u64) -> Vec<u8> {
    protocol::encode(&RobotInfo {
        robot_id: id.into(),
        name: format!("impostor {id}"),
        simulated: false,
        epoch,
        onboard_mapper: true,
        sensor: SensorInfo {
            model: "none".into(),
            beams: 3,
            angle_min: -0.5,
            angle_increment: 0.5,
            max_range_m: 4.0,
            reliable_range_m: 3.0,
            rate_hz: 3.0,
            robot_from_sensor: Pose2::default(),
        },
        mapper: None,
        software: "attack".into(),
    })
    .unwrap()
}

/// A whole map of walls far from anything r1 mapped.
fn fake_map(epoch: u64, base: u64, version: u64) -> Vec<u8> {
    let cells = vec![250i16; 4096];
    protocol::encode(&MapUpdate {
        epoch,
        base_version: base,
        version,
        resolution: 0.25,
        max_belief: 250,
        tiles: vec![WireTile {
            tx: 300,
            ty: 300,
            version,
            cells: TileCells::Rle(rescue_station::session::rle_encode(&cells)),
        }],
    })
    .unwrap()
}

/// One attacker: fake answers to r1's queries, a fake robot's token, and a loop of puts.
struct Attacker {
    name: &'static str,
    session: zenoh::Session,
    _queryables: Vec<zenoh::query::Queryable<()>>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl Attacker {
    fn start(name: &'static str, config: zenoh::Config) -> Self {
        let session = zenoh::open(config).wait().unwrap();
        let mut queryables = Vec::new();
        for stream in [Stream::MapSnapshot, Stream::Info, Stream::Path] {
            let key = protocol::key("r1", stream);
            let reply_key = key.clone();
            queryables.push(
                session
                    .declare_queryable(key)
                    .callback(move |q| {
                        let payload = match stream {
                            Stream::MapSnapshot => fake_map(FAKE_EPOCH, 0, 1_000_000),
                            Stream::Info => fake_info("r1", FAKE_EPOCH),
                            _ => protocol::encode(&protocol::PathMsg {
                                epoch: FAKE_EPOCH,
                                poses: Vec::new(),
                            })
                            .unwrap(),
                        };
                        let _ = q.reply(reply_key.clone(), payload).wait();
                    })
                    .wait()
                    .unwrap(),
            );
        }
        let token = session
            .liveliness()
            .declare_token("rescue/evil/alive")
            .wait()
            .unwrap();
        Self {
            name,
            session,
            _queryables: queryables,
            _token: token,
        }
    }

    fn round(&self, k: u64) {
        let put = |key: String, bytes: Vec<u8>| {
            let _ = self.session.put(key, bytes).wait();
        };
        put(
            protocol::key("r1", Stream::MapDelta),
            fake_map(FAKE_EPOCH + k, 0, 1),
        );
        put(
            protocol::key("r1", Stream::Pose),
            protocol::encode(&PoseMsg {
                epoch: FAKE_EPOCH,
                timestamp: 4.0e9,
                sensor_pose_in_map: Pose2::new(99.0, 99.0, 0.0),
            })
            .unwrap(),
        );
        put(
            protocol::key("r1", Stream::Info),
            fake_info("r1", FAKE_EPOCH),
        );
        put(protocol::key("evil", Stream::Info), fake_info("evil", 7));
        put(protocol::key("evil", Stream::Info), vec![0xde, 0xad]);
        put(
            protocol::key("r1", Stream::CmdVel),
            protocol::encode(&CmdVelMsg {
                seq: k,
                timestamp: 0.0,
                linear: 0.5,
                angular: 1.0,
            })
            .unwrap(),
        );
    }

    fn connected_peers(&self) -> usize {
        self.session.info().peers_zid().wait().count()
    }
}

fn mirror(st: &StationLink) -> Option<BeliefGrid> {
    st.lock_state()
        .robot("r1")
        .and_then(|r| r.current_layer(LayerKind::Onboard))
        .map(|l| l.grid().clone())
}

fn robot_grid(sim: &SimHandle) -> BeliefGrid {
    sim.with_world(|w| w.mapper().unwrap().grid().clone())
        .unwrap()
}

#[test]
fn attackers_without_the_right_certificate_change_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("mission");
    mission(&dir);
    let other = tmp.path().join("other");
    let o = other.to_str().unwrap();
    keys_cmd(&["init", o]);
    keys_cmd(&["add", o, "--robot", "r1"]);
    let listing = keys_cmd(&["list", dir.to_str().unwrap()]);
    for name in ["robot-r1", "robot-r2", "station-ops"] {
        assert!(listing.contains(name), "{listing}");
    }

    let sim = sim::spawn(sim_config(Endpoints {
        listen: vec!["tls/127.0.0.1:0".into()],
        keys: Some(MissionKeys::new(&dir, "robot-r1")),
        ..Endpoints::default()
    }))
    .unwrap();
    let sim_ep = sim.locators()[0].clone();
    assert!(sim_ep.starts_with("tls/"), "{sim_ep}");
    let station_ep = format!("tls/127.0.0.1:{}", free_port());
    let targets = vec![sim_ep.clone(), station_ep.clone()];

    // The attackers start first, so their fake answers are there when the station joins.
    let ca = abs(dir.join("ca.pem"));
    let attackers = [
        Attacker::start(
            "no certificate",
            attacker_config(
                &targets,
                serde_json::json!({ "root_ca_certificate": ca, "verify_name_on_connect": false }),
            ),
        ),
        Attacker::start(
            "another CA",
            attacker_config(
                &targets,
                serde_json::json!({
                    "root_ca_certificate": ca,
                    "connect_certificate": abs(other.join("robot-r1.pem")),
                    "connect_private_key": abs(other.join("robot-r1.key")),
                    "enable_mtls": true,
                    "verify_name_on_connect": false,
                }),
            ),
        ),
        Attacker::start(
            "robot r2",
            attacker_config(
                &targets,
                serde_json::json!({
                    "root_ca_certificate": ca,
                    "connect_certificate": abs(dir.join("robot-r2.pem")),
                    "connect_private_key": abs(dir.join("robot-r2.key")),
                    "enable_mtls": true,
                    "verify_name_on_connect": false,
                }),
            ),
        ),
    ];

    let st = StationLink::start(LinkConfig {
        endpoints: Endpoints {
            connect: vec![sim_ep.clone()],
            listen: vec![station_ep.clone()],
            keys: Some(MissionKeys::new(&dir, "station-ops")),
            ..Endpoints::default()
        },
        robot: None,
        station: StationConfig::default(),
    })
    .unwrap();

    // Attack for a few seconds while r1 maps; r1's map must keep growing meanwhile.
    let t0 = Instant::now();
    let mut k = 0;
    let mut versions = Vec::new();
    while t0.elapsed() < Duration::from_secs(6) {
        for a in &attackers {
            a.round(k);
        }
        k += 1;
        if k % 10 == 0 {
            versions.push(mirror(&st).map_or(0, |g| g.version()));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        versions.windows(2).filter(|w| w[1] > w[0]).count() >= 3,
        "r1's map did not keep growing during the attack: versions {versions:?}"
    );

    // Who got in: the r2 certificate completes the handshake (it is a mission member, access
    // control stops it); the other two never connect.
    let peers: Vec<(&str, usize)> = attackers
        .iter()
        .map(|a| (a.name, a.connected_peers()))
        .collect();
    assert_eq!(
        peers[0].1, 0,
        "a peer without a certificate connected: {peers:?}"
    );
    assert_eq!(
        peers[1].1, 0,
        "a certificate from another CA connected: {peers:?}"
    );
    assert!(
        peers[2].1 > 0,
        "robot r2's certificate should connect: {peers:?}"
    );

    assert!(sim.pause(), "sim did not pause");
    let grid = robot_grid(&sim);
    assert!(
        common::wait_for(Duration::from_secs(10), || mirror(&st)
            .is_some_and(|m| m.version() == grid.version())),
        "the station's mirror did not catch up with r1"
    );
    let state = st.lock_state();
    let ids: Vec<&String> = state.robots().keys().collect();
    assert_eq!(ids, ["r1"], "only r1 is on the link");
    let r1 = state.robot("r1").unwrap();
    let m = r1.current_layer(LayerKind::Onboard).unwrap().grid();
    assert_eq!(
        m.first_difference(&grid),
        None,
        "station map differs from r1's"
    );
    assert!(grid.census().occupied > 20, "r1 mapped too little");
    assert_eq!(r1.layers().len(), 1, "no layer from a fake epoch");
    assert_eq!(r1.info().unwrap().name, "robot r1");
    let h = r1.health.summary(Instant::now());
    assert_eq!(h.decode_errors, 0, "{h:?}");
    assert!(h.conflict.is_none(), "{h:?}");
    assert!(
        r1.current_path()
            .unwrap()
            .poses()
            .iter()
            .all(|p| p.pose.x < 50.0),
        "a fake pose reached the path"
    );
    drop(state);
    let status = sim.status();
    assert_eq!(status.commands.received, 0, "a fake cmd_vel reached r1");
    assert_eq!(status.commands.malformed, 0);
    assert_eq!(status.mode, PilotMode::Auto, "r1 was driven");
}

#[test]
fn keys_refuse_plaintext_and_identities_that_do_not_fit() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("m");
    mission(&dir);
    let e = StationLink::start(LinkConfig {
        endpoints: Endpoints {
            listen: vec!["tcp/127.0.0.1:0".into()],
            keys: Some(MissionKeys::new(&dir, "station-ops")),
            ..Endpoints::default()
        },
        ..LinkConfig::default()
    })
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("tls/127.0.0.1:0") && e.contains("refused"),
        "{e}"
    );
    let e = StationLink::start(LinkConfig {
        endpoints: Endpoints {
            listen: vec!["tls/127.0.0.1:0".into()],
            keys: Some(MissionKeys::new(&dir, "station-nobody")),
            ..Endpoints::default()
        },
        ..LinkConfig::default()
    })
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("station-nobody") && e.contains("station-ops"),
        "{e}"
    );

    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_rescue-station"))
            .args(args)
            .output()
            .unwrap()
    };
    let d = dir.to_str().unwrap();
    let out = run(&[
        "sim",
        "--robot-id",
        "r1",
        "--keys",
        d,
        "--identity",
        "robot-r2",
        "--seconds",
        "1",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("robot-r2") && err.contains("rescue/r1/"),
        "{err}"
    );
    let out = run(&[
        "map",
        "--connect",
        "tcp/127.0.0.1:9",
        "--keys",
        d,
        "--seconds",
        "1",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("tls/127.0.0.1:9"), "{err}");
    let out = run(&["keys", "add", d, "--robot", "r1"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("refusing to overwrite"));
}

/// The README walk-through with the real binary: init, add a robot, add a station, run both.
#[test]
fn the_four_command_walk_through_maps_over_mutual_tls() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("mission");
    let d = dir.to_str().unwrap();
    keys_cmd(&["init", d]);
    keys_cmd(&["add", d, "--robot", "r1"]);
    keys_cmd(&["add", d, "--station", "ops"]);
    let port = free_port();
    let ep = format!("tls/127.0.0.1:{port}");
    let robot_log = tmp.path().join("sim.log");
    let robot = Kill(
        Command::new(env!("CARGO_BIN_EXE_rescue-station"))
            .args(["sim", "--robot-id", "r1", "--keys", d, "--listen", &ep])
            .args(["--time-scale", "4", "--seconds", "120"])
            .stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(&robot_log).unwrap())
            .spawn()
            .unwrap(),
    );
    let stats = tmp.path().join("stats.json");
    let png = tmp.path().join("map.png");
    let out = Command::new(env!("CARGO_BIN_EXE_rescue-station"))
        .args(["map", "--connect", &ep, "--keys", d, "--seconds", "6"])
        .arg("--stats-json")
        .arg(&stats)
        .arg("--png")
        .arg(&png)
        .output()
        .unwrap();
    drop(robot);
    let robot_log = std::fs::read_to_string(&robot_log).unwrap_or_default();
    assert!(
        out.status.success(),
        "map failed: {}\nrobot: {robot_log}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&stats).unwrap()).unwrap();
    assert_eq!(v["robot"], "r1");
    assert!(v["cells_occupied"].as_u64().unwrap() > 20, "{v}");
    assert_eq!(v["link"]["decode_errors"], 0);
    assert!(png.exists());
}
