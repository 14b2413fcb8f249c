"""CarverParams: one source of truth; invalid values are refused with the parameter's name."""
import dataclasses
import re

import numpy as np
import pytest

from voxel_carving_ros.params import CarverParams, ParamError


def test_defaults_valid_and_documented():
    p = CarverParams().validate()
    for f in dataclasses.fields(p):
        assert f.metadata["doc"], f.name
    assert p.silhouettes == "masks" and p.outside == "carve" and p.octree


@pytest.mark.parametrize("changes, name", [
    ({"voxel_size": -0.1}, "voxel_size"),
    ({"resolution": 0}, "resolution"),
    ({"resolution": 2.5}, "resolution"),
    ({"method": "magic"}, "method"),
    ({"outside": "ignore"}, "outside"),
    ({"silhouettes": "depth"}, "silhouettes"),
    ({"octree": 1}, "octree"),
    ({"mask_threshold": 300}, "mask_threshold"),
    ({"bg_threshold": float("nan")}, "bg_threshold"),
    ({"volume_min": [0, 0]}, "volume_min"),
    ({"volume_min": [0, 0, 0], "volume_max": [1, -1, 1]}, "volume_min"),
])
def test_rejects_named(changes, name):
    with pytest.raises(ParamError) as e:
        CarverParams().replace(**changes)
    assert str(e.value).startswith(name)


def test_yaml_plain_and_ros_params_file(tmp_path):
    plain = tmp_path / "p.yaml"
    plain.write_text("voxel_size: 0.02\noutside: keep\n")
    assert CarverParams.from_yaml(plain).outside == "keep"
    ros = tmp_path / "ros.yaml"
    ros.write_text("voxel_carver:\n  ros__parameters:\n    voxel_size: 0.03\n    rig_file: rig.yaml\n")
    assert CarverParams.from_yaml(ros).voxel_size == 0.03
    bad = tmp_path / "bad.yaml"
    bad.write_text("voxel_size: -1\n")
    with pytest.raises(ParamError, match="voxel_size"):
        CarverParams.from_yaml(bad)
    with pytest.raises(ParamError, match="unknown parameter.*voxelsize"):
        CarverParams.from_dict({"voxelsize": 1})


def test_shipped_params_file_is_valid():
    from pathlib import Path

    cfg = Path(__file__).resolve().parents[1] / "config" / "carver.yaml"
    p = CarverParams.from_yaml(cfg)
    # the volume is the rig's (a volume here would override every rig's, the sample bag's too)
    assert p.silhouettes == "background" and p.volume_min == [] and p.volume_max == []
    assert p.sync_slop == 0.0 and p.image_reliability == "auto"  # the defaults: auto slop, follow publishers


def test_params_command_lists_every_field(capsys):
    from voxel_carving_ros.cli import main

    assert main(["params"]) == 0
    table = capsys.readouterr().out
    for f in dataclasses.fields(CarverParams):
        assert f"| `{f.name}` |" in table
    assert main(["params", "--yaml"]) == 0
    import yaml

    data = yaml.safe_load(capsys.readouterr().out)
    assert CarverParams.from_dict(data["voxel_carver"]["ros__parameters"]) == CarverParams()


def test_readme_parameter_table_is_current(capsys):
    """README's table is `voxel-carving params` output: regenerate it when a parameter changes."""
    from pathlib import Path

    from voxel_carving_ros.cli import main

    assert main(["params"]) == 0
    table = capsys.readouterr().out.strip()
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert table in readme


