//! Speed of the pose-correcting mapper (`map --pose-correction scan-match`).
//!
//! - `csail_log_scan_match_0.05m`: the whole MIT CSAIL log (1988 scans × 361 beams, 424 s of data)
//!   through `CorrectedMapper` at 0.05 m: prediction, matching, the matcher's map update and the
//!   belief-grid insertion, from empty maps each time. The target is 100× real time on one
//!   core: under 4.24 s for the log, about 2.1 ms per scan. Throughput is reported in scans.
//! - `csail_log_odometry_only_0.05m`: the same log in the default mode, for comparison.
//!
//! Skips with a message when ../shared/data is absent.

use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rescue_station::logs::{LogOptions, read_log};
use rescue_station::mapping::mapper::MapperConfig;
use rescue_station::mapping::scan::LaserScan;
use rescue_station::mapping::scanmatch::{CorrectedMapper, PoseCorrection, ScanMatchConfig};

fn bench_csail(c: &mut Criterion) {
    let path = std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/mit-csail/mit-csail.clf"
    ));
    let log = match read_log(path, LogOptions::default()) {
        Ok(log) => log,
        Err(e) => {
            eprintln!("SKIPPED csail_log_scan_match: {e}");
            return;
        }
    };
    let scans: Vec<&LaserScan> = log.scans().collect();
    let config = MapperConfig {
        resolution: 0.05,
        ..MapperConfig::default()
    };
    let mut group = c.benchmark_group("scanmatch");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(40));
    group.throughput(Throughput::Elements(scans.len() as u64));
    for (name, mode) in [
        ("csail_log_scan_match_0.05m", PoseCorrection::ScanMatch),
        ("csail_log_odometry_only_0.05m", PoseCorrection::None),
    ] {
        group.bench_function(name, |b| {
            b.iter(|| {
                let mut m = CorrectedMapper::new(config, mode, ScanMatchConfig::default())
                    .expect("valid settings");
                for s in &scans {
                    m.insert_scan(s);
                }
                m
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_csail);
criterion_main!(benches);
