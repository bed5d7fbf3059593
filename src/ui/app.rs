//! The station window: [`StationApp`] ties the plain state, the data source and the autosave to
//! the egui panels of [`crate::ui`]. It holds no logic of its own beyond the order of things per
//! frame: pull data, handle shortcuts, draw, autosave.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use chrono::Utc;
use egui::{Key, KeyboardShortcut, Modifiers, Ui};

use crate::link::StationConfig;
use crate::mapping::mapper::MapperConfig;
use crate::report::{self, Chain};
use crate::session::{Session, SessionError};
use crate::sim::SimConfig;
use crate::station::app_state::{AppState, NoticeLevel, Tool};
use crate::station::autosave::{self, AutosavePaths, Autosaver, RecentFiles, RestoreOffer};
use crate::station::gamepad::{Gamepad, GamepadSettings, PadEvent, PadNotice};
use crate::station::gamepad_poll::{GamepadPoller, PollMessage};
use crate::station::live::LiveSource;
use crate::station::source::{FileKind, ReplaySource, Source, SourceStatus, detect_file_kind};
use crate::station::teleop::{CommandSink, DriveInput, DriveTarget, Teleop, TeleopConfig};
use crate::ui::map_view::{MapViewUi, map_view_ui};
use crate::ui::markers::MarkersUi;
use crate::ui::session_ui::SessionAction;

pub use crate::station::connect::LiveChoice;

/// How the station starts.
#[derive(Clone, Debug, Default)]
pub struct AppConfig {
    /// The live link.
    pub live: LiveChoice,
    /// The station side of the link (e.g. run the fallback mapper for every robot).
    pub station: StationConfig,
    /// Data directory for autosave and recent files; `None` disables both.
    pub data_dir: Option<PathBuf>,
    /// A session, log or recording to open at start.
    pub open: Option<PathBuf>,
    /// Fallback mapper settings (replays).
    pub mapper: MapperConfig,
    /// Teleoperation limits and rate.
    pub teleop: TeleopConfig,
    /// The built-in simulated robot ([`LiveChoice::Simulated`]).
    pub sim: SimConfig,
    /// The flight recorder: where live sessions are recorded (`None`: not recorded).
    pub record: Option<crate::station::recorder::RecorderConfig>,
    /// Gamepads: read real pads or not.
    pub gamepad: GamepadChoice,
    /// The station's mission keys (`--keys DIR --identity station-NAME`): offered in the Connect
    /// dialog for Rescue Station robots.
    pub keys: Option<crate::link::MissionKeys>,
}

/// Whether the station reads real gamepads.
#[derive(Clone, Debug, Default)]
pub enum GamepadChoice {
    /// No polling (tests; events can still be fed with [`StationApp::gamepad_event`]).
    #[default]
    None,
    /// Turned off by the operator (`--no-gamepad`): the panel says so.
    Off,
    /// Poll real pads with these settings; `settings_note` says what happened to the settings
    /// file (created, unreadable), for the operator.
    Poll {
        /// The settings.
        settings: GamepadSettings,
        /// The file they came from.
        file: Option<PathBuf>,
        /// A problem with the file (then the defaults are used).
        problem: Option<String>,
    },
}

impl GamepadChoice {
    /// Polls pads with the settings in `dir/gamepad.json`: the defaults when the file is missing
    /// (and a file with them is written, to be edited), or when it is unreadable (with the
    /// problem for the operator).
    pub fn from_config_dir(dir: Option<PathBuf>) -> Self {
        use crate::station::gamepad::SETTINGS_FILE;
        let Some(file) = dir.map(|d| d.join(SETTINGS_FILE)) else {
            return Self::Poll {
                settings: GamepadSettings::default(),
                file: None,
                problem: None,
            };
        };
        let existed = file.exists();
        let (settings, problem) = match GamepadSettings::load(&file) {
            Ok(s) => (s, None),
            Err(e) => (
                GamepadSettings::default(),
                Some(format!("gamepad settings not used, defaults instead: {e}")),
            ),
        };
        if !existed && let Err(e) = settings.save(&file) {
            tracing::warn!("cannot write the default gamepad settings: {e}");
        }
        Self::Poll {
            settings,
            file: Some(file),
            problem,
        }
    }
}

/// Mapping work allowed per frame for replays: the rest of a 60 Hz frame stays free for drawing.
pub const MAPPING_BUDGET: Duration = Duration::from_millis(8);
/// Maps are autosaved at most this often (and on exit).
pub const MAPS_AUTOSAVE_PERIOD: Duration = Duration::from_secs(30);

/// The station application.
pub struct StationApp {
    /// The plain state.
    pub state: AppState,
    /// Where robot data comes from: at most one live link and one replay, side by side (they feed
    /// different robots).
    pub sources: Vec<Source>,
    map: MapViewUi,
    markers: MarkersUi,
    autosaver: Option<Autosaver>,
    recent: RecentFiles,
    restore_offer: Option<RestoreOffer>,
    mission_open: bool,
    quit_prompt: bool,
    allow_close: bool,
    styled: bool,
    autosaved_changes: Option<u64>,
    maps_saved: Option<(Instant, u64)>,
    last_frame: Option<Instant>,
    frame_ms: f64,
    mapper_config: MapperConfig,
    export_dialog: Option<crate::station::export_job::ExportRequest>,
    /// The review before handover, as of the export dialog's opening (or "Check again").
    export_review: Vec<crate::export::review::ReviewItem>,
    routes: crate::station::route_worker::RouteWorker,
    export_job: Option<crate::station::export_job::ExportJob>,
    connect_dialog: Option<(crate::station::connect::ConnectRequest, Option<String>)>,
    keys: Option<crate::link::MissionKeys>,
    camera: crate::ui::camera::CameraUi,
    station_config: StationConfig,
    teleop: Teleop,
    command_sink: Option<Box<dyn CommandSink>>,
    teleop_pad: DriveInput,
    teleop_slow: bool,
    gamepad: Gamepad,
    /// Start polling real pads at the first frame (the poller wakes the GUI through its context).
    gamepad_wanted: bool,
    gamepad_poller: Option<GamepadPoller>,
    /// A session file waiting for the unsaved-changes prompt's answer.
    pending_open: Option<PathBuf>,
    sim_config: SimConfig,
    record_config: Option<crate::station::recorder::RecorderConfig>,
    recorder: Option<crate::station::recorder::FlightRecorder>,
    recorder_failure_shown: bool,
    recordings: Vec<crate::station::recorder::RecordingEntry>,
    recordings_listed: Option<Instant>,
}

/// How often File → Recent recordings is read from the disk.
const RECORDINGS_LIST_PERIOD: Duration = Duration::from_secs(2);

