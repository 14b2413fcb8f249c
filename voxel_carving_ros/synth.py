"""Synthetic calibrated captures with ground truth: analytic scenes rendered by sphere tracing.

A scene is a list of primitives (signed distance functions) per frame: the object is built from
the primitives in row order, each additive one joined, each subtractive one cut. Surfaces are
Lambertian under a fixed light with a solid (3-D) texture, so every point has one colour whatever the
view: the photo-consistency assumption of voxel coloring and space carving holds exactly, up to pixel
sampling and noise. The background (checkered floor, striped far sphere) is textured so background
subtraction is not trivial.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numba as nb
import numpy as np

from .camera import Camera, look_at
from .capture import save_truth, write_mono, write_rgb
from .errors import InputError
from .grid import VoxelGrid, available_memory, gib
from .rig import Rig
from .carving.visual_hull import MAX_CAMERAS, visual_hull_reference

SPHERE, BOX, CAPSULE, CYL_Z, ELLIPSOID = 0, 1, 2, 3, 4
NCOL = 13  # prim row: type, op, r g b, p0 (3), p1 (3), radius, spare
ENV_RADIUS = 8.0
# Peak memory per image pixel while a view is rendered and stored: the float64 RGB image and to_uint8's
# float64 temporaries (4 x 24 bytes), the uint8 image and its BGR copy (2 x 3); each camera's mask (1) on top.
BYTES_PER_PIXEL = 102
# Peak memory per truth voxel while a frame's truth is made (the grid's own 16 bytes/voxel budget is the
# carver's, not this): visual_hull_reference holds the float64 centres (24) and their homogeneous copy (32),
# int64 rejections (8) and, per camera, the projected points and the float64/int64 index temporaries; its
# peak measured 139 bytes/voxel (tracemalloc at 48^3 and 96^3, 8 cameras; VmHWM growth 133 from 128^3 to
# 200^3), plus the uint8 occupancy and hull kept for save_truth (2). Rounded up.
TRUTH_BYTES_PER_VOXEL = 144


def prim(kind: int, colour, p0, p1=(0.0, 0.0, 0.0), r: float = 0.0, subtract: bool = False) -> np.ndarray:
    row = np.zeros(NCOL)
    row[0], row[1] = kind, -1.0 if subtract else 1.0
    row[2:5], row[5:8], row[8:11], row[11] = colour, p0, p1, r
    return row


@nb.njit(cache=True, inline="always")
def _prim_sdf(pr, x, y, z):
    kind = int(pr[0])
    px, py, pz = x - pr[5], y - pr[6], z - pr[7]
    if kind == SPHERE:
        return np.sqrt(px * px + py * py + pz * pz) - pr[11]
    if kind == BOX:
        qx, qy, qz = abs(px) - pr[8], abs(py) - pr[9], abs(pz) - pr[10]
        ox, oy, oz = max(qx, 0.0), max(qy, 0.0), max(qz, 0.0)
        return np.sqrt(ox * ox + oy * oy + oz * oz) + min(max(qx, max(qy, qz)), 0.0) - pr[11]
    if kind == CAPSULE:
        bx, by, bz = pr[8] - pr[5], pr[9] - pr[6], pr[10] - pr[7]
        h = (px * bx + py * by + pz * bz) / (bx * bx + by * by + bz * bz)
        h = min(max(h, 0.0), 1.0)
        dx, dy, dz = px - h * bx, py - h * by, pz - h * bz
        return np.sqrt(dx * dx + dy * dy + dz * dz) - pr[11]
    if kind == CYL_Z:
        dr = np.sqrt(px * px + py * py) - pr[11]
        dh = abs(pz) - pr[8]
        return min(max(dr, dh), 0.0) + np.sqrt(max(dr, 0.0) ** 2 + max(dh, 0.0) ** 2)
    # ELLIPSOID: Quilez's bound; its sign is exact, its magnitude a slight underestimate
    k0 = np.sqrt((px / pr[8]) ** 2 + (py / pr[9]) ** 2 + (pz / pr[10]) ** 2)
    k1 = np.sqrt((px / pr[8] ** 2) ** 2 + (py / pr[9] ** 2) ** 2 + (pz / pr[10] ** 2) ** 2)
    if k1 < 1e-12:
        return -min(pr[8], min(pr[9], pr[10]))
    return k0 * (k0 - 1.0) / k1


@nb.njit(cache=True)
def _scene_sdf(prims, x, y, z):
    """Distance to the object and the index of the nearest additive primitive (its colour). Rows apply
    in order: an additive one joins what is there, a subtractive one cuts it (a ball after a bowl's
    hollow sits in the hollow)."""
    d = 1e30
    best = -1
    for n in range(prims.shape[0]):
        dn = _prim_sdf(prims[n], x, y, z)
        if prims[n, 1] > 0:
            if dn < d:
                d = dn
                best = n
        else:
            d = max(d, -dn)
    return d, best


@nb.njit(cache=True, parallel=True, nogil=True)
def _occupancy_kernel(prims, origin, s, nx, ny, nz, occ):
    for i in nb.prange(nx):
        for j in range(ny):
            for k in range(nz):
                d, _ = _scene_sdf(prims, origin[0] + (i + 0.5) * s, origin[1] + (j + 0.5) * s,
                                  origin[2] + (k + 0.5) * s)
                occ[i, j, k] = d < 0.0


@nb.njit(cache=True, inline="always")
def _checker(x, y, z, a):
    return (int(np.floor(x / a)) + int(np.floor(y / a)) + int(np.floor(z / a))) & 1


@nb.njit(cache=True, parallel=True, nogil=True)
def _render_kernel(prims, Kinv, Rt, eye, width, height, bcentre, bradius, floor, rgb, mask):
    lx, ly, lz = 0.32, 0.48, 0.82
    ln = np.sqrt(lx * lx + ly * ly + lz * lz)
    lx, ly, lz = lx / ln, ly / ln, lz / ln
    for row in nb.prange(height):
        for col in range(width):
            # ray through the pixel centre (col, row): d = R^T K^-1 [u, v, 1]
            cx = Kinv[0, 0] * col + Kinv[0, 1] * row + Kinv[0, 2]
            cy = Kinv[1, 0] * col + Kinv[1, 1] * row + Kinv[1, 2]
            cz = Kinv[2, 0] * col + Kinv[2, 1] * row + Kinv[2, 2]
            dx = Rt[0, 0] * cx + Rt[0, 1] * cy + Rt[0, 2] * cz
            dy = Rt[1, 0] * cx + Rt[1, 1] * cy + Rt[1, 2] * cz
            dz = Rt[2, 0] * cx + Rt[2, 1] * cy + Rt[2, 2] * cz
            dn = np.sqrt(dx * dx + dy * dy + dz * dz)
            dx, dy, dz = dx / dn, dy / dn, dz / dn
            t_floor = 1e30
            if floor and dz < -1e-9 and eye[2] > 0:
                t_floor = -eye[2] / dz
            # far-sphere (environment) intersection from inside
            b = eye[0] * dx + eye[1] * dy + eye[2] * dz
            cc = eye[0] ** 2 + eye[1] ** 2 + eye[2] ** 2 - ENV_RADIUS ** 2
            t_env = -b + np.sqrt(max(b * b - cc, 0.0))
            t_bg = min(t_floor, t_env)
            # bounding sphere of the object: skip rays that miss it
            ox, oy, oz = eye[0] - bcentre[0], eye[1] - bcentre[1], eye[2] - bcentre[2]
            bb = ox * dx + oy * dy + oz * dz
            disc = bb * bb - (ox * ox + oy * oy + oz * oz - bradius * bradius)
            hit = -1
            t = 0.0
            if prims.shape[0] > 0 and disc > 0:
                t = max(-bb - np.sqrt(disc), 0.0)
                t_end = min(-bb + np.sqrt(disc), t_bg)
                for _ in range(256):
                    if t > t_end:
                        break
                    d, n = _scene_sdf(prims, eye[0] + t * dx, eye[1] + t * dy, eye[2] + t * dz)
                    if d < 1e-5:
                        hit = n
                        break
                    t += max(d * 0.9, 1e-5)
            if hit >= 0:
                px, py, pz = eye[0] + t * dx, eye[1] + t * dy, eye[2] + t * dz
                e = 1e-4
                gx = _scene_sdf(prims, px + e, py, pz)[0] - _scene_sdf(prims, px - e, py, pz)[0]
                gy = _scene_sdf(prims, px, py + e, pz)[0] - _scene_sdf(prims, px, py - e, pz)[0]
                gz = _scene_sdf(prims, px, py, pz + e)[0] - _scene_sdf(prims, px, py, pz - e)[0]
                gn = np.sqrt(gx * gx + gy * gy + gz * gz) + 1e-12
                shade = 0.35 + 0.65 * max(0.0, (gx * lx + gy * ly + gz * lz) / gn)
                tex = 0.7 + 0.3 * _checker(px, py, pz, 0.04)
                tex *= 0.85 + 0.15 * np.sin(40.0 * px + 23.0 * py + 31.0 * pz)
                for ch in range(3):
                    rgb[row, col, ch] = 255.0 * prims[hit, 2 + ch] * tex * shade
                mask[row, col] = 255
            elif t_floor < t_env:
                px, py = eye[0] + t_floor * dx, eye[1] + t_floor * dy
                c = _checker(px, py, 0.0, 0.25)
                rgb[row, col, 0] = 90.0 + 60.0 * c
                rgb[row, col, 1] = 80.0 + 50.0 * c
                rgb[row, col, 2] = 70.0 + 30.0 * c
            else:
                px, py, pz = eye[0] + t_env * dx, eye[1] + t_env * dy, eye[2] + t_env * dz
                stripe = 0.5 + 0.5 * np.sin(6.0 * np.arctan2(py, px) + 2.0 * pz)
                rgb[row, col, 0] = 60.0 + 80.0 * stripe
                rgb[row, col, 1] = 110.0 + 40.0 * stripe
                rgb[row, col, 2] = 160.0 + 50.0 * (1.0 - stripe)


@dataclass
class Scene:
    """An analytic scene: working volume, frame count default and primitives per frame."""

    name: str
    volume: tuple[tuple[float, float, float], tuple[float, float, float]]
    frames: int
    prims_at: Callable[[int, int], np.ndarray]  # (frame, n_frames) -> (N, NCOL)
    doc: str


def _concave(f, n):
    # a cup: ring cameras cannot see into it, so its visual hull fills the hole (deep concavity)
    return np.stack([
        prim(CYL_Z, (0.85, 0.35, 0.25), (0.0, 0.0, 0.33), (0.3, 0, 0), r=0.25),
        prim(CYL_Z, (0.0, 0.0, 0.0), (0.0, 0.0, 0.48), (0.3, 0, 0), r=0.19, subtract=True),
        prim(BOX, (0.25, 0.55, 0.85), (0.0, -0.32, 0.12), (0.09, 0.06, 0.12), r=0.01),
    ])


def _thin(f, n):
    # a stick figure: rods a few voxels thick, the test of the octree's conservative footprints
    c = (0.3, 0.75, 0.35)
    return np.stack([
        prim(SPHERE, (0.9, 0.8, 0.3), (0.0, 0.0, 0.55), r=0.12),
        prim(CAPSULE, c, (0.0, 0.0, 0.55), (0.0, 0.0, 0.05), r=0.015),
        prim(CAPSULE, c, (0.0, 0.0, 0.6), (0.38, 0.1, 0.85), r=0.012),
        prim(CAPSULE, c, (0.0, 0.0, 0.6), (-0.36, -0.12, 0.9), r=0.012),
        prim(CAPSULE, c, (-0.3, 0.3, 0.05), (0.3, -0.3, 0.05), r=0.02),
        prim(BOX, (0.8, 0.3, 0.6), (0.0, 0.0, 0.03), (0.15, 0.15, 0.03)),
    ])


def _moving(f, n):
    # three bodies moving along known paths; the third appears halfway through the sequence
    a = 2 * np.pi * f / max(n, 1)
    rows = [
        prim(SPHERE, (0.85, 0.3, 0.3), (0.25 * np.cos(a), 0.25 * np.sin(a), 0.25), r=0.13),
        prim(BOX, (0.3, 0.45, 0.85), (-0.2 + 0.25 * f / max(n - 1, 1), 0.15, 0.1), (0.08, 0.1, 0.1), r=0.01),
    ]
    if f >= n // 2:
        rows.append(prim(CAPSULE, (0.35, 0.8, 0.4), (0.0, -0.2, 0.45), (0.1, -0.1, 0.75), r=0.06))
    return np.stack(rows)


def _bowl(f, n):
    # an open bowl with a ball in it, for cameras above at ~45 degrees: they see into the bowl, which
    # its visual hull fills to the rim
    return np.stack([
        prim(CYL_Z, (0.8, 0.45, 0.2), (0.0, 0.0, 0.16), (0.16, 0, 0), r=0.34),
        prim(CYL_Z, (0.0, 0.0, 0.0), (0.0, 0.0, 0.36), (0.28, 0, 0), r=0.28, subtract=True),
        prim(SPHERE, (0.3, 0.5, 0.85), (0.08, 0.05, 0.17), r=0.09),
    ])


def _rolling(f, n):
    # the bowl, its ball rolling a quarter turn around the inside: a moving scene whose photo hull is
    # much smaller than its visual hull (seen from above at 45 degrees)
    a = 0.5 * np.pi * f / max(n - 1, 1)
    rows = _bowl(f, n)
    rows[2, 5:8] = (0.12 * np.cos(a), 0.12 * np.sin(a), 0.17)
    return rows


def _fast(f, n):
    # motion no small radius follows: a ball that jumps across the volume every frame, and a box that
    # slides in through the volume's -x side
    side = 1.0 if f % 2 else -1.0
    return np.stack([
        prim(SPHERE, (0.85, 0.3, 0.3), (0.25 * side, 0.2 * side, 0.5), r=0.12),
        prim(BOX, (0.3, 0.45, 0.85), (-0.7 + 0.12 * f, -0.2, 0.15), (0.12, 0.1, 0.15), r=0.01),
    ])


def _pair(f, n):
    # two bodies a few voxels apart: the visual hull bridges the gap where few views look along it
    return np.stack([
        prim(SPHERE, (0.85, 0.35, 0.3), (-0.17, 0.0, 0.4), r=0.16),
        prim(ELLIPSOID, (0.3, 0.7, 0.45), (0.17, 0.02, 0.4), (0.14, 0.2, 0.3)),
        prim(BOX, (0.6, 0.55, 0.3), (0.0, 0.0, 0.04), (0.4, 0.3, 0.04)),
    ])


def _person(f, n):
    # a person-sized blob in a 2 m volume (the benchmark's subject)
    skin, cloth = (0.85, 0.65, 0.5), (0.25, 0.35, 0.7)
    return np.stack([
        prim(ELLIPSOID, cloth, (0.0, 0.0, 1.15), (0.22, 0.14, 0.35)),
        prim(SPHERE, skin, (0.0, 0.0, 1.68), r=0.12),
        prim(CAPSULE, cloth, (0.1, 0.0, 0.85), (0.14, 0.02, 0.05), r=0.075),
        prim(CAPSULE, cloth, (-0.1, 0.0, 0.85), (-0.16, 0.05, 0.05), r=0.075),
        prim(CAPSULE, skin, (0.22, 0.0, 1.4), (0.45, 0.15, 0.95), r=0.05),
        prim(CAPSULE, skin, (-0.22, 0.0, 1.4), (-0.4, -0.2, 1.0), r=0.05),
    ])


def _wave(f, n):
    # the person standing still, waving one forearm about the elbow: most of the body does not move
    rows = _person(f, n)
    a = 0.9 * np.sin(2 * np.pi * f / max(n, 1))
    elbow = np.array([0.45, 0.15, 0.95])
    rows[4, 5:8] = (0.22, 0.0, 1.4)
    rows[4, 8:11] = elbow
    hand = elbow + 0.35 * np.array([np.sin(a), 0.2, np.cos(a)])
    return np.vstack([rows, prim(CAPSULE, (0.85, 0.65, 0.5), elbow, hand, r=0.045)])


SCENES: dict[str, Scene] = {
    "concave": Scene("concave", ((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0)), 1, _concave,
                     "a cup with a deep hole and a box beside it"),
    "thin": Scene("thin", ((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0)), 1, _thin,
                  "a ball on a pole with thin arms and a base plate"),
    "moving": Scene("moving", ((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0)), 8, _moving,
                    "a ball on a circle, a sliding box, and a capsule that appears halfway"),
    "bowl": Scene("bowl", ((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0)), 1, _bowl,
                  "an open bowl with a ball inside, for cameras looking down at 45 degrees (--layout oblique)"),
    "rolling": Scene("rolling", ((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0)), 8, _rolling,
                     "the bowl with its ball rolling around the inside (--layout oblique)"),
    "fast": Scene("fast", ((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0)), 6, _fast,
                  "a ball jumping across the volume each frame and a box entering through its side"),
    "pair": Scene("pair", ((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0)), 1, _pair,
                  "a ball and an ellipsoid a few voxels apart on a plate"),
    "wave": Scene("wave", ((-1.0, -1.0, 0.0), (1.0, 1.0, 2.0)), 16, _wave,
                  "the person standing still and waving one forearm (a moving scene whose most part is still)"),
    "person": Scene("person", ((-1.0, -1.0, 0.0), (1.0, 1.0, 2.0)), 1, _person,
                    "a person-sized blob with arms and legs in a 2 m volume"),
}


LAYOUTS = ("ring", "dome", "above", "oblique")


def rig_for(volume, n_cameras: int, width: int, height: int, layout: str = "ring") -> Rig:
    """Cameras around (`ring` at 20 degrees, `dome`) or above (`oblique` at 45, `above` at 65 degrees) a
    volume, each framing all of it."""
    lo, hi = np.asarray(volume[0], float), np.asarray(volume[1], float)
    centre = (lo + hi) / 2
    radius = np.linalg.norm(hi - lo) / 2
    dist = 2.6 * radius
    cams = []
    for i in range(n_cameras):
        if layout == "ring":
            az, el = 2 * np.pi * i / n_cameras, np.radians(20.0)
        elif layout == "dome":  # golden-angle spiral over elevations 15..75 degrees
            az = i * np.pi * (3 - np.sqrt(5))
            el = np.radians(15.0 + 60.0 * (i + 0.5) / n_cameras)
        elif layout == "above":
            az, el = 2 * np.pi * i / n_cameras, np.radians(65.0)
        elif layout == "oblique":
            az, el = 2 * np.pi * i / n_cameras, np.radians(45.0)
        else:
            raise InputError(f"--layout: expected one of {', '.join(LAYOUTS)}, got {layout!r}")
        eye = centre + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        fov_short = 2 * np.degrees(np.arcsin(radius / dist)) * 1.08
        fov = np.degrees(2 * np.arctan(np.tan(np.radians(fov_short) / 2) * width / min(width, height)))
        cams.append(look_at(f"cam{i}", eye, centre, (0, 0, 1), width, height, fov))
    return Rig(cams, "world", (lo, hi))


def render(prims: np.ndarray, camera: Camera, floor: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """RGB float image (H, W, 3) and mask (255 = object) of the scene seen by `camera`."""
    rgb = np.zeros((camera.height, camera.width, 3), np.float64)
    mask = np.zeros((camera.height, camera.width), np.uint8)
    prims = np.ascontiguousarray(prims, dtype=np.float64).reshape(-1, NCOL)
    bc, br = _bounding_sphere(prims)
    _render_kernel(prims, np.linalg.inv(camera.K), np.ascontiguousarray(camera.R.T), camera.centre,
                   camera.width, camera.height, bc, br, floor, rgb, mask)
    return rgb, mask


def _bounding_sphere(prims: np.ndarray) -> tuple[np.ndarray, float]:
    pts, rad = [], []
    for p in prims:
        if p[1] < 0:
            continue
        kind = int(p[0])
        if kind == CAPSULE:
            pts += [p[5:8], p[8:11]]
            rad += [p[11]] * 2
        else:
            ext = {SPHERE: p[11], BOX: np.linalg.norm(p[8:11]) + p[11], CYL_Z: np.hypot(p[11], p[8]),
                   ELLIPSOID: p[8:11].max()}[kind]
            pts.append(p[5:8])
            rad.append(ext)
    if not pts:
        return np.zeros(3), 0.0
    pts, rad = np.array(pts), np.array(rad)
    c = (pts.min(0) + pts.max(0)) / 2
    return c, float(np.max(np.linalg.norm(pts - c, axis=1) + rad) * 1.01 + 1e-3)


def occupancy(prims: np.ndarray, grid: VoxelGrid) -> np.ndarray:
    """Ground truth: 1 where a voxel centre lies inside the object (SDF < 0)."""
    occ = np.zeros(grid.shape, np.uint8)
    prims = np.ascontiguousarray(prims, dtype=np.float64).reshape(-1, NCOL)
    if len(prims):
        _occupancy_kernel(prims, np.asarray(grid.origin), grid.voxel_size, *grid.shape, occ)
    return occ


def to_uint8(rgb: np.ndarray, noise: float, rng: np.random.Generator) -> np.ndarray:
    if noise > 0:
        rgb = rgb + rng.normal(0.0, noise, rgb.shape)
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def synthesize(scene: str, out, n_cameras: int = 8, frames: int | None = None, size=(320, 240),
               layout: str = "ring", resolution: int = 128, noise: float = 2.0, seed: int = 0,
               progress=None) -> Path:
    """Render a capture folder of `scene` with rig.yaml, images, masks, background and truth."""
    if scene not in SCENES:
        raise InputError(f"scene: expected one of {', '.join(SCENES)}, got {scene!r}")
    if not 1 <= n_cameras <= MAX_CAMERAS:
        raise InputError(f"--cameras: from 1 to {MAX_CAMERAS} cameras (the carving kernels' limit), got {n_cameras}")
    if not (np.isfinite(noise) and noise >= 0):
        raise InputError(f"--noise: expected a finite sigma >= 0, got {noise!r}")
    if not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise InputError(f"--seed: expected an integer >= 0, got {seed!r}")
    sc = SCENES[scene]
    n_frames = sc.frames if frames is None else int(frames)
    if n_frames < 1:
        raise InputError(f"--frames: need at least 1 frame, got {n_frames}")
    w, h = int(size[0]), int(size[1])
    need, free = w * h * (BYTES_PER_PIXEL + n_cameras), available_memory()
    if free is not None and need > free:
        raise InputError(f"--size: {w}x{h} images need about {gib(need)} to render, more than the {gib(free)} "
                         f"of memory available; use smaller images")
    grid = VoxelGrid.auto(*sc.volume, resolution=resolution)  # refused here, before anything is written
    need = grid.size * TRUTH_BYTES_PER_VOXEL + w * h * n_cameras  # the truth, with every camera's mask held
    if free is not None and need > free:
        raise InputError(f"--resolution: {resolution} gives {grid.size:,} truth voxels, about {gib(need)} to make "
                         f"the truth ({TRUTH_BYTES_PER_VOXEL} bytes each), more than the {gib(free)} of memory "
                         f"available; use a lower --resolution")
    out = Path(out)
    rig = rig_for(sc.volume, n_cameras, w, h, layout)
    for cam in rig.cameras:
        cam.image_topic = f"/{cam.name}/image_raw"
        cam.camera_info_topic = f"/{cam.name}/camera_info"
    out.mkdir(parents=True, exist_ok=True)
    rig.save(out / "rig.yaml")
    rng = np.random.default_rng(seed)
    empty = np.zeros((0, NCOL))
    for cam in rig.cameras:
        write_rgb(out / "background" / f"{cam.name}.png", to_uint8(render(empty, cam)[0], noise, rng))
    for f in range(n_frames):
        prims = sc.prims_at(f, n_frames)
        name = f"{f:06d}"
        masks = []
        for cam in rig.cameras:
            rgb, mask = render(prims, cam)
            write_rgb(out / "images" / cam.name / f"{name}.png", to_uint8(rgb, noise, rng))
            write_mono(out / "masks" / cam.name / f"{name}.png", mask)
            masks.append(mask)
        hull = visual_hull_reference(rig.projections(), masks, grid, "carve")
        save_truth(out / "truth" / f"{name}.npz", occupancy(prims, grid), grid, visual_hull=hull)
        if progress:
            progress(f + 1, n_frames)
    return out
