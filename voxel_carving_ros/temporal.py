"""Moving scenes: the temporal state of one stream, and where each frame set's carving starts.

Photo methods (Prock & Dyer; Dyer's survey, dynamic scenes): the previous result dilated by
seed_radius is the seed, and the carving starts from the hull inside it instead of from the whole
hull. What is new, or moved farther than the bound, is found in the same frame set and joins the
start (SeededStart, carving/seeding.py).

Why this is the answer carving from scratch gives: the photo test is monotone (carving/consistency.py),
so carving from any start between the photo hull and the visual hull ends at the photo hull, and
from a smaller start at a part of it: seeded never has a voxel scratch lacks. The start holds the
photo hull when what moved moved at most seed_radius or is found as new; space a moving body hides
reaches along rays beyond that, and something new hidden behind others in every camera is found by
nothing: that is the residual (README, moving scenes).

The visual hull is carved from scratch every frame set: the octree costs about a millisecond at 128^3,
less than any bookkeeping of what changed (README, moving scenes).

Carved from scratch instead of seeded: the first frame set, after reset() (the node's ~/reset, a
parameter change), after a gap longer than seed_max_gap, when stamps go back, when the unexplained
share passes seed_reset_share, and for a while when the seed holds nearly all of the hull (SEED_WORTH:
seeding would save nothing).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .carving import seeding
from .carving.photo import PhotoViews
from .carving.visibility import ItemBuffers
from .grid import VoxelGrid, surface_indices


@dataclass
class SeedReport:
    """What seeding did for one frame set."""

    seeded: bool
    reason: str = ""                # why it was carved from scratch
    reset: bool = False             # from scratch by a reset rule (not: dynamic off, visual_hull, no gain)
    seed_share: float = 1.0         # seed voxels / grid voxels (1 from scratch)
    unexplained_share: float = 0.0  # unexplained silhouette (or changed) cells / silhouette cells
    detections: int = 0             # voxels added for unexplained pixels
    start_voxels: int = 0           # voxels the carving started from


class StreamState:
    """The temporal state of one stream: its previous result and stamp, the images a photo method
    without silhouettes saw (copied: the caller's buffers may be reused), and counters."""

    def __init__(self):
        self.previous: np.ndarray | None = None  # the method's result
        self.hull: np.ndarray | None = None      # and the visual hull it was carved from
        self.images: np.ndarray | None = None    # PhotoViews.images / .gate of the previous frame set
        self.gate: np.ndarray | None = None
        self.stamp: float | None = None
        self.frames = self.seeded_frames = self.resets = self.detections = 0
        self.pause = 0  # frame sets left carved from scratch because the seed held nearly all of the hull
        self._reason = "first frame set"

    def reset(self, reason: str) -> None:
        """Carve the next frame set from scratch (and say why)."""
        self.previous = self.hull = self.images = self.gate = self.stamp = None
        self.pause = 0
        self._reason = reason

    def begin(self, dynamic: bool, stamp: float | None, max_gap: float) -> tuple[str, bool]:
        """Once per frame set, before carving: why it is not seeded ('' when it is), and whether that is
        a reset."""
        if not dynamic:
            return "dynamic off", False
        if self.previous is None:
            return self._reason, True
        if stamp is not None and self.stamp is not None:
            if stamp < self.stamp:
                self.pause = 0
                return f"stamp went back {self.stamp - stamp:.3f} s", True
            if stamp - self.stamp > max_gap:
                self.pause = 0
                return f"gap {stamp - self.stamp:.3f} s > seed_max_gap {max_gap:g} s", True
        if self.pause:
            self.pause -= 1
            return f"seeding paused ({self.pause} more frame sets): the seed held nearly all of the hull", False
        return "", False

    def commit(self, occupancy: np.ndarray, hull: np.ndarray, views: PhotoViews | None, stamp: float | None,
               report: SeedReport) -> None:
        """Keep what the next frame set starts from."""
        self.previous, self.hull, self.stamp = occupancy, hull, stamp
        if views is None or views.has_silhouettes:  # the images are needed only to see what changed
            self.images = self.gate = None
        elif self.images is None or self.images.shape != views.images.shape:
            self.images, self.gate = views.images.copy(), views.gate.copy()
        else:
            np.copyto(self.images, views.images)
            np.copyto(self.gate, views.gate)
        self.resets += report.reset and self.frames > 0
        self.frames += 1
        self.seeded_frames += report.seeded
        self.detections += report.detections


def seed_voxels(grid: VoxelGrid, radius: float) -> int:
    """seed_radius in voxels (rounded up: the seed must hold the motion bound)."""
    return int(math.ceil(radius / grid.voxel_size - 1e-9))


# Seeding pays when the start is a part of the hull: a seed holding more than SEED_WORTH of it (the
# photo hull is the hull, nearly: convex textured bodies) costs its bookkeeping and saves nothing, so
# the stream then carves from scratch for the next PAUSE frame sets before it tries again (the frame
# that found it is carved from scratch too). Same answer either way.
SEED_WORTH = 0.9
PAUSE = 8

# Without silhouettes, a pixel changed when a channel moved by more than this many noise sigmas (of
# the difference of two frames, sqrt(2) sigma) plus a margin.
CHANGE_SIGMAS = 4.0
CHANGE_MARGIN = 8.0


class SeededStart:
    """Where a photo method starts on a seeded frame set.

    The start is the hull inside the previous result dilated by seed_radius. What moved farther or is
    new is found two ways, and the hull connected to what is found (with silhouettes) joins the start:
    - hull voxels outside the previous hull dilated by seed_radius: the hull only grows there when a
      silhouette grew, so something came (this also finds a moved body whose pixels hull voxels that
      the photo method will carve cover in every view);
    - foreground pixels (silhouettes; without them, pixels that changed since the previous frame set)
      whose ray misses the start, but not the hull: the hull in the blocks they project from.
    """

    def __init__(self, state: StreamState, views: PhotoViews, hull: np.ndarray, grid: VoxelGrid, params,
                 noise_sigma: float):
        self.bufs: ItemBuffers | None = None
        self.start = hull
        r = seed_voxels(grid, params.seed_radius)
        n_hull = np.count_nonzero(hull)
        if not views.has_silhouettes:
            if state.images is None or state.images.shape != views.images.shape:
                self.report = SeedReport(False, "no previous images", True, start_voxels=n_hull)
                return
            threshold = CHANGE_SIGMAS * math.sqrt(2.0) * noise_sigma + CHANGE_MARGIN
            foreground = seeding.changed_pixels(views.images, views.gate, state.images, state.gate, threshold)
        else:
            foreground = views.gate
        # one dilation for two: 2 = the previous result, 1 = the rest of its hull (the result lies in it)
        grown = seeding.dilate(state.hull + state.previous, r)
        seed = grown >= 2
        start = hull & seed
        n_start = np.count_nonzero(start)
        if n_start > SEED_WORTH * n_hull:
            state.pause = PAUSE
            self.report = SeedReport(False, f"the seed holds {n_start / max(n_hull, 1):.0%} of the hull: from "
                                            f"scratch for {PAUSE} frame sets", start_voxels=n_hull)
            return
        self.start = start
        added = 0
        if views.has_silhouettes:
            new = hull & (grown == 0)
            if new.any():
                added += int(seeding.add_detections(start, hull, seeding.NO_BLOCKS, seeding.BLOCK, True, new))
        self.bufs = ItemBuffers(views.P, views.sizes, views.gate, grid.origin, grid.voxel_size)
        self.bufs.cast(start, surface_indices(start))
        bad, total = seeding.unexplained(foreground, self.bufs.owner)
        if bad.any():
            bad = seeding.within_reach(bad, surface_indices(hull), views.P, views.sizes, grid)
        share = float(np.count_nonzero(bad)) / total if total else 0.0
        if share > params.seed_reset_share:
            self.start, self.bufs = hull, None
            self.report = SeedReport(False, f"unexplained {share:.2f} > seed_reset_share {params.seed_reset_share:g}",
                                     True, 1.0, share, 0, n_hull)
            return
        found = seeding.detection_blocks(bad, views.P, views.sizes, grid)
        if found.any():
            more = int(seeding.add_detections(start, hull, found, seeding.BLOCK, views.has_silhouettes))
            if more:
                self.bufs.cast(start, surface_indices(start))
            added += more
        self.report = SeedReport(True, "", False, np.count_nonzero(seed) / grid.size, share, added,
                                 int(np.count_nonzero(start)))