impl StationApp {
    /// Builds the app: starts the autosave writer, looks for a crashed session to restore, opens
    /// the file asked for.
    pub fn new(config: AppConfig) -> Self {
        let paths = config.data_dir.clone().map(AutosavePaths::in_dir);
        let restore_offer = paths.as_ref().and_then(autosave::find_restorable);
        let recent = paths.as_ref().map(RecentFiles::load).unwrap_or_default();
        let teleop_error = config.teleop.validate().err();
        let teleop_config = if teleop_error.is_some() {
            TeleopConfig::default()
        } else {
            config.teleop.clone()
        };
        let (gamepad, gamepad_wanted, gamepad_problem) = match &config.gamepad {
            GamepadChoice::None => (Gamepad::new(GamepadSettings::default()), false, None),
            GamepadChoice::Off => (
                Gamepad::new(GamepadSettings {
                    enabled: false,
                    ..GamepadSettings::default()
                }),
                false,
                None,
            ),
            GamepadChoice::Poll {
                settings,
                file,
                problem,
            } => {
                if let Some(f) = file {
                    tracing::info!("gamepad settings: {}", f.display());
                }
                (
                    Gamepad::new(settings.clone()),
                    settings.enabled,
                    problem.clone(),
                )
            }
        };
        let mut app = Self {
            state: AppState::new(),
            sources: Vec::new(),
            map: MapViewUi::default(),
            markers: MarkersUi::default(),
            autosaver: paths.map(Autosaver::start),
            recent,
            restore_offer,
            mission_open: false,
            quit_prompt: false,
            allow_close: false,
            styled: false,
            autosaved_changes: None,
            maps_saved: None,
            last_frame: None,
            frame_ms: 0.0,
            mapper_config: config.mapper,
            export_dialog: None,
            export_review: Vec::new(),
            routes: crate::station::route_worker::RouteWorker::new(),
            export_job: None,
            connect_dialog: None,
            camera: crate::ui::camera::CameraUi::default(),
            station_config: config.station.clone(),
            keys: config.keys.clone(),
            teleop: Teleop::new(teleop_config),
            command_sink: None,
            teleop_pad: DriveInput::default(),
            teleop_slow: false,
            gamepad,
            gamepad_wanted,
            gamepad_poller: None,
            pending_open: None,
            sim_config: config.sim.clone(),
            record_config: config.record.clone(),
            recorder: None,
            recorder_failure_shown: false,
            recordings: Vec::new(),
            recordings_listed: None,
        };
        if let Some(p) = gamepad_problem {
            app.state.notify(NoticeLevel::Warning, p);
        }
        if let Some(e) = teleop_error {
            app.state
                .notify(NoticeLevel::Error, format!("{e}; using the defaults"));
        }
        if let Err(e) = app.connect(config.live) {
            app.state
                .notify(NoticeLevel::Error, format!("no live link: {e}"));
        }
        if let Some(p) = config.open
            && let Err(e) = app.open_path(&p)
        {
            app.state.notify(NoticeLevel::Error, e);
        }
        app
    }

    /// The camera panel (which frame it shows).
    pub fn camera_ui_state(&self) -> &crate::ui::camera::CameraUi {
        &self.camera
    }

    /// Sends teleoperation set-points here instead of to the sources (each source reaches its own
    /// robots: the native link's `cmd_vel`, a ROS 2 robot's Twist); for tests and recorders.
    pub fn set_command_sink(&mut self, sink: Box<dyn CommandSink>) {
        self.command_sink = Some(sink);
    }

    /// The teleoperation state (set-point, STOP latch, why driving is off).
    pub fn teleop(&self) -> &Teleop {
        &self.teleop
    }

    /// The gamepads as the station sees them.
    pub fn gamepad(&self) -> &Gamepad {
        &self.gamepad
    }

    /// One gamepad event, as the polling thread delivers them (tests feed synthetic ones).
    pub fn gamepad_event(&mut self, ev: PadEvent) {
        match self.gamepad.on_event(ev) {
            Some(PadNotice::Connected(name)) => self
                .state
                .notify(NoticeLevel::Info, format!("gamepad connected: {name}")),
            Some(PadNotice::Disconnected {
                name,
                was_driving: true,
            }) => self.state.notify(
                NoticeLevel::Warning,
                format!("gamepad {name} disconnected while driving: stop sent"),
            ),
            Some(PadNotice::Disconnected { name, .. }) => self
                .state
                .notify(NoticeLevel::Info, format!("gamepad disconnected: {name}")),
            None => {}
        }
        if self.gamepad.take_stop() {
            self.teleop.stop();
        }
    }

    /// Starts the polling thread once, then hands its events to the state.
    fn poll_gamepads(&mut self, ctx: &egui::Context) {
        if self.gamepad_wanted && self.gamepad_poller.is_none() {
            self.gamepad_wanted = false;
            let ctx = ctx.clone();
            match GamepadPoller::start(Box::new(move || ctx.request_repaint())) {
                Ok(p) => self.gamepad_poller = Some(p),
                Err(e) => self
                    .gamepad
                    .set_unavailable(format!("cannot start the gamepad thread: {e}")),
            }
        }
        let Some(p) = self.gamepad_poller.as_mut() else {
            return;
        };
        for m in p.drain() {
            match m {
                PollMessage::Event(e) => self.gamepad_event(e),
                PollMessage::Unavailable(why) => {
                    tracing::info!("no gamepad support: {why}");
                    self.gamepad.set_unavailable(why);
                }
            }
        }
    }

    /// The restore prompt waiting for an answer, if any.
    pub fn restore_offer(&self) -> Option<&RestoreOffer> {
        self.restore_offer.as_ref()
    }

    /// The autosave writer, if enabled.
    pub fn autosaver(&self) -> Option<&Autosaver> {
        self.autosaver.as_ref()
    }

    /// Starts talking to the robots `choice` names, beside the sources already running (a
    /// ROS 2 robot beside the simulated one, say). Returns what went wrong, for the operator.
    pub fn connect(&mut self, choice: LiveChoice) -> Result<(), String> {
        let source = match choice {
            LiveChoice::None => return Ok(()),
            LiveChoice::Simulated => {
                let mut live =
                    LiveSource::simulated(self.sim_config.clone(), self.station_config.clone())
                        .map_err(|e| report::chain(&e))?;
                self.record_live(&mut live);
                Source::Live(Box::new(live))
            }
            LiveChoice::Link(endpoints) => {
                let mut live = LiveSource::connect(endpoints, self.station_config.clone())
                    .map_err(|e| report::chain(&e))?;
                self.record_live(&mut live);
                Source::Live(Box::new(live))
            }
            LiveChoice::Ros2(mut c) => {
                // The station-wide choice (--pose-correction) holds for robots added later too.
                if c.robot.pose_correction == crate::mapping::scanmatch::PoseCorrection::None {
                    c.robot.pose_correction = self.station_config.pose_correction;
                }
                let id = c.robot.robot_id();
                let taken = self
                    .sources
                    .iter()
                    .any(|s| matches!(s, Source::Ros2(r) if r.robot_id() == id));
                if taken {
                    return Err(format!("{id} is already connected"));
                }
                crate::station::ros2_live::Ros2Live::start(*c)
                    .map(|r| Source::Ros2(Box::new(r)))
                    .map_err(|e| format!("ROS 2: {e}"))?
            }
        };
        self.sources.push(source);
        Ok(())
    }

