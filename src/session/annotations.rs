//! The operator's annotations: numbered victim markers and labelled feature markers, each with a
//! note, anchored in the map frame. Plain state with undo/redo; no GUI types in here.
//!
//! Every change goes through [`Annotations::apply`] with an [`Edit`], so undo/redo covers all of
//! them. Victim numbers count up and are never reused, not even after a delete or an undo.
//! Consecutive note edits of the same marker merge into one undo step, so undo does not go back one
//! keystroke at a time.

use chrono::{DateTime, Utc};
use serde::{Deserialize, Serialize};

use crate::mapping::geometry::Pose2;

/// Stable identity of a marker (not its victim number).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct MarkerId(pub u64);

/// What a feature marker marks. The kinds follow what search teams mark on a building (INSARAG /
/// FEMA structure and hazard marking): ways in and out, hazards by type, the structure's state.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureKind {
    /// A hazard of no more specific kind (unstable structure, debris...).
    Hazard,
    /// Stairs.
    Stairs,
    /// A blocked passage.
    Blocked,
    /// A way in or out of the building; routes to the victims start at the entries.
    Entry,
    /// Fire or smoke.
    Fire,
    /// Gas (smell, leak, CO₂...).
    Gas,
    /// Water (flooding, burst pipe).
    Water,
    /// Electrical hazard (live cables).
    Electrical,
    /// Collapsed structure.
    Collapse,
    /// Anything else, with the operator's label.
    Other(String),
}

impl FeatureKind {
    /// Every kind the operator picks from, in menu order (`Other` with an empty label last).
    pub const CHOICES: [FeatureKind; 9] = [
        FeatureKind::Entry,
        FeatureKind::Hazard,
        FeatureKind::Fire,
        FeatureKind::Gas,
        FeatureKind::Water,
        FeatureKind::Electrical,
        FeatureKind::Collapse,
        FeatureKind::Stairs,
        FeatureKind::Blocked,
    ];

    /// Short human label.
    pub fn label(&self) -> &str {
        match self {
            FeatureKind::Hazard => "Hazard",
            FeatureKind::Stairs => "Stairs",
            FeatureKind::Blocked => "Blocked",
            FeatureKind::Entry => "Entry / exit",
            FeatureKind::Fire => "Fire",
            FeatureKind::Gas => "Gas",
            FeatureKind::Water => "Water",
            FeatureKind::Electrical => "Electrical",
            FeatureKind::Collapse => "Collapse",
            FeatureKind::Other(s) => s,
        }
    }
}

/// A victim's condition as the search team reports it (the INSARAG victim marking's "L" and "D",
/// split by whether the person responds).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VictimStatus {
    /// Alive and responds (voice, movement).
    AliveResponsive,
    /// Alive, does not respond.
    AliveUnresponsive,
    /// Deceased.
    Deceased,
    /// The operator looked and cannot tell (distinct from "not set yet").
    Unknown,
}

impl VictimStatus {
    /// Every status, in menu order.
    pub const ALL: [VictimStatus; 4] = [
        VictimStatus::AliveResponsive,
        VictimStatus::AliveUnresponsive,
        VictimStatus::Deceased,
        VictimStatus::Unknown,
    ];

    /// Human label, e.g. "alive, responsive".
    pub fn label(self) -> &'static str {
        match self {
            VictimStatus::AliveResponsive => "alive, responsive",
            VictimStatus::AliveUnresponsive => "alive, unresponsive",
            VictimStatus::Deceased => "deceased",
            VictimStatus::Unknown => "unknown",
        }
    }
}

/// Most persons one victim marker may stand for (a typo of 1000 is not a victim count).
pub const MAX_PERSONS: u32 = 999;

/// Victim or feature.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "type")]
pub enum MarkerKind {
    /// A victim with its number (1, 2, 3, ...).
    Victim {
        /// Victim number, never reused.
        number: u32,
    },
    /// A feature.
    Feature {
        /// What it is.
        feature: FeatureKind,
    },
}

/// Largest picture kept on a marker (a thumbnail, not a photo archive: the recording has the
/// frames at full quality).
pub const MAX_PICTURE_BYTES: usize = 64 * 1024;

/// The camera frame a marker was dropped on: a JPEG thumbnail with where and when it was taken.
#[derive(Clone, PartialEq, Serialize, Deserialize)]
pub struct Picture {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Robot time of the frame, seconds (same clock as [`Evidence::time`]).
    pub time: f64,
    /// Where the frame came from: `rescue/<id>/camera`, a ROS topic.
    #[serde(default)]
    pub source: String,
    /// The JPEG, base64 in the session file (at most [`MAX_PICTURE_BYTES`]).
    #[serde(with = "base64_bytes")]
    pub jpeg: Vec<u8>,
}

