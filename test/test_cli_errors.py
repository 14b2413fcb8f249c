"""User errors of the command line: each one line on stderr (`voxel-carving CMD: error: ...`, exit 2) that
names the input and what was expected, with nothing written; no traceback, no decoder noise, no lost data."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import voxel_carving_ros.grid as grid_module
import voxel_carving_ros.synth as synth_module
from voxel_carving_ros.cli import main
from voxel_carving_ros.export import save_result
from voxel_carving_ros.grid import BYTES_PER_VOXEL, GridError, VoxelGrid, available_memory
from voxel_carving_ros.metrics import outside_share

REPO = Path(__file__).resolve().parents[1]


def run(capfd, argv):
    """Exit code, stdout and stderr (file descriptors too: what OpenCV prints) of the CLI."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:  # argparse's usage errors
        code = e.code
    out, err = capfd.readouterr()
    return code, out, err


def one_error(capfd, argv, *fragments) -> str:
    code, _, err = run(capfd, argv)
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("voxel-carving ") and ": error: " in err, err
    assert "Traceback" not in err and "[ERROR" not in err and "libpng" not in err, err
    for f in fragments:
        assert f in err, (f, err)
    return err


@pytest.fixture
def result(synth_capture, tmp_path):
    """A capture with two frames and a small <frame>.npz result of its first one."""
    cap = synth_capture("moving", n_cameras=3, frames=2)
    grid = VoxelGrid.auto([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0], 8)
    occ = np.zeros(grid.shape, np.uint8)
    occ[3:5, 3:5, 2:6] = 1
    path = tmp_path / "000000.npz"
    save_result(path, occ, grid, None)
    return cap, path


@pytest.mark.parametrize("argv, option", [
    (["synth", "moving", "{out}", "--frames", "0"], "--frames"),
    (["synth", "moving", "{out}", "--resolution", "0"], "--resolution"),
    (["synth", "moving", "{out}", "--cameras", "-1"], "--cameras"),
    (["synth", "moving", "{out}", "--size", "160by120"], "--size"),
    (["synth", "moving", "{out}", "--size", "40000x30000"], "--size"),
    (["reconstruct", "nowhere", "--out", "{out}", "--resolution", "0"], "--resolution"),
    (["preview", "nowhere.npz", "-o", "{out}.png", "--views", "0"], "--views"),
    (["preview", "nowhere.npz", "-o", "{out}"], "--out"),
    (["import-middlebury", "nowhere", "{out}", "--threshold", "2"], "--threshold"),
])
def test_option_values_are_checked(capfd, tmp_path, argv, option):
    one_error(capfd, [a.replace("{out}", str(tmp_path / "written")) for a in argv], option, "expected")
    assert list(tmp_path.iterdir()) == []


def test_preview_unknown_camera_names_the_known_ones(capfd, result, tmp_path):
    cap, res = result
    out = tmp_path / "p.png"
    one_error(capfd, ["preview", res, "-o", out, "--capture", cap, "--camera", "nosuch"],
              "--camera nosuch", "cam0, cam1, cam2")
    assert not out.exists()