    /// Records a live link with the flight recorder (started with the first link).
    fn record_live(&mut self, live: &mut LiveSource) {
        let Some(config) = &self.record_config else {
            return;
        };
        if self.recorder.is_none() {
            match crate::station::recorder::FlightRecorder::start(
                config.clone(),
                &self.state.mission.name,
            ) {
                Ok(r) => {
                    let deleted = r.status().deleted.len();
                    let text = if deleted > 0 {
                        format!(
                            "recording to {} ({deleted} old recordings deleted to stay within the budget)",
                            r.path().display()
                        )
                    } else {
                        format!("recording to {}", r.path().display())
                    };
                    self.state.notify(NoticeLevel::Info, text);
                    self.recorder = Some(r);
                }
                Err(e) => {
                    self.state
                        .notify(NoticeLevel::Error, format!("not recording: {}", Chain(&e)));
                    return;
                }
            }
        }
        if let Some(r) = &self.recorder {
            r.attach(live.tap());
            live.set_recording(Some(r.path().to_path_buf()));
        }
    }

    /// The flight recorder, while a live session is recorded.
    pub fn recorder(&self) -> Option<&crate::station::recorder::FlightRecorder> {
        self.recorder.as_ref()
    }

    /// The recordings in the recordings directory, newest first (File → Recent recordings).
    pub fn recordings(&self) -> &[crate::station::recorder::RecordingEntry] {
        &self.recordings
    }

    /// Opens the recording of a marker's evidence in the replay at the marker's moment (or moves
    /// the replay there when it already shows that recording), and centres the map on it.
    pub fn show_in_recording(
        &mut self,
        id: crate::session::annotations::MarkerId,
    ) -> Result<(), String> {
        let m = self
            .state
            .annotations()
            .get(id)
            .ok_or("the marker is gone")?;
        let title = m.title();
        let e = m
            .evidence
            .as_ref()
            .ok_or_else(|| format!("{title} has no evidence"))?;
        let path = PathBuf::from(
            e.recording
                .as_deref()
                .ok_or_else(|| format!("no recording is known for {title}"))?,
        );
        let time = e
            .time
            .ok_or_else(|| format!("no time is known for {title}"))?;
        if let Some(r) = self
            .sources
            .iter_mut()
            .filter_map(Source::replay_source_mut)
            .find(|r| same_file(r.path(), &path))
        {
            r.show_time(time);
        } else {
            if !path.exists() {
                return Err(format!(
                    "{} is no longer there (deleted to stay within the recording budget, or moved)",
                    path.display()
                ));
            }
            let kind = detect_file_kind(&path)
                .map_err(|e| format!("cannot open {}: {e}", path.display()))?;
            let mut replay = match kind {
                FileKind::Mcap => ReplaySource::open_recording(path, self.mapper_config),
                FileKind::Log => ReplaySource::open(path, self.mapper_config),
                FileKind::Session => {
                    return Err(format!("{} is a session, not a recording", path.display()));
                }
            };
            replay.show_time(time);
            self.start_replay(replay);
        }
        self.state.center_on_marker(id);
        Ok(())
    }

    /// A marker picked in the list during a replay of its recording: the replay jumps to it.
    fn jump_to_marker(&mut self, id: crate::session::annotations::MarkerId) {
        let Some((path, time)) = self.state.annotations().get(id).and_then(|m| {
            let e = m.evidence.as_ref()?;
            Some((PathBuf::from(e.recording.as_deref()?), e.time?))
        }) else {
            return;
        };
        if let Some(r) = self
            .sources
            .iter_mut()
            .filter_map(Source::replay_source_mut)
            .find(|r| same_file(r.path(), &path))
        {
            r.show_time(time);
        }
    }

    /// Closes the live source at `index`: its robots stay with their maps and paths, shown as
    /// lost (so nothing drives them).
    pub fn disconnect(&mut self, index: usize) {
        if index >= self.sources.len() {
            return;
        }
        let source = self.sources.remove(index);
        let SourceStatus::Live { endpoint, .. } = source.status() else {
            // Not a link: put it back where it was.
            self.sources.insert(index, source);
            return;
        };
        for r in &mut self.state.robots {
            if source.drives(&r.id) {
                r.health.present = Some(false);
            }
        }
        drop(source);
        self.state.notify(
            NoticeLevel::Info,
            format!("disconnected from {endpoint}; its robots' maps are kept"),
        );
    }

    /// Opens a session (replacing the current one), or a log / recording (replayed as a new robot
    /// of the current session, so annotations can be added during and after the replay).
    pub fn open_path(&mut self, path: &Path) -> Result<(), String> {
        let kind =
            detect_file_kind(path).map_err(|e| format!("cannot open {}: {e}", path.display()))?;
        match kind {
            FileKind::Session => {
                let loaded = Session::load(path).map_err(|e| report::chain(&e))?;
                // A live link keeps running: its robots come back as they talk.
                self.sources
                    .retain(|s| matches!(s, Source::Live(_) | Source::Ros2(_)));
                self.state.open_session(loaded, Some(path.to_path_buf()));
                self.state.fit_to_map(None);
                self.remember_recent(path);
            }
            FileKind::Log => {
                self.start_replay(ReplaySource::open(path.to_path_buf(), self.mapper_config))
            }
            FileKind::Mcap => {
                self.start_replay(ReplaySource::open_recording(
                    path.to_path_buf(),
                    self.mapper_config,
                ));
            }
        }
        Ok(())
    }

    /// Opens `path` as File → Open does, asking first (the unsaved-changes prompt) when a session
    /// file would replace a session with unsaved changes. Logs and recordings never ask: they are
    /// added to the current session.
    pub fn request_open(&mut self, path: &Path) {
        match detect_file_kind(path) {
            Ok(FileKind::Session) if self.state.is_dirty() => {
                self.pending_open = Some(path.to_path_buf());
            }
            _ => self.open_reporting(path),
        }
    }

