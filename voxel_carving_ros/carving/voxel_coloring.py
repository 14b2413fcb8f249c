"""Voxel coloring (Seitz & Dyer): one pass in a depth order that no camera's occlusions contradict.

The ordinal visibility constraint: there is an order of the scene's points such that a point can hide
another in some view only if it comes first. It holds when the working volume lies outside the convex
hull of the camera centres, and then (both being convex) a plane separates them: with its normal n
pointing to the cameras, a point P between camera c and a point Q has n.P > n.Q (P lies on the segment
from c, where n.c > n.Q, to Q). Layers of equal n.x, nearest the cameras first, are that order. A
view sees a voxel when no kept voxel of an earlier layer claimed the pixel of its centre; the voxel is
tested with the views that see it (consistency.py), and if kept claims its cover rectangle. Voxels no
view sees are kept (unseen space belongs to the photo hull). Each decision depends only on the voxels
kept in earlier layers, and the layers are anchored to the grid, so a start that holds the one-pass
result gives that result again.
"""
from __future__ import annotations

import time

import numpy as np

from ..errors import InputError
from ..grid import VoxelGrid, box_corners, surface_indices
from .gvc import calibrated, surface_colours
from .photo import CarveResult, PhotoTest, PhotoViews
from .projection import ray_frames
from .sweep import bucket_order, layers_kernel
from .visibility import ItemBuffers


class OrdinalVisibilityError(InputError):
    """The rig and volume do not allow voxel coloring's single depth-ordered pass."""


def separating_plane(centres: np.ndarray, lo, hi) -> np.ndarray | None:
    """Unit normal n with min_c n.c > max over the box [lo, hi] of n.x, or None when none exists.

    Axis directions are tried first (their layers are voxel slices); otherwise the nearest points of
    the two convex hulls give the normal (Frank-Wolfe on their Minkowski difference), checked exactly."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = box_corners(lo, hi)

    def separates(n):
        return float(np.min(centres @ n)) > float(np.max(corners @ n)) + 1e-9 * max(1.0, float(np.abs(hi - lo).max()))

    best = None
    for axis in range(3):
        for sign in (1.0, -1.0):
            n = np.zeros(3)
            n[axis] = sign
            gap = float(np.min(centres @ n) - np.max(corners @ n))
            if separates(n) and (best is None or gap > best[0]):
                best = (gap, n)
    if best is not None:
        return best[1]
    diff = (centres[:, None, :] - corners[None, :, :]).reshape(-1, 3)
    x = diff.mean(0)
    for it in range(4000):  # min-norm point of conv(diff): its direction separates when it is not 0
        d = diff[np.argmin(diff @ x)] - x
        dd = float(d @ d)
        if dd < 1e-30:
            break
        step = min(max(-float(x @ d) / dd, 0.0), 1.0)
        if step == 0.0:
            break
        x = x + step * d
    norm = float(np.linalg.norm(x))
    if norm > 0 and separates(x / norm):
        return x / norm
    return None


def check_ordinal_visibility(centres: np.ndarray, grid: VoxelGrid) -> np.ndarray:
    """The separating plane's normal, or OrdinalVisibilityError saying why voxel coloring cannot run."""
    n = separating_plane(centres, grid.min, grid.max)
    if n is None:
        inside = np.all((centres >= grid.min) & (centres <= grid.max), axis=1)
        why = (f"{int(inside.sum())} camera(s) inside the working volume" if inside.any() else
               "the working volume intersects the convex hull of the camera centres (cameras around it)")
        raise OrdinalVisibilityError(
            f"method voxel_coloring: the ordinal visibility constraint does not hold for this rig: {why}, so no "
            f"single depth order agrees with every view's occlusions; use space_carving or gvc, or put all "
            f"cameras on one side of a plane that does not cut the volume")
    return n


def voxel_coloring(views: PhotoViews, grid: VoxelGrid, start: np.ndarray, test: PhotoTest,
                   hull: np.ndarray | None = None, bufs: ItemBuffers | None = None) -> CarveResult:
    """One pass over `start` (uint8 occupancy, not modified) in the rig's depth order.
    hull: the visual hull that calibrates the test (default: start); bufs: unused (the pass keeps its
    own visibility masks), for the methods' common signature."""
    if start.shape != grid.shape:
        raise ValueError(f"voxel_coloring: start occupancy {start.shape} does not match the grid {grid.shape}")
    t0 = time.perf_counter()
    centres, _ = ray_frames(views.P)
    n = check_ordinal_visibility(centres, grid)
    occ = np.ascontiguousarray(start, dtype=np.uint8).copy()
    test = calibrated(views, grid, start if hull is None else hull, test)
    ijk = np.argwhere(occ).astype(np.int64)
    # layer = voxel slab of n.x, nearest the cameras (largest n.x) first
    key = grid.centres(ijk) @ n
    # slabs anchored to the grid, not to the start, so that any start gives the same layers
    corners = np.array([[a, b, c] for a in (grid.min[0], grid.max[0]) for b in (grid.min[1], grid.max[1])
                        for c in (grid.min[2], grid.max[2])])
    top = float((corners @ n).max())
    layer = np.floor((top - key) / grid.voxel_size + 1e-9).astype(np.int64)
    n_layers = int(layer.max()) + 1 if len(layer) else 0
    order, starts = bucket_order(layer, n_layers)
    marks = np.zeros(views.gate.shape, np.uint8)
    counts = np.zeros(2, np.int64)
    layers_kernel(ijk, order, starts, occ, marks, views.images, views.gate, views.P, views.sizes, views.fx,
                  np.asarray(grid.origin), grid.voxel_size, *test.args(), counts)
    t1 = time.perf_counter()
    # colours with exact visibility on the result
    bufs = ItemBuffers(views.P, views.sizes, views.gate, grid.origin, grid.voxel_size)
    bufs.cast(occ, surface_indices(occ))
    rgb = surface_colours(views, grid, bufs, occ, test)
    result = CarveResult(occ, rgb, rounds=1, tested=int(counts[0]), carved=int(counts[1]),
                         timings={"sweep": t1 - t0, "colour": time.perf_counter() - t1})
    result.test = test
    return result
