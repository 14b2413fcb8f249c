"""Rig file contract: accepted forms agree, and every malformed field is refused by name."""
import copy

import numpy as np
import pytest
import yaml

from voxel_carving_ros.camera import look_at
from voxel_carving_ros.rig import Rig, RigError

BASE = {
    "frame_id": "world",
    "volume": {"min": [-1.0, -1.0, 0.0], "max": [1.0, 1.0, 2.0]},
    "cameras": [{
        "name": "cam0", "width": 640, "height": 480,
        "K": [500.0, 0, 319.5, 0, 510.0, 239.5, 0, 0, 1],
        "D": [0.1, -0.05, 0.001, 0.002, 0.0],
        "R": [1, 0, 0, 0, 0, -1, 0, 1, 0],
        "t": [0.1, 1.0, 3.0],
        "image_topic": "/cam0/image_raw",
    }],
}


def _cam(**changes):
    d = copy.deepcopy(BASE)
    d["cameras"][0].update(changes)
    for k, v in list(d["cameras"][0].items()):
        if v is None:
            del d["cameras"][0][k]
    return d


def test_load_round_trip(tmp_path):
    p = tmp_path / "rig.yaml"
    p.write_text(yaml.safe_dump(BASE))
    rig = Rig.load(p)
    c = rig.camera("cam0")
    assert c.width == 640 and c.height == 480 and c.image_topic == "/cam0/image_raw"
    np.testing.assert_allclose(c.K[1, 1], 510.0)
    np.testing.assert_allclose(rig.volume[1], [1, 1, 2])
    rig.save(tmp_path / "again.yaml")
    again = Rig.load(tmp_path / "again.yaml")
    np.testing.assert_allclose(again.camera("cam0").P, c.P)
    np.testing.assert_allclose(again.camera("cam0").D, c.D)


def test_pose_forms_agree():
    cam = look_at("c", [2.0, -1.0, 1.5], [0, 0, 0.5], [0, 0, 1], 640, 480, 60)
    by_rt = Rig.from_dict({"cameras": [{"name": "c", "width": 640, "height": 480, "K": cam.K.ravel().tolist(),
                                        "R": cam.R.ravel().tolist(), "t": cam.t.tolist()}]})
    by_T = Rig.from_dict({"cameras": [{"name": "c", "width": 640, "height": 480, "K": cam.K.ravel().tolist(),
                                       "T_world_camera": cam.T_world_camera.ravel().tolist()}]})
    P = 3.7 * cam.P  # P is defined up to scale
    by_P = Rig.from_dict({"cameras": [{"name": "c", "width": 640, "height": 480, "P": P.ravel().tolist()}]})
    by_negP = Rig.from_dict({"cameras": [{"name": "c", "width": 640, "height": 480, "P": (-P).ravel().tolist()}]})
    for rig in (by_rt, by_T, by_P, by_negP):
        c = rig.cameras[0]
        np.testing.assert_allclose(c.K, cam.K, atol=1e-6)
        np.testing.assert_allclose(c.R, cam.R, atol=1e-9)
        np.testing.assert_allclose(c.t, cam.t, atol=1e-9)
        assert np.linalg.det(c.R) == pytest.approx(1.0)


@pytest.mark.parametrize("data, fragments", [
    ({"cameras": []}, ["non-empty list"]),
    ({"cameras": [{"width": 1}]}, ["cameras[0]", "'name'"]),
    (_cam(K=[1, 2, 3]), ["camera 'cam0'", "'K'", "9 numbers", "got 3"]),
    (_cam(t=[0, 0, float("nan")]), ["camera 'cam0'", "'t'", "non-finite"]),
    (_cam(R=[1, 0, 0, 0, 1, 0, 0, 0, 1.01]), ["camera 'cam0'", "'R'", "not a rotation"]),
    (_cam(R=[1, 0, 0, 0, 1, 0, 0, 0, -1]), ["camera 'cam0'", "'R'", "det"]),
    (_cam(K=[-500.0, 0, 319.5, 0, 510.0, 239.5, 0, 0, 1]), ["camera 'cam0'", "'K'", "positive focal"]),
    (_cam(T_world_camera=np.eye(4).ravel().tolist()), ["camera 'cam0'", "T_world_camera", "conflicts", "R"]),
    (_cam(P=[1.0] * 12), ["camera 'cam0'", "'P'", "conflicts"]),
    (_cam(R=None), ["camera 'cam0'", "missing", "R"]),
    (_cam(width=0), ["camera 'cam0'", "'width'", "positive integer"]),
    (_cam(height=480.5), ["camera 'cam0'", "'height'"]),
    (_cam(D=[0.1, 0.2]), ["camera 'cam0'", "'D'", "plumb_bob"]),
    (_cam(distortion_model="fisheye"), ["camera 'cam0'", "'distortion_model'", "equidistant"]),
    (_cam(distortion_model="equidistant"), ["camera 'cam0'", "'D' has 5 coefficients", "'equidistant' takes 4"]),
    (_cam(distortion_model="rational_polynomial"), ["camera 'cam0'", "'rational_polynomial' takes 8"]),
    (_cam(calibration={"format": "kalibr", "file": "c.yaml", "camera": "cam0"}),
     ["camera 'cam0'", "'calibration' conflicts with K"]),
    (_cam(focal=3), ["camera 'cam0'", "unknown key", "focal"]),
    (_cam(K="diag"), ["camera 'cam0'", "'K'", "list"]),
    ({**BASE, "cameras": BASE["cameras"] * 2}, ["duplicate camera name 'cam0'"]),
    ({**BASE, "volume": {"min": [0, 0, 0], "max": [1, 0, 1]}}, ["volume", "below max"]),
    ({**BASE, "volume": {"min": [0, 0]}}, ["volume", "max"]),
    ({**BASE, "frames": 3}, ["unknown key", "frames"]),
])
def test_rejects_with_named_field(data, fragments):
    with pytest.raises(RigError) as e:
        Rig.from_dict(data, source="rig.yaml")
    msg = str(e.value)
    assert msg.startswith("rig.yaml")
    for f in fragments:
        assert f in msg, msg


