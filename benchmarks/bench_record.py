#!/usr/bin/env python3
"""Benchmark `voxel-carving record`: 8 cameras, 640x480 rgb8 at 30 Hz from a node in the same process.

The camera node publishes pre-built frames (synthetic renders with sensor noise) best_effort from its
own executor thread; the Recorder spins in the main thread and writes on its writer thread. For each
compression it prints: messages published / recorded, lost in transport (published but never
received: best-effort DDS loss, not the recorder's doing), dropped by the recorder (write queue
full), MB/s of message data written, file size, peak write-queue size, the time stop() needed to
drain the queue, and process CPU % (100 % = one core) next to the camera node alone.
Run by hand: `python benchmarks/bench_record.py [--seconds 10] [--compression none lz4 zstd]`.
"""
import argparse
import os
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from voxel_carving_ros.capture import Capture  # noqa: E402
from voxel_carving_ros.ros.convert import rgb_to_image_msg  # noqa: E402
from voxel_carving_ros.ros.recorder import Recorder  # noqa: E402
from voxel_carving_ros.synth import synthesize  # noqa: E402


class CameraRig(Node):
    def __init__(self, frames, rate: float, context):
        super().__init__("camera_rig", context=context)
        self.frames = frames
        self.pubs = [self.create_publisher(Image, f"/cam{i}/image_raw", qos_profile_sensor_data)
                     for i in range(len(frames[0]))]
        self.n = 0
        self.enabled = False
        self.create_timer(1.0 / rate, self.tick)

    def tick(self):
        if not self.enabled:
            return
        stamp = self.get_clock().now().to_msg()
        for pub, msg in zip(self.pubs, self.frames[self.n % len(self.frames)]):
            msg.header.stamp = stamp
            pub.publish(msg)
        self.n += 1


def load_frames(cameras: int, size, tmp: Path, noise: float = 2.0):
    cap_dir = synthesize("person", tmp / "cap", n_cameras=cameras, frames=2, size=size,
                         resolution=32, noise=noise)
    cap = Capture(cap_dir)
    return [[rgb_to_image_msg(cap.image(c, f)) for c in cap.rig.names] for f in cap.frames]


def run(frames, seconds: float, rate: float, compression: str | None, out: Path) -> dict:
    """compression None: the camera node alone (CPU baseline)."""
    ctx = Context()
    rclpy.init(context=ctx)
    cam_ex, rec_ex = SingleThreadedExecutor(context=ctx), SingleThreadedExecutor(context=ctx)
    rig = CameraRig(frames, rate, ctx)
    cam_ex.add_node(rig)
    stop = threading.Event()

    def spin_cams():
        while not stop.is_set():
            cam_ex.spin_once(timeout_sec=0.05)

    th = threading.Thread(target=spin_cams, daemon=True)
    th.start()
    rec = None
    if compression is not None:
        rec = Recorder(out, [f"/cam{i}/image_raw" for i in range(len(frames[0]))], compression=compression,
                       context=ctx)
        rec_ex.add_node(rec)
        end = time.monotonic() + 5
        while len(rec.subscribed) < len(frames[0]) and time.monotonic() < end:
            rec_ex.spin_once(timeout_sec=0.05)
    rig.enabled = True
    t0, c0 = time.monotonic(), time.process_time()
    while time.monotonic() - t0 < seconds:
        if rec is not None:
            rec_ex.spin_once(timeout_sec=0.05)
        else:
            time.sleep(0.05)
    rig.enabled = False
    if rec is not None:  # let in-flight messages arrive
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            rec_ex.spin_once(timeout_sec=0.02)
    wall, cpu = time.monotonic() - t0, time.process_time() - c0
    r = {"compression": compression or "(cameras only)", "published": rig.n * len(frames[0]),
         "cpu_pct": 100 * cpu / wall}
    if rec is not None:
        t = time.monotonic()
        s = rec.stop()
        r.update(drain_s=time.monotonic() - t, recorded=s["messages"], drops=s["drops"],
                 lost=r["published"] - sum(v["received"] for v in s["topics"].values()),
                 mb_s=s["bytes"] / 1e6 / wall, file_mb=s["file_bytes"] / 1e6, peak_queue_mb=s["peak_queue_bytes"] / 1e6)
        rec_ex.remove_node(rec)
        rec.destroy_node()
    stop.set()
    th.join()
    cam_ex.remove_node(rig)
    rig.destroy_node()
    cam_ex.shutdown()
    rec_ex.shutdown()
    rclpy.shutdown(context=ctx)
    return r


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--compression", nargs="+", default=["none", "lz4", "zstd"])
    ap.add_argument("--noise", type=float, default=2.0, help="sensor noise of the synthetic images (grey levels)")
    a = ap.parse_args()
    w, h = (int(v) for v in a.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        frames = load_frames(a.cameras, (w, h), tmp, a.noise)
        per_msg = len(serialize_message(frames[0][0]))
        print(f"{a.cameras} cameras {w}x{h} rgb8 at {a.rate:g} Hz: {per_msg / 1e6:.2f} MB per message, "
              f"{a.cameras * a.rate * per_msg / 1e6:.0f} MB/s offered; {a.seconds:g} s per run; "
              f"noise {a.noise:g}; {os.cpu_count()} CPUs")
        rows = [run(frames, a.seconds, a.rate, None, tmp / "none.mcap")]
        for comp in a.compression:
            rows.append(run(frames, a.seconds, a.rate, comp, tmp / f"{comp}.mcap"))
            (tmp / f"{comp}.mcap").unlink(missing_ok=True)
    print(f"{'compression':<15} {'published':>9} {'recorded':>8} {'lost':>5} {'dropped':>7} {'MB/s':>6} "
          f"{'file MB':>8} {'peak q MB':>9} {'drain s':>7} {'CPU %':>6}")
    for r in rows:
        if "recorded" in r:
            print(f"{r['compression']:<15} {r['published']:>9} {r['recorded']:>8} {r['lost']:>5} {r['drops']:>7} "
                  f"{r['mb_s']:>6.1f} {r['file_mb']:>8.1f} {r['peak_queue_mb']:>9.1f} {r['drain_s']:>7.2f} "
                  f"{r['cpu_pct']:>6.0f}")
        else:
            print(f"{r['compression']:<15} {r['published']:>9} {'':>8} {'':>5} {'':>7} {'':>6} {'':>8} {'':>9} "
                  f"{'':>7} {r['cpu_pct']:>6.0f}")


if __name__ == "__main__":
    main()
