"""Degenerate inputs and results that carving would otherwise turn silently into an empty or wrong
model: a camera that does not see the volume, a volume outside every view, a silhouette empty or all
foreground (exposure change, bumped camera, wrong background), nothing occupied, a volume inside the
object (the result fills it to its faces).

Each finding has a key (cause, camera) so that callers warn once per cause: the CLI on stderr, the
node in /diagnostics (WARN, naming the camera) and its log.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .grid import VoxelGrid, box_corners

ALL_FOREGROUND = 0.98  # a silhouette covering this share of its image carves nothing
# Cameras farther from the working volume than FAR_SIZES times its size, or a volume more than
# HOLDS_SIZES times the span of the camera centres that holds them (or has them at its edge): the rig's
# translations and the volume are in different units (millimetres read as metres), not a rig (a
# turntable's cameras are 3-10 sizes away, a room's volume about the size of the rig)
FAR_SIZES = 100.0
HOLDS_SIZES = 50.0
NEAR_EDGE = 0.01


@dataclass(frozen=True)
class Finding:
    cause: str   # "no_view", "outside_every_view", "units", "empty_silhouette", "full_silhouette",
    #              "nothing_occupied", "volume_filled", "photo_carved_most"
    camera: str  # "" when it is not one camera's
    text: str

    @property
    def key(self) -> tuple:
        return self.cause, self.camera


def volume_seen(P: np.ndarray, sizes: np.ndarray, grid: VoxelGrid) -> np.ndarray:
    """Per camera, whether the working volume can reach its image (1.0) or surely does not (0.0): the
    box's corners all behind the camera, or all in front with the rectangle around their projections
    (which holds the projection of the whole box, a convex set) missing the image. A camera whose
    plane cuts the box may see it: 1.0. A test on the box, not a sample: a narrow view sees a sliver."""
    corners = np.hstack([box_corners(grid.min, grid.max), np.ones((8, 1))])
    seen = np.zeros(len(P))
    for c, (Pc, (w, h)) in enumerate(zip(P, sizes)):
        q = corners @ np.asarray(Pc, float).T
        front = q[:, 2] > 1e-9
        if not front.any():
            continue
        if not front.all():
            seen[c] = 1.0
            continue
        u, v = q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
        seen[c] = float(u.max() >= -0.5 and u.min() < w - 0.5 and v.max() >= -0.5 and v.min() < h - 0.5)
    return seen


def geometry_findings(names: list, P: np.ndarray, sizes: np.ndarray, grid: VoxelGrid, outside: str) -> list:
    """What the rig and the volume make of every frame set: cameras that do not image the volume, and a
    rig and volume in different units."""
    seen = volume_seen(P, sizes, grid)
    out = units_findings(P, grid)
    if not seen.any():
        return [Finding("outside_every_view", "", f"the working volume {grid.min.round(3).tolist()} .. "
                                                  f"{grid.max.round(3).tolist()} lies outside every camera's view: "
                                                  f"check volume_min/volume_max and the rig's extrinsics")] + out
    effect = "it carves the whole volume (outside: carve)" if outside == "carve" else "it never votes (outside: keep)"
    for name, share, (w, h) in zip(names, seen, sizes):
        if share == 0:
            out.append(Finding("no_view", name, f"camera '{name}': the working volume does not project into its "
                                                f"{w}x{h} image: {effect}; check its extrinsics and the volume"))
    return out


def units_findings(P: np.ndarray, grid: VoxelGrid) -> list:
    """The cameras kilometres from a metre-sized volume, or a volume hundreds of times larger than the
    rig: the translations and the volume are in different units (FAR_SIZES, HOLDS_SIZES)."""
    P = np.asarray(P, float)
    centres = np.array([-np.linalg.solve(p[:, :3], p[:, 3]) for p in P])  # P [C | 1] = 0
    size = float(np.linalg.norm(grid.max - grid.min))
    far = np.linalg.norm(centres - 0.5 * (grid.min + grid.max), axis=1)
    ask = ("are the rig's translations and the volume in the same units (metres)? import-video takes --units; "
           "--bounds and volume_min/volume_max are in the rig's units")
    if np.median(far) > FAR_SIZES * size:
        return [Finding("units", "", f"the cameras are {far.min():.4g} to {far.max():.4g} from the working volume, "
                                     f"which is {size:.3g} across (over {FAR_SIZES:g} times its size): {ask}")]
    span = max((float(np.linalg.norm(a - b)) for a in centres for b in centres), default=0.0)
    # with the cameras in it or at its edge (within NEAR_EDGE of its size): a volume in millimetres holds a
    # metre rig, or has it at a corner (its origin at a board's); a compact head (cameras 2 cm apart)
    # watching a room-sized volume from outside sees it whole, as a rig does
    gap = np.linalg.norm(np.maximum(np.maximum(grid.min - centres, centres - grid.max), 0.0), axis=1)
    if len(centres) > 1 and size > HOLDS_SIZES * span and np.mean(gap <= NEAR_EDGE * size) >= 0.5:
        return [Finding("units", "", f"the working volume is {size:.4g} across, over {HOLDS_SIZES:g} times the "
                                     f"rig's size (its cameras span {span:.3g}) with its cameras in it or at its "
                                     f"edge: {ask}")]
    return []


def silhouette_findings(names: list, foreground: np.ndarray, pixels: np.ndarray, votes: int) -> list:
    """Cameras whose silhouette is empty while others see something (one empty view carves everything
    when fewer than `votes` others disagree), or covers nearly all of its image (it carves nothing).
    foreground, pixels: per camera, silhouette pixels and image pixels."""
    out = []
    share = foreground / np.maximum(pixels, 1)
    seeing = int(np.count_nonzero(foreground))
    for name, n, s in zip(names, foreground, share):
        if n == 0 and seeing:
            out.append(Finding("empty_silhouette", name,
                               f"camera '{name}': empty silhouette while {seeing} camera(s) see foreground: with "
                               f"carve_votes {votes} it carves what they see (mask source, background, exposure?)"))
        elif s >= ALL_FOREGROUND:
            out.append(Finding("full_silhouette", name,
                               f"camera '{name}': silhouette covers {s:.0%} of the image, so it carves nothing "
                               f"(wrong or stale background, exposure change, camera moved?)"))
    return out


def _grey(img: np.ndarray) -> bool:
    """Whether an RGB image is grey (its channels equal, on every 7th row and column: a mono camera's image
    as the node converts it)."""
    sample = np.asarray(img)[::7, ::7]
    return sample.ndim == 2 or bool((sample[..., 0] == sample[..., 1]).all()
                                    and (sample[..., 1] == sample[..., 2]).all())


def grey_against_colour(findings: list, images: dict, backgrounds: dict) -> list:
    """The silhouette findings, each of a camera whose image is grey (mono8) while its background is in
    colour told so: the subtraction then reads every pixel as changed, or none."""
    out = []
    for f in findings:
        img, bg = images.get(f.camera), backgrounds.get(f.camera)
        if f.cause in ("empty_silhouette", "full_silhouette") and img is not None and bg is not None \
                and _grey(img) and not _grey(bg):
            f = Finding(f.cause, f.camera, f"{f.text}; its images are grey (mono) and its background in colour: "
                                           f"take the background from its own images (background/<camera>.png "
                                           f"offline, ~/capture_background live) or send colour")
        out.append(f)
    return out


FILLED_SHARE = 0.5  # a result filling more of the volume than this, and reaching FILLED_FACES of its
FILLED_FACES = 4    # faces, is the volume inside the object (or cutting it), not an object inside it


def faces_reached(occ: np.ndarray) -> list[str]:
    """The faces of the grid (x-, x+, y-, y+, z-, z+) that occupied voxels touch."""
    sides = {"x-": occ[0], "x+": occ[-1], "y-": occ[:, 0], "y+": occ[:, -1], "z-": occ[:, :, 0], "z+": occ[:, :, -1]}
    return [name for name, face in sides.items() if face.any()]


# A photo method that keeps under PHOTO_KEPT of the visual hull refuted true surface: one wrong carve
# opens the shape, and the views then see the far side through it, so the carving eats through the
# object (a photo hull is most of the hull: 0.54-0.96 of it on the synthetic scenes at 64^3, the bowl's
# concavity the least)
PHOTO_KEPT = 0.25
PHOTO_MIN_HULL = 100  # hull voxels below which nothing is said (a speck)


def photo_findings(method: str, occupied: int, hull_voxels: int, threshold: str, scale: float) -> list:
    """The photo hull a small share of the visual hull: the photo test too strict for these images at
    this resolution. threshold: the setting that bounds the test, as said (e.g. 'photo_threshold (now 8)')."""
    if hull_voxels < PHOTO_MIN_HULL or occupied >= PHOTO_KEPT * hull_voxels:
        return []
    how = f"its calibration raised it {scale:.2f} times" if scale > 1.0 else "its calibration did not raise it"
    return [Finding("photo_carved_most", "", f"{method} kept {occupied} of the visual hull's {hull_voxels} voxels "
                                             f"({occupied / hull_voxels:.0%}): the photo test refuted true surface "
                                             f"and the carving went through the object; raise {threshold} ({how}) "
                                             f"or the resolution, or use visual_hull")]


def result_findings(occupied: int, any_foreground: bool, occupancy: np.ndarray | None = None) -> list:
    """Nothing occupied although cameras see foreground: the silhouettes do not meet in the volume.
    Most of the volume occupied, up to its faces: the volume lies inside the object or cuts it (the
    faces are read only then: a strided read of the grid, 2.5 ms at 512^3)."""
    if occupied == 0 and any_foreground:
        return [Finding("nothing_occupied", "", "no voxel occupied although the cameras see foreground: their "
                                                "silhouettes do not meet inside the working volume (calibration, "
                                                "volume bounds, or one camera's silhouette)")]
    if occupancy is not None and occupied > FILLED_SHARE * occupancy.size:
        faces = faces_reached(occupancy)
        if len(faces) >= FILLED_FACES:
            return [Finding("volume_filled", "", f"occupied voxels fill {occupied / occupancy.size:.0%} of the working "
                                                 f"volume and reach {len(faces)} of its 6 faces ({' '.join(faces)}): "
                                                 f"the volume lies inside the object or cuts it; enlarge volume_min/"
                                                 f"volume_max")]
    return []
