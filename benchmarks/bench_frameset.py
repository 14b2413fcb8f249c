#!/usr/bin/env python3
"""One live frame set, stage by stage, against an OpenCV yardstick measured in the same run.

    python benchmarks/bench_frameset.py [--cameras 8] [--size 640x480] [--resolution 128] [--repeats 30]

The `moving` synthetic scene rendered by `synth` (8 ring cameras, background images), silhouettes from
background subtraction, the octree visual hull, colours, and the PointCloud2 message, as the node
runs them (Reconstructor.reconstruct, then points and the message). The yardstick: OpenCV's absdiff +
grey conversion + threshold over the same image and background pairs, a memory-bound floor for
reading every pixel twice. Medians over --repeats frame sets, alternating the scene's frames; the
ratio is frame set / yardstick.
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numba

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from voxel_carving_ros.capture import Capture  # noqa: E402
from voxel_carving_ros.params import CarverParams  # noqa: E402
from voxel_carving_ros.pipeline import Reconstructor  # noqa: E402
from voxel_carving_ros.synth import synthesize  # noqa: E402


def yardstick(images, backgrounds) -> None:
    for im, bg in zip(images, backgrounds):
        d = cv2.absdiff(im, bg)
        g = cv2.cvtColor(d, cv2.COLOR_RGB2GRAY)
        cv2.threshold(g, 30, 1, cv2.THRESH_BINARY)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a parameter")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    from voxel_carving_ros.ros.convert import pointcloud2_msg

    print(f"# bench_frameset\n\nmachine: {os.cpu_count()} CPUs ({platform.machine()}), numba {numba.__version__} "
          f"threads {numba.get_num_threads()}, python {platform.python_version()}, OpenCV {cv2.__version__}\n")
    overrides = dict(kv.split("=", 1) for kv in args.set)
    with tempfile.TemporaryDirectory() as tmp:
        cap = Capture(synthesize("moving", Path(tmp) / "m", n_cameras=args.cameras, frames=4, size=(w, h),
                                 resolution=64))
        params = CarverParams.from_dict({"silhouettes": "background", "resolution": args.resolution, **{
            k: type(getattr(CarverParams(), k))(v) if not isinstance(getattr(CarverParams(), k), bool)
            else v.lower() in ("1", "true", "yes") for k, v in overrides.items()}})
        backgrounds = {c: cap.background(c) for c in cap.rig.names}
        rec = Reconstructor(cap.rig, params, backgrounds)
        rec.warmup()
        frames = [{c: cap.image(c, f) for c in cap.rig.names} for f in cap.frames]
        bgs = [rec.backgrounds[c] for c in cap.rig.names]
        stages = {k: [] for k in ("silhouettes", "carve", "colour", "message", "total", "yardstick")}
        for n in range(args.repeats + 2):
            images = frames[n % len(frames)]
            t0 = time.perf_counter()
            r = rec.reconstruct(images, stamp=n / 30.0)
            t1 = time.perf_counter()
            xyz, rgb = r.points("surface")
            pointcloud2_msg(xyz, rgb)
            t2 = time.perf_counter()
            yardstick(list(images.values()), bgs)
            t3 = time.perf_counter()
            if n < 2:
                continue
            for k in ("silhouettes", "carve", "colour"):
                stages[k].append(r.timings.get(k, 0.0))
            stages["message"].append(t2 - t1)
            stages["total"].append(t2 - t0)
            stages["yardstick"].append(t3 - t2)
    med = {k: 1e3 * statistics.median(v) for k, v in stages.items()}
    print(f"{args.cameras} cameras {w}x{h}, {args.resolution}^3, silhouettes from background, octree, colour; "
          f"median of {args.repeats} frame sets\n")
    print("| silhouettes ms | carve ms (pack + octree) | colour ms | message ms | frame set ms | yardstick ms "
          "| ratio |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    print(f"| {med['silhouettes']:.2f} | {med['carve']:.2f} | {med['colour']:.2f} | {med['message']:.2f} | "
          f"{med['total']:.2f} | {med['yardstick']:.2f} | {med['total'] / med['yardstick']:.1f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
