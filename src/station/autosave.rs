//! Crash safety: the session is autosaved to the app data directory, and the next start offers to
//! restore it if the station did not exit cleanly.
//!
//! # Files (in [`data_dir`])
//! - `autosave.json`: a session file (see docs/FORMATS.md) with the mission, the annotations and
//!   the robots' names, without maps: the base the journal applies to. Rewritten (compacted) when
//!   a run starts, when the journal grows, after each maps autosave and on exit.
//! - `autosave-journal.jsonl`: every annotation change since the base, one JSON line each (the
//!   changed markers whole, the ids removed, the rest of the light session when it changed),
//!   appended and fsynced by its own thread, so an edit is on disk within milliseconds and never
//!   waits behind a maps autosave. Replayed onto the base on restore; a torn last line (a power
//!   cut mid-append) is dropped with a warning.
//! - `autosave-maps.json`: a session file with the robots' map layers and paths only. Rewritten
//!   periodically and on exit (maps are large and the robot resends them anyway), on a second
//!   writer thread.
//! - `recent.json`: recently opened / saved session files.
//!
//! Every rewrite is atomic (temp file, fsync, rename), so a kill at any moment leaves either the
//! previous or the new version, never half a file; the journal is only ever appended to.
//!
//! # Restore detection
//! A clean exit renames `autosave*.json` to `last-exit*.json`. So an `autosave.json` present at
//! start means the previous run crashed or was killed: the station offers to restore it. If the
//! operator declines, the files are renamed `discarded-<time>*.json`, never deleted.
//!
//! The directory is `$RESCUE_STATION_DATA_DIR` when set (tests use a temp dir), else the platform
//! data dir (`~/.local/share/rescue-station` on Linux).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use serde_json::Value;

use crate::session::{Loaded, Session, SessionError};

/// Environment variable overriding the data directory.
pub const DATA_DIR_ENV: &str = "RESCUE_STATION_DATA_DIR";

/// How many recent files are remembered.
pub const RECENT_MAX: usize = 8;

/// The data directory: `$RESCUE_STATION_DATA_DIR`, else the platform's data dir for the app.
pub fn data_dir() -> Option<PathBuf> {
    if let Some(d) = std::env::var_os(DATA_DIR_ENV).filter(|d| !d.is_empty()) {
        return Some(PathBuf::from(d));
    }
    directories::ProjectDirs::from("org", "RescueStation", "rescue-station")
        .map(|p| p.data_dir().to_path_buf())
}

/// The files of one data directory.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AutosavePaths {
    /// The directory.
    pub dir: PathBuf,
}

