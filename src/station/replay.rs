//! Replay of a recorded run through the embedded fallback mapper, with play/pause, speed and seek.
//!
//! The whole log is read into memory first (on a loader thread, with progress: the logs of a
//! rescue run are tens of megabytes at most). Replay then runs on the GUI thread under a time budget
//! per frame, so the window stays responsive however fast the replay goes. Seeking forward inserts
//! the scans up to the target; seeking backwards re-maps from the start up to the target (the mapper
//! inserts a whole typical log in well under a second, and the budget spreads it over frames).
//!
//! Time: `position_s` is log time since the first scan. Timestamps that go backwards or are not
//! finite are clamped to the previous one, so replay time never runs backwards.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crate::logs::{LogEvent, LogOptions, LogReader};
use crate::mapping::mapper::{ConfigError, MapperConfig};
use crate::mapping::scan::LaserScan;
use crate::mapping::scanmatch::{CorrectedMapper, PoseCorrection, ScanMatchConfig, ScanMatchError};
use crate::mapping::trajectory::Trajectory;

/// Why a log cannot be replayed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The reader failed.
    #[error(transparent)]
    Log(#[from] crate::logs::LogError),
    /// Nothing to replay.
    #[error("{0}: no laser scans in this file")]
    NoScans(PathBuf),
    /// Mapper settings refused.
    #[error("mapper settings")]
    Mapper(#[from] ConfigError),
    /// Pose-correction settings refused.
    #[error("pose correction")]
    PoseCorrection(#[from] ScanMatchError),
    /// Loading was cancelled.
    #[error("loading {0} was cancelled")]
    Cancelled(PathBuf),
    /// An MCAP recording could not be read.
    #[error(transparent)]
    Recording(#[from] crate::record::ScansError),
}

/// One camera frame of a recording, kept compressed until it is shown.
#[derive(Clone, Debug)]
pub struct ReplayFrame {
    /// Log time, seconds since the first scan (the replay clock).
    pub time_s: f64,
    /// The robot's stamp of the frame.
    pub stamp_s: f64,
    /// `jpeg` or `png`.
    pub format: String,
    /// The compressed image.
    pub data: Arc<[u8]>,
    /// The robot's pose in its map frame when it was taken.
    pub robot_pose_in_map: crate::mapping::geometry::Pose2,
}

/// A log in memory, ready to replay.
#[derive(Clone, Debug)]
pub struct ReplayLog {
    /// Display name (the file name).
    pub name: String,
    /// The file.
    pub path: PathBuf,
    /// The scans, in file order.
    pub scans: Vec<LaserScan>,
    /// Monotone time of each scan since the first one, seconds.
    pub times_s: Vec<f64>,
    /// Malformed lines skipped while reading.
    pub skipped_malformed: u64,
    /// Something the operator should know about the file (other robots in a recording, decode
    /// errors, truncation).
    pub note: Option<String>,
    /// The recorded robot's id, for recordings.
    pub robot: Option<String>,
    /// The robot's camera frames (recordings), in time order.
    pub camera: Vec<ReplayFrame>,
}

/// Scan spacing assumed for logs without usable timestamps (DP-SLAM logs have none): 10 Hz.
pub const UNTIMED_SCAN_PERIOD_S: f64 = 0.1;

impl ReplayLog {
    /// A log from scans already in memory.
    pub fn from_scans(
        name: impl Into<String>,
        path: impl Into<PathBuf>,
        scans: Vec<LaserScan>,
    ) -> Self {
        let mut times_s = Vec::with_capacity(scans.len());
        let t0 = scans.first().map(|s| s.timestamp).unwrap_or(0.0);
        let mut prev = 0.0f64;
        for s in &scans {
            let t = s.timestamp - t0;
            if t.is_finite() && t >= prev {
                prev = t;
            }
            times_s.push(prev);
        }
        // A log whose clock never moves would replay in one frame: space its scans evenly instead.
        if times_s.len() > 1 && prev <= 0.0 {
            for (k, t) in times_s.iter_mut().enumerate() {
                *t = k as f64 * UNTIMED_SCAN_PERIOD_S;
            }
        }
        Self {
            name: name.into(),
            path: path.into(),
            scans,
            times_s,
            skipped_malformed: 0,
            note: None,
            robot: None,
            camera: Vec::new(),
        }
    }

    /// The robot's clock at the first scan: log time 0.
    pub fn start_stamp(&self) -> f64 {
        self.scans
            .first()
            .map(|s| s.timestamp)
            .filter(|t| t.is_finite())
            .unwrap_or(0.0)
    }

    /// Reads the scans of an MCAP link recording (the first robot with scans when there are
    /// several; the others are named in [`ReplayLog::note`]).
    pub fn read_recording(path: &Path) -> Result<Self, ReplayError> {
        use crate::record::{ScansError, scans_of};
        let recording = crate::record::read_recording(path).map_err(ScansError::from)?;
        let (rec, others) = match scans_of(&recording, path, None) {
            Err(ScansError::Ambiguous { robots, .. }) => {
                let ids: Vec<&str> = robots.split(", ").collect();
                let first = ids.first().copied().unwrap_or_default();
                let others = ids.get(1..).unwrap_or_default().join(", ");
                (scans_of(&recording, path, Some(first))?, Some(others))
            }
            r => (r?, None),
        };
        if rec.scans.is_empty() {
            return Err(ReplayError::NoScans(path.to_path_buf()));
        }
        let file = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| path.display().to_string());
        let mut notes = Vec::new();
        if let Some(o) = others {
            notes.push(format!("replaying robot {}; also recorded: {o}", rec.robot));
        }
        if rec.decode_errors > 0 {
            notes.push(format!(
                "{} scans did not decode (first: {})",
                rec.decode_errors,
                rec.first_error.as_deref().unwrap_or("?")
            ));
        }
        if let Some(t) = &rec.truncated {
            notes.push(format!("recording truncated: {t}"));
        }
        let (frames, bad_frames) = crate::record::camera_frames(&recording, &rec.robot);
        if bad_frames > 0 {
            notes.push(format!("{bad_frames} camera frames did not decode"));
        }
        let robot = rec.robot.clone();
        let mut log = Self::from_scans(format!("{file} ({robot})"), path, rec.scans);
        let t0 = log.start_stamp();
        let mut camera: Vec<ReplayFrame> = frames
            .into_iter()
            .filter(|f| f.timestamp.is_finite())
            .map(|f| ReplayFrame {
                time_s: (f.timestamp - t0).max(0.0),
                stamp_s: f.timestamp,
                format: f.format.to_ascii_lowercase(),
                data: f.data.into(),
                robot_pose_in_map: f.robot_pose_in_map,
            })
            .collect();
        camera.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
        log.camera = camera;
        log.robot = Some(robot);
        log.note = (!notes.is_empty()).then(|| notes.join("; "));
        Ok(log)
    }

    /// Reads a Carmen or DP-SLAM log (plain or gzip), skipping malformed lines (counted).
    /// `bytes_read` follows the reading for a progress bar; setting `cancel` stops it.
    pub fn read(
        path: &Path,
        bytes_read: &AtomicU64,
        cancel: &AtomicBool,
    ) -> Result<Self, ReplayError> {
        let options = LogOptions {
            skip_malformed: true,
            ..LogOptions::default()
        };
        let mut reader = LogReader::open(path, options)?;
        let mut scans = Vec::new();
        let mut k = 0u64;
        while let Some(event) = reader.next() {
            if let LogEvent::Scan(scan) = event? {
                scans.push(scan);
            }
            k += 1;
            if k.is_multiple_of(256) {
                bytes_read.store(reader.bytes_read(), Ordering::Relaxed);
                if cancel.load(Ordering::Relaxed) {
                    return Err(ReplayError::Cancelled(path.to_path_buf()));
                }
            }
        }
        bytes_read.store(reader.bytes_read(), Ordering::Relaxed);
        if scans.is_empty() {
            return Err(ReplayError::NoScans(path.to_path_buf()));
        }
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| path.display().to_string());
        let mut log = Self::from_scans(name, path, scans);
        log.skipped_malformed = reader.stats().skipped_malformed;
        Ok(log)
    }

    /// Log time of the last scan.
    pub fn duration_s(&self) -> f64 {
        self.times_s.last().copied().unwrap_or(0.0)
    }

    /// Number of scans with time ≤ `position_s`.
    pub fn scans_until(&self, position_s: f64) -> usize {
        self.times_s.partition_point(|&t| t <= position_s)
    }
}

/// Replay speeds offered to the operator (× real time); `f64::INFINITY` = as fast as possible.
pub const SPEEDS: [f64; 7] = [0.5, 1.0, 2.0, 5.0, 10.0, 50.0, f64::INFINITY];

/// What one [`Replay::advance`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AdvanceReport {
    /// Scans inserted.
    pub inserted: usize,
    /// True when scans up to the position are still pending (the budget ran out).
    pub behind: bool,
}

