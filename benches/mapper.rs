//! Insertion speed of the fallback mapper.
//!
//! - `synthetic_1081x30m`: a 1081-beam, 270° scanner with ranges 20–29.9 m at 0.05 m cells (the
//!   issue's target: ≥ 4e8 cells/s single-threaded). Throughput is reported in cells.
//! - `csail_log`: the whole MIT CSAIL log (1988 scans × 361 beams) at 0.05 m, reliable 3 m and 30 m,
//!   when ../shared/data is present.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rescue_station::mapping::geometry::Pose2;
use rescue_station::mapping::grid::BeliefGrid;
use rescue_station::mapping::mapper::{MapperConfig, insert_scan};
use rescue_station::mapping::scan::LaserScan;

fn synthetic_scans() -> Vec<LaserScan> {
    // Deterministic pseudo-random ranges so runs compare.
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..16)
        .map(|k| LaserScan {
            timestamp: k as f64,
            angle_min: -135f64.to_radians(),
            angle_increment: 270f64.to_radians() / 1080.0,
            ranges: (0..1081).map(|_| (20.0 + 9.9 * next()) as f32).collect(),
            sensor_pose_in_map: Pose2::new(0.3 * k as f64, 0.1 * k as f64, 0.05 * k as f64),
            odom_pose: None,
        })
        .collect()
}

fn bench_synthetic(c: &mut Criterion) {
    let config = MapperConfig {
        resolution: 0.05,
        reliable_distance: 30.0,
        ..MapperConfig::default()
    };
    let scans = synthetic_scans();
    // Count the cells once, then measure.
    let mut grid = BeliefGrid::new(config.resolution).unwrap();
    let cells: u64 = scans
        .iter()
        .map(|s| insert_scan(&mut grid, &config, &s.sensor_pose_in_map, s).cells_updated)
        .sum();
    let mut group = c.benchmark_group("mapper");
    group.throughput(Throughput::Elements(cells));
    group.bench_function("synthetic_1081x30m_16scans_cells", |b| {
        b.iter(|| {
            for s in &scans {
                insert_scan(&mut grid, &config, &s.sensor_pose_in_map, s);
            }
        })
    });
    group.throughput(Throughput::Elements(16 * 1081));
    group.bench_function("synthetic_1081x30m_16scans_beams", |b| {
        b.iter(|| {
            for s in &scans {
                insert_scan(&mut grid, &config, &s.sensor_pose_in_map, s);
            }
        })
    });
    group.finish();
}

fn bench_csail(c: &mut Criterion) {
    let path = std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/mit-csail/mit-csail.clf"
    ));
    let log =
        match rescue_station::logs::read_log(path, rescue_station::logs::LogOptions::default()) {
            Ok(log) => log,
            Err(e) => {
                eprintln!("SKIPPED csail_log: {e}");
                return;
            }
        };
    let scans: Vec<&LaserScan> = log.scans().collect();
    let mut group = c.benchmark_group("mapper");
    group.sample_size(20);
    for reliable in [3.0, 30.0] {
        let config = MapperConfig {
            resolution: 0.05,
            reliable_distance: reliable,
            ..MapperConfig::default()
        };
        let mut grid = BeliefGrid::new(config.resolution).unwrap();
        let cells: u64 = scans
            .iter()
            .map(|s| insert_scan(&mut grid, &config, &s.sensor_pose_in_map, s).cells_updated)
            .sum();
        group.throughput(Throughput::Elements(cells));
        group.bench_function(format!("csail_log_0.05m_reliable{reliable}m_cells"), |b| {
            b.iter(|| {
                let mut grid = BeliefGrid::new(config.resolution).unwrap();
                for s in &scans {
                    insert_scan(&mut grid, &config, &s.sensor_pose_in_map, s);
                }
                grid
            })
        });
        group.throughput(Throughput::Elements((scans.len() * 361) as u64));
        group.bench_function(format!("csail_log_0.05m_reliable{reliable}m_beams"), |b| {
            b.iter(|| {
                let mut grid = BeliefGrid::new(config.resolution).unwrap();
                for s in &scans {
                    insert_scan(&mut grid, &config, &s.sensor_pose_in_map, s);
                }
                grid
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_synthetic, bench_csail);
criterion_main!(benches);
