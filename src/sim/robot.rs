//! The simulated robot's body: kinematics with collision stops, pilots (route, wander), the laser
//! model, wheel odometry with slip in turns, a noisy compass, and the robot's own pose estimate.
//!
//! Ground truth (`truth`, arena frame) and the robot's estimate (`estimate`, its map frame) are kept
//! apart: the onboard mapper only ever sees the estimate, as on a real robot, so its map drifts.
//! Both frames coincide at the start pose.

use std::time::{Duration, Instant};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::arena::{Arena, GlassBehaviour};
use crate::link::protocol::SensorInfo;
pub use crate::mapping::geometry::Twist;
use crate::mapping::geometry::{Pose2, normalize_angle};
use crate::mapping::mapper::{Mapper, MapperConfig};
use crate::mapping::odometry::{OdometryConfig, OdometryFusion};
use crate::mapping::scan::{LaserScan, OdometryReading};
use crate::mapping::trajectory::Trajectory;

/// Robot footprint radius, metres (collision checks).
pub const ROBOT_RADIUS_M: f64 = 0.2;
/// Physics step, seconds of simulated time.
pub const PHYSICS_DT_S: f64 = 0.05;

/// A standard normal sample (Box–Muller; `rand` without `rand_distr`).
pub fn gauss(rng: &mut StdRng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The laser: by default a Hokuyo PB9-11 (91 beams over 162°, about 3 Hz, unreliable past 3 m).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorModel {
    /// Model name.
    pub model: String,
    /// Beams per scan.
    pub beams: u32,
    /// Field of view, radians, centred on the sensor heading.
    pub fov_rad: f64,
    /// Scans per second (simulated time).
    pub rate_hz: f64,
    /// Constant part of the range noise (σ, metres).
    pub noise_m: f64,
    /// Range-proportional part of the noise (σ per metre).
    pub noise_per_m: f64,
    /// Readings beyond this are unreliable.
    pub reliable_m: f64,
    /// Longest reading reported; "no return" reads as this.
    pub max_range_m: f64,
    /// Probability that a reading beyond `reliable_m` is garbage (uniform in `[reliable_m, max_range_m]`).
    pub unreliable_garbage_p: f64,
    /// Mounting pose on the robot.
    pub robot_from_sensor: Pose2,
}

impl SensorModel {
    /// The Hokuyo PB9-11 of the seed's robot.
    pub fn hokuyo_pb9_11() -> Self {
        Self {
            model: "Hokuyo PB9-11 (simulated)".into(),
            beams: 91,
            fov_rad: 162f64.to_radians(),
            rate_hz: 3.0,
            noise_m: 0.01,
            noise_per_m: 0.01,
            reliable_m: 3.0,
            max_range_m: 4.0,
            unreliable_garbage_p: 0.5,
            robot_from_sensor: Pose2::new(0.1, 0.0, 0.0),
        }
    }

    /// Angle of the first beam.
    pub fn angle_min(&self) -> f64 {
        -self.fov_rad / 2.0
    }

    /// Angle between beams.
    pub fn angle_increment(&self) -> f64 {
        if self.beams > 1 {
            self.fov_rad / f64::from(self.beams - 1)
        } else {
            0.0
        }
    }

    /// The sensor as announced in the robot's info.
    pub fn info(&self) -> SensorInfo {
        SensorInfo {
            model: self.model.clone(),
            beams: self.beams,
            angle_min: self.angle_min(),
            angle_increment: self.angle_increment(),
            max_range_m: self.max_range_m,
            reliable_range_m: self.reliable_m,
            rate_hz: self.rate_hz,
            robot_from_sensor: self.robot_from_sensor,
        }
    }

    /// One scan's ranges from the true sensor pose (arena frame) at time `t`.
    pub fn measure(
        &self,
        arena: &Arena,
        sensor_truth: &Pose2,
        t: f64,
        rng: &mut StdRng,
    ) -> Vec<f32> {
        let cast_range = self.max_range_m + 1.0;
        (0..self.beams)
            .map(|k| {
                let angle =
                    sensor_truth.theta + self.angle_min() + self.angle_increment() * f64::from(k);
                let hit = arena.cast(sensor_truth.x, sensor_truth.y, angle, cast_range, t);
                for &(d, g) in &hit.glass {
                    if let Some(GlassBehaviour::Spurious { probability }) =
                        arena.glass.get(g).map(|g| g.behaviour)
                        && rng.random::<f64>() < probability
                    {
                        return rng.random_range(0.1..d.max(0.1 + 1e-6)) as f32;
                    }
                }
                let Some(r) = hit.opaque else {
                    return self.max_range_m as f32;
                };
                let noisy = r + gauss(rng) * (self.noise_m + self.noise_per_m * r);
                let reading =
                    if r > self.reliable_m && rng.random::<f64>() < self.unreliable_garbage_p {
                        rng.random_range(self.reliable_m..self.max_range_m)
                    } else {
                        noisy
                    };
                reading.clamp(0.02, self.max_range_m) as f32
            })
            .collect()
    }
}

/// Wheel odometry and compass errors, and how the robot fuses them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OdometryModel {
    /// Relative σ of travelled distance.
    pub translation_noise: f64,
    /// Relative σ of turned angle.
    pub rotation_noise: f64,
    /// Systematic over-reading of turns (skid-steer slip), relative.
    pub turn_slip: f64,
    /// Compass σ, radians.
    pub compass_noise_rad: f64,
    /// The robot's wheel + compass fusion (heading corrected by the compass while turning).
    pub fusion: OdometryConfig,
}

