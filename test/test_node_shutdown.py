"""The real node (Localizer with pycolmap and torch loaded, a real map) stops cleanly on SIGINT and
SIGTERM during a replay: exit status 0, no glog abort trace, no Python traceback.

Before the fix, glog (loaded with pycolmap) handled SIGTERM: ``*** SIGTERM received ...``, a
stack trace and exit status 143 (see ``egoreg_ros.ros.node.load_native_libraries``)."""
from __future__ import annotations

import contextlib
import signal

import pytest

pytest.importorskip("rclpy")

from egoreg_ros.io.bag import write_bag  # noqa: E402
from egoreg_ros.io.sources import frames_from_folder  # noqa: E402
from egoreg_ros.io.cameras import read_cameras_csv  # noqa: E402
from egoreg_ros.ros import harness as H  # noqa: E402


@pytest.fixture(scope="module")
def day_bag(synthetic_scene, tmp_path_factory):
    seq = synthetic_scene / "sequences" / "walk_a"
    return write_bag(tmp_path_factory.mktemp("shutdown") / "day", frames_from_folder(seq / "images", gray=True),
                     cameras=read_cameras_csv(seq / "cameras.csv"), encoding="mono8").path


@contextlib.contextmanager
def _real_node(params: dict):
    """The real node and a collector on a fresh domain; the bag player (set ``procs["play"]``) and the
    node are stopped and removed at the end."""
    domain = H.allocate_domain_id()
    collector = H.PoseCollector(domain)
    node = H.start_node(domain, params)
    procs = {"domain": domain, "collector": collector, "node": node, "play": None}
    try:
        assert collector.wait_for(lambda c: c.pose_publishers() > 0 or node.poll() is not None, 90), node.log()
        assert node.poll() is None, node.log()
        yield procs
    finally:
        collector.close()
        node.close()
        if procs["play"] is not None:
            procs["play"].stop(signal.SIGINT)
            procs["play"].close()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_real_pipeline_stops_cleanly(sig, day_bag, synthetic_xfeat_map):
    with _real_node({"map_path": str(synthetic_xfeat_map), "method": "xfeat", "max_registration_rate": 0.0}) as p:
        collector, node = p["collector"], p["node"]
        p["play"] = H.start_bag_play(p["domain"], day_bag, rate=0.5)
        # stop once registrations have run (pycolmap and torch at work), frames still arriving
        def registered(c):
            return bool(c.diagnostics) and int(c.diagnostics[-1].values.get("registrations", "0")) >= 1
        collector.wait_for(registered, 90)
        rc = node.stop(sig, timeout=60)
        log = node.log()
        assert rc == 0, log
        assert "SIGTERM received" not in log and "*** Aborted" not in log and "Check failure" not in log, log
        assert "Traceback" not in log, log


def test_map_replaced_and_reloaded_during_a_replay_gives_no_mixed_pose(day_bag, synthetic_map, tmp_path):
    """The served map is replaced on disk by another build mid-replay and ~/reload_map called: every
    published pose is still right (the old map was read whole at start-up, the new one is loaded whole
    in the background and swapped in), and the swap happens."""
    import shutil
    import time

    pytest.importorskip("std_srvs")
    from mapfactory import Scene
    from std_srvs.srv import Trigger

    served = tmp_path / "map"
    shutil.copytree(synthetic_map, served)
    with _real_node({"map_path": str(served), "method": "sift", "max_registration_rate": 0.0}) as p:
        collector, node = p["collector"], p["node"]
        play = p["play"] = H.start_bag_play(p["domain"], day_bag, rate=0.25)
        assert collector.wait_for(lambda c: len(c.poses) >= 1, 90), node.log()
        other = Scene(seed=7, n_points=600, n_db=4).write_map(tmp_path / "other")
        shutil.rmtree(served)
        shutil.copytree(other, served)                 # another build, in place
        client = collector.node.create_client(Trigger, f"/{H.NODE_NAME}/reload_map")
        assert client.wait_for_service(timeout_sec=20)
        fut = client.call_async(Trigger.Request())
        assert collector.wait_for(lambda c: fut.done(), 20) and fut.result().success, fut.result()
        assert collector.wait_for(lambda c: c.diagnostics and c.diagnostics[-1].values.get("map_generation") == "2",
                                  60), node.log()
        assert play.wait(120) == 0, play.log()
        time.sleep(2.0)
        rc = node.stop()
        log = node.log()
        assert rc == 0 and "Traceback" not in log, log
        with collector.lock:
            poses, gt = list(collector.poses), dict(collector.ground_truth)
    err = H.match_ground_truth(poses, gt)
    assert err["unmatched"] == 0 and len(err["position_m"]) >= 1
    assert err["position_m"].max() < 0.5, err          # measured worst by day 0.04 m: no mixed-map pose
