"""The baseline: nearest neighbour in descriptor space + Lowe's ratio test (paper: SIFT baseline)."""
from __future__ import annotations

import numpy as np

from .base import DbImage, Matcher, QueryFrame, empty_matches


def ratio_test_matches(desc_q: np.ndarray, desc_db: np.ndarray, ratio: float = 0.8,
                       return_ratios: bool = False):
    """(M, 2) pairs (i, j): j is i's nearest neighbour in desc_db and d1 < ratio * d2
    (and, with ``return_ratios``, each pair's d1 / d2).

    Descriptors are unit-norm rows, so squared distances come from one matrix product.
    """
    if len(desc_q) == 0 or len(desc_db) < 2:
        return (empty_matches(), np.zeros(0)) if return_ratios else empty_matches()
    sim = desc_q @ desc_db.T                       # (p, q) cosine similarity
    rows = np.arange(len(desc_q))
    nn = np.argmax(sim, axis=1)
    s1 = sim[rows, nn].copy()
    sim[rows, nn] = -np.inf                        # (argmax + max is ~8x faster than argpartition)
    s2 = sim.max(axis=1)
    # squared distances of unit vectors: 2 - 2 s
    best, second = np.maximum(2.0 - 2.0 * s1, 0.0), np.maximum(2.0 - 2.0 * s2, 0.0)
    keep = best < (ratio ** 2) * second
    i = rows[keep]
    pairs = np.stack([i, nn[keep]], axis=1).astype(np.int64)
    if return_ratios:
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(second[keep] > 0, np.sqrt(best[keep] / second[keep]), 0.0)
        return pairs, r.astype(np.float64)
    return pairs


def mutual_nn_matches(desc_q: np.ndarray, desc_db: np.ndarray, min_sim: float = -1.0) -> np.ndarray:
    """(M, 2) mutual nearest neighbours (cosine similarity above ``min_sim``), in query order.

    One product: row i's nearest column j is mutual when sim[i, j] is column j's maximum
    (``max(axis=0)`` is a vectorised reduction, unlike ``argmax(axis=0)``); of rows tied at a
    column's maximum the first is kept, as the column's argmax would (4096 x 4096 XFeat
    descriptors: 77 -> 43 ms against the second product + argmax)."""
    if len(desc_q) == 0 or len(desc_db) == 0:
        return empty_matches()
    sim = desc_q @ desc_db.T
    rows = np.arange(len(desc_q))
    fwd = np.argmax(sim, axis=1)
    best = sim[rows, fwd]
    keep = (best >= sim.max(axis=0)[fwd]) & (best > min_sim)
    i, j = rows[keep], fwd[keep]
    _, first = np.unique(j, return_index=True)
    first = np.sort(first)
    return np.stack([i[first], j[first]], axis=1).astype(np.int64)


class RatioTestMatcher(Matcher):
    """``sift``: SIFT + nearest neighbour + ratio test."""
    name = "sift"
    feature_kind = "sift"
    default_conf = {"ratio": 0.8}

    def match(self, query: QueryFrame, db: DbImage) -> np.ndarray:
        pairs, self.last_ratios = ratio_test_matches(query.features.descriptors, db.features.descriptors,
                                                     self.conf["ratio"], return_ratios=True)
        return pairs
