"""The paper's matchers: joint Laplacian embedding + Hungarian assignment + ratio test.

One class per variant of the paper's Tables 2 and 5, all sharing one implementation:

| method    | query-to-database weight | query-to-query weight        |
| --------- | ------------------------ | ---------------------------- |
| ``torki`` | P (local descriptors)    | none (Torki & Elgammal)      |
| ``eq4``   | P * R (+ context)        | none (Eq. 4)                 |
| ``sp``    | P * R                    | S (spatial, frame T)         |
| ``sp_temp``| P * R                   | S * G (spatio-temporal, Eq. 7)|

``sp_temp`` needs ``QueryFrame.tracks`` (KLT tracks through the K+1 window): keypoints not
tracked through the whole window are discarded, as in the paper (or kept, ``keep_untracked``:
the temporal term then only weights the graph); without tracks (no sequence) it raises
``SequenceRequiredError``. When fewer than ``min_tracked`` keypoints survive the whole window
(at night KLT loses most tracks within two or three frames), the window is shortened to the
longest prefix through which that many survive; when not even the previous frame keeps that
many (the stream's first frame, a window that restarted, a frame where tracking failed) the
frame is matched without the temporal term (K = 0: ``sp``) rather than not at all. Both are
logged, and ``last_window`` records (K used, keypoints kept).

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
from ...features import FEATURE_KINDS
from ...features.context import ContextDescriptor
from .laplacian import (BANDWIDTH_RULES, EDGE_MIN, EIG_TOL, cross_affinity, joint_embedding,
                        within_query_affinity)
from ..base import DbImage, Matcher, QueryFrame, empty_matches

log = logging.getLogger(__name__)


def effective_window(positions: np.ndarray, min_tracked: int) -> tuple[int, np.ndarray]:
    """(K, valid): the longest window prefix through which at least ``min_tracked`` keypoints
    are tracked (all K frames if enough survive; K = 0 when not even the previous frame keeps
    that many), and the keypoints tracked through it. ``positions`` (K+1, N, 2) is NaN where a
    track is lost."""
    ok = np.all(np.isfinite(positions), axis=2)                  # (K+1, N)
    tracked = np.logical_and.accumulate(ok, axis=0)               # through frames 0..p
    counts = tracked.sum(axis=1)
    K = positions.shape[0] - 1
    while K > 0 and counts[K] < min_tracked:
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
        "k_cross": 8,                  # query-database candidates per keypoint (k-NN union; 0: all pairs)
        "dense_max_nodes": 0,          # graphs of at most this many nodes use all pairs (0: never)
        "edge_min": EDGE_MIN,          # the weight cut: weights at or below it are no edge
        "kernel_rule": "nn",           # bandwidth rule of P and R (embedding.BANDWIDTH_RULES)
        "kernel_scale": 1.0,           # s_f^2 of P times this (< 1: narrower)
        "context_kernel_scale": 1.0,   # s_c^2 of R times this
        "k_spatial": 8,                # spatial neighbours per query keypoint
        "spatial_weight": 1.0,         # the within-frame term S (x G) times this (paper: 1, uniform)
        "spatial_scale": 1.0,          # s_s^2 of S times this
        "assignment_candidates": 4,    # embedding neighbours per query keypoint in the Hungarian
        "max_query_keypoints": 1024,   # graph size per side (0: all); sets the time per image
        "max_db_keypoints": 1024,
        "eig_tol": EIG_TOL,            # ARPACK relative residual tolerance
        "embedding_seed": 0,           # ARPACK start vector seed (the matches depend on it at eig_tol)
        "window_length": 0,            # K used of the given tracks (0: all of them)
        "min_tracked": 64,             # shorten the window until this many keypoints survive it
        "keep_untracked": False,       # True: keypoints that do not track through the window stay
                                       # (G from the frames they were tracked through); paper: dropped
    }

    def __init__(self, **conf):
        super().__init__(**conf)
        if self.conf["features"] not in FEATURE_KINDS:
            raise ValueError(f"unknown features {self.conf['features']!r} ({' or '.join(FEATURE_KINDS)})")
        self.feature_kind = self.conf["features"]
        if self.conf["kernel_rule"] not in BANDWIDTH_RULES:
            raise ValueError(f"unknown kernel_rule {self.conf['kernel_rule']!r} ({', '.join(BANDWIDTH_RULES)})")
        if min(self.conf["kernel_scale"], self.conf["context_kernel_scale"], self.conf["spatial_scale"]) <= 0:
            raise ValueError("kernel_scale, context_kernel_scale and spatial_scale must be > 0")
        self._context = (ContextDescriptor(self.conf["context_roi_scale"], self.conf["context_reg"])
                         if self.use_context else None)
        # seconds spent per stage since construction (read by `egoreg bench speed`)
        self.timings: dict[str, float] = defaultdict(float)
        self.last_window: tuple[int, int] | None = None
        self.last_ratios = np.zeros(0)   # distance ratio (best / second) of each pair of the last match
        self.keep_graph = False          # True: keep the last graph (last_graph = (W_qd, W_qq)), for diagnostics
        self.last_graph: tuple | None = None

    @property
    def track_cap(self) -> int:
        """The query graph cap, when the window's survivors are the keypoints used: 0 (track
        every keypoint) when untracked ones are kept, or when the window is shortened by
        survivor counts (``min_tracked``) above the cap, which need every keypoint tracked."""
        cap = int(self.conf["max_query_keypoints"] or 0)
        if not self.use_temporal or self.conf["keep_untracked"] or cap < int(self.conf["min_tracked"]):
            return 0
        return cap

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
        c = self.conf
        key = (self.name, self.context_key, c["k_spatial"], c["max_query_keypoints"], c["window_length"],
               c["min_tracked"], c["context_reg"], c["keep_untracked"], c["spatial_weight"], c["spatial_scale"],
               c["edge_min"])
        cached = query.cache.get(key)
        if cached is not None:
            return cached
        t = time.perf_counter()
        f = query.features
        idx = np.arange(len(f))
        positions = None
        if self.use_temporal:
            positions, keep = self._temporal_selection(query)
            idx = idx[keep]
        idx = _strongest(idx, f.scores, c["max_query_keypoints"])
        out = {"idx": idx}
        if self.use_context:
            out["ctx"] = self._context.compute(query.image, f.keypoints[idx], f.scales[idx])
            t = self._tick("query_context", t)
        if self.use_spatial:
            out["W_qq"] = within_query_affinity(
                f.keypoints[idx], c["k_spatial"], positions[:, idx] if positions is not None else None,
                weight=c["spatial_weight"], scale=c["spatial_scale"], edge_min=c["edge_min"])
            t = self._tick("query_graph", t)
        query.cache[key] = out
        return out

    def _temporal_selection(self, query: QueryFrame) -> tuple[np.ndarray | None, np.ndarray]:
        """(track positions (K+1, N, 2) or None, keypoints kept (N,) bool) for the temporal term.

        The window is shortened to the longest prefix through which ``min_tracked`` keypoints
        survive (``effective_window``); when not even one previous frame keeps that many (a
        window that just restarted, or a frame where tracking failed), the frame is matched
        without the temporal term (K = 0, the spatial term only) instead of not at all. Keypoints
        not tracked through the K frames used are dropped (the paper), unless ``keep_untracked``;
        then every keypoint stays and G weights each edge by the frames its ends were tracked
        through (``embedding.temporal_weights``)."""
        f, tr = query.features, query.tracks
        n = len(f)
        if tr.positions.shape[1] != n or tr.valid.shape[0] != n:
            raise ValueError("tracks do not belong to the query features "
                             f"({tr.positions.shape[1]} tracks, {n} keypoints)")
        want = tr.length if not self.conf["window_length"] else min(tr.length, self.conf["window_length"])
        K, valid = effective_window(tr.positions[:want + 1], self.conf["min_tracked"]) if want >= 1 else (0, None)
        if K == 0:
            if want >= 1:
                log.info("%s: fewer than %d keypoints tracked into the previous frame: no temporal term",
                         self.name, self.conf["min_tracked"])
            self.last_window = (0, n)
            return None, np.ones(n, bool)
        if K == tr.length:
            valid &= np.asarray(tr.valid, bool)
        if K < want:
            log.info("%s: %d keypoints tracked through %d previous frame(s) (of %d requested)",
                     self.name, int(valid.sum()), K, want)
        positions = tr.positions[:K + 1]
        if self.conf["keep_untracked"]:
            self.last_window = (K, n)
            return positions, np.ones(n, bool)
        self.last_window = (K, int(valid.sum()))
        return positions, valid

    def match(self, query: QueryFrame, db: DbImage) -> np.ndarray:
        self.check_query(query)
        qs = self._query_side(query)
        t = time.perf_counter()
        qidx = qs["idx"]
        didx = np.flatnonzero(np.asarray(db.point3D_ids) >= 0)
        didx = _strongest(didx, db.features.scores, self.conf["max_db_keypoints"])
        self.last_ratios = np.zeros(0)
        if len(qidx) < 2 or len(didx) < 2:
            return empty_matches()
        fq, fd = query.features.descriptors[qidx], db.features.descriptors[didx]
        ctx_q = ctx_d = None
        if self.use_context:
            ctx_q, ctx_d = qs["ctx"], self._db_context(db)[didx]
        c = self.conf
        W_qd = cross_affinity(fq, fd, c["k_cross"], ctx_q, ctx_d, scale=c["kernel_scale"],
                              ctx_scale=c["context_kernel_scale"], rule=c["kernel_rule"], edge_min=c["edge_min"],
                              dense_max_nodes=c["dense_max_nodes"])
        t = self._tick("affinity", t)
        if self.keep_graph:
            self.last_graph = (W_qd, qs.get("W_qq"))
        emb = joint_embedding(W_qd, qs.get("W_qq"), self.conf["embedding_dim"], self.conf["eig_tol"],
                              seed=self.conf["embedding_seed"])
        t = self._tick("eigen", t)
        cost = embedding_distances(emb.zq, emb.zd, emb.comp_q, emb.comp_d)
        pairs, ratios = assign(cost, self.conf["ratio"], self.conf["assignment_candidates"], return_ratios=True)
        self._tick("assignment", t)
        self.last_ratios = ratios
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
