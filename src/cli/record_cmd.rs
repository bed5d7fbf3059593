//! `rescue-station record`: writes every link message into an MCAP file.

use std::sync::atomic::Ordering;
use std::sync::mpsc::RecvTimeoutError;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};

use super::flags::RecordArgs;
use super::interrupt::interrupt_flag;
use crate::link::station::{FallbackPolicy, StationConfig};
use crate::link::{LinkConfig, StationLink};
use crate::record::McapRecorder;

/// Runs `record`.
pub fn run(args: &RecordArgs) -> anyhow::Result<()> {
    if !args.link.is_set() {
        bail!("record needs --connect ENDPOINT or --listen ENDPOINT (or --zenoh-config FILE)");
    }
    if args.ros2.ros2 {
        args.link.refuse_keys(
            "a ROS 2 robot's session is secured by its own Zenoh config (--zenoh-config FILE)",
        )?;
        return super::ros2_cmd::record(args);
    }
    let mut recorder = McapRecorder::create(&args.out).context("cannot create the recording")?;
    // A station that maps nothing: it still asks for snapshots and paths on join and after gaps, so
    // the recording can be replayed from any point the station could.
    let link = StationLink::start(LinkConfig {
        endpoints: args.link.station_endpoints()?,
        robot: args.robot.clone(),
        station: StationConfig {
            fallback: FallbackPolicy::Never,
            ..StationConfig::default()
        },
    })
    .context("cannot start the link")?;
    let tap = link.tap();
    let interrupted = interrupt_flag();
    let started = Instant::now();
    // Like the station's flight recorder: the open chunk goes to disk twice a second, so a kill
    // loses at most that much.
    let mut flushed = Instant::now();
    let mut dirty = false;
    tracing::info!("recording the link into {}", args.out.display());
    loop {
        if interrupted.load(Ordering::SeqCst) {
            break;
        }
        if args
            .seconds
            .is_some_and(|s| started.elapsed().as_secs_f64() >= s)
        {
            break;
        }
        match tap.recv_timeout(Duration::from_millis(50)) {
            Ok(m) => {
                recorder
                    .write(&m)
                    .with_context(|| format!("cannot write {}", args.out.display()))?;
                dirty = true;
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if dirty && flushed.elapsed() >= crate::station::recorder::FLUSH_PERIOD {
            recorder
                .flush()
                .with_context(|| format!("cannot write {}", args.out.display()))?;
            flushed = Instant::now();
            dirty = false;
        }
    }
    link.stop();
    while let Ok(m) = tap.try_recv() {
        recorder
            .write(&m)
            .with_context(|| format!("cannot write {}", args.out.display()))?;
    }
    let stats = recorder
        .finish()
        .with_context(|| format!("cannot finish {}", args.out.display()))?;
    tracing::info!(
        "wrote {} messages ({} bytes of payload) on {} topics to {}",
        stats.messages,
        stats.bytes,
        stats.per_topic.len(),
        args.out.display()
    );
    Ok(())
}
