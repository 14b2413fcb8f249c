"""Lens distortion end to end: a synthetic rig with radial and tangential distortion (plumb_bob)
reconstructs the same hull as the pinhole rig it was made from, and `outside: keep` does not let a
camera carve where undistortion has no pixels."""
import shutil

import cv2
import numpy as np
import pytest

from voxel_carving_ros.camera import look_at
from voxel_carving_ros.capture import Capture
from voxel_carving_ros.carving.visual_hull import SilhouetteStack, visual_hull_octree
from voxel_carving_ros.grid import VoxelGrid
from voxel_carving_ros.metrics import compare, resample
from voxel_carving_ros.params import CarverParams
from voxel_carving_ros.pipeline import Reconstructor
from voxel_carving_ros.rig import Rig

# k1, k2, p1, p2, k3 per camera: pincushion and barrel, with tangential terms (strong: the synthetic
# cameras' field of view is narrow, so normalised radii stay below about 0.5)
DISTORTIONS = [[0.8, 0.2, 0.006, -0.008, 0.0], [-0.6, 0.2, -0.006, 0.005, 0.0], [0.6, -0.1, 0.008, 0.006, 0.0]]


def distorted_copy(src, dst):
    """The capture as cameras with these lenses would have recorded it: images, masks and
    backgrounds distorted, the rig carrying D. Truth is untouched (analytic)."""
    shutil.copytree(src, dst)
    rig = Rig.load(dst / "rig.yaml")
    for n, cam in enumerate(rig.cameras):
        cam.D = np.array(DISTORTIONS[n % len(DISTORTIONS)], float)
        for kind, nearest in (("images", False), ("masks", True)):
            for f in (dst / kind / cam.name).iterdir():
                img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
                cv2.imwrite(str(f), cam.distort(img, nearest=nearest))
        bg = dst / "background" / f"{cam.name}.png"
        cv2.imwrite(str(bg), cam.distort(cv2.imread(str(bg), cv2.IMREAD_UNCHANGED)))
    rig.save(dst / "rig.yaml")
    return dst


def ious(cap, **params):
    rec = Reconstructor(cap.rig, CarverParams(resolution=48, colour=False, **params))
    if params.get("silhouettes") == "background":
        for c in cap.rig.names:
            rec.set_background(c, cap.background(c))
    out = []
    for frame in cap.frames:
        r = rec.reconstruct({c: cap.image(c, frame) for c in cap.rig.names},
                            {c: cap.mask(c, frame) for c in cap.rig.names})
        truth, tgrid, _ = cap.truth(frame)
        out.append((compare(r.occupancy, resample(truth, tgrid, r.grid))["iou"], r.occupancy))
    return out


@pytest.mark.parametrize("silhouettes", ["masks", "background"])
def test_distorted_rig_matches_the_pinhole_truth(synth_capture, tmp_path, silhouettes):
    src = synth_capture("moving", n_cameras=6, frames=2, size=(240, 180))
    dist = Capture(distorted_copy(src, tmp_path / "distorted"))
    assert all(c.has_distortion for c in dist.rig.cameras)
    pinhole = ious(Capture(src), silhouettes=silhouettes)
    lens = ious(dist, silhouettes=silhouettes)
    for cam in dist.rig.cameras:  # the control: the same images with D ignored
        cam.D = np.zeros(5)
    ignored = ious(dist, silhouettes=silhouettes)
    for (ip, occ_p), (il, occ_l), (ii, occ_i) in zip(pinhole, lens, ignored):
        assert il > 0.8 and abs(il - ip) < 0.01, (ip, il)
        agree, agree_ignored = compare(occ_l, occ_p)["iou"], compare(occ_i, occ_p)["iou"]
        assert agree > 0.97 and agree_ignored < agree - 0.025, (agree, agree_ignored)


def test_outside_keep_does_not_carve_where_undistortion_has_no_pixels():
    """One pincushion camera, a mask that is foreground everywhere it sees: under keep nothing is
    carved, also where its undistorted image has only fill; under carve those voxels go."""
    cam = look_at("c", [2.0, 0, 0.5], [0, 0, 0.5], [0, 0, 1], 160, 120, 70)
    cam.D = np.array([0.2, 0.05, 0.002, -0.003, 0.0])  # pincushion, at a 70 degree field of view
    unseen = cam.unseen_pixels()
    assert 0.02 < unseen.mean() < 0.3  # the undistorted image's corners come from outside the sensor
    mask = cam.undistort(np.full((120, 160), 255, np.uint8), nearest=True)
    grid = VoxelGrid.auto([-1.5, -2.0, -1.5], [1.5, 2.0, 2.5], 24)  # reaches past the image corners
    keep, _ = visual_hull_octree(SilhouetteStack.build(cam.P[None], [mask], unseen=[unseen]), grid, "keep")
    before, _ = visual_hull_octree(SilhouetteStack.build(cam.P[None], [mask]), grid, "keep")  # fill as background
    carve, _ = visual_hull_octree(SilhouetteStack.build(cam.P[None], [mask]), grid, "carve")
    assert keep.all()
    assert before.sum() < grid.size and carve.sum() <= before.sum()
    # the same through the pipeline, with the rig's camera
    from voxel_carving_ros.rig import Rig as _Rig

    rig = _Rig([cam], volume=(grid.min, grid.max))
    img = np.full((120, 160, 3), 128, np.uint8)
    r = Reconstructor(rig, CarverParams(resolution=24, outside="keep", colour=False)).reconstruct(
        {"c": img}, {"c": np.full((120, 160), 255, np.uint8)})
    assert r.occupancy.all()


@pytest.mark.parametrize("method", ["visual_hull", "gvc"])
def test_a_frame_set_undistorts_each_image_once(synth_capture, tmp_path, method, monkeypatch):
    """The colour and photo stages take the images the background subtraction undistorted (an RGB remap
    is the costly part of a distorted rig's frame set): one remap per camera and frame set, and the
    same occupancy and colours as undistorting them again."""
    from voxel_carving_ros.camera import Camera

    cap = Capture(distorted_copy(synth_capture("moving", n_cameras=3, frames=2, size=(160, 120)),
                                 tmp_path / "distorted"))
    params = CarverParams(resolution=24, silhouettes="background", method=method, dynamic=False)
    backgrounds = {c: cap.background(c) for c in cap.rig.names}
    images = {c: cap.image(c, cap.frames[1]) for c in cap.rig.names}
    from voxel_carving_ros import pipeline

    fresh = Reconstructor(cap.rig, params, backgrounds)
    with monkeypatch.context() as again:  # the reference: every stage remaps the images it needs
        again.setattr(pipeline.Undistorted, "__getitem__", lambda self, c: self.rig.camera(c).undistort(self.images[c]))
        expected = fresh.reconstruct(images)
    calls = []
    real = Camera.undistort

    def counted(self, im, nearest=False):
        calls.append(self.name)
        return real(self, im, nearest)

    monkeypatch.setattr(Camera, "undistort", counted)
    rec = Reconstructor(cap.rig, params, backgrounds)
    calls.clear()
    got = rec.reconstruct(images)
    assert sorted(calls) == sorted(cap.rig.names)  # one remap per camera
    np.testing.assert_array_equal(got.occupancy, expected.occupancy)
    np.testing.assert_array_equal(got.surface_rgb, expected.surface_rgb)
