//! Teleoperation through the station window (egui_kittest, AccessKit labels): keys and the pad
//! produce set-points on a recording sink; STOP (button or Space) latches; "Release STOP" releases.

mod common;

use std::time::{Duration, Instant};

use egui::Key;
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use rescue_station::station::teleop::{Blocked, Outgoing, RecordingSink, Twist};
use rescue_station::ui::app::{AppConfig, StationApp};

fn app(present: Option<bool>) -> (StationApp, RecordingSink) {
    let mut app = StationApp::new(AppConfig::default());
    let r = app.state.robot_entry("sim1", "Test robot");
    r.health.present = present;
    let sink = RecordingSink::default();
    app.set_command_sink(Box::new(sink.clone()));
    (app, sink)
}

use common::station_harness as harness;

use common::frames_for;

fn since(sink: &RecordingSink, t: Instant) -> Vec<Outgoing> {
    sink.sent()
        .into_iter()
        .filter(|(at, _)| *at >= t)
        .map(|(_, o)| o)
        .collect()
}

const FULL_AHEAD: Twist = Twist {
    linear: 0.5,
    angular: 0.0,
};

#[test]
fn holding_an_arrow_key_drives_at_the_rate_and_release_sends_one_zero() {
    let (app, sink) = app(Some(true));
    let mut h = harness(app);
    h.run();
    assert!(h.state().teleop().status().enabled);
    let t0 = Instant::now();
    h.key_down(Key::ArrowUp);
    frames_for(&mut h, Duration::from_millis(1000));
    let held = since(&sink, t0);
    assert!(
        (9..=12).contains(&held.len()),
        "{} commands in 1 s: {held:?}",
        held.len()
    );
    assert!(
        held.iter()
            .all(|o| o.robot_id == "sim1" && o.twist == FULL_AHEAD)
    );
    let t1 = Instant::now();
    h.key_up(Key::ArrowUp);
    frames_for(&mut h, Duration::from_millis(400));
    let after = since(&sink, t1);
    assert_eq!(after.len(), 1, "{after:?}");
    assert_eq!(after[0].twist, Twist::default());

    // Shift + Left: slow turn.
    let t2 = Instant::now();
    h.key_down_modifiers(egui::Modifiers::SHIFT, Key::ArrowLeft);
    frames_for(&mut h, Duration::from_millis(150));
    let slow = since(&sink, t2);
    assert!(!slow.is_empty());
    assert!((slow[0].twist.angular - 0.3).abs() < 1e-9, "{slow:?}");
    h.key_up_modifiers(egui::Modifiers::SHIFT, Key::ArrowLeft);
    frames_for(&mut h, Duration::from_millis(50));
}

#[test]
fn keys_do_not_drive_while_a_text_field_has_the_keyboard() {
    let (app, sink) = app(Some(true));
    let mut h = harness(app);
    // A victim, and its note field focused.
    h.get_by_label("Victim (V)").click();
    h.run();
    h.get_by_label("Map").click();
    h.run();
    h.get_by_label("Note").click();
    h.run();
    assert!(h.ctx.egui_wants_keyboard_input());
    h.key_down(Key::W);
    h.key_down(Key::ArrowUp);
    frames_for(&mut h, Duration::from_millis(300));
    assert!(sink.sent().is_empty(), "{:?}", sink.sent());
    h.key_up(Key::W);
    h.key_up(Key::ArrowUp);
    h.run();
}

