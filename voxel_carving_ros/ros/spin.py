"""Run one node as an executable: configuration errors in one line, clean shutdown on Ctrl-C/SIGTERM.

Only building the node (parameters, rig, backgrounds, topics) can fail on configuration; an exception
out of spinning is a bug and keeps its traceback (the node itself survives bad messages).
"""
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
        try:
            node = make_node()
        except CONFIG_ERRORS as e:
            text = e.args[0] if isinstance(e, KeyError) and e.args else e  # KeyError's str() adds quotes
            print(f"{program}: error: {text}", file=sys.stderr)
            return 2
        node.get_logger().info(transport)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
