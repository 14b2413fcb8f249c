"""Shared fixtures: synthetic captures with ground truth (rendered once per session)."""
from __future__ import annotations

import os
from pathlib import Path

# Isolate ROS traffic before any test initialises rclpy: discovery OFF keeps each test's nodes inside
# its own process and context, and a per-process domain separates parallel CI runs on one machine.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))

import pytest  # noqa: E402 (after the environment above)

from voxel_carving_ros.synth import synthesize  # noqa: E402

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture
def env():
    """A private rclpy context with an executor (see ros_util.RosEnv), closed after the test."""
    from ros_util import RosEnv

    e = RosEnv()
    yield e
    e.close()


@pytest.fixture(scope="session")
def synth_capture(tmp_path_factory):
    """Factory: synth_capture(scene, **kw) -> capture folder, cached per argument set."""
    cache = {}

    def make(scene: str, **kw) -> Path:
        key = (scene, tuple(sorted(kw.items())))
        if key not in cache:
            out = tmp_path_factory.mktemp(f"cap_{scene}")
            kw.setdefault("size", (160, 120))
            kw.setdefault("resolution", 64)
            cache[key] = synthesize(scene, out, **kw)
        return cache[key]

    return make


@pytest.fixture
def terminate_while_writing():
    """Factory: run(args, partial, cwd) runs `voxel-carving ARGS` in a process of its own, sends it SIGTERM
    once a file matching the glob `partial` (in cwd) appears (its output being written), and returns
    (exit code, stderr)."""
    import signal
    import subprocess
    import sys
    import time

    def run(args: list, partial: str, cwd: Path) -> tuple[int, str]:
        proc = subprocess.Popen([sys.executable, "-m", "voxel_carving_ros.cli", *args], cwd=cwd,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 60
            while not list(cwd.glob(partial)) and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.01)
            assert list(cwd.glob(partial)), f"{args[0]} never started writing"
            os.kill(proc.pid, signal.SIGTERM)
            _, err = proc.communicate(timeout=60)
        finally:
            proc.kill()
        return proc.returncode, err

    return run
