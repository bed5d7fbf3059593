//! Recordings open in the tools people already use: a recording of the built-in simulated robot,
//! decoded by the third-party `mcap` and `mcap-ros2-support` Python packages (the decoders
//! Foxglove's ROS 2 support is built on), holds every standard channel; its last OccupancyGrid is
//! the station's map cell for cell and its path is the station's path. The raw link channels stay,
//! so the same file still re-maps exactly.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, SystemTime};

use rescue_station::link::{Endpoints, LayerKind, LinkConfig, StationConfig, StationLink};
use rescue_station::mapping::mapper::{Mapper, MapperConfig};
use rescue_station::mapping::occupancy::OccupancyMap;
use rescue_station::record::{McapRecorder, read_scans};
use rescue_station::session::annotations::{Annotations, Edit, FeatureKind};
use rescue_station::sim::{self, SimConfig};
use serde_json::Value;

/// The checker (Python, third-party decoders); `.ci/run` installs the packages.
fn decode(mcap: &Path) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/mcap_check/decode.py");
    let out = Command::new("python3")
        .arg(script)
        .arg(mcap)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "the mcap / mcap-ros2-support decoders refused the recording (python3 -m pip install \
         mcap==1.6.0 mcap-ros2-support==0.6.0, see .ci/run):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the checker prints JSON")
}

/// A small real JPEG (8×8, grey ramp).
fn jpeg() -> Vec<u8> {
    let img = image::GrayImage::from_fn(8, 8, |x, y| image::Luma([(x * 30 + y * 2) as u8]));
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 90)
        .encode_image(&img)
        .unwrap();
    bytes
}

