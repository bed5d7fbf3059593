use std::f64::consts::PI;
use std::io::{Cursor, Write};

use proptest::prelude::*;

use super::*;
use crate::mapping::geometry::Pose2;

fn reader(name: &str, bytes: impl Into<Vec<u8>>, options: LogOptions) -> LogReader {
    let bytes = bytes.into();
    let len = bytes.len() as u64;
    LogReader::from_reader(name, Cursor::new(bytes), Some(len), options).unwrap()
}

fn read(text: &str) -> Result<Log, LogError> {
    reader("test.log", text, LogOptions::default()).read_all()
}

fn read_skipping(text: &str) -> Log {
    let options = LogOptions {
        skip_malformed: true,
        ..LogOptions::default()
    };
    reader("test.log", text, options).read_all().unwrap()
}

/// The line error of the first malformed line, with its line number.
fn line_error(text: &str) -> (u64, LineError) {
    match read(text) {
        Err(LogError::Malformed { line, kind, .. }) => (line, kind),
        other => panic!("expected a malformed-line error, got {other:?}"),
    }
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    enc.write_all(bytes).unwrap();
    enc.finish().unwrap()
}

fn only_scan(log: &Log) -> &LaserScan {
    let scans: Vec<_> = log.scans().collect();
    assert_eq!(scans.len(), 1, "{log:?}");
    scans[0]
}

/// The fov as csail-corrected.log.gz writes it (PARAM laser_front_laser_fov), not π.
#[allow(clippy::approx_constant)]
const LOGGED_FOV: f64 = 3.14159;

const FLASER3: &str = "FLASER 3 1.5 2.5 81.91 0.5 0.6 0.7 1.5 1.6 1.7 100.25 host 0.1";

// ---------------------------------------------------------------- Carmen lines

#[test]
fn flaser_fields_and_default_geometry() {
    let log = read(FLASER3).unwrap();
    let s = only_scan(&log);
    assert_eq!(s.ranges, vec![1.5, 2.5, 81.91]);
    assert_eq!(s.sensor_pose_in_map, Pose2::new(0.5, 0.6, 0.7));
    assert_eq!(s.odom_pose, Some(Pose2::new(1.5, 1.6, 1.7)));
    assert_eq!(s.timestamp, 100.25);
    // Odd n: π/(n-1), from -90° to +90°.
    assert_eq!(s.angle_min, -PI / 2.0);
    assert!((s.angle_increment - PI / 2.0).abs() < 1e-15);
    assert!((s.beam_angle(2) - PI / 2.0).abs() < 1e-12);
    assert_eq!(log.format, Some(LogFormat::Carmen));
    assert_eq!(log.stats.scans, 1);

    // Even n: π/n.
    let log = read("FLASER 4 1 1 1 1 0 0 0 0 0 0 5 h 5").unwrap();
    assert!((only_scan(&log).angle_increment - PI / 4.0).abs() < 1e-15);
    // No beams and one beam do not divide by zero.
    for line in ["FLASER 0 0 0 0 0 0 0 5 h 5", "FLASER 1 2 0 0 0 0 0 0 5 h 5"] {
        let log = read(line).unwrap();
        assert!(only_scan(&log).angle_increment.is_finite());
    }
}

#[test]
fn flaser_hostname_and_logger_timestamp_are_optional() {
    let log = read("FLASER 2 1 2 0 0 0 0 0 0 7.5\nFLASER 2 1 2 0 0 0 0 0 0 8.5 host\n").unwrap();
    let ts: Vec<f64> = log.scans().map(|s| s.timestamp).collect();
    assert_eq!(ts, vec![7.5, 8.5]);
}

