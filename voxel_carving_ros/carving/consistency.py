"""Photo-consistency of one voxel from its footprint statistics in the views that see it.

Each view c that sees the voxel contributes n_c footprint pixels with mean colour m_c and within-
footprint variance w_c (mean over R, G, B). A Lambertian surface voxel looks the same from every view,
so the views' means agree up to noise and up to the texture its footprints cover differently; a voxel
in free space shows each view a different point behind it, so they disagree. The tests compare the
spread of the means, sigma^2 = sum_c |m_c - mean m|^2 / (3 (k - 1)) over the k seeing views, with:

- `stddev`: photo_threshold^2 + w/2, w = mean of w_c: the footprints of one surface patch differ from
  view to view, so texture inside them moves the means; this allowance keeps textured true surface
  (a plain std-dev carve that is right at one threshold eats the object at half of it);
- `ftest`: the variance ratio sigma^2 / (noise^2 + w/2) against f_threshold (Seitz & Dyer's F test of
  the voxel's colour variance against the image noise, with the same texture allowance);
- `r_consistent`: as `stddev`, but each view's mean may come from the footprint shifted by up to
  r_pixels (Kutulakos' approximate space carving: absorbs calibration error); the shift is chosen by
  the visibility engine, the test is the same.

Robustness: before the test the `outliers` views whose removal shrinks sigma most are dropped (a
specular highlight, a mis-segmented edge, a view the calibration gets wrong), as long as two views
remain. A voxel seen by fewer than two views cannot be refuted and is consistent (space carving's
sweeps, which see a voxel from the cameras before the plane only, ask for three). With silhouettes,
`photo_calibrate` scales the limit per frame set to what the hull's rim voxels need (gvc.calibrated).
"""
from __future__ import annotations

import numba as nb
import numpy as np

STDDEV, FTEST, R_CONSISTENT = 0, 1, 2
TESTS = {"stddev": STDDEV, "ftest": FTEST, "r_consistent": R_CONSISTENT}


@nb.njit(cache=True, inline="always")
def _spread(means, active, k):
    """sum_c |m_c - mean|^2 / (3 (k - 1)) over the active views."""
    mbar0, mbar1, mbar2 = 0.0, 0.0, 0.0
    for c in range(means.shape[0]):
        if active[c]:
            mbar0 += means[c, 0]
            mbar1 += means[c, 1]
            mbar2 += means[c, 2]
    mbar0, mbar1, mbar2 = mbar0 / k, mbar1 / k, mbar2 / k
    ss = 0.0
    for c in range(means.shape[0]):
        if active[c]:
            ss += (means[c, 0] - mbar0) ** 2 + (means[c, 1] - mbar1) ** 2 + (means[c, 2] - mbar2) ** 2
    return ss / (3.0 * (k - 1))


@nb.njit(cache=True)
def consistent(means, within, active, test, tau2, noise2, fmax, outliers, min_views=2):
    """True when the views' means (C, 3) agree; `active` (C,) bool marks the seeing views (modified).
    Fewer than `min_views` seeing views cannot refute a voxel."""
    return inconsistency(means, within, active, test, tau2, noise2, fmax, outliers, min_views) <= 1.0


@nb.njit(cache=True)
def inconsistency(means, within, active, test, tau2, noise2, fmax, outliers, min_views=2):
    """The test's statistic over its limit: <= 1 is consistent (0 when too few views see the voxel)."""
    k = 0
    wsum = 0.0
    for c in range(means.shape[0]):
        if active[c]:
            k += 1
    if k < max(min_views, 2):
        return 0.0
    # drop the most outlying views, greedily, keeping at least two
    for _ in range(outliers):
        if k <= 2:
            break
        best, best_c = 1e300, -1
        for c in range(means.shape[0]):
            if active[c]:
                active[c] = False
                sp = _spread(means, active, k - 1)
                active[c] = True
                if sp < best:
                    best, best_c = sp, c
        active[best_c] = False
        k -= 1
    for c in range(means.shape[0]):
        if active[c]:
            wsum += within[c]
    w = wsum / k
    sigma2 = _spread(means, active, k)
    if test == FTEST:
        limit = fmax * (noise2 + 0.5 * w)
        return sigma2 / limit if limit > 0 else (np.inf if sigma2 > 0 else 0.0)
    if tau2 > 0:
        return (sigma2 - 0.5 * w) / tau2
    return np.inf if sigma2 > 0.5 * w else 0.0


@nb.njit(cache=True, inline="always")
def add_pixel(acc, c, r, g, b):
    """Accumulate one pixel into view c's row of acc (C, 7): n, sums (3), sums of squares (3)."""
    acc[c, 0] += 1.0
    acc[c, 1] += r
    acc[c, 2] += g
    acc[c, 3] += b
    acc[c, 4] += r * r
    acc[c, 5] += g * g
    acc[c, 6] += b * b


@nb.njit(cache=True, inline="always")
def finish(acc, means, within, active):
    """Per-view means, within-footprint variances and seeing flags from the accumulators."""
    for c in range(acc.shape[0]):
        n = acc[c, 0]
        active[c] = n > 0
        if n > 0:
            var = 0.0
            for ch in range(3):
                m = acc[c, 1 + ch] / n
                means[c, ch] = m
                var += max(acc[c, 4 + ch] / n - m * m, 0.0)
            within[c] = var / 3.0


def test_code(name: str) -> int:
    try:
        return TESTS[name]
    except KeyError:
        raise ValueError(f"consistency: expected one of {', '.join(TESTS)}, got {name!r}") from None


def estimate_noise(images: list[np.ndarray], masks: list[np.ndarray] | None = None) -> float:
    """Image noise sigma (8-bit units): median over views of Immerkaer's estimate, made robust to edges
    with the median absolute response of the 3x3 noise-Laplacian (sum of squared taps 36), over the
    pixels of each mask (nonzero) when given: a black backdrop would say the noise is 0."""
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
    return float(np.median(sig)) if sig else 0.0
