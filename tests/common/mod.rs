//! Helpers shared by the integration tests (each test binary uses a part of them).
#![allow(dead_code)]

use std::time::{Duration, Instant};

use egui_kittest::Harness;
use rescue_station::ui::app::StationApp;

/// Polls `cond` every `step` until it holds or `timeout` passes; returns its last value.
pub fn wait_for_every(timeout: Duration, step: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let until = Instant::now() + timeout;
    while Instant::now() < until {
        if cond() {
            return true;
        }
        std::thread::sleep(step);
    }
    cond()
}

/// [`wait_for_every`] at 20 ms.
pub fn wait_for(timeout: Duration, cond: impl FnMut() -> bool) -> bool {
    wait_for_every(timeout, Duration::from_millis(20), cond)
}

/// The whole station window in a kittest harness, as a person sees it (1280×800, the theme).
pub fn station_harness(app: StationApp) -> Harness<'static, StationApp> {
    Harness::builder()
        .with_size([1280.0, 800.0])
        .with_max_steps(30)
        .with_context_setup(rescue_station::ui::apply_theme)
        .build_ui_state(|ui, app: &mut StationApp| app.show(ui), app)
}

/// [`station_harness`] that also renders (wgpu on the CPU with lavapipe), for pictures of the
/// whole window.
pub fn station_harness_rendering(app: StationApp) -> Harness<'static, StationApp> {
    Harness::builder()
        .with_size([1280.0, 800.0])
        .with_max_steps(30)
        .with_context_setup(rescue_station::ui::apply_theme)
        .wgpu()
        .build_ui_state(|ui, app: &mut StationApp| app.show(ui), app)
}

/// The text of a PDF, read back by `pdftotext` (poppler-utils, which `.ci/run` installs).
pub fn pdf_text(pdf: &std::path::Path) -> String {
    let out = std::process::Command::new("pdftotext")
        .arg(pdf)
        .arg("-")
        .output()
        .expect("pdftotext (poppler-utils) is needed");
    assert!(
        out.status.success(),
        "pdftotext {}: {}",
        pdf.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Frames for `d` of wall time, as a window repainting on request would run.
pub fn frames_for(h: &mut Harness<'_, StationApp>, d: Duration) {
    let until = Instant::now() + d;
    while Instant::now() < until {
        h.step();
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A simulated robot with its odometry drift turned up, round the yellow arena's loop.
pub fn drifting_loop() -> rescue_station::sim::robot::SimWorld {
    loop_with(rescue_station::sim::robot::OdometryModel {
        translation_noise: 0.1,
        rotation_noise: 0.1,
        turn_slip: 0.1,
        compass_noise_rad: 10f64.to_radians(),
        ..Default::default()
    })
}

/// The same loop with near-exact odometry (0.1 % noise, no slip, a 0.01° compass).
pub fn precise_loop() -> rescue_station::sim::robot::SimWorld {
    loop_with(rescue_station::sim::robot::OdometryModel {
        translation_noise: 0.001,
        rotation_noise: 0.001,
        turn_slip: 0.0,
        compass_noise_rad: 0.01f64.to_radians(),
        ..Default::default()
    })
}

fn loop_with(
    odometry: rescue_station::sim::robot::OdometryModel,
) -> rescue_station::sim::robot::SimWorld {
    use rescue_station::sim::Arena;
    use rescue_station::sim::robot::{ManualLimits, PilotKind, SensorModel, SimWorld, WorldParams};
    SimWorld::new(
        Arena::yellow(),
        WorldParams {
            speed: 0.3,
            seed: 7,
            pilot: PilotKind::Route,
            mapper: None,
            sensor: SensorModel::hokuyo_pb9_11(),
            odometry,
            clock_origin_unix: 0.0,
            manual: ManualLimits::default(),
        },
    )
    .unwrap()
}