#[test]
fn stop_latches_the_pad_is_ignored_and_release_stop_releases() {
    let (app, sink) = app(Some(true));
    let mut h = harness(app);
    h.run();
    // The pad: hold "Forward".
    let fwd = h.get_by_label("Forward").rect().center();
    let t0 = Instant::now();
    h.hover_at(fwd);
    h.drag_at(fwd);
    frames_for(&mut h, Duration::from_millis(350));
    let pad = since(&sink, t0);
    assert!(pad.len() >= 3, "{pad:?}");
    assert!(pad.iter().all(|o| o.twist == FULL_AHEAD));
    h.drop_at(fwd);
    frames_for(&mut h, Duration::from_millis(50));

    // Drive with the key, then STOP by its label.
    h.key_down(Key::ArrowUp);
    frames_for(&mut h, Duration::from_millis(200));
    let t1 = Instant::now();
    h.get_by_label("STOP").click();
    h.run();
    // The click lands within a frame or two; at most the set-point due meanwhile precedes the
    // zero.
    let stop = since(&sink, t1);
    let zero_at = stop
        .iter()
        .position(|o| o.twist == Twist::default())
        .expect("no zero after STOP");
    assert!(zero_at <= 1, "{stop:?}");
    let status = h.state().teleop().status();
    assert!(status.stop_latched);
    assert_eq!(status.blocked, Some(Blocked::StopLatched));
    // Latched: the held key and the pad send only zeros.
    frames_for(&mut h, Duration::from_millis(300));
    let fwd = h.get_by_label("Forward").rect().center();
    h.hover_at(fwd);
    h.drag_at(fwd);
    frames_for(&mut h, Duration::from_millis(300));
    h.drop_at(fwd);
    h.key_up(Key::ArrowUp);
    frames_for(&mut h, Duration::from_millis(50));
    let latched: Vec<Outgoing> = since(&sink, t1).into_iter().skip(zero_at).collect();
    assert!(latched.len() > 1);
    assert!(
        latched.iter().all(|o| o.twist == Twist::default()),
        "{latched:?}"
    );

    // Release, press again: it drives.
    h.get_by_label("Release STOP").click();
    h.run();
    assert!(!h.state().teleop().is_stopped());
    assert!(h.state().teleop().status().enabled);
    let t2 = Instant::now();
    h.key_down(Key::ArrowUp);
    frames_for(&mut h, Duration::from_millis(150));
    let again = since(&sink, t2);
    assert_eq!(again.first().map(|o| o.twist), Some(FULL_AHEAD));

    // Space is STOP too.
    let t3 = Instant::now();
    h.key_press(Key::Space);
    h.step();
    assert!(h.state().teleop().is_stopped());
    assert_eq!(
        since(&sink, t3).first().map(|o| o.twist),
        Some(Twist::default()),
        "Space: zero in the same frame"
    );
    h.key_up(Key::ArrowUp);
    h.run();
}

#[test]
fn driving_is_off_with_a_reason_when_the_link_is_down_or_the_robot_is_replayed() {
    for (present, why) in [
        (Some(false), "driving off: link down"),
        (None, "driving off: replay: nothing to drive"),
    ] {
        let (app, sink) = app(present);
        let mut h = harness(app);
        h.run();
        h.get_by_label(why);
        h.key_down(Key::ArrowUp);
        frames_for(&mut h, Duration::from_millis(200));
        assert!(sink.sent().is_empty(), "{present:?}: {:?}", sink.sent());
        h.key_up(Key::ArrowUp);
        h.run();
    }
}

#[test]
fn the_window_drives_the_built_in_simulated_robot_over_the_link() {
    use rescue_station::sim::PilotMode;
    use rescue_station::station::source::Source;
    use rescue_station::ui::app::LiveChoice;
    let app = StationApp::new(AppConfig {
        live: LiveChoice::Simulated,
        ..AppConfig::default()
    });
    let mut h = harness(app);
    let mode = |h: &Harness<'_, StationApp>| {
        h.state().sources.iter().find_map(|s| match s {
            Source::Live(l) => l.sim_mode().map(|(_, m)| m),
            _ => None,
        })
    };
    let until = Instant::now() + Duration::from_secs(20);
    while !h.state().teleop().status().enabled {
        assert!(Instant::now() < until, "{:?}", h.state().teleop().status());
        frames_for(&mut h, Duration::from_millis(50));
    }
    assert_eq!(mode(&h), Some(PilotMode::Auto));
    h.get_by_label("AUTO");
    h.key_down(Key::ArrowLeft);
    let until = Instant::now() + Duration::from_secs(10);
    while mode(&h) != Some(PilotMode::Manual) {
        assert!(Instant::now() < until, "the sim never went manual");
        frames_for(&mut h, Duration::from_millis(50));
    }
    h.key_up(Key::ArrowLeft);
    frames_for(&mut h, Duration::from_millis(100));
    h.get_by_label("MANUAL");
    assert!(h.state().teleop().status().sent >= 2);
    assert_eq!(h.state().teleop().status().last_error, None);
}

