//! kill -9 during a large maps autosave loses no annotation made at least 100 ms before the kill.
//!
//! The parent test starts a child process (this test binary again, running the ignored
//! `child_...` test) that autosaves a 4000 × 4000-cell map over and over while it keeps adding
//! victims through the real `Autosaver`, printing each one as it hands it over. The parent
//! SIGKILLs the child while a maps autosave is being written (its temporary file is on disk), then
//! restores the autosave as the next start would and checks every victim handed over at least
//! 100 ms before the kill.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use rescue_station::mapping::grid::{BeliefGrid, TILE_SIZE, TileIndex};
use rescue_station::session::annotations::Edit;
use rescue_station::session::{EncodedGrid, LayerSource, MapLayer, RobotRecord, Session};
use rescue_station::station::autosave::{self, AutosavePaths, Autosaver};

const CHILD_ENV: &str = "RESCUE_AUTOSAVE_CRASH_CHILD_DIR";
const CELLS: i32 = 4000;

fn unix_ms() -> u128 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis())
}

/// A 4000 × 4000-cell map of noisy beliefs (runs of one to four cells): a big, realistic-sized
/// maps autosave.
fn big_map() -> BeliefGrid {
    let mut g = BeliefGrid::new(0.05).unwrap();
    let v = g.begin_change();
    let tiles = CELLS / TILE_SIZE + 1;
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    for ty in 0..tiles {
        for tx in 0..tiles {
            if let Some(cells) = g.tile_cells_mut(TileIndex { tx, ty }, v) {
                let mut run = 0;
                let mut value = 0i16;
                for c in cells.iter_mut() {
                    if run == 0 {
                        x ^= x << 13;
                        x ^= x >> 7;
                        x ^= x << 17;
                        run = 1 + (x % 4) as u32;
                        value = ((x >> 8) % 501) as i16 - 250;
                    }
                    *c = value;
                    run -= 1;
                }
            }
        }
    }
    g
}

#[test]
#[ignore = "the child process of a_kill_during_a_large_maps_autosave_loses_no_annotation"]
fn child_keeps_annotating_while_big_maps_are_autosaved() {
    let Some(dir) = std::env::var_os(CHILD_ENV) else {
        eprintln!("only run as the child of the kill -9 test ({CHILD_ENV} unset)");
        return;
    };
    let paths = AutosavePaths::in_dir(PathBuf::from(dir));
    let saver = Autosaver::start(paths);
    let grid = big_map();
    let mut session = Session::default();
    saver.save_annotations(&session);
    saver.flush();
    let mut out = std::io::stdout();
    let queue_maps = |saver: &Autosaver| {
        let grid = grid.clone();
        saver.save_maps(Box::new(move || Session {
            robots: vec![RobotRecord {
                id: "big".into(),
                layers: vec![MapLayer {
                    name: "onboard map, run 1".into(),
                    source: LayerSource::Onboard { epoch: 1 },
                    max_belief: 250,
                    grid: EncodedGrid::encode(&grid),
                }],
                ..RobotRecord::default()
            }],
            ..Session::default()
        }));
    };
    queue_maps(&saver);
    let mut maps_done = saver.status().maps_saved;
    let now = chrono::DateTime::from_timestamp(1_760_000_000, 0).unwrap();
    for n in 0u32.. {
        let id = session
            .annotations
            .apply(
                Edit::AddVictim {
                    x: f64::from(n % 100),
                    y: f64::from(n / 100),
                    robot_id: Some("big".into()),
                },
                now,
            )
            .unwrap();
        session
            .annotations
            .apply(
                Edit::SetNote {
                    id,
                    note: format!("edit {n}"),
                },
                now,
            )
            .unwrap();
        saver.save_annotations(&session);
        let status = saver.status();
        let _ = writeln!(
            out,
            "EDIT {n} {} {}",
            unix_ms(),
            status.annotation_latency_ms.unwrap_or(-1.0)
        );
        let _ = out.flush();
        // Keep the maps writer busy: as soon as one maps autosave lands, queue the next.
        if status.maps_saved != maps_done && !status.maps_writing {
            maps_done = status.maps_saved;
            queue_maps(&saver);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn maps_temp_file(dir: &Path) -> Option<PathBuf> {
    std::fs::read_dir(dir)
        .ok()?
        .filter_map(Result::ok)
        .find_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.starts_with(".autosave-maps.json.tmp-")
                .then(|| e.path())
        })
}

#[test]
fn a_kill_during_a_large_maps_autosave_loses_no_annotation() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("data");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "child_keeps_annotating_while_big_maps_are_autosaved",
            "--exact",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, &dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<(u32, u128, f64)>();
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let f: Vec<&str> = line.split_whitespace().collect();
            if let ["EDIT", n, t, lat] = f.as_slice()
                && let (Ok(n), Ok(t), Ok(lat)) = (n.parse(), t.parse(), lat.parse())
                && tx.send((n, t, lat)).is_err()
            {
                break;
            }
        }
    });
    // Kill while a maps autosave is being written, after enough edits.
    let t0 = Instant::now();
    let mut edits = Vec::new();
    let killed_at = loop {
        edits.extend(rx.try_iter());
        let at = unix_ms();
        // Enough edits already due (handed over ≥ 100 ms ago), and a maps write under way.
        let due = edits.iter().filter(|(_, t, _)| *t + 100 <= at).count();
        if due >= 40 && maps_temp_file(&dir).is_some() {
            child.kill().unwrap();
            break at;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no maps autosave in progress after {} edits",
            edits.len()
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the child exited early"
        );
        std::thread::sleep(Duration::from_millis(2));
    };
    child.wait().unwrap();
    let _ = reader.join();
    edits.extend(rx.try_iter());
    assert!(
        maps_temp_file(&dir).is_some(),
        "the kill should have landed during the maps write"
    );

    // The next start: what would the restore prompt bring back?
    let paths = AutosavePaths::in_dir(&dir);
    assert!(autosave::find_restorable(&paths).is_some());
    let restored = autosave::load_autosave(&paths).unwrap();
    let notes: Vec<&str> = restored
        .session
        .annotations
        .markers()
        .iter()
        .map(|m| m.note.as_str())
        .collect();
    let due: Vec<u32> = edits
        .iter()
        .filter(|(_, t, _)| *t + 100 <= killed_at)
        .map(|(n, _, _)| *n)
        .collect();
    assert!(due.len() >= 40, "{} edits before the kill", due.len());
    let missing: Vec<u32> = due
        .iter()
        .copied()
        .filter(|n| !notes.contains(&format!("edit {n}").as_str()))
        .collect();
    let worst = edits.iter().map(|e| e.2).fold(0.0f64, f64::max);
    eprintln!(
        "{} edits handed over, {} at least 100 ms before the kill, {} restored; slowest journal write {worst:.1} ms",
        edits.len(),
        due.len(),
        notes.len()
    );
    assert!(
        missing.is_empty(),
        "lost {} annotations made ≥ 100 ms before the kill: {missing:?} (slowest journal write {worst:.1} ms)",
        missing.len()
    );
}
