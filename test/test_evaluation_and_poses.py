"""poses.csv (round trip, flushed rows survive a killed run) and the evaluation (errors by hand)."""
import math
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from egoreg_ros.geometry import CameraPose, rotmat_to_quat
from egoreg_ros.eval.accuracy import evaluate
from egoreg_ros.io.poses import POSE_COLUMNS, PoseLogWriter, PoseRow, read_poses_csv


def _cam(name, R, c):
    R = np.asarray(R)
    return CameraPose(name, 640, 480, 500.0, 500.0, 319.5, 239.5, rotmat_to_quat(R), -R @ np.asarray(c, float))


def test_poses_round_trip_and_unregistered_rows(tmp_path):
    R = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix()
    cov = np.diag([1e-4, 2e-4, 3e-4, 1e-2, 2e-2, 3e-2])
    with PoseLogWriter(tmp_path / "p.csv") as w:
        w.write(PoseRow("a.png", _cam("a.png", R, [1, 2, 3]), True, 120, 0.5, cov, 300, "ok"))
        w.write(PoseRow("b.png", _cam("b.png", R, [0, 0, 0]), False, 5, 0.4, None, 40, "failed: too few inliers (5 < 12)"))
        w.write(PoseRow("c.png", None, False, status="skipped: cannot decode image"))
    header = (tmp_path / "p.csv").read_text().splitlines()[0].split(",")
    assert header == POSE_COLUMNS and header[:16] == ["name", "width", "height", "fx", "fy", "cx", "cy", "qw", "qx",
                                                      "qy", "qz", "tx", "ty", "tz", "inliers", "time_s"]
    rows = read_poses_csv(tmp_path / "p.csv")
    assert rows["a.png"].registered and np.allclose(rows["a.png"].camera.center, [1, 2, 3])
    assert np.allclose(rows["a.png"].covariance, cov)
    assert not rows["b.png"].registered and rows["b.png"].camera is None  # no fabricated pose
    assert rows["c.png"].status.startswith("skipped")
    with pytest.raises(Exception, match="exists"):
        PoseLogWriter(tmp_path / "p.csv")


def test_killed_run_keeps_rows_written_so_far(tmp_path):
    out = tmp_path / "poses.csv"
    code = textwrap.dedent(f"""
        import time, numpy as np
        from egoreg_ros.io.poses import PoseLogWriter, PoseRow
        from egoreg_ros.geometry import CameraPose
        w = PoseLogWriter({str(out)!r})
        for i in range(1000):
            w.write(PoseRow(f"f{{i}}", CameraPose(f"f{{i}}", 4, 4, 1, 1, 1, 1), True, 50, 0.1, np.eye(6), 60, "ok"))
            if i == 4:
                print("ready", flush=True)
                time.sleep(60)
    """)
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=os.environ.copy())
    assert p.stdout.readline().strip() == "ready"
    p.send_signal(signal.SIGKILL)
    p.wait()
    rows = read_poses_csv(out)
    assert len(rows) == 5 and all(r.registered for r in rows.values())


def test_evaluation_errors_and_recall_by_hand():
    R0 = np.eye(3)
    gt = {n: _cam(n, R0, [i, 0, 0]) for i, n in enumerate("abcde")}
    tilt = lambda deg: Rotation.from_euler("y", deg, degrees=True).as_matrix()  # noqa: E731
    est = {
        "a": PoseRow("a", _cam("a", tilt(1.0), [0.1, 0, 0]), True),      # 0.1 m, 1 deg
        "b": PoseRow("b", _cam("b", tilt(4.0), [1, 0.4, 0]), True),      # 0.4 m, 4 deg
        "c": PoseRow("c", _cam("c", tilt(3.0), [2, 0, 3.0]), True),      # 3 m, 3 deg
        "d": PoseRow("d", _cam("d", R0, [3 + 30.0, 0, 0]), True),        # 30 m: a false registration
        "e": PoseRow("e", None, False, status="failed: no 2D-3D matches"),
    }
    s = evaluate(gt, est).stats()
    assert s["registered"] == 4 and s["total"] == 5
    assert math.isclose(s["median_pos_m"], np.median([0.1, 0.4, 3.0, 30.0]))
    assert math.isclose(s["rms_pos_m"], math.sqrt(np.mean(np.square([0.1, 0.4, 3.0, 30.0]))))
    assert math.isclose(s["median_rot_deg"], np.median([1.0, 4.0, 3.0, 0.0]), abs_tol=1e-6)
    assert s["recall_0.25m_2deg"] == pytest.approx(1 / 5)
    assert s["recall_0.5m_5deg"] == pytest.approx(2 / 5)
    assert s["recall_5m_10deg"] == pytest.approx(3 / 5)
    assert s["false_registrations"] == 1
    # a listed frame absent from the poses counts as a failure
    s2 = evaluate(gt, {"a": est["a"]}, names=["a", "b"]).stats()
    assert s2["registered"] == 1 and s2["recall_0.25m_2deg"] == pytest.approx(0.5)


def test_eval_cli_prints_the_table_and_plots(tmp_path):
    from egoreg_ros.io.cameras import write_cameras_csv
    from egoreg_ros.cli import main
    R0 = np.eye(3)
    gt = [_cam(f"f{i}", R0, [i, 0, 0]) for i in range(4)]
    write_cameras_csv(tmp_path / "gt.csv", gt)
    with PoseLogWriter(tmp_path / "p.csv") as w:
        w.write(PoseRow("f0", _cam("f0", R0, [0.1, 0, 0]), True, 50, 0.1, np.eye(6), 60, "ok"))
        w.write(PoseRow("f1", None, False, status="failed: no 2D-3D matches"))
    assert main(["eval", "--gt", str(tmp_path / "gt.csv"), str(tmp_path / "p.csv"), "--plot",
                 str(tmp_path / "c.png"), "--json"]) == 0
    png = (tmp_path / "c.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    import cv2
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (480, 1200, 3)                         # 10 x 4 in at 120 dpi, two panels
    # the run's curve is drawn in matplotlib's first colour (#1f77b4, BGR 180,119,31) in both panels
    curve = np.all(np.abs(img.astype(int) - [180, 119, 31]) < 40, axis=2)
    assert curve[:, :600].sum() > 200 and curve[:, 600:].sum() > 200


def test_cumulative_curves_count_frames_within_each_threshold():
    from egoreg_ros.eval.accuracy import Evaluation, cumulative_curves
    ev = Evaluation(["a", "b", "c", "d"], {"a": (0.1, 1.0), "b": (0.5, 4.0), "c": (3.0, 0.5)})
    cp, cr = cumulative_curves(ev, [0.0, 0.1, 0.4, 0.5, 10.0], [0.4, 0.5, 1.0, 5.0])
    assert cp.tolist() == [0, 1, 1, 2, 3] and cr.tolist() == [0, 1, 2, 3]   # d unregistered: never counted
