//! Recording ROS 2 topics into MCAP the way `ros2 bag record -s mcap` does: profile `ros2`, one
//! channel per topic with `message_encoding = "cdr"` and the message bytes exactly as received
//! (encapsulation header included), and a `ros2msg` schema per type: the type's `.msg` text followed,
//! for every type it uses, by a line of 80 `=`, `MSG: pkg/Type` and that type's text. That is the
//! layout ROS 2 tools, Foxglove and the `mcap` readers parse.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

const SEPARATOR: &str =
    "================================================================================";

/// `.msg` definitions (ROS 2 Jazzy) of every type we record and of everything they use, keyed by
/// the short name used in field types (`pkg/Type`).
const DEFINITIONS: &[(&str, &str)] = &[
    ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n"),
    ("builtin_interfaces/Duration", "int32 sec\nuint32 nanosec\n"),
    (
        "std_msgs/Header",
        "builtin_interfaces/Time stamp\nstring frame_id\n",
    ),
    (
        "std_msgs/ColorRGBA",
        "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n",
    ),
    ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n"),
    ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n"),
    (
        "geometry_msgs/Quaternion",
        "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    ),
    (
        "geometry_msgs/Pose",
        "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    ),
    (
        "geometry_msgs/PoseStamped",
        "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
    ),
    (
        "geometry_msgs/PoseWithCovariance",
        "geometry_msgs/Pose pose\nfloat64[36] covariance\n",
    ),
    (
        "geometry_msgs/Twist",
        "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
    ),
    (
        "geometry_msgs/TwistWithCovariance",
        "geometry_msgs/Twist twist\nfloat64[36] covariance\n",
    ),
    (
        "geometry_msgs/Transform",
        "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
    ),
    (
        "geometry_msgs/TransformStamped",
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n",
    ),
    (
        "tf2_msgs/TFMessage",
        "geometry_msgs/TransformStamped[] transforms\n",
    ),
    (
        "sensor_msgs/LaserScan",
        "std_msgs/Header header\nfloat32 angle_min\nfloat32 angle_max\nfloat32 angle_increment\n\
         float32 time_increment\nfloat32 scan_time\nfloat32 range_min\nfloat32 range_max\n\
         float32[] ranges\nfloat32[] intensities\n",
    ),
    (
        "nav_msgs/Odometry",
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n\
         geometry_msgs/TwistWithCovariance twist\n",
    ),
    (
        "nav_msgs/MapMetaData",
        "builtin_interfaces/Time map_load_time\nfloat32 resolution\nuint32 width\nuint32 height\n\
         geometry_msgs/Pose origin\n",
    ),
    (
        "nav_msgs/OccupancyGrid",
        "std_msgs/Header header\nnav_msgs/MapMetaData info\nint8[] data\n",
    ),
    (
        "map_msgs/OccupancyGridUpdate",
        "std_msgs/Header header\nint32 x\nint32 y\nuint32 width\nuint32 height\nint8[] data\n",
    ),
    (
        "nav_msgs/Path",
        "std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses\n",
    ),
    (
        "sensor_msgs/CompressedImage",
        "std_msgs/Header header\nstring format\nuint8[] data\n",
    ),
    ("visualization_msgs/UVCoordinate", "float32 u\nfloat32 v\n"),
    (
        "visualization_msgs/MeshFile",
        "string filename\nuint8[] data\n",
    ),
    (
        "visualization_msgs/Marker",
        "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\n\
         int32 LINE_LIST=5\nint32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\n\
         int32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\n\
         int32 ARROW_STRIP=12\nint32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n\
         std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n\
         geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n\
         builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n\
         std_msgs/ColorRGBA[] colors\nstring texture_resource\nsensor_msgs/CompressedImage texture\n\
         visualization_msgs/UVCoordinate[] uv_coordinates\nstring text\nstring mesh_resource\n\
         visualization_msgs/MeshFile mesh_file\nbool mesh_use_embedded_materials\n",
    ),
    (
        "visualization_msgs/MarkerArray",
        "visualization_msgs/Marker[] markers\n",
    ),
];

/// `pkg/msg/Type` → `pkg/Type`.
fn short_name(ros_name: &str) -> String {
    match ros_name.split('/').collect::<Vec<_>>().as_slice() {
        [pkg, _, ty] => format!("{pkg}/{ty}"),
        _ => ros_name.to_string(),
    }
}

fn definition(short: &str) -> Option<&'static str> {
    DEFINITIONS
        .iter()
        .find(|(n, _)| *n == short)
        .map(|(_, d)| *d)
}

/// Types a definition refers to, in order of first use.
fn referenced_types(def: &str) -> Vec<String> {
    let mut out = Vec::new();
    for line in def.lines() {
        let Some(ty) = line.split_whitespace().next() else {
            continue;
        };
        let base = ty.split('[').next().unwrap_or(ty);
        if base.contains('/') && !out.iter().any(|t| t == base) {
            out.push(base.to_string());
        }
    }
    out
}

/// The `ros2msg` schema text of a type (`pkg/msg/Type`), dependencies included; `None` for a type
/// we have no definition of.
pub fn ros2msg_schema(ros_name: &str) -> Option<String> {
    let top = short_name(ros_name);
    let mut text = definition(&top)?.to_string();
    let mut seen = vec![top.clone()];
    let mut queue = referenced_types(definition(&top)?);
    while let Some(dep) = (!queue.is_empty()).then(|| queue.remove(0)) {
        if seen.contains(&dep) {
            continue;
        }
        let def = definition(&dep)?;
        text.push_str(SEPARATOR);
        text.push_str("\nMSG: ");
        text.push_str(&dep);
        text.push('\n');
        text.push_str(def);
        queue.extend(referenced_types(def));
        seen.push(dep);
    }
    Some(text)
}

/// Recorder errors.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// File trouble.
    #[error("{path}")]
    Io {
        /// File.
        path: PathBuf,
        /// Error.
        source: std::io::Error,
    },
    /// MCAP writer trouble.
    #[error("{path}: MCAP")]
    Mcap {
        /// File.
        path: PathBuf,
        /// Error.
        source: mcap::McapError,
    },
    /// No schema for a type.
    #[error("no ros2msg definition for {0}")]
    UnknownType(String),
    /// A message the station derives could not be encoded.
    #[error(transparent)]
    Cdr(#[from] super::msgs::CdrError),
}

/// Writes ROS 2 messages into an MCAP file (profile `ros2`, zstd chunks).
pub struct McapRecorder {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: HashMap<String, (u16, u32)>,
    messages: u64,
}

impl McapRecorder {
    /// Creates (truncates) the file.
    pub fn create(path: &Path) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("rescue-station ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(|source| RecordError::Mcap {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            channels: HashMap::new(),
            messages: 0,
        })
    }

    fn mcap_err(&self) -> impl FnOnce(mcap::McapError) -> RecordError + '_ {
        |source| RecordError::Mcap {
            path: self.path.clone(),
            source,
        }
    }

    /// Appends one message (CDR bytes as received) on `topic` of type `ros_type`; times in ns since
    /// the Unix epoch.
    pub fn write(
        &mut self,
        topic: &str,
        ros_type: &str,
        cdr: &[u8],
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), RecordError> {
        let (channel_id, sequence) = match self.channels.get(topic) {
            Some(&c) => c,
            None => {
                let schema = ros2msg_schema(ros_type)
                    .ok_or_else(|| RecordError::UnknownType(ros_type.to_string()))?;
                let sid = self
                    .writer
                    .add_schema(ros_type, "ros2msg", schema.as_bytes())
                    .map_err(self.mcap_err())?;
                let mut meta = BTreeMap::new();
                meta.insert("offered_qos_profiles".to_string(), String::new());
                let cid = self
                    .writer
                    .add_channel(sid, topic, "cdr", &meta)
                    .map_err(self.mcap_err())?;
                (cid, 0)
            }
        };
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        self.writer
            .write_to_known_channel(&header, cdr)
            .map_err(self.mcap_err())?;
        self.channels
            .insert(topic.to_string(), (channel_id, sequence.wrapping_add(1)));
        self.messages += 1;
        Ok(())
    }

    /// Messages written.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> Result<u64, RecordError> {
        self.writer.finish().map_err(self.mcap_err())?;
        Ok(self.messages)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::keys::KNOWN_TYPES;

    #[test]
    fn every_known_type_has_a_complete_schema() {
        for t in KNOWN_TYPES {
            let s = ros2msg_schema(t.ros_name).unwrap_or_else(|| panic!("{}", t.ros_name));
            // Every referenced type is defined exactly once.
            for dep in referenced_types(&s) {
                let n = s.matches(&format!("MSG: {dep}\n")).count();
                let top = short_name(t.ros_name) == dep;
                assert_eq!(n, usize::from(!top), "{} → {dep}", t.ros_name);
            }
        }
        let scan = ros2msg_schema("sensor_msgs/msg/LaserScan").unwrap();
        assert!(scan.starts_with("std_msgs/Header header\nfloat32 angle_min"));
        assert!(scan.contains(&format!(
            "{SEPARATOR}\nMSG: builtin_interfaces/Time\nint32 sec"
        )));
        assert_eq!(ros2msg_schema("foo_msgs/msg/Bar"), None);
    }

    #[test]
    fn writes_a_readable_mcap() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.mcap");
        let mut r = McapRecorder::create(&p).unwrap();
        let bytes = crate::ros2::msgs::encode(&crate::ros2::msgs::TfMessage::default()).unwrap();
        r.write("/tf", "tf2_msgs/msg/TFMessage", &bytes, 10, 9)
            .unwrap();
        r.write("/tf", "tf2_msgs/msg/TFMessage", &bytes, 20, 19)
            .unwrap();
        assert!(r.write("/x", "foo/msg/Bar", &bytes, 1, 1).is_err());
        assert_eq!(r.finish().unwrap(), 2);
        let data = std::fs::read(&p).unwrap();
        let msgs: Vec<_> = mcap::MessageStream::new(&data)
            .unwrap()
            .map(|m| m.unwrap())
            .collect();
        assert_eq!(msgs.len(), 2);
        assert_eq!(msgs[0].channel.topic, "/tf");
        assert_eq!(msgs[0].channel.message_encoding, "cdr");
        let schema = msgs[0].channel.schema.as_ref().unwrap();
        assert_eq!(
            (schema.name.as_str(), schema.encoding.as_str()),
            ("tf2_msgs/msg/TFMessage", "ros2msg")
        );
        assert_eq!(&msgs[1].data[..], &bytes[..]);
        assert_eq!(msgs[1].sequence, 1);
    }
}
