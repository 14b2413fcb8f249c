"""ROS package convention (ament_lint's test_pep257.py): docstrings follow PEP 257 as configured in
setup.cfg ([pydocstyle]: what differs from ament's preset, and why)."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PATHS = ["voxel_carving_ros", "test", "benchmarks", "launch", "setup.py"]


@pytest.mark.pep257
@pytest.mark.linter
def test_pep257():
    pytest.importorskip("pydocstyle")
    run = subprocess.run([sys.executable, "-m", "pydocstyle", "--config", str(ROOT / "setup.cfg")] + PATHS, cwd=ROOT,
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
