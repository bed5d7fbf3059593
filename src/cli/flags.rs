//! The flag and argument types the subcommands share (clap derive): mapper numbers, output files,
//! link endpoints, ROS 2 topic names, and the arguments of `map` and `record`, which several
//! subcommand files read. Kept in one place so the subcommands depend on it, not on each other.

use std::path::PathBuf;

use clap::Args;

use crate::link::Endpoints;
use crate::mapping::mapper::MapperConfig;
use crate::mapping::scanmatch::PoseCorrection;
use crate::ros2::keys::{KeyFormat, Naming};
use crate::ros2::{Ros2Config, TopicNames};

/// The mapper's numbers as flags (defaults are the seed's).
#[derive(Debug, Clone, Args)]
pub struct MapperFlags {
    /// Cell size in metres.
    #[arg(long, default_value_t = 0.25, allow_negative_numbers = true)]
    pub resolution: f64,
    /// Readings at or beyond this range (m) are discarded.
    #[arg(long, default_value_t = 3.0, allow_negative_numbers = true)]
    pub reliable: f64,
    /// Largest belief (fully occupied).
    #[arg(long, default_value_t = 250, allow_negative_numbers = true)]
    pub max_belief: i16,
    /// Smallest belief (fully free).
    #[arg(long, default_value_t = -250, allow_negative_numbers = true)]
    pub min_belief: i16,
    /// Added to the cell where a beam ends.
    #[arg(long, default_value_t = 10, allow_negative_numbers = true)]
    pub increment: i16,
    /// Subtracted from every cell a beam crosses.
    #[arg(long, default_value_t = 10, allow_negative_numbers = true)]
    pub decrement: i16,
}

impl MapperFlags {
    /// The config these flags describe.
    pub fn config(&self) -> MapperConfig {
        MapperConfig {
            max_belief: self.max_belief,
            min_belief: self.min_belief,
            increment: self.increment,
            decrement: self.decrement,
            reliable_distance: self.reliable,
            resolution: self.resolution,
        }
    }
}

/// Output files shared by the commands that produce a map.
#[derive(Debug, Clone, Args, Default)]
pub struct MapOutputs {
    /// Write the annotated map page as PNG (seed colours, 1 m grid, path, entry, legend, scale bar).
    #[arg(long, value_name = "OUT.png")]
    pub png: Option<PathBuf>,
    /// Pixels per cell in the PNG and GeoTIFF (defaults: about 20 and 60 pixels per metre).
    #[arg(long, value_name = "N")]
    pub pixels_per_cell: Option<u32>,
    /// Write a nav2 map_server map: OUT.yaml + OUT.pgm.
    #[arg(long, value_name = "OUT.yaml")]
    pub map_yaml: Option<PathBuf>,
    /// Write run statistics as JSON.
    #[arg(long, value_name = "OUT.json")]
    pub stats_json: Option<PathBuf>,
    /// The rescue-team exports (PDF, GeoTIFF, victims CSV, paper, north).
    #[command(flatten)]
    pub export: ExportFlags,
    /// Write the session this run built (map layer, path, coverage, mission) as a session file, to
    /// annotate and export without the window (`rescue-station export`).
    #[arg(long, value_name = "OUT.json")]
    pub session_out: Option<PathBuf>,
    /// Mission details for the exports and the session: the incident's id.
    #[arg(long, value_name = "ID")]
    pub incident_id: Option<String>,
    /// Mission details: the mission's name (default "Map of LOG").
    #[arg(long, value_name = "NAME")]
    pub mission_name: Option<String>,
    /// Mission details: the operator who prepared the map.
    #[arg(long, value_name = "NAME")]
    pub operator: Option<String>,
}

/// Export outputs shared by `map` and `export` (besides `--png`, `--pixels-per-cell`, `--map-yaml`).
#[derive(Debug, Clone, Args)]
pub struct ExportFlags {
    /// Write the PDF briefing: map page at a stated scale, then victim and feature tables.
    #[arg(long, value_name = "OUT.pdf")]
    pub pdf: Option<PathBuf>,
    /// Write the RoboCup Rescue GeoTIFF (+ .tfw world file and _victims.csv beside it); OUT may be
    /// an existing directory, then the file is named <competition>_<team>_<mission>.tif.
    #[arg(long, value_name = "OUT.tif")]
    pub geotiff: Option<PathBuf>,
    /// Write the victims CSV in the RoboCup Rescue league layout.
    #[arg(long, value_name = "OUT.csv")]
    pub victims_csv: Option<PathBuf>,
    /// Paper size of the PDF: a4 or letter.
    #[arg(long, value_name = "a4|letter", default_value = "a4")]
    pub paper: crate::export::Paper,
    /// Direction of north in the map frame, degrees counter-clockwise from the map's +x axis, when
    /// a compass reference is known (the exports then draw a north arrow).
    #[arg(long, value_name = "DEG", allow_negative_numbers = true)]
    pub north_deg: Option<f64>,
    /// Write the route to each victim as CSV: `victim,reachable,length_m`.
    #[arg(long, value_name = "OUT.csv")]
    pub routes_csv: Option<PathBuf>,
    /// Routes keep at least this distance (m) from occupied cells (Euclidean, cell centres).
    #[arg(long, value_name = "M", default_value_t = crate::mapping::routes::DEFAULT_CLEARANCE_M, allow_negative_numbers = true)]
    pub route_clearance: f64,
    /// Add the searched-area page to the PDF: each metre square coloured by how long ago a beam
    /// last touched it.
    #[arg(long)]
    pub coverage_page: bool,
}