#[test]
fn flaser_uses_param_fov_and_resolution() {
    let text = format!(
        "PARAM laser_front_laser_fov 3.14159 1 b21 1\nPARAM laser_front_laser_resolution 0.5 nohost 0\n{}\n",
        "FLASER 3 1 2 3 0 0 0 0 0 0 1 h 1"
    );
    let log = read(&text).unwrap();
    let s = only_scan(&log);
    assert!((s.angle_min + LOGGED_FOV / 2.0).abs() < 1e-12);
    assert!((s.angle_increment - 0.5f64.to_radians()).abs() < 1e-15);
    assert_eq!(
        log.params.get("laser_front_laser_fov").map(String::as_str),
        Some("3.14159")
    );
    assert_eq!(log.stats.params, 2);

    // A fov in degrees (Carmen ini style) is recognised as degrees.
    let text = "PARAM laser_laser1_fov 180 h 0\nPARAM laser_laser1_resolution 1.0 h 0\nFLASER 2 1 2 0 0 0 0 0 0 1 h 1";
    let s = read(text).unwrap().scans().next().cloned().unwrap();
    assert!((s.angle_min + PI / 2.0).abs() < 1e-12);
    assert!((s.angle_increment - 1f64.to_radians()).abs() < 1e-15);

    // Only one of the two: the default geometry.
    let s = read("PARAM laser_front_laser_fov 3.14159 h 0\nFLASER 3 1 2 3 0 0 0 0 0 0 1 h 1")
        .unwrap()
        .scans()
        .next()
        .cloned()
        .unwrap();
    assert!((s.angle_increment - PI / 2.0).abs() < 1e-15);
}

#[test]
fn robotlaser1_fields() {
    // type start fov res max acc mode n ranges m remissions laser-pose robot-pose tv rv fsd ssd ta ts host lts
    let line = "ROBOTLASER1 0 -1.5 3.0 0.75 30.0 0.01 0 5 1 2 3 4 5 2 0.1 0.2 \
                1 2 0.3 0.9 2.1 0.25 0.4 0.1 0.5 0.2 0.3 1234.5 host 0.5";
    let mut r = reader("rl.log", line, LogOptions::default());
    let event = r.next().unwrap().unwrap();
    let LogEvent::Scan(s) = event else {
        panic!("not a scan: {event:?}")
    };
    assert_eq!(s.ranges, vec![1.0, 2.0, 3.0, 4.0, 5.0]);
    assert_eq!(s.angle_min, -1.5);
    assert_eq!(s.angle_increment, 0.75);
    assert_eq!(s.sensor_pose_in_map, Pose2::new(1.0, 2.0, 0.3));
    assert_eq!(s.odom_pose, Some(Pose2::new(0.9, 2.1, 0.25)));
    assert_eq!(s.timestamp, 1234.5);
    assert_eq!(r.laser_max_range(), Some(30.0));

    // Remission count that does not fit the line.
    let bad = line.replace(" 2 0.1 0.2 ", " 6 0.1 0.2 ");
    let (_, kind) = line_error(&bad);
    assert!(
        matches!(
            kind,
            LineError::CountMismatch {
                what: "remissions",
                declared: 6,
                ..
            }
        ),
        "{kind:?}"
    );
    // Range count that does not fit the line.
    let (_, kind) = line_error("ROBOTLASER1 0 -1.5 3.0 0.75 30.0 0.01 0 50 1 2 3");
    assert!(
        matches!(
            kind,
            LineError::CountMismatch {
                what: "ranges",
                declared: 50,
                ..
            }
        ),
        "{kind:?}"
    );
}

#[test]
fn odom_and_param_lines() {
    let log = read("ODOM 1 2 0.5 0.3 -0.1 0 42.5 pippo 42.5\nPARAM robot_front_laser_max 50 h 0\n")
        .unwrap();
    let odom: Vec<_> = log.odometry().collect();
    assert_eq!(odom.len(), 1);
    assert_eq!(odom[0].pose, Pose2::new(1.0, 2.0, 0.5));
    assert_eq!(odom[0].linear_velocity, Some(0.3));
    assert_eq!(odom[0].angular_velocity, Some(-0.1));
    assert_eq!(odom[0].timestamp, 42.5);
    assert_eq!(odom[0].compass_heading, None);
    assert_eq!(
        log.events[1],
        LogEvent::Param {
            name: "robot_front_laser_max".into(),
            value: "50".into()
        }
    );
    assert_eq!(log.laser_max_range, Some(50.0));
    assert_eq!((log.stats.odometry, log.stats.params), (1, 1));
}

#[test]
fn comments_blank_and_unknown_messages_are_counted() {
    let text = "# message formats defined: PARAM\n\n   \nNEFF 15\nNEFF 3\nTRUEPOS 1 2 3\n# PARAM x\nFLASER 0 0 0 0 0 0 0 1\n";
    let log = read(text).unwrap();
    let s = &log.stats;
    assert_eq!(
        (s.lines, s.comments, s.blank, s.ignored, s.scans),
        (8, 2, 2, 3, 1)
    );
    assert_eq!(s.ignored_by_type.get("NEFF"), Some(&2));
    assert_eq!(s.ignored_by_type.get("TRUEPOS"), Some(&1));
}

