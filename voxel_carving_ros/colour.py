"""Voxel colours from the views that see them: visibility by ray traversal through the occupancy.

A voxel's colour is the mean of its centre's pixels over the cameras whose line of sight leaves the
voxel without entering another occupied voxel (Amanatides-Woo traversal), i.e. the cameras that see
it past the reconstruction itself. Voxels no camera sees get the mean over all views that image them.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from .grid import VoxelGrid


@nb.njit(cache=True, nogil=True)
def _visible(occ, i, j, k, x, y, z, ex, ey, ez, origin, s):
    """Does the segment from the centre (x, y, z) of voxel (i, j, k) to the eye leave the grid unblocked?"""
    nx, ny, nz = occ.shape
    dx, dy, dz = ex - x, ey - y, ez - z
    step = np.empty(3, np.int64)
    tmax = np.empty(3)
    tdelta = np.empty(3)
    d = (dx, dy, dz)
    p = (x, y, z)
    idx = (i, j, k)
    for a in range(3):
        if d[a] > 0:
            step[a] = 1
            tmax[a] = (origin[a] + (idx[a] + 1) * s - p[a]) / d[a]
            tdelta[a] = s / d[a]
        elif d[a] < 0:
            step[a] = -1
            tmax[a] = (origin[a] + idx[a] * s - p[a]) / d[a]
            tdelta[a] = -s / d[a]
        else:
            step[a] = 0
            tmax[a] = 1e300
            tdelta[a] = 1e300
    ci, cj, ck = i, j, k
    while True:
        if tmax[0] <= tmax[1] and tmax[0] <= tmax[2]:
            a = 0
        elif tmax[1] <= tmax[2]:
            a = 1
        else:
            a = 2
        if tmax[a] >= 1.0:  # reached the eye
            return True
        tmax[a] += tdelta[a]
        if a == 0:
            ci += step[0]
        elif a == 1:
            cj += step[1]
        else:
            ck += step[2]
        if ci < 0 or ci >= nx or cj < 0 or cj >= ny or ck < 0 or ck >= nz:
            return True
        if occ[ci, cj, ck]:
            return False


@nb.njit(cache=True, parallel=True, nogil=True)
def _colour_kernel(occ, ijk, origin, s, P, eyes, images, sizes, out):
    C = P.shape[0]
    for n in nb.prange(ijk.shape[0]):
        i, j, k = ijk[n, 0], ijk[n, 1], ijk[n, 2]
        x = origin[0] + (i + 0.5) * s
        y = origin[1] + (j + 0.5) * s
        z = origin[2] + (k + 0.5) * s
        acc = np.zeros(3)
        acc_all = np.zeros(3)
        nvis = 0
        nall = 0
        for c in range(C):
            zc = P[c, 2, 0] * x + P[c, 2, 1] * y + P[c, 2, 2] * z + P[c, 2, 3]
            if zc <= 1e-12:
                continue
            u = (P[c, 0, 0] * x + P[c, 0, 1] * y + P[c, 0, 2] * z + P[c, 0, 3]) / zc
            v = (P[c, 1, 0] * x + P[c, 1, 1] * y + P[c, 1, 2] * z + P[c, 1, 3]) / zc
            col = int(np.floor(min(max(u, -2.0), sizes[c, 0] + 1.0) + 0.5))
            row = int(np.floor(min(max(v, -2.0), sizes[c, 1] + 1.0) + 0.5))
            if col < 0 or col >= sizes[c, 0] or row < 0 or row >= sizes[c, 1]:
                continue
            for ch in range(3):
                acc_all[ch] += images[c, row, col, ch]
            nall += 1
            if _visible(occ, i, j, k, x, y, z, eyes[c, 0], eyes[c, 1], eyes[c, 2], origin, s):
                for ch in range(3):
                    acc[ch] += images[c, row, col, ch]
                nvis += 1
        for ch in range(3):
            if nvis > 0:
                out[n, ch] = np.uint8(acc[ch] / nvis + 0.5)
            elif nall > 0:
                out[n, ch] = np.uint8(acc_all[ch] / nall + 0.5)
            else:
                out[n, ch] = 128


def colour_voxels(occupancy: np.ndarray, grid: VoxelGrid, ijk: np.ndarray, P: np.ndarray,
                  eyes: np.ndarray, images: list[np.ndarray]) -> np.ndarray:
    """RGB uint8 (N, 3) for the voxels `ijk` (N, 3), from RGB images of the cameras P (C, 3, 4)."""
    if len(images) != len(P) or len(eyes) != len(P):
        raise ValueError(f"colour_voxels: {len(images)} images and {len(eyes)} eyes for {len(P)} cameras")
    hmax = max(im.shape[0] for im in images)
    wmax = max(im.shape[1] for im in images)
    stack = np.zeros((len(images), hmax, wmax, 3), np.uint8)
    sizes = np.zeros((len(images), 2), np.int64)
    for c, im in enumerate(images):
        if im.ndim != 3 or im.shape[2] != 3:
            raise ValueError(f"colour_voxels: images[{c}] must be RGB (H, W, 3), got {im.shape}")
        stack[c, : im.shape[0], : im.shape[1]] = im
        sizes[c] = (im.shape[1], im.shape[0])
    out = np.zeros((len(ijk), 3), np.uint8)
    if len(ijk):
        _colour_kernel(occupancy, np.ascontiguousarray(ijk, dtype=np.int64), np.asarray(grid.origin),
                       grid.voxel_size, np.ascontiguousarray(P, dtype=np.float64),
                       np.ascontiguousarray(eyes, dtype=np.float64), stack, sizes, out)
    return out