impl Default for OdometryModel {
    fn default() -> Self {
        Self {
            translation_noise: 0.02,
            rotation_noise: 0.03,
            turn_slip: 0.06,
            compass_noise_rad: 2f64.to_radians(),
            fusion: OdometryConfig::default(),
        }
    }
}

/// What a pilot sees to decide the next command.
pub struct PilotView<'a> {
    /// The arena (a pilot may look ahead with rays).
    pub arena: &'a Arena,
    /// True robot pose (pilots drive on ground truth so that the route stays valid despite drift).
    pub truth: Pose2,
    /// Simulation time.
    pub t: f64,
    /// True when the last step's translation was stopped by an obstacle.
    pub blocked: bool,
    /// Cruise speed.
    pub speed: f64,
    /// The latest teleoperation set-point and how long ago it arrived (wall clock), if any ever did.
    pub command: Option<ManualCommand>,
}

/// A teleoperation set-point as a pilot sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ManualCommand {
    /// The set-point as received (not yet limited).
    pub twist: Twist,
    /// Time since it arrived, wall clock (commands arrive in wall time whatever the sim's time
    /// scale, so the dead-man rule is timed on the wall clock too).
    pub age: Duration,
}

/// Who drives.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum PilotMode {
    /// The route or wander pilot.
    #[default]
    Auto,
    /// Teleoperation set-points (cmd_vel).
    Manual,
}

impl PilotMode {
    /// "AUTO" / "MANUAL" for the UI.
    pub fn label(self) -> &'static str {
        match self {
            PilotMode::Auto => "AUTO",
            PilotMode::Manual => "MANUAL",
        }
    }
}

/// Decides velocity commands: route and wander pilots, and [`TeleopPilot`] around them.
pub trait Pilot: Send {
    /// The command for the next physics step.
    fn command(&mut self, view: &PilotView<'_>, rng: &mut StdRng) -> Twist;

    /// Who drives right now.
    fn mode(&self) -> PilotMode {
        PilotMode::Auto
    }
}

/// The robot's own teleoperation limits (it does not trust the station's).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ManualLimits {
    /// Largest forward/backward speed, m/s; faster set-points are clamped.
    pub max_linear: f64,
    /// Largest turn rate, rad/s; clamped likewise.
    pub max_angular: f64,
    /// Dead-man timeout: with no set-point newer than this, the robot stands still.
    pub deadman: Duration,
    /// Hand back to the autonomous pilot after this long without a set-point; `None` (default):
    /// once driven by hand, the robot stays manual until restarted, so an operator who let go is
    /// never surprised by the robot driving off on its own.
    pub back_to_auto_after: Option<Duration>,
}

