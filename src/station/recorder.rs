//! The flight recorder: every live session of the station is recorded to MCAP in the data
//! directory, unless turned off (`--no-record`).
//!
//! - **What**: every message the live links receive (map deltas, poses, scans, odometry, camera
//!   frames, presence, query replies: [`crate::link::StationLink::tap`]), written by
//!   [`crate::record::McapRecorder`] exactly as `rescue-station record` writes them, plus the
//!   operator's marker edits with their times on the channel [`ANNOTATIONS_TOPIC`] (JSON).
//! - **Where**: `<data dir>/recordings/<mission>_<YYYYMMDD-HHMMSS>.mcap`, named by the mission and
//!   the local start time.
//! - **Budget**: the recordings together stay within a disk budget (`--record-budget`, 2 GiB by
//!   default): the oldest go first, the current one never (if it alone outgrows the budget, it
//!   goes on and the status says so: evidence matters more than disk space).
//! - **Crash safety**: the open chunk is closed and handed to the OS every [`FLUSH_PERIOD`], so a
//!   station killed with SIGKILL loses at most the last half second; the reader opens such a file
//!   up to its last complete chunk, with a warning.
//!
//! One writer thread (`flight-recorder`) does all the disk work; the GUI thread only hands it
//! receivers and small JSON records.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

use chrono::{DateTime, Local, Utc};

use crate::link::RawMessage;
use crate::record::{JsonChannel, McapRecorder};
use crate::report::Chain;
use crate::session::annotations::{Annotations, Marker};

/// The default disk budget of all recordings together: 2 GiB.
pub const DEFAULT_BUDGET_BYTES: u64 = 2 << 30;
/// The open chunk is written out at least this often.
pub const FLUSH_PERIOD: Duration = Duration::from_millis(500);
/// How often the budget is checked while recording.
pub const BUDGET_PERIOD: Duration = Duration::from_secs(10);
/// The channel of the operator's marker edits.
pub const ANNOTATIONS_TOPIC: &str = "rescue_station/annotations";
/// The directory under the data directory that holds the recordings.
pub const RECORDINGS_DIR: &str = "recordings";
/// How long the writer waits for work before looking at the links again.
const POLL: Duration = Duration::from_millis(20);

const ANNOTATIONS_SCHEMA: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"Marker edit","type":"object","properties":{"op":{"enum":["upsert","delete"],"description":"upsert: the marker as it is after the edit; delete: it is gone"},"time":{"type":"string","description":"wall clock of the edit, RFC 3339 UTC"},"id":{"type":"integer"},"marker":{"type":"object","description":"the marker as in the session file (docs/FORMATS.md), its picture's JPEG replaced by jpeg_bytes"}},"required":["op","time","id"]}"#;

/// Where and how much the flight recorder may write.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecorderConfig {
    /// The recordings directory (created if missing).
    pub dir: PathBuf,
    /// All recordings together stay within this many bytes (the current one excepted).
    pub budget_bytes: u64,
}

impl RecorderConfig {
    /// The recordings directory of a data directory, with the default budget.
    pub fn in_data_dir(data_dir: &Path) -> Self {
        Self {
            dir: data_dir.join(RECORDINGS_DIR),
            budget_bytes: DEFAULT_BUDGET_BYTES,
        }
    }
}

/// Why the recorder could not start or stopped.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// The directory or the file could not be made.
    #[error("flight recorder: {path}")]
    Io {
        /// The directory or file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The MCAP writer refused.
    #[error("flight recorder")]
    Record(#[from] crate::record::RecordError),
    /// The writer thread could not start.
    #[error("flight recorder: cannot start its thread: {0}")]
    Thread(std::io::Error),
}

/// What the recorder has done, for the status bar.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecorderStatus {
    /// Messages written.
    pub messages: u64,
    /// Size of the file on disk at the last flush.
    pub bytes_on_disk: u64,
    /// Older recordings deleted to stay within the budget.
    pub deleted: Vec<PathBuf>,
    /// True when the current recording alone is larger than the budget.
    pub over_budget: bool,
    /// The error that stopped the recording, if one did.
    pub error: Option<String>,
    /// When the file was last flushed.
    pub flushed: Option<Instant>,
}

/// A recording in the recordings directory.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordingEntry {
    /// The file.
    pub path: PathBuf,
    /// Its size.
    pub bytes: u64,
    /// When it was last written.
    pub modified: Option<DateTime<Local>>,
}

