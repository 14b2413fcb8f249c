#!/usr/bin/env python3
"""Frame sets while another process keeps a core busy: how the OpenMP threads' wait policy holds up.

    python benchmarks/bench_contention.py [--sets 24] [--hogs 0 1]

numba's parallel regions run on OpenMP (GNU libgomp). At the end of each region the threads wait
for each other; libgomp's waiting thread spins (GOMP_SPINCOUNT, 300,000 turns) before it sleeps.
On a machine with as many busy threads as cores, a spinning thread takes the core its partner
needs, and each region then lasts a scheduler time slice: the photo methods run dozens of regions a
frame set. The package sets OMP_WAIT_POLICY=passive unless the user set either variable. This
prints, for each setting of the wait (libgomp's default spin, GOMP_SPINCOUNT=10000, passive) and
each number of busy processes beside it (--hogs: pure-Python loops, as camera drivers, a viewer or
a second node would be), the median ms per frame set of

- the live visual hull frame set: 8 x 640x480, 128^3, background silhouettes, octree, colour;
- `gvc` seeded and from scratch on `wave` (8 x 640x480, 128^3, mask silhouettes), interleaved.

Every setting runs in a process of its own (libgomp reads its environment once, at load), in turn,
one hog setting after the other, so that the machine's minute-to-minute speed hits them alike.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# libgomp's own default is a spin of 300,000 turns: named, since the package sets passive where neither
# variable is set
SETTINGS = {"GOMP_SPINCOUNT=300000 (libgomp's default)": {"GOMP_SPINCOUNT": "300000"},
            "GOMP_SPINCOUNT=10000": {"GOMP_SPINCOUNT": "10000"},
            "OMP_WAIT_POLICY=passive (the package's default)": {"OMP_WAIT_POLICY": "passive"}}
WAIT_VARS = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")


def child(folder: Path, sets: int) -> dict:
    """Median ms per frame set of each workload, in this process (its environment as given)."""
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_dynamic import load, pair

    from voxel_carving_ros import temporal
    from voxel_carving_ros.capture import Capture
    from voxel_carving_ros.params import CarverParams
    from voxel_carving_ros.pipeline import Reconstructor

    temporal.COST_MARGIN = float("inf")  # seed every frame set: the same work in every setting
    out = {}
    moving = Capture(folder / "moving")
    rec = Reconstructor(moving.rig, CarverParams(silhouettes="background", resolution=128),
                        {c: moving.background(c) for c in moving.rig.names})
    rec.warmup()
    frames = [{c: moving.image(c, f) for c in moving.rig.names} for f in moving.frames]
    times = []
    for n in range(sets + 2):
        t = time.perf_counter()
        rec.reconstruct(frames[n % len(frames)], stamp=n / 30.0)
        if n >= 2:
            times.append(time.perf_counter() - t)
    out["visual_hull"] = 1e3 * statistics.median(times)
    wave = Capture(folder / "wave")
    data = [load(wave, f) for f in wave.frames]
    seeded, scratch = pair(wave, "gvc", 128)
    seeded.warmup()
    ts, tf = [], []
    for n in range(max(sets // 2, len(data))):
        images, masks = data[n % len(data)]
        for r, acc in ((seeded, ts), (scratch, tf)) if n % 2 else ((scratch, tf), (seeded, ts)):
            t = time.perf_counter()
            r.reconstruct(images, masks)
            if n:
                acc.append(time.perf_counter() - t)
    out["gvc seeded"], out["gvc scratch"] = 1e3 * statistics.median(ts), 1e3 * statistics.median(tf)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", type=int, default=24, help="frame sets a workload (default 24)")
    ap.add_argument("--hogs", type=int, nargs="+", default=[0, 1], help="busy processes beside it (default 0 1)")
    ap.add_argument("--spin", type=int, nargs="*", default=[],
                    help="more GOMP_SPINCOUNT values to run (e.g. --spin 1000 100000)")
    ap.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    settings = dict(SETTINGS)
    settings.update({f"GOMP_SPINCOUNT={n}": {"GOMP_SPINCOUNT": str(n)} for n in args.spin})
    if args.child:
        print(json.dumps(child(args.child, args.sets)))
        return 0
    sys.path.insert(0, str(ROOT))
    from voxel_carving_ros.synth import synthesize

    print(f"# bench_contention\n\nmachine: {os.cpu_count()} CPUs; median ms per frame set, {args.sets} sets a "
          f"workload; each row a process of its own\n")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        synthesize("moving", tmp / "moving", n_cameras=8, frames=4, size=(640, 480), resolution=64)
        synthesize("wave", tmp / "wave", n_cameras=8, frames=12, size=(640, 480), resolution=128)
        for hogs in args.hogs:
            for name, env in settings.items():
                busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(hogs)]
                try:
                    e = {k: v for k, v in os.environ.items() if k not in WAIT_VARS}
                    e.update(env)
                    r = subprocess.run([sys.executable, __file__, "--child", str(tmp), "--sets", str(args.sets)],
                                       env=e, capture_output=True, text=True, check=True)
                finally:
                    for p in busy:
                        p.kill()
                        p.wait()
                rows.append((hogs, name, json.loads(r.stdout.strip().splitlines()[-1])))
    keys = list(rows[0][2])
    print("| busy processes | OpenMP wait | " + " | ".join(f"{k} ms" for k in keys) + " |")
    print("|---:|---|" + "---:|" * len(keys))
    for hogs, name, r in rows:
        print(f"| {hogs} | {name} | " + " | ".join(f"{r[k]:.1f}" for k in keys) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
