//! Route planning time on a 2000×2000-cell map (100 m × 100 m at 5 cm, every tile allocated):
//! rooms of 5 m with 10 cm walls and 1 m doorways, the seed clearance rule at 0.3 m, the entry in
//! one corner room.
//!
//! - `ten_victims`: ten victims spread over the building, the farthest in the opposite corner (the
//!   search settles nearly the whole building).
//! - `with_unreachable`: the same plus a victim sealed in a room without a doorway, so the search
//!   has to exhaust every cell reachable from the entry before it can say "no route".
//!
//! Target (issue 15): ≤ 100 ms for a 2000×2000-cell map.

use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use rescue_station::mapping::grid::{BeliefGrid, TILE_SIZE, TileIndex};
use rescue_station::mapping::routes::{RouteConfig, plan_routes};

const CELLS: i32 = 2000;
const RESOLUTION: f64 = 0.05;

/// Rooms of 5 m (100 cells) with 2-cell walls and 20-cell (1 m) doorways in the middle of each
/// wall, except room (7, 7), which is sealed.
fn building() -> BeliefGrid {
    let mut g = BeliefGrid::new(RESOLUTION).unwrap();
    let v = g.begin_change();
    let tiles = CELLS / TILE_SIZE + 1;
    for ty in 0..tiles {
        for tx in 0..tiles {
            let cells = g.tile_cells_mut(TileIndex { tx, ty }, v).unwrap();
            for (off, c) in cells.iter_mut().enumerate() {
                let i = tx * TILE_SIZE + (off as i32 % TILE_SIZE);
                let j = ty * TILE_SIZE + (off as i32 / TILE_SIZE);
                if i >= CELLS || j >= CELLS {
                    continue;
                }
                let (ri, rj) = (i % 100, j % 100);
                let sealed = (i / 100 == 7 && j / 100 == 7)
                    || (i / 100 == 8 && ri < 2 && j / 100 == 7)
                    || (j / 100 == 8 && rj < 2 && i / 100 == 7);
                let door = ((40..60).contains(&ri) || (40..60).contains(&rj)) && !sealed;
                let wall = (ri < 2 || rj < 2 || i >= CELLS - 2 || j >= CELLS - 2) && !door;
                *c = if wall { 250 } else { -200 };
            }
        }
    }
    g
}

/// CPU time of the calling thread: on a shared machine wall time also counts other people's work.
fn thread_cpu_time() -> Duration {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

/// Median and minimum CPU time of `runs` calls.
fn cpu_time(runs: usize, mut f: impl FnMut()) -> (Duration, Duration) {
    let mut times: Vec<Duration> = (0..runs)
        .map(|_| {
            let t = thread_cpu_time();
            f();
            thread_cpu_time() - t
        })
        .collect();
    times.sort();
    (times[times.len() / 2], times[0])
}

fn bench(c: &mut Criterion) {
    let grid = building();
    let config = RouteConfig::default();
    let entry = [[2.5, 2.5]];
    let mut victims: Vec<[f64; 2]> = (0..10)
        .map(|k| {
            let f = f64::from(k) / 9.0;
            [
                2.5 + f * 94.0,
                2.5 + (1.0 - (2.0 * f - 1.0).abs()) * 60.0 + f * 30.0,
            ]
        })
        .collect();
    victims[9] = [97.5, 97.5];
    let plan = plan_routes(&grid, &entry, &victims, &config).unwrap();
    let reached = plan.routes.iter().filter(|r| r.is_ok()).count();
    let longest = plan
        .routes
        .iter()
        .filter_map(|r| r.as_ref().ok())
        .map(|r| r.length_m)
        .fold(0.0, f64::max);
    eprintln!(
        "ten_victims: {reached}/10 reached, longest {longest:.1} m, {} window cells, {} passable, {} settled",
        plan.stats.window_cells, plan.stats.passable_cells, plan.stats.settled_cells
    );
    let (median, min) = cpu_time(15, || {
        plan_routes(&grid, &entry, &victims, &config).unwrap();
    });
    eprintln!("ten_victims: CPU time per plan: median {median:.1?}, min {min:.1?}");
    // The part of a plan that does not depend on where the victims are: the dense window, its
    // clearance and its steps (one victim at the entry settles a handful of cells).
    let (median, min) = cpu_time(15, || {
        plan_routes(&grid, &entry, &entry, &config).unwrap();
    });
    eprintln!(
        "window only (victim at the entry): CPU time per plan: median {median:.1?}, min {min:.1?}"
    );
    let mut group = c.benchmark_group("routes_2000x2000");
    group.sample_size(20);
    group.bench_function("ten_victims", |b| {
        b.iter(|| plan_routes(&grid, &entry, &victims, &config).unwrap())
    });
    let mut with_sealed = victims.clone();
    with_sealed.push([37.5, 37.5]);
    let plan = plan_routes(&grid, &entry, &with_sealed, &config).unwrap();
    eprintln!(
        "with_unreachable: sealed victim {:?}, {} settled",
        plan.routes.last().map(|r| r.as_ref().err()),
        plan.stats.settled_cells
    );
    let (median, min) = cpu_time(15, || {
        plan_routes(&grid, &entry, &with_sealed, &config).unwrap();
    });
    eprintln!("with_unreachable: CPU time per plan: median {median:.1?}, min {min:.1?}");
    group.bench_function("with_unreachable", |b| {
        b.iter(|| plan_routes(&grid, &entry, &with_sealed, &config).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
