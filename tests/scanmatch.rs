//! Pose correction on the real benchmark log: the regression bound on MIT CSAIL (Kümmerle et al.
//! 2009 relations) and the `map` / `eval-relations` command lines end to end.
//!
//! Measured when this was written (see docs/scan-matching.md): scan-match 0.028 ± 0.027 m and
//! 0.33 ± 0.30° over the 1172 relations, odometry only 1.68 ± 5.29 m and 5.1 ± 8.2°. The bounds
//! below are generous so that harmless numerical changes do not flake them.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use rescue_station::logs::poses::read_relations;
use rescue_station::logs::{LogEvent, LogOptions, read_log};
use rescue_station::mapping::drift::SplitMix64;
use rescue_station::mapping::eval::{
    DEFAULT_TOLERANCE_S, evaluate_relations, format_poses, parse_poses,
};
use rescue_station::mapping::geometry::Pose2;
use rescue_station::mapping::mapper::MapperConfig;
use rescue_station::mapping::scan::LaserScan;
use rescue_station::mapping::scanmatch::{
    CorrectedMapper, PoseCorrection, ScanMatchConfig, fusion,
};
use rescue_station::mapping::trajectory::{TimedPose, Trajectory};

fn csail() -> Option<PathBuf> {
    let p = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/mit-csail"
    ));
    if p.join("mit-csail.clf").is_file() && p.join("mit-csail.relations").is_file() {
        Some(p.to_path_buf())
    } else {
        eprintln!(
            "SKIPPED: {} is absent (the recorded robot logs live in ../shared/data)",
            p.display()
        );
        None
    }
}

fn scans(log: &Path) -> Vec<LaserScan> {
    read_log(log, LogOptions::default())
        .unwrap()
        .events
        .into_iter()
        .filter_map(|e| match e {
            LogEvent::Scan(s) => Some(s),
            _ => None,
        })
        .collect()
}

fn run(scans: &[LaserScan], mode: PoseCorrection) -> (Vec<TimedPose>, CorrectedMapper) {
    let config = MapperConfig {
        resolution: 0.05,
        ..MapperConfig::default()
    };
    let mut m = CorrectedMapper::new(config, mode, ScanMatchConfig::default()).unwrap();
    let poses = scans
        .iter()
        .map(|s| TimedPose {
            timestamp: s.timestamp,
            pose: m.insert_scan(s).pose,
        })
        .collect();
    (poses, m)
}

/// What the reference can be matched to: on the straight relations the robot's own odometry moves
/// 2–3 mm sideways (σ), the reference 16 mm. The relations' sideways noise is a floor under any
/// trajectory's error on them (docs/scan-matching.md, "How close the CSAIL reference can be
/// matched").
#[test]
fn csail_reference_moves_sideways_where_the_odometry_drives_straight() {
    let Some(dir) = csail() else { return };
    let odometry: Vec<TimedPose> = scans(&dir.join("mit-csail.clf"))
        .iter()
        .map(|s| TimedPose {
            timestamp: s.timestamp,
            pose: s.sensor_pose_in_map,
        })
        .collect();
    let relations = read_relations(&dir.join("mit-csail.relations")).unwrap();
    let report = evaluate_relations(&odometry, &relations, DEFAULT_TOLERANCE_S);
    let s = report
        .straight_sideways
        .expect("CSAIL has straight relations");
    eprintln!("{s:?}");
    assert!(s.relations >= 150, "{s:?}");
    assert!(s.estimate_sd_m < 0.005, "{s:?}");
    assert!(s.reference_sd_m > 0.012, "{s:?}");
}

#[test]
fn csail_scan_matching_stays_within_its_regression_bound() {
    let Some(dir) = csail() else { return };
    let scans = scans(&dir.join("mit-csail.clf"));
    assert_eq!(scans.len(), 1988);
    let relations = read_relations(&dir.join("mit-csail.relations")).unwrap();

    let (odo, _) = run(&scans, PoseCorrection::None);
    let (matched, mapper) = run(&scans, PoseCorrection::ScanMatch);
    let odo = evaluate_relations(&odo, &relations, DEFAULT_TOLERANCE_S);
    let sm = evaluate_relations(&matched, &relations, DEFAULT_TOLERANCE_S);
    eprintln!(
        "odometry {:.4} ± {:.4} m {:.3} ± {:.3} deg | scan-match {:.4} ± {:.4} m {:.3} ± {:.3} deg | {:?}",
        odo.translation_m.mean,
        odo.translation_m.std,
        odo.rotation_deg.mean,
        odo.rotation_deg.std,
        sm.translation_m.mean,
        sm.translation_m.std,
        sm.rotation_deg.mean,
        sm.rotation_deg.std,
        mapper.stats()
    );
    assert_eq!(
        (odo.used, sm.used),
        (1172, 1172),
        "every relation pairs with a scan"
    );
    assert!(
        odo.translation_m.mean > 1.0,
        "odometry alone drifts: {}",
        odo.translation_m.mean
    );
    assert!(
        sm.translation_m.mean < 0.08,
        "translational error {} m",
        sm.translation_m.mean
    );
    assert!(
        sm.rotation_deg.mean < 1.0,
        "rotational error {} deg",
        sm.rotation_deg.mean
    );
    assert!(sm.translation_m.mean * 10.0 < odo.translation_m.mean);
    let st = mapper.stats();
    assert_eq!(st.scans, 1988);
    assert!(st.matched > 1900, "{st:?}");
    assert_eq!(
        st.matched + st.fell_back() + st.rejected + 1,
        st.scans,
        "every scan but the first is matched, fell back or rejected: {st:?}"
    );
}

/// `graph`'s bound on CSAIL's mean translational relation error, metres (measured 0.0317 m, and
/// 0.030–0.032 m started 10–30 scans in; 0.034–0.036 m before odometry glitches were left to the
/// match; the issue's target of 0.010 m is not reached, see docs/scan-matching.md).
const GRAPH_CSAIL_BOUND_M: f64 = 0.034;
/// `graph`'s bounds on the drift-added Intel log (seed 1, the issue's 10 % / 3 % drift), metres:
/// nearby pairs (measured 0.031 m; 0.038 m before the search's motion prior; the drifted odometry
/// 0.045 m) and far-apart pairs (measured 0.20 m; 0.23 m searching every 5 nodes; 0.40 m before
/// the prior; odometry 13.6 m). The issue's
/// targets (0.03 m, 0.10 m) are not reached.
const INTEL_NEAR_BOUND_M: f64 = 0.036;
/// See `INTEL_NEAR_BOUND_M`.
const INTEL_FAR_BOUND_M: f64 = 0.3;

