"""ament_python package: installs with colcon (ROS from the distribution) or plain pip (extras)."""
from glob import glob

from setuptools import find_packages, setup

package_name = "voxel_carving_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "benchmarks"]),
    package_data={package_name + ".ros": ["*.xml"]},  # the Fast DDS profile (ros/transport.py)
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
        ("share/" + package_name + "/rviz", glob("rviz/*.rviz")),
        ("share/" + package_name + "/bags", glob("bags/*.mcap")),
    ],
    python_requires=">=3.10",
    install_requires=[
        "numpy>=1.24",
        "numba>=0.59",
        "opencv-python-headless>=4.8",
        "mcap>=1.1",
        "pyyaml>=6",
    ],
    extras_require={
        # In a colcon workspace ROS comes from the distribution; these keep pip out of its way.
        # mcap-ros2-support decodes bag messages whose types are not installed, by their embedded schema
        "ros": ["ros-jazzy-rclpy[fastrtps]", "ros-jazzy-common-interfaces", "mcap-ros2-support>=0.5"],
        # rosbags: an independent rosbag2 reader, to prove the files we write are compatible
        # flake8, pydocstyle: the checks of ament_flake8 / ament_pep257 (not on pip), configured in setup.cfg
        "test": ["pytest>=7", "rosbags>=0.9", "flake8>=7", "pydocstyle>=6.3", "ros-jazzy-rclpy[fastrtps]",
                 "ros-jazzy-common-interfaces", "mcap-ros2-support>=0.5"],
    },
    zip_safe=True,
    maintainer="voxel_carving_ros developers",
    maintainer_email="dev@voxel-carving-ros.invalid",
    description="Live multi-camera volumetric reconstruction for ROS 2",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "voxel-carving = voxel_carving_ros.cli:main",
            # through the CLI module: without ROS 2 they say what to install instead of a traceback
            "carver_node = voxel_carving_ros.cli:carver_node_main",
            "silhouette_node = voxel_carving_ros.cli:silhouette_node_main",
        ],
    },
)
