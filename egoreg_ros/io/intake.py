"""Frame intake: which intrinsics a frame is registered with, and the frame as registration sees it. No ROS.

One object, :class:`FrameIntake`, used by the node (:mod:`egoreg_ros.ros.node`), offline bag
reading (:func:`egoreg_ros.io.bag.iter_bag_frames`) and offline registration
(:func:`egoreg_ros.registration.register_frames`), so that the three apply the same rules:

1. **Fixed intrinsics** (the node's ``camera_fx`` ... parameters, a cameras file given to
   ``egoreg register``) win: CameraInfo is then ignored, frames are used as they come (not
   undistorted: fixed intrinsics describe the frames as delivered), and a frame the fixed source
   has no intrinsics for is skipped.
2. Otherwise the **latest CameraInfo** (:meth:`FrameIntake.camera_info`): a change of the camera
   model (size, K, distortion) replaces it; a lens distortion that OpenCV implements is
   undistorted to the same K (:class:`~egoreg_ros.io.camera_info.Undistorter`), any other is
   used as a pinhole; each change is logged once.
3. Otherwise intrinsics the frame carries from its source (already through an intake).
4. Otherwise a **guess** when allowed (offline photos: PnP then refines the focal length;
   ``known=False``), or the frame **waits** (the node before its first CameraInfo).

Then the size check: a frame whose size differs from its intrinsics is skipped with the reason.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from ..geometry import CameraPose
from .camera_info import CameraInfoError, Intrinsics, Undistorter, intrinsics_from_msg

log = logging.getLogger(__name__)

OK, WAITING, SKIPPED = "ok", "waiting", "skipped"


def guess_intrinsics(name: str, width: int, height: int) -> CameraPose:
    """A pinhole guess (focal 1.2 x the longer side, centred) for frames without calibration;
    PnP then estimates the focal length."""
    f = 1.2 * max(width, height)
    return CameraPose(name, width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)


def intrinsics_lookup(cameras: dict | None) -> Callable[[str], CameraPose | None] | None:
    """name -> intrinsics from a cameras file; a file with a single row (a calibrated rig)
    applies to every frame."""
    if cameras is None:
        return None
    if len(cameras) == 1:
        only = next(iter(cameras.values()))
        return lambda name: replace(only, name=name)
    return cameras.get


def pinhole_from_parameters(fx: float, fy: float = 0.0, cx: float = 0.0,
                            cy: float = 0.0) -> Callable[[str, int, int], CameraPose]:
    """Fixed intrinsics from the node's ``camera_*`` parameters: fy defaults to fx, the principal
    point to the image centre (OpenCV pixel convention), the size to the frame's."""
    def camera(name: str, width: int, height: int) -> CameraPose:
        return CameraPose(name=name, width=width, height=height, fx=fx, fy=fy if fy > 0 else fx,
                          cx=cx if cx > 0 else (width - 1) / 2.0, cy=cy if cy > 0 else (height - 1) / 2.0)
    return camera


@dataclass
class Intake:
    """One frame after intake: ``status`` OK (register ``gray`` with ``camera``), WAITING (no
    intrinsics yet) or SKIPPED (``reason`` says why)."""
    status: str
    gray: np.ndarray | None = None
    camera: CameraPose | None = None
    known: bool = True          # False: ``camera`` is a guess that PnP refines
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.status == OK


