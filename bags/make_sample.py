#!/usr/bin/env python3
"""Regenerate bags/sample.mcap, the bundled demo recording, with our own synth + capture-to-bag.

A moving scene (a ball on a circle, a sliding box, a capsule that appears halfway) seen by 6 ring
cameras at 320x240 for 12 frames at 10 Hz, JPEG-compressed images, with the rig, the empty-scene
backgrounds and per-frame ground truth attached. Run from the repository root:
    python bags/make_sample.py
"""
import tempfile
from pathlib import Path

from voxel_carving_ros.ros.bagtools import capture_to_bag
from voxel_carving_ros.synth import synthesize

OUT = Path(__file__).resolve().parent / "sample.mcap"


def main():
    with tempfile.TemporaryDirectory() as tmp:
        cap = synthesize("moving", Path(tmp) / "cap", n_cameras=6, frames=12, size=(320, 240), resolution=96, seed=7)
        r = capture_to_bag(cap, OUT, rate=10.0, compressed="jpeg")
    print(f"wrote {OUT}: {r['frames']} frame sets, {r['messages']} messages, {OUT.stat().st_size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
