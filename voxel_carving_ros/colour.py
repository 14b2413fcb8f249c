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

from .carving.projection import focal_lengths, footprint_h, pixel_of_h, project_h, voxel_centre
from .grid import VoxelGrid
from .images import camera_tuple, readonly


@nb.njit(cache=True, nogil=True, parallel=True)
def _depth_kernel(ijk, origin, s, P, fx, sizes, zbuf, box, pix, zs):
    """Nearest z_cam of the voxels ijk over their footprints in each camera's buffer, and each voxel's
    centre pixel in each view (pix: row * Wmax + col, -1 outside the image) and depth (zs), which the
    colour kernel reads instead of projecting again. The buffers are +inf outside the box the last call
    wrote (`box[c]`: c0, c1, r0, r1); that is cleared first, so a buffer never needs a whole-image
    clear and each call's writes are its own."""
    half_s = 0.5 * s
    wmax = zbuf.shape[2]
    for c in nb.prange(P.shape[0]):  # one camera per thread: no write races on its buffer
        for row in range(box[c, 2], box[c, 3] + 1):
            zbuf[c, row, box[c, 0]:box[c, 1] + 1] = np.inf
        bc0, bc1, br0, br1 = wmax, -1, zbuf.shape[1], -1
        for n in range(ijk.shape[0]):
            x, y, z = voxel_centre(origin, s, ijk[n, 0], ijk[n, 1], ijk[n, 2])
            hu, hv, zc = project_h(P, c, x, y, z)
            col, row, inside = pixel_of_h(sizes, c, hu, hv, zc)
            pix[c, n] = row * wmax + col if inside else -1
            zs[c, n] = zc
            c0, c1, r0, r1 = footprint_h(sizes, fx, c, hu, hv, zc, half_s)
            if c0 > c1 or r0 > r1:
                continue
            bc0, bc1, br0, br1 = min(bc0, c0), max(bc1, c1), min(br0, r0), max(br1, r1)
            z32 = np.float32(zc)
            if c1 - c0 < 4 and c0 + 4 <= wmax:  # the common footprint, at most 4 wide: one masked 4-lane
                for row in range(r0, r1 + 1):     # min a row (lanes past c1 write back what they read)
                    for d in range(4):
                        old = zbuf[c, row, c0 + d]
                        zbuf[c, row, c0 + d] = min(old, z32) if c0 + d <= c1 else old
            else:
                for row in range(r0, r1 + 1):
                    for col in range(c0, c1 + 1):
                        zbuf[c, row, col] = min(zbuf[c, row, col], z32)
        box[c, 0], box[c, 1], box[c, 2], box[c, 3] = bc0, bc1, br0, br1


