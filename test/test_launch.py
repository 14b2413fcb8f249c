"""The launch file, RViz config and installed data files (ROS's launch is not on pip: the launch logic
runs here against stand-ins for `launch`/`launch_ros` that record what would be started)."""
import dataclasses
import importlib.util
import re
import sys
import types
from pathlib import Path

import pytest
import yaml

from voxel_carving_ros.params import CarverParams

ROOT = Path(__file__).resolve().parents[1]


def setup_kwargs() -> dict:
    """setup.py's keyword arguments (setuptools.setup replaced by a recorder)."""
    import setuptools

    seen = {}
    real = setuptools.setup
    setuptools.setup = lambda **kw: seen.update(kw)
    try:
        code = compile((ROOT / "setup.py").read_text(), str(ROOT / "setup.py"), "exec")
        cwd = Path.cwd()
        import os
        os.chdir(ROOT)  # setup.py globs relative to the package root
        try:
            exec(code, {"__name__": "setup"})
        finally:
            os.chdir(cwd)
    finally:
        setuptools.setup = real
    return seen


class Recorder:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


@pytest.fixture
def launch_module(monkeypatch):
    """carver.launch.py imported with stand-in launch modules."""
    mods = {name: types.ModuleType(name) for name in
            ("launch", "launch.actions", "launch.substitutions", "launch_ros", "launch_ros.actions")}
    mods["launch"].LaunchDescription = Recorder
    mods["launch.actions"].DeclareLaunchArgument = Recorder
    mods["launch.actions"].OpaqueFunction = Recorder
    mods["launch.substitutions"].LaunchConfiguration = Recorder
    mods["launch_ros.actions"].Node = Recorder
    for name, m in mods.items():
        monkeypatch.setitem(sys.modules, name, m)
    spec = importlib.util.spec_from_file_location("carver_launch", ROOT / "launch" / "carver.launch.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def silhouette_node_parameters() -> set:
    src = (ROOT / "voxel_carving_ros" / "ros" / "silhouette_node.py").read_text()
    return set(re.findall(r'declare_parameter\("(\w+)"', src))


def test_launch_starts_only_executables_and_parameters_that_exist(launch_module, tmp_path):
    rig = tmp_path / "rig.yaml"
    rig.write_text("frame_id: studio\ncameras: []\n")
    ld = launch_module.generate_launch_description()
    declared = [a.args[0] for a in ld.args[0] if isinstance(a, Recorder) and a.args]
    assert declared == list(launch_module.ARGUMENTS)
    nodes = launch_module.nodes(str(rig), "", "cam0, cam1", "bg", "true", share="/opt/share/voxel_carving_ros")
    scripts = {e.split("=")[0].strip() for e in setup_kwargs()["entry_points"]["console_scripts"]}
    ours = [n for n in nodes if n.kwargs["package"] == "voxel_carving_ros"]
    assert [n.kwargs["executable"] for n in ours] == ["carver_node", "silhouette_node", "silhouette_node"]
    assert {n.kwargs["executable"] for n in ours} <= scripts
    known = {f.name for f in dataclasses.fields(CarverParams)} | silhouette_node_parameters()
    assert {"camera", "colour_scale"} <= silhouette_node_parameters()
    for n in ours:
        for p in n.kwargs["parameters"]:
            if isinstance(p, dict):
                assert set(p) <= known, set(p) - known
    carver = ours[0].kwargs["parameters"]
    assert carver[0] == "/opt/share/voxel_carving_ros/config/carver.yaml"  # the installed params file
    assert carver[1] == {"rig_file": str(rig), "silhouettes": "mask_topic"}  # masks from the silhouette nodes
    assert [n.kwargs["parameters"][0]["camera"] for n in ours[1:]] == ["cam0", "cam1"]
    rviz = [n for n in nodes if n.kwargs["package"] == "rviz2"][0]
    assert rviz.kwargs["arguments"] == ["-d", "/opt/share/voxel_carving_ros/rviz/carver.rviz", "-f", "studio"]
    # without silhouette nodes or RViz: the carver alone, on the rig's own silhouettes setting
    alone = launch_module.nodes(str(rig), "my.yaml", "", "", "false", share="/s")
    assert len(alone) == 1 and alone[0].kwargs["parameters"] == ["my.yaml", {"rig_file": str(rig)}]
    with pytest.raises(RuntimeError, match="rig_file"):
        launch_module.nodes("", "", "", "", "false", share="/s")


def test_rviz_config_shows_our_topics_in_colour():
    cfg = yaml.safe_load((ROOT / "rviz" / "carver.rviz").read_text())
    displays = {d["Class"]: d for d in cfg["Visualization Manager"]["Displays"]}
    cloud = displays["rviz_default_plugins/PointCloud2"]
    assert cloud["Topic"]["Value"] == "/voxel_carver/occupancy" and cloud["Color Transformer"] == "RGB8"
    markers = displays["rviz_default_plugins/MarkerArray"]
    assert markers["Topic"]["Value"] == "/voxel_carver/markers"
    assert set(markers["Namespaces"]) == {"voxels", "volume"}  # the namespaces marker_bytes publishes
    src = (ROOT / "voxel_carving_ros" / "ros" / "carver_node.py").read_text()
    assert '"~/occupancy"' in src and '"~/markers"' in src and '"voxels"' in src and '"volume"' in src


def test_launch_rviz_and_config_files_are_installed():
    files = {dest: srcs for dest, srcs in setup_kwargs()["data_files"]}
    share = "share/voxel_carving_ros"
    assert "launch/carver.launch.py" in files[f"{share}/launch"]
    assert "rviz/carver.rviz" in files[f"{share}/rviz"]
    assert "config/carver.yaml" in files[f"{share}/config"]
    for srcs in files.values():
        assert all((ROOT / s).is_file() for s in srcs)
