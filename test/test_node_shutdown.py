"""The real node (Localizer with pycolmap and torch loaded, a real map) stops cleanly on SIGINT and
SIGTERM during a replay: exit status 0, no glog abort trace, no Python traceback.

Before the fix, glog (loaded with pycolmap) handled SIGTERM: ``*** SIGTERM received ...``, a
stack trace and exit status 143 (see ``egoreg_ros.ros.node.load_native_libraries``)."""
from __future__ import annotations

import signal

import pytest

pytest.importorskip("rclpy")

from egoreg_ros.io.bag import frames_from_folder, write_bag  # noqa: E402
from egoreg_ros.io.cameras import read_cameras_csv  # noqa: E402
from egoreg_ros.ros import harness as H  # noqa: E402


@pytest.fixture(scope="module")
def day_bag(synthetic_scene, tmp_path_factory):
    seq = synthetic_scene / "sequences" / "walk_a"
    return write_bag(tmp_path_factory.mktemp("shutdown") / "day", frames_from_folder(seq / "images", gray=True),
                     cameras=read_cameras_csv(seq / "cameras.csv"), encoding="mono8").path


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_real_pipeline_stops_cleanly(sig, day_bag, synthetic_xfeat_map):
    domain = H.allocate_domain_id()
    collector = H.PoseCollector(domain)
    node = H.start_node(domain, {"map_path": str(synthetic_xfeat_map), "method": "xfeat",
                                 "max_registration_rate": 0.0})
    play = None
    try:
        assert collector.wait_for(lambda c: c.pose_publishers() > 0 or node.poll() is not None, 90), node.log()
        assert node.poll() is None, node.log()
        play = H.start_bag_play(domain, day_bag, rate=0.5)
        # stop once registrations have run (pycolmap and torch at work), frames still arriving
        def registered(c):
            return bool(c.diagnostics) and int(c.diagnostics[-1].values.get("registrations", "0")) >= 1
        collector.wait_for(registered, 90)
        rc = node.stop(sig, timeout=60)
        log = node.log()
        assert rc == 0, log
        assert "SIGTERM received" not in log and "*** Aborted" not in log and "Check failure" not in log, log
        assert "Traceback" not in log, log
    finally:
        collector.close()
        node.close()
        if play is not None:
            play.stop(signal.SIGINT)
            play.close()