impl Default for ManualLimits {
    fn default() -> Self {
        Self {
            max_linear: 0.5,
            max_angular: 1.0,
            deadman: Duration::from_millis(500),
            back_to_auto_after: None,
        }
    }
}

impl ManualLimits {
    /// The set-point within the limits (non-finite components become zero).
    pub fn clamp(&self, t: Twist) -> Twist {
        let c = |v: f64, m: f64| if v.is_finite() { v.clamp(-m, m) } else { 0.0 };
        Twist {
            linear: c(t.linear, self.max_linear),
            angular: c(t.angular, self.max_angular),
        }
    }
}

/// Teleoperation around an autonomous pilot: the autonomous pilot drives until the first
/// set-point arrives; from then on the robot follows set-points, clamped to [`ManualLimits`], and
/// stands still when the latest is older than the dead-man timeout (no commands, or the link is
/// gone). See [`ManualLimits::back_to_auto_after`].
pub struct TeleopPilot {
    auto: Box<dyn Pilot>,
    limits: ManualLimits,
    manual: bool,
}

impl TeleopPilot {
    /// Wraps `auto`.
    pub fn new(auto: Box<dyn Pilot>, limits: ManualLimits) -> Self {
        Self {
            auto,
            limits,
            manual: false,
        }
    }
}

impl Pilot for TeleopPilot {
    fn command(&mut self, view: &PilotView<'_>, rng: &mut StdRng) -> Twist {
        if let Some(c) = view.command {
            if !self.manual {
                if self.limits.back_to_auto_after.is_some_and(|d| c.age > d) {
                    // An old command, already handed back: stay autonomous.
                } else {
                    tracing::info!("sim: teleoperation set-point received, MANUAL");
                    self.manual = true;
                }
            } else if self.limits.back_to_auto_after.is_some_and(|d| c.age > d) {
                tracing::info!("sim: no set-point for {:?}, back to AUTO", c.age);
                self.manual = false;
            }
        }
        if !self.manual {
            return self.auto.command(view, rng);
        }
        match view.command {
            Some(c) if c.age <= self.limits.deadman => self.limits.clamp(c.twist),
            _ => Twist::default(),
        }
    }

    fn mode(&self) -> PilotMode {
        if self.manual {
            PilotMode::Manual
        } else {
            PilotMode::Auto
        }
    }
}

/// Largest turn rate, rad/s.
pub const MAX_TURN_RATE: f64 = 0.9;

/// Follows the arena's waypoint route in a loop.
#[derive(Clone, Debug)]
pub struct RoutePilot {
    route: Vec<[f64; 2]>,
    next: usize,
    blocked_s: f64,
    /// Waypoints reached so far.
    pub reached: u64,
}

impl RoutePilot {
    /// A pilot for `route` (an empty route makes the robot stand still).
    pub fn new(route: Vec<[f64; 2]>) -> Self {
        Self {
            route,
            next: 0,
            blocked_s: 0.0,
            reached: 0,
        }
    }
}

