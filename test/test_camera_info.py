"""CameraInfo fields -> intrinsics, and undistortion against OpenCV's own functions."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from egoreg_ros.io.camera_info import CameraInfoError, Undistorter, camera_info_fields, intrinsics_from_camera_info
from egoreg_ros.geometry import CameraPose

K9 = [300.0, 0.0, 159.5, 0.0, 310.0, 119.5, 0.0, 0.0, 1.0]


def test_fields_round_trip():
    cam = CameraPose("c", 320, 240, 300.0, 310.0, 159.5, 119.5)
    f = camera_info_fields(cam)
    assert f["p"].reshape(3, 4)[:, :3].tolist() == cam.K.tolist() and f["d"].tolist() == [0.0] * 5
    intr = intrinsics_from_camera_info(f["width"], f["height"], f["k"], f["d"], f["distortion_model"])
    assert (intr.camera.fx, intr.camera.fy, intr.camera.cx, intr.camera.cy) == (300.0, 310.0, 159.5, 119.5)
    assert not intr.has_distortion and not intr.can_undistort


@pytest.mark.parametrize("bad,match", [((320, 240, [0.0] * 9), "not calibrated"),
                                       ((0, 240, K9), "no image size"),
                                       ((320, 240, K9[:6]), "9 values"),
                                       ((320, 240, [300.0, 0, 500, 0, 300, 120, 0, 0, 1]), "principal point"),
                                       ((320, 240, [300.0, 0, 160, 0, float("nan"), 120, 0, 0, 1]),
                                        "not calibrated")])
def test_unusable_camera_info(bad, match):
    with pytest.raises(CameraInfoError, match=match):
        intrinsics_from_camera_info(*bad)


def test_undistortion_models_match_opencv():
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 256, (240, 320), dtype=np.uint8), (7, 7), 2)
    K = np.array(K9).reshape(3, 3)
    D = [-0.25, 0.08, 0.001, 0.0005, -0.01]
    out = Undistorter(intrinsics_from_camera_info(320, 240, K9, D, "plumb_bob"))(img)
    ref = cv2.undistort(img, K, np.array(D))
    assert np.abs(out.astype(int) - ref)[10:-10, 10:-10].mean() < 1.0
    Df = [0.05, -0.01, 0.002, 0.0]
    out = Undistorter(intrinsics_from_camera_info(320, 240, K9, Df, "equidistant"))(img)
    ref = cv2.fisheye.undistortImage(img, K, np.array(Df), Knew=K)
    assert np.abs(out.astype(int) - ref)[10:-10, 10:-10].mean() < 1.0
    odd = intrinsics_from_camera_info(320, 240, K9, [0.1, 0.2], "some_vendor_model")
    assert odd.has_distortion and not odd.can_undistort
    with pytest.raises(CameraInfoError):
        Undistorter(odd)
