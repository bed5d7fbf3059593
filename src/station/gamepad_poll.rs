//! The small loop that reads real gamepads (gilrs: evdev through libudev on Linux) on a thread of
//! its own and hands [`PadEvent`]s to the GUI thread, waking it at each one so a release or an
//! unplug is acted on at once, not at the next repaint.
//!
//! Without gamepad support (no udev, no `/dev/input`, a container) the thread reports why once and
//! ends; the station runs as before. gilrs contexts are not `Send`, so the context lives and dies on
//! this thread.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, Sender, TryRecvError};
use std::thread::JoinHandle;
use std::time::Duration;

use super::gamepad::{PadAxis, PadButton, PadEvent};

/// What the poller says.
#[derive(Clone, Debug, PartialEq)]
pub enum PollMessage {
    /// A pad did something.
    Event(PadEvent),
    /// No gamepad support: why (the thread has ended).
    Unavailable(String),
}

/// The polling thread; stops when dropped.
pub struct GamepadPoller {
    rx: Receiver<PollMessage>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    ended: Option<String>,
}

/// How long one blocking wait for an event lasts before the stop flag is looked at again.
const POLL: Duration = Duration::from_millis(50);

fn button(b: gilrs::Button) -> Option<PadButton> {
    use gilrs::Button as G;
    Some(match b {
        G::South => PadButton::South,
        G::East => PadButton::East,
        G::North => PadButton::North,
        G::West => PadButton::West,
        // gilrs' names: LeftTrigger is the shoulder (LB), LeftTrigger2 the analog trigger (LT).
        G::LeftTrigger => PadButton::LeftBumper,
        G::RightTrigger => PadButton::RightBumper,
        G::LeftTrigger2 => PadButton::LeftTrigger,
        G::RightTrigger2 => PadButton::RightTrigger,
        G::Select => PadButton::Select,
        G::Start => PadButton::Start,
        G::Mode => PadButton::Mode,
        G::LeftThumb => PadButton::LeftStick,
        G::RightThumb => PadButton::RightStick,
        G::DPadUp => PadButton::DpadUp,
        G::DPadDown => PadButton::DpadDown,
        G::DPadLeft => PadButton::DpadLeft,
        G::DPadRight => PadButton::DpadRight,
        _ => return None,
    })
}

fn axis(a: gilrs::Axis) -> Option<PadAxis> {
    use gilrs::Axis as G;
    Some(match a {
        G::LeftStickX => PadAxis::LeftStickX,
        G::LeftStickY => PadAxis::LeftStickY,
        G::RightStickX => PadAxis::RightStickX,
        G::RightStickY => PadAxis::RightStickY,
        _ => return None,
    })
}

/// One gilrs event as ours (`None` for what the station does not use).
fn convert(gilrs: &gilrs::Gilrs, ev: gilrs::Event) -> Option<PadEvent> {
    use gilrs::EventType as E;
    let pad = usize::from(ev.id);
    match ev.event {
        E::Connected => Some(PadEvent::Connected {
            pad,
            name: gilrs
                .connected_gamepad(ev.id)
                .map_or_else(|| format!("gamepad {pad}"), |g| g.name().to_string()),
        }),
        E::Disconnected => Some(PadEvent::Disconnected { pad }),
        E::ButtonPressed(b, _) => Some(PadEvent::Button {
            pad,
            button: button(b)?,
            value: 1.0,
        }),
        E::ButtonReleased(b, _) => Some(PadEvent::Button {
            pad,
            button: button(b)?,
            value: 0.0,
        }),
        // Analog triggers report their travel here; digital buttons also come as Pressed/Released.
        E::ButtonChanged(b, v, _) => Some(PadEvent::Button {
            pad,
            button: button(b)?,
            value: v,
        }),
        E::AxisChanged(a, v, _) => Some(PadEvent::Axis {
            pad,
            axis: axis(a)?,
            value: v,
        }),
        _ => None,
    }
}