impl Pilot for RoutePilot {
    fn command(&mut self, view: &PilotView<'_>, _rng: &mut StdRng) -> Twist {
        let n = self.route.len();
        let Some(mut target) = self.route.get(self.next % n.max(1)).copied() else {
            return Twist::default();
        };
        let p = view.truth;
        if (target[0] - p.x).hypot(target[1] - p.y) < 0.15 {
            self.next = (self.next + 1) % n;
            self.reached += 1;
            self.blocked_s = 0.0;
            target = self.route.get(self.next).copied().unwrap_or(target);
        }
        if view.blocked {
            // Waits at a closed door; gives the waypoint up if it stays blocked a long time.
            self.blocked_s += super::robot::PHYSICS_DT_S;
            if self.blocked_s > 40.0 {
                tracing::warn!(
                    "sim: route blocked for 40 s, skipping waypoint {}",
                    self.next
                );
                self.next = (self.next + 1) % n;
                self.blocked_s = 0.0;
            }
        } else {
            self.blocked_s = 0.0;
        }
        let err = normalize_angle((target[1] - p.y).atan2(target[0] - p.x) - p.theta);
        if err.abs() > 0.35 {
            Twist {
                linear: 0.0,
                angular: MAX_TURN_RATE.copysign(err),
            }
        } else {
            Twist {
                linear: view.speed,
                angular: (2.0 * err).clamp(-MAX_TURN_RATE, MAX_TURN_RATE),
            }
        }
    }
}

/// Drives straight and turns away from obstacles in a random direction.
#[derive(Clone, Debug, Default)]
pub struct WanderPilot {
    turning: Option<f64>,
    turned_s: f64,
}

impl WanderPilot {
    fn front_clearance(view: &PilotView<'_>) -> f64 {
        let p = view.truth;
        (-3..=3)
            .map(|k| {
                let a = p.theta + f64::from(k) * 10f64.to_radians();
                view.arena
                    .cast(p.x, p.y, a, 5.0, view.t)
                    .opaque
                    .unwrap_or(5.0)
            })
            .fold(f64::INFINITY, f64::min)
    }
}

impl Pilot for WanderPilot {
    fn command(&mut self, view: &PilotView<'_>, rng: &mut StdRng) -> Twist {
        let clear = Self::front_clearance(view);
        match self.turning {
            Some(dir) => {
                self.turned_s += PHYSICS_DT_S;
                if clear > 0.9 && self.turned_s > 0.5 {
                    self.turning = None;
                }
                Twist {
                    linear: 0.0,
                    angular: dir * MAX_TURN_RATE,
                }
            }
            None => {
                if clear < 0.6 || view.blocked {
                    self.turning = Some(if rng.random::<bool>() { 1.0 } else { -1.0 });
                    self.turned_s = 0.0;
                    return Twist::default();
                }
                Twist {
                    linear: view.speed,
                    angular: 0.2 * gauss(rng),
                }
            }
        }
    }
}

/// Which pilot a sim uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum PilotKind {
    /// The arena's waypoint route (wander if the arena has none).
    #[default]
    Route,
    /// Random wandering.
    Wander,
    /// Stand still until teleoperated (demos of the camera, tests).
    Still,
}

/// Stands still: the robot waits for the operator.
#[derive(Clone, Copy, Debug, Default)]
pub struct StillPilot;

impl Pilot for StillPilot {
    fn command(&mut self, _view: &PilotView<'_>, _rng: &mut StdRng) -> Twist {
        Twist::default()
    }
}

/// One sensor frame: what the robot measured and estimated at a scan instant.
#[derive(Clone, Debug)]
pub struct SensorFrame {
    /// Scan counter.
    pub seq: u64,
    /// The scan, at the estimated sensor pose.
    pub scan: LaserScan,
    /// True sensor pose (arena frame) for comparisons.
    pub sensor_truth: Pose2,
}

/// Settings of a simulated world.
#[derive(Clone, Debug)]
pub struct WorldParams {
    /// Cruise speed, m/s.
    pub speed: f64,
    /// RNG seed.
    pub seed: u64,
    /// Pilot.
    pub pilot: PilotKind,
    /// Onboard mapper; `None` = scans only.
    pub mapper: Option<MapperConfig>,
    /// Laser.
    pub sensor: SensorModel,
    /// Odometry and compass errors.
    pub odometry: OdometryModel,
    /// Unix time of simulation time 0 (the robot's clock).
    pub clock_origin_unix: f64,
    /// Teleoperation limits and dead-man timeout.
    pub manual: ManualLimits,
}

