"""FrameIntake: the one set of rules (fixed intrinsics > CameraInfo > the frame's own > guess or wait,
undistortion, the size check) shared by the node, bag reading and offline registration."""
from __future__ import annotations

import cv2
import numpy as np

from egoreg_ros.geometry import CameraPose
from egoreg_ros.io.bag import BagWriter, bag_frames, iter_bag_frames
from egoreg_ros.io.camera_info import intrinsics_from_camera_info
from egoreg_ros.io.intake import OK, SKIPPED, WAITING, FrameIntake, intrinsics_lookup, pinhole_from_parameters

W, H = 80, 60
K9 = [60.0, 0, 39.5, 0, 61.0, 29.5, 0, 0, 1]
D = [-0.2, 0.05, 0.001, -0.002, 0.0]


def _img(seed=1):
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 256, (H, W), dtype=np.uint8), (5, 5), 1.5)


def test_waits_then_uses_camera_info_and_undistorts_like_opencv():
    warnings = []
    intake = FrameIntake(warn=lambda key, text: warnings.append(text))
    img = _img()
    assert intake.take(img).status == WAITING
    intr = intrinsics_from_camera_info(W, H, K9, D, "plumb_bob")
    assert intake.camera_info(intr) and not intake.camera_info(intr)       # same model: no change
    assert len(warnings) == 1 and "undistorted" in warnings[0]
    got = intake.take(img, "f1")
    assert got.status == OK and got.known and got.camera.name == "f1"
    assert (got.camera.fx, got.camera.fy, got.camera.cx, got.camera.cy) == (60.0, 61.0, 39.5, 29.5)
    expected = cv2.undistort(img, np.array(K9).reshape(3, 3), np.array(D))   # independent path
    assert np.abs(got.gray.astype(int) - expected.astype(int))[5:-5, 5:-5].mean() < 1.0
    # a new model replaces the old one (and is announced once)
    assert intake.camera_info(intrinsics_from_camera_info(W, H, K9, [], "plumb_bob"))
    assert len(warnings) == 1
    np.testing.assert_array_equal(intake.take(img).gray, img)


def test_unsupported_distortion_is_used_as_pinhole_with_one_warning():
    warnings = []
    intake = FrameIntake(warn=lambda key, text: warnings.append(text))
    intake.camera_info(intrinsics_from_camera_info(W, H, K9, [0.1, 0.2], "vendor_model"))
    img = _img()
    np.testing.assert_array_equal(intake.take(img).gray, img)
    assert len(warnings) == 1 and "not supported" in warnings[0]


def test_fixed_intrinsics_win_over_camera_info_and_frames_are_not_undistorted():
    intake = FrameIntake(pinhole_from_parameters(50.0))
    assert not intake.camera_info(intrinsics_from_camera_info(W, H, K9, D, "plumb_bob"))
    img = _img()
    got = intake.take(img)
    np.testing.assert_array_equal(got.gray, img)
    assert (got.camera.fx, got.camera.fy, got.camera.cx, got.camera.cy) == (50.0, 50.0, (W - 1) / 2, (H - 1) / 2)


def test_size_check_and_missing_lookup_skip_with_a_reason():
    intake = FrameIntake()
    intake.camera_info(intrinsics_from_camera_info(W + 2, H, K9))
    got = intake.take(_img())
    assert got.status == SKIPPED and got.reason == f"image is {W}x{H} but CameraInfo says {W + 2}x{H}"
    cams = {"a.png": CameraPose("a.png", W, H, 50, 50, 40, 30), "b.png": CameraPose("b.png", W, H + 1, 50, 50, 40, 30)}
    offline = FrameIntake.from_lookup(intrinsics_lookup(cams))
    assert offline.take(_img(), "a.png").ok
    assert "intrinsics are for" in offline.take(_img(), "b.png").reason
    assert offline.take(_img(), "c.png").reason == "no intrinsics for this frame in the cameras file"


def test_offline_intake_guesses_without_intrinsics():
    got = FrameIntake.from_lookup(None).take(_img(), "x")
    assert got.ok and not got.known and got.camera.fx == 1.2 * W


def test_bag_reading_and_bag_registration_share_the_node_rules(tmp_path):
    """iter_bag_frames, and the bag source + the registration intake, give the frames the node's
    intake gives for the same messages (a distorted CameraInfo after the first frame)."""
    cam = CameraPose("", W, H, 60.0, 61.0, 39.5, 29.5)
    imgs = [_img(i) for i in range(3)]
    with BagWriter(tmp_path / "b", encoding="mono8") as w:
        for i, img in enumerate(imgs):
            if i >= 1:
                w.write_camera_info(i + 1, cam, distortion=np.array(D))
            w.write_image(i + 1, img)
    node_like = FrameIntake()
    expected = []
    for i, img in enumerate(imgs):
        if i >= 1:
            node_like.camera_info(intrinsics_from_camera_info(W, H, cam.K.reshape(-1), D, "plumb_bob"))
        expected.append(node_like.take(img))
    got = list(iter_bag_frames(tmp_path / "b"))
    assert got[0].camera is None and expected[0].status == WAITING
    for g, e in zip(got[1:], expected[1:]):
        np.testing.assert_array_equal(g.gray, e.gray)
        assert g.camera.fx == e.camera.fx
    offline = FrameIntake.from_lookup(None)
    for fr, e in zip(list(bag_frames(tmp_path / "b"))[1:], expected[1:]):
        offline.camera_info(fr.camera_info)
        np.testing.assert_array_equal(offline.take(fr.image, fr.name).gray, e.gray)
