"""Importers of public data sets, re-projection of voxel models, and end-to-end hulls of real data.

Tests reading /work/shared/data skip cleanly when the folder is absent. The numbers asserted below
were measured on those sets (see the comments) and carry a margin.
"""
from __future__ import annotations

import itertools
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from voxel_carving_ros.camera import look_at
from voxel_carving_ros.capture import Capture
from voxel_carving_ros.grid import VoxelGrid
from voxel_carving_ros.importers import (
    ImportFormatError,
    import_middlebury,
    import_viff,
    optical_axes_centre,
    read_middlebury_par,
    read_viff,
    readme_bbox,
)
from voxel_carving_ros.reproject import reproject_mask, silhouette_iou
from voxel_carving_ros.rig import Rig
from voxel_carving_ros.carving.visual_hull import SilhouetteStack, visual_hull_octree

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
SETS = {
    "dino": ("middlebury_dinoSparseRing", "dinoSR",
             ((-0.061897, -0.018874, -0.057845), (0.010897, 0.068227, 0.015495))),
    "temple": ("middlebury_templeSparseRing", "templeSR",
               ((-0.073568, 0.021728, -0.012445), (0.028855, 0.181892, 0.062736))),
}
# The README recipe (0.19) picks up the dark-grey backdrop cloth left of temple views 1-4, 11 and 14
# (mean per-view IoU 0.90, hull x-min pushed 10 mm past the README box); 0.3 keeps only the temple.
THRESHOLD = {"dino": 0.19, "temple": 0.3}


def _src(key: str) -> Path:
    src = DATA / SETS[key][0]
    if not (src / f"{SETS[key][1]}_par.txt").is_file():
        pytest.skip(f"data set {src} not available")
    return src


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    cache = {}

    def get(key: str) -> Path:
        if key not in cache:
            cache[key] = import_middlebury(_src(key), tmp_path_factory.mktemp(key), threshold=THRESHOLD[key])
        return cache[key]
    return get


def _bbox(key):
    lo, hi = SETS[key][2]
    return np.array(lo), np.array(hi)


# --- Middlebury import ----------------------------------------------------------------------------
@pytest.mark.parametrize("key", ["dino", "temple"])
def test_import_rig(imported, key):
    out = imported(key)
    rig = Rig.load(out / "rig.yaml")
    prefix = SETS[key][1]
    assert rig.frame_id == "world"
    assert rig.names == [f"{prefix}{i:04d}" for i in range(1, 17)]
    assert all((c.width, c.height) == (640, 480) for c in rig.cameras)
    # the volume is the README box padded by 10 % of its extent on every side
    lo, hi = _bbox(key)
    np.testing.assert_allclose(rig.volume[0], lo - 0.1 * (hi - lo), atol=1e-12)
    np.testing.assert_allclose(rig.volume[1], hi + 0.1 * (hi - lo), atol=1e-12)
    # the projections are the file's K [R | t] (R snapped to a rotation: far below a pixel)
    entries = read_middlebury_par(next(_src(key).glob("*_par.txt")))
    corners = np.array(list(itertools.product(*zip(lo, hi))))
    for cam, (name, _, K, R, t) in zip(rig.cameras, entries):
        assert cam.name == Path(name).stem
        np.testing.assert_allclose(cam.K, K, atol=1e-9)
        Xh = np.hstack([corners, np.ones((8, 1))])
        p_file = Xh @ (K @ np.hstack([R, t[:, None]])).T
        uv, z = cam.project(corners)
        np.testing.assert_allclose(uv, p_file[:, :2] / p_file[:, 2:], atol=0.01)
        # the box centre is in front of and inside every view; the whole box is in front
        assert np.all(z > 0.3)
        assert cam.pixel_of(((lo + hi) / 2)[None])[2][0]
    # README (dino): "the object is partially outside the field of view in some images": the box
    # corners leave the image in 12 dino views (v < 0 or v > 480); every temple corner stays inside.
    inside = np.array([cam.pixel_of(corners)[2].all() for cam in rig.cameras])
    if key == "temple":
        assert inside.all()
    else:
        assert (~inside).sum() >= 8


