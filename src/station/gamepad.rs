//! Gamepad driving as plain state: pad events in, what the pad asks of [`super::teleop::Teleop`]
//! out. No device here: [`super::gamepad_poll`] reads real pads (gilrs) and feeds [`PadEvent`]s;
//! tests feed synthetic ones.
//!
//! Rules (an Xbox-style pad; buttons and axes are set in [`GamepadSettings`]):
//!
//! - **Dead-man**: nothing drives unless the dead-man button (LB by default) is held on the pad.
//!   Letting go gives a zero set-point at the next tick (the teleop's release rule), so does
//!   unplugging the pad, or the pad backend dying.
//! - **Speed** from the left stick's Y axis and/or the triggers (RT forward, LT back), **turn**
//!   from the left stick's X axis; a dead zone around rest, rescaled so full deflection is the
//!   full limit. The D-pad drives like the arrow keys. The result goes through the same
//!   [`super::teleop::Teleop`] as the keyboard: same limits, slow factor, rate and STOP latch.
//! - **STOP** (B by default) on any connected pad latches STOP exactly as the toolbar's STOP does;
//!   it is released from the window ("Release STOP"), never from the pad.
//! - A button or stick only counts from its first event after the pad connected: a pad plugged in
//!   with the dead-man already pressed does not drive until it is pressed again.
//! - With several pads, the one whose dead-man is held drives (the first to press it); the others
//!   can still STOP.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::teleop::{Analog, DriveInput};

/// Opaque pad id from the backend (stable while the pad stays connected).
pub type PadId = usize;

/// A button of a standard pad (Xbox layout names in [`PadButton::label`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PadButton {
    /// Bottom face button (Xbox A).
    South,
    /// Right face button (Xbox B).
    East,
    /// Top face button (Xbox Y).
    North,
    /// Left face button (Xbox X).
    West,
    /// Left shoulder (LB).
    LeftBumper,
    /// Right shoulder (RB).
    RightBumper,
    /// Left trigger (LT), analog 0..1.
    LeftTrigger,
    /// Right trigger (RT), analog 0..1.
    RightTrigger,
    /// Back / View.
    Select,
    /// Start / Menu.
    Start,
    /// Guide / Xbox button.
    Mode,
    /// Left stick pressed.
    LeftStick,
    /// Right stick pressed.
    RightStick,
    /// D-pad up.
    DpadUp,
    /// D-pad down.
    DpadDown,
    /// D-pad left.
    DpadLeft,
    /// D-pad right.
    DpadRight,
}

impl PadButton {
    /// The name printed on an Xbox-style pad.
    pub fn label(self) -> &'static str {
        match self {
            Self::South => "A",
            Self::East => "B",
            Self::North => "Y",
            Self::West => "X",
            Self::LeftBumper => "LB",
            Self::RightBumper => "RB",
            Self::LeftTrigger => "LT",
            Self::RightTrigger => "RT",
            Self::Select => "Back",
            Self::Start => "Start",
            Self::Mode => "Guide",
            Self::LeftStick => "left stick click",
            Self::RightStick => "right stick click",
            Self::DpadUp => "D-pad up",
            Self::DpadDown => "D-pad down",
            Self::DpadLeft => "D-pad left",
            Self::DpadRight => "D-pad right",
        }
    }
}

/// A stick axis, −1..1 (x right, y up positive).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PadAxis {
    /// Left stick, right positive.
    LeftStickX,
    /// Left stick, up positive.
    LeftStickY,
    /// Right stick, right positive.
    RightStickX,
    /// Right stick, up positive.
    RightStickY,
}

/// One thing a pad did.
#[derive(Clone, Debug, PartialEq)]
pub enum PadEvent {
    /// A pad appeared (also sent for pads already plugged in at start).
    Connected {
        /// Its id.
        pad: PadId,
        /// Its name (e.g. "Xbox Wireless Controller").
        name: String,
    },
    /// A pad went away (unplugged, out of range, battery).
    Disconnected {
        /// Its id.
        pad: PadId,
    },
    /// A button's value: 0 released … 1 pressed (triggers in between).
    Button {
        /// The pad.
        pad: PadId,
        /// Which button.
        button: PadButton,
        /// 0..1.
        value: f32,
    },
    /// A stick axis's value, −1..1.
    Axis {
        /// The pad.
        pad: PadId,
        /// Which axis.
        axis: PadAxis,
        /// −1..1.
        value: f32,
    },
}

