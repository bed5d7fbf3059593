//! `rescue-station map LOG`: the headless mapper end to end, on the real logs in ../shared/data.

use std::path::{Path, PathBuf};
use std::process::Command;

fn shared_data() -> Option<PathBuf> {
    let p = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data"));
    if p.is_dir() {
        Some(p.to_path_buf())
    } else {
        eprintln!(
            "SKIPPED: {} is absent (the recorded robot logs live there)",
            p.display()
        );
        None
    }
}

fn station() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rescue-station"))
}

#[test]
fn csail_raw_log_maps_without_error_and_writes_every_output() {
    let Some(data) = shared_data() else { return };
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("csail.png");
    let yaml = dir.path().join("csail.yaml");
    let stats = dir.path().join("stats.json");
    let out = station()
        .arg("map")
        .arg(data.join("mit-csail/mit-csail.clf"))
        .args(["--png".as_ref(), png.as_os_str()])
        .args(["--map-yaml".as_ref(), yaml.as_os_str()])
        .args(["--stats-json".as_ref(), stats.as_os_str()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    assert_eq!(s["scans"], 1988);
    let used = s["beams_used"].as_u64().unwrap();
    let discarded = s["beams_discarded"].as_u64().unwrap();
    assert_eq!(
        used + discarded,
        1988 * 361,
        "every beam is used or discarded"
    );
    // The no-return value 81.91 and everything ≥ 3 m is discarded: a large share on this log.
    assert!(
        discarded > 100_000 && used > 300_000,
        "used {used}, discarded {discarded}"
    );
    for k in [
        "cells_free",
        "cells_occupied",
        "cells_unknown_in_bounds",
        "insert_seconds",
    ] {
        assert!(s[k].as_f64().unwrap() > 0.0, "{k} = {}", s[k]);
    }

    // The PNG decodes and shows the seed colours: saturated green free space and red walls.
    let img = image::open(&png).unwrap().to_rgb8();
    let (mut green, mut red) = (0, 0);
    for p in img.pixels() {
        match p.0 {
            [0, 255, 0] => green += 1,
            [255, 0, 0] => red += 1,
            _ => {}
        }
    }
    assert!(green > 10_000 && red > 1_000, "green {green}, red {red}");

    // The nav2 map reads back with the census of the stats.
    let m = rescue_station::export::nav2::read_map_yaml(&yaml).unwrap();
    let free = m.data.iter().filter(|&&v| v == 0).count() as u64;
    let occ = m.data.iter().filter(|&&v| v == 100).count() as u64;
    assert_eq!(free, s["cells_free"].as_u64().unwrap());
    assert_eq!(occ, s["cells_occupied"].as_u64().unwrap());
}

#[test]
fn other_real_logs_map_too() {
    let Some(data) = shared_data() else { return };
    for (log, scans) in [
        ("intel-research-lab/intel-corrected.log.gz", 910),
        ("duke-loop5/loop5.log", 551),
        ("mit-csail/csail-corrected.log.gz", 406),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let stats = dir.path().join("s.json");
        let out = station()
            .arg("map")
            .arg(data.join(log))
            .args(["--resolution", "0.1", "--stats-json"])
            .arg(&stats)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{log}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
        assert_eq!(s["scans"], scans, "{log}");
        assert_eq!(s["resolution"], 0.1);
    }
}

#[test]
fn a_malformed_log_names_file_and_line_and_can_be_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("bad.clf");
    let good = "FLASER 3 1.0 1.0 1.0 0 0 0 0 0 0 1.0 host 1.0\n";
    std::fs::write(
        &log,
        format!("{good}FLASER 3 1.0 oops 1.0 0 0 0 0 0 0 2.0 host 2.0\n{good}"),
    )
    .unwrap();
    let out = station().arg("map").arg(&log).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.clf:2") && err.contains("oops"), "{err}");

    let stats = dir.path().join("s.json");
    let out = station()
        .arg("map")
        .arg(&log)
        .arg("--skip-malformed")
        .arg("--stats-json")
        .arg(&stats)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    assert_eq!(
        (s["scans"].as_u64(), s["malformed_lines_skipped"].as_u64()),
        (Some(2), Some(1))
    );
}

#[test]
fn absurd_settings_are_refused_with_a_reason() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("one.clf");
    std::fs::write(&log, "FLASER 3 1.0 1.0 1.0 0 0 0 0 0 0 1.0 host 1.0\n").unwrap();
    for (flag, value, words) in [
        ("--resolution", "0", "resolution"),
        ("--reliable", "-3", "reliable"),
        ("--increment", "0", "increment"),
    ] {
        let out = station()
            .arg("map")
            .arg(&log)
            .args([flag, value])
            .output()
            .unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(words), "{flag} {value}: {err}");
    }
    let out = station()
        .arg("map")
        .arg(dir.path().join("missing.clf"))
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.clf"));
}
