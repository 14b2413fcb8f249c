"""Space carving (Kutulakos & Seitz): multi-pass plane sweeps, then an exact-visibility check.

From a shape that contains the scene (the visual hull, or the whole volume), each round sweeps planes
along +x, -x, +y, -y, +z and -z. A sweep visits the voxel slices in order and tests the surface voxels
of a slice with only the cameras that lie before the slice (every voxel that could hide one of them
from those cameras lies in a slice already visited, whose voxels mark the pixels they cover). Rounds
repeat until one carves nothing. The sweeps test each voxel with a subset of its views, so their
result may keep voxels that all views together refute; a final GVC pass (gvc.py) tests every surface
voxel against all the cameras that see it, with exact visibility, until none is inconsistent: the
result is the photo hull, not a sweep artefact.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..grid import VoxelGrid, surface_indices
from .gvc import with_neighbours, calibrated, depth_tolerance, gvc
from .photo import CarveResult, PhotoTest, PhotoViews
from .projection import ray_frames
from .sweep import bucket_order, layers_kernel
from .visibility import ItemBuffers

SWEEP_MIN_VIEWS = 3  # a sweep sees each voxel from a subset of its views: two alone do not refute it


def _camsets(centres: np.ndarray, axis: int, direction: int, grid: VoxelGrid) -> np.ndarray:
    """Bitmask per slice of the cameras strictly before it in the sweep direction."""
    n = grid.shape[axis]
    lo = grid.origin[axis] + np.arange(n) * grid.voxel_size   # near face for +, far face for -
    sets = np.zeros(n, np.int64)
    for c, centre in enumerate(centres[:, axis]):
        before = centre < lo if direction > 0 else centre > lo + grid.voxel_size
        sets[before] |= np.int64(1) << c
    return sets


def sweep_round(views: PhotoViews, grid: VoxelGrid, occ: np.ndarray, test: PhotoTest, centres: np.ndarray,
                bufs: ItemBuffers, flags: np.ndarray) -> tuple:
    """Six plane sweeps over `occ` (carved in place, `bufs` kept exact); returns (tested, carved)."""
    counts = np.zeros(2, np.int64)
    # the surface and the layer under it: what a round can reach (the rest waits for the next round)
    surface = surface_indices(occ)
    shell = with_neighbours(np.ravel_multi_index(tuple(surface.T), grid.shape).astype(np.int64), occ, flags) \
        if len(surface) else np.zeros(0, np.int64)
    ijk = np.stack(np.unravel_index(shell, grid.shape), axis=1).astype(np.int64)
    carved = np.empty(len(ijk), np.int64)
    dz = depth_tolerance(views.P, grid.voxel_size)
    marks = np.empty(views.gate.shape, np.uint8)
    for axis in range(3):
        order, starts = bucket_order(np.ascontiguousarray(ijk[:, axis]), grid.shape[axis])
        for direction in (1, -1):
            layer_ids = np.arange(grid.shape[axis])[::direction].copy()
            marks.fill(0)
            before = int(counts[1])
            layers_kernel(ijk, order, starts, layer_ids, _camsets(centres, axis, direction, grid), True, occ, marks,
                          bufs.owner, bufs.tent, dz, views.images, views.gate, views.P, views.sizes, views.fx,
                          np.asarray(grid.origin), grid.voxel_size, test.test, test.tau2, test.noise2, test.fmax,
                          test.outliers, SWEEP_MIN_VIEWS, counts, carved)
            bufs.recast(occ, carved[before:counts[1]])  # the next sweep sees what this one opened
    return int(counts[0]), int(counts[1])


def space_carving(views: PhotoViews, grid: VoxelGrid, start: np.ndarray, test: PhotoTest,
                  max_rounds: int = 100) -> CarveResult:
    """Carve `start` (uint8 occupancy, not modified) to its photo hull by plane sweeps + a GVC check."""
    if start.shape != grid.shape:
        raise ValueError(f"space_carving: start occupancy {start.shape} does not match the grid {grid.shape}")
    t0 = time.perf_counter()
    occ = np.ascontiguousarray(start, dtype=np.uint8).copy()
    centres, _ = ray_frames(views.P)
    # exact visibility, kept exact by re-casting after each sweep; on top of it the sweep's marks
    bufs = ItemBuffers(views.P, views.sizes, views.gate, grid.origin, grid.voxel_size)
    bufs.cast(occ, surface_indices(occ))
    test = calibrated(views, grid, occ, bufs, test)
    flags = np.zeros(grid.size, np.uint8)
    rounds = tested = carved = 0
    while rounds < max_rounds:
        n_tested, n_carved = sweep_round(views, grid, occ, test, centres, bufs, flags)
        rounds += 1
        tested += n_tested
        carved += n_carved
        if n_carved == 0:
            break
    t1 = time.perf_counter()
    final = gvc(views, grid, occ, dataclasses.replace(test, calibrate=False))
    final.timings = {"sweeps": t1 - t0, **{f"check_{k}": v for k, v in final.timings.items()}}
    final.rounds, final.tested, final.carved = rounds, tested + final.tested, carved + final.carved
    final.check_carved = final.carved - carved
    return final
