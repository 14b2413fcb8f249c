"""A CLI that explains itself: --version, help for every option with its default, the nodes' --help,
the README synopsis generated from the parser, import-viff and eval --plot."""
import argparse
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from voxel_carving_ros import __version__
from voxel_carving_ros.camera import look_at
from voxel_carving_ros.cli import build_parser, main
from voxel_carving_ros.params import CarverParams
from voxel_carving_ros.rig import Rig

ROOT = Path(__file__).resolve().parents[1]


def subparsers():
    ap = build_parser()
    return next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction)).choices


def test_version_is_the_package_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"voxel-carving {__version__}"
    assert f"<version>{__version__}</version>" in (ROOT / "package.xml").read_text()
    assert f'version="{__version__}"' in (ROOT / "setup.py").read_text()


def test_every_option_has_help_with_its_default():
    for name, p in subparsers().items():
        text = p.format_help()
        for a in p._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            assert a.help, (name, a.option_strings or a.dest)
            if a.option_strings and a.default not in (None, False, [], argparse.SUPPRESS):
                # the rendered help states the default (argparse folds long lines: compare without spaces)
                assert f"default:{a.default}".replace(" ", "") in re.sub(r"\s+", "", text) or \
                    "default" in a.help, (name, a.option_strings, a.default)


def test_readme_synopsis_is_the_parser(capsys):
    """README's command block is `voxel-carving synopsis`: regenerate it when an option changes."""
    assert main(["synopsis"]) == 0
    synopsis = capsys.readouterr().out.strip()
    assert synopsis.count("voxel-carving ") == len(subparsers()) - 1
    assert synopsis in (ROOT / "README.md").read_text()


@pytest.mark.parametrize("module, extra", [("carver_node", ()), ("silhouette_node", ("camera", "colour_scale"))])
def test_node_help_prints_usage_not_a_rig_error(capsys, module, extra):
    pytest.importorskip("rclpy")
    import importlib

    node = importlib.import_module(f"voxel_carving_ros.ros.{module}")
    assert node.main(["--help"]) == 0
    out = capsys.readouterr()
    assert out.out.startswith(f"usage: {module} [--ros-args") and out.err == ""
    fields = [f.name for f in CarverParams.__dataclass_fields__.values()]
    if module == "silhouette_node":  # what it reads, not the carver's 45 others (a reviewer: "method" there)
        from voxel_carving_ros.ros.silhouette_node import READS

        assert set(READS) <= set(fields), set(READS) - set(fields)
        for name in set(fields) - set(READS):
            assert not re.search(rf"^  {name} ", out.out, re.M), name
        fields = list(READS)
    for name in fields + list(extra):
        assert re.search(rf"^  {name} ", out.out, re.M), name


def test_import_viff_command(tmp_path, capsys):
    """A viff.xml written with OpenCV's FileStorage (viffNNN_matrix: 3x4 P of image_N) becomes a rig with
    the same projections."""
    cams = [look_at(f"c{i}", [2 * np.cos(a), 2 * np.sin(a), 0.8], [0, 0, 0.3], [0, 0, 1], 120, 90, 45)
            for i, a in enumerate(np.linspace(0, 2 * np.pi, 3, endpoint=False))]
    src = tmp_path / "src"
    src.mkdir()
    fs = cv2.FileStorage(str(src / "viff.xml"), cv2.FILE_STORAGE_WRITE)
    for i, c in enumerate(cams):
        fs.write(f"viff{i:03d}_matrix", c.P)
        img = np.zeros((90, 120, 3), np.uint8)
        cv2.circle(img, (60, 45), 20, (200, 200, 200), -1)
        cv2.imwrite(str(src / f"image_{i}.jpg"), img)
    fs.release()
    out = tmp_path / "cap"
    assert main(["import-viff", str(src), str(out), "--volume", "-1", "-1", "-1", "1", "1", "1"]) == 0
    assert "3 cameras" in capsys.readouterr().out
    rig = Rig.load(out / "rig.yaml")
    for c, cam in zip(cams, rig.cameras):
        P, Q = c.P / np.linalg.norm(c.P), cam.P / np.linalg.norm(cam.P)
        np.testing.assert_allclose(Q * np.sign(Q[2, 3] * P[2, 3]), P, atol=1e-9)
    assert main(["import-viff", str(src), str(out), "--volume", "-1", "-1", "-1", "1", "1", "1"]) == 2
    assert "exists" in capsys.readouterr().err
    (out / "notes.txt").write_text("mine")  # --overwrite replaces the import's own files, never others
    assert main(["import-viff", str(src), str(out), "--volume", "-1", "-1", "-1", "1", "1", "1", "--overwrite"]) == 2
    assert "holds notes.txt" in capsys.readouterr().err and (out / "notes.txt").read_text() == "mine"


