//! The egui layer: the eframe app ([`app::StationApp`]) and thin functions that draw
//! [`crate::station::app_state::AppState`] and turn the operator's input into calls on it. Nothing
//! outside this module knows about egui.
//! May use: every layer but `cli`.

pub mod app;
pub mod camera;
pub mod connect_ui;
pub mod map_view;
pub mod markers;
pub mod overlays;
pub mod replay;
pub mod robots;
pub mod session_ui;
pub mod status;
pub mod teleop;
pub mod tile_cache;

use egui::{Color32, FontFamily, FontId, RichText, TextStyle, Ui};

/// Keeps freed heap memory in the process between frames instead of handing it back to the
/// kernel at every free.
///
/// Every frame allocates its meshes, texture updates and chunk images anew (megabytes at building
/// scale). glibc's defaults return the heap's top and every large block to the kernel when they
/// are freed, so the next frame faults the same pages in again, zeroed: a quarter of a zoomed-out
/// frame's CPU on a 16 M-cell map (`benches/map_view.rs`). With these limits the memory is
/// reused; what the process keeps is bounded by its own peak.
pub fn keep_freed_memory_between_frames() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets two malloc tuning parameters (glibc serialises it internally);
    // blocks already allocated are unaffected.
    unsafe {
        // 32 MiB is glibc's largest mmap threshold on 64-bit systems.
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
    }
}

/// Dark theme with large text: the station is read at arm's length, under stress.
pub fn apply_theme(ctx: &egui::Context) {
    ctx.set_theme(egui::Theme::Dark);
    ctx.style_mut_of(egui::Theme::Dark, |style| {
        use FontFamily::{Monospace, Proportional};
        style.text_styles = [
            (TextStyle::Small, FontId::new(14.0, Proportional)),
            (TextStyle::Body, FontId::new(17.0, Proportional)),
            (TextStyle::Button, FontId::new(17.0, Proportional)),
            (TextStyle::Heading, FontId::new(23.0, Proportional)),
            (TextStyle::Monospace, FontId::new(16.0, Monospace)),
        ]
        .into();
        style.spacing.button_padding = egui::vec2(10.0, 5.0);
        style.spacing.item_spacing = egui::vec2(8.0, 7.0);
        style.spacing.interact_size.y = 28.0;
        style.visuals.panel_fill = Color32::from_gray(24);
        style.visuals.window_fill = Color32::from_gray(30);
        style.visuals.extreme_bg_color = Color32::from_gray(12);
        style.visuals.selection.bg_fill = Color32::from_rgb(40, 90, 170);
    });
}

/// The SIMULATED badge: shown wherever the data comes from the built-in simulated robot, so
/// nobody mistakes it for a real robot.
pub fn simulated_badge(ui: &mut Ui) {
    egui::Frame::new()
        .fill(Color32::from_rgb(170, 110, 0))
        .corner_radius(4.0)
        .inner_margin(egui::Margin::symmetric(8, 2))
        .show(ui, |ui| {
            ui.label(RichText::new("SIMULATED").strong().color(Color32::BLACK));
        });
}

/// A coloured tag (REPLAY, LIVE, SESSION) for the toolbar.
pub fn tag(ui: &mut Ui, text: &str, fill: Color32) {
    egui::Frame::new()
        .fill(fill)
        .corner_radius(4.0)
        .inner_margin(egui::Margin::symmetric(8, 2))
        .show(ui, |ui| {
            ui.label(RichText::new(text).strong().color(Color32::WHITE));
        });
}

/// "12.3 s", "4 min 05 s" for ages and durations.
pub fn format_duration(seconds: f64) -> String {
    if !seconds.is_finite() || seconds < 0.0 {
        return "–".into();
    }
    if seconds < 60.0 {
        format!("{seconds:.1} s")
    } else {
        let s = seconds.round() as u64;
        if s < 3600 {
            format!("{} min {:02} s", s / 60, s % 60)
        } else {
            format!("{} h {:02} min", s / 3600, (s % 3600) / 60)
        }
    }
}

/// mm:ss for the replay clock.
pub fn format_clock(seconds: f64) -> String {
    let s = if seconds.is_finite() {
        seconds.max(0.0).round() as u64
    } else {
        0
    };
    format!("{:02}:{:02}", s / 60, s % 60)
}
