//! Ctrl+C and deadlines for the headless commands that run until told to stop.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Set once Ctrl+C is pressed (the handler lives for the rest of the process).
pub fn interrupt_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    let spawned = std::thread::Builder::new()
        .name("ctrl-c".into())
        .spawn(move || {
            match tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
            {
                Ok(rt) => {
                    if rt.block_on(tokio::signal::ctrl_c()).is_ok() {
                        f.store(true, Ordering::SeqCst);
                    }
                }
                Err(e) => tracing::warn!("Ctrl+C will not stop cleanly: {e}"),
            }
        });
    if let Err(e) = spawned {
        tracing::warn!("Ctrl+C will not stop cleanly: {e}");
    }
    flag
}

/// Waits until `seconds` pass, Ctrl+C, or `done()` turns true. Returns true if interrupted.
pub fn wait_until(seconds: Option<f64>, mut done: impl FnMut() -> bool) -> bool {
    let interrupted = interrupt_flag();
    let start = Instant::now();
    loop {
        if interrupted.load(Ordering::SeqCst) {
            return true;
        }
        if seconds.is_some_and(|s| start.elapsed().as_secs_f64() >= s) || done() {
            return false;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