@pytest.mark.parametrize("key, lo, hi", [("dino", 0.20, 0.56), ("temple", 0.17, 0.38)])
def test_import_images_and_masks(imported, key, lo, hi):
    # measured foreground fractions: dino 0.250..0.505 (recipe 0.19), temple 0.206..0.306 (0.3)
    cap = Capture(imported(key))
    assert cap.frames == ["0000"]
    src = _src(key)
    fractions = []
    for cam in cap.rig.names:
        assert (cap.root / "images" / cam / "0000.png").read_bytes() == (src / f"{cam}.png").read_bytes()
        m = cap.mask(cam, "0000")
        assert m.shape == (480, 640) and set(np.unique(m)) <= {0, 255}
        fractions.append((m > 127).mean())
    assert lo < min(fractions) and max(fractions) < hi, fractions


def test_good_only_and_volume_override(tmp_path):
    src = _src("dino")
    rig = Rig.load(import_middlebury(src, tmp_path / "good", masks=False, good_only=True) / "rig.yaml")
    assert len(rig.cameras) == 15 and "dinoSR0006" not in rig.names  # the one view with bad silhouettes
    assert not (tmp_path / "good" / "masks").exists()
    vol = ((-0.1, -0.1, -0.1), (0.1, 0.2, 0.1))
    rig = Rig.load(import_middlebury(src, tmp_path / "vol", masks=False, volume=vol) / "rig.yaml")
    np.testing.assert_allclose(rig.volume[0], vol[0])
    np.testing.assert_allclose(rig.volume[1], vol[1])
    assert len(rig.cameras) == 16


def test_readme_bbox():
    for key in SETS:
        lo, hi = readme_bbox(_src(key) / "README.txt")
        np.testing.assert_allclose(lo, _bbox(key)[0])
        np.testing.assert_allclose(hi, _bbox(key)[1])


# --- format errors on hand-made folders -----------------------------------------------------------
_K = "100 0 3.5 0 100 2.5 0 0 1"
_R = "1 0 0 0 1 0 0 0 1"
_T = "0 0 1"


def _folder(tmp_path: Path, lines: list[str], images=("a.png", "b.png"), readme=True) -> Path:
    src = tmp_path / "src"
    src.mkdir()
    img = np.zeros((6, 8, 3), np.uint8)
    img[2:4, 3:5] = 255
    for name in images:
        cv2.imwrite(str(src / name), img)
    (src / "toy_par.txt").write_text("\n".join(lines) + "\n")
    if readme:
        (src / "README.txt").write_text("The (tight) bounding box for the toy is\n(-0.1 -0.1 -0.1)\n(0.1 0.1 0.1)\n")
    return src


def test_toy_import_ok(tmp_path):
    src = _folder(tmp_path, ["2", f"a.png {_K} {_R} {_T}", f"b.png {_K} {_R} 0 0 2"])
    cap = Capture(import_middlebury(src, tmp_path / "out"))
    assert cap.rig.names == ["a", "b"] and (cap.rig.cameras[0].width, cap.rig.cameras[0].height) == (8, 6)
    # a 2x2 white square dilated by 10 and eroded by 7: a blob around it, larger than the square
    m = cap.mask("a", "0000") > 127
    assert m[2:4, 3:5].all() and m.sum() > 4


@pytest.mark.parametrize("lines, images, where, what", [
    (["2", f"a.png {_K} {_R} {_T}", f"b.png {_K} {_R} 0 0"], ("a.png", "b.png"), ":3:", "22 fields"),
    (["2", f"a.png {_K} {_R} {_T}", f"c.png {_K} {_R} {_T}"], ("a.png", "b.png"), ":3:", "c.png not found"),
    (["3", f"a.png {_K} {_R} {_T}", f"b.png {_K} {_R} {_T}"], ("a.png", "b.png"), ":1:", "says 3 images"),
    (["two", f"a.png {_K} {_R} {_T}"], ("a.png",), ":1:", "number of images"),
    (["1", f"a.png {_K} 1 0 0 0 x 0 0 0 1 {_T}"], ("a.png",), ":2:", "'x' is not a number"),
    (["2", f"a.png {_K} {_R} {_T}", f"a.png {_K} {_R} {_T}"], ("a.png",), ":3:", "already listed on line 2"),
    (["1", "", f"a.png {_K} 2 0 0 0 2 0 0 0 2 {_T}"], ("a.png",), ":3:", "not a rotation"),
])
def test_par_errors_name_file_and_line(tmp_path, lines, images, where, what):
    src = _folder(tmp_path, lines, images)
    with pytest.raises(ImportFormatError) as e:
        import_middlebury(src, tmp_path / "out")
    msg = str(e.value)
    assert f"{src / 'toy_par.txt'}{where}" in msg and what in msg, msg
    assert not (tmp_path / "out" / "rig.yaml").exists()


