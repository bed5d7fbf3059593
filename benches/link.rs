//! Link figures over loopback Zenoh (real sessions, real simulated robot, real station):
//!
//! - latency scan-published → grid-updated, p50 / p99 / max: for the onboard map (robot inserts
//!   the scan, publishes the delta, the station applies it) and for the fallback mapper (a
//!   scans-only robot; the station inserts the scan);
//! - map delta bytes per second of robot time against the snapshot size, at 0.25 m and 0.05 m.
//!
//! `cargo bench --bench link` (env `LINK_BENCH_SECONDS`, default 30 wall seconds per run). The sim
//! runs at 4× real time so that a run yields enough samples; rates are per robot (simulated) second.

use std::collections::HashMap;
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use rescue_station::link::protocol::{self, MapUpdate};
use rescue_station::link::{
    Endpoints, EventKind, LayerKind, LinkConfig, StationEvent, StationLink,
};
use rescue_station::mapping::mapper::MapperConfig;
use rescue_station::sim::{self, PublishRecord, SimConfig};

const TIME_SCALE: f64 = 4.0;

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let k = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[k.min(sorted.len() - 1)]
}

fn summary(name: &str, mut ms: Vec<f64>) {
    ms.sort_by(f64::total_cmp);
    println!(
        "{name:<44} n={:<5} p50={:>7.2} ms  p99={:>7.2} ms  max={:>7.2} ms",
        ms.len(),
        percentile(&ms, 0.5),
        percentile(&ms, 0.99),
        ms.last().copied().unwrap_or(f64::NAN)
    );
}

fn collect(events: &Receiver<StationEvent>, until: Instant) -> Vec<StationEvent> {
    let mut out = Vec::new();
    while Instant::now() < until {
        if let Ok(e) = events.recv_timeout(Duration::from_millis(50)) {
            out.push(e);
        }
    }
    out.extend(events.try_iter());
    out
}

fn run(seconds: f64, resolution: f64, scans_only: bool) {
    let sim = sim::spawn(SimConfig {
        robot_id: "bench".into(),
        endpoints: Endpoints::listen("tcp/127.0.0.1:0"),
        time_scale: TIME_SCALE,
        scans_only,
        mapper: MapperConfig {
            resolution,
            ..MapperConfig::default()
        },
        wait_for_station: Some(Duration::from_secs(10)),
        ..SimConfig::default()
    })
    .expect("start the sim");
    let st = StationLink::start(LinkConfig {
        endpoints: Endpoints::connect(sim.locators()[0].clone()),
        ..LinkConfig::default()
    })
    .expect("start the station");
    let events = st.subscribe();
    let started = Instant::now();
    let mut evs = collect(&events, started + Duration::from_secs_f64(seconds));
    sim.pause();
    evs.extend(collect(
        &events,
        Instant::now() + Duration::from_millis(500),
    ));
    let status = sim.status();
    let records: Vec<PublishRecord> = status.published.iter().copied().collect();

    let label = format!(
        "{} @ {resolution} m",
        if scans_only {
            "fallback (scans only)"
        } else {
            "onboard"
        }
    );
    if scans_only {
        let applied: HashMap<u64, Instant> = evs
            .iter()
            .filter_map(|e| match e.kind {
                EventKind::LayerUpdated {
                    kind: LayerKind::Fallback,
                    scan_seq: Some(seq),
                    ..
                } => Some((seq, e.at)),
                _ => None,
            })
            .collect();
        let lat: Vec<f64> = records
            .iter()
            .filter_map(|r| {
                applied
                    .get(&r.seq)
                    .map(|t| t.duration_since(r.scan_published).as_secs_f64() * 1e3)
            })
            .collect();
        summary(&format!("scan published → {label} grid updated"), lat);
        return;
    }
    // First time the station's mirror reached each version.
    let mut applied: HashMap<u64, Instant> = HashMap::new();
    for e in &evs {
        if let EventKind::LayerUpdated {
            kind: LayerKind::Onboard,
            version,
            ..
        } = e.kind
        {
            applied.entry(version).or_insert(e.at);
        }
    }
    let mut scan_to_grid = Vec::new();
    let mut delta_to_grid = Vec::new();
    for r in &records {
        if let (Some(t), Some(d)) = (applied.get(&r.map_version), r.delta_published) {
            scan_to_grid.push(t.duration_since(r.scan_published).as_secs_f64() * 1e3);
            delta_to_grid.push(t.duration_since(d).as_secs_f64() * 1e3);
        }
    }
    summary(
        &format!("scan published → {label} mirror updated"),
        scan_to_grid,
    );
    summary("  of which delta published → applied", delta_to_grid);
    let snapshot = sim
        .with_world(|w| {
            let g = w.mapper().map(|m| m.grid().snapshot());
            g.map(|g| protocol::encode(&MapUpdate::from_delta(1, 250, &g)).map_or(0, |b| b.len()))
        })
        .flatten()
        .unwrap_or(0);
    let robot_s = status.sim_time;
    let l = &status.link;
    println!(
        "{label:<44} {:.0} robot s: {} deltas, {:.0} delta B/s (mean {:.0} B/delta), scans {:.0} B/s; snapshot now {} B ({:.1} s of deltas)",
        robot_s,
        l.deltas,
        l.delta_bytes as f64 / robot_s,
        l.delta_bytes as f64 / l.deltas.max(1) as f64,
        l.scan_bytes as f64 / robot_s,
        snapshot,
        snapshot as f64 / (l.delta_bytes as f64 / robot_s).max(1e-9),
    );
}

fn main() {
    // `cargo bench` passes `--bench`; `cargo test --benches` does not, and gets no 90-second run.
    if !std::env::args().any(|a| a == "--bench") {
        println!("link bench: run it with `cargo bench --bench link`");
        return;
    }
    let seconds: f64 = std::env::var("LINK_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(30.0);
    println!(
        "loopback Zenoh, sim at {TIME_SCALE}× real time (12 scans/s), {seconds} wall s per run"
    );
    run(seconds, 0.25, false);
    run(seconds, 0.05, false);
    run(seconds, 0.25, true);
}