/// A replay in progress: the log, the mapper it feeds and the play state.
pub struct Replay {
    log: Arc<ReplayLog>,
    config: MapperConfig,
    correction: PoseCorrection,
    match_config: ScanMatchConfig,
    mapper: CorrectedMapper,
    path: Trajectory,
    /// `graph`: the pose graph's σ (m) of the first poses of `path`, as of the last redraw.
    position_sigmas: Vec<f64>,
    next: usize,
    position_s: f64,
    playing: bool,
    speed: f64,
    run: u64,
    /// `graph`: when the grid was last redrawn from optimised poses (redraws are paced).
    last_rebuild: Option<Instant>,
    /// `graph`: the last scan's final optimisation is done (or under way in `finishing`).
    finished: bool,
    /// `graph`: the final optimisation, alignment and redraw of run `.0`, on a thread of its own
    /// (about a second for a building the size of CSAIL's); the finished mapper comes back here.
    finishing: Option<(u64, std::sync::mpsc::Receiver<CorrectedMapper>)>,
    /// `graph`: the thread the redraws run on (started with the first one), tickets are runs.
    rebuilds: Option<crate::link::fallback::Rebuilder<u64>>,
}

/// `graph` in a replay: the grid is redrawn from the optimised poses at most this often while
/// scans arrive (each redraw maps every scan so far again, on a thread of its own, and the frame
/// after it is done installs it), and once more at the end of the log.
pub const GRAPH_REBUILD_INTERVAL: Duration = Duration::from_secs(2);

