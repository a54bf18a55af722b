"""One-to-one assignment in the embedding: the Hungarian algorithm plus Lowe's ratio test.

The paper treats the embedded query and database keypoints as the two sides of a bipartite
graph, solves the assignment with the Hungarian algorithm and keeps a pair only if it passes
the ratio test against the second-closest database keypoint. A dense (p x q) Hungarian
(``scipy.optimize.linear_sum_assignment``) costs ~0.1 s at 2000 x 1500, too slow for 25
database images per frame, so the assignment is solved on candidate pairs: each query
keypoint's ``k`` nearest database keypoints in the embedding (the matcher uses k = 4), plus
one private "unassigned" option of cost higher than every candidate, so that a full matching
always exists and a query keypoint stays unassigned only when all its candidates are taken;
``scipy.sparse.csgraph.min_weight_full_bipartite_matching`` (LAPJVsp) solves it. A pair that
survives the ratio test has its query's nearest database keypoint as partner (otherwise its
distance ratio to that nearest one is >= 1), and that partner is always a candidate; the
restriction only changes how conflicts between query keypoints are resolved: with all
columns as candidates the dense optimum pushes a displaced keypoint to a far column (where
it then fails the ratio test), here it may stay unassigned. On the synthetic test pair k = 2,
4 and 8 keep 719/690/683 pairs of which 634/611/610 correct; 4 halves the time of 8.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import min_weight_full_bipartite_matching

from .laplacian import squared_distances


def embedding_distances(zq: np.ndarray, zd: np.ndarray, comp_q: np.ndarray, comp_d: np.ndarray) -> np.ndarray:
    """(p, q) float32 Euclidean distances in the embedding; +inf across components or for
    isolated nodes."""
    d2 = squared_distances(np.nan_to_num(np.asarray(zq, np.float32)), np.nan_to_num(np.asarray(zd, np.float32)))
    dist = np.sqrt(d2, out=d2)
    comp_q, comp_d = np.asarray(comp_q), np.asarray(comp_d)
    if (comp_q < 0).any() or (comp_d < 0).any() or len(np.unique(np.concatenate([comp_q, comp_d]))) > 1:
        bad = (comp_q[:, None] != comp_d[None, :]) | (comp_q[:, None] < 0) | (comp_d[None, :] < 0)
        dist[bad] = np.inf
    return dist


@dataclass
class Candidates:
    """Each row's k cheapest columns as coordinate lists, and per row the cheapest column and
    the two smallest costs."""
    rows: np.ndarray
    cols: np.ndarray
    costs: np.ndarray
    nearest: np.ndarray     # (p,) column of the row's smallest cost
    best: np.ndarray        # (p,) smallest cost
    second: np.ndarray      # (p,) second smallest cost (inf with a single column)


def candidates(cost: np.ndarray, k: int) -> Candidates:
    cost = np.asarray(cost)
    p, q = cost.shape
    k = min(k, q)
    cols = np.argpartition(cost, k - 1, axis=1)[:, :k] if k < q else np.tile(np.arange(q), (p, 1))
    vals = np.take_along_axis(cost, cols, axis=1)
    order = np.argsort(vals, axis=1)[:, :2]
    best = np.take_along_axis(vals, order[:, :1], axis=1)[:, 0]
    second = np.take_along_axis(vals, order[:, 1:2], axis=1)[:, 0] if k > 1 else np.full(p, np.inf)
    nearest = np.take_along_axis(cols, order[:, :1], axis=1)[:, 0]
    r = np.repeat(np.arange(p), k)
    c, v = cols.ravel(), vals.ravel().astype(np.float64)
    ok = np.isfinite(v)
    return Candidates(r[ok], c[ok], v[ok], nearest, best, second)


def hungarian_on_candidates(rows: np.ndarray, cols: np.ndarray, costs: np.ndarray, p: int, q: int) -> np.ndarray:
    """Min-cost one-to-one (row, col) pairs over the candidate pairs (see module docstring)."""
    if costs.size == 0:
        return np.zeros((0, 2), np.int64)
    # LAPJVsp treats stored zeros as missing edges: shift all costs to be positive
    c = costs - costs.min() + 1.0
    unassigned = 2.0 * c.max() + 1.0
    B = sp.csr_matrix((np.concatenate([c, np.full(p, unassigned)]),
                       (np.concatenate([rows, np.arange(p)]), np.concatenate([cols, q + np.arange(p)]))),
                      shape=(p, q + p))
    r, cc = min_weight_full_bipartite_matching(B)
    real = cc < q
    return np.stack([r[real], cc[real]], axis=1).astype(np.int64)


def hungarian(cost: np.ndarray, k: int = 8) -> np.ndarray:
    """(M, 2) one-to-one (row, col) pairs minimising the total cost over each row's k nearest.

    Rows may stay unassigned (at a cost above every candidate) when their candidates are
    taken; infinite costs are never assigned.
    """
    cost = np.asarray(cost)
    if cost.size == 0:
        return np.zeros((0, 2), np.int64)
    cand = candidates(cost, k)
    return hungarian_on_candidates(cand.rows, cand.cols, cand.costs, *cost.shape)


def ratio_filter(cost: np.ndarray, pairs: np.ndarray, ratio: float = 0.8) -> np.ndarray:
    """Keep (i, j) when cost[i, j] < ratio * (the smallest cost[i, j'] over j' != j)."""
    if len(pairs) == 0:
        return pairs
    i, j = pairs[:, 0], pairs[:, 1]
    row = np.array(cost[i], dtype=np.float64)
    d = row[np.arange(len(i)), j].copy()
    row[np.arange(len(i)), j] = np.inf
    second = row.min(axis=1)
    keep = np.isfinite(d) & (d < ratio * second)
    return pairs[keep]


def assign(cost: np.ndarray, ratio: float = 0.8, k: int = 8, return_ratios: bool = False):
    """Hungarian assignment on ``cost`` followed by the ratio test: (M, 2) int64 pairs.

    Same result as ``ratio_filter(cost, hungarian(cost, k), ratio)``, with the ratio test read
    off the candidate lists: a pair can only pass when its column is the row's nearest (else
    the ratio to that nearest one is >= 1), and then the closest other column is the row's
    second. With ``return_ratios`` also each kept pair's distance ratio (best / second): the
    pairs of a stricter threshold r are exactly those with a ratio below r (the Hungarian step
    does not depend on the threshold), so one run at ratio 1 gives every threshold's output.
    """
    cost = np.asarray(cost)
    p, q = cost.shape
    none = (np.zeros((0, 2), np.int64), np.zeros(0)) if return_ratios else np.zeros((0, 2), np.int64)
    if p == 0 or q == 0:
        return none
    cand = candidates(cost, k)
    pairs = hungarian_on_candidates(cand.rows, cand.cols, cand.costs, p, q)
    if len(pairs) == 0:
        return none
    i, j = pairs[:, 0], pairs[:, 1]
    d = cost[i, j]
    keep = (cand.nearest[i] == j) & np.isfinite(d) & (d < ratio * cand.second[i])
    if not return_ratios:
        return pairs[keep]
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(cand.second[i] > 0, d / cand.second[i], 0.0)
    return pairs[keep], r[keep].astype(np.float64)
