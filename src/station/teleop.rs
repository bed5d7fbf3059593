//! Teleoperation from the station, without egui: held inputs (keys, pad buttons, a gamepad's
//! sticks) become velocity set-points, published at a fixed rate while held, with a STOP latch.
//!
//! Rules ([`Teleop::tick`] decides what goes out, [`Teleop::drive`] hands it to a [`CommandSink`]):
//!
//! - While a direction is held and driving is enabled, the set-point goes out at
//!   [`TeleopConfig::rate_hz`] (and at once when a key changes or driving starts; a stick that
//!   moves is sampled at the rate, not sent every frame).
//! - On release, **one** zero goes out; then nothing (the robot's dead-man timeout covers a lost
//!   zero).
//! - [`Teleop::stop`] sends a zero at the next tick and **latches**: while latched, inputs are
//!   ignored and only zeros go out (at the rate, while a direction is held). After
//!   [`Teleop::release_stop`], directions still held count only once released and pressed again.
//! - Driving is enabled only for a selected live robot whose link is up; otherwise
//!   [`TeleopStatus::blocked`] says why. If the target changes or its link drops while moving, the
//!   robot that was moving gets one zero.

use std::time::{Duration, Instant};

pub use crate::link::command::{CommandSink, SinkError};
use crate::link::protocol::{MAX_CMD_ANGULAR, MAX_CMD_LINEAR};
pub use crate::mapping::geometry::Twist;

/// Limits and timing of teleoperation.
#[derive(Clone, Debug, PartialEq)]
pub struct TeleopConfig {
    /// Full forward / backward speed, m/s.
    pub max_linear: f64,
    /// Full turn rate, rad/s.
    pub max_angular: f64,
    /// Fraction of the limits in slow mode (Shift).
    pub slow_factor: f64,
    /// Set-points per second while driving.
    pub rate_hz: f64,
    /// The robot's dead-man timeout: it stops when no set-point arrived for this long. The station
    /// only checks that its rate beats it; the robot enforces it.
    pub deadman: Duration,
}

impl Default for TeleopConfig {
    /// A small rescue robot: 0.5 m/s, 1 rad/s, slow mode 30 %, 10 Hz, dead-man 0.5 s.
    fn default() -> Self {
        Self {
            max_linear: 0.5,
            max_angular: 1.0,
            slow_factor: 0.3,
            rate_hz: 10.0,
            deadman: Duration::from_millis(500),
        }
    }
}

/// A teleoperation setting that makes no sense.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TeleopError {
    /// Out of range; names the setting.
    #[error("teleop {field}: {what}")]
    Config {
        /// Which setting.
        field: &'static str,
        /// What is wrong.
        what: String,
    },
}

fn bad(field: &'static str, what: String) -> TeleopError {
    TeleopError::Config { field, what }
}

impl TeleopConfig {
    /// Checks the ranges: limits within what the protocol accepts, rate in (0, 100] Hz, slow
    /// factor in (0, 1], and at least two set-points per dead-man timeout.
    pub fn validate(&self) -> Result<(), TeleopError> {
        if !(self.max_linear > 0.0 && self.max_linear <= MAX_CMD_LINEAR) {
            return Err(bad(
                "max_linear",
                format!("{} m/s is outside (0, {MAX_CMD_LINEAR}]", self.max_linear),
            ));
        }
        if !(self.max_angular > 0.0 && self.max_angular <= MAX_CMD_ANGULAR) {
            return Err(bad(
                "max_angular",
                format!(
                    "{} rad/s is outside (0, {MAX_CMD_ANGULAR}]",
                    self.max_angular
                ),
            ));
        }
        if !(self.slow_factor > 0.0 && self.slow_factor <= 1.0) {
            return Err(bad(
                "slow_factor",
                format!("{} is outside (0, 1]", self.slow_factor),
            ));
        }
        if !(self.rate_hz > 0.0 && self.rate_hz <= 100.0) {
            return Err(bad(
                "rate_hz",
                format!("{} Hz is outside (0, 100]", self.rate_hz),
            ));
        }
        if self.period() * 2 > self.deadman {
            return Err(bad(
                "deadman",
                format!(
                    "{:?} is less than two periods at {} Hz: the robot would stop between set-points",
                    self.deadman, self.rate_hz
                ),
            ));
        }
        Ok(())
    }