impl AutosavePaths {
    /// Files inside `dir`.
    pub fn in_dir(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    /// The annotations autosave.
    pub fn annotations(&self) -> PathBuf {
        self.dir.join("autosave.json")
    }

    /// The maps autosave.
    pub fn maps(&self) -> PathBuf {
        self.dir.join("autosave-maps.json")
    }

    /// The annotation journal (changes since [`AutosavePaths::annotations`]).
    pub fn journal(&self) -> PathBuf {
        self.dir.join("autosave-journal.jsonl")
    }

    /// The recent files list.
    pub fn recent(&self) -> PathBuf {
        self.dir.join("recent.json")
    }

    /// Where a clean exit moves the annotations autosave.
    pub fn last_exit(&self) -> PathBuf {
        self.dir.join("last-exit.json")
    }

    /// Where a clean exit moves the maps autosave.
    pub fn last_exit_maps(&self) -> PathBuf {
        self.dir.join("last-exit-maps.json")
    }
}

/// An autosave left by a run that did not exit cleanly.
#[derive(Clone, Debug, PartialEq)]
pub struct RestoreOffer {
    /// The annotations autosave.
    pub path: PathBuf,
    /// When it was written, if the file system says.
    pub modified: Option<chrono::DateTime<chrono::Local>>,
    /// Markers in it (for the prompt), `None` if it cannot be read.
    pub markers: Option<usize>,
    /// Mission name in it.
    pub mission: String,
}

/// Looks for an autosave of a crashed run.
pub fn find_restorable(paths: &AutosavePaths) -> Option<RestoreOffer> {
    let path = paths.annotations();
    let meta = std::fs::metadata(&path)
        .or_else(|_| std::fs::metadata(paths.journal()))
        .ok()?;
    let journal_time = std::fs::metadata(paths.journal())
        .and_then(|m| m.modified())
        .ok();
    let modified = meta
        .modified()
        .ok()
        .max(journal_time)
        .map(chrono::DateTime::<chrono::Local>::from);
    let loaded = load_annotations(paths).ok();
    Some(RestoreOffer {
        markers: loaded
            .as_ref()
            .map(|l| l.session.annotations.markers().len()),
        mission: loaded.map(|l| l.session.mission.name).unwrap_or_default(),
        path,
        modified,
    })
}

/// Reads the autosave pair back as one session: the annotations file, plus the layers and paths of
/// the maps file when it is present and readable (a broken maps file is a warning, not a failure:
/// what the operator typed matters more).
pub fn load_autosave(paths: &AutosavePaths) -> Result<Loaded, SessionError> {
    let mut loaded = load_annotations(paths)?;
    let maps_path = paths.maps();
    if maps_path.exists() {
        match Session::load(&maps_path) {
            Ok(maps) => {
                loaded.warnings.extend(maps.warnings);
                merge_maps(&mut loaded.session, maps.session);
            }
            Err(e) => loaded
                .warnings
                .push(format!("maps autosave not restored: {e}")),
        }
    }
    Ok(loaded)
}

/// The light session as the journal leaves it: the base `autosave.json` (or an empty session when
/// only the journal is there) with every complete journal line applied.
pub fn load_annotations(paths: &AutosavePaths) -> Result<Loaded, SessionError> {
    let base_path = paths.annotations();
    let base: Value = match std::fs::read(&base_path) {
        Ok(bytes) => serde_json::from_slice(&bytes).map_err(|source| SessionError::Json {
            path: base_path.clone(),
            source,
        })?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => light_value(&Session::default()),
        Err(source) => {
            return Err(SessionError::Io {
                path: base_path,
                source,
            });
        }
    };
    let mut warnings = Vec::new();
    let state = match std::fs::read(paths.journal()) {
        Ok(bytes) => replay(base, &bytes, &paths.journal(), &mut warnings),
        Err(_) => base,
    };
    let text = serde_json::to_vec(&state).unwrap_or_default();
    let mut loaded = Session::from_json_bytes(&text, &base_path)?;
    warnings.append(&mut loaded.warnings);
    loaded.warnings = warnings;
    Ok(loaded)
}

fn light_value(s: &Session) -> Value {
    serde_json::to_value(s).unwrap_or(Value::Null)
}

/// Applies journal `bytes` to `base`; a line that does not parse ends the replay (it can only be
/// the last one, torn by a power cut), with a warning naming it.
fn replay(mut state: Value, bytes: &[u8], path: &Path, warnings: &mut Vec<String>) -> Value {
    for (k, line) in bytes.split(|b| *b == b'\n').enumerate() {
        if line.iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        match serde_json::from_slice::<Value>(line) {
            Ok(entry) => apply_entry(&mut state, &entry),
            Err(e) => {
                warnings.push(format!(
                    "{} line {}: {e}; the edits after it were not restored",
                    path.display(),
                    k + 1
                ));
                break;
            }
        }
    }
    state
}

fn marker_id(m: &Value) -> Option<&Value> {
    m.get("id")
}

/// The markers of a light-session value, and the rest without them.
fn split_markers(v: &Value) -> (Vec<Value>, Value) {
    let mut rest = v.clone();
    let markers = rest
        .get_mut("annotations")
        .and_then(|a| a.get_mut("markers"))
        .map(|m| std::mem::replace(m, Value::Array(Vec::new())))
        .and_then(|m| match m {
            Value::Array(a) => Some(a),
            _ => None,
        })
        .unwrap_or_default();
    (markers, rest)
}

fn apply_entry(state: &mut Value, entry: &Value) {
    let (mut markers, rest) = split_markers(state);
    let mut rest = match entry.get("session") {
        Some(s) => s.clone(),
        None => rest,
    };
    if let Some(removed) = entry.get("removed").and_then(Value::as_array) {
        markers.retain(|m| marker_id(m).is_none_or(|id| !removed.contains(id)));
    }
    if let Some(changed) = entry.get("markers").and_then(Value::as_array) {
        for m in changed {
            match markers
                .iter_mut()
                .find(|old| marker_id(old).is_some() && marker_id(old) == marker_id(m))
            {
                Some(old) => *old = m.clone(),
                None => markers.push(m.clone()),
            }
        }
    }
    if let Some(a) = rest.get_mut("annotations").and_then(Value::as_object_mut) {
        a.insert("markers".into(), Value::Array(markers));
    }
    *state = rest;
}

/// The journal line taking `old` to `new`, or `None` when nothing changed. Markers travel whole
/// (so fields added to markers later need nothing here); the rest of the session only when it
/// changed.
fn journal_entry(old: &Value, new: &Value, seq: u64) -> Option<Value> {
    let (old_markers, old_rest) = split_markers(old);
    let (new_markers, new_rest) = split_markers(new);
    let changed: Vec<Value> = new_markers
        .iter()
        .filter(|m| {
            !old_markers
                .iter()
                .any(|o| marker_id(o) == marker_id(m) && o == *m)
        })
        .cloned()
        .collect();
    let removed: Vec<Value> = old_markers
        .iter()
        .filter_map(marker_id)
        .filter(|id| !new_markers.iter().any(|m| marker_id(m) == Some(*id)))
        .cloned()
        .collect();
    let session_changed = old_rest != new_rest;
    if changed.is_empty() && removed.is_empty() && !session_changed {
        return None;
    }
    let mut entry = serde_json::json!({ "seq": seq, "at": chrono::Utc::now().to_rfc3339() });
    if !changed.is_empty() {
        entry["markers"] = Value::Array(changed);
    }
    if !removed.is_empty() {
        entry["removed"] = Value::Array(removed);
    }
    if session_changed {
        entry["session"] = new_rest;
    }
    Some(entry)
}

/// Puts the layers and paths of `maps` into the robots of `session` (by id; robots only in `maps`
/// are added).
pub fn merge_maps(session: &mut Session, maps: Session) {
    for rec in maps.robots {
        match session.robots.iter_mut().find(|r| r.id == rec.id) {
            Some(r) => {
                r.layers = rec.layers;
                r.path = rec.path;
                if r.start.is_none() {
                    r.start = rec.start;
                }
            }
            None => session.robots.push(rec),
        }
    }
    if session.base_layers.is_empty() {
        session.base_layers = maps.base_layers;
    }
}

/// The operator declined the restore: keeps the files under a `discarded-<time>` name.
pub fn discard_autosave(paths: &AutosavePaths) -> std::io::Result<()> {
    let stamp = chrono::Local::now().format("%Y%m%d-%H%M%S");
    rename_if_exists(
        &paths.annotations(),
        &paths.dir.join(format!("discarded-{stamp}.json")),
    )?;
    rename_if_exists(
        &paths.journal(),
        &paths.dir.join(format!("discarded-{stamp}-journal.jsonl")),
    )?;
    rename_if_exists(
        &paths.maps(),
        &paths.dir.join(format!("discarded-{stamp}-maps.json")),
    )
}

/// A clean exit: the autosave becomes `last-exit*.json`, so the next start does not offer it.
pub fn mark_clean_exit(paths: &AutosavePaths) -> std::io::Result<()> {
    // The journal was compacted into the base just before: nothing in it is lost.
    match std::fs::remove_file(paths.journal()) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e),
        _ => {}
    }
    rename_if_exists(&paths.annotations(), &paths.last_exit())?;
    rename_if_exists(&paths.maps(), &paths.last_exit_maps())
}

