"""Camera intrinsics from ``sensor_msgs/CameraInfo`` fields, and lens undistortion; no ROS import.

A CameraInfo's K uses the OpenCV pixel convention (first pixel centre at (0, 0)), as
:class:`~egoreg_ros.geometry.CameraPose` does, so fx, fy, cx, cy are taken over unchanged.

Distortion: registration models the query camera as a pinhole. When D is non-zero and the
model is one OpenCV implements (``plumb_bob``, ``rational_polynomial``, ``equidistant``),
:class:`Undistorter` remaps each frame to the undistorted pinhole image with the same K, so
the pose is that of the same camera; any other model with a non-zero D is used as a pinhole
(the caller warns once). The rosbag2 reader and the node both use these functions.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import CameraPose

UNDISTORTABLE_MODELS = ("plumb_bob", "rational_polynomial", "equidistant")


class CameraInfoError(ValueError):
    """A CameraInfo that gives no usable intrinsics (uncalibrated, zero size...)."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics (``camera``'s pose fields unused) plus the lens distortion."""
    camera: CameraPose
    distortion_model: str = ""
    distortion: tuple = ()

    @property
    def key(self) -> tuple:
        """Everything that defines the camera model (for change detection)."""
        c = self.camera
        return (c.width, c.height, c.fx, c.fy, c.cx, c.cy, self.distortion_model, self.distortion)

    @property
    def has_distortion(self) -> bool:
        return any(abs(v) > 0.0 for v in self.distortion)

    @property
    def can_undistort(self) -> bool:
        return self.has_distortion and self.distortion_model in UNDISTORTABLE_MODELS


def intrinsics_from_camera_info(width: int, height: int, k, d=(), distortion_model: str = "",
                                name: str = "") -> Intrinsics:
    """CameraInfo fields (K row-major 9 values, D, distortion_model) -> :class:`Intrinsics`."""
    k = np.asarray(k, dtype=np.float64).reshape(-1)
    if k.size != 9:
        raise CameraInfoError(f"CameraInfo K must have 9 values, got {k.size}")
    fx, fy, cx, cy = k[0], k[4], k[2], k[5]
    if int(width) <= 0 or int(height) <= 0:
        raise CameraInfoError(f"CameraInfo has no image size ({width}x{height})")
    if not (fx > 0 and fy > 0) or not np.all(np.isfinite(k)):
        raise CameraInfoError(f"CameraInfo K has no focal length (fx={fx}, fy={fy}): camera not calibrated")
    if not (-0.5 <= cx <= int(width) - 0.5 and -0.5 <= cy <= int(height) - 0.5):
        raise CameraInfoError(f"CameraInfo principal point ({cx:g}, {cy:g}) is outside the {width}x{height} "
                              f"image (K is row-major: fx 0 cx / 0 fy cy / 0 0 1)")
    cam = CameraPose(name=name, width=int(width), height=int(height),
                     fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy))
    return Intrinsics(cam, str(distortion_model or ""), tuple(float(v) for v in np.asarray(d).reshape(-1)))


def intrinsics_from_msg(msg, name: str = "") -> Intrinsics:
    """A ``sensor_msgs/CameraInfo`` (rclpy or rosbags message) -> :class:`Intrinsics`."""
    return intrinsics_from_camera_info(msg.width, msg.height, msg.k, msg.d, msg.distortion_model, name)


def camera_info_fields(camera: CameraPose, distortion=(), distortion_model: str = "plumb_bob") -> dict:
    """The CameraInfo fields describing ``camera`` (an unrectified pinhole: R = I, P = [K | 0])."""
    K = camera.K
    P = np.zeros((3, 4))
    P[:, :3] = K
    d = np.zeros(5) if len(distortion) == 0 else np.asarray(distortion, dtype=np.float64)
    return {"width": int(camera.width), "height": int(camera.height), "distortion_model": distortion_model,
            "d": d, "k": K.reshape(-1).copy(), "r": np.eye(3).reshape(-1), "p": P.reshape(-1)}


class Undistorter:
    """Remaps frames of a distorted camera to the pinhole image with the same K."""

    def __init__(self, intrinsics: Intrinsics):
        import cv2
        if not intrinsics.can_undistort:
            raise CameraInfoError(f"cannot undistort distortion model {intrinsics.distortion_model!r}")
        cam = intrinsics.camera
        K, D = cam.K, np.asarray(intrinsics.distortion, dtype=np.float64)
        size = (int(cam.width), int(cam.height))
        if intrinsics.distortion_model == "equidistant":
            self._maps = cv2.fisheye.initUndistortRectifyMap(K, D[:4], np.eye(3), K, size, cv2.CV_16SC2)
        else:
            self._maps = cv2.initUndistortRectifyMap(K, D, None, K, size, cv2.CV_16SC2)
        self.size = size

    def __call__(self, gray: np.ndarray) -> np.ndarray:
        import cv2
        if (gray.shape[1], gray.shape[0]) != self.size:
            raise ValueError(f"image is {gray.shape[1]}x{gray.shape[0]}, the camera {self.size[0]}x{self.size[1]}")
        return cv2.remap(gray, self._maps[0], self._maps[1], cv2.INTER_LINEAR)
