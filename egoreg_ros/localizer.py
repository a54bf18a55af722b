"""Register one frame against a map: features -> retrieval (top K) -> matching against each
retrieved database image -> 2D-3D correspondences -> PnP RANSAC -> pose with covariance.

``Localizer`` knows nothing of ROS or files: the CLI (``egoreg register``) and the node feed it
frames. It is a small class over the map, a feature extractor, a matcher and pycolmap.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from .geometry import CameraPose
from .config import LocalizerConfig
from .features import extractor_for_config
from .map.format import LocalizationMap, MapError
from .matchers import QueryFrame, matcher_for_config
from .geometry import COLMAP_PIXEL_OFFSET
from .pose.chance import chance_inlier_ratio, ransac_trials_for
from .pose.pnp import estimate_absolute_pose
from .frontend.window import track_strongest

log = logging.getLogger(__name__)


@dataclass
class PoseResult:
    """Outcome of registering one frame.

    qvec, tvec: world-to-camera pose (cam_from_world), as in cameras.csv; None if not registered.
    covariance: 6x6 covariance of cam_from_world exactly as pycolmap returns it (rotation
        tangent first, then translation; for unit keypoint noise), None if not registered.
    """
    success: bool
    reason: str = ""
    qvec: np.ndarray | None = None
    tvec: np.ndarray | None = None
    covariance: np.ndarray | None = None
    num_inliers: int = 0
    num_matches: int = 0
    camera: CameraPose | None = None
    retrieved: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    chance_inlier_ratio: float | None = None  # the permutation test's chance level, when it ran
    verified: list = field(default_factory=list)  # retrieved images that passed verification (when it ran)

    @property
    def time_s(self) -> float:
        return float(self.timings.get("total", 0.0))


class Localizer:
    def __init__(self, config: LocalizerConfig, map: LocalizationMap | None = None):
        self.config = config.validate()
        if map is None:
            if not config.map_path:
                raise MapError("no map given (map_path is empty)")
            map = LocalizationMap(config.map_path)
        self.map = map
        self.kind = config.feature_kind
        if self.kind not in map.feature_kinds:
            raise MapError(f"{map.path}: method {config.method!r} needs {self.kind} features, the map has "
                           f"{', '.join(map.feature_kinds)}; rebuild with `egoreg map build --features sift,{self.kind}`")
        self.retrieval = map.retrieval(self.kind)
        self.extractor = extractor_for_config(config)
        self.matcher = matcher_for_config(config)

    @property
    def needs_tracks(self) -> bool:
        return bool(self.matcher.needs_tracks)

    def localize(self, image: np.ndarray, camera: CameraPose, window=None, name: str = "",
                 intrinsics_known: bool = True) -> PoseResult:
        """Register one 8-bit grey frame. ``camera`` gives the intrinsics (its pose is ignored);
        with ``intrinsics_known=False`` its focal length is a guess that PnP estimates.
        ``window``: a SlidingWindow (snapshot) holding this frame as its newest, for sp_temp."""
        cfg = self.config
        t = {}
        t0 = time.perf_counter()
        feats = self.extractor.extract(image)
        t["features"] = time.perf_counter() - t0
        if len(feats) < 4:
            return PoseResult(False, f"too few keypoints ({len(feats)})", timings=_total(t, t0))
        tracks = None
        if self.matcher.needs_tracks and window is not None:
            if len(window) < 2:
                return PoseResult(False, f"method {cfg.method} waits for the KLT window: no previous frame yet "
                                         "(stream start, or the window restarted)", timings=_total(t, t0))
            t1 = time.perf_counter()
            cap = int(self.matcher.conf.get("max_query_keypoints", 0) or 0)
            if cap < int(self.matcher.conf.get("min_tracked", 0)):
                cap = 0   # the matcher may shorten its window by survivor counts: track all
            tracks = track_strongest(window, feats.keypoints, feats.scores, cap)
            t["tracking"] = time.perf_counter() - t1
        query = QueryFrame(image=image, features=feats, tracks=tracks, name=name)
        self.matcher.check_query(query)

        t1 = time.perf_counter()
        top, _ = self.retrieval.query(feats.descriptors, cfg.retrieval_top_k)
        t["retrieval"] = time.perf_counter() - t1

        t1 = time.perf_counter()
        q_idx, p_ids, retrieved, verified = [], [], [], []
        t["verification"] = 0.0
        for i in top:
            db = self.map.db_image(int(i), self.kind)
            retrieved.append(db.name)
            m = self.matcher.match(query, db)
            if len(m) == 0:
                continue
            pid = db.point3D_ids[m[:, 1]]
            ok = pid >= 0
            if cfg.verify_min_inliers > 0:
                t2 = time.perf_counter()
                passed = verify_image_matches(feats.keypoints[m[ok, 0]], self.map.xyz(pid[ok]), camera,
                                              cfg.verify_min_inliers, cfg.verify_min_inlier_ratio,
                                              cfg.ransac_max_error_px, estimate_focal=not intrinsics_known)
                t["verification"] += time.perf_counter() - t2
                if not passed:
                    continue
                verified.append(db.name)
            q_idx.append(m[ok, 0])
            p_ids.append(pid[ok])
        t["matching"] = time.perf_counter() - t1 - t["verification"]
        if not q_idx:
            why = ("no 2D-3D matches" if cfg.verify_min_inliers <= 0 else
                   f"no retrieved image passed verification (>= {cfg.verify_min_inliers} PnP inliers"
                   + (f", inlier ratio >= {cfg.verify_min_inlier_ratio:g}" if cfg.verify_min_inlier_ratio else "")
                   + f", of {len(retrieved)} images)")
            return PoseResult(False, why, retrieved=retrieved, timings=_total(t, t0), verified=verified)
        pairs = np.unique(np.stack([np.concatenate(q_idx), np.concatenate(p_ids)], axis=1), axis=0)
        n_matches = len(pairs)
        if n_matches < max(4, cfg.min_inliers):
            return PoseResult(False, f"too few 2D-3D matches ({n_matches} < {max(4, cfg.min_inliers)})",
                              num_matches=n_matches, retrieved=retrieved, timings=_total(t, t0), verified=verified)
        t1 = time.perf_counter()
        est = estimate_absolute_pose(feats.keypoints[pairs[:, 0]], self.map.xyz(pairs[:, 1]), camera,
                                     max_error_px=cfg.ransac_max_error_px, estimate_focal=not intrinsics_known)
        t["pose"] = time.perf_counter() - t1
        if est is None:
            return PoseResult(False, "PnP RANSAC found no pose", num_matches=n_matches,
                              retrieved=retrieved, timings=_total(t, t0), verified=verified)
        if est.num_inliers < cfg.min_inliers:
            return PoseResult(False, f"too few inliers ({est.num_inliers} < {cfg.min_inliers})",
                              num_inliers=est.num_inliers, num_matches=n_matches, retrieved=retrieved,
                              timings=_total(t, t0), verified=verified)
        chance = None
        if cfg.chance_margin > 0:
            t1 = time.perf_counter()
            ratio = est.num_inliers / n_matches
            chance = chance_inlier_ratio(feats.keypoints[pairs[:, 0]], self.map.xyz(pairs[:, 1]), est.camera,
                                         cfg.ransac_max_error_px, decide_at=ratio / cfg.chance_margin)
            t["chance_test"] = time.perf_counter() - t1
            if ratio < cfg.chance_margin * chance:
                return PoseResult(False, f"not above chance (inlier ratio {ratio:.3f} < {cfg.chance_margin:g} x "
                                         f"{chance:.3f} of randomly re-paired matches)",
                                  num_inliers=est.num_inliers, num_matches=n_matches, retrieved=retrieved,
                                  timings=_total(t, t0), chance_inlier_ratio=chance, verified=verified)
        return PoseResult(True, "", est.qvec, est.tvec, est.covariance, est.num_inliers, n_matches,
                          est.camera, retrieved, _total(t, t0), chance, verified)


def verify_image_matches(points2D: np.ndarray, points3D: np.ndarray, camera: CameraPose, min_inliers: int,
                         min_inlier_ratio: float = 0.0, max_error_px: float = 8.0,
                         estimate_focal: bool = False, seed: int = 0) -> bool:
    """Do one database image's 2D-3D matches support a pose on their own?

    PnP RANSAC (pycolmap P3P LO-RANSAC, no refinement) on these matches alone must find at
    least ``min_inliers`` inliers, and at least ``min_inlier_ratio`` of the matches. RANSAC runs
    only the trials that find a consensus of that size with its confidence
    (``pose.ransac_trials_for``), so a hopeless image costs little. ``camera`` gives the query's
    intrinsics (with ``estimate_focal`` its focal length is a guess, estimated in RANSAC)."""
    import pycolmap
    n = len(points2D)
    if n < max(4, min_inliers):
        return False
    need = max(min_inlier_ratio, min_inliers / n)
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = float(max_error_px)
    est.ransac.random_seed = int(seed)
    est.ransac.max_num_trials = ransac_trials_for(need)
    est.ransac.min_num_trials = min(est.ransac.min_num_trials, est.ransac.max_num_trials)
    est.ransac.min_inlier_ratio = float(np.clip(need, 1e-6, 1.0))
    cam = camera.to_pycolmap()
    if estimate_focal:
        cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=cam.width, height=cam.height,
                              params=[0.5 * (camera.fx + camera.fy), camera.cx + COLMAP_PIXEL_OFFSET,
                                      camera.cy + COLMAP_PIXEL_OFFSET])
        est.estimate_focal_length = True
    res = pycolmap.estimate_absolute_pose(np.ascontiguousarray(points2D, np.float64) + COLMAP_PIXEL_OFFSET,
                                          np.ascontiguousarray(points3D, np.float64), cam, est)
    if res is None:
        return False
    k = int(np.count_nonzero(res["inlier_mask"]))
    return k >= min_inliers and k >= min_inlier_ratio * n


def _total(t: dict, t0: float) -> dict:
    t["total"] = time.perf_counter() - t0
    return t
