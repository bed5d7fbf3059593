//! The built-in simulated robot: an arena, a robot driving it, and the robot side of the real Zenoh
//! link ([`crate::link::RobotLink`]), on its own thread.
//!
//! [`spawn`] starts it (the GUI runs one in-process on loopback; `rescue-station sim` runs one
//! headless); dropping the [`SimHandle`] stops it. [`SimHandle::stop`] hands the world back so a
//! test can restart the same robot with the same epoch ([`spawn_resumed`]).

pub mod arena;
pub mod robot;

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

pub use arena::Arena;
pub use robot::{OdometryModel, PilotKind, SensorModel, SimWorld, WorldParams};

use crate::geometry::Pose2;
use crate::link::{Endpoints, LinkError, RobotInfo, RobotLink, RobotLinkStats};
use crate::mapper::MapperConfig;

/// How to run a simulated robot.
#[derive(Clone, Debug)]
pub struct SimConfig {
    /// Link id (`rescue/<id>/...`).
    pub robot_id: String,
    /// Display name.
    pub name: String,
    /// The arena.
    pub arena: Arena,
    /// Where the robot's session listens / connects.
    pub endpoints: Endpoints,
    /// Stop after this many simulated seconds (`None`: until stopped).
    pub seconds: Option<f64>,
    /// Cruise speed, m/s.
    pub speed: f64,
    /// Simulated seconds per wall-clock second (1 = real time).
    pub time_scale: f64,
    /// RNG seed (noise, wandering).
    pub seed: u64,
    /// Publish only scans and odometry (no onboard mapper).
    pub scans_only: bool,
    /// Epoch; default: Unix time in milliseconds at start, so every restart takes a new one.
    pub epoch: Option<u64>,
    /// Onboard mapper numbers.
    pub mapper: MapperConfig,
    /// Route or wander.
    pub pilot: PilotKind,
    /// Laser model.
    pub sensor: SensorModel,
    /// Odometry and compass errors.
    pub odometry: OdometryModel,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            robot_id: "sim".into(),
            name: "Simulated robot".into(),
            arena: Arena::yellow(),
            endpoints: Endpoints::listen("tcp/127.0.0.1:7447"),
            seconds: None,
            speed: 0.3,
            time_scale: 1.0,
            seed: 1,
            scans_only: false,
            epoch: None,
            mapper: MapperConfig::default(),
            pilot: PilotKind::Route,
            sensor: SensorModel::hokuyo_pb9_11(),
            odometry: OdometryModel::default(),
        }
    }
}

/// Errors starting a sim.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A setting makes no sense.
    #[error("simulator settings: {0}")]
    Config(String),
    /// The link could not be opened.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// The thread could not start.
    #[error("cannot start the simulator thread: {0}")]
    Thread(std::io::Error),
}

/// When a scan went out and which map version it produced (for latency measurements).
#[derive(Clone, Copy, Debug)]
pub struct PublishRecord {
    /// Scan counter.
    pub seq: u64,
    /// Map version after inserting the scan (0 for scans-only).
    pub map_version: u64,
    /// When the scan was handed to Zenoh.
    pub scan_published: Instant,
    /// When the delta was handed to Zenoh (if one was published).
    pub delta_published: Option<Instant>,
}

/// Live numbers of a running sim.
#[derive(Clone, Debug, Default)]
pub struct SimStatus {
    /// Simulated seconds.
    pub sim_time: f64,
    /// True pose (arena frame).
    pub truth: Pose2,
    /// The robot's estimate (its map frame).
    pub estimate: Pose2,
    /// Scans taken.
    pub scans: u64,
    /// Onboard map version.
    pub map_version: u64,
    /// Link counters.
    pub link: RobotLinkStats,
    /// The last few thousand publications.
    pub published: VecDeque<PublishRecord>,
    /// Finished (time up, stopped or failed).
    pub finished: bool,
    /// The last publishing error.
    pub last_error: Option<String>,
}

const PUBLISH_LOG: usize = 4096;