class FrameIntake:
    """The intrinsics and the frame for registration, by the rules of the module docstring.

    fixed: ``(name, width, height) -> CameraPose | None`` (see :func:`pinhole_from_parameters`,
        or a cameras-file lookup wrapped by :meth:`from_lookup`); None: intrinsics from CameraInfo.
    guess: use :func:`guess_intrinsics` for a frame with no intrinsics (instead of WAITING).
    undistort: remap frames of a distorted CameraInfo to the pinhole image (False: as they come).
    warn: ``(key, text) -> None`` for the warnings (the node throttles by key); default: this
        module's logger.
    """

    def __init__(self, fixed: Callable[[str, int, int], CameraPose | None] | None = None, *,
                 guess: bool = False, undistort: bool = True,
                 warn: Callable[[str, str], None] | None = None, missing_reason: str = "no intrinsics for this frame"):
        self.fixed = fixed
        self.guess = guess
        self.undistort = undistort
        self._warn = warn or (lambda key, text: log.warning("%s", text))
        self.missing_reason = missing_reason
        self.intrinsics: Intrinsics | None = None
        self._undistorter: Undistorter | None = None
        self.changes = 0                      # CameraInfo models taken (first one included)

    @classmethod
    def from_config(cls, config, **kwargs) -> "FrameIntake":
        """The node's intake: fixed intrinsics when ``camera_fx > 0``, else CameraInfo; frames wait."""
        fixed = None
        if config.camera_fx > 0:
            fixed = pinhole_from_parameters(config.camera_fx, config.camera_fy, config.camera_cx, config.camera_cy)
        return cls(fixed, **kwargs)

    @classmethod
    def from_lookup(cls, lookup: Callable[[str], CameraPose | None] | None, **kwargs) -> "FrameIntake":
        """Offline registration's intake: a cameras-file lookup (name -> intrinsics) is fixed
        intrinsics; without one, CameraInfo or the frame's own, else a guess."""
        fixed = None
        if lookup is not None:
            def fixed(name, width, height):
                return lookup(name)
        kwargs.setdefault("guess", True)
        kwargs.setdefault("missing_reason", "no intrinsics for this frame in the cameras file")
        return cls(fixed, **kwargs)

    # ------------------------------------------------------------ CameraInfo
    @property
    def uses_camera_info(self) -> bool:
        return self.fixed is None

    def camera_info(self, intrinsics: Intrinsics) -> bool:
        """Take a CameraInfo's intrinsics; True if the camera model changed (ignored with fixed intrinsics)."""
        if self.fixed is not None:
            return False
        if self.intrinsics is not None and intrinsics.key == self.intrinsics.key:
            return False
        if intrinsics.has_distortion:
            if intrinsics.can_undistort and self.undistort:
                self._warn("distortion", f"CameraInfo has a {intrinsics.distortion_model} distortion "
                                         f"(D={list(intrinsics.distortion)}): frames are undistorted to K "
                                         "before registration")
            elif not intrinsics.can_undistort:
                self._warn("distortion", f"CameraInfo distortion model {intrinsics.distortion_model!r} is not "
                                         "supported: frames are registered as if undistorted")
        self._undistorter = Undistorter(intrinsics) if self.undistort and intrinsics.can_undistort else None
        self.intrinsics = intrinsics
        self.changes += 1
        return True

    def camera_info_msg(self, msg) -> bool:
        """:meth:`camera_info` from a ``sensor_msgs/CameraInfo`` (rclpy or rosbags); raises
        :class:`~egoreg_ros.io.camera_info.CameraInfoError` for one without usable intrinsics."""
        return self.camera_info(intrinsics_from_msg(msg))

    def reset(self) -> None:
        """Forget the CameraInfo (the next frames wait for a new one)."""
        self.intrinsics, self._undistorter = None, None

    # ------------------------------------------------------------ frames
    def take(self, gray: np.ndarray, name: str = "", camera: CameraPose | None = None) -> Intake:
        """The frame ``gray`` (8-bit, H x W) for registration. ``camera``: intrinsics the frame
        carries from its source (rule 3), used as they are."""
        h, w = gray.shape[:2]
        known = True
        undistorter = None
        if self.fixed is not None:
            cam = self.fixed(name, w, h)
            if cam is None:
                return Intake(SKIPPED, reason=self.missing_reason)
        elif self.intrinsics is not None:
            c = self.intrinsics.camera
            cam = CameraPose(name=name, width=c.width, height=c.height, fx=c.fx, fy=c.fy, cx=c.cx, cy=c.cy)
            undistorter = self._undistorter
        elif camera is not None:
            cam = camera
        elif self.guess:
            cam, known = guess_intrinsics(name, w, h), False
        else:
            return Intake(WAITING, reason="no intrinsics yet")
        if (cam.width, cam.height) != (w, h):
            said = "CameraInfo says" if self.fixed is None and self.intrinsics is not None else "the intrinsics are for"
            return Intake(SKIPPED, camera=cam, reason=f"image is {w}x{h} but {said} {cam.width}x{cam.height}")
        if undistorter is not None:
            gray = undistorter(gray)
        return Intake(OK, gray, cam, known)


__all__ = ["FrameIntake", "Intake", "OK", "WAITING", "SKIPPED", "CameraInfoError", "guess_intrinsics",
           "intrinsics_lookup", "pinhole_from_parameters"]
