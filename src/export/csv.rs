//! The RoboCup Rescue victims CSV, in the layout hector_geotiff's victim plugin writes beside the
//! GeoTIFF (`<base>_victims.csv`; hector_worldmodel_geotiff_plugins, tu-darmstadt-ros-pkg): a header
//! block of quoted lines — `"victims"`, `"1.0"`, team, country, date, time, mission, each line left
//! out when empty — a blank line, then `id,time,name,x,y,z`, one row per victim.
//!
//! Our rows: `id` = the victim number printed on the maps; `time` = when it was seen on the
//! robot's clock (`HH:MM:SS` UTC; the time into the recording for a robot whose clock is no Unix
//! time), or when the operator marked it for markers without evidence; `name` = the note on one line (line breaks become ` / `), or `victim_<n>` when
//! there is none, quoted per RFC 4180 when needed; `x`, `y` = map-frame metres (the frame of the
//! GeoTIFF's world file); `z` = 0 (2-D map). The header date and time are the export's, in UTC.

use std::fmt::Write as _;
use std::path::Path;

use super::briefing::ExportModel;
use super::{ExportError, write_file};

/// Format version line hector writes.
pub const VICTIMS_CSV_VERSION: &str = "1.0";

/// Quotes a header value the way hector does (always quoted; embedded quotes doubled).
fn header_line(out: &mut String, value: &str) {
    let v = one_line(value).replace('"', "\"\"");
    let _ = writeln!(out, "\"{v}\"");
}

/// Collapses line breaks so a value stays on one CSV line.
fn one_line(s: &str) -> String {
    let parts: Vec<&str> = s.lines().map(str::trim).filter(|l| !l.is_empty()).collect();
    parts.join(" / ")
}

/// A CSV field, quoted when it holds a comma, quote or line break (RFC 4180).
fn field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) || s.starts_with(' ') || s.ends_with(' ') {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The victims CSV as text.
pub fn victims_csv(model: &ExportModel) -> String {
    let mut out = String::new();
    header_line(&mut out, "victims");
    header_line(&mut out, VICTIMS_CSV_VERSION);
    let m = &model.mission;
    if !m.team.trim().is_empty() {
        header_line(&mut out, m.team.trim());
    }
    header_line(&mut out, &model.exported.format("%Y-%m-%d").to_string());
    header_line(&mut out, &model.exported.format("%H:%M:%S").to_string());
    if !m.name.trim().is_empty() {
        header_line(&mut out, m.name.trim());
    }
    out.push('\n');
    out.push_str("id,time,name,x,y,z\n");
    for v in &model.victims {
        let note = one_line(&v.note);
        let name = if note.is_empty() {
            format!("victim_{}", v.number)
        } else {
            note
        };
        let _ = writeln!(
            out,
            "{},{},{},{:.3},{:.3},{:.3}",
            v.number,
            v.seen_clock(),
            field(&name),
            v.x,
            v.y,
            0.0
        );
    }
    out
}

/// Writes the victims CSV.
pub fn write_victims_csv(model: &ExportModel, path: &Path) -> Result<(), ExportError> {
    write_file(path, victims_csv(model).as_bytes())
}

/// The routes CSV: `victim,reachable,length_m`, one row per victim by number; `reachable` is
/// `true` or `false`, `length_m` the route's length in metres (2 decimals), empty without a route.
/// Fails when the routes could not be planned at all (a row saying "false" would be a lie).
pub fn routes_csv(model: &ExportModel) -> Result<String, ExportError> {
    if let Some(note) = &model.route_note {
        return Err(ExportError::Invalid(note.clone()));
    }
    let mut out = String::from("victim,reachable,length_m\n");
    for v in &model.victims {
        let route = model
            .route_of(v.number)
            .and_then(|r| r.outcome.as_ref().ok());
        match route {
            Some(r) => {
                let _ = writeln!(out, "{},true,{:.2}", v.number, r.length_m);
            }
            None => {
                let _ = writeln!(out, "{},false,", v.number);
            }
        }
    }
    Ok(out)
}

/// Writes [`routes_csv`].
pub fn write_routes_csv(model: &ExportModel, path: &Path) -> Result<(), ExportError> {
    write_file(path, routes_csv(model)?.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::briefing::VictimEntry;
    use crate::mapping::grid::BeliefGrid;
    use crate::mapping::trajectory::Trajectory;
    use chrono::DateTime;

    #[test]
    fn layout_matches_the_league_file() {
        let t = DateTime::from_timestamp(1_760_000_000, 0).unwrap(); // 2025-10-09 08:53:20 UTC
        let mut m = ExportModel::from_map_run(
            BeliefGrid::new(0.25).unwrap(),
            250,
            &Trajectory::new(),
            "x",
            t,
        );
        m.mission.team = "Team \"Blue\"".into();
        m.mission.name = "Final 1".into();
        m.victims.push(VictimEntry {
            number: 1,
            x: 1.5,
            y: -2.25,
            found: t,
            note: "conscious, leg trapped\nunder table".into(),
            robot_id: None,
            seen: None,
            seen_offset_s: None,
            picture: None,
            ..VictimEntry::default()
        });
        m.victims.push(VictimEntry {
            number: 3,
            x: 0.0,
            y: 0.0,
            found: t,
            note: String::new(),
            robot_id: None,
            seen: None,
            seen_offset_s: None,
            picture: None,
            ..VictimEntry::default()
        });
        // Seen by a live robot (Unix clock) and in a replayed log (time into the recording).
        m.victims.push(VictimEntry {
            number: 4,
            x: 1.0,
            y: 1.0,
            found: t,
            note: "seen".into(),
            robot_id: None,
            seen: Some(1_760_000_000.0 - 3600.0 - 61.0),
            seen_offset_s: Some(30.0),
            picture: None,
            ..VictimEntry::default()
        });
        m.victims.push(VictimEntry {
            number: 5,
            x: 1.0,
            y: 1.0,
            found: t,
            note: "replayed".into(),
            robot_id: None,
            seen: Some(351.2),
            seen_offset_s: Some(751.4),
            picture: None,
            ..VictimEntry::default()
        });
        let csv = victims_csv(&m);
        let expected = "\"victims\"\n\"1.0\"\n\"Team \"\"Blue\"\"\"\n\"2025-10-09\"\n\"08:53:20\"\n\"Final 1\"\n\nid,time,name,x,y,z\n\
            1,08:53:20,\"conscious, leg trapped / under table\",1.500,-2.250,0.000\n\
            3,08:53:20,victim_3,0.000,0.000,0.000\n\
            4,07:52:19,seen,1.000,1.000,0.000\n\
            5,00:12:31,replayed,1.000,1.000,0.000\n";
        assert_eq!(csv, expected);
    }
}