def test_unreadable_and_invalid_yaml(tmp_path):
    with pytest.raises(RigError, match="cannot read"):
        Rig.load(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("cameras: [unclosed")
    with pytest.raises(RigError, match="not valid YAML"):
        Rig.load(bad)


def test_rotation_tolerance_accepts_rounded_decimals():
    cam = look_at("c", [2.0, -1.0, 1.5], [0, 0, 0.5], [0, 0, 1], 64, 48, 60)
    rounded = np.round(cam.R, 7).ravel().tolist()
    rig = Rig.from_dict({"cameras": [{"name": "c", "width": 64, "height": 48, "K": cam.K.ravel().tolist(),
                                      "R": rounded, "t": cam.t.tolist()}]})
    R = rig.cameras[0].R
    assert np.abs(R @ R.T - np.eye(3)).max() < 1e-12  # re-orthonormalised


def test_a_rig_written_and_read_again_is_the_same_bit_for_bit():
    """An exact rotation (BASE's axis permutation) and a computed one (look_at) survive to_dict/from_dict
    unchanged, however often: re-orthonormalising them at every read moved their last bits."""
    cam = look_at("c", [2.0, -1.0, 1.5], [0, 0, 0.5], [0, 0, 1], 64, 48, 60)
    computed = {"cameras": [{"name": "c", "width": 64, "height": 48, "K": cam.K.ravel().tolist(),
                             "R": cam.R.ravel().tolist(), "t": cam.t.tolist()}]}
    for data in (BASE, computed):
        rig = Rig.from_dict(copy.deepcopy(data))
        given = np.array(data["cameras"][0]["R"], float).reshape(3, 3)
        assert np.array_equal(rig.cameras[0].R, given)
        again = rig
        for _ in range(3):
            again = Rig.from_dict(yaml.safe_load(yaml.safe_dump(again.to_dict())))
        assert np.array_equal(again.cameras[0].P, rig.cameras[0].P) and not again.rotation_corrections


def test_a_camera_with_a_size_but_no_K_is_told_how_to_take_its_intrinsics_from_camera_info():
    """A pose-only camera (no K, D, width, height) takes its intrinsics from CameraInfo (the node); one with
    its size but no K is refused, saying both ways out where CameraInfo may give them."""
    pose_only = {"cameras": [{"name": "cam0", "R": BASE["cameras"][0]["R"], "t": [0.1, 1.0, 3.0]}]}
    assert not Rig.from_dict(pose_only, require_intrinsics=False).cameras[0].has_intrinsics
    sized = {"cameras": [dict(pose_only["cameras"][0], width=640, height=480)]}
    with pytest.raises(RigError, match=r"^<rig>: camera 'cam0': missing field 'K' \(or give 'P'; or none of K, D, "
                                       r"width and height, to take them from the camera's CameraInfo topic\)$"):
        Rig.from_dict(sized, require_intrinsics=False)
    with pytest.raises(RigError, match=r"^<rig>: camera 'cam0': missing field 'K' \(or give 'P'\)$"):
        Rig.from_dict(sized)


def test_distortion_model_round_trip(tmp_path):
    fisheye = _cam(D=[0.02, -0.01, 0.003, -0.001], distortion_model="equidistant")
    rig = Rig.from_dict(fisheye)
    assert rig.cameras[0].is_fisheye and rig.cameras[0].has_distortion
    rig.save(tmp_path / "rig.yaml")
    again = Rig.load(tmp_path / "rig.yaml").cameras[0]
    assert again.distortion_model == "equidistant" and again.D.tolist() == [0.02, -0.01, 0.003, -0.001]
    # without a model: plumb_bob for 4 or 5 coefficients, rational_polynomial for 8
    assert Rig.from_dict(_cam(D=[0.1, 0, 0, 0])).cameras[0].distortion_model == "plumb_bob"
    assert Rig.from_dict(_cam(D=[0.01] * 8)).cameras[0].distortion_model == "rational_polynomial"