#[test]
fn crlf_and_bom_and_missing_final_newline() {
    let text = format!("\u{feff}# c\r\n{FLASER3}\r\nODOM 1 2 3 0 0 0 5 h 5");
    let log = read(&text).unwrap();
    assert_eq!(
        (log.stats.scans, log.stats.odometry, log.stats.comments),
        (1, 1, 1)
    );
    let text = format!("{FLASER3}\r\nODOM 1 2 3 0 0 0 5 h 5\r");
    assert_eq!(read(&text).unwrap().stats.odometry, 1);
}

#[test]
fn nan_range_is_kept_but_nan_pose_is_malformed() {
    let log = read("FLASER 2 nan inf 0 0 0 0 0 0 1 h 1").unwrap();
    let s = only_scan(&log);
    assert!(s.ranges[0].is_nan() && s.ranges[1].is_infinite());
    let (_, kind) = line_error("FLASER 2 1 1 NaN 0 0 0 0 0 1 h 1");
    assert_eq!(
        kind,
        LineError::NonFinite {
            what: "pose",
            field: 5,
            token: "NaN".into()
        }
    );
    let (_, kind) = line_error("ODOM 1 2 3 0 0 0 inf h 5");
    assert!(matches!(
        kind,
        LineError::NonFinite {
            what: "timestamp",
            field: 8,
            ..
        }
    ));
    let (_, kind) = line_error("ODOM 1 2 3 nan 0 0 1 h 5");
    assert!(matches!(
        kind,
        LineError::NonFinite {
            what: "velocity",
            ..
        }
    ));
}

#[test]
fn gzip_detected_by_magic_not_extension() {
    let plain = format!("{FLASER3}\nODOM 1 2 3 0 0 0 5 h 5\n");
    let dir = tempfile::tempdir().unwrap();
    // gzip content under a plain name, plain content under a .gz name.
    let gz_path = dir.path().join("run.clf");
    std::fs::write(&gz_path, gzip(plain.as_bytes())).unwrap();
    let plain_path = dir.path().join("run.log.gz");
    std::fs::write(&plain_path, &plain).unwrap();
    for (path, compressed) in [(&gz_path, true), (&plain_path, false)] {
        let mut r = LogReader::open(path, LogOptions::default()).unwrap();
        assert_eq!(r.is_compressed(), compressed);
        let total = r.total_bytes().unwrap();
        assert_eq!(total, std::fs::metadata(path).unwrap().len());
        let events: Vec<_> = (&mut r).collect::<Result<_, _>>().unwrap();
        assert_eq!(events.len(), 2);
        assert_eq!(r.bytes_read(), total, "progress reaches the total");
    }
    // Concatenated gzip members (as `cat a.gz b.gz` makes) are read through.
    let mut two = gzip(FLASER3.as_bytes());
    two.extend(gzip(format!("\n{FLASER3}\n").as_bytes()));
    let log = reader("two.gz", two, LogOptions::default())
        .read_all()
        .unwrap();
    assert_eq!(log.stats.scans, 2);
}

#[test]
fn open_missing_file_is_an_open_error() {
    let err = LogReader::open("/nonexistent/dir/x.clf", LogOptions::default()).unwrap_err();
    assert!(matches!(err, LogError::Open { .. }));
    assert!(err.to_string().contains("/nonexistent/dir/x.clf"), "{err}");
    assert_eq!(err.line(), None);
}

#[test]
fn corrupt_gzip_is_a_read_error_and_ends_the_stream() {
    let mut bytes = gzip(format!("{FLASER3}\n").repeat(200).as_bytes());
    let mid = bytes.len() / 2;
    bytes.truncate(mid);
    let mut r = reader("cut.gz", bytes, LogOptions::default());
    let mut saw_read_error = false;
    for event in &mut r {
        if let Err(e) = event {
            assert!(matches!(e, LogError::Read { .. }), "{e}");
            saw_read_error = true;
        }
    }
    assert!(saw_read_error);
    assert!(r.next().is_none(), "fused after a read error");
}

// ---------------------------------------------------------------- DP-SLAM

