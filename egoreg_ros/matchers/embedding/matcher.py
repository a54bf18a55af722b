"""The paper's matchers: joint Laplacian embedding + Hungarian assignment + ratio test.

One class per variant of the paper's Tables 2 and 5, all sharing one implementation:

| method    | query-to-database weight | query-to-query weight        |
| --------- | ------------------------ | ---------------------------- |
| ``torki`` | P (local descriptors)    | none (Torki & Elgammal)      |
| ``eq4``   | P * R (+ context)        | none (Eq. 4)                 |
| ``sp``    | P * R                    | S (spatial, frame T)         |
| ``sp_temp``| P * R                   | S * G (spatio-temporal, Eq. 7)|

``sp_temp`` needs ``QueryFrame.tracks`` (KLT tracks through the K+1 window): keypoints not
tracked through the whole window are discarded, as in the paper; without tracks (or with
tracks of the current frame only) it raises ``SequenceRequiredError``. When fewer than
``min_tracked`` keypoints survive the whole window (at night KLT loses most tracks within two
or three frames), the window is shortened to the longest prefix through which that many
survive (at least one previous frame), logged, and ``last_window`` records (K used, keypoints
kept).

Feature-agnostic: everything is computed from ``Features.keypoints/scales/descriptors``; the
``features`` option ("sift" default, or "xfeat") only tells the pipeline which extractor to
run. XFeat has no per-keypoint scale; its extractor puts a nominal scale in
``Features.scales`` (2 network-input pixels times the resize factor), so the context RoI of an
XFeat keypoint is 48 network-input pixels wide (``24 * roi_scale * scale``).

Per query frame the context descriptors and the within-frame graph are computed once and
cached in ``QueryFrame.cache``; per database image only the query-database affinities, the
eigenproblem and the assignment are computed. The database side is restricted to keypoints
that have a 3D point (``DbImage.point3D_ids >= 0``) and both sides are capped at the strongest
``max_query_keypoints`` / ``max_db_keypoints`` (by detector score).
"""
from __future__ import annotations

import logging
import time
from collections import defaultdict

import numpy as np

from .assignment import assign, embedding_distances
from ...features.context import ContextDescriptor
from .laplacian import EIG_TOL, cross_affinity, joint_embedding, within_query_affinity
from ..base import DbImage, Matcher, QueryFrame, SequenceRequiredError, empty_matches

log = logging.getLogger(__name__)

METHODS = ("torki", "eq4", "sp", "sp_temp")


def effective_window(positions: np.ndarray, min_tracked: int) -> tuple[int, np.ndarray]:
    """(K, valid): the longest window prefix through which at least ``min_tracked`` keypoints
    are tracked (all K frames if enough survive; at least one previous frame), and the keypoints
    tracked through it. ``positions`` (K+1, N, 2) is NaN where a track is lost."""
    ok = np.all(np.isfinite(positions), axis=2)                  # (K+1, N)
    tracked = np.logical_and.accumulate(ok, axis=0)               # through frames 0..p
    counts = tracked.sum(axis=1)
    K = positions.shape[0] - 1
    while K > 1 and counts[K] < min_tracked:
        K -= 1
    return K, tracked[K]


def _strongest(idx: np.ndarray, scores: np.ndarray, cap: int) -> np.ndarray:
    """The ``cap`` highest-scoring of ``idx`` (all when cap <= 0), in ascending index order."""
    if cap and len(idx) > cap:
        idx = idx[np.argsort(-scores[idx], kind="stable")[:cap]]
    return np.sort(idx)


