//! The built-in simulated robot: an arena, a robot driving it, and the robot side of the real Zenoh
//! link ([`crate::link::RobotLink`]), on its own thread.
//!
//! [`spawn`] starts it (the GUI runs one in-process on loopback; `rescue-station sim` runs one
//! headless); dropping the [`SimHandle`] stops it. [`SimHandle::stop`] hands the world back so a
//! test can restart the same robot with the same epoch ([`spawn_resumed`]).

pub mod arena;
pub mod camera;
pub mod robot;

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

pub use arena::Arena;
pub use camera::CameraModel;
pub use robot::{
    ManualLimits, OdometryModel, PilotKind, PilotMode, SensorModel, SimWorld, Twist, WorldParams,
};

use crate::link::{Endpoints, LinkError, RobotInfo, RobotLink, RobotLinkStats};
use crate::mapping::geometry::Pose2;
use crate::mapping::mapper::MapperConfig;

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
    /// Before driving, wait up to this long for a subscriber (station, recorder), so that it sees
    /// the run from its first scan.
    pub wait_for_station: Option<Duration>,
    /// Teleoperation (`cmd_vel`): the robot's own limits and dead-man timeout.
    pub manual: ManualLimits,
    /// The forward camera published on `camera` (`None`: no camera).
    pub camera: Option<CameraModel>,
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
            wait_for_station: None,
            manual: ManualLimits::default(),
            camera: Some(CameraModel::default()),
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
    /// AUTO (route / wander) or MANUAL (teleoperated).
    pub mode: PilotMode,
    /// What the pilot asked for in the last step (after limits and the dead-man rule).
    pub commanded: Twist,
    /// The motion of the last step (zero translation when blocked).
    pub velocity: Twist,
    /// The `cmd_vel` counters (received, malformed).
    pub commands: crate::link::CommandStats,
    /// Physics steps so far in this run.
    pub steps: u64,
}

const PUBLISH_LOG: usize = 4096;

