//! The station window driven through its widgets (egui_kittest, AccessKit labels), plus snapshot
//! tests of the map view. No display needed: snapshots render on the CPU (pin
//! `WGPU_BACKEND=vulkan` with lavapipe, as CI does).

mod common;

use std::path::{Path, PathBuf};

use egui::{Key, Modifiers};
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use rescue_station::mapping::geometry::Pose2;
use rescue_station::mapping::grid::{BeliefGrid, CellIndex};
use rescue_station::mapping::render::ColorScheme;
use rescue_station::session::annotations::{FeatureKind, MarkerKind};
use rescue_station::session::{LayerSource, Session};
use rescue_station::station::app_state::{AppState, LiveLayer, Tool};
use rescue_station::station::view::{ScreenRect, ViewTransform};
use rescue_station::ui::app::{AppConfig, StationApp};
use rescue_station::ui::map_view::{MapViewUi, map_view_ui};

/// A 12 m × 8 m room at 0.25 m: walls occupied, the inside free with a gradient, a doorway, a
/// pillar; the robot drove along the middle.
fn room_robot(state: &mut AppState) {
    let mut g = BeliefGrid::new(0.25).unwrap();
    let v = g.begin_change();
    for i in -4..=44 {
        for j in -4..=28 {
            let wall = i == -4 || i == 44 || j == -4 || j == 28;
            let door = i == 44 && (10..14).contains(&j);
            let pillar = (18..22).contains(&i) && (18..22).contains(&j);
            let belief = if door {
                -200
            } else if wall || pillar {
                250
            } else {
                -((i + 5) as i16 * 5).min(250)
            };
            g.set_in_batch(CellIndex::new(i, j), belief, v);
        }
    }
    let r = state.robot_entry("sim1", "Test robot");
    r.layers.push(LiveLayer::new(
        "onboard",
        LayerSource::Onboard { epoch: 1 },
        250,
        g,
    ));
    for k in 0..=20 {
        let x = 0.5 * k as f64;
        r.path
            .push(k as f64, Pose2::new(x, 3.0 + (x * 0.4).sin(), 0.3));
    }
}

fn app(data_dir: Option<PathBuf>) -> StationApp {
    let mut app = StationApp::new(AppConfig {
        data_dir,
        ..AppConfig::default()
    });
    room_robot(&mut app.state);
    app
}

use common::station_harness as harness;

fn victims(h: &Harness<'_, StationApp>) -> Vec<(u32, String)> {
    h.state()
        .state
        .annotations()
        .victims()
        .iter()
        .filter_map(|m| m.victim_number().map(|n| (n, m.note.clone())))
        .collect()
}

/// Picks the victim tool and clicks the middle of the map.
fn drop_victim(h: &mut Harness<'_, StationApp>) {
    h.get_by_label("Victim (V)").click();
    h.run();
    h.get_by_label("Map").click();
    h.run();
}

#[test]
fn drop_a_victim_type_a_note_and_see_it_in_the_list() {
    let mut h = harness(app(None));
    drop_victim(&mut h);
    assert_eq!(victims(&h), vec![(1, String::new())]);
    // The victim lands where the map was clicked: the centre of the map widget.
    let map_rect = h.get_by_label("Map").rect();
    let vp = h.state().state.last_viewport.unwrap();
    let centre = h.state().state.view.map_from_screen(
        &vp,
        [
            f64::from(map_rect.center().x),
            f64::from(map_rect.center().y),
        ],
    );
    let m = h.state().state.annotations().markers()[0].clone();
    assert!(
        (m.x - centre[0]).abs() < 0.05 && (m.y - centre[1]).abs() < 0.05,
        "{m:?} vs {centre:?}"
    );
    assert_eq!(m.robot_id.as_deref(), Some("sim1"));

    // The new victim is selected: its note field is there. Type into it.
    h.get_by_label("Note").click();
    h.run();
    h.get_by_label("Note").type_text("conscious, leg trapped");
    h.run();
    assert_eq!(victims(&h), vec![(1, "conscious, leg trapped".to_string())]);
    // The list shows the number and the note's first line.
    h.get_by_label("Victim 1: conscious, leg trapped");

    // A second victim gets number 2.
    h.key_press(Key::Escape); // leave the note field
    h.run();
    h.state_mut().state.view.pan_by_screen([120.0, 0.0]);
    drop_victim(&mut h);
    assert_eq!(
        victims(&h).iter().map(|v| v.0).collect::<Vec<_>>(),
        vec![1, 2]
    );
    h.get_by_label("Victim 2 (no note)");
}

#[test]
fn undo_and_redo_with_the_keyboard() {
    let mut h = harness(app(None));
    drop_victim(&mut h);
    h.get_by_label("Note").click();
    h.run();
    h.get_by_label("Note").type_text("unconscious");
    h.run();
    // Leave the note field so the shortcuts reach the station, not the text.
    h.key_press(Key::Escape);
    h.run();
    assert!(!h.ctx.egui_wants_keyboard_input());

    h.key_press_modifiers(Modifiers::COMMAND, Key::Z);
    h.run();
    assert_eq!(
        victims(&h),
        vec![(1, String::new())],
        "typing the note is one undo step"
    );
    h.key_press_modifiers(Modifiers::COMMAND, Key::Z);
    h.run();
    assert!(victims(&h).is_empty());
    h.key_press_modifiers(Modifiers::COMMAND | Modifiers::SHIFT, Key::Z);
    h.run();
    h.key_press_modifiers(Modifiers::COMMAND | Modifiers::SHIFT, Key::Z);
    h.run();
    assert_eq!(victims(&h), vec![(1, "unconscious".to_string())]);
    // The toolbar buttons do the same.
    h.get_by_label("Undo").click();
    h.run();
    assert_eq!(victims(&h), vec![(1, String::new())]);
    h.get_by_label("Redo").click();
    h.run();
    assert_eq!(victims(&h), vec![(1, "unconscious".to_string())]);
}

