//! The station window: [`StationApp`] ties the plain state, the data source and the autosave to
//! the egui panels of [`crate::ui`]. It holds no logic of its own beyond the order of things per
//! frame: pull data, handle shortcuts, draw, autosave.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use chrono::Utc;
use egui::{Key, KeyboardShortcut, Modifiers, Ui};

use crate::link::StationConfig;
use crate::mapping::mapper::MapperConfig;
use crate::session::{Session, SessionError};
use crate::sim::SimConfig;
use crate::station::app_state::{AppState, NoticeLevel, Tool};
use crate::station::autosave::{self, AutosavePaths, Autosaver, RecentFiles, RestoreOffer};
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
    export_job: Option<crate::station::export_job::ExportJob>,
    connect_dialog: Option<(crate::station::connect::ConnectRequest, Option<String>)>,
    camera: crate::ui::camera::CameraUi,
    station_config: StationConfig,
    teleop: Teleop,
    command_sink: Option<Box<dyn CommandSink>>,
    teleop_pad: DriveInput,
    teleop_slow: bool,
}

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
            export_job: None,
            connect_dialog: None,
            camera: crate::ui::camera::CameraUi::default(),
            station_config: config.station.clone(),
            teleop: Teleop::new(teleop_config),
            command_sink: None,
            teleop_pad: DriveInput::default(),
            teleop_slow: false,
        };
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
                LiveSource::simulated(SimConfig::default(), self.station_config.clone())
                    .map(|l| Source::Live(Box::new(l)))
                    .map_err(|e| e.to_string())?
            }
            LiveChoice::Link(endpoints) => {
                LiveSource::connect(endpoints, self.station_config.clone())
                    .map(|l| Source::Live(Box::new(l)))
                    .map_err(|e| e.to_string())?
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
                let loaded = Session::load(path).map_err(|e| e.to_string())?;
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
                    .notify(NoticeLevel::Error, format!("cannot restore: {e}"));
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

    /// Writes the final autosave and marks the exit clean.
    pub fn shutdown(&mut self) {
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
        self.autosave_if_needed();
        busy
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
                    self.open_reporting(&p);
                }
            }
            SessionAction::Open(p) => self.open_reporting(&p),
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
                self.connect_dialog =
                    Some((crate::station::connect::ConnectRequest::default(), None));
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
                self.export_dialog = Some(crate::station::export_job::ExportRequest::new(
                    dir,
                    &self.state.mission.name,
                ));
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
        let choice = crate::export::LayerChoice::Shown(
            self.state
                .robots
                .iter()
                .filter(|r| !r.layers.is_empty())
                .map(|r| (r.id.clone(), r.shown_layer.min(r.layers.len() - 1)))
                .collect(),
        );
        self.export_job = Some(crate::station::export_job::ExportJob::start(
            session_snapshot(&self.state, true),
            choice,
            targets,
            Utc::now(),
        ));
        Ok(())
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
                .notify(NoticeLevel::Error, format!("not saved: {e}"));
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
        self.teleop.set_input(keys.or(self.teleop_pad));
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
        let out = crate::ui::teleop::teleop_ui(
            ui,
            &status,
            self.teleop.config(),
            mode,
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
        egui::Panel::bottom("status").show(ui, |ui| {
            crate::ui::status::status_ui(
                ui,
                &mut self.state,
                &source_status,
                autosave_status.as_ref(),
                export_progress,
                self.frame_ms,
                &self.map.last_frame,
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
        egui::Panel::right("markers")
            .default_size(340.0)
            .show(ui, |ui| {
                crate::ui::markers::victims_ui(ui, &mut self.state, &mut self.markers, now);
            });
        egui::CentralPanel::no_frame().show(ui, |ui| {
            map_view_ui(ui, &mut self.state, &mut self.map, now);
        });

        self.drive(&ctx, drive_keys);

        self.poll_export();
        if let Some(req) = &mut self.export_dialog {
            let (a, close) =
                crate::ui::session_ui::export_dialog_ui(&ctx, req, self.export_job.is_some());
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
        for a in actions {
            self.run_action(&ctx, a);
        }
        // Anything the frame changed is autosaved now, not one frame later.
        self.autosave_if_needed();

        if busy || self.export_job.is_some() {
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
