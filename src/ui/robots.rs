//! The robots and link panel (`robots_ui`): each robot's presence, stream health and which of its
//! maps is shown.

use egui::{Color32, RichText, Sense, Ui, Vec2};

use crate::station::app_state::AppState;

/// Presence colour: green present, red lost, grey not a live robot.
fn presence_color(present: Option<bool>) -> Color32 {
    match present {
        Some(true) => Color32::from_rgb(60, 200, 90),
        Some(false) => Color32::from_rgb(230, 60, 50),
        None => Color32::from_gray(130),
    }
}

/// Lists the robots; the selected one shows its streams and map choice.
pub fn robots_ui(ui: &mut Ui, state: &mut AppState) {
    ui.heading("Robots");
    if state.robots.is_empty() {
        ui.label(
            RichText::new("No robot yet.")
                .italics()
                .color(Color32::from_gray(160)),
        );
        return;
    }
    let selected = state.robot().map(|r| r.id.clone());
    let mut pick_robot = None;
    let mut pick_layer = None;
    for (k, r) in state.robots.iter().enumerate() {
        let is_selected = selected.as_deref() == Some(r.id.as_str());
        ui.horizontal(|ui| {
            let (rect, _) = ui.allocate_exact_size(Vec2::splat(16.0), Sense::hover());
            ui.painter()
                .circle_filled(rect.center(), 6.0, presence_color(r.health.present));
            let name = if r.name.is_empty() {
                r.id.clone()
            } else {
                r.name.clone()
            };
            if ui
                .selectable_label(is_selected, RichText::new(name).strong())
                .clicked()
            {
                pick_robot = Some(k);
            }
            if r.simulated {
                super::simulated_badge(ui);
            }
        });
        if !is_selected {
            continue;
        }
        ui.indent(("robot", k), |ui| {
            ui.label(RichText::new(format!("id {}", r.id)).color(Color32::from_gray(170)));
            match r.health.present {
                Some(true) => ui.label("present on the link"),
                Some(false) => {
                    ui.label(RichText::new("LOST: no messages").color(presence_color(Some(false))))
                }
                None => ui.label(
                    RichText::new("not live (log or saved session)").color(Color32::from_gray(170)),
                ),
            };
            if !r.health.streams.is_empty() {
                egui::Grid::new(("streams", k))
                    .striped(true)
                    .show(ui, |ui| {
                        ui.label(RichText::new("stream").strong());
                        ui.label(RichText::new("last").strong());
                        ui.label(RichText::new("rate").strong());
                        ui.end_row();
                        for s in &r.health.streams {
                            ui.label(&s.name);
                            let age = s.last_message_age_s;
                            // Streams the robot sends continuously go amber when they stop; info,
                            // snapshots and path are replies to queries and arrive once.
                            let periodic =
                                matches!(s.name.as_str(), "scan" | "odom" | "pose" | "map/delta");
                            let stale = periodic && age.is_none_or(|a| a > 2.0);
                            let text = age
                                .map(super::format_duration)
                                .unwrap_or_else(|| "never".into());
                            ui.label(if stale {
                                RichText::new(text).color(Color32::from_rgb(255, 170, 60))
                            } else {
                                RichText::new(text)
                            });
                            ui.label(format!("{:.1} Hz", s.rate_hz));
                            ui.end_row();
                        }
                    });
                ui.label(format!(
                    "resyncs {}   decode errors {}",
                    r.health.resyncs, r.health.decode_errors
                ));
            }
            if r.layers.len() > 1 {
                ui.label("Map shown:");
                for (li, layer) in r.layers.iter().enumerate() {
                    if ui.radio(r.shown_layer == li, &layer.name).clicked() {
                        pick_layer = Some((k, li));
                    }
                }
            } else if let Some(l) = r.layers.first() {
                ui.label(format!("Map: {}", l.name));
            }
            if let Some(l) = r.shown() {
                let c = l.grid.tile_count();
                ui.label(
                    RichText::new(format!(
                        "{} tiles, {:.2} m cells, path {:.1} m",
                        c,
                        l.grid.resolution(),
                        r.path.length_m()
                    ))
                    .color(Color32::from_gray(170)),
                );
                if let Some(c) = &l.correction {
                    ui.label(RichText::new(c).color(Color32::from_gray(170)));
                }
            }
            // What the dotted path means, where there is one.
            let unsure = r.unsure_poses();
            let dotted = unsure.iter().filter(|&&u| u).count();
            if dotted > 0 {
                ui.label(
                    RichText::new(format!(
                        "path dotted where it may be off by more than {} m ({:.0} % of it)",
                        crate::export::briefing::UNSURE_POSITION_M,
                        (100.0 * dotted as f64 / unsure.len() as f64).max(1.0)
                    ))
                    .color(Color32::from_rgb(255, 200, 120)),
                );
            }
        });
    }
    if let Some(k) = pick_robot {
        state.select_robot(k);
    }
    if let Some((k, li)) = pick_layer {
        state.select_robot(k);
        state.select_layer(li);
    }
}
