#!/usr/bin/env python3
"""This checkout against another one, frame set by frame set in one process: the ratio of their medians.

    git worktree add /tmp/base HEAD~3
    python benchmarks/bench_ab.py --base /tmp/base                      # visual hull, `moving`, 128^3
    python benchmarks/bench_ab.py --base /tmp/base --method gvc --scene wave

This machine's speed swings by 2x within minutes, more than most changes gain, so benchmark runs one
after the other compare the machine as much as the code. Here both codes run in one process: the
other checkout's package is imported under another name (`base_vc`, a copy of its sources beside
it), each has its own Reconstructor, and they take turns frame set by frame set, in alternating
order, on the same frames, so noise and cache warmth hit both alike. Each frame set is
Reconstructor.reconstruct plus the PointCloud2 message, as the node runs it. Occupancy and colours of
the two are compared on every frame set and any difference is counted. Photo methods seed every
frame set of the stream (`dynamic`, no cost pause), as the moving-scenes benchmark's --always-seed, or
with --no-dynamic carve each from scratch.
"""
from __future__ import annotations

import argparse
import importlib
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def load_base(base: Path):
    """The other checkout's package, imported as `base_vc` (its relative imports stay within it): a copy
    of its sources in BASE/.bench_ab/base_vc, refreshed each run. A copy, not a link: numba caches
    compiled kernels beside their source with the module's name inside, so the checkout's own cache
    (under voxel_carving_ros) must not be read as base_vc's, nor the other way round; the copies keep
    their sources' times, so the copy's cache stays valid from run to run."""
    pkg = base / "voxel_carving_ros"
    if not (pkg / "pipeline.py").is_file():
        raise SystemExit(f"--base {base}: no voxel_carving_ros/pipeline.py there (expected a checkout of this repo)")
    dest = base / ".bench_ab" / "base_vc"
    copied = set()
    for src in pkg.rglob("*"):
        if src.suffix in (".py", ".xml") and "__pycache__" not in src.parts:
            out = dest / src.relative_to(pkg)
            out.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, out)
            copied.add(out)
    for old in list(dest.rglob("*.py")) + list(dest.rglob("*.xml")):  # a module the checkout no longer has
        if old not in copied and "__pycache__" not in old.parts:
            old.unlink()
    sys.path.insert(0, str(dest.parent))
    return importlib.import_module("base_vc.pipeline"), importlib.import_module("base_vc.params")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, required=True, help="the other checkout (a git worktree)")
    ap.add_argument("--method", default="visual_hull")
    ap.add_argument("--scene", default="moving", choices=["moving", "wave"])
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--sets", type=int, default=0, help="frame sets each (default 80, photo methods 24)")
    ap.add_argument("--dynamic", action=argparse.BooleanOptionalAction, default=None,
                    help="photo methods: seed every frame set from the one before (default) or carve each from scratch")
    args = ap.parse_args()
    from voxel_carving_ros import params as new_params, pipeline as new_pipeline, temporal
    from voxel_carving_ros.capture import Capture
    from voxel_carving_ros.ros.convert import pointcloud2_msg
    from voxel_carving_ros.synth import synthesize

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        old_pipeline, old_params = load_base(args.base)
        old_temporal = importlib.import_module("base_vc.temporal")
        temporal.COST_MARGIN = old_temporal.COST_MARGIN = float("inf")  # seed every frame set, both
        moving = args.scene == "moving"
        cap = Capture(synthesize(args.scene, tmp / "scene", n_cameras=8, frames=4 if moving else 12, size=(640, 480),
                                 resolution=64 if moving else 128))
        backgrounds = {c: cap.background(c) for c in cap.rig.names} if moving else None
        config = {"silhouettes": "background" if moving else "masks", "resolution": args.resolution,
                  "method": args.method,
                  "dynamic": args.method != "visual_hull" if args.dynamic is None else args.dynamic}
        recs = {"base": old_pipeline.Reconstructor(cap.rig, old_params.CarverParams.from_dict(config), backgrounds),
                "this": new_pipeline.Reconstructor(cap.rig, new_params.CarverParams.from_dict(config), backgrounds)}
        for r in recs.values():
            r.warmup()
        frames = [({c: cap.image(c, f) for c in cap.rig.names},
                   None if moving else {c: cap.mask(c, f) for c in cap.rig.names}) for f in cap.frames]
        n_sets = args.sets or (80 if args.method == "visual_hull" else 24)
        times = {k: [] for k in recs}
        differ = 0
        for n in range(n_sets + 4):
            images, masks = frames[n % len(frames)]
            got = {}
            for name in (("base", "this") if n % 2 else ("this", "base")):
                t0 = time.perf_counter()
                r = recs[name].reconstruct(images, masks, stamp=n / 30.0)
                xyz, rgb = r.points("surface")
                pointcloud2_msg(xyz, rgb)
                if n >= 4:  # the first frame sets of a stream run slower (first use, no seed yet)
                    times[name].append(time.perf_counter() - t0)
                got[name] = (r.occupancy, rgb)
            differ += not (np.array_equal(got["base"][0], got["this"][0])
                           and np.array_equal(got["base"][1], got["this"][1]))
        med = {k: 1e3 * statistics.median(v) for k, v in times.items()}
        print(f"| scene | method | grid | frame sets each | base ms | this ms | this / base | sets that differ |\n"
              f"|---|---|---:|---:|---:|---:|---:|---:|\n"
              f"| {args.scene} | {args.method} | {args.resolution}^3 | {n_sets} | {med['base']:.2f} "
              f"| {med['this']:.2f} | {med['this'] / med['base']:.2f} | {differ} of {n_sets + 4} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
