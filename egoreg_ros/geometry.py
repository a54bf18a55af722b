"""Cameras and rotations: :class:`CameraPose` (pinhole intrinsics + world-to-camera pose),
quaternions, rotation matrices, the skew matrix and rotation angles.

Conventions (those of cameras.csv, :mod:`egoreg_ros.io.cameras`): pinhole intrinsics in the
OpenCV pixel convention (centre of the first pixel at (0, 0)) and the world-to-camera pose
``x_cam = R(q) x_world + t``, quaternions (qw, qx, qy, qz). COLMAP/pycolmap put the first
pixel centre at (0.5, 0.5):
:func:`CameraPose.to_pycolmap` and :data:`COLMAP_PIXEL_OFFSET` are the only places where
that half pixel is added; everything else in the package uses the OpenCV convention.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

COLMAP_PIXEL_OFFSET = 0.5


# ---------------------------------------------------------------- rotations
def quat_to_rotmat(q) -> np.ndarray:
    """(qw, qx, qy, qz) -> 3x3 rotation matrix (normalises q)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rotmat_to_quat(R) -> np.ndarray:
    """3x3 rotation matrix -> (qw, qx, qy, qz) with qw >= 0."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def skew(v) -> np.ndarray:
    """The cross-product matrix [v]x of a 3-vector."""
    x, y, z = np.asarray(v, dtype=np.float64).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_angle_deg(R_a, R_b) -> float:
    """Angle (degrees) of the relative rotation R_a^T R_b."""
    c = (np.trace(np.asarray(R_a).T @ np.asarray(R_b)) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


# ---------------------------------------------------------------- camera + pose
@dataclass
class CameraPose:
    """One row of cameras.csv: pinhole intrinsics (OpenCV convention) + world-to-camera pose."""
    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    qvec: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    tvec: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def R(self) -> np.ndarray:
        return quat_to_rotmat(self.qvec)

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates, -R^T t."""
        return -self.R.T @ np.asarray(self.tvec, dtype=np.float64)

    def with_pose(self, qvec, tvec) -> "CameraPose":
        return replace(self, qvec=np.asarray(qvec, dtype=np.float64), tvec=np.asarray(tvec, dtype=np.float64))

    def scaled(self, sx: float, sy: float | None = None) -> "CameraPose":
        """Intrinsics for the image resized by (sx, sy) (pixel-centre aware)."""
        sy = sx if sy is None else sy
        return replace(self, width=int(round(self.width * sx)), height=int(round(self.height * sy)),
                       fx=self.fx * sx, fy=self.fy * sy,
                       cx=(self.cx + 0.5) * sx - 0.5, cy=(self.cy + 0.5) * sy - 0.5)

    def to_pycolmap(self):
        """A pycolmap PINHOLE camera (principal point moved to COLMAP's pixel convention)."""
        import pycolmap
        return pycolmap.Camera(model="PINHOLE", width=int(self.width), height=int(self.height),
                               params=[self.fx, self.fy, self.cx + COLMAP_PIXEL_OFFSET,
                                       self.cy + COLMAP_PIXEL_OFFSET])

    def project(self, X_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project (N,3) world points: returns (N,2) pixels (OpenCV convention) and depths."""
        Xc = np.asarray(X_world, dtype=np.float64) @ self.R.T + np.asarray(self.tvec, dtype=np.float64)
        z = Xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.fx * Xc[:, 0] / z + self.cx, self.fy * Xc[:, 1] / z + self.cy], axis=1)
        return uv, z

    def row(self) -> list:
        """The cameras.csv row (see :data:`egoreg_ros.io.cameras.CAMERA_COLUMNS`)."""
        return [self.name, int(self.width), int(self.height), *map(float, (self.fx, self.fy, self.cx, self.cy)),
                *map(float, self.qvec), *map(float, self.tvec)]