fn station() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rescue-station"))
}

/// Runs `eval-relations` and returns (stdout, the JSON report).
fn eval_cli(poses: &Path, relations: &Path, json: &Path) -> (String, serde_json::Value) {
    let out = station()
        .arg("eval-relations")
        .args([poses, relations])
        .arg("--json")
        .arg(json)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report = serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    (String::from_utf8_lossy(&out.stdout).into_owned(), report)
}

#[test]
fn map_writes_corrected_trajectories_that_eval_relations_scores() {
    let Some(dir) = csail() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let (poses, tum, stats) = (
        tmp.path().join("poses.txt"),
        tmp.path().join("poses.tum"),
        tmp.path().join("stats.json"),
    );
    let out = station()
        .arg("map")
        .arg(dir.join("mit-csail.clf"))
        .args(["--resolution", "0.05", "--pose-correction", "scan-match"])
        .arg("--poses-out")
        .arg(&poses)
        .arg("--trajectory-tum")
        .arg(&tum)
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
    assert_eq!(s["pose_correction"], "scan-match");
    assert_eq!(s["scans"], 1988);
    let matched = s["scans_matched"].as_u64().unwrap();
    let fell_back = s["scans_fell_back"].as_u64().unwrap();
    assert!(matched > 1900, "{s}");
    assert_eq!(
        fell_back,
        s["scans_fell_back_few_returns"].as_u64().unwrap()
            + s["scans_fell_back_diverged"].as_u64().unwrap()
    );

    // One line per scan, log timestamps kept.
    let text = std::fs::read_to_string(&poses).unwrap();
    let parsed = parse_poses(&text, "poses.txt").unwrap();
    assert_eq!(parsed.len(), 1988);
    assert!((parsed[0].timestamp - 1_134_864_629.895182).abs() < 1e-6);
    assert_eq!(
        parse_poses(&std::fs::read_to_string(&tum).unwrap(), "tum")
            .unwrap()
            .len(),
        1988
    );

    let relations = dir.join("mit-csail.relations");
    let (stdout, report) = eval_cli(&poses, &relations, &tmp.path().join("a.json"));
    assert!(stdout.contains("1172 used of 1172"), "{stdout}");
    let mean = report["translation_m"]["mean"].as_f64().unwrap();
    assert!(mean < 0.08, "{stdout}");
    // The TUM file scores the same.
    let (_, report_tum) = eval_cli(&tum, &relations, &tmp.path().join("b.json"));
    let mean_tum = report_tum["translation_m"]["mean"].as_f64().unwrap();
    assert!((mean - mean_tum).abs() < 1e-5, "{mean} vs {mean_tum}");
}

#[test]
fn map_without_correction_writes_the_logged_poses() {
    let Some(dir) = csail() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let poses = tmp.path().join("poses.txt");
    let out = station()
        .arg("map")
        .arg(dir.join("mit-csail.clf"))
        .arg("--poses-out")
        .arg(&poses)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let written = parse_poses(&std::fs::read_to_string(&poses).unwrap(), "poses").unwrap();
    let logged = scans(&dir.join("mit-csail.clf"));
    assert_eq!(written.len(), logged.len());
    for (w, l) in written.iter().zip(&logged) {
        assert!((w.timestamp - l.timestamp).abs() < 1e-6);
        let d = l.sensor_pose_in_map.between(&w.pose);
        assert!(
            d.x.hypot(d.y) < 1e-5 && d.theta.abs() < 1e-8,
            "{w:?} vs {l:?}"
        );
    }
}

/// `--pose-sigmas-out` is the pose graph's account: without `graph` there is none, and the run
/// says so instead of writing a file of zeros.
#[test]
fn pose_sigmas_need_the_pose_graph() {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("short.clf");
    let mut text = String::new();
    for k in 0..5 {
        let ranges = vec!["2.0"; 181].join(" ");
        let x = 0.1 * f64::from(k);
        text.push_str(&format!(
            "FLASER 181 {ranges} {x} 0 0 {x} 0 0 {t} host {t}\n",
            t = f64::from(k)
        ));
    }
    std::fs::write(&log, text).unwrap();
    let sigmas = tmp.path().join("sigmas.txt");
    let out = station()
        .arg("map")
        .arg(&log)
        .arg("--pose-sigmas-out")
        .arg(&sigmas)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--pose-sigmas-out needs --pose-correction graph (`none` keeps no account"),
        "{err}"
    );
    assert!(!sigmas.exists());
}

#[test]
fn eval_relations_on_a_hand_made_case_and_bad_input() {
    let tmp = tempfile::tempdir().unwrap();
    let poses = tmp.path().join("poses.txt");
    let relations = tmp.path().join("hand.relations");
    // Straight ahead 1 m per second; the reference says 1.1 m and 2° for the second step.
    std::fs::write(&poses, "# t x y theta\n0.0 0 0 0\n1.0 1 0 0\n2.0 2 0 0\n").unwrap();
    std::fs::write(
        &relations,
        "0.0 1.0 1.0 0 0 0 0 0\n1.0 2.0 1.1 0 0 0 0 0.03490658503988659\n",
    )
    .unwrap();
    let (stdout, report) = eval_cli(&poses, &relations, &tmp.path().join("r.json"));
    assert!(stdout.contains("2 used of 2"), "{stdout}");
    assert!((report["translation_m"]["mean"].as_f64().unwrap() - 0.05).abs() < 1e-9);
    assert!((report["translation_m"]["std"].as_f64().unwrap() - 0.05).abs() < 1e-9);
    assert!((report["rotation_deg"]["mean"].as_f64().unwrap() - 1.0).abs() < 1e-9);
    assert_eq!(report["errors"].as_array().unwrap().len(), 2);

    std::fs::write(
        &relations,
        "0.0 1.0 1.0 0 0 0 0 0\n0.0 1.0 oops 0 0 0 0 0\n",
    )
    .unwrap();
    let out = station()
        .arg("eval-relations")
        .args([&poses, &relations])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("hand.relations:2: field 3 is not a finite number"),
        "{err}"
    );

    // No relation matches any pose: an error, not a report of zeros.
    std::fs::write(&relations, "50.0 51.0 1.0 0 0 0 0 0\n").unwrap();
    let out = station()
        .arg("eval-relations")
        .args([&poses, &relations])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("none of the 1 relations"));
}

