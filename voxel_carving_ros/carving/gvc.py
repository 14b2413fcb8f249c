"""Generalized voxel coloring (Culbertson, Malzbender & Slabaugh): carving with exact visibility.

Every surface voxel is tested with the footprint pixels that see it in every view (item buffers,
visibility.py); all inconsistent ones are carved at once, their pixels re-cast, and the voxels near
what changed are tested again, until a pass over every surface voxel carves nothing. The result is
photo-consistent with exact visibility: every voxel left passed the test with the pixels that see it.
Voxels no pixel sees are kept: unseen space belongs to the photo hull by definition.
"""
from __future__ import annotations

import time

import numba as nb
import numpy as np

from ..grid import VoxelGrid, surface_indices
from .sweep import is_surface
from .consistency import add_pixel, consistent, finish, inconsistency
from .photo import CarveResult, PhotoTest, PhotoViews
from .projection import footprint, pixel_of, unravel, voxel_centre
from .visibility import ItemBuffers, unique_ids


@nb.njit(cache=True, inline="always")
def _gather(v, P, sizes, fx, dz, images, owner, tent, origin, s, ny, nz, cams, acc):
    """Accumulate, per view, the footprint pixels of voxel v that see it: their ray's first occupied
    voxel is v, or is entered within a voxel's depth (dz[c]) of v's centre (a neighbour on the same
    surface; not an occluder in front, not a surface the ray meets behind v). Returns v's centre."""
    i, j, k = unravel(v, ny, nz)
    x, y, z = voxel_centre(origin, s, i, j, k)
    acc[:] = 0.0
    for c in range(P.shape[0]):
        if not cams[c]:
            continue
        c0, c1, r0, r1, zc = footprint(P, sizes, fx, c, x, y, z, 0.5 * s)
        for row in range(r0, r1 + 1):
            for col in range(c0, c1 + 1):
                if owner[c, row, col] == v or (owner[c, row, col] >= 0 and abs(tent[c, row, col] - zc) <= dz[c]):
                    add_pixel(acc, c, np.float64(images[c, row, col, 0]), np.float64(images[c, row, col, 1]),
                              np.float64(images[c, row, col, 2]))
    return x, y, z


@nb.njit(cache=True, inline="always")
def _shift_means(v, P, sizes, fx, dz, images, gate, owner, tent, origin, s, ny, nz, r, means, active):
    """r-consistency: each view's mean may come from its owned pixels shifted by up to r pixels; take
    the shift whose mean is closest to the mean over the views."""
    i, j, k = unravel(v, ny, nz)
    x, y, z = voxel_centre(origin, s, i, j, k)
    ref = np.zeros(3)
    nv = 0
    for c in range(P.shape[0]):
        if active[c]:
            for ch in range(3):
                ref[ch] += means[c, ch]
            nv += 1
    if nv == 0:
        return
    ref /= nv
    for c in range(P.shape[0]):
        if not active[c]:
            continue
        best = (means[c, 0] - ref[0]) ** 2 + (means[c, 1] - ref[1]) ** 2 + (means[c, 2] - ref[2]) ** 2
        c0, c1, r0, r1, zc = footprint(P, sizes, fx, c, x, y, z, 0.5 * s)
        w, h = sizes[c, 0], sizes[c, 1]
        for dy in range(-r, r + 1):
            for dx in range(-r, r + 1):
                if dx == 0 and dy == 0:
                    continue
                m0, m1, m2, n = 0.0, 0.0, 0.0, 0
                for row in range(r0, r1 + 1):
                    for col in range(c0, c1 + 1):
                        rr, cc = row + dy, col + dx
                        if (0 <= rr < h and 0 <= cc < w and gate[c, rr, cc] and owner[c, rr, cc] >= 0
                                and abs(tent[c, rr, cc] - zc) <= dz[c]):
                            m0 += images[c, rr, cc, 0]
                            m1 += images[c, rr, cc, 1]
                            m2 += images[c, rr, cc, 2]
                            n += 1
                if n > 0:
                    m0, m1, m2 = m0 / n, m1 / n, m2 / n
                    d = (m0 - ref[0]) ** 2 + (m1 - ref[1]) ** 2 + (m2 - ref[2]) ** 2
                    if d < best:
                        best = d
                        means[c, 0], means[c, 1], means[c, 2] = m0, m1, m2


