"""Exact visibility for photo carving: per-camera item buffers made by casting every pixel's ray.

owner[c, row, col] is the linear index of the first occupied voxel that the ray through the centre of
pixel (col, row) of camera c meets (-1: none, or the pixel is gated out), tent[c, row, col] the ray
parameter where it enters that voxel; with rays centre + t M^-1 (u, v, 1), t is the depth zc of the
projection rule. A view sees a voxel when the pixel of the voxel's centre is owned by it (gvc.py).

Carving only removes voxels, so the space in front of an owner stays empty: when owners are carved,
their pixels are re-cast from tent onward, and only those pixels change hands, always to voxels
behind. That makes visibility incremental: each iteration of GVC costs what it carves, not the image
size (Culbertson et al. refresh whole item buffers; this is the same visibility, exactly).

The first cast starts each ray at a depth bound taken from a splat of the surface voxels' cover
rectangles (nearest corner depth): the first occupied voxel along a ray from empty space is a surface
voxel, its cover contains the pixel, and no point of it is nearer than its nearest corner, so rays
start close to their hit, and pixels no cover reaches are empty without a cast.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from ..parallel import pick, pick_scan, serial_twin
from .projection import cover, pixel_of, ray_frames, unravel, voxel_centre

NONE = -1


@nb.njit(cache=True, inline="always")
def march(ox, oy, oz, dx, dy, dz, t0, origin, s, occ):
    """First occupied voxel (linear index, entry t) along o + t d from t >= t0 (Amanatides & Woo);
    (-1, 0) when the ray leaves the grid first."""
    nx, ny, nz = occ.shape
    tmin, tmax = t0, 1e300
    o3 = (ox, oy, oz)
    d3 = (dx, dy, dz)
    n3 = (nx, ny, nz)
    for a in range(3):
        lo = origin[a]
        hi = origin[a] + n3[a] * s
        if abs(d3[a]) < 1e-300:
            if o3[a] < lo or o3[a] > hi:
                return NONE, 0.0
            continue
        ta, tb = (lo - o3[a]) / d3[a], (hi - o3[a]) / d3[a]
        if ta > tb:
            ta, tb = tb, ta
        tmin, tmax = max(tmin, ta), min(tmax, tb)
    if tmin >= tmax:
        return NONE, 0.0
    t = tmin
    i = min(max(int(np.floor((ox + t * dx - origin[0]) / s)), 0), nx - 1)
    j = min(max(int(np.floor((oy + t * dy - origin[1]) / s)), 0), ny - 1)
    k = min(max(int(np.floor((oz + t * dz - origin[2]) / s)), 0), nz - 1)
    si, sj, sk = (1 if dx > 0 else -1), (1 if dy > 0 else -1), (1 if dz > 0 else -1)
    inf = 1e300
    tx = (origin[0] + (i + (si > 0)) * s - ox) / dx if dx != 0 else inf
    ty = (origin[1] + (j + (sj > 0)) * s - oy) / dy if dy != 0 else inf
    tz = (origin[2] + (k + (sk > 0)) * s - oz) / dz if dz != 0 else inf
    ddx = s / abs(dx) if dx != 0 else inf
    ddy = s / abs(dy) if dy != 0 else inf
    ddz = s / abs(dz) if dz != 0 else inf
    while True:
        if occ[i, j, k]:
            return (i * ny + j) * nz + k, t
        if tx <= ty and tx <= tz:
            i += si
            t = tx
            tx += ddx
            if i < 0 or i >= nx:
                return NONE, 0.0
        elif ty <= tz:
            j += sj
            t = ty
            ty += ddy
            if j < 0 or j >= ny:
                return NONE, 0.0
        else:
            k += sk
            t = tz
            tz += ddz
            if k < 0 or k >= nz:
                return NONE, 0.0


@nb.njit(cache=True, inline="always")
def box_entry(ox, oy, oz, dx, dy, dz, lo, hi):
    """Where o + t d enters the box lo..hi (world, 3 each; 0 from inside), slab by slab; a ray that
    misses it gets its farthest entry (a march from there finds nothing before the box)."""
    t = 0.0
    o3 = (ox, oy, oz)
    d3 = (dx, dy, dz)
    for a in range(3):
        if abs(d3[a]) > 1e-300:
            ta, tb = (lo[a] - o3[a]) / d3[a], (hi[a] - o3[a]) / d3[a]
            t = max(t, min(ta, tb))
    return t


@nb.njit(cache=True, inline="always")
def shade(ox, oy, oz, dx, dy, dz, t0, t1, origin, s, hull, occ, out):
    """out[v] = 1 for the voxels v of the hull that are empty in occ along o + t d for t0 <= t < t1 (the
    segment a nearer owner now hides: those voxels lost this view)."""
    nx, ny, nz = occ.shape
    tmin, tmax = t0, t1
    o3 = (ox, oy, oz)
    d3 = (dx, dy, dz)
    n3 = (nx, ny, nz)
    for a in range(3):
        lo = origin[a]
        hi = origin[a] + n3[a] * s
        if abs(d3[a]) < 1e-300:
            if o3[a] < lo or o3[a] > hi:
                return
            continue
        ta, tb = (lo - o3[a]) / d3[a], (hi - o3[a]) / d3[a]
        if ta > tb:
            ta, tb = tb, ta
        tmin, tmax = max(tmin, ta), min(tmax, tb)
    if tmin >= tmax:
        return
    t = tmin
    i = min(max(int(np.floor((ox + t * dx - origin[0]) / s)), 0), nx - 1)
    j = min(max(int(np.floor((oy + t * dy - origin[1]) / s)), 0), ny - 1)
    k = min(max(int(np.floor((oz + t * dz - origin[2]) / s)), 0), nz - 1)
    si, sj, sk = (1 if dx > 0 else -1), (1 if dy > 0 else -1), (1 if dz > 0 else -1)
    inf = 1e300
    tx = (origin[0] + (i + (si > 0)) * s - ox) / dx if dx != 0 else inf
    ty = (origin[1] + (j + (sj > 0)) * s - oy) / dy if dy != 0 else inf
    tz = (origin[2] + (k + (sk > 0)) * s - oz) / dz if dz != 0 else inf
    ddx = s / abs(dx) if dx != 0 else inf
    ddy = s / abs(dy) if dy != 0 else inf
    ddz = s / abs(dz) if dz != 0 else inf
    while t < tmax:
        if hull[i, j, k] and not occ[i, j, k]:
            out[(i * ny + j) * nz + k] = 1
        if tx <= ty and tx <= tz:
            i += si
            t = tx
            tx += ddx
            if i < 0 or i >= nx:
                return
        elif ty <= tz:
            j += sj
            t = ty
            ty += ddy
            if j < 0 or j >= ny:
                return
        else:
            k += sk
            t = tz
            tz += ddz
            if k < 0 or k >= nz:
                return


@nb.njit(cache=True, nogil=True, parallel=True)
def _near_kernel(surf, P, sizes, origin, s, zstart):
    half = 0.5 * s
    for c in nb.prange(P.shape[0]):  # one camera per thread: no races on its buffer
        for n in range(surf.shape[0]):
            x, y, z = voxel_centre(origin, s, surf[n, 0], surf[n, 1], surf[n, 2])
            c0, c1, r0, r1, zmin = cover(P, sizes, c, x, y, z, half)
            for row in range(r0, r1 + 1):
                for col in range(c0, c1 + 1):
                    if zmin < zstart[c, row, col]:
                        zstart[c, row, col] = zmin


@nb.njit(cache=True, nogil=True, parallel=True)
def _near_box_kernel(ijk, P, sizes, origin, s, zstart, roi):
    """_near_kernel, and roi[c] (r0, r1, c0, c1; end exclusive) grown to hold every cover written."""
    half = 0.5 * s
    for c in nb.prange(P.shape[0]):
        for n in range(ijk.shape[0]):
            x, y, z = voxel_centre(origin, s, ijk[n, 0], ijk[n, 1], ijk[n, 2])
            c0, c1, r0, r1, zmin = cover(P, sizes, c, x, y, z, half)
            if c0 > c1 or r0 > r1:
                continue
            roi[c, 0], roi[c, 1] = min(roi[c, 0], r0), max(roi[c, 1], r1 + 1)
            roi[c, 2], roi[c, 3] = min(roi[c, 2], c0), max(roi[c, 3], c1 + 1)
            for row in range(r0, r1 + 1):
                for col in range(c0, c1 + 1):
                    if zmin < zstart[c, row, col]:
                        zstart[c, row, col] = zmin


@nb.njit(cache=True, nogil=True, parallel=True)
def _cast_kernel(centres, Minv, sizes, gate, zstart, origin, s, occ, owner, tent):
    C, H = owner.shape[0], owner.shape[1]
    for q in nb.prange(C * H):
        c, row = q // H, q % H
        if row >= sizes[c, 1]:
            continue
        for col in range(sizes[c, 0]):
            owner[c, row, col] = NONE
            z0 = zstart[c, row, col]
            if z0 == np.inf:
                continue
            zstart[c, row, col] = np.inf  # left all inf for the next user (ItemBuffers' scratch depth buffer)
            if gate[c, row, col] == 0:
                continue
            dx = Minv[c, 0, 0] * col + Minv[c, 0, 1] * row + Minv[c, 0, 2]
            dy = Minv[c, 1, 0] * col + Minv[c, 1, 1] * row + Minv[c, 1, 2]
            dz = Minv[c, 2, 0] * col + Minv[c, 2, 1] * row + Minv[c, 2, 2]
            v, t = march(centres[c, 0], centres[c, 1], centres[c, 2], dx, dy, dz, max(z0 * (1 - 1e-7), 0.0),
                         origin, s, occ)
            owner[c, row, col] = v
            tent[c, row, col] = t


@nb.njit(cache=True, nogil=True, parallel=True)
def _recast_kernel(carved, centres, Minv, P, sizes, origin, s, occ, owner, tent, offsets, found):
    # Each pixel has one owner, so threads working on different carved voxels touch disjoint pixels;
    # the carved voxels are already empty in occ, so no ray stops at one of them. The new owner of each
    # re-cast pixel goes to found[offsets[n]:offsets[n + 1]] (room for the cover rectangles; -1 unused).
    nx, ny, nz = occ.shape
    half = 0.5 * s
    for n in nb.prange(carved.shape[0]):
        v = carved[n]
        i, j, k = unravel(v, ny, nz)
        x, y, z = voxel_centre(origin, s, i, j, k)
        m = offsets[n]
        for c in range(P.shape[0]):
            c0, c1, r0, r1, _ = cover(P, sizes, c, x, y, z, half)
            for row in range(r0, r1 + 1):
                for col in range(c0, c1 + 1):
                    if owner[c, row, col] != v:
                        continue
                    dx = Minv[c, 0, 0] * col + Minv[c, 0, 1] * row + Minv[c, 0, 2]
                    dy = Minv[c, 1, 0] * col + Minv[c, 1, 1] * row + Minv[c, 1, 2]
                    dz = Minv[c, 2, 0] * col + Minv[c, 2, 1] * row + Minv[c, 2, 2]
                    w, t = march(centres[c, 0], centres[c, 1], centres[c, 2], dx, dy, dz, tent[c, row, col],
                                 origin, s, occ)
                    owner[c, row, col] = w
                    tent[c, row, col] = t
                    found[m] = w
                    m += 1


_recast_kernel_serial = serial_twin(_recast_kernel)  # most rounds re-cast a few dozen voxels


@nb.njit(cache=True, nogil=True, parallel=True)
def _update_kernel(centres, Minv, roi, gate_old, gate, zadd, origin, s, occ, flat, owner, tent, gained, lost,
                   keep_owner, keep_tent, lo, hi, nearer, span):
    # The cast occupancy became occ by removing voxels (now empty in occ) and adding voxels (zadd: the
    # nearest corner depth of the added voxels covering each pixel, inf where none does). A ray's first
    # occupied voxel is then its old owner, if still there and no added voxel starts before it; a voxel
    # behind a removed owner (from its entry on); or an added voxel (from zadd on): the same owner as a
    # cast of occ. Outside roi (per camera) no pixel is gated, was, or is covered by an added voxel.
    # gained/lost[v] = 1 for the voxels that gained or lost a pixel; zadd is left all inf. keep_owner and
    # keep_tent (unless empty) get the buffers as they were, inside roi. flat: occ raveled, read at the old
    # owner's linear index (unravelling it took three 64-bit divisions a pixel). nearer (unless empty):
    # 1 where the ray now stops nearer than before (a new owner where there was none, or an entry t below
    # the old one), span[c, row] grown to hold those columns (only there can an owner hide what it did
    # not: temporal.Shadows).
    C = owner.shape[0]
    keep = keep_owner.shape == owner.shape
    near_out = nearer.shape == owner.shape
    rows = roi[:, 1] - roi[:, 0]
    starts = np.zeros(C + 1, np.int64)
    for c in range(C):
        starts[c + 1] = starts[c] + max(rows[c], 0)
    for q in nb.prange(starts[C]):
        c = 0
        while starts[c + 1] <= q:
            c += 1
        row = roi[c, 0] + q - starts[c]
        n_lo, n_hi = owner.shape[2], 0  # the columns of this row that stop nearer
        for col in range(roi[c, 2], roi[c, 3]):
            old = owner[c, row, col]
            if keep:
                keep_owner[c, row, col], keep_tent[c, row, col] = old, tent[c, row, col]
            za = zadd[c, row, col]
            if za != np.inf:  # written only where an added voxel's cover was: the rest stays clean in cache
                zadd[c, row, col] = np.inf
            if gate[c, row, col] == 0:
                w, t = NONE, 0.0
            else:
                told = tent[c, row, col]
                t0 = -1.0
                if gate_old[c, row, col] == 0:
                    t0 = 0.0  # newly gated: a whole cast, from where the ray enters the box around occ
                    if lo.shape[0] == 3:
                        dx = Minv[c, 0, 0] * col + Minv[c, 0, 1] * row + Minv[c, 0, 2]
                        dy = Minv[c, 1, 0] * col + Minv[c, 1, 1] * row + Minv[c, 1, 2]
                        dz = Minv[c, 2, 0] * col + Minv[c, 2, 1] * row + Minv[c, 2, 2]
                        t0 = box_entry(centres[c, 0], centres[c, 1], centres[c, 2], dx, dy, dz, lo, hi) * (1 - 1e-7)
                elif old >= 0:
                    if flat[old] == 0:
                        t0 = min(told, za * (1 - 1e-7))
                    elif za < told:
                        t0 = za * (1 - 1e-7)
                elif za != np.inf:
                    t0 = za * (1 - 1e-7)
                if t0 < 0.0:
                    continue  # the owner stands
                dx = Minv[c, 0, 0] * col + Minv[c, 0, 1] * row + Minv[c, 0, 2]
                dy = Minv[c, 1, 0] * col + Minv[c, 1, 1] * row + Minv[c, 1, 2]
                dz = Minv[c, 2, 0] * col + Minv[c, 2, 1] * row + Minv[c, 2, 2]
                w, t = march(centres[c, 0], centres[c, 1], centres[c, 2], dx, dy, dz, max(t0, 0.0), origin, s, occ)
            if near_out and w >= 0 and (old < 0 or t < tent[c, row, col]):
                nearer[c, row, col] = 1
                n_lo, n_hi = min(n_lo, col), col + 1
            if w != old:
                owner[c, row, col] = w
                tent[c, row, col] = t
                if w >= 0:
                    gained[w] = 1
                if old >= 0:
                    lost[old] = 1
            elif w >= 0:
                tent[c, row, col] = t
        if near_out and n_hi > 0:
            span[c, row, 0], span[c, row, 1] = min(span[c, row, 0], n_lo), max(span[c, row, 1], n_hi)


@nb.njit(cache=True, nogil=True, parallel=True)
def _shadow_kernel(centres, Minv, box, gate_old, owner_old, tent_old, owner, tent, origin, s, hull, occ, shadow, only):
    C, H = owner.shape[0], owner.shape[1]
    masked = only.shape == owner.shape
    for q in nb.prange(C * H):
        c, row = q // H, q % H
        if row < box[c, 1] or row >= box[c, 1] + box[c, 3]:
            continue
        for col in range(box[c, 0], box[c, 0] + box[c, 2]):
            if masked and not only[c, row, col]:
                continue
            w, old = owner[c, row, col], owner_old[c, row, col]
            if w < 0 or not gate_old[c, row, col] or (old >= 0 and tent[c, row, col] >= tent_old[c, row, col]):
                continue
            dx = Minv[c, 0, 0] * col + Minv[c, 0, 1] * row + Minv[c, 0, 2]
            dy = Minv[c, 1, 0] * col + Minv[c, 1, 1] * row + Minv[c, 1, 2]
            dz = Minv[c, 2, 0] * col + Minv[c, 2, 1] * row + Minv[c, 2, 2]
            shade(centres[c, 0], centres[c, 1], centres[c, 2], dx, dy, dz, tent[c, row, col],
                  tent_old[c, row, col] if old >= 0 else 1e300, origin, s, hull, occ, shadow)


@nb.njit(cache=True, nogil=True)
def _unseen_kernel(ids, P, sizes, centres, Minv, gate, owner, tent, origin, s, ny, nz, out):
    # out[n] = 1 when voxel ids[n] (empty), were it occupied, would own the pixel of its centre in no view:
    # where the pixel is gated, its ray enters the voxel's cube (slab by slab) and meets no owner before
    for n in range(ids.shape[0]):
        i, j, k = unravel(ids[n], ny, nz)
        x, y, z = voxel_centre(origin, s, i, j, k)
        seen = False
        for c in range(P.shape[0]):
            col, row, inside = pixel_of(P, sizes, c, x, y, z)
            if not inside or not gate[c, row, col]:
                continue
            d3 = (Minv[c, 0, 0] * col + Minv[c, 0, 1] * row + Minv[c, 0, 2],
                  Minv[c, 1, 0] * col + Minv[c, 1, 1] * row + Minv[c, 1, 2],
                  Minv[c, 2, 0] * col + Minv[c, 2, 1] * row + Minv[c, 2, 2])
            ijk = (i, j, k)
            t0, t1 = 0.0, 1e300
            for a in range(3):
                lo, hi = origin[a] + ijk[a] * s, origin[a] + (ijk[a] + 1) * s
                if abs(d3[a]) < 1e-300:
                    if centres[c, a] < lo or centres[c, a] > hi:
                        t0 = t1 = 0.0
                    continue
                ta, tb = (lo - centres[c, a]) / d3[a], (hi - centres[c, a]) / d3[a]
                t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
            if t0 >= t1:  # the ray misses the cube: the voxel could not own this pixel
                continue
            if owner[c, row, col] < 0 or tent[c, row, col] > t0:
                seen = True
                break
        out[n] = not seen


@nb.njit(cache=True, nogil=True)
def _cover_areas(carved, P, sizes, origin, s, shape, areas):
    # on the calling thread: a few rectangles a voxel, cheaper than a parallel region's start and barrier
    nx, ny, nz = shape
    for n in range(carved.shape[0]):
        v = carved[n]
        i, j, k = unravel(v, ny, nz)
        x, y, z = voxel_centre(origin, s, i, j, k)
        a = 0
        for c in range(P.shape[0]):
            c0, c1, r0, r1, _ = cover(P, sizes, c, x, y, z, 0.5 * s)
            if c0 <= c1 and r0 <= r1:
                a += (c1 - c0 + 1) * (r1 - r0 + 1)
        areas[n + 1] = a


@nb.njit(cache=True, nogil=True)
def unique_ids(found, flags):
    """The ids >= 0 of `found`, each once, in first-seen order (flags: a zeroed uint8 scratch array over
    the grid, left zeroed)."""
    out = np.empty(found.shape[0], np.int64)
    n = 0
    for q in range(found.shape[0]):
        w = found[q]
        if w >= 0 and not flags[w]:
            flags[w] = 1
            out[n] = w
            n += 1
    for q in range(n):
        flags[out[q]] = 0
    return out[:n]


@nb.njit(cache=True, nogil=True, parallel=True)
def _flag_owners(owner, flags):
    C, H, W = owner.shape
    for q in nb.prange(C * H):  # racing writes of the same 1 are harmless
        c, row = q // H, q % H
        for col in range(W):
            v = owner[c, row, col]
            if v >= 0:
                flags[v] = 1


@nb.njit(cache=True, inline="always")
def _line_set(words, L):
    """Whether cache line L (8 words, 64 flags) holds a nonzero flag."""
    w = 8 * L
    return (words[w] | words[w + 1] | words[w + 2] | words[w + 3] | words[w + 4] | words[w + 5] | words[w + 6]
            | words[w + 7]) != 0


@nb.njit(cache=True, nogil=True, parallel=True)
def flagged_ids(flags):
    """Indices of the nonzero flags, ascending: chunks of cache lines counted in parallel, then filled at
    their offsets; a line of zero flags is skipped in one test."""
    n = flags.shape[0]
    lines = n // 64
    words = flags[:lines * 64].view(np.uint64)
    chunk = 256  # lines a chunk (16 KiB)
    chunks = (lines + chunk - 1) // chunk
    counts = np.zeros(chunks + 2, np.int64)  # the last one: the flags after the last whole line
    for q in nb.prange(chunks):
        m = 0
        for L in range(q * chunk, min(q * chunk + chunk, lines)):
            if _line_set(words, L):
                for b in range(64 * L, 64 * L + 64):
                    m += flags[b] != 0
        counts[q + 1] = m
    for b in range(64 * lines, n):
        counts[chunks + 1] += flags[b] != 0
    for q in range(chunks + 1):
        counts[q + 1] += counts[q]
    out = np.empty(counts[chunks + 1], np.int64)
    for q in nb.prange(chunks):
        m = counts[q]
        for L in range(q * chunk, min(q * chunk + chunk, lines)):
            if _line_set(words, L):
                for b in range(64 * L, 64 * L + 64):
                    if flags[b]:
                        out[m] = b
                        m += 1
    m = counts[chunks]
    for b in range(64 * lines, n):
        if flags[b]:
            out[m] = b
            m += 1
    return out


_flagged_ids_serial = serial_twin(flagged_ids)  # a scan: serial where it is faster (parallel.py)


def flagged(flags: np.ndarray) -> np.ndarray:
    """flagged_ids(flags), on the calling thread where the flags are few megabytes (parallel.pick_scan)."""
    return pick_scan(flagged_ids, _flagged_ids_serial, flags.shape[0])(flags)


NO_OWNER = np.zeros((0, 0, 0), np.int32)  # update without keeping the old buffers
NO_BOUNDS = np.zeros(0)  # update without a box around the occupancy
NO_TENT = np.zeros((0, 0, 0), np.float32)
NO_MASK = np.zeros((0, 0, 0), np.uint8)  # update without recording where rays stop nearer; shadows over all of box
NO_SPAN = np.zeros((0, 0, 2), np.int64)


class ItemBuffers:
    """owner/tent buffers (C, Hmax, Wmax) of one frame set, kept exact while voxels are carved."""

    def __init__(self, P: np.ndarray, sizes: np.ndarray, gate: np.ndarray, origin: np.ndarray, voxel_size: float,
                 reuse: "ItemBuffers | None" = None):
        """reuse: buffers nobody reads any more, whose arrays (of the same shape) these take over: a frame
        set would otherwise allocate and fill 30 MB (owner, tent, the depth buffer) for its first cast."""
        self.P = np.ascontiguousarray(P, dtype=np.float64)
        self.sizes = sizes
        self.gate = gate
        self.origin = np.asarray(origin, np.float64)
        self.s = float(voxel_size)
        self.centres, self.Minv = ray_frames(self.P)
        C, H, W = gate.shape
        self.shape = None  # the grid's, set by cast
        if reuse is not None and reuse.owner is not None and reuse.owner.shape == (C, H, W):
            # as they are: cast writes every pixel of each image (and no one writes the padding of a
            # smaller one, NONE since they were made), tent is read only where owner is not NONE, and
            # the depth buffer is kept all inf
            self.owner, self.tent, self._zadd = reuse.owner, reuse.tent, reuse._zadd
            reuse.owner = reuse.tent = reuse._zadd = None
        else:
            self.owner = np.full((C, H, W), NONE, np.int32)
            self.tent = np.zeros((C, H, W), np.float32)
            self._zadd = None  # the scratch depth buffer of cast and update, kept all inf between calls

    def _depth(self) -> np.ndarray:
        """The scratch depth buffer (all inf; its users leave it so)."""
        if self._zadd is None:
            self._zadd = np.full(self.owner.shape, np.inf, np.float32)
        return self._zadd

    def cast(self, occ: np.ndarray, surface_ijk: np.ndarray) -> None:
        """Cast every gated pixel against the occupancy `occ` (uint8 [nx, ny, nz])."""
        self.shape = occ.shape
        zstart = self._depth()
        if len(surface_ijk):
            _near_kernel(np.ascontiguousarray(surface_ijk, np.int64), self.P, self.sizes, self.origin, self.s, zstart)
        _cast_kernel(self.centres, self.Minv, self.sizes, self.gate, zstart, self.origin, self.s, occ,
                     self.owner, self.tent)

    def update(self, occ: np.ndarray, gate: np.ndarray, box: np.ndarray, added_ijk: np.ndarray, gained: np.ndarray,
               lost: np.ndarray, keep: tuple | None = None, bounds: tuple | None = None,
               nearer: tuple | None = None) -> np.ndarray:
        """Make the buffers those of a cast of `occ` under `gate`, from buffers cast (and kept) for an
        occupancy that differs from occ by the voxels `added_ijk` (N, 3; its surface voxels suffice: a
        ray meets a surface voxel first) and by voxels removed, and from another gate: only the pixels
        that can change are re-cast. box: (C, 4) x, y, w, h around the old and the new gate of each
        camera. gained/lost (uint8 over the grid, modified): 1 for the voxels that gained or lost a
        pixel. Returns the box (C, 4) x, y, w, h of the pixels re-cast: `box` grown by the added voxels'
        covers. keep: (owner, tent) arrays of the buffers' shape that get the buffers as they were before,
        inside that box (what the views saw, for temporal.Shadows), in the same pass. bounds: (lo, hi)
        world corners of a box holding every voxel of occ, where a newly gated pixel's ray starts (no
        voxel lies before it; from the grid's edge, 92 steps a ray on `wave`). nearer: (mask, span): the
        (C, H, W) uint8 mask gets 1 where a ray now stops nearer than before (a new owner where there was
        none, or a smaller entry t), and span (C, H, 2) int64 each row's columns [lo, hi) grown to hold
        them (start it at (W, 0)): only there can these buffers hide what the old ones saw."""
        self._depth()
        roi = np.stack([box[:, 1], box[:, 1] + box[:, 3], box[:, 0], box[:, 0] + box[:, 2]], axis=1).astype(np.int64)
        roi[box[:, 3] == 0] = (self.owner.shape[1], 0, self.owner.shape[2], 0)  # empty: grown by the covers
        if len(added_ijk):
            _near_box_kernel(np.ascontiguousarray(added_ijk, np.int64), self.P, self.sizes, self.origin, self.s,
                             self._zadd, roi)
        roi[:, 1] = np.maximum(roi[:, 1], roi[:, 0])
        keep_owner, keep_tent = (NO_OWNER, NO_TENT) if keep is None else keep
        lo, hi = (NO_BOUNDS, NO_BOUNDS) if bounds is None else (np.asarray(b, np.float64) for b in bounds)
        mask, span = (NO_MASK, NO_SPAN) if nearer is None else nearer
        _update_kernel(self.centres, self.Minv, roi, self.gate, gate, self._zadd, self.origin, self.s, occ,
                       occ.reshape(-1), self.owner, self.tent, gained, lost, keep_owner, keep_tent, lo, hi, mask, span)
        self.gate = gate
        return np.stack([roi[:, 2], roi[:, 0], np.maximum(roi[:, 3] - roi[:, 2], 0), roi[:, 1] - roi[:, 0]], axis=1)

    def shadows(self, owner_old: np.ndarray, tent_old: np.ndarray, gate_old: np.ndarray, box: np.ndarray,
                hull: np.ndarray, occ: np.ndarray, out: np.ndarray, only: np.ndarray | None = None) -> None:
        """out[v] = 1 (uint8 over the grid) for the hull voxels empty in occ that these buffers hide from a
        view the old buffers (owner_old, tent_old under gate_old) did not: behind a nearer owner, up to
        the old one. Such a voxel lost a view, so it may be consistent now. box: (C, 4) x, y, w, h
        holding the gates; only: a (C, H, W) uint8 mask, the pixels to read (update's `nearer`: no other
        pixel stops nearer than before), or None: all in box."""
        _shadow_kernel(self.centres, self.Minv, np.asarray(box, np.int64), gate_old, owner_old, tent_old, self.owner,
                       self.tent, self.origin, self.s, hull, occ, out, NO_MASK if only is None else only)

    def unseen(self, ids: np.ndarray, shape: tuple) -> np.ndarray:
        """bool per voxel of `ids` (linear indices of empty voxels of a grid of `shape`): whether no view
        would see it, were it occupied (the pixel of its centre is ungated, outside the image, or its ray
        meets an owner before the voxel, in every camera). Such a voxel is kept by a carving (unseen
        space belongs to the photo hull), whatever its colours."""
        out = np.zeros(len(ids), np.uint8)
        if len(ids):
            _unseen_kernel(np.ascontiguousarray(ids, np.int64), self.P, self.sizes, self.centres, self.Minv, self.gate,
                           self.owner, self.tent, self.origin, self.s, shape[1], shape[2], out)
        return out.astype(bool)

    def recast(self, occ: np.ndarray, carved: np.ndarray, flags: np.ndarray) -> np.ndarray:
        """After `carved` (linear indices) were emptied in `occ`: re-cast the pixels they owned (all in
        their cover rectangles); returns the pixels' new owners, each once (flags: a zeroed uint8 scratch
        array over the grid, left zeroed)."""
        if not len(carved):
            return np.zeros(0, np.int64)
        offsets = np.zeros(len(carved) + 1, np.int64)
        _cover_areas(carved, self.P, self.sizes, self.origin, self.s, occ.shape, offsets)
        np.cumsum(offsets, out=offsets)
        found = np.full(int(offsets[-1]), NONE, np.int64)
        pick(_recast_kernel, _recast_kernel_serial, len(carved))(
            carved, self.centres, self.Minv, self.P, self.sizes, self.origin, self.s, occ, self.owner, self.tent,
            offsets, found)
        return unique_ids(found, flags)

    def owners(self) -> np.ndarray:
        """Linear indices of the voxels that own at least one pixel (sorted)."""
        flags = np.zeros(int(np.prod(self.shape)), np.uint8)
        _flag_owners(self.owner, flags)
        return flagged(flags)


def warmup(P: np.ndarray, sizes: np.ndarray, gate: np.ndarray, origin: np.ndarray, voxel_size: float) -> None:
    """Cast and re-cast once on a 2^3 grid (compile or cache load): a warm-up whose carving carves
    nothing would leave the re-cast kernels to the first real frame set."""
    occ = np.ones((2, 2, 2), np.uint8)
    bufs = ItemBuffers(P, sizes, gate, origin, voxel_size)
    bufs.cast(occ, np.argwhere(occ))
    occ[0, 0, 0] = 0
    bufs.recast(occ, np.zeros(1, np.int64), np.zeros(occ.size, np.uint8))
