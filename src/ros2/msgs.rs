//! Our own serde structs for the ROS 2 messages the station reads and writes, laid out field by field
//! as the ROS 2 Jazzy `.msg` definitions (CDR is positional: field order is the wire format).
//!
//! [`decode`] and [`encode`] add and check the 4-byte CDR encapsulation header that every rmw_zenoh
//! and DDS payload carries (`00 01 00 00` little-endian CDR, `00 00 00 00` big-endian). Decoding
//! never panics on malformed bytes: truncation, lengths that run past the end and absurd array sizes
//! all become a [`CdrError`] (cdr-encoding reads sequences element by element without
//! pre-allocating from the declared length, and we refuse payloads above [`MAX_PAYLOAD_BYTES`]).

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// Largest payload we try to decode (64 MiB: a 8000×8000 occupancy grid fits).
pub const MAX_PAYLOAD_BYTES: usize = 64 << 20;

/// Encapsulation header of little-endian plain CDR, as rmw_zenoh and every DDS on x86/ARM writes it.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a payload could not be decoded.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CdrError {
    /// Fewer than the 4 header bytes.
    #[error("payload of {0} bytes is shorter than the 4-byte CDR encapsulation header")]
    NoHeader(usize),
    /// A representation we do not read (XCDR2, parameter lists...).
    #[error("unsupported CDR encapsulation {0:02x} {1:02x} (only plain CDR, 00 00 / 00 01)")]
    Encapsulation(u8, u8),
    /// Payload larger than we accept.
    #[error("payload of {0} bytes is over the {MAX_PAYLOAD_BYTES}-byte limit")]
    TooLarge(usize),
    /// The body does not decode as the expected type.
    #[error("{type_name}: {reason}")]
    Body {
        /// ROS type name.
        type_name: &'static str,
        /// cdr-encoding's message (end of data, bad UTF-8...).
        reason: String,
    },
    /// Encoding failed (only for values serde cannot express in CDR).
    #[error("cannot encode {type_name}: {reason}")]
    Encode {
        /// ROS type name.
        type_name: &'static str,
        /// cdr-encoding's message.
        reason: String,
    },
}

/// A ROS message type we know: its names (for keys, liveliness and MCAP schemas).
pub trait RosMessage: Serialize + DeserializeOwned {
    /// ROS name, e.g. `sensor_msgs/msg/LaserScan`.
    const ROS_NAME: &'static str;
}

/// Decodes a CDR payload (with its encapsulation header) into `T`.
pub fn decode<T: RosMessage>(payload: &[u8]) -> Result<T, CdrError> {
    if payload.len() > MAX_PAYLOAD_BYTES {
        return Err(CdrError::TooLarge(payload.len()));
    }
    let (header, body) = match (payload.get(..4), payload.get(4..)) {
        (Some(h), Some(b)) => (h, b),
        _ => return Err(CdrError::NoHeader(payload.len())),
    };
    let body_err = |e: cdr_encoding::Error| CdrError::Body {
        type_name: T::ROS_NAME,
        reason: e.to_string(),
    };
    match header {
        [0x00, 0x01, _, _] => cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body)
            .map(|(v, _)| v)
            .map_err(body_err),
        [0x00, 0x00, _, _] => cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body)
            .map(|(v, _)| v)
            .map_err(body_err),
        [a, b, ..] => Err(CdrError::Encapsulation(*a, *b)),
        _ => Err(CdrError::NoHeader(payload.len())),
    }
}

/// Encodes `value` as little-endian CDR with its encapsulation header.
pub fn encode<T: RosMessage>(value: &T) -> Result<Vec<u8>, CdrError> {
    let body = cdr_encoding::to_vec::<T, byteorder::LittleEndian>(value).map_err(|e| {
        CdrError::Encode {
            type_name: T::ROS_NAME,
            reason: e.to_string(),
        }
    })?;
    let mut out = Vec::with_capacity(body.len() + 4);
    out.extend_from_slice(&CDR_LE_HEADER);
    out.extend_from_slice(&body);
    Ok(out)
}

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// Seconds as f64.
    pub fn as_secs_f64(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }

    /// From seconds (clamped into the i32 range; negative times become 0).
    pub fn from_secs_f64(t: f64) -> Self {
        if !(t.is_finite() && t > 0.0) {
            return Self::default();
        }
        let sec = t.floor().min(f64::from(i32::MAX));
        let nanosec = ((t - sec) * 1e9).round().clamp(0.0, 999_999_999.0);
        Self {
            sec: sec as i32,
            nanosec: nanosec as u32,
        }
    }
}