@nb.njit(cache=True, inline="always")
def _view_stats(v, P, sizes, fx, dz, images, owner, tent, origin, s, ny, nz, cams):
    """Per-view means, within variances and seeing flags of voxel v in the cameras `cams` (C,) marks,
    and its centre."""
    C = P.shape[0]
    acc = np.empty((C, 7))
    means = np.zeros((C, 3))
    within = np.zeros(C)
    active = np.zeros(C, np.bool_)
    x, y, z = _gather(v, P, sizes, fx, dz, images, owner, tent, origin, s, ny, nz, cams, acc)
    finish(acc, means, within, active)
    return means, within, active, x, y, z


@nb.njit(cache=True, nogil=True, parallel=True)
def _test_kernel(voxels, camsets, axis, occ, P, sizes, fx, dz, images, gate, owner, tent, origin, s, test, tau2,
                 noise2, fmax, outliers, r, min_views, ratio):
    """ratio[n]: inconsistency of surface voxel voxels[n] in the cameras camsets[row] (row: the voxel's
    slice along `axis`, or 0 when axis < 0); 0 for voxels that are empty or not on the surface."""
    nx, ny, nz = occ.shape
    for n in nb.prange(voxels.shape[0]):
        v = voxels[n]
        i, j, k = unravel(v, ny, nz)
        if occ[i, j, k] == 0 or not is_surface(occ, i, j, k):
            ratio[n] = 0.0
            continue
        cams = camsets[0] if axis < 0 else camsets[(i, j, k)[axis]]
        means, within, active, _, _, _ = _view_stats(v, P, sizes, fx, dz, images, owner, tent, origin, s, ny, nz,
                                                     cams)
        if r > 0:
            _shift_means(v, P, sizes, fx, dz, images, gate, owner, tent, origin, s, ny, nz, r, means, active)
        ratio[n] = inconsistency(means, within, active, test, tau2, noise2, fmax, outliers, min_views)


@nb.njit(cache=True, nogil=True, parallel=True)
def _colour_kernel(ijk, P, sizes, fx, dz, images, owner, tent, origin, s, ny, nz, test, tau2, noise2, fmax, outliers,
                   out):
    C = P.shape[0]
    for n in nb.prange(ijk.shape[0]):
        v = (ijk[n, 0] * ny + ijk[n, 1]) * nz + ijk[n, 2]
        means, within, active, x, y, z = _view_stats(v, P, sizes, fx, dz, images, owner, tent, origin, s, ny, nz,
                                                     np.ones(C, np.uint8))
        consistent(means, within, active, test, tau2, noise2, fmax, outliers)  # drops the outlying views
        # the pixel of its centre in each view that sees it (a footprint's mean blurs the texture)
        col = np.zeros(3)
        k = 0
        for c in range(C):
            if active[c]:
                cc, rr, inside = pixel_of(P, sizes, c, x, y, z)
                for ch in range(3):
                    col[ch] += images[c, rr, cc, ch] if inside else means[c, ch]
                k += 1
        if k == 0:  # seen by no pixel: the mean of its centre's pixels over the views that image it
            for c in range(C):
                cc, rr, inside = pixel_of(P, sizes, c, x, y, z)
                if inside:
                    for ch in range(3):
                        col[ch] += images[c, rr, cc, ch]
                    k += 1
        for ch in range(3):
            out[n, ch] = np.uint8(col[ch] / k + 0.5) if k > 0 else 128


