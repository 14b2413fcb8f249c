"""Silhouettes: which pixels of each view show the object (uint8 0/1 masks).

Three sources: given masks (0 = background, > threshold = foreground); subtraction of an empty-scene
background image (colour distance with a noise-adaptive threshold and a shadow test); and a plain
brightness threshold for objects on black (turntables). Clean-up uses OpenCV morphology.
"""
from __future__ import annotations

import cv2
import numpy as np

from .params import CarverParams


def _disk(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def clean(mask: np.ndarray, open_radius: int, close_radius: int) -> np.ndarray:
    """Opening removes speckle smaller than the radius, then closing fills pinholes."""
    if open_radius > 0:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _disk(open_radius))
    if close_radius > 0:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, _disk(close_radius))
    return mask


def from_mask(mask: np.ndarray, threshold: int = 127) -> np.ndarray:
    """Binary 0/1 silhouette from a mono mask image (or the first channel of a colour one)."""
    if mask.ndim == 3:
        mask = mask[..., 0]
    return (mask > threshold).astype(np.uint8)


def from_background(image: np.ndarray, background: np.ndarray, p: CarverParams) -> np.ndarray:
    """Foreground where the RGB image differs from the empty-scene image, shadows excluded.

    The threshold adapts to the image noise: at least `bg_noise_k` robust sigmas (1.4826 x median
    distance, the median pixel being background in any sensible framing). A pixel darker than the
    background by a ratio in [bg_shadow_min, 1) whose colour keeps the background's chromaticity
    (chroma distortion after scaling below bg_chroma_threshold) is a cast shadow (Horprasert 1999).
    Grey images (mono cameras) carry no chromaticity, so there the shadow test is skipped: it would
    take every darker object for a shadow.
    """
    if image.shape != background.shape:
        raise ValueError(f"background: image shape {image.shape} differs from background {background.shape}")
    I = image.astype(np.float32)
    B = background.astype(np.float32)
    diff = I - B
    dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    sigma = 1.4826 * float(np.median(dist))
    fg = dist > max(p.bg_threshold, p.bg_noise_k * sigma)
    if p.bg_shadow_min < 1.0 and not (_is_grey(image) and _is_grey(background)):
        bb = np.einsum("ijk,ijk->ij", B, B)
        alpha = np.einsum("ijk,ijk->ij", I, B) / np.maximum(bb, 1.0)
        chroma = np.sqrt(np.einsum("ijk,ijk->ij", *(I - alpha[..., None] * B,) * 2))
        shadow = (alpha >= p.bg_shadow_min) & (alpha < 1.0) & (chroma < p.bg_chroma_threshold) & (bb > 300.0)
        fg &= ~shadow
    return clean(fg.astype(np.uint8), p.morph_open, p.morph_close)


def _is_grey(img: np.ndarray) -> bool:
    return img.ndim == 2 or (np.array_equal(img[..., 0], img[..., 1]) and np.array_equal(img[..., 1], img[..., 2]))


def from_threshold(image: np.ndarray, p: CarverParams) -> np.ndarray:
    """Foreground where max(R, G, B) / 255 > dark_threshold (HSV value), then dilate/erode."""
    v = image.max(axis=2) if image.ndim == 3 else image
    fg = (v > p.dark_threshold * 255.0).astype(np.uint8)
    if p.dark_dilate > 0:
        fg = cv2.dilate(fg, _disk(p.dark_dilate))
    if p.dark_erode > 0:
        fg = cv2.erode(fg, _disk(p.dark_erode))
    return fg