/// Where the speed comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SpeedInput {
    /// The left stick's Y axis.
    Stick,
    /// Right trigger forward, left trigger back.
    Triggers,
    /// Both, added (a driver uses one or the other).
    #[default]
    StickAndTriggers,
}

/// The pad's settings, kept in `gamepad.json` in the app's config directory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GamepadSettings {
    /// Drive from gamepads at all.
    pub enabled: bool,
    /// Held to drive.
    pub deadman_button: PadButton,
    /// Latches STOP.
    pub stop_button: PadButton,
    /// Held for slow mode (the keyboard's Shift); `null` for none.
    pub slow_button: Option<PadButton>,
    /// Speed from the stick, the triggers, or both.
    pub speed: SpeedInput,
    /// The speed axis when the stick is used.
    pub speed_axis: PadAxis,
    /// The turn axis (right = turn right).
    pub turn_axis: PadAxis,
    /// Dead zone around rest, as a fraction of full deflection (0 ≤ z < 0.9).
    pub deadzone: f32,
    /// Pushing the speed axis up drives backwards.
    pub invert_speed: bool,
    /// Pushing the turn axis right turns left.
    pub invert_turn: bool,
    /// The D-pad drives like the arrow keys.
    pub dpad_drives: bool,
}

impl Default for GamepadSettings {
    /// LB dead-man, B STOP, RB slow, left stick and triggers.
    fn default() -> Self {
        Self {
            enabled: true,
            deadman_button: PadButton::LeftBumper,
            stop_button: PadButton::East,
            slow_button: Some(PadButton::RightBumper),
            speed: SpeedInput::StickAndTriggers,
            speed_axis: PadAxis::LeftStickY,
            turn_axis: PadAxis::LeftStickX,
            deadzone: 0.15,
            invert_speed: false,
            invert_turn: false,
            dpad_drives: true,
        }
    }
}

/// Why the settings file was not used.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    /// Unreadable.
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not valid settings JSON.
    #[error("{path}")]
    Json {
        /// The file.
        path: PathBuf,
        /// What serde says (field and line).
        source: serde_json::Error,
    },
    /// Valid JSON, senseless value.
    #[error("{path}: {what}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
}

/// Environment variable overriding the config directory (tests use a temp dir).
pub const CONFIG_DIR_ENV: &str = "RESCUE_STATION_CONFIG_DIR";

/// The settings file name inside the config directory.
pub const SETTINGS_FILE: &str = "gamepad.json";

/// The app's config directory: `$RESCUE_STATION_CONFIG_DIR`, else the platform's
/// (`~/.config/rescue-station/` on Linux).
pub fn config_dir() -> Option<PathBuf> {
    if let Some(d) = std::env::var_os(CONFIG_DIR_ENV).filter(|d| !d.is_empty()) {
        return Some(PathBuf::from(d));
    }
    directories::ProjectDirs::from("org", "RescueStation", "rescue-station")
        .map(|p| p.config_dir().to_path_buf())
}

impl GamepadSettings {
    /// Checks the numbers and that the dead-man and STOP are different buttons.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.deadzone.is_finite() && (0.0..0.9).contains(&self.deadzone)) {
            return Err(format!("deadzone {} is outside [0, 0.9)", self.deadzone));
        }
        if self.deadman_button == self.stop_button {
            return Err(format!(
                "deadman_button and stop_button are both {:?}: holding to drive would stop",
                self.deadman_button
            ));
        }
        if self.slow_button == Some(self.stop_button) {
            return Err("slow_button and stop_button are the same button".into());
        }
        Ok(())
    }

    /// Reads the settings file; a missing file gives the defaults.
    pub fn load(path: &Path) -> Result<Self, SettingsError> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Self::default()),
            Err(source) => {
                return Err(SettingsError::Io {
                    path: path.to_path_buf(),
                    source,
                });
            }
        };
        let s: Self = serde_json::from_str(&text).map_err(|source| SettingsError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        s.validate().map_err(|what| SettingsError::Invalid {
            path: path.to_path_buf(),
            what,
        })?;
        Ok(s)
    }

    /// Writes the settings (pretty JSON, atomically), e.g. the defaults on first start so the
    /// operator finds a file to edit.
    pub fn save(&self, path: &Path) -> Result<(), SettingsError> {
        let io = |source| SettingsError::Io {
            path: path.to_path_buf(),
            source,
        };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let text = serde_json::to_string_pretty(self).map_err(|source| SettingsError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        crate::session::fsutil::write_atomic(path, text.as_bytes()).map_err(io)
    }
}

