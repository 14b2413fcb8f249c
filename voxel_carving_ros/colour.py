"""Voxel colours from the views that see them: visibility from per-camera depth (item) buffers.

Each surface voxel is splatted into every camera's depth buffer over its projected footprint; a
voxel is visible in a camera when its depth at its centre's pixel is within `tol` voxels of the
nearest depth there. Its colour is the mean of its centre's pixels over those cameras (voxels no
camera sees get the mean over all views that image them). Interior voxels never reach a buffer:
a surface voxel always lies in front of them.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from .grid import VoxelGrid

_Z_MIN = 1e-9


@nb.njit(cache=True, nogil=True, parallel=True)
def _depth_kernel(centres, P, fx, sizes, half_s, zbuf):
    for c in nb.prange(P.shape[0]):  # one camera per thread: no write races on its buffer
        w, h = sizes[c, 0], sizes[c, 1]
        for n in range(centres.shape[0]):
            x, y, z = centres[n, 0], centres[n, 1], centres[n, 2]
            zc = P[c, 2, 0] * x + P[c, 2, 1] * y + P[c, 2, 2] * z + P[c, 2, 3]
            if zc <= _Z_MIN:
                continue
            u = (P[c, 0, 0] * x + P[c, 0, 1] * y + P[c, 0, 2] * z + P[c, 0, 3]) / zc
            v = (P[c, 1, 0] * x + P[c, 1, 1] * y + P[c, 1, 2] * z + P[c, 1, 3]) / zc
            hw = half_s * fx[c] / zc
            c0 = int(np.floor(max(u - hw, -1.0) + 0.5))
            c1 = int(np.floor(min(u + hw, w + 0.0) + 0.5))
            r0 = int(np.floor(max(v - hw, -1.0) + 0.5))
            r1 = int(np.floor(min(v + hw, h + 0.0) + 0.5))
            for row in range(max(r0, 0), min(r1, h - 1) + 1):
                for col in range(max(c0, 0), min(c1, w - 1) + 1):
                    if zc < zbuf[c, row, col]:
                        zbuf[c, row, col] = zc


@nb.njit(cache=True, nogil=True, parallel=True)
def _colour_kernel(centres, P, sizes, zbuf, tol, images, out):
    C = P.shape[0]
    for n in nb.prange(centres.shape[0]):
        x, y, z = centres[n, 0], centres[n, 1], centres[n, 2]
        acc = np.zeros(3)
        acc_all = np.zeros(3)
        nvis = 0
        nall = 0
        for c in range(C):
            zc = P[c, 2, 0] * x + P[c, 2, 1] * y + P[c, 2, 2] * z + P[c, 2, 3]
            if zc <= _Z_MIN:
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
            if zc <= zbuf[c, row, col] + tol:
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


class ColourBuffers:
    """Image stack and depth buffers kept between frame sets (allocating ~20 MB a frame costs more
    than the colouring itself under load). One user at a time."""

    def __init__(self):
        self.images = None
        self.zbuf = None

    def get(self, n: int, hmax: int, wmax: int) -> tuple[np.ndarray, np.ndarray]:
        if self.images is None or self.images.shape != (n, hmax, wmax, 3):
            self.images = np.zeros((n, hmax, wmax, 3), np.uint8)
            self.zbuf = np.empty((n, hmax, wmax), np.float32)
        return self.images, self.zbuf


def _focal_lengths(P: np.ndarray) -> np.ndarray:
    # focal length in pixels from P = lambda K R: |M0 x M2| / |M2|^2 = fx (for zero skew), any lambda
    return np.array([np.linalg.norm(np.cross(Pc[0, :3], Pc[2, :3])) / np.dot(Pc[2, :3], Pc[2, :3]) for Pc in P])


def depth_buffers(centres: np.ndarray, voxel_size: float, P: np.ndarray, sizes: np.ndarray,
                  out: np.ndarray | None = None) -> np.ndarray:
    """(C, Hmax, Wmax) float32 nearest z_cam of the voxels (cubes of `voxel_size`) in each view."""
    hmax, wmax = int(sizes[:, 1].max()), int(sizes[:, 0].max())
    zbuf = np.empty((len(P), hmax, wmax), np.float32) if out is None else out
    zbuf.fill(np.inf)
    _depth_kernel(centres, P, _focal_lengths(P), sizes, 0.5 * voxel_size, zbuf)
    return zbuf


def colour_voxels(grid: VoxelGrid, ijk: np.ndarray, P: np.ndarray, images: list[np.ndarray],
                  tol_voxels: float = 0.75, buffers: ColourBuffers | None = None) -> np.ndarray:
    """RGB uint8 (N, 3) for the surface voxels `ijk` (N, 3), from RGB images of the cameras P (C, 3, 4)."""
    if len(images) != len(P):
        raise ValueError(f"colour_voxels: {len(images)} images for {len(P)} cameras")
    for c, im in enumerate(images):
        if im.ndim != 3 or im.shape[2] != 3:
            raise ValueError(f"colour_voxels: images[{c}] must be RGB (H, W, 3), got {im.shape}")
    hmax = max(im.shape[0] for im in images)
    wmax = max(im.shape[1] for im in images)
    stack, zbuf = (buffers or ColourBuffers()).get(len(images), hmax, wmax)
    sizes = np.zeros((len(images), 2), np.int64)
    for c, im in enumerate(images):
        stack[c, : im.shape[0], : im.shape[1]] = im
        sizes[c] = (im.shape[1], im.shape[0])
    out = np.zeros((len(ijk), 3), np.uint8)
    if len(ijk):
        P = np.ascontiguousarray(P, dtype=np.float64)
        centres = np.ascontiguousarray(grid.centres(ijk), dtype=np.float64)
        depth_buffers(centres, grid.voxel_size, P, sizes, out=zbuf)
        _colour_kernel(centres, P, sizes, zbuf, tol_voxels * grid.voxel_size, stack, out)
    return out
