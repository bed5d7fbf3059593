//! Crash safety: the session is autosaved to the app data directory, and the next start offers to
//! restore it if the station did not exit cleanly.
//!
//! # Files (in [`data_dir`])
//! - `autosave.json`: a session file (see docs/FORMATS.md) with the mission, the annotations and
//!   the robots' names, without maps. Rewritten after every annotation change: it is small, so this
//!   costs about a millisecond, on a writer thread.
//! - `autosave-maps.json`: a session file with the robots' map layers and paths only. Rewritten
//!   periodically and on exit (maps are large and the robot resends them anyway).
//! - `recent.json`: recently opened / saved session files.
//!
//! Every write is atomic (temp file, fsync, rename), so a kill at any moment leaves either the
//! previous or the new version, never half a file.
//!
//! # Restore detection
//! A clean exit renames `autosave*.json` to `last-exit*.json`. So an `autosave.json` present at
//! start means the previous run crashed or was killed: the station offers to restore it. If the
//! operator declines, the files are renamed `discarded-<time>*.json`, never deleted.
//!
//! The directory is `$RESCUE_STATION_DATA_DIR` when set (tests use a temp dir), else the platform
//! data dir (`~/.local/share/rescue-station` on Linux).

use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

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
    let meta = std::fs::metadata(&path).ok()?;
    let modified = meta
        .modified()
        .ok()
        .map(chrono::DateTime::<chrono::Local>::from);
    let loaded = Session::load(&path).ok();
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
    let mut loaded = Session::load(&paths.annotations())?;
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
        &paths.maps(),
        &paths.dir.join(format!("discarded-{stamp}-maps.json")),
    )
}

/// A clean exit: the autosave becomes `last-exit*.json`, so the next start does not offer it.
pub fn mark_clean_exit(paths: &AutosavePaths) -> std::io::Result<()> {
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

enum Job {
    Annotations(String),
    Maps(MapsSnapshot),
    Flush(Sender<()>),
    CleanExit(Sender<std::io::Result<()>>),
}

/// Writes autosaves on a background thread so the GUI never waits on the disk. Requests coalesce:
/// if the operator types faster than the disk writes, only the latest text is written.
pub struct Autosaver {
    paths: AutosavePaths,
    tx: Option<Sender<Job>>,
    thread: Option<JoinHandle<()>>,
    status: Arc<Mutex<AutosaveStatus>>,
}

/// What the writer has done, for the status bar.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AutosaveStatus {
    /// When the annotations were last written.
    pub annotations_saved: Option<chrono::DateTime<chrono::Local>>,
    /// When the maps were last written.
    pub maps_saved: Option<chrono::DateTime<chrono::Local>>,
    /// The last write error, cleared by the next successful write.
    pub error: Option<String>,
}

impl Autosaver {
    /// Starts the writer for a data directory (created if missing).
    pub fn start(paths: AutosavePaths) -> Self {
        let (tx, rx) = mpsc::channel();
        let status = Arc::new(Mutex::new(AutosaveStatus::default()));
        let thread = {
            let paths = paths.clone();
            let status = Arc::clone(&status);
            std::thread::Builder::new()
                .name("autosave".into())
                .spawn(move || writer(paths, rx, status))
                .map_err(|e| tracing::error!("cannot start the autosave thread: {e}"))
                .ok()
        };
        Self {
            paths,
            tx: thread.is_some().then_some(tx),
            thread,
            status,
        }
    }

    /// The files written.
    pub fn paths(&self) -> &AutosavePaths {
        &self.paths
    }

    /// Queues the light session (annotations, mission).
    pub fn save_annotations(&self, light_session: &Session) {
        self.send(Job::Annotations(light_session.to_json()));
    }

    /// Queues a maps snapshot.
    pub fn save_maps(&self, snapshot: MapsSnapshot) {
        self.send(Job::Maps(snapshot));
    }

    /// Waits until everything queued is on disk.
    pub fn flush(&self) {
        let (tx, rx) = mpsc::channel();
        self.send(Job::Flush(tx));
        let _ = rx.recv();
    }

    /// Writes what is queued, then marks the exit clean (see the module docs).
    pub fn finish_clean(&self) -> std::io::Result<()> {
        let (tx, rx) = mpsc::channel();
        self.send(Job::CleanExit(tx));
        rx.recv().unwrap_or_else(|_| mark_clean_exit(&self.paths))
    }

    /// The writer's status.
    pub fn status(&self) -> AutosaveStatus {
        self.status.lock().map(|s| s.clone()).unwrap_or_default()
    }

    fn send(&self, job: Job) {
        let sent = self.tx.as_ref().is_some_and(|tx| tx.send(job).is_ok());
        if !sent && let Ok(mut s) = self.status.lock() {
            s.error = Some("the autosave writer is not running".into());
        }
    }
}

impl Drop for Autosaver {
    fn drop(&mut self) {
        // Closing the channel ends the writer after it wrote what was queued.
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn writer(paths: AutosavePaths, rx: Receiver<Job>, status: Arc<Mutex<AutosaveStatus>>) {
    let set = |f: &dyn Fn(&mut AutosaveStatus)| {
        if let Ok(mut s) = status.lock() {
            f(&mut s);
        }
    };
    let write = |path: &Path, bytes: &[u8]| -> Result<(), String> {
        std::fs::create_dir_all(&paths.dir).map_err(|e| format!("{}: {e}", paths.dir.display()))?;
        crate::session::fsutil::write_atomic(path, bytes)
            .map_err(|e| format!("autosave to {}: {e}", path.display()))
    };
    while let Ok(first) = rx.recv() {
        // Coalesce everything already queued: only the newest of each kind is written.
        let mut annotations = None;
        let mut maps = None;
        let mut waiters = Vec::new();
        let mut clean_exit = Vec::new();
        let mut next = Some(first);
        while let Some(job) = next {
            match job {
                Job::Annotations(text) => annotations = Some(text),
                Job::Maps(m) => maps = Some(m),
                Job::Flush(w) => waiters.push(w),
                Job::CleanExit(w) => clean_exit.push(w),
            }
            next = rx.try_recv().ok();
        }
        if let Some(text) = annotations {
            match write(&paths.annotations(), text.as_bytes()) {
                Ok(()) => set(&|s| {
                    s.annotations_saved = Some(chrono::Local::now());
                    s.error = None;
                }),
                Err(e) => {
                    tracing::error!("{e}");
                    set(&|s| s.error = Some(e.clone()));
                }
            }
        }
        if let Some(snapshot) = maps {
            let text = snapshot().to_json();
            match write(&paths.maps(), text.as_bytes()) {
                Ok(()) => set(&|s| {
                    s.maps_saved = Some(chrono::Local::now());
                    s.error = None;
                }),
                Err(e) => {
                    tracing::error!("{e}");
                    set(&|s| s.error = Some(e.clone()));
                }
            }
        }
        for w in waiters {
            let _ = w.send(());
        }
        for w in clean_exit {
            let _ = w.send(mark_clean_exit(&paths));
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
        assert_eq!(kept, 2, "declined autosaves are kept, not deleted");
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