#[test]
fn dpslam_pairs_and_synthesized_timestamps() {
    let ranges = vec!["1.0"; 181].join(" ");
    let text = format!(
        "Odometry -2.4 4.8 2.59\nLaser 181 {ranges}\nODOMETRY -2.3 4.7 2.5\nLASER 181 {ranges}\n"
    );
    let log = read(&text).unwrap();
    assert_eq!(log.format, Some(LogFormat::DpSlam));
    let scans: Vec<_> = log.scans().collect();
    assert_eq!(scans.len(), 2);
    assert_eq!(scans[0].sensor_pose_in_map, Pose2::new(-2.4, 4.8, 2.59));
    assert_eq!(scans[1].sensor_pose_in_map, Pose2::new(-2.3, 4.7, 2.5));
    assert_eq!(scans[0].ranges.len(), 181);
    assert_eq!(scans[0].angle_min, -PI / 2.0);
    assert!((scans[0].beam_angle(180) - PI / 2.0).abs() < 1e-12);
    let ts: Vec<f64> = log
        .events
        .iter()
        .map(|e| match e {
            LogEvent::Scan(s) => s.timestamp,
            LogEvent::Odometry(o) => o.timestamp,
            LogEvent::Param { .. } => f64::NAN,
        })
        .collect();
    assert_eq!(ts, vec![0.0, 0.0, DPSLAM_TIME_STEP, DPSLAM_TIME_STEP]);
}

#[test]
fn dpslam_errors() {
    let (line, kind) = line_error("Laser 2 1 1\n");
    assert_eq!((line, kind), (1, LineError::LaserWithoutPose));
    let (line, kind) = line_error("Odometry 0 0 0\nLaser 3 1 1\n");
    assert_eq!(line, 2);
    assert!(matches!(
        kind,
        LineError::CountMismatch {
            declared: 3,
            available: 2,
            ..
        }
    ));
    let (_, kind) = line_error("Odometry 0 0 0 7\n");
    assert!(matches!(
        kind,
        LineError::TooManyFields {
            expected: 4,
            found: 5,
            ..
        }
    ));
    let (_, kind) = line_error("Odometry 0 0\n");
    assert!(matches!(
        kind,
        LineError::TooFewFields {
            expected: 4,
            found: 3,
            ..
        }
    ));
}

#[test]
fn forced_format_overrides_detection() {
    let text = "Odometry 0 0 0\nLaser 1 1.0\n";
    let options = LogOptions {
        format: Some(LogFormat::Carmen),
        ..LogOptions::default()
    };
    let log = reader("f.log", text, options).read_all().unwrap();
    assert_eq!(log.format, Some(LogFormat::Carmen));
    assert_eq!((log.stats.scans, log.stats.ignored), (0, 2));
    // Undecided content: no format.
    let log = read("HELLO world\n").unwrap();
    assert_eq!(log.format, None);
    assert_eq!(log.stats.ignored, 1);
}

// ---------------------------------------------------------------- error kinds and messages

#[test]
fn count_mismatch_names_file_line_and_counts() {
    let text = format!("# header\n{FLASER3}\nFLASER 361 1 2 3 4 5 6 7 8 9 10 11 12\n");
    let mut r = reader("mit-csail.clf", text, LogOptions::default());
    assert!(matches!(r.next(), Some(Ok(LogEvent::Scan(_)))));
    let err = r.next().unwrap().unwrap_err();
    assert_eq!(err.line(), Some(3));
    let msg = err.to_string();
    assert!(
        msg.starts_with(
            "mit-csail.clf:3: FLASER declares 361 ranges but line has 12 fields after the count"
        ),
        "{msg}"
    );
    // The reader continues after a malformed line.
    assert!(r.next().is_none());
    // Too many fields after the count is a mismatch too (it would shift the pose columns).
    let (_, kind) = line_error("FLASER 1 1 2 3 0 0 0 0 0 0 1 h 1");
    assert!(
        matches!(
            kind,
            LineError::CountMismatch {
                declared: 1,
                available: 12,
                ..
            }
        ),
        "{kind:?}"
    );
}

#[test]
fn bad_float_names_the_field() {
    let (_, kind) = line_error("FLASER 3 1 2 x1.2 0 0 0 0 0 0 1 h 1");
    assert_eq!(kind.to_string(), "bad float 'x1.2' in field 5");
    let (_, kind) = line_error("ODOM 1 2 theta 0 0 0 5 h 5");
    assert_eq!(kind.to_string(), "bad float 'theta' in field 4");
}

