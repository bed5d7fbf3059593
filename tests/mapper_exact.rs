//! The fast mapper against its executable specification on whole recorded logs: the same cells,
//! tile order, tile stamps and counts as `mapper::reference_insert_scan`, scan after scan, at the
//! building-scale resolution (5 cm) with the seed's 3 m and with 30 m beams.
//!
//! Skips with a message when `../shared/data` is absent (`RESCUE_SHARED` names `../shared` when the
//! checkout is not beside it, e.g. a git worktree).

use std::path::PathBuf;

use rescue_station::logs::{LogOptions, read_log};
use rescue_station::mapping::grid::BeliefGrid;
use rescue_station::mapping::mapper::{Mapper, MapperConfig, reference_insert_scan};

fn shared(rel: &str) -> Option<PathBuf> {
    let p = std::env::var_os("RESCUE_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"))
        .join("data")
        .join(rel);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("SKIPPED: {} not found", p.display());
        None
    }
}

fn check_log(rel: &str, reliable_distance: f64) {
    let Some(path) = shared(rel) else {
        return;
    };
    let log = read_log(&path, LogOptions::default()).expect("log reads");
    let config = MapperConfig {
        resolution: 0.05,
        reliable_distance,
        ..MapperConfig::default()
    };
    let mut fast = Mapper::new(config).unwrap();
    let mut plain = BeliefGrid::new(config.resolution).unwrap();
    let mut scans = 0;
    for scan in log.scans() {
        let a = fast.insert_scan(scan);
        let b = reference_insert_scan(&mut plain, &config, &scan.sensor_pose_in_map, scan);
        assert_eq!(a, b, "{rel}: counts of scan {scans}");
        scans += 1;
    }
    assert!(scans > 100, "{rel}: only {scans} scans");
    assert_eq!(
        fast.grid().first_difference(&plain),
        None,
        "{rel} at {reliable_distance} m"
    );
    let stamps = |g: &BeliefGrid| {
        g.tiles()
            .map(|t| (t.index(), t.version()))
            .collect::<Vec<_>>()
    };
    assert_eq!(stamps(fast.grid()), stamps(&plain), "{rel}: tile order");
    assert_eq!(fast.grid().census(), plain.census());
    eprintln!(
        "{rel} at 0.05 m, reliable {reliable_distance} m: {} scans, {} cells updated, census {:?}",
        scans,
        fast.stats().cells_updated,
        fast.grid().census()
    );
}

#[test]
fn csail_at_5cm_is_cell_for_cell_the_reference() {
    check_log("mit-csail/mit-csail.clf", 3.0);
    check_log("mit-csail/mit-csail.clf", 30.0);
}

#[test]
fn intel_at_5cm_is_cell_for_cell_the_reference() {
    check_log("intel-research-lab/intel-corrected.log.gz", 30.0);
}

#[test]
fn duke_at_5cm_is_cell_for_cell_the_reference() {
    check_log("duke-loop5/loop5.log", 30.0);
}