impl std::fmt::Debug for Picture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Picture")
            .field("width", &self.width)
            .field("height", &self.height)
            .field("time", &self.time)
            .field("source", &self.source)
            .field("jpeg_bytes", &self.jpeg.len())
            .finish()
    }
}

/// What the station knew when a marker was dropped: the moment on the robot's timeline, the
/// robot's pose, the recording the moment is in, and the camera frame. Every field may be missing
/// (a session from before evidence, a robot without a camera, a station not recording).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Evidence {
    /// Time on the robot's timeline, seconds: its clock (Unix time for live robots) or the log's
    /// time during a replay.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time: Option<f64>,
    /// Seconds from the start of [`Evidence::recording`] to [`Evidence::time`] ("Seen at
    /// 00:12:31"): where the replay of the recording shows this moment.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offset_s: Option<f64>,
    /// The robot's (sensor) pose in its map frame at that time.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<Pose2>,
    /// The flight recording, MCAP recording or log the moment belongs to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recording: Option<String>,
    /// The latest camera frame when it was at most 2 s old.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub picture: Option<Picture>,
}

impl Evidence {
    /// True when nothing is known.
    pub fn is_empty(&self) -> bool {
        self == &Evidence::default()
    }

    /// Drops what makes no sense (non-finite numbers, a picture that is no JPEG or too large);
    /// returns what was dropped, for a warning.
    fn repair(&mut self) -> Vec<&'static str> {
        let mut dropped = Vec::new();
        if self.time.is_some_and(|t| !t.is_finite()) {
            self.time = None;
            dropped.push("time");
        }
        if self.offset_s.is_some_and(|t| !t.is_finite()) {
            self.offset_s = None;
            dropped.push("offset_s");
        }
        if self.pose.is_some_and(|p| !p.is_finite()) {
            self.pose = None;
            dropped.push("pose");
        }
        let bad_picture = self.picture.as_ref().is_some_and(|p| {
            !p.jpeg.starts_with(&[0xff, 0xd8])
                || p.jpeg.len() > 4 * MAX_PICTURE_BYTES
                || !p.time.is_finite()
        });
        if bad_picture {
            self.picture = None;
            dropped.push("picture");
        }
        dropped
    }
}

/// Bytes as standard base64 (padded) in JSON.
mod base64_bytes {
    use base64::Engine;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(bytes: &[u8], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&base64::engine::general_purpose::STANDARD.encode(bytes))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
        let text = String::deserialize(d)?;
        base64::engine::general_purpose::STANDARD
            .decode(text.trim())
            .map_err(serde::de::Error::custom)
    }
}

/// One marker.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    /// Identity.
    pub id: MarkerId,
    /// Victim or feature.
    pub kind: MarkerKind,
    /// Map-frame x (m).
    pub x: f64,
    /// Map-frame y (m).
    pub y: f64,
    /// Free text, may be multi-line.
    pub note: String,
    /// When it was created.
    pub created: DateTime<Utc>,
    /// When it was last changed.
    pub edited: DateTime<Utc>,
    /// Robot the operator was watching when it was seen, if any.
    pub robot_id: Option<String>,
    /// The moment, pose, recording and camera frame it was seen in (absent in older sessions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evidence: Option<Evidence>,
    /// Victims: their condition; `None` until the operator sets it (the review before handover
    /// asks for it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub status: Option<VictimStatus>,
    /// Victims: how many persons the marker stands for; `None` (older files) reads as one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub persons: Option<u32>,
    /// Name of the robot's map layer the operator was looking at when placing it: a marker placed
    /// on one layer (say a robot's map before it restarted) may sit elsewhere on another.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layer: Option<String>,
}

impl Marker {
    /// "Victim 3" or "Hazard".
    pub fn title(&self) -> String {
        match &self.kind {
            MarkerKind::Victim { number } => format!("Victim {number}"),
            MarkerKind::Feature { feature } => feature.label().to_string(),
        }
    }

    /// Victim number, if a victim.
    pub fn victim_number(&self) -> Option<u32> {
        match self.kind {
            MarkerKind::Victim { number } => Some(number),
            MarkerKind::Feature { .. } => None,
        }
    }

    /// The feature kind, if a feature.
    pub fn feature(&self) -> Option<&FeatureKind> {
        match &self.kind {
            MarkerKind::Feature { feature } => Some(feature),
            MarkerKind::Victim { .. } => None,
        }
    }

    /// Persons a victim marker stands for (one unless the operator said otherwise); 0 for features.
    pub fn person_count(&self) -> u32 {
        match self.kind {
            MarkerKind::Victim { .. } => self.persons.unwrap_or(1),
            MarkerKind::Feature { .. } => 0,
        }
    }
}