/// The simulated robot and its world: everything needed to pause and resume it.
pub struct SimWorld {
    arena: Arena,
    params: WorldParams,
    rng: StdRng,
    pilot: Box<dyn Pilot>,
    t: f64,
    next_scan_t: f64,
    scan_seq: u64,
    truth: Pose2,
    estimate: Pose2,
    odom_pose: Pose2,
    last_twist: Twist,
    commanded: Twist,
    command: Option<(Twist, Instant)>,
    last_compass: f64,
    fusion: OdometryFusion,
    blocked: bool,
    blocked_steps: u64,
    travelled_m: f64,
    mapper: Option<Mapper>,
    path: Trajectory,
}

impl std::fmt::Debug for SimWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimWorld")
            .field("t", &self.t)
            .field("truth", &self.truth)
            .field("estimate", &self.estimate)
            .finish_non_exhaustive()
    }
}

impl SimWorld {
    /// A robot at the arena's start pose.
    pub fn new(
        arena: Arena,
        params: WorldParams,
    ) -> Result<Self, crate::mapping::mapper::ConfigError> {
        let mapper = params.mapper.map(Mapper::new).transpose()?;
        let pilot: Box<dyn Pilot> = match params.pilot {
            PilotKind::Route if !arena.route.is_empty() => {
                Box::new(RoutePilot::new(arena.route.clone()))
            }
            PilotKind::Still => Box::new(StillPilot),
            _ => Box::new(WanderPilot::default()),
        };
        let pilot: Box<dyn Pilot> = Box::new(TeleopPilot::new(pilot, params.manual));
        let start = arena.start;
        let mut fusion = OdometryFusion::new(params.odometry.fusion.clone());
        // A non-finite start was refused when the arena was validated.
        if let Err(e) = fusion.reset(start) {
            tracing::warn!("sim: start pose refused by the odometry fusion: {e}");
        }
        Ok(Self {
            rng: StdRng::seed_from_u64(params.seed),
            arena,
            params,
            pilot,
            t: 0.0,
            next_scan_t: 0.0,
            scan_seq: 0,
            truth: start,
            estimate: start,
            odom_pose: start,
            last_twist: Twist::default(),
            commanded: Twist::default(),
            command: None,
            last_compass: start.theta,
            fusion,
            blocked: false,
            blocked_steps: 0,
            travelled_m: 0.0,
            mapper,
            path: Trajectory::new(),
        })
    }

    /// The latest teleoperation set-point and its arrival time (the sim thread copies it from the
    /// link before every step).
    pub fn set_command(&mut self, twist: Twist, received: Instant) {
        self.command = Some((twist, received));
    }

    /// AUTO until the first set-point, then MANUAL (see [`TeleopPilot`]).
    pub fn pilot_mode(&self) -> PilotMode {
        self.pilot.mode()
    }

    /// What the pilot asked for in the last step (after the robot's limits and dead-man rule).
    pub fn commanded(&self) -> Twist {
        self.commanded
    }

    /// The motion of the last step (zero translation when an obstacle stopped it).
    pub fn velocity(&self) -> Twist {
        self.last_twist
    }

    /// Simulation time, seconds.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// The arena.
    pub fn arena(&self) -> &Arena {
        &self.arena
    }

    /// The settings.
    pub fn params(&self) -> &WorldParams {
        &self.params
    }

    /// True robot pose (arena frame).
    pub fn truth(&self) -> Pose2 {
        self.truth
    }

    /// The robot's own pose estimate (its map frame).
    pub fn estimate(&self) -> Pose2 {
        self.estimate
    }

    /// The onboard mapper, if the robot maps.
    pub fn mapper(&self) -> Option<&Mapper> {
        self.mapper.as_ref()
    }

