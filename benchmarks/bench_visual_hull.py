#!/usr/bin/env python3
"""Benchmark: dense vs octree visual hull, 8 cameras at 640x480, a person-sized blob.

Prints a table of median / min ms per frame over --repeats runs and cells tested, at 128^3, 256^3
and 512^3. The numba compile (or cache load) cost of the first call is measured and printed apart.
Run by hand: `python benchmarks/bench_visual_hull.py [--repeats 7] [--dense-max 256]`.
"""
import argparse
import os
import statistics
import time

import numpy as np

from voxel_carving_ros.grid import VoxelGrid
from voxel_carving_ros.synth import SCENES, render, rig_for
from voxel_carving_ros.carving.visual_hull import SilhouetteStack, visual_hull_dense, visual_hull_octree


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--dense-max", type=int, default=512, help="largest grid edge for the dense kernel")
    ap.add_argument("--layout", default="ring", choices=("ring", "dome", "above"))
    args = ap.parse_args()

    scene = SCENES["person"]
    rig = rig_for(scene.volume, 8, 640, 480, args.layout)
    prims = scene.prims_at(0, 1)
    masks = [render(prims, c)[1] for c in rig.cameras]
    P = rig.projections()
    fg = np.mean([(m > 0).mean() for m in masks])

    t = time.perf_counter()
    stack = SilhouetteStack.build(P, masks)
    tiny = VoxelGrid.auto(*scene.volume, 4)
    visual_hull_octree(stack, tiny)
    visual_hull_dense(stack, tiny)
    first = time.perf_counter() - t
    preps = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        SilhouetteStack.build(P, masks)
        preps.append(time.perf_counter() - t)

    print(f"8 cameras 640x480 ({args.layout}), person blob, silhouette area {100 * fg:.1f} % of each image; "
          f"numba threads {os.environ.get('NUMBA_NUM_THREADS', 'default')}, {os.cpu_count()} CPUs")
    print(f"first call (compile or cache load + first run): {first * 1e3:.0f} ms; "
          f"mask packing + summed-area tables per frame: median {statistics.median(preps) * 1e3:.2f} ms")
    print(f"{'grid':>6} {'method':>7} {'median ms':>10} {'min ms':>8} {'cells tested':>13} {'occupied':>10} "
          f"{'speed-up':>9}")
    for n in (128, 256, 512):
        grid = VoxelGrid.auto(*scene.volume, n)
        out = np.zeros(grid.shape, np.uint8)
        rows = {}
        for name, fn in (("octree", visual_hull_octree), ("dense", visual_hull_dense)):
            if name == "dense" and n > args.dense_max:
                continue
            reps = args.repeats if name == "octree" or n <= 256 else max(1, args.repeats // 3)
            times = []
            for _ in range(reps):
                occ, stats = fn(stack, grid, out=out)
                times.append(stats.seconds)
            rows[name] = (statistics.median(times), min(times), stats.cells_tested, int(occ.sum()), occ.copy())
        if "dense" in rows:
            assert np.array_equal(rows["dense"][4], rows["octree"][4]), "dense and octree disagree"
        for name, (med, mn, cells, occupied, _) in rows.items():
            ratio = f"{rows['dense'][0] / med:8.1f}x" if name == "octree" and "dense" in rows else ""
            print(f"{n:>4}^3 {name:>7} {med * 1e3:10.2f} {mn * 1e3:8.2f} {cells:13,d} {occupied:10,d} {ratio:>9}")


if __name__ == "__main__":
    main()
