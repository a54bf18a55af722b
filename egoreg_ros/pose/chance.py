"""The permutation test against chance poses: does a pose explain clearly more of its
2D-3D matches than RANSAC explains of the same points randomly re-paired?

With thousands of wrong matches RANSAC always finds a dozen that agree on some pose; the
localizer accepts a pose only when its inlier ratio is ``chance_margin`` times the ratio
RANSAC reaches on the same 2D and 3D points paired at random (docs/BENCHMARKS.md,
"Registration").
"""
from __future__ import annotations

import numpy as np

from ..geometry import COLMAP_PIXEL_OFFSET, CameraPose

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
