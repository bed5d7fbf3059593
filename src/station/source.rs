//! Where the station's robot data comes from: the seam between the GUI and the inputs.
//!
//! Every source pushes into [`AppState::robots`] the same way (grids by changed tiles, paths by
//! appended poses), so the map view, the autosave and the session files do not care whether the
//! data is live, replayed or loaded from a file.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use crate::mapping::mapper::MapperConfig;
use crate::mapping::scan::LaserScan;
use crate::session::LayerSource;
use crate::station::app_state::{AppState, NoticeLevel, RobotView};
use crate::station::replay::{Replay, ReplayLoader, ReplayLog};

/// Name of the fallback-mapper layer of a replayed log.
pub const REPLAY_LAYER: &str = "fallback (log)";

/// The kind of source, for the status bar and the badge.
#[derive(Clone, Debug, PartialEq)]
pub enum SourceStatus {
    /// Nothing feeds robots (a saved session, or an empty station).
    Idle,
    /// A log is being read.
    Loading {
        /// The file.
        name: String,
        /// Fraction read, if known.
        progress: Option<f64>,
    },
    /// A log is replayed.
    Replay {
        /// The file.
        name: String,
    },
    /// The live robot link.
    Live {
        /// Where it connects / listens.
        endpoint: String,
        /// True when the robot is the station's built-in simulated one.
        simulated: bool,
        /// Robots present on the link.
        present: usize,
        /// Robots known.
        known: usize,
        /// How the link is protected: [`LinkSecurity::Unsecured`] shows the UNSECURED LINK badge.
        ///
        /// [`LinkSecurity::Unsecured`]: crate::link::zenoh_cfg::LinkSecurity::Unsecured
        security: crate::link::zenoh_cfg::LinkSecurity,
    },
}

/// What a file given to Open is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FileKind {
    /// A Rescue Station session (JSON).
    Session,
    /// An MCAP recording.
    Mcap,
    /// A Carmen / DP-SLAM log.
    Log,
}

/// Decides what a file is: JSON starting with `{` → session, the MCAP magic → recording, anything
/// else → a log for the log reader (which names the problem if it is not one).
pub fn detect_file_kind(path: &Path) -> std::io::Result<FileKind> {
    use std::io::Read;
    let mut head = [0u8; 64];
    let mut f = std::fs::File::open(path)?;
    let n = f.read(&mut head)?;
    let head = head.get(..n).unwrap_or_default();
    if head.starts_with(b"\x89MCAP") {
        return Ok(FileKind::Mcap);
    }
    if head.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{') {
        return Ok(FileKind::Session);
    }
    Ok(FileKind::Log)
}

/// A replayed log: loading, then replaying.
pub struct ReplaySource {
    robot_id: String,
    path: PathBuf,
    state: ReplayState,
    config: MapperConfig,
    synced_run: Option<u64>,
    synced_grid: Option<u64>,
    pending_seek: Option<f64>,
    showing_moment: bool,
    camera: CameraSync,
}

/// Which recorded camera frame the robot view shows, and when one was last decoded.
#[derive(Default)]
struct CameraSync {
    shown: Option<usize>,
    decoded_at: Option<std::time::Instant>,
}

/// While playing, recorded camera frames are decoded at most this often (on the GUI thread: a
/// 320×240 JPEG takes a millisecond or two); paused or seeking, the frame at the position always.
const REPLAY_CAMERA_PERIOD: Duration = Duration::from_millis(100);

enum ReplayState {
    Loading(ReplayLoader),
    Ready(Box<Replay>),
    Failed,
}

impl ReplaySource {
    /// Starts reading `path` in the background; replay starts playing once it is read.
    pub fn open(path: PathBuf, config: MapperConfig) -> Self {
        let robot_id = format!(
            "log:{}",
            path.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        );
        Self {
            robot_id,
            state: ReplayState::Loading(ReplayLoader::start(path.clone())),
            path,
            config,
            synced_run: None,
            synced_grid: None,
            pending_seek: None,
            showing_moment: false,
            camera: CameraSync::default(),
        }
    }