    /// Time between set-points.
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.rate_hz.clamp(0.01, 1000.0))
    }
}

/// What the operator holds down right now (keys and pad buttons together).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DriveInput {
    /// Forward (Up / W, pad "Forward").
    pub forward: bool,
    /// Backward (Down / S, pad "Back").
    pub back: bool,
    /// Turn left, counter-clockwise (Left / A, pad "Turn left").
    pub left: bool,
    /// Turn right (Right / D, pad "Turn right").
    pub right: bool,
    /// Slow mode (Shift, or the panel's toggle).
    pub slow: bool,
}

impl DriveInput {
    /// True when some direction is held (slow alone drives nothing).
    pub fn any(&self) -> bool {
        self.forward || self.back || self.left || self.right
    }

    /// Both inputs together (a key or a pad button).
    pub fn or(self, other: DriveInput) -> DriveInput {
        DriveInput {
            forward: self.forward || other.forward,
            back: self.back || other.back,
            left: self.left || other.left,
            right: self.right || other.right,
            slow: self.slow || other.slow,
        }
    }
}

/// Proportional input (a gamepad's stick or triggers): fractions of the limits, each in
/// [−1, 1], added to the keys' directions and clamped, then scaled like them (slow mode too).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Analog {
    /// Forward (+) / backward (−).
    pub linear: f64,
    /// Turn left, counter-clockwise (+) / right (−).
    pub angular: f64,
}

impl Analog {
    /// True when it asks for nothing.
    pub fn is_zero(&self) -> bool {
        self.linear == 0.0 && self.angular == 0.0
    }

    /// Clamped into [−1, 1]; anything not finite is 0 (never a runaway).
    pub fn clamped(self) -> Analog {
        let c = |v: f64| {
            if v.is_finite() {
                v.clamp(-1.0, 1.0)
            } else {
                0.0
            }
        };
        Analog {
            linear: c(self.linear),
            angular: c(self.angular),
        }
    }
}

/// Which robot the operator would drive, as the station knows it.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum DriveTarget {
    /// No robot selected.
    #[default]
    NoRobot,
    /// The selected robot is replayed or loaded from a file.
    Replay,
    /// The selected robot is live, but the station has no way to send commands.
    NoCommandLink,
    /// A live robot; `link_up` from its presence (liveliness) on the link.
    Robot {
        /// Link id.
        id: String,
        /// True while it is present.
        link_up: bool,
    },
}

/// Why driving is disabled.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Blocked {
    /// No robot selected.
    NoRobot,
    /// A replayed robot.
    Replay,
    /// No command link.
    NoCommandLink,
    /// The robot's link is down.
    LinkDown,
    /// STOP is latched.
    StopLatched,
}

impl Blocked {
    /// The reason as the panel shows it.
    pub fn text(self) -> &'static str {
        match self {
            Blocked::NoRobot => "no robot selected",
            Blocked::Replay => "replay: nothing to drive",
            Blocked::NoCommandLink => "no command link to this robot",
            Blocked::LinkDown => "link down",
            Blocked::StopLatched => "STOP latched",
        }
    }
}

/// One set-point to send.
#[derive(Clone, Debug, PartialEq)]
pub struct Outgoing {
    /// Robot id.
    pub robot_id: String,
    /// The set-point.
    pub twist: Twist,
}

/// What the teleop panel shows.
#[derive(Clone, Debug, PartialEq)]
pub struct TeleopStatus {
    /// True when held inputs would drive the robot.
    pub enabled: bool,
    /// Why not, when disabled.
    pub blocked: Option<Blocked>,
    /// The set-point the inputs ask for now (zero when disabled).
    pub setpoint: Twist,
    /// STOP is latched.
    pub stop_latched: bool,
    /// Slow mode is on.
    pub slow: bool,
    /// The robot driven (or that would be).
    pub robot: Option<String>,
    /// Set-points handed to the sink so far.
    pub sent: u64,
    /// The sink's last error.
    pub last_error: Option<String>,
}

