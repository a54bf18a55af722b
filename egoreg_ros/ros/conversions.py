"""Building the ROS messages the node publishes (rclpy message types, imported on use).

Decoding incoming messages is not here: :mod:`egoreg_ros.io.image_codec` and
:mod:`egoreg_ros.io.camera_info` read rclpy and rosbags messages alike, with no ROS import.
The pose and its covariance follow :mod:`egoreg_ros.pose.covariance`: the camera optical
frame's pose in the map (x right, y down, z forward), covariance in ROS order with the
rotation error about the map-frame axes.
"""
from __future__ import annotations

import numpy as np

from ..pose.covariance import PYCOLMAP_LOSS_SCALE_PX, published_pose_covariance, world_pose
from ..pose.frames import base_pose, from_xyz_xyzw, to_pose

# Published when pycolmap gave a pose but no covariance: a variance this large means "unknown".
UNKNOWN_VARIANCE = 1e6


def time_msg(stamp_ns: int):
    from builtin_interfaces.msg import Time
    return Time(sec=int(stamp_ns // 10**9), nanosec=int(stamp_ns % 10**9))


def pose_covariance_row_major(result, keypoint_noise_px: float,
                              loss_scale_px: float = PYCOLMAP_LOSS_SCALE_PX) -> list[float]:
    """The 36 covariance values published for ``result`` (a successful PoseResult)."""
    if result.covariance is None or not np.all(np.isfinite(result.covariance)):
        return list(np.diag(np.full(6, UNKNOWN_VARIANCE)).reshape(-1))
    cov = published_pose_covariance(result.qvec, result.tvec, result.covariance, keypoint_noise_px, loss_scale_px)
    return [float(v) for v in cov.reshape(-1)]


def pose_msg(result, stamp_ns: int, frame_id: str, keypoint_noise_px: float = 1.0,
             loss_scale_px: float = PYCOLMAP_LOSS_SCALE_PX, base_from_camera=None):
    """A successful PoseResult (cam_from_world) -> ``geometry_msgs/PoseWithCovarianceStamped``: the
    camera optical frame's pose in ``frame_id``, or with ``base_from_camera`` (4x4, the camera in
    the base frame) the base frame's (:func:`egoreg_ros.pose.frames.base_pose`)."""
    known = result.covariance is not None and np.all(np.isfinite(result.covariance))
    return world_pose_msg(result.qvec, result.tvec, pose_covariance_row_major(result, keypoint_noise_px, loss_scale_px),
                          stamp_ns, frame_id, base_from_camera, covariance_known=known)


def world_pose_msg(qvec_cw, tvec_cw, covariance, stamp_ns: int, frame_id: str, base_from_camera=None,
                   covariance_known: bool = True):
    """cam_from_world + the published 6x6 covariance of the camera pose (map frame, ROS order;
    36 values or a 6x6 array) -> ``geometry_msgs/PoseWithCovarianceStamped`` (a tracked pose of
    the continuous localizer, or a registration); with ``base_from_camera`` the base frame's."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = frame_id
    center, q = world_pose(qvec_cw, tvec_cw)
    cov = np.asarray(covariance, dtype=np.float64).reshape(-1)
    known = covariance_known and cov.size == 36 and bool(np.all(np.isfinite(cov)))
    cov = cov.reshape(6, 6) if known else np.diag(np.full(6, UNKNOWN_VARIANCE))
    if base_from_camera is not None:
        center, q, cov = base_pose(center, q, cov, base_from_camera)
        if not known:
            cov = np.diag(np.full(6, UNKNOWN_VARIANCE))
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z = (float(v) for v in center)
    o.w, o.x, o.y, o.z = (float(v) for v in q)
    msg.pose.covariance = [float(v) for v in np.asarray(cov).reshape(-1)]
    return msg


def transform_stamped(parent: str, child: str, stamp, T):
    """A 4x4 ``parent_from_child`` -> ``geometry_msgs/TransformStamped`` (``stamp``: a Time message)."""
    from geometry_msgs.msg import TransformStamped
    msg = TransformStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = parent
    msg.child_frame_id = child
    t, q = to_pose(T)
    msg.transform.translation.x, msg.transform.translation.y, msg.transform.translation.z = (float(v) for v in t)
    r = msg.transform.rotation
    r.w, r.x, r.y, r.z = (float(v) for v in q)
    return msg


def transform_matrix(transform) -> np.ndarray:
    """``geometry_msgs/Transform`` -> 4x4 ``parent_from_child``."""
    t, r = transform.translation, transform.rotation
    return from_xyz_xyzw([t.x, t.y, t.z, r.x, r.y, r.z, r.w])


def pose_stamped(pose_with_cov):
    """The PoseStamped (for nav_msgs/Path) of a PoseWithCovarianceStamped."""
    from geometry_msgs.msg import PoseStamped
    ps = PoseStamped()
    ps.header = pose_with_cov.header
    ps.pose = pose_with_cov.pose.pose
    return ps


def diagnostic_array(report, stamp, name: str, hardware_id: str):
    """A :class:`~egoreg_ros.ros.status.StatusReport` -> ``diagnostic_msgs/DiagnosticArray``."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    status = DiagnosticStatus()
    status.level = bytes([report.level])
    status.name = name
    status.message = report.message
    status.hardware_id = hardware_id
    status.values = [KeyValue(key=k, value=v) for k, v in report.values]
    arr.status = [status]
    return arr