/// `builtin_interfaces/msg/Duration`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Duration {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds.
    pub nanosec: u32,
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Acquisition time.
    pub stamp: Time,
    /// Frame the data is in.
    pub frame_id: String,
}

/// `std_msgs/msg/ColorRGBA`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ColorRgba {
    /// Red 0..1.
    pub r: f32,
    /// Green 0..1.
    pub g: f32,
    /// Blue 0..1.
    pub b: f32,
    /// Alpha 0..1.
    pub a: f32,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/TwistStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The velocity.
    pub twist: Twist,
}

impl RosMessage for TwistStamped {
    const ROS_NAME: &'static str = "geometry_msgs/msg/TwistStamped";
}

/// `geometry_msgs/msg/Point`.
pub type Point = Vector3;

/// `geometry_msgs/msg/Quaternion`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Quaternion {
    /// No rotation.
    pub const IDENTITY: Quaternion = Quaternion {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    };

    /// Rotation about +z by `yaw` radians.
    pub fn from_yaw(yaw: f64) -> Self {
        let (s, c) = (yaw * 0.5).sin_cos();
        Self {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}

/// `geometry_msgs/msg/PoseWithCovariance`; `float64[36]` as 6 rows of 6 (serde arrays stop at 32).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// The pose.
    pub pose: Pose,
    /// Row-major 6×6 covariance.
    pub covariance: [[f64; 6]; 6],
}

/// `geometry_msgs/msg/Twist`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// m/s.
    pub linear: Vector3,
    /// rad/s.
    pub angular: Vector3,
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    /// The twist.
    pub twist: Twist,
    /// Row-major 6×6 covariance.
    pub covariance: [[f64; 6]; 6],
}

/// `geometry_msgs/msg/Transform`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    /// Translation.
    pub translation: Vector3,
    /// Rotation.
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`: `header.frame_id` is the parent, `child_frame_id` the
/// child; the transform maps child coordinates into the parent (`parent_from_child`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    /// Stamp and parent frame.
    pub header: Header,
    /// Child frame.
    pub child_frame_id: String,
    /// `parent_from_child`.
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage` (`/tf`, `/tf_static`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

impl RosMessage for Twist {
    const ROS_NAME: &'static str = "geometry_msgs/msg/Twist";
}

impl RosMessage for TfMessage {
    const ROS_NAME: &'static str = "tf2_msgs/msg/TFMessage";
}

/// `sensor_msgs/msg/LaserScan`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LaserScan {
    /// Stamp (time of the first beam) and laser frame.
    pub header: Header,
    /// Angle of the first beam (rad).
    pub angle_min: f32,
    /// Angle of the last beam (rad).
    pub angle_max: f32,
    /// Angle between beams (rad).
    pub angle_increment: f32,
    /// Time between beams (s).
    pub time_increment: f32,
    /// Time between scans (s).
    pub scan_time: f32,
    /// Shortest valid range (m).
    pub range_min: f32,
    /// Longest valid range (m).
    pub range_max: f32,
    /// Ranges (m).
    pub ranges: Vec<f32>,
    /// Intensities (device units), may be empty.
    pub intensities: Vec<f32>,
}

impl RosMessage for LaserScan {
    const ROS_NAME: &'static str = "sensor_msgs/msg/LaserScan";
}

/// `nav_msgs/msg/Odometry`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    /// Stamp and the pose's frame (usually `odom`).
    pub header: Header,
    /// The body frame (usually `base_link`).
    pub child_frame_id: String,
    /// Pose of the child in the header frame.
    pub pose: PoseWithCovariance,
    /// Velocity in the child frame.
    pub twist: TwistWithCovariance,
}

impl RosMessage for Odometry {
    const ROS_NAME: &'static str = "nav_msgs/msg/Odometry";
}

/// `nav_msgs/msg/MapMetaData`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MapMetaData {
    /// When the map was loaded.
    pub map_load_time: Time,
    /// m/cell.
    pub resolution: f32,
    /// Cells per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Pose of cell (0,0)'s corner in the map frame.
    pub origin: Pose,
}

/// An `int8[]` read and written as one byte block (serde's per-element path is 10× slower for
/// megabyte maps; the wire format is the same u32 length + bytes).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Int8Array(pub Vec<i8>);

