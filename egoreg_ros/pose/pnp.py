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
    cam = camera.to_pycolmap()
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = float(max_error_px)
    if seed is not None:
        est.ransac.random_seed = int(seed)
    ref = pycolmap.AbsolutePoseRefinementOptions()
    if estimate_focal:
        cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=cam.width, height=cam.height,
                              params=[0.5 * (camera.fx + camera.fy), camera.cx + COLMAP_PIXEL_OFFSET,
                                      camera.cy + COLMAP_PIXEL_OFFSET])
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


RANSAC_MAX_TRIALS = 10000       # pycolmap's default cap on RANSAC trials
RANSAC_CONFIDENCE = 0.99999     # and its confidence
RANSAC_TRIALS_MULTIPLIER = 3.0  # and its dyn_num_trials_multiplier


def ransac_trials_for(inlier_ratio: float, sample_size: int = 3, confidence: float = RANSAC_CONFIDENCE,
                      multiplier: float = RANSAC_TRIALS_MULTIPLIER, cap: int = RANSAC_MAX_TRIALS) -> int:
    """Trials after which RANSAC has drawn an all-inlier minimal sample with probability
    ``confidence`` if a consensus set of at least ``inlier_ratio`` exists (COLMAP's rule,
    times its safety multiplier), capped at ``cap``."""
    r = float(np.clip(inlier_ratio, 0.0, 1.0))
    if r >= 1.0:
        return 1
    p_good = r ** sample_size
    if p_good <= 0.0:
        return int(cap)
    n = np.log(1.0 - confidence) / np.log1p(-p_good)
    return int(min(cap, max(1, np.ceil(multiplier * n))))


def chance_inlier_ratio(points2D: np.ndarray, points3D: np.ndarray, camera: CameraPose,
                        max_error_px: float = 8.0, max_points: int = 2000, seed: int = 0,
                        decide_at: float | None = None) -> float:
    """Inlier ratio RANSAC reaches when the same 2D and 3D points are paired at random.

    A permutation test for the pose: with many wrong matches, RANSAC always finds some
    pose that a dozen of them agree with; a real pose must explain clearly more than the
    best pose of randomly re-paired correspondences (same points, same spatial spread).
    At most ``max_points`` pairs are used (the ratio does not depend on their number).

    ``decide_at``: only the question "does chance reach this ratio?" is asked (the localizer
    passes the real pose's ratio / chance_margin). RANSAC then runs just the trials that find
    a consensus of that size with its confidence (``ransac_trials_for``) instead of its full
    10,000: the same decision with probability 0.99999, 20x faster for a clear day pose
    (ratio 0.8 -> 522 trials). Below the decision ratio the returned value may then
    underestimate the chance level; at or above it, it is a consensus RANSAC found."""
    rng = np.random.default_rng(seed)
    n = len(points2D)
    idx = rng.choice(n, size=min(n, max_points), replace=False)
    p2 = np.asarray(points2D)[idx]
    p3 = np.asarray(points3D)[idx][rng.permutation(len(idx))]
    import pycolmap
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = float(max_error_px)
    est.ransac.random_seed = int(seed)
    if decide_at is not None:
        est.ransac.max_num_trials = ransac_trials_for(decide_at)
        est.ransac.min_num_trials = min(est.ransac.min_num_trials, est.ransac.max_num_trials)
        est.ransac.min_inlier_ratio = float(np.clip(decide_at, 1e-6, 1.0))
    res = pycolmap.estimate_absolute_pose(np.ascontiguousarray(p2, np.float64) + COLMAP_PIXEL_OFFSET,
                                          np.ascontiguousarray(p3, np.float64), camera.to_pycolmap(), est)
    if res is None:
        return 0.0
    return float(np.count_nonzero(res["inlier_mask"])) / max(len(idx), 1)