    /// Starts reading an MCAP link recording in the background; its scans are replayed through
    /// the fallback mapper like a log.
    pub fn open_recording(path: PathBuf, config: MapperConfig) -> Self {
        let robot_id = format!(
            "mcap:{}",
            path.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        );
        Self {
            robot_id,
            state: ReplayState::Loading(ReplayLoader::start_recording(path.clone())),
            path,
            config,
            synced_run: None,
            synced_grid: None,
            pending_seek: None,
            showing_moment: false,
            camera: CameraSync::default(),
        }
    }

    /// A replay of a log already in memory (tests, benchmarks).
    pub fn from_log(
        log: ReplayLog,
        config: MapperConfig,
    ) -> Result<Self, crate::station::replay::ReplayError> {
        let robot_id = format!("log:{}", log.name);
        let path = log.path.clone();
        Ok(Self {
            robot_id,
            path,
            state: ReplayState::Ready(Box::new(Replay::new(Arc::new(log), config)?)),
            config,
            synced_run: None,
            synced_grid: None,
            pending_seek: None,
            showing_moment: false,
            camera: CameraSync::default(),
        })
    }

    /// The file replayed.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Shows a moment on the robot's clock (a marker's time): at once when the file is read,
    /// else as soon as it is; the replay pauses there.
    pub fn show_time(&mut self, robot_time_s: f64) {
        self.showing_moment = true;
        match &mut self.state {
            ReplayState::Ready(r) => r.seek_to_time(robot_time_s),
            _ => self.pending_seek = Some(robot_time_s),
        }
    }

    /// The replay, once loaded.
    pub fn replay(&self) -> Option<&Replay> {
        match &self.state {
            ReplayState::Ready(r) => Some(r),
            _ => None,
        }
    }

    /// The replay, once loaded, for the controls.
    pub fn replay_mut(&mut self) -> Option<&mut Replay> {
        match &mut self.state {
            ReplayState::Ready(r) => Some(r),
            _ => None,
        }
    }

    /// The robot the replay feeds.
    pub fn robot_id(&self) -> &str {
        &self.robot_id
    }

    fn pump(&mut self, state: &mut AppState, wall_dt_s: f64, budget: Duration) -> bool {
        if let ReplayState::Loading(loader) = &self.state {
            let Some(result) = loader.poll() else {
                return true;
            };
            match result.and_then(|log| {
                if let Some(note) = &log.note {
                    state.notify(NoticeLevel::Warning, format!("{}: {note}", log.name));
                }
                if log.skipped_malformed > 0 {
                    state.notify(
                        NoticeLevel::Warning,
                        format!(
                            "{}: skipped {} malformed lines",
                            log.name, log.skipped_malformed
                        ),
                    );
                }
                Replay::new(Arc::new(log), self.config)
            }) {
                Ok(mut r) => {
                    match self.pending_seek.take() {
                        Some(t) => r.seek_to_time(t),
                        None => r.play(),
                    }
                    self.state = ReplayState::Ready(Box::new(r));
                }
                Err(e) => {
                    state.notify(
                        NoticeLevel::Error,
                        format!("cannot replay: {}", crate::report::Chain(&e)),
                    );
                    self.state = ReplayState::Failed;
                    return false;
                }
            }
        }
        let ReplayState::Ready(replay) = &mut self.state else {
            return false;
        };
        let report = replay.advance(wall_dt_s, budget);
        let first_sync = self.synced_run.is_none();
        let restarted = self.synced_run != Some(replay.run());
        self.synced_run = Some(replay.run());
        // `graph` redrew its grid and path from optimised poses: both are taken whole.
        let regridded = restarted || self.synced_grid != Some(replay.grid_generation());
        self.synced_grid = Some(replay.grid_generation());
        let log_name = replay.log().name.clone();
        let log_path = replay.log().path.display().to_string();
        let robot = state.robot_entry(&self.robot_id, &log_name);
        sync_robot(robot, replay, restarted, regridded, &log_path);
        sync_camera(robot, replay, &mut self.camera, &self.robot_id);
        if first_sync && let Some(k) = state.robot_index(&self.robot_id) {
            state.select_robot(k);
            // Opened to show a moment (a marker's), the view stays on it.
            state.follow = !self.showing_moment;
        }
        // The end of a `graph` run is finished on its own thread: look again until it is back.
        replay.is_playing() || report.behind || report.inserted > 0 || replay.finishing()
    }
}

