//! The flight recorder with the real binary under Xvfb: the station (with its built-in simulated
//! robot) records its live session into the data directory, keeps within `--record-budget` by
//! deleting the oldest recordings (never the one it writes), and a SIGKILL mid-run leaves a
//! recording that opens and replays up to at most a second before the kill. Skips with a message
//! when Xvfb is missing (CI installs it).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use rescue_station::link::Stream;

mod xvfb;
use xvfb::{Reaped, Xvfb, have};

fn log_tail(log: &Path) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(40)..].join("\n")
}

/// Writes a fake older recording of `bytes` bytes, last modified `age_s` ago.
fn old_recording(dir: &Path, name: &str, bytes: usize, age_s: u64) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, vec![7u8; bytes]).unwrap();
    std::fs::File::options()
        .write(true)
        .open(&p)
        .unwrap()
        .set_modified(SystemTime::now() - Duration::from_secs(age_s))
        .unwrap();
    p
}

fn ns(t: SystemTime) -> u64 {
    t.duration_since(UNIX_EPOCH).unwrap().as_nanos() as u64
}

#[test]
fn the_live_session_is_recorded_within_its_budget_and_survives_sigkill() {
    if !have("Xvfb") {
        eprintln!("skipping: Xvfb is needed (apt-get install xvfb xauth mesa-vulkan-drivers)");
        return;
    }
    // Display numbers 160–199 (tests/crash.rs takes 120–159).
    let Some(xvfb) = Xvfb::start(160..200) else {
        eprintln!("skipping: no free X display number");
        return;
    };
    let display = xvfb.display.clone();
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let recordings = data.join("recordings");
    std::fs::create_dir_all(&recordings).unwrap();
    let runtime = dir.path().join("runtime");
    std::fs::create_dir_all(&runtime).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&runtime, std::fs::Permissions::from_mode(0o700)).unwrap();
    }
    // Two earlier recordings of 700 kB each under a 1 MiB budget: the oldest must go at once,
    // the other once the new recording has grown.
    let oldest = old_recording(&recordings, "earlier_20260101-080000.mcap", 700_000, 7200);
    let older = old_recording(&recordings, "earlier_20260101-090000.mcap", 700_000, 3600);

    let log = dir.path().join("station.log");
    let mut station = Reaped(
        Command::new(env!("CARGO_BIN_EXE_rescue-station"))
            .args(["--record-budget", "1MiB"])
            .env("DISPLAY", &display)
            .env("RESCUE_STATION_DATA_DIR", &data)
            .env("XDG_RUNTIME_DIR", &runtime)
            .env(
                "WGPU_BACKEND",
                std::env::var("WGPU_BACKEND").unwrap_or_else(|_| "vulkan".into()),
            )
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap(),
    );
    let mut wait = |what: &str, limit: Duration, done: &mut dyn FnMut() -> bool| {
        let t0 = Instant::now();
        while !done() {
            let exited = matches!(station.0.try_wait(), Ok(Some(_)));
            assert!(
                !exited && t0.elapsed() < limit,
                "{what} (after {:.1} s; station {}):\n{}",
                t0.elapsed().as_secs_f64(),
                if exited { "exited" } else { "running" },
                log_tail(&log)
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    let current = || {
        std::fs::read_dir(&recordings)
            .unwrap()
            .filter_map(Result::ok)
            .map(|e| e.path())
            .find(|p| !p.to_string_lossy().contains("earlier_"))
    };
    // A fresh machine compiles the renderer's shaders on the first start: be patient.
    let patience = Duration::from_secs(180);
    wait("no recording was started", patience, &mut || {
        current().is_some()
    });
    let path = current().unwrap();
    assert!(
        path.file_name()
            .unwrap()
            .to_string_lossy()
            .starts_with("mission_"),
        "{}",
        path.display()
    );
    assert!(
        !oldest.exists(),
        "the oldest recording makes room at the start"
    );
    assert!(older.exists(), "one deletion was enough at the start");
    // The map arrives (the maps autosave), then the recording grows past 400 kB: with the 700 kB
    // left over it exceeds the budget, and the periodic check deletes the older one too.
    let maps = data.join("autosave-maps.json");
    wait("no map from the simulated robot", patience, &mut || {
        maps.exists()
    });
    let size = || std::fs::metadata(&path).map_or(0, |m| m.len());
    wait(
        "the recording did not grow past 400 kB",
        Duration::from_secs(90),
        &mut || size() > 400_000,
    );
    wait(
        "the older recording was not deleted to keep within the budget",
        Duration::from_secs(30),
        &mut || !older.exists(),
    );
    assert!(path.exists(), "the current recording is never deleted");

    // SIGKILL mid-run: no shutdown code runs.
    std::thread::sleep(Duration::from_secs(2));
    let killed_at = SystemTime::now();
    station.0.kill().unwrap();
    station.0.wait().unwrap();

    let rec = rescue_station::record::read_recording(&path).unwrap();
    assert!(
        rec.truncated.is_some(),
        "a killed recorder leaves no footer, and the reader says so"
    );
    let last = rec.messages.iter().map(|m| m.log_time_ns).max().unwrap();
    let lost_s = (ns(killed_at).saturating_sub(last)) as f64 / 1e9;
    eprintln!(
        "recording of {} bytes, {} messages; the last one arrived {lost_s:.3} s before the kill",
        size(),
        rec.messages.len()
    );
    assert!(lost_s <= 1.0, "lost {lost_s:.3} s before the kill");
    for stream in [Stream::Scan, Stream::Camera, Stream::MapDelta, Stream::Pose] {
        assert!(
            rec.messages.iter().filter(|m| m.stream == stream).count() > 5,
            "{stream:?} recorded"
        );
    }
    // It replays: scans through the fallback mapper, up to the last second, and camera frames.
    let log = rescue_station::station::replay::ReplayLog::read_recording(&path).unwrap();
    assert!(
        log.note.as_deref().is_some_and(|n| n.contains("truncated")),
        "{:?}",
        log.note
    );
    assert_eq!(log.robot.as_deref(), Some("sim"));
    assert!(log.scans.len() > 10 && log.camera.len() > 10);
    let mut replay = rescue_station::station::replay::Replay::new(
        std::sync::Arc::new(log),
        rescue_station::mapping::mapper::MapperConfig::default(),
    )
    .unwrap();
    replay.seek(replay.duration_s());
    replay.advance(0.0, Duration::from_secs(30));
    assert!(replay.at_end() && replay.grid().tile_count() > 0);
    let last_scan = replay.latest_scan().unwrap().timestamp;
    let killed_s = ns(killed_at) as f64 / 1e9;
    // The sim's scans come at 3 Hz: the last one may precede the last message by a third of a
    // second.
    assert!(
        killed_s - last_scan <= 1.0 + 0.34,
        "the replay ends {:.3} s before the kill",
        killed_s - last_scan
    );
}
