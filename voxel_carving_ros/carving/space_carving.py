"""Space carving (Kutulakos & Seitz): multi-pass plane sweeps, then an exact-visibility check.

From a shape that contains the scene (the visual hull, or the whole volume), each round sweeps planes
along +x, -x, +y, -y, +z and -z. A sweep visits the voxel slices in order and tests the surface voxels
of a slice with only the cameras that lie before the slice, so that what can hide a voxel from them
lies in a slice already visited; visibility is exact (item buffers, visibility.py, re-cast after each
sweep). Rounds repeat until one carves nothing; a round after the first re-tests only what the last
one changed. A sweep needs three views to refute a voxel (it sees each from a subset of its views,
and two alone eroded true surface). The sweeps may keep voxels that all views together refute; a
final GVC pass (gvc.py) tests every surface voxel against all the cameras that see it, with exact
visibility, until none is inconsistent: the result is the photo hull, not a sweep artefact.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..grid import VoxelGrid, surface_indices
from .gvc import calibrated, changed_voxels, depth_tolerance, gvc, with_neighbours
from .photo import CarveResult, PhotoTest, PhotoViews
from .projection import ray_frames
from .sweep import bucket_order, layers_kernel
from .visibility import ItemBuffers

SWEEP_MIN_VIEWS = 3  # a sweep sees each voxel from a subset of its views: two alone do not refute it


def _camsets(centres: np.ndarray, axis: int, direction: int, grid: VoxelGrid) -> np.ndarray:
    """(slices, C) uint8: 1 where camera c lies strictly before the slice in the sweep direction."""
    lo = grid.origin[axis] + np.arange(grid.shape[axis]) * grid.voxel_size   # near face for +, far face for -
    centre = centres[None, :, axis]
    before = centre < lo[:, None] if direction > 0 else centre > lo[:, None] + grid.voxel_size
    return before.astype(np.uint8)


def sweep_round(views: PhotoViews, grid: VoxelGrid, occ: np.ndarray, test: PhotoTest, centres: np.ndarray,
                bufs: ItemBuffers, candidates: np.ndarray) -> tuple:
    """Six plane sweeps over the `candidates` (linear indices) of `occ`, carved in place with `bufs`
    kept exact; returns (tested, carved linear indices)."""
    counts = np.zeros(2, np.int64)
    ijk = np.stack(np.unravel_index(candidates, grid.shape), axis=1).astype(np.int64)
    carved = np.empty(len(ijk), np.int64)
    dz = depth_tolerance(views.P, grid.voxel_size)
    marks = np.zeros((1, 1, 1), np.uint8)  # unused: the buffers' depth test is the visibility
    for axis in range(3):
        order, starts = bucket_order(np.ascontiguousarray(ijk[:, axis]), grid.shape[axis])
        for direction in (1, -1):
            layer_ids = np.arange(grid.shape[axis])[::direction].copy()
            before = int(counts[1])
            layers_kernel(ijk, order, starts, layer_ids, _camsets(centres, axis, direction, grid), True, occ, marks,
                          bufs.owner, bufs.tent, dz, views.images, views.gate, views.P, views.sizes, views.fx,
                          np.asarray(grid.origin), grid.voxel_size, test.test, test.tau2, test.noise2, test.fmax,
                          test.outliers, SWEEP_MIN_VIEWS, counts, carved)
            bufs.recast(occ, carved[before:counts[1]])  # the next sweep sees what this one opened
    return int(counts[0]), carved[:counts[1]]


def space_carving(views: PhotoViews, grid: VoxelGrid, start: np.ndarray, test: PhotoTest,
                  max_rounds: int = 100) -> CarveResult:
    """Carve `start` (uint8 occupancy, not modified) to its photo hull by plane sweeps + a GVC check."""
    if start.shape != grid.shape:
        raise ValueError(f"space_carving: start occupancy {start.shape} does not match the grid {grid.shape}")
    t0 = time.perf_counter()
    occ = np.ascontiguousarray(start, dtype=np.uint8).copy()
    centres, _ = ray_frames(views.P)
    # exact visibility, kept exact by re-casting after each sweep
    bufs = ItemBuffers(views.P, views.sizes, views.gate, grid.origin, grid.voxel_size)
    bufs.cast(occ, surface_indices(occ))
    test = calibrated(views, grid, occ, bufs, test)
    flags = np.zeros(grid.size, np.uint8)
    # round 1 sweeps the surface and the layer under it; a later round only what the last one changed
    # (a voxel's test depends on its pixels and its neighbours, which only a carve nearby changes)
    surface = surface_indices(occ)
    candidates = with_neighbours(np.ravel_multi_index(tuple(surface.T), grid.shape).astype(np.int64), occ, flags) \
        if len(surface) else np.zeros(0, np.int64)
    rounds = tested = carved = 0
    while rounds < max_rounds and len(candidates):
        n_tested, carved_now = sweep_round(views, grid, occ, test, centres, bufs, candidates)
        rounds += 1
        tested += n_tested
        carved += len(carved_now)
        if not len(carved_now):
            break
        candidates = changed_voxels(views, bufs, occ, carved_now, flags)
    t1 = time.perf_counter()
    final = gvc(views, grid, occ, dataclasses.replace(test, calibrate=False))
    final.timings = {"sweeps": t1 - t0, **{f"check_{k}": v for k, v in final.timings.items()}}
    final.rounds, final.tested, final.carved = rounds, tested + final.tested, carved + final.carved
    final.check_carved = final.carved - carved
    return final