@pytest.mark.parametrize("damage", ["flip", "signature_only"])
def test_corrupt_png_gives_only_our_line(capfd, result, tmp_path, damage):
    """libpng ('libpng error: ...') and OpenCV ('[ERROR:0@...]') print to fd 2 before imread fails."""
    cap, res = result
    dst = tmp_path / "cap"
    shutil.copytree(cap, dst)
    png = dst / "images" / "cam0" / "000000.png"
    data = bytearray(png.read_bytes())
    if damage == "flip":
        data[len(data) // 2] ^= 0xFF
    else:
        data = data[:8]
    png.write_bytes(bytes(data))
    out = tmp_path / "p.png"
    one_error(capfd, ["preview", res, "-o", out, "--capture", dst], str(png), "expected a PNG or JPEG")
    assert not out.exists()


def test_voxel_count_cannot_overflow(capfd, synth_capture, tmp_path):
    with pytest.raises(GridError, match="= 1,000,000,000,000,000,000,000 voxels"):
        VoxelGrid.from_bounds([0, 0, 0], [1, 1, 1], 1e-7)
    out = tmp_path / "rec"
    cap = synth_capture("moving", n_cameras=3, frames=2)
    one_error(capfd, ["reconstruct", cap, "--out", out, "--voxel-size", "2e-7"], "voxel_size: 2e-07 m",
              "125,000,000,000,000,000,000 voxels")
    assert not out.exists()


def test_grid_must_fit_in_memory(capfd, monkeypatch, synth_capture, tmp_path):
    assert available_memory() is None or available_memory() > 0
    cap = synth_capture("moving", n_cameras=3, frames=2)  # made before memory is short
    monkeypatch.setattr(grid_module, "available_memory", lambda: 2**20)
    need = 64**3 * BYTES_PER_VOXEL
    with pytest.raises(GridError, match="resolution: 64 .* more than the .* of memory available"):
        VoxelGrid.auto([0, 0, 0], [1, 1, 1], 64)
    assert VoxelGrid.auto([0, 0, 0], [1, 1, 1], 16).size * BYTES_PER_VOXEL < 2**20 < need
    out = tmp_path / "rec"
    one_error(capfd, ["reconstruct", cap, "--out", out, "--resolution", "64"], "resolution: 64", "memory available")
    assert not out.exists()
    monkeypatch.setattr(grid_module, "available_memory", lambda: None)  # no /proc/meminfo: no check
    assert VoxelGrid.auto([0, 0, 0], [1, 1, 1], 64).shape == (64, 64, 64)


def test_synth_images_must_fit_in_memory(capfd, monkeypatch, tmp_path):
    monkeypatch.setattr(synth_module, "available_memory", lambda: 2**20)
    out = tmp_path / "cap"
    one_error(capfd, ["synth", "moving", out, "--size", "320x240", "--frames", "1"], "--size: 320x240",
              "memory available")
    assert not out.exists()


@pytest.mark.parametrize("command", ["params | head -1", "params --yaml | true", "info bags/sample.mcap | true"])
def test_closed_stdout_is_quiet(command):
    if "sample.mcap" in command and not (REPO / "bags" / "sample.mcap").is_file():
        pytest.skip("no bags/sample.mcap")
    r = subprocess.run(f"{sys.executable} -m voxel_carving_ros.cli {command}; exit ${{PIPESTATUS[0]}}", shell=True,
                       executable="/bin/bash", cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.stderr == ""
    assert r.returncode in (0, 141)
    if "head" in command:
        assert r.stdout.startswith("| parameter |")


def test_reconstruct_keeps_earlier_results_unless_overwrite(capfd, synth_capture, tmp_path):
    cap = synth_capture("moving", n_cameras=3, frames=2)
    out = tmp_path / "rec"
    out.mkdir()  # an empty folder is fine
    args = ["reconstruct", cap, "--out", out, "--resolution", "24"]
    assert run(capfd, args)[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert {"000000.npz", "000001.npz", "metrics.json"} <= set(before)
    one_error(capfd, args + ["--frames", "0:1"], str(out), "not empty", "--overwrite")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert run(capfd, args + ["--frames", "0:1", "--overwrite"])[0] == 0
    assert sorted(p.name for p in out.iterdir()) == ["000000.npz", "000000.ply", "metrics.json"]  # no stale frame
    (out / "notes.txt").write_text("mine")
    one_error(capfd, args + ["--overwrite"], "notes.txt", "not written by this command")
    assert (out / "notes.txt").read_text() == "mine" and (out / "000000.npz").is_file()
    one_error(capfd, ["reconstruct", cap, "--out", cap, "--resolution", "24", "--overwrite"], "is the input")


def test_eval_reports_truth_outside_the_box(capfd, synth_capture, tmp_path):
    cap = synth_capture("moving", n_cameras=3, frames=2)
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert run(capfd, ["reconstruct", cap, "--out", full, "--resolution", "24"])[0] == 0
    assert run(capfd, ["reconstruct", cap, "--out", cut, "--resolution", "24",
                       "--bounds", "-0.5", "-0.5", "0", "0.5", "0.5", "0.3"])[0] == 0
    capfd.readouterr()
    for rec, outside in ((full, False), (cut, True)):
        code, printed, err = run(capfd, ["eval", rec, "--truth", cap, "--json", tmp_path / "m.json"])
        assert code == 0 and "outside" in printed
        shares = [r["truth_outside"] for r in json.loads((tmp_path / "m.json").read_text())["frames"]]
        assert (max(shares) > 0.01) == outside and ("outside the reconstructed box" in err) == outside, err


def test_outside_share():
    truth = VoxelGrid.auto([0, 0, 0], [1, 1, 1], 4)
    occ = np.ones(truth.shape, np.uint8)
    assert outside_share(occ, truth, truth) == 0.0
    assert outside_share(occ, truth, VoxelGrid.auto([0, 0, 0], [1, 1, 0.5], 4)) == 0.5
    assert outside_share(np.zeros_like(occ), truth, truth) == 0.0


def test_a_bug_keeps_its_traceback_while_bad_input_is_one_line(tmp_path, monkeypatch, capsys):
    """The CLI catches only what bad input raises (InputError, which names the input, and OSError); a
    plain ValueError from inside a command is a bug and must not be reported as a user error."""
    from voxel_carving_ros import cli
    from voxel_carving_ros.errors import InputError

    def buggy(*a, **k):
        raise ValueError("operands could not be broadcast together")

    monkeypatch.setattr(cli, "Capture", buggy)
    with pytest.raises(ValueError, match="broadcast"):
        cli.main(["reconstruct", str(tmp_path), "--out", str(tmp_path / "o")])

    def bad_input(*a, **k):
        raise InputError(f"{tmp_path}/rig.yaml: camera 'cam0': K is not 3x3")

    monkeypatch.setattr(cli, "Capture", bad_input)
    assert cli.main(["reconstruct", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"voxel-carving reconstruct: error: {tmp_path}/rig.yaml: camera 'cam0': K is not 3x3"
