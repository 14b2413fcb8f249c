#!/usr/bin/env python3
"""One live frame set, stage by stage, against an OpenCV yardstick measured in the same run.

    python benchmarks/bench_frameset.py [--cameras 8] [--size 640x480] [--resolution 128] [--repeats 30]

The `moving` synthetic scene rendered by `synth` (8 ring cameras, background images), silhouettes from
background subtraction, the octree visual hull, colours, and the PointCloud2 message, as the node
runs them (Reconstructor.reconstruct, then points and the message). The yardstick: OpenCV's absdiff +
grey conversion + threshold over the same image and background pairs, a memory-bound floor for
reading every pixel twice, timed after a frame set and a pause of YARD_PAUSE (numba's worker threads
spin for a while after each parallel region and slowed OpenCV down right after one). Medians
over --repeats frame sets, alternating the scene's frames; the ratio is frame set / yardstick.

Then (unless --no-targets) the other targets of the studio-scale issue, measured in the same run, a
row each with its configuration, the figure, the target and whether it is met: the octree visual
hull at 512^3 on this frame set's silhouettes; packing the masks and summed-area tables; the photo
methods from scratch at 128^3 on the same frames (<= 300 ms); seeded `gvc` and `space_carving` on the
`wave` scene at 128^3, both modes interleaved, as the product runs (<= 1/3 of scratch and <= 50 ms);
and a frame set of 16 x 1280x720 cameras (one process keeps up with 30 Hz only below 33.3 ms).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from voxel_carving_ros.capture import Capture  # noqa: E402
from voxel_carving_ros.params import CarverParams  # noqa: E402
from voxel_carving_ros.pipeline import Reconstructor  # noqa: E402
from voxel_carving_ros.synth import synthesize  # noqa: E402


YARD_PAUSE = 0.25  # s: longer than numba's (libgomp's) worker threads spin after a parallel region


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
    ap.add_argument("--no-targets", action="store_true", help="only the frame set table")
    ap.add_argument("--distorted", type=float, default=0.0, metavar="K1",
                    help="give every camera radial distortion k1 = K1 (k2 = K1 / 4) and record the capture "
                         "through it: the frame set then undistorts what it needs")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    from voxel_carving_ros.ros.convert import pointcloud2_msg

    print(f"# bench_frameset\n\nmachine: {os.cpu_count()} CPUs ({platform.machine()}), numba {numba.__version__} "
          f"threads {numba.get_num_threads()}, python {platform.python_version()}, OpenCV {cv2.__version__}\n")
    overrides = dict(kv.split("=", 1) for kv in args.set)
    with tempfile.TemporaryDirectory() as tmp:
        cap = Capture(synthesize("moving", Path(tmp) / "m", n_cameras=args.cameras, frames=4, size=(w, h),
                                 resolution=64))
        if args.distorted:
            cap = Capture(distort_capture(cap, args.distorted))
        params = CarverParams.from_dict({"silhouettes": "background", "resolution": args.resolution, **{
            k: type(getattr(CarverParams(), k))(v) if not isinstance(getattr(CarverParams(), k), bool)
            else v.lower() in ("1", "true", "yes") for k, v in overrides.items()}})
        backgrounds = {c: cap.background(c) for c in cap.rig.names}
        rec = Reconstructor(cap.rig, params, backgrounds)
        rec.warmup()
        frames = [{c: cap.image(c, f) for c in cap.rig.names} for f in cap.frames]
        bgs = [rec.backgrounds[c] for c in cap.rig.names]
        stages = {k: [] for k in ("silhouettes", "carve", "colour", "message", "total", "yardstick", "pack")}
        for n in range(args.repeats + 2):
            images = frames[n % len(frames)]
            t0 = time.perf_counter()
            r = rec.reconstruct(images, stamp=n / 30.0)
            t1 = time.perf_counter()
            xyz, rgb = r.points("surface")
            pointcloud2_msg(xyz, rgb)
            t2 = time.perf_counter()
            if n < 2:
                continue
            for k in ("silhouettes", "carve", "colour"):
                stages[k].append(r.timings.get(k, 0.0))
            stages["pack"].append(r.timings["carve"] - r.timings.get("hull", 0.0))
            stages["message"].append(t2 - t1)
            stages["total"].append(t2 - t0)
        # the yardstick, each time after a frame set (the same images, as much in cache) and a pause:
        # numba's worker threads spin for tens of ms after a parallel region, and OpenCV run right
        # after a frame set shared the cores with them (3.6 against 2.1 ms here, flattering the ratio)
        for n in range(args.repeats):
            images = frames[n % len(frames)]
            rec.reconstruct(images, stamp=(args.repeats + 2 + n) / 30.0)
            time.sleep(YARD_PAUSE)
            t0 = time.perf_counter()
            yardstick(list(images.values()), bgs)
            stages["yardstick"].append(time.perf_counter() - t0)
        med = {k: 1e3 * statistics.median(v) for k, v in stages.items()}
        print(f"{args.cameras} cameras {w}x{h}, {args.resolution}^3, silhouettes from background, octree, colour; "
              f"median of {args.repeats} frame sets\n")
        print("| silhouettes ms | carve ms (pack + octree) | colour ms | message ms | frame set ms | yardstick ms "
              "| ratio |")
        print("|---:|---:|---:|---:|---:|---:|---:|")
        print(f"| {med['silhouettes']:.2f} | {med['carve']:.2f} | {med['colour']:.2f} | {med['message']:.2f} | "
              f"{med['total']:.2f} | {med['yardstick']:.2f} | {med['total'] / med['yardstick']:.1f}x |")
        if not args.no_targets:
            print()
            targets(args, med, rec, frames, cap)
    return 0


def distort_capture(cap, k1: float) -> Path:
    """The capture as lenses with radial distortion k1 (k2 = k1 / 4) would have recorded it: images and
    backgrounds distorted in place, the rig file carrying D."""
    import cv2

    from voxel_carving_ros.rig import Rig

    folder = cap.root
    rig = Rig.load(folder / "rig.yaml")
    for cam in rig.cameras:
        cam.D = np.array([k1, k1 / 4, 0.0, 0.0, 0.0])
        for f in list((folder / "images" / cam.name).iterdir()) + [folder / "background" / f"{cam.name}.png"]:
            cv2.imwrite(str(f), cam.distort(cv2.imread(str(f), cv2.IMREAD_UNCHANGED)))
    rig.save(folder / "rig.yaml")
    return folder


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def targets(args, med: dict, rec, frames, cap) -> None:
    """The issue's other targets, one row each, measured now (see the module docstring)."""
    from bench_dynamic import load, pair

    from voxel_carving_ros.carving.visual_hull import visual_hull_octree
    from voxel_carving_ros.grid import VoxelGrid

    rows = [("frame set / yardstick", f"{args.cameras} x {args.size}, {args.resolution}^3, background",
             f"{med['total'] / med['yardstick']:.1f}x", "<= 4x", med["total"] <= 4 * med["yardstick"])]
    stack, g = rec._stack, rec.grid
    big = VoxelGrid(g.origin, g.voxel_size * g.shape[0] / 512, (512,) * 3)
    out = np.zeros(big.shape, np.uint8)
    visual_hull_octree(stack, big, out=out)  # the first call touches the 134 MB of `out` for the first time
    hull512 = statistics.median(1e3 * visual_hull_octree(stack, big, out=out)[1].seconds for _ in range(31))
    rows.append(("visual hull 512^3 (octree)", f"{args.cameras} cameras, this frame set's silhouettes",
                 f"{hull512:.2f} ms", "<= 8 ms", hull512 <= 8.0))
    rows.append(("packing masks + summed-area tables", "per frame set", f"{med['pack']:.2f} ms "
                 f"({100 * med['pack'] / med['total']:.0f} % of the set)", "<= 1.75 ms (half of 2-3.5)",
                 med["pack"] <= 1.75))
    params = rec.params
    for method in ("gvc", "space_carving"):
        r = Reconstructor(cap.rig, dataclasses.replace(params, method=method, dynamic=False),
                          {c: cap.background(c) for c in cap.rig.names})
        r.warmup()
        ms = _median_ms(lambda: [r.reconstruct(f, stamp=None) for f in frames], 3) / len(frames)
        rows.append((f"{method} from scratch", f"{args.resolution}^3, the same frames", f"{ms:.1f} ms", "<= 300 ms",
                     ms <= 300.0))
    with tempfile.TemporaryDirectory() as tmp:
        wave = Capture(synthesize("wave", Path(tmp) / "w", n_cameras=8, frames=12, size=(640, 480), resolution=128))
        sets = [load(wave, f) for f in wave.frames]
        for method in ("gvc", "space_carving"):
            seeded, scratch = pair(wave, method, 128)
            seeded.warmup()
            ts, tf, n_seeded = [], [], 0
            for n, (images, masks) in enumerate(sets):
                first, second = (seeded, scratch) if n % 2 else (scratch, seeded)  # alternating order
                t0 = time.perf_counter()
                a = first.reconstruct(images, masks)
                t1 = time.perf_counter()
                b = second.reconstruct(images, masks)
                t2 = time.perf_counter()
                if n == 0:
                    continue
                (ts if first is seeded else tf).append(t1 - t0)
                (tf if first is seeded else ts).append(t2 - t1)
                n_seeded += (a if first is seeded else b).seed.seeded
            ms, mf = 1e3 * statistics.median(ts), 1e3 * statistics.median(tf)
            rows.append((f"{method} seeded (moving scenes)", f"wave, 128^3, 8 x 640x480, {n_seeded}/{len(ts)} seeded",
                         f"{ms:.1f} ms, {ms / mf:.2f} of scratch ({mf:.1f} ms)", "<= 1/3 of scratch, <= 50 ms",
                         ms <= mf / 3 and ms <= 50.0))
        hd = Capture(synthesize("moving", Path(tmp) / "hd", n_cameras=16, frames=2, size=(1280, 720),
                                resolution=64))
        r = Reconstructor(hd.rig, params, {c: hd.background(c) for c in hd.rig.names})
        r.warmup()
        hd_frames = [{c: hd.image(c, f) for c in hd.rig.names} for f in hd.frames]
        cpu0 = time.process_time()  # every thread's CPU: what the frame sets take of the machine's cores
        ms = _median_ms(lambda: [r.reconstruct(f, stamp=None) for f in hd_frames], 5) / len(hd_frames)
        cores = (time.process_time() - cpu0) / (5 * len(hd_frames)) * 30.0
        rows.append(("16 x 1280x720, one process", f"{args.resolution}^3, background, colour, in process",
                     f"{ms:.1f} ms ({cores:.2f} cores at 30 Hz; moving the images between processes comes on top: "
                     "bench_transport.py)", "< 33.3 ms (30 Hz)", ms < 1e3 / 30))
    print("| target | configuration | measured | target | met |\n|---|---|---:|---|---|")
    for name, conf, got, want, met in rows:
        print(f"| {name} | {conf} | {got} | {want} | {'yes' if met else 'no'} |")


if __name__ == "__main__":
    sys.exit(main())