#[test]
fn eval_relations_into_a_reader_that_has_gone_ends_quietly() {
    // `eval-relations … | head -1`: the reader closes the pipe; the report used to panic.
    let tmp = tempfile::tempdir().unwrap();
    let (poses, relations, json) = (
        tmp.path().join("poses.txt"),
        tmp.path().join("hand.relations"),
        tmp.path().join("r.json"),
    );
    std::fs::write(&poses, "0.0 0 0 0\n1.0 1 0 0\n").unwrap();
    std::fs::write(&relations, "0.0 1.0 1.0 0 0 0 0 0\n").unwrap();
    let mut child = station()
        .arg("eval-relations")
        .args([&poses, &relations])
        .arg("--json")
        .arg(&json)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Closed before the command has read its files, so its first line meets a broken pipe.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    // The file it was asked for is written all the same.
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["used"], 1);
}

#[test]
fn pose_correction_on_a_live_link_is_refused_with_a_reason() {
    // Every mode works on a live robot's fallback map (tests/link.rs maps the simulated robot
    // with scan-match and graph, tests/ros2.rs a ROS 2 robot); the rest is refused with a reason.
    // Without --fallback there is no station map to correct.
    let out = station()
        .args(["map", "--connect", "tcp/127.0.0.1:9", "--seconds", "1"])
        .args(["--pose-correction", "graph"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("add --fallback"), "{err}");
    // A ROS 2 robot's own map is not the station's: nothing to correct.
    let out = station()
        .args([
            "map",
            "--ros2",
            "--connect",
            "tcp/127.0.0.1:9",
            "--seconds",
            "1",
        ])
        .args(["--robot-map", "--pose-correction", "scan-match"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("are for the fallback map"), "{err}");
    // A misspelt mode names the accepted ones.
    let out = station()
        .args(["map", "x.clf", "--pose-correction", "scanmatch"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("scan-match"), "{err}");
}

/// The replay's pose-correction switch (the station's replay panel) rebuilds the map with the same
/// matcher the `map` command uses, scan for scan, under the GUI's per-frame budget.
#[test]
fn the_replay_switch_runs_the_same_scan_matcher_under_the_frame_budget() {
    use rescue_station::station::replay::{Replay, ReplayLog};
    use std::sync::Arc;
    use std::time::Duration;
    let Some(dir) = csail() else { return };
    let scans: Vec<LaserScan> = scans(&dir.join("mit-csail.clf"))
        .into_iter()
        .take(400)
        .collect();
    let (expected, matched) = run(&scans, PoseCorrection::ScanMatch);
    let config = MapperConfig {
        resolution: 0.05,
        ..MapperConfig::default()
    };
    let log = ReplayLog::from_scans("csail", "mit-csail.clf", scans.clone());
    let mut r = Replay::new(Arc::new(log), config).unwrap();
    assert_eq!(r.pose_correction(), PoseCorrection::None);
    r.seek(r.duration_s());
    r.advance(0.0, Duration::from_secs(600));
    assert!(r.at_end());
    let logged: Vec<_> = r.path().poses().iter().map(|p| p.pose).collect();
    assert_eq!(
        logged,
        scans
            .iter()
            .map(|s| s.sensor_pose_in_map)
            .collect::<Vec<_>>()
    );

    let run_before = r.run();
    r.set_pose_correction(PoseCorrection::ScanMatch);
    assert_eq!(r.run(), run_before + 1, "consumers must start over");
    assert_eq!(r.scans_inserted(), 0);
    let mut frames = 0;
    while !r.at_end() {
        r.advance(0.0, Duration::from_millis(8));
        frames += 1;
        assert!(frames < 100_000, "the replay does not progress");
    }
    let corrected: Vec<_> = r.path().poses().iter().map(|p| p.pose).collect();
    assert_eq!(
        corrected,
        expected.iter().map(|p| p.pose).collect::<Vec<_>>()
    );
    assert_eq!(r.grid().first_difference(matched.grid()), None);
    let moved = corrected
        .iter()
        .zip(&logged)
        .map(|(a, b)| (a.x - b.x).hypot(a.y - b.y))
        .fold(0.0, f64::max);
    assert!(
        moved > 0.05,
        "the matcher corrected the odometry ({moved} m)"
    );
    assert_eq!(r.scans_fell_back(), matched.stats().fell_back());
}

/// `map --pose-correction graph` on CSAIL: the optimised trajectory in `--poses-out`, the counts in
/// `--stats-json`, scored by `eval-relations`.
#[test]
fn graph_mode_on_csail_writes_the_optimised_trajectory_and_its_counts() {
    let Some(dir) = csail() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let (poses, stats) = (tmp.path().join("poses.txt"), tmp.path().join("stats.json"));
    let out = station()
        .arg("map")
        .arg(dir.join("mit-csail.clf"))
        .args(["--resolution", "0.05", "--pose-correction", "graph"])
        .arg("--poses-out")
        .arg(&poses)
        .arg("--stats-json")
        .arg(&stats)
        .arg("--session-out")
        .arg(tmp.path().join("run.json"))
        .arg("--pdf")
        .arg(tmp.path().join("run.pdf"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The pose graph's account of its error goes with the map: into the session, and into the
    // briefing made from the run and from that session later.
    let session: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tmp.path().join("run.json")).unwrap())
            .unwrap();
    let sigmas = session["robots"][0]["position_sigmas_m"]
        .as_array()
        .unwrap();
    assert_eq!(sigmas.len(), 1988);
    assert_eq!(
        sigmas[0].as_f64(),
        Some(0.0),
        "the start is the map frame's origin"
    );
    assert!(
        sigmas
            .iter()
            .all(|v| v.as_f64().is_some_and(|s| s.is_finite() && s >= 0.0))
    );
    let out = station()
        .arg("export")
        .arg(tmp.path().join("run.json"))
        .arg("--pdf")
        .arg(tmp.path().join("later.pdf"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for pdf in ["run.pdf", "later.pdf"] {
        let text = common::pdf_text(&tmp.path().join(pdf));
        assert!(text.contains("How sure the positions are"), "{pdf}: {text}");
    }
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    eprintln!("{s}");
    assert_eq!(s["pose_correction"], "graph");
    assert_eq!(s["scans"], 1988);
    let c = &s["position_certainty"];
    let (typical, worst) = (
        c["typical_m"].as_f64().unwrap(),
        c["worst_m"].as_f64().unwrap(),
    );
    assert!(0.0 < typical && typical <= worst, "{c}");
    assert!(
        (0.0..=1.0).contains(&c["unsure_share"].as_f64().unwrap()),
        "{c}"
    );
    let n = |k: &str| s[k].as_u64().unwrap_or_else(|| panic!("{k} missing: {s}"));
    assert!(n("scans_matched") > 1900, "{s}");
    assert_eq!(
        n("scans_refused"),
        n("scans_refused_disagreement") + n("scans_refused_score")
    );
    assert_eq!(
        n("scans_fell_back"),
        n("scans_refused") + n("scans_fell_back_few_returns") + n("scans_fell_back_diverged")
    );
    assert_eq!(
        n("scans_matched") + n("scans_fell_back") + n("scans_rejected") + 1,
        1988,
        "every scan but the first is matched, fell back or rejected"
    );
    assert!(n("closure_searches") > 0, "{s}");
    assert!(
        n("closures_accepted") > 0,
        "the log revisits its corridors: {s}"
    );
    let _ = n("closures_rejected");
    assert!(n("optimizations") > 0 && n("graph_nodes") > 0, "{s}");
    // Its odometry is sampled off the scans' times: some steps are glitches the match decides.
    assert!(
        n("odometry_glitches") > 0 && n("odometry_glitches") < n("scans_fused_with_odometry"),
        "{s}"
    );

    let text = std::fs::read_to_string(&poses).unwrap();
    assert_eq!(parse_poses(&text, "poses.txt").unwrap().len(), 1988);
    let (stdout, report) = eval_cli(
        &poses,
        &dir.join("mit-csail.relations"),
        &tmp.path().join("a.json"),
    );
    assert!(stdout.contains("1172 used of 1172"), "{stdout}");
    let mean = report["translation_m"]["mean"].as_f64().unwrap();
    let rot = report["rotation_deg"]["mean"].as_f64().unwrap();
    eprintln!("graph on CSAIL: {stdout}");
    assert!(mean < GRAPH_CSAIL_BOUND_M, "{stdout}");
    assert!(rot < 1.0, "{stdout}");

    // A second truth, for the whole building rather than scan to scan: the corrected CSAIL log
    // (another SLAM's poses for 406 of these scans, recognised by their ranges, since its
    // timestamps were printed to 6 digits). Positions relative to its first scan.
    let corrected = dir.join("csail-corrected.log.gz");
    if !corrected.is_file() {
        eprintln!(
            "SKIPPED the corrected-log check: {} is absent",
            corrected.display()
        );
        return;
    }
    let raw = scans(&dir.join("mit-csail.clf"));
    let by_ranges: std::collections::HashMap<Vec<u32>, usize> = raw
        .iter()
        .enumerate()
        .map(|(i, s)| (s.ranges.iter().map(|r| r.to_bits()).collect(), i))
        .collect();
    let truth: Vec<(usize, rescue_station::mapping::geometry::Pose2)> = scans(&corrected)
        .iter()
        .map(|s| {
            let key: Vec<u32> = s.ranges.iter().map(|r| r.to_bits()).collect();
            (by_ranges[&key], s.sensor_pose_in_map)
        })
        .collect();
    assert_eq!(truth.len(), 406);
    let graph = parse_poses(&text, "poses.txt").unwrap();
    let (first, truth_first) = (graph[truth[0].0].pose, truth[0].1);
    let errors: Vec<f64> = truth
        .iter()
        .map(|&(i, t)| {
            let (ours, theirs) = (first.between(&graph[i].pose), truth_first.between(&t));
            (ours.x - theirs.x).hypot(ours.y - theirs.y)
        })
        .collect();
    let mean_error = errors.iter().sum::<f64>() / errors.len() as f64;
    let worst_error = errors.iter().copied().fold(0.0, f64::max);
    // How often the account's 3σ (relative to the map's origin, so less the start's own) holds.
    let sigma = |i: usize| sigmas[i].as_f64().unwrap();
    let s0 = sigma(truth[0].0);
    let within = truth
        .iter()
        .zip(&errors)
        .filter(|&(&(i, _), &e)| e <= 3.0 * (sigma(i).powi(2) - s0 * s0).max(0.0).sqrt())
        .count();
    let share = within as f64 / errors.len() as f64;
    eprintln!(
        "graph on CSAIL against the corrected log: mean {mean_error:.3} m, worst {worst_error:.3} m; \
         {:.0} % within 3σ",
        100.0 * share
    );
    // Measured 25 Dec 2026: mean 0.136 m, worst 0.54 m (the odometry: 9.8 / 27.6 m), 97 %.
    assert!(mean_error < 0.25 && worst_error < 1.0, "{errors:?}");
    assert!(share > 0.9, "{share}");
}

/// `graph` on CSAIL must not depend on luck in where the log starts. Started 10, 20 or 25 scans
/// in, the run meets the odometry freeze at 155 s in a different state; before the front end
/// carried the error of refused steps into its next search, two refusals in a row there left a
/// 20° heading error that no closure repaired (0.70, 0.85 and 0.76 m on the relations). Started
/// 30 scans in, closures agreeing on a 1 m correction were disowned while the closure kernel was
/// 2 σ wide (0.093 m).
#[test]
fn graph_mode_on_csail_does_not_depend_on_where_the_log_starts() {
    let Some(dir) = csail() else { return };
    let scans = scans(&dir.join("mit-csail.clf"));
    let relations = read_relations(&dir.join("mit-csail.relations")).unwrap();
    for skip in [10, 20, 25, 30] {
        let rest = scans.get(skip..).unwrap();
        let (_, mut mapper) = run(rest, PoseCorrection::Graph);
        mapper.finish();
        let poses = mapper.trajectory().unwrap();
        let e = evaluate_relations(&poses, &relations, DEFAULT_TOLERANCE_S);
        eprintln!(
            "graph on CSAIL from scan {skip}: {:.4} m, {:.3}° over {} relations",
            e.translation_m.mean, e.rotation_deg.mean, e.used
        );
        assert!(e.used > 1100, "{e:?}");
        assert!(
            e.translation_m.mean < GRAPH_CSAIL_BOUND_M,
            "from scan {skip}: {e:?}"
        );
    }
}

/// The corrected Intel log, or `None` (with a message) when `../shared` is absent.
fn intel() -> Option<PathBuf> {
    let intel = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/intel-research-lab/intel-corrected.log.gz"
    ));
    if !intel.is_file() {
        eprintln!("SKIPPED: {} is absent", intel.display());
        return None;
    }
    Some(intel.to_path_buf())
}

/// Mean translational errors of one drift-added run, metres.
struct DriftScores {
    odometry_near: f64,
    odometry_far: f64,
    graph_near: f64,
    graph_far: f64,
    graph_stats: serde_json::Value,
    /// `graph`'s positions, and `--pose-sigmas-out`'s position σ of each, per scan.
    graph_positions: Vec<(f64, f64)>,
    graph_sigmas: Vec<f64>,
}

impl std::fmt::Debug for DriftScores {
    // The per-scan columns would drown the figures in an assertion message.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DriftScores")
            .field("odometry_near", &self.odometry_near)
            .field("odometry_far", &self.odometry_far)
            .field("graph_near", &self.graph_near)
            .field("graph_far", &self.graph_far)
            .field("graph_stats", &self.graph_stats)
            .finish_non_exhaustive()
    }
}

/// The numeric columns of each non-comment line of a text file.
fn columns(path: &Path) -> Vec<Vec<f64>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect()
}

/// The drift-added Intel check end to end: `drift` (with `drift_args`) writes the drifted log and
/// the reference relations, `map --pose-correction none|graph` maps it, `eval-relations` scores
/// both against the corrected poses, nearby and far-apart pairs.
fn drift_and_score(intel: &Path, drift_args: &[&str]) -> DriftScores {
    drift_and_score_from(intel, drift_args, 0, 1, None)
}

/// [`drift_and_score`] with drift seed `seed`, the drifted log's first `skip` scans left out (as
/// if the robot had been switched on there), and `graph` given `config` (a
/// `--scan-match-config` JSON) when there is one.
fn drift_and_score_from(
    intel: &Path,
    drift_args: &[&str],
    skip: usize,
    seed: u64,
    config: Option<&str>,
) -> DriftScores {
    let tmp = tempfile::tempdir().unwrap();
    let p = |n: &str| tmp.path().join(n);
    let mut graph_args = vec![
        std::ffi::OsString::from("--pose-sigmas-out"),
        p("sigmas.txt").into(),
    ];
    if let Some(config) = config {
        std::fs::write(p("config.json"), config).unwrap();
        graph_args.extend(["--scan-match-config".into(), p("config.json").into()]);
    }
    let out = station()
        .arg("drift")
        .arg(intel)
        .arg("--out")
        .arg(p("drifted.clf"))
        .arg("--near-relations")
        .arg(p("near.relations"))
        .arg("--far-relations")
        .arg(p("far.relations"))
        .args(["--seed", &seed.to_string()])
        .args(drift_args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    if skip > 0 {
        let drifted = std::fs::read_to_string(p("drifted.clf")).unwrap();
        let mut scans = 0;
        let kept: String = drifted
            .lines()
            .filter(|l| {
                let scan = l.starts_with("FLASER");
                scans += usize::from(scan);
                !scan || scans > skip
            })
            .map(|l| format!("{l}\n"))
            .collect();
        std::fs::write(p("drifted.clf"), kept).unwrap();
    }
    let score = |poses: &Path, rel: &str| {
        let (stdout, report) = eval_cli(poses, &p(rel), &p("r.json"));
        eprintln!("{} / {rel}: {stdout}", poses.display());
        report["translation_m"]["mean"].as_f64().unwrap()
    };
    for mode in ["none", "graph"] {
        let poses = p(&format!("{mode}.txt"));
        let out = station()
            .arg("map")
            .arg(p("drifted.clf"))
            .args(["--resolution", "0.05", "--pose-correction", mode])
            .arg("--poses-out")
            .arg(&poses)
            .arg("--stats-json")
            .arg(p(&format!("{mode}.json")))
            .args(if mode == "graph" {
                &graph_args[..]
            } else {
                &[]
            })
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let graph_stats =
        serde_json::from_str(&std::fs::read_to_string(p("graph.json")).unwrap()).unwrap();
    let scores = DriftScores {
        odometry_near: score(&p("none.txt"), "near.relations"),
        odometry_far: score(&p("none.txt"), "far.relations"),
        graph_near: score(&p("graph.txt"), "near.relations"),
        graph_far: score(&p("graph.txt"), "far.relations"),
        graph_stats,
        graph_positions: columns(&p("graph.txt"))
            .iter()
            .map(|c| (c[1], c[2]))
            .collect(),
        graph_sigmas: columns(&p("sigmas.txt")).iter().map(|c| c[1]).collect(),
    };
    eprintln!(
        "{drift_args:?}: near {} / {} m, far {} / {} m (odometry / graph)",
        scores.odometry_near, scores.graph_near, scores.odometry_far, scores.graph_far
    );
    scores
}

/// The issue's drift (10 % noise, 3 % turn scale error) on the corrected Intel log: `graph`
/// removes most of it.
#[test]
fn graph_mode_removes_drift_added_to_the_corrected_intel_log() {
    let Some(intel) = intel() else { return };
    let s = drift_and_score(&intel, &[]);
    assert!(
        s.odometry_far > 0.5,
        "the drift is real: far-apart pairs {} m",
        s.odometry_far
    );
    assert!(
        s.graph_near < INTEL_NEAR_BOUND_M && s.graph_near < 1.2 * s.odometry_near,
        "nearby pairs: {s:?}"
    );
    assert!(
        s.graph_far < INTEL_FAR_BOUND_M && s.graph_far * 20.0 < s.odometry_far,
        "far-apart pairs: {s:?}"
    );
}

/// The same check on scans re-cast from the corrected poses (`drift --recast`), whose truth is
/// exact: the nearby pairs come out well below the 0.021–0.026 m that the reference's own jitter
/// costs a trajectory on the real scans, and the far-apart pairs within the issue's 0.10 m
/// (docs/scan-matching.md; seed 1: 0.0089 / 0.068 m; 0.012 / 0.16 m before the end-of-run
/// alignment, 0.018 m near before the fusion learnt the matcher's error).
#[test]
fn graph_mode_on_recast_intel_scans_is_scored_against_an_exact_truth() {
    let Some(intel) = intel() else { return };
    let s = drift_and_score(&intel, &["--recast"]);
    assert!(s.odometry_far > 0.5, "the drift is real: {s:?}");
    assert!(s.graph_near < 0.016, "nearby pairs: {s:?}");
    // Re-cast with 1 cm of range noise, the scans pin the pose better than the matcher's
    // configured error: the fusion learns so (seed 1: 0.62 in translation).
    let scale = &s.graph_stats["fusion_matcher_scale"];
    let translation = scale[0].as_f64().expect("a learnt matcher scale");
    assert!(
        (fusion::MIN_MATCHER_SCALE..0.8).contains(&translation),
        "{scale}"
    );
    assert!(
        s.graph_far < 0.10 && s.graph_far * 20.0 < s.odometry_far,
        "far-apart pairs: {s:?}"
    );
    assert!(
        s.graph_stats["alignment_edges"].as_u64().unwrap_or(0) > 1000,
        "the end-of-run alignment ran: {s:?}"
    );
    // The pose graph's own σ against the exact truth (the corrected poses, and the drifted log
    // starts where they do). It is the graph's belief without the end-of-run alignment (whose
    // edges measure the same scans again), so it is cautious: seed 1 97.8 % within 3σ, seeds
    // 5–16 98–100 % (before the alignment: 66 % and 84–100 %). It used to be larger where the
    // error was larger too (the least sure third of seed 1's poses 1.4× the error of the surest);
    // the alignment takes out most of the error away from the closures, and what is left on
    // seed 1 is a mistake the closures confirmed near the start (0.12 m off, σ under 3 cm): the
    // surest third is now 0.077 m off and the least sure 0.049 m (9 of seeds 5–16 keep the order).
    let tmp = tempfile::tempdir().unwrap();
    let truth_file = tmp.path().join("truth.txt");
    let out = station()
        .arg("map")
        .arg(&intel)
        .arg("--poses-out")
        .arg(&truth_file)
        .output()
        .unwrap();
    assert!(out.status.success());
    let truth = columns(&truth_file);
    assert_eq!(truth.len(), s.graph_sigmas.len());
    let mut rows: Vec<(f64, f64)> = truth
        .iter()
        .zip(&s.graph_positions)
        .zip(&s.graph_sigmas)
        .map(|((t, g), &sigma)| (sigma, (g.0 - t[1]).hypot(g.1 - t[2])))
        .collect();
    let within = rows.iter().filter(|(sigma, e)| *e <= 3.0 * sigma).count();
    rows.sort_by(|a, b| a.0.total_cmp(&b.0));
    let third = rows.len() / 3;
    let mean = |r: &[(f64, f64)]| r.iter().map(|x| x.1).sum::<f64>() / r.len() as f64;
    let (surest, least) = (mean(&rows[..third]), mean(&rows[2 * third..]));
    eprintln!(
        "re-cast: {within} of {} within 3σ; true error {surest:.3} m where surest, {least:.3} m where least sure",
        rows.len()
    );
    assert!(
        within as f64 >= 0.9 * rows.len() as f64,
        "{within} of {} poses within 3σ",
        rows.len()
    );
}

/// An absurd `--recast-noise` is refused by its flag's name, before anything is read or written.
#[test]
fn drift_refuses_an_absurd_recast_noise_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("drifted.clf");
    let run = station()
        .arg("drift")
        .arg(tmp.path().join("absent.clf"))
        .arg("--out")
        .arg(&out)
        .args(["--recast", "--recast-noise", "5"])
        .output()
        .unwrap();
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains("--recast-noise must be 0 to 1 metres, got 5"),
        "{stderr}"
    );
    assert_eq!(
        stderr.matches("--recast-noise").count(),
        1,
        "said once: {stderr}"
    );
    assert!(!out.exists());
}

/// Started 10 scans in, the issue's drift seed 1 has a turn in place (scan 761) matched 8° off.
/// Every closure after it was onto nodes after the turn, and each one shrank the heading window
/// of the next search back to its 3° base, so the heading stayed 12–15° off to the end of the log
/// (far-apart pairs 0.544 m). The heading window against an old part of the map now grows with
/// the travel since a closure whose loop took that part in.
#[test]
fn graph_mode_recovers_a_heading_lost_at_a_turn_in_place() {
    let Some(intel) = intel() else { return };
    let s = drift_and_score_from(&intel, &[], 10, 1, None);
    // Measured: 0.0286 / 0.188 m with the end-of-run alignment (against the reference, which
    // disagrees with its scans: docs/scan-matching.md); 0.0305 / 0.163 m without it, with either
    // heading-window base (0.0299 / 0.222 m when the per-part window came in, 0.0300 / 0.544 m
    // before it).
    assert!(
        s.graph_near < INTEL_NEAR_BOUND_M && s.graph_far < INTEL_FAR_BOUND_M,
        "{s:?}"
    );
}

/// Re-cast drift seed 7 turns 10° wrong over scans 256–261, where no closure is. Searching
/// against four chains of old nodes (`closure_chains` 4) accepts closures onto the stretch mapped
/// just after, which shares that heading, and each keeps the heading window near its base; with a
/// base of 0.05 rad (3°) the 10° could never be found again, and the far-apart pairs came out
/// 1.35 m. The base is now 0.2 rad.
#[test]
fn graph_mode_finds_a_heading_error_its_recent_closures_share() {
    let Some(intel) = intel() else { return };
    let s = drift_and_score_from(
        &intel,
        &["--recast"],
        0,
        7,
        Some(r#"{"closure_chains": 4}"#),
    );
    // Measured: 0.0088 / 0.0574 m (0.0119 / 0.0725 m without the end-of-run alignment, 0.0120 /
    // 1.348 m with the 0.05 rad base).
    assert!(s.graph_far < 0.2 && s.graph_near < 0.016, "{s:?}");
}

/// Runs `pose-jitter` and returns the per-pose jitter it prints for each gap: heading (degrees)
/// and position (metres per axis).
fn pose_jitter_cli(args: &[&std::ffi::OsStr]) -> Vec<(f64, f64)> {
    let out = station().arg("pose-jitter").args(args).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("{stdout}");
    stdout
        .lines()
        .filter_map(|l| l.split("per-pose jitter ").nth(1))
        .filter_map(|v| {
            let (deg, m) = v.split_once(" deg, ")?;
            Some((
                deg.parse().ok()?,
                m.trim_end_matches(" m per axis").parse().ok()?,
            ))
        })
        .collect()
}

/// The truth of the drift-added check is itself a SLAM result, and its poses jitter from one to
/// the next against what scan-to-scan ICP sees (measured at gaps 1 / 2: 0.30 / 0.39° and 1.2 /
/// 1.4 cm per axis): that alone scores 0.021–0.026 m on the nearby pairs and 0.067–0.086 m on the
/// far-apart pairs, under any estimate that follows the scans. The check finds 0.3° and 1 cm more jitter
/// added to those poses, and names what it cannot read.
#[test]
fn pose_jitter_measures_the_intel_reference_and_finds_added_jitter() {
    let Some(intel) = intel() else { return };
    let reference = pose_jitter_cli(&[intel.as_os_str(), "--gaps".as_ref(), "2".as_ref()]);
    assert_eq!(reference.len(), 2, "{reference:?}");
    assert!(
        reference
            .iter()
            .all(|(deg, m)| (0.2..0.5).contains(deg) && (0.005..0.02).contains(m)),
        "{reference:?}"
    );
    let tmp = tempfile::tempdir().unwrap();
    // The same measurement as JSON, for scripts.
    let json = tmp.path().join("jitter.json");
    let again = pose_jitter_cli(&[
        intel.as_os_str(),
        "--gaps".as_ref(),
        "2".as_ref(),
        "--json".as_ref(),
        json.as_os_str(),
    ]);
    assert_eq!(again, reference);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["scans_with_pose"], 910, "{report}");
    for (k, (deg, m)) in reference.iter().enumerate() {
        let gap = &report["gaps"][k];
        assert_eq!(gap["gap"], k + 1, "{report}");
        assert!(
            (gap["heading_jitter_deg"].as_f64().unwrap() - deg).abs() < 1e-3,
            "{report}"
        );
        assert!(
            (gap["position_jitter_m_per_axis"].as_f64().unwrap() - m).abs() < 1e-4,
            "{report}"
        );
    }
    let mut rng = SplitMix64::new(3);
    let jittered: Vec<TimedPose> = scans(&intel)
        .iter()
        .map(|s| {
            let p = s.sensor_pose_in_map;
            TimedPose {
                timestamp: s.timestamp,
                pose: Pose2::new(
                    p.x + 0.01 * rng.normal(),
                    p.y + 0.01 * rng.normal(),
                    p.theta + 0.3f64.to_radians() * rng.normal(),
                ),
            }
        })
        .collect();
    let poses = tmp.path().join("jittered.txt");
    std::fs::write(&poses, format_poses(&jittered)).unwrap();
    let args = [
        intel.as_os_str(),
        "--poses".as_ref(),
        poses.as_os_str(),
        "--gaps".as_ref(),
        "2".as_ref(),
    ];
    let found = pose_jitter_cli(&args);
    assert_eq!(found.len(), 2, "{found:?}");
    for ((r_deg, r_m), (f_deg, f_m)) in reference.iter().zip(&found) {
        let (e_deg, e_m) = (r_deg.hypot(0.3), r_m.hypot(0.01));
        assert!(
            (f_deg - e_deg).abs() < 0.07 && (f_m - e_m).abs() < 0.003,
            "found {f_deg}° {f_m} m against {e_deg}° {e_m} m"
        );
    }
    // What it cannot read fails, naming it.
    let refused = |args: &[&std::ffi::OsStr], what: &[&str]| {
        let out = station().arg("pose-jitter").args(args).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && what.iter().all(|w| stderr.contains(w)),
            "{stderr}"
        );
    };
    refused(
        &["/nonexistent/log.clf".as_ref()],
        &["/nonexistent/log.clf"],
    );
    let later: Vec<TimedPose> = jittered
        .iter()
        .map(|p| TimedPose {
            timestamp: p.timestamp + 1e4,
            ..*p
        })
        .collect();
    std::fs::write(&poses, format_poses(&later)).unwrap();
    refused(
        &[intel.as_os_str(), "--poses".as_ref(), poses.as_os_str()],
        &["jittered.txt", "none of the 910"],
    );
    refused(
        &[intel.as_os_str(), "--gaps".as_ref(), "0".as_ref()],
        &["--gaps"],
    );
}