/// What the Drive panel shows about the pad.
#[derive(Clone, Debug, PartialEq)]
pub enum PadState {
    /// Gamepads are turned off in the settings.
    Off,
    /// No gamepad support on this machine (why: no udev, no input devices...).
    Unavailable(String),
    /// Support is on, no pad connected.
    NoPad,
    /// A pad is connected, its dead-man is not held.
    Idle,
    /// The dead-man is held: the pad drives (its set-point may be zero).
    Armed,
}

/// The pad part of the Drive panel.
#[derive(Clone, Debug, PartialEq)]
pub struct GamepadStatus {
    /// The pad driving, or the first connected.
    pub name: Option<String>,
    /// What it is doing.
    pub state: PadState,
    /// Connected pads.
    pub pads: usize,
    /// The settings in force.
    pub settings: GamepadSettings,
}

impl GamepadStatus {
    /// One line for the panel, e.g. "Xbox Controller: hold LB to drive".
    pub fn text(&self) -> String {
        let name = self.name.as_deref().unwrap_or("gamepad");
        let s = &self.settings;
        match &self.state {
            PadState::Off => "gamepad off (settings)".into(),
            PadState::Unavailable(why) => format!("no gamepad support: {why}"),
            PadState::NoPad => "no gamepad connected".into(),
            PadState::Idle => format!(
                "{name}: hold {} to drive, {} STOP",
                s.deadman_button.label(),
                s.stop_button.label()
            ),
            PadState::Armed => format!("{name}: driving ({} held)", s.deadman_button.label()),
        }
    }
}

/// What a pad event means for the operator (the app shows it as a notice).
#[derive(Clone, Debug, PartialEq)]
pub enum PadNotice {
    /// A pad connected.
    Connected(String),
    /// A pad went away; `was_driving` when its dead-man was held (a zero goes out at once).
    Disconnected {
        /// Its name.
        name: String,
        /// It was driving.
        was_driving: bool,
    },
}

#[derive(Clone, Debug, Default)]
struct Pad {
    name: String,
    buttons: HashMap<PadButton, f32>,
    axes: HashMap<PadAxis, f32>,
    /// Order in which dead-men were pressed (lower first).
    deadman_since: Option<u64>,
}

impl Pad {
    fn button(&self, b: PadButton) -> f32 {
        self.buttons.get(&b).copied().unwrap_or(0.0)
    }

    fn pressed(&self, b: PadButton) -> bool {
        self.button(b) > 0.5
    }

    fn axis(&self, a: PadAxis) -> f32 {
        self.axes.get(&a).copied().unwrap_or(0.0)
    }
}

/// Rescales `v` (−1..1) so the dead zone reads 0 and full deflection 1.
fn shaped(v: f32, deadzone: f32) -> f64 {
    let v = if v.is_finite() {
        v.clamp(-1.0, 1.0)
    } else {
        0.0
    };
    if v.abs() <= deadzone {
        return 0.0;
    }
    f64::from(v.signum() * (v.abs() - deadzone) / (1.0 - deadzone))
}

/// The pads and what they ask for (see the module docs).
#[derive(Clone, Debug)]
pub struct Gamepad {
    settings: GamepadSettings,
    pads: Vec<(PadId, Pad)>,
    unavailable: Option<String>,
    stop_pressed: bool,
    presses: u64,
}

impl Gamepad {
    /// No pad yet.
    pub fn new(settings: GamepadSettings) -> Self {
        Self {
            settings,
            pads: Vec::new(),
            unavailable: None,
            stop_pressed: false,
            presses: 0,
        }
    }