/// A running simulated robot; dropping it stops the robot and closes its session.
pub struct SimHandle {
    robot_id: String,
    epoch: u64,
    locators: Vec<String>,
    stop: Arc<AtomicBool>,
    status: Arc<Mutex<SimStatus>>,
    thread: Option<JoinHandle<SimWorld>>,
}

impl std::fmt::Debug for SimHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimHandle")
            .field("robot_id", &self.robot_id)
            .field("epoch", &self.epoch)
            .field("locators", &self.locators)
            .finish_non_exhaustive()
    }
}

fn world_params(config: &SimConfig) -> WorldParams {
    WorldParams {
        speed: config.speed,
        seed: config.seed,
        pilot: config.pilot,
        mapper: (!config.scans_only).then_some(config.mapper),
        sensor: config.sensor.clone(),
        odometry: config.odometry,
        clock_origin_unix: crate::link::unix_now(),
    }
}

/// Starts a simulated robot on its own thread.
pub fn spawn(config: SimConfig) -> Result<SimHandle, SimError> {
    let world = SimWorld::new(config.arena.clone(), world_params(&config))
        .map_err(|e| SimError::Config(e.to_string()))?;
    let epoch = config
        .epoch
        .unwrap_or_else(|| (crate::link::unix_now() * 1000.0) as u64);
    start(config, world, epoch)
}

/// Restarts a stopped robot from its world (same map, path and pose) with `epoch` (pass the old
/// epoch for "same epoch" semantics: map versions continue).
pub fn spawn_resumed(
    config: SimConfig,
    world: SimWorld,
    epoch: u64,
) -> Result<SimHandle, SimError> {
    start(config, world, epoch)
}

fn validate(config: &SimConfig) -> Result<(), SimError> {
    crate::link::protocol::validate_robot_id(&config.robot_id)
        .map_err(|e| SimError::Config(e.to_string()))?;
    if !(config.speed.is_finite() && config.speed > 0.0 && config.speed <= 5.0) {
        return Err(SimError::Config(format!(
            "speed must be in (0, 5] m/s, got {}",
            config.speed
        )));
    }
    if !(config.time_scale.is_finite() && config.time_scale > 0.0 && config.time_scale <= 1000.0) {
        return Err(SimError::Config(format!(
            "time scale must be in (0, 1000], got {}",
            config.time_scale
        )));
    }
    if config.seconds.is_some_and(|s| !(s.is_finite() && s >= 0.0)) {
        return Err(SimError::Config(
            "seconds must be a non-negative number".into(),
        ));
    }
    Ok(())
}

fn start(config: SimConfig, world: SimWorld, epoch: u64) -> Result<SimHandle, SimError> {
    validate(&config)?;
    let onboard = world.mapper().is_some();
    let info = RobotInfo {
        robot_id: config.robot_id.clone(),
        name: config.name.clone(),
        simulated: true,
        epoch,
        onboard_mapper: onboard,
        sensor: world.params().sensor.info(),
        mapper: world.mapper().map(|m| *m.config()),
        software: format!("rescue-station {} sim", env!("CARGO_PKG_VERSION")),
    };
    let empty;
    let grid = match world.mapper() {
        Some(m) => m.grid(),
        None => {
            empty = crate::grid::BeliefGrid::new(config.mapper.resolution)
                .map_err(|e| SimError::Config(e.to_string()))?;
            &empty
        }
    };
    let link = RobotLink::open_with(
        &config.endpoints,
        info,
        grid,
        config.mapper.max_belief,
        world.path(),
    )?;
    let locators = link.locators();
    let stop = Arc::new(AtomicBool::new(false));
    let status = Arc::new(Mutex::new(SimStatus::default()));
    let runner = Runner {
        config,
        world,
        link,
        stop: stop.clone(),
        status: status.clone(),
    };
    let robot_id = runner.config.robot_id.clone();
    let thread = std::thread::Builder::new()
        .name(format!("sim-{robot_id}"))
        .spawn(move || runner.run())
        .map_err(SimError::Thread)?;
    Ok(SimHandle {
        robot_id,
        epoch,
        locators,
        stop,
        status,
        thread: Some(thread),
    })
}

