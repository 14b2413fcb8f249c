#!/usr/bin/env python3
"""The transport floor: what moving the camera images between two processes costs on this machine,
with no reconstruction at all.

One process publishes N cameras' rgb8 images (reliable, keep last 5) at R Hz for S seconds; another
subscribes them raw (serialized, as carver_node and silhouette_node do) and only counts them. Both
run in a ROS domain of their own, localhost only, with the package's Fast DDS profile (64 MB shared
memory segment) unless FASTRTPS_DEFAULT_PROFILES_FILE is set. Prints, per configuration, the sets
sent and received complete, and each process's CPU share while the images flow (cores): whatever a
node does with the images comes on top of this, so the machine's cores minus both shares bound
what any layout can spend on silhouettes, carving and colour.

    python benchmarks/bench_transport.py                     # 8 x 640x480 at 60 Hz, 16 x 1280x720 at 30 Hz
    python benchmarks/bench_transport.py --config 16x1280x720@30 --seconds 20
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

DEFAULT = ("8x640x480@60", "16x1280x720@30")
CONFIG = re.compile(r"^(\d+)x(\d+)x(\d+)@([\d.]+)$")
QUIET = 2.0  # the subscriber stops once no image came for this long after the first (or at its deadline)


def _cpu() -> float:
    t = os.times()
    return t.user + t.system


def _qos():
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE)


def publish(n: int, width: int, height: int, rate: float, seconds: float) -> dict:
    """The publisher's side: waits for a subscriber on every topic, then publishes on the clock."""
    import numpy as np
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import Image

    rclpy.init()
    node = Node("transport_cameras")
    pubs = [node.create_publisher(Image, f"/cam{i}/image_raw", _qos()) for i in range(n)]
    msgs = []
    for i in range(n):  # noise: nothing compresses it, and each camera's differs
        m = Image(height=height, width=width, encoding="rgb8", step=3 * width)
        m.data = np.random.default_rng(i).integers(0, 256, height * width * 3, dtype=np.uint8).tobytes()
        msgs.append(m)
    deadline = time.monotonic() + 60.0
    while any(p.get_subscription_count() == 0 for p in pubs):
        if time.monotonic() > deadline:
            raise RuntimeError("no subscriber on every camera topic within 60 s")
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)  # let the matching settle on both sides
    c0, t0 = _cpu(), time.monotonic()
    sets = 0
    while True:
        due = t0 + sets / rate
        if due - t0 >= seconds:
            break
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        stamp = node.get_clock().now().to_msg()
        for m, p in zip(msgs, pubs):
            m.header.stamp = stamp
            p.publish(m)
        sets += 1
    out = {"sets": sets, "cpu": (_cpu() - c0) / (time.monotonic() - t0)}
    node.destroy_node()
    rclpy.shutdown()
    return out


def subscribe(n: int, seconds: float) -> dict:
    """The subscriber's side: counts each stamp's images (raw) until the images stop."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import Image

    rclpy.init()
    node = Node("transport_counter")
    per_stamp: dict = {}
    first, last = [], []

    def on_image(data: bytes) -> None:
        key = bytes(data[4:12])  # the header stamp: after the 4-byte CDR encapsulation, sec and nanosec
        per_stamp[key] = per_stamp.get(key, 0) + 1
        now = (time.monotonic(), _cpu())
        if not first:
            first.append(now)
        last[:] = [now]

    for i in range(n):
        node.create_subscription(Image, f"/cam{i}/image_raw", on_image, _qos(), raw=True)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    deadline = time.monotonic() + seconds + 90.0
    while time.monotonic() < deadline and not (last and time.monotonic() - last[0][0] > QUIET):
        ex.spin_once(timeout_sec=0.05)
    span = last[0][0] - first[0][0] if first else 0.0
    out = {"complete": sum(1 for v in per_stamp.values() if v == n), "messages": sum(per_stamp.values()),
           "cpu": (last[0][1] - first[0][1]) / span if span > 0 else 0.0}
    node.destroy_node()
    rclpy.shutdown()
    return out


def run(config: str, seconds: float) -> dict:
    """One configuration: the subscriber and the publisher, each in a process of its own."""
    n, w, h, rate = _parse(config)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(100 + os.getpid() % 30))
    if not any(k in env for k in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE",
                                  "FASTDDS_BUILTIN_TRANSPORTS")):
        from voxel_carving_ros.ros.transport import PROFILE

        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(PROFILE)
    me = [sys.executable, str(Path(__file__).resolve())]
    sub = subprocess.Popen(me + ["--role", "subscribe", "--config", config, "--seconds", str(seconds)], env=env,
                           stdout=subprocess.PIPE, text=True)
    pub = subprocess.run(me + ["--role", "publish", "--config", config, "--seconds", str(seconds)], env=env,
                         stdout=subprocess.PIPE, text=True, timeout=seconds + 120)
    got = sub.communicate(timeout=seconds + 180)[0]
    if pub.returncode or sub.returncode:
        raise RuntimeError(f"{config}: publisher exit {pub.returncode}, subscriber exit {sub.returncode}")
    return {"config": config, "mb": n * w * h * 3 * rate / 1e6, "pub": json.loads(pub.stdout.splitlines()[-1]),
            "sub": json.loads(got.splitlines()[-1])}


def _parse(config: str) -> tuple[int, int, int, float]:
    m = CONFIG.match(config)
    if not m:
        raise SystemExit(f"bench_transport: --config {config!r}: expected NxWxH@RATE, e.g. 16x1280x720@30")
    return int(m[1]), int(m[2]), int(m[3]), float(m[4])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", nargs="+", default=list(DEFAULT), help="NxWxH@RATE (cameras, size, Hz)")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--role", choices=("publish", "subscribe"), help=argparse.SUPPRESS)  # a child process
    args = ap.parse_args()
    if args.role == "publish":
        print(json.dumps(publish(*_parse(args.config[0]), args.seconds)))
        return 0
    if args.role == "subscribe":
        print(json.dumps(subscribe(_parse(args.config[0])[0], args.seconds)))
        return 0
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    print(f"# bench_transport\n\nmachine: {os.cpu_count()} CPUs ({platform.machine()}), python "
          f"{platform.python_version()}, {args.seconds:g} s each, reliable, raw subscriptions\n")
    print("| cameras x size @ Hz | MB/s | sets sent | sets received complete | publisher cores | subscriber cores "
          "| both | left of the machine |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for config in args.config:
        r = run(config, args.seconds)
        both = r["pub"]["cpu"] + r["sub"]["cpu"]
        print(f"| {config} | {r['mb']:.0f} | {r['pub']['sets']} | {r['sub']['complete']} | {r['pub']['cpu']:.2f} "
              f"| {r['sub']['cpu']:.2f} | {both:.2f} | {os.cpu_count() - both:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