impl Serialize for Int8Array {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let bytes: Vec<u8> = self.0.iter().map(|&v| v as u8).collect();
        s.serialize_bytes(&bytes)
    }
}

impl<'de> Deserialize<'de> for Int8Array {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let bytes = ByteArray::deserialize(d)?;
        Ok(Int8Array(bytes.0.into_iter().map(|b| b as i8).collect()))
    }
}

/// A `uint8[]` read and written as one byte block (images: serde's per-element path is slow).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ByteArray(pub Vec<u8>);

impl Serialize for ByteArray {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(&self.0)
    }
}

impl<'de> Deserialize<'de> for ByteArray {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = ByteArray;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a byte sequence")
            }
            fn visit_bytes<E: serde::de::Error>(self, v: &[u8]) -> Result<ByteArray, E> {
                Ok(ByteArray(v.to_vec()))
            }
            fn visit_byte_buf<E: serde::de::Error>(self, v: Vec<u8>) -> Result<ByteArray, E> {
                Ok(ByteArray(v))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> Result<ByteArray, A::Error> {
                let mut out = Vec::new();
                while let Some(v) = seq.next_element::<u8>()? {
                    out.push(v);
                }
                Ok(ByteArray(out))
            }
        }
        d.deserialize_bytes(V)
    }
}

/// `nav_msgs/msg/OccupancyGrid`: `data` row-major from cell (0,0), -1 unknown, 0..100 occupancy %.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct OccupancyGrid {
    /// Stamp and map frame.
    pub header: Header,
    /// Geometry.
    pub info: MapMetaData,
    /// The cells.
    pub data: Int8Array,
}

impl RosMessage for OccupancyGrid {
    const ROS_NAME: &'static str = "nav_msgs/msg/OccupancyGrid";
}

/// `map_msgs/msg/OccupancyGridUpdate`: a `width`×`height` window at cell (`x`, `y`) of the last map.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct OccupancyGridUpdate {
    /// Stamp and frame.
    pub header: Header,
    /// Column of the window's first cell.
    pub x: i32,
    /// Row of the window's first cell.
    pub y: i32,
    /// Window width (cells).
    pub width: u32,
    /// Window height (cells).
    pub height: u32,
    /// Row-major window cells.
    pub data: Int8Array,
}

impl RosMessage for OccupancyGridUpdate {
    const ROS_NAME: &'static str = "map_msgs/msg/OccupancyGridUpdate";
}

/// `nav_msgs/msg/Path`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Path {
    /// Stamp and frame.
    pub header: Header,
    /// The poses, in order.
    pub poses: Vec<PoseStamped>,
}

impl RosMessage for Path {
    const ROS_NAME: &'static str = "nav_msgs/msg/Path";
}

/// `sensor_msgs/msg/CompressedImage`: a camera frame (and a Marker's texture, which we leave
/// empty).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Header.
    pub header: Header,
    /// "jpeg" / "png" (image_transport: `rgb8; jpeg compressed bgr8`).
    pub format: String,
    /// Image bytes.
    pub data: ByteArray,
}

impl RosMessage for CompressedImage {
    const ROS_NAME: &'static str = "sensor_msgs/msg/CompressedImage";
}

/// `visualization_msgs/msg/UVCoordinate`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UvCoordinate {
    /// u.
    pub u: f32,
    /// v.
    pub v: f32,
}

/// `visualization_msgs/msg/MeshFile`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MeshFile {
    /// File name.
    pub filename: String,
    /// File bytes.
    pub data: Vec<u8>,
}

/// `visualization_msgs/msg/Marker` (Jazzy layout, with texture and mesh_file fields).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    /// Stamp and frame.
    pub header: Header,
    /// Namespace: (ns, id) identifies a marker.
    pub ns: String,
    /// Id within the namespace.
    pub id: i32,
    /// Shape (`MARKER_*`).
    #[serde(rename = "type")]
    pub kind: i32,
    /// `ACTION_*`.
    pub action: i32,
    /// Pose.
    pub pose: Pose,
    /// Size (m).
    pub scale: Vector3,
    /// Colour.
    pub color: ColorRgba,
    /// 0 = forever.
    pub lifetime: Duration,
    /// Follow the frame.
    pub frame_locked: bool,
    /// Points for list shapes.
    pub points: Vec<Point>,
    /// Per-point colours.
    pub colors: Vec<ColorRgba>,
    /// Texture URI.
    pub texture_resource: String,
    /// Texture.
    pub texture: CompressedImage,
    /// Texture coordinates.
    pub uv_coordinates: Vec<UvCoordinate>,
    /// Text of TEXT_VIEW_FACING markers.
    pub text: String,
    /// Mesh URI.
    pub mesh_resource: String,
    /// Mesh.
    pub mesh_file: MeshFile,
    /// Use the mesh's materials.
    pub mesh_use_embedded_materials: bool,
}

