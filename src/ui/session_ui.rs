//! Session menus and dialogs (`session_ui`): File menu, mission details, the restore prompt and
//! the unsaved-changes prompts (quit, open). They only return what the operator asked for; [`crate::ui::app`] does it.

use std::path::PathBuf;

use egui::{Color32, Id, Modal, RichText, TextEdit, Ui};

use crate::mapping::render::ColorScheme;
use crate::station::app_state::AppState;
use crate::station::autosave::RestoreOffer;

/// What the operator asked for in a menu or dialog.
#[derive(Clone, Debug, PartialEq)]
pub enum SessionAction {
    /// Pick a file and open it (session, log or recording).
    OpenDialog,
    /// Open this file.
    Open(PathBuf),
    /// Save to the current file (or ask where).
    Save,
    /// Ask where, then save.
    SaveAsDialog,
    /// Quit.
    Quit,
    /// Restore the autosave.
    Restore,
    /// Start fresh, keeping the autosave aside.
    DeclineRestore,
    /// Save, then quit.
    SaveAndQuit,
    /// Quit without saving.
    QuitWithoutSaving,
    /// Stay.
    CancelQuit,
    /// Open the export dialog.
    ExportDialog,
    /// Open the Connect dialog.
    ConnectDialog,
    /// Close the live source at this index (its robots' maps stay).
    Disconnect(usize),
    /// Pick the export folder with a file dialog.
    ChooseExportFolder,
    /// Run this export.
    Export(crate::station::export_job::ExportRequest),
    /// Save the session, then open the file waiting on the unsaved-changes prompt.
    SaveAndOpen,
    /// Open the waiting file, dropping the unsaved changes.
    OpenWithoutSaving,
    /// Keep the current session; forget the waiting file.
    CancelOpen,
    /// Run the review before handover again.
    Recheck,
    /// Show this review item on the map (centre on its marker or its point).
    ShowReviewItem(crate::export::review::ReviewItem),
}

/// Label of the File menu's list of flight recordings.
pub const RECENT_RECORDINGS_LABEL: &str = "Recent recordings";
/// How many recordings File → Recent recordings lists.
pub const RECENT_RECORDINGS_SHOWN: usize = 15;

/// Label of the View menu's routes toggle.
pub const ROUTES_TOGGLE_LABEL: &str = "Routes to victims";
/// Label of the View menu's route clearance setting.
pub const ROUTE_CLEARANCE_LABEL: &str = "Route clearance";
/// Label of the View menu's searched-area toggle.
pub const COVERAGE_TOGGLE_LABEL: &str = "Searched area (last observed)";

/// Label of the File menu's Connect entry.
pub const CONNECT_MENU_LABEL: &str = "Connect to robot…";
/// Label of the restore button in the restore prompt.
pub const RESTORE_LABEL: &str = "Restore";
/// Label of the start-fresh button.
pub const START_FRESH_LABEL: &str = "Start fresh";