impl Default for ExportFlags {
    fn default() -> Self {
        Self {
            pdf: None,
            geotiff: None,
            victims_csv: None,
            paper: crate::export::Paper::default(),
            north_deg: None,
            routes_csv: None,
            route_clearance: crate::mapping::routes::DEFAULT_CLEARANCE_M,
            coverage_page: false,
        }
    }
}

impl ExportFlags {
    /// The route planner settings these flags give.
    pub fn route_config(&self) -> crate::mapping::routes::RouteConfig {
        crate::mapping::routes::RouteConfig {
            clearance_m: self.route_clearance,
            ..crate::mapping::routes::RouteConfig::default()
        }
    }
}

impl MapOutputs {
    /// The export targets these flags request.
    pub fn targets(&self) -> crate::export::ExportTargets {
        crate::export::ExportTargets {
            pdf: self.export.pdf.clone(),
            png: self.png.clone(),
            geotiff: self.export.geotiff.clone(),
            map_yaml: self.map_yaml.clone(),
            victims_csv: self.export.victims_csv.clone(),
            paper: self.export.paper,
            pixels_per_cell: self.pixels_per_cell,
            routes_csv: self.export.routes_csv.clone(),
            coverage_page: self.export.coverage_page,
        }
    }
}

/// Where the Zenoh session connects and listens.
#[derive(Debug, Clone, Args, Default)]
pub struct LinkFlags {
    /// Zenoh endpoint to connect to, e.g. `tcp/192.168.1.20:7447` (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Zenoh endpoint to listen on, e.g. `tcp/0.0.0.0:7447` (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Zenoh config file (JSON5) to start from: TLS, user/password, access control.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Mission keys: mutual TLS and access control.
    #[command(flatten)]
    pub keys: super::keys_cmd::KeysFlags,
}

impl LinkFlags {
    /// True when any endpoint or config file is given.
    pub fn is_set(&self) -> bool {
        !(self.connect.is_empty() && self.listen.is_empty() && self.zenoh_config.is_none())
    }

    /// The endpoints, without mission keys (ROS 2 sessions: `--keys` is refused there).
    pub fn endpoints(&self) -> Endpoints {
        Endpoints {
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            config_file: self.zenoh_config.clone(),
            keys: None,
        }
    }

    /// The endpoints of a station (`map --connect`, `record`), with its mission keys.
    pub fn station_endpoints(&self) -> anyhow::Result<Endpoints> {
        Ok(self.endpoints().with_keys(self.keys.station()?))
    }

    /// Refuses `--keys` where it does not apply (ROS 2 robots, log files).
    pub fn refuse_keys(&self, why: &str) -> anyhow::Result<()> {
        if self.keys.keys.is_some() {
            anyhow::bail!("--keys secures the Rescue Station link; {why}");
        }
        Ok(())
    }
}

/// Which robot, and how its topics are named.
#[derive(Debug, Clone, Args)]
pub struct Ros2Flags {
    /// The robot runs ROS 2 (rmw_zenoh, or DDS behind zenoh-bridge-ros2dds with --bridge).
    #[arg(long)]
    pub ros2: bool,
    /// The robot is a DDS robot behind zenoh-bridge-ros2dds (keys are bare topic names).
    #[arg(long)]
    pub bridge: bool,
    /// ROS domain id (rmw_zenoh keys start with it).
    #[arg(long, default_value_t = 0)]
    pub domain: u32,
    /// Robot namespace: relative topic names resolve under it (`/robot1` → `/robot1/scan`).
    #[arg(long, default_value = "")]
    pub namespace: String,
    /// LaserScan topic.
    #[arg(long, default_value = "scan")]
    pub scan_topic: String,
    /// Odometry topic.
    #[arg(long, default_value = "odom")]
    pub odom_topic: String,
    /// TF topic (give `/tf` for a global tree under a namespaced robot).
    #[arg(long, default_value = "tf")]
    pub tf_topic: String,
    /// Static TF topic.
    #[arg(long, default_value = "tf_static")]
    pub tf_static_topic: String,
    /// OccupancyGrid topic.
    #[arg(long, default_value = "map")]
    pub map_topic: String,
    /// OccupancyGridUpdate topic.
    #[arg(long, default_value = "map_updates")]
    pub map_updates_topic: String,
    /// nav_msgs/Path topic.
    #[arg(long, default_value = "path")]
    pub path_topic: String,
    /// sensor_msgs/CompressedImage topic of the operator's camera (JPEG or PNG).
    #[arg(long, default_value = crate::ros2::state::DEFAULT_CAMERA_TOPIC)]
    pub camera_topic: String,
    /// Frame the fallback map is built in.
    #[arg(long, default_value = "odom")]
    pub fixed_frame: String,
}