fn sync_camera(robot: &mut RobotView, replay: &Replay, sync: &mut CameraSync, robot_id: &str) {
    let index = replay.camera_index();
    if index == sync.shown {
        return;
    }
    let Some(k) = index else {
        robot.camera = None;
        sync.shown = None;
        return;
    };
    let now = std::time::Instant::now();
    let due = !replay.is_playing()
        || sync
            .decoded_at
            .is_none_or(|t| now.saturating_duration_since(t) >= REPLAY_CAMERA_PERIOD);
    let Some(f) = replay.log().camera.get(k).filter(|_| due) else {
        return;
    };
    sync.shown = index;
    sync.decoded_at = Some(now);
    let topic = format!("{robot_id} camera");
    match crate::mapping::camera::CameraFrame::decode_from(
        topic,
        k as u64 + 1,
        f.stamp_s,
        now,
        &f.format,
        f.data.clone(),
    ) {
        Ok(mut frame) => {
            frame.robot_pose_in_map = Some(f.robot_pose_in_map);
            robot.camera = Some(Arc::new(frame));
        }
        Err(e) => tracing::debug!("recorded camera frame {k}: {e}"),
    }
}

/// Most scans a frame counts as searched: a fast replay can insert hundreds at once, and the
/// searched-area overlay must not take the frame that the mapper was budgeted.
const MAX_SCANS_NOTED_PER_FRAME: usize = 256;

/// Counts every scan the replay inserted since the last frame as searched (not only the one
/// shown), so ages stay true at any replay speed; a restart starts the coverage over.
fn note_replayed_scans(robot: &mut RobotView, inserted: &[LaserScan], restarted: bool) {
    let Some(newest) = inserted.last() else {
        robot.latest_scan = None;
        return;
    };
    if restarted {
        robot.coverage.clear();
        robot.latest_scan = None;
    }
    // The scans after the one noted last frame (found from the end: usually a few back).
    let from = robot.latest_scan.as_ref().map_or(0, |last| {
        inserted
            .iter()
            .rposition(|s| s.timestamp == last.timestamp)
            .map_or(0, |k| k + 1)
    });
    let new = inserted.get(from..).unwrap_or_default();
    if new.is_empty() {
        return;
    }
    let skipped = new.len().saturating_sub(MAX_SCANS_NOTED_PER_FRAME);
    if skipped > 0 {
        tracing::debug!("searched area: {skipped} replayed scans in one frame not counted");
    }
    for s in new.iter().skip(skipped) {
        robot.coverage.add_scan(s);
    }
    robot.latest_scan = Some(newest.clone());
}

fn sync_robot(
    robot: &mut RobotView,
    replay: &Replay,
    restarted: bool,
    regridded: bool,
    log_path: &str,
) {
    let cfg = replay.config();
    let source = LayerSource::Log {
        path: log_path.to_string(),
    };
    if let Some(layer) = robot.layer_mut(REPLAY_LAYER, source, cfg.resolution, cfg.max_belief) {
        if regridded {
            layer.replace_grid(replay.grid().clone());
        } else {
            layer.sync_from(replay.grid());
        }
    }
    let poses = replay.path().poses();
    if regridded || robot.path.len() > poses.len() {
        robot.path = replay.path().clone();
        robot.position_sigmas_m = replay.position_sigmas().to_vec();
    } else {
        for p in poses.iter().skip(robot.path.len()) {
            robot.path.push(p.timestamp, p.pose);
        }
    }
    if robot.start.is_none() {
        robot.start = replay.log().scans.first().map(|s| s.sensor_pose_in_map);
    }
    note_replayed_scans(robot, replay.inserted_scans(), restarted);
    robot.timeline = Some(crate::station::app_state::Timeline {
        time_s: replay.time_s(),
        offset_s: Some(replay.position_s()),
        recording: Some(replay.log().path.clone()),
        replay: true,
    });
    robot.frame_of.clone_from(&replay.log().robot);
}