impl Replay {
    /// A paused replay at the start.
    pub fn new(log: Arc<ReplayLog>, config: MapperConfig) -> Result<Self, ReplayError> {
        let correction = PoseCorrection::None;
        let match_config = ScanMatchConfig::default();
        Ok(Self {
            mapper: CorrectedMapper::new(config, correction, match_config)?,
            log,
            config,
            correction,
            match_config,
            path: Trajectory::new(),
            position_sigmas: Vec::new(),
            next: 0,
            position_s: 0.0,
            playing: false,
            speed: 1.0,
            run: 0,
            last_rebuild: None,
            finished: false,
            finishing: None,
            rebuilds: None,
        })
    }

    /// The log.
    pub fn log(&self) -> &ReplayLog {
        &self.log
    }

    /// The mapper's settings.
    pub fn config(&self) -> &MapperConfig {
        &self.config
    }

    /// How scan poses are corrected before insertion.
    pub fn pose_correction(&self) -> PoseCorrection {
        self.correction
    }

    /// Scans the matcher could not align (inserted at the odometry's pose instead).
    pub fn scans_fell_back(&self) -> u64 {
        self.mapper.stats().fell_back()
    }

    /// Switches pose correction: the map is rebuilt from the first scan up to the current position
    /// (within [`Replay::advance`]'s budget, like a backwards seek).
    pub fn set_pose_correction(&mut self, mode: PoseCorrection) {
        if mode == self.correction {
            return;
        }
        match CorrectedMapper::new(self.config, mode, self.match_config) {
            Ok(m) => {
                self.correction = mode;
                self.restart_with(m);
            }
            // The settings were validated when the replay was made (and the matcher's are the
            // defaults): keep the current map rather than fail if it ever happened.
            Err(e) => tracing::warn!("pose correction {mode} refused: {e}"),
        }
    }

    fn restart_with(&mut self, mapper: CorrectedMapper) {
        self.mapper = mapper;
        self.path = Trajectory::new();
        self.position_sigmas.clear();
        self.next = 0;
        self.run += 1;
        self.last_rebuild = None;
        self.finished = false;
        self.finishing = None;
    }

    /// Bumped each time `graph` redrew the grid from optimised poses (the path moved too): a
    /// consumer of [`Replay::grid`] must take it whole, as after a restart.
    pub fn grid_generation(&self) -> u64 {
        self.mapper.grid_generation()
    }

    /// `graph`: the pose graph's counts (closures accepted and rejected, optimisations).
    pub fn correction_stats(&self) -> &crate::mapping::scanmatch::CorrectionStats {
        self.mapper.stats()
    }