def surface_colours(views: PhotoViews, grid: VoxelGrid, bufs: ItemBuffers, occ: np.ndarray,
                    test: PhotoTest) -> np.ndarray:
    """RGB (N, 3) of surface_indices(occ): the mean, over the views that see each voxel (outliers
    dropped), of its centre's pixel."""
    ijk = surface_indices(occ)
    out = np.zeros((len(ijk), 3), np.uint8)
    if len(ijk):
        _colour_kernel(ijk, views.P, views.sizes, views.fx, depth_tolerance(views.P, grid.voxel_size), views.images,
                       bufs.owner, bufs.tent, bufs.origin, bufs.s, grid.shape[1], grid.shape[2], test.test, test.tau2,
                       test.noise2, test.fmax, test.outliers, out)
    return out


def carve(bufs: ItemBuffers, occ: np.ndarray, carved: np.ndarray, flags: np.ndarray) -> np.ndarray:
    """Empty `carved` (linear indices) in occ, re-cast their pixels, and return the voxels whose
    visible pixels may have changed: the re-cast pixels' new owners, the carved voxels and their
    neighbours (a pixel is seen by the voxels within a voxel's depth of its first hit), occupied."""
    occ.reshape(-1)[carved] = 0
    new_owners = bufs.recast(occ, carved, flags)
    return with_neighbours(np.concatenate([new_owners, carved]), occ, flags)


def test_voxels(views: PhotoViews, bufs: ItemBuffers, occ: np.ndarray, voxels: np.ndarray, test: PhotoTest,
                camsets: np.ndarray | None = None, axis: int = -1, min_views: int = 2) -> np.ndarray:
    """Inconsistency (statistic / limit; > 1 carves) of each voxel (linear indices) under the buffers;
    0 for voxels off the surface. camsets (slices along `axis`, C): which cameras test a voxel of
    each slice (None: all)."""
    ratio = np.zeros(len(voxels))
    if len(voxels):
        if camsets is None:
            camsets, axis = np.ones((1, len(views.P)), np.uint8), -1
        _test_kernel(voxels, camsets, axis, occ, views.P, views.sizes, views.fx, depth_tolerance(views.P, bufs.s),
                     views.images, views.gate, bufs.owner, bufs.tent, bufs.origin, bufs.s, *test.args(), min_views,
                     ratio)
    return ratio


# Calibration: raise the limit until 90 % of the rim voxels pass. A rim voxel projects onto silhouette
# edges in at least three views: the hull is pinned to the object there (one edge alone also lines
# ghost volume the hull adds between few views). Fewer than 20 of them: no calibration.
CALIBRATION_QUANTILE = 0.9
RIM_VIEWS = 3


@nb.njit(cache=True, nogil=True, parallel=True)
def _rim_kernel(ijk, P, sizes, origin, s, edge, rim):
    for n in nb.prange(ijk.shape[0]):
        x, y, z = voxel_centre(origin, s, ijk[n, 0], ijk[n, 1], ijk[n, 2])
        for c in range(P.shape[0]):
            col, row, inside = pixel_of(P, sizes, c, x, y, z)
            if inside and edge[c, row, col]:
                rim[n] += 1


def calibrated(views: PhotoViews, grid: VoxelGrid, occ: np.ndarray, bufs: ItemBuffers, test: PhotoTest,
               quantile: float = CALIBRATION_QUANTILE) -> PhotoTest:
    """The test with its threshold raised (never lowered) so that `quantile` of the visual hull's rim
    voxels that two views see pass. Rim voxels project onto silhouette edges in RIM_VIEWS views, where
    the hull touches the object: their inconsistency is what this rig's lighting (view-dependent
    shading on the Middlebury sets), noise and calibration make of true surface. A no-op without
    silhouettes or when test.calibrate is off."""
    if not test.calibrate or not views.has_silhouettes:
        return test
    import cv2

    edge = np.zeros_like(views.gate)
    for c in range(len(edge)):
        edge[c] = views.gate[c] & ~cv2.erode(views.gate[c], np.ones((3, 3), np.uint8)) & 1
    ijk = surface_indices(occ)
    rim = np.zeros(len(ijk), np.int64)
    if len(ijk):
        _rim_kernel(ijk, views.P, views.sizes, np.asarray(grid.origin), grid.voxel_size, edge, rim)
    rim = rim >= RIM_VIEWS
    if rim.sum() < 20:
        return test
    lin = np.ravel_multi_index(tuple(ijk[rim].T), grid.shape).astype(np.int64)
    ratio = test_voxels(views, bufs, occ, lin, test)
    ratio = ratio[ratio != 0.0]  # 0: seen by fewer than two views, no evidence
    if len(ratio) < 20:
        return test
    scale = float(np.quantile(ratio, quantile))
    return test.scaled(scale) if scale > 1.0 else test


