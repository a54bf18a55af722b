"""Per-database-image verification before pooling (issue 13): does one retrieved image's set of
2D-3D matches support a camera pose on its own?

The paper pools the matches of all 25 retrieved images before PnP. With a matcher that returns
matches against every image, overlapping or not (the embedding plus the ratio test gave 69 wrong
matches per unrelated pair for ``eq4``, 101 for ``torki``, 19 for ``sift``), the pool is mostly
wrong matches and the permutation test then rejects good poses. COLMAP and hloc check each image
pair geometrically first; here the check is 2D-3D: PnP RANSAC on the image's matches alone must
reach ``min_inliers`` (and ``min_inlier_ratio`` of them), else the image contributes nothing.
The 2D-3D check needs no second-view geometry (the map's points carry it) and is the same model
the final PnP fits. Defaults by the study (docs/BENCHMARKS.md, "Per-image verification and the
study of the open choices"): at least 6 inliers per image, only its inliers pooled. On the
development night sets (33 queries) that took ``sift`` from 25 correct + 1 false to 28 + 0 (with
ratio 0.9), ``eq4`` from 11 + 2 false to 15 + 0, ``sp`` 9 -> 15, ``sp_temp`` 5 -> 10 (KITTI).
A 12-inlier floor is too strict at night (images hold few correct matches each; the pose comes
from several); pooling all matches of the images that pass lets their wrong ones flood PnP again.
"""
from __future__ import annotations

import numpy as np

from ..geometry import COLMAP_PIXEL_OFFSET, CameraPose
from .chance import ransac_trials_for
from .pnp import pycolmap_camera


def verify_image_matches(points2D: np.ndarray, points3D: np.ndarray, camera: CameraPose, min_inliers: int,
                         min_inlier_ratio: float = 0.0, max_error_px: float = 8.0,
                         estimate_focal: bool = False, seed: int = 0) -> np.ndarray | None:
    """The inlier mask (N,) of one database image's 2D-3D matches when they pass, else None.

    PnP RANSAC (pycolmap P3P LO-RANSAC, no refinement) on these matches alone must find at
    least ``min_inliers`` inliers, and at least ``min_inlier_ratio`` of the matches. RANSAC runs
    only the trials that find a consensus of that size with its confidence
    (``chance.ransac_trials_for``), so a hopeless image costs little. ``camera`` gives the query's
    intrinsics (with ``estimate_focal`` its focal length is a guess, estimated in RANSAC)."""
    import pycolmap
    n = len(points2D)
    if n < max(4, min_inliers):
        return None
    need = max(min_inlier_ratio, min_inliers / n)
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = float(max_error_px)
    est.ransac.random_seed = int(seed)
    est.ransac.max_num_trials = ransac_trials_for(need)
    est.ransac.min_num_trials = min(est.ransac.min_num_trials, est.ransac.max_num_trials)
    est.ransac.min_inlier_ratio = float(np.clip(need, 1e-6, 1.0))
    est.estimate_focal_length = bool(estimate_focal)
    res = pycolmap.estimate_absolute_pose(np.ascontiguousarray(points2D, np.float64) + COLMAP_PIXEL_OFFSET,
                                          np.ascontiguousarray(points3D, np.float64),
                                          pycolmap_camera(camera, estimate_focal), est)
    if res is None:
        return None
    mask = np.asarray(res["inlier_mask"], bool)
    k = int(mask.sum())
    return mask if k >= min_inliers and k >= min_inlier_ratio * n else None
