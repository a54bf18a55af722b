"""`egoreg demo` with a relative --out, as the README's first command runs it (default
./egoreg-demo): it once joined the sequence folder twice and stopped at step 3 when the path
was relative (an absolute one hid it). The small synthetic landmark and its SIFT map are put
where the demo reuses them, so the run is short."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_demo_runs_with_a_relative_output_folder(synthetic_scene, synthetic_map, tmp_path):
    shutil.copytree(synthetic_scene, tmp_path / "egoreg-demo" / "landmark")
    shutil.copytree(synthetic_map, tmp_path / "egoreg-demo" / "map")
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    r = subprocess.run([sys.executable, "-m", "egoreg_ros", "demo", "--methods", "sift"], cwd=tmp_path,
                       capture_output=True, text=True, env=env, timeout=900)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert "reusing the synthetic landmark" in r.stdout and "reusing the map" in r.stdout
    assert "[4/4]" in r.stdout
    assert (tmp_path / "egoreg-demo" / "top_view.png").is_file()
    assert list((tmp_path / "egoreg-demo").glob("poses-walk_a-day-sift.csv"))
