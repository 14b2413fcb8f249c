"""Launch the carver, optionally one silhouette_node per camera and RViz.

    ros2 launch voxel_carving_ros carver.launch.py rig_file:=rig.yaml
    ros2 launch voxel_carving_ros carver.launch.py rig_file:=rig.yaml params_file:=my.yaml \
        silhouette_cameras:=cam0,cam1,cam2 background_dir:=backgrounds rviz:=true

With silhouette_cameras, each named camera gets a silhouette_node (background subtraction next to
the driver) and the carver reads their masks (silhouettes: mask_topic). RViz opens with
rviz/carver.rviz, its fixed frame the rig's frame_id.
"""
import os

import yaml
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "voxel_carving_ros"
ARGUMENTS = {  # name: (default, description)
    "rig_file": ("", "rig YAML (cameras, topics, extrinsics, volume); required"),
    "params_file": ("", "ROS params file for the carver (default: the package's config/carver.yaml)"),
    "silhouette_cameras": ("", "comma-separated cameras that get a silhouette_node (empty: none)"),
    "background_dir": ("", "folder of <camera>.png empty-scene images for the silhouette nodes"),
    "rviz": ("false", "also start RViz with rviz/carver.rviz"),
}


def share_dir() -> str:
    from ament_index_python.packages import get_package_share_directory

    return get_package_share_directory(PACKAGE)


def rig_frame(rig_file: str) -> str:
    """The rig's frame_id (RViz's fixed frame)."""
    with open(rig_file) as f:
        return (yaml.safe_load(f) or {}).get("frame_id", "world")


def nodes(rig_file: str, params_file: str, silhouette_cameras: str, background_dir: str, rviz: str,
          share: str) -> list:
    """The nodes for these argument values (plain strings, as launch resolves them)."""
    if not rig_file:
        raise RuntimeError("carver.launch.py: rig_file:=... is required (the rig YAML)")
    rig_file = os.path.abspath(rig_file)
    cameras = [c.strip() for c in silhouette_cameras.split(",") if c.strip()]
    carver = {"rig_file": rig_file}
    if cameras:
        carver["silhouettes"] = "mask_topic"
    out = [Node(package=PACKAGE, executable="carver_node", name="voxel_carver", output="screen",
                parameters=[params_file or os.path.join(share, "config", "carver.yaml"), carver])]
    for cam in cameras:
        out.append(Node(package=PACKAGE, executable="silhouette_node", name=f"silhouette_{cam}", output="screen",
                        parameters=[{"rig_file": rig_file, "camera": cam, "background_dir": background_dir}]))
    if rviz.lower() in ("true", "1", "yes"):
        out.append(Node(package="rviz2", executable="rviz2", name="rviz2", output="screen",
                        arguments=["-d", os.path.join(share, "rviz", "carver.rviz"), "-f", rig_frame(rig_file)]))
    return out


def _launch_setup(context, *args, **kwargs):
    values = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    return nodes(**values, share=share_dir())


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=doc)
         for name, (default, doc) in ARGUMENTS.items()] + [OpaqueFunction(function=_launch_setup)])