/// A sink that keeps every command with its time (tests, and a log of what was sent).
#[derive(Clone, Debug, Default)]
pub struct RecordingSink {
    log: std::sync::Arc<std::sync::Mutex<Vec<(Instant, Outgoing)>>>,
}

impl RecordingSink {
    /// Everything sent so far (the sink and its clones share one log).
    pub fn sent(&self) -> Vec<(Instant, Outgoing)> {
        self.log
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone()
    }
}

impl CommandSink for RecordingSink {
    fn send(&mut self, robot_id: &str, twist: Twist) -> Result<(), SinkError> {
        self.log
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .push((
                Instant::now(),
                Outgoing {
                    robot_id: robot_id.to_string(),
                    twist,
                },
            ));
        Ok(())
    }
}

/// The teleoperation state machine.
#[derive(Clone, Debug)]
pub struct Teleop {
    config: TeleopConfig,
    input: DriveInput,
    analog: Analog,
    /// The keys behind the last set-point sent (a key change goes out at once).
    sent_input: DriveInput,
    target: DriveTarget,
    latched: bool,
    /// After STOP is released, held directions count only once all are released.
    rearm: bool,
    stop_pending: Option<String>,
    /// The robot last sent a set-point that was not followed by a zero yet.
    moving: Option<String>,
    last_setpoint: Option<Twist>,
    next_due: Option<Instant>,
    sent: u64,
    last_error: Option<String>,
}

const ZERO: Twist = Twist {
    linear: 0.0,
    angular: 0.0,
};

impl Teleop {
    /// A teleop with these settings (check them with [`TeleopConfig::validate`] first).
    pub fn new(config: TeleopConfig) -> Self {
        Self {
            config,
            input: DriveInput::default(),
            analog: Analog::default(),
            sent_input: DriveInput::default(),
            target: DriveTarget::NoRobot,
            latched: false,
            rearm: false,
            stop_pending: None,
            moving: None,
            last_setpoint: None,
            next_due: None,
            sent: 0,
            last_error: None,
        }
    }

    /// The settings.
    pub fn config(&self) -> &TeleopConfig {
        &self.config
    }

    /// What is held now (call every frame).
    pub fn set_input(&mut self, input: DriveInput) {
        self.input = input;
        if self.rearm && !self.held() {
            self.rearm = false;
        }
    }

    /// The proportional input now (a gamepad; call every frame, zero when none).
    pub fn set_analog(&mut self, analog: Analog) {
        self.analog = analog.clamped();
        if self.rearm && !self.held() {
            self.rearm = false;
        }
    }

    /// The proportional input.
    pub fn analog(&self) -> Analog {
        self.analog
    }

    /// True while something asks to drive (a direction key or button, or the stick off rest).
    pub fn held(&self) -> bool {
        self.input.any() || !self.analog.is_zero()
    }

    /// The inputs held.
    pub fn input(&self) -> DriveInput {
        self.input
    }

    /// Which robot would be driven (call every frame).
    pub fn set_target(&mut self, target: DriveTarget) {
        self.target = target;
    }

    /// STOP: a zero goes out at the next tick and the latch holds until [`Teleop::release_stop`].
    pub fn stop(&mut self) {
        self.latched = true;
        let robot = match &self.target {
            DriveTarget::Robot { id, .. } => Some(id.clone()),
            _ => self.moving.clone(),
        };
        if let Some(r) = robot {
            tracing::info!("teleop: STOP for {r}");
            self.stop_pending = Some(r);
        }
    }

    /// Releases the STOP latch.
    pub fn release_stop(&mut self) {
        if self.latched {
            tracing::info!("teleop: STOP released");
        }
        self.latched = false;
        self.rearm = self.held();
    }

    /// True while STOP is latched.
    pub fn is_stopped(&self) -> bool {
        self.latched
    }

    fn robot_id(&self) -> Option<&str> {
        match &self.target {
            DriveTarget::Robot { id, .. } => Some(id),
            _ => None,
        }
    }

