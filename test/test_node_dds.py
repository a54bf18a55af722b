"""The egoreg_localizer node over real DDS: node and ``egoreg bag play`` in subprocesses, this
process subscribing like an AR app (test/ros_harness.py). The node runs with test doubles for
the localizer and front end (test/fake_localizer_node.py) except where the real start-up
path is the subject."""
from __future__ import annotations

import signal
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytestmark = [pytest.mark.ros, pytest.mark.slow]

import ros_harness as H  # noqa: E402
from fake_localizer_node import FakeLocalizer, read_record  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from egoreg_ros.io.bag import BagWriter  # noqa: E402
from egoreg_ros.geometry import CameraPose  # noqa: E402
from egoreg_ros.io.cameras import write_cameras_csv  # noqa: E402
from egoreg_ros.io.image_codec import encode_compressed  # noqa: E402
from egoreg_ros.pose.covariance import published_pose_covariance  # noqa: E402

W, H_ = 96, 72
FX = 81.0


@pytest.fixture
def ros_domain():
    return H.allocate_domain_id()


def _trajectory(n):
    cams = []
    for i in range(n):
        q = Rotation.from_rotvec([0.05 * i, 0.5, -0.01 * i]).as_quat()[[3, 0, 1, 2]]
        cams.append(CameraPose(f"frame_{i:04d}.png", W, H_, FX, FX, 47.5, 35.5, q, np.array([0.1 * i, 0.2, 1.5])))
    return cams


def test_poses_carry_image_stamps_and_match_ground_truth(tmp_path, ros_domain):
    """Raw bgr8 frames (reliable image QoS); no CameraInfo for the first 10 frames; one unknown encoding."""
    n, first_info, odd = 45, 10, 20
    cams = _trajectory(n)
    write_cameras_csv(tmp_path / "poses.csv", cams)
    stamps = []
    with BagWriter(tmp_path / "bag", encoding="bgr8") as w:
        for i, (name, img) in enumerate(H.tagged_frames(n, W, H_)):
            stamp = 1_000 * 10**9 + i * 33_333_333
            stamps.append(stamp)
            if i >= first_info:
                w.write_camera_info(stamp, cams[i])
            if i == odd:
                w.write_image_message(stamp, encoding="yuv422", width=W, height=H_, step=2 * W,
                                      data=bytes(2 * W * H_))
            else:
                w.write_image(stamp, img, name)
            w.write_ground_truth(stamp, cams[i])
    params = {"max_registration_rate": 0.0, "path_max_length": 5, "map_frame_id": "site_map",
              "image_reliable": True}
    record = tmp_path / "record.txt"
    run = H.run_fake_replay(tmp_path / "bag", params, ros_domain,
                            env={"FAKE_POSES_CSV": tmp_path / "poses.csv", "FAKE_EXPECT_FX": FX,
                                 "FAKE_RECORD": record})
    assert run.play_rc == 0, run.play_log
    assert run.node_rc == 0, run.node_log
    assert "Traceback" not in run.node_log
    rec = read_record(record)
    # what the node received is what these assertions are about: a loaded machine may lose frames
    # (a bounded queue), never may the node publish a wrong pose or lose count of one
    pushed = [st for st, _, _ in rec.pushed]
    assert pushed and not rec.push_failed, run.node_log
    # Which frames wait for the first CameraInfo depends on the order in which the executor takes
    # the two topics' callbacks: on a loaded machine an image stamped before the first CameraInfo
    # may be taken after it, and then uses it (a stress pass failed on this). Load-independent:
    # the undecodable frame never reaches the front end, every frame that does is registered with
    # the CameraInfo's fx (FAKE_EXPECT_FX: none failed), and the counts below add up.
    assert set(pushed) <= set(stamps) - {stamps[odd]}
    for st, tag, _ in rec.pushed:
        assert stamps[tag] == st                                      # the image of that stamp

    got = [p.stamp_ns for p in run.poses]
    assert got, run.node_log
    assert set(got) <= set(pushed)           # never a frame without intrinsics, never the undecodable one
    assert got == sorted(got)
    m = H.match_ground_truth(run.poses, run.ground_truth)     # /ground_truth is reliable, kept as recorded
    assert m["unmatched"] == 0 and m["position_m"].max() < 1e-9 and m["rotation_deg"].max() < 1e-5
    expected_cov = published_pose_covariance(cams[0].qvec, cams[0].tvec, FakeLocalizer(None).covariance)
    for p in run.poses:
        assert p.frame_id == "site_map"
        i = stamps.index(p.stamp_ns)
        np.testing.assert_allclose(p.covariance, published_pose_covariance(
            cams[i].qvec, cams[i].tvec, FakeLocalizer(None).covariance), rtol=1e-9, atol=1e-15)
    assert len(got) < 2 or not np.allclose(expected_cov, run.poses[-1].covariance)   # it depends on the pose
    assert run.path_lengths and max(run.path_lengths) == min(len(got), 5)

    d = run.diagnostics[-1]
    assert d.level == 0, d
    v = run.counters()
    assert v["frames_front_end"] == len(pushed)
    assert v["frames_decode_failed"] <= 1 and v["frames_waiting_for_camera_info"] <= first_info + 1, v
    # every received frame is accounted for: undecodable, waiting for CameraInfo, or in the front end
    assert v["frames_received"] == (v["frames_decode_failed"] + v["frames_waiting_for_camera_info"]
                                    + v["frames_front_end"]), v
    assert v["registered"] == len(got) == v["registrations"] and v["failed"] == 0
    assert v["registered"] + v["frames_dropped"] == v["frames_front_end"]
    assert {int(n) for n, *_ in rec.localized} == set(got)
    if v["frames_waiting_for_camera_info"]:
        assert "no CameraInfo received on /camera/camera_info yet" in run.node_log
    if v["frames_decode_failed"]:
        assert "unsupported image encoding 'yuv422'" in run.node_log


