"""User errors of the command line: each one line on stderr (`voxel-carving CMD: error: ...`, exit 2) that
names the input and what was expected, with nothing written; no traceback, no decoder noise, no lost data."""
import json
import shutil
import subprocess
import sys
import types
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
    # small, so that today's code (which took these) would not render for long
    (["synth", "moving", "{out}", "--seed", "-5", "--size", "16x12", "--frames", "1", "--resolution", "8"], "--seed"),
    (["synth", "moving", "{out}", "--noise", "nan", "--size", "16x12", "--frames", "1", "--resolution", "8"],
     "--noise"),
    (["synth", "moving", "{out}", "--noise", "-1", "--size", "16x12", "--frames", "1", "--resolution", "8"], "--noise"),
    (["synth", "moving", "{out}", "--cameras", "70", "--size", "16x12", "--frames", "1", "--resolution", "8"],
     "from 1 to 63"),
    (["preview", "nowhere.npz", "-o", "{out}.png", "--views", "100000"], "from 1 to 64"),
    (["import-middlebury", "nowhere", "{out}", "--pad", "1e9"], "--pad"),
    (["import-middlebury", "nowhere", "{out}", "--pad", "nan"], "--pad"),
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
        code, printed, err = run(capfd, ["eval", rec, "--truth", cap, "--json", tmp_path / "m.json", "--overwrite"])
        assert code == 0 and "outside" in printed
        shares = [r["truth_outside"] for r in json.loads((tmp_path / "m.json").read_text())["frames"]]
        assert (max(shares) > 0.01) == outside and ("outside the reconstructed box" in err) == outside, err


def test_eval_scores_no_frame_whose_truth_lies_all_outside_the_box(capfd, synth_capture, tmp_path):
    """A box that holds none of the truth: an empty result against an empty truth would score 1.0; eval
    says it has nothing to score (exit 2, naming the results), and writes no scores."""
    cap = synth_capture("moving", n_cameras=3, frames=2)
    empty = tmp_path / "empty"
    assert run(capfd, ["reconstruct", cap, "--out", empty, "--resolution", "16",
                       "--bounds", "0.4", "0.4", "0.9", "0.5", "0.5", "1.0"])[0] == 0
    capfd.readouterr()
    code, printed, err = run(capfd, ["eval", empty, "--truth", cap, "--json", tmp_path / "m.json"])
    assert code == 2 and "1.0000" not in printed, (printed, err)
    assert "not scored" in err and f"{empty}: the truth of every frame lies outside the reconstructed box" in err
    assert not (tmp_path / "m.json").exists()


def test_preview_of_an_empty_result_says_so(capfd, tmp_path):
    """An empty result previews as an empty box: written (it is what was carved), with a warning that
    names the file rather than a silent blank image."""
    grid = VoxelGrid.auto([0, 0, 0], [1, 1, 1], 8)
    save_result(tmp_path / "000000", np.zeros(grid.shape, np.uint8), grid, None)
    code, printed, err = run(capfd, ["preview", tmp_path / "000000.npz", "-o", tmp_path / "p.png"])
    assert code == 0 and (tmp_path / "p.png").is_file() and "wrote" in printed
    assert f"{tmp_path / '000000.npz'}: 0 occupied voxels" in err


def test_frames_by_name_index_or_slice():
    """--frames: a frame's name selects it; a leading-zero number that names no frame is refused (it is
    not the index it would parse as); indices and slices as in Python."""
    from voxel_carving_ros.capture import CaptureError, select_frames

    frames = ["000000", "000001", "000002", "000004", "000005"]  # frame 000003 is missing
    assert select_frames(frames, "000004") == ["000004"]
    assert select_frames(frames, "3") == ["000004"] and select_frames(frames, "-1") == ["000005"]
    assert select_frames(frames, "1:3") == ["000001", "000002"] and select_frames(frames, "-2:") == frames[-2:]
    assert select_frames(frames, "0") == ["000000"]
    with pytest.raises(CaptureError, match="--frames 000003: no frame named '000003'"):
        select_frames(frames, "000003")
    with pytest.raises(CaptureError, match="--frames x"):
        select_frames(frames, "x")


