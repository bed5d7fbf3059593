//! The status bar and the toolbar.

use egui::{Color32, RichText, Ui};

use crate::link::zenoh_cfg::LinkSecurity;
use crate::station::app_state::{AppState, NoticeLevel, Tool};
use crate::station::autosave::AutosaveStatus;
use crate::station::source::SourceStatus;
use crate::station::view::format_length;

/// What the toolbar asked for besides tool changes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ToolbarActions {
    /// Undo clicked.
    pub undo: bool,
    /// Redo clicked.
    pub redo: bool,
}

/// Tools, undo/redo, view toggles and the source badge.
pub fn toolbar_ui(ui: &mut Ui, state: &mut AppState, sources: &[SourceStatus]) -> ToolbarActions {
    let mut actions = ToolbarActions::default();
    ui.horizontal(|ui| {
        for tool in [Tool::Select, Tool::Victim, Tool::Feature] {
            let selected = state.tool == tool;
            let text = RichText::new(tool.label());
            let text = if selected { text.strong() } else { text };
            if ui.selectable_label(selected, text).clicked() {
                state.tool = tool;
            }
        }
        if state.tool == Tool::Feature {
            let mut kind = state.feature_kind.clone();
            if super::markers::feature_kind_combo(ui, "Feature kind", &mut kind) {
                state.feature_kind = kind;
            }
            if let crate::session::annotations::FeatureKind::Other(label) = &mut state.feature_kind
            {
                let l = ui.label("Label");
                ui.add(egui::TextEdit::singleline(label).desired_width(140.0))
                    .labelled_by(l.id);
            }
        }
        ui.separator();
        let can_undo = state.annotations().can_undo();
        let can_redo = state.annotations().can_redo();
        actions.undo = ui
            .add_enabled(can_undo, egui::Button::new("Undo"))
            .on_hover_text("Ctrl+Z")
            .clicked();
        actions.redo = ui
            .add_enabled(can_redo, egui::Button::new("Redo"))
            .on_hover_text("Ctrl+Shift+Z")
            .clicked();
        ui.separator();
        if ui.button("Fit map").on_hover_text("Home").clicked() {
            state.fit_to_map(None);
        }
        ui.toggle_value(&mut state.follow, "Follow robot")
            .on_hover_text("T");
        ui.toggle_value(&mut state.show_rays, "Scan rays")
            .on_hover_text("R");
        ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
            for source in sources {
                match source {
                    SourceStatus::Idle => {}
                    SourceStatus::Loading { .. } | SourceStatus::Replay { .. } => {
                        super::tag(ui, "REPLAY", Color32::from_rgb(60, 90, 150));
                    }
                    SourceStatus::Live { present, .. } => {
                        let fill = if *present > 0 {
                            Color32::from_rgb(30, 130, 60)
                        } else {
                            Color32::from_rgb(170, 40, 40)
                        };
                        super::tag(ui, "LIVE", fill);
                    }
                }
            }
            if sources.iter().all(|s| *s == SourceStatus::Idle) && state.session_path.is_some() {
                super::tag(ui, "SESSION", Color32::from_rgb(70, 70, 90));
            }
            if state.robots.iter().any(|r| r.simulated) {
                super::simulated_badge(ui);
            }
            if let Some(exposed) = sources.iter().find_map(|s| match s {
                SourceStatus::Live {
                    endpoint,
                    security: LinkSecurity::Unsecured,
                    ..
                } => Some(endpoint),
                _ => None,
            }) {
                unsecured_badge(ui, exposed);
            }
        });
    });
    actions
}

/// The UNSECURED LINK badge: a plaintext link that other machines can reach, where anyone can
/// show the station a false map or drive its robots.
fn unsecured_badge(ui: &mut Ui, endpoint: &str) {
    egui::Frame::new()
        .fill(Color32::from_rgb(190, 30, 30))
        .corner_radius(4.0)
        .inner_margin(egui::Margin::symmetric(8, 2))
        .show(ui, |ui| {
            ui.label(
                RichText::new("UNSECURED LINK")
                    .strong()
                    .color(Color32::WHITE),
            )
        })
        .inner
        .on_hover_text(format!(
            "{endpoint}: plaintext, no mission keys. Anyone who reaches it can show this station \
             a false map or drive its robots. Start the station and every robot with mission \
             keys (rescue-station keys --help, README \"Securing a mission\")."
        ));
}

