//! The marker list and the editor of the selected marker (`victims_ui`).

use chrono::{DateTime, Utc};
use egui::{Color32, RichText, ScrollArea, Sense, TextEdit, Ui, Vec2};

use crate::session::annotations::{FeatureKind, MarkerId, MarkerKind};
use crate::station::app_state::{AppState, NoticeLevel};

use super::map_view::paint_marker;

/// Accessible label of the note field.
pub const NOTE_LABEL: &str = "Note";
/// Label of the delete button (opens the confirmation).
pub const DELETE_LABEL: &str = "Delete…";

/// Drafts of text typed into fields that are applied as one edit (feature labels).
#[derive(Default)]
pub struct MarkersUi {
    label_draft: Option<(MarkerId, String)>,
}

/// The first line of a note, shortened for a list row.
pub fn first_line(note: &str, max_chars: usize) -> String {
    let line = note.lines().next().unwrap_or("").trim();
    if line.chars().count() > max_chars {
        let cut: String = line.chars().take(max_chars.saturating_sub(1)).collect();
        format!("{cut}…")
    } else {
        line.to_string()
    }
}

/// The list of all markers and, below it, the editor of the selected one.
pub fn victims_ui(ui: &mut Ui, state: &mut AppState, mu: &mut MarkersUi, now: DateTime<Utc>) {
    let victims = state.annotations().victims().len();
    let features = state.annotations().features().len();
    ui.heading("Markers");
    ui.label(
        RichText::new(format!(
            "{victims} victim{}, {features} feature{}",
            plural(victims),
            plural(features)
        ))
        .color(Color32::from_gray(190)),
    );
    let rows: Vec<(MarkerId, MarkerKind, String, Option<String>)> = {
        let mut v: Vec<_> = state.annotations().victims().into_iter().collect();
        v.extend(state.annotations().features());
        v.into_iter()
            .map(|m| {
                let line = first_line(&m.note, 28);
                let text = if line.is_empty() {
                    format!("{} (no note)", m.title())
                } else {
                    format!("{}: {line}", m.title())
                };
                (m.id, m.kind.clone(), text, m.robot_id.clone())
            })
            .collect()
    };
    let several_robots = state.robots.len() > 1;
    ScrollArea::vertical()
        .id_salt("marker-list")
        .max_height((ui.available_height() * 0.45).max(120.0))
        .auto_shrink([false, true])
        .show(ui, |ui| {
            if rows.is_empty() {
                ui.label(
                    RichText::new("No markers yet. Press V and click the map to mark a victim.")
                        .italics()
                        .color(Color32::from_gray(160)),
                );
            }
            for (id, kind, text, robot) in rows {
                ui.horizontal(|ui| {
                    let (rect, _) = ui.allocate_exact_size(Vec2::splat(26.0), Sense::hover());
                    let icon = crate::session::annotations::Marker {
                        id,
                        kind,
                        x: 0.0,
                        y: 0.0,
                        note: String::new(),
                        created: now,
                        edited: now,
                        robot_id: None,
                        status: None,
                        persons: None,
                        layer: None,
                    };
                    paint_icon(ui, rect, &icon);
                    let text = match (several_robots, robot) {
                        (true, Some(r)) => format!("{text}  [{r}]"),
                        _ => text,
                    };
                    let selected = state.selection == Some(id);
                    if ui.selectable_label(selected, text).clicked() {
                        state.center_on_marker(id);
                    }
                });
            }
        });
    ui.separator();
    marker_editor_ui(ui, state, mu, now);
}

fn plural(n: usize) -> &'static str {
    if n == 1 { "" } else { "s" }
}

/// A small marker icon, drawn like the marker on the map (features without their label: the list
/// row says what they are).
fn paint_icon(ui: &Ui, rect: egui::Rect, m: &crate::session::annotations::Marker) {
    let painter = ui.painter_at(rect.expand(2.0));
    match &m.kind {
        MarkerKind::Victim { .. } => paint_marker(&painter, rect.center(), m, false),
        MarkerKind::Feature { feature } => {
            super::map_view::paint_feature_shape(&painter, rect.center(), 8.0, feature);
        }
    }
}