/// A running simulated robot; dropping it stops the robot and closes its session.
pub struct SimHandle {
    robot_id: String,
    epoch: u64,
    locators: Vec<String>,
    stop: Arc<AtomicBool>,
    paused: Arc<AtomicBool>,
    paused_ack: Arc<AtomicBool>,
    status: Arc<Mutex<SimStatus>>,
    world: Arc<Mutex<Option<SimWorld>>>,
    commands: crate::link::CommandInbox,
    thread: Option<JoinHandle<()>>,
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
        odometry: config.odometry.clone(),
        clock_origin_unix: crate::link::unix_now(),
        manual: config.manual,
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

/// The built-in demo: a simulated robot listening on a free loopback port and a station connected
/// to it over the real Zenoh link (what `rescue-station` without arguments shows). `sim.endpoints`
/// is replaced by `tcp/127.0.0.1:0`.
pub fn spawn_loopback(
    sim: SimConfig,
    station: crate::link::StationConfig,
) -> Result<(SimHandle, crate::link::StationLink), SimError> {
    let handle = spawn(SimConfig {
        endpoints: Endpoints::listen("tcp/127.0.0.1:0"),
        ..sim
    })?;
    let endpoint = handle
        .locators()
        .first()
        .cloned()
        .ok_or_else(|| SimError::Config("the simulated robot listens nowhere".into()))?;
    let link = crate::link::StationLink::start(crate::link::LinkConfig {
        endpoints: Endpoints::connect(endpoint),
        robot: None,
        station,
    })?;
    Ok((handle, link))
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
    let m = &config.manual;
    let limits_ok = [m.max_linear, m.max_angular]
        .iter()
        .all(|v| v.is_finite() && *v >= 0.0);
    if !limits_ok || m.deadman.is_zero() {
        return Err(SimError::Config(format!(
            "teleop limits must be non-negative with a dead-man timeout, got {m:?}"
        )));
    }
    if let Some(c) = &config.camera {
        c.validate().map_err(|e| SimError::Config(e.to_string()))?;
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
            empty = crate::mapping::grid::BeliefGrid::new(config.mapper.resolution)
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
    let commands = link.commands().clone();
    let stop = Arc::new(AtomicBool::new(false));
    let paused = Arc::new(AtomicBool::new(false));
    let paused_ack = Arc::new(AtomicBool::new(false));
    let status = Arc::new(Mutex::new(SimStatus::default()));
    let world = Arc::new(Mutex::new(Some(world)));
    let runner = Runner {
        config,
        world: world.clone(),
        link,
        stop: stop.clone(),
        paused: paused.clone(),
        paused_ack: paused_ack.clone(),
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
        paused,
        paused_ack,
        status,
        world,
        commands,
        thread: Some(thread),
    })
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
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

    /// The `cmd_vel` commands its link received (latest, arrival times, counters).
    pub fn commands(&self) -> &crate::link::CommandInbox {
        &self.commands
    }

    /// AUTO until a teleoperation set-point arrived, then MANUAL (cheaper than [`Self::status`]).
    pub fn pilot_mode(&self) -> PilotMode {
        lock(&self.status).mode
    }

    /// A copy of the live numbers.
    pub fn status(&self) -> SimStatus {
        lock(&self.status).clone()
    }

    /// Runs `f` on the world (arena, ground truth, onboard map); the robot waits meanwhile.
    /// `None` once the robot has been stopped.
    pub fn with_world<R>(&self, f: impl FnOnce(&SimWorld) -> R) -> Option<R> {
        lock(&self.world).as_ref().map(f)
    }

    /// Pauses the robot and waits (up to 2 s) until it has stopped between two steps; the session
    /// stays up and nothing is published while paused. Returns false if it did not confirm.
    pub fn pause(&self) -> bool {
        self.paused.store(true, Ordering::SeqCst);
        let until = Instant::now() + Duration::from_secs(2);
        while Instant::now() < until {
            if self.paused_ack.load(Ordering::SeqCst) || self.is_finished() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        false
    }

    /// Resumes a paused robot.
    pub fn resume(&self) {
        self.paused_ack.store(false, Ordering::SeqCst);
        self.paused.store(false, Ordering::SeqCst);
    }

    /// True when the run ended (time up or stopped).
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// Stops the robot, closes its session, and returns its world (for [`spawn_resumed`]).
    pub fn stop(mut self) -> Option<SimWorld> {
        self.stop.store(true, Ordering::SeqCst);
        self.finish()
    }

    /// Waits until the run ends by itself (`seconds` elapsed), then returns the world.
    pub fn join(mut self) -> Option<SimWorld> {
        self.finish()
    }

    fn finish(&mut self) -> Option<SimWorld> {
        let t = self.thread.take()?;
        if t.join().is_err() {
            tracing::error!("simulator thread {} panicked", self.robot_id);
            return None;
        }
        lock(&self.world).take()
    }
}

impl Drop for SimHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::error!("simulator thread {} panicked", self.robot_id);
        }
    }
}

/// The sim's camera between frames.
struct Camera {
    model: CameraModel,
    arena: Arena,
    next_t: f64,
    seq: u64,
}

impl Camera {
    /// Renders the view from the true pose, encodes it and publishes it with the robot's own pose
    /// estimate (what a real robot would attach).
    fn shoot(
        &mut self,
        link: &mut RobotLink,
        truth: &Pose2,
        estimate: &Pose2,
        stamp: f64,
        t: f64,
    ) -> Result<(), String> {
        self.next_t += 1.0 / self.model.rate_hz;
        if self.next_t < t {
            // Fell behind (a paused or slow machine): no burst of late frames.
            self.next_t = t + 1.0 / self.model.rate_hz;
        }
        let pose = truth.compose(&self.model.robot_from_camera);
        let (img, _) = camera::render(&self.model, &self.arena, &pose, t);
        let data = camera::encode_jpeg(&img, self.model.jpeg_quality).map_err(|e| e.to_string())?;
        let msg = crate::link::protocol::CameraMsg {
            epoch: link.epoch(),
            seq: self.seq,
            timestamp: stamp,
            format: "jpeg".into(),
            width: self.model.width,
            height: self.model.height,
            hfov: self.model.hfov_rad,
            robot_pose_in_map: *estimate,
            data,
        };
        self.seq += 1;
        link.publish_camera(&msg).map_err(|e| e.to_string())?;
        Ok(())
    }
}

