//! The robot's transform tree (`/tf`, `/tf_static`, `/odom`), enough to place a scan: the pose of the
//! laser frame in the fixed frame (usually `odom`) at the scan's stamp, via
//! `fixed ← … ← base_link ← laser`.
//!
//! Transforms are kept in 3-D (translation + unit quaternion) and composed exactly; only the final
//! `fixed_from_laser` is projected onto the plane ([`planar`]), which also notices an upside-down
//! laser and mirrors its beam order. Dynamic transforms keep a short history per child frame and are
//! interpolated at the requested stamp (linear translation, normalised lerp of the rotation); static
//! ones hold for every time.

use std::collections::{HashMap, VecDeque};

use crate::mapping::geometry::{Pose2, normalize_angle};

use super::msgs;

/// How many seconds of history each dynamic transform keeps.
pub const HISTORY_SECONDS: f64 = 10.0;
/// Largest gap (s) between a requested stamp and the nearest known transform we still accept
/// (beyond the ends of the history, we take the end sample only this close).
pub const MAX_EXTRAPOLATION_SECONDS: f64 = 0.2;

/// A rigid transform `parent_from_child` in 3-D.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transform3 {
    /// Translation (m).
    pub translation: [f64; 3],
    /// Unit quaternion `[x, y, z, w]`.
    pub rotation: [f64; 4],
}

impl Default for Transform3 {
    fn default() -> Self {
        Self::IDENTITY
    }
}

fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

fn quat_rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let p = quat_mul(
        quat_mul(q, [v[0], v[1], v[2], 0.0]),
        [-q[0], -q[1], -q[2], q[3]],
    );
    [p[0], p[1], p[2]]
}

fn normalized(q: [f64; 4]) -> Option<[f64; 4]> {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    (n.is_finite() && n > 1e-9).then(|| [q[0] / n, q[1] / n, q[2] / n, q[3] / n])
}

impl Transform3 {
    /// No motion.
    pub const IDENTITY: Transform3 = Transform3 {
        translation: [0.0; 3],
        rotation: [0.0, 0.0, 0.0, 1.0],
    };

    /// From a message transform; `None` if not finite or the quaternion is (near) zero.
    pub fn from_msg(t: &msgs::Transform) -> Option<Self> {
        Self::from_parts(
            [t.translation.x, t.translation.y, t.translation.z],
            [t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w],
        )
    }

    /// From a message pose (a pose of a child in its parent is `parent_from_child`).
    pub fn from_pose(p: &msgs::Pose) -> Option<Self> {
        Self::from_parts(
            [p.position.x, p.position.y, p.position.z],
            [
                p.orientation.x,
                p.orientation.y,
                p.orientation.z,
                p.orientation.w,
            ],
        )
    }

    fn from_parts(translation: [f64; 3], rotation: [f64; 4]) -> Option<Self> {
        if !translation.iter().all(|v| v.is_finite()) {
            return None;
        }
        Some(Self {
            translation,
            rotation: normalized(rotation)?,
        })
    }

    /// A planar pose as a transform.
    pub fn from_pose2(p: &Pose2) -> Self {
        let (s, c) = (p.theta * 0.5).sin_cos();
        Self {
            translation: [p.x, p.y, 0.0],
            rotation: [0.0, 0.0, s, c],
        }
    }

    /// `self ∘ other`: `a_from_b ∘ b_from_c = a_from_c`.
    pub fn compose(&self, other: &Transform3) -> Transform3 {
        let t = quat_rotate(self.rotation, other.translation);
        Transform3 {
            translation: [
                self.translation[0] + t[0],
                self.translation[1] + t[1],
                self.translation[2] + t[2],
            ],
            rotation: normalized(quat_mul(self.rotation, other.rotation)).unwrap_or(self.rotation),
        }
    }

    /// `a_from_b` → `b_from_a`.
    pub fn inverse(&self) -> Transform3 {
        let qi = [
            -self.rotation[0],
            -self.rotation[1],
            -self.rotation[2],
            self.rotation[3],
        ];
        let t = quat_rotate(qi, self.translation);
        Transform3 {
            translation: [-t[0], -t[1], -t[2]],
            rotation: qi,
        }
    }

    /// Interpolation `a + u·(b − a)`, `u ∈ [0, 1]` (normalised lerp on the shorter arc).
    pub fn lerp(a: &Transform3, b: &Transform3, u: f64) -> Transform3 {
        let mut qb = b.rotation;
        let dot: f64 = (0..4).map(|k| a.rotation[k] * qb[k]).sum();
        if dot < 0.0 {
            qb = qb.map(|v| -v);
        }
        let q: [f64; 4] = std::array::from_fn(|k| a.rotation[k] + u * (qb[k] - a.rotation[k]));
        let t: [f64; 3] =
            std::array::from_fn(|k| a.translation[k] + u * (b.translation[k] - a.translation[k]));
        Transform3 {
            translation: t,
            rotation: normalized(q).unwrap_or(a.rotation),
        }
    }