#[test]
fn bad_counts() {
    let (_, kind) = line_error("FLASER abc 1 2");
    assert_eq!(
        kind,
        LineError::BadCount {
            field: 2,
            token: "abc".into()
        }
    );
    let (_, kind) = line_error("FLASER 3.0 1 2 3");
    assert!(matches!(kind, LineError::BadCount { .. }));
    let (_, kind) = line_error("FLASER -5 1 2");
    assert_eq!(
        kind,
        LineError::NegativeCount {
            field: 2,
            token: "-5".into()
        }
    );
    let (_, kind) = line_error("FLASER 100001 1 2");
    assert!(matches!(
        kind,
        LineError::CountTooLarge { max: MAX_BEAMS, .. }
    ));
    let (_, kind) = line_error("FLASER 99999999999999999999999999 1 2");
    assert!(matches!(kind, LineError::CountTooLarge { .. }));
    // A huge but allowed count with a short line fails on the field count, without allocating it.
    let (_, kind) = line_error("FLASER 100000 1 2");
    assert!(matches!(
        kind,
        LineError::CountMismatch {
            declared: 100000,
            available: 2,
            ..
        }
    ));
    let (_, kind) = line_error("FLASER");
    assert_eq!(
        kind,
        LineError::TooFewFields {
            message: "FLASER".into(),
            expected: 2,
            found: 1
        }
    );
}

#[test]
fn too_few_and_too_many_fields() {
    let (_, kind) = line_error("ODOM 1 2 3 0 0");
    assert!(matches!(kind, LineError::TooFewFields { .. }), "{kind:?}");
    let (_, kind) = line_error("ODOM 1 2 3 0 0 0 5 h 5 extra");
    assert!(matches!(
        kind,
        LineError::TooManyFields {
            expected: 10,
            found: 11,
            ..
        }
    ));
    let (_, kind) = line_error("PARAM lonely");
    assert!(matches!(kind, LineError::TooFewFields { expected: 3, .. }));
}

#[test]
fn non_utf8_line_is_an_error() {
    let mut bytes = b"# ok\nFLASER 1 \xff\xfe 0 0 0\n".to_vec();
    bytes.extend_from_slice(FLASER3.as_bytes());
    let mut r = reader("bin.log", bytes, LogOptions::default());
    let err = r.next().unwrap().unwrap_err();
    assert!(
        matches!(
            &err,
            LogError::Malformed {
                line: 2,
                kind: LineError::NotUtf8 { column: 10 },
                ..
            }
        ),
        "{err}"
    );
    assert!(matches!(r.next(), Some(Ok(LogEvent::Scan(_)))));
}

#[test]
fn overlong_line_is_an_error_and_is_skipped_whole() {
    let mut bytes = vec![b'7'; MAX_LINE_BYTES + 10];
    bytes.push(b'\n');
    bytes.extend_from_slice(FLASER3.as_bytes());
    let mut r = reader("long.log", bytes, LogOptions::default());
    let err = r.next().unwrap().unwrap_err();
    assert!(matches!(
        err,
        LogError::Malformed {
            line: 1,
            kind: LineError::TooLong { .. },
            ..
        }
    ));
    let next = r.next().unwrap().unwrap();
    assert!(matches!(next, LogEvent::Scan(_)));
    assert_eq!(r.stats().lines, 2);
}

#[test]
fn long_tokens_are_truncated_in_messages() {
    let token = "y".repeat(10_000);
    let (_, kind) = line_error(&format!("ODOM {token} 2 3 0 0 0 5 h 5"));
    assert!(kind.to_string().len() < 200);
}

#[test]
fn skip_malformed_counts_and_continues() {
    let text = format!(
        "{FLASER3}\nFLASER 3 1\nODOM a b c\n\u{1}\u{2}\nODOM 1 2 3 0 0 0 5 h 5\nLaser 1 1\n"
    );
    let log = read_skipping(&text);
    assert_eq!(log.stats.skipped_malformed, 2);
    assert_eq!(
        (log.stats.scans, log.stats.odometry, log.stats.ignored),
        (1, 1, 2)
    );
    assert!(read(&text).is_err());
}

