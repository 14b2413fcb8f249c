"""Layered sweeps with visibility masks (voxel coloring), and the small helpers the sweeps share.

Voxels are visited layer by layer, nearest layer to the cameras first. A voxel is tested with the
views in which no voxel of an earlier layer has claimed the pixel of its centre (marks); after a
layer, the cover rectangles of its remaining voxels are claimed. When every camera lies in front of the layers
already visited (the ordinal visibility constraint), whatever hides a voxel lies in an earlier layer,
so the marks are its visibility.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from .consistency import inconsistency, sample_view
from .projection import cover, pixel_of, voxel_centre


@nb.njit(cache=True)
def bucket_order(keys, n_buckets):
    """Indices of `keys` (ints in [0, n_buckets)) grouped by key, stable; starts (n_buckets + 1)."""
    counts = np.zeros(n_buckets + 1, np.int64)
    for q in range(keys.shape[0]):
        counts[keys[q] + 1] += 1
    for b in range(n_buckets):
        counts[b + 1] += counts[b]
    starts = counts.copy()
    order = np.empty(keys.shape[0], np.int64)
    fill = counts[:n_buckets].copy()
    for q in range(keys.shape[0]):
        order[fill[keys[q]]] = q
        fill[keys[q]] += 1
    return order, starts


@nb.njit(cache=True, inline="always")
def is_surface(occ, i, j, k):
    """Occupied voxel (i, j, k) has an empty 6-neighbour or lies on the grid's boundary."""
    nx, ny, nz = occ.shape
    if i == 0 or j == 0 or k == 0 or i == nx - 1 or j == ny - 1 or k == nz - 1:
        return True
    return (occ[i - 1, j, k] == 0 or occ[i + 1, j, k] == 0 or occ[i, j - 1, k] == 0 or occ[i, j + 1, k] == 0
            or occ[i, j, k - 1] == 0 or occ[i, j, k + 1] == 0)


@nb.njit(cache=True, nogil=True)
def layers_kernel(ijk, order, starts, occ, marks, images, gate, P, sizes, fx, origin, s, test, tau2, noise2, fmax,
                  outliers, r, counts):
    """Visit the layers in order (layer b holds ijk[order[starts[b]:starts[b + 1]]]), with every camera
    whose centre pixel of the voxel is gated and unclaimed in `marks`; carve the inconsistent voxels of
    `occ`, then let the rest claim their cover rectangles. counts[0] += voxels tested, counts[1] +=
    voxels carved."""
    C = P.shape[0]
    means = np.empty((C, (2 * r + 1) ** 2, 3))
    within = np.zeros(C)
    nshift = np.zeros(C, np.int64)
    active = np.zeros(C, np.bool_)
    half = 0.5 * s
    for b in range(starts.shape[0] - 1):
        for q in range(starts[b], starts[b + 1]):
            n = order[q]
            i, j, k = ijk[n, 0], ijk[n, 1], ijk[n, 2]
            if occ[i, j, k] == 0:
                continue
            x, y, z = voxel_centre(origin, s, i, j, k)
            for c in range(C):
                col, row, inside = pixel_of(P, sizes, c, x, y, z)
                active[c] = False
                if inside and gate[c, row, col] and marks[c, row, col] == 0:
                    sample_view(P, sizes, fx, images, gate, c, x, y, z, half, r, means, within, nshift)
                    active[c] = nshift[c] > 0
            counts[0] += 1
            if inconsistency(means, within, nshift, active, test, tau2, noise2, fmax, outliers) > 1.0:
                occ[i, j, k] = 0
                counts[1] += 1
        # voxels of one layer do not hide each other: they claim their pixels once the layer is done
        for q in range(starts[b], starts[b + 1]):
            n = order[q]
            i, j, k = ijk[n, 0], ijk[n, 1], ijk[n, 2]
            if occ[i, j, k] == 0:
                continue
            x, y, z = voxel_centre(origin, s, i, j, k)
            for c in range(C):
                c0, c1, r0, r1, _ = cover(P, sizes, c, x, y, z, half)
                for row in range(r0, r1 + 1):
                    for col in range(c0, c1 + 1):
                        marks[c, row, col] = 1