/// Almost no drift (0.1 % noise, no scale error): the odometry is better than any match, and
/// `graph` must not make the trajectory worse than it. It learns the odometry's error from the
/// run and keeps to it (it used to make far-apart pairs 11 times worse: 0.11 → 1.18 m).
#[test]
fn graph_mode_is_not_worse_than_good_odometry() {
    let Some(intel) = intel() else { return };
    let s = drift_and_score(
        &intel,
        &[
            "--translation-noise",
            "0.001",
            "--rotation-noise",
            "0.001",
            "--rotation-scale-error",
            "0",
        ],
    );
    // Measured: odometry 0.0004 / 0.108 m, graph 0.0006 / 0.042 m (0.0008 / 0.029 m before the
    // end-of-run alignment, which follows the scans where this odometry follows the reference;
    // 0.0020 / 0.036 m before the warm-up was mapped again on the odometry and refused steps kept
    // its learnt error, 0.0043 / 0.046 m before the search's motion prior).
    assert!(
        s.graph_far <= s.odometry_far,
        "far-apart pairs no worse than the odometry: {s:?}"
    );
    assert!(
        s.graph_near < 0.0015,
        "nearby pairs within a millimetre of the odometry's: {s:?}"
    );
    assert_eq!(
        s.graph_stats["warm_up_replays"].as_u64(),
        Some(1),
        "the start is mapped again once the odometry proves better than the matcher: {s:?}"
    );
    let fused = s.graph_stats["scans_fused_with_odometry"].as_u64().unwrap();
    let matched = s.graph_stats["scans_matched"].as_u64().unwrap();
    assert!(
        fused * 10 > matched * 9,
        "nearly every match is fused with the odometry: {s:?}"
    );
}

