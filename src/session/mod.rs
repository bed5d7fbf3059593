//! The mission document: the operator's annotations ([`annotations`]), mission metadata, robots and
//! their map layers, saved as one JSON session file (format documented in docs/FORMATS.md so other
//! tools can read the victims), written atomically ([`fsutil`]).
//! May use: `mapping`.
//!
//! Map layers are stored tile by tile, each tile run-length encoded and base64'd, so a session with a
//! 2000×2000-cell map stays small enough to autosave.

pub mod annotations;
pub mod fsutil;

use std::path::{Path, PathBuf};

use base64::Engine;
use chrono::{DateTime, Utc};
use serde::{Deserialize, Serialize};

use crate::mapping::coverage::CoverageSnapshot;
use crate::mapping::geometry::Pose2;
use crate::mapping::grid::{BeliefGrid, GridDelta, TILE_CELLS, TileData, TileIndex};
use crate::mapping::trajectory::Trajectory;
use crate::session::annotations::Annotations;

/// The `format` field of every session file.
pub const SESSION_FORMAT: &str = "rescue-station-session";
/// The current session format version.
pub const SESSION_VERSION: u32 = 1;

/// Errors loading or saving sessions.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// File system trouble.
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// Not JSON, or not the expected shape (serde names line and column).
    #[error("{path}: not a valid session file")]
    Json {
        /// The file.
        path: PathBuf,
        /// The error.
        source: serde_json::Error,
    },
    /// Another kind of file, or a newer format.
    #[error("{path}: {what}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
}

/// Mission metadata shown in exports' title blocks.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Mission {
    /// Mission name, e.g. "Yellow arena run 2".
    pub name: String,
    /// The incident's identifier from incident command (e.g. "CA-2026-0412"), printed on every map
    /// page (NWCG's STANDL: title with incident id).
    pub incident_id: String,
    /// Operator's name.
    pub operator: String,
    /// When the mission started.
    pub started: Option<DateTime<Utc>>,
    /// Competition (for RoboCup file names), e.g. "RoboCup2026".
    pub competition: String,
    /// Team name.
    pub team: String,
    /// Where north is in the map frame, degrees counter-clockwise from the map's +x axis, when the
    /// compass reference is known (exports then draw a north arrow instead of the map axes).
    pub north_deg: Option<f64>,
}

/// Where a map layer came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum LayerSource {
    /// The robot's onboard mapper, one layer per robot epoch (restart).
    Onboard {
        /// The robot's epoch.
        epoch: u64,
    },
    /// The station's fallback mapper, fed from the robot's scans.
    Fallback,
    /// A ROS 2 `nav_msgs/OccupancyGrid`.
    Ros,
    /// A prior map (e.g. a nav2 floor plan) shown under the live map.
    Prior,
    /// Built from a recorded log.
    Log {
        /// The log file.
        path: String,
    },
}

/// One map layer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapLayer {
    /// Human name.
    pub name: String,
    /// Origin of the data.
    pub source: LayerSource,
    /// The belief bound the layer was built with (for shading).
    pub max_belief: i16,
    /// The grid.
    pub grid: EncodedGrid,
}

/// A robot seen in the session.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RobotRecord {
    /// Link id (`rescue/<id>/...`).
    pub id: String,
    /// Display name.
    pub name: String,
    /// True for the built-in simulated robot.
    pub simulated: bool,
    /// Map layers, oldest first.
    pub layers: Vec<MapLayer>,
    /// The robot's path.
    pub path: Trajectory,
    /// Start (entry) pose, if known.
    pub start: Option<Pose2>,
    /// `graph` runs: how far each pose of `path` may be off, one standard deviation of its
    /// position in metres relative to the start, as the pose graph believes it. Empty when no
    /// such account was kept; ignored unless it matches the path pose for pose.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub position_sigmas_m: Vec<f64>,
}

/// A whole session.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Session {
    /// Always [`SESSION_FORMAT`].
    pub format: String,
    /// Format version, [`SESSION_VERSION`].
    pub version: u32,
    /// Mission metadata.
    #[serde(default)]
    pub mission: Mission,
    /// The operator's markers.
    #[serde(default)]
    pub annotations: Annotations,
    /// Robots and their maps.
    #[serde(default)]
    pub robots: Vec<RobotRecord>,
    /// Prior maps under every robot's map.
    #[serde(default)]
    pub base_layers: Vec<MapLayer>,
    /// What each robot's scans observed, and when (the "last observed" overlay and the PDF's
    /// coverage page). Absent in files written before it existed.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub coverage: Vec<RobotCoverage>,
}