class EmbeddingMatcher(Matcher):
    """Shared implementation; subclasses choose the terms."""
    use_context = True
    use_spatial = False
    use_temporal = False
    default_conf = {
        "features": "sift",            # feature family the pipeline extracts ("sift" or "xfeat")
        "ratio": 0.8,                  # ratio test in the embedding
        "embedding_dim": 60,           # paper: 60
        "context_roi_scale": 1.0,      # RoI side = 24 x scale x keypoint scale (paper: 1)
        "context_reg": 1e-2,           # covariance regulariser, relative to trace / d
        "k_cross": 8,                  # query-database candidates per keypoint (k-NN union)
        "k_spatial": 8,                # spatial neighbours per query keypoint
        "assignment_candidates": 4,    # embedding neighbours per query keypoint in the Hungarian
        "max_query_keypoints": 1024,   # graph size per side (0: all); sets the time per image
        "max_db_keypoints": 1024,
        "eig_tol": EIG_TOL,            # ARPACK relative residual tolerance
        "window_length": 0,            # K used of the given tracks (0: all of them)
        "min_tracked": 64,             # shorten the window until this many keypoints survive it
    }

    def __init__(self, **conf):
        super().__init__(**conf)
        if self.conf["features"] not in ("sift", "xfeat"):
            raise ValueError(f"unknown features {self.conf['features']!r} (sift or xfeat)")
        self.feature_kind = self.conf["features"]
        self._context = (ContextDescriptor(self.conf["context_roi_scale"], self.conf["context_reg"])
                         if self.use_context else None)
        # seconds spent per stage since construction (read by `egoreg bench speed`)
        self.timings: dict[str, float] = defaultdict(float)
        self.last_window: tuple[int, int] | None = None

    def _tick(self, stage: str, t0: float) -> float:
        t1 = time.perf_counter()
        self.timings[stage] += t1 - t0
        return t1

    # ------------------------------------------------------------ context
    @property
    def context_key(self) -> str:
        """Name of the context descriptors in ``DbImage.extras`` (encodes the RoI factor)."""
        return f"context_roi{self.conf['context_roi_scale']:g}"

    def db_extras(self, image: np.ndarray, features) -> dict[str, np.ndarray]:
        if not self.use_context:
            return {}
        # float16 storage: half the size, matches unchanged (measured: 98-99% identical pairs)
        ctx = self._context.compute(image, features.keypoints, features.scales)
        return {self.context_key: ctx.astype(np.float16)}

    def _db_context(self, db: DbImage) -> np.ndarray:
        ctx = db.extras.get(self.context_key)
        if ctx is None:
            if db.image is None:
                raise ValueError(f"database image {db.name!r} has neither precomputed "
                                 f"{self.context_key!r} descriptors nor its image")
            ctx = self._context.compute(db.image, db.features.keypoints, db.features.scales)
            db.extras[self.context_key] = ctx
        if len(ctx) != len(db.features) or ctx.shape[1] != self._context.dim:
            raise ValueError(f"database image {db.name!r}: stored context descriptors have shape "
                             f"{ctx.shape}, expected ({len(db.features)}, {self._context.dim})")
        return ctx

    # ------------------------------------------------------------ per-frame work
    def _query_side(self, query: QueryFrame) -> dict:
        """Selected query keypoints, their contexts and the within-frame graph (cached)."""
        key = (self.name, self.context_key, self.conf["k_spatial"], self.conf["max_query_keypoints"],
               self.conf["window_length"], self.conf["min_tracked"], self.conf["context_reg"])
        cached = query.cache.get(key)
        if cached is not None:
            return cached
        t = time.perf_counter()
        f = query.features
        idx = np.arange(len(f))
        positions = None
        if self.use_temporal:
            tr = query.tracks
            if tr.length < 1:
                raise SequenceRequiredError(f"method {self.name!r} needs at least one previous frame "
                                            "in the window (the tracks hold only the current frame)")
            if tr.positions.shape[1] != len(f) or tr.valid.shape[0] != len(f):
                raise ValueError("tracks do not belong to the query features "
                                 f"({tr.positions.shape[1]} tracks, {len(f)} keypoints)")
            want = tr.length if not self.conf["window_length"] else min(tr.length, self.conf["window_length"])
            K, valid = effective_window(tr.positions[:want + 1], self.conf["min_tracked"])
            if K == tr.length:
                valid &= np.asarray(tr.valid, bool)
            if K < want:
                log.info("%s: %d keypoints tracked through %d previous frame(s) (of %d requested)",
                         self.name, int(valid.sum()), K, want)
            self.last_window = (K, int(valid.sum()))
            positions = tr.positions[:K + 1]
            idx = idx[valid]
        idx = _strongest(idx, f.scores, self.conf["max_query_keypoints"])
        out = {"idx": idx}
        if self.use_context:
            out["ctx"] = self._context.compute(query.image, f.keypoints[idx], f.scales[idx])
            t = self._tick("query_context", t)
        if self.use_spatial:
            out["W_qq"] = within_query_affinity(
                f.keypoints[idx], self.conf["k_spatial"],
                positions[:, idx] if positions is not None else None)
            t = self._tick("query_graph", t)
        query.cache[key] = out
        return out

    def match(self, query: QueryFrame, db: DbImage) -> np.ndarray:
        self.check_query(query)
        qs = self._query_side(query)
        t = time.perf_counter()
        qidx = qs["idx"]
        didx = np.flatnonzero(np.asarray(db.point3D_ids) >= 0)
        didx = _strongest(didx, db.features.scores, self.conf["max_db_keypoints"])
        if len(qidx) < 2 or len(didx) < 2:
            return empty_matches()
        fq, fd = query.features.descriptors[qidx], db.features.descriptors[didx]
        ctx_q = ctx_d = None
        if self.use_context:
            ctx_q, ctx_d = qs["ctx"], self._db_context(db)[didx]
        W_qd = cross_affinity(fq, fd, self.conf["k_cross"], ctx_q, ctx_d)
        t = self._tick("affinity", t)
        emb = joint_embedding(W_qd, qs.get("W_qq"), self.conf["embedding_dim"], self.conf["eig_tol"])
        t = self._tick("eigen", t)
        cost = embedding_distances(emb.zq, emb.zd, emb.comp_q, emb.comp_d)
        pairs = assign(cost, self.conf["ratio"], self.conf["assignment_candidates"])
        self._tick("assignment", t)
        if len(pairs) == 0:
            return empty_matches()
        return np.stack([qidx[pairs[:, 0]], didx[pairs[:, 1]]], axis=1).astype(np.int64)


class TorkiMatcher(EmbeddingMatcher):
    """``torki``: Laplacian embedding of local-descriptor affinities only (Torki & Elgammal)."""
    name = "torki"
    use_context = False


class Eq4Matcher(EmbeddingMatcher):
    """``eq4``: local x context descriptor affinities (paper Eq. 4)."""
    name = "eq4"


class SpatialMatcher(EmbeddingMatcher):
    """``sp``: Eq. 4 plus the spatial arrangement S of the query frame."""
    name = "sp"
    use_spatial = True


class SpatioTemporalMatcher(EmbeddingMatcher):
    """``sp_temp``: Eq. 4 plus spatial x temporal stability S * G over the K+1 window (Eq. 7)."""
    name = "sp_temp"
    use_spatial = True
    use_temporal = True
    needs_tracks = True