def test_reconstruct_says_which_set_parameters_only_the_node_reads(capfd, synth_capture, tmp_path):
    """--set workers=2 or sync_slop on reconstruct changes nothing there: one note names them."""
    cap = synth_capture("moving", n_cameras=3, frames=1)
    code, _, err = run(capfd, ["reconstruct", cap, "--out", tmp_path / "r", "--resolution", "16", "--set", "workers=2",
                               "--set", "sync_slop=0.01", "--set", "photo_threshold=9"])
    assert code == 0, err
    assert "note: --set sync_slop, workers: the live node's, not used by reconstruct" in err
    code, _, err = run(capfd, ["reconstruct", cap, "--out", tmp_path / "r2", "--resolution", "16"])
    assert code == 0 and "not used by reconstruct" not in err


def test_voxel_size_and_resolution_together_are_refused(capfd, synth_capture, tmp_path):
    """--voxel-size with --resolution: resolution counts only when voxel_size is 0, so one would be
    ignored without a word; refused in one line naming both."""
    cap = synth_capture("moving", n_cameras=3, frames=1)
    one_error(capfd, ["reconstruct", cap, "--out", tmp_path / "r", "--voxel-size", "0.05", "--resolution", "32"],
              "voxel_size 0.05 and resolution 32 both given", "give one of them")
    one_error(capfd, ["reconstruct", cap, "--out", tmp_path / "r", "--set", "voxel_size=0.05", "--set",
                      "resolution=32"], "both given")
    assert not (tmp_path / "r").exists()


def test_two_set_values_for_one_parameter_are_refused(capfd, synth_capture, tmp_path):
    """--set resolution=16 --set resolution=24: which one was meant is not ours to guess (the same value
    twice is fine)."""
    cap = synth_capture("moving", n_cameras=3, frames=1)
    one_error(capfd, ["reconstruct", cap, "--out", tmp_path / "r", "--set", "resolution=16", "--set",
                      "resolution=24"], "--set resolution=16 and --set resolution=24 disagree: give resolution once")
    assert run(capfd, ["reconstruct", cap, "--out", tmp_path / "r", "--set", "resolution=16", "--set",
                       "resolution=16"])[0] == 0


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


def test_synth_writes_a_folder_of_its_own(capfd, tmp_path):
    """synth refuses a non-empty OUT without --overwrite; with it, an earlier synth's files are replaced
    (no stale frames of the other scene), and a folder holding anything else is refused, left as it was."""
    out = tmp_path / "cap"
    small = ["--cameras", "2", "--size", "32x24", "--resolution", "8", "--noise", "0"]
    assert run(capfd, ["synth", "moving", out, "--frames", "3"] + small)[0] == 0
    frames = lambda: sorted(p.name for p in (out / "images" / "cam0").iterdir())  # noqa: E731
    assert frames() == ["000000.png", "000001.png", "000002.png"]
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    one_error(capfd, ["synth", "bowl", out, "--frames", "1"] + small, str(out), "not empty", "--overwrite")
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert run(capfd, ["synth", "bowl", out, "--frames", "1", "--overwrite"] + small)[0] == 0
    assert frames() == ["000000.png"] and sorted(p.name for p in (out / "truth").iterdir()) == ["000000.npz"]
    (out / "images" / "notes.txt").write_text("mine")
    one_error(capfd, ["synth", "moving", out, "--frames", "1", "--overwrite"] + small, "images/notes.txt",
              "not written by this command")
    assert (out / "images" / "notes.txt").read_text() == "mine" and frames() == ["000000.png"]
    assert not [p for p in tmp_path.iterdir() if ".partial" in p.name]


