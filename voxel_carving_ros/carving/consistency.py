"""Photo-consistency of one voxel: a monotone test over the views that see it.

Each view c contributes the pixels of the voxel's footprint inside its gate (the silhouette), with
mean colour m_c and within-footprint variance w_c (mean over R, G, B). A Lambertian surface voxel
looks the same from every view, so the means agree up to noise and the texture the footprints cover
differently; a voxel in free space shows each view a different point behind it. The test is pairwise:
views a and b agree when their pair statistic, over its limit, is at most 1:

- `stddev`: sigma^2_ab = |m_a - m_b|^2 / 6 (the colour variance of the pair) against
  photo_threshold^2 + (w_a + w_b) / 4: texture inside the footprints moves their means, and this
  allowance keeps textured true surface;
- `ftest`: the variance ratio sigma^2_ab / (noise^2 + (w_a + w_b) / 4) against f_threshold (the
  F test of the colour variance against image noise, with the same texture allowance);
- `r_consistent`: as `stddev`, with each view's mean taken from its footprint shifted by up to
  r_pixels, the closest pair of shifts (approximate space carving: absorbs calibration error).

A voxel is consistent when dropping at most `outliers` views leaves views that all agree pairwise;
its inconsistency is the smallest, over such drops, of the largest pair ratio left.

Why pairwise, and why the footprint ignores occlusion: the test is monotone. If a voxel fails with
some views, it fails with any superset (the pairs of a subset are pairs of the superset, and a drop
that rescues the superset rescues the subset), and a view's sample does not depend on the shape.
Carving only adds views to a voxel, so a voxel carved from a shape is carved from every shape inside
it: every carving order from any start that holds the photo hull ends at the same photo hull (Kutulakos
& Seitz, theorem 2). That is what lets a frame be carved from the previous frame's hull (temporal.py)
and give the answer carving from scratch gives. A view-averaged variance would not be monotone.

So a voxel needs outliers + 2 seeing views to be refuted; fewer cannot refute it.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from ..errors import InputError
from .projection import footprint

STDDEV, FTEST, R_CONSISTENT = 0, 1, 2
TESTS = {"stddev": STDDEV, "ftest": FTEST, "r_consistent": R_CONSISTENT}


@nb.njit(cache=True, inline="always")
def _window(images, gate, c, c0, c1, r0, r1, w, h):
    """Pixel count, mean colour and mean of squares over the gated pixels of a clipped rectangle."""
    n = 0
    s0, s1, s2, ss = 0.0, 0.0, 0.0, 0.0
    for row in range(max(r0, 0), min(r1, h - 1) + 1):
        for col in range(max(c0, 0), min(c1, w - 1) + 1):
            if gate[c, row, col]:
                p0 = np.float64(images[c, row, col, 0])
                p1 = np.float64(images[c, row, col, 1])
                p2 = np.float64(images[c, row, col, 2])
                s0 += p0
                s1 += p1
                s2 += p2
                ss += p0 * p0 + p1 * p1 + p2 * p2
                n += 1
    if n == 0:
        return 0, 0.0, 0.0, 0.0, 0.0
    return n, s0 / n, s1 / n, s2 / n, ss / n


@nb.njit(cache=True, inline="always")
def sample_view(P, sizes, fx, images, gate, c, x, y, z, half_s, r, means, within, nshift):
    """View c's sample of the voxel centred at (x, y, z): means[c, q] for the footprint and its shifts
    by up to r pixels (q = 0 unshifted), within[c], and nshift[c] = how many of them have pixels (0:
    no sample). Pixels outside the gate do not count."""
    c0, c1, r0, r1, _ = footprint(P, sizes, fx, c, x, y, z, half_s)
    w, h = sizes[c, 0], sizes[c, 1]
    n, m0, m1, m2, sq = _window(images, gate, c, c0, c1, r0, r1, w, h)
    nshift[c] = 0
    if n == 0:
        return
    means[c, 0, 0], means[c, 0, 1], means[c, 0, 2] = m0, m1, m2
    within[c] = max(sq - (m0 * m0 + m1 * m1 + m2 * m2), 0.0) / 3.0
    q = 1
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if dx == 0 and dy == 0:
                continue
            n, m0, m1, m2, _ = _window(images, gate, c, c0 + dx, c1 + dx, r0 + dy, r1 + dy, w, h)
            if n > 0:
                means[c, q, 0], means[c, q, 1], means[c, q, 2] = m0, m1, m2
                q += 1
    nshift[c] = q


@nb.njit(cache=True)
def pair_ratio(means, within, nshift, a, b, test, tau2, noise2, fmax):
    """Views a and b's statistic over its limit (<= 1: they agree)."""
    d2 = 1e300
    for qa in range(nshift[a]):
        for qb in range(nshift[b]):
            d = ((means[a, qa, 0] - means[b, qb, 0]) ** 2 + (means[a, qa, 1] - means[b, qb, 1]) ** 2
                 + (means[a, qa, 2] - means[b, qb, 2]) ** 2)
            d2 = min(d2, d)
    sigma2 = d2 / 6.0
    allowance = 0.25 * (within[a] + within[b])
    if test == FTEST:
        limit = fmax * (noise2 + allowance)
        return sigma2 / limit if limit > 0 else (np.inf if sigma2 > 0 else 0.0)
    if tau2 > 0:
        return max(sigma2 - allowance, 0.0) / tau2
    return np.inf if sigma2 > allowance else 0.0


