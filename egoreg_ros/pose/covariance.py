"""From pycolmap's cam_from_world pose covariance to the published map-frame pose covariance.

pycolmap's convention (4.2.1, ``estimate_and_refine_absolute_pose(..., return_covariance=True)``),
read from COLMAP's ``RefineAbsolutePose`` and confirmed by Monte Carlo
(test/test_pose_covariance.py, docs/ROS.md):

* the 6x6 matrix is over the tangent space of the cam_from_world parameter block
  ``[quaternion, translation]`` with a ceres product manifold
  ``EigenQuaternionManifold x Euclidean(3)``: order **(rotation, translation)**;
* the rotation perturbation is **left-multiplicative** in the camera frame and a
  **half-angle**: ``R_cw' = Exp(2 delta) R_cw`` (ceres' quaternion plus is
  ``[cos|delta|, sin|delta| delta/|delta|] * q``), the translation perturbation additive,
  ``t_cw' = t_cw + dt``;
* it is ceres' ``(J^T J)^-1`` with unit-variance pixel residuals after the Cauchy loss
  (``AbsolutePoseRefinementOptions.loss_function_scale``, 1 px by default) scaled each
  residual by ``sqrt(rho')``.

Published convention (``geometry_msgs/PoseWithCovariance``, ROS order x, y, z, rot x, rot y,
rot z): the pose is the camera's pose in the map frame (world_from_cam: the camera centre
``c = -R_cw^T t_cw`` and orientation ``R_wc = R_cw^T``); the error is
``c' = c + dp`` and ``R_wc' = Exp(dtheta) R_wc``, i.e. position error and a small rotation
about the **map-frame axes**, both in the map frame, in metres and radians.

Scaling: the published covariance is ``sigma^2 * kappa(sigma, loss scale) * J C J^T`` for an
assumed isotropic Gaussian keypoint noise of ``sigma`` pixels (``keypoint_noise_px``).
``kappa`` (:func:`cauchy_covariance_factor`) corrects for the Cauchy loss: ceres' covariance
of a robustified problem is the inverse of the down-weighted information, while the spread of
the Cauchy M-estimator's result under Gaussian noise is the sandwich ``A^-1 B A^-1``; kappa is
their ratio (1 for sigma much smaller than the loss scale, 0.61 at sigma = loss scale = 1 px).
"""
from __future__ import annotations

import math

import numpy as np

from ..geometry import quat_to_rotmat, rotmat_to_quat, skew

# pycolmap.AbsolutePoseRefinementOptions().loss_function_scale: the Cauchy loss scale of the
# pose refinement (checked against pycolmap by the tests).
PYCOLMAP_LOSS_SCALE_PX = 1.0


def rotvec_to_matrix(v) -> np.ndarray:
    """Rodrigues: rotation vector (axis x angle, radians) -> 3x3 rotation."""
    v = np.asarray(v, dtype=np.float64)
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3) + skew(v)
    k = skew(v / angle)
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def world_pose(qvec_cw, tvec_cw) -> tuple[np.ndarray, np.ndarray]:
    """cam_from_world (qw, qx, qy, qz), t -> (camera centre in the world, world_from_cam quaternion (qw, qx, qy, qz))."""
    R_cw = quat_to_rotmat(qvec_cw)
    center = -R_cw.T @ np.asarray(tvec_cw, dtype=np.float64)
    return center, rotmat_to_quat(R_cw.T)


def apply_pycolmap_perturbation(R_cw: np.ndarray, t_cw: np.ndarray, delta) -> tuple[np.ndarray, np.ndarray]:
    """cam_from_world moved by a pycolmap tangent vector ``delta`` = (rotation (3), translation (3)).

    The convention the pycolmap covariance refers to: ``R' = Exp(2 delta_rot) R``, ``t' = t + delta_t``.
    """
    delta = np.asarray(delta, dtype=np.float64)
    return rotvec_to_matrix(2.0 * delta[:3]) @ R_cw, np.asarray(t_cw, dtype=np.float64) + delta[3:]


