"""Guided matching: map points projected with a known pose, matched to the keypoints around them.

What tracking's replenishment uses (:meth:`egoreg_ros.localizer.Localizer.localize_guided`):
with a pose good to a few pixels, each map point needs to be compared only with the frame's
keypoints within a small radius of its projection, so a descriptor ratio test over those few
candidates is both cheap and far more selective than a search over the whole frame (the
radius plays the role of the spatial term). One keypoint serves one map point: the
best-scoring claim wins.
"""
from __future__ import annotations

import numpy as np

MAX_CANDIDATES = 8


def match_projected(keypoints: np.ndarray, descriptors: np.ndarray, points3d: np.ndarray,
                    point_descriptors: np.ndarray, camera, radius_px: float, ratio: float = 0.8):
    """(keypoint indices, map point indices) of the accepted matches.

    ``camera`` is a CameraPose with the prior pose; descriptors are L2-normalised rows."""
    from scipy.spatial import cKDTree
    kp = np.asarray(keypoints, np.float64).reshape(-1, 2)
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64))
    if len(kp) == 0 or len(points3d) == 0:
        return empty
    uv, z = camera.project(points3d)
    inside = (z > 0) & np.all(np.isfinite(uv), axis=1) & (uv[:, 0] >= -radius_px) & (uv[:, 1] >= -radius_px) \
        & (uv[:, 0] <= camera.width - 1 + radius_px) & (uv[:, 1] <= camera.height - 1 + radius_px)
    m_idx = np.flatnonzero(inside)
    if m_idx.size == 0:
        return empty
    k = min(MAX_CANDIDATES, len(kp))
    dist, cand = cKDTree(kp).query(uv[m_idx], k=k, distance_upper_bound=radius_px)
    dist, cand = dist.reshape(len(m_idx), k), cand.reshape(len(m_idx), k)
    valid = np.isfinite(dist)
    cand_safe = np.where(valid, cand, 0)
    sim = np.einsum("mkd,md->mk", np.asarray(descriptors, np.float32)[cand_safe],
                    np.asarray(point_descriptors, np.float32)[m_idx])
    d2 = np.where(valid, np.maximum(2.0 - 2.0 * sim, 0.0), np.inf)   # squared descriptor distances
    order = np.argsort(d2, axis=1)
    best = np.take_along_axis(d2, order[:, :1], axis=1).ravel()
    second = np.take_along_axis(d2, order[:, 1:2], axis=1).ravel() if k > 1 else np.full(len(m_idx), np.inf)
    best_kp = np.take_along_axis(cand_safe, order[:, :1], axis=1).ravel()
    ok = np.isfinite(best) & (np.sqrt(best) < ratio * np.sqrt(second))
    q, m, score = best_kp[ok], m_idx[ok], best[ok]
    # one map point per keypoint: the smallest descriptor distance wins
    order = np.lexsort((score, q))
    q, m = q[order], m[order]
    first = np.ones(len(q), bool)
    first[1:] = q[1:] != q[:-1]
    return q[first].astype(np.int64), m[first].astype(np.int64)