def test_folder_errors(tmp_path):
    src = _folder(tmp_path, ["1", f"a.png {_K} {_R} {_T}"], ("a.png",), readme=False)
    with pytest.raises(ImportFormatError, match="no bounding box found in README.txt"):
        import_middlebury(src, tmp_path / "out")
    import_middlebury(src, tmp_path / "out", volume=((-1, -1, -1), (1, 1, 1)))  # explicit volume: fine
    (src / "other_par.txt").write_text("0\n")
    with pytest.raises(ImportFormatError, match="several calibration"):
        import_middlebury(src, tmp_path / "out")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ImportFormatError, match=re.escape(f"{empty}: no calibration file")):
        import_middlebury(empty, tmp_path / "out")


# --- reprojection ---------------------------------------------------------------------------------
def test_single_voxel_splats_at_expected_pixel():
    cam = look_at("c", eye=[0, 0, -2], target=[0, 0, 0], up=[0, -1, 0], width=160, height=120, fov_deg=30)
    f, cx, cy = cam.K[0, 0], cam.K[0, 2], cam.K[1, 2]
    s = 0.02
    grid = VoxelGrid.from_bounds([-0.4, -0.3, -0.2], [0.4, 0.3, 0.2], s)
    occ = np.zeros(grid.shape, np.uint8)
    ijk = (27, 9, 13)
    occ[ijk] = 1
    X = grid.centres(np.array([ijk]))[0]  # (0.15, -0.11, 0.07)
    z = X[2] + 2.0                        # camera axes = world axes here (x right, y down, z forward)
    u, v = cx + f * X[0] / z, cy + f * X[1] / z
    col, row, half = int(np.floor(u + 0.5)), int(np.floor(v + 0.5)), int(np.ceil(0.5 * s * f / z))
    assert half == 2
    m = reproject_mask(occ, grid, cam)
    assert m.dtype == np.uint8 and m.shape == (120, 160)
    expected = np.zeros_like(m)
    expected[row - half:row + half + 1, col - half:col + half + 1] = 1
    np.testing.assert_array_equal(m, expected)
    # behind the camera: nothing; mismatched occupancy: error
    behind = look_at("b", eye=[0, 0, 2], target=[0, 0, 4], up=[0, -1, 0], width=160, height=120, fov_deg=30)
    assert reproject_mask(occ, grid, behind).sum() == 0
    with pytest.raises(ValueError, match="does not match the grid"):
        reproject_mask(occ[:-1], grid, cam)


def test_sphere_reprojects_to_analytic_disk():
    cam = look_at("c", eye=[0.3, -0.2, -2.0], target=[0.05, 0, 0], up=[0, -1, 0], width=320, height=240,
                  fov_deg=40)
    R, centre = 0.2, np.array([0.05, 0.0, 0.0])
    grid = VoxelGrid.from_bounds(centre - 0.22, centre + 0.22, 0.44 / 64)
    occ = (np.linalg.norm(grid.all_centres() - centre, axis=1) <= R).reshape(grid.shape).astype(np.uint8)
    m = reproject_mask(occ, grid, cam)
    # on the optical axis a sphere at distance D projects to a disk of radius f R / sqrt(D^2 - R^2)
    D = np.linalg.norm(cam.centre - centre)
    r = cam.K[0, 0] * R / np.sqrt(D * D - R * R)
    rows, cols = np.nonzero(m)
    assert abs(cols.mean() - cam.K[0, 2]) < 0.5 and abs(rows.mean() - cam.K[1, 2]) < 0.5
    # measured: area 1.064 x the disk (radius +1.4 px: half a voxel of the voxelised sphere plus the
    # ceil of the splat half-width), IoU 0.94 with the disk
    assert 1.0 < m.sum() / (np.pi * r * r) < 1.10
    yy, xx = np.mgrid[:240, :320]
    disk = (xx - cam.K[0, 2]) ** 2 + (yy - cam.K[1, 2]) ** 2 <= r * r
    assert silhouette_iou(m, disk) > 0.92


def test_silhouette_iou():
    a = np.zeros((4, 4), np.uint8)
    b = np.zeros((4, 4), np.uint8)
    assert silhouette_iou(a, b) == 1.0
    a[:2] = 1
    b[1:3] = 255
    assert silhouette_iou(a, b) == pytest.approx(4 / 12)
    with pytest.raises(ValueError, match="shapes differ"):
        silhouette_iou(a, b[:3])