/// A gamepad through the window (synthetic events, as the polling thread delivers them): the
/// Drive panel names the pad and its state, the stick drives only with the dead-man held, the
/// pad's STOP latches like the toolbar's, and unplugging it mid-drive sends a zero at once.
#[test]
fn a_gamepad_drives_with_its_deadman_shows_in_the_drive_panel_and_unplugging_stops() {
    use rescue_station::station::gamepad::{PadAxis, PadButton, PadEvent};
    let (app, sink) = app(Some(true));
    let mut h = harness(app);
    h.run();
    h.get_by_label_contains("no gamepad connected");
    h.state_mut().gamepad_event(PadEvent::Connected {
        pad: 0,
        name: "Xbox Wireless Controller".into(),
    });
    h.run();
    h.get_by_label_contains("Xbox Wireless Controller: hold LB to drive, B STOP");
    h.get_by_label_contains("gamepad connected: Xbox Wireless Controller");

    // Stick forward without the dead-man: nothing.
    h.state_mut().gamepad_event(PadEvent::Axis {
        pad: 0,
        axis: PadAxis::LeftStickY,
        value: 1.0,
    });
    frames_for(&mut h, Duration::from_millis(200));
    assert!(sink.sent().is_empty(), "{:?}", sink.sent());

    // LB held: full ahead at the keyboard's rate.
    let t0 = Instant::now();
    h.state_mut().gamepad_event(PadEvent::Button {
        pad: 0,
        button: PadButton::LeftBumper,
        value: 1.0,
    });
    frames_for(&mut h, Duration::from_millis(1000));
    let held = since(&sink, t0);
    assert!(
        (9..=12).contains(&held.len()),
        "{} commands in 1 s: {held:?}",
        held.len()
    );
    assert!(held.iter().all(|o| o.twist == FULL_AHEAD), "{held:?}");
    h.get_by_label_contains("Xbox Wireless Controller: driving (LB held)");

    // Unplugged while driving: one zero at once, the panel and the status bar say so.
    let t1 = Instant::now();
    h.state_mut()
        .gamepad_event(PadEvent::Disconnected { pad: 0 });
    h.step();
    let after = since(&sink, t1);
    assert_eq!(after.len(), 1, "{after:?}");
    assert_eq!(after[0].twist, Twist::default());
    frames_for(&mut h, Duration::from_millis(300));
    assert_eq!(since(&sink, t1).len(), 1, "nothing more after the zero");
    h.get_by_label_contains("no gamepad connected");
    h.get_by_label_contains("disconnected while driving: stop sent");

    // Back, driving, then its STOP button: zero at once and latched as the toolbar's STOP.
    h.state_mut().gamepad_event(PadEvent::Connected {
        pad: 0,
        name: "Xbox Wireless Controller".into(),
    });
    h.state_mut().gamepad_event(PadEvent::Button {
        pad: 0,
        button: PadButton::LeftBumper,
        value: 1.0,
    });
    h.state_mut().gamepad_event(PadEvent::Axis {
        pad: 0,
        axis: PadAxis::LeftStickX,
        value: 1.0,
    });
    frames_for(&mut h, Duration::from_millis(150));
    assert!(since(&sink, t1).iter().any(|o| o.twist.angular == -1.0));
    let t2 = Instant::now();
    h.state_mut().gamepad_event(PadEvent::Button {
        pad: 0,
        button: PadButton::East,
        value: 1.0,
    });
    h.step();
    let stop = since(&sink, t2);
    assert_eq!(stop.first().map(|o| o.twist), Some(Twist::default()));
    assert_eq!(
        h.state().teleop().status().blocked,
        Some(Blocked::StopLatched)
    );
    h.get_by_label("Release STOP");
    frames_for(&mut h, Duration::from_millis(300));
    assert!(
        since(&sink, t2).iter().all(|o| o.twist == Twist::default()),
        "only zeros while latched"
    );
}