/// The station's data source.
#[derive(Default)]
pub enum Source {
    /// Nothing feeds the robots.
    #[default]
    Idle,
    /// A recorded log through the fallback mapper.
    Replay(Box<ReplaySource>),
    /// The live robot link (and maybe the built-in simulated robot).
    Live(Box<crate::station::live::LiveSource>),
    /// A ROS 2 robot over rmw_zenoh (or zenoh-bridge-ros2dds).
    Ros2(Box<crate::station::ros2_live::Ros2Live>),
}

impl Source {
    /// Brings new data into the state: at most `budget` of mapping work. Returns true while the
    /// source expects more data soon (the GUI keeps repainting).
    pub fn pump(&mut self, state: &mut AppState, wall_dt_s: f64, budget: Duration) -> bool {
        match self {
            Source::Idle => false,
            Source::Replay(r) => r.pump(state, wall_dt_s, budget),
            Source::Live(l) => l.pump(state),
            Source::Ros2(r) => r.pump(state),
        }
    }

    /// For the status bar.
    pub fn status(&self) -> SourceStatus {
        match self {
            Source::Idle => SourceStatus::Idle,
            Source::Replay(r) => match &r.state {
                ReplayState::Loading(l) => SourceStatus::Loading {
                    name: l.path().display().to_string(),
                    progress: l.progress(),
                },
                ReplayState::Ready(p) => SourceStatus::Replay {
                    name: p.log().name.clone(),
                },
                ReplayState::Failed => SourceStatus::Idle,
            },
            Source::Live(l) => {
                let (present, known) = l.presence();
                SourceStatus::Live {
                    endpoint: l.endpoint().to_string(),
                    simulated: l.is_simulated(),
                    present,
                    known,
                    security: l.security(),
                }
            }
            Source::Ros2(r) => {
                let (present, known) = r.presence();
                SourceStatus::Live {
                    endpoint: r.endpoint().to_string(),
                    simulated: false,
                    present,
                    known,
                    security: r.security(),
                }
            }
        }
    }

    /// True when this source can send commands to robot `robot_id`.
    pub fn drives(&self, robot_id: &str) -> bool {
        match self {
            Source::Idle | Source::Replay(_) => false,
            Source::Live(l) => l.knows_robot(robot_id),
            Source::Ros2(r) => r.robot_id() == robot_id,
        }
    }

    /// Sends a teleoperation set-point, if this source reaches `robot_id`.
    pub fn send_command(
        &mut self,
        robot_id: &str,
        twist: crate::station::teleop::Twist,
    ) -> Option<Result<(), crate::station::teleop::SinkError>> {
        if !self.drives(robot_id) {
            return None;
        }
        match self {
            Source::Idle | Source::Replay(_) => None,
            Source::Live(l) => Some(l.send_command(robot_id, twist)),
            Source::Ros2(r) => Some(r.send_command(twist)),
        }
    }

    /// The replay source (loading or ready), when this is one.
    pub fn replay_source_mut(&mut self) -> Option<&mut ReplaySource> {
        match self {
            Source::Replay(r) => Some(r),
            Source::Idle | Source::Live(_) | Source::Ros2(_) => None,
        }
    }

    /// The replay controls' target, when replaying.
    pub fn replay_mut(&mut self) -> Option<&mut Replay> {
        match self {
            Source::Replay(r) => r.replay_mut(),
            Source::Idle | Source::Live(_) | Source::Ros2(_) => None,
        }
    }
}

/// The sources as one [`crate::station::teleop::CommandSink`]: each set-point goes to the source that
/// reaches its robot.
pub struct SourcesSink<'a>(pub &'a mut Vec<Source>);

