"""Hungarian assignment on candidates + ratio test."""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from egoreg_ros.matchers.embedding.assignment import assign, embedding_distances, hungarian, ratio_filter


def test_hungarian_is_one_to_one_and_optimal_when_all_pairs_are_candidates():
    rng = np.random.default_rng(0)
    for p, q in ((12, 12), (9, 15), (15, 9)):
        C = rng.random((p, q))
        pairs = hungarian(C, k=q)
        assert len(np.unique(pairs[:, 0])) == len(pairs) == len(np.unique(pairs[:, 1]))
        assert len(pairs) == min(p, q)
        r, c = linear_sum_assignment(C)
        np.testing.assert_allclose(C[pairs[:, 0], pairs[:, 1]].sum(), C[r, c].sum())


def test_hungarian_on_few_candidates_stays_one_to_one():
    rng = np.random.default_rng(1)
    C = rng.random((200, 150))
    pairs = hungarian(C, k=3)
    assert len(np.unique(pairs[:, 0])) == len(pairs) == len(np.unique(pairs[:, 1]))
    # every assigned pair is among its row's 3 cheapest
    ranks = np.argsort(np.argsort(C, axis=1), axis=1)
    assert (ranks[pairs[:, 0], pairs[:, 1]] < 3).all()
    # a conflict is resolved globally: two rows wanting column 0
    C2 = np.array([[0.1, 0.2, 9.0], [0.15, 9.0, 0.5]])
    np.testing.assert_array_equal(hungarian(C2, k=3), [[0, 1], [1, 0]])


def test_infinite_costs_are_never_assigned():
    C = np.array([[np.inf, 1.0], [np.inf, np.inf]])
    np.testing.assert_array_equal(hungarian(C, k=2), [[0, 1]])


def test_ratio_filter_by_hand():
    C = np.array([[1.0, 2.0, 3.0],     # 1 < 0.8 * 2: kept
                  [1.0, 1.1, 5.0],     # 1 > 0.8 * 1.1: dropped
                  [4.0, 0.5, 3.0]])    # assigned to a non-nearest column: dropped
    pairs = np.array([[0, 0], [1, 1], [2, 2]])
    np.testing.assert_array_equal(ratio_filter(C, pairs, 0.8), [[0, 0]])
    np.testing.assert_array_equal(ratio_filter(C, np.array([[1, 0]]), 0.8), np.zeros((0, 2)))


def test_assign_equals_hungarian_then_ratio_filter():
    rng = np.random.default_rng(2)
    for _ in range(5):
        C = rng.random((80, 60)) ** 3
        np.testing.assert_array_equal(assign(C, 0.8, 6), ratio_filter(C, hungarian(C, 6), 0.8))


def test_embedding_distances_blocks_components():
    zq = np.array([[0.0, 0.0], [1.0, 0.0], [np.nan, np.nan]])
    zd = np.array([[0.0, 1.0], [3.0, 4.0]])
    D = embedding_distances(zq, zd, np.array([0, 1, -1]), np.array([0, 0]))
    np.testing.assert_allclose(D[0], [1.0, 5.0])
    assert np.isinf(D[1]).all() and np.isinf(D[2]).all()


def test_mutual_nearest_neighbours_against_brute_force():
    """nearest_neighbor.mutual_nn_matches (the xfeat matcher) against the definition, with exact
    ties (duplicated descriptors): (i, j) with j the first best column of row i and i the first
    best row of column j, in query order."""
    from egoreg_ros.matchers.nearest_neighbor import mutual_nn_matches
    rng = np.random.default_rng(7)
    for trial in range(5):
        a = rng.standard_normal((300, 16)).astype(np.float32)
        b = rng.standard_normal((250, 16)).astype(np.float32)
        b[:120] = a[:120] + 0.3 * rng.standard_normal((120, 16)).astype(np.float32)
        a[200:210] = a[100:110]                    # duplicated query rows: tied at their column
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        sim = a @ b.T
        want = [(i, int(np.argmax(sim[i]))) for i in range(len(a))
                if int(np.argmax(sim[:, int(np.argmax(sim[i]))])) == i]
        got = mutual_nn_matches(a, b)
        assert [tuple(map(int, r)) for r in got] == want
        assert len(want) > 60
        thr = mutual_nn_matches(a, b, min_sim=0.9)
        assert all(sim[i, j] > 0.9 for i, j in thr) and set(map(tuple, thr.tolist())) <= set(want)


def test_xfeat_matcher_against_a_map_matches_only_keypoints_with_a_3d_point():
    """XFeatMNNMatcher with map_points_only (what the Localizer builds): the mutual nearest
    neighbours among the database keypoints that have a 3D point, by the definition on that
    subset, returned with the database image's own keypoint indices; without it (2D-2D pairs,
    no 3D points) every keypoint takes part."""
    from egoreg_ros.config import LocalizerConfig
    from egoreg_ros.features.base import Features
    from egoreg_ros.matchers import DbImage, QueryFrame, get_matcher, matcher_for_config
    rng = np.random.default_rng(3)
    a = rng.standard_normal((200, 16)).astype(np.float32)
    b = rng.standard_normal((300, 16)).astype(np.float32)
    b[::2][:100] = a[:100] + 0.4 * rng.standard_normal((100, 16)).astype(np.float32)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)

    def feats(d):
        n = len(d)
        return Features(rng.uniform(0, 100, (n, 2)).astype(np.float32), np.ones(n, np.float32),
                        np.zeros(n, np.float32), d, np.ones(n, np.float32), (100, 100), "xfeat")
    ids = np.where(rng.random(300) < 0.6, np.arange(300), -1)
    q, db = QueryFrame(None, feats(a)), DbImage("b", feats(b), ids)
    sel = np.flatnonzero(ids >= 0)
    sim = a @ b[sel].T
    want = [(i, int(sel[np.argmax(sim[i])])) for i in range(len(a))
            if int(np.argmax(sim[:, int(np.argmax(sim[i]))])) == i]
    matcher = matcher_for_config(LocalizerConfig(method="xfeat"), map_points_only=True)
    got = matcher.match(q, db)
    assert [tuple(map(int, r)) for r in got] == want and len(want) > 30
    assert (ids[got[:, 1]] >= 0).all()
    # 2D-2D (no 3D points known: -1 everywhere): every keypoint is matched, as before
    plain = get_matcher("xfeat").match(q, DbImage("b", feats(b), np.full(300, -1)))
    sim_all = a @ b.T
    assert [tuple(map(int, r)) for r in plain] == [
        (i, int(np.argmax(sim_all[i]))) for i in range(len(a))
        if int(np.argmax(sim_all[:, int(np.argmax(sim_all[i]))])) == i]