    /// The session file waiting for the unsaved-changes prompt, if any.
    pub fn pending_open(&self) -> Option<&Path> {
        self.pending_open.as_deref()
    }

    /// Files dropped on the window: the first the station can open is opened as File → Open
    /// does; each one it cannot open is refused with the reason.
    pub fn open_dropped(&mut self, paths: &[PathBuf]) {
        let mut opened: Option<String> = None;
        let mut ignored = 0;
        for p in paths {
            let name = p.file_name().map_or_else(
                || p.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            );
            match crate::station::dropped::classify(p) {
                Err(why) => self
                    .state
                    .notify(NoticeLevel::Error, format!("cannot open {name}: {why}")),
                Ok(_) if opened.is_some() => ignored += 1,
                Ok(_) => {
                    tracing::info!("dropped on the window: {}", p.display());
                    self.request_open(p);
                    opened = Some(name);
                }
            }
        }
        if let Some(name) = opened
            && ignored > 0
        {
            self.state.notify(
                NoticeLevel::Warning,
                format!(
                    "opened {name}; {ignored} more dropped file(s) not opened: drop one at a time"
                ),
            );
        }
    }

    /// Dropped files of this frame, and the "drop to open" hint while files hover.
    fn dropped_files_ui(&mut self, ctx: &egui::Context) {
        let (hovered, dropped): (Vec<PathBuf>, Vec<PathBuf>) = ctx.input(|i| {
            (
                i.raw
                    .hovered_files
                    .iter()
                    .filter_map(|f| f.path.clone())
                    .collect(),
                i.raw
                    .dropped_files
                    .iter()
                    .map(|f| f.path().to_path_buf())
                    .collect(),
            )
        });
        if !dropped.is_empty() {
            self.open_dropped(&dropped);
        }
        if !ctx.input(|i| i.raw.hovered_files.is_empty()) {
            let names: Vec<String> = hovered
                .iter()
                .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
                .collect();
            let text = if names.is_empty() {
                "Drop to open".to_string()
            } else {
                format!("Drop to open {}", names.join(", "))
            };
            let painter = ctx.layer_painter(egui::LayerId::new(
                egui::Order::Foreground,
                egui::Id::unique("drop-hint"),
            ));
            let rect = ctx.content_rect();
            painter.rect_filled(rect, 0.0, egui::Color32::from_black_alpha(170));
            painter.text(
                rect.center(),
                egui::Align2::CENTER_CENTER,
                text,
                egui::FontId::proportional(26.0),
                egui::Color32::WHITE,
            );
        }
    }

    /// Replaces any replay with `replay` (one at a time; a live link keeps running).
    fn start_replay(&mut self, replay: ReplaySource) {
        self.sources.retain(|s| !matches!(s, Source::Replay(_)));
        self.sources.push(Source::Replay(Box::new(replay)));
    }

    /// The replay in progress, if any.
    pub fn replay_mut(&mut self) -> Option<&mut crate::station::replay::Replay> {
        self.sources.iter_mut().find_map(Source::replay_mut)
    }

    /// Saves the whole session (maps included) atomically to `path`.
    pub fn save_to(&mut self, path: &Path) -> Result<(), SessionError> {
        self.state.to_session().save(path)?;
        self.state.mark_saved(path.to_path_buf());
        self.remember_recent(path);
        self.state
            .notify(NoticeLevel::Info, format!("saved {}", path.display()));
        Ok(())
    }

    fn remember_recent(&mut self, path: &Path) {
        self.recent.add(path);
        if let Some(a) = &self.autosaver
            && let Err(e) = self.recent.save(a.paths())
        {
            tracing::warn!("cannot write the recent files list: {e}");
        }
    }

    /// The operator accepted the restore prompt.
    pub fn accept_restore(&mut self) {
        let Some(offer) = self.restore_offer.take() else {
            return;
        };
        let Some(paths) = self.autosaver.as_ref().map(|a| a.paths().clone()) else {
            return;
        };
        match autosave::load_autosave(&paths) {
            Ok(loaded) => {
                self.state.restore_session(loaded);
                self.state.fit_to_map(None);
                self.state.notify(
                    NoticeLevel::Info,
                    format!("restored the autosave of {}", offer.path.display()),
                );
            }
            Err(e) => {
                // Keep the file where it is: the operator can still open it by hand.
                self.state
                    .notify(NoticeLevel::Error, format!("cannot restore: {}", Chain(&e)));
            }
        }
    }

    /// The operator declined the restore prompt: the autosave is kept aside, never deleted.
    pub fn decline_restore(&mut self) {
        if self.restore_offer.take().is_some()
            && let Some(a) = &self.autosaver
            && let Err(e) = autosave::discard_autosave(a.paths())
        {
            self.state.notify(
                NoticeLevel::Error,
                format!("cannot move the old autosave aside: {e}"),
            );
        }
    }

    /// Finishes the flight recording, writes the final autosave and marks the exit clean.
    pub fn shutdown(&mut self) {
        if let Some(r) = self.recorder.as_mut() {
            r.note_annotations(self.state.annotations(), Utc::now());
        }
        if let Some(r) = self.recorder.take() {
            let status = r.finish();
            if let Some(e) = status.error {
                tracing::error!("the flight recording stopped early: {e}");
            }
        }
        if let Some(a) = &self.autosaver {
            if self.restore_offer.is_some() {
                // Never answered: leave the crashed autosave as it is for the next start.
                return;
            }
            a.save_annotations(&self.state.to_light_session());
            a.save_maps(Box::new(maps_snapshot(&self.state)));
            if let Err(e) = a.finish_clean() {
                tracing::error!("cannot mark the autosave as a clean exit: {e}");
            }
        }
    }

    /// Pulls data, autosaves; called once per frame before drawing.
    pub fn tick(&mut self, wall_dt_s: f64) -> bool {
        let mut busy = false;
        for source in &mut self.sources {
            busy |= source.pump(&mut self.state, wall_dt_s, MAPPING_BUDGET);
        }
        self.record_if_needed();
        self.autosave_if_needed();
        busy
    }

    /// Hands marker edits to the flight recorder, reports its failure once, and keeps the list of
    /// recordings fresh.
    fn record_if_needed(&mut self) {
        if let Some(r) = self.recorder.as_mut() {
            r.note_annotations(self.state.annotations(), Utc::now());
            if !self.recorder_failure_shown
                && let Some(e) = r.status().error
            {
                self.recorder_failure_shown = true;
                self.state.notify(
                    NoticeLevel::Error,
                    format!("RECORDING STOPPED: {e} (what was written so far is kept)"),
                );
            }
        }
        if let Some(c) = &self.record_config
            && self
                .recordings_listed
                .is_none_or(|t| t.elapsed() >= RECORDINGS_LIST_PERIOD)
        {
            self.recordings = crate::station::recorder::list_recordings(&c.dir);
            self.recordings_listed = Some(Instant::now());
        }
    }

