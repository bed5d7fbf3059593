//! The ROS 2 side of the command line: `map --connect … --ros2` (live mapping of a ROS 2 robot's
//! scans, or saving its `/map` with `--robot-map`) and `record --ros2` (MCAP of its topics).

use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::Context;
use serde::Serialize;

use super::flags::{LinkFlags, MapArgs, RecordArgs, Ros2Flags};
use super::interrupt::wait_until;
use crate::export::nav2;
use crate::mapping::mapper::MapperConfig;
use crate::mapping::occupancy::OccupancyMap;
use crate::ros2::keys::{OCCUPANCY_GRID, PATH};
use crate::ros2::record::McapRecorder;
use crate::ros2::source::{RawSink, lock};
use crate::ros2::state::{Role, ScanCounters, TopicHealth};
use crate::ros2::{Ros2Robot, Ros2Source, open_session};

/// What `--stats-json` writes for a live ROS 2 run.
#[derive(Debug, Serialize)]
pub struct Ros2RunStats {
    /// Station-side robot id.
    pub robot: String,
    /// Seconds run.
    pub seconds: f64,
    /// Whether the robot was present (liveliness) at the end.
    pub present: bool,
    /// Scan pipeline counters.
    pub scans: ScanCounters,
    /// Per-topic health.
    pub topics: std::collections::BTreeMap<Role, TopicHealth>,
    /// Messages dropped because the station fell behind.
    pub dropped: u64,
    /// Cells with belief > 0 in the fallback map.
    pub cells_occupied: u64,
    /// Cells with belief < 0 in the fallback map.
    pub cells_free: u64,
    /// The fallback mapper's pose correction (`--pose-correction`), with its counts.
    pub pose_correction: crate::mapping::scanmatch::PoseCorrection,
    /// The counts, when a correction is on.
    #[serde(skip_serializing_if = "Option::is_none", flatten)]
    pub correction: Option<super::map_cmd::CorrectionReport>,
    /// `graph`: how sure the fallback map's positions are (as `map LOG --stats-json`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub position_certainty: Option<crate::export::briefing::PositionCertainty>,
}

/// Runs the ROS 2 source until `seconds` pass or Ctrl+C; returns its state, the messages dropped
/// because the station fell behind, and the seconds run. `on_tick` sees the state every 50 ms.
fn run_source(
    link: &LinkFlags,
    ros2: &Ros2Flags,
    mapper: MapperConfig,
    correction: crate::mapping::scanmatch::PoseCorrection,
    seconds: Option<f64>,
    sink: Option<RawSink>,
    mut on_tick: impl FnMut(&Ros2Robot),
) -> anyhow::Result<(Arc<Mutex<Ros2Robot>>, u64, f64)> {
    if let Some(seconds) = seconds {
        anyhow::ensure!(
            seconds.is_finite() && seconds > 0.0,
            "--seconds must be a positive number, got {seconds}"
        );
    }
    let endpoints = link.endpoints();
    let session = open_session(&endpoints)
        .with_context(|| format!("cannot open a Zenoh session ({endpoints:?})"))?;
    let mut config = ros2.config(mapper);
    config.pose_correction = correction;
    let id = config.robot_id();
    let robot = Ros2Robot::new(config).context("invalid ROS 2 settings")?;
    let source =
        Ros2Source::start(&session, robot, sink).context("cannot subscribe to the robot")?;
    match seconds {
        Some(s) => tracing::info!("listening to {id} for {s} s (Ctrl+C ends early)"),
        None => tracing::info!("listening to {id} until Ctrl+C"),
    }
    let start = Instant::now();
    let mut present = false;
    let interrupted = wait_until(seconds, || {
        let mut st = lock(source.state());
        for e in st.drain_events() {
            match e {
                crate::ros2::state::Ros2Event::Presence(p) if p != present => {
                    present = p;
                    tracing::info!("{id} {}", if p { "present" } else { "gone" });
                }
                crate::ros2::state::Ros2Event::MapReceived(n) => {
                    tracing::info!("map #{n} received")
                }
                crate::ros2::state::Ros2Event::Presence(_) => {}
            }
        }
        on_tick(&st);
        false
    });
    if interrupted {
        tracing::info!("interrupted after {:.1} s", start.elapsed().as_secs_f64());
    }
    let dropped = source.dropped();
    let state = source.stop();
    {
        let mut st = lock(&state);
        st.flush();
        // `graph`: the last optimisation and redraw, here (nothing waits for this thread).
        st.finish_mapping();
    }
    if let Err(e) = session.close().wait_close() {
        tracing::debug!("closing the session: {e}");
    }
    Ok((state, dropped, start.elapsed().as_secs_f64()))
}

