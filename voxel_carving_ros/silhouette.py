"""Silhouettes: which pixels of each view show the object (uint8 0/1 masks).

Three sources: given masks (0 = background, > threshold = foreground); subtraction of an empty-scene
background image (colour distance with a noise-adaptive threshold and a shadow test); and a plain
brightness threshold for objects on black (turntables). Clean-up uses OpenCV morphology.
"""
from __future__ import annotations

import cv2
import numba as nb
import numpy as np

from .errors import InputError
from .images import camera_tuple, readonly
from .params import CarverParams


def _disk(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def clean(mask: np.ndarray, open_radius: int, close_radius: int) -> np.ndarray:
    """Opening removes speckle smaller than the radius, then closing fills pinholes.

    Only the foreground's bounding box, padded by open_radius + 2 close_radius, is processed: outside
    it both results are 0 (an opening stays inside the foreground's box grown by open_radius, a
    closing inside the opened box grown by close_radius), and every pixel that can be 1 has its whole
    neighbourhood inside the padded box, so the result equals the whole-image one pixel for pixel."""
    return clean_in_box(mask, open_radius, close_radius)[0]


def clean_in_box(mask: np.ndarray, open_radius: int, close_radius: int,
                 box: tuple | None = None) -> tuple[np.ndarray, tuple]:
    """clean(), and the bounding box (x, y, w, h) of the result; `box`: the mask's own bounding box when
    the caller knows it (a whole-image scan saved), which the mask is written over in."""
    x, y, w, h = cv2.boundingRect(mask) if box is None else box
    if w == 0 or (open_radius <= 0 and close_radius <= 0):
        return mask, (x, y, w, h)  # no foreground, or nothing to open or close
    pad = max(open_radius, 0) + 2 * max(close_radius, 0) + 1
    r0, r1 = max(y - pad, 0), min(y + h + pad, mask.shape[0])
    c0, c1 = max(x - pad, 0), min(x + w + pad, mask.shape[1])
    region = mask[r0:r1, c0:c1]
    if open_radius > 0:
        region = cv2.morphologyEx(region, cv2.MORPH_OPEN, _disk(open_radius))
    if close_radius > 0:
        region = cv2.morphologyEx(region, cv2.MORPH_CLOSE, _disk(close_radius))
    if box is None:
        out = np.zeros_like(mask)
    else:  # the mask is 0 outside its box: only the padded region changes
        out = mask
    out[r0:r1, c0:c1] = region
    bx, by, bw, bh = cv2.boundingRect(region)
    return out, ((c0 + bx, r0 + by, bw, bh) if bw else (0, 0, 0, 0))


def from_mask(mask: np.ndarray, threshold: int = 127, zero_one: bool | None = None) -> np.ndarray:
    """Binary 0/1 silhouette from a mask image (a colour one: its first channel). What a value means
    is defined here, for every source: 8-bit masks are 0/255 (foreground above `threshold`), or 0/1
    (1 is foreground) when `zero_one`: the caller decides that per camera, once (None: this mask alone
    decides, 0/1 when it holds nothing above 1); 16-bit ones are scaled (above threshold x 257); bool
    masks are themselves; float masks are in [0, 1] (above threshold / 255)."""
    if mask.ndim == 3:
        mask = mask[..., 0]
    if mask.dtype == np.bool_:
        return mask.astype(np.uint8)
    if mask.dtype == np.uint8:
        if zero_one if zero_one is not None else mask.max(initial=0) <= 1:
            return (mask != 0).astype(np.uint8)  # a 0/1 mask: 1 is foreground whatever the threshold
        return (mask > threshold).astype(np.uint8)
    if mask.dtype == np.uint16:
        return (mask > threshold * 257).astype(np.uint8)
    if np.issubdtype(mask.dtype, np.floating):
        return (mask > threshold / 255.0).astype(np.uint8)
    raise InputError(f"mask: dtype {mask.dtype} is not a mask (expected uint8 0/255 or 0/1, uint16, bool or "
                     f"float in [0, 1])")


@nb.njit(cache=True, nogil=True, parallel=True)
def _noise_threshold(I, B, thr_min, noise_k):  # noqa: E741 (I: image, B: background)
    """max(thr_min, noise_k robust sigmas): 1.4826 x the median colour distance over a strided sample of
    pixels (the median pixel is background in any sensible framing)."""
    h, w = I.shape[0], I.shape[1]
    step = 61  # ~5000 samples of a VGA image: plenty for a median, and 15x cheaper than every 7th
    ns = (h * w + step - 1) // step
    sample = np.empty(ns, np.float32)
    for n in nb.prange(ns):  # scattered reads of images not yet in cache: in parallel
        q = n * step
        r, c = q // w, q % w
        d0 = np.float32(I[r, c, 0]) - B[r, c, 0]
        d1 = np.float32(I[r, c, 1]) - B[r, c, 1]
        d2 = np.float32(I[r, c, 2]) - B[r, c, 2]
        sample[n] = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    # np.median's value by selection, not a sort: the middle one (odd count) or the mean of the two
    k = ns // 2
    part = np.partition(sample, k)
    med = part[k] if ns % 2 else 0.5 * (part[k] + np.max(part[:k]))
    return max(thr_min, noise_k * 1.4826 * med)


ROW_CHUNKS = 16  # rows are split into this many parallel chunks (a few per thread: balance, low overhead)


@nb.njit(cache=True, nogil=True, parallel=True)
def _bg_kernel(I, B, thr, shadow_min, chroma_thr, shadow, out, bounds):  # noqa: E741 (I: image, B: background)
    """out = squared RGB distance > thr^2, on integers in a loop LLVM vectorises; then the shadow test
    on the few foreground pixels (see _bg_rows). bounds[q] (ROW_CHUNKS + 1, 4: first row, last row + 1,
    first column, last column + 1): where chunk q's foreground lies (rows h, 0 when it has none);
    bounds[ROW_CHUNKS]: the image's, as x, y, w, h."""
    t2 = _squared_threshold(thr)
    for q in nb.prange(ROW_CHUNKS):
        _bg_rows(I, B, t2, shadow_min, chroma_thr, shadow, out, bounds, q)
    _bg_box(bounds)


@nb.njit(cache=True, nogil=True, parallel=True)
def _bg_many_kernel(images, backgrounds, thr, shadow_min, chroma_thr, shadow, outs, bounds, n):
    """_bg_kernel for the first n cameras of the tuples at once: one parallel region for all of them
    (each region's start and end is a barrier the threads wait at), the same rows and arithmetic."""
    for t in nb.prange(n * ROW_CHUNKS):
        c = t // ROW_CHUNKS
        _bg_rows(images[c], backgrounds[c], _squared_threshold(thr[c]), shadow_min, chroma_thr, shadow[c], outs[c],
                 bounds[c], t % ROW_CHUNKS)
    for c in range(n):
        _bg_box(bounds[c])


@nb.njit(cache=True, inline="always")
def _squared_threshold(thr):
    """d^2 is an integer, so d^2 > thr^2 <=> d^2 > floor(thr^2) (capped: no distance is larger)."""
    return np.int32(min(np.floor(thr * thr), 3 * 255 * 255))


@nb.njit(cache=True, inline="always")
def _bg_rows(I, B, t2, shadow_min, chroma_thr, shadow, out, bounds, q):  # noqa: E741 (I: image, B: background)
    """Row chunk q of the subtraction, and where its foreground lies (bounds[q])."""
    h, w = I.shape[0], I.shape[1]
    bounds[q, 0], bounds[q, 1], bounds[q, 2], bounds[q, 3] = h, 0, w, 0
    for r in range(q * h // ROW_CHUNKS, (q + 1) * h // ROW_CHUNKS):
        Ir, Br, o = I[r].ravel(), B[r].ravel(), out[r]
        lo, hi = w, -1
        for c in range(w):  # the span as min/max reductions LLVM vectorises with the rest
            d0 = np.int32(Ir[3 * c]) - np.int32(Br[3 * c])
            d1 = np.int32(Ir[3 * c + 1]) - np.int32(Br[3 * c + 1])
            d2 = np.int32(Ir[3 * c + 2]) - np.int32(Br[3 * c + 2])
            fg = d0 * d0 + d1 * d1 + d2 * d2 > t2
            o[c] = fg
            lo = min(lo, c if fg else w)
            hi = max(hi, c if fg else -1)
        if shadow and lo <= hi:  # only between the row's first and last foreground pixel
            for c in range(lo, hi + 1):
                if o[c] and _is_shadow(Ir, Br, c, shadow_min, chroma_thr):
                    o[c] = 0
            lo, hi = _row_span(o, lo, hi)
        if lo <= hi:
            bounds[q, 0], bounds[q, 1] = min(bounds[q, 0], r), r + 1
            bounds[q, 2], bounds[q, 3] = min(bounds[q, 2], lo), max(bounds[q, 3], hi + 1)


@nb.njit(cache=True, inline="always")
def _bg_box(bounds):
    """The last row of bounds: all chunks together, as x, y, w, h (0 0 0 0: no foreground)."""
    r0, r1, c0, c1 = 1 << 30, 0, 1 << 30, 0
    for q in range(ROW_CHUNKS):
        r0, r1, c0, c1 = min(r0, bounds[q, 0]), max(r1, bounds[q, 1]), min(c0, bounds[q, 2]), max(c1, bounds[q, 3])
    t = ROW_CHUNKS
    if r1 > r0:
        bounds[t, 0], bounds[t, 1], bounds[t, 2], bounds[t, 3] = c0, r0, c1 - c0, r1 - r0
    else:
        bounds[t, 0], bounds[t, 1], bounds[t, 2], bounds[t, 3] = 0, 0, 0, 0


@nb.njit(cache=True, inline="always")
def _is_shadow(Ir, Br, c, shadow_min, chroma_thr):
    """Pixel c of the row is a cast shadow: darker than the background by a ratio a in [shadow_min, 1)
    with the background's chromaticity (what is left after scaling it by a is below chroma_thr)."""
    i0, i1, i2 = np.float32(Ir[3 * c]), np.float32(Ir[3 * c + 1]), np.float32(Ir[3 * c + 2])
    b0, b1, b2 = np.float32(Br[3 * c]), np.float32(Br[3 * c + 1]), np.float32(Br[3 * c + 2])
    bb = b0 * b0 + b1 * b1 + b2 * b2
    dot = i0 * b0 + i1 * b1 + i2 * b2
    # the ratio a = dot / bb only where it can be in [shadow_min, 1): a division costs as much as the
    # rest, and most foreground is no shadow (the margins hold float32's rounding of a)
    if not (bb > 300.0 and dot < bb * np.float32(1.00001) and dot >= shadow_min * bb * np.float32(0.99999)):
        return False
    a = dot / bb
    if not (shadow_min <= a < 1.0):
        return False
    e0, e1, e2 = i0 - a * b0, i1 - a * b1, i2 - a * b2
    return e0 * e0 + e1 * e1 + e2 * e2 < chroma_thr * chroma_thr


@nb.njit(cache=True, inline="always")
def _row_span(o, lo, hi):
    """(first, last) nonzero pixel of row o within [lo, hi] (first > last: none), 8 pixels at a time
    over whole 8-byte words of the row."""
    w = o.shape[0]
    if w % 8 == 0:
        words = o.view(np.uint64)
        while lo <= hi and lo % 8 and o[lo] == 0:
            lo += 1
        while lo + 8 <= hi + 1 and words[lo // 8] == 0:
            lo += 8
        while hi >= lo and (hi + 1) % 8 and o[hi] == 0:
            hi -= 1
        while hi - 8 >= lo - 1 and words[hi // 8] == 0:
            hi -= 8
    while lo <= hi and o[lo] == 0:
        lo += 1
    while hi >= lo and o[hi] == 0:
        hi -= 1
    return lo, hi


NOISE_EVERY = 8  # frames between estimates of a camera's noise threshold (sensor noise drifts slowly)


class NoiseThreshold:
    """One camera's background-subtraction threshold, re-estimated every NOISE_EVERY frames: the
    estimate reads ~5000 scattered pixels of images not yet in cache, a fifth of the subtraction's cost."""

    def __init__(self):
        self.value, self.age = None, 0

    def get(self, image: np.ndarray, background: np.ndarray, p: CarverParams) -> float:
        if self.value is None or self.age >= NOISE_EVERY:
            self.value = _noise_threshold(image, background, np.float32(p.bg_threshold), np.float32(p.bg_noise_k))
            self.age = 0
        self.age += 1
        return self.value


def from_background(image: np.ndarray, background: np.ndarray, p: CarverParams,
                    noise: NoiseThreshold | None = None) -> np.ndarray:
    """Foreground where the RGB image differs from the empty-scene image, shadows excluded.

    The threshold adapts to the image noise: at least `bg_noise_k` robust sigmas (1.4826 x median
    distance over a pixel sample). A pixel darker than the background by a ratio in
    [bg_shadow_min, 1) whose colour keeps the background's chromaticity (chroma distortion after
    scaling below bg_chroma_threshold) is a cast shadow (Horprasert 1999). Grey images (mono
    cameras) carry no chromaticity, so there the shadow test is skipped: it would take every darker
    object for a shadow. `noise`: the camera's threshold kept across frames (without it, estimated
    from this image).
    """
    return foreground(image, background, p, noise)[0]


def foreground(image: np.ndarray, background: np.ndarray, p: CarverParams,
               noise: NoiseThreshold | None = None, out: np.ndarray | None = None) -> tuple[np.ndarray, tuple]:
    """from_background(), and the bounding box (x, y, w, h) of its foreground, found by the subtraction
    itself (no whole-image scan after it). `out`: a C-contiguous uint8 (H, W) array to write the mask
    in (the pipeline's mask stack: no copy into it afterwards)."""
    image, background, shadow, thr, out = _subtraction_inputs(image, background, p, noise, out, "out")
    bounds = np.empty((ROW_CHUNKS + 1, 4), np.int64)
    _bg_kernel(image, background, thr, np.float32(p.bg_shadow_min), np.float32(p.bg_chroma_threshold), shadow, out,
               bounds)
    return clean_in_box(out, p.morph_open, p.morph_close, tuple(bounds[ROW_CHUNKS].tolist()))


def foreground_many(images: list, backgrounds: list, p: CarverParams, noises: list, outs: list) -> list[tuple]:
    """foreground() for every camera at once, (mask, box) each, the same masks: one parallel region for
    all the subtractions instead of one per camera. `outs[c]`: the buffer for camera c's mask, or None."""
    n = len(images)
    cams = [_subtraction_inputs(image, background, p, noise, out, f"outs[{c}]")
            for c, (image, background, noise, out) in enumerate(zip(images, backgrounds, noises, outs))]
    imgs, bgs, shadow, thr, masks = (list(v) for v in zip(*cams))
    bounds = np.empty((n, ROW_CHUNKS + 1, 4), np.int64)
    _bg_many_kernel(camera_tuple(imgs), camera_tuple(bgs), np.array(thr, np.float64), np.float32(p.bg_shadow_min),
                    np.float32(p.bg_chroma_threshold), np.array(shadow, np.bool_),
                    camera_tuple(masks, np.zeros((1, 1), np.uint8)), bounds, n)
    return [clean_in_box(m, p.morph_open, p.morph_close, tuple(bounds[c, ROW_CHUNKS].tolist()))
            for c, m in enumerate(masks)]


def _subtraction_inputs(image, background, p: CarverParams, noise, out, out_name: str) -> tuple:
    """One camera's checked inputs to the subtraction: read-only contiguous image and background,
    whether the shadow test applies, the noise-adaptive threshold, and the mask buffer."""
    if image.shape != background.shape or image.ndim != 3 or image.shape[2] != 3:
        raise InputError(f"background: image shape {image.shape} differs from background {background.shape} "
                         f"(both must be RGB)")
    if out is None:
        out = np.empty(image.shape[:2], np.uint8)
    elif out.shape != image.shape[:2] or out.dtype != np.uint8 or not out.flags.c_contiguous:
        raise ValueError(f"{out_name}: expected a C-contiguous uint8 {image.shape[:2]}, got {out.dtype} {out.shape}")
    image, background = readonly(np.ascontiguousarray(image)), readonly(np.ascontiguousarray(background))
    shadow = p.bg_shadow_min < 1.0 and not (_is_grey(image) and _is_grey(background))
    return image, background, shadow, (noise or NoiseThreshold()).get(image, background, p), out


def _is_grey(img: np.ndarray) -> bool:
    """Every pixel has R = G = B (a mono camera's image stored as RGB); any 2-D image is grey."""
    return img.ndim == 2 or _grey_kernel(np.ascontiguousarray(img).reshape(-1, 3))


@nb.njit(cache=True, nogil=True)
def _grey_kernel(px):
    """All rows of px (N, 3) have equal channels: a strided sample first (a colour image almost always
    fails there, within a few reads), then every pixel (only grey images pay for the whole scan)."""
    for step in (4099, 1):
        for n in range(0, px.shape[0], step):
            if px[n, 0] != px[n, 1] or px[n, 1] != px[n, 2]:
                return False
    return True


def from_threshold(image: np.ndarray, p: CarverParams) -> np.ndarray:
    """Foreground where max(R, G, B) / 255 > dark_threshold (HSV value: objects on black) and, with a
    chroma_key, where the (r, g) chromaticity differs from the backdrop's (green screen); then
    dilate/erode. Chromaticity ignores brightness, so the backdrop's shading does not matter."""
    v = image.max(axis=2) if image.ndim == 3 else image
    fg = v > p.dark_threshold * 255.0
    if p.chroma_key and image.ndim == 3:
        f = image.astype(np.float32)
        s = f.sum(axis=2) + 1.0
        key = np.asarray(p.chroma_key, np.float32)
        kr, kg = key[0] / (key.sum() + 1.0), key[1] / (key.sum() + 1.0)
        fg &= np.hypot(f[..., 0] / s - kr, f[..., 1] / s - kg) > p.chroma_threshold
    fg = fg.astype(np.uint8)
    if p.dark_dilate > 0:
        fg = cv2.dilate(fg, _disk(p.dark_dilate))
    if p.dark_erode > 0:
        fg = cv2.erode(fg, _disk(p.dark_erode))
    return fg