#[test]
fn ignored_type_names_are_bounded() {
    let text: String = (0..500).map(|i| format!("T{i} 1 2\n")).collect();
    let log = read(&text).unwrap();
    assert_eq!(log.stats.ignored, 500);
    assert!(log.stats.ignored_by_type.len() <= MAX_IGNORED_TYPES + 1);
    assert_eq!(log.stats.ignored_by_type.values().sum::<u64>(), 500);
}

#[test]
fn reader_and_errors_can_move_to_a_worker_thread() {
    fn assert_send<T: Send>() {}
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send::<LogReader>();
    assert_send_sync::<LogError>();
}

// ---------------------------------------------------------------- never panic

/// Tokens that exercise every parser branch when shuffled together.
fn token() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("FLASER".to_owned()),
        Just("ROBOTLASER1".to_owned()),
        Just("ODOM".to_owned()),
        Just("PARAM".to_owned()),
        Just("Odometry".to_owned()),
        Just("Laser".to_owned()),
        Just("laser_front_laser_fov".to_owned()),
        Just("laser_front_laser_resolution".to_owned()),
        Just("robot_front_laser_max".to_owned()),
        Just("#".to_owned()),
        Just("nan".to_owned()),
        Just("-inf".to_owned()),
        Just("1e999".to_owned()),
        Just("-1".to_owned()),
        Just("100000".to_owned()),
        Just("99999999999999999999".to_owned()),
        Just("\r".to_owned()),
        Just("\n".to_owned()),
        (0u32..12).prop_map(|n| n.to_string()),
        any::<f64>().prop_map(|v| v.to_string()),
        "[ -~]{0,6}",
        "\\PC{0,3}",
    ]
}

fn drain(bytes: Vec<u8>, options: LogOptions) {
    let Ok(mut r) = LogReader::from_reader("fuzz", Cursor::new(bytes), None, options) else {
        return;
    };
    // Every line yields at most one item, so the iterator is bounded by the input.
    for item in &mut r {
        if let Ok(LogEvent::Scan(s)) = item {
            assert!(s.sensor_pose_in_map.is_finite());
            assert!(s.ranges.len() <= MAX_BEAMS);
        }
    }
    let _ = (r.stats(), r.params(), r.laser_max_range(), r.format());
}

fn all_options() -> Vec<LogOptions> {
    let mut v = Vec::new();
    for format in [None, Some(LogFormat::Carmen), Some(LogFormat::DpSlam)] {
        for skip_malformed in [false, true] {
            v.push(LogOptions {
                format,
                skip_malformed,
            });
        }
    }
    v
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
        for options in all_options() {
            drain(bytes.clone(), options.clone());
            drain(gzip(&bytes), options);
        }
    }

    #[test]
    fn token_soup_never_panics(tokens in proptest::collection::vec(token(), 0..300)) {
        let text = tokens.join(" ");
        for options in all_options() {
            drain(text.clone().into_bytes(), options);
        }
    }

    #[test]
    fn valid_flaser_roundtrips(ranges in proptest::collection::vec(0.0f32..100.0, 0..400),
                               x in -1e6f64..1e6, y in -1e6f64..1e6, theta in -PI..PI,
                               ts in 0.0f64..2e9) {
        let r: Vec<String> = ranges.iter().map(|v| v.to_string()).collect();
        let line = format!("FLASER {} {} {x} {y} {theta} {x} {y} {theta} {ts} host 0", ranges.len(), r.join(" "));
        let log = read(&line).unwrap();
        let s = only_scan(&log);
        prop_assert_eq!(&s.ranges, &ranges);
        prop_assert_eq!(s.sensor_pose_in_map, Pose2::new(x, y, theta));
        prop_assert_eq!(s.timestamp, ts);
    }
}

// ---------------------------------------------------------------- real data

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");

/// Path of a shared data file, or `None` (with a printed reason) so the test can skip.
fn data_file(rel: &str) -> Option<std::path::PathBuf> {
    let path = std::path::Path::new(DATA).join(rel);
    if path.is_file() {
        Some(path)
    } else {
        eprintln!(
            "SKIPPED: {} not found (shared data folder absent)",
            path.display()
        );
        None
    }
}

