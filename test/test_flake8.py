"""ROS package convention (ament_lint's test_flake8.py): the package passes flake8. With ament_flake8
installed (a colcon workspace) it runs with this package's setup.cfg; from pip, flake8 itself does."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PATHS = ["voxel_carving_ros", "test", "benchmarks", "launch", "setup.py"]


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    try:
        from ament_flake8.main import main_with_errors
    except ImportError:
        main_with_errors = None
    if main_with_errors is not None:
        rc, errors = main_with_errors(argv=["--config", str(ROOT / "setup.cfg")] + [str(ROOT / p) for p in PATHS])
        assert rc == 0, f"{len(errors)} code style error(s):\n" + "\n".join(errors)
        return
    pytest.importorskip("flake8")
    run = subprocess.run([sys.executable, "-m", "flake8", "--config", str(ROOT / "setup.cfg")] + PATHS, cwd=ROOT,
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