    /// The flight recorder's line in the status bar: what and how much, or why it stopped.
    fn recording_status(&self) -> Option<(String, bool)> {
        let r = self.recorder.as_ref()?;
        let s = r.status();
        let name = r
            .path()
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        Some(match (&s.error, s.over_budget) {
            (Some(e), _) => (format!("RECORDING STOPPED: {e}"), true),
            (None, true) => (
                format!(
                    "REC {name} {} (over the budget)",
                    crate::station::recorder::format_bytes(s.bytes_on_disk)
                ),
                true,
            ),
            (None, false) => (
                format!(
                    "REC {name} {}",
                    crate::station::recorder::format_bytes(s.bytes_on_disk)
                ),
                false,
            ),
        })
    }

    fn autosave_if_needed(&mut self) {
        let Some(a) = &self.autosaver else {
            return;
        };
        // Until the operator answers the restore prompt, the crashed autosave must stay untouched.
        if self.restore_offer.is_some() {
            return;
        }
        let changes = self.state.changes();
        if self.autosaved_changes != Some(changes) {
            // The first frame writes too, so an autosave exists from the start of every run.
            a.save_annotations(&self.state.to_light_session());
            self.autosaved_changes = Some(changes);
        }
        let maps_version = maps_version(&self.state);
        let due = match self.maps_saved {
            None => maps_version > 0,
            Some((t, v)) => v != maps_version && t.elapsed() >= MAPS_AUTOSAVE_PERIOD,
        };
        if due {
            a.save_maps(Box::new(maps_snapshot(&self.state)));
            self.maps_saved = Some((Instant::now(), maps_version));
        }
    }

    fn run_action(&mut self, ctx: &egui::Context, action: SessionAction) {
        match action {
            SessionAction::OpenDialog => {
                let picked = rfd::FileDialog::new()
                    .set_title("Open a session, Carmen log or MCAP recording")
                    .add_filter(
                        "Sessions, logs, recordings",
                        &["json", "clf", "log", "gz", "mcap"],
                    )
                    .add_filter("All files", &["*"])
                    .pick_file();
                if let Some(p) = picked {
                    self.request_open(&p);
                }
            }
            SessionAction::Open(p) => self.request_open(&p),
            SessionAction::SaveAndOpen => {
                self.run_action(ctx, SessionAction::Save);
                // Saved (or Save As chosen a file): open; a cancelled Save As keeps the prompt.
                if !self.state.is_dirty()
                    && let Some(p) = self.pending_open.take()
                {
                    self.open_reporting(&p);
                }
            }
            SessionAction::OpenWithoutSaving => {
                if let Some(p) = self.pending_open.take() {
                    self.open_reporting(&p);
                }
            }
            SessionAction::CancelOpen => self.pending_open = None,
            SessionAction::Save => match self.state.session_path.clone() {
                Some(p) => self.save_reporting(&p),
                None => self.run_action(ctx, SessionAction::SaveAsDialog),
            },
            SessionAction::SaveAsDialog => {
                let name = if self.state.mission.name.trim().is_empty() {
                    "session.json".to_string()
                } else {
                    format!("{}.json", self.state.mission.name.trim())
                };
                if let Some(p) = rfd::FileDialog::new()
                    .set_title("Save the session")
                    .add_filter("Session", &["json"])
                    .set_file_name(name)
                    .save_file()
                {
                    self.save_reporting(&p);
                }
            }
            SessionAction::Quit => ctx.send_viewport_cmd(egui::ViewportCommand::Close),
            SessionAction::Restore => self.accept_restore(),
            SessionAction::DeclineRestore => self.decline_restore(),
            SessionAction::SaveAndQuit => {
                self.quit_prompt = false;
                self.run_action(ctx, SessionAction::Save);
                if !self.state.is_dirty() {
                    self.allow_close = true;
                    ctx.send_viewport_cmd(egui::ViewportCommand::Close);
                }
            }
            SessionAction::QuitWithoutSaving => {
                self.quit_prompt = false;
                self.allow_close = true;
                ctx.send_viewport_cmd(egui::ViewportCommand::Close);
            }
            SessionAction::CancelQuit => self.quit_prompt = false,
            SessionAction::Disconnect(k) => self.disconnect(k),
            SessionAction::ConnectDialog => {
                let request =
                    crate::station::connect::ConnectRequest::default().with_keys(self.keys.clone());
                self.connect_dialog = Some((request, None));
            }
            SessionAction::ExportDialog => {
                let dir = self
                    .state
                    .session_path
                    .as_deref()
                    .and_then(Path::parent)
                    .map(Path::to_path_buf)
                    .or_else(|| std::env::current_dir().ok())
                    .unwrap_or_default();
                let mut request =
                    crate::station::export_job::ExportRequest::new(dir, &self.state.mission.name);
                // The briefing's routes are the ones the operator looked at.
                request.route_clearance_m = self.state.route_clearance_m;
                self.export_dialog = Some(request);
                self.export_review = self.review_before_handover();
            }
            SessionAction::Recheck => {
                self.export_review = self.review_before_handover();
            }
            SessionAction::ShowReviewItem(item) => {
                match (item.marker, item.point_in_map) {
                    (Some(id), _) if self.state.annotations().get(id).is_some() => {
                        self.state.center_on_marker(id);
                    }
                    (_, Some(p)) => {
                        self.state.follow = false;
                        self.state.view.center_on(p);
                    }
                    _ => {}
                }
                // The dialog steps aside so the operator sees the spot; Export reopens it.
                self.export_dialog = None;
            }
            SessionAction::ChooseExportFolder => {
                if let Some(req) = &mut self.export_dialog
                    && let Some(dir) = rfd::FileDialog::new()
                        .set_title("Export into this folder")
                        .set_directory(&req.dir)
                        .pick_folder()
                {
                    req.dir = dir;
                }
            }
            SessionAction::Export(req) => {
                if let Err(e) = self.start_export(&req) {
                    self.state
                        .notify(NoticeLevel::Error, format!("not exported: {e}"));
                }
            }
        }
    }

    /// Starts an export of the session as shown (each robot's selected layer) on a worker thread.
    pub fn start_export(
        &mut self,
        req: &crate::station::export_job::ExportRequest,
    ) -> Result<(), String> {
        if self.export_job.is_some() {
            return Err("an export is already running".into());
        }
        let targets = req.targets()?;
        let choice = self.shown_layers();
        self.export_job = Some(crate::station::export_job::ExportJob::start_with_routes(
            session_snapshot(&self.state, true),
            choice,
            targets,
            Utc::now(),
            crate::mapping::routes::RouteConfig {
                clearance_m: req.route_clearance_m,
                ..Default::default()
            },
        ));
        Ok(())
    }

