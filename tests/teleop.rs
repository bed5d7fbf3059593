//! Teleoperation over the real link: a station's `Teleop` publishing through
//! `NativeCommandSink` on its Zenoh session, the real simulated robot (`sim::spawn_loopback`, real
//! time) obeying `cmd_vel`. Loopback TCP only.

mod common;

use std::time::{Duration, Instant};

use rescue_station::link::protocol::{self, CmdVelMsg, PROTOCOL_VERSION, Stream};
use rescue_station::link::{NativeCommandSink, StationConfig, StationLink};
use rescue_station::sim::{self, PilotMode, SimConfig, SimHandle, Twist};
use rescue_station::station::teleop::{DriveInput, DriveTarget, Teleop, TeleopConfig};
use zenoh::Wait;

fn start(id: &str, seed: u64) -> (SimHandle, StationLink) {
    let (sim, st) = sim::spawn_loopback(
        SimConfig {
            robot_id: id.into(),
            seed,
            ..SimConfig::default()
        },
        StationConfig::default(),
    )
    .unwrap();
    let ok = wait_for(Duration::from_secs(10), || {
        st.lock_state().robot(id).is_some_and(|r| r.health.present)
    });
    assert!(ok, "robot {id} never appeared on the station");
    (sim, st)
}

fn wait_for(timeout: Duration, cond: impl FnMut() -> bool) -> bool {
    common::wait_for_every(timeout, Duration::from_millis(2), cond)
}

fn teleop(id: &str) -> Teleop {
    let mut t = Teleop::new(TeleopConfig::default());
    t.set_target(DriveTarget::Robot {
        id: id.into(),
        link_up: true,
    });
    t
}

/// Ticks the teleop every 2 ms for `d` (as the GUI does every frame).
fn drive_for(t: &mut Teleop, sink: &mut NativeCommandSink, d: Duration) {
    let until = Instant::now() + d;
    while Instant::now() < until {
        t.drive(Instant::now(), sink);
        std::thread::sleep(Duration::from_millis(2));
    }
}

const FORWARD: DriveInput = DriveInput {
    forward: true,
    back: false,
    left: false,
    right: false,
    slow: false,
};

