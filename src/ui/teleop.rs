//! The teleoperation panel (pad, set-point, limits, the gamepad, why driving is off) and the
//! toolbar's STOP.
//!
//! Pad buttons are momentary: a direction is held while the pointer is down on its button
//! (AccessKit labels "Forward", "Back", "Turn left", "Turn right"). The logic is in
//! [`crate::station::teleop::Teleop`]; this only draws and reports what is held.

use egui::{Color32, RichText, Ui};

use crate::sim::PilotMode;
use crate::station::gamepad::{GamepadStatus, PadState};
use crate::station::teleop::{DriveInput, TeleopConfig, TeleopStatus};

const STOP_RED: Color32 = Color32::from_rgb(200, 30, 30);

/// What the STOP area of the toolbar asked for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StopActions {
    /// STOP pressed.
    pub stop: bool,
    /// "Release STOP" pressed.
    pub release: bool,
}

/// The always-visible STOP button (red, "STOP", Space) and, while latched, "Release STOP" (its
/// presence is the latch indicator; the Drive panel says "STOP latched" too).
pub fn stop_ui(ui: &mut Ui, latched: bool) -> StopActions {
    let mut a = StopActions::default();
    let stop = egui::Button::new(RichText::new("STOP").strong().color(Color32::WHITE))
        .fill(STOP_RED)
        .min_size(egui::vec2(84.0, 0.0));
    a.stop = ui
        .add(stop)
        .on_hover_text("Stop the robot now and latch (Space)")
        .clicked();
    if latched {
        a.release = ui
            .button("Release STOP")
            .on_hover_text("Allow driving again")
            .clicked();
    }
    a
}

/// What the teleop panel reports.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TeleopUiOutput {
    /// Directions held on the pad this frame (and the slow toggle).
    pub pad: DriveInput,
}

/// A momentary pad button; drawn selected while its direction is being driven (by it or a key).
fn pad_button(ui: &mut Ui, label: &str, enabled: bool, active: bool) -> bool {
    let r = ui.add_enabled(
        enabled,
        // Drag sense too: a click-only widget stops counting as pressed once the press outlasts
        // the click duration (0.8 s), and a held button must keep driving.
        egui::Button::new(label)
            .sense(egui::Sense::click_and_drag())
            .selected(active)
            .min_size(egui::vec2(96.0, 32.0)),
    );
    enabled && r.is_pointer_button_down_on()
}

/// The gamepad's line: its name and state, green while its dead-man is held.
fn gamepad_ui(ui: &mut Ui, pad: &GamepadStatus) {
    let colour = match pad.state {
        PadState::Armed => Color32::from_rgb(90, 210, 120),
        PadState::Idle => Color32::from_gray(210),
        _ => Color32::from_gray(150),
    };
    ui.label(RichText::new(format!("Gamepad: {}", pad.text())).color(colour));
}

/// The teleop panel: robot and who drives it, the pad, set-point and limits, the gamepad, the
/// reason when driving is off. `slow` is the panel's slow-mode toggle (Shift works too).
pub fn teleop_ui(
    ui: &mut Ui,
    status: &TeleopStatus,
    config: &TeleopConfig,
    mode: Option<PilotMode>,
    gamepad: &GamepadStatus,
    slow: &mut bool,
) -> TeleopUiOutput {
    ui.heading("Drive");
    ui.horizontal(|ui| {
        match &status.robot {
            Some(r) => ui.label(format!("robot {r}")),
            None => ui.label("no robot"),
        };
        if let Some(m) = mode {
            let fill = match m {
                PilotMode::Manual => Color32::from_rgb(40, 90, 170),
                PilotMode::Auto => Color32::from_rgb(70, 70, 90),
            };
            super::tag(ui, m.label(), fill);
        }
    });
    if let Some(b) = status.blocked {
        ui.label(
            RichText::new(format!("driving off: {}", b.text()))
                .color(Color32::from_rgb(255, 170, 60)),
        );
    }
    let on = status.enabled;
    let sp = status.setpoint;
    let mut pad = DriveInput::default();
    egui::Grid::new("teleop-pad")
        .spacing(egui::vec2(4.0, 4.0))
        .show(ui, |ui| {
            ui.label("");
            pad.forward = pad_button(ui, "Forward", on, sp.linear > 0.0);
            ui.label("");
            ui.end_row();
            pad.left = pad_button(ui, "Turn left", on, sp.angular > 0.0);
            ui.label("");
            pad.right = pad_button(ui, "Turn right", on, sp.angular < 0.0);
            ui.end_row();
            ui.label("");
            pad.back = pad_button(ui, "Back", on, sp.linear < 0.0);
            ui.label("");
            ui.end_row();
        });
    ui.checkbox(slow, "Slow mode (Shift)");
    pad.slow = *slow;
    ui.label(format!(
        "set-point {:+.2} m/s, {:+.2} rad/s",
        sp.linear, sp.angular
    ));
    let f = config.slow_factor;
    ui.label(
        RichText::new(format!(
            "limits {:.2} m/s, {:.2} rad/s{}; {:.0} Hz; robot stops {:.1} s after the last command",
            config.max_linear * if status.slow { f } else { 1.0 },
            config.max_angular * if status.slow { f } else { 1.0 },
            if status.slow {
                format!(" (slow, {:.0} %)", f * 100.0)
            } else {
                String::new()
            },
            config.rate_hz,
            config.deadman.as_secs_f64()
        ))
        .color(Color32::from_gray(170)),
    );
    ui.label(
        RichText::new("Arrows / WASD drive, Shift slow, Space STOP").color(Color32::from_gray(150)),
    );
    gamepad_ui(ui, gamepad);
    if let Some(e) = &status.last_error {
        ui.label(RichText::new(format!("not sent: {e}")).color(Color32::from_rgb(255, 100, 90)));
    }
    TeleopUiOutput { pad }
}