/// A change to the annotations.
#[derive(Clone, Debug, PartialEq)]
pub enum Edit {
    /// Drop the next numbered victim at a map position.
    AddVictim {
        /// Map x.
        x: f64,
        /// Map y.
        y: f64,
        /// Robot watched.
        robot_id: Option<String>,
    },
    /// Drop a feature marker.
    AddFeature {
        /// What.
        feature: FeatureKind,
        /// Map x.
        x: f64,
        /// Map y.
        y: f64,
        /// Robot watched.
        robot_id: Option<String>,
    },
    /// Replace a marker's note.
    SetNote {
        /// Which marker.
        id: MarkerId,
        /// The new text.
        note: String,
    },
    /// Move a marker.
    Move {
        /// Which marker.
        id: MarkerId,
        /// New map x.
        x: f64,
        /// New map y.
        y: f64,
    },
    /// Change what a feature marker marks.
    SetFeature {
        /// Which marker.
        id: MarkerId,
        /// New kind.
        feature: FeatureKind,
    },
    /// Delete a marker.
    Delete {
        /// Which marker.
        id: MarkerId,
    },
    /// Replace a marker's evidence (`None` removes it), e.g. another camera frame as its picture.
    SetEvidence {
        /// Which marker.
        id: MarkerId,
        /// The new evidence.
        evidence: Option<Box<Evidence>>,
    },
    /// Set (or clear) a victim's status.
    SetVictimStatus {
        /// Which victim.
        id: MarkerId,
        /// The status; `None` = not set.
        status: Option<VictimStatus>,
    },
    /// Set how many persons a victim marker stands for (1..=[`MAX_PERSONS`]).
    SetPersons {
        /// Which victim.
        id: MarkerId,
        /// Number of persons.
        persons: u32,
    },
}

/// Why an edit was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EditError {
    /// No such marker.
    #[error("no marker with id {0}")]
    NoSuchMarker(u64),
    /// Position not finite.
    #[error("marker position must be finite, got ({0}, {1})")]
    BadPosition(f64, f64),
    /// SetFeature on a victim.
    #[error("marker {0} is a victim, not a feature")]
    NotAFeature(u64),
    /// Note too long to be a note.
    #[error("note of {0} characters exceeds the {MAX_NOTE_CHARS}-character limit")]
    NoteTooLong(usize),
    /// A victim's field set on a feature.
    #[error("marker {0} is a feature, not a victim")]
    NotAVictim(u64),
    /// A person count out of range.
    #[error("a victim marker stands for 1 to {MAX_PERSONS} persons, got {0}")]
    BadPersons(u32),
}

/// Longest note accepted (a paste of a whole document is a mistake, not a note).
pub const MAX_NOTE_CHARS: usize = 10_000;

/// How many undo steps are kept.
pub const UNDO_DEPTH: usize = 500;

#[derive(Clone, Debug, PartialEq)]
struct UndoStep {
    before: Vec<Marker>,
    /// Set for note edits, so the next note edit of the same marker merges into this step.
    note_of: Option<MarkerId>,
}

/// All markers of a session, with undo/redo.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Annotations {
    markers: Vec<Marker>,
    next_victim_number: u32,
    next_id: u64,
    #[serde(skip)]
    undo: Vec<UndoStep>,
    #[serde(skip)]
    redo: Vec<UndoStep>,
    #[serde(skip)]
    revision: u64,
}

impl Annotations {
    /// Empty.
    pub fn new() -> Self {
        Self::default()
    }

    /// All markers, in creation order.
    pub fn markers(&self) -> &[Marker] {
        &self.markers
    }

    /// Victims only, by number.
    pub fn victims(&self) -> Vec<&Marker> {
        let mut v: Vec<&Marker> = self
            .markers
            .iter()
            .filter(|m| m.victim_number().is_some())
            .collect();
        v.sort_by_key(|m| m.victim_number());
        v
    }

    /// Features only, in creation order.
    pub fn features(&self) -> Vec<&Marker> {
        self.markers
            .iter()
            .filter(|m| m.victim_number().is_none())
            .collect()
    }

    /// A marker by id.
    pub fn get(&self, id: MarkerId) -> Option<&Marker> {
        self.markers.iter().find(|m| m.id == id)
    }

    /// The number the next victim will get.
    pub fn next_victim_number(&self) -> u32 {
        self.next_victim_number.max(1)
    }

    /// Increases on every change (including undo/redo): lets autosave and views notice changes.
    pub fn revision(&self) -> u64 {
        self.revision
    }