    /// `graph`: redraws the grid and the path from the optimised poses when they moved, paced by
    /// [`GRAPH_REBUILD_INTERVAL`], off the GUI thread; at the end of the log, the final
    /// optimisation and redraw here (once), so the end result is exactly `map LOG`'s.
    fn follow_the_graph(&mut self, now: Instant) {
        if self.correction != PoseCorrection::Graph {
            return;
        }
        let done = self.rebuilds.as_mut().map(|r| r.done()).unwrap_or_default();
        for (run, grid) in done {
            // A redraw of an earlier run (before a backwards seek), or one overtaken by the
            // final redraw, is dropped.
            if run == self.run
                && !self.finished
                && let Some(grid) = grid
                && self.mapper.install(grid)
            {
                self.path_from_graph();
            }
        }
        self.take_finished();
        let at_end = self.next >= self.log.scans.len();
        if at_end && !self.finished {
            self.finished = true;
            self.start_finishing();
            return;
        }
        let out = self.rebuilds.as_ref().is_some_and(|r| r.pending() > 0);
        let paced = self
            .last_rebuild
            .is_some_and(|t| now.duration_since(t) < GRAPH_REBUILD_INTERVAL);
        if self.finished || out || paced || !self.mapper.needs_rebuild() {
            return;
        }
        let Some(job) = self.mapper.rebuild_job() else {
            return;
        };
        self.last_rebuild = Some(now);
        let rebuilds = self
            .rebuilds
            .get_or_insert_with(crate::link::fallback::Rebuilder::start);
        // No thread to take it: drawn here.
        if let Some((_, Some(grid))) = rebuilds.submit(self.run, job)
            && self.mapper.install(grid)
        {
            self.path_from_graph();
        }
    }

    /// Hands the end of the run (see [`CorrectedMapper::finish`]) to a thread of its own, working
    /// on a copy: the GUI goes on drawing the map as it is until the finished one is back. Without
    /// a thread, it is done here.
    fn start_finishing(&mut self) {
        let (tx, rx) = std::sync::mpsc::channel();
        let mut mapper = self.mapper.clone();
        let spawned = std::thread::Builder::new()
            .name("replay-finish".into())
            .spawn(move || {
                mapper.finish();
                // The replay may be gone (closed or restarted): then nobody wants it.
                let _ = tx.send(mapper);
            });
        match spawned {
            Ok(_) => self.finishing = Some((self.run, rx)),
            Err(e) => {
                tracing::warn!("cannot start the replay's finishing thread ({e}): finished here");
                self.mapper.finish();
                self.path_from_graph();
            }
        }
    }