    /// Heading (yaw of the x axis in the parent's plane).
    pub fn yaw(&self) -> f64 {
        let x = quat_rotate(self.rotation, [1.0, 0.0, 0.0]);
        x[1].atan2(x[0])
    }
}

/// A sensor pose projected on the plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanarSensor {
    /// x, y and heading of the sensor's x axis in the fixed frame.
    pub pose: Pose2,
    /// The sensor's z axis points down (mounted upside down): beam angles turn clockwise in the
    /// fixed frame, so a scan must be mirrored (angle → −angle).
    pub flipped: bool,
}

/// Projects `fixed_from_sensor` onto the fixed frame's plane.
pub fn planar(t: &Transform3) -> PlanarSensor {
    let z = quat_rotate(t.rotation, [0.0, 0.0, 1.0]);
    PlanarSensor {
        pose: Pose2::new(t.translation[0], t.translation[1], normalize_angle(t.yaw())),
        flipped: z[2] < 0.0,
    }
}

#[derive(Clone, Debug)]
struct Edge {
    parent: String,
    is_static: bool,
    /// (stamp s, parent_from_child), oldest first.
    history: VecDeque<(f64, Transform3)>,
}

/// Why a lookup failed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum TfError {
    /// Frames are not connected (yet).
    #[error("no transform chain from {from:?} to {to:?}")]
    NotConnected {
        /// Source.
        from: String,
        /// Target.
        to: String,
    },
    /// Connected, but some link has no sample near the stamp.
    #[error("transform {parent:?} ← {child:?} not known at t = {stamp:.3} s")]
    NoSampleAt {
        /// Parent frame.
        parent: String,
        /// Child frame.
        child: String,
        /// Requested stamp.
        stamp: f64,
    },
    /// A loop in the tree (a robot bug).
    #[error("transform tree has a loop through {0:?}")]
    Loop(String),
}

/// Whether a sample was stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Insert {
    /// Stored.
    Stored,
    /// Refused: not finite, empty frame names, or a frame its own parent.
    Rejected,
}

/// The tree: for each child frame, its parent and the recent `parent_from_child` samples.
#[derive(Clone, Debug, Default)]
pub struct TfBuffer {
    edges: HashMap<String, Edge>,
}

/// ROS frame ids may carry a leading `/` (tf1 habit); tf2 ignores it.
fn frame(id: &str) -> &str {
    id.trim_start_matches('/')
}

impl TfBuffer {
    /// An empty tree.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one `parent_from_child` sample.
    pub fn insert(
        &mut self,
        parent: &str,
        child: &str,
        stamp: f64,
        t: Transform3,
        is_static: bool,
    ) -> Insert {
        let (parent, child) = (frame(parent), frame(child));
        if parent.is_empty() || child.is_empty() || parent == child || !stamp.is_finite() {
            return Insert::Rejected;
        }
        let e = self.edges.entry(child.to_string()).or_insert_with(|| Edge {
            parent: parent.to_string(),
            is_static,
            history: VecDeque::new(),
        });
        if e.parent != parent || e.is_static != is_static {
            // Re-parenting (or static ↔ dynamic) replaces the edge, as tf2 does.
            e.parent = parent.to_string();
            e.is_static = is_static;
            e.history.clear();
        }
        if is_static {
            e.history.clear();
            e.history.push_back((stamp, t));
            return Insert::Stored;
        }
        // Keep the history sorted; out-of-order samples are placed, duplicates replace.
        let pos = e.history.partition_point(|(s, _)| *s < stamp);
        match e.history.get(pos) {
            Some((s, _)) if *s == stamp => {
                if let Some(slot) = e.history.get_mut(pos) {
                    slot.1 = t;
                }
            }
            _ => e.history.insert(pos, (stamp, t)),
        }
        let newest = e.history.back().map(|(s, _)| *s).unwrap_or(stamp);
        while e
            .history
            .front()
            .is_some_and(|(s, _)| *s < newest - HISTORY_SECONDS)
        {
            e.history.pop_front();
        }
        Insert::Stored
    }

    /// Drops every dynamic sample stamped after `stamp` (what an outlier stamp left behind).
    pub fn forget_after(&mut self, stamp: f64) {
        for e in self.edges.values_mut() {
            if !e.is_static {
                e.history.retain(|(s, _)| *s <= stamp);
            }
        }
    }

