//! Replay controls (`replay_ui`): play/pause, speed, seek and progress.

use egui::{ProgressBar, RichText, Slider, Ui};

use crate::mapping::scanmatch::PoseCorrection;
use crate::station::replay::{Replay, SPEEDS};

/// Label of the pose-correction choice.
pub const POSE_CORRECTION_LABEL: &str = "Pose correction";
/// Label of the play/pause button while paused.
pub const PLAY_LABEL: &str = "Play";
/// Label of the play/pause button while playing.
pub const PAUSE_LABEL: &str = "Pause";

fn speed_label(s: f64) -> String {
    if s.is_infinite() {
        "max".into()
    } else {
        format!("{s}×")
    }
}

/// The controls of a replay in progress.
pub fn replay_ui(ui: &mut Ui, replay: &mut Replay) {
    ui.heading("Replay");
    ui.label(RichText::new(&replay.log().name).strong());
    ui.horizontal(|ui| {
        let label = if replay.is_playing() {
            PAUSE_LABEL
        } else {
            PLAY_LABEL
        };
        if ui.button(label).clicked() {
            replay.toggle();
        }
        let mut speed = replay.speed();
        egui::ComboBox::from_label("Speed")
            .selected_text(speed_label(speed))
            .show_ui(ui, |ui| {
                for s in SPEEDS {
                    ui.selectable_value(&mut speed, s, speed_label(s));
                }
            });
        replay.set_speed(speed);
    });
    ui.horizontal(|ui| {
        let mut mode = replay.pose_correction();
        egui::ComboBox::from_label(POSE_CORRECTION_LABEL)
            .selected_text(mode.label())
            .show_ui(ui, |ui| {
                for m in PoseCorrection::ALL {
                    ui.selectable_value(&mut mode, m, m.label());
                }
            });
        // Rebuilds the map from the first scan, under the frame budget.
        replay.set_pose_correction(mode);
    })
    .response
    .on_hover_text(
        "Odometry only: the seed's mapper, exactly. Scan matching: each scan is aligned to the \
         map so far before it is inserted. Scan matching + loop closing: a pose graph closes \
         loops and the map is redrawn from its poses (every 2 s while playing, and at the end) \
         (docs/scan-matching.md). Switching re-maps the log.",
    );
    if replay.pose_correction() == PoseCorrection::Graph {
        let s = replay.correction_stats();
        ui.label(format!(
            "Loops closed: {} ({} candidates rejected), {} scans refused (odometry used)",
            s.closures_accepted,
            s.closures_rejected,
            s.refused()
        ));
    }
    if replay.pose_correction() == PoseCorrection::ScanMatch && replay.scans_fell_back() > 0 {
        ui.label(format!(
            "{} scans could not be matched (odometry used)",
            replay.scans_fell_back()
        ));
    }
    let duration = replay.duration_s().max(0.0);
    let mut position = replay.position_s();
    ui.spacing_mut().slider_width = (ui.available_width() - 90.0).max(80.0);
    let r = ui.add(
        Slider::new(&mut position, 0.0..=duration.max(f64::EPSILON))
            .show_value(false)
            .text("Position"),
    );
    if r.changed() {
        replay.seek(position);
    }
    let n = replay.log().scans.len();
    ui.add(ProgressBar::new(replay.progress() as f32).text(format!(
        "{} / {}   scan {}/{}",
        super::format_clock(replay.position_s()),
        super::format_clock(duration),
        replay.scans_inserted(),
        n
    )));
    if replay.scans_inserted() < replay.log().scans_until(replay.position_s()) {
        ui.label(RichText::new("mapping…").italics());
    }
}

/// Progress of a log being read.
pub fn loading_ui(ui: &mut Ui, name: &str, progress: Option<f64>) {
    ui.heading("Replay");
    ui.label(format!("Reading {name}…"));
    match progress {
        Some(p) => ui.add(ProgressBar::new(p as f32).show_percentage()),
        None => ui.spinner(),
    };
}
