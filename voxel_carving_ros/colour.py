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

from .carving.projection import depth, focal_lengths, footprint, pixel_of, voxel_centre
from .grid import VoxelGrid
from .images import camera_tuple, readonly


@nb.njit(cache=True, nogil=True, parallel=True)
def _depth_kernel(ijk, origin, s, P, fx, sizes, zbuf, spans):
    """Nearest z_cam of the voxels ijk over their footprints in each camera's buffer. The buffers are
    +inf outside the row spans the last call wrote (`spans[c, row]`: first, last column); those are
    cleared first, so a buffer never needs a whole-image clear and each call's writes are its own."""
    half_s = 0.5 * s
    for c in nb.prange(P.shape[0]):  # one camera per thread: no write races on its buffer
        for row in range(spans.shape[1]):
            for col in range(spans[c, row, 0], spans[c, row, 1] + 1):
                zbuf[c, row, col] = np.inf
            spans[c, row, 0], spans[c, row, 1] = zbuf.shape[2], -1
        for n in range(ijk.shape[0]):
            x, y, z = voxel_centre(origin, s, ijk[n, 0], ijk[n, 1], ijk[n, 2])
            c0, c1, r0, r1, zc = footprint(P, sizes, fx, c, x, y, z, half_s)
            z32 = np.float32(zc)
            for row in range(r0, r1 + 1):
                if c0 <= c1:
                    spans[c, row, 0] = min(spans[c, row, 0], c0)
                    spans[c, row, 1] = max(spans[c, row, 1], c1)
                for col in range(c0, c1 + 1):  # branch-free: LLVM vectorises the row
                    zbuf[c, row, col] = min(zbuf[c, row, col], z32)


@nb.njit(cache=True, nogil=True, parallel=True)
def _colour_kernel(ijk, origin, s, P, sizes, zbuf, tol, images, out):
    C = P.shape[0]
    N = ijk.shape[0]
    chunks = min(N, 64)
    for q in nb.prange(chunks):  # scratch arrays once per chunk, not per voxel
        excess = np.empty(C)
        acc = np.empty(3)
        for n in range(q * N // chunks, (q + 1) * N // chunks):
            _colour_one(n, ijk, origin, s, P, sizes, zbuf, tol, images, out, excess, acc)


@nb.njit(cache=True, inline="always")
def _colour_one(n, ijk, origin, s, P, sizes, zbuf, tol, images, out, excess, acc):
    C = P.shape[0]
    x, y, z = voxel_centre(origin, s, ijk[n, 0], ijk[n, 1], ijk[n, 2])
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


def image_tuple(images: list) -> tuple:
    """The RGB images as read-only views in a padded camera tuple (images.camera_tuple)."""
    return camera_tuple([readonly(np.ascontiguousarray(im)) for im in images])


class ColourBuffers:
    """Depth buffers kept between frame sets (allocating ~10 MB a frame costs more than the colouring
    itself under load), +inf but where the footprints of the last call with voxels lie (`spans`: their
    row spans, cleared by the next such call). One user at a time."""

    def __init__(self):
        self.zbuf = self.spans = None
        self._fx = (None, None)  # (P bytes, focal lengths): the rig's P rarely changes

    def get(self, n: int, hmax: int, wmax: int) -> tuple[np.ndarray, np.ndarray]:
        """The (n, hmax, wmax) float32 buffers and their (n, hmax, 2) int32 written row spans."""
        if self.zbuf is None or self.zbuf.shape != (n, hmax, wmax):
            self.zbuf = np.full((n, hmax, wmax), np.inf, np.float32)
            self.spans = np.empty((n, hmax, 2), np.int32)
            self.spans[..., 0], self.spans[..., 1] = wmax, -1  # nothing written
        return self.zbuf, self.spans

    def focal_lengths(self, P: np.ndarray) -> np.ndarray:
        key = P.tobytes()
        if self._fx[0] != key:
            self._fx = (key, focal_lengths(P))
        return self._fx[1]


def depth_buffers(grid: VoxelGrid, ijk: np.ndarray, P: np.ndarray, sizes: np.ndarray,
                  buffers: ColourBuffers | None = None) -> np.ndarray:
    """(C, Hmax, Wmax) float32 nearest z_cam of the voxels ijk (N, 3) of `grid` (cubes) in each view,
    over their footprints, +inf elsewhere; the colour kernel reads them at voxel centres' pixels."""
    buffers = buffers or ColourBuffers()
    zbuf, spans = buffers.get(len(P), int(sizes[:, 1].max()), int(sizes[:, 0].max()))
    P = np.ascontiguousarray(P, dtype=np.float64)
    _depth_kernel(np.ascontiguousarray(ijk, dtype=np.int64), grid.min, float(grid.voxel_size), P,
                  buffers.focal_lengths(P), sizes, zbuf, spans)
    return zbuf


def colour_voxels(grid: VoxelGrid, ijk: np.ndarray, P: np.ndarray, images: list[np.ndarray],
                  tol_voxels: float = 0.75, buffers: ColourBuffers | None = None) -> np.ndarray:
    """RGB uint8 (N, 3) for the surface voxels `ijk` (N, 3), from RGB images of the cameras P (C, 3, 4)."""
    if len(images) != len(P):
        raise ValueError(f"colour_voxels: {len(images)} images for {len(P)} cameras")
    for c, im in enumerate(images):
        if im.ndim != 3 or im.shape[2] != 3:
            raise ValueError(f"colour_voxels: images[{c}] must be RGB (H, W, 3), got {im.shape}")
    buffers = buffers or ColourBuffers()
    sizes = np.array([(im.shape[1], im.shape[0]) for im in images], np.int64).reshape(-1, 2)
    out = np.zeros((len(ijk), 3), np.uint8)
    if len(ijk):
        P = np.ascontiguousarray(P, dtype=np.float64)
        ijk = np.ascontiguousarray(ijk, dtype=np.int64)
        zbuf = depth_buffers(grid, ijk, P, sizes, buffers)
        views = image_tuple(images)
        _colour_kernel(ijk, grid.min, float(grid.voxel_size), P, sizes, zbuf, tol_voxels * grid.voxel_size, views,
                       out)
    return out
