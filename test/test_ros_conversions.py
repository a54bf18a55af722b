"""rclpy messages in and out (no DDS): decoding real rclpy messages, building the published ones."""
from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("rclpy")
pytestmark = [pytest.mark.ros]
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from sensor_msgs.msg import CameraInfo, CompressedImage, Image  # noqa: E402

from egoreg_ros.io.camera_info import intrinsics_from_msg  # noqa: E402
from egoreg_ros.geometry import CameraPose  # noqa: E402
from egoreg_ros.io.image_codec import gray_from_compressed_msg, gray_from_image_msg  # noqa: E402
from egoreg_ros.ros.status import StatusReport  # noqa: E402
from egoreg_ros.pose.covariance import published_pose_covariance  # noqa: E402
from egoreg_ros.ros.conversions import UNKNOWN_VARIANCE, diagnostic_array, pose_msg, pose_stamped  # noqa: E402


def test_rclpy_image_messages_decode():
    bgr = np.random.default_rng(0).integers(0, 256, (6, 9, 3), dtype=np.uint8)
    m = Image(height=6, width=9, encoding="bgr8", step=27, data=bgr.tobytes())
    np.testing.assert_array_equal(gray_from_image_msg(m), cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))
    ok, png = cv2.imencode(".png", bgr)
    c = CompressedImage(format="png", data=png.tobytes())
    # libpng's own colour-to-grey conversion rounds differently from cvtColor's by at most 1
    diff = gray_from_compressed_msg(c).astype(int) - cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    assert np.abs(diff).max() <= 1


def test_camera_info_message_to_intrinsics():
    info = CameraInfo(width=640, height=480, distortion_model="plumb_bob", d=[0.0] * 5,
                      k=[500.0, 0.0, 319.5, 0.0, 501.0, 239.5, 0.0, 0.0, 1.0])
    intr = intrinsics_from_msg(info)
    c = intr.camera
    assert (c.width, c.height, c.fx, c.fy, c.cx, c.cy) == (640, 480, 500.0, 501.0, 319.5, 239.5)
    assert not intr.has_distortion
    info.d = [-0.1, 0.01, 0.0, 0.0, 0.0]
    assert intrinsics_from_msg(info).can_undistort
    with pytest.raises(ValueError, match="not calibrated"):
        intrinsics_from_msg(CameraInfo(width=640, height=480))        # all-zero K


def test_pose_message_is_the_camera_pose_in_the_map():
    R = Rotation.from_rotvec([0.2, -0.4, 1.0])
    q_cw = R.as_quat()[[3, 0, 1, 2]]
    t = np.array([0.3, -1.2, 2.5])
    cov = np.diag([1e-6, 2e-6, 3e-6, 1e-4, 2e-4, 3e-4])
    res = SimpleNamespace(success=True, qvec=q_cw, tvec=t, covariance=cov)
    msg = pose_msg(res, 1_700_000_123_456_789_012, "map", keypoint_noise_px=0.7)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1_700_000_123, 456_789_012)
    assert msg.header.frame_id == "map"
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    np.testing.assert_allclose([p.x, p.y, p.z], CameraPose("", 1, 1, 1, 1, 0, 0, q_cw, t).center, atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix(), R.as_matrix().T, atol=1e-12)
    np.testing.assert_allclose(np.array(msg.pose.covariance).reshape(6, 6),
                               published_pose_covariance(q_cw, t, cov, 0.7), rtol=1e-12)
    assert pose_stamped(msg).pose.position.x == p.x
    res.covariance = None
    unknown = np.array(pose_msg(res, 0, "map").pose.covariance).reshape(6, 6)
    np.testing.assert_array_equal(unknown, np.diag(np.full(6, UNKNOWN_VARIANCE)))


def test_diagnostic_array():
    from builtin_interfaces.msg import Time
    arr = diagnostic_array(StatusReport(1, "waiting", [("frames_dropped", "3")]), Time(sec=5), "egoreg: x", "/cam")
    s = arr.status[0]
    assert s.level == DiagnosticStatus.WARN and s.message == "waiting" and s.hardware_id == "/cam"
    assert [(kv.key, kv.value) for kv in s.values] == [("frames_dropped", "3")]
