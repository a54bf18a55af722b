"""The figures `egoreg bench replay` reports, on a hand-made run (no DDS): pose rate between
the first and the last pose, latency stamp -> reception, errors against the ground truth."""
import numpy as np

from egoreg_ros.benchmarks.replay import summarize
from egoreg_ros.ros.harness import ReceivedDiagnostics, ReceivedPose, ReplayRun

Q0 = np.array([1.0, 0.0, 0.0, 0.0])


def _pose(stamp_s, latency_s, position):
    return ReceivedPose(int(stamp_s * 1e9), int((stamp_s + latency_s) * 1e9), "map",
                        np.asarray(position, float), Q0, np.eye(6))


def test_rate_latency_and_errors_by_hand():
    # 5 poses received at 10.3, 10.55, 10.8, 11.05, 11.3 s: 4 intervals over 1.0 s -> 4 poses/s
    stamps = [10.0, 10.25, 10.5, 10.75, 11.0]
    poses = [_pose(s, 0.3, [0.1 * i, 0, 0]) for i, s in enumerate(stamps)]
    poses[-1] = _pose(11.0, 0.3, [9.0, 0, 0])                     # one pose far off
    gt = {int(s * 1e9): (np.zeros(3), Q0) for s in stamps + [11.5, 12.0]}   # 7 frames with GT
    run = ReplayRun(poses, gt, [ReceivedDiagnostics(0, "ok", {"registered": "5"})], [], 0, 0, "", "")
    out = summarize(run)
    assert out["poses"] == 5 and abs(out["pose_rate_hz"] - 4.0) < 1e-6
    assert abs(out["latency_median_s"] - 0.3) < 1e-6 and abs(out["latency_p95_s"] - 0.3) < 1e-6
    assert out["registered_fraction"] == round(5 / 7, 3)
    assert abs(out["median_position_error_m"] - 0.2) < 1e-9        # errors 0, .1, .2, .3, 9
    assert out["poses_over_5m_off"] == 1
    assert out["p95_position_error_m"] == round(float(np.percentile([0, .1, .2, .3, 9.0], 95)), 3)
    assert out["node_diagnostics"] == {"registered": "5"}


def test_no_pose_gives_zero_rate_not_an_error():
    out = summarize(ReplayRun([], {1: (np.zeros(3), Q0)}, [], [], 0, 0, "", ""))
    assert out["poses"] == 0 and out["pose_rate_hz"] == 0.0 and out["latency_median_s"] is None
    assert out["registered_fraction"] == 0.0 and out["poses_over_5m_off"] == 0


def test_params_file_gives_only_its_overrides(tmp_path):
    import pytest

    from egoreg_ros.benchmarks.replay import _params_file
    from egoreg_ros.cli import CliError
    from pathlib import Path
    preset = Path(__file__).resolve().parents[1] / "config" / "localizer_realtime.yaml"
    assert _params_file(preset) == {"retrieval_top_k": 5, "sift_max_keypoints": 1500, "graph_keypoints": 512}
    bad = tmp_path / "bad.yaml"
    bad.write_text("egoreg_localizer:\n  ros__parameters:\n    retrieval_topk: 5\n")
    with pytest.raises(CliError, match="retrieval_topk"):
        _params_file(bad)


def test_domain_id_range_from_environment(monkeypatch):
    from egoreg_ros.ros import harness as replay
    monkeypatch.setattr(replay, "_used_domains", set())
    monkeypatch.setenv("EGOREG_DOMAIN_IDS", "150-152")
    got = {replay.allocate_domain_id() for _ in range(3)}
    assert got == {150, 151, 152}
    import pytest
    with pytest.raises(RuntimeError, match="every ROS_DOMAIN_ID in 150..152"):
        replay.allocate_domain_id()
    monkeypatch.setenv("EGOREG_DOMAIN_IDS", "9-x")
    with pytest.raises(ValueError, match="LO-HI"):
        replay.domain_id_range()