#[test]
fn tool_shortcuts_and_feature_markers() {
    let mut h = harness(app(None));
    h.key_press(Key::F);
    h.run();
    assert_eq!(h.state().state.tool, Tool::Feature);
    h.get_by_label("Map").click();
    h.run();
    let m = h.state().state.annotations().markers()[0].clone();
    assert_eq!(
        m.kind,
        MarkerKind::Feature {
            feature: FeatureKind::Hazard
        }
    );
    h.get_by_label("Hazard (no note)");
    h.key_press(Key::Escape);
    h.run();
    assert_eq!(h.state().state.tool, Tool::Select);
    assert_eq!(h.state().state.selection, None);
    h.key_press(Key::V);
    h.run();
    assert_eq!(h.state().state.tool, Tool::Victim);
}

#[test]
fn delete_asks_for_confirmation() {
    let mut h = harness(app(None));
    drop_victim(&mut h);
    h.get_by_label("Delete…").click();
    h.run();
    // Cancel keeps it.
    h.get_by_label("Cancel").click();
    h.run();
    assert_eq!(victims(&h).len(), 1);
    h.get_by_label("Delete…").click();
    h.run();
    h.get_by_label("Delete").click();
    h.run();
    assert!(victims(&h).is_empty());
    assert!(
        h.query_by_label("Victim 1 (no note)").is_none(),
        "gone from the list"
    );
    // A new victim does not reuse number 1.
    h.state_mut().state.view.pan_by_screen([60.0, 0.0]);
    drop_victim(&mut h);
    assert_eq!(victims(&h)[0].0, 2);
}

#[test]
fn save_and_open_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("mission.json");
    let mut h = harness(app(None));
    drop_victim(&mut h);
    h.get_by_label("Note").click();
    h.run();
    h.get_by_label("Note")
        .type_text("two people\nbehind the door");
    h.run();
    h.state_mut().state.mission.name = "Yellow arena".into();
    // Dialogs cannot run headless: call what Save As does after the dialog.
    h.state_mut().save_to(&file).unwrap();
    assert!(!h.state().state.is_dirty());

    let mut other = StationApp::new(AppConfig::default());
    other.open_path(&file).unwrap();
    let mut h2 = harness(other);
    h2.run();
    assert_eq!(
        victims(&h2),
        vec![(1, "two people\nbehind the door".to_string())]
    );
    assert_eq!(h2.state().state.mission.name, "Yellow arena");
    h2.get_by_label("Victim 1: two people");
    let grid = &h2.state().state.robots[0].layers[0].grid;
    assert_eq!(
        grid.first_difference(&h.state().state.robots[0].layers[0].grid),
        None
    );

    // Victims are readable by any JSON tool (docs/FORMATS.md).
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    assert_eq!(v["annotations"]["markers"][0]["kind"]["number"], 1);
    assert_eq!(
        v["annotations"]["markers"][0]["note"],
        "two people\nbehind the door"
    );

    // A broken file is reported and changes nothing.
    std::fs::write(
        dir.path().join("bad.json"),
        "{\"format\": \"rescue-station-session\", \"version\": 1, \"annotations\": 7}",
    )
    .unwrap();
    let err = h2
        .state_mut()
        .open_path(&dir.path().join("bad.json"))
        .unwrap_err();
    assert!(err.contains("bad.json"), "{err}");
    assert_eq!(victims(&h2).len(), 1);
}

fn files_named(dir: &Path, prefix: &str) -> usize {
    std::fs::read_dir(dir)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with(prefix)
        })
        .count()
}

#[test]
fn restore_after_a_crash() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    {
        let mut h = harness(app(Some(data.clone())));
        drop_victim(&mut h);
        h.get_by_label("Note").click();
        h.run();
        h.get_by_label("Note")
            .type_text("breathing, pinned under beam");
        h.run();
        h.state().autosaver().unwrap().flush();
        // The harness is dropped without a clean shutdown: that is the crash.
    }
    assert!(data.join("autosave.json").exists());

    let mut h = harness(StationApp::new(AppConfig {
        data_dir: Some(data.clone()),
        ..AppConfig::default()
    }));
    h.get_by_label("Restore the previous session?");
    h.get_by_label("Restore").click();
    h.run();
    assert_eq!(
        victims(&h),
        vec![(1, "breathing, pinned under beam".to_string())]
    );
    h.get_by_label("Victim 1: breathing, pinned under beam");
    // The map came back too (maps autosave).
    assert_eq!(h.state().state.robots.len(), 1);
    assert!(h.state().state.robots[0].layers[0].grid.tile_count() > 0);
    // Numbering continues.
    h.state_mut().state.view.pan_by_screen([60.0, 0.0]);
    drop_victim(&mut h);
    assert_eq!(
        victims(&h).iter().map(|v| v.0).collect::<Vec<_>>(),
        vec![1, 2]
    );

    // A clean exit: the next start does not ask.
    h.state_mut().shutdown();
    drop(h);
    let h = harness(StationApp::new(AppConfig {
        data_dir: Some(data.clone()),
        ..AppConfig::default()
    }));
    assert!(h.state().restore_offer().is_none());
    assert!(h.query_by_label("Restore").is_none());
    assert_eq!(files_named(&data, "last-exit"), 2);
}

