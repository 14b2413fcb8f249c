"""Space carving (Kutulakos & Seitz): multi-pass plane sweeps, then an exact-visibility check.

From a shape that contains the scene (the visual hull, or the whole volume), each round sweeps planes
along +x, -x, +y, -y, +z and -z. A sweep tests the surface voxels of each slice with only the cameras
that lie before the slice, so that what can hide a voxel from them lies in slices already swept.
Visibility is exact (item buffers, visibility.py, re-cast after each sweep), so the sweep's own slice
order no longer decides visibility and its voxels are tested in parallel. Rounds repeat until one
carves nothing; a round after the first re-tests only the voxels that gained views. A sweep needs
three views to refute a voxel. The sweeps may keep voxels that all views together refute; a final
GVC pass (gvc.py) tests them against all the cameras that see them until none is inconsistent.

The test is monotone (consistency.py): a voxel a sweep refutes with some of its views is refuted by
all of them, so every carve is one GVC would make, and both end at the same photo hull; the sweeps
are a different order of the same work, not a different answer.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..grid import VoxelGrid
from .gvc import carve, gvc, prepare, test_voxels
from .photo import CarveResult, Carry, PhotoTest, PhotoViews
from .projection import ray_frames
from .visibility import ItemBuffers, unique_ids

SWEEP_MIN_VIEWS = 3  # a sweep sees each voxel from a subset of its views: two alone do not refute it


def _camsets(centres: np.ndarray, axis: int, direction: int, grid: VoxelGrid) -> np.ndarray:
    """(slices, C) uint8: 1 where camera c lies strictly before the slice in the sweep direction."""
    lo = grid.origin[axis] + np.arange(grid.shape[axis]) * grid.voxel_size   # near face for +, far face for -
    centre = centres[None, :, axis]
    before = centre < lo[:, None] if direction > 0 else centre > lo[:, None] + grid.voxel_size
    return before.astype(np.uint8)


def _occupied(voxels: np.ndarray, occ: np.ndarray) -> np.ndarray:
    return voxels[occ.reshape(-1)[voxels] != 0]


def space_carving(views: PhotoViews, grid: VoxelGrid, start: np.ndarray, test: PhotoTest,
                  max_rounds: int = 100, hull: np.ndarray | None = None,
                  bufs: ItemBuffers | None = None, carry: Carry | None = None) -> CarveResult:
    """Carve `start` (uint8 occupancy, not modified) to its photo hull by plane sweeps + a GVC check.
    hull: the visual hull that calibrates the test (default: start); bufs: item buffers already cast
    on start (modified); carry: a stream's (gvc): the sweeps start from carry.todo, and the check
    tests only what the sweeps touched."""
    t0 = time.perf_counter()
    # exact visibility, kept exact by re-casting after each sweep
    occ, test, bufs = prepare("space_carving", views, grid, start, test, hull, bufs)
    centres, _ = ray_frames(views.P)
    sweeps = [(axis, direction, _camsets(centres, axis, direction, grid)) for axis in range(3) for direction in (1, -1)]
    flags = np.zeros(grid.size, np.uint8)
    # round 1 sweeps every voxel a view sees; later rounds, the voxels that gained views
    todo = None if carry is None else carry.todo
    candidates = bufs.owners() if todo is None else todo
    touched = [candidates]
    rounds = tested = carved = 0
    while rounds < max_rounds and len(candidates):
        changed = []
        for axis, _, camsets in sweeps:
            # Visibility comes from the buffers, exact for the shape at the sweep's start, so the voxels
            # of one sweep do not depend on each other's outcome and are tested at once.
            tested += int(np.count_nonzero(occ.reshape(-1)[candidates]))
            spare = None if carry is None else np.empty(len(candidates))
            ratio = test_voxels(views, bufs, occ, candidates, test, camsets, axis, SWEEP_MIN_VIEWS, spare)
            if carry is not None:  # with some of the views: the check below writes it with all
                carry.ratios[candidates] = ratio * test.scale
                carry.spare[candidates] = spare * test.scale
            now = candidates[ratio > 1.0]
            if not len(now):
                continue
            carved += len(now)
            exposed = carve(bufs, occ, now, flags)  # re-cast: the next sweep sees what this one opened
            changed.append(exposed)
            touched.append(exposed)
            candidates = _occupied(unique_ids(np.concatenate([candidates, exposed]), flags), occ)
        rounds += 1
        if not changed:
            break
        candidates = _occupied(unique_ids(np.concatenate(changed), flags), occ)
    t1 = time.perf_counter()
    check = None if todo is None else _occupied(unique_ids(np.concatenate(touched), flags), occ)
    final = gvc(views, grid, occ, dataclasses.replace(test, calibrate=False), bufs=bufs,
                carry=None if carry is None else dataclasses.replace(carry, todo=check))
    final.timings = {"sweeps": t1 - t0, **{f"check_{k}": v for k, v in final.timings.items()}}
    final.rounds, final.tested, final.carved = rounds, tested + final.tested, carved + final.carved
    return final