trait WaitClose {
    fn wait_close(self) -> Result<(), zenoh::Error>;
}

impl<T: zenoh::Wait<To = zenoh::Result<()>>> WaitClose for T {
    fn wait_close(self) -> Result<(), zenoh::Error> {
        self.wait()
    }
}

/// `map --connect … --ros2 [--robot-map]`.
pub fn map_live(args: &MapArgs) -> anyhow::Result<()> {
    let outputs = &args.outputs;
    anyhow::ensure!(
        !args.fallback,
        "--fallback is for link robots; a ROS 2 robot is mapped with the fallback mapper unless --robot-map"
    );
    anyhow::ensure!(
        args.robot.is_none(),
        "--robot picks a link robot; a ROS 2 robot is chosen with --namespace"
    );
    if args.robot_map {
        // Only the nav2 map and the statistics come from the robot's own /map.
        let export = &outputs.export;
        anyhow::ensure!(
            outputs.png.is_none()
                && export.pdf.is_none()
                && export.geotiff.is_none()
                && export.victims_csv.is_none()
                && args.poses_out.is_none()
                && args.trajectory_tum.is_none()
                && args.pose_correction == crate::mapping::scanmatch::PoseCorrection::None,
            "--robot-map writes --map-yaml and --stats-json; --png/--pdf/--geotiff/--victims-csv, \
             --poses-out/--trajectory-tum and --pose-correction are for the fallback map (drop \
             --robot-map)"
        );
    }
    let mapper = args.mapper.config();
    mapper.validate().context("invalid mapper settings")?;
    let (state, dropped, secs) = run_source(
        &args.link,
        &args.ros2,
        mapper,
        args.pose_correction,
        args.seconds,
        None,
        |_| {},
    )?;
    let st = lock(&state);
    let census = st.mapper().grid().census();
    let stats = Ros2RunStats {
        robot: st.config().robot_id(),
        seconds: secs,
        present: st.is_present(),
        scans: st.scan_counters(),
        topics: st.health().clone(),
        dropped,
        cells_occupied: census.occupied,
        cells_free: census.free,
        pose_correction: args.pose_correction,
        correction: (args.pose_correction != crate::mapping::scanmatch::PoseCorrection::None)
            .then(|| super::map_cmd::CorrectionReport::of(st.correction(), args.pose_correction)),
        position_certainty: None,
    };
    for (role, h) in st.health() {
        if h.messages > 0 || h.decode_errors > 0 {
            tracing::info!(
                "{} ({role:?}): {} messages, {} bad, {} lost{}",
                h.topic,
                h.messages,
                h.decode_errors,
                h.lost,
                h.last_error
                    .as_deref()
                    .map(|e| format!(", last error: {e}"))
                    .unwrap_or_default()
            );
        }
    }
    tracing::info!(
        "{} scans mapped, {} without a transform to {}",
        stats.scans.inserted,
        stats.scans.no_transform,
        st.config().fixed_frame
    );
    if args.robot_map {
        let layer = st
            .map()
            .with_context(|| format!("no map arrived on {} in {secs:.1} s", st.topic(Role::Map)))?;
        let raw = layer.occupancy();
        // Trinary by the belief's sign: below 50 % free, above occupied, the rest unknown.
        let trinary = OccupancyMap {
            data: raw
                .data
                .iter()
                .map(|&v| match v {
                    0..=49 => 0,
                    51..=100 => 100,
                    _ => -1,
                })
                .collect(),
            ..raw.clone()
        };
        if let Some(yaml) = &outputs.map_yaml {
            nav2::write_occupancy_map(&trinary, yaml)
                .with_context(|| format!("cannot write nav2 map {}", yaml.display()))?;
        }
        if let Some(js) = &outputs.stats_json {
            let text = serde_json::to_string_pretty(&stats)?;
            crate::session::fsutil::write_atomic(js, text.as_bytes())
                .with_context(|| format!("cannot write {}", js.display()))?;
        }
        return Ok(());
    }
    anyhow::ensure!(
        st.mapper().scans() > 0,
        "no scan could be mapped from {} in {secs:.1} s (scans seen: {}, without transform: {})",
        st.topic(Role::Scan),
        st.health().get(&Role::Scan).map_or(0, |h| h.messages),
        stats.scans.no_transform
    );
    if args.pose_correction != crate::mapping::scanmatch::PoseCorrection::None {
        tracing::info!("{}", super::map_cmd::describe_correction(st.correction()));
    }
    super::map_cmd::write_trajectories(st.path(), args)?;
    let account = super::map_cmd::PoseAccount::of_run(args, st.corrected_mapper(), st.path())?;
    let stats = Ros2RunStats {
        position_certainty: account.certainty,
        ..stats
    };
    super::outputs::write_outputs(
        st.mapper(),
        st.path(),
        &stats,
        outputs,
        &stats.robot,
        None,
        account.positions_m,
    )
}