def test_params_files_refuse_what_they_would_silently_ignore(tmp_path, capsys):
    """One loader (CLI --params, process, demo): unknown keys name the closest parameter; ROS params
    files are matched by node name as ROS does ('/**', then the node's own section, which wins);
    invalid YAML, a list or a scalar are one-line errors naming the file."""
    from voxel_carving_ros.cli import main

    def write(text):
        f = tmp_path / "p.yaml"
        f.write_text(text)
        return f

    with pytest.raises(ParamError, match=r"p\.yaml: unknown parameter\(s\) resolutoin \(did you mean resolution\?\)"):
        CarverParams.from_yaml(write("resolutoin: 64\n"))
    with pytest.raises(ParamError, match=r"unknown parameter\(s\) resolutoin \(did you mean resolution\?\)"):
        CarverParams.from_yaml(write("voxel_carver:\n  ros__parameters:\n    resolutoin: 64\n"))
    two = "/**:\n  ros__parameters:\n    resolution: 40\n    outside: keep\n" \
          "voxel_carver:\n  ros__parameters:\n    resolution: 48\n" \
          "silhouette_cam0:\n  ros__parameters:\n    camera: cam0\n"
    p = CarverParams.from_yaml(write(two))
    assert (p.resolution, p.outside) == (48, "keep")  # the node's section wins over /**
    with pytest.raises(ParamError, match=r"no section for node 'voxel_carver' or '/\*\*' \(sections: other\)"):
        CarverParams.from_yaml(write("other:\n  ros__parameters:\n    resolution: 48\n"))
    for text, what in (("resolution: [64\n", "not valid YAML"), ("- 1\n- 2\n", "got a list"),
                       ("64\n", "got a number")):
        with pytest.raises(ParamError, match=what):
            CarverParams.from_yaml(write(text))
    assert main(["params", "--yaml"]) == 0
    capsys.readouterr()
    assert main(["reconstruct", str(tmp_path), "--params", str(write("- 1\n")), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "got a list" in err[0], err


NUMBERS = ("voxel_carver:\n  ros__parameters:\n    voxel_size: 1e-2\n    sync_slop: 5E-3\n"
           "    diagnostics_period: 1.5e0\n    resolution: 64\n")


def test_numbers_read_as_ros_reads_a_params_file(tmp_path, capsys):
    """PyYAML (YAML 1.1) reads 1e-2 as a string, ROS's params file parser (rcl, as YAML 1.2) as a float:
    the loader reads plain numbers as ROS does, so one file means the same to the CLI and the node; a
    quoted '1e-2' stays a string, as it does for ROS."""
    f = tmp_path / "p.yaml"
    f.write_text(NUMBERS)
    p = CarverParams.from_yaml(f)
    assert (p.voxel_size, p.sync_slop, p.diagnostics_period, p.resolution) == (0.01, 0.005, 1.5, 64)
    assert isinstance(p.voxel_size, float) and isinstance(p.resolution, int)
    quoted = tmp_path / "q.yaml"
    quoted.write_text('voxel_size: "1e-2"\n')
    with pytest.raises(ParamError, match="voxel_size: expected a finite number, got '1e-2'"):
        CarverParams.from_yaml(quoted)
    from voxel_carving_ros.cli import _params_from, build_parser

    args = build_parser().parse_args(["reconstruct", "c", "--out", "o", "--set", "voxel_size=1e-2"])
    assert _params_from(args).voxel_size == 0.01


def test_a_bad_value_in_a_params_file_names_the_file_and_the_parameter(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("resolution: sixty\n")
    with pytest.raises(ParamError, match=rf"^{re.escape(str(f))}: resolution: expected an integer"):
        CarverParams.from_yaml(f)


@pytest.mark.parametrize("text", ["", "\n\n", "# resolution: 64\n", "null\n", "~\n", "---\n", "{}\n"])
def test_an_empty_params_file_is_refused_naming_the_file(tmp_path, capsys, text):
    """A file with no parameters in it (empty, only comments, `null`) ran with every default, silently:
    most likely the wrong file, or one not saved yet. Refused in one line naming the file and the layout."""
    from voxel_carving_ros.cli import main

    f = tmp_path / "p.yaml"
    f.write_text(text)
    with pytest.raises(ParamError, match=rf"^{re.escape(str(f))}: holds no parameters .*; expected a ROS params "
                                         rf"file `voxel_carver: {{ros__parameters: {{name: value, \.\.\.}}}}`"):
        CarverParams.from_yaml(f)
    assert main(["reconstruct", str(tmp_path), "--params", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"voxel-carving reconstruct: error: {f}: holds no parameters"), err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv, message", [
    (["--resolution", "64", "--set", "resolution=32"], "--set resolution=32 and --resolution 64 disagree"),
    (["--method", "gvc", "--set", "method=space_carving"], "--set method=space_carving and --method gvc disagree"),
    (["--no-dynamic", "--set", "dynamic=true"], "--set dynamic=True and --no-dynamic disagree"),
    (["--dense", "--set", "octree=true"], "--set octree=True and --dense disagree")])
def test_a_flag_and_set_that_disagree_are_refused(argv, message):
    """The flag used to win over --set silently: a reconstruction at 64 when 32 was asked for too."""
    from voxel_carving_ros.cli import _params_from, build_parser

    with pytest.raises(ParamError, match=re.escape(message)):
        _params_from(build_parser().parse_args(["reconstruct", "c", "--out", "o", *argv]))
    same = build_parser().parse_args(["reconstruct", "c", "--out", "o", "--resolution", "64", "--set", "resolution=64"])
    assert _params_from(same).resolution == 64  # the same value both ways is no conflict


def test_numbers_match_the_ros_parser(tmp_path):
    """The same file through rcl's own parser (a node's parameter overrides from --params-file)."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.context import Context
    from rclpy.node import Node

    f = tmp_path / "p.yaml"
    f.write_text(NUMBERS)
    ctx = Context()
    rclpy.init(context=ctx, args=["--ros-args", "--params-file", str(f)])
    try:
        node = Node("voxel_carver", context=ctx)
        ros = {k: v.value for k, v in node._parameter_overrides.items()}
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    ours = CarverParams.from_yaml(f).to_dict()
    assert ros == {k: ours[k] for k in ros} and len(ros) == 4
    assert all(type(v) is type(ours[k]) for k, v in ros.items())


def test_binary_params_file_is_one_error_naming_it(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")
    with pytest.raises(ParamError, match=r"p\.yaml: not a text file \(byte 0 is not UTF-8\)"):
        CarverParams.from_yaml(f)
    f.write_bytes(b"voxel_size: 0.1\x00\x01")  # UTF-8, but control characters: no YAML either
    with pytest.raises(ParamError, match=r"p\.yaml: not valid YAML: character #x0000"):
        CarverParams.from_yaml(f)
    f.write_text("resolution: [64\noutside: keep\n")
    with pytest.raises(ParamError, match=r"p\.yaml:2:8: not valid YAML: expected ',' or '\]'"):
        CarverParams.from_yaml(f)


def test_workers_need_independent_frame_sets():
    """Several workers carve frame sets side by side: refused where each set is carved from the one
    before (a photo method with dynamic), allowed for the visual hull or without dynamic."""
    CarverParams(workers=2).validate()
    CarverParams(workers=2, method="gvc", dynamic=False).validate()
    with pytest.raises(ParamError, match=r"workers: 2 .* method gvc with dynamic: true .* set workers: 1"):
        CarverParams(workers=2, method="gvc").validate()
    with pytest.raises(ParamError, match=r"workers: 0 is outside \[1, 16\]"):
        CarverParams(workers=0).validate()


def test_one_corner_of_the_volume_replaces_the_rigs(synth_capture):
    """volume_min or volume_max alone takes the rig's other corner; a corner beyond the other is refused
    naming both and where the other came from, not as a negative voxel size."""
    from voxel_carving_ros.capture import Capture
    from voxel_carving_ros.errors import InputError
    from voxel_carving_ros.pipeline import grid_for

    rig = Capture(synth_capture("moving", n_cameras=3, frames=1)).rig
    lo, hi = (np.asarray(v, float) for v in rig.volume)
    mid = list((lo + hi) / 2)
    grid = grid_for(rig, CarverParams(volume_min=mid, resolution=16))
    assert np.allclose(grid.min, mid) and np.all(grid.max <= hi + 1e-9) and np.all(grid.max > hi - grid.voxel_size)
    with pytest.raises(InputError, match=r"volume_min with .*'s volume: min .* must be below max"):
        grid_for(rig, CarverParams(volume_min=list(hi + 1.0)))
    with pytest.raises(InputError, match=r"volume_max with .*'s volume: min"):
        grid_for(rig, CarverParams(volume_max=list(lo - 1.0)))