    /// The estimated sensor path.
    pub fn path(&self) -> &Trajectory {
        &self.path
    }

    /// Physics steps whose translation an obstacle stopped.
    pub fn blocked_steps(&self) -> u64 {
        self.blocked_steps
    }

    /// Distance driven (ground truth), metres.
    pub fn travelled_m(&self) -> f64 {
        self.travelled_m
    }

    /// Scans taken so far.
    pub fn scans(&self) -> u64 {
        self.scan_seq
    }

    /// The robot's clock at simulation time `t`.
    pub fn robot_time(&self) -> f64 {
        self.params.clock_origin_unix + self.t
    }

    /// The latest odometry reading (raw wheel pose, velocities, compass).
    pub fn odometry(&self) -> OdometryReading {
        OdometryReading {
            timestamp: self.robot_time(),
            pose: self.odom_pose,
            linear_velocity: Some(self.last_twist.linear),
            angular_velocity: Some(self.last_twist.angular),
            compass_heading: Some(self.last_compass),
        }
    }

    /// Advances one physics step; returns a sensor frame when a scan is due.
    pub fn step(&mut self) -> Option<SensorFrame> {
        let dt = PHYSICS_DT_S;
        let view = PilotView {
            arena: &self.arena,
            truth: self.truth,
            t: self.t,
            blocked: self.blocked,
            speed: self.params.speed,
            command: self.command.map(|(twist, at)| ManualCommand {
                twist,
                age: at.elapsed(),
            }),
        };
        let cmd = self.pilot.command(&view, &mut self.rng);
        self.commanded = cmd;
        let dtheta = cmd.angular * dt;
        let mut ds = cmd.linear * dt;
        let mid = self.truth.theta + dtheta / 2.0;
        let (nx, ny) = (self.truth.x + ds * mid.cos(), self.truth.y + ds * mid.sin());
        let t_next = self.t + dt;
        let before = self.arena.clearance(self.truth.x, self.truth.y, t_next);
        let after = self.arena.clearance(nx, ny, t_next);
        // Stop a move that would bring the robot into contact, unless it moves away from contact
        // (a door may close on it).
        self.blocked = ds != 0.0 && after < ROBOT_RADIUS_M && after <= before;
        if self.blocked {
            ds = 0.0;
            self.blocked_steps += 1;
        } else {
            self.truth.x = nx;
            self.truth.y = ny;
            self.travelled_m += ds.abs();
        }
        self.truth.theta = normalize_angle(self.truth.theta + dtheta);
        self.last_twist = Twist {
            linear: ds / dt,
            angular: cmd.angular,
        };

        // Wheel odometry: noisy, and turns over-read (slip).
        let m = &self.params.odometry;
        let ds_m = ds * (1.0 + m.translation_noise * gauss(&mut self.rng));
        let dth_m = dtheta * (1.0 + m.turn_slip + m.rotation_noise * gauss(&mut self.rng));
        let omid = self.odom_pose.theta + dth_m / 2.0;
        self.odom_pose = Pose2::new(
            self.odom_pose.x + ds_m * omid.cos(),
            self.odom_pose.y + ds_m * omid.sin(),
            normalize_angle(self.odom_pose.theta + dth_m),
        );
        // The estimate: the robot's own odometry + compass fusion (`crate::mapping::odometry`).
        self.last_compass =
            normalize_angle(self.truth.theta + m.compass_noise_rad * gauss(&mut self.rng));
        if let Err(e) = self
            .fusion
            .update_twist(dt, ds_m / dt, dth_m / dt, Some(self.last_compass))
        {
            tracing::debug!("sim odometry update refused: {e}");
        }
        self.estimate = self.fusion.pose();
        self.t = t_next;

        if self.t + 1e-9 < self.next_scan_t {
            return None;
        }
        self.next_scan_t += 1.0 / self.params.sensor.rate_hz;
        let sensor_truth = self.truth.compose(&self.params.sensor.robot_from_sensor);
        let ranges = self
            .params
            .sensor
            .measure(&self.arena, &sensor_truth, self.t, &mut self.rng);
        let s = &self.params.sensor;
        let scan = LaserScan {
            timestamp: self.robot_time(),
            angle_min: s.angle_min(),
            angle_increment: s.angle_increment(),
            ranges,
            sensor_pose_in_map: self.estimate.compose(&s.robot_from_sensor),
            odom_pose: Some(self.odom_pose),
        };
        let seq = self.scan_seq;
        self.scan_seq += 1;
        Some(SensorFrame {
            seq,
            scan,
            sensor_truth,
        })
    }