fn rename_if_exists(from: &Path, to: &Path) -> std::io::Result<()> {
    match std::fs::rename(from, to) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        r => r,
    }
}

/// Recently used session files, newest first.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RecentFiles {
    /// The files.
    pub files: Vec<PathBuf>,
}

impl RecentFiles {
    /// Reads the list; a missing or broken file is an empty list.
    pub fn load(paths: &AutosavePaths) -> Self {
        std::fs::read(paths.recent())
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok())
            .unwrap_or_default()
    }

    /// Puts `path` first.
    pub fn add(&mut self, path: &Path) {
        let path = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
        self.files.retain(|p| p != &path);
        self.files.insert(0, path);
        self.files.truncate(RECENT_MAX);
    }

    /// Writes the list (atomically).
    pub fn save(&self, paths: &AutosavePaths) -> std::io::Result<()> {
        std::fs::create_dir_all(&paths.dir)?;
        let text = serde_json::to_string_pretty(self).unwrap_or_default();
        crate::session::fsutil::write_atomic(&paths.recent(), text.as_bytes())
    }
}

/// A maps snapshot: grids copied on the GUI thread (a memcpy), encoded on the writer thread.
pub type MapsSnapshot = Box<dyn FnOnce() -> Session + Send>;

/// Journal size after which the base is rewritten and the journal started over.
const COMPACT_BYTES: u64 = 1 << 20;