# --- end to end on real data: visual hull, then per-view IoU against the silhouettes ----------------
def _hull_ious(out: Path, outside: str, resolution: int = 96, volume=None):
    cap = Capture(out)
    rig = cap.rig
    masks = [(cap.mask(c, "0000") > 127).astype(np.uint8) for c in rig.names]
    stack = SilhouetteStack.build(rig.projections(), masks)
    lo, hi = volume if volume is not None else rig.volume
    grid = VoxelGrid.auto(lo, hi, resolution)
    occ, _ = visual_hull_octree(stack, grid, outside=outside)
    ious = np.array([silhouette_iou(reproject_mask(occ, grid, c), m) for c, m in zip(rig.cameras, masks)])
    ijk = np.argwhere(occ)
    box = (grid.centres(ijk.min(0)[None])[0] - grid.voxel_size / 2,
           grid.centres(ijk.max(0)[None])[0] + grid.voxel_size / 2)
    print(f"\n{out.name} {outside}: IoU mean {ious.mean():.4f} min {ious.min():.4f} ({rig.names[ious.argmin()]}); "
          + " ".join(f"{i:.3f}" for i in ious) + f"; hull box {box[0].round(4)} {box[1].round(4)}")
    return ious, box, grid


# Measured at resolution 96 (carve / keep): dino mean 0.965/0.966, min 0.946 (dinoSR0005);
# temple (threshold 0.3) mean 0.955, min 0.941 both. The padded volume is seen by every temple view,
# so keep = carve there; dino keep adds back a few voxels outside the top of views 1-3 and 9.
@pytest.mark.parametrize("key, mean_min, min_min", [("dino", 0.95, 0.93), ("temple", 0.94, 0.92)])
@pytest.mark.parametrize("outside", ["carve", "keep"])
def test_visual_hull_reprojects_onto_silhouettes(imported, key, mean_min, min_min, outside):
    ious, (hlo, hhi), grid = _hull_ious(imported(key), outside)
    assert ious.mean() > mean_min and ious.min() > min_min
    # The hull contains the README's tight box (up to a voxel) and hugs it, except at y-min: y is the
    # ring axis and the cameras sit above the objects, so the base is only seen obliquely and stays
    # loose (measured 7.6 mm dino, 10 mm temple). Elsewhere measured within 2.2 mm.
    lo, hi = _bbox(key)
    s, ext = grid.voxel_size, hi - lo
    assert np.all(hlo <= lo + 1.5 * s) and np.all(hhi >= hi - 1.5 * s), (hlo, hhi)
    over = np.concatenate([lo - hlo, hhi - hi])
    allowed = np.full(6, 1.5 * s + 0.02 * ext.max())
    allowed[1] = 0.1 * ext[1] + 1.5 * s  # y-min
    assert np.all(over <= allowed), (over, allowed)


# --- OpenCV FileStorage P matrices (squirrel turntable) --------------------------------------------
SQUIRREL_VOLUME = ((-8.0, -12.5, -3.0), (8.0, 12.5, 25.5))  # hull box measured -6.6..6.6, -10.3..11, -0.9..23


def test_import_viff_squirrel(tmp_path):
    src = DATA / "kaiwolf_squirrel_36view"
    if not (src / "viff.xml").is_file():
        pytest.skip(f"data set {src} not available")
    out = import_viff(src, tmp_path / "sq", SQUIRREL_VOLUME)
    rig = Rig.load(out / "rig.yaml")
    assert rig.names == [f"image_{n}" for n in range(36)]
    assert all((c.width, c.height) == (1280, 960) for c in rig.cameras)
    # the rig's K [R | t] is the file's P up to scale (P maps world -> image of image_N)
    Ps = read_viff(src / "viff.xml")
    for c in rig.cameras:
        P = Ps[int(c.name.split("_")[1])]
        np.testing.assert_allclose(c.P, P / P[2, :3].dot(c.R[2]), rtol=1e-4, atol=1e-3 * np.abs(P).max())
    # a turntable: the optical axes all pass within 1 unit of one point, which projects near the
    # image centre of every view with the object in front
    X = optical_axes_centre(rig)
    for c in rig.cameras:
        assert np.linalg.norm(np.cross(c.R[2], X - c.centre)) < 1.0
        uv, z = c.project(X)
        assert z[0] > 0 and np.all(np.abs(uv[0] - [640, 480]) < 40)
    # measured at 64: IoU mean 0.96, min 0.95 (0.972/0.962 at 128)
    ious, _, _ = _hull_ious(out, "carve", resolution=64)
    assert ious.mean() > 0.94 and ious.min() > 0.92
