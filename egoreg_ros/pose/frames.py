"""Frames of the published pose (REP-105): the camera's pose in the map carried to a base frame
through a static extrinsic, and the map -> odom correction. No ROS import.

Conventions: a transform ``a_from_b`` is a 4x4 matrix taking points in frame b to frame a; a ROS
transform "parent -> child" with translation t and rotation q *is* ``parent_from_child`` (the
child's origin and axes in the parent). ``base_to_camera`` = [x, y, z, qx, qy, qz, qw] is the
camera optical frame in the base frame, ``base_from_camera`` (the order
``static_transform_publisher`` takes, quaternion x, y, z, w).

* base pose: ``map_from_base = map_from_camera @ inv(base_from_camera)``;
* its covariance (ROS order: position error, then a rotation about the map-frame axes, as
  :mod:`egoreg_ros.pose.covariance` publishes the camera's): the rotation error is the same
  and the position error of the base origin, ``d`` away from the camera centre, gains
  ``dtheta x d``: ``J = [[I, -[d]x], [0, I]]``, ``C_base = J C_cam J^T``;
* odometry (AMCL, RTAB-Map): ``map_from_odom = map_from_base @ inv(odom_from_base)``, so that
  ``map_from_odom @ odom_from_base`` is the localized base pose while odom -> base stays smooth.
"""
from __future__ import annotations

import numpy as np

from ..geometry import quat_to_rotmat, rotmat_to_quat, skew


def matrix(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64)
    T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


def from_xyz_xyzw(xyzq) -> np.ndarray:
    """[x, y, z, qx, qy, qz, qw] (ROS order) -> 4x4 ``parent_from_child``; the quaternion is normalised."""
    v = np.asarray(xyzq, dtype=np.float64).reshape(-1)
    if v.size != 7:
        raise ValueError(f"expected [x, y, z, qx, qy, qz, qw], got {v.size} values")
    q = v[[6, 3, 4, 5]]
    return matrix(quat_to_rotmat(q / np.linalg.norm(q)), v[:3])


def from_pose(position, qvec_wxyz) -> np.ndarray:
    """A pose (position, quaternion (qw, qx, qy, qz)) -> 4x4 ``parent_from_child``."""
    return matrix(quat_to_rotmat(qvec_wxyz), position)


def to_pose(T) -> tuple[np.ndarray, np.ndarray]:
    """4x4 -> (translation, quaternion (qw, qx, qy, qz))."""
    T = np.asarray(T, dtype=np.float64)
    return T[:3, 3].copy(), rotmat_to_quat(T[:3, :3])


def inverse(T) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    R = T[:3, :3]
    return matrix(R.T, -R.T @ T[:3, 3])


def map_from_base(map_from_camera, base_from_camera) -> np.ndarray:
    return np.asarray(map_from_camera, dtype=np.float64) @ inverse(base_from_camera)


def map_from_odom(map_from_base_T, odom_from_base) -> np.ndarray:
    return np.asarray(map_from_base_T, dtype=np.float64) @ inverse(odom_from_base)


def covariance_at_offset(cov, offset) -> np.ndarray:
    """A pose covariance (ROS order, rotation about the map axes) moved from a frame's origin to a
    point ``offset`` away from it (map-frame vector, e.g. base origin minus camera centre)."""
    J = np.eye(6)
    J[:3, 3:] = -skew(np.asarray(offset, dtype=np.float64))
    out = J @ np.asarray(cov, dtype=np.float64) @ J.T
    return 0.5 * (out + out.T)


def base_pose(position, qvec_wxyz, cov, base_from_camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The camera's published pose (map frame) and covariance -> the base frame's."""
    T = map_from_base(from_pose(position, qvec_wxyz), base_from_camera)
    p, q = to_pose(T)
    return p, q, covariance_at_offset(cov, p - np.asarray(position, dtype=np.float64))
