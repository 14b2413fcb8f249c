#!/usr/bin/env python3
"""Moving scenes: carving each frame set from the previous result (dynamic) against carving it from
scratch, on the same frames in one run, per method.

    python benchmarks/bench_dynamic.py                  # quality (64^3) and speed (128^3, 8 x 640x480)
    python benchmarks/bench_dynamic.py --part quality   # per-frame IoU, seeded and from scratch

Quality: per frame, IoU against the scenes' analytic truth of both runs, their difference, the IoU of
the two results with each other, what seeding did, and the voxel tests of the photo methods (seeded
as a share of scratch). Scenes: `moving` (large motion; a capsule appears at frame 4), `fast` (a ball
that jumps across the volume every frame, a box that slides in through the side), `rolling` (a ball
rolling inside a bowl, cameras above at 45 degrees; the photo hull is much smaller than the hull).

`wave` (a person standing still, waving a forearm: a scene whose most part does not move) is in both
parts; `bowl` (the bowl and its ball, still, 16 frames: only the image noise changes) in the quality
part, with scratch's own largest change of IoU from one frame to the next.

Speed: median ms per frame set (Reconstructor.reconstruct: silhouettes, hull, photo carving, colours)
over the frames after the first, both modes interleaved frame by frame, in alternating order, so
that machine noise and cache warmth hit both alike; the ratio dynamic / scratch. As the product runs,
a stream pauses seeding where it costs more than carving from scratch (`seeded` counts the frames
that were); --always-seed seeds every frame set. Scenes at 128^3: `moving` with 40 frames (bodies move about
4 voxels a frame) and `rolling` (about 3.5 voxels a frame); seed_radius as given (--seed-radius).
A second table splits each photo method's frame set by stage, from scratch and (dynamic) the seeded
frame sets: the work both share (silhouettes, visual hull, photo views) plus the calibration is the
floor a seeded frame set cannot go below, printed as a share of scratch's frame set.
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

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from voxel_carving_ros.capture import Capture  # noqa: E402
from voxel_carving_ros.metrics import compare, resample  # noqa: E402
from voxel_carving_ros.params import CarverParams  # noqa: E402
from voxel_carving_ros.pipeline import Reconstructor  # noqa: E402
from voxel_carving_ros.synth import synthesize  # noqa: E402

QUALITY = [("moving", dict(n_cameras=8, frames=8), ("visual_hull", "gvc", "space_carving")),
           ("fast", dict(n_cameras=8, frames=6), ("visual_hull", "gvc", "space_carving")),
           ("rolling", dict(n_cameras=8, frames=8, layout="oblique"), ("gvc", "space_carving", "voxel_coloring")),
           ("wave", dict(n_cameras=8, frames=8), ("gvc", "space_carving")),
           # a still scene: only the image noise changes from frame to frame
           ("bowl", dict(n_cameras=8, frames=16, layout="oblique"), ("gvc", "space_carving"))]
SPEED = [("moving", dict(n_cameras=8, frames=40)), ("wave", dict(n_cameras=8, frames=16)),
         ("rolling", dict(n_cameras=8, frames=8, layout="oblique"))]


def table(header, rows):
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---:" if i else "---" for i in range(len(header))) + "|")
    for r in rows:
        print("| " + " | ".join(str(x) for x in r) + " |")
    print()


def load(cap, frame):
    return ({c: cap.image(c, frame) for c in cap.rig.names}, {c: cap.mask(c, frame) for c in cap.rig.names})


def pair(cap, method, res, **params):
    """Two reconstructors of one stream each: seeded and from scratch."""
    base = dict(silhouettes="masks", resolution=res, method=method, **params)
    return (Reconstructor(cap.rig, CarverParams(**base, dynamic=True)),
            Reconstructor(cap.rig, CarverParams(**base, dynamic=False)))


def part_quality(args, tmp: Path):
    from voxel_carving_ros import temporal

    # every frame set seeded, also where a stream would pause seeding because it costs more: this part
    # measures the seeded answer
    margin, temporal.COST_MARGIN = temporal.COST_MARGIN, float("inf")
    print(f"## Quality ({args.quality_res} voxels, 8 cameras 320x240, seed_radius {args.seed_radius} m, seeding "
          f"forced on every frame)\n")
    summary = []
    for scene, kw, methods in QUALITY:
        cap = Capture(synthesize(scene, tmp / f"q_{scene}", size=(320, 240), resolution=128, **kw))
        for method in methods:
            seeded, scratch = pair(cap, method, args.quality_res, seed_radius=args.seed_radius)
            rows, worst, ious = [], 0.0, []
            for frame in cap.frames:
                images, masks = load(cap, frame)
                truth, tgrid, _ = cap.truth(frame)
                a = seeded.reconstruct(images, masks)
                b = scratch.reconstruct(images, masks)
                t = resample(truth, tgrid, a.grid)
                ia, ib = compare(a.occupancy, t)["iou"], compare(b.occupancy, t)["iou"]
                worst = max(worst, abs(ia - ib))
                ious.append(ib)
                s = a.seed
                tested = (f"{a.photo.tested / max(b.photo.tested, 1):.2f}" if a.photo is not None else "-")
                rows.append([frame, f"{ib:.4f}", f"{ia:.4f}", f"{abs(ia - ib):.4f}",
                             f"{compare(a.occupancy, b.occupancy)['iou']:.4f}",
                             "seeded" if s.seeded else f"scratch: {s.reason}", f"{s.seed_share:.3f}",
                             f"{s.unexplained_share:.3f}", s.detections, tested])
            print(f"### {scene}, {method}\n")
            table(["frame", "IoU scratch", "IoU seeded", "diff", "seeded vs scratch IoU", "mode", "carved again",
                   "unexplained", "voxels added", "tests seeded/scratch"], rows)
            # scratch's own change of IoU from one frame to the next: on a still scene, what the image noise
            # alone does to the photo hull (a bound on how closely any other carving can follow it)
            jump = max((abs(b - a) for a, b in zip(ious, ious[1:])), default=0.0)
            summary.append([scene, method, f"{worst:.4f}", "yes" if worst <= 0.01 else "NO", f"{jump:.4f}"])
    print("### Largest per-frame IoU difference (seeded vs scratch, against truth)\n")
    table(["scene", "method", "max diff", "within 0.01", "scratch's largest frame-to-frame change"], summary)
    temporal.COST_MARGIN = margin


def part_speed(args, tmp: Path):
    from voxel_carving_ros import temporal

    if args.always_seed:
        temporal.COST_MARGIN = float("inf")
    res = args.speed_res
    print(f"## Speed ({res} voxels, 8 cameras 640x480, seed_radius {args.seed_radius} m; median of the frames "
          f"after the first, both modes interleaved)\n")
    rows, stage_rows = [], []
    for scene, kw in SPEED:
        cap = Capture(synthesize(scene, tmp / f"s_{scene}", size=(640, 480), resolution=128, **kw))
        frames = [load(cap, f) for f in cap.frames]
        for method in args.methods:
            if method == "voxel_coloring" and scene != "rolling":
                continue
            seeded, scratch = pair(cap, method, res, seed_radius=args.seed_radius)
            seeded.warmup()
            ts, tf, tests_s, tests_f, diffs, truth_diffs = [], [], [], [], [], []
            parts = {True: [], False: []}  # per frame set: stage -> seconds, seeded and from scratch
            seeded_frames = 0
            for n, (images, masks) in enumerate(frames):
                if n % 2:
                    t0 = time.perf_counter()
                    a = seeded.reconstruct(images, masks)
                    t1 = time.perf_counter()
                    b = scratch.reconstruct(images, masks)
                    t2 = time.perf_counter()
                else:  # the other order: the second call finds the first one's images in cache
                    u0 = time.perf_counter()
                    b = scratch.reconstruct(images, masks)
                    u1 = time.perf_counter()
                    a = seeded.reconstruct(images, masks)
                    u2 = time.perf_counter()
                    t0, t1, t2 = 0.0, u2 - u1, (u2 - u1) + (u1 - u0)
                if n == 0:
                    continue
                ts.append(t1 - t0)
                tf.append(t2 - t1)
                diffs.append(1.0 - compare(a.occupancy, b.occupancy)["iou"])
                truth, tgrid, _ = cap.truth(cap.frames[n])
                t = resample(truth, tgrid, a.grid)
                truth_diffs.append(abs(compare(a.occupancy, t)["iou"] - compare(b.occupancy, t)["iou"]))
                parts[True].append(stages(a))
                parts[False].append(stages(b))
                if a.photo is not None:
                    tests_s.append(a.photo.tested)
                    tests_f.append(b.photo.tested)
                seeded_frames += a.seed.seeded
            ms, mf = 1e3 * statistics.median(ts), 1e3 * statistics.median(tf)
            tested = f"{sum(tests_s) / max(sum(tests_f), 1):.2f}" if tests_s else "-"
            rows.append([scene, method, len(ts), seeded_frames, f"{mf:.1f}", f"{ms:.1f}", f"{ms / mf:.2f}", tested,
                         f"{max(diffs):.4f}", f"{max(truth_diffs):.4f}"])
            if method != "visual_hull":
                for mode, label in ((False, "scratch"), (True, "seeded")):
                    sets = [d for d in parts[mode] if d["seeded"] == mode]  # dynamic: its seeded frame sets
                    if not sets:
                        continue
                    med = {k: 1e3 * statistics.median(d[k] for d in sets) for k in STAGE_KEYS}
                    # (from scratch with dynamic off the calibration is part of the method's time)
                    floor = f"{(med['shared'] + med['calibrate']) / mf:.2f}" if mode else "-"
                    stage_rows.append([scene, method, f"{label} ({len(sets)})"] + [f"{med[k]:.1f}" for k in STAGE_KEYS]
                                      + [floor])
    table(["scene", "method", "frames", "seeded", "scratch ms", "dynamic ms", "dynamic / scratch",
           "tests dynamic/scratch", "max 1 - IoU(dynamic, scratch)", "max IoU diff vs truth"], rows)
    if stage_rows:
        print("Where the time goes (median ms per stage; shared: silhouettes, visual hull and the photo views, the "
              "same work in both modes; floor: shared + calibration, which every seeded frame set pays, as a "
              "share of scratch's whole frame set: seeding cannot go below it; with dynamic off the calibration is "
              "in method; in brackets the frame sets)\n")
        table(["scene", "method", "mode"] + list(STAGE_KEYS) + ["floor / scratch"], stage_rows)


STAGE_KEYS = ("shared", "cast", "calibrate", "seed", "method")


def stages(r) -> dict:
    """A photo frame set's seconds by stage: shared (silhouettes, the hull, the views), cast (the hull's
    item buffers, from scratch), calibrate, seed (the seeded start), method (carving and colours)."""
    t = r.timings
    shared = t.get("silhouettes", 0.0) + t.get("carve", 0.0) + t.get("views", 0.0)
    out = {k: t.get(k, 0.0) for k in ("cast", "calibrate", "seed")}
    out.update(shared=shared, method=t.get("photo", 0.0) - t.get("views", 0.0) - sum(out.values()),
               seeded=bool(r.seed.seeded))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", default="all", choices=("quality", "speed", "all"))
    ap.add_argument("--quality-res", type=int, default=64)
    ap.add_argument("--speed-res", type=int, default=128)
    ap.add_argument("--seed-radius", type=float, default=CarverParams().seed_radius)
    ap.add_argument("--methods", nargs="+", default=["visual_hull", "gvc", "space_carving"])
    ap.add_argument("--always-seed", action="store_true",
                    help="speed: seed every frame set, also where the stream would pause seeding (it costs more)")
    args = ap.parse_args()
    print(f"# bench_dynamic ({args.part})\n")
    print(f"machine: {os.cpu_count()} CPUs ({platform.machine()}), numba {numba.__version__} threads "
          f"{numba.get_num_threads()}, python {platform.python_version()}, numpy {np.__version__}\n")
    with tempfile.TemporaryDirectory(prefix="bench_dynamic_") as tmp:
        if args.part in ("quality", "all"):
            part_quality(args, Path(tmp))
        if args.part in ("speed", "all"):
            part_speed(args, Path(tmp))


if __name__ == "__main__":
    main()
