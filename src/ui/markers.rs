//! The marker list and the editor of the selected marker (`victims_ui`).

use chrono::{DateTime, Utc};
use egui::{Color32, RichText, ScrollArea, Sense, TextEdit, TextureHandle, Ui, Vec2};

use crate::session::annotations::{
    Evidence, FeatureKind, MAX_PERSONS, Marker, MarkerId, MarkerKind, Picture, VictimStatus,
};
use crate::station::app_state::{AppState, NoticeLevel};

use super::map_view::paint_marker;

/// Accessible label of the note field.
pub const NOTE_LABEL: &str = "Note";
/// Label of the delete button (opens the confirmation).
pub const DELETE_LABEL: &str = "Delete…";
/// Label of the button that opens the marker's recording at its moment.
pub const SHOW_IN_RECORDING_LABEL: &str = "Show in recording";
/// Label of the button that makes the camera frame on screen the marker's picture.
pub const USE_FRAME_LABEL: &str = "Use current frame";
/// Accessible label of the marker's picture.
pub const PICTURE_LABEL: &str = "Marker picture";

/// What the operator asked of the markers panel that the app must do (the rest it does itself).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MarkerAction {
    /// A marker was picked in the list (and the map centred on it): in a replay of its recording,
    /// the replay jumps to its moment.
    Picked(MarkerId),
    /// Open the marker's recording in the replay at its moment.
    ShowInRecording(MarkerId),
}

/// Drafts of text typed into fields that are applied as one edit (feature labels), and the
/// selected marker's picture as a texture.
#[derive(Default)]
pub struct MarkersUi {
    label_draft: Option<(MarkerId, String)>,
    picture: Option<(MarkerId, usize, u64, TextureHandle)>,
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
pub fn victims_ui(
    ui: &mut Ui,
    state: &mut AppState,
    mu: &mut MarkersUi,
    now: DateTime<Utc>,
) -> Option<MarkerAction> {
    let mut action = None;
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
                        evidence: None,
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
                        action = Some(MarkerAction::Picked(id));
                    }
                });
            }
        });
    ui.separator();
    marker_editor_ui(ui, state, mu, now).or(action)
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