    /// Feeds a frame to the onboard mapper (if any) and the path.
    pub fn map_frame(&mut self, frame: &SensorFrame) {
        if let Some(m) = &mut self.mapper {
            m.insert_scan(&frame.scan);
        }
        self.path
            .push(frame.scan.timestamp, frame.scan.sensor_pose_in_map);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world(pilot: PilotKind, seed: u64) -> SimWorld {
        SimWorld::new(
            Arena::yellow(),
            WorldParams {
                speed: 0.3,
                seed,
                pilot,
                mapper: Some(MapperConfig::default()),
                sensor: SensorModel::hokuyo_pb9_11(),
                odometry: OdometryModel::default(),
                clock_origin_unix: 0.0,
                manual: ManualLimits::default(),
            },
        )
        .unwrap()
    }

    fn drive(w: &mut SimWorld, linear: f64, angular: f64, seconds: f64) {
        let until = w.time() + seconds;
        while w.time() < until {
            w.set_command(Twist { linear, angular }, Instant::now());
            w.step();
        }
    }

    #[test]
    fn teleop_takes_over_clamps_and_stops_on_the_dead_man_rule() {
        let mut w = world(PilotKind::Route, 3);
        for _ in 0..20 {
            w.step();
        }
        assert_eq!(w.pilot_mode(), PilotMode::Auto);
        // Far beyond the limits: clamped to 0.5 m/s and 1 rad/s.
        drive(&mut w, 3.0, -4.0, 0.5);
        assert_eq!(w.pilot_mode(), PilotMode::Manual);
        assert_eq!(
            w.commanded(),
            Twist {
                linear: 0.5,
                angular: -1.0
            }
        );
        // A set-point older than the dead-man timeout: the robot stands still, and stays manual.
        let old = Instant::now()
            .checked_sub(Duration::from_millis(600))
            .unwrap();
        w.set_command(
            Twist {
                linear: 0.4,
                angular: 0.0,
            },
            old,
        );
        let before = w.truth();
        for _ in 0..40 {
            w.step();
        }
        assert_eq!(w.commanded(), Twist::default());
        assert_eq!(w.truth(), before);
        assert_eq!(w.pilot_mode(), PilotMode::Manual);
    }

    #[test]
    fn a_teleoperated_robot_cannot_drive_into_a_wall() {
        let arena = Arena::from_json(
            r#"{"format":"rescue-station-arena","version":1,"walls":[[1,-5,1,5]],
                "start":{"x":0,"y":0,"theta":0}}"#,
            "t",
        )
        .unwrap();
        let mut w = SimWorld::new(
            arena,
            WorldParams {
                speed: 0.3,
                seed: 1,
                pilot: PilotKind::Wander,
                mapper: None,
                sensor: SensorModel::hokuyo_pb9_11(),
                odometry: OdometryModel::default(),
                clock_origin_unix: 0.0,
                manual: ManualLimits::default(),
            },
        )
        .unwrap();
        // Full speed at the wall 1 m ahead for 10 s: it stops short of it.
        drive(&mut w, 0.5, 0.0, 10.0);
        let t = w.truth();
        assert!(w.blocked_steps() > 100, "{} blocked", w.blocked_steps());
        assert!(t.x < 1.0 - ROBOT_RADIUS_M + 0.05, "at {t:?}");
        assert!(w.arena().clearance(t.x, t.y, w.time()) > ROBOT_RADIUS_M * 0.9);
        assert_eq!(w.velocity().linear, 0.0);
        // Backing away works.
        drive(&mut w, -0.5, 0.0, 1.0);
        assert!(w.truth().x < t.x - 0.3);
    }