fn assert_all_scans(log: &Log, count: usize, beams: usize) {
    let scans: Vec<_> = log.scans().collect();
    assert_eq!(scans.len(), count);
    assert!(scans.iter().all(|s| s.ranges.len() == beams));
    assert!(scans.iter().all(|s| s.sensor_pose_in_map.is_finite()));
}

#[test]
fn real_mit_csail_clf() {
    let Some(path) = data_file("mit-csail/mit-csail.clf") else {
        return;
    };
    let start = std::time::Instant::now();
    let log = read_log(&path, LogOptions::default()).unwrap();
    eprintln!("mit-csail.clf parsed in {:?}", start.elapsed());
    assert_eq!(log.format, Some(LogFormat::Carmen));
    assert_all_scans(&log, 1988, 361);
    let first = log.scans().next().unwrap();
    let p = first.sensor_pose_in_map;
    assert!(
        (p.x - 576.536523).abs() < 1e-9
            && (p.y - 0.106594).abs() < 1e-9
            && (p.theta + 2.255213).abs() < 1e-9
    );
    assert_eq!(first.odom_pose, Some(p));
    assert!((first.timestamp - 1134864629.895182).abs() < 1e-6);
    assert_eq!(first.ranges[0], 1.40);
    assert!((first.angle_increment - 0.5f64.to_radians()).abs() < 1e-15);
    assert_eq!(first.angle_min, -PI / 2.0);
    assert_eq!(log.stats.lines, 1988);
    assert_eq!(log.stats.skipped_malformed, 0);
    assert_eq!(log.laser_max_range, None);
}

#[test]
fn real_intel_corrected_gz() {
    let Some(path) = data_file("intel-research-lab/intel-corrected.log.gz") else {
        return;
    };
    let start = std::time::Instant::now();
    let mut r = LogReader::open(&path, LogOptions::default()).unwrap();
    assert!(r.is_compressed());
    let mut last_progress = 0;
    let mut events = Vec::new();
    while let Some(e) = r.next() {
        events.push(e.unwrap());
        assert!(r.bytes_read() >= last_progress);
        last_progress = r.bytes_read();
    }
    eprintln!("intel-corrected.log.gz parsed in {:?}", start.elapsed());
    assert_eq!(Some(r.bytes_read()), r.total_bytes());
    let stats = r.stats();
    assert_eq!((stats.scans, stats.odometry, stats.params), (910, 14541, 2));
    assert_eq!(stats.ignored_by_type.get("NEFF"), Some(&910));
    assert_eq!(stats.comments, 2);
    let log = Log {
        format: r.format(),
        events,
        stats: stats.clone(),
        params: r.params().clone(),
        laser_max_range: r.laser_max_range(),
    };
    assert_all_scans(&log, 910, 180);
    let s = log.scans().next().unwrap();
    assert!((s.angle_increment - 1f64.to_radians()).abs() < 1e-15);
}

#[test]
fn real_csail_corrected_uses_param_geometry() {
    let Some(path) = data_file("mit-csail/csail-corrected.log.gz") else {
        return;
    };
    let log = read_log(&path, LogOptions::default()).unwrap();
    assert_all_scans(&log, 406, 361);
    assert_eq!((log.stats.odometry, log.stats.params), (2394, 119));
    for s in log.scans() {
        assert!((s.angle_increment - 0.5f64.to_radians()).abs() < 1e-15);
        assert!((s.angle_min + LOGGED_FOV / 2.0).abs() < 1e-12);
    }
    assert_eq!(log.laser_max_range, Some(50.0));
    assert_eq!(
        log.params.get("laser_front_laser_type").map(String::as_str),
        Some("LMS")
    );
}

#[test]
fn real_duke_loop5_dpslam() {
    let Some(path) = data_file("duke-loop5/loop5.log") else {
        return;
    };
    let log = read_log(&path, LogOptions::default()).unwrap();
    assert_eq!(log.format, Some(LogFormat::DpSlam));
    assert_all_scans(&log, 551, 181);
    assert_eq!(log.stats.odometry, 551);
    let first = log.scans().next().unwrap();
    assert_eq!(
        first.sensor_pose_in_map,
        Pose2::new(-2.424026, 4.800517, 2.590948)
    );
    assert_eq!(first.ranges[0], 0.642);
    let last = log.scans().last().unwrap();
    assert_eq!(last.timestamp, 550.0 * DPSLAM_TIME_STEP);
}