    /// The settings.
    pub fn settings(&self) -> &GamepadSettings {
        &self.settings
    }

    fn pad_mut(&mut self, id: PadId) -> Option<&mut Pad> {
        self.pads.iter_mut().find(|(k, _)| *k == id).map(|(_, p)| p)
    }

    /// The pad that drives: the first whose dead-man is held.
    fn driver(&self) -> Option<&Pad> {
        let deadman = self.settings.deadman_button;
        self.pads
            .iter()
            .map(|(_, p)| p)
            .filter(|p| p.pressed(deadman))
            .min_by_key(|p| p.deadman_since.unwrap_or(u64::MAX))
    }

    /// Takes one event; returns what the operator should be told, if anything.
    pub fn on_event(&mut self, ev: PadEvent) -> Option<PadNotice> {
        if !self.settings.enabled {
            return None;
        }
        match ev {
            PadEvent::Connected { pad, name } => {
                self.unavailable = None;
                match self.pad_mut(pad) {
                    // Reconnected under the same id: start from rest again.
                    Some(p) => {
                        *p = Pad {
                            name: name.clone(),
                            ..Pad::default()
                        }
                    }
                    None => self.pads.push((
                        pad,
                        Pad {
                            name: name.clone(),
                            ..Pad::default()
                        },
                    )),
                }
                tracing::info!("gamepad connected: {name}");
                Some(PadNotice::Connected(name))
            }
            PadEvent::Disconnected { pad } => {
                let deadman = self.settings.deadman_button;
                let k = self.pads.iter().position(|(id, _)| *id == pad)?;
                let (_, p) = self.pads.remove(k);
                let was_driving = p.pressed(deadman);
                tracing::info!(
                    "gamepad disconnected: {}{}",
                    p.name,
                    if was_driving { " while driving" } else { "" }
                );
                Some(PadNotice::Disconnected {
                    name: p.name,
                    was_driving,
                })
            }
            PadEvent::Button { pad, button, value } => {
                let (deadman, stop) = (self.settings.deadman_button, self.settings.stop_button);
                self.presses += 1;
                let order = self.presses;
                let p = self.pad_mut(pad)?;
                let value = if value.is_finite() {
                    value.clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let was = p.pressed(button);
                p.buttons.insert(button, value);
                let now = p.pressed(button);
                if button == deadman {
                    p.deadman_since = now.then(|| p.deadman_since.unwrap_or(order));
                }
                if button == stop && now && !was {
                    self.stop_pressed = true;
                }
                None
            }
            PadEvent::Axis { pad, axis, value } => {
                let p = self.pad_mut(pad)?;
                p.axes.insert(axis, value);
                None
            }
        }
    }

    /// The backend stopped or cannot start (no udev, a panic in the driver): every pad is gone,
    /// so nothing drives from them.
    pub fn set_unavailable(&mut self, why: String) {
        if self.driver().is_some() {
            tracing::warn!("gamepad support lost while driving: {why}");
        }
        self.pads.clear();
        self.unavailable = Some(why);
    }

    /// True once after the STOP button was pressed on any pad.
    pub fn take_stop(&mut self) -> bool {
        std::mem::take(&mut self.stop_pressed)
    }

    /// The digital part (D-pad, slow button), only while the dead-man is held.
    pub fn input(&self) -> DriveInput {
        let Some(p) = self.driver() else {
            return DriveInput::default();
        };
        let s = &self.settings;
        let dpad = |b| s.dpad_drives && p.pressed(b);
        DriveInput {
            forward: dpad(PadButton::DpadUp),
            back: dpad(PadButton::DpadDown),
            left: dpad(PadButton::DpadLeft),
            right: dpad(PadButton::DpadRight),
            slow: s.slow_button.is_some_and(|b| p.pressed(b)),
        }
    }

    /// The proportional part (sticks, triggers) as fractions of the limits, only while the
    /// dead-man is held.
    pub fn analog(&self) -> Analog {
        let Some(p) = self.driver() else {
            return Analog::default();
        };
        let s = &self.settings;
        let z = s.deadzone;
        let stick = shaped(p.axis(s.speed_axis), z);
        let triggers = shaped(p.button(PadButton::RightTrigger), z)
            - shaped(p.button(PadButton::LeftTrigger), z);
        let mut linear = match s.speed {
            SpeedInput::Stick => stick,
            SpeedInput::Triggers => triggers,
            SpeedInput::StickAndTriggers => stick + triggers,
        };
        // Stick right turns right: a negative (clockwise) turn rate.
        let mut angular = -shaped(p.axis(s.turn_axis), z);
        if s.invert_speed {
            linear = -linear;
        }
        if s.invert_turn {
            angular = -angular;
        }
        Analog {
            linear: linear.clamp(-1.0, 1.0),
            angular: angular.clamp(-1.0, 1.0),
        }
    }

    /// For the Drive panel.
    pub fn status(&self) -> GamepadStatus {
        let state = if !self.settings.enabled {
            PadState::Off
        } else if let Some(why) = &self.unavailable {
            PadState::Unavailable(why.clone())
        } else if self.pads.is_empty() {
            PadState::NoPad
        } else if self.driver().is_some() {
            PadState::Armed
        } else {
            PadState::Idle
        };
        let name = self
            .driver()
            .or(self.pads.first().map(|(_, p)| p))
            .map(|p| p.name.clone());
        GamepadStatus {
            name,
            state,
            pads: self.pads.len(),
            settings: self.settings.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::station::teleop::{DriveTarget, Teleop, TeleopConfig, Twist};
    use std::time::{Duration, Instant};

    fn pad() -> Gamepad {
        let mut g = Gamepad::new(GamepadSettings::default());
        g.on_event(PadEvent::Connected {
            pad: 1,
            name: "Xbox Wireless Controller".into(),
        });
        g
    }

    fn button(g: &mut Gamepad, button: PadButton, value: f32) {
        g.on_event(PadEvent::Button {
            pad: 1,
            button,
            value,
        });
    }

    fn axis(g: &mut Gamepad, axis: PadAxis, value: f32) {
        g.on_event(PadEvent::Axis {
            pad: 1,
            axis,
            value,
        });
    }

    fn teleop() -> Teleop {
        let mut t = Teleop::new(TeleopConfig::default());
        t.set_target(DriveTarget::Robot {
            id: "r1".into(),
            link_up: true,
        });
        t
    }

    /// Feeds the pad's wishes to the teleop as the app does each frame, then ticks.
    fn frame(t: &mut Teleop, g: &mut Gamepad, now: Instant) -> Vec<Twist> {
        if g.take_stop() {
            t.stop();
        }
        t.set_input(g.input());
        t.set_analog(g.analog());
        t.tick(now).into_iter().map(|o| o.twist).collect()
    }

    #[test]
    fn sticks_and_triggers_map_to_set_points_within_the_limits() {
        let mut g = pad();
        axis(&mut g, PadAxis::LeftStickY, 1.0);
        assert_eq!(g.analog(), Analog::default(), "no dead-man, no drive");
        button(&mut g, PadButton::LeftBumper, 1.0);
        assert_eq!(g.status().state, PadState::Armed);
        assert_eq!(g.analog().linear, 1.0);
        let t = {
            let mut t = teleop();
            t.set_analog(g.analog());
            t
        };
        assert_eq!(t.setpoint().linear, 0.5, "full stick = the limit");
        // Stick right turns right (clockwise, negative), half way past the dead zone.
        axis(&mut g, PadAxis::LeftStickY, 0.0);
        axis(&mut g, PadAxis::LeftStickX, 0.575);
        let a = g.analog();
        assert!((a.angular + 0.5).abs() < 1e-6, "{a:?}");
        // Inside the dead zone: nothing.
        axis(&mut g, PadAxis::LeftStickX, 0.1);
        assert_eq!(g.analog(), Analog::default());
        // Triggers: RT forward, LT back.
        button(&mut g, PadButton::RightTrigger, 1.0);
        assert_eq!(g.analog().linear, 1.0);
        button(&mut g, PadButton::LeftTrigger, 1.0);
        assert_eq!(g.analog().linear, 0.0);
        button(&mut g, PadButton::RightTrigger, 0.0);
        assert_eq!(g.analog().linear, -1.0);
        // Stick and trigger together cannot exceed the limit.
        axis(&mut g, PadAxis::LeftStickY, -1.0);
        assert_eq!(g.analog().linear, -1.0);
        // D-pad drives like the arrows; RB is slow mode, scaled like Shift.
        button(&mut g, PadButton::LeftTrigger, 0.0);
        axis(&mut g, PadAxis::LeftStickY, 0.0);
        button(&mut g, PadButton::DpadUp, 1.0);
        button(&mut g, PadButton::RightBumper, 1.0);
        let mut t = teleop();
        t.set_input(g.input());
        t.set_analog(g.analog());
        assert!((t.setpoint().linear - 0.15).abs() < 1e-12);
        // Garbage values are rest, not a runaway.
        axis(&mut g, PadAxis::LeftStickX, f32::NAN);
        assert_eq!(g.analog().angular, 0.0);
    }

    #[test]
    fn letting_go_of_the_deadman_sends_one_zero_at_once() {
        let mut g = pad();
        let mut t = teleop();
        let t0 = Instant::now();
        button(&mut g, PadButton::LeftBumper, 1.0);
        axis(&mut g, PadAxis::LeftStickY, 0.8);
        let first = frame(&mut t, &mut g, t0);
        assert_eq!(first.len(), 1);
        assert!(first[0].linear > 0.3);
        // Held: at the keyboard's rate, 10 Hz.
        let mut sent = 0;
        for ms in (5..1000).step_by(5) {
            sent += frame(&mut t, &mut g, t0 + Duration::from_millis(ms)).len();
        }
        assert_eq!(sent, 9, "10 Hz while held");
        button(&mut g, PadButton::LeftBumper, 0.0);
        let out = frame(&mut t, &mut g, t0 + Duration::from_millis(1001));
        assert_eq!(out, vec![Twist::default()], "release: one zero at once");
        assert!(frame(&mut t, &mut g, t0 + Duration::from_millis(1500)).is_empty());
        assert_eq!(g.status().state, PadState::Idle);
        assert!(g.status().text().contains("hold LB to drive"));
    }

    #[test]
    fn a_moving_stick_goes_out_at_the_rate_not_every_frame() {
        let mut g = pad();
        let mut t = teleop();
        let t0 = Instant::now();
        button(&mut g, PadButton::LeftBumper, 1.0);
        let mut sent = Vec::new();
        for ms in (0..1000).step_by(5) {
            // The stick sweeps: a new value every frame.
            axis(&mut g, PadAxis::LeftStickY, 0.2 + ms as f32 / 1500.0);
            sent.extend(frame(&mut t, &mut g, t0 + Duration::from_millis(ms)));
        }
        assert_eq!(sent.len(), 10, "{sent:?}");
        assert!(sent.windows(2).all(|w| w[1].linear > w[0].linear));
    }

    #[test]
    fn unplugging_mid_drive_sends_a_zero_at_once() {
        let mut g = pad();
        let mut t = teleop();
        let t0 = Instant::now();
        button(&mut g, PadButton::LeftBumper, 1.0);
        axis(&mut g, PadAxis::LeftStickX, -1.0);
        assert_eq!(frame(&mut t, &mut g, t0).len(), 1);
        let notice = g.on_event(PadEvent::Disconnected { pad: 1 });
        assert_eq!(
            notice,
            Some(PadNotice::Disconnected {
                name: "Xbox Wireless Controller".into(),
                was_driving: true
            })
        );
        let out = frame(&mut t, &mut g, t0 + Duration::from_millis(20));
        assert_eq!(out, vec![Twist::default()]);
        assert_eq!(g.status().state, PadState::NoPad);
        // Plugged back in with the dead-man still down: nothing until it is pressed again.
        g.on_event(PadEvent::Connected {
            pad: 1,
            name: "Xbox Wireless Controller".into(),
        });
        axis(&mut g, PadAxis::LeftStickY, 1.0);
        assert_eq!(g.analog(), Analog::default());
        // The backend dying is an unplug of every pad.
        button(&mut g, PadButton::LeftBumper, 1.0);
        assert!(!frame(&mut t, &mut g, t0 + Duration::from_millis(200)).is_empty());
        g.set_unavailable("the gamepad thread stopped".into());
        let out = frame(&mut t, &mut g, t0 + Duration::from_millis(210));
        assert_eq!(out, vec![Twist::default()]);
        assert!(matches!(g.status().state, PadState::Unavailable(_)));
    }

    #[test]
    fn the_stop_button_latches_like_the_toolbar_stop() {
        let mut g = pad();
        let mut t = teleop();
        let t0 = Instant::now();
        button(&mut g, PadButton::LeftBumper, 1.0);
        axis(&mut g, PadAxis::LeftStickY, 1.0);
        frame(&mut t, &mut g, t0);
        button(&mut g, PadButton::East, 1.0);
        let out = frame(&mut t, &mut g, t0 + Duration::from_millis(30));
        assert_eq!(out, vec![Twist::default()], "zero at once");
        assert!(t.is_stopped());
        // Still holding the dead-man and the stick: only zeros while latched.
        button(&mut g, PadButton::East, 0.0);
        for ms in (35..800).step_by(5) {
            for tw in frame(&mut t, &mut g, t0 + Duration::from_millis(ms)) {
                assert_eq!(tw, Twist::default());
            }
        }
        // Released from the window: the held stick drives only once let go and pushed again.
        t.release_stop();
        for ms in (800..1000).step_by(5) {
            for tw in frame(&mut t, &mut g, t0 + Duration::from_millis(ms)) {
                assert_eq!(tw, Twist::default());
            }
        }
        axis(&mut g, PadAxis::LeftStickY, 0.0);
        frame(&mut t, &mut g, t0 + Duration::from_millis(1000));
        axis(&mut g, PadAxis::LeftStickY, 1.0);
        let out = frame(&mut t, &mut g, t0 + Duration::from_millis(1005));
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].linear, 0.5);
    }

    #[test]
    fn the_first_pad_to_hold_its_deadman_drives_and_any_pad_stops() {
        let mut g = pad();
        g.on_event(PadEvent::Connected {
            pad: 2,
            name: "second".into(),
        });
        g.on_event(PadEvent::Button {
            pad: 2,
            button: PadButton::LeftBumper,
            value: 1.0,
        });
        g.on_event(PadEvent::Axis {
            pad: 2,
            axis: PadAxis::LeftStickY,
            value: -1.0,
        });
        button(&mut g, PadButton::LeftBumper, 1.0);
        axis(&mut g, PadAxis::LeftStickY, 1.0);
        assert_eq!(g.analog().linear, -1.0, "pad 2 held first");
        assert_eq!(g.status().name.as_deref(), Some("second"));
        button(&mut g, PadButton::East, 1.0);
        assert!(g.take_stop());
        assert!(!g.take_stop(), "one press, one STOP");
    }

    #[test]
    fn settings_file_round_trip_defaults_and_refusals() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sub").join(SETTINGS_FILE);
        assert_eq!(
            GamepadSettings::load(&p).unwrap(),
            GamepadSettings::default()
        );
        let s = GamepadSettings {
            deadman_button: PadButton::RightBumper,
            slow_button: None,
            speed: SpeedInput::Triggers,
            ..GamepadSettings::default()
        };
        s.save(&p).unwrap();
        assert_eq!(GamepadSettings::load(&p).unwrap(), s);
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(
            text.contains("\"deadman_button\": \"right_bumper\""),
            "{text}"
        );
        std::fs::write(&p, r#"{"deadzone": 0.2}"#).unwrap();
        assert_eq!(GamepadSettings::load(&p).unwrap().deadzone, 0.2);
        for (bad, says) in [
            (r#"{"deadzone": 2}"#, "deadzone"),
            (
                r#"{"stop_button": "left_bumper"}"#,
                "deadman_button and stop_button",
            ),
            (r#"{"deadman": "south"}"#, "unknown field"),
            (r#"{"stop_button": "Z"}"#, "unknown variant"),
        ] {
            std::fs::write(&p, bad).unwrap();
            let e = crate::report::chain(&GamepadSettings::load(&p).unwrap_err());
            assert!(e.contains(says) && e.contains("gamepad.json"), "{bad}: {e}");
        }
    }
}