    /// Installs the finished mapper once its thread is done (only for the run it was made for).
    fn take_finished(&mut self) {
        let Some((run, rx)) = &self.finishing else {
            return;
        };
        let run = *run;
        match rx.try_recv() {
            Ok(mapper) => {
                self.finishing = None;
                if run == self.run {
                    self.mapper = mapper;
                    self.path_from_graph();
                }
            }
            Err(std::sync::mpsc::TryRecvError::Empty) => {}
            Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                // The thread died (it panicked): finish here rather than never.
                self.finishing = None;
                tracing::error!("the replay's finishing thread stopped: finished here");
                if run == self.run {
                    self.mapper.finish();
                    self.path_from_graph();
                }
            }
        }
    }

    /// `graph`: the end of the log was reached and its final optimisation is still under way.
    pub fn finishing(&self) -> bool {
        self.finishing.is_some()
    }

    fn path_from_graph(&mut self) {
        if let Some(poses) = self.mapper.trajectory() {
            self.path = poses.into_iter().collect();
            // A few milliseconds at building scale (CSAIL: 2–3 ms), once per redraw.
            self.position_sigmas = self.mapper.position_sigmas_m();
        }
    }

    /// `graph`: the pose graph's σ (m) of the path's poses as of the last redraw, one per pose
    /// of the path then (the poses mapped since have none yet); empty in the other modes.
    pub fn position_sigmas(&self) -> &[f64] {
        &self.position_sigmas
    }

    /// The grid mapped so far.
    pub fn grid(&self) -> &crate::mapping::grid::BeliefGrid {
        self.mapper.grid()
    }

    /// The path so far.
    pub fn path(&self) -> &Trajectory {
        &self.path
    }

    /// Every scan inserted so far, in log order.
    pub fn inserted_scans(&self) -> &[LaserScan] {
        self.log
            .scans
            .get(..self.next)
            .unwrap_or(self.log.scans.as_slice())
    }

    /// The last scan inserted.
    pub fn latest_scan(&self) -> Option<&LaserScan> {
        self.next.checked_sub(1).and_then(|k| self.log.scans.get(k))
    }

    /// Bumped each time mapping restarts from the first scan (a backwards seek): consumers of
    /// [`Replay::grid`] must then start over.
    pub fn run(&self) -> u64 {
        self.run
    }

    /// Scans inserted so far.
    pub fn scans_inserted(&self) -> usize {
        self.next
    }

    /// Replay position, log seconds since the first scan.
    pub fn position_s(&self) -> f64 {
        self.position_s
    }

    /// Log length in seconds.
    pub fn duration_s(&self) -> f64 {
        self.log.duration_s()
    }

    /// Position as a fraction of the log, 0..=1.
    pub fn progress(&self) -> f64 {
        let d = self.duration_s();
        if d > 0.0 {
            (self.position_s / d).clamp(0.0, 1.0)
        } else if self.next >= self.log.scans.len() {
            1.0
        } else {
            0.0
        }
    }

    /// True while playing.
    pub fn is_playing(&self) -> bool {
        self.playing
    }

    /// True once every scan is inserted.
    pub fn at_end(&self) -> bool {
        self.next >= self.log.scans.len()
    }

    /// Plays (from the start if at the end).
    pub fn play(&mut self) {
        if self.at_end() {
            self.seek(0.0);
        }
        self.playing = true;
    }

    /// Pauses.
    pub fn pause(&mut self) {
        self.playing = false;
    }

    /// Play ↔ pause.
    pub fn toggle(&mut self) {
        if self.playing {
            self.pause();
        } else {
            self.play();
        }
    }

    /// Replay speed (× real time).
    pub fn speed(&self) -> f64 {
        self.speed
    }

    /// Sets the speed; non-positive or NaN values are ignored.
    pub fn set_speed(&mut self, speed: f64) {
        if speed > 0.0 {
            self.speed = speed;
        }
    }

    /// Moves to a log time. Backwards re-maps from the start (the scans are inserted by
    /// [`Replay::advance`] within its budget).
    pub fn seek(&mut self, position_s: f64) {
        let target = if position_s.is_finite() {
            position_s.clamp(0.0, self.duration_s())
        } else {
            0.0
        };
        if self.log.scans_until(target) < self.next {
            // `config` was validated when this replay was made, so this cannot fail; keep the
            // current map rather than panic if it ever did.
            if let Ok(m) = CorrectedMapper::new(self.config, self.correction, self.match_config) {
                self.restart_with(m);
            }
        }
        self.position_s = target;
    }

    /// Moves to a fraction of the log.
    pub fn seek_fraction(&mut self, fraction: f64) {
        self.seek(fraction * self.duration_s());
    }

    /// The robot's clock at the replay position.
    pub fn time_s(&self) -> f64 {
        self.log.start_stamp() + self.position_s
    }

    /// The replay position of a moment on the robot's clock.
    pub fn position_of(&self, robot_time_s: f64) -> f64 {
        robot_time_s - self.log.start_stamp()
    }

    /// Moves to a moment on the robot's clock (a marker's time) and pauses there.
    pub fn seek_to_time(&mut self, robot_time_s: f64) {
        self.seek(self.position_of(robot_time_s));
        self.pause();
    }

    /// The camera frame at the replay position: the last one taken at or before it.
    pub fn camera_index(&self) -> Option<usize> {
        let n = self
            .log
            .camera
            .partition_point(|f| f.time_s <= self.position_s + 1e-9);
        n.checked_sub(1)
    }

    /// Advances by `wall_dt_s` seconds of wall time (when playing) and inserts the scans up to the
    /// position, stopping when `budget` is spent.
    pub fn advance(&mut self, wall_dt_s: f64, budget: Duration) -> AdvanceReport {
        if self.playing && wall_dt_s.is_finite() && wall_dt_s > 0.0 {
            self.position_s = (self.position_s + wall_dt_s * self.speed).min(self.duration_s());
        }
        let target = self.log.scans_until(self.position_s);
        let started = Instant::now();
        let mut report = AdvanceReport::default();
        while self.next < target {
            let Some(scan) = self.log.scans.get(self.next) else {
                break;
            };
            let generation = self.mapper.grid_generation();
            let outcome = self.mapper.insert_scan(scan);
            if self.mapper.grid_generation() == generation {
                self.path.push(scan.timestamp, outcome.pose);
            } else {
                // `graph` mapped its warm-up again: the path is its poses again.
                self.path_from_graph();
            }
            self.next += 1;
            report.inserted += 1;
            if started.elapsed() >= budget {
                break;
            }
        }
        // Also when nothing was inserted: a paced redraw may be due while paused.
        self.follow_the_graph(Instant::now());
        report.behind = self.next < target;
        if self.playing && self.at_end() {
            self.playing = false;
        }
        report
    }
}

