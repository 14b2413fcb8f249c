#!/usr/bin/env python3
"""Listens to carver_node's clouds in a process of its own: prints "ready" once the node's cloud
publisher is discovered, then one JSON line with the stamps of the clouds received before --count
arrived or --seconds passed."""
import argparse
import json
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--count", type=int, required=True)
    ap.add_argument("--seconds", type=float, default=120.0)
    args = ap.parse_args()
    rclpy.init()
    node = Node("cloud_listener")
    stamps = []
    node.create_subscription(PointCloud2, "/voxel_carver/occupancy",
                             lambda m: stamps.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec),
                             QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
    end = time.monotonic() + args.seconds
    while time.monotonic() < end and not node.count_publishers("/voxel_carver/occupancy"):
        rclpy.spin_once(node, timeout_sec=0.05)
    print("ready", flush=True)
    while time.monotonic() < end and len(stamps) < args.count:
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps({"stamps": stamps}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
