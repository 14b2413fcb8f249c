"""End to end: synth -> reconstruct -> eval on every synthetic scene, and one-line errors for bad input."""
import json
import shutil

import cv2
import numpy as np
import pytest

from voxel_carving_ros.capture import load_truth
from voxel_carving_ros.cli import main
from voxel_carving_ros.export import read_ply
from voxel_carving_ros.grid import surface_voxels
from voxel_carving_ros.synth import SCENES


@pytest.mark.parametrize("scene", sorted(SCENES))
def test_synth_reconstruct_eval(scene, synth_capture, tmp_path, capsys):
    frames = 3 if SCENES[scene].frames > 1 else None  # the moving scenes: their first three frames
    cap = synth_capture(scene, n_cameras=6, frames=frames)
    out = tmp_path / "rec"
    assert main(["reconstruct", str(cap), "--out", str(out), "--resolution", "64"]) == 0
    vh_json = str(tmp_path / "vh.json")
    capsys.readouterr()
    assert main(["eval", str(out), "--truth", str(cap), "--key", "visual_hull", "--json", vh_json]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == f"wrote {vh_json}"  # says where the scores went
    vh = json.loads((tmp_path / "vh.json").read_text())
    assert len(vh["frames"]) == (frames or 1)
    for row in vh["frames"]:  # octree hull vs the brute-force per-voxel reference
        assert row["iou"] >= 0.99, row
    assert main(["eval", str(out), "--truth", str(cap), "--json", str(tmp_path / "obj.json")]) == 0
    obj = json.loads((tmp_path / "obj.json").read_text())
    for row in obj["frames"]:
        # the hull contains the object, up to centres that round off a mask edge: at 160x120 a thin
        # arm is about a pixel wide, so a few percent of the thin scenes' truth is lost this way
        assert row["recall"] >= 0.9, row
    printed = capsys.readouterr().out
    assert "mean" in printed and "IoU" in printed

    first = sorted(out.glob("*.npz"))[0]
    occ, grid, extra = load_truth(first)
    assert occ.dtype == np.uint8 and extra["colours"].shape == occ.shape + (3,)
    xyz, rgb = read_ply(first.with_suffix(".ply"))
    assert len(xyz) == surface_voxels(occ).sum() > 0
    ijk, inside = grid.index_of(xyz)
    assert inside.all() and occ[tuple(ijk.T)].all()
    metrics = json.loads((out / "metrics.json").read_text())
    assert [f["frame"] for f in metrics["frames"]] == [p.stem for p in sorted(out.glob("*.npz"))]
    assert all(f["occupied"] == int(load_truth(out / f"{f['frame']}.npz")[0].sum()) for f in metrics["frames"])


def test_colours_come_from_the_object(synth_capture, tmp_path):
    """Surface colours are the object's (red cup, blue box), not the background's."""
    cap = synth_capture("concave", n_cameras=6)
    out = tmp_path / "rec"
    assert main(["reconstruct", str(cap), "--out", str(out), "--ply", "all", "--resolution", "64"]) == 0
    xyz, rgb = read_ply(out / "000000.ply")
    occ, grid, _ = load_truth(out / "000000.npz")
    assert len(xyz) == occ.sum()
    r = np.hypot(xyz[:, 0], xyz[:, 1])
    cup = (r > 0.2) & (r < 0.27) & (xyz[:, 2] > 0.3) & (xyz[:, 2] < 0.55)  # the cup's outer wall
    surf = rgb.astype(int).sum(1) > 0
    reds = rgb[cup & surf]
    assert len(reds) > 20
    assert np.median(reds[:, 0]) > 1.5 * np.median(reds[:, 2])


def test_background_and_threshold_silhouettes(synth_capture, tmp_path):
    cap = synth_capture("thin", n_cameras=6)
    out = tmp_path / "bg"
    assert main(["reconstruct", str(cap), "--out", str(out), "--silhouettes", "background", "--resolution", "64"]) == 0
    m_json = str(tmp_path / "m.json")
    assert main(["eval", str(out), "--truth", str(cap), "--key", "visual_hull", "--json", m_json]) == 0
    assert json.loads((tmp_path / "m.json").read_text())["mean"]["iou"] > 0.9


def test_a_capture_without_masks_falls_back_to_its_backgrounds(synth_capture, tmp_path, capsys):
    """A capture with background/ and no masks/ (what bag-to-capture writes) was refused by reconstruct's
    default silhouettes (masks), though process and demo fall back on the same data: now it says so in
    one line and subtracts the backgrounds, with the result of asking for that; asked for masks, it
    still refuses, naming them."""
    cap = tmp_path / "cap"
    shutil.copytree(synth_capture("thin", n_cameras=6), cap)
    shutil.rmtree(cap / "masks")
    assert main(["reconstruct", str(cap), "--out", str(tmp_path / "auto"), "--resolution", "32"]) == 0
    err = capsys.readouterr().err
    assert f"{cap} has no masks/: silhouettes from background subtraction of its background/" in err
    assert main(["reconstruct", str(cap), "--out", str(tmp_path / "bg"), "--resolution", "32", "--silhouettes",
                 "background"]) == 0
    for a, b in zip(sorted((tmp_path / "auto").glob("*.npz")), sorted((tmp_path / "bg").glob("*.npz"))):
        assert np.array_equal(load_truth(a)[0], load_truth(b)[0]), a.name
    assert json.loads((tmp_path / "auto" / "metrics.json").read_text())["params"]["silhouettes"] == "background"
    capsys.readouterr()
    assert main(["reconstruct", str(cap), "--out", str(tmp_path / "m"), "--silhouettes", "masks"]) == 2
    assert f"error: {cap}: no masks/ folder for silhouettes: masks; --silhouettes background" in capsys.readouterr().err
    # visual_hull never seeds: no seeding figures in its summary
    assert main(["reconstruct", str(cap), "--out", str(tmp_path / "vh"), "--resolution", "32"]) == 0
    out, err = capsys.readouterr()
    assert "seeded" not in out and "each frame from scratch" in err


def test_preview_of_a_results_folder_asks_for_one_of_its_files(synth_capture, tmp_path, capsys):
    cap = synth_capture("thin", n_cameras=6)
    assert main(["reconstruct", str(cap), "--out", str(tmp_path / "r"), "--resolution", "24"]) == 0
    capsys.readouterr()
    assert main(["preview", str(tmp_path / "r"), "-o", str(tmp_path / "p.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{tmp_path / 'r'}: a folder; expected a result or truth <frame>.npz" in err[0], err
    assert not (tmp_path / "p.png").exists()


def test_options_reach_the_grid(synth_capture, tmp_path):
    cap = synth_capture("thin", n_cameras=4)
    out = tmp_path / "o"
    assert main(["reconstruct", str(cap), "--out", str(out), "--voxel-size", "0.025",
                 "--bounds", "-0.5", "-0.5", "0", "0.5", "0.5", "0.5", "--dense"]) == 0
    occ, grid, _ = load_truth(out / "000000.npz")
    assert occ.shape == (40, 40, 20) and grid.voxel_size == 0.025
    params = json.loads((out / "metrics.json").read_text())["params"]
    assert params["octree"] is False and params["volume_max"] == [0.5, 0.5, 0.5]


def _bad(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if "error:" in line]
    assert len(errors) == 1 and errors[0] == err[-1] and "Traceback" not in "".join(err)
    return errors[0]


def test_bad_captures_give_one_line_errors(synth_capture, tmp_path, capsys):
    good = synth_capture("thin", n_cameras=3)
    out = str(tmp_path / "out")

    def copy(name):
        dst = tmp_path / name
        shutil.copytree(good, dst)
        return dst

    assert "not found" in _bad(capsys, ["reconstruct", str(tmp_path / "nowhere"), "--out", out])
    no_rig = copy("no_rig")
    (no_rig / "rig.yaml").unlink()
    assert "missing rig file" in _bad(capsys, ["reconstruct", str(no_rig), "--out", out])

    wrong_cam = copy("wrong_cam")
    (wrong_cam / "images" / "cam1").rename(wrong_cam / "images" / "camX")
    msg = _bad(capsys, ["reconstruct", str(wrong_cam), "--out", out])
    assert "cam1" in msg and "no folder" in msg

    garbage = copy("garbage")
    (garbage / "images" / "cam0" / "000000.png").write_bytes(b"not a png")
    msg = _bad(capsys, ["reconstruct", str(garbage), "--out", out])
    assert "cam0" in msg and "000000.png" in msg and "unreadable" in msg

    small = copy("small")
    p = small / "images" / "cam2" / "000000.png"
    cv2.imwrite(str(p), np.zeros((10, 20, 3), np.uint8))
    msg = _bad(capsys, ["reconstruct", str(small), "--out", out])
    assert "20x10" in msg and "cam2" in msg and "160x120" in msg

    msg = _bad(capsys, ["reconstruct", str(good), "--out", out, "--bounds", "0", "0", "0", "1", "0", "1"])
    assert "--bounds 0 0 0 1 0 1" in msg and "not so along y" in msg
    msg = _bad(capsys, ["reconstruct", str(good), "--out", out, "--voxel-size", "5", "--bounds", "0", "0", "0",
                        "1", "1", "1"])
    assert "empty grid" in msg
    msg = _bad(capsys, ["reconstruct", str(good), "--out", out, "--set", "bg_threshold=-3"])
    assert "bg_threshold" in msg
    msg = _bad(capsys, ["reconstruct", str(good), "--out", out, "--set", "voxels=3"])
    assert "voxels" in msg and "unknown" in msg
    msg = _bad(capsys, ["reconstruct", str(good), "--out", out, "--frames", "5:9"])
    assert "selects no frame" in msg

    no_masks = copy("no_masks")  # (nor backgrounds, which the default would fall back to)
    shutil.rmtree(no_masks / "masks")
    shutil.rmtree(no_masks / "background", ignore_errors=True)
    msg = _bad(capsys, ["reconstruct", str(no_masks), "--out", out])
    # said once for the capture (it was a per-frame error offering --keep-going, which would skip them all)
    assert msg == (f"voxel-carving reconstruct: error: {no_masks}: no masks/ folder for silhouettes: masks (the "
                   f"default); --silhouettes background needs background/<camera>.png, threshold suits a dark "
                   f"backdrop, none carves by colour alone"), msg
    shutil.copytree(good / "masks", no_masks / "masks")
    for f in (no_masks / "masks" / "cam0").iterdir():
        f.unlink()
    msg = _bad(capsys, ["reconstruct", str(no_masks), "--out", out])
    assert "no mask" in msg and "cam0" in msg
    msg = _bad(capsys, ["eval", str(tmp_path / "empty_dir"), "--truth", str(good)])
    assert "no <frame>.npz" in msg


def test_a_frame_lacking_a_cameras_image_is_an_unusable_frame(synth_capture, tmp_path, capsys):
    """reconstruct treats a frame one camera has no image of as it treats a corrupt image: it stops in one
    line naming the folder and frame (nothing written, exit 2), or with --keep-going skips it, lists it in
    metrics.json and exits 1 (it was left out with a warning and exit 0: a lost frame a long run's log
    hid). capture-to-bag, which has no --keep-going, still leaves it out with the warning."""
    cap = synth_capture("moving", n_cameras=3, frames=3)
    dst = tmp_path / "cap"
    shutil.copytree(cap, dst)
    (dst / "images" / "cam1" / "000001.png").unlink()
    out = tmp_path / "out"
    assert main(["reconstruct", str(dst), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err == (f"voxel-carving reconstruct: error: frame 000001: {dst / 'images' / 'cam1'}: no image for frame "
                   f"'000001' (camera(s) cam1 lack it, cam0, cam2 have it); nothing written (--keep-going skips such "
                   f"frames and keeps the rest)"), err
    assert not out.exists()
    assert main(["reconstruct", str(dst), "--out", str(out), "--keep-going"]) == 1
    assert "1 of 3 frame(s) skipped for unusable input (000001)" in capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    assert [s["frame"] for s in metrics["skipped"]] == ["000001"]
    assert sorted(p.stem for p in out.glob("*.npz")) == ["000000", "000002"]
    # a stray file whose name is not a frame's (a number among numbers) is still left out, warned: it changes
    # neither the frames' order nor dynamic (it turned the capture into stills, and failed the run)
    stray = dst / "images" / "cam0" / "3_old.png"
    shutil.copy(dst / "images" / "cam0" / "000000.png", stray)
    shutil.rmtree(out)
    assert main(["reconstruct", str(dst), "--out", str(out), "--keep-going", "--method", "gvc"]) == 1
    err = capsys.readouterr().err
    assert "frame '3_old' has no image for camera(s) cam1, cam2; skipped" in err and "not numbers" not in err, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert [f["frame"] for f in metrics["frames"]] == ["000000", "000002"] and metrics["frames"][1]["seed"]["reason"] \
        == "the frame before, 000001, was skipped (unusable input)", metrics["frames"]
    stray.unlink()
    assert main(["capture-to-bag", str(dst), "-o", str(tmp_path / "c.mcap")]) == 0
    got = capsys.readouterr()
    assert "frame '000001' has no image for camera(s) cam1; skipped" in got.err and ": 2 frame sets" in got.out, got


def test_a_long_warm_up_says_the_kernels_are_compiling(synth_capture, tmp_path, capsys, monkeypatch):
    """A warm-up still running after COMPILE_NOTICE_S (numba compiling on a first run) is announced
    while it runs, once; a quick one (a cache load) is not."""
    import time

    from voxel_carving_ros import cli, pipeline, progress

    cap = synth_capture("moving", n_cameras=3, frames=1)
    real = pipeline.Reconstructor.warmup
    err = []

    def slow(self):  # stands for a compile: returns once the notice is out (deadline 10 s)
        deadline = time.monotonic() + 10
        while progress.COMPILE_NOTICE not in "".join(err) and time.monotonic() < deadline:
            err.append(capsys.readouterr().err)
            time.sleep(0.01)
        return real(self)

    monkeypatch.setattr(cli, "COMPILE_NOTICE_S", 0.05)
    monkeypatch.setattr(pipeline.Reconstructor, "warmup", slow)
    assert main(["reconstruct", str(cap), "--out", str(tmp_path / "a"), "--resolution", "16"]) == 0
    err.append(capsys.readouterr().err)
    assert "".join(err).count(progress.COMPILE_NOTICE) == 1
    monkeypatch.setattr(pipeline.Reconstructor, "warmup", real)
    monkeypatch.setattr(cli, "COMPILE_NOTICE_S", 30.0)
    assert main(["reconstruct", str(cap), "--out", str(tmp_path / "b"), "--resolution", "16"]) == 0
    assert progress.COMPILE_NOTICE not in capsys.readouterr().err


def test_eval_warns_when_the_results_were_carved_from_another_capture(synth_capture, tmp_path, capsys):
    """Results of one capture scored against another's truth on an identical grid gave plausible numbers
    and no word: eval now reads where reconstruct carved them from (metrics.json) and warns."""
    a = synth_capture("thin", n_cameras=6)
    b = tmp_path / "b"
    shutil.copytree(a, b)
    assert main(["reconstruct", str(a), "--out", str(tmp_path / "r"), "--resolution", "24"]) == 0
    capsys.readouterr()
    assert main(["eval", str(tmp_path / "r"), "--truth", str(a)]) == 0
    assert "carved from" not in capsys.readouterr().err
    assert main(["eval", str(tmp_path / "r"), "--truth", str(b)]) == 0
    err = capsys.readouterr().err
    assert f"warning: {tmp_path / 'r'} was carved from {a} (its metrics.json), not from {b}" in err


def test_a_photo_method_without_silhouettes_says_its_test_is_not_calibrated(synth_capture, tmp_path, capsys):
    """Without silhouettes the photo test has no rim to calibrate on and photo_threshold alone decides (on
    the Middlebury dino the default carved most of the object away, with no word): a note says so; with
    silhouettes, or for the visual hull, no such note."""
    cap = synth_capture("thin", n_cameras=4)
    run = ["reconstruct", str(cap), "--resolution", "16", "--method", "gvc"]
    assert main(run + ["--out", str(tmp_path / "a"), "--silhouettes", "none"]) == 0
    err = capsys.readouterr().err
    assert ("note: gvc without silhouettes: the photo test is not calibrated (photo_calibrate needs the hull's rim); "
            "photo_threshold 8 alone decides what is carved") in err and "no silhouettes," in err, err
    assert main(run + ["--out", str(tmp_path / "f"), "--silhouettes", "none", "--set", "consistency=ftest"]) == 0
    assert "; f_threshold 2 alone decides" in capsys.readouterr().err
    assert main(run + ["--out", str(tmp_path / "b")]) == 0
    assert "not calibrated" not in capsys.readouterr().err