    /// Adds every transform of a `TFMessage`; returns how many were refused.
    pub fn insert_message(&mut self, msg: &msgs::TfMessage, is_static: bool) -> usize {
        let mut rejected = 0;
        for ts in &msg.transforms {
            let ok = Transform3::from_msg(&ts.transform).map(|t| {
                self.insert(
                    &ts.header.frame_id,
                    &ts.child_frame_id,
                    ts.header.stamp.as_secs_f64(),
                    t,
                    is_static,
                )
            });
            if ok != Some(Insert::Stored) {
                rejected += 1;
            }
        }
        rejected
    }

    /// Adds the pose of an `Odometry` message as `header.frame_id ← child_frame_id`.
    pub fn insert_odometry(&mut self, odom: &msgs::Odometry) -> Insert {
        match Transform3::from_pose(&odom.pose.pose) {
            Some(t) => self.insert(
                &odom.header.frame_id,
                &odom.child_frame_id,
                odom.header.stamp.as_secs_f64(),
                t,
                false,
            ),
            None => Insert::Rejected,
        }
    }

    fn sample(&self, child: &str, e: &Edge, stamp: f64) -> Result<Transform3, TfError> {
        let no = || TfError::NoSampleAt {
            parent: e.parent.clone(),
            child: child.to_string(),
            stamp,
        };
        if e.is_static {
            return e.history.front().map(|(_, t)| *t).ok_or_else(no);
        }
        let pos = e.history.partition_point(|(s, _)| *s < stamp);
        match (
            pos.checked_sub(1).and_then(|p| e.history.get(p)),
            e.history.get(pos),
        ) {
            (_, Some((s, t))) if *s == stamp => Ok(*t),
            (Some((s0, t0)), Some((s1, t1))) => {
                let u = (stamp - s0) / (s1 - s0);
                Ok(Transform3::lerp(t0, t1, u))
            }
            (Some((s, t)), None) | (None, Some((s, t))) => {
                if (stamp - s).abs() <= MAX_EXTRAPOLATION_SECONDS {
                    Ok(*t)
                } else {
                    Err(no())
                }
            }
            (None, None) => Err(no()),
        }
    }

    /// `root_from_frame` at `stamp` for every ancestor on the way up, as (ancestor, transform).
    fn chain_to_root(
        &self,
        frame_id: &str,
        stamp: f64,
    ) -> Result<Vec<(String, Transform3)>, TfError> {
        let mut out = vec![(frame_id.to_string(), Transform3::IDENTITY)];
        let mut cur = frame_id.to_string();
        // child_from_frame accumulated: ancestor_from_frame.
        let mut acc = Transform3::IDENTITY;
        while let Some(e) = self.edges.get(&cur) {
            if out.len() > self.edges.len() + 1 {
                return Err(TfError::Loop(cur));
            }
            let t = self.sample(&cur, e, stamp)?;
            acc = t.compose(&acc);
            cur = e.parent.clone();
            out.push((cur.clone(), acc));
        }
        Ok(out)
    }

    /// `target_from_source` at `stamp`.
    pub fn lookup(&self, target: &str, source: &str, stamp: f64) -> Result<Transform3, TfError> {
        let (target, source) = (frame(target), frame(source));
        if target == source {
            return Ok(Transform3::IDENTITY);
        }
        let up_source = self.chain_to_root(source, stamp)?;
        let up_target = self.chain_to_root(target, stamp)?;
        // The first ancestor of `source` that is also an ancestor of `target`.
        for (anc, anc_from_source) in &up_source {
            if let Some((_, anc_from_target)) = up_target.iter().find(|(a, _)| a == anc) {
                return Ok(anc_from_target.inverse().compose(anc_from_source));
            }
        }
        Err(TfError::NotConnected {
            from: source.to_string(),
            to: target.to_string(),
        })
    }

    /// Whether the frame appears anywhere in the tree.
    pub fn knows(&self, frame_id: &str) -> bool {
        let f = frame(frame_id);
        self.edges.contains_key(f) || self.edges.values().any(|e| e.parent == f)
    }

    /// The oldest of the newest stamps of the dynamic edges from `source` up to `target` (or to the
    /// root): a lookup at a later time would extrapolate. `None` when the chain has no dynamic edge.
    pub fn newest_stamp_on_chain(&self, target: &str, source: &str) -> Option<f64> {
        let target = frame(target);
        let mut newest: Option<f64> = None;
        let mut cur = frame(source).to_string();
        let mut steps = 0;
        while let Some(e) = self.edges.get(&cur) {
            steps += 1;
            if cur == target || steps > self.edges.len() {
                break;
            }
            if !e.is_static
                && let Some((s, _)) = e.history.back()
            {
                newest = Some(newest.map_or(*s, |n: f64| n.min(*s)));
            }
            cur = e.parent.clone();
        }
        newest
    }

