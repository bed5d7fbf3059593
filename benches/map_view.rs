//! CPU time of one frame of the map view (egui pass + tessellation + tile sync; no GPU) at
//! building scale, with a 10 000-pose path and 20 markers on a 1280 × 800-point window:
//!
//! - `map_view_4000x4000` (16 M cells, 200 m at 5 cm) and `map_view_10000x10000` (100 M cells,
//!   500 m), every tile allocated: rooms of 5 m with doorways.
//! - `zoomed_out_*`: fitted so the whole map is on screen; `zoomed_in_*`: 2 pixels per cell around
//!   the robot.
//! - `*_scan_30m`: a 1081-beam, 30 m scan (hundreds of tiles) is inserted before every frame, as
//!   the fallback mapper does when 40 Hz scans arrive at a 60 Hz frame rate (at most one per
//!   frame: a worst case); only the frame is timed. `*_idle`: nothing changed.
//! - `zoomed_in_pan`: the view moves 40 points a frame, so chunks keep coming into view.
//! - `open`: a fresh view of the whole map, from the first frame until everything it shows is
//!   built (time summed over those frames; the frame count and the longest frame are printed).
//!
//! After each case the texture memory, the pyramid level drawn and the chunk counts are printed.
//! Targets (issue 16): ≤ 4 ms per frame at 16 M cells and ≤ 8 ms at 100 M while scans arrive.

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

const SCREEN: [f32; 2] = [1280.0, 800.0];
const RES: f64 = 0.05;

