"""Layered sweeps with visibility masks: the engine of voxel coloring and of space carving's plane sweeps.

Voxels are visited layer by layer, nearest layer to the active cameras first. A voxel is tested with
the footprint pixels of the active cameras that no voxel of an earlier layer has claimed (marks); after
a layer, the cover rectangles of its remaining voxels are claimed in those cameras. Space carving
passes exact item buffers instead (visibility.py), which say the same and more. When every active
camera lies in front of the layers already visited (voxel coloring's ordinal visibility; the cameras
in front of a space-carving plane), whatever hides a voxel lies in an earlier layer, so the marks are
its visibility.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from .consistency import add_pixel, consistent, finish
from .projection import cover, footprint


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
def layers_kernel(ijk, order, starts, layer_ids, camsets, surface_only, occ, marks, owner, tent, dz, images, gate,
                  P, sizes, fx, origin, s, test, tau2, noise2, fmax, outliers, min_views, counts, carved):
    """Visit layers layer_ids in order; layer b holds ijk[order[starts[b]:starts[b + 1]]] and is seen by
    the cameras c with camsets[b, c] != 0. surface_only: test only surface voxels (re-testing those a carve
    in the same layer exposes). With item buffers (owner, tent; owner.shape[0] == 0: none) a pixel also
    needs its first hit within dz[c] of the voxel's depth: what the sweep's marks cannot see (voxels of
    the same layer) hides it, and a pixel whose ray passes beside the voxel does not see it.
    counts[0] += voxels tested, counts[1] += voxels carved; carved[...] lists them (linear indices)."""
    nx, ny, nz = occ.shape
    depth_test = owner.shape[0] > 0
    # With exact buffers of the shape at the sweep's start the marks add nothing: a voxel kept in an
    # earlier layer still owns its pixels, one carved in this sweep too (until the re-cast after it),
    # and either fails the depth test for what lies behind. So marks are kept only without buffers.
    use_marks = not depth_test
    C = P.shape[0]
    acc = np.empty((C, 7))
    means = np.zeros((C, 3))
    within = np.zeros(C)
    active = np.zeros(C, np.bool_)
    half = 0.5 * s
    tested_flag = np.zeros(ijk.shape[0], np.uint8)
    for b in layer_ids:
        cams = camsets[b]
        if not cams.any():
            continue
        again = True
        while again:
            again = False
            for q in range(starts[b], starts[b + 1]):
                n = order[q]
                i, j, k = ijk[n, 0], ijk[n, 1], ijk[n, 2]
                if occ[i, j, k] == 0 or tested_flag[n]:
                    continue
                if surface_only and not is_surface(occ, i, j, k):
                    continue
                tested_flag[n] = 1
                x, y, z = origin[0] + (i + 0.5) * s, origin[1] + (j + 0.5) * s, origin[2] + (k + 0.5) * s
                acc[:] = 0.0
                for c in range(C):
                    if not cams[c]:
                        continue
                    c0, c1, r0, r1, zc = footprint(P, sizes, fx, c, x, y, z, half)
                    for row in range(r0, r1 + 1):
                        for col in range(c0, c1 + 1):
                            if depth_test and (owner[c, row, col] < 0 or abs(tent[c, row, col] - zc) > dz[c]):
                                continue
                            if gate[c, row, col] and (not use_marks or marks[c, row, col] == 0):
                                add_pixel(acc, c, np.float64(images[c, row, col, 0]),
                                          np.float64(images[c, row, col, 1]), np.float64(images[c, row, col, 2]))
                finish(acc, means, within, active)
                counts[0] += 1
                if not consistent(means, within, active, test, tau2, noise2, fmax, outliers, min_views):
                    occ[i, j, k] = 0
                    carved[counts[1]] = (i * ny + j) * nz + k
                    counts[1] += 1
                    again = surface_only  # neighbours in this layer may now be surface
        for q in range(starts[b], starts[b + 1] if use_marks else starts[b]):
            n = order[q]
            i, j, k = ijk[n, 0], ijk[n, 1], ijk[n, 2]
            if occ[i, j, k] == 0 or (surface_only and not is_surface(occ, i, j, k)):
                continue
            x, y, z = origin[0] + (i + 0.5) * s, origin[1] + (j + 0.5) * s, origin[2] + (k + 0.5) * s
            for c in range(C):
                if cams[c]:
                    c0, c1, r0, r1, _ = cover(P, sizes, c, x, y, z, half)
                    for row in range(r0, r1 + 1):
                        for col in range(c0, c1 + 1):
                            marks[c, row, col] = 1
