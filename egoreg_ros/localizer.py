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
from .pose.chance import chance_inlier_ratio
from .pose.pnp import estimate_absolute_pose
from .pose.verification import verify_image_matches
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
    # the PnP inliers (a registered frame's 2D-3D correspondences: what seeds tracking)
    inlier_points2d: np.ndarray | None = None   # (N, 2) query keypoints, OpenCV pixels
    inlier_point_ids: np.ndarray | None = None  # (N,) map point ids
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
        # against a map only keypoints with a 3D point can match (xfeat: matched among those only)
        self.matcher = matcher_for_config(config, map_points_only=True)

    def warm_up(self) -> "Localizer":
        """Load what the first registration would otherwise load on the way: the map's arrays for
        this method's features and the feature model (torch weights, first inference on a small
        blank image). The continuous localizer's first registration is then as fast as the others."""
        if hasattr(self.map, "preload"):
            self.map.preload([self.kind])
        self.extractor.extract(np.zeros((64, 64), np.uint8))
        return self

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
            return _fail(f"too few keypoints ({len(feats)})", t, t0)
        tracks = None
        if self.matcher.needs_tracks and window is not None:
            # a window of the current frame only (stream start, restart) gives tracks of length 0:
            # the temporal matcher then matches without its temporal term (matchers/embedding)
            t1 = time.perf_counter()
            tracks = track_strongest(window, feats.keypoints, feats.scores, self.matcher.track_cap)
            t["tracking"] = time.perf_counter() - t1
        query = QueryFrame(image=image, features=feats, tracks=tracks, name=name)
        self.matcher.check_query(query)

        t1 = time.perf_counter()
        top, _ = self.retrieval.query(feats.descriptors, cfg.retrieval_top_k)
        t["retrieval"] = time.perf_counter() - t1

        t1 = time.perf_counter()
        per_image, retrieved = [], []
        for i in top:
            db = self.map.db_image(int(i), self.kind)
            retrieved.append(db.name)
            m = self.matcher.match(query, db)
            pid = db.point3D_ids[m[:, 1]]
            ok = pid >= 0
            per_image.append(ImageMatches(db.name, m[ok, 0], pid[ok]))
        t["matching"] = time.perf_counter() - t1
        return self.pose_from_matches(feats.keypoints, per_image, camera, intrinsics_known, timings=t, t0=t0)

    def pose_from_matches(self, keypoints: np.ndarray, per_image: list, camera: CameraPose,
                          intrinsics_known: bool = True, config: LocalizerConfig | None = None,
                          timings: dict | None = None, t0: float | None = None) -> PoseResult:
        """The pose from each retrieved image's 2D-3D matches (``ImageMatches``, retrieval order):
        per-image verification (``verify_min_inliers``; an image that fails contributes nothing),
        pooling, PnP RANSAC, the inlier floor and the permutation test. ``config`` (default: the
        localizer's) lets the study command re-decide cached matches under other settings."""
        cfg = config or self.config
        t = timings if timings is not None else {}
        t0 = time.perf_counter() if t0 is None else t0
        retrieved = [im.name for im in per_image]
        q_idx, p_ids, verified = [], [], []

        def fail(reason: str, **counts) -> PoseResult:
            return PoseResult(False, reason, retrieved=retrieved, timings=_total(t, t0), verified=verified, **counts)

        t1 = time.perf_counter()
        for im in per_image:
            if len(im.query_idx) == 0:
                continue
            q, pid = im.query_idx, im.point3D_ids
            if cfg.verify_min_inliers > 0:
                mask = verify_image_matches(keypoints[q], self.map.xyz(pid), camera, cfg.verify_min_inliers,
                                            cfg.verify_min_inlier_ratio, cfg.ransac_max_error_px,
                                            estimate_focal=not intrinsics_known)
                if mask is None:
                    continue
                verified.append(im.name)
                if cfg.verify_inliers_only:
                    q, pid = q[mask], pid[mask]
            q_idx.append(q)
            p_ids.append(pid)
        if cfg.verify_min_inliers > 0:
            t["verification"] = time.perf_counter() - t1
        if not q_idx:
            why = ("no 2D-3D matches" if cfg.verify_min_inliers <= 0 else
                   f"no retrieved image passed verification (>= {cfg.verify_min_inliers} PnP inliers"
                   + (f", inlier ratio >= {cfg.verify_min_inlier_ratio:g}" if cfg.verify_min_inlier_ratio else "")
                   + f", of {len(retrieved)} images)")
            return fail(why)
        pairs = np.unique(np.stack([np.concatenate(q_idx), np.concatenate(p_ids)], axis=1), axis=0)
        n_matches = len(pairs)
        if n_matches < max(4, cfg.min_inliers):
            return fail(f"too few 2D-3D matches ({n_matches} < {max(4, cfg.min_inliers)})", num_matches=n_matches)
        t1 = time.perf_counter()
        est = estimate_absolute_pose(keypoints[pairs[:, 0]], self.map.xyz(pairs[:, 1]), camera,
                                     max_error_px=cfg.ransac_max_error_px, estimate_focal=not intrinsics_known)
        t["pose"] = time.perf_counter() - t1
        if est is None:
            return fail("PnP RANSAC found no pose", num_matches=n_matches)
        if est.num_inliers < cfg.min_inliers:
            return fail(f"too few inliers ({est.num_inliers} < {cfg.min_inliers})",
                        num_inliers=est.num_inliers, num_matches=n_matches)
        chance = None
        if cfg.chance_margin > 0:
            t1 = time.perf_counter()
            ratio = est.num_inliers / n_matches
            chance = chance_inlier_ratio(keypoints[pairs[:, 0]], self.map.xyz(pairs[:, 1]), est.camera,
                                         cfg.ransac_max_error_px, decide_at=ratio / cfg.chance_margin)
            t["chance_test"] = time.perf_counter() - t1
            if ratio < cfg.chance_margin * chance:
                return fail(f"not above chance (inlier ratio {ratio:.3f} < {cfg.chance_margin:g} x "
                            f"{chance:.3f} of randomly re-paired matches)",
                            num_inliers=est.num_inliers, num_matches=n_matches, chance_inlier_ratio=chance)
        inl = est.inlier_mask
        return PoseResult(True, "", est.qvec, est.tvec, est.covariance, est.num_inliers, n_matches,
                          est.camera, retrieved, _total(t, t0), chance,
                          keypoints[pairs[inl, 0]].astype(np.float32), pairs[inl, 1].astype(np.int64),
                          verified=verified)

    def localize_guided(self, image: np.ndarray, camera: CameraPose, qvec, tvec, db_names,
                        radius_px: float = 12.0, name: str = "") -> PoseResult:
        """Register a frame near a known pose (tracking's replenishment): the map points that the
        database images ``db_names`` observe are projected with the pose (qvec, tvec) and each
        is matched to the frame's keypoints within ``radius_px`` (descriptor ratio test, one map
        point per keypoint), then PnP RANSAC. No retrieval and no chance test: the prior pose
        restricts the candidates, and the result is checked against tracking by the caller."""
        from .matchers.guided import match_projected
        cfg = self.config
        t, t0 = {}, time.perf_counter()
        feats = self.extractor.extract(image)
        t["features"] = time.perf_counter() - t0
        ids, desc = [], []
        for n in db_names:
            db = self.map.db_image(n, self.kind)
            ok = db.point3D_ids >= 0
            ids.append(db.point3D_ids[ok])
            desc.append(db.features.descriptors[ok])
        if not ids or len(feats) < 4:
            return _fail("no map points or keypoints for guided matching", t, t0)
        ids, desc = np.concatenate(ids), np.concatenate(desc)
        ids, first = np.unique(ids, return_index=True)
        desc = desc[first]
        t1 = time.perf_counter()
        q_idx, m_idx = match_projected(feats.keypoints, feats.descriptors, self.map.xyz(ids), desc,
                                       camera.with_pose(qvec, tvec), radius_px, cfg.replenish_ratio)
        t["matching"] = time.perf_counter() - t1
        n = len(q_idx)
        if n < max(4, cfg.min_inliers):
            return _fail(f"too few guided matches ({n})", t, t0, num_matches=n)
        p2, p_ids = feats.keypoints[q_idx], ids[m_idx]
        est = estimate_absolute_pose(p2, self.map.xyz(p_ids), camera, max_error_px=cfg.ransac_max_error_px)
        if est is None or est.num_inliers < cfg.min_inliers:
            return _fail("guided PnP found no pose", t, t0, num_matches=n,
                         num_inliers=0 if est is None else est.num_inliers)
        inl = est.inlier_mask
        return PoseResult(True, "", est.qvec, est.tvec, est.covariance, est.num_inliers, n, est.camera,
                          list(db_names), _total(t, t0), None, p2[inl].astype(np.float32), p_ids[inl])


def _fail(reason: str, t: dict, t0: float, **fields) -> PoseResult:
    """A failed registration: the reason, the timings so far, and whatever else is known."""
    return PoseResult(False, reason, timings=_total(t, t0), **fields)


@dataclass
class ImageMatches:
    """One retrieved database image's 2D-3D matches: query keypoint indices and the 3D point ids
    of the matched database keypoints (only those with a 3D point)."""
    name: str
    query_idx: np.ndarray
    point3D_ids: np.ndarray


def _total(t: dict, t0: float) -> dict:
    t["total"] = time.perf_counter() - t0
    return t
