<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>voxel_carving_ros</name>
  <version>0.1.0</version>
  <description>Live multi-camera volumetric reconstruction from calibrated, synchronised cameras: the visual hull
    (coarse-to-fine octree, vote tolerance) and the photo hull (voxel coloring, space carving, generalized voxel
    coloring), moving scenes carved from the previous frame's result, published as a coloured PointCloud2, RViz
    markers and diagnostics; per-camera silhouette nodes for scale-out; MCAP (rosbag2) record, replay and
    offline processing; an offline CLI for folders of images.</description>
  <maintainer email="dev@voxel-carving-ros.invalid">voxel_carving_ros developers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS 2 packages -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- Python libraries, by their rosdep keys (rosdistro rosdep/python.yaml). mcap has no key of its own:
       mcap-ros2-support (a pip key) depends on it, so rosdep's pip install brings both. -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>mcap-ros2-support</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-rosbags-pip</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