impl crate::station::teleop::CommandSink for SourcesSink<'_> {
    fn send(
        &mut self,
        robot_id: &str,
        twist: crate::station::teleop::Twist,
    ) -> Result<(), crate::station::teleop::SinkError> {
        self.0
            .iter_mut()
            .find_map(|s| s.send_command(robot_id, twist))
            .unwrap_or_else(|| {
                Err(crate::station::teleop::SinkError::new(format!(
                    "no link reaches {robot_id}"
                )))
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::geometry::Pose2;
    use crate::mapping::scan::LaserScan;

    fn log(n: usize) -> ReplayLog {
        let scans = (0..n)
            .map(|k| LaserScan {
                timestamp: k as f64,
                angle_min: -1.5,
                angle_increment: 0.05,
                ranges: vec![2.0; 61],
                sensor_pose_in_map: Pose2::new(0.2 * k as f64, 0.0, 0.0),
                odom_pose: None,
            })
            .collect();
        ReplayLog::from_scans("run.log", "/tmp/run.log", scans)
    }

    #[test]
    fn every_replayed_scan_counts_as_searched_even_many_per_frame() {
        let log = log(20);
        let mut robot = RobotView::new("log:run.log", "run.log");
        let scans = &log.scans;
        // Three scans in the first frame, fourteen more in the next: all are counted, once.
        note_replayed_scans(&mut robot, &scans[..3], false);
        assert_eq!(robot.coverage.scans(), 3);
        note_replayed_scans(&mut robot, &scans[..17], false);
        assert_eq!(robot.coverage.scans(), 17);
        note_replayed_scans(&mut robot, &scans[..17], false);
        assert_eq!(
            robot.coverage.scans(),
            17,
            "a frame with no new scan adds nothing"
        );
        assert_eq!(robot.latest_scan.as_ref().map(|s| s.timestamp), Some(16.0));
        // The robot (0.2 m per scan) stands in square (0, 0) up to scan 4, which came in the
        // second frame: counting only the frame's newest scan would leave it at scan 2.
        let first = crate::mapping::coverage::Square::containing(0.0, 0.0).unwrap();
        assert_eq!(robot.coverage.age_s(first), Some(16.0 - 4.0));
        // A restart (seek back) starts over.
        note_replayed_scans(&mut robot, &scans[..2], true);
        assert_eq!(robot.coverage.scans(), 2);
        note_replayed_scans(&mut robot, &[], true);
        assert!(robot.latest_scan.is_none());
    }

    #[test]
    fn replay_feeds_a_robot_layer_path_and_scan() {
        let mut state = AppState::new();
        let mut src = Source::Replay(Box::new(
            ReplaySource::from_log(log(20), MapperConfig::default()).unwrap(),
        ));
        if let Some(r) = src.replay_mut() {
            r.play();
            r.set_speed(f64::INFINITY);
        }
        src.pump(&mut state, 0.1, Duration::from_secs(5));
        let robot = state.robot().unwrap();
        assert_eq!(robot.id, "log:run.log");
        assert_eq!(robot.path.len(), 20);
        assert_eq!(robot.start_pose(), Some(Pose2::new(0.0, 0.0, 0.0)));
        assert!(robot.latest_scan.is_some());
        let replayed = src.replay_mut().unwrap().grid().clone();
        let shown = &state.robot().unwrap().shown().unwrap().grid;
        assert_eq!(shown.first_difference(&replayed), None);
        assert!(state.follow, "a new replay follows the robot");

        // Seek back: the layer is replaced (new generation) and matches the shorter replay.
        let gen0 = state.robot().unwrap().shown().unwrap().generation;
        src.replay_mut().unwrap().seek(4.0);
        src.pump(&mut state, 0.0, Duration::from_secs(5));
        let robot = state.robot().unwrap();
        assert_eq!(robot.path.len(), 5);
        assert!(robot.shown().unwrap().generation > gen0);
        let replayed = src.replay_mut().unwrap().grid().clone();
        assert_eq!(
            robot.shown().unwrap().grid.first_difference(&replayed),
            None
        );
        assert_eq!(
            src.status(),
            SourceStatus::Replay {
                name: "run.log".into()
            }
        );
    }

    #[test]
    fn file_kinds_are_told_apart_by_content() {
        let dir = tempfile::tempdir().unwrap();
        let s = dir.path().join("a.whatever");
        std::fs::write(&s, "  {\"format\": \"rescue-station-session\"}").unwrap();
        assert_eq!(detect_file_kind(&s).unwrap(), FileKind::Session);
        let m = dir.path().join("b.bin");
        std::fs::write(&m, b"\x89MCAP0\r\n").unwrap();
        assert_eq!(detect_file_kind(&m).unwrap(), FileKind::Mcap);
        let l = dir.path().join("c.clf");
        std::fs::write(&l, "FLASER 0\n").unwrap();
        assert_eq!(detect_file_kind(&l).unwrap(), FileKind::Log);
        assert!(detect_file_kind(&dir.path().join("none")).is_err());
    }
}
