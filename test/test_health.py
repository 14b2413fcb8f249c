"""Degenerate inputs and results are reported, each naming its camera (health.py via the pipeline)."""
import numpy as np
import pytest

from voxel_carving_ros.capture import Capture
from voxel_carving_ros.params import CarverParams, ParamError
from voxel_carving_ros.pipeline import Reconstructor


def causes(result):
    return sorted((f.cause, f.camera) for f in result.findings)


@pytest.fixture
def cap(synth_capture):
    return Capture(synth_capture("moving", frames=2, n_cameras=6))


def frame(cap, f=0):
    f = cap.frames[f]
    return ({c: cap.image(c, f) for c in cap.rig.names}, {c: cap.mask(c, f) for c in cap.rig.names})


@pytest.mark.parametrize("octree", [True, False])
def test_clean_frame_has_no_findings_and_damaged_masks_are_named(cap, octree):
    rec = Reconstructor(cap.rig, CarverParams(resolution=32, octree=octree))
    images, masks = frame(cap)
    assert causes(rec.reconstruct(images, masks)) == []
    cam1, cam2 = cap.rig.names[1], cap.rig.names[2]
    masks[cam1] = np.zeros_like(masks[cam1])        # a dead mask source
    masks[cam2] = np.full_like(masks[cam2], 255)    # a wrong background: all foreground
    r = rec.reconstruct(images, masks)
    assert causes(r) == [("empty_silhouette", cam1), ("full_silhouette", cam2), ("nothing_occupied", "")]
    assert r.occupancy.sum() == 0  # the empty view carved everything: that is what the warning is for
    text = {f.cause: f.text for f in r.findings}
    assert f"camera '{cam1}'" in text["empty_silhouette"] and f"camera '{cam2}'" in text["full_silhouette"]


def test_an_empty_scene_is_not_a_finding(cap):
    rec = Reconstructor(cap.rig, CarverParams(resolution=32))
    images, masks = frame(cap)
    r = rec.reconstruct(images, {c: np.zeros_like(m) for c, m in masks.items()})
    assert r.occupancy.sum() == 0 and causes(r) == []