/// The menu bar: File and View.
pub fn menu_bar_ui(
    ui: &mut Ui,
    state: &mut AppState,
    recent: &[PathBuf],
    recordings: &[crate::station::recorder::RecordingEntry],
    links: &[(usize, String)],
    mission_open: &mut bool,
) -> Option<SessionAction> {
    let mut action = None;
    egui::MenuBar::new().ui(ui, |ui| {
        ui.menu_button("File", |ui| {
            if ui.button("Open…  (Ctrl+O)").clicked() {
                action = Some(SessionAction::OpenDialog);
                ui.close();
            }
            ui.menu_button("Open recent", |ui| {
                if recent.is_empty() {
                    ui.label("(none)");
                }
                for p in recent {
                    let name = p.display().to_string();
                    if ui.button(name).clicked() {
                        action = Some(SessionAction::Open(p.clone()));
                        ui.close();
                    }
                }
            });
            ui.menu_button(RECENT_RECORDINGS_LABEL, |ui| {
                if recordings.is_empty() {
                    ui.label("(none)");
                }
                for r in recordings.iter().take(RECENT_RECORDINGS_SHOWN) {
                    let when = r
                        .modified
                        .map(|t| t.format("%Y-%m-%d %H:%M").to_string())
                        .unwrap_or_default();
                    if ui
                        .button(r.label())
                        .on_hover_text(format!("{} (last written {when})", r.path.display()))
                        .clicked()
                    {
                        action = Some(SessionAction::Open(r.path.clone()));
                        ui.close();
                    }
                }
            });
            ui.separator();
            if ui.button("Save  (Ctrl+S)").clicked() {
                action = Some(SessionAction::Save);
                ui.close();
            }
            if ui.button("Save As…  (Ctrl+Shift+S)").clicked() {
                action = Some(SessionAction::SaveAsDialog);
                ui.close();
            }
            ui.separator();
            if ui.button(CONNECT_MENU_LABEL).clicked() {
                action = Some(SessionAction::ConnectDialog);
                ui.close();
            }
            ui.add_enabled_ui(!links.is_empty(), |ui| {
                ui.menu_button("Disconnect", |ui| {
                    for (k, name) in links {
                        if ui.button(name).clicked() {
                            action = Some(SessionAction::Disconnect(*k));
                            ui.close();
                        }
                    }
                });
            });
            ui.separator();
            if ui.button("Export…  (PDF, PNG, GeoTIFF)").clicked() {
                action = Some(SessionAction::ExportDialog);
                ui.close();
            }
            ui.separator();
            if ui.button("Mission details…").clicked() {
                *mission_open = true;
                ui.close();
            }
            ui.separator();
            if ui.button("Quit").clicked() {
                action = Some(SessionAction::Quit);
                ui.close();
            }
        });
        ui.menu_button("View", |ui| {
            if ui.button("Fit map  (Home)").clicked() {
                state.fit_to_map(None);
                ui.close();
            }
            ui.checkbox(&mut state.follow, "Follow robot  (T)");
            ui.checkbox(&mut state.show_rays, "Scan rays  (R)");
            ui.checkbox(&mut state.show_grid, "1 m grid  (G)");
            ui.checkbox(&mut state.show_routes, ROUTES_TOGGLE_LABEL);
            ui.horizontal(|ui| {
                let l = ui.label(ROUTE_CLEARANCE_LABEL);
                ui.add(
                    egui::DragValue::new(&mut state.route_clearance_m)
                        .range(0.0..=crate::mapping::routes::MAX_CLEARANCE_M)
                        .speed(0.01)
                        .fixed_decimals(2)
                        .suffix(" m"),
                )
                .labelled_by(l.id)
                .on_hover_text(
                    "How far from any seen obstacle a route must stay (the rescuers' width)",
                );
            });
            ui.checkbox(&mut state.show_coverage, COVERAGE_TOGGLE_LABEL);
            ui.separator();
            ui.label("Colours");
            for s in [ColorScheme::Seed, ColorScheme::Robocup] {
                ui.radio_value(&mut state.scheme, s, s.label());
            }
        });
    });
    action
}

/// Mission name, operator and date, saved with the session and shown in exports.
pub fn mission_ui(ctx: &egui::Context, state: &mut AppState, open: &mut bool) {
    if !*open {
        return;
    }
    let mut close = false;
    let modal = Modal::new(Id::unique("mission-dialog")).show(ctx, |ui| {
        ui.heading("Mission details");
        let mut changed = false;
        egui::Grid::new("mission-grid")
            .num_columns(2)
            .show(ui, |ui| {
                let l = ui.label("Mission");
                changed |= ui
                    .add(TextEdit::singleline(&mut state.mission.name).desired_width(320.0))
                    .labelled_by(l.id)
                    .changed();
                ui.end_row();
                let l = ui.label("Incident id");
                changed |= ui
                    .add(TextEdit::singleline(&mut state.mission.incident_id).desired_width(320.0))
                    .labelled_by(l.id)
                    .changed();
                ui.end_row();
                let l = ui.label("Operator");
                changed |= ui
                    .add(TextEdit::singleline(&mut state.mission.operator).desired_width(320.0))
                    .labelled_by(l.id)
                    .changed();
                ui.end_row();
                let l = ui.label("Team");
                changed |= ui
                    .add(TextEdit::singleline(&mut state.mission.team).desired_width(320.0))
                    .labelled_by(l.id)
                    .changed();
                ui.end_row();
                let l = ui.label("Competition");
                changed |= ui
                    .add(TextEdit::singleline(&mut state.mission.competition).desired_width(320.0))
                    .labelled_by(l.id)
                    .changed();
                ui.end_row();
                ui.label("Started");
                ui.horizontal(|ui| {
                    match state.mission.started {
                        Some(t) => ui.label(
                            t.with_timezone(&chrono::Local)
                                .format("%Y-%m-%d %H:%M")
                                .to_string(),
                        ),
                        None => ui.label("not set"),
                    };
                    if ui.button("Now").clicked() {
                        state.mission.started = Some(chrono::Utc::now());
                        changed = true;
                    }
                });
                ui.end_row();
                ui.label("North");
                ui.horizontal(|ui| {
                    let mut known = state.mission.north_deg.is_some();
                    if ui.checkbox(&mut known, "known").changed() {
                        state.mission.north_deg = known.then_some(90.0);
                        changed = true;
                    }
                    if let Some(deg) = &mut state.mission.north_deg {
                        changed |= ui
                            .add(
                                egui::DragValue::new(deg)
                                    .range(0.0..=359.9)
                                    .speed(1.0)
                                    .suffix("° from map +x, CCW"),
                            )
                            .changed();
                    }
                });
                ui.end_row();
            });
        if changed {
            state.touch();
        }
        if ui.button("Close").clicked() {
            close = true;
        }
    });
    if close || modal.should_close() {
        *open = false;
    }
}