enum Edit {
    /// The light session (JSON) and when it was handed over.
    Annotations(String, Instant),
    /// Rewrite the base now (a maps autosave landed).
    Compact,
    Flush(Sender<()>),
    /// Compact, remove the journal, mark the exit clean.
    CleanExit(Sender<std::io::Result<()>>),
}

enum MapsJob {
    Maps(MapsSnapshot),
    Flush(Sender<()>),
}

/// Writes autosaves on two background threads so the GUI never waits on the disk and an
/// annotation never waits behind a map: `autosave-journal` appends every annotation change to the
/// journal (fsynced), `autosave-maps` encodes and writes maps snapshots. Requests coalesce: if the
/// operator types faster than the disk writes, only the latest state is written.
pub struct Autosaver {
    paths: AutosavePaths,
    edits: Option<Sender<Edit>>,
    maps: Option<Sender<MapsJob>>,
    threads: Vec<JoinHandle<()>>,
    status: Arc<Mutex<AutosaveStatus>>,
}

/// What the writers have done, for the status bar.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AutosaveStatus {
    /// When the annotations were last on disk (journal line fsynced).
    pub annotations_saved: Option<chrono::DateTime<chrono::Local>>,
    /// When the maps were last written.
    pub maps_saved: Option<chrono::DateTime<chrono::Local>>,
    /// The last write error, cleared by the next successful write.
    pub error: Option<String>,
    /// Annotation states on disk so far (each one a journal line or a compaction).
    pub annotation_writes: u64,
    /// From handing the last annotation state over to it being fsynced, milliseconds.
    pub annotation_latency_ms: Option<f64>,
    /// True while a maps snapshot is being encoded or written.
    pub maps_writing: bool,
}

fn set_status(status: &Mutex<AutosaveStatus>, f: impl FnOnce(&mut AutosaveStatus)) {
    if let Ok(mut s) = status.lock() {
        f(&mut s);
    }
}

impl Autosaver {
    /// Starts the writers for a data directory (created if missing).
    pub fn start(paths: AutosavePaths) -> Self {
        let status = Arc::new(Mutex::new(AutosaveStatus::default()));
        let (etx, erx) = mpsc::channel();
        let (mtx, mrx) = mpsc::channel();
        let mut threads = Vec::new();
        let journal = {
            let (paths, status) = (paths.clone(), Arc::clone(&status));
            std::thread::Builder::new()
                .name("autosave-journal".into())
                .spawn(move || journal_writer(paths, erx, status))
        };
        let edits = match journal {
            Ok(t) => {
                threads.push(t);
                Some(etx.clone())
            }
            Err(e) => {
                tracing::error!("cannot start the autosave journal thread: {e}");
                None
            }
        };
        let maps_thread = {
            let (paths, status) = (paths.clone(), Arc::clone(&status));
            let compact = etx;
            std::thread::Builder::new()
                .name("autosave-maps".into())
                .spawn(move || maps_writer(paths, mrx, status, compact))
        };
        let maps = match maps_thread {
            Ok(t) => {
                threads.push(t);
                Some(mtx)
            }
            Err(e) => {
                tracing::error!("cannot start the maps autosave thread: {e}");
                None
            }
        };
        Self {
            paths,
            edits,
            maps,
            threads,
            status,
        }
    }

    /// The files written.
    pub fn paths(&self) -> &AutosavePaths {
        &self.paths
    }

    /// Queues the light session (annotations, mission): on disk within milliseconds.
    pub fn save_annotations(&self, light_session: &Session) {
        self.send_edit(Edit::Annotations(light_session.to_json(), Instant::now()));
    }

    /// Queues a maps snapshot.
    pub fn save_maps(&self, snapshot: MapsSnapshot) {
        let sent = self
            .maps
            .as_ref()
            .is_some_and(|tx| tx.send(MapsJob::Maps(snapshot)).is_ok());
        if !sent {
            self.not_running();
        }
    }