/// The editor of the selected marker: its evidence (picture, moment, robot), note, kind,
/// position, times, delete.
pub fn marker_editor_ui(
    ui: &mut Ui,
    state: &mut AppState,
    mu: &mut MarkersUi,
    now: DateTime<Utc>,
) -> Option<MarkerAction> {
    let Some(m) = state.selected_marker().cloned() else {
        ui.label(
            RichText::new("Select a marker on the map or in the list to edit its note.")
                .italics()
                .color(Color32::from_gray(160)),
        );
        return None;
    };
    let mut action = None;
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

    if evidence_ui(
        ui,
        state,
        mu,
        id,
        m.evidence.as_ref(),
        m.robot_id.as_deref(),
        now,
    ) {
        action = Some(MarkerAction::ShowInRecording(id));
    }

    match &m.kind {
        MarkerKind::Feature { feature } => feature_kind_ui(ui, state, mu, id, feature, now),
        MarkerKind::Victim { .. } => victim_condition_ui(ui, state, &m, now),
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
    action
}

/// "Seen at 00:12:31 by r1", from the marker's evidence and the robots the station knows.
pub fn seen_text(state: &AppState, evidence: &Evidence, robot_id: Option<&str>) -> Option<String> {
    let when = match (evidence.offset_s, evidence.time) {
        (Some(o), _) => crate::station::evidence::format_offset(o),
        // A robot clock in Unix time: its wall-clock time.
        (None, Some(t)) if t > 1e9 => DateTime::<Utc>::from_timestamp_millis((t * 1e3) as i64)
            .map(|d| {
                d.with_timezone(&chrono::Local)
                    .format("%H:%M:%S (robot clock)")
                    .to_string()
            })?,
        (None, Some(t)) => format!("t = {t:.1} s"),
        (None, None) => return None,
    };
    let who = robot_id.map(|id| {
        state
            .robot_index(id)
            .and_then(|k| state.robots.get(k))
            .map_or_else(|| id.to_string(), |r| r.name.clone())
    });
    Some(match who {
        Some(w) => format!("Seen at {when} by {w}"),
        None => format!("Seen at {when}"),
    })
}

/// The evidence block: picture, when and by whom it was seen, the robot's pose, the recording;
/// "Show in recording" (returns true when clicked) and "Use current frame".
fn evidence_ui(
    ui: &mut Ui,
    state: &mut AppState,
    mu: &mut MarkersUi,
    id: MarkerId,
    evidence: Option<&Evidence>,
    robot_id: Option<&str>,
    now: DateTime<Utc>,
) -> bool {
    let mut show = false;
    if let Some(p) = evidence.and_then(|e| e.picture.as_ref()) {
        picture_ui(ui, mu, id, p);
    }
    if let Some(e) = evidence {
        if let Some(text) = seen_text(state, e, robot_id) {
            ui.label(RichText::new(text).strong());
        }
        if let Some(p) = e.pose {
            let d = state.from_start([p.x, p.y]);
            ui.label(
                RichText::new(format!(
                    "robot at x {:+.2} m, y {:+.2} m from start, heading {:.0}°",
                    d[0],
                    d[1],
                    p.theta.to_degrees()
                ))
                .color(Color32::from_gray(170)),
            );
        }
        if let Some(r) = &e.recording {
            let name = std::path::Path::new(r)
                .file_name()
                .map_or_else(|| r.clone(), |n| n.to_string_lossy().into_owned());
            ui.label(RichText::new(format!("in {name}")).small())
                .on_hover_text(r.as_str());
        }
    }
    ui.horizontal(|ui| {
        let can_show = evidence.is_some_and(|e| e.recording.is_some() && e.time.is_some());
        if ui
            .add_enabled(can_show, egui::Button::new(SHOW_IN_RECORDING_LABEL))
            .on_hover_text("Open the recording in the replay at this marker's moment")
            .on_disabled_hover_text("No recording or time is known for this marker")
            .clicked()
        {
            show = true;
        }
        let has_frame = state.robot().is_some_and(|r| r.camera.is_some());
        if ui
            .add_enabled(has_frame, egui::Button::new(USE_FRAME_LABEL))
            .on_hover_text("Make the camera frame on screen this marker's picture")
            .clicked()
            && let Err(e) = state.use_current_frame(id, now)
        {
            state.notify(NoticeLevel::Error, format!("picture not changed: {e}"));
        }
    });
    show
}

/// The marker's picture, fitted to the panel's width (uploaded once per picture).
fn picture_ui(ui: &mut Ui, mu: &mut MarkersUi, id: MarkerId, p: &Picture) {
    let key = (id, p.jpeg.len(), p.time.to_bits());
    let fresh = !matches!(&mu.picture, Some((i, n, t, _)) if (*i, *n, *t) == key);
    if fresh {
        mu.picture = None;
        match crate::mapping::camera::decode("jpeg", &p.jpeg) {
            Ok((w, h, rgba)) => {
                let image =
                    egui::ColorImage::from_rgba_unmultiplied([w as usize, h as usize], &rgba);
                let tex =
                    ui.ctx()
                        .load_texture("marker-picture", image, egui::TextureOptions::LINEAR);
                mu.picture = Some((key.0, key.1, key.2, tex));
            }
            Err(e) => {
                ui.label(
                    RichText::new(format!("picture cannot be shown: {e}"))
                        .color(Color32::from_rgb(255, 170, 60)),
                );
            }
        }
    }
    if let Some((_, _, _, tex)) = &mu.picture {
        let size = tex.size_vec2();
        let w = ui.available_width().clamp(40.0, 260.0);
        let h = w * size.y / size.x.max(1.0);
        let r = ui.add(egui::Image::new((tex.id(), egui::vec2(w, h))));
        r.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Image, true, PICTURE_LABEL));
        r.on_hover_text(format!("{}×{} px from {}", p.width, p.height, p.source));
    }
}

/// Label of the victim's condition picker.
pub const STATUS_LABEL: &str = "Status";
/// Label of the victim's number of persons.
pub const PERSONS_LABEL: &str = "Persons";
/// What the status picker shows while the operator has not set one.
pub const STATUS_NOT_SET: &str = "not set";

/// A victim's condition and how many persons the marker stands for: what a rescuer needs first
/// (the review before handover asks for the status when it is not set).
fn victim_condition_ui(ui: &mut Ui, state: &mut AppState, m: &Marker, now: DateTime<Utc>) {
    let id = m.id;
    let mut status = m.status;
    egui::ComboBox::from_label(STATUS_LABEL)
        .selected_text(status.map_or(STATUS_NOT_SET, VictimStatus::label))
        .show_ui(ui, |ui| {
            ui.selectable_value(&mut status, None, STATUS_NOT_SET);
            for s in VictimStatus::ALL {
                ui.selectable_value(&mut status, Some(s), s.label());
            }
        });
    if status != m.status
        && let Err(e) = state.set_victim_status(id, status, now)
    {
        state.notify(NoticeLevel::Error, format!("status not changed: {e}"));
    }
    ui.horizontal(|ui| {
        let label = ui.label(PERSONS_LABEL);
        let mut persons = m.person_count();
        let r = ui
            .add(egui::DragValue::new(&mut persons).range(1..=MAX_PERSONS))
            .labelled_by(label.id);
        if r.changed()
            && persons != m.person_count()
            && let Err(e) = state.set_persons(id, persons, now)
        {
            state.notify(NoticeLevel::Error, format!("persons not changed: {e}"));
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
            for k in FeatureKind::CHOICES {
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
