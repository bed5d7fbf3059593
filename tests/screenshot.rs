//! Runs the real station window under Xvfb (scripts/screenshot.sh), as a newcomer starts it (no
//! arguments: the built-in simulated robot), and checks the screenshot shows a map being built.
//! Skips with a message when Xvfb or ImageMagick is not installed (CI installs them).

use std::path::Path;
use std::process::Command;

fn have(tool: &str) -> bool {
    Command::new("sh")
        .arg("-c")
        .arg(format!("command -v {tool}"))
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Counts saturated red and green pixels (seed shading: occupied, free).
fn red_and_green(png: &Path) -> (usize, usize) {
    let img = image::open(png).unwrap().to_rgb8();
    let mut red = 0;
    let mut green = 0;
    for p in img.pixels() {
        let [r, g, b] = p.0;
        if r > 120 && g < 60 && b < 60 {
            red += 1;
        }
        if g > 60 && r < 40 && b < 40 {
            green += 1;
        }
    }
    (red, green)
}

#[test]
fn the_real_window_shows_a_map_under_xvfb() {
    if !(have("Xvfb") && have("import") && have("convert")) {
        eprintln!(
            "skipping: Xvfb and ImageMagick are needed (apt-get install xvfb xauth imagemagick mesa-vulkan-drivers)"
        );
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let shot = dir.path().join("station.png");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/screenshot.sh");
    let out = Command::new("bash")
        .arg(script)
        .arg(env!("CARGO_BIN_EXE_rescue-station"))
        .arg(&shot)
        // No arguments: the built-in simulated robot through the real link on loopback.
        .arg("12")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "screenshot.sh failed:\n{stdout}\n{stderr}"
    );
    let (red, green) = red_and_green(&shot);
    assert!(red >= 30 && green >= 300, "{red} red, {green} green pixels");
    // Keep the picture for people to look at.
    let keep = Path::new(env!("CARGO_TARGET_TMPDIR")).join("station-screenshot.png");
    if std::fs::copy(&shot, &keep).is_ok() {
        eprintln!("screenshot kept at {}", keep.display());
    }
}