/// The replay panel's third mode: the pose graph closes CSAIL's loops while the log plays under
/// the frame budget, the map and path are redrawn from its poses (off the GUI thread) while it
/// plays, and the end result is exactly what `map LOG --pose-correction graph` gives.
#[test]
fn the_replay_closes_loops_with_the_graph_and_ends_where_map_does() {
    use rescue_station::station::replay::{Replay, ReplayLog};
    use std::sync::Arc;
    use std::time::Duration;
    let Some(dir) = csail() else { return };
    let scans = scans(&dir.join("mit-csail.clf"));
    let (_, mut offline) = run(&scans, PoseCorrection::Graph);
    offline.finish();
    let expected = offline.trajectory().unwrap();
    let config = MapperConfig {
        resolution: 0.05,
        ..MapperConfig::default()
    };
    let log = ReplayLog::from_scans("csail", "mit-csail.clf", scans.clone());
    let mut r = Replay::new(Arc::new(log), config).unwrap();
    r.set_pose_correction(PoseCorrection::Graph);
    r.seek(r.duration_s());
    let generation = r.grid_generation();
    let (mut frames, mut redrawn_while_playing) = (0, 0);
    while !r.at_end() || r.grid_generation() == generation {
        let before = r.grid_generation();
        r.advance(0.0, Duration::from_millis(8));
        if !r.at_end() && r.grid_generation() != before {
            redrawn_while_playing += 1;
        }
        frames += 1;
        assert!(frames < 200_000, "the replay does not progress");
    }
    // The redraws run on their own thread and land while the log plays.
    assert!(redrawn_while_playing > 0, "no redraw while playing");
    // The frames after the end: the final optimisation, alignment and redraw run on a thread of
    // their own, and the first frame after they are done installs them.
    r.advance(0.0, Duration::from_millis(8));
    while r.finishing() {
        std::thread::sleep(Duration::from_millis(10));
        r.advance(0.0, Duration::from_millis(8));
        frames += 1;
        assert!(frames < 400_000, "the replay's end never finishes");
    }
    let stats = r.correction_stats();
    assert!(stats.closures_accepted > 0, "{stats:?}");
    assert!(r.grid_generation() > generation, "the map was redrawn");
    let replayed: Vec<_> = r.path().poses().iter().map(|p| p.pose).collect();
    assert_eq!(
        replayed,
        expected.iter().map(|p| p.pose).collect::<Vec<_>>()
    );
    assert_eq!(r.grid().first_difference(offline.grid()), None);
    // And the pose graph's account of its error, for the map view's dotted stretches.
    let offline_sigmas: Vec<f64> = offline
        .pose_sigmas()
        .unwrap()
        .iter()
        .map(|s| s.position_m)
        .collect();
    assert_eq!(r.position_sigmas(), &offline_sigmas[..]);
}

