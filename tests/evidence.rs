//! Evidence end to end without a window: the built-in simulated robot's camera over the real Zenoh
//! link on loopback (a victim in front of the robot is in the published frame, one behind a wall
//! is not), and the PDF briefing / victims CSV of a session whose victims carry pictures
//! (`pdfimages -list`, poppler-utils, counts the pictures).

mod common;

use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::time::Duration;

use rescue_station::link::Endpoints;
use rescue_station::link::{LinkConfig, StationConfig, StationLink};
use rescue_station::mapping::camera::CameraFrame;
use rescue_station::mapping::geometry::Pose2;
use rescue_station::session::annotations::{Edit, Evidence, Picture};
use rescue_station::session::{Mission, RobotRecord, Session};
use rescue_station::sim::camera::{CameraModel, encode_jpeg, is_victim_magenta, render};
use rescue_station::sim::{Arena, PilotKind, SimConfig};

/// A 6 m corridor, the robot at its west end looking east, one victim sign 2 m ahead; `wall` puts
/// a wall across the corridor between them.
fn corridor(wall: bool) -> Arena {
    let extra = if wall { ",[1.2,-1.5,1.2,1.5]" } else { "" };
    Arena::from_json(
        &format!(
            r#"{{"format":"rescue-station-arena","version":1,
            "walls":[[-1,-1.5,6,-1.5],[-1,1.5,6,1.5],[6,-1.5,6,1.5],[-1,-1.5,-1,1.5]{extra}],
            "victims":[{{"x":2.0,"y":0.0,"label":"ahead"}}],
            "start":{{"x":0,"y":0,"theta":0}}}}"#
        ),
        "corridor.json",
    )
    .unwrap()
}

/// Runs a still simulated robot in `arena` and a station connected to it over loopback; returns
/// the first camera frame the station decoded.
fn first_frame(arena: Arena) -> Arc<CameraFrame> {
    let sim = rescue_station::sim::spawn(SimConfig {
        robot_id: "cam".into(),
        arena,
        endpoints: Endpoints::listen("tcp/127.0.0.1:0"),
        pilot: PilotKind::Still,
        time_scale: 2.0,
        ..SimConfig::default()
    })
    .unwrap();
    let link = StationLink::start(LinkConfig {
        endpoints: Endpoints::connect(sim.locators()[0].clone()),
        robot: None,
        station: StationConfig::default(),
    })
    .unwrap();
    let mut frame = None;
    let arrived = common::wait_for(Duration::from_secs(30), || {
        frame = link
            .lock_state()
            .robot("cam")
            .and_then(|r| r.camera().cloned());
        frame.is_some()
    });
    assert!(
        arrived,
        "no camera frame within 30 s (robot stats: {:?})",
        sim.status().link
    );
    let frame = frame.unwrap();
    let st = link.lock_state();
    let robot = st.robot("cam").unwrap();
    let camera = robot
        .health
        .streams
        .get(&rescue_station::link::Stream::Camera)
        .expect("camera stream health");
    assert!(camera.messages >= 1 && camera.decode_errors == 0);
    frame
}

fn magenta_pixels(frame: &CameraFrame) -> usize {
    frame
        .rgba
        .chunks_exact(4)
        .filter(|p| is_victim_magenta([p[0], p[1], p[2]]))
        .count()
}

#[test]
fn the_sim_camera_shows_a_victim_ahead_and_not_one_behind_a_wall() {
    let seen = first_frame(corridor(false));
    assert_eq!((seen.width, seen.height), (320, 240));
    assert_eq!(seen.format, "jpeg");
    assert_eq!(seen.topic, "rescue/cam/camera");
    assert!(seen.data.starts_with(&[0xff, 0xd8]), "the JPEG as sent");
    let pose = seen
        .robot_pose_in_map
        .expect("the robot's pose rides along");
    assert!(pose.x.abs() < 0.05 && pose.y.abs() < 0.05, "{pose:?}");
    // The sign's magenta border, decoded from the frame the station received, in the middle of
    // the picture.
    let n = magenta_pixels(&seen);
    assert!(n > 150, "{n} victim-sign pixels in the frame");
    let mid_columns = seen
        .rgba
        .chunks_exact(4)
        .enumerate()
        .filter(|(k, p)| is_victim_magenta([p[0], p[1], p[2]]) && (130..190).contains(&(k % 320)))
        .count();
    assert!(
        mid_columns * 10 > n * 9,
        "the sign is straight ahead ({mid_columns} of {n})"
    );

    let hidden = first_frame(corridor(true));
    assert_eq!(
        magenta_pixels(&hidden),
        0,
        "a wall between the robot and the sign hides it"
    );
    // The wall fills the view instead: the middle of the picture is the plywood, not the far end.
    let k = (120 * 320 + 160) * 4;
    let centre = &hidden.rgba[k..k + 3];
    assert!(centre[0] > 120 && centre[0] > centre[2], "{centre:?}");
}