    /// Which layer of each robot an export draws: the one shown now.
    fn shown_layers(&self) -> crate::export::LayerChoice {
        crate::export::LayerChoice::Shown(
            self.state
                .robots
                .iter()
                .filter(|r| !r.layers.is_empty())
                .map(|r| (r.id.clone(), r.shown_layer.min(r.layers.len() - 1)))
                .collect(),
        )
    }

    /// The review before handover of the session as it would be exported now (routes planned
    /// on the shown layers). An unusable map is itself an item.
    pub fn review_before_handover(&self) -> Vec<crate::export::review::ReviewItem> {
        let session = session_snapshot(&self.state, true)();
        match crate::export::ExportModel::from_session(&session, &self.shown_layers(), Utc::now()) {
            Ok(model) => crate::export::review::review(
                &session.mission,
                session.annotations.markers(),
                &model,
            ),
            Err(e) => vec![crate::export::review::ReviewItem {
                kind: crate::export::review::ReviewKind::RoutesNotPlanned,
                message: format!("the map cannot be exported: {e}"),
                marker: None,
                point_in_map: None,
                robot_id: None,
            }],
        }
    }

    /// The review items the export dialog shows.
    pub fn export_review(&self) -> &[crate::export::review::ReviewItem] {
        &self.export_review
    }

    /// The export in progress: fraction done.
    pub fn export_progress(&self) -> Option<f32> {
        self.export_job
            .as_ref()
            .map(crate::station::export_job::ExportJob::progress)
    }

    fn poll_export(&mut self) {
        let Some(result) = self
            .export_job
            .as_ref()
            .and_then(crate::station::export_job::ExportJob::poll)
        else {
            return;
        };
        let dir = self
            .export_job
            .take()
            .map(|j| j.dir().display().to_string())
            .unwrap_or_default();
        match result {
            Ok(files) => self.state.notify(
                NoticeLevel::Info,
                format!("exported {} files to {dir}", files.len()),
            ),
            Err(e) => self
                .state
                .notify(NoticeLevel::Error, format!("export failed: {e}")),
        }
    }

    fn open_reporting(&mut self, p: &Path) {
        if let Err(e) = self.open_path(p) {
            self.state.notify(NoticeLevel::Error, e);
        }
    }

    fn save_reporting(&mut self, p: &Path) {
        if let Err(e) = self.save_to(p) {
            self.state
                .notify(NoticeLevel::Error, format!("not saved: {}", Chain(&e)));
        }
    }

    fn shortcuts(&mut self, ctx: &egui::Context) -> Option<SessionAction> {
        let typing = ctx.egui_wants_keyboard_input();
        let mut action = None;
        let cmd = Modifiers::COMMAND;
        ctx.input_mut(|i| {
            if i.consume_shortcut(&KeyboardShortcut::new(cmd | Modifiers::SHIFT, Key::S)) {
                action = Some(SessionAction::SaveAsDialog);
            } else if i.consume_shortcut(&KeyboardShortcut::new(cmd, Key::S)) {
                action = Some(SessionAction::Save);
            } else if i.consume_shortcut(&KeyboardShortcut::new(cmd, Key::O)) {
                action = Some(SessionAction::OpenDialog);
            }
        });
        if typing || self.restore_offer.is_some() {
            // Letters go to the text field; its own Ctrl+Z undoes typing.
            return action;
        }
        let state = &mut self.state;
        ctx.input_mut(|i| {
            if i.consume_shortcut(&KeyboardShortcut::new(cmd | Modifiers::SHIFT, Key::Z))
                || i.consume_shortcut(&KeyboardShortcut::new(cmd, Key::Y))
            {
                state.redo();
            } else if i.consume_shortcut(&KeyboardShortcut::new(cmd, Key::Z)) {
                state.undo();
            }
            if i.consume_key(Modifiers::NONE, Key::V) {
                state.tool = Tool::Victim;
            }
            if i.consume_key(Modifiers::NONE, Key::F) {
                state.tool = Tool::Feature;
            }
            if state.pending_delete.is_none() && i.consume_key(Modifiers::NONE, Key::Escape) {
                state.tool = Tool::Select;
                state.select(None);
            }
            if i.consume_key(Modifiers::NONE, Key::Home) {
                state.fit_to_map(None);
            }
            if i.consume_key(Modifiers::NONE, Key::T) {
                state.follow = !state.follow;
            }
            if i.consume_key(Modifiers::NONE, Key::R) {
                state.show_rays = !state.show_rays;
            }
            if i.consume_key(Modifiers::NONE, Key::G) {
                state.show_grid = !state.show_grid;
            }
            if (i.consume_key(Modifiers::NONE, Key::Delete)
                || i.consume_key(Modifiers::NONE, Key::Backspace))
                && let Some(id) = state.selection
            {
                state.request_delete(id);
            }
            let zoom = if i.consume_key(Modifiers::NONE, Key::Plus)
                || i.consume_key(Modifiers::NONE, Key::Equals)
            {
                1.25
            } else if i.consume_key(Modifiers::NONE, Key::Minus) {
                0.8
            } else {
                1.0
            };
            if zoom != 1.0
                && let Some(vp) = state.last_viewport
            {
                state.view.zoom_around(&vp, vp.center(), zoom);
            }
        });
        action
    }

    /// Driving keys: arrows (and W A S D without Ctrl/Alt, so Ctrl+S still saves), Shift for slow;
    /// Space is STOP. Nothing while a text field has the keyboard or a prompt is open.
    fn teleop_keys(&mut self, ctx: &egui::Context) -> DriveInput {
        if ctx.egui_wants_keyboard_input() || self.restore_offer.is_some() {
            return DriveInput::default();
        }
        let mut keys = DriveInput::default();
        let mut stop = false;
        ctx.input_mut(|i| {
            let m = i.modifiers;
            // Consumed, so that a focused button is not pressed by the same Space.
            if i.consume_key(m, Key::Space) {
                stop = true;
            }
            let letters = !(m.command || m.ctrl || m.alt);
            let held =
                |arrow: Key, letter: Key| i.key_down(arrow) || (letters && i.key_down(letter));
            keys = DriveInput {
                forward: held(Key::ArrowUp, Key::W),
                back: held(Key::ArrowDown, Key::S),
                left: held(Key::ArrowLeft, Key::A),
                right: held(Key::ArrowRight, Key::D),
                slow: m.shift,
            };
        });
        if stop {
            self.teleop.stop();
        }
        keys
    }