/// The simulated robot (the reference robot's sensor: 91 beams over 162°, 4 m) drives its route
/// around the yellow arena for 400 s with its wheel odometry made much worse (noise and slip
/// turned up, a 10° compass). `graph` closes the loop and ends clearly better than the odometry
/// (measured: odometry 0.37 m, `graph` 0.089 m, mean relative error between scans 10 apart). Without
/// the fusion it is 1.61 m: the matches alone are worse than this odometry. Before the match error
/// followed the scan's information, the fused result was 0.67 m, still worse than the odometry.
#[test]
fn graph_mode_closes_the_loop_of_a_drifting_simulated_robot() {
    use rescue_station::mapping::geometry::Pose2;
    let run = |config: ScanMatchConfig| {
        let mut world = common::drifting_loop();
        let mut mapper =
            CorrectedMapper::new(MapperConfig::default(), PoseCorrection::Graph, config).unwrap();
        let (mut truth, mut odometry): (Vec<Pose2>, Vec<Pose2>) = (Vec::new(), Vec::new());
        while world.time() < 400.0 {
            if let Some(frame) = world.step() {
                truth.push(frame.sensor_truth);
                odometry.push(frame.scan.sensor_pose_in_map);
                mapper.insert_scan(&frame.scan);
            }
        }
        mapper.finish();
        let corrected: Vec<Pose2> = mapper
            .trajectory()
            .unwrap()
            .iter()
            .map(|p| p.pose)
            .collect();
        assert_eq!(corrected.len(), truth.len());
        // Mean error of the relative pose between every 10th scan and every 10th later one.
        let rel_err = |path: &[Pose2]| {
            let (mut sum, mut n) = (0.0, 0usize);
            for i in (0..truth.len()).step_by(10) {
                for j in (i + 10..truth.len()).step_by(10) {
                    let e = truth[i]
                        .between(&truth[j])
                        .between(&path[i].between(&path[j]));
                    sum += e.x.hypot(e.y);
                    n += 1;
                }
            }
            sum / n.max(1) as f64
        };
        (rel_err(&odometry), rel_err(&corrected), *mapper.stats())
    };
    let (odo, fused, stats) = run(ScanMatchConfig::default());
    let (_, unfused, _) = run(ScanMatchConfig {
        fuse_odometry: false,
        ..ScanMatchConfig::default()
    });
    eprintln!(
        "sim loop: odometry {odo:.3} m, graph {fused:.3} m, unfused {unfused:.3} m; {stats:?}"
    );
    assert!(odo > 0.3, "the odometry drifts: {odo} m");
    assert!(
        stats.closures_accepted > 0,
        "the route comes round again and the loop is closed: {stats:?}"
    );
    // Measured: odometry 0.369 m, graph 0.089 m (0.094 m searching every 5 nodes, 0.13 m before
    // the search's motion prior), unfused 0.381 m; searching every 2 with `closure_pending` 6,
    // the closures expired unconfirmed and it was 0.271 m.
    assert!(
        fused < 0.4 * odo,
        "graph {fused} m against the odometry's {odo} m"
    );
    assert!(
        fused < 0.3 * unfused,
        "the fusion: {fused} m against {unfused} m without it"
    );
}

