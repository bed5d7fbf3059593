//! Crash safety with the real binary: under Xvfb, drop a victim with real X input (xdotool), kill
//! the station with SIGKILL, and check that the autosave holds the victim and that the next start
//! leaves it in place for the restore prompt. Skips with a message when Xvfb or xdotool is missing
//! (CI installs them).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod xvfb;
use xvfb::{Reaped, Xvfb, have};

/// Starts the station; its stderr goes to `log` so a failure can show what it said.
fn station(display: &str, data: &Path, runtime: &Path, log: &Path) -> Reaped {
    let stderr = std::fs::File::create(log).unwrap();
    Reaped(
        Command::new(env!("CARGO_BIN_EXE_rescue-station"))
            .env("DISPLAY", display)
            .env("RESCUE_STATION_DATA_DIR", data)
            .env("XDG_RUNTIME_DIR", runtime)
            .env(
                "WGPU_BACKEND",
                std::env::var("WGPU_BACKEND").unwrap_or_else(|_| "vulkan".into()),
            )
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .unwrap(),
    )
}

/// What a failure message needs: whether the station and Xvfb still run, and the station's log.
fn diagnose(station: &mut Reaped, xvfb: &mut Xvfb, log: &Path) -> String {
    let station_state = match station.0.try_wait() {
        Ok(Some(status)) => format!("the station exited ({status})"),
        Ok(None) => "the station is still running".to_string(),
        Err(e) => format!("cannot poll the station: {e}"),
    };
    let xvfb_state = match xvfb.process.0.try_wait() {
        Ok(Some(status)) => format!("Xvfb exited ({status})"),
        Ok(None) => "Xvfb is still running".to_string(),
        Err(e) => format!("cannot poll Xvfb: {e}"),
    };
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let tail: Vec<&str> = text.lines().rev().take(40).collect();
    let tail: Vec<&str> = tail.into_iter().rev().collect();
    format!(
        "{station_state}; {xvfb_state}; last lines of its log:\n{}",
        tail.join("\n")
    )
}

/// Waits for `done`, up to `limit`; on timeout panics with `what` and the diagnosis.
fn wait_for(
    what: &str,
    limit: Duration,
    station: &mut Reaped,
    xvfb: &mut Xvfb,
    log: &Path,
    mut done: impl FnMut() -> bool,
) {
    let t0 = Instant::now();
    while !done() {
        let exited = matches!(station.0.try_wait(), Ok(Some(_)));
        if exited || t0.elapsed() > limit {
            panic!(
                "{what} (after {:.1} s): {}",
                t0.elapsed().as_secs_f64(),
                diagnose(station, xvfb, log)
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn try_xdotool(display: &str, args: &[&str]) -> bool {
    Command::new("xdotool")
        .env("DISPLAY", display)
        .args(args)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn xdotool(display: &str, args: &[&str]) {
    assert!(try_xdotool(display, args), "xdotool {args:?} failed");
}

/// The station window's X id, if it is up.
fn window_id(display: &str) -> Option<String> {
    let out = Command::new("xdotool")
        .env("DISPLAY", display)
        .args(["search", "--onlyvisible", "--name", "Rescue Station"])
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&out.stdout);
    text.lines().next().map(str::to_string)
}

/// The victims a restore would bring back from the data directory `data`: the base autosave with
/// the annotation journal replayed onto it (the edit itself lands in the journal first).
fn victims_in(data: &Path) -> Vec<serde_json::Value> {
    use rescue_station::station::autosave::{AutosavePaths, load_annotations};
    let Ok(loaded) = load_annotations(&AutosavePaths::in_dir(data)) else {
        return Vec::new();
    };
    let v = serde_json::to_value(&loaded.session).unwrap();
    v["annotations"]["markers"]
        .as_array()
        .cloned()
        .unwrap_or_default()
        .into_iter()
        .filter(|m| m["kind"]["type"] == "victim")
        .collect()
}

#[test]
fn a_victim_survives_sigkill_and_the_next_start_keeps_it_for_restore() {
    if !(have("Xvfb") && have("xdotool")) {
        eprintln!(
            "skipping: Xvfb and xdotool are needed (apt-get install xvfb xauth xdotool mesa-vulkan-drivers)"
        );
        return;
    }
    let Some(mut xvfb) = Xvfb::start(120..160) else {
        eprintln!("skipping: no free X display number");
        return;
    };
    let display = xvfb.display.clone();
    let dir = tempfile::tempdir().unwrap();
    let data: PathBuf = dir.path().join("data");
    let runtime = dir.path().join("runtime");
    std::fs::create_dir_all(&runtime).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&runtime, std::fs::Permissions::from_mode(0o700)).unwrap();
    }
    // A fresh machine compiles the renderer's shaders on the first start: be patient.
    let patience = Duration::from_secs(120);

    let autosave = data.join("autosave.json");
    let first_log = dir.path().join("first.log");
    let mut first = station(&display, &data, &runtime, &first_log);
    // The first frame writes the autosave: then the window is up and drawing.
    wait_for(
        "the station did not start",
        patience,
        &mut first,
        &mut xvfb,
        &first_log,
        || autosave.exists(),
    );
    let mut window = None;
    wait_for(
        "the station window did not appear",
        patience,
        &mut first,
        &mut xvfb,
        &first_log,
        || {
            window = window_id(&display);
            window.is_some()
        },
    );
    let window = window.unwrap_or_default();
    // Wait for the simulated robot's map (the maps autosave is written when the first map data
    // arrives), so the victim is placed on its map.
    let maps = data.join("autosave-maps.json");
    wait_for(
        "no map from the simulated robot",
        patience,
        &mut first,
        &mut xvfb,
        &first_log,
        || maps.exists(),
    );
    // Without a window manager nobody gives the window the keyboard focus: take it.
    wait_for(
        "cannot focus the station window",
        Duration::from_secs(20),
        &mut first,
        &mut xvfb,
        &first_log,
        || try_xdotool(&display, &["windowfocus", &window]),
    );
    xdotool(&display, &["mousemove", "700", "450"]);
    xdotool(&display, &["key", "v"]);
    xdotool(&display, &["click", "1"]);
    wait_for(
        "no victim reached the autosave",
        Duration::from_secs(20),
        &mut first,
        &mut xvfb,
        &first_log,
        || !victims_in(&data).is_empty(),
    );
    // SIGKILL: no shutdown code runs.
    first.0.kill().unwrap();
    first.0.wait().unwrap();
    let v = victims_in(&data);
    assert_eq!(v.len(), 1);
    assert_eq!(v[0]["kind"]["number"], 1);
    assert_eq!(v[0]["robot_id"], "sim");

    // The next start finds the crashed autosave and waits for the operator: it must not overwrite
    // it (or move it aside) while the restore prompt is up.
    let second_log = dir.path().join("second.log");
    let mut second = station(&display, &data, &runtime, &second_log);
    wait_for(
        "the restarted station window did not appear",
        patience,
        &mut second,
        &mut xvfb,
        &second_log,
        || window_id(&display).is_some(),
    );
    std::thread::sleep(Duration::from_secs(3));
    assert_eq!(
        victims_in(&data).len(),
        1,
        "the autosave is still there for the restore prompt"
    );
    let discarded = std::fs::read_dir(&data)
        .unwrap()
        .filter_map(Result::ok)
        .any(|e| e.file_name().to_string_lossy().starts_with("discarded-"));
    assert!(!discarded);
    drop(second);
}
