//! Evidence in the station window (egui_kittest, AccessKit labels): the built-in simulated robot
//! stands in front of a victim sign and streams its camera over the real Zenoh link; the flight
//! recorder records the session to MCAP. Dropping a victim keeps that frame, the moment and the
//! pose; "Show in recording" opens the recording at the marker's moment; in the replay a marker
//! gets the replay's time, and "Use current frame" takes another frame as the picture.

mod common;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use rescue_station::sim::camera::is_victim_magenta;
use rescue_station::sim::{Arena, PilotKind, SimConfig};
use rescue_station::station::recorder::RecorderConfig;
use rescue_station::ui::app::{AppConfig, LiveChoice, StationApp};

use common::frames_for;

/// A room with the robot at its west end looking east at a victim sign 1.6 m ahead.
fn arena() -> Arena {
    Arena::from_json(
        r#"{"format":"rescue-station-arena","version":1,
            "walls":[[-1,-2,5,-2],[5,-2,5,2],[5,2,-1,2],[-1,2,-1,-2],[3,-0.8,3,0.8]],
            "victims":[{"x":1.6,"y":0.0,"label":"ahead of the robot"}],
            "start":{"x":0,"y":0,"theta":0}}"#,
        "evidence-room.json",
    )
    .unwrap()
}

/// The station window, taller than the default harness so the marker editor (picture, buttons)
/// fits without scrolling.
fn harness(app: StationApp) -> Harness<'static, StationApp> {
    Harness::builder()
        .with_size([1280.0, 1000.0])
        .with_max_steps(30)
        .with_context_setup(rescue_station::ui::apply_theme)
        .build_ui_state(|ui, app: &mut StationApp| app.show(ui), app)
}

fn wait_until(
    h: &mut Harness<'_, StationApp>,
    what: &str,
    limit: Duration,
    mut done: impl FnMut(&StationApp) -> bool,
) {
    let until = Instant::now() + limit;
    while !done(h.state()) {
        assert!(
            Instant::now() < until,
            "{what} within {limit:?}; notices: {:?}",
            h.state().state.notices
        );
        frames_for(h, Duration::from_millis(50));
    }
}

fn magenta(jpeg: &[u8]) -> usize {
    let (_, _, rgba) = rescue_station::mapping::camera::decode("jpeg", jpeg).unwrap();
    rgba.chunks_exact(4)
        .filter(|p| is_victim_magenta([p[0], p[1], p[2]]))
        .count()
}