def test_synth_budgets_the_memory_its_truth_needs(capfd, monkeypatch, tmp_path):
    """The truth (visual_hull_reference) peaks at about 140 bytes a voxel, measured here; synth refuses a
    --resolution whose truth would not fit, where the grid's 16 bytes/voxel check lets it through."""
    import tracemalloc

    from voxel_carving_ros.carving.visual_hull import visual_hull_reference
    from voxel_carving_ros.synth import SCENES, TRUTH_BYTES_PER_VOXEL, render, rig_for

    sc = SCENES["moving"]
    grid = VoxelGrid.auto(*sc.volume, resolution=40)
    rig = rig_for(sc.volume, 4, 64, 48, "ring")
    masks = [render(sc.prims_at(0, 2), c)[1] for c in rig.cameras]
    tracemalloc.start()
    try:
        visual_hull_reference(rig.projections(), masks, grid, "carve")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert 120 * grid.size < peak <= TRUTH_BYTES_PER_VOXEL * grid.size, peak / grid.size
    # memory for the images and for the grid's 16 bytes/voxel, not for the truth
    free = 64 * 48 * (synth_module.BYTES_PER_PIXEL + 4) + 60 * grid.size
    monkeypatch.setattr(synth_module, "available_memory", lambda: free)
    monkeypatch.setattr(grid_module, "available_memory", lambda: free)
    out = tmp_path / "cap"
    one_error(capfd, ["synth", "moving", out, "--cameras", "4", "--size", "64x48", "--frames", "1",
                      "--resolution", "40"], "--resolution: 40", f"{TRUTH_BYTES_PER_VOXEL} bytes each",
              "memory available")
    assert not out.exists()


@pytest.fixture
def own_capture(synth_capture, tmp_path):
    """A copy of a small capture (a test that writes into it must not damage the shared one)."""
    dst = tmp_path / "cap"
    shutil.copytree(synth_capture("moving", n_cameras=3, frames=2), dst)
    return dst