impl SimHandle {
    /// The robot id.
    pub fn robot_id(&self) -> &str {
        &self.robot_id
    }

    /// The epoch it runs in.
    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// Where its session listens (real ports when listening on port 0).
    pub fn locators(&self) -> &[String] {
        &self.locators
    }

    /// A copy of the live numbers.
    pub fn status(&self) -> SimStatus {
        self.status
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// True once the run ended (time up or stopped).
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// Stops the robot, closes its session, and returns its world (for [`spawn_resumed`]).
    pub fn stop(mut self) -> Option<SimWorld> {
        self.stop.store(true, Ordering::SeqCst);
        self.thread.take().and_then(|t| t.join().ok())
    }

    /// Waits until the run ends by itself (`seconds` elapsed), then returns the world.
    pub fn join(mut self) -> Option<SimWorld> {
        self.thread.take().and_then(|t| t.join().ok())
    }
}

impl Drop for SimHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                tracing::error!("simulator thread {} panicked", self.robot_id);
            }
        }
    }
}

struct Runner {
    config: SimConfig,
    world: SimWorld,
    link: RobotLink,
    stop: Arc<AtomicBool>,
    status: Arc<Mutex<SimStatus>>,
}

impl Runner {
    fn run(mut self) -> SimWorld {
        let started = Instant::now();
        let t0 = self.world.time();
        let mut steps: u64 = 0;
        let mut errors_logged = false;
        while !self.stop.load(Ordering::SeqCst) {
            if self
                .config
                .seconds
                .is_some_and(|s| self.world.time() - t0 >= s)
            {
                break;
            }
            let frame = self.world.step();
            steps += 1;
            let mut record = None;
            let result = (|| -> Result<(), LinkError> {
                if steps % 2 == 0 {
                    self.link.publish_odom(&self.world.odometry())?;
                }
                if let Some(f) = &frame {
                    self.link.publish_scan(f.seq, &f.scan)?;
                    let scan_published = Instant::now();
                    self.world.map_frame(f);
                    let mut delta_published = None;
                    if let Some(m) = self.world.mapper() {
                        self.link
                            .publish_pose(f.scan.timestamp, f.scan.sensor_pose_in_map)?;
                        if self.link.publish_map(m.grid())?.is_some() {
                            delta_published = Some(Instant::now());
                        }
                    }
                    record = Some(PublishRecord {
                        seq: f.seq,
                        map_version: self.world.mapper().map_or(0, |m| m.grid().version()),
                        scan_published,
                        delta_published,
                    });
                }
                Ok(())
            })();
            let error = match result {
                Ok(()) => None,
                Err(e) => {
                    if !errors_logged {
                        tracing::warn!(
                            "sim {}: {e} (further errors are only counted)",
                            self.config.robot_id
                        );
                        errors_logged = true;
                    }
                    Some(e.to_string())
                }
            };
            {
                let mut s = self.status.lock().unwrap_or_else(PoisonError::into_inner);
                s.sim_time = self.world.time();
                s.truth = self.world.truth();
                s.estimate = self.world.estimate();
                s.scans = self.world.scans();
                s.map_version = self.world.mapper().map_or(0, |m| m.grid().version());
                if let Some(r) = record {
                    s.link = self.link.stats();
                    s.published.push_back(r);
                    if s.published.len() > PUBLISH_LOG {
                        s.published.pop_front();
                    }
                }
                if error.is_some() {
                    s.last_error = error;
                }
            }
            // Pace against the wall clock.
            let due = started
                + Duration::from_secs_f64((self.world.time() - t0) / self.config.time_scale);
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        {
            let mut s = self.status.lock().unwrap_or_else(PoisonError::into_inner);
            s.link = self.link.stats();
            s.finished = true;
        }
        drop(self.link);
        self.world
    }
}
