"""``egoreg bag play`` over real DDS: message types, recorded timing scaled by --rate, --restamp, --topics."""
from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytestmark = [pytest.mark.ros, pytest.mark.slow]

import ros_harness as H  # noqa: E402

from egoreg_ros.io.bag import write_bag  # noqa: E402
from egoreg_ros.ros.player import shift_stamp  # noqa: E402
from egoreg_ros.geometry import CameraPose  # noqa: E402


class ImageListener:
    """Subscribes reliably (the player offers reliable, keep-last 10), depth 100: frames are lost
    only if the player is far behind, which the tests tolerate."""

    def __init__(self, domain_id):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CameraInfo, Image
        qos_profile_sensor_data = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node("listener", context=self.ctx)
        self.images, self.infos = [], []
        self.node.create_subscription(Image, "/camera/image_raw",
                                      lambda m: self.images.append((time.monotonic(), m)), qos_profile_sensor_data)
        self.node.create_subscription(CameraInfo, "/camera/camera_info",
                                      lambda m: self.infos.append(m), qos_profile_sensor_data)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.t = threading.Thread(target=self._spin, daemon=True)
        self.t.start()

    def _spin(self):
        try:
            while self.ctx.ok():
                self.ex.spin_once(timeout_sec=0.05)
        except Exception:
            pass

    def close(self):
        self.ctx.try_shutdown()
        self.t.join(5)


def _stamp(m):
    return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("play")
    frames = list(H.tagged_frames(20, 64, 48))
    write_bag(d / "bag", frames, intrinsics=CameraPose("", 0, 0, 50.0, 50.0, 31.5, 23.5), rate_hz=10.0,
              start_ns=3 * 10**9, encoding="mono8")
    return d / "bag", frames


def _play(bag_path, domain, *args):
    cmd = [sys.executable, "-m", "egoreg_ros", "bag", "play", str(bag_path), "--wait-for-subscribers", "1",
           "--wait-timeout", "15", *args]
    return subprocess.run(cmd, env=H.ros_env(domain), capture_output=True, text=True, timeout=120)


def test_play_keeps_types_content_and_scaled_timing(bag):
    bag_path, frames = bag
    domain = H.allocate_domain_id()
    lis = ImageListener(domain)
    try:
        r = _play(bag_path, domain, "--rate", "4")
        assert r.returncode == 0, r.stderr
        deadline = time.monotonic() + 10
        while len(lis.images) < 20 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        lis.close()
    assert len(lis.images) >= 10 and lis.infos, (len(lis.images), len(lis.infos))
    stamps = [_stamp(m) for _, m in lis.images]
    assert all((s - 3 * 10**9) % 100_000_000 == 0 for s in stamps)          # recorded stamps, unchanged
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    for _, m in lis.images:
        i = (_stamp(m) - 3 * 10**9) // 100_000_000
        np.testing.assert_array_equal(np.frombuffer(bytes(m.data), np.uint8).reshape(48, 64), frames[i][1])
    assert lis.infos[0].k[0] == 50.0
    # 10 Hz recorded, played at x4: 19 gaps of 25 ms. The player sleeps until each message is due,
    # so its own playing time (printed; it includes a 0.3 s pause for the last deliveries) is never
    # shorter than that, whatever the load; one that ignored --rate would take 1.9 s + 0.3 s.
    # Timed by the player, not by the listener's callbacks, which a loaded machine delays unevenly.
    import re
    played = re.search(r"in ([0-9.]+) s", r.stdout)
    assert played, r.stdout
    assert 19 * 0.025 + 0.3 - 0.01 <= float(played.group(1)) < 19 * 0.1 + 0.3, r.stdout


def test_restamp_and_topic_selection(bag):
    bag_path, _ = bag
    domain = H.allocate_domain_id()
    lis = ImageListener(domain)
    try:
        t0 = time.time_ns()
        r = _play(bag_path, domain, "--restamp", "--rate", "4", "--topics", "/camera/image_raw")
        assert r.returncode == 0, r.stderr
        time.sleep(0.5)
    finally:
        lis.close()
    assert lis.images and not lis.infos                                     # camera_info not played
    stamps = np.array([_stamp(m) for _, m in lis.images])
    assert t0 < stamps[0] < time.time_ns()                                  # shifted to 'now'
    gaps = np.diff(stamps)                     # spacing kept (a gap of 2 or more: a frame not delivered)
    assert np.all(gaps > 0) and np.all(gaps % 100_000_000 == 0)
    r = _play(bag_path, domain, "--topics", "/nope")
    assert r.returncode == 2 and "has no topic(s) /nope" in r.stderr and "Traceback" not in r.stderr


def test_shift_stamp_rewrites_only_the_header_stamp():
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    msg = T["geometry_msgs/msg/PoseStamped"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=7, nanosec=900_000_000),
                                        frame_id="map"),
        pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0),
                                         orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
    raw = ts.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped")
    out = ts.deserialize_cdr(shift_stamp(bytes(raw), 250_000_000), "geometry_msgs/msg/PoseStamped")
    assert (out.header.stamp.sec, out.header.stamp.nanosec) == (8, 150_000_000)
    assert out.header.frame_id == "map" and out.pose.position.z == 3.0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_play_stops_cleanly_on_signals(bag, sig):
    """The signal goes out once the first frame has been received (the player is mid-bag: 20
    frames at 10 Hz played at x0.25 take 8 s), not after a fixed sleep that races start-up."""
    bag_path, _ = bag
    domain = H.allocate_domain_id()
    lis = ImageListener(domain)
    p = H.start_bag_play(domain, bag_path, rate=0.25, wait_for_subscribers=1, wait_timeout=30)
    try:
        deadline = time.monotonic() + 60
        while not lis.images and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert lis.images and p.poll() is None, p.log()
        rc = p.stop(sig, timeout=30)
        assert rc == 130, p.log()
        assert "interrupted after" in p.stderr and "Traceback" not in p.stderr
        assert len(lis.images) < 20
    finally:
        p.close()
        lis.close()
