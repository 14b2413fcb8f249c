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

from .carving.projection import depth, focal_lengths, footprint, pixel_of, project
from .grid import VoxelGrid
from .images import readonly


@nb.njit(cache=True, nogil=True, parallel=True)
def _depth_kernel(centres, P, fx, sizes, half_s, zbuf):
    for c in nb.prange(P.shape[0]):  # one camera per thread: no write races on its buffer
        for n in range(centres.shape[0]):
            c0, c1, r0, r1, zc = footprint(P, sizes, fx, c, centres[n, 0], centres[n, 1], centres[n, 2], half_s)
            z32 = np.float32(zc)
            for row in range(r0, r1 + 1):
                for col in range(c0, c1 + 1):  # branch-free: LLVM vectorises the row
                    zbuf[c, row, col] = min(zbuf[c, row, col], z32)


@nb.njit(cache=True, nogil=True, parallel=True)
def _colour_kernel(centres, P, sizes, zbuf, tol, images, out):
    C = P.shape[0]
    N = centres.shape[0]
    chunks = min(N, 64)
    for q in nb.prange(chunks):  # scratch arrays once per chunk, not per voxel
        excess = np.empty(C)
        acc = np.empty(3)
        for n in range(q * N // chunks, (q + 1) * N // chunks):
            _colour_one(n, centres, P, sizes, zbuf, tol, images, out, excess, acc)


@nb.njit(cache=True, inline="always")
def _colour_one(n, centres, P, sizes, zbuf, tol, images, out, excess, acc):
    C = P.shape[0]
    x, y, z = centres[n, 0], centres[n, 1], centres[n, 2]
    # how far behind the nearest surface each view has the voxel (inf: not imaged)
    best = np.inf
    for c in range(C):
        excess[c] = np.inf
        col, row, inside = pixel_of(P, sizes, c, x, y, z)
        if inside:
            excess[c] = depth(P, c, x, y, z) - zbuf[c, row, col]
            best = min(best, excess[c])
    if best == np.inf:
        for ch in range(3):
            out[n, ch] = 128
        return
    # the views that see it (within tol of the nearest depth); seen by none (a grazing voxel its
    # neighbours' footprints cover in every view): the views where it is least hidden, never one
    # that another object hides it from
    limit = tol if best <= tol else best + tol
    acc[:] = 0.0
    k = 0
    for c in range(C):
        if excess[c] <= limit:
            col, row, _ = pixel_of(P, sizes, c, x, y, z)
            im = images[c]
            for ch in range(3):
                acc[ch] += im[row, col, ch]
            k += 1
    for ch in range(3):
        out[n, ch] = np.uint8(acc[ch] / k + 0.5)


TUPLE_STEP = 8  # image tuples are padded to a multiple of this many entries
_PAD = readonly(np.zeros((1, 1, 3), np.uint8))


def image_tuple(images: list) -> tuple:
    """The images as they are, as a tuple the kernels index by camera (no 7 MB stack copied per set).
    A tuple's type includes its length, and numba compiles a kernel per type: padded to a multiple of
    TUPLE_STEP (entries past the cameras are never read), a camera dropping out of an 8-camera rig
    does not compile a new kernel in the middle of a live stream."""
    views = [readonly(np.ascontiguousarray(im)) for im in images]
    return tuple(views + [_PAD] * (-len(views) % TUPLE_STEP))


class ColourBuffers:
    """Depth buffers kept between frame sets (allocating ~10 MB a frame costs more than the colouring
    itself under load). One user at a time."""

    def __init__(self):
        self.zbuf = None
        self._fx = (None, None)  # (P bytes, focal lengths): the rig's P rarely changes

    def get(self, n: int, hmax: int, wmax: int) -> np.ndarray:
        if self.zbuf is None or self.zbuf.shape != (n, hmax, wmax):
            self.zbuf = np.empty((n, hmax, wmax), np.float32)
        return self.zbuf

    def focal_lengths(self, P: np.ndarray) -> np.ndarray:
        key = P.tobytes()
        if self._fx[0] != key:
            self._fx = (key, focal_lengths(P))
        return self._fx[1]


@nb.njit(cache=True, nogil=True, parallel=True)
def _clear_reach(lo, hi, P, sizes, zbuf):
    """Set to +inf, in each camera's buffer, a pixel rectangle that holds every footprint and centre
    pixel of the voxels whose centres lie in the box [lo, hi] grown by s (lo, hi given grown): each
    voxel's sphere of radius s lies in the grown box and its image holds the voxel's footprint square
    (half-width s/2 f / z); a convex box projects inside the bounding rectangle of its corners'
    projections (one pixel of margin for rounding). The whole image where the camera's plane cuts the
    box. Elsewhere the buffer keeps stale values that are never read."""
    for c in nb.prange(P.shape[0]):
        w, h = sizes[c, 0], sizes[c, 1]
        umin, umax, vmin, vmax = 1e300, -1e300, 1e300, -1e300
        whole = False
        for a in range(2):
            for b in range(2):
                for d in range(2):
                    x, y, z = (lo[0], hi[0])[a], (lo[1], hi[1])[b], (lo[2], hi[2])[d]
                    u, v, zc = project(P, c, x, y, z)
                    if zc <= 1e-9:
                        whole = True
                    umin, umax, vmin, vmax = min(umin, u), max(umax, u), min(vmin, v), max(vmax, v)
        c0, c1, r0, r1 = 0, w - 1, 0, h - 1
        if not whole:
            c0 = max(int(np.floor(max(umin, -2.0))) - 1, 0)
            c1 = min(int(np.ceil(min(umax, w + 1.0))) + 1, w - 1)
            r0 = max(int(np.floor(max(vmin, -2.0))) - 1, 0)
            r1 = min(int(np.ceil(min(vmax, h + 1.0))) + 1, h - 1)
        for row in range(r0, r1 + 1):
            for col in range(c0, c1 + 1):
                zbuf[c, row, col] = np.inf


def depth_buffers(centres: np.ndarray, voxel_size: float, P: np.ndarray, sizes: np.ndarray,
                  out: np.ndarray | None = None, fx: np.ndarray | None = None) -> np.ndarray:
    """(C, Hmax, Wmax) float32 nearest z_cam of the voxels (cubes of `voxel_size`) in each view. Only
    the rectangle the voxels can reach is cleared (`_clear_reach`): the colour kernel reads at voxel
    centres' pixels only."""
    hmax, wmax = int(sizes[:, 1].max()), int(sizes[:, 0].max())
    zbuf = np.empty((len(P), hmax, wmax), np.float32) if out is None else out
    _clear_reach(centres.min(0) - voxel_size, centres.max(0) + voxel_size, P, sizes, zbuf)
    _depth_kernel(centres, P, focal_lengths(P) if fx is None else fx, sizes, 0.5 * voxel_size, zbuf)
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
    buffers = buffers or ColourBuffers()
    zbuf = buffers.get(len(images), hmax, wmax)
    sizes = np.array([(im.shape[1], im.shape[0]) for im in images], np.int64).reshape(-1, 2)
    out = np.zeros((len(ijk), 3), np.uint8)
    if len(ijk):
        P = np.ascontiguousarray(P, dtype=np.float64)
        centres = np.ascontiguousarray(grid.centres(ijk), dtype=np.float64)
        depth_buffers(centres, grid.voxel_size, P, sizes, out=zbuf, fx=buffers.focal_lengths(P))
        views = image_tuple(images)
        _colour_kernel(centres, P, sizes, zbuf, tol_voxels * grid.voxel_size, views, out)
    return out