/// The editor of the selected marker: note, kind, position, times, delete.
pub fn marker_editor_ui(ui: &mut Ui, state: &mut AppState, mu: &mut MarkersUi, now: DateTime<Utc>) {
    let Some(m) = state.selected_marker().cloned() else {
        ui.label(
            RichText::new("Select a marker on the map or in the list to edit its note.")
                .italics()
                .color(Color32::from_gray(160)),
        );
        return;
    };
    let id = m.id;
    ui.heading(m.title());
    let from_start = state.from_start([m.x, m.y]);
    ui.label(format!(
        "x {:+.2} m, y {:+.2} m from start",
        from_start[0], from_start[1]
    ));
    let local = |t: DateTime<Utc>| {
        t.with_timezone(&chrono::Local)
            .format("%H:%M:%S")
            .to_string()
    };
    ui.label(
        RichText::new(format!(
            "created {}, edited {}{}",
            local(m.created),
            local(m.edited),
            m.robot_id
                .as_deref()
                .map(|r| format!(", seen from {r}"))
                .unwrap_or_default()
        ))
        .color(Color32::from_gray(170)),
    );

    if let MarkerKind::Feature { feature } = &m.kind {
        feature_kind_ui(ui, state, mu, id, feature, now);
    }

    let label = ui.label(NOTE_LABEL);
    let mut text = m.note.clone();
    let response = ui
        .add(
            TextEdit::multiline(&mut text)
                .desired_rows(6)
                .desired_width(f32::INFINITY)
                .hint_text("What do you see? Condition, position, access…"),
        )
        .labelled_by(label.id);
    if response.changed()
        && let Err(e) = state.set_note(id, text, now)
    {
        state.notify(NoticeLevel::Error, format!("note not changed: {e}"));
    }
    if response.lost_focus() {
        state.finish_note_edit();
    }
    ui.horizontal(|ui| {
        if ui.button("Centre on map").clicked() {
            state.center_on_marker(id);
        }
        if ui
            .button(RichText::new(DELETE_LABEL).color(Color32::from_rgb(255, 120, 110)))
            .clicked()
        {
            state.request_delete(id);
        }
    });
}

fn feature_kind_ui(
    ui: &mut Ui,
    state: &mut AppState,
    mu: &mut MarkersUi,
    id: MarkerId,
    feature: &FeatureKind,
    now: DateTime<Utc>,
) {
    let mut chosen = feature.clone();
    if feature_kind_combo(ui, "Kind", &mut chosen) && chosen != *feature {
        if let Err(e) = state.set_feature(id, chosen.clone(), now) {
            state.notify(NoticeLevel::Error, format!("kind not changed: {e}"));
        }
        mu.label_draft = None;
    }
    if let FeatureKind::Other(current) = feature {
        let draft = match &mut mu.label_draft {
            Some((d_id, text)) if *d_id == id => text,
            slot => {
                *slot = Some((id, current.clone()));
                match slot {
                    Some((_, text)) => text,
                    None => return,
                }
            }
        };
        let label = ui.label("Label");
        let r = ui
            .add(TextEdit::singleline(draft).desired_width(f32::INFINITY))
            .labelled_by(label.id);
        // Applied when the field is left: one undo step per label, not per keystroke.
        if r.lost_focus() && !draft.trim().is_empty() && draft.as_str() != current.as_str() {
            let new = FeatureKind::Other(draft.trim().to_string());
            if let Err(e) = state.set_feature(id, new, now) {
                state.notify(NoticeLevel::Error, format!("label not changed: {e}"));
            }
        }
    }
}

/// A combo box of feature kinds; returns true when the operator picked one.
pub fn feature_kind_combo(ui: &mut Ui, label: &str, kind: &mut FeatureKind) -> bool {
    let mut changed = false;
    let other_label = match kind {
        FeatureKind::Other(s) if !s.is_empty() => s.clone(),
        _ => "Other".to_string(),
    };
    egui::ComboBox::from_label(label)
        .selected_text(kind.label().to_string())
        .show_ui(ui, |ui| {
            for k in [
                FeatureKind::Hazard,
                FeatureKind::Stairs,
                FeatureKind::Blocked,
            ] {
                let name = k.label().to_string();
                changed |= ui.selectable_value(kind, k, name).changed();
            }
            let is_other = matches!(kind, FeatureKind::Other(_));
            if ui.selectable_label(is_other, "Other (free text)").clicked() && !is_other {
                *kind = FeatureKind::Other(other_label.clone());
                changed = true;
            }
        });
    changed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_line_is_trimmed_and_shortened() {
        assert_eq!(first_line("conscious\nleg trapped", 20), "conscious");
        assert_eq!(first_line("  ", 20), "");
        assert_eq!(first_line("abcdefghijkl", 6), "abcde…");
    }
}