def _files(folder: Path) -> dict:
    return {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_outputs_never_go_into_an_input(capfd, own_capture, tmp_path):
    """An output inside an input folder is refused like the input itself, --overwrite or not: reconstruct
    into the capture's truth/, preview over its image, eval --json over a truth file."""
    cap = own_capture
    before = _files(cap)
    one_error(capfd, ["reconstruct", cap, "--out", cap / "truth", "--resolution", "16", "--overwrite"],
              str(cap / "truth"), "inside the input folder")
    one_error(capfd, ["reconstruct", cap, "--out", cap / "results", "--resolution", "16"], "inside the input folder")
    rec = tmp_path / "rec"
    assert run(capfd, ["reconstruct", cap, "--out", rec, "--resolution", "16"])[0] == 0
    image = cap / "images" / "cam0" / "000000.png"
    one_error(capfd, ["preview", rec / "000000.npz", "-o", image, "--capture", cap, "--overwrite"],
              str(image), "inside the input folder")
    for target in (cap / "truth" / "000000.npz", rec / "000000.npz", rec / "eval.json"):
        one_error(capfd, ["eval", rec, "--truth", cap, "--json", target, "--overwrite"], str(target), "inside")
    one_error(capfd, ["eval", rec, "--truth", cap, "--plot", cap / "truth" / "plot.png"], "inside")
    assert _files(cap) == before and not (cap / "results").exists()


def test_preview_and_eval_keep_an_existing_file_unless_overwrite(capfd, own_capture, tmp_path):
    cap, rec = own_capture, tmp_path / "rec"
    assert run(capfd, ["reconstruct", cap, "--out", rec, "--resolution", "16"])[0] == 0
    png, js = tmp_path / "p.png", tmp_path / "m.json"
    png.write_bytes(b"keep me")
    js.write_text("keep me")
    one_error(capfd, ["preview", rec / "000000.npz", "-o", png], str(png), "exists", "--overwrite")
    one_error(capfd, ["eval", rec, "--truth", cap, "--json", js], str(js), "exists", "--overwrite")
    assert png.read_bytes() == b"keep me" and js.read_text() == "keep me"
    assert run(capfd, ["preview", rec / "000000.npz", "-o", png, "--overwrite"])[0] == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert run(capfd, ["eval", rec, "--truth", cap, "--json", js, "--overwrite"])[0] == 0
    assert json.loads(js.read_text())["mean"]["iou"] > 0.5
    assert not [p for p in tmp_path.iterdir() if ".partial" in p.name]


def test_rig_file_errors_are_one_line(capfd, own_capture, tmp_path):
    """A binary rig.yaml (UnicodeDecodeError) and a YAML syntax error (PyYAML's four lines) give one line
    naming the file, and for YAML the line:column and the problem."""
    cap = own_capture
    rig = cap / "rig.yaml"
    rig.write_bytes((cap / "images" / "cam0" / "000000.png").read_bytes())
    one_error(capfd, ["reconstruct", cap, "--out", tmp_path / "o"], str(rig), "not a text file", "YAML rig file")
    rig.write_text("frame_id: world\ncameras:\n  - name: cam0\n    K: [1, 2\n")
    one_error(capfd, ["reconstruct", cap, "--out", tmp_path / "o"], f"{rig}:5:1: not valid YAML: expected ','")
    assert not (tmp_path / "o").exists()


def test_reconstruct_warns_once_per_degenerate_cause(tmp_path, capsys):
    """A camera whose masks are all background in every frame: one warning naming it, not one a frame."""
    import cv2

    from voxel_carving_ros.synth import synthesize

    cap = synthesize("moving", tmp_path / "cap", n_cameras=4, frames=3, size=(80, 60), resolution=16)
    for f in (cap / "masks" / "cam1").iterdir():
        cv2.imwrite(str(f), np.zeros((60, 80), np.uint8))
    assert main(["reconstruct", str(cap), "--out", str(tmp_path / "o"), "--resolution", "16"]) == 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("warning:")]
    assert [ln.split(": ", 2)[2][:40] for ln in lines] == ["camera 'cam1': empty silhouette while 3 ",
                                                           "no voxel occupied although the cameras s"]
    assert lines[0].startswith("warning: frame 000000: ")