fn run(tx: &Sender<PollMessage>, wake: &(dyn Fn() + Send), stop: &AtomicBool) {
    let send = |m: PollMessage| {
        let ok = tx.send(m).is_ok();
        wake();
        ok
    };
    // gilrs' platform code has panicking paths (unimplemented backends, unwraps on device paths): a
    // panic here must end only gamepad support, with a reason, never the station.
    // gilrs' own error type is large; it is matched once, right below.
    #[allow(clippy::result_large_err)]
    let built = std::panic::catch_unwind(|| {
        gilrs::GilrsBuilder::new()
            .with_force_feedback(false)
            .build()
    });
    let mut gilrs = match built {
        Ok(Ok(g)) => g,
        Ok(Err(gilrs::Error::NotImplemented(_))) => {
            send(PollMessage::Unavailable(
                "gamepads are not supported on this platform".into(),
            ));
            return;
        }
        Ok(Err(e)) => {
            send(PollMessage::Unavailable(e.to_string()));
            return;
        }
        Err(_) => {
            send(PollMessage::Unavailable(
                "the gamepad library failed to start".into(),
            ));
            return;
        }
    };
    let present: Vec<PadEvent> = gilrs
        .gamepads()
        .map(|(id, g)| PadEvent::Connected {
            pad: usize::from(id),
            name: g.name().to_string(),
        })
        .collect();
    for e in present {
        if !send(PollMessage::Event(e)) {
            return;
        }
    }
    while !stop.load(Ordering::SeqCst) {
        let next = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            gilrs.next_event_blocking(Some(POLL))
        }));
        match next {
            Ok(Some(ev)) => {
                if let Some(e) = convert(&gilrs, ev)
                    && !send(PollMessage::Event(e))
                {
                    return;
                }
            }
            Ok(None) => {}
            Err(_) => {
                send(PollMessage::Unavailable(
                    "the gamepad library failed while reading a pad".into(),
                ));
                return;
            }
        }
    }
}

impl GamepadPoller {
    /// Starts the thread; `wake` is called after each message (the GUI asks for a frame).
    pub fn start(wake: Box<dyn Fn() + Send>) -> std::io::Result<Self> {
        let (tx, rx) = mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        let thread = std::thread::Builder::new().name("gamepad".into()).spawn({
            let stop = stop.clone();
            move || run(&tx, wake.as_ref(), &stop)
        })?;
        Ok(Self {
            rx,
            stop,
            thread: Some(thread),
            ended: None,
        })
    }

    /// Everything that arrived since the last call. When the thread has ended without saying
    /// why (it should not), says so once as [`PollMessage::Unavailable`].
    pub fn drain(&mut self) -> Vec<PollMessage> {
        let mut out = Vec::new();
        loop {
            match self.rx.try_recv() {
                Ok(m) => {
                    if let PollMessage::Unavailable(why) = &m {
                        self.ended = Some(why.clone());
                    }
                    out.push(m);
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    if self.ended.is_none() {
                        let why = "the gamepad thread stopped".to_string();
                        self.ended = Some(why.clone());
                        out.push(PollMessage::Unavailable(why));
                    }
                    break;
                }
            }
        }
        out
    }
}

impl Drop for GamepadPoller {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::warn!("the gamepad thread panicked");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gilrs_names_map_to_the_xbox_layout() {
        assert_eq!(
            button(gilrs::Button::LeftTrigger),
            Some(PadButton::LeftBumper)
        );
        assert_eq!(
            button(gilrs::Button::RightTrigger2),
            Some(PadButton::RightTrigger)
        );
        assert_eq!(button(gilrs::Button::East), Some(PadButton::East));
        assert_eq!(button(gilrs::Button::Unknown), None);
        assert_eq!(axis(gilrs::Axis::LeftStickY), Some(PadAxis::LeftStickY));
        assert_eq!(axis(gilrs::Axis::LeftZ), None);
    }

    /// On any machine (a pad or none, udev or none) the poller starts, says what it has, and
    /// stops when dropped.
    #[test]
    fn the_poller_starts_and_stops_with_or_without_pads() {
        let woken = Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let mut p = GamepadPoller::start(Box::new({
            let w = woken.clone();
            move || {
                w.fetch_add(1, Ordering::SeqCst);
            }
        }))
        .unwrap();
        std::thread::sleep(Duration::from_millis(300));
        let got = p.drain();
        for m in &got {
            match m {
                PollMessage::Event(PadEvent::Connected { name, .. }) => {
                    eprintln!("pad present: {name}")
                }
                PollMessage::Unavailable(why) => eprintln!("no gamepad support: {why}"),
                PollMessage::Event(_) => {}
            }
        }
        assert!(woken.load(Ordering::SeqCst) >= got.len());
        drop(p);
    }
}
