"""Seeding a frame with the previous frame's result: the fattened seed, and what the seed misses.

A photo method carves a frame only inside its seed: the previous result dilated by the motion bound.
Anything outside the seed is invisible to that carving, so the start is checked (temporal.py): hull
voxels beyond the previous hull's reach, and silhouette pixels (or, without silhouettes, changed
pixels) whose ray meets no voxel of the start, say where something is new or moved farther than the
bound. The hull there, and the hull connected to it, joins the start.

Unexplained pixels come from the start's item buffers (owner < 0 on a gated pixel: the ray misses
it). They are opened with a 3x3 square first: one- and two-pixel slivers along the edges of the
projection are rounding between voxel centres and pixels, not a new object.
"""
from __future__ import annotations

import cv2
import numba as nb
import numpy as np

from ..grid import VoxelGrid
from .projection import cover, voxel_centre

BLOCK = 4  # voxels per block edge of the detection regions


def dilate(occ: np.ndarray, radius: int) -> np.ndarray:
    """occ (uint8 [nx, ny, nz]) dilated by `radius` voxels along each axis (a cube, which holds the
    ball of that radius), with OpenCV's separable rectangle dilation along x, y and z in turn, inside
    the occupied bounding box grown by the radius."""
    occ = np.ascontiguousarray(occ, np.uint8)
    if radius <= 0 or not occ.any():
        return occ.copy()
    nx, ny, nz = occ.shape
    idx = np.nonzero(occ.any(axis=(1, 2)))[0]
    jdx = np.nonzero(occ.any(axis=(0, 2)))[0]
    kdx = np.nonzero(occ.any(axis=(0, 1)))[0]
    lo = (max(idx[0] - radius, 0), max(jdx[0] - radius, 0), max(kdx[0] - radius, 0))
    hi = (min(idx[-1] + radius + 1, nx), min(jdx[-1] + radius + 1, ny), min(kdx[-1] + radius + 1, nz))
    sub = np.ascontiguousarray(occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]])
    a, b, c = sub.shape
    w = 2 * radius + 1
    # z: rows (i, j), columns k
    sub = cv2.dilate(sub.reshape(a * b, c), np.ones((1, w), np.uint8)).reshape(a, b, c)
    # x: rows i, columns (j, k)
    sub = cv2.dilate(sub.reshape(a, b * c), np.ones((w, 1), np.uint8)).reshape(a, b, c)
    # y: rows (i, k), columns j
    t = np.ascontiguousarray(sub.transpose(0, 2, 1))
    t = cv2.dilate(t.reshape(a * c, b), np.ones((1, w), np.uint8)).reshape(a, c, b)
    out = np.zeros_like(occ)
    out[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = t.transpose(0, 2, 1)
    return out


def unexplained(foreground: np.ndarray, owner: np.ndarray) -> tuple[np.ndarray, int]:
    """Foreground pixels (C, H, W nonzero) whose ray meets no voxel of the start (item buffer owner < 0),
    opened (uint8 0/1), and the number of foreground pixels."""
    square = np.ones((3, 3), np.uint8)
    bad = np.empty(foreground.shape, np.uint8)
    total = 0
    for c in range(len(bad)):
        fg = np.not_equal(foreground[c], 0).view(np.uint8)
        total += cv2.countNonZero(fg)
        bad[c] = cv2.morphologyEx(fg & (owner[c] < 0), cv2.MORPH_OPEN, square)
    return bad, total


@nb.njit(cache=True, nogil=True, parallel=True)
def _cover_kernel(ijk, P, sizes, cams, origin, s, cov):
    for q in nb.prange(cams.shape[0]):  # one camera per thread: no races on its pixels
        c = cams[q]
        for n in range(ijk.shape[0]):
            x, y, z = voxel_centre(origin, s, ijk[n, 0], ijk[n, 1], ijk[n, 2])
            c0, c1, r0, r1, _ = cover(P, sizes, c, x, y, z, 0.5 * s)
            if c0 <= c1:
                cov[q, r0:r1 + 1, c0:c1 + 1] = 1


def within_reach(bad: np.ndarray, surface_ijk: np.ndarray, P: np.ndarray, sizes: np.ndarray,
                 grid: VoxelGrid) -> np.ndarray:
    """bad (modified) kept only where the cover rectangles of the hull's surface voxels reach: a pixel
    whose ray misses the hull itself (the object goes on beyond the working volume) is no sign of
    anything the seed missed."""
    cams = np.array([c for c in range(len(bad)) if cv2.countNonZero(bad[c])], np.int64)
    if len(cams) and len(surface_ijk):
        cov = np.zeros((len(cams),) + bad.shape[1:], np.uint8)
        _cover_kernel(np.ascontiguousarray(surface_ijk, np.int64), P, sizes, cams, np.asarray(grid.origin, np.float64),
                      grid.voxel_size, cov)
        bad[cams] &= cov
    elif len(cams):
        bad[:] = 0
    return bad


def changed_pixels(images: np.ndarray, gate: np.ndarray, before: np.ndarray, gate_before: np.ndarray,
                   threshold: float) -> np.ndarray:
    """(C, H, W) uint8: 1 where the gate changed, or inside the gate the colour changed by more than
    `threshold` in some channel (images (C, H, W, 3) as PhotoViews packs them)."""
    out = np.empty(gate.shape, np.uint8)
    t = int(threshold)
    for c in range(len(out)):
        same = cv2.inRange(cv2.absdiff(images[c], before[c]), (0, 0, 0), (t, t, t))  # 255: no channel moved
        out[c] = (gate[c] != gate_before[c]) | ((gate[c] != 0) & (same == 0))
    return out


@nb.njit(cache=True, nogil=True, parallel=True)
def _detect_kernel(P, sizes, cams, origin, s, B, usat, out):
    nbx, nby, nbz = out.shape
    half = 0.5 * B * s
    for t in nb.prange(nbx * nby * nbz):
        a, b, d = t // (nby * nbz), (t // nbz) % nby, t % nbz
        # the block as one cube of edge B s: its cover holds every voxel's
        x = origin[0] + (a + 0.5) * B * s
        y = origin[1] + (b + 0.5) * B * s
        z = origin[2] + (d + 0.5) * B * s
        for q in range(cams.shape[0]):
            c = cams[q]
            c0, c1, r0, r1, _ = cover(P, sizes, c, x, y, z, half)
            if c0 > c1 or r0 > r1:
                continue
            if usat[q, r1 + 1, c1 + 1] - usat[q, r0, c1 + 1] - usat[q, r1 + 1, c0] + usat[q, r0, c0] > 0:
                out[a, b, d] = 1
                break


def block_shape(shape) -> tuple[int, int, int]:
    return tuple(-(-n // BLOCK) for n in shape)


def detection_blocks(bad: np.ndarray, P: np.ndarray, sizes: np.ndarray, grid: VoxelGrid) -> np.ndarray:
    """Block mask (uint8, block_shape) of the blocks whose cover meets a marked pixel of `bad` (C, H, W)
    in some camera."""
    out = np.zeros(block_shape(grid.shape), np.uint8)
    cams = np.array([c for c in range(len(bad)) if cv2.countNonZero(bad[c])], np.int64)
    if not len(cams):
        return out
    usat = np.stack([cv2.integral(bad[c], sdepth=cv2.CV_32S) for c in cams])
    _detect_kernel(P, sizes, cams, np.asarray(grid.origin, np.float64), grid.voxel_size, BLOCK, usat, out)
    return out


NO_BLOCKS = np.zeros((1, 1, 1), np.uint8)  # add_detections without blocks or voxels
NO_VOXELS = NO_BLOCKS


@nb.njit(cache=True, nogil=True)
def add_detections(start, hull, blocks, B, grow, voxels=NO_VOXELS):
    """start |= the hull's voxels in the marked blocks (edge B voxels) and the marked `voxels`, and with
    `grow` every hull voxel connected to them (26-neighbours) outside start: a body that is new or
    moved beyond the seed is only partly found (where other voxels cover its pixels in every view it
    is not), but it is connected. Returns how many voxels were added."""
    nx, ny, nz = start.shape
    queue = np.empty(hull.size, np.int64)
    n = 0
    if voxels.shape == start.shape:
        for i in range(nx):
            for j in range(ny):
                for k in range(nz):
                    if voxels[i, j, k] and hull[i, j, k] and not start[i, j, k]:
                        start[i, j, k] = 1
                        queue[n] = (i * ny + j) * nz + k
                        n += 1
    for a in range(blocks.shape[0]):
        for b in range(blocks.shape[1]):
            for d in range(blocks.shape[2]):
                if blocks[a, b, d]:
                    for i in range(a * B, min(a * B + B, nx)):
                        for j in range(b * B, min(b * B + B, ny)):
                            for k in range(d * B, min(d * B + B, nz)):
                                if hull[i, j, k] and not start[i, j, k]:
                                    start[i, j, k] = 1
                                    queue[n] = (i * ny + j) * nz + k
                                    n += 1
    head = 0 if grow else n
    while head < n:
        v = queue[head]
        head += 1
        i, j, k = v // (ny * nz), (v // nz) % ny, v % nz
        for a in range(max(i - 1, 0), min(i + 2, nx)):
            for b in range(max(j - 1, 0), min(j + 2, ny)):
                for d in range(max(k - 1, 0), min(k + 2, nz)):
                    if hull[a, b, d] and not start[a, b, d]:
                        start[a, b, d] = 1
                        queue[n] = (a * ny + b) * nz + d
                        n += 1
    return n


def warmup(P: np.ndarray, sizes: np.ndarray, grid: VoxelGrid) -> None:
    """Run each kernel once on tiny inputs (compile or cache load), so a stream's first seeded frame
    set does not stall on it."""
    occ = np.zeros(grid.shape, np.uint8)
    occ[0, 0, 0] = 1
    bad = np.zeros((len(P), int(sizes[:, 1].max()), int(sizes[:, 0].max())), np.uint8)
    bad[:, 0, 0] = 1
    found = detection_blocks(bad, P, sizes, grid)
    add_detections(occ.copy(), occ, found, BLOCK, True)
    add_detections(occ.copy(), occ, NO_BLOCKS, BLOCK, True, occ)
    unexplained(bad, np.full(bad.shape, -1, np.int32))
    within_reach(bad, np.zeros((1, 3), np.int64), P, sizes, grid)
