"""Run one node as an executable: configuration errors in one line, clean shutdown on Ctrl-C/SIGTERM.

Only building the node (parameters, rig, backgrounds, topics) can fail on configuration; an exception
out of spinning is a bug and keeps its traceback (the node itself survives bad messages).
"""
from __future__ import annotations

import os
import sys

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import InvalidTopicNameException, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from ..errors import InputError
from .transport import use_large_image_profile

# what bad configuration raises while the node is built (rig, parameters, backgrounds, topic names);
# anything else is a bug and keeps its traceback
CONFIG_ERRORS = (InputError, OSError, ParameterException, InvalidTopicNameException)


class Interrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM shut the context down while the node was being built (run_until_shutdown)."""


def run_until_shutdown(fn, context, poll_s: float = 0.1):
    """fn() on a thread of its own while this one watches `context`: its result (or its exception), or
    Interrupted as soon as a signal shuts the context down. rclpy's handlers only shut the context down,
    so a node that compiles its kernels in its constructor (minutes on a first run) would otherwise
    ignore Ctrl-C and SIGTERM until it is done, then start as if nothing happened. The thread is a
    daemon: left behind, it ends with the process."""
    import threading

    out: dict = {}

    def target():
        try:
            out["value"] = fn()
        except BaseException as e:  # handed to the caller, raised there
            out["error"] = e

    thread = threading.Thread(target=target, name="vc_warmup", daemon=True)
    thread.start()
    while thread.is_alive():
        thread.join(poll_s)
        if thread.is_alive() and not context.ok():
            raise Interrupted()
    if "error" in out:
        raise out["error"]
    return out["value"]


def name_os_thread(name: str) -> None:
    """Give the calling thread an OS name (Linux; `top -H` and profilers show it). A no-op elsewhere."""
    try:
        import ctypes

        ctypes.CDLL(None).prctl(15, name.encode()[:15], 0, 0, 0)  # PR_SET_NAME
    except (OSError, AttributeError):
        pass


def _params_file_problem(argv: list) -> str:
    """What is wrong with a --params-file given after --ros-args ('' when nothing): missing,
    unreadable, not YAML or not a mapping of node sections."""
    import yaml

    ros = argv[argv.index("--ros-args") + 1:] if "--ros-args" in argv else []
    for flag, path in zip(ros, ros[1:]):
        if flag != "--params-file":
            continue
        try:
            with open(path, encoding="utf-8") as f:
                data = yaml.safe_load(f)
        except OSError as e:
            return f"--params-file {path}: {e.strerror or e}"
        except UnicodeDecodeError:
            return f"--params-file {path}: not a text file (expected a ROS params YAML file)"
        except yaml.YAMLError as e:
            mark = getattr(e, "problem_mark", None)
            where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
            return f"--params-file {path}: not valid YAML{where} ({getattr(e, 'problem', None) or e})"
        if not isinstance(data, dict):
            got = "an empty file" if data is None else type(data).__name__  # (or only comments, or null)
            return f"--params-file {path}: expected node sections `<node>: {{ros__parameters: ...}}`, got {got}"
    return ""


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
    bad = _params_file_problem(argv)
    if bad:  # before rcl, which would log its own lines first
        print(f"{program}: error: {bad}", file=sys.stderr)
        return 2
    transport = use_large_image_profile()
    try:
        rclpy.init(args=args)
    except RCLError as e:  # a malformed --ros-args: one line, rcl's reason without its source locations
        print(f"{program}: error: {str(e).strip().splitlines()[-1].split(', at /')[0]}", file=sys.stderr)
        return 2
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
    except RCLError:
        # a callback that was publishing, or the node's constructor subscribing, when SIGTERM/Ctrl-C shut
        # the context down (rcl: "context is invalid") is the shutdown, not a bug; with the context still
        # up it is one, and keeps its traceback
        if rclpy.ok() if node is None else node.context.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        try:
            rclpy.try_shutdown()
        except RCLError:  # a signal's handler shut it down between the check and the call: done
            if rclpy.ok():
                raise
    return 0
