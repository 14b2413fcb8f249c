"""import-video: synchronised videos (one folder a camera) -> a capture folder, against the frames and
calibration they were made from; and on the real Utrecht recordings when ../shared/data has them."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from voxel_carving_ros.capture import Capture
from voxel_carving_ros.cli import main
from voxel_carving_ros.metrics import compare

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "utrecht_infomcv_4cam_video"


def _write_video(path: Path, frames_bgr: list) -> None:
    h, w = frames_bgr[0].shape[:2]
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 25, (w, h))  # lossless
    assert out.isOpened(), "OpenCV cannot write FFV1 here"
    for f in frames_bgr:
        out.write(f)
    out.release()


def _write_config(path: Path, cam) -> None:
    """The camera as the Utrecht course's config.xml holds one: Rodrigues rotation, millimetres."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("CameraMatrix", cam.K)
    fs.write("DistortionCoeffs", np.zeros((1, 5)))
    fs.write("Rotation", cv2.Rodrigues(cam.R)[0])
    fs.write("Translation", (cam.t * 1000.0).reshape(3, 1))
    fs.release()


@pytest.fixture()
def videos(synth_capture, tmp_path):
    """A synthetic capture recorded as videos: SRC/<camera>/{video.avi, background.avi, config.xml}. The
    empty-scene video has someone crossing it in two of its seven frames."""
    cap = Capture(synth_capture("moving", n_cameras=4, frames=4))
    src = tmp_path / "videos"
    for cam in cap.rig.cameras:
        d = src / cam.name
        d.mkdir(parents=True)
        bgr = [cv2.cvtColor(cap.image(cam.name, f), cv2.COLOR_RGB2BGR) for f in cap.frames]
        _write_video(d / "video.avi", bgr)
        bg = cv2.cvtColor(cap.background(cam.name), cv2.COLOR_RGB2BGR)
        crossing = [bg.copy() for _ in range(7)]
        crossing[2][10:40, 10:40] = (255, 0, 255)
        crossing[5][60:90, 80:110] = (0, 255, 0)
        _write_video(d / "background.avi", crossing)
        _write_config(d / "config.xml", cam)
    return cap, src


def test_import_video_gives_the_frames_and_cameras_it_was_made_from(videos, tmp_path, capsys):
    cap, src = videos
    out = tmp_path / "cap"
    lo, hi = cap.rig.volume
    assert main(["import-video", str(src), str(out), "--units", "mm", "--frames", "1:4",
                 "--volume", *map(str, [*lo, *hi])]) == 0
    out_text = capsys.readouterr().out
    assert "4 camera(s) (cam0, cam1, cam2, cam3), 3 frame set(s)" in out_text and "note: --frames" not in out_text
    # a range past the videos' end: noted (it gave fewer frames silently)
    assert main(["import-video", str(src), str(tmp_path / "past"), "--units", "mm", "--frames", "2:9",
                 "--volume", *map(str, [*lo, *hi])]) == 0
    assert "note: --frames 2:9 asks for 7 frames; the videos end after 2 of them" in capsys.readouterr().out
    got = Capture(out)
    assert got.frames == ["000001", "000002", "000003"]  # named by index: consecutive frames stream
    for cam in cap.rig.cameras:
        c = got.rig.camera(cam.name)
        assert (c.width, c.height) == (cam.width, cam.height)
        np.testing.assert_allclose(c.K, cam.K, rtol=1e-6)
        np.testing.assert_allclose(c.R, cam.R, atol=1e-6)  # Rodrigues near 180 degrees: 1e-8
        np.testing.assert_allclose(c.t, cam.t, atol=1e-6)  # millimetres -> metres
        for n, f in zip((1, 2, 3), cap.frames[1:]):
            np.testing.assert_array_equal(got.image(cam.name, f"{n:06d}"), cap.image(cam.name, f))
        # the median of the empty-scene video: the passer-by is gone
        np.testing.assert_array_equal(got.background(cam.name), cap.background(cam.name))
    # and it carves what the capture it came from carves
    for name, c in (("a", cap.root), ("b", out)):
        assert main(["reconstruct", str(c), "--out", str(tmp_path / name), "--silhouettes", "background",
                     "--resolution", "32", "--no-dynamic"]) == 0
    a = np.load(tmp_path / "a" / f"{cap.frames[1]}.npz")["occupancy"]
    b = np.load(tmp_path / "b" / "000001.npz")["occupancy"]
    assert a.sum() > 100 and compare(b, a)["iou"] > 0.99


