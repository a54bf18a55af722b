"""The node's parameters and services over DDS (node with the test doubles, fake_localizer_node.py):
a namespaced node reading the /** params file with relative topics, unknown parameters warned,
invalid values rejected by the parameter service with a reason, read-only ones refused, accepted
ones applied, ~/reset and ~/reload_map (std_srvs/Trigger)."""
from __future__ import annotations

import time

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("std_srvs")

import ros_harness as H  # noqa: E402


def _call(node, srv_type, name, request, timeout=20.0):
    client = node.create_client(srv_type, name)
    try:
        assert client.wait_for_service(timeout_sec=timeout), f"no service {name}"
        fut = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not fut.done() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert fut.done(), f"{name} did not answer"
        return fut.result()
    finally:
        node.destroy_client(client)


def _set(node, fqn, **values):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    return _call(node, SetParameters, f"{fqn}/set_parameters", req).results


def _get(node, fqn, *names):
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python
    res = _call(node, GetParameters, f"{fqn}/get_parameters", GetParameters.Request(names=list(names)))
    return [parameter_value_to_python(v) for v in res.values]


@pytest.fixture
def rig_node(tmp_path):
    """The fake node under namespace /rig with a /** params file that also has a typo."""
    from mapfactory import Scene
    map_dir = Scene(seed=2, n_points=300, n_db=3).write_map(tmp_path / "map")
    params = tmp_path / "rig.yaml"
    params.write_text("/**:\n  ros__parameters:\n    map_frame_id: rig_map\n    camera_fx: 81.0\n"
                      f"    map_path: {map_dir}\n    retrieval_topk: 3\n")
    domain = H.allocate_domain_id()
    collector = H.PoseCollector(domain, node_name="rig/egoreg_localizer")
    node = H.start_node(domain, {}, node_script=H.FAKE_NODE, params_file=str(params),
                        ros_args=["-r", "__ns:=/rig"])
    try:
        assert collector.wait_for(lambda c: c.pose_publishers() > 0 or node.poll() is not None, 60), node.log()
        assert node.poll() is None, node.log()
        yield collector, node, map_dir
    finally:
        collector.close()
        node.stop()
        node.close()


def test_namespaced_node_reads_the_params_file_and_relative_topics(rig_node):
    collector, node, map_dir = rig_node
    fqn = "/rig/egoreg_localizer"
    assert _get(collector.node, fqn, "map_frame_id", "camera_fx", "image_topic") == ["rig_map", 81.0,
                                                                                    "camera/image_raw"]
    assert collector.wait_for(lambda c: c.node.count_subscribers("/rig/camera/image_raw") > 0, 10)
    assert collector.node.count_subscribers("/rig/camera/camera_info") > 0
    assert collector.node.count_subscribers("/camera/image_raw") == 0
    assert "ignoring unknown parameter 'retrieval_topk' (did you mean 'retrieval_top_k'?)" in node.log()


def test_invalid_values_are_rejected_with_a_reason(rig_node, tmp_path):
    collector, node, map_dir = rig_node
    fqn = "/rig/egoreg_localizer"
    n = collector.node
    (r,) = _set(n, fqn, min_inliers="abc")
    assert not r.successful and "min_inliers" in r.reason
    (r,) = _set(n, fqn, ratio=-3.0)
    assert not r.successful and "ratio" in r.reason
    (r,) = _set(n, fqn, map_path="/nonexistent/map")
    assert not r.successful and "/nonexistent/map" in r.reason
    (r,) = _set(n, fqn, method="bogus")
    assert not r.successful and "unknown method" in r.reason
    (r,) = _set(n, fqn, image_topic="/other/image")
    assert not r.successful and "read-only" in r.reason
    assert _get(n, fqn, "min_inliers", "ratio", "map_path", "image_topic") == [12, 0.8, str(map_dir),
                                                                                "camera/image_raw"]
    (r,) = _set(n, fqn, ratio=0.7, max_registration_rate=2.0)[:1]
    assert r.successful
    assert _get(n, fqn, "ratio", "max_registration_rate") == [0.7, 2.0]


def test_reset_and_reload_map_services(rig_node):
    from std_srvs.srv import Trigger
    collector, node, map_dir = rig_node
    fqn = "/rig/egoreg_localizer"
    r = _call(collector.node, Trigger, f"{fqn}/reset", Trigger.Request())
    assert r.success and "forgotten" in r.message
    r = _call(collector.node, Trigger, f"{fqn}/reload_map", Trigger.Request())
    assert r.success, r.message
    assert collector.wait_for(lambda c: c.diagnostics and c.diagnostics[-1].values.get("map_generation") == "2"
                              and c.diagnostics[-1].values.get("map_status") == "loaded", 30), node.log()
    # a map_path change loads in the background too
    (res,) = _set(collector.node, fqn, map_path=str(map_dir) + "/")
    assert res.successful, res.reason
    assert collector.wait_for(lambda c: c.diagnostics[-1].values.get("map_generation") == "3", 30), node.log()
    assert "Traceback" not in node.log()


def test_python_logging_reaches_rosout():
    """The package's Python logs go through the node's logger, so /rosout carries them."""
    import logging
    import os
    import threading

    import rclpy
    from rcl_interfaces.msg import Log
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from egoreg_ros.ros.node import LocalizerNode
    from fake_localizer_node import FakeFrontEnd, FakeLocalizer

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=H.allocate_domain_id())
    got, lock = [], threading.Lock()
    node = LocalizerNode(localizer_factory=FakeLocalizer, frontend_factory=FakeFrontEnd, context=ctx)
    listener = rclpy.create_node("rosout_listener", context=ctx)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

    def on_log(m):
        with lock:
            got.append((m.name, m.level, m.msg))

    listener.create_subscription(Log, "/rosout", on_log, qos)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(listener)
    try:
        deadline = time.monotonic() + 5
        while listener.count_publishers("/rosout") == 0 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        logging.getLogger("egoreg_ros.localizer").warning("a library warning %d", 42)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
            with lock:
                hits = [g for g in got if "a library warning 42" in g[2]]
            if hits:
                break
        assert hits, got
        name, level, msg = hits[0]
        assert name == "egoreg_localizer" and level == Log.WARN and msg.startswith("[egoreg_ros.localizer]")
    finally:
        node.close()
        listener.destroy_node()
        ctx.try_shutdown()
    assert logging.getLogger("egoreg_ros").propagate       # the CLI's console logging is back
