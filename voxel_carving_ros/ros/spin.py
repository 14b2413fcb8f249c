"""Run one node as an executable: configuration errors in one line, clean shutdown on Ctrl-C/SIGTERM."""
from __future__ import annotations

import sys

import rclpy
from rclpy.exceptions import InvalidTopicNameException, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from ..capture import CaptureError
from ..params import ParamError
from ..rig import RigError
from .transport import use_large_image_profile

CONFIG_ERRORS = (RigError, ParamError, CaptureError, KeyError, ValueError, ParameterException,
                 InvalidTopicNameException)


def run_node(make_node, program: str, args=None) -> int:
    """rclpy.init, build the node with `make_node()`, spin until shutdown; exit code 2 on bad config."""
    transport = use_large_image_profile()
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        node.get_logger().info(transport)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except CONFIG_ERRORS as e:
        print(f"{program}: error: {e}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