def test_a_failed_overwrite_leaves_the_earlier_results(tmp_path, capsys):
    """--overwrite replaces an earlier run's results only when the new run succeeds: an import from a
    missing source, or a reconstruct that fails on a frame, leaves them as they were."""
    import cv2

    from voxel_carving_ros.synth import synthesize

    cap = synthesize("moving", tmp_path / "cap", n_cameras=3, frames=2, size=(64, 48), resolution=16)
    out = tmp_path / "rec"
    assert main(["reconstruct", str(cap), "--out", str(out), "--resolution", "12"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    cv2.imwrite(str(cap / "images" / "cam1" / "000001.png"), np.zeros((10, 10, 3), np.uint8))  # a bad frame
    assert main(["reconstruct", str(cap), "--out", str(out), "--resolution", "16", "--overwrite"]) == 2
    assert "image is 10x10" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    imported = tmp_path / "imp"
    (imported / "images" / "c0").mkdir(parents=True)
    (imported / "rig.yaml").write_text("cameras: []\n")
    (imported / "images" / "c0" / "0000.png").write_bytes(b"x")
    assert main(["import-middlebury", str(tmp_path / "nowhere"), str(imported), "--overwrite"]) == 2
    assert (imported / "rig.yaml").read_text() == "cameras: []\n" and (imported / "images" / "c0" / "0000.png").exists()


def test_sigterm_during_reconstruct_leaves_nothing_behind(synth_capture, tmp_path, terminate_while_writing):
    """`kill` (SIGTERM) while reconstruct runs: exit 143 with one line, and neither the output nor its
    temporary beside it is left (as after Ctrl-C)."""
    import signal

    cap = synth_capture("moving", n_cameras=4, frames=6)
    out = tmp_path / "rec"
    rc, err = terminate_while_writing(["reconstruct", str(cap), "--out", str(out), "--resolution", "320",
                                       "--no-dynamic"], ".rec.partial-*", tmp_path)
    assert rc == 128 + signal.SIGTERM, err
    assert err.strip().splitlines()[-1] == "voxel-carving reconstruct: terminated" and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob(".rec.partial-*"))


def test_a_sigterm_whose_exception_python_swallowed_still_ends_the_run(own_capture, tmp_path, capfd, monkeypatch):
    """A SIGTERM that lands inside a weakref callback or a destructor: Python prints "Exception ignored
    in ..." and the command carried on, wrote its output and exited 0 (seen in CI). The handler's flag
    stops the output from replacing its target, and the command exits 143."""
    import signal

    from voxel_carving_ros import cli
    from voxel_carving_ros.pipeline import Reconstructor

    real = Reconstructor.reconstruct

    def swallowed(self, *a, **k):
        try:
            cli._on_sigterm(signal.SIGTERM, None)
        except cli.Terminated as e:  # as the caller of a weakref callback does: reported, not raised
            sys.unraisablehook(types.SimpleNamespace(exc_type=type(e), exc_value=e, exc_traceback=e.__traceback__,
                                                     err_msg="Exception ignored in", object=None))
        return real(self, *a, **k)

    monkeypatch.setattr(Reconstructor, "reconstruct", swallowed)
    out = tmp_path / "rec"
    code, _, err = run(capfd, ["reconstruct", own_capture, "--out", out, "--resolution", "16"])
    assert code == 128 + signal.SIGTERM, err
    assert err.strip().splitlines()[-1] == "voxel-carving reconstruct: terminated" and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob(".rec.partial-*"))
    monkeypatch.setattr(Reconstructor, "reconstruct", real)
    assert run(capfd, ["reconstruct", own_capture, "--out", out, "--resolution", "16"])[0] == 0  # the next run


def test_outputs_committed_together_take_a_signal_only_once_all_are_in_place(tmp_path):
    """committed_together (demo's OUT.mcap and OUT/): a Ctrl-C after `commit` waits until every output
    has replaced its target, then raises; one before `commit` leaves every earlier output as it was."""
    import os
    import signal

    from voxel_carving_ros.outputs import committed_together, output_path

    def write(text, signal_after_commit: bool):
        handler = signal.getsignal(signal.SIGINT)
        with pytest.raises(KeyboardInterrupt):
            with committed_together() as commit, output_path(tmp_path / "a.txt", overwrite=True) as a, \
                    output_path(tmp_path / "b", overwrite=True, ours=("*.txt",)) as b:
                a.write_text(text)
                b.mkdir()
                (b / "x.txt").write_text(text)
                if signal_after_commit:
                    commit()
                os.kill(os.getpid(), signal.SIGINT)  # after commit: as if it came between the two renames
                assert signal_after_commit and not (tmp_path / "a.txt").exists()  # held, not yet raised
        assert signal.getsignal(signal.SIGINT) is handler

    write("first", signal_after_commit=True)
    assert (tmp_path / "a.txt").read_text() == "first" and (tmp_path / "b" / "x.txt").read_text() == "first"
    write("second", signal_after_commit=False)
    assert (tmp_path / "a.txt").read_text() == "first" and (tmp_path / "b" / "x.txt").read_text() == "first"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a.txt", "b", "x.txt"]