/// What the map view did in the last frame, for the frame time's tooltip.
fn map_frame_text(map: &crate::ui::map_view::MapFrameStats) -> String {
    let mut text = format!(
        "map textures {:.1} MiB, detail level {} ({} cells per texel)",
        map.texture_bytes as f64 / f64::from(1 << 20),
        map.level,
        1u64 << (2 * map.level),
    );
    if map.tiles_pending > 0 || map.chunks_waiting > 0 {
        text.push_str(&format!(
            "\nstill loading: {} tiles, {} chunks",
            map.tiles_pending, map.chunks_waiting
        ));
    }
    text
}

/// How long the last frame took, and what the map view did in it.
pub struct FrameTiming<'a> {
    /// CPU time of the last frame, ms.
    pub ms: f64,
    /// The map view's textures and level.
    pub map: &'a crate::ui::map_view::MapFrameStats,
}

/// Link state, file, autosave, zoom, frame time; the latest notice.
pub fn status_ui(
    ui: &mut Ui,
    state: &mut AppState,
    sources: &[SourceStatus],
    autosave: Option<&AutosaveStatus>,
    recording: Option<&(String, bool)>,
    export_progress: Option<f32>,
    frame: &FrameTiming<'_>,
) {
    let (frame_ms, map) = (frame.ms, frame.map);
    ui.horizontal(|ui| {
        if sources.iter().all(|s| *s == SourceStatus::Idle) {
            ui.label("no live source");
        }
        for source in sources {
            let text = match source {
                SourceStatus::Idle => continue,
                SourceStatus::Loading { name, progress } => match progress {
                    Some(p) => format!("reading {name} ({:.0} %)", p * 100.0),
                    None => format!("reading {name}"),
                },
                SourceStatus::Replay { name } => format!("replaying {name}"),
                SourceStatus::Live {
                    endpoint,
                    simulated,
                    present,
                    known,
                    ..
                } => {
                    let who = if *simulated {
                        "simulated robot"
                    } else {
                        "robots"
                    };
                    format!("link {endpoint}: {present}/{known} {who} present")
                }
            };
            let color = match source {
                SourceStatus::Live { present: 0, .. } => Color32::from_rgb(255, 120, 90),
                _ => Color32::from_gray(220),
            };
            ui.label(RichText::new(text).color(color));
        }
        ui.separator();
        let file = state
            .session_path
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "unsaved session".into());
        let dirty = if state.is_dirty() { " •" } else { "" };
        ui.label(format!("{file}{dirty}"));
        ui.separator();
        match autosave {
            Some(AutosaveStatus { error: Some(e), .. }) => {
                ui.label(
                    RichText::new(format!("AUTOSAVE FAILED: {e}"))
                        .color(Color32::from_rgb(255, 90, 80))
                        .strong(),
                );
            }
            Some(s) => {
                let t = s
                    .annotations_saved
                    .map(|t| t.format("%H:%M:%S").to_string())
                    .unwrap_or_else(|| "–".into());
                ui.label(format!("autosaved {t}"));
            }
            None => {
                ui.label(RichText::new("autosave off").color(Color32::from_rgb(255, 170, 60)));
            }
        }
        if let Some((text, problem)) = recording {
            ui.separator();
            let color = if *problem {
                Color32::from_rgb(255, 120, 90)
            } else {
                Color32::from_rgb(230, 90, 90)
            };
            ui.label(RichText::new(text).color(color));
        }
        if let Some(p) = export_progress {
            ui.separator();
            ui.add(
                egui::ProgressBar::new(p)
                    .desired_width(160.0)
                    .text(format!("exporting {:.0} %", p * 100.0)),
            );
        }
        ui.separator();
        let (m, _) = crate::station::view::scale_bar(state.view.points_per_metre, 100.0);
        ui.label(format!(
            "{:.1} px/m (bar {})",
            state.view.points_per_metre,
            format_length(m)
        ));
        ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
            ui.label(
                RichText::new(format!("frame {frame_ms:.1} ms")).color(Color32::from_gray(150)),
            )
            .on_hover_text(map_frame_text(map));
        });
    });
    if let Some(n) = state.notices.last().cloned() {
        let color = match n.level {
            NoticeLevel::Info => Color32::from_gray(210),
            NoticeLevel::Warning => Color32::from_rgb(255, 190, 70),
            NoticeLevel::Error => Color32::from_rgb(255, 100, 90),
        };
        ui.horizontal(|ui| {
            ui.label(RichText::new(&n.text).color(color));
            if ui.small_button("Dismiss").clicked() {
                state.notices.pop();
            }
        });
    }
}