#[test]
fn declining_the_restore_keeps_the_file_aside() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = Session::default();
    let now = chrono::Utc::now();
    s.annotations
        .apply(
            rescue_station::session::annotations::Edit::AddVictim {
                x: 1.0,
                y: 1.0,
                robot_id: None,
            },
            now,
        )
        .unwrap();
    std::fs::create_dir_all(dir.path()).unwrap();
    s.save(&dir.path().join("autosave.json")).unwrap();
    let mut h = harness(StationApp::new(AppConfig {
        data_dir: Some(dir.path().to_path_buf()),
        ..AppConfig::default()
    }));
    h.get_by_label("Start fresh").click();
    h.run();
    assert!(victims(&h).is_empty());
    assert_eq!(files_named(dir.path(), "discarded-"), 1);
}

// ---- snapshots of the map view ----

fn snapshot_state(scheme: ColorScheme) -> AppState {
    let mut s = AppState::new();
    room_robot(&mut s);
    s.scheme = scheme;
    let t = chrono::DateTime::from_timestamp(1_760_000_000, 0).unwrap();
    let v = s.drop_victim_at([3.0, 5.5], t).unwrap();
    s.set_note(v, "x".into(), t).unwrap();
    s.drop_victim_at([8.5, 1.0], t).unwrap();
    s.feature_kind = FeatureKind::Stairs;
    s.drop_feature_at([10.5, 6.0], t).unwrap();
    s.select(Some(v));
    s.show_rays = true;
    if let Some(r) = s.robots.first_mut() {
        r.latest_scan = Some(rescue_station::mapping::scan::LaserScan {
            timestamp: 20.0,
            angle_min: -1.2,
            angle_increment: 0.1,
            ranges: (0..25).map(|k| 1.5 + 0.1 * k as f32).collect(),
            sensor_pose_in_map: r.path.last().unwrap(),
            odom_pose: None,
        });
    }
    s
}

fn map_snapshot(name: &str, scheme: ColorScheme) {
    let mut state = snapshot_state(scheme);
    let size = [560.0, 380.0];
    let viewport = ScreenRect::new([0.0, 0.0], [f64::from(size[0]), f64::from(size[1])]);
    state.view = ViewTransform::fit(&viewport, state.map_extent().unwrap(), 24.0);
    let mut h = map_view_harness(state, size);
    h.run();
    h.snapshot(name);
}

/// The map view alone, of `state`, in a window of `size`, rendered on the GPU (or its CPU stand-in).
fn map_view_harness(state: AppState, size: [f32; 2]) -> Harness<'static, (AppState, MapViewUi)> {
    Harness::builder()
        .with_size(size)
        .with_render_cursor(false)
        .wgpu()
        .build_ui_state(
            |ui, (state, mv): &mut (AppState, MapViewUi)| {
                let now = chrono::DateTime::from_timestamp(1_760_000_000, 0).unwrap();
                egui::CentralPanel::no_frame().show(ui, |ui| {
                    map_view_ui(ui, state, mv, now);
                });
            },
            (state, MapViewUi::default()),
        )
}

#[test]
fn map_view_snapshot_seed_colours() {
    map_snapshot("map_view_seed", ColorScheme::Seed);
}

#[test]
fn map_view_snapshot_robocup_colours() {
    map_snapshot("map_view_robocup", ColorScheme::Robocup);
}