def test_a_volume_inside_the_object_is_named(cap):
    """A working volume set inside the object (a guessed --volume): the hull fills it to its faces,
    which no object inside a volume does. A point deep inside the true object, found with plain numpy
    erosion of the truth, is the centre of a small volume around it."""
    images, masks = frame(cap)
    occ, grid, _ = cap.truth(cap.frames[0])
    deep = occ.astype(bool)
    for _ in range(2):  # 2 voxels in from every face of the object
        deep = deep & np.roll(deep, 1, 0) & np.roll(deep, -1, 0) & np.roll(deep, 1, 1) & np.roll(deep, -1, 1) \
            & np.roll(deep, 1, 2) & np.roll(deep, -1, 2)
    ijk = np.argwhere(deep)
    centre = grid.centres(ijk[len(ijk) // 2:len(ijk) // 2 + 1])[0]
    half = 0.75 * grid.voxel_size
    inside = dict(volume_min=list(centre - half), volume_max=list(centre + half))
    r = Reconstructor(cap.rig, CarverParams(resolution=8, **inside)).reconstruct(images, masks)
    assert r.occupancy.all() and causes(r) == [("volume_filled", "")]
    assert "reach 6 of its 6 faces" in r.findings[0].text and "volume_min" in r.findings[0].text


def test_camera_that_does_not_see_the_volume_and_volume_outside_every_view(cap):
    images, masks = frame(cap)
    far = dict(volume_min=[50.0, 50.0, 50.0], volume_max=[51.0, 51.0, 51.0])
    r = Reconstructor(cap.rig, CarverParams(resolution=16, **far)).reconstruct(images, masks)
    assert [f.cause for f in r.findings][0] == "outside_every_view"
    # turn one camera round: it looks away from the volume
    rig = cap.rig
    cam = rig.cameras[0]
    cam.R = np.diag([-1.0, 1.0, -1.0]) @ cam.R
    cam.t = np.diag([-1.0, 1.0, -1.0]) @ cam.t
    r = Reconstructor(rig, CarverParams(resolution=16)).reconstruct(images, masks)
    assert ("no_view", cam.name) in causes(r)
    assert "carves the whole volume" in next(f.text for f in r.findings if f.cause == "no_view")


def test_a_rig_and_volume_in_different_units_are_named(cap):
    """Translations in millimetres read as metres (the cameras kilometres from a 1 m volume), and a volume
    given in millimetres to a metre rig (hundreds of times the rig): both carve nothing, which said only
    'no voxel occupied'; each is named with the units to check. The rig as it is has no such finding."""
    images, masks = frame(cap)
    assert "units" not in [f.cause for f in Reconstructor(cap.rig, CarverParams(resolution=16)).reconstruct(
        images, masks).findings]
    huge = dict(volume_min=[-500.0, -500.0, 0.0], volume_max=[500.0, 500.0, 1000.0])
    r = Reconstructor(cap.rig, CarverParams(resolution=16, **huge)).reconstruct(images, masks)
    text = next(f.text for f in r.findings if f.cause == "units")
    assert text.startswith("the working volume is 1732 across, over 50 times the rig's size (its cameras span "), text
    assert "with its cameras in it or at its edge" in text, text
    # a compact head, its cameras 2 cm apart, watching a 2 m volume from outside it: no units finding;
    # the same volume around the head: the finding
    from voxel_carving_ros.grid import VoxelGrid
    from voxel_carving_ros.health import units_findings

    cam = cap.rig.cameras[0]
    K, R = np.asarray(cam.K, float), np.asarray(cam.R, float)
    c0 = -R.T @ np.asarray(cam.t, float).ravel()
    head = np.stack([K @ np.hstack([R, (-R @ (c0 + dx * R[0]))[:, None]]) for dx in (0.0, 0.02)])
    ahead = c0 + 2.0 * R[2]  # 2 m along the optical axis
    assert not units_findings(head, VoxelGrid(tuple(ahead - 1.0), 2.0 / 16, (16, 16, 16)))
    around = units_findings(head, VoxelGrid(tuple(c0 - 1.0), 2.0 / 16, (16, 16, 16)))
    assert around and "with its cameras in it or at its edge" in around[0].text
    # a millimetre volume with the metre rig at its corner (its origin a board's): the finding too
    corner = units_findings(head, VoxelGrid(tuple(c0 + 0.001), 500.0 / 16, (16, 16, 16)))
    assert corner and "with its cameras in it or at its edge" in corner[0].text
    for cam in cap.rig.cameras:
        cam.t = 1000.0 * cam.t  # the centres -R^T t move 1000 times as far
    r = Reconstructor(cap.rig, CarverParams(resolution=16)).reconstruct(images, masks)
    text = next(f.text for f in r.findings if f.cause == "units")
    assert text.startswith("the cameras are ") and "from the working volume, which is 1.73 across (over 100 times " \
        "its size): are the rig's translations and the volume in the same units (metres)?" in text, text


def test_a_grey_camera_against_a_colour_background_is_named(cap):
    """A camera sending mono8 (grey, as the node converts it) against its colour background: its
    silhouette is degenerate, and the warning says why and what to do (it named only 'mask source,
    background, exposure?'); the other cameras, and colour images, get no such words."""
    import cv2

    images, _ = frame(cap)
    bgs = {c: cap.background(c) for c in cap.rig.names}
    grey = cv2.cvtColor(cv2.cvtColor(images["cam1"], cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB)
    r = Reconstructor(cap.rig, CarverParams(resolution=16, silhouettes="background"), bgs).reconstruct(
        dict(images, cam1=grey))
    texts = {f.camera: f.text for f in r.findings}
    assert "cam1" in texts and texts["cam1"].endswith(
        "its images are grey (mono) and its background in colour: take the background from its own images "
        "(background/<camera>.png offline, ~/capture_background live) or send colour"), texts
    assert not any("grey" in t for c, t in texts.items() if c != "cam1")
    r = Reconstructor(cap.rig, CarverParams(resolution=16, silhouettes="background"), bgs).reconstruct(images)
    assert not any("grey" in f.text for f in r.findings)


def test_carve_votes_more_than_cameras_is_refused(cap):
    with pytest.raises(ParamError, match="carve_votes: 7 is more than the 6 cameras"):
        Reconstructor(cap.rig, CarverParams(resolution=16, carve_votes=7))


@pytest.mark.parametrize("kind", ["0/255", "0/1", "bool", "float", "uint16"])
def test_masks_of_every_dtype_mean_the_same_at_the_pipeline(cap, kind):
    """What a mask value means is defined at the boundary (silhouette.from_mask): 0/1 PNG masks, bool,
    float in [0, 1] and 16-bit masks give the hull 0/255 masks give (0/1 masks used to give nothing)."""
    images, masks = frame(cap)
    ref = Reconstructor(cap.rig, CarverParams(resolution=32)).reconstruct(images, masks).occupancy
    assert ref.sum() > 50
    convert = {"0/255": lambda m: m, "0/1": lambda m: (m > 127).astype(np.uint8), "bool": lambda m: m > 127,
               "float": lambda m: (m > 127).astype(np.float32) * 0.9, "uint16": lambda m: m.astype(np.uint16) * 257}
    other = {c: convert[kind](m) for c, m in masks.items()}
    got = Reconstructor(cap.rig, CarverParams(resolution=32)).reconstruct(images, other).occupancy
    np.testing.assert_array_equal(got, ref)


def test_unseen_pixels_are_not_foreground_and_narrow_views_see_the_volume():
    """Under outside: keep a distorted camera's unseen pixels are packed as 'does not vote', but they
    are not silhouette: an empty mask is still empty. A 3-degree camera into the volume sees it."""
    from voxel_carving_ros.camera import look_at
    from voxel_carving_ros.grid import VoxelGrid
    from voxel_carving_ros.health import volume_seen
    from voxel_carving_ros.rig import Rig

    cams = [look_at(f"c{i}", [2.5 * np.cos(a), 2.5 * np.sin(a), 0.5], [0, 0, 0.5], [0, 0, 1], 80, 60, 60)
            for i, a in enumerate(np.linspace(0, 2 * np.pi, 3, endpoint=False))]
    for c in cams:
        c.D = np.array([0.3, 0.1, 0.0, 0.0, 0.0])
    rig = Rig(cams, volume=(np.array([-0.5, -0.5, 0.0]), np.array([0.5, 0.5, 1.0])))
    masks = {c.name: np.full((60, 80), 255, np.uint8) for c in cams}
    masks["c0"][:] = 0
    images = {c.name: np.zeros((60, 80, 3), np.uint8) for c in cams}
    r = Reconstructor(rig, CarverParams(resolution=16, outside="keep", colour=False)).reconstruct(images, masks)
    assert ("empty_silhouette", "c0") in causes(r)
    narrow = look_at("n", [4.0, 0.125, 0.125], [0.0, 0.125, 0.125], [0, 0, 1], 64, 48, 3)
    grid = VoxelGrid.auto([-1, -1, -1], [1, 1, 1], 64)
    assert volume_seen(narrow.P[None], np.array([[64, 48]]), grid)[0] == 1.0
    away = look_at("a", [4.0, 0, 0], [8.0, 0, 0], [0, 0, 1], 64, 48, 30)
    assert volume_seen(away.P[None], np.array([[64, 48]]), grid)[0] == 0.0


def test_bool_masks_with_distortion_and_zero_one_decided_once(cap):
    """Masks are normalised before undistortion (remap takes no bool); a camera's 0/1 convention is
    decided by its first mask with foreground, not guessed again on a nearly empty frame."""
    images, masks = frame(cap)
    for c in cap.rig.cameras:
        c.D = np.array([0.05, 0.0, 0.0, 0.0, 0.0])
    rec = Reconstructor(cap.rig, CarverParams(resolution=32))
    ref = rec.reconstruct(images, masks).occupancy
    got = Reconstructor(cap.rig, CarverParams(resolution=32)).reconstruct(
        images, {k: m > 127 for k, m in masks.items()}).occupancy
    np.testing.assert_array_equal(got, ref)
    faint = {k: np.zeros_like(m) for k, m in masks.items()}
    for m in faint.values():
        m[0, 0] = 1  # a 0/255 stream's nearly empty frame with one faint pixel: not a 0/1 mask now
    r = rec.reconstruct(images, faint)
    assert r.occupancy.sum() == 0 and causes(r) == []


@pytest.mark.parametrize("layout, method, collapsed", [("dome", "gvc", True), ("ring", "gvc", False)])
def test_a_photo_hull_carved_through_the_object_is_named(synth_capture, layout, method, collapsed):
    """`wave` at 64 voxels from 8 cameras 320x240: under the dome `gvc` refutes true surface and carves
    through the person (against the analytic truth an IoU near 0, of a visual hull near 0.8), which
    said nothing; it is named, with the threshold to raise. Around the ring the same method keeps the
    person (IoU near 0.8) and nothing is said."""
    from voxel_carving_ros.metrics import compare, resample

    cap = Capture(synth_capture("wave", n_cameras=8, frames=1, size=(320, 240), layout=layout))
    images, masks = frame(cap)
    r = Reconstructor(cap.rig, CarverParams(silhouettes="masks", resolution=64, method=method,
                                            dynamic=False)).reconstruct(images, masks)
    truth, tgrid, _ = cap.truth(cap.frames[0])
    iou = compare(r.occupancy, resample(truth, tgrid, r.grid))["iou"]
    said = [f.text for f in r.findings if f.cause == "photo_carved_most"]
    if collapsed:
        assert iou < 0.1, iou
        assert len(said) == 1 and said[0].startswith(f"gvc kept {r.occupied} of the visual hull's ") and \
            "raise photo_threshold (now 8)" in said[0], said
    else:
        assert iou > 0.7 and not said, (iou, said)