def depth_tolerance(P: np.ndarray, voxel_size: float) -> np.ndarray:
    """A voxel's edge in each camera's depth units (|P[2, :3]| = the scale of P's third row)."""
    return voxel_size * np.linalg.norm(P[:, 2, :3], axis=1)


@nb.njit(cache=True, nogil=True)
def with_neighbours(voxels, occ, flags):
    """The occupied voxels among `voxels` (linear) and their 26-neighbours, each once (flags: a zeroed
    uint8 scratch array over the grid, left zeroed)."""
    nx, ny, nz = occ.shape
    flat = occ.reshape(-1)
    out = np.empty(27 * voxels.shape[0], np.int64)
    n = 0
    for q in range(voxels.shape[0]):
        v = voxels[q]
        i, j, k = unravel(v, ny, nz)
        for a in range(max(i - 1, 0), min(i + 2, nx)):
            for b in range(max(j - 1, 0), min(j + 2, ny)):
                for d in range(max(k - 1, 0), min(k + 2, nz)):
                    w = (a * ny + b) * nz + d
                    if flat[w]:
                        out[n] = w
                        n += 1
    return unique_ids(out[:n], flags)


def gvc(views: PhotoViews, grid: VoxelGrid, start: np.ndarray, test: PhotoTest, keep_history: bool = False,
        max_iterations: int = 100_000) -> CarveResult:
    """Carve `start` (uint8 occupancy, not modified) to the photo-consistent shape with exact visibility.

    A carve changes what the pixels behind it see, which concerns the voxels near the new owners and
    the neighbours of the carved voxels: those are tested next. When nothing is left to test, every
    surface voxel is tested once more; the carving ends when that pass carves nothing, so every voxel
    left is consistent under the final visibility."""
    if start.shape != grid.shape:
        raise ValueError(f"gvc: start occupancy {start.shape} does not match the grid {grid.shape}")
    t0 = time.perf_counter()
    occ = np.ascontiguousarray(start, dtype=np.uint8).copy()
    bufs = ItemBuffers(views.P, views.sizes, views.gate, grid.origin, grid.voxel_size)
    bufs.cast(occ, surface_indices(occ))
    test = calibrated(views, grid, occ, bufs, test)
    timings = {"cast": time.perf_counter() - t0, "test": 0.0, "recast": 0.0}
    flags = np.zeros(grid.size, np.uint8)  # scratch for the kernels that list voxels once
    result = CarveResult(occ)
    _, ny, nz = grid.shape
    todo, final_pass = None, False
    while result.rounds < max_iterations:
        if todo is None or not len(todo):
            if final_pass:
                break
            ijk = surface_indices(occ)
            todo = np.ravel_multi_index(tuple(ijk.T), grid.shape).astype(np.int64) if len(ijk) else ijk[:, 0]
            final_pass = True
        t1 = time.perf_counter()
        carved = todo[test_voxels(views, bufs, occ, todo, test) > 1.0]
        result.tested += len(todo)
        t2 = time.perf_counter()
        timings["test"] += t2 - t1
        if not len(carved):
            todo = None
            continue
        final_pass = False
        result.carved += len(carved)
        result.rounds += 1
        if keep_history:
            result.history.append(carved)
        todo = carve(bufs, occ, carved, flags)
        timings["recast"] += time.perf_counter() - t2
    t3 = time.perf_counter()
    result.surface_rgb = surface_colours(views, grid, bufs, occ, test)
    timings["colour"] = time.perf_counter() - t3
    result.timings = timings
    result.test = test
    return result
