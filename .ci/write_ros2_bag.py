#!/usr/bin/env python3
"""Writes a ROS 2 bag (MCAP storage, CDR messages) with an independent writer, the Python
`rosbags` package, for jointplan to replay: a bug shared by jointplan's own CDR encoder and
decoder cannot hide behind it.

Usage: write_ros2_bag.py OUT_DIR TICKS

Two robots, `a` and `b`, each with `/fleet/<robot>/cmd_vel` (geometry_msgs/msg/Twist,
logged at the tick) and `/fleet/<robot>/odom` (nav_msgs/msg/Odometry stamped at the tick,
logged 0.3 ms later), every 0.1 s for TICKS ticks, plus `/chatter` (std_msgs/msg/String),
which jointplan must skip. Replayed with `--topic-pattern '/fleet/{robot}/*'`, each tick
of each robot is one observation (pose and command merged): 2 * TICKS records, none
rejected. Requires `pip install rosbags`.
"""

import math
import sys

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore


def main(argv):
    if len(argv) != 3:
        print("usage: write_ros2_bag.py OUT_DIR TICKS", file=sys.stderr)
        return 2
    out, ticks = argv[1], int(argv[2])
    ts = get_typestore(Stores.ROS2_HUMBLE)
    t = ts.types
    vec = t["geometry_msgs/msg/Vector3"]
    with Writer(out, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {
            r: (w.add_connection(f"/fleet/{r}/cmd_vel", "geometry_msgs/msg/Twist", typestore=ts),
                w.add_connection(f"/fleet/{r}/odom", "nav_msgs/msg/Odometry", typestore=ts))
            for r in ("a", "b")
        }
        chatter = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        t0 = 1_700_000_000_000_000_000
        for k in range(ticks):
            now = t0 + k * 100_000_000
            for i, (robot, (cmd, odom)) in enumerate(sorted(conns.items())):
                omega = 0.1 if i == 0 else -0.1
                twist = t["geometry_msgs/msg/Twist"](linear=vec(x=0.3, y=0.0, z=0.0),
                                                     angular=vec(x=0.0, y=0.0, z=omega))
                w.write(cmd, now, ts.serialize_cdr(twist, "geometry_msgs/msg/Twist"))
                theta = omega * k * 0.1
                pose = t["geometry_msgs/msg/Pose"](
                    position=t["geometry_msgs/msg/Point"](x=0.03 * k, y=2.0 * i, z=0.0),
                    orientation=t["geometry_msgs/msg/Quaternion"](
                        x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2)))
                header = t["std_msgs/msg/Header"](
                    stamp=t["builtin_interfaces/msg/Time"](sec=now // 10**9,
                                                           nanosec=now % 10**9),
                    frame_id="odom")
                msg = t["nav_msgs/msg/Odometry"](
                    header=header, child_frame_id=f"{robot}/base_link",
                    pose=t["geometry_msgs/msg/PoseWithCovariance"](
                        pose=pose, covariance=np.zeros(36)),
                    twist=t["geometry_msgs/msg/TwistWithCovariance"](
                        twist=twist, covariance=np.zeros(36)))
                w.write(odom, now + 300_000, ts.serialize_cdr(msg, "nav_msgs/msg/Odometry"))
            w.write(chatter, now, ts.serialize_cdr(t["std_msgs/msg/String"](data="hello"),
                                                   "std_msgs/msg/String"))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
