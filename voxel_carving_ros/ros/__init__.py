"""ROS 2 layer: message conversion and nodes (imports rclpy and ROS message packages)."""