/// The coverage of one robot's scans, in its map frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotCoverage {
    /// The robot (`robots[].id`).
    pub robot_id: String,
    /// Last-observed time per metre square.
    pub coverage: CoverageSnapshot,
}

impl Default for Session {
    fn default() -> Self {
        Self {
            format: SESSION_FORMAT.into(),
            version: SESSION_VERSION,
            mission: Mission::default(),
            annotations: Annotations::default(),
            robots: Vec::new(),
            base_layers: Vec::new(),
            coverage: Vec::new(),
        }
    }
}

/// A loaded session and the problems that were repaired on the way (a corrupt layer is dropped
/// rather than losing the annotations with it).
#[derive(Debug)]
pub struct Loaded {
    /// The session.
    pub session: Session,
    /// One line per problem, naming where it was.
    pub warnings: Vec<String>,
}

impl Session {
    /// Serialises to pretty JSON.
    pub fn to_json(&self) -> String {
        // A Session holds only strings, numbers and maps with string keys: it always serialises.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Saves atomically (temp file, fsync, rename).
    pub fn save(&self, path: &Path) -> Result<(), SessionError> {
        crate::session::fsutil::write_atomic(path, self.to_json().as_bytes()).map_err(|source| {
            SessionError::Io {
                path: path.to_path_buf(),
                source,
            }
        })
    }

    /// Loads and validates a session file.
    pub fn load(path: &Path) -> Result<Loaded, SessionError> {
        let bytes = std::fs::read(path).map_err(|source| SessionError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json_bytes(&bytes, path)
    }

    /// Parses and validates session JSON; `path` is only used in messages.
    pub fn from_json_bytes(bytes: &[u8], path: &Path) -> Result<Loaded, SessionError> {
        let value: serde_json::Value =
            serde_json::from_slice(bytes).map_err(|source| SessionError::Json {
                path: path.to_path_buf(),
                source,
            })?;
        let format = value.get("format").and_then(|f| f.as_str()).unwrap_or("");
        if format != SESSION_FORMAT {
            return Err(SessionError::Format {
                path: path.to_path_buf(),
                what: format!(
                    "`format` is {format:?}, expected {SESSION_FORMAT:?}: not a Rescue Station session"
                ),
            });
        }
        let version = value.get("version").and_then(|v| v.as_u64()).unwrap_or(0);
        if version == 0 || version > u64::from(SESSION_VERSION) {
            return Err(SessionError::Format {
                path: path.to_path_buf(),
                what: format!(
                    "session format version {version} is not supported (this build reads 1..={SESSION_VERSION})"
                ),
            });
        }
        let mut session: Session =
            serde_json::from_value(value).map_err(|source| SessionError::Json {
                path: path.to_path_buf(),
                source,
            })?;
        let mut warnings: Vec<String> = session
            .annotations
            .validate_loaded()
            .into_iter()
            .map(|w| format!("annotations: {w}"))
            .collect();
        for (ri, robot) in session.robots.iter_mut().enumerate() {
            let place = format!("robots[{ri}] ({}).layers", robot.id);
            keep_decodable_layers(&mut robot.layers, &place, &mut warnings);
        }
        keep_decodable_layers(&mut session.base_layers, "base_layers", &mut warnings);
        session.coverage.retain(|rc| {
            match crate::mapping::coverage::Coverage::from_snapshot(&rc.coverage) {
                Ok((_, 0)) => true,
                Ok((_, dropped)) => {
                    warnings.push(format!(
                        "coverage of {}: {dropped} squares with a bad time were left out",
                        rc.robot_id
                    ));
                    true
                }
                Err(e) => {
                    warnings.push(format!("coverage of {}: {e}; dropped", rc.robot_id));
                    false
                }
            }
        });
        Ok(Loaded { session, warnings })
    }
}

/// Drops the layers whose grid does not decode, with a warning naming `place` and the layer, so a
/// corrupt map never costs the operator the rest of the session.
fn keep_decodable_layers(layers: &mut Vec<MapLayer>, place: &str, warnings: &mut Vec<String>) {
    let mut li = 0;
    layers.retain(|layer| {
        let ok = match layer.grid.decode() {
            Ok(_) => true,
            Err(e) => {
                warnings.push(format!(
                    "{place}[{li}] ({}): {e}; layer dropped",
                    layer.name
                ));
                false
            }
        };
        li += 1;
        ok
    });
}

/// A belief grid as stored in a session: tiles with run-length-encoded cells.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EncodedGrid {
    /// Metres per cell.
    pub resolution: f64,
    /// Grid version.
    pub version: u64,
    /// Tiles.
    pub tiles: Vec<EncodedTile>,
}

/// One tile: `rle` is base64 (standard alphabet, padded) of little-endian `(u16 count, i16 value)`
/// runs covering the 4096 cells row-major from the tile's lower-left cell.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EncodedTile {
    /// Tile column: cells `i ∈ [64·tx, 64·tx + 64)`.
    pub tx: i32,
    /// Tile row: cells `j ∈ [64·ty, 64·ty + 64)`.
    pub ty: i32,
    /// Change stamp.
    pub version: u64,
    /// Base64 run-length data.
    pub rle: String,
}