impl RecordingEntry {
    /// "yellow-run_20261203-141502.mcap · 12.3 MB" for a menu.
    pub fn label(&self) -> String {
        let name = self
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        format!("{name} · {}", format_bytes(self.bytes))
    }
}

/// "812 KB", "12.3 MB", "1.50 GB" (decimal units, as file managers show sizes).
pub fn format_bytes(bytes: u64) -> String {
    let b = bytes as f64;
    if b < 1e6 {
        format!("{:.0} KB", (b / 1e3).ceil())
    } else if b < 1e9 {
        format!("{:.1} MB", b / 1e6)
    } else {
        format!("{:.2} GB", b / 1e9)
    }
}

/// Parses a size such as `2GiB`, `500MiB`, `1.5GB`, `800M` or `1000000` (bytes). Binary units
/// (`KiB`, `MiB`, `GiB`, `TiB`, and `K`, `M`, `G`, `T` alone) count 1024s, decimal ones (`KB`,
/// `MB`, `GB`, `TB`) 1000s; case does not matter.
pub fn parse_byte_size(text: &str) -> Result<u64, String> {
    let t = text.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (number, unit) = t.split_at(split);
    let value: f64 = number
        .parse()
        .map_err(|_| format!("{text:?} is not a size such as 2GiB, 500MB or 1000000"))?;
    let unit = unit.trim().to_ascii_lowercase();
    let factor: f64 = match unit.as_str() {
        "" | "b" => 1.0,
        "k" | "kib" => 1024.0,
        "m" | "mib" => 1024f64.powi(2),
        "g" | "gib" => 1024f64.powi(3),
        "t" | "tib" => 1024f64.powi(4),
        "kb" => 1e3,
        "mb" => 1e6,
        "gb" => 1e9,
        "tb" => 1e12,
        _ => {
            return Err(format!(
                "{text:?}: unknown unit {unit:?} (B, KiB, MiB, GiB, TiB, KB, MB, GB, TB)"
            ));
        }
    };
    let bytes = value * factor;
    if !(0.0..1.8e19).contains(&bytes) {
        return Err(format!("{text:?} is not a usable size"));
    }
    Ok(bytes.round() as u64)
}

/// The file name part for a mission: letters, digits, `-` and `.` kept, anything else `-`, at
/// most 40 characters; `mission` when nothing is left.
pub fn mission_slug(name: &str) -> String {
    let mut out = String::new();
    for c in name.trim().chars() {
        let c = if c.is_ascii_alphanumeric() || c == '.' {
            c.to_ascii_lowercase()
        } else {
            '-'
        };
        if !(c == '-' && (out.is_empty() || out.ends_with('-'))) {
            out.push(c);
        }
        if out.len() >= 40 {
            break;
        }
    }
    let out = out.trim_matches(['-', '.']).to_string();
    if out.is_empty() {
        "mission".into()
    } else {
        out
    }
}

/// The path of a new recording in `dir` for `mission` started at `start` (a suffix `-2`, `-3`…
/// when the name is taken).
pub fn recording_path(dir: &Path, mission: &str, start: DateTime<Local>) -> PathBuf {
    let base = format!(
        "{}_{}",
        mission_slug(mission),
        start.format("%Y%m%d-%H%M%S")
    );
    let mut path = dir.join(format!("{base}.mcap"));
    let mut k = 2;
    while path.exists() {
        path = dir.join(format!("{base}-{k}.mcap"));
        k += 1;
    }
    path
}

/// The recordings in `dir`, newest first (a missing directory has none).
pub fn list_recordings(dir: &Path) -> Vec<RecordingEntry> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut out: Vec<(SystemTime, RecordingEntry)> = entries
        .filter_map(Result::ok)
        .filter(|e| e.path().extension().is_some_and(|x| x == "mcap"))
        .filter_map(|e| {
            let meta = e.metadata().ok().filter(std::fs::Metadata::is_file)?;
            let modified = meta.modified().unwrap_or(SystemTime::UNIX_EPOCH);
            Some((
                modified,
                RecordingEntry {
                    path: e.path(),
                    bytes: meta.len(),
                    modified: meta.modified().ok().map(DateTime::<Local>::from),
                },
            ))
        })
        .collect();
    out.sort_by(|a, b| b.0.cmp(&a.0).then_with(|| b.1.path.cmp(&a.1.path)));
    out.into_iter().map(|(_, e)| e).collect()
}

