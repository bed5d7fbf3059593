#!/usr/bin/env python3
"""A ROS 2 robot as rmw_zenoh_cpp puts it on the wire, without ROS: the robot side of tests/ros2.rs.

Messages are built and CDR-serialized by `rosbags` (its typestore for ROS 2 Jazzy, which also gives
the RIHS01 type hashes); Zenoh is the `eclipse-zenoh` binding. Like rmw_zenoh, the peer declares a
node token and one liveliness token per publisher (`@ros2_lv/<domain>/<zid>/<nid>/<id>/MP/...`),
publishes on `<domain>/<topic>/<dds type>/<hash>` with the rmw attachment (sequence number, source
time, GID), and serves latched topics (/map, /tf_static) from a zenoh-ext AdvancedPublisher cache.
With "format": "bridge" it behaves like zenoh-bridge-ros2dds instead: keys are the bare topic names,
no attachment, bridge-style tokens, and a publication-cache queryable for latched topics.

Usage: peer.py SCENARIO.json   (see tests/ros2.rs for the fields)
"""
import json
import math
import os
import struct
import sys
import time

import numpy as np
import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
TS.register(get_types_from_msg(
    "std_msgs/Header header\nint32 x\nint32 y\nuint32 width\nuint32 height\nint8[] data\n",
    "map_msgs/msg/OccupancyGridUpdate"))
T = TS.types


def dds_name(ros_name):
    pkg, kind, name = ros_name.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def stamp(t):
    sec = int(math.floor(t))
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))


def header(t, frame):
    return T["std_msgs/msg/Header"](stamp=stamp(t), frame_id=frame)


def quat_yaw(yaw):
    return T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def vec3(x, y, z):
    return T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))


def point(x, y, z):
    return T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z))


def pose(x, y, yaw):
    return T["geometry_msgs/msg/Pose"](position=point(x, y, 0.0), orientation=quat_yaw(yaw))


def tf_stamped(t, parent, child, x, y, z, yaw):
    return T["geometry_msgs/msg/TransformStamped"](
        header=header(t, parent), child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](translation=vec3(x, y, z), rotation=quat_yaw(yaw)))


def laser_scan(t, frame, s):
    ranges = np.array([math.inf if r is None else r for r in s["ranges"]], dtype=np.float32)
    inc = np.float32(s["angle_increment"])
    return T["sensor_msgs/msg/LaserScan"](
        header=header(t, frame), angle_min=np.float32(s["angle_min"]),
        angle_max=np.float32(s["angle_min"]) + inc * np.float32(max(len(ranges) - 1, 0)),
        angle_increment=inc, time_increment=np.float32(0.0), scan_time=np.float32(0.0),
        range_min=np.float32(s["range_min"]), range_max=np.float32(s["range_max"]),
        ranges=ranges, intensities=np.array([], dtype=np.float32))


def odometry(t, x, y, yaw):
    cov = np.zeros(36, dtype=np.float64)
    return T["nav_msgs/msg/Odometry"](
        header=header(t, "odom"), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(x, y, yaw), covariance=cov),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=vec3(0, 0, 0), angular=vec3(0, 0, 0)),
            covariance=cov))


def occupancy_grid(t, m):
    info = T["nav_msgs/msg/MapMetaData"](
        map_load_time=stamp(t), resolution=np.float32(m["resolution"]), width=m["width"],
        height=m["height"], origin=pose(m["origin"][0], m["origin"][1], 0.0))
    return T["nav_msgs/msg/OccupancyGrid"](
        header=header(t, "map"), info=info, data=np.array(m["data"], dtype=np.int8))


def grid_update(t, u):
    return T["map_msgs/msg/OccupancyGridUpdate"](
        header=header(t, "map"), x=u["x"], y=u["y"], width=u["width"], height=u["height"],
        data=np.array(u["data"], dtype=np.int8))


def mangle(s):
    return s.replace("/", "%")


