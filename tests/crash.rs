//! Crash safety with the real binary: under Xvfb, drop a victim with real X input (xdotool), kill
//! the station with SIGKILL, and check that the autosave holds the victim and that the next start
//! leaves it in place for the restore prompt. Skips with a message when Xvfb or xdotool is missing
//! (CI installs them).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn have(tool: &str) -> bool {
    Command::new("sh")
        .arg("-c")
        .arg(format!("command -v {tool}"))
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Kills and reaps a child we started, on every exit path of the test.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_display() -> Option<u32> {
    (120..160).find(|n| {
        !Path::new(&format!("/tmp/.X{n}-lock")).exists()
            && !Path::new(&format!("/tmp/.X11-unix/X{n}")).exists()
    })
}

fn station(display: &str, data: &Path, runtime: &Path) -> Reaped {
    Reaped(
        Command::new(env!("CARGO_BIN_EXE_rescue-station"))
            .env("DISPLAY", display)
            .env("RESCUE_STATION_DATA_DIR", data)
            .env("XDG_RUNTIME_DIR", runtime)
            .env(
                "WGPU_BACKEND",
                std::env::var("WGPU_BACKEND").unwrap_or_else(|_| "vulkan".into()),
            )
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    )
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

/// The station window's X id, waiting for it to appear.
fn find_window(display: &str) -> String {
    let t0 = Instant::now();
    loop {
        let out = Command::new("xdotool")
            .env("DISPLAY", display)
            .args(["search", "--onlyvisible", "--name", "Rescue Station"])
            .output()
            .unwrap();
        if let Some(w) = String::from_utf8_lossy(&out.stdout).lines().next() {
            return w.to_string();
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the station window did not appear"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn victims_in(path: &Path) -> Vec<serde_json::Value> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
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
    let Some(n) = free_display() else {
        eprintln!("skipping: no free X display number");
        return;
    };
    let display = format!(":{n}");
    let dir = tempfile::tempdir().unwrap();
    let data: PathBuf = dir.path().join("data");
    let runtime = dir.path().join("runtime");
    std::fs::create_dir_all(&runtime).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&runtime, std::fs::Permissions::from_mode(0o700)).unwrap();
    }
    let _xvfb = Reaped(
        Command::new("Xvfb")
            .args([
                display.as_str(),
                "-screen",
                "0",
                "1400x900x24",
                "-nolisten",
                "tcp",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let socket = format!("/tmp/.X11-unix/X{n}");
    let t0 = Instant::now();
    while !Path::new(&socket).exists() {
        assert!(t0.elapsed() < Duration::from_secs(10), "Xvfb did not start");
        std::thread::sleep(Duration::from_millis(100));
    }

    let autosave = data.join("autosave.json");
    let mut first = station(&display, &data, &runtime);
    // The first frame writes the autosave: then the window is up and drawing.
    let t1 = Instant::now();
    while !autosave.exists() {
        assert!(
            t1.elapsed() < Duration::from_secs(60),
            "the station did not start"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let window = find_window(&display);
    // Wait for the simulated robot's map (the maps autosave is written when the first map data
    // arrives), so the victim is placed on its map.
    let maps = data.join("autosave-maps.json");
    while !maps.exists() {
        assert!(
            t1.elapsed() < Duration::from_secs(60),
            "no map from the simulated robot"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    // Without a window manager nobody gives the window the keyboard focus: take it.
    let t2 = Instant::now();
    while !try_xdotool(&display, &["windowfocus", &window]) {
        assert!(
            t2.elapsed() < Duration::from_secs(20),
            "cannot focus the station window"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    xdotool(&display, &["mousemove", "700", "450"]);
    xdotool(&display, &["key", "v"]);
    xdotool(&display, &["click", "1"]);
    let t1 = Instant::now();
    while victims_in(&autosave).is_empty() {
        assert!(
            t1.elapsed() < Duration::from_secs(10),
            "no victim reached the autosave"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    // SIGKILL: no shutdown code runs.
    first.0.kill().unwrap();
    first.0.wait().unwrap();
    let v = victims_in(&autosave);
    assert_eq!(v.len(), 1);
    assert_eq!(v[0]["kind"]["number"], 1);
    assert_eq!(v[0]["robot_id"], "sim");

    // The next start finds the crashed autosave and waits for the operator: it must not overwrite
    // it (or move it aside) while the restore prompt is up.
    let second = station(&display, &data, &runtime);
    find_window(&display);
    std::thread::sleep(Duration::from_secs(3));
    assert_eq!(
        victims_in(&autosave).len(),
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