#[test]
fn the_default_start_shows_the_simulated_robot_and_takes_victims() {
    // What `rescue-station` with no arguments does: the built-in simulated robot, reached through
    // the real Zenoh link on loopback.
    let app = StationApp::new(AppConfig {
        live: rescue_station::ui::app::LiveChoice::Simulated,
        ..AppConfig::default()
    });
    let mut h = harness(app);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    // The live link keeps the window repainting, so step rather than run to a standstill.
    loop {
        let state = &h.state().state;
        if state
            .robot()
            .is_some_and(|r| r.shown().is_some_and(|l| l.grid.tile_count() > 0))
        {
            break;
        }
        assert!(std::time::Instant::now() < deadline, "no map within 30 s");
        h.step();
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    h.run_steps(2);
    // SIMULATED is on the toolbar and on the robot's row.
    assert!(h.query_all_by_label("SIMULATED").count() >= 2);
    h.get_by_label("LIVE");
    h.get_by_label("Victim (V)").click();
    h.run_steps(2);
    h.get_by_label("Map").click();
    h.run_steps(2);
    let markers = h.state().state.annotations().markers().to_vec();
    assert_eq!(markers.len(), 1);
    assert_eq!(markers[0].robot_id.as_deref(), Some("sim"));
}

fn screen_of(h: &Harness<'_, StationApp>, p: [f64; 2]) -> egui::Pos2 {
    let s = &h.state().state;
    let q = s.view.screen_from_map(&s.last_viewport.unwrap(), p);
    egui::Pos2::new(q[0] as f32, q[1] as f32)
}

fn drag(h: &mut Harness<'_, StationApp>, from: egui::Pos2, to: egui::Pos2) {
    h.hover_at(from);
    h.run();
    h.drag_at(from);
    h.run();
    for k in 1..=4 {
        h.hover_at(from + (to - from) * (k as f32 / 4.0));
        h.run();
    }
    h.drop_at(to);
    h.run();
}

#[test]
fn drag_moves_a_marker_as_one_undo_step_and_drag_elsewhere_pans() {
    let mut h = harness(app(None));
    drop_victim(&mut h);
    let id = h.state().state.selection.unwrap();
    let m0 = h.state().state.annotations().get(id).unwrap().clone();
    h.key_press(Key::Escape); // select tool
    h.run();
    let from = screen_of(&h, [m0.x, m0.y]);
    let to = from + egui::vec2(80.0, 40.0);
    let view_before = h.state().state.view;
    drag(&mut h, from, to);
    let vp = h.state().state.last_viewport.unwrap();
    let target = h
        .state()
        .state
        .view
        .map_from_screen(&vp, [f64::from(to.x), f64::from(to.y)]);
    let m1 = h.state().state.annotations().get(id).unwrap().clone();
    assert!(
        (m1.x - target[0]).abs() < 0.05 && (m1.y - target[1]).abs() < 0.05,
        "{m1:?} vs {target:?}"
    );
    assert_eq!(
        h.state().state.view,
        view_before,
        "dragging a marker does not pan"
    );
    h.key_press_modifiers(Modifiers::COMMAND, Key::Z);
    h.run();
    let back = h.state().state.annotations().get(id).unwrap().clone();
    assert_eq!((back.x, back.y), (m0.x, m0.y), "one undo puts it back");

    // Dragging empty map pans: the map point under the pointer follows it.
    let empty = screen_of(&h, [m0.x, m0.y]) + egui::vec2(-150.0, 90.0);
    let before = h
        .state()
        .state
        .view
        .map_from_screen(&vp, [f64::from(empty.x), f64::from(empty.y)]);
    let end = empty + egui::vec2(60.0, -30.0);
    drag(&mut h, empty, end);
    let after = h
        .state()
        .state
        .view
        .map_from_screen(&vp, [f64::from(end.x), f64::from(end.y)]);
    assert!((after[0] - before[0]).abs() < 0.05 && (after[1] - before[1]).abs() < 0.05);
    let still = h.state().state.annotations().get(id).unwrap().clone();
    assert_eq!((still.x, still.y), (m0.x, m0.y), "panning moves no marker");
}

#[test]
fn the_wheel_zooms_around_the_cursor() {
    let mut h = harness(app(None));
    let vp = h.state().state.last_viewport.unwrap();
    let at = egui::Pos2::new(vp.min[0] as f32 + 120.0, vp.min[1] as f32 + 100.0);
    let before_map = h
        .state()
        .state
        .view
        .map_from_screen(&vp, [f64::from(at.x), f64::from(at.y)]);
    let before_zoom = h.state().state.view.points_per_metre;
    h.hover_at(at);
    h.run();
    h.event(egui::Event::MouseWheel {
        unit: egui::MouseWheelUnit::Line,
        delta: egui::vec2(0.0, 3.0),
        phase: egui::TouchPhase::Move,
        source: egui::MouseWheelSource::Wheel,
        modifiers: Modifiers::NONE,
    });
    h.run();
    let v = h.state().state.view;
    assert!(
        v.points_per_metre > before_zoom * 1.05,
        "{} → {}",
        before_zoom,
        v.points_per_metre
    );
    let after_map = v.map_from_screen(&vp, [f64::from(at.x), f64::from(at.y)]);
    assert!(
        (after_map[0] - before_map[0]).abs() < 0.02 && (after_map[1] - before_map[1]).abs() < 0.02
    );
}

#[test]
fn closing_with_unsaved_markers_asks_first() {
    let mut h = harness(app(None));
    drop_victim(&mut h);
    h.input_mut()
        .viewports
        .entry(egui::ViewportId::ROOT)
        .or_default()
        .events
        .push(egui::ViewportEvent::Close);
    h.run();
    h.get_by_label("Save the session before quitting?");
    h.get_by_label("Cancel").click();
    h.run();
    assert!(
        h.query_by_label("Save the session before quitting?")
            .is_none()
    );
    assert_eq!(victims(&h).len(), 1);
}

#[test]
fn victims_can_be_dropped_during_a_log_replay() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("run.log");
    let mut text = String::new();
    for k in 0..40 {
        let x = 0.1 * f64::from(k);
        text += &format!("FLASER 5 1.0 1.5 2.0 1.5 1.0 {x} 0.0 0.0 {x} 0.0 0.0 {k}.0 host {k}.0\n");
    }
    std::fs::write(&log, text).unwrap();
    let mut a = StationApp::new(AppConfig::default());
    a.open_path(&log).unwrap();
    let mut h = harness(a);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while h.state().state.robot().is_none() {
        assert!(std::time::Instant::now() < deadline, "the log did not load");
        h.step();
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    h.run_steps(2);
    h.get_by_label("Pause").click();
    h.run_steps(2);
    assert!(!h.state_mut().replay_mut().unwrap().is_playing());
    h.get_by_label("Play");
    h.get_by_label("Victim (V)").click();
    h.run_steps(2);
    h.get_by_label("Map").click();
    h.run_steps(2);
    let m = h.state().state.annotations().markers()[0].clone();
    assert_eq!(m.robot_id.as_deref(), Some("log:run.log"));
    assert!(h.query_all_by_label("REPLAY").count() >= 1);

    // Switch the replay to scan matching from its panel: the map is rebuilt from the first scan,
    // and the victim stays.
    let run = h.state_mut().replay_mut().unwrap().run();
    h.get_by_label("Pose correction").click();
    h.run_steps(2);
    h.get_by_label("Scan matching").click();
    h.run_steps(2);
    let r = h.state_mut().replay_mut().unwrap();
    assert_eq!(
        r.pose_correction(),
        rescue_station::mapping::scanmatch::PoseCorrection::ScanMatch
    );
    assert!(r.run() > run, "the map restarted");
    assert_eq!(h.state().state.annotations().markers().len(), 1);
}

#[test]
fn export_from_the_file_menu_writes_the_briefing() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = app(None);
    a.state.mission.name = "Yellow arena".into();
    let mut h = harness(a);
    drop_victim(&mut h);
    h.key_press(Key::Escape);
    h.run();
    h.get_by_label("File").click();
    h.run();
    h.get_by_label("Export…  (PDF, PNG, GeoTIFF)").click();
    h.run();
    h.get_by_label("Export for the rescue team");
    // The folder field takes a typed path (the Choose… dialog cannot run headless).
    let folder = h.get_by_label("Folder");
    folder.click();
    h.run();
    h.key_combination_modifiers(Modifiers::COMMAND, &[Key::A]);
    h.run();
    h.get_by_label("Folder")
        .type_text(&dir.path().display().to_string());
    h.run();
    h.get_by_label("Export").click();
    h.run_steps(2);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while h.state().export_progress().is_some() {
        assert!(
            std::time::Instant::now() < deadline,
            "export did not finish"
        );
        h.step();
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let notice = h.state().state.notices.last().unwrap().text.clone();
    assert!(notice.starts_with("exported"), "{notice}");
    let pdf = std::fs::read(dir.path().join("Yellow_arena.pdf")).unwrap();
    assert!(pdf.starts_with(b"%PDF"));
    assert!(image::open(dir.path().join("Yellow_arena.png")).is_ok());
    let csv = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(Result::ok)
        .find(|e| e.file_name().to_string_lossy().ends_with("_victims.csv"))
        .expect("victims CSV beside the GeoTIFF");
    let text = std::fs::read_to_string(csv.path()).unwrap();
    assert!(text.lines().count() >= 2, "{text}");
}

#[test]
fn the_connect_dialog_names_a_bad_field_and_keeps_what_was_typed() {
    let mut h = harness(app(None));
    h.get_by_label("File").click();
    h.run();
    h.get_by_label("Connect to robot…").click();
    h.run();
    h.get_by_label("ROS 2 (rmw_zenoh)").click();
    h.run();
    h.get_by_label("Domain").click();
    h.run();
    h.key_press_modifiers(Modifiers::COMMAND, Key::A);
    h.get_by_label("Domain").type_text("seven");
    h.run();
    h.get_by_label("Connect").click();
    h.run();
    // Still open, with the reason, and the typed value kept for fixing.
    h.get_by_label("Connect to a robot");
    assert!(
        h.query_by_label_contains("Domain \"seven\"").is_some(),
        "the error names the field"
    );
    assert_eq!(h.state().sources.len(), 0, "nothing was started");
    h.get_by_label("Cancel").click();
    h.run();
    assert!(h.query_by_label("Connect to a robot").is_none());
}

#[test]
fn disconnecting_a_link_keeps_its_robots_maps_and_stops_driving() {
    use rescue_station::station::source::SourceStatus;
    use rescue_station::station::teleop::Blocked;
    let a = StationApp::new(AppConfig {
        live: rescue_station::ui::app::LiveChoice::Simulated,
        ..AppConfig::default()
    });
    let mut h = harness(a);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    loop {
        h.step();
        let ready = h.state().state.robot().is_some_and(|r| {
            r.health.present == Some(true) && r.shown().is_some_and(|l| l.grid.tile_count() > 0)
        });
        if ready && h.state().teleop().status().enabled {
            break;
        }
        assert!(std::time::Instant::now() < deadline, "no simulated robot");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let SourceStatus::Live { endpoint, .. } = h.state().sources[0].status() else {
        panic!("expected the live link")
    };
    h.get_by_label("File").click();
    h.run_steps(2);
    h.get_by_label("Disconnect").click();
    h.run_steps(2);
    h.get_by_label(&endpoint).click();
    h.run_steps(3);
    assert!(h.state().sources.is_empty());
    let r = h.state().state.robot().unwrap();
    assert_eq!(r.health.present, Some(false));
    assert!(
        r.shown().is_some_and(|l| l.grid.tile_count() > 0),
        "the map stays"
    );
    let status = h.state().teleop().status();
    assert!(!status.enabled);
    assert_eq!(status.blocked, Some(Blocked::NoCommandLink));
}

/// A file dropped on the window, as eframe's winit integration hands it to egui.
#[derive(Debug)]
struct Dropped(PathBuf);

impl egui::DroppedFile for Dropped {
    fn path(&self) -> &Path {
        &self.0
    }

    fn bytes(&self) -> Result<Vec<u8>, String> {
        std::fs::read(&self.0).map_err(|e| e.to_string())
    }
}

fn drop_file(h: &mut Harness<'_, StationApp>, path: &Path) {
    h.input_mut()
        .dropped_files
        .push(std::sync::Arc::new(Dropped(path.to_path_buf())));
    // A fixed number of frames, not `run()`: a dropped log keeps the window repainting while it
    // loads, which on a loaded machine outlasts `run()`'s step limit.
    h.run_steps(3);
}

#[test]
fn files_dropped_on_the_window_open_and_unsupported_ones_are_refused_with_why() {
    let dir = tempfile::tempdir().unwrap();
    // A saved session with one victim and a note.
    let saved = dir.path().join("mission.json");
    {
        let mut a = app(None);
        let now = chrono::Utc::now();
        let id = a.state.drop_victim_at([1.0, 2.0], now).unwrap();
        a.state
            .set_note(id, "in the stairwell".into(), now)
            .unwrap();
        a.save_to(&saved).unwrap();
    }
    let mut h = harness(StationApp::new(AppConfig::default()));
    h.run();
    drop_file(&mut h, &saved);
    assert_eq!(victims(&h), vec![(1, "in the stairwell".to_string())]);
    assert_eq!(
        h.state().state.session_path.as_deref(),
        Some(saved.as_path())
    );
    h.get_by_label("Victim 1: in the stairwell");

    // A picture: refused, with what it is and what the station opens; the session is untouched.
    let png = dir.path().join("map.png");
    std::fs::write(&png, b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR").unwrap();
    drop_file(&mut h, &png);
    h.get_by_label_contains("cannot open map.png: it is a PNG image");
    h.get_by_label_contains("the station opens sessions (.json)");
    assert_eq!(victims(&h).len(), 1);
    let notes = dir.path().join("notes.txt");
    std::fs::write(&notes, "shopping list\n").unwrap();
    drop_file(&mut h, &notes);
    h.get_by_label_contains("cannot open notes.txt: it is a text file without Carmen");

    // A Carmen log: replayed as a robot of this session, beside the victim.
    let log = dir.path().join("run.log");
    let mut text = String::new();
    for k in 0..20 {
        let x = 0.1 * f64::from(k);
        text += &format!("FLASER 5 1.0 1.5 2.0 1.5 1.0 {x} 0.0 0.0 {x} 0.0 0.0 {k}.0 host {k}.0\n");
    }
    std::fs::write(&log, text).unwrap();
    drop_file(&mut h, &log);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while !h.state().state.robots.iter().any(|r| r.id == "log:run.log") {
        assert!(
            std::time::Instant::now() < deadline,
            "the dropped log did not load"
        );
        h.step();
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert_eq!(victims(&h).len(), 1, "a log joins the session");
}

#[test]
fn dropping_a_session_over_unsaved_changes_asks_first() {
    let dir = tempfile::tempdir().unwrap();
    let other = dir.path().join("other.json");
    {
        let mut a = app(None);
        let now = chrono::Utc::now();
        for x in [1.0, 2.0] {
            a.state.drop_victim_at([x, 1.0], now).unwrap();
        }
        a.save_to(&other).unwrap();
    }
    let mut h = harness(app(None));
    drop_victim(&mut h);
    h.key_press(Key::Escape);
    h.run();
    assert!(h.state().state.is_dirty());
    drop_file(&mut h, &other);
    h.get_by_label("Open other.json?");
    assert_eq!(victims(&h).len(), 1, "nothing replaced before the answer");
    h.get_by_label("Cancel").click();
    h.run();
    assert!(h.query_by_label("Open other.json?").is_none());
    assert_eq!(victims(&h).len(), 1);
    assert!(h.state().pending_open().is_none());

    drop_file(&mut h, &other);
    h.get_by_label("Open without saving").click();
    h.run();
    assert_eq!(
        victims(&h).len(),
        2,
        "the dropped session replaced the unsaved one"
    );
    assert!(!h.state().state.is_dirty());
}

#[test]
fn the_export_dialog_reviews_before_handover_and_shows_an_item_on_the_map() {
    let mut a = app(None);
    a.state.mission.name = "Yellow arena".into();
    a.state.mission.operator = "Ana Duarte".into();
    let mut h = harness(a);
    drop_victim(&mut h);
    h.key_press(Key::Escape);
    h.run();
    let victim = h.state().state.annotations().victims()[0].clone();
    h.state_mut().state.view.center_on([-20.0, -20.0]);
    h.get_by_label("File").click();
    h.run();
    h.get_by_label("Export…  (PDF, PNG, GeoTIFF)").click();
    h.run();
    h.get_by_label(rescue_station::ui::session_ui::REVIEW_HEADING);
    assert!(
        h.query_by_label_contains("the incident id is empty")
            .is_some(),
        "the empty incident id is listed"
    );
    assert!(h.query_by_label_contains("the operator is empty").is_none());
    // Fill the field, check again: that item goes, the victim's stays.
    h.state_mut().state.mission.incident_id = "INC-1".into();
    h.get_by_label("Check again").click();
    h.run();
    assert!(
        h.query_by_label_contains("the incident id is empty")
            .is_none()
    );
    assert_eq!(
        h.state()
            .export_review()
            .iter()
            .filter(|i| i.marker == Some(victim.id)
                && i.kind == rescue_station::export::review::ReviewKind::VictimWithoutStatus)
            .count(),
        1,
        "{:?}",
        h.state().export_review()
    );
    h.get_by_label_contains("Victim 1 has no status").click();
    h.run();
    let c = h.state().state.view.center_in_map;
    assert!(
        (c[0] - victim.x).abs() < 1e-9 && (c[1] - victim.y).abs() < 1e-9,
        "centred on the victim: {c:?}"
    );
    assert!(h.query_by_label("Export for the rescue team").is_none());
}

#[test]
fn the_routes_toggle_plans_routes_in_the_background_as_victims_appear() {
    let mut h = harness(app(None));
    h.state_mut()
        .state
        .drop_victim_at([5.0, 3.0], chrono::Utc::now())
        .unwrap();
    h.run();
    assert!(h.state().state.routes.is_empty(), "hidden: nothing planned");
    h.get_by_label("View").click();
    h.run();
    h.get_by_label(rescue_station::ui::session_ui::ROUTES_TOGGLE_LABEL)
        .click();
    h.run();
    assert!(h.state().state.show_routes);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while h.state().state.routes.is_empty() {
        assert!(std::time::Instant::now() < deadline, "no route planned");
        h.step();
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let r = h.state().state.routes[0].clone();
    assert_eq!(r.number, 1);
    // From the start (0, 3) straight along the room: 5 m, give or take the cells' centres.
    assert!((4.9..=5.3).contains(&r.length_m), "{}", r.length_m);

    // The clearance is the operator's (View → Route clearance); the export starts from it too.
    use rescue_station::ui::session_ui::ROUTE_CLEARANCE_LABEL;
    if h.query_all_by_label(ROUTE_CLEARANCE_LABEL).next().is_none() {
        h.get_by_label("View").click();
        h.run();
    }
    assert!(h.query_all_by_label(ROUTE_CLEARANCE_LABEL).next().is_some());
    // 5 m from every wall: no cell of this room is passable, the route goes.
    h.state_mut().state.route_clearance_m = 5.0;
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while !h.state().state.routes.is_empty() {
        assert!(std::time::Instant::now() < deadline, "not re-planned");
        h.step();
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

#[test]
fn a_plaintext_link_others_can_reach_shows_the_unsecured_link_badge() {
    use rescue_station::link::zenoh_cfg::Endpoints;
    use rescue_station::ui::app::LiveChoice;
    let listening = |endpoint: &str| {
        let mut h = harness(StationApp::new(AppConfig {
            live: LiveChoice::Link(Endpoints::listen(endpoint)),
            ..AppConfig::default()
        }));
        h.run_steps(3);
        assert_eq!(h.state().sources.len(), 1, "the link started on {endpoint}");
        h
    };
    // Every interface, no keys: anyone on the network can join.
    let h = listening("tcp/0.0.0.0:0");
    assert!(h.query_by_label("UNSECURED LINK").is_some(), "no badge");
    assert!(h.query_by_label("SIMULATED").is_none());
    drop(h);
    // Loopback only: nobody else can reach it, no badge.
    let h = listening("tcp/127.0.0.1:0");
    assert!(h.query_by_label("UNSECURED LINK").is_none());
    drop(h);
    // The built-in simulated robot (loopback): SIMULATED, not UNSECURED.
    let mut h = harness(StationApp::new(AppConfig {
        live: LiveChoice::Simulated,
        ..AppConfig::default()
    }));
    assert!(
        common::wait_for(std::time::Duration::from_secs(30), || {
            h.step();
            h.query_all_by_label("SIMULATED").next().is_some()
        }),
        "no simulated robot"
    );
    assert!(h.query_by_label("UNSECURED LINK").is_none());
}

#[test]
fn the_connect_dialog_uses_the_stations_mission_keys() {
    use egui_kittest::kittest::NodeT;
    let missing = std::env::temp_dir().join("rescue-no-such-mission-keys");
    let mut a = StationApp::new(AppConfig {
        keys: Some(rescue_station::link::MissionKeys::new(
            &missing,
            "station-base",
        )),
        ..AppConfig::default()
    });
    room_robot(&mut a.state);
    let mut h = harness(a);
    h.get_by_label("File").click();
    h.run();
    h.get_by_label("Connect to robot…").click();
    h.run();
    let use_keys = format!(
        "Use the mission keys (station-base from {})",
        missing.display()
    );
    h.get_by_label(&use_keys);
    // The suggested endpoint is TLS, the only kind the keys allow.
    h.get_by_label("Connect").click();
    h.run();
    // The keys were used: loading them is what failed, named in the dialog.
    h.get_by_label("Connect to a robot");
    let texts: Vec<String> = h
        .query_all_by_label_contains("rescue-no-such-mission-keys")
        .filter_map(|n| {
            let n = n.accesskit_node();
            n.label().or_else(|| n.value())
        })
        .collect();
    assert!(
        texts.iter().any(|t| *t != use_keys),
        "the error names the keys directory: {texts:?}"
    );
    assert!(h.state().sources.is_empty());
}

#[test]
fn the_operator_sets_a_victims_status_and_it_can_be_undone() {
    use rescue_station::session::annotations::VictimStatus;
    use rescue_station::ui::markers::{STATUS_LABEL, STATUS_NOT_SET};
    let mut h = harness(app(None));
    drop_victim(&mut h);
    h.key_press(Key::Escape);
    h.run();
    let id = h.state().state.annotations().victims()[0].id;
    h.state_mut().state.select(Some(id));
    h.run();
    // The editor of the selected victim: its status is not set yet, so the picker says so.
    assert_eq!(h.state().state.annotations().get(id).unwrap().status, None);
    h.get_by_role_and_label(egui::accesskit::Role::ComboBox, STATUS_LABEL)
        .click();
    h.run();
    // The picker offers "not set" beside the four statuses.
    assert!(h.query_by_label(STATUS_NOT_SET).is_some());
    h.get_by_label(VictimStatus::AliveUnresponsive.label())
        .click();
    h.run();
    let m = h.state().state.annotations().get(id).unwrap().clone();
    assert_eq!(m.status, Some(VictimStatus::AliveUnresponsive));
    // One undo step.
    assert!(h.state_mut().state.undo());
    assert_eq!(h.state().state.annotations().get(id).unwrap().status, None);
    // Persons: through the same state the editor's field uses; out of range is refused.
    let now = chrono::Utc::now();
    h.state_mut().state.set_persons(id, 3, now).unwrap();
    assert_eq!(
        h.state()
            .state
            .annotations()
            .get(id)
            .unwrap()
            .person_count(),
        3
    );
    assert!(h.state_mut().state.set_persons(id, 0, now).is_err());
}

#[test]
fn view_searched_area_tints_what_the_scans_touched_and_says_how_much() {
    use rescue_station::mapping::geometry::Pose2;
    use rescue_station::mapping::scan::LaserScan;
    use rescue_station::ui::session_ui::COVERAGE_TOGGLE_LABEL;
    let mut a = app(None);
    let scan = |t: f64, x: f64| LaserScan {
        timestamp: t,
        angle_min: -0.5,
        angle_increment: 0.5,
        ranges: vec![2.0, 2.0, 2.0],
        sensor_pose_in_map: Pose2::new(x, 2.0, 0.0),
        odom_pose: None,
    };
    let r = a.state.robot_entry("sim1", "Test robot");
    r.note_scan(scan(10.0, 1.0));
    r.note_scan(scan(100.0, 5.0));
    let searched = r.coverage.len();
    assert!(searched >= 4, "{searched} squares");
    // The square the robot stood in first was last seen 90 s before the newest scan.
    let first = rescue_station::mapping::coverage::Square::containing(1.0, 2.0).unwrap();
    assert_eq!(r.coverage.age_s(first), Some(90.0));

    let mut h = harness(a);
    h.get_by_label("View").click();
    h.run();
    h.get_by_label(COVERAGE_TOGGLE_LABEL).click();
    h.run();
    assert!(h.state().state.show_coverage);
    let summary = h.state().state.searched_summary.clone().map(|(_, s)| s);
    assert!(
        summary
            .as_deref()
            .is_some_and(|s| s.starts_with("Searched ") && s.contains(" % of")),
        "{summary:?}"
    );

    // A replay seeking back starts the coverage over rather than showing negative ages.
    let r = h.state_mut().state.robot_entry("sim1", "Test robot");
    r.note_scan(scan(5.0, 1.0));
    assert_eq!(r.coverage.scans(), 1);
}

#[test]
fn the_searched_area_is_saved_with_the_session_and_comes_back() {
    use rescue_station::mapping::geometry::Pose2;
    use rescue_station::mapping::scan::LaserScan;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("searched.json");
    let mut a = app(None);
    a.state
        .robot_entry("sim1", "Test robot")
        .note_scan(LaserScan {
            timestamp: 42.0,
            angle_min: 0.0,
            angle_increment: 0.1,
            ranges: vec![2.5; 5],
            sensor_pose_in_map: Pose2::new(1.0, 1.0, 0.0),
            odom_pose: None,
        });
    let squares = a.state.robot().unwrap().coverage.len();
    assert!(squares >= 3, "{squares}");
    a.save_to(&path).unwrap();
    let mut b = app(None);
    let loaded = rescue_station::session::Session::load(&path).unwrap();
    b.state.open_session(loaded, Some(path.clone()));
    let back = &b.state.robot().unwrap().coverage;
    assert_eq!(back.len(), squares);
    assert_eq!(back.latest_time(), Some(42.0));
}

/// A session from a `graph` run keeps its pose graph's account through the station: the map view
/// dots the stretch of path that may be off by more than a metre, as the exports do, and saving
/// the session keeps the account.
#[test]
fn the_map_view_dots_the_path_the_pose_graph_is_unsure_of() {
    let mut state = AppState::new();
    room_robot(&mut state);
    let n = state.robots[0].path.len();
    // 3σ beyond 1 m on the second half of the path only.
    state.robots[0].position_sigmas_m = (0..n).map(|k| if 2 * k < n { 0.1 } else { 0.5 }).collect();
    let record = state.robots[0].to_record();
    assert_eq!(record.position_sigmas_m.len(), n, "saved with the session");
    let size = [560.0, 380.0];
    let viewport = ScreenRect::new([0.0, 0.0], [f64::from(size[0]), f64::from(size[1])]);
    state.view = ViewTransform::fit(&viewport, state.map_extent().unwrap(), 24.0);
    state.show_grid = false;
    let view = state.view;
    let path: Vec<Pose2> = state.robots[0]
        .path
        .poses()
        .iter()
        .map(|p| p.pose)
        .collect();
    let mut h = map_view_harness(state, size);
    h.run();
    let img = match h.render() {
        Ok(img) => img,
        Err(e) => panic!("the map view must render: {e}"),
    };
    // Along each half of the path, how many samples are the path's blue.
    let blue = |from: usize, to: usize| {
        let mut hits = 0;
        let mut samples = 0;
        for w in path[from..to].windows(2) {
            for k in 0..10 {
                let f = f64::from(k) / 10.0;
                let p = [
                    w[0].x + (w[1].x - w[0].x) * f,
                    w[0].y + (w[1].y - w[0].y) * f,
                ];
                let s = view.screen_from_map(&viewport, p);
                let px = img.get_pixel(s[0] as u32, s[1] as u32).0;
                samples += 1;
                let [r, g, b] = rescue_station::mapping::render::PATH_BLUE;
                hits += usize::from(
                    (i32::from(px[0]) - i32::from(r)).abs() < 40
                        && (i32::from(px[1]) - i32::from(g)).abs() < 40
                        && (i32::from(px[2]) - i32::from(b)).abs() < 40,
                );
            }
        }
        hits as f64 / samples as f64
    };
    let (sure, unsure) = (blue(1, n / 2 - 1), blue(n / 2 + 1, n - 1));
    eprintln!("path blue: {sure:.2} where sure, {unsure:.2} where unsure");
    assert!(sure > 0.8, "solid where sure: {sure}");
    assert!(
        unsure < 0.7 * sure,
        "dotted where unsure: {unsure} against {sure}"
    );
}

/// The robots panel says what the dotted path means, for a session from a `graph` run.
#[test]
fn the_robots_panel_says_what_the_dotted_path_means() {
    let mut state = AppState::new();
    room_robot(&mut state);
    let n = state.robots[0].path.len();
    let mut session = Session::default();
    let mut record = state.robots[0].to_record();
    record.position_sigmas_m = (0..n).map(|k| if k < 16 { 0.1 } else { 0.5 }).collect();
    session.robots.push(record);
    // Through the file, as File → Open reads it.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("graph-run.json");
    session.save(&file).unwrap();
    let mut a = app(None);
    a.state
        .open_session(Session::load(&file).unwrap(), Some(file.clone()));
    let mut h = harness(a);
    h.run();
    h.get_by_label_contains("path dotted where it may be off by more than 1 m (24 % of it)");
}