class Robot:
    def __init__(self, sc):
        self.sc = sc
        self.bridge = sc.get("format", "rmw") == "bridge"
        self.domain = sc.get("domain", 0)
        self.ns = sc.get("namespace", "") or "/"
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("timestamping/enabled", "{ router: true, peer: true, client: true }")
        key = "listen/endpoints" if sc.get("mode", "listen") == "listen" else "connect/endpoints"
        conf.insert_json5(key, json.dumps([sc["endpoint"]]))
        self.session = zenoh.open(conf)
        self.zid = str(self.session.zid())
        self.tokens = []
        self.pubs = {}
        self.seq = {}
        self.caches = {}
        self.queryables = []
        if not self.bridge:
            self.tokens.append(self.session.liveliness().declare_token(
                f"@ros2_lv/{self.domain}/{self.zid}/0/0/NN/%/{mangle(self.ns)}/fake_robot"))

    def topic(self, name):
        if name.startswith("/"):
            return name
        ns = self.ns.rstrip("/")
        return f"{ns}/{name}"

    def publisher(self, name, ros_type, latched=False):
        full = self.topic(name)
        if full in self.pubs:
            return full
        bare = full.strip("/")
        qos_rel = ""
        if self.bridge:
            key = bare
            qos = ":1:1:0,1" if latched else ":1::0,10"
            tok = f"@/{self.zid}/@ros2_lv/MP/{bare.replace('/', '§')}/{ros_type.replace('/', '§')}/{qos}"
            pub = self.session.declare_publisher(key)
            if latched:
                def answer(query, full=full, key=key):
                    data = self.caches.get(full)
                    if data is not None:
                        query.reply(key, data)
                self.queryables.append(self.session.declare_queryable(
                    f"@ros2_pub_cache/{self.zid}/{bare}", answer))
        else:
            h = TS.hash_rihs01(ros_type)
            key = f"{self.domain}/{bare}/{dds_name(ros_type)}/{h}"
            eid = 10 + len(self.pubs)
            qos = f"{qos_rel}:{'1' if latched else ''}:,{'1' if latched else '10'}:,:,:,,"
            tok = (f"@ros2_lv/{self.domain}/{self.zid}/0/{eid}/MP/%/{mangle(self.ns)}/fake_robot/"
                   f"{mangle(full)}/{dds_name(ros_type)}/{h}/{qos}")
            if latched:
                pub = zenoh.ext.declare_advanced_publisher(
                    self.session, key, cache=zenoh.ext.CacheConfig(max_samples=1),
                    publisher_detection=True)
            else:
                pub = self.session.declare_publisher(key)
        self.tokens.append(self.session.liveliness().declare_token(tok))
        self.pubs[full] = (pub, ros_type, bytes(range(len(self.pubs), len(self.pubs) + 16)))
        self.seq[full] = 0
        return full

    def put_raw(self, full, data):
        pub, _, gid = self.pubs[full]
        if self.bridge:
            pub.put(data)
            return
        self.seq[full] += 1
        att = struct.pack("<qqB", self.seq[full], time.time_ns(), 16) + gid
        pub.put(data, attachment=att)

    def put(self, full, msg):
        _, ros_type, _ = self.pubs[full]
        data = bytes(TS.serialize_cdr(msg, ros_type))
        self.caches[full] = data
        self.put_raw(full, data)

    def wait_for_station(self, timeout):
        """Waits for the station's subscription token on the scan topic (rmw) or a go-file."""
        go = self.sc.get("go_file")
        deadline = time.time() + timeout
        if go:
            while not os.path.exists(go):
                if time.time() > deadline:
                    sys.exit("peer: timed out waiting for " + go)
                time.sleep(0.02)
            return
        want = mangle(self.topic(self.sc.get("scan_topic", "scan")))
        while time.time() < deadline:
            for reply in self.session.liveliness().get(f"@ros2_lv/{self.domain}/**", timeout=1.0):
                if reply.ok is not None:
                    k = str(reply.ok.key_expr)
                    if "/MS/" in k and f"/{want}/" in k:
                        return
            time.sleep(0.05)
        sys.exit("peer: the station's subscription never appeared")