/// A log being read on a background thread.
pub struct ReplayLoader {
    path: PathBuf,
    bytes_read: Arc<AtomicU64>,
    total_bytes: Option<u64>,
    cancel: Arc<AtomicBool>,
    rx: std::sync::mpsc::Receiver<Result<ReplayLog, ReplayError>>,
}

impl ReplayLoader {
    /// Starts reading the log at `path`.
    pub fn start(path: PathBuf) -> Self {
        Self::spawn(path, ReplayLog::read)
    }

    /// Starts reading the MCAP recording at `path`.
    pub fn start_recording(path: PathBuf) -> Self {
        Self::spawn(path, |p, _, _| ReplayLog::read_recording(p))
    }

    fn spawn(
        path: PathBuf,
        read: impl FnOnce(&Path, &AtomicU64, &AtomicBool) -> Result<ReplayLog, ReplayError>
        + Send
        + 'static,
    ) -> Self {
        let bytes_read = Arc::new(AtomicU64::new(0));
        let cancel = Arc::new(AtomicBool::new(false));
        let total_bytes = std::fs::metadata(&path).ok().map(|m| m.len());
        let (tx, rx) = std::sync::mpsc::channel();
        {
            let (path, bytes_read, cancel) =
                (path.clone(), Arc::clone(&bytes_read), Arc::clone(&cancel));
            let spawned = std::thread::Builder::new()
                .name("log-loader".into())
                .spawn(move || {
                    let _ = tx.send(read(&path, &bytes_read, &cancel));
                });
            if let Err(e) = spawned {
                tracing::error!("cannot start the log loader thread: {e}");
            }
        }
        Self {
            path,
            bytes_read,
            total_bytes,
            cancel,
            rx,
        }
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Fraction read, when the size is known.
    pub fn progress(&self) -> Option<f64> {
        let total = self.total_bytes.filter(|&t| t > 0)?;
        Some((self.bytes_read.load(Ordering::Relaxed) as f64 / total as f64).clamp(0.0, 1.0))
    }

    /// The result, once the loader is done.
    pub fn poll(&self) -> Option<Result<ReplayLog, ReplayError>> {
        match self.rx.try_recv() {
            Ok(r) => Some(r),
            Err(std::sync::mpsc::TryRecvError::Empty) => None,
            Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                Some(Err(ReplayError::Cancelled(self.path.clone())))
            }
        }
    }

    /// Waits for the result (tests and the CLI).
    pub fn wait(self) -> Result<ReplayLog, ReplayError> {
        self.rx
            .recv()
            .unwrap_or_else(|_| Err(ReplayError::Cancelled(self.path.clone())))
    }
}

