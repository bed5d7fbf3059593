"""Decodes every standard (ros2msg / CDR) channel of an MCAP file the way Foxglove does, with the
third-party `mcap` and `mcap-ros2-support` packages, and prints what the Rust test compares as one
JSON object on stdout.

Usage: python3 decode.py FILE.mcap

Fails (exit 1, message on stderr) when a cdr channel does not decode or has no ros2msg schema.
"""

import collections
import json
import math
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def yaw(q):
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def stamp(h):
    return h.stamp.sec + h.stamp.nanosec * 1e-9


def main(path):
    out = {
        "counts": collections.Counter(),
        "schemas": {},
        "encodings": {},
        "tf": [],
        "tf_static": [],
    }
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        channels = summary.channels.values()
        for c in channels:
            out["encodings"][c.topic] = c.message_encoding
        standard = [c.topic for c in channels if c.message_encoding == "cdr"]
        for c in channels:
            if c.message_encoding != "cdr":
                continue
            schema = summary.schemas[c.schema_id]
            assert schema.encoding == "ros2msg", (c.topic, schema.encoding)
            out["schemas"][c.topic] = schema.name
        for schema, channel, message, msg in reader.iter_decoded_messages(topics=standard):
            topic = channel.topic
            out["counts"][topic] += 1
            name = schema.name
            if name == "nav_msgs/msg/OccupancyGrid":
                out.setdefault("grids", {})[topic] = {
                    "frame": msg.header.frame_id,
                    "width": msg.info.width,
                    "height": msg.info.height,
                    "resolution": msg.info.resolution,
                    "origin": [msg.info.origin.position.x, msg.info.origin.position.y],
                    "data": list(msg.data),
                    "log_time": message.log_time,
                }
            elif name == "nav_msgs/msg/Path":
                out.setdefault("paths", {})[topic] = {
                    "frame": msg.header.frame_id,
                    "poses": [
                        [stamp(p.header), p.pose.position.x, p.pose.position.y, yaw(p.pose.orientation)]
                        for p in msg.poses
                    ],
                }
            elif name == "sensor_msgs/msg/LaserScan":
                s = out.setdefault("scans", {}).setdefault(topic, {"frames": set(), "beams": set()})
                s["frames"].add(msg.header.frame_id)
                s["beams"].add(len(msg.ranges))
                s["last"] = {
                    "stamp": stamp(msg.header),
                    "angle_min": msg.angle_min,
                    "angle_max": msg.angle_max,
                    "range_max": msg.range_max,
                }
            elif name == "tf2_msgs/msg/TFMessage":
                key = "tf_static" if topic == "/tf_static" else "tf"
                for t in msg.transforms:
                    out[key].append(
                        [
                            t.header.frame_id,
                            t.child_frame_id,
                            stamp(t.header),
                            t.transform.translation.x,
                            t.transform.translation.y,
                            yaw(t.transform.rotation),
                        ]
                    )
            elif name == "visualization_msgs/msg/MarkerArray":
                out.setdefault("markers", {})[topic] = [
                    {
                        "ns": m.ns,
                        "id": m.id,
                        "type": m.type,
                        "action": m.action,
                        "frame": m.header.frame_id,
                        "x": m.pose.position.x,
                        "y": m.pose.position.y,
                        "text": m.text,
                    }
                    for m in msg.markers
                ]
            elif name == "sensor_msgs/msg/CompressedImage":
                out.setdefault("images", {})[topic] = {
                    "format": msg.format,
                    "frame": msg.header.frame_id,
                    "data": bytes(msg.data).hex(),
                }
            elif name == "geometry_msgs/msg/Twist":
                out.setdefault("twists", {}).setdefault(topic, []).append(
                    [msg.linear.x, msg.angular.z]
                )
    if "scans" in out:
        for s in out["scans"].values():
            s["frames"] = sorted(s["frames"])
            s["beams"] = sorted(s["beams"])
    # Only the last transform of each pair (the file can hold thousands).
    last = {}
    for t in out["tf"]:
        last[(t[0], t[1])] = t
    out["tf_pairs"] = sorted(list(k) for k in last)
    out["tf_count"] = len(out["tf"])
    out["tf"] = out["tf"][-400:]
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1])