    /// True if there is something to undo.
    pub fn can_undo(&self) -> bool {
        !self.undo.is_empty()
    }

    /// True if there is something to redo.
    pub fn can_redo(&self) -> bool {
        !self.redo.is_empty()
    }

    /// Applies an edit at time `now`. Returns the id of the marker concerned (new or edited).
    pub fn apply(&mut self, edit: Edit, now: DateTime<Utc>) -> Result<MarkerId, EditError> {
        self.apply_with(edit, now, true)
    }

    /// Applies an edit as part of the previous change: it gets no undo step of its own, so one
    /// undo takes back both (the evidence attached to a marker just dropped, say).
    pub fn amend(&mut self, edit: Edit, now: DateTime<Utc>) -> Result<MarkerId, EditError> {
        self.apply_with(edit, now, false)
    }

    fn apply_with(
        &mut self,
        edit: Edit,
        now: DateTime<Utc>,
        new_step: bool,
    ) -> Result<MarkerId, EditError> {
        let before = self.markers.clone();
        let mut note_of = None;
        let id = match edit {
            Edit::AddVictim { x, y, robot_id } => {
                check_pos(x, y)?;
                let number = self.next_victim_number();
                self.next_victim_number = number + 1;
                self.push(MarkerKind::Victim { number }, x, y, robot_id, now)
            }
            Edit::AddFeature {
                feature,
                x,
                y,
                robot_id,
            } => {
                check_pos(x, y)?;
                self.push(MarkerKind::Feature { feature }, x, y, robot_id, now)
            }
            Edit::SetNote { id, note } => {
                let chars = note.chars().count();
                if chars > MAX_NOTE_CHARS {
                    return Err(EditError::NoteTooLong(chars));
                }
                let m = self.marker_mut(id)?;
                if m.note == note {
                    return Ok(id);
                }
                m.note = note;
                m.edited = now;
                note_of = Some(id);
                id
            }
            Edit::Move { id, x, y } => {
                check_pos(x, y)?;
                let m = self.marker_mut(id)?;
                m.x = x;
                m.y = y;
                m.edited = now;
                id
            }
            Edit::SetFeature { id, feature } => {
                let m = self.marker_mut(id)?;
                match &mut m.kind {
                    MarkerKind::Feature { feature: f } => *f = feature,
                    MarkerKind::Victim { .. } => return Err(EditError::NotAFeature(id.0)),
                }
                m.edited = now;
                id
            }
            Edit::Delete { id } => {
                let k = self
                    .markers
                    .iter()
                    .position(|m| m.id == id)
                    .ok_or(EditError::NoSuchMarker(id.0))?;
                self.markers.remove(k);
                id
            }
            Edit::SetEvidence { id, evidence } => {
                let m = self.marker_mut(id)?;
                let evidence = evidence.map(|e| *e).filter(|e| !e.is_empty());
                if m.evidence == evidence {
                    return Ok(id);
                }
                m.evidence = evidence;
                m.edited = now;
                id
            }
            Edit::SetVictimStatus { id, status } => {
                let m = self.victim_mut(id)?;
                if m.status == status {
                    return Ok(id);
                }
                m.status = status;
                m.edited = now;
                id
            }
            Edit::SetPersons { id, persons } => {
                if !(1..=MAX_PERSONS).contains(&persons) {
                    return Err(EditError::BadPersons(persons));
                }
                let m = self.victim_mut(id)?;
                if m.persons == Some(persons) {
                    return Ok(id);
                }
                m.persons = Some(persons);
                m.edited = now;
                id
            }
        };
        let merge = !new_step
            || (note_of.is_some()
                && self.undo.last().is_some_and(|s| s.note_of == note_of)
                && self.redo.is_empty());
        if !merge {
            self.undo.push(UndoStep { before, note_of });
            if self.undo.len() > UNDO_DEPTH {
                self.undo.remove(0);
            }
        }
        self.redo.clear();
        self.revision += 1;
        Ok(id)
    }

    /// Ends note-edit merging (call when the operator leaves a note field), so the next note edit
    /// is its own undo step.
    pub fn seal_note_edit(&mut self) {
        if let Some(s) = self.undo.last_mut() {
            s.note_of = None;
        }
    }

    /// Undoes the last change. Returns false if there was none.
    pub fn undo(&mut self) -> bool {
        let Some(step) = self.undo.pop() else {
            return false;
        };
        let now = std::mem::replace(&mut self.markers, step.before);
        self.redo.push(UndoStep {
            before: now,
            note_of: None,
        });
        self.revision += 1;
        true
    }

    /// Redoes the last undone change. Returns false if there was none.
    pub fn redo(&mut self) -> bool {
        let Some(step) = self.redo.pop() else {
            return false;
        };
        let now = std::mem::replace(&mut self.markers, step.before);
        self.undo.push(UndoStep {
            before: now,
            note_of: None,
        });
        self.revision += 1;
        true
    }