    /// Waits until everything queued is on disk.
    pub fn flush(&self) {
        let (tx, rx) = mpsc::channel();
        if self
            .maps
            .as_ref()
            .is_some_and(|m| m.send(MapsJob::Flush(tx)).is_ok())
        {
            let _ = rx.recv();
        }
        let (tx, rx) = mpsc::channel();
        if self
            .edits
            .as_ref()
            .is_some_and(|e| e.send(Edit::Flush(tx)).is_ok())
        {
            let _ = rx.recv();
        }
    }

    /// Writes what is queued, then marks the exit clean (see the module docs).
    pub fn finish_clean(&self) -> std::io::Result<()> {
        let (tx, rx) = mpsc::channel();
        if let Some(m) = &self.maps
            && m.send(MapsJob::Flush(tx)).is_ok()
        {
            let _ = rx.recv();
        }
        let (tx, rx) = mpsc::channel();
        if self
            .edits
            .as_ref()
            .is_some_and(|e| e.send(Edit::CleanExit(tx)).is_ok())
        {
            return rx.recv().unwrap_or_else(|_| mark_clean_exit(&self.paths));
        }
        mark_clean_exit(&self.paths)
    }

    /// The writers' status.
    pub fn status(&self) -> AutosaveStatus {
        self.status.lock().map(|s| s.clone()).unwrap_or_default()
    }

    fn send_edit(&self, edit: Edit) {
        let sent = self.edits.as_ref().is_some_and(|tx| tx.send(edit).is_ok());
        if !sent {
            self.not_running();
        }
    }

    fn not_running(&self) {
        set_status(&self.status, |s| {
            s.error = Some("the autosave writer is not running".into());
        });
    }
}