def test_what_a_killed_run_left_is_removed_by_the_next(own_capture, tmp_path, capfd):
    """A run killed outright (SIGKILL) leaves its temporary `.<out>.partial-<pid>`; the next run of a
    command writing that output removes it once its process is gone, and leaves a live one's alone."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".rec.partial-{dead.pid}"
    live = tmp_path / ".rec.partial-1"  # pid 1 runs as long as the machine does
    for d in (stale, live):
        d.mkdir()
        (d / "a.npz").write_bytes(b"half")
    code, _, err = run(capfd, ["reconstruct", own_capture, "--out", tmp_path / "rec", "--resolution", "16"])
    assert code == 0, err
    assert not stale.exists() and live.exists() and (tmp_path / "rec").is_dir()


def test_an_output_that_cannot_be_created_names_the_output(own_capture, capfd):
    """The output's folder refuses new entries (Linux's /proc, even to root): one line naming the
    output, not the temporary beside it."""
    if not Path("/proc/self").exists():
        pytest.skip("needs Linux's /proc")
    out = Path("/proc/voxel_carving_no_such_output")
    code, _, err = run(capfd, ["reconstruct", own_capture, "--out", out, "--resolution", "16"])
    want = f"voxel-carving reconstruct: error: {out}: cannot be written"
    assert code == 2 and err.strip().splitlines()[-1].startswith(want), err
    assert "partial" not in err


def test_a_volume_no_camera_sees_is_refused_before_the_run(own_capture, tmp_path, capfd):
    """--bounds far from every camera's view would carve nothing in every frame: exit 2 in one line
    naming the volume and the flag, nothing written."""
    out = tmp_path / "rec"
    code, _, err = run(capfd, ["reconstruct", own_capture, "--out", out, "--bounds", "10", "10", "10", "11", "11",
                               "11", "--resolution", "16"])
    lines = err.strip().splitlines()
    assert code == 2 and lines[-1].startswith("voxel-carving reconstruct: error: the working volume [10.0, 10.0, "
                                              "10.0] .. [11.0, 11.0, 11.0] lies outside every camera's view")
    assert "--bounds" in lines[-1] and not out.exists()


def test_a_volume_a_camera_does_not_image_is_refused_under_carve(own_capture, tmp_path, capfd):
    """One camera turned away from the volume carves all of it under outside: carve, so every frame
    would come out empty: exit 2 in one line naming the camera and the way out; with outside: keep, or
    two votes needed to carve, the run goes ahead."""
    from voxel_carving_ros.rig import Rig

    rig = Rig.load(own_capture / "rig.yaml")
    cam = rig.cameras[0]
    cam.R = np.diag([-1.0, 1.0, -1.0]) @ cam.R
    cam.t = np.diag([-1.0, 1.0, -1.0]) @ cam.t
    rig.save(own_capture / "rig.yaml")
    out = tmp_path / "rec"
    code, _, err = run(capfd, ["reconstruct", own_capture, "--out", out, "--resolution", "16"])
    last = err.strip().splitlines()[-1]
    assert code == 2 and f"camera(s) '{cam.name}'" in last and "every frame would be empty" in last, err
    assert "--outside keep" in last and not out.exists()
    for more in (["--outside", "keep"], ["--set", "carve_votes=2"]):
        code, _, err = run(capfd, ["reconstruct", own_capture, "--out", tmp_path / more[-1], "--resolution", "16",
                                   *more])
        assert code == 0, err


def test_an_output_under_a_file_names_the_file_in_the_way(own_capture, tmp_path, capfd):
    """An output whose folder would have to go through a file (`-o bag.mcap/out.mcap`): one line naming
    the output and the file in the way, not the OS's 'File exists'; the file is untouched."""
    blocker = tmp_path / "cap1.mcap"
    blocker.write_bytes(b"a bag")
    out = blocker / "sub" / "rec"
    code, _, err = run(capfd, ["reconstruct", own_capture, "--out", out, "--resolution", "16"])
    want = f"voxel-carving reconstruct: error: {out}: cannot be created: {blocker} is a file, not a folder"
    assert code == 2 and err.strip().splitlines()[-1] == want, err
    assert blocker.read_bytes() == b"a bag"


