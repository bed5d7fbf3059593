//! Insertion speed of the fallback mapper on whole logs: a cold grid, every scan once, as `map`
//! does (no warm grid, no repeated scans).
//!
//! - `synthetic_2000x1081_30m`: the log of the side-by-side comparison with the C++ reference
//!   (`../shared/bench`, `scripts/bench-vs-ref.sh`): 2000 scans × 1081 beams, 180°, 30 m, at 5 cm
//!   cells (212 317 970 cell updates). Generated once into `target/bench-data/` with
//!   `../shared/bench/gen_clf.py` (needs python3); skipped when that is not available.
//! - `csail_0.05m_reliable{3,30}m`: the MIT CSAIL log at 5 cm, seed range and 30 m, when
//!   `../shared/data` is present.
//! - `*_reference`: the same log through `mapper::reference_insert_scan`, the plain cell-by-cell
//!   implementation the fast path must equal (tests/mapper_exact.rs), for scale.
//!
//! Throughput is in cell updates (end cells + crossed cells). The ratio against the C++
//! reference is `scripts/bench-vs-ref.sh`'s job (same log, same run).

use std::path::{Path, PathBuf};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rescue_station::logs::{LogOptions, read_log};
use rescue_station::mapping::grid::BeliefGrid;
use rescue_station::mapping::mapper::{Mapper, MapperConfig, reference_insert_scan};
use rescue_station::mapping::scan::LaserScan;

/// `../shared` beside the checkout, or `$RESCUE_SHARED` (a git worktree elsewhere).
fn shared() -> PathBuf {
    std::env::var_os("RESCUE_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared"))
}

/// The synthetic log of the comparison, generated on first use.
fn synthetic_log() -> Result<PathBuf, String> {
    let out_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench-data");
    let out = out_dir.join("synth-1081.clf");
    if out.exists() {
        return Ok(out);
    }
    let generator = shared().join("bench/gen_clf.py");
    if !generator.exists() {
        return Err(format!("{} not found", generator.display()));
    }
    std::fs::create_dir_all(&out_dir).map_err(|e| e.to_string())?;
    let partial = out_dir.join("synth-1081.clf.part");
    let status = std::process::Command::new("python3")
        .arg(&generator)
        .args(["--scans", "2000", "--beams", "1081", "--fov", "180"])
        .args(["--max-range", "30", "-o"])
        .arg(&partial)
        .status()
        .map_err(|e| format!("python3: {e}"))?;
    if !status.success() {
        return Err(format!("{} failed: {status}", generator.display()));
    }
    std::fs::rename(&partial, &out).map_err(|e| e.to_string())?;
    Ok(out)
}

fn load(path: &Path) -> Result<Vec<LaserScan>, String> {
    let log = read_log(path, LogOptions::default()).map_err(|e| e.to_string())?;
    Ok(log.scans().cloned().collect())
}

fn whole_log(c: &mut Criterion, name: &str, scans: &[LaserScan], config: MapperConfig) {
    // Count the cells once (a run of the mapper), then measure cold runs.
    let mut m = Mapper::new(config).unwrap();
    for s in scans {
        m.insert_scan(s);
    }
    let cells = m.stats().cells_updated;
    eprintln!(
        "{name}: {} scans, {cells} cell updates, {} tiles, grid {:.1} MB",
        scans.len(),
        m.grid().tile_count(),
        m.grid().memory_bytes() as f64 / 1e6
    );
    let mut group = c.benchmark_group("mapper");
    group.sample_size(10);
    group.throughput(Throughput::Elements(cells));
    group.bench_function(name, |b| {
        b.iter(|| {
            let mut m = Mapper::new(config).unwrap();
            for s in scans {
                m.insert_scan(s);
            }
            m.into_grid()
        })
    });
    group.bench_function(format!("{name}_reference"), |b| {
        b.iter(|| {
            let mut g = BeliefGrid::new(config.resolution).unwrap();
            for s in scans {
                reference_insert_scan(&mut g, &config, &s.sensor_pose_in_map, s);
            }
            g
        })
    });
    group.finish();
}

fn bench_synthetic(c: &mut Criterion) {
    let scans = match synthetic_log().and_then(|p| load(&p)) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("SKIPPED synthetic log: {e}");
            return;
        }
    };
    let config = MapperConfig {
        resolution: 0.05,
        reliable_distance: 30.0,
        ..MapperConfig::default()
    };
    whole_log(c, "synthetic_2000x1081_30m", &scans, config);
}

fn bench_csail(c: &mut Criterion) {
    let path = shared().join("data/mit-csail/mit-csail.clf");
    let scans = match load(&path) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("SKIPPED csail log: {e}");
            return;
        }
    };
    for reliable in [3.0, 30.0] {
        let config = MapperConfig {
            resolution: 0.05,
            reliable_distance: reliable,
            ..MapperConfig::default()
        };
        whole_log(
            c,
            &format!("csail_0.05m_reliable{reliable}m"),
            &scans,
            config,
        );
    }
}

criterion_group!(benches, bench_synthetic, bench_csail);
criterion_main!(benches);