impl Drop for Autosaver {
    fn drop(&mut self) {
        // Closing the channels ends the writers after they wrote what was queued.
        self.edits = None;
        self.maps = None;
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn create_dir(paths: &AutosavePaths) -> Result<(), String> {
    std::fs::create_dir_all(&paths.dir).map_err(|e| format!("{}: {e}", paths.dir.display()))
}

/// The journal thread's state: what is on disk (base + journal lines).
struct Journal {
    paths: AutosavePaths,
    /// The state on disk, once this run wrote one.
    on_disk: Option<Value>,
    /// The journal, open for appending.
    file: Option<std::fs::File>,
    /// Bytes appended since the last compaction.
    bytes: u64,
    seq: u64,
}

impl Journal {
    /// Rewrites the base with `state` and starts an empty journal.
    fn compact(&mut self, state: &Value) -> Result<(), String> {
        create_dir(&self.paths)?;
        let base = self.paths.annotations();
        let text = serde_json::to_string_pretty(state).unwrap_or_default();
        crate::session::fsutil::write_atomic(&base, text.as_bytes())
            .map_err(|e| format!("autosave to {}: {e}", base.display()))?;
        // Only once the base holds everything may the journal go (a kill in between replays
        // lines the base already has: whole markers, so replaying them changes nothing).
        let jp = self.paths.journal();
        let file = std::fs::File::create(&jp)
            .and_then(|f| f.sync_all().map(|()| f))
            .map_err(|e| format!("autosave journal {}: {e}", jp.display()))?;
        self.file = Some(file);
        self.bytes = 0;
        self.on_disk = Some(state.clone());
        Ok(())
    }

    /// Brings the disk to `state`: one appended, fsynced line (or a compaction).
    fn write(&mut self, state: Value) -> Result<(), String> {
        let Some(old) = &self.on_disk else {
            // The first state of this run becomes the base.
            return self.compact(&state);
        };
        if self.bytes > COMPACT_BYTES {
            return self.compact(&state);
        }
        self.seq = self.seq.saturating_add(1);
        let Some(entry) = journal_entry(old, &state, self.seq) else {
            return Ok(());
        };
        let mut line = serde_json::to_vec(&entry).unwrap_or_default();
        line.push(b'\n');
        let jp = self.paths.journal();
        if self.file.is_none() {
            let f = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&jp)
                .map_err(|e| format!("autosave journal {}: {e}", jp.display()))?;
            self.file = Some(f);
        }
        let Some(f) = self.file.as_mut() else {
            return Err(format!("autosave journal {}: not open", jp.display()));
        };
        // One write of the whole line, then fdatasync: the line is on disk or not there at all.
        let written = f.write_all(&line).and_then(|()| f.sync_data());
        if let Err(e) = written {
            // Start from a fresh base next time rather than appending after a partial line.
            self.file = None;
            self.on_disk = None;
            return Err(format!("autosave journal {}: {e}", jp.display()));
        }
        self.bytes = self.bytes.saturating_add(line.len() as u64);
        self.on_disk = Some(state);
        Ok(())
    }
}

fn journal_writer(paths: AutosavePaths, rx: Receiver<Edit>, status: Arc<Mutex<AutosaveStatus>>) {
    let mut journal = Journal {
        paths: paths.clone(),
        on_disk: None,
        file: None,
        bytes: 0,
        seq: 0,
    };
    let report = |r: Result<(), String>, handed: Option<Instant>| match r {
        Ok(()) => set_status(&status, |s| {
            s.annotations_saved = Some(chrono::Local::now());
            s.annotation_writes = s.annotation_writes.saturating_add(1);
            if let Some(t) = handed {
                s.annotation_latency_ms = Some(t.elapsed().as_secs_f64() * 1000.0);
            }
            s.error = None;
        }),
        Err(e) => {
            tracing::error!("{e}");
            set_status(&status, |s| s.error = Some(e));
        }
    };
    while let Ok(first) = rx.recv() {
        // Coalesce what is already queued: only the newest state is written.
        let mut latest: Option<(String, Instant)> = None;
        let mut compact = false;
        let mut waiters = Vec::new();
        let mut clean_exit = Vec::new();
        let mut next = Some(first);
        while let Some(job) = next {
            match job {
                Edit::Annotations(text, at) => {
                    let since = latest.as_ref().map_or(at, |(_, t)| *t);
                    latest = Some((text, since));
                }
                Edit::Compact => compact = true,
                Edit::Flush(w) => waiters.push(w),
                Edit::CleanExit(w) => clean_exit.push(w),
            }
            next = rx.try_recv().ok();
        }
        if let Some((text, at)) = latest {
            match serde_json::from_str::<Value>(&text) {
                Ok(state) => report(journal.write(state), Some(at)),
                Err(e) => report(
                    Err(format!("autosave: cannot read the session back: {e}")),
                    None,
                ),
            }
        }
        if (compact || !clean_exit.is_empty())
            && let Some(state) = journal.on_disk.clone()
        {
            report(journal.compact(&state), None);
        }
        for w in waiters {
            let _ = w.send(());
        }
        for w in clean_exit {
            journal.file = None;
            let _ = w.send(mark_clean_exit(&paths));
        }
    }
}

fn maps_writer(
    paths: AutosavePaths,
    rx: Receiver<MapsJob>,
    status: Arc<Mutex<AutosaveStatus>>,
    compact: Sender<Edit>,
) {
    while let Ok(first) = rx.recv() {
        let mut maps = None;
        let mut waiters = Vec::new();
        let mut next = Some(first);
        while let Some(job) = next {
            match job {
                MapsJob::Maps(m) => maps = Some(m),
                MapsJob::Flush(w) => waiters.push(w),
            }
            next = rx.try_recv().ok();
        }
        if let Some(snapshot) = maps {
            set_status(&status, |s| s.maps_writing = true);
            let text = snapshot().to_json();
            let path = paths.maps();
            let result = create_dir(&paths).and_then(|()| {
                // In 1 MiB steps, so an annotation's journal fsync never waits behind a whole
                // map's dirty pages.
                crate::session::fsutil::write_atomic_in_chunks(&path, text.as_bytes(), 1 << 20)
                    .map_err(|e| format!("autosave to {}: {e}", path.display()))
            });
            set_status(&status, |s| s.maps_writing = false);
            match result {
                Ok(()) => {
                    set_status(&status, |s| {
                        s.maps_saved = Some(chrono::Local::now());
                        s.error = None;
                    });
                    // A full autosave landed: a good moment to fold the journal into the base.
                    let _ = compact.send(Edit::Compact);
                }
                Err(e) => {
                    tracing::error!("{e}");
                    set_status(&status, |s| s.error = Some(e));
                }
            }
        }
        for w in waiters {
            let _ = w.send(());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::annotations::Edit;

    fn session_with_victim(note: &str) -> Session {
        let mut s = Session::default();
        let now = chrono::DateTime::from_timestamp(1_760_000_000, 0).unwrap();
        let v = s
            .annotations
            .apply(
                Edit::AddVictim {
                    x: 1.0,
                    y: 2.0,
                    robot_id: Some("sim1".into()),
                },
                now,
            )
            .unwrap();
        s.annotations
            .apply(
                Edit::SetNote {
                    id: v,
                    note: note.into(),
                },
                now,
            )
            .unwrap();
        s
    }

    #[test]
    fn autosave_then_crash_offers_restore_and_clean_exit_does_not() {
        let dir = tempfile::tempdir().unwrap();
        let paths = AutosavePaths::in_dir(dir.path().join("data"));
        assert!(find_restorable(&paths).is_none());
        {
            let saver = Autosaver::start(paths.clone());
            for note in ["c", "co", "conscious"] {
                saver.save_annotations(&session_with_victim(note));
            }
            saver.flush();
            assert!(saver.status().annotations_saved.is_some());
            // Dropped without finish_clean: like a crash, the file stays.
        }
        let offer = find_restorable(&paths).expect("offer after a crash");
        assert_eq!(offer.markers, Some(1));
        let l = load_autosave(&paths).unwrap();
        assert_eq!(l.session.annotations.markers()[0].note, "conscious");

        let saver = Autosaver::start(paths.clone());
        saver.save_annotations(&session_with_victim("after"));
        saver.finish_clean().unwrap();
        assert!(find_restorable(&paths).is_none());
        let last = Session::load(&paths.last_exit()).unwrap();
        assert_eq!(last.session.annotations.markers()[0].note, "after");
    }

    #[test]
    fn maps_merge_into_the_restored_session_and_a_broken_maps_file_only_warns() {
        let dir = tempfile::tempdir().unwrap();
        let paths = AutosavePaths::in_dir(dir.path());
        let mut light = session_with_victim("x");
        light.robots.push(crate::session::RobotRecord {
            id: "sim1".into(),
            ..Default::default()
        });
        let saver = Autosaver::start(paths.clone());
        saver.save_annotations(&light);
        saver.save_maps(Box::new(|| {
            let mut m = Session::default();
            let mut path = crate::mapping::trajectory::Trajectory::new();
            path.push(0.0, crate::mapping::geometry::Pose2::new(1.0, 2.0, 0.0));
            m.robots.push(crate::session::RobotRecord {
                id: "sim1".into(),
                path,
                ..Default::default()
            });
            m
        }));
        saver.flush();
        let l = load_autosave(&paths).unwrap();
        assert_eq!(l.session.robots.len(), 1);
        assert_eq!(l.session.robots[0].path.len(), 1);
        std::fs::write(paths.maps(), b"{ broken").unwrap();
        let l = load_autosave(&paths).unwrap();
        assert_eq!(l.session.annotations.markers().len(), 1);
        assert!(
            l.warnings[0].contains("maps autosave not restored"),
            "{:?}",
            l.warnings
        );
        discard_autosave(&paths).unwrap();
        assert!(find_restorable(&paths).is_none());
        let kept = std::fs::read_dir(dir.path())
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .starts_with("discarded-")
            })
            .count();
        // The base, its journal and the maps.
        assert_eq!(kept, 3, "declined autosaves are kept, not deleted");
    }

    #[test]
    fn write_errors_are_reported() {
        let dir = tempfile::tempdir().unwrap();
        // A file where the directory should be: every write fails.
        let blocker = dir.path().join("data");
        std::fs::write(&blocker, b"").unwrap();
        let saver = Autosaver::start(AutosavePaths::in_dir(&blocker));
        saver.save_annotations(&Session::default());
        saver.flush();
        let err = saver.status().error.expect("error reported");
        assert!(err.contains("data"), "{err}");
    }

    #[test]
    fn every_edit_is_a_journal_line_replayed_on_restore() {
        let dir = tempfile::tempdir().unwrap();
        let paths = AutosavePaths::in_dir(dir.path());
        let saver = Autosaver::start(paths.clone());
        let mut s = session_with_victim("first");
        saver.save_annotations(&s);
        saver.flush();
        let now = chrono::DateTime::from_timestamp(1_760_000_100, 0).unwrap();
        let mut ids = Vec::new();
        for k in 0..5 {
            let id = s
                .annotations
                .apply(
                    Edit::AddFeature {
                        feature: crate::session::annotations::FeatureKind::Stairs,
                        x: f64::from(k),
                        y: 0.0,
                        robot_id: None,
                    },
                    now,
                )
                .unwrap();
            ids.push(id);
            saver.save_annotations(&s);
            saver.flush();
        }
        s.annotations
            .apply(Edit::Delete { id: ids[1] }, now)
            .unwrap();
        s.mission.name = "Drill".into();
        saver.save_annotations(&s);
        saver.flush();
        let status = saver.status();
        assert!(status.annotation_latency_ms.is_some());
        drop(saver);
        let journal = std::fs::read_to_string(paths.journal()).unwrap();
        assert_eq!(journal.lines().count(), 6, "{journal}");
        // Each line carries only what changed.
        assert!(journal.lines().next().unwrap().len() < 600, "{journal}");
        let l = load_autosave(&paths).unwrap();
        assert_eq!(l.session.annotations.markers(), s.annotations.markers());
        assert_eq!(l.session.mission.name, "Drill");
        assert!(l.warnings.is_empty(), "{:?}", l.warnings);
        assert_eq!(find_restorable(&paths).unwrap().markers, Some(5));

        // A torn last line (power cut mid-append): everything before it comes back.
        let mut torn = journal.clone();
        torn.push_str("{\"seq\": 99, \"markers\": [{\"id\"");
        std::fs::write(paths.journal(), torn).unwrap();
        let l = load_autosave(&paths).unwrap();
        assert_eq!(l.session.annotations.markers(), s.annotations.markers());
        assert!(l.warnings[0].contains("line 7"), "{:?}", l.warnings);
    }

    #[test]
    fn markers_travel_whole_so_new_fields_need_no_journal_change() {
        let before = serde_json::json!({
            "format": "x", "annotations": { "markers": [ { "id": 1, "note": "a" } ], "next_id": 2 }
        });
        let after = serde_json::json!({
            "format": "x", "annotations": { "markers": [
                { "id": 1, "note": "a", "evidence": { "robot": "r1", "thumbnail": "..." } },
                { "id": 2, "note": "b", "status": "rescued" }
            ], "next_id": 3 }
        });
        let entry = journal_entry(&before, &after, 1).unwrap();
        assert!(entry.get("session").is_some(), "next_id changed");
        let mut state = before.clone();
        apply_entry(&mut state, &entry);
        assert_eq!(state, after);
        assert_eq!(journal_entry(&after, &after, 2), None);
    }

    #[test]
    fn a_maps_autosave_folds_the_journal_into_the_base_and_a_clean_exit_leaves_none() {
        let dir = tempfile::tempdir().unwrap();
        let paths = AutosavePaths::in_dir(dir.path());
        let saver = Autosaver::start(paths.clone());
        saver.save_annotations(&session_with_victim("a"));
        saver.save_annotations(&session_with_victim("ab"));
        saver.flush();
        saver.save_annotations(&session_with_victim("abc"));
        saver.flush();
        assert!(std::fs::metadata(paths.journal()).unwrap().len() > 0);
        saver.save_maps(Box::new(Session::default));
        saver.flush();
        // The compaction request is queued behind the maps write: flush once more.
        saver.flush();
        assert_eq!(std::fs::metadata(paths.journal()).unwrap().len(), 0);
        let base = Session::load(&paths.annotations()).unwrap();
        assert_eq!(base.session.annotations.markers()[0].note, "abc");
        saver.finish_clean().unwrap();
        assert!(!paths.journal().exists());
        assert!(find_restorable(&paths).is_none());
    }

    #[test]
    fn recent_files_are_deduplicated_newest_first() {
        let dir = tempfile::tempdir().unwrap();
        let paths = AutosavePaths::in_dir(dir.path());
        let mut r = RecentFiles::load(&paths);
        assert!(r.files.is_empty());
        for k in 0..10 {
            r.add(Path::new(&format!("/nonexistent/s{k}.json")));
        }
        r.add(Path::new("/nonexistent/s3.json"));
        assert_eq!(r.files.len(), RECENT_MAX);
        assert_eq!(r.files[0], Path::new("/nonexistent/s3.json"));
        r.save(&paths).unwrap();
        assert_eq!(RecentFiles::load(&paths), r);
    }
}