@nb.njit(cache=True, nogil=True, parallel=True)
def _colour_kernel(pix, zs, zbuf, wmax, tol, images, out):
    # zbuf: the depth buffers (C, Hmax * Wmax), each raveled
    N = pix.shape[1]
    chunks = min(N, 64)
    for q in nb.prange(chunks):  # scratch arrays once per chunk, not per voxel
        excess = np.empty(pix.shape[0])
        for n in range(q * N // chunks, (q + 1) * N // chunks):
            _colour_one(n, pix, zs, zbuf, wmax, tol, images, out, excess)


@nb.njit(cache=True, inline="always")
def _colour_one(n, pix, zs, zbuf, wmax, tol, images, out, excess):
    C = pix.shape[0]
    # how far behind the nearest surface each view has the voxel (inf: not imaged); zbuf read at the flat
    # index pix (row * wmax + col) itself: a row and column would cost two integer divisions a view
    best = np.inf
    for c in range(C):
        excess[c] = np.inf
        p = pix[c, n]
        if p >= 0:
            excess[c] = zs[c, n] - zbuf[c, p]
            best = min(best, excess[c])
    if best == np.inf:
        for ch in range(3):
            out[n, ch] = 128
        return
    # the views that see it (within tol of the nearest depth); seen by none (a grazing voxel its
    # neighbours' footprints cover in every view): the views where it is least hidden, never one
    # that another object hides it from
    limit = tol if best <= tol else best + tol
    a0 = a1 = a2 = 0.0
    k = 0
    for c in range(C):
        if excess[c] <= limit:
            row, col = pix[c, n] // wmax, pix[c, n] % wmax
            im = images[c]
            a0, a1, a2 = a0 + im[row, col, 0], a1 + im[row, col, 1], a2 + im[row, col, 2]
            k += 1
    out[n, 0], out[n, 1], out[n, 2] = np.uint8(a0 / k + 0.5), np.uint8(a1 / k + 0.5), np.uint8(a2 / k + 0.5)


def image_tuple(images: list) -> tuple:
    """The RGB images as read-only views in a padded camera tuple (images.camera_tuple)."""
    return camera_tuple([readonly(np.ascontiguousarray(im)) for im in images])


class ColourBuffers:
    """Depth buffers kept between frame sets (allocating ~10 MB a frame costs more than the colouring
    itself under load), +inf but in the box of the footprints of the last call with voxels (`box`,
    cleared by the next such call), and the voxels' centre pixels and depths per view. One user at a
    time."""

    def __init__(self):
        self.zbuf = self.box = None
        self._centres = np.empty(0, np.int32), np.empty(0)  # flat storage, grown as needed
        self._fx = (None, None)  # (P bytes, focal lengths): the rig's P rarely changes

    def get(self, n: int, hmax: int, wmax: int) -> tuple[np.ndarray, np.ndarray]:
        """The (n, hmax, wmax) float32 buffers and the (n, 4) box (c0, c1, r0, r1) they were written in."""
        if self.zbuf is None or self.zbuf.shape != (n, hmax, wmax):
            self.zbuf = np.full((n, hmax, wmax), np.inf, np.float32)
            self.box = np.array([[0, -1, 0, -1]] * n, np.int64)  # nothing written
        return self.zbuf, self.box

    def centres(self, n: int, voxels: int) -> tuple[np.ndarray, np.ndarray]:
        """(n, voxels) int32 centre pixels and float64 depths: C-contiguous views of flat arrays grown as
        needed (a column slice of a wider array would be another array type to numba: a second compile
        of both kernels in the middle of a stream)."""
        pix, zs = self._centres
        if len(pix) < n * voxels:
            size = max(n * voxels, 2 * len(pix))
            pix, zs = self._centres = np.empty(size, np.int32), np.empty(size)
        return pix[:n * voxels].reshape(n, voxels), zs[:n * voxels].reshape(n, voxels)

    def focal_lengths(self, P: np.ndarray) -> np.ndarray:
        key = P.tobytes()
        if self._fx[0] != key:
            self._fx = (key, focal_lengths(P))
        return self._fx[1]


def depth_buffers(grid: VoxelGrid, ijk: np.ndarray, P: np.ndarray, sizes: np.ndarray,
                  buffers: ColourBuffers | None = None) -> np.ndarray:
    """(C, Hmax, Wmax) float32 nearest z_cam of the voxels ijk (N, 3) of `grid` (cubes) in each view,
    over their footprints, +inf elsewhere; the colour kernel reads them at voxel centres' pixels
    (kept in `buffers`, with the depths there)."""
    buffers = buffers or ColourBuffers()
    zbuf, box = buffers.get(len(P), int(sizes[:, 1].max()), int(sizes[:, 0].max()))
    P = np.ascontiguousarray(P, dtype=np.float64)
    pix, zs = buffers.centres(len(P), len(ijk))
    _depth_kernel(np.ascontiguousarray(ijk, dtype=np.int64), grid.min, float(grid.voxel_size), P,
                  buffers.focal_lengths(P), sizes, zbuf, box, pix, zs)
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
        zbuf = depth_buffers(grid, ijk, P, sizes, buffers)
        pix, zs = buffers.centres(len(P), len(ijk))
        _colour_kernel(pix, zs, zbuf.reshape(len(zbuf), -1), zbuf.shape[2], tol_voxels * grid.voxel_size,
                       image_tuple(images), out)
    return out
