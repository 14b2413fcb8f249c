"""Run one node as an executable: configuration errors in one line, clean shutdown on Ctrl-C/SIGTERM.

Only building the node (parameters, rig, backgrounds, topics) can fail on configuration; an exception
out of spinning is a bug and keeps its traceback (the node itself survives bad messages).
"""
from __future__ import annotations

import os
import sys

import rclpy
from rclpy.exceptions import InvalidTopicNameException, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from ..errors import InputError
from .transport import use_large_image_profile

# what bad configuration raises while the node is built (rig, parameters, backgrounds, topic names);
# anything else is a bug and keeps its traceback
CONFIG_ERRORS = (InputError, OSError, ParameterException, InvalidTopicNameException)


def run_node(make_node, program: str, args=None, usage: str | None = None) -> int:
    """rclpy.init, build the node with `make_node()`, spin until shutdown; exit code 2 on bad config.
    `-h`/`--help` before any --ros-args prints `usage` instead."""
    argv = sys.argv[1:] if args is None else list(args)
    ours = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv
    if usage is not None and ("-h" in ours or "--help" in ours):
        try:
            print(usage, flush=True)
        except BrokenPipeError:  # `carver_node --help | head`: the reader left, quietly
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    transport = use_large_image_profile()
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = make_node()
        except CONFIG_ERRORS as e:
            print(f"{program}: error: {e}", file=sys.stderr)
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
