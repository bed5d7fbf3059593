//! The camera path: the simulated robot's frame (ray-cast render, JPEG encode) and the station's
//! side (JPEG decode, a marker's picture from a frame), at the default 320×240.
//!
//! Target: the sim renders and encodes 5 frames per second of simulated time on its own thread,
//! so one frame must take well under 200 ms even at `--time-scale 10`; the station decodes at most
//! ~11 frames per second per robot on its link worker.

use std::sync::Arc;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use rescue_station::mapping::camera::CameraFrame;
use rescue_station::sim::Arena;
use rescue_station::sim::camera::{CameraModel, encode_jpeg, render};

fn bench_camera(c: &mut Criterion) {
    let model = CameraModel::default();
    let arena = Arena::yellow();
    // Looking down the corridor from the start, a busy view.
    let pose = arena.start.compose(&model.robot_from_camera);
    let (img, _) = render(&model, &arena, &pose, 0.0);
    let jpeg = encode_jpeg(&img, model.jpeg_quality).unwrap();
    eprintln!(
        "one 320×240 frame at quality {}: {} bytes",
        model.jpeg_quality,
        jpeg.len()
    );
    c.bench_function("sim_camera_render_320x240", |b| {
        b.iter(|| render(&model, &arena, &pose, 0.0))
    });
    c.bench_function("sim_camera_jpeg_encode_320x240", |b| {
        b.iter(|| encode_jpeg(&img, model.jpeg_quality).unwrap())
    });
    c.bench_function("station_camera_jpeg_decode_320x240", |b| {
        b.iter(|| rescue_station::mapping::camera::decode("jpeg", &jpeg).unwrap())
    });
    let frame = CameraFrame::decode_from(
        "rescue/sim/camera",
        1,
        0.0,
        Instant::now(),
        "jpeg",
        Arc::from(jpeg.clone()),
    )
    .unwrap();
    c.bench_function("marker_picture_from_frame", |b| {
        b.iter(|| rescue_station::station::evidence::picture_from_frame(&frame).unwrap())
    });
}

criterion_group!(benches, bench_camera);
criterion_main!(benches);