def main():
    with open(sys.argv[1]) as f:
        sc = json.load(f)
    r = Robot(sc)
    names = sc.get("topics", {})
    t0 = sc.get("t0", 1000.0)
    lo = sc.get("laser_offset", [0.0, 0.0, 0.0])
    tf_static = r.publisher(names.get("tf_static", "tf_static"), "tf2_msgs/msg/TFMessage", latched=True)
    scan_t = r.publisher(names.get("scan", "scan"), "sensor_msgs/msg/LaserScan")
    odom_t = r.publisher(names.get("odom", "odom"), "nav_msgs/msg/Odometry")
    tf_t = r.publisher(names.get("tf", "tf"), "tf2_msgs/msg/TFMessage")
    r.put(tf_static, T["tf2_msgs/msg/TFMessage"](
        transforms=[tf_stamped(t0, "base_link", "laser", lo[0], lo[1], lo[2], 0.0)]))
    map_t = None
    if "map" in sc:
        map_t = r.publisher(names.get("map", "map"), "nav_msgs/msg/OccupancyGrid", latched=True)
        r.put(map_t, occupancy_grid(t0, sc["map"]))
    cam_t = None
    cam = sc.get("camera")
    if cam:
        cam_t = r.publisher(names.get("camera", "camera/image_raw/compressed"),
                            "sensor_msgs/msg/CompressedImage")
        with open(cam["file"], "rb") as f:
            cam_bytes = np.frombuffer(f.read(), dtype=np.uint8)
    upd_t = None
    if sc.get("map_updates"):
        upd_t = r.publisher(names.get("map_updates", "map_updates"), "map_msgs/msg/OccupancyGridUpdate")
    marker_sub = None
    if sc.get("markers_topic"):
        full = r.topic(sc["markers_topic"])
        mt = "visualization_msgs/msg/MarkerArray"
        key = full.strip("/") if r.bridge else f"{r.domain}/{full.strip('/')}/{dds_name(mt)}/*"

        def on_markers(sample):
            try:
                arr = TS.deserialize_cdr(bytes(sample.payload.to_bytes()), mt)
                out = [[m.ns, m.id, m.type, m.action, m.header.frame_id, m.pose.position.x,
                        m.pose.position.y, m.text] for m in arr.markers]
                print("peer: markers " + json.dumps(out), flush=True)
            except Exception as e:  # report, the test fails on it
                print(f"peer: markers undecodable: {e}", flush=True)
        marker_sub = zenoh.ext.declare_advanced_subscriber(
            r.session, key, on_markers,
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1))
    cmd_sub = None
    if sc.get("cmd_vel_topic"):
        full = r.topic(sc["cmd_vel_topic"])
        ct = sc.get("cmd_vel_type", "geometry_msgs/msg/Twist")
        key = full.strip("/") if r.bridge else f"{r.domain}/{full.strip('/')}/{dds_name(ct)}/*"

        def on_cmd(sample):
            try:
                m = TS.deserialize_cdr(bytes(sample.payload.to_bytes()), ct)
                tw = m.twist if ct.endswith("Stamped") else m
                frame = m.header.frame_id if ct.endswith("Stamped") else ""
                att = sample.attachment
                seq = struct.unpack("<q", bytes(att.to_bytes())[:8])[0] if att is not None else -1
                print("peer: cmd_vel " + json.dumps([time.time(), tw.linear.x, tw.angular.z, frame, seq]),
                      flush=True)
            except Exception as e:  # report, the test fails on it
                print(f"peer: cmd_vel undecodable: {e}", flush=True)
        cmd_sub = r.session.declare_subscriber(key, on_cmd)
    print("peer: ready", flush=True)
    if sc.get("markers_only") or sc.get("cmd_vel_only"):
        while sys.stdin.readline() != "":
            pass
        r.session.close()
        return
    r.wait_for_station(sc.get("wait_timeout_s", 30))
    time.sleep(sc.get("settle_s", 0.3))
    period = 1.0 / sc.get("rate_hz", 100.0)
    for k, fr in enumerate(sc.get("frames", [])):
        t = fr["t"]
        x, y, yaw = fr["odom"]
        r.put(odom_t, odometry(t, x, y, yaw))
        r.put(tf_t, T["tf2_msgs/msg/TFMessage"](transforms=[tf_stamped(t, "odom", "base_link", x, y, 0.0, yaw)]))
        r.put(scan_t, laser_scan(t, "laser", fr["scan"]))
        for bad in sc.get("malformed", {}).get(str(k), []):
            r.put_raw(scan_t, bytes.fromhex(bad))
        if cam_t is not None and k % cam.get("every", 1) == 0:
            r.put(cam_t, T["sensor_msgs/msg/CompressedImage"](
                header=header(t, "camera"), format=cam.get("format", "jpeg"), data=cam_bytes))
        time.sleep(period)
    for u in sc.get("map_updates", []):
        r.put(upd_t, grid_update(t0, u))
        time.sleep(0.01)
    print("peer: done", flush=True)
    # Stay up (holding the latched topics and tokens) until the test closes stdin or time runs out.
    linger = sc.get("linger_s", 30)
    end = time.time() + linger
    while time.time() < end:
        if sys.stdin.readline() == "":
            break
    r.session.close()


if __name__ == "__main__":
    main()