#[test]
fn a_victim_keeps_its_frame_moment_and_pose_and_shows_in_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let app = StationApp::new(AppConfig {
        live: LiveChoice::Simulated,
        sim: SimConfig {
            arena: arena(),
            pilot: PilotKind::Still,
            ..SimConfig::default()
        },
        data_dir: Some(data.clone()),
        record: Some(RecorderConfig::in_data_dir(&data)),
        ..AppConfig::default()
    });
    let mut h = harness(app);
    wait_until(
        &mut h,
        "camera frames, a map and a recording",
        Duration::from_secs(40),
        |app| {
            app.recorder().is_some()
                && app.state.robot().is_some_and(|r| {
                    r.camera.is_some()
                        && r.timeline.is_some()
                        && r.shown().is_some_and(|l| l.grid.tile_count() > 0)
                })
        },
    );
    let recording: PathBuf = h.state().recorder().unwrap().path().to_path_buf();
    assert!(recording.starts_with(data.join("recordings")));
    // A few seconds of run, so the marker's moment is well inside the recording.
    frames_for(&mut h, Duration::from_secs(3));
    h.get_by_label("Camera");

    // The camera shows the victim sign: drop a victim.
    let frame = h.state().state.robot().unwrap().camera.clone().unwrap();
    assert!(magenta(&frame.data) > 150, "the camera shows the sign");
    h.get_by_label("Victim (V)").click();
    h.run_steps(4);
    h.get_by_label("Map").click();
    h.run_steps(4);
    let now_robot = h.state().state.robot().unwrap().timeline.clone().unwrap();
    let m = h.state().state.annotations().markers()[0].clone();
    let e = m.evidence.clone().expect("the victim has evidence");
    let p = e.picture.clone().expect("and a picture");
    // The picture is the frame (the still robot's frames are byte for byte the same), with its stamp.
    assert_eq!(
        p.jpeg,
        frame.data.to_vec(),
        "the picture equals the camera frame"
    );
    assert_eq!((p.width, p.height), (320, 240));
    assert!(magenta(&p.jpeg) > 150);
    let time = e.time.expect("the moment on the robot's clock");
    assert!(
        (time - p.time).abs() < 2.0 && time <= now_robot.time_s + 1e-9,
        "marker at {time}, frame at {}, robot now {}",
        p.time,
        now_robot.time_s
    );
    let pose = e.pose.expect("the robot's pose");
    let robot_pose = h.state().state.robot().unwrap().pose().unwrap();
    assert!(
        (pose.x - robot_pose.x).abs() < 0.05 && (pose.y - robot_pose.y).abs() < 0.05,
        "{pose:?} vs {robot_pose:?}"
    );
    assert!(
        (pose.x - 0.1).abs() < 0.1,
        "the laser of the robot at the start: {pose:?}"
    );
    assert_eq!(
        e.recording.as_deref(),
        Some(recording.display().to_string().as_str())
    );
    let offset = e.offset_s.expect("how far into the recording");
    assert!(offset > 2.0 && offset < 60.0, "{offset}");
    // The editor shows the picture and when and by whom it was seen.
    h.get_by_label("Marker picture");
    h.get_by_label_contains("Seen at 00:00:");
    h.get_by_label_contains("by Simulated robot");

    // Show in recording: the recording being written opens in the replay at the marker's moment.
    h.get_by_label("Show in recording").click();
    h.run_steps(4);
    wait_until(
        &mut h,
        "the recording replayed at the marker",
        Duration::from_secs(30),
        |app| {
            app.sources.iter().any(|s| {
                matches!(s, rescue_station::station::source::Source::Replay(_))
                    && s.status() != rescue_station::station::source::SourceStatus::Idle
            }) && app.state.robot().is_some_and(|r| r.id.starts_with("mcap:"))
        },
    );
    // Let the replay map up to the position.
    frames_for(&mut h, Duration::from_secs(1));
    {
        let app = h.state_mut();
        let replay = app.replay_mut().expect("a replay");
        assert!(!replay.is_playing(), "paused on the moment");
        assert!(
            (replay.time_s() - time).abs() <= 0.5,
            "replay at {} for a marker at {time}",
            replay.time_s()
        );
        assert!(
            (replay.position_s() - offset).abs() <= 0.5,
            "replay position {} vs the marker's {offset} s into the recording",
            replay.position_s()
        );
        let last = replay.latest_scan().expect("scans mapped").timestamp;
        assert!(
            last <= time + 1e-6 && time - last <= 0.5,
            "the last scan shown is at {last}, the marker at {time}"
        );
    }
    let state = &h.state().state;
    assert!(
        state.visible_markers().any(|v| v.id == m.id),
        "the live robot's marker is on the replayed map"
    );
    assert_eq!(state.selection, Some(m.id));

    // In the replay: another frame becomes the picture.
    {
        let replay = h.state_mut().replay_mut().unwrap();
        replay.seek(1.0);
    }
    frames_for(&mut h, Duration::from_millis(500));
    let replayed = h
        .state()
        .state
        .robot()
        .unwrap()
        .camera
        .clone()
        .expect("recorded frames shown");
    assert!((replayed.stamp_s - time).abs() > 0.5, "another moment");
    h.get_by_label("Use current frame").click();
    h.run_steps(4);
    let e2 = h
        .state()
        .state
        .annotations()
        .get(m.id)
        .unwrap()
        .evidence
        .clone()
        .unwrap();
    let p2 = e2.picture.unwrap();
    assert_eq!(p2.jpeg, replayed.data.to_vec());
    assert_eq!(p2.time, replayed.stamp_s);
    assert_eq!(e2.time, Some(time), "the marker's moment stays");

    // A victim dropped in the replay takes the replay's time and the recording.
    let replay_time = h.state_mut().replay_mut().unwrap().time_s();
    h.state_mut().state.view.pan_by_screen([150.0, 0.0]);
    h.get_by_label("Victim (V)").click();
    h.run_steps(4);
    h.get_by_label("Map").click();
    h.run_steps(4);
    let v2 = h.state().state.annotations().markers()[1].clone();
    let e3 = v2.evidence.unwrap();
    assert!(
        (e3.time.unwrap() - replay_time).abs() < 0.5,
        "{e3:?} vs {replay_time}"
    );
    assert!((e3.offset_s.unwrap() - 1.0).abs() < 0.5, "{e3:?}");
    assert_eq!(
        e3.recording.as_deref(),
        Some(recording.display().to_string().as_str())
    );
    assert!(v2.robot_id.unwrap().starts_with("mcap:"));
    // Picked in the list during the replay of its recording, the marker brings the replay back
    // to its moment.
    h.get_by_label_contains("Victim 1 (no note)").click();
    h.run_steps(4);
    {
        let replay = h.state_mut().replay_mut().unwrap();
        assert!(
            (replay.time_s() - time).abs() <= 0.5 && !replay.is_playing(),
            "replay at {} after picking the marker at {time}",
            replay.time_s()
        );
    }
    assert!(
        h.state().state.robot().unwrap().id.starts_with("mcap:"),
        "the replayed map stays in view: it shows the marker"
    );

    // The marker edits are in the recording too, with their times.
    h.state_mut().shutdown();
    let rec = rescue_station::record::read_recording(&recording).unwrap();
    assert!(
        rec.truncated.is_none(),
        "finished cleanly: {:?}",
        rec.truncated
    );
    assert!(
        rec.messages
            .iter()
            .any(|m| m.stream == rescue_station::link::Stream::Camera)
    );
    let edits: Vec<serde_json::Value> = rec
        .json
        .iter()
        .filter(|(topic, _, _)| topic == rescue_station::station::recorder::ANNOTATIONS_TOPIC)
        .map(|(_, _, json)| serde_json::from_slice(json).unwrap())
        .collect();
    assert!(
        edits.iter().any(|e| e["op"] == "upsert"
            && e["marker"]["evidence"]["picture"]["jpeg_bytes"].as_u64() > Some(1000)),
        "{edits:?}"
    );
}