/// Rooms of 5 m with 1 m doorways; free space shaded by distance to the nearest wall.
fn big_grid(cells: i32) -> BeliefGrid {
    let mut g = BeliefGrid::new(RES).unwrap();
    let v = g.begin_change();
    let tiles = (cells + TILE_SIZE - 1) / TILE_SIZE;
    for ty in 0..tiles {
        for tx in 0..tiles {
            let c = g.tile_cells_mut(TileIndex { tx, ty }, v).unwrap();
            for (off, c) in c.iter_mut().enumerate() {
                let i = tx * TILE_SIZE + (off as i32 % TILE_SIZE);
                let j = ty * TILE_SIZE + (off as i32 / TILE_SIZE);
                if i >= cells || j >= cells {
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

fn centre_m(cells: i32) -> f64 {
    f64::from(cells) * RES / 2.0
}

fn state(cells: i32) -> AppState {
    let c = centre_m(cells);
    let mut s = AppState::new();
    let r = s.robot_entry("bench", "Bench robot");
    r.layers.push(LiveLayer::new(
        "fallback",
        LayerSource::Fallback,
        250,
        big_grid(cells),
    ));
    for k in 0..10_000 {
        let t = k as f64 * 0.01;
        r.path.push(
            t,
            Pose2::new(
                c + 0.8 * c * (t * 0.7).cos(),
                c + 0.8 * c * (t * 1.1).sin(),
                t,
            ),
        );
    }
    let now = chrono::DateTime::from_timestamp(1_760_000_000, 0).unwrap();
    for k in 0..20 {
        let p = [c + 4.5 * k as f64, c + 3.0 * k as f64];
        if k % 2 == 0 {
            s.drop_victim_at(p, now).unwrap();
        } else {
            s.drop_feature_at(p, now).unwrap();
        }
    }
    s.select(None);
    s.show_rays = true;
    s
}

fn viewport() -> ScreenRect {
    ScreenRect::new([0.0, 0.0], [f64::from(SCREEN[0]), f64::from(SCREEN[1])])
}

fn zoom_out(s: &mut AppState) {
    s.view = ViewTransform::fit(&viewport(), s.map_extent().unwrap(), 24.0);
}

fn zoom_in(s: &mut AppState, cells: i32) {
    // 2 pixels per 5 cm cell, around where the scans are taken.
    s.view.points_per_metre = 40.0;
    let c = centre_m(cells);
    s.view.center_on([c + 0.3 * c, c]);
}

fn scan(beams: usize, max_range: f32, k: usize, cells: i32) -> LaserScan {
    let fov = 270f64.to_radians();
    let t = k as f64 * 0.05;
    let c = centre_m(cells);
    LaserScan {
        timestamp: t,
        angle_min: -fov / 2.0,
        angle_increment: fov / (beams - 1) as f64,
        ranges: (0..beams)
            .map(|b| max_range * (0.3 + 0.6 * (((b * 7 + k * 13) % 97) as f32 / 97.0)))
            .collect(),
        sensor_pose_in_map: Pose2::new(
            c + 0.3 * c * (t * 0.2).cos(),
            c + 0.3 * c * (t * 0.2).sin(),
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
        // No GPU: the texture changes are built (and timed), then dropped.
        let mut delta = out.textures_delta;
        std::hint::black_box(&delta);
        delta.clear();
        took
    }

    /// Frames until nothing is queued or waiting; returns (frames, total, longest).
    fn settle(&mut self, state: &mut AppState, mv: &mut MapViewUi) -> (usize, Duration, Duration) {
        let (mut n, mut total, mut longest) = (0, Duration::ZERO, Duration::ZERO);
        loop {
            let t = self.run(state, mv);
            n += 1;
            total += t;
            longest = longest.max(t);
            let f = mv.last_frame;
            if (f.tiles_pending == 0 && f.chunks_waiting == 0) || n > 10_000 {
                return (n, total, longest);
            }
        }
    }
}

fn report(case: &str, mv: &MapViewUi, extra: &str) {
    let f = mv.last_frame;
    eprintln!(
        "{case}: level {}, {} chunks drawn, textures {:.1} MiB, {} tiles synced / {} texels uploaded last frame{extra}",
        f.level,
        f.chunks_drawn,
        f.texture_bytes as f64 / f64::from(1 << 20),
        f.tiles_uploaded,
        f.texels_uploaded,
    );
}

fn bench_size(c: &mut Criterion, cells: i32) {
    let name = format!("map_view_{cells}x{cells}");
    let mut group = c.benchmark_group(&name);
    group.sample_size(30);
    group.measurement_time(Duration::from_secs(5));
    let mut st = state(cells);
    zoom_out(&mut st);
    let config = MapperConfig {
        resolution: RES,
        reliable_distance: 30.0,
        ..MapperConfig::default()
    };

    // Opening the map: a fresh view until it has built what it shows.
    let mut open_frames = (0, Duration::ZERO, Duration::ZERO);
    group.bench_function("open", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                let mut mv = MapViewUi::default();
                let mut f = Frame::new();
                open_frames = f.settle(&mut st, &mut mv);
                total += open_frames.1;
            }
            total
        })
    });
    eprintln!(
        "{name}/open: {} frames, {:.1} ms in all, longest frame {:.2} ms",
        open_frames.0,
        open_frames.1.as_secs_f64() * 1e3,
        open_frames.2.as_secs_f64() * 1e3
    );

    let mut mv = MapViewUi::default();
    let mut f = Frame::new();
    f.settle(&mut st, &mut mv);
    group.bench_function("zoomed_out_idle", |b| b.iter(|| f.run(&mut st, &mut mv)));
    report(&format!("{name}/zoomed_out_idle"), &mv, "");

    let mut k = 0;
    for (case, zoomed_in) in [("zoomed_out_scan_30m", false), ("zoomed_in_scan_30m", true)] {
        if zoomed_in {
            zoom_in(&mut st, cells);
        } else {
            zoom_out(&mut st);
        }
        f.settle(&mut st, &mut mv);
        let (mut synced, mut frames) = (0usize, 0usize);
        group.bench_function(case, |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    k += 1;
                    let s = scan(1081, 32.0, k, cells);
                    if let Some(layer) = st.robots.first_mut().and_then(|r| r.layers.first_mut()) {
                        insert_scan(&mut layer.grid, &config, &s.sensor_pose_in_map, &s);
                    }
                    if let Some(r) = st.robots.first_mut() {
                        r.latest_scan = Some(s);
                    }
                    total += f.run(&mut st, &mut mv);
                    synced += mv.last_frame.tiles_uploaded;
                    frames += 1;
                }
                total
            })
        });
        report(
            &format!("{name}/{case}"),
            &mv,
            &format!(
                "; {:.0} tiles synced per frame on average, {} still queued",
                synced as f64 / frames.max(1) as f64,
                mv.last_frame.tiles_pending
            ),
        );
    }

    // Panning while zoomed in: chunks keep coming into view.
    zoom_in(&mut st, cells);
    f.settle(&mut st, &mut mv);
    let mut peak = 0usize;
    group.bench_function("zoomed_in_pan", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                st.view.pan_by_screen([40.0, 7.0]);
                let t = f.run(&mut st, &mut mv);
                total += t;
                peak = peak.max(mv.last_frame.texture_bytes);
                // Stay over the map: back to the start once the view reaches its edge.
                let v = st.view.visible_map_box(&viewport());
                let side = 2.0 * centre_m(cells);
                if v.min[0] < 0.0 || v.min[1] < 0.0 || v.max[0] > side || v.max[1] > side {
                    zoom_in(&mut st, cells);
                }
            }
            total
        })
    });
    report(
        &format!("{name}/zoomed_in_pan"),
        &mv,
        &format!(
            "; peak textures while panning {:.1} MiB",
            peak as f64 / f64::from(1 << 20)
        ),
    );
    group.finish();
}

fn bench_map_view(c: &mut Criterion) {
    // As the window does before its first frame.
    rescue_station::ui::keep_freed_memory_between_frames();
    bench_size(c, 4000);
    bench_size(c, 10_000);
}

criterion_group!(benches, bench_map_view);
criterion_main!(benches);