impl Drop for ReplayLoader {
    fn drop(&mut self) {
        self.cancel.store(true, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::geometry::Pose2;
    use crate::mapping::mapper::Mapper;

    fn scans(n: usize) -> Vec<LaserScan> {
        (0..n)
            .map(|k| LaserScan {
                timestamp: 100.0 + k as f64 * 0.25,
                angle_min: -std::f64::consts::FRAC_PI_2,
                angle_increment: std::f64::consts::PI / 90.0,
                ranges: (0..91).map(|b| 1.0 + ((b + k) % 7) as f32 * 0.25).collect(),
                sensor_pose_in_map: Pose2::new(0.1 * k as f64, 0.0, 0.01 * k as f64),
                odom_pose: None,
            })
            .collect()
    }

    fn replay(n: usize) -> Replay {
        Replay::new(
            Arc::new(ReplayLog::from_scans("t", "t.log", scans(n))),
            MapperConfig::default(),
        )
        .unwrap()
    }

    fn mapped_directly(n: usize) -> crate::mapping::grid::BeliefGrid {
        let mut m = Mapper::new(MapperConfig::default()).unwrap();
        for s in scans(n) {
            m.insert_scan(&s);
        }
        m.into_grid()
    }

    #[test]
    fn playing_follows_log_time_and_speed() {
        let mut r = replay(50);
        assert_eq!(r.duration_s(), 12.25);
        // Paused at the start: only the first scan (time 0) is shown, however long we wait.
        assert_eq!(r.advance(1.0, Duration::from_secs(1)).inserted, 1);
        assert_eq!(r.advance(1.0, Duration::from_secs(1)).inserted, 0);
        r.play();
        // 1 s at 1× covers the scans at 0.0 ..= 1.0 s: five of them.
        r.advance(1.0, Duration::from_secs(1));
        assert_eq!(r.scans_inserted(), 5);
        r.set_speed(5.0);
        r.advance(1.0, Duration::from_secs(1));
        assert_eq!(r.scans_inserted(), 25);
        r.set_speed(f64::INFINITY);
        r.advance(0.016, Duration::from_secs(5));
        assert!(r.at_end() && !r.is_playing());
        assert_eq!(r.grid().first_difference(&mapped_directly(50)), None);
        assert_eq!(r.path().len(), 50);
        assert_eq!(r.progress(), 1.0);
    }

    #[test]
    fn seeking_back_remaps_to_exactly_the_prefix() {
        let mut r = replay(40);
        r.seek(r.duration_s());
        r.advance(0.0, Duration::from_secs(5));
        assert!(r.at_end());
        let run = r.run();
        r.seek(2.0); // scans at 0.0 ..= 2.0 s: 9
        assert_eq!(r.run(), run + 1);
        r.advance(0.0, Duration::from_secs(5));
        assert_eq!(r.scans_inserted(), 9);
        assert_eq!(r.grid().first_difference(&mapped_directly(9)), None);
        // Forward seek does not restart.
        r.seek_fraction(0.5);
        r.advance(0.0, Duration::from_secs(5));
        assert_eq!(r.run(), run + 1);
        assert_eq!(
            r.grid()
                .first_difference(&mapped_directly(r.scans_inserted())),
            None
        );
        r.seek(f64::NAN);
        assert_eq!(r.position_s(), 0.0);
    }

    #[test]
    fn a_zero_budget_inserts_one_scan_per_frame_and_reports_lag() {
        let mut r = replay(10);
        r.seek(r.duration_s());
        let rep = r.advance(0.0, Duration::ZERO);
        assert_eq!(
            rep,
            AdvanceReport {
                inserted: 1,
                behind: true
            }
        );
    }

    #[test]
    fn bad_timestamps_never_run_time_backwards() {
        let mut s = scans(5);
        s[2].timestamp = f64::NAN;
        s[3].timestamp = 50.0;
        let log = ReplayLog::from_scans("t", "t.log", s);
        assert_eq!(log.times_s, vec![0.0, 0.25, 0.25, 0.25, 1.0]);
        // A log with one timestamp for every scan is spaced at 10 Hz.
        let mut s = scans(3);
        for x in &mut s {
            x.timestamp = 0.0;
        }
        let log = ReplayLog::from_scans("t", "t.log", s);
        assert_eq!(log.times_s, vec![0.0, 0.1, 0.2]);
    }

    #[test]
    fn loader_reads_a_real_file_and_names_bad_ones() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("tiny.log");
        // Two FLASER lines in Carmen format: 3 beams, then x y theta odom_x odom_y odom_theta, time, host, time.
        std::fs::write(
            &p,
            "FLASER 3 1.0 1.5 2.0 0.0 0.0 0.0 0.0 0.0 0.0 1.0 host 1.0\n\
             FLASER 3 1.0 1.5 2.0 0.5 0.0 0.0 0.5 0.0 0.0 2.0 host 2.0\n",
        )
        .unwrap();
        let log = ReplayLoader::start(p).wait().unwrap();
        assert_eq!(log.scans.len(), 2);
        assert_eq!(log.name, "tiny.log");
        let empty = dir.path().join("empty.log");
        std::fs::write(&empty, "# nothing\n").unwrap();
        let e = ReplayLoader::start(empty).wait().unwrap_err();
        assert!(e.to_string().contains("no laser scans"), "{e}");
        let e = ReplayLoader::start(dir.path().join("missing.log"))
            .wait()
            .unwrap_err();
        assert!(e.to_string().contains("missing.log"), "{e}");
    }

    #[test]
    fn an_mcap_recording_replays_its_first_robot_and_names_the_others() {
        use crate::link::protocol::{self, ScanMsg, Stream};
        use crate::link::{RawKind, RawMessage};
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("run.mcap");
        let mut rec = crate::record::McapRecorder::create(&p).unwrap();
        let raw = |robot: &str, payload: Vec<u8>| RawMessage {
            key: format!("rescue/{robot}/scan"),
            robot: robot.into(),
            stream: Stream::Scan,
            kind: RawKind::Sample,
            payload,
            received: std::time::SystemTime::now(),
        };
        for (k, s) in scans(12).iter().enumerate() {
            let msg = protocol::encode(&ScanMsg::from_scan(3, k as u64, s)).unwrap();
            rec.write(&raw("alpha", msg.clone())).unwrap();
            rec.write(&raw("bravo", msg)).unwrap();
        }
        rec.write(&raw("alpha", vec![1, 2, 3])).unwrap();
        rec.finish().unwrap();
        assert_eq!(
            crate::station::source::detect_file_kind(&p).unwrap(),
            crate::station::source::FileKind::Mcap
        );

        let log = ReplayLoader::start_recording(p).wait().unwrap();
        assert_eq!(log.scans.len(), 12);
        assert_eq!(log.name, "run.mcap (alpha)");
        let note = log.note.clone().unwrap();
        assert!(
            note.contains("bravo") && note.contains("did not decode"),
            "{note}"
        );
        // Replayed to the end it is the same map as the scans mapped directly.
        let mut r = Replay::new(Arc::new(log), MapperConfig::default()).unwrap();
        r.seek(r.duration_s());
        r.advance(0.0, Duration::from_secs(5));
        assert_eq!(r.grid().first_difference(&mapped_directly(12)), None);
        let garbage = dir.path().join("bad.mcap");
        std::fs::write(&garbage, b"\x89MCAP0\r\nnot really").unwrap();
        let e = ReplayLoader::start_recording(garbage).wait().unwrap_err();
        assert!(e.to_string().contains("bad.mcap"), "{e}");
    }

    #[test]
    fn graph_replay_path_follows_the_warm_up_mapped_again() {
        use crate::mapping::scanmatch::{CorrectedMapper, ScanMatchConfig};
        use crate::sim::Arena;
        use crate::sim::robot::{
            ManualLimits, OdometryModel, PilotKind, SensorModel, SimWorld, WorldParams,
        };
        // A simulated PB9-11 with near-exact odometry: `graph` maps its warm-up again.
        let mut world = SimWorld::new(
            Arena::yellow(),
            WorldParams {
                speed: 0.3,
                seed: 7,
                pilot: PilotKind::Route,
                mapper: None,
                sensor: SensorModel::hokuyo_pb9_11(),
                odometry: OdometryModel {
                    translation_noise: 0.001,
                    rotation_noise: 0.001,
                    turn_slip: 0.0,
                    compass_noise_rad: 0.01f64.to_radians(),
                    ..OdometryModel::default()
                },
                clock_origin_unix: 0.0,
                manual: ManualLimits::default(),
            },
        )
        .unwrap();
        let mut scans = Vec::new();
        while world.time() < 120.0 {
            if let Some(frame) = world.step() {
                scans.push(frame.scan);
            }
        }
        let mut r = Replay::new(
            Arc::new(ReplayLog::from_scans(
                "precise",
                "precise.log",
                scans.clone(),
            )),
            MapperConfig::default(),
        )
        .unwrap();
        r.set_pose_correction(PoseCorrection::Graph);
        r.play();
        // A second of log at a time, until a few seconds after the replay.
        let mut after = 0;
        while after < 3 && !r.at_end() {
            r.advance(1.0, Duration::from_secs(10));
            if r.correction_stats().warm_up_replays > 0 {
                after += 1;
            }
        }
        assert_eq!(
            after,
            3,
            "the warm-up was mapped again: {:?}",
            r.correction_stats()
        );
        assert_eq!(r.correction_stats().closures_accepted, 0);
        // No pose moved since: the path shown is the mapper's poses.
        let mut offline = CorrectedMapper::new(
            MapperConfig::default(),
            PoseCorrection::Graph,
            ScanMatchConfig::default(),
        )
        .unwrap();
        for scan in scans.iter().take(r.scans_inserted()) {
            offline.insert_scan(scan);
        }
        assert_eq!(r.path().poses(), offline.trajectory().unwrap().as_slice());
    }
}