/// Drives until the robot reports MANUAL with a non-zero set-point (the first commands may go out
/// before the robot's subscriber is known to the station's session).
fn take_over(sim: &SimHandle, t: &mut Teleop, sink: &mut NativeCommandSink, input: DriveInput) {
    t.set_input(input);
    let until = Instant::now() + Duration::from_secs(10);
    while Instant::now() < until {
        t.drive(Instant::now(), sink);
        let s = sim.status();
        if s.mode == PilotMode::Manual && s.commanded != Twist::default() {
            return;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    panic!("the robot never went manual: {:?}", sim.status().commands);
}

fn raw_session(connect: &str) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    c.insert_json5("listen/endpoints", "[]").unwrap();
    c.insert_json5("connect/endpoints", &format!("[\"{connect}\"]"))
        .unwrap();
    zenoh::open(c).wait().unwrap()
}

fn heading(sim: &SimHandle) -> f64 {
    sim.with_world(|w| w.truth().theta).unwrap()
}

/// Waits until the sim's pilot output is zero; returns when that step was seen.
fn until_stopped(sim: &SimHandle, timeout: Duration) -> Option<Instant> {
    let until = Instant::now() + timeout;
    while Instant::now() < until {
        if sim.status().commanded == Twist::default() {
            return Some(Instant::now());
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    None
}

#[test]
fn set_points_arrive_at_the_rate_and_drive_the_robot_within_its_limits() {
    let (sim, st) = start("drive", 1);
    let mut sink = NativeCommandSink::new(st.session().clone());
    let mut t = teleop("drive");
    let turn = DriveInput {
        left: true,
        ..DriveInput::default()
    };
    take_over(&sim, &mut t, &mut sink, turn);
    let received0 = sim.commands().stats().received;
    let (th0, t0) = (heading(&sim), Instant::now());
    drive_for(&mut t, &mut sink, Duration::from_secs(3));
    let elapsed = t0.elapsed().as_secs_f64();
    let turned = rescue_station::mapping::geometry::normalize_angle(heading(&sim) - th0);
    // 1 rad/s for 3 s (the angle wraps: compare on the circle).
    let expected = rescue_station::mapping::geometry::normalize_angle(elapsed * 1.0);
    assert!(
        rescue_station::mapping::geometry::normalize_angle(turned - expected).abs() < 0.25,
        "turned {turned:.2} rad, expected {expected:.2}"
    );
    let arrivals: Vec<Instant> = sim
        .commands()
        .arrivals()
        .into_iter()
        .filter(|a| *a >= t0)
        .collect();
    let span = arrivals
        .last()
        .unwrap()
        .duration_since(arrivals[0])
        .as_secs_f64();
    let rate = (arrivals.len() - 1) as f64 / span;
    eprintln!(
        "cmd_vel received robot-side: {rate:.2} Hz over {span:.2} s ({} commands)",
        arrivals.len()
    );
    assert!((rate - 10.0).abs() < 1.0, "{rate} Hz");
    assert!(sim.commands().stats().received - received0 >= 28);

    // Forward: it moves, at most at the robot's limit.
    let d0 = sim.with_world(|w| w.travelled_m()).unwrap();
    t.set_input(FORWARD);
    let t1 = Instant::now();
    drive_for(&mut t, &mut sink, Duration::from_secs(1));
    let moved = sim.with_world(|w| w.travelled_m()).unwrap() - d0;
    let blocked = sim.with_world(|w| w.blocked_steps()).unwrap();
    assert!(moved > 0.2 || blocked > 0, "moved {moved} m");
    assert!(moved <= 0.5 * t1.elapsed().as_secs_f64() + 0.05, "{moved}");

    // A set-point above the limits (sent past the station's limits, straight on the sink) is
    // clamped by the robot.
    t.set_input(DriveInput::default());
    t.drive(Instant::now(), &mut sink);
    let clamped = Twist {
        linear: 0.0,
        angular: 1.0,
    };
    let ok = wait_for(Duration::from_secs(2), || {
        sink.publish(
            "drive",
            Twist {
                linear: 0.0,
                angular: 5.0,
            },
        )
        .unwrap();
        std::thread::sleep(Duration::from_millis(50));
        sim.status().commanded == clamped
    });
    assert!(ok, "not clamped: {:?}", sim.status().commanded);
    // An absurd one is refused before it leaves the station.
    assert!(
        sink.publish(
            "drive",
            Twist {
                linear: 50.0,
                angular: 0.0
            }
        )
        .is_err()
    );
    drop(st);
}

#[test]
fn the_robot_stops_within_the_dead_man_timeout_when_set_points_stop_or_the_station_vanishes() {
    let (sim, st) = start("deadman", 2);
    let mut sink = NativeCommandSink::new(st.session().clone());
    let mut t = teleop("deadman");
    let turn = DriveInput {
        left: true,
        ..DriveInput::default()
    };
    take_over(&sim, &mut t, &mut sink, turn);
    drive_for(&mut t, &mut sink, Duration::from_millis(500));
    // The station stops ticking with the key held (a frozen GUI): no release zero goes out.
    let last = sim.commands().latest().unwrap().received;
    let stopped = until_stopped(&sim, Duration::from_secs(3)).expect("never stopped");
    let latency = stopped.duration_since(last);
    eprintln!("dead-man stop after the last set-point: {latency:?}");
    assert!(
        latency >= Duration::from_millis(450) && latency <= Duration::from_millis(700),
        "{latency:?}"
    );
    let th = heading(&sim);
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(heading(&sim), th, "it moved after the dead-man stop");
    assert_eq!(sim.status().mode, PilotMode::Manual, "and it stays manual");

    // Driving again, then the station's session goes away mid-drive.
    drive_for(&mut t, &mut sink, Duration::from_millis(500));
    assert_ne!(sim.status().commanded, Twist::default());
    let last = sim.commands().latest().unwrap().received;
    drop(sink);
    drop(st);
    let stopped = until_stopped(&sim, Duration::from_secs(3)).expect("never stopped");
    let latency = stopped.duration_since(last);
    eprintln!("dead-man stop after the station vanished: {latency:?}");
    assert!(latency <= Duration::from_millis(700), "{latency:?}");
}

#[test]
fn stop_halts_the_robot_at_the_next_step_and_nothing_moves_while_latched() {
    let (sim, st) = start("estop", 3);
    let mut sink = NativeCommandSink::new(st.session().clone());
    let mut t = teleop("estop");
    let turn = DriveInput {
        left: true,
        ..DriveInput::default()
    };
    take_over(&sim, &mut t, &mut sink, turn);
    drive_for(&mut t, &mut sink, Duration::from_millis(500));
    let steps_before = sim.status().steps;
    let pressed = Instant::now();
    t.stop();
    assert_eq!(t.drive(Instant::now(), &mut sink), 1);
    let stopped = until_stopped(&sim, Duration::from_secs(1)).expect("STOP did not stop it");
    let latency = stopped.duration_since(pressed);
    let steps = sim.status().steps - steps_before;
    let arrived = sim
        .commands()
        .arrivals()
        .into_iter()
        .find(|a| *a >= pressed)
        .map(|a| a.duration_since(pressed));
    eprintln!(
        "STOP to zero set-point in the sim: {latency:?} ({steps} physics steps; the zero reached the robot after {arrived:?})"
    );
    assert!(latency < Duration::from_millis(200), "{latency:?}");
    assert!(steps <= 3, "{steps} steps after STOP");
    // Inputs held while latched: only zeros go out, nothing moves.
    let th = heading(&sim);
    let d = sim.with_world(|w| w.travelled_m()).unwrap();
    let n0 = sim.commands().stats().received;
    t.set_input(DriveInput {
        forward: true,
        left: true,
        ..DriveInput::default()
    });
    drive_for(&mut t, &mut sink, Duration::from_secs(1));
    assert_eq!(heading(&sim), th);
    assert_eq!(sim.with_world(|w| w.travelled_m()).unwrap(), d);
    assert!(sim.commands().stats().received > n0, "zeros keep coming");
    assert!(sim.commands().latest().unwrap().msg.is_zero());
    // Released (and the keys pressed anew): it drives again.
    t.release_stop();
    t.set_input(DriveInput::default());
    t.drive(Instant::now(), &mut sink);
    take_over(&sim, &mut t, &mut sink, turn);
}

#[test]
fn malformed_commands_are_counted_and_move_nothing() {
    let (sim, st) = start("garbage", 4);
    let mut sink = NativeCommandSink::new(st.session().clone());
    // Manual and at rest: one zero.
    assert!(wait_for(Duration::from_secs(5), || {
        sink.publish("garbage", Twist::default()).unwrap();
        std::thread::sleep(Duration::from_millis(20));
        sim.status().mode == PilotMode::Manual
    }));
    let th = heading(&sim);
    let d = sim.with_world(|w| w.travelled_m()).unwrap();
    let good = CmdVelMsg {
        seq: 1,
        timestamp: 0.0,
        linear: 0.4,
        angular: 0.5,
    };
    let mut wrong_version = protocol::encode(&good).unwrap();
    wrong_version[0] = PROTOCOL_VERSION + 1;
    let mut trailing = protocol::encode(&good).unwrap();
    trailing.push(7);
    let bad: Vec<Vec<u8>> = vec![
        Vec::new(),
        vec![PROTOCOL_VERSION],
        vec![0xff; 300],
        wrong_version,
        trailing,
        protocol::encode(&CmdVelMsg {
            angular: f64::NAN,
            ..good
        })
        .unwrap(),
        protocol::encode(&CmdVelMsg {
            linear: f64::INFINITY,
            ..good
        })
        .unwrap(),
        protocol::encode(&CmdVelMsg {
            linear: 40.0,
            ..good
        })
        .unwrap(),
    ];
    let raw = raw_session(&sim.locators()[0]);
    let key = protocol::key("garbage", Stream::CmdVel);
    let before = sim.commands().stats();
    // Until the raw session's route is up, puts may go nowhere: repeat until counted.
    let ok = wait_for(Duration::from_secs(5), || {
        for b in &bad {
            raw.put(&key, b.clone()).wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(50));
        sim.commands().stats().malformed > before.malformed
    });
    assert!(ok, "the robot never heard the raw session");
    std::thread::sleep(Duration::from_millis(300));
    let after = sim.commands().stats();
    let refused = after.malformed - before.malformed;
    assert!(
        refused >= bad.len() as u64 && refused % bad.len() as u64 == 0,
        "{refused} refused"
    );
    assert_eq!(after.received, before.received, "none was taken");
    assert_eq!(heading(&sim), th);
    assert_eq!(sim.with_world(|w| w.travelled_m()).unwrap(), d);
    assert!(!sim.is_finished(), "the sim thread survived");
    // The station does not count another station's commands against the robot.
    let st_errors = st
        .lock_state()
        .robot("garbage")
        .unwrap()
        .health
        .decode_errors;
    assert_eq!(st_errors, 0);
    // And a valid command still drives it.
    let steps = sim.status().steps;
    assert!(wait_for(Duration::from_secs(2), || {
        sink.publish(
            "garbage",
            Twist {
                linear: 0.0,
                angular: 0.5,
            },
        )
        .unwrap();
        std::thread::sleep(Duration::from_millis(20));
        sim.status().commanded.angular == 0.5
    }));
    assert!(sim.status().steps > steps);
    raw.close().wait().unwrap();
}