    /// Hands what is due to the command sink; keeps frames coming while driving.
    fn drive(&mut self, ctx: &egui::Context, keys: DriveInput) {
        let target = match self.state.robot() {
            None => DriveTarget::NoRobot,
            Some(r) => match r.health.present {
                None => DriveTarget::Replay,
                Some(_)
                    if self.command_sink.is_none()
                        && !self.sources.iter().any(|s| s.drives(&r.id)) =>
                {
                    DriveTarget::NoCommandLink
                }
                Some(up) => DriveTarget::Robot {
                    id: r.id.clone(),
                    link_up: up,
                },
            },
        };
        self.teleop.set_target(target);
        self.teleop
            .set_input(keys.or(self.teleop_pad).or(self.gamepad.input()));
        self.teleop.set_analog(self.gamepad.analog());
        let now = Instant::now();
        match self.command_sink.as_deref_mut() {
            Some(sink) => {
                self.teleop.drive(now, sink);
            }
            // Each set-point goes to the source that reaches its robot (native link, ROS 2).
            None => {
                self.teleop.drive(
                    now,
                    &mut crate::station::source::SourcesSink(&mut self.sources),
                );
            }
        }
        if self.teleop.wants_ticks() {
            ctx.request_repaint_after(
                self.teleop
                    .next_due_in(Instant::now())
                    .max(Duration::from_millis(1)),
            );
        }
    }

    fn teleop_panel(&mut self, ui: &mut Ui) {
        let selected = self.state.robot().map(|r| r.id.clone());
        let mode = self.sources.iter().find_map(|s| match s {
            Source::Live(l) => l
                .sim_mode()
                .filter(|(id, _)| Some(*id) == selected.as_deref())
                .map(|(_, m)| m),
            _ => None,
        });
        let status = self.teleop.status();
        let pad = self.gamepad.status();
        let out = crate::ui::teleop::teleop_ui(
            ui,
            &status,
            self.teleop.config(),
            mode,
            &pad,
            &mut self.teleop_slow,
        );
        self.teleop_pad = out.pad;
    }

    /// Draws the whole station into `ui` (the eframe root, or a test harness).
    pub fn show(&mut self, ui: &mut Ui) {
        let started = Instant::now();
        let ctx = ui.ctx().clone();
        if !self.styled {
            crate::ui::apply_theme(&ctx);
            self.styled = true;
        }
        let now = Utc::now();
        let dt = self
            .last_frame
            .map(|t| t.elapsed().as_secs_f64().min(0.25))
            .unwrap_or(0.0);
        self.last_frame = Some(Instant::now());
        let busy = self.tick(dt);

        let mut actions: Vec<SessionAction> = self.shortcuts(&ctx).into_iter().collect();
        self.poll_gamepads(&ctx);
        let drive_keys = self.teleop_keys(&ctx);
        let source_status: Vec<SourceStatus> = self.sources.iter().map(Source::status).collect();

        egui::Panel::top("menu").show(ui, |ui| {
            let recent = self.recent.files.clone();
            let links: Vec<(usize, String)> = source_status
                .iter()
                .enumerate()
                .filter_map(|(k, s)| match s {
                    SourceStatus::Live { endpoint, .. } => Some((k, endpoint.clone())),
                    _ => None,
                })
                .collect();
            if let Some(a) = crate::ui::session_ui::menu_bar_ui(
                ui,
                &mut self.state,
                &recent,
                &self.recordings,
                &links,
                &mut self.mission_open,
            ) {
                actions.push(a);
            }
        });
        egui::Panel::top("toolbar").show(ui, |ui| {
            let (stop, t) = ui
                .horizontal(|ui| {
                    let stop = crate::ui::teleop::stop_ui(ui, self.teleop.is_stopped());
                    ui.separator();
                    let t = crate::ui::status::toolbar_ui(ui, &mut self.state, &source_status);
                    (stop, t)
                })
                .inner;
            if stop.stop {
                self.teleop.stop();
            } else if stop.release {
                self.teleop.release_stop();
            }
            if t.undo {
                self.state.undo();
            }
            if t.redo {
                self.state.redo();
            }
        });
        let autosave_status = self.autosaver.as_ref().map(Autosaver::status);
        let export_progress = self.export_progress();
        let recording = self.recording_status();
        egui::Panel::bottom("status").show(ui, |ui| {
            crate::ui::status::status_ui(
                ui,
                &mut self.state,
                &source_status,
                autosave_status.as_ref(),
                recording.as_ref(),
                export_progress,
                &crate::ui::status::FrameTiming {
                    ms: self.frame_ms,
                    map: &self.map.last_frame,
                },
            );
        });
        egui::Panel::left("robots")
            .default_size(280.0)
            .show(ui, |ui| {
                egui::ScrollArea::vertical()
                    .id_salt("left-panel")
                    .show(ui, |ui| {
                        let loading = source_status.iter().find_map(|s| match s {
                            SourceStatus::Loading { name, progress } => {
                                Some((name.as_str(), *progress))
                            }
                            _ => None,
                        });
                        match (
                            loading,
                            self.sources.iter_mut().find_map(Source::replay_mut),
                        ) {
                            (_, Some(replay)) => {
                                crate::ui::replay::replay_ui(ui, replay);
                                ui.separator();
                            }
                            (Some((name, progress)), None) => {
                                crate::ui::replay::loading_ui(ui, name, progress);
                                ui.separator();
                            }
                            _ => {}
                        }
                        // Drive first: the robots' health tables are long, the pad must stay in
                        // sight.
                        self.teleop_panel(ui);
                        if let Some(r) = self.state.robot()
                            && let Some(frame) = &r.camera
                        {
                            ui.separator();
                            crate::ui::camera::camera_ui(ui, &mut self.camera, &r.id, frame);
                        }
                        ui.separator();
                        crate::ui::robots::robots_ui(ui, &mut self.state);
                    });
            });
        let marker_action = egui::Panel::right("markers")
            .default_size(340.0)
            .show(ui, |ui| {
                egui::ScrollArea::vertical()
                    .id_salt("markers-panel")
                    .show(ui, |ui| {
                        crate::ui::markers::victims_ui(ui, &mut self.state, &mut self.markers, now)
                    })
                    .inner
            })
            .inner;
        match marker_action {
            Some(crate::ui::markers::MarkerAction::ShowInRecording(id)) => {
                if let Err(e) = self.show_in_recording(id) {
                    self.state.notify(NoticeLevel::Error, e);
                }
            }
            Some(crate::ui::markers::MarkerAction::Picked(id)) => self.jump_to_marker(id),
            None => {}
        }
        egui::CentralPanel::no_frame().show(ui, |ui| {
            map_view_ui(ui, &mut self.state, &mut self.map, now);
        });

        self.drive(&ctx, drive_keys);

        self.poll_export();
        self.routes.update(&mut self.state, Instant::now());
        if let Some(req) = &mut self.export_dialog {
            let (a, close) = crate::ui::session_ui::export_dialog_ui(
                &ctx,
                req,
                &self.export_review,
                self.export_job.is_some(),
            );
            actions.extend(a);
            if close {
                self.export_dialog = None;
            }
        }
        self.connect_dialog_ui(&ctx);
        self.confirm_delete_ui(&ctx, now);
        crate::ui::session_ui::mission_ui(&ctx, &mut self.state, &mut self.mission_open);
        if let Some(offer) = &self.restore_offer
            && let Some(a) = crate::ui::session_ui::restore_prompt_ui(&ctx, offer)
        {
            actions.push(a);
        }
        if ctx.input(|i| i.viewport().close_requested())
            && !self.allow_close
            && self.state.is_dirty()
        {
            ctx.send_viewport_cmd(egui::ViewportCommand::CancelClose);
            self.quit_prompt = true;
        }
        if self.quit_prompt
            && let Some(a) = crate::ui::session_ui::quit_prompt_ui(&ctx)
        {
            actions.push(a);
        }
        if let Some(p) = &self.pending_open {
            let name = p.file_name().map_or_else(
                || p.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            );
            if let Some(a) = crate::ui::session_ui::open_prompt_ui(&ctx, &name) {
                actions.push(a);
            }
        }
        self.dropped_files_ui(&ctx);
        for a in actions {
            self.run_action(&ctx, a);
        }
        // Anything the frame changed is autosaved now, not one frame later.
        self.autosave_if_needed();

        if busy || self.export_job.is_some() || self.routes.busy() {
            ctx.request_repaint();
        } else {
            // Ages and clocks in the panels move on even when nothing else does.
            ctx.request_repaint_after(Duration::from_secs(1));
        }
        let ms = started.elapsed().as_secs_f64() * 1000.0;
        self.frame_ms = if self.frame_ms == 0.0 {
            ms
        } else {
            0.9 * self.frame_ms + 0.1 * ms
        };
    }