/// What [`enforce_budget`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BudgetReport {
    /// Files deleted, oldest first.
    pub deleted: Vec<PathBuf>,
    /// Bytes of all recordings afterwards.
    pub total_bytes: u64,
    /// True when the recordings still exceed the budget (only the current one is left to blame).
    pub over_budget: bool,
}

/// Deletes the oldest recordings in `dir` until all of them together fit in `budget_bytes`; never
/// `current`. Files that cannot be deleted are skipped (and logged).
pub fn enforce_budget(dir: &Path, budget_bytes: u64, current: &Path) -> BudgetReport {
    let mut all = list_recordings(dir);
    all.reverse(); // oldest first
    let mut total: u64 = all.iter().map(|e| e.bytes).sum();
    let mut report = BudgetReport::default();
    let same = |a: &Path, b: &Path| {
        a == b
            || std::fs::canonicalize(a)
                .ok()
                .zip(std::fs::canonicalize(b).ok())
                .is_some_and(|(x, y)| x == y)
    };
    for e in &all {
        if total <= budget_bytes {
            break;
        }
        if same(&e.path, current) {
            continue;
        }
        match std::fs::remove_file(&e.path) {
            Ok(()) => {
                tracing::info!(
                    "flight recorder: deleted {} ({}) to stay within the {} budget",
                    e.path.display(),
                    format_bytes(e.bytes),
                    format_bytes(budget_bytes)
                );
                total = total.saturating_sub(e.bytes);
                report.deleted.push(e.path.clone());
            }
            Err(err) => {
                tracing::warn!("flight recorder: cannot delete {}: {err}", e.path.display())
            }
        }
    }
    report.total_bytes = total;
    report.over_budget = total > budget_bytes;
    report
}

enum Command {
    Tap(Receiver<RawMessage>),
    Json(Vec<u8>, SystemTime),
    /// Every marker after a change, for the standard `MarkerArray` channel (Foxglove shows it).
    Markers(Vec<Marker>, SystemTime),
}

/// The running flight recorder. Dropping it finishes the file (summary and footer).
pub struct FlightRecorder {
    path: PathBuf,
    config: RecorderConfig,
    tx: Option<Sender<Command>>,
    thread: Option<JoinHandle<()>>,
    status: Arc<Mutex<RecorderStatus>>,
    annotations_seen: Option<(u64, Vec<Marker>)>,
}