def test_import_video_errors_name_the_input(videos, tmp_path, capsys):
    cap, src = videos

    def refused(argv, *words):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as e:
            code = e.code
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and "Traceback" not in "\n".join(err), err
        for w in words:
            assert w in err[-1], (w, err)

    refused(["import-video", src, tmp_path / "o1", "--frames", "10:20"], "no frame in 10..19", "video.avi",
            "decodes: its header says it holds 4 frames")
    refused(["import-video", src, tmp_path / "o2", "--frames", "5"], "START:STOP")
    (src / "cam2" / "config.xml").unlink()
    refused(["import-video", src, tmp_path / "o3"], "cam2", "no calibration config.xml")
    (src / "cam2" / "config.xml").write_text("<?xml version='1.0'?><opencv_storage></opencv_storage>")
    refused(["import-video", src, tmp_path / "o4"], "cam2/config.xml", "missing camera_matrix")
    (src / "cam1" / "video.avi").write_bytes(b"not a video")
    refused(["import-video", src, tmp_path / "o5"], "cam1/video.avi", "not a video")
    refused(["import-video", tmp_path / "nowhere", tmp_path / "o6"], "nowhere", "not found")
    (src / "cam1" / "video.avi").unlink()  # a camera folder without its video: named, not left out quietly
    refused(["import-video", src, tmp_path / "o7"], "cam1: has config.xml", "but no video.avi")
    assert not any((tmp_path / f"o{i}").exists() for i in range(1, 8))


def test_import_video_of_uneven_recordings(videos, tmp_path, capsys):
    """Videos of different lengths: the frame sets every camera has (and a note); a step; a camera
    without an empty-scene video (a note: it gets no background); an empty-scene video of another
    size than the camera's recording is refused, naming it."""
    cap, src = videos
    bgr = [cv2.cvtColor(cap.image("cam3", f), cv2.COLOR_RGB2BGR) for f in cap.frames[:2]]
    _write_video(src / "cam3" / "video.avi", bgr)  # cam3 stopped recording after 2 frames
    (src / "cam1" / "background.avi").unlink()
    out = tmp_path / "cap"
    assert main(["import-video", str(src), str(out), "--units", "mm", "--frames", "0:4:1"]) == 0
    said = capsys.readouterr().out
    assert "2 frame set(s)" in said and "kept the frames every camera has" in said
    assert "no background.avi for cam1" in said
    got = Capture(out)
    assert got.frames == ["000000", "000001"] and not (out / "background" / "cam1.png").exists()
    assert main(["import-video", str(src), str(tmp_path / "step"), "--units", "mm", "--frames", "0:2:2"]) == 0
    assert Capture(tmp_path / "step").frames == ["000000"]
    small = cv2.resize(cv2.cvtColor(cap.background("cam2"), cv2.COLOR_RGB2BGR), (80, 60))
    _write_video(src / "cam2" / "background.avi", [small] * 3)
    assert main(["import-video", str(src), str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "cam2/background.avi: frames are 80x60, the camera's video.avi 160x120" in err
    assert not (tmp_path / "bad").exists()


@pytest.mark.skipif(not DATA.is_dir(), reason="needs ../shared/data/utrecht_infomcv_4cam_video")
def test_utrecht_recordings_carve_the_seated_person(tmp_path):
    """The real 4-camera course recordings (README recipe): the person's hull, re-projected into every
    view, matches the person in that view's background-subtraction silhouette, its largest connected
    component (no public 3-D truth: the views judge; the flicker of the lights the other views carve
    away). Measured: IoU 0.82-0.89, the person's pixels covered 0.92-1.00."""
    from voxel_carving_ros.params import CarverParams
    from voxel_carving_ros.pipeline import Reconstructor
    from voxel_carving_ros.reproject import reproject_mask, silhouette_iou

    out = tmp_path / "utrecht"
    assert main(["import-video", str(DATA), str(out), "--units", "mm", "--frames", "0:400:200",
                 "--volume", "-0.5", "-1.0", "-2.0", "1.2", "1.0", "0.05"]) == 0
    cap = Capture(out)
    assert cap.frames == ["000000", "000200"] and cap.rig.names == ["cam1", "cam2", "cam3", "cam4"]
    rec = Reconstructor(cap.rig, CarverParams(silhouettes="background", resolution=96, dynamic=False),
                        {c: cap.background(c) for c in cap.rig.names})
    for frame in cap.frames:
        images = {c: cap.image(c, frame) for c in cap.rig.names}
        r = rec.reconstruct(images)
        assert 20_000 < r.occupied < 200_000, r.occupied
        for cam, sil in zip(cap.rig.cameras, r.silhouettes):
            _, label, stats, _ = cv2.connectedComponentsWithStats(sil)
            person = label == 1 + np.argmax(stats[1:, cv2.CC_STAT_AREA])
            shown = reproject_mask(r.occupancy, r.grid, cam) > 0
            iou = silhouette_iou(shown, person)
            assert iou > 0.8 and (shown & person).sum() / person.sum() > 0.9, (frame, cam.name, iou)
