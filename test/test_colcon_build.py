"""colcon builds the package into the layout ``ros2 run egoreg_ros localizer`` relies on.

Needs colcon (colcon-core, colcon-ros, colcon-python-setup-py; scripts/setup.sh installs them,
about 13 s): at $EGOREG_COLCON, beside the test interpreter, or on PATH; skipped with that
message otherwise. The build itself takes about 2 s.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow]

REPO = Path(__file__).resolve().parents[1]
PACKAGE_FILES = ["egoreg_ros", "config", "launch", "resource", "package.xml", "setup.py", "setup.cfg"]


def _colcon() -> str | None:
    for c in (os.environ.get("EGOREG_COLCON"), str(Path(sys.executable).parent / "colcon"), shutil.which("colcon")):
        if c and Path(c).is_file() and os.access(c, os.X_OK):
            return c
    return None


def test_colcon_build_gives_the_ros2_run_layout(tmp_path):
    colcon = _colcon()
    if colcon is None:
        pytest.skip("colcon not found (set EGOREG_COLCON, or: pip install colcon-core colcon-ros "
                    "colcon-python-setup-py, as scripts/setup.sh does)")
    src = tmp_path / "ws" / "src" / "egoreg_ros"
    src.mkdir(parents=True)
    for name in PACKAGE_FILES:
        p = REPO / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(p, src / name)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("AMENT_", "COLCON_", "PYTHONPATH"))}
    r = subprocess.run([colcon, "build", "--event-handlers", "console_direct+"], cwd=tmp_path / "ws",
                       capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    install = tmp_path / "ws" / "install" / "egoreg_ros"
    localizer = install / "lib" / "egoreg_ros" / "localizer"
    assert localizer.is_file() and os.access(localizer, os.X_OK)
    assert (install / "share" / "egoreg_ros" / "package.xml").is_file()
    assert (install / "share" / "ament_index" / "resource_index" / "packages" / "egoreg_ros").is_file()
    assert (install / "share" / "egoreg_ros" / "config" / "localizer.yaml").is_file()
    assert (install / "share" / "egoreg_ros" / "launch" / "localizer.launch.py").is_file()
    # the installed entry script reaches the node's main (from the installed copy, not this checkout)
    site = next(install.glob("lib/python3*/site-packages"))
    run_env = dict(os.environ, PYTHONPATH=str(site))
    r = subprocess.run([sys.executable, str(localizer), "--help"], capture_output=True, text=True, timeout=120,
                       env=run_env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "egoreg_localizer" in r.stdout and "map_path" in r.stdout
    r = subprocess.run([sys.executable, "-c", "import egoreg_ros.ros.node as n; print(n.__file__)"],
                       capture_output=True, text=True, timeout=120, env=run_env, cwd=tmp_path)
    assert r.stdout.strip().startswith(str(site))