/// Duke's loop5 runs round a rectangle of long corridors, where the map cannot tell how far the
/// robot went along them and the odometry can. Before the correlative search had a motion prior,
/// `graph` matched corridor steps short and the loop came out at 47.3 m of path against the
/// odometry's 56.1 m (−16 %); now 55.5 m. No loop closure is required: Duke's is closed by luck
/// or not at all (docs/scan-matching.md: of ten start offsets, the occupancy-only front end closed
/// it from one, the whole log, and the current one from none).
#[test]
fn graph_mode_keeps_the_length_of_dukes_corridors() {
    let log = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/duke-loop5/loop5.log"
    ));
    if !log.is_file() {
        eprintln!("SKIPPED: {} is absent", log.display());
        return;
    }
    let scans = scans(log);
    let (odometry, _) = run(&scans, PoseCorrection::None);
    let (_, mut graph) = run(&scans, PoseCorrection::Graph);
    graph.finish();
    let optimised = graph.trajectory().unwrap();
    let length = |poses: Vec<TimedPose>| poses.into_iter().collect::<Trajectory>().length_m();
    let (l_odo, l_graph) = (length(odometry), length(optimised));
    eprintln!(
        "duke loop5: odometry path {l_odo:.2} m, graph {l_graph:.2} m; {:?}",
        graph.stats()
    );
    assert!(
        (l_graph / l_odo - 1.0).abs() < 0.05,
        "graph path {l_graph:.2} m against the odometry's {l_odo:.2} m"
    );
}