impl Ros2Flags {
    /// The source configuration these flags describe.
    pub fn config(&self, mapper: MapperConfig) -> Ros2Config {
        Ros2Config {
            naming: Naming {
                format: if self.bridge {
                    KeyFormat::Bridge
                } else {
                    KeyFormat::RmwZenoh
                },
                domain: self.domain,
            },
            namespace: self.namespace.clone(),
            topics: TopicNames {
                scan: self.scan_topic.clone(),
                odom: self.odom_topic.clone(),
                tf: self.tf_topic.clone(),
                tf_static: self.tf_static_topic.clone(),
                map: self.map_topic.clone(),
                map_updates: self.map_updates_topic.clone(),
                path: self.path_topic.clone(),
                camera: self.camera_topic.clone(),
            },
            fixed_frame: self.fixed_frame.clone(),
            mapper,
            ..Ros2Config::default()
        }
    }
}

/// Arguments of `map`.
#[derive(Debug, Args)]
pub struct MapArgs {
    /// The log to map: Carmen `.clf`/`.log` (optionally gzipped), DP-SLAM, or a link recording
    /// (`.mcap`, re-mapped from its scans). Omit it to map from the live link (`--connect`).
    #[arg(value_name = "LOG", required_unless_present_any = ["connect", "listen"])]
    pub log: Option<PathBuf>,
    /// Live link: where to connect / listen (instead of LOG).
    #[command(flatten)]
    pub link: LinkFlags,
    /// Live link or recording: the robot to map (default: the first one heard).
    #[arg(long, value_name = "ID")]
    pub robot: Option<String>,
    /// Live link: stop after this many seconds (default: at Ctrl+C).
    #[arg(long, value_name = "N")]
    pub seconds: Option<f64>,
    /// Live link: write the station's fallback map of the robot's scans instead of its own map.
    #[arg(long)]
    pub fallback: bool,
    /// Live ROS 2 robot (`--ros2`): which robot and how its topics are named.
    #[command(flatten)]
    pub ros2: Ros2Flags,
    /// Live ROS 2: save the robot's own /map (nav2 YAML via --map-yaml) instead of the fallback map.
    #[arg(long, requires = "ros2")]
    pub robot_map: bool,
    /// Skip malformed lines (counted and reported) instead of stopping at the first one.
    #[arg(long)]
    pub skip_malformed: bool,
    /// Mapper numbers.
    #[command(flatten)]
    pub mapper: MapperFlags,
    /// Output files.
    #[command(flatten)]
    pub outputs: MapOutputs,
    /// Pose correction: `none` (odometry as logged, the seed's mapper), `scan-match` (each scan
    /// aligned to the map built so far before it is inserted) or `graph` (matches that can be
    /// refused, fused with the odometry, behind a pose graph with loop closures). Every mode works
    /// on logs and recordings, and live: on a native link with `--fallback`, and for `--ros2`.
    #[arg(long, value_name = "MODE", default_value_t = PoseCorrection::None)]
    pub pose_correction: PoseCorrection,
    /// Scan matcher settings as JSON (fields of `ScanMatchConfig`; missing fields keep their defaults).
    #[arg(long, value_name = "FILE.json")]
    pub scan_match_config: Option<PathBuf>,
    /// Write the trajectory the scans were inserted at: `timestamp x y theta` per scan (`graph`:
    /// the optimised one). Live, the fallback map's poses (with a correction, the corrected ones;
    /// on a native link without one, the robot's path).
    #[arg(long, value_name = "FILE")]
    pub poses_out: Option<PathBuf>,
    /// Write the same trajectory in the TUM format (`t x y z qx qy qz qw`).
    #[arg(long, value_name = "FILE")]
    pub trajectory_tum: Option<PathBuf>,
    /// `graph`: write how far each pose may be off as the optimised pose graph believes it,
    /// relative to the start: `timestamp sigma_position_m sigma_heading_deg` per scan (one
    /// standard deviation; the position's along the direction it is least sure of).
    #[arg(long, value_name = "FILE")]
    pub pose_sigmas_out: Option<PathBuf>,
}

/// Arguments of `record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Where to connect / listen (one is required).
    #[command(flatten)]
    pub link: LinkFlags,
    /// The MCAP file to write.
    #[arg(long, value_name = "FILE.mcap")]
    pub out: PathBuf,
    /// Stop after this many seconds (default: at Ctrl+C).
    #[arg(long, value_name = "N")]
    pub seconds: Option<f64>,
    /// Record only this robot.
    #[arg(long, value_name = "ID")]
    pub robot: Option<String>,
    /// A ROS 2 robot (`--ros2`): record its topics (ros2msg schemas, CDR as received) instead of
    /// link messages.
    #[command(flatten)]
    pub ros2: Ros2Flags,
}
