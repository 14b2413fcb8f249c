"""Voxel colours from the views that see them: visibility from per-camera depth (item) buffers.

Each surface voxel is splatted into every camera's depth buffer over its projected footprint; a
voxel is visible in a camera when its depth at its centre's pixel is within `tol` voxels of the
nearest depth there. Its colour is the mean of its centre's pixels over those cameras (a voxel no
camera sees within `tol`, grazing, takes the views where it is least hidden). Interior voxels never
reach a buffer: a surface voxel always lies in front of them.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from .carving.projection import depth, focal_lengths, footprint, pixel_of
from .grid import VoxelGrid


@nb.njit(cache=True, nogil=True, parallel=True)
def _depth_kernel(centres, P, fx, sizes, half_s, zbuf):
    for c in nb.prange(P.shape[0]):  # one camera per thread: no write races on its buffer
        for n in range(centres.shape[0]):
            c0, c1, r0, r1, zc = footprint(P, sizes, fx, c, centres[n, 0], centres[n, 1], centres[n, 2], half_s)
            for row in range(r0, r1 + 1):
                for col in range(c0, c1 + 1):
                    if zc < zbuf[c, row, col]:
                        zbuf[c, row, col] = zc


@nb.njit(cache=True, nogil=True, parallel=True)
def _colour_kernel(centres, P, sizes, zbuf, tol, images, out):
    C = P.shape[0]
    for n in nb.prange(centres.shape[0]):
        x, y, z = centres[n, 0], centres[n, 1], centres[n, 2]
        # how far behind the nearest surface each view has the voxel (inf: not imaged)
        excess = np.full(C, np.inf)
        best = np.inf
        for c in range(C):
            col, row, inside = pixel_of(P, sizes, c, x, y, z)
            if inside:
                excess[c] = depth(P, c, x, y, z) - zbuf[c, row, col]
                best = min(best, excess[c])
        if best == np.inf:
            for ch in range(3):
                out[n, ch] = 128
            continue
        # the views that see it (within tol of the nearest depth); seen by none (a grazing voxel its
        # neighbours' footprints cover in every view): the views where it is least hidden, never one
        # that another object hides it from
        limit = tol if best <= tol else best + tol
        acc = np.zeros(3)
        k = 0
        for c in range(C):
            if excess[c] <= limit:
                col, row, _ = pixel_of(P, sizes, c, x, y, z)
                for ch in range(3):
                    acc[ch] += images[c, row, col, ch]
                k += 1
        for ch in range(3):
            out[n, ch] = np.uint8(acc[ch] / k + 0.5)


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


def depth_buffers(centres: np.ndarray, voxel_size: float, P: np.ndarray, sizes: np.ndarray,
                  out: np.ndarray | None = None) -> np.ndarray:
    """(C, Hmax, Wmax) float32 nearest z_cam of the voxels (cubes of `voxel_size`) in each view."""
    hmax, wmax = int(sizes[:, 1].max()), int(sizes[:, 0].max())
    zbuf = np.empty((len(P), hmax, wmax), np.float32) if out is None else out
    zbuf.fill(np.inf)
    _depth_kernel(centres, P, focal_lengths(P), sizes, 0.5 * voxel_size, zbuf)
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