/// Why a stored grid cannot be decoded.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GridDecodeError {
    /// Base64 broken.
    #[error("tiles[{0}]: not base64")]
    Base64(usize),
    /// Runs do not cover exactly one tile.
    #[error("tiles[{index}]: runs cover {cells} cells, expected {TILE_CELLS}")]
    Runs {
        /// Tile position in the list.
        index: usize,
        /// Cells covered.
        cells: usize,
    },
    /// The grid itself refuses it.
    #[error(transparent)]
    Grid(#[from] crate::mapping::grid::GridError),
}

impl EncodedGrid {
    /// Encodes a grid.
    pub fn encode(grid: &BeliefGrid) -> Self {
        let snap = grid.snapshot();
        Self {
            resolution: snap.resolution,
            version: snap.to_version,
            tiles: snap
                .tiles
                .iter()
                .map(|t| EncodedTile {
                    tx: t.index.tx,
                    ty: t.index.ty,
                    version: t.version,
                    rle: base64::engine::general_purpose::STANDARD.encode(rle_encode(&t.cells)),
                })
                .collect(),
        }
    }

    /// Decodes into a grid, validating every tile.
    pub fn decode(&self) -> Result<BeliefGrid, GridDecodeError> {
        let mut tiles = Vec::with_capacity(self.tiles.len());
        for (k, t) in self.tiles.iter().enumerate() {
            let raw = base64::engine::general_purpose::STANDARD
                .decode(t.rle.as_bytes())
                .map_err(|_| GridDecodeError::Base64(k))?;
            let cells =
                rle_decode(&raw).map_err(|cells| GridDecodeError::Runs { index: k, cells })?;
            tiles.push(TileData {
                index: TileIndex { tx: t.tx, ty: t.ty },
                version: t.version,
                cells,
            });
        }
        let delta = GridDelta {
            from_version: 0,
            to_version: self.version,
            resolution: self.resolution,
            tiles,
        };
        Ok(BeliefGrid::from_snapshot(&delta)?)
    }
}

