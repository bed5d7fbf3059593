//! The real window under Xvfb, for the tests that run the binary (tests/crash.rs,
//! tests/flight_recorder.rs): a tool check, a child that is always reaped, and an Xvfb on a free
//! display number that removes its lock and socket when dropped.
#![allow(dead_code)]

use std::ops::Range;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// True when `tool` is on the PATH.
pub fn have(tool: &str) -> bool {
    Command::new("sh")
        .arg("-c")
        .arg(format!("command -v {tool}"))
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Kills and reaps a child we started, on every exit path of the test.
pub struct Reaped(pub Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Xvfb, stopped with SIGTERM so that it removes its lock file and socket (SIGKILL leaves them,
/// and the display numbers run out).
pub struct Xvfb {
    /// The server process.
    pub process: Reaped,
    /// Its display, `:N`.
    pub display: String,
}

impl Xvfb {
    /// Starts a 1400×900 Xvfb on a free display number in `numbers` (each test binary takes its
    /// own range, so binaries running side by side never collide) and waits for its socket.
    /// `None` when every number is taken. `-noreset`: without it Xvfb resets whenever its last
    /// client leaves, and a station started again right after a kill races that reset.
    pub fn start(numbers: Range<u32>) -> Option<Xvfb> {
        let n = free_display(numbers)?;
        let display = format!(":{n}");
        let process = Reaped(
            Command::new("Xvfb")
                .args([
                    display.as_str(),
                    "-screen",
                    "0",
                    "1400x900x24",
                    "-nolisten",
                    "tcp",
                    "-noreset",
                ])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        );
        let xvfb = Xvfb { process, display };
        let socket = format!("/tmp/.X11-unix/X{n}");
        let t0 = Instant::now();
        while !Path::new(&socket).exists() {
            assert!(t0.elapsed() < Duration::from_secs(10), "Xvfb did not start");
            std::thread::sleep(Duration::from_millis(100));
        }
        Some(xvfb)
    }
}

impl Drop for Xvfb {
    fn drop(&mut self) {
        let pid = self.process.0.id().to_string();
        let _ = Command::new("kill").args(["-TERM", &pid]).status();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            if matches!(self.process.0.try_wait(), Ok(Some(_))) {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        // Still there: Reaped's drop kills it.
    }
}

/// A display number nobody uses: no lock file, or a lock file whose owner is gone.
fn free_display(numbers: Range<u32>) -> Option<u32> {
    numbers.into_iter().find(|n| {
        let lock = format!("/tmp/.X{n}-lock");
        let socket = format!("/tmp/.X11-unix/X{n}");
        match std::fs::read_to_string(&lock) {
            Err(_) => !Path::new(&socket).exists(),
            Ok(text) => {
                let owner_alive = text
                    .trim()
                    .parse::<u32>()
                    .is_ok_and(|pid| Path::new(&format!("/proc/{pid}")).exists());
                // A stale lock from a killed Xvfb: take the number over.
                !owner_alive
                    && std::fs::remove_file(&lock).is_ok()
                    && (std::fs::remove_file(&socket).is_ok() || !Path::new(&socket).exists())
            }
        }
    })
}