def world_pose_jacobian(qvec_cw, tvec_cw) -> np.ndarray:
    """d(dp, dtheta) / d(pycolmap delta): the 6x6 Jacobian of the published error w.r.t. pycolmap's.

    With ``phi = 2 delta_rot``: ``R_wc' = R_wc Exp(-phi) = Exp(-R_wc phi) R_wc`` gives
    ``dtheta = -R_wc phi``; ``c' = -R_wc Exp(-phi) (t + dt)`` gives
    ``dp = -R_wc dt - R_wc [t]x phi`` to first order.
    """
    R_wc = quat_to_rotmat(qvec_cw).T
    t = np.asarray(tvec_cw, dtype=np.float64)
    J = np.zeros((6, 6))
    J[:3, :3] = -2.0 * R_wc @ skew(t)
    J[:3, 3:] = -R_wc
    J[3:, :3] = -2.0 * R_wc
    return J


def world_pose_covariance(qvec_cw, tvec_cw, cov_cam_from_world) -> np.ndarray:
    """pycolmap's 6x6 cam_from_world covariance -> the map-frame pose covariance (ROS order), unscaled."""
    C = np.asarray(cov_cam_from_world, dtype=np.float64)
    if C.shape != (6, 6):
        raise ValueError(f"expected a 6x6 covariance, got {C.shape}")
    J = world_pose_jacobian(qvec_cw, tvec_cw)
    out = J @ C @ J.T
    return 0.5 * (out + out.T)


def _exp_e1(u: float) -> float:
    """exp(u) * E1(u), stable for large u."""
    if u > 40.0:
        return (1 - 1 / u + 2 / u ** 2 - 6 / u ** 3 + 24 / u ** 4 - 120 / u ** 5) / u
    from scipy.special import exp1
    return math.exp(u) * float(exp1(u))


def cauchy_covariance_factor(noise_px: float, loss_scale_px: float = PYCOLMAP_LOSS_SCALE_PX) -> float:
    """kappa: (true covariance) / (noise_px^2 * pycolmap's covariance) under the Cauchy loss.

    For 2D residuals r ~ N(0, sigma^2 I) and ceres' Cauchy loss ``rho(s) = a^2 log(1 + s/a^2)``
    (s = |r|^2, weight ``w = rho' = 1/(1 + s/a^2)``), ceres reports ``(E[w] J^T J)^-1``
    while the estimator's spread is ``A^-1 B A^-1 (J^T J)^-1`` with, per image axis,
    ``A = E[d(w r_x)/d r_x] = E[w + w' s]`` and ``B = E[w^2 r_x^2] = E[w^2 s] / 2``. With ``x = s/a^2 ~ Exp(u)``, ``u = a^2 / (2 sigma^2)``,
    ``g1 = E[1/(1+x)] = u e^u E1(u)`` and ``g2 = E[1/(1+x)^2] = u (1 - g1)``:
    A = g2 and kappa = u g1 (g1 - g2) / g2^2 (-> 1 as sigma/a -> 0).
    """
    if noise_px <= 0:
        raise ValueError("noise_px must be > 0")
    if not math.isfinite(loss_scale_px):
        return 1.0
    u = loss_scale_px ** 2 / (2.0 * noise_px ** 2)
    g1 = u * _exp_e1(u)
    g2 = u * (1.0 - g1)
    return u * g1 * (g1 - g2) / g2 ** 2


def published_pose_covariance(qvec_cw, tvec_cw, cov_cam_from_world, keypoint_noise_px: float = 1.0,
                              loss_scale_px: float = PYCOLMAP_LOSS_SCALE_PX) -> np.ndarray:
    """The covariance published with the pose: map frame, ROS order, scaled to the keypoint noise."""
    scale = keypoint_noise_px ** 2 * cauchy_covariance_factor(keypoint_noise_px, loss_scale_px)
    return scale * world_pose_covariance(qvec_cw, tvec_cw, cov_cam_from_world)


def pycolmap_covariance_from_published(qvec_cw, tvec_cw, cov_published, keypoint_noise_px: float = 1.0,
                                       loss_scale_px: float = PYCOLMAP_LOSS_SCALE_PX) -> np.ndarray:
    """The inverse of :func:`published_pose_covariance`: the cam_from_world covariance (pycolmap's
    convention, unit keypoint noise) that publishes as ``cov_published``; what poses.csv stores
    for a tracked pose, so that every row's covariance reads the same way."""
    scale = keypoint_noise_px ** 2 * cauchy_covariance_factor(keypoint_noise_px, loss_scale_px)
    Jinv = np.linalg.inv(world_pose_jacobian(qvec_cw, tvec_cw))
    out = Jinv @ (np.asarray(cov_published, dtype=np.float64) / scale) @ Jinv.T
    return 0.5 * (out + out.T)
