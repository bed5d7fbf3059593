//! CPU time of one frame of the map view (egui pass + tessellation; no GPU) with a 2000×2000-cell
//! map (100 m × 100 m at 5 cm, every tile allocated), a 10 000-pose path and 20 markers, fitted so
//! the whole map is on screen (1280×800 points).
//!
//! - `idle`: nothing changed since the last frame.
//! - `scan_3m`: a 361-beam scan (seed settings, 3 m reliable distance) was inserted before the
//!   frame, as the fallback mapper does for each scan; only the frame is timed.
//! - `scan_30m`: a 1081-beam, 30 m scan (hundreds of tiles touched): the worst case.
//! - `first_frame`: a fresh view uploading all 1024 tiles (opening a big session).
//!
//! Target: ≤ 4 ms per frame while scans arrive.

use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use rescue_station::mapping::geometry::Pose2;
use rescue_station::mapping::grid::{BeliefGrid, TILE_SIZE, TileIndex};
use rescue_station::mapping::mapper::{MapperConfig, insert_scan};
use rescue_station::mapping::scan::LaserScan;
use rescue_station::session::LayerSource;
use rescue_station::station::app_state::{AppState, LiveLayer};
use rescue_station::station::view::{ScreenRect, ViewTransform};
use rescue_station::ui::map_view::{MapViewUi, map_view_ui};

const CELLS: i32 = 2000;
const SCREEN: [f32; 2] = [1280.0, 800.0];

/// Rooms of 5 m with 1 m doorways; free space shaded by distance to the nearest wall.
fn big_grid() -> BeliefGrid {
    let mut g = BeliefGrid::new(0.05).unwrap();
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
                let door = (40..60).contains(&ri) || (40..60).contains(&rj);
                *c = if (ri < 2 || rj < 2) && !door {
                    250
                } else {
                    -((ri.min(100 - ri).min(rj).min(100 - rj) * 5).min(250) as i16)
                };
            }
        }
    }
    g
}

fn state() -> AppState {
    let mut s = AppState::new();
    let r = s.robot_entry("bench", "Bench robot");
    r.layers.push(LiveLayer::new(
        "fallback",
        LayerSource::Fallback,
        250,
        big_grid(),
    ));
    for k in 0..10_000 {
        let t = k as f64 * 0.01;
        r.path.push(
            t,
            Pose2::new(
                50.0 + 40.0 * (t * 0.7).cos(),
                50.0 + 40.0 * (t * 1.1).sin(),
                t,
            ),
        );
    }
    let now = chrono::DateTime::from_timestamp(1_760_000_000, 0).unwrap();
    for k in 0..20 {
        let p = [5.0 + 4.5 * k as f64, 10.0 + 3.0 * k as f64];
        if k % 2 == 0 {
            s.drop_victim_at(p, now).unwrap();
        } else {
            s.drop_feature_at(p, now).unwrap();
        }
    }
    s.select(None);
    s.show_rays = true;
    let viewport = ScreenRect::new([0.0, 0.0], [f64::from(SCREEN[0]), f64::from(SCREEN[1])]);
    s.view = ViewTransform::fit(&viewport, s.map_extent().unwrap(), 24.0);
    s
}

fn scan(beams: usize, max_range: f32, k: usize) -> LaserScan {
    let fov = 270f64.to_radians();
    let t = k as f64 * 0.05;
    LaserScan {
        timestamp: t,
        angle_min: -fov / 2.0,
        angle_increment: fov / (beams - 1) as f64,
        ranges: (0..beams)
            .map(|b| max_range * (0.3 + 0.6 * (((b * 7 + k * 13) % 97) as f32 / 97.0)))
            .collect(),
        sensor_pose_in_map: Pose2::new(
            50.0 + 30.0 * (t * 0.2).cos(),
            50.0 + 30.0 * (t * 0.2).sin(),
            t,
        ),
        odom_pose: None,
    }
}

struct Frame {
    ctx: egui::Context,
    frame: u64,
}

impl Frame {
    fn new() -> Self {
        Self {
            ctx: egui::Context::default(),
            frame: 0,
        }
    }

    /// One pass of the map view plus tessellation; texture deltas are dropped (no GPU here).
    fn run(&mut self, state: &mut AppState, mv: &mut MapViewUi) -> Duration {
        self.frame += 1;
        let input = egui::RawInput {
            screen_rect: Some(egui::Rect::from_min_size(egui::Pos2::ZERO, SCREEN.into())),
            time: Some(self.frame as f64 / 60.0),
            ..Default::default()
        };
        let now = chrono::DateTime::from_timestamp(1_760_000_000, 0).unwrap();
        let started = Instant::now();
        let out = self.ctx.run_ui(input, |ui| {
            egui::CentralPanel::no_frame().show(ui, |ui| {
                map_view_ui(ui, state, mv, now);
            });
        });
        let prims = self.ctx.tessellate(out.shapes, out.pixels_per_point);
        let took = started.elapsed();
        std::hint::black_box(prims);
        took
    }
}

fn bench_map_view(c: &mut Criterion) {
    let mut group = c.benchmark_group("map_view_2000x2000");
    group.sample_size(30);
    group.measurement_time(Duration::from_secs(6));

    let mut st = state();
    let mut mv = MapViewUi::default();
    let mut f = Frame::new();
    f.run(&mut st, &mut mv);
    group.bench_function("idle", |b| b.iter(|| f.run(&mut st, &mut mv)));

    for (name, beams, range, reliable) in [
        ("scan_3m", 361, 3.5f32, 3.0),
        ("scan_30m", 1081, 32.0, 30.0),
    ] {
        let config = MapperConfig {
            resolution: 0.05,
            reliable_distance: reliable,
            ..MapperConfig::default()
        };
        let mut k = 0;
        let mut uploaded = 0usize;
        let mut frames = 0usize;
        group.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    k += 1;
                    let s = scan(beams, range, k);
                    if let Some(layer) = st.robots.first_mut().and_then(|r| r.layers.first_mut()) {
                        insert_scan(&mut layer.grid, &config, &s.sensor_pose_in_map, &s);
                    }
                    if let Some(r) = st.robots.first_mut() {
                        r.latest_scan = Some(s);
                    }
                    total += f.run(&mut st, &mut mv);
                    uploaded += mv.last_frame.tiles_uploaded;
                    frames += 1;
                }
                total
            })
        });
        eprintln!(
            "{name}: {:.1} tiles uploaded per frame on average, {} chunks drawn",
            uploaded as f64 / frames.max(1) as f64,
            mv.last_frame.chunks_drawn
        );
    }

    group.bench_function("first_frame", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                let mut fresh = MapViewUi::default();
                let mut f = Frame::new();
                total += f.run(&mut st, &mut fresh);
            }
            total
        })
    });
    group.finish();
}

criterion_group!(benches, bench_map_view);
criterion_main!(benches);