def test_an_output_folder_that_cannot_be_made_leaves_none_of_its_parents(own_capture, tmp_path, capfd):
    """A folder deep in the output path cannot be made (a name longer than the file system allows): one
    line naming the output, and the folders made above it before it failed are taken away again."""
    out = tmp_path / "new" / ("x" * 300) / "rec"
    code, _, err = run(capfd, ["reconstruct", own_capture, "--out", out, "--resolution", "16"])
    last = err.strip().splitlines()[-1]
    assert code == 2 and last.startswith(f"voxel-carving reconstruct: error: {out}: its folder") and "cannot be" in last
    assert not (tmp_path / "new").exists()


def test_an_output_whose_writer_fails_leaves_none_of_the_folders_made_for_it(tmp_path):
    """output_path makes the missing folders of the output; when the writer then fails, it takes them
    away again (while empty) with its temporary, and keeps folders that were there before."""
    from voxel_carving_ros.outputs import output_path

    (tmp_path / "there").mkdir()
    out = tmp_path / "there" / "a" / "b" / "out.ply"
    with pytest.raises(RuntimeError, match="writer failed"):
        with output_path(out) as tmp:
            tmp.write_bytes(b"half a file")
            raise RuntimeError("writer failed")
    assert list(tmp_path.iterdir()) == [tmp_path / "there"] and list((tmp_path / "there").iterdir()) == []
    with output_path(out) as tmp:  # and on success they stay, with the output
        tmp.write_bytes(b"a file")
    assert out.read_bytes() == b"a file"


def test_set_rig_file_is_refused_not_ignored(capfd, synth_capture, tmp_path):
    """reconstruct takes the capture's rig.yaml: `--set rig_file=...` (the node's parameter) is refused
    by name, not ignored."""
    cap = synth_capture("moving", n_cameras=3, frames=1)
    one_error(capfd, ["reconstruct", str(cap), "--out", str(tmp_path / "o"), "--set", "rig_file=other.yaml"],
              "--set rig_file", "this command takes the rig from the capture's rig.yaml")
    assert not (tmp_path / "o").exists()
    # demo has no --rig: it is not offered (it was)
    err = one_error(capfd, ["demo", "--set", "rig_file=other.yaml"], "this command takes the rig from the bag's "
                    "rig.yaml attachment")
    assert "--rig" not in err, err


def test_bounds_are_named_as_given(capfd, synth_capture, tmp_path):
    """--bounds with a minimum above its maximum: named as given, not as volume_min/volume_max (the
    parameters it sets, which the user never typed)."""
    cap = synth_capture("moving", n_cameras=3, frames=1)
    argv = ["reconstruct", str(cap), "--out", str(tmp_path / "o"), "--bounds", "0", "1", "0", "1", "0", "1"]
    err = one_error(capfd, argv, "--bounds 0 1 0 1 0 1: expected XMIN YMIN ZMIN XMAX YMAX ZMAX, each minimum below "
                    "its maximum (not so along y)")
    assert "volume_min" not in err, err


def test_a_file_that_is_not_a_result_and_a_missing_truth_are_named(capfd, result, tmp_path):
    """preview of a rig file or a .npy, and eval against a capture without truth/: one line each that
    says what the file is not, or what is missing."""
    cap, path = result
    one_error(capfd, ["preview", str(cap / "rig.yaml"), "-o", str(tmp_path / "a.png")], "rig.yaml: not an npz archive",
              "expected a result")
    np.save(tmp_path / "one.npy", np.zeros(3))
    one_error(capfd, ["preview", str(tmp_path / "one.npy"), "-o", str(tmp_path / "b.png")], "a .npy array")
    one_error(capfd, ["eval", str(path.parent), "--truth", str(tmp_path / "nowhere")], "nowhere/truth: not found")