def test_eval_plot(synth_capture, tmp_path, capsys):
    cap = synth_capture("moving", frames=2, n_cameras=4)
    out = tmp_path / "rec"
    assert main(["reconstruct", str(cap), "--out", str(out), "--resolution", "24"]) == 0
    png = tmp_path / "eval.png"
    assert main(["eval", str(out), "--truth", str(cap), "--plot", str(png)]) == 0
    img = cv2.imread(str(png))
    assert img is not None and img.shape == (420, 960, 3)
    assert (img != 255).any(axis=2).mean() > 0.02  # something was drawn
    with pytest.raises(SystemExit) as e:  # a name OpenCV cannot write: a usage error, before any work
        main(["eval", str(out), "--truth", str(cap), "--plot", str(tmp_path / "eval")])
    assert e.value.code == 2 and "--plot: expected an image file name" in capsys.readouterr().err


def test_process_says_it_falls_back_to_background_silhouettes(tmp_path, capsys):
    """The bundled bag has no mask topics: the default `masks` becomes background subtraction, and the
    command says so (one line, not a warning)."""
    pytest.importorskip("rclpy")
    assert main(["process", str(ROOT / "bags" / "sample.mcap"), "-o", str(tmp_path / "o.mcap")]) == 0
    err = capsys.readouterr().err
    assert "sample.mcap has no mask topics for the rig's cameras: silhouettes from background subtraction" in err
    assert "warning" not in err and "[INFO]" not in err


def test_process_refuses_masks_the_user_asked_for_where_the_bag_has_none(tmp_path, capsys):
    """silhouettes: masks given by the user (--set, a params file) on a bag without mask topics is
    refused, naming the bag and where it was asked, as reconstruct refuses a capture without masks; a
    later --set for another source wins."""
    pytest.importorskip("rclpy")
    bag = ROOT / "bags" / "sample.mcap"
    pfile = tmp_path / "p.yaml"
    pfile.write_text("voxel_carver:\n  ros__parameters:\n    silhouettes: masks\n")
    asks = ((["--set", "silhouettes=masks"], "--set silhouettes=masks"),
            (["--params", str(pfile)], f"--params {pfile}"))
    for extra, where in asks:
        code = main(["process", str(bag), "-o", str(tmp_path / "o.mcap")] + extra)
        err = capsys.readouterr().err
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert f"{bag}: no mask topics for the rig's cameras, and {where} asks for silhouettes: masks" in err
        assert not (tmp_path / "o.mcap").exists()
    assert main(["process", str(bag), "-o", str(tmp_path / "o.mcap"), "--params", str(pfile),
                 "--set", "silhouettes=background", "--set", "resolution=24"]) == 0


def test_node_executables_without_ros_say_what_to_install(monkeypatch, capsys):
    """`carver_node` from a core-only install (`pip install .`): one line, not a ModuleNotFoundError."""
    import importlib.util

    from voxel_carving_ros import cli

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "rclpy" else real(name, *a))
    assert cli.carver_node_main() == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("carver_node: error: carver_node needs ROS 2 (rclpy): pip install") and "\n" not in err