def test_slow_localizer_drops_frames_and_corrupt_frames_are_survived(tmp_path, ros_domain):
    """Compressed jpeg with corrupt frames, a front-end exception, intrinsics from parameters, a 0.25 s
    localizer, SIGTERM."""
    n, corrupt = 60, {5, 17, 30}
    cams = _trajectory(n)
    write_cameras_csv(tmp_path / "poses.csv", cams)
    with BagWriter(tmp_path / "bag", encoding="mono8", compressed="jpeg") as w:
        for i, (name, img) in enumerate(H.tagged_frames(n, W, H_)):
            stamp = 2_000 * 10**9 + i * 33_333_333
            if i in corrupt:
                data = b"\xff\xd8\xff\xe0 truncated" if i == 5 else encode_compressed(img, "jpeg")[:40].tobytes()
                w.write_compressed_message(stamp, "jpeg", data)
            else:
                w.write_image(stamp, img, name)
    params = {"compressed": True, "camera_fx": FX, "max_registration_rate": 0.0}
    record = tmp_path / "record.txt"
    run = H.run_fake_replay(tmp_path / "bag", params, ros_domain, stop_signal=signal.SIGTERM,
                            env={"FAKE_POSES_CSV": tmp_path / "poses.csv", "FAKE_EXPECT_FX": FX,
                                 "FAKE_DELAY_S": 0.25, "FAKE_PRUNE_EVERY": 4, "FAKE_FRONTEND_FAIL_AT": 40,
                                 "FAKE_RECORD": record})
    assert run.node_rc == 0, run.node_log
    assert "Traceback" not in run.node_log
    v = run.counters()
    rec = read_record(record)
    tags = [tag for _, tag, _ in rec.pushed]
    # the corrupt frames that arrived were counted and skipped, none reached the front end; every
    # frame received was undecodable, rejected by the failing front end, or taken by it
    assert not set(tags) & corrupt and len(set(tags)) == len(tags)
    assert v["frames_decode_failed"] <= len(corrupt)
    assert v["frames_front_end"] == len(rec.pushed) and v["frames_rejected"] == len(rec.push_failed) <= 1
    assert v["frames_received"] == v["frames_decode_failed"] + v["frames_rejected"] + v["frames_front_end"], v
    if v["frames_decode_failed"]:
        assert "cannot decode compressed image" in run.node_log
    if rec.push_failed:
        assert rec.push_failed[0][1] == 40 and "front end failed on frame" in run.node_log
    assert v["frames_pruned"] == v["frames_front_end"] // 4
    # the executor kept taking frames while the 0.25 s registrations ran (a blocked executor would
    # push no frame during a registration), and the frames that came meanwhile were dropped
    assert rec.localized, run.node_log
    assert any(t0 < t < t1 for _, _, t in rec.pushed for _, _, t0, t1 in rec.localized), rec
    assert v["frames_dropped"] >= 1
    assert v["registrations"] == len(rec.localized)
    assert v["registrations"] + v["frames_dropped"] == v["frames_front_end"] - v["frames_pruned"]
    assert len(run.poses) == v["registered"] == v["registrations"]
    m = H.match_ground_truth(run.poses, {})
    assert m["unmatched"] == len(run.poses)           # no /ground_truth in this bag


def _real_node(args, ros_domain, timeout=60):
    return subprocess.run([sys.executable, "-m", "egoreg_ros.ros.node", *args], env=H.ros_env(ros_domain),
                          capture_output=True, text=True, timeout=timeout, cwd=str(H.REPO))


def test_missing_map_exits_non_zero_with_a_clear_message(tmp_path, ros_domain):
    missing = tmp_path / "no_such_map"
    r = _real_node(["--ros-args", "--params-file", str(H.REPO / "config" / "localizer.yaml"),
                    "-p", f"map_path:={missing}"], ros_domain)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    errors = [ln for ln in r.stderr.splitlines() if "error" in ln.lower()]
    assert len(errors) == 1 and errors[0].startswith("egoreg_localizer: error:") and str(missing) in errors[0]


def test_damaged_map_exits_non_zero_with_a_clear_message(tmp_path, ros_domain):
    from mapfactory import Scene
    m = Scene(seed=2, n_points=300, n_db=3).write_map(tmp_path / "map")
    (m / "features" / "sift" / "descriptors.npy").write_bytes(b"truncated")
    r = _real_node(["--ros-args", "-p", f"map_path:={m}"], ros_domain)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "egoreg_localizer: error:" in r.stderr and "damaged map" in r.stderr


def test_bad_parameters_and_arguments_exit_non_zero_with_a_clear_message(ros_domain):
    r = _real_node(["--ros-args", "-p", "method:=bogus"], ros_domain)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "egoreg_localizer: error: bad parameter: unknown method 'bogus'" in r.stderr
    r = _real_node(["--ros-args", "-p", "ratio:=abc"], ros_domain)
    assert r.returncode == 2 and "bad parameter" in r.stderr and "Traceback" not in r.stderr
    r = _real_node(["--ros-args", "--params-file", "/nonexistent/localizer.yaml"], ros_domain)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "egoreg_localizer: error:" in r.stderr and "/nonexistent/localizer.yaml" in r.stderr
    r = _real_node(["--frobnicate"], ros_domain)
    assert r.returncode == 2 and "unexpected arguments" in r.stderr
    r = _real_node(["--help"], ros_domain)
    assert r.returncode == 0 and "map_path" in r.stdout and "keypoint_noise_px" in r.stdout