struct Runner {
    config: SimConfig,
    world: Arc<Mutex<Option<SimWorld>>>,
    link: RobotLink,
    stop: Arc<AtomicBool>,
    paused: Arc<AtomicBool>,
    paused_ack: Arc<AtomicBool>,
    status: Arc<Mutex<SimStatus>>,
}

impl Runner {
    fn run(mut self) {
        // Wall-clock pacing: simulated time `t` is due at `base + (t - t_base) / time_scale`.
        if let Some(limit) = self.config.wait_for_station {
            let until = Instant::now() + limit;
            while !self.link.has_subscribers()
                && Instant::now() < until
                && !self.stop.load(Ordering::SeqCst)
            {
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        let time = |w: &Mutex<Option<SimWorld>>| lock(w).as_ref().map_or(0.0, SimWorld::time);
        let mut base = Instant::now();
        let mut t_base = time(&self.world);
        let t0 = t_base;
        // The camera renders outside the world's lock, from its own copy of the (fixed) arena.
        let arena = lock(&self.world).as_ref().map(|w| w.arena().clone());
        let mut camera = self
            .config
            .camera
            .clone()
            .zip(arena)
            .map(|(model, arena)| Camera {
                model,
                arena,
                next_t: t0,
                seq: 0,
            });
        let mut steps: u64 = 0;
        let mut errors_logged = false;
        while !self.stop.load(Ordering::SeqCst) {
            if self.paused.load(Ordering::SeqCst) {
                self.paused_ack.store(true, Ordering::SeqCst);
                std::thread::sleep(Duration::from_millis(5));
                base = Instant::now();
                t_base = time(&self.world);
                continue;
            }
            let mut guard = lock(&self.world);
            let Some(world) = guard.as_mut() else {
                break;
            };
            if self.config.seconds.is_some_and(|s| world.time() - t0 >= s) {
                break;
            }
            if let Some(c) = self.link.commands().latest() {
                world.set_command(c.twist(), c.received);
            }
            let frame = world.step();
            steps += 1;
            let mut record = None;
            let link = &mut self.link;
            let result = (|| -> Result<(), LinkError> {
                if steps.is_multiple_of(2) {
                    link.publish_odom(&world.odometry())?;
                }
                if let Some(f) = &frame {
                    link.publish_scan(f.seq, &f.scan)?;
                    let scan_published = Instant::now();
                    world.map_frame(f);
                    let mut delta_published = None;
                    if let Some(m) = world.mapper() {
                        link.publish_pose(f.scan.timestamp, f.scan.sensor_pose_in_map)?;
                        if link.publish_map(m.grid())?.is_some() {
                            delta_published = Some(Instant::now());
                        }
                    }
                    record = Some(PublishRecord {
                        seq: f.seq,
                        map_version: world.mapper().map_or(0, |m| m.grid().version()),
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
            let t = world.time();
            let shot = camera
                .as_ref()
                .filter(|c| t + 1e-9 >= c.next_t)
                .map(|_| (world.truth(), world.estimate(), world.robot_time()));
            {
                let mut s = lock(&self.status);
                s.sim_time = t;
                s.truth = world.truth();
                s.estimate = world.estimate();
                s.scans = world.scans();
                s.map_version = world.mapper().map_or(0, |m| m.grid().version());
                s.mode = world.pilot_mode();
                s.commanded = world.commanded();
                s.velocity = world.velocity();
                s.steps = steps;
                s.commands = self.link.commands().stats();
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
            drop(guard);
            if let (Some(cam), Some((truth, estimate, stamp))) = (camera.as_mut(), shot)
                && let Err(e) = cam.shoot(&mut self.link, &truth, &estimate, stamp, t)
                && !errors_logged
            {
                tracing::warn!(
                    "sim {}: camera: {e} (further errors are only counted)",
                    self.config.robot_id
                );
                errors_logged = true;
            }
            let due = base + Duration::from_secs_f64((t - t_base) / self.config.time_scale);
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        let mut s = lock(&self.status);
        s.link = self.link.stats();
        s.finished = true;
    }
}