fn victim_picture(arena: &Arena, stamp: f64) -> Picture {
    let model = CameraModel::default();
    let (img, _) = render(&model, arena, &Pose2::new(0.12, 0.0, 0.0), 0.0);
    Picture {
        width: img.width(),
        height: img.height(),
        time: stamp,
        source: "rescue/sim1/camera".into(),
        jpeg: encode_jpeg(&img, 80).unwrap(),
    }
}

/// Three victims, the first and the third with the camera frame they were marked on.
fn session_with_pictures() -> Session {
    let mut s = Session {
        mission: Mission {
            name: "Evidence run".into(),
            ..Mission::default()
        },
        ..Session::default()
    };
    s.robots.push(RobotRecord {
        id: "sim1".into(),
        name: "Scout".into(),
        start: Some(Pose2::new(0.0, 0.0, 0.0)),
        ..RobotRecord::default()
    });
    let t0 = chrono::DateTime::from_timestamp(1_780_000_000, 0).unwrap();
    let arena = corridor(false);
    for (k, with_picture) in [true, false, true].into_iter().enumerate() {
        let id = s
            .annotations
            .apply(
                Edit::AddVictim {
                    x: 1.0 + k as f64,
                    y: 0.5,
                    robot_id: Some("sim1".into()),
                },
                t0,
            )
            .unwrap();
        // Seen 75 s (+ 10 s per victim) into the run, by the robot's Unix clock.
        let seen = 1_779_999_000.0 + 75.0 + 10.0 * k as f64;
        let evidence = Evidence {
            time: Some(seen),
            offset_s: Some(75.0 + 10.0 * k as f64),
            pose: Some(Pose2::new(k as f64, 0.0, 0.0)),
            recording: Some("/nowhere/run.mcap".into()),
            picture: with_picture.then(|| victim_picture(&arena, seen - 0.3)),
        };
        s.annotations
            .apply(
                Edit::SetEvidence {
                    id,
                    evidence: Some(Box::new(evidence)),
                },
                t0,
            )
            .unwrap();
    }
    s
}

fn have(tool: &str) -> bool {
    Command::new(tool).arg("-v").output().is_ok()
}

/// `pdfimages -list` rows: (page, width, height, encoding).
fn pdf_images(pdf: &Path) -> Vec<(u32, u32, u32, String)> {
    let out = Command::new("pdfimages")
        .arg("-list")
        .arg(pdf)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .skip(2)
        .filter_map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            Some((
                f.first()?.parse().ok()?,
                f.get(3)?.parse().ok()?,
                f.get(4)?.parse().ok()?,
                f.get(8)?.to_string(),
            ))
        })
        .collect()
}

#[test]
fn the_briefing_shows_one_picture_per_victim_that_has_one() {
    assert!(
        have("pdfimages") && have("pdftotext"),
        "poppler-utils is missing (apt-get install -y poppler-utils; .ci/run installs it)"
    );
    let dir = tempfile::tempdir().unwrap();
    let session = dir.path().join("evidence.json");
    session_with_pictures().save(&session).unwrap();
    let pdf = dir.path().join("brief.pdf");
    let csv = dir.path().join("victims.csv");
    let out = Command::new(env!("CARGO_BIN_EXE_rescue-station"))
        .arg("export")
        .arg(&session)
        .arg("--pdf")
        .arg(&pdf)
        .arg("--victims-csv")
        .arg(&csv)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let images = pdf_images(&pdf);
    let jpegs: Vec<_> = images.iter().filter(|i| i.3 == "jpeg").collect();
    assert_eq!(
        jpegs.len(),
        2,
        "one picture per victim with one, as the JPEG it is: {images:?}"
    );
    assert!(
        jpegs.iter().all(|i| i.0 >= 2 && (i.1, i.2) == (320, 240)),
        "{images:?}"
    );
    // The map page's raster is the only other image.
    assert_eq!(images.len(), 3, "{images:?}");
    let text = String::from_utf8(
        Command::new("pdftotext")
            .args(["-layout"])
            .arg(&pdf)
            .arg("-")
            .output()
            .unwrap()
            .stdout,
    )
    .unwrap();
    assert!(
        text.contains("Picture") && text.contains("Seen (UTC)"),
        "{text}"
    );
    // Seen at 1_779_999_075 s = 20:11:15 UTC, 75 s into the run; by the robot named Scout.
    assert!(
        text.contains("20:11:15") && text.contains("run 00:01:15"),
        "{text}"
    );
    assert!(text.contains("Scout"), "{text}");
    let csv = std::fs::read_to_string(&csv).unwrap();
    assert!(
        csv.contains("\n1,20:11:15,") && csv.contains("\n3,20:11:35,"),
        "{csv}"
    );
}