#[test]
fn a_sim_recording_decodes_in_foxglove_tools_with_the_stations_map_and_path() {
    let st = StationLink::start(LinkConfig {
        endpoints: Endpoints::listen("tcp/127.0.0.1:0"),
        station: StationConfig::default(),
        ..LinkConfig::default()
    })
    .unwrap();
    let tap = st.tap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run.mcap");
    let picture = jpeg();
    let mut notes = Annotations::new();
    let now = chrono::Utc::now();
    notes
        .apply(
            Edit::AddVictim {
                x: 2.0,
                y: 1.5,
                robot_id: Some("fox".into()),
            },
            now,
        )
        .unwrap();
    notes
        .apply(
            Edit::AddFeature {
                x: -1.0,
                y: 0.5,
                feature: FeatureKind::Stairs,
                robot_id: Some("fox".into()),
            },
            now,
        )
        .unwrap();
    let writer = {
        let (out, picture, markers) = (out.clone(), picture.clone(), notes.markers().to_vec());
        std::thread::spawn(move || {
            let mut rec = McapRecorder::create(&out).unwrap();
            rec.write_markers(&markers, SystemTime::now()).unwrap();
            while let Ok(m) = tap.recv() {
                rec.write(&m).unwrap();
            }
            // Last, so it is the channel's last image (the sim's own camera frames come before).
            rec.write_camera("fox", 1.0, "jpeg", &picture, SystemTime::now())
                .unwrap();
            rec.finish().unwrap()
        })
    };
    let sim = sim::spawn(SimConfig {
        robot_id: "fox".into(),
        endpoints: Endpoints::connect(st.locators()[0].clone()),
        time_scale: 8.0,
        seed: 17,
        wait_for_station: Some(Duration::from_secs(5)),
        ..SimConfig::default()
    })
    .unwrap();
    std::thread::sleep(Duration::from_secs(3));
    assert!(sim.pause(), "sim did not pause");
    let (robot_grid, robot_path) = sim
        .with_world(|w| (w.mapper().unwrap().grid().clone(), w.path().clone()))
        .unwrap();
    // The station in step with the paused robot: then the recorder has seen everything too.
    let synced = common::wait_for(Duration::from_secs(15), || {
        st.lock_state().robot("fox").is_some_and(|r| {
            r.current_layer(LayerKind::Onboard)
                .is_some_and(|l| l.version() == robot_grid.version())
                && r.current_path()
                    .is_some_and(|p| p.len() == robot_path.len())
        })
    });
    assert!(synced, "the station never caught up with the paused robot");
    let (station_grid, station_path) = {
        let state = st.lock_state();
        let r = state.robot("fox").unwrap();
        (
            r.current_layer(LayerKind::Onboard).unwrap().grid().clone(),
            r.current_path().unwrap().clone(),
        )
    };
    st.stop();
    let stats = writer.join().unwrap();
    drop(sim);

    let got = decode(&out);
    // Every standard channel is there with its ros2msg schema, and decoded (the checker decodes
    // every cdr message and fails on any it cannot).
    let schemas = &got["schemas"];
    for (topic, ty) in [
        ("/fox/map", "nav_msgs/msg/OccupancyGrid"),
        ("/fox/path", "nav_msgs/msg/Path"),
        ("/fox/scan", "sensor_msgs/msg/LaserScan"),
        ("/tf", "tf2_msgs/msg/TFMessage"),
        ("/tf_static", "tf2_msgs/msg/TFMessage"),
        (
            "/rescue_station/markers",
            "visualization_msgs/msg/MarkerArray",
        ),
        ("/fox/camera/compressed", "sensor_msgs/msg/CompressedImage"),
    ] {
        assert_eq!(schemas[topic], ty, "{topic}: {schemas}");
        assert!(got["counts"][topic].as_u64().unwrap() > 0, "{topic}");
    }
    // The raw link channels are still there, in their own encoding.
    assert_eq!(got["encodings"]["rescue/fox/scan"], "rescue-link-v1");
    assert_eq!(
        got["counts"]["/fox/scan"].as_u64(),
        stats.per_topic.get("rescue/fox/scan").copied(),
        "one LaserScan per link scan"
    );

    // The last OccupancyGrid is the station's map, cell for cell (trinary by the belief's sign).
    let want = OccupancyMap::from_grid(&station_grid).unwrap();
    let g = &got["grids"]["/fox/map"];
    assert_eq!(g["frame"], "fox/map");
    assert_eq!(
        (g["width"].as_u64().unwrap(), g["height"].as_u64().unwrap()),
        (u64::from(want.width), u64::from(want.height))
    );
    assert_eq!(g["resolution"].as_f64().unwrap(), want.resolution);
    assert!((g["origin"][0].as_f64().unwrap() - want.origin.0).abs() < 1e-9);
    assert!((g["origin"][1].as_f64().unwrap() - want.origin.1).abs() < 1e-9);
    let data: Vec<i8> = g["data"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_i64().unwrap() as i8)
        .collect();
    assert_eq!(data.len(), want.data.len());
    let differ = data.iter().zip(&want.data).filter(|(a, b)| a != b).count();
    assert_eq!(differ, 0, "cells differ from the station's map");
    assert!(
        want.data.iter().filter(|&&v| v == 100).count() > 20,
        "too little mapped to compare"
    );
    // At most one whole grid a second, plus the resync at join and the last one.
    let grids = got["counts"]["/fox/map"].as_u64().unwrap();
    assert!((2..=8).contains(&grids), "{grids} grids in about 3 s");

    // The path's poses are the station's (laser track in the robot's map frame).
    let p = &got["paths"]["/fox/path"];
    assert_eq!(p["frame"], "fox/map");
    let poses = p["poses"].as_array().unwrap();
    assert_eq!(poses.len(), station_path.len());
    for (a, b) in poses.iter().zip(station_path.poses()) {
        let a: Vec<f64> = a
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert!((a[0] - b.timestamp).abs() < 1e-6, "stamp {a:?} vs {b:?}");
        assert!((a[1] - b.pose.x).abs() < 1e-12 && (a[2] - b.pose.y).abs() < 1e-12);
        let dyaw = (a[3] - b.pose.theta + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        assert!(dyaw.abs() < 1e-9, "yaw {a:?} vs {b:?}");
    }

    // Frames that hang together in Foxglove's 3D panel: map → base_link → laser.
    assert_eq!(
        got["tf_pairs"],
        serde_json::json!([["fox/map", "fox/base_link"]])
    );
    let statics = got["tf_static"].as_array().unwrap();
    let mount = statics.last().unwrap();
    assert_eq!(
        (&mount[0], &mount[1]),
        (&"fox/base_link".into(), &"fox/laser".into())
    );
    assert!((mount[3].as_f64().unwrap() - 0.1).abs() < 1e-12, "{mount}");
    let scans = &got["scans"]["/fox/scan"];
    assert_eq!(scans["frames"], serde_json::json!(["fox/laser"]));
    assert_eq!(scans["beams"], serde_json::json!([91]));
    // The last transform puts the laser where the station's path ends.
    let tf = got["tf"].as_array().unwrap().last().unwrap();
    let last = station_path.poses().last().unwrap();
    let yaw = tf[5].as_f64().unwrap();
    let (lx, ly) = (
        tf[3].as_f64().unwrap() + 0.1 * yaw.cos(),
        tf[4].as_f64().unwrap() + 0.1 * yaw.sin(),
    );
    assert!(
        (lx - last.pose.x).abs() < 1e-9 && (ly - last.pose.y).abs() < 1e-9,
        "{tf} vs {last:?}"
    );

    // The operator's markers, in the robot's map frame, and the camera frame byte for byte.
    let m = got["markers"]["/rescue_station/markers"]
        .as_array()
        .unwrap();
    assert_eq!(m[0]["action"], 3, "starts with DELETEALL");
    let victim = m.iter().find(|x| x["ns"] == "victims").unwrap();
    assert_eq!(
        (&victim["frame"], &victim["x"]),
        (&"fox/map".into(), &2.0.into())
    );
    assert!(m.iter().any(|x| x["text"] == "Victim 1"));
    assert!(
        m.iter()
            .any(|x| x["ns"] == "features" && x["frame"] == "fox/map")
    );
    // The sim's camera frames on the link became CompressedImages too, before the test's own.
    let frames = got["counts"]["/fox/camera/compressed"].as_u64().unwrap();
    assert!(frames >= 3, "{frames} camera frames in about 3 s at 5 Hz");
    let img = &got["images"]["/fox/camera/compressed"];
    assert_eq!(img["format"], "jpeg");
    let hex: String = picture.iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(img["data"], hex.as_str());

    // The same file re-maps exactly from its raw scans.
    let rec = read_scans(&out, None).unwrap();
    assert_eq!(rec.robot, "fox");
    let mut mapper = Mapper::new(MapperConfig::default()).unwrap();
    for s in &rec.scans {
        mapper.insert_scan(s);
    }
    assert_eq!(mapper.grid().first_difference(&robot_grid), None);
}