@nb.njit(cache=True, inline="always")
def _worst_pair(ratio, alive):
    worst, wa, wb = 0.0, -1, -1
    C = ratio.shape[0]
    for a in range(C):
        if alive[a]:
            for b in range(a + 1, C):
                if alive[b] and ratio[a, b] > worst:
                    worst, wa, wb = ratio[a, b], a, b
    return worst, wa, wb


@nb.njit(cache=True)
def inconsistency(means, within, nshift, active, test, tau2, noise2, fmax, outliers, min_views=2):
    """The smallest, over drops of at most `outliers` of the `active` views, of the largest pair ratio
    left (<= 1: consistent; 0 with fewer than min_views views). `active` is left holding the views
    kept. The drops are searched exactly: the worst pair of a drop that is not final must lose one of
    its two views, so a branch on which one covers every drop (2^outliers leaves)."""
    C = active.shape[0]
    return inconsistency_into(means, within, nshift, active, test, tau2, noise2, fmax, outliers, min_views,
                              np.zeros((C, C)), np.empty(C, np.bool_))


@nb.njit(cache=True, inline="always")
def inconsistency_into(means, within, nshift, active, test, tau2, noise2, fmax, outliers, min_views, ratio, alive):
    """inconsistency() with scratch arrays ratio (C, C) and alive (C,) bool from the caller."""
    C = active.shape[0]
    k = 0
    for c in range(C):
        if active[c]:
            k += 1
    if k < max(min_views, 2):
        return 0.0
    for a in range(C):
        for b in range(a + 1, C):
            ratio[a, b] = 0.0
            if active[a] and active[b]:
                ratio[a, b] = pair_ratio(means, within, nshift, a, b, test, tau2, noise2, fmax)
    best, best_leaf = np.inf, 0
    for leaf in range(1 << outliers):
        alive[:] = active
        for level in range(outliers):
            worst, a, b = _worst_pair(ratio, alive)
            if a < 0 or worst == 0.0:
                break
            alive[a if ((leaf >> level) & 1) == 0 else b] = False
        worst, _, _ = _worst_pair(ratio, alive)
        if worst < best:
            best, best_leaf = worst, leaf
            if best == 0.0:
                break
    for level in range(outliers):  # replay the best leaf into `active`
        worst, a, b = _worst_pair(ratio, active)
        if a < 0 or worst == 0.0:
            break
        active[a if ((best_leaf >> level) & 1) == 0 else b] = False
    return best


def test_code(name: str) -> int:
    try:
        return TESTS[name]
    except KeyError:
        raise InputError(f"consistency: expected one of {', '.join(TESTS)}, got {name!r}") from None


def estimate_noise(images: list[np.ndarray], masks: list[np.ndarray] | None = None) -> float | None:
    """Image noise sigma (8-bit units): median over views of Immerkaer's estimate, made robust to edges
    with the median absolute response of the 3x3 noise-Laplacian (sum of squared taps 36), over the
    pixels of each mask (nonzero) when given: a black backdrop would say the noise is 0. None when no
    view has 100 such pixels (nothing to estimate from: an empty scene)."""
    import cv2

    kernel = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    sig = []
    for n, im in enumerate(images):
        where = None if masks is None else (masks[n] != 0)[1:-1, 1:-1]
        if where is not None and where.sum() < 100:
            continue
        planes = [im[..., ch] for ch in range(im.shape[2])] if im.ndim == 3 else [im]
        per_channel = []
        for plane in planes:
            resp = np.abs(cv2.filter2D(plane.astype(np.float32), cv2.CV_32F, kernel)[1:-1, 1:-1])
            per_channel.append(1.4826 * float(np.median(resp if where is None else resp[where])) / 6.0)
        sig.append(float(np.mean(per_channel)))
    return float(np.median(sig)) if sig else None