    #[test]
    fn the_route_loops_the_arena_without_touching_walls() {
        let mut w = world(PilotKind::Route, 1);
        let mut min_clear = f64::INFINITY;
        let mut scans = 0;
        // 5 simulated minutes: more than one loop of the route.
        while w.time() < 300.0 {
            if let Some(f) = w.step() {
                scans += 1;
                assert_eq!(f.scan.ranges.len(), 91);
                w.map_frame(&f);
            }
            let t = w.truth();
            min_clear = min_clear.min(w.arena().clearance(t.x, t.y, w.time()));
        }
        assert!(
            min_clear > ROBOT_RADIUS_M * 0.9,
            "came within {min_clear} m of a wall"
        );
        assert!(
            (899..=901).contains(&scans),
            "{scans} scans in 300 s at 3 Hz"
        );
        assert!(w.travelled_m() > 50.0, "only {} m driven", w.travelled_m());
        // The estimate drifts, but stays in the arena's neighbourhood.
        let (t, e) = (w.truth(), w.estimate());
        let drift = (t.x - e.x).hypot(t.y - e.y);
        assert!(drift > 0.0 && drift < 3.0, "drift {drift} m");
        let census = w.mapper().unwrap().grid().census();
        assert!(census.occupied > 100 && census.free > 500, "{census:?}");
    }

    #[test]
    fn wandering_never_enters_walls() {
        let mut w = world(PilotKind::Wander, 7);
        while w.time() < 120.0 {
            w.step();
            let t = w.truth();
            assert!(
                w.arena().clearance(t.x, t.y, w.time()) > ROBOT_RADIUS_M * 0.9,
                "at {t:?}"
            );
        }
        assert!(w.travelled_m() > 5.0);
    }

    #[test]
    fn the_laser_sees_walls_within_noise_and_glass_as_configured() {
        let arena = Arena::from_json(
            r#"{"format":"rescue-station-arena","version":1,"walls":[[2,-5,2,5]],
                "glass":[{"segment":[1,-5,1,5],"behaviour":{"spurious":{"probability":1.0}}}],
                "start":{"x":0,"y":0,"theta":0}}"#,
            "t",
        )
        .unwrap();
        let s = SensorModel::hokuyo_pb9_11();
        let mut rng = StdRng::seed_from_u64(3);
        let r = s.measure(&arena, &Pose2::default(), 0.0, &mut rng);
        assert_eq!(r.len(), 91);
        // Every beam that meets the panel within the cast range reads shorter than the panel.
        let mut short = 0;
        for (k, &v) in r.iter().enumerate() {
            let to_glass = 1.0 / (s.angle_min() + s.angle_increment() * k as f64).cos();
            if to_glass < s.max_range_m {
                assert!(
                    v > 0.0 && f64::from(v) <= to_glass + 1e-6,
                    "beam {k}: {v} vs glass at {to_glass}"
                );
                short += 1;
            }
        }
        assert!(short > 80);
        let mut clear = arena.clone();
        clear.glass.clear();
        let r = s.measure(&clear, &Pose2::default(), 0.0, &mut rng);
        let mid = r[45];
        assert!((f64::from(mid) - 2.0).abs() < 0.1, "centre beam {mid}");
        // Side beams meet the wall beyond 3 m: reported, but clamped to the sensor's maximum.
        assert!(r.iter().all(|&v| f64::from(v) <= s.max_range_m));
    }
}