/// Writes the station's fallback map (`<ns>/rescue_station/fallback_map`, OccupancyGrid) and its
/// path (`<ns>/rescue_station/path`) of a ROS 2 robot, in the fixed frame, at most once a second
/// and once more at the end.
struct StationMapWriter {
    map_topic: String,
    path_topic: String,
    frame: String,
    written: Option<(Instant, u64, usize)>,
}

impl StationMapWriter {
    fn new(config: &crate::ros2::Ros2Config) -> anyhow::Result<Self> {
        let name = |t: &str| {
            crate::ros2::keys::resolve_topic(&config.namespace, t)
                .with_context(|| format!("namespace {:?}", config.namespace))
        };
        Ok(Self {
            map_topic: name("rescue_station/fallback_map")?,
            path_topic: name("rescue_station/path")?,
            frame: config.fixed_frame.clone(),
            written: None,
        })
    }

    fn write(
        &mut self,
        st: &Ros2Robot,
        rec: &mut McapRecorder,
        last: bool,
    ) -> Result<(), crate::ros2::record::RecordError> {
        use crate::record::standard::{occupancy_grid, path_msg};
        let (version, poses) = (st.mapper().grid().version(), st.path().len());
        let changed = self
            .written
            .is_none_or(|(_, v, n)| v != version || n != poses);
        let due = last
            || self
                .written
                .is_none_or(|(t, ..)| t.elapsed().as_secs_f64() >= 1.0);
        if !(changed && due) {
            return Ok(());
        }
        self.written = Some((Instant::now(), version, poses));
        let now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
        let t = st.path().poses().last().map_or(0.0, |p| p.timestamp);
        if let Some(g) = occupancy_grid(st.mapper().grid(), &self.frame, t) {
            let cdr = crate::ros2::msgs::encode(&g)?;
            rec.write(
                &self.map_topic,
                OCCUPANCY_GRID.ros_name,
                &cdr,
                now_ns,
                now_ns,
            )?;
        }
        if !st.path().is_empty() {
            let cdr = crate::ros2::msgs::encode(&path_msg(st.path(), &self.frame, t))?;
            rec.write(&self.path_topic, PATH.ros_name, &cdr, now_ns, now_ns)?;
        }
        Ok(())
    }
}

/// `record --ros2 …`: the robot's topics into MCAP (ros2msg schemas, CDR as received), and the
/// station's map of its scans.
pub fn record(args: &RecordArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.robot.is_none(),
        "--robot picks a link robot; a ROS 2 robot is chosen with --namespace"
    );
    let recorder = McapRecorder::create(&args.out).context("cannot create the recording")?;
    let recorder = Arc::new(Mutex::new(Some(recorder)));
    let failure: Arc<Mutex<Option<String>>> = Arc::new(Mutex::new(None));
    let sink: RawSink = {
        let recorder = recorder.clone();
        let failure = failure.clone();
        Box::new(move |m| {
            let mut guard = lock(&recorder);
            if let Some(r) = guard.as_mut() {
                let published = m.published_ns.unwrap_or(m.received_ns);
                if let Err(e) = r.write(&m.topic, m.ros_type, &m.payload, m.received_ns, published)
                {
                    *lock(&failure) = Some(e.to_string());
                    *guard = None;
                }
            }
        })
    };
    // Beside the robot's own topics: the station's map of its scans and its path, so that a
    // robot without a map of its own still shows one in Foxglove.
    let mut station_map = StationMapWriter::new(&args.ros2.config(MapperConfig::default()))?;
    let (state, dropped, secs) = run_source(
        &args.link,
        &args.ros2,
        MapperConfig::default(),
        crate::mapping::scanmatch::PoseCorrection::None,
        args.seconds,
        Some(sink),
        |st| {
            if let Some(r) = lock(&recorder).as_mut()
                && let Err(e) = station_map.write(st, r, false)
            {
                lock(&failure).get_or_insert(e.to_string());
            }
        },
    )?;
    if let Some(r) = lock(&recorder).as_mut() {
        station_map
            .write(&lock(&state), r, true)
            .with_context(|| format!("cannot write {}", args.out.display()))?;
    }
    if let Some(e) = lock(&failure).take() {
        anyhow::bail!("recording into {} failed: {e}", args.out.display());
    }
    let recorder = lock(&recorder).take().context("the recorder is gone")?;
    let n = recorder
        .finish()
        .with_context(|| format!("cannot finish {}", args.out.display()))?;
    tracing::info!(
        "recorded {n} messages in {secs:.1} s into {} ({dropped} dropped)",
        args.out.display()
    );
    Ok(())
}