impl RosMessage for Marker {
    const ROS_NAME: &'static str = "visualization_msgs/msg/Marker";
}

/// Marker shape: cylinder.
pub const MARKER_CYLINDER: i32 = 3;
/// Marker shape: camera-facing text.
pub const MARKER_TEXT_VIEW_FACING: i32 = 9;
/// Marker shape: sphere.
pub const MARKER_SPHERE: i32 = 2;
/// Marker action: add or modify.
pub const ACTION_ADD: i32 = 0;
/// Marker action: delete every marker (of the namespace).
pub const ACTION_DELETEALL: i32 = 3;

/// `visualization_msgs/msg/MarkerArray`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MarkerArray {
    /// The markers.
    pub markers: Vec<Marker>,
}

impl RosMessage for MarkerArray {
    const ROS_NAME: &'static str = "visualization_msgs/msg/MarkerArray";
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan() -> LaserScan {
        LaserScan {
            header: Header {
                stamp: Time {
                    sec: 12,
                    nanosec: 500_000_000,
                },
                frame_id: "laser".into(),
            },
            angle_min: -1.5,
            angle_max: 1.5,
            angle_increment: 0.5,
            range_min: 0.1,
            range_max: 30.0,
            ranges: vec![1.0, 2.0, f32::INFINITY, 0.05, 3.0, 4.0, 5.0],
            ..LaserScan::default()
        }
    }

    #[test]
    fn round_trips_and_checks_the_header() {
        let s = scan();
        let bytes = encode(&s).unwrap();
        assert_eq!(bytes.get(..4), Some(&CDR_LE_HEADER[..]));
        assert_eq!(decode::<LaserScan>(&bytes).unwrap(), s);
        assert_eq!(decode::<LaserScan>(&bytes[..3]), Err(CdrError::NoHeader(3)));
        let mut xcdr2 = bytes.clone();
        xcdr2[1] = 0x07;
        assert!(matches!(
            decode::<LaserScan>(&xcdr2),
            Err(CdrError::Encapsulation(0, 7))
        ));
    }

    #[test]
    fn every_truncation_is_an_error_not_a_panic() {
        let bytes = encode(&scan()).unwrap();
        for n in 4..bytes.len() {
            assert!(decode::<LaserScan>(&bytes[..n]).is_err(), "cut at {n}");
        }
    }

    #[test]
    fn huge_declared_lengths_fail_fast() {
        let mut g = OccupancyGrid::default();
        g.info.width = 2;
        g.info.height = 1;
        g.data = Int8Array(vec![0, 100]);
        let mut bytes = encode(&g).unwrap();
        // The data length is the u32 just before the last 2 bytes.
        let at = bytes.len() - 6;
        bytes[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode::<OccupancyGrid>(&bytes).is_err());
        let mut t = encode(&TfMessage::default()).unwrap();
        t[4..8].copy_from_slice(&0x7fff_ffffu32.to_le_bytes());
        assert!(decode::<TfMessage>(&t).is_err());
    }

    #[test]
    fn big_endian_payloads_decode() {
        let o = Odometry {
            child_frame_id: "base_link".into(),
            ..Odometry::default()
        };
        let body = cdr_encoding::to_vec::<Odometry, byteorder::BigEndian>(&o).unwrap();
        let mut bytes = vec![0, 0, 0, 0];
        bytes.extend_from_slice(&body);
        assert_eq!(decode::<Odometry>(&bytes).unwrap(), o);
    }

    #[test]
    fn time_conversions() {
        let t = Time::from_secs_f64(12.25);
        assert_eq!(
            t,
            Time {
                sec: 12,
                nanosec: 250_000_000
            }
        );
        assert!((t.as_secs_f64() - 12.25).abs() < 1e-12);
        assert_eq!(Time::from_secs_f64(f64::NAN), Time::default());
    }
}