    /// Why driving is disabled, or `None` when enabled.
    pub fn blocked(&self) -> Option<Blocked> {
        match &self.target {
            DriveTarget::NoRobot => Some(Blocked::NoRobot),
            DriveTarget::Replay => Some(Blocked::Replay),
            DriveTarget::NoCommandLink => Some(Blocked::NoCommandLink),
            DriveTarget::Robot { link_up: false, .. } => Some(Blocked::LinkDown),
            DriveTarget::Robot { link_up: true, .. } if self.latched => Some(Blocked::StopLatched),
            DriveTarget::Robot { .. } => None,
        }
    }

    /// The set-point the held inputs ask for, within the limits (zero when disabled).
    pub fn setpoint(&self) -> Twist {
        if self.blocked().is_some() || self.rearm {
            return ZERO;
        }
        let i = self.input;
        let f = if i.slow { self.config.slow_factor } else { 1.0 };
        let axis = |plus: bool, minus: bool, analog: f64| {
            (f64::from(i8::from(plus) - i8::from(minus)) + analog).clamp(-1.0, 1.0)
        };
        Twist {
            linear: axis(i.forward, i.back, self.analog.linear) * self.config.max_linear * f,
            angular: axis(i.left, i.right, self.analog.angular) * self.config.max_angular * f,
        }
    }

    /// For the panel.
    pub fn status(&self) -> TeleopStatus {
        let blocked = self.blocked();
        TeleopStatus {
            enabled: blocked.is_none(),
            blocked,
            setpoint: self.setpoint(),
            stop_latched: self.latched,
            slow: self.input.slow,
            robot: self.robot_id().map(str::to_string),
            sent: self.sent,
            last_error: self.last_error.clone(),
        }
    }

    fn schedule(&mut self, now: Instant) {
        let period = self.config.period();
        // Keep the cadence when on time; restart it after a late frame or a change.
        self.next_due = Some(match self.next_due {
            Some(d) if now >= d && now < d + period => d + period,
            _ => now + period,
        });
    }

    /// What to send now. Call every frame (and at least at the rate while
    /// [`Teleop::wants_ticks`]).
    pub fn tick(&mut self, now: Instant) -> Vec<Outgoing> {
        let mut out = Vec::new();
        let zero = |id: &str| Outgoing {
            robot_id: id.to_string(),
            twist: ZERO,
        };
        if let Some(r) = self.stop_pending.take() {
            out.push(zero(&r));
            if self.moving.as_deref() == Some(r.as_str()) {
                self.moving = None;
            }
            self.last_setpoint = Some(ZERO);
            self.next_due = Some(now + self.config.period());
        }
        let enabled = match self.blocked() {
            None => self.robot_id().map(str::to_string),
            _ => None,
        };
        if let Some(m) = self.moving.clone()
            && enabled.as_deref() != Some(m.as_str())
        {
            // Disabled (link down, latched, other robot selected) while moving: one zero.
            out.push(zero(&m));
            self.moving = None;
            self.last_setpoint = None;
            self.next_due = None;
        }
        let due = self.next_due.is_none_or(|d| now >= d);
        match enabled {
            Some(id) if self.held() && !self.rearm => {
                let sp = self.setpoint();
                let changed = self.last_setpoint != Some(sp);
                // A key, a start or a stop goes out at once; a stick that only moved waits for
                // the next period, so a sweeping stick keeps the rate.
                let urgent = changed
                    && (self.input != self.sent_input
                        || self.last_setpoint.is_none_or(|l| l == ZERO)
                        || sp == ZERO);
                if due || urgent {
                    out.push(Outgoing {
                        robot_id: id.clone(),
                        twist: sp,
                    });
                    if urgent {
                        self.next_due = None;
                    }
                    self.last_setpoint = Some(sp);
                    self.sent_input = self.input;
                    self.moving = Some(id);
                    self.schedule(now);
                }
            }
            Some(id) => {
                if self.moving.take().is_some() {
                    out.push(zero(&id));
                }
                self.last_setpoint = None;
                self.next_due = None;
            }
            None => {
                // Latched with a direction held: zeros at the rate, so the robot hears "stop"
                // whatever it heard before.
                if self.latched
                    && self.held()
                    && let DriveTarget::Robot { id, link_up: true } = &self.target
                    && due
                    && out.is_empty()
                {
                    out.push(zero(id));
                    self.schedule(now);
                }
            }
        }
        out
    }