/// The start-up prompt after a crash.
pub fn restore_prompt_ui(ctx: &egui::Context, offer: &RestoreOffer) -> Option<SessionAction> {
    let mut action = None;
    Modal::new(Id::unique("restore-prompt")).show(ctx, |ui| {
        ui.set_max_width(520.0);
        ui.heading("Restore the previous session?");
        ui.label("The station did not shut down cleanly last time. Its autosave holds:");
        let when = offer
            .modified
            .map(|t| t.format("%Y-%m-%d %H:%M:%S").to_string())
            .unwrap_or_else(|| "an unknown time".into());
        let markers = offer
            .markers
            .map(|n| format!("{n} marker{}", if n == 1 { "" } else { "s" }))
            .unwrap_or_else(|| "markers that could not be counted".into());
        let mission = if offer.mission.is_empty() {
            String::new()
        } else {
            format!(" of mission “{}”", offer.mission)
        };
        ui.label(RichText::new(format!("{markers}{mission}, saved {when}")).strong());
        ui.label(
            RichText::new("Starting fresh keeps the autosave file aside (discarded-….json); nothing is deleted.")
                .color(Color32::from_gray(170)),
        );
        ui.horizontal(|ui| {
            if ui.button(RichText::new(RESTORE_LABEL).strong()).clicked() {
                action = Some(SessionAction::Restore);
            }
            if ui.button(START_FRESH_LABEL).clicked() {
                action = Some(SessionAction::DeclineRestore);
            }
        });
    });
    action
}

/// The unsaved-changes prompt on quit.
pub fn quit_prompt_ui(ctx: &egui::Context) -> Option<SessionAction> {
    let mut action = None;
    let modal = Modal::new(Id::unique("quit-prompt")).show(ctx, |ui| {
        ui.heading("Save the session before quitting?");
        ui.label("Markers and notes changed since the last save. (The autosave keeps a copy as last-exit.json either way.)");
        ui.horizontal(|ui| {
            if ui.button("Save and quit").clicked() {
                action = Some(SessionAction::SaveAndQuit);
            }
            if ui.button("Quit without saving").clicked() {
                action = Some(SessionAction::QuitWithoutSaving);
            }
            if ui.button("Cancel").clicked() {
                action = Some(SessionAction::CancelQuit);
            }
        });
    });
    if action.is_none() && modal.should_close() {
        action = Some(SessionAction::CancelQuit);
    }
    action
}

/// The unsaved-changes prompt before a session file replaces the current session.
pub fn open_prompt_ui(ctx: &egui::Context, name: &str) -> Option<SessionAction> {
    let mut action = None;
    let modal = Modal::new(Id::unique("open-prompt")).show(ctx, |ui| {
        ui.heading(format!("Open {name}?"));
        ui.label(
            "It replaces the current session, whose markers and notes changed since the last save.",
        );
        ui.horizontal(|ui| {
            if ui.button("Save and open").clicked() {
                action = Some(SessionAction::SaveAndOpen);
            }
            if ui.button("Open without saving").clicked() {
                action = Some(SessionAction::OpenWithoutSaving);
            }
            if ui.button("Cancel").clicked() {
                action = Some(SessionAction::CancelOpen);
            }
        });
    });
    if action.is_none() && modal.should_close() {
        action = Some(SessionAction::CancelOpen);
    }
    action
}