/// A recording on disk: 30 scans at 3 Hz in a corridor and a camera frame per second.
fn write_recording(path: &std::path::Path) {
    use rescue_station::link::protocol::{self, CameraMsg, ScanMsg};
    use rescue_station::link::{RawKind, RawMessage, Stream};
    use rescue_station::mapping::geometry::Pose2;
    use rescue_station::mapping::scan::LaserScan;
    use rescue_station::sim::camera::{CameraModel, encode_jpeg, render};
    let mut rec = rescue_station::record::McapRecorder::create(path).unwrap();
    let raw = |stream: Stream, payload: Vec<u8>| RawMessage {
        key: protocol::key("r7", stream),
        robot: "r7".into(),
        stream,
        kind: RawKind::Sample,
        payload,
        received: std::time::SystemTime::now(),
    };
    let model = CameraModel::default();
    let (img, _) = render(&model, &arena(), &Pose2::new(0.12, 0.0, 0.0), 0.0);
    let jpeg = encode_jpeg(&img, 80).unwrap();
    for k in 0..30u32 {
        let t = 1_780_000_000.0 + f64::from(k) / 3.0;
        let scan = LaserScan {
            timestamp: t,
            angle_min: -1.4,
            angle_increment: 0.05,
            ranges: vec![1.5; 57],
            sensor_pose_in_map: Pose2::new(0.02 * f64::from(k), 0.0, 0.0),
            odom_pose: None,
        };
        let msg = ScanMsg::from_scan(1, u64::from(k), &scan);
        rec.write(&raw(Stream::Scan, protocol::encode(&msg).unwrap()))
            .unwrap();
        if k % 3 == 0 {
            let cam = CameraMsg {
                epoch: 1,
                seq: u64::from(k / 3),
                timestamp: t,
                format: "jpeg".into(),
                width: 320,
                height: 240,
                hfov: model.hfov_rad,
                robot_pose_in_map: scan.sensor_pose_in_map,
                data: jpeg.clone(),
            };
            rec.write(&raw(Stream::Camera, protocol::encode(&cam).unwrap()))
                .unwrap();
        }
    }
    rec.finish().unwrap();
}

#[test]
fn file_recent_recordings_lists_the_flight_recordings_and_opens_one() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let config = RecorderConfig::in_data_dir(&data);
    std::fs::create_dir_all(&config.dir).unwrap();
    let file = config.dir.join("drill_20261203-141502.mcap");
    write_recording(&file);
    let app = StationApp::new(AppConfig {
        data_dir: Some(data.clone()),
        record: Some(config),
        ..AppConfig::default()
    });
    let mut h = harness(app);
    h.run_steps(3);
    assert_eq!(h.state().recordings().len(), 1);
    assert!(
        h.state().recorder().is_none(),
        "nothing live: nothing recorded"
    );
    h.get_by_label("File").click();
    h.run_steps(3);
    h.get_by_label("Recent recordings").click();
    h.run_steps(3);
    let entry = h.state().recordings()[0].label();
    assert!(
        entry.starts_with("drill_20261203-141502.mcap · "),
        "{entry}"
    );
    h.get_by_label(&entry).click();
    h.run_steps(3);
    wait_until(
        &mut h,
        "the recording replayed",
        Duration::from_secs(20),
        |app| {
            app.state
                .robot()
                .is_some_and(|r| r.id == "mcap:drill_20261203-141502.mcap" && r.camera.is_some())
        },
    );
    let r = h.state().state.robot().unwrap();
    assert_eq!(r.frame_of.as_deref(), Some("r7"));
    assert!(
        magenta(&r.camera.as_ref().unwrap().data) > 150,
        "the recorded frame is shown"
    );
    h.get_by_label("Camera");
}