    /// True while ticks are needed at the rate (driving, or zeros pending): the GUI keeps
    /// repainting until then.
    pub fn wants_ticks(&self) -> bool {
        self.stop_pending.is_some() || self.moving.is_some() || self.held()
    }

    /// Time until the next set-point is due, for the GUI's repaint request.
    pub fn next_due_in(&self, now: Instant) -> Duration {
        self.next_due
            .map_or(self.config.period(), |d| d.saturating_duration_since(now))
    }

    /// Ticks and hands what is due to `sink`; returns how many went out.
    pub fn drive(&mut self, now: Instant, sink: &mut dyn CommandSink) -> usize {
        let mut n = 0;
        for o in self.tick(now) {
            match sink.send(&o.robot_id, o.twist) {
                Ok(()) => {
                    self.sent += 1;
                    n += 1;
                    self.last_error = None;
                }
                Err(e) => {
                    if self.last_error.is_none() {
                        tracing::warn!("teleop: cannot send to {}: {e}", o.robot_id);
                    }
                    self.last_error = Some(e.to_string());
                }
            }
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn live(id: &str) -> DriveTarget {
        DriveTarget::Robot {
            id: id.into(),
            link_up: true,
        }
    }

    fn fwd() -> DriveInput {
        DriveInput {
            forward: true,
            ..DriveInput::default()
        }
    }

    /// Ticks every 5 ms from `t0` for `ms`; returns (time offset, outgoing) pairs.
    fn run(t: &mut Teleop, t0: Instant, from_ms: u64, to_ms: u64) -> Vec<(u64, Outgoing)> {
        let mut out = Vec::new();
        for ms in (from_ms..to_ms).step_by(5) {
            for o in t.tick(t0 + Duration::from_millis(ms)) {
                out.push((ms, o));
            }
        }
        out
    }

    #[test]
    fn defaults_are_valid_and_nonsense_is_refused() {
        assert_eq!(TeleopConfig::default().validate(), Ok(()));
        for bad in [
            TeleopConfig {
                max_linear: f64::NAN,
                ..TeleopConfig::default()
            },
            TeleopConfig {
                max_angular: 50.0,
                ..TeleopConfig::default()
            },
            TeleopConfig {
                rate_hz: 0.0,
                ..TeleopConfig::default()
            },
            TeleopConfig {
                slow_factor: 1.5,
                ..TeleopConfig::default()
            },
            TeleopConfig {
                rate_hz: 3.0,
                ..TeleopConfig::default()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn held_input_goes_out_at_the_rate_and_release_sends_one_zero() {
        let mut t = Teleop::new(TeleopConfig::default());
        t.set_target(live("r1"));
        let t0 = Instant::now();
        assert!(
            run(&mut t, t0, 0, 300).is_empty(),
            "nothing held, nothing sent"
        );
        t.set_input(fwd());
        let sent = run(&mut t, t0, 300, 1300);
        assert_eq!(sent.len(), 10, "{sent:?}");
        assert!(sent.iter().all(|(_, o)| o.robot_id == "r1"
            && o.twist
                == Twist {
                    linear: 0.5,
                    angular: 0.0
                }));
        for w in sent.windows(2) {
            assert_eq!(w[1].0 - w[0].0, 100, "fixed 10 Hz cadence");
        }
        t.set_input(DriveInput::default());
        let after = run(&mut t, t0, 1300, 2300);
        assert_eq!(after.len(), 1);
        assert_eq!(after[0].1.twist, Twist::default());
        assert_eq!(after[0].0, 1300, "the zero goes out at once");
        assert!(!t.wants_ticks());
    }

    #[test]
    fn a_change_goes_out_at_once_and_slow_mode_scales() {
        let mut t = Teleop::new(TeleopConfig::default());
        t.set_target(live("r1"));
        let t0 = Instant::now();
        t.set_input(fwd());
        assert_eq!(run(&mut t, t0, 0, 50).len(), 1);
        t.set_input(DriveInput {
            left: true,
            slow: true,
            ..fwd()
        });
        let sent = run(&mut t, t0, 50, 55);
        assert_eq!(sent.len(), 1);
        let tw = sent[0].1.twist;
        assert!((tw.linear - 0.15).abs() < 1e-12 && (tw.angular - 0.3).abs() < 1e-12);
        t.set_input(DriveInput {
            back: true,
            right: true,
            ..DriveInput::default()
        });
        assert_eq!(
            t.setpoint(),
            Twist {
                linear: -0.5,
                angular: -1.0
            }
        );
        // Opposite directions cancel.
        t.set_input(DriveInput {
            forward: true,
            back: true,
            ..DriveInput::default()
        });
        assert_eq!(t.setpoint(), Twist::default());
    }

    #[test]
    fn stop_sends_zero_at_once_latches_and_release_needs_a_fresh_press() {
        let mut t = Teleop::new(TeleopConfig::default());
        t.set_target(live("r1"));
        let t0 = Instant::now();
        t.set_input(fwd());
        run(&mut t, t0, 0, 250);
        t.stop();
        let s = t.tick(t0 + Duration::from_millis(251));
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].twist, Twist::default());
        assert_eq!(t.status().blocked, Some(Blocked::StopLatched));
        assert_eq!(t.setpoint(), Twist::default());
        // Held input while latched: only zeros.
        let latched = run(&mut t, t0, 255, 1255);
        assert!(!latched.is_empty());
        assert!(latched.iter().all(|(_, o)| o.twist == Twist::default()));
        // Released with the key still held: nothing until it is released and pressed again.
        t.release_stop();
        assert!(t.status().enabled);
        assert!(
            run(&mut t, t0, 1255, 1500)
                .iter()
                .all(|(_, o)| o.twist == Twist::default())
        );
        t.set_input(DriveInput::default());
        run(&mut t, t0, 1500, 1600);
        t.set_input(fwd());
        let again = run(&mut t, t0, 1600, 1700);
        assert_eq!(again.len(), 1);
        assert_eq!(again[0].1.twist.linear, 0.5);
    }

    #[test]
    fn disabled_without_a_live_link_and_a_drop_while_moving_sends_one_zero() {
        let mut t = Teleop::new(TeleopConfig::default());
        let t0 = Instant::now();
        t.set_input(fwd());
        for (target, why) in [
            (DriveTarget::NoRobot, Blocked::NoRobot),
            (DriveTarget::Replay, Blocked::Replay),
            (DriveTarget::NoCommandLink, Blocked::NoCommandLink),
            (
                DriveTarget::Robot {
                    id: "r1".into(),
                    link_up: false,
                },
                Blocked::LinkDown,
            ),
        ] {
            t.set_target(target);
            assert_eq!(t.status().blocked, Some(why));
            assert!(!why.text().is_empty());
            assert!(run(&mut t, t0, 0, 500).is_empty(), "{why:?}");
        }
        t.set_target(live("r1"));
        assert_eq!(run(&mut t, t0, 500, 600).len(), 1);
        t.set_target(DriveTarget::Robot {
            id: "r1".into(),
            link_up: false,
        });
        let s = run(&mut t, t0, 600, 1600);
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].1.twist, Twist::default());
        // Switching robots while driving: the old one gets its zero, the new one the set-point.
        t.set_target(live("r1"));
        run(&mut t, t0, 1600, 1700);
        t.set_target(live("r2"));
        let s = t.tick(t0 + Duration::from_millis(1700));
        assert_eq!(s.len(), 2);
        assert_eq!(
            (s[0].robot_id.as_str(), s[0].twist),
            ("r1", Twist::default())
        );
        assert_eq!(s[1].robot_id, "r2");
        assert_eq!(s[1].twist.linear, 0.5);
    }

    #[test]
    fn drive_hands_commands_to_the_sink() {
        let mut t = Teleop::new(TeleopConfig::default());
        t.set_target(live("r1"));
        t.set_input(fwd());
        let sink = RecordingSink::default();
        let mut s = sink.clone();
        assert_eq!(t.drive(Instant::now(), &mut s), 1);
        assert_eq!(sink.sent().len(), 1);
        assert_eq!(t.status().sent, 1);
    }
}
