"""No lost frames on one machine: 640x480 bgr8 at 30 Hz from a best-effort and from a reliable
publisher reach the node's front end while registrations run (the shipped Fast DDS profile, the
30-deep image queue). The figure is a benchmark (`egoreg bench replay`, docs/BENCHMARKS.md:
150/150 here); this test holds a loose floor only: without the profile and the queue, 23-45 %
of the frames arrived."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

import ros_harness as H  # noqa: E402

from egoreg_ros.geometry import CameraPose  # noqa: E402
from egoreg_ros.io.bag import BagWriter  # noqa: E402

N = 90
FLOOR = 0.75


@pytest.fixture(scope="module")
def vga_bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("vga") / "bgr8"
    cam = CameraPose("", 640, 480, 500.0, 500.0, 319.5, 239.5)
    with BagWriter(out, encoding="bgr8") as w:
        for i, (name, img) in enumerate(H.tagged_frames(N, 640, 480)):
            stamp = 1_000 * 10**9 + i * 33_333_333
            w.write_camera_info(stamp, cam)
            w.write_image(stamp, np.dstack([img] * 3), name)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("qos", ["best_effort", "reliable"])
def test_vga_frames_reach_the_front_end_with_default_parameters(vga_bag, qos):
    run = H.run_fake_replay(vga_bag, {"max_registration_rate": 0.0}, H.allocate_domain_id(), play_qos=qos,
                            env={"FAKE_DELAY_S": 0.1})
    assert run.node_rc == 0 and run.play_rc == 0, run.node_log
    c = run.counters()
    assert c["frames_received"] >= FLOOR * N, c
    assert c["frames_front_end"] >= FLOOR * N - 1, c      # the first image may precede its CameraInfo
    assert c["registrations"] >= 1