    /// Newest stamp of the dynamic edge ending at `child`, if any.
    pub fn newest_stamp(&self, child: &str) -> Option<f64> {
        self.edges
            .get(frame(child))
            .filter(|e| !e.is_static)
            .and_then(|e| e.history.back().map(|(s, _)| *s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Pose2, b: &Pose2) -> bool {
        (a.x - b.x).abs() < 1e-9
            && (a.y - b.y).abs() < 1e-9
            && normalize_angle(a.theta - b.theta).abs() < 1e-9
    }

    #[test]
    fn planar_composition_matches_pose2() {
        let a = Pose2::new(1.0, 2.0, 0.7);
        let b = Pose2::new(-0.3, 0.25, -1.9);
        let t = Transform3::from_pose2(&a).compose(&Transform3::from_pose2(&b));
        assert!(close(&planar(&t).pose, &a.compose(&b)));
        let inv = Transform3::from_pose2(&a).inverse();
        assert!(close(&planar(&inv).pose, &a.inverse()));
    }

    #[test]
    fn looks_up_odom_base_laser_with_interpolation() {
        let mut tf = TfBuffer::new();
        let laser = Pose2::new(0.2, 0.0, 0.0);
        tf.insert(
            "base_link",
            "laser",
            0.0,
            Transform3::from_pose2(&laser),
            true,
        );
        tf.insert(
            "odom",
            "base_link",
            1.0,
            Transform3::from_pose2(&Pose2::new(0.0, 0.0, 0.0)),
            false,
        );
        tf.insert(
            "/odom",
            "base_link",
            2.0,
            Transform3::from_pose2(&Pose2::new(2.0, 0.0, 1.0)),
            false,
        );
        let at = |t| planar(&tf.lookup("odom", "laser", t).unwrap()).pose;
        assert!(close(&at(2.0), &Pose2::new(2.0, 0.0, 1.0).compose(&laser)));
        let mid = at(1.5);
        assert!((mid.theta - 0.5).abs() < 1e-3, "{mid:?}");
        assert!(
            close(&at(2.1), &at(2.0)),
            "short extrapolation holds the last sample"
        );
        assert!(matches!(
            tf.lookup("odom", "laser", 5.0),
            Err(TfError::NoSampleAt { .. })
        ));
        assert!(matches!(
            tf.lookup("map", "laser", 2.0),
            Err(TfError::NotConnected { .. })
        ));
        // The inverse direction, and siblings through a common parent.
        let base_from_odom = planar(&tf.lookup("base_link", "odom", 2.0).unwrap()).pose;
        assert!(close(&base_from_odom, &Pose2::new(2.0, 0.0, 1.0).inverse()));
        tf.insert(
            "base_link",
            "camera",
            0.0,
            Transform3::from_pose2(&Pose2::new(0.0, 0.1, 0.0)),
            true,
        );
        let laser_from_camera = planar(&tf.lookup("laser", "camera", 2.0).unwrap()).pose;
        assert!(close(&laser_from_camera, &Pose2::new(-0.2, 0.1, 0.0)));
    }

    #[test]
    fn upside_down_laser_is_flagged() {
        // Rolled 180° about x: quaternion (1, 0, 0, 0).
        let t = Transform3 {
            translation: [0.1, 0.0, 0.3],
            rotation: [1.0, 0.0, 0.0, 0.0],
        };
        let p = planar(&t);
        assert!(p.flipped);
        assert!(p.pose.theta.abs() < 1e-12);
        assert!(!planar(&Transform3::IDENTITY).flipped);
    }

    #[test]
    fn refuses_garbage_and_loops() {
        let mut tf = TfBuffer::new();
        assert_eq!(
            tf.insert("a", "a", 0.0, Transform3::IDENTITY, false),
            Insert::Rejected
        );
        assert_eq!(
            tf.insert("", "b", 0.0, Transform3::IDENTITY, false),
            Insert::Rejected
        );
        let bad = msgs::Transform {
            rotation: msgs::Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 0.0,
            },
            ..msgs::Transform::default()
        };
        assert_eq!(Transform3::from_msg(&bad), None);
        tf.insert("a", "b", 0.0, Transform3::IDENTITY, true);
        tf.insert("b", "a", 0.0, Transform3::IDENTITY, true);
        assert!(tf.lookup("c", "a", 0.0).is_err());
    }

    #[test]
    fn history_is_bounded() {
        let mut tf = TfBuffer::new();
        for k in 0..10_000 {
            tf.insert(
                "odom",
                "base_link",
                f64::from(k) * 0.01,
                Transform3::IDENTITY,
                false,
            );
        }
        let n = tf
            .edges
            .get("base_link")
            .map(|e| e.history.len())
            .unwrap_or(0);
        assert!(n <= (HISTORY_SECONDS / 0.01) as usize + 2, "{n}");
        assert_eq!(tf.newest_stamp("base_link"), Some(9999.0 * 0.01));
    }
}