/// Run-length encodes cells as `(u16 count, i16 value)` little-endian pairs.
pub fn rle_encode(cells: &[i16]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut it = cells.iter().copied().peekable();
    while let Some(v) = it.next() {
        let mut n: u16 = 1;
        while n < u16::MAX && it.peek() == Some(&v) {
            it.next();
            n += 1;
        }
        out.extend_from_slice(&n.to_le_bytes());
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// Decodes [`rle_encode`] output into exactly one tile of cells; `Err(cells covered)` otherwise.
pub fn rle_decode(bytes: &[u8]) -> Result<Vec<i16>, usize> {
    let mut cells = Vec::with_capacity(TILE_CELLS);
    let chunks = bytes.chunks_exact(4);
    if !chunks.remainder().is_empty() {
        return Err(usize::MAX);
    }
    for ch in chunks {
        let n = usize::from(u16::from_le_bytes([ch[0], ch[1]]));
        let v = i16::from_le_bytes([ch[2], ch[3]]);
        if cells.len() + n > TILE_CELLS {
            return Err(cells.len() + n);
        }
        cells.resize(cells.len() + n, v);
    }
    if cells.len() == TILE_CELLS {
        Ok(cells)
    } else {
        Err(cells.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::grid::CellIndex;
    use crate::session::annotations::Edit;

    fn sample() -> Session {
        let mut s = Session::default();
        s.mission.name = "Yellow arena run 2".into();
        s.mission.operator = "Ana".into();
        let now = DateTime::from_timestamp(1_760_000_000, 0).unwrap();
        let v = s
            .annotations
            .apply(
                Edit::AddVictim {
                    x: 1.5,
                    y: -2.0,
                    robot_id: Some("sim1".into()),
                },
                now,
            )
            .unwrap();
        s.annotations
            .apply(
                Edit::SetNote {
                    id: v,
                    note: "conscious, leg trapped\nunder a table".into(),
                },
                now,
            )
            .unwrap();
        let mut g = BeliefGrid::new(0.25).unwrap();
        g.set(CellIndex::new(3, 4), 250);
        g.set(CellIndex::new(-70, 4), -120);
        let mut path = Trajectory::new();
        path.push(0.0, Pose2::new(0.0, 0.0, 0.0));
        path.push(1.0, Pose2::new(0.5, 0.0, 0.1));
        s.robots.push(RobotRecord {
            id: "sim1".into(),
            name: "Simulated robot".into(),
            simulated: true,
            layers: vec![MapLayer {
                name: "onboard".into(),
                source: LayerSource::Onboard { epoch: 7 },
                max_belief: 250,
                grid: EncodedGrid::encode(&g),
            }],
            path,
            start: Some(Pose2::default()),
            position_sigmas_m: Vec::new(),
        });
        s
    }

    #[test]
    fn save_load_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.json");
        let s = sample();
        s.save(&p).unwrap();
        let l = Session::load(&p).unwrap();
        assert!(l.warnings.is_empty(), "{:?}", l.warnings);
        assert_eq!(l.session.annotations.markers(), s.annotations.markers());
        assert_eq!(l.session.robots, s.robots);
        let g = l.session.robots[0].layers[0].grid.decode().unwrap();
        assert_eq!(g.get(CellIndex::new(3, 4)), 250);
        assert_eq!(g.get(CellIndex::new(-70, 4)), -120);
        // Victims are readable by any JSON tool.
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        assert_eq!(v["annotations"]["markers"][0]["kind"]["number"], 1);
    }

    #[test]
    fn corrupt_files_name_the_problem() {
        let p = Path::new("mission.json");
        let e = Session::from_json_bytes(
            b"{\"format\": \"rescue-station-session\", \"version\": 1,,}",
            p,
        )
        .unwrap_err();
        let said = crate::report::chain(&e);
        assert!(
            said.contains("mission.json") && said.contains("line 1"),
            "{said}"
        );
        let e = Session::from_json_bytes(b"{\"format\": \"other\"}", p).unwrap_err();
        assert!(
            e.to_string().contains("not a Rescue Station session"),
            "{e}"
        );
        let e = Session::from_json_bytes(
            b"{\"format\": \"rescue-station-session\", \"version\": 99}",
            p,
        )
        .unwrap_err();
        assert!(e.to_string().contains("version 99"), "{e}");
    }

    #[test]
    fn a_corrupt_layer_is_dropped_but_annotations_survive() {
        let mut s = sample();
        s.robots[0].layers[0].grid.tiles[0].rle = "AAAA".into();
        let l = Session::from_json_bytes(s.to_json().as_bytes(), Path::new("x.json")).unwrap();
        assert_eq!(l.session.annotations.markers().len(), 1);
        assert!(l.session.robots[0].layers.is_empty());
        assert!(
            l.warnings[0].contains("robots[0] (sim1).layers[0]"),
            "{:?}",
            l.warnings
        );
    }

    #[test]
    fn rle_round_trip_and_rejects_bad_runs() {
        let mut cells = vec![0i16; TILE_CELLS];
        cells[5] = -250;
        cells[4095] = 7;
        let enc = rle_encode(&cells);
        assert!(enc.len() < 40);
        assert_eq!(rle_decode(&enc).unwrap(), cells);
        assert!(rle_decode(&enc[..enc.len() - 4]).is_err());
        assert!(rle_decode(&[0xff, 0xff, 0, 0]).is_err());
        assert!(rle_decode(&[1, 0, 0]).is_err());
    }
}
