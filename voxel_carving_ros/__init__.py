"""voxel_carving_ros: volumetric multi-view reconstruction.

The package root and its modules (camera, rig, grid, silhouette, visual_hull, ...) are the pure
algorithm library: numpy, numba and OpenCV only, no ROS import. The ROS layer lives in
``voxel_carving_ros.ros`` and is imported only by the node executables.
"""

__version__ = "0.1.0"
