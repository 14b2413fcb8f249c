#!/usr/bin/env python3
"""carve_votes on background-subtracted silhouettes: IoU against the analytic truth per frame.

    python benchmarks/bench_votes.py [--resolution 64] [--frames 8] [--votes 1 2 3]

The moving synthetic scene (8 cameras around the volume, bodies that move, a capsule that appears at
frame 4), silhouettes from background subtraction of the rendered images (with their noise and
shading), the octree visual hull. Per frame and per carve_votes value: IoU with the truth, and the
shares of truth voxels missed and of hull voxels that are not truth (the ghost volume that fewer
vetoes let in).
"""
from __future__ import annotations

import argparse
import platform
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from voxel_carving_ros.capture import Capture  # noqa: E402
from voxel_carving_ros.metrics import compare, resample  # noqa: E402
from voxel_carving_ros.params import CarverParams  # noqa: E402
from voxel_carving_ros.pipeline import Reconstructor  # noqa: E402
from voxel_carving_ros.synth import synthesize  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--votes", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--size", default="320x240")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    print(f"# bench_votes\n\nmachine: {platform.machine()}, python {platform.python_version()}\n")
    with tempfile.TemporaryDirectory() as tmp:
        cap = Capture(synthesize("moving", Path(tmp) / "moving", size=(w, h), resolution=128, n_cameras=8,
                                 frames=args.frames))
        recs = {}
        for v in args.votes:
            rec = Reconstructor(cap.rig, CarverParams(silhouettes="background", resolution=args.resolution,
                                                      carve_votes=v, colour=False))
            for c in cap.rig.names:
                rec.set_background(c, cap.background(c))
            recs[v] = rec
        print(f"## moving scene, {len(cap.rig.names)} cameras {w}x{h}, {args.resolution} voxels, silhouettes: "
              f"background\n")
        header = ["frame"] + [f"IoU votes={v}" for v in args.votes] + \
                 [f"missed / ghost votes={v}" for v in args.votes]
        print("| " + " | ".join(header) + " |")
        print("|---|" + "---:|" * (len(header) - 1))
        per = {v: [] for v in args.votes}
        for frame in cap.frames:
            images = {c: cap.image(c, frame) for c in cap.rig.names}
            truth, tgrid, _ = cap.truth(frame)
            ious, errs = [], []
            for v, rec in recs.items():
                r = rec.reconstruct(images)
                t = resample(truth, tgrid, r.grid).astype(bool)
                o = r.occupancy.astype(bool)
                iou = compare(r.occupancy, t.astype(np.uint8))["iou"]
                per[v].append(iou)
                ious.append(f"{iou:.4f}")
                errs.append(f"{(t & ~o).sum() / max(t.sum(), 1):.3f} / {(o & ~t).sum() / max(o.sum(), 1):.3f}")
            print(f"| {frame} | " + " | ".join(ious + errs) + " |")
        print()
        print("| carve_votes | median IoU | min IoU |")
        print("|---:|---:|---:|")
        for v in args.votes:
            print(f"| {v} | {statistics.median(per[v]):.4f} | {min(per[v]):.4f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