    fn connect_dialog_ui(&mut self, ctx: &egui::Context) {
        use crate::ui::connect_ui::{ConnectAction, connect_dialog_ui};
        let Some((request, error)) = &mut self.connect_dialog else {
            return;
        };
        match connect_dialog_ui(ctx, request, error.as_deref()) {
            None => {}
            Some(ConnectAction::Cancel) => self.connect_dialog = None,
            Some(ConnectAction::Connect(r)) => {
                let result = r.choice().and_then(|choice| self.connect(choice));
                match result {
                    Ok(()) => {
                        self.state.notify(
                            NoticeLevel::Info,
                            format!("connecting: {} at {}", r.kind.label(), r.endpoint.trim()),
                        );
                        self.connect_dialog = None;
                    }
                    // Keep the dialog and what was typed: the operator fixes the one field.
                    Err(e) => {
                        if let Some((_, error)) = &mut self.connect_dialog {
                            *error = Some(e);
                        }
                    }
                }
            }
        }
    }

    fn confirm_delete_ui(&mut self, ctx: &egui::Context, now: chrono::DateTime<Utc>) {
        let Some(id) = self.state.pending_delete else {
            return;
        };
        let title = self
            .state
            .annotations()
            .get(id)
            .map(|m| m.title())
            .unwrap_or_else(|| "the marker".into());
        let mut decision = None;
        let modal = egui::Modal::new(egui::Id::unique("confirm-delete")).show(ctx, |ui| {
            ui.heading(format!("Delete {title}?"));
            ui.label("Its note goes with it. Undo (Ctrl+Z) brings both back.");
            ui.horizontal(|ui| {
                if ui.button(egui::RichText::new("Delete").strong()).clicked() {
                    decision = Some(true);
                }
                if ui.button("Cancel").clicked() {
                    decision = Some(false);
                }
            });
        });
        match decision {
            Some(true) => {
                self.state.confirm_delete(now);
            }
            Some(false) => self.state.cancel_delete(),
            None if modal.should_close() => self.state.cancel_delete(),
            None => {}
        }
    }
}

/// True when two paths name the same file (as given, or once resolved).
fn same_file(a: &Path, b: &Path) -> bool {
    a == b
        || std::fs::canonicalize(a)
            .ok()
            .zip(std::fs::canonicalize(b).ok())
            .is_some_and(|(x, y)| x == y)
}

/// Sum of everything that makes the maps autosave stale.
fn maps_version(state: &AppState) -> u64 {
    state
        .robots
        .iter()
        .map(|r| {
            r.layers
                .iter()
                .map(|l| l.grid.version() + l.generation)
                .sum::<u64>()
                + r.path.len() as u64
        })
        .sum()
}

/// A maps-only session built on the writer thread from grids copied here.
fn maps_snapshot(state: &AppState) -> impl FnOnce() -> Session + Send + 'static {
    session_snapshot(state, false)
}

/// The session (with the annotations and mission when `full`), built on another thread from
/// copies made here: copying grids is a memcpy, encoding them is the slow part.
fn session_snapshot(state: &AppState, full: bool) -> impl FnOnce() -> Session + Send + 'static {
    let robots: Vec<crate::station::app_state::RobotView> = state
        .robots
        .iter()
        .map(|r| crate::station::app_state::RobotView {
            latest_scan: None,
            camera: None,
            ..r.clone()
        })
        .collect();
    let base: Vec<crate::station::app_state::LiveLayer> = state.base_layers.clone();
    let (mission, annotations) = if full {
        (state.mission.clone(), state.annotations().clone())
    } else {
        Default::default()
    };
    move || Session {
        mission,
        annotations,
        robots: robots
            .iter()
            .map(crate::station::app_state::RobotView::to_record)
            .collect(),
        base_layers: base
            .iter()
            .map(crate::station::app_state::LiveLayer::to_map_layer)
            .collect(),
        ..Session::default()
    }
}

impl eframe::App for StationApp {
    fn ui(&mut self, ui: &mut Ui, _frame: &mut eframe::Frame) {
        self.show(ui);
    }

    fn on_exit(&mut self) {
        self.shutdown();
    }
}

/// Opens the station window and runs until it is closed.
pub fn run(config: AppConfig) -> Result<(), eframe::Error> {
    super::keep_freed_memory_between_frames();
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title("Rescue Station")
            .with_app_id("rescue-station")
            .with_inner_size([1400.0, 900.0])
            .with_min_inner_size([900.0, 600.0]),
        ..Default::default()
    };
    eframe::run_native(
        "Rescue Station",
        options,
        Box::new(move |_cc| Ok(Box::new(StationApp::new(config)))),
    )
}