impl std::fmt::Debug for FlightRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FlightRecorder")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl FlightRecorder {
    /// Creates `<dir>/<mission>_<start time>.mcap`, makes room within the budget (older
    /// recordings only) and starts the writer thread.
    pub fn start(config: RecorderConfig, mission: &str) -> Result<Self, RecorderError> {
        std::fs::create_dir_all(&config.dir).map_err(|source| RecorderError::Io {
            path: config.dir.clone(),
            source,
        })?;
        let path = recording_path(&config.dir, mission, Local::now());
        let recorder = McapRecorder::create(&path)?;
        let first = enforce_budget(&config.dir, config.budget_bytes, &path);
        let status = Arc::new(Mutex::new(RecorderStatus {
            deleted: first.deleted,
            over_budget: first.over_budget,
            ..RecorderStatus::default()
        }));
        let (tx, rx) = mpsc::channel();
        let writer = Writer {
            recorder: Some(recorder),
            rx,
            status: Arc::clone(&status),
            config: config.clone(),
            taps: Vec::new(),
        };
        let thread = std::thread::Builder::new()
            .name("flight-recorder".into())
            .spawn(move || writer.run())
            .map_err(RecorderError::Thread)?;
        tracing::info!("flight recorder: recording to {}", path.display());
        Ok(Self {
            path,
            config,
            tx: Some(tx),
            thread: Some(thread),
            status,
            annotations_seen: None,
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Its settings.
    pub fn config(&self) -> &RecorderConfig {
        &self.config
    }

    /// What the writer has done.
    pub fn status(&self) -> RecorderStatus {
        lock(&self.status).clone()
    }

    /// Records every message of a link from now on (a [`crate::link::StationLink::tap`]).
    pub fn attach(&self, tap: Receiver<RawMessage>) {
        self.send(Command::Tap(tap));
    }

    /// Records the markers that changed since the last call (cheap when nothing did: it compares
    /// the annotations' revision first). The first call records every marker there is.
    pub fn note_annotations(&mut self, annotations: &Annotations, now: DateTime<Utc>) {
        if self
            .annotations_seen
            .as_ref()
            .is_some_and(|(rev, _)| *rev == annotations.revision())
        {
            return;
        }
        let before = self
            .annotations_seen
            .take()
            .map(|(_, m)| m)
            .unwrap_or_default();
        let after = annotations.markers();
        let time = now.to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
        let at = SystemTime::from(now);
        for m in after {
            if before.iter().find(|b| b.id == m.id) != Some(m) {
                let json = serde_json::json!({
                    "op": "upsert",
                    "time": time,
                    "id": m.id.0,
                    "marker": marker_json(m),
                });
                self.send(Command::Json(json.to_string().into_bytes(), at));
            }
        }
        for b in &before {
            if !after.iter().any(|m| m.id == b.id) {
                let json = serde_json::json!({"op": "delete", "time": time, "id": b.id.0});
                self.send(Command::Json(json.to_string().into_bytes(), at));
            }
        }
        self.send(Command::Markers(after.to_vec(), at));
        self.annotations_seen = Some((annotations.revision(), after.to_vec()));
    }

    fn send(&self, c: Command) {
        if let Some(tx) = &self.tx
            && tx.send(c).is_err()
        {
            tracing::debug!("flight recorder: the writer has stopped");
        }
    }

    /// Writes what is queued, the summary and the footer, and closes the file.
    pub fn finish(mut self) -> RecorderStatus {
        self.stop();
        self.status()
    }

    fn stop(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::error!("the flight recorder thread panicked");
        }
    }
}

impl Drop for FlightRecorder {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The marker as in the session file, its picture's bytes left out (the frame is in the
/// recording's camera channel anyway).
fn marker_json(m: &Marker) -> serde_json::Value {
    let mut v = serde_json::to_value(m).unwrap_or(serde_json::Value::Null);
    if let Some(p) = v
        .get_mut("evidence")
        .and_then(|e| e.get_mut("picture"))
        .and_then(serde_json::Value::as_object_mut)
    {
        let n = m
            .evidence
            .as_ref()
            .and_then(|e| e.picture.as_ref())
            .map_or(0, |p| p.jpeg.len());
        p.remove("jpeg");
        p.insert("jpeg_bytes".into(), n.into());
    }
    v
}

struct Writer {
    recorder: Option<McapRecorder>,
    rx: Receiver<Command>,
    status: Arc<Mutex<RecorderStatus>>,
    config: RecorderConfig,
    taps: Vec<Receiver<RawMessage>>,
}

impl Writer {
    fn run(mut self) {
        let mut last_flush = Instant::now();
        let mut last_budget = Instant::now();
        let mut dirty = false;
        loop {
            let mut done = false;
            match self.rx.recv_timeout(POLL) {
                Ok(c) => dirty |= self.command(c),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => done = true,
            }
            while let Ok(c) = self.rx.try_recv() {
                dirty |= self.command(c);
            }
            dirty |= self.drain_taps();
            if dirty && (done || last_flush.elapsed() >= FLUSH_PERIOD) {
                self.flush();
                dirty = false;
                last_flush = Instant::now();
            }
            if last_budget.elapsed() >= BUDGET_PERIOD {
                last_budget = Instant::now();
                self.budget();
            }
            if done {
                break;
            }
        }
        if let Some(r) = self.recorder.take() {
            let path = r.path().to_path_buf();
            match r.finish() {
                Ok(stats) => tracing::info!(
                    "flight recorder: {} messages in {}",
                    stats.messages,
                    path.display()
                ),
                Err(e) => self.failed(format!("cannot finish the recording: {}", Chain(&e))),
            }
            if let Ok(meta) = std::fs::metadata(&path) {
                lock(&self.status).bytes_on_disk = meta.len();
            }
        }
    }

    /// Returns true when something was written.
    fn command(&mut self, c: Command) -> bool {
        match c {
            Command::Tap(t) => {
                self.taps.push(t);
                false
            }
            Command::Json(json, at) => {
                let channel = JsonChannel {
                    topic: ANNOTATIONS_TOPIC,
                    schema_name: "rescue_station.MarkerEdit",
                    schema: ANNOTATIONS_SCHEMA,
                };
                let result = self
                    .recorder
                    .as_mut()
                    .map(|r| r.write_json(channel, &json, at));
                self.written(result)
            }
            Command::Markers(markers, at) => {
                let result = self
                    .recorder
                    .as_mut()
                    .map(|r| r.write_markers(&markers, at));
                self.written(result)
            }
        }
    }

    fn drain_taps(&mut self) -> bool {
        let mut wrote = false;
        let mut taps = std::mem::take(&mut self.taps);
        taps.retain(|tap| {
            loop {
                match tap.try_recv() {
                    Ok(m) => {
                        let result = self.recorder.as_mut().map(|r| r.write(&m));
                        wrote |= self.written(result);
                    }
                    Err(TryRecvError::Empty) => return true,
                    // The link was closed (File → Disconnect): nothing more will come.
                    Err(TryRecvError::Disconnected) => return false,
                }
            }
        });
        self.taps = taps;
        wrote
    }

    fn written(&mut self, result: Option<Result<(), crate::record::RecordError>>) -> bool {
        match result {
            Some(Ok(())) => {
                lock(&self.status).messages += 1;
                true
            }
            Some(Err(e)) => {
                self.failed(crate::report::chain(&e));
                false
            }
            None => false,
        }
    }

    fn flush(&mut self) {
        let Some(r) = self.recorder.as_mut() else {
            return;
        };
        if let Err(e) = r.flush() {
            self.failed(format!("cannot write out the recording: {}", Chain(&e)));
            return;
        }
        let bytes = std::fs::metadata(r.path()).map_or(0, |m| m.len());
        let mut s = lock(&self.status);
        s.bytes_on_disk = bytes;
        s.flushed = Some(Instant::now());
    }

    fn budget(&mut self) {
        let Some(current) = self.recorder.as_ref().map(|r| r.path().to_path_buf()) else {
            return;
        };
        let report = enforce_budget(&self.config.dir, self.config.budget_bytes, &current);
        let mut s = lock(&self.status);
        if report.over_budget && !s.over_budget {
            tracing::warn!(
                "flight recorder: {} alone exceeds the {} budget; it goes on recording",
                current.display(),
                format_bytes(self.config.budget_bytes)
            );
        }
        s.over_budget = report.over_budget;
        s.deleted.extend(report.deleted);
    }

    /// A write failed (disk full, removed directory): the recording stops, the station goes on.
    fn failed(&mut self, what: String) {
        tracing::error!("flight recorder stopped: {what}");
        // Dropping the writer leaves what was flushed readable.
        self.recorder = None;
        lock(&self.status).error = Some(what);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_in_binary_and_decimal_units() {
        assert_eq!(parse_byte_size("2GiB"), Ok(2 << 30));
        assert_eq!(parse_byte_size("2 gib"), Ok(2 << 30));
        assert_eq!(parse_byte_size("1.5GB"), Ok(1_500_000_000));
        assert_eq!(parse_byte_size("800M"), Ok(800 << 20));
        assert_eq!(parse_byte_size("1000"), Ok(1000));
        assert_eq!(parse_byte_size("0"), Ok(0));
        assert!(parse_byte_size("lots").is_err());
        assert!(
            parse_byte_size("2 parsecs")
                .unwrap_err()
                .contains("unknown unit")
        );
        assert!(parse_byte_size("-1G").is_err());
        assert_eq!(format_bytes(12_345_678), "12.3 MB");
    }

    #[test]
    fn names_carry_the_mission_and_the_start_time() {
        let t = DateTime::parse_from_rfc3339("2026-12-03T14:15:02+01:00")
            .unwrap()
            .with_timezone(&Local);
        let dir = tempfile::tempdir().unwrap();
        let p = recording_path(dir.path(), "Yellow arena: run 2/3", t);
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        assert!(
            name.starts_with("yellow-arena-run-2-3_") && name.ends_with(".mcap"),
            "{name}"
        );
        assert_eq!(mission_slug("   "), "mission");
        assert_eq!(mission_slug("../../etc"), "etc");
        std::fs::write(&p, b"x").unwrap();
        let q = recording_path(dir.path(), "Yellow arena: run 2/3", t);
        assert_ne!(p, q);
        assert!(q.to_string_lossy().ends_with("-2.mcap"), "{}", q.display());
    }

    fn file(dir: &Path, name: &str, bytes: usize, age_s: u64) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, vec![0u8; bytes]).unwrap();
        let when = SystemTime::now() - Duration::from_secs(age_s);
        std::fs::File::options()
            .write(true)
            .open(&p)
            .unwrap()
            .set_modified(when)
            .unwrap();
        p
    }

    #[test]
    fn the_budget_deletes_the_oldest_and_never_the_current_one() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let oldest = file(d, "a_1.mcap", 400, 400);
        let old = file(d, "b_2.mcap", 400, 300);
        let newer = file(d, "c_3.mcap", 400, 200);
        let other = file(d, "notes.txt", 5000, 500);
        let current = file(d, "d_4.mcap", 400, 0);
        // 1600 bytes of recordings in a 1000-byte budget: the two oldest go.
        let r = enforce_budget(d, 1000, &current);
        assert_eq!(r.deleted, vec![oldest.clone(), old.clone()]);
        assert_eq!(r.total_bytes, 800);
        assert!(!r.over_budget);
        assert!(newer.exists() && current.exists() && other.exists());
        let listed: Vec<PathBuf> = list_recordings(d).into_iter().map(|e| e.path).collect();
        assert_eq!(listed, vec![current.clone(), newer.clone()], "newest first");
        // A budget smaller than the current recording: everything else goes, the current stays.
        let r = enforce_budget(d, 100, &current);
        assert_eq!(r.deleted, vec![newer]);
        assert!(r.over_budget && current.exists());
    }

    #[test]
    fn a_recording_holds_the_link_messages_and_the_marker_edits() {
        use crate::link::protocol::{self, PoseMsg, Stream};
        use crate::link::{RawKind, RawMessage};
        use crate::session::annotations::Edit;
        let dir = tempfile::tempdir().unwrap();
        let config = RecorderConfig {
            dir: dir.path().join("recordings"),
            budget_bytes: DEFAULT_BUDGET_BYTES,
        };
        let mut rec = FlightRecorder::start(config, "Test run").unwrap();
        let (tx, rx) = mpsc::channel();
        rec.attach(rx);
        for k in 0..20 {
            let payload = protocol::encode(&PoseMsg {
                epoch: 1,
                timestamp: 100.0 + f64::from(k),
                sensor_pose_in_map: crate::mapping::geometry::Pose2::new(f64::from(k), 0.0, 0.0),
            })
            .unwrap();
            tx.send(RawMessage {
                key: "rescue/r1/pose".into(),
                robot: "r1".into(),
                stream: Stream::Pose,
                kind: RawKind::Sample,
                payload,
                received: SystemTime::now(),
            })
            .unwrap();
        }
        let mut a = Annotations::new();
        let t0 = DateTime::from_timestamp(1_765_000_000, 0).unwrap();
        let v = a
            .apply(
                Edit::AddVictim {
                    x: 1.0,
                    y: 2.0,
                    robot_id: Some("r1".into()),
                },
                t0,
            )
            .unwrap();
        rec.note_annotations(&a, t0);
        rec.note_annotations(&a, t0); // unchanged: nothing more
        a.apply(Edit::Delete { id: v }, t0).unwrap();
        rec.note_annotations(&a, t0);
        // Before finishing, the flushed part is already readable (what a kill would leave).
        let path = rec.path().to_path_buf();
        let flushed = || {
            crate::record::read_recording(&path)
                .is_ok_and(|r| r.messages.len() == 20 && r.json.len() == 2)
        };
        assert!(wait(flushed), "not written out within 10 s");
        let cut = crate::record::read_recording(&path).unwrap();
        assert!(cut.truncated.is_some(), "no footer yet");
        let status = rec.finish();
        assert_eq!(status.error, None);
        let back = crate::record::read_recording(&path).unwrap();
        assert!(back.truncated.is_none());
        assert_eq!(back.messages.len(), 20);
        assert_eq!(back.json.len(), 2);
        let edit: serde_json::Value = serde_json::from_slice(&back.json[0].2).unwrap();
        assert_eq!(edit["op"], "upsert");
        assert_eq!(edit["marker"]["kind"]["number"], 1);
        let edit: serde_json::Value = serde_json::from_slice(&back.json[1].2).unwrap();
        assert_eq!(
            (edit["op"].as_str(), edit["id"].as_u64()),
            (Some("delete"), Some(v.0))
        );
    }

    fn wait(mut cond: impl FnMut() -> bool) -> bool {
        let until = Instant::now() + Duration::from_secs(10);
        while Instant::now() < until {
            if cond() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        cond()
    }
}
