"""Moving scenes: the temporal state of one stream, and where each frame set's carving starts.

Visual hull: a cell of the octree where no camera's mask changed since the previous frame set keeps
the previous hull's voxels (carving/visual_hull.py), so only what changed is carved, and the result
is the hull carved from scratch, voxel for voxel.

Photo methods (Prock & Dyer; Dyer's survey, dynamic scenes): the previous result dilated by
seed_radius is the seed, and the carving starts from the hull inside it instead of from the whole
hull. Silhouette pixels (without silhouettes: pixels that changed since the previous frame set) that
the start does not cover come from something new or from motion beyond the bound: the hull in the
blocks that project onto them joins the start in the same frame set (carving/seeding.py).

Why this is the answer carving from scratch gives: the photo test is monotone (carving/consistency.py),
so carving from any start between the photo hull and the visual hull ends at the photo hull. The
start holds the photo hull when it moved at most seed_radius or is new and unexplained in some view;
what neither reveals (something new hidden behind others in every camera) is the tolerance.

Carved from scratch instead: the first frame set, after reset() (the node's ~/reset, a parameter
change), after a gap longer than seed_max_gap, when stamps go back, and when the unexplained share
passes seed_reset_share (seeding would save nothing).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .carving import seeding
from .grid import VoxelGrid, surface_indices


@dataclass
class SeedReport:
    """What seeding did for one frame set."""

    seeded: bool
    reason: str = ""                # why it was carved from scratch
    seed_share: float = 1.0         # seed voxels / grid voxels (1 from scratch)
    unexplained_share: float = 0.0  # unexplained silhouette (or changed) cells / silhouette cells
    detections: int = 0             # voxels added for unexplained pixels
    start_voxels: int = 0           # voxels the carving started from
    timings: dict = field(default_factory=dict)  # ms per step


class StreamState:
    """The temporal state of one stream: its previous result, hull, masks or images, stamp; counters."""

    def __init__(self, grid: VoxelGrid):
        self.grid = grid
        self.previous: np.ndarray | None = None  # the method's result
        self.hull: np.ndarray | None = None      # the visual hull, and the masks it came from
        self.masks: np.ndarray | None = None
        self.images: list[np.ndarray] | None = None  # undistorted images (change detection without masks)
        self.stamp: float | None = None
        self.frames = self.seeded_frames = self.resets = self.detections = 0
        self.last: SeedReport | None = None
        self._reason = "first frame set"

    def reset(self, reason: str) -> None:
        """Carve the next frame set from scratch (and say why)."""
        self.previous = self.hull = self.masks = self.images = self.stamp = None
        self._reason = reason

    def scratch_reason(self, dynamic: bool, stamp: float | None, max_gap: float) -> str:
        """Why the next frame set cannot be seeded ('' when it can)."""
        if not dynamic:
            return "dynamic off"
        if self.previous is None:
            return self._reason
        if stamp is not None and self.stamp is not None:
            if stamp < self.stamp:
                return f"stamp went back {self.stamp - stamp:.3f} s"
            if stamp - self.stamp > max_gap:
                return f"gap {stamp - self.stamp:.3f} s > seed_max_gap {max_gap:g} s"
        return ""

    def commit(self, occupancy: np.ndarray, hull: np.ndarray, masks: np.ndarray | None, images, stamp: float | None,
               report: SeedReport) -> None:
        """Keep what the next frame set starts from (masks: copied, the stack's buffers are reused)."""
        self.previous, self.hull, self.images, self.stamp = occupancy, hull, images, stamp
        if masks is None:
            self.masks = None
        elif self.masks is None or self.masks.shape != masks.shape:
            self.masks = masks.copy()
        else:
            np.copyto(self.masks, masks)
        # a reset: a frame set carved from scratch after the first, while seeding is on
        self.resets += self.frames > 0 and not report.seeded and report.reason != "dynamic off"
        self.frames += 1
        self.seeded_frames += report.seeded
        self.detections += report.detections
        self.last = report


def seed_voxels(grid: VoxelGrid, radius: float) -> int:
    """seed_radius in voxels (rounded up: the seed must hold the motion bound)."""
    return int(math.ceil(radius / grid.voxel_size - 1e-9))


def changed_pixels(images: list[np.ndarray], before: list[np.ndarray], threshold: float) -> np.ndarray:
    """(C, H, W) uint8: 1 where a pixel's colour changed by more than `threshold` in some channel."""
    import cv2

    return np.stack([(cv2.absdiff(a, b).max(axis=2) > threshold).astype(np.uint8) for a, b in zip(images, before)])


def photo_start(state: StreamState, hull: np.ndarray, P: np.ndarray, sizes: np.ndarray, grid: VoxelGrid,
                foreground: np.ndarray, radius: float, reset_share: float) -> tuple[np.ndarray, SeedReport]:
    """Where a photo method starts on a seeded frame set: the hull inside the previous result dilated
    by `radius` metres, plus the hull in the blocks that project onto foreground pixels (silhouettes,
    or changed pixels) that start leaves unexplained and the hull connected to those; the hull itself
    when the unexplained share passes reset_share."""
    seed = seeding.dilate(state.previous, seed_voxels(grid, radius))
    start = hull & seed
    bad, share = seeding.unexplained(surface_indices(start), P, sizes, grid, foreground)
    if share > reset_share:
        return hull, SeedReport(False, f"unexplained {share:.2f} > seed_reset_share {reset_share:g}",
                                1.0, share, 0, int(hull.sum()))
    found = seeding.detection_blocks(bad, P, sizes, grid)
    added = seeding.add_detections(start, hull, found, seeding.BLOCK) if found.any() else 0
    return start, SeedReport(True, "", float(seed.sum()) / grid.size, share, int(added), int(start.sum()))
