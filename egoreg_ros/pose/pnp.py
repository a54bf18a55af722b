"""Absolute pose from 2D-3D correspondences: pycolmap's P3P LO-RANSAC + non-linear refinement.

The paper uses ASPnP in RANSAC; pycolmap's estimator (with ``return_covariance=True``) is the
maintained, stronger choice and returns the 6x6 covariance of the cam-from-world pose.
Points are given in the OpenCV pixel convention; the half-pixel shift to COLMAP's
convention happens here and in ``CameraPose.to_pycolmap``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import COLMAP_PIXEL_OFFSET, CameraPose, rotmat_to_quat


@dataclass
class PoseEstimate:
    qvec: np.ndarray            # world-to-camera rotation (qw, qx, qy, qz)
    tvec: np.ndarray            # world-to-camera translation
    covariance: np.ndarray | None  # 6x6 as pycolmap returns it (see localizer.PoseResult)
    inlier_mask: np.ndarray
    camera: CameraPose          # intrinsics used (focal refined if it was estimated)

    @property
    def num_inliers(self) -> int:
        return int(self.inlier_mask.sum())


def pycolmap_camera(camera: CameraPose, estimate_focal: bool = False):
    """The pycolmap camera PnP starts from: ``camera`` itself, or with ``estimate_focal`` a
    SIMPLE_PINHOLE at its mean focal length (a guess RANSAC estimates; principal point kept)."""
    import pycolmap
    cam = camera.to_pycolmap()
    if not estimate_focal:
        return cam
    return pycolmap.Camera(model="SIMPLE_PINHOLE", width=cam.width, height=cam.height,
                           params=[0.5 * (camera.fx + camera.fy), camera.cx + COLMAP_PIXEL_OFFSET,
                                   camera.cy + COLMAP_PIXEL_OFFSET])


def estimate_absolute_pose(points2D: np.ndarray, points3D: np.ndarray, camera: CameraPose,
                           max_error_px: float = 8.0, estimate_focal: bool = False,
                           seed: int | None = 0) -> PoseEstimate | None:
    """Robust PnP; None when RANSAC finds no pose. The caller judges the inlier count.

    estimate_focal: the camera's focal length is only a guess: estimate it in RANSAC and
    refine it (principal point kept).
    """
    import pycolmap
    p2 = np.ascontiguousarray(points2D, np.float64).reshape(-1, 2) + COLMAP_PIXEL_OFFSET
    p3 = np.ascontiguousarray(points3D, np.float64).reshape(-1, 3)
    if len(p2) < 4:
        return None
    cam = pycolmap_camera(camera, estimate_focal)
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = float(max_error_px)
    if seed is not None:
        est.ransac.random_seed = int(seed)
    ref = pycolmap.AbsolutePoseRefinementOptions()
    if estimate_focal:
        est.estimate_focal_length = True
        ref.refine_focal_length = True
    res = pycolmap.estimate_and_refine_absolute_pose(p2, p3, cam, est, ref, return_covariance=True)
    if res is None:
        return None
    mask = np.asarray(res["inlier_mask"], bool)
    cfw = res["cam_from_world"]
    used = camera
    if estimate_focal:
        f = float(cam.params[0])
        used = CameraPose(camera.name, camera.width, camera.height, f, f, camera.cx, camera.cy)
    cov = res.get("covariance")
    return PoseEstimate(rotmat_to_quat(cfw.rotation.matrix()), np.asarray(cfw.translation, np.float64),
                        None if cov is None else np.asarray(cov, np.float64), mask, used)
