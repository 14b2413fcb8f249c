"""Empty-scene background model learned from live frame sets: the per-pixel median of N images.

The median ignores a person walking through a few of the N frames, which a mean would smear in.
"""
from __future__ import annotations

import numpy as np

from .errors import InputError


class BackgroundLearner:
    """Collects `n` images per camera, then gives their per-pixel median."""

    def __init__(self, cameras, n: int):
        if n < 1:
            raise InputError(f"background_frames: need at least 1, got {n}")
        self.n = int(n)
        self._images = {c: [] for c in cameras}

    def add(self, images: dict) -> bool:
        """Add one frame set's RGB images (camera -> array); True once every camera has `n`."""
        for cam, img in images.items():
            if cam in self._images and len(self._images[cam]) < self.n:
                self._images[cam].append(np.asarray(img))
        return self.done

    @property
    def done(self) -> bool:
        return all(len(v) >= self.n for v in self._images.values())

    @property
    def progress(self) -> tuple[int, int]:
        return min(len(v) for v in self._images.values()), self.n

    def result(self) -> dict:
        """camera -> median image (uint8), for every camera that has its `n` images."""
        out = {}
        for cam, imgs in self._images.items():
            if len(imgs) >= self.n:
                out[cam] = np.median(np.stack(imgs), axis=0).round().astype(np.uint8) if len(imgs) > 1 else imgs[0]
        return out
