"""The core is plain Python: every module outside voxel_carving_ros/ros imports, and the offline CLI
runs, with ROS absent (rclpy made unimportable in a fresh interpreter)."""
import subprocess
import sys
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "voxel_carving_ros"

BLOCK_ROS = """
import sys
class _NoRos:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('rclpy', 'sensor_msgs', 'std_msgs', 'visualization_msgs', 'diagnostic_msgs',
                                  'rosidl_runtime_py', 'builtin_interfaces'):
            raise ImportError('ROS is not installed here: ' + name)
sys.meta_path.insert(0, _NoRos())
"""


def _run(code: str):
    return subprocess.run([sys.executable, "-c", BLOCK_ROS + code], capture_output=True, text=True, timeout=120)


def test_core_modules_import_without_ros():
    mods = sorted(p.stem for p in PKG.glob("*.py") if p.stem != "__init__")
    r = _run("import importlib\n" + "".join(f"importlib.import_module('voxel_carving_ros.{m}')\n" for m in mods)
             + "print('ok', len(%r))" % mods)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("ok")


def test_offline_cli_without_ros(tmp_path):
    cap, out = tmp_path / "cap", tmp_path / "out"
    r = _run(f"""
from voxel_carving_ros.cli import main
assert main(['synth', 'thin', '{cap}', '--cameras', '3', '--size', '80x60', '--resolution', '24']) == 0
assert main(['reconstruct', '{cap}', '--out', '{out}', '--resolution', '24']) == 0
assert main(['eval', '{out}', '--truth', '{cap}', '--key', 'visual_hull']) == 0
assert main(['demo']) == 2   # needs ROS: a one-line error, no traceback
""")
    assert r.returncode == 0, r.stderr
    assert "demo needs ROS 2 (rclpy)" in r.stderr and "Traceback" not in r.stderr
    assert "1.0000" in r.stdout  # the octree hull equals the brute-force reference


def test_kernel_caches_stay_out_of_the_package(tmp_path):
    """numba's cache of our kernels goes to the user's cache folder (or NUMBA_CACHE_DIR), not beside the
    sources: in an installed package those files outlive an uninstall and turn voxel_carving_ros/ into
    a namespace package that hides the next install. Whether numba is imported before us or not."""
    import os

    show = ("import voxel_carving_ros.carving.visual_hull as vh\n"
            "print(vh._octree_kernel._cache._cache_path)\n")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    for first in ("", "import numba\n"):
        r = subprocess.run([sys.executable, "-c", first + show], capture_output=True, text=True, timeout=120,
                           env={**env, "XDG_CACHE_HOME": str(tmp_path / "cache")})
        assert r.returncode == 0, r.stderr
        path = Path(r.stdout.strip())
        assert path.is_relative_to(tmp_path / "cache" / "voxel_carving_ros" / "numba"), (first, path)
        assert not path.is_relative_to(PKG)
    r = subprocess.run([sys.executable, "-c", show], capture_output=True, text=True, timeout=120,
                       env={**env, "NUMBA_CACHE_DIR": str(tmp_path / "mine")})
    assert Path(r.stdout.strip()).is_relative_to(tmp_path / "mine"), r.stdout + r.stderr


def test_openmp_threads_wait_passively_unless_the_user_said_otherwise():
    """The package sets OMP_WAIT_POLICY=passive before numba starts its OpenMP threads (spinning
    threads stall every parallel region on a busy machine: benchmarks/bench_contention.py); a setting
    of the user's, of either variable, is kept."""
    import os

    show = "import voxel_carving_ros, os; print(os.environ.get('OMP_WAIT_POLICY'), os.environ.get('GOMP_SPINCOUNT'))"
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    for extra, want in (({}, "passive None"), ({"OMP_WAIT_POLICY": "active"}, "active None"),
                        ({"GOMP_SPINCOUNT": "300000"}, "None 300000")):
        r = subprocess.run([sys.executable, "-c", show], capture_output=True, text=True, timeout=60,
                           env={**env, **extra})
        assert r.returncode == 0 and r.stdout.split() == want.split(), (extra, r.stdout, r.stderr)


def test_no_kernel_has_an_array_default():
    """A numba kernel's default argument that is an array enters its cache key by identity, so every new
    process compiles the kernel again and adds a file to the cache (seeding.add_detections did: 4-5 s
    at every start of a photo method). Every default of a jitted function is a plain constant."""
    import ast

    found = []
    for path in sorted(PKG.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef) and any("jit" in ast.unparse(d) for d in node.decorator_list):
                defaults = node.args.defaults + [d for d in node.args.kw_defaults if d is not None]
                found += [f"{path.name}:{node.name}={ast.unparse(d)}" for d in defaults
                          if not isinstance(d, ast.Constant)]
    assert not found, found