/// Label of the button that starts an export.
pub const EXPORT_LABEL: &str = "Export";

/// Heading of the review list in the export dialog.
pub const REVIEW_HEADING: &str = "Review before handover";

/// The export dialog: which files, where, paper, and the review before handover (each item a
/// button that shows it on the map). `busy` disables Export while one runs.
pub fn export_dialog_ui(
    ctx: &egui::Context,
    request: &mut crate::station::export_job::ExportRequest,
    review: &[crate::export::review::ReviewItem],
    busy: bool,
) -> (Option<SessionAction>, bool) {
    let mut action = None;
    let mut close = false;
    let modal = Modal::new(Id::unique("export-dialog")).show(ctx, |ui| {
        ui.set_max_width(560.0);
        ui.heading("Export for the rescue team");
        ui.checkbox(
            &mut request.pdf,
            "PDF briefing (map page, victims and features tables)",
        );
        ui.checkbox(&mut request.png, "Annotated map (PNG)");
        ui.checkbox(
            &mut request.geotiff,
            "RoboCup GeoTIFF with world file and victims CSV",
        );
        ui.checkbox(&mut request.nav2, "nav2 map (YAML + PGM)");
        ui.checkbox(&mut request.routes_csv, "Routes to the victims (CSV)");
        ui.checkbox(
            &mut request.coverage_page,
            "Searched-area page in the PDF (last observed)",
        );
        ui.horizontal(|ui| {
            ui.label("Paper");
            for p in [crate::export::Paper::A4, crate::export::Paper::Letter] {
                ui.radio_value(&mut request.paper, p, p.label());
            }
        });
        egui::Grid::new("export-grid")
            .num_columns(2)
            .show(ui, |ui| {
                let l = ui.label("Folder");
                let mut dir = request.dir.display().to_string();
                ui.horizontal(|ui| {
                    if ui
                        .add(TextEdit::singleline(&mut dir).desired_width(330.0))
                        .labelled_by(l.id)
                        .changed()
                    {
                        request.dir = PathBuf::from(&dir);
                    }
                    if ui.button("Choose…").clicked() {
                        action = Some(SessionAction::ChooseExportFolder);
                    }
                });
                ui.end_row();
                let l = ui.label("File name");
                ui.add(TextEdit::singleline(&mut request.base).desired_width(330.0))
                    .labelled_by(l.id);
                ui.end_row();
            });
        ui.label(
            RichText::new("The map of each robot is drawn as shown now (its selected layer).")
                .color(Color32::from_gray(170)),
        );
        ui.separator();
        ui.horizontal(|ui| {
            ui.strong(REVIEW_HEADING);
            if ui.button("Check again").clicked() {
                action = Some(SessionAction::Recheck);
            }
        });
        if review.is_empty() {
            ui.label("Nothing to look at: every victim has a status and a route.");
        } else {
            egui::ScrollArea::vertical()
                .max_height(180.0)
                .show(ui, |ui| {
                    for item in review {
                        let clickable = item.marker.is_some() || item.point_in_map.is_some();
                        let text = RichText::new(item.message.as_str())
                            .color(Color32::from_rgb(240, 190, 60));
                        if clickable {
                            if ui.link(text).on_hover_text("Show it on the map").clicked() {
                                action = Some(SessionAction::ShowReviewItem(item.clone()));
                            }
                        } else {
                            ui.label(text);
                        }
                    }
                });
        }
        ui.horizontal(|ui| {
            if ui
                .add_enabled(
                    !busy,
                    egui::Button::new(RichText::new(EXPORT_LABEL).strong()),
                )
                .clicked()
            {
                action = Some(SessionAction::Export(request.clone()));
                close = true;
            }
            if ui.button("Close").clicked() {
                close = true;
            }
        });
    });
    (action, close || modal.should_close())
}