    /// The marker nearest to a map point within `radius_m`, if any.
    pub fn hit_test(&self, x: f64, y: f64, radius_m: f64) -> Option<MarkerId> {
        self.markers
            .iter()
            .map(|m| (m.id, (m.x - x).hypot(m.y - y)))
            .filter(|&(_, d)| d <= radius_m)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(id, _)| id)
    }

    /// Checks a deserialised set (from a session file) and repairs the counters so numbers and ids
    /// stay unique. Returns a description of each problem found.
    pub fn validate_loaded(&mut self) -> Vec<String> {
        let mut problems = Vec::new();
        self.markers.retain(|m| {
            let ok = m.x.is_finite() && m.y.is_finite();
            if !ok {
                problems.push(format!(
                    "marker {} has a non-finite position and was dropped",
                    m.id.0
                ));
            }
            ok
        });
        for m in &mut self.markers {
            let victim = matches!(m.kind, MarkerKind::Victim { .. });
            match m.persons {
                Some(n) if victim && !(1..=MAX_PERSONS).contains(&n) => {
                    problems.push(format!(
                        "marker {} stands for {n} persons (1 to {MAX_PERSONS}); set to 1",
                        m.id.0
                    ));
                    m.persons = Some(1);
                }
                Some(_) if !victim => m.persons = None,
                _ => {}
            }
            if !victim {
                m.status = None;
            }
        }
        let max_id = self.markers.iter().map(|m| m.id.0).max().unwrap_or(0);
        if self.next_id <= max_id {
            self.next_id = max_id + 1;
        }
        let max_num = self
            .markers
            .iter()
            .filter_map(|m| m.victim_number())
            .max()
            .unwrap_or(0);
        if self.next_victim_number <= max_num {
            self.next_victim_number = max_num + 1;
        }
        for m in &mut self.markers {
            if let Some(e) = &mut m.evidence {
                let dropped = e.repair();
                if !dropped.is_empty() {
                    problems.push(format!(
                        "marker {}: evidence {} made no sense and was dropped",
                        m.id.0,
                        dropped.join(", ")
                    ));
                }
            }
        }
        let mut seen = std::collections::HashSet::new();
        for m in &mut self.markers {
            if !seen.insert(m.id) {
                problems.push(format!("duplicate marker id {}; renumbered", m.id.0));
                m.id = MarkerId(self.next_id);
                self.next_id += 1;
            }
        }
        problems
    }

    fn push(
        &mut self,
        kind: MarkerKind,
        x: f64,
        y: f64,
        robot_id: Option<String>,
        now: DateTime<Utc>,
    ) -> MarkerId {
        self.next_id = self.next_id.max(1);
        let id = MarkerId(self.next_id);
        self.next_id += 1;
        let persons = matches!(kind, MarkerKind::Victim { .. }).then_some(1);
        self.markers.push(Marker {
            id,
            kind,
            x,
            y,
            note: String::new(),
            created: now,
            edited: now,
            robot_id,
            evidence: None,
            status: None,
            persons,
            layer: None,
        });
        id
    }

    fn marker_mut(&mut self, id: MarkerId) -> Result<&mut Marker, EditError> {
        self.markers
            .iter_mut()
            .find(|m| m.id == id)
            .ok_or(EditError::NoSuchMarker(id.0))
    }

    fn victim_mut(&mut self, id: MarkerId) -> Result<&mut Marker, EditError> {
        let m = self.marker_mut(id)?;
        match m.kind {
            MarkerKind::Victim { .. } => Ok(m),
            MarkerKind::Feature { .. } => Err(EditError::NotAVictim(id.0)),
        }
    }

    /// Records the map layer a marker was just placed on. Part of placing it, not an undo step of
    /// its own: undoing the placement removes the marker, and redo brings it back with its layer.
    pub fn tag_layer(&mut self, id: MarkerId, layer: Option<String>) {
        if let Ok(m) = self.marker_mut(id)
            && m.layer != layer
        {
            m.layer = layer;
            self.revision += 1;
        }
    }
}

fn check_pos(x: f64, y: f64) -> Result<(), EditError> {
    if x.is_finite() && y.is_finite() {
        Ok(())
    } else {
        Err(EditError::BadPosition(x, y))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(s: i64) -> DateTime<Utc> {
        DateTime::from_timestamp(1_700_000_000 + s, 0).unwrap()
    }

    fn victim(a: &mut Annotations, x: f64) -> MarkerId {
        a.apply(
            Edit::AddVictim {
                x,
                y: 0.0,
                robot_id: Some("r1".into()),
            },
            t(0),
        )
        .unwrap()
    }

    #[test]
    fn victims_are_numbered_and_numbers_never_reused() {
        let mut a = Annotations::new();
        let v1 = victim(&mut a, 1.0);
        let v2 = victim(&mut a, 2.0);
        a.apply(Edit::Delete { id: v2 }, t(1)).unwrap();
        let v3 = victim(&mut a, 3.0);
        assert_eq!(a.get(v1).unwrap().victim_number(), Some(1));
        assert_eq!(a.get(v3).unwrap().victim_number(), Some(3));
        // Undoing the add of victim 3 does not hand out 3 again.
        a.undo();
        let v4 = victim(&mut a, 4.0);
        assert_eq!(a.get(v4).unwrap().victim_number(), Some(4));
        assert_eq!(a.get(v4).unwrap().title(), "Victim 4");
    }

    #[test]
    fn every_change_undoes_and_redoes() {
        let mut a = Annotations::new();
        let v = victim(&mut a, 1.0);
        let f = a
            .apply(
                Edit::AddFeature {
                    feature: FeatureKind::Stairs,
                    x: 5.0,
                    y: 5.0,
                    robot_id: None,
                },
                t(1),
            )
            .unwrap();
        a.apply(
            Edit::Move {
                id: v,
                x: 2.0,
                y: 3.0,
            },
            t(2),
        )
        .unwrap();
        a.apply(
            Edit::SetFeature {
                id: f,
                feature: FeatureKind::Other("gas smell".into()),
            },
            t(3),
        )
        .unwrap();
        a.apply(Edit::Delete { id: f }, t(4)).unwrap();
        let states: Vec<usize> = vec![1, 2, 2, 2, 1];
        for expect in states.iter().rev() {
            assert_eq!(a.markers().len(), *expect);
            assert!(a.undo());
        }
        assert!(a.markers().is_empty());
        assert!(!a.undo());
        for _ in 0..5 {
            assert!(a.redo());
        }
        assert_eq!(a.get(v).map(|m| (m.x, m.y)), Some((2.0, 3.0)));
        assert!(a.get(f).is_none());
        assert!(!a.redo());
    }

    #[test]
    fn typing_a_note_is_one_undo_step() {
        let mut a = Annotations::new();
        let v = victim(&mut a, 1.0);
        for s in ["c", "co", "con", "conscious"] {
            a.apply(
                Edit::SetNote {
                    id: v,
                    note: s.into(),
                },
                t(5),
            )
            .unwrap();
        }
        assert_eq!(a.get(v).unwrap().note, "conscious");
        assert_eq!(a.get(v).unwrap().edited, t(5));
        a.undo();
        assert_eq!(a.get(v).unwrap().note, "");
        a.redo();
        a.seal_note_edit();
        a.apply(
            Edit::SetNote {
                id: v,
                note: "conscious\nleg trapped".into(),
            },
            t(6),
        )
        .unwrap();
        a.undo();
        assert_eq!(a.get(v).unwrap().note, "conscious");
    }

    #[test]
    fn bad_edits_are_refused_and_change_nothing() {
        let mut a = Annotations::new();
        let v = victim(&mut a, 1.0);
        let before = a.markers().to_vec();
        assert!(matches!(
            a.apply(
                Edit::AddVictim {
                    x: f64::NAN,
                    y: 0.0,
                    robot_id: None
                },
                t(1)
            ),
            Err(EditError::BadPosition(..))
        ));
        assert!(
            a.apply(
                Edit::Move {
                    id: MarkerId(99),
                    x: 0.0,
                    y: 0.0
                },
                t(1)
            )
            .is_err()
        );
        assert!(
            a.apply(
                Edit::SetFeature {
                    id: v,
                    feature: FeatureKind::Hazard
                },
                t(1)
            )
            .is_err()
        );
        assert!(
            a.apply(
                Edit::SetNote {
                    id: v,
                    note: "x".repeat(MAX_NOTE_CHARS + 1)
                },
                t(1)
            )
            .is_err()
        );
        assert_eq!(a.markers(), &before[..]);
        assert_eq!(a.next_victim_number(), 2);
    }

    fn evidence() -> Evidence {
        Evidence {
            time: Some(1_765_000_123.5),
            offset_s: Some(12.5),
            pose: Some(Pose2::new(1.0, 2.0, 0.5)),
            recording: Some("/data/recordings/run_20261203-141502.mcap".into()),
            picture: Some(Picture {
                width: 320,
                height: 240,
                time: 1_765_000_123.2,
                source: "rescue/r1/camera".into(),
                jpeg: vec![0xff, 0xd8, 1, 2, 3, 0xff, 0xd9],
            }),
        }
    }

    #[test]
    fn evidence_is_amended_into_the_drop_and_replaced_as_its_own_step() {
        let mut a = Annotations::new();
        let v = victim(&mut a, 1.0);
        a.amend(
            Edit::SetEvidence {
                id: v,
                evidence: Some(Box::new(evidence())),
            },
            t(0),
        )
        .unwrap();
        assert_eq!(a.get(v).unwrap().evidence, Some(evidence()));
        // Replacing the picture is undoable on its own.
        let mut other = evidence();
        if let Some(p) = &mut other.picture {
            p.jpeg = vec![0xff, 0xd8, 9, 0xff, 0xd9];
        }
        a.apply(
            Edit::SetEvidence {
                id: v,
                evidence: Some(Box::new(other.clone())),
            },
            t(5),
        )
        .unwrap();
        assert_eq!(a.get(v).unwrap().evidence, Some(other));
        assert_eq!(a.get(v).unwrap().edited, t(5));
        a.undo();
        assert_eq!(a.get(v).unwrap().evidence, Some(evidence()));
        // One undo takes back the drop with its evidence.
        a.undo();
        assert!(a.markers().is_empty());
        assert!(!a.can_undo());
    }

    #[test]
    fn evidence_round_trips_in_json_and_old_markers_still_load() {
        let mut a = Annotations::new();
        let v = victim(&mut a, 1.0);
        a.amend(
            Edit::SetEvidence {
                id: v,
                evidence: Some(Box::new(evidence())),
            },
            t(0),
        )
        .unwrap();
        let json = serde_json::to_value(&a).unwrap();
        let e = &json["markers"][0]["evidence"];
        assert_eq!(e["time"].as_f64(), Some(1_765_000_123.5));
        assert_eq!(e["pose"]["x"].as_f64(), Some(1.0));
        assert_eq!(e["picture"]["jpeg"], "/9gBAgP/2Q==");
        let mut back: Annotations = serde_json::from_value(json).unwrap();
        assert!(back.validate_loaded().is_empty());
        assert_eq!(back.markers(), a.markers());
        // A marker written before evidence existed.
        let old = r#"{"markers":[{"id":1,"kind":{"type":"victim","number":1},"x":1.0,"y":2.0,
            "note":"n","created":"2025-01-01T00:00:00Z","edited":"2025-01-01T00:00:00Z",
            "robot_id":"r1"}],"next_victim_number":2,"next_id":2}"#;
        let mut old: Annotations = serde_json::from_str(old).unwrap();
        assert!(old.validate_loaded().is_empty());
        assert_eq!(old.markers()[0].evidence, None);
        let out = serde_json::to_value(&old).unwrap();
        assert!(
            out["markers"][0].get("evidence").is_none(),
            "nothing added to old markers"
        );
        // Nonsense evidence is dropped field by field with a warning.
        let mut bad = a.clone();
        let mut m = bad.markers[0].clone();
        if let Some(e) = &mut m.evidence {
            e.pose = Some(Pose2::new(f64::NAN, 0.0, 0.0));
            if let Some(p) = &mut e.picture {
                p.jpeg = b"not a jpeg".to_vec();
            }
        }
        bad.markers[0] = m;
        let problems = bad.validate_loaded();
        assert!(
            problems.len() == 1 && problems[0].contains("pose, picture"),
            "{problems:?}"
        );
        let e = bad.markers()[0].evidence.clone().unwrap();
        assert!(e.pose.is_none() && e.picture.is_none() && e.time.is_some());
    }

    #[test]
    fn victim_status_and_persons_undo_and_refuse_features() {
        let mut a = Annotations::new();
        let v = victim(&mut a, 1.0);
        assert_eq!(
            a.get(v).unwrap().status,
            None,
            "not set until the operator says"
        );
        assert_eq!(a.get(v).unwrap().person_count(), 1);
        a.apply(
            Edit::SetVictimStatus {
                id: v,
                status: Some(VictimStatus::AliveUnresponsive),
            },
            t(1),
        )
        .unwrap();
        a.apply(Edit::SetPersons { id: v, persons: 3 }, t(2))
            .unwrap();
        assert_eq!(a.get(v).unwrap().person_count(), 3);
        assert_eq!(a.get(v).unwrap().edited, t(2));
        assert!(a.undo());
        assert_eq!(a.get(v).unwrap().person_count(), 1);
        assert!(a.undo());
        assert_eq!(a.get(v).unwrap().status, None);
        assert!(a.redo());
        assert_eq!(
            a.get(v).unwrap().status,
            Some(VictimStatus::AliveUnresponsive)
        );
        let f = a
            .apply(
                Edit::AddFeature {
                    feature: FeatureKind::Gas,
                    x: 0.0,
                    y: 0.0,
                    robot_id: None,
                },
                t(3),
            )
            .unwrap();
        assert_eq!(
            a.apply(
                Edit::SetVictimStatus {
                    id: f,
                    status: Some(VictimStatus::Deceased)
                },
                t(4)
            ),
            Err(EditError::NotAVictim(f.0))
        );
        assert_eq!(
            a.apply(Edit::SetPersons { id: v, persons: 0 }, t(4)),
            Err(EditError::BadPersons(0))
        );
        assert_eq!(
            a.apply(
                Edit::SetPersons {
                    id: v,
                    persons: 5000
                },
                t(4)
            ),
            Err(EditError::BadPersons(5000))
        );
        assert_eq!(a.get(f).unwrap().person_count(), 0);
        // The layer tag rides along with the placement: one undo removes the marker with it.
        a.tag_layer(f, Some("onboard (epoch 2)".into()));
        assert_eq!(
            a.get(f).unwrap().layer.as_deref(),
            Some("onboard (epoch 2)")
        );
        assert!(a.undo());
        assert!(a.get(f).is_none());
        assert!(a.redo());
        assert_eq!(
            a.get(f).unwrap().layer.as_deref(),
            Some("onboard (epoch 2)")
        );
    }

    #[test]
    fn markers_written_before_status_and_kinds_existed_still_load() {
        // Exactly what the station wrote before victim status, persons, layers and the new feature
        // kinds (docs/FORMATS.md of that time).
        let old = r#"{
            "markers": [
                {"id": 1, "kind": {"type": "victim", "number": 1}, "x": 1.5, "y": -2.0,
                 "note": "conscious", "created": "2026-05-01T14:03:22Z",
                 "edited": "2026-05-01T14:04:00Z", "robot_id": "sim1"},
                {"id": 2, "kind": {"type": "feature", "feature": "hazard"}, "x": 3.0, "y": 1.0,
                 "note": "", "created": "2026-05-01T14:05:00Z",
                 "edited": "2026-05-01T14:05:00Z", "robot_id": null},
                {"id": 3, "kind": {"type": "feature", "feature": {"other": "gas smell"}},
                 "x": 0.0, "y": 0.0, "note": "", "created": "2026-05-01T14:06:00Z",
                 "edited": "2026-05-01T14:06:00Z", "robot_id": null}
            ],
            "next_victim_number": 2,
            "next_id": 4
        }"#;
        let mut a: Annotations = serde_json::from_str(old).unwrap();
        assert!(a.validate_loaded().is_empty());
        let v = &a.markers()[0];
        assert_eq!(
            (v.status, v.person_count(), v.layer.as_deref()),
            (None, 1, None)
        );
        assert_eq!(a.markers()[1].feature(), Some(&FeatureKind::Hazard));
        assert_eq!(
            a.markers()[2].feature(),
            Some(&FeatureKind::Other("gas smell".into()))
        );
        // New kinds and fields are written so JSON tools can read them.
        let mut b = Annotations::new();
        let e = b
            .apply(
                Edit::AddFeature {
                    feature: FeatureKind::Entry,
                    x: 0.0,
                    y: 0.0,
                    robot_id: None,
                },
                t(0),
            )
            .unwrap();
        let w = victim(&mut b, 2.0);
        b.apply(
            Edit::SetVictimStatus {
                id: w,
                status: Some(VictimStatus::AliveResponsive),
            },
            t(1),
        )
        .unwrap();
        let json: serde_json::Value = serde_json::to_value(&b).unwrap();
        assert_eq!(json["markers"][0]["kind"]["feature"], "entry");
        assert!(json["markers"][0].get("persons").is_none());
        assert_eq!(json["markers"][1]["status"], "alive_responsive");
        assert_eq!(json["markers"][1]["persons"], 1);
        assert_eq!(b.get(e).unwrap().title(), "Entry / exit");
    }

    #[test]
    fn hit_test_and_loaded_repair() {
        let mut a = Annotations::new();
        let v = victim(&mut a, 1.0);
        victim(&mut a, 5.0);
        assert_eq!(a.hit_test(1.1, 0.1, 0.3), Some(v));
        assert_eq!(a.hit_test(3.0, 0.0, 0.3), None);
        let json = serde_json::to_string(&a).unwrap();
        let mut b: Annotations = serde_json::from_str(&json).unwrap();
        assert!(b.validate_loaded().is_empty());
        assert_eq!(b.markers(), a.markers());
        let n = victim(&mut b, 9.0);
        assert_eq!(b.get(n).unwrap().victim_number(), Some(3));
    }
}
